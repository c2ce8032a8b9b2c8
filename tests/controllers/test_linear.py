"""Linear designs about the reference cart (the paper's Section 3, as a working comparison):
the linearisation of Eq. (13), LQR gains against an independent Riccati solver, the
H-infinity closed loop's L2 gain against its bound, the gain schedule's exact command rate,
and the nonlinear closed loops they give.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import scipy.linalg
from _unicycle import unicycle

import nonholo as nh
from nonholo.analysis.attraction import pose_from_error
from nonholo.controllers import (
    Backstepping,
    GainSchedule,
    HInfTracking,
    LQRTracking,
    hinf_design,
    linearised_error_dynamics,
    lqr_gain,
)
from nonholo.references import Circle, FigureEight
from nonholo.scenario import parse_scenario
from nonholo.tracking import error_rate
from testdeps import require

ct = require("control")
require("slycot")

V_R_POINTS = [(2.5, 1.0), (1.0, 0.0), (0.5, -0.8), (0.0, 1.0), (3.0, 2.5)]
PAPER = {"mass": 10.0, "inertia": 5.0, "wheel_radius": 2.0, "half_track": 0.5}
# a plant where the velocity dynamics have drift (d != 0, friction), so D of hinf_plant != 0
OFFSET = {**PAPER, "com_offset": 0.3, "friction": 0.5}
FIG8 = FigureEight(amplitude=2.0, period=20.0)
FIG8_SCHEDULE = GainSchedule.covering(FIG8, 20.0, n_v=3, n_w=3)


def rank(M: np.ndarray) -> int:
    return int(np.linalg.matrix_rank(M, tol=1e-9))


# ---------------------------------------------------------------------- linearisation, Eq. (13)
@pytest.mark.parametrize(("v_r", "w_r"), V_R_POINTS)
def test_linearisation_matches_jacobians_of_error_rate(v_r, w_r):
    A, B = linearised_error_dynamics(v_r, w_r)
    V_r = np.array([v_r, w_r])

    def f(e, u):  # Eq. (13) under V = (v_r cos e3, w_r) + u
        return error_rate(e, np.array([v_r * np.cos(e[2]), w_r]) + u, V_r)

    def f_dev(e, u):  # the other convention, V = V_r + u: same linearisation at e = 0
        return error_rate(e, V_r + u, V_r)

    h = 1e-6
    for rate in (f, f_dev):
        J_e = np.stack(
            [(rate(h * c, np.zeros(2)) - rate(-h * c, np.zeros(2))) / (2 * h) for c in np.eye(3)],
            -1,
        )
        J_u = np.stack(
            [(rate(np.zeros(3), h * c) - rate(np.zeros(3), -h * c)) / (2 * h) for c in np.eye(2)],
            -1,
        )
        np.testing.assert_allclose(J_e, A, atol=1e-8)
        np.testing.assert_allclose(J_u, B, atol=1e-8)
    assert np.abs(f(np.zeros(3), np.zeros(2))).max() == 0  # e = 0 is an equilibrium


def test_stabilisability_needs_a_moving_reference():
    # e2 has no input: at v_r = w_r = 0 it is uncontrollable; v_r = 0, w_r != 0 still reaches
    # it through w_r e1; the schedules refuse v_r <= 0 altogether.
    def ctrb_rank(v, w):
        A, B = linearised_error_dynamics(v, w)
        return rank(ct.ctrb(A, B))

    assert ctrb_rank(0.0, 0.0) == 2
    assert ctrb_rank(0.0, 1.0) == 3
    assert ctrb_rank(2.5, 0.0) == 3
    with pytest.raises(ValueError, match=r"v_r.*> 0.*e2"):
        GainSchedule((0.0, 1.0), (0.0,))
    with pytest.raises(ValueError, match="strictly increasing"):
        GainSchedule((1.0, 0.5), (0.0,))


# ---------------------------------------------------------------------- LQR
@pytest.mark.parametrize(("v_r", "w_r"), [p for p in V_R_POINTS if p[0] > 0])
def test_lqr_gain_solves_the_riccati_equation(v_r, w_r):
    qw, rw = (2.0, 0.5, 3.0), (0.7, 1.5)
    K, P, poles = lqr_gain(v_r, w_r, qw, rw)
    A, B = linearised_error_dynamics(v_r, w_r)
    Q, R = np.diag(qw), np.diag(rw)
    residual = A.T @ P + P @ A - P @ B @ np.linalg.solve(R, B.T @ P) + Q
    assert np.abs(residual).max() < 1e-10 * np.abs(P).max()
    P_scipy = scipy.linalg.solve_continuous_are(A, B, Q, R)
    np.testing.assert_allclose(P, P_scipy, rtol=1e-9, atol=1e-12 * np.abs(P).max())
    np.testing.assert_allclose(K, np.linalg.solve(R, B.T @ P), rtol=1e-9)
    np.testing.assert_allclose(
        np.sort_complex(np.linalg.eigvals(A - B @ K)), np.sort_complex(poles), rtol=1e-9
    )


def test_lqr_closed_loop_is_stable_on_the_grid_and_interpolates_the_nodes():
    law = LQRTracking(schedule=FIG8_SCHEDULE)
    assert law.gains.shape == (3, 3, 2, 3)
    for i, v in enumerate(FIG8_SCHEDULE.v_r):
        for j, w in enumerate(FIG8_SCHEDULE.w_r):
            A, B = linearised_error_dynamics(v, w)
            assert np.linalg.eigvals(A - B @ law.gains[i, j]).real.max() < -0.05
            np.testing.assert_allclose(law.gain(np.array([v, w])), lqr_gain(v, w)[0], rtol=1e-12)
    # between nodes: the mean of the four corners at a cell centre, and still stable there
    v_mid = 0.5 * (FIG8_SCHEDULE.v_r[0] + FIG8_SCHEDULE.v_r[1])
    w_mid = 0.5 * (FIG8_SCHEDULE.w_r[1] + FIG8_SCHEDULE.w_r[2])
    np.testing.assert_allclose(
        law.gain(np.array([v_mid, w_mid])), law.gains[:2, 1:].mean(axis=(0, 1)), rtol=1e-12
    )
    A, B = linearised_error_dynamics(v_mid, w_mid)
    assert np.linalg.eigvals(A - B @ law.gain(np.array([v_mid, w_mid]))).real.max() < 0


def test_schedule_partial_derivatives_match_finite_differences_and_vanish_outside():
    sched = FIG8_SCHEDULE
    table = LQRTracking(schedule=sched).gains
    h = 1e-6
    for V in ([0.5, -0.3], [0.8, 0.4], [0.45, 0.9]):
        V = np.array(V)
        _, d_dv, d_dw = sched.interpolate(table, V)
        fd_v = (
            sched.interpolate(table, V + np.array([h, 0]))[0]
            - sched.interpolate(table, V - np.array([h, 0]))[0]
        )
        fd_w = (
            sched.interpolate(table, V + np.array([0, h]))[0]
            - sched.interpolate(table, V - np.array([0, h]))[0]
        )
        np.testing.assert_allclose(d_dv, fd_v / (2 * h), atol=1e-7)
        np.testing.assert_allclose(d_dw, fd_w / (2 * h), atol=1e-7)
        assert np.abs(d_dv).max() > 1e-3  # the gains do vary over the grid
    value, d_dv, d_dw = sched.interpolate(table, np.array([5.0, -3.0]))  # clamped corner
    np.testing.assert_allclose(value, table[-1, 0])
    assert np.abs(d_dv).max() == 0 and np.abs(d_dw).max() == 0


@pytest.mark.parametrize("d", [0.0, 0.35])
def test_scheduled_command_rate_is_the_derivative_along_the_motion(d):
    ref = FigureEight(amplitude=2.0, period=9.0, center=(0.2, -0.1))  # V_r and dV_r vary
    law = LQRTracking((2.0, 1.0, 0.5), (0.5, 2.0), GainSchedule.covering(ref, 9.0, 4, 4))
    q0, V = np.array([0.7, -0.4, 0.9]), np.array([1.1, -0.35])
    times = np.linspace(0.3, 8.7, 57)
    s = ref.sample(times, d)
    V_c, V_c_dot = law.command_rate(times, unicycle(times, q0, V, d), V, s, d)
    np.testing.assert_allclose(V_c, law.command(times, unicycle(times, q0, V, d), s, d))
    assert np.min(np.linalg.norm(V_c - V, axis=-1)) > 0.1  # V != V_c along the motion
    h = 1e-5
    fd = (
        law.command(times, unicycle(times + h, q0, V, d), ref.sample(times + h, d), d)
        - law.command(times, unicycle(times - h, q0, V, d), ref.sample(times - h, d), d)
    ) / (2 * h)
    np.testing.assert_allclose(V_c_dot, fd, atol=1e-6)
    # the schedule's dK/dt e term is large enough that leaving it out would fail the check
    _, dK_dv, dK_dw = law.schedule.interpolate(law.gains, s.V_r)
    K_dot = dK_dv * s.dV_r[:, 0, None, None] + dK_dw * s.dV_r[:, 1, None, None]
    e = law.errors(unicycle(times, q0, V, d), s, d)
    assert np.abs(np.einsum("tij,tj->ti", K_dot, e)).max() > 1e-2


def test_lqr_kinematic_loop_converges_on_the_paper_circle():
    # small initial errors around the reference start, and the paper's start q(0) = (-1, -1, 0)
    ref = Circle(2.5, 1.0)
    e0 = np.array([[0.3, 0, 0], [0, -0.3, 0], [0, 0, 0.3], [-0.2, 0.2, -0.2], [1.0, 1.0, 0.0]])
    q0 = pose_from_error(e0, ref.sample(0.0).q_r)
    np.testing.assert_allclose(q0[-1], [-1.0, -1.0, 0.0], atol=1e-12)
    res = nh.simulate(nh.KinematicPlatform(), LQRTracking(), ref, q0, t_final=20.0, dt=0.01)
    np.testing.assert_allclose(res.e[:, 0], e0, atol=1e-12)
    assert np.linalg.norm(res.e[:, -1], axis=-1).max() < 1e-6


@pytest.mark.slow
def test_scheduled_lqr_converges_on_the_figure_eight():
    q0 = FIG8.sample(0.0).q_r + np.array([[0.2, -0.1, 0.1], [-0.2, 0.2, -0.2], [0.1, 0.1, 0.3]])
    res = nh.simulate(
        nh.KinematicPlatform(), LQRTracking(schedule=FIG8_SCHEDULE), FIG8, q0, t_final=30.0, dt=0.01
    )
    v_r = res.V_r[:, 0]
    assert v_r.max() - v_r.min() > 0.4  # V_r does vary along the run
    assert np.linalg.norm(res.e[:, -1], axis=-1).max() < 1e-6


@pytest.mark.slow
def test_backstepping_the_lqr_law_gives_the_exponential_velocity_error():
    # the exact command_rate lets Backstepping follow LQRTracking: V_c - V = exp(-k4 t) (V_c - V)(0).
    # One grid cell, so the gains are smooth in time (across cell boundaries dK/dt jumps and
    # RK4 drops to first order there).
    plant = nh.Platform(nh.PlatformParams(**OFFSET))
    cell = GainSchedule((0.4, 0.9), (-1.0, 1.0))
    ctrl = Backstepping(LQRTracking(schedule=cell), model=plant, k4=5.0)
    q0 = FIG8.sample(0.0, 0.3).q_r + np.array([0.3, -0.2, 0.2])
    res = nh.simulate(plant, ctrl, FIG8, q0, (0.0, 0.0), t_final=4.0, dt=0.01, fast=False)
    err = res.V_c - res.V
    assert np.linalg.norm(err[0]) > 0.5
    np.testing.assert_allclose(err, err[:1] * np.exp(-5.0 * res.t)[:, None], atol=1e-6)


# ---------------------------------------------------------------------- H-infinity
@pytest.fixture(scope="module")
def hinf_grid():
    plant = nh.Platform(nh.PlatformParams(**OFFSET))
    return plant, HInfTracking(plant, schedule=FIG8_SCHEDULE)


@pytest.mark.slow
def test_hinf_designs_stabilise_on_the_grid_and_match_python_control(hinf_grid):
    _, ctrl = hinf_grid
    assert ctrl.gamma.shape == (3, 3)
    assert np.all(ctrl.gamma > ctrl.gamma_opt)
    for row in ctrl.designs:
        for d in row:
            assert np.abs(d.plant.A[3:, 3:]).max() > 0.01  # the velocity drift D is modelled
            assert np.linalg.eigvals(d.closed_loop.A).real.max() < -0.05
            # our closed loop (u = K y) is python-control's lower LFT of plant and controller
            lft = d.plant.lft(d.controller, 2, 5)
            for w in (0.0, 0.3, 3.0):
                np.testing.assert_allclose(d.closed_loop(1j * w), lft(1j * w), atol=1e-10)
    # gamma_opt is what control.hinfsyn finds (it starts at gamma = 1e100: one point only)
    d = ctrl.designs[1][1]
    _, _, gamma_hinfsyn, _ = ct.hinfsyn(d.plant, 5, 2)
    assert d.gamma_opt == pytest.approx(gamma_hinfsyn, rel=1e-6)


def _sigma_max(sys, w):
    H = np.moveaxis(sys.frequency_response(w).complex, -1, 0)
    return np.linalg.svd(H, compute_uv=False)[:, 0]


@pytest.mark.slow
def test_hinf_l2_gain_is_below_gamma():
    plant = nh.Platform(nh.PlatformParams(**OFFSET))
    d = hinf_design(plant, 2.5, 1.0)
    CL = d.closed_loop
    # frequency sweep of the largest singular value: below gamma, and peaking near it
    w = np.logspace(-3, 3, 3000)
    sigma = _sigma_max(CL, w)
    peak, w_peak = sigma.max(), w[sigma.argmax()]
    assert peak <= d.gamma * (1 + 1e-9)
    assert peak > 0.9 * d.gamma  # the bound is nearly tight, so the sweep can see a violation
    assert peak == pytest.approx(ct.linfnorm(CL)[0], rel=1e-4)
    # time domain: finite-energy disturbances, ||z||_2 / ||w||_2 <= gamma
    _, S, Vh = np.linalg.svd(CL(1j * w_peak))
    dt, T = 0.01, 200.0
    t = np.arange(0.0, T + 40.0, dt)
    window = np.where(t < T, np.sin(np.pi * t / T) ** 2, 0.0)
    rng = np.random.default_rng(7)
    noise = rng.standard_normal((7, t.size)) * np.exp(-t / 20.0)
    sweep = np.sin(0.05 * t**1.5) * window
    disturbances = {
        "peak sinusoid": np.real(Vh[0].conj()[:, None] * np.exp(1j * w_peak * t)) * window,
        "torque only, slow": np.vstack([np.array([[1.0], [-0.5]]) * sweep, np.zeros((5, t.size))]),
        "decaying noise": noise,
    }
    for name, W in disturbances.items():
        Z = ct.forced_response(CL, t, W).outputs
        ratio = np.sqrt(np.trapezoid((Z**2).sum(0), t) / np.trapezoid((W**2).sum(0), t))
        assert ratio <= d.gamma, name
        if name == "peak sinusoid":
            assert ratio == pytest.approx(S[0], rel=1e-3)  # the worst input attains the peak


@pytest.mark.slow
def test_hinf_torque_loop_converges_on_the_paper_circle_with_and_without_mismatch():
    # plant batch: nominal, then 30 % heavier / lighter in mass and inertia than the model
    scale = np.array([1.0, 1.3, 0.7])
    plant = nh.Platform(
        nh.PlatformParams(**{**PAPER, "mass": 10.0 * scale, "inertia": 5.0 * scale})
    )
    ctrl = HInfTracking(nh.Platform(nh.PlatformParams(**PAPER)))
    res = nh.simulate(plant, ctrl, Circle(2.5, 1.0), (-1.0, -1.0, 0.0), t_final=20.0, dt=0.01)
    assert res.z.shape[-1] == 5
    assert np.linalg.norm(res.e[:, 0], axis=-1).min() > 1.4  # starts far off: |e(0)| = sqrt 2
    assert np.linalg.norm(res.e[:, -1], axis=-1).max() < 1e-3
    np.testing.assert_allclose(res.V[:, -1], np.broadcast_to([2.5, 1.0], (3, 2)), atol=1e-3)


@pytest.mark.slow
def test_hinf_nonlinear_loop_follows_the_linear_design_for_small_errors():
    # Two formulations agreeing: the nonlinear plant (d != 0, friction) under HInfTracking and
    # the designed linear closed loop from the same small start. They differ at second order.
    plant = nh.Platform(nh.PlatformParams(**OFFSET))
    ctrl = HInfTracking(plant)
    ref = Circle(2.5, 1.0)
    dev = {}
    for scale in (1e-2, 5e-3):
        e0 = scale * np.array([1.0, -1.0, 0.5])
        nu0 = scale * np.array([0.5, -0.3])  # V(0) - V_ff(0)
        q0 = pose_from_error(e0, ref.sample(0.0, 0.3).q_r, 0.3)
        V0 = np.array([2.5 * np.cos(e0[2]), 1.0]) + nu0
        res = nh.simulate(plant, ctrl, ref, q0, V0, t_final=5.0, dt=0.01)
        x0 = np.concatenate([e0, nu0, np.zeros(5)])
        lin = ct.initial_response(ctrl.designs[0][0].closed_loop, res.t, x0, return_states=True)
        e_lin = lin.states[:3].T
        assert np.abs(e_lin[-1] - e0).max() > 0.5 * np.abs(e0).max()  # the error does move
        dev[scale] = np.abs(res.e - e_lin).max() / np.abs(e0).max()
    assert dev[1e-2] < 0.01  # measured 0.003
    assert 1.6 < dev[1e-2] / dev[5e-3] < 2.4  # the mismatch is second order: halves with e0


# ---------------------------------------------------------------------- packaging, scenarios
@pytest.mark.slow
def test_import_works_without_python_control_and_names_the_extra():
    code = (
        "import sys; sys.modules['control'] = None; sys.modules['slycot'] = None\n"
        "import nonholo, nonholo.scenario\n"
        "from nonholo.controllers import LQRTracking\n"
        "try:\n    LQRTracking()\nexcept ImportError as exc:\n    print(exc)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "pip install 'nonholo[control]'" in out.stdout


def test_scenario_builds_a_scheduled_lqr():
    scenario = parse_scenario(
        {
            "reference": {"type": "figure_eight"},
            "controller": {
                "kinematic": "lqr",
                "torque": "none",
                "v_range": [0.4, 0.9],
                "w_range": [-1.0, 1.0],
                "n_v": 3,
                "n_w": 2,
            },
        }
    )
    law = scenario.controller
    assert isinstance(law, LQRTracking)
    assert law.schedule.v_r == (0.4, 0.65, 0.9) and law.schedule.w_r == (-1.0, 1.0)
    with pytest.raises(nh.ScenarioError, match="v_r"):
        parse_scenario(
            {
                "reference": {"type": "circle"},
                "controller": {"kinematic": "lqr", "torque": "none", "v_range": [0.0, 1.0]},
            }
        )
