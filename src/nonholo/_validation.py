"""Small checks shared by every constructor: one clear message per violation."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

__all__ = [
    "PER_ROBOT",
    "as_param",
    "batch_size",
    "check_param",
    "check_vector",
    "controller_expected",
    "per_robot_lengths",
    "positive_number",
    "set_positive_params",
    "show",
]


def show(value: Any) -> str:
    """A value as a message shows it: in the spelling of the scenario file, without Python's.

    Booleans are TOML's ``true`` and ``false``; numbers, numpy's included, are plain (``nan``,
    ``1.5``, ``3``, never ``np.float64(nan)``); strings are quoted (``'circle'``, a TOML literal
    string); lists and tuples show their items so; arrays are numpy's printout, shortened;
    anything else is its ``repr``.

    Examples
    --------
    >>> show(np.float64("nan")), show(True), show(np.int64(3)), show([1.0, np.False_])
    ('nan', 'true', '3', '[1.0, false]')
    """
    if isinstance(value, bool | np.bool_):
        return "true" if value else "false"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        return repr(float(value))
    if isinstance(value, list):
        return "[" + ", ".join(map(show, value)) + "]"
    if isinstance(value, tuple):
        return "(" + ", ".join(map(show, value)) + ("," if len(value) == 1 else "") + ")"
    if isinstance(value, np.ndarray):
        if value.ndim == 0:
            return show(value[()])
        if value.dtype.kind in "biuf":
            return (
                np.array2string(value, threshold=6, separator=", ")
                .replace("True", "true")
                .replace("False", "false")
            )
    return repr(value)


def as_param(name: str, value: Any) -> float | np.ndarray:
    """Return ``value`` as a float, or as a read-only 1-D float array for a batch of robots.

    Raises
    ------
    ValueError
        If the value is not a real number (or 1-D array of them), or is not finite.
    """
    if isinstance(value, bool):
        raise ValueError(f"{name} = {show(value)}: must be a real number, not a bool")
    kind = np.asarray(value).dtype.kind if not isinstance(value, str) else "U"
    if kind not in "iuf":
        raise ValueError(f"{name} = {show(value)}: must be a real number")
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {show(value)}: must be a real number") from None
    if arr.ndim > 1:
        raise ValueError(f"{name} has shape {arr.shape}: must be a number or a 1-D array")
    bad = ~np.isfinite(arr)
    if np.any(bad):
        where = "" if arr.ndim == 0 else f" (element {int(np.flatnonzero(bad)[0])})"
        raise ValueError(f"{name} = {show(value)}{where}: must be finite")
    if arr.ndim == 0:
        return float(arr)
    arr.setflags(write=False)
    return arr


def check_param(
    name: str, value: float | np.ndarray, ok: Callable[[np.ndarray], np.ndarray], rule: str
) -> None:
    """Raise ``ValueError("name = value: rule")`` where ``ok(value)`` is false."""
    arr = np.asarray(value)
    good = np.asarray(ok(arr))
    if not np.all(good):
        if arr.ndim == 0:
            raise ValueError(f"{name} = {show(value)}: {rule}")
        i = int(np.flatnonzero(~good.ravel())[0])
        raise ValueError(f"{name}[{i}] = {show(arr.ravel()[i])}: {rule}")


def check_vector(name: str, value: Any, size: int) -> np.ndarray:
    """Return ``value`` as a finite float array whose last axis has ``size`` entries."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {show(value)}: must be {size} real numbers") from None
    if arr.ndim == 0 or arr.shape[-1] != size:
        raise ValueError(f"{name} = {show(value)}: must have {size} entries on its last axis")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} = {show(value)}: must be finite")
    return arr


def set_positive_params(obj: Any, names: tuple[str, ...]) -> None:
    """Validate the fields ``names`` of a frozen dataclass as per-robot parameters > 0.

    Each becomes a float or a read-only 1-D array (:func:`as_param`); a violation raises
    ``ValueError("name = value: must be > 0")``.
    """
    for name in names:
        value = as_param(name, getattr(obj, name))
        check_param(name, value, lambda a: a > 0, "must be > 0")
        object.__setattr__(obj, name, value)


def positive_number(name: str, value: Any) -> float:
    """``value`` as one finite float > 0, or ``ValueError("name = value: rule")``."""
    if isinstance(value, bool) or isinstance(value, str):
        raise ValueError(f"{name} = {show(value)}: must be a number > 0")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {show(value)}: must be a number > 0") from None
    if not (math.isfinite(x) and x > 0):
        raise ValueError(f"{name} = {show(value)}: must be finite and > 0")
    return x


# ---------------------------------------------------------------------- batch size
#: The annotation that marks a dataclass field as a per-robot parameter: a float, or a 1-D
#: array with one value per robot (gains, masses, ...). Other array fields (a disturbance's
#: two wheel amplitudes, a path's tables) are not batch axes.
PER_ROBOT = "float | np.ndarray"


def _is_per_robot(f: dataclasses.Field[Any]) -> bool:
    return str(f.type).replace("numpy.", "np.") == PER_ROBOT


def per_robot_lengths(obj: Any, name: str, seen: set[int] | None = None) -> dict[str, int]:
    """The per-robot parameter arrays inside ``obj``, by the path a user would write, and
    their lengths.

    Each field annotated :data:`PER_ROBOT` that holds a 1-D array counts, and nested
    dataclasses are searched, their paths joined with dots. An object with a ``batch_size``
    attribute says its own length: an integer counts (keyed by its array fields if they have
    that length, else by ``name``), None means not batched.

    Parameters
    ----------
    obj : object
        A plant, controller, sensor, ... (any object; only dataclasses have fields to search).
    name : str
        What ``obj`` is called in the call (``"plant"``, ``"controller"``).
    seen : set of int, optional
        ``id`` of the objects already searched (an object met twice counts once).

    Returns
    -------
    dict
        ``{"plant.params.mass": 4, ...}``; empty if nothing in ``obj`` is per robot.

    Examples
    --------
    >>> import nonholo as nh
    >>> p = nh.Platform(nh.PlatformParams(mass=[9.0, 10.0, 11.0]))
    >>> per_robot_lengths(p, "plant")
    {'plant.params.mass': 3}
    """
    seen = set() if seen is None else seen
    if id(obj) in seen:
        return {}
    seen.add(id(obj))
    out: dict[str, int] = {}
    fields: dict[str, int] = {}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if dataclasses.is_dataclass(v):
                out.update(per_robot_lengths(v, f"{name}.{f.name}", seen))
            elif isinstance(v, np.ndarray) and v.ndim == 1 and _is_per_robot(f):
                fields[f"{name}.{f.name}"] = int(v.size)
    n = getattr(obj, "batch_size", None)
    if not hasattr(obj, "batch_size"):
        out.update(fields)
    elif isinstance(n, int) and not isinstance(n, bool):
        # the object's own word; its fields name it where they say the same
        agree = fields and all(m == n for m in fields.values())
        out.update(fields if agree else {name: n})
    return out


def batch_size(lengths: Mapping[str, int]) -> int | None:
    """The one batch size N that every per-robot argument has, or None if none is batched.

    Parameters
    ----------
    lengths : mapping
        Each batched argument, named as the caller wrote it (``"q0"``,
        ``"plant.params.mass"``), with its length (its number of robots).

    Returns
    -------
    int or None

    Raises
    ------
    ValueError
        If the lengths disagree, naming every argument with its length, grouped by length;
        or if an argument holds no robot.

    Examples
    --------
    >>> batch_size({"q0": 4, "plant.params.mass": 3, "controller.k1": 3})
    Traceback (most recent call last):
    ...
    ValueError: batch sizes disagree: q0 has 4 robots; plant.params.mass and controller.k1 have 3: every per-robot argument must have the same length N
    """
    sizes = sorted(set(lengths.values()))
    empty = [k for k, n in lengths.items() if n == 0]
    if empty:
        raise ValueError(f"{empty[0]} holds no robot (length 0): a batch needs N >= 1")
    if len(sizes) > 1:
        groups = []
        for n in dict.fromkeys(lengths.values()):  # in the order the arguments come
            names = [k for k, m in lengths.items() if m == n]
            who = names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
            verb = "has" if len(names) == 1 else "have"
            groups.append(f"{who} {verb} {n}")
        groups[0] += " robot" if next(iter(lengths.values())) == 1 else " robots"
        raise ValueError(
            f"batch sizes disagree: {'; '.join(groups)}: every per-robot argument must have "
            "the same length N"
        )
    return sizes[0] if sizes else None


# ---------------------------------------------------------------------- controllers
def controller_expected(controller: Any, takes: str, name: str = "controller") -> str:
    """The message for a ``controller`` argument that is not the controller object expected.

    A string (a name such as ``"velocity_gain"``) is told that an object is expected, which
    class that name stands for, and where names do work: a scenario file's ``[controller]``
    table and ``nonholo compare --controllers``. Any other object is told what kind of
    controller the plant takes and how to build one.

    Parameters
    ----------
    controller : object
        What was passed.
    takes : {"torque", "velocity"}
        What the plant takes: wheel torques (a dynamic ``Platform``: a ``TorqueController``)
        or a velocity command (a ``KinematicPlatform``: a ``KinematicController``).
    name : str
        The argument's name in the call.

    Returns
    -------
    str
        One line, ``"<name> = <value>: ..."``.

    Examples
    --------
    >>> print(controller_expected("velocity_gain", "velocity"))  # doctest: +NORMALIZE_WHITESPACE
    controller = 'velocity_gain': a controller object is expected, not a name; in Python build
    it, e.g. VelocityGain(k1=2.0, k2=2.0) (nonholo.controllers); a name picks a controller in a
    scenario file ([controller] kinematic = 'velocity_gain', run with
    nonholo.scenario.load_scenario(path).run()) or in nonholo compare --controllers
    (nonholo.compare.CONTROLLERS)
    """
    from nonholo.scenario import KINEMATIC_LAWS, TORQUE_LAWS

    if takes not in ("torque", "velocity"):
        raise ValueError(f"takes = {show(takes)}: must be 'torque' or 'velocity'")

    def cls(entry: Any) -> str:
        return getattr(entry.factory, "__name__", "the controller")

    if not isinstance(controller, str):
        if takes == "torque":
            return (
                f"{name} = {type(controller).__name__}: a dynamic Platform takes wheel torques; "
                "wrap a velocity law in Backstepping(law, model=plant, k4=...) or use "
                "KinematicPlatform"
            )
        return (
            f"{name} = {type(controller).__name__}: a KinematicPlatform takes a velocity "
            "command; pass a KinematicController such as VelocityGain"
        )
    law = KINEMATIC_LAWS.get(controller)
    torque = TORQUE_LAWS.get(controller)
    velocity_gain = "VelocityGain(k1=2.0, k2=2.0)"
    if law is not None:
        obj = velocity_gain if controller == "velocity_gain" else f"{cls(law)}(...)"
        if takes == "torque":
            obj = f"Backstepping({obj}, model=plant, k4=10.0)"
        what, key = f"build it, e.g. {obj}", f"kinematic = {show(controller)}"
    elif torque is not None:
        key = f"torque = {show(controller)}"
        if takes == "torque":
            what = f"build it, e.g. {cls(torque)}({velocity_gain}, model=plant, ...)"
        else:
            what = (
                f"{show(controller)} is a torque law, for a dynamic Platform; a "
                f"KinematicPlatform takes a velocity law such as {velocity_gain}"
            )
    else:
        known = ", ".join(map(show, [*KINEMATIC_LAWS, *TORQUE_LAWS]))
        return (
            f"{name} = {show(controller)}: a controller object is expected, not a string; a "
            f"scenario file's [controller] table names one of {known}"
        )
    return (
        f"{name} = {show(controller)}: a controller object is expected, not a name; in Python "
        f"{what} (nonholo.controllers); a name picks a controller in a scenario file "
        f"([controller] {key}, run with nonholo.scenario.load_scenario(path).run()) or in "
        "nonholo compare --controllers (nonholo.compare.CONTROLLERS)"
    )
