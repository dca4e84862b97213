"""Shared test configuration.

Long cases carry ``@pytest.mark.slow``; they always run, but in a quick mode
(smaller sizes, fewer trials) unless ``pytest --full`` is given.  Tests read
the mode from the ``full`` fixture.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from seethrough.solvers._tv_kernels import grad

REPO = Path(__file__).resolve().parents[1]


def dense_difference(shape: tuple[int, int], periodic: bool) -> np.ndarray:
    """D of Eq. 16 as a dense (2n, n) matrix, built column by column from unit maps."""
    n = shape[0] * shape[1]
    return np.stack([grad(e.reshape(shape), periodic).ravel() for e in np.eye(n)], axis=1)


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--full", action="store_true", default=False, help="run slow cases at full size"
    )


@pytest.fixture(scope="session")
def full(request: pytest.FixtureRequest) -> bool:
    """True when the slow cases should run at full size."""
    return bool(request.config.getoption("--full"))


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The repository root (where reference/ lives)."""
    return REPO
