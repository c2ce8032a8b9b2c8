"""Coulomb plus viscous wheel friction, an explicit model term of the platform.

Checked against independent formulations: the full constrained (KKT) system of Eq. (1)-(2)
built from the generalised force ``F = E tau_f(E^T q_dot)``, the power balance
``dT/dt = tau . phi_dot - tau_f . phi_dot``, and the analytic coast-down of a straight-running
robot under dry friction.
"""

from __future__ import annotations

import numpy as np
import pytest

import nonholo as nh
from nonholo import controllers, references

BASE = {
    "mass": 7.0,
    "inertia": 2.5,
    "wheel_radius": 0.35,
    "half_track": 0.45,
    "friction": 0.2,
    "coulomb": 0.8,
    "coulomb_width": 0.3,
}
CASES = [("physical", 0.0), ("physical", 0.3), ("paper", 0.4)]


def make_plant(model: str, d: float, **changes: float) -> nh.Platform:
    return nh.Platform(nh.PlatformParams(**{**BASE, "com_offset": d, **changes}), model=model)


def random_states(rng: np.random.Generator, n: int) -> tuple[np.ndarray, ...]:
    q = rng.uniform(-3.0, 3.0, (n, 3))
    # wheel speeds from well inside the smoothing width to far outside it
    V = rng.normal(0.0, 1.0, (n, 2)) * rng.choice([0.01, 0.1, 1.0], (n, 1))
    tau = rng.normal(0.0, 2.0, (n, 2))
    return q, V, tau


def mv(M: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,...j->...i", M, x)


def test_wheel_friction_is_viscous_plus_smoothed_coulomb() -> None:
    plant = make_plant("physical", 0.0)
    phi = np.array([[-2.0, 0.0], [0.1, 5.0]])
    expected = 0.2 * phi + 0.8 * np.tanh(phi / 0.3)
    np.testing.assert_allclose(plant.wheel_friction(phi), expected, rtol=1e-15)
    # far from rest the smoothed law is the sign law to within 2 exp(-2 |phi| / w_c)
    fast = np.array([3.0, -3.0])
    err = np.abs(plant.wheel_friction(fast) - (0.2 * fast + 0.8 * np.sign(fast)))
    assert np.all(err <= 0.8 * 2 * np.exp(-2 * 3.0 / 0.3))


@pytest.mark.parametrize(("model", "d"), CASES)
def test_reduced_dynamics_agree_with_the_constrained_kkt_system(model, d, rng) -> None:
    plant = make_plant(model, d)
    q, V, tau = random_states(rng, 64)
    q_dot = plant.kinematics(q, V)
    q_ddot, lam = plant.constrained_dynamics(q, q_dot, tau)
    V_dot = plant.forward_dynamics(q, V, tau)
    expected = mv(plant.null_space(q), V_dot) + mv(plant.null_space_rate(q, V), V)
    np.testing.assert_allclose(q_ddot, expected, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(lam, plant.constraint_force(q, V, tau), rtol=1e-10, atol=1e-10)
    # the Coulomb part is not negligible in these states
    no_dry = make_plant(model, d, coulomb=0.0)
    assert np.max(np.abs(no_dry.forward_dynamics(q, V, tau) - V_dot)) > 0.05
    # Fbar = S^T F along q_dot = S V
    np.testing.assert_allclose(
        plant.reduced_friction(q, V),
        np.einsum("...ji,...j->...i", plant.null_space(q), plant.friction_force(q, q_dot)),
        rtol=1e-12,
        atol=1e-12,
    )


@pytest.mark.parametrize(("model", "d"), CASES)
def test_power_balance_with_coulomb_friction(model, d, rng) -> None:
    plant = make_plant(model, d)
    q, V, tau = random_states(rng, 64)
    V_dot = plant.forward_dynamics(q, V, tau)
    e_rate = np.einsum("...i,...ij,...j->...", V, plant.reduced_mass_matrix(q), V_dot)
    p_f = plant.friction_power(V)
    assert np.all(p_f >= 0)  # x tanh(x) >= 0: friction only dissipates
    np.testing.assert_allclose(e_rate, plant.input_power(V, tau) - p_f, rtol=1e-11, atol=1e-11)
    q_dot = plant.kinematics(q, V)
    np.testing.assert_allclose(
        p_f, np.sum(q_dot * plant.friction_force(q, q_dot), axis=-1), rtol=1e-12, atol=1e-14
    )


@pytest.mark.parametrize(("model", "d"), CASES)
def test_inverse_dynamics_inverts_forward_dynamics_with_coulomb(model, d, rng) -> None:
    plant = make_plant(model, d)
    q, V, tau = random_states(rng, 32)
    V_dot = plant.forward_dynamics(q, V, tau)
    np.testing.assert_allclose(plant.inverse_dynamics(q, V, V_dot), tau, rtol=1e-10, atol=1e-10)


def test_energy_lost_in_a_run_is_the_integrated_friction_power() -> None:
    # a free coast (tau = 0) from a turning start: T(t_end) - T(0) = -int tau_f . phi_dot dt;
    # RK4 at 1 ms and Simpson's rule on the recorded samples both err by far less than 1e-8 J
    plant = make_plant("physical", 0.2)
    res = nh.simulate(
        plant,
        controllers.ConstantTorque((0.0, 0.0)),
        references.Circle(),
        q0=(0.0, 0.0, 0.0),
        V0=(1.5, 2.0),
        t_final=2.0,
        dt=1e-3,
    )
    p_f = plant.friction_power(res.V)
    h = res.t[1] - res.t[0]
    simpson = h / 3 * (p_f[0] + p_f[-1] + 4 * p_f[1:-1:2].sum() + 2 * p_f[2:-1:2].sum())
    lost = res.energy[0] - res.energy[-1]
    assert lost > 0.5 * res.energy[0]  # friction did real work
    assert abs(lost - simpson) < 1e-8


def test_coast_down_under_dry_friction_is_the_analytic_ramp() -> None:
    # straight run, d = 0, no viscous friction: m v' = -2 c tanh(v / (rho w_c)) / rho, which
    # is the ramp v0 - 2 c t / (m rho) up to 2 exp(-2 phi / w_c) of the force while the wheel
    # speed phi = v / rho stays above 1 rad/s (15 w_c here)
    m, rho, c, wc = 7.0, 0.35, 0.8, 1.0 / 15.0
    plant = make_plant("physical", 0.0, friction=0.0, coulomb=c, coulomb_width=wc)
    v0 = 2.0
    res = nh.simulate(
        plant,
        controllers.ConstantTorque((0.0, 0.0)),
        references.Circle(),
        q0=(0.0, 0.0, 0.0),
        V0=(v0, 0.0),
        t_final=1.0,
        dt=1e-3,
    )
    ramp = v0 - 2 * c * res.t / (m * rho)
    assert ramp[-1] / rho > 1.0  # the wheel speed stays above 15 w_c throughout
    bound = 2 * c / (m * rho) * res.t * 2 * np.exp(-2 * 1.0 / wc)
    assert np.all(np.abs(res.V[:, 0] - ramp) <= bound + 1e-12)
    np.testing.assert_array_equal(res.V[:, 1], 0.0)


def test_per_robot_coulomb_values_equal_single_robot_plants(rng) -> None:
    q, V, tau = random_states(rng, 4)
    cs, widths = np.array([0.0, 0.3, 1.0, 2.0]), np.array([0.01, 0.1, 0.5, 1.0])
    batch = make_plant("physical", 0.1, coulomb=cs, coulomb_width=widths)
    got = batch.forward_dynamics(q, V, tau)
    for i in range(4):
        one = make_plant("physical", 0.1, coulomb=cs[i], coulomb_width=widths[i])
        np.testing.assert_allclose(got[i], one.forward_dynamics(q[i], V[i], tau[i]), rtol=1e-14)
        np.testing.assert_allclose(batch.friction_power(V)[i], one.friction_power(V[i]), rtol=1e-14)


@pytest.mark.slow
def test_controller_model_with_the_plants_coulomb_friction_cancels_it() -> None:
    # Backstepping's torque is the model's inverse dynamics, so with e = V - V_c the plant
    # obeys e' = -k4 e - Mbar^-1 (Fbar_plant - Fbar_model). A model that knows the plant's dry
    # friction leaves e -> 0; one that ignores it (mismatch) leaves e_v = -2 c / (rho m k4)
    # while both wheels turn forward far above coulomb_width (tanh = 1).
    c, rho, m, k4 = 0.5, 0.2, 10.0, 10.0
    params = nh.PlatformParams(mass=m, inertia=5.0, wheel_radius=rho, coulomb=c)
    plant = nh.Platform(params)
    law = controllers.VelocityGain()
    ref = references.Circle(v=1.0, omega=0.5)

    def final_velocity_error(model_params: nh.PlatformParams) -> np.ndarray:
        ctrl = controllers.Backstepping(law, model=nh.Platform(model_params), k4=k4)
        res = nh.simulate(plant, ctrl, ref, q0=(0.0, 0.0, 0.0), t_final=8.0, dt=1e-2)
        assert res.info["kernel"] == "compiled"  # Coulomb friction has a compiled form
        assert np.all(plant.wheel_speeds(res.V[-1]) > 100 * params.coulomb_width)
        return res.V[-1] - res.V_c[-1]

    matched = final_velocity_error(params)
    ignorant = final_velocity_error(params.replace(coulomb=0.0))
    assert np.max(np.abs(matched)) < 1e-6  # RK4's error at dt = 10 ms
    assert ignorant[0] == pytest.approx(-2 * c / (rho * m * k4), rel=1e-6)
    assert abs(ignorant[1]) < 1e-6


def test_coulomb_friction_in_the_plant_or_the_model_runs_compiled() -> None:
    # (Coulomb friction has a compiled form: neither a Coulomb plant nor a Coulomb controller
    # model falls back to numpy, and fast=True agrees with fast=False)
    params = nh.PlatformParams(coulomb=0.1)
    law = controllers.VelocityGain()
    ref = references.Circle()
    for plant_p, model_p in ((params, nh.PlatformParams()), (nh.PlatformParams(), params)):
        plant = nh.Platform(plant_p)
        ctrl = controllers.Backstepping(law, model=nh.Platform(model_p), k4=10.0)
        kw = {"q0": (-1.0, -1.0, 0.0), "t_final": 0.1, "dt": 1e-2}
        res = nh.simulate(plant, ctrl, ref, **kw)
        assert res.info["kernel"] == "compiled"
        slow = nh.simulate(plant, ctrl, ref, fast=False, **kw)
        np.testing.assert_allclose(res.q, slow.q, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(res.tau, slow.tau, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize(
    ("field", "value", "rule"),
    [
        ("coulomb", -0.1, r"coulomb = -0.1: must be >= 0"),
        ("coulomb_width", 0.0, r"coulomb_width = 0.0: must be > 0"),
        ("coulomb_width", float("nan"), r"coulomb_width = nan: must be finite"),
        ("coulomb", [0.1, -1.0], r"coulomb\[1\] = -1.0: must be >= 0"),
    ],
)
def test_coulomb_parameters_are_validated(field, value, rule) -> None:
    with pytest.raises(ValueError, match=rule):
        nh.PlatformParams(**{field: value})
