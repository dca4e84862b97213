"""The Gaussian posterior of Eq. 11 at fixed hyper-parameters (private engine of ``bcs``).

Notation: A is Φ restricted to the unknown cells U (m × n_u), σ the prior
standard deviations over U (σ_k = 0: cell pinned to 0), D = diag(σ),
R = D S D, U = A D (the scaled rays), K = A R Aᵀ = U S Uᵀ and
C = σ₀² I + K.  Two algebraically identical forms of Eq. 11 are used, neither
of which needs R⁻¹ (so σ₀ = 0 and σ_k = 0 are allowed):

measurement space (m ≤ p, p = number of cells with σ_k > 0)
    α̂ = R Aᵀ C⁻¹ y,   Σ = R − R Aᵀ C⁻¹ A R   (Woodbury).
    Rays that meet no active cell ("dead": K_ii = 0) are left out of C.  C
    is factored by Cholesky.  If a pivot falls below the floor
    τ = PIVOT_FLOOR · max_i C_ii (C numerically singular: σ₀ = 0 with
    dependent rays, or rays whose cells all have σ_k ≈ 0), C is refactored
    with complete pivoting (LAPACK dpstrf), which stops at the first pivot
    ≤ τ: the rays reached form a set s with C_ss well conditioned, the
    others ("dropped") are numerically combinations of them.  α̂ and Σ are then
    the posterior given the rays s (for consistent data the same as with the
    pseudo-inverse, α̂ = RAᵀ(ARAᵀ)⁺y).  With S applied by FFT (or dense)
    W = S Uᵀ is dense and diag Σ = σ² ∘ (1 − colsum((L⁻¹ W_s)²)), with L⁻¹
    the inverse of the floored triangular factor (dtrtri; for triangular
    matrices a product with the computed inverse is as accurate as
    substitution, Du Croz & Higham 1992, and runs at level-3 speed); with a
    truncated (sparse) S, W is sparse and diag Σ reads C_ss⁻¹ = L⁻ᵀL⁻¹
    (dpotri, from the same floored factor) only at the pairs of rays that
    meet in each row of W.  Neither R nor an unfloored C is ever inverted.

cell space (p < m)
    with S_PP = L_F L_Fᵀ (Cholesky of the correlation of the active cells, or
    its eigen-factor floored at PIVOT_FLOOR if it is numerically singular),
    H = U L_F and M = Hᵀ H = V Λ Vᵀ (eigh; λ ≤ PIVOT_FLOOR · λ_max count as
    0): α̂ = D L_F (M + σ₀² I)⁺ Hᵀ y and Σ = σ₀² D L_F (M + σ₀²I)⁺ L_Fᵀ D,
    whose σ₀ → 0 limit is the projector on the null space of M.

The quantities the hyper-parameter updates need are returned with the mean
and the variance and computed without cancellation where it matters: on the
kept rays the residual is y_s − (Aα̂)_s = σ₀² C_ss⁻¹ y_s and
tr(A_s Σ A_sᵀ) = σ₀² (r − σ₀² tr C_ss⁻¹), both exactly 0 when σ₀ = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from scipy.linalg import blas, lapack

from seethrough.correlation import Correlation
from seethrough.solvers import _bcs_kernels as kern

PIVOT_FLOOR = 1e-13
"""Relative floor τ/max C_ii on Cholesky pivots (and on eigenvalues in cell space).

Rounding in C is about m·eps·max C_ii ≈ 1e-13 for m ≈ 600: a pivot below
that carries no information that survives double precision."""

_LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True)
class Posterior:
    """Posterior of Eq. 11 over the unknown cells, plus what Eq. 15 needs.

    Attributes
    ----------
    mean, var : ndarray (n_u,)
        α̂ and diag Σ (0 where σ_k = 0).
    gamma : ndarray (n_u,)
        1 − Σ_kk/σ_k² ∈ [0, 1] (0 where σ_k = 0), MacKay's γ_k.
    trace_asa : float
        tr(Φ Σ Φᵀ) over all m rays.
    resid2 : float
        ‖y − Φ α̂‖².
    noise_dof : float
        m − tr(I − R⁻¹Σ) = σ₀² tr C_ss⁻¹ + (number of dropped and dead rays):
        the measurements not explained by the parameters (MacKay's N − γ).
    log_evidence : float
        log N(y_s; 0, C_ss) over the kept rays (all rays unless C was
        numerically singular).
    quad : float
        α̂ᵀ R⁻¹ α̂ (computed through C or the factor, never R⁻¹).
    rank : int
        Number of rays kept (measurement space) or eigenvalues kept (cell space).
    form : str
        "measurement" or "cell".
    """

    mean: np.ndarray
    var: np.ndarray
    gamma: np.ndarray
    trace_asa: float
    resid2: float
    noise_dof: float
    log_evidence: float
    quad: float
    rank: int
    form: str


def _repeated_rays(A: sp.csr_array) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rays that repeat an earlier ray up to a factor: (mask, origin ray, factor c_j).

    Row j repeats row i < j when A_j = c_j A_i (same cells, proportional values, to 12
    significant digits).  Found once, from a canonical key per row (cells and values
    scaled by the first value); a Python loop over rows, run once per problem.
    """
    m = A.shape[0]
    repeat = np.zeros(m, dtype=bool)
    origin = np.arange(m)
    ratio = np.ones(m)
    first: dict[bytes, int] = {}
    for i in range(m):
        a, b = A.indptr[i], A.indptr[i + 1]
        if a == b:
            continue
        vals = A.data[a:b]
        key = A.indices[a:b].tobytes() + np.round(vals / vals[0], 12).tobytes()
        j = first.setdefault(key, i)
        if j != i:
            repeat[i], origin[i] = True, j
            ratio[i] = vals[0] / A.data[A.indptr[j]]
    return repeat, origin, ratio


class PosteriorEngine:
    """Computes :class:`Posterior` for a fixed A, y and S and any σ, σ₀.

    Parameters
    ----------
    A : csr_array (m, n_u)
        Φ restricted to the unknown cells.
    y : ndarray (m,)
    S : Correlation
        Over the unknown cells (same order as A's columns).
    form : {"auto", "measurement", "cell"}
        "auto": measurement space when m ≤ p, else cell space.
    """

    def __init__(self, A: sp.csr_array, y: np.ndarray, S: Correlation, form: str = "auto") -> None:
        self.A = sp.csr_array(A, dtype=float)
        self.A.sort_indices()
        self.At = sp.csr_array(self.A.T)
        self.At.sort_indices()
        self.y = np.asarray(y, dtype=float)
        self.S = S
        self.form = form
        self.m, self.n = self.A.shape
        self._S_sparse = S.tosparse() if S.method == "sparse" else None
        self._S_parts = (kern.as_csr_parts(self._S_sparse) if self._S_sparse is not None
                         else None)
        self._cell_cache: dict[str, Any] = {}
        self._repeat, self._origin, self._ratio = _repeated_rays(self.A)
        self._A2 = self.A.multiply(self.A).tocsr()

    # ------------------------------------------------------------------ dispatch
    def posterior(self, sigma: np.ndarray, sigma0: float) -> Posterior:
        """Eq. 11 at prior standard deviations ``sigma`` (n_u,) and noise σ₀."""
        sigma = np.asarray(sigma, dtype=float)
        active = np.flatnonzero(sigma > 0)
        p = active.size
        if p == 0:
            return self._prior_only(sigma0)
        form = self.form
        if form == "auto":
            form = "measurement" if self.m <= p else "cell"
        if form == "cell":
            return self._cell_space(sigma, active, float(sigma0))
        return self._measurement_space(sigma, float(sigma0))

    def _prior_only(self, sigma0: float) -> Posterior:
        """Every cell pinned to 0: α̂ = 0, Σ = 0, C = σ₀² I."""
        m, y = self.m, self.y
        zeros = np.zeros(self.n)
        r2 = float(y @ y)
        if sigma0 > 0:
            logev = -0.5 * (r2 / sigma0**2 + m * math.log(sigma0**2) + m * _LOG_2PI)
        else:
            logev = 0.0 if r2 == 0 else -math.inf
        return Posterior(zeros, zeros.copy(), zeros.copy(), 0.0, r2, float(m), logev, 0.0, 0,
                         "measurement")

    # ------------------------------------------------------------------ factor C
    @staticmethod
    def _factor(C: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cholesky of C with the pivot floor: (L_ss, kept rays s, dropped rays d)."""
        m = C.shape[0]
        tau = PIVOT_FLOOR * float(np.max(np.diag(C)))
        if tau <= 0:  # C == 0: no ray sees any active cell
            return np.zeros((0, 0)), np.zeros(0, dtype=np.int64), np.arange(m)
        L, info = lapack.dpotrf(C, lower=1, clean=1)
        if info == 0 and float(np.min(np.diag(L))) ** 2 > tau:
            return L, np.arange(m), np.zeros(0, dtype=np.int64)
        c, piv, rank, info = lapack.dpstrf(C, tol=tau, lower=1)
        if info < 0:  # pragma: no cover - LAPACK argument error
            msg = f"dpstrf failed with info={info}"
            raise RuntimeError(msg)
        order = np.asarray(piv, dtype=np.int64) - 1
        L = np.tril(c[:rank, :rank])  # dpstrf leaves the strict upper triangle untouched
        return L, order[:rank], np.sort(order[rank:])

    # ------------------------------------------------------------------ measurement space
    def _scaled(self, sigma: np.ndarray) -> tuple[sp.csr_array, sp.csr_array]:
        """U = A D (m × n_u) and Uᵀ = D Aᵀ (n_u × m) as CSR, sharing A's sparsity."""
        U = self.A.copy()
        U.data *= sigma[U.indices]
        Ut = self.At.copy()
        Ut.data *= np.repeat(sigma, np.diff(Ut.indptr))
        return U, Ut

    def _measurement_space(self, sigma: np.ndarray, sigma0: float) -> Posterior:
        y, m = self.y, self.m
        U, Ut = self._scaled(sigma)
        # C is built over the "core" rays: those that meet an active cell and do not
        # repeat an earlier ray.  A dead ray (K_ii = 0) adds its residual y_i and no
        # variance; a repeat j = c_j × ray i (same cells, e.g. two rays clipping one
        # corner cell) makes C exactly singular, so it is handled like a ray dropped by
        # the pivot floor, with K_j· = c_j K_i·.
        live = self._row_support(sigma)
        # A repeat carries information only through the noise it averages, σ₀²: below
        # the pivot floor (σ₀ = 0, or rounding-level σ₀) it is numerically redundant.
        floor = PIVOT_FLOOR * self._max_prior_diag(sigma)
        repeat = self._repeat if sigma0**2 <= floor else np.zeros(m, dtype=bool)
        core = np.flatnonzero(live & ~repeat)
        reps = np.flatnonzero(live & repeat)
        dead = np.flatnonzero(~live)
        nc = core.size
        Uc = sp.csr_array(U[core]) if nc < m else U
        Utc = sp.csr_array(Ut[:, core]) if nc < m else Ut
        K = np.zeros((nc, nc))
        if self._S_sparse is not None:
            # (n_u, nc): row k = (S D Aᵀ)_k, sparse, sorted indices.
            ptr, ind, val = kern.sparse_product(*self._S_parts, *kern.as_csr_parts(Utc), nc)
            W = sp.csr_array((val, ind, ptr), shape=(self.n, nc))
            kern.sparse_sparse_gram(*kern.as_csr_parts(Uc), *kern.as_csr_parts(W), K)
            Wt = None
        else:
            Wt = self.S.apply_rows(Uc)  # (nc, n_u) dense: row i = (S D a_i)ᵀ
            kern.sparse_dense_gram(*kern.as_csr_parts(Uc), Wt, K)
            W = None
        kdiag = np.diag(K).copy()
        K[np.diag_indices(nc)] += sigma0**2  # C = σ₀²I + K, in place (LAPACK copies it)
        if nc:
            L, s, d = self._factor(K)  # s, d index the core rays
        else:
            L, s, d = np.zeros((0, 0)), core, core
        K[np.diag_indices(nc)] = kdiag
        r = s.size
        ys = y[core[s]]
        Linv = cinv = None
        if r:
            v = sla.solve_triangular(L, ys, lower=True, check_finite=False)
            c = sla.solve_triangular(L, v, lower=True, trans="T", check_finite=False)
            logdet = 2.0 * float(np.sum(np.log(np.diag(L))))
            if W is not None:
                cinv = self._cho_inverse(L)
                tr_cinv = float(np.trace(cinv))
            else:
                # L⁻¹ of the floored factor; products with it are as accurate as
                # substitution for triangular matrices and run at level-3 BLAS speed.
                Linv, _ = lapack.dtrtri(L, lower=1)
                tr_cinv = float(np.einsum("ij,ij->", Linv, Linv))
        else:
            v = c = np.zeros(0)
            logdet = tr_cinv = 0.0
        if W is not None:
            pos = np.full(nc, -1, dtype=np.int64)
            pos[s] = np.arange(r)
            q = np.empty(self.n)
            kern.selected_quadratic(*kern.as_csr_parts(W), pos,
                                    cinv if r else np.zeros((0, 0)), q)
            cfull = np.zeros(nc)
            cfull[s] = c
            mean = sigma * (W @ cfull)
        else:
            Ws = Wt if r == nc else Wt[s]
            mean = sigma * (Ws.T @ c) if r else np.zeros(self.n)
            if r:
                Z = blas.dtrmm(1.0, Linv, Ws, lower=1, overwrite_b=1)
                q = np.einsum("ij,ij->j", Z, Z)
            else:
                q = np.zeros(self.n)
        q = np.clip(q, 0.0, 1.0)
        var = sigma**2 * (1.0 - q)
        gamma = np.where(sigma > 0, q, 0.0)
        # Kept rays: exact identities (no cancellation); left-out rays: directly.
        resid2 = float(sigma0**4 * (c @ c))
        trace_asa = float(sigma0**2 * (r - sigma0**2 * tr_cinv))
        if d.size or reps.size:
            # K_{D,s} and K_DD for the core rays below the floor and for the repeats.
            if reps.size:
                where = np.full(m, -1, dtype=np.int64)
                where[core] = np.arange(nc)
                src = where[self._origin[reps]]
                ratio = self._ratio[reps]
            else:
                src, ratio = np.zeros(0, dtype=np.int64), np.zeros(0)
            rows = np.concatenate([d, src])
            scale = np.concatenate([np.ones(d.size), ratio])
            Kds = K[np.ix_(rows, s)] * scale[:, None]
            kdd = kdiag[rows] * scale**2
            rd = y[np.concatenate([core[d], reps])] - Kds @ c
            schur = kdd
            if r:
                G = sla.solve_triangular(L, Kds.T, lower=True, check_finite=False)
                schur = schur - np.einsum("ij,ij->j", G, G)
            resid2 += float(rd @ rd)
            trace_asa += float(np.sum(np.maximum(schur, 0.0)))
        r2_dead = float(y[dead] @ y[dead])
        resid2 += r2_dead
        noise_dof = float(sigma0**2 * tr_cinv + d.size + reps.size + dead.size)
        logev = -0.5 * (float(v @ v) + logdet + r * _LOG_2PI)
        if sigma0 > 0 and dead.size:  # a dead ray's C row is σ₀² e_i: its own Gaussian term
            logev -= 0.5 * (r2_dead / sigma0**2 + dead.size * (math.log(sigma0**2) + _LOG_2PI))
        quad = float(c @ (K[np.ix_(s, s)] @ c)) if r else 0.0
        return Posterior(mean, var, gamma, trace_asa, resid2, noise_dof, logev, quad, r,
                         "measurement")

    def _max_prior_diag(self, sigma: np.ndarray) -> float:
        """An estimate of max_i K_ii without forming K: max_i Σ_k (a_ik σ_k)².

        It is a lower bound for rays (a ≥ 0, S ≥ 0), so the floor built on it only
        errs towards keeping repeats, which the pivoted factorisation then handles.
        """
        return float(np.max(self._A2 @ sigma**2)) if self.m else 0.0

    def _row_support(self, sigma: np.ndarray) -> np.ndarray:
        """Rays with at least one active cell (σ_k > 0)."""
        return (self.A @ (sigma > 0).astype(float)) > 0

    @staticmethod
    def _cho_inverse(L: np.ndarray) -> np.ndarray:
        """C_ss⁻¹ from its (floored) Cholesky factor, as a full symmetric array."""
        inv, info = lapack.dpotri(L, lower=1)
        if info != 0:  # pragma: no cover - L has a positive diagonal by construction
            msg = f"dpotri failed with info={info}"
            raise RuntimeError(msg)
        # dpotri fills the lower triangle; L's strict upper triangle is zero.
        full = inv + inv.T
        full[np.diag_indices_from(full)] *= 0.5
        return full

    # ------------------------------------------------------------------ cell space
    def _correlation_factor(self, active: np.ndarray) -> np.ndarray:
        """L_F with S_PP = L_F L_Fᵀ (cached for the last active set)."""
        key = "factor"
        cached = self._cell_cache.get(key)
        if cached is not None and np.array_equal(cached[0], active):
            return cached[1]
        sub = self.S.restrict(self.S.cells[active])
        # The same S as the measurement-space form: truncated if the parent is.
        S_pp = sub.tosparse().toarray() if sub.method == "sparse" else sub.dense()
        try:
            LF = np.linalg.cholesky(S_pp)
        except np.linalg.LinAlgError:
            lam, V = sla.eigh(S_pp)
            lam = np.maximum(lam, PIVOT_FLOOR * float(lam.max()))
            LF = V * np.sqrt(lam)
        self._cell_cache[key] = (active.copy(), LF)
        return LF

    def _cell_space(self, sigma: np.ndarray, active: np.ndarray, sigma0: float) -> Posterior:
        A, y, m = self.A, self.y, self.m
        sP = sigma[active]
        AP = sp.csr_array(A[:, active])
        LF = self._correlation_factor(active)
        G = (AP.T @ AP).toarray()  # A_Pᵀ A_P
        B = LF * sP[:, None]  # D L_F
        M = B.T @ G @ B  # Hᵀ H with H = A_P D L_F
        M = 0.5 * (M + M.T)
        lam, V = sla.eigh(M)
        lam_max = float(lam[-1]) if lam.size else 0.0
        keep = lam > PIVOT_FLOOR * lam_max if lam_max > 0 else np.zeros(lam.size, bool)
        lam_k = np.where(keep, lam, 0.0)
        hty = B.T @ (AP.T @ y)  # Hᵀ y
        proj = V.T @ hty
        if sigma0 > 0:
            f = 1.0 / (lam_k + sigma0**2)
            g = sigma0**2 * f  # eigenvalues of σ₀²(M + σ₀²I)⁻¹
        else:
            f = np.where(keep, 1.0 / np.where(keep, lam, 1.0), 0.0)
            g = np.where(keep, 0.0, 1.0)
        w = V @ (f * proj)
        BV = B @ V
        mean = np.zeros(self.n)
        var = np.zeros(self.n)
        mean[active] = B @ w
        var[active] = np.einsum("ij,j,ij->i", BV, g, BV)
        s2 = sP**2
        gamma = np.zeros(self.n)
        gamma[active] = np.clip(1.0 - var[active] / s2, 0.0, 1.0)
        resid = y - AP @ mean[active]
        resid2 = float(resid @ resid)
        explained = np.where(keep, lam_k / (lam_k + sigma0**2) if sigma0 > 0 else 1.0, 0.0)
        trace_asa = float(np.sum(lam_k * g))
        noise_dof = float(m - np.sum(explained))
        rank = int(keep.sum())
        if sigma0 > 0:
            logdet = (m - lam.size) * math.log(sigma0**2) + float(np.sum(np.log(lam_k + sigma0**2)))
            yciy = (float(y @ y) - float(hty @ w)) / sigma0**2
            logev = -0.5 * (yciy + logdet + m * _LOG_2PI)
        else:
            logdet = float(np.sum(np.log(lam[keep])))
            yciy = float(np.sum(proj[keep] ** 2 / lam[keep] ** 2))
            logev = -0.5 * (yciy + logdet + rank * _LOG_2PI)
        quad = float(w @ w)
        return Posterior(mean, var, gamma, trace_asa, resid2, noise_dof, logev, quad, rank,
                         "cell")
