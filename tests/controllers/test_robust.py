"""Robust damping (Lin and Goldenberg 2000): backstepping plus kappa rho^2 V~.

Facts checked: with zero bounds it is Backstepping; rho bounds the model error for every
admissible plant and is attained; the comparison-lemma envelope of W = V~' Mbar V~ / 2 holds
at every sample on a perturbed plant (and plain backstepping leaves it); the steady state on
the circle under a constant disturbance is the analytic one; nominal convergence.
"""

from __future__ import annotations

import numpy as np
import pytest
from _robust_setup import BOUNDS, D_BAR, model, offset_starts, perturbed, velocity_energy

import nonholo as nh
from nonholo.controllers import Backstepping, RobustDamping, VelocityGain, uncertainty_bound
from nonholo.references import Circle, FigureEight

LAW = VelocityGain(k1=2.0, k2=2.0)
CIRCLE = Circle(v=2.5, omega=1.0)
EIGHT = FigureEight(amplitude=2.0, period=20.0)


def test_zero_bounds_is_backstepping_exactly(rng):
    m = model(0.3)
    zero = {k: 0.0 for k in BOUNDS} | {"friction_bound": 0.0}
    rd = RobustDamping(LAW, m, k4=7.0, kappa=3.0, **zero)
    bs = Backstepping(LAW, m, k4=7.0)
    q = rng.normal(size=(50, 3))
    V = rng.normal(size=(50, 2))
    ref = EIGHT.sample(3.0, 0.3)
    z = np.zeros((50, 0))
    np.testing.assert_array_equal(
        rd.output(3.0, q, V, z, ref).tau, bs.output(3.0, q, V, z, ref).tau
    )


@pytest.mark.parametrize(("kind", "d"), [("physical", 0.0), ("physical", 0.3), ("paper", 0.3)])
def test_rho_bounds_the_model_error_of_every_admissible_plant(rng, kind, d):
    # Delta = (Mbar - Mhat) V_c' + (Cbar - Chat) V + (Fbar - Fhat) - Bbar dist, from the
    # platform's own matrices, for 2000 random plants inside the declared bounds.
    n = 2000
    dm, di, fbar = 0.3, 0.2, 0.05
    nominal = nh.Platform(
        nh.PlatformParams(mass=10.0, inertia=5.0, com_offset=d, wheel_radius=0.3, friction=0.1),
        model=kind,
    )
    plants = nh.Platform(
        nominal.params.replace(
            mass=10.0 * (1 + rng.uniform(-dm, dm, n)),
            inertia=5.0 * (1 + rng.uniform(-di, di, n)),
            friction=0.1 + rng.uniform(-fbar, fbar, n),
        ),
        model=kind,
    )
    V, V_c_dot = rng.normal(scale=2.0, size=(2, n, 2))
    dist = rng.uniform(-D_BAR, D_BAR, (n, 2))
    q = np.zeros((n, 3))

    def bias(p):
        return np.einsum(
            "...ij,...j->...i", p.reduced_coriolis_matrix(q, V), V
        ) + p.reduced_friction(q, V)

    def inertia(p):
        return np.einsum("...ij,...j->...i", p.reduced_mass_matrix(q), V_c_dot)

    B = nominal.reduced_input_matrix(q)
    delta = inertia(plants) - inertia(nominal) + bias(plants) - bias(nominal)
    delta -= np.einsum("...ij,...j->...i", B, dist)
    rho = uncertainty_bound(nominal, V, V_c_dot, dm, di, fbar, D_BAR)
    assert np.all(np.abs(delta) <= rho * (1 + 1e-12))
    assert np.min(rho - np.abs(delta)) < 0.05 * np.max(rho)  # random plants come near it
    # the corner plant attains rho_1: every term of Delta_1 at its bound with one sign
    corner = nh.Platform(nominal.params.replace(mass=10.0 * (1 + dm), friction=0.1 + fbar), kind)
    V1, Vd1 = np.array([1.5, 0.0]), np.array([2.0, 0.7])
    d1 = (
        (corner.reduced_mass_matrix(q[0]) - nominal.reduced_mass_matrix(q[0])) @ Vd1
        + corner.reduced_friction(q[0], V1)
        - nominal.reduced_friction(q[0], V1)
        - B[0] @ np.array([-D_BAR, -D_BAR])
    )
    rho1 = uncertainty_bound(nominal, V1, Vd1, dm, di, fbar, D_BAR)
    assert d1[0] == pytest.approx(rho1[0], rel=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("ref", "horizon"), [(CIRCLE, 10.0), (EIGHT, 20.0)], ids=["circle", "figure-eight"]
)
def test_converges_on_the_nominal_model(ref, horizon):
    m = model(0.0)
    ctrl = RobustDamping(LAW, m, k4=10.0, kappa=1.0, **BOUNDS)
    res = nh.simulate(m, ctrl, ref, offset_starts(ref, 0.0), t_final=horizon, dt=1e-2, fast=False)
    e = np.linalg.norm(res.e, axis=-1)
    assert e[:, 0].min() > 0.5
    # measured: 5e-8 (circle, 10 s) and 5e-6 (figure eight, 20 s); the kinematic loop alone
    # leaves 4e-6 and 1.5e-5 at these horizons (test_velocity_gain)
    assert e[:, -1].max() < 1e-4, e[:, -1].max()


@pytest.mark.slow
def test_velocity_error_energy_stays_under_the_comparison_lemma_envelope():
    # 30 % heavier plant, d = 0.3 (Coriolis terms present), sinusoidal disturbance at the
    # declared bound, figure eight: W(t) <= W(0) exp(-alpha t) + W_inf (1 - exp(-alpha t)).
    d = 0.3
    plant = perturbed(d, "sinusoid", (D_BAR, -D_BAR))
    ref, q0 = EIGHT, offset_starts(EIGHT, d)
    rd = RobustDamping(LAW, model(d), k4=10.0, kappa=1.0, **BOUNDS)
    res = nh.simulate(plant, rd, ref, q0, t_final=10.0, dt=5e-3, fast=False)
    W = velocity_energy(plant, res.V_c - res.V)
    alpha, W_inf = float(rd.decay_rate()), float(rd.energy_bound())
    assert alpha == pytest.approx(2 * 10.0 / 1.3) and W_inf == pytest.approx(1.3 / 40.0)
    decay = np.exp(-alpha * res.t)
    envelope = W[:, :1] * decay + W_inf * (1 - decay)
    assert np.all(W <= envelope), np.max(W - envelope)
    late = res.t >= 5.0
    assert W[:, late].max() < W_inf
    # plain backstepping on the same plant: larger velocity error, and for a damping gain
    # four times larger the envelope is one backstepping breaks
    bs = nh.simulate(
        plant, Backstepping(LAW, model(d), k4=10.0), ref, q0, t_final=10.0, dt=5e-3, fast=False
    )
    W_bs = velocity_energy(plant, bs.V_c - bs.V)
    assert W_bs[:, late].max() > 1.5 * W[:, late].max()
    assert W_bs[:, late].max() > W_inf / 4


@pytest.mark.slow
def test_steady_state_on_the_circle_is_the_analytic_one():
    # Constant disturbance dist: at the steady state V_c' = 0 and (d = 0, no friction bound)
    # rho = (2 dbar / rho_w, 2 R dbar / rho_w), so V~ = -Bbar dist / (k4 mu_hat + kappa rho^2)
    # componentwise; mass mismatch does not enter (it multiplies V_c' = 0). Two robots with
    # kappa = 1 and 2 in one batch; backstepping is kappa = 0.
    dist = (4.0, 1.0)
    plant = perturbed(0.0, "constant", dist)
    rw, R, k4 = 2.0, 0.5, 10.0
    force = np.array([(dist[0] + dist[1]) / rw, R * (dist[0] - dist[1]) / rw])
    rho = np.array([2 * D_BAR / rw, 2 * R * D_BAR / rw])
    mu_hat = np.array([10.0, 5.0])
    kappa = np.array([1.0, 2.0])
    # from the reference's own state, so only the disturbance's transient has to decay
    q0, V0 = np.zeros((2, 3)), np.array([[2.5, 1.0]] * 2)
    rd = RobustDamping(LAW, model(), k4=k4, kappa=kappa, **BOUNDS)
    bs = Backstepping(LAW, model(), k4=k4)
    predicted = -force / (k4 * mu_hat + kappa[:, None] * rho**2)
    # What remains is RK4's error on the periodic motion. |v_c'| in rho is not
    # differentiable at the steady state's v_c' = 0, so for robust damping it is of second
    # order: measured relative discrepancy 1e-5 at dt = 1e-2 and 2.5e-6 at dt = 5e-3
    # (kappa = 1; 4.2e-6 for kappa = 2); backstepping has no such kink and is of fourth order
    # (2.3e-6 at dt = 1e-2, 1.4e-7 at 5e-3, 8.7e-9 at 2.5e-3). The same values at 8 s and at
    # 12 s: the transient has decayed.
    res = nh.simulate(plant, rd, CIRCLE, q0, V0, t_final=8.0, dt=5e-3, fast=False)
    np.testing.assert_allclose(res.V_c[:, -1] - res.V[:, -1], predicted, rtol=1e-5)
    res = nh.simulate(plant, bs, CIRCLE, q0[0], V0[0], t_final=8.0, dt=5e-3, fast=False)
    np.testing.assert_allclose(res.V_c[-1] - res.V[-1], -force / (k4 * mu_hat), rtol=5e-7)


BAD = [
    ("k4", 0.0, "must be > 0"),
    ("kappa", -1.0, "must be > 0"),
    ("kappa", float("inf"), "must be finite"),
    ("mass_uncertainty", -0.1, "must be >= 0"),
    ("mass_uncertainty", 1.0, "must be < 1"),
    ("inertia_uncertainty", float("nan"), "must be finite"),
    ("friction_bound", -1e-3, "must be >= 0"),
    ("disturbance_bound", -2.0, "must be >= 0"),
    ("disturbance_bound", np.array([1.0, -1.0]), "must be >= 0"),
    ("disturbance_bound", "big", "must be a real number"),
]


@pytest.mark.parametrize(("field", "value", "rule"), BAD)
def test_bad_fields_raise_naming_field_and_rule(field, value, rule):
    with pytest.raises(ValueError) as err:
        RobustDamping(LAW, model(), **{field: value})
    assert str(err.value).startswith(field) and rule in str(err.value), str(err.value)


def test_bad_parts_raise():
    with pytest.raises(ValueError, match=r"kinematic.*KinematicController"):
        RobustDamping(model(), model())
    with pytest.raises(ValueError, match=r"model.*Platform"):
        RobustDamping(LAW, nh.KinematicPlatform())


def test_scenario_builds_the_robust_laws_with_their_keys():
    from nonholo.controllers import SlidingMode
    from nonholo.exceptions import ScenarioError
    from nonholo.scenario import parse_scenario

    base = {"reference": {"type": "circle"}, "simulation": {"t_final": 1.0, "dt": 0.01}}
    sc = parse_scenario(
        {
            **base,
            "controller": {
                "torque": "robust_damping",
                "kappa": 2.5,
                "disturbance_bound": 4.0,
                "model": {"mass": 12.0},
            },
        }
    )
    c = sc.controller
    assert isinstance(c, RobustDamping) and c.kappa == 2.5 and c.disturbance_bound == 4.0
    assert (c.mass_uncertainty, c.inertia_uncertainty, c.friction_bound, c.k4) == (
        0.3,
        0.3,
        0.0,
        10.0,
    )
    assert c.model.params.mass == 12.0 and sc.plant.params.mass == 10.0
    sc = parse_scenario({**base, "controller": {"torque": "sliding_mode", "boundary_layer": 0.1}})
    assert isinstance(sc.controller, SlidingMode) and sc.controller.boundary_layer == 0.1
    with pytest.raises(
        ScenarioError, match=r"\[controller\] kappa does not apply to torque = 'sliding_mode'"
    ):
        parse_scenario({**base, "controller": {"torque": "sliding_mode", "kappa": 1.0}})
    with pytest.raises(ScenarioError, match=r"\[controller\] mass_uncertainty = 1.5: must be < 1"):
        parse_scenario(
            {**base, "controller": {"torque": "robust_damping", "mass_uncertainty": 1.5}}
        )
    with pytest.raises(ScenarioError, match=r"kappa does not apply to torque = 'none'"):
        parse_scenario({**base, "controller": {"torque": "none", "kappa": 1.0}})


@pytest.mark.slow
def test_compare_runs_the_new_controllers_and_reports_their_metrics():
    from nonholo.compare import METRICS, compare, comparison_metrics
    from nonholo.controllers import IOLinearisation, PurePursuit, SlidingMode
    from nonholo.scenario import parse_scenario

    sc = parse_scenario(
        {
            "platform": {"mass": 13.0, "inertia": 6.5},
            "reference": {"type": "circle"},
            "controller": {"k4": 8.0, "model": {"mass": 10.0, "inertia": 5.0}},
            "disturbance": {"amplitude": [1.0, 1.0]},
            "simulation": {"t_final": 2.0, "dt": 0.01},
        }
    )
    names = ["backstepping", "robust_damping", "sliding_mode", "io_linearisation", "pure_pursuit"]
    results = compare(sc, names)
    rd, smc = results["robust_damping"].controller, results["sliding_mode"].controller
    assert isinstance(rd, RobustDamping) and isinstance(smc, SlidingMode)
    assert rd.k4 == smc.k4 == 8.0  # the scenario's declared key, the registry's defaults else
    assert (rd.kappa, rd.mass_uncertainty, rd.disturbance_bound) == (1.0, 0.3, 1.0)
    assert rd.model is sc.controller.model  # the controller model, mismatch included
    assert isinstance(results["io_linearisation"].controller.kinematic, IOLinearisation)
    assert isinstance(results["pure_pursuit"].controller.kinematic, PurePursuit)
    metrics = comparison_metrics(results)
    for name in names:
        row = metrics[name]
        # no obstacles in this scenario: no clearance; no --attraction: no radii
        assert set(METRICS) - set(row) == {"attraction_min", "attraction_max", "min_clearance"}
        assert all(np.isfinite(row[k]) for k in row if k != "settling_time")
        assert row["actuator_energy"] > 0 and row["peak_torque"] > 0
