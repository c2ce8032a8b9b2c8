"""The references' compiled sampling and pure pursuit in whole loops: compiled vs numpy.

Every shipped reference fills the loop's reference table by its compiled form, equal to its
numpy ``sample`` on the half-step grid (1e-12, the finite ones up to their end); a path with
no compiled form is sampled in numpy instead. Pure pursuit, whose goal is the reference's
compiled form evaluated at ``t + lookahead`` inside the loop, runs compiled and matches the
numpy RK4 to 1e-10, on a kinematic platform and backstepped, with per-robot look-aheads, also
past the end of a finite reference (where the goal stops).
"""

from __future__ import annotations

import importlib

import numpy as np
import pytest

import nonholo as nh
from nonholo.controllers import Backstepping, PurePursuit, VelocityGain
from nonholo.references import (
    Circle,
    CirclePath,
    FigureEight,
    LinePath,
    PathReference,
    Pose,
    SplinePath,
    Waypoints,
    sample_for,
)

RTOL, ATOL = 1e-10, 1e-12
N = 5
POINTS = [(0.0, 0.0), (3.0, 0.0), (4.5, 2.0), (3.0, 4.0), (0.0, 4.5)]
REFERENCES = {
    "figure_eight": FigureEight(amplitude=2.0, period=9.0, center=(0.2, -0.1)),
    "pose": Pose((1.0, 0.5, 0.3)),
    "waypoints": Waypoints(POINTS, speed=2.0),
    "line_path": PathReference(LinePath((1.0, -1.0), angle=0.4, length=3.0), speed=1.5),
    "circle_path": PathReference(CirclePath((0.5, 0.0), 1.5, 0.3, -1), speed=1.0),
    "spline_path": PathReference(SplinePath(POINTS), speed=2.0),
}
sim = importlib.import_module("nonholo.simulate")  # (nonholo.simulate is also the function)
PARAMS = nh.PlatformParams(mass=10.0, inertia=0.4, wheel_radius=0.1, half_track=0.25, friction=0.05)


def _numpy_table(ref, offsets, t):
    """The table the numpy path's sample gives: (offsets, T, 9)."""
    out = []
    for d in offsets:
        s = sample_for(ref, t, float(d))
        q_r = np.broadcast_to(s.q_r, (t.size, 3))
        V_r = np.broadcast_to(s.V_r, (t.size, 2))
        dV_r = np.broadcast_to(s.dV_r, (t.size, 2))
        out.append(np.column_stack([q_r, np.cos(q_r[:, 2]), np.sin(q_r[:, 2]), V_r, dV_r]))
    return np.stack(out)


@pytest.mark.parametrize("name", list(REFERENCES))
def test_reference_table_is_filled_by_the_compiled_form(name, monkeypatch):
    ref = REFERENCES[name]
    dt = 0.01
    # a finite reference is sampled up to its end (the last half step clipped onto it)
    n_steps = 300 if ref.duration == np.inf else int(np.ceil(ref.duration / dt))
    d = np.array([0.2, 0.0, 0.2, -0.1])
    expected = _numpy_table(ref, np.unique(d), sim._half_step_times(n_steps, dt, ref.duration))

    def refuse(*args, **kwargs):
        raise AssertionError("the table was sampled in numpy")

    monkeypatch.setattr(sim, "sample_for", refuse)
    table, idx = sim._reference_table(ref, d, dt, n_steps, d.size)
    np.testing.assert_array_equal(idx, [2, 1, 2, 0])
    assert table.shape == expected.shape
    np.testing.assert_allclose(table, expected, rtol=1e-12, atol=1e-12)


class _UserLine(LinePath):
    """A user's path: overrides the numpy form, not the compiled one."""

    def evaluate(self, s):
        return super().evaluate(s)


def test_a_path_without_a_compiled_form_is_sampled_in_numpy():
    ref = PathReference(_UserLine((0.0, 0.5), angle=0.2), speed=1.0)
    table, _ = sim._reference_table(ref, 0.1, 0.01, 50, 1)
    t = sim._half_step_times(50, 0.01, ref.duration)
    np.testing.assert_array_equal(table, _numpy_table(ref, [0.1], t))
    # and the loop still runs compiled, with the numpy-sampled table
    plant = nh.KinematicPlatform(com_offset=0.1)
    law = VelocityGain(k1=2.0, k2=2.0)
    kw = {"t_final": 0.5, "dt": 0.01}
    fast = nh.simulate(plant, law, ref, (0.0, 0.0, 0.0), fast=True, **kw)
    slow = nh.simulate(plant, law, ref, (0.0, 0.0, 0.0), fast=False, **kw)
    assert fast.info["kernel"] == "compiled", fast.info
    np.testing.assert_allclose(fast.q, slow.q, rtol=RTOL, atol=ATOL)


def _assert_same(fast: nh.SimResult, slow: nh.SimResult) -> None:
    assert fast.info["kernel"] == "compiled", fast.info.get("kernel_reason")
    assert slow.info["kernel"] == "numpy"
    for name in ("q", "V", "V_c", "tau"):
        a, b = getattr(fast, name), getattr(slow, name)
        if b is None:
            assert a is None, name
            continue
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=ATOL, err_msg=name)


def _both(plant, ctrl, ref, q0, **kw):
    kw = {"t_final": 1.0, "dt": 1e-3, **kw}
    fast = nh.simulate(plant, ctrl, ref, q0, fast=True, **kw)
    slow = nh.simulate(plant, ctrl, ref, q0, fast=False, **kw)
    return fast, slow


PURSUED = {
    "circle": (Circle(v=1.5, omega=0.8), 1.0),
    # 1.3 s of a 1.6 s spline with look-aheads up to 0.9 s: the goal reaches the end and stops
    "waypoints_end": (Waypoints([(0.0, 0.0), (2.0, 0.5), (3.0, 2.0)], speed=2.2), 1.3),
    "spline_path": (PathReference(SplinePath(POINTS), speed=1.0), 1.0),
}


@pytest.mark.parametrize(
    "name", [pytest.param(k, marks=[pytest.mark.slow] if k == "spline_path" else []) for k in PURSUED]
)
def test_pure_pursuit_on_the_kinematic_platform_matches_numpy(name):
    ref, t_final = PURSUED[name]
    rng = np.random.default_rng(11)
    law = PurePursuit(ref, lookahead=rng.uniform(0.3, 0.9, N), k_along=rng.uniform(0.5, 2.0, N))
    q0 = ref.sample(0.0).q_r + rng.normal(0.0, [0.3, 0.3, 0.2], (N, 3))
    plant = nh.KinematicPlatform(com_offset=rng.choice([0.0, 0.2, 0.35], N))
    fast, slow = _both(plant, law, ref, q0, t_final=t_final, dt=0.005)
    _assert_same(fast, slow)
    if name == "waypoints_end":  # the run went past the goal's end for some robot
        assert t_final + law.lookahead.max() > ref.duration


@pytest.mark.slow
def test_pure_pursuit_backstepped_on_the_platform_matches_numpy():
    ref = REFERENCES["figure_eight"]
    rng = np.random.default_rng(12)
    law = PurePursuit(ref, lookahead=rng.uniform(0.3, 0.9, N), k_along=1.0)
    plant = nh.Platform(PARAMS.replace(com_offset=rng.choice([0.0, 0.1, 0.2], N)))
    ctrl = Backstepping(law, model=plant, k4=rng.uniform(5.0, 15.0, N))
    q0 = ref.sample(0.0).q_r + rng.normal(0.0, [0.3, 0.3, 0.2], (N, 3))
    fast, slow = _both(plant, ctrl, ref, q0, V0=rng.normal(0.0, 0.3, (N, 2)), output_every=10)
    _assert_same(fast, slow)


def test_pure_pursuit_of_a_reference_without_a_compiled_form_runs_numpy():
    class UserCircle(Circle):
        def sample(self, t, com_offset=0.0):
            return super().sample(t, com_offset)

    ref = UserCircle(v=1.0, omega=0.5)
    res = nh.simulate(nh.KinematicPlatform(), PurePursuit(ref), ref, (0.0, 0.1, 0.0),
                      t_final=0.1, dt=0.01)  # fmt: skip
    assert res.info["kernel"] == "numpy"
    assert "PurePursuit: reference UserCircle has no compiled form" in res.info["kernel_reason"]
