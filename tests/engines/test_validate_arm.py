"""The robust laws drive the MuJoCo manipulator with a payload they do not know.

Facts checked: the engine's plant of a robust study (scaled links, the payload a body at the
tool) is the study's true plant (the same whole-body mass matrix); on a short gentle run every
law (computed torque, robust damping, sliding mode, adaptive) gives the same end-effector
motion on both plants where the wheels grip, to a small fraction of what the payload itself
changes; ``nonholo validate`` on the study writes its report, one entry per law.

Tolerance: the engine differs from the analytic model by the wheels' spin inertia (a 1e-3
fraction of ``m rho^2`` each, about 2e-3 of the translational inertia) and the soft contacts'
creep (1e-5 m/s here), both orders of magnitude below the unknown 3 kg payload on a 5.6 kg
arm. So the engine must reproduce the payload's effect on the end effector (the analytic run
with the payload minus the one without) to 5 %: a missing, misplaced or mis-weighed payload
body breaks that by its whole size. (Measured: 0.2 to 0.9 %.)
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from testdeps import require

mujoco = require("mujoco")

import nonholo as nh  # noqa: E402
from nonholo.cli import main  # noqa: E402
from nonholo.scenario import load_scenario  # noqa: E402
from nonholo.validate import engine_study_plant, validate_study  # noqa: E402

GENTLE = Path(__file__).parents[2] / "docs" / "validation" / "mm_robust_gentle.toml"
LAWS = ["computed_torque", "robust_damping", "sliding_mode", "adaptive"]


def _study(t_final: float):
    sc = load_scenario(GENTLE)
    sc.sim["t_final"] = t_final
    return dataclasses.replace(sc, laws={name: sc.laws[name] for name in LAWS})


def test_the_engine_plant_is_the_study_plant(rng) -> None:
    study = _study(0.5)
    bodies = engine_study_plant(study)
    assert bodies.payload.mass == 3.0  # a body of its own: the controllers' model has none
    assert all(law.model.payload is None for law in study.laws.values())
    for _ in range(3):
        q = np.concatenate([rng.uniform(-1, 1, 3), rng.uniform(-np.pi, np.pi, 2)])
        np.testing.assert_allclose(
            bodies.reduced_mass_matrix(q), study.plant.reduced_mass_matrix(q), atol=1e-12
        )


@pytest.mark.slow
def test_robust_laws_agree_on_both_plants_where_the_wheels_grip() -> None:
    study = _study(0.5)
    report = validate_study(study)
    sc = study
    for name in LAWS:
        c = report["controllers"][name]
        assert c["engine_diagnostics"]["grip"], c["engine_diagnostics"]["slip"]
        analytic = report["results"][name]["analytic"]
        nominal = nh.simulate(  # the law's own model: the plant without the payload
            sc.laws[name].model, sc.laws[name], sc.reference, sc.q0, sc.V0, fast=False,
            t_final=0.5, dt=sc.sim["dt"], control_period=sc.sim["dt"],
        )  # fmt: skip
        payload_effect = np.linalg.norm(analytic.ee - nominal.ee, axis=-1).max()
        assert payload_effect > 0.01  # the payload matters to every law (m)
        assert c["differences"]["ee"]["max"] < 0.05 * payload_effect, name


@pytest.mark.slow
def test_cli_validate_on_a_study_writes_one_entry_per_law(tmp_path, capsys) -> None:
    path = tmp_path / "gentle.toml"
    path.write_text(GENTLE.read_text().replace("t_final = 4.0", "t_final = 0.1"))
    out = tmp_path / "val"
    assert main(["validate", str(path), "--out", str(out), "--friction", "3.0"]) == 0
    report = json.loads((out / "validation.json").read_text())
    assert set(report["controllers"]) == set(load_scenario(path).laws)
    for c in report["controllers"].values():
        assert c["traction"]["friction_source"] == "given" and c["traction"]["friction"] == 3.0
        assert c["differences"]["ee"]["max"] >= 0
    assert (out / "validation_differences.png").stat().st_size > 0
    lines = [line for line in capsys.readouterr().out.splitlines() if "vs analytic" in line]
    assert len(lines) == len(report["controllers"])


def test_uncertainty_the_engine_has_no_body_for_is_refused(tmp_path) -> None:
    path = tmp_path / "rough.toml"
    text = GENTLE.read_text().replace("payload_mass = 3.0", "payload_mass = 3.0\ncoulomb = 0.5")
    path.write_text(text)
    with pytest.raises(ValueError, match=r"\[uncertainty\] coulomb = 0.5: the engine validation"):
        validate_study(load_scenario(path))


def test_joint_friction_the_engine_has_not_is_refused(tmp_path) -> None:
    # The MJCF's joints have no damping: a plant with joint friction would be compared with an
    # engine without it, and the difference reported as the engine's error.
    path = tmp_path / "sticky.toml"
    path.write_text(GENTLE.read_text().replace("[arm]\n", "[arm]\njoint_friction = 0.2\n", 1))
    rule = r"\[arm\] joint_friction = \[0.2, 0.2\]: the engine.s joints have no friction"
    with pytest.raises(ValueError, match=rule):
        validate_study(load_scenario(path))
