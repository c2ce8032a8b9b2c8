"""The mobile manipulator in MuJoCo against the analytic whole-body model.

Facts checked: MuJoCo's joint-space mass matrix and bias forces equal nonholo's recursive
Newton-Euler ones (the arm on a fixed base, and the whole body through the map from the
analytic coordinates to the free joint's); total mass and centre of mass agree; a short
closed-loop run on the engine follows the analytic model within the platform's model error;
a saved manipulator run rebuilds its arm.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from testdeps import require

mujoco = require("mujoco")

import nonholo as nh  # noqa: E402
from nonholo.engines.mujoco_arm import (  # noqa: E402
    EngineManipulatorResult,
    MujocoManipulator,
    arm_definition,
    deck_height,
    manipulator_from_definition,
    manipulator_mjcf,
)
from nonholo.manipulator.arm import Joint, Payload, carrying  # noqa: E402
from nonholo.manipulator.controllers import WholeBodyIOL  # noqa: E402
from nonholo.manipulator.references import EECircle, WholeBodyReference  # noqa: E402

PARAMS = nh.PlatformParams(
    mass=12.0, inertia=3.5, com_offset=0.1, wheel_radius=0.15, half_track=0.3
)


def planar() -> nh.MobileManipulator:
    arm = nh.PlanarArm(
        lengths=[0.5, 0.4], masses=[2.0, 1.2], com=[0.22, 0.17], inertias=[0.05, 0.03]
    )
    return nh.MobileManipulator(nh.Platform(PARAMS), arm, (0.2, 0.0, 0.0))


def spatial() -> nh.MobileManipulator:
    # URDF-style joints with offsets, tilted frames, skew axes and full inertia tensors
    joints = [
        Joint(
            xyz=(0.0, 0.0, 0.1),
            rpy=(0.0, 0.0, 0.3),
            axis=(0, 0, 1),
            mass=1.5,
            com=(0.01, 0.02, 0.08),
            inertia=(0.02, 0.025, 0.015, 0.001, -0.002, 0.003),
        ),
        Joint(
            xyz=(0.05, 0.0, 0.15),
            rpy=(np.pi / 2, 0.2, -0.1),
            axis=(0, 0.6, 0.8),
            mass=1.0,
            com=(0.15, 0.0, 0.01),
            inertia=(0.004, 0.02, 0.02, 0.0005, 0.0, 0.001),
        ),
        Joint(
            xyz=(0.3, 0.0, 0.0),
            rpy=(-0.4, 0.1, 0.5),
            axis=(1, 0, 0),
            mass=0.6,
            com=(0.1, 0.01, 0.0),
            inertia=(0.002, 0.01, 0.01, 0.0, 0.0003, 0.0),
        ),
    ]
    arm = nh.SpatialArm(joints=joints, tool=(0.2, 0.0, 0.0))
    return nh.MobileManipulator(nh.Platform(PARAMS), arm, (0.15, 0.05, 0.02, 0.0, 0.0, 0.4))


def planar_loaded() -> nh.MobileManipulator:
    """The planar robot carrying a 3 kg point mass at its tool (the robust study's payload)."""
    return dataclasses.replace(planar(), payload=Payload(mass=3.0))


def spatial_loaded() -> nh.MobileManipulator:
    """The spatial robot with an offset payload of full inertia."""
    load = Payload(mass=2.0, com=(0.25, 0.03, -0.02), inertia=(0.004, 0.003, 0.002))
    return dataclasses.replace(spatial(), payload=load)


ROBOTS = [planar, spatial, planar_loaded, spatial_loaded]
IDS = ["planar", "spatial", "planar+payload", "spatial+payload"]


def _set(engine: MujocoManipulator, data, q: np.ndarray, q_dot: np.ndarray) -> np.ndarray:
    """Pose the engine at analytic ``(q, q_dot)`` (upright, wheels locked); returns T(q).

    T maps analytic velocities (x_dot, y_dot, theta_dot, q_dot_arm) to MuJoCo's: the free
    joint's linear velocity is the chassis frame's (the axle midpoint, d behind the tracked
    point) in world axes, its angular velocity in body axes (= world z when upright).
    """
    d, rho = float(PARAMS.com_offset), float(PARAMS.wheel_radius)
    x, y, th = q[:3]
    m = engine.mj_model
    data.qpos[:] = 0.0
    data.qpos[:3] = [x - d * np.cos(th), y - d * np.sin(th), rho]
    data.qpos[3:7] = [np.cos(th / 2), 0.0, 0.0, np.sin(th / 2)]
    ids = engine.arm_ids
    data.qpos[ids["qpos"]] = q[3:]
    T = np.zeros((m.nv, q.size))
    T[0, 0], T[1, 1], T[0, 2], T[1, 2], T[5, 2] = 1.0, 1.0, d * np.sin(th), -d * np.cos(th), 1.0
    T[ids["dof"], np.arange(3, q.size)] = 1.0
    data.qvel[:] = T @ q_dot
    mujoco.mj_forward(m, data)
    return T


@pytest.mark.parametrize("make", ROBOTS, ids=IDS)
def test_mass_matrix_and_bias_equal_the_newton_euler_model(make, rng):
    mm = make()
    engine = MujocoManipulator(mm)
    m = engine.mj_model
    data = mujoco.MjData(m)
    d = float(PARAMS.com_offset)
    M_mj = np.zeros((m.nv, m.nv))
    dof = engine.arm_ids["dof"]
    for _ in range(5):
        q = np.concatenate([rng.uniform(-2, 2, 2), rng.uniform(-np.pi, np.pi, 1 + mm.n_joints)])
        q_dot = rng.normal(size=mm.n_q)
        # the arm on a fixed base: chassis at rest
        base_still = np.concatenate([np.zeros(3), q_dot[3:]])
        _set(engine, data, q, base_still)
        mujoco.mj_fullM(m, data, M_mj)
        M = mm.mass_matrix(q)
        np.testing.assert_allclose(M_mj[np.ix_(dof, dof)], M[3:, 3:], rtol=0, atol=1e-10)
        np.testing.assert_allclose(
            data.qfrc_bias[dof], mm.bias(q, base_still)[3:], rtol=0, atol=1e-9
        )
        # the whole body: virtual work through T, plus M_mj T_dot q_dot (MuJoCo's qacc is the
        # free joint's velocity rate, T q_ddot + T_dot q_dot)
        T = _set(engine, data, q, q_dot)
        mujoco.mj_fullM(m, data, M_mj)
        np.testing.assert_allclose(T.T @ M_mj @ T, M, rtol=0, atol=1e-10)
        th, w = q[2], q_dot[2]
        T_dot_qd = np.zeros(m.nv)
        T_dot_qd[:2] = d * w**2 * np.array([np.cos(th), np.sin(th)])
        np.testing.assert_allclose(
            T.T @ (data.qfrc_bias + M_mj @ T_dot_qd), mm.bias(q, q_dot), rtol=0, atol=1e-9
        )


@pytest.mark.parametrize("make", ROBOTS, ids=IDS)
def test_total_mass_and_centre_of_mass_match(make, rng):
    mm = make()
    engine = MujocoManipulator(mm)
    m = engine.mj_model
    data = mujoco.MjData(m)
    q = np.concatenate([rng.uniform(-1, 1, 2), rng.uniform(-np.pi, np.pi, 1 + mm.n_joints)])
    _set(engine, data, q, np.zeros(mm.n_q))
    links = carrying(mm.arm, mm.payload)  # the last link with the payload, as the model has it
    total = PARAMS.mass + links.masses.sum()
    assert m.body_subtreemass[0] == pytest.approx(total, rel=1e-14)
    f = mm.frames(q)
    com = (PARAMS.mass * f.o_B + links.masses @ f.c) / total
    # heights: the platform's own COM at com_height = 0 (the floor); B's z = 0 is the deck
    lift = PARAMS.wheel_radius + deck_height(PARAMS)
    com[2] += links.masses.sum() * lift / total
    np.testing.assert_allclose(data.subtree_com[0], com, rtol=0, atol=1e-12)
    ee = data.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "ee")]
    np.testing.assert_allclose(
        ee, mm.ee_position(q) + np.array([0.0, 0.0, lift]), rtol=0, atol=1e-12
    )


def test_mjcf_gravity_and_errors():
    mm = nh.MobileManipulator(planar().platform, planar().arm, (0.2, 0.0, 0.0), gravity=0.0)
    assert 'gravity="0 0 -0.0"' in manipulator_mjcf(mm)
    with pytest.raises(ValueError, match=r"mm = .*must be a nonholo\.MobileManipulator"):
        manipulator_mjcf(PARAMS)
    thin = nh.PlanarArm(lengths=[0.5], masses=[1.0])  # inertia m l^2 / 12 I_3: A + B >= C holds
    bad = nh.SpatialArm(joints=[Joint(inertia=(0.01, 0.01, 0.03))])
    manipulator_mjcf(nh.MobileManipulator(planar().platform, thin))
    with pytest.raises(ValueError, match=r"arm.inertias\[0\] = .*break A \+ B >= C"):
        manipulator_mjcf(nh.MobileManipulator(planar().platform, bad))
    with pytest.raises(ValueError, match=r"timestep = -1\.0: must be finite and > 0"):
        MujocoManipulator(planar(), timestep=-1.0)
    with pytest.raises(ValueError, match=r"plant = .*must be a nonholo\.MobileManipulator"):
        MujocoManipulator.from_platform(planar().platform)
    twin = MujocoManipulator.from_platform(planar(), timestep=1e-3)
    assert twin.timestep == 1e-3 and twin.mj_model.opt.timestep == 1e-3
    assert 'solref="0.004 1"' in twin.xml.split('geom2="caster_front"')[1].split("/>")[0]


@pytest.mark.parametrize("make", [planar, spatial], ids=["planar", "spatial"])
def test_saved_arm_definition_rebuilds_the_robot(make, rng):
    mm = make()
    platform = {"model": "physical", **PARAMS.as_dict()}
    back = manipulator_from_definition(json.loads(json.dumps(platform)), arm_definition(mm))
    q = np.concatenate([rng.normal(size=3), rng.normal(size=mm.n_joints)])
    np.testing.assert_allclose(back.mass_matrix(q), mm.mass_matrix(q), rtol=0, atol=1e-14)
    np.testing.assert_allclose(back.arm_points(q), mm.arm_points(q), rtol=0, atol=1e-14)
    with pytest.raises(ValueError, match="not a saved arm definition"):
        manipulator_from_definition(platform, '{"type": "planar"}')


def _law(mm: nh.MobileManipulator) -> WholeBodyIOL:
    return WholeBodyIOL(
        mm,
        kp=25.0,
        kd=10.0,
        weights=[4, 4, 1, 1],
        posture=[0.0, 1.5708],
        k_posture=4.0,
        k_null=4.0,
    )


REF = WholeBodyReference(EECircle(center=(0.75, 0.0), radius=0.15, period=3.0, drift=(0.15, 0.0)))
Q0 = np.array([0.0, 0.0, 0.0, -0.3, 1.5])


def _spatial_case() -> tuple[nh.MobileManipulator, WholeBodyReference, np.ndarray]:
    mm = spatial()
    q0 = np.array([0.0, 0.0, 0.0, 2.5, 2.5, 2.5])
    ee0 = mm.ee_position(q0)  # start on the circle: gravity, not a transient, loads the arm
    ref = EECircle(center=ee0 - [0.1, 0.0, 0.0], radius=0.1, period=3.0, drift=(0.1, 0.0))
    return mm, WholeBodyReference(ref), q0


@pytest.mark.slow
@pytest.mark.parametrize("case", ["planar", "spatial"])
def test_closed_loop_on_the_engine_follows_the_analytic_model(case):
    """The engine converges, at first order in its timestep, to the analytic model with the
    wheels' spin inertia; it differs from the nominal model by that inertia and that term.

    The engine's wheels spin with J = f m rho^2 each, which adds (2 J / rho^2) (v^2 + R^2 w^2)
    / 2 to the kinetic energy: the analytic model with mass m + 2 J / rho^2 and inertia
    I + 2 J (R^2 - d^2) / rho^2 at the tracked point has the same. What is left is the
    engine's semi-implicit Euler step and its contact creep (timeconst = 4 timesteps), both
    proportional to the timestep.
    """
    mm, ref, q0 = (planar(), REF, Q0) if case == "planar" else _spatial_case()
    law = _law(mm) if case == "planar" else WholeBodyIOL(mm, kp=25.0, kd=10.0)
    kw = {"t_final": 1.0, "dt": 2e-3, "control_period": 2e-3}
    runs = [
        nh.simulate(MujocoManipulator(mm, timestep=h), law, ref, q0, **kw) for h in (5e-4, 2.5e-4)
    ]
    r = runs[0]
    assert isinstance(r, EngineManipulatorResult) and r.plant is mm
    p = PARAMS
    dm = 2 * 1e-3 * p.mass  # 2 J / rho^2 with the default spin_inertia_fraction 1e-3
    spun = dataclasses.replace(
        p, mass=p.mass + dm, inertia=p.inertia + dm * (p.half_track**2 - p.com_offset**2)
    )
    c = nh.simulate(nh.MobileManipulator(nh.Platform(spun), mm.arm, mm.mount), law, ref, q0, **kw)
    a = nh.simulate(mm, law, ref, q0, **kw)
    # rolling without slip: the lateral slip is the soft-contact creep floor
    # dmax timeconst |v w| / 2 (docs/validation.md), the longitudinal one far below it
    creep = 0.5 * 0.95 * 4 * 5e-4 * np.abs(r.nu[:, 0] * r.nu[:, 1])
    assert np.abs(r.slip_lateral).max() == pytest.approx(creep.max(), rel=0.01)
    assert np.abs(r.slip_longitudinal).max() < 1e-5
    assert r.normal_force.min() > 10.0  # every wheel carries load
    # first order in the timestep (measured 2.41e-5 -> 1.21e-5 m at the end effector planar,
    # 2.10e-5 -> 1.05e-5 m spatial)
    ee = [np.linalg.norm(run.ee - c.ee, axis=-1).max() for run in runs]
    pos = [np.abs(run.q_full[:, :2] - c.q_full[:, :2]).max() for run in runs]
    assert 1.8 < ee[0] / ee[1] < 2.2 and 1.8 < pos[0] / pos[1] < 2.2
    assert ee[0] < 5e-5
    # against the nominal model: the spin-inertia term (nominal vs spun model: 1.35e-4 rad in
    # the planar q2, 3.4e-5 rad spatial) plus the first-order term above (<= 6e-5 rad)
    spin = np.abs(a.q_full - c.q_full).max()
    assert spin == pytest.approx(1.35e-4 if case == "planar" else 3.4e-5, rel=0.05)
    assert np.abs(r.q_full - a.q_full).max() < 2e-4
    assert np.linalg.norm(r.ee - a.ee, axis=-1).max() < 5e-5
    # both track the end-effector circle, from the same start
    assert r.ee_error[0] == pytest.approx(a.ee_error[0], rel=1e-12)
    assert r.ee_error[-1] < 0.01 and a.ee_error[-1] < 0.01


@pytest.mark.slow
def test_rendered_manipulator_frame_shows_the_arm(tmp_path, monkeypatch):
    from PIL import Image

    from nonholo.engines import mujoco_render

    if all(mujoco_render._find_library(lib) is None for _, lib, _ in mujoco_render.BACKENDS):
        pytest.skip("neither libEGL nor libOSMesa is installed")
    mm = planar()
    res = nh.simulate(mm, _law(mm), REF, Q0, t_final=0.2, dt=1e-2)
    res.save(tmp_path / "mm")
    with np.load(tmp_path / "mm" / "result.npz") as npz:
        assert {"platform", "arm", "joints"} <= set(npz.files)
        platform_only = {k: npz[k] for k in ("t", "q", "V", "platform")}
    np.savez(tmp_path / "platform.npz", **platform_only)
    monkeypatch.setattr(mujoco_render.shutil, "which", lambda name: None)
    frames = []
    for name in ("mm/result.npz", "platform.npz"):
        out = mujoco_render.render_result(
            tmp_path / name,
            tmp_path / (name.replace("/", "_") + ".gif"),
            fps=5,
            width=160,
            height=120,
        )
        with Image.open(out) as gif:
            frames.append(np.asarray(gif.convert("RGB"), dtype=int))
    arm_green = [(f[..., 1] > f[..., 0] + 50) & (f[..., 1] > f[..., 2] + 50) for f in frames]
    assert arm_green[0].sum() > 50  # the arm's links are drawn
    assert arm_green[1].sum() == 0  # nothing of that colour without the arm
    changed = np.abs(frames[0] - frames[1]).sum(axis=-1) > 30
    assert changed[arm_green[0]].mean() > 0.9  # the frames differ where the arm is
