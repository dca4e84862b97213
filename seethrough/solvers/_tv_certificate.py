"""Dual certificates of the TV problems (Eqs. 16-18 and the noisy variants).

Private helpers of :mod:`seethrough.solvers.tv`.  With ``G = D E`` (the
gradient of Eq. 16 acting on the unknown cells, ``E`` embedding them with
zeros in the ``zero`` cells) and ``A`` the ray matrix on the unknown cells,
the Fenchel dual of

    min_f  TV(G f) + h(A f)  [+ ι(f ≥ 0)]

is ``max_{z, y}  -h*(-y)`` subject to ``‖z_cell‖ ≤ 1`` (ℓ∞ per edge for the
anisotropic TV, ℓ2 per cell for the isotropic one) and ``Gᵀz = Aᵀy``
(``Gᵀz − Aᵀy ≥ 0`` with ``f ≥ 0``), where the dual objective is

    equality (b = A f)        bᵀy
    ball (‖A f − b‖ ≤ eps)    bᵀy − eps ‖y‖
    penalty (mu/2 ‖A f − b‖²) bᵀy − ‖y‖² / (2 mu).

Any dual-feasible ``(z, y)`` bounds the optimum from below (weak duality), so
``TV(f) + h(A f) − dual`` is a certified optimality gap for any feasible f.
:func:`repair` turns an approximate dual (from ADMM or from the identified
support) into an exactly feasible one by the minimum-norm correction of z on
a chosen set of edges: a graph-Laplacian solve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csg
import scipy.sparse.linalg as spla

from seethrough.solvers._sparse_cholesky import SparseCholesky
from seethrough.solvers._tv_kernels import LaplacianSolver, grad_adjoint

# The Laplacian is factored by SparseCholesky when its predicted work (Σ column counts²)
# is at most this many per cell: measured, the numba factor runs at about 1 GFLOP/s and
# SuperLU takes 1.3-2.4 µs per cell at 64²-256², so this keeps the own factor to at most
# about half of SuperLU's time (64² faces: 1.5e6 against 2.7e6; 128²: 2.5e7 against 1.1e7).
_OWN_FACTOR_FLOPS_PER_CELL = 650.0
# ... and is not tried above this many cells (its symbolic analysis would be wasted: the
# envelope's work per cell grows like √n, 370 at 4,096 cells and 1,500 at 16,384).
_OWN_FACTOR_MAX_CELLS = 10_000


def dual_value(y: np.ndarray, b: np.ndarray, constraint: str, eps: float, mu: float) -> float:
    """The dual objective at ``y`` (see the module docstring)."""
    val = float(b @ y)
    if constraint == "ball":
        val -= eps * float(np.linalg.norm(y))
    elif constraint == "penalty":
        val -= float(y @ y) / (2.0 * mu)
    return val


def unknown_differences(shape: tuple[int, int], periodic: bool,
                        keep: np.ndarray) -> tuple[sp.csr_array, np.ndarray]:
    """``edge_matrix`` over all 2n differences, and the mask of its non-empty rows (the
    differences that involve an unknown cell)."""
    n = shape[0] * shape[1]
    D = edge_matrix(shape, periodic, keep, np.arange(2 * n))
    return D, np.diff(D.indptr) > 0


def edge_matrix(shape: tuple[int, int], periodic: bool, keep: np.ndarray,
                edges: np.ndarray) -> sp.csr_array:
    """Rows ``edges`` (flat indices into the (2, ny, nx) gradient) of ``G = D E``.

    Columns are the unknown cells ``keep`` (flat cell indices, sorted).
    """
    ny, nx = shape
    n = ny * nx
    axis_v = edges >= n
    k = np.where(axis_v, edges - n, edges)
    iy, ix = np.divmod(k, nx)
    # Forward difference: +1 at the next cell, -1 at the cell; Eq. 16's last
    # periodic difference is F_last - F_first, i.e. +1 at the cell, -1 at the first.
    last_h = (~axis_v) & (ix == nx - 1)
    last_v = axis_v & (iy == ny - 1)
    last = last_h | last_v
    nxt = np.where(axis_v, ((iy + 1) % ny) * nx + ix, iy * nx + (ix + 1) % nx)
    first = np.where(axis_v, ix, iy * nx)
    plus = np.where(last, k, nxt)
    minus = np.where(last, first, k)
    valid = ~last | periodic
    rows = np.arange(edges.size)
    col_of = np.full(n, -1, dtype=np.int64)
    col_of[keep] = np.arange(keep.size)
    r = np.concatenate([rows[valid], rows[valid]])
    c = np.concatenate([col_of[plus[valid]], col_of[minus[valid]]])
    v = np.concatenate([np.ones(valid.sum()), -np.ones(valid.sum())])
    # A difference whose two ends are the same cell (one-wide grids) is identically 0.
    same = np.concatenate([plus[valid] == minus[valid]] * 2)
    ok = (c >= 0) & ~same
    return sp.csr_array((v[ok], (r[ok], c[ok])), shape=(edges.size, keep.size))


@dataclass
class Repaired:
    z: np.ndarray  # (2, ny, nx) exactly dual feasible after scaling by 1/gamma
    y: np.ndarray
    gamma: float  # z/gamma, y/gamma is the feasible pair
    infeasibility: float  # max |residual of the dual equality| after the correction


class Repairer:
    """Minimum-norm correction of a dual field on a set of edges.

    Solves ``min ‖δ‖`` over δ supported on ``edges`` with ``(Gᵀ(z0 + δ))_u =
    (Aᵀy)_u + λ`` (λ = 0, or λ ≥ 0 with ``nonneg``), i.e. the graph Laplacian
    system ``G_Sᵀ G_S φ = t``, ``δ = G_S φ``.  Components of the graph with no
    edge to a ``zero`` cell are singular (constants); one cell of each is
    grounded, which is exact when the right-hand side sums to zero there.
    """

    def __init__(self, shape: tuple[int, int], periodic: bool, keep: np.ndarray,
                 edges: np.ndarray | None) -> None:
        self.shape = shape
        self.periodic = periodic
        self.keep = keep
        n = shape[0] * shape[1]
        self.full = edges is None
        self.fft = None
        if self.full and keep.size == n:
            # No zero cells, all edges: the Laplacian DᵀD of the whole grid (FFT/DCT).
            self.fft = LaplacianSolver(shape, periodic)
            self.singular_roots = np.array([0])
            self.components = np.zeros(n, dtype=np.int64)
            self.singular = np.array([True])
            return
        if edges is None:
            edges = np.arange(2 * n)
        self.edges = edges
        gs = edge_matrix(shape, periodic, keep, edges)
        self.gs = gs
        lap = sp.csc_array(gs.T @ gs)
        # Components among unknown cells joined by the chosen edges (the off-diagonal
        # pattern of the Laplacian); a component is grounded (nonsingular) if one of its
        # edges leads to a zero cell (a row of gs with a single entry).
        nnz_row = np.diff(gs.indptr)
        ncomp, comp = csg.connected_components(lap, directed=False)
        grounded = np.zeros(ncomp, dtype=bool)
        single = np.flatnonzero(nnz_row == 1)
        if single.size:
            cols = gs.indices[gs.indptr[single]]
            grounded[comp[cols]] = True
        order = np.argsort(comp, kind="stable")
        first = order[np.searchsorted(comp[order], np.arange(ncomp))]
        roots = first[~grounded]
        self.singular_roots = roots
        self.components = comp
        self.singular = ~grounded
        diag = np.zeros(keep.size)
        diag[roots] = 1.0
        grounded_lap = sp.csc_array(lap + sp.diags_array(diag))
        # The grounded Laplacian is symmetric positive definite: Cholesky.  Small ones are
        # factored here (measured at 64², a face of 7,664 edges: 1.7 ms against SuperLU's
        # 5.4 ms, solves 0.15 ms either way); where the envelope order's work would exceed
        # about half of SuperLU's time (it grows like n^1.5), SuperLU's symmetric mode with
        # its minimum-degree order (0.30 -> 0.15 ms per solve at 64² against the default).
        self._solve = None
        if keep.size <= _OWN_FACTOR_MAX_CELLS:
            own = SparseCholesky(grounded_lap)
            if own.flops <= _OWN_FACTOR_FLOPS_PER_CELL * keep.size:
                try:
                    own.factor()
                    self._solve = own.solve
                except np.linalg.LinAlgError:  # a pivot lost to rounding: LU needs no sign
                    pass
        if self._solve is None:
            lu = spla.splu(grounded_lap, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                           options={"SymmetricMode": True})
            self._solve = lu.solve

    def correction(self, t_u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``δ`` (2, ny, nx) with ``(Gᵀδ)_u ≈ t`` and the per-root imbalance left over."""
        ny, nx = self.shape
        if self.fft is not None:
            imbalance = np.array([t_u.sum()])
            tt = (t_u - t_u.mean()).reshape(self.shape)
            phi = self.fft.solve(tt, 1.0, 0.0)
            from seethrough.solvers._tv_kernels import grad

            return grad(phi, self.periodic), imbalance
        phi = self._solve(t_u)
        delta = np.zeros(2 * ny * nx)
        delta[self.edges] = self.gs @ phi
        return delta.reshape(2, ny, nx), phi[self.singular_roots]


_OVER_RELAX = 1.9
"""ω of the alternating projections in :func:`certify` (measured, the corrections to reach
the scaling that certifies tol = 1e-4, ω = 1 → 1.9: 64² coordinated anisotropic 16 → 8,
128² random 30 → 21, 32² coordinated 60 → 57; on the isotropic faces measured, 64² coordinated
and random, the counts did not change)."""


def certify(
    z0: np.ndarray,
    y: np.ndarray,
    *,
    A_u: sp.csr_array,
    AT_u: sp.csr_array,
    repairer: Repairer,
    isotropic: bool,
    nonneg: bool,
    active: np.ndarray | None = None,
    n_project: int = 0,
    stop_gamma: float = 1.0,
) -> Repaired:
    """Make ``(z0, y)`` dual feasible: correct z on the repairer's edges, then scale.

    With ``nonneg``, ``active`` (bool over the unknown cells) marks where the
    bound f ≥ 0 is taken to hold with equality, so that its multiplier
    λ = Gᵀz − Aᵀy may stay positive there; elsewhere λ is driven to 0.
    Up to ``n_project`` alternating projections pull z into the unit ball(s);
    they stop once max ‖z_cell‖ ≤ ``stop_gamma`` (the scaling that already
    certifies the caller's tolerance; each plain projection shrinks the excess
    by about a third on the measured faces, and they are over-relaxed by
    ``_OVER_RELAX``), and, when ``stop_gamma`` > 1, as soon as the rate of the
    last one cannot bring them there in the projections left.
    """
    shape = repairer.shape
    periodic = repairer.periodic
    keep = repairer.keep
    ny, nx = shape
    gtz = grad_adjoint(z0, periodic).ravel()[keep]
    aty = AT_u @ y
    rho0 = gtz - aty  # must become 0 (or >= 0 with nonneg)
    if nonneg:
        # t = -rho0 + lam with lam >= 0 on the active cells (the bound's multiplier).
        # On a component without a zero cell the correction must sum to 0, so lam is
        # rescaled there to sum to the component's sum of rho0.
        act = np.ones(keep.size, dtype=bool) if active is None else active
        lam = np.where(act, np.maximum(rho0, 0.0), 0.0)
        comp = repairer.components
        ncomp = repairer.singular.size
        s_rho = np.bincount(comp, weights=rho0, minlength=ncomp)
        s_lam = np.bincount(comp, weights=lam, minlength=ncomp)
        n_act = np.bincount(comp, weights=act.astype(float), minlength=ncomp)
        sing = repairer.singular & (s_rho >= 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(s_lam > 0, s_rho / s_lam, 0.0)
            uniform = np.where((s_lam <= 0) & (n_act > 0), s_rho / n_act, 0.0)
        scale_c = np.where(sing, ratio, 1.0)
        add_c = np.where(sing, uniform, 0.0)
        lam = lam * scale_c[comp] + np.where(act, add_c[comp], 0.0)
        t = -rho0 + lam
    else:
        t = -rho0
    delta, _ = repairer.correction(t)
    z = z0 + delta
    # Alternating projections between the unit ball(s) and the affine set of fields
    # with the same divergence (von Neumann), over-relaxed: z + ω (P_affine P_ball z − z)
    # is an affine combination of two fields of the affine set, so it stays exactly on
    # it, and only the scaling γ depends on how well the steps converge (the field with
    # the smallest γ seen is kept).  Given a ``stop_gamma`` above 1 they stop where the
    # rate of the last step cannot reach it in the steps left (the excess over 1 falls
    # about geometrically: measured at 64² coordinated, by 0.32 a step on an anisotropic
    # face that certifies after 5, by 0.7-0.95 on an isotropic one that never does,
    # where the 20 steps cost 12 ms).
    target = grad_adjoint(z, periodic).ravel()[keep]
    goal = max(1.0 + 1e-12, stop_gamma) - 1.0
    predict = stop_gamma > 1.0
    best_z, best_top = z, math.inf
    excess = math.inf
    for k in range(n_project + 1):
        mag_c = np.hypot(z[0], z[1]) if isotropic else np.abs(z)
        top = float(mag_c.max(initial=0.0))
        if top < best_top:
            best_z, best_top = z, top
        rate, excess = (top - 1.0) / excess, top - 1.0
        if (k == n_project or excess <= goal or (k == 0 and top > 1.5)
                or (predict and k >= 2
                    and (rate >= 1.0 or excess * rate ** (n_project - k) > goal))):
            break  # done, inside already, or too far out for the projections left
        zc = z / np.maximum(mag_c, 1.0)
        d2, _ = repairer.correction(target - grad_adjoint(zc, periodic).ravel()[keep])
        z = z + _OVER_RELAX * (zc + d2 - z)
    z = best_z
    res = grad_adjoint(z, periodic).ravel()[keep] - aty
    infeas = float(np.max(-res)) if nonneg else float(np.max(np.abs(res)))
    infeas = max(infeas, 0.0)
    gamma = max(1.0, best_top)
    return Repaired(z=z, y=y, gamma=gamma, infeasibility=infeas)
