r"""Symbolic whole-body equations of a planar arm on the platform (needs sympy).

Lagrange's equations derived independently of the recursive algorithm of
:mod:`nonholo.manipulator.dynamics`, for the tests to compare. With link angles
:math:`\varphi_i = \theta + \psi_M + \sum_{j\le i} q_j` (:math:`\psi_M` the mount's yaw), joint
origins :math:`o_0 = (x, y) + R(\theta)(m_x, m_y)`, :math:`o_{i+1} = o_i + l_i(\cos\varphi_i,
\sin\varphi_i)` and centres :math:`c_i = o_i + a_i(\cos\varphi_i, \sin\varphi_i)`,

.. math::
    T = \tfrac12 m(\dot x^2 + \dot y^2) + \tfrac12 I\dot\theta^2
      + \sum_i \tfrac12 m_i|\dot c_i|^2 + \tfrac12 J_i\dot\varphi_i^2,

:math:`M = \partial^2 T/\partial\dot q^2` and the Coriolis and centripetal forces
:math:`h_k = \sum_{ij}(\partial_{q_j} M_{ki} - \tfrac12\partial_{q_k} M_{ij})\dot q_i\dot q_j`
(Christoffel symbols of the first kind). Gravity does no work in the horizontal plane.

References
----------
.. [1] M. W. Spong, S. Hutchinson and M. Vidyasagar, *Robot Modeling and Control*, Wiley 2006,
   Sec. 7.3 (Christoffel symbols).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from nonholo._validation import show

__all__ = ["planar_equations"]


def planar_equations(
    n: int,
) -> tuple[Callable[..., np.ndarray], Callable[..., np.ndarray]]:
    """Lambdified ``M(q, params)`` and ``h(q, q_dot, params)`` for an ``n``-link planar arm.

    ``params = (m, I, mount_x, mount_y, mount_yaw, lengths, masses, coms, link_inertias)``
    with the four per-link sequences of length ``n``.

    Returns
    -------
    M_fun, h_fun : callable
        ``M_fun(q, params)`` -> (3 + n, 3 + n); ``h_fun(q, q_dot, params)`` -> (3 + n,).
    """
    import sympy as sp

    if n < 1:
        raise ValueError(f"n = {show(n)}: a planar arm needs at least one link")
    q = sp.symbols(f"q0:{3 + n}", real=True)
    qd = sp.symbols(f"qd0:{3 + n}", real=True)
    m, I_, mx, my, mpsi = sp.symbols("m I m_x m_y psi_M", real=True)
    ls = sp.symbols(f"l0:{n}", positive=True)
    ms = sp.symbols(f"mass0:{n}", positive=True)
    cs = sp.symbols(f"a0:{n}", real=True)
    Js = sp.symbols(f"J0:{n}", positive=True)
    x, y, th = q[0], q[1], q[2]
    t = sp.Symbol("t")
    # positions as functions of q; velocities through the Jacobian (no time functions needed)
    o = sp.Matrix([x + mx * sp.cos(th) - my * sp.sin(th), y + mx * sp.sin(th) + my * sp.cos(th)])
    qv = sp.Matrix(q)
    qdv = sp.Matrix(qd)
    T = m * (qd[0] ** 2 + qd[1] ** 2) / 2 + I_ * qd[2] ** 2 / 2
    phi = th + mpsi
    phid = qd[2]
    for i in range(n):
        phi = phi + q[3 + i]
        phid = phid + qd[3 + i]
        u = sp.Matrix([sp.cos(phi), sp.sin(phi)])
        c = o + cs[i] * u
        cdot = c.jacobian(qv) * qdv
        T += ms[i] * (cdot.T * cdot)[0, 0] / 2 + Js[i] * phid**2 / 2
        o = o + ls[i] * u
    del t
    nq = 3 + n
    M = sp.Matrix(nq, nq, lambda i, j: sp.diff(T, qd[i], qd[j]))
    h = sp.zeros(nq, 1)
    for k in range(nq):
        h[k] = sum(
            (sp.diff(M[k, i], q[j]) - sp.diff(M[i, j], q[k]) / 2) * qd[i] * qd[j]
            for i in range(nq)
            for j in range(nq)
        )
    syms = (m, I_, mx, my, mpsi, *ls, *ms, *cs, *Js)
    M_l = sp.lambdify((q, syms), M, "numpy")
    h_l = sp.lambdify((q, qd, syms), h, "numpy")

    def flat(params: tuple) -> list[float]:
        m_, i_, x_, y_, psi_, lengths, masses, coms, inertias = params
        return [m_, i_, x_, y_, psi_, *lengths, *masses, *coms, *inertias]

    def M_fun(qn: np.ndarray, params: tuple) -> np.ndarray:
        return np.array(M_l(list(qn), flat(params)), dtype=float)

    def h_fun(qn: np.ndarray, qdn: np.ndarray, params: tuple) -> np.ndarray:
        return np.array(h_l(list(qn), list(qdn), flat(params)), dtype=float).ravel()

    return M_fun, h_fun
