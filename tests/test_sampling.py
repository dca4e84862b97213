"""Admissible positions, random pairs and coordinated sweeps (Sec. VI-VII)."""

from __future__ import annotations

import numpy as np
import pytest

from seethrough import sampling
from seethrough.grid import Grid


def _geometric_side(points: np.ndarray, grid: Grid, margin: float) -> np.ndarray:
    """Side of each route point from its coordinates alone (corners: -1)."""
    xmin, xmax, ymin, ymax = grid.extent
    tol = 1e-9
    on = np.column_stack(
        [
            np.abs(points[:, 1] - (ymin - margin)) < tol,
            np.abs(points[:, 0] - (xmax + margin)) < tol,
            np.abs(points[:, 1] - (ymax + margin)) < tol,
            np.abs(points[:, 0] - (xmin - margin)) < tol,
        ]
    )
    assert np.all(on.sum(axis=1) >= 1), "a point is off the route rectangle"
    return np.where(on.sum(axis=1) == 1, np.argmax(on, axis=1), -1)


def test_square_route_paper_setting() -> None:
    # 64 x 64 map, card(P) = 256 (Sec. VII), margin one cell: a 66 m square, 64 per side.
    grid = Grid((64, 64))
    route = sampling.square_route(grid)
    assert route.positions.shape == (256, 2)
    np.testing.assert_array_equal(np.bincount(route.side), [64, 64, 64, 64])
    np.testing.assert_array_equal(_geometric_side(route.positions, grid, 1.0), route.side)
    # Evenly spaced: perimeter 264 m over 256 positions, including the wrap-around step.
    steps = np.abs(np.diff(np.vstack([route.positions, route.positions[:1]]), axis=0)).sum(1)
    corner_steps = np.flatnonzero(np.diff(np.append(route.side, route.side[0])) != 0)
    straight = np.setdiff1d(np.arange(256), corner_steps)
    np.testing.assert_allclose(steps[straight], 264 / 256, rtol=1e-12)
    # Across a corner the L1 path along the route is also one step.
    np.testing.assert_allclose(steps[corner_steps], 264 / 256, rtol=1e-12)


def test_square_route_rectangle_margin_and_origin() -> None:
    grid = Grid((10, 20), resolution=0.5, origin=(-3.0, 4.0))
    route = sampling.square_route(grid, margin=2.0, n_positions=40)
    # Rectangle 14 m x 9 m: perimeter 46 m; side lengths 14, 9, 14, 9 -> counts follow.
    side = _geometric_side(route.positions, grid, 2.0)
    np.testing.assert_array_equal(side, route.side)
    s = (np.arange(40) + 0.5) * 46 / 40
    expected = np.searchsorted([14, 23, 37], s, side="right")
    np.testing.assert_array_equal(route.side, expected)


def test_square_route_corner_belongs_to_the_side_starting_there() -> None:
    # 2 x 2 grid, margin 1: a 4 x 4 square; 6 positions at arc 4/3 (k + 1/2) hit the
    # lower-right corner (arc 4) and the upper-left one (arc 12).
    route = sampling.square_route((2, 2), margin=1.0, n_positions=6)
    np.testing.assert_allclose(route.positions[1], [3.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(route.positions[4], [-1.0, 3.0], atol=1e-12)
    assert route.side[1] == sampling.RIGHT
    assert route.side[4] == sampling.LEFT


def test_random_pairs_never_same_side_and_reproducible() -> None:
    grid = Grid((32, 32))
    route = sampling.square_route(grid, n_positions=128)
    tx, rx = sampling.random_pairs(route, 300, seed=7)
    assert tx.shape == rx.shape == (300, 2)
    s_tx = _geometric_side(tx, grid, 1.0)
    s_rx = _geometric_side(rx, grid, 1.0)
    assert np.all(s_tx != s_rx)
    # Every end is an admissible position.
    for pts in (tx, rx):
        d = np.linalg.norm(pts[:, None, :] - route.positions[None], axis=2).min(axis=1)
        assert d.max() == 0.0
    # Distinct links (as unordered pairs) without replacement.
    key = {tuple(sorted((tuple(a), tuple(b)))) for a, b in zip(tx, rx, strict=True)}
    assert len(key) == 300
    tx2, rx2 = sampling.random_pairs(route, 300, seed=7)
    np.testing.assert_array_equal(tx, tx2)
    np.testing.assert_array_equal(rx, rx2)
    tx3, _ = sampling.random_pairs(route, 300, seed=8)
    assert not np.array_equal(tx, tx3)


def test_random_pairs_exhaust_all_admissible_links() -> None:
    # 8 positions, 2 per side: C(8, 2) = 28 pairs minus 4 same-side pairs = 24 links.
    route = sampling.square_route((4, 4), n_positions=8)
    assert sampling.n_admissible_pairs(route) == 24
    i, j = sampling.random_pair_indices(route, 24, seed=0)
    links = {tuple(sorted(p)) for p in zip(i.tolist(), j.tolist(), strict=True)}
    expected = {(a, b) for a in range(8) for b in range(a + 1, 8) if a // 2 != b // 2}
    assert links == expected
    with pytest.raises(ValueError, match="m: expected at most 24 distinct"):
        sampling.random_pairs(route, 25, seed=0)
    # With replacement any count works, still never on one side.
    i, j = sampling.random_pair_indices(route, 200, seed=1, replace=True)
    assert np.all(route.side[i] != route.side[j])


def test_random_pairs_rejection_path_for_long_routes() -> None:
    # More positions than the enumeration bound: rejection sampling, same guarantees.
    route = sampling.square_route((64, 64), n_positions=4000)
    i, j = sampling.random_pair_indices(route, 500, seed=3)
    assert np.all(route.side[i] != route.side[j])
    assert len({tuple(sorted(p)) for p in zip(i.tolist(), j.tolist(), strict=True)}) == 500


def test_coordinated_angles_order() -> None:
    got = sampling.coordinated_angles(8)
    np.testing.assert_allclose(got, [0, 90, 45, 135, 22.5, 112.5, 67.5, 157.5])
    full = sampling.coordinated_angles(64)
    for k in range(7):
        # The first 2^k angles are exactly the multiples of 180 / 2^k; earlier ones kept.
        np.testing.assert_allclose(np.sort(full[: 2**k]), np.arange(2**k) * 180 / 2**k)


def test_coordinated_zero_degrees_one_ray_per_column_then_rows() -> None:
    grid = Grid((6, 8), resolution=0.5, origin=(1.0, -2.0))
    tx, rx = sampling.coordinated_pairs(grid, 8 + 6)
    xmin, xmax, ymin, ymax = grid.extent
    # 0 deg: vertical rays through the column centres, from one cell below to one above.
    col_x = xmin + (np.arange(8) + 0.5) * 0.5
    np.testing.assert_allclose(tx[:8, 0], col_x, atol=1e-12)
    np.testing.assert_allclose(rx[:8, 0], col_x, atol=1e-12)
    np.testing.assert_allclose(tx[:8, 1], ymin - 0.5, atol=1e-12)
    np.testing.assert_allclose(rx[:8, 1], ymax + 0.5, atol=1e-12)
    # 90 deg: horizontal rays, one per row centre.
    row_y = ymin + (np.arange(6) + 0.5) * 0.5
    np.testing.assert_allclose(np.sort(tx[8:, 1]), row_y, atol=1e-12)
    np.testing.assert_allclose(tx[8:, 1], rx[8:, 1], atol=1e-12)
    np.testing.assert_allclose(np.sort(np.r_[tx[8:, 0], rx[8:, 0]])[[0, -1]],
                               [xmin - 0.5, xmax + 0.5], atol=1e-12)


def test_coordinated_rays_perpendicular_parallel_and_spanning() -> None:
    grid = Grid((16, 16))
    # 16 + 16 + round(16 sqrt 2) = 23 at 45 deg + 23 at 135 deg + 10 at 22.5 deg.
    counts = [16, 16, 23, 23, 10]
    tx, rx = sampling.coordinated_pairs(grid, sum(counts))
    corners = np.array([[0, 0], [16, 0], [0, 16], [16, 16]], dtype=float)
    start = 0
    for theta, c in zip(sampling.coordinated_angles(5), counts, strict=True):
        a, b = tx[start : start + c], rx[start : start + c]
        start += c
        d = b - a
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        u = np.array([np.cos(np.deg2rad(theta)), np.sin(np.deg2rad(theta))])
        np.testing.assert_allclose(d @ u, 0, atol=1e-12)  # perpendicular to the route
        np.testing.assert_allclose(d, np.broadcast_to(d[0], d.shape), atol=1e-12)  # parallel
        # Ends beyond every grid corner along the ray, on both sides.
        t_lo, t_hi = (corners @ d[0]).min(), (corners @ d[0]).max()
        assert np.all(a @ d[0] < t_lo) and np.all(b @ d[0] > t_hi)
        # Offsets along the route evenly spread over the grid's projection (midpoint rule).
        lo, hi = (corners @ u).min(), (corners @ u).max()
        off = np.sort(a @ u)
        np.testing.assert_allclose(off, lo + (np.arange(c) + 0.5) * (hi - lo) / c, atol=1e-9)


def test_coordinated_split_over_given_angles() -> None:
    tx, rx = sampling.coordinated_pairs((10, 10), 10, n_angles=3)
    d = rx - tx
    vertical = np.isclose(d[:, 0], 0)
    horizontal = np.isclose(d[:, 1], 0)
    # 10 = 4 + 3 + 3 over 0, 90, 45 degrees.
    assert vertical[:4].all() and horizontal[4:7].all()
    np.testing.assert_allclose(np.abs(d[7:, 0]), np.abs(d[7:, 1]))
    tx, rx = sampling.coordinated_pairs((10, 10), 4, angles=[90.0])
    np.testing.assert_allclose(tx[:, 1], rx[:, 1])


def test_n_measurements() -> None:
    assert sampling.n_measurements((64, 64), 15) == 614  # 614.4
    assert sampling.n_measurements(Grid((64, 64)), 10) == 410  # 409.6
    assert sampling.n_measurements(10, 25) == 3  # 2.5 rounds up
    assert sampling.n_measurements(4096, 0) == 0
    with pytest.raises(ValueError, match="rate: expected a number >= 0"):
        sampling.n_measurements(100, -1)


def test_sample_dispatch() -> None:
    grid = Grid((20, 20))
    tx, rx = sampling.sample(grid, "random", rate=10, seed=4)
    assert tx.shape == (40, 2)
    ref = sampling.random_pairs(sampling.square_route(grid), 40, seed=4)
    np.testing.assert_array_equal(tx, ref[0])
    tx, rx = sampling.sample(grid, "coordinated", m=20)
    np.testing.assert_allclose(tx[:, 0], rx[:, 0])  # the 0 deg sweep: one ray per column
    np.testing.assert_allclose(np.sort(tx[:, 0]), np.arange(20) + 0.5)
    with pytest.raises(ValueError, match="rate, m: expected exactly one"):
        sampling.sample(grid, "random", rate=10, m=4)
    with pytest.raises(ValueError, match="rate, m: expected exactly one"):
        sampling.sample(grid, "random")
    with pytest.raises(ValueError, match="strategy: expected one of 'random', 'coordinated'"):
        sampling.sample(grid, "spiral", m=3)
    with pytest.raises(ValueError, match="route: expected None with strategy 'coordinated'"):
        sampling.sample(grid, "coordinated", m=3, route=sampling.square_route(grid))
