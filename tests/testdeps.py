"""Optional test dependencies: skipped with their reason on a developer's machine, a failure in CI.

``require("control")`` stands where ``pytest.importorskip("control")`` stood. Every module it is
asked for belongs to the ``test`` extra, so a machine set up as the README says has it; where it
is missing (or installed but broken: its import fails) a developer sees the skip and its reason,
while CI (the environment variable ``CI`` set to ``true``, as the CI runner sets it) fails the
test, so a broken install cannot silently drop whole test files.
"""

from __future__ import annotations

import importlib
import os
import re
import tomllib
from importlib import metadata
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

__all__ = ["IN_CI", "check_session", "extra_distributions", "missing_test_extra", "require"]

#: Whether the tests run in CI (``CI`` is ``true``, ``1`` or ``yes``).
IN_CI = os.environ.get("CI", "").strip().lower() in {"1", "true", "yes"}


def require(module: str, extra: str = "test") -> ModuleType:
    """Import ``module`` for a test or a test file, or skip (locally) / fail (in CI).

    Parameters
    ----------
    module : str
        The import name (``"control"``, ``"mujoco"``).
    extra : str
        The extra of ``pyproject.toml`` that installs it (named in the reason).

    Returns
    -------
    module
        The imported module.
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        reason = (
            f"{module} cannot be imported ({type(exc).__name__}: {exc}); it comes with "
            f"pip install '.[{extra}]'"
        )
        if IN_CI:
            pytest.fail(f"CI needs every test dependency: {reason}", pytrace=False)
        pytest.skip(reason, allow_module_level=True)


def extra_distributions(pyproject: Path, extra: str = "test") -> list[str]:
    """The distribution names of an extra (``"dask[distributed]>=1"`` gives ``"dask"``)."""
    extras = tomllib.loads(Path(pyproject).read_text())["project"]["optional-dependencies"]
    return [re.split(r"[\s\[<>=!~;]", req, maxsplit=1)[0] for req in extras[extra]]


def missing_test_extra(pyproject: Path) -> list[str]:
    """The distributions of the ``test`` extra of ``pyproject`` that are not installed."""
    missing = []
    for name in extra_distributions(pyproject):
        try:
            metadata.distribution(name)
        except metadata.PackageNotFoundError:
            missing.append(name)
    return missing


def check_session(session: Any) -> None:
    """In CI, refuse to start a session whose ``test`` extra is not fully installed.

    Parameters
    ----------
    session : pytest.Session
        Its ``config.rootpath`` holds the ``pyproject.toml`` read.

    Raises
    ------
    pytest.UsageError
        Naming the missing distributions (in CI only).
    """
    pyproject = Path(session.config.rootpath) / "pyproject.toml"
    if not IN_CI or not pyproject.is_file():
        return
    missing = missing_test_extra(pyproject)
    if missing:
        raise pytest.UsageError(
            f"CI: the test extra is not fully installed, missing {', '.join(missing)} "
            "(pip install '.[test]'); no test is skipped for a missing dependency in CI"
        )
