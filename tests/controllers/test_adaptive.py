"""Adaptive backstepping: the regressor against the sympy derivation, the Lyapunov identity
and the mean-square bound along runs, convergence on the nominal model, identification under a
persistently exciting reference, the projection box, and validation.
"""

from __future__ import annotations

import numpy as np
import pytest

import nonholo as nh
from nonholo.controllers import AdaptiveBackstepping, Backstepping, VelocityGain
from nonholo.controllers.adaptive import PARAMETERS, regressor_entries
from nonholo.models.disturbance import DisturbedPlatform, TorqueDisturbance
from nonholo.references import Circle, FigureEight
from testdeps import require

#: Known to the controller. The Coulomb width is 0.1 rad/s (not the default 0.01) because the
#: figure eight's wheels reverse (down to -0.55 rad/s): the tanh's slope at rest, c / width,
#: stays a mild term for RK4 at dt = 10 ms.
GEOMETRY = {"wheel_radius": 0.5, "half_track": 0.5, "com_offset": 0.2, "coulomb_width": 0.1}
NOMINAL = nh.PlatformParams(mass=10.0, inertia=5.0, friction=0.0, **GEOMETRY)
LAW = VelocityGain(k1=2.0, k2=2.0)
K4 = 5.0
#: Moderate gains for runs with large transients (RK4 at 10 ms keeps them in the projection box).
GAMMA = (50.0, 20.0, 2.0, 20.0)
#: Identification gains, scaled to the regressor's columns on the figure eight below (the
#: friction column 2 v / rho^2 ~ 10 is ten times the mass column v_dot - d w^2 ~ 1; the
#: Coulomb column (2 / rho, 0) ~ 4 is nearly constant, so it is the slowest direction to
#: separate and gets the largest gain).
GAMMA_ID = (200.0, 80.0, 8.0, 1000.0)


def reduced_mass(params: nh.PlatformParams, model: str = "physical") -> np.ndarray:
    """Diagonal of the true Mbar, shape (2,) or (N, 2)."""
    m11, m22 = nh.Platform(params, model=model)._reduced_inertia()
    return np.stack(np.broadcast_arrays(m11, m22), axis=-1)


# ---------------------------------------------------------------------- the regressor
@pytest.mark.slow
@pytest.mark.parametrize("model", ["physical", "paper"])
def test_regressor_times_theta_is_the_reduced_dynamics_symbolically(model):
    sp = require("sympy")
    from nonholo.models.symbolic import derive_platform

    eqs = derive_platform(model)
    s = eqs.symbols
    a1, a2 = sp.symbols("a1 a2")
    rows = regressor_entries(
        model, (s["v"], s["w"]), (a1, a2), s["d"], s["rho"], s["R"], s["w_c"], tanh=sp.tanh
    )
    Y = sp.Matrix([list(r) for r in rows])
    theta = sp.Matrix([s[k] for k in ("m", "I", "f", "c")])
    a = sp.Matrix([a1, a2])
    # with Coulomb friction (c != 0): the tanh terms cancel exactly, so expand suffices
    residual = Y * theta - (eqs.Mbar * a + eqs.Cbar * s["V"] + eqs.Fbar)
    assert sp.simplify(sp.expand(residual)) == sp.zeros(2, 1)
    # the Coulomb column is the derivation's dFbar/dc, and it is not zero
    np.testing.assert_equal(sp.expand(Y[:, 3] - eqs.Fbar.diff(s["c"])), sp.zeros(2, 1))
    assert Y[:, 3] != sp.zeros(2, 1)
    # and Y does not depend on (m, I, f, c): the parametrisation is linear
    assert not (Y.free_symbols & {s[k] for k in ("m", "I", "f", "c")})


@pytest.mark.parametrize("model", ["physical", "paper"])
def test_torque_at_true_estimates_is_the_inverse_dynamics(model, rng):
    n = 16
    params = nh.PlatformParams(
        mass=rng.uniform(5, 15, n),
        inertia=rng.uniform(4, 8, n),
        friction=rng.uniform(0, 1, n),
        coulomb=rng.uniform(0, 1, n),
        coulomb_width=rng.uniform(0.01, 1.0, n),
        com_offset=rng.uniform(-0.4, 0.4, n),
        wheel_radius=rng.uniform(0.2, 1.0, n),
        half_track=rng.uniform(0.2, 0.8, n),
    )
    plant = nh.Platform(params, model=model)
    ctrl = AdaptiveBackstepping(LAW, model=plant)
    V, a = rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
    u = np.einsum("nij,nj->ni", ctrl.regressor(V, a), ctrl.initial_state(n))
    tau = np.linalg.solve(plant.reduced_input_matrix(np.zeros((n, 3))), u[..., None])[..., 0]
    np.testing.assert_allclose(tau, plant.inverse_dynamics(np.zeros((n, 3)), V, a), rtol=1e-12)


# ---------------------------------------------------------------------- closed loop
@pytest.mark.slow
def test_on_its_command_with_exact_estimates_it_is_backstepping():
    # V(0) = V_c(0) and theta_hat = theta: V_tilde = 0 solves the loop, so nothing adapts and
    # the run is Backstepping's. Numerically V_tilde is RK4's O(dt^4) error, which the
    # adaptation integrates: the runs differ by that much, and it falls as dt^4.
    plant = nh.Platform(nh.PlatformParams(mass=8.0, inertia=4.0, friction=0.3, **GEOMETRY))
    ref = FigureEight(period=10.0)
    q0 = np.array([0.3, -0.2, 0.1])
    V0 = LAW.command(0.0, q0, ref.sample(0.0, plant.com_offset), plant.com_offset)
    gap = {}
    for dt in (1e-2, 5e-3):
        ad, bs = (
            nh.simulate(plant, c, ref, q0, V0, t_final=5.0, dt=dt, fast=False)
            for c in (AdaptiveBackstepping(LAW, plant, k4=K4), Backstepping(LAW, plant, k4=K4))
        )
        gap[dt] = np.abs(ad.q - bs.q).max()
        assert np.abs(ad.z - ad.z[:1]).max() < 1e-6
    assert gap[1e-2] < 1e-7
    assert 10.0 < gap[1e-2] / gap[5e-3] < 22.0, gap  # 2^4 = 16: integration error


@pytest.mark.slow
def test_converges_on_the_nominal_model():
    # exact initial estimates, but the start-up transient moves them (theta_tilde grows while
    # V~' M V~ / 2 falls); under the figure eight's excitation both come back
    plant = nh.Platform(nh.PlatformParams(**GEOMETRY))
    ctrl = AdaptiveBackstepping(LAW, model=plant, k4=K4, adaptation_gains=GAMMA_ID)
    ref = FigureEight(period=6.0)
    s0 = ref.sample(0.0, plant.com_offset)
    q0 = s0.q_r + np.array([0.3, -0.3, 0.2])
    # dt = 5 ms: at 10 ms RK4 error where a wheel reverses biases c_hat (see the next test)
    res = nh.simulate(plant, ctrl, ref, q0, s0.V_r, t_final=30.0, dt=5e-3)
    err = np.linalg.norm(res.e, axis=-1)
    assert err[-1] < 1e-5 * err[0]
    assert np.abs(res.z - res.z[0]).max() > 1e-3  # the estimates did move: it adapted
    np.testing.assert_allclose(res.z[-1], res.z[0], rtol=1e-5, atol=1e-5)


@pytest.mark.slow
def test_torque_loop_lyapunov_identity_along_a_mismatched_run():
    # d/dt (V~' M V~ / 2 + theta~' Gamma^-1 theta~ / 2) = -k4 V~' M V~ while the projection is
    # inactive: integrated along the run, to the trapezoid rule's O(dt^2)
    # (the plant's Coulomb friction is one of the parametrised terms, so it changes nothing)
    true = nh.PlatformParams(mass=12.0, inertia=4.0, friction=0.4, coulomb=0.3, **GEOMETRY)
    plant = nh.Platform(true)
    ctrl = AdaptiveBackstepping(
        LAW,
        nh.Platform(NOMINAL.replace(friction=1.0, coulomb=1.0)),  # inside the bounds
        k4=K4,
        adaptation_gains=(5.0, 5.0, 0.5, 0.5),
        mass_bounds=(1.0, 40.0),
        inertia_bounds=(1.0, 20.0),
        friction_bounds=(0.0, 5.0),
        coulomb_bounds=(0.0, 5.0),
    )
    ref = FigureEight(period=10.0)
    theta = ctrl.parameter_vector(true)
    mbar = reduced_mass(true)
    gaps = []
    for dt in (4e-3, 2e-3):
        res = nh.simulate(plant, ctrl, ref, (-0.5, -0.5, 0.0), t_final=6.0, dt=dt, fast=False)
        b = ctrl.bounds
        assert ((res.z >= b[:, 0]) & (res.z <= b[:, 1])).all()  # projection never acted
        Vt = res.V_c - res.V
        th = theta - res.z
        W = 0.5 * np.sum(mbar * Vt**2, -1) + 0.5 * np.sum(th**2 / ctrl.gamma, -1)
        dissipated = np.trapezoid(K4 * np.sum(mbar * Vt**2, -1), res.t)
        gaps.append(abs(W[-1] - W[0] + dissipated) / W[0])
        assert W[-1] < 0.5 * W[0]  # a real decrease, not a flat function
    assert gaps[1] < 1e-4, gaps
    assert 3.0 < gaps[0] / gaps[1] < 5.0, gaps  # second order in dt: the gap is quadrature


@pytest.mark.slow
def test_perturbed_plant_stays_within_the_bounds():
    # +-30 % mass and inertia, viscous and Coulomb wheel friction the model lacks, a
    # sinusoidal wheel disturbance
    dist = TorqueDisturbance("sinusoid", (2.0, -1.0), frequency=0.5)
    true = nh.PlatformParams(
        mass=np.array([13.0, 7.0]),
        inertia=np.array([3.5, 6.5]),
        friction=0.5,
        coulomb=0.4,
        **GEOMETRY,
    )
    plant = DisturbedPlatform(true, disturbance=dist)
    nominal = nh.Platform(NOMINAL)
    ref = FigureEight(period=10.0)
    s0 = ref.sample(0.0, plant.com_offset)
    q0 = s0.q_r + np.array([[0.3, -0.3, 0.2]] * 2)
    run = {
        name: nh.simulate(plant, c, ref, q0, s0.V_r, t_final=30.0, dt=1e-2, fast=False)
        for name, c in {
            "adaptive": AdaptiveBackstepping(LAW, nominal, k4=K4, adaptation_gains=GAMMA),
            "backstepping": Backstepping(LAW, nominal, k4=K4),
        }.items()
    }
    res, ctrl = run["adaptive"], run["adaptive"].controller
    # 1. the proved mean-square bound (module docstring): with |Bbar d| <= delta,
    #    mean(V~' M V~) <= 2 W0 / (k4 T) + delta^2 / (k4^2 lambda_min(M))
    mbar = reduced_mass(true)
    Vt = res.V_c - res.V
    theta0 = ctrl.parameter_vector(true) - res.z[:, 0]
    W0 = 0.5 * np.sum(mbar * Vt[:, 0] ** 2, -1) + 0.5 * np.sum(theta0**2 / ctrl.gamma, -1)
    Bbar = nh.Platform(true).reduced_input_matrix(np.zeros(3))
    delta = np.linalg.norm(Bbar @ dist.amplitude)  # d(t) = sin(.) * amplitude
    T = res.t[-1]
    mean_sq = np.trapezoid(np.sum(mbar[:, None] * Vt**2, -1), res.t, axis=-1) / T
    bound = 2 * W0 / (K4 * T) + delta**2 / (K4**2 * mbar.min(-1))
    assert (mean_sq <= bound).all(), (mean_sq, bound)
    # 2. the stated tracking bound: |(e1, e2)| <= 5 cm over the last 10 s (measured 2.5 and
    #    2.4 cm; Backstepping with the nominal model: 10.1 and 9.9 cm)
    late = res.t >= 20.0
    worst = {n: np.hypot(r.e[..., 0], r.e[..., 1])[:, late].max(-1) for n, r in run.items()}
    assert (worst["adaptive"] < 0.05).all(), worst
    assert (worst["adaptive"] < worst["backstepping"]).all(), worst
    # 3. estimates stay in the box the projection guarantees
    box = ctrl.estimate_box
    assert ((res.z >= box[:, 0]) & (res.z <= box[:, 1])).all()


@pytest.mark.slow
def test_removes_the_velocity_error_that_unmodelled_coulomb_friction_leaves():
    # tests/models/test_friction.py's setting: Backstepping on a model without the plant's dry
    # friction settles at V - V_c = (-2 c / (rho m k4), 0) while both wheels turn forward far
    # above coulomb_width; the adaptive law drives V~ -> 0 (Barbalat, no excitation needed on
    # the circle) with the same model as its initial estimate
    c, rho, m, k4 = 0.5, 0.2, 10.0, 10.0
    params = nh.PlatformParams(mass=m, inertia=5.0, wheel_radius=rho, coulomb=c)
    plant = nh.Platform(params)
    model = nh.Platform(params.replace(coulomb=0.0))
    ref = Circle(v=1.0, omega=0.5)
    laws = {
        "backstepping": Backstepping(LAW, model, k4=k4),
        "adaptive": AdaptiveBackstepping(LAW, model, k4=k4, adaptation_gains=(1, 1, 1, 30)),
    }
    res = {
        n: nh.simulate(plant, ctrl, ref, (0.0, 0.0, 0.0), t_final=10.0, dt=1e-2)
        for n, ctrl in laws.items()
    }
    late = res["adaptive"].t >= 9.0
    for r in res.values():
        assert np.all(plant.wheel_speeds(r.V[late]) > 100 * params.coulomb_width)
    offset = -2 * c / (rho * m * k4)  # -0.05 m/s
    bs = res["backstepping"].V[-1] - res["backstepping"].V_c[-1]
    assert bs[0] == pytest.approx(offset, rel=1e-6) and abs(bs[1]) < 1e-6
    ad = res["adaptive"]
    # measured: 5.3e-7 (v) and 9.2e-6 (w) over the last second, 2e-4 of the offset
    assert np.abs(ad.V - ad.V_c)[late].max() < 1e-3 * abs(offset)
    assert np.linalg.norm(ad.e[-1]) < 1e-3 * np.linalg.norm(res["backstepping"].e[-1])
    # the Coulomb estimate moved off the model's 0 and stayed in its box
    est = laws["adaptive"].estimates(ad)["coulomb"]
    assert est[-1] > 0.5 * c
    box = laws["adaptive"].estimate_box[3]
    assert np.all((est >= box[0]) & (est <= box[1]))


# ---------------------------------------------------------------------- identification
def reference_regressor_gram(ref, t: np.ndarray) -> np.ndarray:
    """Gramian of Y(V_r, V_r') over the samples: the converged motion's excitation."""
    ctrl = AdaptiveBackstepping(LAW, nh.Platform(NOMINAL))
    s = ref.sample(t)
    Y = ctrl.regressor(s.V_r, s.dV_r)
    return np.einsum("tki,tkj->ij", Y, Y) * (t[1] - t[0])


def test_figure_eight_excites_every_parameter_and_the_circle_does_not():
    t = np.linspace(0.0, 6.0, 6001)
    gram8 = reference_regressor_gram(FigureEight(period=6.0), t)
    gram_o = reference_regressor_gram(Circle(2.5, 1.0), t)
    ev8, evo = np.linalg.eigvalsh(gram8), np.linalg.eigvalsh(gram_o)
    # persistently exciting over one period; the Coulomb column, (2 / rho, 0) while both wheels
    # turn forward, is the least excited direction (measured: ev8.min() = 5.5e-3 ev8.max())
    assert ev8.min() > 1e-3 * ev8.max()
    # the circle: V_r' = 0 makes the four columns constant vectors of R^2, so rank <= 2
    assert abs(evo[0]) < 1e-12 * evo.max() and abs(evo[1]) < 1e-12 * evo.max()
    assert evo[2] > 1e-6 * evo.max()


@pytest.mark.slow
def test_estimates_converge_to_the_true_values_on_the_figure_eight():
    true = nh.PlatformParams(
        mass=np.array([13.0, 7.0, 11.0]),
        inertia=np.array([3.5, 6.5, 5.5]),
        friction=np.array([0.5, 0.2, 0.8]),
        coulomb=np.array([0.3, 0.6, 0.1]),
        **GEOMETRY,
    )
    plant = nh.Platform(true)
    ctrl = AdaptiveBackstepping(LAW, nh.Platform(NOMINAL), k4=K4, adaptation_gains=GAMMA_ID)
    ref = FigureEight(period=6.0)
    s0 = ref.sample(0.0, plant.com_offset)
    q0 = s0.q_r + np.array([[0.3, -0.3, 0.2], [-0.2, 0.1, -0.1], [0.0, 0.2, 0.3]])
    # dt = 5 ms: at 10 ms RK4's error where a wheel reverses (through the tanh) biases c_hat by
    # 4e-4 relative (measured), since the estimates integrate it
    res = nh.simulate(plant, ctrl, ref, q0, s0.V_r, t_final=30.0, dt=5e-3, fast=False)
    est = ctrl.estimates(res)
    theta = ctrl.parameter_vector(true)
    for i, name in enumerate(PARAMETERS):
        err = np.abs(est[name] - theta[:, i : i + 1])
        assert (err[:, 0] >= 0.1).all()  # every robot starts wrong (c: 0 vs 0.1..0.6)
        np.testing.assert_allclose(est[name][:, -1], theta[:, i], rtol=1e-4, atol=1e-5)
    assert np.linalg.norm(res.e[:, -1], axis=-1).max() < 1e-6


@pytest.mark.slow
def test_estimates_never_leave_the_projection_box(rng):
    # a violent start (the paper's circle from rest: ~900 N m) with fast adaptation drives the
    # estimates into the projection layer; over the run they never leave the guaranteed box.
    # (The box is invariant for the flow; RK4's steps keep it only while one step moves an
    # estimate by less than a layer width. At dt = 2 ms that holds for these starts, not for
    # every start: another seeded set leaves it by 0.56 kg m^2 at 2 ms, 0.15 at 1 ms, and
    # stays inside at 0.5 ms.)
    n = 8
    mass, inertia = rng.uniform(6, 14, n), rng.uniform(3, 7, n)
    q0 = np.column_stack([rng.uniform(-2, 0, n), rng.uniform(-2, 0, n), rng.uniform(-1, 1, n)])
    true = nh.PlatformParams(
        mass=mass, inertia=inertia, coulomb=rng.uniform(0.0, 0.5, n), coulomb_width=0.1
    )
    ctrl = AdaptiveBackstepping(
        LAW,
        nh.Platform(nh.PlatformParams(coulomb_width=0.1)),
        k4=10.0,
        adaptation_gains=(5.0, 5.0, 5.0, 5.0),
        mass_bounds=(5.0, 15.0),
        inertia_bounds=(2.5, 7.5),
        friction_bounds=(0.0, 0.5),
        coulomb_bounds=(0.0, 0.5),
    )
    res = nh.simulate(nh.Platform(true), ctrl, Circle(2.5, 1.0), q0, t_final=5.0, dt=2e-3)
    box, b = ctrl.estimate_box, ctrl.bounds
    assert ((res.z >= box[:, 0]) & (res.z <= box[:, 1])).all()
    outside = (res.z < b[:, 0]) | (res.z > b[:, 1])
    # the projection did act, on the Coulomb estimate too, so the check above tested it
    assert outside.any() and outside[..., 3].any()


# ---------------------------------------------------------------------- results and input
def test_estimates_are_named_in_the_result_and_saved(tmp_path):
    plant = nh.Platform(nh.PlatformParams())
    ctrl = AdaptiveBackstepping(LAW, model=nh.Platform(nh.PlatformParams(mass=12.0)))
    res = nh.simulate(plant, ctrl, Circle(), (-1.0, -1.0, 0.0), t_final=1.0, dt=1e-2)
    est = ctrl.estimates(res)
    assert list(est) == list(PARAMETERS)
    assert est["mass"].shape == res.t.shape
    assert est["mass"][0] == 12.0 and est["inertia"][0] == 5.0 and est["friction"][0] == 0.0
    res.save(tmp_path)
    with np.load(tmp_path / "result.npz") as f:
        np.testing.assert_array_equal(f["z"][:, 0], est["mass"])
    with pytest.raises(ValueError, match="not a run of AdaptiveBackstepping"):
        ctrl.estimates(
            nh.simulate(
                plant, Backstepping(LAW, plant), Circle(), (0, 0, 0), t_final=0.1, fast=False
            )
        )


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"mass_bounds": (20.0, 5.0)}, r"mass_bounds = \(20.0, 5.0\): min must be < max"),
        ({"inertia_bounds": (5.0, 5.0)}, r"inertia_bounds = \(5.0, 5.0\): min must be < max"),
        ({"mass_bounds": (0.0, 20.0)}, r"mass_bounds = \(0.0, 20.0\): min must be > 0"),
        ({"friction_bounds": (-1.0, 1.0)}, r"friction_bounds = \(-1.0, 1.0\): min must be >= 0"),
        (
            {"mass_bounds": (11.0, 20.0)},
            r"model mass = 10.0: the initial estimate must lie in mass_bounds = \(11.0, 20.0\)$",
        ),
        ({"friction_bounds": (0.1, 1.0)}, r"model friction = 0.0: the initial estimate"),
        ({"mass_bounds": (1.0, float("nan"))}, r"mass_bounds = .*: must be finite"),
        ({"mass_bounds": (1.0, 2.0, 3.0)}, r"mass_bounds = .*: must have 2 entries"),
        ({"k4": 0.0}, r"k4 = 0.0: must be > 0"),
        ({"k4": -1.0}, r"k4 = -1.0: must be > 0"),
        ({"adaptation_gains": (1.0, 0.0, 1.0, 1.0)}, r"the inertia gain must be > 0"),
        ({"adaptation_gains": (1.0, 1.0, -2.0, 1.0)}, r"the friction gain must be > 0"),
        ({"adaptation_gains": (1.0, 1.0, 1.0, 0.0)}, r"the coulomb gain must be > 0"),
        (
            {"adaptation_gains": (1.0, 1.0, 1.0)},
            r"adaptation_gains = .*: must have 4 entries .*\(mass, inertia, friction, coulomb\)",
        ),
        ({"coulomb_bounds": (-1.0, 1.0)}, r"coulomb_bounds = \(-1.0, 1.0\): min must be >= 0"),
        ({"coulomb_bounds": (0.2, 1.0)}, r"model coulomb = 0.0: the initial estimate"),
        ({"margin": 0.0}, r"margin = 0.0: must be in \(0, 1\]"),
        ({"margin": 1.5}, r"margin = 1.5: must be in \(0, 1\]"),
        ({"model": "physical"}, r"model = 'physical': must be a nonholo.Platform"),
        ({"kinematic": None}, r"kinematic = None: must be a KinematicController"),
    ],
)
def test_bad_arguments_raise_one_clear_error(kwargs, message):
    args = {"kinematic": LAW, "model": nh.Platform(nh.PlatformParams())} | kwargs
    with pytest.raises(ValueError, match=message):
        AdaptiveBackstepping(**args)


def test_per_robot_initial_estimate_outside_the_box_names_the_robot():
    model = nh.Platform(nh.PlatformParams(mass=np.array([10.0, 30.0])))
    with pytest.raises(ValueError, match=r"model mass\[1\] = 30.0"):
        AdaptiveBackstepping(LAW, model=model, mass_bounds=(5.0, 20.0))


# ---------------------------------------------------------------------- scenario and compare
SCENARIO = {
    "platform": {"mass": 13.0, "inertia": 3.5, "coulomb": 0.4, **GEOMETRY},
    "reference": {"type": "figure_eight", "period": 10.0},
    "controller": {"k4": 5.0, "model": {"mass": 10.0, "inertia": 5.0, "coulomb": 0.0}},
    "initial": {"q": [-0.3, -0.3, 0.0]},
    "simulation": {"t_final": 0.5, "dt": 0.01},
}


def test_scenario_and_compare_declare_the_coulomb_bounds_and_gain():
    from nonholo.compare import compare
    from nonholo.scenario import parse_scenario

    keys = {"adaptation_gains": [5.0, 4.0, 3.0, 2.0], "coulomb_bounds": [0.0, 2.0]}
    sc = parse_scenario(
        {**SCENARIO, "controller": {**SCENARIO["controller"], "torque": "adaptive", **keys}}
    )
    c = sc.controller
    np.testing.assert_array_equal(c.gamma, [5.0, 4.0, 3.0, 2.0])
    np.testing.assert_array_equal(c.bounds[3], [0.0, 2.0])
    assert c.model.params.coulomb == 0.0 and c.model.params.coulomb_width == 0.1
    # compare builds the adaptive law from [compare.adaptive] on a backstepping scenario
    sc = parse_scenario({**SCENARIO, "compare": {"adaptive": keys}})
    res = compare(sc, ["backstepping", "adaptive"])["adaptive"]
    built = res.controller
    assert isinstance(built, AdaptiveBackstepping)
    np.testing.assert_array_equal(built.bounds[3], [0.0, 2.0])
    np.testing.assert_array_equal(built.gamma, [5.0, 4.0, 3.0, 2.0])
    np.testing.assert_array_equal(res.z[0], [10.0, 5.0, 0.0, 0.0])
    assert res.z[-1, 3] > 0.0  # the plant's dry friction drove the Coulomb estimate up
    # the default box: (0, max(2 c, 1)) N m
    default = parse_scenario(
        {**SCENARIO, "controller": {**SCENARIO["controller"], "torque": "adaptive"}}
    )
    np.testing.assert_array_equal(default.controller.bounds[3], [0.0, 1.0])


@pytest.mark.parametrize(
    ("keys", "pattern"),
    [
        (
            {"adaptation_gains": [5.0, 4.0, 3.0]},
            r"\[compare.adaptive\] adaptation_gains = \[5.0, 4.0, 3.0\]: must be a list of 4",
        ),
        (
            {"coulomb_bounds": [0.5, 2.0]},
            r"\[compare.adaptive\] model coulomb = 0.0: the initial estimate must lie in "
            r"coulomb_bounds",
        ),
        ({"coulomb_bounds": [2.0, 1.0]}, r"\[compare.adaptive\] coulomb_bounds = \(2.0, 1.0\)"),
    ],
)
def test_compare_table_errors_name_the_key(keys, pattern):
    from nonholo.compare import compare
    from nonholo.exceptions import ScenarioError
    from nonholo.scenario import parse_scenario

    sc = parse_scenario({**SCENARIO, "compare": {"adaptive": keys}})
    with pytest.raises(ScenarioError, match=pattern):
        compare(sc, ["adaptive"])
