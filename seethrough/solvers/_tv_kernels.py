"""Grid kernels of the fast TV solver: differences, Laplacian solves, shrinkage.

Private helpers of :mod:`seethrough.solvers.tv`.  They act on 2-D arrays
``(ny, nx)`` (maps) and stacked gradients ``(2, ny, nx)`` (``[Dh f, Dv f]``)
with the conventions of :mod:`seethrough.operators` (Eq. 16 as printed for
``"periodic"``).
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np
import scipy.fft as sfft
import scipy.sparse as sp

from seethrough.operators import laplacian_eigenvalues


def grad(f: np.ndarray, periodic: bool, out: np.ndarray | None = None) -> np.ndarray:
    """``[Dh f, Dv f]`` of Eq. 16 as a ``(2, ny, nx)`` array."""
    ny, nx = f.shape
    g = np.empty((2, ny, nx)) if out is None else out
    np.subtract(f[:, 1:], f[:, :-1], out=g[0, :, :-1])
    np.subtract(f[1:, :], f[:-1, :], out=g[1, :-1, :])
    if periodic:
        np.subtract(f[:, -1], f[:, 0], out=g[0, :, -1])
        np.subtract(f[-1, :], f[0, :], out=g[1, -1, :])
    else:
        g[0, :, -1] = 0.0
        g[1, -1, :] = 0.0
    return g


def grad_adjoint(g: np.ndarray, periodic: bool) -> np.ndarray:
    """``Dhᵀ g[0] + Dvᵀ g[1]`` (minus the divergence), shape ``(ny, nx)``."""
    gh, gv = g[0], g[1]
    ny, nx = gh.shape
    out = np.zeros((ny, nx))
    if nx > 1:
        out[:, 1:-1] += gh[:, :-2] - gh[:, 1:-1]
        if periodic:
            out[:, 0] -= gh[:, 0] + gh[:, -1]
            out[:, -1] += gh[:, -2] + gh[:, -1]
        else:
            out[:, 0] -= gh[:, 0]
            out[:, -1] += gh[:, -2]
    if ny > 1:
        out[1:-1, :] += gv[:-2, :] - gv[1:-1, :]
        if periodic:
            out[0, :] -= gv[0, :] + gv[-1, :]
            out[-1, :] += gv[-2, :] + gv[-1, :]
        else:
            out[0, :] -= gv[0, :]
            out[-1, :] += gv[-2, :]
    return out


def _direct_transforms() -> tuple[Any, Any, Any] | None:
    """pocketfft's unnormalised r2c / c2r / dct, called without scipy.fft's wrappers.

    The wrappers' argument handling costs about as much as the transform itself on
    the maps of this toolkit (measured at 64²: a forward and inverse real FFT took
    0.19 ms direct against 0.29 ms through ``scipy.fft``).  The module is
    scipy's private binding: it is used only if it imports and reproduces the public
    transforms on a test array (checked once, at import); otherwise ``None``.
    """
    try:
        from scipy.fft._pocketfft import pypocketfft as pfft

        x = np.random.default_rng(0).standard_normal((3, 5))
        ok = (np.allclose(pfft.r2c(x, (0, 1), True, 0, None, 1), sfft.rfft2(x),
                          rtol=1e-12, atol=1e-12)
              and np.allclose(pfft.c2r(sfft.rfft2(x), (0, 1), 5, False, 0, None, 1),
                              x * x.size, rtol=1e-12, atol=1e-12)
              and np.allclose(pfft.dct(x, 2, (0, 1), 0, None, 1), sfft.dctn(x, type=2),
                              rtol=1e-12, atol=1e-12)
              and np.allclose(pfft.dct(x, 3, (0, 1), 0, None, 1), sfft.dctn(x, type=3),
                              rtol=1e-12, atol=1e-12))
    except Exception:  # noqa: BLE001 - any failure of a private API means: do not use it
        return None
    return (pfft.r2c, pfft.c2r, pfft.dct) if ok else None


_DIRECT = _direct_transforms()


class LaplacianSolver:
    """Solve ``(rho DᵀD + c I) f = r`` on the full grid in O(n log n).

    ``DᵀD`` is diagonalised by the real 2-D FFT (periodic) or the DCT-II
    (neumann); see :func:`seethrough.operators.laplacian_eigenvalues`.
    With ``c = 0`` the constant mode (eigenvalue 0) is projected out, which
    gives the minimum-norm solution of the singular system.

    The transforms are unnormalised (r2c then c2r, or DCT-II then DCT-III):
    their round trip multiplies by ``scale`` (ny·nx, or 4·ny·nx for the DCT),
    which is divided out with the eigenvalues, in one pass.
    """

    def __init__(self, shape: tuple[int, int], periodic: bool, *,
                 direct: bool | None = None) -> None:
        self.shape = shape
        self.periodic = periodic
        lam = laplacian_eigenvalues(shape, "periodic" if periodic else "neumann")
        self.lam = lam[:, : shape[1] // 2 + 1] if periodic else lam
        self.scale = float(shape[0] * shape[1] * (1 if periodic else 4))
        self.direct = _DIRECT if direct is None or direct else None
        self._lam_pinv: np.ndarray | None = None

    # The transforms act on the last two axes, so that a stack of maps is one call.
    def _fwd(self, r: np.ndarray) -> np.ndarray:
        axes = (r.ndim - 2, r.ndim - 1)
        if self.direct is not None:
            r2c, _, dct = self.direct
            r = np.asarray(r, dtype=float)
            return r2c(r, axes, True, 0, None, 1) if self.periodic else dct(r, 2, axes, 0,
                                                                             None, 1)
        if self.periodic:
            return sfft.rfft2(r, axes=axes)
        return sfft.dctn(r, type=2, axes=axes)

    def _inv(self, rh: np.ndarray) -> np.ndarray:
        """The unnormalised inverse: ``_inv(_fwd(r)) == scale · r``."""
        axes = (rh.ndim - 2, rh.ndim - 1)
        if self.direct is not None:
            _, c2r, dct = self.direct
            return (c2r(rh, axes, self.shape[1], False, 0, None, 1) if self.periodic
                    else dct(rh, 3, axes, 0, None, 1))
        if self.periodic:
            return sfft.irfft2(rh, s=self.shape, axes=axes, norm="forward")
        return sfft.dctn(rh, type=3, axes=axes)

    def pinv(self, r: np.ndarray) -> np.ndarray:
        """``(DᵀD)⁺ r`` for a map ``(ny, nx)`` or a stack of maps ``(k, ny, nx)``."""
        if self._lam_pinv is None:
            inv = np.zeros_like(self.lam)
            np.divide(1.0 / self.scale, self.lam, out=inv, where=self.lam > 0)
            inv[0, 0] = 0.0  # the constant mode, the null space
            self._lam_pinv = inv
        rh = self._fwd(r)
        rh *= self._lam_pinv
        return self._inv(rh)

    def solve(self, r: np.ndarray, rho: float, c: float) -> np.ndarray:
        denom = (rho * self.scale) * self.lam + c * self.scale
        rh = self._fwd(r)
        if c == 0.0:
            denom[0, 0] = np.inf
        rh /= denom
        return self._inv(rh)


def shrink_aniso(x: np.ndarray, t: float) -> np.ndarray:
    """Soft threshold ``sign(x) max(|x| - t, 0)`` (prox of ``t‖·‖₁``)."""
    return np.sign(x) * np.maximum(np.abs(x) - t, 0.0)


def shrink_iso(x: np.ndarray, t: float) -> np.ndarray:
    """Group soft threshold per cell (prox of ``t Σ_cells ‖(gh, gv)‖₂``), x is (2, ny, nx)."""
    mag = np.hypot(x[0], x[1])
    scale = np.maximum(mag - t, 0.0)
    np.divide(scale, mag, out=scale, where=mag > 0)
    return x * scale


def tv_value(g: np.ndarray, isotropic: bool) -> float:
    """TV of Eq. 16 from the stacked gradient ``g`` (2, ny, nx)."""
    if isotropic:
        return float(np.hypot(g[0], g[1]).sum())
    return float(np.abs(g).sum())


# ---------------------------------------------------------------------------
# Fused ADMM sweeps.  One pass over the grid replaces a dozen numpy calls per
# iteration (measured at 64²: the numpy calls cost about half of an iteration).
# They compute exactly the updates written out in ``seethrough.solvers.tv``.


@numba.njit(cache=True, nogil=True, inline="always")
def _adjoint_at(g, i, j, ny, nx, periodic):  # pragma: no cover - compiled
    """``(Dhᵀ g[0] + Dvᵀ g[1])[i, j]`` for the differences of :func:`grad`.

    The periodic wrap difference is ``f[:, -1] − f[:, 0]`` (Eq. 16 as printed),
    so both end cells take it with the sign of the last column / row.
    """
    if 0 < j < nx - 1 and 0 < i < ny - 1:
        return g[0, i, j - 1] - g[0, i, j] + g[1, i - 1, j] - g[1, i, j]
    out = 0.0
    if nx > 1:
        if j == nx - 1:
            out += g[0, i, j - 1]
            if periodic:
                out += g[0, i, j]
        elif j == 0:
            out -= g[0, i, 0]
            if periodic:
                out -= g[0, i, nx - 1]
        else:
            out += g[0, i, j - 1] - g[0, i, j]
    if ny > 1:
        if i == ny - 1:
            out += g[1, i - 1, j]
            if periodic:
                out += g[1, i, j]
        elif i == 0:
            out -= g[1, 0, j]
            if periodic:
                out -= g[1, ny - 1, j]
        else:
            out += g[1, i - 1, j] - g[1, i, j]
    return out


@numba.njit(cache=True, nogil=True, inline="always")
def _forward_at(f, i, j, ny, nx, periodic):  # pragma: no cover - compiled
    """``(Dh f, Dv f)`` at cell ``(i, j)`` (:func:`grad`: Eq. 16 as printed when periodic)."""
    fij = f[i, j]
    if j < nx - 1:
        g0 = f[i, j + 1] - fij
    elif periodic:
        g0 = fij - f[i, 0]
    else:
        g0 = 0.0
    if i < ny - 1:
        g1 = f[i + 1, j] - fij
    elif periodic:
        g1 = fij - f[0, j]
    else:
        g1 = 0.0
    return g0, g1


@numba.njit(cache=True, nogil=True)
def fused_w_step(f, w, uw, v, uv, qv, dw, inv_rho, relax, periodic,
                 isotropic):  # pragma: no cover - compiled
    """The TV block of one ADMM iteration, in place.

    With ``g = D f``: ``gr = relax g + (1 − relax) w``, ``w ← shrink(gr + uw,
    1/ρ)``, ``uw ← uw + gr − w``, ``dw = w_new − w_old`` and
    ``qv = relax f + (1 − relax) v + uv`` (the point the data step projects).
    Returns ``(‖g − w‖², TV(g), ‖g‖²)``.
    """
    ny, nx = f.shape
    keep = 1.0 - relax
    s_gw = 0.0
    tv = 0.0
    s_g = 0.0
    for i in range(ny):
        for j in range(nx):
            fij = f[i, j]
            g0, g1 = _forward_at(f, i, j, ny, nx, periodic)
            s_g += g0 * g0 + g1 * g1
            w0 = w[0, i, j]
            w1 = w[1, i, j]
            r0 = relax * g0 + keep * w0
            r1 = relax * g1 + keep * w1
            x0 = r0 + uw[0, i, j]
            x1 = r1 + uw[1, i, j]
            if isotropic:
                tv += math.sqrt(g0 * g0 + g1 * g1)
                mag = math.sqrt(x0 * x0 + x1 * x1)
                scale = 0.0
                if mag > inv_rho:
                    scale = (mag - inv_rho) / mag
                n0 = x0 * scale
                n1 = x1 * scale
            else:
                tv += abs(g0) + abs(g1)
                n0 = 0.0
                if x0 > inv_rho:
                    n0 = x0 - inv_rho
                elif x0 < -inv_rho:
                    n0 = x0 + inv_rho
                n1 = 0.0
                if x1 > inv_rho:
                    n1 = x1 - inv_rho
                elif x1 < -inv_rho:
                    n1 = x1 + inv_rho
            dw[0, i, j] = n0 - w0
            dw[1, i, j] = n1 - w1
            uw[0, i, j] += r0 - n0
            uw[1, i, j] += r1 - n1
            w[0, i, j] = n0
            w[1, i, j] = n1
            s_gw += (g0 - n0) ** 2 + (g1 - n1) ** 2
            qv[i, j] = relax * fij + keep * v[i, j] + uv[i, j]
    return s_gw, tv, s_g


@numba.njit(cache=True, nogil=True, inline="always")
def _v_cell(i, j, adj_dw, adj_a, f, v_old, v_new, uv, extra_dual, extra_rhs, rhs, rho,
            sigma, relax, keep):  # pragma: no cover - compiled
    """One cell of :func:`fused_v_step`, given (Dᵀdw)_ij and (Dᵀ(w − uw))_ij."""
    vn = v_new[i, j]
    vo = v_old[i, j]
    u = uv[i, j] + relax * f[i, j] + keep * vo - vn
    uv[i, j] = u
    d = rho * adj_dw + sigma * (vn - vo) + extra_dual[i, j]
    rhs[i, j] = rho * adj_a + sigma * (vn - u) + extra_rhs[i, j]
    return (f[i, j] - vn) ** 2, d * d


@numba.njit(cache=True, nogil=True)
def fused_v_step(f, v_old, v_new, uv, dw, w, uw, extra_dual, extra_rhs, rhs, rho, sigma,
                 relax, periodic):  # pragma: no cover - compiled
    """The data block's dual update, the residuals and the next f-step right-hand side.

    ``uv ← uv + relax f + (1 − relax) v_old − v_new``; the dual residual
    ``ρ Dᵀ dw + σ (v_new − v_old) + extra_dual`` and the next right-hand side
    ``rhs = ρ Dᵀ(w − uw) + σ (v_new − uv) + extra_rhs`` (``extra_*`` carry the
    ``p ≥ 0`` split when there is one).  Returns ``(‖f − v_new‖², ‖dual‖²)``.

    Interior cells take a branch-free path (the adjoint of the forward
    differences is two differences there); the border uses :func:`_adjoint_at`
    (measured at 64²: 0.13 ms a call with the general adjoint on every cell).
    """
    ny, nx = f.shape
    keep = 1.0 - relax
    s_fv = 0.0
    s_d = 0.0
    for i in range(1, ny - 1):
        for j in range(1, nx - 1):
            adj_dw = dw[0, i, j - 1] - dw[0, i, j] + dw[1, i - 1, j] - dw[1, i, j]
            adj_a = (w[0, i, j - 1] - uw[0, i, j - 1] - w[0, i, j] + uw[0, i, j]
                     + w[1, i - 1, j] - uw[1, i - 1, j] - w[1, i, j] + uw[1, i, j])
            a, b = _v_cell(i, j, adj_dw, adj_a, f, v_old, v_new, uv, extra_dual, extra_rhs,
                           rhs, rho, sigma, relax, keep)
            s_fv += a
            s_d += b
    for i in range(ny):
        # Border cells only: the whole first and last rows, the two end cells of the others.
        step = 1 if i == 0 or i == ny - 1 else max(nx - 1, 1)
        for j in range(0, nx, step):
            adj_dw = _adjoint_at(dw, i, j, ny, nx, periodic)
            adj_a = _adjoint_at(w, i, j, ny, nx, periodic) - _adjoint_at(uw, i, j, ny, nx,
                                                                          periodic)
            a, b = _v_cell(i, j, adj_dw, adj_a, f, v_old, v_new, uv, extra_dual, extra_rhs,
                           rhs, rho, sigma, relax, keep)
            s_fv += a
            s_d += b
    return s_fv, s_d


def _gram_lower_body(ptr, ind, val, t_ptr, t_ind, t_val, out):  # pragma: no cover - compiled
    m = ptr.size - 1
    for i in numba.prange(m):
        for s in range(ptr[i], ptr[i + 1]):
            k = ind[s]
            a = val[s]
            for t in range(t_ptr[k], t_ptr[k + 1]):
                j = t_ind[t]
                if j > i:
                    break  # rows of a column are sorted: the rest is the upper triangle
                out[i, j] += a * t_val[t]


# Two builds of one loop: waking numba's thread pool costs ~10 ms per call, more than
# the whole product at 64² (measured: 10.6 ms parallel against 1-2 ms serial for 614
# rays); from PARALLEL_GRAM_ROWS rays the threads pay.
_gram_lower_serial = numba.njit(cache=True, nogil=True)(_gram_lower_body)
_gram_lower_parallel = numba.njit(cache=True, nogil=True, parallel=True)(_gram_lower_body)
PARALLEL_GRAM_ROWS = 2000


def ray_gram(A) -> np.ndarray:
    """The lower triangle of ``A Aᵀ`` (dense m × m, zeros above the diagonal) of a ray matrix.

    Computed from the rays that share each cell: work Σ_cells (rays through
    the cell)², memory one dense m × m array, where scipy's sparse product
    builds a nearly dense sparse matrix first.  LAPACK's Cholesky routines
    read only this triangle.
    """
    A = sp.csr_array(A)
    A.sort_indices()
    At = sp.csr_array(A.T)
    At.sort_indices()
    m = A.shape[0]
    out = np.zeros((m, m))
    parts = [np.ascontiguousarray(x, dtype=dt) for x, dt in (
        (A.indptr, np.int64), (A.indices, np.int64), (A.data, np.float64),
        (At.indptr, np.int64), (At.indices, np.int64), (At.data, np.float64))]
    (_gram_lower_parallel if m >= PARALLEL_GRAM_ROWS else _gram_lower_serial)(*parts, out)
    return out


# ---------------------------------------------------------------------------
# Fused sweeps of the dual-field FISTA (``seethrough.solvers._tv_dual``): the
# numpy version spent about two thirds of a step in a dozen array calls
# (measured at 64²: 0.56 ms a step, of which the Gram solve and the two sparse
# products take under 0.2 ms).


@numba.njit(cache=True, nogil=True)
def adjoint_into(g, periodic, out):  # pragma: no cover - compiled
    """``out ← Dhᵀ g[0] + Dvᵀ g[1]`` (:func:`grad_adjoint`) in one pass; ``out`` (ny, nx)."""
    ny, nx = out.shape
    for i in range(1, ny - 1):
        for j in range(1, nx - 1):
            out[i, j] = g[0, i, j - 1] - g[0, i, j] + g[1, i - 1, j] - g[1, i, j]
    for i in range(ny):
        step = 1 if i == 0 or i == ny - 1 else max(nx - 1, 1)
        for j in range(0, nx, step):
            out[i, j] = _adjoint_at(g, i, j, ny, nx, periodic)


@numba.njit(cache=True, nogil=True)
def dual_field_step(zk, z, r, free, fixed, step, beta, periodic,
                    isotropic):  # pragma: no cover - compiled
    """One projected-gradient step with momentum of the dual-field FISTA, in place.

    ``z_new = Π(zk − step · D r)`` with Π the projection onto the unit disc per
    cell (isotropic) or the box per difference (anisotropic) where ``free``, and
    ``fixed`` elsewhere; then ``zk ← z_new + beta (z_new − z)`` and ``z ← z_new``.
    """
    ny, nx = r.shape
    for i in range(ny):
        for j in range(nx):
            g0, g1 = _forward_at(r, i, j, ny, nx, periodic)
            c0 = zk[0, i, j] - step * g0
            c1 = zk[1, i, j] - step * g1
            if isotropic:
                if free[0, i, j]:
                    mag = math.sqrt(c0 * c0 + c1 * c1)  # about 1: no overflow to guard
                    if mag > 1.0:
                        n0 = c0 / mag
                        n1 = c1 / mag
                    else:
                        n0 = c0
                        n1 = c1
                else:
                    n0 = fixed[0, i, j]
                    n1 = fixed[1, i, j]
            else:
                n0 = min(max(c0, -1.0), 1.0) if free[0, i, j] else fixed[0, i, j]
                n1 = min(max(c1, -1.0), 1.0) if free[1, i, j] else fixed[1, i, j]
            zk[0, i, j] = n0 + beta * (n0 - z[0, i, j])
            zk[1, i, j] = n1 + beta * (n1 - z[1, i, j])
            z[0, i, j] = n0
            z[1, i, j] = n1
