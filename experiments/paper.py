"""The paper's simulation experiments: Figs. 4-7 (Sec. VI) and Fig. 13 (Sec. VIII).

Every experiment is a registered :class:`~experiments.registry.Experiment`
whose trial returns tidy rows, one per reconstruction, with at least::

    map, method (tv / bcs), sampling (random / coordinated), rate (% of the map),
    sigma0, seed, nmse_alpha, nmse_binary, misclassified, hidden_misclassified,
    solve_time, n_iter, status

* ``nmse_alpha``  = ‖α̂ − α‖² / ‖α‖² (the decay coefficients),
* ``nmse_binary`` = ‖x̂ − x‖² / ‖x‖² with x̂ = U(α̂ > α_th) (the binary map).

The paper reports "NMSE" without saying which; both are kept because they can
rank two methods differently (a smooth α̂ can have a small NMSE of α and
still threshold badly).  ``hidden_misclassified`` counts wrong cells in the
laser's unknown part I_u; it is only defined with a laser map (Fig. 13) and is
left empty (NaN) for the wireless-only simulations of Sec. VI, where no cell
is hidden from a laser.

The simulated measurements (Sec. VI)
------------------------------------
The map is ``seethrough.maps.builtin_map("fig13", (size, size))`` on unit
cells (1 m), α = x (so α_th = 0.2 of the paper applies unchanged).  A trial
seed ``s`` (from :func:`experiments.registry.trial_seed`, shared by every
grid point of one trial index: paired comparisons) is split as
``SeedSequence(s).spawn(3)``: the first child draws the random TX/RX pairs
(:func:`seethrough.sampling.sample`; coordinated pairs are deterministic),
the second the multipath noise ω of
:func:`seethrough.channel.simulate_rssi`, the third the hold-out folds of BCS.
The RSSI is centred with the true path loss
(:func:`seethrough.channel.center_rssi`), giving ỹ = Φα − ω.

The reconstructions
-------------------
Wireless only (no laser map), through the project's Algorithms 1 and 2
(:func:`seethrough.pipeline.algorithm1`, :func:`~seethrough.pipeline.algorithm2`
with ``partition=None``), with the paper's parameters (Sec. VI): α_th = 0.2;
BCS ζ̂ = 0.2, σ_init,comm = 0 (noiseless) or σ0 (noisy), σ_init,cell = 1,
τ_max = 150 (noiseless) or 500 (noisy), tol = 1e-3.  TV: the equality of
Eq. 17 for noiseless data; for noisy data the ball ‖Φα − ỹ‖₂ ≤ ε with
ε = σ0·√(m + 2√(2m)) (``formulations.ball_radius``: the true α is feasible
with probability ≈ 0.98) — chosen once, before any run, for every noisy
experiment.  Both use the pipeline's defaults otherwise (TV: anisotropic,
periodic, α ≥ 0, started from the least-squares solution of Algorithm 2).
``solve_time`` is the wall clock of the whole reconstruction (for TV,
including the least-squares start; for BCS, including the hold-out search),
``n_iter`` the solver's iterations (EM iterations for BCS, ADMM iterations
for TV).

BCS stopping.  Algorithm 1 as printed stops EM by the tol rule or at τ_max.
With the correlated prior, the EM rule of Eq. 15 (derived for ζ → 0) makes
α̂ worse with every iteration on these maps (NMSE of α̂ 0.6 after one
iteration, 2.4 after 150 on the 32 × 32 map at 15 %), so the project's
:func:`~seethrough.pipeline.algorithm1` by default runs the number of EM
iterations with the smallest 5-fold hold-out prediction error of ỹ
(``stopping="holdout"``, searched up to τ_max).  Every experiment uses that
default (column ``bcs_stopping = "holdout"``); ``fig4_5_reconstructions``
also runs the printed rule (``bcs_stopping = "tol"``) to show the difference.
The claims (:mod:`experiments.reproduction`) read the hold-out rows.  A BCS row
stopped at τ* has ``status = "max_iter"`` (the solver's word for "stopped by
the caller's cap"); ``holdout_iterations`` gives τ*.

Reconstruction panels (Figs. 4, 5, 7, 13) show each grid point's first
trial.  The CSV stays small (no α̂ in it): with the environment variable
``SEETHROUGH_ARRAYS=DIR`` set, every trial saves its maps to
``DIR/<experiment>/<params-hash>-<seed>.npz`` and the plot reads them;
without it the plot recomputes the first trial from its seed.  Either way the
plot recomputes the NMSE from α̂ and checks it against the table.

The quick grids (``--quick``, CI) use a 16 × 16 map (32 × 32 for Fig. 13)
and cap the iterations (``tau_max`` = 10 EM, ``tv_max_iter`` = 300 ADMM):
they check the machinery, not the paper's numbers.

Run, e.g.::

    SEETHROUGH_ARRAYS=results/arrays seethrough experiment fig6_noiseless --jobs 2
    SEETHROUGH_ARRAYS=results/arrays seethrough report fig6_noiseless
"""

from __future__ import annotations

import functools
import json
import math
import os
import warnings
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from experiments.registry import Experiment, register
from seethrough.defaults import (
    ALPHA_TH_SIM,
    EM_TOL,
    PATH_LOSS_ETA,
    PATH_LOSS_K,
    SIGMA_CELL_INIT,
    TAU_MAX,
    TAU_MAX_NOISY,
    ZETA,
)

MAP = "fig13"
METHODS = ("tv", "bcs")
SAMPLINGS = ("coordinated", "random")
METRICS = ("nmse_alpha", "nmse_binary", "misclassified", "hidden_misclassified", "solve_time",
           "n_iter")
GROUP = ("rate", "sigma0", "method", "sampling", "bcs_stopping")
ARRAYS_ENV = "SEETHROUGH_ARRAYS"
"""Environment variable naming the folder where trials save their α̂ maps (see array_dir)."""

__all__ = [
    "METHODS",
    "SAMPLINGS",
    "binary_metrics",
    "fig13_scenario",
    "fig13_trial",
    "reconstruct",
    "reconstruction_trial",
    "simulate",
]


# --- data and reconstruction --------------------------------------------------------------


def simulate(seed: int, *, size: int, rate: float, sampling: str, sigma0: float,
             map_name: str = MAP) -> dict[str, Any]:
    """The simulated measurements of one trial (see the module docstring).

    Returns
    -------
    dict
        ``grid``, ``x`` (uint8 truth), ``alpha`` (float truth, = x), ``tx``,
        ``rx``, ``A`` (Φ), ``y`` (ỹ), ``m``, ``folds_seed`` (the third child of
        the trial's SeedSequence: the hold-out folds of BCS).
    """
    from seethrough import Grid, channel
    from seethrough import sampling as smp
    from seethrough.maps import builtin_map
    from seethrough.rays import ray_matrix

    grid = Grid(shape=(size, size))
    x = builtin_map(map_name, (size, size))
    alpha = x.astype(float)
    pairs_ss, noise_ss, folds_ss = np.random.SeedSequence(seed).spawn(3)
    tx, rx = smp.sample(grid, sampling, rate=rate, seed=np.random.default_rng(pairs_ss))
    rssi = channel.simulate_rssi(grid, alpha, tx, rx, K=PATH_LOSS_K, eta=PATH_LOSS_ETA,
                                 sigma0=sigma0, seed=np.random.default_rng(noise_ss))
    y = channel.center_rssi(rssi, tx, rx, K=PATH_LOSS_K, eta=PATH_LOSS_ETA)
    A = ray_matrix(grid, tx, rx)
    return {"grid": grid, "x": x, "alpha": alpha, "tx": tx, "rx": rx, "A": A, "y": y,
            "m": int(A.shape[0]), "folds_seed": folds_ss}


def reconstruct(method: str, A: Any, y: Any, grid: Any, *, sigma0: float,
                alpha_th: float = ALPHA_TH_SIM, tau_max: int | None = None,
                tv_max_iter: int | None = None, bcs_stopping: str = "holdout",
                folds_seed: Any = None) -> Any:
    """Wireless-only reconstruction with the paper's Sec. VI parameters.

    ``tau_max`` (BCS EM cap; None: the paper's 150 noiseless / 500 noisy) and
    ``tv_max_iter`` (TV ADMM cap; None: the solver's default) are lowered only
    by the quick grids, which check the machinery, not the paper's numbers.
    ``bcs_stopping``: ``"holdout"`` (the project's Algorithm 1 default: EM run
    for the number of iterations with the smallest 5-fold hold-out prediction
    error, searched up to τ_max; the folds drawn from ``folds_seed``) or
    ``"tol"`` (Algorithm 1 as printed: the tol rule or τ_max).

    Returns
    -------
    seethrough.pipeline.MappingResult
    """
    from seethrough import pipeline

    if method == "bcs":
        return pipeline.algorithm1(A, y, grid, None, zeta=ZETA, sigma0=sigma0,
                                   sigma_cell=SIGMA_CELL_INIT, alpha_th=alpha_th,
                                   max_iter=_tau_max(sigma0, tau_max), tol=EM_TOL,
                                   stopping=bcs_stopping,
                                   seed=np.random.default_rng(folds_seed))
    if method == "tv":
        # "auto": equality when sigma0 == 0, else the ball of radius ball_radius(sigma0, m).
        return pipeline.algorithm2(A, y, grid, None, alpha_th=alpha_th, sigma0=sigma0,
                                   constraint="auto", max_iter=tv_max_iter)
    msg = f"method: expected one of {METHODS}, got {method!r}"
    raise ValueError(msg)


def _tau_max(sigma0: float, tau_max: int | None) -> int:
    """τ_max of Sec. VI (150 noiseless, 500 noisy) unless a quick grid caps it."""
    if tau_max is not None:
        return int(tau_max)
    return TAU_MAX if sigma0 == 0 else TAU_MAX_NOISY


def array_dir(experiment: str) -> Path | None:
    """Folder where trials save their α̂ maps: ``$SEETHROUGH_ARRAYS/<experiment>`` or None.

    Saving is off unless the environment variable is set (a trial has no
    other way to learn where the results go); the panel plots use the saved
    maps and recompute any that are missing from the trial's seed.
    """
    root = os.environ.get(ARRAYS_ENV)
    return None if not root else Path(root) / experiment


def array_name(seed: int, params: dict[str, Any]) -> str:
    """File stem of a trial's saved arrays: the parameters and the seed."""
    text = json.dumps({k: params[k] for k in sorted(params)}, default=str) + f"#{seed}"
    return f"{zlib.crc32(text.encode('utf-8')):08x}-{seed}"


def _save_arrays(experiment: str, seed: int, params: dict[str, Any], **arrays: Any) -> None:
    folder = array_dir(experiment)
    if folder is None:
        return
    folder.mkdir(parents=True, exist_ok=True)
    target = folder / f"{array_name(seed, params)}.npz"
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as fh:
        np.savez_compressed(fh, **{k: np.asarray(v) for k, v in arrays.items()})
    os.replace(tmp, target)


def _load_arrays(experiment: str, seed: int, params: dict[str, Any]) -> dict[str, Any] | None:
    folder = array_dir(experiment)
    path = None if folder is None else folder / f"{array_name(seed, params)}.npz"
    if path is None or not path.exists():
        return None
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def binary_metrics(alpha_hat: Any, alpha: Any, x: Any, *, alpha_th: float = ALPHA_TH_SIM,
                   x_hat: Any = None, hidden: Any = None) -> dict[str, float]:
    """``nmse_alpha``, ``nmse_binary``, ``misclassified``, ``hidden_misclassified``.

    x̂ = U(α̂ > α_th) unless ``x_hat`` is given (a laser map decides I_f and
    I_o in the integrated methods).  Without ``hidden`` the last is NaN.
    Without α̂ (laser-only map) ``nmse_alpha`` is NaN.
    """
    x = np.asarray(x, dtype=float)
    if x_hat is None:
        x_hat = (np.asarray(alpha_hat, dtype=float) > alpha_th).astype(float)
    xh = np.asarray(x_hat, dtype=float)
    out = {"nmse_binary": float(np.sum((xh - x) ** 2) / np.sum(x ** 2)),
           "misclassified": float(np.sum(xh != x))}
    if alpha_hat is None:
        out["nmse_alpha"] = math.nan
    else:
        a = np.asarray(alpha, dtype=float)
        out["nmse_alpha"] = float(np.sum((np.asarray(alpha_hat, dtype=float) - a) ** 2)
                                  / np.sum(a ** 2))
    if hidden is None:
        out["hidden_misclassified"] = math.nan
    else:
        out["hidden_misclassified"] = float(np.sum((xh != x) & np.asarray(hidden, bool)))
    return out


def _solution_row(result: Any) -> dict[str, Any]:
    sol = result.solution
    return {"solve_time": float(sum(result.timings.values())), "n_iter": int(sol.n_iter),
            "status": sol.status, "solver": sol.solver,
            "tv_constraint": result.parameters.get("constraint", ""),
            "holdout_iterations": result.parameters.get("holdout_iterations", math.nan)}


def reconstruction_trial(seed: int, *, size: int, rate: float, sigma0: float, method: str,
                         sampling: str, map_name: str = MAP, tau_max: int | None = None,
                         tv_max_iter: int | None = None, bcs_stopping: str = "holdout",
                         experiment: str = "") -> dict[str, Any] | list[dict[str, Any]]:
    """One wireless-only reconstruction of the fig13 map (Figs. 4-7).

    With ``$SEETHROUGH_ARRAYS`` set, α̂ is saved under ``experiment`` (see
    :func:`array_dir`).  ``bcs_stopping`` only concerns BCS; TV ignores it (a TV
    task with ``bcs_stopping="tol"`` repeats the ``"holdout"`` one, cheaply).
    """
    data = simulate(seed, size=size, rate=rate, sampling=sampling, sigma0=sigma0,
                    map_name=map_name)
    with warnings.catch_warnings():
        # A solver that stops at its cap warns; the row records status="max_iter".
        warnings.simplefilter("ignore")
        res = reconstruct(method, data["A"], data["y"], data["grid"], sigma0=sigma0,
                          tau_max=tau_max, tv_max_iter=tv_max_iter, bcs_stopping=bcs_stopping,
                          folds_seed=data["folds_seed"])
    if experiment:
        params = {"size": size, "rate": rate, "sigma0": sigma0, "method": method,
                  "sampling": sampling, "bcs_stopping": bcs_stopping}
        _save_arrays(experiment, seed, params, alpha_hat=res.alpha)
    row: dict[str, Any] = {"map": map_name, "m": data["m"]}
    row.update(binary_metrics(res.alpha, data["alpha"], data["x"]))
    row.update(_solution_row(res))
    return row


# --- Fig. 13: integrated vs laser-only vs wireless-only -----------------------------------


def fig13_scenario(seed: int, *, size: int, rate: float, sampling: str, sigma0: float,
                   tau_max: int | None = None, tv_max_iter: int | None = None
                   ) -> dict[str, Any]:
    """The simulated Fig. 13 scenario as a :mod:`seethrough.scenario` mapping.

    The fig13 map on a ``size × size`` grid of 0.1 m cells (a 6.4 m square at
    64), obstacles of α = 20 dB/m (α_th = 0.2·α = 4 dB/m, the scenario's
    default), a laser that drives the perimeter loop 0.15 m outside the
    structure and then in through the entrance at the lower right (Sec. VIII,
    Fig. 13 b), and ``rate`` % of the *map* in wireless measurements from the
    square route (Sec. VIII: 6 % of the map).  BCS takes ζ̂ from Eq. 12 on the
    sample maps and σ_init,comm from a-priori measurements of another
    structure (Fig. 2), τ_max = 500 (noisy); TV the ball constraint.  The
    laser seed and the wireless seed come from the trial seed.  ``tau_max`` /
    ``tv_max_iter`` cap the iterations in the quick grid only.
    """
    res = 0.1
    side = size * res
    laser_ss, wireless_ss = np.random.SeedSequence(seed).spawn(2)
    # Entrance of the fig13 map: columns 10/16-13/16 of the bottom wall (seethrough.maps).
    ex = side * 11.5 / 16
    return {
        "name": "fig13-simulated",
        "grid": {"shape": [size, size], "resolution": res, "origin": [0.0, 0.0]},
        "truth": {"map": MAP, "alpha": 20.0},
        "laser": {"source": "simulate", "waypoints": "perimeter", "margin": 0.15,
                  "start": "lower-right", "entrance": [[ex, -0.15], [ex, side * 5 / 16]],
                  "step": 0.2, "seed": int(laser_ss.generate_state(1)[0])},
        "wireless": {"source": "simulate", "strategy": sampling, "rate": float(rate),
                     "rate_of": "map", "sigma0": float(sigma0),
                     "seed": int(wireless_ss.generate_state(1)[0])},
        "method": {"name": "both", "wireless_only": True,
                   "bcs": {"zeta": "auto", "sigma0": "auto",
                           "max_iter": TAU_MAX_NOISY if tau_max is None else int(tau_max),
                           "tol": EM_TOL},
                   "tv": {"constraint": "auto", "nonneg": True,
                          **({} if tv_max_iter is None else {"max_iter": int(tv_max_iter)})}},
        "output": {"figure": False, "ros_map": False},
    }


def _scenario_rows(res: Any, map_name: str = MAP) -> list[dict[str, Any]]:
    part = res.partition
    x = res.truth
    rows = []
    lsr = {"map": map_name, "method": "laser", "mapping": "laser_only", "solve_time":
           float(res.timings.get("laser", math.nan)), "n_iter": 0, "status": "optimal",
           "solver": "occupancy grid"}
    lsr.update(binary_metrics(None, res.alpha_true, x, x_hat=part.laser_map(),
                              hidden=part.unknown))
    rows.append(lsr)
    for r in res.results.values():
        row = {"map": map_name, "method": r.method,
               "mapping": "integrated" if r.integrated else "wireless_only"}
        row.update(binary_metrics(r.alpha, res.alpha_true, x, x_hat=r.x, hidden=part.unknown,
                                  alpha_th=r.alpha_th))
        row.update(_solution_row(r))
        rows.append(row)
    counts = part.counts
    m = int(res.A.shape[0])
    for row in rows:
        row.update(m=m, unknown_cells=counts["unknown"], free_cells=counts["free"],
                   occupied_cells=counts["occupied"],
                   rate_of_unknown=100.0 * m / max(counts["unknown"], 1),
                   sigma0_hat=float(res.hyper.get("sigma0") or math.nan),
                   zeta_hat=float(res.hyper.get("zeta", math.nan)))
    return rows


def fig13_trial(seed: int, *, size: int, rate: float, sampling: str, sigma0: float,
                tau_max: int | None = None, tv_max_iter: int | None = None,
                experiment: str = "") -> list[dict[str, Any]]:
    """Integrated (Algorithms 1, 2), laser-only and wireless-only maps of one scenario.

    With ``$SEETHROUGH_ARRAYS`` set, the truth, the laser partition and every
    x̂ / α̂ are saved under ``experiment`` for the panel plot.
    """
    from seethrough import pipeline

    sc = fig13_scenario(seed, size=size, rate=rate, sampling=sampling, sigma0=sigma0,
                        tau_max=tau_max, tv_max_iter=tv_max_iter)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = pipeline.compute_scenario(sc, progress=False)
    if experiment:
        params = {"size": size, "rate": rate, "sigma0": sigma0, "sampling": sampling}
        part = res.partition
        arrays = {"truth": res.truth, "free": part.free, "occupied": part.occupied,
                  "unknown": part.unknown}
        for label, r in res.results.items():
            arrays[f"x__{label}"] = r.x
            arrays[f"alpha__{label}"] = r.alpha
        _save_arrays(experiment, seed, params, **arrays)
    return _scenario_rows(res)


# --- plots -------------------------------------------------------------------------------

_LABEL = {("tv", "coordinated"): "TV coordinated", ("tv", "random"): "TV random",
          ("bcs", "coordinated"): "BCS coordinated", ("bcs", "random"): "BCS random"}
_PANELS = (("tv", "coordinated", "holdout", "TV coordinated"),
           ("tv", "random", "holdout", "TV random"),
           ("bcs", "coordinated", "holdout", "BCS coordinated"),
           ("bcs", "random", "holdout", "BCS random"),
           ("bcs", "coordinated", "tol", "BCS coord., printed stop"),
           ("bcs", "random", "tol", "BCS random, printed stop"))
"""Panel columns (method, sampling, BCS stopping rule, title); absent ones are skipped."""
_STYLE = {("tv", "coordinated"): ("tab:blue", "-", "o"), ("tv", "random"): ("tab:blue", "--", "s"),
          ("bcs", "coordinated"): ("tab:red", "-", "o"), ("bcs", "random"): ("tab:red", "--", "s")}


def _save(fig: Any, path: Path) -> Path:
    from seethrough.plotting import save_figure

    return save_figure(fig, path, dpi=110)


def _curves(df: Any, out_dir: Any, *, x: str, name: str, xlabel: str, logx: bool,
            title: str) -> list[Path]:
    """NMSE curves (mean and 95 % interval over trials), both NMSEs side by side (Fig. 6)."""
    from matplotlib.figure import Figure

    from experiments.report import summarise

    if "bcs_stopping" in df:
        df = df[df["bcs_stopping"] != "tol"]
    s = summarise(df, (x, "method", "sampling"), ("nmse_alpha", "nmse_binary"))
    fig = Figure(figsize=(10, 4), layout="constrained")
    axes = fig.subplots(1, 2)
    n_trials = int(df["trial"].nunique())
    floor = 1e-6  # log axes: exact reconstructions (NMSE 0) are drawn at this floor
    for ax, metric, what in zip(axes, ("nmse_alpha", "nmse_binary"),
                                ("NMSE of α̂", "NMSE of x̂ = U(α̂ > α_th)"), strict=True):
        for key, label in _LABEL.items():
            part = s[(s["method"] == key[0]) & (s["sampling"] == key[1])].sort_values(x)
            if part.empty:
                continue
            colour, ls, marker = _STYLE[key]
            mean = np.maximum(part[f"{metric}_mean"].to_numpy(float), floor)
            ax.plot(part[x], mean, color=colour, ls=ls, marker=marker, ms=4, label=label)
            lo = part[f"{metric}_ci_low"].to_numpy(float)
            hi = part[f"{metric}_ci_high"].to_numpy(float)
            if n_trials >= 3 and np.isfinite(lo).any():  # a 2-trial t-interval says little
                ax.fill_between(part[x], np.maximum(lo, floor), np.maximum(hi, floor),
                                color=colour, alpha=0.12, lw=0)
        ax.set_yscale("log")
        if logx:
            ax.set_xscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(f"{what} (0 drawn at {floor:g})")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    band = ", band: 95 % interval" if n_trials >= 3 else ""
    fig.suptitle(f"{title} (mean over {n_trials} trial(s){band})", fontsize=10)
    return [_save(fig, Path(out_dir) / f"{name}.png")]


def _row_int(value: Any) -> int | None:
    """A cap read back from the CSV (empty = None)."""
    return None if value is None or (isinstance(value, float) and math.isnan(value)) else int(
        value)


def _panels(df: Any, out_dir: Any, *, name: str, title: str) -> list[Path]:
    """Reconstruction panels (Figs. 4, 5, 7) of each grid point's first trial.

    α̂ comes from the arrays the trial saved (:func:`array_dir`) or, when they
    are absent, is recomputed from the row's seed; either way the NMSE shown
    is recomputed from α̂ and checked against the table.
    """
    from seethrough.plotting import Panel, plot_panels

    experiment = str(df["experiment"].iloc[0])
    first = df[df["trial"] == df["trial"].min()]
    panels = []
    points = sorted({(float(r.rate), float(r.sigma0)) for r in first.itertuples()})
    size = int(first["size"].iloc[0])
    mismatches = []
    for rate, sigma0 in points:
        rows = first[(first["rate"] == rate) & (first["sigma0"] == sigma0)]
        truth = None
        cells = []
        for method, sampling, stopping, label in _PANELS:
            hit = rows[(rows["method"] == method) & (rows["sampling"] == sampling)]
            if "bcs_stopping" in rows:
                hit = hit[hit["bcs_stopping"] == stopping]
            if hit.empty:
                continue
            row = hit.iloc[0]
            seed = int(row["seed"])
            data = simulate(seed, size=size, rate=rate, sampling=sampling, sigma0=sigma0)
            params = {"size": size, "rate": rate, "sigma0": sigma0, "method": method,
                      "sampling": sampling, "bcs_stopping": stopping}
            saved = _load_arrays(experiment, seed, params)
            if saved is not None:
                alpha_hat = saved["alpha_hat"]
            else:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    alpha_hat = reconstruct(method, data["A"], data["y"], data["grid"],
                                            sigma0=sigma0,
                                            tau_max=_row_int(row.get("tau_max")),
                                            tv_max_iter=_row_int(row.get("tv_max_iter")),
                                            bcs_stopping=stopping,
                                            folds_seed=data["folds_seed"]).alpha
            met = binary_metrics(alpha_hat, data["alpha"], data["x"])
            if not math.isclose(met["nmse_alpha"], float(row["nmse_alpha"]), rel_tol=1e-6,
                                abs_tol=1e-9):
                mismatches.append(label)
            truth = data
            cells.append(Panel(f"{label}, {rate:g} %", np.clip(alpha_hat, 0.0, 1.0),
                               note=f"NMSE α {met['nmse_alpha']:.3g}, "
                                    f"x {met['nmse_binary']:.3g}"))
        if truth is not None:
            noise = "noiseless" if sigma0 == 0 else f"σ0 = {sigma0:g}"
            panels.append(Panel(f"truth ({noise})", truth["x"].astype(float),
                                note=f"m = {truth['m']}"))
            panels.extend(cells)
    if not panels:
        return []
    note = "" if not mismatches else f" (NMSE differs from the table: {mismatches})"
    fig = plot_panels(panels, (size, size), ncols=len(panels) // len(points),
                      suptitle=f"{title}: α̂ clipped to [0, 1] (black = 1), first trial{note}",
                      panel_size=2.4)
    return [_save(fig, Path(out_dir) / f"{name}.png")]


def _plot_fig4_5(df: Any, out_dir: Any) -> list[Path]:
    return _panels(df, out_dir, name="fig4_5_reconstructions",
                   title="Figs. 4-5, noiseless")


def _plot_fig6_noiseless(df: Any, out_dir: Any) -> list[Path]:
    return _curves(df, out_dir, x="rate", name="fig6_noiseless", logx=False,
                   xlabel="wireless measurements, % of the map",
                   title="Fig. 6 left: NMSE vs measurements, noiseless")


def _plot_fig6_noise(df: Any, out_dir: Any) -> list[Path]:
    return _curves(df, out_dir, x="sigma0", name="fig6_noise", logx=True,
                   xlabel="σ0 (dB)", title="Fig. 6 right: NMSE vs σ0 at 15 %")


def _plot_fig7(df: Any, out_dir: Any) -> list[Path]:
    return _panels(df, out_dir, name="fig7_noisy", title="Fig. 7, 15 %, σ0 = 0.1")


_FIG13_PANELS = (("bcs_wireless", "wireless-only BCS"), ("tv_wireless", "wireless-only TV"),
                 ("bcs", "integrated BCS"), ("tv", "integrated TV"))


def _plot_fig13(df: Any, out_dir: Any) -> list[Path]:
    """Fig. 13 panels of the first trial and a bar chart of the errors over all trials."""
    from matplotlib.figure import Figure

    from seethrough.plotting import Panel, laser_image, plot_panels

    paths = []
    experiment = str(df["experiment"].iloc[0])
    first = df[df["trial"] == df["trial"].min()]
    r0 = first.iloc[0]
    seed, size = int(r0["seed"]), int(r0["size"])
    point = {"size": size, "rate": float(r0["rate"]), "sigma0": float(r0["sigma0"]),
             "sampling": str(r0["sampling"])}
    arrays = _load_arrays(experiment, seed, point)
    if arrays is None:
        from seethrough import pipeline

        sc = fig13_scenario(seed, **point, tau_max=_row_int(r0.get("tau_max")),
                            tv_max_iter=_row_int(r0.get("tv_max_iter")))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = pipeline.compute_scenario(sc, progress=False)
        arrays = {"truth": res.truth, "free": res.partition.free,
                  "occupied": res.partition.occupied, "unknown": res.partition.unknown,
                  **{f"x__{k}": r.x for k, r in res.results.items()}}
    unknown = arrays["unknown"].astype(bool)
    panels = [Panel("(a) truth", arrays["truth"].astype(float)),
              Panel("(b) laser only", laser_image(arrays["free"].astype(bool),
                                                  arrays["occupied"].astype(bool)),
                    note=f"I_u {int(unknown.sum())} cells")]
    for letter, (label, title) in zip("cdef", _FIG13_PANELS, strict=True):
        method, mapping = label.split("_")[0], ("wireless_only" if "wireless" in label
                                                 else "integrated")
        hit = first[(first["method"] == method) & (first["mapping"] == mapping)]
        note = "" if hit.empty else (f"wrong {int(hit['misclassified'].iloc[0])}, "
                                     f"in I_u {int(hit['hidden_misclassified'].iloc[0])}")
        panels.append(Panel(f"({letter}) {title}", arrays[f"x__{label}"].astype(float),
                            note=note))
    from seethrough import Grid

    fig = plot_panels(panels, Grid(shape=(size, size), resolution=0.1), ncols=3,
                      unknown=unknown, suptitle=f"Fig. 13 (simulated), first trial, "
                                                f"{point['rate']:g} % of the map")
    paths.append(_save(fig, Path(out_dir) / "fig13_integrated.png"))

    order = [("laser", "laser_only"), ("bcs", "wireless_only"), ("tv", "wireless_only"),
             ("bcs", "integrated"), ("tv", "integrated")]
    fig = Figure(figsize=(11, 3.6), layout="constrained")
    axes = fig.subplots(1, 3)
    for ax, metric in zip(axes, ("hidden_misclassified", "nmse_binary", "nmse_alpha"),
                          strict=True):
        labels, means, errs = [], [], []
        for method, mapping in order:
            v = df[(df["method"] == method) & (df["mapping"] == mapping)][metric]
            v = v.dropna().to_numpy(float)
            if v.size == 0:
                continue
            labels.append(f"{method}\n{mapping.replace('_', ' ')}")
            means.append(v.mean())
            errs.append(1.96 * v.std(ddof=1) / np.sqrt(v.size) if v.size > 1 else 0.0)
        ax.bar(range(len(means)), means, yerr=errs, color="0.6", capsize=3)
        ax.set_xticks(range(len(means)), labels, fontsize=7)
        ax.set_title(metric, fontsize=9)
        ax.grid(True, axis="y", alpha=0.3)
    fig.suptitle(f"Fig. 13 (simulated): mean over {df['trial'].nunique()} trial(s), "
                 "error bars 95 % interval", fontsize=10)
    paths.append(_save(fig, Path(out_dir) / "fig13_integrated_errors.png"))
    return paths


# --- registrations -----------------------------------------------------------------------

_BOTH = {"method": list(METHODS), "sampling": list(SAMPLINGS)}
_CAPS = {"tau_max": [None], "tv_max_iter": [None], "bcs_stopping": ["holdout"]}
"""Iteration caps: the paper's τ_max and the TV solver's default in the full grids."""
_QUICK_CAPS = {"size": [16], "tau_max": [10], "tv_max_iter": [300]}
"""Quick grids (CI): a 16 × 16 map and capped iterations, to check the machinery only."""


def _trial(experiment: str, fn: Any = None) -> Any:
    """The trial function of ``experiment``, told its name (a picklable partial)."""
    return functools.partial(fn or reconstruction_trial, experiment=experiment)


FIG4_5 = register(Experiment(
    name="fig4_5_reconstructions",
    trial=_trial("fig4_5_reconstructions"),
    grid={"size": [64], "rate": [10.0, 15.0], "sigma0": [0.0], **_BOTH, **_CAPS,
          "bcs_stopping": ["holdout", "tol"]},
    quick_grid={**_QUICK_CAPS},
    trials=3,
    quick_trials=1,
    description="Figs. 4-5: fig13 map 64×64, 10 % and 15 % noiseless, TV/BCS × "
                "coordinated/random; BCS also with Algorithm 1's printed stopping rule "
                "(Sec. VI).",
    plot=_plot_fig4_5,
    group_by=GROUP,
    metrics=METRICS,
))

FIG6_NOISELESS = register(Experiment(
    name="fig6_noiseless",
    trial=_trial("fig6_noiseless"),
    grid={"size": [64], "rate": [2.0, 4.0, 6.0, 8.0, 10.0, 15.0, 20.0, 30.0], "sigma0": [0.0],
          **_BOTH, **_CAPS},
    quick_grid={**_QUICK_CAPS, "rate": [5.0, 15.0]},
    trials=3,
    quick_trials=1,
    description="Fig. 6 left: NMSE vs 2-30 % measurements, noiseless, TV/BCS × "
                "coordinated/random (Sec. VI).",
    plot=_plot_fig6_noiseless,
    group_by=GROUP,
    metrics=METRICS,
))

FIG6_NOISE = register(Experiment(
    name="fig6_noise",
    trial=_trial("fig6_noise"),
    grid={"size": [64], "rate": [15.0], "sigma0": [0.01, 0.0316, 0.1, 0.316, 1.0], **_BOTH,
          **_CAPS},
    quick_grid={**_QUICK_CAPS, "sigma0": [0.1, 1.0]},
    trials=3,
    quick_trials=1,
    description="Fig. 6 right: NMSE vs σ0 (0.01-1, log-spaced) at 15 %, TV/BCS × "
                "coordinated/random (Sec. VI).",
    plot=_plot_fig6_noise,
    group_by=GROUP,
    metrics=METRICS,
))

FIG7 = register(Experiment(
    name="fig7_noisy",
    trial=_trial("fig7_noisy"),
    grid={"size": [64], "rate": [15.0], "sigma0": [0.1], **_BOTH, **_CAPS},
    quick_grid={**_QUICK_CAPS},
    trials=3,
    quick_trials=1,
    description="Fig. 7: fig13 map 64×64, 15 % with σ0 = 0.1, TV/BCS × coordinated/random "
                "(Sec. VI).",
    plot=_plot_fig7,
    group_by=GROUP,
    metrics=METRICS,
))

FIG13 = register(Experiment(
    name="fig13_integrated",
    trial=_trial("fig13_integrated", fig13_trial),
    grid={"size": [64], "rate": [6.0], "sampling": ["random"], "sigma0": [0.5],
          "tau_max": [None], "tv_max_iter": [None]},
    quick_grid={"size": [32], "tau_max": [10], "tv_max_iter": [300]},
    trials=5,
    quick_trials=1,
    description="Fig. 13 (simulated): integrated BCS/TV vs laser-only vs wireless-only at "
                "6 % of the map, random rays (Sec. VIII).",
    plot=_plot_fig13,
    group_by=("rate", "sampling", "sigma0", "method", "mapping"),
    metrics=METRICS,
))
