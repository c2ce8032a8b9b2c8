"""README.md's code must run as printed: the physics-engine validation example."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def readme_block(heading: str) -> str:
    """The first fenced ``python`` block under the Markdown ``heading`` (before the next
    heading of its level or higher; ``#`` lines inside fences are code, not headings).

    Raises
    ------
    LookupError
        If the heading or a python block under it is missing.
    """
    lines = README.read_text(encoding="utf-8").splitlines()
    fence, level, block = None, None, None
    for line in lines:
        if fence is None and line.startswith("```"):
            fence = line[3:].strip()
            if level is not None and fence == "python" and block is None:
                block = []
            continue
        if fence is not None and line.startswith("```"):
            if block is not None and fence == "python":
                return "\n".join(block) + "\n"
            fence = None
            continue
        if fence is not None:
            if block is not None:
                block.append(line)
            continue
        match = re.match(r"(#+) (.*?)\s*$", line)
        if match is None:
            continue
        if level is not None and len(match.group(1)) <= level:
            break
        if match.group(2) == heading:
            level = len(match.group(1))
    if level is None:
        raise LookupError(f"README.md has no heading {heading!r}")
    raise LookupError(f"README.md's {heading!r} section has no python block")


def test_the_block_is_found_under_its_own_heading():
    code = readme_block("Physics-engine validation")
    assert "MujocoPlatform" in code and "traction_estimate" in code
    with pytest.raises(LookupError, match="no heading"):
        readme_block("No such heading")


@pytest.mark.slow
def test_physics_engine_validation_example_runs_and_agrees(capsys):
    """Self-contained (a fresh namespace), no divergence, and what its comments say holds."""
    pytest.importorskip("mujoco")
    namespace: dict = {"__name__": "readme"}
    exec(compile(readme_block("Physics-engine validation"), "README.md", "exec"), namespace)
    grip, res, model_run = namespace["grip"], namespace["res"], namespace["model_run"]
    out = capsys.readouterr().out
    # the estimate: 900 N m / 2 m = 450 N against the engine's wheel load at mu = 1
    assert grip.slips and round(grip.peak_force) == 450 and grip.peak_time == 0.0
    assert 40.0 < grip.limit <= 10.0 * 9.81 / 2  # a wheel carries at most half the weight
    assert "450 N" in out and "mu N = 46.3 N" in out and "will slip" in out
    assert namespace["engine"].friction == grip.grip_friction == 15.0
    # with that floor the engine rolls and stays on the model's run
    assert res.t[-1] == pytest.approx(5.0)
    diff = float(out.strip().splitlines()[-1])
    assert diff == pytest.approx(np.abs(res.q[:, :2] - model_run.q[:, :2]).max())
    assert diff < 3e-3
    assert np.max(np.abs(res.slip_longitudinal)) < 1e-3
    assert np.min(res.normal_force) > 40.0  # no wheel lifted
