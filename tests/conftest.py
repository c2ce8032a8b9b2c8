"""Shared fixtures: a seeded random generator; matplotlib never opens a window. In CI every
distribution of the ``test`` extra must be installed, or the session stops before any test."""

from __future__ import annotations

try:  # matplotlib is a dependency, but the tests must not need a display either way
    import matplotlib

    matplotlib.use("Agg")
except ImportError:  # pragma: no cover
    pass

import numpy as np
import pytest


@pytest.fixture
def rng() -> np.random.Generator:
    """A generator with a fixed seed, so every run draws the same states."""
    return np.random.default_rng(12345)


def pytest_sessionstart(session: pytest.Session) -> None:
    """In CI, stop at once when a distribution of the ``test`` extra is not installed."""
    from testdeps import check_session

    check_session(session)
