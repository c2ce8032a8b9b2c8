"""python-control adapter: linearisation in error coordinates, and responses against simulate."""

from __future__ import annotations

import numpy as np
import pytest

import nonholo as nh
from nonholo.controllers.linear import linearised_error_dynamics
from nonholo.interop.control import (
    controller_system,
    error_system,
    kinematic_system,
    platform_system,
)
from testdeps import require

ct = require("control")

V_R, W_R = 2.5, 1.0
LAW = nh.controllers.VelocityGain(k1=2.0, k2=3.0, ky=1.5)
REF = nh.references.Circle(v=V_R, omega=W_R, start=(0.3, -0.2, 0.4))
# control.linearize differentiates forward with step EPS: its error is at most
# EPS/2 * max|f''| (second derivatives of the closed loop are O(10) here) plus rounding
EPS = 1e-7
JAC_TOL = 2e-6


def analytic_closed_loop(k1: float, k2: float, ky: float) -> np.ndarray:
    """Jacobian at e = 0 of Eq. (13) with the law (14) substituted, by hand.

    e1' = w e2 - v + v_r cos e3, e2' = -w e1 + v_r sin e3, e3' = w_r - w with
    v = k1 e1 + v_r cos e3, w = w_r + ky v_r e2 + k2 v_r sin e3.
    """
    return np.array(
        [
            [-k1, W_R, 0.0],  # d/de1 (-k1 e1), d/de2 (w e2) = w_r, d/de3 cancels
            [-W_R, 0.0, V_R],  # d/de1 (-w e1) = -w_r, d/de3 (v_r sin e3) = v_r
            [0.0, -ky * V_R, -k2 * V_R],  # -dw/de
        ]
    )


def test_analytic_jacobian_is_a_plus_bk_of_the_linear_module() -> None:
    A, B = linearised_error_dynamics(V_R, W_R)
    K = np.array([[LAW.k1, 0.0, 0.0], [0.0, LAW.ky * V_R, LAW.k2 * V_R]])  # d(V - V_r)/de at 0
    np.testing.assert_allclose(A + B @ K, analytic_closed_loop(LAW.k1, LAW.k2, LAW.ky), atol=0)


@pytest.mark.parametrize("d", [0.0, 0.3])
def test_closed_loop_linearised_along_the_circle_is_the_error_jacobian(d: float) -> None:
    """Linearise the world-frame closed loop on the reference and move to error coordinates.

    At e = 0 the axle midpoints coincide, and (12) gives de = -T dq with
    T = [[c, s, 0], [-s, c, -d], [0, 0, 1]] at theta_r; T' = w_r [[-s, c, 0], [-c, -s, 0], 0].
    So de' = (T' T^-1 + T J T^-1) de: a constant matrix (the error dynamics are autonomous)
    though J and T depend on t.
    """
    loop = ct.interconnect(
        [
            kinematic_system(nh.KinematicPlatform(com_offset=d)),
            controller_system(LAW, REF, com_offset=d),
        ],
        inputs=[],
        outputs=["x", "y", "theta"],
    )
    expected = analytic_closed_loop(LAW.k1, LAW.k2, LAW.ky)
    for t in (0.0, 1.3, 4.7):
        q_r = REF.sample(t, d).q_r
        lin = ct.linearize(loop, q_r, [], t=t, eps=EPS)
        c, s = np.cos(q_r[2]), np.sin(q_r[2])
        T = np.array([[c, s, 0.0], [-s, c, -d], [0.0, 0.0, 1.0]])
        T_dot = W_R * np.array([[-s, c, 0.0], [-c, -s, 0.0], [0.0, 0.0, 0.0]])
        Ti = np.linalg.inv(T)
        A_e = T_dot @ Ti + T @ lin.A @ Ti
        np.testing.assert_allclose(A_e, expected, atol=JAC_TOL)
        eig = np.sort_complex(np.linalg.eigvals(A_e))
        np.testing.assert_allclose(eig, np.sort_complex(np.linalg.eigvals(expected)), atol=1e-5)
        assert np.all(eig.real < 0)  # the linearised tracking error is exponentially stable


def test_error_system_linearises_to_the_linear_module_and_closes_the_loop() -> None:
    err = error_system(V_R, W_R)
    lin = ct.linearize(err, np.zeros(3), [V_R, W_R], eps=EPS)
    A, B = linearised_error_dynamics(V_R, W_R)
    np.testing.assert_allclose(lin.A, A, atol=JAC_TOL)
    np.testing.assert_allclose(lin.B, B, atol=JAC_TOL)
    V_r = np.array([V_R, W_R])
    law = ct.nlsys(
        None,
        lambda t, x, u, p: LAW.law(u, V_r),  # Eq. (14) in error coordinates
        inputs=["e1", "e2", "e3"],
        outputs=["v", "w"],
        name="law",
    )
    loop = ct.interconnect([err, law], inputs=[], outputs=["e1", "e2", "e3"])
    A_cl = ct.linearize(loop, np.zeros(3), [], eps=EPS).A
    np.testing.assert_allclose(A_cl, analytic_closed_loop(LAW.k1, LAW.k2, LAW.ky), atol=JAC_TOL)


@pytest.mark.slow
def test_kinematic_loop_response_equals_simulate() -> None:
    q0 = np.array([-1.0, -1.0, 0.0])
    tol = {"rtol": 1e-10, "atol": 1e-12}
    res = nh.simulate(
        nh.KinematicPlatform(), LAW, REF, q0=q0, t_final=4.0, dt=0.02, method="dop853", **tol
    )
    loop = ct.interconnect(
        [kinematic_system(nh.KinematicPlatform()), controller_system(LAW, REF)],
        inputs=[],
        outputs=["x", "y", "theta", "v", "w"],
    )
    resp = ct.input_output_response(
        loop, res.t, 0.0, q0, solve_ivp_method="DOP853", solve_ivp_kwargs=tol
    )
    # two adaptive DOP853 runs at rtol 1e-10 on an exponentially stable loop
    np.testing.assert_allclose(resp.outputs[:3].T, res.q, atol=1e-7)
    np.testing.assert_allclose(resp.outputs[3:].T, res.V, atol=1e-7)


@pytest.mark.slow
def test_torque_loop_response_equals_simulate() -> None:
    plant = nh.Platform(nh.PlatformParams(com_offset=0.2), model="physical")
    ctrl = nh.controllers.Backstepping(LAW, model=plant, k4=10.0)
    q0, V0 = np.array([-1.0, -1.0, 0.0]), np.zeros(2)
    tol = {"rtol": 1e-10, "atol": 1e-12}
    res = nh.simulate(plant, ctrl, REF, q0=q0, V0=V0, t_final=3.0, dt=0.02, method="dop853", **tol)
    loop = ct.interconnect(
        [platform_system(plant), controller_system(ctrl, REF)],
        inputs=[],
        outputs=["x", "y", "theta", "v", "w", "tau1", "tau2", "v_c", "w_c"],
    )
    assert loop.nstates == 5
    resp = ct.input_output_response(
        loop, res.t, 0.0, np.concatenate([q0, V0]), solve_ivp_method="DOP853", solve_ivp_kwargs=tol
    )
    y = resp.outputs.T
    np.testing.assert_allclose(y[:, :3], res.q, atol=1e-7)
    np.testing.assert_allclose(y[:, 3:5], res.V, atol=1e-7)
    np.testing.assert_allclose(y[:, 5:7], res.tau, rtol=1e-6, atol=1e-5)  # tau(0) is 900 N m
    np.testing.assert_allclose(y[:, 7:], res.V_c, atol=1e-6)


def test_platform_system_is_the_reduced_dynamics() -> None:
    plant = nh.Platform(nh.PlatformParams(com_offset=0.3, friction=0.1), model="paper")
    sys = platform_system(plant)
    x, u = np.array([0.1, 0.2, 0.7, 1.5, -0.4]), np.array([3.0, -1.0])
    rhs = sys.dynamics(0.0, x, u)
    np.testing.assert_array_equal(rhs[:3], plant.kinematics(x[:3], x[3:]))
    np.testing.assert_array_equal(rhs[3:], plant.forward_dynamics(x[:3], x[3:], u))
    # a torque loop by signal name: no explicit connections needed
    assert sys.input_labels == ["tau1", "tau2"]
    assert sys.output_labels == ["x", "y", "theta", "v", "w"]


def test_batches_and_wrong_objects_are_refused() -> None:
    batch = nh.Platform(nh.PlatformParams(mass=np.array([9.0, 11.0])))
    with pytest.raises(
        ValueError, match=r"platform has per-robot parameter arrays of length \[2\]"
    ):
        platform_system(batch)
    with pytest.raises(ValueError, match="controller has per-robot parameter arrays"):
        controller_system(nh.controllers.VelocityGain(k1=np.array([1.0, 2.0])), REF)
    with pytest.raises(ValueError, match=r"platform = .*must be a nonholo\.Platform"):
        platform_system(nh.KinematicPlatform())
    with pytest.raises(ValueError, match="reference = 3: must be a nonholo Reference"):
        controller_system(LAW, 3)  # type: ignore[arg-type]
