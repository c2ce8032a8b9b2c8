"""Every compiled form of the mobile manipulator equals its numpy form (1e-12 relative).

As ``tests/test_compiled_forms.py`` for the platform: the classes are found, not listed (every
class of ``nonholo.manipulator`` with a ``compile_*`` method), each drawn by its
``example(rng, n)``, and each form evaluated robot by robot in a compiled one-shot loop
(:func:`nonholo.kernels.compose.evaluator`) on a random batch. The whole-body reference block
(``references.MM_REF_ROWS`` rows) travels in the evaluator's input rows.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import zlib
from typing import Any

import numpy as np
import pytest

import nonholo.manipulator
from nonholo.kernels import compose
from nonholo.manipulator.references import MM_REF_ROWS, EESample, WholeBodySample
from nonholo.references.base import RefSample

N = 11
RTOL = 1e-12


def _components() -> list[type]:
    found = []
    for info in pkgutil.walk_packages(nonholo.manipulator.__path__, "nonholo.manipulator."):
        module = importlib.import_module(info.name)
        for _, cls in inspect.getmembers(module, inspect.isclass):
            if cls.__module__ == module.__name__ and any(
                name.startswith("compile_") and name in vars(cls) for name in dir(cls)
            ):
                found.append(cls)
    return sorted(found, key=lambda c: f"{c.__module__}.{c.__qualname__}")


def _model(obj: Any) -> Any:
    return getattr(obj, "model", obj)


def _state(rng: np.random.Generator, model: Any, nz: int) -> dict[str, np.ndarray]:
    nq, nn = model.n_q, model.n_nu
    th_r = rng.uniform(-4, 4, N)
    base = np.column_stack(
        [rng.uniform(-2, 2, (N, 2)), th_r, np.cos(th_r), np.sin(th_r),
         rng.uniform(0.5, 3, N), rng.uniform(-1, 1, N), rng.uniform(-1, 1, (N, 2))]
    )  # fmt: skip
    ee = rng.uniform(-1.5, 1.5, (N, 9))
    return {
        "q": rng.uniform(-2, 2, (N, nq)),
        "nu": rng.uniform(-2, 2, (N, nn)),
        "z": rng.normal(0, 0.5, (N, nz)),
        "tau": rng.uniform(-5, 5, (N, nn)),
        "nu_dot": rng.uniform(-3, 3, (N, nn)),
        "q_dot": rng.uniform(-2, 2, (N, nq)),
        "q_ddot": rng.uniform(-3, 3, (N, nq)),
        "ref": np.concatenate([base, ee], axis=1),
    }


COND = 20.0


def _away_from_singularities(rng: np.random.Generator, obj: Any, s: dict[str, np.ndarray]) -> None:
    """Redraw the arm angles of robots where a law defined away from the arm's singularities
    (it has ``task_condition``: the whole-body laws of ``robust``) meets ``cond(J_a) > COND``;
    near them the command's rounding grows as the condition number squared, in either form."""
    if not hasattr(obj, "task_condition"):
        return
    q = s["q"]
    for _ in range(1000):
        bad = obj.task_condition(q) > COND
        if not bad.any():
            return
        q[bad, 3:] = rng.uniform(-2, 2, (int(bad.sum()), q.shape[1] - 3))
    raise AssertionError(f"{type(obj).__name__}: no arm configuration with cond(J_a) <= {COND}")


def _sample(ref: np.ndarray) -> WholeBodySample:
    ee = EESample(ref[:, 9:12], ref[:, 12:15], ref[:, 15:18])
    return WholeBodySample(ee, RefSample(ref[:, :3], ref[:, 5:7], ref[:, 7:9]))


def _forms(obj: Any, s: dict[str, np.ndarray], name: str) -> tuple[list[str], np.ndarray, Any]:
    """``(inputs packed into x, numpy outputs, make)``; make's emitter takes (t, x, ref, out)."""
    m = _model(obj)
    nq, nn, t = m.n_q, m.n_nu, 0.7
    q, nu = s["q"], s["nu"]
    if name == "compile_output":
        o = obj.output(t, q, nu, s["z"], _sample(s["ref"]))
        out = np.concatenate([o.tau, o.V_c, o.z_dot], axis=1)
        nz = s["z"].shape[1]
        off = nq + nn + nz

        def make(b: Any) -> Any:
            emit = obj.compile_output(b)
            return lambda t, x, ref, o: emit(t, x, x + off, o)

        return ["q", "nu", "z", "ref"], out, make
    if name == "compile_rate":
        tau = obj.applied_torque(t, q, nu, s["tau"])
        out = np.concatenate([obj.kinematics(q, nu), obj.forward_dynamics(q, nu, tau)], 1)
        return ["q", "nu", "tau"], out, lambda b: _adapt(obj.compile_rate(b), "rate", nq, nn)
    if name == "compile_applied_torque":
        out = obj.applied_torque(t, q, nu, s["tau"])
        return ["q", "nu", "tau"], out, lambda b: _adapt(obj.compile_applied_torque(b), "rate", nq, nn)
    if name == "compile_reduced_dynamics":
        M, h = obj.reduced_dynamics(q, nu)
        out = np.concatenate([M.reshape(N, -1), h], 1)
        return ["q", "nu"], out, lambda b: _adapt(obj.compile_reduced_dynamics(b), "dyn", nq, nn)
    if name == "compile_bias_terms":  # the bias of reduced_dynamics alone
        out = obj.reduced_dynamics(q, nu)[1]
        return ["q", "nu"], out, lambda b: _adapt(obj.compile_bias_terms(b), "qn", nq, nn)
    if name == "compile_task_terms":
        p, J, drift = obj.task_terms(q, nu)
        out = np.concatenate([p, J.reshape(N, -1), drift], 1)
        return ["q", "nu"], out, lambda b: _adapt(obj.compile_task_terms(b), "task", nq, nn)
    if name == "compile_inverse_dynamics":
        out = obj.inverse_dynamics(q, nu, s["nu_dot"])
        return ["q", "nu", "nu_dot"], out, lambda b: _adapt(obj.compile_inverse_dynamics(b), "qnx", nq, nn)
    if name == "compile_forward_dynamics":
        out = obj.forward_dynamics(q, nu, s["tau"])
        return ["q", "nu", "tau"], out, lambda b: _adapt(obj.compile_forward_dynamics(b), "qnx", nq, nn)
    if name in ("compile_bias", "compile_ee_acceleration"):
        numpy = obj.bias if name == "compile_bias" else obj.ee_acceleration
        out = numpy(q, s["q_dot"], s["q_ddot"])
        emit = getattr(obj, name)
        return ["q", "q_dot", "q_ddot"], out, lambda b: _adapt(emit(b), "qvv", nq, nn)
    if name == "compile_torques_for":
        out = obj.torques_for(s["tau"])
        return ["tau"], out, lambda b: _adapt(obj.compile_torques_for(b), "u", nq, nn)
    raise AssertionError(f"{type(obj).__name__}.{name}: no numpy twin known to this test")


def _adapt(emit: Any, kind: str, nq: int, nn: int) -> Any:
    if emit is None:
        return None
    if kind == "rate":
        return lambda t, x, ref, out: emit(t, x, x + nq + nn, out)
    if kind == "dyn":
        return lambda t, x, ref, out: emit(x, x + nq, out, out + nn * nn)
    if kind == "task":
        return lambda t, x, ref, out: emit(x, x + nq, out, out + 3, out + 3 + 3 * nn)
    if kind == "qvv":
        return lambda t, x, ref, out: emit(x, x + nq, x + 2 * nq, out)
    if kind == "qn":
        return lambda t, x, ref, out: emit(x, x + nq, out)
    if kind == "qnx":
        return lambda t, x, ref, out: emit(x, x + nq, x + nq + nn, out)
    return lambda t, x, ref, out: emit(x, out)


CASES = [
    (cls, name)
    for cls in _components()
    for name in sorted(n for n in dir(cls) if n.startswith("compile_"))
]


def test_the_manipulator_components_are_found() -> None:
    names = {cls.__name__ for cls, _ in CASES}
    assert {"MobileManipulator", "WholeBodyIOL", "DecentralizedTracking"} <= names


@pytest.mark.slow
@pytest.mark.parametrize(("cls", "name"), CASES, ids=[f"{c.__name__}.{n}" for c, n in CASES])
def test_compiled_form_equals_numpy_form(cls: type, name: str) -> None:
    assert hasattr(cls, "example"), f"{cls.__name__} has a compiled form but no example(rng, n)"
    rng = np.random.default_rng(zlib.crc32(f"{cls.__name__}.{name}".encode()))
    obj = cls.example(rng, N)
    s = _state(rng, _model(obj), getattr(obj, "n_states", 0))
    _away_from_singularities(rng, obj, s)
    inputs, expected, make = _forms(obj, s, name)
    X = np.concatenate([s[k] for k in inputs], axis=1)
    if name == "compile_applied_torque" and make(_Probe()) is None:
        np.testing.assert_array_equal(expected, s["tau"])  # None: the torque passes unchanged
        return
    run = compose.evaluator(N, X.shape[1], expected.shape[1], make)
    got = run(0.7, X, np.zeros((N, 9)))
    scale = np.maximum(np.abs(expected), 1.0)
    np.testing.assert_array_less(np.abs(got - expected) / scale, RTOL)
    assert MM_REF_ROWS == 18


class _Probe:
    """A builder stand-in that accepts everything (to ask whether a form exists)."""

    n = N

    def params(self, *values: Any) -> int:
        return 0

    def scratch(self, k: int) -> int:
        return 0

    def call(self, fn: Any, *args: Any) -> None:
        pass
