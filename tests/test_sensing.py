"""Measurement noise and transport delay: a sampled controller in the simulator.

The noise the controller saw has the stated statistics (bounds derived from the sample size),
is reproduced by its seed (per robot, bit for bit) and never touches the plant state; a delay
of D shifts the response to a time-varying open-loop input by exactly D.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

import nonholo as nh
from nonholo import controllers, references
from nonholo.controllers.base import TorqueController, TorqueOutput
from nonholo.references.base import RefSample
from nonholo.sensing import CHUNK, Sensor

PARAMS = nh.PlatformParams(mass=10.0, inertia=5.0, wheel_radius=0.2, friction=0.1)
Q_STD, V_STD = (0.02, 0.01, 0.005), (0.05, 0.03)


def tracking_run(sensor=None, delay=0.0, q0=(-0.5, -0.5, 0.0), **kw) -> nh.SimResult:
    plant = nh.Platform(PARAMS)
    ctrl = controllers.Backstepping(controllers.VelocityGain(), model=plant, k4=10.0)
    ref = references.Circle(v=1.0, omega=0.5)
    kw = {"t_final": 5.0, "dt": 1e-2, **kw}
    return nh.simulate(plant, ctrl, ref, q0=q0, sensor=sensor, delay=delay, **kw)


@dataclass(frozen=True, eq=False)
class SineTorque(TorqueController):
    """Open loop: ``tau = (a sin(2 pi f t), a cos(2 pi f t))``, whatever the measurement."""

    a: float = 1.0
    f: float = 0.7

    def output(
        self, t: float, q: np.ndarray, V: np.ndarray, z: np.ndarray, ref: RefSample
    ) -> TorqueOutput:
        V = np.asarray(V, dtype=float)
        s = 2 * np.pi * self.f * t
        tau = np.broadcast_to([self.a * np.sin(s), self.a * np.cos(s)], V.shape).copy()
        return TorqueOutput(tau, V, np.zeros((*V.shape[:-1], 0)))


# ---------------------------------------------------------------------- noise statistics
def test_noise_the_controller_saw_has_the_stated_mean_and_std() -> None:
    # 4 robots x 1001 samples = n = 4004 independent draws per component (one per control
    # sample). For a fixed seed the check is deterministic; the bounds are 5 standard errors:
    # |mean| <= 5 s / sqrt(n), |std / s - 1| <= 5 / sqrt(2 (n - 1)), |corr| <= 5 / sqrt(n),
    # which a correct N(0, s^2) sample breaks with probability below 1e-5 for any seed.
    sensor = Sensor(q_std=Q_STD, V_std=V_STD, seed=np.array([1, 2, 3, 4]))
    res = tracking_run(sensor, t_final=10.0)
    noise = np.concatenate([res.q_measured - res.q, res.V_measured - res.V], axis=-1).reshape(-1, 5)
    n = noise.shape[0]
    assert n == 4 * 1001
    std = np.array([*Q_STD, *V_STD])
    assert np.all(np.abs(noise.mean(axis=0)) <= 5 * std / np.sqrt(n))
    assert np.all(np.abs(noise.std(axis=0, ddof=1) / std - 1) <= 5 / np.sqrt(2 * (n - 1)))
    corr = np.corrcoef(noise.T)[np.triu_indices(5, 1)]
    assert np.all(np.abs(corr) <= 5 / np.sqrt(n))


def test_zero_std_components_are_measured_exactly() -> None:
    res = tracking_run(Sensor(q_std=(0.0, 0.1, 0.0), seed=5), t_final=1.0)
    np.testing.assert_array_equal(res.q_measured[:, [0, 2]], res.q[:, [0, 2]])
    np.testing.assert_array_equal(res.V_measured, res.V)
    assert np.std(res.q_measured[:, 1] - res.q[:, 1]) > 0.05


def test_noise_stream_draws_fixed_chunks_from_each_robots_generator() -> None:
    stream = Sensor(q_std=(1.0, 2.0, 3.0), V_std=(4.0, 5.0), seed=np.array([7, 8])).stream(2)
    samples = np.stack([stream.next() for _ in range(CHUNK + 3)], axis=1)  # crosses a chunk
    for i, seed in enumerate((7, 8)):
        rng = np.random.default_rng(seed)
        z = np.concatenate([rng.standard_normal((CHUNK, 5)), rng.standard_normal((CHUNK, 5))])
        np.testing.assert_array_equal(samples[i], z[: CHUNK + 3] * [1.0, 2.0, 3.0, 4.0, 5.0])


# ---------------------------------------------------------------------- seeds
def test_same_seed_same_run_different_seed_different_run() -> None:
    a = tracking_run(Sensor(Q_STD, V_STD, seed=11))
    b = tracking_run(Sensor(Q_STD, V_STD, seed=11))
    c = tracking_run(Sensor(Q_STD, V_STD, seed=12))
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.q_measured, b.q_measured)
    assert np.max(np.abs(a.q - c.q)) > 1e-4


def test_per_robot_seeds_reproduce_single_runs_bit_for_bit() -> None:
    seeds = np.array([21, 5, 21])
    q0 = np.array([[-0.5, -0.5, 0.0], [0.3, -0.2, 0.5], [0.0, 0.4, -0.3]])
    batch = tracking_run(Sensor(Q_STD, V_STD, seed=seeds), delay=0.03, q0=q0)
    for i, s in enumerate(seeds):
        one = tracking_run(Sensor(Q_STD, V_STD, seed=int(s)), delay=0.03, q0=q0[i])
        np.testing.assert_array_equal(batch.q[i], one.q)
        np.testing.assert_array_equal(batch.q_measured[i], one.q_measured)
        np.testing.assert_array_equal(batch.tau[i], one.tau)


def test_an_int_seed_gives_every_robot_the_same_noise() -> None:
    q0 = np.array([[-0.5, -0.5, 0.0], [0.3, -0.2, 0.5]])
    res = tracking_run(Sensor(Q_STD, V_STD, seed=3), q0=q0, t_final=1.0)
    # (q + n) - q recovers n to the rounding of the sum, an ulp of |q| < 8
    np.testing.assert_allclose(
        res.q_measured[0] - res.q[0], res.q_measured[1] - res.q[1], rtol=0, atol=8 * 2**-52
    )
    assert np.max(np.abs(res.q[0] - res.q[1])) > 0.1  # different robots, same noise


def test_noise_never_reaches_the_plant_state() -> None:
    # an open-loop input ignores the measurement: with or without noise the plant moves alike
    plant = nh.Platform(PARAMS)

    def run(sensor):
        return nh.simulate(
            plant,
            SineTorque(),
            references.Circle(),
            q0=(0.0, 0.0, 0.0),
            t_final=2.0,
            dt=1e-2,
            control_period=1e-2,
            sensor=sensor,
        )

    quiet, noisy = run(None), run(Sensor(Q_STD, V_STD, seed=1))
    np.testing.assert_array_equal(noisy.q, quiet.q)
    assert np.max(np.abs(noisy.q_measured - noisy.q)) > 0.01


def test_noise_degrades_tracking_with_its_size() -> None:
    base = tracking_run(t_final=8.0)
    small = tracking_run(Sensor((0.005, 0.005, 0.002), seed=1), t_final=8.0)
    large = tracking_run(Sensor((0.05, 0.05, 0.02), seed=1), t_final=8.0)
    rms = [float(np.sqrt(np.mean(r.e[-300:, :2] ** 2))) for r in (base, small, large)]
    assert rms[0] < rms[1] < rms[2]


# ---------------------------------------------------------------------- delay
@pytest.mark.parametrize("control_period", [None, 0.05])
def test_a_delay_shifts_the_open_loop_response_by_exactly_the_delay(control_period) -> None:
    plant = nh.Platform(PARAMS)
    dt, delay, t_final = 1e-2, 0.25, 3.0
    n_d = round(delay / dt)

    def run(delay, t_final):
        return nh.simulate(
            plant,
            SineTorque(),
            references.Circle(),
            q0=(0.3, -0.2, 0.4),
            t_final=t_final,
            dt=dt,
            control_period=control_period or dt,
            delay=delay,
        )

    late, prompt = run(delay, t_final), run(0.0, t_final - delay)
    # before the first command arrives the plant receives zero torque and stays at rest
    np.testing.assert_array_equal(late.tau_delivered[:n_d], 0.0)
    np.testing.assert_array_equal(
        late.q[: n_d + 1], np.broadcast_to((0.3, -0.2, 0.4), (n_d + 1, 3))
    )
    # afterwards it is the prompt response, shifted by the delay, to the last bit
    np.testing.assert_array_equal(late.q[n_d:], prompt.q)
    np.testing.assert_array_equal(late.V[n_d:], prompt.V)
    np.testing.assert_array_equal(late.tau_delivered[n_d:], prompt.tau)
    assert late.info["delay"] == pytest.approx(delay)


def test_a_kinematic_plant_stands_still_until_the_first_command_arrives() -> None:
    law = controllers.VelocityGain()
    ref = references.Circle(v=1.0, omega=0.5)
    plant = nh.KinematicPlatform()
    late = nh.simulate(plant, law, ref, q0=(-0.5, -0.5, 0.0), t_final=2.0, dt=1e-2, delay=0.1)
    np.testing.assert_array_equal(late.V[:10], 0.0)
    np.testing.assert_array_equal(late.q[:11], np.broadcast_to((-0.5, -0.5, 0.0), (11, 3)))
    assert np.all(np.abs(late.V_c[:10, 0]) > 0.1)  # the law was asking all along
    np.testing.assert_array_equal(late.V[10:], late.V_c[:-10])


def test_delay_degrades_tracking_and_the_delayed_run_is_compiled() -> None:
    base, late = tracking_run(t_final=8.0), tracking_run(delay=0.1, t_final=8.0)
    assert late.info["kernel"] == "compiled"
    assert np.max(np.abs(late.e[-100:])) > np.max(np.abs(base.e[-100:]))


# ---------------------------------------------------------------------- errors
@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"q_std": (-0.1, 0.0, 0.0)}, r"q_std\[0\] = -0.1: a standard deviation must be >= 0"),
        ({"V_std": (0.0, float("nan"))}, r"V_std = .*: must be finite"),
        ({"V_std": (0.1,)}, r"V_std has shape \(1,\): must be 2 numbers"),
        ({"q_std": [[0.1, 0.1, 0.1]]}, r"q_std has shape \(1, 3\): must be 3 numbers"),
        ({"seed": -3}, r"seed = -3: a seed must be >= 0"),
        ({"seed": 0.5}, r"seed = 0.5: must be a whole number"),
    ],
)
def test_bad_sensors_are_refused(kwargs, pattern) -> None:
    with pytest.raises(ValueError, match=pattern):
        Sensor(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"delay": -0.1}, r"delay = -0.1: must be finite and >= 0"),
        ({"delay": float("nan")}, r"delay = nan: must be finite and >= 0"),
        ({"delay": 0.015}, r"delay = 0.015: must be a whole multiple of dt = 0.01"),
        ({"delay": "1"}, r"delay = '1': must be a number >= 0"),
        ({"delay": 0.1, "method": "dop853"}, r"method = 'dop853': delay = 0.1 needs method 'rk4'"),
        (
            {"sensor": Sensor(seed=1), "method": "rk45"},
            r"method = 'rk45': sensor noise needs method 'rk4'",
        ),
        ({"sensor": 1.0}, r"sensor = 1.0: must be a nonholo.sensing.Sensor or None"),
        (
            {"sensor": Sensor(q_std=(0.1, 0.1, 0.1, 0.1))},
            r"q_std = \[0.1, 0.1, 0.1, 0.1\]: has 4 entries; a Platform measures 3",
        ),
        (
            {"sensor": Sensor(seed=np.array([1, 2, 3]))},
            r"batch sizes disagree: q0 has 2 robots; sensor(\.seed)? has 3",
        ),
    ],
)
def test_bad_sensor_and_delay_arguments_are_refused(kwargs, pattern) -> None:
    q0 = (
        np.zeros((2, 3))
        if "sensor" in kwargs and not isinstance(kwargs["sensor"], float)
        else (0.0, 0.0, 0.0)
    )
    with pytest.raises(ValueError, match=pattern):
        tracking_run(q0=q0, t_final=1.0, **kwargs)


def test_velocity_noise_is_refused_for_a_kinematic_plant() -> None:
    with pytest.raises(ValueError, match=r"V_std = \[0.1, 0.0\]: a KinematicPlatform has no"):
        nh.simulate(
            nh.KinematicPlatform(),
            controllers.VelocityGain(),
            references.Circle(),
            q0=(0.0, 0.0, 0.0),
            t_final=1.0,
            dt=1e-2,
            sensor=Sensor(V_std=(0.1, 0.0), seed=1),
        )
