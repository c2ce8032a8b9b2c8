"""The Gymnasium environment nonholo/Tracking-v0: API checks, seeds, reward, dynamics."""

from __future__ import annotations

import numpy as np
import pytest

import nonholo as nh
from testdeps import require

gym = require("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from nonholo.interop.gym import ENV_ID, TrackingEnv  # noqa: E402


@pytest.mark.parametrize("action_type", ["torque", "velocity"])
def test_passes_gymnasium_env_checker(action_type: str) -> None:
    env = gym.make(ENV_ID, action_type=action_type, t_final=2.0)
    check_env(env.unwrapped)  # any warning would be an error here (filterwarnings = error)
    assert env.observation_space.shape == (7,) and env.action_space.shape == (2,)
    env.close()


def test_module_style_id_imports_and_makes_the_env() -> None:
    env = gym.make(f"nonholo.interop.gym:{ENV_ID}", action_type="velocity")
    assert isinstance(env.unwrapped, TrackingEnv) and env.unwrapped.action_type == "velocity"


def test_seeded_resets_reproduce_and_differ_by_seed() -> None:
    a, b = TrackingEnv(), TrackingEnv()
    obs_a, _ = a.reset(seed=7)
    obs_b, _ = b.reset(seed=7)
    np.testing.assert_array_equal(obs_a, obs_b)
    action = np.array([0.1, -0.05])
    for _ in range(5):
        sa, sb = a.step(action), b.step(action)
        np.testing.assert_array_equal(sa[0], sb[0])
        assert sa[1] == sb[1]
    other, _ = a.reset(seed=8)
    assert not np.array_equal(other, obs_a)
    # the offset is within the documented ranges: |dp| <= init_position, |dtheta| <= init_heading
    for seed in range(20):
        _, info = a.reset(seed=seed)
        q_r0 = a.reference.sample(0.0).q_r
        assert np.hypot(*(info["q"][:2] - q_r0[:2])) <= a.init_position
        assert abs(info["q"][2] - q_r0[2]) <= a.init_heading


def test_reward_is_the_hand_computed_tracking_cost() -> None:
    Q, dt = np.diag([1.0, 2.0, 3.0]), 0.05
    env = TrackingEnv("torque", Q=Q, R=[1e-4, 2e-4], torque_limit=100.0, dt=dt)
    obs, _ = env.reset(seed=0, options={"q0": (-1.0, -1.0, 0.0), "V0": (0.0, 0.0)})
    # reference cart at the origin heading 0: e = Rot(0)^T (p_r - p) = (1, 1), e3 = 0
    np.testing.assert_allclose(obs, [1.0, 1.0, 0.0, 0.0, 0.0, 2.5, 1.0], atol=1e-15)
    _, reward, *_ = env.step([0.5, -0.25])  # tau = (50, -25) N m
    assert reward == pytest.approx(-(1 + 2 + 1e-4 * 50**2 + 2e-4 * 25**2) * dt, rel=1e-14)
    assert reward < 0

    env = TrackingEnv("velocity", Q=Q, R=0.1, velocity_command_limit=10.0, dt=dt)
    env.reset(seed=0, options={"q0": (-1.0, -1.0, 0.0)})
    _, reward, *_ = env.step([0.3, 0.2])  # V_c = (3, 2): V_c - V_r = (0.5, 1)
    assert reward == pytest.approx(-(1 + 2 + 0.1 * (0.5**2 + 1.0)) * dt, rel=1e-14)
    env.reset(seed=0, options={"q0": env.reference.sample(0.0).q_r})
    _, reward, *_ = env.step(np.array([2.5, 1.0]) / 10.0)  # on the reference, feedforward only
    assert reward == 0.0


def test_torque_steps_equal_simulate_with_a_zero_order_hold() -> None:
    """Backstepping actions at each step reproduce nh.simulate(control_period=dt) exactly."""
    env = TrackingEnv("torque", dt=0.05, substeps=10, t_final=2.0, torque_limit=1e4)
    q0, V0 = np.array([-0.5, -0.4, 0.3]), np.array([2.5, 1.0])
    env.reset(seed=0, options={"q0": q0, "V0": V0})
    ctrl = nh.controllers.Backstepping(nh.controllers.VelocityGain(), model=env.platform, k4=10.0)
    qs, Vs = [env.q], [env.V]
    while True:
        out = ctrl.output(env.t, env.q, env.V, np.zeros(0), env.reference.sample(env.t))
        assert np.all(np.abs(out.tau) < 1e4)  # no clipping, so the actions are the law's
        _, _, terminated, truncated, _ = env.step(out.tau / 1e4)
        qs.append(env.q)
        Vs.append(env.V)
        if terminated or truncated:
            break
    assert truncated and not terminated and len(qs) == 41
    res = nh.simulate(
        env.platform, ctrl, env.reference, q0=q0, V0=V0, t_final=2.0, dt=0.005,
        control_period=0.05, output_every=10, fast=False,
    )  # fmt: skip
    np.testing.assert_allclose(np.array(qs), res.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.array(Vs), res.V, rtol=0, atol=1e-11)


def test_velocity_steps_equal_simulate_with_a_zero_order_hold() -> None:
    env = TrackingEnv("velocity", dt=0.1, substeps=5, t_final=3.0)
    q0 = np.array([-1.0, -1.0, 0.0])
    env.reset(options={"q0": q0})
    law = nh.controllers.VelocityGain(k1=2.0, k2=2.0)
    qs, total = [env.q], 0.0
    done = False
    while not done:
        V_c = law.command(env.t, env.q, env.reference.sample(env.t), 0.0)
        _, reward, terminated, truncated, info = env.step(V_c / env.velocity_command_limit)
        np.testing.assert_allclose(info["action"], V_c, rtol=1e-15)
        qs.append(env.q)
        total += reward
        done = terminated or truncated
    res = nh.simulate(
        nh.KinematicPlatform(), law, env.reference, q0=q0, t_final=3.0, dt=0.02,
        control_period=0.1, output_every=5, fast=False,
    )  # fmt: skip
    np.testing.assert_allclose(np.array(qs), res.q, rtol=0, atol=1e-12)
    assert np.linalg.norm(res.e[-1]) < 0.1 * np.linalg.norm(res.e[0])  # and it tracks
    assert total < 0


def test_termination_when_the_robot_loses_the_reference() -> None:
    env = TrackingEnv("velocity", max_error=3.0, t_final=20.0)
    env.reset(seed=1)
    steps = 0
    while True:
        obs, _, terminated, truncated, info = env.step([-1.0, 0.0])  # reverse at 10 m/s
        steps += 1
        if terminated or truncated:
            break
    assert terminated and not truncated and steps < 20  # 10 m/s for under a second
    assert np.hypot(*info["e"][:2]) > 3.0  # the error as it is ...
    assert env.observation_space.contains(obs)  # ... and the observation clipped into bounds
    with pytest.raises(RuntimeError, match=r"call reset\(\) first"):
        env.step([0.0, 0.0])


def test_bad_arguments_are_one_value_error() -> None:
    with pytest.raises(ValueError, match="action_type = 'fly': must be one of torque, velocity"):
        TrackingEnv("fly")
    with pytest.raises(ValueError, match=r"Q = .*positive semidefinite"):
        TrackingEnv(Q=[1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match="dt = "):
        TrackingEnv(dt=0.0)
    with pytest.raises(ValueError, match=r"velocity_limit = 2\.0: the reference reaches"):
        TrackingEnv(velocity_limit=2.0, velocity_command_limit=1.0)
    env = TrackingEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action = .*must be 2 finite numbers"):
        env.step([np.nan, 0.0])
    with pytest.raises(ValueError, match=r"reset options \['x0'\]: unknown"):
        env.reset(options={"x0": 1})
