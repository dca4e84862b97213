"""Small anisotropic equality problems solved as an LP by HiGHS and certified by the solver."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

from seethrough.maps import builtin_map
from seethrough.solution import OPTIMAL
from seethrough.solvers import tv
from seethrough.solvers._tv_certificate import edge_matrix
from tests.conftest import assert_at_cvxpy_optimum, dense_difference, random_fig13_instance

formulations = pytest.importorskip("formulations")
tv_module = importlib.import_module("seethrough.solvers.tv")
lp_module = importlib.import_module("seethrough.solvers._tv_lp")


@pytest.mark.parametrize("periodic", [True, False])
@pytest.mark.parametrize("shape", [(3, 5), (4, 4), (1, 6), (6, 1)])
def test_the_lps_differences_are_the_dense_difference_on_the_unknown_cells(shape,
                                                                            periodic) -> None:
    """The LP's D (``edge_matrix`` over every difference) against D of Eq. 16 built column
    by column from unit maps, restricted to the unknown cells."""
    n = shape[0] * shape[1]
    keep = np.flatnonzero(np.random.default_rng(n).random(n) < 0.7)
    want = dense_difference(shape, periodic)[:, keep]
    got = edge_matrix(shape, periodic, keep, np.arange(2 * n)).toarray()
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize(("case", "seed"), [("plain", 0), ("plain", 1), ("zero cells", 0),
                                            ("nonneg", 0), ("neumann", 1)])
def test_small_random_problems_are_certified_at_the_lp_vertex(case, seed) -> None:
    """24² random rays at 15 %: ADMM's stages took 930-1,410 iterations (0.19-0.26 s)
    here; the LP's vertex certifies after the first 100 (or the f ≥ 0 relaxation)."""
    grid, A, b = random_fig13_instance(24, seed)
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
    assert_at_cvxpy_optimum(out, A, b, grid, kw, rtol=1e-6)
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
    grid, A, b = random_fig13_instance(16, 0)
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
    grid, A, b = random_fig13_instance(16, 0)
    out = tv(A, b, grid, tol=1e-4, max_iter=5000)
    assert out.status == OPTIMAL
    ref = formulations.tv(A, b, grid)
    assert abs(out.objective - ref.objective) <= 1e-4 * abs(ref.objective)
    assert out.info["lower_bound"] <= ref.objective * (1 + 1e-8)
    assert out.info.get("stage") != "lp vertex"


def test_highs_gets_the_data_scaled_and_a_time_limit(monkeypatch) -> None:
    """Data of 5e6 (``tv_random_problems``' "large"): HiGHS's tolerances are absolute, and
    a 28² problem took it 37 s unscaled against 0.3 s scaled.  HiGHS now sees b / max|b|
    and a time limit, and the vertex scaled back is certified at the optimum of the
    problem (cvxpy on the same scaled data, times the scale)."""
    grid, A, b = random_fig13_instance(24, 0)
    b = 5e6 * b
    seen = {}
    real = lp_module.linprog

    def spy(*args, **kwargs):
        seen["b_max"] = float(np.abs(kwargs["b_eq"]).max())
        seen["options"] = kwargs.get("options")
        return real(*args, **kwargs)

    monkeypatch.setattr(lp_module, "linprog", spy)
    out = tv(A, b, grid, tol=1e-6, max_iter=5000)
    assert out.status == OPTIMAL and out.info["stage"] == "lp vertex"
    assert seen["b_max"] == pytest.approx(1.0, rel=1e-12)
    assert seen["options"] == {"time_limit": lp_module.TIME_LIMIT}
    scale = float(np.abs(b).max())
    ref = formulations.tv(A, b / scale, grid)
    assert ref.status == "optimal"
    assert abs(out.objective - scale * ref.objective) <= 1e-6 * scale * ref.objective
    assert out.info["residual"] <= 1e-9 * np.linalg.norm(b)
