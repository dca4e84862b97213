"""Odometry motion model and RBPF grid SLAM (Sec. III of the paper, Eqs. 5-7).

References: closed-form moments of the odometry motion model (Thrun et al.,
Table 5.6), hand computations for the weight arithmetic (steps 2-4), the
laser module's update_log_odds for the particle maps, and, end to end, the
known-pose map of the same scans and the true trajectory.
"""

from __future__ import annotations

import numpy as np
import pytest

from seethrough import Grid
from seethrough.laser import (
    InverseSensorModel,
    Scanner,
    occupancy_grid,
    partition,
    poses_along,
    simulate_scan,
    update_log_odds,
)
from seethrough.odometry import (
    OdometryNoise,
    integrate_odometry,
    motion_increments,
    motion_moments,
    sample_motion,
    simulate_odometry,
    simulate_run,
)
from seethrough.slam import (
    SlamConfig,
    effective_sample_size,
    mix_log_odds,
    normalize_log_weights,
    run_slam,
    systematic_resample,
)
from seethrough.slam.filter import _moments_from_kernel
from seethrough.slam.likelihood import DistanceField, SurfaceModel
from seethrough.slam.maps import MapPool, integrate_scans

# --------------------------------------------------------------------------- odometry


def test_increments_by_hand_and_dead_reckoning_round_trip() -> None:
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, np.pi / 2], [1.0, 1.0, np.pi]])
    u = motion_increments(poses)
    # (0,0,0) -> (1,1,π/2): turn π/4, drive √2, turn π/4; then a pure rotation by π/2.
    np.testing.assert_allclose(u, [[np.pi / 4, np.sqrt(2), np.pi / 4], [0.0, 0.0, np.pi / 2]],
                               atol=1e-15)
    rng = np.random.default_rng(0)
    walk = np.column_stack([np.cumsum(rng.normal(size=(50, 2)), axis=0),
                            rng.uniform(-np.pi, np.pi, 50)])
    back = integrate_odometry(motion_increments(walk), start=walk[0])
    np.testing.assert_allclose(back, walk, atol=1e-12)  # cumulative sums of 50 steps


def test_sample_motion_moments_match_closed_form() -> None:
    noise = OdometryNoise(a1=0.1, a2=0.05, a3=0.1, a4=0.02)
    pose = np.array([1.0, 2.0, 0.3])
    u = np.array([0.4, 0.5, -0.2])
    n = 200_000
    rng = np.random.default_rng(1)
    draws = sample_motion(np.tile(pose, (n, 1)), u, noise, rng)
    draws[:, 2] = pose[2] + np.angle(np.exp(1j * (draws[:, 2] - pose[2])))  # unwrap near θ
    mean, cov = motion_moments(pose, u, noise)
    # Standard errors of a sample mean and of a sample covariance (Gaussian approximation
    # of the fourth moments), times 5: a false alarm has probability below 1e-5 per entry.
    se_mean = np.sqrt(np.diag(cov) / n)
    np.testing.assert_array_less(np.abs(draws.mean(axis=0) - mean), 5 * se_mean)
    d = np.sqrt(np.diag(cov))
    se_cov = np.sqrt((np.outer(d, d) ** 2 + cov**2) / n)
    np.testing.assert_array_less(np.abs(np.cov(draws.T) - cov), 5 * se_cov)


def test_motion_moments_by_hand() -> None:
    # Straight drive along x with only translation noise: x' ~ N(x + δ, a3 δ²).
    mean, cov = motion_moments([0.0, 0.0, 0.0], [0.0, 2.0, 0.0], OdometryNoise(
        a1=0.0, a2=0.0, a3=0.01, a4=0.0))
    np.testing.assert_allclose(mean, [2.0, 0.0, 0.0])
    np.testing.assert_allclose(cov, np.diag([0.04, 0.0, 0.0]), atol=1e-15)


def test_simulated_odometry_noise_follows_the_model() -> None:
    # A straight run of 4000 steps of 0.1 m: the odometer's increments differ from the
    # true ones by zero-mean noise of variance a3 δ² (translation) and a2 δ² (rotations).
    # (a3 keeps the noisy translation positive, 5 σ away: a negative one would be read
    # back as a half turn.)
    noise = OdometryNoise(a1=0.0, a2=0.04, a3=0.04, a4=0.0)
    truth = np.column_stack([np.arange(4001) * 0.1, np.zeros(4001), np.zeros(4001)])
    odo = simulate_odometry(truth, noise=noise, seed=2)
    err = motion_increments(odo) - motion_increments(truth)
    err[:, [0, 2]] = np.angle(np.exp(1j * err[:, [0, 2]]))
    var = np.array([0.04, 0.04, 0.04]) * 0.01
    # Sample variance of 4000 Gaussian draws: relative standard error √(2/4000) ≈ 2.2 %.
    np.testing.assert_allclose(err.var(axis=0), var, rtol=5 * np.sqrt(2 / 4000))
    np.testing.assert_array_equal(simulate_odometry(truth, noise=OdometryNoise.none()), truth)


# --------------------------------------------------------------------------- weights


def test_weights_neff_and_systematic_resampling_by_hand() -> None:
    log_w = np.log([1.0, 2.0, 3.0, 4.0]) + 1000.0  # would overflow without log-sum-exp
    w = normalize_log_weights(log_w)
    np.testing.assert_allclose(w, [0.1, 0.2, 0.3, 0.4], rtol=1e-12)  # ulp of 1000: 1.1e-13
    # 1 / (0.01 + 0.04 + 0.09 + 0.16) = 1 / 0.3.
    assert effective_sample_size(w) == pytest.approx(10 / 3, rel=1e-14)
    assert effective_sample_size(np.full(5, 0.2)) == pytest.approx(5.0, rel=1e-14)
    # Pointers (u + i)/4 on the cumulative weights 0.1, 0.3, 0.6, 1.0.
    assert systematic_resample(w, offset=0.5).tolist() == [1, 2, 3, 3]  # .125 .375 .625 .875
    assert systematic_resample(w, offset=0.0).tolist() == [0, 1, 2, 3]  # 0 .25 .5 .75
    assert systematic_resample([0.0, 1.0, 0.0], offset=0.99).tolist() == [1, 1, 1]


def test_systematic_resampling_counts_are_floor_or_ceil() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        w = rng.dirichlet(np.full(30, 0.3))
        counts = np.bincount(systematic_resample(w, seed=rng), minlength=30)
        assert counts.sum() == 30
        assert np.all((counts == np.floor(30 * w)) | (counts == np.ceil(30 * w)))


def test_mixture_of_particle_maps_by_hand() -> None:
    psis = np.stack([np.full((2, 2), np.log(9.0)), np.zeros((2, 2))])  # p = 0.9 and 0.5
    # 0.25 * 0.9 + 0.75 * 0.5 = 0.6, log-odds log(0.6 / 0.4).
    np.testing.assert_allclose(mix_log_odds(psis, [0.25, 0.75]), np.log(1.5), rtol=1e-14)
    saturated = np.stack([np.full((1, 1), 800.0), np.full((1, 1), -800.0)])
    np.testing.assert_allclose(mix_log_odds(saturated, [0.5, 0.5]), 0.0, atol=1e-12)


def test_proposal_moments_from_kernel_by_hand() -> None:
    # Two kernel poses carry the target, in the ratio 1:3 (log 1 and log 3).
    offsets = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.1]])
    log_t = np.log(np.array([[1e-300, 1.0, 3.0]]))
    mean, cov, lse = _moments_from_kernel(log_t, offsets, np.zeros(3))
    np.testing.assert_allclose(mean[0], [0.25, 1.5, 0.075], rtol=1e-12)
    dev = offsets[1:] - mean[0]
    want = 0.25 * np.outer(dev[0], dev[0]) + 0.75 * np.outer(dev[1], dev[1])
    np.testing.assert_allclose(cov[0], want, rtol=1e-12, atol=1e-15)
    assert lse[0] == pytest.approx(np.log(4.0), rel=1e-12)


# --------------------------------------------------------------------------- maps and model


def test_particle_map_update_equals_laser_update_log_odds() -> None:
    rng = np.random.default_rng(4)
    for shape, res, origin in [((40, 60), 0.1, (0.0, 0.0)), ((33, 21), 0.25, (-1.3, 0.7))]:
        grid = Grid(shape, res, origin)
        truth = (rng.random(shape) < 0.05).astype(np.uint8)
        truth[[0, -1], :] = truth[:, [0, -1]] = 1
        model = InverseSensorModel()
        for k in range(6):
            # Poses inside and outside the grid; heavy range noise for short/long readings.
            pose = np.array([origin[0] + rng.uniform(-0.5, grid.width + 0.5),
                             origin[1] + rng.uniform(-0.5, grid.height + 0.5),
                             rng.uniform(-np.pi, np.pi)])
            scan = simulate_scan(truth, grid, pose, seed=k, scanner=Scanner(noise_std=0.05))
            psi = rng.normal(size=shape)
            want = update_log_odds(psi.copy(), grid, scan, pose, model=model)
            pool = np.stack([psi, psi])
            integrate_scans(pool, np.array([1]), grid, scan, pose[None], model)
            np.testing.assert_array_equal(pool[1], want)
            np.testing.assert_array_equal(pool[0], psi)


def test_map_pool_copy_on_write() -> None:
    grid = Grid((30, 30), 0.1)
    truth = np.zeros((30, 30), dtype=np.uint8)
    truth[[0, -1], :] = truth[:, [0, -1]] = 1
    model = InverseSensorModel()
    poses = np.array([[1.5, 1.5, 0.0], [1.0, 2.0, 1.0], [2.0, 1.0, -2.0]])
    scans = [simulate_scan(truth, grid, p, seed=i) for i, p in enumerate(poses)]
    pool = MapPool(3, grid.shape)
    pool.update(grid, scans[0], poses[[0, 0, 0]], np.zeros(3, dtype=np.int64), model)
    assert pool.live().tolist() == [0]  # one map shared by all three particles
    pool.update(grid, scans[1], poses[[1, 2, 1]], np.arange(3), model)
    base = update_log_odds(np.zeros(grid.shape), grid, scans[0], poses[0], model=model)
    for i, p in enumerate(poses[[1, 2, 1]]):
        want = update_log_odds(base.copy(), grid, scans[1], p, model=model)
        np.testing.assert_array_equal(pool.maps[pool.slot[i]], want)
    assert pool.copies == 2 and pool.live().size == 3
    pool.resample(np.array([2, 2, 0]))
    assert pool.live().size == 2  # resampling copies slot numbers, not maps


def test_likelihood_models_by_hand() -> None:
    grid = Grid((10, 10), 0.1)
    psi = np.zeros((1, 10, 10))
    psi[0, 5, 5] = 1.0  # one obstacle cell, centre (0.55, 0.55)
    sigma, z_hit, z_rand, r_max = 0.1, 0.9, 0.1, 4.0
    field = DistanceField(psi, grid, sigma_hit=sigma, z_hit=z_hit, z_rand=z_rand,
                          range_max=r_max, occupied_log_odds=0.0, shift=0.0)
    # From (0.15, 0.55) facing +x, a beam of 0.4 m ends on the centre (d = 0) and one of
    # 0.1 m ends on the centre of cell (5, 2), 0.3 m away (d = 3 σ).
    pose = np.array([[[0.15, 0.55, 0.0]]])
    dirs = np.array([[1.0, 0.0], [1.0, 0.0]])
    norm = z_hit / (np.sqrt(2 * np.pi) * sigma)
    want = np.log(norm + z_rand / r_max) + np.log(norm * np.exp(-4.5) + z_rand / r_max)
    score, frac = field.score(np.array([0]), pose, dirs, np.array([0.4, 0.1]))
    assert score[0, 0] == pytest.approx(want, rel=1e-12)
    assert frac[0, 0] == 0.5  # only the first beam is within 2 σ of the obstacle
    # Surface model: the cell's mean end point is (0.50, 0.58); a reading ending at
    # (0.53, 0.55) is 0.03 m from the surface along the normal (1, 0) and
    # √(0.03² + 0.03²) from the point.
    pool = MapPool(1, grid.shape)
    pool.maps[:] = psi
    pool.hit_sum[0, 5, 5] = [1.0, 1.16]
    pool.hit_n[0, 5, 5] = 2
    surface = SurfaceModel(pool, grid, sigma_hit=sigma, z_hit=z_hit, z_rand=z_rand,
                           range_max=r_max, occupied_log_odds=0.0, window=1)
    pose = np.array([[[0.25, 0.55, 0.0]]])
    r = np.array([0.28])
    along = surface.score(np.array([0]), pose, dirs[:1], r, np.array([[1.0, 0.0]]))[0]
    euclid = surface.score(np.array([0]), pose, dirs[:1], r, np.zeros((1, 2)))[0]
    assert along[0, 0] == pytest.approx(np.log(norm * np.exp(-0.5 * 0.09) + z_rand / r_max))
    assert euclid[0, 0] == pytest.approx(np.log(norm * np.exp(-0.5 * 0.18) + z_rand / r_max))


# --------------------------------------------------------------------------- end to end


def _room() -> np.ndarray:
    """An 8 m × 8 m room at 0.1 m with four obstacles off the loop driven below."""
    x = np.zeros((80, 80), dtype=np.uint8)
    x[:2, :] = x[-2:, :] = x[:, :2] = x[:, -2:] = 1
    x[20:28, 20:26] = 1
    x[50:56, 45:60] = 1
    x[30:34, 40:50] = 1
    x[68:76, 25:28] = 1
    return x


def _labelled_correct(psi: np.ndarray, truth: np.ndarray, cells: np.ndarray) -> float:
    free, occupied, _ = partition(psi)
    correct = (free & (truth == 0)) | (occupied & (truth == 1))
    return float(correct[cells].mean())


@pytest.mark.slow
def test_slam_map_and_trajectory_against_known_poses(full) -> None:
    grid = Grid((80, 80), 0.1)
    truth = _room()
    loop = [[1.5, 1.5], [6.5, 1.5], [6.5, 6.5], [1.5, 6.5], [1.5, 1.5], [4.0, 1.5]]
    poses = poses_along(loop, step=0.2)  # 114 poses, a closed loop and a bit more
    # A poor odometer: 13° standard deviation on a 90° turn, 6° per metre of heading
    # drift, 14 % of the distance; dead reckoning ends up metres off.  (Over ten seeds of
    # this scene the SLAM map stays within 1.5 points and 2 cm RMSE.)
    noise = OdometryNoise(a1=0.02, a2=0.01, a3=0.02, a4=0.005)
    scans, odometry = simulate_run(truth, grid, poses, noise=noise, seed=11)
    known = occupancy_grid(grid, scans, poses)
    free, occupied, _ = partition(known)
    cells = free | occupied
    result = run_slam(scans, odometry, grid, n_particles=30 if full else 8, seed=12,
                      config=SlamConfig(motion=noise))
    acc_known = _labelled_correct(known, truth, cells)
    acc_slam = _labelled_correct(result.psi, truth, cells)
    # The claim of the issue: the SLAM map labels the cells the known-pose map labels
    # within 2 percentage points of its accuracy against the truth.
    assert acc_slam >= acc_known - 0.02, (acc_known, acc_slam)
    rmse = lambda p: np.sqrt(np.mean(np.sum((p[:, :2] - poses[:, :2]) ** 2, axis=1)))  # noqa: E731
    # Dead reckoning drifts by about a metre here; SLAM stays within a few centimetres.
    assert rmse(result.poses) < 0.5 * rmse(odometry), (rmse(result.poses), rmse(odometry))
    assert rmse(result.poses) < 0.05
    assert result.psi.shape == grid.shape and result.poses.shape == poses.shape
    np.testing.assert_allclose(result.weights.sum(), 1.0, rtol=1e-12)
    assert np.all((result.n_eff >= 1.0 - 1e-9) & (result.n_eff <= result.weights.size + 1e-9))


def test_slam_depends_only_on_the_seed() -> None:
    grid = Grid((40, 40), 0.1)
    truth = np.zeros((40, 40), dtype=np.uint8)
    truth[[0, -1], :] = truth[:, [0, -1]] = 1
    truth[10:14, 20:24] = 1
    poses = poses_along([[1.0, 1.0], [3.0, 1.0], [3.0, 3.0]], step=0.25)
    scans, odometry = simulate_run(truth, grid, poses, seed=5)
    a = run_slam(scans, odometry, grid, n_particles=5, seed=7)
    b = run_slam(scans, odometry, grid, n_particles=5, seed=7)
    np.testing.assert_array_equal(a.psi, b.psi)
    np.testing.assert_array_equal(a.trajectories, b.trajectories)
    np.testing.assert_array_equal(a.n_eff, b.n_eff)
    c = run_slam(scans, odometry, grid, n_particles=5, seed=8)
    assert not np.array_equal(a.trajectories, c.trajectories)


def test_run_slam_rejects_bad_input() -> None:
    grid = Grid((20, 20), 0.1)
    scan = simulate_scan(np.zeros((20, 20), dtype=np.uint8), grid, (1.0, 1.0, 0.0), seed=0)
    with pytest.raises(ValueError, match=r"odometry: expected an array of shape \(2, 3\)"):
        run_slam([scan, scan], np.zeros((3, 3)), grid)
    with pytest.raises(ValueError, match="grid: expected a seethrough.Grid"):
        run_slam([scan], np.zeros((1, 3)), (20, 20))
    with pytest.raises(ValueError, match=r"scans\[1\]: expected a seethrough.laser.LaserScan"):
        run_slam([scan, "scan"], np.zeros((2, 3)), grid)
    with pytest.raises(ValueError, match="config.resample_threshold"):
        SlamConfig(resample_threshold=1.5)


def test_slam_outside_a_structure_is_no_worse_than_dead_reckoning() -> None:
    # The demo's shape (seethrough demo --slam): the fig13 structure on 48 x 48 cells of
    # 0.1 m, the robot 0.15 m outside the grid along two of its sides (one corner), the
    # laser kept within ±60°, odometry with the default noise.  The scans see one wall at
    # a grazing angle, which does not pin the pose along the wall; the map is padded to
    # hold the route as the pipeline does.  Reference: dead reckoning of the same
    # odometry and the known-pose map of the same scans.
    from seethrough.laser import perimeter_waypoints
    from seethrough.maps import builtin_map

    grid = Grid((48, 48), 0.1)
    truth = builtin_map("fig13", shape=(48, 48))
    poses = poses_along(perimeter_waypoints(grid, margin=0.15, start="lower-right")[:3],
                        step=0.2)
    big = Grid((78, 78), 0.1, origin=(-1.5, -1.5))
    noise = OdometryNoise()
    rmse = lambda p: np.sqrt(np.mean(np.sum((p[:, :2] - poses[:, :2]) ** 2, axis=1)))  # noqa: E731
    err_slam, err_odo, acc_slam, acc_known = [], [], [], []
    for seed in range(6):
        scans, odometry = simulate_run(truth, grid, poses, scanner=Scanner(keep_deg=60.0),
                                       noise=noise, seed=seed)
        dead = integrate_odometry(motion_increments(odometry), start=poses[0])
        result = run_slam(scans, odometry, big, n_particles=8, seed=100 + seed,
                          config=SlamConfig(motion=noise), start=poses[0])
        known = occupancy_grid(big, scans, poses)
        free, occupied, _ = partition(known)
        cells = free | occupied
        big_truth = np.zeros(big.shape, dtype=np.uint8)
        big_truth[15:63, 15:63] = truth
        err_slam.append(rmse(result.poses))
        err_odo.append(rmse(dead))
        acc_slam.append(_labelled_correct(result.psi, big_truth, cells))
        acc_known.append(_labelled_correct(known, big_truth, cells))
    # Averaged over seeds: single runs of this exploration (each wall is new to the map,
    # no loop to close) scatter by tens of centimetres either way.  Before the matcher
    # kept the motion prior and rejected far matches, SLAM was about 4x worse than dead
    # reckoning here (it slid along the wall and rotated new walls onto mapped ones).
    assert np.mean(err_slam) <= np.mean(err_odo), (err_slam, err_odo)
    # The SLAM map labels the known-pose map's cells within 3 points of its accuracy.
    assert np.mean(acc_slam) >= np.mean(acc_known) - 0.03, (acc_slam, acc_known)
