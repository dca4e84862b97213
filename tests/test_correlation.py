"""Tests of seethrough.correlation: the exponential correlation S and R = (σσᵀ) ∘ S (Sec. IV-A).

The reference is S written from its definition with scipy's pairwise distances
between the cell centres (``cdist``), independently of the module's offset
tables, FFT and truncation.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import cdist

from seethrough.correlation import (
    DENSE_MAX,
    correlation,
    kernel_table,
    prior_cov,
    truncation_radius,
)
from seethrough.grid import Grid
from seethrough.operators import dottest


def reference_S(grid: Grid, zeta: float, cells=None) -> np.ndarray:
    """[S]_{k1k2} = exp(−‖ξ_k1 − ξ_k2‖/ζ) over the cell centres (Sec. IV-A)."""
    c = grid.centers() if cells is None else grid.centers()[cells]
    return np.exp(-cdist(c, c) / zeta)


GRIDS = [Grid((7, 9), resolution=0.3, origin=(1.0, -2.0)), Grid((1, 6)), Grid((5, 1), 2.0)]


@pytest.mark.parametrize("grid", GRIDS, ids=lambda g: f"{g.ny}x{g.nx}")
@pytest.mark.parametrize("zeta", [0.05, 0.6, 4.0])
@pytest.mark.parametrize("method", ["dense", "fft"])
def test_exact_methods_match_definition(grid, zeta, method):
    rng = np.random.default_rng(1)
    ref = reference_S(grid, zeta)
    S = correlation(grid, zeta, method=method)
    X = rng.standard_normal((grid.n, 4))
    # 1e-12: the FFT route adds O(log n · eps) rounding relative to the column sums of S.
    np.testing.assert_allclose(S.apply(X), ref @ X, rtol=0, atol=1e-12 * np.abs(ref).sum(1).max()
                               * np.abs(X).max())
    np.testing.assert_allclose(S.dense(), ref, rtol=0, atol=1e-15)
    np.testing.assert_allclose(S @ X[:, 0], ref @ X[:, 0], rtol=0, atol=1e-12 * ref.sum())


def test_kernel_table_is_the_exponential_of_offsets():
    g = Grid((3, 4), resolution=0.5)
    t = kernel_table(g, zeta=2.0)
    dy, dx = np.meshgrid(np.arange(3), np.arange(4), indexing="ij")
    np.testing.assert_allclose(t, np.exp(-0.5 * np.hypot(dy, dx) / 2.0), rtol=1e-15)


@pytest.mark.parametrize("zeta", [0.15, 0.3, 1.0])
@pytest.mark.parametrize("tol", [1e-2, 1e-5, 1e-9])
def test_truncation_bound_holds_and_radius_is_smallest(zeta, tol):
    g = Grid((12, 10))
    ref = reference_S(g, zeta)
    S = correlation(g, zeta, method="sparse", tol=tol)
    dist = cdist(g.centers(), g.centers())
    dropped = np.where(dist > S.radius + 1e-9, ref, 0.0)
    # Gershgorin: the largest row sum of dropped entries bounds ‖S − Ŝ‖₂; the stated
    # bound must be at least that and at most tol.
    assert dropped.sum(1).max() <= S.bound * (1 + 1e-12) + 1e-300
    assert S.bound <= tol
    err = ref - S.tosparse().toarray()
    np.testing.assert_allclose(err, dropped, rtol=0, atol=1e-16)
    assert np.linalg.norm(err, 2) <= S.bound * (1 + 1e-12) + 1e-300
    # The next smaller distance that occurs on the grid must violate tol (radius is minimal).
    smaller = np.unique(np.round(dist[dist < S.radius - 1e-9], 9))
    if smaller.size:
        r = smaller.max()
        all_offsets = np.hypot(*np.meshgrid(np.arange(-11, 12), np.arange(-9, 10), indexing="ij"))
        tail = np.exp(-all_offsets[all_offsets > r + 1e-9] / zeta).sum()
        assert tail > tol
    x = np.random.default_rng(2).standard_normal(g.n)
    assert np.linalg.norm(S @ x - ref @ x) <= S.bound * np.linalg.norm(x) * (1 + 1e-9) + 1e-14


def test_truncation_radius_function_matches_operator():
    g = Grid((20, 20), resolution=0.25)
    r, b = truncation_radius(g, 0.05, 1e-6)
    S = correlation(g, 0.05, method="sparse", tol=1e-6)
    assert (r, b) == (S.radius, S.bound)
    # tol = 0 keeps every offset: the truncated operator is S itself.
    S0 = correlation((6, 5), 0.7, method="sparse", tol=0.0)
    assert S0.bound == 0.0
    np.testing.assert_allclose(S0.tosparse().toarray(), reference_S(Grid((6, 5)), 0.7),
                               rtol=1e-15)


@pytest.mark.parametrize("method", ["dense", "fft", "sparse"])
def test_restriction_to_cells_matches_submatrix(method):
    rng = np.random.default_rng(3)
    g = Grid((9, 8), resolution=0.5)
    mask = rng.random(g.shape) < 0.55
    cells = np.flatnonzero(mask.ravel())
    ref = reference_S(g, 0.4, cells)
    S = correlation(g, 0.4, cells=mask, method=method, tol=1e-13)
    assert S.shape == (cells.size, cells.size)
    X = rng.standard_normal((cells.size, 3))
    np.testing.assert_allclose(S.apply(X), ref @ X, rtol=0, atol=1e-11)  # bound ≤ 1e-13
    sub = cells[::3]
    S2 = S.restrict(sub)
    np.testing.assert_allclose(S2.dense(), reference_S(g, 0.4, sub), rtol=0, atol=1e-15)
    v = rng.standard_normal(sub.size)
    np.testing.assert_allclose(S2 @ v, reference_S(g, 0.4, sub) @ v, rtol=0, atol=1e-11)


@pytest.mark.parametrize("method", ["dense", "fft", "sparse"])
def test_dot_product(method):
    rng = np.random.default_rng(4)
    g = Grid((11, 6), resolution=0.2)
    mask = rng.random(g.shape) < 0.7
    for cells in (None, mask):
        S = correlation(g, 0.3, cells=cells, method=method, tol=1e-6)
        assert dottest(S, rng, rtol=1e-12)
        R = prior_cov(rng.random(S.shape[0]), S)
        assert dottest(R, rng, rtol=1e-12)


def test_prior_covariance_is_sigma_sigma_hadamard_s():
    rng = np.random.default_rng(5)
    g = Grid((5, 6), resolution=0.4)
    mask = rng.random(g.shape) < 0.6
    cells = np.flatnonzero(mask.ravel())
    sigma_map = rng.random(g.shape)
    for method in ("dense", "fft"):
        S = correlation(g, 0.9, cells=mask, method=method)
        R = prior_cov(sigma_map, S)  # a full map is read at the cells of S
        s = sigma_map.ravel()[cells]
        ref = np.outer(s, s) * reference_S(g, 0.9, cells)
        np.testing.assert_allclose(R.dense(), ref, rtol=1e-14)
        X = rng.standard_normal((cells.size, 2))
        np.testing.assert_allclose(R.apply(X), ref @ X, rtol=0, atol=1e-13)
    np.testing.assert_allclose(prior_cov(2.0, S).dense(), 4 * S.dense(), rtol=1e-15)


def test_auto_method_choice():
    assert correlation((10, 10), 0.2).method == "dense"
    side = int(np.ceil(np.sqrt(DENSE_MAX + 1)))
    big = Grid((side, side))
    assert correlation(big, 0.2).method == "fft"  # exact by default
    s = correlation(big, 0.2, tol=1e-6)
    assert s.method == "sparse" and s.bound <= 1e-6
    assert correlation(big, 12.8, tol=1e-6).method == "fft"  # no small stencil reaches 1e-6


@pytest.mark.parametrize("zeta", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_zeta(zeta):
    with pytest.raises(ValueError, match="zeta"):
        correlation((3, 3), zeta)


def test_bad_arguments():
    with pytest.raises(ValueError, match="method"):
        correlation((3, 3), 1.0, method="toeplitz")
    with pytest.raises(ValueError, match="tol"):
        correlation((3, 3), 1.0, tol=-1.0)
    with pytest.raises(ValueError, match="cells"):
        correlation((3, 3), 1.0, cells=np.array([0, 9]))
    with pytest.raises(ValueError, match="cells"):
        correlation((3, 3), 1.0, cells=np.ones((2, 2), bool))
    S = correlation((3, 3), 1.0, cells=np.array([0, 1, 2]))
    with pytest.raises(ValueError, match="cells"):
        S.restrict(np.array([5]))
    with pytest.raises(ValueError, match="X"):
        S.apply(np.ones((4, 2)))
    with pytest.raises(ValueError, match="sigma"):
        prior_cov(np.ones(2), S)
    with pytest.raises(ValueError, match="sigma"):
        prior_cov(-np.ones(3), S)
    with pytest.raises(ValueError, match="S"):
        prior_cov(1.0, np.eye(3))
