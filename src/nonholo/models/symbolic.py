r"""Symbolic derivation of the platform equations, Eq. (1)-(9), from first principles.

This module needs the optional dependency sympy (``pip install nonholo[symbolic]``) and is
imported only on demand; :mod:`nonholo.models` does not import it. It is the reference the
numeric :class:`~nonholo.models.platform.Platform` is tested against, and the source of the
``nonholo equations`` report.

States
    ``q = (x, y, theta)``: the tracked point (x, y) (m) and the heading (rad), with rates
    ``q_dot`` and accelerations ``q_ddot``.
    ``V = (v, w)``: the axle midpoint's forward speed (m/s) and the yaw rate (rad/s), Eq. (6).
Inputs
    ``tau = (tau1, tau2)``: right and left wheel torques (N m).
Parameters
    Symbols ``m, I, d, rho, R, f, c, w_c`` for the fields ``mass, inertia, com_offset,
    wheel_radius, half_track, friction, coulomb, coulomb_width`` of :class:`~nonholo.models.params.PlatformParams`.
Outputs
    :class:`PlatformEquations`: ``M, C, A, S, S_dot, J_phi, E, F, Mbar, Cbar, Bbar, Fbar,
    reduced_rhs, q_ddot, lam, kinetic_energy``, each a sympy expression that
    :meth:`PlatformEquations.evaluate` turns into numbers.

The derivation starts from where the mass is and how the wheels roll, never from the printed
matrices:

1. The kinetic energy :math:`T(q, \dot q)` of the body; :math:`M = \partial^2 T/\partial\dot q^2`
   and :math:`C` from the Christoffel symbols of :math:`M`, checked against the Euler-Lagrange
   equations (``coriolis_residual``).
2. The axle midpoint :math:`p_a = (x - d\cos\theta, y - d\sin\theta)` has no lateral velocity:
   :math:`A = n^T \partial p_a/\partial q` with :math:`n = (-\sin\theta, \cos\theta)`.
3. :math:`S` from rigid-body kinematics (the tracked point is :math:`d` ahead of the axle
   midpoint, which moves forward at :math:`v`), checked by :math:`AS = 0`
   (``constraint_residual``).
4. Wheel centres at lateral offsets :math:`\mp R` roll without slip, giving
   :math:`\dot\varphi = J_\varphi \dot q`; virtual power gives :math:`E = J_\varphi^T` and
   the wheel friction :math:`F = E\,(f\dot\varphi + c\tanh(\dot\varphi / w_c))`, viscous plus
   smoothed Coulomb.
5. The reduced equations of Eq. (7)-(9) and the multiplier :math:`\lambda` of Eq. (1)-(2) from
   the KKT system along a constrained motion :math:`\dot q = S V`.

Models (``docs/NOTES.md`` items 1, 3, 4):

``"physical"``
    The stated geometry: the COM is the tracked point, ``d`` ahead of the axle midpoint, and
    :math:`I` is about the COM, :math:`T = \tfrac m2(\dot x^2 + \dot y^2) + \tfrac I2\dot\theta^2`.
``"paper"``
    The body whose COM lies on the axle midpoint, with (x, y) a point ``d`` ahead of it and
    :math:`I` the inertia about (x, y), so :math:`I_c = I - m d^2` about the COM. This reproduces
    the printed :math:`M` and the corrected :math:`C`.

References
----------
.. [1] The Robust Control of the Mobile Manipulator Controlled by Velocity Gain Method,
   NSC 92-2213-E-164-001, Section 2.
.. [2] R. Fierro and F. L. Lewis, "Control of a nonholonomic mobile robot using neural
   networks", IEEE Trans. Neural Networks 9(4), 1998.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import cache
from types import MappingProxyType
from typing import Any

import numpy as np
import sympy as sp

from nonholo._validation import show
from nonholo.models.params import PlatformParams
from nonholo.models.platform import MODELS

__all__ = [
    "QUANTITIES",
    "PlatformEquations",
    "derive_platform",
    "latex_report",
    "printed_equations",
]

#: Names accepted by :meth:`PlatformEquations.evaluate`.
QUANTITIES = (
    "kinetic_energy",
    "M",
    "C",
    "A",
    "S",
    "S_dot",
    "J_phi",
    "E",
    "F",
    "Mbar",
    "Cbar",
    "Bbar",
    "Fbar",
    "reduced_rhs",
    "q_ddot",
    "lam",
)

# PlatformParams field for each parameter symbol.
_PARAM_FIELDS = {
    "m": "mass",
    "I": "inertia",
    "d": "com_offset",
    "rho": "wheel_radius",
    "R": "half_track",
    "f": "friction",
    "c": "coulomb",
    "w_c": "coulomb_width",
}
_STATE_GROUPS = ("q", "q_dot", "V", "tau")

Expr = sp.Expr | sp.ImmutableMatrix


@dataclass(frozen=True, eq=False)
class PlatformEquations:
    r"""Equations of one platform model, as sympy expressions.

    Built by :func:`derive_platform`; not meant to be constructed by hand.

    Attributes
    ----------
    model : str
        ``"physical"`` or ``"paper"``.
    symbols : Mapping[str, sympy.Symbol or sympy.ImmutableMatrix]
        ``"q"``, ``"q_dot"``, ``"q_ddot"`` (3x1), ``"V"``, ``"V_dot"``, ``"tau"`` (2x1), their
        components (``"x"``, ``"theta_dot"``, ``"v"``, ``"w"``, ``"tau1"``, ...) and the
        parameters ``"m"``, ``"I"``, ``"d"``, ``"rho"``, ``"R"``, ``"f"``, ``"c"``, ``"w_c"``.
    kinetic_energy : sympy.Expr
        :math:`T(q, \dot q)` (J).
    M : sympy.ImmutableMatrix, 3x3
        Inertia matrix, Eq. (1), the Hessian of :math:`T` in :math:`\dot q`.
    C : sympy.ImmutableMatrix, 3x3
        Coriolis matrix, Eq. (1), :math:`C_{ij} = \tfrac12\sum_k (\partial_k M_{ij} +
        \partial_j M_{ik} - \partial_i M_{jk})\dot q_k`.
    A : sympy.ImmutableMatrix, 1x3
        Constraint matrix, Eq. (2).
    S : sympy.ImmutableMatrix, 3x2
        Null space of ``A``, Eq. (4)-(6).
    S_dot : sympy.ImmutableMatrix, 3x2
        :math:`\dot S` along :math:`\dot q = S V`, in ``(q, V)``.
    J_phi : sympy.ImmutableMatrix, 2x3
        Wheel-speed Jacobian, :math:`\dot\varphi = J_\varphi \dot q` (right wheel first).
    E : sympy.ImmutableMatrix, 3x2
        Input matrix, Eq. (1), :math:`E = J_\varphi^T`.
    F : sympy.ImmutableMatrix, 3x1
        Friction force, Eq. (1), :math:`E\,(f\dot\varphi + c\tanh(\dot\varphi/w_c))` with
        :math:`\dot\varphi = J_\varphi\dot q`.
    Mbar, Cbar, Bbar : sympy.ImmutableMatrix, 2x2
        Eq. (8): :math:`S^T M S`, :math:`S^T(M\dot S + C S)`, :math:`S^T E`; ``Cbar`` in
        ``(q, V)``.
    Fbar : sympy.ImmutableMatrix, 2x1
        Eq. (8): :math:`S^T F` along :math:`\dot q = S V`.
    reduced_rhs : sympy.ImmutableMatrix, 2x1
        Eq. (9): :math:`\dot V = \bar M^{-1}(\bar B\tau - \bar C V - \bar F)`.
    q_ddot : sympy.ImmutableMatrix, 3x1
        Accelerations from the KKT system of Eq. (1)-(2) along :math:`\dot q = S V`.
    lam : sympy.Expr
        Constraint multiplier of Eq. (1) along :math:`\dot q = S V` (N), in ``(q, V, tau)``.
    constraint_residual : sympy.ImmutableMatrix, 1x2
        :math:`A S`, simplified; zero.
    coriolis_residual : sympy.ImmutableMatrix, 3x1
        :math:`C\dot q - (\tfrac{d}{dt}\partial_{\dot q}T - \partial_q T - M\ddot q)`,
        simplified; zero.
    """

    model: str
    symbols: Mapping[str, Any]
    kinetic_energy: sp.Expr
    M: sp.ImmutableMatrix
    C: sp.ImmutableMatrix
    A: sp.ImmutableMatrix
    S: sp.ImmutableMatrix
    S_dot: sp.ImmutableMatrix
    J_phi: sp.ImmutableMatrix
    E: sp.ImmutableMatrix
    F: sp.ImmutableMatrix
    Mbar: sp.ImmutableMatrix
    Cbar: sp.ImmutableMatrix
    Bbar: sp.ImmutableMatrix
    Fbar: sp.ImmutableMatrix
    reduced_rhs: sp.ImmutableMatrix
    q_ddot: sp.ImmutableMatrix
    lam: sp.Expr
    constraint_residual: sp.ImmutableMatrix
    coriolis_residual: sp.ImmutableMatrix
    _functions: dict[str, Callable[..., Any]] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    def lambdify(self, quantity: str | Expr) -> Callable[..., np.ndarray]:
        """Compile one quantity into a numpy function.

        Parameters
        ----------
        quantity : str or sympy expression
            A name from :data:`QUANTITIES`, or any expression in :attr:`symbols`.

        Returns
        -------
        callable
            ``fn(params, q=None, q_dot=None, V=None, tau=None) -> ndarray`` with the
            conventions of :meth:`evaluate`.
        """
        if isinstance(quantity, str) and quantity in self._functions:
            return self._functions[quantity]
        expr = self._expression(quantity)
        sym = self.symbols
        groups = {g: list(sym[g]) for g in _STATE_GROUPS}
        params = [sym[k] for k in _PARAM_FIELDS]
        args = [s for g in _STATE_GROUPS for s in groups[g]] + params
        free = expr.free_symbols
        needed = tuple(g for g in _STATE_GROUPS if free & set(groups[g]))
        body = expr.tolist() if isinstance(expr, sp.MatrixBase) else expr
        raw = sp.lambdify(args, body, modules="numpy", cse=True)
        shape_out = expr.shape if isinstance(expr, sp.MatrixBase) else None

        def fn(
            params: PlatformParams,
            q: Any = None,
            q_dot: Any = None,
            V: Any = None,
            tau: Any = None,
        ) -> np.ndarray:
            given = {"q": q, "q_dot": q_dot, "V": V, "tau": tau}
            missing = [g for g in needed if given[g] is None]
            if missing:
                raise ValueError(f"{quantity!s} depends on {', '.join(missing)}: pass a value")
            values: list[Any] = []
            batch: list[tuple[int, ...]] = []
            for g in _STATE_GROUPS:
                n = len(groups[g])
                if given[g] is None:
                    values.extend([0.0] * n)
                    continue
                a = np.asarray(given[g], dtype=float)
                if a.shape[-1:] != (n,):
                    raise ValueError(f"{g} has shape {a.shape}: the last axis must have {n}")
                batch.append(a.shape[:-1])
                values.extend(a[..., i] for i in range(n))
            for name in _PARAM_FIELDS.values():
                p = np.asarray(getattr(params, name), dtype=float)
                batch.append(p.shape)
                values.append(p)
            shape = np.broadcast_shapes(*batch)
            out = raw(*values)
            if shape_out is None:
                return np.broadcast_to(np.asarray(out, dtype=float), shape).copy()
            r, c = shape_out
            flat = [np.broadcast_to(np.asarray(e, dtype=float), shape) for row in out for e in row]
            arr = np.stack(flat, axis=-1).reshape((*shape, r, c))
            return arr[..., 0] if c == 1 else arr

        if isinstance(quantity, str):
            self._functions[quantity] = fn
        return fn

    def evaluate(
        self,
        quantity: str | Expr,
        params: PlatformParams,
        *,
        q: Any = None,
        q_dot: Any = None,
        V: Any = None,
        tau: Any = None,
    ) -> np.ndarray:
        """Evaluate one quantity at numbers.

        Parameters
        ----------
        quantity : str or sympy expression
            A name from :data:`QUANTITIES` (e.g. ``"M"``), or an expression in :attr:`symbols`.
        params : PlatformParams
            Parameter values; array-valued fields broadcast against the batch axis.
        q, q_dot : array_like, shape (..., 3), optional
        V, tau : array_like, shape (..., 2), optional
            Only those the quantity depends on are required.

        Returns
        -------
        ndarray
            Shape (..., r, c) for a matrix, (..., r) for a column vector, (...,) for a scalar,
            with ``...`` the broadcast of the leading axes of the given arrays and params.

        Raises
        ------
        ValueError
            For an unknown name, a missing argument the quantity depends on, or a wrong shape.

        Examples
        --------
        >>> eqs = derive_platform("paper")
        >>> eqs.evaluate("Mbar", PlatformParams(mass=10.0, inertia=5.0, com_offset=0.5))
        array([[10. ,  0. ],
               [ 0. ,  2.5]])
        """
        return self.lambdify(quantity)(params, q=q, q_dot=q_dot, V=V, tau=tau)

    def _expression(self, quantity: str | Expr) -> Expr:
        if isinstance(quantity, str):
            if quantity not in QUANTITIES:
                raise ValueError(f"quantity = {show(quantity)}: must be one of {', '.join(QUANTITIES)}")
            return getattr(self, quantity)
        if isinstance(quantity, sp.MatrixBase):
            return sp.ImmutableMatrix(quantity)
        return sp.sympify(quantity)


def _symbols() -> dict[str, Any]:
    x, y, theta = sp.symbols("x y theta", real=True)
    x_dot, y_dot, theta_dot = sp.symbols("x_dot y_dot theta_dot", real=True)
    x_ddot, y_ddot, theta_ddot = sp.symbols("x_ddot y_ddot theta_ddot", real=True)
    v, w, v_dot, w_dot = sp.symbols("v w v_dot w_dot", real=True)
    tau1, tau2 = sp.symbols("tau1 tau2", real=True)
    m, I_, rho, R = sp.symbols("m I rho R", positive=True)
    d = sp.Symbol("d", real=True)
    f = sp.Symbol("f", nonnegative=True)
    c = sp.Symbol("c", nonnegative=True)
    w_c = sp.Symbol("w_c", positive=True)
    s: dict[str, Any] = {
        "x": x,
        "y": y,
        "theta": theta,
        "x_dot": x_dot,
        "y_dot": y_dot,
        "theta_dot": theta_dot,
        "x_ddot": x_ddot,
        "y_ddot": y_ddot,
        "theta_ddot": theta_ddot,
        "v": v,
        "w": w,
        "v_dot": v_dot,
        "w_dot": w_dot,
        "tau1": tau1,
        "tau2": tau2,
        "m": m,
        "I": I_,
        "d": d,
        "rho": rho,
        "R": R,
        "f": f,
        "c": c,
        "w_c": w_c,
    }
    s["q"] = sp.ImmutableMatrix([x, y, theta])
    s["q_dot"] = sp.ImmutableMatrix([x_dot, y_dot, theta_dot])
    s["q_ddot"] = sp.ImmutableMatrix([x_ddot, y_ddot, theta_ddot])
    s["V"] = sp.ImmutableMatrix([v, w])
    s["V_dot"] = sp.ImmutableMatrix([v_dot, w_dot])
    s["tau"] = sp.ImmutableMatrix([tau1, tau2])
    return s


def _simplify(expr: Any) -> Any:
    if isinstance(expr, sp.MatrixBase):
        return sp.ImmutableMatrix(expr.shape[0], expr.shape[1], [_simplify(e) for e in expr])
    # sin(2 theta) -> 2 sin(theta) cos(theta): keep the print's functions of theta.
    return sp.factor_terms(sp.expand_trig(sp.simplify(sp.expand(expr))))


def _time_derivative(expr: Any, q: sp.Matrix, q_dot: sp.Matrix, q_ddot: sp.Matrix) -> Any:
    """Total time derivative of ``expr(q, q_dot)`` by the chain rule."""
    if isinstance(expr, sp.MatrixBase):
        return expr.applyfunc(lambda e: _time_derivative(e, q, q_dot, q_ddot))
    return sum(
        (sp.diff(expr, qi) * qdi + sp.diff(expr, qdi) * qddi)
        for qi, qdi, qddi in zip(q, q_dot, q_ddot, strict=True)
    )


def _coulomb(sigma: sp.Matrix, phi_dot: sp.Matrix, w_c: sp.Symbol) -> dict[Any, Any]:
    """``{sigma_i: tanh(phi_dot_i / w_c)}``: the smoothed Coulomb factor of each wheel."""
    return {s: sp.tanh(sp.factor(p) / w_c) for s, p in zip(sigma, phi_dot, strict=True)}


def _christoffel(M: sp.Matrix, q: sp.Matrix, q_dot: sp.Matrix) -> sp.ImmutableMatrix:
    n = M.shape[0]
    C = sp.zeros(n, n)
    for i in range(n):
        for j in range(n):
            C[i, j] = sum(
                sp.Rational(1, 2)
                * (sp.diff(M[i, j], q[k]) + sp.diff(M[i, k], q[j]) - sp.diff(M[j, k], q[i]))
                * q_dot[k]
                for k in range(n)
            )
    return sp.ImmutableMatrix(C)


@cache
def derive_platform(model: str = "physical") -> PlatformEquations:
    r"""Derive the platform equations of one model from its kinetic energy and constraints.

    Parameters
    ----------
    model : {"physical", "paper"}
        Where the mass is (see the module docstring and ``docs/NOTES.md`` item 3).

    Returns
    -------
    PlatformEquations
        Simplified sympy expressions; the result is cached, so repeated calls are free.

    Raises
    ------
    ValueError
        For an unknown model.

    Notes
    -----
    .. math::
        M = \frac{\partial^2 T}{\partial \dot q^2}, \quad
        A = n^T \frac{\partial p_a}{\partial q}, \quad
        E = J_\varphi^T, \quad
        \bar M = S^T M S, \quad \bar C = S^T (M \dot S + C S), \quad \bar B = S^T E.

    Examples
    --------
    >>> derive_platform("physical").Cbar
    Matrix([
    [    0, -d*m*w],
    [d*m*w,      0]])
    """
    if model not in MODELS:
        raise ValueError(f"model = {show(model)}: must be one of {', '.join(MODELS)}")
    sym = _symbols()
    q, q_dot, q_ddot = sym["q"], sym["q_dot"], sym["q_ddot"]
    V, tau = sym["V"], sym["tau"]
    th, th_dot = sym["theta"], sym["theta_dot"]
    m, I_, d, rho, R, f, c, w_c = (sym[k] for k in _PARAM_FIELDS)
    v, w = sym["v"], sym["w"]
    heading = sp.Matrix([sp.cos(th), sp.sin(th)])
    lateral = sp.Matrix([-sp.sin(th), sp.cos(th)])
    # The axle midpoint: d behind the tracked point in both models (NOTES.md item 3).
    p_axle = sp.Matrix([sym["x"], sym["y"]]) - d * heading

    # Kinetic energy: where the COM is, and the inertia about it.
    if model == "physical":
        p_com, inertia_com = sp.Matrix([sym["x"], sym["y"]]), I_
    else:
        # COM on the axle; I is about (x, y), so by the parallel-axis theorem I_c = I - m d^2.
        p_com, inertia_com = p_axle, I_ - m * d**2
    v_com = p_com.jacobian(q) * q_dot
    T = sp.expand(m / 2 * (v_com.T * v_com)[0, 0] + inertia_com / 2 * th_dot**2)
    T = sp.simplify(T)

    M = _simplify(sp.hessian(T, list(q_dot)))  # Eq. (1)
    # Eq. (1). Departs from the print (NOTES.md item 1): the Christoffel form, which keeps
    # M_dot - 2 C skew and so conserves energy; the print's theta_dot**2 form does not.
    C = _simplify(_christoffel(M, q, q_dot))
    dT_dqd = sp.Matrix([sp.diff(T, qd) for qd in q_dot])
    dT_dq = sp.Matrix([sp.diff(T, qi) for qi in q])
    lagrange_bias = _time_derivative(dT_dqd, q, q_dot, q_ddot) - dT_dq - M * q_ddot
    coriolis_residual = _simplify(C * q_dot - lagrange_bias)

    # Eq. (2): the axle midpoint has no lateral velocity, n . d(p_a)/dt = A(q) q_dot = 0.
    A = _simplify(lateral.T * p_axle.jacobian(q))

    # Eq. (4)-(6): the axle midpoint moves forward at v; the tracked point is d ahead of it on
    # the rotating body, so its velocity is v * heading + w * d * lateral.
    q_dot_of_V = sp.Matrix([*(v * heading + w * d * lateral), w])
    S = _simplify(q_dot_of_V.jacobian(V))
    constraint_residual = _simplify(A * S)
    along = dict(zip(q_dot, S * V, strict=True))  # q_dot = S(q) V
    S_dot = _simplify(_time_derivative(S, q, q_dot, q_ddot).subs(along))

    # Rolling without slip: wheel centre i, at lateral offset -R (right, i = 1) or +R (left),
    # has forward speed rho * phi_dot_i.
    J_phi = sp.Matrix.vstack(
        *[
            heading.T * (p_axle + offset * lateral).jacobian(q) / rho
            for offset in (-R, R)  # right wheel first: tau1 gives the +R yaw moment
        ]
    )
    J_phi = _simplify(J_phi)
    E = _simplify(J_phi.T)  # Eq. (1), by virtual power: tau . phi_dot = (E tau) . q_dot
    # Eq. (1): wheel torque -(f phi_dot_i + c tanh(phi_dot_i / w_c)) (viscous plus smoothed
    # Coulomb), mapped by E; factored, since expanding hides the wheel speeds in it.
    # The Coulomb factors sigma_i = tanh(phi_dot_i / w_c) stay symbols through the
    # simplifications (sympy's simplify with tanh inside takes minutes) and are substituted
    # at the end: in q_dot for F, along q_dot = S V (phi_dot = Bbar^T V) for the rest.
    sigma = sp.Matrix(sp.symbols("sigma1 sigma2", real=True))
    F_sigma = sp.ImmutableMatrix(E * (f * J_phi * q_dot + c * sigma)).applyfunc(sp.factor)
    F = F_sigma.subs(_coulomb(sigma, J_phi * q_dot, w_c))

    # Eq. (7)-(8): project Eq. (1) onto the admissible motions q_dot = S V.
    Mbar = _simplify(S.T * M * S)
    Cbar = _simplify(S.T * (M * S_dot + C.subs(along) * S))
    Bbar = _simplify(S.T * E)
    Fbar = _simplify(S.T * F_sigma.subs(along))
    reduced_rhs = _simplify(Mbar.inv() * (Bbar * tau - Cbar * V - Fbar))  # Eq. (9)

    # Eq. (1)-(2) as a KKT system, M q_ddot + A^T lam = E tau - C q_dot - F and
    # A q_ddot = -A_dot q_dot (the constraint differentiated once), solved by its Schur
    # complement: lam = (A M^-1 A^T)^-1 (A M^-1 b + A_dot q_dot).
    A_dot_q_dot = (_time_derivative(A, q, q_dot, q_ddot) * q_dot)[0, 0]
    b = (E * tau - C * q_dot - F_sigma).subs(along)
    M_inv = _simplify(M.inv())
    schur = _simplify(A * M_inv * A.T)[0, 0]
    lam = _simplify((A * M_inv * b)[0, 0] + A_dot_q_dot.subs(along)) / schur
    lam = _simplify(lam)
    q_ddot_sol = _simplify(M_inv * (b - A.T * lam))
    on_V = _coulomb(sigma, Bbar.T * V, w_c)  # wheel speeds along q_dot = S V
    Fbar, reduced_rhs, q_ddot_sol = (e.subs(on_V) for e in (Fbar, reduced_rhs, q_ddot_sol))
    lam = lam.subs(on_V)

    return PlatformEquations(
        model=model,
        symbols=MappingProxyType(sym),
        kinetic_energy=T,
        M=M,
        C=C,
        A=A,
        S=S,
        S_dot=S_dot,
        J_phi=J_phi,
        E=E,
        F=F,
        Mbar=Mbar,
        Cbar=Cbar,
        Bbar=Bbar,
        Fbar=Fbar,
        reduced_rhs=reduced_rhs,
        q_ddot=q_ddot_sol,
        lam=lam,
        constraint_residual=constraint_residual,
        coriolis_residual=coriolis_residual,
    )


def printed_equations(eqs: PlatformEquations) -> dict[str, Expr]:
    r"""The matrices of Section 2 as printed in the paper, in the symbols of ``eqs``.

    Transcribed literally, including the mistakes that ``docs/NOTES.md`` item 1
    lists: ``C`` has :math:`\dot\theta^2` inside the matrix and no :math:`\sin\theta` in row 2.

    Parameters
    ----------
    eqs : PlatformEquations
        Supplies the symbols.

    Returns
    -------
    dict
        ``"M"``, ``"C"``, ``"E"``, ``"A"``, ``"S"`` (sympy.ImmutableMatrix) and ``"lam"``
        (sympy.Expr, in ``q_dot``).
    """
    s = eqs.symbols
    th, th_dot = s["theta"], s["theta_dot"]
    m, I_, d, rho, R = s["m"], s["I"], s["d"], s["rho"], s["R"]
    c, sn = sp.cos(th), sp.sin(th)
    md = m * d
    return {
        "M": sp.ImmutableMatrix([[m, 0, md * sn], [0, m, -md * c], [md * sn, -md * c, I_]]),
        "C": sp.ImmutableMatrix([[0, 0, md * th_dot**2 * c], [0, 0, md * th_dot**2], [0, 0, 0]]),
        "E": sp.ImmutableMatrix([[c, c], [sn, sn], [R, -R]]) / rho,
        "A": sp.ImmutableMatrix([[-sn, c, -d]]),
        "S": sp.ImmutableMatrix([[c, -d * sn], [sn, d * c], [0, 1]]),
        "lam": -m * (s["x_dot"] * c + s["y_dot"] * sn) * th_dot,
    }


def _is_zero(expr: Any) -> bool:
    if isinstance(expr, sp.MatrixBase):
        return all(_is_zero(e) for e in expr)
    return sp.simplify(expr) == 0


def latex_report(model: str = "physical", progress: Callable[[str], None] | None = None) -> str:
    r"""The derived equations of one model in LaTeX, next to the paper's equation numbers.

    Each block carries the paper's label (``Eq. (1)``, ``Eq. (2)``, ``Eq. (4)-(6)``,
    ``Eq. (8)``, ``Eq. (9)``, ``Eq. (10)``) and a one-line note where the derivation departs
    from the print (``docs/NOTES.md`` items 1, 3, 4).

    Parameters
    ----------
    model : {"physical", "paper"}
    progress : callable, optional
        Called with the name of each of the two stages as it starts (the derivation; the
        comparison with the print and the LaTeX), for example :meth:`nonholo._progress.Progress.step`.

    Returns
    -------
    str
        A LaTeX fragment (``equation*`` environments; needs amsmath).

    Raises
    ------
    ValueError
        For an unknown model.
    """
    step = progress if progress is not None else (lambda name: None)
    if model in MODELS:
        step("deriving the equations (sympy)")
    eqs = derive_platform(model)
    step("comparing them with the print, writing LaTeX")
    s = eqs.symbols
    printed = printed_equations(eqs)
    names = {
        s["x_dot"]: r"\dot{x}",
        s["y_dot"]: r"\dot{y}",
        s["theta_dot"]: r"\dot{\theta}",
        s["v_dot"]: r"\dot{v}",
        s["w_dot"]: r"\dot{\omega}",
        s["w"]: r"\omega",
        s["tau1"]: r"\tau_1",
        s["tau2"]: r"\tau_2",
    }

    def tex(expr: Any) -> str:
        return sp.latex(expr, symbol_names=names)

    def block(title: str, lhs: str, expr: Any, note: str | None = None) -> str:
        lines = [rf"\paragraph{{{title}}}"]
        if note:
            lines.append(rf"\emph{{Note:}} {note}")
        lines += [r"\begin{equation*}", f"  {lhs} = {tex(expr)}", r"\end{equation*}", ""]
        return "\n".join(lines)

    def as_printed(name: str) -> str:
        return (
            "as printed."
            if _is_zero(getattr(eqs, name) - printed[name])
            else "differs from the print."
        )

    if model == "physical":
        where = (
            "COM at the tracked point $(x, y)$, a distance $d$ ahead of the axle midpoint; "
            "$I$ is the inertia about the COM (the geometry the text states)."
        )
        m_note = (
            "Departs from the print (NOTES.md item 3): with $(x, y)$ at the COM, $M$ has no "
            "$md$ terms; the printed $M$ describes a body whose COM lies on the axle."
        )
        c_note = "Zero, because $M$ is constant (NOTES.md items 1, 3)."
        red_note = (
            "Follows from the stated geometry (NOTES.md item 4): "
            r"$m\dot v - m d\omega^2$ and $(I + m d^2)\dot\omega + m d v\omega$ on the left."
        )
    else:
        where = (
            "COM on the axle midpoint, $(x, y)$ a point $d$ ahead of it; $I$ is the inertia "
            "about $(x, y)$, so $I_c = I - m d^2$ about the COM (NOTES.md item 3)."
        )
        m_note = (
            "Equals the printed $M$ (NOTES.md item 3), which describes this body, not one with "
            "its COM at $(x, y)$."
        )
        c_note = (
            r"Departs from the print (NOTES.md item 1): the print puts $\dot\theta^2$ inside "
            r"$C$ and drops $\sin\theta$ in row 2, which breaks energy conservation; this is "
            "the Christoffel form."
        )
        red_note = (
            r"Printed matrices give $m\dot v$ and $(I - m d^2)\dot\omega$, which needs "
            "$I > m d^2$ (NOTES.md item 4)."
        )
    lam_printed = printed["lam"].subs(dict(zip(s["q_dot"], eqs.S * s["V"], strict=True)))
    lam_free = eqs.lam.subs({s["tau1"]: 0, s["tau2"]: 0, s["f"]: 0, s["c"]: 0})
    lam_note = (
        r"With $\tau = 0$, $F = 0$ this equals the printed "
        r"$\lambda = -m(\dot x\cos\theta + \dot y\sin\theta)\dot\theta = -m v\omega$."
        if _is_zero(lam_free - lam_printed)
        else r"Differs from the printed $\lambda = -m(\dot x\cos\theta + \dot y\sin\theta)"
        r"\dot\theta = -m v\omega$, which holds for the paper model only."
    )

    parts = [
        f"% Platform equations, model {show(model)}, derived with sympy by nonholo.models.symbolic.",
        "% Equation numbers are those of NSC 92-2213-E-164-001, Section 2.",
        rf"\subsection*{{Platform model ``{model}''}}",
        where,
        "",
        block("Kinetic energy", "T", eqs.kinetic_energy),
        block("Eq. (1): inertia matrix", "M(q)", eqs.M, m_note),
        block("Eq. (1): Coriolis matrix", r"C(q, \dot q)", eqs.C, c_note),
        block("Eq. (1): input matrix", "E(q)", eqs.E, "By virtual power, " + as_printed("E")),
        block(
            "Eq. (1): friction",
            r"F(q, \dot q)",
            eqs.F,
            "Viscous plus tanh-smoothed Coulomb at each wheel (not printed).",
        ),
        block("Eq. (2): constraint matrix", "A(q)", eqs.A, "No lateral slip, " + as_printed("A")),
        block("Eq. (4)-(6): null space", "S(q)", eqs.S, "$A S = 0$, " + as_printed("S")),
        block("Eq. (8): reduced inertia", r"\bar M", eqs.Mbar),
        block("Eq. (8): reduced Coriolis matrix", r"\bar C", eqs.Cbar),
        block("Eq. (8): reduced input matrix", r"\bar B = S^T E", eqs.Bbar),
        block("Eq. (8): reduced friction", r"\bar F", eqs.Fbar),
        block(
            "Eq. (9): reduced dynamics",
            r"\begin{bmatrix}\dot v \\ \dot\omega\end{bmatrix}",
            eqs.reduced_rhs,
            red_note,
        ),
        block(
            "Eq. (1)-(2): constraint multiplier along $\\dot q = S V$",
            r"\lambda",
            eqs.lam,
            lam_note,
        ),
        r"\paragraph{Eq. (10)}",
        r"\emph{Note:} Eq. (10) as printed matches neither model (its drift depends on "
        r"$\theta$, which no planar vehicle's dynamics can; NOTES.md item 4) and is not "
        "implemented.",
        "",
    ]
    return "\n".join(parts)
