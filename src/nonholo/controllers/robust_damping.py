r"""Robust damping: backstepping on the nominal model plus nonlinear damping sized from bounds.

Inputs
    measured ``q``, ``V``; the reference sample.
Outputs
    wheel torques ``tau``; the followed command ``V_c``.
Parameters
    the kinematic law; the controller's own (nominal) platform model; ``k4 > 0`` (1/s); the
    damping gain ``kappa > 0`` (1/W); the declared uncertainty bounds ``mass_uncertainty``,
    ``inertia_uncertainty`` (fractions of the model's values, in [0, 1)), ``friction_bound``
    (N m s/rad) and ``disturbance_bound`` (N m per wheel).

Plant and uncertainty. The reduced dynamics, Eq. (8), with a wheel-torque disturbance ``d``
(:class:`~nonholo.models.DisturbedPlatform`), are
:math:`\bar M\dot V + \bar C(V) V + \bar F(V) = \bar B(\tau + d)`, with
:math:`\bar M = \mathrm{diag}(\mu_1, \mu_2)` constant. The controller knows the nominal
:math:`\hat M, \hat C, \hat F` of its ``model`` and the geometry (wheel radius, half track,
``com_offset``; :math:`\bar B` is taken as exact), and declares

.. math::
    |m - \hat m| \le \delta_m \hat m, \quad |I - \hat I| \le \delta_I \hat I, \quad
    |f - \hat f| \le \bar f, \quad |d_i(t)| \le \bar d \;(i = 1, 2).

Law. With :math:`\tilde V = V_c - V` and the kinematic law's exact :math:`\dot V_c`
(:meth:`~nonholo.controllers.KinematicController.command_rate`),

.. math::
    \bar B\tau = \hat M(\dot V_c + k_4\tilde V) + \hat C V + \hat F
                 + \kappa\,\mathrm{diag}(\rho_1^2, \rho_2^2)\,\tilde V,

i.e. :class:`~nonholo.controllers.Backstepping` plus the nonlinear damping term
:math:`\kappa\rho_i^2\tilde V_i` (Krstić, Kanellakopoulos and Kokotović 1995, §2.5; applied to
the mobile robot by Lin and Goldenberg 2000). With all bounds zero it is Backstepping exactly.

Error dynamics. Subtracting the plant from the law,

.. math::
    \bar M\dot{\tilde V} = -k_4\hat M\tilde V + \Delta - \kappa\,\mathrm{diag}(\rho^2)\tilde V,
    \qquad
    \Delta = (\bar M - \hat M)\dot V_c + (\bar C - \hat C)V + (\bar F - \hat F) - \bar B d,

and the declared bounds give :math:`|\Delta_i| \le \rho_i(V, \dot V_c)`
(:func:`uncertainty_bound`), with, for the physical model
(:math:`\bar C V = m d(-w^2, v w)`, :math:`\bar F = (2f/\rho_w^2)(v, R^2 w)`,
:math:`\mu_2 = I + m d^2`; for the paper model :math:`\bar C = 0` and :math:`\mu_2 = I - m d^2`,
so the ``d``-terms in :math:`\bar C V` drop out),

.. math::
    \rho_1 = \delta_m\hat m\,(|\dot v_c| + |d| w^2) + \frac{2\bar f}{\rho_w^2}|v|
             + \frac{2\bar d}{\rho_w}, \qquad
    \rho_2 = (\delta_I\hat I + \delta_m\hat m d^2)|\dot w_c| + \delta_m\hat m|d||v w|
             + \frac{2\bar f R^2}{\rho_w^2}|w| + \frac{2 R\bar d}{\rho_w}.

Stability (uniform ultimate boundedness). Take
:math:`V_2 = V_1(e) + \tfrac12\tilde V^T\bar M\tilde V` with :math:`V_1` the kinematic law's
Lyapunov function (``H`` of Eq. (15) for the velocity-gain law). Its velocity-error part
:math:`W = \tfrac12\tilde V^T\bar M\tilde V` obeys, since
:math:`\tilde V_i\Delta_i - \kappa\rho_i^2\tilde V_i^2 \le \rho_i|\tilde V_i|
- \kappa\rho_i^2\tilde V_i^2 \le 1/(4\kappa)` and
:math:`\hat\mu_i \ge \mu_i/(1 + \bar\delta)`,

.. math::
    \dot W = -k_4\tilde V^T\hat M\tilde V
             + \sum_i(\tilde V_i\Delta_i - \kappa\rho_i^2\tilde V_i^2)
           \le -\alpha W + \frac{1}{2\kappa}, \qquad \alpha = \frac{2k_4}{1 + \bar\delta},

where :math:`\bar\delta = \max(\delta_m, (\delta_I\hat I + \delta_m\hat m d^2)/\hat\mu_2)`
bounds the relative error of each :math:`\mu_i`. By the comparison lemma

.. math::
    W(t) \le W(0)e^{-\alpha t} + W_\infty(1 - e^{-\alpha t}), \qquad
    W_\infty = \frac{1 + \bar\delta}{4 k_4 \kappa},

for every admissible plant and disturbance (:meth:`RobustDamping.energy_bound`): the velocity
error is uniformly ultimately bounded, with a bound on :math:`W` proportional to
:math:`1/\kappa`, so :math:`|\tilde V_i| \le \sqrt{2W_\infty/\mu_i} \propto 1/\sqrt\kappa`.
The tracking errors follow by a cascade: :math:`\dot V_1 = \dot V_1|_{V = V_c} + g(e)^T\tilde V`
(for Eq. (14), :math:`g = (e_1, \sin e_3/k_y)` and :math:`\dot V_1|_{V = V_c}` is Eq. (18)), and
the kinematic loop is locally exponentially stable for a reference with :math:`v_r` bounded
away from 0, so it is locally input-to-state stable in :math:`\tilde V`: the tracking error is
ultimately bounded by a gain times :math:`\sqrt{2W_\infty/\mu}`, and goes to zero as
:math:`\kappa \to \infty`. Plain backstepping (:math:`\kappa = 0`) under the same
:math:`\Delta` has only :math:`\dot W \le -\alpha W + |\tilde V||\Delta|`: a velocity
error of order :math:`|\Delta|/(k_4\hat\mu)`, which only a larger :math:`k_4` shrinks.

Numerics. The damping gain :math:`\kappa\rho_i^2/\hat\mu_i` (1/s) grows with the square of
:math:`\dot V_c`, largest at start-up (about :math:`230\kappa` 1/s on the paper's circle from
its start), so a fixed step must resolve it (RK4: :math:`\Delta t\,(k_4 + \kappa\rho^2/\hat\mu)
\lesssim 2.8`); the torque peak grows with it too. :math:`\rho` is Lipschitz but not smooth
where :math:`\dot v_c, \dot w_c, v, w` cross zero, which lowers RK4's order there.

References
----------
.. [1] Z. Lin and A. A. Goldenberg, "Robust damping control of wheeled mobile robots", Proc.
   IEEE ICRA 2000, pp. 2919-2924.
.. [2] M. Krstić, I. Kanellakopoulos and P. Kokotović, *Nonlinear and Adaptive Control
   Design*, Wiley, 1995, Section 2.5 (nonlinear damping).
.. [3] R. Fierro and F. L. Lewis, "Control of a nonholonomic mobile robot: backstepping
   kinematics into dynamics", J. Robotic Systems 14(3), 1997, pp. 149-163.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from nonholo._validation import as_param, check_param, set_positive_params
from nonholo.controllers.base import (
    KinematicController,
    TorqueController,
    TorqueOutput,
    check_parts,
)
from nonholo.kernels.builder import Builder, compiled_method, copy2
from nonholo.kernels.jit import kernel
from nonholo.models.platform import Platform
from nonholo.references.base import RefSample

__all__ = ["RobustDamping", "uncertainty_bound"]

#: The declared bounds every robust controller of nonholo takes, with their rules.
BOUND_FIELDS = ("mass_uncertainty", "inertia_uncertainty", "friction_bound", "disturbance_bound")


def check_bounds(obj: object) -> None:
    """Validate the declared bounds of a frozen dataclass (:data:`BOUND_FIELDS`).

    Relative uncertainties must lie in [0, 1) (a plant with a non-positive mass or inertia is
    not admissible); the friction and disturbance bounds must be >= 0. All finite.
    """
    for name in BOUND_FIELDS:
        value = as_param(name, getattr(obj, name))
        check_param(name, value, lambda a: a >= 0, "must be >= 0")
        if name.endswith("uncertainty"):
            check_param(
                name, value, lambda a: a < 1, "must be < 1 (a fraction of the model's value)"
            )
        object.__setattr__(obj, name, value)


def _col(a: float | np.ndarray) -> float | np.ndarray:
    """A per-robot parameter as a column against (..., 2) arrays."""
    return np.asarray(a)[..., None]


def uncertainty_bound(
    model: Platform,
    V: np.ndarray,
    V_c_dot: np.ndarray,
    mass_uncertainty: float | np.ndarray,
    inertia_uncertainty: float | np.ndarray,
    friction_bound: float | np.ndarray,
    disturbance_bound: float | np.ndarray,
) -> np.ndarray:
    r"""Componentwise bound :math:`\rho(V, \dot V_c)` of the model error :math:`\Delta`.

    See the module docstring for :math:`\Delta` and the formula; every term is the declared
    bound times the magnitude of the quantity it multiplies in Eq. (8).

    Parameters
    ----------
    model : Platform
        The nominal model (its masses, geometry and model kind).
    V, V_c_dot : ndarray, shape (..., 2)
        Measured velocity and the rate of the velocity command.
    mass_uncertainty, inertia_uncertainty : float or ndarray
        :math:`\delta_m, \delta_I`: relative bounds on the plant's mass and inertia.
    friction_bound : float or ndarray
        :math:`\bar f`: bound on the unmodelled viscous wheel friction (N m s/rad).
    disturbance_bound : float or ndarray
        :math:`\bar d`: bound on each wheel's torque disturbance (N m).

    Returns
    -------
    ndarray, shape (..., 2)
        :math:`(\rho_1, \rho_2)` in N and N m.

    Examples
    --------
    >>> import nonholo as nh
    >>> model = nh.Platform(nh.PlatformParams(mass=10.0, wheel_radius=2.0, half_track=0.5))
    >>> uncertainty_bound(model, np.zeros(2), np.array([1.0, 0.0]), 0.1, 0.0, 0.0, 1.0)
    array([2. , 0.5])
    """
    V = np.asarray(V, dtype=float)
    V_c_dot = np.asarray(V_c_dot, dtype=float)
    p = model.params
    v, w = V[..., 0], V[..., 1]
    dm = mass_uncertainty * p.mass  # bound on |m - m_hat|
    d = p.com_offset
    rw, R = p.wheel_radius, p.half_track  # rho, R of Eq. (8)
    friction = 2.0 * friction_bound / rw**2
    rho1 = dm * np.abs(V_c_dot[..., 0]) + friction * np.abs(v) + 2.0 * disturbance_bound / rw
    rho2 = (
        (inertia_uncertainty * p.inertia + dm * d**2) * np.abs(V_c_dot[..., 1])
        + friction * R**2 * np.abs(w)
        + 2.0 * R * disturbance_bound / rw
    )
    if model.model == "physical":  # Cbar V = m d (-w^2, v w); zero for the paper model
        rho1 = rho1 + dm * np.abs(d) * w * w
        rho2 = rho2 + dm * np.abs(d) * np.abs(v * w)
    return np.stack([rho1, rho2], axis=-1)


def declared_bound(ctrl: Any, V: np.ndarray, V_c_dot: np.ndarray) -> np.ndarray:
    """:func:`uncertainty_bound` with a robust controller's ``model`` and its declared bounds.

    ``ctrl`` has the fields of :data:`BOUND_FIELDS` (``RobustDamping``, ``SlidingMode``).
    """
    return uncertainty_bound(ctrl.model, V, V_c_dot, *(getattr(ctrl, n) for n in BOUND_FIELDS))


def pack_declared_bound(b: Builder, ctrl: Any) -> int:
    """Pack the coefficients of :func:`declared_bound` for :func:`declared_bound_kernel`.

    Seven rows, each the product :func:`uncertainty_bound` forms before multiplying by a
    velocity (the same expressions, so the same values): ``dm``, ``dm d^2 + dI I``, the
    friction factor and it times ``R^2``, the two disturbance terms and ``dm |d|`` (zero for
    the paper model, whose ``Cbar`` is zero).
    """
    p = ctrl.model.params
    dm = ctrl.mass_uncertainty * p.mass
    d = p.com_offset
    rw, R = p.wheel_radius, p.half_track
    friction = 2.0 * ctrl.friction_bound / rw**2
    coriolis = dm * np.abs(d) if ctrl.model.model == "physical" else 0.0 * dm
    return b.params(
        dm,
        ctrl.inertia_uncertainty * p.inertia + dm * d**2,
        friction,
        friction * R**2,
        2.0 * ctrl.disturbance_bound / rw,
        2.0 * R * ctrl.disturbance_bound / rw,
        coriolis,
    )


def relative_mass_error(
    model: Platform, mass_uncertainty: float | np.ndarray, inertia_uncertainty: float | np.ndarray
) -> np.ndarray:
    r""":math:`\bar\delta`: the largest relative error of the reduced inertias :math:`\mu_i`.

    :math:`\max(\delta_m, (\delta_I\hat I + \delta_m\hat m d^2)/\hat\mu_2)`, shape () or (N,).
    """
    p = model.params
    mu2 = model.reduced_mass_matrix(np.zeros(3))[..., 1, 1]
    return np.maximum(
        mass_uncertainty,
        (inertia_uncertainty * p.inertia + mass_uncertainty * p.mass * p.com_offset**2) / mu2,
    )


@dataclass(frozen=True, eq=False)
class RobustDamping(TorqueController):
    """Backstepping on the nominal model plus nonlinear damping from declared bounds.

    Parameters
    ----------
    kinematic : KinematicController
        The velocity law to follow (e.g. :class:`~nonholo.controllers.VelocityGain`).
    model : Platform
        The controller's nominal model of the plant.
    k4 : float or ndarray
        Velocity-error gain (1/s), > 0.
    kappa : float or ndarray
        Nonlinear damping gain (1/W), > 0: the ultimate bound of
        :math:`\\tfrac12\\tilde V^T\\bar M\\tilde V` is :math:`(1 + \\bar\\delta)/(4 k_4\\kappa)`.
    mass_uncertainty, inertia_uncertainty : float or ndarray
        Declared relative bounds :math:`\\delta_m, \\delta_I` on the plant's mass and inertia
        (fractions of the model's values), in [0, 1).
    friction_bound : float or ndarray
        Declared bound on the unmodelled viscous wheel friction (N m s/rad), >= 0.
    disturbance_bound : float or ndarray
        Declared bound on each wheel's torque disturbance (N m), >= 0.

    Examples
    --------
    >>> import nonholo as nh
    >>> plant = nh.Platform(nh.PlatformParams())
    >>> ctrl = RobustDamping(nh.controllers.VelocityGain(), model=plant, k4=10.0, kappa=2.0,
    ...                      mass_uncertainty=0.3, inertia_uncertainty=0.3, disturbance_bound=5.0)
    >>> round(float(ctrl.energy_bound()), 6)  # J: the ultimate bound of V~' Mbar V~ / 2
    0.01625
    """

    kinematic: KinematicController
    model: Platform
    k4: float | np.ndarray = 10.0
    kappa: float | np.ndarray = 1.0
    mass_uncertainty: float | np.ndarray = 0.3
    inertia_uncertainty: float | np.ndarray = 0.3
    friction_bound: float | np.ndarray = 0.0
    disturbance_bound: float | np.ndarray = 1.0

    def __post_init__(self) -> None:
        check_parts(self.kinematic, self.model)
        set_positive_params(self, ("k4", "kappa"))
        check_bounds(self)

    def bound(self, V: np.ndarray, V_c_dot: np.ndarray) -> np.ndarray:
        """:func:`uncertainty_bound` with this controller's model and declared bounds."""
        return declared_bound(self, V, V_c_dot)

    def decay_rate(self) -> np.ndarray:
        r""":math:`\alpha = 2k_4/(1 + \bar\delta)` (1/s), the guaranteed decay rate of ``W``."""
        delta = relative_mass_error(self.model, self.mass_uncertainty, self.inertia_uncertainty)
        return 2.0 * np.asarray(self.k4) / (1.0 + delta)

    def energy_bound(self) -> np.ndarray:
        r""":math:`W_\infty = (1 + \bar\delta)/(4 k_4\kappa)` (J), the ultimate bound of ``W``.

        ``W`` is :math:`\tfrac12\tilde V^T\bar M\tilde V` with the plant's :math:`\bar M`; the
        bound holds for every plant and disturbance inside the declared bounds.
        """
        return 1.0 / (2.0 * np.asarray(self.kappa) * self.decay_rate())

    def output(
        self, t: float, q: np.ndarray, V: np.ndarray, z: np.ndarray, ref: RefSample
    ) -> TorqueOutput:
        """Backstepping torques plus the damping term :math:`\\kappa\\rho^2\\tilde V`."""
        V = np.asarray(V, dtype=float)
        V_c, V_c_dot = self.kinematic.command_rate(t, q, V, ref, self.model.com_offset)
        V_err = V_c - V
        rho = self.bound(V, V_c_dot)
        mu = self.model.reduced_mass_matrix(np.zeros(3))  # Mbar_hat, constant and diagonal
        mu_hat = np.stack([mu[..., 0, 0], mu[..., 1, 1]], axis=-1)
        damping = _col(self.kappa) * rho**2 * V_err / mu_hat
        tau = self.model.inverse_dynamics(q, V, V_c_dot + _col(self.k4) * V_err + damping)
        return TorqueOutput(tau, V_c, np.zeros((*tau.shape[:-1], 0)))

    # ------------------------------------------------------------------ compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> RobustDamping:
        """Random gains and bounds for n robots, a random law and model, for the form tests."""
        from nonholo.controllers.velocity_gain import VelocityGain

        return cls(
            VelocityGain.example(rng, n), Platform.example(rng, n),
            k4=rng.uniform(2, 20, n), kappa=rng.uniform(0.1, 5, n),
            mass_uncertainty=rng.uniform(0, 0.5, n), inertia_uncertainty=rng.uniform(0, 0.5, n),
            friction_bound=rng.uniform(0, 0.2, n), disturbance_bound=rng.uniform(0, 3, n),
        )  # fmt: skip

    def compile_output(self, b: Builder) -> Callable[[str, int, int, int], None] | None:
        """Compiled twin of :meth:`output`: ``emit(t, x, ref, out)`` writes ``tau, V_c``.

        None when the velocity law or the model has no compiled form, or when a subclass
        overrides :meth:`bound` without it (the numpy path runs).
        """
        rate = compiled_method(self.kinematic, "compile_command_rate", "command_rate")
        inverse = compiled_method(self.model, "compile_inverse_dynamics", "inverse_dynamics")
        own = compiled_method(self, "compile_output", "output", "bound")
        if rate is None or inverse is None or own is None:
            return None
        emit_rate = rate(b, self.model.com_offset)
        emit_inverse = inverse(b)
        mu = self.model.reduced_mass_matrix(np.zeros(3))  # Mbar_hat, as output
        gains = b.params(self.k4, self.kappa, mu[..., 0, 0], mu[..., 1, 1])
        bound = pack_declared_bound(b, self)
        s = b.scratch(4)  # V_c, then V_c_dot overwritten by the commanded acceleration

        def emit(t: str, x: int, ref: int, out: int) -> None:
            emit_rate(t, x, x + 3, ref, s)
            b.call(_damped_acceleration, x + 3, s, gains, bound)
            emit_inverse(x, x + 3, s + 2, out)
            b.call(copy2, s, out + 2)

        return emit


# ---------------------------------------------------------------------- compiled forms
# Rows of pack_declared_bound, relative to its first row.
_B_DM, _B_DI, _B_F, _B_FR2, _B_D1, _B_D2, _B_MD = range(7)


@kernel
def declared_bound_kernel(W, j, V, V_c_dot, pb):
    """``uncertainty_bound`` of robot j: ``(rho1, rho2)`` from the rows of pack_declared_bound."""
    v, w = W[V, j], W[V + 1, j]
    rho1 = W[pb + _B_DM, j] * abs(W[V_c_dot, j]) + W[pb + _B_F, j] * abs(v) + W[pb + _B_D1, j]
    rho2 = (
        W[pb + _B_DI, j] * abs(W[V_c_dot + 1, j])
        + W[pb + _B_FR2, j] * abs(w)
        + W[pb + _B_D2, j]
    )
    md = W[pb + _B_MD, j]  # Cbar V = m d (-w^2, v w); zero for the paper model
    return rho1 + md * w * w, rho2 + md * abs(v * w)


@kernel
def _damped_acceleration(W, j, V, s, g, pb):
    """``V_c_dot + k4 V~ + kappa rho^2 V~ / mu_hat`` into rows ``s + 2, s + 3``.

    V_c at ``s``, V_c_dot at ``s + 2``; ``g``: k4, kappa, mu_hat (2 rows).
    """
    k4, kappa = W[g, j], W[g + 1, j]
    e1, e2 = W[s, j] - W[V, j], W[s + 1, j] - W[V + 1, j]  # V~ = V_c - V
    rho1, rho2 = declared_bound_kernel(W, j, V, s + 2, pb)
    damping1 = kappa * (rho1 * rho1) * e1 / W[g + 2, j]  # kappa rho^2 V~ / mu_hat
    damping2 = kappa * (rho2 * rho2) * e2 / W[g + 3, j]
    W[s + 2, j] = W[s + 2, j] + k4 * e1 + damping1
    W[s + 3, j] = W[s + 3, j] + k4 * e2 + damping2
