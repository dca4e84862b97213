"""The Gaussian posterior of Eq. 11 at fixed hyper-parameters (private engine of ``bcs``).

Notation: A is Φ restricted to the unknown cells U (m × n_u), σ the prior
standard deviations over U (σ_k = 0: cell pinned to 0), D = diag(σ),
R = D S D, U = A D (the scaled rays), K = A R Aᵀ = U S Uᵀ and
C = σ₀² I + K.  Two algebraically identical forms of Eq. 11 are used, neither
of which needs R⁻¹ (so σ₀ = 0 and σ_k = 0 are allowed):

measurement space (m ≤ p, p = number of cells with σ_k > 0)
    α̂ = R Aᵀ C⁻¹ y,   Σ = R − R Aᵀ C⁻¹ A R   (Woodbury).
    Rays that meet no active cell ("dead": K_ii = 0) are left out of C.  C
    is factored by Cholesky, C = LLᵀ (stored as U = Lᵀ).  If a pivot falls
    below the floor τ = PIVOT_FLOOR · max_i C_ii (C numerically singular:
    σ₀ = 0 with dependent rays, or rays whose cells all have σ_k ≈ 0), C is
    refactored with complete pivoting (LAPACK dpstrf), which stops at the
    first pivot ≤ τ: the rays reached form a set s with C_ss well
    conditioned, the others ("dropped") are numerically combinations of
    them.  Rays with C_ii ≤ τ are dropped before any factorisation (a pivot
    never exceeds its C_ii), and the rays dropped in the previous call are
    left out of the unpivoted attempt and accepted as dropped if their
    conditional variances are still ≤ τ (see ``_factor``).  α̂ and Σ are then the
    posterior given the rays s (for consistent data the same as with the
    pseudo-inverse, α̂ = RAᵀ(ARAᵀ)⁺y).  K is symmetric and only its lower
    triangle is formed.  With S applied by FFT (or dense) W = S Uᵀ is dense
    and diag Σ = σ² ∘ (1 − colsum((L⁻¹ W_s)²)), with L⁻¹ the inverse of the
    floored triangular factor (blocked inversion by halves; for triangular
    matrices a product with the computed inverse is as accurate as
    substitution, Du Croz & Higham 1992, and runs at level-3 speed); with a
    truncated (sparse) S, W is sparse and diag Σ reads C_ss⁻¹ = L⁻ᵀL⁻¹ (XXᵀ
    of the same inverse) only at the pairs of rays that meet in each row of
    W, gathered once per tile of ``_TILE_SIDE`` × ``_TILE_SIDE`` neighbouring
    cells, which share most of their rays; the rows where that form's
    estimated rounding (which an ill-conditioned C makes large) exceeds
    ``QUADRATIC_TOL`` · max Σ_jj are recomputed as the sums of squares of the
    dense path (``_exact_quadratic``).  The Cholesky
    factor, the inverse and XXᵀ run as two-thread block algorithms
    (:mod:`seethrough.solvers._lapack_pair`).  W's sparsity pattern depends
    only on which σ_k are > 0: it is built once and each iteration recomputes
    its values.  Neither R nor an unfloored C is ever inverted.

cell space (p < m)
    with S_PP = L_F L_Fᵀ (Cholesky of the correlation of the active cells, or
    its eigen-factor floored at PIVOT_FLOOR if it is numerically singular),
    H = U L_F and M = Hᵀ H = V Λ Vᵀ (from the SVD H = W diag(s) Vᵀ, λ = s²;
    with σ₀ = 0 or σ₀ ≤ RESOLVED_SIGMA0 · s_max, λ ≤ PIVOT_FLOOR · λ_max count
    as 0): α̂ = D L_F (M + σ₀² I)⁺ Hᵀ y and Σ = σ₀² D L_F (M + σ₀²I)⁺ L_Fᵀ D,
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

from seethrough.correlation import Correlation, kernel_table
from seethrough.solvers import _bcs_kernels as kern
from seethrough.solvers import _lapack_pair as pair

RESOLVED_SIGMA0 = 1e-10
"""In the cell form, σ₀ ≤ this × the largest singular value of H counts as 0 (the SVD
resolves s to about eps·s_max, and the weights s/(s² + σ₀²) of smaller σ₀ are noise)."""

PIVOT_FLOOR = 1e-13
"""Relative floor τ/max C_ii on Cholesky pivots (and on eigenvalues in cell space).

Rounding in C is about m·eps·max C_ii ≈ 1e-13 for m ≈ 600: a pivot below
that carries no information that survives double precision."""

QUADRATIC_TOL = 1e-7
"""Largest estimated rounding error of a term Σ_kk = σ_k²(1 − w_kᵀC⁻¹w_k) of diag Σ read
from the explicit C⁻¹ of the sparse path, relative to max_j Σ_jj; rows above it are
recomputed as sums of squares.  At 128 × 128 (case (a) of ``experiments.bench_bcs``)
this recomputes 71 rows per EM iteration on average, 2.4 s of a 69 s run; 1e-8 would
take 184 rows and 5.3 s."""

QUADRATIC_SAFETY = 4.0
"""Factor on the √r·eps·f_k model of that error, f_k = Σ_j (w_kj √(C⁻¹)_jj)² (rounding
errors of random sign in the r-term entries of C⁻¹ and the terms of the form).
Measured errors stay within 1.4 of the model on 1,505 random problems of 4 × 4 to
8 × 8 cells and within 0.25 at 128 × 128 (r ≈ 2,400)."""

_EXACT_BLOCK = 256
"""Rows of W recomputed per triangular product (a 256 × r work array)."""

_PROBE_ROWS = 16
"""Rows whose Σ_kk is computed exactly to bound max_j Σ_jj from below."""

_TILE_SIDE = 8
"""Side (cells) of the tiles in which diag Σ reads C⁻¹ on the sparse path
(``_bcs_kernels.selected_quadratic``).  Measured per call in the EM loop of
``experiments.bench_bcs`` case (a) (random rays, ζ = 0.2 cells), medians of 45:
at 128² (r = 2,399) 0.036-0.043 s for sides 6-16 against 0.094 s cell by cell; at 64²
(r = 595, C⁻¹ in cache) 2.6-3.1 ms against 3.1 ms."""

_TILE_MAX_UNION = 1024
"""Largest union of rays a tile gathers (G at most 8 MB per thread); a tile with more
takes its cells one at a time (measured at 8 × 8 tiles: 255 rays on average at 128²,
125 at 64²)."""

_EPS = float(np.finfo(float).eps)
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
        self._tiles = (kern.cell_tiles(*np.divmod(S.cells, S.grid.nx), _TILE_SIDE)
                       if self._S_sparse is not None else None)
        self._A_parts = kern.as_csr_parts(self.A)
        self._At_parts = kern.as_csr_parts(self.At)
        self._pattern: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._stencil: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._cell_cache: dict[str, Any] = {}
        self.exact_rows = 0  # rows of W whose q_k was recomputed (``_exact_quadratic``)
        self._repeat, self._origin, self._ratio = _repeated_rays(self.A)
        self._A2 = self.A.multiply(self.A).tocsr()
        self._buffers: dict[str, np.ndarray] = {}
        # Rays the last factorisation dropped (see _factor).
        self._last_dropped = np.zeros(0, dtype=np.int64)
        self._carried = False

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

    def started_from_dropped(self) -> bool:
        """Whether the last factorisation started from the rays the one before dropped
        (then its kept set and pivot order may differ from a new engine's)."""
        return self._carried

    def forget_dropped(self) -> None:
        """Let the next factorisation start afresh, as a new engine's does."""
        self._last_dropped = np.zeros(0, dtype=np.int64)

    def floored_rays(self, post: Posterior, sigma: np.ndarray) -> int:
        """Rays the pivot floor left out of a measurement-space posterior, repeats aside.

        (An exact repeat of a kept ray adds only the noise it averages, which a σ₀²
        below the floor does not resolve; rays that meet no active cell are not counted.)
        """
        if post.form != "measurement" or not self.m:
            return 0
        support = self._row_support(sigma)
        live = int(np.count_nonzero(support))
        return max(live - int(np.count_nonzero(support & self._repeat)) - post.rank, 0)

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

    # ------------------------------------------------------------------ buffers
    def _buffer(self, name: str, size: int, *, zeroed: bool = False) -> np.ndarray:
        """A C-order (size, size) work array kept from one EM iteration to the next.

        A fresh m × m array costs a page fault per 4 KiB on first touch: measured at
        128² (m = 2,458, 48 MB), forming K in a new array took 102 ms against 21 ms in
        a reused one.  With ``zeroed`` the array is new (zeros) whenever the size
        changes and otherwise keeps what the last caller left, for a caller that
        rewrites the same triangle each time; without, the caller writes every entry.
        """
        buf = self._buffers.get(name)
        if zeroed:
            if buf is None or buf.shape != (size, size):
                buf = np.zeros((size, size))
                self._buffers[name] = buf
            return buf
        if buf is None or buf.size < size * size:
            buf = np.empty(size * size)
            self._buffers[name] = buf
        return buf[:size * size].reshape(size, size)

    # ------------------------------------------------------------------ factor C
    def _factor(self, K: np.ndarray, sigma0: float,
                core: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cholesky C_ss = UᵀU of C = σ₀²I + K with the pivot floor: (U, kept rays s, dropped d).

        ``K`` holds K in its lower triangle and zeros above (C order) over the rays
        ``core`` and is not modified; s and d index ``core``.  U is returned in Fortran
        order with zeros below the diagonal.

        The kept set s is numerically maximal: C_ss has every Cholesky pivot above the
        floor τ and each dropped ray has a conditional variance given s,
        C_jj − C_js C_ss⁻¹ C_sj, at or below τ.  Three ways to it, cheapest first:

        * a pivot never exceeds its C_ii (it is C_ii minus squares, and rounding keeps
          that order), so rays with C_ii ≤ τ are dropped before any factorisation;
        * the rays dropped in the previous call (the rays at the floor change slowly
          from one EM iteration to the next) are left out and the others factored
          without pivoting; the result is accepted when all pivots exceed τ and the
          conditional variances of the left-out rays are ≤ τ;
        * otherwise complete pivoting (LAPACK dpstrf), which stops at the first pivot
          ≤ τ: the rays reached are kept.
        """
        m = K.shape[0]
        self._carried = self._last_dropped.size > 0
        diag = K.diagonal() + sigma0**2
        tau = PIVOT_FLOOR * float(np.max(diag))
        if tau <= 0:  # C == 0: no ray sees any active cell
            return np.zeros((0, 0), order="F"), np.zeros(0, dtype=np.int64), np.arange(m)
        above = diag > tau
        out = ~above
        out[np.isin(core, self._last_dropped)] = True
        try_set = np.flatnonzero(~out)
        left = np.flatnonzero(out & above)
        if try_set.size:
            C = self._buffer("factor", try_set.size)
            kern.lower_submatrix(K, try_set, diag[try_set], C)
            # C's transpose is Fortran-ordered with C in its upper triangle: factored in
            # place, its strict lower triangle (C's zeros) stays 0.
            U = C.T
            info = pair.cholesky_upper(U)
            if info == 0 and float(np.min(np.diag(U))) ** 2 > tau:
                ok = True
                if left.size:
                    G = sla.solve_triangular(U, K[np.maximum.outer(left, try_set),
                                                  np.minimum.outer(left, try_set)].T,
                                             lower=False, trans="T", check_finite=False)
                    ok = bool(np.all(diag[left] - np.einsum("ij,ij->j", G, G) <= tau))
                if ok:
                    dropped = np.flatnonzero(out)
                    self._last_dropped = core[dropped]
                    return U, try_set, dropped
        cand = np.flatnonzero(above)
        Kc = K if cand.size == m else K[np.ix_(cand, cand)]
        k = cand.size
        C = np.empty((k, k), order="F")
        kern.symmetric_from_lower(Kc, sigma0**2, C)
        c, piv, rank, info = lapack.dpstrf(C, tol=tau, lower=1, overwrite_a=1)
        if info < 0:  # pragma: no cover - LAPACK argument error
            msg = f"dpstrf failed with info={info}"
            raise RuntimeError(msg)
        order = np.asarray(piv, dtype=np.int64) - 1
        dropped = np.sort(np.concatenate([np.flatnonzero(~above), cand[order[rank:]]]))
        self._last_dropped = core[dropped]
        # dpstrf leaves the strict upper triangle untouched: U = Lᵀ from the lower one.
        return kern.lower_copy(c, rank).T, cand[order[:rank]], dropped

    # ------------------------------------------------------------------ measurement space
    def _scaled(self, sigma: np.ndarray) -> sp.csr_array:
        """U = A D (m × n_u) as CSR, sharing A's sparsity."""
        U = self.A.copy()
        U.data *= sigma[U.indices]
        return U

    def _apply_rows(self, Ut: sp.csr_array) -> np.ndarray:
        """(S Utᵀ)ᵀ, dense (k × n_u), for the scaled rays Ut (k × n_u, sparse).

        For the FFT representation, S is applied from its kernel table instead when that
        costs less (the same exact S): nnz(Ut) · n multiply-adds against about
        k · N log₂ N for the transforms on the N ≈ 4n embedding; measured on 64 × 64
        grids, the direct form runs at about 1.5 times the rate per operation.
        """
        g = self.S.grid
        n_fft = 4 * g.n
        if (self.S.method != "fft"
                or Ut.nnz * g.n > 1.5 * Ut.shape[0] * n_fft * math.log2(n_fft)):
            return self.S.apply_rows(Ut)
        if self._stencil is None:
            kappa = kernel_table(g, self.S.zeta)
            table = np.ascontiguousarray(np.concatenate([kappa[:, :0:-1], kappa], axis=1))
            cy, cx = np.divmod(self.S.cells, g.nx)
            self._stencil = (cy.astype(np.int64), cx.astype(np.int64), table)
        cy, cx, table = self._stencil
        out = np.empty((Ut.shape[0], self.n))
        kern.stencil_rows(*kern.as_csr_parts(Ut), cy, cx, table, g.ny, g.nx,
                          np.ascontiguousarray(self.S.cells, dtype=np.int64), out)
        return out

    def _w_pattern(self, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sparsity pattern (indptr, indices) of W = S D Aᵀ, reused while σ's support allows.

        Built for the active cells P (rows and inner index of S D Aᵀ in P); a pattern built
        for a superset of the current P is still exact (the extra entries are 0).  Rebuilt
        when P leaves the set it was built for, or has shrunk by a quarter since.
        """
        on = sigma > 0
        pat = self._pattern
        if pat is not None:
            built_on, ptr, ind = pat
            count = int(np.count_nonzero(built_on))
            if np.all(built_on[on]) and np.count_nonzero(on) > 0.75 * count:
                return ptr, ind
        s_ptr, s_ind, _ = self._S_parts
        b_ptr, b_ind, _ = self._At_parts
        ptr, ind = kern.product_pattern(s_ptr, s_ind, b_ptr, b_ind, on, on, self.m)
        ind = ind.astype(np.uint32)
        self._pattern = (on.copy(), ptr, ind)
        return ptr, ind

    def _measurement_space(self, sigma: np.ndarray, sigma0: float) -> Posterior:
        y, m = self.y, self.m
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
        # K = A R Aᵀ over the core rays, lower triangle only (zeros above).
        K = self._buffer("gram", nc, zeroed=True)
        if self._S_sparse is not None:
            # W = S D Aᵀ (n_u × m, all rays), sparse with sorted rows, on a fixed pattern.
            w_ptr, w_ind = self._w_pattern(sigma)
            w_val = np.empty(w_ind.size)
            kern.product_values(*self._S_parts, *self._At_parts, sigma, w_ptr, w_ind, m,
                                kern.n_blocks(), w_val)
            colpos = np.full(m, -1, dtype=np.int64)
            colpos[core] = np.arange(nc)
            kern.gram_lower(*self._A_parts, sigma, w_ptr, w_ind, w_val, core, colpos, K)
            Wt = None
        else:
            U = self._scaled(sigma)
            Uc = sp.csr_array(U[core]) if nc < m else U
            Wt = self._apply_rows(Uc)  # (nc, n_u) dense: row i = (S D a_i)ᵀ
            kern.dense_gram_lower(*kern.as_csr_parts(Uc), Wt, K)
        kdiag = np.diag(K).copy()
        if nc:
            Uf, s, d = self._factor(K, sigma0, core)  # s, d index the core rays
        else:
            Uf, s, d = np.zeros((0, 0), order="F"), core, core
        r = s.size
        ys = y[core[s]]
        # The core rays below the floor and the repeats: K_{rows,s} and K_rows,rows.
        if reps.size:
            where = np.full(m, -1, dtype=np.int64)
            where[core] = np.arange(nc)
            src = where[self._origin[reps]]
            ratio = self._ratio[reps]
        else:
            src, ratio = np.zeros(0, dtype=np.int64), np.zeros(0)
        rows = np.concatenate([d, src])
        scale = np.concatenate([np.ones(d.size), ratio])
        Kds = K[np.maximum.outer(rows, s), np.minimum.outer(rows, s)] * scale[:, None]
        schur = kdiag[rows] * scale**2
        fixed = None
        if r:
            # C_ss = UᵀU: v = U⁻ᵀ y_s, c = U⁻¹ v = C_ss⁻¹ y_s.
            v, _ = lapack.dtrtrs(Uf, ys, lower=0, trans=1)
            c, _ = lapack.dtrtrs(Uf, v, lower=0, trans=0)
            logdet = 2.0 * float(np.sum(np.log(np.diag(Uf))))
            # U⁻¹ of the floored factor, in place of U (not needed after this); products
            # with it are as accurate as substitution for triangular matrices and run at
            # level-3 BLAS speed.
            X = Uf
            pair.inverse_upper(X)
            if rows.size:
                # k_jᵀ C_ss⁻¹ k_j = ‖Xᵀk_j‖²: a sum of squares, before X becomes C_ss⁻¹.
                G = np.array(Kds, order="F")  # a copy: Kds is still needed
                pair.times_upper(G, X)
                schur = schur - np.einsum("ij,ij->i", G, G)
            if Wt is None:
                fixed = self._exact_quadratic(X, w_ptr, w_ind, w_val, core[s], sigma)
                cinv = X
                pair.lauum_upper(cinv)  # C_ss⁻¹ = X Xᵀ (upper)
                tr_cinv = float(np.trace(cinv))
            else:
                tr_cinv = kern.lower_sumsq(X.T)
        else:
            v = c = np.zeros(0)
            logdet = tr_cinv = 0.0
        if Wt is None:
            cray = np.zeros(m)
            cray[core[s]] = c
            # C_ss⁻¹'s upper triangle (Fortran order) is the lower triangle of its C-order
            # view.  After pivoting, it is reordered by ray so that the rays of each row of
            # W, which are sorted, meet it in increasing order (row reads).
            cinv_lower = np.zeros((1, 1))
            order = np.arange(r)
            if r:
                cinv_lower = cinv.T
                if np.any(np.diff(s) < 0):
                    order = np.argsort(s)
                    cinv_lower = kern.permuted_lower(cinv_lower, order)
            pos = np.full(m, -1, dtype=np.int64)
            pos[core[s[order]]] = np.arange(r)
            q = np.empty(self.n)
            wc = np.empty(self.n)
            kern.selected_quadratic(*self._tiles, w_ptr, w_ind, w_val, pos, cinv_lower, cray,
                                    _TILE_MAX_UNION, kern.n_blocks(), q, wc)
            if fixed is not None:
                q[fixed[0]] = fixed[1]
            mean = sigma * wc
        else:
            Ws = Wt if r == nc else Wt[s]
            mean = sigma * (Ws.T @ c) if r else np.zeros(self.n)
            if r:
                # Zᵀ = Wsᵀ U⁻¹ (n_u × r, in place of Ws) with Z = L⁻¹ Ws, L = Uᵀ.
                Zt = Ws.T
                pair.times_upper(Zt, X)
                q = np.einsum("ij,ij->j", Zt.T, Zt.T)
            else:
                q = np.zeros(self.n)
        q = np.clip(q, 0.0, 1.0)
        var = sigma**2 * (1.0 - q)
        gamma = np.where(sigma > 0, q, 0.0)
        # Kept rays: exact identities (no cancellation); left-out rays: directly.
        resid2 = float(sigma0**4 * (c @ c))
        trace_asa = float(sigma0**2 * (r - sigma0**2 * tr_cinv))
        if rows.size:
            rd = y[np.concatenate([core[d], reps])] - Kds @ c
            resid2 += float(rd @ rd)
            trace_asa += float(np.sum(np.maximum(schur, 0.0)))
        r2_dead = float(y[dead] @ y[dead])
        resid2 += r2_dead
        noise_dof = float(sigma0**2 * tr_cinv + d.size + reps.size + dead.size)
        logev = -0.5 * (float(v @ v) + logdet + r * _LOG_2PI)
        if sigma0 > 0 and dead.size:  # a dead ray's C row is σ₀² e_i: its own Gaussian term
            logev -= 0.5 * (r2_dead / sigma0**2 + dead.size * (math.log(sigma0**2) + _LOG_2PI))
        quad = 0.0
        if r:
            # c_sᵀ K_ss c_s = c̃ᵀ K c̃ with c̃ = c on s and 0 on the dropped rays; K.T is
            # Fortran-ordered with K in its upper triangle.
            cfull = np.zeros(nc)
            cfull[s] = c
            quad = float(cfull @ blas.dsymv(1.0, K.T, cfull, lower=0))
        return Posterior(mean, var, gamma, trace_asa, resid2, noise_dof, logev, quad, r,
                         "measurement")

    def _exact_quadratic(self, X: np.ndarray, w_ptr: np.ndarray, w_ind: np.ndarray,
                         w_val: np.ndarray, kept: np.ndarray,
                         sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """q_k = ‖Xᵀw_k‖² for the rows of W whose w_kᵀC⁻¹w_k the explicit C⁻¹ would miss.

        ``X`` = U⁻¹ (C_ss = UᵀU, so C_ss⁻¹ = XXᵀ), before it is overwritten by C_ss⁻¹;
        ``kept`` the rays of s in X's order.  Read from the explicit C⁻¹, q_k has a
        rounding error of about √r·eps·f_k, f_k = Σ_j (w_kj d_j)², d_j = √(C⁻¹)_jj
        (each entry of C⁻¹ is an r-term sum of scale d_i d_j), which exceeds q_k ≤ 1
        by far when an ill-conditioned C cancels (σ₀ = 0 or small, σ_k over
        decades); Σ_kk = σ_k²(1 − q_k) then misses by σ_k² times that error.  Where
        ``QUADRATIC_SAFETY`` times this estimate exceeds ``QUADRATIC_TOL`` times a
        lower bound of max_j Σ_jj, q_k is recomputed as the sum of squares that the
        dense path forms, in blocks of rows of W through the two-thread triangular
        product (r² flops per row).  The lower bound: q_j ≤ e_j = (Σ_i |w_ji| d_i)²
        (Cauchy–Schwarz), so Σ_jj ≥ σ_j²(1 − e_j); and Σ_jj itself, computed
        exactly, for the ``_PROBE_ROWS`` rows of largest σ_j²/(1 + e_j).  Returns
        (rows, their q) or None.
        """
        r = X.shape[0]
        pos = np.full(self.m, -1, dtype=np.int64)
        pos[kept] = np.arange(r)
        d = np.sqrt(kern.upper_row_sumsq(X.T, kern.n_blocks()))
        e = np.empty(self.n)
        f = np.empty(self.n)
        kern.quadratic_scale(w_ptr, w_ind, w_val, pos, d, e, f)
        s2 = sigma**2
        err = QUADRATIC_SAFETY * math.sqrt(r) * _EPS * f * s2
        low = float(np.max(s2 * np.clip(1.0 - e, 0.0, 1.0), initial=0.0))
        if not np.any(err > QUADRATIC_TOL * low):
            return None
        probe = np.argsort(-s2 / (1.0 + e), kind="stable")[:_PROBE_ROWS]
        q_probe = self._sums_of_squares(X, w_ptr, w_ind, w_val, pos, probe)
        low = max(low, float(np.max(s2[probe] * (1.0 - np.clip(q_probe, 0.0, 1.0)))))
        flagged = err > QUADRATIC_TOL * low
        flagged[probe] = False
        rows = np.flatnonzero(flagged)
        q = self._sums_of_squares(X, w_ptr, w_ind, w_val, pos, rows)
        self.exact_rows += rows.size + probe.size
        return np.concatenate([probe, rows]), np.concatenate([q_probe, q])

    @staticmethod
    def _sums_of_squares(X: np.ndarray, w_ptr: np.ndarray, w_ind: np.ndarray,
                         w_val: np.ndarray, pos: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """‖Xᵀw_k‖² for the given rows k of W (``pos``: ray → row of X, −1 if not in C)."""
        r = X.shape[0]
        q = np.empty(rows.size)
        if not rows.size:
            return q
        work = np.empty(min(rows.size, _EXACT_BLOCK) * r)
        for lo in range(0, rows.size, _EXACT_BLOCK):
            part = rows[lo:lo + _EXACT_BLOCK]
            Z = work[:part.size * r].reshape((part.size, r), order="F")  # its own leading dim
            kern.scatter_rows(w_ptr, w_ind, w_val, pos, part, Z)
            pair.times_upper(Z, X)  # row f: (Xᵀ w_f)ᵀ
            q[lo:lo + part.size] = np.einsum("ij,ij->i", Z, Z)
        return q

    def _max_prior_diag(self, sigma: np.ndarray) -> float:
        """An estimate of max_i K_ii without forming K: max_i Σ_k (a_ik σ_k)².

        It is a lower bound for rays (a ≥ 0, S ≥ 0), so the floor built on it only
        errs towards keeping repeats, which the pivoted factorisation then handles.
        """
        return float(np.max(self._A2 @ sigma**2)) if self.m else 0.0

    def _row_support(self, sigma: np.ndarray) -> np.ndarray:
        """Rays with at least one active cell (σ_k > 0)."""
        return (self.A @ (sigma > 0).astype(float)) > 0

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
        B = LF * sP[:, None]  # D L_F
        H = np.asarray(AP @ B)  # A_P D L_F, m × p
        # M = HᵀH = V diag(λ) Vᵀ from the SVD of H, not eigh of the product: eigh of HᵀH
        # has an absolute error eps·λ_max on every λ, which loses the small ones when the
        # σ_k span many decades (measured on 8 × 8, one σ_k = 1e6 among ones, σ₀ = 1e-3:
        # data residual 1.67 against 3e-6 for the cvxpy MAP); the SVD's error is
        # eps·s_max on s = √λ.
        if H.size:
            Us, sv, Vt = sla.svd(H, full_matrices=False, lapack_driver="gesdd")
        else:
            Us, sv, Vt = np.zeros((m, 0)), np.zeros(0), np.zeros((0, sP.size))
        order = np.argsort(sv)  # ascending, as eigh gave them
        sv, V, Us = sv[order], Vt[order].T, Us[:, order]
        if V.shape[1] < sP.size:  # p > m (form="cell" forced): add the null space of H
            V = np.hstack([sla.null_space(Vt).reshape(sP.size, -1), V])
            Us = np.hstack([np.zeros((m, V.shape[1] - Us.shape[1])), Us])
            sv = np.concatenate([np.zeros(V.shape[1] - sv.size), sv])
        lam = sv**2
        lam_max = float(lam[-1]) if lam.size else 0.0
        keep = lam > PIVOT_FLOOR * lam_max if lam_max > 0 else np.zeros(lam.size, bool)
        # With σ₀ well above the SVD's resolution (eps·s_max on s) no floor is needed:
        # the small λ enter as computed, and the weights s/(s² + σ₀²) stay below 1/(2σ₀)
        # (measured on 8 × 8, one σ_k = 1e6 among ones, σ₀ = 1e-3: flooring them gave a
        # data residual of 1.67 against 3e-6 for the cvxpy MAP).  A σ₀ at or below
        # RESOLVED_SIGMA0 · s_max is numerically 0: the floor applies and the floored
        # directions count as exactly unobserved (no data weight, prior variance), the
        # σ₀ → 0 limit, as the measurement form's dropped rays do.
        resolved = sigma0 > RESOLVED_SIGMA0 * math.sqrt(lam_max)
        if resolved:
            # Only singular values at the SVD's resolution are dropped: an exact 0 of H
            # comes out as about eps·s_max, and its weight s/(s² + σ₀²) would multiply
            # noise along a null direction (two identical columns, σ₀ = 1e-9: |α̂| 65.5
            # against 2.59).
            keep = sv > 64.0 * np.finfo(float).eps * max(H.shape) * math.sqrt(lam_max)
        lam_k = np.where(keep, lam, 0.0)
        hty = B.T @ (AP.T @ y)  # Hᵀ y
        proj = np.where(keep, sv * (Us.T @ y), 0.0)  # Vᵀ Hᵀ y on the directions kept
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
        explained = lam_k / (lam_k + sigma0**2) if sigma0 > 0 else np.where(keep, 1.0, 0.0)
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
