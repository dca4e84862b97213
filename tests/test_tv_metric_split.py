"""The second stage of the fast TV solver (two-block ADMM, exact data step in the D metric)."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
import scipy.sparse as sp

from seethrough.solution import OPTIMAL
from seethrough.solvers import tv
from seethrough.solvers._tv_kernels import LaplacianSolver
from seethrough.solvers._tv_metric_split import (
    BallMetricProjector,
    MetricProjector,
    NonnegMetricStep,
)
from tests.conftest import assert_at_cvxpy_optimum, dense_difference, random_fig13_instance

formulations = pytest.importorskip("formulations")
tv_module = importlib.import_module("seethrough.solvers.tv")


@pytest.fixture(autouse=True)
def _without_the_lp_and_cone_stages(monkeypatch):
    """The small problems here would go to HiGHS (``_tv_lp``) or, after ``_tv_cone.wait``
    iterations, to the interior point method (``_tv_cone``): this module tests the ADMM
    stages."""
    monkeypatch.setattr(tv_module, "_LP_VERTEX", False)
    monkeypatch.setattr(tv_module, "_CONE_FALLBACK", False)


@pytest.mark.parametrize("boundary", ["periodic", "neumann"])
def test_metric_projection_solves_the_kkt_system(boundary) -> None:
    """f = argmin ‖Df − g‖² s.t. Af = b against a dense solve of its KKT system."""
    rng = np.random.default_rng(3)
    shape, m = (5, 6), 7
    n = shape[0] * shape[1]
    periodic = boundary == "periodic"
    A = sp.csr_array(rng.random((m, n)) * (rng.random((m, n)) < 0.4))
    b = rng.standard_normal(m)
    g = rng.standard_normal((2, *shape))
    D = dense_difference(shape, periodic)
    kkt = np.block([[D.T @ D, A.toarray().T], [A.toarray(), np.zeros((m, m))]])
    want = np.linalg.solve(kkt, np.concatenate([D.T @ g.ravel(), b]))[:n]
    proj = MetricProjector(A, b, LaplacianSolver(shape, periodic))
    got = proj.project(g, periodic)
    np.testing.assert_allclose(got.ravel(), want, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(A @ got.ravel(), b, atol=1e-10)


def test_rays_whose_combination_is_constant_are_refused() -> None:
    """Rays along every row of the grid sum to the constant map, which L⁺ does not see."""
    shape = (6, 6)
    rows = sp.csr_array(np.kron(np.eye(6), np.ones((1, 6))))
    extra = sp.csr_array(np.random.default_rng(0).random((3, 36)))
    A = sp.vstack([rows, extra]).tocsr()
    with pytest.raises(np.linalg.LinAlgError):
        MetricProjector(A, np.ones(9), LaplacianSolver(shape, True))


def test_random_rays_are_certified_by_the_second_stage_at_the_cvxpy_optimum() -> None:
    # 32² at 15 % random rays, seed 1: the first stage alone ended at max_iter = 5,000
    # (certified gap 1.1e-4); with the second stage it certifies (2,040 iterations).
    grid, A, b = random_fig13_instance(32, 1)
    seen = []
    out = tv(A, b, grid, tol=1e-4, max_iter=5000, callback=lambda k, x: seen.append(k))
    assert seen == list(range(1, out.n_iter + 1))
    assert out.status == OPTIMAL
    assert out.info["stage"] == "metric split"
    assert out.n_iter > tv_module._SPLIT_AFTER
    assert list(out.history["iteration"]) == list(range(1, out.n_iter + 1))
    ref = formulations.tv(A, b, grid)
    assert abs(out.objective - ref.objective) <= 1e-4 * abs(ref.objective)
    assert out.info["residual"] <= 1e-9 * np.linalg.norm(b)


def test_a_second_stage_that_cannot_start_hands_back_to_the_first(monkeypatch) -> None:
    calls = []

    def refuse(*args, **kwargs):
        calls.append(kwargs["max_iter"])
        msg = "singular"
        raise np.linalg.LinAlgError(msg)

    monkeypatch.setattr(tv_module.metric_split, "run_metric_split", refuse)
    monkeypatch.setattr(tv_module, "_SPLIT_AFTER", 10)
    grid, A, b = random_fig13_instance(16, 0)
    seen = []
    out = tv(A, b, grid, tol=1e-4, max_iter=5000, callback=lambda k, x: seen.append(k))
    assert calls == [5000 - 10]
    assert out.status == OPTIMAL
    assert "stage" not in out.info
    assert seen == list(range(1, out.n_iter + 1))
    ref = formulations.tv(A, b, grid)
    assert abs(out.objective - ref.objective) <= 1e-4 * abs(ref.objective)


@pytest.mark.parametrize("boundary", ["periodic", "neumann"])
def test_metric_projection_with_a_shift_solves_the_penalty_normal_equations(boundary) -> None:
    """shift δ: f = argmin ½‖Df − g‖² + ‖Af − b‖²/(2δ), the penalty's f-step."""
    rng = np.random.default_rng(4)
    shape, m, shift = (6, 5), 9, 0.3
    n = shape[0] * shape[1]
    periodic = boundary == "periodic"
    A = rng.random((m, n)) * (rng.random((m, n)) < 0.4)
    b = rng.standard_normal(m)
    g = rng.standard_normal((2, *shape))
    D = dense_difference(shape, periodic)
    want = np.linalg.solve(D.T @ D + A.T @ A / shift, D.T @ g.ravel() + A.T @ b / shift)
    proj = MetricProjector(sp.csr_array(A), b, LaplacianSolver(shape, periodic), shift=shift)
    np.testing.assert_allclose(proj.project(g, periodic).ravel(), want, rtol=1e-9, atol=1e-9)


def test_anisotropic_penalty_goes_on_in_the_second_stage_to_the_cvxpy_optimum() -> None:
    # 32² random rays with noise σ₀ = 0.1, μ = 1/σ₀²: the first stage alone took 2,130
    # iterations (median of 3), the second stage certifies in 650-1,080.
    grid, A, b = random_fig13_instance(32, 0)
    noisy = b + 0.1 * np.random.default_rng(7).standard_normal(b.size)
    out = tv(A, noisy, grid, constraint="penalty", mu=100.0, tol=1e-4, max_iter=5000)
    assert out.status == OPTIMAL
    assert out.info["stage"] == "metric split"
    ref = formulations.tv(A, noisy, grid, constraint="penalty", mu=100.0)
    assert abs(out.objective - ref.objective) <= 1e-4 * abs(ref.objective)


def test_isotropic_penalty_with_a_large_weight_reaches_the_cvxpy_optimum() -> None:
    """μ = 1e6 on 201 noisy repeated rays (16², Neumann): the first stage alone ended at
    max_iter = 5,000 with its objective 1.6e-3 above cvxpy's; the second stage, whose data
    step is exact, certifies the 1e-4 gap in about 400 iterations."""
    from experiments.random_problems import random_tv_problem

    p = random_tv_problem(4093491831, "penalty")
    A, b, grid, kw = p["A"], p["b"], p["grid"], p["kwargs"]
    assert kw["norm"] == "isotropic" and kw["mu"] == 1e6
    out = tv(A, b, grid, tol=1e-4, max_iter=2000, **kw)
    assert out.status == OPTIMAL
    assert out.info["stage"] == "metric split"
    assert_at_cvxpy_optimum(out, A, b, grid, kw, rtol=1e-4)


@pytest.mark.parametrize("boundary", ["periodic", "neumann"])
@pytest.mark.parametrize("eps", [0.05, 0.5, 50.0])
def test_ball_metric_projection_matches_cvxpy(boundary, eps) -> None:
    """f = argmin ½‖Df − g‖² s.t. ‖Af − b‖ ≤ eps against Clarabel: active and inactive balls."""
    cp = pytest.importorskip("cvxpy")
    rng = np.random.default_rng(5)
    shape, m = (5, 6), 8
    n = shape[0] * shape[1]
    periodic = boundary == "periodic"
    A = rng.random((m, n)) * (rng.random((m, n)) < 0.4)
    b = 3.0 * rng.standard_normal(m)
    g = rng.standard_normal((2, *shape))
    D = dense_difference(shape, periodic)
    f = cp.Variable(n)
    prob = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(D @ f - g.ravel())),
                      [cp.norm(A @ f - b, 2) <= eps])
    prob.solve(solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    proj = BallMetricProjector(sp.csr_array(A), b, LaplacianSolver(shape, periodic), eps=eps)
    got = proj.project(g, periodic).ravel()
    assert np.linalg.norm(A @ got - b) <= eps * (1 + 1e-9)
    value = 0.5 * float(np.sum((D @ got - g.ravel()) ** 2))
    assert value == pytest.approx(prob.value, rel=1e-7, abs=1e-9)
    active = np.linalg.norm(A @ f.value - b) > 0.999 * eps
    assert active == (eps < 1.0)  # the two small balls bind, the large one does not
    if active:  # the minimiser is unique
        np.testing.assert_allclose(got, f.value, atol=1e-5)


def test_anisotropic_ball_goes_on_in_the_second_stage_to_the_cvxpy_optimum() -> None:
    from seethrough.channel import ball_radius

    grid, A, b = random_fig13_instance(32, 1)
    noisy = b + 0.1 * np.random.default_rng(8).standard_normal(b.size)
    eps = ball_radius(0.1, A.shape[0])
    out = tv(A, noisy, grid, constraint="ball", eps=eps, tol=1e-4, max_iter=5000)
    assert out.status == OPTIMAL
    assert out.info["stage"] == "metric split"
    assert np.linalg.norm(A @ out.x.ravel() - noisy) <= eps * (1 + 1e-4)
    ref = formulations.tv(A, noisy, grid, constraint="ball", eps=eps)
    assert abs(out.objective - ref.objective) <= 1e-4 * abs(ref.objective)


@pytest.mark.parametrize("boundary", ["periodic", "neumann"])
@pytest.mark.parametrize("eps", [None, 0.05, 50.0])
def test_nonneg_metric_step_matches_the_dense_problem(boundary, eps) -> None:
    """f = argmin ½‖Df − g‖² + (κ/2)‖f − h‖² with A f = b (dense KKT solve) or
    ‖A f − b‖ ≤ eps (Clarabel), and the step's multiplier y in L f − Dᵀg − κh + Aᵀy = 0."""
    rng = np.random.default_rng(6)
    shape, m, kappa = (5, 6), 8, 0.7
    n = shape[0] * shape[1]
    periodic = boundary == "periodic"
    A = rng.random((m, n)) * (rng.random((m, n)) < 0.4)
    b = 3.0 * rng.standard_normal(m)
    g = rng.standard_normal((2, *shape))
    h = rng.standard_normal(shape)
    D = dense_difference(shape, periodic)
    L = D.T @ D + kappa * np.eye(n)
    rhs = D.T @ g.ravel() + kappa * h.ravel()
    step = NonnegMetricStep(sp.csr_array(A), b, LaplacianSolver(shape, periodic), kappa=kappa,
                            eps=eps)
    got = step.project(g, h, periodic).ravel()
    np.testing.assert_allclose(L @ got - rhs + A.T @ step.y, 0.0, atol=1e-9)
    if eps is None:
        kkt = np.block([[L, A.T], [A, np.zeros((m, m))]])
        want = np.linalg.solve(kkt, np.concatenate([rhs, b]))
        np.testing.assert_allclose(got, want[:n], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(step.y, want[n:], rtol=1e-8, atol=1e-9)
        return
    cp = pytest.importorskip("cvxpy")
    f = cp.Variable(n)
    prob = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(D @ f - g.ravel())
                                  + 0.5 * kappa * cp.sum_squares(f - h.ravel())),
                      [cp.norm(A @ f - b, 2) <= eps])
    prob.solve(solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    assert np.linalg.norm(A @ got - b) <= eps * (1 + 1e-9)
    np.testing.assert_allclose(got, f.value, atol=1e-5)  # strongly convex: unique
    if eps > 1.0:  # the large ball does not bind: no multiplier
        assert not step.y.any()


@pytest.mark.parametrize(("sigma0", "seed", "norm"), [(0.0, 2, "anisotropic"),
                                                     (0.01, 0, "anisotropic"),
                                                     (0.1, 0, "anisotropic"),
                                                     (0.1, 1, "isotropic")])
def test_nonneg_problems_are_certified_by_the_bound_split_at_the_cvxpy_optimum(sigma0, seed,
                                                                                norm) -> None:
    """f ≥ 0, 24² random rays: equality on noiseless data, balls of σ₀ = 0.01 and 0.1 (and an
    isotropic one of 0.1).
    The stage with the bound split (and the exact data step) certifies them (in 1,590,
    810 and 420 iterations; the first stage's split v = f ended the first two at
    max_iter = 5,000 with gaps 4.3e-4 and 1.5e-4, and took 1,200 on the third); its
    bound is below Clarabel's optimum and its objective within the tolerance of it."""
    from seethrough.channel import ball_radius

    grid, A, b = random_fig13_instance(24, seed)
    kw = {"constraint": "equality"}
    if sigma0 > 0:
        b = b + sigma0 * np.random.default_rng(seed).standard_normal(b.size)
        kw = {"constraint": "ball", "eps": ball_radius(sigma0, A.shape[0])}
    seen = []
    kw["norm"] = norm
    out = tv(A, b, grid, nonneg=True, tol=1e-4, max_iter=5000,
             callback=lambda k, x: seen.append(k), **kw)
    assert out.status == OPTIMAL
    assert out.info["stage"] == "nonneg metric split"
    assert seen == list(range(1, out.n_iter + 1))
    assert out.x.min() >= 0.0
    ref = formulations.tv(A, b, grid, nonneg=True, **kw)
    assert ref.status == "optimal"
    assert out.info["lower_bound"] <= ref.objective * (1 + 1e-7)
    assert abs(out.objective - ref.objective) <= 1e-4 * abs(ref.objective)
