"""Neural-network compensator: reduces to Backstepping with zero weights, the Lyapunov identity
on the exact model, convergence, the approximation assumption on its grid, the stated error
bound on a perturbed plant, validation; and both new torque laws in scenario files and in
``nonholo compare``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import nonholo as nh
from nonholo.cli import main
from nonholo.compare import compare, comparison_metrics
from nonholo.controllers import (
    AdaptiveBackstepping,
    Backstepping,
    NeuralCompensator,
    VelocityGain,
)
from nonholo.controllers.neural import MAX_BASIS
from nonholo.exceptions import ScenarioError
from nonholo.models.disturbance import DisturbedPlatform, TorqueDisturbance
from nonholo.references import Circle, FigureEight
from nonholo.scenario import parse_scenario

GEOMETRY = {"wheel_radius": 0.5, "half_track": 0.5, "com_offset": 0.2}
NOMINAL = nh.PlatformParams(mass=10.0, inertia=5.0, friction=0.0, **GEOMETRY)
LAW = VelocityGain(k1=2.0, k2=2.0)
K4 = 5.0


@pytest.mark.slow
def test_zero_weights_on_its_command_is_backstepping():
    # exact model, V(0) = V_c(0), W(0) = 0, kz = 0: V_tilde = 0 and W = 0 solve the loop, so the
    # run is Backstepping's up to RK4's O(dt^4) error in V_tilde, which the weights integrate
    plant = nh.Platform(nh.PlatformParams(mass=8.0, inertia=4.0, friction=0.3, **GEOMETRY))
    ref = FigureEight(period=10.0)
    q0 = np.array([0.3, -0.2, 0.1])
    V0 = LAW.command(0.0, q0, ref.sample(0.0, plant.com_offset), plant.com_offset)
    gap = {}
    for dt in (1e-2, 5e-3):
        nn, bs = (
            nh.simulate(plant, c, ref, q0, V0, t_final=3.0, dt=dt, fast=False)
            for c in (NeuralCompensator(LAW, plant, k4=K4), Backstepping(LAW, plant, k4=K4))
        )
        gap[dt] = np.abs(nn.q - bs.q).max()
        assert np.abs(nn.z).max() < 1e-6
    assert gap[1e-2] < 1e-7
    assert 10.0 < gap[1e-2] / gap[5e-3] < 22.0, gap  # 2^4 = 16: integration error


@pytest.mark.slow
def test_lyapunov_identity_on_the_exact_model():
    # f1 = 0, so the ideal weights are 0 and L = V~' M V~ / 2 + |W|^2 / (2 F) has
    # L' = -V~' K V~ - kz (|W| + W_M) |V~|^2 - kappa |V~| |W|^2 exactly (module docstring)
    params = nh.PlatformParams(**GEOMETRY)
    plant = nh.Platform(params)
    ctrl = NeuralCompensator(LAW, plant, k4=K4, learning_rate=200.0, kappa=0.05, kz=0.01)
    m11, m22 = plant._reduced_inertia()
    mbar = np.array([m11, m22])
    gaps = []
    for dt in (4e-3, 2e-3):
        res = nh.simulate(
            plant, ctrl, FigureEight(period=10.0), (-0.5, -0.5, 0.0), t_final=3.0, dt=dt
        )
        Vt = res.V_c - res.V
        w2 = np.sum(res.z**2, -1)
        L = 0.5 * np.sum(mbar * Vt**2, -1) + 0.5 * w2 / ctrl.learning_rate
        v_norm = np.linalg.norm(Vt, axis=-1)
        rate = (
            K4 * np.sum(mbar * Vt**2, -1)
            + ctrl.kz * (np.sqrt(w2) + ctrl.weight_bound) * v_norm**2
            + ctrl.kappa * v_norm * w2
        )
        gaps.append(abs(L[-1] - L[0] + np.trapezoid(rate, res.t)) / L[0])
        assert np.abs(res.z).max() > 1.0  # the network did learn (spuriously: f1 = 0)
        assert L[-1] < 0.5 * L[0]
    assert gaps[1] < 1e-4, gaps
    assert 3.0 < gaps[0] / gaps[1] < 5.0, gaps  # second order: the trapezoid rule's error


@pytest.mark.slow
def test_converges_on_the_exact_model_from_rest():
    plant = nh.Platform(nh.PlatformParams())
    ctrl = NeuralCompensator(LAW, model=plant, k4=10.0)
    res = nh.simulate(plant, ctrl, Circle(2.5, 1.0), (-1.0, -1.0, 0.0), t_final=20.0, dt=1e-2)
    err = np.linalg.norm(res.e, axis=-1)
    assert err[0] > 1.0 and err[-1] < 1e-6
    np.testing.assert_allclose(res.V[-1], [2.5, 1.0], atol=1e-6)
    assert np.isfinite(res.z).all() and np.abs(res.z).max() > 0.1


def test_the_grid_represents_a_30_percent_mismatch():
    # The approximation assumption f1 = W' sigma + eps on the grid's box, checked by least
    # squares: n_grid = 3 leaves ~10 % RMS of the residual of +-30 % mass and inertia and an
    # unmodelled friction; a finer grid leaves less.
    nominal = nh.Platform(NOMINAL)
    true = nh.Platform(nh.PlatformParams(mass=13.0, inertia=3.5, friction=0.5, **GEOMETRY))
    rng = np.random.default_rng(7)
    ctrl = NeuralCompensator(LAW, nominal)
    X = rng.uniform(-1.0, 1.0, (3000, 4)) * ctrl.input_scale
    V, A = X[:, :2], X[:, 2:]
    q = np.zeros((len(X), 3))

    def generalised(p: nh.Platform) -> np.ndarray:
        return np.einsum("nij,nj->ni", p.reduced_input_matrix(q), p.inverse_dynamics(q, V, A))

    f1 = generalised(true) - generalised(nominal)
    rel = {}
    for n in (3, 4):
        S = NeuralCompensator(LAW, nominal, n_grid=n).basis(V, A)
        for i in range(2):
            w, *_ = np.linalg.lstsq(S[:, i], f1[:, i], rcond=None)
            rel[n, i] = np.sqrt(np.mean((S[:, i] @ w - f1[:, i]) ** 2) / np.mean(f1[:, i] ** 2))
    assert max(rel[3, 0], rel[3, 1]) < 0.12, rel
    assert rel[4, 0] < rel[3, 0] and rel[4, 1] < rel[3, 1], rel


def test_basis_is_the_gaussian_on_the_stated_grid(rng):
    ctrl = NeuralCompensator(LAW, nh.Platform(NOMINAL), input_scale=(2.0, 1.0, 4.0, 3.0))
    V, A = rng.normal(size=(5, 2)), rng.normal(size=(5, 2))
    S = ctrl.basis(V, A)
    assert S.shape == (5, 2, 27)
    c = ctrl.centres  # spacing 1 in normalised units, which is also the width
    for i in range(2):
        x = np.column_stack([V[:, 0] / 2.0, V[:, 1] / 1.0, A[:, i] / (4.0, 3.0)[i]])
        direct = np.exp(-0.5 * np.sum((x[:, None, :] - c[None]) ** 2, -1))
        np.testing.assert_allclose(S[:, i], direct, rtol=1e-13)


@pytest.mark.slow
def test_perturbed_plant_stays_within_the_stated_bound():
    # +-30 % mass and inertia, wheel friction the model lacks, a sinusoidal wheel disturbance
    dist = TorqueDisturbance("sinusoid", (2.0, -1.0), frequency=0.5)
    true = nh.PlatformParams(
        mass=np.array([13.0, 7.0]), inertia=np.array([3.5, 6.5]), friction=0.5, **GEOMETRY
    )
    plant = DisturbedPlatform(true, disturbance=dist)
    nominal = nh.Platform(NOMINAL)
    ref = FigureEight(period=10.0)
    s0 = ref.sample(0.0, plant.com_offset)
    q0 = s0.q_r + np.array([[0.3, -0.3, 0.2]] * 2)
    run = {
        name: nh.simulate(plant, c, ref, q0, s0.V_r, t_final=30.0, dt=1e-2, fast=False)
        for name, c in {
            "neural": NeuralCompensator(LAW, nominal, k4=K4, learning_rate=200.0),
            "backstepping": Backstepping(LAW, nominal, k4=K4),
        }.items()
    }
    late = run["neural"].t >= 20.0
    worst = {n: np.hypot(r.e[..., 0], r.e[..., 1])[:, late].max(-1) for n, r in run.items()}
    # stated bound: |(e1, e2)| <= 1 cm over the last 10 s (measured 0.55 and 0.50 cm;
    # Backstepping on the same model: 9.1 and 8.4 cm)
    assert (worst["neural"] < 0.01).all(), worst
    assert (worst["neural"] < worst["backstepping"]).all(), worst


# ---------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"k4": 0.0}, r"k4 = 0.0: must be > 0"),
        ({"learning_rate": 0.0}, r"learning_rate = 0.0: must be > 0"),
        ({"learning_rate": -5.0}, r"learning_rate = -5.0: must be > 0"),
        ({"kappa": 0.0}, r"kappa = 0.0: must be > 0"),
        ({"kz": -0.1}, r"kz = -0.1: must be >= 0"),
        ({"weight_bound": 0.0}, r"weight_bound = 0.0: must be > 0"),
        ({"input_scale": (1.0, 0.0, 1.0, 1.0)}, r"input_scale = .*: every scale must be > 0"),
        ({"input_scale": (1.0, 1.0)}, r"input_scale = .*: must have 4 entries"),
        ({"n_grid": 1}, r"n_grid = 1: must be a whole number >= 2"),
        ({"n_grid": 2.5}, r"n_grid = 2.5: must be a whole number >= 2"),
        ({"learning_rate": float("nan")}, r"learning_rate = nan: must be finite"),
        ({"model": None}, r"model = None: must be a nonholo.Platform"),
    ],
)
def test_bad_arguments_raise_one_clear_error(kwargs, message):
    args = {"kinematic": LAW, "model": nh.Platform(NOMINAL)} | kwargs
    with pytest.raises(ValueError, match=message):
        NeuralCompensator(**args)


def test_a_grid_too_large_names_its_basis_and_memory():
    # n_grid = 50 would ask for 2 * 125 000 weights per robot: refused before any array exists
    with pytest.raises(ValueError) as err:
        NeuralCompensator(LAW, nh.Platform(NOMINAL), n_grid=50)
    msg = str(err.value)
    assert msg.startswith("n_grid = 50: 125000 basis functions per row, 250000 weights per robot")
    assert "1.91 MiB per robot" in msg  # 250 000 floats of 8 bytes
    assert msg.endswith("n_grid must be <= 16 (4096 basis functions per row)")
    with pytest.raises(ValueError, match=r"^n_grid = 17: 4913 basis functions per row"):
        NeuralCompensator(LAW, nh.Platform(NOMINAL), n_grid=17)
    largest = NeuralCompensator(LAW, nh.Platform(NOMINAL), n_grid=16)  # the bound itself
    assert largest.n_states == 2 * 16**3 == 2 * MAX_BASIS
    assert largest.initial_state(2).shape == (2, 8192)


def test_a_scenario_file_with_a_grid_too_large_is_refused():
    data = {
        **SCENARIO,
        "controller": {**SCENARIO["controller"], "torque": "neural", "n_grid": 50},
    }
    with pytest.raises(ScenarioError, match=r"n_grid = 50: 125000 basis functions per row"):
        parse_scenario(data, "big.toml")


def test_weights_accessor_refuses_another_controllers_run():
    plant = nh.Platform(NOMINAL)
    ctrl = NeuralCompensator(LAW, plant, n_grid=2)
    assert ctrl.n_states == 16
    res = nh.simulate(plant, ctrl, Circle(), (-1.0, -1.0, 0.0), t_final=0.2, dt=1e-2)
    assert ctrl.weights(res).shape == (21, 2, 8)
    with pytest.raises(ValueError, match="not a run of this NeuralCompensator"):
        NeuralCompensator(LAW, plant).weights(res)


# ---------------------------------------------------------------------- scenarios, compare
SCENARIO = {
    "platform": {"mass": 13.0, "inertia": 3.5, "friction": 0.5, **GEOMETRY},
    "reference": {"type": "figure_eight", "period": 10.0},
    "controller": {"k4": 5.0, "model": {"mass": 10.0, "inertia": 5.0, "friction": 0.0}},
    "initial": {"q": [-0.3, -0.3, 0.0]},
    "simulation": {"t_final": 2.0, "dt": 0.01},
}


def test_scenario_builds_both_laws_with_their_keys():
    sc = parse_scenario(
        {
            **SCENARIO,
            "controller": {
                **SCENARIO["controller"],
                "torque": "adaptive",
                "adaptation_gains": [5.0, 4.0, 3.0, 2.0],
                "mass_bounds": [5.0, 20.0],
                "margin": 0.2,
            },
        }
    )
    c = sc.controller
    assert isinstance(c, AdaptiveBackstepping) and c.k4 == 5.0
    np.testing.assert_array_equal(c.gamma, [5.0, 4.0, 3.0, 2.0])
    np.testing.assert_array_equal(c.bounds[0], [5.0, 20.0])
    np.testing.assert_array_equal(c.bounds[1], [2.5, 10.0])  # default: (0.5, 2) x 5.0
    assert c.model.params.mass == 10.0
    res = sc.run()
    est = c.estimates(res)
    assert est["mass"][0] == 10.0 and est["mass"][-1] != 10.0

    sc = parse_scenario(
        {
            **SCENARIO,
            "controller": {**SCENARIO["controller"], "torque": "neural", "n_grid": 2, "kz": 0.1},
        }
    )
    assert isinstance(sc.controller, NeuralCompensator)
    assert sc.controller.n_grid == 2 and sc.controller.kz == 0.1


@pytest.mark.parametrize(
    ("controller", "pattern"),
    [
        ({"torque": "adaptive", "mass_bounds": [20.0, 5.0]}, r"\[controller\] mass_bounds = "),
        ({"torque": "adaptive", "mass_bounds": [11.0, 20.0]}, r"model mass = 10.0"),
        ({"torque": "neural", "learning_rate": -1.0}, r"\[controller\] learning_rate = -1.0"),
        ({"torque": "backstepping", "kappa": 0.1}, r"kappa does not apply to torque = "),
        ({"torque": "neural", "margin": 0.1}, r"margin does not apply to torque = 'neural'"),
    ],
)
def test_scenario_errors_name_the_key(controller, pattern):
    from nonholo.exceptions import ScenarioError

    data = {**SCENARIO, "controller": {**SCENARIO["controller"], **controller}}
    with pytest.raises(ScenarioError, match=pattern):
        parse_scenario(data)


@pytest.mark.slow
def test_compare_runs_backstepping_adaptive_and_neural():
    results = compare(parse_scenario(SCENARIO), ["backstepping", "adaptive", "neural"])
    ad, nn = results["adaptive"].controller, results["neural"].controller
    assert isinstance(ad, AdaptiveBackstepping) and isinstance(nn, NeuralCompensator)
    assert ad.k4 == nn.k4 == 5.0  # the scenario's gain and model
    assert ad.model.params.mass == nn.model.params.mass == 10.0
    np.testing.assert_array_equal(results["adaptive"].z[0], [10.0, 5.0, 0.0, 0.0])
    m = comparison_metrics(results)
    assert all(m[n]["rms_position_error"] > 0 for n in results)


@pytest.mark.slow
def test_cli_compare_with_the_new_controllers(tmp_path: Path):
    sc = tmp_path / "s.toml"
    sc.write_text(
        "[platform]\nmass = 13.0\ninertia = 3.5\nfriction = 0.5\n"
        '[reference]\ntype = "figure_eight"\nperiod = 10.0\n'
        "[controller]\nk4 = 5.0\n[controller.model]\nmass = 10.0\ninertia = 5.0\nfriction = 0.0\n"
        "[simulation]\nt_final = 1.0\ndt = 0.01\n"
    )
    out = tmp_path / "cmp"
    argv = ["compare", str(sc), "--controllers", "backstepping,adaptive,neural", "--out", str(out)]
    assert main(argv) == 0
    table = (out / "metrics.md").read_text()
    for name in ("backstepping", "adaptive", "neural"):
        assert f"| {name} |" in table
        assert (out / name / "result.npz").stat().st_size > 0
    with np.load(out / "adaptive" / "result.npz") as f:
        assert f["z"].shape[-1] == 4
    with np.load(out / "neural" / "result.npz") as f:
        assert f["z"].shape[-1] == 54


def test_new_torque_laws_need_a_torque_loop():
    sc = parse_scenario({**SCENARIO, "controller": {"torque": "none"}})
    for name in ("adaptive", "neural"):
        with pytest.raises(ValueError, match=f"'{name}' is a torque controller"):
            compare(sc, [name])


def test_compare_builds_backstepping_from_an_adaptive_scenario():
    sc = parse_scenario(
        {**SCENARIO, "controller": {**SCENARIO["controller"], "torque": "adaptive"}}
    )
    results = compare(sc, ["backstepping", "adaptive"])
    bs = results["backstepping"].controller
    assert isinstance(bs, Backstepping) and bs.k4 == 5.0 and bs.model.params.mass == 10.0
    assert results["adaptive"].controller.model is sc.controller.model  # the scenario's own
