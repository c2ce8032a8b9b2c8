r"""Compiled forms of the whole-body kinematics and dynamics, on one robot's rows of the table.

The same quantities as :mod:`nonholo.manipulator.kinematics` and
:mod:`nonholo.manipulator.dynamics` (forward kinematics along the chain, the recursive
Newton–Euler algorithm of Luh, Walker and Paul [1]_ as one outward pass shared by the
dynamics, the task drift and the end-effector acceleration, and one inward pass), written as :func:`~nonholo.kernels.kernel` functions ``f(W, j, rows...)`` of
the simulation core (:mod:`nonholo.kernels.builder`): robot j's quantities are the column
``W[:, j]``, and every intermediate (frames, link velocities, mass-matrix columns) lives in
scratch rows the caller reserved, so nothing is allocated in the loop.

Row layouts (offsets from the first row of each block):

* geometry ``g`` (:meth:`MobileManipulator.pack`): per joint k at ``g + G_STRIDE k`` the
  joint placement ``origin_R`` (9, row-major), ``origin_p`` (3), ``axis`` (3), the link's
  ``com`` (3), inertia (9, row-major) and mass; then at ``g + G_STRIDE n`` the tail: the tool
  point, the mount ``R_BM`` (9) and ``p_BM`` (3), the platform's mass and yaw inertia, ``d``,
  gravity, the wheel coefficients (``T_*``) and the joints' viscous and Coulomb coefficients.
* frames ``f`` (:func:`frames`, :func:`frames_rows` rows): the mount ``p_WM``, ``R_WM``, then per
  joint the origin ``o``, axis ``z``, link rotation ``R`` (9), centre of mass ``c`` and world
  inertia ``I`` (9), then the end-effector point ``p_E``.
* the number of joints ``n`` and matrix sizes ``m`` are literal ints of the generated source.

The large kernels (frames, Newton–Euler, the reduced dynamics, the task terms, the solves)
are compiled as functions of their own (``inline="never"``), once for every loop that calls
them: inlined at each of their call sites in a closed loop (the plant's and the controller's
model each call them), they made one loop's first compilation take minutes.

The reduced mass matrix is formed by the composite-rigid-body algorithm [2]_, [3]_
(:func:`mass_matrix`), where the numpy form takes Walker and Orin's unit-acceleration columns
(one Newton–Euler pass per column): two formulations, which
``tests/manipulator/test_mm_compiled_forms.py`` holds to each other (1e-12), as it holds every
form to its numpy twin. An inverse dynamics needs no mass matrix: one pass at the commanded
acceleration (:func:`generalised_force`).

References
----------
.. [1] J. Y. S. Luh, M. W. Walker and R. P. C. Paul, "On-line computational scheme for
   mechanical manipulators", ASME J. Dyn. Syst. Meas. Control 102, 1980.
.. [2] M. W. Walker and D. E. Orin, "Efficient dynamic computer simulation of robotic
   mechanisms", ASME J. Dyn. Syst. Meas. Control 104, 1982 (method 3: composite bodies).
.. [3] R. Featherstone, *Rigid Body Dynamics Algorithms*, Springer 2008, Sec. 6.2.
"""

from __future__ import annotations

import math

from nonholo.kernels.jit import kernel
from nonholo.kernels.mathlib import sincos

__all__ = [
    "add",
    "copy",
    "ee_acceleration",
    "frames",
    "frames_memo",
    "frames_rows",
    "friction",
    "generalised_force",
    "generalised_input",
    "inward",
    "kinematics",
    "mass_matrix",
    "mass_matrix_rows",
    "matvec",
    "memo_rows",
    "outward",
    "reduced",
    "reduced_memo",
    "reduced_rows",
    "rnea",
    "solve",
    "state_memo_rows",
    "subtract",
    "task",
    "torques_for",
]

# geometry rows of one joint, and of the tail after the joints
G_OR, G_OP, G_AX, G_COM, G_IN, G_MASS = 0, 9, 12, 15, 18, 27
G_STRIDE = 28
T_TOOL, T_RBM, T_PBM, T_MB, T_IB, T_D, T_GRAV = 0, 3, 12, 15, 16, 17, 18
T_INV_RHO, T_R_RHO, T_HALF, T_INV_R, T_KF, T_KR2, T_C, T_WC, T_RHO, T_R = range(19, 29)
T_INV_JW = 29  # 1 / joint_coulomb_width; then n viscous and n Coulomb joint coefficients
T_ROWS = 30
# frames rows: the mount's point and rotation, then per joint, then the end effector
F_PM, F_RM = 0, 3
F_HEAD = 12
F_O, F_Z, F_R, F_C, F_I = 0, 3, 6, 15, 18
F_STRIDE = 27


def geometry_rows(n: int) -> int:
    """Rows of a packed geometry of ``n`` joints."""
    return G_STRIDE * n + T_ROWS + 2 * n


def frames_rows(n: int) -> int:
    """Scratch rows :func:`frames` writes for ``n`` joints."""
    return F_HEAD + F_STRIDE * n + 3


def reduced_rows(n: int) -> int:
    """Scratch rows :func:`reduced` and :func:`generalised_force` need (link motion, q_dot,
    q_ddot, forces; before them, :func:`mass_matrix`'s unit motions)."""
    return max(9 * n + 3 * (n + 3), mass_matrix_rows(n))


@kernel(inline="never")
def frames(W, j, q, g, n, f):
    """World frames of the chain at ``q`` (``kinematics.frames``): rows at ``f``."""
    ct, st = sincos(W[q + 2, j])
    t = g + G_STRIDE * n
    for i in range(3):  # R_WM = Rz(theta) R_BM
        a0, a1, a2 = W[t + T_RBM + i, j], W[t + T_RBM + 3 + i, j], W[t + T_RBM + 6 + i, j]
        W[f + F_RM + i, j] = ct * a0 - st * a1
        W[f + F_RM + 3 + i, j] = st * a0 + ct * a1
        W[f + F_RM + 6 + i, j] = a2
    px, py = W[t + T_PBM, j], W[t + T_PBM + 1, j]
    W[f + F_PM, j] = W[q, j] + ct * px - st * py
    W[f + F_PM + 1, j] = W[q + 1, j] + st * px + ct * py
    W[f + F_PM + 2, j] = W[t + T_PBM + 2, j]
    Rp, pp = f + F_RM, f + F_PM
    for k in range(n):
        jg = g + G_STRIDE * k
        jf = f + F_HEAD + F_STRIDE * k
        R = jf + F_R
        for a in range(3):
            # RJ = R_parent origin_R (into R's rows), o = p_parent + R_parent origin_p
            r0, r1, r2 = W[Rp + 3 * a, j], W[Rp + 3 * a + 1, j], W[Rp + 3 * a + 2, j]
            for c in range(3):
                W[R + 3 * a + c, j] = (
                    r0 * W[jg + G_OR + c, j] + r1 * W[jg + G_OR + 3 + c, j]
                    + r2 * W[jg + G_OR + 6 + c, j]
                )  # fmt: skip
            W[jf + F_O + a, j] = W[pp + a, j] + (
                r0 * W[jg + G_OP, j] + r1 * W[jg + G_OP + 1, j] + r2 * W[jg + G_OP + 2, j]
            )
        kx, ky, kz = W[jg + G_AX, j], W[jg + G_AX + 1, j], W[jg + G_AX + 2, j]
        for a in range(3):
            W[jf + F_Z + a, j] = (
                W[R + 3 * a, j] * kx + W[R + 3 * a + 1, j] * ky + W[R + 3 * a + 2, j] * kz
            )
        # Rodrigues rotation about the joint axis; R = RJ Rot, row by row in place
        cq, sq = sincos(W[q + 3 + k, j])
        v = 1.0 - cq
        o00, o01, o02 = cq + v * kx * kx, v * kx * ky - sq * kz, v * kx * kz + sq * ky
        o10, o11, o12 = v * ky * kx + sq * kz, cq + v * ky * ky, v * ky * kz - sq * kx
        o20, o21, o22 = v * kz * kx - sq * ky, v * kz * ky + sq * kx, cq + v * kz * kz
        for a in range(3):
            r0, r1, r2 = W[R + 3 * a, j], W[R + 3 * a + 1, j], W[R + 3 * a + 2, j]
            W[R + 3 * a, j] = r0 * o00 + r1 * o10 + r2 * o20
            W[R + 3 * a + 1, j] = r0 * o01 + r1 * o11 + r2 * o21
            W[R + 3 * a + 2, j] = r0 * o02 + r1 * o12 + r2 * o22
        for a in range(3):
            W[jf + F_C + a, j] = W[jf + F_O + a, j] + (
                W[R + 3 * a, j] * W[jg + G_COM, j] + W[R + 3 * a + 1, j] * W[jg + G_COM + 1, j]
                + W[R + 3 * a + 2, j] * W[jg + G_COM + 2, j]
            )  # fmt: skip
        # I_W = R I R^T: T = R I row by row, then the symmetric T R^T (6 entries, both halves)
        i00, i01, i02 = W[jg + G_IN, j], W[jg + G_IN + 1, j], W[jg + G_IN + 2, j]
        i10, i11, i12 = W[jg + G_IN + 3, j], W[jg + G_IN + 4, j], W[jg + G_IN + 5, j]
        i20, i21, i22 = W[jg + G_IN + 6, j], W[jg + G_IN + 7, j], W[jg + G_IN + 8, j]
        for a in range(3):
            r0, r1, r2 = W[R + 3 * a, j], W[R + 3 * a + 1, j], W[R + 3 * a + 2, j]
            t0 = r0 * i00 + r1 * i10 + r2 * i20
            t1 = r0 * i01 + r1 * i11 + r2 * i21
            t2 = r0 * i02 + r1 * i12 + r2 * i22
            for c in range(a, 3):
                val = t0 * W[R + 3 * c, j] + t1 * W[R + 3 * c + 1, j] + t2 * W[R + 3 * c + 2, j]
                W[jf + F_I + 3 * a + c, j] = val
                W[jf + F_I + 3 * c + a, j] = val
        Rp, pp = R, jf + F_O
    pe = f + F_HEAD + F_STRIDE * n
    for a in range(3):
        W[pe + a, j] = W[pp + a, j] + (
            W[Rp + 3 * a, j] * W[t + T_TOOL, j] + W[Rp + 3 * a + 1, j] * W[t + T_TOOL + 1, j]
            + W[Rp + 3 * a + 2, j] * W[t + T_TOOL + 2, j]
        )  # fmt: skip


def memo_rows(n: int) -> int:
    """Rows :func:`frames_memo` keeps beside the frames: the ``3 + n`` coordinates and a flag."""
    return n + 4


@kernel(inline="never")
def frames_memo(W, j, q, g, n, f, memo):
    """:func:`frames` at ``q`` into ``f``, unless ``f`` already holds the frames at these ``q``.

    The ``memo`` rows (:func:`memo_rows`) keep the coordinates the frames were last computed
    at and a flag (0 in a fresh table: nothing computed yet). The plant's and the
    controller's models evaluate the frames at the same stage state; one block of frames
    rows shared by them (``MobileManipulator.share_frames``) is then computed once a stage.
    The frames are a function of ``q`` and of the constant geometry, so skipping the
    recomputation changes no bit of the result.
    """
    nq = n + 3
    if W[memo + nq, j] == 1.0 and _kept(W, j, memo, q, nq):
        return
    frames(W, j, q, g, n, f)
    _keep(W, j, memo, q, nq)
    W[memo + nq, j] = 1.0


@kernel
def _kept(W, j, memo, x, m):
    """Whether the m rows at ``memo`` hold the m rows at ``x`` (a memo's key)."""
    for i in range(m):
        if W[memo + i, j] != W[x + i, j]:
            return False
    return True


@kernel
def _keep(W, j, memo, x, m):
    """Copy the m rows at ``x`` into the memo's key rows at ``memo``."""
    for i in range(m):
        W[memo + i, j] = W[x + i, j]


@kernel
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@kernel(inline="never")
def outward(W, j, q, f, n, wz, ax, ay, az, alz, qd, qdd, s):
    r"""Newton–Euler outward pass (``dynamics._outward``): each link's motion in the world frame.

    The root (the platform at ``(q_x, q_y, 0)``) turns at ``wz`` about the vertical with angular
    acceleration ``alz``, its point accelerating at ``(ax, ay, az)`` (``az``: gravity as an
    upward acceleration, or 0); the joint rates are the n rows at ``qd`` and the joint
    accelerations the n rows at ``qdd`` (``qdd = -1``: zero). Stores link k's angular
    velocity, angular acceleration and joint-origin acceleration in rows ``s + 9 k ..`` when
    ``s >= 0``, and returns the last link's ``(w, alpha, a, o)`` (12 numbers). Needs
    :func:`frames` at ``f``.
    """
    wp0, wp1, wp2 = 0.0, 0.0, wz
    ap0, ap1, ap2 = 0.0, 0.0, alz
    lp0, lp1, lp2 = ax, ay, az
    op0, op1, op2 = W[q, j], W[q + 1, j], 0.0
    for k in range(n):
        jf = f + F_HEAD + F_STRIDE * k
        o0, o1, o2 = W[jf + F_O, j], W[jf + F_O + 1, j], W[jf + F_O + 2, j]
        r0, r1, r2 = o0 - op0, o1 - op1, o2 - op2
        x0, x1, x2 = _cross(ap0, ap1, ap2, r0, r1, r2)
        y0, y1, y2 = _cross(wp0, wp1, wp2, r0, r1, r2)
        y0, y1, y2 = _cross(wp0, wp1, wp2, y0, y1, y2)
        lp0, lp1, lp2 = lp0 + x0 + y0, lp1 + x1 + y1, lp2 + x2 + y2
        qj = W[qd + k, j]
        qjj = W[qdd + k, j] if qdd >= 0 else 0.0
        z0, z1, z2 = W[jf + F_Z, j], W[jf + F_Z + 1, j], W[jf + F_Z + 2, j]
        wz0, wz1, wz2 = z0 * qj, z1 * qj, z2 * qj
        x0, x1, x2 = _cross(wp0, wp1, wp2, wz0, wz1, wz2)
        ap0, ap1, ap2 = ap0 + z0 * qjj + x0, ap1 + z1 * qjj + x1, ap2 + z2 * qjj + x2
        wp0, wp1, wp2 = wp0 + wz0, wp1 + wz1, wp2 + wz2
        if s >= 0:
            sk = s + 9 * k
            W[sk, j], W[sk + 1, j], W[sk + 2, j] = wp0, wp1, wp2
            W[sk + 3, j], W[sk + 4, j], W[sk + 5, j] = ap0, ap1, ap2
            W[sk + 6, j], W[sk + 7, j], W[sk + 8, j] = lp0, lp1, lp2
        op0, op1, op2 = o0, o1, o2
    return wp0, wp1, wp2, ap0, ap1, ap2, lp0, lp1, lp2, op0, op1, op2


@kernel
def _tip_acceleration(W, j, f, n, m):
    r"""The end-effector point's :math:`a + \alpha\times r + \omega\times(\omega\times r)`
    from the last link's motion ``m`` (:func:`outward`'s 12 numbers)."""
    w0, w1, w2, a0, a1, a2, l0, l1, l2, o0, o1, o2 = m
    pe = f + F_HEAD + F_STRIDE * n
    r0, r1, r2 = W[pe, j] - o0, W[pe + 1, j] - o1, W[pe + 2, j] - o2
    x0, x1, x2 = _cross(a0, a1, a2, r0, r1, r2)
    y0, y1, y2 = _cross(w0, w1, w2, r0, r1, r2)
    y0, y1, y2 = _cross(w0, w1, w2, y0, y1, y2)
    return l0 + x0 + y0, l1 + x1 + y1, l2 + x2 + y2


@kernel(inline="never")
def inward(W, j, q, f, g, n, ax, ay, alz, s, out):
    r"""Newton–Euler inward pass: the generalised forces (3 + n rows at ``out``).

    Link forces and moments from the link motion :func:`outward` stored at ``s``, the masses
    and world inertias of the geometry at ``g`` and the frames at ``f``; the platform (a mass
    at ``(q_x, q_y)`` with a yaw inertia) accelerates at ``(ax, ay)`` and ``alz``.
    """
    t = g + G_STRIDE * n
    f0, f1, f2 = 0.0, 0.0, 0.0
    n0, n1, n2 = 0.0, 0.0, 0.0
    for k in range(n - 1, -1, -1):
        jf = f + F_HEAD + F_STRIDE * k
        sk = s + 9 * k
        o0, o1, o2 = W[jf + F_O, j], W[jf + F_O + 1, j], W[jf + F_O + 2, j]
        rc0, rc1, rc2 = W[jf + F_C, j] - o0, W[jf + F_C + 1, j] - o1, W[jf + F_C + 2, j] - o2
        w0, w1, w2 = W[sk, j], W[sk + 1, j], W[sk + 2, j]
        a0, a1, a2 = W[sk + 3, j], W[sk + 4, j], W[sk + 5, j]
        x0, x1, x2 = _cross(a0, a1, a2, rc0, rc1, rc2)
        y0, y1, y2 = _cross(w0, w1, w2, rc0, rc1, rc2)
        y0, y1, y2 = _cross(w0, w1, w2, y0, y1, y2)
        m = W[g + G_STRIDE * k + G_MASS, j]
        F0 = m * (W[sk + 6, j] + x0 + y0)
        F1 = m * (W[sk + 7, j] + x1 + y1)
        F2 = m * (W[sk + 8, j] + x2 + y2)
        I = jf + F_I  # noqa: E741
        Iw0 = W[I, j] * w0 + W[I + 1, j] * w1 + W[I + 2, j] * w2
        Iw1 = W[I + 3, j] * w0 + W[I + 4, j] * w1 + W[I + 5, j] * w2
        Iw2 = W[I + 6, j] * w0 + W[I + 7, j] * w1 + W[I + 8, j] * w2
        g0, g1, g2 = _cross(w0, w1, w2, Iw0, Iw1, Iw2)
        N0 = W[I, j] * a0 + W[I + 1, j] * a1 + W[I + 2, j] * a2 + g0
        N1 = W[I + 3, j] * a0 + W[I + 4, j] * a1 + W[I + 5, j] * a2 + g1
        N2 = W[I + 6, j] * a0 + W[I + 7, j] * a1 + W[I + 8, j] * a2 + g2
        h0, h1, h2 = _cross(rc0, rc1, rc2, F0, F1, F2)
        if k < n - 1:
            nf = f + F_HEAD + F_STRIDE * (k + 1)
            d0, d1, d2 = W[nf + F_O, j] - o0, W[nf + F_O + 1, j] - o1, W[nf + F_O + 2, j] - o2
            k0, k1, k2 = _cross(d0, d1, d2, f0, f1, f2)
            n0, n1, n2 = N0 + h0 + n0 + k0, N1 + h1 + n1 + k1, N2 + h2 + n2 + k2
            f0, f1, f2 = F0 + f0, F1 + f1, F2 + f2
        else:
            n0, n1, n2 = N0 + h0, N1 + h1, N2 + h2
            f0, f1, f2 = F0, F1, F2
        W[out + 3 + k, j] = (
            W[jf + F_Z, j] * n0 + W[jf + F_Z + 1, j] * n1 + W[jf + F_Z + 2, j] * n2
        )
    j0 = f + F_HEAD
    d0, d1, d2 = W[j0 + F_O, j] - W[q, j], W[j0 + F_O + 1, j] - W[q + 1, j], W[j0 + F_O + 2, j]
    k0, k1, k2 = _cross(d0, d1, d2, f0, f1, f2)
    W[out, j] = W[t + T_MB, j] * ax + f0
    W[out + 1, j] = W[t + T_MB, j] * ay + f1
    W[out + 2, j] = W[t + T_IB, j] * alz + n2 + k2


@kernel(inline="never")
def rnea(W, j, q, f, g, n, qd, qdd, gscale, s, out):
    r"""``M(q) qdd + C(q, qd) qd + gscale g(q)`` (3 + n rows at ``out``): ``dynamics.inverse_dynamics``.

    :func:`outward` (link motion kept in the 9 n scratch rows at ``s``), then :func:`inward`;
    gravity is an upward acceleration ``gscale * g`` of the root.
    """
    az = gscale * W[g + G_STRIDE * n + T_GRAV, j]
    ax, ay, alz = W[qdd, j], W[qdd + 1, j], W[qdd + 2, j]
    outward(W, j, q, f, n, W[qd + 2, j], ax, ay, az, alz, qd + 3, qdd + 3, s)
    inward(W, j, q, f, g, n, ax, ay, alz, s, out)


@kernel
def _motions(W, j, f, n, ct, st, d, px, py, e):
    r"""Unit motions of the reduced coordinates (``v``, ``w``, then the joints) into the
    ``6 (2 + n)`` rows at ``e``: for each, the angular velocity and the velocity of the
    platform's point ``P = (q_x, q_y, 0)``."""
    W[e, j], W[e + 1, j], W[e + 2, j] = 0.0, 0.0, 0.0  # v: translation along the heading
    W[e + 3, j], W[e + 4, j], W[e + 5, j] = ct, st, 0.0
    # w: rotation about the vertical through the wheel axle's midpoint
    W[e + 6, j], W[e + 7, j], W[e + 8, j] = 0.0, 0.0, 1.0
    W[e + 9, j], W[e + 10, j], W[e + 11, j] = -d * st, d * ct, 0.0
    for k in range(n):
        jf = f + F_HEAD + F_STRIDE * k
        ek = e + 12 + 6 * k
        z0, z1, z2 = W[jf + F_Z, j], W[jf + F_Z + 1, j], W[jf + F_Z + 2, j]
        r0, r1, r2 = W[jf + F_O, j] - px, W[jf + F_O + 1, j] - py, W[jf + F_O + 2, j]
        v0, v1, v2 = _cross(r0, r1, r2, z0, z1, z2)  # v_P = z x (P - o) = (o - P) x z
        W[ek, j], W[ek + 1, j], W[ek + 2, j] = z0, z1, z2
        W[ek + 3, j], W[ek + 4, j], W[ek + 5, j] = v0, v1, v2


def mass_matrix_rows(n: int) -> int:
    """Scratch rows :func:`mass_matrix` needs: the unit motions of the ``2 + n`` coordinates."""
    return 6 * (n + 2)


@kernel(inline="never")
def mass_matrix(W, j, q, g, n, f, e, M):
    r"""The reduced mass matrix :math:`\tilde M = \tilde S^TM\tilde S` (row-major at ``M``).

    The composite-rigid-body algorithm (Walker and Orin's method 3; Featherstone,
    *Rigid Body Dynamics Algorithms*, 2008, Sec. 6.2) in the world frame, on the reduced
    coordinates directly: inward over the links, the composite body of links ``k ..``
    (mass ``m``, first moment ``h`` and inertia ``K`` about the platform's point ``P``) and
    the momentum it has moving with the unit motion :math:`e_b = (\omega_b, v_b)` of the
    coordinate ``b`` it starts at, :math:`(m v_b + \omega_b\times h,\;
    K\omega_b + h\times v_b)` (Featherstone's :math:`F = I^c_i S_i`); then
    :math:`\tilde M_{ab}` for ``a <= b`` is that momentum's power on :math:`e_a` (the
    kinetic-energy inner product of the two unit motions). The platform (a mass at ``P``
    with a yaw inertia) joins for the base block. The unit motions are computed once, into
    the :func:`mass_matrix_rows` scratch rows at ``e``. Needs :func:`frames` at ``f``.
    """
    nn = n + 2
    t = g + G_STRIDE * n
    d = W[t + T_D, j]
    ct, st = sincos(W[q + 2, j])
    px, py = W[q, j], W[q + 1, j]
    _motions(W, j, f, n, ct, st, d, px, py, e)
    mc, h0, h1, h2 = 0.0, 0.0, 0.0, 0.0
    K00, K01, K02, K11, K12, K22 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    for b in range(nn - 1, -1, -1):  # the joints outward-in, then the base's w and v
        if b >= 2:  # link b - 2 joins the composite body
            jf = f + F_HEAD + F_STRIDE * (b - 2)
            m = W[g + G_STRIDE * (b - 2) + G_MASS, j]
            r0, r1, r2 = W[jf + F_C, j] - px, W[jf + F_C + 1, j] - py, W[jf + F_C + 2, j]
            I = jf + F_I  # noqa: E741
            rr = r0 * r0 + r1 * r1 + r2 * r2
            mc += m
            h0, h1, h2 = h0 + m * r0, h1 + m * r1, h2 + m * r2
            K00 += W[I, j] + m * (rr - r0 * r0)
            K01 += W[I + 1, j] - m * (r0 * r1)
            K02 += W[I + 2, j] - m * (r0 * r2)
            K11 += W[I + 4, j] + m * (rr - r1 * r1)
            K12 += W[I + 5, j] - m * (r1 * r2)
            K22 += W[I + 8, j] + m * (rr - r2 * r2)
        elif b == 1:  # then the platform
            mc += W[t + T_MB, j]
            K22 += W[t + T_IB, j]
        eb = e + 6 * b
        c0, c1, c2 = W[eb, j], W[eb + 1, j], W[eb + 2, j]
        x0, x1, x2 = W[eb + 3, j], W[eb + 4, j], W[eb + 5, j]
        s0, s1, s2 = _cross(c0, c1, c2, h0, h1, h2)
        y0, y1, y2 = _cross(h0, h1, h2, x0, x1, x2)
        p0, p1, p2 = mc * x0 + s0, mc * x1 + s1, mc * x2 + s2  # linear momentum
        l0 = K00 * c0 + K01 * c1 + K02 * c2 + y0  # angular momentum about P
        l1 = K01 * c0 + K11 * c1 + K12 * c2 + y1
        l2 = K02 * c0 + K12 * c1 + K22 * c2 + y2
        for a in range(b + 1):
            ea = e + 6 * a
            val = (
                W[ea + 3, j] * p0 + W[ea + 4, j] * p1 + W[ea + 5, j] * p2
                + (W[ea, j] * l0 + W[ea + 1, j] * l1 + W[ea + 2, j] * l2)
            )  # fmt: skip
            W[M + a * nn + b, j] = val
            W[M + b * nn + a, j] = val


@kernel(inline="never")
def generalised_force(W, j, q, nu, a, g, n, f, s, out):
    r""":math:`\tilde S^T\mathrm{ID}(\tilde S\nu, \tilde Sa + \dot{\tilde S}\nu, g) + \tilde F(\nu)`
    (2 + n rows at ``out``): :math:`\tilde M a + \tilde b` by one Newton–Euler pass.

    ``a = -1``: zero acceleration, the bias :math:`\tilde b`. Needs :func:`frames` at ``f`` and
    :func:`reduced_rows` scratch rows at ``s``.
    """
    nq = n + 3
    t = g + G_STRIDE * n
    qd = s + 9 * n
    qdd = qd + nq
    hq = qdd + nq
    d = W[t + T_D, j]
    ct, st = sincos(W[q + 2, j])
    v, w = W[nu, j], W[nu + 1, j]
    a0, a1 = (W[a, j], W[a + 1, j]) if a >= 0 else (0.0, 0.0)
    W[qd, j], W[qd + 1, j], W[qd + 2, j] = v * ct - d * w * st, v * st + d * w * ct, w  # S nu
    W[qdd, j] = (ct * a0 - d * st * a1) + (-st * w * v - d * ct * w * w)  # S a + S_dot nu
    W[qdd + 1, j] = (st * a0 + d * ct * a1) + (ct * w * v - d * st * w * w)
    W[qdd + 2, j] = a1
    for k in range(n):
        W[qd + 3 + k, j] = W[nu + 2 + k, j]
        W[qdd + 3 + k, j] = W[a + 2 + k, j] if a >= 0 else 0.0
    rnea(W, j, q, f, g, n, qd, qdd, 1.0, s, hq)
    W[out, j] = ct * W[hq, j] + st * W[hq + 1, j]  # S^T (.)
    W[out + 1, j] = -d * st * W[hq, j] + d * ct * W[hq + 1, j] + W[hq + 2, j]
    for k in range(n):
        W[out + 2 + k, j] = W[hq + 3 + k, j]
    friction(W, j, nu, g, n, out)


@kernel(inline="never")
def reduced(W, j, q, nu, g, n, f, s, M, h):
    r"""``M_tilde`` (row-major at ``M``) and ``b_tilde`` (at ``h``) at ``(q, nu)``: ``reduced_dynamics``.

    Needs :func:`frames` at ``f`` and :func:`reduced_rows` scratch rows at ``s``.
    :math:`\tilde M` by the composite-rigid-body algorithm (:func:`mass_matrix`); the bias
    :math:`\tilde S^T(M\dot{\tilde S}\nu + C\dot q + g) + \tilde F` with the platform's viscous
    and smoothed Coulomb wheel friction (Eq. (8)) by one Newton–Euler pass
    (:func:`generalised_force`).
    """
    mass_matrix(W, j, q, g, n, f, s, M)  # s: the unit motions, then the pass's rows
    generalised_force(W, j, q, nu, -1, g, n, f, s, h)


def state_memo_rows(n: int) -> int:
    """Rows :func:`reduced_memo` keeps: the ``3 + n`` coordinates, ``2 + n`` velocities, a flag."""
    return 2 * n + 6


@kernel(inline="never")
def reduced_memo(W, j, q, nu, g, n, f, s, M, h, memo):
    """:func:`reduced` at ``(q, nu)``, unless ``M`` and ``h`` already hold it there.

    The ``memo`` rows (:func:`state_memo_rows`) keep the state the rows were last computed
    at and a flag (0 in a fresh table), as :func:`frames_memo` does for the frames: the plant
    and its exact controller model evaluate the dynamics at the same stage state.
    """
    nq, m = n + 3, 2 * n + 5
    if W[memo + m, j] == 1.0 and _kept(W, j, memo, q, nq) and _kept(W, j, memo + nq, nu, n + 2):
        return
    reduced(W, j, q, nu, g, n, f, s, M, h)
    _keep(W, j, memo, q, nq)
    _keep(W, j, memo + nq, nu, n + 2)
    W[memo + m, j] = 1.0


@kernel
def friction(W, j, nu, g, n, h):
    r"""Add the reduced friction at ``nu`` to the 2 + n rows at ``h`` (``_reduced_friction``).

    The wheels' viscous and smoothed Coulomb friction :math:`\bar B\tau_f(\bar B^TV)`
    (Eq. (8), ``Platform.reduced_friction``), then the same law on each joint rate.
    """
    t = g + G_STRIDE * n
    v, w = W[nu, j], W[nu + 1, j]
    rho, R = W[t + T_RHO, j], W[t + T_R, j]
    b1 = W[t + T_KF, j] * v
    b2 = W[t + T_KR2, j] * w
    c, wc = W[t + T_C, j], W[t + T_WC, j]
    if c != 0.0:
        c1 = c * math.tanh(((v + R * w) / rho) / wc)
        c2 = c * math.tanh(((v - R * w) / rho) / wc)
        b1 += (c1 + c2) / rho
        b2 += R * (c1 - c2) / rho
    W[h, j] += b1
    W[h + 1, j] += b2
    inv_w = W[t + T_INV_JW, j]
    for k in range(n):  # joint friction, the same law on q_dot_k
        qk = W[nu + 2 + k, j]
        ck = W[t + T_ROWS + n + k, j]
        fk = W[t + T_ROWS + k, j] * qk
        if ck != 0.0:  # no libm tanh for a joint without Coulomb friction (the term is 0)
            fk += ck * math.tanh(qk * inv_w)
        W[h + 2 + k, j] += fk


@kernel(inline="never")
def task(W, j, q, nu, g, n, f, p, J, drift):
    """End-effector point, whole-body Jacobian ``J = J_q S`` (row-major) and drift ``Jdot nu``.

    Needs :func:`frames` at ``f``; the twin of ``MobileManipulator.task_terms``.
    """
    nn = n + 2
    t = g + G_STRIDE * n
    d = W[t + T_D, j]
    ct, st = sincos(W[q + 2, j])
    v, w = W[nu, j], W[nu + 1, j]
    pe = f + F_HEAD + F_STRIDE * n
    pE0, pE1, pE2 = W[pe, j], W[pe + 1, j], W[pe + 2, j]
    W[p, j], W[p + 1, j], W[p + 2, j] = pE0, pE1, pE2
    ex, ey = pE0 - W[q, j], pE1 - W[q + 1, j]
    # base columns: d p/d(x, y) = e_x, e_y; d p/d theta = e_z x (p - o_B)
    W[J, j], W[J + nn, j], W[J + 2 * nn, j] = ct, st, 0.0
    W[J + 1, j], W[J + nn + 1, j], W[J + 2 * nn + 1, j] = -d * st - ey, d * ct + ex, 0.0
    for k in range(n):
        jf = f + F_HEAD + F_STRIDE * k
        c0, c1, c2 = _cross(
            W[jf + F_Z, j], W[jf + F_Z + 1, j], W[jf + F_Z + 2, j],
            pE0 - W[jf + F_O, j], pE1 - W[jf + F_O + 1, j], pE2 - W[jf + F_O + 2, j],
        )  # fmt: skip
        W[J + 2 + k, j], W[J + nn + 2 + k, j], W[J + 2 * nn + 2 + k, j] = c0, c1, c2
    # drift: the end effector's acceleration at q_dot = S nu, q_ddot = S_dot nu
    m = outward(W, j, q, f, n, w, -st * w * v - d * ct * w * w, ct * w * v - d * st * w * w,
                0.0, 0.0, nu + 2, -1, -1)  # fmt: skip
    W[drift, j], W[drift + 1, j], W[drift + 2, j] = _tip_acceleration(W, j, f, n, m)


@kernel
def kinematics(W, j, q, nu, g, n, out):
    r""":math:`\dot q = \tilde S(q)\nu` (3 + n rows): ``MobileManipulator.kinematics``."""
    d = W[g + G_STRIDE * n + T_D, j]
    ct, st = sincos(W[q + 2, j])
    v, w = W[nu, j], W[nu + 1, j]
    W[out, j], W[out + 1, j], W[out + 2, j] = v * ct - d * w * st, v * st + d * w * ct, w
    for k in range(n):
        W[out + 3 + k, j] = W[nu + 2 + k, j]


@kernel
def generalised_input(W, j, tau, g, n, out):
    r""":math:`\mathrm{blockdiag}(\bar B, I)\tau` (2 + n rows): ``MobileManipulator.generalised_input``."""
    t = g + G_STRIDE * n
    t1, t2 = W[tau, j], W[tau + 1, j]
    W[out, j] = (t1 + t2) * W[t + T_INV_RHO, j]
    W[out + 1, j] = (t1 - t2) * W[t + T_R_RHO, j]
    for k in range(n):
        W[out + 2 + k, j] = W[tau + 2 + k, j]


@kernel
def torques_for(W, j, u, g, n, out):
    r"""Inverse of :func:`generalised_input` (2 + n rows): ``MobileManipulator.torques_for``."""
    t = g + G_STRIDE * n
    half, inv_r = W[t + T_HALF, j], W[t + T_INV_R, j]
    u0, u1 = W[u, j], W[u + 1, j] * inv_r
    W[out, j], W[out + 1, j] = half * (u0 + u1), half * (u0 - u1)
    for k in range(n):
        W[out + 2 + k, j] = W[u + 2 + k, j]


@kernel(inline="never")
def solve(W, j, A, rhs, m, out, work):
    """``out = A^-1 rhs`` for an m x m symmetric positive-definite ``A`` (row-major, kept).

    Cholesky ``A = L L^T`` into the m*m rows at ``work``, then two triangular solves; ``out``
    may be ``rhs``.
    """
    for r in range(m):
        for c in range(r + 1):
            s = W[A + r * m + c, j]
            for k in range(c):
                s -= W[work + r * m + k, j] * W[work + c * m + k, j]
            if r == c:
                W[work + r * m + r, j] = math.sqrt(s)
            else:
                W[work + r * m + c, j] = s / W[work + c * m + c, j]
    for r in range(m):
        s = W[rhs + r, j]
        for k in range(r):
            s -= W[work + r * m + k, j] * W[out + k, j]
        W[out + r, j] = s / W[work + r * m + r, j]
    for r in range(m - 1, -1, -1):
        s = W[out + r, j]
        for k in range(r + 1, m):
            s -= W[work + k * m + r, j] * W[out + k, j]
        W[out + r, j] = s / W[work + r * m + r, j]


@kernel
def matvec(W, j, A, x, r, c, out):
    """``out = A x`` for an r x c row-major ``A`` (``out`` must not overlap ``x``)."""
    for a in range(r):
        s = 0.0
        for b in range(c):
            s += W[A + a * c + b, j] * W[x + b, j]
        W[out + a, j] = s


@kernel
def copy(W, j, src, dst, m):
    """Copy m rows of robot j."""
    for a in range(m):
        W[dst + a, j] = W[src + a, j]


@kernel
def subtract(W, j, a, b, m, out):
    """``out = a - b`` over m rows."""
    for k in range(m):
        W[out + k, j] = W[a + k, j] - W[b + k, j]


@kernel
def add(W, j, a, b, m, out):
    """``out = a + b`` over m rows."""
    for k in range(m):
        W[out + k, j] = W[a + k, j] + W[b + k, j]


@kernel(inline="never")
def pinv_solve(W, j, J, nn, c0, m, k, winv, rhs, sd, out, A, work):
    r"""``out = J_W^+ rhs`` for the k x m block of columns ``c0 ..`` of the k x nn row-major ``J``.

    :math:`J_W^+ = W^{-1}J^T(JW^{-1}J^T + \lambda^2 I)^{-1}` with :math:`W^{-1}` the m rows at
    ``winv`` and Nakamura's variable damping :math:`\lambda^2 = \lambda_0^2(1 - w/w_0)^2` where
    :math:`w = \sqrt{\det(JW^{-1}J^T)} < w_0` (``w_0, lambda_0`` at ``sd, sd + 1``), else 0:
    ``controllers._weighted_pinv``. ``A`` holds k*k rows, ``work`` k*k + k.
    """
    for r in range(k):
        for c in range(k):
            s = 0.0
            for i in range(m):
                s += W[J + r * nn + c0 + i, j] * W[winv + i, j] * W[J + c * nn + c0 + i, j]
            W[A + r * k + c, j] = s
    if k == 1:
        det = W[A, j]
    elif k == 2:
        det = W[A, j] * W[A + 3, j] - W[A + 1, j] * W[A + 2, j]
    else:
        det = (
            W[A, j] * (W[A + 4, j] * W[A + 8, j] - W[A + 5, j] * W[A + 7, j])
            - W[A + 1, j] * (W[A + 3, j] * W[A + 8, j] - W[A + 5, j] * W[A + 6, j])
            + W[A + 2, j] * (W[A + 3, j] * W[A + 7, j] - W[A + 4, j] * W[A + 6, j])
        )
    w = math.sqrt(max(det, 0.0))
    thr, damp = W[sd, j], W[sd + 1, j]
    if w < thr:
        lam2 = damp * damp * (1.0 - w / thr) ** 2
        for r in range(k):
            W[A + r * k + r, j] += lam2
    y = work + k * k
    solve(W, j, A, rhs, k, y, work)
    for i in range(m):
        s = 0.0
        for r in range(k):
            s += W[J + r * nn + c0 + i, j] * W[y + r, j]
        W[out + i, j] = W[winv + i, j] * s


@kernel(inline="never")
def ee_acceleration(W, j, q, f, g, n, qd, qdd, out):
    r"""World acceleration of the end-effector point for generalised ``(qd, qdd)`` (3 rows).

    The twin of ``dynamics.end_effector_acceleration``: the outward pass of angular velocity,
    angular acceleration and joint-origin acceleration (no gravity), then the point's
    :math:`a + \alpha\times r + \omega\times(\omega\times r)`. With ``qd = S nu`` and
    ``qdd = S_dot nu`` it is the drift ``Jdot nu`` of :func:`task`. Needs :func:`frames`.
    """
    m = outward(W, j, q, f, n, W[qd + 2, j], W[qdd, j], W[qdd + 1, j], 0.0, W[qdd + 2, j],
                qd + 3, qdd + 3, -1)  # fmt: skip
    W[out, j], W[out + 1, j], W[out + 2, j] = _tip_acceleration(W, j, f, n, m)
