"""The sparse Cholesky of the certificate's Laplacians, against dense algebra."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from seethrough.solvers import _tv_certificate as cert
from seethrough.solvers._sparse_cholesky import SparseCholesky
from seethrough.solvers._tv_certificate import Repairer, edge_matrix


def _random_spd(n: int, density: float, seed: int) -> sp.csr_array:
    rng = np.random.default_rng(seed)
    B = sp.random_array((n, n), density=density, random_state=rng)
    M = B @ B.T + sp.diags_array(rng.uniform(0.1, 1.0, n))
    return sp.csr_array(M)


@pytest.mark.parametrize(("n", "density", "seed"), [(1, 1.0, 0), (2, 0.5, 1), (30, 0.05, 2),
                                                    (200, 0.01, 3), (200, 0.2, 4)])
def test_factor_and_solve_match_dense_cholesky(n, density, seed) -> None:
    M = _random_spd(n, density, seed)
    chol = SparseCholesky(M)
    b = np.random.default_rng(seed + 10).standard_normal(n)
    x = chol.solve(b)
    dense = M.toarray()
    np.testing.assert_allclose(x, np.linalg.solve(dense, b), rtol=1e-9, atol=1e-12)
    # The factor's pattern is exact: its entry count equals the dense factor's non-zeros
    # in the same order (no cancellation in a random SPD matrix), and the predicted work
    # is Σ of the squared column counts.
    R = np.linalg.cholesky(dense[np.ix_(chol.order, chol.order)])
    counts = (np.abs(R) > 0).sum(axis=0)
    assert chol.nnz == int(counts.sum())
    assert chol.flops == pytest.approx(float(np.sum(counts.astype(float) ** 2)))


def test_a_matrix_that_is_not_positive_definite_is_refused() -> None:
    M = sp.csr_array(np.array([[1.0, 2.0], [2.0, 1.0]]))
    with pytest.raises(np.linalg.LinAlgError, match="not positive"):
        SparseCholesky(M).solve(np.ones(2))
    with pytest.raises(ValueError, match="shape"):
        SparseCholesky(sp.eye_array(3)).solve(np.ones(2))


def _face_edges(shape, periodic, seed):
    """Edges of a random piecewise-constant map's flat differences (a face of the TV)."""
    rng = np.random.default_rng(seed)
    ny, nx = shape
    x = np.zeros(shape)
    for _ in range(4):
        y0, x0 = rng.integers(0, ny - 2), rng.integers(0, nx - 2)
        x[y0:y0 + rng.integers(2, ny // 2), x0:x0 + rng.integers(2, nx // 2)] += rng.uniform(1, 2)
    g = np.stack([np.roll(x, -1, 1) - x, np.roll(x, -1, 0) - x])
    if not periodic:
        g[0, :, -1] = 0.0
        g[1, -1, :] = 0.0
    return np.flatnonzero(g.ravel() == 0)


@pytest.mark.parametrize("own", [True, False])
@pytest.mark.parametrize("periodic", [True, False])
def test_repairer_correction_is_the_minimum_norm_flow(own, periodic, monkeypatch) -> None:
    # Both factorisations (the own one below the work threshold, SuperLU above it) give
    # the minimum-norm δ on the chosen edges with G_Sᵀδ = t on every grounded or
    # balanced component: the dense pseudo-inverse solution.
    monkeypatch.setattr(cert, "_OWN_FACTOR_FLOPS_PER_CELL", np.inf if own else -1.0)
    shape = (12, 14)
    n = shape[0] * shape[1]
    rng = np.random.default_rng(5)
    zero = np.zeros(n, dtype=bool)
    zero[rng.choice(n, 9, replace=False)] = True
    keep = np.flatnonzero(~zero)
    edges = _face_edges(shape, periodic, 6)
    rep = Repairer(shape, periodic, keep, edges)
    G = edge_matrix(shape, periodic, keep, edges).toarray()
    t = rng.standard_normal(keep.size)
    # Balance t on the singular components (the correction is exact only there).
    for c in np.flatnonzero(rep.singular):
        members = rep.components == c
        t[members] -= t[members].mean()
    delta, imbalance = rep.correction(t)
    ref = np.linalg.pinv(G.T) @ t
    np.testing.assert_allclose(delta.ravel()[edges], ref, atol=1e-10)
    assert np.abs(delta.ravel()[np.setdiff1d(np.arange(2 * n), edges)]).max(initial=0.0) == 0
    np.testing.assert_allclose(G.T @ delta.ravel()[edges], t, atol=1e-10)
    np.testing.assert_allclose(imbalance, 0.0, atol=1e-9)


def test_empty_and_edgeless_systems() -> None:
    # No unknown cells at all, and cells without edges (each its own grounded component).
    empty = SparseCholesky(sp.csr_array((0, 0)))
    assert empty.solve(np.zeros(0)).shape == (0,)
    rep = Repairer((3, 3), True, np.zeros(0, dtype=np.int64), np.arange(18))
    assert rep.correction(np.zeros(0))[0].shape == (2, 3, 3)
    rep = Repairer((2, 3), False, np.arange(6), np.zeros(0, dtype=np.int64))
    delta, imbalance = rep.correction(np.arange(6.0))
    assert not delta.any()
    np.testing.assert_array_equal(imbalance, np.arange(6.0))  # t itself: nothing to move


def test_repairer_falls_back_to_superlu_when_the_own_factor_fails(monkeypatch) -> None:
    def refuse(self):
        msg = "pivot lost"
        raise np.linalg.LinAlgError(msg)

    monkeypatch.setattr(SparseCholesky, "factor", refuse)
    shape = (9, 9)
    keep = np.arange(81)
    edges = _face_edges(shape, True, 2)
    rep = Repairer(shape, True, keep, edges)
    G = edge_matrix(shape, True, keep, edges).toarray()
    t = np.random.default_rng(0).standard_normal(81)
    for c in np.flatnonzero(rep.singular):
        t[rep.components == c] -= t[rep.components == c].mean()
    delta, _ = rep.correction(t)
    np.testing.assert_allclose(delta.ravel()[edges], np.linalg.pinv(G.T) @ t, atol=1e-10)
