r"""Adaptive backstepping: the torque loop of Fig. 2 with online estimates of m, I, f and c.

Inputs
    measured ``q``, ``V``; the reference sample; the controller state ``z = theta_hat``.
Outputs
    wheel torques ``tau``; the followed command ``V_c``; ``theta_hat_dot``.
States
    ``theta_hat = (m_hat, I_hat, f_hat, c_hat)``: estimates of the plant's ``mass`` (kg),
    ``inertia`` (kg m^2, in the sense of the controller model's ``model`` reading), viscous
    wheel ``friction`` (N m s/rad) and Coulomb wheel friction ``coulomb`` (N m); they start at
    the controller model's values.
Parameters
    the kinematic law, the controller's platform model (its geometry ``com_offset``,
    ``wheel_radius``, ``half_track`` and the Coulomb smoothing width ``coulomb_width`` are
    taken as known; its ``mass``, ``inertia``, ``friction``, ``coulomb`` are the initial
    estimates), ``k4 > 0`` (1/s), adaptation gains ``adaptation_gains`` (:math:`\Gamma`), the
    declared bounds on the true parameters and the width ``margin`` of the projection layer.

Linear parametrisation of Eq. (8)
---------------------------------
With :math:`\bar B\tau = u` and the wheel friction
:math:`\tau_{f,i} = f\dot\varphi_i + c\tanh(\dot\varphi_i/\epsilon)` (``friction``, ``coulomb``,
``coulomb_width`` :math:`= \epsilon`; :class:`~nonholo.models.Platform`), whose projection is
:math:`\bar F = \bar B\tau_f(\bar B^T V) = f\,\bar B\bar B^T V + c\,\bar B\tanh(\bar B^T V/\epsilon)`,
the reduced dynamics :math:`\bar M\dot V + \bar C V + \bar F = \bar B\tau` of both model
readings are linear in :math:`\theta = (m, I, f, c)` once the width :math:`\epsilon` is known:
for any "acceleration" :math:`a`,

.. math::
    \bar M a + \bar C V + \bar F = Y(V, a)\,\theta, \qquad
    Y_\mathrm{physical} = \begin{bmatrix}
        a_1 - d w^2 & 0 & 2v/\rho^2 & (s_1 + s_2)/\rho \\
        d^2 a_2 + d v w & a_2 & 2R^2 w/\rho^2 & R(s_1 - s_2)/\rho \end{bmatrix},
    \qquad
    Y_\mathrm{paper} = \begin{bmatrix}
        a_1 & 0 & 2v/\rho^2 & (s_1 + s_2)/\rho \\
        -d^2 a_2 & a_2 & 2R^2 w/\rho^2 & R(s_1 - s_2)/\rho \end{bmatrix},

with :math:`s_{1,2} = \tanh((v \pm R w)/(\rho\epsilon))`, the smoothed signs of the right and
left wheel speeds :math:`\bar B^T V`: the fourth column is :math:`\bar B\tanh(\bar B^T V/\epsilon)`.

:math:`\bar M = \mathrm{diag}(m, I \pm m d^2)` depends on :math:`\theta` through its yaw entry
(``Platform._reduced_inertia``): ``I + m d^2`` for the physical reading (I about the COM,
parallel-axis theorem), ``I - m d^2`` for the paper's (I about the tracked point). Both are
linear in (m, I), so the mass column carries :math:`\pm d^2 a_2`, and the physical model's
Coriolis terms :math:`m d(-w^2, v w)` sit in the mass column too. The identity
:math:`Y\theta = \bar M a + \bar C V + \bar F` (Coulomb term included) is checked symbolically
against the sympy derivation of :mod:`nonholo.models.symbolic` for both models (tests).

The width :math:`\epsilon` is the controller model's ``coulomb_width``, taken as known (it
enters :math:`Y` nonlinearly). A plant whose width differs leaves a model error
:math:`c\,\bar B(\tanh(\bar B^T V/\epsilon_\mathrm{plant}) - \tanh(\bar B^T V/\epsilon))`, which
vanishes exponentially in the wheel speeds far from rest (both factors tend to the sign) and
acts as a bounded disturbance near it (the mean-square bound below covers it).

Control and adaptation
----------------------
With :math:`\tilde V = V_c - V` and :math:`a = \dot V_c + k_4\tilde V` (the exact
:math:`\dot V_c` of the kinematic law, as in :class:`~nonholo.controllers.Backstepping`),

.. math::
    \tau = \bar B^{-1} Y(V, a)\,\hat\theta, \qquad
    \dot{\hat\theta} = \mathrm{Proj}\big(\Gamma Y(V, a)^T \tilde V\big),

the certainty-equivalence computed torque (with :math:`\hat\theta = \theta` it is
``Backstepping``'s torque exactly). Substituting into Eq. (8), with
:math:`\tilde\theta = \theta - \hat\theta`,

.. math::
    \bar M\dot{\tilde V} = -k_4\bar M\tilde V + Y(V, a)\,\tilde\theta.

Stability (Slotine & Li 1987; Krstić, Kanellakopoulos & Kokotović 1995; Ioannou & Sun 1996)
---------------------------------------------------------------------------------------------
Take :math:`W = H(e) + \tfrac12\tilde V^T\bar M\tilde V + \tfrac12\tilde\theta^T\Gamma^{-1}
\tilde\theta` with the velocity-gain law's :math:`H` of Eq. (15) (true :math:`\bar M`, constant,
positive definite). Along the closed loop the velocity error enters Eq. (18) as
:math:`\dot H = -k_1 e_1^2 - (k_2/k_y) v_r\sin^2 e_3 + e_1\tilde v_1 + (\sin e_3/k_y)\tilde v_2`
(Eq. (13) with :math:`V = V_c - \tilde V`), the :math:`Y\tilde\theta` term cancels against the
adaptation law, and the projection adds a non-positive term (below), so

.. math::
    \dot W \le -\tfrac{k_1}{2}e_1^2 - \tfrac{k_2 v_r}{2k_y}\sin^2 e_3
    - \Big(k_4\lambda_\min(\bar M) - \max\big(\tfrac{1}{2k_1},
    \tfrac{1}{2k_y k_2 v_{r,\min}}\big)\Big)|\tilde V|^2

by Young's inequality on the two cross terms. Under the gain condition
:math:`k_4\lambda_\min(\bar M) > \max(1/(2k_1), 1/(2k_y k_2 v_{r,\min}))` (``v_r`` bounded away
from zero, as Eq. (18) needs anyway; at the package defaults the left side is 50/s and the right
0.25/s) :math:`W` is non-increasing, every signal is bounded (projection keeps
:math:`\hat\theta` bounded), and Barbalat's lemma gives :math:`e_1, \sin e_3, \tilde V \to 0`,
then :math:`e_2 \to 0` as for Eq. (18). The torque-loop part alone obeys
:math:`\tfrac{d}{dt}(\tfrac12\tilde V^T\bar M\tilde V + \tfrac12\tilde\theta^T\Gamma^{-1}\tilde\theta)
= -k_4\tilde V^T\bar M\tilde V` whenever the projection is inactive (tested along runs). With a
torque disturbance :math:`\bar B d(t)`, :math:`|\bar B d| \le \delta`, the same function gives
the mean-square bound
:math:`\frac1T\int_0^T \tilde V^T\bar M\tilde V\,dt \le \frac{2W_0}{k_4 T} +
\frac{\delta^2}{k_4^2\lambda_\min(\bar M)}` (tested), where :math:`W_0` is the torque-loop part
at t = 0.

Parameter convergence: :math:`\tilde\theta \to 0` when :math:`Y` is persistently exciting,
:math:`\int_t^{t+T_0} Y^T Y\,ds \ge \alpha I` for some :math:`T_0, \alpha > 0`. On the
converged motion :math:`a \to \dot V_r`, :math:`V \to V_r`, so this asks that
:math:`(\dot v_r, v_r)` and :math:`(\dot w_r, w_r)` be linearly independent over every window:
a figure eight (speed and yaw rate oscillate) excites all four parameters (the Coulomb column
is nearly constant, :math:`(2/\rho, 0)` while both wheels turn forward, and the friction column
is proportional to the varying :math:`V_r`, so the two separate); a circle at constant speed
does not (:math:`\dot V_r = 0`: the four columns are constant vectors in
:math:`\mathbb{R}^2`, and only two combinations of the parameters are identifiable). The
velocity error still tends to zero on the circle (Barbalat's lemma needs no excitation): the
steady-state error :math:`\tilde v = 2c/(\rho m k_4)` that ``Backstepping`` leaves when its
model ignores the plant's Coulomb friction is removed (tested).

Projection onto the declared box
--------------------------------
The declared bounds :math:`[\theta_{\min}, \theta_{\max}]` are prior knowledge of the **true**
parameters. Componentwise (:math:`\Gamma` = ``diag(adaptation_gains)``), with layer width
:math:`\delta_i = \mathrm{margin}\,(\theta_{\max,i} - \theta_{\min,i})` and the update
:math:`r = \Gamma Y^T\tilde V`, Krstić et al.'s smooth projection (1995, Appendix E) for a box is

.. math::
    \mathrm{Proj}(r)_i = \begin{cases}
        (1 - c_i)\, r_i, & \hat\theta_i > \theta_{\max,i},\ r_i > 0,
            \quad c_i = (\hat\theta_i - \theta_{\max,i})/\delta_i \\
        (1 - c_i)\, r_i, & \hat\theta_i < \theta_{\min,i},\ r_i < 0,
            \quad c_i = (\theta_{\min,i} - \hat\theta_i)/\delta_i \\
        r_i & \text{otherwise.} \end{cases}

It is locally Lipschitz, keeps :math:`\hat\theta` in the enlarged box
:math:`[\theta_{\min} - \delta, \theta_{\max} + \delta]` (:attr:`AdaptiveBackstepping.estimate_box`;
the outward rate vanishes on its faces), and, because the true :math:`\theta` lies in the
declared box, adds :math:`\tilde\theta^T\Gamma^{-1}(r - \mathrm{Proj}(r)) =
\sum_i c_i\tilde\theta_i r_i/\gamma_i \le 0` to :math:`\dot W` (the sum runs over the scaled
components: where :math:`r_i > 0` is scaled, :math:`\hat\theta_i > \theta_{\max,i} \ge \theta_i`,
so :math:`\tilde\theta_i < 0`, and conversely at the lower bound).
Krstić et al. clip :math:`c_i` at 1; it is clipped at 2 here, which changes nothing on the
invariant box (where :math:`c_i \le 1`) and makes the box attractive for the discretised flow:
a step that lands just outside is pulled back, at most as fast as it was pushed, instead of
held there.

References
----------
.. [1] M. Krstić, I. Kanellakopoulos and P. Kokotović, *Nonlinear and Adaptive Control Design*,
   Wiley, 1995 (adaptive backstepping; Appendix E, parameter projection).
.. [2] P. A. Ioannou and J. Sun, *Robust Adaptive Control*, Prentice Hall, 1996, Sec. 4.4
   (adaptive laws with projection) and Ch. 8 (robust adaptive laws).
.. [3] R. Fierro and F. L. Lewis, "Control of a nonholonomic mobile robot: backstepping
   kinematics into dynamics", J. Robotic Systems 14(3), 1997, pp. 149-163.
.. [4] J.-J. E. Slotine and W. Li, "On the adaptive control of robot manipulators", Int. J.
   Robotics Research 6(3), 1987, pp. 49-59.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from nonholo._validation import as_param, check_param, check_vector, show
from nonholo.controllers.base import (
    KinematicController,
    TorqueController,
    TorqueOutput,
    check_parts,
)
from nonholo.kernels.builder import Builder, compiled_method, copy2
from nonholo.kernels.jit import kernel
from nonholo.kernels.mathlib import tanh
from nonholo.models.params import PlatformParams
from nonholo.models.platform import Platform
from nonholo.references.base import RefSample

__all__ = ["PARAMETERS", "AdaptiveBackstepping", "regressor_entries"]

#: The estimated parameters, in the order of ``theta`` (and of the controller state ``z``).
PARAMETERS = ("mass", "inertia", "friction", "coulomb")


def regressor_entries(
    model: str,
    V: Any,
    a: Any,
    com_offset: Any,
    wheel_radius: Any,
    half_track: Any,
    coulomb_width: Any,
    tanh: Callable[[Any], Any] = np.tanh,
) -> tuple[tuple[Any, Any, Any, Any], tuple[Any, Any, Any, Any]]:
    r"""The two rows of :math:`Y(V, a)` with :math:`Y\theta = \bar M a + \bar C V + \bar F`.

    Plain arithmetic and ``tanh`` only, so the same function serves numpy arrays (the
    controller) and sympy symbols (the test that checks it against the derivation, with
    ``tanh=sympy.tanh``).

    Parameters
    ----------
    model : {"physical", "paper"}
        The platform reading (see :class:`~nonholo.models.Platform`).
    V, a : sequence of 2
        ``(v, w)`` and the acceleration ``(a1, a2)`` the torque is computed for.
    com_offset, wheel_radius, half_track :
        The known geometry ``d``, ``rho``, ``R``.
    coulomb_width :
        The known smoothing width :math:`\epsilon` (rad/s) of the Coulomb friction.
    tanh : callable
        The hyperbolic tangent to use (``numpy.tanh``; ``sympy.tanh`` for symbols).

    Returns
    -------
    tuple of two 4-tuples
        ``Y[0]``, ``Y[1]``: the columns multiply ``(mass, inertia, friction, coulomb)``.
    """
    v, w = V[0], V[1]
    a1, a2 = a[0], a[1]
    d, rho, R = com_offset, wheel_radius, half_track
    kv, kw = 2 * v / rho**2, 2 * R**2 * w / rho**2  # f Bbar Bbar^T V = f * (kv, kw), Eq. (8)
    # c Bbar tanh(Bbar^T V / eps) = c * (cv, cw): wheel speeds (v +- R w) / rho, right and left
    s1 = tanh((v + R * w) / (rho * coulomb_width))
    s2 = tanh((v - R * w) / (rho * coulomb_width))
    cv, cw = (s1 + s2) / rho, R * (s1 - s2) / rho
    if model == "physical":
        # Mbar = diag(m, I + m d^2), Cbar V = m d (-w^2, v w)
        return (a1 - d * w**2, 0 * a2, kv, cv), (d**2 * a2 + d * v * w, a2, kw, cw)
    # paper: Mbar = diag(m, I - m d^2), Cbar = 0
    return (a1, 0 * a2, kv, cv), (-(d**2) * a2, a2, kw, cw)


def _bounds(name: str, value: Any, default: tuple[float, float], lower: float) -> np.ndarray:
    """``value`` (or ``default``) as finite ``(lo, hi)`` with ``lower <= lo < hi``."""
    b = check_vector(name, default if value is None else value, 2)
    if b.ndim != 1:
        raise ValueError(f"{name} has shape {b.shape}: must be (min, max)")
    lo, hi = float(b[0]), float(b[1])
    if not lo < hi:
        raise ValueError(f"{name} = ({show(lo)}, {show(hi)}): min must be < max")
    if lo < lower:
        rule = "> 0" if lower > 0 else f">= {show(lower)}"
        raise ValueError(f"{name} = ({show(lo)}, {show(hi)}): min must be {rule}")
    b.setflags(write=False)
    return b


@dataclass(frozen=True, eq=False)
class AdaptiveBackstepping(TorqueController):
    r"""Backstepping torque loop with projected online estimates of mass, inertia and frictions.

    See the module docstring for the regressor, the laws and the Lyapunov argument.

    Parameters
    ----------
    kinematic : KinematicController
        The velocity law to follow (e.g. :class:`~nonholo.controllers.VelocityGain`).
    model : Platform
        The controller's model: its geometry and ``coulomb_width`` are taken as known, its
        ``mass``, ``inertia``, ``friction`` and ``coulomb`` are the initial estimates (each must
        lie in its bounds). Its ``model`` reading ("physical" or "paper") fixes the meaning of
        ``inertia``.
    k4 : float or ndarray
        Velocity-error gain (1/s), > 0; per robot as an array.
    adaptation_gains : sequence of 4 floats
        Adaptation gains for (mass, inertia, friction, coulomb), > 0, in (parameter unit)^2 / J
        (since :math:`\theta^T Y^T\tilde V` is a power). Default (1, 1, 1, 1): slow, so that
        the paper's start-up step (900 N m) moves the estimates by tens of percent, not across
        the box; identification runs use larger gains scaled to the regressor's columns. Four
        are required: a three-gain tuple from before the Coulomb estimate is refused with a
        message, rather than given a Coulomb gain it was not tuned with.
    mass_bounds, inertia_bounds, friction_bounds, coulomb_bounds : (min, max), optional
        Declared bounds on the true parameters, min < max; mass and inertia min > 0, friction
        and coulomb min >= 0. Defaults: (0.5, 2) times the model's value (its smallest and
        largest over a batch) for mass and inertia; (0, max(2 f, 1)) N m s/rad for friction;
        (0, max(2 c, 1)) N m for coulomb. The compensation ``c_hat tanh(phi_dot / w_c)`` is
        as steep at rest as the plant's own Coulomb term, so the fixed-step condition of
        :class:`~nonholo.models.params.PlatformParams` (``dt * 2 c / (w_c rho^2 m)`` well
        below 2.8) applies with ``c`` the top of the estimate box.
    margin : float
        Width of the projection layer as a fraction of each box width, in (0, 1] [0.1]: the
        estimates stay within ``margin`` box widths of the declared bounds.

    Raises
    ------
    ValueError
        For a non-positive gain, bounds with min >= max (or a negative lower bound), or a
        model whose value lies outside its bounds; naming the field, the value and the rule.

    Examples
    --------
    >>> import nonholo as nh
    >>> plant = nh.Platform(nh.PlatformParams(mass=10.0, inertia=5.0))
    >>> guess = nh.Platform(nh.PlatformParams(mass=8.0, inertia=6.0))
    >>> ctrl = AdaptiveBackstepping(nh.controllers.VelocityGain(), model=guess, k4=5.0)
    >>> ctrl.initial_state(None)
    array([8., 6., 0., 0.])
    >>> res = nh.simulate(plant, ctrl, nh.references.FigureEight(period=8.0),
    ...                   q0=(0.0, 0.0, 0.0), t_final=1.0, dt=1e-2, fast=False)
    >>> sorted(ctrl.estimates(res))
    ['coulomb', 'friction', 'inertia', 'mass']
    """

    kinematic: KinematicController
    model: Platform
    k4: float | np.ndarray = 10.0
    adaptation_gains: tuple[float, float, float, float] | np.ndarray = (1.0, 1.0, 1.0, 1.0)
    mass_bounds: tuple[float, float] | np.ndarray | None = None
    inertia_bounds: tuple[float, float] | np.ndarray | None = None
    friction_bounds: tuple[float, float] | np.ndarray | None = None
    coulomb_bounds: tuple[float, float] | np.ndarray | None = None
    margin: float = 0.1

    n_states: ClassVar[int] = len(PARAMETERS)

    def __post_init__(self) -> None:
        check_parts(self.kinematic, self.model)
        k4 = as_param("k4", self.k4)
        check_param("k4", k4, lambda a: a > 0, "must be > 0")
        object.__setattr__(self, "k4", k4)
        n = len(PARAMETERS)
        names = ", ".join(PARAMETERS)
        try:
            gamma = check_vector("adaptation_gains", self.adaptation_gains, n)
        except ValueError as exc:
            raise ValueError(f"{exc} ({names})") from None
        if gamma.ndim != 1:
            raise ValueError(
                f"adaptation_gains has shape {gamma.shape}: must be {n} gains ({names})"
            )
        for name, g in zip(PARAMETERS, gamma, strict=True):
            if not g > 0:
                raise ValueError(
                    f"adaptation_gains = {gamma.tolist()}: the {name} gain must be > 0"
                )
        gamma.setflags(write=False)
        object.__setattr__(self, "adaptation_gains", gamma)
        margin = as_param("margin", self.margin)
        check_param("margin", margin, lambda a: (a > 0) & (a <= 1), "must be in (0, 1]")
        if np.ndim(margin):
            raise ValueError("margin must be a scalar")
        object.__setattr__(self, "margin", margin)
        p = self.model.params
        m0, i0, f0, c0 = (np.atleast_1d(getattr(p, k)) for k in PARAMETERS)
        defaults = {
            "mass": (0.5 * m0.min(), 2.0 * m0.max()),
            "inertia": (0.5 * i0.min(), 2.0 * i0.max()),
            "friction": (0.0, max(2.0 * f0.max(), 1.0)),
            "coulomb": (0.0, max(2.0 * c0.max(), 1.0)),
        }
        tiny = np.nextafter(0.0, 1.0)
        lower = {"mass": tiny, "inertia": tiny, "friction": 0.0, "coulomb": 0.0}
        for name in PARAMETERS:
            field = f"{name}_bounds"
            b = _bounds(field, getattr(self, field), defaults[name], lower[name])
            object.__setattr__(self, field, b)
            value = np.atleast_1d(getattr(p, name))
            bad = np.flatnonzero((value < b[0]) | (value > b[1]))
            if bad.size:
                i = int(bad[0])
                where = f"[{i}]" if np.ndim(getattr(p, name)) else ""
                raise ValueError(
                    f"model {name}{where} = {show(float(value[i]))}: the initial estimate must lie in "
                    f"{field} = ({show(float(b[0]))}, {show(float(b[1]))})"
                )

    # ------------------------------------------------------------------ the box
    @property
    def gamma(self) -> np.ndarray:
        """The diagonal of :math:`\\Gamma` (``adaptation_gains``), shape (4,)."""
        return self.adaptation_gains  # type: ignore[return-value]

    @property
    def bounds(self) -> np.ndarray:
        """Declared bounds on the true ``(mass, inertia, friction, coulomb)``, shape (4, 2)."""
        return np.array([getattr(self, f"{name}_bounds") for name in PARAMETERS])

    @property
    def estimate_box(self) -> np.ndarray:
        """Where the estimates provably stay, shape (4, 2): the bounds widened by the layer.

        Proved for the flow; a fixed step keeps it while one step moves an estimate by less
        than a layer width (violent starts with fast adaptation need a small ``dt``).
        """
        b = self.bounds
        delta = self.margin * (b[:, 1] - b[:, 0])
        return np.column_stack([b[:, 0] - delta, b[:, 1] + delta])

    def project(self, theta_hat: np.ndarray, rate: np.ndarray) -> np.ndarray:
        """Krstić et al.'s smooth projection of an update ``rate`` at ``theta_hat``, (..., 4).

        See the module docstring; the scale factor of an outward component falls linearly
        from 1 on a declared bound to 0 one layer width outside it.
        """
        b = self.bounds
        delta = self.margin * (b[:, 1] - b[:, 0])
        over = (theta_hat - b[:, 1]) / delta
        under = (b[:, 0] - theta_hat) / delta
        # c clipped at 2 (not Krstić's 1): outside the invariant box, pull back (module doc)
        scale = np.where(
            (over > 0) & (rate > 0),
            np.maximum(1 - over, -1.0),
            np.where((under > 0) & (rate < 0), np.maximum(1 - under, -1.0), 1.0),
        )
        return scale * rate

    # ------------------------------------------------------------------ parameters
    @staticmethod
    def parameter_vector(params: PlatformParams) -> np.ndarray:
        """``theta = (mass, inertia, friction, coulomb)`` of a parameter set, (4,) or (N, 4)."""
        return np.stack(np.broadcast_arrays(*(getattr(params, k) for k in PARAMETERS)), axis=-1)

    def initial_state(self, batch: int | None) -> np.ndarray:
        """The initial estimates: the controller model's values, (4,) or (batch, 4)."""
        theta = self.parameter_vector(self.model.params).astype(float)
        if batch is None:
            return theta.copy()
        return np.broadcast_to(theta, (batch, self.n_states)).copy()

    def estimates(self, result: Any) -> dict[str, np.ndarray]:
        """The estimates of a run by name: ``{"mass": z[..., 0], ...}``, each ([N,] T).

        Parameters
        ----------
        result : SimResult
            A run of this controller (its ``z`` holds the estimates).
        """
        z = np.asarray(result.z)
        if z.shape[-1] != self.n_states:
            raise ValueError(
                f"result.z has {z.shape[-1]} columns: not a run of AdaptiveBackstepping "
                f"(which has {self.n_states})"
            )
        return {name: z[..., i] for i, name in enumerate(PARAMETERS)}

    def regressor(self, V: np.ndarray, a: np.ndarray) -> np.ndarray:
        r"""``Y(V, a)`` with :math:`Y\theta = \bar M a + \bar C V + \bar F`, shape (..., 2, 4)."""
        rows = self._entries(np.asarray(V, dtype=float), np.asarray(a, dtype=float))
        return np.stack([np.stack(np.broadcast_arrays(*row), axis=-1) for row in rows], axis=-2)

    def _entries(
        self, V: np.ndarray, a: np.ndarray
    ) -> tuple[tuple[Any, Any, Any, Any], tuple[Any, Any, Any, Any]]:
        """:func:`regressor_entries` at the controller's model (geometry and kind)."""
        p = self.model.params
        return regressor_entries(
            self.model.model,
            (V[..., 0], V[..., 1]),
            (a[..., 0], a[..., 1]),
            p.com_offset,
            p.wheel_radius,
            p.half_track,
            p.coulomb_width,
        )

    # ------------------------------------------------------------------ the law
    def output(
        self, t: float, q: np.ndarray, V: np.ndarray, z: np.ndarray, ref: RefSample
    ) -> TorqueOutput:
        """Certainty-equivalence torques and the projected adaptation rate."""
        p = self.model.params
        V_c, V_c_dot = self.kinematic.command_rate(t, q, V, ref, p.com_offset)
        k4 = np.asarray(self.k4)[..., None]
        err = V_c - V
        a = V_c_dot + k4 * err
        (y11, y12, y13, y14), (y21, y22, y23, y24) = self._entries(V, a)
        del y12  # the inertia does not enter the forward row
        m_hat, i_hat, f_hat, c_hat = z[..., 0], z[..., 1], z[..., 2], z[..., 3]
        u1 = y11 * m_hat + y13 * f_hat + y14 * c_hat  # Y theta_hat = Bbar tau
        u2 = y21 * m_hat + y22 * i_hat + y23 * f_hat + y24 * c_hat
        half = 0.5 * p.wheel_radius  # Bbar^-1 = (rho/2) [[1, 1/R], [1, -1/R]]
        tau = np.stack([half * (u1 + u2 / p.half_track), half * (u1 - u2 / p.half_track)], axis=-1)
        e1, e2 = err[..., 0], err[..., 1]
        g = self.adaptation_gains
        rate = np.stack(  # Gamma Y^T V_tilde
            [
                g[0] * (y11 * e1 + y21 * e2),
                g[1] * (y22 * e2),
                g[2] * (y13 * e1 + y23 * e2),
                g[3] * (y14 * e1 + y24 * e2),
            ],
            axis=-1,
        )
        return TorqueOutput(tau, V_c, self.project(z, rate))

    # ------------------------------------------------------------------ compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> AdaptiveBackstepping:
        """A random adaptive law for n robots, for the form tests.

        Per-robot ``k4`` and model (geometry, initial estimates, either reading); random
        gains, margin and boxes (shared by the robots, as the class takes them) so narrow
        that the generic test's random estimates fall below, inside and above them, beyond
        the layer too: every branch of the projection runs.
        """
        from nonholo.controllers.velocity_gain import VelocityGain

        model = Platform.example(rng, n)
        return cls(
            VelocityGain.example(rng, n),
            model,
            k4=rng.uniform(2, 20, n),
            adaptation_gains=rng.uniform(0.5, 50, 4),
            mass_bounds=(rng.uniform(0.01, 0.5), rng.uniform(15, 20)),
            inertia_bounds=(rng.uniform(0.01, 0.5), rng.uniform(8, 10)),
            friction_bounds=(0.0, rng.uniform(0.5, 0.7)),
            coulomb_bounds=(0.0, rng.uniform(1.0, 1.2)),
            margin=rng.uniform(0.02, 0.3),
        )

    def compile_output(self, b: Builder) -> Callable[[str, int, int, int], None] | None:
        """Compiled twin of :meth:`output`: ``emit(t, x, ref, out)`` writes ``tau, V_c, z_dot``.

        None when the velocity law has no compiled form, or when a subclass changed the
        regressor or the projection that :meth:`output` calls (the numpy path runs).
        """
        twins = ("output", "_entries", "regressor", "project")
        if compiled_method(self, "compile_output", *twins) is None:
            return None
        rate = compiled_method(self.kinematic, "compile_command_rate", "command_rate")
        if rate is None:
            return None
        p = self.model.params
        emit_rate = rate(b, p.com_offset)
        bounds = self.bounds
        delta = self.margin * (bounds[:, 1] - bounds[:, 0])  # as project
        rho, R, eps = p.wheel_radius, p.half_track, p.coulomb_width
        k = b.params(
            self.k4, p.com_offset, R, 1.0 / rho, 1.0 / R, 1.0 / (rho * eps), R / rho,
            *self.adaptation_gains, *bounds[:, 0], *bounds[:, 1], *(1.0 / delta), 0.5 * rho,
        )  # fmt: skip
        physical = int(self.model.model == "physical")
        s = b.scratch(4)  # V_c, V_c_dot

        def emit(t: str, x: int, ref: int, out: int) -> None:
            emit_rate(t, x, x + 3, ref, s)
            b.call(_adaptive_output, x + 3, x + 5, s, k, physical, out)
            b.call(copy2, s, out + 2)

        return emit


# ---------------------------------------------------------------------- compiled form
# Rows packed by AdaptiveBackstepping.compile_output, relative to its first row: k4, the
# geometry d, R, 1/rho, 1/R, 1/(rho eps), R/rho; then the gains, lower bounds, upper bounds and
# reciprocal layer widths, four rows each in the order of PARAMETERS; rho/2. Reciprocals, as
# Platform.pack's: a quotient in the robot loop costs about ten products (and differs by an ulp).
_K_K4, _K_D, _K_R, _K_INV_RHO, _K_INV_R, _K_INV_RHO_EPS, _K_R_RHO = 0, 1, 2, 3, 4, 5, 6
_K_GAMMA, _K_LO, _K_HI, _K_INV_DELTA, _K_HALF = 7, 11, 15, 19, 23


@kernel
def regressor_kernel(v, w, a1, a2, d, inv_rho, R, inv_rho_eps, R_rho, physical):
    """:func:`regressor_entries` of one robot: ``(y11, y12, y13, y14, y21, y22, y23, y24)``.

    Takes the reciprocals ``1/rho``, ``1/(rho eps)`` and ``R/rho`` (the packed rows).
    """
    i2 = inv_rho * inv_rho
    kv, kw = 2 * v * i2, 2 * (R * R) * w * i2  # Eq. (8)
    s1 = tanh((v + R * w) * inv_rho_eps)
    s2 = tanh((v - R * w) * inv_rho_eps)
    cv, cw = (s1 + s2) * inv_rho, (s1 - s2) * R_rho
    if physical:
        return a1 - d * (w * w), 0.0, kv, cv, (d * d) * a2 + d * v * w, a2, kw, cw
    return a1, 0.0, kv, cv, -(d * d) * a2, a2, kw, cw


@kernel
def _project(W, j, theta, rate, k, i):
    """``AdaptiveBackstepping.project`` of component i of robot j's update ``rate``."""
    inv_delta = W[k + _K_INV_DELTA + i, j]
    over = (theta - W[k + _K_HI + i, j]) * inv_delta
    under = (W[k + _K_LO + i, j] - theta) * inv_delta
    # c clipped at 2 (not Krstic's 1): outside the invariant box, pull back
    if (over > 0) & (rate > 0):
        c = 1 - over
        scale = -1.0 if c < -1.0 else c
    elif (under > 0) & (rate < 0):
        c = 1 - under
        scale = -1.0 if c < -1.0 else c
    else:
        scale = 1.0
    return scale * rate


@kernel
def _adaptive_output(W, j, V, z, s, k, physical, out):
    """``AdaptiveBackstepping.output`` of robot j given ``V_c, V_c_dot`` at ``s``: tau, z_dot."""
    k4, R, inv_R = W[k + _K_K4, j], W[k + _K_R, j], W[k + _K_INV_R, j]
    v, w = W[V, j], W[V + 1, j]
    e1, e2 = W[s, j] - v, W[s + 1, j] - w
    a1, a2 = W[s + 2, j] + k4 * e1, W[s + 3, j] + k4 * e2
    inv_rho, inv_rho_eps, R_rho = W[k + _K_INV_RHO, j], W[k + _K_INV_RHO_EPS, j], W[k + _K_R_RHO, j]
    y11, _, y13, y14, y21, y22, y23, y24 = regressor_kernel(
        v, w, a1, a2, W[k + _K_D, j], inv_rho, R, inv_rho_eps, R_rho, physical
    )
    m_hat, i_hat, f_hat, c_hat = W[z, j], W[z + 1, j], W[z + 2, j], W[z + 3, j]
    u1 = y11 * m_hat + y13 * f_hat + y14 * c_hat  # Y theta_hat = Bbar tau
    u2 = y21 * m_hat + y22 * i_hat + y23 * f_hat + y24 * c_hat
    half = W[k + _K_HALF, j]  # Bbar^-1 = (rho/2) [[1, 1/R], [1, -1/R]]
    W[out, j] = half * (u1 + u2 * inv_R)
    W[out + 1, j] = half * (u1 - u2 * inv_R)
    g = k + _K_GAMMA  # Gamma Y^T V_tilde, projected
    W[out + 4, j] = _project(W, j, m_hat, W[g, j] * (y11 * e1 + y21 * e2), k, 0)
    W[out + 5, j] = _project(W, j, i_hat, W[g + 1, j] * (y22 * e2), k, 1)
    W[out + 6, j] = _project(W, j, f_hat, W[g + 2, j] * (y13 * e1 + y23 * e2), k, 2)
    W[out + 7, j] = _project(W, j, c_hat, W[g + 3, j] * (y14 * e1 + y24 * e2), k, 3)
