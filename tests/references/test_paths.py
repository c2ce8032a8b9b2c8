"""Arc-length paths: the parameterisation (|dp/ds| = 1, heading, curvature and its rate by finite
differences), arc length against independent quadrature, projection against brute force,
PathReference and Eq. (11), the factory and the scenario registry, validation.
"""

from __future__ import annotations

import itertools
import re

import numpy as np
import pytest
from scipy.integrate import quad

from nonholo.exceptions import ScenarioError
from nonholo.references import (
    CirclePath,
    LinePath,
    PathReference,
    SplinePath,
    Waypoints,
    path_reference,
)
from nonholo.scenario import parse_scenario

WAYPOINTS = [(0.0, 0.0), (3.0, 0.0), (4.5, 2.0), (3.0, 4.0), (0.0, 4.5)]
PATHS = {
    "line": LinePath(start=(1.0, -2.0), angle=2.2, length=7.0),
    "circle_ccw": CirclePath(center=(1.0, 2.0), radius=3.0, start_angle=0.4, direction=1),
    "circle_cw": CirclePath(center=(-1.0, 0.5), radius=0.8, start_angle=-2.0, direction=-1),
    "spline": SplinePath(WAYPOINTS),
    # a spiral: curvature changes sign nowhere but keeps growing; heading turns > 2 pi
    "spiral": SplinePath(
        [
            ((1 + 0.25 * a) * np.cos(a), (1 + 0.25 * a) * np.sin(a))
            for a in np.linspace(0.0, 2 * np.pi * 1.5, 19)
        ]
    ),
}


@pytest.fixture(params=list(PATHS), ids=list(PATHS))
def path(request):
    return PATHS[request.param]


def _span(path) -> tuple[float, float]:
    """An s-range covering the path and, for finite paths, a stretch of each extension."""
    L = path.length if np.isfinite(path.length) else 12.0
    return (-1.5, L + 1.5)


# ---------------------------------------------------------------------- parameterisation
def test_unit_speed_heading_curvature_and_rate_by_finite_differences(path):
    lo, hi = _span(path)
    s = np.linspace(lo, hi, 1201)
    h = 1e-4
    g = path.evaluate(s)
    dp = (path.point(s + h) - path.point(s - h)) / (2 * h)
    # |dp/ds| = 1: central-difference error h^2 |p'''| / 6 ~ 1e-8 kappa^2
    np.testing.assert_allclose(np.hypot(dp[:, 0], dp[:, 1]), 1.0, atol=1e-7)
    # heading = direction of dp/ds (wrapped comparison)
    diff = np.angle(np.exp(1j * (np.arctan2(dp[:, 1], dp[:, 0]) - g.heading)))
    np.testing.assert_allclose(diff, 0.0, atol=1e-7)
    # curvature = d heading / ds, curvature rate = d kappa / ds; away from the spline's ends,
    # where kappa' jumps to the extension's 0 (kappa itself stays continuous, C^2)
    if isinstance(path, SplinePath):
        s = s[(np.abs(s) > 2 * h) & (np.abs(s - path.length) > 2 * h)]
        g = path.evaluate(s)
    kappa_fd = (path.heading(s + h) - path.heading(s - h)) / (2 * h)
    np.testing.assert_allclose(kappa_fd, g.curvature, atol=1e-6)
    rate_fd = (path.curvature(s + h) - path.curvature(s - h)) / (2 * h)
    np.testing.assert_allclose(rate_fd, g.curvature_rate, atol=1e-5 * (1 + np.max(np.abs(rate_fd))))


def test_heading_is_continuous(path):
    lo, hi = _span(path)
    heading = path.heading(np.linspace(lo, hi, 4001))
    assert np.max(np.abs(np.diff(heading))) < 0.05


def test_spline_length_matches_independent_quadrature_of_the_waypoint_spline():
    # the same curve timed by Waypoints at speed 1: its length is the integral of v_r dt
    ref = Waypoints(WAYPOINTS, speed=1.0)
    knots = ref.knot_times
    L = sum(
        quad(lambda t: float(ref.sample(t).V_r[0]), a, b, epsabs=1e-13, epsrel=1e-13)[0]
        for a, b in itertools.pairwise(knots)
    )
    assert PATHS["spline"].length == pytest.approx(L, rel=1e-12)
    # and a two-point spline is the straight chord
    assert SplinePath([(1.0, 1.0), (4.0, 5.0)]).length == pytest.approx(5.0, rel=1e-13)


def test_spline_passes_through_its_waypoints_in_order():
    path = PATHS["spline"]
    s = path.project(np.array(WAYPOINTS))
    assert np.all(np.diff(s) > 0)
    assert s[0] == pytest.approx(0.0, abs=1e-12) and s[-1] == pytest.approx(path.length)
    np.testing.assert_allclose(path.point(s), WAYPOINTS, atol=1e-10)


def test_extensions_continue_straight_along_the_end_tangents():
    path = PATHS["spline"]
    for s_end, sign in ((0.0, -1.0), (path.length, 1.0)):
        g = path.evaluate(s_end)
        t = np.array([np.cos(g.heading), np.sin(g.heading)])
        for ds in (0.5, 2.0):
            np.testing.assert_allclose(path.point(s_end + sign * ds), g.point + sign * ds * t)
        assert path.curvature(s_end + sign) == 0.0
        assert abs(g.curvature) < 1e-9  # the spline's ends are straight: kappa is continuous


# ---------------------------------------------------------------------- projection
@pytest.mark.slow
def test_projection_is_the_closest_point_against_brute_force(path, rng):
    lo, hi = _span(path)
    pts = path.point(rng.uniform(lo, hi, 150))
    pts = pts + rng.normal(scale=1.0, size=pts.shape)  # points off the path, on both sides
    s = path.project(pts)
    d = np.hypot(*(path.point(s) - pts).T)
    # brute force over a dense grid of the extended path (spacing ds): the grid point nearest
    # the true foot is within ds/2 of it, so (to second order) the grid's squared distance
    # exceeds the true one by at most (ds/2)^2 (1 + |kappa| d), and never by less than 0
    ds = 5e-4
    grid = np.arange(lo - 5.0, hi + 5.0, ds)
    pg = path.point(grid)
    d2_brute = np.array([np.min(np.sum((pg - p) ** 2, axis=1)) for p in pts])
    assert np.all(d**2 <= d2_brute + 1e-12)
    slack = (ds / 2) ** 2 * (1 + np.abs(path.curvature(s)) * d) * 1.01
    assert np.all(d**2 >= d2_brute - slack)
    # the closest point is an orthogonal projection
    t = np.column_stack([np.cos(path.heading(s)), np.sin(path.heading(s))])
    np.testing.assert_allclose(np.sum((pts - path.point(s)) * t, axis=1), 0.0, atol=1e-10)


def test_projection_of_points_on_the_path_returns_their_arc_length(path):
    lo, hi = _span(path)
    s = np.linspace(lo, hi, 97)
    if isinstance(path, CirclePath):
        s = np.mod(s, path.circumference)
    np.testing.assert_allclose(path.project(path.point(s)), s, atol=1e-9)


def test_projection_is_vectorised(path, rng):
    pts = rng.normal(scale=2.0, size=(4, 5, 2))
    s = path.project(pts)
    assert s.shape == (4, 5)
    np.testing.assert_allclose(s.ravel(), [path.project(p) for p in pts.reshape(-1, 2)])


def test_circle_s_guess_chooses_the_lap():
    c = PATHS["circle_ccw"]
    p = np.array([[4.0, 3.0], [-1.0, 1.0]])
    s0 = c.project(p)
    assert np.all((s0 >= 0) & (s0 < c.circumference))
    np.testing.assert_allclose(
        c.project(p, s_guess=s0 + 3 * c.circumference + 1.0), s0 + 3 * c.circumference
    )
    np.testing.assert_allclose(
        c.project(p, s_guess=s0 - 2 * c.circumference), s0 - 2 * c.circumference
    )


def test_spline_s_guess_follows_the_guessed_branch():
    # A hairpin: two branches about 1 m apart (y ~ 0 and y ~ 1). A point 0.3 m above the
    # lower branch is closest to it; with the previous projection of a point near the upper
    # branch as the guess, the local closest point on the upper branch is returned.
    x = (0.0, 2.0, 4.0, 6.0, 7.0, 6.0, 4.0, 2.0, 0.0)
    hairpin = SplinePath(list(zip(x, (0, 0, 0, 0, 0.5, 1, 1, 1, 1), strict=True)))
    p = np.array([3.0, 0.3])
    s_low = hairpin.project(p)
    s_prev = hairpin.project(np.array([3.0, 0.95]))
    s_up = hairpin.project(p, s_guess=s_prev)
    low, up = hairpin.point(s_low), hairpin.point(s_up)
    assert low[1] < 0.2 and up[1] > 0.8
    assert np.hypot(*(p - low)) < np.hypot(*(p - up))
    for s, q in ((s_low, low), (s_up, up)):  # both genuine (local) orthogonal projections
        t = np.array([np.cos(hairpin.heading(s)), np.sin(hairpin.heading(s))])
        assert abs((p - q) @ t) < 1e-10
    # a guess near the global answer gives it back
    assert hairpin.project(p, s_guess=s_low + 0.05) == pytest.approx(s_low, abs=1e-10)


def test_closest_agrees_with_project_then_evaluate(path, rng):
    pts = rng.normal(scale=2.0, size=(30, 2))
    _, g = path.closest(pts)
    ref = path.evaluate(path.project(pts))
    np.testing.assert_allclose(g.point, ref.point, atol=1e-10)
    np.testing.assert_allclose(g.curvature, ref.curvature, atol=1e-9)
    np.testing.assert_allclose(g.curvature_rate, ref.curvature_rate, atol=1e-8)


# ---------------------------------------------------------------------- PathReference
@pytest.mark.parametrize("com_offset", [0.0, 0.3])
def test_path_reference_satisfies_eq_11(path, com_offset):
    ref = PathReference(path, speed=1.7)
    T = min(ref.duration, 8.0)
    h = 1e-5
    t = np.linspace(h, T - h, 301)
    smp = ref.sample(t, com_offset)
    dq = (ref.sample(t + h, com_offset).q_r - ref.sample(t - h, com_offset).q_r) / (2 * h)
    th, v, w, d = smp.q_r[:, 2], smp.V_r[:, 0], smp.V_r[:, 1], com_offset
    # q_r' = S(q_r) V_r, S = [[cos, -d sin], [sin, d cos], [0, 1]]  (Eq. (11))
    S_V = np.column_stack(
        [v * np.cos(th) - d * w * np.sin(th), v * np.sin(th) + d * w * np.cos(th), w]
    )
    np.testing.assert_allclose(dq, S_V, atol=1e-7)
    np.testing.assert_allclose(v, 1.7)
    # dV_r is the derivative of V_r
    dV = (ref.sample(t + h).V_r - ref.sample(t - h).V_r) / (2 * h)
    np.testing.assert_allclose(smp.dV_r, dV, atol=1e-5)
    # the axle midpoint is on the path at s = speed t
    axle = smp.q_r[:, :2] - d * np.column_stack([np.cos(th), np.sin(th)])
    np.testing.assert_allclose(axle, path.point(1.7 * t), atol=1e-12)


def test_path_reference_duration_and_time_range():
    ref = PathReference(PATHS["spline"], speed=2.0)
    assert ref.duration == pytest.approx(PATHS["spline"].length / 2.0)
    assert PathReference(PATHS["circle_ccw"]).duration == np.inf
    with pytest.raises(ValueError, match=r"^t = -0\.1: outside"):
        ref.sample(np.array([0.0, -0.1]))
    with pytest.raises(ValueError, match=r"^t = .*: outside"):
        ref.sample(ref.duration + 1e-6)


# ---------------------------------------------------------------------- factory and scenarios
def test_path_reference_factory_builds_each_shape():
    line = path_reference("line", 1.5, start=(1.0, 2.0), heading=0.5, length=4.0)
    assert line.path == LinePath((1.0, 2.0), 0.5, 4.0) and line.speed == 1.5
    circle = path_reference("circle", radius=2.0, direction=-1)
    assert circle.path == CirclePath(radius=2.0, direction=-1)
    spline = path_reference("waypoints", 0.5, points=WAYPOINTS)
    assert spline.path.points == PATHS["spline"].points


@pytest.mark.parametrize(
    ("args", "kwargs", "field"),
    [
        (("square",), {}, "shape"),
        (("line",), {"center": (1.0, 0.0)}, "center"),
        (("line",), {"points": WAYPOINTS}, "points"),
        (("circle",), {"start": (1.0, 1.0)}, "start"),
        (("circle",), {"start": (0.0, 0.0)}, "start"),  # another shape's key, even at its default
        (("circle",), {"heading": 0.3}, "heading"),
        (("waypoints",), {"radius": 2.0}, "radius"),
        (("waypoints",), {}, "points"),
        (("line", 0.0), {}, "speed"),
        (("circle",), {"direction": 2}, "direction"),
    ],
)
def test_path_reference_factory_refuses_bad_keys(args, kwargs, field):
    with pytest.raises(ValueError, match=rf"^{re.escape(field)}\b"):
        path_reference(*args, **kwargs)


def _scenario(reference: dict) -> dict:
    return {
        "reference": reference,
        "controller": {"torque": "none"},
        "simulation": {"t_final": 1.0, "dt": 0.01},
    }


def test_scenario_path_types():
    sc = parse_scenario(_scenario({"type": "path", "shape": "circle", "radius": 2.0}))
    assert sc.reference.path == CirclePath(radius=2.0)
    sc = parse_scenario(_scenario({"type": "path", "shape": "line", "heading": 0.5}))
    assert sc.reference.path == LinePath(angle=0.5)
    sc = parse_scenario(
        _scenario({"type": "path", "shape": "waypoints", "points": [[0, 0], [2, 1]]})
    )
    assert isinstance(sc.reference.path, SplinePath)


@pytest.mark.parametrize(
    ("reference", "message"),
    [
        (
            {"type": "path", "shape": "line", "radius": 2.0},
            r"\[reference\] radius = 2\.0: applies only to shape 'circle'",
        ),
        ({"type": "path"}, r"\[reference\] shape is required"),
        (
            {"type": "path", "shape": "circle", "radius": -1.0},
            r"\[reference\] radius = -1\.0: must be > 0",
        ),
        ({"type": "path", "shape": "waypoints"}, r"points"),
    ],
)
def test_scenario_path_errors_name_the_key(reference, message):
    with pytest.raises(ScenarioError, match=message):
        parse_scenario(_scenario(reference))


# ---------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("factory", "kwargs", "field"),
    [
        (LinePath, {"start": (1.0, 2.0, 3.0)}, "start"),
        (LinePath, {"angle": float("nan")}, "angle"),
        (LinePath, {"length": 0.0}, "length"),
        (LinePath, {"length": float("nan")}, "length"),
        (CirclePath, {"center": (0.0, np.inf)}, "center"),
        (CirclePath, {"radius": 0.0}, "radius"),
        (CirclePath, {"direction": 0}, "direction"),
        (CirclePath, {"direction": True}, "direction"),
        (SplinePath, {"points": [(0.0, 0.0)]}, "points"),
        (SplinePath, {"points": [(0.0, 0.0), (1.0, 0.0), (0.0, 0.0)]}, "points"),
        (PathReference, {"path": "circle"}, "path"),
        (PathReference, {"path": LinePath(), "speed": -1.0}, "speed"),
    ],
)
def test_bad_inputs_raise_value_error_naming_the_field(factory, kwargs, field):
    with pytest.raises(ValueError, match=rf"^{re.escape(field)}\b"):
        factory(**kwargs)


def test_projection_refuses_points_that_are_not_2d():
    with pytest.raises(ValueError, match=r"^p = "):
        LinePath().project(np.zeros(3))


def test_compiled_warm_started_projection_keeps_the_global_nearest_point():
    # The compiled frenet first refines near its hint (a fresh table: the spline's start),
    # and keeps that local minimum only when no other piece can be nearer. On the hairpin,
    # points just above the start have a local minimum on the lower branch inside the hint's
    # window: at y = 0.2 it is the nearest point, at y = 0.7 the upper branch (0.3 m) beats
    # it, and a certificate that trusted the window would return the lower branch.
    from nonholo.kernels import compose

    x = (0.0, 2.0, 4.0, 6.0, 7.0, 6.0, 4.0, 2.0, 0.0)
    hairpin = SplinePath(list(zip(x, (0, 0, 0, 0, 0.5, 1, 1, 1, 1), strict=True)))
    q = np.array([[0.05, 0.2, 0.1], [0.06, 0.15, -0.2], [0.05, 0.7, 0.0], [0.06, 0.65, 0.3]])
    s, y, te, g = hairpin.frenet(q[:, :2], q[:, 2])
    assert np.all(y[:2] > 0) and np.all(y[2:] > 0.25)  # lower branch, then the upper one
    run = compose.evaluator(
        len(q), 3, 5, lambda b: (lambda e: lambda t, xr, ref, out: e(xr, out))(
            hairpin.compile_frenet(b)
        )
    )
    got = run(0.0, q, np.zeros((len(q), 9)))
    want = np.column_stack([s, y, te, g.curvature, g.curvature_rate])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
