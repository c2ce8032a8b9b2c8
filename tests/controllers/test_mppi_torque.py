"""Torque-level MPPI: its rollout model against the platform's dynamics, the compiled cycle
against its numpy reference, the seeded replay, a closed loop on the dynamic platform within
the actuator's limits, and the scenario / compare entries with their messages."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import nonholo as nh
from nonholo.compare import CONTROLLERS
from nonholo.controllers import MPPI, MPPITorque
from nonholo.controllers import mppi_torque as MT
from nonholo.exceptions import ScenarioError
from nonholo.kernels import compose, jit
from nonholo.models import Actuator, DisturbedPlatform
from nonholo.references import Line
from nonholo.scenario import load_scenario

PARAMS = nh.PlatformParams(mass=10.0, inertia=5.0, wheel_radius=0.2, half_track=0.5, friction=0.05)


def _law(plan: dict[str, object] | None = None, **kw: object) -> MPPITorque:
    base = dict(samples=64, horizon=20, obstacles=[[1.2, 0.1, 0.25]], span=6.0, seed=3)
    planner = MPPI(Line(speed=0.4), **{**base, **(plan or {})})  # type: ignore[arg-type]
    return MPPITorque(planner, nh.Platform(PARAMS), **{"torque_limit": 1.0, **kw})  # type: ignore[arg-type]


@pytest.mark.parametrize("model", ["physical", "paper"])
def test_rollout_rate_is_the_platform_forward_dynamics(model: str) -> None:
    jit.ensure_compiled()
    rng = np.random.default_rng(5)
    params = PARAMS.replace(com_offset=0.2, coulomb=0.3, coulomb_width=0.1, friction=0.4)
    plant = nh.Platform(params, model)

    class _Rows:  # Platform.pack's rows, as the loop packs them for one robot
        n = 1

        def __init__(self) -> None:
            self.rows: list[float] = []

        def params(self, *values: float) -> int:
            self.rows += [float(v) for v in values]
            return 0

    b = _Rows()
    plant.pack(b)  # type: ignore[arg-type]
    cf = np.array(b.rows)
    for V, tau in zip(rng.uniform(-2, 2, (20, 2)), rng.uniform(-3, 3, (20, 2)), strict=True):
        got = MT.reduced_rate(V[0], V[1], tau[0], tau[1], MT.model_coefficients(cf))
        np.testing.assert_allclose(
            got, plant.forward_dynamics(None, V, tau), rtol=1e-13, atol=1e-13
        )


def test_compiled_cycle_equals_numpy_cycle_from_a_warm_start() -> None:
    jit.ensure_compiled()
    law = _law(speed_limit=8.0, effort_weight=0.05)
    prm = law.parameters(1)[0]
    b = type("B", (), {"n": 1, "rows": [], "params": lambda s, *v: s.rows.extend(v) or 0})()
    law.model.pack(b)
    cf = np.array(b.rows, dtype=float)
    q, V = np.array([0.1, -0.2, 0.3]), np.array([0.3, -0.2])
    u = np.column_stack([np.full(20, 0.4), np.linspace(-0.3, 0.6, 20)])
    cmd = np.array([0.5, 0.2])
    tab, obs = law.kinematic.reference_table, law.kinematic.obstacles
    model, act = MT._robot(law, 0, 1)
    u_np, cmd_np = MT.mppi_torque_cycle_numpy(q, V, 0.65, 13, u, cmd, tab, obs, prm, model, act)
    u_c, cmd_c = u.copy(), cmd.copy()
    MT.mppi_torque_cycle(q, V, 0.65, 13, u_c, cmd_c, tab, obs, prm, cf)
    np.testing.assert_allclose(u_c, u_np, rtol=0, atol=1e-12)
    np.testing.assert_allclose(cmd_c, cmd_np, rtol=0, atol=1e-12)
    assert not np.allclose(u_np, u)  # the cycle moved the sequence
    assert np.all(np.abs(cmd_np) <= 1.0)  # the applied torque is within the actuator's limit


def _run(law: MPPITorque, q0: object, fast: bool = True, t_final: float = 1.0) -> nh.SimResult:
    plant = DisturbedPlatform(PARAMS, disturbance=None, actuator=Actuator(torque_limit=1.0))
    return nh.simulate(
        plant, law, law.kinematic.reference, q0, V0=(0.0, 0.0), t_final=t_final, dt=0.01,
        control_period=0.01, fast=fast,
    )  # fmt: skip


@pytest.mark.slow
def test_a_seed_replays_bit_for_bit_on_any_thread_count(monkeypatch: pytest.MonkeyPatch) -> None:
    law = _law({"samples": 48, "horizon": 10})
    q0 = np.column_stack([np.linspace(-0.2, 0.2, 10), np.full(10, -0.1), np.zeros(10)])
    runs = []
    for threads in (1, 2, 2):  # forced: a machine with one core still runs two threads
        monkeypatch.setattr(compose, "_threads", lambda n=threads: n)
        monkeypatch.setattr(compose, "PARALLEL_MIN_WORK", 0)
        runs.append(_run(law, q0))
    assert runs[0].info["kernel"] == "compiled"
    assert runs[0].info["threads"] == 1 and runs[1].info["threads"] == 2
    np.testing.assert_array_equal(runs[0].q, runs[1].q)
    np.testing.assert_array_equal(runs[1].tau, runs[2].tau)
    alone = _run(law, q0[3])  # a robot's run does not depend on its place in a batch
    np.testing.assert_array_equal(alone.q, runs[0].q[3])
    other = _run(_law({"samples": 48, "horizon": 10, "seed": np.arange(10) + 8}), q0)
    assert not np.array_equal(other.tau[0], runs[0].tau[0])  # the seed matters
    slow = _run(law, q0[:3], fast=False)  # and the numpy form is the same law
    np.testing.assert_allclose(slow.q, runs[0].q[:3], rtol=0, atol=1e-9)


@pytest.mark.slow
def test_torque_mppi_tracks_a_line_past_an_obstacle_within_the_torque_limit() -> None:
    # nav2's horizon (56 x 0.05 s): at 1 N m the platform turns at 1 rad/s^2, and a 1.5 s
    # horizon sees the detour too late (it stops at the obstacle's margin: docs/mppi.md)
    law = _law({"samples": 256, "horizon": 56, "heading_weight": 1.0}, torque_std=(0.6, 0.6))
    res = _run(law, (0.0, 0.0, 0.0), t_final=8.0)
    assert res.info["kernel"] == "compiled"
    gap = np.hypot(res.q[:, 0] - 1.2, res.q[:, 1] - 0.1) - 0.25
    assert gap.min() > 0.1  # never inside the obstacle the line runs through (margin 0.15)
    assert np.max(np.abs(res.tau)) <= 1.0 + 1e-12  # commands within the envelope it knows
    err = np.hypot(res.q[-1, 0] - 3.2, res.q[-1, 1])
    assert err < 0.1, err  # back on the cart at the end


def test_bad_parts_and_parameters_are_refused_with_one_clear_message() -> None:
    plant = nh.Platform(PARAMS)
    with pytest.raises(ValueError, match=r"kinematic = VelocityGain: .*use kinematic = 'mppi'"):
        MPPITorque(nh.controllers.VelocityGain(), plant)
    with pytest.raises(ValueError, match=r"torque_std = \[1.0\]: must be two numbers > 0"):
        _law(torque_std=[1.0])
    with pytest.raises(ValueError, match=r"speed_weight = -1.0: must be >= 0"):
        _law(speed_weight=-1.0)
    with pytest.raises(ValueError, match=r"torque_limit = -1.0: must be > 0"):
        _law(torque_limit=-1.0)
    sticky = nh.Platform(PARAMS.replace(friction=3.0, wheel_radius=0.1))  # 2 f / rho^2 / m = 60/s
    with pytest.raises(ValueError, match=r"model_dt = 0.05: the Euler rollout .* diverges"):
        MPPITorque(MPPI(Line()), sticky)


SCENARIO = """
[platform]
wheel_radius = 0.2
friction = 0.05
[reference]
type = "line"
speed = 0.4
[controller]
kinematic = "{kinematic}"
torque = "mppi_torque"
samples = 32
horizon = 8
torque_std = [0.5, 0.7]
torque_limit = 1.0
[simulation]
t_final = 1.0
dt = 0.01
control_period = 0.01
"""


def test_scenario_builds_the_torque_mppi_and_refuses_it_without_an_mppi_planner(
    tmp_path: Path,
) -> None:
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO.format(kinematic="mppi"))
    sc = load_scenario(path)
    assert isinstance(sc.controller, MPPITorque)
    assert sc.controller.torque_std == (0.5, 0.7) and sc.controller.torque_limit == 1.0
    assert sc.controller.kinematic.samples == 32 and sc.controller.kinematic.span == 1.0
    path.write_text(SCENARIO.format(kinematic="velocity_gain").replace("samples = 32\n", "")
                    .replace("horizon = 8\n", ""))  # fmt: skip
    with pytest.raises(ScenarioError, match=r"s.toml: .*use kinematic = 'mppi'"):
        load_scenario(path)


def test_compare_builds_it_on_the_shipped_scenario_with_its_compare_table() -> None:
    sc = load_scenario(Path(__file__).parents[2] / "scenarios" / "mppi_torque_figure_eight.toml")
    plant, law = CONTROLLERS["mppi_torque"](sc)
    assert isinstance(law, MPPITorque) and plant is sc.plant
    assert law.kinematic is sc.controller.kinematic  # the scenario's planner (obstacles, seed)
    assert law.torque_limit == 1.0 == sc.plant.actuator.torque_limit
    assert law.model is sc.controller.model
