"""A batch of different mobile manipulators equals each robot run alone (manipulator/batch.py).

The robots are Monte Carlo samples of scenarios/mm_robust_mc.toml (payload, links and friction
drawn per robot) under its robust-damping law, on a short horizon.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import nonholo as nh
from nonholo.manipulator import MobileManipulator, PlanarArm
from nonholo.manipulator.batch import ManipulatorBatch
from nonholo.montecarlo import build_samples, plan_from_text, stack_scenarios

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "mm_robust_mc.toml"


def _samples(k: int, t_final: float) -> list:
    text = SCENARIO.read_bytes().replace(b"t_final = 4.0", f"t_final = {t_final}".encode())
    text = text.replace(b"settle_by = 2.0", b"settle_by = 0.0")
    plan = plan_from_text(text, "mm_robust_mc.toml", n=k, seed=3)
    return [s.scenario for s in build_samples(plan, range(k))]


def test_a_batch_shares_one_structure_and_one_com_offset() -> None:
    def robot(n: int, d: float = 0.1) -> MobileManipulator:
        p = nh.PlatformParams(com_offset=d)
        return MobileManipulator(nh.Platform(p), PlanarArm([0.5] * n, [1.0] * n))

    with pytest.raises(ValueError, match=r"robots\[1\]: .*2-joint.*a batch shares one structure"):
        ManipulatorBatch([robot(3), robot(2)])
    with pytest.raises(ValueError, match=r"robots\[1\]\.platform com_offset = 0\.2: must equal"):
        ManipulatorBatch([robot(2), robot(2, 0.2)])
    with pytest.raises(ValueError, match="robots is empty"):
        ManipulatorBatch([])
    batch = ManipulatorBatch([robot(2), robot(2)])
    with pytest.raises(ValueError, match=r"a batch of 2 manipulators needs one initial pose row"):
        nh.simulate(batch, None, None, np.zeros(5))


@pytest.mark.slow
def test_numpy_batch_of_different_robots_equals_each_robot_alone() -> None:
    scenarios = _samples(3, 0.03)
    stacked = stack_scenarios(scenarios)
    assert isinstance(stacked.plant, ManipulatorBatch)
    masses = [r.payload.mass for r in stacked.plant.robots]
    assert len(set(masses)) == 3  # three different robots
    batch = stacked.run(fast=False)
    for i, sc in enumerate(scenarios):
        alone = sc.run(fast=False)
        for name in ("q_full", "nu", "tau", "z"):
            a, b = getattr(alone, name), getattr(batch, name)[i]
            np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12, err_msg=name)


@pytest.mark.slow
def test_compiled_batch_equals_each_robot_alone_bit_for_bit_and_the_numpy_batch() -> None:
    scenarios = _samples(3, 0.03)
    stacked = stack_scenarios(scenarios)
    batch = stacked.run()
    assert batch.info["kernel"] == "compiled"
    for i, sc in enumerate(scenarios):
        alone = sc.run()
        for name in ("q_full", "nu", "tau", "z"):
            np.testing.assert_array_equal(getattr(batch, name)[i], getattr(alone, name), name)
    numpy = stacked.run(fast=False)
    for name in ("q_full", "nu", "tau"):
        np.testing.assert_allclose(getattr(batch, name), getattr(numpy, name), rtol=0, atol=1e-10)
    # the robots differ, and so do their runs
    assert np.abs(batch.tau[0] - batch.tau[1]).max() > 1e-6


def test_a_batch_result_has_each_robots_platform_and_limits_and_saves(tmp_path: Path) -> None:
    # A batch's result is one SimResult: its platform values are the robots' own (an array
    # where they differ), its joint limits each robot's, and it saves without its robots'
    # differing arms (each robot's own run holds its arm).
    scenarios = _samples(2, 0.01)
    stacked = stack_scenarios(scenarios)
    batch = stacked.run(fast=False)
    robots = stacked.plant.robots
    np.testing.assert_array_equal(
        np.broadcast_to(batch.half_track, 2), [r.platform.params.half_track for r in robots]
    )
    for i, sc in enumerate(scenarios):
        alone = sc.run(fast=False)
        np.testing.assert_array_equal(batch.joint_limit_violation[i], alone.joint_limit_violation)
        for name, value in alone.metrics.items():  # robot i's metrics are its run alone's
            np.testing.assert_allclose(batch.metrics[name][i], value, rtol=1e-12, err_msg=name)
    arms_differ = robots[0].arm.lengths[0] != robots[1].arm.lengths[0]
    assert (batch.arm is None) == arms_differ
    written = batch.save(tmp_path / "run")
    with np.load(written["npz"]) as z:
        assert z["joints"].shape[0] == 2
        assert ("arm" in z.files) != arms_differ


def test_a_batch_takes_a_sensor_and_a_delay_as_one_robot_does() -> None:
    scenarios = _samples(2, 0.01)
    stacked = stack_scenarios(scenarios)
    n = stacked.plant.n_joints
    sensor = nh.Sensor(q_std=[1e-3] * (3 + n), V_std=[1e-3] * (2 + n), seed=[1, 2])
    dt = stacked.sim["dt"]
    batch = stacked.run(fast=False, sensor=sensor, delay=2 * dt)
    for i, sc in enumerate(scenarios):
        alone = sc.run(fast=False, sensor=nh.Sensor(
            q_std=[1e-3] * (3 + n), V_std=[1e-3] * (2 + n), seed=i + 1), delay=2 * dt)  # fmt: skip
        np.testing.assert_allclose(batch.q_full[i], alone.q_full, rtol=1e-12, atol=1e-12)
