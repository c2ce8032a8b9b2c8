"""The compiled core reproduces simulate's numpy RK4 path, and says when it cannot run."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

import nonholo as nh
from nonholo.controllers import Backstepping, VelocityGain
from nonholo.controllers.base import KinematicController, TorqueController, TorqueOutput
from nonholo.kernels import compose, jit, mathlib
from nonholo.references import Circle, FigureEight

# Not bit-identical: the compiled forms take their own sine and cosine (within an ulp of
# libm's), e3's from the angle-difference identity, and products with reciprocals for quotients.
RTOL, ATOL = 1e-10, 1e-12
CIRCLE = Circle(v=2.5, omega=1.0)
PAPER = nh.PlatformParams(mass=10.0, inertia=5.0, wheel_radius=2.0, half_track=0.5)


def _both(plant, ctrl, ref=CIRCLE, q0=(-1.0, -1.0, 0.0), **kw):
    fast = nh.simulate(plant, ctrl, ref, q0, fast=True, **kw)
    slow = nh.simulate(plant, ctrl, ref, q0, fast=False, **kw)
    assert fast.info["kernel"] == "compiled"
    assert slow.info["kernel"] == "numpy"
    return fast, slow


def _assert_same(fast, slow, atol: float = ATOL) -> None:
    np.testing.assert_array_equal(fast.t, slow.t)
    for name in ("q", "V", "V_c", "tau", "z"):
        a, b = getattr(fast, name), getattr(slow, name)
        if b is None:
            assert a is None
            continue
        assert a.shape == b.shape, name
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=atol, err_msg=name)


def _backstepping(plant, law=None, model=None, k4=10.0):
    return Backstepping(law or VelocityGain(2.0, 2.0), model=model or plant, k4=k4)


# ---------------------------------------------------------------------- dynamic loop
@pytest.mark.parametrize(
    ("model", "d"), [("physical", 0.0), ("physical", 0.3), ("paper", 0.0), ("paper", 0.3)]
)
@pytest.mark.slow
def test_dynamic_loop_matches_numpy(model: str, d: float) -> None:
    plant = nh.Platform(PAPER.replace(com_offset=d, friction=0.05), model=model)
    _assert_same(*_both(plant, _backstepping(plant), t_final=1.0, dt=1e-3))


@pytest.mark.slow
def test_coulomb_friction_and_mismatched_model_match_numpy() -> None:
    plant = nh.Platform(PAPER.replace(com_offset=0.3, friction=0.1, coulomb=0.4))
    model = nh.Platform(
        nh.PlatformParams(
            mass=12.0, inertia=4.0, com_offset=0.25, wheel_radius=1.8, half_track=0.55, friction=0.0
        ),
        model="paper",
    )
    _assert_same(*_both(plant, _backstepping(plant, model=model), t_final=1.0, dt=1e-3))


def test_tracked_error_point_with_changing_reference_speed_matches_numpy() -> None:
    # A figure eight has dV_r != 0, which exercises every term of the command rate.
    plant = nh.Platform(PAPER.replace(com_offset=0.3))
    law = VelocityGain(k1=3.0, k2=1.5, ky=2.0, error_point="tracked")
    fast, slow = _both(
        plant,
        _backstepping(plant, law=law),
        ref=FigureEight(),
        q0=(0.5, -0.5, 2.0),
        t_final=2.0,
        dt=1e-2,
    )
    _assert_same(fast, slow)


@pytest.mark.parametrize("period", [0.003, 0.005])  # 1000 steps: 1000 % 3 != 0, 1000 % 5 == 0
def test_zero_order_hold_matches_numpy(period: float) -> None:
    plant = nh.Platform(PAPER.replace(com_offset=0.3))
    fast, slow = _both(
        plant, _backstepping(plant), t_final=1.0, dt=1e-3, control_period=period, output_every=7
    )
    _assert_same(fast, slow)
    # the recorded command is piecewise constant over each hold period
    hold = round(period / 1e-3)
    full = nh.simulate(
        plant, _backstepping(plant), CIRCLE, (-1.0, -1.0, 0.0), t_final=1.0, dt=1e-3,
        control_period=period, fast=True,
    )  # fmt: skip
    assert np.all(np.diff(full.tau[:hold], axis=0) == 0)
    assert np.any(full.tau[hold] != full.tau[hold - 1])


@pytest.mark.parametrize("n", [16, 200])  # chunks of 8, and of 64 with a partial last chunk
def test_batch_with_per_robot_parameters_matches_numpy(n: int) -> None:
    rng = np.random.default_rng(7)
    params = PAPER.replace(
        mass=rng.uniform(8.0, 12.0, n),
        com_offset=rng.choice([0.0, 0.2, 0.3], n),  # repeated offsets share a reference
        friction=rng.uniform(0.0, 0.1, n),
    )
    plant = nh.Platform(params)
    law = VelocityGain(k1=rng.uniform(1.0, 3.0, n), k2=2.0, ky=rng.uniform(0.5, 2.0, n))
    ctrl = _backstepping(plant, law=law, model=nh.Platform(PAPER), k4=rng.uniform(5.0, 15.0, n))
    q0 = np.array([-1.0, -1.0, 0.0]) + rng.normal(0.0, 0.5, (n, 3))
    V0 = rng.normal(0.0, 0.5, (n, 2))
    fast, slow = _both(plant, ctrl, q0=q0, V0=V0, t_final=0.5, dt=1e-3, output_every=10)
    assert fast.q.shape == (n, 51, 3)
    _assert_same(fast, slow)


@pytest.mark.parametrize("loop", ["dynamic", "kinematic"])
def test_a_robot_gives_the_same_bits_alone_in_a_batch_and_on_any_thread_count(
    loop: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    rng = np.random.default_rng(3)
    if loop == "dynamic":
        plant = nh.Platform(PAPER.replace(com_offset=0.3))
        ctrl = _backstepping(plant)
    else:
        plant, ctrl = nh.KinematicPlatform(com_offset=0.3), VelocityGain()
    # 150 robots: chunks of 64, 64 and 22 (the last padded); robot 0 alone runs scalar. Its
    # arithmetic must not depend on its place (vector lane, padding) or on the threads.
    q0 = rng.normal(0.0, 1.0, (150, 3))
    runs = []
    for threads in (1, 2):  # forced: a machine with one core still runs two threads here
        monkeypatch.setattr(compose, "_threads", lambda n=threads: n)
        monkeypatch.setattr(compose, "PARALLEL_MIN_WORK", 0)
        runs.append(nh.simulate(plant, ctrl, CIRCLE, q0, t_final=0.2, dt=1e-3, fast=True))
    alone = nh.simulate(plant, ctrl, CIRCLE, q0[0], t_final=0.2, dt=1e-3, fast=True)
    assert runs[1].info["threads"] == 2 and runs[0].info["threads"] == 1
    np.testing.assert_array_equal(runs[0].q, runs[1].q)
    np.testing.assert_array_equal(runs[0].V_c, runs[1].V_c)
    np.testing.assert_array_equal(runs[0].q[0], alone.q)


def test_overflow_is_reported_as_simulation_error_not_a_crash() -> None:
    # v w overflows in the Coriolis term: the loop must carry inf/nan out, not raise.
    plant = nh.Platform(PAPER.replace(com_offset=0.3))
    with pytest.raises(nh.SimulationError, match="non-finite") as err:
        nh.simulate(
            plant, _backstepping(plant), CIRCLE, (0.0, 0.0, 0.0), V0=(1e200, 1e200),
            t_final=0.1, dt=1e-3, fast=True,
        )  # fmt: skip
    # in the user's language: a plain number, not numpy's repr
    assert re.search(r" is (nan|inf|-inf)$", str(err.value)), str(err.value)
    assert "np.float64" not in str(err.value)


# ---------------------------------------------------------------------- kinematic loop
@pytest.mark.parametrize("error_point", ["axle", "tracked"])
def test_kinematic_loop_matches_numpy(error_point: str) -> None:
    rng = np.random.default_rng(11)
    n = 6
    plant = nh.KinematicPlatform(com_offset=rng.choice([0.0, 0.3], n))
    law = VelocityGain(k1=2.0, k2=rng.uniform(1.0, 3.0, n), error_point=error_point)
    q0 = rng.normal(0.0, 1.0, (n, 3))
    _assert_same(*_both(plant, law, q0=q0, t_final=2.0, dt=1e-2))
    _assert_same(*_both(plant, law, q0=q0, t_final=2.0, dt=1e-2, control_period=0.03))


# ---------------------------------------------------------------------- pieces and scope
def test_sincos_is_within_an_ulp_of_libm_and_nan_for_nan_and_inf() -> None:
    # The compiled forms' own sine and cosine (vectorisable, unlike libm's): the reduction is
    # exact up to SINCOS_MAX, so the error stays at the polynomial's.
    jit.ensure_compiled()
    rng = np.random.default_rng(5)
    quarter_turns = np.arange(-8, 9) * (math.pi / 2)
    angles = np.concatenate(
        [
            rng.uniform(-4.0, 4.0, 2000),
            rng.uniform(-1e3, 1e3, 2000),
            rng.uniform(-1.5e6, 1.5e6, 2000),
            rng.uniform(1e6, 8e8, 200),  # up to SINCOS_MAX: the three-part reduction
            quarter_turns,
            np.nextafter(quarter_turns, 10.0),
            quarter_turns + math.pi / 4,  # where the reduced argument is largest
            [0.0, -0.0, 1e-300, -1e-12],
        ]
    )
    got = np.array([mathlib.sincos(a) for a in angles])
    np.testing.assert_allclose(got[:, 0], np.cos(angles), rtol=0, atol=2.3e-16)
    np.testing.assert_allclose(got[:, 1], np.sin(angles), rtol=0, atol=2.3e-16)
    for a in (math.nan, math.inf, -math.inf):
        assert all(math.isnan(v) for v in mathlib.sincos(a))


def test_exp_is_within_an_ulp_of_numpy_and_keeps_its_limits() -> None:
    # The compiled forms' own exponential (vectorisable, unlike libm's): fdlibm's, within an ulp
    # for every normal result; the Gaussians of the neural law take it at -0.5 d^2 <= 0.
    jit.ensure_compiled()
    rng = np.random.default_rng(6)
    x = np.concatenate(
        [
            rng.uniform(-40.0, 0.0, 3000),  # the Gaussians' range
            rng.uniform(-708.0, 709.0, 3000),  # every normal result
            np.arange(-20, 21) * math.log(2.0),  # where the reduction switches k
            [0.0, -0.0, 1e-300, -1e-17, 709.78, -708.39],
        ]
    )
    got = np.array([mathlib.exp(v) for v in x])
    want = np.exp(x)
    assert np.all(np.abs(got - want) <= np.spacing(want))
    # subnormal results, within a spacing of the smallest; 0, inf and nan at the limits
    tiny = np.linspace(-745.0, -709.0, 200)
    sub = np.array([mathlib.exp(v) for v in tiny])
    np.testing.assert_allclose(sub, np.exp(tiny), rtol=1e-12, atol=5e-324)
    assert mathlib.exp(-746.0) == 0.0 and mathlib.exp(-math.inf) == 0.0
    assert mathlib.exp(710.0) == math.inf and mathlib.exp(math.inf) == math.inf
    assert math.isnan(mathlib.exp(math.nan))


def test_tanh_is_within_its_error_bound_of_numpy_and_keeps_its_limits() -> None:
    # The compiled forms' own tanh (vectorisable, unlike libm's): the Taylor series below 0.4,
    # y = 2 / (exp(2a) + 1) and 1 - y above. The bound, first order in u = 2**-53: exp(2a)
    # within 1.5 u relative (the polynomial's roundings; 2**k exact), the sum and the quotient
    # 0.5 u each, so y within 2.5 u; 1 - y then within 2.5 u y / (1 - y) + 0.5 u relative, at
    # most 4.6 u at a = 0.4 (y = 0.62), that is 3.5 spacings of tanh(0.4) = 0.38 (spacing u/2),
    # and less above (3 spacings where tanh = 0.5). The series' rounding: about 1 spacing.
    jit.ensure_compiled()
    rng = np.random.default_rng(7)
    x = np.concatenate(
        [
            rng.uniform(-25.0, 25.0, 4000),
            rng.uniform(-1.0, 1.0, 4000),
            np.geomspace(1e-300, 30.0, 600),
            -np.geomspace(1e-300, 30.0, 600),
            np.nextafter(0.4, [0.0, 1.0]),  # either side of the switch
            np.arange(1, 56) * (math.log(2.0) / 2.0),  # the reduction's centres (r = 0)
            np.nextafter((np.arange(56) + 0.5) * (math.log(2.0) / 2.0), 0.0),  # where k changes
            np.nextafter((np.arange(56) + 0.5) * (math.log(2.0) / 2.0), 30.0),
            np.nextafter(19.1, [0.0, 30.0]),  # either side of the saturated branch
            [0.0, -0.0, 5e-324, -5e-324, 19.0, 19.1, -19.1, 1e300, -1e300],
        ]
    )
    got = np.array([mathlib.tanh(v) for v in x])
    want = np.tanh(x)
    assert np.all(np.abs(got - want) <= 3.5 * np.spacing(np.abs(want)))
    assert np.array_equal(np.signbit(got), np.signbit(want))  # -0.0 stays -0.0
    assert mathlib.tanh(math.inf) == 1.0 and mathlib.tanh(-math.inf) == -1.0
    assert math.isnan(mathlib.tanh(math.nan))


def _ulps(got: np.ndarray, want: np.ndarray) -> np.ndarray:
    """|got - want| in spacings of the larger magnitude; 0 where equal (nan with nan too)."""
    same = (got == want) | (np.isnan(got) & np.isnan(want))
    with np.errstate(invalid="ignore"):
        gap = np.abs(got - want) / np.spacing(np.maximum(np.abs(got), np.abs(want)))
    return np.where(same, 0.0, gap)


# signs, zeros, infinities, nan, tiny and huge values and fdlibm atan's reduction breakpoints
_EDGES = np.array(
    [0.0, -0.0, 1.0, -1.0, np.inf, -np.inf, np.nan, 5e-324, -1e-300, 1e-160, 1e300, -1e300]
    + [c * f for c in (0.4375, 0.6875, 1.1875, 2.4375) for f in (1.0, 1 - 2**-52, 1 + 2**-52)]
    + [2.0**-29, 2.0**66, -(2.0**66)]
)


def _pairs(
    rng: np.random.Generator, decades: float, n: int = 4000
) -> tuple[np.ndarray, np.ndarray]:
    """n random (y, x) of both signs, log-uniform over 10**(+-decades), then every edge pair."""
    y0, x0 = np.meshgrid(_EDGES, _EDGES)
    y = rng.normal(size=n) * 10.0 ** rng.uniform(-decades, decades, n)
    x = rng.normal(size=n) * 10.0 ** rng.uniform(-decades, decades, n)
    return np.concatenate([y, y0.ravel()]), np.concatenate([x, x0.ravel()])


def test_atan2_is_within_an_ulp_of_numpy_with_its_special_cases() -> None:
    # The posture laws' polar angle (vectorisable, unlike libm's): fdlibm's polynomials with
    # selects. Within an ulp everywhere, and numpy's (C99's) value at every signed zero, inf
    # and nan, signs of zero included.
    jit.ensure_compiled()
    y, x = _pairs(np.random.default_rng(12), 9.0)
    t = np.linspace(-3.0, 3.0, 3001)  # atan itself, densely across its five ranges
    y, x = np.concatenate([y, t]), np.concatenate([x, np.ones_like(t)])
    got = np.array([mathlib.atan2(a, b) for a, b in zip(y, x, strict=True)])
    want = np.arctan2(y, x)
    assert np.all(_ulps(got, want) <= 1.0)
    assert np.array_equal(np.isnan(got), np.isnan(want))
    assert np.array_equal(np.signbit(got), np.signbit(want))
    assert (
        mathlib.atan2(-0.0, -1.0) == -math.pi
        and mathlib.atan2(math.inf, -math.inf) == 0.75 * math.pi
    )


def test_hypot_is_within_an_ulp_of_numpy_in_its_range() -> None:
    jit.ensure_compiled()
    n = 4000
    y, x = _pairs(np.random.default_rng(13), 150.0, n)
    got = np.array([mathlib.hypot(a, b) for a, b in zip(x, y, strict=True)])
    want = np.hypot(x, y)
    big = np.maximum(np.abs(x), np.abs(y))
    inside = (big >= mathlib.HYPOT_MIN) & (big <= mathlib.HYPOT_MAX)
    assert inside.sum() > n  # the random set, and the finite edges inside the range
    assert np.all(_ulps(got, want)[inside] <= 1.0)
    # an infinite side wins over a nan, as in C; otherwise a nan gives nan
    infinite = np.isinf(x) | np.isinf(y)
    assert np.all(got[infinite] == np.inf)
    assert np.array_equal(np.isnan(got), np.isnan(want))


def test_wrap_pi_is_numpys_wrap_within_its_range() -> None:
    # tracking.wrap_angle (pi - mod(pi - a, 2 pi)) without libm's fmod: the same bits for
    # |a| <= pi (the polar angle), within 2 ulp of 2 pi up to WRAP_MAX, nan beyond.
    from nonholo.tracking import wrap_angle

    jit.ensure_compiled()
    rng = np.random.default_rng(14)
    turns = np.arange(-40, 41) * math.pi
    a = np.concatenate(
        [
            rng.uniform(-4 * math.pi, 4 * math.pi, 4000),
            rng.uniform(-1.0, 1.0, 2000) * 10.0 ** rng.uniform(-20.0, 8.6, 2000),
            turns,
            np.nextafter(turns, np.inf),
            np.nextafter(turns, -np.inf),
            [0.0, -0.0, 5e-324, mathlib.WRAP_MAX, -mathlib.WRAP_MAX],
        ]
    )
    got = np.array([mathlib.wrap_pi(v) for v in a])
    want = wrap_angle(a)
    small = np.abs(a) <= math.pi
    assert np.array_equal(got[small], want[small])
    assert np.all(np.abs(got - want) <= 2 * np.spacing(2 * math.pi))
    assert np.all((got >= -math.pi) & (got <= math.pi))
    for v in (math.nan, math.inf, -math.inf, 1.01 * mathlib.WRAP_MAX, -1e300):
        assert math.isnan(mathlib.wrap_pi(v))


@pytest.mark.parametrize("loop", ["dynamic", "kinematic"])
def test_large_headings_match_numpy(loop: str) -> None:
    # One robot starts 2e6 rad round (past the two-part reduction's range, inside the
    # three-part one's). Its heading carries 2.3e-10 rad of rounding (an ulp), which numpy's
    # wrapped e3 passes on and the compiled identity does not: the two agree to a few of those.
    n = compose.CHUNK + 3
    q0 = np.array([-1.0, -1.0, 0.0]) + np.random.default_rng(9).normal(0.0, 0.3, (n, 3))
    q0[1, 2] += 2e6
    assert 1.6e6 < abs(q0[1, 2]) < mathlib.SINCOS_MAX
    if loop == "dynamic":
        plant = nh.Platform(PAPER.replace(com_offset=0.3))
        ctrl = _backstepping(plant)
    else:
        plant, ctrl = nh.KinematicPlatform(com_offset=0.3), VelocityGain()
    fast, slow = _both(plant, ctrl, q0=q0, t_final=0.2, dt=1e-3, output_every=10)
    _assert_same(fast, slow, atol=10 * np.spacing(2e6))


class _UserTorque(TorqueController):
    """A user's torque law with a numpy form only (constant torques)."""

    def output(self, t, q, V, z, ref):
        V = np.asarray(V, dtype=float)
        tau = np.broadcast_to((1.0, 0.5), V.shape).copy()
        return TorqueOutput(tau, V, np.zeros((*V.shape[:-1], 0)))


class _UserVelocity(KinematicController):
    """A user's velocity law with a numpy form only (a constant command)."""

    def command(self, t, q, ref, com_offset):
        return np.broadcast_to((1.0, 0.0), (*np.shape(q)[:-1], 2)).copy()

    def command_rate(self, t, q, V, ref, com_offset):
        V_c = self.command(t, q, ref, com_offset)
        return V_c, np.zeros_like(V_c)


@pytest.mark.parametrize(
    "case", ["constant torque", "constant velocity law", "subclassed law", "kinematic constant"]
)
def test_a_part_without_a_compiled_form_runs_numpy_and_says_so(case: str) -> None:
    plant = nh.Platform(PAPER)
    if case == "constant torque":
        ctrl = _UserTorque()
    elif case == "constant velocity law":
        ctrl = Backstepping(_UserVelocity(), model=plant)
    elif case == "subclassed law":

        class Tuned(VelocityGain):  # overrides the numpy form only: its compiled form is not it
            def command_rate(self, t, q, V, ref, com_offset):
                return super().command_rate(t, q, V, ref, com_offset)

        ctrl = Backstepping(Tuned(), model=plant)
    else:
        plant, ctrl = nh.KinematicPlatform(), _UserVelocity()
    with pytest.raises(ValueError, match=r"^fast = True: .*no compiled form"):
        nh.simulate(plant, ctrl, CIRCLE, (0.0, 0.0, 0.0), t_final=0.1, dt=1e-2, fast=True)
    res = nh.simulate(plant, ctrl, CIRCLE, (0.0, 0.0, 0.0), t_final=0.1, dt=1e-2)
    assert res.info["kernel"] == "numpy"
    assert "no compiled form" in res.info["kernel_reason"]


def test_a_subclass_that_changes_nothing_keeps_the_compiled_form() -> None:
    class Renamed(VelocityGain):
        pass

    plant = nh.Platform(PAPER)
    res = nh.simulate(
        plant, Backstepping(Renamed(), model=plant), CIRCLE, (0.0, 0.0, 0.0), t_final=0.1, dt=1e-2
    )
    assert res.info["kernel"] == "compiled"


def test_fast_true_with_adaptive_method_raises() -> None:
    plant = nh.Platform(PAPER)
    with pytest.raises(ValueError, match=r"^fast = True: .*'rk4' only"):
        nh.simulate(
            plant, _backstepping(plant), CIRCLE, (0.0, 0.0, 0.0), t_final=0.1, dt=1e-2,
            method="dop853", fast=True,
        )  # fmt: skip


def test_default_uses_the_compiled_core() -> None:
    plant = nh.Platform(PAPER)
    res = nh.simulate(plant, _backstepping(plant), CIRCLE, (0.0, 0.0, 0.0), t_final=0.1, dt=1e-2)
    assert res.info["kernel"] == "compiled"


def test_a_module_of_kernels_imported_after_the_first_compilation_compiles(tmp_path, monkeypatch):
    # Its kernels are marked while the module is still being imported: the one being marked
    # is not yet a global of it (this raised AttributeError when a manipulator scenario was
    # loaded after a platform run). Each becomes a dispatcher, and one calls the other.
    jit.ensure_compiled()
    (tmp_path / "late_kernels.py").write_text(
        "from nonholo.kernels.jit import kernel\n\n"
        "@kernel\ndef late_square(x):\n    return x * x\n\n"
        "@kernel(inline='never')\ndef late_sum(x, y):\n    return late_square(x) + y\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    import late_kernels

    assert hasattr(late_kernels.late_sum, "py_func")  # a numba dispatcher
    assert late_kernels.late_sum(3.0, 1.0) == 10.0


def test_a_run_again_reuses_its_loop_and_a_replaced_component_gets_its_own() -> None:
    # The compiled loop and the reference table are kept by the components' identity: the
    # same objects give the same numbers again; a gain or a reference changed with
    # dataclasses.replace (a new object) is packed anew and matches its numpy run.
    import dataclasses

    plant = nh.Platform(PAPER)
    ctrl = _backstepping(plant)
    kw = {"t_final": 0.5, "dt": 1e-3}
    first, _ = _both(plant, ctrl, **kw)
    again = nh.simulate(plant, ctrl, CIRCLE, (-1.0, -1.0, 0.0), **kw)
    np.testing.assert_array_equal(first.q, again.q)
    stiffer = dataclasses.replace(ctrl, k4=25.0)
    faster = dataclasses.replace(CIRCLE, v=3.0)
    fast, slow = _both(plant, stiffer, ref=faster, **kw)
    _assert_same(fast, slow)
    assert np.abs(fast.tau - first.tau).max() > 1e-3
