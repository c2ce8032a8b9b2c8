"""Every compiled form equals its numpy form, on random batches (1e-12 relative).

The components are found, not listed: every class in nonholo with a ``compile_*`` method is
checked, through the ``example(rng, n)`` classmethod it must provide (a random instance with
per-robot parameters where the class takes them), so that a new component is checked the day
it is added. What each ``compile_*`` is the twin of is the table :data:`FORMS`.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import zlib
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

import nonholo
from nonholo.kernels import compose
from nonholo.references.base import RefSample

N = 37  # a batch that is not a multiple of any vector width
RTOL = 1e-12


def _components() -> list[type]:
    found = []
    for info in pkgutil.walk_packages(nonholo.__path__, "nonholo."):
        if ".manipulator" in info.name or info.name.startswith("nonholo.engines"):
            continue  # (the mobile manipulator joins the core in its own issue)
        module = importlib.import_module(info.name)
        for _, cls in inspect.getmembers(module, inspect.isclass):
            if cls.__module__ != module.__name__:
                continue
            if any(name.startswith("compile_") and name in vars(cls) for name in dir(cls)):
                found.append(cls)
    return sorted(found, key=lambda c: f"{c.__module__}.{c.__qualname__}")


def _random_state(rng: np.random.Generator, n: int, nz: int = 0) -> dict[str, np.ndarray]:
    q = np.column_stack([rng.uniform(-2, 2, (n, 2)), rng.uniform(-4, 4, n)])
    V = rng.uniform(-2, 2, (n, 2))
    th_r = rng.uniform(-4, 4, n)
    ref = np.column_stack(
        [
            rng.uniform(-2, 2, (n, 2)),
            th_r,
            np.cos(th_r),
            np.sin(th_r),
            rng.uniform(0.5, 3, n),
            rng.uniform(-1, 1, n),
            rng.uniform(-1, 1, (n, 2)),
        ]
    )
    return {"q": q, "V": V, "z": rng.normal(0, 0.5, (n, nz)), "ref": ref,
            "tau": rng.uniform(-5, 5, (n, 2)), "V_dot": rng.uniform(-3, 3, (n, 2)),
            "d": rng.uniform(-0.3, 0.3, n),
            "arc": 4.0 * q[:, :1] + 4.0}  # fmt: skip  (arc lengths -4 .. 12 m: a path's ends)


def _sample(ref: np.ndarray) -> RefSample:
    return RefSample(ref[:, :3], ref[:, 5:7], ref[:, 7:9])


# compile_* name -> (inputs packed into x, number of outputs, numpy form, emitter adapter)
Form = tuple[list[str], Callable[[Any, dict[str, Any]], np.ndarray], Callable[..., Any]]


def _forms(obj: Any, s: dict[str, np.ndarray], name: str) -> tuple[list[str], np.ndarray, Any]:
    """``(x inputs, numpy outputs, make)`` for ``obj.<name>`` on the state ``s``."""
    ref, t = _sample(s["ref"]), 0.7
    if name == "compile_command":
        out = obj.command(t, s["q"], ref, s["d"])
        return ["q"], out, lambda b: _adapt(obj.compile_command(b, s["d"]), "q")
    if name == "compile_command_rate":
        out = np.concatenate(obj.command_rate(t, s["q"], s["V"], ref, s["d"]), axis=1)
        return ["q", "V"], out, lambda b: _adapt(obj.compile_command_rate(b, s["d"]), "qV")
    if name == "compile_output":
        o = obj.output(t, s["q"], s["V"], s["z"], ref)
        out = np.concatenate([o.tau, o.V_c, o.z_dot], axis=1)
        return ["q", "V", "z"], out, lambda b: obj.compile_output(b)
    if name == "compile_rate":
        if hasattr(obj, "forward_dynamics"):
            tau = obj.applied_torque(t, s["q"], s["V"], s["tau"])
            out = np.concatenate(
                [obj.kinematics(s["q"], s["V"]), obj.forward_dynamics(s["q"], s["V"], tau)], 1
            )
            return ["q", "V", "tau"], out, lambda b: _adapt(obj.compile_rate(b), "rate5")
        out = obj.kinematics(s["q"], s["V"])
        return ["q", "V"], out, lambda b: _adapt(obj.compile_rate(b), "rate3")
    if name == "compile_inverse_dynamics":
        out = obj.inverse_dynamics(s["q"], s["V"], s["V_dot"])
        return ["q", "V", "V_dot"], out, lambda b: _adapt(obj.compile_inverse_dynamics(b), "inv")
    if name == "compile_applied_torque":
        out = obj.applied_torque(t, s["q"], s["V"], s["tau"])
        emit = obj.compile_applied_torque
        return ["q", "V", "tau"], out, lambda b: _adapt(emit(b), "applied")
    if name == "compile_sample":  # a reference: the block at t for per-robot offsets
        t_r = 1.3
        r = [obj.sample(t_r, float(di)) for di in s["d"]]
        q_r = np.array([x.q_r for x in r])
        out = np.column_stack(
            [q_r, np.cos(q_r[:, 2]), np.sin(q_r[:, 2]), [x.V_r for x in r], [x.dV_r for x in r]]
        )
        emit = obj.compile_sample
        return ["q"], out, lambda b: (lambda e: lambda t, x, ref, o: e(str(t_r), o))(
            emit(b, s["d"])
        )
    if name == "compile_frenet":  # a path's Serret-Frenet errors of the pose q
        s_, y, te, g = obj.frenet(s["q"][:, :2], s["q"][:, 2])
        out = np.column_stack([s_, y, te, g.curvature, g.curvature_rate])
        return ["q"], out, lambda b: _adapt(obj.compile_frenet(b), "frenet")
    if name == "compile_evaluate":  # a path's geometry at the arc lengths s["arc"]
        g = obj.evaluate(s["arc"][:, 0])
        out = np.column_stack([g.point, g.heading, g.curvature, g.curvature_rate])
        return ["arc"], out, lambda b: _adapt(obj.compile_evaluate(b), "frenet")
    if name == "compile_torque":  # a disturbance d(t); x is not read (q: a placeholder)
        out = np.broadcast_to(obj(t), (N, 2))
        return ["q"], out, lambda b: _adapt(obj.compile_torque(b), "torque")
    if name == "compile_limit":  # an actuator at the wheel speeds phi_dot (V's values)
        out = obj(s["tau"], s["V"])
        return ["tau", "V"], out, lambda b: _adapt(obj.compile_limit(b), "limit")
    raise AssertionError(f"{type(obj).__name__}.{name}: no numpy twin known to this test")


def _adapt(emit: Any, kind: str) -> Any:
    """The emitter as ``emit(t, x, ref, out)`` over the packed inputs."""
    if emit is None:
        return None
    if kind == "q":
        return lambda t, x, ref, out: emit(t, x, ref, out)
    if kind == "qV":
        return lambda t, x, ref, out: emit(t, x, x + 3, ref, out)
    if kind in ("rate5", "rate3"):
        return lambda t, x, ref, out: emit(t, x, x + 5, out) if kind == "rate5" else emit(
            t, x, x + 3, out
        )
    if kind == "frenet":
        return lambda t, x, ref, out: emit(x, out)
    if kind == "inv":
        return lambda t, x, ref, out: emit(x, x + 3, x + 5, out)
    if kind == "torque":
        return lambda t, x, ref, out: emit(t, out)
    if kind == "limit":
        return lambda t, x, ref, out: emit(x, x + 2, out)
    return lambda t, x, ref, out: emit(t, x, x + 5, out)


CASES = [
    (cls, name)
    for cls in _components()
    for name in sorted(n for n in dir(cls) if n.startswith("compile_"))
]


def test_every_component_with_a_compiled_form_is_found() -> None:
    names = {cls.__name__ for cls, _ in CASES}
    assert {"Platform", "KinematicPlatform", "VelocityGain", "Backstepping", "Circle"} <= names


@pytest.mark.parametrize(("cls", "name"), CASES, ids=[f"{c.__name__}.{n}" for c, n in CASES])
def test_compiled_form_equals_numpy_form(cls: type, name: str) -> None:
    assert hasattr(cls, "example"), f"{cls.__name__} has a compiled form but no example(rng, n)"
    rng = np.random.default_rng(zlib.crc32(f"{cls.__name__}.{name}".encode()))  # reproducible
    obj = cls.example(rng, N)
    s = _random_state(rng, N, getattr(obj, "n_states", 0))
    inputs, expected, make = _forms(obj, s, name)
    probe = make(_Probe())
    if probe is None and name == "compile_applied_torque":  # None: the torque passes unchanged
        np.testing.assert_array_equal(expected, s["tau"])
        return
    assert probe is not None, f"{cls.__name__}.{name} returned None for its example"
    X = np.concatenate([s[k] for k in inputs], axis=1)
    run = compose.evaluator(N, X.shape[1], expected.shape[1], make)
    got = run(0.7, X, s["ref"])
    scale = np.maximum(np.abs(expected), 1.0)
    np.testing.assert_array_less(np.abs(got - expected) / scale, RTOL)


class _Probe:
    """A builder stand-in that accepts everything (to ask whether a form exists)."""

    n = N

    def params(self, *values: Any) -> int:
        return 0

    def scratch(self, k: int) -> int:
        return 0

    def array(self, value: Any) -> str:
        return "arrays[0]"

    def call(self, fn: Any, *args: Any) -> None:
        pass

    def time_function(self, n_out: int, make: Any) -> Any:
        make(self)
        return lambda t: 0
