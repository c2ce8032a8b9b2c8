"""The one composer: a closed loop's compiled RK4 generated from its components' compiled forms.

:func:`compose` asks the plant and the controller for their emitters (through the
:class:`~nonholo.kernels.builder.Builder`), writes the loop as Python source into a module file
under ``cache_dir()/generated`` named by the hash of that source and of nonholo's sources,
imports it and returns its entry points. The loop is ``simulate._rk4`` (the numpy reference),
for a chunk of robots at a time:

* state ``x = (plant state, controller state z)``; the controller's output ``u`` holds the
  plant input first and ``z_dot`` at ``zdot_row``;
* the controller at every stage (``every_stage``) or held over ``hold`` steps (zero-order hold);
* the reference sampled once in numpy on the half-step grid (it does not depend on the state),
  one table per distinct tracked-point offset, so references need no compiled form;
* the records written only at the requested steps.

Numba's cache then keeps the compiled loop on disk: a second process with the same combination
imports the generated module and loads its machine code instead of compiling.

Robots are split into chunks of at most :data:`CHUNK`, a chunk is one task (the time loop
inside) of a pool of Python threads: the compiled chunk function releases the GIL, so the
threads run in parallel without numba's ``parallel=True``, whose compilation would cost about
as much again as the loop's own. A robot's result does not depend on the thread count or on its
place in a chunk (no fast-math: ``fastmath=False`` in :func:`~nonholo.kernels.kernel`).
"""

from __future__ import annotations

import collections
import hashlib
import importlib.util
import os
import sys
import tempfile
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from nonholo.kernels import jit
from nonholo.kernels.builder import REF_ROWS, TABLE_BYTES, Builder, TimeTerm

__all__ = ["CHUNK", "Composed", "compose", "evaluator"]

#: Most robots a chunk holds: a chunk's table stays in the L1/L2 cache and its loop over robots
#: is the one LLVM vectorises.
CHUNK = 64


def _threads() -> int:
    """Threads a batch may use: numba's count (``NUMBA_NUM_THREADS``, default the cores)."""
    return int(jit.ensure_compiled().get_num_threads())


def chunk_width(n: int) -> int:
    """The compiled width of a chunk for a batch of n robots: 1, 8 or :data:`CHUNK`.

    The width is a constant of the generated code (so that LLVM knows every row of the table
    is disjoint from every other and vectorises the loops over robots), and a chunk's unused
    columns are computed too: one robot runs scalar, a small batch in chunks of 8.
    """
    return 1 if n == 1 else 8 if n < 2 * CHUNK else CHUNK


#: Below this many robot-steps (a few ms), the serial loop: threads would not pay off.
PARALLEL_MIN_WORK = 10_000


def _threads_for(n_chunks: int, work: int) -> int:
    """Threads a run of ``n_chunks`` chunks and ``work`` robot-steps uses (one: no pool)."""
    if n_chunks < 2 or work < PARALLEL_MIN_WORK:
        return 1
    return min(_threads(), n_chunks)


_LOADED: dict[str, ModuleType] = {}

Emitter = Callable[..., None]


@dataclass(frozen=True)
class Composed:
    """A generated closed loop and the packed parameters of one batch."""

    module: ModuleType
    prow: np.ndarray
    P: np.ndarray
    nx: int
    nu: int
    key: str
    width: int
    arrays: tuple[np.ndarray, ...]
    time_terms: tuple[TimeTerm, ...] = ()
    #: time_table's results by (dt, n_steps): a loop composed once and run again reuses them
    tables: dict[tuple[float, int], tuple[np.ndarray, np.ndarray]] = field(
        default_factory=dict, compare=False, repr=False
    )

    def time_table(self, dt: float, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
        """The tabulated time-only terms on the half-step grid: ``(table, index)``.

        ``table[r, s]`` holds every term (side by side) at half step r (of at least
        ``2 n_steps + 1``) for the s-th distinct combination of their parameter sets,
        ``index[i]`` robot i's combination; a (1, 1, 1) placeholder when there are none.
        Time-major: a stage's loads of a chunk's robots (neighbours are different draws,
        hence different sets) fall in one contiguous row of the table, not one cache line a
        robot strided by the whole grid.
        """
        key = (float(dt), int(n_steps))
        if key not in self.tables:
            if len(self.tables) > 4:
                self.tables.clear()
            self.tables[key] = time_table(self.time_terms, dt, n_steps)
        return self.tables[key]

    def run(
        self,
        x0: np.ndarray,
        ref_tab: np.ndarray,
        ref_idx: np.ndarray,
        dt: float,
        n_steps: int,
        hold: int,
        out_idx: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, int]:
        """Integrate; returns the records ``X`` (N, T, nx), ``U`` (N, T, nu) and the threads."""
        n = x0.shape[0]
        X = np.empty((n, out_idx.size, self.nx))
        U = np.empty((n, out_idx.size, self.nu))
        width = self.width
        chunks = range(-(-n // width))
        threads = _threads_for(len(chunks), n * n_steps)
        x0 = np.ascontiguousarray(x0, dtype=float)
        time_tab, time_idx = self.time_table(dt, n_steps)
        args = (x0, self.P, self.prow, ref_tab, ref_idx, time_tab, time_idx, float(dt))
        args += (np.int64(n_steps),)
        args += (np.int64(hold), out_idx, X, U, self.arrays)

        def one(c: int) -> None:
            self.module.chunk(np.int64(c), *args)

        if threads == 1:
            for c in chunks:
                one(c)
        else:  # the chunk function releases the GIL: threads run it in parallel
            with ThreadPoolExecutor(threads) as pool:
                list(pool.map(one, chunks))
        return X, U, threads


def _block(lines: list[str], indent: int) -> str:
    pad = " " * indent
    return "".join(f"{pad}{line}\n" for line in lines) if lines else f"{pad}pass\n"


class Row:
    """A row of ``W`` given at run time: ``name + offset`` in the generated source.

    Emitters compute their inputs' and outputs' rows by adding to the rows they are given
    (``x + 3`` is V); in a stage function those are the function's arguments.
    """

    def __init__(self, name: str, offset: int = 0) -> None:
        self.name, self.offset = name, offset

    def __add__(self, k: int) -> Row:
        return Row(self.name, self.offset + int(k))

    def __str__(self) -> str:
        return f"{self.name} + {self.offset}" if self.offset else self.name


def _function(name: str, args: str, lines: list[str], rows: int, width: int) -> str:
    """A compiled loop over a chunk's robots around the per-robot ``lines``.

    It takes the chunk's table flat and views it with a constant shape
    (:mod:`nonholo.kernels._intrinsics`): LLVM then knows each row's address and that the rows
    do not overlap, which it must know to vectorise.
    """
    return (
        f"@numba.njit(**_JIT)\ndef {name}(Wp, {args}, arrays):\n"
        f"    W = numba.carray(Wp, ({rows}, {width}))\n"
        f"{_block(_robots(width, lines), 4)}\n\n"
    )


#: Blocks of more rows than this are written as a loop over their rows, not row by row: a
#: controller with hundreds of states (a neural law's weights) otherwise made the generated
#: loop thousands of lines long, and its first compilation take minutes.
UNROLL_ROWS = 32


def _per_row(n: int, line: Callable[[Callable[[int], str]], list[str]]) -> list[str]:
    """Robot j's statements ``line(r)`` for each row offset ``a < n`` of a block.

    ``line`` receives ``r``, which writes row ``base + a``: the literal row while the block
    has at most :data:`UNROLL_ROWS` rows (one statement per row), else ``base + a`` inside
    ``for a in range(n)``, a loop that :func:`_robots` puts around the loop over the robots
    (rows outside, robots inside: each statement then runs over a row's contiguous robots,
    which LLVM vectorises; the other way round it strides over the rows, scalar).
    """
    if n <= UNROLL_ROWS:
        return [stmt for a in range(n) for stmt in line(lambda base, a=a: str(base + a))]
    return [f"{_ROWS} {n}", *line(lambda base: f"{base} + a"), _END_ROWS]


_ROWS, _END_ROWS = "#rows", "#end rows"


def _robots(width: int, lines: list[str]) -> list[str]:
    """Robot j's statements ``lines`` as loops over the chunk's ``width`` robots.

    The statements run in ``for j in range(width)``; a block of :func:`_per_row` rows in a
    loop over its rows becomes ``for a: for j:`` of its own, between the loops over the robots
    of the statements before and after it. The robots are independent (robot j touches column
    j of the table only), so splitting the loop over them changes no result, as long as no
    local name carries a value across the split: a statement after a block must be a write to
    the table (``W[...] = ...``), which is checked.
    """
    out: list[str] = []
    plain: list[str] = []
    block: list[str] | None = None
    rows = 0

    def flush() -> None:
        if plain:
            out.extend([f"for j in range({width}):", *("    " + stmt for stmt in plain)])
            plain.clear()

    for stmt in lines:
        if block is None and stmt.startswith(_ROWS + " "):
            flush()
            block, rows = [], int(stmt.split()[1])
        elif block is not None and stmt == _END_ROWS:
            out.extend([f"for a in range({rows}):", f"    for j in range({width}):"])
            out.extend("        " + row for row in block)
            block = None
        elif block is not None:
            block.append(stmt)
        else:
            if out and not stmt.startswith("W["):
                raise ValueError(f"after a block of rows, {stmt!r} must write the table W")
            plain.append(stmt)
    flush()
    return out


def _copy_rows(n: int, src: int, dst: int) -> list[str]:
    """``W[dst + a, j] = W[src + a, j]`` for ``a < n`` (:func:`_per_row`)."""
    return _per_row(n, lambda r: [f"W[{r(dst)}, j] = W[{r(src)}, j]"])


def _rk4_update(s: int, nx: int, RX: int, RY: int, RK1: int, RS: int, RK: int) -> list[str]:
    """Robot j's RK4 bookkeeping after stage s's rate (in RK): the one RK4 of the core.

    As ``simulate._rk4``: k1 kept, k2 + k3 summed, the next stage state ``x + h k``, and at the
    fourth stage ``x + h6 (k1 + 2 (k2 + k3) + k4)``.
    """

    def line(r: Callable[[int], str]) -> list[str]:
        lines = []
        if s == 1:
            lines.append(f"W[{r(RK1)}, j] = W[{r(RK)}, j]")
        elif s == 2:
            lines.append(f"W[{r(RS)}, j] = W[{r(RK)}, j]")
        elif s == 3:
            lines.append(f"W[{r(RS)}, j] = W[{r(RS)}, j] + W[{r(RK)}, j]")
        if s < 3:
            lines.append(f"W[{r(RY)}, j] = W[{r(RX)}, j] + h2 * W[{r(RK)}, j]")
        elif s == 3:
            lines.append(f"W[{r(RY)}, j] = W[{r(RX)}, j] + dt * W[{r(RK)}, j]")
        else:
            lines.append(
                f"W[{r(RX)}, j] = W[{r(RX)}, j] + h6 * "
                f"(W[{r(RK1)}, j] + 2.0 * W[{r(RS)}, j] + W[{r(RK)}, j])"
            )
        return lines

    return _per_row(nx, line)


def compose(
    n: int,
    plant_nx: int,
    nz: int,
    nu: int,
    zdot_row: int,
    make_rate: Callable[[Builder], Emitter],
    make_control: Callable[[Builder], Emitter],
    every_stage: bool,
    width: int | None = None,
    label: str = "a closed loop of the simulation core",
    ref_rows: int = REF_ROWS,
    half_steps: int = 0,
) -> Composed:
    """Generate, compile (or load from the cache) and return the closed loop of a combination.

    Parameters
    ----------
    n : int
        Robots.
    plant_nx, nz, nu : int
        Plant state, controller state and controller output widths.
    zdot_row : int
        Where ``z_dot`` starts in the controller output.
    make_rate : callable
        ``make_rate(builder)`` packs the plant and returns ``emit(t, x, u, out)``, which writes
        the plant state's rate (``plant_nx`` rows at ``out``) from the state at ``x`` and the
        input at ``u``.
    make_control : callable
        ``make_control(builder)`` packs the controller and returns ``emit(t, x, ref, out)``,
        which writes its ``nu`` outputs at ``out`` from the state at ``x`` and the reference
        block at ``ref``.
    every_stage : bool
        Evaluate the controller at every RK4 stage, or (False) hold it over ``hold`` steps.
    width : int, optional
        Robots per chunk; default :func:`chunk_width` of n.
    label : str
        What the loop is, for the "compiling ..." notice of its first run.
    ref_rows : int
        Rows of the reference block (the platform's 9; the mobile manipulator's whole-body
        block has ``manipulator.references.MM_REF_ROWS``); the table's last axis.
    half_steps : int
        Times of the run's half-step grid (``2 n_steps + 1``), which lets the components'
        time-only terms be tabulated (:meth:`~nonholo.kernels.builder.Builder.time_function`);
        0: evaluated in the loop.

    Notes
    -----
    Two generated functions hold the components, each inlining them once: ``stage_cr`` (the
    controller, then the plant's rate) and, for a held controller, ``stage_r`` (the rate
    alone); each loops over the chunk's robots, which LLVM vectorises. ``chunk`` is the RK4
    around them, calling one of them per stage: four calls a step, whatever the components.
    """
    width = chunk_width(n) if width is None else int(width)
    nx = plant_nx + nz
    RX, RY, RK1, RS, RK, RU = 0, nx, 2 * nx, 3 * nx, 4 * nx, 5 * nx
    # Every stage evaluates its components at the same rows (constants of the generated
    # functions, so that LLVM sees the rows are disjoint and vectorises): the stage state in
    # RY, the reference in RR, the controller output in RUS, the rate in RK. Held, RUS is the
    # held output RU itself; evaluated at every stage, RUS is a block of its own and the first
    # stage's output is copied to RU, which is recorded.
    RUS = RU if not every_stage else RU + nu
    RR = RUS + nu if every_stage else RU + nu
    b = Builder(n, RR + ref_rows, half_steps)
    emit_rate = make_rate(b)
    emit_control = make_control(b)
    b.take()
    zdot = _copy_rows(nz, RUS + zdot_row, RK + plant_nx)
    emit_control("t", RY, RR, RUS)
    control_lines = b.take()
    emit_rate("t", RY, RUS, RK)
    rate_lines = b.take() + zdot
    rows = b.next_row
    functions = _function("stage_cr", "t", control_lines + rate_lines, rows, width)
    if not every_stage:
        functions += _function("stage_r", "t", rate_lines, rows, width)

    def stage(s: int, control: bool) -> list[str]:
        """RK4 stage s (1..4) for the chunk's robots."""
        t = ("t", "t + h2", "t + h2", "(k + 1) * dt")[s - 1]
        lines = []
        if s == 1:
            lines += _robots(width, _copy_rows(nx, RX, RY))
        if s != 3:  # stage 3 reads stage 2's reference, at the same time
            r = f"r + {(0, 1, 1, 2)[s - 1]}"
            lines += _reference_lines(ref_rows, width, RR, r)
            lines += _time_lines(b.time_terms, width, r)
        if every_stage or (control and s == 1):
            lines.append(f"stage_cr(Wp, {t}, arrays)")
        else:
            lines.append(f"stage_r(Wp, {t}, arrays)")
        update = []
        if every_stage and s == 1:
            update += _copy_rows(nu, RUS, RU)
        update += _rk4_update(s, nx, RX, RY, RK1, RS, RK)
        return [*lines, *_robots(width, update)]

    step_control = [line for s in (1, 2, 3, 4) for line in stage(s, True)]
    if every_stage:
        steps = _block(step_control, 8)
    else:  # the controller at the held steps only
        step_held = [line for s in (1, 2, 3, 4) for line in stage(s, False)]
        steps = (
            "        if k % hold == 0:\n"
            + _block(step_control, 12)
            + "        else:\n"
            + _block(step_held, 12)
        )
    # the law at the final time (its rate, into RK, is not used)
    final_control = _robots(width, _copy_rows(nx, RX, RY))
    final_control += [
        *_reference_lines(ref_rows, width, RR, "2 * n_steps"),
        *_time_lines(b.time_terms, width, "2 * n_steps"),
        "stage_cr(Wp, t_end, arrays)",
    ]
    final_control += _robots(width, _copy_rows(nu, RUS, RU))
    prow, P = b.param_table()
    source = _TEMPLATE.format(
        imports=_imports(b),
        functions=functions,
        rows=rows,
        nx=nx,
        nu=nu,
        RX=RX,
        RU=RU,
        RR=RR,
        ref_rows=ref_rows,
        width=width,
        every_stage=every_stage,
        steps=steps,
        final_control=_block(final_control, 8),
    )
    module, key = _load(source, label=label)
    return Composed(
        module, prow, np.ascontiguousarray(P), nx, nu, key, width, tuple(b.arrays),
        tuple(b.time_terms),
    )  # fmt: skip


def compose_sampled(
    n: int,
    plant_nx: int,
    nz: int,
    nu: int,
    zdot_row: int,
    n_meas: int,
    n_in: int,
    make_rate: Callable[[Builder], Emitter],
    make_control: Callable[[Builder], Emitter],
    width: int | None = None,
    label: str = "a closed loop of the simulation core",
    half_steps: int = 0,
    ref_rows: int = REF_ROWS,
) -> Composed:
    """The closed loop under a sampled controller: ``simulate._rk4`` with noise and delay, compiled.

    Every ``hold`` steps the controller sees the state plus the measurement noise on its first
    ``n_meas`` entries; its output is held, and its plant part (the first ``n_in`` outputs:
    the platform's two wheel torques, the mobile manipulator's wheel and joint torques)
    reaches the plant ``n_delay`` steps later, through a queue of the sent outputs (the plant
    gets zeros until the first arrives). Other arguments as :func:`compose`; the module's
    ``chunk`` also records the delivered plant input and the measurement.
    """
    width = chunk_width(n) if width is None else int(width)
    nx = plant_nx + nz
    RX, RY, RK1, RS, RK, RU = 0, nx, 2 * nx, 3 * nx, 4 * nx, 5 * nx
    RUP = RU + nu  # the plant's input: the held output with the delivered plant part
    RM = RUP + nu  # the state the controller sees
    RD = RM + nx  # the delivered plant part
    RR = RD + n_in
    b = Builder(n, RR + ref_rows, half_steps)
    emit_rate = make_rate(b)
    emit_control = make_control(b)
    b.take()
    emit_control("t", RM, RR, RU)
    control_lines = b.take()
    emit_rate("t", RY, RUP, RK)
    zdot = _copy_rows(nz, RUP + zdot_row, RK + plant_nx)
    rate_lines = b.take() + zdot
    rows = b.next_row
    functions = _function("stage_c", "t", control_lines, rows, width)
    functions += _function("stage_r", "t", rate_lines, rows, width)
    stages = []
    for s in (1, 2, 3, 4):
        t = ("t", "t + h2", "t + h2", "(k + 1) * dt")[s - 1]
        if s != 3:
            stages += _time_lines(b.time_terms, width, f"2 * k + {(0, 1, 1, 2)[s - 1]}")
        stages.append(f"stage_r(Wp, {t}, arrays)")
        stages += _robots(width, _rk4_update(s, nx, RX, RY, RK1, RS, RK))
    prow, P = b.param_table()
    source = _SAMPLED_TEMPLATE.format(
        sample=_block(
            [
                *_reference_lines(ref_rows, width, RR, "2 * k"),
                *_time_lines(b.time_terms, width, "2 * k"),
                "stage_c(Wp, k * dt, arrays)",
            ],
            12,
        ),
        imports=_imports(b),
        functions=functions,
        rows=rows,
        width=width,
        nx=nx,
        nu=nu,
        n_meas=n_meas,
        n_in=n_in,
        RX=RX,
        RY=RY,
        RU=RU,
        RUP=RUP,
        RM=RM,
        RD=RD,
        RR=RR,
        ref_rows=ref_rows,
        stages=_block(stages, 8),
    )
    module, key = _load(source, label=label)
    return Composed(
        module, prow, np.ascontiguousarray(P), nx, nu, key, width, tuple(b.arrays),
        tuple(b.time_terms),
    )  # fmt: skip


def run_sampled(
    composed: Composed,
    x0: np.ndarray,
    ref_tab: np.ndarray,
    ref_idx: np.ndarray,
    noise: np.ndarray,
    dt: float,
    n_steps: int,
    hold: int,
    n_delay: int,
    out_idx: np.ndarray,
    n_meas: int,
    n_in: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Run a :func:`compose_sampled` loop (of ``n_meas`` and ``n_in``): ``(X, U, D, Y, threads)``.

    ``noise`` is (1 or N, samples, >= n_meas): every robot's (or the shared) measurement noise.
    """
    n = x0.shape[0]
    T = out_idx.size
    X, U = np.empty((n, T, composed.nx)), np.empty((n, T, composed.nu))
    D, Y = np.empty((n, T, n_in)), np.empty((n, T, n_meas))
    width = composed.width
    chunks = range(-(-n // width))
    threads = _threads_for(len(chunks), n * n_steps)
    x0 = np.ascontiguousarray(x0, dtype=float)
    noise = np.ascontiguousarray(noise, dtype=float)
    time_tab, time_idx = composed.time_table(dt, n_steps)

    def one(c: int) -> None:
        composed.module.chunk(
            np.int64(c), x0, composed.P, composed.prow, ref_tab, ref_idx, time_tab, time_idx,
            noise, float(dt),
            np.int64(n_steps), np.int64(hold), np.int64(n_delay), np.int64(n_delay // hold + 2),
            out_idx, X, U, D, Y,
            composed.arrays,
        )  # fmt: skip

    if threads == 1:
        for c in chunks:
            one(c)
    else:
        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(one, chunks))
    return X, U, D, Y, threads


def evaluator(
    n: int, n_in: int, n_out: int, make: Callable[[Builder], Emitter]
) -> Callable[..., np.ndarray]:
    """A compiled one-shot call of a component's emitter, for the generic form tests.

    ``make(builder)`` returns ``emit(t, x, ref, out)`` (the reference block is passed whether
    or not the component reads it). The returned function takes ``(t, X (n, n_in),
    REF (n, 9))`` and returns the (n, n_out) outputs of robot by robot calls.
    """
    RR = n_in
    ROUT = RR + REF_ROWS
    b = Builder(n, ROUT + n_out)
    emit = make(b)
    b.take()
    emit("t", Row("x"), Row("ref"), Row("out"))
    functions = _function("component", "t, x, ref, out", b.take(), b.next_row, n)
    prow, P = b.param_table()
    source = _EVAL_TEMPLATE.format(
        imports=_imports(b),
        functions=functions,
        rows=b.next_row,
        n_in=n_in,
        n_out=n_out,
        RR=RR,
        ROUT=ROUT,
        ref_rows=REF_ROWS,
    )
    module, _ = _load(source, label="a compiled form under test")

    def run(t: float, X: np.ndarray, REF: np.ndarray) -> np.ndarray:
        result = np.empty((n, n_out))
        module.evaluate(
            float(t),
            np.ascontiguousarray(X, dtype=float),
            np.ascontiguousarray(REF, dtype=float),
            np.ascontiguousarray(P),
            prow,
            result,
            tuple(b.arrays),
        )
        return result

    return run


def tabulator(
    offsets: np.ndarray, make: Callable[[Builder], Callable[[str, int], None]]
) -> Callable[[np.ndarray], np.ndarray]:
    """A compiled sampler of a reference's compiled form on a time grid, one column an offset.

    ``make(builder)`` packs the reference for the given tracked-point offsets (per-column
    parameters) and returns ``emit(t, out)``, which writes the 9-row block at time ``t``. The
    returned function takes the times (T,) and returns the table (n_offsets, T, 9) the loop
    reads: the reference is evaluated once per time and offset, not per robot.
    """
    n = offsets.size
    b = Builder(n, REF_ROWS)
    emit = make(b)
    b.take()
    emit("t", 0)
    functions = _function("component", "t", b.take(), b.next_row, n)
    prow, P = b.param_table()
    source = _TABLE_TEMPLATE.format(
        imports=_imports(b), functions=functions, rows=b.next_row, n=n, ref_rows=REF_ROWS
    )
    module, key = _load(source, label="a reference's compiled sampler")
    arrays = tuple(b.arrays)

    def run(times: np.ndarray) -> np.ndarray:
        times = np.ascontiguousarray(times, dtype=float)
        memo = (key, P.tobytes(), times.tobytes(), *(a.tobytes() for a in arrays))
        table = _TABLES.get(memo)
        if table is None:
            table = np.empty((n, times.size, REF_ROWS))
            module.tabulate(times, P, prow, table, arrays)
            _TABLES.put(memo, table)
        return table

    return run


class _TableMemo:
    """The last tables sampled in this process, by their inputs.

    A scenario run again (a sweep, a benchmark, ``nonholo compare``) samples the same
    reference and time-only terms on the same grid: the table is a pure function of the
    sampler's source, its parameters and the times, so it is kept rather than recomputed.
    Tables are the loop's inputs, never written after they are made. At most ``kept``
    tables of at most ``budget`` bytes together are kept, the least recently used dropped
    first; a table over ``largest`` bytes (default ``budget // 4``) is not kept.
    """

    def __init__(self, budget: int, largest: int | None = None, kept: int | None = None) -> None:
        self.budget = budget
        self.largest = budget // 4 if largest is None else largest
        self.kept = kept
        self.tables: collections.OrderedDict[tuple[Any, ...], np.ndarray] = (
            collections.OrderedDict()
        )

    def get(self, key: tuple[Any, ...]) -> np.ndarray | None:
        table = self.tables.get(key)
        if table is not None:
            self.tables.move_to_end(key)
        return table

    def put(self, key: tuple[Any, ...], table: np.ndarray) -> None:
        if table.nbytes > self.largest:
            return
        self.tables[key] = table
        while sum(t.nbytes for t in self.tables.values()) > self.budget or (
            self.kept is not None and len(self.tables) > self.kept
        ):
            self.tables.popitem(last=False)

    def clear(self) -> None:
        self.tables.clear()


#: The references' tables (:func:`tabulator`): 64 MB, none over 16 MB.
_TABLES = _TableMemo(1 << 26)
#: The time-only terms' tables (:func:`_term_sampler`), by the term's compiled form, its
#: distinct parameter sets and the grid (dt, steps), not by the loop or its law: a new
#: controller object on the same plant and draws (every generation of ``nonholo tune``)
#: reuses its disturbance's table. Up to 4 tables of 128 MB together, each up to the
#: largest table :meth:`Builder.time_function` makes.
_TIME_TABLES = _TableMemo(2 * TABLE_BYTES, largest=TABLE_BYTES, kept=4)


def _time_lines(terms: list[TimeTerm], width: int, r: str) -> list[str]:
    """Statements loading the tabulated time-only terms at half step ``r`` into their rows.

    Written into the loop itself rather than called: a call of a compiled function with
    arrays costs their reference counts (atomic operations) at every stage.
    """
    if not terms:
        return []
    shared, each = [], []
    col = 0
    for term in terms:
        for a in range(term.n_out):
            shared.append(f"W[{term.rows + a}, j] = time_tab[{r}, 0, {col}]")
            each.append(f"W[{term.rows + a}, j] = time_tab[{r}, time_set, {col}]")
            col += 1
    return [
        "if time_tab.shape[1] == 1:  # one parameter set: the same values for every robot",
        f"    for j in range({width}):",
        *("        " + line for line in shared),
        "else:",
        f"    for j in range({width}):",
        "        time_set = time_idx[lo + min(j, m - 1)]",
        *("        " + line for line in each),
    ]


def _reference_lines(ref_rows: int, width: int, RR: int, r: str) -> list[str]:
    """Statements loading the reference block at half step ``r`` (as :func:`_time_lines`)."""
    return [
        "if ref_tab.shape[0] == 1:  # one offset: the same block for every robot",
        f"    for a in range({ref_rows}):",
        f"        value = ref_tab[0, {r}, a]",
        f"        for j in range({width}):",
        f"            W[{RR} + a, j] = value",
        "else:",
        f"    for a in range({ref_rows}):",
        f"        for j in range({width}):",
        f"            W[{RR} + a, j] = ref_tab[ref_idx[lo + min(j, m - 1)], {r}, a]",
    ]


def half_step_grid(dt: float, n_steps: int) -> np.ndarray:
    """The loop's stage times ``k dt`` and ``k dt + dt / 2`` (computed as the loop does).

    The last stage of step k runs at ``(k + 1) dt``, not ``k dt + dt`` (which can differ in the
    last bit), so that a tabulated time-only term gives the robot the same numbers as the
    term evaluated in the loop (a Monte Carlo batch equals its robots run alone, bit for bit).
    """
    t = np.empty(2 * n_steps + 1)
    whole = np.arange(n_steps + 1) * dt
    t[0::2] = whole
    t[1::2] = whole[:-1] + dt / 2
    return t


def time_table(
    terms: tuple[TimeTerm, ...], dt: float, n_steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """Every tabulated time-only term on the half-step grid (:meth:`Composed.time_table`)."""
    if not terms:
        return np.zeros((1, 1, 1)), np.zeros(1, dtype=np.int64)
    times = half_step_grid(dt, n_steps)
    tables = [_term_sampler(term)(times, dt, n_steps) for term in terms]
    index = np.stack([term.index for term in terms], axis=1)
    combos, inverse = np.unique(index, axis=0, return_inverse=True)
    if len(terms) == 1 and combos.shape[0] == tables[0].shape[1]:
        # every set used (the sets are np.unique's), so combos is 0..n-1: the term's own
        # table, the one kept by _TIME_TABLES, is the loop's (no copy of 25 MB a batch)
        return tables[0], np.ascontiguousarray(inverse.ravel(), dtype=np.int64)
    table = np.concatenate([tab[:, combos[:, i]] for i, tab in enumerate(tables)], axis=2)
    return np.ascontiguousarray(table), np.ascontiguousarray(inverse.ravel(), dtype=np.int64)


#: Times a time-only term's sampler evaluates at once (its columns: LLVM vectorises them).
TIME_WIDTH = 8


def _term_sampler(term: TimeTerm) -> Callable[[np.ndarray, float, int], np.ndarray]:
    """A compiled sampler of one time-only term: times (T,) -> (T', parameter sets, n_out).

    Column j of its table holds the term at time ``lo + j`` (the term was emitted at time
    ``tj``), so one call evaluates :data:`TIME_WIDTH` times with the same parameters; the
    table's T' >= T rows are the times padded to a multiple of that width.
    """
    rows = term.builder.next_row
    lines = ["tj = times[lo + j]", *term.lines]
    source = _TIME_TABLE_TEMPLATE.format(
        imports=_imports(term.builder),
        functions=_function("component", "times, lo", lines, rows, TIME_WIDTH),
        rows=rows,
        n_out=term.n_out,
        width=TIME_WIDTH,
    )
    module, key = _load(source, label="a time-only plant term's compiled sampler")
    arrays = tuple(term.builder.arrays)
    sets = np.ascontiguousarray(term.sets)

    def run(times: np.ndarray, dt: float, n_steps: int) -> np.ndarray:
        """The table on ``times``, the half-step grid of ``dt`` and ``n_steps``."""
        memo = (key, sets.tobytes(), term.prow.tobytes(), dt, n_steps)
        memo += tuple((a.shape, a.dtype.str, a.tobytes()) for a in arrays)
        table = _TIME_TABLES.get(memo)
        if table is None:
            padded = np.full(-(-times.size // TIME_WIDTH) * TIME_WIDTH, times[-1])
            padded[: times.size] = times
            table = np.empty((padded.size, sets.shape[0], term.n_out))
            module.tabulate(padded, sets, term.prow, table, arrays)
            _TIME_TABLES.put(memo, table)
        return table

    return run


def _imports(b: Builder) -> str:
    """The generated module's globals: the dispatcher of every kernel it calls."""
    return "".join(
        f"{alias} = _resolve({fn.__module__!r}, {fn.__name__!r})\n"
        for fn, alias in b.functions.items()
    )


def _resolve(module: str, name: str) -> Any:
    """The dispatcher of a marked function (what a generated module's globals are)."""
    __import__(module)
    return jit.dispatcher(getattr(sys.modules[module], name))


def _load(
    source: str, prefix: str = "loop", label: str = "a closed loop of the simulation core"
) -> tuple[ModuleType, str]:
    """Write ``source`` to the cache (atomically), import it; ``(module, key)``."""
    jit.ensure_compiled()
    key = hashlib.sha256((source + jit._source_key()).encode()).hexdigest()[:20]
    if key in _LOADED:
        return _LOADED[key], key
    folder = jit.cache_dir() / "generated"
    path = folder / f"{prefix}_{key}.py"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        if not path.exists():
            fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
            with os.fdopen(fd, "w") as f:
                f.write(source)
            os.replace(tmp, path)
    except OSError:  # an unwritable cache: a private copy, compiled in this process only
        path = Path(tempfile.mkdtemp()) / f"{prefix}_{key}.py"
        path.write_text(source)
    name = f"nonholo_generated_{key}"
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    _LOADED[key] = module
    entry = next(
        getattr(module, f) for f in ("chunk", "evaluate", "tabulate") if hasattr(module, f)
    )
    if not _on_disk(entry):
        from nonholo._progress import compiling

        compiling(label)
    return module, key


def _on_disk(dispatcher: Any) -> bool:
    """Whether numba's cache holds compiled code of ``dispatcher`` (an index file exists)."""
    try:
        return os.path.exists(dispatcher._cache._cache_file._index_path)
    except AttributeError:  # numba's internals moved: say nothing rather than guess
        return True


#: The loops' reading of the reference table (a format template of both loops' templates).
_HEADER = """\
# Generated by nonholo.kernels.compose: a closed loop composed of components' compiled forms.
# Do not edit: the file name is the hash of this source; nonholo regenerates it as needed.
import numba
import numpy as np

from nonholo.kernels._intrinsics import data_pointer
from nonholo.kernels.compose import _resolve

{imports}
_JIT = dict(cache=True, error_model="numpy", fastmath=False)


{functions}"""

_TEMPLATE = (
    _HEADER
    + '''@numba.njit(nogil=True, **_JIT)
def chunk(c, x_init, P, prow, ref_tab, ref_idx, time_tab, time_idx, dt, n_steps, hold, out_idx,
          X, U, arrays):
    lo = c * {width}
    m = min({width}, x_init.shape[0] - lo)
    Wf = np.zeros({rows} * {width})
    Wp = data_pointer(Wf)
    W = numba.carray(Wp, ({rows}, {width}))
    # unused columns repeat the chunk's last robot, so that they stay finite (never recorded)
    for j in range({width}):
        i = lo + min(j, m - 1)
        for a in range({nx}):
            W[{RX} + a, j] = x_init[i, a]
        for a in range(prow.size):
            W[prow[a], j] = P[i, a]
    h2 = dt / 2
    h6 = dt / 6
    slot = 0
    for k in range(n_steps):
        t = k * dt
        if out_idx[slot] == k:
            for a in range({nx}):
                for j in range(m):
                    X[lo + j, slot, a] = W[{RX} + a, j]
        r = 2 * k
{steps}        if out_idx[slot] == k:
            for a in range({nu}):
                for j in range(m):
                    U[lo + j, slot, a] = W[{RU} + a, j]
            slot += 1
    if {every_stage} or n_steps % hold == 0:  # the law at the final time, as simulate._rk4
        t_end = n_steps * dt
{final_control}    for a in range({nx}):
        for j in range(m):
            X[lo + j, slot, a] = W[{RX} + a, j]
    for a in range({nu}):
        for j in range(m):
            U[lo + j, slot, a] = W[{RU} + a, j]
    return Wf.size  # W is a raw view of Wf: this use keeps Wf alive to the end
'''
)

_EVAL_TEMPLATE = (
    _HEADER
    + """@numba.njit(**_JIT)
def evaluate(t, X_in, REF, P, prow, out, arrays):
    m = X_in.shape[0]
    Wf = np.zeros({rows} * m)
    W = Wf.reshape(({rows}, m))
    for j in range(m):
        for a in range({n_in}):
            W[a, j] = X_in[j, a]
        for a in range({ref_rows}):
            W[{RR} + a, j] = REF[j, a]
        for a in range(prow.size):
            W[prow[a], j] = P[j, a]
    component(data_pointer(Wf), t, 0, {RR}, {ROUT}, arrays)
    for j in range(m):
        for a in range({n_out}):
            out[j, a] = W[{ROUT} + a, j]
"""
)

_TABLE_TEMPLATE = (
    _HEADER
    + """@numba.njit(**_JIT)
def tabulate(times, P, prow, table, arrays):
    Wf = np.zeros({rows} * {n})
    Wp = data_pointer(Wf)
    W = numba.carray(Wp, ({rows}, {n}))
    for j in range({n}):
        for a in range(prow.size):
            W[prow[a], j] = P[j, a]
    for r in range(times.size):
        component(Wp, times[r], arrays)
        for j in range({n}):
            for a in range({ref_rows}):
                table[j, r, a] = W[a, j]
    return Wf.size  # W is a raw view of Wf: this use keeps Wf alive to the end
"""
)

_TIME_TABLE_TEMPLATE = (
    _HEADER
    + """@numba.njit(**_JIT)
def tabulate(times, P, prow, table, arrays):
    Wf = np.zeros({rows} * {width})
    Wp = data_pointer(Wf)
    W = numba.carray(Wp, ({rows}, {width}))
    for s in range(P.shape[0]):
        for a in range(prow.size):
            for j in range({width}):
                W[prow[a], j] = P[s, a]
        for lo in range(0, times.size, {width}):
            component(Wp, times, lo, arrays)
            for j in range({width}):
                for a in range({n_out}):
                    table[lo + j, s, a] = W[a, j]
    return Wf.size  # W is a raw view of Wf: this use keeps Wf alive to the end
"""
)

_SAMPLED_TEMPLATE = (
    _HEADER
    + '''@numba.njit(nogil=True, **_JIT)
def chunk(c, x_init, P, prow, ref_tab, ref_idx, time_tab, time_idx, noise, dt, n_steps, hold,
          n_delay, queue, out_idx, X, U, D, Y, arrays):
    lo = c * {width}
    m = min({width}, x_init.shape[0] - lo)
    Wf = np.zeros({rows} * {width})
    Wp = data_pointer(Wf)
    W = numba.carray(Wp, ({rows}, {width}))
    for j in range({width}):
        i = lo + min(j, m - 1)
        for a in range({nx}):
            W[{RX} + a, j] = x_init[i, a]
        for a in range(prow.size):
            W[prow[a], j] = P[i, a]
    arrival = np.empty(queue, dtype=np.int64)
    sent = np.zeros((queue, {n_in}, {width}))
    head = 0
    tail = 0
    count = 0
    h2 = dt / 2
    h6 = dt / 6
    slot = 0
    for k in range(n_steps + 1):
        if k % hold == 0 and (k < n_steps or n_steps % hold == 0):
            # the controller's sample at step k: measure, evaluate, hold
            shared = noise.shape[0] == 1
            for j in range({width}):
                i = 0 if shared else lo + min(j, m - 1)
                for a in range({nx}):
                    W[{RM} + a, j] = W[{RX} + a, j]
                for a in range({n_meas}):
                    W[{RM} + a, j] = W[{RX} + a, j] + noise[i, count, a]
{sample}            count += 1
            q = tail % queue
            for a in range({n_in}):
                for j in range({width}):
                    sent[q, a, j] = W[{RU} + a, j]
            arrival[q] = k + n_delay
            tail += 1
        while head < tail and arrival[head % queue] <= k:
            q = head % queue
            for a in range({n_in}):
                for j in range({width}):
                    W[{RD} + a, j] = sent[q, a, j]
            head += 1
        if out_idx[slot] == k:
            for j in range(m):
                for a in range({nx}):
                    X[lo + j, slot, a] = W[{RX} + a, j]
                for a in range({nu}):
                    U[lo + j, slot, a] = W[{RU} + a, j]
                for a in range({n_in}):
                    D[lo + j, slot, a] = W[{RD} + a, j]
                for a in range({n_meas}):
                    Y[lo + j, slot, a] = W[{RM} + a, j]
            slot += 1
        if k == n_steps:
            break
        t = k * dt
        for j in range({width}):
            for a in range({nu}):
                W[{RUP} + a, j] = W[{RU} + a, j]
            for a in range({n_in}):
                W[{RUP} + a, j] = W[{RD} + a, j]
            for a in range({nx}):
                W[{RY} + a, j] = W[{RX} + a, j]
{stages}    return Wf.size  # W is a raw view of Wf: this use keeps Wf alive to the end
'''
)
