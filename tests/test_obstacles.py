"""Circular obstacles: the ``[[obstacle]]`` tables, the min_clearance metric, plots, animation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nonholo.analysis.metrics import min_clearance
from nonholo.compare import comparison_markdown
from nonholo.exceptions import ScenarioError
from nonholo.scenario import parse_scenario
from nonholo.viz.animate import load_animation_data
from nonholo.viz.plots import plot_path

BASE = {
    "reference": {"type": "line", "speed": 0.5},
    "controller": {"torque": "none"},
    "initial": {"q": [0.0, 0.0, 0.0]},
    "simulation": {"t_final": 2.0, "dt": 0.01, "control_period": 0.01},
}


def _scenario(obstacles: object, **extra: object) -> object:
    return parse_scenario({**BASE, "obstacle": obstacles, **extra}, "s.toml")


def test_min_clearance_is_the_distance_to_the_nearest_edge() -> None:
    q = np.zeros((3, 3))
    q[:, 0] = [0.0, 1.0, 2.0]
    obs = np.array([[1.0, 0.5, 0.2], [5.0, 0.0, 1.0]])
    assert min_clearance(q, obs) == pytest.approx(0.3, abs=1e-15)  # (1, 0) to the first circle
    inside = min_clearance(q, np.array([[2.0, 0.0, 0.5]]))
    assert inside == pytest.approx(-0.5)  # negative: the point was inside
    batch = min_clearance(np.stack([q, q + np.array([0.0, 1.0, 0.0])]), obs)
    np.testing.assert_allclose(batch, [0.3, 0.3], atol=1e-15)  # (1, 1) is 0.5 above the centre


def test_a_run_with_obstacles_reports_min_clearance_and_draws_them(tmp_path: Path) -> None:
    sc = _scenario([{"center": [0.6, 0.3], "radius": 0.1}])
    np.testing.assert_array_equal(sc.obstacles, [[0.6, 0.3, 0.1]])
    res = sc.run(fast=False)
    # the velocity-gain law runs along y = 0, under the obstacle: 0.3 - 0.1 from its edge
    assert res.metrics["min_clearance"] == pytest.approx(0.2, abs=1e-12)
    assert "obstacles" in res.arrays()
    fig = plot_path(res)
    assert any(p.get_label() == "obstacle" for p in fig.axes[0].patches)
    np.testing.assert_array_equal(load_animation_data(res).obstacles, [[0.6, 0.3, 0.1]])
    saved = res.save(tmp_path)  # and a saved run keeps them for `nonholo animate`
    np.testing.assert_array_equal(load_animation_data(saved["npz"]).obstacles, [[0.6, 0.3, 0.1]])
    table = comparison_markdown({"a": {"rms_position_error": 0.0, "min_clearance": 0.2}})
    assert "min obstacle clearance (m)" in table.splitlines()[0]


def test_a_run_without_obstacles_has_no_clearance_column() -> None:
    res = parse_scenario(BASE).run(fast=False)
    assert "min_clearance" not in res.metrics and "obstacles" not in res.arrays()
    assert "clearance" not in comparison_markdown({"a": {"rms_position_error": 0.0}})


@pytest.mark.parametrize(
    ("obstacles", "message"),
    [
        ({"center": [0, 0], "radius": 1}, r"obstacle must be an array of tables \(\[\[obstacle\]\]"),
        ([{"radius": 1.0}], r"\[obstacle 1\] center is required"),
        ([{"center": [0, 0]}], r"\[obstacle 1\] radius is required"),
        ([{"center": [0, 0], "radius": 0.5}, {"center": [1, 2], "radius": -0.5}],
         r"\[obstacle 2\] radius = -0.5: must be > 0 \(m\)"),
        ([{"center": [0, 0, 1], "radius": 0.5}], r"\[obstacle 1\] center = \[0, 0, 1\]: must be a list of 2"),
        ([{"center": [0, 0], "radius": 0.5, "height": 2}], r"\[obstacle 1\] unknown key 'height'"),
    ],
)  # fmt: skip
def test_bad_obstacle_tables_are_refused_with_one_clear_message(
    obstacles: object, message: str
) -> None:
    with pytest.raises(ScenarioError, match=r"^s\.toml: " + message):
        _scenario(obstacles)


def test_the_mppi_law_gets_the_scenario_obstacles_and_its_span() -> None:
    sc = _scenario(
        [{"center": [0.6, 0.3], "radius": 0.1}],
        controller={"torque": "none", "kinematic": "mppi", "samples": 64, "horizon": 10},
    )
    law = sc.controller
    np.testing.assert_array_equal(law.obstacles, [[0.6, 0.3, 0.1]])
    assert law.span == 2.0 and law.samples == 64 and law.horizon == 10
    with pytest.raises(
        ScenarioError, match=r"\[controller\] samples = 6.5: must be a whole number"
    ):
        _scenario([], controller={"torque": "none", "kinematic": "mppi", "samples": 6.5})


def test_an_mppi_scenario_needs_a_control_period() -> None:
    data = {**BASE, "controller": {"torque": "none", "kinematic": "mppi"}}
    data["simulation"] = {"t_final": 2.0, "dt": 0.01}
    with pytest.raises(ScenarioError, match=r"\[simulation\] control_period is required with"):
        parse_scenario(data, "s.toml")


def test_compare_builds_mppi_with_the_scenario_obstacles() -> None:
    from nonholo.compare import CONTROLLERS

    sc = _scenario(
        [{"center": [0.6, 0.3], "radius": 0.1}], compare={"mppi": {"samples": 32, "horizon": 8}}
    )
    _, law = CONTROLLERS["mppi"](sc)
    np.testing.assert_array_equal(law.obstacles, [[0.6, 0.3, 0.1]])
    assert (law.samples, law.horizon, law.span) == (32, 8, 2.0)
    assert law.reference is sc.reference
