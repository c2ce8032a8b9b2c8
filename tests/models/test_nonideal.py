"""Plant-side non-idealities: the seeded random disturbance, the actuator, and their composition.

Each wrapper does what it says: the random disturbance never exceeds its bound (proved by its
construction and checked here), per-robot seeds reproduce single runs bit for bit, the
delivered torque never exceeds the torque limit, and the motor envelope keeps the wheels
within the speed limit when the wheels are dynamically decoupled.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import nonholo as nh
from nonholo import controllers, references
from nonholo.models import Actuator, DisturbedPlatform, RandomDisturbance, TorqueDisturbance

T_GRID = np.linspace(0.0, 50.0, 20_001)


# ---------------------------------------------------------------------- random disturbance
@settings(max_examples=40, deadline=None)
@given(
    # (subnormal bounds would underflow in the normalisation: not a torque anyone gives)
    bound=st.tuples(*[st.one_of(st.just(0.0), st.floats(1e-6, 100.0))] * 2),
    bandwidth=st.floats(0.01, 50.0),
    n=st.integers(1, 64),
    seed=st.integers(0, 2**32),
)
@pytest.mark.slow
def test_random_disturbance_never_exceeds_its_bound(bound, bandwidth, n, seed) -> None:
    d = RandomDisturbance(bound=bound, bandwidth=bandwidth, n_components=n, seed=seed)
    freq, _, amp = d.components
    assert np.all(freq > 0) and np.all(freq <= bandwidth)
    assert np.all(amp >= 0)
    np.testing.assert_allclose(amp.sum(axis=1), bound, rtol=1e-12)
    values = d(T_GRID)
    # |sum a_j sin(.)| <= sum a_j = bound, up to the rounding of n terms
    assert np.all(np.abs(values) <= np.asarray(bound) * (1 + 1e-12) + 1e-300)


def test_random_disturbance_is_its_sum_of_sinusoids() -> None:
    d = RandomDisturbance(bound=(2.0, 1.0), bandwidth=3.0, n_components=5, seed=11)
    freq, phase, amp = d.components
    t = np.linspace(0.0, 4.0, 401)
    for i in range(2):
        explicit = sum(
            amp[i, j] * np.sin(2 * np.pi * freq[i, j] * t + phase[i, j]) for j in range(5)
        )
        np.testing.assert_allclose(d(t)[:, i], explicit, rtol=1e-13, atol=1e-13)
    # the tables come from default_rng(seed) in the documented order
    rng = np.random.default_rng(11)
    np.testing.assert_array_equal(freq, 3.0 * (1.0 - rng.random((2, 5))))
    np.testing.assert_array_equal(phase, 2 * np.pi * rng.random((2, 5)))


def test_random_disturbance_uses_most_of_its_bound() -> None:
    # not a vacuous bound: over a long window the peak reaches a good part of it
    d = RandomDisturbance(bound=1.0, bandwidth=2.0, n_components=4, seed=5)
    assert np.max(np.abs(d(T_GRID))) > 0.5


def test_per_robot_seeds_reproduce_single_disturbances_bit_for_bit() -> None:
    seeds = np.array([3, 17, 3, 2**40])
    batch = RandomDisturbance(bound=(1.0, 0.5), bandwidth=2.0, n_components=12, seed=seeds)
    assert batch.batch_size == 4
    t_series = np.linspace(0.0, 10.0, 1001)
    for i, s in enumerate(seeds):
        one = RandomDisturbance(bound=(1.0, 0.5), bandwidth=2.0, n_components=12, seed=int(s))
        assert one.batch_size is None
        np.testing.assert_array_equal(batch(0.37)[i], one(0.37))
        np.testing.assert_array_equal(batch(t_series[:, None])[:, i], one(t_series))
    # a time series is the same numbers as the times one at a time (the simulator's calls)
    np.testing.assert_array_equal(
        np.stack([batch(t) for t in t_series[:30]]), batch(t_series[:30, None])
    )
    # same seed, same disturbance; different seeds, different ones
    np.testing.assert_array_equal(batch(t_series[:, None])[:, 0], batch(t_series[:, None])[:, 2])
    assert not np.allclose(batch(t_series[:, None])[:, 0], batch(t_series[:, None])[:, 1])


@pytest.mark.slow
def test_per_robot_disturbance_seeds_reproduce_single_closed_loop_runs() -> None:
    # the Monte Carlo contract: robot i of a batch is the run with seed[i], bit for bit
    params = nh.PlatformParams(mass=10.0, inertia=5.0, wheel_radius=0.2)
    ctrl = controllers.Backstepping(controllers.VelocityGain(), model=nh.Platform(params), k4=8.0)
    ref = references.Circle(v=1.0, omega=0.5)
    seeds = np.array([4, 9, 1])

    def plant(seed):
        dist = RandomDisturbance(bound=2.0, bandwidth=1.0, n_components=8, seed=seed)
        return DisturbedPlatform(params, disturbance=dist, actuator=Actuator(torque_limit=30.0))

    batch = nh.simulate(plant(seeds), ctrl, ref, q0=(0.0, 0.0, 0.0), t_final=3.0, dt=1e-2)
    assert batch.q.shape == (3, 301, 3)
    for i, s in enumerate(seeds):
        one = nh.simulate(plant(int(s)), ctrl, ref, q0=(0.0, 0.0, 0.0), t_final=3.0, dt=1e-2)
        np.testing.assert_array_equal(batch.q[i], one.q)
        np.testing.assert_array_equal(batch.tau_applied[i], one.tau_applied)


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"bound": -1.0}, r"bound = -1.0: must be >= 0"),
        ({"bound": (1.0, -2.0)}, r"bound\[1\] = -2.0: must be >= 0"),
        ({"bound": float("nan")}, r"bound = nan: must be finite"),
        ({"bound": (1.0, 2.0, 3.0)}, r"bound = .*: must have 2 entries"),
        ({"bandwidth": 0.0}, r"bandwidth = 0.0: must be > 0"),
        ({"bandwidth": float("inf")}, r"bandwidth = inf: must be finite"),
        ({"n_components": 0}, r"n_components = 0: must be a whole number >= 1"),
        ({"n_components": 2.5}, r"n_components = 2.5: must be a whole number >= 1"),
        ({"seed": -1}, r"seed = -1: a seed must be >= 0"),
        ({"seed": 1.5}, r"seed = 1.5: must be a whole number >= 0"),
        ({"seed": True}, r"seed = true: must be a whole number"),
        ({"seed": np.array([[1, 2]])}, r"seed = .*: must be a whole number >= 0 or a 1-D"),
        ({"seed": np.array([1, -2])}, r"seed = -2: a seed must be >= 0"),
        ({"seed": np.array([], dtype=int)}, r"seed = \[\]: give at least one seed"),
    ],
)
def test_bad_random_disturbances_are_refused(kwargs, pattern) -> None:
    with pytest.raises(ValueError, match=pattern):
        RandomDisturbance(**kwargs)


# ---------------------------------------------------------------------- actuator
finite = st.floats(-1e6, 1e6)


@settings(max_examples=200, deadline=None)
@given(
    tau=st.tuples(finite, finite),
    phi=st.tuples(finite, finite),
    torque_limit=st.floats(1e-3, 1e3),
    speed_limit=st.one_of(st.floats(1e-3, 1e3), st.just(np.inf)),
)
def test_delivered_torque_never_exceeds_the_limits(tau, phi, torque_limit, speed_limit) -> None:
    act = Actuator(torque_limit=torque_limit, speed_limit=speed_limit)
    tau, phi = np.array(tau), np.array(phi)
    out = act(tau, phi)
    assert np.all(np.abs(out) <= torque_limit)
    lo, hi = act.torque_bounds(phi)
    assert np.all((lo <= out) & (out <= hi))
    # at or above the no-load speed a motor can only brake: no torque along the rotation
    assert np.all(out[phi >= speed_limit] <= 0) and np.all(out[phi <= -speed_limit] >= 0)
    # inside the envelope the command passes unchanged; outside it is clipped to the edge
    inside = (lo <= tau) & (tau <= hi)
    np.testing.assert_array_equal(out[inside], tau[inside])
    np.testing.assert_array_equal(out[tau > hi], hi[tau > hi])


def test_envelope_is_the_dc_motor_line() -> None:
    act = Actuator(torque_limit=4.0, speed_limit=8.0)
    phi = np.array([[0.0, 2.0], [-6.0, 12.0]])
    lo, hi = act.torque_bounds(phi)
    np.testing.assert_allclose(hi, [[4.0, 3.0], [4.0, 0.0]])
    np.testing.assert_allclose(lo, [[-4.0, -4.0], [-1.0, -4.0]])


def test_per_robot_actuator_limits_broadcast_over_the_batch() -> None:
    act = Actuator(torque_limit=np.array([1.0, 2.0, 3.0]), speed_limit=np.array([1.0, 2.0, 4.0]))
    tau = np.full((3, 2), 10.0)
    phi = np.array([[0.5, 0.0], [1.0, 0.0], [1.0, 0.0]])
    np.testing.assert_allclose(act(tau, phi), [[0.5, 1.0], [1.0, 2.0], [2.25, 3.0]])


def test_per_robot_torque_limits_make_a_batch_in_the_simulator() -> None:
    limits = np.array([1.0, 2.0, 3.0])
    plant = DisturbedPlatform(nh.PlatformParams(), disturbance=None, actuator=Actuator(limits))
    res = nh.simulate(
        plant,
        controllers.ConstantTorque((5.0, -5.0)),
        references.Circle(),
        q0=(0.0, 0.0, 0.0),
        t_final=0.1,
        dt=1e-2,
    )
    assert res.q.shape == (3, 11, 3)
    # no speed limit: each robot's wheels get exactly its own torque limit
    np.testing.assert_array_equal(
        res.tau_applied[..., 0], np.broadcast_to(limits[:, None], (3, 11))
    )
    np.testing.assert_array_equal(res.tau_applied[..., 1], -res.tau_applied[..., 0])


@pytest.mark.slow
def test_wheel_speeds_stay_within_the_limit_in_a_closed_loop_that_asks_for_more() -> None:
    # Decoupled wheels (m22 = m11 R^2: inertia = mass * half_track**2 at d = 0), so each
    # wheel's speed answers only its own motor, whose envelope stops at speed_limit. The
    # reference asks for wheel speeds of (3 +- 0.5 * 0.5) / 0.2 = 13.75 and 16.25 rad/s;
    # the limit is 10 rad/s.
    params = nh.PlatformParams(mass=10.0, inertia=2.5, half_track=0.5, wheel_radius=0.2)
    act = Actuator(torque_limit=5.0, speed_limit=10.0)
    plant = DisturbedPlatform(params, disturbance=None, actuator=act)
    ctrl = controllers.Backstepping(controllers.VelocityGain(), model=nh.Platform(params), k4=10.0)
    ref = references.Circle(v=3.0, omega=0.5)
    res = nh.simulate(plant, ctrl, ref, q0=(0.0, 0.0, 0.0), t_final=10.0, dt=1e-2)
    phi = plant.wheel_speeds(res.V)
    assert np.max(np.abs(phi)) <= 10.0 * (1 + 1e-12)
    assert np.max(np.abs(phi)) > 9.9  # the motors did run into the envelope
    assert np.max(np.abs(res.tau)) > 5.0  # the controller asked for more than the motors give
    assert np.max(np.abs(res.tau_applied)) <= 5.0
    # the unlimited plant does reach the asked-for speeds
    free = nh.simulate(nh.Platform(params), ctrl, ref, q0=(0.0, 0.0, 0.0), t_final=10.0, dt=1e-2)
    assert np.max(np.abs(nh.Platform(params).wheel_speeds(free.V))) > 15.0


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"torque_limit": 0.0}, r"torque_limit = 0.0: must be > 0"),
        ({"torque_limit": -1.0}, r"torque_limit = -1.0: must be > 0"),
        ({"torque_limit": float("nan")}, r"torque_limit = nan: must be a number > 0"),
        ({"speed_limit": 5.0}, r"speed_limit = 5.0: the DC-motor envelope needs a finite"),
        ({"torque_limit": 1.0, "speed_limit": -5.0}, r"speed_limit = -5.0: must be > 0"),
        ({"torque_limit": "a"}, r"torque_limit = 'a': must be a number"),
        (
            {"torque_limit": np.ones(2), "speed_limit": np.ones(3)},
            r"Actuator array fields have lengths 2 and 3",
        ),
    ],
)
def test_bad_actuators_are_refused(kwargs, pattern) -> None:
    with pytest.raises(ValueError, match=pattern):
        Actuator(**kwargs)


# ---------------------------------------------------------------------- composition
def test_wheels_receive_the_actuator_output_plus_the_disturbance() -> None:
    params = nh.PlatformParams(mass=10.0, inertia=5.0, com_offset=0.2, wheel_radius=0.5)
    dist = RandomDisturbance(bound=(0.7, 0.3), bandwidth=1.5, n_components=6, seed=2)
    act = Actuator(torque_limit=1.0, speed_limit=4.0)
    plant = DisturbedPlatform(params, disturbance=dist, actuator=act)
    res = nh.simulate(
        plant,
        controllers.ConstantTorque((3.0, -0.5)),
        references.Circle(),
        q0=(0.0, 0.0, 0.0),
        V0=(0.5, 0.1),
        t_final=2.0,
        dt=1e-2,
    )
    expected = act(res.tau, plant.wheel_speeds(res.V)) + dist(res.t)
    np.testing.assert_array_equal(res.tau_applied, expected)
    np.testing.assert_array_equal(res.tau, np.broadcast_to([3.0, -0.5], res.tau.shape))
    # the saturated command is the limit; the disturbance then moves it by at most its bound
    assert np.all(np.abs(res.tau_applied - act(res.tau, plant.wheel_speeds(res.V))) <= dist.bound)
    # the multiplier is computed from what the wheels received (full KKT system)
    _, lam = nh.Platform(params).constrained_dynamics(
        res.q, plant.kinematics(res.q, res.V), res.tau_applied
    )
    np.testing.assert_allclose(res.lam, lam, rtol=1e-10, atol=1e-10)


def test_plain_platform_applies_the_commanded_torque() -> None:
    plant = nh.Platform(nh.PlatformParams())
    res = nh.simulate(
        plant,
        controllers.ConstantTorque((1.0, 2.0)),
        references.Circle(),
        q0=(0.0, 0.0, 0.0),
        t_final=0.1,
        dt=1e-2,
    )
    np.testing.assert_array_equal(res.tau_applied, res.tau)
    assert res.tau_delivered is None and res.q_measured is None


def test_disturbed_platform_checks_its_terms() -> None:
    p = nh.PlatformParams()
    with pytest.raises(ValueError, match=r"disturbance = 1.0: must be a TorqueDisturbance"):
        DisturbedPlatform(p, disturbance=1.0)
    with pytest.raises(ValueError, match=r"actuator = 2.0: must be an Actuator or None"):
        DisturbedPlatform(p, actuator=2.0)
    # the old form keeps working
    plant = DisturbedPlatform(p, disturbance=TorqueDisturbance("constant", (1.0, 0.0)))
    np.testing.assert_array_equal(
        plant.applied_torque(0.0, np.zeros(3), np.zeros(2), np.ones(2)), [2.0, 1.0]
    )
