"""The cvxpy ground truth: every variant checked against an independent reference.

References used: TV values computed by hand; ``cvxpy.tv`` (its own atom);
an LP solved by HiGHS (scipy) for anisotropic TV; the closed form of Eq. 11
computed densely; NNLS (scipy) for the non-negative MAP; and the duality-gap
certificates, whose dual bound is itself checked not to be vacuous.
"""

from __future__ import annotations

import itertools
import math

import cvxpy as cp
import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import linprog, nnls

import formulations
from formulations import certificates
from seethrough import Grid
from seethrough.solution import USABLE_STATUSES

NORMS = ("anisotropic", "isotropic")
CONSTRAINTS = ("equality", "ball", "penalty")
BOUNDARIES = ("periodic", "neumann")

# Clarabel runs at 1e-9 gap / feasibility; the certificates' figures are then ~1e-9 too.
GAP_TOL = 1e-7
FEAS_TOL = 1e-7


# ----------------------------------------------------------------------------- test data
def _rays(shape: tuple[int, int], m: int, rng: np.random.Generator) -> sp.csr_array:
    """A ray-like matrix: chords between random points on the grid border.

    Lengths are approximated by sampling each chord at 400 points (a simple
    local generator, independent of seethrough.rays; exactness is irrelevant
    to the formulation tests).
    """
    ny, nx = shape
    perimeter = rng.random((m, 2)) * 2 * (nx + ny)

    def border(s: np.ndarray) -> np.ndarray:
        s = s % (2 * (nx + ny))
        return np.select(
            [s < nx, s < nx + ny, s < 2 * nx + ny],
            [np.stack([s, 0 * s], -1).T, np.stack([nx + 0 * s, s - nx], -1).T,
             np.stack([2 * nx + ny - s, ny + 0 * s], -1).T],
            np.stack([0 * s, 2 * (nx + ny) - s], -1).T,
        ).T

    start = border(perimeter[:, 0])
    end = border(perimeter[:, 0] + nx / 2 + perimeter[:, 1] / 2)  # never the same point
    t = (np.arange(400) + 0.5) / 400
    pts = start[:, None, :] + t[None, :, None] * (end - start)[:, None, :]
    ix = np.clip(np.floor(pts[..., 0]).astype(int), 0, nx - 1)
    iy = np.clip(np.floor(pts[..., 1]).astype(int), 0, ny - 1)
    step = np.linalg.norm(end - start, axis=1) / 400
    rows = np.repeat(np.arange(m), 400)
    A = sp.coo_array((np.repeat(step, 400) * np.log10(np.e), (rows, (iy * nx + ix).ravel())),
                     shape=(m, ny * nx))
    return sp.csr_array(A)


def _instance(seed: int, shape=(8, 8), m=24, sigma0=0.05):
    rng = np.random.default_rng(seed)
    truth = np.zeros(shape)
    truth[2:5, 3:7] = 1.0
    truth[6, 1:3] = 0.5
    A = _rays(shape, m, rng)
    b_exact = A @ truth.ravel()
    b_noisy = b_exact + sigma0 * rng.standard_normal(m)
    zero = (truth == 0) & (rng.random(shape) < 0.5)
    return truth, A, b_exact, b_noisy, zero


def _tv_by_hand_loops(X: np.ndarray, norm: str, boundary: str) -> float:
    """TV of Eq. 16 with explicit loops (a textbook implementation)."""
    ny, nx = X.shape
    total = 0.0
    for i in range(ny):
        for j in range(nx):
            if j < nx - 1:
                dx = X[i, j + 1] - X[i, j]
            else:
                dx = X[i, j] - X[i, 0] if boundary == "periodic" else 0.0
            if i < ny - 1:
                dy = X[i + 1, j] - X[i, j]
            else:
                dy = X[i, j] - X[0, j] if boundary == "periodic" else 0.0
            total += abs(dx) + abs(dy) if norm == "anisotropic" else math.hypot(dx, dy)
    return total


# ----------------------------------------------------------------------------- TV values
# X = [[1, 2, 4], [0, 0, 3]] (row 0 first).  By hand:
#   periodic: dx rows (1, 2, 4-1=3), (0, 3, 3-0=3); dy = row1 - row0 = (-1, -2, -1) twice.
#   neumann:  dx rows (1, 2, 0), (0, 3, 0); dy = (-1, -2, -1) then (0, 0, 0).
HAND_X = np.array([[1.0, 2.0, 4.0], [0.0, 0.0, 3.0]])
HAND_TV = {
    ("anisotropic", "periodic"): 12.0 + 8.0,
    ("anisotropic", "neumann"): 6.0 + 4.0,
    ("isotropic", "periodic"): 3 * math.sqrt(2) + 2 * math.sqrt(10) + 1 + math.sqrt(13),
    ("isotropic", "neumann"): 3 * math.sqrt(2) + 4.0,
}


@pytest.mark.parametrize(("norm", "boundary"), list(HAND_TV))
def test_tv_value_of_a_hand_computed_image(norm, boundary):
    expected = HAND_TV[(norm, boundary)]
    # rtol: exact arithmetic on small integers, rounding only.
    assert formulations.tv_value(HAND_X, norm=norm, boundary=boundary) == pytest.approx(
        expected, rel=1e-14)
    assert _tv_by_hand_loops(HAND_X, norm, boundary) == pytest.approx(expected, rel=1e-14)


@pytest.mark.parametrize(("norm", "boundary"), list(HAND_TV))
def test_tv_problem_with_identity_measurements_has_the_hand_value(norm, boundary):
    # A = I leaves exactly one feasible image, so the optimum is TV(HAND_X).
    sol = formulations.tv(np.eye(6), HAND_X.ravel(), HAND_X.shape, norm=norm,
                          boundary=boundary)
    assert sol.status in USABLE_STATUSES
    np.testing.assert_allclose(sol.x, HAND_X, atol=1e-8)  # Clarabel feasibility ~1e-9
    assert sol.objective == pytest.approx(HAND_TV[(norm, boundary)], rel=1e-8)


def test_wraparound_sign_follows_eq16_and_leaves_tv_unchanged():
    dx, dy = formulations.forward_differences(HAND_X, boundary="periodic")
    # Eq. 16 prints F_last - F_first for the last difference.
    np.testing.assert_array_equal(dx[:, -1], HAND_X[:, -1] - HAND_X[:, 0])
    np.testing.assert_array_equal(dy[-1], HAND_X[-1] - HAND_X[0])
    flipped = np.abs(np.roll(HAND_X, -1, axis=1) - HAND_X)  # usual circular difference
    np.testing.assert_allclose(np.abs(dx), flipped, rtol=0, atol=0)


def test_isotropic_neumann_tv_equals_cvxpy_tv_of_the_edge_padded_image():
    rng = np.random.default_rng(3)
    X = rng.standard_normal((7, 5))  # not square: catches an axis mix-up
    padded = np.pad(X, ((0, 1), (0, 1)), mode="edge")
    expected = float(cp.tv(cp.Constant(padded)).value)
    # 1e-10: two summation orders of the same 35 square roots.
    assert formulations.tv_value(X, norm="isotropic", boundary="neumann") == pytest.approx(
        expected, abs=1e-10)
    F = cp.Variable(X.shape)
    F.value = X
    expr = formulations.tv_expression(F, norm="isotropic", boundary="neumann")
    assert float(expr.value) == pytest.approx(expected, abs=1e-10)


@pytest.mark.parametrize("boundary", BOUNDARIES)
def test_difference_matrices_match_loop_differences(boundary):
    rng = np.random.default_rng(4)
    X = rng.standard_normal((4, 6))
    Dx, Dy = formulations.differences.difference_matrices(X.shape, boundary=boundary)
    ny, nx = X.shape
    ex, ey = np.zeros_like(X), np.zeros_like(X)
    for i in range(ny):
        for j in range(nx):
            ex[i, j] = X[i, j + 1] - X[i, j] if j < nx - 1 else (
                X[i, j] - X[i, 0] if boundary == "periodic" else 0.0)
            ey[i, j] = X[i + 1, j] - X[i, j] if i < ny - 1 else (
                X[i, j] - X[0, j] if boundary == "periodic" else 0.0)
    np.testing.assert_allclose((Dx @ X.ravel()).reshape(X.shape), ex, atol=1e-15)
    np.testing.assert_allclose((Dy @ X.ravel()).reshape(X.shape), ey, atol=1e-15)


# ------------------------------------------------------------------- every TV variant
VARIANTS = list(itertools.product(NORMS, CONSTRAINTS, BOUNDARIES, ("plain", "zero", "nonneg")))


@pytest.mark.parametrize(("norm", "constraint", "boundary", "extra"), VARIANTS)
def test_every_tv_variant_solves_and_passes_its_certificate(norm, constraint, boundary, extra):
    truth, A, b_exact, b_noisy, zero = _instance(10)
    b = b_exact if constraint == "equality" else b_noisy
    m = A.shape[0]
    eps = formulations.ball_radius(0.05, m)
    mu = 200.0
    use_zero = zero if extra == "zero" else None
    sol = formulations.tv(A, b, (8, 8), norm=norm, constraint=constraint, eps=eps, mu=mu,
                          boundary=boundary, zero=use_zero, nonneg=extra == "nonneg")
    assert sol.status in USABLE_STATUSES
    assert sol.x.shape == (8, 8)
    assert sol.solver == "cvxpy/CLARABEL" and sol.n_iter > 0 and sol.solve_time > 0
    # Feasibility recomputed here, not read from the certificate.
    residual = np.linalg.norm(A @ sol.x.ravel() - b)
    if constraint == "equality":
        assert residual <= FEAS_TOL * max(1.0, np.linalg.norm(b))
    if constraint == "ball":
        assert residual <= eps * (1 + FEAS_TOL)
    if use_zero is not None:
        assert np.all(sol.x[zero] == 0)
    if extra == "nonneg":
        assert sol.x.min() >= 0
    # The objective is the formulation's, recomputed with the loop implementation.
    expected = _tv_by_hand_loops(sol.x, norm, boundary)
    if constraint == "penalty":
        expected += mu / 2 * residual**2
    assert sol.objective == pytest.approx(expected, rel=1e-12)
    cert = sol.info["certificate"]
    assert cert["relative_gap"] <= GAP_TOL
    assert cert["primal_residual"] <= FEAS_TOL * max(1.0, np.linalg.norm(b))
    # The dual bound never exceeds the primal value by more than the solver's accuracy.
    assert cert["dual_objective"] <= cert["primal_objective"] * (1 + GAP_TOL)


def _lp_anisotropic(A, b, shape, boundary, zero=None, nonneg=False):
    """min 1ᵀt s.t. −t ≤ D f ≤ t, A f = b (+ bounds), solved by HiGHS: an independent oracle."""
    ny, nx = shape
    n = ny * nx
    rows, cols, vals = [], [], []
    r = 0
    for axis in (1, 0):  # x then y
        for i in range(ny):
            for j in range(nx):
                k = i * nx + j
                last = (j == nx - 1) if axis == 1 else (i == ny - 1)
                nxt = (i * nx + j + 1) if axis == 1 else ((i + 1) * nx + j)
                first = (i * nx) if axis == 1 else j
                if not last:
                    rows += [r, r]
                    cols += [nxt, k]
                    vals += [1.0, -1.0]
                elif boundary == "periodic":
                    rows += [r, r]
                    cols += [k, first]
                    vals += [1.0, -1.0]
                r += 1
    D = sp.csr_array((vals, (rows, cols)), shape=(2 * n, n))
    eye = sp.eye_array(2 * n)
    c = np.concatenate([np.zeros(n), np.ones(2 * n)])
    A_ub = sp.vstack([sp.hstack([D, -eye]), sp.hstack([-D, -eye])])
    A_eq = sp.hstack([sp.csr_array(A), sp.csr_array((A.shape[0], 2 * n))])
    lower = np.concatenate([np.zeros(n) if nonneg else np.full(n, -np.inf), np.zeros(2 * n)])
    upper = np.full(3 * n, np.inf)
    if zero is not None:
        lower[:n][zero.ravel()] = 0.0
        upper[:n][zero.ravel()] = 0.0
    res = linprog(c, A_ub=A_ub, b_ub=np.zeros(4 * n), A_eq=A_eq, b_eq=b,
                  bounds=np.column_stack([lower, upper]), method="highs")
    assert res.status == 0
    return res.fun


@pytest.mark.parametrize("boundary", BOUNDARIES)
@pytest.mark.parametrize("extra", ["plain", "zero", "nonneg"])
def test_anisotropic_equality_matches_an_lp_solved_by_highs(boundary, extra):
    truth, A, b, _, zero = _instance(11)
    use_zero = zero if extra == "zero" else None
    sol = formulations.tv(A, b, (8, 8), boundary=boundary, zero=use_zero,
                          nonneg=extra == "nonneg")
    lp = _lp_anisotropic(A, b, (8, 8), boundary, use_zero, extra == "nonneg")
    assert sol.objective == pytest.approx(lp, rel=1e-7)  # both solvers at ~1e-9


@pytest.mark.parametrize("constraint", ["equality", "ball"])
def test_isotropic_neumann_matches_cvxpy_tv_formulation(constraint):
    truth, A, b_exact, b_noisy, _ = _instance(12)
    b = b_exact if constraint == "equality" else b_noisy
    eps = formulations.ball_radius(0.05, A.shape[0])
    sol = formulations.tv(A, b, (8, 8), norm="isotropic", constraint=constraint, eps=eps,
                          boundary="neumann")
    # cvxpy's own atom on the edge-padded variable: an independent formulation.
    F = cp.Variable((8, 8))
    wide = cp.hstack([F, F[:, 7:]])
    padded = cp.vstack([wide, wide[7:, :]])
    f = cp.vec(F, order="C")
    cons = [A @ f == b] if constraint == "equality" else [cp.norm(A @ f - b) <= eps]
    ref = cp.Problem(cp.Minimize(cp.tv(padded)), cons)
    ref.solve(solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    assert sol.objective == pytest.approx(ref.value, rel=1e-7)


def test_scs_and_osqp_agree_with_clarabel():
    truth, A, b, b_noisy, _ = _instance(13)
    ref = formulations.tv(A, b_noisy, (8, 8), constraint="penalty", mu=100.0)
    osqp = formulations.tv(A, b_noisy, (8, 8), constraint="penalty", mu=100.0, solver="osqp")
    scs = formulations.tv(A, b_noisy, (8, 8), constraint="penalty", mu=100.0, solver="SCS")
    assert osqp.solver == "cvxpy/OSQP" and scs.solver == "cvxpy/SCS"
    # OSQP (1e-9, polished) and SCS (1e-8) are first-order: agreement to 1e-5 relative.
    assert osqp.objective == pytest.approx(ref.objective, rel=1e-5)
    assert scs.objective == pytest.approx(ref.objective, rel=1e-5)


def test_certificate_is_not_vacuous():
    truth, A, b, _, _ = _instance(14)
    sol = formulations.tv(A, b, (8, 8))
    p, y = sol.info["p"], sol.info["y"]
    opts = {"norm": "anisotropic", "constraint": "equality", "boundary": "periodic"}
    # A feasible but worse point: move along the null space of A.
    null = np.linalg.svd(A.toarray())[2][-1]
    worse = sol.x + 0.3 * null.reshape(8, 8)
    cert = certificates.tv_certificate(A, b, (8, 8), worse, p=p, y=y, **opts)
    assert cert.primal_residual < 1e-8
    assert cert.gap > 1e-3 and cert.gap == pytest.approx(
        formulations.tv_value(worse) - formulations.tv_value(sol.x), rel=1e-4)
    # An infeasible point shows in the primal residual.
    cert = certificates.tv_certificate(A, b, (8, 8), sol.x + 0.1, p=p, y=y, **opts)
    assert cert.primal_residual > 1e-2


def test_prototyping_a_variant_from_tv_problem():
    truth, A, _, b, _ = _instance(15)
    eps = formulations.ball_radius(0.05, A.shape[0])
    problem, F = formulations.tv_problem(A, b, (8, 8), constraint="ball", eps=eps)
    assert F.shape == (8, 8)
    variant = cp.Problem(cp.Minimize(problem.objective.expr + 0.1 * cp.sum_squares(F)),
                         problem.constraints + [F <= 0.8])
    variant.solve(solver="CLARABEL")
    assert variant.status == cp.OPTIMAL
    assert F.value.max() <= 0.8 + 1e-7  # the added constraint holds
    assert np.linalg.norm(A @ F.value.ravel() - b) <= eps * (1 + 1e-7)
    base = formulations.tv(A, b, (8, 8), constraint="ball", eps=eps)
    assert variant.value >= base.objective  # a restricted problem with a larger objective


# ------------------------------------------------------------------------------ BCS MAP
def _prior(grid: Grid, zeta: float, sigma: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """R = (σσᵀ)∘S over the kept cells, centres written out from the grid definition."""
    iy, ix = np.divmod(np.flatnonzero(keep), grid.nx)
    cx = grid.origin[0] + (ix + 0.5) * grid.resolution
    cy = grid.origin[1] + (iy + 0.5) * grid.resolution
    d = np.hypot(cx[:, None] - cx[None, :], cy[:, None] - cy[None, :])
    s = sigma.ravel()[keep]
    return np.outer(s, s) * np.exp(-d / zeta)


BCS_CASES = list(itertools.product((0.2, 3.0), (0.0, 0.1), (False, True)))


@pytest.mark.parametrize(("zeta", "sigma0", "use_zero"), BCS_CASES)
def test_bcs_map_equals_the_closed_form_of_eq11(zeta, sigma0, use_zero):
    # ζ = 0.2 m on 0.5 m cells: S nearly diagonal; ζ = 3 m: S dense.
    truth, A, b_exact, b_noisy, zero = _instance(20)
    y = b_noisy if sigma0 > 0 else b_exact
    grid = Grid((8, 8), resolution=0.5)
    sigma = np.full((8, 8), 0.8)
    keep = ~zero.ravel() if use_zero else np.ones(64, bool)
    R = _prior(grid, zeta, sigma, keep)
    Au = A.toarray()[:, keep]
    if sigma0 > 0:
        posterior = np.linalg.inv(Au.T @ Au / sigma0**2 + np.linalg.inv(R))  # Eq. 11
        expected = posterior @ Au.T @ y / sigma0**2
    else:
        expected = R @ Au.T @ np.linalg.solve(Au @ R @ Au.T, y)
    sol = formulations.bcs_map(A, y, grid, zeta=zeta, sigma=sigma, sigma0=sigma0,
                               zero=zero if use_zero else None)
    assert sol.status in USABLE_STATUSES
    scale = np.abs(expected).max()
    # 1e-6: Clarabel at 1e-9 vs a dense inverse of a matrix with condition ≤ ~1e3.
    np.testing.assert_allclose(sol.x.ravel()[keep], expected, atol=1e-6 * scale)
    assert np.all(sol.x.ravel()[~keep] == 0)
    prior_term = 0.5 * expected @ np.linalg.solve(R, expected)
    data_term = np.sum((y - Au @ expected) ** 2) / (2 * sigma0**2) if sigma0 > 0 else 0.0
    assert sol.objective == pytest.approx(prior_term + data_term, rel=1e-6)
    cert = sol.info["certificate"]
    assert cert["relative_gap"] <= GAP_TOL and cert["primal_residual"] <= FEAS_TOL


@pytest.mark.parametrize("zeta", [0.2, 3.0])
def test_nonneg_bcs_map_equals_nnls(zeta):
    truth, A, _, y, _ = _instance(21)
    grid = Grid((8, 8), resolution=0.5)
    sigma0 = 0.1
    R = _prior(grid, zeta, np.ones((8, 8)), np.ones(64, bool))
    whitening = np.linalg.inv(np.linalg.cholesky(R))  # ‖W α‖² = αᵀR⁻¹α (test-only, small)
    # min ‖y − Aα‖²/(2σ0²) + ½‖Wα‖² over α ≥ 0 is an NNLS problem in stacked form.
    stacked = np.vstack([A.toarray() / sigma0, whitening])
    expected, _ = nnls(stacked, np.concatenate([y / sigma0, np.zeros(64)]), maxiter=10_000)
    sol = formulations.bcs_map(A, y, grid, zeta=zeta, sigma=1.0, sigma0=sigma0, nonneg=True)
    np.testing.assert_allclose(sol.x.ravel(), expected, atol=1e-6 * np.abs(expected).max())
    assert sol.info["certificate"]["relative_gap"] <= GAP_TOL


@pytest.mark.parametrize("zeta", [0.2, 3.0])
def test_noiseless_nonneg_bcs_map_passes_its_certificate(zeta):
    truth, A, y, _, _ = _instance(22)
    sol = formulations.bcs_map(A, y, (8, 8), zeta=zeta, sigma=1.0, sigma0=0.0, nonneg=True)
    assert sol.x.min() >= -1e-9
    assert np.linalg.norm(A @ sol.x.ravel() - y) <= FEAS_TOL * np.linalg.norm(y)
    assert sol.info["certificate"]["relative_gap"] <= GAP_TOL


def test_bcs_cells_with_zero_sigma_are_fixed_to_zero():
    truth, A, _, y, _ = _instance(23)
    grid = Grid((8, 8))
    sigma = np.ones((8, 8))
    sigma[:, :2] = 0.0
    keep = sigma.ravel() > 0
    sol = formulations.bcs_map(A, y, grid, zeta=1.0, sigma=sigma, sigma0=0.1)
    R = _prior(grid, 1.0, sigma, keep)
    Au = A.toarray()[:, keep]
    expected = np.linalg.solve(Au.T @ Au / 0.01 + np.linalg.inv(R), Au.T @ y / 0.01)
    assert np.all(sol.x[:, :2] == 0)
    np.testing.assert_allclose(sol.x.ravel()[keep], expected, atol=1e-6 * np.abs(expected).max())


def test_bcs_map_with_an_ill_conditioned_prior_matches_the_woodbury_form():
    # ζ = 1e6 m: S ≈ 11ᵀ with condition ~1e7.  The Woodbury form of Eq. 11,
    # α̂ = R Aᵀ (A R Aᵀ + σ0² I)⁻¹ y, needs no R⁻¹ and is the independent reference.
    truth, A, _, y, _ = _instance(24)
    grid = Grid((8, 8))
    R = _prior(grid, 1e6, np.ones((8, 8)), np.ones(64, bool))
    Ad = A.toarray()
    expected = R @ Ad.T @ np.linalg.solve(Ad @ R @ Ad.T + 0.01 * np.eye(A.shape[0]), y)
    sol = formulations.bcs_map(A, y, grid, zeta=1e6, sigma=1.0, sigma0=0.1)
    # 1e-6 relative: the whitened problem is well conditioned even when R is not.
    np.testing.assert_allclose(sol.x.ravel(), expected, atol=1e-6 * np.abs(expected).max())


def test_prior_factor_falls_back_to_the_floored_eigen_factor():
    v = np.array([1.0, 2.0, -1.0])
    R = np.outer(v, v)  # rank 1: Cholesky fails
    L, kind = formulations.prior_factor(R)
    assert kind == "eigen"
    # The floor adds at most EIGEN_FLOOR × λ_max per eigenvalue.
    floor = formulations.bcs.EIGEN_FLOOR * 6.0
    np.testing.assert_allclose(L @ L.T, R, atol=3 * floor)


def test_correlation_is_the_exponential_of_the_centre_distance():
    grid = Grid((2, 3), resolution=0.5)
    S = formulations.correlation(grid, 0.4)
    # cells 0 (0,0) and 5 (1,2): centres 0.5 m apart in y and 1.0 m in x.
    assert S[0, 5] == pytest.approx(math.exp(-math.hypot(1.0, 0.5) / 0.4), rel=1e-14)
    np.testing.assert_array_equal(np.diag(S), 1.0)


# --------------------------------------------------------------------- errors and options
def test_ball_radius_formula():
    # σ0·√(m + 2√(2m)) with m = 8: √(8 + 2·4) = 4.
    assert formulations.ball_radius(0.5, 8) == pytest.approx(2.0, rel=1e-15)


def test_inconsistent_equality_data_raises_with_advice():
    A = np.zeros((2, 4))
    A[:, 0] = 1.0  # two identical rays ...
    b = np.array([1.0, 1.2])  # ... that disagree: no f satisfies A f = b
    with pytest.raises(formulations.InfeasibleProblemError, match="ball_radius"):
        formulations.tv(A, b, (2, 2))
    with pytest.raises(ValueError, match="sigma0 > 0"):
        formulations.bcs_map(A, b, (2, 2), zeta=1.0, sigma=1.0, sigma0=0.0)


def test_solver_names_are_case_insensitive_and_osqp_needs_a_qp():
    truth, A, b, b_noisy, _ = _instance(16)
    sol = formulations.tv(A, b, (8, 8), solver="clarabel")
    assert sol.solver == "cvxpy/CLARABEL"
    with pytest.raises(ValueError, match="solver"):
        formulations.tv(A, b, (8, 8), norm="isotropic", solver="OSQP")
    with pytest.raises(ValueError, match="solver"):
        formulations.tv(A, b, (8, 8), solver="gurobi")


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"norm": "l1"}, "norm"),
        ({"constraint": "box"}, "constraint"),
        ({"boundary": "reflect"}, "boundary"),
        ({"zero": np.zeros((8, 7), bool)}, "zero"),
        ({"constraint": "ball"}, "eps"),
        ({"constraint": "penalty"}, "mu"),
        ({"constraint": "ball", "eps": -1.0}, "eps"),
        ({"constraint": "penalty", "mu": 0.0}, "mu"),
    ],
)
def test_tv_bad_arguments_name_the_argument(kwargs, name):
    truth, A, b, _, _ = _instance(17)
    with pytest.raises(ValueError, match=rf"^{name}:"):
        formulations.tv_problem(A, b, (8, 8), **kwargs)
    with pytest.raises(ValueError, match=rf"^{name}:"):
        formulations.tv(A, b, (8, 8), **kwargs)


def test_wrong_number_of_columns_names_a():
    truth, A, b, _, _ = _instance(18)
    with pytest.raises(ValueError, match=r"^A:"):
        formulations.tv(A[:, :60], b, (8, 8))
    with pytest.raises(ValueError, match=r"^A:"):
        formulations.bcs_map(A[:, :60], b, (8, 8), zeta=0.2, sigma=1.0, sigma0=0.1)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"zeta": -0.1}, "zeta"),
        ({"sigma": -1.0}, "sigma"),
        ({"sigma": np.ones((8, 9))}, "sigma"),
        ({"sigma0": -0.1}, "sigma0"),
        ({"zero": np.zeros(64, bool)}, "zero"),
    ],
)
def test_bcs_bad_arguments_name_the_argument(kwargs, name):
    truth, A, _, y, _ = _instance(19)
    args = {"zeta": 0.2, "sigma": 1.0, "sigma0": 0.1, **kwargs}
    with pytest.raises(ValueError, match=rf"^{name}:"):
        formulations.bcs_map(A, y, (8, 8), **args)


def test_optimal_with_a_large_certified_gap_is_reported_inaccurate() -> None:
    """Clarabel's absolute tolerances on data of scale 1e-6 stop 2e-4 from the optimum."""
    from seethrough.grid import Grid
    from seethrough.rays import ray_matrix
    from seethrough.sampling import sample

    g = Grid((8, 8))
    tx, rx = sample(g, "random", rate=30, seed=2)
    A = ray_matrix(g, tx, rx)
    truth = np.zeros((8, 8))
    truth[2:5, 2:6] = 1.0
    b = A @ truth.ravel()
    kw = {"norm": "isotropic", "boundary": "neumann"}
    with pytest.warns(RuntimeWarning, match="certificate's relative gap"):
        small = formulations.tv(A, 1e-6 * b, g, **kw)
    assert small.status == "optimal_inaccurate"
    assert small.info["certificate"]["relative_gap"] > 1e-6
    unit = formulations.tv(A, b, g, **kw)
    assert unit.status == "optimal" and unit.info["certificate"]["relative_gap"] <= 1e-6
