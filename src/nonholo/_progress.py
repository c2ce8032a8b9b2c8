"""Progress of the long commands, and the once-per-process notice that a kernel is compiling.

One rule for everything here: it is shown on stderr, only when stderr is a terminal and the
run is not quiet. Quiet means ``nonholo --quiet`` (any subcommand), :func:`set_quiet`, or the
environment variable ``NONHOLO_QUIET=1``, which the processes a run starts inherit. Off a
terminal (a log file, a pipe, a notebook) nothing is drawn; the same progress goes to the
``nonholo`` logger at INFO level instead, a line per step and at most one every ``every``
seconds for counts, which ``nonholo -v`` shows. Standard output is never touched, so what a
command prints there is the same with and without progress.

The bar is :mod:`tqdm`'s. A notice printed while a bar is drawn (:func:`compiling`, or
:func:`note`) clears the bar, prints its line, and lets the bar redraw below it.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from types import TracebackType
from typing import IO, TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:  # tqdm is imported only when a bar or a note is drawn (a terminal)
    from tqdm import tqdm

__all__ = [
    "QUIET_ENV",
    "Progress",
    "close_open",
    "closing_bars",
    "compiling",
    "is_quiet",
    "note",
    "quiet",
    "set_quiet",
    "shown",
    "track",
]

log = logging.getLogger("nonholo")

#: The environment variable that makes every nonholo process quiet (``1``, ``true``, ``yes``).
QUIET_ENV = "NONHOLO_QUIET"

T = TypeVar("T")


def is_quiet() -> bool:
    """Whether progress and notices are off (``NONHOLO_QUIET`` set to 1, true or yes)."""
    return os.environ.get(QUIET_ENV, "").strip().lower() in {"1", "true", "yes"}


def set_quiet(flag: bool = True) -> None:
    """Turn progress and notices off (or back on) for this process and the ones it starts.

    Parameters
    ----------
    flag : bool
        True: quiet. False: shown again (on a terminal).
    """
    if flag:
        os.environ[QUIET_ENV] = "1"
    else:
        os.environ.pop(QUIET_ENV, None)


@contextlib.contextmanager
def quiet(flag: bool = True) -> Iterator[None]:
    """Quiet (``flag``) inside the block; the previous setting is restored after it.

    Parameters
    ----------
    flag : bool
        False leaves the setting as it is (so ``quiet(args.quiet)`` fits a command line).
    """
    before = os.environ.get(QUIET_ENV)
    if flag:
        set_quiet(True)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(QUIET_ENV, None)
        else:
            os.environ[QUIET_ENV] = before


def _isatty(stream: Any) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):  # no isatty, or a closed stream
        return False


def shown(stream: IO[str] | None = None) -> bool:
    """Whether progress is drawn on ``stream`` (default ``sys.stderr``): a terminal, not quiet."""
    return not is_quiet() and _isatty(sys.stderr if stream is None else stream)


def note(message: str, stream: IO[str] | None = None) -> None:
    """Print one line on stderr under the progress rule (else log it at INFO level).

    A bar being drawn is cleared first and redrawn under the line.

    Parameters
    ----------
    message : str
        The line, without its newline.
    stream : file, optional
        Default ``sys.stderr``.
    """
    stream = sys.stderr if stream is None else stream
    if shown(stream):
        from tqdm import tqdm

        tqdm.write(message, file=stream)
    else:
        log.info("%s", message)


_ANNOUNCED: set[str] = set()


def compiling(what: str) -> None:
    """Say, once per process for each ``what``, that ``what`` is being compiled.

    Prints ``compiling <what> (first run only; cached afterwards)`` on stderr when stderr is a
    terminal and the run is not quiet (else logs it at INFO level); later calls with the same
    ``what`` in the same process print nothing. Call it just before a compilation that takes
    long enough to be noticed (a numba kernel compiled for the first time, that is, not
    loaded from its on-disk cache), so that the pause it explains is not silent.

    Parameters
    ----------
    what : str
        What is compiled, as a user would name it (``"the simulation kernel"``).

    Examples
    --------
    >>> compiling("the simulation kernel")  # doctest: +SKIP
    compiling the simulation kernel (first run only; cached afterwards)
    """
    if what in _ANNOUNCED:
        return
    _ANNOUNCED.add(what)
    note(f"compiling {what} (first run only; cached afterwards)")


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    s = int(seconds)
    return f"{s // 60}m{s % 60:02d}s"


class Progress:
    """Progress of one long task: a count ``done/total`` with rate and ETA, or named steps.

    On a terminal (and not quiet) a tqdm bar on the stream, redrawn every ``tick`` seconds so
    its clock runs through a long step; off a terminal, INFO lines on the ``nonholo`` logger:
    one per step, and for counts at most one every ``every`` seconds plus the last one. Use it
    as a context manager, or call :meth:`close`.

    Two ways to drive it:

    - counts: ``bar(done)`` with the number done so far, or ``bar.update(n)``;
    - steps: ``bar.step(label)`` when a step begins; the step before it counts as done, and
      leaving the ``with`` block without an error counts the last one.

    Parameters
    ----------
    total : int
        Samples, runs or steps to do.
    desc : str
        What is running, shown before the bar (``"nonholo compare"``).
    unit : str
        What one count is (``"samples"``, ``"runs"``).
    stream : file, optional
        Where the bar is drawn; default ``sys.stderr`` (at construction).
    every : float
        Seconds between log lines for counts off a terminal.
    tick : float
        Seconds between redraws of the bar (its elapsed time) while nothing else changes.

    Examples
    --------
    >>> with Progress(2, "nonholo compare", unit="runs") as bar:  # silent off a terminal
    ...     for name in ("lqr", "hinf"):
    ...         bar.step(name)
    >>> bar.n
    2
    """

    def __init__(
        self,
        total: int,
        desc: str,
        unit: str = "it",
        *,
        stream: IO[str] | None = None,
        every: float = 10.0,
        tick: float = 1.0,
    ) -> None:
        self.total, self.desc, self.unit, self.every = int(total), desc, unit, float(every)
        self.stream = sys.stderr if stream is None else stream
        self.n = 0
        self.label: str | None = None
        self.start = time.monotonic()
        self._last_log = -math.inf
        self._closed = False
        self.bar: tqdm[Any] | None = None
        _OPEN.append(self)
        if shown(self.stream):
            from tqdm import tqdm

            self.bar = tqdm(
                total=self.total,
                desc=desc,
                unit=unit,
                file=self.stream,
                dynamic_ncols=True,
                leave=True,
                # steps show the one under way, counts their rate (set in update)
                bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} {unit} [{elapsed}<{remaining}{postfix}]",
            )
            self._stop = threading.Event()
            self._ticker = threading.Thread(
                target=self._tick, args=(float(tick),), name="nonholo-progress", daemon=True
            )
            self._ticker.start()

    def _tick(self, period: float) -> None:
        while not self._stop.wait(period):
            bar = self.bar
            if bar is not None:
                bar.refresh()

    # -------------------------------------------------------------- counts
    def __call__(self, done: int) -> None:
        """Set the number done so far (a callback for :func:`nonholo.montecarlo.run_montecarlo`)."""
        self.update(int(done) - self.n)

    def update(self, n: int = 1) -> None:
        """Count ``n`` more done."""
        if self._closed:
            return
        self.n += n
        if self.bar is not None:
            rate = self.n / max(time.monotonic() - self.start, 1e-9)
            self.bar.set_postfix_str(f"{rate:.3g} {self.unit}/s", refresh=False)
            self.bar.update(n)
        else:
            now = time.monotonic()
            if self.n >= self.total or now - self._last_log >= self.every:
                self._last_log = now
                log.info("%s", self.line())
        if self.n >= self.total and self.label is None:
            self.close()

    def line(self) -> str:
        """The progress as one line of text: done/total, rate and ETA."""
        elapsed = max(time.monotonic() - self.start, 1e-9)
        rate = self.n / elapsed
        eta = (self.total - self.n) / rate if rate > 0 else math.inf
        return (
            f"{self.desc}: {self.n}/{self.total} {self.unit}, {rate:.3g} {self.unit}/s, "
            f"ETA {_duration(eta)}"
        )

    # -------------------------------------------------------------- steps
    def step(self, label: str) -> None:
        """A step named ``label`` begins; the step before it (if any) is done."""
        if self._closed:
            return
        if self.label is not None:
            self.n += 1
            if self.bar is not None:
                self.bar.update(1)
        self.label = label
        if self.bar is not None:
            self.bar.set_postfix_str(label)
        else:
            log.info("%s: %s (%d/%d)", self.desc, label, self.n + 1, self.total)

    # -------------------------------------------------------------- end
    def close(self, completed: bool = True) -> None:
        """End the bar; with ``completed`` the step under way counts as done."""
        if self._closed:
            return
        if completed and self.label is not None:
            self.n += 1
            if self.bar is not None:
                self.bar.update(1)
        self._closed = True
        if self in _OPEN:
            _OPEN.remove(self)
        if self.bar is not None:
            self._stop.set()
            self._ticker.join()
            self.bar.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close(completed=exc_type is None)


def track(
    items: Iterable[T],
    desc: str,
    *,
    total: int | None = None,
    unit: str = "it",
    label: Callable[[T], str] = str,
) -> Iterator[T]:
    """Iterate over ``items`` with a :class:`Progress` whose steps are the items.

    Parameters
    ----------
    items : iterable
    desc : str
        What is running.
    total : int, optional
        Number of items (default ``len(items)``).
    unit : str
    label : callable
        The name shown for an item (default ``str``).

    Yields
    ------
    The items, in order.

    Examples
    --------
    >>> [x for x in track(["a", "b"], "demo")]
    ['a', 'b']
    """
    n = len(items) if total is None else total  # type: ignore[arg-type]
    with Progress(n, desc, unit) as bar:
        for item in items:
            bar.step(label(item))
            yield item


_OPEN: list[Progress] = []


@contextlib.contextmanager
def closing_bars() -> Iterator[None]:
    """Close, on leaving the block, every :class:`Progress` opened in it and still open.

    A command can then open a bar without a ``with`` block of its own: an error that ends the
    command closes its bar (the step under way not counted as done) before the error is
    reported, so the report starts on a line of its own.
    """
    mark = len(_OPEN)
    ok = False
    try:
        yield
        ok = True
    finally:
        close_open(completed=ok, keep=mark)


def close_open(completed: bool = False, keep: int = 0) -> None:
    """Close the open :class:`Progress` bars, newest first, but for the ``keep`` oldest.

    Call it before reporting an error on stderr, so the report starts on a line of its own.
    """
    while len(_OPEN) > keep:
        _OPEN[-1].close(completed=completed)
