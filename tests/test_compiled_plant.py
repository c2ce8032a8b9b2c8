"""The plant's torque terms in the compiled core: whole loops, compiled vs numpy (1e-10).

A :class:`~nonholo.models.DisturbedPlatform` (a disturbance of any kind, an actuator, Coulomb
friction) runs compiled and reproduces simulate's numpy RK4 path; a torque term without a
compiled form sends the loop back to numpy, and says so.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import nonholo as nh
from nonholo.controllers import Backstepping, VelocityGain
from nonholo.models.actuator import Actuator
from nonholo.models.disturbance import DisturbedPlatform, RandomDisturbance, TorqueDisturbance
from nonholo.references import Circle
from nonholo.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
# Not bit-identical: the compiled forms take their own sine and cosine (within an ulp of
# libm's) and sum the random disturbance's sinusoids in order (numpy sums pairwise).
RTOL, ATOL = 1e-10, 1e-12
N = 5


def _both(run, **kw):
    fast, slow = run(fast=True, **kw), run(fast=False, **kw)
    assert fast.info["kernel"] == "compiled"
    assert slow.info["kernel"] == "numpy"
    return fast, slow


def _assert_same(fast, slow) -> None:
    np.testing.assert_array_equal(fast.t, slow.t)
    for name in ("q", "V", "V_c", "tau", "z", "tau_applied"):
        a, b = getattr(fast, name), getattr(slow, name)
        if b is None:
            assert a is None
            continue
        assert a.shape == b.shape, name
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=ATOL, err_msg=name)


# ---------------------------------------------------------------------- shipped scenarios
@pytest.mark.slow
def test_robust_circle_scenario_runs_compiled() -> None:
    # random disturbance, torque saturation, Coulomb friction the nominal model lacks
    sc = load_scenario(ROOT / "scenarios" / "robust_circle.toml")
    assert isinstance(sc.plant, DisturbedPlatform) and sc.plant.actuator is not None
    fast, slow = _both(sc.run, t_final=1.0, dt=1e-3)
    _assert_same(fast, slow)
    assert np.max(np.abs(fast.tau)) > 2.5  # the start-up transient saturates the motors


@pytest.mark.slow
def test_circle_nonideal_scenario_without_sensing_runs_compiled() -> None:
    # the shipped scenario's sensor and delay make the controller sampled (numpy only); without
    # them its plant (random disturbance, DC-motor envelope, Coulomb) and its held controller
    # (control_period = 0.01) run compiled
    sc = load_scenario(ROOT / "scenarios" / "circle_nonideal.toml")
    assert sc.sim["control_period"] == pytest.approx(0.01)
    assert np.isfinite(sc.plant.actuator.speed_limit)
    fast, slow = _both(sc.run, sensor=None, delay=0.0, t_final=1.0, dt=1e-3)
    _assert_same(fast, slow)
    assert np.max(np.abs(fast.tau - fast.tau_applied)) > 0.5  # the envelope cuts in


# ---------------------------------------------------------------------- batches
def _batch_plant(disturbance) -> DisturbedPlatform:
    rng = np.random.default_rng(3)
    params = nh.PlatformParams(
        mass=rng.uniform(8, 12, N),
        inertia=rng.uniform(4, 6, N),
        com_offset=rng.uniform(0.0, 0.3, N),
        wheel_radius=0.2,
        half_track=0.5,
        friction=rng.uniform(0.0, 0.1, N),
        coulomb=rng.uniform(0.1, 0.4, N),
        coulomb_width=0.05,
    )
    actuator = Actuator(torque_limit=rng.uniform(2.0, 4.0, N), speed_limit=rng.uniform(8, 15, N))
    return DisturbedPlatform(params, disturbance=disturbance, actuator=actuator)


DISTURBANCES = {
    "random": RandomDisturbance(bound=(0.8, 0.4), bandwidth=2.0, n_components=8, seed=np.arange(N)),
    # one realisation for every robot: tabulated once on the half-step grid (Builder.time_function)
    "random_shared": RandomDisturbance(bound=(0.8, 0.4), bandwidth=2.0, n_components=8, seed=4),
    "sinusoid": TorqueDisturbance(
        "sinusoid", (0.5, -0.3), frequency=np.linspace(0.5, 2.0, N), phase=np.linspace(0, 3, N)
    ),
    "none": None,
}


@pytest.mark.slow
@pytest.mark.parametrize("kind", list(DISTURBANCES))
def test_batch_with_per_robot_plant_terms_matches_numpy(kind: str) -> None:
    plant = _batch_plant(DISTURBANCES[kind])
    model = nh.Platform(nh.PlatformParams(mass=10.0, inertia=5.0, wheel_radius=0.2))
    ctrl = Backstepping(VelocityGain(2.0, 2.0), model=model, k4=10.0)
    q0 = np.column_stack([np.linspace(-0.6, -0.2, N), np.full(N, -0.5), np.zeros(N)])

    def run(**kw):
        return nh.simulate(plant, ctrl, Circle(v=1.0, omega=0.5), q0, t_final=1.0, dt=1e-3, **kw)

    fast, slow = _both(run)
    _assert_same(fast, slow)


@pytest.mark.parametrize(
    ("disturbance", "n", "tabulated"),
    [
        (RandomDisturbance(n_components=4, seed=3), 1, True),  # one robot: half the evaluations
        (RandomDisturbance(n_components=4, seed=3), 8, True),  # shared by the batch
        (RandomDisturbance(n_components=4, seed=np.arange(8) % 2), 8, True),  # 2 sets, 8 robots
        (RandomDisturbance(n_components=4, seed=np.arange(8)), 8, False),  # one set a robot
        (TorqueDisturbance("sinusoid", (1.0, 0.5), frequency=np.linspace(1, 2, 8)), 8, False),
    ],
)
def test_a_time_only_term_is_tabulated_when_robots_share_it(disturbance, n, tabulated) -> None:
    from nonholo.kernels import compose
    from nonholo.kernels.builder import Builder

    plant = DisturbedPlatform(nh.PlatformParams(), disturbance=disturbance)
    b = Builder(n, 0, half_steps=11)
    emit = plant.compile_applied_torque(b)
    b.take()
    emit("t", 0, 5, 7)
    lines = b.take()
    assert len(b.time_terms) == int(tabulated)
    # tabulated: the loop only adds the loaded rows; otherwise it evaluates d(t) itself
    in_loop = {f.__name__ for f in b.functions} & {"_random_torque", "_sinusoid_torque"}
    assert bool(in_loop) != tabulated
    assert len(lines) == 3 - int(tabulated)  # copy2, [d(t),] _add2
    if tabulated:  # the table holds d at the loop's stage times, robot by robot
        dt, n_steps = 0.05, 5
        table, index = compose.time_table(tuple(b.time_terms), dt, n_steps)
        t = compose.half_step_grid(dt, n_steps)
        np.testing.assert_allclose(t, np.arange(11) * dt / 2, rtol=1e-15)
        d = disturbance(t[:, None]) if disturbance.batch_size else disturbance(t)[:, None]
        got = table[: t.size, index]  # (T, robots, 2)
        np.testing.assert_allclose(got, np.broadcast_to(d, got.shape), rtol=1e-13, atol=1e-15)


# ---------------------------------------------------------------------- fallback
class _OwnDisturbance(TorqueDisturbance):
    """A user's disturbance: its own numpy form, no compiled one."""

    def __call__(self, t):
        return 2.0 * super().__call__(t)


class _OwnActuator(Actuator):
    """A user's actuator: its own bounds, no compiled form."""

    def torque_bounds(self, phi_dot):
        lo, hi = super().torque_bounds(phi_dot)
        return 0.5 * lo, 0.5 * hi


@pytest.mark.parametrize(
    ("disturbance", "actuator"),
    [(_OwnDisturbance("constant", (1.0, 1.0)), None), (None, _OwnActuator(torque_limit=2.0))],
    ids=["disturbance", "actuator"],
)
def test_a_torque_term_without_a_compiled_form_runs_numpy(disturbance, actuator) -> None:
    plant = DisturbedPlatform(nh.PlatformParams(), disturbance=disturbance, actuator=actuator)
    ctrl = Backstepping(VelocityGain(), model=nh.Platform(nh.PlatformParams()))
    kw = {"q0": (-1.0, -1.0, 0.0), "t_final": 0.05, "dt": 1e-2}
    res = nh.simulate(plant, ctrl, Circle(), **kw)
    assert res.info["kernel"] == "numpy"
    assert "no compiled form" in res.info["kernel_reason"]
    with pytest.raises(ValueError, match="fast = True: plant DisturbedPlatform: a torque term"):
        nh.simulate(plant, ctrl, Circle(), fast=True, **kw)


# ---------------------------------------------------------------------- kept time tables
@pytest.mark.slow
def test_a_time_table_is_kept_by_its_terms_values_not_by_the_loop() -> None:
    """A new law object on the same plant reuses the disturbance's table (as each generation of
    ``nonholo tune`` does); a changed seed or dt samples a table of its own."""
    import dataclasses

    from nonholo.kernels import compose
    from nonholo.simulate import _COMPOSED

    plant = _batch_plant(DISTURBANCES["random_shared"])
    model = nh.Platform(nh.PlatformParams(mass=10.0, inertia=5.0, wheel_radius=0.2))
    q0 = np.column_stack([np.linspace(-0.6, -0.2, N), np.full(N, -0.5), np.zeros(N)])

    def law():
        return Backstepping(VelocityGain(2.0, 2.0), model=model, k4=10.0)

    def run(plant, ctrl, dt=1e-3):
        res = nh.simulate(plant, ctrl, Circle(v=1.0, omega=0.5), q0, t_final=1.0, dt=dt, fast=True)
        assert res.info["kernel"] == "compiled"
        return res

    def same(a, b) -> bool:
        return all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("q", "V", "tau"))

    kept = compose._TIME_TABLES
    kept.clear()
    first = run(plant, law())
    (table,) = kept.tables.values()
    again = run(plant, law())  # a new law object: a loop composed and packed anew
    loops = [v for objs, v in _COMPOSED.entries.values() if objs[0] is plant]
    assert len(loops) == 2 and loops[0] is not loops[1]
    assert all(loop.tables[(1e-3, 1000)][0] is table for loop in loops)  # one array, shared
    assert len(kept.tables) == 1 and same(first, again)
    kept.clear()  # sampled afresh: the same bits
    assert same(run(plant, law()), first) and len(kept.tables) == 1
    # keyed by content: an equal plant object reuses it; a new seed or dt does not
    run(dataclasses.replace(plant), law())
    assert len(kept.tables) == 1
    dist = dataclasses.replace(plant.disturbance, seed=5)
    reseeded = run(dataclasses.replace(plant, disturbance=dist), law())
    assert len(kept.tables) == 2 and not same(reseeded, first)
    run(plant, law(), dt=2e-3)
    assert len(kept.tables) == 3
    # each kept table holds its own term's values on its own grid: none is stale
    for d, dt, n_steps in ((plant.disturbance, 1e-3, 1000), (dist, 1e-3, 1000),
                           (plant.disturbance, 2e-3, 500)):  # fmt: skip
        t = compose.half_step_grid(dt, n_steps)
        matches = [
            key
            for key, tab in kept.tables.items()
            if key[3:5] == (dt, n_steps)
            and np.allclose(tab[: t.size, 0], d(t), rtol=1e-13, atol=1e-15)
        ]
        assert len(matches) == 1
