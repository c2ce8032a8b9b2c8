r"""Arms of revolute joints: a planar arm and a spatial arm (DH or URDF-style joints).

Both describe one serial chain the same way, which is all the kinematics and dynamics read:

* joint ``i`` sits at the fixed placement ``X_PJ[i]`` (rotation ``origin_R[i]``, translation
  ``origin_p[i]``) in its parent's frame (the mount frame for joint 0), and rotates its child
  link about the unit ``axis[i]`` (in the joint frame) by the joint angle ``q[i]``;
* link ``i`` has mass ``masses[i]``, centre of mass ``coms[i]`` and inertia tensor
  ``inertias[i]`` about that centre, both in its own (child) frame;
* the end-effector point sits at ``tool_p`` in the last link's frame.

Parameters are SI (m, kg, kg m^2, rad) and shared by every robot of a batch.

References
----------
.. [1] R. Featherstone, *Rigid Body Dynamics Algorithms*, Springer 2008, ch. 4 (joint and
   link model); URDF ``<joint><origin xyz rpy/><axis/></joint>`` convention.
.. [2] J. Denavit and R. S. Hartenberg, "A kinematic notation for lower-pair mechanisms based
   on matrices", J. Appl. Mech. 22, 1955 (standard DH: ``Rz(theta) Tz(d) Tx(a) Rx(alpha)``).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nonholo._validation import show

__all__ = ["Arm", "Joint", "Payload", "PlanarArm", "SpatialArm", "carrying", "rotation_rpy"]


def rotation_rpy(rpy: Sequence[float]) -> np.ndarray:
    """Rotation ``Rz(yaw) Ry(pitch) Rx(roll)`` of URDF's ``rpy`` (fixed-axis roll, pitch, yaw)."""
    r, p, y = (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


def _vector(name: str, value: Any, size: int) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {show(value)}: must be {size} real numbers") from None
    if arr.shape != (size,):
        raise ValueError(f"{name} = {show(value)}: must be {size} real numbers")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} = {show(value)}: must be finite")
    return arr


def _per_link(name: str, value: Any, n: int | None) -> np.ndarray:
    """A 1-D array of finite floats, one per link."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {show(value)}: must be a list of real numbers") from None
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{name} = {show(value)}: must be a non-empty list of numbers, one a link")
    if n is not None and arr.size != n:
        raise ValueError(f"{name} has {arr.size} entries: must have one per link ({n})")
    bad = ~np.isfinite(arr)
    if bad.any():
        raise ValueError(
            f"{name}[{int(np.flatnonzero(bad)[0])}] = {show(float(arr[bad][0]))}: must be finite"
        )
    return arr


def _inertia_tensor(name: str, value: Any) -> np.ndarray:
    """A symmetric positive-definite 3x3 matrix, from 3 (diagonal), 6 (xx yy zz xy xz yz) or 3x3."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {show(value)}: must be an inertia tensor") from None
    if arr.shape == (3,):
        arr = np.diag(arr)
    elif arr.shape == (6,):
        xx, yy, zz, xy, xz, yz = arr
        arr = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    if arr.shape != (3, 3):
        raise ValueError(
            f"{name} = {show(value)}: must be 3 (principal), 6 (xx, yy, zz, xy, xz, yz) or 3x3 numbers"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} = {show(value)}: must be finite")
    if not np.allclose(arr, arr.T, rtol=0.0, atol=1e-12 * max(1.0, np.abs(arr).max())):
        raise ValueError(f"{name} = {show(arr.tolist())}: an inertia tensor must be symmetric")
    eig = np.linalg.eigvalsh(arr)
    if eig[0] <= 0:
        raise ValueError(
            f"{name} = {show(arr.tolist())}: must be positive definite (smallest eigenvalue "
            f"{show(float(eig[0]))} <= 0)"
        )
    return arr


def _limits(value: Any, n: int) -> np.ndarray:
    if value is None:
        return np.tile([-np.inf, np.inf], (n, 1))
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"joint_limits = {show(value)}: must be {n} [lower, upper] pairs") from None
    if arr.shape != (n, 2):
        raise ValueError(f"joint_limits = {show(value)}: must be {n} [lower, upper] pairs (rad)")
    if np.isnan(arr).any():
        raise ValueError(f"joint_limits = {show(value)}: must not be NaN")
    bad = np.flatnonzero(arr[:, 0] >= arr[:, 1])
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"joint_limits[{i}] = {show(arr[i].tolist())}: needs lower < upper")
    return arr


class Arm:
    """What :class:`PlanarArm` and :class:`SpatialArm` provide (see the module docstring).

    Attributes
    ----------
    origin_R : ndarray, shape (n, 3, 3)
    origin_p : ndarray, shape (n, 3)
    axis : ndarray, shape (n, 3)
    masses : ndarray, shape (n,)
    coms : ndarray, shape (n, 3)
    inertias : ndarray, shape (n, 3, 3)
    tool_p : ndarray, shape (3,)
    joint_limits : ndarray, shape (n, 2)
    task_dim : int
        End-effector coordinates the controllers track: 2 (x, y) for a planar arm, 3 for a
        spatial one.
    """

    origin_R: np.ndarray
    origin_p: np.ndarray
    axis: np.ndarray
    masses: np.ndarray
    coms: np.ndarray
    inertias: np.ndarray
    tool_p: np.ndarray
    joint_limits: np.ndarray
    task_dim: int

    @property
    def n_joints(self) -> int:
        """Number of revolute joints ``n``."""
        return int(self.masses.size)

    @property
    def reach(self) -> float:
        """Upper bound of the end-effector's distance from joint 0 (m): the summed offsets."""
        return float(np.linalg.norm(self.origin_p[1:], axis=-1).sum() + np.linalg.norm(self.tool_p))

    def _freeze(self) -> None:
        for name in ("origin_R", "origin_p", "axis", "masses", "coms", "inertias", "tool_p"):
            arr = np.array(getattr(self, name), dtype=float)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        self.joint_limits.setflags(write=False)


@dataclass(frozen=True, eq=False)
class PlanarArm(Arm):
    r"""An arm of n revolute joints moving in the platform's plane (all axes vertical).

    Link ``i`` is a segment of length ``lengths[i]`` along its own x axis from joint ``i`` to
    joint ``i + 1`` (the end effector for the last link).

    Parameters
    ----------
    lengths : sequence of float
        Link lengths (m), > 0.
    masses : sequence of float
        Link masses (kg), > 0.
    com : sequence of float, optional
        Distance of each link's centre of mass from its joint along the link (m); default
        half the length.
    inertias : sequence of float, optional
        Yaw moment of inertia of each link about its centre of mass (kg m^2), > 0; default a
        slender rod's ``m l^2 / 12``. (Only the vertical component acts in planar motion; the
        tensor handed to the dynamics is ``inertias[i] * I_3``.)
    joint_limits : sequence of (lower, upper), optional
        Joint ranges (rad); default unlimited.

    Raises
    ------
    ValueError
        Naming the field, the link and the rule (zero length, negative mass, ...).

    Examples
    --------
    >>> arm = PlanarArm(lengths=[0.5, 0.4], masses=[2.0, 1.0])
    >>> arm.n_joints, arm.reach
    (2, 0.9)
    """

    lengths: Sequence[float] = (0.5, 0.4)
    masses: Sequence[float] = (2.0, 1.0)  # type: ignore[assignment]
    com: Sequence[float] | None = None
    inertias: Sequence[float] | None = None  # type: ignore[assignment]
    joint_limits: Any = None
    task_dim: int = field(default=2, init=False)

    def __post_init__(self) -> None:
        lengths = _per_link("lengths", self.lengths, None)
        n = lengths.size
        bad = np.flatnonzero(lengths <= 0)
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"lengths[{i}] = {show(float(lengths[i]))}: a link length must be > 0")
        masses = _per_link("masses", self.masses, n)
        bad = np.flatnonzero(masses <= 0)
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"masses[{i}] = {show(float(masses[i]))}: a link mass must be > 0")
        com = 0.5 * lengths if self.com is None else _per_link("com", self.com, n)
        izz = (
            masses * lengths**2 / 12
            if self.inertias is None
            else _per_link("inertias", self.inertias, n)
        )
        bad = np.flatnonzero(izz <= 0)
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"inertias[{i}] = {show(float(izz[i]))}: a link's moment of inertia must be > 0 "
                "(positive definite)"
            )
        object.__setattr__(self, "lengths", lengths)
        object.__setattr__(self, "masses", masses)
        object.__setattr__(self, "com", com)
        object.__setattr__(self, "inertias", izz[:, None, None] * np.eye(3))
        object.__setattr__(self, "joint_limits", _limits(self.joint_limits, n))
        origin_p = np.zeros((n, 3))
        origin_p[1:, 0] = lengths[:-1]
        object.__setattr__(self, "origin_R", np.tile(np.eye(3), (n, 1, 1)))
        object.__setattr__(self, "origin_p", origin_p)
        object.__setattr__(self, "axis", np.tile([0.0, 0.0, 1.0], (n, 1)))
        object.__setattr__(self, "coms", np.stack([com, 0 * com, 0 * com], axis=-1))
        object.__setattr__(self, "tool_p", np.array([lengths[-1], 0.0, 0.0]))
        self._freeze()
        self.com.setflags(write=False)  # type: ignore[union-attr]
        self.lengths.setflags(write=False)  # type: ignore[attr-defined]

    @property
    def link_inertias(self) -> np.ndarray:
        """Yaw inertia of each link about its centre of mass (kg m^2), shape (n,)."""
        return self.inertias[:, 2, 2]


@dataclass(frozen=True, eq=False)
class Joint:
    """One revolute joint and the link it moves, URDF-style.

    Parameters
    ----------
    xyz, rpy : sequence of 3 floats
        Placement of the joint frame in the parent link's frame (m; rad, URDF roll-pitch-yaw).
    axis : sequence of 3 floats
        Rotation axis in the joint frame (normalised here; must not be zero).
    mass : float
        Link mass (kg), > 0.
    com : sequence of 3 floats
        Link centre of mass in the joint (child) frame (m).
    inertia : 3, 6 or 3x3 floats
        Inertia tensor about the centre of mass in the child frame (kg m^2): principal moments,
        ``(xx, yy, zz, xy, xz, yz)`` or the matrix; symmetric positive definite.
    """

    xyz: Sequence[float] = (0.0, 0.0, 0.0)
    rpy: Sequence[float] = (0.0, 0.0, 0.0)
    axis: Sequence[float] = (0.0, 0.0, 1.0)
    mass: float = 1.0
    com: Sequence[float] = (0.0, 0.0, 0.0)
    inertia: Any = (0.01, 0.01, 0.01)

    def __post_init__(self) -> None:
        object.__setattr__(self, "xyz", _vector("xyz", self.xyz, 3))
        object.__setattr__(self, "rpy", _vector("rpy", self.rpy, 3))
        axis = _vector("axis", self.axis, 3)
        norm = float(np.linalg.norm(axis))
        if norm < 1e-12:
            raise ValueError(f"axis = {show(axis.tolist())}: a joint axis must not be zero")
        object.__setattr__(self, "axis", axis / norm)
        if isinstance(self.mass, bool) or not np.isfinite(np.float64(self.mass)):
            raise ValueError(f"mass = {show(self.mass)}: must be a finite number")
        if float(self.mass) <= 0:
            raise ValueError(f"mass = {show(self.mass)}: a link mass must be > 0")
        object.__setattr__(self, "mass", float(self.mass))
        object.__setattr__(self, "com", _vector("com", self.com, 3))
        object.__setattr__(self, "inertia", _inertia_tensor("inertia", self.inertia))


@dataclass(frozen=True, eq=False)
class SpatialArm(Arm):
    r"""A spatial serial arm of revolute joints, from URDF-style :class:`Joint` definitions.

    Build it from standard Denavit–Hartenberg parameters with :meth:`from_dh`.

    Parameters
    ----------
    joints : sequence of Joint or dict
        The joints from the mount outwards (dicts are passed to :class:`Joint`).
    tool : sequence of 3 floats
        End-effector point in the last link's frame (m).
    joint_limits : sequence of (lower, upper), optional
        Joint ranges (rad); default unlimited.

    Raises
    ------
    ValueError
        ``joints[i]: ...`` naming the joint, the field and the rule.

    Examples
    --------
    >>> arm = SpatialArm.from_dh(
    ...     [(0.0, np.pi / 2, 0.3, 0.0), (0.4, 0.0, 0.0, 0.0)], masses=[1.0, 1.0],
    ...     coms=[(0.0, 0.0, 0.0), (-0.2, 0.0, 0.0)], inertias=[(0.01, 0.01, 0.01)] * 2)
    >>> arm.n_joints, arm.task_dim
    (2, 3)
    """

    joints: Sequence[Joint | dict[str, Any]] = ()
    tool: Sequence[float] = (0.0, 0.0, 0.0)
    joint_limits: Any = None
    task_dim: int = field(default=3, init=False)

    def __post_init__(self) -> None:
        if isinstance(self.joints, str | bytes) or not isinstance(self.joints, Sequence):
            raise ValueError(f"joints = {show(self.joints)}: must be a list of Joint definitions")
        if len(self.joints) == 0:
            raise ValueError("joints = []: an arm needs at least one joint")
        built = []
        for i, j in enumerate(self.joints):
            try:
                built.append(j if isinstance(j, Joint) else Joint(**dict(j)))
            except (TypeError, ValueError) as exc:
                raise ValueError(f"joints[{i}]: {exc}") from None
        object.__setattr__(self, "joints", tuple(built))
        object.__setattr__(self, "tool", _vector("tool", self.tool, 3))
        n = len(built)
        object.__setattr__(self, "origin_R", np.stack([rotation_rpy(j.rpy) for j in built]))
        object.__setattr__(self, "origin_p", np.stack([j.xyz for j in built]))
        object.__setattr__(self, "axis", np.stack([j.axis for j in built]))
        object.__setattr__(self, "masses", np.array([j.mass for j in built]))
        object.__setattr__(self, "coms", np.stack([j.com for j in built]))
        object.__setattr__(self, "inertias", np.stack([j.inertia for j in built]))
        object.__setattr__(self, "tool_p", np.array(self.tool))
        object.__setattr__(self, "joint_limits", _limits(self.joint_limits, n))
        self._freeze()

    @classmethod
    def from_dh(
        cls,
        dh: Sequence[Sequence[float]],
        masses: Sequence[float],
        coms: Sequence[Sequence[float]],
        inertias: Sequence[Any],
        joint_limits: Any = None,
    ) -> SpatialArm:
        r"""Arm from standard DH rows ``(a, alpha, d, theta_offset)``.

        Link ``i``'s frame is DH frame ``i``: :math:`T_{i-1,i} = R_z(q_i + \theta_i) T_z(d_i)
        T_x(a_i) R_x(\alpha_i)`. ``coms`` and ``inertias`` are given in DH frame ``i``
        (Corke's convention) and moved here to the joint frame, which sits before the fixed
        part ``Tz(d) Tx(a) Rx(alpha)``; the end effector is the origin of the last DH frame.

        Raises
        ------
        ValueError
            ``dh[i]`` or the per-link lists malformed.
        """
        rows = []
        for i, row in enumerate(dh):
            rows.append(_vector(f"dh[{i}] (a, alpha, d, theta_offset)", row, 4))
        if not rows:
            raise ValueError("dh = []: an arm needs at least one joint")
        n = len(rows)
        for name, seq in (("masses", masses), ("coms", coms), ("inertias", inertias)):
            if len(seq) != n:
                raise ValueError(f"{name} has {len(seq)} entries: must have one per DH row ({n})")

        def fixed(row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            a, alpha, d, _ = row
            ca, sa = np.cos(alpha), np.sin(alpha)
            R = np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
            return R, np.array([a, 0.0, d])

        joints = []
        prev_R, prev_p = np.eye(3), np.zeros(3)
        for i, row in enumerate(rows):
            Rf, pf = fixed(row)
            origin_R = prev_R @ rotation_rpy((0.0, 0.0, row[3]))
            rpy = _rpy_of(origin_R)
            com = Rf @ _vector(f"coms[{i}]", coms[i], 3) + pf
            inertia = Rf @ _inertia_tensor(f"inertias[{i}]", inertias[i]) @ Rf.T
            joints.append(
                Joint(
                    xyz=prev_p,
                    rpy=rpy,
                    axis=(0.0, 0.0, 1.0),
                    mass=masses[i],
                    com=com,
                    inertia=0.5 * (inertia + inertia.T),
                )
            )
            prev_R, prev_p = Rf, pf
        return cls(joints=joints, tool=prev_p, joint_limits=joint_limits)


def _rpy_of(R: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw of a rotation (inverse of :func:`rotation_rpy` away from pitch = ±pi/2)."""
    pitch = float(np.arcsin(np.clip(-R[2, 0], -1.0, 1.0)))
    if abs(abs(pitch) - np.pi / 2) < 1e-9:
        return 0.0, pitch, float(np.arctan2(-R[0, 1], R[1, 1]))
    return float(np.arctan2(R[2, 1], R[2, 2])), pitch, float(np.arctan2(R[1, 0], R[0, 0]))


@dataclass(frozen=True)
class Payload:
    r"""A rigid load held at the end effector: added to the last link's mass and inertia.

    Parameters
    ----------
    mass : float
        (kg), >= 0.
    com : 3 floats, optional
        Its centre of mass in the last link's frame (m); default the tool point.
    inertia : 3 floats or 3x3, optional
        Its inertia tensor about its centre of mass, in the last link's frame (kg m^2):
        the diagonal or the matrix; default 0 (a point mass).

    The loaded link (:func:`carrying`) has mass :math:`m = m_l + m_p`, centre
    :math:`c = (m_l c_l + m_p c_p)/m` and, by the parallel-axis theorem,
    :math:`I = \sum_i I_i + m_i(|d_i|^2 1 - d_i d_i^T)`, :math:`d_i = c_i - c`.
    """

    mass: float = 0.0
    com: Any = None
    inertia: Any = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        m = self.mass
        if isinstance(m, bool) or not isinstance(m, int | float) or not np.isfinite(m) or m < 0:
            raise ValueError(f"payload mass = {show(m)}: must be a finite number >= 0 (kg)")
        object.__setattr__(self, "mass", float(m))
        if self.com is not None:
            object.__setattr__(self, "com", _vector("payload com", self.com, 3))
        inertia = np.array(self.inertia, dtype=float) if np.ndim(self.inertia) else None
        if inertia is None or inertia.shape not in ((3,), (3, 3)):
            raise ValueError(f"payload inertia = {show(self.inertia)}: must be 3 numbers or 3x3")
        if inertia.shape == (3,):
            inertia = np.diag(inertia)
        if not np.all(np.isfinite(inertia)) or np.any(np.linalg.eigvalsh(0.5 * (inertia + inertia.T)) < 0):
            raise ValueError(
                f"payload inertia = {show(self.inertia)}: must be finite, symmetric, >= 0"
            )
        object.__setattr__(self, "inertia", inertia)


def carrying(arm: Arm, payload: Payload | None) -> Arm:
    """A copy of ``arm`` whose last link carries ``payload`` (see :class:`Payload`); ``arm`` if None."""
    if payload is None or (payload.mass == 0 and not np.any(payload.inertia)):
        return arm
    m_l, c_l, I_l = arm.masses[-1], arm.coms[-1], arm.inertias[-1]
    m_p = payload.mass
    c_p = arm.tool_p if payload.com is None else payload.com
    m = m_l + m_p
    c = (m_l * c_l + m_p * c_p) / m if m > 0 else c_l
    inertia = I_l + payload.inertia
    for mi, ci in ((m_l, c_l), (m_p, c_p)):
        d = ci - c
        inertia = inertia + mi * (d @ d * np.eye(3) - np.outer(d, d))
    out = copy.copy(arm)
    masses, coms, inertias = arm.masses.copy(), arm.coms.copy(), arm.inertias.copy()
    masses[-1], coms[-1], inertias[-1] = m, c, inertia
    for name, value in (("masses", masses), ("coms", coms), ("inertias", inertias)):
        object.__setattr__(out, name, value)
    out._freeze()
    return out
