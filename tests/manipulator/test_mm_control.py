"""Closed loop: on the nominal model the end-effector error follows the analytic solution of
e'' + kd e' + kp e = 0, the platform's velocity error decays as exp(-k4 t); without interaction
compensation it does not; batches reproduce single runs; joint limits are reported."""

from __future__ import annotations

import numpy as np
import pytest

import nonholo as nh
from nonholo.manipulator.controllers import (
    DecentralizedTracking,
    WholeBodyIOL,
    max_manipulability_posture,
)
from nonholo.manipulator.references import EECircle, EEWaypoints, WholeBodyReference

KP, KD = 25.0, 10.0  # critically damped, double pole at -5


def _analytic(t: np.ndarray, e0: np.ndarray, de0: np.ndarray) -> np.ndarray:
    """Solution of e'' + 10 e' + 25 e = 0: (e0 + (de0 + 5 e0) t) exp(-5 t)."""
    return (e0 + (de0 + 5 * e0) * t[:, None]) * np.exp(-5 * t)[:, None]


def _circle_reference(mm) -> WholeBodyReference:
    return WholeBodyReference(
        EECircle(center=(0.95, 0.05, 0.3), radius=0.15, period=3.0, drift=(0.3, 0, 0)),
        nh.references.Line(speed=0.3),
    )


def _error_trajectory(res, mm):
    k = mm.task_dim
    e = res.ee_ref[..., :k] - res.ee[..., :k]
    q0, nu0 = res.q_full[0], res.nu[0]
    de0 = res.reference.end_effector.sample(0.0).p_dot[:k] - (mm.jacobian(q0) @ nu0)[:k]
    return e, e[0], de0


@pytest.mark.slow
@pytest.mark.parametrize("which", ["planar3", "spatial"])
def test_whole_body_iol_error_follows_the_linear_error_dynamics(make_planar, make_spatial, which):
    mm = make_planar(3) if which == "planar3" else make_spatial()
    law = WholeBodyIOL(mm, kp=KP, kd=KD)
    q0 = np.concatenate([[0.0, 0.1, 0.2], 0.6 * np.ones(mm.n_joints)])
    nu0 = np.concatenate([[0.2, -0.1], 0.3 * np.ones(mm.n_joints)])
    res = nh.simulate(mm, law, _circle_reference(mm), q0, nu0, t_final=2.0, dt=5e-3)
    e, e0, de0 = _error_trajectory(res, mm)
    assert np.linalg.norm(e0) > 0.1  # a real initial error
    np.testing.assert_allclose(e, _analytic(res.t, e0, de0), atol=1e-7)
    assert res.metrics["max_constraint_residual"] < 1e-12


@pytest.mark.slow
def test_decentralized_law_decouples_platform_and_arm(make_planar):
    mm = make_planar(2)
    law = DecentralizedTracking(
        mm, kinematic=nh.controllers.VelocityGain(), k4=4.0, kp=KP, kd=KD, posture=(0.0, 1.5)
    )
    ref = WholeBodyReference(
        EECircle(center=(0.75, 0.0), radius=0.15, period=3.0, drift=(0.3, 0, 0)),
        nh.references.Line(speed=0.3),
    )
    q0, nu0 = (0.0, -0.05, 0.1, -0.4, 1.4), (0.1, 0.0, 0.0, 0.0)
    res = nh.simulate(mm, law, ref, q0, nu0, t_final=2.0, dt=5e-3)
    e, e0, de0 = _error_trajectory(res, mm)
    np.testing.assert_allclose(e, _analytic(res.t, e0, de0), atol=1e-7)
    # the platform's torque loop: V_c - V = (V_c - V)(0) exp(-k4 t) exactly
    dV = res.V_c[:, :2] - res.V
    assert np.abs(dV[0]).max() > 0.05
    np.testing.assert_allclose(dV, dV[0] * np.exp(-4.0 * res.t)[:, None], atol=1e-8)
    # and the platform converges to its cart: the velocity-gain law's H decreases
    assert res.metrics["base_final_position_error"] < 0.5 * res.metrics["base_max_position_error"]


@pytest.mark.slow
def test_without_compensation_the_interaction_shows(make_planar):
    mm = make_planar(2)
    ref = WholeBodyReference(
        EECircle(center=(0.75, 0.0), radius=0.15, period=3.0, drift=(0.3, 0, 0)),
        nh.references.Line(speed=0.3),
    )
    runs = {}
    for comp in (True, False):
        law = DecentralizedTracking(
            mm,
            kinematic=nh.controllers.VelocityGain(),
            k4=4.0,
            posture=(0.0, 1.5),
            compensate=comp,
        )
        runs[comp] = nh.simulate(mm, law, ref, (0.0, 0.0, 0.0, -0.3, 1.5), t_final=3.0, dt=5e-3)
    late = runs[True].t > 2.5
    err_c, err_u = runs[True].ee_error[late], runs[False].ee_error[late]
    # compensated: the error decays as (e0 + (de0 + 5 e0) t) exp(-5 t), about 1e-5 by now
    assert err_c.max() < 1e-4
    # uncompensated: the interaction keeps forcing the error
    assert err_u.min() > 10 * err_c.max()


@pytest.mark.slow
def test_batch_reproduces_single_runs_and_converges_from_a_grid(make_planar):
    mm = make_planar(2)
    ref = WholeBodyReference(EEWaypoints(points=[(0.6, 0.3), (1.6, -0.2)], speed=1.0))
    law = WholeBodyIOL(mm)
    grid = np.array(
        [[x, y, th, 0.2, 1.2] for x in (-0.2, 0.2) for y in (-0.2, 0.2) for th in (-0.5, 0.5)]
    )
    batch = nh.simulate(mm, law, ref, grid, t_final=3.0, dt=2e-2)
    assert batch.ee.shape == (8, 151, 3)
    assert batch.arm_points.shape == (8, 151, 4, 3)
    assert np.all(batch.metrics["ee_final_error"] < 1e-3)
    one = nh.simulate(mm, law, ref, grid[5], t_final=3.0, dt=2e-2)
    np.testing.assert_allclose(batch.q_full[5], one.q_full, atol=1e-12)


@pytest.mark.slow
def test_reach_beyond_the_workspace_moves_the_base(make_planar):
    mm = make_planar(2)
    goal = (3.0, 1.0)
    ref = WholeBodyReference(EEWaypoints(points=[(0.6, 0.3), goal], speed=0.8))
    res = nh.simulate(mm, WholeBodyIOL(mm), ref, (0.0, 0.0, 0.0, 0.2, 1.2), t_final=8.0, dt=1e-2)
    assert np.hypot(*goal) > mm.arm.reach + 1.0  # out of reach from the start
    assert res.metrics["ee_final_error"] < 1e-3
    assert np.hypot(*(res.q[-1, :2] - res.q[0, :2])) > 1.5
    # the null-space term brought the arm back to its preferred, high-manipulability posture
    w_max = mm.manipulability(np.concatenate([np.zeros(3), max_manipulability_posture(mm)]))
    assert res.manipulability[-1] > 0.9 * w_max


@pytest.mark.slow
def test_joint_limits_are_reported(make_planar):
    from nonholo.manipulator import MobileManipulator, PlanarArm

    base = make_planar(2)
    ref = WholeBodyReference(EEWaypoints(points=[(0.6, 0.3), (1.6, -0.2)], speed=0.6))
    out = {}
    # the preferred posture q2 = 1.57 lies beyond the tight upper limit 1.4
    for lim in ([[-3, 3], [-3, 3]], [[-3, 3], [0.9, 1.4]]):
        arm = PlanarArm(
            lengths=base.arm.lengths,
            masses=base.arm.masses,
            com=base.arm.com,
            inertias=base.arm.link_inertias,
            joint_limits=lim,
        )
        mm = MobileManipulator(base.platform, arm, base.mount)
        law = WholeBodyIOL(mm, posture=(0.0, 1.57))
        res = nh.simulate(mm, law, ref, (0, 0, 0, 0.2, 1.2), t_final=3.0, dt=1e-2)
        out[lim[1][0]] = res.metrics
    assert out[-3]["joint_limits_respected"] is True
    assert out[-3]["max_joint_limit_violation"] == 0.0
    assert out[0.9]["joint_limits_respected"] is False
    assert out[0.9]["max_joint_limit_violation"] > 0.01
    assert 0.0 <= out[0.9]["first_joint_limit_violation_time"] <= 3.0


def test_bad_closed_loop_arguments(make_planar):
    mm = make_planar(2)
    ref = WholeBodyReference(EEWaypoints(points=[(0.6, 0.3), (1.6, -0.2)]))
    law = WholeBodyIOL(mm)
    with pytest.raises(ValueError, match=r"q0 = \(0, 0, 0\): must have 5 entries on its last axis"):
        nh.simulate(mm, law, ref, (0, 0, 0), t_final=1.0, dt=0.01)
    with pytest.raises(ValueError, match=r"method = 'dop853': .* 'rk4' only"):
        nh.simulate(mm, law, ref, np.zeros(5), t_final=1.0, dt=0.01, method="dop853")
    with pytest.raises(ValueError, match="must be a WholeBodyReference"):
        nh.simulate(mm, law, nh.references.Circle(), np.zeros(5), t_final=1.0, dt=0.01)
    with pytest.raises(ValueError, match=r"kp = -1\.0: must be > 0"):
        WholeBodyIOL(mm, kp=-1.0)
    with pytest.raises(ValueError, match=r"weights = .*: must be 4 finite numbers > 0"):
        WholeBodyIOL(mm, weights=[1, 1, 0, 1])
    with pytest.raises(ValueError, match=r"posture = .*: must be 2 finite joint angles"):
        WholeBodyIOL(mm, posture=[0.0])
    with pytest.raises(ValueError, match="needs a reference cart"):
        law2 = DecentralizedTracking(mm, kinematic=nh.controllers.VelocityGain(), posture=(0, 1))
        nh.simulate(mm, law2, ref, np.zeros(5), t_final=0.1, dt=0.01)


@pytest.mark.slow
def test_kernel_and_numpy_loops_agree(make_spatial):
    mm = make_spatial()
    law = WholeBodyIOL(mm)
    q0 = np.concatenate([[0.0, 0.1, 0.2], 0.6 * np.ones(mm.n_joints)])
    runs = [
        nh.simulate(mm, law, _circle_reference(mm), q0, t_final=0.5, dt=1e-2, fast=fast)
        for fast in (True, False)
    ]
    assert runs[0].info["kernel"] == "compiled" and runs[1].info["kernel"] == "numpy"
    np.testing.assert_allclose(runs[0].q_full, runs[1].q_full, atol=1e-10)
    np.testing.assert_allclose(runs[0].tau, runs[1].tau, atol=1e-10)


def test_a_diverging_loop_raises_simulation_error(make_planar):
    mm = make_planar(2)
    law = WholeBodyIOL(mm, kp=1e306, kd=1e306)
    ref = WholeBodyReference(EEWaypoints(points=[(0.6, 0.3), (1.6, -0.2)]))
    with pytest.raises(nh.SimulationError, match=r"non-finite at t = .* of robot 0") as info:
        nh.simulate(mm, law, ref, (0, 0, 0, 0.2, 1.2), t_final=1.0, dt=1e-2)
    assert info.value.quantity in ("q", "nu", "tau")


def test_zero_order_hold_keeps_the_torques_over_each_period(make_planar):
    mm = make_planar(2)
    ref = WholeBodyReference(EEWaypoints(points=[(0.6, 0.3), (1.6, -0.2)], speed=1.0))
    res = nh.simulate(
        mm, WholeBodyIOL(mm), ref, (0, 0, 0, 0.2, 1.2), t_final=3.0, dt=5e-3, control_period=0.02
    )
    tau = res.tau[:-1].reshape(-1, 4, mm.n_nu)  # 4 steps a period
    np.testing.assert_array_equal(tau, np.repeat(tau[:, :1], 4, axis=1))
    assert np.abs(np.diff(tau[:, 0], axis=0)).max() > 0  # and they change between periods
    assert res.metrics["ee_final_error"] < 1e-2  # a 50 Hz digital loop still tracks


@pytest.mark.slow
def test_nonideal_loop_compiled_equals_numpy_and_the_unknown_payload_shows(make_planar):
    """A plant with joint friction, joint torque limits, a wheel disturbance and a payload the
    controller does not know: the compiled loop equals the numpy loop (1e-10), and these
    terms act (the end effector ends millimetres off the exact-model run's, whose error
    obeys the linear error dynamics)."""
    from nonholo.manipulator import DisturbedManipulator, Payload

    model = make_planar(2, friction=0.1)
    common = {f: getattr(model, f) for f in ("platform", "arm", "mount", "gravity")}
    plant = DisturbedManipulator(
        **common, payload=Payload(2.0), joint_friction=0.2, joint_coulomb=0.3,
        joint_torque_limit=30.0,
        wheel_disturbance=nh.models.TorqueDisturbance("sinusoid", (0.5, -0.5), frequency=0.5),
    )  # fmt: skip
    law = WholeBodyIOL(model, kp=25.0, kd=10.0, posture=(0.3, 1.2))
    ref = _circle_reference(model)
    q0 = np.array([0.0, 0.0, 0.0, 0.3, 1.2])
    runs = [
        nh.simulate(plant, law, ref, q0, t_final=0.6, dt=1e-2, fast=fast) for fast in (True, False)
    ]
    assert runs[0].info["kernel"] == "compiled" and runs[1].info["kernel"] == "numpy"
    np.testing.assert_allclose(runs[0].q_full, runs[1].q_full, atol=1e-10)
    np.testing.assert_allclose(runs[0].tau, runs[1].tau, atol=1e-10)
    exact = nh.simulate(model, law, ref, q0, t_final=0.6, dt=1e-2)
    assert np.abs(runs[0].ee_error[-1] - exact.ee_error[-1]).max() > 1e-3
