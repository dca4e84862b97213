"""The fused ADMM sweeps and the ray Gram kernel of the fast TV solver, against dense algebra."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from seethrough import Grid
from seethrough.operators import difference_matrix
from seethrough.rays import ray_matrix
from seethrough.sampling import sample
from seethrough.solvers import _lapack_pair as pair
from seethrough.solvers._blas import _handles, single_thread_blas
from seethrough.solvers._tv_data import GramSolver
from seethrough.solvers._tv_kernels import (
    LaplacianSolver,
    adjoint_into,
    dual_field_step,
    fused_v_step,
    fused_w_step,
    ray_gram,
)

SHAPES = [(1, 1), (1, 5), (2, 2), (3, 1), (2, 3), (7, 9), (16, 12)]


def _dense_d(shape, periodic):
    """D = [Dh; Dv] as a dense matrix on the row-major cell order (Eq. 16)."""
    ny, nx = shape
    b = "periodic" if periodic else "neumann"
    dh = sp.kron(sp.eye(ny), difference_matrix(nx, b))
    dv = sp.kron(difference_matrix(ny, b), sp.eye(nx))
    return sp.vstack([dh, dv]).toarray()


@pytest.mark.parametrize("shape", SHAPES + [(6, 9), (8, 8)])
@pytest.mark.parametrize("periodic", [True, False])
@pytest.mark.parametrize("direct", [True, False])
def test_laplacian_solves_match_the_dense_system(shape, periodic, direct) -> None:
    """``solve`` is (ρ DᵀD + c I)⁻¹, ``pinv`` the pseudo-inverse of DᵀD (numpy.linalg.pinv), for
    maps and stacks, through pocketfft's direct binding and through scipy.fft."""
    d = _dense_d(shape, periodic)
    lap_dense = d.T @ d
    lap = LaplacianSolver(shape, periodic, direct=direct)
    if not direct:
        assert lap.direct is None
    rng = np.random.default_rng(7)
    r = rng.standard_normal(shape)
    rho, c = 2.5, 0.7
    want = np.linalg.solve(rho * lap_dense + c * np.eye(r.size), r.ravel())
    np.testing.assert_allclose(lap.solve(r, rho, c).ravel(), want, rtol=1e-10, atol=1e-12)
    stack = rng.standard_normal((3, *shape))
    pinv = np.linalg.pinv(lap_dense)
    got = lap.pinv(stack).reshape(3, -1)
    np.testing.assert_allclose(got, stack.reshape(3, -1) @ pinv.T, rtol=1e-9, atol=1e-11)
    # c = 0: the minimum-norm solution of the singular system (constants projected out)
    np.testing.assert_allclose(lap.solve(r, rho, 0.0).ravel(), pinv @ r.ravel() / rho,
                               rtol=1e-9, atol=1e-11)


def _shrink(x, t, iso):
    """Prox of t‖·‖₁ (componentwise) or of t Σ_cells ‖·‖₂ (per cell), written out."""
    if not iso:
        return np.sign(x) * np.maximum(np.abs(x) - t, 0.0)
    out = np.zeros_like(x)
    for i in range(x.shape[1]):
        for j in range(x.shape[2]):
            v = x[:, i, j]
            n = np.linalg.norm(v)
            if n > t:
                out[:, i, j] = (1 - t / n) * v
    return out


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("periodic", [True, False])
@pytest.mark.parametrize("iso", [True, False])
def test_fused_sweeps_match_dense_admm_updates(shape, periodic, iso) -> None:
    rng = np.random.default_rng(sum(shape) + 2 * periodic + iso)
    ny, nx = shape
    D = _dense_d(shape, periodic)
    absent = ~np.any(D != 0, axis=1).reshape(2, ny, nx)  # Neumann: no difference there
    f, v, uv = (rng.standard_normal(shape) for _ in range(3))
    w, uw = (np.where(absent, 0.0, rng.standard_normal((2, ny, nx))) for _ in range(2))
    rho, sigma, relax = 1.7, 0.9, 1.6

    g = (D @ f.ravel()).reshape(2, ny, nx)
    gr = relax * g + (1 - relax) * w
    w_new = _shrink(gr + uw, 1 / rho, iso)
    uw_new = uw + gr - w_new
    qv = relax * f + (1 - relax) * v + uv
    tv = np.hypot(g[0], g[1]).sum() if iso else np.abs(g).sum()

    W, UW, QV, DW = w.copy(), uw.copy(), np.empty(shape), np.empty_like(w)
    s_gw, tv_k, s_g = fused_w_step(f, W, UW, v, uv, QV, DW, 1 / rho, relax, periodic, iso)
    np.testing.assert_allclose(W, w_new, atol=1e-13)
    np.testing.assert_allclose(UW, uw_new, atol=1e-13)
    np.testing.assert_allclose(QV, qv, atol=1e-13)
    np.testing.assert_allclose(DW, w_new - w, atol=1e-13)
    np.testing.assert_allclose([s_gw, tv_k, s_g],
                               [np.sum((g - w_new) ** 2), tv, np.sum(g**2)], rtol=1e-12)

    v_new, e_dual, e_rhs = (rng.standard_normal(shape) for _ in range(3))
    uv_new = uv + relax * f + (1 - relax) * v - v_new
    dual = rho * (D.T @ (w_new - w).ravel()) + sigma * (v_new - v).ravel() + e_dual.ravel()
    rhs = (rho * (D.T @ (w_new - uw_new).ravel()) + sigma * (v_new - uv_new).ravel()
           + e_rhs.ravel())
    UV, RHS = uv.copy(), np.empty(shape)
    s_fv, s_d = fused_v_step(f, v, v_new, UV, DW, W, UW, e_dual, e_rhs, RHS, rho, sigma, relax,
                             periodic)
    np.testing.assert_allclose(UV, uv_new, atol=1e-13)
    np.testing.assert_allclose(RHS.ravel(), rhs, atol=1e-12)
    np.testing.assert_allclose([s_fv, s_d], [np.sum((f - v_new) ** 2), dual @ dual],
                               rtol=1e-12)


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("periodic", [True, False])
@pytest.mark.parametrize("iso", [True, False])
def test_dual_field_sweeps_match_the_dense_projected_step(shape, periodic, iso) -> None:
    rng = np.random.default_rng(7 * sum(shape) + 2 * periodic + iso)
    ny, nx = shape
    D = _dense_d(shape, periodic)
    zk, z = (2.0 * rng.standard_normal((2, ny, nx)) for _ in range(2))
    div = np.full(shape, np.nan)
    adjoint_into(zk, periodic, div)
    np.testing.assert_allclose(div.ravel(), D.T @ zk.ravel(), atol=1e-13)

    r = rng.standard_normal(shape)
    step, beta = 0.125, 0.6
    c = zk - step * (D @ r.ravel()).reshape(2, ny, nx)
    if iso:
        free_cell = rng.random(shape) < 0.6
        free = np.stack([free_cell, free_cell])
        fixed = rng.standard_normal((2, ny, nx))
        proj = c.copy()
        for i in range(ny):
            for j in range(nx):
                n = np.linalg.norm(c[:, i, j])
                if n > 1:
                    proj[:, i, j] = c[:, i, j] / n
    else:
        free = rng.random((2, ny, nx)) < 0.6
        fixed = np.sign(rng.standard_normal((2, ny, nx)))
        proj = np.minimum(np.maximum(c, -1.0), 1.0)
    z_new = np.where(free, proj, fixed)
    zk_new = z_new + beta * (z_new - z)
    ZK, Z = zk.copy(), z.copy()
    dual_field_step(ZK, Z, r, free, fixed, step, beta, periodic, iso)
    np.testing.assert_allclose(Z, z_new, atol=1e-13)
    np.testing.assert_allclose(ZK, zk_new, atol=1e-13)


@pytest.mark.parametrize("parallel", [False, True])
@pytest.mark.parametrize("strategy", ["random", "coordinated"])
def test_ray_gram_is_the_lower_triangle_of_a_at(strategy, parallel, monkeypatch) -> None:
    import seethrough.solvers._tv_kernels as kernels

    monkeypatch.setattr(kernels, "PARALLEL_GRAM_ROWS", 0 if parallel else 10**9)
    grid = Grid((24, 24))
    tx, rx = sample(grid, strategy, rate=15.0, seed=3)
    A = ray_matrix(grid, tx, rx)
    Ad = A.toarray()
    dense = Ad @ Ad.T
    got = ray_gram(A)
    np.testing.assert_allclose(got, np.tril(dense), rtol=1e-13, atol=1e-13)


def test_ray_gram_handles_empty_rows_and_unsorted_input() -> None:
    Ad = np.array([[0.0, 2.0, 1.0], [0.0, 0.0, 0.0], [3.0, 0.0, 4.0]])
    A = sp.csr_array((np.array([1.0, 2.0, 4.0, 3.0]), np.array([2, 1, 2, 0]),
                      np.array([0, 2, 2, 4])), shape=(3, 3))  # column indices unsorted
    np.testing.assert_allclose(ray_gram(A), np.tril(Ad @ Ad.T))


@pytest.mark.skipif(not _handles(), reason="no OpenBLAS found to set threads on")
def test_single_thread_blas_nests_and_restores_the_count() -> None:
    get = _handles()[0][0]
    before = int(get())
    with single_thread_blas():
        assert int(get()) == 1
        with single_thread_blas():
            assert int(get()) == 1
        assert int(get()) == 1
    assert int(get()) == before


def _gram_solver(M: np.ndarray, product, slots=None) -> GramSolver:
    U = np.asfortranarray(M.copy())
    assert pair.cholesky_upper(U) == 0
    return GramSolver(U, product, slots)


def test_gram_solver_before_and_after_the_switch_to_the_explicit_inverse() -> None:
    # Ill-conditioned on purpose (κ ≈ 1e9): the explicit inverse's residual is then far
    # above rounding, and refinement must bring it back.
    rng = np.random.default_rng(0)
    n = 300
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    M = (Q * np.logspace(0, 9, n)) @ Q.T
    M = 0.5 * (M + M.T)
    gs = _gram_solver(M, lambda h: M @ h)
    r = rng.standard_normal(n)
    ref = np.linalg.solve(M, r)
    first = gs.solve(r)
    assert not gs.explicit
    np.testing.assert_allclose(first, ref, rtol=1e-5)
    for _ in range(gs.switch_at):
        gs.solve(r)
    assert gs.explicit
    rough = gs.solve(r)
    fine = gs.solve(r, refine=True)
    np.testing.assert_allclose(rough, ref, rtol=1e-5)
    res_rough = np.linalg.norm(r - M @ rough)
    res_fine = np.linalg.norm(r - M @ fine)
    res_subst = np.linalg.norm(r - M @ first)
    assert res_fine <= max(10 * res_subst, 1e-13 * np.linalg.norm(r))
    assert res_fine < res_rough


def test_gram_solver_with_dropped_slots_matches_the_kept_block() -> None:
    # Unit rows / columns at the dropped slots (as cholesky_dropping leaves them).
    rng = np.random.default_rng(1)
    kept = np.array([0, 2, 3, 5, 6])
    B = rng.standard_normal((kept.size, 9))
    K = B @ B.T
    M = np.eye(7)
    M[np.ix_(kept, kept)] = K
    gs = _gram_solver(M, lambda h: K @ h, kept)
    r = rng.standard_normal(kept.size)
    ref = np.linalg.solve(K, r)
    np.testing.assert_allclose(gs.solve(r), ref, rtol=1e-10)
    for _ in range(gs.switch_at):
        gs.solve(r)
    assert gs.explicit
    np.testing.assert_allclose(gs.solve(r, refine=True), ref, rtol=1e-10)


def test_gram_solver_switches_early_when_enough_solves_are_announced() -> None:
    rng = np.random.default_rng(2)
    n = 200
    B = rng.standard_normal((n, n + 20))
    M = B @ B.T
    r = rng.standard_normal(n)
    ref = np.linalg.solve(M, r)
    gs = _gram_solver(M, lambda h: M @ h)
    gs.expect(gs.switch_at - 1)  # the count would not reach the switch: keep the factor
    assert not gs.explicit
    gs.solve(r)
    gs.expect(gs.switch_at)  # it would: the explicit inverse now, before those solves
    assert gs.explicit and gs.calls == 1
    np.testing.assert_allclose(gs.solve(r, refine=True), ref, rtol=1e-10)
    U = np.asfortranarray(M.copy())
    assert pair.cholesky_upper(U) == 0
    kept = GramSolver(U, lambda h: M @ h, switch=False)  # the ridge fit's: never switches
    kept.expect(10**6)
    assert not kept.explicit


def test_graph_projection_is_the_dense_euclidean_projection() -> None:
    # The nearest (v, t) with t = A v to (q, r): v = (I + AᵀA)⁻¹(q + Aᵀr), written densely;
    # t comes from the solve (r − c), not from a product with A, so it must equal A v to
    # rounding both with the factor and after the switch to the explicit inverse.
    from seethrough.solvers._tv_data import GraphProjector

    grid = Grid((10, 10))
    tx, rx = sample(grid, "random", m=30, seed=3)
    A = sp.csr_array(ray_matrix(grid, tx, rx))
    A = sp.csr_array(sp.vstack([A, A[:2]]))  # duplicate rays: I + AAᵀ stays definite
    proj = GraphProjector(A, direct=True)
    rng = np.random.default_rng(4)
    Ad = A.toarray()
    for _ in range(proj.gram.switch_at + 2):
        q, r = rng.standard_normal(A.shape[1]), rng.standard_normal(A.shape[0])
        v, t = proj.project(q, r)
    assert proj.gram.explicit
    v_ref = np.linalg.solve(np.eye(A.shape[1]) + Ad.T @ Ad, q + Ad.T @ r)
    np.testing.assert_allclose(v, v_ref, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(t, Ad @ v, rtol=1e-9, atol=1e-11)


@pytest.mark.parametrize("periodic", [False, True])
def test_face_regions_match_scipy_connected_components(periodic):
    """The polish's regions (union-find) against scipy's connected components of the same
    graph (joined edges, zero cells tied to a ground node): the same labels, numbered in
    the order of each component's smallest node."""
    import scipy.sparse.csgraph as csg

    from seethrough.solvers._tv_polish import _edge_ends, regions

    rng = np.random.default_rng(5)
    shape = (7, 9)
    n = shape[0] * shape[1]
    a, b, valid = _edge_ends(shape, periodic)
    for density, zero_rate in ((0.0, 0.0), (0.3, 0.0), (0.6, 0.1), (0.9, 0.3), (1.0, 0.0)):
        joined = rng.random(2 * n) < density
        zero = rng.random(n) < zero_rate
        sel = joined & valid
        za = np.flatnonzero(zero)
        rows = np.concatenate([a[sel], za])
        cols = np.concatenate([b[sel], np.full(za.size, n)])
        adj = sp.csr_array((np.ones(rows.size), (rows, cols)), shape=(n + 1, n + 1))
        _, expected = csg.connected_components(adj, directed=False)
        label, ground = regions(shape, periodic, zero, joined)
        np.testing.assert_array_equal(label, expected[:n])
        assert ground == expected[n]
