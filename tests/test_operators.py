"""Difference operators and the cell restriction: dot-product tests and textbook matrices."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.fft as sfft

from seethrough.operators import (
    Dh,
    Dv,
    Gradient,
    MatrixOperator,
    Restriction,
    difference_matrix,
    dottest,
    laplacian_eigenvalues,
)

BOUNDARIES = ("periodic", "neumann")


def _textbook(ny: int, nx: int, axis: int, boundary: str) -> np.ndarray:
    """Dense difference matrix written cell by cell from Eq. 16 (independent of the code)."""
    n = ny * nx
    mat = np.zeros((n, n))
    for iy in range(ny):
        for ix in range(nx):
            k = iy * nx + ix
            if axis == 1:
                last, nxt = ix == nx - 1, iy * nx + (ix + 1) % nx
            else:
                last, nxt = iy == ny - 1, ((iy + 1) % ny) * nx + ix
            if last and boundary == "neumann":
                continue
            if last:  # Eq. 16 as printed: F_M - F_1
                mat[k, k] += 1.0
                mat[k, nxt] -= 1.0
            else:
                mat[k, nxt] += 1.0
                mat[k, k] -= 1.0
    return mat


@pytest.mark.parametrize("boundary", BOUNDARIES)
@pytest.mark.parametrize("cls", [Dh, Dv, Gradient])
def test_dottest_random_sizes(cls, boundary) -> None:
    rng = np.random.default_rng(1)
    for _ in range(5):
        ny, nx = (int(s) for s in rng.integers(1, 12, size=2))
        op = cls((ny, nx), boundary)
        # rtol: the two sides differ only by rounding of a few hundred products
        assert dottest(op, rng, rtol=1e-12)
        assert dottest(op.tosparse(), rng, rtol=1e-12)
        assert dottest(op.aslinearoperator(), rng, rtol=1e-12)


@pytest.mark.parametrize("boundary", BOUNDARIES)
def test_differences_match_textbook_matrix(boundary) -> None:
    rng = np.random.default_rng(2)
    for ny, nx in [(1, 1), (1, 5), (4, 1), (3, 7), (6, 5)]:
        f = rng.standard_normal(ny * nx)
        for cls, axis in ((Dh, 1), (Dv, 0)):
            dense = _textbook(ny, nx, axis, boundary)
            op = cls((ny, nx), boundary)
            # exact: differences of the same two floats
            np.testing.assert_array_equal(op.tosparse().toarray(), dense)
            np.testing.assert_allclose(op.forward(f), dense @ f, rtol=0, atol=1e-14)
            np.testing.assert_allclose(op.adjoint(f), dense.T @ f, rtol=0, atol=1e-14)


def test_periodic_difference_of_eq16() -> None:
    # Eq. 16 on a 2 x 3 map written by hand: the last column wraps to the first,
    # as F_M - F_1.
    f = np.array([[1.0, 2.0, 4.0], [0.0, 5.0, 5.0]])
    np.testing.assert_array_equal(
        Dh((2, 3), "periodic").forward(f.ravel()).reshape(2, 3), [[1, 2, 3], [5, 0, 5]]
    )
    np.testing.assert_array_equal(
        Dv((2, 3), "periodic").forward(f.ravel()).reshape(2, 3), [[-1, 3, 1], [-1, 3, 1]]
    )
    np.testing.assert_array_equal(
        Dh((2, 3), "neumann").forward(f.ravel()).reshape(2, 3), [[1, 2, 0], [5, 0, 0]]
    )


def test_difference_matrix_1d() -> None:
    np.testing.assert_array_equal(
        difference_matrix(3, "periodic").toarray(), [[-1, 1, 0], [0, -1, 1], [-1, 0, 1]]
    )
    np.testing.assert_array_equal(
        difference_matrix(3, "neumann").toarray(), [[-1, 1, 0], [0, -1, 1], [0, 0, 0]]
    )


def test_gradient_adjoint_is_minus_divergence() -> None:
    # -div of a field (p, q): backward differences, written independently with np.roll;
    # the last column / row enters with the sign of Eq. 16 as printed (F_M - F_1).
    rng = np.random.default_rng(3)
    p, q = rng.standard_normal((2, 5, 7))
    p[:, -1] *= -1.0
    q[-1, :] *= -1.0
    div = (p - np.roll(p, 1, axis=1)) + (q - np.roll(q, 1, axis=0))
    p[:, -1] *= -1.0
    q[-1, :] *= -1.0
    got = Gradient((5, 7), "periodic").adjoint(np.concatenate([p.ravel(), q.ravel()]))
    np.testing.assert_allclose(got, -div.ravel(), atol=1e-14)


@pytest.mark.parametrize("boundary", BOUNDARIES)
def test_laplacian_eigenvalues(boundary) -> None:
    # DᵀD is diagonalised by the DFT (periodic) / DCT-II (neumann).
    rng = np.random.default_rng(4)
    ny, nx = 6, 9
    lap = Gradient((ny, nx), boundary).tosparse()
    lap = (lap.T @ lap).toarray()
    f = rng.standard_normal((ny, nx))
    lam = laplacian_eigenvalues((ny, nx), boundary)
    if boundary == "periodic":
        want = np.real(np.fft.ifft2(lam * np.fft.fft2(f)))
    else:
        want = sfft.idctn(lam * sfft.dctn(f, type=2, norm="ortho"), type=2, norm="ortho")
    np.testing.assert_allclose(lap @ f.ravel(), want.ravel(), atol=1e-12)


def test_restriction() -> None:
    rng = np.random.default_rng(5)
    for _ in range(5):
        ny, nx = (int(s) for s in rng.integers(1, 10, size=2))
        zero = rng.random((ny, nx)) < 0.4
        op = Restriction(zero)
        assert op.shape == (int((~zero).sum()), ny * nx)
        assert dottest(op, rng, rtol=1e-12)
        f = rng.standard_normal(ny * nx)
        np.testing.assert_array_equal(op.forward(f), f[~zero.ravel()])
        back = op.adjoint(op.forward(f)).reshape(ny, nx)
        np.testing.assert_array_equal(back[zero], 0.0)
        np.testing.assert_array_equal(back[~zero], f.reshape(ny, nx)[~zero])
        # textbook: rows of the identity at the kept cells
        np.testing.assert_array_equal(op.tosparse().toarray(), np.eye(ny * nx)[~zero.ravel()])


def test_composition_and_matrix_operator() -> None:
    rng = np.random.default_rng(6)
    zero = rng.random((4, 5)) < 0.3
    a = rng.standard_normal((7, 20))
    op = MatrixOperator(a) @ Restriction(zero).T
    assert dottest(op, rng, rtol=1e-12)
    np.testing.assert_allclose(op.todense(), a[:, ~zero.ravel()], atol=1e-15)
    grad_u = Gradient((4, 5), "neumann") @ Restriction(zero).T
    assert dottest(grad_u, rng, rtol=1e-12)
    assert dottest(grad_u.T, rng, rtol=1e-12)


def test_dottest_detects_wrong_adjoint() -> None:
    class Wrong(Dh):
        def _adjoint(self, y):
            return super()._forward(y)

    rng = np.random.default_rng(7)
    assert not dottest(Wrong((5, 6)), rng, raise_error=False)
    with pytest.raises(AssertionError, match="dot-product test failed"):
        dottest(Wrong((5, 6)), rng)


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="boundary"):
        Dh((3, 3), "reflect")
    with pytest.raises(ValueError, match="shape"):
        Dv((0, 3))
    with pytest.raises(ValueError, match="x: expected a vector of length 9"):
        Dh((3, 3)).forward(np.ones(8))
    with pytest.raises(ValueError, match="zero"):
        Restriction(np.ones(5, dtype=bool))


@pytest.mark.parametrize("boundary", BOUNDARIES)
def test_matches_the_cvxpy_formulation_differences(boundary) -> None:
    # The cvxpy ground truth builds its own difference matrices (formulations.differences):
    # the fast solver and the reference must difference the same way.
    differences = pytest.importorskip("formulations.differences")
    for shape in [(1, 4), (3, 1), (5, 7)]:
        dx, dy = differences.difference_matrices(shape, boundary=boundary)
        np.testing.assert_array_equal(Dh(shape, boundary).tosparse().toarray(), dx.toarray())
        np.testing.assert_array_equal(Dv(shape, boundary).tosparse().toarray(), dy.toarray())
