"""The compiled loop's frames: one memoised block for the plant and its exact controller model.

The kernels are plain Python functions until a compiled run asks for them, so the memo is
checked here on a numpy table (no compilation), and the sharing on the rows and calls a
:class:`~nonholo.kernels.builder.Builder` collects.
"""

from __future__ import annotations

import re

import numpy as np

from nonholo.kernels.builder import Builder
from nonholo.manipulator import MobileManipulator, PlanarArm, _kernel
from nonholo.manipulator.controllers import WholeBodyIOL
from nonholo.manipulator.loop import ManipulatorLoop


def _table(mm, rng):
    """A one-robot table holding the packed geometry, a q, the frames rows and the memo."""
    b = Builder(1, 0)
    g = mm.pack(b)
    n = mm.n_joints
    q = b.scratch(mm.n_q)
    f = b.scratch(_kernel.frames_rows(n))
    memo = b.scratch(_kernel.memo_rows(n))
    W = np.zeros((b.next_row, 1))
    for row, value in b.param_rows:
        W[row, 0] = value
    W[q : q + mm.n_q, 0] = rng.uniform(-1, 1, mm.n_q)
    return W, g, n, q, f, memo


def test_frames_memo_computes_once_per_state_and_again_when_q_changes(make_planar):
    rng = np.random.default_rng(3)
    mm = make_planar(3)
    W, g, n, q, f, memo = _table(mm, rng)
    rows = slice(f, f + _kernel.frames_rows(n))
    _kernel.frames_memo(W, 0, q, g, n, f, memo)
    expected = W.copy()
    expected[rows] = 0.0
    _kernel.frames(expected, 0, q, g, n, f)
    np.testing.assert_array_equal(W[rows], expected[rows])  # the first call computes
    W[rows] = -7.0  # stale values: the same q must not recompute them
    _kernel.frames_memo(W, 0, q, g, n, f, memo)
    assert np.all(W[rows] == -7.0)
    W[q + 4, 0] += 1e-3  # another state: computed anew
    _kernel.frames_memo(W, 0, q, g, n, f, memo)
    check = W.copy()
    _kernel.frames(check, 0, q, g, n, f)
    np.testing.assert_array_equal(W[rows], check[rows])


def _frames_calls(plant, controller) -> set[str]:
    """The distinct argument lists of the frames calls of the loop's plant and controller."""
    make_rate, make_control = ManipulatorLoop(plant, controller).compiled_parts()
    b = Builder(1, 0)
    make_rate(b)(t="t", x=0, u=100, out=200)
    make_control(b)(t="t", x=0, ref=300, out=400)
    alias = b.functions[_kernel.frames_memo]
    return {m.group(1) for line in b.lines if (m := re.match(rf"{alias}\((.*)\)$", line))}


def test_exact_model_shares_one_frames_block_and_a_mismatched_one_does_not(make_planar):
    plant = make_planar(2)
    # the same object, and an equal model built again: one block, frames once a stage
    assert len(_frames_calls(plant, WholeBodyIOL(plant, posture=(0.0, 1.5)))) == 1
    assert len(_frames_calls(plant, WholeBodyIOL(make_planar(2), posture=(0.0, 1.5)))) == 1
    # a nominal model off by a link mass: the controller's frames are its own block
    arm = PlanarArm(lengths=[0.5, 0.4], masses=[2.5, 1.2], com=[0.22, 0.17], inertias=[0.05, 0.03])
    nominal = MobileManipulator(plant.platform, arm, mount=(0.2, 0.05, 0.3))
    assert len(_frames_calls(plant, WholeBodyIOL(nominal, posture=(0.0, 1.5)))) == 2


def test_loop_control_memo_returns_the_law_at_these_arguments(make_planar):
    """The kept last evaluation is returned only for the same law, time, state and reference."""
    from nonholo.manipulator.references import EECircle, WholeBodyReference

    plant = make_planar(2)
    law = WholeBodyIOL(plant, posture=(0.0, 1.5))
    loop = ManipulatorLoop(plant, law)
    ref = WholeBodyReference(EECircle(center=(0.9, 0.0, 0.3), radius=0.1, period=2.0))
    rng = np.random.default_rng(5)
    x1, x2 = rng.uniform(-0.5, 0.5, (2, 1, loop.nx))

    def direct(t, x):
        sample = ref.sample(np.full(1, t), plant.com_offset)
        out = law.output(t, x[:, : loop.nq], x[:, loop.nq :], x[:, :0], sample)
        return np.concatenate([out.tau, out.V_c], axis=-1)

    first = loop.control(0.0, x1, ref.sample(np.zeros(1), plant.com_offset))
    first[:] = np.nan  # the caller's array: the kept one is a copy
    again = loop.control(0.0, x1, ref.sample(np.zeros(1), plant.com_offset))
    np.testing.assert_array_equal(again, direct(0.0, x1))
    np.testing.assert_array_equal(
        loop.control(0.0, x2, ref.sample(np.zeros(1), plant.com_offset)), direct(0.0, x2)
    )
    np.testing.assert_array_equal(
        loop.control(0.5, x2, ref.sample(np.full(1, 0.5), plant.com_offset)), direct(0.5, x2)
    )


def test_dynamics_memo_computes_once_per_state_and_again_when_nu_changes(make_planar):
    """``reduced_memo`` is ``reduced`` computed once per state ``(q, nu)``."""
    rng = np.random.default_rng(11)
    mm = make_planar(3, friction=0.2)
    b = Builder(1, 0)
    g, n, nn = mm.pack(b), mm.n_joints, mm.n_nu
    q, nu = b.scratch(mm.n_q), b.scratch(nn)
    f, s = b.scratch(_kernel.frames_rows(n)), b.scratch(_kernel.reduced_rows(n))
    M, h = b.scratch(nn * nn), b.scratch(nn)
    memo = b.scratch(_kernel.state_memo_rows(n))
    W = np.zeros((b.next_row, 1))
    for row, value in b.param_rows:
        W[row, 0] = value
    W[q : q + mm.n_q, 0] = rng.uniform(-1, 1, mm.n_q)
    W[nu : nu + nn, 0] = rng.uniform(-1, 1, nn)
    rows = slice(M, M + nn * nn + nn)

    def direct(W):
        check = W.copy()
        _kernel.frames(check, 0, q, g, n, f)
        _kernel.reduced(check, 0, q, nu, g, n, f, s, M, h)
        return check[rows]

    _kernel.frames(W, 0, q, g, n, f)
    _kernel.reduced_memo(W, 0, q, nu, g, n, f, s, M, h, memo)
    np.testing.assert_array_equal(W[rows], direct(W))  # the first call computes
    M_np, h_np = mm.reduced_dynamics(W[q : q + mm.n_q, 0], W[nu : nu + nn, 0])
    np.testing.assert_allclose(W[M : M + nn * nn, 0], M_np.ravel(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(W[h : h + nn, 0], h_np, rtol=1e-12, atol=1e-12)
    W[rows] = -7.0  # stale values: the same state must not recompute them
    _kernel.reduced_memo(W, 0, q, nu, g, n, f, s, M, h, memo)
    assert np.all(W[rows] == -7.0)
    W[nu + 3, 0] += 1e-3  # another velocity, the same q: computed anew
    _kernel.reduced_memo(W, 0, q, nu, g, n, f, s, M, h, memo)
    np.testing.assert_array_equal(W[rows], direct(W))


def _dynamics_calls(plant, controller) -> tuple[set[str], int]:
    """The distinct argument lists of the loop's ``reduced_memo`` calls, and its Newton–Euler
    bias passes outside them (``generalised_force`` called by the emitters directly)."""
    make_rate, make_control = ManipulatorLoop(plant, controller).compiled_parts()
    b = Builder(1, 0)
    make_rate(b)(t="t", x=0, u=100, out=200)
    make_control(b)(t="t", x=0, ref=300, out=400)
    alias = b.functions[_kernel.reduced_memo]
    passes = b.functions.get(_kernel.generalised_force)
    calls = {m.group(1) for line in b.lines if (m := re.match(rf"{alias}\((.*)\)$", line))}
    return calls, sum(1 for line in b.lines if passes and line.startswith(f"{passes}("))


def test_exact_model_shares_one_dynamics_block_and_a_mismatched_one_does_not(make_planar):
    """With its exact model the controller's M and b are the plant's of the stage: one block."""
    from nonholo.controllers import VelocityGain
    from nonholo.manipulator.controllers import DecentralizedTracking

    plant = make_planar(2)
    # inverse dynamics M a + b from the shared block: no Newton-Euler pass of its own
    calls, passes = _dynamics_calls(plant, WholeBodyIOL(plant, posture=(0.0, 1.5)))
    assert len(calls) == 1 and passes == 0
    # the decentralised law: M from the block, the two subsystems' biases one pass each
    calls, passes = _dynamics_calls(
        plant, DecentralizedTracking(plant, compensate=False, kinematic=VelocityGain())
    )
    assert len(calls) == 1 and passes == 2
    arm = PlanarArm(lengths=[0.5, 0.4], masses=[2.5, 1.2], com=[0.22, 0.17], inertias=[0.05, 0.03])
    nominal = MobileManipulator(plant.platform, arm, mount=(0.2, 0.05, 0.3))
    calls, passes = _dynamics_calls(plant, WholeBodyIOL(nominal, posture=(0.0, 1.5)))
    # a mismatched model: the plant's block only; the model's inverse dynamics is one
    # Newton-Euler pass of its own (a mass matrix times nu_dot would cost more than the pass)
    assert len(calls) == 1 and passes == 1
