"""The MAP estimate of Bayesian compressive sensing (Eq. 11) in cvxpy.

With the laser-free cells I_f (``zero``) fixed to α_f = 0 (Eq. 8) and the
prior α_U ~ N(0, R_U) on the unknown cells U, the MAP estimate of Eq. 11
minimises the negative log posterior (Eq. 9-10)::

    ‖y − A_U α‖²/(2σ₀²) + ½ αᵀ R_U⁻¹ α,      R = (σσᵀ) ∘ S,
    [S]_{k1 k2} = exp(−‖ξ_k1 − ξ_k2‖/ζ)                          (Sec. IV-A)

over cell centres ξ in metres.  The paper writes R = (σσᵀ) ⊗ S; the sizes
only match for the element-wise (Hadamard) product ∘, which is what is
meant and what is used here.

R⁻¹ is never formed: with a factor R_U = L Lᵀ and α = L w the objective is
``½‖w‖² + ‖y − (A_U L) w‖²/(2σ₀²)``.  L is the Cholesky factor; if R_U is
numerically singular (very large ζ) the eigen-factor L = V·diag(√λ) is used
with the eigenvalues floored at ``EIGEN_FLOOR × λ_max`` (recorded in
``Solution.info["factor"]``).

``sigma0 = 0`` is the noiseless limit: ``min ½ αᵀR⁻¹α s.t. A_U α = y``.
``nonneg=True`` adds α ≥ 0 (the non-negative MAP, a QP; an extension).
Cells with σₖ = 0 have a prior that pins them to 0: they are fixed to 0
like the ``zero`` cells.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np
import scipy.linalg as sla
from scipy.spatial.distance import cdist

from formulations import _solve
from formulations.certificates import bcs_certificate
from seethrough._validation import (
    check_array,
    check_mask,
    check_matrix,
    check_scalar,
    check_vector,
    fail,
)
from seethrough.grid import Grid, as_grid
from seethrough.solution import ERROR, Solution

EIGEN_FLOOR = 1e-12
"""Relative floor on the eigenvalues of R_U when its Cholesky factorisation fails."""


def correlation(grid: Any, zeta: float, cells: Any = None) -> np.ndarray:
    """The exponential correlation S of Sec. IV-A, [S]_{k1k2} = exp(−‖ξ_k1 − ξ_k2‖/ζ).

    Parameters
    ----------
    grid : Grid or (ny, nx)
        Cell centres ξ in metres come from :meth:`Grid.centers`.
    zeta : float
        Correlation length ζ in metres, ≥ 0; ζ = 0 is the limit S = I.
    cells : int array, optional
        Flat indices k of the cells to keep (default: all, in cell order).

    Examples
    --------
    >>> S = correlation((1, 2), zeta=1.0)
    >>> bool(np.isclose(S[0, 1], np.exp(-1.0)))
    True
    """
    grid = as_grid(grid)
    zeta = check_scalar("zeta", zeta, low=0.0)
    centres = grid.centers() if cells is None else grid.centers()[np.asarray(cells)]
    distance = cdist(centres, centres)
    if zeta == 0.0:
        return (distance == 0).astype(float)
    return np.exp(-distance / zeta)


def prior_cov(sigma: Any, S: np.ndarray) -> np.ndarray:
    """R = (σσᵀ) ∘ S (Sec. IV-A; ∘ is the element-wise product)."""
    sigma = np.asarray(sigma, dtype=float).ravel()
    return np.outer(sigma, sigma) * S


def prior_factor(R: np.ndarray) -> tuple[np.ndarray, str]:
    """A factor L with R = L Lᵀ: Cholesky, or the floored eigen-factor.

    Returns ``(L, kind)`` with ``kind`` ``"cholesky"`` or ``"eigen"``.
    """
    try:
        return np.linalg.cholesky(R), "cholesky"
    except np.linalg.LinAlgError:
        values, vectors = sla.eigh(R)
        floor = EIGEN_FLOOR * max(float(values.max()), 0.0)
        return vectors * np.sqrt(np.maximum(values, floor)), "eigen"


@dataclass(frozen=True)
class BCSModel:
    """A built MAP problem in the whitened variable w (α_U = L w)."""

    problem: cp.Problem
    w: cp.Variable
    data: cp.Constraint | None
    nonneg: cp.Constraint | None
    M: np.ndarray
    L: np.ndarray
    unknown: np.ndarray
    factor: str
    grid: Grid


def _validated(A: Any, y: Any, grid: Any, zeta: Any, sigma: Any, sigma0: Any, zero: Any,
               nonneg: Any) -> dict[str, Any]:
    grid = as_grid(grid)
    A = check_matrix("A", A, grid.n)
    y = check_vector("y", y, A.shape[0])
    zeta = check_scalar("zeta", zeta, low=0.0)
    sigma0 = check_scalar("sigma0", sigma0, low=0.0)
    if np.ndim(sigma) == 0:
        s = check_scalar("sigma", sigma, low=0.0)
        sigma = np.full(grid.shape, s)
    else:
        sigma = check_array("sigma", sigma, shape=grid.shape)
        if (sigma < 0).any():
            fail("sigma", "standard deviations >= 0", sigma)
    zero = check_mask("zero", zero, grid.shape)
    if not isinstance(nonneg, bool | np.bool_):
        fail("nonneg", "True or False", nonneg)
    return {"A": A, "y": y, "grid": grid, "zeta": zeta, "sigma": sigma, "sigma0": sigma0,
            "zero": zero, "nonneg": bool(nonneg)}


def _build(opts: dict[str, Any]) -> BCSModel:
    grid, A, y, sigma0 = opts["grid"], opts["A"], opts["y"], opts["sigma0"]
    fixed = opts["sigma"].ravel() == 0
    if opts["zero"] is not None:
        fixed |= opts["zero"].ravel()
    unknown = np.flatnonzero(~fixed)  # U: the cells of α_{o,u} (Eq. 8)
    R = prior_cov(opts["sigma"].ravel()[unknown], correlation(grid, opts["zeta"], unknown))
    L, factor = prior_factor(R)
    M = A[:, unknown] @ L  # A_U α = A_U L w = M w
    w = cp.Variable(unknown.size, name="w")
    alpha = L @ w
    data = None
    constraints: list[cp.Constraint] = []
    if sigma0 > 0:
        objective = cp.sum_squares(y - M @ w) / (2 * sigma0**2) + cp.sum_squares(w) / 2
    else:
        objective = cp.sum_squares(w) / 2  # ½ αᵀR⁻¹α
        data = M @ w == y  # A_U α = y
        constraints.append(data)
    nonneg = None
    if opts["nonneg"]:
        nonneg = alpha >= 0
        constraints.append(nonneg)
    problem = cp.Problem(cp.Minimize(objective), constraints)
    return BCSModel(problem, w, data, nonneg, np.asarray(M), L, unknown, factor, grid)


def bcs_map(
    A: Any,
    y: Any,
    grid: Any,
    *,
    zeta: float,
    sigma: Any,
    sigma0: float,
    zero: Any = None,
    nonneg: bool = False,
    solver: str | None = None,
    solver_options: dict[str, Any] | None = None,
) -> Solution:
    """MAP estimate α̂ of Eq. 11 with the exponential prior of Sec. IV-A, via cvxpy.

    Parameters
    ----------
    A : sparse or dense matrix, shape (m, ny*nx)
        Φ, columns in cell order.
    y : array (m,)
        Centred RSSI ỹ.
    grid : Grid or (ny, nx)
    zeta : float
        Correlation length ζ (metres, ≥ 0; 0 means S = I).
    sigma : float or array (ny, nx)
        Prior standard deviations σₖ (≥ 0; σₖ = 0 fixes cell k to 0).
    sigma0 : float
        Noise standard deviation σ₀ (≥ 0; 0 is the noiseless problem).
    zero : bool array (ny, nx), optional
        Cells fixed to 0 (I_f, α_f = 0 in Eq. 8).
    nonneg : bool
        Non-negative MAP (α ≥ 0).
    solver : {"CLARABEL", "OSQP", "SCS"} or None
        Case-insensitive; default Clarabel (tight), SCS as fallback.
    solver_options : dict, optional
        Overrides of the solver settings.

    Returns
    -------
    Solution
        ``x`` is α̂ (ny, nx) (exactly 0 on fixed cells); ``objective`` the
        Eq. 11 objective ‖y − Aα̂‖²/(2σ₀²) + ½α̂ᵀR⁻¹α̂ (½α̂ᵀR⁻¹α̂ when σ₀ = 0)
        at α̂, computed through the factor; ``info`` has the certificate,
        the factor kind, the unknown cells and solver provenance.
    """
    opts = _validated(A, y, grid, zeta, sigma, sigma0, zero, nonneg)
    grid = opts["grid"]
    model = _build(opts)
    if model.unknown.size == 0:
        return _all_fixed(opts)
    what_instead = ("with sigma0 = 0 the data must be matched exactly by the unknown cells"
                    + (" with alpha >= 0" if opts["nonneg"] else "")
                    + ": use sigma0 > 0 (the noisy MAP always has a solution)")
    report = _solve.solve(model.problem, solver=solver, solver_options=solver_options,
                          what_instead=what_instead)
    info: dict[str, Any] = {
        "cvxpy_status": report.cvxpy_status,
        "solver_version": report.solver_version,
        "solver_settings": report.settings,
        "cvxpy_version": cp.__version__,
        "cvxpy_value": model.problem.value,
        "fallback": report.fallback,
        "factor": model.factor,
        "unknown": model.unknown,
        "options": {"zeta": opts["zeta"], "sigma0": opts["sigma0"], "nonneg": opts["nonneg"]},
    }
    solver_name = f"cvxpy/{report.solver}"
    if model.w.value is None or report.status == ERROR:
        warnings.warn(f"{solver_name} failed ({report.cvxpy_status}); x is NaN (status='error')",
                      RuntimeWarning, stacklevel=2)
        return Solution(x=np.full(grid.shape, np.nan), objective=math.nan, status=ERROR,
                        n_iter=report.n_iter, solve_time=report.solve_time, solver=solver_name,
                        info=info)
    w = np.asarray(model.w.value, dtype=float)
    alpha = np.zeros(grid.n)
    alpha[model.unknown] = model.L @ w
    # cvxpy's Lagrangian is f + λᵀ(lhs − rhs): the dual of M w == y is −ν.
    nu = None if model.data is None else -np.asarray(model.data.dual_value, dtype=float)
    lam = None if model.nonneg is None else np.asarray(model.nonneg.dual_value, dtype=float)
    cert = bcs_certificate(model.M, model.L, opts["y"], w, sigma0=opts["sigma0"], nu=nu,
                           lam=lam, nonneg=opts["nonneg"])
    info.update(certificate=cert.as_dict(), w=w, nu=nu, lam=lam)
    return Solution(x=alpha.reshape(grid.shape), objective=cert.primal_objective,
                    status=report.status, n_iter=report.n_iter, solve_time=report.solve_time,
                    solver=solver_name, info=info)


def _all_fixed(opts: dict[str, Any]) -> Solution:
    """Every cell fixed: α̂ = 0, feasible only if y = 0 when noiseless."""
    y, sigma0 = opts["y"], opts["sigma0"]
    if sigma0 == 0 and np.any(y != 0):
        msg = ("the problem is infeasible: every cell is fixed to 0 (zero mask / sigma = 0) but "
               "y != 0 with sigma0 = 0; use sigma0 > 0 or free some cells")
        raise _solve.InfeasibleProblemError(msg)
    objective = float(y @ y) / (2 * sigma0**2) if sigma0 > 0 else 0.0
    return Solution(x=np.zeros(opts["grid"].shape), objective=objective, status="optimal",
                    solver="closed form (no unknown cells)", info={"unknown": np.array([], int)})
