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
import math
import sys
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nonholo._validation import show
from nonholo.exceptions import ScenarioError
from nonholo.kernels.jit import kernel
from nonholo.manipulator import robust as R
from nonholo.manipulator.model import MobileManipulator

__all__ = ["UncertainPlant", "load", "main", "metrics", "run"]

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
class UncertainPlant(MobileManipulator):
    r"""A mobile manipulator whose actuators clip and are disturbed.

    :math:`\tau_\mathrm{applied} = \mathrm{clip}(\tau, -\tau_\max, \tau_\max) + a\sin(2\pi f t)`.
    """

    torque_limits: Any = None
    disturbance: Any = None
    disturbance_frequency: float = 1.0

    def applied_torque(self, t: Any, q: np.ndarray, nu: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """The clipped, disturbed torque reaching wheels and joints."""
        out = np.asarray(tau, dtype=float)
        if self.torque_limits is not None:
            lim = np.asarray(self.torque_limits, dtype=float)
            out = np.clip(out, -lim, lim)
        if self.disturbance is not None:
            out = out + np.asarray(self.disturbance) * math.sin(
                2 * math.pi * self.disturbance_frequency * float(t)
            )
        return out

    def compile_applied_torque(self, b: Any) -> Any:
        """Compiled twin of :meth:`applied_torque`: ``emit(t, x, u, out)`` (2 + n rows)."""
        nn = self.n_nu
        clip = self.torque_limits is not None
        dist = self.disturbance is not None
        lim = np.ones(nn) if not clip else np.asarray(self.torque_limits, dtype=float) * np.ones(nn)
        amp = np.zeros(nn) if not dist else np.asarray(self.disturbance, dtype=float) * np.ones(nn)
        c = b.params(2 * math.pi * self.disturbance_frequency, *lim, *amp)

        def emit(t: str, x: Any, u: Any, out: Any) -> None:
            b.call(_uncertain_torque, u, c, nn, int(clip), int(dist), out, t)

        return emit

    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> UncertainPlant:
        """A random planar plant with random limits and disturbance, for the form tests."""
        m = MobileManipulator.example(rng, n)
        nn = m.n_nu
        return cls(
            m.platform, m.arm, mount=m.mount, gravity=m.gravity, payload=m.payload,
            joint_friction=m.joint_friction, joint_coulomb=m.joint_coulomb,
            joint_coulomb_width=m.joint_coulomb_width,
            torque_limits=rng.uniform(1, 4, nn) if rng.random() < 0.8 else None,
            disturbance=rng.uniform(0, 2, nn) if rng.random() < 0.8 else None,
            disturbance_frequency=float(rng.uniform(0.2, 3)),
        )  # fmt: skip


@kernel
def _uncertain_torque(W, j, u, c, nn, clip, dist, out, t):
    """``clip(u, -lim, lim) + a sin(omega t)`` (``c``: omega, the nn limits, the nn amplitudes)."""
    s = math.sin(W[c, j] * t)
    for i in range(nn):
        v = W[u + i, j]
        if clip:
            lim = W[c + 1 + i, j]
            v = min(max(v, -lim), lim)
        if dist:
            v = v + W[c + 1 + nn + i, j] * s
        W[out + i, j] = v


@dataclass(frozen=True, eq=False)
class Study:
    """A parsed study: the nominal scenario, the true plant and the laws."""

    scenario: Any
    plant: MobileManipulator
    laws: dict[str, Any]
    source: str
    raw: dict[str, Any] = field(default_factory=dict)


def _numbers(
    source: str, table: str, data: dict[str, Any], key: str, default: Any, size: int | None
):
    value = data.get(key, default)
    if value is None:
        return None
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError(f"{source}: [{table}] {key} = {show(value)}: must be numbers") from None
    if size is not None:
        if arr.shape != (size,):
            raise ScenarioError(
                f"{source}: [{table}] {key} = {show(value)}: must be {size} numbers"
            )
    elif arr.ndim:
        raise ScenarioError(f"{source}: [{table}] {key} = {show(value)}: must be one number")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ScenarioError(f"{source}: [{table}] {key} = {show(value)}: must be finite and >= 0")
    return arr if size is not None else float(arr)


def load(path: str | Path) -> Study:
    """Read a study scenario (see the module docstring).

    Raises
    ------
    ScenarioError
        Naming the file, the table, the key and the rule.
    """
    from nonholo.manipulator.scenario import parse

    source = str(path)
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    unc = data.pop("uncertainty", {})
    rob = data.pop("robust", {})
    for table, tab, keys in (
        (
            "uncertainty",
            unc,
            {
                "link_scale",
                "payload_mass",
                "friction",
                "coulomb",
                "disturbance",
                "disturbance_frequency",
                "torque_limits",
            },
        ),
        (
            "robust",
            rob,
            {
                "relative",
                "payload_mass",
                "friction",
                "coulomb",
                "disturbance_bound",
                "lam",
                "kv",
                "kappa",
                "eta",
                "epsilon",
                "adaptation_gain",
                "learning_rate",
                "width",
                "n_centres",
            },
        ),
    ):
        extra = sorted(set(tab) - keys)
        if extra:
            raise ScenarioError(
                f"{source}: [{table}] {extra[0]}: unknown key (known: {', '.join(sorted(keys))})"
            )
    sc = parse(data, source)
    model = sc.plant
    kinematic = getattr(sc.controller, "kinematic", None)
    if kinematic is None:
        raise ScenarioError(
            f'{source}: [controller] type: the study needs "decentralized" (its velocity-gain '
            "law steers the platform)"
        )
    nn = model.n_nu
    num = lambda t, d, k, default, size=None: _numbers(source, t, d, k, default, size)  # noqa: E731
    theta = R.parameters(model)
    scale = num("uncertainty", unc, "link_scale", 1.0)
    if scale <= 0:
        raise ScenarioError(f"{source}: [uncertainty] link_scale = {scale}: must be > 0")
    n = model.n_joints
    for i in range(n):  # mass, first moment and inertia about the joint all scale together
        theta[2 + 3 * i : 5 + 3 * i] *= scale
    m_L, length = num("uncertainty", unc, "payload_mass", 0.0), float(model.arm.lengths[-1])
    theta[-5:-2] += (m_L, m_L * length, m_L * length**2)
    theta[-2] = num("uncertainty", unc, "friction", float(theta[-2]))
    theta[-1] = num("uncertainty", unc, "coulomb", float(theta[-1]))
    true = R.with_parameters(model, theta)
    plant = UncertainPlant(
        true.platform,
        true.arm,
        mount=true.mount,
        gravity=true.gravity,
        torque_limits=num("uncertainty", unc, "torque_limits", None, nn),
        disturbance=num("uncertainty", unc, "disturbance", None, nn),
        disturbance_frequency=num("uncertainty", unc, "disturbance_frequency", 1.0),
    )
    g = {
        k: num("robust", rob, k, d)
        for k, d in (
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
    }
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
    return Study(sc, plant, laws, source, {"uncertainty": unc, "robust": rob})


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
        rows = {name: metrics(res) for name, res in results.items()}
        try:
            with staged(out, kind="robust_study", scenario=path) as tmp:
                (tmp / "metrics.csv").write_text(_csv(rows))
                (tmp / "REPORT.md").write_text(_report(study, rows))
                _figure(results, tmp / "errors.png")
        except RunDirError as exc:
            print(f"robust_study: {exc}", file=sys.stderr)
            return 2
    print(_report(study, rows), end="")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
