"""The ray matrix Φ of the wireless channel model (Eq. 1-2 of the paper, Sec. II-B).

Row ``i`` of Φ is φᵀ(ξ_TX,i, ξ_RX,i): entry ``k`` is the length in metres of
the segment TX→RX inside cell ``k`` multiplied by log10(e), so that the
shadowing term of Eq. 1 is ``φᵀ α`` with α the per-cell exponential decay
coefficients and the centred RSSI is ỹ = Φα + ω (Eq. 2).

The in-cell lengths are computed exactly from the parametric intersections of
each segment with the grid lines (Siddon's method with Jacobs' incremental
traversal), in a numba kernel that runs over all rays in parallel.  A pure
numpy implementation of the same arithmetic is kept as ``method="numpy"``.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
import scipy.sparse as sp

from seethrough._validation import check_choice, check_points
from seethrough.grid import Grid, as_grid

#: log10(e): every entry of φ (Eq. 1) is an in-cell length in metres times this factor.
LOG10_E: float = float(np.log10(np.e))

__all__ = ["LOG10_E", "ray_matrix", "segment_lengths"]

_METHODS = ("numba", "numpy")
_INT32_MAX = np.iinfo(np.int32).max


# --------------------------------------------------------------------------- validation, clipping


def _check_segments(tx: Any, rx: Any) -> tuple[np.ndarray, np.ndarray]:
    """Validate the endpoint arrays; refuse zero-length segments."""
    tx = check_points("tx", tx)
    rx = check_points("rx", rx, m=tx.shape[0])
    same = np.all(tx == rx, axis=1)
    if same.any():
        i = int(np.flatnonzero(same)[0])
        msg = (
            f"tx, rx: expected distinct endpoints (a segment of positive length), "
            f"got tx[{i}] == rx[{i}] == {tuple(float(c) for c in tx[i])} "
            f"({int(same.sum())} such row(s))"
        )
        raise ValueError(msg)
    span = np.hypot(rx[:, 0] - tx[:, 0], rx[:, 1] - tx[:, 1])
    if not np.all(np.isfinite(span)):
        i = int(np.flatnonzero(~np.isfinite(span))[0])
        msg = f"tx, rx: expected coordinates small enough for a finite length, got row {i}"
        raise ValueError(msg)
    return np.ascontiguousarray(tx), np.ascontiguousarray(rx)


def _orient(tx: np.ndarray, rx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Order each segment's endpoints canonically (lower y first, then lower x).

    The traversal then always has dy >= 0 (and dx > 0 when dy == 0), which
    makes the row independent of the TX/RX order bit for bit and lets the
    kernel emit column indices in increasing order.
    """
    swap = (rx[:, 1] < tx[:, 1]) | ((rx[:, 1] == tx[:, 1]) & (rx[:, 0] < tx[:, 0]))
    start = np.where(swap[:, None], rx, tx)
    end = np.where(swap[:, None], tx, rx)
    return start, end


def _clip(grid: Grid, start: np.ndarray, end: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Liang–Barsky clip of ``start + t (end - start)``, 0 <= t <= 1, to the closed grid.

    Returns ``(t0, t1)``; the segment misses the grid (or only touches it at
    a point) where ``t1 <= t0``.
    """
    xmin, xmax, ymin, ymax = grid.extent
    d = end - start
    t0 = np.zeros(start.shape[0])
    t1 = np.ones(start.shape[0])
    # The four half-planes p t <= q of Liang–Barsky.
    for p, q in (
        (-d[:, 0], start[:, 0] - xmin),
        (d[:, 0], xmax - start[:, 0]),
        (-d[:, 1], start[:, 1] - ymin),
        (d[:, 1], ymax - start[:, 1]),
    ):
        with np.errstate(divide="ignore", invalid="ignore"):
            r = q / p
        enter = p < 0
        leave = p > 0
        t0 = np.where(enter, np.maximum(t0, r), t0)
        t1 = np.where(leave, np.minimum(t1, r), t1)
        # Parallel to this edge and outside it: no intersection at all.
        t1 = np.where((p == 0) & (q < 0), -1.0, t1)
    return t0, t1


def segment_lengths(grid: Any, tx: Any, rx: Any) -> np.ndarray:
    """In-grid length (metres) of each segment TX→RX.

    The segment is clipped to the grid's closed rectangle (so a segment
    lying on the boundary counts), without the log10(e) factor.  Each row of
    :func:`ray_matrix` sums to this length times :data:`LOG10_E`.

    Parameters
    ----------
    grid : Grid or tuple of int
        The workspace grid, or an ``(ny, nx)`` shape of unit cells at the origin.
    tx, rx : array_like, shape (m, 2)
        World ``(x, y)`` of the transmitter and receiver of each measurement, metres.

    Returns
    -------
    numpy.ndarray, shape (m,)
        Length of ``[tx[i], rx[i]]`` inside the grid, metres (0 if it misses).

    Raises
    ------
    ValueError
        On bad shapes, non-finite values, or a row with ``tx[i] == rx[i]``.

    Examples
    --------
    >>> segment_lengths((2, 2), [[-1.0, 1.0], [0.5, 0.5]], [[3.0, 1.0], [0.5, 1.5]])
    array([2., 1.])
    """
    g = as_grid(grid)
    start, end = _orient(*_check_segments(tx, rx))
    t0, t1 = _clip(g, start, end)
    length = np.hypot(end[:, 0] - start[:, 0], end[:, 1] - start[:, 1])
    return np.maximum(t1 - t0, 0.0) * length


# --------------------------------------------------------------------------- numba kernel

@numba.njit(cache=True, nogil=True)
def _traverse(us, vs, du, dv, t0, t1, scale, nx, ny, cols, vals, pos, cap):  # pragma: no cover
    """Walk one segment through the grid; write its cells from ``pos`` on, return how many.

    The segment is ``(us + t du, vs + t dv)`` in cell units (origin at the
    grid's corner), ``t0 <= t <= t1`` its clipped part, and ``dv >= 0``.
    Between consecutive crossings of grid lines the segment lies in one cell,
    found by the floor rule at the piece's midpoint and clamped to the grid
    (so a piece on the top / right boundary belongs to the last row / column).
    Column indices come out strictly increasing.  At most ``cap`` entries are
    written; -1 is returned if the ray needs more (a bug in the bound, never
    silent memory corruption).
    """
    if not t1 > t0:
        return 0
    inf = np.inf
    # Next vertical line (x = j) and horizontal line (y = l) crossed after t0.
    if du > 0.0:
        jstep = 1
        j = np.floor(us + t0 * du) + 1.0
        txn = (j - us) / du
    elif du < 0.0:
        jstep = -1
        j = np.ceil(us + t0 * du) - 1.0
        txn = (j - us) / du
    else:
        jstep = 0
        j = 0.0
        txn = inf
    if dv > 0.0:
        jy = np.floor(vs + t0 * dv) + 1.0
        tyn = (jy - vs) / dv
    else:
        jy = 0.0
        tyn = inf
    tcur = t0
    count = 0
    last = -1
    run_start = pos  # first entry of the current row band (same iy), for du < 0
    last_iy = -1
    while True:
        tn = txn
        if tyn < tn:
            tn = tyn
        if t1 < tn:
            tn = t1
        if tn > tcur:
            tm = 0.5 * (tcur + tn)
            ix = int(np.floor(us + tm * du))
            iy = int(np.floor(vs + tm * dv))
            ix = min(max(ix, 0), nx - 1)
            iy = min(max(iy, 0), ny - 1)
            k = iy * nx + ix
            w = (tn - tcur) * scale
            if k == last:
                vals[pos + count - 1] += w
            else:
                if count == cap:
                    return -1
                if iy != last_iy:
                    if jstep < 0:
                        _reverse(cols, vals, run_start, pos + count)
                    run_start = pos + count
                    last_iy = iy
                cols[pos + count] = k
                vals[pos + count] = w
                count += 1
                last = k
            tcur = tn
        if tn >= t1:
            break
        if txn == tn:
            j += jstep
            txn = (j - us) / du
        if tyn == tn:
            jy += 1.0
            tyn = (jy - vs) / dv
    if jstep < 0:
        _reverse(cols, vals, run_start, pos + count)
    return count


@numba.njit(cache=True, nogil=True)
def _reverse(cols, vals, a, b):  # pragma: no cover
    """Reverse ``cols[a:b]`` and ``vals[a:b]`` in place."""
    b -= 1
    while a < b:
        c = cols[a]
        cols[a] = cols[b]
        cols[b] = c
        w = vals[a]
        vals[a] = vals[b]
        vals[b] = w
        a += 1
        b -= 1


@numba.njit(cache=True, nogil=True, parallel=True)
def _fill(us, vs, du, dv, t0, t1, scale, nx, ny, offset, cols, vals, counts):  # pragma: no cover
    """Traverse every ray (in parallel); ray ``i`` writes from ``offset[i]`` on."""
    for i in numba.prange(us.shape[0]):
        counts[i] = _traverse(
            us[i], vs[i], du[i], dv[i], t0[i], t1[i], scale[i], nx, ny, cols, vals,
            offset[i], offset[i + 1] - offset[i],
        )


@numba.njit(cache=True, nogil=True)
def _compact(offset, indptr, counts, cols, vals):  # pragma: no cover
    """Close, in place, the gaps left by the per-ray upper bounds.

    Serial on purpose: ``indptr[i] <= offset[i]``, so moving the rays in order
    never overwrites one not yet moved, and no second buffer is needed.
    """
    for i in range(counts.shape[0]):
        a = offset[i]
        b = indptr[i]
        if a != b:
            for j in range(counts[i]):
                cols[b + j] = cols[a + j]
                vals[b + j] = vals[a + j]


def _prepare(grid: Grid, tx: np.ndarray, rx: np.ndarray):
    """Everything the kernels need, per ray, in cell units."""
    start, end = _orient(tx, rx)
    t0, t1 = _clip(grid, start, end)
    res = grid.resolution
    x0, y0 = grid.origin
    # Same expression as Grid.world_to_cell, so that an axis-aligned segment on a
    # grid line lands in exactly the cell world_to_cell gives its points.
    us = (start[:, 0] - x0) / res
    vs = (start[:, 1] - y0) / res
    du = (end[:, 0] - start[:, 0]) / res
    dv = (end[:, 1] - start[:, 1]) / res
    scale = np.hypot(end[:, 0] - start[:, 0], end[:, 1] - start[:, 1]) * LOG10_E
    # An upper bound on the pieces of each ray: one more than the lines it crosses.
    hit = t1 > t0
    span_u = np.where(hit, np.abs(du) * (t1 - t0), 0.0)
    span_v = np.where(hit, np.abs(dv) * (t1 - t0), 0.0)
    bound = np.where(hit, np.ceil(span_u) + np.ceil(span_v) + 3, 0).astype(np.int64)
    return us, vs, du, dv, t0, t1, scale, bound


def _index_dtype(n: int, nnz: int) -> type:
    return np.int32 if max(n, nnz) <= _INT32_MAX else np.int64


def _ray_matrix_numba(grid: Grid, tx: np.ndarray, rx: np.ndarray) -> sp.csr_array:
    us, vs, du, dv, t0, t1, scale, bound = _prepare(grid, tx, rx)
    m = tx.shape[0]
    offset = np.zeros(m + 1, dtype=np.int64)
    np.cumsum(bound, out=offset[1:])
    total = int(offset[-1])
    idx = _index_dtype(grid.n, total)
    cols = np.empty(total, dtype=idx)
    vals = np.empty(total, dtype=np.float64)
    counts = np.zeros(m, dtype=np.int64)
    _fill(us, vs, du, dv, t0, t1, scale, grid.nx, grid.ny, offset, cols, vals, counts)
    if np.any(counts < 0):  # pragma: no cover - the bound of _prepare is proven
        i = int(np.flatnonzero(counts < 0)[0])
        msg = f"ray_matrix: internal error, piece bound exceeded for row {i}"
        raise RuntimeError(msg)
    indptr = np.zeros(m + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    nnz = int(indptr[-1])
    if nnz < total:
        _compact(offset, indptr, counts, cols, vals)
        # Views: the unused tail is a few entries per ray, not worth a copy.
        cols, vals = cols[:nnz], vals[:nnz]
    return _assemble(vals, cols, indptr.astype(idx), m, grid.n)


def _assemble(vals, cols, indptr, m: int, n: int) -> sp.csr_array:
    mat = sp.csr_array((vals, cols, indptr), shape=(m, n), copy=False)
    # The kernels emit strictly increasing columns per row: no sort, no duplicates.
    mat.has_sorted_indices = True
    mat.has_canonical_format = True
    return mat


# --------------------------------------------------------------------------- numpy implementation


def _ray_matrix_numpy(grid: Grid, tx: np.ndarray, rx: np.ndarray) -> sp.csr_array:
    """Same pieces as the kernel, from a sorted list of all crossings (vectorised numpy)."""
    us, vs, du, dv, t0, t1, scale, _ = _prepare(grid, tx, rx)
    m = tx.shape[0]
    hit = t1 > t0
    ts = [t0[hit], t1[hit]]
    ray = np.flatnonzero(hit)
    rays = [ray, ray]
    for s, d in ((us, du), (vs, dv)):
        a = s[hit] + t0[hit] * d[hit]
        b = s[hit] + t1[hit] * d[hit]
        lo = np.floor(np.minimum(a, b)) + 1.0
        hi = np.ceil(np.maximum(a, b)) - 1.0
        cnt = np.where(d[hit] != 0.0, np.maximum(hi - lo + 1.0, 0.0), 0.0).astype(np.int64)
        r = np.repeat(ray, cnt)
        first = np.repeat(np.cumsum(cnt) - cnt, cnt)
        line = np.repeat(lo, cnt) + (np.arange(cnt.sum()) - first)
        ts.append((line - s[r]) / d[r])
        rays.append(r)
    t = np.concatenate(ts)
    rid = np.concatenate(rays)
    t = np.clip(t, t0[rid], t1[rid])
    order = np.lexsort((t, rid))
    t, rid = t[order], rid[order]
    same = rid[1:] == rid[:-1]
    ta, tb, r = t[:-1][same], t[1:][same], rid[:-1][same]
    keep = tb > ta
    ta, tb, r = ta[keep], tb[keep], r[keep]
    tm = 0.5 * (ta + tb)
    ix = np.clip(np.floor(us[r] + tm * du[r]).astype(np.int64), 0, grid.nx - 1)
    iy = np.clip(np.floor(vs[r] + tm * dv[r]).astype(np.int64), 0, grid.ny - 1)
    w = (tb - ta) * scale[r]
    mat = sp.coo_array((w, (r, iy * grid.nx + ix)), shape=(m, grid.n)).tocsr()
    mat.sum_duplicates()
    mat.sort_indices()
    return mat


# --------------------------------------------------------------------------- public entry point


def ray_matrix(grid: Any, tx: Any, rx: Any, *, method: str = "numba") -> sp.csr_array:
    """The ray matrix Φ: in-cell lengths of each TX→RX segment times log10(e).

    Eq. 1-2 of the paper: the shadowing of measurement ``i`` is φᵢᵀα where
    ``Φ[i, k]`` is the length (metres) of the segment ``tx[i] → rx[i]``
    inside cell ``k`` (cell order ``k = iy * nx + ix`` of :class:`Grid`)
    multiplied by log10(e) (:data:`LOG10_E`); stacking the rows gives
    ỹ = Φα + ω.

    The lengths are exact parametric intersections of the segment with the
    grid lines (Siddon / Jacobs).  Segments are clipped to the grid's closed
    rectangle; a segment that misses the grid gives an empty row, which is
    kept so that row ``i`` is always measurement ``i``.  Swapping ``tx[i]``
    and ``rx[i]`` gives bit for bit the same row.

    **Edge rule.**  A piece of segment lying exactly on a grid line (an
    axis-aligned segment along a cell edge) is counted once, in the cell that
    the floor rule of :meth:`Grid.world_to_cell` gives its points: the cell
    above (for a horizontal line) or to the right (for a vertical line) —
    except on the top / right boundary of the grid, where it belongs to the
    last row / column inside.  On the bottom / left boundary it belongs to
    row / column 0; just outside the rectangle it is not counted.

    Parameters
    ----------
    grid : Grid or tuple of int
        The workspace grid, or an ``(ny, nx)`` shape of unit cells at the origin.
    tx, rx : array_like, shape (m, 2)
        World ``(x, y)`` of the transmitter and receiver of each measurement, metres.
    method : {"numba", "numpy"}, default "numba"
        Implementation: the parallel numba kernel (compiled on first use and
        cached on disk), or vectorised numpy (same arithmetic; about 40 times
        slower and 10 times the memory, kept as a cross-check).

    Returns
    -------
    scipy.sparse.csr_array, shape (m, ny * nx)
        Φ in canonical CSR form (sorted column indices, no duplicates).

    Raises
    ------
    ValueError
        If ``tx`` or ``rx`` is not an ``(m, 2)`` finite array, if they differ
        in ``m``, or if a row has ``tx[i] == rx[i]`` (the message names ``i``).

    See Also
    --------
    segment_lengths : the in-grid length of each segment (each row's sum / log10(e)).

    Examples
    --------
    A horizontal segment across the middle of a 2 x 3 grid of 0.5 m cells,
    starting outside the grid:

    >>> import numpy as np
    >>> from seethrough import Grid
    >>> g = Grid(shape=(2, 3), resolution=0.5)
    >>> phi = ray_matrix(g, [[-1.0, 0.75]], [[1.25, 0.75]])
    >>> np.round(phi.toarray() / LOG10_E, 12).reshape(g.shape)
    array([[0.  , 0.  , 0.  ],
           [0.5 , 0.5 , 0.25]])
    """
    g = as_grid(grid)
    check_choice("method", method, _METHODS)
    tx, rx = _check_segments(tx, rx)
    if method == "numba":
        return _ray_matrix_numba(g, tx, rx)
    return _ray_matrix_numpy(g, tx, rx)
