"""Forward differences and the total variation TV(f) of Eq. 16.

An image ``F`` is shaped ``(ny, nx)`` like every map (``F[iy, ix]`` is cell
``k = iy * nx + ix``).  Its discrete gradient is the pair

``Dx F``  forward differences along x (between neighbouring columns),
``Dy F``  forward differences along y (between neighbouring rows),

each shaped like ``F``.  What happens past the last column / row is the
``boundary`` convention:

``"periodic"``
    the paper's (and TVAL3's) wrap-around, *exactly as Eq. 16 prints it*:
    ``D_{h,i,j} = F_{i+1,j} - F_{i,j}`` for ``i < M`` and
    ``D_{h,M,j} = F_{M,j} - F_{1,j}``.  So the last difference is
    ``F_last - F_first``, the negative of the usual circular difference
    ``F_first - F_last``.  The sign does not matter to TV: the anisotropic
    term takes its absolute value and the isotropic term squares it.
``"neumann"``
    the difference past the last column (for ``Dx``) and past the last row
    (for ``Dy``) is 0 (PyLops / PyProximal's zero difference past the edge);
    every other difference is kept.

``cvxpy.tv`` crops the last row and column instead.  The isotropic Neumann
TV of ``F`` equals ``cvxpy.tv`` of ``F`` edge-padded by one row and one
column, ``numpy.pad(F, ((0, 1), (0, 1)), mode="edge")`` (tested).

Eq. 16 writes F as an M × N matrix with D_h along its first index and D_v
along its second; here the pair is named after the grid axis it runs along.
TV is symmetric in the two components, so the naming does not change it.

TV(f) = Σ_cells ‖(Dx F, Dy F)_cell‖ with the ℓ1 norm (``"anisotropic"``, the
paper's default) or the ℓ2 norm (``"isotropic"``).
"""

from __future__ import annotations

from typing import Any

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from seethrough.operators import difference_matrix

NORMS = ("anisotropic", "isotropic")
BOUNDARIES = ("periodic", "neumann")


def forward_differences(F: Any, *, boundary: str) -> tuple[Any, Any]:
    """The discrete gradient ``(Dx F, Dy F)`` of Eq. 16, each shaped like ``F``.

    Works on a numpy array and on a cvxpy expression alike, so the numbers
    evaluated in numpy and the constraints given to cvxpy come from one
    definition.

    Parameters
    ----------
    F : ndarray or cvxpy.Expression, shape (ny, nx)
        The image.
    boundary : {"periodic", "neumann"}
        Convention past the last column / row (see the module docstring).

    Returns
    -------
    dx, dy
        Differences along x (columns) and along y (rows).
    """
    symbolic = isinstance(F, cp.Expression)
    hstack, vstack = (cp.hstack, cp.vstack) if symbolic else (np.hstack, np.vstack)
    ny, nx = F.shape
    if boundary == "periodic":
        last_x = F[:, nx - 1 :] - F[:, :1]  # F_last - F_first, as Eq. 16 prints it
        last_y = F[ny - 1 :, :] - F[:1, :]
    else:  # neumann: nothing changes past the edge
        last_x = np.zeros((ny, 1))
        last_y = np.zeros((1, nx))
    # A grid one cell wide has no inner differences (and cvxpy dislikes empty slices).
    dx = hstack([F[:, 1:] - F[:, :-1], last_x]) if nx > 1 else last_x  # F[i, j+1] - F[i, j]
    dy = vstack([F[1:, :] - F[:-1, :], last_y]) if ny > 1 else last_y  # F[i+1, j] - F[i, j]
    return dx, dy


def sum_of_norms(dx: Any, dy: Any, *, norm: str) -> Any:
    """Σ_cells ‖(dx, dy)_cell‖ — ℓ1 (anisotropic) or ℓ2 (isotropic); Eq. 16.

    Works on numpy arrays (returns a float) and on cvxpy expressions (returns
    a convex expression).
    """
    if isinstance(dx, cp.Expression) or isinstance(dy, cp.Expression):
        if norm == "anisotropic":
            return cp.sum(cp.abs(dx)) + cp.sum(cp.abs(dy))
        pairs = cp.vstack([cp.vec(dx, order="C"), cp.vec(dy, order="C")])  # (2, n)
        return cp.sum(cp.norm(pairs, 2, axis=0))
    dx = np.asarray(dx, dtype=float)
    dy = np.asarray(dy, dtype=float)
    if norm == "anisotropic":
        return float(np.abs(dx).sum() + np.abs(dy).sum())
    return float(np.hypot(dx, dy).sum())


def tv_expression(F: Any, *, norm: str = "anisotropic", boundary: str = "periodic") -> Any:
    """TV(F) of Eq. 16 as a cvxpy expression (or a float for a numpy ``F``)."""
    dx, dy = forward_differences(F, boundary=boundary)
    return sum_of_norms(dx, dy, norm=norm)


def tv_value(X: Any, *, norm: str = "anisotropic", boundary: str = "periodic") -> float:
    """TV(X) of Eq. 16 for a numpy image ``X`` shaped (ny, nx)."""
    X = np.asarray(X, dtype=float)
    if X.ndim != 2:
        msg = f"X: expected a 2-D image (ny, nx), got an array of shape {X.shape}"
        raise ValueError(msg)
    return float(tv_expression(X, norm=norm, boundary=boundary))


def difference_matrices(
    shape: tuple[int, int], *, boundary: str
) -> tuple[sp.csr_array, sp.csr_array]:
    """Sparse ``(Dx, Dy)``, each (n, n), acting on ``f = F.ravel()`` (cell order k).

    ``(Dx @ F.ravel()).reshape(ny, nx)`` equals ``forward_differences(F)[0]``.
    With row-major order k = iy*nx + ix, Dx = I_ny ⊗ d_nx and Dy = d_ny ⊗ I_nx
    where d is the 1-D difference matrix.  Used for adjoints (Dᵀp) in the
    certificates.
    """
    ny, nx = shape
    dx = sp.kron(sp.eye_array(ny), difference_matrix(nx, boundary), format="csr")
    dy = sp.kron(difference_matrix(ny, boundary), sp.eye_array(nx), format="csr")
    return sp.csr_array(dx), sp.csr_array(dy)
