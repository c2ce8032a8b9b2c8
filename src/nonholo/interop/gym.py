r"""Gymnasium environment ``nonholo/Tracking-v0``: track a reference cart with the platform.

Importing this module registers the environment, so

>>> import gymnasium as gym
>>> import nonholo.interop.gym  # registers nonholo/Tracking-v0
>>> env = gym.make("nonholo/Tracking-v0", action_type="velocity")

works; ``gym.make("nonholo.interop.gym:nonholo/Tracking-v0")`` imports the module itself
(Gymnasium 1.x has no plugin entry points: an environment is registered by importing it).

States
    the platform's ``q = (x, y, theta)`` and, for torque actions, ``V = (v, w)``.
Observation (7 floats)
    ``(e1, e2, e3, v, w, v_r, w_r)``: the tracking error of Eq. (12) between the axle
    midpoints (m, m, rad), the robot's velocity (for velocity actions, the command being
    applied) and the reference velocity (m/s, rad/s). Bounds: ``|e1|, |e2| <= max_error``,
    ``|e3| <= pi``, ``|v|, |v_r| <= velocity_limit[0]``, ``|w|, |w_r| <= velocity_limit[1]``.
Action (2 floats in [-1, 1])
    ``action_type="torque"``: wheel torques ``tau = torque_limit * a`` (N m, right, left) on the
    dynamic :class:`~nonholo.Platform`, Eq. (8). ``action_type="velocity"``: the velocity
    command ``V_c = velocity_command_limit * a`` on the steering system (6) (``V = V_c``).
    Actions are held over each step (zero-order hold) and clipped to [-1, 1].
Reward
    :math:`r_k = -(e_k^T Q e_k + u_k^T R u_k)\,\Delta t`, with ``e_k`` the error when the
    action is applied and ``u_k`` the torques (torque actions) or ``V_c - V_r`` (velocity
    actions): the rectangle rule for the tracking cost :math:`\int e^T Q e + u^T R u\,dt`.
Episode
    Reset puts the robot at the reference cart's pose plus a random offset drawn from
    ``self.np_random`` (position uniform in a disc of radius ``init_position``, heading uniform
    in ``+-init_heading``), with ``V = V_r(0)``. An episode is truncated at ``t_final`` and
    terminated when the state leaves the observation bounds (the robot lost the reference, or
    its velocity ran away) or becomes non-finite; the observation is then clipped into the
    bounds and ``info["e"]`` holds the error as it is.
Integration
    classical RK4 with ``substeps`` steps per environment step, on the models' own
    ``kinematics``, ``forward_dynamics`` and ``applied_torque`` (the same update as
    :func:`nonholo.simulate` with ``control_period = dt``).

References
----------
.. [1] Farama Foundation, Gymnasium, ``gymnasium.Env`` and ``gymnasium.register``
   (https://gymnasium.farama.org/introduction/create_custom_env/).
.. [2] The Robust Control of the Mobile Manipulator Controlled by Velocity Gain Method,
   NSC 92-2213-E-164-001, Eq. (6), (8), (12).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from nonholo._validation import show

try:
    import gymnasium
    from gymnasium import spaces
except ImportError:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "nonholo.interop.gym needs gymnasium: pip install 'nonholo[gym]' "
        "(from a checkout: pip install '.[gym]')"
    ) from None

from nonholo._validation import positive_number
from nonholo.models.kinematic import KinematicPlatform
from nonholo.models.params import PlatformParams
from nonholo.models.platform import Platform
from nonholo.references.base import Reference
from nonholo.references.circle import Circle
from nonholo.simulate import _batch_size
from nonholo.tracking import tracking_error

__all__ = ["ENV_ID", "TrackingEnv"]

ENV_ID = "nonholo/Tracking-v0"
ACTION_TYPES = ("torque", "velocity")


def _weights(name: str, value: Any, n: int) -> np.ndarray:
    """A positive semidefinite weight: a scalar, n diagonal entries or an n x n matrix."""
    a = np.asarray(value, dtype=float)
    if a.ndim == 0 or a.shape == (n,):
        a = np.diag(np.broadcast_to(a, (n,)))
    if a.shape != (n, n) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} = {show(value)}: must be a number, {n} numbers or an {n}x{n} matrix")
    if not np.allclose(a, a.T) or np.min(np.linalg.eigvalsh((a + a.T) / 2)) < 0:
        raise ValueError(f"{name} = {show(value)}: must be symmetric positive semidefinite")
    return a


def _pair(name: str, value: Any) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        a = np.array([a, a])
    if a.shape != (2,) or not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise ValueError(f"{name} = {show(value)}: must be one or two finite numbers > 0")
    return a


class TrackingEnv(gymnasium.Env):
    """Tracking a reference cart with the differential-drive platform (see the module docstring).

    Parameters
    ----------
    action_type : {"torque", "velocity"}
        Wheel torques on the dynamic platform, or velocity commands on the kinematic one.
    platform : Platform, optional
        The plant (scalar parameters); default the paper's (m = 10, I = 5, rho = 2, R = 0.5,
        d = 0). For velocity actions only its ``com_offset`` is used.
    reference : Reference, optional
        Default the paper's circle, ``V_r = (2.5, 1)`` from the origin.
    dt : float
        Environment step (s), > 0.
    substeps : int
        RK4 steps per environment step, >= 1.
    t_final : float
        Episode length (s): truncation after ``round(t_final / dt)`` steps.
    Q, R : float, sequence or matrix
        Weights of the error (3x3) and of the input (2x2), symmetric positive semidefinite.
        Defaults: ``Q = I``; ``R = 1e-5 I`` (torques, N m) or ``0.1 I`` (``V_c - V_r``).
    torque_limit : float or (float, float)
        Torque (N m) of action 1, per wheel [1000].
    velocity_command_limit : float or (float, float)
        ``(v, w)`` (m/s, rad/s) of action 1 [(10, 10)].
    max_error : float
        Position error bound (m) of the observation [10].
    velocity_limit : float or (float, float)
        Velocity bounds of the observation [(50, 50)].
    init_position, init_heading : float
        Size of the random initial offset: disc radius (m) and heading range (rad) [1, 0.5].

    Raises
    ------
    ValueError
        Naming the argument, the value and the rule.

    Examples
    --------
    >>> env = TrackingEnv(action_type="velocity", t_final=1.0)
    >>> obs, info = env.reset(seed=1)
    >>> obs.shape, env.action_space.shape
    ((7,), (2,))
    >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    >>> bool(reward <= 0.0)
    True
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012  (gymnasium's convention)

    def __init__(
        self,
        action_type: str = "torque",
        *,
        platform: Platform | None = None,
        reference: Reference | None = None,
        dt: float = 0.05,
        substeps: int = 10,
        t_final: float = 20.0,
        Q: Any = 1.0,
        R: Any = None,
        torque_limit: Any = 1000.0,
        velocity_command_limit: Any = 10.0,
        max_error: float = 10.0,
        velocity_limit: Any = 50.0,
        init_position: float = 1.0,
        init_heading: float = 0.5,
    ) -> None:
        if action_type not in ACTION_TYPES:
            raise ValueError(
                f"action_type = {show(action_type)}: must be one of {', '.join(ACTION_TYPES)}"
            )
        self.action_type = action_type
        if platform is None:
            platform = Platform(PlatformParams(mass=10.0, inertia=5.0, wheel_radius=2.0))
        if not isinstance(platform, Platform):
            raise ValueError(f"platform = {show(platform)}: must be a nonholo.Platform")
        if _batch_size(platform):
            raise ValueError(
                "platform has per-robot parameter arrays: the environment is one robot"
            )
        self.platform = platform
        self.kinematic = KinematicPlatform(com_offset=platform.com_offset)
        self.reference = Circle(v=2.5, omega=1.0) if reference is None else reference
        if not isinstance(self.reference, Reference):
            raise ValueError(f"reference = {show(reference)}: must be a nonholo Reference")
        self.dt = positive_number("dt", dt)
        if isinstance(substeps, bool) or not isinstance(substeps, int | np.integer) or substeps < 1:
            raise ValueError(f"substeps = {show(substeps)}: must be an integer >= 1")
        self.substeps = int(substeps)
        t_final = positive_number("t_final", t_final)
        self.max_steps = max(round(t_final / self.dt), 1)
        if self.max_steps * self.dt > self.reference.duration + 1e-9:
            raise ValueError(
                f"t_final = {show(t_final)}: beyond the reference's duration {show(self.reference.duration)} s"
            )
        self.Q = _weights("Q", Q, 3)
        self.R = _weights("R", (1e-5 if action_type == "torque" else 0.1) if R is None else R, 2)
        self.torque_limit = _pair("torque_limit", torque_limit)
        self.velocity_command_limit = _pair("velocity_command_limit", velocity_command_limit)
        self.max_error = positive_number("max_error", max_error)
        self.velocity_limit = _pair("velocity_limit", velocity_limit)
        self.init_position = float(init_position)
        self.init_heading = float(init_heading)
        for name in ("init_position", "init_heading"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} = {show(v)}: must be finite and >= 0")
        if action_type == "velocity" and np.any(self.velocity_command_limit > self.velocity_limit):
            raise ValueError(
                f"velocity_command_limit = {show(velocity_command_limit)}: must not exceed "
                f"velocity_limit = {show(velocity_limit)} (commands are observed)"
            )
        # the reference's velocity is observed: it must fit the bounds over the episode
        V_r = self.reference.sample(np.arange(self.max_steps + 1) * self.dt).V_r
        if np.any(np.abs(V_r) > self.velocity_limit):
            raise ValueError(
                f"velocity_limit = {show(velocity_limit)}: the reference reaches |V_r| = "
                f"{np.max(np.abs(V_r), axis=0).tolist()} within t_final"
            )
        v_lim, w_lim = self.velocity_limit
        self._obs_high = np.array(
            [self.max_error, self.max_error, np.pi, v_lim, w_lim, v_lim, w_lim]
        )
        self.observation_space = spaces.Box(-self._obs_high, self._obs_high, dtype=np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float64)
        self._t = 0.0
        self._k = 0
        self._q = np.zeros(3)
        self._V = np.zeros(2)
        self._done = True

    # ------------------------------------------------------------------ state
    @property
    def t(self) -> float:
        """Time (s) since the reset."""
        return self._t

    @property
    def q(self) -> np.ndarray:
        """The robot's pose (a copy)."""
        return self._q.copy()

    @property
    def V(self) -> np.ndarray:
        """The robot's velocity (for velocity actions, the command last applied; a copy)."""
        return self._V.copy()

    def physical_action(self, action: Any) -> np.ndarray:
        """The torques (N m) or velocity command (m/s, rad/s) an action stands for."""
        a = np.asarray(action, dtype=float)
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action = {show(action)}: must be 2 finite numbers")
        a = np.clip(a, -1.0, 1.0)
        limit = self.torque_limit if self.action_type == "torque" else self.velocity_command_limit
        return limit * a

    def _error(self) -> tuple[np.ndarray, np.ndarray]:
        ref = self.reference.sample(self._t, float(self.platform.com_offset))
        e = tracking_error(self._q, ref.q_r, self.platform.com_offset, 0.0)  # Eq. (12), axles
        return e, np.asarray(ref.V_r, dtype=float)

    def _observe(self) -> tuple[np.ndarray, dict[str, Any], bool]:
        e, V_r = self._error()
        raw = np.concatenate([e, self._V, V_r])
        outside = not (np.all(np.isfinite(raw)) and np.all(np.abs(raw) <= self._obs_high))
        obs = np.clip(np.nan_to_num(raw, nan=0.0), -self._obs_high, self._obs_high)
        info = {"t": self._t, "q": self._q.copy(), "V": self._V.copy(), "e": e, "V_r": V_r}
        return obs, info, outside

    # ------------------------------------------------------------------ gymnasium API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; ``options`` may give ``q0`` (3 floats) and ``V0`` (2 floats)."""
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"q0", "V0"}
        if unknown:
            raise ValueError(f"reset options {sorted(unknown)}: unknown (known: q0, V0)")
        ref = self.reference.sample(0.0, float(self.platform.com_offset))
        rng = self.np_random
        r = self.init_position * math.sqrt(rng.uniform())  # uniform in the disc
        phi = rng.uniform(0.0, 2 * math.pi)
        dth = rng.uniform(-self.init_heading, self.init_heading)
        q0 = np.asarray(ref.q_r, dtype=float) + np.array(
            [r * math.cos(phi), r * math.sin(phi), dth]
        )
        V0 = np.asarray(ref.V_r, dtype=float).copy()
        for name, size in (("q0", 3), ("V0", 2)):
            if name in options:
                v = np.asarray(options[name], dtype=float)
                if v.shape != (size,) or not np.all(np.isfinite(v)):
                    raise ValueError(f"{name} = {show(options[name])}: must be {size} finite numbers")
                q0, V0 = (v, V0) if name == "q0" else (q0, v)
        self._t, self._k, self._q, self._V = 0.0, 0, q0, V0
        obs, info, _ = self._observe()
        self._done = False
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ``action`` for ``dt`` seconds (see the module docstring)."""
        if self._done:
            raise RuntimeError("the episode is over (or never started): call reset() first")
        u = self.physical_action(action)
        e, V_r = self._error()
        cost_u = u if self.action_type == "torque" else u - V_r
        reward = -float(e @ self.Q @ e + cost_u @ self.R @ cost_u) * self.dt
        self._integrate(u)
        self._k += 1
        self._t = self._k * self.dt
        obs, info, outside = self._observe()
        info["action"] = u
        terminated = bool(outside)
        truncated = bool(self._k >= self.max_steps and not terminated)
        self._done = terminated or truncated
        return obs, reward, terminated, truncated, info

    def _integrate(self, u: np.ndarray) -> None:
        """RK4 over one step with ``u`` held, on the models' own equations."""
        h = self.dt / self.substeps
        t0 = self._k * self.dt
        if self.action_type == "velocity":
            kin = self.kinematic  # Eq. (6), V = V_c held
            self._q = _rk4(lambda t, q: kin.kinematics(q, u), self._q, t0, h, self.substeps)
            self._V = u.copy()
            return
        plant = self.platform

        def rate(t: float, x: np.ndarray) -> np.ndarray:
            q, V = x[:3], x[3:]
            tau = plant.applied_torque(t, q, V, u)  # plant terms act between action and wheels
            return np.concatenate([plant.kinematics(q, V), plant.forward_dynamics(q, V, tau)])

        x = _rk4(rate, np.concatenate([self._q, self._V]), t0, h, self.substeps)
        self._q, self._V = x[:3], x[3:]


def _rk4(
    rate: Callable[[float, np.ndarray], np.ndarray], x: np.ndarray, t0: float, h: float, n: int
) -> np.ndarray:
    """``n`` classical RK4 steps of ``x' = rate(t, x)`` from ``t0`` with step ``h``."""
    for j in range(n):
        t = t0 + j * h
        k1 = rate(t, x)
        k2 = rate(t + h / 2, x + h / 2 * k1)
        k3 = rate(t + h / 2, x + h / 2 * k2)
        k4 = rate(t + h, x + h * k3)
        x = x + h / 6 * (k1 + 2 * (k2 + k3) + k4)
    return x


def _register() -> None:
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="nonholo.interop.gym:TrackingEnv")


_register()
