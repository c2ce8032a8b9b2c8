"""Whole loops of the linear designs and the path follower: compiled core vs numpy RK4.

LQRTracking on a kinematic platform and through Backstepping, HInfTracking (5 controller
states) on the dynamic platform, PathFollowing on a spline path (kinematic, and the shipped
scenario path_follow.toml with backstepping), at 1e-10.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import nonholo as nh
from nonholo.controllers import Backstepping, GainSchedule, HInfTracking, LQRTracking, PathFollowing
from nonholo.references import FigureEight
from nonholo.references.paths import PathReference, SplinePath
from nonholo.scenario import load_scenario

pytest.importorskip("control")
pytest.importorskip("slycot")

RTOL, ATOL = 1e-10, 1e-12
FIG8 = FigureEight(amplitude=2.0, period=20.0)
SCHEDULE = GainSchedule.covering(FIG8, 20.0, n_v=3, n_w=3)  # cell boundaries are crossed
PLANT = nh.PlatformParams(mass=10.0, inertia=5.0, wheel_radius=0.2, half_track=0.3,
                          com_offset=0.2, friction=0.05)  # fmt: skip
SPLINE = SplinePath([(0.0, 0.0), (3.0, 0.0), (4.5, 2.0), (3.0, 4.0), (0.0, 4.5)])
SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def _both(plant, ctrl, ref, q0, **kw):
    fast = nh.simulate(plant, ctrl, ref, q0, fast=True, **kw)
    slow = nh.simulate(plant, ctrl, ref, q0, fast=False, **kw)
    assert fast.info["kernel"] == "compiled", fast.info
    assert slow.info["kernel"] == "numpy"
    return fast, slow


def _assert_same(fast, slow) -> None:
    np.testing.assert_array_equal(fast.t, slow.t)
    for name in ("q", "V", "V_c", "tau", "z"):
        a, b = getattr(fast, name, None), getattr(slow, name, None)
        if b is None:
            assert a is None, name
            continue
        assert a.shape == b.shape, name
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=ATOL, err_msg=name)


def _starts(n: int, ref, d, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return ref.sample(0.0, d).q_r + rng.normal(0.0, [0.3, 0.3, 0.2], (n, 3))


def test_lqr_on_a_kinematic_platform_matches_numpy() -> None:
    d = np.array([0.0, 0.2, 0.3, 0.1])
    law = LQRTracking((2.0, 1.0, 1.5), (1.0, 0.5), SCHEDULE)
    q0 = _starts(4, FIG8, 0.0)
    _assert_same(*_both(nh.KinematicPlatform(com_offset=d), law, FIG8, q0, t_final=1.0, dt=1e-3))


@pytest.mark.slow
def test_lqr_through_backstepping_matches_numpy() -> None:
    rng = np.random.default_rng(5)
    plant = nh.Platform(PLANT.replace(mass=rng.uniform(8, 12, 3), friction=rng.uniform(0, 0.1, 3)))
    ctrl = Backstepping(LQRTracking(schedule=SCHEDULE), model=plant, k4=rng.uniform(5, 15, 3))
    q0 = _starts(3, FIG8, 0.2)
    _assert_same(*_both(plant, ctrl, FIG8, q0, V0=(0.1, 0.0), t_final=1.0, dt=1e-3))


@pytest.mark.slow
def test_hinf_matches_numpy() -> None:
    plant = nh.Platform(PLANT.replace(mass=np.array([10.0, 11.0, 9.0])))
    model = nh.Platform(PLANT)
    ctrl = HInfTracking(model, schedule=GainSchedule.from_range((0.5, 0.8), (-0.6, 0.6), 2, 2))
    q0 = _starts(3, FIG8, 0.2)
    z0 = np.random.default_rng(1).normal(0.0, 0.1, (3, 5))
    fast, slow = _both(plant, ctrl, FIG8, q0, V0=(0.2, 0.0), z0=z0, t_final=1.0, dt=1e-3)
    assert fast.z.shape == (3, 1001, 5)
    _assert_same(fast, slow)


@pytest.mark.slow
def test_path_following_on_a_kinematic_platform_matches_numpy() -> None:
    ref = PathReference(SPLINE, 1.0)
    law = PathFollowing(SPLINE, speed=np.array([1.0, 0.8, 1.2]), k2=np.array([1.0, 2.0, 0.5]))
    q0 = np.array([[0.5, -1.0, 0.6], [-0.5, 0.5, -0.3], [1.0, 0.4, 0.1]])
    plant = nh.KinematicPlatform(com_offset=np.array([0.0, 0.2, 0.1]))
    _assert_same(*_both(plant, law, ref, q0, t_final=1.0, dt=1e-3))


@pytest.mark.slow
def test_path_follow_scenario_matches_numpy() -> None:
    sc = load_scenario(SCENARIOS / "path_follow.toml")
    fast, slow = sc.run(t_final=2.0, fast=True), sc.run(t_final=2.0, fast=False)
    assert fast.info["kernel"] == "compiled", fast.info
    assert slow.info["kernel"] == "numpy"
    _assert_same(fast, slow)


def test_path_following_with_a_speed_profile_runs_numpy() -> None:
    law = PathFollowing(SPLINE, speed=lambda t: 1.0 + 0.1 * t, speed_rate=lambda t: 0.1)
    res = nh.simulate(nh.KinematicPlatform(), law, PathReference(SPLINE, 1.0), (0.5, -1.0, 0.6),
                      t_final=0.1, dt=1e-2)  # fmt: skip
    assert res.info["kernel"] == "numpy"
