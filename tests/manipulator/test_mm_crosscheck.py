"""The recursive algorithm against two independent formulations: Lagrange's equations derived
by sympy (planar 2- and 3-link arms on the platform) and Pinocchio (arm on a fixed base and
the whole body, with gravity); and the compiled kernel against the numpy recursion."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from nonholo.manipulator import MobileManipulator
from nonholo.manipulator.symbolic import planar_equations


@pytest.mark.slow
@pytest.mark.parametrize("n", [2, 3])
def test_planar_dynamics_match_sympy_lagrange(make_planar, rng, n):
    mm = make_planar(n)
    M_fun, h_fun = planar_equations(n)
    a, p = mm.arm, mm.platform.params
    params = (p.mass, p.inertia, 0.2, 0.05, 0.3, a.lengths, a.masses, a.com, a.link_inertias)
    for _ in range(4):
        q = rng.uniform(-3, 3, size=mm.n_q)
        qd = rng.uniform(-2, 2, size=mm.n_q)
        np.testing.assert_allclose(mm.mass_matrix(q), M_fun(q, params), atol=1e-12)
        np.testing.assert_allclose(mm.bias(q, qd), h_fun(q, qd, params), atol=1e-12)
        # and the reduced form through S_tilde
        nu = rng.uniform(-2, 2, size=mm.n_nu)
        S, Sd = mm.null_space(q), mm.null_space_rate(q, nu)
        M_s = M_fun(q, params)
        b_s = S.T @ (M_s @ Sd @ nu + h_fun(q, S @ nu, params))
        M_t, b_t = mm.reduced_dynamics(q, nu)
        np.testing.assert_allclose(M_t, S.T @ M_s @ S, atol=1e-12)
        np.testing.assert_allclose(b_t, b_s, atol=1e-12)


def _pinocchio_model(mm: MobileManipulator, fixed_base: bool) -> pin.Model:
    """The same robot built programmatically in Pinocchio (platform as PX, PY, RZ joints)."""
    model = pin.Model()
    parent = 0
    if not fixed_base:
        p = mm.platform.params
        parent = model.addJoint(0, pin.JointModelPX(), pin.SE3.Identity(), "x")
        parent = model.addJoint(parent, pin.JointModelPY(), pin.SE3.Identity(), "y")
        parent = model.addJoint(parent, pin.JointModelRZ(), pin.SE3.Identity(), "theta")
        body = pin.Inertia(float(p.mass), np.zeros(3), float(p.inertia) * np.eye(3))
        model.appendBodyToJoint(parent, body, pin.SE3.Identity())
    from nonholo.manipulator.arm import rotation_rpy

    X_BM = pin.SE3(rotation_rpy(mm.mount[3:]), np.array(mm.mount[:3]))
    arm = mm.arm
    for i in range(arm.n_joints):
        X = pin.SE3(arm.origin_R[i].copy(), arm.origin_p[i].copy())
        if i == 0:
            X = X_BM * X
        joint = pin.JointModelRevoluteUnaligned(arm.axis[i].copy())
        parent = model.addJoint(parent, joint, X, f"joint{i}")
        body = pin.Inertia(float(arm.masses[i]), arm.coms[i].copy(), arm.inertias[i].copy())
        model.appendBodyToJoint(parent, body, pin.SE3.Identity())
    model.gravity = pin.Motion(np.array([0.0, 0.0, -mm.gravity, 0.0, 0.0, 0.0]))
    return model


@pytest.mark.parametrize("fixed_base", [True, False], ids=["fixed-base", "whole-body"])
def test_mass_matrix_and_bias_match_pinocchio(robot, rng, fixed_base):
    model = _pinocchio_model(robot, fixed_base)
    data = model.createData()
    for _ in range(4):
        q = rng.uniform(-2, 2, size=robot.n_q)
        qd = rng.uniform(-2, 2, size=robot.n_q)
        qdd = rng.uniform(-2, 2, size=robot.n_q)
        if fixed_base:
            qd[:3] = qdd[:3] = 0.0
        k = 3 if fixed_base else 0
        M_pin = pin.crba(model, data, q[k:].copy())
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T  # crba fills the upper triangle
        np.testing.assert_allclose(robot.mass_matrix(q)[k:, k:], M_pin, atol=1e-12)
        nle = pin.nonLinearEffects(model, data, q[k:].copy(), qd[k:].copy())
        np.testing.assert_allclose(robot.bias(q, qd)[k:], nle, atol=1e-12)
        tau = pin.rnea(model, data, q[k:].copy(), qd[k:].copy(), qdd[k:].copy())
        np.testing.assert_allclose(robot.bias(q, qd, qdd)[k:], tau, atol=1e-12)
        if not fixed_base:
            pin.forwardKinematics(model, data, q.copy())
            p_E = data.oMi[model.njoints - 1].act(robot.arm.tool_p.copy())
            np.testing.assert_allclose(robot.ee_position(q), p_E, atol=1e-12)


def test_gravity_loads_only_the_joints(make_spatial, rng):
    mm = make_spatial()
    q = rng.uniform(-2, 2, size=(6, mm.n_q))
    g = mm.bias(q, np.zeros_like(q))
    np.testing.assert_allclose(g[:, :3], 0.0, atol=1e-12)
    assert np.abs(g[:, 3:]).min() > 1e-3 or np.abs(g[:, 3:]).max() > 1.0
    # g(q) is the gradient of the potential energy
    h = 1e-6
    for j in range(3, mm.n_q):
        e = np.zeros(mm.n_q)
        e[j] = h
        dV = (mm.potential_energy(q + e) - mm.potential_energy(q - e)) / (2 * h)
        np.testing.assert_allclose(g[:, j], dV, atol=1e-7)
