"""The compiled core runs the torque laws with a controller state (adaptive, neural) as numpy.

Whole loops, compiled vs numpy, on plain Platform plants with parameter mismatch and Coulomb
friction, a few robots with per-robot parameters: q, V, V_c, tau and the controller state z
agree to 1e-10 (the compiled forms take their own sine and cosine and sum in their own order,
so not bit for bit).
"""

from __future__ import annotations

import numpy as np
import pytest

import nonholo as nh
from nonholo.controllers import AdaptiveBackstepping, NeuralCompensator, VelocityGain
from nonholo.kernels.builder import NotCompilable
from nonholo.references import Circle, FigureEight

RTOL, ATOL = 1e-10, 1e-12
GEOMETRY = {"wheel_radius": 0.5, "half_track": 0.5, "coulomb_width": 0.1}
LAW = VelocityGain(k1=2.0, k2=2.0)


def _both(plant, ctrl, ref, q0, V0=None, **kw):
    fast = nh.simulate(plant, ctrl, ref, q0, V0, fast=True, **kw)
    slow = nh.simulate(plant, ctrl, ref, q0, V0, fast=False, **kw)
    assert fast.info["kernel"] == "compiled"
    assert slow.info["kernel"] == "numpy"
    return fast, slow


def _no_compiled_form(self, *args, **kwargs):
    raise NotCompilable("the test pins the reference to its numpy samples")


def _assert_same(fast, slow) -> None:
    np.testing.assert_array_equal(fast.t, slow.t)
    for name in ("q", "V", "V_c", "tau", "z"):
        a, b = getattr(fast, name), getattr(slow, name)
        assert a.shape == b.shape, name
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=ATOL, err_msg=name)


def _plant(model: str = "physical") -> nh.Platform:
    """Three robots: different masses, inertias, offsets and frictions, Coulomb included."""
    true = nh.PlatformParams(
        mass=np.array([13.0, 7.0, 11.0]),
        inertia=np.array([3.5, 6.5, 5.5]),
        com_offset=np.array([0.2, 0.1, 0.3]),
        friction=np.array([0.5, 0.2, 0.8]),
        coulomb=np.array([0.3, 0.6, 0.1]),
        **GEOMETRY,
    )
    return nh.Platform(true, model=model)


def _q0(ref, d) -> np.ndarray:
    q_r = np.array([ref.sample(0.0, float(di)).q_r for di in np.broadcast_to(d, (3,))])
    return q_r + np.array([[0.3, -0.3, 0.2], [-0.2, 0.1, -0.1], [0.0, 0.2, 0.3]])


# ---------------------------------------------------------------------- adaptive
@pytest.mark.slow
@pytest.mark.parametrize("model", ["physical", "paper"])
def test_adaptive_loop_with_mismatch_matches_numpy(model: str, monkeypatch) -> None:
    # This loop amplifies rounding ~1e7-fold in 1 s (the estimates ride the faces of their box),
    # so both paths take the reference's numpy samples: the law under test is the adaptive one;
    # the figure eight's compiled sampler (its own sine, within 1e-16 of libm) is held to its
    # numpy form by tests/test_compiled_forms.py.
    monkeypatch.setattr(FigureEight, "compile_sample", _no_compiled_form)
    plant = _plant(model)
    guess = nh.Platform(
        nh.PlatformParams(mass=10.0, inertia=5.0, com_offset=plant.com_offset, **GEOMETRY),
        model=model,
    )
    # the identification gains of tests/controllers/test_adaptive.py, started on the
    # reference's velocity (from rest, these gains throw the estimates onto the faces of the
    # estimate box within 0.1 s, where the discrete flow chatters and amplifies rounding)
    ctrl = AdaptiveBackstepping(
        LAW, guess, k4=np.array([5.0, 6.0, 8.0]), adaptation_gains=(200.0, 80.0, 8.0, 1000.0)
    )
    ref = FigureEight(period=6.0)
    q0, V0 = _q0(ref, plant.com_offset), ref.sample(0.0).V_r
    fast, slow = _both(plant, ctrl, ref, q0, V0, t_final=1.0, dt=1e-3)
    _assert_same(fast, slow)
    assert np.abs(fast.z[:, -1] - fast.z[:, 0]).min() > 1e-3  # every estimate adapted


@pytest.mark.slow
def test_adaptive_loop_in_the_projection_layer_matches_numpy() -> None:
    # the violent start of tests/controllers/test_adaptive.py (the circle from rest) drives
    # the estimates beyond the declared bounds: the projection's branches run in both paths
    n = 4
    rng = np.random.default_rng(3)
    true = nh.PlatformParams(
        mass=rng.uniform(6, 14, n),
        inertia=rng.uniform(3, 7, n),
        coulomb=rng.uniform(0.0, 0.5, n),
        coulomb_width=0.1,
    )
    q0 = np.column_stack([rng.uniform(-2, 0, n), rng.uniform(-2, 0, n), rng.uniform(-1, 1, n)])
    ctrl = AdaptiveBackstepping(
        LAW,
        nh.Platform(nh.PlatformParams(coulomb_width=0.1)),
        k4=10.0,
        adaptation_gains=(5.0, 5.0, 5.0, 5.0),
        mass_bounds=(5.0, 15.0),
        inertia_bounds=(2.5, 7.5),
        friction_bounds=(0.0, 0.5),
        coulomb_bounds=(0.0, 0.5),
    )
    fast, slow = _both(nh.Platform(true), ctrl, Circle(2.5, 1.0), q0, t_final=1.0, dt=1e-3)
    _assert_same(fast, slow)
    b = ctrl.bounds
    assert ((fast.z < b[:, 0]) | (fast.z > b[:, 1])).any()  # the projection did act


def test_adaptive_loop_with_a_held_controller_matches_numpy() -> None:
    plant = _plant()
    ctrl = AdaptiveBackstepping(
        LAW, nh.Platform(nh.PlatformParams(com_offset=plant.com_offset, **GEOMETRY)), k4=5.0,
        adaptation_gains=(50.0, 20.0, 2.0, 20.0),
    )  # fmt: skip
    ref = FigureEight(period=6.0)
    q0 = _q0(ref, plant.com_offset)
    fast, slow = _both(plant, ctrl, ref, q0, t_final=1.0, dt=1e-3, control_period=5e-3)
    _assert_same(fast, slow)


# ---------------------------------------------------------------------- neural
@pytest.mark.slow
@pytest.mark.parametrize(("n_grid", "coulomb"), [(3, 0.0), (2, 0.2), (5, 0.0)])
def test_neural_loop_with_mismatch_matches_numpy(n_grid: int, coulomb: float) -> None:
    # the nominal model lacks (or misjudges) the plant's friction; kz > 0 runs the
    # robustifying term; the second case's nominal model has Coulomb friction of its own;
    # n_grid = 5 is above UNROLL_GRID: the compiled form that loops over the basis
    plant = _plant()
    nominal = nh.Platform(
        nh.PlatformParams(
            mass=10.0, inertia=5.0, com_offset=plant.com_offset, coulomb=coulomb, **GEOMETRY
        )
    )
    ctrl = NeuralCompensator(
        LAW,
        nominal,
        k4=np.array([5.0, 8.0, 12.0]),
        learning_rate=200.0,
        kappa=0.05,
        kz=0.01,
        n_grid=n_grid,
    )
    ref = FigureEight(period=10.0)
    fast, slow = _both(plant, ctrl, ref, _q0(ref, plant.com_offset), t_final=1.0, dt=1e-3)
    _assert_same(fast, slow)
    assert np.abs(fast.z[:, -1]).max() > 0.1  # the network learned


# ---------------------------------------------------------------------- fallbacks
def test_a_subclass_that_changes_the_projection_runs_numpy() -> None:
    class Unprojected(AdaptiveBackstepping):
        def project(self, theta_hat, rate):
            return rate

    plant = nh.Platform(nh.PlatformParams())
    ctrl = Unprojected(LAW, plant)
    with pytest.raises(ValueError, match=r"^fast = True: .*no compiled form"):
        nh.simulate(plant, ctrl, Circle(), (0.0, 0.0, 0.0), t_final=0.1, dt=1e-2, fast=True)
    res = nh.simulate(plant, ctrl, Circle(), (0.0, 0.0, 0.0), t_final=0.1, dt=1e-2)
    assert res.info["kernel"] == "numpy"
