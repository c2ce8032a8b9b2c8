"""Region-of-attraction bisection: known boundaries (an ellipse; a closed loop whose error
decays as exp(-k1 t) exactly), the inverse of Eq. (12), and refusals of bad arguments.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

import nonholo as nh
from nonholo.analysis.attraction import pose_from_error, region_of_attraction, tracking_converges
from nonholo.controllers import VelocityGain
from nonholo.exceptions import SimulationError
from nonholo.references import Line
from nonholo.tracking import tracking_error


def test_bisection_finds_an_ellipse_boundary(rng):
    a = np.array([2.0, 0.5, 1.0])
    directions = rng.standard_normal((20, 3))
    calls = []

    def inside(x):
        calls.append(len(x))
        return np.sum((x / a) ** 2, axis=-1) < 1.0

    r = region_of_attraction(inside, directions, 5.0, tol=1e-6)
    u = directions / np.linalg.norm(directions, axis=-1, keepdims=True)
    exact = 1.0 / np.sqrt(np.sum((u / a) ** 2, axis=-1))
    assert np.all(r <= exact) and np.all(exact - r < 1e-6)  # conservative, within tol
    assert calls[0] == 20 and max(calls) == 20  # one batched call per step
    assert len(calls) <= 1 + int(np.ceil(np.log2(5.0 / 1e-6)))


def test_bisection_reports_r_max_and_r_min_at_the_ends():
    r = region_of_attraction(
        lambda x: np.abs(x[:, 0]) < 0.3, [[1.0, 0.0], [0.0, 1.0]], [2.0, 3.0], r_min=0.5
    )
    # along e1 nothing above r_min converges; along e2 everything up to r_max does
    np.testing.assert_allclose(r, [0.5, 3.0])


def test_pose_from_error_inverts_tracking_error(rng):
    e = rng.uniform(-2, 2, (50, 3))
    e[:, 2] = rng.uniform(-3.0, 3.0, 50)
    q_r = rng.uniform(-3, 3, (50, 3))
    for d in (0.0, 0.3, -0.2):
        q = pose_from_error(e, q_r, d)
        np.testing.assert_allclose(tracking_error(q, q_r, d, 0.0), e, atol=1e-12)


@pytest.mark.slow
def test_tracking_converges_with_bisection_recovers_an_exponential_decay_boundary():
    # On a straight line with e2 = e3 = 0, Eq. (14) gives e1' = -k1 e1 exactly, so
    # |e(T)| < tol  <=>  |e1(0)| < tol exp(k1 T): a known region for the simulated predicate.
    k1, T, tol = 1.0, 2.0, 0.01
    law = VelocityGain(k1=k1, k2=2.0)
    ref = Line(speed=1.0, heading=0.3, start=(0.5, -0.2))
    converges = tracking_converges(
        nh.KinematicPlatform(), law, ref, t_final=T, dt=0.01, tol=tol, fast=False
    )
    r = region_of_attraction(converges, [[1.0, 0, 0], [-1.0, 0, 0]], 1.0, tol=1e-5)
    np.testing.assert_allclose(r, tol * np.exp(k1 * T), rtol=1e-3)


def test_tracking_converges_counts_a_blow_up_as_not_converged(monkeypatch):
    sim = sys.modules["nonholo.simulate"]  # the package attribute is the function

    calls = []

    def fake(plant, controller, reference, q0, V0, **kw):
        calls.append(len(q0))
        if len(q0) > 1 or q0[0, 0] > 0:
            raise SimulationError("boom", time=0.0, robot=0, quantity="q")
        return sim_simulate(plant, controller, reference, q0, V0, **kw)

    sim_simulate = sim.simulate
    monkeypatch.setattr(sim, "simulate", fake)
    converges = tracking_converges(
        nh.KinematicPlatform(), VelocityGain(), Line(), t_final=1.0, dt=0.01, tol=10.0, fast=False
    )
    # e1 = -0.1 puts the robot ahead (x = +0.1 > 0), e1 = +0.1 behind: only the second runs
    ok = converges(np.array([[-0.1, 0, 0], [0.1, 0, 0]]))
    np.testing.assert_array_equal(ok, [False, True])
    assert calls == [2, 1, 1]  # the batch, then one robot at a time


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"directions": [[0.0, 0.0]]}, "directions"),
        ({"r_max": 0.0}, "r_max"),
        ({"tol": 0.0}, "tol"),
        ({"r_min": -1.0}, "r_min"),
    ],
)
def test_bad_arguments_raise(kwargs, match):
    args = {"directions": [[1.0, 0.0]], "r_max": 1.0, **kwargs}
    with pytest.raises(ValueError, match=match):
        region_of_attraction(lambda x: np.ones(len(x), bool), **args)


def test_a_predicate_of_the_wrong_shape_is_refused():
    with pytest.raises(ValueError, match="converges returned shape"):
        region_of_attraction(lambda x: np.ones(1, bool), [[1.0, 0.0], [0.0, 1.0]], 1.0)
