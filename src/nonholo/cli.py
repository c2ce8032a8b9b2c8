"""Command line: parse, call the library, write files.

``nonholo simulate SCENARIO.toml --out DIR``
    Run a scenario; write result.npz, timeseries.csv, metrics.json and PNG plots in DIR.
``nonholo validate SCENARIO.toml --engine mujoco --out DIR``
    Run a scenario on the analytic model and in a physics engine; write validation.json and
    plots of their differences in DIR (needs the ``mujoco`` extra).
``nonholo animate RESULT.npz --out FILE.gif|FILE.mp4``
    Animate a saved run (the robot, its wheels and heading, the reference cart, the trail).
``nonholo equations [--model physical|paper]``
    Print the symbolically derived platform equations in LaTeX (needs sympy).
``nonholo montecarlo SCENARIO.toml --n N --seed S --out DIR [--resume] [--dask ADDRESS] [--controller NAME]``
    Run N samples of a scenario's [uncertainty] table; stream DIR/samples.jsonl, then a summary.
``nonholo tune SCENARIO.toml --controller NAME --params k1,k4,... --out DIR [--resume]``
    Tune a law's gains against a Monte Carlo objective over the scenario's [uncertainty];
    stream DIR/generations.jsonl, then REPORT.md, convergence.png and tuned.toml.
``nonholo replay DIR --sample K [--out SUBDIR]``
    Re-run sample K of a Monte Carlo run alone and say whether it matches the stored one.

Run directories (``--out DIR``): a command writes its whole run into a temporary sibling
``.DIR.partial-<pid>`` and renames it into place with a ``manifest.json`` naming its files, so
DIR holds one complete run or none (:mod:`nonholo.rundir`). A DIR holding another nonholo run
is refused unless ``--overwrite`` is given; one holding other files is refused even then.
``montecarlo`` and ``tune`` stream into DIR under an exclusive lock instead (a second run on DIR is
refused, naming the holder).

Exit status: 0 on success, 2 for bad input (one line on stderr naming the file or option, the
value and the rule; nothing written), 1 if the simulation itself fails.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from nonholo import __version__, rundir
from nonholo._progress import Progress, close_open, closing_bars, quiet

__all__ = ["main"]

log = logging.getLogger("nonholo")


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line and exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


class InputError(Exception):
    """Bad user input: reported on one line, exit status 2."""


def _cmd_simulate(args: argparse.Namespace) -> int:
    from nonholo.exceptions import ScenarioError, SimulationError
    from nonholo.results import _jsonable, atomic_write_bytes, atomic_write_text
    from nonholo.scenario import load_scenario

    out = Path(args.out)
    rundir.check_target(out, overwrite=args.overwrite)  # before anything runs
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        raise InputError(str(exc)) from None
    overrides = {} if args.fast is None else {"fast": args.fast}
    bar = Progress(2 if args.no_plots else 3, "nonholo simulate", unit="steps")
    bar.step("simulating")
    try:
        res = scenario.run(**overrides)
    except SimulationError as exc:
        bar.close(completed=False)
        print(f"nonholo simulate: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:
        raise InputError(f"{scenario.source}: {exc}") from None
    # Render everything before writing anything, then write each file atomically.
    figures: dict[str, bytes] = {}
    if not args.no_plots:
        from nonholo.viz.plots import figure_png, plot_result

        bar.step("plotting")
        plots = plot_result(res)  # a mobile manipulator's run draws the arm's plots
        figures = {f"{k}.{args.format}": figure_png(fig, args.format) for k, fig in plots.items()}
    bar.step("writing files")
    with _staged(args, out, scenario.source) as tmp:
        res.save(tmp)
        for name, data in figures.items():
            atomic_write_bytes(tmp / name, data)
        atomic_write_text(
            tmp / "run.json",
            json.dumps(
                _jsonable({"scenario": scenario.source, "nonholo": __version__, **res.info}),
                indent=2,
            )
            + "\n",
        )
    bar.close()
    m = res.metrics
    if not res.batched and "ee_rms_error" in m:
        print(
            f"{scenario.source}: end-effector RMS error {m['ee_rms_error']:.3g} m, max "
            f"{m['ee_max_error']:.3g} m, final {m['ee_final_error']:.3g} m, min manipulability "
            f"{m['min_manipulability']:.3g}"
            + ("" if m["joint_limits_respected"] else ", JOINT LIMITS VIOLATED")
        )
    elif not res.batched and "path_final_lateral_error" in m:
        print(
            f"{scenario.source}: final lateral error {m['path_final_lateral_error']:.3g} m, "
            f"final heading error {m['path_final_heading_error']:.3g} rad to the path"
        )
    elif not res.batched:
        print(
            f"{scenario.source}: final position error {m['final_position_error']:.3g} m, "
            f"RMS {m['rms_position_error']:.3g} m, settling time {m['settling_time']:.3g} s"
            + (f", peak torque {m['peak_torque']:.3g} N m" if "peak_torque" in m else "")
        )
    print(
        f"wrote {out}/ (result.npz, timeseries.csv, metrics.json, run.json"
        + (", " + ", ".join(figures) if figures else "")
        + ")"
    )
    return 0


def _staged(args: argparse.Namespace, out: Path, scenario: str | None = None) -> Any:
    """:func:`nonholo.rundir.staged` for this command: all one run in ``out``, or refused."""
    return rundir.staged(
        out,
        kind=args.command,
        command=args.command_line,
        scenario=scenario,
        overwrite=args.overwrite,
    )


def _cmd_paper(args: argparse.Namespace) -> int:
    from nonholo.exceptions import SimulationError
    from nonholo.paper import (
        PaperSetup,
        paper_figures,
        paper_metrics,
        paper_report,
        run_paper,
        summary_table,
    )
    from nonholo.results import _jsonable, atomic_write_bytes, atomic_write_text
    from nonholo.viz.plots import figure_png

    out = Path(args.out)
    rundir.check_target(out, overwrite=args.overwrite)
    bar = Progress(4 + (args.animate is not None), "nonholo paper", unit="stages")
    try:
        setup = PaperSetup(
            com_offset=args.com_offset,
            k1=args.k1,
            k2=args.k2,
            k4=args.k4,
            model=args.model,
            start=tuple(args.start),
            t_final=args.t_final,
            dt=args.dt,
        )
        run = run_paper(setup, progress=bar.step)
    except SimulationError as exc:
        bar.close(completed=False)
        print(f"nonholo paper: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:
        raise InputError(_option_message(str(exc))) from None
    bar.step("metrics and figures")
    metrics = paper_metrics(run)
    figures = {
        f"{k}.{args.format}": figure_png(f, args.format)
        for k, f in paper_figures(run, metrics).items()
    }
    animation = None if args.animate is None else f"animation.{args.animate}"
    with _staged(args, out) as tmp:  # a failure anywhere below leaves nothing in out
        if animation is not None:
            from nonholo.viz.animate import animate

            bar.step("animation")
            try:
                animate(run.torque, tmp / animation)
            except ValueError as exc:
                raise InputError(f"--animate: {exc}") from None
        bar.step("writing files")
        run.kinematic.save(tmp / "kinematic_loop")
        run.torque.save(tmp / "torque_loop")
        for name, data in figures.items():
            atomic_write_bytes(tmp / name, data)
        atomic_write_text(tmp / "metrics.json", json.dumps(_jsonable(metrics), indent=2) + "\n")
        atomic_write_text(
            tmp / "REPORT.md", paper_report(run, metrics, args.format, animation=animation)
        )
    bar.close()
    ref = metrics["reference"]
    print(
        f"Section 5 circle: radius {ref['radius']:.6g} m, centre "
        f"({ref['center'][0] + 0.0:.4f}, {ref['center'][1]:.6g}) m, period {ref['period']:.6g} s"
    )
    print(summary_table(metrics))
    print(
        f"wrote {out}/ (REPORT.md, metrics.json, {', '.join(figures)}, "
        + (f"{animation}, " if animation else "")
        + "kinematic_loop/, torque_loop/)"
    )
    return 0


def _option_message(message: str) -> str:
    """Name options as ``nonholo paper`` spells them (``k1 = -1`` becomes ``--k1 = -1``)."""
    head, sep, rest = message.partition(" = ")
    options = {"k1", "k2", "k4", "com_offset", "t_final", "dt", "model", "start"}
    if sep and head.replace("-", "_") in options:
        return f"--{head.replace('_', '-')} = {rest}"
    if head.startswith("inertia") and "paper model needs" in rest:
        # the paper's inertia is fixed at 5: the offending option is the offset
        return f"--com-offset: the paper model with I = 5 kg m^2 needs {rest.split('needs ')[1]}"
    return message


def _cmd_compare(args: argparse.Namespace) -> int:
    from nonholo.compare import (
        add_attraction,
        attraction_radii,
        compare,
        comparison_csv,
        comparison_figures,
        comparison_markdown,
        comparison_metrics,
        comparison_report,
    )
    from nonholo.exceptions import ScenarioError, SimulationError
    from nonholo.results import atomic_write_bytes, atomic_write_text
    from nonholo.scenario import load_scenario
    from nonholo.viz.plots import figure_png

    out = Path(args.out)
    rundir.check_target(out, overwrite=args.overwrite)
    names = [n.strip() for n in args.controllers.split(",") if n.strip()]
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        raise InputError(str(exc)) from None
    for opt, val in (("--attraction", args.attraction), ("--converged", args.converged)):
        if val is not None and not (val > 0 and math.isfinite(val)):
            raise InputError(f"{opt} = {val!r}: must be finite and > 0")
    if scenario.has_arm and args.attraction is not None:
        raise InputError(
            f"--attraction = {args.attraction!r}: {scenario.source} is a mobile manipulator; the "
            "region of attraction is of a platform's tracking error (a platform scenario)"
        )
    bar = Progress(len(names), "nonholo compare", unit="controllers")
    try:
        results = compare(scenario, names, progress=bar.step)
    except SimulationError as exc:
        bar.close(completed=False)
        print(f"nonholo compare: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:
        raise InputError(str(exc)) from None
    bar.close()
    if scenario.laws:  # a manipulator file with [robust]: its whole-body laws' table
        return _write_laws(args, out, scenario, results)
    metrics = comparison_metrics(results)
    if args.attraction is not None:
        bar = Progress(len(names), "nonholo compare --attraction", unit="controllers")
        radii = attraction_radii(
            scenario, names, args.attraction, converged=args.converged, progress=bar.step
        )
        bar.close()
        metrics = add_attraction(metrics, radii)
    figs = {
        f"{k}.{args.format}": figure_png(f, args.format)
        for k, f in comparison_figures(results).items()
    }
    with _staged(args, out, scenario.source) as tmp:
        for name, res in results.items():
            res.save(tmp / name)
        for name, data in figs.items():
            atomic_write_bytes(tmp / name, data)
        atomic_write_text(tmp / "metrics.csv", comparison_csv(metrics))
        atomic_write_text(tmp / "metrics.md", comparison_markdown(metrics) + "\n")
        atomic_write_text(tmp / "REPORT.md", comparison_report(scenario, metrics, list(figs)))
    print(comparison_markdown(metrics))
    print(
        f"wrote {out}/ (REPORT.md, metrics.csv, metrics.md, {', '.join(figs)}, one folder per controller)"
    )
    return 0


def _write_laws(
    args: argparse.Namespace, out: Path, scenario: Any, results: dict[str, Any]
) -> int:
    """``nonholo compare``'s files for a manipulator's whole-body laws (:func:`~nonholo.compare.law_report`)."""
    from nonholo.compare import comparison_figures, law_csv, law_figure, law_metrics, law_report
    from nonholo.results import atomic_write_bytes, atomic_write_text
    from nonholo.viz.plots import figure_png

    rows = {name: law_metrics(res) for name, res in results.items()}
    figures = {"errors": law_figure(results), **comparison_figures(results)}
    figs = {f"{k}.{args.format}": figure_png(f, args.format) for k, f in figures.items()}
    report = law_report(scenario, rows, list(figs))
    with _staged(args, out, scenario.source) as tmp:
        for name, res in results.items():
            res.save(tmp / name)
        for name, data in figs.items():
            atomic_write_bytes(tmp / name, data)
        atomic_write_text(tmp / "metrics.csv", law_csv(rows))
        atomic_write_text(tmp / "REPORT.md", report)
    print(report, end="")
    print(f"wrote {out}/ (REPORT.md, metrics.csv, {', '.join(figs)}, one folder per controller)")
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    from nonholo.exceptions import ScenarioError, SimulationError
    from nonholo.scenario import load_scenario

    out = Path(args.out)
    rundir.check_target(out, overwrite=args.overwrite)
    try:
        import mujoco  # noqa: F401
    except ImportError:
        raise InputError(
            "--engine mujoco needs MuJoCo: pip install 'nonholo[mujoco]' (from a checkout: pip install '.[mujoco]')"
        ) from None
    from nonholo.validate import validate, validate_study, write_validation

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        raise InputError(str(exc)) from None
    options = {
        k: v for k, v in (("timestep", args.timestep), ("friction", args.friction)) if v is not None
    }
    try:
        run = validate_study if scenario.laws else validate
        report = run(scenario, args.engine, **options)
    except SimulationError as exc:
        print(f"nonholo validate: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:
        message = str(exc)
        for name in options:
            if message.startswith(f"{name} = "):
                message = f"--{message}"
        raise InputError(message) from None
    with _staged(args, out, scenario.source) as tmp:
        write_validation(report, tmp, args.format)
    if "controllers" in report:  # a mobile manipulator: one line per law
        for name, c in report["controllers"].items():
            d, g = c["differences"], c["engine_diagnostics"]
            print(
                f"{scenario.source} [{name}]: {args.engine} vs analytic: max end-effector "
                f"difference {d['ee']['max']:.3g} m, max position difference "
                f"{max(d['x']['max'], d['y']['max']):.3g} m, "
                f"{'wheels grip' if g['grip'] else 'wheels slip: ' + g['slip']} "
                f"(mu = {c['traction']['friction']:.3g}, {c['traction']['friction_source']})"
            )
        print(f"wrote {out}/ (validation.json, validation_differences.{args.format})")
        return 0
    d, g = report["differences"], report["engine_diagnostics"]
    print(
        f"{scenario.source}: {args.engine} vs analytic: max |dv| {d['v']['max']:.3g} m/s, "
        f"max |dw| {d['w']['max']:.3g} rad/s, max position difference {d['position']['max']:.3g} m, "
        f"max lateral slip {g['max_lateral_slip']:.3g} m/s"
    )
    print(
        f"wrote {out}/ (validation.json, validation_differences.{args.format}, "
        f"validation_slip.{args.format})"
    )
    return 0


def _cmd_animate(args: argparse.Namespace) -> int:
    from nonholo.viz.animate import animate

    out = Path(args.out)
    if out.is_dir():
        raise InputError(f"--out {out}: is a directory; give a file name ending in .gif or .mp4")
    try:
        rundir.check_path(out.parent)
    except rundir.RunDirError as exc:  # it names the folder as --out: name the file, and the folder
        detail = str(exc).split(": ", 1)[1]
        if detail == "exists and is not a directory":
            detail = f"{out.parent} is not a directory"
        raise InputError(f"--out {out}: {detail}") from None
    result = Path(args.result)
    if result.is_dir() and (result / "result.npz").is_file():
        result = result / "result.npz"  # the folder a run was saved to
    if not result.is_file():
        raise InputError(f"{args.result}: no such file")
    try:
        path = animate(
            result,
            out,
            fps=args.fps,
            trail=args.trail,
            dpi=args.dpi,
            engine=args.engine,
            robot=args.robot,
        )
    except ImportError as exc:  # --engine mujoco without its renderer
        raise InputError(str(exc)) from None
    except ValueError as exc:
        raise InputError(_animate_message(str(exc))) from None
    except RuntimeError as exc:  # the encoder failed after the checks
        print(f"nonholo animate: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {path}")
    return 0


def _animate_message(message: str) -> str:
    """Name options as ``nonholo animate`` spells them (``fps = 0`` becomes ``--fps = 0``)."""
    head, sep, rest = message.partition(" = ")
    if sep and head in {"fps", "trail", "dpi", "robot", "engine"}:
        return f"--{head} = {rest}"
    if sep and head == "out":
        return f"--out {rest}"
    return message


def _cmd_equations(args: argparse.Namespace) -> int:
    try:
        from nonholo.models.symbolic import latex_report
    except ImportError:
        raise InputError(
            "nonholo equations needs sympy: pip install 'nonholo[symbolic]' (from a checkout: pip install '.[symbolic]')"
        ) from None
    bar = Progress(2, "nonholo equations", unit="steps")
    text = latex_report(args.model, progress=bar.step)
    bar.close()
    print(text)
    return 0


def _cmd_montecarlo(args: argparse.Namespace) -> int:
    from nonholo.exceptions import ScenarioError
    from nonholo.montecarlo import (
        MonteCarloError,
        MonteCarloRunError,
        load_plan,
        run_montecarlo,
    )

    out = Path(args.out)
    rundir.check_path(out)  # what the directory holds is checked under its lock
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers = {args.workers!r}: must be >= 1")
    if args.dask is not None and args.workers is not None:
        raise InputError("--workers applies to local runs; with --dask the cluster's workers run")
    try:
        plan = load_plan(args.scenario, args.n, args.seed, args.block, args.controller)
        summary = run_montecarlo(
            plan,
            out,
            resume=args.resume,
            overwrite=args.overwrite,
            command=args.command_line,
            workers=args.workers,
            dask=args.dask,
            make_progress=lambda total: Progress(total, "nonholo montecarlo", unit="samples"),
        )
    except (ScenarioError, MonteCarloError) as exc:
        raise InputError(str(exc)) from None
    except MonteCarloRunError as exc:
        close_open()
        print(f"nonholo montecarlo: {exc}", file=sys.stderr)
        return 1
    c = summary["counts"]
    print(
        f"{plan.source}: {summary['n']} samples, failure rate {summary['failure_rate']:.4g} "
        f"({c['diverged']} diverged, {c['not_settled']} not settled, {c['failed']} failed)"
    )
    print(
        f"wrote {out}/ (samples.jsonl, run.json, scenario.toml, summary.json, SUMMARY.md, "
        "histograms.png, boxplots.png)"
    )
    return 0


def _cmd_tune(args: argparse.Namespace) -> int:
    from nonholo.exceptions import ScenarioError
    from nonholo.tune import TuneError, load_tune, run_tune

    out = Path(args.out)
    rundir.check_path(out)
    try:
        plan = load_tune(
            args.scenario,
            args.controller,
            [p for p in args.params.split(",") if p.strip()],
            bounds=args.bounds,
            metric=args.metric,
            statistic=args.statistic,
            alpha=args.alpha,
            failure_penalty=args.failure_penalty,
            draws=args.draws,
            held_out=args.held_out,
            generations=args.generations,
            population=args.population,
            seed=args.seed,
            output_every=args.output_every,
        )
        summary = run_tune(
            plan,
            out,
            resume=args.resume,
            overwrite=args.overwrite,
            command=args.command_line,
            make_progress=lambda total: Progress(total, "nonholo tune", unit="generations"),
        )
    except (ScenarioError, TuneError) as exc:
        raise InputError(str(exc)) from None
    b, a = summary["held_out"]["shipped"], summary["held_out"]["tuned"]
    gains = ", ".join(f"{g['name']} = {g['tuned']:.4g}" for g in summary["gains"])
    print(f"{plan.controller}: {gains}")
    print(
        f"held-out CVaR90 of the RMS position error: {b['rms_position_error_cvar90']:.4g} -> "
        f"{a['rms_position_error_cvar90']:.4g} m ({summary['cvar90_change_percent']:+.1f} %)"
    )
    print(f"wrote {out}/ (REPORT.md, tuned.toml, convergence.png, generations.jsonl, summary.json)")
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from nonholo.montecarlo import MonteCarloError, replay

    run_dir = Path(args.directory)
    out = Path(args.out) if args.out is not None else run_dir / "replay" / f"sample_{args.sample}"
    rundir.check_target(out, overwrite=args.overwrite)
    try:
        rep = replay(run_dir, args.sample)
    except MonteCarloError as exc:
        raise InputError(str(exc)) from None
    if rep.result is not None:
        with _staged(args, out) as tmp:
            rep.result.save(tmp)
        print(f"wrote {out}/ (result.npz, timeseries.csv, metrics.json)")
    else:
        print(f"sample {args.sample}: {rep.replayed['status']}: {rep.replayed['message']}")
    if rep.matches:
        print(f"sample {args.sample}: matches the stored sample bit for bit")
        return 0
    diff = [
        k
        for k in ("values", "status", "message", "metrics")
        if rep.stored.get(k) != rep.replayed.get(k)
    ]
    print(f"sample {args.sample}: differs from the stored sample in {', '.join(diff)}")
    return 1


_QUIET_HELP = "no progress bars or notices on stderr (they are shown only on a terminal)"


def build_parser() -> argparse.ArgumentParser:
    """The ``nonholo`` argument parser."""
    parser = _Parser(prog="nonholo", description=__doc__.split("\n\n")[0])
    parser.add_argument("--version", action="version", version=f"nonholo {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress to stderr")
    parser.add_argument("-q", "--quiet", action="store_true", help=_QUIET_HELP)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("simulate", help="run a scenario file and write results and plots")
    p.add_argument("scenario", help="scenario TOML file (see README: scenario file format)")
    p.add_argument("--out", required=True, help="output directory (created if missing)")
    p.add_argument("--format", choices=("png", "pdf", "svg"), default="png", help="plot format")
    p.add_argument("--no-plots", action="store_true", help="write result files only")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the nonholo run already in --out (a directory with other files is refused)",
    )
    fast = p.add_mutually_exclusive_group()
    fast.add_argument(
        "--fast",
        dest="fast",
        action="store_const",
        const=True,
        default=None,
        help="require the compiled numba kernel",
    )
    fast.add_argument(
        "--no-fast", dest="fast", action="store_const", const=False, help="use the numpy simulator"
    )
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("paper", help="reproduce the paper's Section 5 (Figs. 3-5) with a report")
    p.add_argument("--out", required=True, help="output directory (created if missing)")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the nonholo run already in --out (a directory with other files is refused)",
    )
    p.add_argument("--com-offset", type=float, default=0.0, help="d (m) [0]")
    p.add_argument("--k1", type=float, default=2.0, help="gain k1 of Eq. (14) [2]")
    p.add_argument("--k2", type=float, default=2.0, help="gain k2 of Eq. (14) [2]")
    p.add_argument("--k4", type=float, default=10.0, help="torque-loop gain k4 (1/s) [10]")
    p.add_argument(
        "--model",
        choices=("physical", "paper"),
        default="physical",
        help="platform model [physical]",
    )
    p.add_argument(
        "--start",
        type=float,
        nargs=3,
        default=(-1.0, -1.0, 0.0),
        metavar=("X", "Y", "THETA"),
        help="robot start q(0) [-1 -1 0]",
    )
    p.add_argument("--t-final", type=float, default=20.0, help="horizon (s) [20]")
    p.add_argument("--dt", type=float, default=1e-3, help="RK4 step (s) [0.001]")
    p.add_argument("--format", choices=("png", "pdf", "svg"), default="png", help="figure format")
    p.add_argument(
        "--animate",
        nargs="?",
        const="gif",
        choices=("gif", "mp4"),
        default=None,
        help="also animate the torque loop run into animation.gif (or animation.mp4: needs ffmpeg)",
    )
    p.set_defaults(func=_cmd_paper)

    p = sub.add_parser("compare", help="run one scenario under several controllers")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument(
        "--controllers",
        required=True,
        help="comma-separated names (e.g. velocity_gain,backstepping)",
    )
    p.add_argument("--out", required=True, help="output directory (created if missing)")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the nonholo run already in --out (a directory with other files is refused)",
    )
    p.add_argument("--format", choices=("png", "pdf", "svg"), default="png", help="plot format")
    p.add_argument(
        "--attraction",
        type=float,
        default=None,
        metavar="R_MAX",
        help="also find each controller's region of attraction (m) by bisection "
        "up to R_MAX along 8 directions of initial position error",
    )
    p.add_argument(
        "--converged",
        type=float,
        default=1e-3,
        metavar="TOL",
        help="with --attraction: a run counts as converged if |e(t_final)| < TOL [0.001]",
    )
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser(
        "validate", help="run a scenario on the analytic model and in a physics engine"
    )
    p.add_argument(
        "scenario",
        help="scenario TOML file (a torque loop, one robot; a mobile manipulator's, or its robust "
        "study: every law)",
    )
    p.add_argument("--engine", choices=("mujoco",), default="mujoco", help="physics engine")
    p.add_argument("--out", required=True, help="output directory (created if missing)")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the nonholo run already in --out (a directory with other files is refused)",
    )
    p.add_argument("--timestep", type=float, default=None, help="engine step (s) [0.0005]")
    p.add_argument(
        "--friction",
        type=float,
        default=None,
        help="wheel-floor Coulomb coefficient [1.0, raised to what rolling needs, with a warning]",
    )
    p.add_argument("--format", choices=("png", "pdf", "svg"), default="png", help="plot format")
    p.set_defaults(func=_cmd_validate)
    p = sub.add_parser("animate", help="animate a saved run (result.npz) into a GIF or MP4")
    p.add_argument(
        "result", help="result.npz written by nonholo simulate, paper or compare (or its folder)"
    )
    p.add_argument("--out", required=True, help="output file: .gif (Pillow) or .mp4 (ffmpeg)")
    p.add_argument("--fps", type=float, default=30.0, help="frames per second [30]")
    p.add_argument(
        "--engine",
        choices=("matplotlib", "mujoco"),
        default="matplotlib",
        help="top view (matplotlib) or the 3-D robot rendered offscreen (needs MuJoCo) [matplotlib]",
    )
    p.add_argument(
        "--robot", type=int, default=None, metavar="K", help="batch: draw robot K only [all]"
    )
    p.add_argument(
        "--trail", type=float, default=None, metavar="S", help="trail length (s) [whole path]"
    )
    p.add_argument("--dpi", type=float, default=100.0, help="pixels per inch of a 5 in frame [100]")
    p.set_defaults(func=_cmd_animate)

    p = sub.add_parser("equations", help="print the derived platform equations in LaTeX")
    p.add_argument("--model", choices=("physical", "paper"), default="physical")
    p.set_defaults(func=_cmd_equations)

    p = sub.add_parser("montecarlo", help="run samples of a scenario's [uncertainty] table")
    p.add_argument("scenario", help="scenario TOML file with an [uncertainty] table")
    p.add_argument("--n", type=int, required=True, help="number of samples")
    p.add_argument("--seed", type=int, default=0, help="root seed (SeedSequence) [0]")
    p.add_argument("--out", required=True, help="run directory (new or empty; or --resume)")
    again = p.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true", help="complete the run in --out")
    again.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the nonholo run already in --out (a directory with other files is refused)",
    )
    p.add_argument("--dask", metavar="ADDRESS", help="Dask scheduler tcp://host:port or file")
    p.add_argument("--workers", type=int, help="local processes [all cores]")
    p.add_argument("--block", type=int, help="samples per batched run [montecarlo] block [64]")
    p.add_argument(
        "--controller",
        metavar="NAME",
        help="run every sample under this nonholo compare controller ([compare.NAME] settings); "
        "for a manipulator scenario a whole-body law of its [robust] table [montecarlo] controller",
    )
    p.set_defaults(func=_cmd_montecarlo)

    p = sub.add_parser("tune", help="tune a law's gains against the scenario's [uncertainty]")
    p.add_argument("scenario", help="scenario TOML file with an [uncertainty] table")
    p.add_argument("--controller", required=True, metavar="NAME", help="the law to tune")
    p.add_argument("--params", required=True, help="gains to tune, comma-separated (k1,k4)")
    p.add_argument("--bounds", help="NAME=LOW:HIGH,... [shipped / 10 : shipped x 10]")
    p.add_argument("--out", required=True, help="run directory (new or empty; or --resume)")
    p.add_argument("--metric", default="rms_position_error", help="[rms_position_error]")
    p.add_argument("--statistic", default="cvar", help="mean | quantile | cvar [cvar]")
    p.add_argument("--alpha", type=float, default=0.9, help="quantile / CVaR level [0.9]")
    p.add_argument(
        "--failure-penalty", type=float, default=0.0, help="weight of the failure rate [0]"
    )
    p.add_argument("--draws", type=int, default=200, help="search draws [200]")
    p.add_argument("--held-out", type=int, default=200, help="held-out draws [200]")
    p.add_argument("--generations", type=int, default=50, help="optimiser generations [50]")
    p.add_argument("--population", type=int, default=16, help="candidates per generation [16]")
    p.add_argument("--seed", type=int, default=0, help="seed of the draws and the search [0]")
    p.add_argument("--output-every", type=int, default=10, help="recorded steps in the search [10]")
    again = p.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true", help="complete the run in --out")
    again.add_argument("--overwrite", action="store_true", help="replace the nonholo run in --out")
    p.set_defaults(func=_cmd_tune)

    p = sub.add_parser("replay", help="re-run one sample of a Monte Carlo run")
    p.add_argument("directory", help="the run directory of nonholo montecarlo")
    p.add_argument("--sample", type=int, required=True, help="sample index")
    p.add_argument("--out", help="where to write its results [DIR/replay/sample_K]")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the nonholo run already in --out (a directory with other files is refused)",
    )
    p.set_defaults(func=_cmd_replay)
    for p in sub.choices.values():  # --quiet after the subcommand too (nonholo paper --quiet)
        p.add_argument(
            "-q", "--quiet", action="store_true", default=argparse.SUPPRESS, help=_QUIET_HELP
        )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``nonholo`` command; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # --help, --version, or a usage error (already printed)
        return int(exc.code or 0)
    args.command_line = rundir.command_line(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        with quiet(args.quiet), closing_bars():  # an error closes the bars before its line
            return int(args.func(args))
    except (InputError, rundir.RunDirError) as exc:
        print(f"nonholo {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except MemoryError:  # an allocation the estimate (nonholo._memory) did not foresee
        print(
            f"nonholo {args.command}: error: out of memory; raise output_every, shorten the run "
            "or split the batch",
            file=sys.stderr,
        )
        return 1
    except KeyboardInterrupt:
        print("nonholo: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:  # a write failed after the checks (disk full, permissions changed)
        print(f"nonholo {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
