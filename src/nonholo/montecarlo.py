r"""Monte Carlo over a scenario's uncertain values, on one machine or a Dask cluster.

A scenario file with an ``[uncertainty]`` table (:mod:`nonholo.uncertainty`) and an optional
``[montecarlo]`` table is run ``n`` times; sample ``k`` replaces the uncertain values of the
file's content by its own draws and is then built by :func:`nonholo.scenario.parse_scenario`,
so every key a scenario file knows (today's and later plant terms or laws) can be sampled.

``[montecarlo]`` keys [defaults]
    ``tolerance`` [0.05] (m) and ``settle_by`` [half of t_final] (s): a sample is *not settled*
    if its position error :math:`|(e_1, e_2)|` exceeds ``tolerance`` at any output time
    :math:`t \ge` ``settle_by``; ``diverge_above`` [100.0] (m): a sample has *diverged* if the
    simulation became non-finite or its position error ever exceeds this; ``block`` [64]
    samples per batched run; ``worst`` [5] samples listed per metric in the summary;
    ``controller`` [none]: the default of ``--controller``.

Execution
    Samples whose built scenarios differ only in per-robot values (fields annotated
    ``float | np.ndarray``, seeds ``int | np.ndarray``, and the initial state) are stacked
    (:func:`stack_scenarios`) into blocks of ``block`` robots and run as one batch each;
    others run one by one. Blocks and single runs are tasks for a process pool (all cores) or
    a Dask cluster. A sample simulated alone equals the same sample inside a batch bit for
    bit (the batched simulator is elementwise over robots; ``tests/test_montecarlo.py`` checks
    it, and each run checks it once on its first stackable block before relying on it), so
    results do not depend on the block size, the executor or the order of execution, and
    :func:`replay` runs a sample alone.

Controller
    ``controller`` (``--controller NAME``, a name of :data:`nonholo.compare.CONTROLLERS`):
    every sample runs under that controller instead of the scenario's own, built from the
    sample's parsed scenario by the builder ``nonholo compare`` uses (so the file's
    ``[compare.<NAME>]`` settings apply); recorded in ``run.json`` and used by :func:`replay`.

Mobile manipulators
    A scenario with an ``[arm]`` (:mod:`nonholo.scenario`) is sampled the same
    way: payload mass and inertia (``payload.mass``), link parameters (``arm.masses[i]``,
    ``arm.inertias[i]``, ``arm.com[i]``, ``arm.lengths[i]``), wheel friction
    (``platform.friction``, ``platform.coulomb``) and joint friction
    (``arm.joint_friction[i]``, ``arm.joint_coulomb[i]``), any number the file holds. Samples
    whose robots differ in such values run as one batch, a
    :class:`~nonholo.manipulator.batch.ManipulatorBatch`, compiled or numpy.
    ``controller`` (``--controller``, or ``[montecarlo] controller``) then names a law of
    :data:`nonholo.manipulator.robust.ROBUST_LAWS`, built from the file's ``[robust]`` table
    (:func:`nonholo.scenario.robust_laws`) with the file's nominal model: every
    sample runs under that one law, which knows none of the sample's draws. A sample's
    metrics are :func:`manipulator_metrics`; ``tolerance``, ``settle_by`` and
    ``diverge_above`` apply to the end-effector error.

Files in the run directory
    ``run.json`` (scenario hash, n, seed, controller, settings; written first, atomically),
    ``scenario.toml`` (a copy), ``samples.jsonl`` (one JSON line per finished sample, appended,
    flushed and fsynced as each task finishes, and put in index order when the run
    completes), then ``summary.json``, ``SUMMARY.md``,
    ``histograms.png`` and ``boxplots.png``; ``manifest.json`` (:mod:`nonholo.rundir`) is
    written first, marked incomplete, and again when the run completes. The run holds an
    exclusive lock on the directory (``.nonholo.lock``, its holder in ``.nonholo.holder.json``)
    from start to end: a second run on it is refused at once, naming the holder.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import hashlib
import json
import logging
import math
import multiprocessing
import os
import tomllib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nonholo import rundir
from nonholo._progress import set_quiet
from nonholo._validation import show
from nonholo.exceptions import ScenarioError, SimulationError
from nonholo.results import SimResult, _jsonable, atomic_write_bytes, atomic_write_text
from nonholo.scenario import Scenario, TableReader, parse_scenario, robust_laws
from nonholo.uncertainty import (
    RUN_TABLES,
    Uncertain,
    parse_uncertainty,
    sample_raw,
    sample_sequence,
)

__all__ = [
    "MonteCarloError",
    "MonteCarloPlan",
    "MonteCarloRunError",
    "MonteCarloSettings",
    "Replay",
    "Sample",
    "batch_records",
    "build_samples",
    "load_plan",
    "manipulator_metrics",
    "per_robot_field",
    "plan_from_text",
    "read_samples",
    "replay",
    "run_montecarlo",
    "sample_record",
    "stack_scenarios",
    "summarize",
    "summary_markdown",
    "write_summary",
]

log = logging.getLogger(__name__)

#: Metrics drawn as histograms and box plots (those a run has).
MAIN_METRICS = (
    "ee_rms_error",
    "ee_rms_error_2nd_half",
    "ee_final_error",
    "ee_max_error",
    "rms_position_error",
    "max_position_error",
    "final_position_error",
    "late_position_error",
    "settling_time",
    "peak_torque",
    "peak_wheel_torque",
    "peak_joint_torque",
)
#: Units of the metrics, for axis labels.
UNITS = {
    "settling_time": "s",
    "peak_torque": "N m",
    "rms_torque": "N m",
    "peak_wheel_torque": "N m",
    "peak_joint_torque": "N m",
}
#: Tables of a mobile manipulator's Monte Carlo file that describe the run's law, not the
#: scenario: ``[robust]`` (the whole-body laws' gains and declared bounds).
MANIPULATOR_RUN_TABLES = ("robust",)
PERCENTILES = (5, 25, 50, 75, 95)
STATUSES = ("ok", "not_settled", "diverged", "failed")
_MC_KEYS = ("tolerance", "settle_by", "diverge_above", "block", "worst", "controller")


class MonteCarloError(ValueError):
    """A Monte Carlo run cannot start or resume (one line naming the file, value and rule)."""


class MonteCarloRunError(RuntimeError):
    """A task failed on a worker for a reason other than the simulation (the run can resume)."""


# ---------------------------------------------------------------------- the plan
@dataclass(frozen=True)
class MonteCarloSettings:
    """The ``[montecarlo]`` table: failure bounds and batching.

    Parameters
    ----------
    tolerance : float
        Position error (m) a settled sample stays within from ``settle_by`` on, > 0.
    settle_by : float
        Time (s), in [0, t_final].
    diverge_above : float
        Position error (m) beyond which a sample counts as diverged, > ``tolerance``.
    block : int
        Samples per batched run, >= 1.
    worst : int
        Worst samples listed per metric, >= 0.
    """

    tolerance: float = 0.05
    settle_by: float = 0.0
    diverge_above: float = 100.0
    block: int = 64
    worst: int = 5


@dataclass(frozen=True, eq=False)
class MonteCarloPlan:
    """Everything a run needs, validated: the scenario, its uncertainty, n, seed, settings."""

    source: str
    text: bytes
    raw: dict[str, Any]
    nominal: Scenario
    uncertain: tuple[Uncertain, ...]
    settings: MonteCarloSettings
    n: int
    seed: int
    #: A name of :data:`nonholo.compare.CONTROLLERS` every sample runs under (None: the
    #: scenario's own controller).
    controller: str | None = None

    @property
    def digest(self) -> str:
        """SHA-256 of the scenario file's bytes."""
        return hashlib.sha256(self.text).hexdigest()


def _settings(
    raw: dict[str, Any], nominal: Scenario, source: str, block: int | None
) -> MonteCarloSettings:
    r = TableReader(source, "montecarlo", raw.get("montecarlo", {}), _MC_KEYS)
    t_final = float(nominal.sim["t_final"])
    tol = r.number("tolerance", 0.05)
    settle_by = r.number("settle_by", t_final / 2)
    above = r.number("diverge_above", 100.0)
    blk = r.integer("block", 64) if block is None else block
    worst = r.integer("worst", 5)
    if not tol > 0:
        r.fail(f"[montecarlo] tolerance = {show(tol)}: must be > 0")
    if not 0 <= settle_by <= t_final:
        r.fail(f"[montecarlo] settle_by = {show(settle_by)}: must be in [0, t_final = {show(t_final)}]")
    if not above > tol:
        r.fail(f"[montecarlo] diverge_above = {show(above)}: must be > tolerance = {show(tol)}")
    if isinstance(blk, bool) or not isinstance(blk, int) or blk < 1:
        what = "--block" if block is not None else "[montecarlo] block"
        r.fail(f"{what} = {show(blk)}: must be a whole number >= 1")
    if worst < 0:
        r.fail(f"[montecarlo] worst = {show(worst)}: must be >= 0")
    return MonteCarloSettings(tol, settle_by, above, blk, worst)


def _with_controller(sc: Scenario, name: str) -> Scenario:
    """``sc`` under controller ``name`` of :data:`nonholo.compare.CONTROLLERS`, as compare runs it.

    Raises
    ------
    ScenarioError
        From the ``[compare.<name>]`` table.
    ValueError
        If the controller does not fit the scenario.
    """
    from nonholo.compare import CONTROLLERS
    from nonholo.models.platform import Platform

    plant, controller = CONTROLLERS[name](sc)
    run = dataclasses.replace(sc, plant=plant, controller=controller)
    return run if isinstance(plant, Platform) else dataclasses.replace(run, V0=None)


def _file_controller(raw: dict[str, Any], source: str) -> str | None:
    """``[montecarlo] controller``: the file's default for ``--controller`` (None: none)."""
    table = raw.get("montecarlo", {})
    value = table.get("controller") if isinstance(table, dict) else None
    if value is not None and not isinstance(value, str):
        raise ScenarioError(f"{source}: [montecarlo] controller = {show(value)}: must be a name")
    return value


def _with_law(sc: Scenario, raw: dict[str, Any], source: str, name: str) -> Scenario:
    """The manipulator scenario ``sc`` under the whole-body law ``name`` of the ``[robust]`` table.

    The law holds the controller's model of ``sc`` (the file's nominal values: a payload with
    ``known = false`` left out) and steers the platform with the file's velocity-gain law;
    every sample then runs under this same law, so whatever a sample draws for the plant is
    unknown to it.

    Raises
    ------
    MonteCarloError
        For a name that is not a law of :data:`nonholo.manipulator.robust.ROBUST_LAWS`, or a
        ``[controller]`` without the velocity-gain law.
    """
    from nonholo.manipulator.robust import ROBUST_LAWS

    if name not in ROBUST_LAWS:
        raise MonteCarloError(
            f"--controller {show(name)}: not a whole-body law of a manipulator scenario "
            f"(known: {', '.join(ROBUST_LAWS)})"
        )
    kinematic = getattr(sc.controller, "kinematic", None)
    if kinematic is None:
        raise MonteCarloError(
            f"--controller {name}: {source}: [controller] type must be 'decentralized' (its "
            "velocity-gain law steers the platform)"
        )
    law = robust_laws(source, sc.controller.model, kinematic, raw.get("robust", {}))[name]
    return dataclasses.replace(sc, controller=law)


def plan_from_text(
    text: bytes,
    source: str,
    n: int,
    seed: int,
    block: int | None = None,
    controller: str | None = None,
) -> MonteCarloPlan:
    """Validate a Monte Carlo scenario file's content and the run's size and seed.

    Parameters
    ----------
    text : bytes
        The scenario file (TOML).
    source : str
        Its name, for messages.
    n : int
        Number of samples, >= 1.
    seed : int
        Root seed, >= 0.
    block : int, optional
        Overrides ``[montecarlo] block``.
    controller : str, optional
        Run every sample under this controller of :data:`nonholo.compare.CONTROLLERS`
        (settings from the file's ``[compare.<controller>]`` table) instead of the
        scenario's own.

    Raises
    ------
    ScenarioError
        For a problem in the file (one line naming the table, key, value and rule).
    MonteCarloError
        For a bad ``n`` or ``seed``, an unknown controller or one that does not fit the
        scenario.
    """
    for name, v, lo in (("n", n, 1), ("seed", seed, 0)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
            raise MonteCarloError(f"{name} = {show(v)}: must be a whole number >= {lo}")
    try:
        raw = tomllib.loads(text.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    if "uncertainty" not in raw:
        raise ScenarioError(
            f"{source}: [uncertainty] table is required for a Monte Carlo run "
            "(see docs/montecarlo.md)"
        )
    arm = "arm" in raw  # a mobile manipulator: its [robust] table describes the laws
    skip = RUN_TABLES + (MANIPULATOR_RUN_TABLES if arm else ())
    nominal = parse_scenario({k: v for k, v in raw.items() if k not in skip}, source)
    if np.ndim(nominal.q0) != 1:
        raise ScenarioError(
            f"{source}: [initial] q holds a list of poses: a Monte Carlo sample is one robot "
            "(give one pose and spread it with [uncertainty] 'initial.q[i]' entries)"
        )
    uncertain = parse_uncertainty(raw["uncertainty"], raw, source)
    if arm:
        bad = [u.path for u in uncertain if u.steps[0] in MANIPULATOR_RUN_TABLES]
        if bad:
            raise ScenarioError(
                f"{source}: [uncertainty] {show(bad[0])}: [robust] declares the law's bounds "
                "and gains; only the plant's values can be uncertain"
            )
    settings = _settings(raw, nominal, source, block)
    if controller is None:
        controller = _file_controller(raw, source)
    if controller is not None and arm:
        nominal = _with_law(nominal, raw, source, controller)
    elif controller is not None:
        from nonholo.compare import CONTROLLERS

        if controller not in CONTROLLERS:
            raise MonteCarloError(
                f"--controller {show(controller)}: unknown controller (known: {', '.join(CONTROLLERS)})"
            )
        try:
            nominal = _with_controller(nominal, controller)
        except ScenarioError:
            raise
        except (ValueError, ImportError) as exc:
            raise MonteCarloError(f"--controller {controller}: {exc}") from None
    return MonteCarloPlan(
        source, text, raw, nominal, uncertain, settings, int(n), int(seed), controller
    )


def load_plan(
    path: str | os.PathLike[str],
    n: int,
    seed: int,
    block: int | None = None,
    controller: str | None = None,
) -> MonteCarloPlan:
    """Read a scenario file and validate it as :func:`plan_from_text` does."""
    path = Path(path)
    try:
        text = path.read_bytes()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror or exc}") from None
    return plan_from_text(text, str(path), n, seed, block, controller)


@dataclass(frozen=True, eq=False)
class Sample:
    """One drawn sample: its index, seed sequence, drawn values and built scenario."""

    index: int
    seed: dict[str, Any]
    values: dict[str, float | int]
    scenario: Scenario


def build_samples(plan: MonteCarloPlan, indices: Iterable[int]) -> list[Sample]:
    """Draw and build the samples ``indices`` (each one validated by ``parse_scenario``).

    Raises
    ------
    MonteCarloError
        ``sample k (path = value, ...): <the scenario rule it breaks>``.
    """
    out = []
    for k in indices:
        seq = sample_sequence(plan.seed, k)
        raw, values = sample_raw(plan.raw, plan.uncertain, seq)
        drawn = ", ".join(f"{p} = {show(v)}" for p, v in values.items())
        arm = "arm" in raw
        if arm:
            raw = {k: v for k, v in raw.items() if k not in MANIPULATOR_RUN_TABLES}
        try:
            sc = parse_scenario(raw, plan.source)
            if plan.controller is not None and arm:  # the plan's law, of the nominal model
                sc = dataclasses.replace(sc, controller=plan.nominal.controller)
            elif plan.controller is not None:
                sc = _with_controller(sc, plan.controller)
        except ScenarioError as exc:
            # an unbounded normal is the usual culprit; a bounded draw needs a narrower range
            hint = (
                "bound a normal key with dist = 'truncnorm'"
                if any(u.dist == "normal" for u in plan.uncertain)
                else "narrow the range drawn"
            )
            raise MonteCarloError(f"sample {k} ({drawn}): {exc} ({hint})") from None
        except ValueError as exc:  # the controller does not fit this sample
            raise MonteCarloError(
                f"sample {k} ({drawn}): --controller {plan.controller}: {exc}"
            ) from None
        out.append(
            Sample(k, {"entropy": seq.entropy, "spawn_key": list(seq.spawn_key)}, values, sc)
        )
    return out


# ---------------------------------------------------------------------- stacking
_STACK_TYPES = {"float | np.ndarray": float, "int | np.ndarray": int}


class _NotStackable(Exception):
    pass


def _same(a: Any, b: Any) -> bool:
    if a is b:
        return True
    if type(a) is not type(b):
        return False
    if isinstance(a, float):  # 0.0 and -0.0 are equal but not the same input
        return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)
    if dataclasses.is_dataclass(a):
        return all(_same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, np.ndarray):
        return a.shape == b.shape and a.dtype == b.dtype and bool(np.array_equal(a, b))
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    try:
        return bool(a == b)
    except (TypeError, ValueError):
        return False


def _stack(values: list[Any], annotation: str, where: str) -> Any:
    first = values[0]
    if all(_same(first, v) for v in values[1:]):
        return first
    kind = _STACK_TYPES.get(annotation.replace("numpy.", "np."))
    if kind is float and all(
        isinstance(v, float | int) and not isinstance(v, bool) for v in values
    ):
        return np.array(values, dtype=float)
    if kind is int and all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return np.array(values, dtype=np.int64)
    if (
        dataclasses.is_dataclass(first)
        and not isinstance(first, type)
        and all(type(v) is type(first) for v in values)
    ):
        changes = {}
        for f in dataclasses.fields(first):
            column = [getattr(v, f.name) for v in values]
            stacked = _stack(column, str(f.type), f"{where}.{f.name}")
            if stacked is not column[0]:
                if not f.init:
                    raise _NotStackable(f"{where}.{f.name}")
                changes[f.name] = stacked
        try:
            return dataclasses.replace(first, **changes)
        except (ValueError, TypeError) as exc:
            raise _NotStackable(f"{where}: {exc}") from None
    raise _NotStackable(where)


def per_robot_field(obj: Any, name: str) -> bool:
    """Whether the dataclass ``obj``'s field ``name`` takes one value per robot of a batch.

    The fields :func:`stack_scenarios` stacks: annotated ``float | np.ndarray`` (one float per
    robot), and set by the constructor.
    """
    f = next((f for f in dataclasses.fields(obj) if f.name == name), None)
    return (
        f is not None and f.init and _STACK_TYPES.get(str(f.type).replace("numpy.", "np.")) is float
    )


def stack_scenarios(scenarios: list[Scenario]) -> Scenario | None:
    """Combine single-robot scenarios into one batched scenario, or None if they differ in kind.

    Dataclasses of the same type are combined field by field: equal fields are kept, fields
    annotated ``float | np.ndarray`` (``int | np.ndarray``) that differ become 1-D float
    (int) arrays with one value per scenario, nested dataclasses recurse; anything else that
    differs (a reference, a kind, a solver setting, a vector-valued parameter) makes them not
    stackable. The initial states become arrays of shape (N, 3) and (N, 2), so the result is a
    batch of N robots even when every value is equal.

    Examples
    --------
    >>> from nonholo.scenario import parse_scenario
    >>> a = parse_scenario({"reference": {"type": "circle"}, "platform": {"mass": 9.0}})
    >>> b = parse_scenario({"reference": {"type": "circle"}, "platform": {"mass": 11.0}})
    >>> stack_scenarios([a, b]).plant.params.mass
    array([ 9., 11.])
    >>> c = parse_scenario({"reference": {"type": "line"}})
    >>> stack_scenarios([a, c]) is None
    True
    """
    return _stack_scenarios(scenarios)[0]


def _stack_scenarios(scenarios: list[Scenario]) -> tuple[Scenario | None, str | None]:
    """:func:`stack_scenarios`, and the field that made the scenarios not stackable."""
    if not scenarios:
        raise ValueError("scenarios is empty: stacking needs at least one")
    first = scenarios[0]
    if any(np.ndim(s.q0) != 1 for s in scenarios):
        return None, "initial.q (already a batch)"
    try:
        plant = _stack_plants([s.plant for s in scenarios])
        controller = _stack([s.controller for s in scenarios], "", "controller")
        reference = _stack([s.reference for s in scenarios], "", "reference")
        if any(s.sim.keys() != first.sim.keys() for s in scenarios[1:]):
            raise _NotStackable("sim")
        sim = {}
        for (
            key,
            value,
        ) in first.sim.items():  # a Sensor stacks (per-robot seeds); the rest must agree
            column = [s.sim[key] for s in scenarios]
            if dataclasses.is_dataclass(value) and not isinstance(value, type):
                sim[key] = _stack(column, "", f"simulation.{key}")
            elif all(_same(value, v) for v in column[1:]):
                sim[key] = value
            else:
                raise _NotStackable(f"simulation.{key}")
        if any((s.V0 is None) != (first.V0 is None) for s in scenarios):
            raise _NotStackable("V0")
    except _NotStackable as exc:
        log.debug("scenarios not stackable: %s differs", exc)
        return None, str(exc)
    q0 = np.array([s.q0 for s in scenarios], dtype=float)
    V0 = None if first.V0 is None else np.array([s.V0 for s in scenarios], dtype=float)
    stacked = dataclasses.replace(
        first, plant=plant, controller=controller, reference=reference, q0=q0, V0=V0,
        sim=sim, raw={},
    )  # fmt: skip
    return stacked, None


def _stack_plants(plants: list[Any]) -> Any:
    """The plants as one: field by field, or mobile manipulators as a ManipulatorBatch."""
    from nonholo.manipulator.model import MobileManipulator

    first = plants[0]
    if not isinstance(first, MobileManipulator) or all(_same(first, p) for p in plants[1:]):
        return _stack(plants, "", "plant")
    from nonholo.manipulator.batch import ManipulatorBatch

    try:
        return ManipulatorBatch(plants)
    except ValueError as exc:
        raise _NotStackable(f"plant: {exc}") from None


# ---------------------------------------------------------------------- running tasks
def _robot(res: Any, i: int) -> Any:
    """Robot ``i`` of a batched manipulator result, as its run alone would hold it."""
    plant = res.plant.robots[i] if hasattr(res.plant, "robots") else res.plant
    return dataclasses.replace(
        res, q_full=res.q_full[i], nu=res.nu[i], V_c=res.V_c[i], tau=res.tau[i], z=res.z[i],
        plant=plant,
    )  # fmt: skip


def manipulator_metrics(res: Any, settle_by: float) -> dict[str, float]:
    r"""A mobile manipulator sample's metrics, from one robot's result.

    ``ee_rms_error``, ``ee_rms_error_2nd_half`` (over :math:`t \ge (t_0 + t_f)/2`),
    ``ee_final_error``, ``ee_max_error`` (m) of the end-effector error
    :math:`|p_d - p_E|`; ``late_ee_error``, its largest value from ``settle_by`` on;
    ``peak_wheel_torque``, ``peak_joint_torque`` (N m, commanded) and
    ``rms_position_error`` (m, the platform's distance to its reference cart; NaN without
    one), as :func:`nonholo.compare.law_metrics` defines them.
    """
    t, err, tau = res.t, res.ee_error, res.tau
    half = 0.5 * (t[0] + t[-1])
    e = res.e
    pos = np.hypot(e[:, 0], e[:, 1]) if e is not None else np.full(t.shape, np.nan)
    late = err[t >= settle_by - 1e-9 * float(res.info["dt"])]
    return {
        "ee_rms_error": float(np.sqrt(np.mean(err**2))),
        "ee_rms_error_2nd_half": float(np.sqrt(np.mean(err[t >= half] ** 2))),
        "ee_final_error": float(err[-1]),
        "ee_max_error": float(np.max(err)),
        "late_ee_error": float(np.max(late)),
        "peak_wheel_torque": float(np.max(np.abs(tau[:, :2]))),
        "peak_joint_torque": float(np.max(np.abs(tau[:, 2:]))),
        "rms_position_error": float(np.sqrt(np.mean(pos**2))),
    }


def _manipulator_record(
    res: Any, i: int | None, settings: MonteCarloSettings
) -> tuple[str, dict[str, Any]]:
    """Status and metrics of robot ``i`` of a manipulator run: the failure bounds apply to
    the end-effector error (the task), not to the platform's."""
    metrics = manipulator_metrics(res if i is None else _robot(res, i), settings.settle_by)
    finite = [v for k, v in metrics.items() if k != "rms_position_error" or res.e is not None]
    if any(math.isnan(v) for v in finite) or not metrics["ee_max_error"] <= settings.diverge_above:
        status = "diverged"
    elif metrics["late_ee_error"] > settings.tolerance:
        status = "not_settled"
    else:
        status = "ok"
    return status, metrics


def _platform_records(
    t: np.ndarray, e: np.ndarray, metrics: dict[str, Any], dt: float, settings: MonteCarloSettings
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Status and metrics of one platform run (``e`` (T, 3)) or of a batch's (``e`` (N, T, 3)).

    Elementwise over robots: robot i's values are those of its own rows, as its run alone
    gives them.
    """
    pos = np.hypot(e[..., 0], e[..., 1])
    late = np.max(pos[..., t >= settings.settle_by - 1e-9 * dt], axis=-1)
    out = {k: np.asarray(v, dtype=float) for k, v in metrics.items()}
    out["late_position_error"] = late
    nan = np.any([np.isnan(v) for v in out.values()], axis=0)
    diverged = nan | ~(out["max_position_error"] <= settings.diverge_above)
    status = np.where(
        diverged, "diverged", np.where(late > settings.tolerance, "not_settled", "ok")
    )
    return status, out


def _record(
    res: SimResult | None, i: int | None, settings: MonteCarloSettings
) -> tuple[str, dict[str, Any]]:
    """Status and metrics of robot ``i`` of ``res`` (``i = None``: a single run)."""
    assert res is not None
    if res.has_arm:
        return _manipulator_record(res, i, settings)
    metrics = {k: (v if i is None else v[i]) for k, v in res.metrics.items()}
    e = res.e if i is None else res.e[i]
    status, out = _platform_records(res.t, e, metrics, float(res.info["dt"]), settings)
    return str(status), {k: float(v) for k, v in out.items()}


def batch_records(
    res: SimResult, settings: MonteCarloSettings
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """:func:`sample_record` of every robot of a batched run at once.

    Returns
    -------
    (ndarray of str, dict of ndarray)
        The statuses, shape (N,), and each metric's values, shape (N,): robot i's are
        ``sample_record(res, i, settings)``'s (the same operations on its rows; a mobile
        manipulator's run is taken robot by robot).
    """
    if res.has_arm:
        rows = [_manipulator_record(res, i, settings) for i in range(res.info["n_robots"])]
        keys = rows[0][1].keys()
        return np.array([r[0] for r in rows]), {
            k: np.array([r[1][k] for r in rows], dtype=float) for k in keys
        }
    return _platform_records(res.t, res.e, res.metrics, float(res.info["dt"]), settings)


def sample_record(
    res: SimResult, i: int | None, settings: MonteCarloSettings
) -> tuple[str, dict[str, float]]:
    """Status (``ok``, ``not_settled``, ``diverged``) and metrics of robot ``i`` of a run.

    What a Monte Carlo sample's record holds (``i = None``: a single run); for every robot
    of a batch at once, :func:`batch_records`.
    """
    return _record(res, i, settings)


def _run_single(
    scenario: Scenario, settings: MonteCarloSettings
) -> tuple[dict[str, Any], SimResult | None]:
    try:
        res = scenario.run()
    except SimulationError as exc:
        return {"status": "diverged", "message": str(exc), "metrics": None}, None
    except ValueError as exc:
        return {"status": "failed", "message": str(exc), "metrics": None}, None
    status, metrics = _record(res, None, settings)
    return {"status": status, "message": None, "metrics": _jsonable(metrics)}, res


def run_task(task: tuple[str, list[int], Scenario, MonteCarloSettings]) -> dict[str, Any]:
    """Run one task: ``("batch", indices, stacked scenario, settings)`` or ``("single", [k], ...)``.

    Returns ``{"records": {index: partial record}}``, or ``{"retry": indices}`` when a batch
    failed (a sample left the finite numbers): those samples are then run one by one.
    Module-level, so that process pools and Dask workers can import it.
    """
    mode, indices, scenario, settings = task
    if mode == "single":
        rec, _ = _run_single(scenario, settings)
        return {"records": {indices[0]: {**rec, "mode": "single"}}}
    try:
        res = scenario.run()
    except (SimulationError, ValueError) as exc:
        log.info(
            "batch of samples %d..%d failed (%s); running them one by one",
            indices[0],
            indices[-1],
            exc,
        )
        return {"retry": list(indices)}
    status, metrics = batch_records(res, settings)
    out = {}
    for i, k in enumerate(indices):
        robot = {name: float(v[i]) for name, v in metrics.items()}
        out[k] = {
            "status": str(status[i]), "message": None, "metrics": _jsonable(robot),
            "mode": "batch",
        }  # fmt: skip
    return {"records": out}


def _batching_agrees(samples: list[Sample]) -> bool:
    """Whether the first two samples run in a batch equal their single runs bit for bit."""
    pair = samples[:2]
    stacked = stack_scenarios([s.scenario for s in pair])
    if stacked is None or len(pair) < 2:
        return True
    try:
        batch = stacked.run()
        singles = [s.scenario.run() for s in pair]
    except (SimulationError, ValueError):
        return True  # nothing to compare: such blocks fall back to single runs anyway
    for i, single in enumerate(singles):
        for name in ("q", "V", "V_c", "tau", "z"):
            a, b = getattr(single, name), getattr(batch, name)
            if (a is None) != (b is None) or (a is not None and not np.array_equal(a, b[i])):
                log.warning(
                    "a batched run differs from the single runs in %s: running every sample alone",
                    name,
                )
                return False
    return True


def _tasks(
    samples: list[Sample], block: int, batching: bool
) -> list[tuple[str, list[int], Scenario]]:
    # block j holds samples j*block ... (j+1)*block - 1 (those still to run): the composition
    # depends on the indices only, not on which samples an interrupted run left
    groups: dict[int, list[Sample]] = {}
    for s in samples:
        groups.setdefault(s.index // block, []).append(s)
    tasks: list[tuple[str, list[int], Scenario]] = []
    reported = False
    for chunk in groups.values():
        stacked, why = _stack_scenarios([s.scenario for s in chunk]) if batching else (None, None)
        if stacked is None and why is not None and len(chunk) > 1 and not reported:
            log.warning(
                "the samples differ in %s, which cannot be stacked into one batch: "
                "running them one by one (slower; the results are the same)",
                why,
            )
            reported = True
        if stacked is not None:
            tasks.append(("batch", [s.index for s in chunk], stacked))
        else:
            tasks += [("single", [s.index], s.scenario) for s in chunk]
    return tasks


# ---------------------------------------------------------------------- executors
class _Serial:
    """Runs each task as it is submitted, in this process."""

    slots = 1

    def submit(self, fn: Callable[[Any], Any], arg: Any) -> cf.Future[Any]:
        fut: cf.Future[Any] = cf.Future()
        try:
            fut.set_result(fn(arg))
        except BaseException as exc:
            fut.set_exception(exc)
        return fut

    @staticmethod
    def wait_first(futures: set[Any]) -> set[Any]:
        return {f for f in futures if f.done()} or set(futures)

    def close(self) -> None:
        pass


class _Pool:
    def __init__(self, workers: int) -> None:
        # spawn: numba's threads may be running in this process, and fork does not copy them
        # quiet workers: the parent's bar shows the progress (a worker's notices would break it)
        self.pool = cf.ProcessPoolExecutor(
            workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=set_quiet,
            initargs=(True,),
        )
        self.slots = 2 * workers

    def submit(self, fn: Callable[[Any], Any], arg: Any) -> Any:
        return self.pool.submit(fn, arg)

    @staticmethod
    def wait_first(futures: set[Any]) -> set[Any]:
        return cf.wait(futures, return_when=cf.FIRST_COMPLETED).done

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


def _check_scheduler_address(address: str) -> None:
    """Refuse a malformed address before ``distributed.Client`` (which, failing on one,
    hangs for a minute in its finaliser)."""
    from distributed.comm import get_address_host_port, parse_address

    try:
        if parse_address(address)[0] != "inproc":
            get_address_host_port(address)
    except ValueError as exc:
        raise MonteCarloError(
            f"--dask {address}: not a scheduler address ({exc}); give tcp://host:port"
        ) from None


def _check_scheduler_file(path: Path) -> None:
    """Refuse a file that is not a Dask scheduler file (JSON naming the scheduler's address).

    ``distributed.Client`` would poll such a file until its timeout and fail with a bare
    ``AssertionError``.
    """
    try:
        info = json.loads(path.read_text())
    except (OSError, ValueError):
        info = None
    if not (isinstance(info, dict) and isinstance(info.get("address"), str)):
        raise MonteCarloError(
            f"--dask {path}: not a Dask scheduler file (JSON with the scheduler's "
            '"address", as dask scheduler --scheduler-file writes)'
        )


class _Dask:
    def __init__(self, address: str) -> None:
        try:
            import distributed
        except ImportError:
            raise MonteCarloError(
                "--dask needs dask.distributed: pip install 'nonholo[dask]' (from a checkout: "
                "pip install '.[dask]')"
            ) from None
        if "://" in address:
            _check_scheduler_address(address)
            kwargs: dict[str, Any] = {"address": address}
        elif Path(address).is_file():
            _check_scheduler_file(Path(address))
            kwargs = {"scheduler_file": address}
        else:
            raise MonteCarloError(
                f"--dask {address}: neither a scheduler address (tcp://host:port) nor an "
                "existing scheduler file"
            )
        try:
            self.client = distributed.Client(**kwargs, set_as_default=False, timeout=30)
        except (OSError, ValueError) as exc:  # unreachable, timed out, or a malformed address
            raise MonteCarloError(f"--dask {address}: cannot connect: {exc}") from None
        self.completed = distributed.as_completed(loop=self.client.loop)
        self.slots = 2 * max(1, sum(self.client.nthreads().values()))

    def submit(self, fn: Callable[[Any], Any], arg: Any) -> Any:
        fut = self.client.submit(fn, arg, pure=False)
        self.completed.add(fut)
        return fut

    def wait_first(self, futures: set[Any]) -> set[Any]:
        return {next(self.completed)}

    def close(self) -> None:
        self.client.close()


# ---------------------------------------------------------------------- files
def read_samples(path: str | os.PathLike[str]) -> tuple[list[dict[str, Any]], int]:
    """The complete records of a ``samples.jsonl`` and the byte length they occupy.

    A last line without its newline (the run was killed while writing it) is dropped. A
    sample recorded twice with identical records is kept once.

    Raises
    ------
    MonteCarloError
        If a complete line is not a JSON record with an index, or a sample appears twice with
        records that differ.
    """
    path = Path(path)
    if not path.exists():
        return [], 0
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    records: list[dict[str, Any]] = []
    seen: dict[Any, tuple[int, dict[str, Any]]] = {}
    for no, line in enumerate(data[:end].splitlines(), 1):
        try:
            rec = json.loads(line)
            k = rec["index"]
            hash(k)
        except (ValueError, KeyError, TypeError):
            raise MonteCarloError(f"{path}: line {no} is not a sample record") from None
        if k in seen:
            first, kept = seen[k]
            if rec != kept:
                raise MonteCarloError(
                    f"{path}: sample {k} appears twice with different records (lines {first} "
                    f"and {no}); keep the right one (nonholo replay {path.parent} --sample {k} "
                    "reruns it) and delete the other"
                )
            log.info("%s: line %d repeats sample %d identically: kept once", path, no, k)
            continue
        seen[k] = (no, rec)
        records.append(rec)
    if end < len(data):
        log.info("%s: dropped a partial last line (%d bytes)", path, len(data) - end)
    return records, end


def _run_info(plan: MonteCarloPlan) -> dict[str, Any]:
    from nonholo import __version__

    return {
        "scenario": plan.source,
        "scenario_sha256": plan.digest,
        "n": plan.n,
        "seed": plan.seed,
        "controller": plan.controller,
        "settings": dataclasses.asdict(plan.settings),
        "uncertain": {u.path: u.describe() for u in plan.uncertain},
        "nonholo": __version__,
    }


_RUN_KEYS = ("scenario", "scenario_sha256", "n", "seed", "settings")


def _read_run_info(directory: Path) -> dict[str, Any] | None:
    """``run.json`` of a run directory, or None if it is missing, unreadable or incomplete."""
    try:
        info = json.loads((directory / "run.json").read_text())
    except (OSError, ValueError):
        return None
    if not (
        isinstance(info, dict)
        and all(k in info for k in _RUN_KEYS)
        and isinstance(info["settings"], dict)
        and "block" in info["settings"]
    ):
        return None
    return info


def _check_resume(plan: MonteCarloPlan, out: Path) -> None:
    stored = _read_run_info(out)
    if stored is None:
        raise MonteCarloError(
            f"--resume: {out}/run.json is missing, unreadable or incomplete: not a run directory"
        )
    for key, mine, label in (
        ("scenario_sha256", plan.digest, f"the scenario ({plan.source})"),
        ("n", plan.n, "--n"),
        ("seed", plan.seed, "--seed"),
        ("controller", plan.controller, "--controller"),
    ):
        if stored.get(key) != mine:
            raise MonteCarloError(
                f"--resume: {label} differs from the stored run in {out} "
                f"({key} = {show(stored.get(key))} there, {show(mine)} now)"
            )


# ---------------------------------------------------------------------- the run
def run_montecarlo(
    plan: MonteCarloPlan,
    out: str | os.PathLike[str],
    *,
    resume: bool = False,
    overwrite: bool = False,
    command: str | None = None,
    workers: int | None = None,
    dask: str | None = None,
    progress: Callable[[int], None] | None = None,
    make_progress: Callable[[int], Callable[[int], None]] | None = None,
    figures: bool = True,
) -> dict[str, Any]:
    """Run (or complete) a Monte Carlo run and write its files and summary.

    Parameters
    ----------
    plan : MonteCarloPlan
        From :func:`load_plan`.
    out : path
        Run directory. Without ``resume`` it must not exist or be empty (or, with
        ``overwrite``, hold a nonholo run, which is removed first). The run holds an exclusive
        lock on it throughout (:func:`nonholo.rundir.locked`).
    resume : bool
        Complete the run in ``out``: only samples missing from ``samples.jsonl`` run.
    overwrite : bool
        Replace the nonholo run in ``out`` (not with ``resume``).
    command : str, optional
        The command line, for the manifest and the lock's holder (default: this process's).
    workers : int, optional
        Local processes (default: all cores); 1 runs in this process.
    dask : str, optional
        A Dask scheduler address (``tcp://host:port``) or scheduler file: run the tasks there.
    progress : callable, optional
        Called with the number of samples done in this session.
    make_progress : callable, optional
        Called with the number of samples to run; returns the ``progress`` callable.
    figures : bool
        Draw the histograms and box plots (the slowest part of a small run).

    Returns
    -------
    dict
        The summary (:func:`summarize`).

    Raises
    ------
    MonteCarloError
        If ``resume`` finds a different run; if a sample breaks a scenario rule (before
        anything runs).
    nonholo.rundir.RunDirError
        If another run holds ``out`` (naming it: pid, host, start time, command), or ``out``
        holds another run (without ``overwrite``) or files that are not a nonholo run's.

    Examples
    --------
    >>> import tempfile
    >>> text = b'''
    ... [reference]
    ... type = "circle"
    ... [platform]
    ... mass = 10.0
    ... [simulation]
    ... t_final = 1.0
    ... dt = 0.05
    ... [uncertainty]
    ... "platform.mass" = { dist = "uniform", low = -0.3, high = 0.3, scale = "relative" }
    ... '''
    >>> plan = plan_from_text(text, "mc.toml", n=4, seed=0)
    >>> summary = run_montecarlo(plan, tempfile.mkdtemp() + "/run", workers=1)
    >>> summary["n"]
    4
    """
    out = Path(out)
    if workers is not None and (isinstance(workers, bool) or workers < 1):
        raise MonteCarloError(f"workers = {show(workers)}: must be a whole number >= 1")
    if resume and overwrite:
        raise MonteCarloError(
            "--resume and --overwrite: give one (complete the run, or replace it)"
        )
    with rundir.locked(out, command=command) as state:  # a second run is refused at once
        return _run_locked(
            plan, out, state, resume, overwrite, command, workers, dask, progress,
            make_progress, figures,
        )  # fmt: skip


#: The files of a Monte Carlo run directory (those it has), listed in its manifest.
RUN_FILES = (
    "run.json",
    "scenario.toml",
    "samples.jsonl",
    "summary.json",
    "SUMMARY.md",
    "histograms.png",
    "boxplots.png",
)


def _run_locked(
    plan: MonteCarloPlan,
    out: Path,
    state: rundir.DirState,
    resume: bool,
    overwrite: bool,
    command: str | None,
    workers: int | None,
    dask: str | None,
    progress: Callable[[int], None] | None,
    make_progress: Callable[[int], Callable[[int], None]] | None,
    figures: bool,
) -> dict[str, Any]:
    """:func:`run_montecarlo` with the lock on ``out`` held; ``state``: what ``out`` holds."""
    if resume:
        _check_resume(plan, out)
        done, valid = read_samples(out / "samples.jsonl")
        bad = [
            r["index"]
            for r in done
            if not (isinstance(r["index"], int) and 0 <= r["index"] < plan.n)
        ]
        if bad:
            raise MonteCarloError(
                f"{out}/samples.jsonl: sample index {show(bad[0])} is not in [0, {plan.n})"
            )
    else:
        refusal = rundir.refusal_for(out, state, overwrite, " (or --resume to complete it)")
        if refusal is not None:
            raise refusal
        done, valid = [], 0
    have = {r["index"] for r in done}
    missing = [k for k in range(plan.n) if k not in have]
    samples = build_samples(plan, missing)  # every sample validated before anything runs
    by_index = {s.index: s for s in samples}

    executor: _Serial | _Pool | _Dask | None = None
    if missing:  # connect (or refuse the address) before anything is written
        if dask is not None:
            executor = _Dask(dask)
        else:
            n_workers = workers or os.cpu_count() or 1
            executor = _Serial() if n_workers == 1 else _Pool(n_workers)
    jsonl = out / "samples.jsonl"
    manifest = {"kind": "montecarlo", "command": command, "scenario": plan.source}
    try:
        if not resume:
            if state.kind == "run":
                rundir.clear_run(out)  # --overwrite: the old run's files, its manifest last
            # first: from here on the directory is recognisably a (still incomplete) run
            rundir.write_manifest(out, **manifest, files=RUN_FILES[:3], complete=False)
            atomic_write_bytes(out / "scenario.toml", plan.text)
            atomic_write_text(
                out / "run.json", json.dumps(_jsonable(_run_info(plan)), indent=2) + "\n"
            )
        if jsonl.exists() and jsonl.stat().st_size != valid:
            with open(jsonl, "r+b") as fh:  # drop the partial line of a killed write
                fh.truncate(valid)
        if progress is None and make_progress is not None:
            progress = make_progress(len(missing))
        if executor is not None:
            batching = _batching_agrees(samples)
            tasks = _tasks(samples, plan.settings.block, batching)
            _execute(executor, tasks, plan, by_index, jsonl, progress)
    finally:
        if executor is not None:
            executor.close()
    records, _ = read_samples(jsonl)
    _sort_samples(jsonl)
    summary = summarize(records, plan, out)
    write_summary(out, summary, records, figures)
    started = (rundir.read_manifest(out) or {}).get("started")
    files = [f for f in RUN_FILES if (out / f).exists()]
    rundir.write_manifest(out, **manifest, files=files, complete=True, started=started)
    return summary


def _execute(
    executor: Any,
    tasks: list[tuple[str, list[int], Scenario]],
    plan: MonteCarloPlan,
    by_index: dict[int, Sample],
    jsonl: Path,
    progress: Callable[[int], None] | None,
) -> None:
    """Submit tasks; append each finished task's samples at once (fsynced), in completion order.

    What a kill can lose is the samples of the tasks still running: at most
    ``executor.slots * block`` (or one task, if larger). :func:`_sort_samples` puts the file
    in index order when the run completes.
    """
    n_done = 0
    queue = list(reversed(tasks))
    in_flight: dict[Any, list[int]] = {}
    cap = executor.slots * plan.settings.block
    with open(jsonl, "ab") as fh:
        while queue or in_flight:
            held = sum(map(len, in_flight.values()))
            while queue and (not in_flight or held + len(queue[-1][1]) <= cap):
                mode, idx, sc = queue.pop()
                in_flight[executor.submit(run_task, (mode, idx, sc, plan.settings))] = idx
                held += len(idx)
            for fut in executor.wait_first(set(in_flight)):
                idx = in_flight.pop(fut)
                try:
                    result = fut.result()
                except Exception as exc:  # a worker died or cannot import nonholo
                    raise MonteCarloRunError(
                        f"the task for samples {idx[0]}..{idx[-1]} failed "
                        f"({type(exc).__name__}: {exc}); {n_done} samples were written, "
                        "complete the run with --resume"
                    ) from exc
                if "retry" in result:
                    queue += [
                        ("single", [k], by_index[k].scenario) for k in reversed(result["retry"])
                    ]
                    continue
                lines = []
                for k, rec in sorted(result["records"].items()):
                    s = by_index[k]
                    full = {"index": k, "seed": s.seed, "values": s.values, **rec}
                    lines.append(json.dumps(_jsonable(full)) + "\n")
                fh.write("".join(lines).encode("utf-8"))
                fh.flush()
                os.fsync(fh.fileno())
                n_done += len(lines)
                if progress is not None:
                    progress(n_done)


def _sort_samples(jsonl: Path) -> None:
    """Rewrite a complete ``samples.jsonl`` in index order, each sample once (atomically; a
    no-op if it is).

    The lines are moved, not re-encoded, so each record keeps the bytes it was written with;
    of identical duplicates (:func:`read_samples` refuses differing ones) the first is kept.
    """
    if not jsonl.exists():
        return
    lines = jsonl.read_bytes().splitlines(keepends=True)
    first: dict[int, int] = {}
    for i, line in enumerate(lines):
        first.setdefault(json.loads(line)["index"], i)
    order = [first[k] for k in sorted(first)]
    if order != list(range(len(lines))):
        atomic_write_bytes(jsonl, b"".join(lines[i] for i in order))


# ---------------------------------------------------------------------- summary
def _percentiles(values: np.ndarray) -> dict[str, float]:
    # numpy interpolates between the two neighbouring order statistics; where both are inf
    # (settling times never reached) that is inf - inf = nan, and the percentile is inf
    with np.errstate(invalid="ignore"):
        pct = np.percentile(values, PERCENTILES)
    out = {
        f"p{p}": float(np.inf if np.isnan(v) else v) for p, v in zip(PERCENTILES, pct, strict=True)
    }
    out["max"] = float(np.max(values))
    return out


def summarize(
    records: list[dict[str, Any]], plan: MonteCarloPlan, directory: str | os.PathLike[str] = "DIR"
) -> dict[str, Any]:
    """Percentiles of every metric, failure counts and rate, the worst samples by metric.

    Metrics of samples that have them (all but diverged-by-error and failed ones) enter the
    percentiles; a missing settling time (``null``: not settled by the end) counts as ``inf``.
    """
    records = sorted(records, key=lambda r: r["index"])
    s = plan.settings
    counts = {k: sum(r["status"] == k for r in records) for k in STATUSES}
    n = len(records)
    with_metrics = [r for r in records if r.get("metrics")]
    names = list(dict.fromkeys(k for r in with_metrics for k in r["metrics"]))
    table: dict[str, np.ndarray] = {
        m: np.array(
            [math.inf if r["metrics"].get(m) is None else r["metrics"][m] for r in with_metrics]
        )
        for m in names
    }
    worst: dict[str, list[dict[str, Any]]] = {}
    for m, vals in table.items():
        top = np.argsort(-vals, kind="stable")[: s.worst]
        worst[m] = [
            {
                "index": with_metrics[i]["index"],
                "value": float(vals[i]),
                "status": with_metrics[i]["status"],
                "values": with_metrics[i]["values"],
                "replay": f"nonholo replay {directory} --sample {with_metrics[i]['index']}",
            }
            for i in top
        ]
    failures = counts["diverged"] + counts["not_settled"] + counts["failed"]
    error = "end-effector error" if "arm" in plan.raw else "position error"
    return {
        "scenario": plan.source,
        "n": n,
        "seed": plan.seed,
        "uncertain": {u.path: u.describe() for u in plan.uncertain},
        "counts": counts,
        "failure_rate": failures / n if n else math.nan,
        "failure_definition": (
            f"diverged: the simulation became non-finite or the {error} exceeded "
            f"{s.diverge_above:g} m; not settled: the {error} exceeded {s.tolerance:g} m "
            f"at some output time t >= {s.settle_by:g} s; failed: the sample could not be run"
        ),
        "percentiles": {m: _percentiles(v) for m, v in table.items() if v.size},
        "worst": worst,
    }


def _figures(records: list[dict[str, Any]]) -> dict[str, bytes]:
    from nonholo.viz.plots import figure_png
    from nonholo.viz.style import new_figure

    with_metrics = [r for r in records if r.get("metrics")]
    names = [m for m in MAIN_METRICS if with_metrics and m in with_metrics[0]["metrics"]]
    if not names:
        return {}
    data = {
        m: np.array([v for r in with_metrics if (v := r["metrics"].get(m)) is not None], float)
        for m in names
    }
    out = {}
    cols = 3
    rows = -(-len(names) // cols)
    fig, axes = new_figure(3.2 * cols, 2.6 * rows, nrows=rows, ncols=cols, squeeze=False)
    for ax, m in zip(axes.ravel(), names, strict=False):
        ax.hist(data[m], bins=min(30, max(5, int(np.sqrt(data[m].size)))), color="#1f77b4")
        ax.set_title(m.replace("_", " "))
        ax.set_xlabel(UNITS.get(m, "m"))
        ax.set_ylabel("samples")
    for ax in axes.ravel()[len(names) :]:
        ax.set_visible(False)
    out["histograms.png"] = figure_png(fig)
    fig, axes = new_figure(3.2 * cols, 2.6 * rows, nrows=rows, ncols=cols, squeeze=False)
    for ax, m in zip(axes.ravel(), names, strict=False):
        if data[m].size:
            ax.boxplot(data[m], whis=(5, 95))
        ax.set_title(m.replace("_", " "))
        ax.set_ylabel(UNITS.get(m, "m"))
        ax.set_xticks([])
    for ax in axes.ravel()[len(names) :]:
        ax.set_visible(False)
    out["boxplots.png"] = figure_png(fig)
    return out


def summary_markdown(summary: dict[str, Any], figures: Iterable[str] = ()) -> str:
    """The summary as a Markdown report."""
    lines = [
        f"# Monte Carlo: {summary['scenario']}",
        "",
        f"{summary['n']} samples, seed {summary['seed']}. Uncertain values:",
        "",
        *[f"- `{p}`: {d}" for p, d in summary["uncertain"].items()],
        "",
        "## Failures",
        "",
        "| status | samples |",
        "|---|---|",
        *[f"| {k} | {v} |" for k, v in summary["counts"].items()],
        "",
        f"Failure rate: **{summary['failure_rate']:.4g}**. {summary['failure_definition']}.",
        "",
        "## Percentiles",
        "",
        "| metric | " + " | ".join(f"p{p}" for p in PERCENTILES) + " | max |",
        "|---|" + "---|" * (len(PERCENTILES) + 1),
    ]
    for m, p in summary["percentiles"].items():
        lines.append(f"| {m} | " + " | ".join(f"{v:.4g}" for v in p.values()) + " |")
    lines += ["", "## Worst samples", ""]
    for m, rows in summary["worst"].items():
        lines.append(f"### {m}")
        lines.append("")
        lines.append("| sample | value | status | drawn values | replay |")
        lines.append("|---|---|---|---|---|")
        for r in rows:
            drawn = ", ".join(f"{k} = {v:.6g}" for k, v in r["values"].items())
            lines.append(
                f"| {r['index']} | {r['value']:.4g} | {r['status']} | {drawn} | `{r['replay']}` |"
            )
        lines.append("")
    lines += [f"![{f}]({f})" for f in figures]
    return "\n".join(lines) + "\n"


def write_summary(
    out: Path, summary: dict[str, Any], records: list[dict[str, Any]], figures: bool = True
) -> None:
    """Write ``summary.json``, ``SUMMARY.md`` (and ``histograms.png``, ``boxplots.png``) atomically."""
    pngs = _figures(records) if figures else {}
    for name, data in pngs.items():
        atomic_write_bytes(out / name, data)
    atomic_write_text(out / "summary.json", json.dumps(_jsonable(summary), indent=2) + "\n")
    atomic_write_text(out / "SUMMARY.md", summary_markdown(summary, pngs))


# ---------------------------------------------------------------------- replay
@dataclass(frozen=True, eq=False)
class Replay:
    """A replayed sample: the stored record, the new one, and the run (None if it failed)."""

    stored: dict[str, Any]
    replayed: dict[str, Any]
    result: SimResult | None

    @property
    def matches(self) -> bool:
        """Status, message, drawn values and every metric identical (``==``, not approx)."""
        keys = ("index", "seed", "values", "status", "message", "metrics")
        return all(self.stored.get(k) == self.replayed.get(k) for k in keys)


def replay(directory: str | os.PathLike[str], index: int) -> Replay:
    """Re-run sample ``index`` of the run in ``directory`` alone, from its stored seed.

    Raises
    ------
    MonteCarloError
        If ``directory`` is not a run directory, its scenario copy was changed, or sample
        ``index`` is not stored there.
    """
    directory = Path(directory)
    info = _read_run_info(directory)
    try:
        text = (directory / "scenario.toml").read_bytes()
    except OSError:
        info = None
    if info is None:
        raise MonteCarloError(
            f"{directory}: not a Monte Carlo run directory (run.json, scenario.toml)"
        )
    if hashlib.sha256(text).hexdigest() != info["scenario_sha256"]:
        raise MonteCarloError(f"{directory}/scenario.toml: changed since the run (hash differs)")
    plan = plan_from_text(
        text,
        info["scenario"],
        info["n"],
        info["seed"],
        info["settings"]["block"],
        info.get("controller"),
    )
    records, _ = read_samples(directory / "samples.jsonl")
    stored = next((r for r in records if r["index"] == index), None)
    if stored is None:
        raise MonteCarloError(
            f"--sample {index}: not in {directory}/samples.jsonl ({len(records)} of {plan.n} samples stored)"
        )
    (sample,) = build_samples(plan, [index])
    rec, res = _run_single(sample.scenario, plan.settings)
    replayed = _jsonable({"index": index, "seed": sample.seed, "values": sample.values, **rec})
    return Replay(stored, replayed, res)
