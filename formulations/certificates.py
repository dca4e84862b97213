"""Optimality certificates: "this is the optimum", checked, not taken on trust.

From a solved instance's primal point and cvxpy's dual values, each function
builds an *exactly* dual-feasible point (repairing the solver's small
infeasibility by a minimal correction and a scaling), evaluates the dual
objective there and reports the duality gap.  By weak duality the dual value
is a lower bound on the optimum, so a small gap with a small primal residual
certifies the primal point.

TV (Eqs. 16-18).  With D = [Dx; Dy] and the free cells 𝓕 (outside ``zero``),
the primal ``min TV(f) s.t. data(f), f_zero = 0, [f ≥ 0]`` has the dual::

    max  d(y)   s.t.  p ∈ P,  (Dᵀp − Aᵀy)_𝓕 = 0   (≥ 0 with nonneg)

where P = {‖p‖∞ ≤ 1} (anisotropic) or {‖(px, py)_cell‖₂ ≤ 1 per cell}
(isotropic) is the dual-norm ball of Eq. 16's norm, the zero cells' rows are
absorbed by the multipliers of ``f_zero = 0``, a positive remainder by those
of ``f ≥ 0``, and

    equality  d(y) = bᵀy
    ball      d(y) = bᵀy − eps‖y‖₂
    penalty   d(y) = bᵀy − ‖y‖₂²/(2 mu)

BCS MAP (Eq. 11) in the whitened coordinates α = L w (R = L Lᵀ), M = A_U L::

    min ½‖w‖² + ‖y − M w‖²/(2σ₀²)  [s.t. L w ≥ 0]
    dual  max νᵀy − ½‖Mᵀν + Lᵀλ‖² − (σ₀²/2)‖ν‖²,  λ ≥ 0

(σ₀ = 0 is the noiseless problem with ``M w = y``; the same dual holds).
Stationarity ``w = Mᵀν + Lᵀλ`` is the R⁻¹-free form of
R⁻¹α = Aᵀν + λ.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from formulations.differences import difference_matrices, tv_value
from seethrough._validation import check_array, check_mask, check_matrix, check_vector
from seethrough.grid import as_grid


@dataclass(frozen=True)
class Certificate:
    """Figures that certify (or refute) the optimality of a primal point.

    Attributes
    ----------
    primal_objective : float
        Objective at the primal point, evaluated in numpy.
    dual_objective : float
        Dual objective at the repaired, exactly dual-feasible point (a lower
        bound on the optimum).
    primal_residual : float
        Largest absolute violation of a primal constraint (data constraint,
        zero cells, non-negativity).
    dual_residual : float
        How far cvxpy's duals were from dual feasibility: the ∞-norm of the
        correction applied (TV), or of the stationarity residual (BCS), and
        the excess of the dual norm over 1 (TV).
    gap : float
        ``primal_objective − dual_objective``.
    relative_gap : float
        ``|gap| / max(|primal_objective|, |dual_objective|)`` (0 if both are 0).
    """

    primal_objective: float
    dual_objective: float
    primal_residual: float
    dual_residual: float
    gap: float
    relative_gap: float

    def as_dict(self) -> dict[str, float]:
        """The figures as a plain dict (for JSON)."""
        return {k: float(v) for k, v in asdict(self).items()}


def _certificate(primal: float, dual: float, primal_res: float, dual_res: float) -> Certificate:
    gap = primal - dual
    scale = max(abs(primal), abs(dual))
    rel = abs(gap) / scale if scale > 0 else 0.0
    return Certificate(primal, dual, primal_res, dual_res, gap, rel)


def _dual_norms(q: np.ndarray, n: int, norm: str) -> np.ndarray:
    """Per-component (anisotropic) or per-cell (isotropic) dual norms of q = (qx, qy)."""
    if norm == "anisotropic":
        return np.abs(q)
    return np.hypot(q[:n], q[n:])


def tv_certificate(
    A: Any,
    b: Any,
    grid: Any,
    x: Any,
    *,
    p: Any,
    y: Any,
    norm: str,
    constraint: str,
    eps: float | None = None,
    mu: float | None = None,
    boundary: str,
    zero: Any = None,
    nonneg: bool = False,
) -> Certificate:
    """Duality-gap certificate of a TV solution (Eqs. 16-18; all variants).

    Parameters
    ----------
    A, b, grid, norm, constraint, eps, mu, boundary, zero, nonneg
        As :func:`formulations.tv_problem`.
    x : array (ny, nx)
        The primal point.
    p : array (2, ny, nx)
        Dual field of the gradient constraints g = D F (the subgradient of
        TV at the optimum); :func:`formulations.total_variation.duals` extracts it.
    y : array (m,)
        Multiplier of the data term: the dual of ``b = A f`` ("equality"),
        γ (b − A f)/‖b − A f‖ ("ball"), mu (b − A f) ("penalty").

    Returns
    -------
    Certificate

    Notes
    -----
    Repair of (p, y) to exact dual feasibility: (1) components of p on rows
    of D that are identically zero (Neumann edges) are set to 0, they do not
    enter Dᵀp; (2) the target on the free cells is v = Aᵀy + λ with
    λ = max(Dᵀp − Aᵀy, 0) under ``nonneg`` (else 0); when no cell is fixed,
    range(Dᵀ) = 1⊥ (TV ignores constants), so y is first moved along A·1 to
    make 1ᵀv = 0; (3) p ← p + D_𝓕u with D_𝓕ᵀD_𝓕 u = v − (Dᵀp)_𝓕 (the
    minimum-norm correction); (4) (p, y, λ) are divided by
    s = max(1, max dual norm of p), which keeps the linear condition exact.
    """
    grid = as_grid(grid)
    A = check_matrix("A", A, grid.n)
    m, n = A.shape
    b = check_vector("b", b, m)
    X = check_array("x", x, shape=grid.shape)
    f = X.ravel()
    q = check_array("p", p, shape=(2, *grid.shape)).reshape(2 * n).copy()
    y = check_vector("y", y, m).copy()
    zero = check_mask("zero", zero, grid.shape)
    fixed = np.zeros(n, dtype=bool) if zero is None else zero.ravel()
    free = ~fixed

    # --- primal objective and feasibility
    residual = A @ f - b
    primal = tv_value(X, norm=norm, boundary=boundary)
    violations = [0.0]
    if constraint == "equality":
        violations.append(float(np.linalg.norm(residual)))
    elif constraint == "ball":
        violations.append(max(float(np.linalg.norm(residual)) - float(eps), 0.0))
    else:
        primal += float(mu) / 2 * float(residual @ residual)
    if fixed.any():
        violations.append(float(np.abs(f[fixed]).max()))
    if nonneg:
        violations.append(max(-float(f.min()), 0.0))

    # --- repair the duals to exact feasibility
    Dx, Dy = difference_matrices(grid.shape, boundary=boundary)
    D = sp.csr_array(sp.vstack([Dx, Dy]))
    q[np.diff(D.indptr) == 0] = 0.0  # rows of D that are identically zero
    stationarity = D.T @ q - A.T @ y
    lam = np.maximum(stationarity, 0.0) if nonneg else np.zeros(n)
    lam[fixed] = 0.0
    if not fixed.any():
        ones_image = A @ np.ones(n)
        denom = float(ones_image @ ones_image)
        excess = float((A.T @ y + lam).sum())
        if denom == 0.0:
            if abs(excess) > 0:
                return _certificate(primal, -np.inf, max(violations), np.inf)
        else:
            y = y - excess * ones_image / denom
    target = (A.T @ y + lam)[free]
    rhs = target - (D.T @ q)[free]
    D_free = sp.csc_array(D[:, free]) if fixed.any() else sp.csc_array(D)
    laplacian = sp.csc_array(D_free.T @ D_free)
    if fixed.any():
        u = spla.spsolve(laplacian, rhs)
    else:
        # D ignores constants: pin u_0 = 0 (the equation of row 0 follows from 1ᵀrhs = 0).
        u = np.zeros(n)
        u[1:] = spla.spsolve(sp.csc_array(laplacian[1:, 1:]), rhs[1:])
    delta = D_free @ u
    q = q + delta
    scale = max(1.0, float(_dual_norms(q, n, norm).max(initial=0.0)))
    y = y / scale

    # --- dual objective at the feasible point
    if constraint == "equality":
        dual = float(b @ y)
    elif constraint == "ball":
        dual = float(b @ y) - float(eps) * float(np.linalg.norm(y))
    else:
        dual = float(b @ y) - float(y @ y) / (2 * float(mu))
    dual_res = max(float(np.abs(delta).max(initial=0.0)), scale - 1.0)
    return _certificate(primal, dual, max(violations), dual_res)


def bcs_certificate(
    M: Any,
    L: Any,
    y: Any,
    w: Any,
    *,
    sigma0: float,
    nu: Any = None,
    lam: Any = None,
    nonneg: bool = False,
) -> Certificate:
    """Duality-gap / KKT certificate of a BCS MAP estimate (Eq. 11), whitened form.

    Parameters
    ----------
    M : array (m, n_u)
        A restricted to the unknown cells, times the prior factor: M = A_U L.
    L : array (n_u, n_u)
        Factor of the prior covariance, R_U = L Lᵀ.
    y : array (m,)
        Measurements.
    w : array (n_u,)
        Whitened primal point (α_U = L w).
    sigma0 : float
        Noise standard deviation; 0 for the noiseless problem ``M w = y``.
    nu : array (m,), optional
        Multiplier of the data; required when ``sigma0 == 0`` (minus cvxpy's
        dual of ``M w == y``); for σ₀ > 0 the optimal ν = (y − M w)/σ₀² is used.
    lam : array (n_u,), optional
        cvxpy's dual of ``L w ≥ 0`` (with ``nonneg``); projected onto ≥ 0.

    Returns
    -------
    Certificate
        ``primal_objective`` is ‖y − Aα‖²/(2σ₀²) + ½αᵀR⁻¹α = ½‖w‖² + ‖y − Mw‖²/(2σ₀²)
        (½‖w‖² when σ₀ = 0); ``dual_residual`` is ‖w − Mᵀν − Lᵀλ‖∞.
    """
    M = np.asarray(M, dtype=float)
    L = np.asarray(L, dtype=float)
    y = np.asarray(y, dtype=float)
    w = np.asarray(w, dtype=float)
    residual = y - M @ w
    violations = [0.0]
    if sigma0 > 0:
        primal = 0.5 * float(w @ w) + float(residual @ residual) / (2 * sigma0**2)
        nu = residual / sigma0**2 if nu is None else np.asarray(nu, dtype=float)
    else:
        primal = 0.5 * float(w @ w)
        violations.append(float(np.linalg.norm(residual)))
        if nu is None:
            msg = "nu: expected the multiplier of M w = y when sigma0 == 0, got None"
            raise ValueError(msg)
        nu = np.asarray(nu, dtype=float)
    if nonneg:
        violations.append(max(-float((L @ w).min(initial=0.0)), 0.0))
        lam = np.zeros(L.shape[0]) if lam is None else np.maximum(np.asarray(lam, float), 0.0)
    else:
        lam = np.zeros(L.shape[0])
    w_dual = M.T @ nu + L.T @ lam  # the w that minimises the Lagrangian
    dual = float(nu @ y) - 0.5 * float(w_dual @ w_dual) - sigma0**2 / 2 * float(nu @ nu)
    dual_res = float(np.abs(w - w_dual).max(initial=0.0))
    return _certificate(primal, dual, max(violations), dual_res)
