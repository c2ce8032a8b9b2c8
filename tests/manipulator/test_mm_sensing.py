"""Sensor noise, sampling and transport delay on the mobile manipulator.

The sampled controller of ``simulate._rk4`` (numpy) and of ``compose_sampled`` (compiled)
agree to 1e-10; the measurement differs from the true ``(q, nu)`` by exactly the seeded
stream's draws (``default_rng(seed)``, ``3 + n + 2 + n`` normals a sample, scaled by the
stds), so a seed reproduces a run; a delay of D steps delivers the command sent D steps
earlier (zeros before the first arrives); a sensor of the wrong width is refused.
"""

from __future__ import annotations

import numpy as np
import pytest

import nonholo as nh
from nonholo.manipulator.controllers import WholeBodyIOL
from nonholo.manipulator.references import EEWaypoints, WholeBodyReference
from nonholo.sensing import Sensor

REF = WholeBodyReference(EEWaypoints(points=[(0.6, 0.3), (1.6, -0.2)], speed=1.0))
Q_STD, NU_STD = (0.01, 0.02, 0.005, 0.01, 0.02), (0.03, 0.01, 0.02, 0.04)
FIELDS = ("q_full", "nu", "tau", "V_c", "tau_delivered", "q_measured", "V_measured")


def _run(mm, q0, **kw):
    kw = {"t_final": 0.3, "dt": 5e-3, **kw}
    return nh.simulate(mm, WholeBodyIOL(mm), REF, q0, **kw)


@pytest.mark.slow
@pytest.mark.parametrize(
    "kw",
    [
        {"sensor": Sensor(Q_STD, NU_STD, seed=np.arange(3)), "control_period": 0.01,
         "delay": 0.015, "output_every": 2},
        {"sensor": Sensor(Q_STD, NU_STD, seed=7), "delay": 0.0},
    ],
    ids=["per-robot seeds, held, delayed", "shared seed"],
)  # fmt: skip
def test_compiled_sampled_manipulator_matches_numpy(make_planar, kw) -> None:
    mm = make_planar(2)
    q0 = np.array([0.0, 0.0, 0.0, 0.2, 1.2]) + 0.05 * np.arange(3)[:, None]
    fast, slow = _run(mm, q0, **kw), _run(mm, q0, fast=False, **kw)
    assert fast.info["kernel"] == "compiled" and slow.info["kernel"] == "numpy"
    for name in FIELDS:
        np.testing.assert_allclose(
            getattr(fast, name), getattr(slow, name), rtol=1e-10, atol=1e-12, err_msg=name
        )
    assert fast.info["sensor"] == kw["sensor"].as_dict()


def test_the_measurement_is_the_state_plus_the_seeded_draws(make_planar) -> None:
    mm = make_planar(2)
    sensor = Sensor(Q_STD, NU_STD, seed=11)
    res = _run(mm, (0.0, 0.0, 0.0, 0.2, 1.2), sensor=sensor, fast=False)
    n_samples = res.t.size  # control at every step, every step recorded
    draws = np.random.default_rng(11).standard_normal((n_samples, 9)) * sensor.std
    np.testing.assert_allclose(res.q_measured - res.q_full, draws[:, :5], atol=1e-15)
    np.testing.assert_allclose(res.V_measured - res.nu, draws[:, 5:], atol=1e-15)
    # noise only reaches the plant through the controller: a noiseless run differs
    clean = _run(mm, (0.0, 0.0, 0.0, 0.2, 1.2), fast=False)
    assert np.abs(clean.q_full[-1] - res.q_full[-1]).max() > 1e-6
    again = _run(mm, (0.0, 0.0, 0.0, 0.2, 1.2), sensor=sensor, fast=False)
    np.testing.assert_array_equal(again.q_full, res.q_full)  # the seed reproduces the run


def test_a_delay_delivers_the_command_sent_that_much_earlier(make_planar) -> None:
    mm = make_planar(2)
    res = _run(mm, (0.0, 0.0, 0.0, 0.2, 1.2), delay=0.02, fast=False)
    n_delay = 4
    assert np.all(res.tau_delivered[:n_delay] == 0)  # the arm gets nothing before then
    np.testing.assert_array_equal(res.tau_delivered[n_delay:], res.tau[:-n_delay])
    assert res.info["delay"] == pytest.approx(0.02)


def test_a_sensor_of_the_wrong_width_is_refused(make_planar) -> None:
    mm = make_planar(2)
    with pytest.raises(ValueError, match=r"q_std = \[0.0, 0.0, 0.0\]: has 3 entries; a Mobile"):
        _run(mm, (0.0, 0.0, 0.0, 0.2, 1.2), sensor=Sensor(seed=1))
    with pytest.raises(ValueError, match=r"sensor = 1: must be a nonholo.sensing.Sensor"):
        _run(mm, (0.0, 0.0, 0.0, 0.2, 1.2), sensor=1)


@pytest.mark.slow
def test_a_robust_law_on_the_uncertain_study_plant_sampled_matches_numpy() -> None:
    """Time-only terms (the disturbance), Coulomb friction and torque limits in the sampled loop."""
    from pathlib import Path

    from nonholo.scenario import load_scenario

    sc = load_scenario(Path(__file__).parents[2] / "scenarios" / "mm_robust.toml")
    law = sc.laws["robust_damping"]
    kw = {"t_final": 0.2, "dt": 0.005, "delay": 0.01, "control_period": 0.01,
          "sensor": Sensor((0.001,) * 5, (0.002,) * 4, seed=3)}  # fmt: skip
    fast = nh.simulate(sc.plant, law, sc.reference, sc.q0, sc.V0, **kw)
    slow = nh.simulate(sc.plant, law, sc.reference, sc.q0, sc.V0, fast=False, **kw)
    assert fast.info["kernel"] == "compiled" and slow.info["kernel"] == "numpy"
    for name in FIELDS:
        np.testing.assert_allclose(
            getattr(fast, name), getattr(slow, name), rtol=1e-10, atol=1e-12, err_msg=name
        )
