"""Sparse Cholesky factorisation of small grid Laplacians (private helper of the TV certificate).

The dual certificate of TV (:mod:`seethrough.solvers._tv_certificate`) corrects
a field by solving ``L φ = t`` with ``L`` the (grounded) graph Laplacian of the
edges where the polished map is flat: a different matrix for every face tried.
SuperLU (``scipy.sparse.linalg.splu``) spends about 5 ms on the numerical factor
of one such 64 × 64 Laplacian whose factor has only 40,000-70,000 entries, most
of it overhead of its general LU machinery.  For these small systems this module
factors ``P L Pᵀ = R Rᵀ`` itself:

* ``P``: reverse Cuthill-McKee (``scipy.sparse.csgraph``), which keeps the
  factor inside the envelope of the reordered matrix (George & Liu, Computer
  Solution of Large Sparse Positive Definite Systems, 1981, ch. 4);
* the elimination tree and the column counts of ``R`` from the row subtrees
  (Liu, "The role of elimination trees in sparse factorization", SIAM J.
  Matrix Anal. Appl. 11, 1990), so the factor is allocated exactly;
* the numerical factor row by row ("up-looking": row k of R solves a sparse
  triangular system whose pattern is the row subtree of k, visited in
  topological order), then forward and backward substitution.

The envelope grows like n^1.5 on a grid against n log n for a minimum-degree
order, so the caller uses it only when the predicted work is small
(:attr:`SparseCholesky.flops`, known before the numerical factor) and keeps
SuperLU otherwise.
"""

from __future__ import annotations

import numba
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import reverse_cuthill_mckee


@numba.njit(cache=True, nogil=True)
def _etree_counts(indptr: np.ndarray, indices: np.ndarray, n: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Elimination tree and column counts of the Cholesky factor of a symmetric pattern.

    The pattern is given by columns (CSC, both triangles or the upper one); the
    tree comes from the upper entries with path compression through ``anc``.
    Row k of the factor has its non-zeros on the paths from the cells of column
    k (above the diagonal) up the tree to k: walking them marks each once.
    """
    parent = np.full(n, -1, np.int64)
    anc = np.full(n, -1, np.int64)
    for k in range(n):
        for p in range(indptr[k], indptr[k + 1]):
            i = indices[p]
            while i != -1 and i < k:
                nxt = anc[i]
                anc[i] = k
                if nxt == -1:
                    parent[i] = k
                i = nxt
    counts = np.ones(n, np.int64)
    mark = np.full(n, -1, np.int64)
    for k in range(n):
        mark[k] = k
        for p in range(indptr[k], indptr[k + 1]):
            i = indices[p]
            if i >= k:
                continue
            while mark[i] != k:
                mark[i] = k
                counts[i] += 1
                i = parent[i]
    return parent, counts


@numba.njit(cache=True, nogil=True)
def _numeric(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, n: int,
             parent: np.ndarray, counts: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Up-looking Cholesky: R by columns (diagonal first), and -1 or the failed pivot's row.

    For row k: x = M[:k, k] scattered, then for each j of the row subtree in
    topological order R[k, j] = x_j / R[j, j] and x -= R[j+1:, j] R[k, j];
    R[k, k] = sqrt(M_kk − Σ_j R[k, j]²).  Column j of R is filled in increasing
    row order, so its diagonal is its first entry.
    """
    Lp = np.zeros(n + 1, np.int64)
    for j in range(n):
        Lp[j + 1] = Lp[j] + counts[j]
    Li = np.empty(Lp[n], np.int64)
    Lx = np.empty(Lp[n])
    nxt = Lp[:-1].copy()
    x = np.zeros(n)
    mark = np.full(n, -1, np.int64)
    stack = np.empty(n, np.int64)
    path = np.empty(n, np.int64)
    for k in range(n):
        top = n
        mark[k] = k
        for p in range(indptr[k], indptr[k + 1]):
            i = indices[p]
            if i > k:
                continue
            x[i] += data[p]
            if i == k:
                continue
            ln = 0
            while mark[i] != k:
                path[ln] = i
                ln += 1
                mark[i] = k
                i = parent[i]
            while ln > 0:  # the path reversed onto the stack: ancestors after descendants
                ln -= 1
                top -= 1
                stack[top] = path[ln]
        d = x[k]
        x[k] = 0.0
        for t in range(top, n):
            j = stack[t]
            lkj = x[j] / Lx[Lp[j]]
            x[j] = 0.0
            for p in range(Lp[j] + 1, nxt[j]):
                x[Li[p]] -= Lx[p] * lkj
            d -= lkj * lkj
            p = nxt[j]
            nxt[j] += 1
            Li[p] = k
            Lx[p] = lkj
        if not d > 0.0:  # also NaN
            return Lp, Li, Lx, k
        p = nxt[k]
        nxt[k] += 1
        Li[p] = k
        Lx[p] = np.sqrt(d)
    return Lp, Li, Lx, -1


@numba.njit(cache=True, nogil=True)
def _substitute(Lp: np.ndarray, Li: np.ndarray, Lx: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(R Rᵀ)⁻¹ b: R y = b by columns, then Rᵀ x = y by column dot products."""
    n = b.size
    x = b.copy()
    for j in range(n):
        xj = x[j] / Lx[Lp[j]]
        x[j] = xj
        for p in range(Lp[j] + 1, Lp[j + 1]):
            x[Li[p]] -= Lx[p] * xj
    for j in range(n - 1, -1, -1):
        s = x[j]
        for p in range(Lp[j] + 1, Lp[j + 1]):
            s -= Lx[p] * x[Li[p]]
        x[j] = s / Lx[Lp[j]]
    return x


class SparseCholesky:
    """``P M Pᵀ = R Rᵀ`` of a sparse symmetric positive definite M, P reverse Cuthill-McKee.

    The symbolic analysis runs at construction (``flops`` is then known); the
    numerical factor runs on the first :meth:`factor` or :meth:`solve`.

    Parameters
    ----------
    M : sparse array (n, n)
        Symmetric positive definite; both triangles stored.

    Attributes
    ----------
    flops : float
        Σ_j c_j², c_j the entries of column j of R: the multiply-adds of the
        numerical factor, up to a factor of about one half.
    nnz : int
        Entries of R.
    """

    def __init__(self, M: sp.sparray | sp.spmatrix) -> None:
        M = sp.csr_array(M)
        n = M.shape[0]
        if M.shape != (n, n):
            msg = f"M must be square, got shape {M.shape}"
            raise ValueError(msg)
        self.n = n
        self.order = (np.asarray(reverse_cuthill_mckee(M, symmetric_mode=True), dtype=np.int64)
                      if n else np.zeros(0, dtype=np.int64))
        Mp = sp.csc_array(M[self.order][:, self.order])
        Mp.sort_indices()
        self._parts = (Mp.indptr.astype(np.int64), Mp.indices.astype(np.int64),
                       Mp.data.astype(float))
        self._parent, self._counts = _etree_counts(self._parts[0], self._parts[1], n)
        self.nnz = int(self._counts.sum())
        self.flops = float(np.sum(self._counts.astype(float) ** 2))
        self._factor: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def factor(self) -> None:
        """The numerical factor; ``np.linalg.LinAlgError`` if M is not positive definite."""
        if self._factor is not None:
            return
        indptr, indices, data = self._parts
        Lp, Li, Lx, bad = _numeric(indptr, indices, data, self.n, self._parent, self._counts)
        if bad >= 0:
            msg = f"sparse Cholesky: pivot {bad} of {self.n} not positive"
            raise np.linalg.LinAlgError(msg)
        self._factor = (Lp, Li, Lx)

    def solve(self, b: np.ndarray) -> np.ndarray:
        """M⁻¹ b for a vector b (n,)."""
        self.factor()
        b = np.asarray(b, dtype=float)
        if b.shape != (self.n,):
            msg = f"b must have shape ({self.n},), got {b.shape}"
            raise ValueError(msg)
        out = np.empty(self.n)
        out[self.order] = _substitute(*self._factor, b[self.order])
        return out
