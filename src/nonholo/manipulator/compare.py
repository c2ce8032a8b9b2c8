"""What compensating the arm-platform interaction buys: one scenario run with and without it.

``python -m nonholo.manipulator.compare [--quiet] SCENARIO.toml [SCENARIO.toml ...]`` prints a
Markdown table of the end-effector (and, with a platform cart, the platform) errors and the
torques of each scenario run with ``compensate = true`` and ``compensate = false``; bad input
gives one line on stderr and exit status 2. On a terminal a progress bar on stderr counts the
runs; ``--quiet`` (or ``-q``) turns it off.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["comparison_markdown", "compensation_comparison", "main"]

#: Metrics reported, in table order.
COLUMNS = (
    ("ee_rms_error", "EE RMS error (m)"),
    ("ee_max_error", "EE max error (m)"),
    ("ee_rms_error_second_half", "EE RMS error, 2nd half (m)"),
    ("ee_final_error", "EE final error (m)"),
    ("min_manipulability", "min manipulability"),
    ("peak_torque", "peak torque (N m)"),
    ("base_rms_position_error", "platform RMS error (m)"),
)


def compensation_comparison(
    scenario: Any, progress: Callable[[str], None] | None = None
) -> dict[bool, dict[str, Any]]:
    """Metrics of ``scenario`` (a parsed manipulator scenario) with and without compensation.

    Parameters
    ----------
    scenario : Scenario
        A mobile-manipulator scenario (its controller has ``compensate``).
    progress : callable, optional
        Called with ``"with compensation"`` and ``"without compensation"`` as each run starts.

    Returns
    -------
    dict
        ``{True: metrics, False: metrics}``.
    """
    out = {}
    for comp in (True, False):
        if progress is not None:
            progress("with compensation" if comp else "without compensation")
        ctrl = dataclasses.replace(scenario.controller, compensate=comp)
        out[comp] = dataclasses.replace(scenario, controller=ctrl).run().metrics
    return out


def comparison_markdown(rows: dict[str, dict[bool, dict[str, Any]]]) -> str:
    """A Markdown table, one row per (scenario, compensation)."""
    cols = [c for c in COLUMNS if any(c[0] in r[True] for r in rows.values())]
    head = "| scenario | compensation | " + " | ".join(c[1] for c in cols) + " |"
    lines = [head, "|" + "---|" * (len(cols) + 2)]
    for name, res in rows.items():
        for comp in (True, False):
            m = res[comp]
            cells = [f"{m[k]:.3g}" if k in m else "" for k, _ in cols]
            lines.append(
                f"| {name} | {'with' if comp else 'without'} | " + " | ".join(cells) + " |"
            )
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point (see the module docstring)."""
    from nonholo._progress import closing_bars, quiet

    args = list(sys.argv[1:] if argv is None else argv)
    flags = {"-q", "--quiet"}
    paths = [a for a in args if a not in flags]
    if not paths:
        print(
            "usage: python -m nonholo.manipulator.compare [--quiet] SCENARIO.toml ...",
            file=sys.stderr,
        )
        return 2
    with quiet(len(paths) < len(args)), closing_bars():
        return _main(paths)


def _main(paths: list[str]) -> int:
    from nonholo._progress import Progress
    from nonholo.exceptions import ScenarioError, SimulationError
    from nonholo.scenario import load_scenario

    scenarios = {}
    for path in paths:  # every file checked before anything runs
        try:
            sc = load_scenario(path)
        except ScenarioError as exc:
            print(f"compare: {exc}", file=sys.stderr)
            return 2
        if not hasattr(sc.controller, "compensate"):
            print(f"compare: {path}: not a mobile-manipulator scenario (no [arm])", file=sys.stderr)
            return 2
        scenarios[path] = sc
    rows = {}
    bar = Progress(2 * len(scenarios), "compare", unit="runs")
    for path, sc in scenarios.items():
        try:
            rows[path] = compensation_comparison(
                sc, progress=lambda what, p=path: bar.step(f"{p} {what}")
            )
        except SimulationError as exc:
            bar.close(completed=False)
            print(f"compare: {path}: {exc}", file=sys.stderr)
            return 1
    bar.close()
    print(comparison_markdown(rows), end="")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
