"""MPPI: the compiled cycle against its numpy reference, the softmin weights, the noise stream's
replay, and closed-loop facts (a line tracked past an obstacle it never enters)."""

from __future__ import annotations

import numpy as np
import pytest

import nonholo as nh
from nonholo.controllers import MPPI
from nonholo.controllers import mppi as M
from nonholo.kernels import compose, jit
from nonholo.references import Circle, Line

OBSTACLES = [[1.0, 0.6, 0.3], [-0.8, 1.2, 0.25], [0.3, 2.1, 0.35], [1.5, 1.8, 0.2]]


def _law(**kw: object) -> MPPI:
    base = dict(samples=96, horizon=24, obstacles=OBSTACLES, span=8.0, seed=7)
    return MPPI(Circle(v=0.4, omega=0.4), **{**base, **kw})  # type: ignore[arg-type]


@pytest.mark.parametrize("d", [0.0, 0.2])
def test_compiled_cycle_equals_numpy_cycle(d: float) -> None:
    jit.ensure_compiled()
    law = _law()
    prm = law.parameters(1, d)[0]
    q = np.array([0.1, -0.3, 0.4])
    u = np.column_stack([np.full(24, 0.3), np.linspace(-0.2, 0.2, 24)])
    cmd = np.array([0.2, 0.1])
    u_np, _ = M.mppi_cycle_numpy(q, 0.65, 13, u, cmd, law.reference_table, law.obstacles, prm)
    u_c, cmd_c = u.copy(), cmd.copy()
    M.mppi_cycle(q, 0.65, 13, u_c, cmd_c, law.reference_table, law.obstacles, prm)
    # the two differ by libm against the polynomial log/sincos (ulps), amplified by 1/lambda
    np.testing.assert_allclose(u_c, u_np, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(cmd_c, u_c[0])
    assert not np.allclose(u_np, u)  # the cycle moved the sequence


def test_compiled_noise_and_log_equal_numpy() -> None:
    jit.ensure_compiled()
    key = M.stream_key(3, 5)
    a = M.normals_numpy(key, 20001)
    b = np.empty(20001)
    M.fill_normals(b, np.uint64(key))
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-14)
    assert a[-1] == 0.0  # odd length: the unpaired last entry
    assert abs(a[:-1].mean()) < 4 / np.sqrt(20000) and abs(a[:-1].std() - 1) < 0.03
    x = np.geomspace(2.0**-60, 1.0, 997)
    got = np.array([M.log_unit(v) for v in x])
    np.testing.assert_allclose(got, np.log(x), rtol=4e-16, atol=4e-16)


def test_softmin_weights_sum_to_one_and_pick_the_best_as_lambda_vanishes() -> None:
    J = np.array([3.0, 1.25, 7.0, 1.5, 40.0])
    for lam in (10.0, 0.3, 1e-3):
        w = M.softmin_weights(J, lam)
        assert abs(w.sum() - 1.0) < 1e-15 and np.all(w >= 0)
    w = M.softmin_weights(J, 1e-3)
    assert w[1] == 1.0 and np.all(np.delete(w, 1) < 1e-100)  # e^(-0.25/1e-3) = 3e-109
    # lambda -> inf: the mean, to first order w_k = (1 - (J_k - mean J)/lambda)/K
    w = M.softmin_weights(J, 1e6)
    np.testing.assert_allclose(w, (1 - (J - J.mean()) / 1e6) / 5, rtol=1e-8)


def _run(law: MPPI, q0: object, fast: bool = True, **kw: object) -> nh.SimResult:
    return nh.simulate(
        nh.KinematicPlatform(), law, law.reference, q0, t_final=1.0, dt=0.01,
        control_period=0.05, fast=fast, **kw,
    )  # fmt: skip


@pytest.mark.slow
def test_a_seed_replays_bit_for_bit_on_any_thread_count(monkeypatch: pytest.MonkeyPatch) -> None:
    law = _law(samples=64, horizon=12)
    q0 = np.column_stack([np.linspace(-0.2, 0.2, 10), np.full(10, -0.1), np.zeros(10)])
    runs = []
    for threads in (1, 2, 2):  # forced: a machine with one core still runs two threads
        monkeypatch.setattr(compose, "_threads", lambda n=threads: n)
        monkeypatch.setattr(compose, "PARALLEL_MIN_WORK", 0)
        runs.append(_run(law, q0))
    assert runs[0].info["threads"] == 1 and runs[1].info["threads"] == 2
    np.testing.assert_array_equal(runs[0].q, runs[1].q)
    np.testing.assert_array_equal(runs[1].V_c, runs[2].V_c)
    alone = _run(law, q0[3])  # a robot's run does not depend on its place in a batch
    np.testing.assert_array_equal(alone.q, runs[0].q[3])
    other = _run(_law(samples=64, horizon=12, seed=np.arange(10) + 8), q0)
    assert not np.array_equal(other.V_c[0], runs[0].V_c[0])  # the seed matters
    slow = _run(law, q0, fast=False)  # and the numpy form is the same law
    np.testing.assert_allclose(slow.q, runs[0].q, rtol=0, atol=1e-9)


def test_mppi_tracks_a_line_around_an_obstacle_it_never_enters() -> None:
    # the line runs through the obstacle: tracking alone would drive into it. (Centred exactly
    # on the line, the detours to either side cancel in the weighted mean and MPPI stalls in
    # front of it, a known local minimum: docs/mppi.md.)
    ref = Line(speed=0.4)
    law = MPPI(ref, samples=256, horizon=30, obstacles=[[1.2, 0.1, 0.25]], span=8.0)
    res = nh.simulate(
        nh.KinematicPlatform(), law, ref, (0.0, 0.0, 0.0), t_final=6.0, dt=0.05,
        control_period=0.05, fast=True,
    )  # fmt: skip
    gap = np.hypot(res.q[:, 0] - 1.2, res.q[:, 1] - 0.1) - 0.25
    assert gap.min() > 0.05  # never inside (it keeps about the 0.15 m margin)
    assert res.q[-1, 0] > 2.0  # and it got past
    assert abs(res.q[-1, 0] - 2.4) < 0.3 and abs(res.q[-1, 1]) < 0.15  # back on the line
    assert np.all(np.abs(res.V_c[:, 0]) <= 0.5 + 1e-12)  # v_max
    assert np.all(np.abs(res.V_c[:, 1]) <= 1.9 + 1e-12)  # w_max


def test_torque_limits_are_the_wheel_torque_diamond() -> None:
    a_max, al_max = MPPI.torque_limits(
        2.0, mass=10.0, inertia=5.0, wheel_radius=0.2, half_track=0.5
    )
    plant = nh.Platform(nh.PlatformParams(mass=10.0, inertia=5.0, wheel_radius=0.2, half_track=0.5))
    for a, al in ((a_max, 0.0), (0.0, al_max), (0.5 * a_max, -0.5 * al_max)):
        tau = plant.inverse_dynamics(np.zeros(3), np.zeros(2), np.array([a, al]))
        assert abs(np.max(np.abs(tau)) - 2.0) < 1e-12


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ([[0.0, 0.0]], r"obstacles = \[\[0.0, 0.0\]\]: must be a list of \(x, y, radius\)"),
        ([[0.0, 0.0, -1.0]], r"obstacles\[0\] radius = -1.0: must be > 0"),
        (
            [[1.0, 1.0, 1.0], [np.nan, 0.0, 1.0]],
            r"obstacles\[1\] centre = \[nan, 0.0\]: must be finite",
        ),
        ("rock", r"obstacles = 'rock': must be a list"),
    ],
)
def test_bad_obstacles_are_refused_with_one_clear_message(value: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        MPPI(Line(), obstacles=value)


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match=r"samples = 1: must be a whole number >= 2"):
        MPPI(Line(), samples=1)
    with pytest.raises(ValueError, match=r"temperature = 0.0: must be > 0"):
        MPPI(Line(), temperature=0.0)
    with pytest.raises(ValueError, match=r"v_min = 1.0: must be < v_max = 0.5"):
        MPPI(Line(), v_min=1.0)
    with pytest.raises(ValueError, match=r"noise_std = \[0.2\]: must be two numbers > 0"):
        MPPI(Line(), noise_std=[0.2])
    with pytest.raises(ValueError, match=r"seed = -1: must be a whole number >= 0"):
        MPPI(Line(), seed=-1)
    with pytest.raises(ValueError, match=r"seed = 1.5: must be a whole number >= 0"):
        MPPI(Line(), seed=1.5)
