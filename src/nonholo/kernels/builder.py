"""What a component hands the composer: per-robot parameter rows, scratch rows, calls.

The compiled loop keeps a chunk of robots in one table ``W`` of shape (rows, robots): robot j's
quantities are the column ``W[:, j]`` (state, stage state, controller output, reference,
parameters, scratch), so that a loop over the chunk's robots reads every quantity with unit
stride and LLVM vectorises it. A component's compiled form is a :func:`~nonholo.kernels.kernel`
function ``f(W, j, row, row, ...)`` that reads and writes robot j's rows; the row numbers are
constants of the generated loop.

A component takes part through a ``compile_*`` method that receives a :class:`Builder`, packs
its fields with :meth:`Builder.params` (once) and returns an *emitter*: a Python function that,
called with the rows of its inputs and outputs at one RK4 stage, writes that stage's calls with
:meth:`Builder.call`. Nothing in the composer knows what a component computes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from nonholo.kernels.jit import _OPTIONS, kernel

__all__ = ["Builder", "NotCompilable", "compiled_method", "copy2", "law_emitters", "loop_parts"]

#: Rows of the reference block at one time: position, heading, its cosine and sine, V_r, dV_r.
REF_X, REF_Y, REF_TH, REF_COS, REF_SIN, REF_V, REF_W, REF_DV, REF_DW = range(9)
REF_ROWS = 9


#: A time-only term is tabulated (:meth:`Builder.time_function`) when its robots share a
#: parameter set at least this many to one, and its table stays below TABLE_BYTES.
TABLE_SHARE = 4
TABLE_BYTES = 1 << 26


class NotCompilable(Exception):
    """A component of the loop has no compiled form; the message says which (numpy path runs)."""


class Builder:
    """Collects the rows and calls of one closed loop's compiled form.

    Parameters
    ----------
    n : int
        Robots in the batch: per-robot parameters are packed as columns of length n.
    first_row : int
        The first row of ``W`` free for parameters and scratch (the composer's fixed blocks
        come first).
    half_steps : int
        Times of the loop's half-step grid: when > 0, the terms of :meth:`time_function` may be
        tabulated on it before the loop (0: they are always evaluated in the loop).
    """

    def __init__(self, n: int, first_row: int, half_steps: int = 0) -> None:
        self.n = n
        self.next_row = first_row
        self.half_steps = int(half_steps)
        self.param_rows: list[tuple[int, np.ndarray]] = []
        self.functions: dict[Callable[..., Any], str] = {}
        self.arrays: list[np.ndarray] = []
        self.lines: list[str] = []
        self.time_terms: list[TimeTerm] = []

    def params(self, *values: Any) -> int:
        """Pack per-robot parameters (floats or length-n arrays) into rows; returns the first."""
        first = self.next_row
        for value in values:
            if isinstance(value, float | int):  # the common case, without numpy's overhead
                col: Any = float(value)
            else:
                col = np.asarray(value, dtype=float)
                if col.ndim:
                    col = np.broadcast_to(col, (self.n,))
            self.param_rows.append((self.next_row, col))
            self.next_row += 1
        return first

    def array(self, value: Any) -> str:
        """Pass an array shared by every robot (a path's table); returns its name in the loop.

        The name is an argument of the kernels' calls (``arrays[i]``): the data is not compiled
        in, so another path reuses the compiled loop.
        """
        self.arrays.append(np.ascontiguousarray(value, dtype=float))
        return f"arrays[{len(self.arrays) - 1}]"

    def scratch(self, k: int) -> int:
        """Reserve ``k`` rows of working space for one robot; returns the first."""
        first = self.next_row
        self.next_row += k
        return first

    @staticmethod
    def value(row: Any) -> str:
        """Robot j's value in ``row``, as an emitter's argument (``W[row, j]``).

        What a component passes another's emitter in place of the loop's time ``t`` to call
        it at a time of its own: a law that reads its reference ahead computes the time into
        a scratch row and calls the reference's :meth:`compile_sample` emitter with
        ``value(row)`` (``PurePursuit``; a horizon of samples is as many such calls).
        """
        return f"W[{row}, j]"

    def call(self, fn: Callable[..., Any], *args: int | str) -> None:
        """Emit ``fn(W, j, *args)`` for robot j.

        Ints and :class:`~nonholo.kernels.compose.Row` are rows; strings name the loop's
        variables (``t``).
        """
        if fn.__module__ not in _OPTIONS or fn.__name__ not in _OPTIONS[fn.__module__]:
            raise TypeError(f"{fn.__module__}.{fn.__name__} is not marked with @kernel")
        alias = self.functions.setdefault(fn, f"_f{len(self.functions)}")
        self.lines.append(f"{alias}(W, j, {', '.join(str(a) for a in args)})")

    def time_function(
        self, n_out: int, make: Callable[[Builder], Callable[[str, int], None]]
    ) -> Callable[[str], int]:
        """A term that depends on time only (a disturbance ``d(t)``): tabulated when it pays.

        ``make(builder)`` packs the term and returns its compiled form ``emit(t, out)``, which
        writes the ``n_out`` values at time ``t`` to rows ``out..``. Returns ``at(t)``: the
        first of the rows that hold the term at the stage time ``t`` (an emitter calls it where
        it would have called ``emit``).

        When the loop's robots share few parameter sets of the term (one, or at most one in
        :data:`TABLE_SHARE` robots) and its table stays under :data:`TABLE_BYTES`, the term is
        evaluated once per set on the half-step grid before the loop (as the reference is) and
        the loop only loads its rows at each stage; otherwise ``at(t)`` emits the evaluation
        in the loop. Either way the term's compiled form is the one that runs.
        """
        if self.half_steps > 0:
            sub = Builder(self.n, n_out)
            emit = make(sub)
            sub.take()
            emit("tj", 0)  # tabulated for several times at once: robot j's column is time j
            prow, P = sub.param_table()
            if self.n == 1 or not P.shape[1] or (P == P[0]).all():
                sets, index = P[:1], np.zeros(self.n, dtype=np.int64)
            else:
                sets, index = np.unique(P, axis=0, return_inverse=True)
            n_sets = sets.shape[0]
            small = n_sets * self.half_steps * n_out * 8 <= TABLE_BYTES
            if small and (n_sets == 1 or n_sets * TABLE_SHARE <= self.n):
                rows = self.scratch(n_out)
                term = TimeTerm(rows, n_out, sub, sub.take(), prow, sets, index.ravel())
                self.time_terms.append(term)
                return lambda t: rows
        emit = make(self)
        out = self.scratch(n_out)

        def at(t: str) -> int:
            emit(t, out)
            return out

        return at

    def take(self) -> list[str]:
        """The lines emitted since the last take."""
        lines, self.lines = self.lines, []
        return lines

    def param_table(self) -> tuple[np.ndarray, np.ndarray]:
        """``(rows, table)``: each packed parameter's row of W, and the (n, n_params) values."""
        rows = np.array([row for row, _ in self.param_rows], dtype=np.int64)
        table = np.empty((self.n, len(self.param_rows)))
        for i, (_, col) in enumerate(self.param_rows):
            table[:, i] = col
        return rows, table


@dataclass(frozen=True, eq=False)
class TimeTerm:
    """A tabulated time-only term (:meth:`Builder.time_function`): what the composer needs.

    ``rows`` (the first of ``n_out``) is where the loop loads it; ``builder`` and ``lines``
    hold its compiled form writing rows ``0..n_out``; ``sets`` its distinct parameter sets
    (rows of the parameters ``prow``) and ``index`` each robot's set.
    """

    rows: int
    n_out: int
    builder: Builder
    lines: list[str]
    prow: np.ndarray
    sets: np.ndarray
    index: np.ndarray


def compiled_method(obj: Any, compiled_name: str, *numpy_names: str) -> Any:
    """``obj.<compiled_name>`` if it is the compiled twin of every ``obj.<numpy_name>``, else None.

    A subclass that overrides a numpy form without its compiled form (a user's own controller
    or plant term) would otherwise run an inherited, wrong, compiled form: the compiled method
    counts only if the class that defines each numpy method defines it too.
    """
    owner = _owner(type(obj), compiled_name)
    if owner is None or any(_owner(type(obj), name) is not owner for name in numpy_names):
        return None
    return getattr(obj, compiled_name)


def loop_parts(
    plant: Any,
    rate_names: tuple[str, ...],
    controller: Any,
    control_names: tuple[str, ...],
    *control_args: Any,
    name: str | None = None,
) -> tuple[Any, Any]:
    """``(make_rate, make_control)`` of a closed loop for :func:`~nonholo.kernels.compose.compose`.

    ``rate_names`` and ``control_names`` are the compiled method and its numpy twins
    (:func:`compiled_method`) of the plant and of the controller; ``control_args`` are passed
    to the controller's compiled method after the builder. ``name`` is the controller's name
    in the message of a part without a compiled form.

    Raises
    ------
    NotCompilable
        Naming the plant or the controller without a compiled form.
    """
    rate = compiled_method(plant, *rate_names)
    control = compiled_method(controller, *control_names)
    if rate is None:
        raise NotCompilable(f"plant {type(plant).__name__} has no compiled form")
    if control is None:
        raise NotCompilable(f"controller {type(controller).__name__} has no compiled form")

    def make_control(b: Builder) -> Any:
        emit = control(b, *control_args)
        if emit is None:
            raise NotCompilable(
                f"controller {name or type(controller).__name__} has a part with no compiled form"
            )
        return emit

    return rate, make_control


def law_emitters(
    b: Builder,
    p: int,
    command: Callable[..., Any],
    command_rate: Callable[..., Any],
    with_time: bool = False,
) -> tuple[Callable[..., None], Callable[..., None]]:
    """The emitters of a velocity law whose kernels take ``(q, [V,] ref, p, out[, t])``.

    Returns ``(emit_command(t, q, ref, out), emit_command_rate(t, q, V, ref, out))``, calling
    the law's kernels ``command`` and ``command_rate`` with its parameters packed at row ``p``
    (and the time, for a time-varying law).
    """

    def emit_command(t: str, q: Any, ref: Any, out: Any) -> None:
        b.call(command, q, ref, p, out, *((t,) if with_time else ()))

    def emit_command_rate(t: str, q: Any, V: Any, ref: Any, out: Any) -> None:
        b.call(command_rate, q, V, ref, p, out, *((t,) if with_time else ()))

    return emit_command, emit_command_rate


@kernel
def copy2(W, j, src, dst):
    """Copy two rows of robot j."""
    W[dst, j], W[dst + 1, j] = W[src, j], W[src + 1, j]


def _owner(cls: type, name: str) -> type | None:
    for klass in cls.__mro__:
        if name in vars(klass):
            return klass
    return None
