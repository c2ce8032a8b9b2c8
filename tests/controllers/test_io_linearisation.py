"""Input-output linearisation (Yamamoto and Yun): the output error decays as exp(-k t), the
heading follows the zero dynamics, exact command_rate, convergence, and a derived output-error
bound under robust damping on a perturbed plant.
"""

from __future__ import annotations

import numpy as np
import pytest
from _robust_setup import BOUNDS, D_BAR, model, offset_starts, perturbed, velocity_energy
from _unicycle import unicycle

import nonholo as nh
from nonholo.controllers import Backstepping, IOLinearisation, RobustDamping
from nonholo.references import Circle, FigureEight, Line
from nonholo.tracking import wrap_angle

CIRCLE = Circle(v=2.5, omega=1.0)
EIGHT = FigureEight(amplitude=2.0, period=20.0)
REF = FigureEight(amplitude=2.0, period=9.0, center=(0.2, -0.1))  # V_r varies
TIMES = np.linspace(0.3, 8.7, 57)
ROBOT_Q0, ROBOT_V = np.array([0.7, -0.4, 0.9]), np.array([1.1, -0.35])


def output_error(law, res, d):
    y, y_r = law.output_points(res.q, res.reference.sample(res.t, d), d)
    return np.linalg.norm(y_r - y, axis=-1)


def test_on_the_reference_the_command_is_the_reference_velocity(rng):
    law = IOLinearisation(b=0.3, k=2.0)
    for d in (0.0, 0.4):
        s = REF.sample(TIMES, d)
        np.testing.assert_allclose(law.command(TIMES, s.q_r, s, d), s.V_r, atol=1e-12)


@pytest.mark.parametrize("d", [0.0, 0.35])
def test_output_error_decays_exactly_as_exp_minus_kt(d):
    # The kinematic loop's output error obeys e_y' = -k e_y exactly, from any start.
    law = IOLinearisation(b=0.4, k=1.5)
    q0 = offset_starts(EIGHT, d)
    dev = {}
    for dt in (1e-2, 5e-3):
        res = nh.simulate(nh.KinematicPlatform(d), law, EIGHT, q0, t_final=4.0, dt=dt, fast=False)
        ey = output_error(law, res, d)
        dev[dt] = np.max(np.abs(ey / (ey[:, :1] * np.exp(-1.5 * res.t)) - 1))
    # what is left is RK4's error of the whole (nonlinear) loop: 4th order, 2.6e-8 at 1e-2
    assert dev[1e-2] < 1e-7
    assert 10.0 < dev[1e-2] / dev[5e-3] < 22.0
    # the law's Lyapunov function is |y_r - y|^2 / 2 of the axle errors: H' = -2 k H exactly
    np.testing.assert_allclose(res.H, 0.5 * ey**2, rtol=1e-12)
    np.testing.assert_allclose(res.H_dot, -2 * 1.5 * res.H, rtol=1e-9, atol=1e-15)


@pytest.mark.slow
def test_heading_follows_the_zero_dynamics_on_a_line():
    # On y = y_r with w_r = 0: e3' = -(v_r / b) sin e3, so tan(e3/2) = tan(e3(0)/2) exp(-v_r t / b).
    b, v_r = 0.5, 1.2
    ref = Line(speed=v_r)
    law = IOLinearisation(b=b, k=2.0)
    e30 = np.array([2.5, 1.0, -2.0])
    # the robot's point b ahead sits on the cart's point b ahead: q = y_r - b u(theta)
    q0 = np.column_stack([b - b * np.cos(-e30), -b * np.sin(-e30), -e30])
    res = nh.simulate(nh.KinematicPlatform(0.0), law, ref, q0, t_final=3.0, dt=1e-3, fast=False)
    np.testing.assert_allclose(output_error(law, res, 0.0), 0.0, atol=1e-12)
    e3 = wrap_angle(res.q_r[None, :, 2] - res.q[..., 2])
    exact = 2 * np.arctan(np.tan(e30[:, None] / 2) * np.exp(-v_r * res.t / b))
    np.testing.assert_allclose(e3, exact, atol=1e-9)
    rate = (e3[:, 2:] - e3[:, :-2]) / (2e-3)  # central differences (error ~ 1e-6 here)
    np.testing.assert_allclose(law.zero_dynamics_rate(e3, res.V_r)[:, 1:-1], rate, atol=1e-5)


@pytest.mark.parametrize("d", [0.0, 0.35])
def test_command_rate_is_the_derivative_along_the_motion(d):
    law = IOLinearisation(b=0.4, k=1.3)

    def q_of_t(t):
        return unicycle(t, ROBOT_Q0, ROBOT_V, d)

    s = REF.sample(TIMES, d)
    assert np.any(np.abs(s.dV_r) > 0.1)
    V_c, V_c_dot = law.command_rate(TIMES, q_of_t(TIMES), ROBOT_V, s, d)
    np.testing.assert_allclose(V_c, law.command(TIMES, q_of_t(TIMES), s, d), atol=1e-15)
    assert np.min(np.linalg.norm(V_c - ROBOT_V, axis=-1)) > 0.1
    h = 1e-5
    fd = (
        law.command(TIMES, q_of_t(TIMES + h), REF.sample(TIMES + h, d), d)
        - law.command(TIMES, q_of_t(TIMES - h), REF.sample(TIMES - h, d), d)
    ) / (2 * h)
    np.testing.assert_allclose(V_c_dot, fd, atol=1e-7)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("ref", "horizon"), [(CIRCLE, 10.0), (EIGHT, 20.0)], ids=["circle", "figure-eight"]
)
def test_converges_kinematic_and_torque_loop(ref, horizon):
    law = IOLinearisation(b=0.5, k=1.0)
    q0 = offset_starts(ref, 0.0)
    runs = [
        nh.simulate(nh.KinematicPlatform(0.0), law, ref, q0, t_final=horizon, dt=1e-2, fast=False)
    ]
    if isinstance(ref, Circle):  # and once on the dynamic platform under backstepping
        m = model()
        runs.append(
            nh.simulate(
                m, Backstepping(law, m, k4=10.0), ref, q0, t_final=horizon, dt=1e-2, fast=False
            )
        )
    for res in runs:
        e = np.linalg.norm(res.e, axis=-1)  # axle-midpoint errors, heading included
        assert e[:, 0].min() > 0.5
        # measured: 8e-5 (circle, 10 s, e^-k t = 4.5e-5) and 5e-9 (figure eight, 20 s)
        assert e[:, -1].max() < 2e-4, e[:, -1].max()


@pytest.mark.slow
def test_output_error_bound_under_robust_damping_on_a_perturbed_plant():
    # e_y' = -k e_y + T(theta) V~ exactly, and |T V~|^2 = v~^2 + b^2 w~^2 <= c 2W with
    # c = max(1/mu_1, b^2/mu_2) and the plant's mu. With the comparison-lemma envelope
    # W <= W_env (decreasing towards W_inf), for t >= t1:
    # |e_y(t)| <= exp(-k (t - t1)) |e_y(t1)| + sqrt(2 c max(W_env(t1), W_inf)) / k.
    b, k, d = 0.5, 1.0, 0.3
    plant = perturbed(d, "sinusoid", (D_BAR, -D_BAR))
    law = IOLinearisation(b=b, k=k)
    rd = RobustDamping(law, model(d), k4=10.0, kappa=1.0, **BOUNDS)
    res = nh.simulate(plant, rd, EIGHT, offset_starts(EIGHT, d), t_final=8.0, dt=1e-2, fast=False)
    W = velocity_energy(plant, res.V_c - res.V)
    alpha, W_inf = float(rd.decay_rate()), float(rd.energy_bound())
    W_env = W[:, :1] * np.exp(-alpha * res.t) + W_inf * (1 - np.exp(-alpha * res.t))
    assert np.all(W <= W_env)
    mu = plant.reduced_mass_matrix(np.zeros(3))
    c = max(1 / mu[0, 0], b**2 / mu[1, 1])
    ey = output_error(law, res, d)
    i1 = int(np.searchsorted(res.t, 3.0))
    after = res.t[i1:] - res.t[i1]
    bound = (
        ey[:, i1 : i1 + 1] * np.exp(-k * after)
        + np.sqrt(2 * c * np.maximum(W_env[:, i1 : i1 + 1], W_inf)) / k
    )
    assert np.all(ey[:, i1:] <= bound)
    # plain backstepping on the same plant ends with a larger output error
    bs = nh.simulate(
        plant,
        Backstepping(law, model(d), k4=10.0),
        EIGHT,
        offset_starts(EIGHT, d),
        t_final=8.0,
        dt=1e-2,
        fast=False,
    )
    assert output_error(law, bs, d)[:, -100:].max() > ey[:, -100:].max()


@pytest.mark.parametrize("field", ["b", "k"])
@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), True, "far"])
def test_bad_gains_raise_naming_them(field, value):
    with pytest.raises(ValueError) as err:
        IOLinearisation(**{field: value})
    assert str(err.value).startswith(field), str(err.value)


def test_scenario_builds_the_law():
    from nonholo.scenario import parse_scenario

    sc = parse_scenario(
        {
            "reference": {"type": "circle"},
            "controller": {"kinematic": "io_linearisation", "b": 0.3, "k": 2.0, "torque": "none"},
            "simulation": {"t_final": 1.0, "dt": 0.01},
        }
    )
    assert isinstance(sc.controller, IOLinearisation)
    assert (sc.controller.b, sc.controller.k) == (0.3, 2.0)
