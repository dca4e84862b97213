"""Solver verification and speed: the fast solvers against the cvxpy ground truth.

``solver_verification``
    Every stored reference problem (:mod:`formulations.reference`) and every
    variant in it: the fast solver (:func:`seethrough.solvers.tv`, or
    :func:`seethrough.solvers.bcs.posterior` — Eq. 11 at the stored fixed
    hyper-parameters, which is what ``formulations.bcs_map`` solves) and the
    cvxpy formulation re-solved in the same task, side by side.  One row per
    variant: relative objective gap to the stored certified optimum,
    distance to the stored minimiser, feasibility residual, both wall-clock
    times and their ratio.  Infeasible reference variants must be reported
    infeasible by the fast solver.  BCS variants with α ≥ 0 have no fast
    counterpart (the fast BCS has no sign constraint) and are listed as
    ``fast_status = "not available"``.

``solver_speed``
    The speed table: TV (equality, noiseless coordinated 10 %; ball, random
    15 % with σ0 = 0.1) and BCS (the full EM of Algorithm 1 and one MAP
    step at fixed hyper-parameters) on the fig13 map at each size, fast and
    cvxpy timed in the same task on the same data.  The report gives medians
    over trials; ``speedup`` = cvxpy seconds / fast seconds of that task.

Run::

    seethrough experiment solver_verification --report
    seethrough experiment solver_speed --trials 3 --report
"""

from __future__ import annotations

import math
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from experiments.registry import Experiment, register

__all__ = ["bcs_objective", "feasibility", "speed_trial", "verification_trial"]

_QUICK_PROBLEMS = ("fig13-16-coordinated-noiseless", "fig13-16-random-noisy",
                   "room-24-random-noiseless")
QUICK_VARIANTS = ("anisotropic-equality-periodic", "isotropic-ball-neumann",
                  "anisotropic-penalty-periodic-zero", "anisotropic-equality-periodic-nonneg",
                  "bcs-noiseless-zeta0.2", "bcs-noisy-zeta2-zero", "bcs-noiseless-zeta0.2-zero")
"""Variants checked in the quick grid: each constraint, both norms and boundaries, the zero
and nonneg options, both BCS noise models, and (on the noisy problem) infeasible cases."""


def _problem_names() -> list[str]:
    from formulations import reference

    return [spec.name for spec in reference.PROBLEMS]


def feasibility(A: Any, b: Any, x: Any, *, constraint: str, eps: float | None = None,
                zero: Any = None, nonneg: bool = False) -> float:
    """Largest relative violation of the constraints of a TV / BCS problem at ``x``.

    ``equality``: ‖Ax − b‖/max(‖b‖, 1); ``ball``: max(0, ‖Ax − b‖ − ε)/max(ε, 1e-12);
    ``penalty``: 0; plus max |x| on the ``zero`` cells and max(0, −min x) with ``nonneg``.
    """
    x = np.asarray(x, dtype=float)
    r = float(np.linalg.norm(A @ x.ravel() - np.asarray(b, dtype=float)))
    if constraint == "equality":
        v = r / max(float(np.linalg.norm(b)), 1.0)
    elif constraint == "ball":
        v = max(0.0, r - float(eps)) / max(float(eps), 1e-12)
    else:
        v = 0.0
    if zero is not None and np.any(zero):
        v = max(v, float(np.max(np.abs(x[np.asarray(zero, bool)]))))
    if nonneg:
        v = max(v, max(0.0, -float(x.min())))
    return v


def bcs_objective(A: Any, b: Any, grid: Any, alpha: Any, *, zeta: float, sigma: float,
                  sigma0: float, zero: Any = None) -> float:
    """Eq. 11's negative log posterior ‖b − Aα‖²/(2σ0²) + ½ αᵀR⁻¹α at ``alpha``.

    R = (σσᵀ)∘S on the unknown cells, through the factor R = LLᵀ of
    ``formulations.prior_factor`` (αᵀR⁻¹α = ‖w‖² with Lw = α); with σ0 = 0
    only the prior term (the data are a constraint, checked by
    :func:`feasibility`).
    """
    import formulations
    from seethrough.grid import as_grid

    g = as_grid(grid)
    keep = np.ones(g.n, bool) if zero is None else ~np.asarray(zero, bool).ravel()
    cells = np.flatnonzero(keep)
    S = formulations.correlation(g, zeta, cells)
    L, _ = formulations.prior_factor(formulations.prior_cov(np.full(cells.size, sigma), S))
    a = np.asarray(alpha, dtype=float).ravel()
    w = np.linalg.lstsq(L, a[cells], rcond=None)[0]
    value = 0.5 * float(w @ w)
    if sigma0 > 0:
        r = A @ a - np.asarray(b, dtype=float)
        value += float(r @ r) / (2.0 * sigma0**2)
    return value


def _timed(fn: Any) -> tuple[Any, float, str | None]:
    """(result, wall seconds, error message) of ``fn()``; infeasible problems give a message."""
    from formulations import InfeasibleProblemError

    t = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out = fn()
    except InfeasibleProblemError as exc:
        return None, time.perf_counter() - t, str(exc)
    return out, time.perf_counter() - t, None


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / max(float(np.linalg.norm(b)), 1e-12))


def verification_trial(seed: int, *, problem: str, variants: str = "all"
                       ) -> list[dict[str, Any]]:
    """Fast vs cvxpy on the variants of one reference problem (``seed`` is unused).

    ``variants``: ``"all"``, ``"quick"`` (:data:`QUICK_VARIANTS`) or comma-separated keys.
    """
    import formulations
    from formulations import reference
    from seethrough import solvers
    from seethrough.solvers import bcs as bcs_module
    from seethrough.solvers.bcs import InconsistentDataWarning

    ref = reference.load(problem)
    settings = reference.REFERENCE_SETTINGS["CLARABEL"]
    if variants == "all":
        wanted = set(ref.solutions)
    elif variants == "quick":
        wanted = set(QUICK_VARIANTS)
    else:
        wanted = {v.strip() for v in variants.split(",")}
    rows = []
    for key, sol in ref.solutions.items():
        if key not in wanted:
            continue
        kw = dict(sol.kwargs)
        row: dict[str, Any] = {"problem": problem, "variant": key, "kind": sol.kind,
                               "size": int(ref.grid.ny), "m": int(ref.A.shape[0]),
                               "ref_status": sol.status}
        if sol.kind == "tv":
            fast, t_fast, fast_err = _timed(lambda kw=kw: solvers.tv(ref.A, ref.b, ref.grid,
                                                                      **kw))
            cvx, t_cvx, _ = _timed(lambda kw=kw: formulations.tv(
                ref.A, ref.b, ref.grid, solver="CLARABEL", solver_options=settings, **kw))
            infeasible = fast_err is not None or fast.status == "infeasible"
            fast_x = None if infeasible else fast.x
            row.update(fast_status="infeasible" if infeasible else fast.status,
                       n_iter=0 if fast is None else int(fast.n_iter))
            constraint, eps = kw.get("constraint"), kw.get("eps")
        else:
            if kw.get("nonneg"):
                rows.append({**row, "fast_status": "not available", "n_iter": 0})
                continue

            inconsistent: list[bool] = []

            def fast_map(kw: dict[str, Any] = kw, inconsistent: list[bool] = inconsistent
                         ) -> Any:
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always", InconsistentDataWarning)
                    mean, _ = bcs_module.posterior(ref.A, ref.b, ref.grid, zeta=kw["zeta"],
                                                   sigma0=kw["sigma0"], sigma=kw["sigma"],
                                                   zero=kw.get("zero"))
                inconsistent.append(any(issubclass(w.category, InconsistentDataWarning)
                                        for w in caught))
                return mean

            fast_x, t_fast, fast_err = _timed(fast_map)
            cvx, t_cvx, _ = _timed(lambda kw=kw: formulations.bcs_map(
                ref.A, ref.b, ref.grid, solver="CLARABEL", solver_options=settings, **kw))
            # The fast noiseless MAP reports data that no α matches with an
            # InconsistentDataWarning (its mean then interpolates the rays kept by the
            # pivot floor): that is its "infeasible".
            bad = fast_x is None or any(inconsistent)
            row.update(fast_status="infeasible" if bad else "optimal", n_iter=1)
            constraint = "equality" if kw["sigma0"] == 0 else "penalty"
            eps = None
        row.update(fast_seconds=t_fast, cvxpy_seconds=t_cvx,
                   speedup=t_cvx / t_fast if t_fast > 0 else math.nan,
                   cvxpy_status="infeasible" if cvx is None else cvx.status)
        if sol.status == "infeasible" or sol.x is None:
            row["agrees"] = row["fast_status"] == "infeasible"
            if fast_x is not None:
                row["feasibility"] = feasibility(ref.A, ref.b, fast_x, constraint=constraint,
                                                 eps=eps, zero=kw.get("zero"),
                                                 nonneg=bool(kw.get("nonneg")))
            rows.append(row)
            continue
        if fast_x is None:
            row.update(agrees=False)
            rows.append(row)
            continue
        if sol.kind == "tv":
            f_obj = float(fast.objective)
            r_obj = float(sol.objective)
        else:
            args = {"zeta": kw["zeta"], "sigma": kw["sigma"], "sigma0": kw["sigma0"],
                    "zero": kw.get("zero")}
            f_obj = bcs_objective(ref.A, ref.b, ref.grid, fast_x, **args)
            r_obj = bcs_objective(ref.A, ref.b, ref.grid, sol.x, **args)
        gap = (f_obj - r_obj) / max(abs(r_obj), 1e-12)
        feas = feasibility(ref.A, ref.b, fast_x, constraint=constraint, eps=eps,
                           zero=kw.get("zero"), nonneg=bool(kw.get("nonneg")))
        row.update(objective_fast=f_obj, objective_ref=r_obj, objective_gap=gap,
                   x_rel_diff=_rel(np.asarray(fast_x, float), np.asarray(sol.x, float)),
                   feasibility=feas,
                   # Agreement: the fast point is as good as the certified optimum (1e-4
                   # relative, the tests' tolerance) and feasible to 1e-6.
                   agrees=bool(gap <= 1e-4 and feas <= 1e-6))
        if cvx is not None and cvx.status != "error":
            row["cvxpy_objective_gap"] = ((float(cvx.objective) - r_obj) / max(abs(r_obj), 1e-12)
                                          if sol.kind == "tv" else
                                          (bcs_objective(ref.A, ref.b, ref.grid, cvx.x, **args)
                                           - r_obj) / max(abs(r_obj), 1e-12))
        rows.append(row)
    return rows


# --- speed ---------------------------------------------------------------------------------


def speed_trial(seed: int, *, size: int, problem: str) -> list[dict[str, Any]]:
    """Fast and cvxpy on one problem of the fig13 map at ``size``, timed side by side."""
    import formulations
    from experiments.paper import simulate
    from seethrough import solvers
    from seethrough.defaults import EM_TOL, SIGMA_CELL_INIT, TAU_MAX, ZETA
    from seethrough.solvers import bcs as bcs_module

    if problem == "tv_equality":
        data = simulate(seed, size=size, rate=10.0, sampling="coordinated", sigma0=0.0)
        kw = {"constraint": "equality"}
    elif problem == "tv_ball":
        data = simulate(seed, size=size, rate=15.0, sampling="random", sigma0=0.1)
        kw = {"constraint": "ball", "eps": formulations.ball_radius(0.1, data["m"])}
    else:
        data = simulate(seed, size=size, rate=15.0, sampling="random", sigma0=0.0)
        kw = {}
    A, y, grid = data["A"], data["y"], data["grid"]
    rows = []
    if problem.startswith("tv"):
        fast, t_fast, _ = _timed(lambda: solvers.tv(A, y, grid, **kw))
        cvx, t_cvx, _ = _timed(lambda: formulations.tv(A, y, grid, solver="CLARABEL", **kw))
        gap = ((float(fast.objective) - float(cvx.objective)) / max(abs(float(cvx.objective)),
                                                                    1e-12)
               if fast is not None and cvx is not None else math.nan)
        rows.append({"fast_seconds": t_fast, "cvxpy_seconds": t_cvx,
                     "fast_status": fast.status, "n_iter": int(fast.n_iter),
                     "objective_gap": gap})
    elif problem == "bcs_map":
        # One MAP step (Eq. 11) at σ_k = σ_init,cell with a small σ0: the problem cvxpy solves.
        args = {"zeta": ZETA, "sigma0": 0.1, "sigma": SIGMA_CELL_INIT}
        fast, t_fast, _ = _timed(lambda: bcs_module.posterior(A, y, grid, **args)[0])
        cvx, t_cvx, _ = _timed(lambda: formulations.bcs_map(A, y, grid, solver="CLARABEL",
                                                            **args))
        f = bcs_objective(A, y, grid, fast, **args)
        c = bcs_objective(A, y, grid, cvx.x, **args)
        rows.append({"fast_seconds": t_fast, "cvxpy_seconds": t_cvx, "fast_status": "optimal",
                     "n_iter": 1, "objective_gap": (f - c) / max(abs(c), 1e-12)})
    else:  # bcs_em: the whole of Algorithm 1's loop; cvxpy would need one MAP per iteration
        fast, t_fast, _ = _timed(lambda: solvers.bcs(A, y, grid, zeta=ZETA, sigma0=0.0,
                                                     sigma_cell=SIGMA_CELL_INIT, tol=EM_TOL,
                                                     max_iter=TAU_MAX))
        args = {"zeta": ZETA, "sigma0": 0.1, "sigma": SIGMA_CELL_INIT}
        _, t_one, _ = _timed(lambda: formulations.bcs_map(A, y, grid, solver="CLARABEL",
                                                          **args))
        rows.append({"fast_seconds": t_fast, "cvxpy_seconds": t_one * int(fast.n_iter),
                     "cvxpy_note": "one MAP solve x EM iterations", "fast_status": fast.status,
                     "n_iter": int(fast.n_iter), "objective_gap": math.nan})
    for row in rows:
        row.update(m=data["m"], n=int(grid.n),
                   speedup=row["cvxpy_seconds"] / row["fast_seconds"]
                   if row["fast_seconds"] > 0 else math.nan)
    return rows


def _plot_speed(df: Any, out_dir: Any) -> list[Path]:
    from matplotlib.figure import Figure

    from seethrough.plotting import save_figure

    fig = Figure(figsize=(6, 4), layout="constrained")
    ax = fig.subplots()
    med = df.groupby(["problem", "size"])[["fast_seconds", "cvxpy_seconds"]].median()
    for problem, part in med.groupby(level=0):
        sizes = part.index.get_level_values(1)
        line = ax.loglog(sizes, part["fast_seconds"], marker="o", label=f"{problem} fast")[0]
        ax.loglog(sizes, part["cvxpy_seconds"], marker="s", ls="--", color=line.get_color(),
                  label=f"{problem} cvxpy")
    ax.set_xlabel("grid side (cells)")
    ax.set_ylabel("median wall-clock seconds")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    return [save_figure(fig, Path(out_dir) / "solver_speed.png", dpi=110)]


SOLVER_VERIFICATION = register(Experiment(
    name="solver_verification",
    trial=verification_trial,
    grid={"problem": _problem_names(), "variants": ["all"]},
    quick_grid={"problem": list(_QUICK_PROBLEMS), "variants": ["quick"]},
    trials=1,
    quick_trials=1,
    description="Fast TV / BCS solvers vs the cvxpy ground truth on every reference problem "
                "and variant (objective gap, residual, time ratio).",
    group_by=("problem", "variant"),
    metrics=("objective_gap", "x_rel_diff", "feasibility", "fast_seconds", "cvxpy_seconds",
             "speedup"),
))

SOLVER_SPEED = register(Experiment(
    name="solver_speed",
    trial=speed_trial,
    grid={"size": [32, 48, 64], "problem": ["tv_equality", "tv_ball", "bcs_map", "bcs_em"]},
    quick_grid={"size": [32, 64]},
    trials=3,
    quick_trials=1,
    description="Solver speed: fast TV / BCS vs cvxpy (Clarabel) on the fig13 map, side by "
                "side in each task (medians over trials).",
    plot=_plot_speed,
    group_by=("problem", "size"),
    metrics=("fast_seconds", "cvxpy_seconds", "speedup", "n_iter", "objective_gap"),
))
