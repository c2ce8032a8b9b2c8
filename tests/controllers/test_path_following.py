"""Samson's path-following law: its formula, the Serret-Frenet errors, closed-loop convergence
on a line and a circle, independence of the speed profile, the exact command_rate, the
path-error analysis, the scenario registry and validation.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from _unicycle import unicycle
from scipy.interpolate import CubicSpline

import nonholo as nh
from nonholo.analysis import path_errors, path_metrics
from nonholo.controllers import Backstepping, PathFollowing
from nonholo.exceptions import ScenarioError
from nonholo.models import KinematicPlatform
from nonholo.references import Circle, CirclePath, LinePath, PathReference, SplinePath
from nonholo.scenario import load_scenario, parse_scenario
from nonholo.tracking import wrap_angle

DT = 0.01
LINE = LinePath(start=(0.0, 0.0), angle=0.3)
CIRCLE = CirclePath(center=(1.0, 2.0), radius=3.0, start_angle=-np.pi / 2, direction=1)
CIRCLE_CW = CirclePath(center=(0.0, 0.0), radius=2.5, start_angle=0.0, direction=-1)
SPLINE = SplinePath([(0.0, 0.0), (3.0, 0.0), (4.5, 2.0), (3.0, 4.0), (0.0, 4.5)])


def profile(t: float) -> float:
    """A positive, time-varying speed (m/s)."""
    return 1.0 + 0.5 * np.sin(0.8 * t)


def profile_rate(t: float) -> float:
    return 0.4 * np.cos(0.8 * t)


def kinematic_run(path, speed=1.0, rate=None, q0=(0.3, -1.2, 0.8), t_final=12.0, dt=DT, d=0.0):
    law = PathFollowing(path, speed, k2=1.0, k3=2.0, speed_rate=rate)
    res = nh.simulate(
        KinematicPlatform(com_offset=d),
        law,
        PathReference(path, 1.0),
        q0=q0,
        t_final=t_final,
        dt=dt,
    )
    return law, res


# ---------------------------------------------------------------------- the law by hand
def test_law_by_hand_on_a_line():
    # 1 m left of the x axis, parallel: y = 1, theta_e = 0, kappa = 0:
    # w = -k2 v y sinc(0) = -k2 * 2 * 1 = -3 for k2 = 1.5, v = 2.
    law = PathFollowing(LinePath(), speed=2.0, k2=1.5, k3=0.7)
    np.testing.assert_allclose(law.command(0.0, np.array([5.0, 1.0, 0.0]), None, 0.0), [2.0, -3.0])
    # on the line, heading error 0.4: w = -k3 |v| theta_e
    np.testing.assert_allclose(
        law.command(0.0, np.array([5.0, 0.0, 0.4]), None, 0.0), [2.0, -0.7 * 2.0 * 0.4]
    )


def test_law_by_hand_on_a_circle():
    # Counter-clockwise circle R = 3 about (1, 2); a robot 0.5 m inside (left, y = +0.5) at the
    # bottom, heading +x plus 0.2 rad:
    # w = v k cos(te)/(1 - k y) - k2 v y sin(te)/te - k3 v te, k = 1/3.
    v, k2, k3, R, y, te = 1.3, 0.8, 1.9, 3.0, 0.5, 0.2
    law = PathFollowing(CIRCLE, speed=v, k2=k2, k3=k3)
    q = np.array([1.0, 2.0 - R + y, te])
    kappa = 1 / R
    w = v * kappa * np.cos(te) / (1 - kappa * y) - k2 * v * y * np.sin(te) / te - k3 * v * te
    np.testing.assert_allclose(law.command(0.0, q, None, 0.0), [v, w], rtol=1e-13)
    s, y_, te_ = law.frenet_errors(q, 0.0)
    np.testing.assert_allclose([s, y_, te_], [0.0, y, te], atol=1e-14)


def test_on_the_path_the_command_is_the_paths_own_turn_rate():
    # y = 0, theta_e = 0: w = v kappa (the robot stays on the path)
    for path, kappa in ((CIRCLE, 1 / 3.0), (CIRCLE_CW, -1 / 2.5)):
        s = np.linspace(0.0, 10.0, 7)
        g = path.evaluate(s)
        q = np.column_stack([g.point, g.heading])
        V_c = PathFollowing(path, speed=0.7).command(0.0, q, None, 0.0)
        np.testing.assert_allclose(V_c, np.column_stack([np.full(7, 0.7), np.full(7, 0.7 * kappa)]))


def test_sinc_term_is_continuous_at_zero_heading_error():
    law = PathFollowing(LINE, speed=1.0, k2=2.0, k3=1.0)
    p = np.array([0.0, 0.0]) + 0.8 * np.array([-np.sin(0.3), np.cos(0.3)])  # y = 0.8
    q0 = np.array([*p, 0.3])
    w0 = law.command(0.0, q0, None, 0.0)[1]
    w1 = law.command(0.0, q0 + np.array([0, 0, 1e-9]), None, 0.0)[1]
    assert w0 == pytest.approx(-2.0 * 0.8)
    assert abs(w1 - w0) < 1e-8


def test_frenet_errors_are_at_the_axle_midpoint():
    # The tracked point is d = 0.4 ahead: a robot whose axle midpoint is on the line, heading
    # 0.5 rad across it, has y = 0 although its tracked point is off the line.
    d, th = 0.4, 0.5
    q = np.array([2.0 + d * np.cos(th), d * np.sin(th), th])
    s, y, te = PathFollowing(LinePath()).frenet_errors(q, d)
    np.testing.assert_allclose([s, y, te], [2.0, 0.0, th], atol=1e-15)


# ---------------------------------------------------------------------- convergence
def _starts(path, offsets, headings):
    """Poses at lateral offsets y and heading errors te from points along the path."""
    q = []
    for i, (y, te) in enumerate((y, te) for y in offsets for te in headings):
        g = path.evaluate(0.5 * i)
        n = np.array([-np.sin(g.heading), np.cos(g.heading)])
        q.append([*(g.point + y * n), g.heading + te])
    return np.array(q)


@pytest.mark.parametrize(
    ("path", "offsets"),
    [(LINE, (-2.0, -0.5, 1.0, 2.5)), (CIRCLE, (-2.0, -0.5, 1.0, 2.0)), (CIRCLE_CW, (-1.5, 1.5))],
    ids=["line", "circle", "circle_cw"],
)
def test_lateral_and_heading_errors_converge_kinematic_loop(path, offsets):
    # On the circle a start 2 m inside (y = 2 < R = 3) is still inside the tube 1 - kappa y > 0.
    q0 = _starts(path, offsets, (-1.2, 0.0, 1.2))
    law, res = kinematic_run(path, q0=q0, t_final=16.0)
    err = path_errors(res, path)
    y, te = err["lateral"], err["heading"]
    np.testing.assert_allclose(y[:, 0], np.repeat(offsets, 3), atol=1e-12)
    # (1 + s) e^-s decay over s ~ 16 m from errors <= 2.5 m
    assert np.max(np.abs(y[:, -1])) < 1e-4
    assert np.max(np.abs(te[:, -1])) < 1e-4
    # W = k2 y^2/2 + te^2/2 never increases (W' = -k3 |v| te^2)
    W = law.frenet_lyapunov(y, te)
    assert np.max(np.diff(W, axis=1)) < 1e-10
    # and the distance travelled along the path is the speed times the time, eventually
    ds = np.diff(err["s"][:, -101:], axis=1) / DT
    np.testing.assert_allclose(ds, 1.0, atol=1e-3)


def test_lyapunov_rate_matches_minus_k3_v_theta_e_squared():
    law, res = kinematic_run(CIRCLE, speed=profile, rate=profile_rate, t_final=6.0)
    err = path_errors(res, CIRCLE)
    W = law.frenet_lyapunov(err["lateral"], err["heading"])
    W_dot = np.gradient(W, res.t)[5:-5]
    expected = (-law.k3 * np.abs(profile(res.t)) * err["heading"] ** 2)[5:-5]
    # central differences: error dt^2 |W'''| / 6, about 1e-4 of |W'| here
    np.testing.assert_allclose(W_dot, expected, rtol=1e-3, atol=1e-5)
    assert np.max(np.abs(expected)) > 0.05  # the check has something to compare


@pytest.mark.slow
@pytest.mark.parametrize("path", [LINE, CIRCLE], ids=["line", "circle"])
def test_lateral_error_versus_arc_length_does_not_depend_on_the_speed_profile(path):
    """y(s) is the same for v = 1 and v(t) = 1 + 0.5 sin(0.8 t).

    The tolerance is the integration error itself: each run is repeated at dt / 2, and the
    difference (15/16 of the dt run's RK4 error) bounds the error of each curve. Cubic
    interpolation onto the other run's s (spacing ~0.015 m) adds ~1e-10 at most.
    """

    def curve(speed, rate, dt):
        _, res = kinematic_run(path, speed, rate, dt=dt)
        err = path_errors(res, path)
        return err["s"], err["lateral"]

    s1, y1 = curve(1.0, None, DT)
    s2, y2 = curve(profile, profile_rate, DT)
    s1h, y1h = curve(1.0, None, DT / 2)
    s2h, y2h = curve(profile, profile_rate, DT / 2)

    def gap(sa, ya, sb, yb):
        m = (sb >= sa[0]) & (sb <= sa[-1])
        return np.max(np.abs(CubicSpline(sa, ya)(sb[m]) - yb[m]))

    rk_error = gap(s1h, y1h, s1, y1) + gap(s2h, y2h, s2, y2)
    assert gap(s1, y1, s2, y2) <= 10 * rk_error + 1e-9
    # the invariance is not trivial: in time, the two runs differ
    assert np.max(np.abs(y1 - y2)) > 1e-2


@pytest.mark.slow
def test_converges_with_the_torque_loop_on_the_dynamic_platform():
    plant = nh.Platform(nh.PlatformParams(wheel_radius=0.2, half_track=0.3, com_offset=0.2))
    law = PathFollowing(CIRCLE, speed=1.0, k2=1.0, k3=2.0)
    ctrl = Backstepping(law, model=plant, k4=10.0)
    q0 = _starts(CIRCLE, (-1.0, 1.0), (0.6,))
    res = nh.simulate(plant, ctrl, PathReference(CIRCLE, 1.0), q0=q0, t_final=15.0, dt=DT)
    m = path_metrics(res, CIRCLE)
    assert np.all(m["final_lateral_error"] < 1e-3)
    assert np.all(m["final_heading_error"] < 1e-3)
    assert np.all(m["max_lateral_error"] >= 1.0)


# ---------------------------------------------------------------------- command_rate
ROBOT_Q0 = np.array([0.4, -0.5, 0.35])
ROBOT_V = np.array([1.1, 0.32])  # not the law's command


@pytest.mark.parametrize(
    ("path", "speed", "rate"),
    [
        (LINE, 1.2, None),
        (CIRCLE, profile, profile_rate),
        (CIRCLE_CW, 0.8, None),
        (SPLINE, profile, profile_rate),
    ],
    ids=["line", "circle_profile", "circle_cw", "spline_profile"],
)
@pytest.mark.parametrize("d", [0.0, 0.3])
def test_command_rate_equals_finite_differences_along_a_motion(path, speed, rate, d):
    law = PathFollowing(path, speed, k2=1.3, k3=1.7, speed_rate=rate)
    q0 = ROBOT_Q0
    if path is CIRCLE_CW:  # start near that circle, heading along it
        q0 = np.array([2.0, 0.3, -np.pi / 2 + 0.3])
    t = np.linspace(0.2, 3.0, 15)
    q = unicycle(t, q0, ROBOT_V, d)
    V = np.broadcast_to(ROBOT_V, (t.size, 2))
    h = 1e-5
    got_c, got = zip(
        *(law.command_rate(ti, qi, Vi, None, d) for ti, qi, Vi in zip(t, q, V, strict=True)),
        strict=True,
    )
    fd = np.array(
        [
            (
                law.command(ti + h, unicycle(ti + h, q0, ROBOT_V, d), None, d)
                - law.command(ti - h, unicycle(ti - h, q0, ROBOT_V, d), None, d)
            )
            / (2 * h)
            for ti in t
        ]
    )
    np.testing.assert_allclose(
        np.array(got_c),
        [law.command(ti, qi, None, d) for ti, qi in zip(t, q, strict=True)],
        rtol=1e-13,
        atol=1e-13,
    )
    np.testing.assert_allclose(np.array(got), fd, rtol=1e-6, atol=1e-7)
    assert np.max(np.abs(np.array(got)[:, 1])) > 0.05  # the rate is not trivially 0


def test_command_rate_is_vectorised_over_a_batch():
    law = PathFollowing(SPLINE, 1.0)
    q = np.array([[0.4, -0.5, 0.35], [2.0, 0.6, 0.1], [4.0, 2.5, 1.7]])
    V = np.array([[1.0, 0.2], [0.5, -0.3], [1.4, 0.0]])
    V_c, dV_c = law.command_rate(0.0, q, V, None, 0.1)
    for i in range(3):
        a, b = law.command_rate(0.0, q[i], V[i], None, 0.1)
        np.testing.assert_allclose(V_c[i], a, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(dV_c[i], b, rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------------- analysis
@pytest.mark.slow
def test_path_errors_agree_with_the_law_and_count_laps():
    law, res = kinematic_run(CIRCLE, q0=(1.0, -1.5, 0.2), t_final=25.0, d=0.25)
    err = path_errors(res, CIRCLE)
    s, y, te = law.frenet_errors(res.q, 0.25)
    np.testing.assert_allclose(err["lateral"], y, atol=1e-14)
    np.testing.assert_allclose(wrap_angle(err["heading"] - te), 0.0, atol=1e-14)
    # s keeps counting past one lap (2 pi 3 = 18.8 m) and grows monotonically
    assert err["s"][-1] > CIRCLE.circumference
    assert np.all(np.diff(err["s"]) > 0)
    np.testing.assert_allclose(np.mod(err["s"], CIRCLE.circumference), s, atol=1e-9)
    m = path_metrics(res, CIRCLE)
    assert m["final_lateral_error"] == pytest.approx(abs(y[-1]))
    assert m["max_lateral_error"] == pytest.approx(np.max(np.abs(y)))
    assert m["rms_heading_error"] == pytest.approx(np.sqrt(np.mean(te**2)))


# ---------------------------------------------------------------------- scenarios
def _scenario(reference: dict, **controller) -> dict:
    return {
        "reference": reference,
        "controller": {"kinematic": "path_following", "torque": "none", **controller},
        "initial": {"q": [0.0, -1.0, 0.0]},
        "simulation": {"t_final": 1.0, "dt": 0.01},
    }


def test_scenario_builds_the_law_from_the_path_reference():
    data = _scenario(
        {"type": "path", "shape": "circle", "radius": 2.0, "speed": 1.5}, k2=0.5, k3=1.5
    )
    sc = parse_scenario(data)
    assert isinstance(sc.controller, PathFollowing)
    assert sc.controller.path is sc.reference.path
    assert (sc.controller.speed, sc.controller.k2, sc.controller.k3) == (1.5, 0.5, 1.5)


def test_scenario_refuses_path_following_of_a_timed_reference():
    with pytest.raises(ScenarioError, match=r"\[controller\] reference = Circle"):
        parse_scenario(_scenario({"type": "circle"}))


def test_shipped_scenario_follows_its_path():
    sc = load_scenario(Path(__file__).parents[2] / "scenarios" / "path_follow.toml")
    assert isinstance(sc.controller, Backstepping)
    assert isinstance(sc.controller.kinematic, PathFollowing)
    res = sc.run(t_final=4.0, dt=0.02)
    err = path_errors(res, sc.reference.path)
    y = np.abs(err["lateral"])
    assert y[0] > 1.0 and y[-1] < 0.2 * y[0]


# ---------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"path": "line"}, "path"),
        ({"speed": 0.0}, "speed"),
        ({"speed": float("nan")}, "speed"),
        ({"speed": profile}, "speed_rate"),
        ({"speed": 1.0, "speed_rate": profile_rate}, "speed_rate"),
        ({"k2": 0.0}, "k2"),
        ({"k3": -1.0}, "k3"),
        ({"k3": "fast"}, "k3"),
    ],
)
def test_bad_inputs_raise_value_error_naming_the_field(kwargs, field):
    args = {"path": LINE, **kwargs}
    with pytest.raises(ValueError, match=rf"^{re.escape(field)}\b"):
        PathFollowing(**args)


def test_from_reference_refuses_a_timed_reference():
    with pytest.raises(ValueError, match=r"^reference = Circle: path following needs a path"):
        PathFollowing.from_reference(Circle())
