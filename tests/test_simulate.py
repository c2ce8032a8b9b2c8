"""The simulator: analytic solutions, RK4's order, energy, batches, zero-order hold, the
adaptive integrator, argument checks and non-finite runs. Every run here uses the numpy path
(``fast=False``); the compiled kernel has its own tests.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.integrate import simpson

import nonholo as nh
from nonholo.controllers import Backstepping, ConstantTorque, ConstantVelocity, VelocityGain
from nonholo.references import Circle, FigureEight

PARAMS = {"mass": 7.0, "inertia": 2.5, "wheel_radius": 0.35, "half_track": 0.45}


def arc(t: np.ndarray, q0: np.ndarray, V: np.ndarray, d: float) -> np.ndarray:
    """Exact pose of the point d ahead of the axle for constant V = (v, w != 0)."""
    v, w = V
    th0 = q0[2]
    axle0 = q0[:2] - d * np.array([np.cos(th0), np.sin(th0)])
    th = th0 + w * t
    x = axle0[0] + v / w * (np.sin(th) - np.sin(th0)) + d * np.cos(th)
    y = axle0[1] - v / w * (np.cos(th) - np.cos(th0)) + d * np.sin(th)
    return np.stack([x, y, th], axis=-1)


Q0 = np.array([0.3, -0.2, 0.4])
V_ARC = np.array([2.0, 1.5])


# ---------------------------------------------------------------------- analytic arcs
@pytest.mark.parametrize("d", [0.0, 0.3])
def test_constant_velocity_gives_the_circular_arc_kinematic(d):
    res = nh.simulate(
        nh.KinematicPlatform(d),
        ConstantVelocity(V_ARC),
        Circle(),
        Q0,
        t_final=6.0,
        dt=1e-2,
        fast=False,
    )
    # RK4 on this ODE is Simpson's rule on cos/sin: error ~ T v w^4 dt^4 / 2880 ~ 2e-11
    np.testing.assert_allclose(res.q, arc(res.t, Q0, V_ARC, d), rtol=0, atol=1e-9)
    np.testing.assert_array_equal(res.V, np.broadcast_to(V_ARC, res.V.shape))


@pytest.mark.parametrize(("model", "d"), [("physical", 0.0), ("paper", 0.0), ("paper", 0.4)])
def test_free_platform_keeps_V_and_drives_the_arc(model, d):
    # Zero torque, no friction: V' = 0 exactly for the physical model at d = 0 and for the
    # paper model at any d (its Cbar is zero), so V stays V0 and q is the arc.
    plant = nh.Platform(nh.PlatformParams(**PARAMS, com_offset=d), model=model)
    res = nh.simulate(
        plant, ConstantTorque((0.0, 0.0)), Circle(), Q0, V_ARC, t_final=6.0, dt=1e-2, fast=False
    )
    np.testing.assert_array_equal(res.V, np.broadcast_to(V_ARC, res.V.shape))
    np.testing.assert_allclose(res.q, arc(res.t, Q0, V_ARC, d), rtol=0, atol=1e-9)
    np.testing.assert_array_equal(res.tau, 0.0)


def _order(errors: list[float], dts: list[float]) -> tuple[np.ndarray, float]:
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    slope = np.polyfit(np.log(dts), np.log(errors), 1)[0]
    return ratios, slope


@pytest.mark.parametrize("plant_kind", ["kinematic-d0", "kinematic-d0.3", "platform"])
def test_rk4_is_fourth_order(plant_kind):
    dts = [0.2, 0.1, 0.05]  # large on purpose: errors 7e-6 .. 3e-8, far above rounding
    errors = []
    for dt in dts:
        if plant_kind == "platform":
            d = 0.0
            res = nh.simulate(
                nh.Platform(nh.PlatformParams(**PARAMS)),
                ConstantTorque((0.0, 0.0)),
                Circle(),
                Q0,
                V_ARC,
                t_final=4.0,
                dt=dt,
                fast=False,
            )
        else:
            d = float(plant_kind.removeprefix("kinematic-d"))
            res = nh.simulate(
                nh.KinematicPlatform(d),
                ConstantVelocity(V_ARC),
                Circle(),
                Q0,
                t_final=4.0,
                dt=dt,
                fast=False,
            )
        errors.append(float(np.abs(res.q - arc(res.t, Q0, V_ARC, d)).max()))
    ratios, slope = _order(errors, dts)
    assert np.all((ratios > 14.0) & (ratios < 18.0)), ratios
    assert 3.8 <= slope <= 4.2, slope


# ---------------------------------------------------------------------- energy
@pytest.mark.slow
def test_free_platform_conserves_energy():
    # Physical model, d = 0.3: m v' = m d w^2, (I + m d^2) w' = -m d v w. V changes, but
    # v m d w^2 - w m d v w = 0, so E = (m v^2 + (I + m d^2) w^2)/2 is constant.
    plant = nh.Platform(nh.PlatformParams(**PARAMS, com_offset=0.3, friction=0.0))
    V0 = np.array([[1.0, 0.5], [2.0, -1.0], [0.3, 2.0], [-1.0, 1.0]])
    res = nh.simulate(
        plant,
        ConstantTorque((0.0, 0.0)),
        Circle(),
        np.zeros((4, 3)),
        V0,
        t_final=20.0,
        dt=1e-3,
        fast=False,
    )
    assert np.abs(res.V - V0[:, None]).max() > 0.1  # the dynamics are not trivial
    drift = np.abs(res.energy - res.energy[:, :1]).max(axis=-1) / res.energy[:, 0]
    assert drift.max() < 1e-8, drift


@pytest.mark.slow
@pytest.mark.parametrize(("model", "d"), [("physical", 0.3), ("paper", 0.4)])
def test_energy_change_is_the_integral_of_net_power(model, d):
    plant = nh.Platform(nh.PlatformParams(**PARAMS, com_offset=d, friction=0.3), model=model)
    tau = np.array([[1.0, -0.6], [0.2, 0.9], [-0.5, -0.4]])
    V0 = np.array([[0.5, 0.2], [1.0, -1.0], [0.0, 2.5]])
    dt, t_final = 1e-3, 4.0
    res = nh.simulate(
        plant,
        ConstantTorque(tau),
        Circle(),
        np.zeros((3, 3)),
        V0,
        t_final=t_final,
        dt=dt,
        fast=False,
    )
    net = plant.input_power(res.V, tau[:, None]) - plant.friction_power(res.V)
    assert np.all(np.abs(net).max(axis=-1) > 0.1)
    work = simpson(net, x=res.t, axis=-1)
    change = res.energy[:, -1] - res.energy[:, 0]
    # Simpson: |error| <= T h^4 max|P''''| / 180, with P'''' from 4th differences of the
    # samples; the RK4 trajectory satisfies the balance to O(dt^4) per unit time. Both are
    # ~1e-12 here; 1e-9 of the power budget covers rounding of the 4000-sample sum.
    p4 = np.abs(np.diff(net, 4, axis=-1)).max(axis=-1) / dt**4
    bound = t_final * dt**4 * p4 / 180 + 1e-9 * np.abs(net).sum(axis=-1) * dt
    assert np.all(np.abs(change - work) <= bound), (change - work, bound)
    assert np.all(np.abs(change) > 1e3 * bound)  # and the energy did change


# ---------------------------------------------------------------------- batches
@pytest.mark.slow
def test_batch_equals_single_runs_with_per_robot_mass():
    masses = np.array([4.0, 7.0, 11.0, 7.5])
    q0 = np.array([[-1.0, -1.0, 0.0], [0.5, 1.0, 2.0], [1.0, -0.5, -1.0], [0.0, 0.2, 3.0]])
    V0 = np.array([[0.0, 0.0], [1.0, -0.5], [-0.5, 1.0], [0.2, 0.2]])
    ref = FigureEight(amplitude=2.0, period=9.0)

    def run(mass, q, V):
        plant = nh.Platform(nh.PlatformParams(**{**PARAMS, "mass": mass}, com_offset=0.3))
        ctrl = Backstepping(VelocityGain(k1=2.0, k2=1.5), model=plant, k4=8.0)
        return nh.simulate(plant, ctrl, ref, q, V, t_final=2.0, dt=1e-2, fast=False)

    batch = run(masses, q0, V0)
    assert batch.q.shape == (4, 201, 3) and batch.info["n_robots"] == 4
    for i in range(4):
        one = run(float(masses[i]), q0[i], V0[i])
        for name in ("q", "V", "V_c", "tau", "e", "H"):
            np.testing.assert_allclose(
                getattr(batch, name)[i], getattr(one, name), rtol=1e-13, atol=1e-13, err_msg=name
            )


def test_batch_equals_single_runs_kinematic_per_robot_offset():
    offsets = np.array([0.0, 0.3, -0.2])
    q0 = np.array([[-1.0, -1.0, 0.0], [0.5, 1.0, 2.0], [1.0, -0.5, -1.0]])
    ref = FigureEight(amplitude=2.0, period=9.0)
    law = VelocityGain(k1=2.0, k2=1.5)
    batch = nh.simulate(
        nh.KinematicPlatform(offsets), law, ref, q0, t_final=2.0, dt=1e-2, fast=False
    )
    for i in range(3):
        one = nh.simulate(
            nh.KinematicPlatform(float(offsets[i])),
            law,
            ref,
            q0[i],
            t_final=2.0,
            dt=1e-2,
            fast=False,
        )
        for name in ("q", "V", "e", "H", "q_r"):
            np.testing.assert_allclose(
                getattr(batch, name)[i], getattr(one, name), rtol=1e-13, atol=1e-13, err_msg=name
            )


def test_same_inputs_give_identical_runs():
    plant = nh.Platform(nh.PlatformParams(**PARAMS))
    ctrl = Backstepping(VelocityGain(), model=plant, k4=8.0)
    a = nh.simulate(plant, ctrl, Circle(), (-1.0, -1.0, 0.0), t_final=1.0, dt=1e-2, fast=False)
    b = nh.simulate(plant, ctrl, Circle(), (-1.0, -1.0, 0.0), t_final=1.0, dt=1e-2, fast=False)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.tau, b.tau)


def test_output_every_keeps_every_kth_sample_and_the_last():
    kw = {"t_final": 1.05, "dt": 1e-2, "fast": False}
    law, ref = VelocityGain(), Circle()
    full = nh.simulate(nh.KinematicPlatform(), law, ref, (-1.0, -1.0, 0.0), **kw)
    some = nh.simulate(nh.KinematicPlatform(), law, ref, (-1.0, -1.0, 0.0), output_every=10, **kw)
    keep = np.append(np.arange(0, 106, 10), 105)
    np.testing.assert_allclose(some.t, full.t[keep], rtol=1e-15)
    np.testing.assert_array_equal(some.q, full.q[keep])


# ---------------------------------------------------------------------- zero-order hold
def _torque_loop():
    plant = nh.Platform(nh.PlatformParams(**PARAMS, com_offset=0.3, friction=0.1))
    return plant, Backstepping(VelocityGain(k1=2.0, k2=2.0), model=plant, k4=8.0)


# dt = 2**-7 makes every period boundary j * hold * dt exact in binary; dt = 1e-2 does not
# (3 * (10 * 0.01) = 0.30000000000000004 > 30 * 0.01): both must work.
@pytest.mark.parametrize("dt", [2.0**-7, 1e-2], ids=["binary-dt", "decimal-dt"])
@pytest.mark.parametrize("method", ["rk4", "dop853"])
def test_zero_order_hold_records_piecewise_constant_torque(method, dt):
    plant, ctrl = _torque_loop()
    hold, n_periods = 10, 20
    q0 = np.array([[-1.0, -1.0, 0.0], [0.5, 1.0, 2.0]])
    res = nh.simulate(
        plant,
        ctrl,
        Circle(),
        q0,
        t_final=hold * n_periods * dt,
        dt=dt,
        control_period=hold * dt,
        method=method,
        fast=False,
    )
    periods = res.tau[:, :-1].reshape(2, n_periods, hold, 2)
    np.testing.assert_array_equal(periods, np.broadcast_to(periods[:, :, :1], periods.shape))
    jumps = np.abs(np.diff(periods[:, :, 0], axis=1)).max(axis=-1)
    assert np.all(jumps > 1e-6)  # and it does change from one period to the next
    assert res.info["control_period"] == pytest.approx(hold * dt)


def test_zero_order_hold_changes_the_motion():
    plant, ctrl = _torque_loop()
    kw = {"t_final": 2.0, "dt": 1e-2, "fast": False}
    held = nh.simulate(plant, ctrl, Circle(), (-1.0, -1.0, 0.0), control_period=0.1, **kw)
    cont = nh.simulate(plant, ctrl, Circle(), (-1.0, -1.0, 0.0), **kw)
    assert np.abs(held.q - cont.q).max() > 1e-3
    assert np.abs(np.diff(cont.tau[:11], axis=0)).min() > 0  # continuous control never holds


def _held_pair():
    # 32 periods of 32 steps of 2**-9 s: exact binary times, t_final on a period boundary.
    # RK4's error at this step is ~1e-11 in q, so the two methods must agree closely.
    plant, ctrl = _torque_loop()
    kw = {"t_final": 2.0, "dt": 2.0**-9, "control_period": 2.0**-4, "fast": False}
    a = nh.simulate(plant, ctrl, Circle(), (-1.0, -1.0, 0.0), **kw)
    b = nh.simulate(
        plant, ctrl, Circle(), (-1.0, -1.0, 0.0), method="dop853", rtol=1e-12, atol=1e-14, **kw
    )
    return a, b


def test_zero_order_hold_rk4_matches_dop853():
    a, b = _held_pair()
    np.testing.assert_allclose(b.q, a.q, rtol=0, atol=1e-8)
    np.testing.assert_allclose(b.V, a.V, rtol=0, atol=1e-8)
    np.testing.assert_allclose(b.tau[:-1], a.tau[:-1], rtol=0, atol=1e-6)


def test_zero_order_hold_final_sample_is_the_same_in_both_methods():
    # t_final is a period boundary: whichever torque is recorded there (the controller's
    # new output or the one held over the last period), both integrators must agree.
    a, b = _held_pair()
    np.testing.assert_allclose(b.tau[-1], a.tau[-1], rtol=0, atol=1e-6)


@pytest.mark.slow
def test_dop853_agrees_with_rk4():
    # RK4 at 1 ms is accurate to ~1e-11 here (its dt/2dt difference is 1e-10 in q), so the
    # comparison measures DOP853's own error: ~5e-11 at rtol 1e-12. (At the default rtol
    # 1e-9 it is 3e-8 in q and 2e-7 in V after 5 s.)
    plant, ctrl = _torque_loop()
    ref = FigureEight(amplitude=2.0, period=9.0)
    kw = {"t_final": 5.0, "dt": 1e-3, "fast": False}
    a = nh.simulate(plant, ctrl, ref, (-1.0, -1.0, 0.0), **kw)
    b = nh.simulate(
        plant, ctrl, ref, (-1.0, -1.0, 0.0), method="dop853", rtol=1e-12, atol=1e-14, **kw
    )
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_allclose(b.q, a.q, rtol=0, atol=1e-8)
    np.testing.assert_allclose(b.V, a.V, rtol=0, atol=1e-8)
    np.testing.assert_allclose(b.tau, a.tau, rtol=0, atol=1e-7)
    assert b.info["method"] == "dop853" and a.info["method"] == "rk4"


# ---------------------------------------------------------------------- argument checks
def _args():
    plant = nh.Platform(nh.PlatformParams())
    return plant, Backstepping(VelocityGain(), model=plant), Circle()


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"t_final": 1.05, "dt": 0.1}, r"t_final = 1\.05.*multiple of dt"),
        ({"t_final": 1.0, "dt": 0.0}, r"dt = 0\.0.*> 0"),
        ({"t_final": 1.0, "dt": -1e-3}, r"dt.*> 0"),
        ({"t_final": 1.0, "dt": float("nan")}, r"dt.*> 0"),
        ({"t_final": -1.0}, r"t_final.*> 0"),
        ({"t_final": 1.0, "dt": 2.0}, r"t_final.*multiple of dt"),
        ({"t_final": 1.0, "method": "euler"}, r"method = 'euler'.*rk4"),
        ({"t_final": 1.0, "control_period": 0.0105}, r"control_period.*multiple of dt"),
        ({"t_final": 1.0, "output_every": 0}, r"output_every"),
        ({"t_final": 1.0, "output_every": 2.5}, r"output_every"),
        ({"t_final": 1.0, "method": "dop853", "rtol": -1.0}, r"rtol"),
        ({"t_final": 1.0, "method": "dop853", "fast": True}, r"fast.*rk4"),
    ],
)
def test_bad_simulate_arguments_raise(kwargs, pattern):
    plant, ctrl, ref = _args()
    with pytest.raises(ValueError, match=pattern):
        nh.simulate(plant, ctrl, ref, (0.0, 0.0, 0.0), **kwargs)


@pytest.mark.parametrize(
    ("q0", "V0", "mass", "pattern"),
    [
        (
            np.zeros((3, 3)),
            np.zeros((4, 2)),
            10.0,
            r"batch sizes disagree: q0 has 3 robots; V0 has 4",
        ),
        (np.zeros((3, 3)), None, np.ones(5), r"q0 has 3 robots; plant.params.mass has 5"),
        (np.zeros(2), None, 10.0, r"q0.*3 entries"),
        (np.zeros((2, 2, 3)), None, 10.0, r"q0.*shape"),
        ((0.0, float("nan"), 0.0), None, 10.0, r"q0.*finite"),
        (np.zeros(3), (1.0, 2.0, 3.0), 10.0, r"V0.*2 entries"),
    ],
)
def test_inconsistent_initial_states_raise(q0, V0, mass, pattern):
    plant = nh.Platform(nh.PlatformParams(mass=mass))
    ctrl = Backstepping(VelocityGain(), model=plant)
    with pytest.raises(ValueError, match=pattern):
        nh.simulate(plant, ctrl, Circle(), q0, V0, t_final=0.1, dt=1e-2, fast=False)


def test_mismatched_plant_and_controller_raise():
    plant = nh.Platform(nh.PlatformParams())
    with pytest.raises(ValueError, match=r"VelocityGain.*Backstepping"):
        nh.simulate(plant, VelocityGain(), Circle(), (0.0, 0.0, 0.0), t_final=0.1, dt=1e-2)
    with pytest.raises(ValueError, match=r"KinematicPlatform.*velocity command"):
        nh.simulate(
            nh.KinematicPlatform(),
            ConstantTorque((1.0, 1.0)),
            Circle(),
            (0.0, 0.0, 0.0),
            t_final=0.1,
            dt=1e-2,
        )
    with pytest.raises(ValueError, match=r"V0.*KinematicPlatform"):
        nh.simulate(
            nh.KinematicPlatform(),
            VelocityGain(),
            Circle(),
            (0.0, 0.0, 0.0),
            (1.0, 0.0),
            t_final=0.1,
            dt=1e-2,
        )
    with pytest.raises(ValueError, match="plant"):
        nh.simulate("robot", VelocityGain(), Circle(), (0.0, 0.0, 0.0), t_final=0.1, dt=1e-2)
    with pytest.raises(ValueError, match="reference"):
        nh.simulate(
            nh.KinematicPlatform(),
            VelocityGain(),
            (2.5, 1.0),
            (0.0, 0.0, 0.0),
            t_final=0.1,
            dt=1e-2,
        )


# ---------------------------------------------------------------------- non-finite runs
def _overflowing_run(**kw):
    # v' = (tau1 + tau2) / rho / m = 1e300 / 1e-300 overflows at the first stage
    plant = nh.Platform(nh.PlatformParams(mass=kw.pop("mass", 1e-300)))
    return nh.simulate(
        plant,
        ConstantTorque((1e300, 1e300)),
        Circle(),
        kw.pop("q0", (0.0, 0.0, 0.0)),
        t_final=0.1,
        dt=1e-2,
        fast=False,
    )


def test_overflowing_dynamics_raise_simulation_error():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # this test is about the exception
        with pytest.raises(nh.SimulationError, match="non-finite") as err:
            _overflowing_run()
    e = err.value
    assert 0.0 <= e.time <= 1e-2
    assert e.robot == 0
    assert isinstance(e.quantity, str) and e.quantity


def test_simulation_error_names_the_diverging_robot_of_a_batch():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        with pytest.raises(nh.SimulationError) as err:
            _overflowing_run(mass=np.array([10.0, 10.0, 1e-300]), q0=np.zeros((3, 3)))
    assert err.value.robot == 2, str(err.value)
    assert 0.0 <= err.value.time <= 1e-2


def test_simulation_error_for_a_state_that_overflows():
    # Robot 1 starts at v = 1e308: its x overflows in the first RK4 update, while its rates
    # stay finite (they do not depend on x), so only the recorded state shows it.
    plant = nh.Platform(nh.PlatformParams())
    V0 = np.array([[1.0, 0.0], [1e308, 0.0], [1.0, 0.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        with pytest.raises(nh.SimulationError) as err:
            nh.simulate(
                plant,
                ConstantTorque((0.0, 0.0)),
                Circle(),
                np.zeros((3, 3)),
                V0,
                t_final=0.1,
                dt=1e-2,
                fast=False,
            )
    assert (err.value.robot, err.value.quantity) == (1, "q")
    assert err.value.time == pytest.approx(1e-2)


def test_overflow_raises_simulation_error_without_numpy_warnings():
    # With warnings as errors (this project's policy) a diverging run must still end in a
    # SimulationError, not in numpy's RuntimeWarning from inside the integrator.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(nh.SimulationError):
            _overflowing_run()
