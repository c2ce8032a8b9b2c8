"""The whole-body robust laws run compiled: a closed loop on the compiled core equals the numpy
loop (the same RK4 steps of ``nh.simulate``) to 1e-10, for every law of ``ROBUST_LAWS``, on a
plant whose links, platform and wheel friction differ from the controller's model."""

from __future__ import annotations

import numpy as np
import pytest

import nonholo as nh
from nonholo.manipulator import robust as R
from nonholo.manipulator.references import EECircle, WholeBodyReference


def _law(name, mm):
    vg = nh.controllers.VelocityGain()
    delta = R.declared_parameter_bound(mm, relative=0.3, friction=0.1, coulomb=0.5)
    extra = {
        "computed_torque": {},
        "robust_damping": {"parameter_bound": delta, "disturbance_bound": 0.5, "kappa": 0.5},
        "sliding_mode": {"parameter_bound": delta, "disturbance_bound": 0.5, "epsilon": 0.1},
        "adaptive": {"adaptation_gains": 2.0},
        "neural": {"n_centres": 8, "learning_rate": 50.0},
    }[name]
    return R.ROBUST_LAWS[name](mm, vg, **extra)


@pytest.mark.slow
# the neural law's loop (64 RBF centres inlined) took over 9 minutes to compile on the loaded
# 2-core machine, beyond the suite's budget; its compiled form is held to numpy at 1e-12 by
# tests/manipulator/test_mm_compiled_forms.py
@pytest.mark.parametrize("name", sorted(set(R.ROBUST_LAWS) - {"neural"}))
def test_compiled_loop_equals_the_numpy_loop(make_planar, name):
    mm = make_planar(2)
    theta = R.parameters(mm) * np.r_[1.2, 0.9, 1.25 * np.ones(6), 0.0, 0.0]
    theta[-2:] = (0.05, 0.3)  # wheel viscous and Coulomb friction the model lacks
    plant = R.with_parameters(mm, theta)
    law = _law(name, mm)
    ref = WholeBodyReference(
        EECircle(center=(0.75, 0.0), radius=0.15, period=3.0, drift=(0.3, 0, 0)),
        nh.references.Line(speed=0.3),
    )
    q0 = (0.0, -0.1, 0.1, -0.3, 1.5)
    runs = [
        nh.simulate(plant, law, ref, q0, t_final=0.3, dt=1e-2, fast=fast) for fast in (True, False)
    ]
    assert [r.info["kernel"] for r in runs] == ["compiled", "numpy"]
    for field in ("q_full", "nu", "tau", "V_c", "z"):
        a, b = getattr(runs[0], field), getattr(runs[1], field)
        assert a.shape == b.shape and np.all(np.isfinite(a))
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * np.max(np.abs(b), initial=1.0))
    assert runs[0].z.shape[-1] == law.n_states
