"""Posture stabilisation (regulation to a goal pose): the polar law of Aicardi et al. (P1)-(P4)
and Samson's time-varying law (S1)-(S3) park from a grid of starts at the rates their theory
gives; the velocity-gain law, Eq. (14), does not park; ``command_rate`` is the exact derivative
of ``command`` along the motion.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import nonholo as nh
from nonholo.controllers import Backstepping, PolarPosture, SamsonTimeVarying, VelocityGain
from nonholo.controllers.polar import _sinc_rate, polar_coordinates
from nonholo.references import FigureEight, Pose
from nonholo.scenario import load_scenario, parse_scenario
from nonholo.tracking import error_rate, wrap_angle

GOAL = Pose((1.0, 0.5, 0.3))


def start_grid(goal: Pose) -> np.ndarray:
    """32 starts: the 8 points of a 4 m square around the goal (in the goal's frame), each with
    the goal's heading, the reversed one and the two across it."""
    x, y, th = goal.pose
    c, s = np.cos(th), np.sin(th)
    starts = []
    for dx in (-2.0, 0.0, 2.0):
        for dy in (-2.0, 0.0, 2.0):
            if dx == dy == 0.0:
                continue
            for dth in (0.0, np.pi / 2, np.pi, -np.pi / 2):
                starts.append((x + c * dx - s * dy, y + s * dx + c * dy, th + dth))
    return np.array(starts)


Q0 = start_grid(GOAL)
# the hard case is in the grid: beside the goal and parallel to it (a pure lateral offset)
_REL = (Q0[:, :2] - GOAL.pose[:2]) @ np.array(
    [[np.cos(GOAL.pose[2]), -np.sin(GOAL.pose[2])], [np.sin(GOAL.pose[2]), np.cos(GOAL.pose[2])]]
)  # start positions in the goal's frame
LATERAL = np.flatnonzero(
    np.isclose(_REL[:, 0], 0.0, atol=1e-12)
    & np.isclose(np.abs(_REL[:, 1]), 2.0)
    & np.isclose(Q0[:, 2], GOAL.pose[2])
)


def pose_error(q: np.ndarray, goal: Pose = GOAL) -> tuple[np.ndarray, np.ndarray]:
    """Distance (m) of the tracked point from the goal and |heading error| (rad), ([N,] T)."""
    g = np.array(goal.pose)
    return np.linalg.norm(q[..., :2] - g[:2], axis=-1), np.abs(wrap_angle(q[..., 2] - g[2]))


def at(res: nh.SimResult, t: float) -> int:
    return int(np.flatnonzero(np.isclose(res.t, t))[0])


def unicycle(t: np.ndarray, q0: np.ndarray, V: np.ndarray, d: float) -> np.ndarray:
    """Exact pose of the tracked point (d ahead of the axle) for constant V = (v, w != 0)."""
    v, w = V
    th0 = q0[2]
    axle0 = q0[:2] - d * np.array([np.cos(th0), np.sin(th0)])
    th = th0 + w * t
    x = axle0[0] + v / w * (np.sin(th) - np.sin(th0)) + d * np.cos(th)
    y = axle0[1] - v / w * (np.cos(th) - np.cos(th0)) + d * np.sin(th)
    return np.stack([x, y, th], axis=-1)


def test_grid_holds_the_hard_starts():
    assert len(Q0) == 32 and len(LATERAL) == 2
    e0 = PolarPosture().errors(Q0, GOAL.sample(0.0), 0.0)
    assert np.sum(np.isclose(np.abs(polar_coordinates(e0)[1]), np.pi)) == 4  # goal behind


# ---------------------------------------------------------------------- the laws by hand
def test_polar_law_by_hand():
    law = PolarPosture(gamma=2.0, k=3.0, h=0.5)
    goal = Pose((0.0, 0.0, 0.0)).sample(0.0)
    # robot at (-1, -1) facing +x: the goal is at (1, 1) in its frame, alpha = pi/4, rho = sqrt 2,
    # the line to the goal points at pi/4 in the goal frame too: theta = pi/4.
    V_c = law.command(0.0, np.array([-1.0, -1.0, 0.0]), goal, 0.0)
    a = np.pi / 4
    w = 3.0 * a + 2.0 * np.cos(a) * np.sin(a) / a * (a + 0.5 * a)
    np.testing.assert_allclose(V_c, [2.0 * np.sqrt(2) * np.cos(a), w], rtol=1e-14)
    # beside the goal, parallel to it: alpha = theta = -pi/2, so v_c = 0 and the robot turns
    V_c = law.command(0.0, np.array([0.0, 1.0, 0.0]), goal, 0.0)
    np.testing.assert_allclose(V_c, [0.0, -3.0 * np.pi / 2], atol=1e-15)


def test_samson_law_by_hand():
    law = SamsonTimeVarying(k1=0.5, k2=2.0, k3=3.0, frequency=2.0)
    goal = Pose((0.0, 0.0, 0.0)).sample(0.0)
    t, q = 0.3, np.array([-1.0, 2.0, 0.4])
    e1 = np.cos(0.4) * 1.0 + np.sin(0.4) * -2.0
    e2 = -np.sin(0.4) * 1.0 + np.cos(0.4) * -2.0
    V_c = law.command(t, q, goal, 0.0)
    np.testing.assert_allclose(V_c, [0.5 * e1, 2.0 * -0.4 + 3.0 * e2 * np.sin(0.6)], rtol=1e-14)


def test_goal_is_an_equilibrium():
    goal = GOAL.sample(0.0)
    for d in (0.0, 0.3):
        q = np.array(GOAL.pose)
        for law in (PolarPosture(), SamsonTimeVarying()):
            V_c, V_c_dot = law.command_rate(0.7, q, np.zeros(2), goal, d)
            assert np.all(V_c == 0.0) and np.all(V_c_dot == 0.0)
    # moving through the goal, v_c = gamma e1 is smooth there and its rate is -gamma v; the
    # steering command is undefined at rho = 0 and held at 0
    law = PolarPosture(gamma=1.5)
    V_c, V_c_dot = law.command_rate(0.0, np.array(GOAL.pose), np.array([0.4, 0.2]), goal, 0.0)
    np.testing.assert_allclose(V_c_dot, [-1.5 * 0.4, 0.0], atol=1e-15)


# ---------------------------------------------------------------------- exact derivatives
ROBOT_Q0 = np.array([0.7, -0.4, 0.9])
ROBOT_V = np.array([1.1, -0.35])  # a robot driving a circle, ignoring the laws' commands
TIMES = np.linspace(0.3, 8.7, 57)
LAWS = [
    PolarPosture(gamma=1.3, k=2.1, h=0.7),
    SamsonTimeVarying(k1=0.8, k2=1.4, k3=2.5, frequency=1.7),
]


@pytest.mark.parametrize("law", LAWS, ids=["polar", "samson"])
@pytest.mark.parametrize(
    "ref", [Pose((2.0, 1.0, -0.4)), FigureEight(amplitude=2.0, period=9.0)], ids=["pose", "moving"]
)
@pytest.mark.parametrize("d", [0.0, 0.35])
def test_command_rate_is_the_derivative_of_command_along_the_motion(law, ref, d):
    def q_of_t(t):
        return unicycle(t, ROBOT_Q0, ROBOT_V, d)

    s = ref.sample(TIMES, d)
    V_c, V_c_dot = law.command_rate(TIMES, q_of_t(TIMES), ROBOT_V, s, d)
    np.testing.assert_allclose(V_c, law.command(TIMES, q_of_t(TIMES), s, d), atol=1e-15)
    assert np.median(np.linalg.norm(V_c - ROBOT_V, axis=-1)) > 0.5  # V != V_c along the motion
    # where an angle wraps (possible here: the robot ignores the law) the command switches;
    # compare away from those instants
    e = law.errors(q_of_t(TIMES), s, d)
    _, alpha, theta = polar_coordinates(e)
    keep = np.abs(np.stack([alpha, theta, e[:, 2]])).max(axis=0) < np.pi - 1e-3
    assert keep.sum() >= 50
    h = 1e-5
    fd = (
        law.command(TIMES + h, q_of_t(TIMES + h), ref.sample(TIMES + h, d), d)
        - law.command(TIMES - h, q_of_t(TIMES - h), ref.sample(TIMES - h, d), d)
    ) / (2 * h)
    np.testing.assert_allclose(V_c_dot[keep], fd[keep], rtol=1e-7, atol=1e-7)


@pytest.mark.parametrize("alpha0", [0.0, 1e-4, -4e-3, 9.9e-3, 1.01e-2, -0.3, 2.5])
def test_polar_rate_is_smooth_through_small_alpha(alpha0):
    # robot 1.5 m from the goal with the goal at angle alpha0 off its heading; sin(alpha)/alpha
    # and its derivative switch to series below |alpha| = 1e-2
    law = PolarPosture(gamma=1.3, k=2.1, h=0.7)
    goal = Pose((0.0, 0.0, 0.4))
    th0 = 1.1
    q0 = np.array([-1.5 * np.cos(th0 + alpha0), -1.5 * np.sin(th0 + alpha0), th0])
    V = np.array([0.6, 0.25])
    ts = np.array([0.0, 0.01])  # alpha moves by ~3e-3 rad in 0.01 s: both sides of the switch
    q = unicycle(ts, q0, V, 0.0)
    _, V_c_dot = law.command_rate(ts, q, V, goal.sample(ts), 0.0)
    h = 1e-6
    fd = (
        law.command(ts, unicycle(ts + h, q0, V, 0.0), goal.sample(ts), 0.0)
        - law.command(ts, unicycle(ts - h, q0, V, 0.0), goal.sample(ts), 0.0)
    ) / (2 * h)
    np.testing.assert_allclose(V_c_dot, fd, rtol=1e-7, atol=1e-8)


def test_sinc_rate_series_meets_the_closed_form():
    a = np.array([9.999e-3, 1e-2, 1.0001e-2, -1e-2])
    closed = (a * np.cos(a) - np.sin(a)) / a**2
    np.testing.assert_allclose(_sinc_rate(a), closed, rtol=1e-10)
    np.testing.assert_allclose(_sinc_rate(np.array([0.0, 1e-8])), [0.0, -1e-8 / 3], rtol=1e-12)


# ---------------------------------------------------------------------- Lyapunov functions
def test_polar_lyapunov_rate_is_the_chain_rule(rng):
    law = PolarPosture(gamma=1.3, k=2.1, h=0.7, lyapunov_weight=0.6)
    e = rng.uniform(-2, 2, size=(200, 3))
    e_dot, h = rng.normal(size=(200, 3)), 1e-6
    _, alpha, theta = polar_coordinates(e)
    ok = (np.abs(alpha) < 3.0) & (np.abs(theta) < 3.0)  # away from the wraps
    e, e_dot = e[ok], e_dot[ok]
    fd = (law.lyapunov(e + h * e_dot) - law.lyapunov(e - h * e_dot)) / (2 * h)
    np.testing.assert_allclose(law.lyapunov_rate(e, e_dot), fd, rtol=1e-6, atol=1e-7)
    # (P4): along the closed kinematic loop at a goal the rate is -lambda gamma e1^2 - k alpha^2
    V_c = law.law(e)
    closed = law.lyapunov_rate(e, error_rate(e, V_c, np.zeros(2)))
    np.testing.assert_allclose(closed, law.lyapunov_rate_closed_loop(e), rtol=1e-10, atol=1e-12)
    assert np.all(law.lyapunov_rate_closed_loop(e) < 0)


# ---------------------------------------------------------------------- closed kinematic loop
@pytest.mark.parametrize("d", [0.0, 0.3])
def test_polar_law_parks_from_a_grid_of_starts(d):
    # Theory: (P4) and LaSalle give convergence from every start; near the goal the decay is
    # exponential at rate 1/s (rho' = -gamma rho cos^2 alpha with gamma = 1; the steering
    # angles' poles are -1 and -2 at k = 3, h = 2). Measured (dt = 1e-2, 32 starts, d = 0):
    # max over the starts 1.7e-3 m and 3.5e-2 rad at 10 s, 1.2e-5 m and 2.4e-4 rad at 15 s;
    # every start's |e| shrinks by e^-4.98 .. e^-5.00 from 10 s to 15 s. Tolerances: 1e-3 (m,
    # rad) at 15 s is the worst 10 s error decayed over 5 s at 80 % of the theory's rate
    # (3.5e-2 e^-4 = 6.4e-4), rounded up; the measured rate must be the theory's to 10 %.
    law = PolarPosture()
    res = nh.simulate(nh.KinematicPlatform(d), law, GOAL, Q0, t_final=15.0, dt=1e-2)
    dist, head = pose_error(res.q)
    assert dist[:, 0].min() > 1.9 and head[:, 0].max() > 3.0  # they started far away
    assert dist[:, -1].max() < 1e-3, dist[:, -1].max()
    assert head[:, -1].max() < 1e-3, head[:, -1].max()
    # the exponential rate: over the last 5 s every robot's error shrinks by e^-5 (+-10 %)
    err = np.linalg.norm(res.e, axis=-1)
    rate = -np.log(err[:, -1] / err[:, at(res, 10.0)]) / 5.0
    assert np.all(np.abs(rate - 1.0) < 0.1), (rate.min(), rate.max())
    # (P4) along every run: V non-increasing and its rate the closed-loop formula
    assert np.diff(res.H, axis=-1).max() <= 1e-12
    assert res.H_dot.max() <= 0.0
    np.testing.assert_allclose(res.H_dot, law.lyapunov_rate_closed_loop(res.e), atol=1e-9)


@pytest.mark.slow
def test_samson_law_parks_slowly_from_a_grid_of_starts():
    # Theory (S2)-(S3): convergence from every start, not exponential; near the goal
    # e2 ~ (2 c t)^-1/2 with c = 1.125 /(m^2 s) at the defaults, e1 = O(e2^2) and
    # |e3| <~ k3 |e2| / sqrt(k2^2 + nu^2). At T = 200 s that predicts rho <~ 0.047 m and
    # |e3| <~ 0.10 rad. Measured (dt = 1e-2, 32 starts): max rho 0.0470 m, max |e3| 0.096 rad,
    # and from 100 s to 200 s rho shrinks by 0.708 = 2^-1/2. Tolerances: 1.2 times the
    # prediction (averaging neglects O(e2^2) terms); the ratio within [0.6, 0.8].
    law = SamsonTimeVarying()
    c = law.averaged_decay_rate()
    assert c == pytest.approx(1.125)
    T = 200.0
    res = nh.simulate(
        nh.KinematicPlatform(0.0), law, GOAL, Q0, t_final=T, dt=1e-2, output_every=100
    )
    rho = np.linalg.norm(res.e[..., :2], axis=-1)
    predicted = 1.0 / np.sqrt(2 * c * T)
    assert rho[:, -1].max() < 1.2 * predicted, (rho[:, -1].max(), predicted)
    e3_bound = 1.2 * law.k3 * predicted / np.sqrt(law.k2**2 + law.frequency**2)
    assert np.abs(res.e[:, -1, 2]).max() < e3_bound
    assert np.abs(res.e[:, -1, 0]).max() < 1e-2  # e1 = O(e2^2)
    # the tracked point: same as the axle midpoint at d = 0
    dist, _ = pose_error(res.q)
    np.testing.assert_allclose(dist, rho, atol=1e-12)
    # not exponential: doubling the time divides the worst distance by about sqrt(2) only
    ratio = rho[:, -1].max() / rho[:, at(res, T / 2)].max()
    assert 0.6 < ratio < 0.8, ratio
    # (S2): the distance to the goal never grows
    assert np.diff(res.H, axis=-1).max() <= 1e-12
    assert res.H_dot.max() <= 1e-12


def test_velocity_gain_law_does_not_park():
    # Eq. (14) with V_r = 0 is v_c = k1 e1, w_c = 0: the robot drives straight until e1 = 0
    # and stops with its lateral and heading errors unchanged (the theory needs v_r != 0).
    law = VelocityGain(k1=2.0, k2=2.0)
    res = nh.simulate(nh.KinematicPlatform(0.0), law, GOAL, Q0, t_final=10.0, dt=1e-2, fast=False)
    e0, e_end = res.e[:, 0], res.e[:, -1]
    np.testing.assert_allclose(res.V[..., 1], 0.0, atol=0.0)
    np.testing.assert_allclose(e_end[:, 2], e0[:, 2], atol=1e-12)
    np.testing.assert_allclose(np.abs(e_end[:, 1]), np.abs(e0[:, 1]), atol=1e-12)
    assert np.abs(e_end[:, 0]).max() < 1e-6
    dist, head = pose_error(res.q)
    parked = (dist[:, -1] < 1e-3) & (head[:, -1] < 1e-3)
    # only the starts already on the goal's line with its heading (behind or ahead) park
    assert parked.sum() == 2
    assert np.all(dist[LATERAL, -1] > 1.99)  # beside the goal it never moves at all
    assert np.all(np.maximum(dist[~parked, -1], head[~parked, -1]) > 1.0)


# ---------------------------------------------------------------------- dynamic platform
@pytest.mark.slow
@pytest.mark.parametrize(("model", "d"), [("physical", 0.1), ("paper", 0.0)])
def test_polar_law_parks_the_dynamic_platform_under_backstepping(model, d):
    # With the exact model, backstepping makes V - V_c decay as exp(-k4 t) (k4 = 10), so the
    # polar law's kinematic loop is recovered after ~0.5 s and the same tolerance applies as in
    # the kinematic test. Measured: max 3.0e-5 m (physical, d = 0.1), 1.3e-5 m (paper, d = 0)
    # and 2.7e-4 rad at 15 s.
    plant = nh.Platform(
        nh.PlatformParams(
            mass=10.0,
            inertia=0.4 if model == "physical" else 0.9,
            com_offset=d,
            wheel_radius=0.1,
            half_track=0.25,
        ),
        model=model,
    )
    k4 = 10.0
    ctrl = Backstepping(PolarPosture(), model=plant, k4=k4)
    res = nh.simulate(plant, ctrl, GOAL, Q0, np.zeros(2), t_final=15.0, dt=1e-2)
    dist, head = pose_error(res.q)
    assert dist[:, -1].max() < 1e-3, dist[:, -1].max()
    assert head[:, -1].max() < 1e-3, head[:, -1].max()
    # command_rate is exact: the velocity error is exp(-k4 t) times its start (RK4 at
    # k4 dt = 0.1 is good to ~1e-6 relative here), which a wrong V_c_dot would break. Where
    # theta crosses +-pi, w_c switches and the exponential restarts from a new error; a start
    # on alpha = +-pi (the goal straight behind: 4 of the grid) is on the switching line
    # itself, and which side the first RK4 stages see can be rounding. Theta crosses its wrap
    # for 1 (paper, d = 0) and 2 (physical, d = 0.1) starts; the other 26 or more must follow
    # the exponential.
    err = np.linalg.norm(res.V_c - res.V, axis=-1)
    early = res.t <= 2.0
    _, alpha, theta = polar_coordinates(res.e[:, early])
    smooth = ~np.any(np.abs(np.diff(theta, axis=-1)) > np.pi, axis=-1)
    smooth &= np.abs(alpha[:, 0]) < np.pi - 1e-9
    assert smooth.sum() >= 26
    predicted = err[smooth, :1] * np.exp(-k4 * res.t[early])
    assert err[:, 0].min() > 0.5
    np.testing.assert_allclose(
        err[smooth][:, early], predicted, rtol=0, atol=1e-5 * err[:, 0].max()
    )


# ---------------------------------------------------------------------- batches and gains
@pytest.mark.parametrize(
    ("cls", "gains"),
    [
        (PolarPosture, {"gamma": [1.0, 0.7, 1.4], "k": [3.0, 2.0, 4.0], "h": [2.0, 1.0, 0.5]}),
        (
            SamsonTimeVarying,
            {
                "k1": [1.0, 0.5, 2.0],
                "k2": [1.0, 2.0, 0.7],
                "k3": [3.0, 1.0, 2.0],
                "frequency": [1.0, 2.0, 0.5],
            },
        ),
    ],
    ids=["polar", "samson"],
)
def test_batch_with_per_robot_gains_equals_single_runs(cls, gains):
    q0 = Q0[[1, 9, 22]]
    batch = nh.simulate(
        nh.KinematicPlatform(0.2),
        cls(**{k: np.array(v) for k, v in gains.items()}),
        GOAL,
        q0,
        t_final=3.0,
        dt=1e-2,
    )
    for i in range(3):
        single = nh.simulate(
            nh.KinematicPlatform(0.2),
            cls(**{k: v[i] for k, v in gains.items()}),
            GOAL,
            q0[i],
            t_final=3.0,
            dt=1e-2,
        )
        np.testing.assert_allclose(batch.q[i], single.q, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(batch.V_c[i], single.V_c, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize(
    ("cls", "field"),
    [
        *[(PolarPosture, f) for f in ("gamma", "k", "h", "lyapunov_weight")],
        *[(SamsonTimeVarying, f) for f in ("k1", "k2", "k3", "frequency")],
    ],
)
@pytest.mark.parametrize(
    "value", [0.0, -1.0, float("nan"), float("inf"), True, "fast", np.array([1.0, -1.0])]
)
def test_bad_gains_raise_naming_them(cls, field, value):
    with pytest.raises(ValueError) as err:
        cls(**{field: value})
    assert str(err.value).startswith(field), str(err.value)


# ---------------------------------------------------------------------- scenarios
def test_scenario_builds_the_posture_laws():
    for name, keys, cls in [
        ("polar", {"gamma": 0.8, "k": 2.5, "h": 1.5}, PolarPosture),
        ("samson", {"k1": 0.9, "k2": 1.1, "k3": 2.0, "frequency": 1.3}, SamsonTimeVarying),
    ]:
        sc = parse_scenario(
            {
                "reference": {"type": "pose", "pose": [1.0, 0.5, 0.3]},
                "controller": {"kinematic": name, "torque": "none", **keys},
                "initial": {"q": [[0.0, 0.0, 0.0], [2.0, 2.0, 1.0]]},
                "simulation": {"t_final": 1.0, "dt": 0.01},
            }
        )
        assert type(sc.controller) is cls
        assert {k: getattr(sc.controller, k) for k in keys} == keys


@pytest.mark.slow
def test_park_scenario_parks():
    # the shipped scenario: polar law backstepped onto the dynamic platform, 24 starts, 15 s
    sc = load_scenario(Path(__file__).parents[2] / "scenarios" / "park.toml")
    assert isinstance(sc.controller, Backstepping)
    assert isinstance(sc.controller.kinematic, PolarPosture)
    res = sc.run()
    dist, head = pose_error(res.q, sc.reference)
    assert dist.shape[0] == 24 and dist[:, 0].min() > 1.9
    assert dist[:, -1].max() < 1e-3 and head[:, -1].max() < 1e-3
