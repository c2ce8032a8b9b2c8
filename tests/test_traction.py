"""The traction estimate of ``nonholo validate`` (pure numpy: no engine needed).

The physics checked: a massless wheel passes ``(tau - tau_f) / rho`` to the floor along the
heading, the two wheels share the lateral constraint force ``lam``, and rolling needs
``|F_i| <= mu N_i`` (Coulomb).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import nonholo as nh
from nonholo.engines.mujoco import SLIP_TOLERANCE, slip_account, soft_contact_creep
from nonholo.scenario import load_scenario
from nonholo.validate import GRIP_MARGIN, LATERAL_MARGIN, TractionEstimate, traction_estimate

ROOT = Path(__file__).resolve().parents[1]
G = 9.81


def _analytic(path: Path, t_final: float) -> nh.SimResult:
    """The analytic run ``validate`` makes of a scenario (the controller held over dt)."""
    sc = load_scenario(path)
    sim = {**sc.sim, "t_final": t_final, "control_period": sc.sim.get("dt", 1e-3)}
    sim.pop("fast", None)
    return nh.simulate(sc.plant, sc.controller, sc.reference, sc.q0, sc.V0, **sim)


def test_paper_start_asks_nine_times_what_friction_gives():
    """scenarios/paper_circle.toml: tau(0) = 900 N m on rho = 2 m against mu m g / 2."""
    res = _analytic(ROOT / "scenarios/paper_circle.toml", 0.2)
    p = res.plant.params
    assert res.tau[0].tolist() == pytest.approx([900.0, 100.0])
    half_weight = float(p.mass) * G / 2  # 49.05 N: the wheels' share, casters unloaded
    est = traction_estimate(res, (half_weight, half_weight), 1.0)
    demand = np.max(np.abs(res.tau)) / float(p.wheel_radius)  # 450 N, at rest (lam = 0)
    assert est.peak_force == pytest.approx(demand, rel=1e-9)
    assert (est.peak_wheel, est.peak_time) == ("right", 0.0)
    assert est.limit == pytest.approx(49.05)
    assert est.friction_needed == pytest.approx(demand / half_weight, rel=1e-9)  # 9.17
    assert est.slips and est.ratio == pytest.approx(9.17, abs=0.01)
    # the friction validate would give: 1.5 x the need, rounded up to two digits
    assert est.grip_friction == 14.0 and est.grip_friction >= GRIP_MARGIN * est.friction_needed
    text = est.summary()
    assert "peaks at 450 N" in text and "mu N = 49.1 N" in text and "will slip" in text
    assert "--friction 14" in text and "[actuator] torque_limit" in text
    # with mu above the need the same run rolls
    assert not traction_estimate(res, (half_weight, half_weight), 9.2).slips


def test_demand_is_the_wheel_torque_balance_and_half_the_lateral_force():
    """|F_i| = hypot((tau_i - f phi_dot_i) / rho, lam / 2), the largest over t and i."""
    p = nh.PlatformParams(
        mass=10.0, inertia=5.0, com_offset=0.1, wheel_radius=0.2, half_track=0.25, friction=0.3
    )
    plant = nh.Platform(p)
    ctrl = nh.controllers.Backstepping(
        nh.controllers.VelocityGain(k1=2.0, k2=2.0), model=plant, k4=5.0
    )
    ref = nh.references.Circle(v=1.5, omega=1.0)
    res = nh.simulate(plant, ctrl, ref, (-0.05, -0.05, 0.0), (1.5, 1.0), t_final=2.0)
    phi_dot = plant.wheel_speeds(res.V)
    f_x = (res.tau - p.friction * phi_dot) / p.wheel_radius
    f_y = res.lam / 2
    assert np.max(np.abs(f_y)) > 1.0  # the turn's force matters here: m v w = 15 N
    N = (30.0, 28.0)
    ratio = np.hypot(f_x, f_y[:, None]) / np.array(N)
    est = traction_estimate(res, N, 0.7)
    k, i = np.unravel_index(np.argmax(ratio), ratio.shape)
    assert est.friction_needed == pytest.approx(ratio[k, i], rel=1e-12)
    assert est.peak_force == pytest.approx(ratio[k, i] * N[i], rel=1e-12)
    assert est.peak_time == res.t[k] and est.peak_wheel == ("right", "left")[i]
    assert est.lateral_force == pytest.approx(np.max(np.abs(f_y)))
    assert est.limit == pytest.approx(0.7 * N[i])
    # the torque that leaves room for the lateral force (with its margin), rounded down
    room = 0.2 * np.sqrt((0.7 * 28.0) ** 2 - (LATERAL_MARGIN * est.lateral_force) ** 2)
    assert 0.9 * room <= est.torque_limit <= room


def test_delivered_not_commanded_torque_is_what_the_floor_sees(tmp_path):
    """An [actuator] torque limit caps the demand: the estimate uses tau_applied."""
    path = tmp_path / "paper_actuator.toml"
    base = (ROOT / "scenarios/paper_circle.toml").read_text()
    path.write_text(base + "\n[actuator]\ntorque_limit = 50.0\n")
    res = _analytic(path, 0.2)
    assert np.max(np.abs(res.tau)) > 800  # the controller still asks for 900 N m
    est = traction_estimate(res, (49.05, 49.05), 1.0)
    assert est.peak_force == pytest.approx(25.0, abs=0.5)  # 50 N m / 2 m, plus a small turn
    assert not est.slips


def test_gentle_circle_is_diagnosed_as_rolling():
    """docs/validation/gentle_circle.toml (10 s): the demand stays far below mu N."""
    res = _analytic(ROOT / "docs/validation/gentle_circle.toml", 10.0)
    N = 0.6 * 10.0 * G / 2  # the wheels' 60 %: the COM 0.1 m ahead, casters at 0.25 m
    est = traction_estimate(res, (N, N), 1.0)
    assert not est.slips
    assert est.friction_needed < 0.25  # about 5 N of push against 29.4 N
    assert "can roll" in est.summary() and "--friction" not in est.summary()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"normal_force": (30.0, 0.0)}, "normal_force = [30.0, 0.0]: must be two finite loads > 0"),
        ({"normal_force": (30.0,)}, "normal_force = [30.0]: must be two finite loads > 0"),
        ({"friction": float("nan")}, "friction = nan: must be finite and > 0"),
        ({"friction": True}, "friction = True: must be a real number"),
    ],
)
def test_bad_arguments_name_the_field_and_the_rule(kwargs, message):
    res = _analytic(ROOT / "docs/validation/gentle_circle.toml", 0.01)
    args = {"normal_force": (30.0, 30.0), "friction": 1.0, **kwargs}
    with pytest.raises(ValueError) as info:
        traction_estimate(res, **args)
    assert str(info.value).startswith(message)


def test_kinematic_and_batched_runs_are_refused():
    law = nh.controllers.VelocityGain(k1=2.0, k2=2.0)
    kin = nh.simulate(
        nh.KinematicPlatform(), law, nh.references.Circle(), (0, 0, 0), t_final=0.01, fast=False
    )
    with pytest.raises(ValueError, match="must be a SimResult of a torque-loop run"):
        traction_estimate(kin, (30.0, 30.0), 1.0)
    p = nh.PlatformParams(mass=10.0, inertia=5.0, wheel_radius=0.2, half_track=0.25)
    batch = nh.simulate(
        nh.Platform(p),
        nh.controllers.ConstantTorque((1.0, 1.0)),
        nh.references.Circle(),
        np.zeros((3, 3)),
        t_final=0.01,
        fast=False,
    )
    with pytest.raises(ValueError, match="a batch of 3 robots"):
        traction_estimate(batch, (30.0, 30.0), 1.0)


def test_rounding_of_the_suggested_friction_and_torque():
    est = TractionEstimate(1.0, (46.28, 46.28), 450.0, "right", 0.0, 450.0 / 46.28, 35.6, 2.0)
    assert est.needed == "9.73"  # 9.7234 rounded up: a floor of 9.72 would not do
    assert est.grip_friction == 15.0  # 1.5 x 9.72 = 14.6, up
    assert est.torque_limit == 49.0  # 2 sqrt(46.28^2 - (1.1 x 35.6)^2) = 49.3, down
    as_dict = est.as_dict()
    assert as_dict["slips"] is True and as_dict["normal_force"] == [46.28, 46.28]
    turning = dataclasses.replace(est, lateral_force=46.28 / LATERAL_MARGIN)
    assert turning.torque_limit == 0.0  # the turn takes all of mu N: no torque limit helps
    assert "torque_limit" not in turning.summary() and "--friction 15" in turning.summary()


# ---------------------------------------------------------------------- the engine's slip account
def test_slip_account_is_empty_while_the_wheels_roll():
    """The creep floor sideways and tiny longitudinal slip are rolling, not slip."""
    V = np.array([[2.5, 1.0]] * 3)
    creep = float(soft_contact_creep(V[0], 5e-4))
    lat = np.full((3, 2), creep)  # exactly the floor
    lon = np.full((3, 2), 1e-6)
    normal = np.full((3, 2), 46.0)
    assert slip_account([0, 1, 2], V, lat, lon, normal, half_track=0.5, timestep=5e-4) == ""
    lat[1, 1] = creep + 2 * SLIP_TOLERANCE
    text = slip_account([0, 1, 2], V, lat, lon, normal, half_track=0.5, timestep=5e-4)
    assert text.startswith("the wheels began to slip at t = 1 s: the left wheel's contact point")
    assert "slid at 0.002 m/s while its centre moved at 2 m/s" in text  # v - R w = 2


def test_slip_account_names_the_onset_the_peak_and_a_lifted_wheel():
    t = np.array([0.0, 0.001, 0.002, 0.003])
    V = np.array([[0.0, 0.0], [0.006, 0.017], [-0.2, 0.02], [-0.3, 0.02]])
    lat = np.zeros((4, 2))
    lon = np.array([[0.0, 0.0], [-0.0435, -0.01], [-45.2, -2.8], [np.nan, 1.0]])
    normal = np.array([[46.3, 46.3], [0.0, 49.9], [0.0, 0.0], [0.0, 0.0]])
    text = slip_account(t, V, lat, lon, normal, half_track=0.5, timestep=5e-4)
    assert (
        "began to slip at t = 0.001 s: the right wheel's contact point slid at 0.0435 m/s" in text
    )
    assert "its centre moved at 0.0145 m/s" in text  # 0.006 + 0.5 * 0.017
    assert "the slip reached inf m/s (right wheel, t = 0.003 s)" in text  # non-finite: inf
    assert "the right wheel lost contact (normal force 0) at t = 0.001 s" in text
