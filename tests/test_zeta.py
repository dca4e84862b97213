"""ζ estimation (Sec. IV-A1, Eq. 12) against a brute-force pair loop and analytic cases."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from seethrough.grid import Grid
from seethrough.zeta import correlation_function, estimate_zeta, fit_zeta, lag_counts


def _gamma_brute(maps, resolution, distances, eps):
    """Eq. 12 literally: loop over every ordered cell pair (k1, k2) of every map."""
    agree = np.zeros(len(distances))
    count = np.zeros(len(distances))
    for x in maps:
        ny, nx = x.shape
        cells = list(itertools.product(range(ny), range(nx)))
        for (i1, j1), (i2, j2) in itertools.product(cells, cells):
            dist = resolution * np.hypot(i1 - i2, j1 - j2)
            same = x[i1, j1] == x[i2, j2]
            for m, d in enumerate(distances):
                if abs(dist - d) <= eps:
                    count[m] += 1
                    agree[m] += same
    return agree / count


def test_gamma_matches_brute_force_pair_loop() -> None:
    rng = np.random.default_rng(12)
    maps = [rng.random((5, 7)) < 0.3, (rng.random((6, 4)) < 0.5).astype(np.uint8)]
    resolution = 0.1
    distances = np.array([0.0, 0.1, 0.15, 0.2, 0.3, 0.45])
    eps = 0.03
    got = correlation_function(maps, Grid((5, 7), resolution), distances, eps=eps)
    want = _gamma_brute(maps, resolution, distances, eps)
    # Counts are integers recovered from an FFT by rounding: the ratios agree to rounding.
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_estimate_zeta_matches_brute_force_fit() -> None:
    rng = np.random.default_rng(3)
    maps = [rng.random((6, 6)) < 0.25 for _ in range(3)]
    grid = Grid((6, 6), 0.2)
    d = grid.resolution * np.arange(1, 5)
    gamma = _gamma_brute(maps, grid.resolution, d, grid.resolution / 2)
    big_gamma = np.log(gamma)
    # The length ζ of the least-squares line log γ = −d/ζ (through the origin).
    want = -(d @ d) / (d @ big_gamma)
    # Same sums in another order: agreement to rounding.
    assert estimate_zeta(maps, grid, distances=d) == pytest.approx(want, rel=1e-12)


def test_lag_counts_of_half_plane_is_analytic() -> None:
    # Left half occupied: at lag (dy, dx) with |dx| <= nx/2 exactly (ny-|dy|)|dx| of the
    # (ny-|dy|)(nx-|dx|) pairs straddle the edge and disagree.
    ny, nx = 5, 8
    x = np.zeros((ny, nx), dtype=np.uint8)
    x[:, : nx // 2] = 1
    dy, dx, agree, total = lag_counts(x)
    sel = np.abs(dx) <= nx // 2
    np.testing.assert_array_equal(total, (ny - np.abs(dy)) * (nx - np.abs(dx)))
    np.testing.assert_array_equal(
        agree[sel], ((ny - np.abs(dy)) * (nx - np.abs(dx)) - (ny - np.abs(dy)) * np.abs(dx))[sel]
    )


def test_gamma_of_stripes_is_analytic() -> None:
    # Columns alternate 0/1: lags (±1, 0) always agree, (0, ±1) never do, so
    # γ(1 cell) = 2(ny-1)nx / (2(ny-1)nx + 2ny(nx-1)); at 2 cells (0,±2),(±2,0) all agree.
    ny, nx = 6, 9
    x = np.tile(np.arange(nx) % 2, (ny, 1))
    gamma = correlation_function([x], Grid((ny, nx), 0.5), [0.5, 1.0], eps=0.01)
    g1 = 2 * (ny - 1) * nx / (2 * (ny - 1) * nx + 2 * ny * (nx - 1))
    np.testing.assert_allclose(gamma, [g1, 1.0], rtol=0, atol=1e-12)  # exact counts


def test_fit_recovers_exponential_exactly() -> None:
    d = np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    for zeta in (0.05, 0.2, 1.7):
        # γ = exp(−d/ζ) lies on the fitted line exactly: only rounding remains.
        assert fit_zeta(d, np.exp(-d / zeta)) == pytest.approx(zeta, rel=1e-12)


def test_constant_maps_are_perfectly_correlated() -> None:
    maps = [np.ones((8, 8)), np.zeros((7, 9))]
    assert estimate_zeta(maps, Grid((8, 8), 0.1)) == float("inf")


def test_bad_inputs_name_the_argument() -> None:
    grid = Grid((4, 4), 0.1)
    with pytest.raises(ValueError, match="maps\\[0\\]"):
        correlation_function([np.full((4, 4), 2)], grid, [0.1])
    with pytest.raises(ValueError, match="distances"):
        correlation_function([np.zeros((4, 4))], grid, [10.0])
    with pytest.raises(ValueError, match="gamma"):
        fit_zeta([0.1, 0.2], [0.5, 0.0])
