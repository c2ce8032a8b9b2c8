"""Pure pursuit (Coulter 1992): the arc through the goal, exact command_rate, no steady-state
error on lines and circles, a residual on the figure eight that shrinks with the look-ahead,
the linearised error bound on a perturbed plant, validation and scenario keys.
"""

from __future__ import annotations

import numpy as np
import pytest
from _robust_setup import BOUNDS, D_BAR, model, offset_starts, perturbed, velocity_energy
from _unicycle import unicycle

import nonholo as nh
from nonholo.controllers import PurePursuit, RobustDamping
from nonholo.references import Circle, FigureEight, Line

CIRCLE = Circle(v=2.5, omega=1.0)
EIGHT = FigureEight(amplitude=2.0, period=20.0)
REF = FigureEight(amplitude=2.0, period=9.0, center=(0.2, -0.1))
TIMES = np.linspace(0.3, 8.7, 57)
ROBOT_Q0, ROBOT_V = np.array([0.7, -0.4, 0.9]), np.array([1.1, -0.35])


def test_curvature_is_the_arc_through_the_goal():
    # Robot at the origin heading +x; the goal on a line reference 2 s ahead at (2, 1):
    # the circle through (0, 0) tangent to +x and through (2, 1) has radius (4 + 1) / 2 = 2.5.
    ref = Line(speed=1.0, start=(0.0, 1.0))
    law = PurePursuit(ref, lookahead=2.0, k_along=0.5)
    V_c = law.command(0.0, np.zeros(3), ref.sample(0.0), 0.0)
    # v_c = v_r + k_along e1 with e1 = 0 (the cart is beside the robot)
    np.testing.assert_allclose(V_c, [1.0, 1.0 / 2.5], atol=1e-15)


@pytest.mark.parametrize("d", [0.0, 0.35])
def test_command_rate_is_the_derivative_along_the_motion(d):
    law = PurePursuit(REF, lookahead=0.7, k_along=1.2)

    def q_of_t(t):
        return unicycle(t, ROBOT_Q0, ROBOT_V, d)

    s = REF.sample(TIMES, d)
    V_c, V_c_dot = law.command_rate(TIMES, q_of_t(TIMES), ROBOT_V, s, d)
    np.testing.assert_allclose(V_c, law.command(TIMES, q_of_t(TIMES), s, d), atol=1e-15)
    assert np.mean(np.linalg.norm(V_c - ROBOT_V, axis=-1)) > 0.5  # V is not the command
    fd = {}
    for h in (1e-4, 5e-5):
        fd[h] = (
            law.command(TIMES + h, q_of_t(TIMES + h), REF.sample(TIMES + h, d), d)
            - law.command(TIMES - h, q_of_t(TIMES - h), REF.sample(TIMES - h, d), d)
        ) / (2 * h)
    # central differences converge to the exact rate at second order in h
    err = {h: np.abs(V_c_dot - f).max() for h, f in fd.items()}
    assert err[5e-5] < 1e-5 * np.abs(V_c_dot).max()
    assert 3.5 < err[1e-4] / err[5e-5] < 4.5


@pytest.mark.slow
@pytest.mark.parametrize(
    ("ref", "horizon"), [(CIRCLE, 10.0), (Line(speed=1.5), 10.0)], ids=["circle", "line"]
)
def test_no_steady_state_error_on_circles_and_lines(ref, horizon):
    law = PurePursuit(ref, lookahead=0.5, k_along=1.0)
    q0 = offset_starts(ref, 0.0)
    res = nh.simulate(nh.KinematicPlatform(0.0), law, ref, q0, t_final=horizon, dt=1e-2, fast=False)
    e = np.linalg.norm(res.e, axis=-1)
    assert e[:, 0].min() > 0.5
    assert e[:, -1].max() < 1e-3, e[:, -1].max()  # measured 7e-5 on the circle


@pytest.mark.slow
def test_figure_eight_residual_shrinks_with_the_lookahead():
    # The chord's curvature is the path's averaged over the look-ahead: a residual remains.
    # one batch: three look-ahead times (per-robot) from the same three starts
    T_L = np.repeat([0.8, 0.4, 0.2], 3)
    q0 = np.tile(offset_starts(EIGHT, 0.0), (3, 1))
    law = PurePursuit(EIGHT, lookahead=T_L)
    res = nh.simulate(nh.KinematicPlatform(0.0), law, EIGHT, q0, t_final=20.0, dt=1e-2, fast=False)
    err = np.linalg.norm(res.e[:, res.t >= 15.0, :2], axis=-1).max(axis=1).reshape(3, 3)
    late = dict(zip((0.8, 0.4, 0.2), err.max(axis=1), strict=True))
    assert late[0.8] > 1.5 * late[0.4] > 1.5**2 * late[0.2]
    assert late[0.2] < 2e-3, late


@pytest.mark.slow
def test_linearised_lateral_bound_on_a_perturbed_plant():
    # On a line, to first order: y'' + (2/T) y' + (2/T^2) y = -v_r w~ and e1' = -k e1 + v~.
    # Peak-to-peak gains: the impulse response T exp(-t/T) sin(t/T) has L1 norm
    # T^2 coth(pi/2) / 2; 1/(s + k) has 1/k. With |v~| <= sqrt(2W/mu_1), |w~| <= sqrt(2W/mu_2)
    # and W ultimately below W_inf (robust damping's envelope), the late errors obey
    # |e2| <= T^2 coth(pi/2)/2 v_r sqrt(2 W_inf/mu_2), |e1| <= sqrt(2 W_inf/mu_1)/k.
    T_L, k, v_r = 0.5, 1.0, 1.5
    ref = Line(speed=v_r)
    plant = perturbed(0.0, "sinusoid", (D_BAR, -D_BAR))
    law = PurePursuit(ref, lookahead=T_L, k_along=k)
    rd = RobustDamping(law, model(), k4=10.0, kappa=1.0, **BOUNDS)
    q0 = offset_starts(ref, 0.0)
    res = nh.simulate(plant, rd, ref, q0, t_final=12.0, dt=1e-2, fast=False)
    W = velocity_energy(plant, res.V_c - res.V)
    W_inf = float(rd.energy_bound())
    late = res.t >= 6.0
    assert W[:, late].max() < W_inf
    mu = plant.reduced_mass_matrix(np.zeros(3))
    e2_bound = T_L**2 / (2 * np.tanh(np.pi / 2)) * v_r * np.sqrt(2 * W_inf / mu[1, 1])
    e1_bound = np.sqrt(2 * W_inf / mu[0, 0]) / k
    e = np.abs(res.e[:, late])
    assert e[..., 1].max() < e2_bound, (e[..., 1].max(), e2_bound)
    assert e[..., 0].max() < e1_bound, (e[..., 0].max(), e1_bound)


@pytest.mark.parametrize("field", ["lookahead", "k_along"])
@pytest.mark.parametrize("value", [0.0, -1.0, float("inf"), "soon"])
def test_bad_gains_raise_naming_them(field, value):
    with pytest.raises(ValueError) as err:
        PurePursuit(CIRCLE, **{field: value})
    assert str(err.value).startswith(field), str(err.value)


def test_reference_must_be_a_reference():
    with pytest.raises(ValueError, match=r"reference = .*must be a nonholo.references.Reference"):
        PurePursuit(None)


def test_scenario_builds_the_law_with_the_scenarios_reference():
    from nonholo.scenario import parse_scenario

    sc = parse_scenario(
        {
            "reference": {"type": "figure_eight"},
            "controller": {"kinematic": "pure_pursuit", "lookahead": 0.8, "torque": "none"},
            "simulation": {"t_final": 1.0, "dt": 0.01},
        }
    )
    law = sc.controller
    assert isinstance(law, PurePursuit) and law.lookahead == 0.8 and law.k_along == 1.0
    assert law.reference is sc.reference
