"""MuJoCo as an independent plant: the generated model, no-slip agreement, slip, validation.

Tolerances. The engine differs from the analytic model by terms the model does not have:

* wheel spin inertia ``J = f_s m rho^2`` per wheel (``spin_inertia_fraction`` f_s = 1e-3):
  ``Mbar`` gains ``diag(2 J / rho^2, 2 J R^2 / rho^2)``, so under constant torques from rest
  ``V_engine = Mbar Mbar_J^-1 V_model`` exactly, which the tests check to 5e-4 relative (what
  is left: the soft contact's rolling radius, ``rho`` less half the ~3e-5 m penetration, and
  the contact's settling);
* soft-contact creep: MuJoCo drives a contact's slip velocity to zero at the rate
  ``b = 2 / (dmax timeconst)`` but leaves the ``J_dot q_dot`` term out of the constraint, so a
  wheel turning at ``(v, w)`` slides sideways at ``dmax timeconst |v w| / 2`` (dmax = 0.95,
  timeconst = 4 timesteps); the tests bound the lateral slip by 1.05 times that plus 1e-7 m/s.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import typing

import numpy as np
import pytest

from testdeps import require

mujoco = require("mujoco")

import nonholo as nh  # noqa: E402
from nonholo.cli import main  # noqa: E402
from nonholo.controllers import (  # noqa: E402
    Backstepping,
    ConstantTorque,
    TorqueController,
    TorqueOutput,
    VelocityGain,
)
from nonholo.engines import mujoco as engine  # noqa: E402
from nonholo.engines.mujoco import (  # noqa: E402
    CONTACT_TIMECONST_STEPS,
    EngineResult,
    MujocoPlatform,
    platform_mjcf,
    soft_contact_creep,
)
from nonholo.references import Circle  # noqa: E402
from nonholo.scenario import parse_scenario  # noqa: E402

PARAMS = nh.PlatformParams(
    mass=10.0, inertia=5.0, com_offset=0.1, wheel_radius=0.2, half_track=0.25, friction=0.0
)
DMAX = 0.95  # MuJoCo's default solimp dmax


def test_creep_formula_uses_the_wheel_contacts_of_the_generated_model():
    """soft_contact_creep's dmax and time constant are those the wheel-floor contacts get."""
    plant = MujocoPlatform(PARAMS, timestep=2.5e-4)
    m = plant.mj_model
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    wheels = [i for i in range(m.npair) if floor == m.pair_geom1[i] and m.pair_dim[i] == 3]
    assert len(wheels) == 2
    for i in wheels:
        assert m.pair_solref[i, 0] == pytest.approx(CONTACT_TIMECONST_STEPS * 2.5e-4)
        assert m.pair_solimp[i, 1] == DMAX
    V = np.array([[0.5, 0.5], [1.5, -1.0]])
    np.testing.assert_allclose(
        soft_contact_creep(V, 2.5e-4), 0.5 * DMAX * 4 * 2.5e-4 * np.array([0.25, 1.5]), rtol=1e-15
    )


def creep_bound(res: EngineResult, timestep: float) -> float:
    """The soft-contact creep speed of the module docstring, with 5 % margin, plus 1e-7 m/s."""
    return 1.05 * float(np.max(soft_contact_creep(res.V, timestep))) + 1e-7


# ---------------------------------------------------------------------- the generated model
@pytest.mark.parametrize("model", ["physical", "paper"])
def test_generated_totals_equal_the_analytic_model(model):
    """Total mass, COM and yaw inertia about the axle midpoint equal Platform's Mbar."""
    plant = MujocoPlatform(PARAMS, model=model, com_height=0.05)
    m = plant.mj_model
    data = mujoco.MjData(m)
    data.qpos[2] = PARAMS.wheel_radius  # wheels just touching the floor, chassis level
    mujoco.mj_forward(m, data)
    assert np.sum(m.body_mass) == pytest.approx(PARAMS.mass, rel=1e-12)
    chassis = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "chassis")
    com = data.subtree_com[chassis]
    c = PARAMS.com_offset if model == "physical" else 0.0
    np.testing.assert_allclose(com, [c, 0.0, 0.05], atol=1e-12)
    # Joint-space inertia of the free joint at the axle midpoint (the chassis frame), with
    # the whole tree: M[0, 0] = m, M[5, 5] = yaw inertia about the axle, M[1, 5] = m c.
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, data, M)
    Mbar = nh.Platform(PARAMS, model).reduced_mass_matrix(np.zeros(3))
    assert M[0, 0] == pytest.approx(Mbar[0, 0], rel=1e-12)
    assert M[5, 5] == pytest.approx(Mbar[1, 1], rel=1e-12)
    assert M[1, 5] == pytest.approx(PARAMS.mass * c, abs=1e-12)
    # the only inertia the analytic model lacks: each wheel's spin, J = 1e-3 m rho^2
    hinge = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "wheel_right")]
    assert M[hinge, hinge] == pytest.approx(1e-3 * PARAMS.mass * PARAMS.wheel_radius**2)


def test_tracked_point_and_velocity_are_read_back():
    q0, V0 = (0.3, -0.2, 2.5), (0.4, -0.3)
    plant = MujocoPlatform(PARAMS)
    q, V, residual = plant.read_state(plant.initial_data(q0, V0))
    np.testing.assert_allclose(q, q0, atol=1e-12)
    np.testing.assert_allclose(V, V0, atol=1e-12)
    assert abs(residual) < 1e-12


# ---------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"friction": math.nan}, "friction = nan: must be finite and > 0"),
        ({"friction": -0.5}, "friction = -0.5: must be finite and > 0"),
        ({"timestep": 0.0}, "timestep = 0.0: must be finite and > 0"),
        ({"com_height": -1.0}, "com_height = -1.0: must be finite and >= 0"),
        ({"wheel_mass_fraction": 0.3}, "wheel_mass_fraction = 0.3: must be in (0, 0.25)"),
        ({"spin_inertia_fraction": math.inf}, "spin_inertia_fraction = inf"),
        ({"model": "rigid"}, "model = 'rigid': must be one of physical, paper"),
    ],
)
def test_invalid_settings_are_rejected_before_any_mjcf(monkeypatch, kwargs, message):
    def built(*args, **kw):
        raise AssertionError("the MJCF was built from invalid input")

    monkeypatch.setattr(engine, "_layout", built)
    with pytest.raises(ValueError) as exc:
        MujocoPlatform(PARAMS, **kwargs)
    assert message in str(exc.value)


def test_mujoco_accepts_nan_friction_that_nonholo_refuses(tmp_path, monkeypatch):
    """Why the checks must be nonholo's: MuJoCo compiles a NaN friction coefficient.

    (MuJoCo 4 prints a warning, logs it to MUJOCO_LOG.TXT in the working directory, and
    compiles the pair with its default coefficient, 1.)
    """
    monkeypatch.chdir(tmp_path)
    xml = platform_mjcf(PARAMS, friction=0.5).replace('friction="0.5 0.5', 'friction="nan nan')
    assert xml.count('friction="nan nan') == 2
    model = mujoco.MjModel.from_xml_string(xml)
    assert not np.any(model.pair_friction[:, 0] == 0.5)  # not what the text asked for
    with pytest.raises(ValueError, match="friction = nan"):
        MujocoPlatform(PARAMS, friction=math.nan)
    with pytest.raises(ValueError, match="friction = nan: must be finite"):
        nh.PlatformParams(friction=math.nan)  # the viscous wheel friction (hinge damping)


def test_batched_and_paper_inconsistent_params_are_rejected():
    with pytest.raises(ValueError, match="one robot"):
        MujocoPlatform(PARAMS.replace(mass=np.array([9.0, 10.0])))
    with pytest.raises(ValueError, match="paper model needs inertia > mass"):
        MujocoPlatform(PARAMS.replace(com_offset=1.0), model="paper")
    plant = MujocoPlatform(PARAMS)
    with pytest.raises(ValueError, match="whole multiple of the engine timestep"):
        nh.simulate(plant, ConstantTorque(), Circle(), (0, 0, 0), t_final=0.007, dt=7e-4)
    with pytest.raises(ValueError, match="method = 'dop853'"):
        nh.simulate(plant, ConstantTorque(), Circle(), (0, 0, 0), t_final=0.01, method="dop853")
    with pytest.raises(ValueError, match="one robot"):
        nh.simulate(plant, ConstantTorque(), Circle(), np.zeros((2, 3)), t_final=0.01)


# ---------------------------------------------------------------------- physics
def test_no_slip_constant_torques_follow_the_model_with_spin_inertia():
    """From rest under constant torques (d = 0: no coupling) V is linear in t on both plants."""
    p = PARAMS.replace(com_offset=0.0)
    plant = MujocoPlatform(p)
    tau = (0.6, 0.2)
    res = nh.simulate(plant, ConstantTorque(tau), Circle(), (0, 0, 0), t_final=1.0, dt=1e-3)
    model = nh.simulate(
        nh.Platform(p), ConstantTorque(tau), Circle(), (0, 0, 0), t_final=1.0, dt=1e-3
    )
    J = 1e-3 * p.mass * p.wheel_radius**2
    scale = np.array(
        [
            p.mass / (p.mass + 2 * J / p.wheel_radius**2),
            p.inertia / (p.inertia + 2 * J * p.half_track**2 / p.wheel_radius**2),
        ]
    )
    np.testing.assert_allclose(model.V[-1], [0.4, 0.1], rtol=1e-12)  # V = Bbar tau t / Mbar
    np.testing.assert_allclose(res.V[-1], scale * model.V[-1], rtol=5e-4)
    # against the massless-wheel model itself: within 2 f_s + 5e-4
    np.testing.assert_allclose(res.V[-1], model.V[-1], rtol=2e-3 + 5e-4)
    assert np.max(np.abs(res.slip_lateral)) <= creep_bound(res, plant.timestep)
    assert np.max(np.abs(res.constraint_residual)) <= creep_bound(res, plant.timestep)
    assert np.max(np.abs(res.slip_longitudinal)) < 1e-5
    # the wheels carry a steady share of the weight; the casters the rest
    assert np.all(res.normal_force[10:] > 0.25 * p.mass * engine.GRAVITY)


def test_large_torques_show_up_as_slip():
    """Torques asking for more traction than mu N spin the wheels and slide the robot."""
    plant = MujocoPlatform(PARAMS, friction=1.0)
    gentle = nh.simulate(plant, ConstantTorque((0.6, 0.2)), Circle(), (0, 0, 0), t_final=0.5)
    hard = nh.simulate(plant, ConstantTorque((8.0, 2.0)), Circle(), (0, 0, 0), t_final=0.5)
    # (8 + 2) N m / 0.2 m = 50 N of traction against mu * m g = 98 N shared with the casters
    no_slip = creep_bound(gentle, plant.timestep)
    assert np.max(np.abs(gentle.slip_lateral)) <= no_slip
    assert np.max(np.abs(hard.slip_lateral)) > 100 * no_slip
    assert np.max(np.abs(hard.slip_longitudinal)) > 1.0
    assert np.max(np.abs(hard.constraint_residual)) > 100 * no_slip


@pytest.mark.slow
def test_backstepping_tracks_the_circle_in_mujoco():
    """Backstepping(VelocityGain) on the engine: converges, and stays on the model's run."""
    plant = MujocoPlatform(PARAMS)
    law = VelocityGain(k1=2.0, k2=2.0)
    ctrl = Backstepping(law, model=plant.analytic, k4=5.0)
    ref = Circle(v=0.5, omega=0.5)
    kw = {"t_final": 6.0, "dt": 1e-3}
    res = nh.simulate(plant, ctrl, ref, (-0.1, -0.1, 0.0), (0.5, 0.5), **kw)
    model = nh.simulate(
        plant.analytic, ctrl, ref, (-0.1, -0.1, 0.0), (0.5, 0.5), control_period=1e-3, **kw
    )
    err = np.hypot(res.e[:, 0], res.e[:, 1])
    assert err[0] == pytest.approx(math.hypot(0.1, 0.1))
    assert err[-1] < 0.03 * err[0]
    assert np.max(np.abs(res.q - model.q)) < 1e-3
    assert np.max(np.abs(res.V - model.V)) < 1e-3
    assert np.max(np.abs(res.slip_lateral)) <= creep_bound(res, plant.timestep)
    assert isinstance(res.plant, nh.Platform) and res.info["engine"]["engine"] == "mujoco"


def test_engine_result_saves_its_diagnostics(tmp_path):
    plant = MujocoPlatform(PARAMS)
    res = nh.simulate(plant, ConstantTorque((0.5, 0.5)), Circle(), (0, 0, 0), t_final=0.1)
    res.save(tmp_path)
    with np.load(tmp_path / "result.npz") as npz:
        for name in ("slip_lateral", "slip_longitudinal", "normal_force", "constraint_residual"):
            np.testing.assert_array_equal(npz[name], getattr(res, name))


# ---------------------------------------------------------------------- validate
SCENARIO = """
[platform]
mass = 10.0
inertia = 5.0
com_offset = 0.1
wheel_radius = 0.2
half_track = 0.25
[reference]
type = "circle"
v = 0.5
omega = 0.5
[initial]
q = [-0.05, -0.05, 0.0]
V = [0.5, 0.5]
[simulation]
t_final = 2.0
dt = 0.001
"""


@pytest.mark.slow
def test_cli_validate_writes_validation_json(tmp_path, capsys):
    path = tmp_path / "circle.toml"
    path.write_text(SCENARIO)
    out = tmp_path / "out"
    assert main(["validate", str(path), "--engine", "mujoco", "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir()} == {
        "manifest.json",  # the run directory's manifest (nonholo.rundir), written last
        "validation.json",
        "validation_differences.png",
        "validation_slip.png",
    }
    report = json.loads((out / "validation.json").read_text())
    for key in ("x", "y", "theta", "v", "w"):
        assert 0 <= report["differences"][key]["rms"] <= report["differences"][key]["max"] < 1e-3
    diag = report["engine_diagnostics"]
    assert diag["max_lateral_slip"] <= 1.05 * diag["max_soft_contact_creep"] + 1e-7
    assert report["settings"]["engine"]["timestep"] == 5e-4
    assert report["settings"]["simulation"]["control_period"] == 1e-3
    assert "max lateral slip" in capsys.readouterr().out


def test_cli_validate_bad_friction_is_one_line_and_writes_nothing(tmp_path, capsys):
    path = tmp_path / "circle.toml"
    path.write_text(SCENARIO)
    out = tmp_path / "out"
    argv = ["validate", str(path), "--engine", "mujoco", "--out", str(out), "--friction", "nan"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--friction = nan: must be finite and > 0" in err
    assert not out.exists()


def test_validate_refuses_the_kinematic_loop():
    from nonholo.validate import validate

    data = {"reference": {"type": "circle"}, "controller": {"torque": "none"}}
    with pytest.raises(ValueError, match="torque-loop scenario"):
        validate(parse_scenario(data, "kin.toml"))


@pytest.mark.slow
def test_hinge_damping_is_the_viscous_wheel_friction():
    """Constant torques against friction f: v -> tau rho / f, whatever the spin inertia."""
    p = PARAMS.replace(com_offset=0.0, friction=2.0)
    tau = 0.5
    res = nh.simulate(
        MujocoPlatform(p), ConstantTorque((tau, tau)), Circle(), (0, 0, 0), t_final=3.0
    )
    # m v_dot = 2 tau / rho - 2 f v / rho^2: time constant m rho^2 / (2 f) = 0.1 s
    assert res.V[-1, 0] == pytest.approx(tau * p.wheel_radius / p.friction, rel=1e-4)
    assert abs(res.V[-1, 1]) < 1e-9


@pytest.mark.slow
def test_paper_model_with_a_disturbance_and_a_held_controller():
    """model="paper" (COM on the axle), a sinusoidal wheel disturbance, a 10 ms hold."""
    from nonholo.models import DisturbedPlatform, TorqueDisturbance

    p = PARAMS.replace(com_offset=0.3)
    disturbed = DisturbedPlatform(
        p, "paper", disturbance=TorqueDisturbance("sinusoid", (0.2, -0.1), frequency=0.5)
    )
    plant = MujocoPlatform.from_platform(disturbed)
    assert plant.analytic is disturbed
    ctrl = Backstepping(VelocityGain(), model=nh.Platform(p, "paper"), k4=5.0)
    kw = {"t_final": 3.0, "dt": 1e-3, "control_period": 1e-2}
    args = (Circle(v=0.5, omega=0.5), (-0.05, -0.05, 0.0), (0.5, 0.5))
    res = nh.simulate(plant, ctrl, *args, **kw)
    model = nh.simulate(disturbed, ctrl, *args, **kw)
    np.testing.assert_array_equal(res.tau[:10], np.broadcast_to(res.tau[0], (10, 2)))  # held
    assert np.max(np.abs(res.q - model.q)) < 1e-3
    assert np.max(np.abs(res.V - model.V)) < 1e-3
    assert np.max(np.abs(res.slip_lateral)) <= creep_bound(res, plant.timestep)


def test_cli_validate_without_mujoco_says_how_to_install(tmp_path, capsys, monkeypatch):
    path = tmp_path / "circle.toml"
    path.write_text(SCENARIO)
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco fails
    assert main(["validate", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'nonholo[mujoco]'" in err
    assert not (tmp_path / "out").exists()


@dataclasses.dataclass(frozen=True, eq=False)
class _PIVelocity(TorqueController):
    """Test-only stateful law: tau = Bbar^-1 Mbar (kp (V_c - V) + ki z), z_dot = V_c - V."""

    model: nh.Platform
    V_c: tuple[float, float] = (0.3, 0.2)
    kp: float = 4.0
    ki: float = 2.0
    n_states: typing.ClassVar[int] = 2

    def output(self, t, q, V, z, ref):
        err = np.asarray(self.V_c) - V
        acc = self.kp * err + self.ki * z
        tau = self.model.inverse_dynamics(q, V, acc)
        return TorqueOutput(tau, np.broadcast_to(self.V_c, V.shape).copy(), err)


def test_controller_state_is_integrated_by_explicit_euler():
    plant = MujocoPlatform(PARAMS)
    ctrl = _PIVelocity(plant.analytic)
    kw = {"t_final": 1.0, "dt": 1e-3}
    res = nh.simulate(plant, ctrl, Circle(), (0.0, 0.0, 0.0), **kw)
    model = nh.simulate(plant.analytic, ctrl, Circle(), (0.0, 0.0, 0.0), control_period=1e-3, **kw)
    # z_{k+1} = z_k + dt (V_c - V_k), with V_k the velocity the engine reported at t_k
    np.testing.assert_allclose(
        res.z[1:], res.z[:-1] + 1e-3 * (res.V_c[:-1] - res.V[:-1]), rtol=0, atol=1e-15
    )
    np.testing.assert_allclose(res.z[0], 0.0)
    dV = np.max(np.abs(res.V - model.V))
    assert dV < 1e-3
    # both runs advance z by the same Euler sums, so |z_e - z_m| <= t_final * max |V_e - V_m|
    assert np.max(np.abs(res.z - model.z)) <= 1.0 * dV + 1e-15
    assert np.max(np.abs(res.slip_longitudinal)) < 1e-5  # the wheels grip throughout
