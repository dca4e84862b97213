"""numba kernels of the BCS posterior (private).

``selected_quadratic``
    q_k = w_kᵀ C⁻¹ w_k for every row w_k of a sparse matrix, reading C⁻¹ only
    at the pairs of rays that meet in row k (the "selected inverse" that the
    diagonal of Σ needs when S is sparse).
``sparse_dense_gram``
    K = U Wᵀ for a sparse U (m × n) and a dense W (m × n), one ray row of K at a
    time; avoids a copy of W into the layout scipy's sparse product wants.
``sparse_product``
    C = A B for two CSR matrices (Gustavson's row-by-row product with a dense
    accumulator), indices sorted in each row (monotone reads of C⁻¹ later);
    W = S D Aᵀ when S is sparse.
``sparse_sparse_gram``
    K = U W for sparse U (rays × cells) and W (cells × rays), one dense row of K
    per ray (K = A D S D Aᵀ when S is sparse).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, parallel=True)
def selected_quadratic(indptr, indices, data, pos, cinv, out):  # pragma: no cover - numba
    """out[k] = Σ_{s,t in row k} data[s] data[t] cinv[pos[j_s], pos[j_t]] (pos < 0: skipped)."""
    n = indptr.size - 1
    for k in numba.prange(n):
        a = indptr[k]
        b = indptr[k + 1]
        acc = 0.0
        for s in range(a, b):
            i = pos[indices[s]]
            if i < 0:
                continue
            vi = data[s]
            inner = 0.5 * vi * cinv[i, i]
            for t in range(s + 1, b):
                j = pos[indices[t]]
                if j >= 0:
                    inner += cinv[i, j] * data[t]
            acc += vi * inner
        out[k] = 2.0 * acc


@numba.njit(cache=True, nogil=True, parallel=True)
def sparse_dense_gram(indptr, indices, data, W, out):  # pragma: no cover - numba
    """out[i, j] = Σ_s data[s] W[j, indices[s]] over the nonzeros s of row i (K = U Wᵀ)."""
    m = indptr.size - 1
    mw = W.shape[0]
    for j in numba.prange(mw):
        row = W[j]
        for i in range(m):
            acc = 0.0
            for s in range(indptr[i], indptr[i + 1]):
                acc += data[s] * row[indices[s]]
            out[i, j] = acc


@numba.njit(cache=True, nogil=True, parallel=True)
def sparse_sparse_gram(u_ptr, u_ind, u_val, w_ptr, w_ind, w_val, out):  # pragma: no cover
    """out[i, :] = Σ_k U[i, k] W[k, :] for CSR U (rays × cells) and W (cells × rays).

    One output row per ray, accumulated in place (it stays in cache), rays in parallel.
    """
    m = u_ptr.size - 1
    for i in numba.prange(m):
        row = out[i]
        for s in range(u_ptr[i], u_ptr[i + 1]):
            k = u_ind[s]
            u = u_val[s]
            for t in range(w_ptr[k], w_ptr[k + 1]):
                row[w_ind[t]] += u * w_val[t]


@numba.njit(cache=True, nogil=True)
def sparse_product(a_ptr, a_ind, a_val, b_ptr, b_ind, b_val, n_cols):  # pragma: no cover
    """CSR (indptr, indices, data) of A B, indices sorted within each row."""
    n = a_ptr.size - 1
    acc = np.zeros(n_cols)
    mark = np.full(n_cols, -1, dtype=np.int64)
    touched = np.empty(n_cols, dtype=np.int64)
    # Capacity: Σ_k Σ_{l in row k of A} nnz(row l of B) is an upper bound of nnz(A B).
    cap = 0
    for s in range(a_ptr[n]):
        r = a_ind[s]
        cap += b_ptr[r + 1] - b_ptr[r]
    cap = max(cap, 1)
    ind = np.empty(cap, dtype=np.int64)
    val = np.empty(cap)
    ptr = np.zeros(n + 1, dtype=np.int64)
    nnz = 0
    for k in range(n):
        cnt = 0
        for s in range(a_ptr[k], a_ptr[k + 1]):
            r = a_ind[s]
            a = a_val[s]
            for t in range(b_ptr[r], b_ptr[r + 1]):
                j = b_ind[t]
                if mark[j] != k:
                    mark[j] = k
                    acc[j] = a * b_val[t]
                    touched[cnt] = j
                    cnt += 1
                else:
                    acc[j] += a * b_val[t]
        # Insertion sort of the row's columns in place (rows are short; no allocation).
        for x in range(1, cnt):
            key = touched[x]
            z = x - 1
            while z >= 0 and touched[z] > key:
                touched[z + 1] = touched[z]
                z -= 1
            touched[z + 1] = key
        for c in range(cnt):
            j = touched[c]
            ind[nnz] = j
            val[nnz] = acc[j]
            nnz += 1
        ptr[k + 1] = nnz
    return ptr, ind[:nnz], val[:nnz]


def as_csr_parts(mat) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The (indptr, indices, data) arrays of a CSR matrix in the dtypes the kernels expect."""
    return (np.ascontiguousarray(mat.indptr, dtype=np.int64),
            np.ascontiguousarray(mat.indices, dtype=np.int64),
            np.ascontiguousarray(mat.data, dtype=np.float64))
