"""Grid kernels of the fast TV solver: differences, Laplacian solves, shrinkage.

Private helpers of :mod:`seethrough.solvers.tv`.  They act on 2-D arrays
``(ny, nx)`` (maps) and stacked gradients ``(2, ny, nx)`` (``[Dh f, Dv f]``)
with the conventions of :mod:`seethrough.operators` (Eq. 16 as printed for
``"periodic"``).
"""

from __future__ import annotations

import numpy as np
import scipy.fft as sfft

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


class LaplacianSolver:
    """Solve ``(rho DᵀD + c I) f = r`` on the full grid in O(n log n).

    ``DᵀD`` is diagonalised by the real 2-D FFT (periodic) or the DCT-II
    (neumann); see :func:`seethrough.operators.laplacian_eigenvalues`.
    With ``c = 0`` the constant mode (eigenvalue 0) is projected out, which
    gives the minimum-norm solution of the singular system.
    """

    def __init__(self, shape: tuple[int, int], periodic: bool) -> None:
        self.shape = shape
        self.periodic = periodic
        lam = laplacian_eigenvalues(shape, "periodic" if periodic else "neumann")
        self.lam = lam[:, : shape[1] // 2 + 1] if periodic else lam

    def _fwd(self, r: np.ndarray) -> np.ndarray:
        if self.periodic:
            return sfft.rfft2(r)
        return sfft.dctn(r, type=2, norm="ortho")

    def _inv(self, rh: np.ndarray) -> np.ndarray:
        if self.periodic:
            return sfft.irfft2(rh, s=self.shape)
        return sfft.idctn(rh, type=2, norm="ortho")

    def solve(self, r: np.ndarray, rho: float, c: float) -> np.ndarray:
        denom = rho * self.lam + c
        rh = self._fwd(r)
        if c == 0.0:
            denom = denom.copy()
            denom[0, 0] = np.inf
        return self._inv(rh / denom)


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
