r"""Uncertain scenario values: the ``[uncertainty]`` table and per-sample draws.

A scenario file may carry an ``[uncertainty]`` table with one entry per uncertain key. The
entry's name is a dotted path into the scenario file, with ``[i]`` to index a list::

    [uncertainty]
    "platform.mass"            = { dist = "uniform", low = -0.3, high = 0.3, scale = "relative" }
    "controller.model.inertia" = { dist = "normal", mean = 5.0, std = 0.5 }
    "initial.q[2]"             = { dist = "truncnorm", mean = 0.0, std = 0.2, low = -0.5, high = 0.5 }
    "disturbance.seed"         = { dist = "seed" }

The path must name a number written in the scenario file (its value there is the nominal
one; a key left to its default cannot be addressed, so write it out). Unquoted dotted keys
(``platform.mass = {...}``) are TOML sub-tables; they are read the same way.

Distributions (one draw :math:`x` per sample and key)
    ``uniform``: ``low < high``, :math:`x \sim U(\mathrm{low}, \mathrm{high})`;
    ``normal``: ``std > 0``, :math:`x \sim N(\mathrm{mean}, \mathrm{std}^2)`;
    ``truncnorm``: ``std > 0``, ``low < high``, the normal conditioned on
    :math:`[\mathrm{low}, \mathrm{high}]`, drawn by the exact inverse CDF
    (:func:`scipy.stats.truncnorm.ppf` of a uniform draw, which works in log space in the tails);
    the interval must hold at least :data:`MIN_TRUNCATED_MASS` of the normal's probability;
    ``seed``: a whole number in :math:`[0, 2^{32})` for a key that seeds a random process
    (a random disturbance, sensor noise), so its noise differs per sample and replays.

``scale = "absolute"`` (default): the value is :math:`x`. ``scale = "relative"``: the value is
:math:`\mathrm{nominal}\,(1 + x)`, so ``uniform(-0.3, 0.3)`` is "within 30 % of the file's value".

Seeds
    Sample ``k`` of a run with seed ``s`` draws from ``SeedSequence(s).spawn(n)[k]``, which is
    ``SeedSequence(s, spawn_key=(k,))``: it depends on neither ``n`` nor the order of
    execution. Each key draws from its own child of that sequence, keyed by the CRC-32 of its
    path, so adding or removing one key leaves the other keys' draws unchanged.

A sampled value that breaks a scenario rule (a negative mass from a normal) is reported by
:func:`nonholo.scenario.parse_scenario` when the sample is built; bound such keys with
``truncnorm`` instead.
"""

from __future__ import annotations

import copy
import math
import re
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from nonholo._validation import show
from nonholo.exceptions import ScenarioError

__all__ = [
    "DISTRIBUTIONS",
    "MIN_TRUNCATED_MASS",
    "Uncertain",
    "parse_uncertainty",
    "sample_raw",
    "sample_sequence",
]

#: Distribution name -> its parameters (all required).
DISTRIBUTIONS: dict[str, tuple[str, ...]] = {
    "uniform": ("low", "high"),
    "normal": ("mean", "std"),
    "truncnorm": ("mean", "std", "low", "high"),
    "seed": (),
}
SCALES = ("absolute", "relative")
#: Least probability a truncnorm interval must hold under its normal (less is a typo).
MIN_TRUNCATED_MASS = 1e-9
#: Tables a path may not point into (they describe the run, not the scenario).
RUN_TABLES = ("uncertainty", "montecarlo")

_SEGMENT = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")


@dataclass(frozen=True)
class Uncertain:
    """One uncertain scenario value.

    Parameters
    ----------
    path : str
        Dotted path into the scenario file, e.g. ``"initial.q[2]"``.
    steps : tuple
        The path as keys (str) and list indices (int).
    dist : str
        A :data:`DISTRIBUTIONS` name.
    params : dict
        The distribution's parameters.
    scale : {"absolute", "relative"}
    nominal : float or int
        The file's value at ``path``.
    """

    path: str
    steps: tuple[str | int, ...]
    dist: str
    params: dict[str, float]
    scale: str
    nominal: float | int

    def draw(self, rng: np.random.Generator) -> float | int:
        """One value from ``rng`` (as the scenario file would hold it)."""
        p = self.params
        if self.dist == "seed":
            return int(rng.integers(0, 2**32))
        if self.dist == "uniform":
            x = float(rng.uniform(p["low"], p["high"]))
        elif self.dist == "normal":
            x = float(rng.normal(p["mean"], p["std"]))
        else:  # truncnorm: exact inverse CDF of one uniform draw
            from scipy.stats import truncnorm

            a, b = _standard_bounds(p)
            x = float(truncnorm.ppf(rng.random(), a, b, loc=p["mean"], scale=p["std"]))
        return self.nominal * (1.0 + x) if self.scale == "relative" else x

    def describe(self) -> str:
        """``normal(mean=10, std=1)``, with `` relative`` when scaled."""
        args = ", ".join(f"{k}={v:g}" for k, v in self.params.items())
        return f"{self.dist}({args})" + (" relative" if self.scale == "relative" else "")


def _standard_bounds(p: dict[str, float]) -> tuple[float, float]:
    return (p["low"] - p["mean"]) / p["std"], (p["high"] - p["mean"]) / p["std"]


def _truncated_mass(p: dict[str, float]) -> float:
    """Probability of [low, high] under N(mean, std^2), accurate in either tail."""
    from scipy.special import ndtr

    a, b = _standard_bounds(p)
    if a > 0:  # both bounds in the upper tail: use the mirror image, where ndtr is accurate
        a, b = -b, -a
    return float(ndtr(b) - ndtr(a))


def _parse_path(source: str, path: str) -> tuple[str | int, ...]:
    steps: list[str | int] = []
    for seg in path.split("."):
        m = _SEGMENT.fullmatch(seg.strip())
        if m is None:
            raise ScenarioError(
                f"{source}: [uncertainty] {show(path)}: not a path (write table.key or "
                "table.key[i], e.g. 'platform.mass', 'initial.q[2]')"
            )
        steps.append(m.group(1))
        steps += [int(i) for i in re.findall(r"\[(\d+)\]", m.group(2))]
    return tuple(steps)


def _format_path(steps: tuple[str | int, ...]) -> str:
    out = ""
    for s in steps:
        out += f"[{s}]" if isinstance(s, int) else (f".{s}" if out else s)
    return out


def _lookup(source: str, raw: dict[str, Any], path: str, steps: tuple[str | int, ...]) -> Any:
    node: Any = raw
    for i, step in enumerate(steps):
        where = _format_path(steps[:i]) or "the top level"
        if isinstance(step, int):
            if not isinstance(node, list):
                raise ScenarioError(
                    f"{source}: [uncertainty] {show(path)}: {where} is not a list, it cannot be indexed"
                )
            if step >= len(node):
                raise ScenarioError(
                    f"{source}: [uncertainty] {show(path)}: index {step} is out of range "
                    f"({where} has {len(node)} entries)"
                )
            node = node[step]
        else:
            if not isinstance(node, dict) or step not in node:
                raise ScenarioError(
                    f"{source}: [uncertainty] {show(path)}: the scenario file has no key "
                    f"{show(_format_path(steps[: i + 1]))} (write the nominal value in the file)"
                )
            node = node[step]
    return node


def _flatten(table: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """Entries of ``[uncertainty]``: a table of tables is a sub-table (a TOML dotted key)."""
    out: list[tuple[str, Any]] = []
    for k, v in table.items():
        name = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict) and v and all(isinstance(x, dict) for x in v.values()):
            out += _flatten(v, name)
        else:
            out.append((name, v))
    return out


def _number(source: str, path: str, spec: dict[str, Any], key: str) -> float:
    v = spec[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ScenarioError(
            f"{source}: [uncertainty] {show(path)}: {key} = {show(v)}: must be a finite number"
        )
    return float(v)


def parse_uncertainty(
    table: Any, raw: dict[str, Any], source: str = "<scenario>"
) -> tuple[Uncertain, ...]:
    """Validate an ``[uncertainty]`` table against the scenario content ``raw``.

    Parameters
    ----------
    table : dict
        The ``[uncertainty]`` table as TOML gives it.
    raw : dict
        The scenario file's content (the nominal values).
    source : str
        File name, for messages.

    Returns
    -------
    tuple of Uncertain
        In the table's order.

    Raises
    ------
    ScenarioError
        One line naming the file, the entry, the value and the rule: a malformed or unknown
        path, a path to a non-number, an unknown distribution or scale, a missing or extra
        parameter, ``low >= high``, ``std <= 0``, a truncation interval with negligible mass.

    Examples
    --------
    >>> raw = {"platform": {"mass": 10.0}, "reference": {"type": "circle"}}
    >>> spec = {"platform.mass": {"dist": "uniform", "low": 8.0, "high": 12.0}}
    >>> (u,) = parse_uncertainty(spec, raw)
    >>> u.path, u.nominal, u.describe()
    ('platform.mass', 10.0, 'uniform(low=8, high=12)')
    """
    if not isinstance(table, dict):
        raise ScenarioError(f"{source}: [uncertainty] must be a table, not {type(table).__name__}")
    out: list[Uncertain] = []
    seen: dict[tuple[str | int, ...], str] = {}
    for path, spec in _flatten(table):
        steps = _parse_path(source, path)
        if steps in seen:
            raise ScenarioError(
                f"{source}: [uncertainty] {show(path)}: the same value as {show(seen[steps])}"
            )
        seen[steps] = path
        if steps[0] in RUN_TABLES:
            raise ScenarioError(
                f"{source}: [uncertainty] {show(path)}: [{steps[0]}] describes the run; only "
                "scenario values can be uncertain"
            )
        if not isinstance(spec, dict):
            raise ScenarioError(
                f"{source}: [uncertainty] {show(path)} = {show(spec)}: must be an inline table such as "
                '{ dist = "uniform", low = 8.0, high = 12.0 }'
            )
        dist = spec.get("dist")
        if dist not in DISTRIBUTIONS:
            raise ScenarioError(
                f"{source}: [uncertainty] {show(path)}: dist = {show(dist)}: must be one of "
                f"{', '.join(map(repr, DISTRIBUTIONS))}"
            )
        names = DISTRIBUTIONS[dist]
        allowed = ("dist", *names, *(("scale",) if dist != "seed" else ()))
        extra = [k for k in spec if k not in allowed]
        if extra:
            raise ScenarioError(
                f"{source}: [uncertainty] {show(path)}: unknown key {show(extra[0])} for dist = "
                f"{show(dist)} (its keys: {', '.join(allowed)})"
            )
        missing = [k for k in names if k not in spec]
        if missing:
            raise ScenarioError(
                f"{source}: [uncertainty] {show(path)}: dist = {show(dist)} needs {missing[0]} "
                f"(its parameters: {', '.join(names)})"
            )
        params = {k: _number(source, path, spec, k) for k in names}
        scale = spec.get("scale", "absolute")
        if scale not in SCALES:
            raise ScenarioError(
                f"{source}: [uncertainty] {show(path)}: scale = {show(scale)}: must be one of "
                f"{', '.join(map(repr, SCALES))}"
            )
        if "std" in params and params["std"] <= 0:
            raise ScenarioError(
                f"{source}: [uncertainty] {show(path)}: std = {show(params['std'])}: must be > 0"
            )
        if "low" in params and params["low"] >= params["high"]:
            raise ScenarioError(
                f"{source}: [uncertainty] {show(path)}: low = {show(params['low'])} >= high = "
                f"{show(params['high'])}: must be low < high"
            )
        if dist == "truncnorm":
            mass = _truncated_mass(params)
            if not mass >= MIN_TRUNCATED_MASS:
                raise ScenarioError(
                    f"{source}: [uncertainty] {show(path)}: [low, high] = [{show(params['low'])}, "
                    f"{show(params['high'])}] holds probability {mass:.3g} of normal(mean="
                    f"{show(params['mean'])}, std={show(params['std'])}): must hold at least "
                    f"{MIN_TRUNCATED_MASS:g}"
                )
        nominal = _lookup(source, raw, path, steps)
        if dist == "seed":
            if isinstance(nominal, bool) or not isinstance(nominal, int):
                raise ScenarioError(
                    f"{source}: [uncertainty] {show(path)}: dist = 'seed' needs a whole number in "
                    f"the scenario file, found {show(nominal)}"
                )
        elif isinstance(nominal, bool) or not isinstance(nominal, int | float):
            hint = ", index it (e.g. [0])" if isinstance(nominal, list) else ""
            raise ScenarioError(
                f"{source}: [uncertainty] {show(path)}: the scenario file holds {show(nominal)} there, "
                f"not a number{hint}"
            )
        if scale == "relative" and nominal == 0:
            # nominal * (1 + x) would be 0 for every draw: a study that varies nothing
            raise ScenarioError(
                f"{source}: [uncertainty] {show(path)}: scale = 'relative' of the file's value "
                f"{show(nominal)} is {show(nominal)} for every draw: use scale = 'absolute'"
            )
        out.append(Uncertain(_format_path(steps), steps, dist, params, scale, nominal))
    return tuple(out)


def sample_sequence(seed: int, index: int) -> np.random.SeedSequence:
    """Sample ``index``'s seed sequence: ``SeedSequence(seed).spawn(n)[index]`` for any n > index."""
    return np.random.SeedSequence(seed, spawn_key=(index,))


def sample_raw(
    raw: dict[str, Any], uncertain: tuple[Uncertain, ...], seq: np.random.SeedSequence
) -> tuple[dict[str, Any], dict[str, float | int]]:
    """Draw one sample: the scenario content with the uncertain values replaced.

    Parameters
    ----------
    raw : dict
        Scenario content (not modified).
    uncertain : tuple of Uncertain
        From :func:`parse_uncertainty`.
    seq : numpy.random.SeedSequence
        The sample's sequence (:func:`sample_sequence`); key ``path`` draws from
        ``SeedSequence(seq.entropy, spawn_key=(*seq.spawn_key, crc32(path)))``.

    Returns
    -------
    (dict, dict)
        The sampled content without the ``[uncertainty]`` and ``[montecarlo]`` tables, and the
        drawn values by path.

    Examples
    --------
    >>> raw = {"platform": {"mass": 10.0}, "reference": {"type": "circle"}}
    >>> u = parse_uncertainty({"platform.mass": {"dist": "normal", "mean": 10, "std": 1}}, raw)
    >>> a, va = sample_raw(raw, u, sample_sequence(0, 3))
    >>> b, vb = sample_raw(raw, u, sample_sequence(0, 3))
    >>> va == vb and a["platform"]["mass"] == va["platform.mass"]
    True
    """
    out = {k: copy.deepcopy(v) for k, v in raw.items() if k not in RUN_TABLES}
    values: dict[str, float | int] = {}
    for u in uncertain:
        key_seq = np.random.SeedSequence(
            seq.entropy, spawn_key=(*seq.spawn_key, zlib.crc32(u.path.encode()))
        )
        value = u.draw(np.random.default_rng(key_seq))
        node: Any = out
        for step in u.steps[:-1]:
            node = node[step]
        node[u.steps[-1]] = value
        values[u.path] = value
    return out, values
