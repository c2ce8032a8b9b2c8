"""Sensor noise, sampling and transport delay in the compiled core equal the numpy path."""

from __future__ import annotations

import numpy as np
import pytest

import nonholo as nh
from nonholo.controllers import Backstepping, VelocityGain
from nonholo.references import Circle
from nonholo.sensing import Sensor

CIRCLE = Circle(v=2.5, omega=1.0)
FIELDS = ("q", "V", "V_c", "tau", "tau_delivered", "q_measured", "V_measured")


def _both(plant, ctrl, q0, **kw):
    fast = nh.simulate(plant, ctrl, CIRCLE, q0, t_final=0.4, dt=1e-3, output_every=3, **kw)
    slow = nh.simulate(
        plant, ctrl, CIRCLE, q0, t_final=0.4, dt=1e-3, output_every=3, fast=False, **kw
    )
    assert fast.info["kernel"] == "compiled" and slow.info["kernel"] == "numpy"
    return fast, slow


@pytest.mark.parametrize(
    "kw",
    [
        {"delay": 0.003},
        {"sensor": Sensor(q_std=(0.01, 0.01, 0.01), V_std=(0.02, 0.02), seed=3),
         "control_period": 0.002, "delay": 0.005},
        {"sensor": Sensor(q_std=(0.01, 0.02, 0.01), V_std=(0.02, 0.01), seed=np.arange(5)),
         "delay": 0.001},
    ],
    ids=["delay", "shared-seed noise, held, delay", "per-robot seeds"],
)  # fmt: skip
def test_sampled_dynamic_loop_matches_numpy(kw) -> None:
    plant = nh.Platform(nh.PlatformParams(com_offset=0.1, coulomb=0.2))
    ctrl = Backstepping(VelocityGain(2.0, 2.0), model=plant, k4=10.0)
    q0 = np.random.default_rng(0).normal(size=(5, 3))
    fast, slow = _both(plant, ctrl, q0, **kw)
    for name in FIELDS:
        np.testing.assert_allclose(
            getattr(fast, name), getattr(slow, name), rtol=1e-10, atol=1e-12, err_msg=name
        )
    # a positive delay: nothing reaches the wheels before the first command arrives
    n_delay = round(kw["delay"] / 1e-3)
    first = -(-n_delay // 3)  # the recorded steps 0, 3, ... before step n_delay
    assert np.all(fast.tau_delivered[:, :first] == 0)
    assert np.all(np.any(fast.tau_delivered[:, first:] != 0, axis=-1))


def test_sampled_kinematic_loop_matches_numpy() -> None:
    plant, law = nh.KinematicPlatform(0.2), VelocityGain(2.0, 2.0)
    q0 = np.random.default_rng(1).normal(size=(3, 3))
    sensor = Sensor(q_std=(0.01, 0.01, 0.01), V_std=(0.0, 0.0), seed=1)
    fast, slow = _both(plant, law, q0, delay=0.002, sensor=sensor)
    for name in ("q", "V", "V_c", "q_measured"):
        np.testing.assert_allclose(
            getattr(fast, name), getattr(slow, name), rtol=1e-10, atol=1e-12, err_msg=name
        )


def test_a_sampled_loop_with_a_numpy_only_part_runs_numpy_or_refuses_fast_true() -> None:
    class Mine(VelocityGain):  # a user's law: a numpy form only
        def command(self, t, q, ref, com_offset):
            return super().command(t, q, ref, com_offset)

    plant = nh.KinematicPlatform(0.1)
    kw = {"t_final": 0.1, "dt": 1e-2, "delay": 0.02}
    res = nh.simulate(plant, Mine(), CIRCLE, (0.0, 0.0, 0.0), **kw)
    assert res.info["kernel"] == "numpy" and "no compiled form" in res.info["kernel_reason"]
    with pytest.raises(ValueError, match=r"^fast = True: .*no compiled form"):
        nh.simulate(plant, Mine(), CIRCLE, (0.0, 0.0, 0.0), fast=True, **kw)
