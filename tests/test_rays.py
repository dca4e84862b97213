"""Tests of the ray matrix Φ (Eq. 1-2 of the paper) against an independent oracle.

The oracle clips each segment against the box of every cell separately
(Liang–Barsky, plain Python, small grids only) — a different algorithm from
the grid traversal of ``seethrough.rays`` — and applies the documented edge
rule for segments lying on a grid line.
"""

from __future__ import annotations

import doctest
import math

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

import seethrough.rays
from seethrough import Grid
from seethrough.rays import LOG10_E, ray_matrix, segment_lengths

METHODS = ("numba", "numpy")

# Lengths are sums / differences of a few coordinates of size ~ (grid extent); double
# rounding leaves errors ~1e-15 of that.  1e-12 x resolution leaves a wide margin and is
# still far below any genuine piece of segment (a wrong cell would be off by O(resolution)).
ATOL_REL = 1e-12


# --------------------------------------------------------------------------- the oracle


def _liang_barsky(p, q, xlo, xhi, ylo, yhi):
    """Parameter interval [t0, t1] of p + t (q - p), 0 <= t <= 1, inside a closed box."""
    dx, dy = q[0] - p[0], q[1] - p[1]
    t0, t1 = 0.0, 1.0
    for pk, qk in ((-dx, p[0] - xlo), (dx, xhi - p[0]), (-dy, p[1] - ylo), (dy, yhi - p[1])):
        if pk == 0.0:
            if qk < 0.0:
                return None
        elif pk < 0.0:
            t0 = max(t0, qk / pk)
        else:
            t1 = min(t1, qk / pk)
    return (t0, t1) if t1 > t0 else None


def _line_owner(coord, lo, res, n, extent_lo, extent_hi):
    """Cell index (along one axis) owning a segment that lies on the line ``coord``.

    The documented rule: floor rule of Grid.world_to_cell (the cell above / to the
    right), except on the top / right boundary (last cell inside); outside: None.
    """
    if not extent_lo <= coord <= extent_hi:
        return None
    return min(math.floor((coord - lo) / res), n - 1)


def oracle(grid: Grid, tx, rx) -> np.ndarray:
    """Dense Φ / log10(e) by clipping every segment against every cell box."""
    tx = np.asarray(tx, dtype=float)
    rx = np.asarray(rx, dtype=float)
    x0, y0 = grid.origin
    res = grid.resolution
    xmin, xmax, ymin, ymax = grid.extent
    out = np.zeros((tx.shape[0], grid.n))
    for i, (p, q) in enumerate(zip(tx, rx, strict=True)):
        length = math.hypot(q[0] - p[0], q[1] - p[1])
        vertical = p[0] == q[0]
        horizontal = p[1] == q[1]
        col = _line_owner(p[0], x0, res, grid.nx, xmin, xmax) if vertical else None
        row = _line_owner(p[1], y0, res, grid.ny, ymin, ymax) if horizontal else None
        for iy in range(grid.ny):
            for ix in range(grid.nx):
                # An axis-aligned segment touches only the column / row the rule names;
                # inside that column / row it is clipped like any other segment.
                if vertical and ix != col:
                    continue
                if horizontal and iy != row:
                    continue
                xlo, ylo = x0 + ix * res, y0 + iy * res
                xhi, yhi = xlo + res, ylo + res
                # The rule already chose the cell: widen the box across the line so the
                # rounding of xlo / xhi cannot drop a segment lying on it.
                if vertical:
                    xlo, xhi = min(xlo, p[0]), max(xhi, p[0])
                if horizontal:
                    ylo, yhi = min(ylo, p[1]), max(yhi, p[1])
                hit = _liang_barsky(p, q, xlo, xhi, ylo, yhi)
                if hit is not None:
                    out[i, iy * grid.nx + ix] = (hit[1] - hit[0]) * length
    return out


def in_grid_length(grid: Grid, tx, rx) -> np.ndarray:
    """Length of each segment inside the grid's closed rectangle (independent clip)."""
    xmin, xmax, ymin, ymax = grid.extent
    out = []
    for p, q in zip(np.asarray(tx, float), np.asarray(rx, float), strict=True):
        hit = _liang_barsky(p, q, xmin, xmax, ymin, ymax)
        out.append(0.0 if hit is None else (hit[1] - hit[0]) * math.hypot(*(q - p)))
    return np.array(out)


def random_segments(rng, grid: Grid, m: int, margin: float = 0.5):
    """Endpoints drawn uniformly in the grid's rectangle widened by ``margin`` of its size."""
    xmin, xmax, ymin, ymax = grid.extent
    wx, wy = (xmax - xmin) * margin, (ymax - ymin) * margin
    lo, hi = [xmin - wx, ymin - wy], [xmax + wx, ymax + wy]
    return rng.uniform(lo, hi, (m, 2)), rng.uniform(lo, hi, (m, 2))


def assert_matches_oracle(grid, tx, rx, method):
    phi = ray_matrix(grid, tx, rx, method=method)
    assert isinstance(phi, sp.csr_array)
    assert phi.shape == (len(tx), grid.n)
    np.testing.assert_allclose(
        phi.toarray() / LOG10_E, oracle(grid, tx, rx), rtol=0, atol=ATOL_REL * grid.resolution
    )
    return phi


GRIDS = [
    Grid(shape=(5, 7)),
    Grid(shape=(6, 4), resolution=0.3, origin=(-1.1, 2.7)),  # non-dyadic: rounding everywhere
    Grid(shape=(3, 8), resolution=0.25, origin=(-1.5, -0.75)),  # dyadic: edges exact
    Grid(shape=(1, 1), resolution=2.0, origin=(10.0, -3.0)),
]


# --------------------------------------------------------------------------- oracle comparisons


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("gi", range(len(GRIDS)))
def test_random_segments_match_oracle(gi, method):
    grid = GRIDS[gi]
    rng = np.random.default_rng(100 + gi)
    tx, rx = random_segments(rng, grid, 60)
    assert_matches_oracle(grid, tx, rx, method)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("gi", range(len(GRIDS)))
def test_axis_aligned_segments_match_oracle(gi, method):
    grid = GRIDS[gi]
    rng = np.random.default_rng(200 + gi)
    xmin, xmax, ymin, ymax = grid.extent
    res = grid.resolution
    # Every grid line (boundaries included), mid-cell lines, and lines just outside.
    xs = [grid.origin[0] + j * res for j in range(grid.nx + 1)] + [xmin + 0.5 * res,
                                                                    xmin - 1e-9, xmax + 1e-9]
    ys = [grid.origin[1] + j * res for j in range(grid.ny + 1)] + [ymin + 0.5 * res,
                                                                    ymin - 1e-9, ymax + 1e-9]
    tx, rx = [], []
    for x in xs:
        a, b = rng.uniform(ymin - res, ymax + res, 2)
        tx.append([x, a])
        rx.append([x, b])
    for y in ys:
        a, b = rng.uniform(xmin - res, xmax + res, 2)
        tx.append([a, y])
        rx.append([b, y])
    assert_matches_oracle(grid, tx, rx, method)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("gi", range(len(GRIDS)))
def test_diagonals_through_vertices_match_oracle(gi, method):
    grid = GRIDS[gi]
    x0, y0 = grid.origin
    r = grid.resolution
    k = min(grid.nx, grid.ny)
    tx = [[x0, y0], [x0 - r, y0 - r], [x0 + k * r, y0], [x0 + r, y0 + 2 * r], [x0 - 2 * r, y0]]
    rx = [[x0 + k * r, y0 + k * r], [x0 + (k + 1) * r, y0 + (k + 1) * r], [x0, y0 + k * r],
          [x0 + 3 * r, y0], [x0 + 2 * r, y0 + 2 * r]]
    assert_matches_oracle(grid, tx, rx, method)


@pytest.mark.parametrize("method", METHODS)
def test_outside_and_partly_outside_segments(method):
    grid = Grid(shape=(4, 5), resolution=0.5, origin=(1.0, -1.0))
    xmin, xmax, ymin, ymax = grid.extent
    tx = [[xmin - 3, ymin - 1], [xmin - 1, ymin + 0.3], [xmax + 1, ymax + 1],
          [xmin + 0.2, ymin + 0.3], [xmin - 1, ymin - 1]]
    rx = [[xmin - 1, ymax + 2], [xmax + 1, ymin + 0.9], [xmax + 2, ymin - 1],
          [xmax + 4, ymax + 3], [xmin, ymin]]  # last one only touches a corner
    phi = assert_matches_oracle(grid, tx, rx, method)
    # Rows are kept for segments that miss the grid.
    assert phi.shape[0] == 5
    row_nnz = np.diff(phi.indptr)
    assert row_nnz[0] == 0 and row_nnz[2] == 0 and row_nnz[4] == 0
    assert row_nnz[1] > 0 and row_nnz[3] > 0


# --------------------------------------------------------------------------- analytic cases


@pytest.mark.parametrize("method", METHODS)
def test_edge_rule_analytic(method):
    # Unit cells, 3 x 3 at the origin; values worked out by hand.
    grid = Grid(shape=(3, 3))
    tx = [[1.0, -1.0], [0.0, 0.5], [3.0, 0.5], [-1.0, 2.0], [0.5, 3.0], [3.0 + 1e-12, 0.0]]
    rx = [[1.0, 5.0], [0.0, 2.5], [3.0, 2.0], [4.0, 2.0], [2.5, 3.0], [3.0 + 1e-12, 3.0]]
    expected = np.zeros((6, 3, 3))
    expected[0, :, 1] = 1.0  # interior vertical line x = 1: the column to its right
    expected[1, :, 0] = [0.5, 1.0, 0.5]  # left boundary: column 0
    expected[2, :, 2] = [0.5, 1.0, 0.0]  # right boundary: last column
    expected[3, 2, :] = 1.0  # interior horizontal line y = 2: the row above
    expected[4, 2, :] = [0.5, 1.0, 0.5]  # top boundary: last row
    # row 5: just right of the grid, nothing
    phi = ray_matrix(grid, tx, rx, method=method)
    # atol: rounding of a handful of unit-size operations
    np.testing.assert_allclose(phi.toarray() / LOG10_E, expected.reshape(6, 9), atol=1e-14)


@pytest.mark.parametrize("method", METHODS)
def test_diagonal_analytic(method):
    # The main diagonal of a 4 x 4 grid of 0.5 m cells crosses the four diagonal cells,
    # each over a length 0.5 * sqrt(2).
    grid = Grid(shape=(4, 4), resolution=0.5, origin=(-1.0, 3.0))
    phi = ray_matrix(grid, [[-2.0, 2.0]], [[2.0, 6.0]], method=method)
    expected = np.zeros((4, 4))
    expected[np.arange(4), np.arange(4)] = 0.5 * math.sqrt(2.0) * LOG10_E
    np.testing.assert_allclose(phi.toarray().reshape(4, 4), expected, atol=1e-14)  # rounding
    assert phi.nnz == 4  # no spurious zero-length pieces at the vertices


def test_log10_e_constant():
    assert LOG10_E == pytest.approx(1.0 / math.log(10.0), rel=1e-15)


def test_doctests():
    result = doctest.testmod(seethrough.rays, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted >= 2
    assert result.failed == 0


# --------------------------------------------------------------------------- identities


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", range(3))
def test_dot_product(seed, method):
    rng = np.random.default_rng(300 + seed)
    ny, nx = rng.integers(1, 30, 2)
    grid = Grid(shape=(ny, nx), resolution=rng.uniform(0.1, 2), origin=rng.normal(0, 5, 2))
    tx, rx = random_segments(rng, grid, int(rng.integers(1, 200)))
    phi = ray_matrix(grid, tx, rx, method=method)
    u = rng.normal(size=grid.n)
    v = rng.normal(size=len(tx))
    lhs = (phi @ u) @ v
    rhs = u @ (phi.T @ v)
    scale = np.abs(phi).sum() * np.abs(u).max() * np.abs(v).max()
    assert abs(lhs - rhs) <= 1e-13 * scale  # two summation orders of the same products


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", range(3))
def test_row_sums_equal_in_grid_length(seed, method):
    rng = np.random.default_rng(400 + seed)
    ny, nx = rng.integers(1, 40, 2)
    grid = Grid(shape=(ny, nx), resolution=rng.uniform(0.05, 3), origin=rng.normal(0, 10, 2))
    tx, rx = random_segments(rng, grid, 300)
    want = in_grid_length(grid, tx, rx)
    phi = ray_matrix(grid, tx, rx, method=method)
    tol = ATOL_REL * grid.resolution * (ny + nx)  # one rounding per piece
    np.testing.assert_allclose(phi.sum(axis=1), want * LOG10_E, rtol=0, atol=tol)
    np.testing.assert_allclose(segment_lengths(grid, tx, rx), want, rtol=0, atol=tol)


@pytest.mark.parametrize("method", METHODS)
def test_swap_tx_rx_gives_same_row(method):
    rng = np.random.default_rng(500)
    grid = Grid(shape=(9, 6), resolution=0.7, origin=(0.3, -2.0))
    tx, rx = random_segments(rng, grid, 200)
    a = ray_matrix(grid, tx, rx, method=method)
    b = ray_matrix(grid, rx, tx, method=method)
    assert (a != b).nnz == 0  # exactly: both orders are traversed the same way


@pytest.mark.parametrize("method", METHODS)
def test_canonical_csr(method):
    rng = np.random.default_rng(600)
    grid = Grid(shape=(12, 10))
    tx, rx = random_segments(rng, grid, 100)
    phi = ray_matrix(grid, tx, rx, method=method)
    ref = sp.csr_array(phi.toarray())  # built by scipy from the dense values: sorted, unique
    np.testing.assert_array_equal(phi.indptr, ref.indptr)
    np.testing.assert_array_equal(phi.indices, ref.indices)
    assert np.all(phi.data > 0)


def test_numba_and_numpy_agree_on_a_larger_grid():
    rng = np.random.default_rng(700)
    grid = Grid(shape=(64, 48), resolution=0.1, origin=(-3.0, -2.0))
    tx, rx = random_segments(rng, grid, 2000, margin=0.25)
    a = ray_matrix(grid, tx, rx, method="numba")
    b = ray_matrix(grid, tx, rx, method="numpy")
    # Same arithmetic in a different order of the crossings: rounding only.
    assert abs(a - b).max() <= ATOL_REL * grid.resolution


def test_shape_argument_and_empty_input():
    phi = ray_matrix((2, 3), [[0.0, 0.5], [-1.0, -1.0]], [[3.0, 0.5], [-2.0, -1.0]])
    expected = np.zeros((2, 6))
    expected[0, :3] = LOG10_E
    np.testing.assert_allclose(phi.toarray(), expected, atol=1e-15)  # rounding of 1 * LOG10_E
    empty = ray_matrix(Grid(shape=(4, 5)), np.zeros((0, 2)), np.zeros((0, 2)))
    assert empty.shape == (0, 20) and empty.nnz == 0


# --------------------------------------------------------------------------- hypothesis


coords = st.floats(min_value=-3.0, max_value=9.0, allow_nan=False, allow_infinity=False)
on_lines = st.integers(min_value=-2, max_value=8).map(float)


@st.composite
def scenes(draw, point=coords):
    ny = draw(st.integers(1, 5))
    nx = draw(st.integers(1, 5))
    res = draw(st.sampled_from([1.0, 0.5, 0.3, 1.7]))
    origin = (draw(st.sampled_from([0.0, -1.0, 0.45])), draw(st.sampled_from([0.0, 2.0, -0.7])))
    grid = Grid(shape=(ny, nx), resolution=res, origin=origin)
    m = draw(st.integers(1, 6))
    tx, rx = [], []
    for _ in range(m):
        p = [origin[0] + draw(point) * res, origin[1] + draw(point) * res]
        q = [origin[0] + draw(point) * res, origin[1] + draw(point) * res]
        # Often axis-aligned, so that segments on grid lines come up.
        axis = draw(st.sampled_from([None, None, 0, 1]))
        if axis is not None:
            q[axis] = p[axis]
        if p == q:
            q[0] += res
        tx.append(p)
        rx.append(q)
    return grid, np.array(tx), np.array(rx)


@settings(max_examples=40, deadline=None)
@given(scenes())
def test_hypothesis_matches_oracle(scene):
    grid, tx, rx = scene
    phi = assert_matches_oracle(grid, tx, rx, "numba")
    assert (phi != ray_matrix(grid, rx, tx)).nnz == 0


@settings(max_examples=40, deadline=None)
@given(scenes(point=st.one_of(on_lines, coords)))
def test_hypothesis_grid_points_match_oracle(scene):
    # Endpoints often on grid lines and vertices: exercises the edge rule.
    grid, tx, rx = scene
    phi = assert_matches_oracle(grid, tx, rx, "numba")
    tol = ATOL_REL * grid.resolution * 20  # one rounding per piece, <= 11 pieces
    np.testing.assert_allclose(
        phi.sum(axis=1), in_grid_length(grid, tx, rx) * LOG10_E, rtol=0, atol=tol
    )


# --------------------------------------------------------------------------- bad inputs


@pytest.mark.parametrize(
    ("tx", "rx", "name"),
    [
        (np.zeros((3, 3)), np.ones((3, 2)), "tx"),
        (np.zeros((3, 2)), np.ones(6), "rx"),
        (np.zeros(2), np.ones((1, 2)), "tx"),
        (np.zeros((3, 2)), np.ones((4, 2)), "rx"),
        ([[0.0, np.nan]], [[1.0, 1.0]], "tx"),
        ([[0.0, 0.0]], [[1.0, np.inf]], "rx"),
    ],
)
@pytest.mark.parametrize("func", [ray_matrix, segment_lengths])
def test_bad_points(func, tx, rx, name):
    with pytest.raises(ValueError, match=rf"^{name}:"):
        func(Grid(shape=(3, 3)), tx, rx)


@pytest.mark.parametrize("func", [ray_matrix, segment_lengths])
def test_zero_length_segment_names_row(func):
    tx = [[0.0, 0.0], [1.0, 2.0], [0.5, 0.5]]
    rx = [[1.0, 1.0], [1.0, 2.0], [0.5, 0.5]]
    with pytest.raises(ValueError, match=r"tx, rx:.*tx\[1\] == rx\[1\]"):
        func(Grid(shape=(3, 3)), tx, rx)


def test_bad_grid_and_method():
    with pytest.raises(ValueError, match="^grid:"):
        ray_matrix((3, 0), [[0.0, 0.0]], [[1.0, 1.0]])
    with pytest.raises(ValueError, match="^method:"):
        ray_matrix((3, 3), [[0.0, 0.0]], [[1.0, 1.0]], method="siddon")
