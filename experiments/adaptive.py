"""Fig. 10 of the paper: adaptive wireless data collection (Sec. VII).

The robots start from 3 % random noiseless measurements of the fig13 map (64 × 64,
P = 256 positions on the square route, d_max = ∞, F_t = all pairs of different sides)
and add one measurement per step, chosen by

``random``        a uniform draw among the pairs not yet measured, mapped by BCS;
``adhoc_tv``      the ad-hoc rule of Eq. 20, mapped by TV (Eq. 17, equality);
``adhoc_bcs``     the ad-hoc rule of Eq. 20, mapped by BCS;
``variance_bcs``  the variance-based rule of Eq. 21, mapped by BCS,

up to 15 % additional measurements.  BCS uses the parameters of Fig. 6 (left): ζ = 0.2,
σ_init,comm = 0, σ_init,cell = 1, τ_max = 150, tol = 1e-3; its hyper-parameters are
re-estimated by EM at every checkpoint (every 1 % additional) and held fixed between
checkpoints, where the posterior mean and variance follow by rank-one updates.  TV is
re-solved at every checkpoint from the previous estimate.  The trial returns one row
per checkpoint; all strategies of one trial index share the initial measurements
(common random numbers: the seed depends on the trial index only).

Run ``python -m experiments.adaptive --trials 2 --jobs 2`` (writes
``reports/fig10_adaptive.md``; ``--quick`` for the CI grid: 32 × 32, up to 6 %), or
``seethrough experiment fig10_adaptive`` once the module is in
``experiments.registry.BUILTIN_MODULES``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from experiments.registry import Experiment, register
from seethrough.defaults import ALPHA_TH_SIM, EM_TOL, N_POSITIONS, SIGMA_CELL_INIT, TAU_MAX, ZETA

NAME = "fig10_adaptive"
STRATEGIES: dict[str, tuple[str, str]] = {
    "random": ("random", "bcs"),
    "adhoc_tv": ("adhoc", "tv"),
    "adhoc_bcs": ("adhoc", "bcs"),
    "variance_bcs": ("variance", "bcs"),
}
"""Strategy name -> (selection rule, reconstruction method)."""
LABELS = {
    "random": "random (BCS)",
    "adhoc_tv": "ad-hoc, TV",
    "adhoc_bcs": "ad-hoc, BCS",
    "variance_bcs": "variance-based, BCS",
}
TV_OPTIONS: dict[str, Any] = {"constraint": "equality", "tol": 1e-4, "max_iter": 3000}
"""TV of Eq. 17 (noiseless data); a looser tolerance than the solver's 1e-6 keeps the
16 solves of a trial affordable (NMSE changes in the 4th digit)."""


def _checkpoint_counts(n: int, initial_rate: float, max_additional: float,
                       every: float) -> list[int]:
    from seethrough.sampling import n_measurements

    k = int(math.floor(max_additional / every + 1e-9))
    rates = [initial_rate + every * i for i in range(k + 1)]
    if rates[-1] < initial_rate + max_additional - 1e-9:
        rates.append(initial_rate + max_additional)
    counts = [n_measurements(n, r) for r in rates]
    return sorted(set(counts))


def run_strategy(
    seed: int,
    *,
    strategy: str,
    map: str = "fig13",  # noqa: A002 - the column name of the tidy table
    shape: int = 64,
    n_positions: int = N_POSITIONS,
    initial_rate: float = 3.0,
    max_additional: float = 15.0,
    checkpoint_every: float = 1.0,
    sigma0: float = 0.0,
    zeta: float = ZETA,
    alpha_th: float = ALPHA_TH_SIM,
    em_max_iter: int = TAU_MAX,
) -> tuple[list[dict[str, Any]], Any]:
    """One adaptive run; returns (rows, AdaptiveResult).  See :func:`trial`."""
    from seethrough.grid import Grid
    from seethrough.maps import builtin_map
    from seethrough.planning import adaptive_collection
    from seethrough.sampling import square_route

    if strategy not in STRATEGIES:
        msg = f"strategy: expected one of {', '.join(STRATEGIES)}, got {strategy!r}"
        raise ValueError(msg)
    rule, method = STRATEGIES[strategy]
    grid = Grid((int(shape), int(shape)))
    truth = builtin_map(map, grid.shape)
    alpha = truth.astype(float)  # α = 1 in obstacle cells: the paper's unit maps
    route = square_route(grid, n_positions=int(n_positions))
    counts = _checkpoint_counts(grid.n, initial_rate, max_additional, checkpoint_every)
    m0 = counts[0]
    steps = [c - m0 for c in counts]
    rows: list[dict[str, Any]] = []
    t_start = time.perf_counter()

    def at_checkpoint(info: dict[str, Any]) -> None:
        if not info["refreshed"]:
            return
        est = info["estimate"]
        x_hat = (est > alpha_th).astype(float)
        x = truth.astype(float)
        rows.append({
            "map": map, "method": method, "sampling": rule, "strategy_label": LABELS[strategy],
            "step": int(info["step"]), "n_measurements": int(info["n_measurements"]),
            "rate": float(info["rate"]), "additional_rate": float(info["additional_rate"]),
            "sigma0": float(sigma0),
            "nmse_alpha": float(np.sum((est - alpha) ** 2) / np.sum(alpha**2)),
            "nmse_binary": float(np.sum((x_hat - x) ** 2) / np.sum(x**2)),
            "misclassified": int(np.sum(x_hat != x)),
            "solve_time": float(info["solve_time"]), "n_iter": int(info["n_iter"]),
            "status": str(info["status"]),
            "elapsed": time.perf_counter() - t_start,
        })

    result = adaptive_collection(
        alpha, grid, route, rule=rule, method=method, initial_rate=initial_rate,
        n_steps=steps[-1], refresh_at=steps, zeta=zeta, sigma0=sigma0,
        sigma_cell=SIGMA_CELL_INIT,
        bcs_options={"update": "em", "tol": EM_TOL, "max_iter": int(em_max_iter)},
        tv_options=TV_OPTIONS, seed=np.random.default_rng(seed), callback=at_checkpoint,
    )
    return rows, result


def trial(seed: int, **params: Any) -> list[dict[str, Any]]:
    """One Fig. 10 run of one strategy: a row per checkpoint rate.

    Columns: ``map, method`` (bcs | tv), ``sampling`` (random | adhoc | variance),
    ``strategy_label, step, n_measurements, rate`` (total, % of the cells),
    ``additional_rate`` (% added adaptively), ``sigma0, nmse_alpha`` (‖α̂ − α‖²/‖α‖²),
    ``nmse_binary`` (‖x̂ − x‖²/‖x‖², x̂ = U(α̂ > α_th)), ``misclassified`` (#x̂ ≠ x),
    ``solve_time`` (seconds of the checkpoint's EM / TV solve), ``n_iter, status`` (of
    that solve), ``elapsed`` (seconds since the start of the run).
    """
    rows, _ = run_strategy(seed, **params)
    return rows


def plot(df: pd.DataFrame, out_dir: Any) -> list[Path]:
    """NMSE against the additional measurements, a line per strategy (mean, 95 % band)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy import stats

    out = Path(out_dir)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for ax, metric, title in ((axes[0], "nmse_alpha", "NMSE of α̂"),
                              (axes[1], "nmse_binary", "NMSE of x̂ = U(α̂ > α_th)")):
        for strategy in [s for s in STRATEGIES if s in set(df["strategy"])]:
            part = df[df["strategy"] == strategy]
            g = part.groupby("additional_rate")[metric]
            mean, sd, cnt = g.mean(), g.std(ddof=1), g.count()
            half = np.where(cnt > 1, stats.t.ppf(0.975, np.maximum(cnt - 1, 1)) * sd
                            / np.sqrt(cnt), np.nan)
            line = ax.plot(mean.index, mean.values, marker="o", ms=3, label=LABELS[strategy])
            if np.isfinite(half).any():
                # NMSE ≥ 0: the t-band is clipped at 0 (it is wide with few trials).
                ax.fill_between(mean.index, np.maximum(mean.values - half, 0.0),
                                mean.values + half, alpha=0.2, color=line[0].get_color(), lw=0)
        ax.set_xlabel("additional wireless measurements (% of the map)")
        ax.set_ylabel("NMSE")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    n = df["trial"].nunique() if "trial" in df else 1
    fig.suptitle(f"Fig. 10: adaptive collection on {df['map'].iloc[0]}, "
                 f"{int(df['shape'].iloc[0])}² cells, mean and 95 % band over {n} trial(s)")
    path = out / f"{NAME}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]


EXPERIMENT = register(Experiment(
    name=NAME,
    trial=trial,
    grid={
        "strategy": list(STRATEGIES),
        "map": ["fig13"],
        "shape": [64],
        "n_positions": [N_POSITIONS],
        "initial_rate": [3.0],
        "max_additional": [15.0],
        "checkpoint_every": [1.0],
        "sigma0": [0.0],
    },
    quick_grid={"shape": [32], "n_positions": [128], "max_additional": [6.0],
                "checkpoint_every": [2.0]},
    trials=3,
    quick_trials=1,
    description=("Fig. 10: NMSE vs additional adaptive measurements (random, ad-hoc TV, "
                 "ad-hoc BCS, variance-based BCS) on fig13, noiseless, 3 % initial random."),
    plot=plot,
    group_by=("strategy", "additional_rate"),
    metrics=("nmse_alpha", "nmse_binary", "misclassified", "solve_time"),
))


def main(argv: list[str] | None = None) -> int:
    """Run the experiment and write ``reports/fig10_adaptive.md``."""
    import argparse

    from experiments.report import write_report
    from experiments.runner import run_experiment

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=None)
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", default=None, help="folder for results.csv (resumable)")
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--reports", default="reports")
    parser.add_argument("--notes", default="", help="text added to the report")
    parser.add_argument("--force", action="store_true", help="replace an existing report")
    args = parser.parse_args(argv)
    df = run_experiment(EXPERIMENT, trials=args.trials, jobs=args.jobs, out=args.out,
                        resume=args.resume, quick=args.quick)
    cmd = "python -m experiments.adaptive" + (f" --trials {args.trials}" if args.trials else "")
    cmd += f" --jobs {args.jobs}" + (" --quick" if args.quick else "")
    md = write_report(EXPERIMENT, df, out_dir=args.reports, command=cmd, notes=args.notes,
                      force=args.force)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
