"""numba kernels of the BCS posterior (private).

The sparse path (truncated S) works on W = S D Aᵀ (cells × rays) with a fixed
sparsity pattern: the pattern depends on which σ_k are > 0, not on their
values, so it is built once (and again only after pruning has removed many
cells) and every EM iteration is a numeric pass over it.

``product_pattern``
    Sorted CSR pattern of S_{P,:} Aᵀ_{P,:} for a set P of active cells (Gustavson's
    row-by-row product, symbolic part only).
``product_values``
    The values of W = S D Aᵀ on that pattern for the current σ.
``gram_lower``
    The lower triangle of K = (A D) W over a subset of the rays (K is symmetric).
``selected_quadratic``, ``cell_tiles``
    q_k = w_kᵀ C⁻¹ w_k and (W c)_k for every row w_k of W, reading C⁻¹ only at
    the pairs of rays that meet in row k (the "selected inverse" that the
    diagonal of Σ needs when S is sparse), from one triangle of C⁻¹ (put in ray
    order by ``permuted_lower`` after a pivoted factorisation), by tiles of
    neighbouring cells (``cell_tiles``) that share their entries.
``quadratic_scale``, ``scatter_rows``, ``upper_row_sumsq``
    The rounding scale of each q_k read from the explicit C⁻¹, and the pieces that
    recompute q_k = ‖Xᵀw_k‖² (X = U⁻¹, C⁻¹ = XXᵀ) for the rows where it is too large.
``dense_gram_lower``
    The lower triangle of K = U Wᵀ for a sparse U (m × n) and a dense W (m × n)
    (the FFT / dense path); avoids a copy of W into the layout scipy wants.
``stencil_rows``
    W = (S Uᵀ)ᵀ for a sparse U directly from the kernel table: each nonzero of a
    ray adds shifted kernel rows, which for rays of ~√n cells costs less than
    the two FFTs per ray of the circulant embedding.
``symmetric_from_lower``, ``lower_copy``, ``lower_submatrix``, ``lower_sumsq``
    One-pass triangle copies (the full symmetric matrix, a triangle, the
    triangle of a principal submatrix into a caller's buffer) and the squared
    Frobenius norm of a lower triangle.

Triangular kernels pair row i with row m − 1 − i in their parallel loop so that
the threads get equal work.
"""

from __future__ import annotations

import numba
import numpy as np

# Sums may be reordered (SIMD); no other fast-math licence, so NaN and inf propagate.
_REASSOC = {"reassoc", "contract"}


@numba.njit(cache=True, nogil=True)
def product_pattern(s_ptr, s_ind, b_ptr, b_ind, row_on, mid_on, n_cols):  # pragma: no cover
    """(indptr, indices) of the pattern of S B restricted to rows and inner indices "on".

    Rows k with ``row_on[k]`` false are empty; an inner index l contributes only if
    ``mid_on[l]``.  Indices are sorted within each row (monotone reads later).
    """
    n = s_ptr.size - 1
    mark = np.full(n_cols, -1, dtype=np.int64)
    touched = np.empty(n_cols, dtype=np.int64)
    cap = 0
    for k in range(n):
        if row_on[k]:
            for s in range(s_ptr[k], s_ptr[k + 1]):
                r = s_ind[s]
                if mid_on[r]:
                    cap += b_ptr[r + 1] - b_ptr[r]
    ind = np.empty(max(cap, 1), dtype=np.int64)
    ptr = np.zeros(n + 1, dtype=np.int64)
    nnz = 0
    for k in range(n):
        cnt = 0
        if row_on[k]:
            for s in range(s_ptr[k], s_ptr[k + 1]):
                r = s_ind[s]
                if not mid_on[r]:
                    continue
                for t in range(b_ptr[r], b_ptr[r + 1]):
                    j = b_ind[t]
                    if mark[j] != k:
                        mark[j] = k
                        touched[cnt] = j
                        cnt += 1
        row = np.sort(touched[:cnt])
        ind[nnz:nnz + cnt] = row
        nnz += cnt
        ptr[k + 1] = nnz
    return ptr, ind[:nnz].copy()


@numba.njit(cache=True, nogil=True, parallel=True)
def product_values(s_ptr, s_ind, s_val, b_ptr, b_ind, b_val, sigma, w_ptr, w_ind, n_cols,
                   nblk, out):  # pragma: no cover - numba
    """out = values of S D B on the pattern (w_ptr, w_ind); D = diag(sigma).

    A dense accumulator over the columns per block of rows (scatter, then gather
    the pattern's entries and reset them); ``nblk`` blocks of rows run in parallel.
    """
    n = s_ptr.size - 1
    step = (n + nblk - 1) // nblk
    for blk in numba.prange(nblk):
        acc = np.zeros(n_cols)
        for k in range(blk * step, min(n, (blk + 1) * step)):
            if w_ptr[k] == w_ptr[k + 1]:
                continue
            for s in range(s_ptr[k], s_ptr[k + 1]):
                r = s_ind[s]
                f = s_val[s] * sigma[r]
                if f == 0.0:
                    continue
                for t in range(b_ptr[r], b_ptr[r + 1]):
                    acc[b_ind[t]] += f * b_val[t]
            for p in range(w_ptr[k], w_ptr[k + 1]):
                j = w_ind[p]
                out[p] = acc[j]
                acc[j] = 0.0


@numba.njit(cache=True, nogil=True)
def _gram_row(x, a_ptr, a_ind, a_val, sigma, w_ptr, w_ind, w_val, core, colpos,
              out):  # pragma: no cover - numba
    row = out[x]
    for y in range(x + 1):
        row[y] = 0.0
    i = core[x]
    for s in range(a_ptr[i], a_ptr[i + 1]):
        k = a_ind[s]
        u = a_val[s] * sigma[k]
        if u == 0.0:
            continue
        for t in range(w_ptr[k], w_ptr[k + 1]):
            j = w_ind[t]
            if j > i:
                break
            y = colpos[j]
            if y >= 0:
                row[y] += u * w_val[t]


@numba.njit(cache=True, nogil=True, parallel=True)
def gram_lower(a_ptr, a_ind, a_val, sigma, w_ptr, w_ind, w_val, core, colpos,
               out):  # pragma: no cover - numba
    """out[x, y] = Σ_k A[core[x], k] σ_k W[k, core[y]] for y ≤ x (the rest of out untouched).

    ``colpos`` maps a ray to its position in ``core`` (−1: not in core); ``core`` is
    increasing and W's rows are sorted, so a row of W is read only up to ray core[x].
    """
    nc = core.size
    for h in numba.prange((nc + 1) // 2):
        _gram_row(h, a_ptr, a_ind, a_val, sigma, w_ptr, w_ind, w_val, core, colpos, out)
        if nc - 1 - h != h:
            _gram_row(nc - 1 - h, a_ptr, a_ind, a_val, sigma, w_ptr, w_ind, w_val, core,
                      colpos, out)


@numba.njit(cache=True, nogil=True, fastmath=_REASSOC)
def _direct_quadratic(k, w_ptr, w_ind, w_val, pos, cinv, idx, val):  # pragma: no cover
    """w_kᵀ C⁻¹ w_k for one row k of W, gathering each pair's entry from ``cinv``."""
    cnt = 0
    for t in range(w_ptr[k], w_ptr[k + 1]):
        p = pos[w_ind[t]]
        if p >= 0:
            idx[cnt] = p
            val[cnt] = w_val[t]
            cnt += 1
    acc = 0.0
    for t in range(cnt):
        pt = idx[t]
        vt = val[t]
        row = cinv[pt]
        inner = 0.0
        for s in range(t):
            inner += row[idx[s]] * val[s]
        acc += vt * (2.0 * inner + vt * row[pt])
    return acc


@numba.njit(cache=True, nogil=True, parallel=True, fastmath=_REASSOC)
def selected_quadratic(tile_ptr, tile_cells, w_ptr, w_ind, w_val, pos, cinv, cvec, max_union,
                       nblk, q, wc):  # pragma: no cover - numba
    """q[k] = w_kᵀ C⁻¹ w_k and wc[k] = w_k · cvec for every row k of W (CSR).

    The rows are taken by tiles of cells (``tile_cells[tile_ptr[i]:tile_ptr[i + 1]]``,
    a partition of the rows): the entries of C⁻¹ at the pairs of the tile's rays (the
    union of its rows' supports, u rays) are gathered once into a dense u × u lower
    triangle G, and each row's form is then read from G.  Neighbouring cells share most
    of their rays, so each entry is fetched from ``cinv`` once per tile instead of once
    per cell: at 128² (r = 2,399 rays, 117 per row, 8 × 8 tiles of 255 rays) 510
    gathers per cell instead of 6,940, with C⁻¹ (46 MB) out of cache.  A tile whose
    union exceeds ``max_union`` rays takes its rows one at a time from ``cinv``
    (each thread's G then stays below max_union² entries).

    ``pos`` maps a ray to its row of ``cinv`` (−1: the ray is not in C, skipped) and
    must increase along each row of W; only the lower triangle of ``cinv`` is read
    (the entry of a pair is cinv[later, earlier], a gather from one row).  Each row's
    sum runs in an order fixed by its tile, whatever the number of threads.
    """
    n_tiles = tile_ptr.size - 1
    r = cinv.shape[0]
    longest = 0
    for k in range(w_ptr.size - 1):
        longest = max(longest, w_ptr[k + 1] - w_ptr[k])
    cap = min(max_union, r)
    step = (n_tiles + nblk - 1) // nblk
    for blk in numba.prange(nblk):
        local = np.full(r, -1, dtype=np.int64)  # ray position -> index in the tile's union
        uni = np.empty(r, dtype=np.int64)
        wd = np.zeros(max(cap, 1))
        nz = np.empty(longest, dtype=np.int64)
        idx = np.empty(longest, dtype=np.int64)
        val = np.empty(longest)
        buf = np.empty(0)  # grown to the largest tile's u² (at most max_union²)
        for tile in range(blk * step, min(n_tiles, (blk + 1) * step)):
            lo, hi = tile_ptr[tile], tile_ptr[tile + 1]
            u = 0
            for c in range(lo, hi):
                k = tile_cells[c]
                dot = 0.0
                for t in range(w_ptr[k], w_ptr[k + 1]):
                    j = w_ind[t]
                    dot += w_val[t] * cvec[j]
                    p = pos[j]
                    if p >= 0 and local[p] < 0:
                        local[p] = 0
                        uni[u] = p
                        u += 1
                wc[k] = dot
            if u > cap:
                for i in range(u):
                    local[uni[i]] = -1
                for c in range(lo, hi):
                    k = tile_cells[c]
                    q[k] = _direct_quadratic(k, w_ptr, w_ind, w_val, pos, cinv, idx, val)
                continue
            ray = np.sort(uni[:u])
            if buf.size < u * u:
                buf = np.empty(u * u)
            G = buf[:u * u].reshape(u, u)
            for a in range(u):
                local[ray[a]] = a
                row = cinv[ray[a]]
                ga = G[a]
                for b in range(a + 1):
                    ga[b] = row[ray[b]]
            for c in range(lo, hi):
                k = tile_cells[c]
                cnt = 0
                for t in range(w_ptr[k], w_ptr[k + 1]):
                    p = pos[w_ind[t]]
                    if p >= 0:
                        a = local[p]
                        wd[a] = w_val[t]
                        nz[cnt] = a
                        cnt += 1
                # Σ over the pairs b < a of the tile's rays: the row's zeros are exact, and a
                # dense, contiguous inner loop costs less than gathering the row's pairs.
                acc = 0.0
                for i in range(cnt):
                    a = nz[i]
                    ga = G[a]
                    inner = 0.0
                    for b in range(a):
                        inner += ga[b] * wd[b]
                    acc += wd[a] * (2.0 * inner + wd[a] * ga[a])
                q[k] = acc
                for i in range(cnt):
                    wd[nz[i]] = 0.0
            for a in range(u):
                local[ray[a]] = -1


def cell_tiles(iy: np.ndarray, ix: np.ndarray, side: int) -> tuple[np.ndarray, np.ndarray]:
    """``(tile_ptr, tile_cells)``: the cells (grid positions iy, ix) grouped by
    ``side`` × ``side`` tiles of the grid, tiles in row-major order, cells in their
    given order within a tile."""
    iy = np.asarray(iy, dtype=np.int64)
    ix = np.asarray(ix, dtype=np.int64)
    if iy.size == 0:
        return np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64)
    width = int(ix.max()) // side + 1
    key = (iy // side) * width + ix // side
    order = np.argsort(key, kind="stable")
    starts = np.flatnonzero(np.diff(key[order])) + 1
    ptr = np.concatenate([[0], starts, [key.size]]).astype(np.int64)
    return ptr, order.astype(np.int64)


@numba.njit(cache=True, nogil=True, parallel=True)
def quadratic_scale(w_ptr, w_ind, w_val, pos, d, e, f):  # pragma: no cover - numba
    """e[k] = (Σ_j |w_kj| d_j)² and f[k] = Σ_j (w_kj d_j)² over the rays j of row k of W
    that are in C (pos ≥ 0).

    With d_j = √(C⁻¹)_jj, e_k bounds |w_k|ᵀ|C⁻¹||w_k| (|(C⁻¹)_ij| ≤ d_i d_j) and f_k is
    the root-sum-square of the same terms: the worst-case and the typical scale of the
    rounding error of w_kᵀ C⁻¹ w_k read from an explicit C⁻¹.
    """
    n = w_ptr.size - 1
    for k in numba.prange(n):
        acc = 0.0
        sq = 0.0
        for t in range(w_ptr[k], w_ptr[k + 1]):
            p = pos[w_ind[t]]
            if p >= 0:
                v = abs(w_val[t]) * d[p]
                acc += v
                sq += v * v
        e[k] = acc * acc
        f[k] = sq


@numba.njit(cache=True, nogil=True)
def scatter_rows(w_ptr, w_ind, w_val, pos, rows, out):  # pragma: no cover - numba
    """out[f, pos[j]] = W[rows[f], j] for the rays j in C; ``out`` is zeroed first."""
    out[:] = 0.0
    for f in range(rows.size):
        k = rows[f]
        for t in range(w_ptr[k], w_ptr[k + 1]):
            p = pos[w_ind[t]]
            if p >= 0:
                out[f, p] = w_val[t]


@numba.njit(cache=True, nogil=True, parallel=True)
def upper_row_sumsq(Xt, nblk):  # pragma: no cover - numba
    """Σ_j X[i, j]² for every row i of an upper-triangular X, given Xt = Xᵀ (lower).

    Rows of Xt (columns of X) are dealt to the blocks in turn, so that the blocks get
    equal work; each block sums into its own row of a work array.
    """
    r = Xt.shape[0]
    part = np.zeros((nblk, r))
    for blk in numba.prange(nblk):
        acc = part[blk]
        for j in range(blk, r, nblk):
            row = Xt[j]
            for i in range(j + 1):
                acc[i] += row[i] * row[i]
    out = np.zeros(r)
    for blk in range(nblk):
        out += part[blk]
    return out


@numba.njit(cache=True, nogil=True, parallel=True)
def permuted_lower(X, order):  # pragma: no cover - numba
    """Lower triangle of P X Pᵀ (P: rows in ``order``) from X's lower triangle; zeros above."""
    r = order.size
    out = np.zeros((r, r))
    for a in numba.prange(r):
        pa = order[a]
        for b in range(a + 1):
            pb = order[b]
            out[a, b] = X[pa, pb] if pa >= pb else X[pb, pa]
    return out


_GRAM_BLOCK = 16
"""Rows of the dense W handled per sweep over U: U is read once per block, the block's
rows (16 × n_u values) stay in cache."""


@numba.njit(cache=True, nogil=True, fastmath=_REASSOC)
def _dense_gram_block(blk, indptr, indices, data, W, out):  # pragma: no cover - numba
    m = indptr.size - 1
    j0 = blk * _GRAM_BLOCK
    j1 = min(m, j0 + _GRAM_BLOCK)
    acc = np.zeros(_GRAM_BLOCK)
    for i in range(j0, m):
        top = min(j1, i + 1) - j0
        for b in range(top):
            acc[b] = 0.0
        for s in range(indptr[i], indptr[i + 1]):
            col = indices[s]
            v = data[s]
            for b in range(top):
                acc[b] += v * W[j0 + b, col]
        for b in range(top):
            out[i, j0 + b] = acc[b]


@numba.njit(cache=True, nogil=True, parallel=True)
def dense_gram_lower(indptr, indices, data, W, out):  # pragma: no cover - numba
    """out[i, j] = Σ_s data[s] W[j, indices[s]] over the nonzeros s of row i, for i ≥ j.

    Blocks of rows of W against every later ray; the strict upper triangle of ``out``
    is left untouched.
    """
    m = indptr.size - 1
    nb = (m + _GRAM_BLOCK - 1) // _GRAM_BLOCK
    for h in numba.prange((nb + 1) // 2):
        _dense_gram_block(h, indptr, indices, data, W, out)
        if nb - 1 - h != h:
            _dense_gram_block(nb - 1 - h, indptr, indices, data, W, out)


@numba.njit(cache=True, nogil=True, parallel=True)
def stencil_rows(indptr, indices, data, cell_y, cell_x, table, ny, nx, out_cells,
                 out):  # pragma: no cover - numba
    """out[i] = (S xᵢ) at ``out_cells`` for sparse rows xᵢ, S_{k1k2} = κ(|δy|, |δx|).

    ``table[dy, nx − 1 + δx] = κ(dy, |δx|)``, so each nonzero of xᵢ adds a contiguous
    slice of the table to every grid row (vector FMAs, no transform); cell_y / cell_x
    are the grid positions of the columns of x, out_cells the flat cells of the output.
    """
    m = indptr.size - 1
    for i in numba.prange(m):
        img = np.zeros(ny * nx)
        for s in range(indptr[i], indptr[i + 1]):
            v = data[s]
            y0 = cell_y[indices[s]]
            base = nx - 1 - cell_x[indices[s]]
            for y in range(ny):
                # Slices (not offset indices) let the compiler vectorise the row update.
                src = table[abs(y - y0), base:base + nx]
                dst = img[y * nx:(y + 1) * nx]
                for x in range(nx):
                    dst[x] += v * src[x]
        for c in range(out_cells.size):
            out[i, c] = img[out_cells[c]]


@numba.njit(cache=True, nogil=True)
def symmetric_from_lower(K, shift, out):  # pragma: no cover - numba
    """out = K + Kᵀ − diag(K) + shift·I from K's lower triangle (any layout of out)."""
    m = K.shape[0]
    for i in range(m):
        for j in range(i):
            v = K[i, j]
            out[i, j] = v
            out[j, i] = v
        out[i, i] = K[i, i] + shift


@numba.njit(cache=True, nogil=True)
def _submatrix_row(a, K, idx, diag, out):  # pragma: no cover - numba
    row = K[idx[a]]
    dst = out[a]
    for b in range(a):
        dst[b] = row[idx[b]]
    dst[a] = diag[a]
    for b in range(a + 1, idx.size):
        dst[b] = 0.0


@numba.njit(cache=True, nogil=True, parallel=True)
def lower_submatrix(K, idx, diag, out):  # pragma: no cover - numba
    """out = C-order lower triangle of K[idx][:, idx] (idx increasing), diagonal ``diag``,
    zeros above; every entry of ``out`` (r × r, r = idx.size) is written."""
    r = idx.size
    for h in numba.prange((r + 1) // 2):
        _submatrix_row(h, K, idx, diag, out)
        if r - 1 - h != h:
            _submatrix_row(r - 1 - h, K, idx, diag, out)


@numba.njit(cache=True, nogil=True)
def lower_copy(c, r):  # pragma: no cover - numba
    """The lower triangle of c[:r, :r] in a new C-order array, zeros above."""
    out = np.zeros((r, r))
    for i in range(r):
        for j in range(i + 1):
            out[i, j] = c[i, j]
    return out


@numba.njit(cache=True, nogil=True)
def lower_sumsq(X):  # pragma: no cover - numba
    """Σ_{i ≥ j} X[i, j]² (the strict upper triangle is not read)."""
    acc = 0.0
    for i in range(X.shape[0]):
        for j in range(i + 1):
            acc += X[i, j] * X[i, j]
    return acc


def n_blocks() -> int:
    """Row blocks for the parallel loops: a few per thread, for balance."""
    return 8 * numba.get_num_threads()


def as_csr_parts(mat) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The (indptr, indices, data) arrays of a CSR matrix in the dtypes the kernels expect.

    Column indices are unsigned: numba then indexes with them directly (a signed index
    costs a negative-index test per access, which also blocks vectorisation).
    """
    return (np.ascontiguousarray(mat.indptr, dtype=np.int64),
            np.ascontiguousarray(mat.indices, dtype=np.uint32),
            np.ascontiguousarray(mat.data, dtype=np.float64))
