"""Sliding mode on V~ = V_c - V with a boundary layer.

Facts checked: the reaching envelope |s_i(t)| <= max(|s_i(0)| - eta t / (1 + delta), phi)
and the in-layer bound on a perturbed plant; the analytic steady state inside the layer; the
torque is continuous with the layer (max |d tau| per step -> 0 as dt -> 0, total variation per
second fixed) and chatters without it; nominal convergence; validation.
"""

from __future__ import annotations

import numpy as np
import pytest
from _robust_setup import BOUNDS, D_BAR, model, offset_starts, perturbed

import nonholo as nh
from nonholo.controllers import Backstepping, SlidingMode, VelocityGain
from nonholo.references import Circle, FigureEight

LAW = VelocityGain(k1=2.0, k2=2.0)
CIRCLE = Circle(v=2.5, omega=1.0)
EIGHT = FigureEight(amplitude=2.0, period=20.0)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("ref", "horizon"), [(CIRCLE, 10.0), (EIGHT, 20.0)], ids=["circle", "figure-eight"]
)
def test_converges_on_the_nominal_model(ref, horizon):
    m = model(0.0)
    ctrl = SlidingMode(LAW, m, k4=10.0, eta=1.0, boundary_layer=0.05, **BOUNDS)
    res = nh.simulate(m, ctrl, ref, offset_starts(ref, 0.0), t_final=horizon, dt=1e-2, fast=False)
    e = np.linalg.norm(res.e, axis=-1)
    assert e[:, 0].min() > 0.5
    assert e[:, -1].max() < 1e-4, e[:, -1].max()  # measured 5e-8 (circle), 5e-6 (eight)


@pytest.mark.slow
def test_reaching_envelope_and_layer_bound_on_a_perturbed_plant():
    # 30 % heavier plant, d = 0.3, sinusoidal disturbance at the declared bound, figure eight
    d, phi, eta = 0.3, 0.05, 1.0
    plant = perturbed(d, "sinusoid", (D_BAR, -D_BAR))
    smc = SlidingMode(LAW, model(d), k4=10.0, eta=eta, boundary_layer=phi, **BOUNDS)
    q0 = offset_starts(EIGHT, d)
    res = nh.simulate(plant, smc, EIGHT, q0, t_final=10.0, dt=5e-3, fast=False)
    s = np.abs(res.V_c - res.V)  # (N, T, 2)
    assert s[:, 0].max() > 5 * phi  # it starts well outside the layer
    reach = np.maximum(s[:, :1] - eta * res.t[None, :, None] / 1.3, phi)
    assert np.all(s <= reach), np.max(s - reach)
    np.testing.assert_allclose(smc.reaching_time(s[:, 0]), 1.3 * np.maximum(s[:, 0] - phi, 0) / eta)
    # inside the layer: |s_i| ends below the supremum of phi rho_i / (rho_i + eta mu_i + k4 mu_i phi)
    ref = EIGHT.sample(res.t, d)
    late = res.t >= 5.0
    _, V_c_dot = LAW.command_rate(res.t, res.q, res.V, ref, d)
    bound = smc.layer_bound(res.V, V_c_dot)[:, late].max(axis=1)  # (N, 2)
    assert np.all(bound < phi)
    assert np.all(s[:, late].max(axis=1) <= bound), (s[:, late].max(axis=1), bound)
    # plain backstepping on the same plant leaves a larger velocity error
    bs = nh.simulate(
        plant, Backstepping(LAW, model(d), k4=10.0), EIGHT, q0, t_final=10.0, dt=5e-3, fast=False
    )
    assert np.abs(bs.V_c - bs.V)[:, late].max() > 2 * s[:, late].max()


@pytest.mark.slow
def test_steady_state_inside_the_layer_is_the_analytic_one():
    # Constant disturbance on the circle: V_c' = 0 at the steady state, so inside the layer
    # s = -Bbar dist / (k4 mu_hat + K / phi) with K = rho + eta mu_hat, rho = (2 dbar/rho_w, 2 R dbar/rho_w).
    dist, rw, R, k4, eta, phi = (4.0, 1.0), 2.0, 0.5, 10.0, 1.0, 0.05
    plant = perturbed(0.0, "constant", dist)
    smc = SlidingMode(LAW, model(), k4=k4, eta=eta, boundary_layer=phi, **BOUNDS)
    force = np.array([(dist[0] + dist[1]) / rw, R * (dist[0] - dist[1]) / rw])
    mu_hat = np.array([10.0, 5.0])
    K = np.array([2 * D_BAR / rw, 2 * R * D_BAR / rw]) + eta * mu_hat
    res = nh.simulate(
        plant, smc, CIRCLE, (0.0, 0.0, 0.0), (2.5, 1.0), t_final=8.0, dt=5e-3, fast=False
    )
    predicted = -force / (k4 * mu_hat + K / phi)
    assert np.all(np.abs(predicted) < phi)
    # the residual is RK4's: measured relative 1.5e-6 (v) and 9.8e-6 (w) at dt = 5e-3, falling
    # by 3-4 (the kink of |v_c'| in K at v_c' = 0) and by ~18 with each halving of dt; the
    # same at 6, 8 and 12 s (the transient has decayed)
    np.testing.assert_allclose(res.V_c[-1] - res.V[-1], predicted, rtol=2e-5)


@pytest.mark.slow
def test_boundary_layer_keeps_the_torque_continuous_and_none_chatters():
    # Measured on [1, 3] s (dt = 1e-2, 5e-3, 2.5e-3): with phi = 0.05 the largest torque step
    # is 0.176, 0.088, 0.044 N m (proportional to dt: the torque is continuous) and the total
    # variation per second is 17.02 N m/s at every dt; with phi = 1e-6 the largest step stays
    # ~61 N m (about 2 K rho_w / 2: the switching term flips sign every step) and the total
    # variation per second doubles with every halving of dt (1414, 2970, 6109).
    plant = perturbed(0.0, "sinusoid", (D_BAR, -3.0))
    q0 = np.array([-0.3, -0.3, 0.2])
    V0 = LAW.command(0.0, q0, CIRCLE.sample(0.0), 0.0)
    steps, variation = {}, {}
    for phi in (0.05, 1e-6):
        smc = SlidingMode(LAW, model(), k4=10.0, eta=1.0, boundary_layer=phi, **BOUNDS)
        for dt in (1e-2, 5e-3, 2.5e-3):
            res = nh.simulate(plant, smc, CIRCLE, q0, V0, t_final=3.0, dt=dt, fast=False)
            dtau = np.abs(np.diff(res.tau[res.t >= 1.0], axis=0))
            steps[phi, dt], variation[phi, dt] = dtau.max(), dtau.sum() / 2.0
    for dt in (1e-2, 5e-3):
        assert 1.8 < steps[0.05, dt] / steps[0.05, dt / 2] < 2.2  # continuous: O(dt)
        assert variation[0.05, dt] == pytest.approx(variation[0.05, dt / 2], rel=1e-3)
        assert steps[1e-6, dt / 2] > 0.9 * steps[1e-6, dt]  # chatter: the jump does not shrink
        assert variation[1e-6, dt / 2] > 1.8 * variation[1e-6, dt]
    assert steps[1e-6, 2.5e-3] > 100 * steps[0.05, 2.5e-3]


BAD = [
    ("k4", -1.0, "must be >= 0"),
    ("eta", 0.0, "must be > 0"),
    ("boundary_layer", 0.0, "must be > 0"),
    ("boundary_layer", float("nan"), "must be finite"),
    ("mass_uncertainty", 1.2, "must be < 1"),
    ("disturbance_bound", -1.0, "must be >= 0"),
    ("friction_bound", True, "not a bool"),
]


@pytest.mark.parametrize(("field", "value", "rule"), BAD)
def test_bad_fields_raise_naming_field_and_rule(field, value, rule):
    with pytest.raises(ValueError) as err:
        SlidingMode(LAW, model(), **{field: value})
    assert str(err.value).startswith(field) and rule in str(err.value), str(err.value)


def test_bad_parts_raise():
    with pytest.raises(ValueError, match=r"kinematic.*KinematicController"):
        SlidingMode(None, model())
    with pytest.raises(ValueError, match=r"model.*Platform"):
        SlidingMode(LAW, None)
    assert SlidingMode(LAW, model(), k4=0.0).k4 == 0.0  # a pure sliding mode is allowed
