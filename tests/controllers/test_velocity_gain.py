"""The velocity-gain law, Eq. (14), its Lyapunov function, Eq. (15)-(18), and the error
dynamics it relies on, Eq. (13); closed-loop convergence of the kinematic loop.
"""

from __future__ import annotations

import numpy as np
import pytest
from _unicycle import unicycle
from hypothesis import given, settings
from hypothesis import strategies as st

import nonholo as nh
from nonholo.controllers import VelocityGain
from nonholo.references import Circle, FigureEight
from nonholo.tracking import error_rate, wrap_angle

# ---------------------------------------------------------------------- helpers


def eq_13(e: np.ndarray, V: np.ndarray, V_r: np.ndarray) -> np.ndarray:
    """Eq. (13) as printed, written out here independently of nonholo.tracking."""
    e1, e2, e3 = e[..., 0], e[..., 1], e[..., 2]
    v, w, v_r, w_r = V[..., 0], V[..., 1], V_r[..., 0], V_r[..., 1]
    return np.stack(
        [w * e2 - v + v_r * np.cos(e3), -w * e1 + v_r * np.sin(e3), w_r - w + 0 * e1], axis=-1
    )


def fd_error(law, q_of_t, ref, t, d, h=1e-5):
    """Central difference of law.errors along the motion q(t) (e3 differenced wrapped)."""
    e_p = law.errors(q_of_t(t + h), ref.sample(t + h, d), d)
    e_m = law.errors(q_of_t(t - h), ref.sample(t - h, d), d)
    de = e_p - e_m
    de[..., 2] = wrap_angle(de[..., 2])
    return de / (2 * h)


# A robot moving at a constant V that is NOT the law's command, and a reference whose V_r
# changes (the figure eight), so every term of the chain rule is exercised.
ROBOT_Q0 = np.array([0.7, -0.4, 0.9])
ROBOT_V = np.array([1.1, -0.35])
REF = FigureEight(amplitude=2.0, period=9.0, center=(0.2, -0.1))
TIMES = np.linspace(0.3, 8.7, 57)


# ---------------------------------------------------------------------- Eq. (14)
def test_law_value_by_hand():
    # q = (-1, -1, 0), q_r = 0: e = (1, 1, 0); v_c = k1 e1 + v_r = 2 + 2.5 = 4.5,
    # w_c = w_r + ky e2 v_r + k2 v_r sin e3 = 1 + 2.5 + 0 = 3.5 (Eq. (14), ky = 1).
    law = VelocityGain(k1=2.0, k2=2.0)
    ref = Circle(v=2.5, omega=1.0).sample(0.0)
    np.testing.assert_allclose(law.command(0.0, np.array([-1.0, -1.0, 0.0]), ref, 0.0), [4.5, 3.5])
    # and with a heading error: e3 = pi/2 gives v_c = k1 e1, w_c = w_r + ky e2 v_r + k2 v_r
    law = VelocityGain(k1=1.5, k2=0.7, ky=0.3)
    V_c = law.law(np.array([0.4, -0.2, np.pi / 2]), np.array([2.0, 0.5]))
    np.testing.assert_allclose(V_c, [1.5 * 0.4, 0.5 + 0.3 * -0.2 * 2.0 + 0.7 * 2.0], atol=1e-15)


def test_zero_error_commands_the_reference_velocity(rng):
    law = VelocityGain(k1=3.0, k2=1.2, ky=0.8)
    V_r = rng.normal(size=(20, 2))
    np.testing.assert_allclose(law.law(np.zeros((20, 3)), V_r), V_r, atol=1e-15)


# ---------------------------------------------------------------------- Eq. (15)-(18)
finite = {"allow_nan": False, "allow_infinity": False}


@settings(deadline=None, max_examples=300)
@given(
    e1=st.floats(-10, 10, **finite),
    e2=st.floats(-10, 10, **finite),
    e3=st.floats(-np.pi, np.pi, **finite),
    v_r=st.floats(0.01, 10, **finite),
    w_r=st.floats(-5, 5, **finite),
    k1=st.floats(0.01, 10, **finite),
    k2=st.floats(0.01, 10, **finite),
    ky=st.floats(0.01, 10, **finite),
)
def test_closed_loop_lyapunov_rate_is_eq_18_and_non_positive(e1, e2, e3, v_r, w_r, k1, k2, ky):
    law = VelocityGain(k1=k1, k2=k2, ky=ky)
    e, V_r = np.array([e1, e2, e3]), np.array([v_r, w_r])
    V_c = law.law(e, V_r)
    e_dot = error_rate(e, V_c, V_r)  # kinematic loop: V = V_c
    h_dot = law.lyapunov_rate(e, e_dot)
    h_dot_18 = law.lyapunov_rate_closed_loop(e, V_r)
    # the terms that cancel (w e1 e2, ky e2 v_r sin e3 / ky) are each rounded: scale by them
    scale = 1.0 + np.abs(e * e_dot).sum() + abs(V_c[1] * e1 * e2) + abs(e2 * v_r * np.sin(e3))
    assert abs(h_dot - h_dot_18) <= 1e-9 * scale
    assert h_dot_18 <= 0.0
    assert h_dot <= 1e-9 * scale
    expected = -k1 * e1**2 - k2 / ky * v_r * np.sin(e3) ** 2  # Eq. (18)
    assert h_dot_18 == pytest.approx(expected, rel=1e-12, abs=1e-300)


def test_lyapunov_function_is_eq_15(rng):
    law = VelocityGain(ky=0.5)
    e = rng.normal(size=(50, 3))
    H = law.lyapunov(e)
    np.testing.assert_allclose(
        H, 0.5 * (e[:, 0] ** 2 + e[:, 1] ** 2) + (1 - np.cos(e[:, 2])) / 0.5, rtol=1e-14
    )
    assert np.all(H >= 0) and law.lyapunov(np.zeros(3)) == 0.0
    # H' is the chain rule of H along e(t): compare with a finite difference
    e_dot, h = rng.normal(size=(50, 3)), 1e-6
    fd = (law.lyapunov(e + h * e_dot) - law.lyapunov(e - h * e_dot)) / (2 * h)
    np.testing.assert_allclose(law.lyapunov_rate(e, e_dot), fd, rtol=1e-7, atol=1e-8)


# ---------------------------------------------------------------------- Eq. (13)
@pytest.mark.parametrize("d", [0.0, 0.35, -0.3])
def test_axle_midpoint_errors_obey_eq_13_exactly(d):
    # NOTES.md item 5: between the axle midpoints, the printed Eq. (13) holds for any d.
    law = VelocityGain(error_point="axle")
    s = REF.sample(TIMES, d)
    q = unicycle(TIMES, ROBOT_Q0, ROBOT_V, d)
    e = law.errors(q, s, d)
    fd = fd_error(law, lambda t: unicycle(t, ROBOT_Q0, ROBOT_V, d), REF, TIMES, d)
    np.testing.assert_allclose(fd, eq_13(e, ROBOT_V, s.V_r), atol=1e-8)


def test_tracked_point_errors_break_printed_eq_13_but_obey_the_generalised_form():
    d = 0.35
    law = VelocityGain(error_point="tracked")
    s = REF.sample(TIMES, d)
    q = unicycle(TIMES, ROBOT_Q0, ROBOT_V, d)
    e = law.errors(q, s, d)
    # the literal errors are the ones between the tracked points
    th = q[:, 2]
    dp = s.q_r[:, :2] - q[:, :2]
    np.testing.assert_allclose(e[:, 0], np.cos(th) * dp[:, 0] + np.sin(th) * dp[:, 1], atol=1e-14)
    np.testing.assert_allclose(e[:, 1], -np.sin(th) * dp[:, 0] + np.cos(th) * dp[:, 1], atol=1e-14)
    fd = fd_error(law, lambda t: unicycle(t, ROBOT_Q0, ROBOT_V, d), REF, TIMES, d)
    assert np.max(np.abs(fd - eq_13(e, ROBOT_V, s.V_r))) > 0.1  # the print is wrong here
    np.testing.assert_allclose(fd, error_rate(e, ROBOT_V, s.V_r, d), atol=1e-8)


@pytest.mark.parametrize(("error_point", "d"), [("axle", 0.0), ("axle", 0.35), ("tracked", 0.35)])
def test_command_rate_is_the_derivative_of_command_along_the_motion(error_point, d):
    law = VelocityGain(k1=1.7, k2=2.3, ky=0.6, error_point=error_point)

    def q_of_t(t):
        return unicycle(t, ROBOT_Q0, ROBOT_V, d)

    s = REF.sample(TIMES, d)
    assert np.any(np.abs(s.dV_r) > 0.1)  # the reference accelerates: dV_r enters
    V_c, V_c_dot = law.command_rate(TIMES, q_of_t(TIMES), ROBOT_V, s, d)
    np.testing.assert_allclose(V_c, law.command(TIMES, q_of_t(TIMES), s, d), atol=1e-15)
    assert np.min(np.linalg.norm(V_c - ROBOT_V, axis=-1)) > 0.1  # V != V_c along the motion
    h = 1e-5
    fd = (
        law.command(TIMES, q_of_t(TIMES + h), REF.sample(TIMES + h, d), d)
        - law.command(TIMES, q_of_t(TIMES - h), REF.sample(TIMES - h, d), d)
    ) / (2 * h)
    np.testing.assert_allclose(V_c_dot, fd, atol=1e-7)


# ---------------------------------------------------------------------- bad gains
@pytest.mark.parametrize("field", ["k1", "k2", "ky"])
@pytest.mark.parametrize(
    "value", [0.0, -1.0, float("nan"), float("inf"), True, "fast", np.array([1.0, -1.0])]
)
def test_bad_gains_raise_naming_them(field, value):
    with pytest.raises(ValueError) as err:
        VelocityGain(**{field: value})
    assert str(err.value).startswith(field), str(err.value)


def test_bad_error_point_raises():
    with pytest.raises(ValueError, match=r"error_point.*axle.*tracked"):
        VelocityGain(error_point="middle")


# ---------------------------------------------------------------------- closed kinematic loop
def start_grid(ref, d: float) -> np.ndarray:
    """3 x 3 positions and 3 headings around the reference's start: 27 robots."""
    q_r0 = ref.sample(0.0, d).q_r
    offsets = [
        (dx, dy, dth)
        for dx in (-1.0, 0.0, 1.0)
        for dy in (-1.0, 0.0, 1.0)
        for dth in (-np.pi / 2, 0.0, np.pi / 2)
    ]
    return q_r0 + np.array(offsets)


@pytest.mark.parametrize("d", [0.0, 0.3])
@pytest.mark.parametrize(
    ("ref", "horizon"),
    [(Circle(v=2.5, omega=1.0), 8.0), (FigureEight(amplitude=2.0, period=20.0), 20.0)],
    ids=["circle", "figure-eight"],
)
@pytest.mark.slow
def test_kinematic_loop_converges_from_a_grid_of_starts(ref, horizon, d):
    # Measured (dt = 1e-2, k1 = k2 = 2): max |e| over the 27 starts is 7e-4 at 5 s and 4e-6
    # at 8 s on the circle; 6e-3 at 10 s and 1.5e-5 at 20 s on the slower figure eight
    # (v_r between 0.41 and 0.89 m/s). Both horizons leave a margin of ~70 on 1e-3.
    law = VelocityGain(k1=2.0, k2=2.0)
    q0 = start_grid(ref, d)
    res = nh.simulate(nh.KinematicPlatform(d), law, ref, q0, t_final=horizon, dt=1e-2, fast=False)
    assert res.e.shape == (27, res.t.size, 3)
    e_final = np.linalg.norm(res.e[:, -1], axis=-1)
    assert e_final.max() < 1e-3, e_final.max()
    assert np.linalg.norm(res.e[:, 0], axis=-1).max() > 1.0  # they did start far away
    # Eq. (18) along each run: H' <= 0 pointwise and H non-increasing sample to sample
    assert res.H_dot.max() <= 1e-12
    assert np.diff(res.H, axis=-1).max() <= 1e-12
    np.testing.assert_allclose(res.H_dot, law.lyapunov_rate_closed_loop(res.e, res.V_r), atol=1e-9)
