"""The test suite's own rule for optional dependencies: a skip with its reason on a developer's
machine, a failure in CI, and in CI a session that stops when the test extra is incomplete."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

import testdeps

ROOT = Path(__file__).parents[1]
ABSENT = "nonholo_no_such_module"


def test_a_missing_module_skips_locally_with_its_reason(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(testdeps, "IN_CI", False)
    with pytest.raises(pytest.skip.Exception, match=rf"{ABSENT} cannot be imported .*\.\[test\]"):
        testdeps.require(ABSENT)


def test_a_missing_module_fails_in_ci(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(testdeps, "IN_CI", True)
    with pytest.raises(pytest.fail.Exception, match=rf"CI needs every test dependency: {ABSENT}"):
        testdeps.require(ABSENT)


def test_a_present_module_is_returned() -> None:
    assert testdeps.require("tomllib").loads("a = 1") == {"a": 1}


def test_the_extra_is_read_from_pyproject() -> None:
    names = testdeps.extra_distributions(ROOT / "pyproject.toml")
    assert {"pytest", "pytest-xdist", "sympy", "control", "dask", "pin"} <= set(names)


def test_ci_stops_the_session_when_the_extra_is_incomplete(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "pyproject.toml").write_text(
        '[project]\nname = "x"\n[project.optional-dependencies]\n'
        'test = ["pytest>=8", "nonholo-no-such-distribution>=1"]\n'
    )
    session = SimpleNamespace(config=SimpleNamespace(rootpath=tmp_path))
    monkeypatch.setattr(testdeps, "IN_CI", False)
    testdeps.check_session(session)  # locally: nothing checked
    monkeypatch.setattr(testdeps, "IN_CI", True)
    with pytest.raises(pytest.UsageError, match=r"missing nonholo-no-such-distribution \("):
        testdeps.check_session(session)
    assert testdeps.missing_test_extra(tmp_path / "pyproject.toml") == [
        "nonholo-no-such-distribution"
    ]
