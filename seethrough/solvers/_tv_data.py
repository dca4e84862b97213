"""Data-term geometry of the fast TV solver: projections tied to the ray matrix.

Private helpers of :mod:`seethrough.solvers.tv`.  ``A`` here is the ray
matrix restricted to the unknown cells and scaled so that its rows have unit
mean norm (the solver undoes the scaling).

``AffineProjector``  Euclidean projection onto ``{v : A v = b}`` (Eq. 17), with
                     rank detection: duplicate / dependent / empty rows are
                     dropped when consistent and reported when not.
``GraphProjector``   projection onto the graph ``{(v, t) : t = A v}``, used for
                     the ``"ball"`` and ``"penalty"`` data terms.
``GramSolver``       the solves with the m × m Gram matrices of all three: the
                     Cholesky factor first, its explicit inverse once a run has
                     made enough solves to pay for it.
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Callable

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.linalg import blas

from seethrough.solvers import _lapack_pair as pair
from seethrough.solvers._threads import shared_choice
from seethrough.solvers._tv_kernels import ray_gram

DIRECT_MAX_ROWS: int | None = None
"""A fixed cap on the rays for which the m × m Gram matrices are factorised.

``None`` (the default): as many as fit in ``DIRECT_MEMORY_FRACTION`` of the
memory available when the solver starts (:func:`direct_max_rows`).  Above the
cap the data steps use conjugate gradients, which converge slowly on rays
(measured at 256², m = 9,830 coordinated: relative residual 1e-3 after 2,000
iterations; at 128² Jacobi and per-angle block-Jacobi preconditioning left
1e-3-1e-4 after 300), so the factor is worth its memory and its m³/3 flops
whenever it fits (measured: 3.4-3.8 s at m = 9,830 on 2 cores)."""

DIRECT_MEMORY_FRACTION = 0.6
"""Share of the available memory that the m × m arrays of one solve may take."""

_FALLBACK_MAX_ROWS = 15000  # 1.8 GB per array, where the available memory cannot be read


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (Linux ``MemAvailable``), or ``None``."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return None


def direct_max_rows(arrays: int = 1) -> int:
    """The most rays for which ``arrays`` dense m × m float64 matrices are built.

    ``DIRECT_MAX_ROWS`` when it is set; otherwise the largest m with
    ``arrays · 8 m²`` at most ``DIRECT_MEMORY_FRACTION`` of
    :func:`available_memory` (15,000 where that cannot be read).  The equality
    constraint holds one such matrix, ``"ball"`` / ``"penalty"`` two.
    """
    if DIRECT_MAX_ROWS is not None:
        return int(DIRECT_MAX_ROWS)
    free = available_memory()
    if free is None:
        return _FALLBACK_MAX_ROWS
    return int(math.sqrt(DIRECT_MEMORY_FRACTION * free / (8.0 * arrays)))


def gram_matrices(constraint: str) -> int:
    """How many m × m Gram matrices a constraint holds: the equality projection's
    factor, or the graph projection's and the ridge fit's for ``"ball"`` / ``"penalty"``."""
    return 1 if constraint == "equality" else 2


class UnreliableFactor(Exception):
    """The Cholesky factor of ``A Aᵀ`` does not reproduce the data: near-dependent rays."""

    def __init__(self, residual: float, n_dropped: int) -> None:
        super().__init__(f"its least-norm fit misses the data by {residual:.2g} (relative; "
                         f"{n_dropped} rays detected as dependent)")
        self.residual = residual
        self.n_dropped = n_dropped


class InconsistentData(Exception):
    """The equality system ``A f = b`` has no solution."""

    def __init__(self, rows: np.ndarray, worst: float) -> None:
        super().__init__(f"{rows.size} inconsistent rows, largest mismatch {worst:.3g}")
        self.rows = rows
        self.worst = worst


def _gram(A: sp.csr_array) -> np.ndarray:
    """Lower triangle of A Aᵀ (what the Cholesky routines read)."""
    return ray_gram(A)


def _cholesky_in_place(K: np.ndarray) -> np.ndarray:
    """U with UᵀU = the SPD matrix whose lower triangle is ``K`` (C order), in K's memory.

    Kᵀ is Fortran-ordered with the matrix in its upper triangle, so it is
    factored in place: no m × m copy (the factor is the only one kept).  The
    factorisation is the two-thread block Cholesky of ``_lapack_pair``.
    """
    U = K.T
    info = pair.cholesky_upper(U)
    if info != 0:
        msg = f"Cholesky factorisation failed (leading minor {info} not positive definite)"
        raise np.linalg.LinAlgError(msg)
    return U


def _cho_solve_upper(U: np.ndarray, r: np.ndarray, *, overwrite: bool = False) -> np.ndarray:
    """(UᵀU)⁻¹ r by two triangular solves (level-2 BLAS, called directly: measured at
    m = 613, 0.031 ms each against 0.043 through solve_triangular and 0.19 for potrs).

    ``r`` is copied unless ``overwrite`` (a float array the caller no longer needs)."""
    h = r if overwrite else np.array(r, dtype=float)
    if h.size == 0:  # no rows (every ray empty): BLAS rejects empty vectors
        return h
    h = blas.dtrsv(U, h, lower=0, trans=1, overwrite_x=1)
    return blas.dtrsv(U, h, lower=0, overwrite_x=1)


def _normal(A: sp.csr_array, AT: sp.csr_array, h: np.ndarray, *, shift: float = 0.0) -> np.ndarray:
    """(A Aᵀ + shift·I) h from the sparse rays (the exact product for refinement)."""
    out = A @ (AT @ h)
    return out + shift * h if shift else out


SWITCH_SOLVES = 100
"""Gram solves after which :class:`GramSolver` turns its factor into the explicit inverse
(at least; m / 80 for m above 8,000 rows)."""

_REFINED = 1e-14
"""Iterative refinement stops once the residual is this small relative to the right-hand side."""


class GramSolver:
    """Solves with an SPD m × m matrix M from its upper Cholesky factor U (in place).

    The first solves use the factor (two triangular solves).  A run that keeps
    solving pays the explicit inverse once: U is turned in place into M⁻¹
    (triangular inverse, then X Xᵀ, the two-thread kernels of ``_lapack_pair``)
    and every later solve is one symmetric matrix-vector product
    (``_lapack_pair.symv_upper``), which reads the triangle once instead of
    twice, on both cores.  Measured on 2 cores: m = 614, 0.055 → 0.018 ms per
    solve; m = 2,458, 1.8 → 0.53 ms; m = 9,830, 55 → 17 ms.  The switch comes
    after ``max(SWITCH_SOLVES, m / 80)`` solves (100 up to m = 8,000), about when
    the solves saved would have paid for the inverse (measured side by side, with
    the thread choice: 0.9-1.3 ms at m = 346, 3.7-4.3 ms at 614, 96-106 ms at
    2,458, 5.2 s at 9,830; break-even after 110-134, 80-186, 76-98 and 124
    solves; below about 200 rows the product is no faster than the factor and
    the switch hardly matters), so a run never pays more than about twice the
    better of the two choices; it depends only on the count, so runs are
    reproducible.  The product runs on both cores or on one,
    whichever has been faster lately in the process (``_threads.shared_choice``:
    with another job on the second core the two-task product waits for it,
    7.7 ms instead of 0.05 at m = 614); both give the same bits.

    A product with an explicit inverse is accurate to κ(M)·eps in its residual
    (substitution: eps), so ``solve(refine=True)`` adds steps of iterative
    refinement with the exact product ``matvec`` (sparse, O(nnz)) until the
    residual stops falling; callers that return a point ask for it.  With
    ``switch=False`` the factor is kept (a matrix whose κ·eps is not small, such
    as the ridge fit's, whose multipliers feed the certificate unrefined).
    """

    def __init__(self, U: np.ndarray, matvec: Callable[[np.ndarray], np.ndarray],
                 slots: np.ndarray | None = None, *, switch: bool = True) -> None:
        self.M = U
        self.matvec = matvec
        self.slots = slots
        self.explicit = False
        self.calls = 0
        self.switch_at = max(SWITCH_SOLVES, U.shape[0] // 80) if switch else math.inf
        # The two-task product stalls when the second core is busy (see _threads); the
        # choice is learnt across the solves of a process, not again in each.
        self.threads = shared_choice("gram product", U.shape[0])

    def _apply(self, r: np.ndarray) -> np.ndarray:
        M, slots = self.M, self.slots
        if r.size == 0:
            return np.array(r, dtype=float)
        if slots is None:
            h = np.array(r, dtype=float)
        else:
            # M has unit rows and columns at the dropped rows (see AffineProjector).
            h = np.zeros(M.shape[0])
            h[slots] = r
        if self.explicit:
            h = self.threads(pair.symv_upper, M, h)
        else:
            h = _cho_solve_upper(M, h, overwrite=True)
        return h if slots is None else h[slots]

    def expect(self, n_solves: int) -> None:
        """Announce ``n_solves`` solves to come: the explicit inverse is made now when
        the count would pass the switch before they are done.

        The solves between now and the switch then run at the product's speed
        (measured at 128² coordinated rays, isotropic: the face dual's 80 FISTA
        steps made the switch at their 40th solve; switching first took the whole
        solve from 0.80-0.87 s to 0.62-0.72 s).  Still a function of the counts only.
        """
        if not self.explicit and self.calls + n_solves > self.switch_at:
            self._switch()

    def _switch(self) -> None:
        pair.inverse_upper(self.M)
        pair.lauum_upper(self.M)
        self.explicit = True

    def solve(self, r: np.ndarray, *, refine: bool = False) -> np.ndarray:
        """M⁻¹ r (on the kept rows when some were dropped)."""
        self.calls += 1
        if not self.explicit and self.calls > self.switch_at:
            self._switch()
        h = self._apply(r)
        if refine and self.explicit and r.size:
            e = r - self.matvec(h)
            err = float(np.linalg.norm(e))
            done = _REFINED * float(np.linalg.norm(r))
            for _ in range(3):
                if err <= done:
                    break
                h_new = h + self._apply(e)
                e_new = r - self.matvec(h_new)
                err_new = float(np.linalg.norm(e_new))
                if err_new >= err:
                    break
                h, e, err = h_new, e_new, err_new
        return h


def _factorise(A1: sp.csr_array, b1: np.ndarray, nonempty: np.ndarray, rank_rtol: float,
               consistency_rtol: float, scale_b: float, *, pivoted: bool
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Cholesky factor of ``A1 A1ᵀ`` with the dependent rows found and checked.

    Returns ``(keep, U, slots)``: the kept rows (indices into ``A1``, in the
    order of ``U``), the upper factor (Fortran order, in the memory of the Gram
    matrix) and the slots of the kept rows in ``U`` (``None``: all of them).
    Raises :class:`InconsistentData` when a dependent row's ``b`` disagrees
    with the value its combination of kept rows predicts.

    Without pivoting, rows whose pivot is ≤ tol (numerically dependent on the
    rows before them) are dropped as the factorisation goes and become unit
    rows and columns of U (``pair.cholesky_dropping``), so that solves with
    vectors that are 0 there give the kept rows' solves.  With ``pivoted``,
    LAPACK's ``dpstrf`` (diagonal pivoting: Higham, "Accuracy and Stability
    of Numerical Algorithms", §10.3) takes the largest remaining pivot at each
    step and stops when it is ≤ tol; the kept block is then moved to the front
    of the array's memory.
    """
    K = _gram(A1)
    m1 = K.shape[0]
    tol = rank_rtol * float(np.max(np.diag(K), initial=1.0))
    # K (C order) holds A Aᵀ in its lower triangle: its transpose is Fortran-ordered
    # with the upper triangle, so it is factored in place (no m × m copy; the factor
    # is the only m × m array kept).
    U = K.T
    del K
    if m1 == 0:
        return np.zeros(0, dtype=np.int64), U, None
    coef = None
    if not pivoted:
        dep = pair.cholesky_dropping(U, tol)
        keep = np.setdiff1d(np.arange(m1), dep)
        if dep.size:
            # Coefficients of the dependent rows on the kept ones: K_kk⁻¹ K_kd, with
            # K_kd = A_keep A_depᵀ recomputed from the rays (the factor overwrote K).
            k1d = np.zeros((m1, dep.size))
            k1d[keep] = (A1[keep] @ A1[dep].T).toarray()
            coef = sla.lapack.dpotrs(U, k1d, lower=0)[0][keep]
        slots = keep if dep.size else None
    else:
        c, piv, rank, info = sla.lapack.dpstrf(U, tol=tol, lower=0, overwrite_a=1)
        if info < 0 or not np.shares_memory(c, U):
            msg = f"dpstrf failed (info {info})"
            raise np.linalg.LinAlgError(msg)
        order = piv[:m1].astype(np.int64) - 1
        keep, dep = order[:rank], order[rank:]
        # The kept block U11 to the front of the memory, column by column, so that LAPACK
        # takes it without a copy (a strided r × r view would be copied: 12 GB at 512²).
        # The r² entries written never reach column `rank`, which starts at r·m: U12
        # stays where it is.
        flat = U.reshape(-1, order="F")
        for j in range(1, rank):
            flat[j * rank:(j + 1) * rank] = flat[j * m1:j * m1 + rank].copy()
        U11 = flat[:rank * rank].reshape((rank, rank), order="F")
        if dep.size:
            # Pᵀ K P = [U11 U12]ᵀ[U11 U12] on the kept rows: K_kk⁻¹ K_kd = U11⁻¹ U12.
            u12 = np.asfortranarray(U[:rank, rank:])
            coef = sla.solve_triangular(U11, u12, lower=False, overwrite_b=True,
                                        check_finite=False)
        U = U11
        slots = None
    if dep.size:
        pred = coef.T @ b1[keep]
        tol_b = consistency_rtol * scale_b * (1.0 + np.abs(coef).sum(axis=0))
        mism = np.abs(pred - b1[dep])
        if np.any(mism > tol_b):
            raise InconsistentData(nonempty[dep[mism > tol_b]], float(mism.max()))
    return keep, U, slots


class AffineProjector:
    """Projection onto ``{v : A v = b}`` and the least-squares multiplier.

    Parameters
    ----------
    A : csr_array (m, n_u)
    b : ndarray (m,)
    rank_rtol : float
        Pivots of the Gram matrix below ``rank_rtol * max(diag)`` are treated
        as zero (a row dependent on the rows kept).
    consistency_rtol : float
        A dependent row is consistent when its ``b`` matches the value
        predicted from the kept rows to this relative accuracy (of ``max|b|``
        and the row's own scale).
    check_rtol : float
        The factor is accepted when the least-norm fit ``Aᵀ(AAᵀ)⁻¹b`` meets
        ``b`` to this relative accuracy (a sound factor: about 1e-15);
        otherwise :class:`UnreliableFactor` is raised.

    Attributes
    ----------
    accepted_residual : float
        ‖A x − b‖ over all rows at the least-norm fit of the kept rows: what the
        rows dropped as consistent still miss (0 when none was dropped).
    """

    def __init__(
        self,
        A: sp.csr_array,
        b: np.ndarray,
        *,
        rank_rtol: float = 1e-10,
        consistency_rtol: float = 1e-7,
        check_rtol: float = 1e-6,
    ) -> None:
        m = A.shape[0]
        self.m_all = m
        row_norm2 = np.asarray(A.multiply(A).sum(axis=1)).ravel()
        scale_b = max(float(np.abs(b).max(initial=0.0)), 1e-300)
        nonempty = np.flatnonzero(row_norm2 > 0)
        empty = np.flatnonzero(row_norm2 == 0)
        bad = empty[np.abs(b[empty]) > consistency_rtol * scale_b]
        if bad.size:
            raise InconsistentData(bad, float(np.abs(b[bad]).max()))
        A1 = sp.csr_array(A[nonempty])
        b1 = b[nonempty]
        self.direct = A1.shape[0] <= direct_max_rows(gram_matrices("equality"))
        self.pivoted = False
        if not self.direct:
            self.rows = nonempty
            self.A = A1
            self.b = b1
            self.gram = None
            self._c = np.zeros(self.A.shape[0])
            self.AT = sp.csr_array(self.A.T)
        else:
            checks = (rank_rtol, consistency_rtol, scale_b)
            keep, factor, slots = _factorise(A1, b1, nonempty, *checks, pivoted=False)
            self._adopt(A1, b1, nonempty, keep, factor, slots)
            res = self._fit_residual()
            if not res <= check_rtol:  # also NaN
                # Rank detection without pivoting failed (see _fit_residual): again with
                # diagonal pivoting, which takes the nearly dependent rows last.
                self.gram = factor = None
                keep, factor, slots = _factorise(A1, b1, nonempty, *checks, pivoted=True)
                self._adopt(A1, b1, nonempty, keep, factor, slots)
                self.pivoted = True
                res = self._fit_residual()
                if not res <= check_rtol:
                    raise UnreliableFactor(res, m - self.rows.size)
        self.n_dropped = m - self.rows.size
        # ‖A x − b‖ over all rows at the least-norm fit x of the kept ones: the mismatch
        # of the dropped rows accepted as consistent (up to consistency_rtol), which every
        # point of the kept rows' affine set carries.
        self.accepted_residual = 0.0
        if self.n_dropped and self.gram is not None and self.b.size:
            x_ls = self.AT @ self.gram._apply(self.b)  # not counted (runs stay unchanged)
            self.accepted_residual = float(np.linalg.norm(A @ x_ls - b))

    def _adopt(self, A1, b1, nonempty, keep, factor, slots) -> None:
        self.rows = nonempty[keep]
        self.A = sp.csr_array(A1[keep])
        self.b = b1[keep]
        self.AT = sp.csr_array(self.A.T)
        # The product is bound to the arrays, not to self: no reference cycle, so the
        # m × m array is freed as soon as the projector is (not at the next garbage
        # collection: a fresh one costs page faults, 24 → 103 ms for the next Gram
        # matrix at m = 2,458).
        self.gram = GramSolver(factor, functools.partial(_normal, self.A, self.AT), slots)

    def _fit_residual(self) -> float:
        """‖A Aᵀ(AAᵀ)⁻¹b − b‖ / ‖b‖ of the factor: rounding level when it is sound.

        Rank detection without pivoting can fail: once a nearly dependent row is
        kept (a pivot just above the drop tolerance), its rounding errors, divided by
        that small pivot, reach the later pivots, and exactly dependent rows can then
        come out above the tolerance and be kept.  The factor is then garbage (seen at
        512² with coordinated rays: 1,797 rays dropped, least-norm residual 1.3
        relative to ‖b‖).  One solve, not counted by :class:`GramSolver` (so that
        runs are unchanged), tells.
        """
        if self.b.size == 0:
            return 0.0
        h = self.gram._apply(self.b)
        fit = self.A @ (self.AT @ h)
        return float(np.linalg.norm(fit - self.b)) / max(float(np.linalg.norm(self.b)), 1e-300)

    def solve_gram(self, r: np.ndarray, *, x0: np.ndarray | None = None,
                   rtol: float = 1e-10, refine: bool = False) -> np.ndarray:
        """``(A Aᵀ)⁻¹ r``: Cholesky (see :class:`GramSolver`), or CG warm-started at ``x0``."""
        if self.gram is not None:
            return self.gram.solve(r, refine=refine)
        op = spla.LinearOperator(
            (self.A.shape[0],) * 2, matvec=lambda c: self.A @ (self.AT @ c), dtype=float
        )
        x, _ = spla.cg(op, r, x0=x0, rtol=rtol, maxiter=500)
        return x

    def project(self, q: np.ndarray, *, exact: bool = False) -> np.ndarray:
        """The point of ``{A v = b}`` nearest to ``q``.

        ``exact``: the data residual at rounding level (a point that is returned or
        checked for feasibility); without, it is within about κ(AAᵀ)·eps once the
        solves use the explicit inverse (ADMM's inner steps).
        """
        r = self.A @ q - self.b
        if self.gram is None:
            self._c = self.solve_gram(r, x0=self._c, rtol=1e-8)
            return q - self.AT @ self._c
        return q - self.AT @ self.solve_gram(r, refine=exact)

    def multiplier(self, g: np.ndarray) -> np.ndarray:
        """``argmin_y ‖Aᵀy − g‖`` (the data multiplier that best explains ``g``)."""
        return self.solve_gram(self.A @ g)

    def expect_solves(self, n_solves: int) -> None:
        """``n_solves`` Gram solves are coming (see :meth:`GramSolver.expect`)."""
        if self.gram is not None:
            self.gram.expect(n_solves)

    def expand(self, y: np.ndarray) -> np.ndarray:
        """A multiplier on the kept rows as one on all rows (0 on dropped rows)."""
        out = np.zeros(self.m_all)
        out[self.rows] = y
        return out


class GraphProjector:
    """Projection onto ``{(v, t) : t = A v}`` in the plain Euclidean norm.

    ``v = q + Aᵀ (I + A Aᵀ)⁻¹ (r − A q)``, ``t = A v``.  ``I + A Aᵀ`` is
    positive definite whatever the rays, so duplicate or empty rows need no
    special care here.
    """

    def __init__(self, A: sp.csr_array, *, direct: bool | None = None) -> None:
        self.A = A
        self.AT = sp.csr_array(A.T)
        m = A.shape[0]
        # The ball / penalty path holds this class's matrix and RidgeFit's.
        self.direct = (m <= direct_max_rows(gram_matrices("ball")) if direct is None
                       else bool(direct))
        if self.direct:
            K = _gram(A)
            K[np.diag_indices(m)] += 1.0
            self.gram = GramSolver(_cholesky_in_place(K),
                                   functools.partial(_normal, A, self.AT, shift=1.0))
        else:
            self._c = np.zeros(m)

    def project(self, q: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rhs = r - self.A @ q
        if self.direct:
            c = self.gram.solve(rhs)
            # (I + AAᵀ)c = r − Aq gives A v = Aq + AAᵀc = r − c: no product with A.  With
            # the explicit inverse c is accurate to κ(I + AAᵀ)·eps only, and t then misses
            # A v by as much; the points returned are checked against the exact product.
            return q + self.AT @ c, r - c
        else:
            m = self.A.shape[0]
            op = spla.LinearOperator((m, m), matvec=lambda c: c + self.A @ (self.AT @ c),
                                     dtype=float)
            c, _ = spla.cg(op, rhs, x0=self._c, rtol=1e-8, maxiter=200)
            self._c = c
        v = q + self.AT @ c
        return v, self.A @ v


class RidgeFit:
    """``argmin_y ‖Aᵀy − g‖² + ε‖y‖²`` with a tiny ε: the multiplier fit for ball / penalty.

    ``A Aᵀ`` may be singular (duplicate or empty rows); the ridge ε = 1e-10 ×
    mean(diag) keeps the Cholesky factor defined and changes the fit only at
    rounding level on the rows that matter.
    """

    def __init__(self, A: sp.csr_array, *, direct: bool | None = None) -> None:
        self.A = A
        self.AT = sp.csr_array(A.T)
        m = A.shape[0]
        # The ball / penalty path holds this class's matrix and RidgeFit's.
        self.direct = (m <= direct_max_rows(gram_matrices("ball")) if direct is None
                       else bool(direct))
        if self.direct:
            K = _gram(A)
            ridge = 1e-10 * max(float(np.mean(np.diag(K))), 1e-300)
            K[np.diag_indices(m)] += ridge
            # κ up to ~1e10 / ridge: an explicit inverse would leave multipliers with
            # relative errors near the certificate's tolerance (measured: the isotropic
            # ball / penalty reference problems then stopped at max_iter, not certified).
            self.gram = GramSolver(_cholesky_in_place(K),
                                   functools.partial(_normal, A, self.AT, shift=ridge),
                                   switch=False)
        else:
            self._c = np.zeros(m)

    def solve_gram(self, r: np.ndarray, *, refine: bool = False) -> np.ndarray:
        if self.direct:
            return self.gram.solve(r, refine=refine)
        m = self.A.shape[0]
        op = spla.LinearOperator((m, m), matvec=lambda c: self.A @ (self.AT @ c), dtype=float)
        self._c, _ = spla.cg(op, r, x0=self._c, rtol=1e-10, maxiter=500)
        return self._c

    def multiplier(self, g: np.ndarray) -> np.ndarray:
        return self.solve_gram(self.A @ g)

    def null_part(self, v: np.ndarray) -> np.ndarray:
        """The component of ``v`` in the null space of ``Aᵀ`` (dependent / empty rows)."""
        return v - self.A @ (self.AT @ self.solve_gram(v, refine=True))

    def least_norm(self, b: np.ndarray) -> np.ndarray:
        """The least-norm least-squares solution ``Aᵀ(AAᵀ)⁻¹ b``."""
        return self.AT @ self.solve_gram(b, refine=True)
