"""Benchmark of the fast BCS solver (``seethrough.solvers.bcs``, Sec. IV, Algorithm 1).

Every figure is measured in one run, side by side, on the same rays:

``speed``
    * case (a): 64 × 64 unit cells, ζ = 0.2 m (S nearly diagonal, the paper's
      simulations), every cell unknown, 15 % random rays, σ_init,comm = 0,
      σ_init,cell = 1, tol = 1e-3, τ_max = 150 — the whole EM run;
    * case (b): the same 64 × 64 map on 1 m × 1 m (resolution 1/64 m) with
      ζ = 0.2 m (12.8 cells: S dense) — seconds per EM iteration of the fast
      solver against two straightforward implementations written here: the
      dense Woodbury form (dense R, numpy/scipy BLAS) and the cell-space form
      (two n × n inverses, Eq. 11 as printed);
    * case (a) on 128 × 128 — the whole EM run.
``quality``
    NMSE ‖α̂ − α‖²/‖α‖² of BCS (first MAP, τ = 0, and after the EM loop) for
    both update rules, and of TV (Eq. 17, :func:`seethrough.solvers.tv`) on
    the same data, for cases (a) and (b).
``stability``
    32 × 32, the occluded structure (``fig13``), ζ = 0.2 and 1.6 cells, EM:
    NMSE of α̂ along the iterations (two ray draws) for the fast solver, a textbook dense EM
    with the pseudo-inverse (``numpy.linalg.pinv``, what a straightforward
    implementation does when σ₀ = 0), and an orthogonal-factor dense EM
    (QR of (A D L_S)ᵀ, condition number not squared) as the most accurate
    reference.  Where the three agree, the trajectory is the iteration's own.

The map is ``seethrough.maps.builtin_map("fig13", shape)`` with α = x
(1 in obstacle cells); rays from ``seethrough.sampling.sample(grid,
"random", rate=15, seed=s)`` and ``seethrough.rays.ray_matrix``; the data are
noiseless, ỹ = Φα.

Threads: the figures depend on the BLAS / FFT / numba threads.  The solver
runs its dense algebra on one OpenBLAS thread whatever the setting (two BLAS
threads make the m = 614 Cholesky slower on a 2-core machine, and BLAS
threads waiting for work compete with numba's); its numba kernels use every
numba thread.  The baselines use numpy's BLAS as configured (by default all
cores: the straightforward implementation a user would run; about 0.5 s per
dense-Woodbury iteration on 2 cores, 0.7 s on one).  The FFTs run on one
thread.  The table records the BLAS setting, the numba thread count actually
used and the load average.

Run ``python -m experiments.bench_bcs`` (``--quick`` for a short check;
``--force`` to overwrite ``reports/bench_bcs.csv`` / ``.md``).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numba
import numpy as np
import pandas as pd
import scipy.linalg as sla
from scipy.spatial.distance import cdist

from seethrough.grid import Grid
from seethrough.maps import builtin_map
from seethrough.outputs import atomic_file
from seethrough.rays import ray_matrix
from seethrough.sampling import sample
from seethrough.solution import ConvergenceWarning
from seethrough.solvers import tv as tv_solver
from seethrough.solvers.bcs import bcs

RATE = 15.0
ZETA = 0.2
TAU_MAX = 150
EM_TOL = 1e-3


# --------------------------------------------------------------------------- data


def problem(size: int, resolution: float, *, seed: int = 0, rate: float = RATE) -> dict[str, Any]:
    """fig13 on a size × size grid, random rays, noiseless ỹ = Φα (α = x)."""
    grid = Grid(shape=(size, size), resolution=resolution)
    tx, rx = sample(grid, "random", rate=rate, seed=seed)
    A = ray_matrix(grid, tx, rx)
    alpha = builtin_map("fig13", (size, size)).astype(float)
    return {"grid": grid, "A": A, "y": A @ alpha.ravel(), "alpha": alpha}


def nmse(estimate: np.ndarray, alpha: np.ndarray) -> float:
    """‖α̂ − α‖² / ‖α‖²."""
    return float(np.sum((np.asarray(estimate) - alpha) ** 2) / np.sum(alpha**2))


def dense_correlation(grid: Grid, zeta: float) -> np.ndarray:
    """S of Sec. IV-A from the cell centres, written independently of seethrough.correlation."""
    centres = grid.centers()
    return np.exp(-cdist(centres, centres) / zeta)


# --------------------------------------------------------------------------- baselines


def woodbury_step(A: Any, y: np.ndarray, S: np.ndarray, sigma: np.ndarray,
                  sigma0: float) -> tuple[np.ndarray, np.ndarray]:
    """One E-step of Eq. 11 the straightforward way: dense R, Woodbury with BLAS.

    α̂ = RAᵀC⁻¹y, diag Σ = diag R − diag(RAᵀC⁻¹AR), C = σ₀²I + ARAᵀ (Cholesky).
    ``A`` is used as given: a dense array (numpy BLAS for R Aᵀ) or a sparse
    matrix (R Aᵀ = (A R)ᵀ by a sparse × dense product).
    """
    R = np.outer(sigma, sigma) * S
    RAt = np.asarray(A @ R).T if hasattr(A, "toarray") else R @ A.T
    C = np.asarray(A @ RAt)
    C[np.diag_indices_from(C)] += sigma0**2
    factor = sla.cho_factor(C, lower=True)
    mean = RAt @ sla.cho_solve(factor, y)
    var = np.diag(R) - np.einsum("ij,ji->i", RAt, sla.cho_solve(factor, RAt.T))
    return mean, var


def cell_space_step(A: Any, y: np.ndarray, S: np.ndarray, sigma: np.ndarray,
                    sigma0: float) -> tuple[np.ndarray, np.ndarray]:
    """One E-step of Eq. 11 as printed: Σ = (AᵀA/σ₀² + R⁻¹)⁻¹ (two n × n inverses)."""
    Ad = A.toarray() if hasattr(A, "toarray") else np.asarray(A)
    R = np.outer(sigma, sigma) * S
    Sigma = np.linalg.inv(Ad.T @ Ad / sigma0**2 + np.linalg.inv(R))
    return Sigma @ (Ad.T @ y) / sigma0**2, np.diag(Sigma).copy()


def pinv_em(A: Any, y: np.ndarray, S: np.ndarray, n_iter: int,
            record: Sequence[int]) -> dict[int, np.ndarray]:
    """Textbook EM (Eq. 11 + 15) with σ₀ = 0: α̂ = RAᵀ(ARAᵀ)⁺y via numpy.linalg.pinv."""
    Ad = A.toarray() if hasattr(A, "toarray") else np.asarray(A)
    m, n = Ad.shape
    sigma, s0 = np.ones(n), 0.0
    out = {}
    for it in range(n_iter):
        R = np.outer(sigma, sigma) * S
        RAt = R @ Ad.T
        Cp = np.linalg.pinv(s0**2 * np.eye(m) + Ad @ RAt, hermitian=True)
        mean = RAt @ (Cp @ y)
        Sigma = R - RAt @ Cp @ RAt.T
        if it in record:
            out[it] = mean
        s0 = math.sqrt(max(0.0, (np.trace(Ad @ Sigma @ Ad.T) + np.sum((y - Ad @ mean) ** 2)) / m))
        sigma = np.sqrt(np.maximum(np.diag(Sigma) + mean**2, 0.0))
    return out


def orthogonal_em(A: Any, y: np.ndarray, S: np.ndarray, n_iter: int,
                  record: Sequence[int]) -> dict[int, np.ndarray]:
    """Noiseless EM (σ₀ = 0 throughout) through an orthogonal factor.

    With S = L Lᵀ and G = (A D L)ᵀ, a column-pivoted QR G P = Q T truncated to
    its numerical rank r (|T_ii| > 1e-13 |T_00|) gives ARAᵀ = P TᵀT Pᵀ, so
    α̂ = D L Q_r z with z the least-squares solution of T_rᵀ z = Pᵀ y, and
    Σ = D L (I − Q_r Q_rᵀ) Lᵀ D: nothing squares the condition number of G,
    unlike any form that factors ARAᵀ.
    """
    Ad = A.toarray() if hasattr(A, "toarray") else np.asarray(A)
    hits = np.any(Ad != 0, axis=1)  # rays that miss every cell carry nothing
    Ad, yk = Ad[hits], y[hits]
    n = Ad.shape[1]
    L = np.linalg.cholesky(S)
    sigma = np.ones(n)
    out = {}
    for it in range(n_iter):
        G = ((Ad * sigma) @ L).T
        Q, T, perm = sla.qr(G, mode="economic", pivoting=True)
        diag = np.abs(np.diag(T))
        r = int(np.sum(diag > 1e-13 * diag[0])) if diag.size and diag[0] > 0 else 0
        z = sla.lstsq(T[:r].T, yk[perm])[0]
        LQ = L @ Q[:, :r]
        mean = sigma * (LQ @ z)
        var = sigma**2 * (np.sum(L**2, axis=1) - np.sum(LQ**2, axis=1))  # diag S = Σ L²
        if it in record:
            out[it] = mean
        sigma = np.sqrt(np.maximum(var + mean**2, 0.0))
    return out


# --------------------------------------------------------------------------- timing helpers


def _quiet_bcs(*args: Any, **kwargs: Any) -> Any:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return bcs(*args, **kwargs)


def _median_time(fn: Callable[[], Any], repeat: int) -> tuple[float, float, Any]:
    """Median wall-clock and CPU seconds of ``repeat`` calls, and the last result.

    CPU time (this process, all threads) is reported beside the wall clock because on a
    shared machine the wall clock also measures the other jobs.
    """
    wall, cpu, out = [], [], None
    for _ in range(repeat):
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return float(np.median(wall)), float(np.median(cpu)), out


def _environment() -> dict[str, Any]:
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    return {"blas_threads": os.environ.get("OPENBLAS_NUM_THREADS", "default"),
            "numba_threads": os.environ.get("NUMBA_NUM_THREADS", "default"),
            "numba_threads_used": numba.get_num_threads(),
            "load_avg_1min": load}


# --------------------------------------------------------------------------- sections


def speed_rows(*, quick: bool, repeat: int, seed: int) -> list[dict[str, Any]]:
    """Rows of the speed section (cases a, b and 128 × 128)."""
    rows: list[dict[str, Any]] = []
    tau = 10 if quick else TAU_MAX
    # (size, case, resolution, correlation_tol): the default tol, and a looser one whose
    # Gershgorin bound (3e-4 for ζ = 0.2 cells) shows the speed/accuracy trade-off.
    sizes = [(64, "a", 1.0, None), (64, "a", 1.0, 1e-3)] + (
        [] if quick else [(128, "a", 1.0, None)])
    for size, case, res, ctol in sizes:
        data = problem(size, res, seed=seed)
        opts = {} if ctol is None else {"correlation_tol": ctol}
        # numba warm-up: 20 iterations reach every kernel (the carried-over dropped rays and
        # the pivoted fallback appear only after the first few), so no compilation is timed.
        _quiet_bcs(data["A"], data["y"], data["grid"], zeta=ZETA, max_iter=20, **opts)
        t, c, sol = _median_time(lambda d=data, o=opts: _quiet_bcs(
            d["A"], d["y"], d["grid"], zeta=ZETA, tol=EM_TOL, max_iter=tau, **o),
            repeat if size <= 64 else 1)
        label = "seethrough.bcs em (whole run)" + ("" if ctol is None
                                                   else f", correlation_tol={ctol:g}")
        rows.append({"section": "speed", "case": f"({case}) {size}x{size}, zeta={ZETA} m, "
                     f"res={res:g} m", "method": label,
                     "n": data["grid"].n, "m": data["A"].shape[0], "n_iter": sol.n_iter,
                     "status": sol.status, "seconds": t, "seconds_per_iter": t / sol.n_iter,
                     "cpu_seconds": c, "cpu_seconds_per_iter": c / sol.n_iter,
                     "correlation": sol.info["correlation"]})
    # case (b): per-iteration, fast solver vs two straightforward baselines
    data = problem(64, 1.0 / 64, seed=seed)
    A, y, g = data["A"], data["y"], data["grid"]
    k = 3 if quick else 10
    _quiet_bcs(A, y, g, zeta=ZETA, max_iter=2)
    t, c, sol = _median_time(lambda: _quiet_bcs(A, y, g, zeta=ZETA, tol=EM_TOL, max_iter=k),
                             repeat)
    fast, fast_cpu = t / sol.n_iter, c / sol.n_iter
    case_b = "(b) 64x64 on 1 m x 1 m, zeta=0.2 m (12.8 cells)"
    rows.append({"section": "speed", "case": case_b, "method": "seethrough.bcs em",
                 "n": g.n, "m": A.shape[0], "n_iter": sol.n_iter, "status": sol.status,
                 "seconds": t, "seconds_per_iter": fast, "cpu_seconds": c,
                 "cpu_seconds_per_iter": fast_cpu, "correlation": sol.info["correlation"]})
    S = dense_correlation(g, ZETA)
    sigma = np.ones(g.n)
    # σ₀ = 1e-3 in both baselines: with σ₀ = 0 their plain Cholesky / R⁻¹ cannot run on
    # the 19 rays that miss the grid; the timing does not depend on σ₀'s value.
    Ad = A.toarray()
    for label, mat in (("dense Woodbury, dense A (baseline)", Ad),
                       ("dense Woodbury, sparse A (baseline)", A)):
        tw, cw, _ = _median_time(lambda mat=mat: woodbury_step(mat, y, S, sigma, 1e-3), repeat)
        rows.append({"section": "speed", "case": case_b, "method": label, "n": g.n,
                     "m": A.shape[0], "n_iter": 1, "seconds": tw, "seconds_per_iter": tw,
                     "cpu_seconds": cw, "cpu_seconds_per_iter": cw, "speedup_of_fast": tw / fast,
                     "cpu_speedup_of_fast": cw / fast_cpu})
    tc, cc, _ = _median_time(lambda: cell_space_step(A, y, S, sigma, 1e-3), 1 if quick else 2)
    rows.append({"section": "speed", "case": case_b, "method": "cell space, n x n inverses "
                 "(baseline)", "n": g.n, "m": A.shape[0], "n_iter": 1, "seconds": tc,
                 "seconds_per_iter": tc, "cpu_seconds": cc, "cpu_seconds_per_iter": cc,
                 "speedup_of_fast": tc / fast, "cpu_speedup_of_fast": cc / fast_cpu})
    return rows


def quality_rows(*, quick: bool, seeds: Sequence[int]) -> list[dict[str, Any]]:
    """NMSE of BCS (first MAP and final, both rules) and TV on cases (a) and (b)."""
    rows: list[dict[str, Any]] = []
    tau = 20 if quick else TAU_MAX
    for seed in seeds:
        for case, res in (("(a) 64x64 unit cells, zeta=0.2 m", 1.0),
                          ("(b) 64x64 on 1 m, zeta=0.2 m", 1.0 / 64)):
            data = problem(64, res, seed=seed)
            A, y, g, alpha = data["A"], data["y"], data["grid"], data["alpha"]
            first = _quiet_bcs(A, y, g, zeta=ZETA, max_iter=1)
            for update in ("em", "fast"):
                sol = _quiet_bcs(A, y, g, zeta=ZETA, update=update, tol=EM_TOL, max_iter=tau)
                rows.append({"section": "quality", "case": case, "seed": seed,
                             "method": f"bcs {update}", "n_iter": sol.n_iter,
                             "status": sol.status, "seconds": sol.solve_time,
                             "nmse_first": nmse(first.x, alpha), "nmse_final": nmse(sol.x, alpha),
                             "sigma0_final": sol.sigma0})
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ConvergenceWarning)
                t0 = time.perf_counter()
                tvs = tv_solver(A, y, g)
                ttv = time.perf_counter() - t0
            rows.append({"section": "quality", "case": case, "seed": seed, "method": "tv (Eq. 17)",
                         "n_iter": tvs.n_iter, "status": tvs.status, "seconds": ttv,
                         "nmse_final": nmse(tvs.x, alpha)})
    return rows


def stability_rows(*, quick: bool, seeds: Sequence[int]) -> list[dict[str, Any]]:
    """NMSE along EM iterations, 32 × 32: fast solver vs pinv EM vs orthogonal-factor EM."""
    rows: list[dict[str, Any]] = []
    tau = 30 if quick else TAU_MAX
    record = sorted({0, 10, 50, 100, tau - 1} & set(range(tau)))
    for seed in seeds:
        data = problem(32, 1.0, seed=seed)
        A, y, g, alpha = data["A"], data["y"], data["grid"], data["alpha"]
        for zeta in (0.2, 1.6):
            S = dense_correlation(g, zeta)
            ref = {"pinv EM (textbook)": pinv_em(A, y, S, tau, record),
                   "orthogonal-factor EM": orthogonal_em(A, y, S, tau, record)}
            for it in record:
                sol = _quiet_bcs(A, y, g, zeta=zeta, tol=1e-300, max_iter=it + 1)
                row = {"section": "stability", "case": f"32x32 fig13, zeta={zeta:g} cells",
                       "seed": seed, "iteration": it, "method": "seethrough.bcs em",
                       "nmse_final": nmse(sol.x, alpha)}
                rows.append(row)
                for name, traj in ref.items():
                    rows.append({**row, "method": name, "nmse_final": nmse(
                        traj[it].reshape(g.shape), alpha)})
    return rows


def run(*, quick: bool = False, seeds: Sequence[int] = (0, 1, 2), repeat: int = 3,
        sections: Sequence[str] = ("speed", "quality", "stability"),
        progress: bool = False) -> pd.DataFrame:
    """Run the benchmark and return one tidy table (see the module docstring).

    Columns: ``section, case, method`` and, as they apply, ``n, m, n_iter,
    status, seconds, seconds_per_iter, speedup_of_fast, nmse_first,
    nmse_final, sigma0_final, seed, iteration, correlation``, plus the
    thread settings and load average of the run.  ``progress`` prints each
    finished section to stderr.
    """
    env = _environment()
    rows: list[dict[str, Any]] = []
    jobs = {"speed": lambda: speed_rows(quick=quick, repeat=1 if quick else repeat,
                                        seed=seeds[0]),
            "quality": lambda: quality_rows(quick=quick, seeds=seeds[:1] if quick else seeds),
            "stability": lambda: stability_rows(quick=quick, seeds=seeds[:1] if quick
                                                else seeds[:2])}
    for name in sections:
        t0 = time.perf_counter()
        part = jobs[name]()
        rows += part
        if progress:
            print(f"[bench_bcs] {name}: {len(part)} rows in {time.perf_counter() - t0:.0f} s",
                  file=sys.stderr, flush=True)
    df = pd.DataFrame(rows)
    for key, value in env.items():
        df[key] = value
    return df


def _markdown_table(df: pd.DataFrame) -> str:
    lines = ["| " + " | ".join(map(str, df.columns)) + " |", "|" + "---|" * len(df.columns)]
    for row in df.itertuples(index=False):
        cells = [("" if np.isnan(v) else f"{v:.4g}") if isinstance(v, float | np.floating)
                 else str(v) for v in row]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def summary(df: pd.DataFrame) -> str:
    """Markdown medians per section / case / method."""
    parts = []
    for section, part in df.groupby("section", sort=False):
        if section == "stability":  # one column per implementation, seeds kept apart
            table = part.pivot_table(index=["case", "seed", "iteration"], columns="method",
                                     values="nmse_final", sort=False).reset_index()
            parts.append("## stability (NMSE of α̂ at EM iteration τ)\n\n"
                         + _markdown_table(table))
            continue
        keys = ["case", "method"]
        cols = [c for c in ("n_iter", "seconds", "seconds_per_iter", "cpu_seconds_per_iter",
                            "speedup_of_fast", "cpu_speedup_of_fast", "nmse_first",
                            "nmse_final") if c in part and part[c].notna().any()]
        med = part.groupby(keys, sort=False)[cols].median(numeric_only=True).reset_index()
        parts.append(f"## {section}\n\n" + _markdown_table(med))
    env = df.iloc[0]
    parts.append(f"BLAS threads: {env['blas_threads']}, numba threads: {env['numba_threads']} "
                 f"({env['numba_threads_used']} used), "
                 f"1-min load average at start: {env['load_avg_1min']:.2f}.")
    return "\n\n".join(parts) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: print the medians and write ``reports/bench_bcs.csv`` / ``.md``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short run (fewer iterations)")
    parser.add_argument("--force", action="store_true", help="overwrite existing reports")
    parser.add_argument("--out", default="reports", help="output folder (default: reports)")
    parser.add_argument("--sections", nargs="+", default=["speed", "quality", "stability"],
                        choices=["speed", "quality", "stability"])
    args = parser.parse_args(argv)
    df = run(quick=args.quick, sections=args.sections, progress=True)
    text = summary(df)
    print(text)
    out = Path(args.out)
    with atomic_file(out / "bench_bcs.csv", force=args.force) as tmp:
        df.to_csv(tmp, index=False)
    with atomic_file(out / "bench_bcs.md", force=args.force) as tmp:
        command = "python -m experiments.bench_bcs " + " ".join(argv if argv is not None
                                                               else sys.argv[1:])
        tmp.write_text("# BCS solver benchmark (experiments/bench_bcs.py)\n\n"
                       f"Command: `{command.strip()}`\n\n" + text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
