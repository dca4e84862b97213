"""The dual certificate of the fast TV solver: repaired fields are dual feasible, bounds valid."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from seethrough import Grid
from seethrough.maps import builtin_map
from seethrough.rays import ray_matrix
from seethrough.sampling import sample
from seethrough.solvers import _tv_certificate as cert_module
from seethrough.solvers._tv_certificate import Repairer, certify
from seethrough.solvers._tv_kernels import grad
from tests.conftest import dense_difference

formulations = pytest.importorskip("formulations")


@pytest.fixture(scope="module")
def face():
    """A 12 × 12 anisotropic equality problem, its cvxpy optimum and the optimum's flat edges."""
    grid = Grid((12, 12))
    tx, rx = sample(grid, "random", rate=25.0, seed=4)
    A = ray_matrix(grid, tx, rx).tocsr()
    alpha = builtin_map("fig13", grid.shape).astype(float).ravel()
    b = A @ alpha
    ref = formulations.tv(A, b, grid, norm="anisotropic", constraint="equality",
                          boundary="periodic")
    x = np.asarray(ref.x, dtype=float).reshape(grid.shape)
    g = grad(x, True).ravel()
    flat = np.flatnonzero(np.abs(g) <= 1e-6 * np.abs(g).max())
    # The dual LP, max bᵀy s.t. Dᵀz = Aᵀy, |z| ≤ 1, solved by HiGHS: an optimal dual pair.
    n, m = grid.n, A.shape[0]
    D = dense_difference(grid.shape, True)
    lp = linprog(np.concatenate([np.zeros(2 * n), -b]),
                 A_eq=np.hstack([D.T, -A.toarray().T]), b_eq=np.zeros(n),
                 bounds=[(-1.0, 1.0)] * (2 * n) + [(None, None)] * m, method="highs")
    assert lp.status == 0
    return {"A": A, "b": b, "x": x, "g": g, "flat": flat, "optimum": ref.objective,
            "shape": grid.shape, "D": D, "z_star": lp.x[:2 * n], "y_star": lp.x[2 * n:],
            "dual_optimum": -lp.fun}


def _perturbed(face, amplitude: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The optimal dual pair with noise of ``amplitude`` on z's free edges and on y."""
    rng = np.random.default_rng(seed)
    z0 = face["z_star"].copy()
    z0[face["flat"]] += rng.uniform(-amplitude, amplitude, face["flat"].size)
    y = face["y_star"] + 0.1 * amplitude * rng.standard_normal(face["y_star"].size)
    return z0.reshape(2, *face["shape"]), y


def _kwargs(face) -> dict:
    n = face["shape"][0] * face["shape"][1]
    rep = Repairer(face["shape"], True, np.arange(n), face["flat"])
    return {"A_u": face["A"], "AT_u": face["A"].T.tocsr(), "repairer": rep,
            "isotropic": False, "nonneg": False}


def test_an_optimal_dual_pair_certifies_the_optimum(face) -> None:
    """HiGHS's optimal dual pair goes through the repair unchanged: γ = 1, no residual,
    and its bound is cvxpy's optimum."""
    assert face["dual_optimum"] == pytest.approx(face["optimum"], rel=1e-7)
    out = certify(face["z_star"].reshape(2, *face["shape"]), face["y_star"], n_project=20,
                  **_kwargs(face))
    assert out.gamma == pytest.approx(1.0, abs=1e-7)
    assert out.infeasibility <= 1e-7
    assert face["b"] @ out.y / out.gamma == pytest.approx(face["optimum"], rel=1e-6)


@pytest.mark.parametrize("n_project", [0, 20])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_repaired_field_is_dual_feasible_and_its_bound_is_below_the_optimum(face, n_project,
                                                                           seed) -> None:
    """certify's (z/γ, y/γ): |z/γ| ≤ 1, the reported residual of Dᵀz = Aᵀy is the true one,
    and weak duality puts bᵀy/γ − residual·‖x‖₁ below the cvxpy optimum."""
    A, b, shape, D = face["A"], face["b"], face["shape"], face["D"]
    n = shape[0] * shape[1]
    # A dual pair off the optimum (the correction and the projections have work), and a
    # field far outside the box (the projections are skipped).
    z0, y = _perturbed(face, 0.2, seed)
    if seed == 2:
        z0 = np.sign(face["g"])
        z0[face["flat"]] = np.random.default_rng(7).uniform(-1.3, 1.3, face["flat"].size)
        z0 = z0.reshape(2, *shape)
        y = np.linalg.lstsq(A.toarray().T, D.T @ z0.ravel(), rcond=None)[0]
    out = certify(z0, y, n_project=n_project, **_kwargs(face))
    z = out.z.ravel()
    assert out.gamma == pytest.approx(max(1.0, np.abs(z).max()), rel=1e-12)
    assert np.abs(z / out.gamma).max() <= 1.0 + 1e-12
    # The field only moved on the free (flat) edges (elsewhere by rounding: the projection
    # of HiGHS's 1 + 4e-16 and the relaxation's overshoot).
    fixed = np.setdiff1d(np.arange(2 * n), face["flat"])
    np.testing.assert_allclose(z[fixed], z0.ravel()[fixed], rtol=0, atol=1e-14)
    residual = np.abs(D.T @ z - A.toarray().T @ out.y).max()
    assert out.infeasibility == pytest.approx(residual, rel=1e-6, abs=1e-12)
    bound = (b @ out.y - out.infeasibility * np.abs(face["x"]).sum()) / out.gamma
    assert bound <= face["optimum"] * (1 + 1e-9)


def test_relaxed_projections_keep_the_divergence_and_lower_gamma(face, monkeypatch) -> None:
    """Over-relaxed projections stay on the affine set of the first correction (the same
    Dᵀz to rounding) and lower γ from where the correction alone leaves it, for ω = 1 and
    the default; both reach the same γ (measured: 1.08 → 1.005 on this face)."""
    D = face["D"]
    z0, y = _perturbed(face, 0.1, 1)
    kwargs = _kwargs(face)
    plain = certify(z0, y, n_project=0, **kwargs)
    assert 1.0 < plain.gamma < 1.5  # the projections have something to do
    gammas = {}
    for omega in (1.0, cert_module._OVER_RELAX):
        monkeypatch.setattr(cert_module, "_OVER_RELAX", omega)
        out = certify(z0, y, n_project=30, **kwargs)
        np.testing.assert_allclose(D.T @ out.z.ravel(), D.T @ plain.z.ravel(), atol=1e-10)
        assert out.gamma < 1.0 + 0.2 * (plain.gamma - 1.0)
        gammas[omega] = out.gamma
    assert gammas[1.0] == pytest.approx(gammas[cert_module._OVER_RELAX], abs=1e-3)


def _penalty_instance(zero_cells: bool, nonneg: bool, isotropic: bool):
    grid = Grid((8, 8))
    tx, rx = sample(grid, "random", rate=30.0, seed=3)
    A = ray_matrix(grid, tx, rx).tocsr()
    alpha = builtin_map("fig13", grid.shape).astype(float)
    zero = None
    if zero_cells:
        zero = np.zeros(grid.shape, dtype=bool)
        zero[0, :4] = zero[5, 6] = True
    b = A @ alpha.ravel() + 0.1 * np.random.default_rng(5).standard_normal(A.shape[0])
    kw = dict(norm="isotropic" if isotropic else "anisotropic", constraint="penalty",
              mu=20.0, boundary="periodic", zero=zero, nonneg=nonneg)
    return grid, A, b, kw


@pytest.mark.parametrize("isotropic", [False, True], ids=["l1", "l2"])
@pytest.mark.parametrize("nonneg", [False, True], ids=["free", "nonneg"])
@pytest.mark.parametrize("zero_cells", [False, True], ids=["all-unknown", "zero-cells"])
def test_residual_charge_bounds_what_the_residual_costs_at_the_optimum(zero_cells, nonneg,
                                                                      isotropic) -> None:
    """Weak duality with a dual residual r is P(f*) ≥ D(y) + rᵀf*, at the optimum f*: the
    charge, computed from a feasible point far from f* (0.2 f*, feasible for the penalty),
    must be at least −rᵀf* (with f* from cvxpy) for every residual the bound may meet
    (with every cell unknown, residuals that sum to 0): random sparse ones, and ones set
    against f* where it is large, which ‖r‖∞ ‖0.2 f*‖₁ undercharges."""
    import importlib

    tv_module = importlib.import_module("seethrough.solvers.tv")
    grid, A, b, kw = _penalty_instance(zero_cells, nonneg, isotropic)
    ref = formulations.tv(A, b, grid, **kw)
    assert ref.status == "optimal"
    s = tv_module._ADMM(A, b, grid.shape, eps=None, tol=1e-6, **kw)
    s.setup()
    f_star = np.asarray(ref.x, dtype=float).ravel()[s.keep]
    primal = s.objective(0.2 * np.asarray(ref.x, dtype=float).reshape(grid.shape))
    rng = np.random.default_rng(int(zero_cells) + 2 * int(nonneg) + 4 * int(isotropic))
    gtz = rng.standard_normal(s.keep.size)
    old_short = 0
    for k in range(50):
        r = rng.standard_normal(s.keep.size) * (rng.random(s.keep.size) < 0.2)
        if k % 2:
            # Set against the optimum where it is large.
            large = np.abs(f_star) > 0.5 * np.abs(f_star).max()
            r = -(0.5 + rng.random(s.keep.size)) * np.sign(f_star) * large
        if not zero_cells:
            r -= r.mean()
        cost = -float(r @ f_star)
        charge = s._residual_charge(r, gtz, primal)
        assert charge >= cost - 1e-9 * np.abs(r).sum()
        bad = np.maximum(-r, 0.0) if nonneg else np.abs(r)
        old_short += bad.max() * np.abs(0.2 * f_star).sum() < cost
    if zero_cells and not isotropic:
        assert old_short > 0  # residuals drawn here that ‖r‖∞ ‖x‖₁ undercharges

def test_empty_rays_do_not_certify_a_point_above_the_optimum() -> None:
    """A 4 × 4 isotropic penalty problem with zero cells and two empty rays (found by a
    randomized comparison with cvxpy): the face dual at iteration 10 left a residual,
    whose old charge let it certify a point 0.3 % above the optimum with gap 0."""
    from seethrough.solvers import tv

    A = np.zeros((4, 16))
    A[0, [2, 6, 9, 10, 13]] = [0.453028635653273, 0.4530286356532731, 0.30996696123644973,
                               0.14306167441682321, 0.4530286356532732]
    A[1, [0, 4, 5, 9, 10, 14, 15]] = [0.5999628967083761, 0.029506371969264436,
                                      0.5704565247391118, 0.05901274393852887,
                                      0.5409501527698471, 0.08851911590779331,
                                      0.5114437808005832]
    b = np.array([0.738723399265811, 0.05214377382914769, 0.0, 0.0])
    zero = np.zeros((4, 4), dtype=bool)
    for i, j in [(0, 0), (0, 2), (0, 3), (1, 2), (2, 1), (2, 2)]:
        zero[i, j] = True
    kw = dict(norm="isotropic", constraint="penalty", mu=52.2881187326514,
              boundary="periodic", zero=zero, nonneg=False)
    out = tv(A, b, (4, 4), tol=1e-6, **kw)
    ref = formulations.tv(A, b, (4, 4), **kw)
    assert out.status == "optimal"
    assert out.info["lower_bound"] <= ref.objective * (1 + 1e-8)
    assert abs(out.objective - ref.objective) <= 1e-5 * ref.objective


def _masked_noisy_instance(seed: int, constraint: str):
    """A 6 × 6 map with a quarter of its cells known to be 0 (as laser-known free cells
    are in the integrated method) and noisy random rays."""
    rng = np.random.default_rng(seed)
    grid = Grid((6, 6))
    tx, rx = sample(grid, "random", rate=float(rng.uniform(20, 120)), seed=seed)
    A = ray_matrix(grid, tx, rx).tocsr()
    alpha = builtin_map("fig13", grid.shape).astype(float)
    zero = rng.random(grid.shape) < 0.25
    b = A @ alpha.ravel() + 0.05 * rng.standard_normal(A.shape[0])
    kw = dict(norm=["anisotropic", "isotropic"][seed % 2], constraint=constraint,
              boundary=["periodic", "neumann"][(seed // 2) % 2], zero=zero, nonneg=False)
    if constraint == "penalty":
        kw["mu"] = float(10 ** rng.uniform(-1, 1))
    else:
        kw["eps"] = 0.1 * float(np.linalg.norm(b))
    return grid, A, b, kw


@pytest.mark.parametrize(("constraint", "seed"),
                         [("penalty", 3), ("penalty", 25), ("penalty", 37), ("ball", 5)])
def test_noisy_problems_with_zero_cells_certify_through_the_points_multiplier(constraint,
                                                                              seed) -> None:
    """With zero cells the multiplier fitted to ADMM's field left certified gaps of
    0.15-0.5 (penalty) and 4e-6 (ball) after 2,000 iterations, at objectives already right
    to 1e-8; the point's multiplier (μ(b − A f), or λ(b − A f) for the ball) certifies
    them at tol = 1e-6, below cvxpy's optimum."""
    from seethrough.solvers import tv

    grid, A, b, kw = _masked_noisy_instance(seed, constraint)
    out = tv(A, b, grid, tol=1e-6, max_iter=2000, **kw)
    ref = formulations.tv(A, b, grid, **kw)
    assert ref.status == "optimal"
    assert out.status == "optimal"
    assert out.info["gap"] <= 1e-6
    assert out.info["lower_bound"] <= ref.objective + 1e-8 * abs(ref.objective)
    assert abs(out.objective - ref.objective) <= 2e-6 * abs(ref.objective)


def _nearly_constant_instance(seed: int):
    """6 × 6, two to seven rays, μ = 1e-6-1e-4 against data of size 100: the optimum is
    a map close to a constant (TV outweighs the data term)."""
    rng = np.random.default_rng(seed)
    grid = Grid((6, 6))
    tx, rx = sample(grid, "random", rate=float(rng.uniform(5, 20)), seed=seed)
    A = ray_matrix(grid, tx, rx).tocsr()
    alpha = builtin_map("fig13", grid.shape).astype(float)
    b = 100.0 * (A @ alpha.ravel() + 0.05 * rng.standard_normal(A.shape[0]))
    kw = dict(norm=["anisotropic", "isotropic"][seed % 2], constraint="penalty",
              boundary=["periodic", "neumann"][(seed // 2) % 2], nonneg=False,
              mu=float(10 ** rng.uniform(-6, -4)))
    return grid, A, b, kw


@pytest.mark.parametrize("case", ["two rays, seed 3", "two rays, seed 11", "4 x 4, b x 1e6"])
def test_penalty_optima_near_a_constant_certify_through_the_constant_shift(case) -> None:
    """ADMM moves the constant mode through the data split only: with μ‖a‖² small these
    runs ended at max_iter 231, 6,880 and 77 times above cvxpy's optimum.  The candidate
    shifted by its best constant (exact, or a golden-section search with zero cells)
    certifies them at tol = 1e-6, below cvxpy's optimum."""
    from experiments.random_problems import random_tv_problem
    from seethrough.solvers import tv

    if case.startswith("4 x 4"):  # two rays, data scaled by 1e6, μ = 3.5e-6
        p = random_tv_problem(1318527183, "penalty")
        A, b, grid, kw = p["A"], p["b"], p["grid"], p["kwargs"]
    else:
        grid, A, b, kw = _nearly_constant_instance(int(case.rsplit(" ", 1)[1]))
    out = tv(A, b, grid, tol=1e-6, max_iter=3000, **kw)
    ref = formulations.tv(A, b, grid, **kw)
    assert ref.status == "optimal"
    assert out.status == "optimal"
    assert out.info["lower_bound"] <= ref.objective + 1e-8 * abs(ref.objective)
    assert abs(out.objective - ref.objective) <= 2e-6 * abs(ref.objective)


@pytest.mark.parametrize("seed", range(8))
def test_constant_shift_is_the_best_constant_by_a_dense_scan(seed) -> None:
    """``_shifted`` against the objective evaluated on 20,001 constants around its answer
    (zero cells, both norms and boundaries, f ≥ 0 or not): none is lower by more than
    rounding, and the point is never worse than the unshifted one."""
    import importlib

    from seethrough.operators import difference_matrix

    tv_module = importlib.import_module("seethrough.solvers.tv")
    rng = np.random.default_rng(100 + seed)
    grid = Grid((5, 7))
    tx, rx = sample(grid, "random", rate=float(rng.uniform(10, 40)), seed=seed)
    A = ray_matrix(grid, tx, rx).tocsr()
    zero = rng.random(grid.shape) < (0.0 if seed == 0 else 0.3)
    nonneg = bool(seed % 3 == 2)
    kw = dict(norm=["anisotropic", "isotropic"][seed % 2], constraint="penalty",
              boundary=["periodic", "neumann"][(seed // 2) % 2], zero=zero, nonneg=nonneg,
              mu=float(10 ** rng.uniform(-3, 1)))
    b = A @ rng.uniform(0, 2, grid.n) + 5.0
    s = tv_module._ADMM(A, b, grid.shape, eps=None, tol=1e-6, **kw)
    s.setup()
    x_u = rng.uniform(0, 1, s.keep.size)
    # The objective written out: dense differences of the embedded map (Eq. 16) plus
    # (μ/2)‖A f − b‖².
    bnd = kw["boundary"]
    ny, nx = grid.shape
    d = np.vstack([np.kron(np.eye(ny), difference_matrix(nx, bnd).toarray()),
                   np.kron(difference_matrix(ny, bnd).toarray(), np.eye(nx))])
    Ad = A.toarray()

    def objective(c: float) -> float:
        f = np.zeros(grid.n)
        f[s.keep] = x_u + c
        g = (d @ f).reshape(2, -1)
        tv = np.hypot(g[0], g[1]).sum() if kw["norm"] == "isotropic" else np.abs(g).sum()
        return float(tv + 0.5 * kw["mu"] * np.sum((Ad @ f - b) ** 2))

    shifted = s._shifted(x_u.copy())
    c = float(np.mean(shifted - x_u))
    np.testing.assert_allclose(shifted - x_u, c, atol=1e-12)
    best = objective(c)
    assert best <= objective(0.0) + 1e-12 * abs(objective(0.0))
    scan = c + np.linspace(-2.0, 2.0, 20001) * max(abs(c), 1.0)
    if nonneg:
        scan = scan[scan >= -x_u.min()]
    assert best <= min(objective(t) for t in scan) + 1e-9 * abs(best)


def test_an_optimum_of_zero_certifies_through_the_zero_multiplier() -> None:
    """A 4 × 4 isotropic ball of radius 7e4 around data of 1e6 (two rays): a constant map
    is inside it, so cvxpy's optimum is 0.  ADMM reaches TV ≈ 1e-9 at once, but its
    multipliers' bounds cancel badly (the best was −150): the run ended at max_iter =
    5,000 with a "gap" of 1e5.  The multiplier 0 (P ≥ 0) certifies it."""
    import formulations
    from experiments.random_problems import random_tv_problem
    from seethrough.solvers import tv

    p = random_tv_problem(1318527183, "ball")
    A, b, grid, kw = p["A"], p["b"], p["grid"], p["kwargs"]
    ref = formulations.tv(A, b, grid, **kw)
    assert ref.status == "optimal" and abs(ref.objective) <= 1e-6
    out = tv(A, b, grid, tol=1e-6, max_iter=2000, **kw)
    assert out.status == "optimal"
    assert out.info["lower_bound"] == 0.0
    assert not np.any(out.info["y"])
    assert 0.0 <= out.objective <= 1e-8  # the data are 1e5-1e6
    assert np.linalg.norm(A @ out.x.ravel() - b) <= kw["eps"] * (1 + 1e-6)


@pytest.mark.parametrize("constraint", ["equality", "ball", "penalty"])
def test_a_constant_map_that_fits_is_certified_before_any_iteration(constraint) -> None:
    """One ray across an 8 × 8 map with f ≥ 0 (``tv_random_problems`` seed 1775936117):
    the constant map c = b/ℓ (ℓ the ray's length in the map) fits the ray exactly and has
    TV 0, the least any map has, so it is the optimum of all three problems.  ADMM reached
    it only to rounding (TV 1e-14-7e-11) and ended at max_iter = 5,000."""
    from experiments.random_problems import random_tv_problem
    from seethrough.solvers import tv

    p = random_tv_problem(1775936117, constraint)
    A, b, grid, kw = p["A"], p["b"], p["grid"], p["kwargs"]
    assert A.shape[0] == 1 and kw["nonneg"] and kw.get("zero") is None
    out = tv(A, b, grid, **kw)
    c = b[0] / A.sum()
    assert out.status == "optimal" and out.n_iter == 0
    assert out.objective == 0.0 and out.info["lower_bound"] == 0.0
    np.testing.assert_allclose(out.x, np.full(grid, c), rtol=1e-14)
    assert abs(float((A @ out.x.ravel())[0]) - b[0]) <= 1e-14 * abs(b[0])


def test_a_constant_map_is_not_taken_where_it_does_not_fit() -> None:
    """Two rays whose data no constant fits (the rows sums 1 and 1, the data 0 and 1): the
    constant map is not feasible, and the optimum (by cvxpy) is still found."""
    import formulations
    from seethrough.solvers import tv

    A = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    b = np.array([0.0, 1.0])
    out = tv(A, b, (2, 2), boundary="neumann")
    ref = formulations.tv(A, b, (2, 2), boundary="neumann")
    assert out.status == "optimal" and out.n_iter > 0
    assert abs(out.objective - ref.objective) <= 1e-6 * ref.objective
