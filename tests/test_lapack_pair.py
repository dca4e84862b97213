"""Tests of the two-thread dense kernels (seethrough.solvers._lapack_pair).

References are numpy's own routines on the same matrices: ``numpy.linalg.cholesky``,
``numpy.linalg.inv`` of the triangle, and plain products.  Sizes straddle every
block threshold (the LAPACK leaves and the two-task split).
"""

from __future__ import annotations

import numba
import numpy as np
import pytest

from seethrough.solvers import _lapack_pair as pair
from seethrough.solvers._blas import single_thread_blas

SIZES = [1, 2, 7, 64, 65, 129, 193, 300, 517]


def spd(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    B = rng.standard_normal((n, n + 3))
    return B @ B.T / n + 0.1 * np.eye(n)


def with_garbage_below(upper: np.ndarray, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """A Fortran array with ``upper``'s upper triangle and random values below (must stay)."""
    below = np.tril(np.random.default_rng(seed).standard_normal(upper.shape), -1)
    return np.asfortranarray(np.triu(upper) + below), below


@pytest.mark.parametrize("n", SIZES)
def test_cholesky_inverse_and_lauum_match_numpy(n):
    C = spd(n)
    a, below = with_garbage_below(C)
    with single_thread_blas():
        assert pair.cholesky_upper(a) == 0
    U = np.triu(a)
    U_ref = np.linalg.cholesky(C).T
    np.testing.assert_allclose(U, U_ref, rtol=0, atol=1e-12 * np.abs(U_ref).max())
    np.testing.assert_array_equal(np.tril(a, -1), below)  # the lower triangle is untouched

    x, below = with_garbage_below(U_ref, seed=2)
    with single_thread_blas():
        pair.inverse_upper(x)
    X_ref = np.linalg.inv(U_ref)
    np.testing.assert_allclose(np.triu(x), X_ref, rtol=0, atol=1e-12 * np.abs(X_ref).max())
    np.testing.assert_array_equal(np.tril(x, -1), below)

    c, below = with_garbage_below(X_ref, seed=3)
    with single_thread_blas():
        pair.lauum_upper(c)
    Cinv = X_ref @ X_ref.T
    np.testing.assert_allclose(np.triu(c), np.triu(Cinv), rtol=0,
                               atol=1e-12 * np.abs(Cinv).max())
    np.testing.assert_array_equal(np.tril(c, -1), below)
    np.testing.assert_allclose(np.triu(c), np.triu(np.linalg.inv(C)), rtol=0,
                               atol=1e-9 * np.abs(Cinv).max())


@pytest.mark.parametrize("n", [3, 200, 401])
def test_times_upper_matches_product(n):
    rng = np.random.default_rng(n)
    X = np.triu(rng.standard_normal((n, n)))
    b = np.asfortranarray(rng.standard_normal((333, n)))
    expected = b @ X
    with single_thread_blas():
        pair.times_upper(b, np.asfortranarray(X))
    np.testing.assert_allclose(b, expected, rtol=0, atol=1e-12 * np.abs(expected).max())


@pytest.mark.parametrize("k", [1, 2, 5])
def test_times_upper_of_one_column_with_any_column_stride(k):
    """A k × 1 block of a C-ordered array (numpy calls it Fortran-ordered, column stride
    8 bytes): LAPACK needs a leading dimension ≥ k, not the stride (which gave DTRMM's
    "parameter 11 had an illegal value" and left b unchanged)."""
    rng = np.random.default_rng(k)
    b = np.ascontiguousarray(rng.standard_normal((k, 1)))
    assert b.flags.f_contiguous and b.strides[1] == 8
    x = np.asfortranarray([[2.5]])
    expected = b * 2.5
    with single_thread_blas():
        pair.times_upper(b, x)
    np.testing.assert_allclose(b, expected, rtol=1e-15)


@pytest.mark.parametrize(("n", "bad"), [(5, 3), (300, 10), (300, 201), (517, 516)])
def test_not_positive_definite_reports_the_minor_like_lapack(n, bad):
    C = spd(n)
    C[bad, bad] = -1.0  # the leading minor of order bad + 1 is the first that fails
    for i in range(n):
        if i != bad:
            C[bad, i] = C[i, bad] = 0.0
    a = np.asfortranarray(C)
    with single_thread_blas():
        assert pair.cholesky_upper(a) == bad + 1


def test_result_does_not_depend_on_the_number_of_threads(monkeypatch):
    # Every call on the threads set (not the faster choice learnt by _lapack_pair).
    monkeypatch.setattr(pair, "FORCE", "all")
    C = spd(401, seed=5)
    outs = []
    before = numba.get_num_threads()
    try:
        for threads in (1, before):
            numba.set_num_threads(threads)
            a = np.asfortranarray(C)
            with single_thread_blas():
                pair.cholesky_upper(a)
                x = np.asfortranarray(np.triu(a))
                pair.inverse_upper(x)
                pair.lauum_upper(x)
            outs.append(x)
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(outs[0], outs[1])


@pytest.mark.parametrize(("m", "n_dependent"), [(40, 3), (300, 1), (517, 9)])
def test_cholesky_dropping_keeps_an_independent_set_and_its_exact_factor(m, n_dependent):
    rng = np.random.default_rng(m)
    rows = rng.standard_normal((m - n_dependent, m + 25))
    mix = rng.standard_normal((n_dependent, m - n_dependent))
    R = np.vstack([rows, mix @ rows])[rng.permutation(m)]  # dependent rows anywhere
    K = R @ R.T
    tol = 1e-10 * K.diagonal().max()
    a = np.asfortranarray(np.triu(K))
    with single_thread_blas():
        dropped = pair.cholesky_dropping(a, tol)
    keep = np.setdiff1d(np.arange(m), dropped)
    assert dropped.size == n_dependent == m - np.linalg.matrix_rank(R)
    U = np.triu(a)
    ref = np.linalg.cholesky(K[np.ix_(keep, keep)]).T
    np.testing.assert_allclose(U[np.ix_(keep, keep)], ref, rtol=0,
                               atol=1e-10 * np.abs(ref).max())
    eye = np.eye(m)
    np.testing.assert_array_equal(U[dropped], eye[dropped])  # unit rows ...
    np.testing.assert_array_equal(U[:, dropped], eye[:, dropped])  # ... and columns
    # Each dropped row lies in the span of the kept ones.
    coef = np.linalg.lstsq(R[keep].T, R[dropped].T, rcond=None)[0]
    np.testing.assert_allclose(R[keep].T @ coef, R[dropped].T, rtol=0,
                               atol=1e-9 * np.abs(R).max())


def test_cholesky_dropping_of_a_full_rank_matrix_is_the_plain_factor():
    C = spd(300, seed=9)
    a = np.asfortranarray(C)
    with single_thread_blas():
        assert pair.cholesky_dropping(a, 1e-10 * C.diagonal().max()).size == 0
    np.testing.assert_allclose(np.triu(a), np.linalg.cholesky(C).T, rtol=0,
                               atol=1e-12 * C.max())


def test_cholesky_dropping_rejects_a_nonpositive_tolerance():
    with pytest.raises(ValueError, match="tol"):
        pair.cholesky_dropping(np.eye(3, order="F"), 0.0)


def test_empty_matrices_are_no_ops():
    a = np.zeros((0, 0), order="F")
    assert pair.cholesky_upper(a) == 0
    assert pair.cholesky_dropping(a, 1.0).size == 0
    pair.inverse_upper(a)
    pair.lauum_upper(a)
    pair.times_upper(np.zeros((0, 0), order="F"), a)
    assert pair.symv_upper(a, np.zeros(0)).shape == (0,)


@pytest.mark.parametrize("n", [1, 3, 5, 128, 129, 130, 131, 300, 517])
def test_symv_upper_matches_the_dense_product_and_ignores_the_lower_triangle(n):
    M = spd(n, seed=7)
    a, _ = with_garbage_below(M, seed=8)
    x = np.random.default_rng(9).standard_normal(n)
    np.testing.assert_allclose(pair.symv_upper(a, x), M @ x, rtol=0,
                               atol=1e-13 * np.abs(M).sum(axis=1).max() * np.abs(x).max())


def test_symv_upper_does_not_depend_on_the_number_of_threads():
    a = np.asfortranarray(spd(401, seed=10))
    x = np.random.default_rng(11).standard_normal(401)
    before = numba.get_num_threads()
    try:
        outs = []
        for threads in (1, before):
            numba.set_num_threads(threads)
            outs.append(pair.symv_upper(a, x))
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(outs[0], outs[1])


def test_symv_upper_rejects_a_c_ordered_matrix():
    with pytest.raises(ValueError, match="Fortran"):
        pair.symv_upper(np.ascontiguousarray(spd(200)), np.ones(200))
