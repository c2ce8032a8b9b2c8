r"""Torque-level MPPI: sampled wheel-torque sequences rolled out on the dynamic platform.

Inputs
    ``q`` and ``V`` (measured pose of the tracked point and velocity) and the time ``t``; the
    reference over the horizon and the obstacles come from the planner :class:`MPPI` the law
    holds (``kinematic``).
Outputs
    ``tau = (tau_R, tau_L)`` (N m), held between cycles; ``V_c`` is the measured ``V`` (there
    is no velocity command: the law acts on the torques).
Parameters
    See :class:`MPPITorque`.
Memory
    As :class:`MPPI`'s (the warm-start torque sequence, the torque being applied, the next
    cycle's index), in the same rows (:func:`~nonholo.controllers.mppi.held_cycle`,
    :func:`~nonholo.controllers.mppi.cycle_due`).

One cycle, at every multiple of ``model_dt``, is MPPI's (``controllers/mppi.py``, steps 1-5:
the same warm start, counter-based noise, cost terms, softmin update and memory, the same
code), with torques as the controls and the platform's reduced dynamics as the model:

1. shift the previous torque sequence ``u`` (H x 2);
2. draw K x H Gaussian perturbations of the two wheel torques, standard deviations
   ``torque_std``, from the planner's seeded stream;
3. roll every sample out from the measured ``(q, V)`` on the reduced dynamics of ``model``,
   Eq. (8)-(9), :math:`\bar M\dot V + \bar C(V) V + \bar F(V) = \bar B\tau`
   (:meth:`Platform.forward_dynamics`), by semi-implicit Euler at ``model_dt``:

   .. math::
       V_{h+1} = V_h + \Delta t\,\bar M^{-1}(\bar B\tau_h - \bar C V_h - \bar F(V_h)),\qquad
       q_{h+1} = q_h + \Delta t\,S(q_h) V_{h+1}\ \text{(Eq. (6))},

   each sampled torque clipped first to the actuator's envelope at the sample's wheel
   speeds :math:`\dot\varphi = \bar B^T V_h` (saturation at ``torque_limit`` and the
   DC-motor torque-speed line through ``speed_limit``: :class:`~nonholo.models.Actuator`);
   the perturbation kept is the clipped one;
4. cost of a sample: MPPI's step cost (tracking, heading, twirl :math:`w_w w_h^2`,
   smoothness :math:`w_s|\tau_h - \tau_{h-1}|^2`, control cost
   :math:`\gamma\bar u_h^\top\Sigma^{-1}\varepsilon_h`, obstacles) plus the torque effort
   :math:`w_\tau|\tau_h|^2` and the speed box as a penalty,
   :math:`w_v[(v - v_\max)_+^2 + (v_\min - v)_+^2 + (|w| - w_\max)_+^2]`;
5. softmin weights and the update of the torque sequence; the torque applied until the next
   cycle is :math:`\bar u_0` clipped to the envelope at the measured wheel speeds.

The planner's ``noise_std``, ``a_max`` and ``alpha_max`` do not apply (the noise is
``torque_std``; the limits are the actuator's, on the torques themselves). The envelope is
the controller's knowledge of its motors: give it the plant's ``[actuator]`` values.

References
----------
.. [1] G. Williams, P. Drews, B. Goldfain, J. M. Rehg and E. A. Theodorou, "Information-theoretic
   model predictive control: theory and applications to autonomous driving", IEEE Trans.
   Robotics 34(6), 2018 (MPPI on a dynamics model with sampled actuator inputs).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from nonholo._validation import show
from nonholo.controllers.base import TorqueController, TorqueOutput, check_parts
from nonholo.controllers.mppi import (
    _IDX,
    MPPI,
    NP,
    _check,
    _reference_at,
    add_obstacle_costs,
    cost_weights,
    cycle_due,
    cycle_noise,
    cycle_noise_numpy,
    held_cycle,
    load_warm_start,
    obstacle_cost_numpy,
    packed_row,
    reference_point,
    softmin_update,
    softmin_update_numpy,
    start_samples,
    step_cost,
    step_cost_numpy,
    store_cycle,
)
from nonholo.kernels.builder import Builder
from nonholo.kernels.jit import kernel
from nonholo.kernels.mathlib import sincos
from nonholo.models.actuator import Actuator
from nonholo.models.params import PlatformParams
from nonholo.models.platform import Platform
from nonholo.references.base import RefSample

__all__ = ["MPPITorque", "mppi_torque_cycle_numpy"]

#: The rows after MPPI's PARAMS in :meth:`MPPITorque.parameters`.
EXTRA = ("effort_weight", "speed_weight", "torque_limit", "speed_limit")
NPT = NP + len(EXTRA)
_E_EFFORT, _E_SPEED, _E_TS, _E_W0 = range(NP, NPT)
#: The first 16 rows of Platform.pack's layout (models/platform.py ``_P_*``): the coefficients
#: the rollout reads (its Coulomb term still takes libm's tanh and two quotients).
_C_D, _C_INV_RHO, _C_R_RHO, _C_INV_M11, _C_INV_M22, _C_KF, _C_KR2, _C_MD = range(8)
_C_COULOMB, _C_WIDTH, _C_RHO, _C_R = 12, 13, 14, 15
N_COEF = 16


@dataclass(frozen=True, eq=False)
class MPPITorque(TorqueController):
    """MPPI on wheel torques with rollouts of the dynamic platform (module docstring).

    Parameters
    ----------
    kinematic : MPPI
        The planner: reference, samples, horizon, ``model_dt``, temperature, gamma, seed,
        cost weights (its ``smooth_weight`` then weighs the torque change, in 1/(N m)^2), speed
        box (a penalty here) and obstacles.
    model : Platform
        The controller's model of the plant (its nominal parameters).
    torque_std : tuple of 2 floats
        Standard deviations of the right and left torque perturbations (N m) [1.0, 1.0].
    effort_weight : float
        ``w_tau`` (1/(N m)^2) of the torque effort ``|tau|^2`` [0.0].
    speed_weight : float
        ``w_v`` of the speed-box penalty (s^2/m^2, s^2/rad^2) [10.0].
    torque_limit, speed_limit : float or ndarray
        The actuator envelope the samples are clipped to (N m, rad/s), as
        :class:`~nonholo.models.Actuator`'s fields [inf: none].

    Examples
    --------
    >>> import numpy as np, nonholo as nh
    >>> from nonholo.references import Line
    >>> plan = MPPI(Line(speed=0.3), samples=64, horizon=10)
    >>> law = MPPITorque(plan, nh.Platform(nh.PlatformParams()), torque_limit=2.0)
    >>> law.output(0.0, np.zeros(3), np.zeros(2), np.zeros(0), None).tau.shape
    (2,)
    """

    kinematic: MPPI
    model: Platform
    torque_std: tuple[float, float] = (1.0, 1.0)
    effort_weight: float = 0.0
    speed_weight: float = 10.0
    torque_limit: float | np.ndarray = np.inf
    speed_limit: float | np.ndarray = np.inf

    def __post_init__(self) -> None:
        check_parts(self.kinematic, self.model)
        if not isinstance(self.kinematic, MPPI):
            raise ValueError(
                f"kinematic = {type(self.kinematic).__name__}: the torque-level MPPI plans with an "
                "MPPI (its reference, horizon, costs and obstacles): use kinematic = 'mppi'"
            )
        std = np.asarray(self.torque_std, dtype=float)
        if std.shape != (2,) or not np.all(np.isfinite(std) & (std > 0)):
            raise ValueError(f"torque_std = {show(self.torque_std)}: must be two numbers > 0 (N m)")
        object.__setattr__(self, "torque_std", (float(std[0]), float(std[1])))
        for name in ("effort_weight", "speed_weight"):
            _check(name, getattr(self, name), lambda x: math.isfinite(x) and x >= 0, "must be >= 0")
        act = Actuator(self.torque_limit, self.speed_limit)  # its checks and messages
        object.__setattr__(self, "torque_limit", act.torque_limit)
        object.__setattr__(self, "speed_limit", act.speed_limit)
        object.__setattr__(self, "_memory", {})
        self._check_step()

    def _check_step(self) -> None:
        r"""Refuse a ``model_dt`` at which the Euler rollout of the viscous friction diverges.

        Explicit Euler of :math:`\dot v = -k v` is stable for :math:`k\Delta t < 2`; the
        friction rates are ``(2 f / rho^2) / m11`` and ``(2 f R^2 / rho^2) / m22`` (Eq. (8)).
        """
        p, dt = self.model.params, self.kinematic.model_dt
        m11, m22 = self.model._reduced_inertia()
        kf = 2.0 * np.asarray(p.friction) / np.asarray(p.wheel_radius) ** 2
        rate = np.maximum(kf / m11, kf * np.asarray(p.half_track) ** 2 / m22) * dt
        if np.any(rate >= 2.0):
            worst = float(np.max(rate))
            raise ValueError(
                f"model_dt = {show(dt)}: the Euler rollout of the model's viscous friction "
                f"diverges (friction rate x model_dt = {show(worst)}, must be < 2): lower model_dt "
                "or check friction / wheel_radius"
            )

    @property
    def actuator(self) -> Actuator:
        """The envelope the samples and the applied torque are clipped to."""
        return Actuator(self.torque_limit, self.speed_limit)

    # ------------------------------------------------------------------ numpy form
    def parameters(self, n: int) -> np.ndarray:
        """The packed parameters of n robots, (n, NP + 4): MPPI's rows, then :data:`EXTRA`.

        ``sv, sw`` are the torque standard deviations; the acceleration diamond is off.
        """
        prm = self.kinematic.parameters(n, self.model.com_offset).copy()
        prm[:, _IDX["sv"]], prm[:, _IDX["sw"]] = self.torque_std
        prm[:, _IDX["a_max"]] = prm[:, _IDX["alpha_max"]] = np.inf
        extra = (self.effort_weight, self.speed_weight, self.torque_limit, self.speed_limit)
        cols = [np.broadcast_to(np.asarray(x, float), (n,)) for x in extra]
        return np.column_stack([prm, *cols])

    def output(
        self, t: float, q: np.ndarray, V: np.ndarray, z: np.ndarray, ref: RefSample | None
    ) -> TorqueOutput:
        """The held torques, after a cycle when ``t`` reached the next multiple of ``model_dt``.

        ``ref`` is not read (the planner's reference is). Shapes (..., 2).
        """
        V = np.asarray(V, dtype=float)
        qf = np.asarray(q, dtype=float).reshape(-1, 3)
        Vf = V.reshape(-1, 2)
        n = qf.shape[0]
        mem = self._memory
        if mem.get("robots_n") != n:  # one robot's model and actuator, per robot
            mem.update(robots_n=n, robots=[_robot(self, i, n) for i in range(n)])
        prm = self.parameters(n)
        tab, obs = self.kinematic.reference_table, self.kinematic.obstacles

        def cycle(i: int, c: int, u: np.ndarray, cmd: np.ndarray) -> tuple[Any, Any]:
            model, act = mem["robots"][i]
            return mppi_torque_cycle_numpy(qf[i], Vf[i], t, c, u, cmd, tab, obs, prm[i], model, act)

        tau = held_cycle(mem, t, n, self.kinematic.horizon, self.kinematic.model_dt, cycle)
        return TorqueOutput(tau.reshape(V.shape).copy(), V.copy(), np.zeros((*V.shape[:-1], 0)))

    # ------------------------------------------------------------------ compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> MPPITorque:
        """A small torque-level MPPI on a random model and actuator, for the form tests."""
        plan = MPPI.example(rng, n)
        params = PlatformParams(
            mass=rng.uniform(5, 15, n), inertia=rng.uniform(3, 8, n),
            com_offset=rng.uniform(0, 0.3, n), wheel_radius=rng.uniform(0.15, 0.5, n),
            half_track=rng.uniform(0.2, 0.6, n), friction=rng.uniform(0, 0.05, n),
            coulomb=rng.uniform(0, 0.5, n), coulomb_width=rng.uniform(0.05, 1, n),
        )  # fmt: skip
        model = Platform(params, str(rng.choice(["physical", "paper"])))
        limit = rng.uniform(2.0, 8.0, n)
        speed = np.where(rng.random(n) < 0.3, np.inf, rng.uniform(1.0, 6.0, n))
        return cls(
            plan, model, torque_std=(float(rng.uniform(0.5, 2)), float(rng.uniform(0.5, 2))),
            effort_weight=0.01, speed_weight=5.0, torque_limit=limit, speed_limit=speed,
        )  # fmt: skip

    def compile_output(self, b: Builder) -> Callable[[str, int, int, int], None]:
        """Compiled twin of :meth:`output`: ``emit(t, x, ref, out)`` writes ``tau, V_c``."""
        p = b.params(*self.parameters(b.n).T)
        coef = self.model.pack(b)
        mem = b.scratch(3 + 2 * self.kinematic.horizon)
        tab = b.array(self.kinematic.reference_table)
        obs = b.array(self.kinematic.obstacles.reshape(-1, 3))

        def emit(t: str, x: int, ref: int, out: int) -> None:
            b.call(_output, x, p, coef, mem, out, t, tab, obs)

        return emit


def _robot(law: MPPITorque, i: int, n: int) -> tuple[Platform, Actuator]:
    """Robot i's model and actuator (scalar parameters), for the numpy form's rollout."""
    p = law.model.params
    one = {f.name: float(np.broadcast_to(getattr(p, f.name), (n,))[i]) for f in fields(p)}
    model = Platform(PlatformParams(**one), law.model.model)
    tl = float(np.broadcast_to(law.torque_limit, (n,))[i])
    return model, Actuator(tl, float(np.broadcast_to(law.speed_limit, (n,))[i]))


def mppi_torque_cycle_numpy(
    q: np.ndarray,
    V: np.ndarray,
    t: float,
    cycle: int,
    u: np.ndarray,
    cmd: np.ndarray,
    ref_tab: np.ndarray,
    obstacles: np.ndarray,
    prm: np.ndarray,
    model: Platform,
    actuator: Actuator,
) -> tuple[np.ndarray, np.ndarray]:
    """One torque-level cycle of one robot (module docstring): ``(new u, torque applied)``.

    ``u`` (H, 2) is the shifted torque sequence, ``cmd`` the torque being applied, ``prm`` the
    row of :meth:`MPPITorque.parameters`, ``model`` and ``actuator`` the robot's own (scalar
    parameters). The readable reference of the compiled cycle.
    """
    g = {k: prm[i] for k, i in _IDX.items()}
    K, H, dt = int(g["samples"]), int(g["horizon"]), g["model_dt"]
    s1, s2, d = g["sv"], g["sw"], g["com_offset"]
    w_tau, w_v = prm[_E_EFFORT], prm[_E_SPEED]
    ev, ew = cycle_noise_numpy(int(g["seed"]), cycle, K, H)
    X, Y, TH = np.full(K, q[0]), np.full(K, q[1]), np.full(K, q[2])
    Vs = np.tile(np.asarray(V, dtype=float), (K, 1))
    P1, P2 = np.full(K, cmd[0]), np.full(K, cmd[1])
    J = np.zeros(K)
    s0 = t / dt
    for h in range(H):
        ref = _reference_at(ref_tab, s0 + h + 1, d)
        u1, u2 = u[h]
        tau = actuator(np.column_stack([u1 + s1 * ev[h], u2 + s2 * ew[h]]), model.wheel_speeds(Vs))
        a, b = (tau[:, 0] - u1) / s1, (tau[:, 1] - u2) / s2
        ev[h], ew[h] = a, b
        Vs = Vs + dt * model.forward_dynamics(None, Vs, tau)  # Eq. (9), semi-implicit Euler
        v, w = Vs[:, 0], Vs[:, 1]
        c, sn = np.cos(TH), np.sin(TH)
        X = X + (v * c - d * w * sn) * dt  # Eq. (6) with the new V
        Y = Y + (v * sn + d * w * c) * dt
        TH = TH + w * dt
        t1, t2 = tau[:, 0], tau[:, 1]
        J = J + step_cost_numpy(g, X, Y, TH, w, ref, (t1, t2), (P1, P2), (u1, u2), (a, b))
        J = J + obstacle_cost_numpy(g, X, Y, obstacles)
        over_v = np.maximum(v - g["v_max"], 0.0) ** 2 + np.maximum(g["v_min"] - v, 0.0) ** 2
        J = J + (
            w_tau * (t1 * t1 + t2 * t2)
            + w_v * (over_v + np.maximum(np.abs(w) - g["w_max"], 0.0) ** 2)
        )
        P1, P2 = t1, t2
    u, _ = softmin_update_numpy(u, J, ev, ew, g)
    applied = actuator(u[0], model.wheel_speeds(np.asarray(V, dtype=float)))
    return u, applied


# ---------------------------------------------------------------------- compiled form
@kernel
def _clip(x, lo, hi):
    return min(max(x, lo), hi)


@kernel
def envelope(tau, phi, ts, w0):
    """:meth:`Actuator.__call__` of one wheel: ``tau`` clipped to the envelope at ``phi``."""
    ratio = phi / w0  # 0 where w0 is inf: the full stall torque
    hi = ts * _clip(1.0 - ratio, 0.0, 1.0)
    lo = -ts * _clip(1.0 + ratio, 0.0, 1.0)
    return _clip(tau, lo, hi)


@kernel
def model_coefficients(cf):
    """The rollout's model coefficients from ``Platform.pack``'s rows, as scalars.

    Taken out of the array before the sample loop, as :func:`~nonholo.controllers.mppi.
    cost_weights` (read inside it, they would be reloaded every sample).
    """
    return (
        cf[_C_INV_RHO], cf[_C_R_RHO], cf[_C_INV_M11], cf[_C_INV_M22], cf[_C_KF], cf[_C_KR2],
        cf[_C_MD], cf[_C_COULOMB], cf[_C_WIDTH], cf[_C_RHO], cf[_C_R],
    )  # fmt: skip


@kernel
def reduced_rate(v, w, t1, t2, co):
    """``Platform.forward_dynamics``, Eq. (8)-(9), of one sample; ``co`` from
    :func:`model_coefficients`."""
    ir, rr, im11, im22, kf, kr2, md, cc, wc, rho, R = co
    b1 = kf * v
    b2 = kr2 * w
    if cc > 0.0:  # Platform._friction_terms
        c1 = cc * math.tanh(((v + R * w) / rho) / wc)
        c2 = cc * math.tanh(((v - R * w) / rho) / wc)
        b1 = b1 + (c1 + c2) / rho
        b2 = b2 + R * (c1 - c2) / rho
    b1 = b1 - md * w * w
    b2 = b2 + md * v * w
    u1 = (t1 + t2) * ir  # Bbar tau, Eq. (8)
    u2 = (t1 - t2) * rr
    return (u1 - b1) * im11, (u2 - b2) * im22


@kernel(inline="never")
def mppi_torque_cycle(q, V, t, cycle, u, cmd, ref_tab, obs, prm, cf):
    """The compiled twin of :func:`mppi_torque_cycle_numpy`: updates ``u`` and ``cmd`` (2,).

    Sample-major loops as :func:`~nonholo.controllers.mppi.mppi_cycle`; ``cf`` the model's
    ``Platform.pack`` coefficients.
    """
    K, H, dt = int(prm[0]), int(prm[1]), prm[2]
    s1, s2 = prm[4], prm[5]
    v_min, v_max, w_max = prm[6], prm[7], prm[8]
    d = prm[21]
    w_tau, w_v, ts, w0 = prm[_E_EFFORT], prm[_E_SPEED], prm[_E_TS], prm[_E_W0]
    co = model_coefficients(cf)
    ir, rr = co[0], co[1]
    ev, ew = cycle_noise(prm[20], cycle, K, H)
    X, Y, TH, C, S, P1, P2, J = start_samples(q, cmd, K)
    Vs = np.full(K, V[0])
    Ws = np.full(K, V[1])
    i1, i2 = 1.0 / s1, 1.0 / s2
    wt = cost_weights(prm)
    s0 = t / dt
    for h in range(H):
        rx, ry, crt, srt = reference_point(ref_tab, s0 + h + 1, d)
        u1, u2 = u[h, 0], u[h, 1]
        a = ev[h * K : (h + 1) * K]
        b = ew[h * K : (h + 1) * K]
        for k in range(K):
            v, w = Vs[k], Ws[k]
            t1 = envelope(u1 + s1 * a[k], v * ir + w * rr, ts, w0)
            t2 = envelope(u2 + s2 * b[k], v * ir - w * rr, ts, w0)
            ak = (t1 - u1) * i1
            bk = (t2 - u2) * i2
            a[k] = ak
            b[k] = bk
            vd, wd = reduced_rate(v, w, t1, t2, co)
            v = v + dt * vd  # Eq. (9), semi-implicit Euler
            w = w + dt * wd
            c, sn = C[k], S[k]
            x = X[k] + (v * c - d * w * sn) * dt  # Eq. (6) with the new V
            y = Y[k] + (v * sn + d * w * c) * dt
            th = TH[k] + w * dt
            c, sn = sincos(th)
            X[k], Y[k], TH[k], C[k], S[k], Vs[k], Ws[k] = x, y, th, c, sn, v, w
            Jh = step_cost(
                wt, x, y, c, sn, w, rx, ry, crt, srt, t1, t2, P1[k], P2[k], u1, u2, ak, bk
            )
            ov = max(v - v_max, 0.0) ** 2 + max(v_min - v, 0.0) ** 2
            Jh = Jh + (w_tau * (t1 * t1 + t2 * t2) + w_v * (ov + max(abs(w) - w_max, 0.0) ** 2))
            J[k] = J[k] + Jh
            P1[k], P2[k] = t1, t2
        add_obstacle_costs(J, X, Y, obs, prm)
    softmin_update(u, J, ev, ew, prm)
    cmd[0] = envelope(u[0, 0], V[0] * ir + V[1] * rr, ts, w0)
    cmd[1] = envelope(u[0, 1], V[0] * ir - V[1] * rr, ts, w0)


@kernel
def _output(W, j, x, p, coef, mem, out, t, tab, obs):
    """``output`` of robot j: a cycle when ``t`` reached the next one, then the held torques.

    Memory rows as ``mppi._command``'s; ``V_c`` is the measured ``V``.
    """
    H = int(W[p + 1, j])
    c = int(np.floor(t / W[p + 2, j] + 1e-9))
    if cycle_due(W, j, mem, H, c):
        u, cmd = load_warm_start(W, j, mem, H, c)
        qq = np.empty(3)
        for a in range(3):
            qq[a] = W[x + a, j]
        VV = np.empty(2)
        VV[0], VV[1] = W[x + 3, j], W[x + 4, j]
        prm = packed_row(W, j, p, NPT)
        mppi_torque_cycle(qq, VV, t, c, u, cmd, tab, obs, prm, packed_row(W, j, coef, N_COEF))
        store_cycle(W, j, mem, u, cmd, c)
    W[out, j] = W[mem + 1, j]
    W[out + 1, j] = W[mem + 2, j]
    W[out + 2, j] = W[x + 3, j]
    W[out + 3, j] = W[x + 4, j]
