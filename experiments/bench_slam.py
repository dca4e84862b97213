"""Benchmark: RBPF grid SLAM cost per scan and memory (the SLAM issue's figures).

A 200×200 grid at 0.05 m (a 10 m room with five blocks), a loop trajectory
with drifting odometry, 683-beam scans; ``run`` returns one row per particle
count with seconds per scan, peak traced memory, trajectory RMSE against dead
reckoning, and the labelled-correct fraction of the SLAM map against the
known-pose map.  It also times integrating one scan into every particle's map
with :func:`seethrough.laser.update_log_odds` against the compiled kernel, side
by side.

``python -m experiments.bench_slam`` prints the table.
"""

from __future__ import annotations

import time
import tracemalloc

import numpy as np
import pandas as pd


def _room(n: int) -> np.ndarray:
    x = np.zeros((n, n), np.uint8)
    x[:3, :] = x[-3:, :] = x[:, :3] = x[:, -3:] = 1
    s = n / 200
    for a, b, c, d in [(50, 66, 50, 62), (125, 137, 110, 150), (75, 83, 100, 125),
                       (165, 185, 60, 66), (100, 104, 5, 35)]:
        x[int(a * s):int(b * s), int(c * s):int(d * s)] = 1
    return x


def run(*, particles: tuple[int, ...] = (30,), n: int = 200, resolution: float = 0.05,
        seed: int = 1) -> pd.DataFrame:
    """Measure SLAM on the benchmark room; one row per particle count."""
    from seethrough import Grid
    from seethrough.laser import (
        InverseSensorModel,
        occupancy_grid,
        partition,
        poses_along,
        update_log_odds,
    )
    from seethrough.odometry import OdometryNoise, simulate_run
    from seethrough.slam import SlamConfig, run_slam
    from seethrough.slam.maps import integrate_scans

    grid = Grid((n, n), resolution)
    truth = _room(n)
    side = n * resolution
    wp = np.array([[0.2, 0.2], [0.8, 0.2], [0.8, 0.8], [0.2, 0.8], [0.2, 0.2]]) * side
    poses = poses_along(wp, step=0.2)
    noise = OdometryNoise(a1=0.05, a2=0.01, a3=0.02, a4=0.005)
    scans, odo = simulate_run(truth, grid, poses, noise=noise, seed=seed)
    run_slam(scans[:3], odo[:3], grid, n_particles=2, seed=0)  # compile the kernels first
    known = occupancy_grid(grid, scans, poses)
    f, o, _ = partition(known)
    labelled = f | o

    def correct(psi: np.ndarray) -> float:
        pf, po, _ = partition(psi)
        return float((((pf & (truth == 0)) | (po & (truth == 1)))[labelled]).mean())

    def rmse(p: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.sum((p[:, :2] - poses[:, :2]) ** 2, 1))))

    rows = []
    for L in particles:
        cpu0 = time.process_time()
        tracemalloc.start()
        res = run_slam(scans, odo, grid, n_particles=L, seed=seed + 1,
                       config=SlamConfig(motion=noise))
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        cpu = time.process_time() - cpu0
        pool = np.zeros((L, n, n))
        ps = np.tile(poses[10], (L, 1))
        model = InverseSensorModel()
        t_lib, t_ker = [], []
        for _ in range(5):
            t0 = time.perf_counter()
            for i in range(L):
                update_log_odds(pool[i], grid, scans[10], ps[i], model=model)
            t1 = time.perf_counter()
            integrate_scans(pool, np.arange(L), grid, scans[10], ps, model)
            t_lib.append(t1 - t0)
            t_ker.append(time.perf_counter() - t1)
        rows.append({
            "grid": f"{n}x{n}", "resolution": resolution, "particles": L, "scans": len(scans),
            "seconds_per_scan_wall": res.info["seconds_per_scan"],
            "cpu_seconds_per_scan": cpu / max(len(scans) - 1, 1),
            "peak_traced_mib": peak / 2**20, "map_pool_mib": res.info["map_bytes"] / 2**20,
            "rmse_slam_m": rmse(res.poses), "rmse_dead_reckoning_m": rmse(odo),
            "labelled_correct_known": correct(known), "labelled_correct_slam": correct(res.psi),
            "map_update_library_s": float(np.median(t_lib)),
            "map_update_kernel_s": float(np.median(t_ker)),
            "map_update_ratio": float(np.median(t_lib) / np.median(t_ker)),
        })
    return pd.DataFrame(rows)


if __name__ == "__main__":
    pd.set_option("display.width", 200)
    print(run().T.to_string(header=False))
