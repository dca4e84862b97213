"""The paper's experiments in quick mode: tables, metrics and claims checked independently.

Each experiment of :mod:`experiments.paper` / :mod:`experiments.verification` runs
through the runner in its quick grid (16 × 16 or 32 × 32 maps, capped iterations).
The figures in the rows are recomputed here from the saved α̂ / x̂ maps and the truth
(written out by hand from the definitions), from an independent re-run of the
documented data recipe, or from an independent implementation (TV value of
``formulations``, a dense textbook BCS objective).
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pandas as pd
import pytest

from experiments import paper, reproduction, verification
from experiments.registry import get
from experiments.runner import run_experiment
from seethrough.solution import STATUSES

REQUIRED = ("experiment", "map", "method", "sampling", "rate", "sigma0", "seed", "nmse_alpha",
            "nmse_binary", "misclassified", "hidden_misclassified", "solve_time", "n_iter",
            "status")
RECONSTRUCTIONS = ("fig4_5_reconstructions", "fig6_noiseless", "fig6_noise", "fig7_noisy")


def _nmse(estimate: np.ndarray, truth: np.ndarray) -> float:
    return float(((estimate - truth) ** 2).sum() / (truth ** 2).sum())


def test_binary_metrics_hand_computed() -> None:
    alpha = np.array([[0.0, 1.0], [1.0, 0.0]])
    alpha_hat = np.array([[0.1, 0.9], [0.3, 0.25]])
    out = paper.binary_metrics(alpha_hat, alpha, alpha, alpha_th=0.2,
                               hidden=np.array([[True, True], [False, False]]))
    # ‖α̂ − α‖² = 0.01 + 0.01 + 0.49 + 0.0625 = 0.5725 over ‖α‖² = 2.
    assert out["nmse_alpha"] == pytest.approx(0.28625, rel=1e-12)
    # x̂ = [[0, 1], [1, 1]]: one wrong cell (bottom right) of ‖x‖² = 2, outside the hidden rows.
    assert out["nmse_binary"] == 0.5
    assert out["misclassified"] == 1
    assert out["hidden_misclassified"] == 0


def _params(row: pd.Series) -> dict:
    return {"size": int(row["size"]), "rate": float(row["rate"]), "sigma0": float(row["sigma0"]),
            "method": row["method"], "sampling": row["sampling"],
            "bcs_stopping": row["bcs_stopping"]}


@pytest.mark.parametrize("name", RECONSTRUCTIONS)
def test_reconstruction_experiment_quick(name, tmp_path, monkeypatch) -> None:
    monkeypatch.setenv(paper.ARRAYS_ENV, str(tmp_path))
    exp = get(name)
    df = run_experiment(name, quick=True, progress=False)
    assert len(df) == len(exp.points(quick=True)) * exp.quick_trials  # one row per task
    assert set(REQUIRED) <= set(df.columns)
    assert df["status"].isin(STATUSES).all()
    assert set(df["method"]) == {"tv", "bcs"} and set(df["sampling"]) == {"coordinated",
                                                                           "random"}
    # The quick caps hold: BCS ≤ 10 EM iterations, TV ≤ 300 ADMM iterations.
    assert (df.loc[df["method"] == "bcs", "n_iter"] <= 10).all()
    assert (df.loc[df["method"] == "tv", "n_iter"] <= 300).all()
    from seethrough.maps import builtin_map

    for _, row in df.iterrows():
        x = builtin_map("fig13", (int(row["size"]),) * 2).astype(float)
        path = tmp_path / name / f"{paper.array_name(int(row['seed']), _params(row))}.npz"
        with np.load(path) as saved:
            alpha_hat = saved["alpha_hat"]
        x_hat = (alpha_hat > 0.2).astype(float)  # α_th = 0.2 (Sec. VI)
        # The CSV keeps 17 significant digits: equal to rounding.
        assert row["nmse_alpha"] == pytest.approx(_nmse(alpha_hat, x), rel=1e-12)
        assert row["nmse_binary"] == pytest.approx(_nmse(x_hat, x), rel=1e-12)
        assert row["misclassified"] == int((x_hat != x).sum())
        assert math.isnan(row["hidden_misclassified"])  # no laser: no hidden part
        m_expected = int(np.floor(row["rate"] / 100 * x.size + 0.5))
        assert row["m"] == m_expected


def test_reconstruction_rerun_from_documented_recipe(tmp_path, monkeypatch) -> None:
    """Rebuild a trial's data from its seed as the module docstring says, solve, compare."""
    from seethrough import Grid, channel, pipeline, sampling
    from seethrough.maps import builtin_map
    from seethrough.rays import ray_matrix

    monkeypatch.setenv(paper.ARRAYS_ENV, str(tmp_path))
    df = run_experiment("fig7_noisy", quick=True, progress=False)
    row = df[(df["method"] == "tv") & (df["sampling"] == "random")].iloc[0]
    size, sigma0 = int(row["size"]), float(row["sigma0"])
    grid = Grid(shape=(size, size))
    alpha = builtin_map("fig13", (size, size)).astype(float)
    pairs, noise, folds = np.random.SeedSequence(int(row["seed"])).spawn(3)
    tx, rx = sampling.sample(grid, "random", rate=float(row["rate"]),
                             seed=np.random.default_rng(pairs))
    rssi = channel.simulate_rssi(grid, alpha, tx, rx, sigma0=sigma0,
                                 seed=np.random.default_rng(noise))
    y = channel.center_rssi(rssi, tx, rx)
    with warnings.catch_warnings():  # the capped solver may stop at max_iter and say so
        warnings.simplefilter("ignore")
        res = pipeline.algorithm2(ray_matrix(grid, tx, rx), y, grid, None, sigma0=sigma0,
                                  constraint="ball", max_iter=300)
    with np.load(tmp_path / "fig7_noisy" / f"{paper.array_name(int(row['seed']), _params(row))}"
                 ".npz") as saved:
        # Same data, same deterministic solver: the same α̂ to rounding.
        np.testing.assert_allclose(res.alpha, saved["alpha_hat"], rtol=0, atol=1e-12)
    assert row["nmse_alpha"] == pytest.approx(_nmse(res.alpha, alpha), rel=1e-9)
    # BCS on the same data: hold-out folds from the third child seed, EM capped at 10.
    brow = df[(df["method"] == "bcs") & (df["sampling"] == "random")].iloc[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bres = pipeline.algorithm1(ray_matrix(grid, tx, rx), y, grid, None, zeta=0.2,
                                   sigma0=sigma0, max_iter=10, stopping="holdout",
                                   seed=np.random.default_rng(folds))
    assert brow["nmse_alpha"] == pytest.approx(_nmse(bres.alpha, alpha), rel=1e-9)
    assert brow["n_iter"] == bres.solution.n_iter


def test_fig13_quick(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv(paper.ARRAYS_ENV, str(tmp_path))
    df = run_experiment("fig13_integrated", quick=True, progress=False)
    assert set(REQUIRED) <= set(df.columns)
    assert df["status"].isin(STATUSES).all()
    assert sorted(zip(df["method"], df["mapping"], strict=True)) == sorted(
        [("laser", "laser_only"), ("bcs", "integrated"), ("tv", "integrated"),
         ("bcs", "wireless_only"), ("tv", "wireless_only")])
    assert (df["m"] == 61).all()  # 6 % of 32 × 32 = 61.44 → 61 measurements
    row0 = df.iloc[0]
    params = {"size": int(row0["size"]), "rate": float(row0["rate"]),
              "sigma0": float(row0["sigma0"]), "sampling": row0["sampling"]}
    with np.load(tmp_path / "fig13_integrated" / f"{paper.array_name(int(row0['seed']), params)}"
                 ".npz") as saved:
        arr = {k: saved[k] for k in saved.files}
    x, hidden = arr["truth"].astype(float), arr["unknown"].astype(bool)
    assert int(hidden.sum()) == int(row0["unknown_cells"])
    maps = {("laser", "laser_only"): arr["occupied"].astype(float)}
    for label in ("bcs", "tv", "bcs_wireless", "tv_wireless"):
        key = (label.split("_")[0], "wireless_only" if "wireless" in label else "integrated")
        maps[key] = arr[f"x__{label}"].astype(float)
    for _, row in df.iterrows():
        x_hat = maps[(row["method"], row["mapping"])]
        assert row["misclassified"] == int((x_hat != x).sum())
        assert row["hidden_misclassified"] == int(((x_hat != x) & hidden).sum())
        assert row["nmse_binary"] == pytest.approx(_nmse(x_hat, x), rel=1e-12)
        if row["mapping"] == "integrated":
            # Algorithms 1 and 2 keep the laser's decisions outside I_u.
            outside = ~hidden
            np.testing.assert_array_equal(x_hat[outside], maps[("laser", "laser_only")][outside])


def test_bcs_objective_matches_dense_textbook_formula() -> None:
    """Eq. 11's objective with R⁻¹ formed explicitly (a dense textbook evaluation)."""
    from seethrough import Grid

    rng = np.random.default_rng(11)
    grid = Grid(shape=(4, 5))
    A = rng.uniform(0, 1, (6, grid.n))
    b = rng.normal(size=6)
    alpha = rng.normal(size=grid.shape)
    zero = np.zeros(grid.shape, bool)
    zero[0, :2] = True
    zeta, sigma, sigma0 = 1.3, 0.7, 0.4
    centres = np.array([(ix + 0.5, iy + 0.5) for iy in range(4) for ix in range(5)])
    keep = ~zero.ravel()
    d = np.linalg.norm(centres[keep][:, None] - centres[keep][None], axis=2)
    R = sigma**2 * np.exp(-d / zeta)
    a = alpha.ravel().copy()
    a[~keep] = 0.0
    expected = (np.sum((b - A @ a) ** 2) / (2 * sigma0**2)
                + 0.5 * a[keep] @ np.linalg.solve(R, a[keep]))
    got = verification.bcs_objective(A, b, grid, a.reshape(grid.shape), zeta=zeta, sigma=sigma,
                                     sigma0=sigma0, zero=zero)
    assert got == pytest.approx(expected, rel=1e-9)  # R is well conditioned here (ζ ≈ 1 cell)


@pytest.mark.slow
def test_solver_verification_quick(full) -> None:
    """Fast vs cvxpy rows: stored optima re-read, TV value recomputed independently."""
    import formulations
    from formulations import reference
    from seethrough import solvers

    exp = get("solver_verification")
    if not full:  # one problem of the quick grid by default; the whole quick grid with --full
        exp = dataclasses.replace(exp, quick_grid={"problem": ["fig13-16-random-noisy"],
                                                   "variants": ["quick"]})
    df = run_experiment(exp, quick=True, progress=False)
    assert {"objective_gap", "feasibility", "fast_seconds", "cvxpy_seconds", "speedup",
            "agrees"} <= set(df.columns)
    np.testing.assert_allclose(df["speedup"], df["cvxpy_seconds"] / df["fast_seconds"],
                               rtol=1e-12)
    ref = reference.load(str(df["problem"].iloc[0]))
    infeasible = df[df["ref_status"] == "infeasible"]
    assert len(infeasible) >= 1  # the noisy problem has infeasible equality variants
    tv_rows = df[(df["kind"] == "tv") & (df["ref_status"] == "optimal")]
    row = tv_rows.iloc[0]
    sol = ref.solutions[row["variant"]]
    assert row["objective_ref"] == pytest.approx(sol.record["objective"], rel=1e-12)
    fast = solvers.tv(ref.A, ref.b, ref.grid, **sol.kwargs)
    tv_value = formulations.tv_value(fast.x, norm=sol.kwargs["norm"],
                                     boundary=sol.kwargs["boundary"])
    if sol.kwargs["constraint"] == "penalty":
        r = ref.A @ fast.x.ravel() - ref.b
        tv_value += 0.5 * sol.kwargs["mu"] * float(r @ r)
    assert row["objective_fast"] == pytest.approx(tv_value, rel=1e-9)
    # The relative gap is the definition applied to the two objectives.
    assert row["objective_gap"] == pytest.approx(
        (row["objective_fast"] - row["objective_ref"]) / abs(row["objective_ref"]), rel=1e-9)


@pytest.mark.slow
def test_solver_speed_quick(full) -> None:
    exp = get("solver_speed")
    if not full:  # 16 × 16 by default; the quick grid (32 and 64) with --full
        exp = dataclasses.replace(exp, quick_grid={"size": [16],
                                                   "problem": ["tv_equality", "bcs_map"]})
    df = run_experiment(exp, quick=True, progress=False)
    np.testing.assert_allclose(df["speedup"], df["cvxpy_seconds"] / df["fast_seconds"],
                               rtol=1e-12)
    assert (df["fast_seconds"] > 0).all() and (df["cvxpy_seconds"] > 0).all()
    # Same convex problem, two certified solvers: objectives agree (TV: tol 1e-6 gap;
    # Clarabel ~1e-8), so the relative gap is far below 1e-4.
    assert (df["objective_gap"].abs() < 1e-4).all()


# --- the claims table ----------------------------------------------------------------------


def _curve_table(tv_coord: float, tv_random: float, bcs_coord: float,
                 bcs_random: float) -> pd.DataFrame:
    rows = []
    for trial in range(2):
        for rate in (10.0, 15.0):
            for method, sampling, value in (("tv", "coordinated", tv_coord),
                                            ("tv", "random", tv_random),
                                            ("bcs", "coordinated", bcs_coord),
                                            ("bcs", "random", bcs_random)):
                rows.append({"trial": trial, "rate": rate, "sigma0": 0.0, "method": method,
                             "sampling": sampling, "nmse_alpha": value + 0.01 * trial,
                             "nmse_binary": value, "misclassified": 0 if value == 0 else 5,
                             "status": "optimal"})
    return pd.DataFrame(rows)


def test_claims_follow_the_stated_rule(tmp_path) -> None:
    # Coordinated 0 (perfect), random TV 0.5, random BCS 0.2: every comparison holds.
    tabs = {"fig4_5_reconstructions": _curve_table(0.0, 0.5, 0.0, 0.2)}
    claims = {c.key: c for c in reproduction.evaluate(tabs)}
    assert claims["tv_perfect"].status == reproduction.REPRODUCED
    assert claims["coordinated_beats_random"].status == reproduction.REPRODUCED
    assert len(claims["coordinated_beats_random"].comparisons) == 2 * 2 * 2  # rates×methods×NMSEs
    assert claims["bcs_beats_tv_random"].status == reproduction.REPRODUCED
    assert claims["fig7_noisy"].status == reproduction.NOT_RUN
    assert claims["variance_beats_adhoc"].status == reproduction.NOT_RUN
    # Random BCS worse than random TV: the BCS claim fails in every comparison.
    claims = {c.key: c for c in reproduction.evaluate(
        {"fig4_5_reconstructions": _curve_table(0.1, 0.2, 0.7, 0.6)})}
    assert claims["bcs_beats_tv_random"].status == reproduction.NOT_REPRODUCED
    assert claims["tv_perfect"].status == reproduction.NOT_REPRODUCED
    # Coordinated beats random for TV only (BCS 0.7 > 0.6): half the comparisons → "partly".
    assert claims["coordinated_beats_random"].status == reproduction.PARTLY
    # Two exact reconstructions tie: a claim whose comparisons all tie is not reproduced.
    claims = {c.key: c for c in reproduction.evaluate(
        {"fig4_5_reconstructions": _curve_table(0.0, 0.0, 0.0, 0.0)})}
    assert all(x.tie for x in claims["coordinated_beats_random"].comparisons)
    assert claims["coordinated_beats_random"].status == reproduction.NOT_REPRODUCED
    assert claims["tv_perfect"].status == reproduction.REPRODUCED
    # The report is written with one row per claim.
    tabs["fig4_5_reconstructions"].to_csv(tmp_path / "fig4_5_reconstructions.csv", index=False)
    text = reproduction.build(tmp_path).read_text(encoding="utf-8")
    table = [ln for ln in text.splitlines() if ln.startswith("| ") and "**" in ln]
    assert len(table) == len(reproduction.CLAIMS)
