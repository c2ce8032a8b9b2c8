r"""nonholo's plants and controllers as python-control systems (``control.nlsys``).

Each function wraps a nonholo object in a :class:`control.NonlinearIOSystem` whose update and
output functions call the object's own methods (no copy of the dynamics), with named signals so
that :func:`control.interconnect` connects them by name:

========================  =====================  ===========================  =================
system                    states                 inputs                       outputs
========================  =====================  ===========================  =================
:func:`platform_system`   x, y, theta, v, w      tau1, tau2                   x, y, theta, v, w
:func:`kinematic_system`  x, y, theta            v, w                         x, y, theta
:func:`controller_system` the law's ``z``        x, y, theta (, v, w)         v, w or tau1, tau2,
                                                                              v_c, w_c
:func:`error_system`      e1, e2, e3             v, w                         e1, e2, e3
========================  =====================  ===========================  =================

The platform is Eq. (6) and (8): :math:`\dot q = S(q) V`, :math:`\dot V = \bar M^{-1}(\bar B
\tau_a - \bar C V - \bar F)` with the torques that reach the wheels, :math:`\tau_a` =
``applied_torque(t, q, V, tau)`` (a disturbance or saturation wrapper acts here, as in
:func:`nonholo.simulate`). A kinematic law's controller outputs its command under the names
``v, w``, so it drives :func:`kinematic_system` directly (``V = V_c``); a torque law's outputs
``tau1, tau2`` drive :func:`platform_system`. :func:`error_system` is the tracking-error
dynamics, Eq. (13), for a reference with constant ``V_r`` (the paper's circle), where they are
autonomous and can be linearised about ``e = 0`` with :func:`control.linearize`.

Systems are for one robot: objects with per-robot parameter arrays are refused. Their
parameters are the wrapped objects' own (``params`` of python-control is not used); build a
new system to change them.

Examples
--------
>>> import control as ct
>>> import nonholo as nh
>>> law, ref = nh.controllers.VelocityGain(k1=2.0, k2=2.0), nh.references.Circle()
>>> loop = ct.interconnect(
...     [kinematic_system(nh.KinematicPlatform()), controller_system(law, ref)],
...     inputs=[], outputs=["x", "y", "theta"])
>>> loop.nstates, loop.ninputs
(3, 0)

References
----------
.. [1] R. M. Murray et al., python-control, ``control.nlsys`` and ``control.interconnect``
   (python-control 0.10, https://python-control.readthedocs.io).
.. [2] The Robust Control of the Mobile Manipulator Controlled by Velocity Gain Method,
   NSC 92-2213-E-164-001, Eq. (6), (8), (13), (14).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nonholo._validation import show
from nonholo.controllers.base import KinematicController, TorqueController
from nonholo.models.kinematic import KinematicPlatform
from nonholo.models.platform import Platform
from nonholo.references.base import Reference
from nonholo.simulate import _batch_size
from nonholo.tracking import error_rate

__all__ = ["controller_system", "error_system", "kinematic_system", "platform_system"]

POSE = ["x", "y", "theta"]
VELOCITY = ["v", "w"]
TORQUE = ["tau1", "tau2"]


def _control() -> Any:
    try:
        import control
    except ImportError:
        raise ImportError(
            "nonholo.interop.control needs python-control: pip install 'nonholo[control]' "
            "(from a checkout: pip install '.[control]')"
        ) from None
    return control


def _single(name: str, obj: Any) -> None:
    sizes = _batch_size(obj)
    if sizes:
        raise ValueError(
            f"{name} has per-robot parameter arrays of length {sorted(sizes)}: "
            "a python-control system is one robot; give scalar parameters"
        )


def platform_system(platform: Platform, *, name: str = "platform") -> Any:
    """The dynamic platform, Eq. (6) and (8), as a ``control.nlsys``.

    Parameters
    ----------
    platform : Platform
        Any :class:`~nonholo.Platform` (or a subclass with plant terms, e.g.
        :class:`~nonholo.models.DisturbedPlatform`), scalar parameters.
    name : str
        System name.

    Returns
    -------
    control.NonlinearIOSystem
        States and outputs ``x, y, theta, v, w``; inputs ``tau1, tau2`` (N m, right, left).

    Raises
    ------
    ValueError
        If ``platform`` is not a Platform or has per-robot parameter arrays.
    """
    ct = _control()
    if not isinstance(platform, Platform):
        raise ValueError(f"platform = {show(platform)}: must be a nonholo.Platform")
    _single("platform", platform)

    def update(t: float, x: np.ndarray, u: np.ndarray, params: dict[str, Any]) -> np.ndarray:
        q, V = x[:3], x[3:]
        tau = platform.applied_torque(t, q, V, u)
        return np.concatenate([platform.kinematics(q, V), platform.forward_dynamics(q, V, tau)])

    def output(t: float, x: np.ndarray, u: np.ndarray, params: dict[str, Any]) -> np.ndarray:
        return x

    return ct.nlsys(
        update, output, inputs=TORQUE, outputs=POSE + VELOCITY, states=POSE + VELOCITY, name=name
    )


def kinematic_system(platform: KinematicPlatform, *, name: str = "kinematic") -> Any:
    """The steering system ``q_dot = S(q) V``, Eq. (6), as a ``control.nlsys``.

    Parameters
    ----------
    platform : KinematicPlatform
        Scalar ``com_offset``.
    name : str
        System name.

    Returns
    -------
    control.NonlinearIOSystem
        States and outputs ``x, y, theta``; inputs ``v, w``.
    """
    ct = _control()
    if not isinstance(platform, KinematicPlatform | Platform):
        raise ValueError(f"platform = {show(platform)}: must be a nonholo.KinematicPlatform")
    _single("platform", platform)

    def update(t: float, x: np.ndarray, u: np.ndarray, params: dict[str, Any]) -> np.ndarray:
        return platform.kinematics(x, u)

    def output(t: float, x: np.ndarray, u: np.ndarray, params: dict[str, Any]) -> np.ndarray:
        return x

    return ct.nlsys(update, output, inputs=VELOCITY, outputs=POSE, states=POSE, name=name)


def controller_system(
    controller: KinematicController | TorqueController,
    reference: Reference,
    *,
    com_offset: float = 0.0,
    name: str = "controller",
) -> Any:
    """Any nonholo controller, following ``reference``, as a ``control.nlsys``.

    Parameters
    ----------
    controller : KinematicController or TorqueController
        A velocity law (e.g. :class:`~nonholo.controllers.VelocityGain`, Eq. (14)) or a torque
        law (e.g. :class:`~nonholo.controllers.Backstepping`), scalar parameters.
    reference : Reference
        Sampled at the system's time ``t`` (the reference is the controller's exogenous input).
    com_offset : float
        The robot's tracked-point offset (m), which a velocity law needs to form its errors and
        the reference's tracked point; a torque law uses its own model's.
    name : str
        System name.

    Returns
    -------
    control.NonlinearIOSystem
        Velocity law: no states, inputs ``x, y, theta``, outputs ``v, w`` (the command
        ``V_c``). Torque law: states ``z[0], ...`` (its ``n_states``; none for a static law),
        inputs ``x, y, theta, v, w``, outputs ``tau1, tau2, v_c, w_c``.
    """
    ct = _control()
    if not isinstance(reference, Reference):
        raise ValueError(f"reference = {show(reference)}: must be a nonholo Reference")
    _single("controller", controller)
    if isinstance(controller, KinematicController):
        d = float(com_offset)

        def law_out(t: float, x: np.ndarray, u: np.ndarray, params: dict[str, Any]) -> np.ndarray:
            return controller.command(t, u, reference.sample(t, d), d)

        return ct.nlsys(None, law_out, inputs=POSE, outputs=VELOCITY, name=name)  # static
    if not isinstance(controller, TorqueController):
        raise ValueError(
            f"controller = {show(controller)}: must be a nonholo KinematicController or TorqueController"
        )
    d = float(getattr(getattr(controller, "model", None), "com_offset", com_offset))
    n = int(controller.n_states)

    def evaluate(t: float, x: np.ndarray, u: np.ndarray) -> Any:
        return controller.output(t, u[:3], u[3:], x, reference.sample(t, d))

    def update(t: float, x: np.ndarray, u: np.ndarray, params: dict[str, Any]) -> np.ndarray:
        return np.asarray(evaluate(t, x, u).z_dot, dtype=float)

    def output(t: float, x: np.ndarray, u: np.ndarray, params: dict[str, Any]) -> np.ndarray:
        out = evaluate(t, x, u)
        return np.concatenate([out.tau, out.V_c])

    signals = {"inputs": POSE + VELOCITY, "outputs": [*TORQUE, "v_c", "w_c"], "name": name}
    if n:
        return ct.nlsys(update, output, states=[f"z[{i}]" for i in range(n)], **signals)
    return ct.nlsys(None, output, **signals)  # a static law


def error_system(v_r: float, w_r: float, *, name: str = "error") -> Any:
    r"""Tracking-error dynamics, Eq. (13), for a constant reference velocity, as a ``control.nlsys``.

    .. math::
        \dot e_1 = w e_2 - v + v_r\cos e_3, \quad \dot e_2 = -w e_1 + v_r\sin e_3, \quad
        \dot e_3 = w_r - w

    (errors between the axle midpoints, :func:`nonholo.tracking.error_rate`). With the law (14)
    closed around it, the result is autonomous: its linearisation about ``e = 0`` is the
    Jacobian of (13)-(14), see :func:`nonholo.controllers.linear.linearised_error_dynamics`.

    Parameters
    ----------
    v_r, w_r : float
        Reference velocity (m/s, rad/s).
    name : str
        System name.

    Returns
    -------
    control.NonlinearIOSystem
        States and outputs ``e1, e2, e3``; inputs ``v, w``.
    """
    ct = _control()
    V_r = np.array([float(v_r), float(w_r)])
    if not np.all(np.isfinite(V_r)):
        raise ValueError(f"(v_r, w_r) = ({show(v_r)}, {show(w_r)}): must be finite")

    def update(t: float, x: np.ndarray, u: np.ndarray, params: dict[str, Any]) -> np.ndarray:
        return error_rate(x, u, V_r)  # Eq. (13)

    def output(t: float, x: np.ndarray, u: np.ndarray, params: dict[str, Any]) -> np.ndarray:
        return x

    errors = ["e1", "e2", "e3"]
    return ct.nlsys(update, output, inputs=VELOCITY, outputs=errors, states=errors, name=name)
