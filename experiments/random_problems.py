"""Randomized comparison of the fast TV solver with the cvxpy ground truth.

``tv_random_problems``
    Each trial draws one small TV problem from its seed (4² to 16² maps; rays
    random, coordinated, repeated, rescaled, empty, through zero cells only,
    dense, few or more than cells; no zero cells, random ones, all but one, a
    row; data consistent, noisy, contradictory, scaled by 1e-6 or 1e6; either
    norm and boundary; f ≥ 0 or not; for the ball radii 0, huge or a fraction of
    ‖b‖; for the penalty μ from 1e-6 to 1e6, over the scale of b) and solves it
    with :func:`seethrough.solvers.tv` at its defaults and with
    ``formulations.tv``.  One row per trial: both statuses and objectives, their
    relative difference ``rel_diff`` (0 below 1e-10·max(1, ‖b‖)), the fast
    solver's certified gap and lower bound,
    ``bound_ok`` (the lower bound is not above cvxpy's certified optimum), the
    indicators ``max_iter`` and ``false_certificate`` (a bound above cvxpy's
    certified optimum, or a certified objective more than 1e-4 above it), its
    iterations and both times.  Where either verdict fails, cvxpy solves the
    problem again scaled to ‖b‖ = 1 at tolerances of 1e-12
    (``ref_tight_status``, ``ref_tight_objective``), and that is the verdict.

The corner cases are the point: a solver that passes the reference problems can
still certify a wrong point or stall on them.  cvxpy + Clarabel is itself
inexact on data scaled by 1e-6 (``optimal_inaccurate``, errors of 2e-4), so
``rel_diff`` is only a verdict where ``ref_status`` is ``"optimal"``.

Run::

    seethrough experiment tv_random_problems --trials 200 --jobs 2 --report
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from experiments.registry import Experiment, register

__all__ = ["random_tv_problem", "random_tv_trial"]

_SHAPES = ((4, 4), (5, 5), (6, 6), (6, 8), (8, 8), (10, 10), (12, 12), (16, 16))
_RAYS = ("random", "coordinated", "repeated", "rescaled", "empty", "zero_only", "dense", "few",
         "many")
_ZEROS = ("none", "random", "all_but_one", "row")
_DATA = ("consistent", "noisy", "contradictory", "small", "large")


def _truth(shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """One to three rectangles of random height (a few negative)."""
    ny, nx = shape
    x = np.zeros(shape)
    for _ in range(int(rng.integers(1, 4))):
        h = int(rng.integers(1, max(2, ny // 2) + 1))
        w = int(rng.integers(1, max(2, nx // 2) + 1))
        i, j = int(rng.integers(0, ny - h + 1)), int(rng.integers(0, nx - w + 1))
        x[i:i + h, j:j + w] = rng.uniform(0.3, 2.0) * rng.choice([1, 1, 1, -1])
    return x


def _zero_mask(shape: tuple[int, int], kind: str, rng: np.random.Generator) -> np.ndarray | None:
    ny, nx = shape
    if kind == "none":
        return None
    if kind == "random":
        return rng.random(shape) < rng.uniform(0.1, 0.4)
    z = np.zeros(shape, dtype=bool)
    if kind == "all_but_one":
        z[:] = True
        z[int(rng.integers(ny)), int(rng.integers(nx))] = False
    else:
        z[int(rng.integers(ny)), :] = True
    return z


def _rays(shape: tuple[int, int], kind: str, rng: np.random.Generator,
          zero: np.ndarray | None) -> np.ndarray:
    from seethrough.rays import ray_matrix
    from seethrough.sampling import sample

    n = shape[0] * shape[1]
    seed = int(rng.integers(1 << 30))
    if kind == "dense":
        m = int(rng.integers(2, max(3, n // 3)))
        return rng.random((m, n)) * (rng.random((m, n)) < 0.5)
    if kind in ("few", "many"):
        m = int(rng.integers(1, 4)) if kind == "few" else int(rng.integers(n + 1, 2 * n))
        tx, rx = sample(shape, "random", m=m, seed=seed)
        return ray_matrix(shape, tx, rx).toarray()
    strategy = kind if kind in ("random", "coordinated") else str(
        rng.choice(["random", "coordinated"]))
    tx, rx = sample(shape, strategy, rate=float(rng.uniform(8, 60)), seed=seed)
    A = ray_matrix(shape, tx, rx).toarray()
    m = A.shape[0]
    some = rng.integers(0, m, size=max(1, m // 3))
    if kind == "repeated":
        A = np.vstack([A, A[some]])
    elif kind == "rescaled":
        A = np.vstack([A, A[some] * rng.uniform(0.1, 5, size=(some.size, 1))])
    elif kind == "empty":
        A = np.vstack([A, np.zeros((max(1, m // 4), n))])
        A = A[rng.permutation(A.shape[0])]
    elif kind == "zero_only" and zero is not None and zero.any():
        cells = np.flatnonzero(zero.ravel())
        extra = np.zeros((max(1, m // 4), n))
        for row in extra:
            cols = rng.choice(cells, size=min(cells.size, int(rng.integers(1, 4))),
                              replace=False)
            row[cols] = rng.uniform(0.2, 1.0, size=cols.size)
        A = np.vstack([A, extra])
    return A


def random_tv_problem(seed: int, constraint: str) -> dict[str, Any]:
    """The trial's problem: ``A`` (sparse), ``b``, ``grid`` (shape), ``kwargs`` for
    ``tv`` / ``formulations.tv`` and the kinds drawn (``rays``, ``zeros``, ``data``)."""
    import scipy.sparse as sp

    if constraint not in ("equality", "ball", "penalty"):
        msg = f"constraint: expected 'equality', 'ball' or 'penalty', got {constraint!r}"
        raise ValueError(msg)
    rng = np.random.default_rng(seed)
    shape = _SHAPES[int(rng.integers(len(_SHAPES)))]
    if rng.random() < 0.5:  # most problems small
        shape = _SHAPES[int(rng.integers(5))]
    rays = _RAYS[int(rng.integers(len(_RAYS)))]
    zeros = _ZEROS[int(rng.choice(4, p=[0.35, 0.35, 0.15, 0.15]))]
    if rays == "zero_only" and zeros == "none":
        zeros = "random"
    zero = _zero_mask(shape, zeros, rng)
    A = _rays(shape, rays, rng, zero)
    nonneg = bool(rng.random() < 0.4)
    x = _truth(shape, rng)
    if nonneg:
        x = np.abs(x)
    if zero is not None:
        x[zero] = 0.0
    data = _DATA[int(rng.choice(5, p=[0.3, 0.25, 0.15, 0.15, 0.15]))]
    b = A @ x.ravel()
    if data in ("noisy", "contradictory"):
        b = b + 0.05 * max(float(np.abs(b).max(initial=0.0)), 1.0) * rng.standard_normal(b.size)
    if data == "contradictory":
        i = int(rng.integers(A.shape[0]))
        A = np.vstack([A, A[i:i + 1]])
        b = np.append(b, b[i] + 1.0 + abs(b[i]))
    scale = {"small": 1e-6, "large": 1e6}.get(data, 1.0)
    b = b * scale
    kwargs: dict[str, Any] = dict(
        norm=("anisotropic", "isotropic")[int(rng.integers(2))], constraint=constraint,
        boundary=("periodic", "neumann")[int(rng.integers(2))], zero=zero, nonneg=nonneg)
    u = rng.random()
    if constraint == "ball":
        nb = float(np.linalg.norm(b))
        kwargs["eps"] = (0.0 if u < 0.15 else 10.0 * nb + scale if u < 0.3
                         else float(rng.uniform(0.01, 0.5)) * max(nb, 1e-300))
    elif constraint == "penalty":
        kwargs["mu"] = (1e-6 if u < 0.2 else 1e6 if u < 0.4
                        else float(10 ** rng.uniform(-1, 2))) / scale
    return {"A": sp.csr_array(A), "b": b, "grid": shape, "kwargs": kwargs, "rays": rays,
            "zeros": zeros, "data": data}


def random_tv_trial(seed: int, *, constraint: str) -> dict[str, Any]:
    """One random problem solved by both solvers (see the module docstring)."""
    import formulations
    from experiments.verification import _timed
    from seethrough.solvers import tv

    p = random_tv_problem(seed, constraint)
    A, b, grid, kw = p["A"], p["b"], p["grid"], p["kwargs"]
    row: dict[str, Any] = {
        "constraint": constraint, "shape": f"{grid[0]}x{grid[1]}", "m": int(A.shape[0]),
        "rays": p["rays"], "zeros": p["zeros"], "data": p["data"], "norm": kw["norm"],
        "boundary": kw["boundary"], "nonneg": kw["nonneg"], "eps": kw.get("eps", math.nan),
        "mu": kw.get("mu", math.nan)}
    fast, row["fast_seconds"], _ = _timed(lambda: tv(A, b, grid, **kw))
    ref, row["cvxpy_seconds"], infeasible = _timed(lambda: formulations.tv(A, b, grid, **kw))
    ref_status, ref_objective = (("infeasible", math.nan) if infeasible is not None
                                 else (ref.status, float(ref.objective)))
    lower = float(fast.info.get("lower_bound", math.nan))
    row.update(fast_status=fast.status, fast_objective=float(fast.objective),
               fast_gap=float(fast.info.get("gap", math.nan)), lower_bound=lower,
               n_iter=int(fast.n_iter), ref_status=ref_status, ref_objective=ref_objective)
    both = fast.status in ("optimal", "max_iter") and ref_status in ("optimal",
                                                                     "optimal_inaccurate")
    # Relative to cvxpy's objective; differences below 1e-10·max(1, ‖b‖) (an optimum of 0
    # that Clarabel returns as 1e-12) count as none.
    floor = 1e-10 * max(1.0, float(np.linalg.norm(b)))
    diff = abs(row["fast_objective"] - ref_objective)
    row["rel_diff"] = ((diff / max(abs(ref_objective), 10.0 * floor) if diff > floor else 0.0)
                       if both else math.nan)
    # A certified lower bound above cvxpy's certified optimum would be a false certificate.
    row["bound_ok"] = _bound_below(lower, ref_objective) if ref_status == "optimal" else None
    row["worse"] = bool(fast.status == "optimal" and ref_status == "optimal"
                        and row["rel_diff"] > 1e-4 and row["fast_objective"] > ref_objective)
    row["ref_tight_status"], row["ref_tight_objective"] = "", math.nan
    if row["bound_ok"] is False or row["worse"]:
        # Clarabel's default tolerances are absolute as well as relative: on data of 1e-6 or
        # 1e6 its point misses A f = b by 7e-10-5e-6 of ‖b‖, and its objective can fall below
        # the optimum (measured: 4 of 3,000 trials, 1.1e-8-8.4e-6 under the fast solver's
        # bound).  A second solve of the problem scaled to ‖b‖ = 1 at tight tolerances is
        # the verdict then.
        tight = _tight_reference(A, b, grid, kw)
        row["ref_tight_status"], row["ref_tight_objective"] = tight
        if tight[0] in ("optimal", "optimal_inaccurate"):
            t_obj = tight[1]
            row["bound_ok"] = _bound_below(lower, t_obj)
            row["worse"] = bool(row["worse"] and abs(row["fast_objective"] - t_obj)
                                > 1e-4 * max(abs(t_obj), 10.0 * floor))
    # Indicators, so that the report's means are fractions of the trials.
    row["max_iter"] = float(fast.status == "max_iter")
    row["false_certificate"] = float(row["bound_ok"] is False or row["worse"])
    return row


def _bound_below(lower: float, optimum: float) -> bool | None:
    """Whether a lower bound is not above an optimum (to 1e-8 of it); None without one."""
    if not math.isfinite(lower):
        return None
    return bool(lower <= optimum + 1e-8 * max(abs(optimum), 1e-12))


_TIGHT = {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12}


def _tight_reference(A: Any, b: np.ndarray, grid: Any, kw: dict) -> tuple[str, float]:
    """cvxpy + Clarabel on the problem with b scaled to unit norm, at tolerances of 1e-12:
    (status, objective in the original units).  The equality and the ball are homogeneous
    (f → f/s, eps → eps/s); the penalty is with μ → μ s, objective (TV + μ/2 ‖Af − b‖²)/s."""
    import formulations

    s = float(np.linalg.norm(b))
    if not s > 0.0:
        return "", math.nan
    kws = dict(kw)
    if kws.get("eps") is not None:
        kws["eps"] = kws["eps"] / s
    if kws.get("mu") is not None:
        kws["mu"] = kws["mu"] * s
    try:
        ref = formulations.tv(A, b / s, grid, solver="CLARABEL", solver_options=_TIGHT, **kws)
    except Exception as exc:  # noqa: BLE001 - a second opinion that fails is recorded, not raised
        return f"error: {type(exc).__name__}", math.nan
    return ref.status, float(ref.objective) * s


TV_RANDOM_PROBLEMS = register(Experiment(
    name="tv_random_problems",
    trial=random_tv_trial,
    grid={"constraint": ["equality", "ball", "penalty"]},
    trials=200,
    quick_trials=1,
    description="Fast TV vs cvxpy on random small problems with corner cases (statuses, "
                "objective differences, whether each certified bound is below cvxpy's).",
    group_by=("constraint",),
    metrics=("max_iter", "false_certificate", "n_iter", "rel_diff", "fast_seconds",
             "cvxpy_seconds"),
))
