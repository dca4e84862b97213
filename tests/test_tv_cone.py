"""The interior point method for small cone QPs, and the TV stage built on it."""

from __future__ import annotations

import importlib
import warnings

import numpy as np
import pytest
import scipy.sparse as sp

from seethrough import ConvergenceWarning
from seethrough.solution import MAX_ITER, OPTIMAL
from seethrough.solvers import tv
from seethrough.solvers._cone_ipm import ConeProblem, _Cones, _Scaling, solve
from tests.conftest import assert_at_cvxpy_optimum

cp = pytest.importorskip("cvxpy")
formulations = pytest.importorskip("formulations")
reference = pytest.importorskip("formulations.reference")
tv_module = importlib.import_module("seethrough.solvers.tv")
cone_module = importlib.import_module("seethrough.solvers._tv_cone")


def _interior(cones: _Cones, rng: np.random.Generator) -> np.ndarray:
    return cones.shifted_inside(rng.standard_normal(cones.size))


def _clarabel_optimum(q, G, h, n_lin, dims, A, b, quadratic=None) -> float:
    """cvxpy + Clarabel at tolerances of 1e-10 on min qᵀx + quadratic(x) subject to
    h − G x ∈ R₊^{n_lin} × Q^{dims}, A x = b (the reference of the cone QP tests)."""
    x = cp.Variable(G.shape[1])
    slack = h - G @ x
    cons = [slack[:n_lin] >= 0, A @ x == b]
    start = n_lin
    for d in dims:
        cons.append(cp.SOC(slack[start], slack[start + 1:start + d]))
        start += d
    obj = q @ x + (quadratic(x) if quadratic is not None else 0)
    prob = cp.Problem(cp.Minimize(obj), cons)
    prob.solve(solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    assert prob.status == "optimal"
    return float(prob.value)


def test_nt_scaling_maps_z_and_s_to_the_same_point() -> None:
    """W z = W⁻¹ s = λ (the defining property of the Nesterov-Todd scaling), W W⁻¹ = I,
    and λ ∘ (λ ⊘ r) = r, on random interior points of R₊³ × Q³ × Q³ × Q⁵."""
    rng = np.random.default_rng(3)
    cones = _Cones(3, [3, 3, 5])
    for _ in range(5):
        s, z = _interior(cones, rng), _interior(cones, rng)
        sc = _Scaling(cones, s, z)
        np.testing.assert_allclose(sc.apply(z), sc.apply(s, inverse=True), atol=1e-12)
        W = sc.block_matrix(inverse=False).toarray()
        W_inv = sc.block_matrix(inverse=True).toarray()
        np.testing.assert_allclose(W @ W_inv, np.eye(cones.size), atol=1e-12)
        np.testing.assert_allclose(W @ z, sc.lam, atol=1e-12)
        r = rng.standard_normal(cones.size)
        np.testing.assert_allclose(cones.product(sc.lam, cones.divide(sc.lam, r)), r,
                                   atol=1e-10)
        # One cone's W⁻² from its rank-2 terms (the path of big cones) against the square
        # of the same block of W⁻¹.
        for g, (start, dim, cnt) in enumerate(cones.groups):
            for c in range(cnt):
                a = start + c * dim
                u, ju, inv_beta = sc.inverse_square_terms(g, c)
                got = inv_beta**2 * (np.eye(dim) + 4.0 * (u @ u) * np.outer(u, u)
                                     - 2.0 * np.outer(u, ju) - 2.0 * np.outer(ju, u))
                block = W_inv[a:a + dim, a:a + dim]
                np.testing.assert_allclose(got, block @ block, atol=1e-10)


def test_the_step_to_the_cone_boundary_is_the_first_crossing() -> None:
    """max_step against a fine scan of the segment u + α d on Q³."""
    rng = np.random.default_rng(0)
    cones = _Cones(0, [3])
    for _ in range(200):
        u = _interior(cones, rng)
        d = 10.0 * rng.standard_normal(3)
        a = cones.max_step(u, d)
        alphas = np.linspace(0.0, min(a, 50.0) if np.isfinite(a) else 50.0, 4001)
        pts = u[None] + alphas[:, None] * d[None]
        outside = pts[:, 0] < np.linalg.norm(pts[:, 1:], axis=1) - 1e-9
        assert not outside[:-1].any()  # inside up to the step
        if np.isfinite(a):
            assert cones.margin(u + 1.001 * a * d) < 0 <= cones.margin(u + 0.999 * a * d)


@pytest.mark.parametrize("seed", range(6))
def test_random_cone_qps_match_clarabel(seed) -> None:
    """Feasible, bounded random QPs over R₊⁶ × Q³ × Q³ × Q⁴ with two equalities (P = 0 or
    positive definite): the same optimum as cvxpy + Clarabel."""
    rng = np.random.default_rng(seed)
    n, n_lin, dims = 8, 6, [3, 3, 4]
    cones = _Cones(n_lin, dims)
    G = rng.standard_normal((cones.size, n))
    x_feas = rng.standard_normal(n)
    h = G @ x_feas + _interior(cones, rng)
    A = rng.standard_normal((2, n))
    b = A @ x_feas
    M = rng.standard_normal((n, n))
    P = M.T @ M if seed % 2 else None
    # q = Gᵀz₀ + Aᵀy₀ (minus P x for P) with z₀ interior: the dual is strictly feasible, so
    # the problem is bounded.
    q = -(G.T @ _interior(cones, rng)) + A.T @ rng.standard_normal(2)
    res = solve(ConeProblem(q=q, G=sp.csr_array(G), h=h, n_linear=n_lin, soc_dims=dims,
                            A=sp.csr_array(A), b=b, P=P))
    value = _clarabel_optimum(q, G, h, n_lin, dims, A, b,
                              None if P is None else lambda x: 0.5 * cp.quad_form(x, P))
    assert res.converged
    assert abs(res.primal_objective - value) <= 1e-7 * max(1.0, abs(value))
    assert abs(res.dual_objective - value) <= 1e-7 * max(1.0, abs(value))
    assert np.linalg.norm(A @ res.x - b) <= 1e-8 * max(1.0, np.linalg.norm(b))




@pytest.mark.parametrize("seed", range(3))
def test_newton_steps_with_a_big_cone_solve_the_unreduced_system(seed) -> None:
    """A cone of 25 rows (formed densely, its W⁻² as G_bᵀG_b plus a rank-2 term) beside
    small ones, at a random interior scaling: without refinement the step already
    satisfies P Δx + AᵀΔy + GᵀΔz = r_x, A Δx = r_y and G Δx − W²Δz = r_z (the dense
    textbook system) to 1e-9."""
    from seethrough.solvers._cone_ipm import _KKT

    rng = np.random.default_rng(200 + seed)
    n, n_lin, dims = 7, 4, [3, 25]
    cones = _Cones(n_lin, dims)
    G = rng.standard_normal((cones.size, n))
    A = rng.standard_normal((2, n))
    M = rng.standard_normal((n, n))
    prob = ConeProblem(q=np.zeros(n), G=sp.csr_array(G), h=np.zeros(cones.size),
                       n_linear=n_lin, soc_dims=dims, A=sp.csr_array(A), b=np.zeros(2),
                       P=M.T @ M if seed else None)
    sc = _Scaling(cones, _interior(cones, rng), _interior(cones, rng))
    kkt = _KKT(prob, sc, cones)
    rx, ry, rz = rng.standard_normal(n), rng.standard_normal(2), rng.standard_normal(cones.size)
    dx, dy, dz = kkt.solve(rx, ry, rz, refine=0)
    W2 = np.column_stack([sc.apply(sc.apply(e)) for e in np.eye(cones.size)])
    P = np.zeros((n, n)) if prob.P is None else prob.P
    scale = max(np.abs(rx).max(), np.abs(ry).max(), np.abs(rz).max())
    assert np.abs(P @ dx + A.T @ dy + G.T @ dz - rx).max() <= 1e-9 * scale
    assert np.abs(A @ dx - ry).max() <= 1e-9 * scale
    assert np.abs(G @ dx - W2 @ dz - rz).max() <= 1e-9 * scale * max(1.0, np.abs(W2).max())

@pytest.mark.parametrize(("seed", "trailing_f"), [(0, 0), (1, 0), (2, 0), (3, 0), (0, 2)])
def test_residual_rows_are_eliminated_with_their_private_variables(seed, trailing_f,
                                                                   monkeypatch) -> None:
    """QPs like the TV penalty's: x = (f, r), rows A f − c r = b with each r_i in its own
    row only and weighted by P, more rows (9) than f has entries (5), cones on f.  The
    Newton step eliminates r and the rows (a 5 × 5 factor, no 9 × 9 Schur complement),
    and the optimum is cvxpy + Clarabel's.  With an entry of f declared trailing
    (``trailing_f`` = 2 entries of f that no row reads and cones couple) the rows are
    still private but the trailing block is not diagonal: the plain Schur path is taken,
    on the whole x, and gives the same optimum."""
    import seethrough.solvers._cone_ipm as ipm

    rng = np.random.default_rng(100 + seed)
    n_f, m, n_lin, dims = 5, 9, 4, [3, 3]
    cones = _Cones(n_lin, dims)
    g_f = rng.standard_normal((cones.size, n_f))
    G = np.hstack([g_f, np.zeros((cones.size, m))])
    h = g_f @ rng.standard_normal(n_f) + _interior(cones, rng)
    a_f = rng.standard_normal((m, n_f))
    if trailing_f:
        a_f[:, n_f - trailing_f:] = 0.0
    c = rng.uniform(0.5, 2.0, m) * rng.choice([-1.0, 1.0], m)
    A = np.hstack([a_f, np.diag(c)])
    b = rng.standard_normal(m)
    weights = rng.uniform(0.1, 10.0, m)
    P = np.diag(np.concatenate([np.zeros(n_f), weights]))
    q = np.concatenate([-(g_f.T @ _interior(cones, rng)), np.zeros(m)])
    seen = []
    original = ipm._KKT.__init__

    def spy(self, *args, **kwargs):
        original(self, *args, **kwargs)
        seen.append((self.private is not None, self.chol[0].shape[0]))

    monkeypatch.setattr(ipm._KKT, "__init__", spy)
    res = solve(ConeProblem(q=q, G=sp.csr_array(G), h=h, n_linear=n_lin, soc_dims=dims,
                            A=sp.csr_array(A), b=b, P=sp.csr_array(P),
                            n_dense=n_f - trailing_f))
    if trailing_f:
        assert seen and all(not private and size == n_f + m for private, size in seen)
    else:
        assert seen and all(private and size == n_f for private, size in seen)
    value = _clarabel_optimum(q, G, h, n_lin, dims, A, b,
                              lambda x: 0.5 * cp.sum(cp.multiply(weights, x[n_f:] ** 2)))
    assert res.converged
    assert abs(res.primal_objective - value) <= 1e-7 * max(1.0, abs(value))
    assert abs(res.dual_objective - value) <= 1e-7 * max(1.0, abs(value))
    assert np.linalg.norm(A @ res.x - b) <= 1e-8 * max(1.0, np.linalg.norm(b))


def test_rows_without_private_variables_keep_the_schur_complement() -> None:
    """Equality rows on f alone (the TV equality) and rows whose variable is shared or in
    a cone are not eliminated that way."""
    from seethrough.solvers._cone_ipm import _private_columns

    G = sp.csr_array(np.hstack([np.eye(3), np.zeros((3, 2))]))
    P = sp.diags_array([0.0, 0.0, 0.0, 1.0, 1.0]).tocsr()
    own = sp.csr_array(np.array([[1.0, 0, 0, -1, 0], [0, 1, 0, 0, -2]]))
    cols, c, a_f = _private_columns(own, G, P, 3)
    np.testing.assert_array_equal(cols, [3, 4])
    np.testing.assert_array_equal(c, [-1.0, -2.0])
    np.testing.assert_array_equal(a_f.toarray(), own.toarray()[:, :3])
    shared = sp.csr_array(np.array([[1.0, 0, 0, -1, 0], [0, 1, 0, -1, 0]]))
    f_only = sp.csr_array(np.array([[1.0, 1, 0, 0, 0]]))
    in_cone = sp.csr_array(np.hstack([np.eye(3), np.eye(3)[:, :2]]))
    assert _private_columns(shared, G, P, 3) is None
    assert _private_columns(f_only, G, P, 3) is None
    assert _private_columns(own, in_cone, P, 3) is None
    assert _private_columns(own, G, None, 3) is None

# Random problems of experiments.random_problems that ADMM alone left at max_iter = 5,000
# (the tv_random_problems table), with the cvxpy optimum at status "optimal".
_STALLED = [
    (2555704464, "equality"),   # 10 × 10, isotropic, f ≥ 0, empty rays: gap 7e-6
    (689515658, "equality"),    # 8 × 8, isotropic, f ≥ 0, a row of zero cells
    (61707033, "ball"),         # 4 × 4, isotropic, f ≥ 0, repeated rays
    (2344194165, "penalty"),    # 8 × 8, anisotropic, data ~1e6, μ = 1
    (1635012692, "penalty"),    # 5 × 5, anisotropic, f ≥ 0, empty rays, data ~1e6
    (411442793, "penalty"),     # 4 × 4, isotropic, f ≥ 0, μ = 1e6
]


@pytest.mark.parametrize(("seed", "constraint"), _STALLED)
def test_problems_admm_left_uncertified_are_certified_at_the_cvxpy_optimum(seed,
                                                                           constraint) -> None:
    """After 500 iterations (at most 144 cells) the interior point method takes over; its point and
    multipliers certify tol = 1e-6 (ADMM's default stopping rule), at cvxpy's optimum."""
    from experiments.random_problems import random_tv_problem

    p = random_tv_problem(seed, constraint)
    A, b, grid, kw = p["A"], p["b"], p["grid"], p["kwargs"]
    out = tv(A, b, grid, **kw)
    assert out.status == OPTIMAL
    assert out.info["stage"] == "cone ipm"
    assert grid[0] * grid[1] <= 144 and out.n_iter == cone_module.wait(grid[0] * grid[1]) == 500
    assert out.info["gap"] <= 1e-6
    assert_at_cvxpy_optimum(out, A, b, grid, kw, rtol=1e-5)


def test_the_slow_isotropic_nonneg_reference_problem_is_certified() -> None:
    """fig13 16² coordinated, isotropic, f ≥ 0, equality: ADMM alone ends at max_iter =
    3,000 uncertified (previous test module); the cone stage reaches the stored optimum."""
    ref = reference.load("fig13-16-coordinated-noiseless")
    sol = ref.solutions["isotropic-equality-periodic-nonneg"]
    out = tv(ref.A, ref.b, ref.grid, max_iter=3000, **sol.kwargs)
    assert out.status == OPTIMAL and out.info["stage"] == "cone ipm"
    assert abs(out.objective - sol.objective) <= 1e-6 * sol.objective
    assert out.info["lower_bound"] <= sol.objective * (1 + 1e-8)
    assert np.linalg.norm(ref.A @ out.x.ravel() - ref.b) <= 1e-9 * np.linalg.norm(ref.b)
    assert out.x.min() >= 0.0


def test_a_cone_stage_that_fails_hands_back_to_admm(monkeypatch) -> None:
    """The interior point method returns nothing: ADMM goes on from its best point for the
    rest of max_iter and ends as without the stage (max_iter, a valid certified gap)."""
    from experiments.random_problems import random_tv_problem

    monkeypatch.setattr(cone_module, "solve_cone", lambda s, first: None)
    p = random_tv_problem(2344194165, "penalty")
    A, b, grid, kw = p["A"], p["b"], p["grid"], p["kwargs"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        out = tv(A, b, grid, max_iter=1500, **kw)
    assert out.status == MAX_ITER
    assert out.n_iter == 1500 and len(out.history) == 1500
    ref = formulations.tv(A, b, grid, **kw)
    assert ref.status == OPTIMAL
    true_gap = (out.objective - ref.objective) / out.objective  # the certificate's scale
    assert -1e-8 <= true_gap <= out.info["gap"]


def test_a_cone_answer_that_does_not_certify_is_not_taken(monkeypatch) -> None:
    """A difference field with the wrong sign beside the method's own data multiplier y
    (whose dual value alone is the optimum: a certificate that did not check Dᵀz = Aᵀy
    would accept it) certifies nothing, and the run is not reported optimal on its
    account."""
    from experiments.random_problems import random_tv_problem

    real = cone_module.dual_pair

    def wrong_field(s, res, maps):
        z, y = real(s, res, maps)
        return -z, y

    monkeypatch.setattr(cone_module, "dual_pair", wrong_field)
    p = random_tv_problem(2344194165, "penalty")
    A, b, grid, kw = p["A"], p["b"], p["grid"], p["kwargs"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        out = tv(A, b, grid, max_iter=1000, **kw)
    ref = formulations.tv(A, b, grid, **kw)
    assert out.info["lower_bound"] <= ref.objective * (1 + 1e-8)
    assert out.info.get("stage") != "cone ipm"
    if out.status == OPTIMAL:  # certified by ADMM's own multipliers later on
        assert out.objective <= ref.objective * (1 + 1e-6)


def test_noiseless_isotropic_nonneg_data_at_28_squared_are_certified() -> None:
    """28² random rays at 15 %, isotropic, f ≥ 0, equality: ADMM's stages ended at
    max_iter = 5,000 uncertified (0.9 s); above 576 cells the cone stage comes at the end
    of the run and reaches cvxpy's optimum."""
    from tests.conftest import random_fig13_instance

    grid, A, b = random_fig13_instance(28, 0)
    kw = {"norm": "isotropic", "nonneg": True}
    assert cone_module.wait(grid.n) is None
    out = tv(A, b, grid, **kw)
    assert out.status == OPTIMAL and out.info["stage"] == "cone ipm"
    assert out.n_iter == 5000  # the default max_iter, spent
    assert out.x.min() >= 0.0
    assert np.linalg.norm(A @ out.x.ravel() - b) <= 1e-9 * np.linalg.norm(b)
    assert_at_cvxpy_optimum(out, A, b, grid, kw, rtol=1e-5)


@pytest.mark.parametrize("constraint", ["equality", "ball", "penalty"])
def test_random_corner_cases_through_the_cone_stage_against_cvxpy(monkeypatch,
                                                                 constraint) -> None:
    """The stage forced after 10 iterations on 15 random problems of each constraint
    (4² to 16²: repeated, empty and zero-cell-only rays, zero masks, data scaled by 1e±6,
    contradictory data): no certified bound above cvxpy's optimum, no certified objective
    above it by more than 1e-5, every problem cvxpy solves is certified, and most of them
    by this stage."""
    from experiments.random_problems import random_tv_problem

    monkeypatch.setattr(cone_module, "wait", lambda cells, constraint="equality": 10)
    through, solved = 0, 0
    for seed in range(1000, 1015):
        p = random_tv_problem(seed, constraint)
        A, b, grid, kw = p["A"], p["b"], p["grid"], p["kwargs"]
        out = tv(A, b, grid, **kw)
        try:
            ref = formulations.tv(A, b, grid, **kw)
        except formulations.InfeasibleProblemError:
            assert out.status == "infeasible"
            continue
        if ref.status != OPTIMAL:
            continue  # optimal_inaccurate: no verdict
        solved += 1
        assert out.status == OPTIMAL, seed
        # (Problems decided at once, f = 0 with TV 0, carry no bound.)
        assert out.info.get("lower_bound", 0.0) <= ref.objective * (1 + 1e-8) + 1e-12, seed
        assert out.objective - ref.objective <= 1e-5 * abs(ref.objective), seed
        through += out.info.get("stage") == "cone ipm"
    assert solved >= 8 and through >= solved // 2


def test_the_penalty_waits_2000_iterations_up_to_1024_cells() -> None:
    """The penalty's cheaper method comes after 2,000 iterations on 577-1,024 cells; the
    other constraints wait for the end of the run there."""
    assert cone_module.wait(1024, "penalty") == cone_module.wait(577, "penalty") == 2000
    assert cone_module.wait(576, "penalty") == cone_module.wait(576) == 2000
    assert cone_module.wait(144, "penalty") == cone_module.wait(144, "ball") == 500
    assert cone_module.wait(577, "ball") is None and cone_module.wait(1024) is None
    assert cone_module.wait(1025, "penalty") is None


def test_the_stage_is_offered_only_to_small_problems() -> None:
    """Unknown cells up to MAX_CELLS; rays up to MAX_ROWS for the ball (the equality's
    kept rows are bounded by the cells, and the penalty's are eliminated with their
    residual variables)."""
    from types import SimpleNamespace

    def state(cells, rows, constraint):
        return SimpleNamespace(keep=np.arange(cells), A_eff=sp.csr_array((rows, cells)),
                               constraint=constraint)

    top, rows = cone_module.MAX_CELLS, cone_module.MAX_ROWS
    assert cone_module.available(state(top, 10, "penalty"))
    assert not cone_module.available(state(top + 1, 10, "penalty"))
    assert not cone_module.available(state(top, 0, "equality"))
    assert cone_module.available(state(64, rows, "ball"))
    assert not cone_module.available(state(64, rows + 1, "ball"))
    assert cone_module.available(state(64, rows + 1, "penalty"))
    assert cone_module.available(state(64, rows + 1, "equality"))
