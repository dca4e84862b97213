"""Small anisotropic equality problems solved as an LP by HiGHS and certified by the solver."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

from seethrough import Grid
from seethrough.maps import builtin_map
from seethrough.rays import ray_matrix
from seethrough.sampling import sample, square_route
from seethrough.solution import OPTIMAL
from seethrough.solvers import tv
from seethrough.solvers._tv_lp import difference_operator
from tests.conftest import dense_difference

formulations = pytest.importorskip("formulations")
tv_module = importlib.import_module("seethrough.solvers.tv")
lp_module = importlib.import_module("seethrough.solvers._tv_lp")


def _random_instance(size: int, seed: int):
    grid = Grid((size, size))
    route = square_route(grid, n_positions=4 * size)
    tx, rx = sample(grid, "random", rate=15.0, seed=seed, route=route)
    A = ray_matrix(grid, tx, rx)
    return grid, A, A @ builtin_map("fig13", (size, size)).astype(float).ravel()


@pytest.mark.parametrize("periodic", [True, False])
@pytest.mark.parametrize("shape", [(3, 5), (4, 4), (1, 6), (6, 1)])
def test_difference_operator_is_the_dense_difference(shape, periodic) -> None:
    want = dense_difference(shape, periodic)
    np.testing.assert_array_equal(difference_operator(shape, periodic).toarray(), want)


@pytest.mark.parametrize(("case", "seed"), [("plain", 0), ("plain", 1), ("zero cells", 0),
                                            ("nonneg", 0), ("neumann", 1)])
def test_small_random_problems_are_certified_at_the_lp_vertex(case, seed) -> None:
    """24² random rays at 15 %: ADMM's stages took 930-1,410 iterations (0.19-0.26 s)
    here; the LP's vertex certifies after the first 100 (or the f ≥ 0 relaxation)."""
    grid, A, b = _random_instance(24, seed)
    kw: dict = {}
    if case == "zero cells":
        zero = np.zeros(grid.shape, dtype=bool)
        zero[:4, :] = True  # free cells: the data are remade with them at 0
        alpha = builtin_map("fig13", grid.shape).astype(float)
        alpha[zero] = 0.0
        b = A @ alpha.ravel()
        kw["zero"] = zero
    elif case == "nonneg":
        # A negative dip that f ≥ 0 removes, so that the bound binds.
        alpha = builtin_map("fig13", grid.shape).astype(float)
        alpha[10:13, 10:13] = -0.5
        b = A @ alpha.ravel()
        kw["nonneg"] = True
    elif case == "neumann":
        kw["boundary"] = "neumann"
    out = tv(A, b, grid, tol=1e-6, max_iter=5000, **kw)
    assert out.status == OPTIMAL
    assert out.info["stage"] == "lp vertex"
    ref = formulations.tv(A, b, grid, **kw)
    assert ref.status == "optimal"
    assert abs(out.objective - ref.objective) <= 1e-6 * abs(ref.objective)
    assert out.info["lower_bound"] <= ref.objective * (1 + 1e-8)
    assert out.info["residual"] <= 1e-9 * np.linalg.norm(b)
    if case == "nonneg":
        assert out.x.min() >= 0.0
    if case == "zero cells":
        assert not out.x[kw["zero"]].any()


def test_a_failed_lp_hands_back_to_admm(monkeypatch) -> None:
    """HiGHS out of iterations (status 1): the solver goes on with its own stages."""
    from scipy.optimize import OptimizeResult

    calls = []

    def out_of_time(*args, **kwargs):
        calls.append(1)
        return OptimizeResult(status=1, x=None, eqlin=None, message="iteration limit")

    monkeypatch.setattr(lp_module, "linprog", out_of_time)
    grid, A, b = _random_instance(16, 0)
    out = tv(A, b, grid, tol=1e-4, max_iter=5000)
    assert calls == [1]
    assert out.status == OPTIMAL
    assert out.info.get("stage") != "lp vertex"
    ref = formulations.tv(A, b, grid)
    assert abs(out.objective - ref.objective) <= 1e-4 * abs(ref.objective)


def test_a_vertex_that_does_not_certify_is_not_taken(monkeypatch) -> None:
    """Duals of the wrong sign (as from a solver with the other convention) give a bound
    far below the optimum: the point is kept only as a candidate and ADMM goes on."""
    real = lp_module.linprog

    def flipped(*args, **kwargs):
        res = real(*args, **kwargs)
        res.eqlin.marginals = -res.eqlin.marginals
        return res

    monkeypatch.setattr(lp_module, "linprog", flipped)
    grid, A, b = _random_instance(16, 0)
    out = tv(A, b, grid, tol=1e-4, max_iter=5000)
    assert out.status == OPTIMAL
    ref = formulations.tv(A, b, grid)
    assert abs(out.objective - ref.objective) <= 1e-4 * abs(ref.objective)
    assert out.info["lower_bound"] <= ref.objective * (1 + 1e-8)
    assert out.info.get("stage") != "lp vertex"
