"""The robust torque laws' compiled forms in whole loops: compiled RK4 equals the numpy RK4.

The controllers are the robustness study's (scenarios/robust_circle.toml, its ``compare``
sections, built by :data:`nonholo.compare.CONTROLLERS`) with per-robot gains, on a plain
:class:`~nonholo.models.Platform` that keeps the study's parameter mismatch (mass and inertia
+-30 % of the model, per robot) and its viscous and Coulomb wheel friction, which the nominal
model lacks. (The study's disturbance and actuator have their own compiled forms elsewhere.)
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import nonholo as nh
from nonholo.compare import CONTROLLERS
from nonholo.controllers import RobustDamping, SlidingMode
from nonholo.scenario import load_scenario

RTOL, ATOL = 1e-10, 1e-12
STUDY = Path(__file__).parents[1] / "scenarios" / "robust_circle.toml"
N = 4


def _setup(name: str, variant: str) -> tuple[nh.Platform, object, object, np.ndarray]:
    """The study's controller ``name`` (per-robot gains) on a plain mismatched, rough plant."""
    sc = load_scenario(STUDY)
    plant, ctrl = CONTROLLERS[name](sc)
    params = plant.params.replace(
        mass=np.array([13.0, 7.0, 11.0, 9.5]),
        inertia=np.array([6.5, 3.5, 5.5, 4.0]),
        friction=np.array([0.05, 0.025, 0.075, 0.05]),
        coulomb=np.array([0.3, 0.15, 0.45, 0.3]),
    )
    if name == "robust_damping":
        ctrl = dataclasses.replace(ctrl, kappa=np.array([1.0, 0.5, 2.0, 1.0]))
    else:
        ctrl = dataclasses.replace(
            ctrl, eta=np.array([1.0, 0.5, 2.0, 1.0]), boundary_layer=np.array([0.05, 0.02, 0.1, 0.5])
        )
    if variant == "paper, tracked point ahead":
        # the paper model (Cbar = 0) with the tracked point ahead of the axle, errors there
        params = params.replace(com_offset=0.2)
        model = nh.Platform(ctrl.model.params.replace(com_offset=0.2), model="paper")
        law = dataclasses.replace(ctrl.kinematic, error_point="tracked")
        ctrl = dataclasses.replace(ctrl, model=model, kinematic=law)
    model_kind = "paper" if variant.startswith("paper") else "physical"
    q0 = np.asarray(sc.q0) + np.array([[0, 0, 0], [0.3, -0.2, 0.4], [-0.2, 0.4, -0.3], [0, 0, 1]])
    return nh.Platform(params, model=model_kind), ctrl, sc.reference, q0


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["study", "paper, tracked point ahead"])
@pytest.mark.parametrize("name", ["robust_damping", "sliding_mode"])
def test_robust_law_on_a_mismatched_platform_with_coulomb_friction_matches_numpy(
    name: str, variant: str
) -> None:
    plant, ctrl, ref, q0 = _setup(name, variant)
    kw = {"t_final": 1.0, "dt": 1e-3}
    fast = nh.simulate(plant, ctrl, ref, q0, fast=True, **kw)
    slow = nh.simulate(plant, ctrl, ref, q0, fast=False, **kw)
    assert fast.info["kernel"] == "compiled"
    assert slow.info["kernel"] == "numpy"
    np.testing.assert_array_equal(fast.t, slow.t)
    for field in ("q", "V", "V_c", "tau", "z"):
        a, b = getattr(fast, field), getattr(slow, field)
        if b is None:
            assert a is None
            continue
        assert a.shape == b.shape, field
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=ATOL, err_msg=field)
    if name == "sliding_mode":  # the run crosses the layer: both branches of sat are exercised
        ratio = np.abs(slow.V_c - slow.V) / np.asarray(ctrl.boundary_layer)[:, None, None]
        assert (ratio > 1).any() and (ratio < 1).any()


@pytest.mark.parametrize("cls", [RobustDamping, SlidingMode])
def test_a_subclass_overriding_the_bound_runs_numpy(cls: type) -> None:
    method = "bound" if cls is RobustDamping else "switching_gain"

    def doubled(self, V, V_c_dot):
        return 2.0 * getattr(cls, method)(self, V, V_c_dot)

    Tuned = type("Tuned", (cls,), {method: doubled})
    plant = nh.Platform(nh.PlatformParams())
    ctrl = Tuned(nh.controllers.VelocityGain(), model=plant)
    res = nh.simulate(plant, ctrl, nh.references.Circle(), (0.0, 0.0, 0.0), t_final=0.05, dt=1e-2)
    assert res.info["kernel"] == "numpy"
    assert "no compiled form" in res.info["kernel_reason"]
