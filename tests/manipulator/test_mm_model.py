"""Whole-body model: forward kinematics by hand, the Jacobian against finite differences, the
reduced form against the constrained (KKT) form, energy conservation and power balance."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import nonholo as nh
from nonholo.manipulator import MobileManipulator, Payload, PlanarArm, SpatialArm


def test_planar_forward_kinematics_by_hand(make_planar):
    mm = make_planar(2)
    # platform at (1, 2) heading +y; mount (0.2, 0.05) in the platform frame, yaw 0.3
    q = np.array([1.0, 2.0, np.pi / 2, np.pi / 2 - 0.3, -np.pi / 2])
    # mount point: (1, 2) + R(pi/2) (0.2, 0.05) = (1 - 0.05, 2 + 0.2)
    # link 1 points along pi/2 + 0.3 + (pi/2 - 0.3) = pi, link 2 along pi/2
    pts = mm.arm_points(q)
    expected = [[0.95, 2.2, 0.0], [0.95, 2.2, 0.0], [0.45, 2.2, 0.0], [0.45, 2.6, 0.0]]
    np.testing.assert_allclose(pts, expected, atol=1e-12)
    np.testing.assert_allclose(mm.ee_position(q), [0.45, 2.6, 0.0], atol=1e-12)
    R, _p = mm.ee_pose(q)
    np.testing.assert_allclose(R[:2, 0], [0.0, 1.0], atol=1e-12)  # last link's x axis


def test_spatial_forward_kinematics_matches_the_dh_product(make_spatial):
    mm = make_spatial()
    dh = [(0.0, np.pi / 2, 0.3, 0.0), (0.4, 0.0, 0.0, 0.1), (0.3, 0.0, 0.0, 0.0)]
    q = np.array([0.3, -0.7, 1.1, 0.4, -0.9, 0.6])

    def T(a, alpha, d, th):
        ct, st, ca, sa = np.cos(th), np.sin(th), np.cos(alpha), np.sin(alpha)
        return np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0, sa, ca, d],
                [0, 0, 0, 1],
            ]
        )

    from nonholo.manipulator.arm import rotation_rpy

    th = q[2]
    X = np.eye(4)
    X[:3, :3] = rotation_rpy((0, 0, th))
    X[:3, 3] = (q[0], q[1], 0.0)
    XM = np.eye(4)
    XM[:3, :3] = rotation_rpy((0.1, -0.2, 0.4))
    XM[:3, 3] = (0.2, 0.05, 0.3)
    X = X @ XM
    for (a, alpha, d, off), qi in zip(dh, q[3:], strict=True):
        X = X @ T(a, alpha, d, qi + off)
    np.testing.assert_allclose(mm.ee_position(q), X[:3, 3], atol=1e-12)


def _random_state(mm: MobileManipulator, rng: np.random.Generator, n: int = 5):
    q = rng.uniform(-2, 2, size=(n, mm.n_q))
    nu = rng.uniform(-1.5, 1.5, size=(n, mm.n_nu))
    return q, nu


def test_whole_body_jacobian_against_finite_differences(robot, rng):
    q, nu = _random_state(robot, rng)
    J = robot.jacobian(q)
    h = 1e-6
    qd = robot.kinematics(q, nu)
    fd = (robot.ee_position(q + h * qd) - robot.ee_position(q - h * qd)) / (2 * h)
    np.testing.assert_allclose(np.einsum("...ij,...j->...i", J, nu), fd, atol=1e-8)


def test_jacobian_drift_against_finite_differences(robot, rng):
    q, nu = _random_state(robot, rng)
    h = 1e-5
    qd = robot.kinematics(q, nu)
    # d/dt (J(q) nu) at fixed nu, along q_dot = S nu
    Jp = np.einsum("...ij,...j->...i", robot.jacobian(q + h * qd), nu)
    Jm = np.einsum("...ij,...j->...i", robot.jacobian(q - h * qd), nu)
    np.testing.assert_allclose(robot.ee_acceleration_drift(q, nu), (Jp - Jm) / (2 * h), atol=1e-7)


def test_planar_two_link_manipulability_is_l1_l2_sin_q2(make_planar, rng):
    mm = make_planar(2)
    q = rng.uniform(-3, 3, size=(7, 5))
    np.testing.assert_allclose(
        mm.manipulability(q), 0.5 * 0.4 * np.abs(np.sin(q[:, 4])), atol=1e-12
    )


def test_null_space_annihilates_the_constraint(robot, rng):
    q, nu = _random_state(robot, rng)
    AS = robot.constraint_matrix(q) @ robot.null_space(q)
    np.testing.assert_allclose(AS, 0.0, atol=1e-15)
    np.testing.assert_allclose(robot.constraint_residual(q, robot.kinematics(q, nu)), 0, atol=1e-15)


def test_reduced_mass_matrix_is_symmetric_positive_definite(robot, rng):
    q, _ = _random_state(robot, rng)
    M = robot.reduced_mass_matrix(q)
    np.testing.assert_allclose(M, np.swapaxes(M, -1, -2), atol=1e-13)
    assert np.all(np.linalg.eigvalsh(M) > 0)


@pytest.mark.parametrize("friction", [0.0, 0.3])
def test_reduced_form_equals_the_multiplier_form(make_planar, make_spatial, rng, friction):
    for mm in (make_planar(3, friction=friction), make_spatial(friction=friction)):
        q, nu = _random_state(mm, rng)
        tau = rng.normal(size=(5, mm.n_nu))
        qd = mm.kinematics(q, nu)
        q_ddot, lam = mm.constrained_dynamics(q, qd, tau)
        nu_dot = mm.forward_dynamics(q, nu, tau)
        via_reduced = np.einsum("...ij,...j->...i", mm.null_space(q), nu_dot) + np.einsum(
            "...ij,...j->...i", mm.null_space_rate(q, nu), nu
        )
        np.testing.assert_allclose(via_reduced, q_ddot, atol=1e-10)
        np.testing.assert_allclose(mm.constraint_force(q, nu, tau), lam, atol=1e-9)
        np.testing.assert_allclose(mm.inverse_dynamics(q, nu, nu_dot), tau, atol=1e-10)


def test_reduced_dynamics_agrees_with_its_parts(robot, rng):
    q, nu = _random_state(robot, rng)
    M_t, b_t = robot.reduced_dynamics(q, nu)
    np.testing.assert_allclose(M_t, robot.reduced_mass_matrix(q), atol=1e-13)
    np.testing.assert_allclose(b_t, robot.reduced_bias(q, nu), atol=1e-12)


@pytest.mark.slow
def test_energy_is_conserved_without_input(robot, rng, rk4):
    """No torque, no friction: kinetic (+ potential, with gravity) energy stays constant."""
    q0, nu0 = _random_state(robot, rng, n=3)
    nq = robot.n_q
    zero = np.zeros((3, robot.n_nu))

    def f(x):
        q, nu = x[:, :nq], x[:, nq:]
        return np.concatenate([robot.kinematics(q, nu), robot.forward_dynamics(q, nu, zero)], 1)

    xs = rk4(f, np.concatenate([q0, nu0], 1), 1e-3, 1000)
    E = robot.energy(xs[..., :nq], xs[..., nq:])
    scale = np.abs(E[0]) + robot.kinetic_energy(q0, nu0)
    assert np.max(np.abs(E - E[0]) / scale) < 1e-9
    # and the motion really was not trivial: the platform moved, the joints swung
    assert np.min(np.abs(xs[-1, :, :nq] - xs[0, :, :nq]).max(axis=1)) > 0.1
    if robot.gravity and isinstance(robot.arm, SpatialArm):
        pe = robot.potential_energy(xs[..., :nq])
        assert np.ptp(pe, axis=0).min() > 1e-2  # energy was exchanged with gravity


@pytest.mark.slow
def test_power_balance_with_input_and_friction(make_planar, make_spatial, rng, rk4):
    """E(T) - E(0) equals the integral of input power minus friction power."""
    loaded = dataclasses.replace(
        make_planar(2, friction=0.2), joint_friction=0.3, joint_coulomb=(0.5, 0.2),
        joint_coulomb_width=0.2, payload=Payload(1.5, (0.05, 0.02, 0.0), (0.0, 0.0, 0.01)),
    )  # fmt: skip
    for mm in (make_planar(3, friction=0.4), make_spatial(friction=0.4), loaded):
        q0, nu0 = _random_state(mm, rng, n=3)
        nq, nn = mm.n_q, mm.n_nu
        tau0 = rng.normal(size=(3, nn))

        def f(x, mm=mm, nq=nq, nn=nn, tau0=tau0):
            q, nu, t = x[:, :nq], x[:, nq : nq + nn], x[:, -1:]
            tau = tau0 * np.cos(3 * t)
            p = mm.input_power(nu, tau) - mm.friction_power(nu)
            return np.concatenate(
                [
                    mm.kinematics(q, nu),
                    mm.forward_dynamics(q, nu, tau),
                    p[:, None],
                    np.ones_like(t),
                ],
                1,
            )

        x0 = np.concatenate([q0, nu0, np.zeros((3, 2))], 1)
        xs = rk4(f, x0, 1e-3, 800)
        E = mm.energy(xs[..., :nq], xs[..., nq : nq + nn])
        work = xs[..., nq + nn]
        np.testing.assert_allclose(E - E[0], work, atol=1e-8 * np.abs(E).max())
        assert np.abs(work[-1]).max() > 0.1  # the input did real work


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            {"lengths": [0.5, 0.0], "masses": [1, 1]},
            r"lengths\[1\] = 0.0: a link length must be > 0",
        ),
        (
            {"lengths": [0.5, 0.4], "masses": [1, -2]},
            r"masses\[1\] = -2.0: a link mass must be > 0",
        ),
        ({"lengths": [0.5], "masses": [1], "inertias": [0]}, r"inertias\[0\] = 0.0: .*> 0"),
        (
            {"lengths": [0.5, 0.4], "masses": [1]},
            r"masses has 1 entries: must have one per link \(2\)",
        ),
        ({"lengths": [], "masses": []}, r"lengths = \[\]: must be a non-empty list"),
        ({"lengths": [0.5, float("nan")], "masses": [1, 1]}, r"lengths\[1\] = nan: must be finite"),
        (
            {"lengths": [0.5], "masses": [1], "joint_limits": [[1, -1]]},
            r"joint_limits\[0\].*lower < upper",
        ),
    ],
)
def test_bad_planar_arms_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PlanarArm(**kwargs)


@pytest.mark.parametrize(
    ("joint", "message"),
    [
        ({"mass": -1.0}, r"joints\[1\]: mass = -1.0: a link mass must be > 0"),
        ({"inertia": (0.1, -0.1, 0.1)}, r"joints\[1\]: inertia = .*must be positive definite"),
        ({"inertia": [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]}, r"joints\[1\]: .*must be symmetric"),
        ({"inertia": (0.1, 0.1)}, r"joints\[1\]: inertia = .*must be 3 \(principal\)"),
        ({"axis": (0, 0, 0)}, r"joints\[1\]: axis = .*must not be zero"),
        ({"com": (0, 1)}, r"joints\[1\]: com = .*3 real numbers"),
        ({"colour": "red"}, r"joints\[1\]: .*colour"),
    ],
)
def test_bad_spatial_joints_are_refused(joint, message):
    with pytest.raises(ValueError, match=message):
        SpatialArm(joints=[{}, joint])


def test_bad_mobile_manipulators_are_refused():
    plat = nh.Platform(nh.PlatformParams())
    arm = PlanarArm()
    with pytest.raises(ValueError, match=r"platform\.model = 'paper'"):
        MobileManipulator(nh.Platform(nh.PlatformParams(), model="paper"), arm)
    with pytest.raises(ValueError, match="roll and pitch must be 0"):
        MobileManipulator(plat, arm, mount=(0, 0, 0, 0.1, 0, 0))
    with pytest.raises(ValueError, match=r"mount = .*\(x, y, yaw\)"):
        MobileManipulator(plat, arm, mount=(0, 0))
    with pytest.raises(ValueError, match=r"gravity = -1\.0: must be a finite number >= 0"):
        MobileManipulator(plat, arm, gravity=-1.0)
    with pytest.raises(ValueError, match="arm = 'arm': must be a PlanarArm"):
        MobileManipulator(plat, "arm")
    with pytest.raises(ValueError, match="per-robot parameter arrays"):
        MobileManipulator(nh.Platform(nh.PlatformParams(mass=[1.0, 2.0])), arm)
    with pytest.raises(ValueError, match=r"inertias\[1\] = .*positive definite"):
        SpatialArm.from_dh([(0, 0, 0, 0)] * 2, [1, 1], [(0, 0, 0)] * 2, [(1, 1, 1), (1, 0, 1)])


def test_a_point_payload_is_the_last_link_made_heavier(make_planar, rng):
    """A point mass at the tool tip gives the planar arm whose last link has the merged
    mass, centre and (parallel-axis) inertia: the same whole-body mass matrix and bias."""
    mm = make_planar(2)
    arm = mm.arm
    m2, c2, I2, L2, mp = 1.2, 0.17, 0.03, 0.4, 0.8
    m = m2 + mp
    c = (m2 * c2 + mp * L2) / m
    inertia = I2 + m2 * (c2 - c) ** 2 + mp * (L2 - c) ** 2
    merged = PlanarArm(lengths=[0.5, L2], masses=[2.0, m], com=[0.22, c], inertias=[0.05, inertia])
    heavy = dataclasses.replace(mm, arm=merged)
    loaded = dataclasses.replace(mm, payload=Payload(mp))
    assert loaded.arm is arm  # the user's arm is unchanged; the dynamics carries the load
    q = rng.uniform(-2, 2, (6, mm.n_q))
    nu = rng.uniform(-2, 2, (6, mm.n_nu))
    for a, b in zip(loaded.reduced_dynamics(q, nu), heavy.reduced_dynamics(q, nu), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    assert not np.allclose(mm.reduced_mass_matrix(q), loaded.reduced_mass_matrix(q))


def test_bad_payload_and_joint_friction_are_refused(make_planar):
    mm = make_planar(2)
    with pytest.raises(ValueError, match=r"payload mass = -1\.0: must be a finite number >= 0"):
        Payload(-1.0)
    with pytest.raises(ValueError, match=r"joint_friction = .*: must be finite and >= 0"):
        dataclasses.replace(mm, joint_friction=(-0.1, 0.0))
    with pytest.raises(ValueError, match=r"joint_coulomb_width = 0\.0: must be a finite number > 0"):
        dataclasses.replace(mm, joint_coulomb_width=0.0)
