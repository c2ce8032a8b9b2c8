"""Whole-body robust laws: the passivity torque, its regressor and the Jacobian rate are exact
identities; the reduced dynamics' skew symmetry holds; the command's rate is its time
derivative; and each law's Lyapunov statement holds pointwise on admissible mismatched plants,
with the rate formed from the plant's own dynamics (the nominal law violates the robust bound)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import nonholo as nh
from nonholo.manipulator import MobileManipulator, PlanarArm
from nonholo.manipulator import robust as R
from nonholo.manipulator.references import EECircle, WholeBodyReference

H = 1e-6  # central differences: truncation ~ H^2, rounding ~ 1e-16 / H


def _mv(M, v):
    return np.einsum("...ij,...j->...i", M, v)


def _states(rng, n, mm):
    q = np.concatenate(
        [
            rng.uniform(-1, 1, (n, 3)),
            rng.uniform(-1.5, 1.5, (n, 1)),
            rng.uniform(0.6, 2.4, (n, mm.n_joints - 1)),
        ],
        axis=1,
    )
    nu = rng.normal(0, 0.5, (n, mm.n_nu))
    return q, nu


def _reference():
    return WholeBodyReference(
        EECircle(center=(0.75, 0.0), radius=0.15, period=3.0, drift=(0.3, 0, 0)),
        nh.references.Line(speed=0.3),
    )


def _physical(rng, mm, relative):
    """``mm`` with masses, centres of mass and inertias each scaled by up to 1 +- ``relative``."""
    arm, p = mm.arm, mm.platform.params
    n = arm.n_joints

    def f(k):
        return 1 + relative * rng.uniform(-1, 1, k)

    arm = PlanarArm(arm.lengths, arm.masses * f(n), arm.com * f(n), arm.link_inertias * f(n))
    p = dataclasses.replace(p, mass=p.mass * f(1)[0], inertia=p.inertia * f(1)[0])
    return MobileManipulator(nh.Platform(p), arm, mount=mm.mount)


def _plant(rng, mm, relative, payload):
    """A plant within the declared bound: every inertial parameter off by up to ``relative``
    (a scaled centre of mass moves the first moment and the inertia within 1 +- 3 relative:
    the bound declares that), a payload of up to ``payload`` kg at the tool, wheel friction."""
    th = R.parameters(_physical(rng, mm, relative / 3))
    m_L, length = payload * rng.uniform(0.5, 1.0), float(mm.arm.lengths[-1])
    th[-5:-2] += (m_L, m_L * length, m_L * length**2)
    th[-2:] = (0.2, 0.4)
    return R.with_parameters(mm, th)


def _rates(plant, law, t, q, nu, z, ref):
    """s, W = s^T M s / 2 and dW/dt from the plant's own forward dynamics."""
    sample = ref.sample(np.array([t]), law.model.com_offset)[0]
    out = law.output(t, q, nu, z, sample)
    s = out.V_c - nu
    nu_dot = plant.forward_dynamics(q, nu, out.tau, fast=False)
    qd = plant.kinematics(q, nu)
    q_p, q_m = q + H * qd, q - H * qd
    nu_p, nu_m = nu + H * nu_dot, nu - H * nu_dot
    ref2 = ref.sample(np.array([t + H, t - H]), law.model.com_offset)
    s_dot = (
        law.command(t + H, q_p, nu_p, ref2[0])[0] - law.command(t - H, q_m, nu_m, ref2[1])[0]
    ) / (2 * H) - nu_dot
    M = plant.reduced_mass_matrix(q)
    M_dot = (plant.reduced_mass_matrix(q_p) - plant.reduced_mass_matrix(q_m)) / (2 * H)
    W = 0.5 * np.einsum("i,ij,j", s, M, s)
    W_dot = s @ M @ s_dot + 0.5 * np.einsum("i,ij,j", s, M_dot, s)
    return s, W, W_dot, out


def test_passivity_torque_at_x_nu_is_the_reduced_dynamics(make_planar):
    rng = np.random.default_rng(0)
    mm = make_planar(2, friction=0.3)
    q, nu = _states(rng, 6, mm)
    a = rng.normal(size=nu.shape)
    M, b = mm.reduced_dynamics(q, nu, fast=False)
    np.testing.assert_allclose(R.passivity_torque(mm, q, nu, nu, a), _mv(M, a) + b, atol=1e-12)


@pytest.mark.parametrize("n", [2, 3])
def test_regressor_times_parameters_is_the_passivity_torque(make_planar, n):
    rng = np.random.default_rng(n)
    for _ in range(3):  # random physical models, random states, x != nu
        th = R.parameters(_physical(rng, make_planar(n), 0.5))
        th[-2:] = rng.uniform(0.0, 1.0, 2)
        mm = R.with_parameters(make_planar(n), th)
        np.testing.assert_allclose(R.parameters(mm), th, rtol=1e-14)
        q, nu = _states(rng, 5, mm)
        x, a = rng.normal(size=nu.shape), rng.normal(size=nu.shape)
        Y = R.regressor(mm, q, nu, x, a)
        assert Y.shape == (5, mm.n_nu, th.size)
        T = R.passivity_torque(mm, q, nu, x, a)
        np.testing.assert_allclose(_mv(Y, th), T, atol=1e-12 * np.abs(T).max())


def test_jacobian_rate_times_is_the_jacobian_derivative(make_planar):
    rng = np.random.default_rng(2)
    mm = make_planar(3)
    q, nu = _states(rng, 5, mm)
    x = rng.normal(size=nu.shape)
    qd = mm.kinematics(q, nu)
    J_dot = (mm.jacobian(q + H * qd) - mm.jacobian(q - H * qd)) / (2 * H)
    np.testing.assert_allclose(R.jacobian_rate_times(mm, q, nu, x), _mv(J_dot, x), atol=1e-8)
    np.testing.assert_allclose(
        R.jacobian_rate_times(mm, q, nu, nu), mm.ee_acceleration_drift(q, nu), atol=1e-13
    )


def test_reduced_dynamics_are_skew_symmetric(make_planar):
    """d/dt M_tilde - 2 C_tilde is skew, with C_tilde x = T(x, 0) - T(0, 0)."""
    rng = np.random.default_rng(3)
    mm = make_planar(2, friction=0.3)
    q, nu = _states(rng, 4, mm)
    qd = mm.kinematics(q, nu)
    M_dot = (mm.reduced_mass_matrix(q + H * qd) - mm.reduced_mass_matrix(q - H * qd)) / (2 * H)
    zero = np.zeros_like(nu)
    g = R.passivity_torque(mm, q, nu, zero, zero)
    C = np.stack(
        [R.passivity_torque(mm, q, nu, np.broadcast_to(e, nu.shape), zero) - g for e in np.eye(4)],
        axis=-1,
    )
    K = M_dot - 2 * C
    assert np.abs(K).max() > 1.0  # neither term vanishes
    np.testing.assert_allclose(K + np.swapaxes(K, -1, -2), 0.0, atol=1e-7)


def test_command_rate_is_the_time_derivative_of_the_command(make_planar):
    rng = np.random.default_rng(4)
    mm = make_planar(2)
    law = R.ComputedTorque(mm, nh.controllers.VelocityGain())
    ref = _reference()
    q, nu = _states(rng, 1, mm)
    q, nu = q[0], nu[0]
    nu_dot = rng.normal(size=nu.shape)
    t = 0.7
    s = ref.sample(np.array([t - H, t, t + H]), mm.com_offset)
    qd = mm.kinematics(q, nu)
    plus = law.command(t + H, q + H * qd, nu + H * nu_dot, s[2])[0]
    minus = law.command(t - H, q - H * qd, nu - H * nu_dot, s[0])[0]
    _, rate = law.command(t, q, nu, s[1])
    np.testing.assert_allclose(rate, (plus - minus) / (2 * H), rtol=1e-6, atol=1e-6)


def test_bad_inputs_name_the_field(make_planar):
    mm = make_planar(2)
    vg = nh.controllers.VelocityGain()
    with pytest.raises(ValueError, match="kappa = -1"):
        R.RobustDampingWholeBody(mm, vg, kappa=-1.0)
    with pytest.raises(ValueError, match="parameter_bound"):
        R.SlidingModeWholeBody(mm, vg, parameter_bound=[1.0, 2.0])
    with pytest.raises(ValueError, match="3 joints for a 2-D task"):
        R.ComputedTorque(make_planar(3), vg)
    with pytest.raises(ValueError, match="kinematic"):
        R.AdaptiveWholeBody(mm)
    th = R.parameters(mm)
    th[2] = -1.0
    with pytest.raises(ValueError, match="link mass must be > 0"):
        R.with_parameters(mm, th)


def _robust_setup(rng, planar):
    mm = planar(2)
    delta = R.declared_parameter_bound(
        mm, relative=0.3, payload_mass=3.0, friction=0.2, coulomb=0.4
    )
    plants = [_plant(rng, mm, 0.3, 3.0) for _ in range(3)]
    return mm, delta, plants


@pytest.mark.slow
def test_robust_damping_rate_bound_holds_and_the_nominal_law_breaks_it(make_planar):
    """dW/dt <= -s^T K_D s + 1/(4 kappa) on admissible plants (the UUB statement), where the
    nominal law, under the same mismatch, exceeds that bound."""
    rng = np.random.default_rng(5)
    mm, delta, plants = _robust_setup(rng, make_planar)
    vg = nh.controllers.VelocityGain()
    kappa = 0.02
    law = R.RobustDampingWholeBody(mm, vg, parameter_bound=delta, kappa=kappa)
    nominal = R.ComputedTorque(mm, vg)
    ref = _reference()
    worst_robust, worst_nominal = -np.inf, -np.inf
    for plant in plants:
        for _ in range(4):
            q, nu = _states(rng, 1, mm)
            t = float(rng.uniform(0, 3))
            for ctrl in (law, nominal):
                s, _, W_dot, _ = _rates(plant, ctrl, t, q[0], nu[0], np.zeros(0), ref)
                excess = W_dot - (-s @ (law.K_D * s) + 1 / (4 * kappa))
                if ctrl is law:
                    worst_robust = max(worst_robust, excess)
                else:
                    worst_nominal = max(worst_nominal, excess)
    assert worst_robust <= 1e-5
    assert worst_nominal > 1.0


def test_sliding_mode_decreases_w_at_the_reaching_rate_outside_the_layer(make_planar):
    """Outside |s|_D > epsilon: dW/dt <= -s^T K_D s - eta |s|_D (the reaching condition)."""
    rng = np.random.default_rng(6)
    mm, delta, plants = _robust_setup(rng, make_planar)
    eta = 2.0
    law = R.SlidingModeWholeBody(
        mm, nh.controllers.VelocityGain(), parameter_bound=delta, eta=eta, epsilon=0.05
    )
    ref = _reference()
    checked = 0
    for plant in plants:
        for _ in range(4):
            q, nu = _states(rng, 1, mm)
            s, _, W_dot, _ = _rates(plant, law, float(rng.uniform(0, 3)), q[0], nu[0], [], ref)
            s_D = np.sqrt(np.sum(law.metric * s * s))
            if s_D > law.epsilon:
                checked += 1
                assert W_dot <= -s @ (law.K_D * s) - eta * s_D + 1e-5
    assert checked >= 8


def test_adaptive_lyapunov_rate_is_minus_the_damping(make_planar):
    """V = s^T M s / 2 + theta_err^T Gamma^-1 theta_err / 2 has dV/dt = -s^T K_D s exactly."""
    rng = np.random.default_rng(7)
    mm = make_planar(2)
    gains = rng.uniform(0.5, 2.0, 10)
    law = R.AdaptiveWholeBody(mm, nh.controllers.VelocityGain(), adaptation_gains=gains)
    ref = _reference()
    plant = _plant(rng, mm, 0.3, 3.0)
    theta = R.parameters(plant)
    for _ in range(4):
        q, nu = _states(rng, 1, mm)
        z = R.parameters(mm) * rng.uniform(0.8, 1.2, 10)
        s, _, W_dot, out = _rates(plant, law, float(rng.uniform(0, 3)), q[0], nu[0], z, ref)
        V_dot = W_dot - (theta - z) @ (out.z_dot / gains)
        assert abs(W_dot) > 1e-2  # each part moves; only their sum is fixed
        np.testing.assert_allclose(V_dot, -s @ (law.K_D * s), rtol=1e-6, atol=1e-6)


def test_neural_weights_obey_the_e_modification_bound(make_planar):
    """d|W|^2/dt <= 2 F |s| |W| (sqrt(n_c) - kappa_e |W|): the weights cannot grow past
    sqrt(n_c)/kappa_e, whatever the plant."""
    rng = np.random.default_rng(8)
    mm = make_planar(2)
    law = R.NeuralWholeBody(mm, nh.controllers.VelocityGain(), n_centres=16, kappa_e=0.5)
    ref = _reference().sample(np.array([0.4]), mm.com_offset)[0]
    q, nu = _states(rng, 6, mm)
    for scale in (0.1, 10.0, 100.0):  # inside and outside the bound
        z = scale * rng.normal(size=(6, law.n_states))
        out = law.output(0.4, q, nu, z, ref)
        s = np.linalg.norm(out.V_c - nu, axis=-1)
        W = np.linalg.norm(z, axis=-1)
        rate = 2 * np.sum(z * out.z_dot, axis=-1)
        bound = 2 * law.learning_rate * s * W * (np.sqrt(16) - law.kappa_e * W)
        assert np.all(rate <= bound + 1e-9 * np.abs(bound))
    assert np.all(rate < 0)  # beyond sqrt(n_c)/kappa_e = 8 the weights shrink


def test_laws_reduce_to_the_nominal_law(make_planar):
    """Zero bounds, zero weights, the model's own parameters: every law is computed_torque."""
    rng = np.random.default_rng(9)
    mm = make_planar(2)
    vg = nh.controllers.VelocityGain()
    ref = _reference().sample(np.array([1.0]), mm.com_offset)[0]
    q, nu = _states(rng, 3, mm)
    tau = R.ComputedTorque(mm, vg).output(1.0, q, nu, np.zeros((3, 0)), ref).tau
    for law in (
        R.RobustDampingWholeBody(mm, vg),
        R.AdaptiveWholeBody(mm, vg),
        R.NeuralWholeBody(mm, vg, n_centres=4),
    ):
        z = law.initial_state(3)
        if isinstance(law, R.NeuralWholeBody):
            z = np.zeros_like(z)
        np.testing.assert_allclose(law.output(1.0, q, nu, z, ref).tau, tau, atol=1e-10)
    assert set(R.ROBUST_LAWS) == {
        "computed_torque",
        "robust_damping",
        "sliding_mode",
        "adaptive",
        "neural",
    }
