"""Wheel-torque disturbances act at the plant, bounded, and the controller never sees them."""

from __future__ import annotations

import numpy as np
import pytest

import nonholo as nh
from nonholo.models.disturbance import DisturbedPlatform, TorqueDisturbance
from nonholo.scenario import parse_scenario


def test_sinusoid_values_and_bound() -> None:
    d = TorqueDisturbance("sinusoid", (2.0, -1.0), frequency=0.5, phase=0.3)
    t = np.linspace(0.0, 10.0, 1001)
    values = d(t)
    np.testing.assert_allclose(values[:, 0], 2.0 * np.sin(np.pi * t + 0.3), atol=1e-15)
    assert np.all(np.abs(values) <= d.bound + 1e-15)


def test_constant_disturbance_on_a_free_platform_is_the_analytic_acceleration() -> None:
    # tau = 0 commanded, d = (1, 1) N m at d = 0: m v' = 2 / rho exactly, w stays 0
    params = nh.PlatformParams(mass=10.0, inertia=5.0, wheel_radius=0.5)
    plant = DisturbedPlatform(params, disturbance=TorqueDisturbance("constant", (1.0, 1.0)))
    res = nh.simulate(
        plant,
        nh.controllers.ConstantTorque((0.0, 0.0)),
        nh.references.Circle(),
        q0=(0.0, 0.0, 0.0),
        t_final=2.0,
        dt=0.01,
    )
    np.testing.assert_allclose(res.V[:, 0], 2.0 / 0.5 / 10.0 * res.t, atol=1e-12)
    np.testing.assert_allclose(res.V[:, 1], 0.0, atol=1e-15)
    np.testing.assert_array_equal(res.tau, 0.0)  # the recorded torque is the commanded one


@pytest.mark.slow
def test_disturbance_degrades_backstepping_and_scales_with_amplitude() -> None:
    params = nh.PlatformParams(mass=10.0, inertia=5.0, wheel_radius=0.2)
    law = nh.controllers.VelocityGain()
    ref = nh.references.Circle(v=1.0, omega=0.5)
    ctrl = nh.controllers.Backstepping(law, model=nh.Platform(params), k4=10.0)

    def run(plant: nh.Platform) -> nh.SimResult:
        return nh.simulate(plant, ctrl, ref, q0=(0.0, 0.0, 0.0), t_final=15.0, dt=0.01, fast=False)

    undisturbed = run(nh.Platform(params))
    zero = run(DisturbedPlatform(params, disturbance=TorqueDisturbance("constant", (0.0, 0.0))))
    np.testing.assert_array_equal(zero.q, undisturbed.q)  # a zero disturbance changes nothing
    finals = []
    for a in (1.0, 2.0):
        plant = DisturbedPlatform(params, disturbance=TorqueDisturbance("constant", (a, -a)))
        res = run(plant)
        finals.append(np.linalg.norm(res.V[-1] - res.V_c[-1]))
    base = np.linalg.norm(undisturbed.V[-1] - undisturbed.V_c[-1])  # RK4 error only
    # a constant disturbance leaves a steady velocity error, linear in its size for small errors
    assert finals[0] > 1e3 * base
    assert finals[1] / finals[0] == pytest.approx(2.0, rel=0.05)


def test_constraint_force_uses_the_applied_torque() -> None:
    params = nh.PlatformParams(mass=10.0, inertia=5.0, com_offset=0.3, wheel_radius=0.5)
    dist = TorqueDisturbance("sinusoid", (1.0, 0.5), frequency=0.2)
    plant = DisturbedPlatform(params, disturbance=dist)
    res = nh.simulate(
        plant,
        nh.controllers.ConstantTorque((0.5, 0.1)),
        nh.references.Circle(),
        q0=(0.0, 0.0, 0.0),
        V0=(1.0, 0.2),
        t_final=1.0,
        dt=0.01,
    )
    _, lam = nh.Platform(params).constrained_dynamics(
        res.q, plant.kinematics(res.q, res.V), res.tau + dist(res.t)
    )
    np.testing.assert_allclose(res.lam, lam, rtol=1e-10, atol=1e-10)


def test_scenario_disturbance_table() -> None:
    data = {
        "reference": {"type": "circle"},
        "simulation": {"t_final": 1.0, "dt": 0.01},
        "disturbance": {"kind": "sinusoid", "amplitude": [1.0, -1.0], "frequency": 0.5},
    }
    sc = parse_scenario(data)
    assert isinstance(sc.plant, DisturbedPlatform)
    assert sc.plant.disturbance.kind == "sinusoid"
    assert sc.run().info["kernel"] == "compiled"  # the disturbance has a compiled form


@pytest.mark.parametrize(
    ("table", "pattern"),
    [
        ({"kind": "step"}, r"\[disturbance\] kind = 'step': must be one of"),
        ({"frequency": -1.0}, r"\[disturbance\] frequency = -1.0: must be > 0"),
        ({"amplitude": [1.0]}, r"\[disturbance\] amplitude = \[1.0\]: must be a list of 2"),
        ({"size": 1.0}, r"\[disturbance\] unknown key 'size'"),
    ],
)
def test_bad_disturbance_tables(table: dict, pattern: str) -> None:
    with pytest.raises(nh.ScenarioError, match=pattern):
        parse_scenario({"reference": {"type": "circle"}, "disturbance": table})


def test_disturbance_needs_a_torque_loop() -> None:
    with pytest.raises(nh.ScenarioError, match=r"\[disturbance\] .* needs a torque loop"):
        parse_scenario(
            {
                "reference": {"type": "circle"},
                "controller": {"torque": "none"},
                "disturbance": {"amplitude": [1.0, 1.0]},
            }
        )
