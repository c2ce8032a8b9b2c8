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
@pytest.mark.parametrize("name", sorted(R.ROBUST_LAWS))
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



@pytest.mark.slow
def test_adaptive_estimates_converge_under_persistent_excitation(make_planar):
    """Slotine and Li's estimates converge on the identifiable parameters under PE.

    The plant is in the regressor's class (other link masses, first moments and inertias,
    platform mass and inertia, wheel viscous and Coulomb friction), there is no disturbance,
    and the reference keeps Y exciting: the platform on a figure eight (v and w both vary), the
    end effector at a fixed world offset from the cart (the arm turns against the heading).
    One direction n is never excited (a mass at the elbow is link 0's mass, first moment l_0
    and inertia l_0^2): n^T Gamma^-1 theta_hat is constant exactly, so the estimates tend to
    theta* = theta + alpha n. Checked on the run: the invariant; PE of Y on the complement of
    n (the Gram matrix's smallest eigenvalue there, in parameters scaled by their size); and
    the distance to theta* more than halved in 60 s (the slowest excited direction has a time
    constant of tens of seconds at these gains: 0.41 of the start at 60 s, 0.31 at 120 s).
    """
    import dataclasses

    from nonholo.manipulator import MobileManipulator, PlanarArm
    from nonholo.manipulator.references import EEFigureEight

    mm = make_planar(2)
    arm, p = mm.arm, mm.platform.params
    true_arm = PlanarArm(
        arm.lengths, arm.masses * [1.3, 0.8], arm.com * [0.9, 1.2], arm.link_inertias * [1.4, 0.7]
    )
    true_p = dataclasses.replace(p, mass=14.0, inertia=3.0)
    theta = R.parameters(MobileManipulator(nh.Platform(true_p), true_arm, mount=mm.mount))
    theta[-2:] = (0.1, 0.4)  # wheel friction the model lacks
    plant = R.with_parameters(mm, theta)
    scale = np.maximum(np.abs(theta), 0.05)
    gains = 2.0 * scale**2  # the same adaptation rate for every scaled parameter
    law = R.AdaptiveWholeBody(mm, nh.controllers.VelocityGain(), adaptation_gains=gains)
    ref = WholeBodyReference(
        EEFigureEight(center=(0.5, 0.0, 0.0), amplitude=1.0, period=20.0),
        nh.references.FigureEight(amplitude=1.0, period=20.0),
    )
    res = nh.simulate(plant, law, ref, (0.0, 0.0, np.pi / 4, -0.5, 1.6), t_final=60.0, dt=0.01)
    assert res.info["kernel"] == "compiled"
    z = res.z
    l0 = float(mm.arm.lengths[0])
    n = np.zeros(theta.size)
    n[2:6] = (1.0, l0, l0**2, -1.0)  # link0 mass, first moment, inertia; link1 mass
    invariant = (z / gains) @ n
    assert np.ptp(invariant) <= 1e-12 * max(1.0, abs(invariant[0]))
    alpha = ((z[0] - theta) / gains) @ n / ((n / gains) @ n)
    star = theta + alpha * n
    # PE on the complement of n: Y along the run (the recorded states, the law's command)
    t = res.t
    q, nu = res.q_full, res.nu
    nu_c, nu_c_dot = law.command(0.0, q, nu, ref.sample(t, mm.com_offset))
    np.testing.assert_allclose(nu_c, res.V_c, atol=1e-10)  # the command the loop applied
    Y = R.regressor(mm, q, nu, nu_c, nu_c_dot) * scale
    G = np.einsum("tij,tik->jk", Y, Y) * (t[1] - t[0])
    u = (n / scale) / np.linalg.norm(n / scale)  # Y n = 0 in the scaled parameters
    assert np.linalg.norm(G @ u) <= 1e-9 * np.linalg.norm(G)  # n is not excited at all
    Q = np.linalg.qr(np.column_stack([u, np.eye(theta.size)]))[0][:, 1 : theta.size]
    assert np.linalg.eigvalsh(Q.T @ G @ Q)[0] > 1.0  # beta of the PE condition, over 60 s
    d0 = np.linalg.norm((z[0] - star) / scale)
    dT = np.linalg.norm((z[-1] - star) / scale)
    assert d0 > 1.0 and dT < 0.5 * d0, (d0, dT)
