"""The exponential correlation S of the BCS prior and the prior covariance R (Sec. IV-A).

Sec. IV-A of the paper models the prior covariance of the decay coefficients
as R = (σσᵀ) ∘ S with the exponential correlation

    [S]_{k1 k2} = exp(−‖ξ_k1 − ξ_k2‖ / ζ),

ξ_k the centre of cell k in metres and ζ > 0 the correlation length in metres
(``∘`` is the element-wise product; the paper prints ⊗).  On a regular grid
[S]_{k1 k2} depends only on the offset (δy, δx) between the two cells, so S
is a symmetric block-Toeplitz matrix with Toeplitz blocks: S u is the linear
convolution of the image u with the kernel κ(δy, δx) = exp(−h‖(δy, δx)‖/ζ),
h the resolution.  Three exact-or-bounded ways to apply it are offered, none
of which needs the dense n × n matrix when n is large:

``"dense"``
    the matrix itself (small grids: n² numbers);
``"fft"``
    circulant embedding: the kernel on a (F_y × F_x) periodic grid with
    F ≥ 2n − 1 (the next fast FFT length, 128 for 64 cells) makes the circular
    convolution equal the linear one on the grid's cells.  The transform is
    pruned: the x-transform runs on the ny rows that hold data and the inverse
    x-transform only on the ny rows that are kept.  Exact up to rounding,
    O(n log n) per vector;
``"sparse"``
    truncation at a radius r (metres): entries with ‖ξ_k1 − ξ_k2‖ > r are
    dropped.  The error is bounded by Gershgorin's theorem — E = S − Ŝ is
    symmetric, so ‖E‖₂ ≤ max_k Σ_l |E_kl| — and every row sum of dropped
    entries is at most the sum of κ over all grid offsets longer than r,
    which is :attr:`Correlation.bound`.  The radius is the smallest that
    brings this bound to ``tol`` or below.  For ζ small against the
    resolution (the paper's ζ = 0.2 with unit cells) a handful of offsets
    suffice.

``method="auto"`` picks ``"dense"`` for at most :data:`DENSE_MAX` cells,
else ``"sparse"`` when ``tol > 0`` and the truncated stencil has at most
:data:`SPARSE_MAX_STENCIL` offsets, else ``"fft"``.

S can be restricted to a subset of cells (the unknown cells U of Eq. 8,
``S_{o,u}`` in the paper): the operator then maps vectors over those cells,
and the FFT form zero-fills the other cells before the transform and drops
them after it.

Every operator here is a :class:`seethrough.operators.Operator` (``forward``,
``adjoint``, ``@``) with a batched :meth:`Correlation.apply` for the columns
of a matrix, which the BCS solver uses.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.fft as sfft
import scipy.sparse as sp

from seethrough._validation import check_array, check_choice, check_scalar, fail
from seethrough.grid import Grid, as_grid
from seethrough.operators import Operator

__all__ = [
    "DENSE_MAX",
    "METHODS",
    "SPARSE_MAX_STENCIL",
    "Correlation",
    "PriorCovariance",
    "correlation",
    "kernel_table",
    "prior_cov",
    "truncation_radius",
]

METHODS = ("auto", "dense", "fft", "sparse")

DENSE_MAX = 1024
"""``method="auto"`` forms the dense matrix for at most this many cells (8 MB)."""

SPARSE_MAX_STENCIL = 121
"""``method="auto"`` truncates only if at most this many offsets are kept (an 11 × 11 box)."""

_FFT_CHUNK_BYTES = 1 << 21
"""Bound on the complex work array of one FFT batch: 2 MB batches stay in cache (measured
about 1.5 times faster than 16 MB batches for 64 × 64 grids)."""


def _check_zeta(zeta: Any) -> float:
    return check_scalar("zeta", zeta, low=0.0, low_inclusive=False)


def kernel_table(grid: Any, zeta: float) -> np.ndarray:
    """κ(δy, δx) = exp(−h‖(δy, δx)‖/ζ) for the offsets 0 ≤ δy < ny, 0 ≤ δx < nx.

    [S]_{k1 k2} = κ(|iy₁ − iy₂|, |ix₁ − ix₂|); shape (ny, nx).

    Examples
    --------
    >>> kernel_table((1, 3), zeta=1.0).round(4)
    array([[1.    , 0.3679, 0.1353]])
    """
    g = as_grid(grid)
    z = _check_zeta(zeta)
    dy = np.arange(g.ny, dtype=float)[:, None]
    dx = np.arange(g.nx, dtype=float)[None, :]
    return np.exp(-g.resolution * np.hypot(dy, dx) / z)


def _offset_weights(g: Grid) -> tuple[np.ndarray, np.ndarray]:
    """Distances (cells) of the non-negative offsets and how many signed offsets each stands for."""
    dy = np.arange(g.ny)[:, None]
    dx = np.arange(g.nx)[None, :]
    dist = np.hypot(dy, dx).astype(float)
    mult = (np.where(dy > 0, 2, 1) * np.where(dx > 0, 2, 1)).astype(float)
    return dist, mult


def truncation_radius(grid: Any, zeta: float, tol: float) -> tuple[float, float]:
    """Smallest truncation radius r with Gershgorin bound ≤ ``tol``, and that bound.

    The bound is Σ κ(δ) over every signed offset δ = (δy, δx) of the grid
    (|δy| < ny, |δx| < nx) with h‖δ‖ > r.  Each row of the dropped part
    E = S − Ŝ holds a subset of these offsets, so it bounds every row sum of
    |E| and hence ‖E‖₂ (E is symmetric).

    Parameters
    ----------
    grid : Grid or (ny, nx)
    zeta : float
        ζ in metres, > 0.
    tol : float
        Wanted bound, ≥ 0 (0 keeps every offset: r is the grid's diagonal).

    Returns
    -------
    (radius, bound) : (float, float)
        radius in metres; bound = 0.0 when nothing is dropped.
    """
    g = as_grid(grid)
    z = _check_zeta(zeta)
    tol = check_scalar("tol", tol, low=0.0)
    dist, mult = _offset_weights(g)
    order = np.argsort(dist, axis=None, kind="stable")
    d_sorted = dist.ravel()[order]
    w_sorted = (mult * np.exp(-g.resolution * dist / z)).ravel()[order]
    # tail[i] = Σ of the weights of offsets strictly farther than d_sorted[i]: summed from the
    # far end so that tiny tails are not lost to cancellation.
    tail = np.concatenate([np.cumsum(w_sorted[::-1])[::-1][1:], [0.0]])
    # A radius must keep all offsets at one distance together: use the last index of each group.
    last = np.r_[d_sorted[1:] != d_sorted[:-1], True]
    ok = np.flatnonzero(last & (tail <= tol))
    i = int(ok[0])
    return float(d_sorted[i] * g.resolution), float(tail[i])


def _as_cells(g: Grid, cells: Any) -> np.ndarray:
    """Sorted unique flat indices from ``None`` (all), a boolean mask or an index array."""
    if cells is None:
        return np.arange(g.n)
    arr = np.asarray(cells)
    if arr.dtype == bool:
        if arr.shape != g.shape and arr.shape != (g.n,):
            fail("cells", f"a boolean mask of shape {g.shape} or flat indices", arr)
        return np.flatnonzero(arr.ravel())
    if arr.ndim != 1 or arr.dtype.kind not in "iu":
        fail("cells", "a 1-D array of flat cell indices or a boolean mask", arr)
    idx = arr.astype(np.int64)
    if idx.size and (idx.min() < 0 or idx.max() >= g.n):
        fail("cells", f"flat indices in [0, {g.n})", arr)
    if idx.size > 1 and np.any(np.diff(idx) <= 0):
        idx = np.unique(idx)
    return idx


class Correlation(Operator):
    """S of Sec. IV-A, [S]_{k1k2} = exp(−‖ξ_k1 − ξ_k2‖/ζ), restricted to ``cells``.

    Use :func:`correlation` to build one.  Shape (n_c, n_c), n_c = number of
    cells kept; vectors are over those cells in increasing flat index.

    Attributes
    ----------
    grid : Grid
    zeta : float
        ζ in metres.
    cells : ndarray of int
        Flat indices of the cells the operator acts on.
    method : {"dense", "fft", "sparse"}
    radius : float
        Truncation radius in metres (``inf`` unless ``method == "sparse"``).
    bound : float
        Bound on ‖S − Ŝ‖₂ of the representation used (0 for dense and FFT).
    """

    def __init__(self, grid: Grid, zeta: float, cells: np.ndarray, method: str,
                 radius: float, bound: float) -> None:
        self.grid = grid
        self.zeta = zeta
        self.cells = cells
        self.method = method
        self.radius = radius
        self.bound = bound
        self.shape = (int(cells.size), int(cells.size))
        self._dense: np.ndarray | None = None
        self._sparse: sp.csr_array | None = None
        self._khat: np.ndarray | None = None
        if method == "dense":
            self._dense = self.dense()
        elif method == "sparse":
            self._sparse = self._build_sparse()
        else:
            self._build_fft()

    # -- representations -------------------------------------------------------------------
    def _positions(self) -> tuple[np.ndarray, np.ndarray]:
        return np.divmod(self.cells, self.grid.nx)

    def dense(self) -> np.ndarray:
        """The exact dense matrix S restricted to ``cells`` (n_c × n_c; small grids only)."""
        if self._dense is not None:
            return self._dense.copy()
        kappa = kernel_table(self.grid, self.zeta)
        iy, ix = self._positions()
        return kappa[np.abs(iy[:, None] - iy[None, :]), np.abs(ix[:, None] - ix[None, :])]

    def _build_sparse(self) -> sp.csr_array:
        g = self.grid
        reach = int(np.floor(self.radius / g.resolution + 1e-9))
        dy, dx = np.meshgrid(np.arange(-reach, reach + 1), np.arange(-reach, reach + 1),
                             indexing="ij")
        keep = g.resolution * np.hypot(dy, dx) <= self.radius * (1 + 1e-12)
        dy, dx = dy[keep], dx[keep]
        weight = np.exp(-g.resolution * np.hypot(dy, dx) / self.zeta)
        iy, ix = self._positions()
        ny_, nx_ = iy[:, None] + dy[None, :], ix[:, None] + dx[None, :]
        inside = (ny_ >= 0) & (ny_ < g.ny) & (nx_ >= 0) & (nx_ < g.nx)
        where = np.full(g.n, -1, dtype=np.int64)
        where[self.cells] = np.arange(self.cells.size)
        col = np.full(ny_.shape, -1, dtype=np.int64)
        col[inside] = where[ny_[inside] * g.nx + nx_[inside]]
        ok = col >= 0
        rows = np.broadcast_to(np.arange(self.cells.size)[:, None], ok.shape)[ok]
        vals = np.broadcast_to(weight[None, :], ok.shape)[ok]
        mat = sp.csr_array((vals, (rows, col[ok])), shape=self.shape)
        mat.sort_indices()
        return mat

    def _build_fft(self) -> None:
        g = self.grid
        self._fy = sfft.next_fast_len(2 * g.ny - 1, real=True)
        self._fx = sfft.next_fast_len(2 * g.nx - 1, real=True)
        dy = np.arange(self._fy)
        dy = np.abs(np.where(dy < g.ny, dy, dy - self._fy))
        dx = np.arange(self._fx)
        dx = np.abs(np.where(dx < g.nx, dx, dx - self._fx))
        # Offsets that wrap past ±(n−1) never meet a pair of grid cells: their value is unused.
        valid = (dy[:, None] < g.ny) & (dx[None, :] < g.nx)
        table = np.where(valid, np.exp(-g.resolution * np.hypot(dy[:, None], dx[None, :])
                                       / self.zeta), 0.0)
        # The kernel is even in δy and δx, so its spectrum is real: the imaginary part is
        # rounding noise and dropping it keeps the operator exactly symmetric.
        self._khat = np.ascontiguousarray(sfft.rfft2(table).real)

    def tosparse(self) -> sp.csr_array:
        """S as CSR: the truncated matrix for ``"sparse"``, the exact one otherwise."""
        if self._sparse is not None:
            return self._sparse.copy()
        return sp.csr_array(self.dense())

    # -- products --------------------------------------------------------------------------
    def _forward(self, x: np.ndarray) -> np.ndarray:
        return self.apply_rows(x[None, :])[0]

    def _adjoint(self, y: np.ndarray) -> np.ndarray:
        return self._forward(y)  # S is symmetric

    def apply(self, X: Any) -> np.ndarray:
        """S X for X of shape (n_c,) or (n_c, k) (each column a vector over ``cells``)."""
        arr = check_array("X", X)
        if arr.ndim not in (1, 2) or arr.shape[0] != self.shape[1]:
            fail("X", f"an array with {self.shape[1]} rows (one per cell)", arr)
        if arr.ndim == 1:
            return self.apply_rows(arr[None, :])[0]
        return self.apply_rows(arr.T).T

    def apply_rows(self, Xt: Any) -> np.ndarray:
        """(S Xtᵀ)ᵀ = Xt S for a batch of row vectors Xt, shape (k, n_c), dense or sparse.

        Returns a dense (k, n_c) array (for ``"sparse"`` with a sparse Xt use
        :meth:`tosparse` and a sparse product instead).
        """
        if sp.issparse(Xt):
            Xt = sp.csr_array(Xt)
        else:
            Xt = np.asarray(Xt, dtype=float)
        if Xt.ndim != 2 or Xt.shape[1] != self.shape[1]:
            fail("Xt", f"a (k, {self.shape[1]}) batch of row vectors", Xt)
        if self._dense is not None:
            out = Xt @ self._dense
            return np.asarray(out)
        if self._sparse is not None:
            out = Xt @ self._sparse  # S symmetric: Xt S = (S Xtᵀ)ᵀ
            return out.toarray() if sp.issparse(out) else np.asarray(out)
        return self._fft_rows(Xt)

    def _fft_rows(self, Xt: Any) -> np.ndarray:
        g = self.grid
        k = Xt.shape[0]
        out = np.empty((k, self.shape[1]))
        full = self.cells.size == g.n
        per_row = 16 * self._fy * (self._fx // 2 + 1)
        chunk = max(1, min(k, _FFT_CHUNK_BYTES // per_row))
        for s in range(0, k, chunk):
            block = Xt[s:s + chunk]
            block = block.toarray() if sp.issparse(block) else block
            c = block.shape[0]
            if full:
                img = block.reshape(c, g.ny, g.nx)
            else:
                img = np.zeros((c, g.n))
                img[:, self.cells] = block
                img = img.reshape(c, g.ny, g.nx)
            # Pruned 2-D transform: rfft along x with zero padding (n=fx), then the padded
            # transform along y; the inverse keeps only the first ny rows before the x-inverse.
            spec = sfft.rfft(img, n=self._fx, axis=2)
            spec = sfft.fft(spec, n=self._fy, axis=1, overwrite_x=True)
            spec *= self._khat
            back = sfft.ifft(spec, axis=1, overwrite_x=True)[:, :g.ny]
            res = sfft.irfft(back, n=self._fx, axis=2)[:, :, :g.nx]
            out[s:s + c] = res.reshape(c, g.n) if full else res.reshape(c, g.n)[:, self.cells]
        return out

    def restrict(self, cells: Any) -> Correlation:
        """S restricted to a subset of this operator's cells (flat grid indices or a mask).

        The representation (and truncation radius) is kept.
        """
        idx = _as_cells(self.grid, cells)
        if not np.all(np.isin(idx, self.cells)):
            fail("cells", "a subset of the operator's cells", cells)
        return Correlation(self.grid, self.zeta, idx, self.method, self.radius, self.bound)

    def __repr__(self) -> str:
        extra = ""
        if self.method == "sparse":
            extra = f", radius={self.radius:g}, bound={self.bound:.2e}"
        return (f"Correlation(grid={self.grid.shape}, zeta={self.zeta:g}, n={self.shape[0]}, "
                f"method={self.method!r}{extra})")


def correlation(
    grid: Any,
    zeta: float,
    *,
    cells: Any = None,
    method: str = "auto",
    tol: float = 0.0,
) -> Correlation:
    """The exponential correlation operator S of Sec. IV-A.

    Parameters
    ----------
    grid : Grid or (ny, nx)
        Cell centres ξ_k in metres from :meth:`Grid.centers`.
    zeta : float
        Correlation length ζ in metres, > 0.
    cells : bool mask (ny, nx) or int array, optional
        The cells S acts on (default all): S_{o,u} of the paper for the
        unknown cells.
    method : {"auto", "dense", "fft", "sparse"}
        Representation, see the module docstring.
    tol : float, default 0.0
        Allowed Gershgorin bound on ‖S − Ŝ‖₂ for ``"sparse"`` (and for
        ``"auto"`` to choose it).  With ``method="sparse"`` and ``tol=0`` the
        radius keeps every offset (exact, but not sparse).

    Returns
    -------
    Correlation

    Examples
    --------
    >>> S = correlation((3, 3), zeta=0.2, method="sparse", tol=1e-3)
    >>> S.radius, float(S.bound) < 1e-3
    (1.4142135623730951, True)
    >>> x = np.ones(9)
    >>> bool(np.allclose(correlation((3, 3), zeta=0.2, method="fft") @ x,
    ...                  correlation((3, 3), zeta=0.2, method="dense") @ x))
    True
    """
    g = as_grid(grid)
    z = _check_zeta(zeta)
    method = check_choice("method", method, METHODS)
    tol = check_scalar("tol", tol, low=0.0)
    idx = _as_cells(g, cells)
    radius, bound = np.inf, 0.0
    if method == "auto":
        method = "fft"
        if idx.size <= DENSE_MAX:
            method = "dense"
        elif tol > 0:
            r, b = truncation_radius(g, z, tol)
            reach = r / g.resolution
            dist, mult = _offset_weights(g)
            stencil = int(mult[dist <= reach * (1 + 1e-12)].sum())
            if stencil <= SPARSE_MAX_STENCIL:
                method, radius, bound = "sparse", r, b
    elif method == "sparse":
        radius, bound = truncation_radius(g, z, tol)
    return Correlation(g, z, idx, method, radius, bound)


class PriorCovariance(Operator):
    """R = (σσᵀ) ∘ S = diag(σ) S diag(σ) of Sec. IV-A as an operator.

    Use :func:`prior_cov`.  Shape and cell order are those of ``S``.

    Attributes
    ----------
    sigma : ndarray (n_c,)
        Prior standard deviations σ_k of the cells of S.
    S : Correlation
    """

    def __init__(self, sigma: np.ndarray, S: Correlation) -> None:
        self.sigma = sigma
        self.S = S
        self.shape = S.shape

    def _forward(self, x: np.ndarray) -> np.ndarray:
        return self.sigma * self.S._forward(self.sigma * x)

    def _adjoint(self, y: np.ndarray) -> np.ndarray:
        return self._forward(y)

    def apply(self, X: Any) -> np.ndarray:
        """R X for X of shape (n_c,) or (n_c, k)."""
        arr = check_array("X", X)
        if arr.ndim not in (1, 2) or arr.shape[0] != self.shape[1]:
            fail("X", f"an array with {self.shape[1]} rows (one per cell)", arr)
        s = self.sigma if arr.ndim == 1 else self.sigma[:, None]
        return s * self.S.apply(s * arr)

    def dense(self) -> np.ndarray:
        """The dense matrix (σσᵀ) ∘ S (small grids only)."""
        return np.outer(self.sigma, self.sigma) * self.S.dense()

    def tosparse(self) -> sp.csr_array:
        """R as CSR (truncated if S is)."""
        d = sp.diags_array(self.sigma)
        return sp.csr_array(d @ self.S.tosparse() @ d)


def prior_cov(sigma: Any, S: Correlation) -> PriorCovariance:
    """The prior covariance R = (σσᵀ) ∘ S of Sec. IV-A (σ over S's cells, or a full map).

    Parameters
    ----------
    sigma : float or array
        σ_k ≥ 0: a scalar, one value per cell of ``S`` or a full (ny, nx) map
        (then read at ``S.cells``).
    S : Correlation

    Examples
    --------
    >>> S = correlation((2, 2), zeta=1.0)
    >>> R = prior_cov(2.0, S)
    >>> bool(np.allclose(R.dense(), 4.0 * S.dense()))
    True
    """
    if not isinstance(S, Correlation):
        fail("S", "a seethrough.correlation.Correlation", S)
    n_c = S.shape[0]
    if np.ndim(sigma) == 0:
        s = np.full(n_c, check_scalar("sigma", sigma, low=0.0))
    else:
        arr = check_array("sigma", sigma)
        if arr.shape == S.grid.shape or arr.shape == (S.grid.n,):
            arr = arr.ravel()[S.cells]
        if arr.shape != (n_c,):
            fail("sigma", f"a scalar, {n_c} values (one per cell of S) or a {S.grid.shape} map",
                 arr)
        if (arr < 0).any():
            fail("sigma", "standard deviations >= 0", arr)
        s = arr.copy()
    return PriorCovariance(s, S)
