r"""The uncertainty study of the whole-body laws: one scenario, every law, one table.

``python -m nonholo.manipulator.robust_study scenarios/mm_robust.toml --out DIR [--jobs N] [--quiet]``
runs :data:`~nonholo.manipulator.robust.ROBUST_LAWS` (``computed_torque``, ``robust_damping``,
``sliding_mode``, ``adaptive``, ``neural``) on the scenario's plant *with* its uncertainty, each
law holding the nominal model, and writes ``metrics.csv`` (one row per law), ``REPORT.md`` and
``errors.png`` into ``DIR`` as a whole (:func:`nonholo.rundir.staged`). ``--jobs N`` runs
the laws in N worker processes.

The scenario is a manipulator scenario (:mod:`nonholo.manipulator.scenario`; its
``[controller]`` must be ``"decentralized"``: its velocity-gain law steers the platform) plus
two tables this module reads:

``[uncertainty]`` what the plant has and the controllers do not know:
    ``link_scale`` [1.0] (every link mass and yaw inertia times this), ``payload_mass`` [0]
    (kg, a point mass at the tool), ``friction`` [0], ``coulomb`` [0] (the wheels' viscous,
    N m s/rad, and Coulomb, N m, coefficients), ``disturbance`` [zeros] (amplitudes of a
    sinusoidal torque on each actuator, N m, wheels then joints), ``disturbance_frequency``
    [1.0] (Hz), ``torque_limits`` [none] (per actuator, N m: the plant clips the commanded
    torque).
``[robust]`` what the controllers declare and their gains:
    ``relative`` [0.3], ``payload_mass`` [0], ``friction`` [0], ``coulomb`` [0]
    (:func:`~nonholo.manipulator.robust.declared_parameter_bound`), ``disturbance_bound`` [0],
    ``lam`` [5], ``kv`` [10], ``kappa`` [0.05], ``eta`` [1], ``epsilon`` [0.3],
    ``adaptation_gain`` [1], ``learning_rate`` [50], ``n_centres`` [64], ``width`` [1.5].

Metrics: ``ee_rms_error``, ``ee_rms_error_2nd_half``, ``ee_final_error``, ``ee_max_error`` (m),
``peak_wheel_torque``, ``peak_joint_torque`` (N m, commanded), ``rms_position_error`` (m, the
platform's distance to its cart) and ``torque_variation`` (N m/s: the commanded torques' total
variation per second, the chattering measure).
"""

from __future__ import annotations

import csv
import io
import sys
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nonholo._validation import show
from nonholo.exceptions import ScenarioError
from nonholo.manipulator import robust as R
from nonholo.manipulator.model import MobileManipulator
from nonholo.manipulator.nonideal import DisturbedManipulator
from nonholo.models.actuator import Actuator
from nonholo.models.disturbance import TorqueDisturbance

__all__ = ["build_laws", "is_study", "load", "main", "metrics", "run", "select", "write"]

COLUMNS = (
    "controller",
    "ee_rms_error",
    "ee_rms_error_2nd_half",
    "ee_final_error",
    "ee_max_error",
    "peak_wheel_torque",
    "peak_joint_torque",
    "rms_position_error",
    "torque_variation",
)


@dataclass(frozen=True, eq=False)
class Study:
    """A parsed study: the nominal scenario, the true plant and the laws."""

    scenario: Any
    plant: MobileManipulator
    laws: dict[str, Any]
    source: str
    raw: dict[str, Any] = field(default_factory=dict)


def is_study(path: str | Path) -> bool:
    """Whether the TOML file at ``path`` is a study of this module: an ``[arm]`` and a ``[robust]``.

    A file with a ``[montecarlo]`` table is a Monte Carlo plan (:mod:`nonholo.montecarlo`),
    whose ``[uncertainty]`` is the Monte Carlo one, not a study.
    """
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return False
    return "arm" in data and "robust" in data and "montecarlo" not in data


def select(study: Study, names: Sequence[str]) -> Study:
    """The study with only the laws ``names`` (in that order); ``computed_torque`` is required.

    Raises
    ------
    ValueError
        For a name that is not a law of :data:`~nonholo.manipulator.robust.ROBUST_LAWS`, or
        without ``computed_torque`` (the nominal law every ratio is taken to).
    """
    for name in names:
        if name not in study.laws:
            raise ValueError(
                f"--controllers: {show(name)} is not a whole-body law of {study.source} "
                f"(known: {', '.join(study.laws)})"
            )
    if "computed_torque" not in names:
        raise ValueError(
            "--controllers: must include computed_torque (the nominal law the report's "
            "ratios are taken to)"
        )
    laws = {name: study.laws[name] for name in dict.fromkeys(names)}
    return Study(study.scenario, study.plant, laws, study.source, study.raw)


def write(study: Study, results: dict[str, Any], tmp: Path) -> dict[str, dict[str, float]]:
    """Write ``metrics.csv``, ``REPORT.md`` and ``errors.png`` into ``tmp``; the metrics."""
    rows = {name: metrics(res) for name, res in results.items()}
    (tmp / "metrics.csv").write_text(_csv(rows))
    (tmp / "REPORT.md").write_text(_report(study, rows))
    _figure(results, tmp / "errors.png")
    return rows


def _uncertain_plant(
    source: str,
    true: MobileManipulator,
    limits: np.ndarray | None,
    amplitude: np.ndarray | None,
    frequency: float,
) -> DisturbedManipulator:
    r"""The true plant with the study's actuator terms, as the core's own plant terms.

    :math:`\tau_\mathrm{applied} = \mathrm{clip}(\tau, -\tau_\max, \tau_\max)
    + a\sin(2\pi f t)`: the wheels' limits are an :class:`~nonholo.models.Actuator`, the
    joints' are :class:`~nonholo.manipulator.nonideal.DisturbedManipulator`'s
    ``joint_torque_limit``, and the sinusoid is a :class:`~nonholo.models.TorqueDisturbance`
    on the wheels and one on the first two joints, so the plant has a compiled form.
    """
    n = true.n_joints
    kw: dict[str, Any] = {}
    if limits is not None:
        if np.any(limits <= 0):
            raise ScenarioError(
                f"{source}: [uncertainty] torque_limits = {show(limits)}: must be > 0 (N m)"
            )
        if limits[0] != limits[1]:
            raise ScenarioError(
                f"{source}: [uncertainty] torque_limits = {show(limits)}: the two wheels' "
                "motors share one limit (the first two numbers must be equal)"
            )
        kw["actuator"] = Actuator(torque_limit=float(limits[0]))
        kw["joint_torque_limit"] = limits[2:]
    if amplitude is not None:
        if frequency <= 0:
            raise ScenarioError(
                f"{source}: [uncertainty] disturbance_frequency = {show(frequency)}: must be > 0"
            )
        if np.any(amplitude[4:] != 0):
            raise ScenarioError(
                f"{source}: [uncertainty] disturbance = {show(amplitude)}: the joint "
                "disturbance acts on the first two joints only; the others must be 0"
            )
        joints = np.zeros(2)
        joints[: min(2, n)] = amplitude[2 : 2 + min(2, n)]
        kw["wheel_disturbance"] = TorqueDisturbance("sinusoid", amplitude[:2], frequency)
        kw["joint_disturbance"] = TorqueDisturbance("sinusoid", joints, frequency)
    return DisturbedManipulator(
        true.platform,
        true.arm,
        mount=true.mount,
        gravity=true.gravity,
        payload=true.payload,
        joint_friction=true.joint_friction,
        joint_coulomb=true.joint_coulomb,
        joint_coulomb_width=true.joint_coulomb_width,
        **kw,
    )


def load(path: str | Path) -> Study:
    """Read a study scenario (see the module docstring).

    Raises
    ------
    ScenarioError
        Naming the file, the table, the key and the rule.
    """
    from nonholo.scenario import TableReader, parse_scenario

    source = str(path)
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    unc = data.pop("uncertainty", {})
    rob = data.pop("robust", {})
    unc_r = TableReader(
        source,
        "uncertainty",
        unc,
        (
            "link_scale",
            "payload_mass",
            "friction",
            "coulomb",
            "disturbance",
            "disturbance_frequency",
            "torque_limits",
        ),
    )
    sc = parse_scenario(data, source)
    model = sc.plant
    kinematic = getattr(sc.controller, "kinematic", None)
    if kinematic is None:
        raise ScenarioError(
            f'{source}: [controller] type: the study needs "decentralized" (its velocity-gain '
            "law steers the platform)"
        )
    nn = model.n_nu
    theta = R.parameters(model)
    scale = unc_r.nonnegative("link_scale", 1.0)
    if scale <= 0:
        raise ScenarioError(f"{source}: [uncertainty] link_scale = {scale}: must be > 0")
    n = model.n_joints
    for i in range(n):  # mass, first moment and inertia about the joint all scale together
        theta[2 + 3 * i : 5 + 3 * i] *= scale
    m_L, length = unc_r.nonnegative("payload_mass", 0.0), float(model.arm.lengths[-1])
    theta[-5:-2] += (m_L, m_L * length, m_L * length**2)
    theta[-2] = unc_r.nonnegative("friction", float(theta[-2]))
    theta[-1] = unc_r.nonnegative("coulomb", float(theta[-1]))
    true = R.with_parameters(model, theta)
    plant = _uncertain_plant(
        source,
        true,
        unc_r.nonnegative("torque_limits", None, nn),
        unc_r.nonnegative("disturbance", None, nn),
        unc_r.nonnegative("disturbance_frequency", 1.0),
    )
    laws = build_laws(source, model, kinematic, rob)
    return Study(sc, plant, laws, source, {"uncertainty": unc, "robust": rob})


_ROBUST_DEFAULTS = (
    ("relative", 0.3),
    ("payload_mass", 0.0),
    ("friction", 0.0),
    ("coulomb", 0.0),
    ("disturbance_bound", 0.0),
    ("lam", 5.0),
    ("kv", 10.0),
    ("kappa", 0.05),
    ("eta", 1.0),
    ("epsilon", 0.3),
    ("adaptation_gain", 1.0),
    ("learning_rate", 50.0),
    ("n_centres", 64.0),
    ("width", 1.5),
)


def build_laws(
    source: str, model: MobileManipulator, kinematic: Any, rob: dict[str, Any]
) -> dict[str, Any]:
    """The whole-body laws of :data:`~nonholo.manipulator.robust.ROBUST_LAWS` by name.

    Each holds ``model`` (what the controller believes) and steers the platform with the
    velocity-gain law ``kinematic``; ``rob`` is the ``[robust]`` table (module docstring).

    Raises
    ------
    ScenarioError
        Naming the file, the ``[robust]`` key and the rule.
    """
    from nonholo.scenario import TableReader

    rob_r = TableReader(source, "robust", rob, tuple(k for k, _ in _ROBUST_DEFAULTS))
    g = {k: rob_r.nonnegative(k, d) for k, d in _ROBUST_DEFAULTS}
    delta = R.declared_parameter_bound(
        model, g["relative"], g["payload_mass"], 0.0, g["friction"], g["coulomb"]
    )
    common = {"kinematic": kinematic, "lam": g["lam"], "kv": g["kv"]}
    bounded = {"parameter_bound": delta, "disturbance_bound": g["disturbance_bound"]}
    try:
        laws = {
            "computed_torque": R.ComputedTorque(model, **common),
            "robust_damping": R.RobustDampingWholeBody(
                model, **common, **bounded, kappa=g["kappa"]
            ),
            "sliding_mode": R.SlidingModeWholeBody(
                model, **common, **bounded, eta=g["eta"], epsilon=g["epsilon"]
            ),
            "adaptive": R.AdaptiveWholeBody(model, **common, adaptation_gains=g["adaptation_gain"]),
            "neural": R.NeuralWholeBody(
                model,
                **common,
                learning_rate=g["learning_rate"],
                n_centres=int(g["n_centres"]),
                width=g["width"],
            ),
        }
    except ValueError as exc:
        raise ScenarioError(f"{source}: [robust] {exc}") from None
    return laws


def run(study: Study, progress: Any = None, jobs: int = 1) -> dict[str, Any]:
    """Simulate every law of ``study`` on its uncertain plant; results by law name.

    ``progress(name)`` is called as each law's run begins (as each finishes with ``jobs > 1``:
    that many worker processes, each loading the scenario file again).
    """
    if jobs > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = {name: pool.submit(_run_one, study.source, name) for name in study.laws}
            out = {}
            for name, fut in futures.items():
                out[name] = fut.result()
                if progress is not None:
                    progress(name)
            return out
    out = {}
    for name in study.laws:
        if progress is not None:
            progress(name)
        out[name] = _simulate(study, name)
    return out


def _simulate(study: Study, name: str) -> Any:
    from nonholo.simulate import simulate

    sc = study.scenario
    return simulate(study.plant, study.laws[name], sc.reference, sc.q0, sc.V0, **sc.sim)


def _run_one(source: str, name: str) -> Any:
    """One law's run in a worker process."""
    return _simulate(load(source), name)


def metrics(res: Any) -> dict[str, float]:
    """The study's metrics of one run (module docstring)."""
    m = res.metrics
    tau = np.asarray(res.tau)
    dt = np.diff(res.t)
    variation = float(np.sum(np.abs(np.diff(tau, axis=0))) / max(res.t[-1] - res.t[0], dt.sum()))
    e = res.e
    pos = np.hypot(e[..., 0], e[..., 1]) if e is not None else np.full(res.t.shape, np.nan)
    return {
        "ee_rms_error": m["ee_rms_error"],
        "ee_rms_error_2nd_half": m["ee_rms_error_second_half"],
        "ee_final_error": m["ee_final_error"],
        "ee_max_error": m["ee_max_error"],
        "peak_wheel_torque": float(np.abs(tau[:, :2]).max()),
        "peak_joint_torque": float(np.abs(tau[:, 2:]).max()),
        "rms_position_error": float(np.sqrt(np.mean(pos**2))),
        "torque_variation": variation,
    }


def _csv(rows: dict[str, dict[str, float]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for name, m in rows.items():
        w.writerow([name, *(f"{m[c]:.6g}" for c in COLUMNS[1:])])
    return buf.getvalue()


def _report(study: Study, rows: dict[str, dict[str, float]]) -> str:
    nominal = rows["computed_torque"]["ee_rms_error_2nd_half"]
    lines = [
        f"# Robust whole-body laws on {study.source}",
        "",
        "Plant uncertainty (unknown to every controller): "
        + ", ".join(f"{k} = {v}" for k, v in study.raw["uncertainty"].items()),
        "",
        "| " + " | ".join(COLUMNS) + " | ratio to nominal (2nd half) |",
        "|" + "---|" * (len(COLUMNS) + 1),
    ]
    for name, m in rows.items():
        cells = [f"{m[c]:.3g}" for c in COLUMNS[1:]]
        ratio = m["ee_rms_error_2nd_half"] / nominal if nominal > 0 else float("nan")
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {ratio:.2f} |")
    lines += ["", "Target: each robust law's ee_rms_error_2nd_half <= 0.5 x computed_torque's.", ""]
    missed = [
        n
        for n, m in rows.items()
        if n != "computed_torque" and m["ee_rms_error_2nd_half"] > 0.5 * nominal
    ]
    lines.append(
        "Met by every robust law."
        if not missed
        else f"Not met by: {', '.join(missed)} (see errors.png)."
    )
    return "\n".join(lines) + "\n"


def _figure(results: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for name, res in results.items():
        ax1.semilogy(res.t, np.maximum(res.ee_error, 1e-9), label=name)
        ax2.plot(res.t, np.abs(res.tau[:, 2:]).max(axis=-1), label=name)
    ax1.set_ylabel("end-effector error (m)")
    ax2.set_ylabel("max |joint torque| (N m)")
    ax2.set_xlabel("t (s)")
    ax1.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point (see the module docstring). Exit 2 on a bad scenario."""
    from nonholo._progress import Progress, closing_bars, quiet
    from nonholo.exceptions import SimulationError
    from nonholo.rundir import RunDirError, staged

    args = list(sys.argv[1:] if argv is None else argv)
    flags = {"-q", "--quiet"}
    rest = [a for a in args if a not in flags]
    jobs = 1
    if len(rest) == 5 and rest[3] == "--jobs":
        try:
            jobs = int(rest[4])
        except ValueError:
            jobs = 0
        if jobs < 1:
            print(f"robust_study: --jobs {rest[4]}: must be a whole number >= 1", file=sys.stderr)
            return 2
        rest = rest[:3]
    if len(rest) != 3 or rest[1] != "--out":
        print(
            "usage: python -m nonholo.manipulator.robust_study SCENARIO.toml --out DIR "
            "[--jobs N] [--quiet]",
            file=sys.stderr,
        )
        return 2
    path, out = rest[0], rest[2]
    with quiet(len(rest) < len(args)), closing_bars():
        try:
            study = load(path)
        except ScenarioError as exc:
            print(f"robust_study: {exc}", file=sys.stderr)
            return 2
        bar = Progress(len(study.laws), "robust study", unit="laws")
        try:
            results = run(study, progress=bar.step, jobs=jobs)
        except SimulationError as exc:
            bar.close(completed=False)
            print(f"robust_study: {path}: {exc}", file=sys.stderr)
            return 1
        bar.close()
        try:
            with staged(out, kind="robust_study", scenario=path) as tmp:
                rows = write(study, results, tmp)
        except RunDirError as exc:
            print(f"robust_study: {exc}", file=sys.stderr)
            return 2
    print(_report(study, rows), end="")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
