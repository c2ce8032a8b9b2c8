"""The sympy derivation of Eq. (1)-(9) against the numeric Platform, and what it shows about the print.

Symbolic vs numeric: every Platform method must equal the first-principles derivation of
:mod:`nonholo.models.symbolic` at random states and random parameters with ``com_offset != 0``.
Symbolic facts: ``A S = 0``, the Christoffel ``C`` reproduces the Euler-Lagrange equations, the
reduced matrices of NOTES.md item 4, and the printed ``C`` (NOTES.md item 1) breaking energy
conservation where the corrected one keeps it.
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass

import numpy as np
import pytest

from testdeps import require

sp = require("sympy")

from nonholo.models import Platform, PlatformParams  # noqa: E402
from nonholo.models.symbolic import (  # noqa: E402
    QUANTITIES,
    PlatformEquations,
    derive_platform,
    latex_report,
    printed_equations,
)

# Every test here needs the derivation, which takes 6 s (physical) and 15 s (paper) of sympy in
# each process: the file runs in the full suite (CI), not in the fast `-m "not slow"` subset.
pytestmark = pytest.mark.slow

MODELS = ("physical", "paper")
SEED = 20240917
N_PARAM_SETS = 4
N_STATES = 8
RTOL = 1e-12


def random_params(rng: np.random.Generator, model: str) -> PlatformParams:
    """Random parameters with ``com_offset`` bounded away from 0; ``I > m d^2`` for the paper."""
    mass = rng.uniform(1.0, 20.0)
    com_offset = rng.choice([-1.0, 1.0]) * rng.uniform(0.05, 1.0)
    inertia = rng.uniform(0.5, 10.0)
    if model == "paper":
        inertia += mass * com_offset**2  # the paper's I is about (x, y), not the COM
    return PlatformParams(
        mass=mass,
        inertia=inertia,
        com_offset=com_offset,
        wheel_radius=rng.uniform(0.1, 2.0),
        half_track=rng.uniform(0.1, 1.0),
        friction=rng.uniform(0.0, 2.0),
        coulomb=rng.uniform(0.0, 2.0),
        coulomb_width=rng.uniform(0.05, 1.0),
    )


@dataclass(frozen=True)
class Case:
    eqs: PlatformEquations
    plant: Platform
    params: PlatformParams
    q: np.ndarray
    q_dot: np.ndarray  # unconstrained
    V: np.ndarray
    V_dot: np.ndarray
    tau: np.ndarray


@pytest.fixture(
    scope="module",
    params=[(model, k) for model in MODELS for k in range(N_PARAM_SETS)],
    ids=lambda p: f"{p[0]}-{p[1]}",
)
def case(request: pytest.FixtureRequest) -> Case:
    model, k = request.param
    rng = np.random.default_rng([SEED, MODELS.index(model), k])
    params = random_params(rng, model)
    q = np.column_stack(
        [
            rng.uniform(-5, 5, N_STATES),
            rng.uniform(-5, 5, N_STATES),
            rng.uniform(-np.pi, np.pi, N_STATES),
        ]
    )
    return Case(
        eqs=derive_platform(model),
        plant=Platform(params, model=model),
        params=params,
        q=q,
        q_dot=rng.uniform(-2, 2, (N_STATES, 3)),
        V=rng.uniform(-2, 2, (N_STATES, 2)),
        V_dot=rng.uniform(-2, 2, (N_STATES, 2)),
        tau=rng.uniform(-5, 5, (N_STATES, 2)),
    )


def assert_close(actual: np.ndarray, expected: np.ndarray) -> None:
    actual, expected = np.asarray(actual), np.asarray(expected)
    assert actual.shape == expected.shape
    scale = max(1.0, float(np.max(np.abs(expected))))
    np.testing.assert_allclose(actual, expected, rtol=RTOL, atol=RTOL * scale)


def is_zero(expr: object) -> bool:
    """Whether an expression or matrix simplifies to zero (a proof when it returns True)."""
    if isinstance(expr, sp.MatrixBase):
        return all(is_zero(e) for e in expr)
    return sp.simplify(sp.expand(expr)) == 0


# ---------------------------------------------------------------- symbolic vs numeric
# method -> (numeric call, symbolic quantity, state arguments of the quantity)
METHODS = {
    "mass_matrix": (lambda c: c.plant.mass_matrix(c.q), "M", ("q",)),
    "coriolis_matrix": (lambda c: c.plant.coriolis_matrix(c.q, c.q_dot), "C", ("q", "q_dot")),
    "input_matrix": (lambda c: c.plant.input_matrix(c.q), "E", ("q",)),
    "constraint_matrix": (lambda c: c.plant.constraint_matrix(c.q), "A", ("q",)),
    "null_space": (lambda c: c.plant.null_space(c.q), "S", ("q",)),
    "null_space_rate": (lambda c: c.plant.null_space_rate(c.q, c.V), "S_dot", ("q", "V")),
    "friction_force": (lambda c: c.plant.friction_force(c.q, c.q_dot), "F", ("q", "q_dot")),
    "reduced_mass_matrix": (lambda c: c.plant.reduced_mass_matrix(c.q), "Mbar", ("q",)),
    "reduced_coriolis_matrix": (
        lambda c: c.plant.reduced_coriolis_matrix(c.q, c.V),
        "Cbar",
        ("q", "V"),
    ),
    "reduced_input_matrix": (lambda c: c.plant.reduced_input_matrix(c.q), "Bbar", ("q",)),
    "reduced_friction": (lambda c: c.plant.reduced_friction(c.q, c.V), "Fbar", ("q", "V")),
    "forward_dynamics": (
        lambda c: c.plant.forward_dynamics(c.q, c.V, c.tau),
        "reduced_rhs",
        ("q", "V", "tau"),
    ),
}


@pytest.mark.slow
@pytest.mark.parametrize("method", list(METHODS))
def test_numeric_method_matches_derivation(case: Case, method: str) -> None:
    numeric, quantity, args = METHODS[method]
    kwargs = {a: getattr(case, a) for a in args}
    expected = case.eqs.evaluate(quantity, case.params, **kwargs)
    assert expected.shape[0] == N_STATES
    assert_close(numeric(case), expected)


@pytest.mark.slow
def test_kinetic_energy_matches_derivation(case: Case) -> None:
    q_dot = np.einsum("...ij,...j->...i", case.eqs.evaluate("S", case.params, q=case.q), case.V)
    expected = case.eqs.evaluate("kinetic_energy", case.params, q=case.q, q_dot=q_dot)
    assert np.all(expected > 0)
    assert_close(case.plant.kinetic_energy(case.q, case.V), expected)


def test_constrained_dynamics_matches_derivation(case: Case) -> None:
    q_dot = case.plant.kinematics(case.q, case.V)
    q_ddot, lam = case.plant.constrained_dynamics(case.q, q_dot, case.tau)
    kw = {"q": case.q, "V": case.V, "tau": case.tau}
    assert_close(lam, case.eqs.evaluate("lam", case.params, **kw))
    assert_close(q_ddot, case.eqs.evaluate("q_ddot", case.params, **kw))


def test_kinematics_and_wheel_speeds_match_derivation(case: Case) -> None:
    S = case.eqs.evaluate("S", case.params, q=case.q)
    q_dot = np.einsum("...ij,...j->...i", S, case.V)
    assert_close(case.plant.kinematics(case.q, case.V), q_dot)
    J_phi = case.eqs.evaluate("J_phi", case.params, q=case.q)
    phi_dot = np.einsum("...ij,...j->...i", J_phi, q_dot)
    assert_close(case.plant.wheel_speeds(case.V), phi_dot)


def test_power_matches_derivation(case: Case) -> None:
    """Input power ``tau . phi_dot = V . Bbar tau``; friction power ``tau_f . phi_dot = V . Fbar``."""
    Bbar = case.eqs.evaluate("Bbar", case.params, q=case.q)
    Fbar = case.eqs.evaluate("Fbar", case.params, q=case.q, V=case.V)
    assert_close(
        case.plant.input_power(case.V, case.tau),
        np.einsum("...i,...ij,...j->...", case.V, Bbar, case.tau),
    )
    assert_close(case.plant.friction_power(case.V), np.einsum("...i,...i->...", case.V, Fbar))


def test_inverse_dynamics_inverts_derived_dynamics(case: Case) -> None:
    tau = case.plant.inverse_dynamics(case.q, case.V, case.V_dot)
    V_dot = case.eqs.evaluate("reduced_rhs", case.params, q=case.q, V=case.V, tau=tau)
    assert_close(V_dot, case.V_dot)


@pytest.mark.parametrize("model", MODELS)
def test_batched_params_match_derivation(model: str) -> None:
    """Each robot of a batch with its own parameters equals the derivation at its own numbers."""
    rng = np.random.default_rng([SEED, 99, MODELS.index(model)])
    sets = [random_params(rng, model) for _ in range(N_STATES)]
    params = PlatformParams(
        **{k: np.array([getattr(p, k) for p in sets]) for k in sets[0].as_dict()}
    )
    eqs, plant = derive_platform(model), Platform(params, model=model)
    q = rng.uniform(-np.pi, np.pi, (N_STATES, 3))
    V, tau = rng.uniform(-2, 2, (N_STATES, 2)), rng.uniform(-5, 5, (N_STATES, 2))
    batched = eqs.evaluate("reduced_rhs", params, q=q, V=V, tau=tau)
    one_by_one = np.stack(
        [eqs.evaluate("reduced_rhs", p, q=q[i], V=V[i], tau=tau[i]) for i, p in enumerate(sets)]
    )
    assert_close(batched, one_by_one)
    assert_close(plant.forward_dynamics(q, V, tau), batched)
    assert_close(plant.mass_matrix(q), eqs.evaluate("M", params, q=q))


# ---------------------------------------------------------------- symbolic facts
@pytest.fixture(scope="module", params=MODELS)
def eqs(request: pytest.FixtureRequest) -> PlatformEquations:
    return derive_platform(request.param)


def test_null_space_annihilates_constraint(eqs: PlatformEquations) -> None:
    assert eqs.constraint_residual.shape == (1, 2)
    assert is_zero(eqs.constraint_residual)
    assert is_zero(eqs.A * eqs.S)
    assert eqs.S.rank(simplify=True) == 2


def test_coriolis_equals_euler_lagrange(eqs: PlatformEquations) -> None:
    """``C q_dot = d/dt dT/dq_dot - dT/dq - M q_ddot``, redone here with functions of time."""
    s = eqs.symbols
    t = sp.Symbol("t")
    path = [sp.Function(name)(t) for name in ("x", "y", "theta")]
    on_path = dict(zip(s["q"], path, strict=True))
    on_path.update(zip(s["q_dot"], [p.diff(t) for p in path], strict=True))
    L = eqs.kinetic_energy.subs(on_path)
    euler_lagrange = sp.Matrix([sp.diff(sp.diff(L, p.diff(t)), t) - sp.diff(L, p) for p in path])
    M = eqs.M.subs(on_path)
    C = eqs.C.subs(on_path)
    qd = sp.Matrix([p.diff(t) for p in path])
    qdd = sp.Matrix([p.diff(t, 2) for p in path])
    assert is_zero(euler_lagrange - M * qdd - C * qd)
    assert is_zero(eqs.coriolis_residual)
    assert is_zero(eqs.M - sp.hessian(eqs.kinetic_energy, list(s["q_dot"])))


def test_kkt_accelerations_equal_reduced_dynamics(eqs: PlatformEquations) -> None:
    """Two formulations: the multiplier solve gives ``q_ddot = S V_dot + S_dot V``."""
    assert is_zero(eqs.q_ddot - (eqs.S * eqs.reduced_rhs + eqs.S_dot * eqs.symbols["V"]))


def test_physical_reduced_matrices() -> None:
    eqs = derive_platform("physical")
    m, I_, d, w = (eqs.symbols[k] for k in ("m", "I", "d", "w"))
    assert is_zero(eqs.M - sp.diag(m, m, I_))
    assert is_zero(eqs.C)
    assert is_zero(eqs.Cbar - m * d * sp.Matrix([[0, -w], [w, 0]]))
    assert is_zero(eqs.Mbar - sp.diag(m, I_ + m * d**2))


def test_paper_reduced_matrices() -> None:
    eqs = derive_platform("paper")
    m, I_, d = (eqs.symbols[k] for k in ("m", "I", "d"))
    assert is_zero(eqs.Mbar - sp.diag(m, I_ - m * d**2))
    assert is_zero(eqs.Cbar)


def test_reduced_input_and_friction(eqs: PlatformEquations) -> None:
    """NOTES.md item 4: ``Bbar = (1/rho)[[1, 1], [R, -R]]``; ``Fbar = Bbar tau_f(Bbar^T V)``."""
    s = eqs.symbols
    Bbar = sp.Matrix([[1, 1], [s["R"], -s["R"]]]) / s["rho"]
    assert is_zero(eqs.Bbar - Bbar)
    phi_dot = Bbar.T * s["V"]
    coulomb = phi_dot.applyfunc(lambda p: s["c"] * sp.tanh(p / s["w_c"]))
    assert is_zero(eqs.Fbar - Bbar * (s["f"] * phi_dot + coulomb))
    assert is_zero(eqs.Fbar.subs(s["c"], 0) - s["f"] * Bbar * Bbar.T * s["V"])
    assert is_zero(eqs.E - eqs.J_phi.T)


def test_paper_model_reproduces_print_except_coriolis() -> None:
    eqs = derive_platform("paper")
    printed = printed_equations(eqs)
    for name in ("M", "E", "A", "S"):
        assert is_zero(getattr(eqs, name) - printed[name]), name
    assert not is_zero(eqs.C - printed["C"])
    along = dict(zip(eqs.symbols["q_dot"], eqs.S * eqs.symbols["V"], strict=True))
    assert is_zero(eqs.lam - printed["lam"].subs(along))


def test_physical_model_departs_from_printed_mass_matrix() -> None:
    eqs = derive_platform("physical")
    printed = printed_equations(eqs)
    assert not is_zero(eqs.M - printed["M"])
    assert is_zero((eqs.M - printed["M"]).subs(eqs.symbols["d"], 0))
    for name in ("E", "A", "S"):
        assert is_zero(getattr(eqs, name) - printed[name]), name


def _printed_reduced_coriolis(eqs: PlatformEquations) -> sp.Matrix:
    s = eqs.symbols
    along = dict(zip(s["q_dot"], eqs.S * s["V"], strict=True))
    C_print = printed_equations(eqs)["C"].subs(along)
    return eqs.S.T * (eqs.M * eqs.S_dot + C_print * eqs.S)


def _at_sample_point(expr: sp.Expr, eqs: PlatformEquations) -> float:
    s = eqs.symbols
    point = {s["m"]: 10, s["I"]: 5, s["d"]: sp.Rational(1, 2), s["theta"]: sp.Rational(7, 10)}
    point.update({s["v"]: 2, s["w"]: sp.Rational(3, 2)})
    return float(expr.subs(point))


def test_corrected_coriolis_conserves_energy(eqs: PlatformEquations) -> None:
    """With tau = 0, f = c = 0: dT/dt = -V^T Cbar V = 0, and q_dot^T (M_dot/2 - C) q_dot = 0."""
    s = eqs.symbols
    V = s["V"]
    assert is_zero((V.T * eqs.Cbar * V)[0, 0])
    q_dot = eqs.S * V
    along = dict(zip(s["q_dot"], q_dot, strict=True))
    M_dot = eqs.M.diff(s["theta"]) * s["w"]
    assert is_zero((q_dot.T * (M_dot / 2 - eqs.C.subs(along)) * q_dot)[0, 0])
    # and the rate of T along the derived unforced motion is zero
    T = eqs.kinetic_energy
    unforced = {s["tau1"]: 0, s["tau2"]: 0, s["f"]: 0, s["c"]: 0}
    qdd = eqs.q_ddot.subs(unforced)
    T_dot = sum(sp.diff(T, qi) * qdi for qi, qdi in zip(s["q"], s["q_dot"], strict=True)) + sum(
        sp.diff(T, qdi) * qddi for qdi, qddi in zip(s["q_dot"], qdd, strict=True)
    )
    assert is_zero(T_dot.subs(along))


def test_printed_coriolis_breaks_energy_conservation() -> None:
    eqs = derive_platform("paper")
    s = eqs.symbols
    V = s["V"]
    power = (V.T * _printed_reduced_coriolis(eqs) * V)[0, 0]
    # nonzero proved by a value, since simplify failing to reach 0 would prove nothing
    assert abs(_at_sample_point(power, eqs)) > 1.0
    q_dot = eqs.S * V
    along = dict(zip(s["q_dot"], q_dot, strict=True))
    M_dot = eqs.M.diff(s["theta"]) * s["w"]
    C_print = printed_equations(eqs)["C"].subs(along)
    work_rate = (q_dot.T * (M_dot / 2 - C_print) * q_dot)[0, 0]
    assert abs(_at_sample_point(work_rate, eqs)) > 1.0


# ---------------------------------------------------------------- report and API
@pytest.mark.parametrize("model", MODELS)
def test_latex_report_labels_equations(model: str) -> None:
    report = latex_report(model)
    assert "\\begin" in report and "\\left[" in report
    for label in ("Eq. (1)", "Eq. (2)", "Eq. (4)-(6)", "Eq. (8)", "Eq. (9)", "Eq. (10)"):
        assert label in report, label
    assert "\\lambda" in report
    assert "not implemented" in report
    assert "NOTES.md item 3" in report


def test_latex_report_notes_departures() -> None:
    paper, physical = latex_report("paper"), latex_report("physical")
    assert "NOTES.md item 1" in paper
    assert "I - d^{2} m" in paper and "I + d^{2} m" in physical
    assert "\\lambda = - m v \\omega" in paper


def test_evaluate_rejects_bad_requests() -> None:
    eqs = derive_platform("physical")
    params = PlatformParams()
    with pytest.raises(ValueError, match="quantity"):
        eqs.evaluate("Mhat", params)
    with pytest.raises(ValueError, match="tau"):
        eqs.evaluate("reduced_rhs", params, q=np.zeros(3), V=np.zeros(2))
    with pytest.raises(ValueError, match="shape"):
        eqs.evaluate("M", params, q=np.zeros(2))
    with pytest.raises(ValueError, match="model"):
        derive_platform("printed")


def test_evaluate_every_quantity_has_documented_shape() -> None:
    eqs = derive_platform("paper")
    params = PlatformParams(inertia=8.0, com_offset=0.3)
    kw = {
        "q": np.zeros((5, 3)),
        "q_dot": np.ones((5, 3)),
        "V": np.ones((5, 2)),
        "tau": np.ones((5, 2)),
    }
    for name in QUANTITIES:
        expr = getattr(eqs, name)
        out = eqs.evaluate(name, params, **kw)
        if isinstance(expr, sp.MatrixBase):
            expected = (5, expr.shape[0]) if expr.shape[1] == 1 else (5, *expr.shape)
        else:
            expected = (5,)
        assert out.shape == expected, name
        assert np.all(np.isfinite(out)), name


@pytest.mark.slow
def test_models_package_does_not_import_sympy() -> None:
    code = "import sys, nonholo.models; print('sympy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
