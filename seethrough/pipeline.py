"""Integrated see-through mapping end to end: Algorithms 1 and 2 of the paper.

Both algorithms start from the laser occupancy grid ψ (Sec. III), split the
cells into free I_f, occupied I_o and unknown I_u at ±ψ_th (Sec. IV), fix
α_f = 0, estimate α from the centred RSSI ỹ = Φα + ω (Eq. 2), and decide the
unknown cells by a threshold: x̂_u = U(α̂_u > α_th), x̂_f = 0, x̂_o = 1.

* :func:`algorithm1` — BCS (Sec. IV): the MAP estimate of Eq. 11 over the
  occupied and unknown cells with the exponential prior correlation (ζ̂ of
  Eq. 12, :mod:`seethrough.zeta`) and EM hyper-parameters (Eq. 15),
  :func:`seethrough.solvers.bcs` with ``zero = I_f``.  The number of EM
  iterations is chosen by hold-out prediction error (:func:`holdout_iterations`):
  with a correlated prior the ζ → 0 EM rule diverges after some tens of
  iterations, so the paper's τ_max/tol rule (``stopping="tol"``) is kept only
  as an option.
* :func:`algorithm2` — TV (Sec. V): Eq. 18, TV minimisation with the rows
  Φ_las α = 0 (``zero = I_f``), started from the least-squares solution
  α⁰ = [Φ; Φ_las]⁺ [ỹ; 0] (:func:`least_squares_start`),
  :func:`seethrough.solvers.tv`.

Without a laser map (``partition=None``) both run wireless-only, as in
Fig. 13 (c), (d): no cell is fixed and x̂ = U(α̂ > α_th) everywhere.

Noisy data and TV.  The equality of Eq. 17-18 asks Φα to reproduce the
noise exactly; with σ₀ > 0 this overfits.  :func:`algorithm2` therefore uses
``constraint="ball"``, ‖Φα − ỹ‖₂ ≤ ε with ε = σ̂₀·√(m + 2√(2m)) (two standard
deviations above the mean of ‖ω‖ under Gaussian noise, :func:`ball_radius`),
whenever σ̂₀ > 0 is known, the equality when σ̂₀ = 0, and the penalised form
TV + (μ/2)‖Φα − ỹ‖² only when asked.  α ≥ 0 (``nonneg=True``) by default: a
decay coefficient is never negative.

:func:`run_scenario` runs a whole scenario file (:mod:`seethrough.scenario`)
and writes the output folder.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from seethrough._validation import check_mask, check_matrix, check_scalar, check_vector, fail
from seethrough.channel import ball_radius
from seethrough.defaults import (
    ALPHA_TH_SIM,
    EM_TOL,
    PSI_TH,
    SIGMA0_INIT_REAL,
    SIGMA_CELL_INIT,
    TAU_MAX_NOISY,
)
from seethrough.grid import Grid, as_grid
from seethrough.solution import Solution

__all__ = [
    "MappingResult",
    "Partition",
    "ScenarioResult",
    "algorithm1",
    "algorithm2",
    "ball_radius",
    "compute_scenario",
    "evaluate",
    "holdout_iterations",
    "laser_only_metrics",
    "least_squares_start",
    "make_partition",
    "metrics_table",
    "run_scenario",
    "scenario_figure",
    "threshold_map",
    "write_outputs",
]

HOLDOUT_FOLDS = 5
"""K of the hold-out choice of the number of EM iterations (:func:`holdout_iterations`)."""
HOLDOUT_PATIENCE = 4
"""Iterations without a better hold-out error after which the search stops."""

TV_TOL = 1e-4
"""Relative duality gap at which :func:`algorithm2` stops TV by default.  The solver's
own default (1e-6) is its test accuracy against Clarabel; a map thresholded at α_th
does not change between the two (α̂ moves by about 1e-4 of its scale)."""

_DENSE_LS_MAX_ROWS = 4000
"""Up to this many measurements the least-squares start is solved through the
dense m × m Gram matrix (exact); above it, by LSQR."""


# --- building blocks ----------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class Partition:
    """The laser split of the cells (Sec. IV): I_f, I_o, I_u from ψ and ψ_th.

    Attributes
    ----------
    psi : ndarray (ny, nx)
        Log-odds occupancy ψ.
    psi_th : float
        The threshold ψ_th.
    free, occupied, unknown : ndarray of bool (ny, nx)
        I_f = {ψ ≤ −ψ_th}, I_o = {ψ ≥ ψ_th}, I_u = {|ψ| < ψ_th}; disjoint, covering.
    """

    psi: np.ndarray
    psi_th: float
    free: np.ndarray
    occupied: np.ndarray
    unknown: np.ndarray

    @property
    def counts(self) -> dict[str, int]:
        """Number of cells in I_f, I_o and I_u."""
        return {
            "free": int(self.free.sum()),
            "occupied": int(self.occupied.sum()),
            "unknown": int(self.unknown.sum()),
        }

    def laser_map(self) -> np.ndarray:
        """The laser-only binary map (Fig. 13 b): 1 in I_o, 0 elsewhere (I_u taken as free)."""
        return self.occupied.astype(np.uint8)

    def occupancy(self) -> np.ndarray:
        """As a ROS OccupancyGrid: 100 in I_o, 0 in I_f, −1 in I_u (int8)."""
        occ = np.full(self.psi.shape, -1, dtype=np.int8)
        occ[self.free] = 0
        occ[self.occupied] = 100
        return occ


def make_partition(psi: Any, psi_th: float = PSI_TH) -> Partition:
    """:class:`Partition` of a log-odds map (wraps :func:`seethrough.laser.partition`)."""
    from seethrough.laser import partition

    arr = np.array(psi, dtype=float)
    if arr.ndim != 2:
        fail("psi", "a 2-D log-odds map (ny, nx)", arr)
    th = check_scalar("psi_th", psi_th, low=0.0, low_inclusive=False)
    free, occupied, unknown = partition(arr, th)
    return Partition(psi=arr, psi_th=th, free=free, occupied=occupied, unknown=unknown)


def least_squares_start(A: Any, y: Any, grid: Any, *, zero: Any = None) -> np.ndarray:
    """α⁰ of Algorithm 2: the minimum-norm solution of [Φ; Φ_las] α = [ỹ; 0].

    The rows Φ_las are unit rows of the cells in ``zero`` (I_f), so the
    minimum-norm solution has α_f = 0 and α_{o,u} = Φ_{o,u}⁺ ỹ (the minimum-norm
    least-squares solution on the other columns).  It is computed as
    Φ_{o,u}ᵀ (Φ_{o,u} Φ_{o,u}ᵀ)⁺ ỹ — the paper's
    [Φᵀ Φ_lasᵀ]([Φ; Φ_las][Φ; Φ_las]ᵀ)⁻¹[ỹ; 0], with a pseudo-inverse so that
    repeated or dependent rays are allowed — or by LSQR for many measurements.

    Returns
    -------
    ndarray (ny, nx)
    """
    g = as_grid(grid)
    mat = check_matrix("A", A, g.n)
    b = check_vector("y", y, mat.shape[0])
    z = check_mask("zero", zero, g.shape)
    keep = np.ones(g.n, dtype=bool) if z is None else ~z.ravel()
    out = np.zeros(g.n)
    if not keep.any():
        return out.reshape(g.shape)
    a_ou = mat[:, np.flatnonzero(keep)]
    if a_ou.shape[0] <= _DENSE_LS_MAX_ROWS:
        gram = (a_ou @ a_ou.T).toarray()
        w = np.linalg.lstsq(gram, b, rcond=None)[0]
        out[keep] = a_ou.T @ w
    else:
        from scipy.sparse.linalg import lsqr

        out[keep] = lsqr(a_ou, b, atol=1e-12, btol=1e-12, iter_lim=20 * a_ou.shape[1])[0]
    return out.reshape(g.shape)


def threshold_map(alpha: Any, alpha_th: float, partition: Partition | None = None) -> np.ndarray:
    """x̂ from α̂: U(α̂_u > α_th) in I_u, 0 in I_f, 1 in I_o (uint8, (ny, nx)).

    Without a partition every cell is thresholded (wireless-only mapping).
    """
    a = np.asarray(alpha, dtype=float)
    th = check_scalar("alpha_th", alpha_th)
    x = (a > th).astype(np.uint8)
    if partition is not None:
        if partition.free.shape != a.shape:
            fail("partition", f"masks of shape {a.shape}", partition.free)
        x[partition.free] = 0
        x[partition.occupied] = 1
    return x


@dataclass(frozen=True, kw_only=True)
class MappingResult:
    """One reconstruction (integrated or wireless-only, BCS or TV).

    Attributes
    ----------
    label : str
        ``"bcs"``, ``"tv"`` (integrated) or ``"bcs_wireless"``, ``"tv_wireless"``.
    method : {"bcs", "tv"}
    integrated : bool
        Whether the laser partition was used (Algorithms 1, 2) or not (wireless only).
    x : ndarray of uint8 (ny, nx)
        The binary map x̂.
    alpha : ndarray (ny, nx)
        α̂ (0 in I_f when integrated).
    variance : ndarray (ny, nx) or None
        diag Σ̂ (BCS only).
    partition : Partition or None
        The laser partition used (None when wireless-only).
    alpha_th : float
    solution : Solution
        The solver's result (status, iterations, history).
    parameters : dict
        The hyper-parameters used (ζ̂, σ_init, ε or μ, ...).
    timings : dict
        Wall-clock seconds of the solve (and of the start point for TV).
    """

    label: str
    method: str
    integrated: bool
    x: np.ndarray
    alpha: np.ndarray
    variance: np.ndarray | None
    partition: Partition | None
    alpha_th: float
    solution: Solution
    parameters: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)


def holdout_iterations(
    A: Any,
    y: Any,
    grid: Any,
    *,
    zeta: float,
    sigma0: float,
    sigma_cell: float = SIGMA_CELL_INIT,
    zero: Any = None,
    update: str = "em",
    max_iter: int = TAU_MAX_NOISY,
    folds: int = HOLDOUT_FOLDS,
    patience: int = HOLDOUT_PATIENCE,
    seed: Any = None,
) -> tuple[int, np.ndarray]:
    """Number of EM iterations τ* of Algorithm 1 chosen by K-fold hold-out prediction error.

    Why.  The EM rule of Eq. 15 is derived for ζ → 0 (R diagonal, Sec. IV-A2
    and footnote 5).  With the correlated prior it is not the EM of the model:
    for a cell that few or no rays cross, α̂_k comes from its correlated
    neighbours while Σ̂_kk stays close to σ_k², so σ_k² ← Σ̂_kk + α̂_k² grows
    geometrically and α̂ diverges after some tens of iterations (seen with
    ζ̂ of Eq. 12 and with ζ = 0.2 m on 0.1 m cells; the tol rule of
    Algorithm 1 then never holds).  The iteration count is therefore chosen
    like any regularisation parameter: the rays are split into ``folds``
    random folds; EM is run on each complement, one iteration at a time
    (warm restarts of :func:`seethrough.solvers.bcs` from its next
    hyper-parameters, which is exactly the same iteration), and the squared
    error of predicting the held-out ỹ by Φα̂^τ is summed over the folds.
    τ* is the minimiser; the search stops ``patience`` iterations after the
    last improvement, or at ``max_iter``.

    Returns
    -------
    tau : int
        τ* ≥ 1.
    errors : ndarray
        The summed hold-out squared error after each iteration tried.
    """
    import warnings

    from seethrough.solution import ConvergenceWarning
    from seethrough.solvers import bcs

    g = as_grid(grid)
    mat = check_matrix("A", A, g.n)
    b = check_vector("y", y, mat.shape[0])
    m = mat.shape[0]
    k = int(check_scalar("folds", folds, low=2, integer=True))
    if m < 2 * k:
        return 1, np.zeros(1)
    rng = np.random.default_rng(seed)
    parts = np.array_split(rng.permutation(m), k)
    state = []
    for held in parts:
        train = np.setdiff1d(np.arange(m), held)
        state.append({"train": train, "held": held, "sigma0": float(sigma0),
                      "sigma": sigma_cell})
    errors: list[float] = []
    best, since = np.inf, 0
    for _ in range(int(max_iter)):
        total = 0.0
        for st in state:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ConvergenceWarning)
                sol = bcs(mat[st["train"]], b[st["train"]], g, zeta=zeta, sigma0=st["sigma0"],
                          sigma_cell=st["sigma"], update=update, max_iter=1, zero=zero)
            pred = mat[st["held"]] @ np.asarray(sol.x, dtype=float).ravel()
            total += float(np.sum((pred - b[st["held"]]) ** 2))
            st["sigma0"] = float(sol.info.get("sigma0_next", sol.sigma0))
            st["sigma"] = np.asarray(sol.info.get("sigma_next", sol.sigma), dtype=float)
        errors.append(total if math.isfinite(total) else np.inf)
        if errors[-1] < best:
            best, since = errors[-1], 0
        else:
            since += 1
            if since >= patience:
                break
    return int(np.argmin(errors)) + 1, np.asarray(errors)


def algorithm1(
    A: Any,
    y: Any,
    grid: Any,
    partition: Partition | None = None,
    *,
    zeta: float,
    sigma0: float,
    sigma_cell: float = SIGMA_CELL_INIT,
    alpha_th: float = ALPHA_TH_SIM,
    max_iter: int = TAU_MAX_NOISY,
    tol: float = EM_TOL,
    update: str = "em",
    stopping: str = "holdout",
    folds: int = HOLDOUT_FOLDS,
    seed: Any = None,
) -> MappingResult:
    """Algorithm 1: integrated occupancy grid mapping and BCS.

    α̂_{o,u} is the MAP estimate of Eq. 11 over the occupied and unknown
    cells (α_f = 0, Eq. 8) with the prior R = (σσᵀ)∘S, S = exp(−d/ζ̂), and
    σ₀, σ_k from EM (Eq. 15) started at σ_init,comm = ``sigma0`` and
    σ_init,cell = ``sigma_cell``.  Then x̂_u = U(α̂_u > α_th), x̂_f = 0, x̂_o = 1.

    Stopping.  ``stopping="tol"`` is Algorithm 1 as printed: stop when
    max_k |log(σ_k^{τ+1}/σ_k^τ)| < ``tol`` or after τ_max = ``max_iter``
    iterations.  ``stopping="holdout"`` (default) runs τ* iterations, τ*
    chosen by K-fold hold-out prediction error of ỹ (:func:`holdout_iterations`,
    searched up to ``max_iter``), because the EM rule diverges with a
    correlated prior (see there).

    Parameters
    ----------
    A : sparse (m, n)
        Φ (:func:`seethrough.rays.ray_matrix`).
    y : (m,)
        ỹ, centred RSSI (dB).
    grid : Grid
    partition : Partition, optional
        The laser split; None runs wireless-only BCS.
    zeta, sigma0, sigma_cell, max_iter, tol, update
        Passed to :func:`seethrough.solvers.bcs`.
    alpha_th : float
        α_th (same unit as α).
    stopping : {"holdout", "tol"}
    folds : int
        K of the hold-out search.
    seed : int or Generator, optional
        Split of the rays into folds.

    Returns
    -------
    MappingResult
    """
    from seethrough.solvers import bcs

    g = as_grid(grid)
    zero = None if partition is None else partition.free
    t0 = time.perf_counter()
    params: dict[str, Any] = {"zeta": float(zeta), "sigma0_init": float(sigma0),
                              "sigma_cell_init": float(sigma_cell), "update": update,
                              "stopping": stopping}
    timings: dict[str, float] = {}
    if stopping == "holdout":
        tau, errors = holdout_iterations(A, y, g, zeta=zeta, sigma0=sigma0,
                                         sigma_cell=sigma_cell, zero=zero, update=update,
                                         max_iter=max_iter, folds=folds, seed=seed)
        params.update(holdout_folds=int(folds), holdout_iterations=int(tau),
                      holdout_errors=[float(e) for e in errors], max_iter_search=int(max_iter))
        timings["holdout"] = time.perf_counter() - t0
        run_iter = tau
    elif stopping == "tol":
        run_iter = max_iter
        params.update(max_iter=int(max_iter), tol=float(tol))
    else:
        fail("stopping", "'holdout' or 'tol'", stopping)
    t1 = time.perf_counter()
    if stopping == "holdout":
        import warnings

        from seethrough.solution import ConvergenceWarning

        with warnings.catch_warnings():
            # Stopping at τ* is the rule here, not a failure to converge.
            warnings.simplefilter("ignore", ConvergenceWarning)
            sol = bcs(A, y, g, zeta=zeta, sigma0=sigma0, sigma_cell=sigma_cell, update=update,
                      tol=tol, max_iter=run_iter, zero=zero)
    else:
        sol = bcs(A, y, g, zeta=zeta, sigma0=sigma0, sigma_cell=sigma_cell, update=update,
                  tol=tol, max_iter=run_iter, zero=zero)
    timings["solve"] = time.perf_counter() - t1
    alpha = np.asarray(sol.x, dtype=float).reshape(g.shape)
    if zero is not None:
        alpha = np.where(zero, 0.0, alpha)
    variance = getattr(sol, "variance", None)
    params["sigma0_final"] = float(getattr(sol, "sigma0", float("nan")))
    return MappingResult(
        label="bcs" if partition is not None else "bcs_wireless",
        method="bcs",
        integrated=partition is not None,
        x=threshold_map(alpha, alpha_th, partition),
        alpha=alpha,
        variance=None if variance is None else np.asarray(variance, dtype=float),
        partition=partition,
        alpha_th=float(alpha_th),
        solution=sol,
        parameters=params,
        timings=timings,
    )


def algorithm2(
    A: Any,
    y: Any,
    grid: Any,
    partition: Partition | None = None,
    *,
    alpha_th: float = ALPHA_TH_SIM,
    sigma0: float | None = None,
    constraint: str = "auto",
    eps: float | None = None,
    mu: float | None = None,
    norm: str = "anisotropic",
    boundary: str = "periodic",
    nonneg: bool = True,
    max_iter: int | None = None,
    tol: float | None = None,
) -> MappingResult:
    """Algorithm 2: integrated occupancy grid mapping and TV minimisation (Eq. 18).

    min TV(α) subject to the data constraint and Φ_las α = 0 (α_f = 0), from
    α⁰ = [Φ; Φ_las]⁺[ỹ; 0]; then x̂_u = U(α̂_u > α_th), x̂_f = 0, x̂_o = 1.

    Parameters
    ----------
    A, y, grid, partition
        As for :func:`algorithm1`.
    alpha_th : float
    sigma0 : float, optional
        Noise level σ̂₀ used by ``constraint="auto"`` and for the default ε.
    constraint : {"auto", "equality", "ball", "penalty"}
        ``"auto"``: ``"ball"`` when σ̂₀ > 0 is known, ``"equality"`` when σ̂₀ = 0,
        ``"penalty"`` when only ``mu`` is given.
    eps : float, optional
        Ball radius; default :func:`ball_radius` (σ̂₀, m).
    mu : float, optional
        Penalty weight; required for ``"penalty"``.
    norm, boundary, nonneg, max_iter, tol
        Passed to :func:`seethrough.solvers.tv`; ``None``: its default (tol: :data:`TV_TOL`).

    Returns
    -------
    MappingResult
    """
    from seethrough.solvers import tv

    g = as_grid(grid)
    mat = check_matrix("A", A, g.n)
    b = check_vector("y", y, mat.shape[0])
    m = mat.shape[0]
    if constraint == "auto":
        if sigma0 is not None:
            constraint = "ball" if sigma0 > 0 else "equality"
        elif mu is not None:
            constraint = "penalty"
        else:
            fail("sigma0", "the noise level σ₀ (or a penalty weight mu) with constraint='auto'",
                 sigma0)
    params: dict[str, Any] = {"constraint": constraint, "norm": norm, "boundary": boundary,
                              "nonneg": bool(nonneg)}
    if constraint == "ball":
        if eps is None:
            if sigma0 is None:
                fail("eps", "a ball radius, or sigma0 to derive it", eps)
            eps = ball_radius(sigma0, m)
        params["eps"] = float(eps)
    elif constraint == "penalty":
        if mu is None:
            # No default: a μ far from the noise level's gives a constant map (periodic TV
            # is 0 on constants) or an unregularised one.
            fail("mu", "a penalty weight > 0 with constraint='penalty'", mu)
        params["mu"] = float(mu)
    zero = None if partition is None else partition.free
    t0 = time.perf_counter()
    x0 = least_squares_start(mat, b, g, zero=zero)
    if nonneg:
        x0 = np.maximum(x0, 0.0)
    t1 = time.perf_counter()
    extra: dict[str, Any] = {"tol": TV_TOL if tol is None else tol}
    if max_iter is not None:
        extra["max_iter"] = max_iter
    params["tol"] = extra["tol"]
    sol = tv(mat, b, g, norm=norm, constraint=constraint, eps=eps, mu=mu, boundary=boundary,
             zero=zero, nonneg=nonneg, x0=x0, **extra)
    t2 = time.perf_counter()
    alpha = np.asarray(sol.x, dtype=float).reshape(g.shape)
    if zero is not None:
        alpha = np.where(zero, 0.0, alpha)
    return MappingResult(
        label="tv" if partition is not None else "tv_wireless",
        method="tv",
        integrated=partition is not None,
        x=threshold_map(alpha, alpha_th, partition),
        alpha=alpha,
        variance=None,
        partition=partition,
        alpha_th=float(alpha_th),
        solution=sol,
        parameters=params,
        timings={"start": t1 - t0, "solve": t2 - t1},
    )


# --- metrics ---------------------------------------------------------------------------


def evaluate(
    x_hat: Any,
    alpha_hat: Any,
    truth: Any,
    alpha_true: Any,
    *,
    hidden: Any = None,
) -> dict[str, float | int]:
    """Errors of a reconstruction against the ground truth.

    Returns
    -------
    dict
        ``nmse`` ‖α̂ − α‖² / ‖α‖² (``None`` without α̂), ``misclassified``
        #{k : x̂_k ≠ x_k}, and over the hidden cells I_u (``hidden``):
        ``hidden_misclassified``, ``hidden_missed`` (obstacles called free),
        ``hidden_false`` (free cells called obstacles), ``hidden_cells``,
        ``hidden_obstacles``.
    """
    x = np.asarray(truth).astype(bool)
    xh = np.asarray(x_hat).astype(bool)
    if xh.shape != x.shape:
        fail("x_hat", f"a map of shape {x.shape}", xh)
    out: dict[str, Any] = {}
    if alpha_hat is not None:
        a = np.asarray(alpha_true, dtype=float)
        ah = np.asarray(alpha_hat, dtype=float)
        denom = float(np.sum(a * a))
        out["nmse"] = float(np.sum((ah - a) ** 2) / denom) if denom > 0 else None
    else:
        out["nmse"] = None
    wrong = xh != x
    out["misclassified"] = int(wrong.sum())
    h = np.ones(x.shape, dtype=bool) if hidden is None else check_mask("hidden", hidden, x.shape)
    out["hidden_misclassified"] = int((wrong & h).sum())
    out["hidden_missed"] = int((x & ~xh & h).sum())
    out["hidden_false"] = int((~x & xh & h).sum())
    out["hidden_cells"] = int(h.sum())
    out["hidden_obstacles"] = int((x & h).sum())
    return out


def laser_only_metrics(partition: Partition, truth: Any) -> dict[str, Any]:
    """:func:`evaluate` of the laser-only map (I_u taken as free), without α̂."""
    return evaluate(partition.laser_map(), None, truth, None, hidden=partition.unknown)


# --- a whole scenario -------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class ScenarioResult:
    """Everything :func:`run_scenario` computed.

    Attributes
    ----------
    scenario : seethrough.scenario.Scenario
    grid : Grid
    truth : ndarray (ny, nx) or None
        Ground-truth binary map.
    alpha_true : ndarray (ny, nx) or None
    partition : Partition or None
        The laser split (None without a laser source).
    poses : ndarray (P, 3) or None
        Laser poses (simulated route or SLAM estimate).
    tx, rx : ndarray (m, 2)
        TX / RX positions of the wireless measurements.
    rssi : ndarray (m,)
        Measured (or simulated) RSSI, dBm.
    y : ndarray (m,)
        Centred measurements ỹ.
    A : sparse (m, n)
        Φ.
    results : dict of MappingResult
        By label (``"bcs"``, ``"tv"``, ``"bcs_wireless"``, ``"tv_wireless"``).
    metrics : dict of dict
        By label (and ``"laser"``) when the truth is known; else empty.
    hyper : dict
        The hyper-parameters used and where they came from.
    timings : dict
        Seconds per stage.
    out : Path or None
        The output folder written.
    summary : dict
        The content of ``summary.json``.
    """

    scenario: Any
    grid: Grid
    truth: np.ndarray | None
    alpha_true: np.ndarray | None
    partition: Partition | None
    poses: np.ndarray | None
    tx: np.ndarray
    rx: np.ndarray
    rssi: np.ndarray
    y: np.ndarray
    A: sp.csr_array
    results: dict[str, MappingResult]
    metrics: dict[str, dict[str, Any]]
    hyper: dict[str, Any]
    timings: dict[str, float]
    out: Path | None
    summary: dict[str, Any]


class _Progress:
    def __init__(self, enabled: bool, name: str) -> None:
        self.enabled = enabled
        self.name = name
        self.t0 = time.perf_counter()

    def __call__(self, text: str) -> None:
        if self.enabled:
            dt = time.perf_counter() - self.t0
            print(f"seethrough map [{self.name}] {dt:6.1f} s  {text}", file=sys.stderr,
                  flush=True)


def _seeds(seed: int | None, n: int) -> list[np.random.SeedSequence]:
    return np.random.SeedSequence(seed).spawn(n)


def _laser_stage(sc: Any, grid: Grid, truth: np.ndarray | None
                 ) -> tuple[np.ndarray | None, np.ndarray | None, dict[str, Any]]:
    """ψ (or None) and the laser poses, per the scenario's laser source."""
    las = sc.laser
    src = las["source"]
    info: dict[str, Any] = {"source": src}
    if src == "none":
        return None, None, info
    if src == "simulate":
        from seethrough import laser

        scan_map = truth
        if las["map"] is not None:
            from seethrough.scenario import _Context, _load_map

            scan_map = _load_map(las["map"], grid, "laser.map",
                                 _Context(base_dir=sc.base_dir, source="", text=None))
        if las["waypoints"] == "perimeter":
            wp = laser.perimeter_waypoints(grid, margin=las["margin"], start=las["start"])
        else:
            wp = np.asarray(las["waypoints"], dtype=float)
        if las["entrance"] is not None:
            wp = np.vstack([wp, np.asarray(las["entrance"], dtype=float)])
        poses = laser.poses_along(wp, step=las["step"])
        scanner = laser.Scanner(**las["scanner"])
        model = laser.InverseSensorModel(**las["model"])
        info["route_length"] = float(np.sum(np.hypot(*np.diff(wp, axis=0).T)))
        info["n_scans"] = int(poses.shape[0])
        if las["slam"]:
            from seethrough.odometry import OdometryNoise, simulate_run

            noise = OdometryNoise(**las["odometry_noise"])
            rng_scan, rng_slam = np.random.default_rng(las["seed"]).spawn(2)
            scans, odometry = simulate_run(scan_map, grid, poses, scanner=scanner, noise=noise,
                                           seed=rng_scan)
            psi, est = _slam(scans, odometry, grid, las, model, noise, rng_slam,
                             start=poses[0])
            err = np.hypot(*(est[:, :2] - poses[:, :2]).T)
            info.update(slam=True, n_particles=las["n_particles"],
                        pose_error_mean=float(err.mean()), pose_error_max=float(err.max()),
                        odometry_error_max=float(np.hypot(*(odometry[:, :2]
                                                            - poses[:, :2]).T).max()))
            return psi, est, info
        scans = laser.simulate_scans(scan_map, grid, poses, scanner=scanner, seed=las["seed"])
        psi = laser.occupancy_grid(grid, scans, poses, model=model)
        return psi, poses, info
    if src == "occupancy":
        from seethrough.rosmap import occupancy_to_log_odds

        occ = np.load(las["path"], allow_pickle=False)
        return np.asarray(occupancy_to_log_odds(occ), dtype=float), None, info
    if src == "ros":
        from seethrough.rosmap import occupancy_to_log_odds, read_ros_map

        occ, _ = read_ros_map(las["path"])
        return np.asarray(occupancy_to_log_odds(occ), dtype=float), None, info
    if src == "bag":
        return _bag_laser(sc, grid, info)
    fail("laser.source", "a known laser source", src)  # pragma: no cover
    raise AssertionError  # pragma: no cover


def _padded_grid(grid: Grid, poses: np.ndarray, pad: float) -> tuple[Grid, int, int]:
    """A grid with ``grid``'s cells that also covers ``poses`` (+ ``pad`` metres).

    Returns the grid and the (row, column) offset of ``grid``'s cell (0, 0) in it.
    SLAM matches scans against its own map, so that map must hold the places the
    robot drives through (the demo's loop runs outside the mapped grid).
    """
    h = grid.resolution
    xmin, xmax, ymin, ymax = grid.extent
    lo_x = min(xmin, float(poses[:, 0].min()) - pad)
    hi_x = max(xmax, float(poses[:, 0].max()) + pad)
    lo_y = min(ymin, float(poses[:, 1].min()) - pad)
    hi_y = max(ymax, float(poses[:, 1].max()) + pad)
    ox = int(math.ceil((xmin - lo_x) / h - 1e-9))
    oy = int(math.ceil((ymin - lo_y) / h - 1e-9))
    nx = ox + grid.nx + int(math.ceil((hi_x - xmax) / h - 1e-9))
    ny = oy + grid.ny + int(math.ceil((hi_y - ymax) / h - 1e-9))
    big = Grid(shape=(ny, nx), resolution=h, origin=(xmin - ox * h, ymin - oy * h))
    return big, oy, ox


def _slam(scans: Any, odometry: np.ndarray, grid: Grid, las: dict[str, Any], model: Any,
          noise: Any, seed: Any, *, start: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """ψ on ``grid`` and the estimated trajectory from :func:`seethrough.slam.run_slam`.

    The filter runs on a grid padded to hold the odometry's route (plus 1 m),
    and ψ is cropped back to ``grid``.
    """
    from seethrough.slam import SlamConfig, run_slam

    config = SlamConfig(motion=noise, sensor_model=model, **las["slam_config"])
    route = np.asarray(odometry, dtype=float)
    if start is not None:
        from seethrough.odometry import integrate_odometry, motion_increments

        route = integrate_odometry(motion_increments(route), start=start)
    big, oy, ox = _padded_grid(grid, route, pad=1.0)
    res = run_slam(scans, odometry, big, n_particles=las["n_particles"], seed=seed,
                   config=config, start=start)
    psi = np.asarray(res.psi, dtype=float)[oy:oy + grid.ny, ox:ox + grid.nx]
    return np.ascontiguousarray(psi), np.asarray(res.poses, dtype=float)


def _bag_laser(sc: Any, grid: Grid, info: dict[str, Any]
               ) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """ψ from a ROS bag: SLAM on its scans and odometry, or the odometry taken as poses."""
    from seethrough import laser
    from seethrough.bags import read_bag
    from seethrough.odometry import OdometryNoise

    las = sc.laser
    data = read_bag(las["path"], **las["topics"])
    if data.odometry is None:
        msg = f"laser.path: the bag {las['path']} has no odometry (needed for the poses)"
        raise ValueError(msg)
    model = laser.InverseSensorModel(**las["model"])
    info["n_scans"] = len(data.scans)
    info["_rssi"] = data.rssi
    if las["slam"]:
        psi, poses = _slam(data.scans, data.odometry, grid, las, model,
                           OdometryNoise(**las["odometry_noise"]), las["seed"],
                           start=las["start_pose"])
        info.update(slam=True, n_particles=las["n_particles"])
        return psi, poses, info
    poses = np.asarray(data.odometry, dtype=float)
    if las["start_pose"] is not None:
        from seethrough.odometry import integrate_odometry, motion_increments

        poses = integrate_odometry(motion_increments(poses), start=las["start_pose"])
    psi = laser.occupancy_grid(grid, data.scans, poses, model=model)
    info["slam"] = False
    return psi, poses, info


def _wireless_stage(
    sc: Any, grid: Grid, alpha_true: np.ndarray | None, part: Partition | None,
    seeds: list[np.random.SeedSequence], bag_rssi: Any = None,
) -> dict[str, Any]:
    """TX/RX, RSSI and the centred ỹ, and the calibration used."""
    from seethrough import channel

    w = sc.wireless
    cal = sc.calibration
    info: dict[str, Any] = {"source": w["source"]}
    frame = None
    if w["source"] in ("csv", "bag"):
        from seethrough.measurements import read_measurements, to_arrays

        if w["source"] == "csv":
            frame = read_measurements(w["measurements"])
        else:
            frame = bag_rssi
            if w["path"] is not None:
                from seethrough.bags import read_bag

                frame = read_bag(w["path"]).rssi
            if frame is None or len(frame) == 0:
                msg = "wireless.source: the bag holds no RSSI measurements"
                raise ValueError(msg)
        tx, rx, rssi = to_arrays(frame)
    else:
        from seethrough import sampling

        if w["rate"] is not None and w["rate_of"] == "unknown":
            assert part is not None  # checked by the scenario
            m = sampling.n_measurements(max(int(part.unknown.sum()), 1), w["rate"])
        elif w["rate"] is not None:
            m = sampling.n_measurements(grid, w["rate"])
        else:
            m = int(w["m"])
        m = max(m, 1)
        route = None
        if w["strategy"] == "random":
            kw: dict[str, Any] = {}
            if w["n_positions"] is not None:
                kw["n_positions"] = w["n_positions"]
            route = sampling.square_route(grid, margin=w["margin"], **kw)
        rng_pairs = np.random.default_rng(seeds[0])
        tx, rx = sampling.sample(grid, w["strategy"], m=m, seed=rng_pairs, route=route)
        rssi = channel.simulate_rssi(grid, alpha_true, tx, rx, K=w["K"], eta=w["eta"],
                                     sigma0=w["sigma0"], seed=np.random.default_rng(seeds[1]))
        info.update(strategy=w["strategy"], sigma0=w["sigma0"], m=int(m),
                    rate_percent_of_map=100.0 * m / grid.n)
        if part is not None:
            info["rate_percent_of_unknown"] = 100.0 * m / max(int(part.unknown.sum()), 1)
        info["route"] = route
    # Calibration: the path loss (Sec. II-B) or a per-link baseline.
    if cal["baseline"] is not None:
        from seethrough.measurements import read_measurements

        y = channel.center_with_baseline(frame, read_measurements(cal["baseline"]))
        info["calibration"] = {"kind": "baseline", "file": str(cal["baseline"])}
    else:
        if cal["los"] is not None:
            from seethrough.measurements import read_measurements, to_arrays

            ltx, lrx, lrssi = to_arrays(read_measurements(cal["los"]))
            K, eta = channel.fit_path_loss(ltx, lrx, lrssi)
            kind = "los_fit"
        elif cal["K"] is not None:
            K, eta, kind = cal["K"], cal["eta"], "given"
        else:
            K, eta, kind = w["K"], w["eta"], "simulation"
        y = channel.center_rssi(rssi, tx, rx, K=K, eta=eta)
        info["calibration"] = {"kind": kind, "K": float(K), "eta": float(eta)}
    info.update(tx=np.asarray(tx, float), rx=np.asarray(rx, float),
                rssi=np.asarray(rssi, float), y=np.asarray(y, float), frame=frame)
    return info


def _check_rays_cross(A: Any, grid: Grid, wl: dict[str, Any]) -> None:
    """Links whose segment misses the grid: an error if all do; measured ones are named."""
    import warnings

    missed = np.flatnonzero(np.diff(sp.csr_array(A).indptr) == 0)
    if missed.size == 0:
        return
    x0, x1, y0, y1 = grid.extent
    box = f"x {x0:g} to {x1:g}, y {y0:g} to {y1:g}"
    if missed.size == A.shape[0]:
        msg = (f"wireless: none of the {A.shape[0]} links crosses the grid ({box} m): the "
               "TX/RX positions and the grid (origin, resolution) do not match")
        raise ValueError(msg)
    if wl.get("frame") is None:
        return  # simulated links clipped past a corner: the sampler's choice, not an error
    from seethrough.measurements import describe_rows

    warnings.warn(f"wireless: {missed.size} of {A.shape[0]} links miss the grid ({box} m) and "
                  f"carry no information: {describe_rows(wl['frame'], missed)}", UserWarning,
                  stacklevel=3)


def _check_solved(r: Any, method: str, kind: str) -> None:
    """A map that failed (status error / infeasible, or not finite) stops the run: no output."""
    sol = r.solution
    if sol.status in ("error", "infeasible") or not np.isfinite(np.asarray(r.alpha, float)).all():
        why = sol.info.get("message", "") if isinstance(sol.info, dict) else ""
        msg = (f"{method} {kind}: the solver returned status {sol.status!r}"
               f"{': ' + why if why else ''}; no map is written")
        raise ValueError(msg)


def _apriori_sigma0(sc: Any, grid: Grid, m: int, route: Any, K: float, eta: float,
                    seed: np.random.SeedSequence) -> float:
    """σ_init,comm from a-priori measurements (Sec. VIII, Fig. 2), in simulation.

    The robots measure a *different*, known structure (the first of
    :func:`seethrough.maps.sample_maps`) with the same strategy, count and
    channel; ω = ỹ − Φα on it is fitted by a Gaussian (:func:`channel.fit_noise`).
    """
    from seethrough import channel, sampling
    from seethrough.maps import sample_maps
    from seethrough.rays import ray_matrix

    w = sc.wireless
    rng = np.random.default_rng(seed)
    known = sample_maps(grid.shape)[0].astype(float) * float(sc.truth["alpha"])
    tx, rx = sampling.sample(grid, w["strategy"], m=max(m, 3), seed=rng, route=route)
    rssi = channel.simulate_rssi(grid, known, tx, rx, K=w["K"], eta=w["eta"],
                                 sigma0=w["sigma0"], seed=rng)
    resid = channel.center_rssi(rssi, tx, rx, K=K, eta=eta) - ray_matrix(grid, tx, rx) @ (
        known.ravel())
    return channel.fit_noise(resid)[1]


def _versions() -> dict[str, str]:
    from importlib import metadata

    out = {"python": platform.python_version()}
    for name in ("seethrough", "numpy", "scipy", "pandas", "matplotlib", "numba", "pyyaml"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, Path):
        return str(v)
    return v


def _solution_info(sol: Solution) -> dict[str, Any]:
    return {"solver": sol.solver, "status": sol.status, "n_iter": int(sol.n_iter),
            "objective": float(sol.objective), "solve_time": float(sol.solve_time)}


def compute_scenario(scenario: Any, *, progress: bool = False) -> ScenarioResult:
    """Run a scenario without writing anything (see :func:`run_scenario`)."""
    from seethrough.scenario import Scenario, load_scenario

    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    say = _Progress(progress, sc.name)
    grid = sc.grid
    timings: dict[str, float] = {}
    # Independent streams: pairs, channel noise, a-priori calibration, hold-out folds.
    seeds = _seeds(sc.wireless["seed"], 4)

    truth = sc.truth_map
    alpha_true = None if truth is None else truth.astype(float) * float(sc.truth["alpha"])

    t = time.perf_counter()
    psi, poses, laser_info = _laser_stage(sc, grid, truth)
    part = None if psi is None else make_partition(psi, sc.laser["psi_th"])
    timings["laser"] = time.perf_counter() - t
    if part is not None:
        c = part.counts
        say(f"laser: {laser_info.get('n_scans', 0)} scans -> I_f {c['free']}, "
            f"I_o {c['occupied']}, I_u {c['unknown']} cells")

    t = time.perf_counter()
    wl = _wireless_stage(sc, grid, alpha_true, part, seeds, laser_info.pop("_rssi", None))
    from seethrough.rays import ray_matrix

    A = ray_matrix(grid, wl["tx"], wl["rx"])
    m = A.shape[0]
    _check_rays_cross(A, grid, wl)
    timings["wireless"] = time.perf_counter() - t
    say(f"wireless: {m} measurements ({100.0 * m / grid.n:.1f}% of the map)")

    # Hyper-parameters (Sec. VIII).
    hyper: dict[str, Any] = {"alpha_th": sc.alpha_th()}
    bcs_cfg, tv_cfg = sc.method["bcs"], sc.method["tv"]
    t = time.perf_counter()
    if sc.calibration["sigma0"] is not None:
        sigma0, s0_src = float(sc.calibration["sigma0"]), "given (calibration.sigma0)"
    elif sc.wireless["source"] == "simulate" and wl["calibration"]["kind"] != "baseline":
        sigma0 = _apriori_sigma0(sc, grid, m, wl.get("route"), wl["calibration"]["K"],
                                 wl["calibration"]["eta"], seeds[2])
        s0_src = "a-priori measurements on a known structure (Fig. 2 fit)"
        scale = max(1.0, float(np.sqrt(np.mean(wl["y"] ** 2))))
        if sigma0 <= 1e-9 * scale:
            # Residuals at rounding level: noiseless data (the paper's σ_init,comm = 0).
            sigma0 = 0.0
    else:
        sigma0, s0_src = None, "unknown"
    hyper["sigma0"] = sigma0
    hyper["sigma0_source"] = s0_src
    if "bcs" in sc.methods:
        if bcs_cfg["zeta"] == "auto":
            from seethrough.zeta import estimate_zeta

            hyper["zeta"] = estimate_zeta(None, grid)
            hyper["zeta_source"] = "Eq. 12 on seethrough.maps.sample_maps"
        else:
            hyper["zeta"] = float(bcs_cfg["zeta"])
            hyper["zeta_source"] = "given"
    timings["hyperparameters"] = time.perf_counter() - t

    results: dict[str, MappingResult] = {}
    partitions = [part] if part is not None else []
    if part is None or sc.method["wireless_only"]:
        partitions.append(None)
    for method in sc.methods:
        for p in partitions:
            kind = "integrated" if p is not None else "wireless-only"
            if method == "bcs":
                # σ_init,comm: as given for BCS, else σ̂₀, else the paper's measured value.
                if bcs_cfg["sigma0"] != "auto":
                    s0 = float(bcs_cfg["sigma0"])
                else:
                    s0 = sigma0 if sigma0 is not None else SIGMA0_INIT_REAL
                r = algorithm1(A, wl["y"], grid, p, zeta=hyper["zeta"], sigma0=s0,
                               sigma_cell=bcs_cfg["sigma_cell"], alpha_th=hyper["alpha_th"],
                               max_iter=bcs_cfg["max_iter"], tol=bcs_cfg["tol"],
                               update=bcs_cfg["update"], stopping=bcs_cfg["stopping"],
                               folds=bcs_cfg["folds"], seed=np.random.default_rng(seeds[3]))
            else:
                r = algorithm2(A, wl["y"], grid, p, alpha_th=hyper["alpha_th"], sigma0=sigma0,
                               constraint=tv_cfg["constraint"],
                               eps=None if tv_cfg["eps"] == "auto" else tv_cfg["eps"],
                               mu=None if tv_cfg["mu"] == "auto" else tv_cfg["mu"],
                               norm=tv_cfg["norm"], boundary=tv_cfg["boundary"],
                               nonneg=tv_cfg["nonneg"], max_iter=tv_cfg["max_iter"],
                               tol=tv_cfg["tol"])
            _check_solved(r, method, kind)
            results[r.label] = r
            timings[r.label] = float(sum(r.timings.values()))
            say(f"{method} {kind}: {r.solution.status} after {r.solution.n_iter} iterations "
                f"({timings[r.label]:.1f} s)")

    metrics: dict[str, dict[str, Any]] = {}
    if truth is not None:
        hidden = None if part is None else part.unknown
        if part is not None:
            metrics["laser"] = laser_only_metrics(part, truth)
        for label, r in results.items():
            metrics[label] = evaluate(r.x, r.alpha, truth, alpha_true, hidden=hidden)

    summary = {
        "scenario": sc.to_dict(),
        "versions": _versions(),
        "grid": {"shape": list(grid.shape), "resolution": grid.resolution,
                 "origin": list(grid.origin), "n": grid.n},
        "laser": {k: v for k, v in laser_info.items()},
        "partition": None if part is None else part.counts,
        "wireless": {k: v for k, v in wl.items()
                     if k not in ("tx", "rx", "rssi", "y", "frame", "route")},
        "measurements": int(m),
        "hyperparameters": hyper,
        "methods": {label: {"integrated": r.integrated, "alpha_th": r.alpha_th,
                            "parameters": r.parameters, "solution": _solution_info(r.solution),
                            "timings": r.timings}
                    for label, r in results.items()},
        "metrics": metrics,
        "timings": timings,
    }
    return ScenarioResult(
        scenario=sc, grid=grid, truth=truth, alpha_true=alpha_true, partition=part,
        poses=poses, tx=wl["tx"], rx=wl["rx"], rssi=wl["rssi"], y=wl["y"], A=A,
        results=results, metrics=metrics, hyper=hyper, timings=timings, out=None,
        summary=_jsonable(summary),
    )


_TITLES = {
    "bcs_wireless": "wireless-only BCS",
    "tv_wireless": "wireless-only TV",
    "bcs": "integrated BCS",
    "tv": "integrated TV",
}


def scenario_figure(res: ScenarioResult) -> Any:
    """The Fig. 13 panels of a scenario result (truth, laser, then each reconstruction)."""
    from seethrough.plotting import Panel, laser_image, plot_panels

    panels = []
    letters = iter("abcdefghij")
    if res.truth is not None:
        panels.append(Panel(f"({next(letters)}) truth", res.truth.astype(float)))
    part = res.partition
    if part is not None:
        note = ""
        if "laser" in res.metrics:
            note = f"I_u {part.counts['unknown']} cells"
        panels.append(Panel(f"({next(letters)}) laser only", laser_image(part.free,
                                                                         part.occupied),
                            note=note))
    for label in ("bcs_wireless", "tv_wireless", "bcs", "tv"):
        if label not in res.results:
            continue
        note = ""
        if label in res.metrics:
            mt = res.metrics[label]
            note = f"wrong {mt['misclassified']}, in I_u {mt['hidden_misclassified']}"
        panels.append(Panel(f"({next(letters)}) {_TITLES[label]}",
                            res.results[label].x.astype(float), note=note))
    route = None if res.poses is None else res.poses[:, :2]
    return plot_panels(panels, res.grid, ncols=3 if len(panels) > 4 else len(panels),
                       unknown=None if part is None else part.unknown, path_xy=route,
                       suptitle=res.scenario.name)


def metrics_table(res: ScenarioResult) -> str:
    """A plain-text table: one row per map, with its errors when the truth is known."""
    rows = []
    head = f"{'map':<20} {'status':<10} {'iter':>5} {'time s':>7}"
    if res.metrics:
        head += f" {'NMSE':>7} {'wrong':>6} {'wrong in I_u':>12}"
    rows.append(head)
    rows.append("-" * len(head))
    if "laser" in res.metrics:
        mt = res.metrics["laser"]
        rows.append(f"{'laser only':<20} {'':<10} {'':>5} {res.timings.get('laser', 0.0):7.2f}"
                    f" {'':>7} {mt['misclassified']:6d} {mt['hidden_misclassified']:12d}")
    for label in ("bcs_wireless", "tv_wireless", "bcs", "tv"):
        if label not in res.results:
            continue
        r = res.results[label]
        status = r.solution.status
        if r.parameters.get("stopping") == "holdout":
            status = "hold-out"  # τ* iterations by design (holdout_iterations)
        line = (f"{_TITLES[label]:<20} {status:<10} {r.solution.n_iter:5d} "
                f"{sum(r.timings.values()):7.2f}")
        if label in res.metrics:
            mt = res.metrics[label]
            nmse = f"{mt['nmse']:7.3f}" if mt["nmse"] is not None else f"{'':>7}"
            line += f" {nmse} {mt['misclassified']:6d} {mt['hidden_misclassified']:12d}"
        rows.append(line)
    if res.partition is not None:
        c = res.partition.counts
        rows.append(f"cells {res.grid.n}: I_f {c['free']}, I_o {c['occupied']}, "
                    f"I_u {c['unknown']}; {res.A.shape[0]} wireless measurements "
                    f"({100.0 * res.A.shape[0] / res.grid.n:.1f}% of the map, "
                    f"{100.0 * res.A.shape[0] / max(c['unknown'], 1):.1f}% of I_u)")
    else:
        rows.append(f"cells {res.grid.n}; {res.A.shape[0]} wireless measurements "
                    f"({100.0 * res.A.shape[0] / res.grid.n:.1f}% of the map)")
    return "\n".join(rows)


def write_outputs(res: ScenarioResult, folder: Path) -> None:
    """Write the output layout of ``seethrough map`` into ``folder`` (which exists)."""
    from seethrough.measurements import measurement_frame, write_measurements

    sc = res.scenario
    for label, r in res.results.items():
        d = folder / label
        d.mkdir()
        np.save(d / "map.npy", r.x.astype(np.uint8))
        np.save(d / "alpha.npy", r.alpha.astype(float))
        if r.variance is not None:
            np.save(d / "variance.npy", r.variance.astype(float))
        if sc.output["ros_map"]:
            from seethrough.rosmap import write_ros_map

            write_ros_map(d / "map.yaml", np.where(r.x > 0, 100, 0).astype(np.int8), res.grid)
    if res.partition is not None:
        d = folder / "laser"
        d.mkdir()
        np.save(d / "psi.npy", res.partition.psi)
        np.save(d / "map.npy", res.partition.laser_map())
        if sc.output["ros_map"]:
            from seethrough.rosmap import write_ros_map

            write_ros_map(d / "map.yaml", res.partition.occupancy(), res.grid)
    if res.truth is not None:
        np.save(folder / "truth.npy", res.truth.astype(np.uint8))
    write_measurements(folder / "measurements.csv",
                       measurement_frame(res.tx, res.rx, res.rssi))
    if sc.output["figure"]:
        from seethrough.plotting import save_figure

        save_figure(scenario_figure(res), folder / "figure.png", dpi=sc.output["dpi"])
    with (folder / "summary.json").open("w", encoding="utf-8") as fh:
        json.dump(res.summary, fh, indent=2, allow_nan=False)
        fh.write("\n")


def run_scenario(
    scenario_or_path: Any,
    out: str | os.PathLike[str] | None = None,
    *,
    force: bool = False,
    progress: bool = True,
) -> ScenarioResult:
    """Run a scenario end to end and (optionally) write its output folder.

    Parameters
    ----------
    scenario_or_path : Scenario, mapping or path of a YAML file
        The scenario (:func:`seethrough.scenario.load_scenario`); checked
        completely before any work.
    out : path, optional
        Output folder.  Written atomically (to a temporary folder beside it,
        renamed at the end: a failed run leaves nothing); layout::

            OUT/<label>/map.npy      x̂, (ny, nx) uint8 0/1   (label: bcs, tv,
            OUT/<label>/alpha.npy    α̂, (ny, nx) float        bcs_wireless, tv_wireless)
            OUT/bcs*/variance.npy    diag Σ̂ (BCS)
            OUT/<label>/map.yaml/.pgm the map as a ROS map (100 obstacle, 0 free)
            OUT/laser/psi.npy, map.npy, map.yaml/.pgm   the laser map (−1 unknown)
            OUT/truth.npy            the ground truth (when known)
            OUT/measurements.csv     the wireless measurements used
            OUT/figure.png           the Fig. 13 panels
            OUT/summary.json         parameters, versions, timings, metrics
    force : bool
        Replace an existing ``out``; without it an existing folder is refused
        before any work.
    progress : bool
        Progress lines on stderr.

    Returns
    -------
    ScenarioResult
    """
    from seethrough.outputs import atomic_dir, check_target
    from seethrough.scenario import Scenario, load_scenario

    sc = (scenario_or_path if isinstance(scenario_or_path, Scenario)
          else load_scenario(scenario_or_path if isinstance(scenario_or_path, Mapping)
                             else Path(scenario_or_path)))
    target = None if out is None else check_target(out, force=force, kind="folder",
                                                    name="out")
    res = compute_scenario(sc, progress=progress)
    if target is None:
        return res
    with atomic_dir(target, force=force) as tmp:
        write_outputs(res, tmp)
    if progress:
        print(f"seethrough map [{sc.name}] wrote {target}", file=sys.stderr, flush=True)
    return dataclasses.replace(res, out=target)
