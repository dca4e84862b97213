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


def random_fig13_instance(size: int, seed: int):
    """The fig13 map on ``size²`` unit cells, 15 % random rays from one position per boundary
    cell, and its noiseless data: ``(grid, A, b)``."""
    from seethrough import Grid
    from seethrough.maps import builtin_map
    from seethrough.rays import ray_matrix
    from seethrough.sampling import sample, square_route

    grid = Grid((size, size))
    route = square_route(grid, n_positions=4 * size)
    tx, rx = sample(grid, "random", rate=15.0, seed=seed, route=route)
    A = ray_matrix(grid, tx, rx)
    return grid, A, A @ builtin_map("fig13", (size, size)).astype(float).ravel()


def assert_at_cvxpy_optimum(out, A, b, grid, kw: dict, *, rtol: float) -> None:
    """``out`` (a fast TV solution) is within ``rtol`` of cvxpy's certified optimum of the
    same problem, and its certified lower bound is not above it."""
    import formulations

    ref = formulations.tv(A, b, grid, **kw)
    assert ref.status == "optimal"
    assert abs(out.objective - ref.objective) <= rtol * abs(ref.objective)
    assert out.info["lower_bound"] <= ref.objective * (1 + 1e-8)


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
