r"""Robust gain tuning: choose a law's gains to minimise a Monte Carlo objective.

A scenario file with an ``[uncertainty]`` table (:mod:`nonholo.uncertainty`) declares what the
plant may be; :func:`run_tune` searches gains of one controller of
:data:`nonholo.compare.CONTROLLERS` (a torque law of ``scenario.TORQUE_LAWS`` or a velocity law
of ``scenario.KINEMATIC_LAWS``) that minimise a statistic of a metric over draws of it.

Objective
    For gains :math:`x` and the search draws :math:`k = 0 \dots D-1` (sample ``k`` of
    ``nonholo montecarlo --seed S --controller NAME``, the same draws for every candidate:
    common random numbers), the metric :math:`m_k(x)` (``rms_position_error`` by default, any
    of :data:`METRICS`) and

    .. math:: J(x) = \mathrm{stat}_k\, m_k(x) + P \cdot \mathrm{failure\ rate}(x),

    with stat the ``mean``, the ``quantile`` at level :math:`\alpha` or
    :math:`\mathrm{CVaR}_\alpha` (the mean of the worst :math:`1 - \alpha` of the draws,
    Rockafellar & Uryasev 2000, :func:`cvar`); the failure rate is ``nonholo montecarlo``'s
    (not settled or diverged, from the ``[montecarlo]`` bounds) and :math:`P`
    (``failure_penalty``) its weight. A draw that diverged enters the metric as
    :data:`DIVERGED_VALUE`.

Execution
    Every generation's candidates x draws are one population of robots (candidate-major) run
    as one batch by the compiled core. The draws are built and stacked once
    (:func:`nonholo.montecarlo.stack_scenarios` of the draws repeated once per candidate,
    kept per population size: per-robot plant parameters, seeds and initial states); a
    generation only sets its candidates' gains on the stacked law as per-robot arrays (each
    candidate's value repeated over the D draws) and takes every robot's status and metrics
    at once (:func:`nonholo.montecarlo.batch_records`). Batches are split only to bound memory
    (:data:`MAX_BATCH_BYTES`), or per candidate where a gain is not a per-robot field (a
    vector element); a batch that fails (a robot left the finite numbers) is run again by
    bisection down to the robot. Robot (c, k) equals sample k of the tuned scenario run alone,
    bit for bit. The search records every ``output_every``-th step (default 10): the metrics
    are those of the recorded samples, as in ``nonholo montecarlo``. The held-out validation
    records every step.

Optimiser
    :func:`scipy.optimize.differential_evolution` with ``vectorized=True`` (one call per
    generation: the whole population is one batch), ``updating="deferred"``, no polishing,
    seeded; its initial population a seeded Latin hypercube with the shipped gains as its first
    member (so the best found is never worse than them on the search draws). Gains with a
    positive lower bound are searched in :math:`\log_{10}`. DE rather than CMA-ES: it is in
    scipy (no new dependency), takes box bounds as they are, and its deferred generation is
    exactly the one batch the compiled core runs fastest.

Files in the run directory
    ``run.json`` (the settings; written first), ``scenario.toml`` (a copy),
    ``generations.jsonl`` (one line per finished generation: its candidates, scores and
    failure rates; appended and fsynced), then ``summary.json``, ``REPORT.md``,
    ``convergence.png`` and ``tuned.toml`` (the scenario with the tuned gains, which
    ``nonholo simulate`` runs), and ``manifest.json``. A killed run resumes (``resume=True``)
    by replaying the seeded search against the stored generations (the optimiser asks for the
    same candidates, which must match bit for bit) and continues from the last finished one, so
    it reaches the result of an uninterrupted run. The run holds the directory's lock
    (:func:`nonholo.rundir.locked`) throughout.

Held-out validation
    The shipped and the tuned gains run on draws ``D ... D+H-1`` of the same seed, never used
    by the search (:func:`held_out_indices`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
import re
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nonholo import rundir
from nonholo._validation import show
from nonholo.exceptions import ScenarioError, SimulationError
from nonholo.montecarlo import (
    MonteCarloError,
    MonteCarloPlan,
    batch_records,
    build_samples,
    per_robot_field,
    plan_from_text,
    stack_scenarios,
)
from nonholo.results import _jsonable, atomic_write_bytes, atomic_write_text
from nonholo.scenario import KINEMATIC_LAWS, TORQUE_LAWS, Scenario, parse_scenario

__all__ = [
    "DIVERGED_VALUE",
    "METRICS",
    "STATISTICS",
    "Gain",
    "TuneError",
    "TunePlan",
    "cvar",
    "dumps_toml",
    "evaluate",
    "held_out_indices",
    "load_tune",
    "objective",
    "reach_floor",
    "run_tune",
    "search",
    "search_indices",
    "statistic",
    "tune_from_text",
    "tuned_raw",
    "with_gains",
]

log = logging.getLogger(__name__)

#: Metrics an objective can use (``nonholo montecarlo``'s, of the recorded samples). Not
#: ``actuator_energy`` (``nonholo compare``'s): no Monte Carlo record holds it, so it was a
#: constant objective.
METRICS = (
    "rms_position_error",
    "max_position_error",
    "final_position_error",
    "late_position_error",
    "rms_heading_error",
    "peak_torque",
    "rms_torque",
)
STATISTICS = ("mean", "quantile", "cvar")
#: The metric of a draw that diverged (non-finite, or beyond ``diverge_above``).
DIVERGED_VALUE = 1e6
#: Bytes one batch of the search may record (the population is split to stay below).
MAX_BATCH_BYTES = 1 << 30
RUN_FILES = (
    "run.json",
    "scenario.toml",
    "generations.jsonl",
    "summary.json",
    "REPORT.md",
    "convergence.png",
    "tuned.toml",
)
_GAIN = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")


class TuneError(ValueError):
    """A tuning run cannot start or resume (one line naming the option, value and rule)."""


class _Abort(Exception):
    """Carries an error out of the optimiser (which turns a ValueError into its own)."""


# ---------------------------------------------------------------------- the plan
@dataclass(frozen=True)
class Gain:
    """One tuned gain: a ``[controller]`` key (an element of a vector key) and its bounds.

    Parameters
    ----------
    name : str
        As given, ``"k4"`` or ``"adaptation_gains[1]"``.
    key : str
        The ``[controller]`` key.
    index : int or None
        The element of a vector key.
    part : {"kinematic", "torque"}
        Which law of the loop the key belongs to.
    nominal : float
        The shipped value (what ``nonholo compare`` builds).
    low, high : float
        Search bounds, ``low < high``.
    """

    name: str
    key: str
    index: int | None
    part: str
    nominal: float
    low: float
    high: float

    @property
    def log(self) -> bool:
        """Searched in log10 (a positive lower bound)."""
        return self.low > 0

    def to_search(self, value: Any) -> Any:
        """Gain -> the optimiser's coordinate."""
        return np.log10(value) if self.log else np.asarray(value, dtype=float)

    def from_search(self, z: Any) -> Any:
        """The optimiser's coordinate -> gain."""
        return 10.0**z if self.log else np.asarray(z, dtype=float)


@dataclass(frozen=True, eq=False)
class TunePlan:
    """Everything a tuning run needs, validated."""

    mc: MonteCarloPlan
    controller: str
    gains: tuple[Gain, ...]
    metric: str = "rms_position_error"
    statistic: str = "cvar"
    alpha: float = 0.9
    failure_penalty: float = 0.0
    draws: int = 200
    held_out: int = 200
    generations: int = 50
    population: int = 16
    seed: int = 0
    output_every: int = 10

    @property
    def nominal(self) -> np.ndarray:
        """The shipped gains."""
        return np.array([g.nominal for g in self.gains])

    def settings(self) -> dict[str, Any]:
        """What ``run.json`` stores and ``--resume`` compares."""
        return {
            "scenario": self.mc.source,
            "scenario_sha256": hashlib.sha256(self.mc.text).hexdigest(),
            "controller": self.controller,
            "gains": [dataclasses.asdict(g) for g in self.gains],
            "metric": self.metric,
            "statistic": self.statistic,
            "alpha": self.alpha,
            "failure_penalty": self.failure_penalty,
            "draws": self.draws,
            "held_out": self.held_out,
            "generations": self.generations,
            "population": self.population,
            "seed": self.seed,
            "output_every": self.output_every,
        }


def _number_keys(entry: Any) -> dict[str, Any]:
    return {k: s for k, s in entry.keys.items() if s.kind in ("number", "vector")}


def _loop_laws(raw: dict[str, Any], name: str, source: str) -> tuple[str, str | None]:
    """(kinematic law, torque law) of the loop ``name`` runs in."""
    own = raw.get("controller", {})
    if not isinstance(own, dict):
        raise ScenarioError(f"{source}: [controller] must be a table")
    if name in TORQUE_LAWS:
        return own.get("kinematic", "velocity_gain"), name
    torque = own.get("torque", "backstepping")
    return name, None if torque == "none" else torque


def _controller_table(raw: dict[str, Any], name: str) -> dict[str, Any]:
    """The ``[controller]`` table that builds ``name`` as ``nonholo compare`` does.

    Mirrors :func:`nonholo.compare.torque_law_builder` and
    :func:`~nonholo.compare.velocity_law_builder`: the scenario's own law when it is ``name``
    and ``[compare.<name>]`` is absent; otherwise ``[compare.<name>]``'s keys on the
    scenario's velocity law, model and ``k4`` (a torque law), or on its torque loop (a
    velocity law), the registry's defaults for the rest.
    """
    own = dict(raw.get("controller", {}))
    table = dict(raw.get("compare", {}).get(name, {}))
    law = own.get("kinematic", "velocity_gain")
    torque = own.get("torque", "backstepping")
    if name in TORQUE_LAWS:
        if torque == name and not table:
            return own
        kept = {k: v for k, v in own.items() if k == "model" or k in KINEMATIC_LAWS[law].keys}
        if "kinematic" in own:
            kept["kinematic"] = law
        own_entry = TORQUE_LAWS.get(torque)
        if "k4" in TORQUE_LAWS[name].keys and own_entry is not None and "k4" in own_entry.keys:
            kept["k4"] = own.get("k4", own_entry.keys["k4"].default)
        return {**kept, "torque": name, **table}
    if law == name and not table:
        return own
    kept = {k: v for k, v in own.items() if k not in KINEMATIC_LAWS[law].keys}
    return {**kept, "kinematic": name, **table}


def tuned_raw(plan: TunePlan, values: Sequence[float] | None = None) -> dict[str, Any]:
    """The scenario content running ``plan.controller`` with gains ``values`` (shipped: None).

    ``[controller]`` is rewritten to build the law as ``nonholo compare`` does, with the
    gains set; ``[compare.<controller>]`` is dropped (its settings are in ``[controller]``).
    """
    raw = {k: v for k, v in plan.mc.raw.items()}
    ctab = _controller_table(raw, plan.controller)
    for g, v in zip(plan.gains, plan.nominal if values is None else values, strict=True):
        if g.index is None:
            ctab[g.key] = float(v)
        else:
            vec = list(ctab.get(g.key, _default_vector(plan, g)))
            vec[g.index] = float(v)
            ctab[g.key] = vec
    raw["controller"] = ctab
    compare = {k: v for k, v in raw.get("compare", {}).items() if k != plan.controller}
    if compare:
        raw["compare"] = compare
    else:
        raw.pop("compare", None)
    return raw


def _default_vector(plan: TunePlan, g: Gain) -> Any:
    law, torque = _loop_laws(plan.mc.raw, plan.controller, plan.mc.source)
    entry = KINEMATIC_LAWS[law] if g.part == "kinematic" else TORQUE_LAWS[str(torque)]
    return entry.keys[g.key].default


def _target(controller: Any, part: str) -> Any:
    return (
        controller.kinematic
        if part == "kinematic" and hasattr(controller, "kinematic")
        else controller
    )


def _parse_bounds(text: str | None) -> dict[str, tuple[float, float]]:
    out: dict[str, tuple[float, float]] = {}
    for item in filter(None, (s.strip() for s in (text or "").split(","))):
        name, sep, rng = item.partition("=")
        lo, sep2, hi = rng.partition(":")
        try:
            if not (sep and sep2):
                raise ValueError
            pair = (float(lo), float(hi))
        except ValueError:
            raise TuneError(f"--bounds {show(item)}: write NAME=LOW:HIGH (e.g. k4=1:100)") from None
        if not all(math.isfinite(v) for v in pair) or not pair[0] < pair[1]:
            raise TuneError(
                f"--bounds {name.strip()} = [{show(pair[0])}, {show(pair[1])}]: must be finite "
                "with LOW < HIGH"
            )
        out[name.strip()] = pair
    return out


def _gains(
    plan: MonteCarloPlan,
    name: str,
    params: Sequence[str],
    bounds: dict[str, tuple[float, float]],
) -> tuple[Gain, ...]:
    if not params:
        raise TuneError("--params is empty: name at least one gain (e.g. k4,kappa)")
    law, torque = _loop_laws(plan.raw, name, plan.source)
    keys = {k: ("kinematic", s) for k, s in _number_keys(KINEMATIC_LAWS[law]).items()}
    if torque is not None:
        keys.update({k: ("torque", s) for k, s in _number_keys(TORQUE_LAWS[torque]).items()})
    controller = plan.nominal.controller
    out = []
    for p in params:
        m = _GAIN.fullmatch(p.strip())
        key = m.group(1) if m else p
        if m is None or key not in keys:
            raise TuneError(
                f"--params {show(p)}: not a gain of {name} (its gains: "
                f"{', '.join(k + ('[i]' if s.kind == 'vector' else '') for k, (_, s) in keys.items())})"
            )
        part, spec = keys[key]
        index = None if m.group(2) is None else int(m.group(2))
        if (spec.kind == "vector") != (index is not None):
            raise TuneError(
                f"--params {show(p)}: {key} is a "
                + (
                    f"vector of {spec.size}: name one element, {key}[i]"
                    if index is None
                    else "number: no index"
                )
            )
        if index is not None and index >= spec.size:
            raise TuneError(
                f"--params {show(p)}: index {index} out of range ({key} has {spec.size})"
            )
        target = _target(controller, part)
        value = getattr(target, key, None)
        if value is None:
            raise TuneError(f"--params {show(p)}: {type(target).__name__} has no field {key}")
        nominal = float(np.asarray(value, dtype=float).reshape(-1)[index or 0])
        lo, hi = bounds.pop(
            p.strip(), (nominal / 10.0, nominal * 10.0) if nominal > 0 else (None, None)
        )
        if lo is None:
            raise TuneError(
                f"--params {show(p)}: its shipped value is {show(nominal)}, so no default range "
                f"[value / 10, value x 10]: give --bounds {p.strip()}=LOW:HIGH"
            )
        out.append(Gain(p.strip(), key, index, part, nominal, float(lo), float(hi)))
    if len({g.name for g in out}) < len(out):
        raise TuneError(f"--params {', '.join(params)}: a gain is named twice")
    if bounds:
        raise TuneError(f"--bounds {next(iter(bounds))}: not among --params ({', '.join(params)})")
    _check_stability(plan.nominal, tuple(out))
    return tuple(out)


def _check_stability(nominal: Scenario, gains: tuple[Gain, ...]) -> None:
    """Build the law at every corner of the bounds box: its own rules (k4 > 0, ...) must hold."""
    for corner in range(2 ** len(gains)):
        values = [g.high if corner >> i & 1 else g.low for i, g in enumerate(gains)]
        try:
            with_gains(nominal, gains, values)
        except ValueError as exc:
            where = ", ".join(f"{g.name} = {show(v)}" for g, v in zip(gains, values, strict=True))
            raise TuneError(
                f"--bounds: the law cannot be built at the corner {where}: {exc}"
            ) from None


def with_gains(sc: Scenario, gains: Sequence[Gain], values: Sequence[Any]) -> Scenario:
    """``sc`` with its controller's gains set (the law's own validation runs).

    A value is a number, or (a batch ``sc`` of N robots, a gain that is not a vector element)
    an array of N, one per robot.

    Raises
    ------
    ValueError
        If a value breaks the law's rule (e.g. a non-positive gain).
    """
    c = sc.controller
    changes: dict[str, dict[str, Any]] = {"kinematic": {}, "torque": {}}
    for g, v in zip(gains, values, strict=True):
        target = _target(c, g.part)
        part = "kinematic" if target is not c else "torque"
        if g.index is None:
            changes[part][g.key] = float(v) if np.ndim(v) == 0 else np.asarray(v, dtype=float)
        else:
            vec = np.array(changes[part].get(g.key, getattr(target, g.key)), dtype=float)
            vec[g.index] = float(v)
            changes[part][g.key] = tuple(vec.tolist())
    if changes["kinematic"]:
        changes["torque"]["kinematic"] = dataclasses.replace(c.kinematic, **changes["kinematic"])
    return dataclasses.replace(sc, controller=dataclasses.replace(c, **changes["torque"]))


def tune_from_text(
    text: bytes,
    source: str,
    controller: str,
    params: Sequence[str],
    *,
    bounds: str | None = None,
    metric: str = "rms_position_error",
    statistic: str = "cvar",
    alpha: float = 0.9,
    failure_penalty: float = 0.0,
    draws: int = 200,
    held_out: int = 200,
    generations: int = 50,
    population: int = 16,
    seed: int = 0,
    output_every: int = 10,
) -> TunePlan:
    """Validate a tuning run: the scenario, controller, gains, bounds, objective and sizes.

    Parameters
    ----------
    text, source : bytes, str
        The scenario file (with ``[uncertainty]``) and its name.
    controller : str
        A name of :data:`nonholo.compare.CONTROLLERS` that is a law of the scenario registries.
    params : sequence of str
        ``[controller]`` keys to tune (``k4``, ``kappa``; a vector element ``adaptation_gains[0]``).
    bounds : str, optional
        ``"k4=1:100,kappa=0.1:10"``; default ``[shipped / 10, shipped x 10]``. Every corner of
        the box must satisfy the law's own rules (its stability conditions, e.g. gains > 0).
    metric, statistic, alpha, failure_penalty
        The objective (module docstring).
    draws, held_out : int
        Search draws D (>= 1) and held-out draws H (>= 1).
    generations, population : int
        Optimiser generations (>= 1; ``generations + 1`` populations are run, the initial one
        included) and candidates per generation (>= 5).
    seed : int
        Seed of the draws (as ``nonholo montecarlo --seed``) and of the optimiser.
    output_every : int
        Recorded steps of the search runs.

    Raises
    ------
    TuneError, ScenarioError, MonteCarloError
        One line naming the option or key, the value and the rule.
    """
    for what, v, lo in (
        ("--draws", draws, 1),
        ("--held-out", held_out, 1),
        ("--generations", generations, 1),
        ("--population", population, 5),
        ("--seed", seed, 0),
        ("--output-every", output_every, 1),
    ):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
            raise TuneError(f"{what} = {show(v)}: must be a whole number >= {lo}")
    if metric not in METRICS:
        raise TuneError(f"--metric {show(metric)}: must be one of {', '.join(METRICS)}")
    if statistic not in STATISTICS:
        raise TuneError(f"--statistic {show(statistic)}: must be one of {', '.join(STATISTICS)}")
    if not 0 < alpha < 1:
        raise TuneError(f"--alpha = {show(alpha)}: must be in (0, 1)")
    if not (math.isfinite(failure_penalty) and failure_penalty >= 0):
        raise TuneError(f"--failure-penalty = {show(failure_penalty)}: must be >= 0")
    from nonholo.compare import CONTROLLERS

    if controller not in CONTROLLERS:
        raise TuneError(
            f"--controller {show(controller)}: unknown controller (known: {', '.join(CONTROLLERS)})"
        )
    # the laws compare builds from their scenario keys (lqr, hinf: gain schedules, no keys)
    laws = [
        n
        for n, b in CONTROLLERS.items()
        if b.__qualname__.split(".")[0] in ("torque_law_builder", "velocity_law_builder")
    ]
    if controller not in laws:
        raise TuneError(
            f"--controller {controller}: has no scenario keys to tune (tunable: {', '.join(laws)})"
        )
    try:
        mc = plan_from_text(text, source, draws + held_out, seed, None, controller)
    except MonteCarloError as exc:
        raise TuneError(str(exc)) from None
    gains = _gains(mc, controller, list(params), _parse_bounds(bounds))
    return TunePlan(
        mc, controller, gains, metric, statistic, float(alpha), float(failure_penalty),
        int(draws), int(held_out), int(generations), int(population), int(seed), int(output_every),
    )  # fmt: skip


def load_tune(
    path: str | os.PathLike[str], controller: str, params: Sequence[str], **kw: Any
) -> TunePlan:
    """Read a scenario file and validate a tuning run as :func:`tune_from_text` does."""
    path = Path(path)
    try:
        text = path.read_bytes()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror or exc}") from None
    return tune_from_text(text, str(path), controller, params, **kw)


def search_indices(plan: TunePlan) -> range:
    """Sample indices of the search draws: ``0 ... D-1``."""
    return range(plan.draws)


def held_out_indices(plan: TunePlan) -> range:
    """Sample indices of the held-out draws: ``D ... D+H-1`` (disjoint from the search's)."""
    return range(plan.draws, plan.draws + plan.held_out)


# ---------------------------------------------------------------------- the objective
def cvar(values: Any, alpha: float) -> float:
    r""":math:`\mathrm{CVaR}_\alpha` of equally likely ``values``: the mean of the worst :math:`1-\alpha`.

    .. math:: \mathrm{CVaR}_\alpha = \min_t\; t + \frac{1}{(1-\alpha) n}\sum_i (x_i - t)_+ ,

    attained at :math:`t = \mathrm{VaR}_\alpha`, the :math:`\lceil \alpha n\rceil`-th smallest
    value (Rockafellar & Uryasev 2000, Eq. (9); with :math:`(1-\alpha) n` whole it is the
    mean of the largest :math:`(1-\alpha) n` values).

    References
    ----------
    R. T. Rockafellar and S. Uryasev, "Optimization of conditional value-at-risk", Journal of
    Risk 2(3), 2000.
    """
    x = np.sort(np.asarray(values, dtype=float).ravel())
    n = x.size
    var = x[min(n - 1, max(0, math.ceil(alpha * n - 1e-9) - 1))]
    return float(var + np.sum(np.maximum(x - var, 0.0)) / ((1.0 - alpha) * n))


def statistic(values: Any, kind: str, alpha: float) -> float:
    """``mean``, ``quantile`` (numpy's linear, at ``alpha``) or ``cvar`` of ``values``."""
    x = np.asarray(values, dtype=float)
    if kind == "mean":
        return float(np.mean(x))
    if kind == "quantile":
        return float(np.quantile(x, alpha))
    return cvar(x, alpha)


def objective(plan: TunePlan, records: dict[str, np.ndarray]) -> np.ndarray:
    """:math:`J` per candidate from :func:`evaluate`'s arrays of shape (C, D)."""
    m = records[plan.metric]
    fail = records["failed"].mean(axis=1)
    return (
        np.array([statistic(row, plan.statistic, plan.alpha) for row in m])
        + plan.failure_penalty * fail
    )


# ---------------------------------------------------------------------- the saturation floor
def reach_floor(sc: Scenario, t: Any) -> np.ndarray:
    r"""A lower bound on the position error of *any* law at times ``t``, from the torque limit.

    With the centre of mass on the axle, the axle midpoint moves at speed :math:`|v|` and
    Eq. (8)-(9) give :math:`m\dot v = (\tau_R + \tau_L)/\rho - \bar F_1` with
    :math:`\bar F_1 = (2f/\rho^2) v + (c_R + c_L)/\rho`, :math:`|c_i| \le c`
    (:meth:`~nonholo.models.Platform.reduced_friction`). The wheels receive the saturated
    command plus the disturbance, :math:`|\tau_i| \le \tau_{max} + d_{max}`, and the viscous
    term opposes :math:`v`, so :math:`d|v|/dt \le a = 2(\tau_{max} + d_{max} + c)/(\rho m)`:
    in time :math:`t` the robot moves at most :math:`|v_0| t + a t^2/2` from its start
    :math:`p_0`, and by the triangle inequality

    .. math:: \|p_r(t) - p(t)\| \ge \|p_r(t) - p_0\| - |v_0| t - a t^2 / 2 .

    Whatever a law commands, it cannot beat this (proved; loose, since it ignores that the
    robot must also turn).

    Parameters
    ----------
    sc : Scenario
        One robot on a dynamic platform with ``com_offset = 0`` and a finite ``torque_limit``.
    t : array_like
        Times (s).

    Returns
    -------
    ndarray
        The bound (m), ``>= 0``, shaped like ``t``.

    Raises
    ------
    ValueError
        If the plant has no torque limit, a centre of mass off the axle, or more than one robot.
    """
    plant = sc.plant
    actuator = getattr(plant, "actuator", None)
    limit = np.inf if actuator is None else np.asarray(actuator.torque_limit, dtype=float)
    if sc.V0 is None or not hasattr(plant, "params") or not np.all(np.isfinite(limit)):
        raise ValueError(f"{sc.source}: reach_floor needs a platform with a finite torque_limit")
    p = plant.params
    if np.any(np.asarray(p.com_offset) != 0) or np.ndim(p.mass) or np.ndim(sc.q0[0]):
        raise ValueError(f"{sc.source}: reach_floor needs one robot with com_offset = 0")
    dist = plant.disturbance
    d_max = 0.0 if dist is None else float(np.max(dist.bound))
    a = 2.0 * (float(np.max(limit)) + d_max + float(p.coulomb)) / (p.wheel_radius * p.mass)
    t = np.asarray(t, dtype=float)
    p_r = sc.reference.sample(t).q_r[..., :2]
    gap = np.hypot(p_r[..., 0] - sc.q0[0], p_r[..., 1] - sc.q0[1])
    return np.maximum(gap - abs(float(sc.V0[0])) * t - 0.5 * a * t**2, 0.0)


# ---------------------------------------------------------------------- the population
class _Draws:
    """The built draws of a plan, built once; candidates change the controller's gains only.

    :meth:`tiled` stacks them once per population size: a generation then sets its
    candidates' gains as per-robot arrays of the stacked law, instead of building and stacking
    one scenario per robot.
    """

    def __init__(self, plan: TunePlan, indices: Sequence[int]) -> None:
        self.indices = list(indices)
        self.scenarios = [s.scenario for s in build_samples(plan.mc, self.indices)]
        # one controller for every draw (no draw changes it): a candidate's law is then built
        # once, not once per draw (the law's validation was 30 % of a generation's Python)
        first = self.scenarios[0].controller if self.scenarios else None
        self.shared_controller = all(_same(s.controller, first) for s in self.scenarios)
        self._tiled: dict[int, Scenario | None] = {}

    def tiled(self, reps: int) -> Scenario | None:
        """The draws ``reps`` times over as one batch (robot ``r D + k`` is draw k), or None.

        None when the draws do not stack (they differ in more than per-robot values).
        """
        if reps not in self._tiled:
            if len(self._tiled) >= 4:  # a run uses two or three sizes
                self._tiled.clear()
            self._tiled[reps] = stack_scenarios(self.scenarios * reps)
        return self._tiled[reps]


def _same(a: Any, b: Any) -> bool:
    """Field-by-field equality of (nested) dataclasses, arrays compared element by element."""
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return type(a) is type(b) and all(
            _same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a)
        )
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return bool(np.array_equal(a, b))
    if isinstance(a, list | tuple):
        return (
            type(a) is type(b)
            and len(a) == len(b)
            and all(_same(x, y) for x, y in zip(a, b, strict=True))
        )
    return bool(a == b)


def _fill(out: dict[str, np.ndarray], rows: Any, res: Any, settings: Any) -> None:
    """Write the records of every robot of ``res`` (a batch) into ``out`` at ``rows``."""
    status, metrics = batch_records(res, settings)
    diverged = status == "diverged"
    out["status"][rows] = status
    out["failed"][rows] = status != "ok"
    for k in METRICS:
        v = metrics.get(k)  # a kinematic plant has no torque metrics
        out[k][rows] = (
            DIVERGED_VALUE if v is None else np.where(diverged | ~np.isfinite(v), DIVERGED_VALUE, v)
        )
    if res.tau is not None:
        out["peak_command"][rows] = np.max(np.abs(res.tau), axis=(-2, -1))


def _run_rows(
    scenarios: list[Scenario], rows: list[int], oe: int, settings: Any, out: dict
) -> None:
    """Run ``scenarios`` as one batch (bisecting a batch that fails), filling ``out`` at ``rows``."""
    stacked = stack_scenarios(scenarios)
    if stacked is None:
        if len(scenarios) == 1:
            raise TuneError("a draw cannot be stacked with itself")  # pragma: no cover
        half = len(scenarios) // 2
        _run_rows(scenarios[:half], rows[:half], oe, settings, out)
        _run_rows(scenarios[half:], rows[half:], oe, settings, out)
        return
    stacked = dataclasses.replace(stacked, sim={**stacked.sim, "output_every": oe})
    try:
        res = stacked.run()
    except (SimulationError, ValueError) as exc:
        if len(scenarios) == 1:
            log.info("robot %d failed: %s", rows[0], exc)
            out["failed"][rows[0]] = True
            out["status"][rows[0]] = "diverged"
            return
        half = len(scenarios) // 2
        _run_rows(scenarios[:half], rows[:half], oe, settings, out)
        _run_rows(scenarios[half:], rows[half:], oe, settings, out)
        return
    _fill(out, rows, res, settings)


def _scenarios(plan: TunePlan, values: np.ndarray, draws: _Draws) -> list[Scenario]:
    """One scenario per robot: every candidate (rows of ``values``) on every draw."""
    if draws.shared_controller:
        laws = [with_gains(draws.scenarios[0], plan.gains, v).controller for v in values]
        return [dataclasses.replace(sc, controller=c) for c in laws for sc in draws.scenarios]
    return [with_gains(sc, plan.gains, v) for v in values for sc in draws.scenarios]


def _per_robot_gains(plan: TunePlan, draws: _Draws) -> bool:
    """Whether every tuned gain can take one value per robot (else: a batch per candidate)."""
    c = draws.scenarios[0].controller
    return all(g.index is None and per_robot_field(_target(c, g.part), g.key) for g in plan.gains)


def _run_candidates(
    plan: TunePlan, values: np.ndarray, draws: _Draws, first: int, oe: int, out: dict
) -> None:
    """Candidates ``values`` (C, P) on every draw as one batch, into ``out`` from row ``first``.

    The draws stacked once (:meth:`_Draws.tiled`), the candidates' gains set as per-robot
    arrays (each repeated over the D draws); a batch that does not stack, or fails (a robot
    left the finite numbers), runs robot by robot as :func:`_run_rows` does.
    """
    C, D = values.shape[0], len(draws.scenarios)
    rows = slice(first, first + C * D)
    batch = draws.tiled(C)
    if batch is not None:
        gains = values[0] if C == 1 else [np.repeat(v, D) for v in values.T]
        sc = with_gains(batch, plan.gains, gains)
        sc = dataclasses.replace(sc, sim={**sc.sim, "output_every": oe})
        try:
            res = sc.run()
        except (SimulationError, ValueError) as exc:
            log.info("the batch of candidates %d..%d failed (%s): robot by robot", first // D,
                     first // D + C - 1, exc)  # fmt: skip
        else:
            _fill(out, rows, res, plan.mc.settings)
            return
    _run_rows(_scenarios(plan, values, draws), list(range(rows.start, rows.stop)), oe,
              plan.mc.settings, out)  # fmt: skip


def _batch_rows(sc: Scenario, n_out: int) -> int:
    """Robots per batch so that a batch records at most :data:`MAX_BATCH_BYTES`."""
    nz = int(getattr(sc.controller, "n_states", 0))
    per_robot = n_out * (2 * (5 + nz + 4 + nz) + 24) * 8  # state, control, copies, derived
    return max(1, MAX_BATCH_BYTES // per_robot)


def evaluate(
    plan: TunePlan,
    values: Any,
    draws: _Draws,
    output_every: int | None = None,
) -> dict[str, np.ndarray]:
    """Run every candidate (rows of ``values``, shape (C, P)) on every draw as one population.

    Returns
    -------
    dict
        :data:`METRICS`, ``peak_command`` (the commanded torque's peak, before saturation),
        ``failed`` (bool) and ``status`` (str): arrays of shape (C, D), candidate-major as run.
    """
    values = np.atleast_2d(np.asarray(values, dtype=float))
    C, D = values.shape[0], len(draws.scenarios)
    oe = plan.output_every if output_every is None else output_every
    out: dict[str, np.ndarray] = {k: np.full(C * D, math.nan) for k in (*METRICS, "peak_command")}
    out["failed"] = np.zeros(C * D, dtype=bool)
    out["status"] = np.empty(C * D, dtype=object)
    sim = draws.scenarios[0].sim
    n_out = round(sim["t_final"] / sim["dt"]) // oe + 2
    size = _batch_rows(draws.scenarios[0], n_out)
    if size >= D:  # whole candidates a batch (equal batches)
        per = size // D if _per_robot_gains(plan, draws) else 1
        n_batches = -(-C // per)
        per = -(-C // n_batches)
        for c in range(0, C, per):
            _run_candidates(plan, values[c : c + per], draws, c * D, oe, out)
    else:  # a candidate's draws exceed a batch: equal batches of robots
        scenarios = _scenarios(plan, values, draws)
        n_batches = -(-len(scenarios) // size)
        size = -(-len(scenarios) // n_batches)
        for start in range(0, len(scenarios), size):
            rows = list(range(start, min(start + size, len(scenarios))))
            _run_rows([scenarios[r] for r in rows], rows, oe, plan.mc.settings, out)
    return {k: v.reshape(C, D) for k, v in out.items()}


# ---------------------------------------------------------------------- the search
class _Log:
    """``generations.jsonl``: the stored generations, and appending new ones (fsynced)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.stored: list[dict[str, Any]] = []
        if path.exists():
            data = path.read_bytes()
            end = data.rfind(b"\n") + 1
            for no, line in enumerate(data[:end].splitlines(), 1):
                try:
                    rec = json.loads(line)
                    assert rec["generation"] == no - 1
                except (ValueError, KeyError, TypeError, AssertionError):
                    raise TuneError(f"{path}: line {no} is not generation {no - 1}") from None
                self.stored.append(rec)
            if end < len(data):
                with open(path, "r+b") as fh:  # drop the partial line of a killed write
                    fh.truncate(end)

    def append(self, rec: dict[str, Any]) -> None:
        with open(self.path, "ab") as fh:
            fh.write((json.dumps(_jsonable(rec)) + "\n").encode("utf-8"))
            fh.flush()
            os.fsync(fh.fileno())
        self.stored.append(rec)


def search(
    evaluate_population: Callable[[np.ndarray], tuple[np.ndarray, dict[str, Any]]],
    low: np.ndarray,
    high: np.ndarray,
    x0: np.ndarray | None,
    *,
    population: int,
    generations: int,
    seed: int,
    log_path: str | os.PathLike[str] | None = None,
    progress: Callable[[int], None] | None = None,
) -> tuple[np.ndarray, float, list[dict[str, Any]]]:
    """Seeded differential evolution over the box ``[low, high]``, one batch a generation.

    Parameters
    ----------
    evaluate_population : callable
        ``f(Z) -> (scores, extra)`` for candidates ``Z`` of shape (S, P): their scores (S,)
        and any JSON-able details stored with the generation.
    low, high : ndarray, shape (P,)
        Bounds of the search coordinates.
    x0 : ndarray or None
        Made the first member of the initial population (when inside the box).
    population, generations, seed : int
        Candidates per generation (>= 5), generations after the initial one, seed.
    log_path : path, optional
        ``generations.jsonl``: each generation is appended as it finishes; stored generations
        are replayed instead of evaluated (the seeded search asks for the same candidates,
        checked bit for bit), so a resumed search returns what an uninterrupted one does.
    progress : callable, optional
        Called with the number of generations done (replayed ones included).

    Returns
    -------
    (ndarray, float, list of dict)
        The best coordinates, their score, and every generation's record.

    Raises
    ------
    TuneError
        If a stored generation's candidates differ from those the search asks for.
    """
    from scipy.stats import qmc

    low, high = np.asarray(low, float), np.asarray(high, float)
    init = qmc.scale(
        qmc.LatinHypercube(d=low.size, rng=np.random.default_rng(seed)).random(population),
        low,
        high,
    )
    if x0 is not None and np.all((x0 >= low) & (x0 <= high)):
        init[0] = x0
    gens = _Log(Path(log_path)) if log_path is not None else None
    records: list[dict[str, Any]] = []

    def f(zt: np.ndarray) -> np.ndarray:
        try:
            return _generation(zt)
        except ValueError as exc:
            raise _Abort(exc) from exc

    def _generation(zt: np.ndarray) -> np.ndarray:
        Z = np.ascontiguousarray(np.asarray(zt, dtype=float).T)
        g = len(records)
        if gens is not None and g < len(gens.stored):
            rec = gens.stored[g]
            if not np.array_equal(np.array(rec["z"], dtype=float), Z):
                raise TuneError(
                    f"{gens.path}: generation {g} holds other candidates than this search asks "
                    "for (the run was made with other settings or another nonholo version); "
                    "start a new run"
                )
        else:
            scores, extra = evaluate_population(Z)
            scores = np.where(np.isfinite(scores), scores, DIVERGED_VALUE)
            rec = {"generation": g, "z": Z.tolist(), "scores": [float(s) for s in scores], **extra}
            if gens is not None:
                gens.append(rec)
        records.append(rec)
        if progress is not None:
            progress(len(records))
        return np.array(rec["scores"], dtype=float)

    try:
        res = _de(f, low, high, init, generations, seed)
    except _Abort as exc:
        raise exc.args[0] from None
    return np.asarray(res.x, dtype=float), float(res.fun), records


def _de(
    f: Callable[[np.ndarray], np.ndarray],
    low: Any,
    high: Any,
    init: Any,
    generations: int,
    seed: int,
) -> Any:
    from scipy.optimize import differential_evolution

    return differential_evolution(
        f,
        list(zip(low, high, strict=True)),
        init=init,
        maxiter=generations,
        tol=0.0,
        atol=0.0,
        polish=False,
        vectorized=True,
        updating="deferred",
        rng=np.random.default_rng(seed),
    )


# ---------------------------------------------------------------------- TOML output
_BARE = re.compile(r"[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.fullmatch(k) else json.dumps(k)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return (
            repr(v)
            if math.isfinite(v)
            else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
        )
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def dumps_toml(data: dict[str, Any], header: str = "") -> str:
    """TOML text of ``data`` as :mod:`tomllib` gives it (tables, arrays, strings, numbers, bools).

    Tables become ``[a.b]`` headers; a table whose values are all tables (``[uncertainty]``'s
    entries) is written inline per entry. ``tomllib.loads(dumps_toml(d)) == d``.
    """
    lines = [f"# {line}".rstrip() for line in header.splitlines()]

    def table(prefix: str, d: dict[str, Any]) -> None:
        plain = {k: v for k, v in d.items() if not isinstance(v, dict) or prefix == "uncertainty"}
        subs = {k: v for k, v in d.items() if k not in plain}
        if prefix:
            lines.extend(["", f"[{prefix}]"])
        lines.extend(f"{_key(k)} = {_value(v)}" for k, v in plain.items())
        for k, v in subs.items():
            table(f"{prefix}.{_key(k)}" if prefix else _key(k), v)

    top = {k: v for k, v in data.items() if not isinstance(v, dict)}
    lines.extend(f"{_key(k)} = {_value(v)}" for k, v in top.items())
    table("", {k: v for k, v in data.items() if isinstance(v, dict)})
    return "\n".join(lines).lstrip("\n") + "\n"


# ---------------------------------------------------------------------- the run
def _check_resume(plan: TunePlan, out: Path) -> None:
    try:
        stored = json.loads((out / "run.json").read_text())
    except (OSError, ValueError):
        raise TuneError(
            f"--resume: {out}/run.json is missing or unreadable: not a tuning run"
        ) from None
    mine = _jsonable(plan.settings())
    for key, value in mine.items():
        if stored.get(key) != value:
            raise TuneError(
                f"--resume: {key} differs from the stored run in {out} ({show(stored.get(key))} "
                f"there, {show(value)} now)"
            )


def _summary_row(rec: dict[str, np.ndarray], i: int, limit: float | None) -> dict[str, Any]:
    rms = rec["rms_position_error"][i]
    return {
        "rms_position_error_mean": float(np.mean(rms)),
        "rms_position_error_p95": float(np.quantile(rms, 0.95)),
        "rms_position_error_cvar90": cvar(rms, 0.9),
        "failure_rate": float(np.mean(rec["failed"][i])),
        "peak_torque_max": float(np.max(rec["peak_torque"][i])),
        "peak_command_p95": float(np.quantile(rec["peak_command"][i], 0.95)),
        "rms_torque_mean": float(np.mean(rec["rms_torque"][i])),
        "within_saturation": None
        if limit is None
        else bool(np.max(rec["peak_torque"][i]) <= limit + 1e-12),
    }


def _convergence_png(records: list[dict[str, Any]]) -> bytes:
    from nonholo.viz.plots import figure_png
    from nonholo.viz.style import new_figure

    g = np.arange(len(records))
    scores = [np.array(r["scores"]) for r in records]
    best = np.minimum.accumulate([s.min() for s in scores])
    fig, ax = new_figure(6.0, 3.6)
    ax.plot(g, [np.median(s) for s in scores], color="#999999", label="median of the generation")
    ax.plot(g, best, color="#1f77b4", label="best so far")
    ax.set_xlabel("generation")
    ax.set_ylabel("objective J (search draws)")
    ax.legend()
    return figure_png(fig)


def _report(plan: TunePlan, summary: dict[str, Any], figures: bool = True) -> str:
    b, a = summary["held_out"]["shipped"], summary["held_out"]["tuned"]
    limit = summary["torque_limit"]
    gains = "\n".join(
        f"| `{g['name']}` | {g['shipped']:.6g} | {g['tuned']:.6g} | [{g['low']:.4g}, {g['high']:.4g}]"
        f"{' (log)' if g['log'] else ''} |"
        for g in summary["gains"]
    )

    def row(label: str, key: str, fmt: str = ".4g") -> str:
        change = f"{(a[key] / b[key] - 1.0) * 100:+.1f} %" if b[key] else "n/a"
        return f"| {label} | {b[key]:{fmt}} | {a[key]:{fmt}} | {change} |"

    sat = "no saturation in the scenario" if limit is None else f"saturation {limit:g} N m"
    return "\n".join(
        [
            f"# Gain tuning: {plan.controller} on {plan.mc.source}",
            "",
            f"Objective: {plan.statistic}"
            + (f"({plan.alpha:g})" if plan.statistic != "mean" else "")
            + f" of `{plan.metric}`"
            + (f" + {plan.failure_penalty:g} x failure rate" if plan.failure_penalty else "")
            + f" over {plan.draws} search draws (samples 0..{plan.draws - 1} of seed {plan.seed}, the "
            f"same for every candidate), {plan.generations} generations x {plan.population} "
            f"candidates (plus the initial population), recorded every {plan.output_every} steps. "
            f"Validated on {plan.held_out} held-out draws (samples {plan.draws}..{plan.draws + plan.held_out - 1}), "
            "every step recorded.",
            "",
            "## Gains",
            "",
            "| gain | shipped | tuned | bounds |",
            "|---|---|---|---|",
            gains,
            "",
            f"Search objective: shipped {summary['search']['shipped']:.4g}, tuned "
            f"{summary['search']['tuned']:.4g}.",
            "",
            f"## Held-out draws ({plan.held_out})",
            "",
            "| metric | shipped | tuned | change |",
            "|---|---|---|---|",
            row("RMS position error, mean (m)", "rms_position_error_mean"),
            row("RMS position error, p95 (m)", "rms_position_error_p95"),
            row("RMS position error, CVaR90 (m)", "rms_position_error_cvar90"),
            row("failure rate", "failure_rate"),
            row("peak delivered torque, max (N m)", "peak_torque_max"),
            row("peak commanded torque, p95 (N m)", "peak_command_p95"),
            row("RMS delivered torque, mean (N m)", "rms_torque_mean"),
            "",
            f"Peak delivered torque against the {sat}: shipped {b['peak_torque_max']:.4g}, tuned "
            f"{a['peak_torque_max']:.4g} N m"
            + ("" if limit is None else f" ({'within' if a['within_saturation'] else 'beyond'} it)")
            + ".",
            "",
            f"Held-out CVaR90 of the RMS position error changed by "
            f"{summary['cvar90_change_percent']:+.1f} %.",
            "",
            "The tuned scenario: `tuned.toml` (`nonholo simulate tuned.toml --out DIR`).",
            "",
            *(["![Convergence](convergence.png)", ""] if figures else []),
        ]
    )


def run_tune(
    plan: TunePlan,
    out: str | os.PathLike[str],
    *,
    resume: bool = False,
    overwrite: bool = False,
    command: str | None = None,
    make_progress: Callable[[int], Callable[[int], None]] | None = None,
    figures: bool = True,
) -> dict[str, Any]:
    """Run (or resume) a tuning run and write its files (module docstring).

    Returns
    -------
    dict
        The summary (also ``summary.json``): gains, search and held-out scores.

    Raises
    ------
    TuneError
        If ``resume`` finds another run or ``resume`` and ``overwrite`` are both given.
    nonholo.rundir.RunDirError
        If another run holds ``out``, or ``out`` holds files that are not a nonholo run's.
    """
    out = Path(out)
    if resume and overwrite:
        raise TuneError("--resume and --overwrite: give one (complete the run, or replace it)")
    draws = _Draws(plan, search_indices(plan))  # every draw validated before anything is written
    with rundir.locked(out, command=command) as state:
        if resume:
            _check_resume(plan, out)
        else:
            refusal = rundir.refusal_for(out, state, overwrite, " (or --resume to complete it)")
            if refusal is not None:
                raise refusal
            if state.kind == "run":
                rundir.clear_run(out)
        manifest = {"kind": "tune", "command": command, "scenario": plan.mc.source}
        if not resume:
            rundir.write_manifest(out, **manifest, files=RUN_FILES[:3], complete=False)
            atomic_write_bytes(out / "scenario.toml", plan.mc.text)
            atomic_write_text(
                out / "run.json", json.dumps(_jsonable(plan.settings()), indent=2) + "\n"
            )
            (out / "generations.jsonl").touch()
        progress = make_progress(plan.generations + 2) if make_progress is not None else None
        summary = _run(plan, out, draws, progress, figures)
        started = (rundir.read_manifest(out) or {}).get("started")
        files = [f for f in RUN_FILES if (out / f).exists()]
        rundir.write_manifest(out, **manifest, files=files, complete=True, started=started)
    return summary


def _run(
    plan: TunePlan, out: Path, draws: _Draws, progress: Callable[[int], None] | None, figures: bool
) -> dict[str, Any]:
    gains = plan.gains
    low = np.array([g.to_search(g.low) for g in gains])
    high = np.array([g.to_search(g.high) for g in gains])
    x0 = np.array([g.to_search(g.nominal) for g in gains])

    def population(Z: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        values = np.column_stack([g.from_search(Z[:, i]) for i, g in enumerate(gains)])
        rec = evaluate(plan, values, draws)
        return objective(plan, rec), {
            "gains": values.tolist(),
            "failure_rate": rec["failed"].mean(axis=1).tolist(),
        }

    z, best, records = search(
        population, low, high, x0,
        population=plan.population, generations=plan.generations, seed=plan.seed,
        log_path=out / "generations.jsonl", progress=progress,
    )  # fmt: skip
    tuned = np.array([float(g.from_search(z[i])) for i, g in enumerate(gains)])
    shipped_score = next(
        (r["scores"][0] for r in records[:1] if np.array_equal(np.array(r["z"][0]), x0)), None
    )
    held = _Draws(plan, held_out_indices(plan))
    rec = evaluate(plan, np.vstack([plan.nominal, tuned]), held, output_every=1)
    if progress is not None:
        progress(plan.generations + 2)
    limit = plan.mc.raw.get("actuator", {}).get("torque_limit")
    before, after = (_summary_row(rec, i, limit) for i in (0, 1))
    tuned_values = tuned_raw(plan, tuned)
    header = (
        f"{plan.mc.source} with the gains of {plan.controller} tuned by nonholo tune\n"
        + "".join(
            f"  {g.name}: {g.nominal:.6g} -> {v:.6g}\n" for g, v in zip(gains, tuned, strict=True)
        )
        + f"held-out CVaR90 of the RMS position error: {before['rms_position_error_cvar90']:.4g} -> "
        f"{after['rms_position_error_cvar90']:.4g} m"
    )
    text = dumps_toml(tuned_values, header)
    parse_scenario(tomllib.loads(text), str(out / "tuned.toml"))  # it runs, or this is a bug
    summary = {
        "scenario": plan.mc.source,
        "controller": plan.controller,
        "torque_limit": limit,
        "gains": [
            {
                "name": g.name,
                "shipped": g.nominal,
                "tuned": float(v),
                "low": g.low,
                "high": g.high,
                "log": g.log,
            }
            for g, v in zip(gains, tuned, strict=True)
        ],
        "search": {
            "shipped": shipped_score,
            "tuned": best,
            "evaluations": len(records) * plan.population,
        },
        "held_out": {"shipped": before, "tuned": after},
        "cvar90_change_percent": (
            after["rms_position_error_cvar90"] / before["rms_position_error_cvar90"] - 1.0
        )
        * 100.0,
        "best_per_generation": np.minimum.accumulate([min(r["scores"]) for r in records]).tolist(),
    }
    if summary["search"]["shipped"] is None:
        summary["search"]["shipped"] = float(
            objective(plan, evaluate(plan, plan.nominal, draws))[0]
        )
    atomic_write_text(out / "tuned.toml", text)
    if figures:
        atomic_write_bytes(out / "convergence.png", _convergence_png(records))
    atomic_write_text(out / "summary.json", json.dumps(_jsonable(summary), indent=2) + "\n")
    atomic_write_text(out / "REPORT.md", _report(plan, summary, figures))
    return summary
