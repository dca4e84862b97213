"""Linear operators of the TV problem (Eq. 16-18 of the paper), PyLops style.

Every operator is an object that knows its ``shape`` (rows, columns), its
forward product :meth:`Operator.forward` and its adjoint
:meth:`Operator.adjoint`, and can be turned into a scipy sparse matrix
(:meth:`Operator.tosparse`) or a :class:`scipy.sparse.linalg.LinearOperator`
(:meth:`Operator.aslinearoperator`).  Vectors are flat, in the grid's cell
order ``k = iy * nx + ix`` (see :mod:`seethrough.grid`).

``Dh``, ``Dv``   forward differences along x (columns) and y (rows), Eq. 16
``Gradient``     the stacked pair ``[Dh; Dv]`` (adjoint = minus the divergence)
``Restriction``  keep the cells outside a ``zero`` mask / embed them back
``dottest``      the dot-product test ``(A u)·v == u·(Aᵀ v)``

Boundaries
----------
``"periodic"``
    wrap-around, exactly as Eq. 16 prints it: the last difference is taken
    with the first column (row) as ``F[:, -1] - F[:, 0]`` (``F_M - F_1``), the
    negative of the circular difference ``F[:, 0] - F[:, -1]`` of TVAL3; the
    sign changes no norm and hence no TV value.  ``D = S C`` with ``C``
    circulant and ``S`` a diagonal of ±1, so ``DᵀD = CᵀC`` is diagonalised by
    the 2-D FFT.
``"neumann"``
    the difference past the last column (row) is zero (PyLops' and
    PyProximal's convention); ``DᵀD`` is diagonalised by the DCT-II.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from seethrough._validation import (
    check_array,
    check_choice,
    check_mask,
    check_scalar,
    check_shape,
    fail,
)

BOUNDARIES = ("periodic", "neumann")

__all__ = [
    "BOUNDARIES",
    "Operator",
    "Dh",
    "Dv",
    "Gradient",
    "Restriction",
    "MatrixOperator",
    "difference_matrix",
    "laplacian_eigenvalues",
    "dottest",
]


def _check_shape(shape: Any) -> tuple[int, int]:
    return check_shape("shape", shape)


class Operator:
    """Base class: a linear map ``R^shape[1] -> R^shape[0]``.

    Subclasses implement ``_forward`` and ``_adjoint`` on flat float arrays;
    the public methods check the length of their argument.
    ``op @ x`` applies the operator, ``op.T`` is the adjoint operator and
    ``op1 @ op2`` the composition.
    """

    shape: tuple[int, int]

    def forward(self, x: Any) -> np.ndarray:
        """``A x`` for a vector of length ``shape[1]``."""
        return self._forward(self._check_in(x, self.shape[1], "x"))

    def adjoint(self, y: Any) -> np.ndarray:
        """``Aᵀ y`` for a vector of length ``shape[0]``."""
        return self._adjoint(self._check_in(y, self.shape[0], "y"))

    # -- to be provided by subclasses ---------------------------------------
    def _forward(self, x: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def _adjoint(self, y: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def tosparse(self) -> sp.csr_array:
        """The operator as a CSR sparse matrix (default: apply to the identity)."""
        eye = np.eye(self.shape[1])
        cols = [self._forward(eye[:, j]) for j in range(self.shape[1])]
        return sp.csr_array(np.column_stack(cols) if cols else np.zeros(self.shape))

    # -- conveniences ---------------------------------------------------------
    @staticmethod
    def _check_in(x: Any, n: int, name: str) -> np.ndarray:
        arr = np.asarray(x, dtype=float)
        if arr.ndim != 1:
            arr = arr.ravel() if arr.size == n else arr
        if arr.ndim != 1 or arr.shape[0] != n:
            msg = f"{name}: expected a vector of length {n}, got array of shape {arr.shape}"
            raise ValueError(msg)
        return arr

    def todense(self) -> np.ndarray:
        """The operator as a dense array."""
        return self.tosparse().toarray()

    def aslinearoperator(self) -> spla.LinearOperator:
        """A :class:`scipy.sparse.linalg.LinearOperator` with the same products."""
        return spla.LinearOperator(
            self.shape, matvec=self._forward, rmatvec=self._adjoint, dtype=float
        )

    @property
    def T(self) -> Operator:  # noqa: N802 - the usual name of the transpose
        """The adjoint operator."""
        return _Adjoint(self)

    def __matmul__(self, other: Any) -> Any:
        if isinstance(other, Operator):
            return _Product(self, other)
        return self.forward(other)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(shape={self.shape})"


class _Adjoint(Operator):
    def __init__(self, op: Operator) -> None:
        self.op = op
        self.shape = (op.shape[1], op.shape[0])

    def _forward(self, x: np.ndarray) -> np.ndarray:
        return self.op._adjoint(x)

    def _adjoint(self, y: np.ndarray) -> np.ndarray:
        return self.op._forward(y)

    def tosparse(self) -> sp.csr_array:
        return sp.csr_array(self.op.tosparse().T)


class _Product(Operator):
    def __init__(self, left: Operator, right: Operator) -> None:
        if left.shape[1] != right.shape[0]:
            msg = (
                f"Dimension mismatch: left operator has {left.shape[1]} columns, "
                f"right operator has {right.shape[0]} rows"
            )
            raise ValueError(msg)
        self.left, self.right = left, right
        self.shape = (left.shape[0], right.shape[1])

    def _forward(self, x: np.ndarray) -> np.ndarray:
        return self.left._forward(self.right._forward(x))

    def _adjoint(self, y: np.ndarray) -> np.ndarray:
        return self.right._adjoint(self.left._adjoint(y))

    def tosparse(self) -> sp.csr_array:
        return sp.csr_array(self.left.tosparse() @ self.right.tosparse())


class MatrixOperator(Operator):
    """Wrap a dense or sparse matrix (e.g. the ray matrix Φ) as an :class:`Operator`."""

    def __init__(self, matrix: Any) -> None:
        if sp.issparse(matrix):
            self.matrix = sp.csr_array(matrix, dtype=float)
        else:
            self.matrix = sp.csr_array(check_array("matrix", matrix, ndim=2))
        self.shape = (int(self.matrix.shape[0]), int(self.matrix.shape[1]))
        self._mt = sp.csr_array(self.matrix.T)

    def _forward(self, x: np.ndarray) -> np.ndarray:
        return self.matrix @ x

    def _adjoint(self, y: np.ndarray) -> np.ndarray:
        return self._mt @ y

    def tosparse(self) -> sp.csr_array:
        return self.matrix.copy()


def _diff(f: np.ndarray, axis: int, periodic: bool) -> np.ndarray:
    out = np.empty_like(f)
    if axis == 1:
        out[:, :-1] = f[:, 1:] - f[:, :-1]
        out[:, -1] = (f[:, -1] - f[:, 0]) if periodic else 0.0
    else:
        out[:-1, :] = f[1:, :] - f[:-1, :]
        out[-1, :] = (f[-1, :] - f[0, :]) if periodic else 0.0
    return out


def _diff_adjoint(g: np.ndarray, axis: int, periodic: bool) -> np.ndarray:
    # Transpose of the forward difference: minus the backward difference
    # (minus a divergence), with the matching boundary rule.
    out = np.empty_like(g)
    if periodic:
        # Rows i < L-1 are e_{i+1} - e_i; the last row is e_{L-1} - e_0 (Eq. 16 as printed).
        if g.shape[axis] == 1:
            return np.zeros_like(g)
        if axis == 1:
            out[:, 1:-1] = g[:, :-2] - g[:, 1:-1]
            out[:, 0] = -g[:, 0] - g[:, -1]
            out[:, -1] = g[:, -2] + g[:, -1]
        else:
            out[1:-1, :] = g[:-2, :] - g[1:-1, :]
            out[0, :] = -g[0, :] - g[-1, :]
            out[-1, :] = g[-2, :] + g[-1, :]
        return out
    if axis == 1:
        if g.shape[1] == 1:
            return np.zeros_like(g)
        out[:, 0] = -g[:, 0]
        out[:, 1:-1] = g[:, :-2] - g[:, 1:-1]
        out[:, -1] = g[:, -2]
    else:
        if g.shape[0] == 1:
            return np.zeros_like(g)
        out[0, :] = -g[0, :]
        out[1:-1, :] = g[:-2, :] - g[1:-1, :]
        out[-1, :] = g[-2, :]
    return out


def difference_matrix(length: int, boundary: str = "periodic") -> sp.csr_array:
    """The 1-D forward-difference matrix of size ``length``.

    Row ``i`` is ``e_{i+1} - e_i``; the last row is ``e_{L-1} - e_0``
    (``"periodic"``, Eq. 16 as printed) or zero (``"neumann"``).
    """
    length = check_scalar("length", length, low=1, integer=True)
    check_choice("boundary", boundary, BOUNDARIES)
    i = np.arange(length - 1)
    rows = np.concatenate([i, i])
    cols = np.concatenate([i + 1, i])
    vals = np.concatenate([np.ones(length - 1), -np.ones(length - 1)])
    if boundary == "periodic" and length > 1:
        rows = np.concatenate([rows, [length - 1, length - 1]])
        cols = np.concatenate([cols, [length - 1, 0]])
        vals = np.concatenate([vals, [1.0, -1.0]])
    return sp.csr_array((vals, (rows, cols)), shape=(length, length))


class _Difference(Operator):
    axis: int

    def __init__(self, shape: Any, boundary: str = "periodic") -> None:
        self.grid_shape = _check_shape(shape)
        self.boundary = check_choice("boundary", boundary, BOUNDARIES)
        n = self.grid_shape[0] * self.grid_shape[1]
        self.shape = (n, n)
        self._periodic = boundary == "periodic"

    def _forward(self, x: np.ndarray) -> np.ndarray:
        f = x.reshape(self.grid_shape)
        return _diff(f, self.axis, self._periodic).ravel()

    def _adjoint(self, y: np.ndarray) -> np.ndarray:
        g = y.reshape(self.grid_shape)
        return _diff_adjoint(g, self.axis, self._periodic).ravel()

    def tosparse(self) -> sp.csr_array:
        ny, nx = self.grid_shape
        if self.axis == 1:
            mat = sp.kron(sp.eye_array(ny), difference_matrix(nx, self.boundary))
        else:
            mat = sp.kron(difference_matrix(ny, self.boundary), sp.eye_array(nx))
        return sp.csr_array(mat)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(shape={self.grid_shape}, boundary={self.boundary!r})"


class Dh(_Difference):
    """Forward difference along x (columns): ``(Dh f)[iy, ix] = F[iy, ix+1] - F[iy, ix]``.

    ``D_h`` of Eq. 16.  Parameters: ``shape`` = grid ``(ny, nx)``,
    ``boundary`` in :data:`BOUNDARIES`.  Square, ``(n, n)`` with ``n = ny*nx``.
    """

    axis = 1


class Dv(_Difference):
    """Forward difference along y (rows): ``(Dv f)[iy, ix] = F[iy+1, ix] - F[iy, ix]``.

    ``D_v`` of Eq. 16.  Parameters as :class:`Dh`.
    """

    axis = 0


class Gradient(Operator):
    """The stacked differences ``[Dh; Dv]``, shape ``(2n, n)``.

    Rows ``0..n-1`` hold ``Dh f``, rows ``n..2n-1`` hold ``Dv f``; cell ``k``'s
    pair ``D_k(f)`` of Eq. 16 is ``(g[k], g[n + k])``.  The adjoint is minus
    the discrete divergence.
    """

    def __init__(self, shape: Any, boundary: str = "periodic") -> None:
        self.dh = Dh(shape, boundary)
        self.dv = Dv(shape, boundary)
        self.grid_shape = self.dh.grid_shape
        self.boundary = boundary
        n = self.dh.shape[0]
        self.shape = (2 * n, n)

    def _forward(self, x: np.ndarray) -> np.ndarray:
        return np.concatenate([self.dh._forward(x), self.dv._forward(x)])

    def _adjoint(self, y: np.ndarray) -> np.ndarray:
        n = self.shape[1]
        return self.dh._adjoint(y[:n]) + self.dv._adjoint(y[n:])

    def tosparse(self) -> sp.csr_array:
        return sp.csr_array(sp.vstack([self.dh.tosparse(), self.dv.tosparse()]))

    def __repr__(self) -> str:
        return f"Gradient(shape={self.grid_shape}, boundary={self.boundary!r})"


class Restriction(Operator):
    """Keep the cells outside the ``zero`` mask (Eq. 18's fixed cells eliminated).

    ``forward`` maps a full map (length ``n``) to its unknown cells (length
    ``n_u``, in cell order); ``adjoint`` embeds unknowns back into a full map
    with zeros in the ``zero`` cells.  Shape ``(n_u, n)``.

    Parameters
    ----------
    zero : array_like of bool, shape (ny, nx)
        Cells fixed to 0 (``free`` cells, Φ_las of Eq. 18).
    """

    def __init__(self, zero: Any) -> None:
        arr = np.asarray(zero)
        if arr.ndim != 2:
            fail("zero", "a 2-D boolean mask (ny, nx)", arr)
        self.zero = check_mask("zero", arr, arr.shape)
        self.grid_shape = self.zero.shape
        self.keep = np.flatnonzero(~self.zero.ravel())
        self.shape = (int(self.keep.size), int(self.zero.size))

    def _forward(self, x: np.ndarray) -> np.ndarray:
        return x[self.keep]

    def _adjoint(self, y: np.ndarray) -> np.ndarray:
        out = np.zeros(self.shape[1])
        out[self.keep] = y
        return out

    def tosparse(self) -> sp.csr_array:
        nu, n = self.shape
        return sp.csr_array((np.ones(nu), (np.arange(nu), self.keep)), shape=(nu, n))


def laplacian_eigenvalues(shape: Any, boundary: str = "periodic") -> np.ndarray:
    """Eigenvalues of ``GradientᵀGradient`` in its diagonalising transform.

    ``"periodic"``: on the 2-D DFT grid (shape ``(ny, nx)``, as ``numpy.fft.fft2``);
    ``"neumann"``: on the 2-D DCT-II grid (``scipy.fft.dctn(type=2)``).
    Both are ``4 sin²(π k / L)`` resp. ``4 sin²(π k / 2L)`` summed over the axes.
    """
    ny, nx = _check_shape(shape)
    check_choice("boundary", boundary, BOUNDARIES)
    div = 1.0 if boundary == "periodic" else 2.0
    ly = 4.0 * np.sin(np.pi * np.arange(ny) / (div * ny)) ** 2
    lx = 4.0 * np.sin(np.pi * np.arange(nx) / (div * nx)) ** 2
    return ly[:, None] + lx[None, :]


def dottest(
    op: Any,
    rng: np.random.Generator | int | None = None,
    *,
    rtol: float = 1e-10,
    raise_error: bool = True,
) -> bool:
    """Dot-product test of a linear operator: ``(A u)·v == u·(Aᵀ v)``.

    Parameters
    ----------
    op : Operator, scipy sparse matrix, dense array or scipy LinearOperator
        Anything with ``shape`` and either ``forward``/``adjoint``,
        ``matvec``/``rmatvec`` or ``@`` and ``.T``.
    rng : numpy.random.Generator or int or None
        Source of the random vectors ``u`` and ``v`` (standard normal).
    rtol : float, default 1e-10
        Allowed ``|(Au)·v - u·(Aᵀv)| / max(|(Au)·v|, |u·(Aᵀv)|, tiny)``; the two
        sides differ only by floating-point rounding for a correct adjoint.
    raise_error : bool, default True
        Raise ``AssertionError`` with both figures when the test fails,
        instead of returning ``False``.

    Returns
    -------
    bool
        Whether the test passed.
    """
    from seethrough._validation import check_rng

    gen = check_rng(rng)
    m, n = (int(s) for s in op.shape)
    u = gen.standard_normal(n)
    v = gen.standard_normal(m)
    if isinstance(op, Operator):
        au, atv = op.forward(u), op.adjoint(v)
    elif isinstance(op, spla.LinearOperator):
        au, atv = op.matvec(u), op.rmatvec(v)
    else:
        au, atv = op @ u, op.T @ v
    lhs = float(np.dot(np.ravel(au), v))
    rhs = float(np.dot(u, np.ravel(atv)))
    scale = max(abs(lhs), abs(rhs), np.finfo(float).tiny)
    ok = abs(lhs - rhs) <= rtol * scale
    if not ok and raise_error:
        msg = f"dot-product test failed: (Au)·v = {lhs!r}, u·(Aᵀv) = {rhs!r}, rtol={rtol}"
        raise AssertionError(msg)
    return bool(ok)
