"""Laser scanner simulation, occupancy-grid mapping (Eqs. 3-4) and the partition (Sec. IV).

Oracles: closed-form ray / box distances, dense sampling along the beams, and
log-odds sums computed by hand.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from seethrough import Grid
from seethrough.defaults import PSI_TH
from seethrough.laser import (
    InverseSensorModel,
    LaserScan,
    Scanner,
    log_odds_to_probability,
    occupancy_grid,
    partition,
    perimeter_waypoints,
    poses_along,
    probability_to_log_odds,
    scan_points,
    simulate_scan,
    simulate_scans,
    traverse,
    update_log_odds,
)

NOISELESS = Scanner(noise_std=0.0)


def ray_box_exit(p, ang, box):
    """Distance from p (inside box) along each angle to the boundary of box = (xa, xb, ya, yb)."""
    xa, xb, ya, yb = box
    d = np.column_stack([np.cos(ang), np.sin(ang)])
    with np.errstate(divide="ignore"):
        tx = np.where(d[:, 0] > 0, (xb - p[0]) / d[:, 0],
                      np.where(d[:, 0] < 0, (xa - p[0]) / d[:, 0], np.inf))
        ty = np.where(d[:, 1] > 0, (yb - p[1]) / d[:, 1],
                      np.where(d[:, 1] < 0, (ya - p[1]) / d[:, 1], np.inf))
    return np.minimum(tx, ty)


def ray_box_entry(p, ang, box):
    """Distance from p (outside box) to where each ray enters box; inf if it misses (slabs)."""
    xa, xb, ya, yb = box
    d = np.column_stack([np.cos(ang), np.sin(ang)])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (xa - p[0]) / d[:, 0]
        t2 = (xb - p[0]) / d[:, 0]
        t3 = (ya - p[1]) / d[:, 1]
        t4 = (yb - p[1]) / d[:, 1]
    tx_lo = np.where(d[:, 0] == 0, np.where((xa < p[0]) & (p[0] < xb), -np.inf, np.inf),
                     np.minimum(t1, t2))
    tx_hi = np.where(d[:, 0] == 0, np.where((xa < p[0]) & (p[0] < xb), np.inf, -np.inf),
                     np.maximum(t1, t2))
    ty_lo = np.where(d[:, 1] == 0, np.where((ya < p[1]) & (p[1] < yb), -np.inf, np.inf),
                     np.minimum(t3, t4))
    ty_hi = np.where(d[:, 1] == 0, np.where((ya < p[1]) & (p[1] < yb), np.inf, -np.inf),
                     np.maximum(t3, t4))
    t_in = np.maximum(tx_lo, ty_lo)
    t_out = np.minimum(tx_hi, ty_hi)
    return np.where((t_out > t_in) & (t_in >= 0), t_in, np.inf)


def room(ny=40, nx=80, res=0.1, origin=(-1.0, 0.5)):
    """A room with one-cell walls along the grid's border; returns truth, grid, free box."""
    grid = Grid((ny, nx), res, origin)
    truth = np.zeros((ny, nx), dtype=np.uint8)
    truth[0, :] = truth[-1, :] = truth[:, 0] = truth[:, -1] = 1
    xmin, xmax, ymin, ymax = grid.extent
    return truth, grid, (xmin + res, xmax - res, ymin + res, ymax - res)


# --------------------------------------------------------------------------------------
# Scanner simulation
# --------------------------------------------------------------------------------------


def test_scanner_defaults_follow_the_hokuyo_urg():
    sc = Scanner()
    a = sc.beam_angles()
    # URG-04LX: 360/1024 degree steps over 240 degrees -> 683 beams, symmetric about 0.
    assert a.size == 683
    assert np.allclose(a, -a[::-1], atol=1e-15)
    assert np.rad2deg(a[-1] - a[0]) <= 240.0
    assert np.allclose(np.diff(np.rad2deg(a)), 360.0 / 1024.0)
    assert sc.range_max == 5.6


def test_scan_inside_room_matches_closed_form_distance_to_the_walls():
    truth, grid, box = room()
    pose = np.array([1.234, 2.071, 0.4])
    scan = simulate_scan(truth, grid, pose, scanner=NOISELESS)
    expected = ray_box_exit(pose[:2], pose[2] + scan.angles(), box)
    # The 7.8 m x 3.8 m room has corners beyond the 5.6 m range: those beams return inf.
    assert np.any(expected >= 5.6) and np.any(expected < 5.6)
    expected[expected >= NOISELESS.range_max] = np.inf
    # Roundoff of the traversal (a few ulps of metres).
    np.testing.assert_allclose(scan.ranges, expected, rtol=0, atol=1e-9)
    assert scan.angle_min == pytest.approx(-scan.angle_max)
    assert scan.n_beams == 683


def test_scan_endpoints_lie_on_the_walls():
    truth, grid, box = room()
    pose = (0.3, 1.1, -2.0)
    scan = simulate_scan(truth, grid, pose, scanner=NOISELESS)
    pts = scan_points(scan, pose)
    on_wall = (np.isclose(pts[:, 0], box[0]) | np.isclose(pts[:, 0], box[1])
               | np.isclose(pts[:, 1], box[2]) | np.isclose(pts[:, 1], box[3]))
    assert pts.shape[0] == np.isfinite(scan.ranges).sum() > 0
    assert on_wall.all()


def test_keep_deg_drops_the_beams_beyond_it():
    truth, grid, box = room()
    pose = np.array([1.0, 2.0, 0.0])
    scan = simulate_scan(truth, grid, pose, scanner=Scanner(noise_std=0.0, keep_deg=60.0))
    deg = np.rad2deg(scan.angles())
    step = 360.0 / 1024.0
    # All beams of the full scan with |angle| <= 60 degrees, and only those.
    full = np.rad2deg(Scanner().beam_angles())
    assert scan.n_beams == np.sum(np.abs(full) <= 60.0)
    assert deg.min() >= -60.0 and deg.max() <= 60.0 and deg.max() > 60.0 - step
    expected = ray_box_exit(pose[:2], scan.angles(), box)
    expected[expected >= 5.6] = np.inf
    np.testing.assert_allclose(scan.ranges, expected, rtol=0, atol=1e-9)


def test_pose_outside_the_grid_sees_the_block_and_nothing_else():
    grid = Grid((20, 30), 0.1, (0.0, 0.0))
    truth = np.zeros(grid.shape, dtype=np.uint8)
    truth[5:12, 10:16] = 1  # block [1.0, 1.6] x [0.5, 1.2]
    pose = np.array([-1.5, 0.77, 0.05])  # left of the grid, facing it
    scan = simulate_scan(truth, grid, pose, scanner=NOISELESS)
    expected = ray_box_entry(pose[:2], pose[2] + scan.angles(), (1.0, 1.6, 0.5, 1.2))
    expected[expected >= 5.6] = np.inf
    assert np.isfinite(expected).sum() > 20  # the block is seen by many beams
    np.testing.assert_allclose(scan.ranges, expected, rtol=0, atol=1e-9)
    # Facing away: the grid is behind the 240-degree field of view... except its sides.
    away = simulate_scan(truth, grid, (-1.5, 0.77, math.pi), scanner=Scanner(fov_deg=90.0))
    assert np.all(np.isinf(away.ranges) & (away.ranges > 0))


def test_pose_inside_an_obstacle_reads_too_close():
    truth, grid, _ = room()
    scan = simulate_scan(truth, grid, (grid.origin[0] + 0.05, 1.0, 0.0), scanner=NOISELESS)
    # Range 0 < range_min: REP 117 "too close" is -inf.
    assert np.all(scan.ranges == -np.inf)


def test_range_noise_is_gaussian_with_the_stated_std_and_seeded():
    truth, grid, box = room()
    pose = np.array([1.5, 2.2, 1.0])
    sc = Scanner(noise_std=0.01, range_max=50.0)
    scans = simulate_scans(truth, grid, np.tile(pose, (8, 1)), scanner=sc, seed=3)
    err = np.concatenate([s.ranges for s in scans]) - np.tile(
        ray_box_exit(pose[:2], pose[2] + scans[0].angles(), box), 8
    )
    # 5464 draws: the std estimate's relative error is about 1/sqrt(2*5464) = 1 %; allow 5 %.
    assert err.std() == pytest.approx(0.01, rel=0.05)
    # Mean within 4 standard errors (0.01 / sqrt(5464) = 1.4e-4).
    assert abs(err.mean()) < 4 * 0.01 / math.sqrt(err.size)
    again = simulate_scans(truth, grid, np.tile(pose, (8, 1)), scanner=sc, seed=3)
    assert all(np.array_equal(a.ranges, b.ranges) for a, b in zip(scans, again, strict=True))
    # Successive scans draw fresh noise from the one Generator.
    assert not np.array_equal(scans[0].ranges, scans[1].ranges)


# --------------------------------------------------------------------------------------
# Exact traversal
# --------------------------------------------------------------------------------------


def test_traverse_matches_dense_sampling():
    rng = np.random.default_rng(11)
    for _ in range(12):
        ny, nx = rng.integers(1, 15, size=2)
        grid = Grid((int(ny), int(nx)), float(rng.uniform(0.1, 1.5)), tuple(rng.uniform(-2, 2, 2)))
        xmin, xmax, ymin, ymax = grid.extent
        org = rng.uniform([xmin - 2, ymin - 2], [xmax + 2, ymax + 2])
        ang = np.concatenate([rng.uniform(-np.pi, np.pi, 20), [0.0, np.pi / 2, np.pi, -np.pi / 2]])
        length = rng.uniform(0.0, 20.0, ang.size)
        beam, cell, s0, s1 = traverse(grid, org, ang, length)
        for j in range(ang.size):
            # Dense sampling at 4000 points per beam: the length inside each cell to
            # within 2 samples' spacing.
            n = 4000
            s = (np.arange(n) + 0.5) * length[j] / n
            pts = org + s[:, None] * [math.cos(ang[j]), math.sin(ang[j])]
            inside = grid.contains(pts)
            iy, ix = grid.world_to_cell(pts[inside])
            iy = np.clip(iy, 0, grid.ny - 1)
            ix = np.clip(ix, 0, grid.nx - 1)
            dense = np.bincount(iy * grid.nx + ix, minlength=grid.n) * length[j] / n
            mine = np.bincount(cell[beam == j], weights=(s1 - s0)[beam == j], minlength=grid.n)
            assert np.abs(dense - mine).max() <= 2 * length[j] / n + 1e-12
            # Pieces tile the beam inside the grid, in order.
            sj0, sj1 = s0[beam == j], s1[beam == j]
            assert np.all(sj1 > sj0) and np.allclose(sj0[1:], sj1[:-1])


# --------------------------------------------------------------------------------------
# Occupancy grid with known poses
# --------------------------------------------------------------------------------------


def one_beam(r, *, range_max=10.0):
    return LaserScan(angle_min=0.0, angle_max=0.0, angle_increment=0.01, range_min=0.02,
                     range_max=range_max, ranges=np.array([r], dtype=float))


def test_update_log_odds_hand_computed_single_beam():
    grid = Grid((1, 8), 1.0)
    m = InverseSensorModel()
    psi = np.zeros(grid.shape)
    # From x = 0.5 along +x, reading 3.3 m: the beam leaves cells 0, 1, 2 (at x = 1, 2, 3)
    # before x = 3.8; x = 0.5 + 3.3 + 0.02 (hit_depth) = 3.82 lies in cell 3; cells 4+ unseen.
    out = update_log_odds(psi, grid, one_beam(3.3), (0.5, 0.5, 0.0))
    assert out is psi
    want = np.array([[m.l_free] * 3 + [m.l_occ] + [0.0] * 4])
    np.testing.assert_allclose(psi, want, rtol=0, atol=1e-15)
    update_log_odds(psi, grid, one_beam(3.3), (0.5, 0.5, 0.0))
    np.testing.assert_allclose(psi, 2 * want, rtol=0, atol=1e-15)
    for _ in range(20):
        update_log_odds(psi, grid, one_beam(3.3), (0.5, 0.5, 0.0))
    # Clamped at the model's bounds.
    np.testing.assert_allclose(psi[0, :4], [m.psi_min] * 3 + [m.psi_max], rtol=0, atol=1e-15)
    assert m.l_occ == pytest.approx(math.log(0.7 / 0.3))
    assert m.l_free == pytest.approx(math.log(0.4 / 0.6))


def test_no_return_too_close_and_nan_readings():
    grid = Grid((1, 8), 1.0)
    m = InverseSensorModel()
    psi = np.zeros(grid.shape)
    # inf: free up to range_max = 4.0 from x = 0.5, i.e. x <= 4.5: cells 0..4 (4 partly).
    update_log_odds(psi, grid, one_beam(np.inf, range_max=4.0), (0.5, 0.5, 0.0))
    np.testing.assert_allclose(psi[0], [m.l_free] * 5 + [0.0] * 3, rtol=0, atol=1e-15)
    psi[:] = 0
    update_log_odds(psi, grid, one_beam(np.inf), (0.5, 0.5, 0.0),
                    model=InverseSensorModel(max_range_free=False))
    assert not psi.any()
    for r in (-np.inf, np.nan, 0.01):  # too close / invalid / below range_min
        update_log_odds(psi, grid, one_beam(r), (0.5, 0.5, 0.0))
    assert not psi.any()


def test_each_cell_updated_once_per_scan_by_majority_of_beams():
    grid = Grid((1, 6), 1.0)
    m = InverseSensorModel()

    def scan(ranges):
        return LaserScan(angle_min=0.0, angle_max=0.0, angle_increment=1e-6, range_min=0.02,
                         range_max=10.0, ranges=np.array(ranges, dtype=float))

    # Three near-parallel beams from x = 0.5: two end in cell 2, one in cell 4.
    # Cell 2: 2 beams end there, 1 passes -> occupied once; cells 0, 1: free once;
    # cell 3: passed by one beam -> free; cell 4: one beam ends -> occupied.
    psi = np.zeros(grid.shape)
    update_log_odds(psi, grid, scan([2.0, 2.0, 3.9]), (0.5, 0.5, 0.0))
    np.testing.assert_allclose(psi[0], [m.l_free, m.l_free, m.l_occ, m.l_free, m.l_occ, 0.0],
                               rtol=0, atol=1e-15)
    # One beam ends in cell 2, two pass through it -> free.
    psi[:] = 0
    update_log_odds(psi, grid, scan([2.0, 3.9, 3.9]), (0.5, 0.5, 0.0))
    np.testing.assert_allclose(psi[0], [m.l_free] * 4 + [m.l_occ, 0.0], rtol=0, atol=1e-15)


def crossed_cells(grid, pose, angles, boxes):
    """Cells crossed (free) and hit (obstacle) by the beams, by dense sampling (the oracle).

    ``boxes[0]`` is the room (beams end where they leave it), the others obstacles
    (beams end where they enter one); beams longer than the 5.6 m range are left out.
    """
    p = np.asarray(pose[:2])
    world = pose[2] + angles
    r = np.min([ray_box_exit(p, world, boxes[0])]
               + [ray_box_entry(p, world, b) for b in boxes[1:]], axis=0)
    seen = r < 5.6
    r, world = r[seen], world[seen]
    u = np.column_stack([np.cos(world), np.sin(world)])
    # Samples every resolution/20 along each beam, strictly before its true range.
    s = np.arange(0.0, 5.6, grid.resolution / 20)
    keep = s[None, :] < r[:, None] - 1e-9
    pts = p + (s[None, :, None] * u[:, None, :])[keep]
    iy, ix = grid.world_to_cell(pts)
    hy, hx = grid.world_to_cell(p + (r + 1e-7)[:, None] * u)
    return set((iy * grid.nx + ix).tolist()), set((hy * grid.nx + hx).tolist())


@pytest.mark.slow
def test_mapping_a_room_labels_the_crossed_cells(full):
    truth, grid, box = room(ny=40, nx=50, res=0.1, origin=(0.0, 0.0))
    truth[15:21, 20:26] = 1  # pillar [2.0, 2.6] x [1.5, 2.1]
    pillar = (2.0, 2.6, 1.5, 2.1)
    # Off the grid lines, so that no beam runs exactly along a cell edge (where the
    # oracle's floor rule and the slab test may disagree about touching a face).
    loop = np.array([[0.63, 0.61], [4.27, 0.61], [4.27, 3.33], [0.63, 3.33], [0.63, 0.61]])
    poses = poses_along(loop, step=0.3 if full else 0.6)
    sc = Scanner()
    scans = simulate_scans(truth, grid, poses, scanner=sc, seed=5)
    psi = occupancy_grid(grid, scans, poses)
    free, occ, unknown = partition(psi, PSI_TH)
    crossed_free, hit = set(), set()
    for q in poses:
        f, h = crossed_cells(grid, q, sc.beam_angles(), [box, pillar])
        crossed_free |= f
        hit |= h
    assert all(truth.ravel()[k] == 0 for k in crossed_free)  # the oracle agrees with truth
    assert all(truth.ravel()[k] == 1 for k in hit)
    seen = np.array(sorted(crossed_free | hit))
    t = truth.ravel()[seen].astype(bool)
    correct = np.where(t, occ.ravel()[seen], free.ravel()[seen])
    assert len(seen) > 1000
    assert correct.mean() >= 0.99
    # The pillar's inside (one cell or more behind its faces) is never seen: prior psi = 0.
    assert np.all(psi[16:20, 21:25] == 0.0)
    # Over the whole map (not only the crossed cells): at most 1 % of the labels are wrong.
    wrong = np.sum(occ & (truth == 0)) + np.sum(free & (truth == 1))
    assert wrong <= 0.01 * np.sum(free | occ)


def test_mapping_from_outside_the_grid():
    grid = Grid((30, 40), 0.1, (5.0, -1.0))
    truth = np.zeros(grid.shape, dtype=np.uint8)
    truth[10:20, 15:25] = 1  # a solid block in open space
    poses = poses_along(perimeter_waypoints(grid, margin=0.4), step=0.5)
    assert not grid.contains(poses[:, :2]).any()
    psi = occupancy_grid(grid, simulate_scans(truth, grid, poses, seed=9), poses)
    free, occ, unknown = partition(psi, PSI_TH)
    block = truth == 1
    ring = block.copy()
    ring[11:19, 16:24] = False  # the block's outer cells: seen from around it
    # Every free cell is visible from the loop, and every face cell of the block.
    assert np.mean(free[~block]) >= 0.99
    assert np.mean(occ[ring]) >= 0.99
    assert not np.any(occ & ~block) and not np.any(free & block)
    # The block's inside is never reached: it stays at the prior.
    assert np.all(psi[11:19, 16:24] == 0.0) and np.all(unknown[11:19, 16:24])


def test_subsampled_scan_keeps_every_kth_beam():
    scan = simulate_scan(np.zeros((4, 4)), Grid((4, 4)), (2.0, 2.0, 0.0), seed=0)
    sub = scan.subsample(4)
    np.testing.assert_allclose(sub.angles(), scan.angles()[::4], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(sub.ranges, scan.ranges[::4])


def test_two_robots_are_just_more_scans():
    truth, grid, _ = room(ny=20, nx=20, res=0.2, origin=(0.0, 0.0))
    a = np.array([[1.0, 1.0, 0.3], [2.0, 1.2, 1.0]])
    b = np.array([[3.0, 3.0, -2.0]])
    sa = simulate_scans(truth, grid, a, seed=1)
    sb = simulate_scans(truth, grid, b, seed=2)
    both = occupancy_grid(grid, sa + sb, np.vstack([a, b]))
    psi = np.zeros(grid.shape)
    for s, q in zip(sa + sb, np.vstack([a, b]), strict=True):
        update_log_odds(psi, grid, s, q)
    np.testing.assert_array_equal(both, psi)
    # Robot b alone sees cells robot a does not: the union has more known cells.
    only_a = occupancy_grid(grid, sa, a)
    assert np.count_nonzero(both) > np.count_nonzero(only_a)


def test_update_log_odds_rejects_bad_input():
    grid = Grid((4, 4))
    scan = one_beam(1.0)
    with pytest.raises(ValueError, match="psi"):
        update_log_odds(np.zeros((3, 4)), grid, scan, (0.5, 0.5, 0))
    with pytest.raises(ValueError, match="psi"):
        update_log_odds(np.zeros((4, 4), dtype=int), grid, scan, (0.5, 0.5, 0))
    with pytest.raises(ValueError, match="pose"):
        update_log_odds(np.zeros((4, 4)), grid, scan, (0.5, 0.5))
    with pytest.raises(ValueError, match="l_free"):
        InverseSensorModel(l_free=0.2)
    with pytest.raises(ValueError, match="range_max"):
        LaserScan(angle_min=0, angle_max=0, angle_increment=0.1, range_min=1.0, range_max=0.5,
                  ranges=[1.0])
    with pytest.raises(ValueError, match="truth"):
        simulate_scan(np.full((4, 4), 2), grid, (0.5, 0.5, 0))


def test_laser_scan_from_a_message_object():
    class Msg:
        angle_min, angle_max, angle_increment = -0.5, 0.5, 0.25
        range_min, range_max = 0.1, 4.0
        ranges = [1.0, float("inf"), 2.0, float("nan"), 0.05]

    scan = LaserScan.from_msg(Msg())
    np.testing.assert_allclose(scan.angles(), [-0.5, -0.25, 0.0, 0.25, 0.5])
    assert scan.valid().tolist() == [True, False, True, False, False]
    assert scan.no_return().tolist() == [False, True, False, False, False]


# --------------------------------------------------------------------------------------
# Log-odds and the partition of Sec. IV
# --------------------------------------------------------------------------------------


def test_log_odds_probability_conversions():
    psi = np.array([0.0, math.log(3.0), -math.log(3.0), 1000.0, -1000.0])
    np.testing.assert_allclose(log_odds_to_probability(psi), [0.5, 0.75, 0.25, 1.0, 0.0],
                               rtol=1e-15, atol=0)
    np.testing.assert_allclose(probability_to_log_odds([0.5, 0.75]), [0.0, math.log(3.0)])


def test_partition_matches_the_definition():
    psi = np.array([[-np.inf, -2.0, -1.0, -0.999, 0.0],
                    [0.5, 0.999, 1.0, 3.0, np.inf]])
    free, occ, unk = partition(psi, 1.0)
    assert free.tolist() == [[True, True, True, False, False], [False] * 5]
    assert occ.tolist() == [[False] * 5, [False, False, True, True, True]]
    assert unk.tolist() == [[False, False, False, True, True], [True, True, False, False, False]]
    assert np.all(free.astype(int) + occ + unk == 1)
    with pytest.raises(ValueError, match="psi_th"):
        partition(psi, 0.0)
    with pytest.raises(ValueError, match="psi"):
        partition([np.nan], 1.0)


# --------------------------------------------------------------------------------------
# Routes
# --------------------------------------------------------------------------------------


def test_poses_along_a_polyline():
    poses = poses_along([[0, 0], [2, 0], [2, 1]], step=0.8)
    # Segment 1 (length 2) in ceil(2/0.8) = 3 pieces, segment 2 (length 1) in 2 pieces.
    want_xy = [[0, 0], [2 / 3, 0], [4 / 3, 0], [2, 0], [2, 0.5], [2, 1]]
    np.testing.assert_allclose(poses[:, :2], want_xy, atol=1e-12)
    np.testing.assert_allclose(poses[:, 2], [0, 0, 0, np.pi / 2, np.pi / 2, np.pi / 2])
    step = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    assert step.max() <= 0.8
    with pytest.raises(ValueError, match="waypoints"):
        poses_along([[1, 1], [1, 1]], step=0.5)
    with pytest.raises(ValueError, match="step"):
        poses_along([[0, 0], [1, 1]], step=0.0)


def test_perimeter_loop_is_outside_the_grid_counter_clockwise():
    grid = Grid((10, 20), 0.5, (1.0, -2.0))
    w = perimeter_waypoints(grid, margin=0.3, start="lower-right")
    assert w.shape == (5, 2) and np.array_equal(w[0], w[-1])
    np.testing.assert_allclose(w[0], [1.0 + 10.0 + 0.3, -2.0 - 0.3])
    x, y = w[:-1, 0], w[:-1, 1]
    area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    assert area == pytest.approx((10.0 + 0.6) * (5.0 + 0.6))  # positive: counter-clockwise
    poses = poses_along(w, step=0.25)
    assert not grid.contains(poses[:, :2]).any()


# --------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------


def test_cli_fig13_route_enters_without_crossing_walls(tmp_path):
    maps = pytest.importorskip("seethrough.maps")
    from seethrough.cli import main
    from seethrough.rosmap import read_ros_map

    out = tmp_path / "fig13"
    assert main(["laser", "--map", "fig13", "--shape", "32", "32", "--resolution", "0.2",
                 "--step", "0.5", "--keep-deg", "60", "--out", str(out)]) == 0
    truth = maps.builtin_map("fig13", (32, 32))
    grid = Grid((32, 32), 0.2)
    poses = np.loadtxt(out / "poses.csv", delimiter=",", skiprows=1)
    inside = grid.contains(poses[:, :2])
    assert inside.any()  # the route goes in through the entrance
    iy, ix = grid.world_to_cell(poses[inside, :2])
    assert not truth[np.clip(iy, 0, 31), np.clip(ix, 0, 31)].any()  # never inside a wall
    occ, g = read_ros_map(out / "map.yaml")
    labelled = occ >= 0
    assert np.mean((occ[labelled] == 100) == (truth[labelled] == 1)) >= 0.99
    # Part of the structure is hidden from the laser (the paper's unknown region).
    assert np.sum(occ == -1) > 0.1 * grid.n


def test_cli_laser_writes_a_ros_map_that_agrees_with_the_truth(tmp_path, capsys):
    from seethrough.cli import main
    from seethrough.rosmap import read_ros_map, write_ros_map

    truth, grid, _ = room(ny=24, nx=30, res=0.1, origin=(-1.0, 2.0))
    truth[10:14, 12:16] = 1
    occ_in = np.where(truth == 1, 100, 0)
    write_ros_map(tmp_path / "truth.yaml", occ_in, grid)
    out = tmp_path / "out"
    args = ["laser", "--map", str(tmp_path / "truth.yaml"), "--no-perimeter",
            "--via", "-0.6", "2.4", "--via", "1.6", "2.4", "--via", "1.6", "4.0",
            "--via", "-0.6", "4.0", "--via", "-0.6", "2.4", "--step", "0.5", "--out", str(out)]
    assert main(args) == 0
    occ, g = read_ros_map(out / "map.yaml")
    assert g == grid
    labelled = occ >= 0
    agree = (occ[labelled] == 100) == (truth[labelled] == 1)
    assert labelled.sum() > 0.5 * grid.n  # most of the room is seen
    assert agree.mean() >= 0.99
    psi = np.load(out / "psi.npy")
    f, o, _ = partition(psi, PSI_TH)
    assert np.array_equal(occ == 0, f) and np.array_equal(occ == 100, o)
    assert (out / "laser.png").stat().st_size > 0
    # Refuses to overwrite without --force (the dispatcher reports it and returns 2).
    assert main(args) == 2
    assert "already exists" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["laser", "--help"])
    assert "examples:" in capsys.readouterr().out
