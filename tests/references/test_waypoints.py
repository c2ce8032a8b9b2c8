"""Waypoints: interpolation, Eq. (11) by finite differences, heading continuity, validation."""

from __future__ import annotations

import re

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.interpolate import make_interp_spline
from scipy.optimize import brentq

from nonholo.references.waypoints import Waypoints

PATH = [(0.0, 0.0), (2.0, 0.0), (3.0, 1.5), (2.0, 3.0), (0.0, 3.5)]


def _spiral(turns: float = 2.5, m: int = 31) -> np.ndarray:
    phi = np.linspace(0.0, 2 * np.pi * turns, m)
    r = 1.0 + 0.25 * phi
    return np.column_stack([r * np.cos(phi), r * np.sin(phi)])


def _interior_times(ref: Waypoints, h: float, n: int = 301) -> np.ndarray:
    return np.concatenate([np.linspace(h, ref.duration - h, n), ref.knot_times[1:-1]])


def test_timing_law_gives_knot_times_and_duration() -> None:
    ref = Waypoints([(0.0, 0.0), (3.0, 0.0), (3.0, 4.0)], speed=2.0)
    np.testing.assert_allclose(ref.knot_times, [0.0, 1.5, 3.5], rtol=0, atol=1e-15)
    assert ref.duration == 3.5


@pytest.mark.parametrize("points", [PATH, _spiral(), [(1.0, -1.0), (4.0, 3.0)]])
@pytest.mark.parametrize("speed", [0.5, 2.0])
def test_axle_midpoint_passes_through_waypoints(points: list, speed: float) -> None:
    ref = Waypoints(points, speed=speed)
    q = ref.sample(ref.knot_times).q_r
    np.testing.assert_allclose(q[:, :2], np.asarray(points), rtol=0, atol=1e-9)


def test_tracked_point_is_com_offset_ahead_along_heading() -> None:
    ref = Waypoints(PATH, speed=1.0)
    d = 0.3
    q = ref.sample(ref.knot_times, com_offset=d).q_r
    axle = q[:, :2] - d * np.column_stack([np.cos(q[:, 2]), np.sin(q[:, 2])])
    np.testing.assert_allclose(axle, np.asarray(PATH), rtol=0, atol=1e-9)


@pytest.mark.parametrize("points", [PATH, _spiral()])
@pytest.mark.parametrize("com_offset", [0.0, 0.3])
def test_eq11_holds_by_finite_differences(points: list, com_offset: float) -> None:
    ref = Waypoints(points, speed=1.5)
    h = 1e-5
    t = _interior_times(ref, h)
    s = ref.sample(t, com_offset)
    dq = (ref.sample(t + h, com_offset).q_r - ref.sample(t - h, com_offset).q_r) / (2 * h)
    th, v, w = s.q_r[:, 2], s.V_r[:, 0], s.V_r[:, 1]
    d = com_offset
    # q_r' = S(q_r) V_r, S = [[cos, -d sin], [sin, d cos], [0, 1]]  (Eq. (11))
    rhs = np.column_stack(
        [v * np.cos(th) - d * w * np.sin(th), v * np.sin(th) + d * w * np.cos(th), w]
    )
    np.testing.assert_allclose(dq, rhs, rtol=0, atol=1e-6)


@pytest.mark.parametrize("points", [PATH, _spiral()])
def test_dV_r_matches_finite_differences(points: list) -> None:
    ref = Waypoints(points, speed=1.5)
    h = 1e-5
    t = _interior_times(ref, h)
    dV = (ref.sample(t + h).V_r - ref.sample(t - h).V_r) / (2 * h)
    np.testing.assert_allclose(dV, ref.sample(t).dV_r, rtol=1e-6, atol=1e-6)


def test_heading_is_continuous_through_several_turns() -> None:
    ref = Waypoints(_spiral(turns=2.5), speed=1.0)
    t = np.linspace(0.0, ref.duration, 50_001)
    s = ref.sample(t)
    th = s.q_r[:, 2]
    assert np.max(np.abs(np.diff(th))) < 1e-2
    turn = th[-1] - th[0]
    assert turn > 4 * np.pi  # a 2.5-turn spiral: unwrapping, not atan2's [-pi, pi)
    # the heading's total change equals the integral of w_r
    w = s.V_r[:, 1]
    np.testing.assert_allclose(turn, np.sum(0.5 * (w[1:] + w[:-1]) * np.diff(t)), rtol=1e-6)


def test_heading_does_not_depend_on_evaluation_order() -> None:
    ref = Waypoints(_spiral(turns=2.5), speed=1.0)
    t = np.linspace(0.0, ref.duration, 2001)
    perm = np.random.default_rng(0).permutation(t.size)
    sorted_th = ref.sample(t).q_r[:, 2]
    np.testing.assert_array_equal(ref.sample(t[perm]).q_r[:, 2], sorted_th[perm])
    np.testing.assert_array_equal(ref.sample(t[1234]).q_r[2], sorted_th[1234])


@pytest.mark.parametrize("speed", [0.7, 3.0])
def test_boundary_velocity_is_speed_along_end_chords(speed: float) -> None:
    ref = Waypoints(PATH, speed=speed)
    p = np.asarray(PATH)
    for t_end, chord in ((0.0, p[1] - p[0]), (ref.duration, p[-1] - p[-2])):
        s = ref.sample(t_end)
        np.testing.assert_allclose(s.V_r, [speed, 0.0], rtol=0, atol=1e-9)  # w_r = 0: x'' = 0
        assert abs(s.dV_r[0]) < 1e-9  # dv_r/dt = 0 where x'' = 0
        heading_err = np.angle(np.exp(1j * (s.q_r[2] - np.arctan2(chord[1], chord[0]))))
        assert abs(heading_err) < 1e-12
    # one-sided difference of the axle midpoint from the start (x'' = 0 there, so O(h^2))
    h = 1e-6
    vel = (ref.sample(h).q_r[:2] - ref.sample(0.0).q_r[:2]) / h
    np.testing.assert_allclose(vel, speed * (p[1] - p[0]) / np.linalg.norm(p[1] - p[0]), atol=1e-6)


def test_mean_speed_is_about_nominal_speed() -> None:
    ref = Waypoints(PATH, speed=2.0)
    t = np.linspace(0.0, ref.duration, 20_001)
    v = ref.sample(t).V_r[:, 0]
    mean = np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(t)) / ref.duration
    assert 2.0 <= mean < 2.0 * 1.1  # arc length >= chord length, and not much more here


def test_scalar_and_array_times_agree() -> None:
    ref = Waypoints(PATH)
    one = ref.sample(1.25, com_offset=0.2)
    many = ref.sample(np.array([1.25]), com_offset=0.2)
    assert one.q_r.shape == (3,) and one.V_r.shape == (2,) and one.dV_r.shape == (2,)
    assert many.q_r.shape == (1, 3)
    np.testing.assert_array_equal(one.q_r, many.q_r[0])
    np.testing.assert_array_equal(one.dV_r, many.dV_r[0])


def test_inputs_are_normalised_and_compare_equal() -> None:
    a = Waypoints(PATH, speed=2)
    b = Waypoints(np.array(PATH), speed=2.0)
    assert a == b and hash(a) == hash(b)
    assert isinstance(a.points, tuple) and isinstance(a.speed, float)
    assert a != Waypoints(PATH, speed=2.5)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"points": "abc"}, r"points = 'abc'.*\(M, 2\)"),
        ({"points": [1.0, 2.0, 3.0]}, r"points has shape \(3,\)"),
        ({"points": np.zeros((3, 3))}, r"points has shape \(3, 3\)"),
        ({"points": [(0.0, 0.0)]}, r"points = .*at least 2 waypoints, got 1"),
        ({"points": [(0.0, 0.0), (np.nan, 1.0)]}, r"points\[1\] = \(nan, 1.0\): must be finite"),
        ({"points": [(0.0, 0.0), (1.0, np.inf)]}, r"points\[1\] = .*must be finite"),
        (
            {"points": [(0.0, 0.0), (1.0, 1.0), (1.0, 1.0)]},
            r"points\[1\].*points\[2\].*must differ",
        ),
        ({"points": [(0.0, 0.0), (1.0, 0.0), (1.0, 1e-12)]}, r"points\[1\].*must differ"),
        ({"points": PATH, "speed": 0.0}, r"speed = 0.0: must be > 0"),
        ({"points": PATH, "speed": -1.0}, r"speed = -1.0: must be > 0"),
        ({"points": PATH, "speed": np.nan}, r"speed = nan: must be finite"),
        ({"points": PATH, "speed": np.inf}, r"speed = inf: must be finite"),
        ({"points": PATH, "speed": [1.0, 2.0]}, r"speed = \[1.0, 2.0\]: must be a scalar"),
        ({"points": PATH, "speed": True}, r"speed = true"),
    ],
)
def test_bad_inputs_are_refused(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Waypoints(**kwargs)


def test_reversing_path_is_refused_at_the_cusp() -> None:
    # y = 0 throughout and x goes 0 -> 1 -> 0: x' = 0 exactly at the middle knot, t = 1 s.
    with pytest.raises(ValueError, match=r"points = .*v_r = .*t = 1 s, \(x, y\) = \(1, 0\) m"):
        Waypoints([(0.0, 0.0), (1.0, 0.0), (0.0, 0.0)], speed=1.0)


def test_reversal_between_grid_points_is_found() -> None:
    # Asymmetric doubling back: the stop is not at a knot. Locate it independently.
    points = np.array([(0.0, 0.0), (1.0, 0.0), (0.3, 0.0)])
    knots = np.array([0.0, 1.0, 1.7]) / 2.0
    bc = ([(1, [2.0, 0.0]), (2, [0.0, 0.0])], [(1, [-2.0, 0.0]), (2, [0.0, 0.0])])
    xd = make_interp_spline(knots, points, k=5, bc_type=bc).derivative()
    t_stop = brentq(lambda t: xd(t)[0], 0.1, knots[-1] - 0.01, xtol=1e-14)
    with pytest.raises(ValueError, match=r"vanishes") as info:
        Waypoints(points, speed=2.0)
    t_msg = float(re.search(r"at t = ([0-9.e+-]+) s", str(info.value)).group(1))
    assert abs(t_msg - t_stop) < 1e-5  # message prints 6 significant digits
    assert abs(t_msg - knots[1]) > 1e-3  # not at the knot, so the refinement found it


def test_near_cusp_below_threshold_is_refused() -> None:
    # Not exactly reversing: min v_r ~ 5e-9 m/s < 1e-6 * speed.
    with pytest.raises(ValueError, match=r"v_r = 5e-09 m/s vanishes \(< 1e-06 \* speed\)"):
        Waypoints([(0.0, 0.0), (1.0, 0.0), (0.0, 1e-8)], speed=1.0)


def test_sharp_turn_above_threshold_is_accepted_with_continuous_heading() -> None:
    # min v_r ~ 5e-5 m/s: a hairpin the heading swings through by about pi in ~1e-4 s.
    ref = Waypoints([(0.0, 0.0), (1.0, 0.0), (0.0, 1e-4)], speed=1.0)
    th = ref.sample(np.array([0.0, ref.duration])).q_r[:, 2]
    # the branch the heading ends on is the one the integral of w_r reaches
    turn, _ = quad(lambda t: ref.sample(t).V_r[1], 0.0, ref.duration, points=[1.0], limit=500)
    np.testing.assert_allclose(th[1] - th[0], turn, rtol=0, atol=1e-6)
    np.testing.assert_allclose(turn, np.arctan2(1e-4, -1.0), rtol=0, atol=1e-6)  # left turn
    near = 1.0 + np.linspace(-1e-3, 1e-3, 20_001)
    t = np.sort(np.concatenate([np.linspace(0.0, ref.duration, 10_001), near]))
    assert np.max(np.abs(np.diff(ref.sample(t).q_r[:, 2]))) < 0.1


@pytest.mark.parametrize("t", [-1e-9, 3.5 + 1e-9, np.nan, np.array([0.0, 1.0, 4.0])])
def test_times_outside_the_range_are_refused(t: float | np.ndarray) -> None:
    ref = Waypoints([(0.0, 0.0), (3.0, 0.0), (3.0, 4.0)], speed=2.0)
    with pytest.raises(ValueError, match=r"t = .*outside .*\[0, duration = 3.5\]"):
        ref.sample(t)
