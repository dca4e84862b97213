"""Cholesky factor, triangular inverse and C⁻¹ of a dense SPD matrix on two threads (private).

The measurement-space posterior of BCS factors and inverts an m × m matrix C
(m = 614 at 64 × 64, 2,458 at 128 × 128) in every EM iteration.  At these
sizes OpenBLAS' own threads barely pay (measured on 2 cores at m = 595:
dpotrf 2.96 → 2.70 ms, dlauum 1.52 → 1.64 ms with two threads), and scipy's
LAPACK wrappers hold the GIL, so Python threads cannot run two calls at once.
Here the classic block algorithms are split into halves by hand and their
blocks (LAPACK / BLAS through scipy's ``cython_lapack`` / ``cython_blas``
entry points, called from numba with the GIL released) run as two tasks of a
``prange`` that write disjoint blocks.  With U upper triangular, C = UᵀU and
X = U⁻¹, for the halves ``[[C₁, C₁₂], [·, C₂]]``:

``cholesky_upper``   U₁ = chol(C₁); U₁₂ = U₁⁻ᵀC₁₂ (column halves in parallel);
                     C₂ − U₁₂ᵀU₁₂ (dsyrk / dgemm, column blocks of equal work in
                     parallel); U₂ = its factor.  U₁ and U₂ recurse.
``inverse_upper``    X₁ = U₁⁻¹ and X₂ = U₂⁻¹ in parallel; then X₁₂ = −X₁U₁₂X₂
                     (dtrmm by row halves, then by column halves).
``lauum_upper``      C⁻¹ = XXᵀ: [[X₁X₁ᵀ + X₁₂X₁₂ᵀ, X₁₂X₂ᵀ], [·, X₂X₂ᵀ]], one
                     thread on each block row (equal work: dlauum + dsyrk
                     against dtrmm + dlauum).
``times_upper``      B X for a tall B, by row halves.

Within a task the serial work also goes by halves down to LAPACK leaves
(a "plan" of block operations, see ``_run``): OpenBLAS' dtrtri and dtrsm run
at about half the rate of its dtrmm / dgemm at these sizes.  The block
steps are those of the standard block algorithms (Cholesky: Golub & Van
Loan, Matrix Computations, §4.2; triangular inverse by halves: Du Croz &
Higham 1992), whose error bounds match the unblocked ones.  The split
depends only on the matrix size, so the result does not depend on the
number of threads (one thread runs the two tasks in turn; checked bitwise in
the tests).  Arrays are Fortran-ordered; only the upper triangle is read or
written.  Each public function runs with OpenBLAS on one thread (two tasks on a
multi-threaded OpenBLAS oversubscribe the cores: measured 2 s instead of 3 ms
for a 613-row factor).  And each runs its tasks on both threads or on one,
whichever has been faster for calls of its kind and size in this process, up
to ``CHOOSE_MAX_ROWS`` rows (``_threads.ThreadChoice``): with another job on
the second core the two-task Cholesky took 3-280 ms instead of 4-8 ms on one
thread at m = 614, and 240-300 ms instead of 120-180 ms at m = 2,458.

Measured at m = 595 on 2 cores, against scipy's LAPACK on one thread (which
the solvers use): Cholesky 2.6 → 1.9 ms, inverse 2.6 → 1.1 ms (dtrtri: 3.7),
XXᵀ 1.3 → 0.9 ms; at m = 2,458: 106 → 59, 109 → 44, 73 → 46 ms.
"""

from __future__ import annotations

import functools
import math

import llvmlite.binding as llvm
import numba
import numpy as np
from numba import types
from numba.extending import get_cython_function_address

from seethrough.solvers._blas import single_threaded
from seethrough.solvers._threads import ThreadChoice, shared_choice

LEAF = 192
"""Matrices of at most this many rows run on one thread (measured: the split gains
nothing below ~200 rows; 96-320 made no measurable difference at 595-2,458)."""


def _entry(module: str, name: str, n_args: int) -> types.ExternalFunction:
    # Registered as a named symbol (not a ctypes pointer) so that the kernels are cacheable.
    symbol = f"seethrough_{name}"
    llvm.add_symbol(symbol, get_cython_function_address(f"scipy.linalg.cython_{module}", name))
    return types.ExternalFunction(symbol, types.void(*([types.voidptr] * n_args)))


_dpotrf = _entry("lapack", "dpotrf", 5)  # uplo, n, a, lda, info
_dtrtri = _entry("lapack", "dtrtri", 6)  # uplo, diag, n, a, lda, info
_dlauum = _entry("lapack", "dlauum", 5)  # uplo, n, a, lda, info
_dtrsm = _entry("blas", "dtrsm", 11)  # side, uplo, transa, diag, m, n, alpha, a, lda, b, ldb
_dtrmm = _entry("blas", "dtrmm", 11)  # same arguments as dtrsm
_dsyrk = _entry("blas", "dsyrk", 10)  # uplo, trans, n, k, alpha, a, lda, beta, c, ldc
_dgemm = _entry("blas", "dgemm", 13)  # ta, tb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc

_U, _L, _N, _T, _R = ord("U"), ord("L"), ord("N"), ord("T"), ord("R")


@numba.njit(cache=True, nogil=True)
def _chars(c):  # pragma: no cover - numba
    out = np.empty(1, dtype=np.uint8)
    out[0] = c
    return out


@numba.njit(cache=True, nogil=True)
def _int(v):  # pragma: no cover - numba
    out = np.empty(1, dtype=np.int32)
    out[0] = v
    return out


@numba.njit(cache=True, nogil=True)
def _real(v):  # pragma: no cover - numba
    out = np.empty(1, dtype=np.float64)
    out[0] = v
    return out


@numba.njit(cache=True, nogil=True)
def _copy_columns(src, dst):  # pragma: no cover - numba
    """dst[:, :] = src for Fortran-ordered blocks, column by column (contiguous reads)."""
    for j in range(src.shape[1]):
        for i in range(src.shape[0]):
            dst[i, j] = src[i, j]


@numba.njit(cache=True, nogil=True)
def _ld(a):  # pragma: no cover - numba
    """The leading dimension of a Fortran-ordered block, as LAPACK wants it.

    A block of one column may carry any column stride (numpy calls a k × 1 array
    Fortran-ordered whatever its strides); its own row count is then a valid one.
    """
    if a.shape[1] <= 1:
        return _int(max(1, a.shape[0]))
    return _int(max(1, a.strides[1] // 8))


@numba.njit(cache=True, nogil=True)
def _square(op, a):  # pragma: no cover - numba
    """dpotrf, dtrtri or dlauum (``op`` = _POTRF / _TRTRI / _LAUUM) on the square block
    ``a`` (upper triangle); LAPACK's info."""
    info = _int(0)
    up, n, lda = _chars(_U), _int(a.shape[0]), _ld(a)
    if op == _POTRF:
        _dpotrf(up.ctypes, n.ctypes, a.ctypes, lda.ctypes, info.ctypes)
    elif op == _TRTRI:
        _dtrtri(up.ctypes, _chars(_N).ctypes, n.ctypes, a.ctypes, lda.ctypes, info.ctypes)
    else:
        _dlauum(up.ctypes, n.ctypes, a.ctypes, lda.ctypes, info.ctypes)
    return info[0]


@numba.njit(cache=True, nogil=True)
def _tri_mult(solve, side, trans, alpha, t, b):  # pragma: no cover - numba
    """b ← alpha · op(t)⁻¹ b (``solve``) or alpha · op(t) b, t upper; side R: b op(t)."""
    if b.shape[0] == 0 or b.shape[1] == 0:
        return
    sd, up, tr, dg = _chars(side), _chars(_U), _chars(trans), _chars(_N)
    m, n, al = _int(b.shape[0]), _int(b.shape[1]), _real(alpha)
    lt, lb = _ld(t), _ld(b)
    if solve:
        _dtrsm(sd.ctypes, up.ctypes, tr.ctypes, dg.ctypes, m.ctypes, n.ctypes, al.ctypes,
               t.ctypes, lt.ctypes, b.ctypes, lb.ctypes)
    else:
        _dtrmm(sd.ctypes, up.ctypes, tr.ctypes, dg.ctypes, m.ctypes, n.ctypes, al.ctypes,
               t.ctypes, lt.ctypes, b.ctypes, lb.ctypes)


@numba.njit(cache=True, nogil=True)
def _syrk(trans, alpha, a, beta, c):  # pragma: no cover - numba
    """upper(c) ← alpha · op(a) op(a)ᵀ + beta · c; trans T: op(a) = aᵀ."""
    k = a.shape[0] if trans == _T else a.shape[1]
    if c.shape[0] == 0:
        return
    _dsyrk(_chars(_U).ctypes, _chars(trans).ctypes, _int(c.shape[0]).ctypes, _int(k).ctypes,
           _real(alpha).ctypes, a.ctypes, _ld(a).ctypes, _real(beta).ctypes, c.ctypes,
           _ld(c).ctypes)


@numba.njit(cache=True, nogil=True)
def _gemm(ta, tb, alpha, a, b, beta, c):  # pragma: no cover - numba
    """c ← alpha · op(a) op(b) + beta · c."""
    k = a.shape[0] if ta == _T else a.shape[1]
    if c.shape[0] == 0 or c.shape[1] == 0:
        return
    _dgemm(_chars(ta).ctypes, _chars(tb).ctypes, _int(c.shape[0]).ctypes,
           _int(c.shape[1]).ctypes, _int(k).ctypes, _real(alpha).ctypes, a.ctypes,
           _ld(a).ctypes, b.ctypes, _ld(b).ctypes, _real(beta).ctypes, c.ctypes, _ld(c).ctypes)


# --------------------------------------------------------------------------- plans
# A serial block algorithm is a "plan": rows (op, p1, ..., p6) executed in order on one
# array by ``_run``.  Plans are built by recursion in Python (numba cannot cache
# recursive functions); the operations, on blocks a[r0:r1, c0:c1] of the array a:
_POTRF = 0  # (i, j): a[i:j, i:j] ← its Cholesky factor U (upper)
_TRTRI = 1  # (i, j): a[i:j, i:j] ← its inverse (upper triangular)
_TRSM = 2  # (i, j, c0, c1): a[i:j, c0:c1] ← a[i:j, i:j]⁻ᵀ a[i:j, c0:c1]
_GEMM = 3  # (k0, k1, r0, r1, c0, c1): a[r0:r1, c0:c1] −= a[k0:k1, r0:r1]ᵀ a[k0:k1, c0:c1]
_SYRK = 4  # (k0, k1, c0, c1): upper a[c0:c1, c0:c1] −= a[k0:k1, c0:c1]ᵀ a[k0:k1, c0:c1]
_TRMM_RIGHT = 5  # (r0, r1, t0, t1): a[r0:r1, t0:t1] ← a[r0:r1, t0:t1] a[t0:t1, t0:t1]
_TRMM_LEFT = 6  # (t0, t1, c0, c1): a[t0:t1, c0:c1] ← −a[t0:t1, t0:t1] a[t0:t1, c0:c1]
_ZERO_ROWS = 7  # (i, j, c0, c1): a[k, c0:c1] ← 0 for the dropped rows k in [i, j)
_LAUUM = 8  # not a plan step: the code of dlauum for _square

_POTRF_LEAF = 128
"""Diagonal blocks of at most this many rows are factored by dpotrf, larger ones by halves."""
_TRTRI_LEAF = 128
"""Triangular blocks of at most this many rows are inverted by dtrtri; larger ones by
halves (two dtrmm per level), which at a few hundred rows runs at about twice dtrtri's
speed in OpenBLAS (measured at 297 rows: 0.45 against 0.83 ms)."""
_TRSM_LEAF = 64
"""Triangular solves with at most this many rows go to dtrsm; larger ones by halves with a
dgemm between them (OpenBLAS' dtrsm runs at about a third of dgemm's rate here: 1.31 ms for
297 × 298 against 0.47 ms for a dtrmm of the same shape)."""


@numba.njit(cache=True, nogil=True)
def _skip_leaf(a, tol, dropped):  # pragma: no cover - numba
    """Unblocked Cholesky of the block ``a`` (upper) that drops rows with a pivot ≤ tol.

    A dropped row k gets U[k, k] = 1 and U[k, >k] = 0, so it takes no part in later
    Schur complements; the rows kept are factored exactly as without it.
    """
    n = a.shape[0]
    for k in range(n):
        d = a[k, k]
        if d <= tol:
            dropped[k] = True
            a[k, k] = 1.0
            for q in range(k + 1, n):
                a[k, q] = 0.0
            continue
        r = math.sqrt(d)
        a[k, k] = r
        for q in range(k + 1, n):
            a[k, q] /= r
        for q in range(k + 1, n):
            f = a[k, q]
            if f != 0.0:
                for p in range(k + 1, q + 1):
                    a[p, q] -= a[k, p] * f


@numba.njit(cache=True, nogil=True)
def _potrf_dropping(a, tol, dropped):  # pragma: no cover - numba
    """dpotrf on ``a``; where a pivot is ≤ tol (or C is not numerically PD) the block is
    restored and factored by ``_skip_leaf`` instead."""
    n = a.shape[0]
    saved = np.empty((n, n))
    _copy_columns(a, saved)
    ok = _square(_POTRF, a) == 0
    if ok:
        for k in range(n):
            if a[k, k] * a[k, k] <= tol:
                ok = False
                break
    if not ok:
        _copy_columns(saved, a)
        _skip_leaf(a, tol, dropped)


@numba.njit(cache=True, nogil=True)
def _run(a, plan, tol, dropped):  # pragma: no cover - numba
    """Execute a plan on ``a``; the first failing dpotrf / dtrtri's info (offset), else 0.

    With ``tol`` > 0 the factorisations drop rows whose pivot is ≤ tol (marked in
    ``dropped``) instead of failing.
    """
    for q in range(plan.shape[0]):
        op, p1, p2, p3, p4, p5, p6 = plan[q]
        if op == _POTRF and tol > 0:
            _potrf_dropping(a[p1:p2, p1:p2], tol, dropped[p1:p2])
        elif op == _POTRF or op == _TRTRI:
            info = _square(op, a[p1:p2, p1:p2])
            if info:
                return p1 + info
        elif op == _TRSM:
            _tri_mult(True, _L, _T, 1.0, a[p1:p2, p1:p2], a[p1:p2, p3:p4])
        elif op == _GEMM:
            _gemm(_T, _N, -1.0, a[p1:p2, p3:p4], a[p1:p2, p5:p6], 1.0, a[p3:p4, p5:p6])
        elif op == _SYRK:
            _syrk(_T, -1.0, a[p1:p2, p3:p4], 1.0, a[p3:p4, p3:p4])
        elif op == _TRMM_RIGHT:
            _tri_mult(False, _R, _N, 1.0, a[p3:p4, p3:p4], a[p1:p2, p3:p4])
        elif op == _TRMM_LEFT:
            _tri_mult(False, _L, _N, -1.0, a[p1:p2, p1:p2], a[p1:p2, p3:p4])
        else:  # _ZERO_ROWS: the dropped rows of a solved block leave the Schur update
            for k in range(p1, p2):
                if dropped[k]:
                    for c in range(p3, p4):
                        a[k, c] = 0.0
    return 0


@numba.njit(cache=True, nogil=True, parallel=True)
def _run_pair(a, plan0, plan1, tol, dropped):  # pragma: no cover - numba
    """Two plans on disjoint blocks of ``a`` at once; their infos."""
    info = np.zeros(2, dtype=np.int64)
    for t in numba.prange(2):
        info[t] = _run(a, plan0 if t == 0 else plan1, tol, dropped)
    return info[0], info[1]


def _rows(*ops: tuple[int, ...]) -> list[tuple[int, ...]]:
    return [tuple(op) + (0,) * (7 - len(op)) for op in ops]


def _solve_plan(i: int, j: int, c0: int, c1: int) -> list[tuple[int, ...]]:
    """U⁻ᵀB for U = a[i:j, i:j], B = a[i:j, c0:c1]: forward substitution by halves."""
    if j - i <= _TRSM_LEAF:
        return _rows((_TRSM, i, j, c0, c1))
    h = (i + j) // 2
    return (_solve_plan(i, h, c0, c1) + _rows((_GEMM, i, h, h, j, c0, c1))
            + _solve_plan(h, j, c0, c1))


def _cholesky_plan(i: int, j: int) -> list[tuple[int, ...]]:
    if j - i <= _POTRF_LEAF:
        return _rows((_POTRF, i, j))
    h = (i + j) // 2
    return (_cholesky_plan(i, h) + _solve_plan(i, h, h, j) + _rows((_ZERO_ROWS, i, h, h, j))
            + _rows((_SYRK, i, h, h, j)) + _cholesky_plan(h, j))


def _inverse_plan(i: int, j: int) -> list[tuple[int, ...]]:
    if j - i <= _TRTRI_LEAF:
        return _rows((_TRTRI, i, j))
    h = (i + j) // 2
    return (_inverse_plan(i, h) + _inverse_plan(h, j)
            + _rows((_TRMM_RIGHT, i, h, h, j), (_TRMM_LEFT, i, h, h, j)))


@functools.lru_cache(maxsize=64)
def _plan(kind: str, *args: int) -> np.ndarray:
    rows = {"solve": _solve_plan, "cholesky": _cholesky_plan, "inverse": _inverse_plan}[kind](*args)
    return np.array(rows, dtype=np.int64).reshape(-1, 7)


def _pair(a: np.ndarray, first: list, second: list, tol: float = 0.0,
          dropped: np.ndarray | None = None) -> tuple[int, int]:
    empty = np.zeros((0, 7), dtype=np.int64)
    p0 = np.array(first, dtype=np.int64).reshape(-1, 7) if first else empty
    p1 = np.array(second, dtype=np.int64).reshape(-1, 7) if second else empty
    return _run_pair(a, p0, p1, tol, _no_drops(a) if dropped is None else dropped)


def _no_drops(a: np.ndarray) -> np.ndarray:
    return np.zeros(a.shape[0], dtype=bool)


def _split_equal_work(k: int) -> int:
    """Column where the upper triangle of a k × k block splits into two halves of equal area."""
    return int(round(k / math.sqrt(2.0)))


FORCE: str | None = None
"""``"all"`` or ``"one"``: every factorisation runs that way (tests, measurements)."""
CHOOSE_MAX_ROWS = 4096
"""Larger matrices always run on both threads: trying one thread would cost seconds (a
9,830-row factor takes 3.5 s on two), while the waits of a busy second core, a few
time slices per parallel step, stay a small part of such a factorisation."""


def _chosen(kind: str, n: int, fn, *args):
    """``fn(*args)`` on both threads or on one, as learnt for calls of this kind and size.

    One chooser per kind and size class (n rows within a factor of 2) for the process:
    a factorisation is timed across the solves that make one (see ``_threads``).
    """
    if FORCE is not None:
        return ThreadChoice(force=FORCE)(fn, *args)
    if n > CHOOSE_MAX_ROWS:
        return fn(*args)
    choice = shared_choice(kind, n, probe_every=32, burst=2)
    return choice(fn, *args)


# --------------------------------------------------------------------------- public


@single_threaded
def cholesky_upper(a: np.ndarray) -> int:
    """In place: the upper triangle of the Fortran array ``a`` (C) becomes U, C = UᵀU.

    Returns LAPACK's info: 0, or k > 0 when the leading minor of order k is not
    positive definite (the factor is then incomplete).  The strict lower
    triangle is not touched.
    """
    if a.shape[0] > LEAF:  # else one task: nothing to choose
        return _chosen("cholesky", a.shape[0], _cholesky, a, 0.0, _no_drops(a))
    return _cholesky(a, 0.0, _no_drops(a))


@single_threaded
def cholesky_dropping(a: np.ndarray, tol: float) -> np.ndarray:
    """Cholesky in place that drops the rows whose pivot is ≤ ``tol``; their indices.

    Rows are taken in order; a row whose Schur-complement diagonal (its squared
    distance to the span of the rows kept before it, for a Gram matrix) is ≤ tol
    is dropped.  The factor U of the rows kept is the Cholesky factor of their
    submatrix; each dropped row and column of ``a`` becomes the unit vector, so
    that with zeros at the dropped positions, solves with the whole U give the
    kept submatrix's solves.  Every kept pivot exceeds tol.
    """
    if not tol > 0:
        msg = f"tol: expected a number > 0, got {tol!r}"
        raise ValueError(msg)
    dropped = _no_drops(a)
    if a.shape[0] > LEAF:
        _chosen("cholesky", a.shape[0], _cholesky, a, float(tol), dropped)
    else:
        _cholesky(a, float(tol), dropped)
    out = np.flatnonzero(dropped)
    for d in out:
        a[:d, d] = 0.0
    return out


def _cholesky(a: np.ndarray, tol: float, dropped: np.ndarray) -> int:
    n = a.shape[0]
    if n == 0:
        return 0
    if n <= LEAF:
        return int(_run(a, _plan("cholesky", 0, n), tol, dropped))
    h = n // 2
    info = _cholesky(a[:h, :h], tol, dropped[:h])
    if info:
        return info
    mid = h + (n - h) // 2  # U₁₂ = U₁⁻ᵀC₁₂ by column halves
    _pair(a, _solve_plan(0, h, h, mid), _solve_plan(0, h, mid, n))
    gone = np.flatnonzero(dropped[:h])
    if gone.size:
        a[gone, h:] = 0.0
    c1 = h + _split_equal_work(n - h)  # C₂ −= U₁₂ᵀU₁₂ in two blocks of equal work
    _pair(a, _rows((_SYRK, 0, h, h, c1)),
          _rows((_SYRK, 0, h, c1, n), (_GEMM, 0, h, h, c1, c1, n)))
    info = _cholesky(a[h:, h:], tol, dropped[h:])
    return h + info if info else 0


@single_threaded
def inverse_upper(a: np.ndarray) -> None:
    """In place: the upper triangle of ``a`` (an upper-triangular factor U) becomes U⁻¹."""
    if a.shape[0] > LEAF:
        _chosen("inverse", a.shape[0], _inverse, a)
    else:
        _inverse(a)


def _inverse(a: np.ndarray) -> None:
    n = a.shape[0]
    if n == 0:
        return
    if n <= LEAF:
        infos = (int(_run(a, _plan("inverse", 0, n), 0.0, _no_drops(a))),)
    else:
        h = n // 2
        infos = _run_pair(a, _plan("inverse", 0, h), _plan("inverse", h, n), 0.0, _no_drops(a))
        r = h // 2  # U₁₂X₂ by row halves, then −X₁(U₁₂X₂) by column halves
        _pair(a, _rows((_TRMM_RIGHT, 0, r, h, n)), _rows((_TRMM_RIGHT, r, h, h, n)))
        mid = h + (n - h) // 2
        _pair(a, _rows((_TRMM_LEFT, 0, h, h, mid)), _rows((_TRMM_LEFT, 0, h, mid, n)))
    if any(infos):  # pragma: no cover - callers pass factors with a positive diagonal
        msg = f"dtrtri failed with info={max(infos)}"
        raise RuntimeError(msg)


@numba.njit(cache=True, nogil=True, parallel=True)
def _lauum_blocks(a, h, work):  # pragma: no cover - numba
    for t in numba.prange(2):
        if t == 0:
            _square(_LAUUM, a[:h, :h])  # X₁X₁ᵀ
            _syrk(_N, 1.0, a[:h, h:], 1.0, a[:h, :h])  # + X₁₂X₁₂ᵀ
        else:
            _copy_columns(a[:h, h:], work)
            _tri_mult(False, _R, _T, 1.0, a[h:, h:], work)  # X₁₂X₂ᵀ
            _square(_LAUUM, a[h:, h:])  # X₂X₂ᵀ
    _copy_columns(work, a[:h, h:])


@single_threaded
def lauum_upper(a: np.ndarray) -> None:
    """In place: the upper triangle of ``a`` (an upper-triangular X) becomes that of XXᵀ."""
    n = a.shape[0]
    if n == 0:
        return
    if n <= LEAF:
        _square(_LAUUM, a)
        return
    h = n // 2
    _chosen("lauum", n, _lauum_blocks, a, h, np.empty((h, n - h), order="F"))


@numba.njit(cache=True, nogil=True, parallel=True)
def _right_triangular_rows(b, x):  # pragma: no cover - numba
    r = b.shape[0] // 2
    for t in numba.prange(2):
        if t == 0:
            _tri_mult(False, _R, _N, 1.0, x, b[:r])
        else:
            _tri_mult(False, _R, _N, 1.0, x, b[r:])


@single_threaded
def times_upper(b: np.ndarray, x: np.ndarray) -> None:
    """In place: ``b`` (Fortran, k × r) becomes b X, X upper triangular (r × r); row halves."""
    if b.size:
        _chosen("times", x.shape[0], _right_triangular_rows, b, x)


_SYMV_LEAF = 128
"""Below this many rows the symmetric product runs as one task (thread start-up dominates)."""


@numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def _symv_columns(flat, m, x, j0, j1, y):  # pragma: no cover - numba
    # ``flat`` is the Fortran array as one contiguous vector, so that the column slices
    # are known to be contiguous and vectorise.  Column j of the upper triangle serves
    # row j (a dot product) and rows i < j (an axpy), so the triangle is read once; four
    # columns go together so that each load of y[i] serves four of them (measured at
    # m = 9,830 on one core: 44 ms one column at a time, 24 ms by four; dsymv 26 ms).
    j = j0
    while j + 4 <= j1:
        c0 = flat[j * m:j * m + j]
        c1 = flat[(j + 1) * m:(j + 1) * m + j]
        c2 = flat[(j + 2) * m:(j + 2) * m + j]
        c3 = flat[(j + 3) * m:(j + 3) * m + j]
        x0, x1, x2, x3 = x[j], x[j + 1], x[j + 2], x[j + 3]
        a0 = a1 = a2 = a3 = 0.0
        for i in range(j):
            xi = x[i]
            v0, v1, v2, v3 = c0[i], c1[i], c2[i], c3[i]
            a0 += v0 * xi
            a1 += v1 * xi
            a2 += v2 * xi
            a3 += v3 * xi
            y[i] += v0 * x0 + v1 * x1 + v2 * x2 + v3 * x3
        for q in range(4):  # the 4 × 4 diagonal block
            jq = j + q
            acc = 0.0
            for p in range(q):
                v = flat[jq * m + j + p]
                acc += v * x[j + p]
                y[j + p] += v * x[jq]
            y[jq] += acc + flat[jq * m + jq] * x[jq]
        y[j] += a0
        y[j + 1] += a1
        y[j + 2] += a2
        y[j + 3] += a3
        j += 4
    while j < j1:
        col = flat[j * m:j * m + j]
        xj = x[j]
        acc = 0.0
        for i in range(j):
            v = col[i]
            acc += v * x[i]
            y[i] += v * xj
        y[j] += acc + flat[j * m + j] * xj
        j += 1


@numba.njit(cache=True, nogil=True, parallel=True)
def _symv_pair(flat, m, x, c, y0, y1):  # pragma: no cover - numba
    for t in numba.prange(2):
        if t == 0:
            _symv_columns(flat, m, x, 0, c, y0)
        else:
            _symv_columns(flat, m, x, c, m, y1)


def symv_upper(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``a x`` for a symmetric ``a`` (Fortran order) given by its upper triangle.

    Two tasks take the columns ``[0, m/√2)`` and ``[m/√2, m)`` (equal halves of the
    triangle) into their own output vectors, added at the end: the triangle is
    streamed once, by both cores (measured on 2 cores: m = 9,830, 26 ms for one-thread
    dsymv and 53 ms for the two triangular solves with the Cholesky factor).  The
    split depends only on m, so the result does not depend on the thread count.
    """
    m = a.shape[0]
    if not a.flags.f_contiguous:
        msg = "symv_upper needs a Fortran-ordered matrix"
        raise ValueError(msg)
    flat = a.reshape(-1, order="F")  # a view
    x = np.ascontiguousarray(x, dtype=float)
    y0 = np.zeros(m)
    if m <= _SYMV_LEAF:
        _symv_columns(flat, m, x, 0, m, y0)
        return y0
    y1 = np.zeros(m)
    _symv_pair(flat, m, x, int(round(m / math.sqrt(2.0))), y0, y1)
    return y0 + y1
