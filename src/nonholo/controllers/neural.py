r"""Neural-network compensator in the manner of Fierro and Lewis (1998): an RBF network learns
online what the controller's platform model gets wrong.

Inputs
    measured ``q``, ``V``; the reference sample; the controller state ``z`` (network weights).
Outputs
    wheel torques ``tau``; the followed command ``V_c``; the weight rates.
States
    ``z = (w_1, w_2)``: the output weights of the two networks (``n_grid**3`` each, N and N m),
    flattened; they start at zero (no offline training).
Parameters
    the kinematic law; the controller's platform model (the nominal part); ``k4 > 0`` (1/s);
    the learning rate ``F > 0``; the e-modification gain ``kappa > 0``; the robustifying gain
    ``kz >= 0`` with the weight bound ``W_M > 0``; the input scales and the grid size.

What the network learns
-----------------------
With :math:`\tilde V = V_c - V`, Eq. (8) of the plant (true :math:`\bar M, \bar C, \bar F`; a
wheel-torque disturbance :math:`d(t)`) reads

.. math::
    \bar M\dot{\tilde V} = f(x) - \bar B\tau - \bar B d, \qquad
    f(x) = \bar M\dot V_c + \bar C(V) V + \bar F(V),

as in Fierro & Lewis (1998), whose :math:`f` has :math:`V_c` in place of our
:math:`V` inside the Coriolis term because they use the skew symmetry of
:math:`\dot{\bar M} - 2\bar C`; here :math:`\bar M` is constant and the Coriolis force of the
measured :math:`V` needs no such step. The controller's ``model`` gives a nominal
:math:`f_0(x) = \bar M_0\dot V_c + \bar C_0 V + \bar F_0`, and the network learns the rest,
:math:`f_1 = f - f_0`. Because :math:`\bar M` is diagonal for this platform, row :math:`i` of
:math:`f_1` depends on :math:`(v, w, \dot V_{c,i})` only, so each row has its own Gaussian RBF
network on those three inputs,

.. math::
    \hat f_{1,i}(x) = \hat w_i^T\sigma(x_i), \qquad
    x_i = (v/s_v,\ w/s_w,\ \dot V_{c,i}/s_{a,i}), \qquad
    \sigma_j(x_i) = \exp\big(-|x_i - c_j|^2 / (2h^2)\big),

with fixed centres :math:`c_j` on the grid :math:`\{-1, \dots, 1\}^3` (``n_grid`` points per
axis, spacing :math:`h = 2/(n_\mathrm{grid} - 1)`, which is also the width). The scales
``input_scale = (s_v, s_w, s_{a,1}, s_{a,2})`` set the compact set the grid covers: the
approximation assumption below is made there.

Control and tuning law (Fierro & Lewis 1998, in the one-layer form)
------------------------------------------------------------------
.. math::
    \bar B\tau = f_0(x) + \hat f_1(x) + K\tilde V - \gamma, \qquad
    K = k_4\bar M_0, \qquad \gamma = -k_z(\|\hat W\|_F + W_M)\tilde V,

    \dot{\hat w}_i = F\sigma(x_i)\tilde V_i - \kappa F\|\tilde V\|\hat w_i.

:math:`f_0 + K\tilde V` is exactly :class:`~nonholo.controllers.Backstepping`'s torque with the
same model and ``k4``, so with zero weights and ``kz = 0`` this controller *is* Backstepping,
and the network adds :math:`\hat f_1` and the robustifying term on top. The tuning law is the
gradient term of the Lyapunov design plus Narendra & Annaswamy's e-modification
:math:`-\kappa F\|\tilde V\|\hat w`, which bounds the weights without persistent excitation.
:math:`\gamma` is Fierro & Lewis's robustifying term; for a network linear in its weights it
only adds damping (their two-layer net needs it against the Taylor remainder), so ``kz = 0`` is
allowed.

Stability: uniform ultimate boundedness (Fierro & Lewis 1998; Lewis, Jagannathan & Yeşildirek 1999)
----------------------------------------------------------------------------------------------------
Assume ideal weights :math:`W` with :math:`\|W\|_F \le W_M` and
:math:`f_1(x) = W^T\sigma(x) + \varepsilon(x)`, :math:`|\varepsilon| \le \varepsilon_N` on the
compact set the grid covers, and :math:`|\bar B d| \le \delta`. Then, with
:math:`\tilde W = W - \hat W`,

.. math::
    \bar M\dot{\tilde V} = -K\tilde V - k_z(\|\hat W\|_F + W_M)\tilde V + \tilde W^T\sigma
        + \varepsilon - \bar B d,

and :math:`L = \tfrac12\tilde V^T\bar M\tilde V + \tfrac{1}{2F}\|\tilde W\|_F^2` has, the
:math:`\tilde W^T\sigma` terms cancelling against the tuning law and
:math:`\mathrm{tr}\,\tilde W^T\hat W \le \|\tilde W\| W_M - \|\tilde W\|^2`,

.. math::
    \dot L \le -\|\tilde V\|\Big(k_\min\|\tilde V\| + \kappa\big(\|\tilde W\|_F
        - \tfrac{W_M}{2}\big)^2 - \tfrac{\kappa W_M^2}{4} - \varepsilon_N - \delta\Big),
    \qquad k_\min = k_4\lambda_\min(\bar M_0) + k_z W_M.

So :math:`\dot L < 0` whenever :math:`\|\tilde V\| > (\kappa W_M^2/4 + \varepsilon_N + \delta)/k_\min`
or :math:`\|\tilde W\|_F > W_M/2 + \sqrt{W_M^2/4 + (\varepsilon_N + \delta)/\kappa}`: both are
uniformly ultimately bounded, and the bound on :math:`\tilde V` falls as ``k4`` grows. The
velocity error drives the kinematic error as in
:class:`~nonholo.controllers.AdaptiveBackstepping` (cross terms :math:`e_1\tilde v_1 +
(\sin e_3/k_y)\tilde v_2` in :math:`\dot H`), so under the same gain condition the tracking
error :math:`e` is ultimately bounded too, by a multiple of the bound on :math:`\tilde V`. On
the exact model (:math:`f_1 = 0`, so :math:`W = 0`, :math:`\varepsilon = 0`) and without a
disturbance, :math:`\dot L = -\tilde V^T K\tilde V - k_z(\|\hat W\| + W_M)|\tilde V|^2
- \kappa|\tilde V|\|\hat W\|^2 \le 0` exactly (tested along runs) and :math:`e \to 0`.
The UUB bounds hold while :math:`x` stays in the grid's compact set; choose ``input_scale`` to
cover the motion (the defaults cover 3 m/s, 3 rad/s and 5 m/s^2, 5 rad/s^2).

Parameter choices: ``k4`` as for Backstepping; the learning rate ``F`` sets how fast the
weights follow (the weight rate is about :math:`F|\tilde V|`), the e-modification ``kappa``
trades steady error against weight size (the :math:`\kappa W_M^2/4` term); ``n_grid = 3``
(27 basis functions per row, 54 weights) keeps a 20 s run at 1 ms to seconds on the numpy
path.

References
----------
.. [1] R. Fierro and F. L. Lewis, "Control of a nonholonomic mobile robot using neural
   networks", IEEE Trans. Neural Networks 9(4), 1998, pp. 589-600.
.. [2] F. L. Lewis, S. Jagannathan and A. Yeşildirek, *Neural Network Control of Robot
   Manipulators and Nonlinear Systems*, Taylor & Francis, 1999.
.. [3] K. S. Narendra and A. M. Annaswamy, "A new adaptive law for robust adaptation without
   persistent excitation", IEEE Trans. Automatic Control 32(2), 1987, pp. 134-145.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from nonholo._validation import as_param, check_param, check_vector, set_positive_params, show
from nonholo.controllers.base import (
    KinematicController,
    TorqueController,
    TorqueOutput,
    check_parts,
)
from nonholo.kernels.builder import Builder, compiled_method, copy2
from nonholo.kernels.jit import kernel
from nonholo.kernels.mathlib import exp
from nonholo.models.platform import (
    _P_HALF,
    _P_INV_R,
    _P_M11,
    _P_M22,
    Platform,
    _bias_coulomb,
    _bias_viscous,
)
from nonholo.references.base import RefSample

__all__ = ["MAX_BASIS", "UNROLL_GRID", "NeuralCompensator"]

#: Most basis functions per row (``n_grid**3``): n_grid = 16, 8192 weights, 64 KiB per robot
#: in every state vector the integrator forms and in every stored sample (1.25 GiB per robot
#: for 20 s stored at 1 ms). Beyond it the weights outgrow any run of this law (the default
#: n_grid = 3 has 54); n_grid = 50 would ask for 250 000 weights, 1.9 MiB per robot per state.
MAX_BASIS = 16**3


def _bytes(n: float) -> str:
    """A byte count in the unit that reads best (KiB, MiB, GiB, TiB)."""
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024:
            return f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} TiB"


@dataclass(frozen=True, eq=False)
class NeuralCompensator(TorqueController):
    r"""Backstepping on a nominal model plus an online-tuned RBF network (Fierro & Lewis 1998).

    See the module docstring for the network, the laws and the Lyapunov argument.

    Parameters
    ----------
    kinematic : KinematicController
        The velocity law to follow.
    model : Platform
        The controller's nominal model (its :math:`f_0`); the network learns the rest.
    k4 : float or ndarray
        Velocity-error gain (1/s), > 0: :math:`K = k_4\bar M_0`; per robot as an array.
    learning_rate : float
        ``F``, > 0 [50.0], in N^2/J (weights are generalised forces).
    kappa : float
        e-modification gain, > 0 [0.01]: the weights decay at the rate
        :math:`\kappa F\|\tilde V\|`.
    kz : float
        Robustifying gain, >= 0 [0.0].
    weight_bound : float
        ``W_M``, the assumed bound on the ideal weights, > 0 [100.0]; enters the robustifying
        term only.
    input_scale : sequence of 4 floats
        ``(s_v, s_w, s_a1, s_a2)``: the grid spans ``[-s, s]`` in v (m/s), w (rad/s),
        :math:`\dot v_c` (m/s^2) and :math:`\dot w_c` (rad/s^2); each > 0 [(3, 3, 5, 5)].
    n_grid : int
        Centres per input axis, 2 to 16 [3]: ``n_grid**3`` basis functions per row (at most
        :data:`MAX_BASIS`), ``2 n_grid**3`` weights per robot in the controller state.

    Raises
    ------
    ValueError
        For a non-positive gain, scale or bound, a negative ``kz``, a grid below 2 or one
        whose basis exceeds :data:`MAX_BASIS` (naming the number of basis functions and the
        memory they would take per robot), naming the field, the value and the rule.

    Examples
    --------
    >>> import nonholo as nh
    >>> nominal = nh.Platform(nh.PlatformParams())
    >>> ctrl = NeuralCompensator(nh.controllers.VelocityGain(), model=nominal)
    >>> ctrl.n_states
    54
    >>> res = nh.simulate(nh.Platform(nh.PlatformParams(mass=13.0)), ctrl,
    ...                   nh.references.Circle(2.5, 1.0), q0=(-1.0, -1.0, 0.0),
    ...                   t_final=1.0, dt=1e-2, fast=False)
    >>> ctrl.weights(res).shape
    (101, 2, 27)
    """

    kinematic: KinematicController
    model: Platform
    k4: float | np.ndarray = 10.0
    learning_rate: float = 50.0
    kappa: float = 0.01
    kz: float = 0.0
    weight_bound: float = 100.0
    input_scale: tuple[float, float, float, float] | np.ndarray = (3.0, 3.0, 5.0, 5.0)
    n_grid: int = 3

    def __post_init__(self) -> None:
        check_parts(self.kinematic, self.model)
        set_positive_params(self, ("k4",))
        for name in ("learning_rate", "kappa", "weight_bound", "kz"):
            value = as_param(name, getattr(self, name))
            if np.ndim(value):
                raise ValueError(f"{name} must be a scalar")
            object.__setattr__(self, name, value)
        for name in ("learning_rate", "kappa", "weight_bound"):
            check_param(name, getattr(self, name), lambda a: a > 0, "must be > 0")
        check_param("kz", self.kz, lambda a: a >= 0, "must be >= 0")
        scale = check_vector("input_scale", self.input_scale, 4)
        if scale.ndim != 1:
            raise ValueError(f"input_scale has shape {scale.shape}: must be (s_v, s_w, s_a1, s_a2)")
        if not (scale > 0).all():
            raise ValueError(f"input_scale = {scale.tolist()}: every scale must be > 0")
        scale.setflags(write=False)
        object.__setattr__(self, "input_scale", scale)
        n = self.n_grid
        whole = isinstance(n, int | np.integer) or (isinstance(n, float) and n.is_integer())
        if isinstance(n, bool) or not whole or n < 2:  # a float from a scenario file is fine
            raise ValueError(f"n_grid = {show(n)}: must be a whole number >= 2")
        n = int(n)
        if n**3 > MAX_BASIS:
            weights = 2 * n**3
            raise ValueError(
                f"n_grid = {n}: {n**3} basis functions per row, {weights} weights per robot, "
                f"which take {_bytes(8 * weights)} per robot in every state vector of every "
                f"step and every stored sample (a 20 s run at 1 ms stores "
                f"{_bytes(8 * weights * 20001)} per robot); n_grid must be <= "
                f"{round(MAX_BASIS ** (1 / 3))} ({MAX_BASIS} basis functions per row)"
            )
        object.__setattr__(self, "n_grid", n)
        # grid points of one axis, divided by the width (spacing h = 2 / (n - 1)): the hot
        # path evaluates exp(-(x/h - c/h)^2 / 2)
        object.__setattr__(self, "_axis_over_h", np.linspace(-1.0, 1.0, n) * (n - 1) / 2.0)

    # ------------------------------------------------------------------ the network
    @property
    def n_basis(self) -> int:
        """Basis functions per row of :math:`f_1` (``n_grid**3``)."""
        return self.n_grid**3

    @property
    def n_states(self) -> int:  # type: ignore[override]
        """Controller states: the two rows' weights, ``2 * n_grid**3``."""
        return 2 * self.n_basis

    @property
    def centres(self) -> np.ndarray:
        """RBF centres in normalised inputs, shape (n_grid**3, 3), on the grid [-1, 1]^3."""
        axis = np.linspace(-1.0, 1.0, self.n_grid)
        return np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)

    def basis(self, V: np.ndarray, V_c_dot: np.ndarray) -> np.ndarray:
        r""":math:`\sigma(x_i)` of both rows, shape (..., 2, n_grid**3).

        Parameters
        ----------
        V, V_c_dot : ndarray, shape (..., 2)
            Measured velocity and the command's rate: the network inputs (with the scales).
        """
        s = self.input_scale
        V, V_c_dot = np.asarray(V, dtype=float), np.asarray(V_c_dot, dtype=float)
        inv_h = (self.n_grid - 1) / 2.0  # 1 / spacing; the spacing is also the width
        c = self._axis_over_h

        def g(x: np.ndarray) -> np.ndarray:
            # the Gaussian factorises over the three inputs: one axis at a time
            return np.exp(-0.5 * (x[..., None] * inv_h - c) ** 2)

        gv, gw = g(V[..., 0] / s[0]), g(V[..., 1] / s[1])  # (..., n)
        vw = (gv[..., :, None] * gw[..., None, :]).reshape(*gv.shape[:-1], -1)  # (..., n^2)
        out = np.empty((*vw.shape[:-1], 2, self.n_basis))
        for i in range(2):
            ga = g(V_c_dot[..., i] / s[2 + i])
            out[..., i, :] = (vw[..., :, None] * ga[..., None, :]).reshape(*vw.shape[:-1], -1)
        return out

    def weights(self, result: Any) -> np.ndarray:
        """The weights of a run as ``([N,] T, 2, n_grid**3)``: row, basis function.

        Parameters
        ----------
        result : SimResult
            A run of this controller.
        """
        z = np.asarray(result.z)
        if z.shape[-1] != self.n_states:
            raise ValueError(
                f"result.z has {z.shape[-1]} columns: not a run of this NeuralCompensator "
                f"(which has {self.n_states})"
            )
        return z.reshape(*z.shape[:-1], 2, self.n_basis)

    # ------------------------------------------------------------------ the law
    def output(
        self, t: float, q: np.ndarray, V: np.ndarray, z: np.ndarray, ref: RefSample
    ) -> TorqueOutput:
        """Nominal backstepping torque, the network's compensation and the weight rates."""
        p = self.model.params
        V_c, V_c_dot = self.kinematic.command_rate(t, q, V, ref, p.com_offset)
        err = V_c - V
        e1, e2 = err[..., 0], err[..., 1]
        W = z.reshape(*z.shape[:-1], 2, self.n_basis)
        sigma = self.basis(V, V_c_dot)
        f1_hat = np.sum(W * sigma, axis=-1)  # w_i^T sigma(x_i)
        kr = self.kz * (np.sqrt(np.sum(z * z, axis=-1)) + self.weight_bound)  # -gamma / V~
        # Bbar tau = f0 + K V~ + f1_hat - gamma, with f0 + K V~ = Mbar0 (V_c' + k4 V~) + b0:
        # Backstepping's torque on the nominal model
        m11, m22 = self.model._reduced_inertia()
        b1, b2 = self.model._bias(V)
        u1 = m11 * (V_c_dot[..., 0] + self.k4 * e1) + b1 + f1_hat[..., 0] + kr * e1
        u2 = m22 * (V_c_dot[..., 1] + self.k4 * e2) + b2 + f1_hat[..., 1] + kr * e2
        half = 0.5 * p.wheel_radius  # Bbar^-1 = (rho/2) [[1, 1/R], [1, -1/R]]
        tau = np.empty(err.shape)
        tau[..., 0] = half * (u1 + u2 / p.half_track)
        tau[..., 1] = half * (u1 - u2 / p.half_track)
        err_norm = np.sqrt(e1 * e1 + e2 * e2)[..., None, None]
        F = self.learning_rate
        W_dot = F * sigma * err[..., :, None] - self.kappa * F * err_norm * W  # e-modification
        return TorqueOutput(tau, V_c, W_dot.reshape(*W_dot.shape[:-2], self.n_states))

    # ------------------------------------------------------------------ compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> NeuralCompensator:
        """A random compensator for n robots (per-robot ``k4`` and model), for the form tests."""
        from nonholo.controllers.velocity_gain import VelocityGain

        return cls(
            VelocityGain.example(rng, n),
            Platform.example(rng, n),
            k4=rng.uniform(2, 20, n),
            learning_rate=rng.uniform(1, 100),
            kappa=rng.uniform(0.001, 0.1),
            kz=rng.uniform(0, 0.1),
            weight_bound=rng.uniform(1, 200),
            input_scale=rng.uniform(0.5, 5, 4),
            n_grid=int(rng.choice([2, 3, 4])),
        )

    def compile_output(self, b: Builder) -> Callable[[str, int, int, int], None] | None:
        """Compiled twin of :meth:`output`: ``emit(t, x, ref, out)`` writes ``tau, V_c, z_dot``.

        The Gaussians of the four inputs along the grid's axis take ``4 n_grid`` scratch rows,
        and the basis functions (their products) are formed where they are used. Up to
        :data:`UNROLL_GRID` centres per axis, each Gaussian and each basis function is a call
        of its own in the generated loop (its centres packed as rows), so that the loop has no
        inner loop and vectorises over robots; larger grids run one kernel with loops. None
        when the velocity law has no compiled form, or a subclass changed the basis or the
        nominal model's terms that :meth:`output` calls.
        """
        if compiled_method(self, "compile_output", "output", "basis") is None:
            return None
        rate = compiled_method(self.kinematic, "compile_command_rate", "command_rate")
        model_terms = ("_reduced_inertia", "_bias", "_friction_terms", "wheel_speeds")
        if rate is None or compiled_method(self.model, "pack", *model_terms) is None:
            return None
        emit_rate = rate(b, self.model.com_offset)
        p = self.model.pack(b)
        coulomb = int(bool(np.any(self.model.params.coulomb)))  # as _friction_terms
        k = b.params(
            self.k4, self.learning_rate, self.kappa, self.kz, self.weight_bound,
            *self.input_scale, (self.n_grid - 1) / 2.0,
        )  # fmt: skip
        n = self.n_grid
        s = b.scratch(4)  # V_c, V_c_dot
        g = b.scratch(4 * n)  # the Gaussians of v, w, v_c_dot, w_c_dot along the axis
        acc = b.scratch(_N_ACC)  # the sums over the basis and the per-robot factors
        nb = n**3
        if n > UNROLL_GRID:
            axis = b.array(self._axis_over_h)

            def emit(t: str, x: int, ref: int, out: int) -> None:
                emit_rate(t, x, x + 3, ref, s)
                b.call(_neural_output, x + 3, x + 5, s, p, coulomb, k, g, acc, n, axis, out)
                b.call(copy2, s, out + 2)

            return emit
        centres = b.params(*self._axis_over_h)

        def emit(t: str, x: int, ref: int, out: int) -> None:
            # one call per Gaussian and per basis function: no loop inside the loop over
            # robots, which LLVM would not unroll before vectorising
            emit_rate(t, x, x + 3, ref, s)
            z = x + 5
            b.call(_neural_start, x + 3, s, k, acc)
            for i in range(4):  # the inputs v, w (rows of V) and v_c_dot, w_c_dot
                row = x + 3 + i if i < 2 else s + i
                for a in range(n):
                    b.call(_neural_gauss, row, k + _N_SCALE + i, k + _N_INV_H, centres + a,
                           g + i * n + a)  # fmt: skip
            for a in range(n):
                for c in range(n):
                    for e in range(n):
                        i1 = (a * n + c) * n + e
                        b.call(_neural_basis, g + a, g + n + c, g + 2 * n + e, g + 3 * n + e,
                               z + i1, z + nb + i1, acc, out + 4 + i1, out + 4 + nb + i1)  # fmt: skip
            b.call(_neural_torque, x + 3, s, p, coulomb, k, acc, out)
            b.call(copy2, s, out + 2)

        return emit


# ---------------------------------------------------------------------- compiled form
# Rows packed by NeuralCompensator.compile_output, relative to its first row.
_N_K4, _N_F, _N_KAPPA, _N_KZ, _N_WM, _N_SCALE, _N_INV_H = 0, 1, 2, 3, 4, 5, 9
# Scratch rows of the sums: f1_hat, f2_hat, |W|^2; the factors F e1, F e2 and kappa F |e|.
_A_F1, _A_F2, _A_NORM2, _A_FE1, _A_FE2, _A_DECAY = range(6)
_N_ACC = 6
#: Most centres per axis whose compiled form is written out call by call (4: 64 basis
#: functions, 16 + 64 calls a stage); larger grids loop inside one kernel.
UNROLL_GRID = 4


@kernel
def _neural_start(W, j, V, s, k, acc):
    """Zero the sums of robot j and form its factors of the weight rates (the e-modification)."""
    e1, e2 = W[s, j] - W[V, j], W[s + 1, j] - W[V + 1, j]
    F = W[k + _N_F, j]
    W[acc + _A_F1, j], W[acc + _A_F2, j], W[acc + _A_NORM2, j] = 0.0, 0.0, 0.0
    W[acc + _A_FE1, j], W[acc + _A_FE2, j] = F * e1, F * e2
    W[acc + _A_DECAY, j] = W[k + _N_KAPPA, j] * F * math.sqrt(e1 * e1 + e2 * e2)


@kernel
def _neural_gauss(W, j, x, scale, inv_h, c, out):
    """One factor ``g(x)`` of :meth:`NeuralCompensator.basis`: the input in row x over its scale."""
    d = (W[x, j] / W[scale, j]) * W[inv_h, j] - W[c, j]
    W[out, j] = exp(-0.5 * (d * d))


@kernel
def _neural_basis(W, j, ga, gb, gc1, gc2, z1, z2, acc, o1, o2):
    """One basis function of both rows: its terms of f1_hat, f2_hat, |W|^2 and its weight rates."""
    vw = W[ga, j] * W[gb, j]
    sig1, sig2 = vw * W[gc1, j], vw * W[gc2, j]
    w1, w2 = W[z1, j], W[z2, j]
    W[acc + _A_F1, j] += w1 * sig1  # w_i^T sigma(x_i)
    W[acc + _A_F2, j] += w2 * sig2
    W[acc + _A_NORM2, j] += w1 * w1 + w2 * w2
    decay = W[acc + _A_DECAY, j]
    W[o1, j] = W[acc + _A_FE1, j] * sig1 - decay * w1  # e-modification
    W[o2, j] = W[acc + _A_FE2, j] * sig2 - decay * w2


@kernel
def _neural_torque(W, j, V, s, p, coulomb, k, acc, out):
    """The torque of robot j from its sums: Backstepping's nominal torque plus the network."""
    v, w = W[V, j], W[V + 1, j]
    e1, e2 = W[s, j] - v, W[s + 1, j] - w
    vd1, vd2 = W[s + 2, j], W[s + 3, j]
    kr = W[k + _N_KZ, j] * (math.sqrt(W[acc + _A_NORM2, j]) + W[k + _N_WM, j])  # -gamma / V~
    # Bbar tau = f0 + K V~ + f1_hat - gamma, with f0 + K V~ Backstepping's nominal torque
    if coulomb:
        b1, b2 = _bias_coulomb(W, j, V, p)
    else:
        b1, b2 = _bias_viscous(W, j, V, p)
    k4 = W[k + _N_K4, j]
    u1 = W[p + _P_M11, j] * (vd1 + k4 * e1) + b1 + W[acc + _A_F1, j] + kr * e1
    u2 = W[p + _P_M22, j] * (vd2 + k4 * e2) + b2 + W[acc + _A_F2, j] + kr * e2
    half, inv_R = W[p + _P_HALF, j], W[p + _P_INV_R, j]  # Bbar^-1 = (rho/2) [[1, 1/R], [1, -1/R]]
    W[out, j] = half * (u1 + u2 * inv_R)
    W[out + 1, j] = half * (u1 - u2 * inv_R)


@kernel
def _gaussians(W, j, x, inv_h, n, axis, out):
    """``g(x)`` of :meth:`NeuralCompensator.basis` along the grid's axis, into n rows."""
    for a in range(n):
        d = x * inv_h - axis[a]
        W[out + a, j] = exp(-0.5 * (d * d))


@kernel
def _neural_output(W, j, V, z, s, p, coulomb, k, g, acc, n, axis, out):
    """``NeuralCompensator.output`` of robot j given ``V_c, V_c_dot`` at ``s``: tau, z_dot.

    The form of grids above :data:`UNROLL_GRID`: the calls the smaller grids make one by one,
    in loops. ``p`` is the nominal model's ``Platform.pack``, ``k`` the compensator's rows,
    ``g`` the 4 n scratch rows of the Gaussians, ``acc`` the sums'.
    """
    sc, inv_h = k + _N_SCALE, W[k + _N_INV_H, j]
    _neural_start(W, j, V, s, k, acc)
    _gaussians(W, j, W[V, j] / W[sc, j], inv_h, n, axis, g)  # the factors of the basis
    _gaussians(W, j, W[V + 1, j] / W[sc + 1, j], inv_h, n, axis, g + n)
    _gaussians(W, j, W[s + 2, j] / W[sc + 2, j], inv_h, n, axis, g + 2 * n)
    _gaussians(W, j, W[s + 3, j] / W[sc + 3, j], inv_h, n, axis, g + 3 * n)
    nb = n * n * n
    for a in range(n):
        for c in range(n):
            for e in range(n):
                i1 = (a * n + c) * n + e
                _neural_basis(W, j, g + a, g + n + c, g + 2 * n + e, g + 3 * n + e, z + i1,
                              z + nb + i1, acc, out + 4 + i1, out + 4 + nb + i1)  # fmt: skip
    _neural_torque(W, j, V, s, p, coulomb, k, acc, out)
