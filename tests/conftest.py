"""Shared test configuration.

Long cases carry ``@pytest.mark.slow``; they always run, but in a quick mode
(smaller sizes, fewer trials) unless ``pytest --full`` is given.  Tests read
the mode from the ``full`` fixture.
"""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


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
