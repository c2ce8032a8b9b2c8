"""The mobile manipulator's result: :class:`nonholo.SimResult`, kept under its former name.

``ManipulatorResult`` is an alias of :class:`nonholo.results.SimResult`, the one result type
of :func:`nonholo.simulate` for every plant: a manipulator's run has its arm fields and
properties set (``joints``, ``joint_rates``, ``ee``, ``ee_ref``, ``ee_error``,
``manipulability``, ``arm_points``, ``arm``) and its metrics are the end effector's
(:meth:`~nonholo.results.SimResult.metrics`). Import :class:`nonholo.SimResult` in new code.
"""

from __future__ import annotations

from nonholo.results import NPZ_FIELDS, SimResult

__all__ = ["NPZ_FIELDS", "ManipulatorResult"]

#: The former name of :class:`nonholo.SimResult` for a manipulator's run (the same class).
ManipulatorResult = SimResult
