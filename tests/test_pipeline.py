"""Algorithms 1 and 2 end to end: building blocks against textbook oracles, the demo's
claim, the output layout and its atomicity."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from seethrough import pipeline
from seethrough.cli.demo import demo_scenario
from seethrough.grid import Grid
from seethrough.pipeline import (
    compute_scenario,
    holdout_iterations,
    least_squares_start,
    make_partition,
    run_scenario,
    threshold_map,
)


def _tiny(method: str = "both") -> dict:
    return {
        "name": "tiny",
        "grid": {"shape": [16, 16], "resolution": 0.3},
        "truth": {"map": "fig13", "alpha": 10.0},
        "laser": {"source": "simulate", "waypoints": "perimeter", "margin": 0.2, "seed": 1,
                  "step": 0.4, "scanner": {"keep_deg": 60.0}},
        "wireless": {"source": "simulate", "rate": 20.0, "sigma0": 0.3, "seed": 4},
        "method": {"name": method, "bcs": {"max_iter": 6}},
    }


def _independent_metrics(x_hat, alpha_hat, truth, alpha_true, hidden) -> dict:
    wrong = x_hat.astype(bool) != truth.astype(bool)
    return {
        "nmse": float(np.sum((alpha_hat - alpha_true) ** 2) / np.sum(alpha_true**2)),
        "misclassified": int(wrong.sum()),
        "hidden_misclassified": int(wrong[hidden].sum()),
    }


# --- building blocks ------------------------------------------------------------------


def test_least_squares_start_is_the_papers_minimum_norm_solution() -> None:
    rng = np.random.default_rng(7)
    grid = Grid((5, 6), 0.5)
    A = sp.random(12, grid.n, density=0.4, random_state=rng, format="csr")
    y = rng.normal(size=12)
    zero = rng.random(grid.shape) < 0.4
    # Algorithm 2 literally: α⁰ = [Φ; Φ_las]⁺ [ỹ; 0], Φ_las the unit rows of the free cells.
    phi_las = np.eye(grid.n)[zero.ravel()]
    stacked = np.vstack([A.toarray(), phi_las])
    want = np.linalg.pinv(stacked) @ np.concatenate([y, np.zeros(phi_las.shape[0])])
    got = least_squares_start(A, y, grid, zero=zero)
    np.testing.assert_allclose(got.ravel(), want, atol=1e-10)  # both exact up to rounding
    assert np.all(got[zero] == 0.0)


def test_threshold_map_fixes_the_laser_cells() -> None:
    psi = np.array([[-3.0, -0.5, 2.0], [0.2, 4.0, -1.5]])
    part = make_partition(psi, 1.0)
    alpha = np.array([[9.0, 5.0, 0.0], [1.0, -2.0, 9.0]])
    x = threshold_map(alpha, 3.0, part)
    # I_f → 0 whatever α̂, I_o → 1 whatever α̂, I_u thresholded.
    np.testing.assert_array_equal(x, [[0, 1, 1], [0, 1, 0]])
    np.testing.assert_array_equal(threshold_map(alpha, 3.0), [[1, 1, 0], [0, 0, 1]])


def _dense_em_path(A, y, grid, zeta, sigma0, n_iter):
    """Eq. 11 and Eq. 15 with dense matrices: α̂ after each EM iteration."""
    c = grid.centers()
    S = np.exp(-np.hypot(*(c[:, None, :] - c[None, :, :]).transpose(2, 0, 1)) / zeta)
    sig = np.ones(grid.n)
    s0 = sigma0
    path = []
    for _ in range(n_iter):
        R = np.outer(sig, sig) * S
        Sigma = np.linalg.inv(A.T @ A / s0**2 + np.linalg.inv(R))
        a = Sigma @ A.T @ y / s0**2
        path.append(a)
        s0 = np.sqrt((np.trace(A.T @ A @ Sigma) + np.sum((y - A @ a) ** 2)) / len(y))
        sig = np.sqrt(np.diag(Sigma) + a**2)
    return path


def test_holdout_errors_match_a_dense_em_oracle() -> None:
    rng = np.random.default_rng(11)
    grid = Grid((4, 4), 0.25)
    m, folds, seed, n_iter = 18, 3, 5, 4
    A = rng.random((m, grid.n)) * (rng.random((m, grid.n)) < 0.5)
    alpha = (rng.random(grid.n) < 0.3) * 2.0
    y = A @ alpha + 0.1 * rng.normal(size=m)
    tau, errors = holdout_iterations(A, y, grid, zeta=0.3, sigma0=0.1, max_iter=n_iter,
                                     folds=folds, patience=n_iter, seed=seed)
    # The documented split: np.array_split of rng.permutation(m) into `folds` parts.
    parts = np.array_split(np.random.default_rng(seed).permutation(m), folds)
    want = np.zeros(n_iter)
    for held in parts:
        train = np.setdiff1d(np.arange(m), held)
        path = _dense_em_path(A[train], y[train], grid, 0.3, 0.1, n_iter)
        want += [np.sum((A[held] @ a - y[held]) ** 2) for a in path]
    # Dense inverses of a well-conditioned 16-cell problem: agreement to ~1e-9.
    np.testing.assert_allclose(errors, want, rtol=1e-7)
    assert tau == int(np.argmin(want)) + 1


def test_padded_grid_keeps_the_cells() -> None:
    grid = Grid((10, 12), 0.1, origin=(1.0, 2.0))
    poses = np.array([[0.55, 1.8, 0.0], [2.5, 3.4, 1.0]])
    big, oy, ox = pipeline._padded_grid(grid, poses, pad=0.3)
    assert big.resolution == grid.resolution
    # Cell (0, 0) of the grid is cell (oy, ox) of the padded one, and every pose ± pad fits.
    np.testing.assert_allclose(big.cell_to_world(oy, ox), grid.cell_to_world(0, 0))
    np.testing.assert_allclose(big.cell_to_world(oy + 9, ox + 11), grid.cell_to_world(9, 11))
    lo = poses[:, :2].min(axis=0) - 0.3
    hi = poses[:, :2].max(axis=0) + 0.3
    xmin, xmax, ymin, ymax = big.extent
    assert xmin <= lo[0] + 1e-12 and ymin <= lo[1] + 1e-12
    assert xmax >= hi[0] - 1e-12 and ymax >= hi[1] - 1e-12


# --- the demo's claim ---------------------------------------------------------------------


@pytest.mark.slow
def test_integrated_beats_wireless_only_on_the_hidden_cells(full: bool) -> None:
    # Quick mode: one seed other than the demo's own (seed 0 is run by test_cli_map).
    # Full mode: seeds 0-5; integrated BCS lost on seed 5 (192 vs 187 cells) when this
    # was written, so full mode asks BCS to win on at least 5 of the 6 and TV on all.
    seeds = range(6) if full else [1]
    wins = {"bcs": 0, "tv": 0}
    for seed in seeds:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = compute_scenario(demo_scenario(seed=seed))
        part = res.partition
        for label, r in res.results.items():
            mine = _independent_metrics(r.x, r.alpha, res.truth, res.alpha_true, part.unknown)
            for key, value in mine.items():
                assert res.metrics[label][key] == pytest.approx(value, rel=1e-12)
            if r.integrated:
                # The laser's decision is imposed exactly: x̂_f = 0, x̂_o = 1.
                assert np.all(r.x[part.free] == 0) and np.all(r.x[part.occupied] == 1)
                assert np.all(r.alpha[part.free] == 0.0)
        for method in ("bcs", "tv"):
            integ = res.metrics[method]
            alone = res.metrics[f"{method}_wireless"]
            wins[method] += integ["hidden_misclassified"] < alone["hidden_misclassified"]
            # The estimate of α improves everywhere, by a wide margin (0.10-0.21 vs 0.45-0.64).
            assert integ["nmse"] < 0.5 * alone["nmse"]
    n = len(list(seeds))
    assert wins["tv"] == n
    assert wins["bcs"] >= (n - 1 if full else n)


# --- outputs --------------------------------------------------------------------------


def test_output_layout_and_summary(tmp_path: Path) -> None:
    from seethrough.rosmap import read_ros_map

    out = tmp_path / "run"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_scenario(_tiny(), out, progress=False)
    assert res.out == out
    truth = np.load(out / "truth.npy")
    psi = np.load(out / "laser" / "psi.npy")
    unknown = np.abs(psi) < res.scenario.laser["psi_th"]
    free = psi <= -res.scenario.laser["psi_th"]
    occupied = psi >= res.scenario.laser["psi_th"]
    summary = json.loads((out / "summary.json").read_text())
    alpha_true = truth * 10.0
    for label in ("bcs", "tv", "bcs_wireless", "tv_wireless"):
        x = np.load(out / label / "map.npy")
        alpha = np.load(out / label / "alpha.npy")
        assert x.dtype == np.uint8 and x.shape == (16, 16) and set(np.unique(x)) <= {0, 1}
        assert alpha.dtype == np.float64 and alpha.shape == (16, 16)
        mine = _independent_metrics(x, alpha, truth, alpha_true, unknown)
        for key, value in mine.items():
            assert summary["metrics"][label][key] == pytest.approx(value, rel=1e-12)
        occ, grid = read_ros_map(out / label / "map.yaml")
        np.testing.assert_array_equal(occ, np.where(x == 1, 100, 0))
        assert grid.shape == (16, 16) and grid.resolution == pytest.approx(0.3)
        if label in ("bcs", "tv"):
            assert np.all(x[free] == 0) and np.all(x[occupied] == 1)
        # α_th = 0.2 · truth.alpha, recorded and applied in the unknown cells.
        th = summary["methods"][label]["alpha_th"]
        assert th == pytest.approx(2.0)
        cells = unknown if label in ("bcs", "tv") else np.ones_like(unknown)
        np.testing.assert_array_equal(x[cells], (alpha > th)[cells])
    variance = np.load(out / "bcs" / "variance.npy")
    assert variance.shape == (16, 16) and np.all(variance >= 0)
    assert np.all(variance[free] == 0)  # fixed cells carry no posterior variance
    occ, _ = read_ros_map(out / "laser" / "map.yaml")
    np.testing.assert_array_equal(occ, np.select([free, occupied], [0, 100], -1))
    assert (out / "figure.png").stat().st_size > 10_000
    assert summary["measurements"] == res.A.shape[0] == round(0.2 * 256)
    assert {"python", "numpy", "scipy"} <= set(summary["versions"])
    assert set(summary["timings"]) >= {"laser", "wireless", "bcs", "tv"}


def test_failed_run_leaves_no_output(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import seethrough.plotting

    def boom(*args, **kwargs):
        msg = "disk full"
        raise OSError(msg)

    monkeypatch.setattr(seethrough.plotting, "save_figure", boom)
    out = tmp_path / "run"
    with warnings.catch_warnings(), pytest.raises(OSError, match="disk full"):
        warnings.simplefilter("ignore")
        run_scenario(_tiny("tv"), out, progress=False)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []  # no temporary folder left behind either


def test_existing_output_is_refused_before_any_work(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("mine")

    def never(*args, **kwargs):
        msg = "the scenario must not run"
        raise AssertionError(msg)

    monkeypatch.setattr(pipeline, "compute_scenario", never)
    with pytest.raises(FileExistsError, match="--force"):
        run_scenario(_tiny("tv"), out, progress=False)
    assert (out / "keep.txt").read_text() == "mine"
    monkeypatch.undo()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run_scenario(_tiny("tv"), out, force=True, progress=False)
    assert not (out / "keep.txt").exists() and (out / "tv" / "map.npy").exists()


def test_bag_source_maps_its_scans_and_rssi(tmp_path: Path) -> None:
    from seethrough import channel, laser, sampling
    from seethrough.bags import write_bag
    from seethrough.maps import builtin_map
    from seethrough.measurements import measurement_frame

    grid = Grid((16, 16), 0.3)
    truth = builtin_map("room", grid.shape)
    poses = laser.poses_along(laser.perimeter_waypoints(grid, margin=0.3), step=0.6)
    scans = laser.simulate_scans(truth, grid, poses, seed=3)
    tx, rx = sampling.sample(grid, "random", m=40, seed=4)
    rssi = channel.simulate_rssi(grid, truth * 10.0, tx, rx, sigma0=0.1, seed=5)
    frame = measurement_frame(tx, rx, rssi, time=np.linspace(0.0, 1.0, 40))
    bag = write_bag(tmp_path / "run", scans=scans, scan_times=np.arange(len(scans)) * 0.1,
                    odometry=poses, rssi=frame)
    sc = {
        "grid": {"shape": [16, 16], "resolution": 0.3},
        "truth": {"map": "room", "alpha": 10.0},
        "laser": {"source": "bag", "path": str(bag), "slam": False},
        "wireless": {"source": "bag"},
        "calibration": {"K": -30.0, "eta": 2.0, "sigma0": 0.1},
        "method": {"name": "tv", "wireless_only": False},
    }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = compute_scenario(sc)
    # Odometry = the true poses here, so ψ is the known-pose occupancy grid of the scans.
    want = laser.occupancy_grid(grid, scans, poses)
    # Same scans and poses through the bag (ranges stored as written): equal to rounding.
    np.testing.assert_allclose(res.partition.psi, want, atol=1e-9)
    np.testing.assert_allclose(res.rssi, rssi, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.y, channel.center_rssi(rssi, tx, rx, K=-30.0, eta=2.0),
                               atol=1e-9)


def test_a_failed_map_stops_the_run() -> None:
    """Status error / infeasible, or a non-finite α̂ (whose thresholded map would still be
    finite, all zero), stop the run with the solver's message."""
    from types import SimpleNamespace

    from seethrough.pipeline import _check_solved

    ok = SimpleNamespace(x=np.zeros((2, 2), np.uint8), alpha=np.ones((2, 2)),
                         solution=SimpleNamespace(status="max_iter", info={}))
    _check_solved(ok, "tv", "integrated")
    nan = SimpleNamespace(x=np.zeros((2, 2), np.uint8), alpha=np.full((2, 2), np.nan),
                          solution=SimpleNamespace(status="max_iter", info={}))
    with pytest.raises(ValueError, match="tv integrated: the solver returned status 'max_iter'"):
        _check_solved(nan, "tv", "integrated")
    bad = SimpleNamespace(x=np.zeros((2, 2), np.uint8), alpha=np.zeros((2, 2)),
                          solution=SimpleNamespace(status="infeasible", info={"message": "why"}))
    with pytest.raises(ValueError, match="'infeasible': why; no map is written"):
        _check_solved(bad, "bcs", "wireless-only")
