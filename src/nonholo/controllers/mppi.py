r"""Model predictive path integral (MPPI) control on the unicycle (Williams et al. 2017).

Inputs
    ``q`` (measured pose of the tracked point) and the time ``t``; the reference over the
    horizon comes from the ``reference`` the law holds (as pure pursuit's goal does).
Outputs
    ``V_c = (v_c, w_c)``, held between cycles (its time derivative is zero).
Parameters
    See :class:`MPPI`; defaults are nav2's (``nav2_mppi_controller``) where nav2 has one.
Memory
    The warm-start sequence ``u`` (H x 2), the command being executed and the next cycle's
    index: per robot, in the numpy form on the controller (reset when time goes back, i.e. a new
    run), in the compiled form in rows of the loop's table reserved by ``Builder.scratch``
    (zero at the start of every run).

One cycle, at every multiple of ``model_dt`` (the controller must be held, ``control_period``
a whole divisor of ``model_dt``, or its commands are stale by up to a period):

1. shift the previous optimal sequence by the cycles elapsed (warm start; the last entry is
   repeated);
2. draw ``K x H`` Gaussian perturbations :math:`\varepsilon` of ``(v, w)`` with standard
   deviations ``noise_std`` from a counter-based stream (splitmix64 of the seed, the cycle
   index and the element's index; Box-Muller), so a run replays bit for bit whatever the
   thread count, and a robot's run does not depend on its place in a batch (robots that share
   a seed share their noise: common random numbers; give per-robot seeds for independent
   streams);
3. roll every sample out on the unicycle of the tracked point (Euler at ``model_dt``,
   :math:`\dot x = v\cos\theta - d w\sin\theta`, :math:`\dot y = v\sin\theta + d w\cos\theta`,
   :math:`\dot\theta = w`, Eq. (6)), its controls clamped to the speed box
   ``[v_min, v_max] x [-w_max, w_max]`` and to the acceleration diamond
   :math:`|\Delta v|/(a_\max \Delta t) + |\Delta w|/(\alpha_\max \Delta t) \le 1`, which is
   the platform's per-wheel torque limit :math:`|\tau_{R,L}| \le \tau_\max` with
   :math:`a_\max = 2\tau_\max/(\rho m)`, :math:`\alpha_\max = 2 b\tau_\max/(\rho I)`
   (Eq. (9) without the velocity terms; :meth:`MPPI.torque_limits`); the perturbation kept is
   the clamped one;
4. cost of a sample: for every step ``h``,

   .. math::
       J = \sum_h w_p |p_h - p_r(t_h)|^2 + w_\theta (1 - \cos(\theta_h - \theta_r(t_h)))
           + w_w w_h^2 + w_s |u_h - u_{h-1}|^2
           + \gamma\, \bar u_h^\top \Sigma^{-1} \varepsilon_h + \sum_o c_o(p_h)

   with :math:`c_o = c_\mathrm{coll}` inside obstacle o's circle grown by ``obstacle_margin``,
   ``obstacle_weight`` times the depth inside the next ``obstacle_influence`` metres, else 0;
5. softmin weights :math:`w_k = e^{-(J_k - \min J)/\lambda} / \sum e^{\dots}`
   (:func:`softmin_weights`) and the update :math:`\bar u_h \mathrel{+}= \sum_k w_k
   \varepsilon_{k,h}`; the command is :math:`\bar u_0`.

nav2's MPPI (``nav2_mppi_controller``) is the same algorithm with more critics; its defaults
that carry over: ``batch_size`` 1000 (``samples``), ``time_steps`` 56 (``horizon``),
``model_dt`` 0.05 s, ``temperature`` 0.3, ``gamma`` 0.015, ``iteration_count`` 1 (one update a
cycle here), ``vx_std`` 0.2 / ``wz_std`` 0.4 (``noise_std``), ``vx_max`` 0.5, ``vx_min``
-0.35, ``wz_max`` 1.9, ``ax_max`` 3.0 and ``az_max`` 3.5 (nav2 clamps them as a box, this
law as the torque diamond above). The tracking term stands for nav2's PathFollow/PathAlign
critics, ``w_w w^2`` for its TwirlingCritic, the obstacle term for its ObstaclesCritic
(``collision_cost`` 10000 there).

References
----------
.. [1] G. Williams, P. Drews, B. Goldfain, J. M. Rehg and E. A. Theodorou, "Information-theoretic
   model predictive control: theory and applications to autonomous driving", IEEE Trans.
   Robotics 34(6), 2018, pp. 1603-1622.
.. [2] ROS 2 Navigation, ``nav2_mppi_controller`` (README: parameters and defaults).
.. [3] G. L. Steele, D. Lea, C. H. Flood, "Fast splittable pseudorandom number generators",
   OOPSLA 2014 (splitmix64).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from nonholo._validation import show
from nonholo.controllers.base import KinematicController
from nonholo.kernels.builder import Builder
from nonholo.kernels.jit import kernel
from nonholo.kernels.mathlib import sincos
from nonholo.references.base import Reference, RefSample

__all__ = ["MPPI", "mppi_cycle_numpy", "normals_numpy", "softmin_weights"]

#: Packed parameter rows (one per robot) in this order; :meth:`MPPI.parameters` gives them.
PARAMS = (
    "samples", "horizon", "model_dt", "temperature", "sv", "sw", "v_min", "v_max", "w_max",
    "a_max", "alpha_max", "track_weight", "heading_weight", "twirl_weight", "smooth_weight",
    "gamma", "obstacle_margin", "obstacle_influence", "obstacle_weight", "collision_cost",
    "seed", "com_offset",
)  # fmt: skip
NP = len(PARAMS)
_IDX = {name: i for i, name in enumerate(PARAMS)}


@dataclass(frozen=True, eq=False)
class MPPI(KinematicController):
    """MPPI tracking of a reference with circular obstacles (module docstring).

    Parameters
    ----------
    reference : Reference
        What to track over the horizon (sampled on the ``model_dt`` grid).
    samples : int
        ``K`` sampled sequences a cycle (nav2 ``batch_size``: 1000).
    horizon : int
        ``H`` steps of ``model_dt`` (nav2 ``time_steps``: 56).
    model_dt : float
        Rollout step and cycle period (s) (nav2: 0.05).
    temperature : float
        Softmin temperature ``lambda`` > 0 (nav2: 0.3).
    gamma : float
        Weight of the control cost term ``u^T Sigma^-1 eps`` (nav2: 0.015).
    noise_std : tuple of 2 floats
        Standard deviations of the ``v`` and ``w`` perturbations (nav2: 0.2 m/s, 0.4 rad/s).
    v_min, v_max, w_max : float
        Speed box (m/s, rad/s) (nav2: -0.35, 0.5, 1.9).
    a_max, alpha_max : float
        Acceleration diamond (m/s^2, rad/s^2), ``inf`` for none (nav2 box: 3.0, 3.5);
        :meth:`torque_limits` derives them from a wheel-torque limit.
    track_weight, heading_weight, twirl_weight, smooth_weight : float
        Cost weights ``w_p`` (1/m^2), ``w_theta``, ``w_w`` (s^2/rad^2), ``w_s``.
    obstacles : array_like, shape (n, 3)
        Circular obstacles ``(x, y, radius)`` (m); empty for none.
    obstacle_margin, obstacle_influence : float
        Growth of each circle (the robot's radius) and the width of the repulsive band (m).
    obstacle_weight, collision_cost : float
        Repulsion per metre of depth in the band, and the cost of a step inside a circle.
    seed : int or ndarray
        Seed of the noise stream (with the cycle index), >= 0; an array gives one per robot.
    span : float, optional
        Time (s) the reference table covers (plus the horizon); default the reference's
        duration, or 120 s for an endless reference.

    Examples
    --------
    >>> import numpy as np
    >>> from nonholo.references import Line
    >>> law = MPPI(Line(speed=0.3), samples=64, horizon=10)
    >>> law.command(0.0, np.zeros((1, 3)), None, 0.0).shape
    (1, 2)
    """

    reference: Reference
    samples: int = 1000
    horizon: int = 56
    model_dt: float = 0.05
    temperature: float = 0.3
    gamma: float = 0.015
    noise_std: tuple[float, float] = (0.2, 0.4)
    v_min: float = -0.35
    v_max: float = 0.5
    w_max: float = 1.9
    a_max: float = 3.0
    alpha_max: float = 3.5
    track_weight: float = 5.0
    heading_weight: float = 0.0
    twirl_weight: float = 0.1
    smooth_weight: float = 0.0
    obstacles: Any = ()
    obstacle_margin: float = 0.15
    obstacle_influence: float = 0.3
    obstacle_weight: float = 2.0
    collision_cost: float = 1000.0
    seed: float | np.ndarray = 0  # whole numbers; per robot like the gains (simulate's batch)
    span: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.reference, Reference):
            raise ValueError(
                f"reference = {show(self.reference)}: must be a nonholo.references.Reference"
            )
        for name in ("samples", "horizon"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 2:
                raise ValueError(f"{name} = {show(value)}: must be a whole number >= 2")
        for name in ("model_dt", "temperature", "a_max", "alpha_max", "obstacle_influence"):
            _check(name, getattr(self, name), lambda x: x > 0, "must be > 0")
        for name in ("gamma", "track_weight", "heading_weight", "twirl_weight",
                     "smooth_weight", "obstacle_margin", "obstacle_weight", "collision_cost"):  # fmt: skip
            _check(name, getattr(self, name), lambda x: math.isfinite(x) and x >= 0, "must be >= 0")
        std = np.asarray(self.noise_std, dtype=float)
        if std.shape != (2,) or not np.all(np.isfinite(std) & (std > 0)):
            raise ValueError(f"noise_std = {show(self.noise_std)}: must be two numbers > 0")
        object.__setattr__(self, "noise_std", (float(std[0]), float(std[1])))
        _check("w_max", self.w_max, lambda x: math.isfinite(x) and x > 0, "must be > 0")
        _check("v_max", self.v_max, math.isfinite, "must be finite")
        _check("v_min", self.v_min, lambda x: math.isfinite(x) and x < self.v_max,
               f"must be < v_max = {self.v_max!r}")  # fmt: skip
        object.__setattr__(self, "obstacles", check_obstacles("obstacles", self.obstacles))
        seed = np.asarray(self.seed)
        if (
            isinstance(self.seed, bool)
            or seed.ndim > 1
            or seed.size == 0
            or not np.issubdtype(seed.dtype, np.integer)
            or np.any(seed < 0)
            or np.any(seed >= 2**53)  # packed as a float row
        ):
            raise ValueError(
                f"seed = {show(self.seed)}: must be a whole number >= 0 (< 2**53), or a 1-D array "
                "of them (one per robot)"
            )
        if self.span is not None:
            _check("span", self.span, lambda x: math.isfinite(x) and x > 0, "must be > 0 (s)")
        object.__setattr__(self, "_memory", {})

    # ------------------------------------------------------------------ the reference
    @cached_property
    def reference_table(self) -> np.ndarray:
        """The reference cart's axle midpoint ``(x, y, theta)`` at ``j model_dt``, (n_t, 3).

        It covers ``span`` plus the horizon, clipped to a finite reference's duration.
        """
        duration = self.reference.duration
        span = (
            self.span if self.span is not None else (duration if np.isfinite(duration) else 120.0)
        )
        n_t = math.ceil(span / self.model_dt) + self.horizon + 2
        t = np.minimum(np.arange(n_t) * self.model_dt, duration)
        return np.ascontiguousarray(self.reference.sample(t, 0.0).q_r, dtype=float)

    # ------------------------------------------------------------------ numpy form
    def parameters(self, n: int, com_offset: float | np.ndarray) -> np.ndarray:
        """The packed parameters of n robots, (n, len(PARAMS))."""
        values = {
            "samples": self.samples, "horizon": self.horizon, "model_dt": self.model_dt,
            "temperature": self.temperature, "sv": self.noise_std[0], "sw": self.noise_std[1],
            "v_min": self.v_min, "v_max": self.v_max, "w_max": self.w_max, "a_max": self.a_max,
            "alpha_max": self.alpha_max, "track_weight": self.track_weight,
            "heading_weight": self.heading_weight, "twirl_weight": self.twirl_weight,
            "smooth_weight": self.smooth_weight, "gamma": self.gamma,
            "obstacle_margin": self.obstacle_margin,
            "obstacle_influence": self.obstacle_influence,
            "obstacle_weight": self.obstacle_weight, "collision_cost": self.collision_cost,
            "seed": self.seed, "com_offset": com_offset,
        }  # fmt: skip
        return np.column_stack(
            [np.broadcast_to(np.asarray(values[k], float), (n,)) for k in PARAMS]
        )

    def command(
        self, t: float, q: np.ndarray, ref: RefSample | None, com_offset: float | np.ndarray
    ) -> np.ndarray:
        """The held command, after a cycle when ``t`` reached the next multiple of ``model_dt``.

        ``ref`` is not read (the horizon's reference comes from :attr:`reference`). Shape
        (..., 2).
        """
        q = np.asarray(q, dtype=float)
        flat = q.reshape(-1, 3)
        prm: list[np.ndarray] = []

        def cycle(i: int, c: int, u: np.ndarray, cmd: np.ndarray) -> tuple[Any, Any]:
            if not prm:
                prm.append(self.parameters(flat.shape[0], com_offset))
            tab, obs = self.reference_table, self.obstacles
            return mppi_cycle_numpy(flat[i], t, c, u, cmd, tab, obs, prm[0][i])

        cmd = held_cycle(self._memory, t, flat.shape[0], self.horizon, self.model_dt, cycle)
        return cmd.reshape(*q.shape[:-1], 2).copy()

    def command_rate(
        self,
        t: float,
        q: np.ndarray,
        V: np.ndarray,
        ref: RefSample | None,
        com_offset: float | np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(V_c, 0)``: the command is piecewise constant (held between cycles)."""
        V_c = self.command(t, q, ref, com_offset)
        return V_c, np.zeros_like(V_c)

    @staticmethod
    def torque_limits(
        torque_limit: float, mass: float, inertia: float, wheel_radius: float, half_track: float
    ) -> tuple[float, float]:
        """``(a_max, alpha_max)`` whose diamond is the per-wheel torque limit (module docstring).

        From Eq. (9) without its velocity terms: ``tau_R + tau_L = rho m a`` and
        ``tau_R - tau_L = rho I alpha / b``, so ``|tau_R|, |tau_L| <= tau_max`` is
        ``|a|/a_max + |alpha|/alpha_max <= 1``.
        """
        return (
            2.0 * torque_limit / (wheel_radius * mass),
            2.0 * half_track * torque_limit / (wheel_radius * inertia),
        )

    # ------------------------------------------------------------------ compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> MPPI:
        """A small MPPI on a circle with two obstacles, for the form tests."""
        from nonholo.references.circle import Circle

        return cls(
            Circle(v=0.4, omega=0.3), samples=int(rng.integers(20, 40)),
            horizon=int(rng.integers(5, 12)), obstacles=[[0.5, 0.5, 0.3], [-1.0, 0.2, 0.4]],
            seed=int(rng.integers(0, 1000)), span=5.0,
        )  # fmt: skip

    def compile_command(
        self, b: Builder, com_offset: float | np.ndarray
    ) -> Callable[[str, Any, Any, Any], None]:
        """Compiled twin of :meth:`command`: ``emit(t, q, ref, out)`` writes ``V_c`` (2 rows)."""
        p = b.params(*self.parameters(b.n, com_offset).T)
        mem = b.scratch(3 + 2 * self.horizon)
        tab = b.array(self.reference_table)
        obs = b.array(self.obstacles.reshape(-1, 3))

        def emit(t: str, q: Any, ref: Any, out: Any) -> None:
            b.call(_command, q, p, mem, out, t, tab, obs)

        return emit

    def compile_command_rate(
        self, b: Builder, com_offset: float | np.ndarray
    ) -> Callable[[str, Any, Any, Any, Any], None]:
        """Compiled twin of :meth:`command_rate`: writes ``(v_c, w_c, 0, 0)`` (4 rows)."""
        emit_command = self.compile_command(b, com_offset)

        def emit(t: str, q: Any, V: Any, ref: Any, out: Any) -> None:
            emit_command(t, q, ref, out)
            b.call(_zero2, out + 2)

        return emit


def _check(name: str, value: Any, rule: Callable[[float], bool], text: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{name} = {show(value)}: must be a number")
    if math.isnan(float(value)) or not rule(float(value)):
        raise ValueError(f"{name} = {show(value)}: {text}")


def check_obstacles(name: str, value: Any) -> np.ndarray:
    """Circular obstacles as an (n, 3) array of ``(x, y, radius)``; n may be 0.

    Raises
    ------
    ValueError
        Naming ``name``, the offending obstacle and the rule (finite centre, radius > 0).
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {show(value)}: must be a list of (x, y, radius)") from None
    if arr.size == 0:
        return np.zeros((0, 3))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} = {show(value)}: must be a list of (x, y, radius)")
    for i, (x, y, r) in enumerate(arr):
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"{name}[{i}] centre = {show([x, y])}: must be finite (m)")
        if not (math.isfinite(r) and r > 0):
            raise ValueError(f"{name}[{i}] radius = {show(r)}: must be > 0 (m)")
    return np.ascontiguousarray(arr)


def _cycle_index(t: float, model_dt: float) -> int:
    """The cycle a (held) controller sample at ``t`` belongs to (rounding-proof floor)."""
    return math.floor(t / model_dt + 1e-9)


def held_cycle(
    mem: dict[str, Any],
    t: float,
    n: int,
    horizon: int,
    model_dt: float,
    cycle: Callable[[int, int, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
) -> np.ndarray:
    """The held law's memory in the numpy form: runs ``cycle`` per robot when one is due.

    ``mem`` holds, per run of n robots, the sequences ``u`` (n, H, 2), the commands (n, 2)
    and the next cycle's index; it is reset when time goes back (a new run). ``cycle(i, c,
    u, cmd)`` is robot i's cycle c from its shifted warm start; returns the commands (n, 2).
    """
    c = _cycle_index(t, model_dt)
    if mem.get("n") != n or c < mem["next"] - 1:  # a new run
        mem.update(n=n, next=0, u=np.zeros((n, horizon, 2)), cmd=np.zeros((n, 2)))
    if c >= mem["next"]:
        shift = c - mem["next"] + 1 if mem["next"] > 0 else 0
        for i in range(n):
            u = _shifted(mem["u"][i], shift)
            mem["u"][i], mem["cmd"][i] = cycle(i, c, u, mem["cmd"][i])
        mem["next"] = c + 1
    return mem["cmd"]


def _shifted(u: np.ndarray, shift: int) -> np.ndarray:
    """The warm start: ``u`` advanced by ``shift`` steps, the last entry repeated."""
    if shift <= 0:
        return u.copy()
    h = u.shape[0]
    idx = np.minimum(np.arange(h) + shift, h - 1)
    return u[idx]


# ---------------------------------------------------------------------- the noise stream
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S11, _S27, _S30, _S31 = np.uint64(11), np.uint64(27), np.uint64(30), np.uint64(31)
_ONE, _TWO = np.uint64(1), np.uint64(2)
_TO_UNIT = 2.0**-53
_W_KEY = np.uint64(0xD1B54A32D192ED03)


def _mix_numpy(z: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser of uint64 counters (wrapping arithmetic)."""
    z = z + _GOLDEN
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


def stream_key(seed: int, cycle: int) -> int:
    """The stream's key of one cycle: splitmix64 of the seed, then of it plus the cycle."""
    with np.errstate(over="ignore"):
        z = _mix_numpy(np.array([seed], dtype=np.uint64))
        z = _mix_numpy(z + np.uint64(cycle))
    return int(z[0])


def normals_numpy(key: int, n: int) -> np.ndarray:
    """n standard normals of the counter-based stream ``key`` (Box-Muller of splitmix64).

    Pair i uses the counters ``key + 2 i`` and ``key + 2 i + 1``; its two normals are entries
    i and i + n // 2 (the last entry of an odd n is 0), as ``mppi_cycle.c`` lays them out.
    """
    m = n // 2
    i = np.arange(m, dtype=np.uint64)
    with np.errstate(over="ignore"):
        c = np.uint64(key) + _TWO * i
        u1 = ((_mix_numpy(c) >> _S11).astype(float) + 0.5) * _TO_UNIT
        u2 = ((_mix_numpy(c + _ONE) >> _S11).astype(float) + 0.5) * _TO_UNIT
    r = np.sqrt(-2.0 * np.log(u1))
    p = 2.0 * np.pi * u2
    out = np.zeros(n)
    out[:m] = r * np.cos(p)
    out[m : 2 * m] = r * np.sin(p)
    return out


def softmin_weights(J: np.ndarray, temperature: float) -> np.ndarray:
    """``exp(-(J - min J)/lambda)``, normalised to sum 1 (the path-integral weights)."""
    w = np.exp(-(J - np.min(J)) / temperature)
    return w / np.sum(w)


# ---------------------------------------------------------------------- one cycle, numpy
def mppi_cycle_numpy(
    q: np.ndarray,
    t: float,
    cycle: int,
    u: np.ndarray,
    cmd: np.ndarray,
    ref_tab: np.ndarray,
    obstacles: np.ndarray,
    prm: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """One MPPI cycle of one robot (module docstring, steps 2-5): ``(new u, command)``.

    ``u`` (H, 2) is the (already shifted) warm start, ``cmd`` the command being executed,
    ``prm`` the row of :meth:`MPPI.parameters`. The readable reference of the compiled cycle.
    """
    g = {k: prm[i] for k, i in _IDX.items()}
    K, H, dt = int(g["samples"]), int(g["horizon"]), g["model_dt"]
    sv, sw, d = g["sv"], g["sw"], g["com_offset"]
    ev, ew = cycle_noise_numpy(int(g["seed"]), cycle, K, H)
    X, Y, TH = np.full(K, q[0]), np.full(K, q[1]), np.full(K, q[2])
    Vp, Wp = np.full(K, cmd[0]), np.full(K, cmd[1])
    J = np.zeros(K)
    s0 = t / dt
    for h in range(H):
        rx, ry, rth = _reference_at(ref_tab, s0 + h + 1, d)
        uv, uw = u[h]
        v = np.clip(uv + sv * ev[h], g["v_min"], g["v_max"])
        w = np.clip(uw + sw * ew[h], -g["w_max"], g["w_max"])
        dv, dw = v - Vp, w - Wp
        s = np.abs(dv) / (g["a_max"] * dt) + np.abs(dw) / (g["alpha_max"] * dt)
        over = s > 1.0
        v = np.where(over, Vp + dv / s, v)
        w = np.where(over, Wp + dw / s, w)
        a, b = (v - uv) / sv, (w - uw) / sw
        ev[h], ew[h] = a, b
        c, sn = np.cos(TH), np.sin(TH)
        X = X + (v * c - d * w * sn) * dt  # Eq. (6), Euler
        Y = Y + (v * sn + d * w * c) * dt
        TH = TH + w * dt
        J = J + step_cost_numpy(g, X, Y, TH, w, (rx, ry, rth), (v, w), (Vp, Wp), (uv, uw), (a, b))
        J = J + obstacle_cost_numpy(g, X, Y, obstacles)
        Vp, Wp = v, w
    return softmin_update_numpy(u, J, ev, ew, g)


def cycle_noise_numpy(seed: int, cycle: int, K: int, H: int) -> tuple[np.ndarray, np.ndarray]:
    """The cycle's two (H, K) standard-normal arrays (first and second control), step 2."""
    key = stream_key(seed, cycle)
    with np.errstate(over="ignore"):
        key_w = int(np.uint64(key) ^ _W_KEY)
    return normals_numpy(key, K * H).reshape(H, K), normals_numpy(key_w, K * H).reshape(H, K)


def step_cost_numpy(
    g: dict[str, float],
    X: np.ndarray,
    Y: np.ndarray,
    TH: np.ndarray,
    w: np.ndarray,
    ref: tuple[float, float, float],
    ctrl: tuple[np.ndarray, np.ndarray],
    prev: tuple[np.ndarray, np.ndarray],
    mean: tuple[float, float],
    eps: tuple[np.ndarray, np.ndarray],
) -> np.ndarray:
    """One step's cost of every sample but the obstacles' (module docstring, step 4).

    Tracking and heading of the pose ``(X, Y, TH)`` against ``ref`` (tracked point and
    heading), twirl of the yaw rate ``w``, smoothness of the controls ``ctrl`` against
    ``prev`` and the control cost of the mean ``mean`` and the normalised perturbations
    ``eps`` (the controls are ``(v, w)`` at the kinematic level, the wheel torques at the
    torque level; ``sv, sw`` of ``g`` are their standard deviations).
    """
    rx, ry, rth = ref
    ex, ey = X - rx, Y - ry
    Jh = g["track_weight"] * (ex * ex + ey * ey)
    Jh = Jh + g["heading_weight"] * (1.0 - np.cos(TH - rth))
    Jh = Jh + g["twirl_weight"] * w * w
    Jh = Jh + g["smooth_weight"] * ((ctrl[0] - prev[0]) ** 2 + (ctrl[1] - prev[1]) ** 2)
    return Jh + g["gamma"] * (mean[0] * eps[0] / g["sv"] + mean[1] * eps[1] / g["sw"])


def obstacle_cost_numpy(
    g: dict[str, float], X: np.ndarray, Y: np.ndarray, obstacles: np.ndarray
) -> np.ndarray:
    """Every sample's obstacle cost at one step (module docstring, step 4)."""
    J = np.zeros(np.shape(X))
    for ox, oy, orad in obstacles:
        dx, dy = X - ox, Y - oy
        r = orad + g["obstacle_margin"]
        r2 = r + g["obstacle_influence"]
        d2 = dx * dx + dy * dy
        band = g["obstacle_weight"] * (r2 - np.sqrt(d2))
        J = J + np.where(d2 < r * r, g["collision_cost"], np.where(d2 < r2 * r2, band, 0.0))
    return J


def softmin_update_numpy(
    u: np.ndarray, J: np.ndarray, ev: np.ndarray, ew: np.ndarray, g: dict[str, float]
) -> tuple[np.ndarray, np.ndarray]:
    """Step 5: ``(u + sum_k w_k eps_k, the new u[0])`` for the costs ``J`` (K,)."""
    wk = np.exp(-(J - np.min(J)) / g["temperature"])
    wsum = np.sum(wk)
    u = u.copy()
    u[:, 0] += g["sv"] * (ev @ wk) / wsum
    u[:, 1] += g["sw"] * (ew @ wk) / wsum
    return u, u[0].copy()


def _reference_at(tab: np.ndarray, s: float, d: float) -> tuple[float, float, float]:
    """The tracked point of the reference at table position ``s`` (linear interpolation)."""
    j = min(math.floor(s), tab.shape[0] - 2)
    f = min(s - j, 1.0)
    x = tab[j, 0] + f * (tab[j + 1, 0] - tab[j, 0])
    y = tab[j, 1] + f * (tab[j + 1, 1] - tab[j, 1])
    th = tab[j, 2] + f * (tab[j + 1, 2] - tab[j, 2])
    return x + d * math.cos(th), y + d * math.sin(th), th


# ---------------------------------------------------------------------- compiled form
_LN2_HI, _LN2_LO = 6.93147180369123816490e-01, 1.90821492927058770002e-10
_SQRT_HALF = 0.70710678118654752440
#: 1/23, 1/21, ..., 1/3: the atanh series of log_unit
_L = tuple(1.0 / c for c in range(23, 2, -2))


@kernel
def log_unit(x):
    """``log x`` for ``2**-64 <= x <= 1`` in float operations only (so LLVM vectorises it).

    The exponent by a branch-free binary search (exact power-of-two scalings), then
    ``log m = 2 atanh((m - 1)/(m + 1))`` on ``[sqrt(1/2), sqrt 2)`` by its series to s^23
    (fdlibm's split of ln 2); within a few ulp of libm.
    """
    e = 0.0
    small = x < 2.0**-32
    x = x * 2.0**32 if small else x
    e = e - 32.0 if small else e
    small = x < 2.0**-16
    x = x * 2.0**16 if small else x
    e = e - 16.0 if small else e
    small = x < 2.0**-8
    x = x * 256.0 if small else x
    e = e - 8.0 if small else e
    small = x < 0.0625
    x = x * 16.0 if small else x
    e = e - 4.0 if small else e
    small = x < 0.25
    x = x * 4.0 if small else x
    e = e - 2.0 if small else e
    small = x < 0.5
    x = x * 2.0 if small else x
    e = e - 1.0 if small else e
    low = x < _SQRT_HALF
    x = x + x if low else x
    e = e - 1.0 if low else e
    s = (x - 1.0) / (x + 1.0)
    z = s * s
    p = _L[0]
    for i in range(1, 11):
        p = p * z + _L[i]
    return e * _LN2_HI + (2.0 * s + (2.0 * s * z * p + e * _LN2_LO))


@kernel
def mix(z):
    """splitmix64's finaliser (uint64, wrapping)."""
    z = z + _GOLDEN
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@kernel(inline="never")
def fill_normals(out, key):
    """:func:`normals_numpy` into ``out``: one vectorised loop over the pairs."""
    n = out.size
    m = n // 2
    for i in range(m):
        c = key + _TWO * np.uint64(i)
        u1 = (np.float64(mix(c) >> _S11) + 0.5) * _TO_UNIT
        u2 = (np.float64(mix(c + _ONE) >> _S11) + 0.5) * _TO_UNIT
        r = np.sqrt(-2.0 * log_unit(u1))
        cp, sp = sincos(2.0 * np.pi * u2)
        out[i] = r * cp
        out[i + m] = r * sp
    if n % 2 == 1:
        out[n - 1] = 0.0


@kernel
def cycle_noise(seed, cycle, K, H):
    """The compiled twin of :func:`cycle_noise_numpy`, flat (H K) arrays (step 2)."""
    key = mix(np.uint64(int(seed)))
    key = mix(key + np.uint64(cycle))
    ev = np.empty(K * H)
    ew = np.empty(K * H)
    fill_normals(ev, key)
    fill_normals(ew, key ^ _W_KEY)
    return ev, ew


@kernel
def reference_point(ref_tab, s, d):
    """:func:`_reference_at` compiled: the tracked point and the heading's cos and sin."""
    n_tab = ref_tab.shape[0]
    jr = min(int(np.floor(s)), n_tab - 2)
    f = min(s - jr, 1.0)
    rx = ref_tab[jr, 0] + f * (ref_tab[jr + 1, 0] - ref_tab[jr, 0])
    ry = ref_tab[jr, 1] + f * (ref_tab[jr + 1, 1] - ref_tab[jr, 1])
    rth = ref_tab[jr, 2] + f * (ref_tab[jr + 1, 2] - ref_tab[jr, 2])
    crt, srt = sincos(rth)
    return rx + d * crt, ry + d * srt, crt, srt


@kernel
def cost_weights(prm):
    """The step cost's weights ``(w_p, w_theta, w_w, w_s, gamma, 1/sv, 1/sw)`` as scalars.

    Taken out of the parameter array before the sample loop: read from the array inside it,
    they would be reloaded every sample (the loop's stores may alias it) and the loop would
    not vectorise (measured: twice the cycle time at 2 000 x 56).
    """
    return prm[11], prm[12], prm[13], prm[14], prm[15], 1.0 / prm[4], 1.0 / prm[5]


@kernel
def step_cost(wt, x, y, c, sn, w, rx, ry, crt, srt, c1, c2, p1, p2, m1, m2, a1, a2):
    """:func:`step_cost_numpy` of one sample (pose cos/sin ``c, sn``; reference cos/sin);
    ``wt`` from :func:`cost_weights`."""
    wp, wth, ww, wsm, gam, i1, i2 = wt
    ex, ey = x - rx, y - ry
    Jh = wp * (ex * ex + ey * ey)
    Jh = Jh + wth * (1.0 - (c * crt + sn * srt))
    Jh = Jh + ww * w * w
    Jh = Jh + wsm * ((c1 - p1) ** 2 + (c2 - p2) ** 2)
    return Jh + gam * (m1 * a1 * i1 + m2 * a2 * i2)


@kernel
def add_obstacle_costs(J, X, Y, obs, prm):
    """:func:`obstacle_cost_numpy` added to ``J``: one pass over the samples per obstacle."""
    K = J.size
    margin, influence, ow, coll = prm[16], prm[17], prm[18], prm[19]
    for o in range(obs.shape[0]):
        ox, oy = obs[o, 0], obs[o, 1]
        r = obs[o, 2] + margin
        r2 = r + influence
        for k in range(K):
            dx, dy = X[k] - ox, Y[k] - oy
            d2 = dx * dx + dy * dy
            band = ow * (r2 - np.sqrt(d2))
            J[k] = J[k] + (coll if d2 < r * r else (band if d2 < r2 * r2 else 0.0))


@kernel
def softmin_update(u, J, ev, ew, prm):
    """:func:`softmin_update_numpy` in place: ``u`` (H, 2) updated, ``J`` becomes the weights."""
    K = J.size
    H = u.shape[0]
    lam, sv, sw = prm[3], prm[4], prm[5]
    jmin = J[0]
    for k in range(K):
        jmin = min(jmin, J[k])
    wsum = 0.0
    for k in range(K):
        J[k] = np.exp(-(J[k] - jmin) / lam)
        wsum += J[k]
    for h in range(H):
        dv = 0.0
        dw = 0.0
        for k in range(K):
            dv += J[k] * ev[h * K + k]
            dw += J[k] * ew[h * K + k]
        u[h, 0] += sv * dv / wsum
        u[h, 1] += sw * dw / wsum


@kernel
def start_samples(q, cmd, K):
    """K samples at the pose ``q``: ``X, Y, TH``, its cos and sin, the previous controls
    (``cmd``, the one being applied) and zero costs."""
    X = np.full(K, q[0])
    Y = np.full(K, q[1])
    TH = np.full(K, q[2])
    C = np.empty(K)
    S = np.empty(K)
    cth, sth = sincos(q[2])
    C[:] = cth
    S[:] = sth
    return X, Y, TH, C, S, np.full(K, cmd[0]), np.full(K, cmd[1]), np.zeros(K)


@kernel(inline="never")
def mppi_cycle(q, t, cycle, u, cmd, ref_tab, obs, prm):
    """The compiled twin of :func:`mppi_cycle_numpy`: updates ``u`` (H, 2) and ``cmd`` (2,).

    Sample-major loops (the inner loop runs over the K samples, which LLVM vectorises; the
    obstacles are one pass each).
    """
    K, H, dt = int(prm[0]), int(prm[1]), prm[2]
    sv, sw = prm[4], prm[5]
    v_min, v_max, w_max, a_lim, al_lim = prm[6], prm[7], prm[8], prm[9] * dt, prm[10] * dt
    d = prm[21]
    ev, ew = cycle_noise(prm[20], cycle, K, H)
    X, Y, TH, C, S, Vp, Wp, J = start_samples(q, cmd, K)
    isv, isw = 1.0 / sv, 1.0 / sw
    wt = cost_weights(prm)
    s0 = t / dt
    for h in range(H):
        rx, ry, crt, srt = reference_point(ref_tab, s0 + h + 1, d)
        uv, uw = u[h, 0], u[h, 1]
        a = ev[h * K : (h + 1) * K]
        b = ew[h * K : (h + 1) * K]
        for k in range(K):
            v = min(max(uv + sv * a[k], v_min), v_max)
            w = min(max(uw + sw * b[k], -w_max), w_max)
            dv = v - Vp[k]
            dw = w - Wp[k]
            lim = abs(dv) / a_lim + abs(dw) / al_lim
            over = lim > 1.0
            v = Vp[k] + dv / lim if over else v
            w = Wp[k] + dw / lim if over else w
            ak = (v - uv) * isv
            bk = (w - uw) * isw
            a[k] = ak
            b[k] = bk
            c, sn = C[k], S[k]
            x = X[k] + (v * c - d * w * sn) * dt  # Eq. (6), Euler
            y = Y[k] + (v * sn + d * w * c) * dt
            th = TH[k] + w * dt
            c, sn = sincos(th)
            X[k], Y[k], TH[k], C[k], S[k] = x, y, th, c, sn
            J[k] = J[k] + step_cost(
                wt, x, y, c, sn, w, rx, ry, crt, srt, v, w, Vp[k], Wp[k], uv, uw, ak, bk
            )
            Vp[k], Wp[k] = v, w
        add_obstacle_costs(J, X, Y, obs, prm)
    softmin_update(u, J, ev, ew, prm)
    cmd[0] = u[0, 0]
    cmd[1] = u[0, 1]


@kernel
def cycle_due(W, j, mem, H, c):
    """Whether a held law's cycle ``c`` runs now (its memory rows: ``_command``'s).

    Clears the memory when time went back (a new run).
    """
    nxt = int(W[mem, j])
    if c < nxt - 1:  # time went back: a new run (the table is zero at the start of one)
        nxt = 0
        for a in range(3 + 2 * H):
            W[mem + a, j] = 0.0
    return c >= nxt


@kernel
def load_warm_start(W, j, mem, H, c):
    """``(u, cmd)`` of the memory rows: the sequence shifted to cycle ``c``, the command."""
    nxt = int(W[mem, j])
    shift = c - nxt + 1 if nxt > 0 else 0
    u = np.empty((H, 2))
    for h in range(H):
        src = min(h + shift, H - 1)
        u[h, 0] = W[mem + 3 + 2 * src, j]
        u[h, 1] = W[mem + 4 + 2 * src, j]
    cmd = np.empty(2)
    cmd[0], cmd[1] = W[mem + 1, j], W[mem + 2, j]
    return u, cmd


@kernel
def store_cycle(W, j, mem, u, cmd, c):
    """Write a cycle's sequence, command and the next cycle's index into the memory rows."""
    H = u.shape[0]
    for h in range(H):
        W[mem + 3 + 2 * h, j] = u[h, 0]
        W[mem + 4 + 2 * h, j] = u[h, 1]
    W[mem + 1, j], W[mem + 2, j] = cmd[0], cmd[1]
    W[mem, j] = c + 1.0


@kernel
def packed_row(W, j, p, n):
    """Robot j's n packed parameters from row ``p`` on, as an array."""
    prm = np.empty(n)
    for a in range(n):
        prm[a] = W[p + a, j]
    return prm


@kernel
def _command(W, j, q, p, mem, out, t, tab, obs):
    """``command`` of robot j: a cycle when ``t`` reached the next one, then the held command.

    Memory rows: ``mem`` the next cycle's index, ``mem + 1, mem + 2`` the command,
    ``mem + 3 ...`` the sequence (H x 2).
    """
    H = int(W[p + 1, j])
    c = int(np.floor(t / W[p + 2, j] + 1e-9))
    if cycle_due(W, j, mem, H, c):
        u, cmd = load_warm_start(W, j, mem, H, c)
        qq = np.empty(3)
        for a in range(3):
            qq[a] = W[q + a, j]
        mppi_cycle(qq, t, c, u, cmd, tab, obs, packed_row(W, j, p, NP))
        store_cycle(W, j, mem, u, cmd, c)
    W[out, j] = W[mem + 1, j]
    W[out + 1, j] = W[mem + 2, j]


@kernel
def _zero2(W, j, out):
    """Two zero rows (the held command's derivative)."""
    W[out, j] = 0.0
    W[out + 1, j] = 0.0
