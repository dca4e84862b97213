"""Randomized comparison of the fast BCS posterior and EM steps with a dense textbook.

``bcs_random_problems``
    Each trial draws one small problem from its seed (4² to 8² maps: the
    textbook works with dense n × n matrices) with the ray kinds and zero masks
    of ``tv_random_problems`` (random, coordinated, repeated, rescaled, empty,
    dense, few or more rays than cells; no zero cells, random ones, all but one,
    a row), ζ from 0.2 to 13 cells, prior deviations σ_k of one value or spread
    over four decades with some exactly 0, and either σ₀ = 0 with noiseless
    data or σ₀ > 0 with noisy data.  For the task's ``form`` and S method it
    compares

    * :func:`seethrough.solvers.bcs.posterior` with Eq. 11 computed here from
      the eigen-decomposition R = H² (no Cholesky, no Woodbury, no R⁻¹):
      Σ = H (I + H Φᵀ Φ H / σ₀²)⁻¹ H and α̂ = Σ Φᵀ y / σ₀², and for σ₀ = 0
      their limit α̂ = H B⁺ y, Σ = H (I − B⁺B) H with B = Φ H;
    * three iterations of :func:`seethrough.solvers.bcs` (σ₀ > 0; ``update``
      "em", Eq. 15, and "fast", MacKay's rule, with the solver's stated
      guards: pruning below ``PRUNE`` · max σ and, for "fast", σ_k kept where
      γ_k ≤ ``GAMMA_FLOOR``) with the same loop written on that textbook
      posterior: α̂ of the last iteration and the next σ.

    σ₀ = 0 is compared only where the noiseless limit is well defined: the
    singular values of B leave a gap (none within 1e-10-1e-5 of the largest,
    about where the solver's pivot floor PIVOT_FLOOR = 1e-13 on C = BBᵀ
    decides) and the data lie in B's range (``posed`` is False otherwise, and
    the row has no errors).

``in_regime`` is False where the task forces the form that ``form="auto"``
would not take (auto takes the measurement form when there are at most as many
rays as active cells, the cell form otherwise).  The measurement form with more
rays than cells has a C = σ₀²I + ΦRΦᵀ of rank at most the number of cells, and
the variance σ_k²(1 − q_k) of the cells the rays pin down keeps the rounding of
q_k ≈ 1 amplified by C's conditioning (measured: errors of 3e-13-1e-9 of σ_k²,
against variances of 1e-8 σ_k² and less); the cell form with fewer rays than
cells works with a p × p factor of S where an m × m system would do.  Such rows are
reported, not failed.  (The truncated S reads C⁻¹ = XXᵀ formed explicitly at the
pairs of rays of each row of W; the rows where that cancels are recomputed as sums of
squares, see ``seethrough.solvers._bcs_engine.QUADRATIC_TOL``.)

One row per trial and task: the relative errors ``mean_error`` and
``var_error`` of the posterior (max |difference| / max |textbook|; for the
variance not below 1e-8 of the largest σ_k², see ``random_bcs_trial``),
``loop_error`` (the larger of the two update rules' errors of α̂ and of the
next σ), ``failed`` (an error above 1e-6 where the problem is posed, or an
exception), the warnings the solver gave, and the time.

``bcs_larger_problems``
    The same draws (``form="auto"``, the posterior only: ``loop_error`` is
    NaN) on 32² to 40² maps with ζ of 0.2 cells (two draws in three) or 0.7,
    for the FFT and the truncated S: sizes where C has about a thousand rays
    and an explicit C⁻¹ cancels most.

Run::

    seethrough experiment bcs_random_problems --trials 100 --jobs 2 --report
    seethrough experiment bcs_larger_problems --trials 50 --jobs 2 --report
"""

from __future__ import annotations

import functools
import math
import time
import warnings
from typing import Any

import numpy as np

from experiments.random_problems import _rays, _truth, _zero_mask
from experiments.registry import Experiment, register

__all__ = ["larger_bcs_trial", "random_bcs_problem", "random_bcs_trial",
           "textbook_posterior"]

_SHAPES = ((4, 4), (4, 5), (5, 5), (6, 6), (6, 8), (8, 8))
_LARGER_SHAPES = ((32, 32), (40, 40), (32, 48))
"""Maps of ``bcs_larger_problems``: 1,024 to 1,600 cells, where the textbook's dense
n × n eigen-decomposition and SVD take a few seconds."""
_LARGER_ZETAS = (0.2, 0.2, 0.7)
"""ζ of ``bcs_larger_problems`` (cells): mostly where ``auto`` truncates S."""
_RAYS = ("random", "coordinated", "repeated", "rescaled", "empty", "dense", "few", "many")
_ZEROS = ("none", "random", "all_but_one", "row")
_ZETAS = (0.2, 0.7, 2.0, 13.0)  # in cells (the grid's resolution is 1)
RTOL = 1e-6
"""Agreement required of the fast solver (the textbook is accurate to about 1e-10 here)."""
_GAP = (1e-10, 1e-5)  # singular values of B in this band (relative) make σ₀ = 0 ill-posed
_LOOP_ITERATIONS = 3


def random_bcs_problem(seed: int, *, shapes: tuple[tuple[int, int], ...] = _SHAPES,
                       zetas: tuple[float, ...] = _ZETAS) -> dict[str, Any]:
    """The trial's problem: A (dense), y, shape, zeta, sigma (ny, nx), sigma0, zero and
    the kinds drawn (the map's shape from ``shapes``, ζ in cells from ``zetas``)."""
    rng = np.random.default_rng(seed)
    shape = shapes[int(rng.integers(len(shapes)))]
    rays = _RAYS[int(rng.integers(len(_RAYS)))]
    zeros = _ZEROS[int(rng.choice(4, p=[0.4, 0.3, 0.15, 0.15]))]
    zero = _zero_mask(shape, zeros, rng)
    A = _rays(shape, rays, rng, zero)
    x = _truth(shape, rng)
    if zero is not None:
        x[zero] = 0.0
    zeta = float(zetas[int(rng.integers(len(zetas)))])
    spread = bool(rng.random() < 0.5)
    sigma = (10.0 ** rng.uniform(-3, 1, size=shape) if spread
             else np.full(shape, float(10.0 ** rng.uniform(-1, 1))))
    if spread:
        sigma[rng.random(shape) < 0.15] = 0.0
    y = A @ x.ravel()
    noisy = bool(rng.random() < 0.6)
    sigma0 = 0.0
    if noisy:
        level = max(float(np.abs(y).max(initial=0.0)), 1.0)
        sigma0 = float(10.0 ** rng.uniform(-3, -0.5)) * level
        y = y + sigma0 * rng.standard_normal(y.size)
    return {"A": A, "y": y, "shape": shape, "zeta": zeta, "sigma": sigma, "sigma0": sigma0,
            "zero": zero, "rays": rays, "zeros": zeros, "spread": spread}


def _correlation(shape: tuple[int, int], zeta: float, cells: np.ndarray) -> np.ndarray:
    """S of Sec. IV-A on unit cells, restricted to ``cells`` (the benchmark's dense S from
    the cell centres' distances, independent of seethrough.correlation)."""
    from experiments.bench_bcs import dense_correlation
    from seethrough.grid import Grid

    return dense_correlation(Grid(shape), zeta)[np.ix_(cells, cells)]


def textbook_posterior(A: np.ndarray, y: np.ndarray, S: np.ndarray, sigma: np.ndarray,
                       sigma0: float) -> dict[str, Any]:
    """Eq. 11 over the given cells through R = H² (see the module docstring).

    Returns mean, var, gamma = 1 − Σ_kk/σ_k² (as (R − Σ)_kk/σ_k², without cancellation),
    trace_asa = tr(AΣAᵀ), resid2, dof = m − Σ(1 − (R⁻¹Σ)_kk) (from
    tr(R⁻¹Σ) = tr((I + BᵀB/σ₀²)⁻¹) on the cells with σ_k > 0), and ``posed`` (σ₀ = 0: a
    gap in B's singular values and y in B's range).
    """
    m, n = A.shape
    mean, var, gamma = np.zeros(n), np.zeros(n), np.zeros(n)
    on = np.flatnonzero(sigma > 0)
    out = {"mean": mean, "var": var, "gamma": gamma, "posed": True, "dof": float(m)}
    if on.size == 0 or m == 0:
        out.update(trace_asa=0.0, resid2=float(y @ y))
        return out
    R = np.outer(sigma[on], sigma[on]) * S[np.ix_(on, on)]
    lam, V = np.linalg.eigh(R)
    H = (V * np.sqrt(np.clip(lam, 0.0, None))) @ V.T
    B = A[:, on] @ H
    # Thin SVD B = U diag(s) Wᵀ: with d = s²/(s² + σ₀²) (1 on the kept s for σ₀ = 0),
    # Σ = H (I − W diag(d) Wᵀ) H, α̂ = H W diag(s/(s² + σ₀²)) Uᵀ y, and R − Σ, γ and
    # tr((I + BᵀB/σ₀²)⁻¹) without forming BᵀB (its square of B's condition lost 2e-5 of
    # α̂ at σ₀ = 0.005, against the solver's 1e-14 by an extended-precision check).
    U, sv, Wt = np.linalg.svd(B, full_matrices=False)
    top = float(sv.max(initial=0.0))
    if sigma0 > 0:
        d = sv**2 / (sv**2 + sigma0**2)
        gain = sv / (sv**2 + sigma0**2)
        out["dof"] = float(m - on.size + (on.size - sv.size) + np.sum(1.0 - d))
    else:
        rel = sv / top if top > 0 else sv
        keep = rel > math.sqrt(_GAP[0] * _GAP[1])
        out["posed"] = bool(not np.any((rel > _GAP[0]) & (rel < _GAP[1])))
        d = keep.astype(float)
        gain = np.where(keep, 1.0 / np.where(keep, sv, 1.0), 0.0)
        inside = U[:, keep] @ (U[:, keep].T @ y)
        if np.linalg.norm(y - inside) > 1e-9 * max(float(np.linalg.norm(y)), 1e-300):
            out["posed"] = False
    HW = H @ Wt.T
    mean[on] = HW @ (gain * (U.T @ y))
    explained = (HW * d) @ HW.T
    Sigma = R - explained
    var[on] = np.diag(Sigma)
    gamma[on] = np.diag(explained) / sigma[on] ** 2
    r = y - A @ mean
    out.update(trace_asa=float(np.trace(A[:, on] @ Sigma @ A[:, on].T)), resid2=float(r @ r))
    return out


def _textbook_loop(A, y, S, sigma, sigma0, update, n_iter):
    """Algorithm 1's loop on :func:`textbook_posterior` with the solver's stated guards."""
    from seethrough.solvers.bcs import GAMMA_FLOOR, PRUNE

    m = A.shape[0]
    s0 = sigma0
    for _ in range(n_iter):
        post = textbook_posterior(A, y, S, sigma, s0)
        mean, var = post["mean"], post["var"]
        if update == "em":
            new = np.sqrt(var + mean**2)
            s0_new = math.sqrt((post["trace_asa"] + post["resid2"]) / m)
        else:
            gamma = post["gamma"]
            info = gamma > GAMMA_FLOOR
            new = np.where(info, np.abs(mean) / np.sqrt(np.maximum(gamma, GAMMA_FLOOR)), sigma)
            s0_new = math.sqrt(post["resid2"] / post["dof"]) if post["dof"] > 0 else s0
        new = np.where(sigma > 0, new, 0.0)
        top = float(new.max(initial=0.0))
        new = np.where(new < PRUNE * top, 0.0, new)
        last_mean = mean
        sigma, s0 = new, s0_new
    return last_mean, sigma


@functools.cache
def _auto_truncates(zeta: float) -> bool:
    """Whether ``bcs``'s ``correlation_method="auto"`` (at its default ``correlation_tol``)
    truncates S at this ζ (in cells) on a grid too large for the dense S."""
    from seethrough.correlation import correlation
    from seethrough.grid import Grid
    from seethrough.solvers.bcs import CORRELATION_TOL

    return correlation(Grid((64, 64)), zeta, method="auto",
                       tol=CORRELATION_TOL).method == "sparse"


def _relative(a: np.ndarray, b: np.ndarray, *, floor: float = 0.0) -> float:
    """max |a − b| / max(max |b|, floor) (the plain difference where both are 0)."""
    scale = max(float(np.abs(b).max(initial=0.0)), floor)
    diff = float(np.abs(np.asarray(a) - b).max(initial=0.0))
    return diff / scale if scale > 0 else diff


def random_bcs_trial(seed: int, *, form: str, correlation_method: str,
                     shapes: tuple[tuple[int, int], ...] = _SHAPES,
                     zetas: tuple[float, ...] = _ZETAS, loops: bool = True) -> dict[str, Any]:
    """One random problem: the fast posterior and (``loops``) the loops against the
    textbook."""
    from seethrough.solvers.bcs import bcs, posterior

    p = random_bcs_problem(seed, shapes=shapes, zetas=zetas)
    A, y, shape, zeta, zero = p["A"], p["y"], p["shape"], p["zeta"], p["zero"]
    unknown = (np.arange(A.shape[1]) if zero is None else np.flatnonzero(~zero.ravel()))
    S = _correlation(shape, zeta, unknown)
    sig_u = p["sigma"].ravel()[unknown]
    opts = {"zeta": zeta, "zero": zero, "form": form, "correlation_method": correlation_method,
            "correlation_tol": 0.0 if correlation_method != "sparse" else 1e-13}
    row: dict[str, Any] = {
        "shape": f"{shape[0]}x{shape[1]}", "m": int(A.shape[0]), "n_unknown": int(unknown.size),
        "rays": p["rays"], "zeros": p["zeros"], "zeta": zeta, "spread": p["spread"],
        "sigma0": p["sigma0"], "form": form, "correlation_method": correlation_method}
    ref = textbook_posterior(A[:, unknown], y, S, sig_u, p["sigma0"])
    row["posed"] = ref["posed"]
    caught: list[str] = []
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            mean, var = posterior(A, y, shape, sigma0=p["sigma0"], sigma=p["sigma"], **opts)
            row["mean_error"] = _relative(mean.ravel()[unknown], ref["mean"])
            # Relative to max Σ_kk, but not below 1e-8 of the prior's max σ_k²: the
            # measurement form gives Σ_kk = σ_k²(1 − q_k), to about 1e-16 σ_k², so the
            # variance of a cell the data pin down (q_k ≈ 1) carries that rounding.
            row["var_error"] = _relative(var.ravel()[unknown], ref["var"],
                                         floor=1e-8 * float(np.max(sig_u, initial=0.0)) ** 2)
            errors = []
            if loops and p["sigma0"] > 0:
                for update in ("em", "fast"):
                    sol = bcs(A, y, shape, sigma0=p["sigma0"], sigma_cell=p["sigma"],
                              update=update, tol=1e-300, max_iter=_LOOP_ITERATIONS, **opts)
                    x_ref, s_ref = _textbook_loop(A[:, unknown], y, S, sig_u, p["sigma0"],
                                                  update, _LOOP_ITERATIONS)
                    errors += [_relative(sol.x.ravel()[unknown], x_ref),
                               _relative(sol.info["sigma_next"].ravel()[unknown], s_ref)]
            row["loop_error"] = max(errors) if errors else math.nan
            caught = sorted({f"{w.category.__name__}" for w in seen
                             if not issubclass(w.category, DeprecationWarning)})
        row["exception"] = ""
    except Exception as exc:  # noqa: BLE001 - a failure is the finding: record it
        row.update(mean_error=math.nan, var_error=math.nan, loop_error=math.nan,
                   exception=f"{type(exc).__name__}: {exc}"[:200])
    row["seconds"] = time.perf_counter() - t0
    row["warnings"] = " ".join(caught)
    if not row["posed"]:
        # No reference: the noiseless limit is not defined to the precision compared.
        row.update(mean_error=math.nan, var_error=math.nan, loop_error=math.nan)
    worst = max((v for v in (row["mean_error"], row["var_error"], row["loop_error"])
                 if not math.isnan(v)), default=math.nan)
    row["worst_error"] = worst
    active = int(np.count_nonzero(sig_u > 0))
    row["in_regime"] = ((form == "auto" or (form == "measurement") == (A.shape[0] <= active))
                        and (correlation_method != "sparse" or _auto_truncates(zeta)))
    row["failed"] = float(bool(row["exception"]) or (row["posed"] and row["in_regime"]
                                                     and not worst <= RTOL))
    return row


BCS_RANDOM_PROBLEMS = register(Experiment(
    name="bcs_random_problems",
    trial=random_bcs_trial,
    grid={"form": ["auto", "measurement", "cell"],
          "correlation_method": ["dense", "fft", "sparse"]},
    trials=100,
    quick_trials=1,
    description="Fast BCS posterior and EM steps vs a dense textbook on random small problems "
                "with corner cases (every algebraic form and S method).",
    group_by=("form", "correlation_method"),
    metrics=("failed", "mean_error", "var_error", "loop_error", "seconds"),
))


def larger_bcs_trial(seed: int, *, correlation_method: str) -> dict[str, Any]:
    """A trial of ``random_bcs_trial`` (``form="auto"``, the posterior only) on a 32² to
    40² map, ζ of 0.2 (two draws in three) or 0.7 cells."""
    return random_bcs_trial(seed, form="auto", correlation_method=correlation_method,
                            shapes=_LARGER_SHAPES, zetas=_LARGER_ZETAS, loops=False)


BCS_LARGER_PROBLEMS = register(Experiment(
    name="bcs_larger_problems",
    trial=larger_bcs_trial,
    grid={"correlation_method": ["fft", "sparse"]},
    trials=50,
    quick_trials=1,
    description="Fast BCS posterior vs the dense textbook on random 32² to 40² problems "
                "with ζ of 0.2-0.7 cells (FFT and truncated S, at sizes where C has about a "
                "thousand rays).",
    group_by=("correlation_method",),
    metrics=("failed", "mean_error", "var_error", "loop_error", "seconds"),
))
