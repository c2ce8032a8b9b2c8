"""SimResult: derived quantities, the files it writes, and the tracking metrics."""

from __future__ import annotations

import csv
import io
import json

import numpy as np
import pytest

import nonholo as nh
from nonholo.analysis import settling_time, tracking_metrics
from nonholo.controllers import Backstepping, VelocityGain
from nonholo.references import Circle, FigureEight

PARAMS = {"mass": 7.0, "inertia": 2.5, "wheel_radius": 0.35, "half_track": 0.45, "friction": 0.1}
FILES = {"result.npz", "timeseries.csv", "metrics.json"}
NPZ_DOCUMENTED = {
    "t", "q", "V", "V_c", "tau", "e", "H", "H_dot", "lam", "constraint_residual", "energy",
}  # fmt: skip
METRIC_KEYS = {
    "rms_position_error", "max_position_error", "final_position_error", "iae_position",
    "rms_heading_error", "max_heading_error", "final_heading_error", "settling_time",
}  # fmt: skip
TORQUE_KEYS = {"peak_torque", "rms_torque"}
CSV_DYNAMIC = (
    "t x y theta v w v_c w_c tau1 tau2 e1 e2 e3 x_r y_r theta_r v_r w_r H H_dot energy".split()
)


def dynamic_run(q0=(-1.0, -1.0, 0.0), t_final=1.0, **param_changes):
    plant = nh.Platform(nh.PlatformParams(**{**PARAMS, "com_offset": 0.3, **param_changes}))
    ctrl = Backstepping(VelocityGain(), model=plant, k4=8.0)
    return nh.simulate(plant, ctrl, Circle(), q0, t_final=t_final, dt=1e-2, fast=False)


def kinematic_run(q0=(-1.0, -1.0, 0.0), t_final=1.0, d=0.0):
    return nh.simulate(
        nh.KinematicPlatform(d),
        VelocityGain(),
        FigureEight(),
        q0,
        t_final=t_final,
        dt=1e-2,
        fast=False,
    )


def strict_json(text: str):
    """json.loads that refuses NaN and Infinity, which are not JSON."""

    def refuse(token):
        raise ValueError(f"not JSON: {token}")

    return json.loads(text, parse_constant=refuse)


def read_csv(path):
    rows = list(csv.reader(io.StringIO(path.read_text())))
    return rows[0], rows[1:]


# ---------------------------------------------------------------------- files
def test_save_writes_the_documented_files(tmp_path):
    res = dynamic_run()
    out = tmp_path / "run"
    paths = res.save(out)
    assert {p.name for p in out.iterdir()} == FILES  # no temporary files left behind
    assert {p.name for p in paths.values()} == FILES

    with np.load(out / "result.npz") as npz:
        assert NPZ_DOCUMENTED <= set(npz.files)
        for name in npz.files:
            np.testing.assert_array_equal(npz[name], getattr(res, name), err_msg=name)
    assert res.q.shape == (101, 3) and res.lam.shape == (101,)

    header, rows = read_csv(out / "timeseries.csv")
    assert header == CSV_DYNAMIC
    assert len(rows) == res.t.size
    table = np.array(rows, dtype=float)
    np.testing.assert_allclose(table[:, 0], res.t, rtol=1e-9)
    np.testing.assert_allclose(table[:, 1:4], res.q, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(table[:, header.index("tau1")], res.tau[:, 0], rtol=1e-9)
    np.testing.assert_allclose(table[:, header.index("energy")], res.energy, rtol=1e-9)

    metrics = strict_json((out / "metrics.json").read_text())
    assert set(metrics) == METRIC_KEYS | TORQUE_KEYS
    for key, value in res.metrics.items():
        written = np.inf if metrics[key] is None else metrics[key]  # JSON has no inf: null
        assert written == pytest.approx(value, rel=1e-15), key


def test_save_of_a_batch_has_a_robot_column(tmp_path):
    q0 = np.array([[-1.0, -1.0, 0.0], [0.5, 1.0, 2.0], [1.0, -0.5, -1.0]])
    res = dynamic_run(q0=q0)
    res.save(tmp_path)
    header, rows = read_csv(tmp_path / "timeseries.csv")
    assert header == ["robot", *CSV_DYNAMIC]
    assert len(rows) == 3 * res.t.size
    table = np.array(rows, dtype=float)
    np.testing.assert_array_equal(table[:, 0], np.repeat([0, 1, 2], res.t.size))
    np.testing.assert_allclose(table[:, 2:5], res.q.reshape(-1, 3), rtol=1e-9, atol=1e-12)
    with np.load(tmp_path / "result.npz") as npz:
        assert npz["q"].shape == (3, res.t.size, 3) and npz["energy"].shape == (3, res.t.size)
    metrics = strict_json((tmp_path / "metrics.json").read_text())
    assert all(len(metrics[k]) == 3 for k in METRIC_KEYS | TORQUE_KEYS)


def test_save_of_a_kinematic_run_leaves_out_what_it_has_not(tmp_path):
    res = kinematic_run()
    res.save(tmp_path)
    with np.load(tmp_path / "result.npz") as npz:
        assert not {"tau", "lam", "energy"} & set(npz.files)
        assert {"t", "q", "V", "V_c", "e", "H", "H_dot", "constraint_residual"} <= set(npz.files)
    header, rows = read_csv(tmp_path / "timeseries.csv")
    assert "tau1" not in header and "energy" not in header and len(rows) == res.t.size
    assert set(strict_json((tmp_path / "metrics.json").read_text())) == METRIC_KEYS


def test_save_twice_overwrites_and_an_unsettled_run_writes_null(tmp_path):
    kinematic_run().save(tmp_path)
    res = kinematic_run(t_final=0.2)  # far from settled: the settling time is inf
    assert res.metrics["settling_time"] == np.inf
    res.save(tmp_path)
    assert {p.name for p in tmp_path.iterdir()} == FILES
    assert strict_json((tmp_path / "metrics.json").read_text())["settling_time"] is None
    with np.load(tmp_path / "result.npz") as npz:
        assert npz["t"].size == 21


# ---------------------------------------------------------------------- derived quantities
def test_derived_quantities_of_a_dynamic_run():
    res = dynamic_run()
    plant = res.plant
    q_dot = plant.kinematics(res.q, res.V)
    # lam from the reduced formulation equals the KKT multiplier of Eq. (1)-(2)
    _, lam = plant.constrained_dynamics(res.q, q_dot, res.tau)
    np.testing.assert_allclose(res.lam, lam, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(res.constraint_residual, 0.0, atol=1e-14)
    # energy from the reduced form equals q_dot^T M q_dot / 2 of the full model, Eq. (1)
    full = 0.5 * np.einsum("ti,tij,tj->t", q_dot, plant.mass_matrix(res.q), q_dot)
    np.testing.assert_allclose(res.energy, full, rtol=1e-13)
    assert res.e.shape == (101, 3) and res.H.shape == (101,)


def test_lyapunov_rate_is_the_rate_of_H_along_a_kinematic_run():
    res = kinematic_run(t_final=3.0, d=0.3)
    fd = (res.H[2:] - res.H[:-2]) / (res.t[2:] - res.t[:-2])
    # central difference at dt = 1e-2: error ~ dt^2 |H'''| / 6
    np.testing.assert_allclose(res.H_dot[1:-1], fd, rtol=0, atol=2e-4 * np.abs(res.H_dot).max())
    assert np.all(res.H_dot <= 1e-12)


def test_per_robot_parameters_give_per_robot_derived_quantities():
    # A batch with per-robot masses (and offsets) must report each robot's own energy,
    # multiplier and constraint residual, equal to the single runs'.
    masses, offsets = np.array([4.0, 7.0, 11.0]), np.array([0.0, 0.3, -0.2])
    q0 = np.array([[-1.0, -1.0, 0.0], [0.5, 1.0, 2.0], [1.0, -0.5, -1.0]])
    batch = dynamic_run(q0=q0, mass=masses, com_offset=offsets)
    for i in range(3):
        one = dynamic_run(q0=q0[i], mass=float(masses[i]), com_offset=float(offsets[i]))
        for name in ("energy", "lam", "constraint_residual", "e", "H"):
            np.testing.assert_allclose(
                getattr(batch, name)[i], getattr(one, name), rtol=1e-12, atol=1e-12, err_msg=name
            )


def test_per_robot_masses_are_not_broadcast_along_time():
    # N robots and N samples: a per-robot mass broadcast against the time axis would not
    # raise, it would give robot i the energy of robot j. Each must get its own.
    n = 11
    masses = np.linspace(1.0, 11.0, n)
    q0 = np.zeros((n, 3))
    plant = nh.Platform(nh.PlatformParams(mass=masses))
    res = nh.simulate(
        plant,
        nh.controllers.ConstantTorque((1.0, 1.0)),
        Circle(),
        q0,
        t_final=0.1,
        dt=1e-2,
        fast=False,
    )
    assert res.q.shape == (n, n, 3)
    # tau = (1, 1), rho = 2, from rest: v(t) = t / m, so E(t) = m v^2 / 2 = t^2 / (2 m)
    expected = res.t[None, :] ** 2 / (2 * masses[:, None])
    np.testing.assert_allclose(res.energy, expected, rtol=1e-12, atol=1e-15)


def test_kinematic_batch_with_per_robot_offsets_has_zero_constraint_residual():
    q0 = np.array([[-1.0, -1.0, 0.0], [0.5, 1.0, 2.0], [1.0, -0.5, -1.0]])
    res = nh.simulate(
        nh.KinematicPlatform(np.array([0.0, 0.3, -0.2])),
        VelocityGain(),
        FigureEight(),
        q0,
        t_final=1.0,
        dt=1e-2,
        fast=False,
    )
    assert res.constraint_residual.shape == (3, res.t.size)
    np.testing.assert_allclose(res.constraint_residual, 0.0, atol=1e-14)


# ---------------------------------------------------------------------- metrics
@pytest.mark.parametrize("dt", [1e-2, 1e-3, 0.037])
def test_settling_time_of_an_exponential(dt):
    # exp(-t) has peak 1 at t = 0 and enters the 2 % band for good at t = ln 50
    t = np.arange(0.0, 10.0, dt)
    ts = float(settling_time(t, np.exp(-t)))
    assert np.log(50.0) <= ts < np.log(50.0) + dt
    # the same through tracking_metrics, with the decay in e1 only
    e = np.zeros((t.size, 3))
    e[:, 0] = np.exp(-t)
    assert tracking_metrics(t, e)["settling_time"] == ts


def test_settling_time_edge_cases():
    t = np.linspace(0.0, 1.0, 11)
    assert settling_time(t, np.ones(11)) == np.inf  # still outside 2 % of its peak at the end
    assert settling_time(t, np.zeros(11)) == 0.0  # never left the band
    s = np.stack([np.exp(-5 * t), np.where(t < 0.55, 1.0, 0.0)])
    np.testing.assert_allclose(settling_time(t, s), [0.8, 0.6])  # batched, per row


def test_tracking_metrics_of_a_known_error():
    t = np.linspace(0.0, 10.0, 10_001)
    e = np.stack([3 * np.exp(-t), 4 * np.exp(-t), -0.5 * np.exp(-2 * t)], axis=-1)
    tau = np.stack([np.cos(t), -2 * np.ones_like(t)], axis=-1)
    m = tracking_metrics(t, e, tau)
    assert set(m) == METRIC_KEYS | TORQUE_KEYS
    assert m["final_position_error"] == pytest.approx(5 * np.exp(-10.0), rel=1e-12)
    assert m["final_heading_error"] == pytest.approx(0.5 * np.exp(-20.0), rel=1e-12)
    assert m["max_position_error"] == pytest.approx(5.0) and m["max_heading_error"] == 0.5
    assert m["iae_position"] == pytest.approx(5 * (1 - np.exp(-10.0)), rel=1e-6)
    assert m["rms_position_error"] == pytest.approx(
        np.sqrt(np.mean(25 * np.exp(-2 * t))), rel=1e-12
    )
    assert m["peak_torque"] == 2.0
    assert m["rms_torque"] == pytest.approx(np.sqrt(np.mean(np.r_[np.cos(t) ** 2, 4 + 0 * t])))


@pytest.mark.slow
def test_final_error_of_a_converged_run_is_small():
    res = kinematic_run(t_final=30.0)
    assert res.metrics["final_position_error"] < 1e-6
    assert res.metrics["final_position_error"] == pytest.approx(float(np.hypot(*res.e[-1, :2])))
    assert res.metrics["settling_time"] < 30.0
