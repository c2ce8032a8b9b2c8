"""A single run's per-call costs (docs/performance.md): the records are not copied, what is kept
between runs is kept by the components' identity, and the finiteness check stays exact."""

from __future__ import annotations

import dataclasses
import importlib

import numpy as np
import pytest

import nonholo as nh
from nonholo.controllers import Backstepping, VelocityGain
from nonholo.references import Circle

sim = importlib.import_module("nonholo.simulate")  # (nonholo.simulate is also the function)


def _setup(**params: float):
    plant = nh.Platform(nh.PlatformParams(**params))
    return plant, Backstepping(VelocityGain(2.0, 2.0), plant, k4=10.0), Circle(v=1.0, omega=0.5)


@pytest.mark.parametrize("fast", [True, False])
def test_the_result_is_views_of_one_recording(fast):
    plant, ctrl, ref = _setup()
    res = nh.simulate(plant, ctrl, ref, (0.1, -0.1, 0.0), t_final=0.2, dt=0.01, fast=fast)
    assert res.info["kernel"] == ("compiled" if fast else "numpy")
    # q, V and z are columns of the one state record, tau and V_c of the control record
    assert res.q.base is not None and res.q.base is res.V.base is res.z.base
    assert res.tau.base is not None and res.tau.base is res.V_c.base
    assert res.q.base is not res.tau.base
    assert res.q.shape == (21, 3) and res.V.shape == (21, 2) and res.tau.shape == (21, 2)


def test_a_replaced_component_is_validated_anew():
    plant, ctrl, ref = _setup()
    kw = {"t_final": 0.1, "dt": 0.01}
    nh.simulate(plant, ctrl, ref, np.zeros((2, 3)), **kw)  # kept: no per-robot lengths
    batched = dataclasses.replace(plant, params=plant.params.replace(mass=[9.0, 10.0, 11.0]))
    with pytest.raises(ValueError, match=r"plant\.params\.mass.*3") as err:
        nh.simulate(batched, ctrl, ref, np.zeros((2, 3)), **kw)
    assert "q0" in str(err.value)


def test_a_new_sensor_draws_its_own_noise():
    plant, ctrl, ref = _setup()
    kw = {"t_final": 0.2, "dt": 0.01}
    once = nh.Sensor(q_std=(0.01, 0.01, 0.01), seed=1)
    sensors = [once, once, nh.Sensor(q_std=(0.01, 0.01, 0.01), seed=1)]
    sensors.append(nh.Sensor(q_std=(0.01, 0.01, 0.01), seed=2))
    runs = [nh.simulate(plant, ctrl, ref, (0.1, -0.1, 0.0), sensor=s, **kw) for s in sensors]
    for run in runs[1:3]:  # a run again, and a new sensor of the same seed: the same noise
        np.testing.assert_array_equal(run.q_measured, runs[0].q_measured)
    assert not np.allclose(runs[3].q_measured[1:], runs[0].q_measured[1:])


def test_the_finiteness_check_is_exact_where_the_quick_sum_overflows():
    plant, ctrl, _ = _setup()
    loop = sim._DynamicLoop(plant, ctrl)
    t = np.arange(4) * 0.1
    X = np.full((1, 4, loop.nx), 1e308)  # finite entries whose sum overflows: no error
    U = np.zeros((1, 4, loop.nu))
    sim._check_finite(X, U, t, loop)
    X[0, 2, 3] = np.nan
    with pytest.raises(nh.SimulationError, match=r"t = 0\.2 s: V of robot 0 is nan"):
        sim._check_finite(X, U, t, loop)
