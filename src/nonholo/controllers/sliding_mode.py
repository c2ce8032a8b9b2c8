r"""Sliding mode on the velocity error, with a boundary layer against chattering.

Inputs
    measured ``q``, ``V``; the reference sample.
Outputs
    wheel torques ``tau``; the followed command ``V_c``.
Parameters
    the kinematic law; the controller's own (nominal) platform model; ``k4 >= 0`` (1/s);
    ``eta > 0`` (reaching rate; m/s^2 and rad/s^2); ``boundary_layer > 0`` (m/s and rad/s);
    the declared bounds of :mod:`nonholo.controllers.robust_damping`.

Sliding surface. :math:`s = \tilde V = V_c - V`, one surface per velocity component. The
velocity error has relative degree one in the torque, so ``s = 0`` is reached directly; on it
``V = V_c`` and the kinematic law's own convergence takes over (the cascade of
:class:`~nonholo.controllers.Backstepping`). No integral term: with one, a constant
disturbance would leave no error inside the layer, but the controller would gain two states
that wind up during the reaching phase, and the switching term already makes the layer's error
as small as one likes (``boundary_layer``) without them; an integral term would also leave the
bound below to depend on the integrator's history.

Law. The equivalent control of the nominal model (what keeps :math:`\dot s = -k_4 s` when the
model is exact, :class:`~nonholo.controllers.Backstepping`'s torque) plus a switching term,

.. math::
    \bar B\tau = \hat M(\dot V_c + k_4 s) + \hat C V + \hat F
                 + \mathrm{diag}(K_1, K_2)\,\mathrm{sat}(s/\phi), \qquad
    K_i = \rho_i(V, \dot V_c) + \eta\,\hat\mu_i,

with :math:`\rho_i` the bound of :func:`~nonholo.controllers.robust_damping.uncertainty_bound`
on the model error :math:`\Delta` (the same declared bounds), :math:`\hat\mu_i` the nominal
reduced inertias and :math:`\mathrm{sat}(x) = \max(-1, \min(1, x))` componentwise.

Reaching condition. The closed loop is
:math:`\bar M\dot s = -k_4\hat M s + \Delta - K\,\mathrm{sat}(s/\phi)` with
:math:`|\Delta_i| \le \rho_i`. Outside the layer (:math:`|s_i| \ge \phi`)

.. math::
    \mu_i s_i\dot s_i = -k_4\hat\mu_i s_i^2 + s_i\Delta_i - K_i|s_i|
                      \le -\eta\,\hat\mu_i|s_i|, \qquad
    \text{so}\quad \frac{d}{dt}|s_i| \le -\frac{\eta}{1 + \bar\delta}

(:math:`\hat\mu_i \ge \mu_i/(1 + \bar\delta)`): the layer is reached within
:math:`(1 + \bar\delta)(|s_i(0)| - \phi)/\eta` seconds and never left.

Inside the layer the switching term is a high-gain linear feedback,
:math:`\mu_i\dot s_i = -a_i s_i + \Delta_i` with :math:`a_i = k_4\hat\mu_i + K_i/\phi`, and
:math:`\tfrac{d}{dt}\tfrac12\mu_i s_i^2 \le -a_i s_i^2 + \rho_i|s_i| < 0` whenever
:math:`|s_i| > \rho_i/a_i`. The steady-state error is therefore bounded by

.. math::
    |s_i| \le \sup_t \frac{\rho_i}{a_i}
          = \sup_t \frac{\phi\,\rho_i}{\rho_i + \eta\hat\mu_i + k_4\hat\mu_i\phi} < \phi

(:meth:`SlidingMode.layer_bound`): inside the layer, and smaller the larger
:math:`\eta\hat\mu_i` is compared with the uncertainty. As :math:`\phi \to 0` this is the
ideal sliding mode (``s -> 0``) with a discontinuous torque; a sampled or fixed-step loop then
chatters once :math:`K_i\,\Delta t/\mu_i` exceeds :math:`\phi`. The layer keeps the torque
Lipschitz in the state, so the fixed-step closed loop is a smooth ODE for the integrator.

References
----------
.. [1] J.-J. E. Slotine and W. Li, *Applied Nonlinear Control*, Prentice Hall, 1991,
   Chapter 7 (sliding surfaces, the reaching condition, boundary layers).
.. [2] V. I. Utkin, "Variable structure systems with sliding modes", IEEE Trans. Automatic
   Control 22(2), 1977, pp. 212-222.
.. [3] J. Yang and J. Kim, "Sliding mode control for trajectory tracking of nonholonomic
   wheeled mobile robots", IEEE Trans. Robotics and Automation 15(3), 1999, pp. 578-587.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from nonholo._validation import as_param, check_param, set_positive_params
from nonholo.controllers.base import (
    KinematicController,
    TorqueController,
    TorqueOutput,
    check_parts,
)
from nonholo.controllers.robust_damping import (
    _col,
    check_bounds,
    declared_bound,
    declared_bound_kernel,
    pack_declared_bound,
    relative_mass_error,
)
from nonholo.kernels.builder import Builder, compiled_method, copy2
from nonholo.kernels.jit import kernel
from nonholo.models.platform import Platform
from nonholo.references.base import RefSample

__all__ = ["SlidingMode"]


@dataclass(frozen=True, eq=False)
class SlidingMode(TorqueController):
    """Sliding mode on ``s = V_c - V``: nominal equivalent control plus ``K sat(s / phi)``.

    Parameters
    ----------
    kinematic : KinematicController
        The velocity law to follow.
    model : Platform
        The controller's nominal model of the plant.
    k4 : float or ndarray
        Linear part of the reaching law (1/s), >= 0.
    eta : float or ndarray
        Reaching rate (m/s^2 for v, rad/s^2 for w), > 0: outside the layer ``|s_i|``
        decreases at least at ``eta / (1 + delta)``.
    boundary_layer : float or ndarray
        Width ``phi`` of the boundary layer (m/s for v, rad/s for w), > 0; the steady-state
        velocity error stays below it.
    mass_uncertainty, inertia_uncertainty, friction_bound, disturbance_bound :
        The declared bounds, as for :class:`~nonholo.controllers.RobustDamping`.

    Examples
    --------
    >>> import nonholo as nh
    >>> plant = nh.Platform(nh.PlatformParams())
    >>> ctrl = SlidingMode(nh.controllers.VelocityGain(), model=plant, boundary_layer=0.05)
    >>> ctrl.n_states
    0
    """

    kinematic: KinematicController
    model: Platform
    k4: float | np.ndarray = 10.0
    eta: float | np.ndarray = 1.0
    boundary_layer: float | np.ndarray = 0.05
    mass_uncertainty: float | np.ndarray = 0.3
    inertia_uncertainty: float | np.ndarray = 0.3
    friction_bound: float | np.ndarray = 0.0
    disturbance_bound: float | np.ndarray = 1.0

    def __post_init__(self) -> None:
        check_parts(self.kinematic, self.model)
        k4 = as_param("k4", self.k4)
        check_param("k4", k4, lambda a: a >= 0, "must be >= 0")
        object.__setattr__(self, "k4", k4)
        set_positive_params(self, ("eta", "boundary_layer"))
        check_bounds(self)

    def _mu_hat(self) -> np.ndarray:
        mu = self.model.reduced_mass_matrix(np.zeros(3))  # Mbar_hat, constant and diagonal
        return np.stack([mu[..., 0, 0], mu[..., 1, 1]], axis=-1)

    def switching_gain(self, V: np.ndarray, V_c_dot: np.ndarray) -> np.ndarray:
        r""":math:`K_i = \rho_i + \eta\hat\mu_i`, shape (..., 2) (N and N m)."""
        rho = declared_bound(self, V, V_c_dot)
        return rho + _col(self.eta) * self._mu_hat()

    def reaching_time(self, s0: np.ndarray) -> np.ndarray:
        r"""Latest time (s) at which each ``|s_i|`` enters the layer from ``s(0) = s0``.

        :math:`(1 + \bar\delta)\max(|s_i(0)| - \phi, 0)/\eta`, shape (..., 2).
        """
        delta = relative_mass_error(self.model, self.mass_uncertainty, self.inertia_uncertainty)
        excess = np.maximum(np.abs(np.asarray(s0, dtype=float)) - _col(self.boundary_layer), 0.0)
        return _col(1.0 + delta) * excess / _col(self.eta)

    def layer_bound(self, V: np.ndarray, V_c_dot: np.ndarray) -> np.ndarray:
        r"""Pointwise :math:`\phi\rho_i/(\rho_i + \eta\hat\mu_i + k_4\hat\mu_i\phi)`, shape (..., 2).

        Inside the layer ``|s_i|`` decreases wherever it exceeds this value, so its supremum
        along a run bounds the steady-state velocity error (module docstring).
        """
        rho = declared_bound(self, V, V_c_dot)
        phi, mu_hat = _col(self.boundary_layer), self._mu_hat()
        return phi * rho / (rho + _col(self.eta) * mu_hat + _col(self.k4) * mu_hat * phi)

    def output(
        self, t: float, q: np.ndarray, V: np.ndarray, z: np.ndarray, ref: RefSample
    ) -> TorqueOutput:
        """Equivalent control of the nominal model plus ``K sat(s / phi)``."""
        V = np.asarray(V, dtype=float)
        V_c, V_c_dot = self.kinematic.command_rate(t, q, V, ref, self.model.com_offset)
        s = V_c - V
        switching = self.switching_gain(V, V_c_dot) * np.clip(s / _col(self.boundary_layer), -1, 1)
        V_dot = V_c_dot + _col(self.k4) * s + switching / self._mu_hat()
        tau = self.model.inverse_dynamics(q, V, V_dot)
        return TorqueOutput(tau, V_c, np.zeros((*tau.shape[:-1], 0)))

    # ------------------------------------------------------------------ compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> SlidingMode:
        """Random gains, layers and bounds for n robots, a random law and model (form tests)."""
        from nonholo.controllers.velocity_gain import VelocityGain

        return cls(
            VelocityGain.example(rng, n), Platform.example(rng, n),
            k4=rng.uniform(0, 20, n), eta=rng.uniform(0.1, 5, n),
            boundary_layer=rng.uniform(0.2, 3, n),  # many robots inside the layer, many out
            mass_uncertainty=rng.uniform(0, 0.5, n), inertia_uncertainty=rng.uniform(0, 0.5, n),
            friction_bound=rng.uniform(0, 0.2, n), disturbance_bound=rng.uniform(0, 3, n),
        )  # fmt: skip

    def compile_output(self, b: Builder) -> Callable[[str, int, int, int], None] | None:
        """Compiled twin of :meth:`output`: ``emit(t, x, ref, out)`` writes ``tau, V_c``.

        None when the velocity law or the model has no compiled form, or when a subclass
        overrides :meth:`switching_gain` or ``_mu_hat`` without it (the numpy path runs).
        """
        rate = compiled_method(self.kinematic, "compile_command_rate", "command_rate")
        inverse = compiled_method(self.model, "compile_inverse_dynamics", "inverse_dynamics")
        own = compiled_method(self, "compile_output", "output", "switching_gain", "_mu_hat")
        if rate is None or inverse is None or own is None:
            return None
        emit_rate = rate(b, self.model.com_offset)
        emit_inverse = inverse(b)
        mu = self._mu_hat()
        gains = b.params(self.k4, self.eta, self.boundary_layer, mu[..., 0], mu[..., 1])
        bound = pack_declared_bound(b, self)
        s = b.scratch(4)  # V_c, then V_c_dot overwritten by the commanded acceleration

        def emit(t: str, x: int, ref: int, out: int) -> None:
            emit_rate(t, x, x + 3, ref, s)
            b.call(_sliding_acceleration, x + 3, s, gains, bound)
            emit_inverse(x, x + 3, s + 2, out)
            b.call(copy2, s, out + 2)

        return emit


# ---------------------------------------------------------------------- compiled form
@kernel
def _sat(a):
    """``np.clip(a, -1, 1)`` (a nan stays nan)."""
    return -1.0 if a < -1.0 else 1.0 if a > 1.0 else a


@kernel
def _sliding_acceleration(W, j, V, s, g, pb):
    """``V_c_dot + k4 s + K sat(s / phi) / mu_hat`` into rows ``s + 2, s + 3``.

    V_c at ``s``, V_c_dot at ``s + 2``; ``g``: k4, eta, phi, mu_hat (2 rows).
    """
    k4, eta, phi, mu1, mu2 = W[g, j], W[g + 1, j], W[g + 2, j], W[g + 3, j], W[g + 4, j]
    s1, s2 = W[s, j] - W[V, j], W[s + 1, j] - W[V + 1, j]  # s = V_c - V
    rho1, rho2 = declared_bound_kernel(W, j, V, s + 2, pb)
    switching1 = (rho1 + eta * mu1) * _sat(s1 / phi)  # K_i = rho_i + eta mu_hat_i
    switching2 = (rho2 + eta * mu2) * _sat(s2 / phi)
    W[s + 2, j] = W[s + 2, j] + k4 * s1 + switching1 / mu1
    W[s + 3, j] = W[s + 3, j] + k4 * s2 + switching2 / mu2
