"""The compiled kinematic laws in whole loops: compiled vs numpy RK4 to 1e-10.

Each law (input-output linearisation, the polar and time-varying posture laws, the open-loop
commands) on a kinematic platform and, through backstepping, on the dynamic platform, with
per-robot parameters; the parking scenario through the scenario module.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import nonholo as nh
from nonholo.controllers import (
    Backstepping,
    ConstantTorque,
    ConstantVelocity,
    IOLinearisation,
    PolarPosture,
    SamsonTimeVarying,
)
from nonholo.references import FigureEight, Pose
from nonholo.scenario import load_scenario

RTOL, ATOL = 1e-10, 1e-12
N = 5
EIGHT = FigureEight(amplitude=2.0, period=9.0, center=(0.2, -0.1))  # V_r and dV_r vary
GOAL = Pose((1.0, 0.5, 0.3))
PARAMS = nh.PlatformParams(mass=10.0, inertia=0.4, wheel_radius=0.1, half_track=0.25, friction=0.05)
PARK = Path(__file__).resolve().parents[1] / "scenarios" / "park.toml"


def _rng() -> np.random.Generator:
    return np.random.default_rng(2024)


def _assert_same(fast: nh.SimResult, slow: nh.SimResult) -> None:
    assert fast.info["kernel"] == "compiled", fast.info.get("kernel_reason")
    assert slow.info["kernel"] == "numpy"
    np.testing.assert_array_equal(fast.t, slow.t)
    for name in ("q", "V", "V_c", "tau", "z"):
        a, b = getattr(fast, name), getattr(slow, name)
        if b is None:
            assert a is None, name
            continue
        assert a.shape == b.shape, name
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=ATOL, err_msg=name)


def _both(plant, ctrl, ref, q0, **kw) -> tuple[nh.SimResult, nh.SimResult]:
    kw = {"t_final": 1.0, "dt": 1e-3, **kw}
    fast = nh.simulate(plant, ctrl, ref, q0, fast=True, **kw)
    slow = nh.simulate(plant, ctrl, ref, q0, fast=False, **kw)
    return fast, slow


def _law(name: str, rng: np.random.Generator):
    """A law with per-robot parameters and what it runs on: ``(law, reference, q0)``."""
    if name == "io_linearisation":
        law = IOLinearisation(b=rng.uniform(0.2, 0.8, N), k=rng.uniform(0.5, 3.0, N))
        q0 = np.array([0.5, -0.5, 2.0]) + rng.normal(0.0, 0.5, (N, 3))
        return law, EIGHT, q0
    if name == "polar":
        law = PolarPosture(gamma=rng.uniform(0.5, 1.5, N), k=rng.uniform(2, 4, N), h=2.0)
        return law, GOAL, GOAL.pose + rng.uniform(-2.0, 2.0, (N, 3))
    if name == "samson":
        law = SamsonTimeVarying(
            k1=rng.uniform(0.5, 2, N), k2=1.0, k3=rng.uniform(2, 4, N),
            frequency=rng.uniform(0.5, 3, N),
        )  # fmt: skip
        return law, GOAL, GOAL.pose + rng.uniform(-2.0, 2.0, (N, 3))
    assert name == "constant velocity"
    return ConstantVelocity(rng.uniform(-1.0, 1.0, (N, 2))), EIGHT, rng.normal(0.0, 1.0, (N, 3))


LAWS = ["io_linearisation", "polar", "samson", "constant velocity"]


@pytest.mark.parametrize("name", LAWS)
def test_law_on_the_kinematic_platform_matches_numpy(name: str) -> None:
    rng = _rng()
    law, ref, q0 = _law(name, rng)
    plant = nh.KinematicPlatform(com_offset=rng.choice([0.0, 0.2, 0.35], N))
    _assert_same(*_both(plant, law, ref, q0))


@pytest.mark.slow
@pytest.mark.parametrize("name", LAWS)
def test_law_backstepped_on_the_platform_matches_numpy(name: str) -> None:
    rng = _rng()
    law, ref, q0 = _law(name, rng)
    plant = nh.Platform(PARAMS.replace(com_offset=rng.choice([0.0, 0.1, 0.2], N)))
    ctrl = Backstepping(law, model=plant, k4=rng.uniform(5.0, 15.0, N))
    V0 = rng.normal(0.0, 0.3, (N, 2))
    _assert_same(*_both(plant, ctrl, ref, q0, V0=V0, output_every=10))


def test_time_varying_law_held_between_samples_matches_numpy() -> None:
    # zero-order hold: the law's time argument is the held sample's, not the stage's
    rng = _rng()
    law, ref, q0 = _law("samson", rng)
    plant = nh.KinematicPlatform(com_offset=0.2)
    _assert_same(*_both(plant, law, ref, q0, control_period=0.003))


def test_constant_torque_matches_numpy() -> None:
    rng = _rng()
    plant = nh.Platform(PARAMS.replace(com_offset=0.1))
    ctrl = ConstantTorque(rng.uniform(-0.5, 0.5, (N, 2)))
    fast, slow = _both(plant, ctrl, EIGHT, rng.normal(0.0, 1.0, (N, 3)), V0=(0.2, 0.1))
    _assert_same(fast, slow)
    np.testing.assert_array_equal(fast.V_c, fast.V)  # V_c is the measured V
    np.testing.assert_array_equal(fast.tau, np.broadcast_to(ctrl.tau[:, None], fast.tau.shape))


def test_parking_scenario_matches_numpy() -> None:
    # The polar law backstepped onto the dynamic platform, from 24 starts around the goal.
    sc = load_scenario(PARK)
    assert isinstance(sc.controller.kinematic, PolarPosture)
    fast = sc.run(t_final=2.0, fast=True)
    slow = sc.run(t_final=2.0, fast=False)
    _assert_same(fast, slow)
