"""Bayesian compressive sensing with EM hyper-parameters: the estimation step of Algorithm 1.

:func:`bcs` runs Algorithm 1's loop (Sec. IV of the paper): the MAP estimate
α̂ and posterior covariance Σ̂ of Eq. 11 under the prior R = (σσᵀ) ∘ S of
Sec. IV-A, then new hyper-parameters σ₀, σ_k by EM (Eq. 15) or by the faster
fixed-point rule of MacKay / Tipping, until max_k |log(σ_k^(τ+1)/σ_k^τ)| < tol.
:func:`posterior` gives Eq. 11 at fixed hyper-parameters.  Only the cells
outside ``zero`` are unknowns (α_f = 0, Eq. 8).

How it is computed (details in :mod:`seethrough.solvers._bcs_engine`):

* R⁻¹ is never formed.  With m measurements and p cells of σ_k > 0 the
  measurement-space (Woodbury) form α̂ = RAᵀC⁻¹y, Σ = R − RAᵀC⁻¹AR with
  C = σ₀²I + ARAᵀ (m × m) is used when m ≤ p, the cell-space form (p × p,
  through a factor of S) otherwise; both hold for σ₀ = 0.
* S is applied by :mod:`seethrough.correlation` without the dense n × n
  matrix when n is large: FFT circulant embedding (exact; for rays of a few
  grid lengths the same S is applied directly from its kernel table), or
  truncation at a radius with Gershgorin bound ``correlation_tol`` on
  ‖S − Ŝ‖₂ (ζ small against the resolution), or the dense matrix for at most
  1024 cells.
"""

from __future__ import annotations

import math
import time
import warnings
from typing import Any

import numpy as np
import pandas as pd

from seethrough._validation import (
    check_array,
    check_choice,
    check_mask,
    check_matrix,
    check_scalar,
    check_vector,
    fail,
)
from seethrough.correlation import METHODS, correlation
from seethrough.defaults import EM_TOL, SIGMA0_INIT, SIGMA_CELL_INIT, TAU_MAX
from seethrough.grid import as_grid
from seethrough.solution import (
    ERROR,
    MAX_ITER,
    OPTIMAL,
    BCSSolution,
    InconsistentDataWarning,
    warn_not_converged,
)
from seethrough.solvers._bcs_engine import PIVOT_FLOOR, Posterior, PosteriorEngine
from seethrough.solvers._blas import single_threaded
from seethrough.solvers._threads import ThreadChoice

__all__ = [
    "CORRELATION_TOL",
    "INCONSISTENT_RTOL",
    "FORMS",
    "GAMMA_FLOOR",
    "InconsistentDataWarning",
    "PIVOT_FLOOR",
    "PRUNE",
    "RUNAWAY",
    "UPDATES",
    "bcs",
    "posterior",
]

UPDATES = ("em", "fast")
FORMS = ("auto", "measurement", "cell")

PRUNE = 1e-7
"""Pruning threshold: σ_k < PRUNE · max_j σ_j is set to 0 (the cell leaves the unknowns).

σ_k = 0 is a fixed point of both updates (R's row k vanishes, so α̂_k = Σ_kk = 0).
A cell below the threshold adds less than PRUNE² ≈ 1e-14 (relative) to C = σ₀²I + ARAᵀ,
i.e. below the pivot floor, so pruning it changes nothing that double precision resolves."""

FLOORED_RTOL = 1e-9
"""``bcs`` with σ₀ = 0 warns when the rays the pivot floor leaves out are missed by more
than this fraction of ‖y‖ (rounding leaves 1e-12-2e-10 on consistent data, the latter in
the adaptive planning runs of the tests; seen on a 5 × 5 run whose σ_k spanned 7 decades:
1.2e-7, with α̂ 1-2 % of max |α̂| from the exact MAP)."""
INCONSISTENT_RTOL = 1e-6
"""``posterior`` with σ₀ = 0 warns when ‖y − Φα̂‖ exceeds this fraction of ‖y‖ (rounding
leaves ~1e-12 on consistent data whose dependent rays the pivot floor drops)."""


RUNAWAY = 1e3
"""A warning is given when max |α̂_k| · max |Φ_ik| exceeds this multiple of max |y_i|.

No single cell of a map that the rays measure can add to one ray a thousand times the
largest measurement unless neighbours cancel it: the σ_k of Eq. 15 have run away
(measured on 24 × 24 cells of 0.1 m, 86 noisy rays, ζ = 0.2 m, σ₀ = 0.7 at the start:
one σ_k grew to 8e9, relative pruning then removed all but 8 cells, and the run
"converged" with |α̂| up to 3e9 dB/m against max |y| = 16 dB and ray weights ≤ 0.14 m;
healthy runs stay within a factor of a few)."""

GAMMA_FLOOR = 1e-10
"""update="fast": a cell with γ_k ≤ GAMMA_FLOOR (the data say nothing about it) keeps its σ_k."""

CORRELATION_TOL = 1e-6
"""Default Gershgorin bound on ‖S − Ŝ‖₂ when S may be truncated (``correlation_tol``).

R changes by at most this fraction of max σ_k² — far below any modelling precision of ζ.
It only matters for grids above 1024 unknown cells with ζ small against the resolution;
0 forces an exact S (dense or FFT)."""


def _unknown_cells(grid: Any, zero: Any) -> np.ndarray:
    z = check_mask("zero", zero, grid.shape)
    return np.arange(grid.n) if z is None else np.flatnonzero(~z.ravel())


def _sigma_vector(name: str, value: Any, grid: Any, unknown: np.ndarray, *,
                  positive: bool) -> np.ndarray:
    if np.ndim(value) == 0:
        s = check_scalar(name, value, low=0.0, low_inclusive=not positive)
        return np.full(unknown.size, s)
    arr = check_array(name, value)
    if arr.shape != grid.shape:
        fail(name, f"a number or an array of shape {grid.shape}", arr)
    if (arr < 0).any():
        fail(name, "standard deviations >= 0", arr)
    return arr.ravel()[unknown].copy()


def _engine(A: Any, y: Any, grid: Any, zeta: Any, zero: Any, correlation_method: str,
            correlation_tol: Any, form: str) -> tuple[Any, np.ndarray, PosteriorEngine]:
    g = as_grid(grid)
    A = check_matrix("A", A, g.n)
    if A.shape[0] < 1:
        fail("A", "at least one row (measurement)", A)
    y = check_vector("y", y, A.shape[0])
    zeta = check_scalar("zeta", zeta, low=0.0, low_inclusive=False)
    check_choice("correlation_method", correlation_method, METHODS)
    ctol = check_scalar("correlation_tol", correlation_tol, low=0.0)
    check_choice("form", form, FORMS)
    unknown = _unknown_cells(g, zero)
    S = correlation(g, zeta, cells=unknown, method=correlation_method, tol=ctol)
    return g, unknown, PosteriorEngine(A[:, unknown], y, S, form=form)


def _embed(values: np.ndarray, grid: Any, unknown: np.ndarray) -> np.ndarray:
    out = np.zeros(grid.n)
    out[unknown] = values
    return out.reshape(grid.shape)


@single_threaded
def posterior(
    A: Any,
    y: Any,
    grid: Any,
    *,
    zeta: float,
    sigma0: float,
    sigma: Any,
    zero: Any = None,
    correlation_method: str = "auto",
    correlation_tol: float = CORRELATION_TOL,
    form: str = "auto",
) -> tuple[np.ndarray, np.ndarray]:
    """Posterior mean and variance of Eq. 11 at fixed hyper-parameters.

    α̂ = (1/σ₀²) Σ Φ_Uᵀ y and Σ = (Φ_UᵀΦ_U/σ₀² + R_U⁻¹)⁻¹ (Eq. 11) with
    R = (σσᵀ) ∘ S (Sec. IV-A), over the unknown cells U (outside ``zero``;
    α_f = 0 as in Eq. 8), evaluated in the equivalent forms that need neither
    R⁻¹ nor σ₀ > 0.  With σ₀ = 0 the result is the noiseless limit
    α̂ = RΦᵀ(ΦRΦᵀ)⁺y, Σ = R − RΦᵀ(ΦRΦᵀ)⁺ΦR.

    Parameters
    ----------
    A : sparse or dense matrix (m, ny*nx)
        Φ (:func:`seethrough.rays.ray_matrix`).
    y : array (m,)
        Centred RSSI ỹ.
    grid : Grid or (ny, nx)
    zeta : float
        ζ in metres, > 0.
    sigma0 : float
        σ₀ ≥ 0.
    sigma : float or array (ny, nx)
        σ_k ≥ 0 (read on the unknown cells; σ_k = 0 pins cell k to 0).
    zero : bool array (ny, nx), optional
        Cells fixed to 0 (I_f).
    correlation_method, correlation_tol
        How S is applied (:func:`seethrough.correlation.correlation`).
    form : {"auto", "measurement", "cell"}
        Force one of the two algebraic forms (for checks; "auto" picks the
        smaller system).

    Returns
    -------
    (mean, variance) : two arrays (ny, nx)
        α̂ and diag Σ, both 0 on fixed cells.

    Warns
    -----
    InconsistentDataWarning
        With σ₀ = 0 when no α satisfies Φα = y (‖y − Φα̂‖ > ``INCONSISTENT_RTOL``
        ‖y‖): the noiseless posterior does not exist (``formulations.bcs_map``
        reports such data as infeasible); the mean returned interpolates the
        rays kept by the pivot floor.

    Examples
    --------
    >>> import numpy as np
    >>> A = np.array([[1.0, 1.0]])
    >>> mean, var = posterior(A, [2.0], (1, 2), zeta=1e-3, sigma0=0.0, sigma=1.0)
    >>> mean.round(6).tolist(), var.round(6).tolist()
    ([[1.0, 1.0]], [[0.5, 0.5]])
    """
    g, unknown, engine = _engine(A, y, grid, zeta, zero, correlation_method, correlation_tol,
                                 form)
    s0 = check_scalar("sigma0", sigma0, low=0.0)
    s = _sigma_vector("sigma", sigma, g, unknown, positive=False)
    post = engine.posterior(s, s0)
    if not _check_finite(post):
        msg = ("posterior: the mean or variance is not finite (overflow: sigma or y too large "
               "for double precision)")
        raise FloatingPointError(msg)
    y_norm = float(np.linalg.norm(engine.y))
    if s0 == 0 and math.sqrt(max(post.resid2, 0.0)) > INCONSISTENT_RTOL * max(y_norm, 1e-300):
        # The noiseless posterior exists only for data some α explains exactly; here
        # the rays kept by the pivot floor are interpolated and the others are not.
        warnings.warn(
            f"posterior: sigma0 = 0 but no map explains the data exactly (residual "
            f"{math.sqrt(post.resid2):.3g} of ‖y‖ = {y_norm:.3g} on {post.rank} of {engine.m} "
            "rays kept); the mean interpolates the kept rays only. Use sigma0 > 0 for noisy "
            "data", InconsistentDataWarning, stacklevel=3)
    return _embed(post.mean, g, unknown), _embed(post.var, g, unknown)


def _check_finite(post: Posterior) -> bool:
    return bool(np.all(np.isfinite(post.mean)) and np.all(np.isfinite(post.var)))


def _map_objective(post: Posterior, sigma0: float) -> float:
    """Eq. 11's MAP objective ‖y − Φα̂‖²/(2σ₀²) + ½α̂ᵀR⁻¹α̂ (½α̂ᵀR⁻¹α̂ when σ₀ = 0)."""
    data = post.resid2 / (2 * sigma0**2) if sigma0 > 0 else 0.0
    return data + 0.5 * post.quad


@single_threaded
def bcs(
    A: Any,
    y: Any,
    grid: Any,
    *,
    zeta: float,
    sigma0: float = SIGMA0_INIT,
    sigma_cell: Any = SIGMA_CELL_INIT,
    update: str = "em",
    tol: float = EM_TOL,
    max_iter: int = TAU_MAX,
    zero: Any = None,
    correlation_method: str = "auto",
    correlation_tol: float = CORRELATION_TOL,
    form: str = "auto",
) -> BCSSolution:
    """BCS estimate of α with hyper-parameters by EM (Algorithm 1, Eqs. 8-15).

    Iteration τ (τ = 0, 1, ..., ``max_iter`` − 1):

    1. α̂^τ, Σ̂^τ of Eq. 11 with σ₀^τ, σ^τ and the correlated prior
       R = (σσᵀ) ∘ S, [S]_{k1k2} = exp(−‖ξ_k1 − ξ_k2‖/ζ) (footnote 5: the
       correlation is used here).
    2. New hyper-parameters.  ``update="em"`` is Eq. 15, derived for ζ → 0
       (R diagonal) as in the paper::

           σ₀² ← (tr(Φ Σ̂ Φᵀ) + ‖y − Φα̂‖²) / m,     σ_k² ← Σ̂_kk + α̂_k².

       ``update="fast"`` is MacKay's fixed point, the faster rule of the BCS
       literature (Tipping 2001, "Sparse Bayesian learning and the relevance
       vector machine": α_k ← γ_k/μ_k², β⁻¹ ← ‖t − Φμ‖²/(N − Σγ)) written for
       σ_k = α_k^(−1/2), with the same ζ → 0 simplification for the cells::

           γ_k = 1 − Σ̂_kk/σ_k²,   σ_k² ← α̂_k² / γ_k,
           σ₀² ← ‖y − Φα̂‖² / (m − Σγ),  Σγ = tr(I − R⁻¹Σ̂) = m − σ₀² tr C⁻¹,

       where Σγ, the number of well-determined parameters, is taken for the
       correlated R (it equals Σ_k γ_k when S = I).
    3. Stop when max_k |log(σ_k^(τ+1)/σ_k^τ)| < ``tol`` (over the cells
       still active, and no cell pruned in this iteration), with
       |log(σ₀^(τ+1)/σ₀^τ)| counted among them once σ₀² is above the pivot
       floor of C (below it the posterior does not depend on σ₀).  Otherwise,
       after ``max_iter`` iterations, ``status="max_iter"`` and a
       :class:`~seethrough.ConvergenceWarning`.

    Guards (none of them changes the result when C = σ₀²I + ΦRΦᵀ is well
    conditioned and no σ_k collapses; there is no jitter and no lower floor on
    σ_k other than pruning):

    * no R⁻¹: the Woodbury (m ≤ p) or cell-space form is used, never an
      inverse of R or an explicit inverse of an ill-conditioned C; the cell
      form takes the eigenvalues of HᵀH from the SVD of H (accurate when the
      σ_k span many decades) and uses all of them unless σ₀ is below the SVD's
      resolution (``_bcs_engine.RESOLVED_SIGMA0``), where it is the σ₀ → 0 limit;
    * pivot floor: C is factored by Cholesky over a numerically maximal set
      of rays — every pivot above ``PIVOT_FLOOR · max C_ii``, and every ray
      left out with a conditional variance given the kept ones at or below
      it (the left-out rays are numerically combinations of the kept ones);
      the set is found by complete pivoting, or taken over from the previous
      EM iteration when it still satisfies both conditions — with σ₀ = 0
      this is the noiseless limit α̂ = RΦᵀ(ΦRΦᵀ)⁺y of consistent data,
      computed in a stable way.  The returned posterior is computed afresh
      (without the previous iteration's set) whenever the last one started
      from it, so that ``posterior`` at the returned (σ₀, σ) gives x again;
    * σ₀ from 0: an Eq. 15 update whose σ₀² is below the pivot floor
      (rounding of two exact zeros, see below) keeps σ₀ = 0;
    * rays that meet no unknown, active cell (e.g. clipped past a corner of
      the grid) are left out of C; they still count in the σ₀ update
      (residual y_i, no variance);
    * pruning: σ_k < ``PRUNE`` · max σ is set to 0 and the cell leaves the
      unknowns (σ_k = 0 is a fixed point of both rules);
    * ``update="fast"``: cells with γ_k ≤ ``GAMMA_FLOOR`` keep σ_k; σ₀ is
      kept when m − Σγ = 0 (then ‖y − Φα̂‖ = 0 too: the noiseless limit 0/0);
    * numerical values that are not finite stop the loop with
      ``status="error"`` and the last finite posterior.

    Warnings (``RuntimeWarning``) at the end of a run whose result is not what
    its hyper-parameters suggest: σ₀ = 0 and rays left out by the pivot floor
    that the posterior misses by more than ``FLOORED_RTOL`` · ‖y‖; σ₀ > 0
    with σ₀² below the pivot floor and
    rays left out that are not exact repeats (``info["floored_rays"]``: x is
    the posterior given the kept rays, the σ₀ → 0 limit on the others, not
    the posterior at σ₀, which ``formulations.bcs_map`` computes); σ_k that
    ran away (``info["amplification"]`` = max|α̂|·max|Φ|/max|y| above
    ``RUNAWAY``); no ray meeting a cell with σ_k > 0 (α̂ = 0, σ₀ takes the
    data).

    σ₀ = 0 (the paper's noiseless setting, σ_init,comm = 0).  The posterior
    then interpolates the data: on the kept rays y − Φα̂ = σ₀²C⁻¹y = 0 and
    tr(ΦΣ̂Φᵀ) = σ₀²(m − σ₀² tr C⁻¹) = 0, both exactly, so Eq. 15 gives
    σ₀ = 0 again (and the fast rule 0/0, kept at 0): σ₀ stays 0 as long as C
    has full rank (in floating point the two terms are rounding, 1e-36-1e-20,
    which the guard above keeps from making σ₀ a noise level of 1e-18-1e-10).
    If rays are dropped by the floor, their residual and
    conditional variance (rounding-level for consistent data, real for
    contradictory data such as a repeated ray with two values) make σ₀ ≥ 0
    small, and the next iterations are the noisy model with that σ₀.

    A note on quality: with σ₀ = 0 the evidence is unbounded (it grows as σ_k
    collapse), and EM with the ζ → 0 update is not the EM of the correlated
    model.  Iterating can make α̂ worse than the first MAP, and for ζ of a
    few cells σ_k can grow without bound; this is the iteration itself (it is
    reproduced by an orthogonal-factor implementation and is insensitive to
    perturbations of the start), not rounding.  ``experiments/bench_bcs.py``
    measures it.

    Parameters
    ----------
    A : sparse or dense matrix (m, ny*nx)
        Φ (:func:`seethrough.rays.ray_matrix`).
    y : array (m,)
        Centred RSSI ỹ = Φα + ω.
    grid : Grid or (ny, nx)
    zeta : float
        ζ̂ in metres, > 0 (Eq. 12 / :mod:`seethrough.zeta`).
    sigma0 : float, default 0.0
        σ_init,comm ≥ 0.
    sigma_cell : float or array (ny, nx), default 1.0
        σ_init,cell > 0 (an array may hold 0 to pin cells).
    update : {"em", "fast"}
    tol : float, default 1e-3
        Stopping tolerance on max_k |log(σ_k^(τ+1)/σ_k^τ)|, > 0.
    max_iter : int, default 150
        τ_max, ≥ 1.
    zero : bool array (ny, nx), optional
        Cells fixed to 0 (I_f, α_f = 0 in Eq. 8); the unknowns are the others.
    correlation_method : {"auto", "dense", "fft", "sparse"}
        How S is applied (:func:`seethrough.correlation.correlation`).
    correlation_tol : float, default CORRELATION_TOL
        Allowed Gershgorin bound on ‖S − Ŝ‖₂ if S is truncated (0: exact S).
    form : {"auto", "measurement", "cell"}
        Force one algebraic form (checks only).

    Returns
    -------
    BCSSolution
        ``x`` = α̂ (ny, nx) of the last E-step, ``variance`` its diag Σ̂
        (0 on fixed and pruned cells), ``sigma0`` / ``sigma`` the
        hyper-parameters that α̂ was computed with (so
        ``posterior(..., sigma0=sol.sigma0, sigma=sol.sigma)`` gives ``x``
        again), ``objective`` Eq. 11's MAP objective at α̂, ``history`` one
        row per iteration (``iteration, log_evidence, sigma0, max_log_change,
        n_active, rank, form``; the log-evidence log N(y; 0, σ₀²I + ΦRΦᵀ) is
        over the kept rays).  ``info`` has the next hyper-parameters
        (``sigma0_next``, ``sigma_next``), the S representation and the
        guard counts (``n_exact_quadratic``: rows of diag Σ that the truncated S's
        selected inverse would miss and that were recomputed as sums of squares,
        over all iterations).

    Examples
    --------
    >>> import numpy as np
    >>> A = np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 1.0]])
    >>> sol = bcs(A, [1.0, 1.0], (1, 3), zeta=0.2, max_iter=500)
    >>> sol.status, sol.x.round(3).tolist()
    ('optimal', [[0.0, 1.0, 0.0]])
    """
    t0 = time.perf_counter()
    g, unknown, engine = _engine(A, y, grid, zeta, zero, correlation_method, correlation_tol,
                                 form)
    s0 = check_scalar("sigma0", sigma0, low=0.0)
    sigma = _sigma_vector("sigma_cell", sigma_cell, g, unknown, positive=True)
    update = check_choice("update", update, UPDATES)
    tol = check_scalar("tol", tol, low=0.0, low_inclusive=False)
    max_iter = int(check_scalar("max_iter", max_iter, low=1, integer=True))
    m = engine.m

    rows: list[dict[str, Any]] = []
    status = MAX_ITER
    post: Posterior | None = None
    used_sigma, used_s0 = sigma, s0
    change = math.inf
    n_pruned = n_gamma_kept = 0
    # The posterior's parallel kernels stall when the second core is busy: each EM
    # iteration runs on both cores or on one, whichever has been faster (same bits).
    threads = ThreadChoice(probe_every=75, burst=2)
    for it in range(max_iter):
        cand = threads(engine.posterior, sigma, s0)
        if not _check_finite(cand):
            status = ERROR
            break
        post, used_sigma, used_s0 = cand, sigma, s0
        if update == "em":
            new = np.sqrt(post.var + post.mean**2)
            s0_new = math.sqrt(max(post.trace_asa + post.resid2, 0.0) / m)
        else:
            informative = post.gamma > GAMMA_FLOOR
            n_gamma_kept += int(np.count_nonzero(~informative & (sigma > 0)))
            new = np.where(informative, np.abs(post.mean) / np.sqrt(np.maximum(post.gamma,
                                                                                GAMMA_FLOOR)),
                           sigma)
            s0_new = (math.sqrt(post.resid2 / post.noise_dof) if post.noise_dof > 0 else s0)
        new = np.where(sigma > 0, new, 0.0)
        top = float(new.max()) if new.size else 0.0
        pruned_now = (new < PRUNE * top) & (new > 0) | ((new == 0) & (sigma > 0))
        new = np.where(new < PRUNE * top, 0.0, new)
        n_pruned += int(np.count_nonzero(pruned_now))
        both = (new > 0) & (sigma > 0)
        change = float(np.max(np.abs(np.log(new[both] / sigma[both])))) if both.any() else 0.0
        # σ₀ is a hyper-parameter too: its change counts once σ₀² is above the pivot floor
        # of C = σ₀²I + K (below it the posterior does not see σ₀).  Without this a run
        # whose cells were all pruned stopped at σ₀ ≈ 4e-9 with σ₀'s next value 0.36.
        floor0 = PIVOT_FLOOR * max(engine._max_prior_diag(sigma), s0**2)
        if s0 == 0 and s0_new**2 <= floor0:
            # From σ₀ = 0 with every ray kept both terms of Eq. 15 are 0 but for rounding
            # (seen: σ₀ = 9e-18-8e-11, which made the objective's ‖y − Φα̂‖²/2σ₀² 1e18);
            # a σ₀² below the pivot floor is not seen by the posterior: σ₀ stays 0.
            s0_new = 0.0
        if max(s0, s0_new) ** 2 > floor0:
            change = max(change, math.inf if min(s0, s0_new) == 0 else
                         abs(math.log(s0_new / s0)))
        rows.append({"iteration": it, "log_evidence": post.log_evidence, "sigma0": s0,
                     "max_log_change": change, "n_active": int(np.count_nonzero(sigma > 0)),
                     "rank": post.rank, "form": post.form})
        sigma, s0 = new, s0_new
        if not (np.all(np.isfinite(sigma)) and math.isfinite(s0)):
            status = ERROR
            break
        if change < tol and not pruned_now.any():
            status = OPTIMAL
            break

    if post is not None and status != ERROR and engine.started_from_dropped():
        # The factor of an EM iteration starts from the rays the last one dropped (a
        # speed-up); near the pivot floor the kept set and the pivot order, and with them
        # a posterior that rounding dominates, can then differ from a new engine's (seen
        # at a σ that had run away: max |α̂| 8.5e3 against 0.61, both with 17 rays kept).
        # The returned posterior is made afresh: the function of (σ₀, σ) that
        # posterior() computes.
        engine.forget_dropped()
        fresh = engine.posterior(used_sigma, used_s0)
        if _check_finite(fresh):
            post = fresh
    name = f"seethrough.bcs/{update}"
    info: dict[str, Any] = {
        "sigma0_next": s0, "sigma_next": _embed(sigma, g, unknown),
        "correlation": repr(engine.S), "correlation_bound": engine.S.bound,
        "n_pruned": n_pruned, "n_gamma_kept": n_gamma_kept,
        "n_exact_quadratic": engine.exact_rows,
        "pivot_floor": PIVOT_FLOOR, "prune": PRUNE, "unknown": unknown,
    }
    history = pd.DataFrame(rows, columns=["iteration", "log_evidence", "sigma0",
                                          "max_log_change", "n_active", "rank", "form"])
    if post is None:  # the very first posterior was not finite
        nan = np.full(g.shape, np.nan)
        warnings.warn(f"{name}: the first posterior is not finite (status='error')",
                      RuntimeWarning, stacklevel=3)
        return BCSSolution(x=nan, objective=math.nan, status=ERROR, n_iter=0,
                           solve_time=time.perf_counter() - t0, solver=name, history=history,
                           info=info, variance=nan.copy(), sigma0=s0,
                           sigma=_embed(sigma, g, unknown))
    y_top = float(np.abs(engine.y).max(initial=0.0))
    a_top = float(abs(engine.A).max()) if engine.A.nnz else 0.0
    info["amplification"] = (float(np.abs(post.mean).max(initial=0.0)) * a_top / y_top
                             if y_top > 0 else 0.0)
    if info["amplification"] > RUNAWAY:
        warnings.warn(f"{name}: the σ updates have run away: max |α̂| = "
                      f"{float(np.abs(post.mean).max(initial=0.0)):.3g} makes one cell add "
                      f"{info['amplification']:.3g} times the largest |y| to a ray (largest "
                      f"σ_k {float(used_sigma.max(initial=0.0)):.3g}); x is not a usable map "
                      "(try update='fast', a smaller zeta or fewer iterations)",
                      RuntimeWarning, stacklevel=3)
    live = int(np.count_nonzero(engine._row_support(used_sigma))) if m else 0
    floored = info["floored_rays"] = engine.floored_rays(post, used_sigma)
    if status == MAX_ITER:
        warn_not_converged(name, max_iter, f"max |log σ ratio| = {change:.3g} ≥ tol = {tol:g}",
                           stacklevel=4)  # through the single_threaded wrapper
    if live == 0 and np.any(engine.y != 0):
        warnings.warn(f"{name}: no ray meets a cell with σ_k > 0 (every such cell pruned or "
                      f"fixed): α̂ = 0 and σ₀ = {used_s0:.3g} takes all of the data",
                      RuntimeWarning, stacklevel=3)
    elif used_s0 == 0 and floored > 0 and (math.sqrt(max(post.resid2, 0.0)) > FLOORED_RTOL
                                           * float(np.linalg.norm(engine.y))):
        warnings.warn(f"{name}: σ₀ = 0 and {floored} of {live} rays are below the pivot floor "
                      "of C = ΦRΦᵀ (see PIVOT_FLOOR): x and variance are the posterior given "
                      "the others, which miss them by ‖y − Φα̂‖/‖y‖ = "
                      f"{math.sqrt(post.resid2) / float(np.linalg.norm(engine.y)):.2g}, not the "
                      "noiseless posterior on all rays (formulations.bcs_map computes that)",
                      RuntimeWarning, stacklevel=3)
    elif used_s0 > 0 and floored > 0:
        warnings.warn(f"{name}: σ₀² = {used_s0**2:.3g} is below the pivot floor of C = σ₀²I + "
                      f"ΦRΦᵀ, so {floored} of {live} rays are treated as exact (the σ₀ → 0 "
                      "limit on them, see PIVOT_FLOOR): x and variance are the posterior "
                      "given the others, not the posterior at this σ₀ "
                      "(formulations.bcs_map computes that)", RuntimeWarning, stacklevel=3)
    if status == ERROR:
        warnings.warn(f"{name}: non-finite hyper-parameters after iteration {len(rows)}; "
                      "returning the last finite posterior (status='error')",
                      RuntimeWarning, stacklevel=3)
    return BCSSolution(
        x=_embed(post.mean, g, unknown),
        objective=_map_objective(post, used_s0),
        status=status,
        n_iter=len(rows),
        solve_time=time.perf_counter() - t0,
        solver=name,
        history=history,
        info=info,
        variance=_embed(post.var, g, unknown),
        sigma0=float(used_s0),
        sigma=_embed(used_sigma, g, unknown),
    )


# ``seethrough.solvers.bcs`` is the function (the package imports it eagerly); it carries
# ``posterior`` so that ``seethrough.solvers.bcs.posterior(...)`` works as well.
bcs.posterior = posterior  # type: ignore[attr-defined]
