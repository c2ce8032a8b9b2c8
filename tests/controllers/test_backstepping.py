"""Backstepping torque loop (Fig. 2): with an exact model the velocity error decays as
exp(-k4 t); the paper's circle reproduction converges; bad arguments are refused.
"""

from __future__ import annotations

import numpy as np
import pytest

import nonholo as nh
from nonholo.controllers import Backstepping, ConstantVelocity, VelocityGain
from nonholo.references import Circle, FigureEight

K4 = 5.0
PARAMS = {"mass": 7.0, "inertia": 2.5, "wheel_radius": 0.35, "half_track": 0.45, "friction": 0.2}
Q0 = np.array([[-1.0, -1.0, 0.0], [0.5, 1.0, 2.0], [1.0, -0.5, -1.0]])
V0 = np.array([[0.0, 0.0], [1.0, -0.5], [-0.5, 1.0]])
REF = FigureEight(amplitude=2.0, period=9.0)  # V_r varies, so V_c_dot has every term


def run(plant, model, dt, t_final=2.0):
    ctrl = Backstepping(VelocityGain(k1=2.0, k2=2.0), model=model, k4=K4)
    return nh.simulate(plant, ctrl, REF, Q0, V0, t_final=t_final, dt=dt, fast=False)


@pytest.mark.slow
@pytest.mark.parametrize(("model", "d"), [("physical", 0.0), ("physical", 0.3), ("paper", 0.4)])
def test_exact_model_gives_exponential_velocity_error(model, d):
    plant = nh.Platform(nh.PlatformParams(**PARAMS, com_offset=d), model=model)
    dev = {}
    for dt in (4e-3, 2e-3):
        res = run(plant, plant, dt)
        err = res.V_c - res.V  # (N, T, 2)
        predicted = err[:, :1] * np.exp(-K4 * res.t)[None, :, None]
        dev[dt] = np.abs(err - predicted).max()
        norm = np.linalg.norm(err, axis=-1)
        # RK4 on y' = -k4 y has global relative error ~ k4 t (k4 dt)^4 / 120 (8e-10 at
        # t = 2 s, dt = 2 ms); the q-dynamics feed V_c an error of the same order. A bound
        # 10 times the scalar one: measured deviations are ~100 times smaller still.
        e0 = np.linalg.norm(err[:, 0], axis=-1).max()
        bound = 10 * e0 * K4 * res.t[-1] * (K4 * dt) ** 4 / 120
        assert dev[dt] < bound, (dt, dev[dt], bound)
        for t in (0.1, 0.5, 1.0, 2.0):
            i = int(np.flatnonzero(np.isclose(res.t, t))[0])
            np.testing.assert_allclose(norm[:, i], norm[:, 0] * np.exp(-K4 * t), rtol=0, atol=bound)
    assert e0 > 1.0  # the loop starts far from its command
    # the deviation is integration error: halving dt divides it by ~2^4
    assert 10.0 < dev[4e-3] / dev[2e-3] < 22.0


def test_model_mismatch_breaks_the_exponential():
    # Negative control: the same check fails by orders of magnitude when the controller's
    # model has a 30 % heavier robot, so the test above can tell an exact model apart.
    plant = nh.Platform(nh.PlatformParams(**PARAMS, com_offset=0.3))
    wrong = nh.Platform(
        nh.PlatformParams(**{**PARAMS, "mass": 1.3 * PARAMS["mass"]}, com_offset=0.3)
    )
    res = run(plant, wrong, 4e-3)
    err = res.V_c - res.V
    predicted = err[:, :1] * np.exp(-K4 * res.t)[None, :, None]
    assert np.abs(err - predicted).max() > 1e-3


@pytest.mark.slow
def test_paper_circle_reproduction_converges():
    # Section 5 with the working defaults of NOTES.md: m = 10, I = 5, rho = 2, R = 0.5,
    # d = 0, V_r = (2.5, 1), q(0) = (-1, -1, 0), V(0) = 0, k1 = k2 = 2; k4 = 10 is ours.
    plant = nh.Platform(nh.PlatformParams(mass=10.0, inertia=5.0, wheel_radius=2.0, half_track=0.5))
    ctrl = Backstepping(VelocityGain(k1=2.0, k2=2.0), model=plant, k4=10.0)
    res = nh.simulate(
        plant, ctrl, Circle(2.5, 1.0), (-1.0, -1.0, 0.0), t_final=20.0, dt=1e-2, fast=False
    )
    np.testing.assert_allclose(res.q[0], [-1.0, -1.0, 0.0])
    np.testing.assert_allclose(res.V[0], [0.0, 0.0])
    assert np.linalg.norm(res.e[-1]) < 1e-6
    np.testing.assert_allclose(res.V[-1], [2.5, 1.0], atol=1e-6)  # Fig. 5: V follows V_r
    # the robot ends on the paper's circle: radius 2.5 about (0, 2.5)
    assert np.hypot(res.q[-1, 0], res.q[-1, 1] - 2.5) == pytest.approx(2.5, abs=1e-6)


@pytest.mark.parametrize("k4", [0.0, -1.0, float("nan"), float("inf"), True])
def test_bad_k4_raises(k4):
    plant = nh.Platform(nh.PlatformParams())
    with pytest.raises(ValueError) as err:
        Backstepping(VelocityGain(), model=plant, k4=k4)
    assert str(err.value).startswith("k4"), str(err.value)


def test_bad_parts_raise():
    plant = nh.Platform(nh.PlatformParams())
    with pytest.raises(ValueError, match=r"kinematic.*KinematicController"):
        Backstepping(plant, model=plant)
    with pytest.raises(ValueError, match=r"model.*Platform"):
        Backstepping(VelocityGain(), model=nh.KinematicPlatform())
    # any kinematic law can be backstepped, not just the paper's
    assert Backstepping(ConstantVelocity((1.0, 0.2)), model=plant).n_states == 0
