"""Tests of the fast BCS solver (seethrough.solvers.bcs, Sec. IV, Eqs. 8-15, Algorithm 1).

The reference is a plain dense implementation written here: S from its
definition (pairwise distances), Eq. 11 with dense inverses, Eq. 15 and the
MacKay / Tipping rule in a textbook loop.  The fast solver must agree with it
to 1e-6 relative.  ``formulations.bcs_map`` (cvxpy) gives a second, independent
check of α̂ at the final hyper-parameters.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.spatial.distance import cdist

from seethrough import BCSSolution, ConvergenceWarning
from seethrough.grid import Grid
from seethrough.solvers import bcs as bcs_module
from seethrough.solvers.bcs import InconsistentDataWarning, bcs, posterior

RTOL = 1e-6  # the required agreement; the textbook's dense inverses are accurate to ~1e-9 here


# --------------------------------------------------------------------------- the textbook


def dense_S(grid: Grid, zeta: float, cells: np.ndarray) -> np.ndarray:
    c = grid.centers()[cells]
    return np.exp(-cdist(c, c) / zeta)


def textbook_posterior(A, y, S, sigma, sigma0):
    """Eq. 11: α̂ = Σ Aᵀy/σ₀², Σ = (AᵀA/σ₀² + R⁻¹)⁻¹; σ₀ = 0: its limit with the pseudo-inverse."""
    R = np.outer(sigma, sigma) * S
    if sigma0 > 0:
        Sigma = np.linalg.inv(A.T @ A / sigma0**2 + np.linalg.inv(R))
        return Sigma @ A.T @ y / sigma0**2, Sigma
    Cp = np.linalg.pinv(A @ R @ A.T, hermitian=True)
    return R @ A.T @ Cp @ y, R - R @ A.T @ Cp @ A @ R


def textbook_bcs(A, y, S, *, sigma0, sigma_cell, update, tol, max_iter):
    """Algorithm 1's loop with Eq. 15 (``em``) or MacKay's rule (``fast``), dense."""
    m, n = A.shape
    sigma, s0 = np.full(n, sigma_cell), sigma0
    scale = np.trace(A @ (np.outer(sigma, sigma) * S) @ A.T) / m
    for it in range(max_iter):
        mean, Sigma = textbook_posterior(A, y, S, sigma, s0)
        d = np.diag(Sigma)
        resid2 = np.sum((y - A @ mean) ** 2)
        if update == "em":
            s0_sq = (np.trace(A @ Sigma @ A.T) + resid2) / m
            new = np.sqrt(d + mean**2)
        else:
            gamma = 1 - d / sigma**2
            R = np.outer(sigma, sigma) * S
            dof = m - (n - np.trace(np.linalg.solve(R, Sigma)))  # m − Σγ for the correlated R
            new = np.abs(mean) / np.sqrt(gamma)
            s0_sq = resid2 / dof if s0 > 0 else 0.0
        if s0 == 0:
            # In exact arithmetic the update is 0 (the data are interpolated and the
            # posterior has no variance along the measured directions): check the
            # computed value is rounding, then take the exact 0.
            assert s0_sq < 1e-10 * scale
            s0_sq = 0.0
        change = np.max(np.abs(np.log(new / sigma)))
        out = {"x": mean, "variance": d, "sigma": sigma, "sigma0": s0, "n_iter": it + 1}
        sigma, s0 = new, np.sqrt(s0_sq)
        if change < tol:
            return out | {"converged": True}
    return out | {"converged": False}


def instance(seed, shape=(8, 9), m=30, resolution=0.5, noise=0.0, zero_fraction=0.0):
    """A random well-conditioned problem: dense-ish positive A (every cell seen), sparse α."""
    rng = np.random.default_rng(seed)
    g = Grid(shape, resolution=resolution)
    A = rng.random((m, g.n)) * (rng.random((m, g.n)) < 0.35)
    A[:, A.sum(0) == 0] = 0.1  # every cell crossed by some ray
    zero = rng.random(shape) < zero_fraction if zero_fraction else None
    alpha = (rng.random(g.n) < 0.2) * (1 + rng.random(g.n))
    if zero is not None:
        alpha[zero.ravel()] = 0.0
    y = A @ alpha + noise * rng.standard_normal(m)
    unknown = np.arange(g.n) if zero is None else np.flatnonzero(~zero.ravel())
    return g, A, y, zero, unknown


def embed(values, g, unknown):
    out = np.zeros(g.n)
    out[unknown] = values
    return out.reshape(g.shape)


# --------------------------------------------------------------------------- the loop


CASES = [
    # (update, sigma0, zero_fraction, max_iter): measurement space (m < n_u) and cell
    # space (m > n_u, through the zero mask) — noiseless σ₀ = 0 and noisy σ₀ > 0.
    ("em", 0.0, 0.0, 12),
    ("em", 0.1, 0.0, 12),
    ("em", 0.0, 0.3, 12),
    ("em", 0.1, 0.7, 12),
    ("fast", 0.0, 0.0, 4),
    ("fast", 0.1, 0.0, 4),
    ("fast", 0.0, 0.3, 4),
    ("fast", 0.1, 0.7, 4),
]


@pytest.mark.parametrize(("update", "sigma0", "zero_fraction", "max_iter"), CASES)
def test_matches_textbook_loop(update, sigma0, zero_fraction, max_iter):
    g, A, y, zero, unknown = instance(10, noise=0.1 if sigma0 else 0.0,
                                      zero_fraction=zero_fraction)
    zeta = 0.6
    ref = textbook_bcs(A[:, unknown], y, dense_S(g, zeta, unknown), sigma0=sigma0,
                       sigma_cell=1.0, update=update, tol=1e-3, max_iter=max_iter)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sol = bcs(sp.csr_array(A), y, g, zeta=zeta, sigma0=sigma0, sigma_cell=1.0,
                  update=update, tol=1e-3, max_iter=max_iter, zero=zero)
    assert isinstance(sol, BCSSolution)
    assert sol.info["n_pruned"] == 0  # the textbook does not prune: compare like with like
    expected_form = "cell" if unknown.size < A.shape[0] else "measurement"
    assert set(sol.history["form"]) == {expected_form}
    assert sol.n_iter == ref["n_iter"]
    assert (sol.status == "optimal") == ref["converged"]
    warned = any(issubclass(w.category, ConvergenceWarning) for w in caught)
    assert warned == (sol.status == "max_iter")
    scale = np.abs(ref["x"]).max()
    np.testing.assert_allclose(sol.x, embed(ref["x"], g, unknown), rtol=RTOL, atol=RTOL * scale)
    np.testing.assert_allclose(sol.variance, embed(ref["variance"], g, unknown), rtol=RTOL,
                               atol=RTOL * ref["variance"].max())
    np.testing.assert_allclose(sol.sigma, embed(ref["sigma"], g, unknown), rtol=RTOL,
                               atol=RTOL * ref["sigma"].max())
    assert sol.sigma0 == pytest.approx(ref["sigma0"], rel=RTOL, abs=1e-12)
    if zero is not None:
        assert np.all(sol.x[zero] == 0) and np.all(sol.variance[zero] == 0)


@pytest.mark.parametrize("update", ["em", "fast"])
def test_converges_like_textbook_and_history(update):
    # Overdetermined and noisy (cell space): every σ_k settles, so the stopping rule is met.
    g, A, y, _, unknown = instance(13, shape=(4, 5), m=40, noise=0.3)
    ref = textbook_bcs(A, y, dense_S(g, 0.5, unknown), sigma0=0.2, sigma_cell=1.0,
                       update=update, tol=1e-3, max_iter=400)
    assert ref["converged"]
    sol = bcs(A, y, g, zeta=0.5, sigma0=0.2, update=update, tol=1e-3, max_iter=400)
    assert sol.status == "optimal" and sol.n_iter == ref["n_iter"]
    np.testing.assert_allclose(sol.x.ravel(), ref["x"], rtol=RTOL,
                               atol=RTOL * np.abs(ref["x"]).max())
    assert sol.sigma0 == pytest.approx(ref["sigma0"], rel=RTOL)
    h = sol.history
    assert list(h["iteration"]) == list(range(sol.n_iter))
    assert h["max_log_change"].iloc[-1] < 1e-3 <= h["max_log_change"].iloc[-2]
    # log-evidence of the first iteration against log N(y; 0, σ₀²I + ARAᵀ) written out.
    C = 0.04 * np.eye(A.shape[0]) + A @ dense_S(g, 0.5, unknown) @ A.T
    _, logdet = np.linalg.slogdet(C)
    expected = -0.5 * (y @ np.linalg.solve(C, y) + logdet + len(y) * np.log(2 * np.pi))
    assert h["log_evidence"].iloc[0] == pytest.approx(expected, rel=1e-10)
    assert h["sigma0"].iloc[0] == 0.2


def test_sparsest_solution_analytic():
    # Two rays over three cells, y = (1, 1): the sparsest α with Aα = y is (0, 1, 0); the
    # noiseless SBL iteration prunes the outer cells and keeps the middle one.
    sol = bcs(np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 1.0]]), [1.0, 1.0], (1, 3), zeta=0.2,
              max_iter=500)
    assert sol.status == "optimal"
    np.testing.assert_allclose(sol.x.ravel(), [0.0, 1.0, 0.0], atol=1e-6)
    assert sol.sigma0 == 0.0
    assert sol.sigma[0, [0, 2]].max() < 1e-6 * sol.sigma[0, 1]


# --------------------------------------------------------------------------- cvxpy cross-check


@pytest.mark.parametrize(("sigma0", "zero_fraction"), [(0.0, 0.0), (0.1, 0.3)])
def test_bcs_map_at_final_hyperparameters(sigma0, zero_fraction):
    formulations = pytest.importorskip("formulations")
    g, A, y, zero, _ = instance(12, noise=0.1 if sigma0 else 0.0, zero_fraction=zero_fraction)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        sol = bcs(A, y, g, zeta=0.6, sigma0=sigma0, max_iter=5, zero=zero)
    ref = formulations.bcs_map(A, y, g, zeta=0.6, sigma=sol.sigma, sigma0=sol.sigma0, zero=zero)
    assert ref.status == "optimal"
    # Clarabel solves to a relative gap of ~1e-8; α̂ is then accurate to ~1e-5 relative.
    np.testing.assert_allclose(sol.x, ref.x, rtol=0, atol=1e-5 * np.abs(ref.x).max())
    assert sol.objective == pytest.approx(ref.objective, rel=1e-5)


# --------------------------------------------------------------------------- posterior()


@pytest.mark.parametrize("form", ["auto", "measurement", "cell"])
@pytest.mark.parametrize("sigma0", [0.0, 0.3])
@pytest.mark.parametrize("zero_fraction", [0.0, 0.4])
def test_posterior_matches_closed_form(form, sigma0, zero_fraction):
    g, A, y, zero, unknown = instance(13, zero_fraction=zero_fraction, noise=0.3 * (sigma0 > 0))
    rng = np.random.default_rng(0)
    sigma = np.exp(0.4 * rng.standard_normal(g.shape))
    su = sigma.ravel()[unknown]
    mean_ref, Sigma_ref = textbook_posterior(A[:, unknown], y, dense_S(g, 0.7, unknown), su,
                                             sigma0)
    mean, var = bcs_module.posterior(A, y, g, zeta=0.7, sigma0=sigma0, sigma=sigma, zero=zero,
                                     form=form)
    np.testing.assert_allclose(mean, embed(mean_ref, g, unknown), rtol=1e-9,
                               atol=1e-9 * np.abs(mean_ref).max())  # both exact: rounding only
    np.testing.assert_allclose(var, embed(np.diag(Sigma_ref), g, unknown), rtol=1e-9,
                               atol=1e-9 * np.diag(Sigma_ref).max())


@pytest.mark.parametrize(("method", "tol", "zeta"), [("fft", 0.0, 2.0), ("sparse", 1e-12, 0.3),
                                                     ("auto", 0.0, 0.8), ("auto", 1e-12, 0.2)])
def test_posterior_large_grid_paths(method, tol, zeta):
    # 36 × 36 = 1296 cells > DENSE_MAX: S is applied by FFT or truncated, never formed.
    rng = np.random.default_rng(14)
    g = Grid((36, 36))
    m = 50
    A = sp.random_array((m, g.n), density=0.05, random_state=rng, format="csr")
    y = A @ (rng.random(g.n) < 0.1)
    sigma = np.exp(0.3 * rng.standard_normal(g.shape))
    for sigma0 in (0.0, 0.2):
        mean_ref, Sigma_ref = textbook_posterior(A.toarray(), y, dense_S(g, zeta, np.arange(g.n)),
                                                 sigma.ravel(), sigma0)
        mean, var = posterior(A, y, g, zeta=zeta, sigma0=sigma0, sigma=sigma,
                              correlation_method=method, correlation_tol=tol)
        # FFT: rounding; truncation: bound 1e-12 on ‖S − Ŝ‖ times a moderate condition number.
        np.testing.assert_allclose(mean.ravel(), mean_ref, rtol=0,
                                   atol=1e-8 * np.abs(mean_ref).max())
        np.testing.assert_allclose(var.ravel(), np.diag(Sigma_ref), rtol=0,
                                   atol=1e-8 * np.diag(Sigma_ref).max())


def test_noiseless_limit_with_dead_and_repeated_rays():
    # A ray that meets no cell and a repeated ray make ARAᵀ singular: the noiseless MAP is
    # RAᵀ(ARAᵀ)⁺y (pseudo-inverse), and σ₀ stays 0 for consistent data.
    g, A, y, _, unknown = instance(15, m=20)
    A = np.vstack([A, np.zeros(g.n), A[3]])
    y = np.concatenate([y, [0.0], [y[3]]])
    mean_ref, Sigma_ref = textbook_posterior(A, y, dense_S(g, 0.6, unknown), np.ones(g.n), 0.0)
    mean, var = posterior(A, y, g, zeta=0.6, sigma0=0.0, sigma=1.0)
    np.testing.assert_allclose(mean.ravel(), mean_ref, rtol=0, atol=1e-9 * np.abs(mean_ref).max())
    np.testing.assert_allclose(var.ravel(), np.diag(Sigma_ref), rtol=0, atol=1e-9)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        sol = bcs(A, y, g, zeta=0.6, max_iter=3)
    assert (sol.history["rank"] == 20).all()  # the two redundant rays are left out
    assert sol.info["sigma0_next"] < 1e-6  # rounding of the repeated ray only


def test_all_cells_fixed():
    # No unknown cell: α̂ = 0, Σ = 0, and EM's σ₀ update is the residual ‖y‖²/m (Eq. 15).
    g, A, y, _, _ = instance(16, shape=(3, 3), m=4)
    zero = np.ones((3, 3), bool)
    mean, var = posterior(A, y, g, zeta=1.0, sigma0=0.5, sigma=1.0, zero=zero)
    assert np.all(mean == 0) and np.all(var == 0)
    with pytest.warns(RuntimeWarning, match="no ray meets a cell"):
        sol = bcs(A, y, g, zeta=1.0, sigma0=0.5, zero=zero)
    assert sol.status == "optimal" and np.all(sol.x == 0)
    assert sol.info["sigma0_next"] == pytest.approx(np.sqrt(y @ y / 4), rel=1e-12)
    # σ₀ is a hyper-parameter of the stopping rule too: from σ₀ = 0 the run goes on to
    # EM's σ₀ = ‖y‖/√m, where the MAP objective ‖y‖²/(2σ₀²) = m/2 is finite.
    with pytest.warns(RuntimeWarning, match="no ray meets a cell"):
        sol0 = bcs(A, y, g, zeta=1.0, zero=zero)
    assert sol0.sigma0 == pytest.approx(np.sqrt(y @ y / 4), rel=1e-12)
    assert sol0.objective == pytest.approx(2.0, rel=1e-9)


# --------------------------------------------------------------------------- arguments


def _args():
    g, A, y, _, _ = instance(17, shape=(3, 4), m=5)
    return A, y, g


@pytest.mark.parametrize(("name", "kwargs"), [
    ("zeta", {"zeta": 0.0}),
    ("zeta", {"zeta": -1.0}),
    ("sigma0", {"sigma0": -0.1}),
    ("sigma_cell", {"sigma_cell": 0.0}),
    ("sigma_cell", {"sigma_cell": np.ones((2, 2))}),
    ("update", {"update": "newton"}),
    ("tol", {"tol": 0.0}),
    ("max_iter", {"max_iter": 0}),
    ("zero", {"zero": np.ones((4, 3), bool)}),
    ("correlation_method", {"correlation_method": "toeplitz"}),
    ("correlation_tol", {"correlation_tol": -1.0}),
    ("form", {"form": "both"}),
])
def test_bad_arguments(name, kwargs):
    A, y, g = _args()
    opts = {"zeta": 0.5} | kwargs
    with pytest.raises(ValueError, match=name):
        bcs(A, y, g, **opts)


def test_bad_data():
    A, y, g = _args()
    with pytest.raises(ValueError, match="y"):
        bcs(A, y[:-1], g, zeta=0.5)
    with pytest.raises(ValueError, match="A"):
        bcs(A[:, :-1], y, g, zeta=0.5)
    with pytest.raises(ValueError, match="sigma"):
        posterior(A, y, g, zeta=0.5, sigma0=0.0, sigma=-np.ones(g.shape))
    with pytest.raises(ValueError, match="zeta"):
        posterior(A, y, g, zeta=0.0, sigma0=0.0, sigma=1.0)


def test_max_iter_status_and_warning():
    A, y, g = _args()
    with pytest.warns(ConvergenceWarning, match="max_iter=2"):
        sol = bcs(A, y, g, zeta=0.5, max_iter=2)
    assert sol.status == "max_iter" and sol.n_iter == 2 and sol.usable


def test_module_and_function_expose_posterior():
    import seethrough.solvers as solvers

    assert solvers.bcs.posterior is posterior
    assert bcs.posterior is posterior
    A, y, g = _args()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        via_module = solvers.bcs(A, y, g, zeta=0.5, max_iter=3)
        direct = bcs(A, y, g, zeta=0.5, max_iter=3)
    np.testing.assert_array_equal(via_module.x, direct.x)


@pytest.mark.parametrize("sigma0", [0.0, 0.2])
def test_repeated_rays_with_factor(sigma0):
    # A ray repeated with a factor (the same cells, proportional lengths: two rays clipping
    # one corner cell) is left out of C; the posterior must still be Eq. 11 with all rays.
    g, A, y, _, unknown = instance(18, m=20, noise=0.1)
    A = np.vstack([A, 2.5 * A[4], A[7]])
    y = np.concatenate([y, [2.5 * y[4] + 0.05], [y[7] - 0.03]])
    rng = np.random.default_rng(1)
    sigma = np.exp(0.3 * rng.standard_normal(g.n))
    S = dense_S(g, 0.6, unknown)
    if sigma0 > 0:
        ref_mean, ref_Sigma = textbook_posterior(A, y, S, sigma, sigma0)
        mean, var = posterior(A, y, g, zeta=0.6, sigma0=sigma0, sigma=sigma.reshape(g.shape))
        np.testing.assert_allclose(mean.ravel(), ref_mean, rtol=0,
                                   atol=1e-9 * np.abs(ref_mean).max())
        np.testing.assert_allclose(var.ravel(), np.diag(ref_Sigma), rtol=0, atol=1e-9)
    # Eq. 15's σ₀ update against the textbook (noisy: the repeats disagree with their rays).
    ref = textbook_bcs(A, y, S, sigma0=max(sigma0, 1e-300), sigma_cell=1.0, update="em",
                       tol=1e-3, max_iter=1) if sigma0 > 0 else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        sol = bcs(A, y, g, zeta=0.6, sigma0=sigma0, max_iter=1)
    if ref is not None:
        R = S
        C = sigma0**2 * np.eye(len(y)) + A @ R @ A.T
        mu = R @ A.T @ np.linalg.solve(C, y)
        Sig = R - R @ A.T @ np.linalg.solve(C, A @ R)
        s0 = np.sqrt((np.trace(A @ Sig @ A.T) + np.sum((y - A @ mu) ** 2)) / len(y))
        assert sol.info["sigma0_next"] == pytest.approx(s0, rel=1e-8)
    else:
        # σ₀ = 0: the kept rays are interpolated; the repeats' mismatch is the residual.
        mu = sol.x.ravel()
        expected = np.sqrt(np.sum((y - A @ mu) ** 2) / len(y))
        assert sol.info["sigma0_next"] == pytest.approx(expected, rel=1e-8)
        assert expected > 0.01


def _large_sparse_instance(seed, m=60):
    # 36 × 36 = 1296 cells > DENSE_MAX with ζ = 0.3 cells: S is truncated (method "sparse").
    rng = np.random.default_rng(seed)
    g = Grid((36, 36))
    A = sp.random_array((m, g.n), density=0.05, random_state=rng, format="csr").toarray()
    y = A @ (rng.random(g.n) < 0.1)
    return g, A, y, rng


def test_sparse_path_pivoted_with_collapsed_dead_and_repeated_rays():
    # Truncated S, σ₀ = 0, a ray that meets no cell, a repeated ray, and a ray through cells
    # whose σ_k have collapsed (C_ii far below the pivot floor): the pivoted factor and the
    # selected inverse in pivot order must give the noiseless limit RAᵀ(ARAᵀ)⁺y.
    g, A, y, rng = _large_sparse_instance(21)
    sigma = np.exp(0.3 * rng.standard_normal(g.n))
    collapsed = np.zeros(g.n)
    collapsed[[5, 6, 7]] = 1.0
    sigma[[5, 6, 7]] = 1e-9
    A[:, [5, 6, 7]] = 0.0
    A = np.vstack([A, np.zeros(g.n), A[3], collapsed])
    y = np.concatenate([y, [0.0], [y[3]], [0.0]])
    sigma[100:140] = 0.0  # pinned cells: rows of W that are never needed
    S = dense_S(g, 0.3, np.arange(g.n))
    mean_ref, Sigma_ref = textbook_posterior(A, y, S, sigma, 0.0)
    mean, var = posterior(A, y, g, zeta=0.3, sigma0=0.0, sigma=sigma.reshape(g.shape),
                          correlation_tol=1e-12)
    np.testing.assert_allclose(mean.ravel(), mean_ref, rtol=0, atol=1e-8 * np.abs(mean_ref).max())
    np.testing.assert_allclose(var.ravel(), np.diag(Sigma_ref), rtol=0,
                               atol=1e-8 * np.diag(Sigma_ref).max())


@pytest.mark.parametrize("sigma0", [0.0, 0.3])
def test_sparse_pattern_reused_after_pinning(sigma0):
    # W's pattern is built for the active cells and reused for a subset of them: a second
    # posterior on the same engine with more σ_k = 0 must equal a fresh computation.
    from seethrough.correlation import correlation
    from seethrough.solvers._bcs_engine import PosteriorEngine

    g, A, y, rng = _large_sparse_instance(22)
    S = correlation(g, 0.3, method="sparse", tol=1e-12)
    engine = PosteriorEngine(sp.csr_array(A), y, S)
    sigma = np.exp(0.3 * rng.standard_normal(g.n))
    engine.posterior(sigma, sigma0)
    sigma[rng.random(g.n) < 0.1] = 0.0  # a tenth pinned: the pattern is kept
    again = engine.posterior(sigma, sigma0)
    # Reference over the active cells only (R_PP is invertible there), 0 on the pinned ones.
    on = sigma > 0
    m_on, Sigma_on = textbook_posterior(A[:, on], y, dense_S(g, 0.3, np.flatnonzero(on)),
                                        sigma[on], sigma0)
    mean_ref, var_ref = np.zeros(g.n), np.zeros(g.n)
    mean_ref[on], var_ref[on] = m_on, np.diag(Sigma_on)
    np.testing.assert_allclose(again.mean, mean_ref, rtol=0, atol=1e-8 * np.abs(mean_ref).max())
    np.testing.assert_allclose(again.var, var_ref, rtol=0, atol=1e-8 * var_ref.max())
    fresh = PosteriorEngine(sp.csr_array(A), y, S).posterior(sigma, sigma0)
    np.testing.assert_allclose(again.mean, fresh.mean, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(again.var, fresh.var, rtol=1e-12, atol=1e-14)


def test_dropped_rays_remembered_only_while_still_redundant():
    # The engine retries the rays its last factorisation dropped, leaving them out: when a
    # ray stops being redundant (its cell's σ_k recovers) it must be taken back, and each
    # posterior of the sequence must equal the textbook noiseless limit (pseudo-inverse).
    from seethrough.correlation import correlation
    from seethrough.solvers._bcs_engine import PosteriorEngine

    g, A, y, rng = _large_sparse_instance(23)
    hidden = rng.choice(g.n, size=2, replace=False)
    A[:, hidden] = 0.0
    A = np.vstack([A, A[4], A[9]])
    A[-2, hidden[0]] = 1.0  # ray 4 plus one cell no other ray sees
    A[-1, hidden[1]] = 2.0  # ray 9 plus another
    y = np.concatenate([y, [y[4], y[9]]])  # consistent: both hidden cells are 0
    S = dense_S(g, 0.3, np.arange(g.n))
    engine = PosteriorEngine(sp.csr_array(A), y, correlation(g, 0.3, method="sparse",
                                                             tol=1e-12))
    base = np.exp(0.3 * rng.standard_normal(g.n))
    dead = int(np.count_nonzero(~A.any(axis=1)))
    for tiny in ([True, True], [True, False], [False, False], [True, True]):
        sigma = base.copy()
        sigma[hidden[np.array(tiny)]] = 1e-9  # the extra ray ≈ ray 4 or 9: below the floor
        got = engine.posterior(sigma, 0.0)
        mean_ref, Sigma_ref = textbook_posterior(A, y, S, sigma, 0.0)
        np.testing.assert_allclose(got.mean, mean_ref, rtol=0,
                                   atol=1e-8 * np.abs(mean_ref).max())
        # A wrongly dropped ray would leave its hidden cell at its prior variance σ_k².
        np.testing.assert_allclose(got.var, np.diag(Sigma_ref), rtol=0,
                                   atol=1e-8 * np.diag(Sigma_ref).max())
        assert got.rank == A.shape[0] - sum(tiny) - dead


@pytest.mark.parametrize("density", [0.02, 0.5])
def test_fft_path_with_fixed_cells(density):
    # S exact (FFT representation) on a subset of the cells; short rays take the
    # kernel-table product, long ones the transforms: both must be Eq. 11.
    rng = np.random.default_rng(23)
    g = Grid((36, 36))
    zero = rng.random(g.shape) < 0.2
    unknown = np.flatnonzero(~zero.ravel())
    A = sp.random_array((40, g.n), density=density, random_state=rng, format="csr").toarray()
    A[:, zero.ravel()] = 0.0
    y = A @ (rng.random(g.n) < 0.1)
    sigma = np.exp(0.3 * rng.standard_normal(g.shape))
    for sigma0 in (0.0, 0.2):
        mean_ref, Sigma_ref = textbook_posterior(A[:, unknown], y, dense_S(g, 2.0, unknown),
                                                 sigma.ravel()[unknown], sigma0)
        mean, var = posterior(A, y, g, zeta=2.0, sigma0=sigma0, sigma=sigma, zero=zero,
                              correlation_method="fft")
        np.testing.assert_allclose(mean.ravel()[unknown], mean_ref, rtol=0,
                                   atol=1e-8 * np.abs(mean_ref).max())
        np.testing.assert_allclose(var.ravel()[unknown], np.diag(Sigma_ref), rtol=0,
                                   atol=1e-8 * np.diag(Sigma_ref).max())
        assert np.all(mean[zero] == 0) and np.all(var[zero] == 0)


def test_noiseless_posterior_warns_on_data_no_map_explains() -> None:
    # Two rays through the same cells with different values: no α satisfies Φα = y, and
    # formulations.bcs_map calls the noiseless problem infeasible.  Consistent data
    # (the same ray repeated with the same value) must not warn.
    formulations = pytest.importorskip("formulations")
    A = np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 1.0]])
    args = {"zeta": 0.2, "sigma0": 0.0, "sigma": 1.0}
    with pytest.raises(formulations.InfeasibleProblemError):
        formulations.bcs_map(A, [1.0, 1.5, 1.0], (1, 3), **args)
    with pytest.warns(InconsistentDataWarning, match="sigma0 = 0"):
        posterior(A, [1.0, 1.5, 1.0], (1, 3), **args)
    with warnings.catch_warnings():
        warnings.simplefilter("error", InconsistentDataWarning)
        mean, _ = posterior(A, [1.0, 1.0, 1.0], (1, 3), **args)
    ref = formulations.bcs_map(A, [1.0, 1.0, 1.0], (1, 3), **args)
    np.testing.assert_allclose(mean, ref.x, atol=1e-6)


def test_cell_space_form_with_prior_deviations_over_six_decades():
    """One σ_k a million times the others: the cell-space form (p < m) must still give the
    posterior of Eq. 11 (eigh of HᵀH lost the small eigenvalues: data residual 1.67)."""
    g, A, y, _, unknown = instance(21, shape=(6, 6), m=14)
    zero = np.ones(g.shape, dtype=bool)
    zero[1:4, 2:5] = False  # 9 unknown cells < 14 rays: cell space
    sigma = np.ones(g.shape)
    sigma[2, 3] = 1e6
    mean, var = posterior(A, y, g, zeta=0.6, sigma0=1e-3, sigma=sigma, zero=zero, form="cell")
    cells = np.flatnonzero(~zero.ravel())
    # Eq. 11 with R = D S D written as Σ = D (D AᵀA D / σ₀² + S⁻¹)⁻¹ D, which keeps the
    # six decades of D out of the inverse (R⁻¹ itself would carry them squared).
    Ac, d = A[:, cells], sigma.ravel()[cells]
    inner = np.linalg.inv((d[:, None] * (Ac.T @ Ac) * d[None, :]) / 1e-6
                          + np.linalg.inv(dense_S(g, 0.6, cells)))
    Sigma_ref = d[:, None] * inner * d[None, :]
    mean_ref = Sigma_ref @ Ac.T @ y / 1e-6
    np.testing.assert_allclose(mean.ravel()[cells], mean_ref, rtol=0,
                               atol=1e-6 * np.abs(mean_ref).max())
    np.testing.assert_allclose(var.ravel()[cells], np.diag(Sigma_ref), rtol=1e-6, atol=1e-12)


def test_runaway_sigmas_are_reported(monkeypatch):
    """A map one of whose cells alone adds far more than any measurement to a ray (the σ_k
    ran away): warned, with the amplification max|α̂|·max|Φ|/max|y| in ``info``."""
    import dataclasses

    g, A, y, _, _ = instance(22, shape=(4, 4), m=6)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        warnings.simplefilter("ignore", ConvergenceWarning)
        healthy = bcs(A, y, g, zeta=0.6, sigma0=0.1, max_iter=5)
    expected = np.abs(healthy.x).max() * np.abs(A).max() / np.abs(y).max()
    assert healthy.info["amplification"] == pytest.approx(expected, rel=1e-12)
    assert healthy.info["amplification"] < 10
    # The same posterior with the means blown up, as the runaway leaves them.
    from seethrough.solvers._bcs_engine import PosteriorEngine

    real = PosteriorEngine.posterior
    monkeypatch.setattr(PosteriorEngine, "posterior", lambda self, *a:
                        dataclasses.replace(real(self, *a), mean=1e6 * real(self, *a).mean))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        with pytest.warns(RuntimeWarning, match="run away"):
            bad = bcs(A, y, g, zeta=0.6, sigma0=0.1, max_iter=1)
    assert bad.info["amplification"] > 1e3


def _floored_instance():
    """8 × 8, 30 % random rays, a 3 × 3 block: some rays fall below the pivot floor."""
    from seethrough.rays import ray_matrix
    from seethrough.sampling import sample

    g = Grid((8, 8), resolution=0.5)
    truth = np.zeros((8, 8))
    truth[2:5, 3:6] = 1.0
    tx, rx = sample(g, "random", rate=30, seed=2)
    return g, ray_matrix(g, tx, rx), truth


def test_floored_rays_at_a_positive_sigma0_are_reported():
    """σ₀ > 0 below the pivot floor: the rays it leaves out make x the posterior given the
    others, which is said (and counted), not passed off as the posterior at σ₀."""
    g, A, truth = _floored_instance()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        with pytest.warns(RuntimeWarning, match="σ₀² = .* is below the pivot floor"):
            sol = bcs(A, A @ truth.ravel(), g, zeta=0.5, sigma0=1e-9)
    assert sol.sigma0 > 0 and sol.info["floored_rays"] > 0


def test_sigma0_from_zero_stays_zero_and_x_is_the_posterior_at_the_returned_sigma():
    """From σ₀ = 0 the Eq. 15 update is rounding (it once came out 1e-18-1e-10 and the
    objective ‖y − Φα̂‖²/2σ₀² with it): σ₀ stays 0.  The rays the floor leaves out are
    said, and ``posterior`` at the returned (σ₀, σ) gives x and the variance again
    (the EM's factor starts from the previous iteration's kept set, a new one does not)."""
    g, A, truth = _floored_instance()
    y = A @ truth.ravel()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        with pytest.warns(RuntimeWarning, match="σ₀ = 0 and .* below the pivot floor"):
            sol = bcs(A, y, g, zeta=0.5)
    assert sol.sigma0 == 0.0
    assert sol.info["floored_rays"] > 0
    assert (sol.history["sigma0"] == 0).all()
    assert np.isfinite(sol.objective) and sol.objective < 1e3
    mean, var = posterior(A, y, g, zeta=0.5, sigma0=sol.sigma0, sigma=sol.sigma)
    np.testing.assert_array_equal(mean, sol.x)
    np.testing.assert_array_equal(var, sol.variance)


def test_cell_space_form_at_an_unresolvable_sigma0_is_the_noiseless_limit():
    """σ₀ = 1e-30 is 0 to double precision: the cell form gives the σ₀ = 0 posterior
    (pseudo-inverse), not weights 1/σ₀² on rounding noise."""
    g, A, y, _, _ = instance(23, shape=(6, 6), m=14)
    zero = np.ones(g.shape, dtype=bool)
    zero[1:4, 2:5] = False  # 9 unknown cells < 14 rays: cell space
    cells = np.flatnonzero(~zero.ravel())
    A = A.copy()
    A[:, cells[1]] = A[:, cells[0]]  # two cells every ray sees alike: M is singular
    mean_ref, Sigma_ref = textbook_posterior(A[:, cells], y, dense_S(g, 0.6, cells),
                                             np.ones(cells.size), 0.0)
    for sigma0 in (1e-30, 1e-12, 1e-9):  # unresolvable, and resolvable but tiny
        mean, var = posterior(A, y, g, zeta=0.6, sigma0=sigma0, sigma=1.0, zero=zero,
                              form="cell")
        np.testing.assert_allclose(mean.ravel()[cells], mean_ref, rtol=0,
                                   atol=1e-6 * np.abs(mean_ref).max())
        np.testing.assert_allclose(var.ravel()[cells], np.diag(Sigma_ref), rtol=0, atol=1e-6)


def test_a_non_finite_posterior_ends_with_status_error_and_its_warning(monkeypatch):
    """Whatever else is warned at the end (here: rays floored at a tiny σ₀), a run that
    broke off on non-finite values says so."""
    import dataclasses

    from seethrough.rays import ray_matrix
    from seethrough.sampling import sample
    from seethrough.solvers._bcs_engine import PosteriorEngine

    g = Grid((8, 8), resolution=0.5)
    truth = np.zeros((8, 8))
    truth[2:5, 3:6] = 1.0
    tx, rx = sample(g, "random", rate=30, seed=2)
    A = ray_matrix(g, tx, rx)
    real = PosteriorEngine.posterior
    calls = []

    def breaking(self, *a):
        calls.append(1)
        post = real(self, *a)
        return dataclasses.replace(post, mean=post.mean * np.nan) if len(calls) == 60 else post

    monkeypatch.setattr(PosteriorEngine, "posterior", breaking)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        sol = bcs(A, A @ truth.ravel(), g, zeta=0.5)
    assert sol.status == "error" and sol.n_iter == 59
    assert any("status='error'" in str(w.message) for w in seen)


# A 10 × 10 map (0.1 m cells) with 25 rays, 4 of them empty, found by a randomized comparison
# with formulations.bcs_map: (ray, cell, length) and the data.
_RUNAWAY_RAYS = [
    (0, 19, 0.038371213947396995), (0, 27, 0.04476641627196318), (0, 28, 0.04796401743424621),
    (0, 29, 0.00959280348684916), (0, 34, 0.003197601162283165), (0, 35, 0.0479640174342462),
    (0, 36, 0.047964017434246234), (0, 37, 0.0031976011622830056),
    (0, 42, 0.009592803486849336), (0, 43, 0.04796401743424617), (0, 44, 0.04476641627196303),
    (0, 50, 0.015988005811415476), (0, 51, 0.047964017434246234), (0, 52, 0.0383712139473969),
    (0, 60, 0.03197601162283076), (1, 4, 0.002892795775993963), (1, 5, 0.046284732415904126),
    (1, 14, 0.049177528191898114), (1, 23, 0.008678387327981988), (1, 24, 0.040499140863916094),
    (1, 33, 0.04917752819189813), (1, 42, 0.014463978879970078), (1, 43, 0.034713549311928014),
    (1, 52, 0.04917752819189809), (1, 61, 0.020249570431958103), (1, 62, 0.02892795775993996),
    (1, 71, 0.04917752819189813), (1, 80, 0.026035161983946162), (1, 81, 0.02314236620795197),
    (1, 90, 0.04917752819189813), (2, 0, 0.04495761382434669), (2, 10, 0.04133438507863461),
    (3, 0, 0.047403919104093396), (3, 1, 0.030473947995489022), (3, 11, 0.016929971108604402),
    (3, 12, 0.04740391910409339), (3, 13, 0.04401792488237278), (3, 23, 0.003385994221720662),
    (3, 24, 0.0474039191040934), (3, 25, 0.0474039191040934), (3, 26, 0.010157982665163092),
    (3, 36, 0.03724593643893028), (3, 37, 0.04740391910409344), (3, 38, 0.02370195955204688),
    (3, 48, 0.023701959552046563), (3, 49, 0.04740391910409344), (4, 3, 0.021112614406516038),
    (4, 4, 0.040305900230621514), (4, 14, 0.021112614406516038), (4, 15, 0.0403059002306215),
    (4, 25, 0.021112614406516024), (4, 26, 0.04030590023062153), (4, 36, 0.021112614406516052),
    (4, 37, 0.0403059002306215), (4, 47, 0.021112614406516024), (4, 48, 0.0403059002306215),
    (4, 58, 0.021112614406516024), (4, 59, 0.040305900230621555), (4, 69, 0.02111261440651597),
    (5, 89, 0.01860238133651748), (5, 95, 0.02396523001010831), (5, 96, 0.044690405613256),
    (5, 97, 0.044690405613255976), (5, 98, 0.04469040561325596), (5, 99, 0.026088024276738446),
    (6, 9, 0.04890446864496318), (7, 8, 0.040755701654759904), (7, 9, 0.04801849974051238),
    (8, 4, 0.008884706299227054), (8, 5, 0.046283121186671314), (8, 6, 0.046283121186671335),
    (8, 7, 0.024174665976966714), (8, 17, 0.022108455209704555), (8, 18, 0.046283121186671314),
    (8, 19, 0.046283121186671265), (9, 50, 0.05182187172508483), (9, 60, 0.009596642912052719),
    (9, 61, 0.05182187172508483), (9, 71, 0.009596642912052719), (9, 72, 0.05182187172508483),
    (9, 82, 0.009596642912052719), (9, 83, 0.05182187172508478), (9, 93, 0.009596642912052766),
    (9, 94, 0.05182187172508478), (10, 29, 0.0015604851918846457),
    (10, 39, 0.05556206429696632), (10, 48, 0.043056204097213974),
    (10, 49, 0.012505860199752347), (10, 57, 0.028989858705576955),
    (10, 58, 0.02657220559138938), (10, 66, 0.014923513313939875),
    (10, 67, 0.040638550983026434), (10, 75, 0.0008571679223028547),
    (10, 76, 0.05470489637466351), (10, 85, 0.05556206429696631), (10, 94, 0.0423528868276322),
    (10, 95, 0.013209177469334166), (11, 30, 0.04048595079129998),
    (11, 40, 0.04776671997047293), (11, 50, 0.016054248357423112),
    (11, 51, 0.031712471613049825), (11, 61, 0.04776671997047293),
    (11, 71, 0.024827727535673267), (11, 72, 0.022938992434799667),
    (11, 82, 0.04776671997047288), (11, 92, 0.03360120671392345), (11, 93, 0.01416551325654954),
    (13, 40, 0.056014412312338425), (13, 50, 0.002766417044267989),
    (13, 51, 0.05878082935660642), (13, 52, 0.002899205062392849),
    (13, 62, 0.05588162429421357), (13, 63, 0.008564827169053659),
    (13, 73, 0.050216002187552754), (13, 74, 0.014230449275714497),
    (13, 84, 0.04455038008089192), (13, 85, 0.019896071382375306),
    (13, 95, 0.038884757974231104), (13, 96, 0.025561693489036173),
    (14, 1, 0.004539196705973821), (14, 2, 0.05212474686285754), (14, 3, 0.021870675037874),
    (14, 13, 0.03025407182498354), (14, 14, 0.04828054678172184),
    (14, 24, 0.0038442000811357026), (14, 25, 0.052124746862857514),
    (14, 26, 0.022565671662712138), (14, 36, 0.029559075200145408),
    (14, 37, 0.048975543406559977), (14, 47, 0.0031492034562975693),
    (14, 48, 0.05212474686285754), (14, 49, 0.02326066828755027),
    (14, 59, 0.028864078575307213), (15, 20, 0.04740391910409339),
    (15, 21, 0.0033859942217208823), (15, 31, 0.04401792488237253),
    (15, 32, 0.04740391910409338), (15, 33, 0.016929971108604728), (15, 43, 0.0304739479954887),
    (15, 44, 0.047403919104093396), (15, 45, 0.030473947995488544),
    (15, 55, 0.016929971108604856), (15, 56, 0.04740391910409337),
    (15, 57, 0.04401792488237242), (15, 67, 0.003385994221721009),
    (15, 68, 0.04740391910409343), (15, 69, 0.04740391910409343), (16, 9, 0.04353196319783541),
    (16, 17, 0.023046333457677586), (16, 18, 0.051214074350394705),
    (16, 19, 0.007682111152559229), (16, 25, 0.0025607037175197603),
    (16, 26, 0.051214074350394725), (16, 27, 0.028167740892717088),
    (16, 34, 0.03328914832775661), (16, 35, 0.04865337063287493),
    (16, 42, 0.012803518587598766), (16, 43, 0.051214074350394656),
    (16, 44, 0.017924926022638083), (16, 51, 0.043531963197835616),
    (16, 52, 0.03841055576279596), (16, 60, 0.051214074350394725),
    (16, 61, 0.00768211115255911), (17, 9, 0.04742302616837549), (17, 19, 0.04742302616837549),
    (17, 29, 0.003023217918233812), (18, 50, 0.012551283328076738),
    (18, 60, 0.04567682717041228), (18, 70, 0.0456768271704123), (18, 80, 0.03627566985408822),
    (18, 81, 0.009401157316324078), (18, 91, 0.04567682717041225),
    (19, 19, 0.03271130697026303), (19, 29, 0.044606327686722555), (19, 39, 0.0446063276867226),
    (19, 49, 0.04460632768672257), (19, 58, 0.020816286253803856),
    (19, 59, 0.023790041432918713), (19, 68, 0.04460632768672254), (19, 78, 0.0446063276867226),
    (19, 88, 0.0446063276867226), (19, 97, 0.008921265537344484), (19, 98, 0.03568506214937811),
    (21, 88, 0.017874577084766047), (21, 89, 0.05323979045772808),
    (21, 97, 0.03971654240075706), (21, 98, 0.03536521337296207), (22, 4, 0.05196740866872047),
    (22, 13, 0.039752243315882604), (22, 14, 0.01221516535283786),
    (22, 22, 0.012638812706115424), (22, 23, 0.03932859596260505),
    (22, 32, 0.051967408668720474), (22, 41, 0.03749279076506871),
    (22, 42, 0.014474617903651742), (22, 50, 0.01037936015530154),
    (22, 51, 0.04158804851341896), (22, 60, 0.05196740866872045), (22, 70, 0.01673407045446568),
]
_RUNAWAY_Y = [
    0.0299265224116759, 0.05113946100682763, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
    0.0, 0.0, 0.0, 0.07218210185971052, 0.0332857843630176, 0.0, 0.0, 0.0, 0.0, 0.0,
    0.054040643500210275, 0.0, 0.0,
]

def test_x_of_a_run_whose_sigma_ran_away_is_the_posterior_at_the_returned_sigma():
    """40 EM iterations at ζ = 0.2 cells ran σ_k away (1.7e-4 to 91): the last factor,
    started from the previous iteration's kept set, pivoted in another order than a new
    one and gave max |α̂| 8.5e3 where the posterior at the returned σ (and
    formulations.bcs_map) gives 0.61.  The returned posterior is made afresh."""
    g = Grid((10, 10), resolution=0.1)
    A = np.zeros((25, g.n))
    for i, j, v in _RUNAWAY_RAYS:
        A[i, j] = v
    y = np.array(_RUNAWAY_Y)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sol = bcs(A, y, g, zeta=0.02, max_iter=40)
        mean, var = posterior(A, y, g, zeta=0.02, sigma0=sol.sigma0, sigma=sol.sigma)
    np.testing.assert_array_equal(mean, sol.x)
    np.testing.assert_array_equal(var, sol.variance)
    formulations = pytest.importorskip("formulations")
    ref = formulations.bcs_map(A, y, g, zeta=0.02, sigma=sol.sigma, sigma0=sol.sigma0)
    np.testing.assert_allclose(sol.x, ref.x, rtol=0, atol=1e-8 * np.abs(ref.x).max())


def test_rounding_scales_and_rows_of_the_recomputed_quadratic_forms(monkeypatch):
    """The kernels behind the sparse path's recomputed rows, against numpy: the row norms
    of an upper-triangular X, e_k = (Σ|w_kj| d_j)², f_k = Σ(w_kj d_j)², and ‖Xᵀw_k‖²
    for chosen rows (rays outside C skipped)."""
    from seethrough.solvers import _bcs_engine as engine
    from seethrough.solvers import _bcs_kernels as kern

    rng = np.random.default_rng(3)
    r, m, n = 37, 45, 60
    X = np.asfortranarray(np.triu(rng.standard_normal((r, r))))
    np.testing.assert_allclose(kern.upper_row_sumsq(X.T, 5), np.sum(X**2, axis=1),
                               rtol=1e-13)
    W = sp.random_array((n, m), density=0.15, random_state=rng, format="csr")
    W.sort_indices()
    w_ptr, w_ind, w_val = kern.as_csr_parts(W)
    pos = np.full(m, -1, dtype=np.int64)
    kept = rng.permutation(m)[:r]
    pos[kept] = np.arange(r)
    Wd = np.zeros((n, r))  # W's columns in C, in X's order
    Wd[:, pos[kept]] = W.toarray()[:, kept]
    d = rng.uniform(0.5, 2.0, r)
    e, f = np.empty(n), np.empty(n)
    kern.quadratic_scale(w_ptr, w_ind, w_val, pos, d, e, f)
    np.testing.assert_allclose(e, (np.abs(Wd) @ d) ** 2, rtol=1e-13)
    np.testing.assert_allclose(f, (Wd**2) @ d**2, rtol=1e-13)
    rows = np.array([0, 7, 59, 12])
    expected = np.sum((Wd[rows] @ X) ** 2, axis=1)
    q = engine.PosteriorEngine._sums_of_squares(X, w_ptr, w_ind, w_val, pos, rows)
    np.testing.assert_allclose(q, expected, rtol=1e-12)
    monkeypatch.setattr(engine, "_EXACT_BLOCK", 3)  # two blocks, the last one partial
    q = engine.PosteriorEngine._sums_of_squares(X, w_ptr, w_ind, w_val, pos, rows)
    np.testing.assert_allclose(q, expected, rtol=1e-12)


@pytest.mark.parametrize("side", [1, 3, 4])
def test_selected_quadratic_by_tiles_against_numpy(side):
    """q_k = w_kᵀ C⁻¹ w_k and (W c)_k read by tiles of cells, against the dense products:
    tiles that gather their union, tiles over ``max_union`` taken cell by cell, empty rows
    and rays outside C; the same bits for any split of the tiles among the blocks."""
    from seethrough.solvers import _bcs_kernels as kern

    rng = np.random.default_rng(11)
    ny, nx, m = 6, 10, 50
    n = ny * nx
    W = sp.random_array((n, m), density=0.2, random_state=rng, format="lil")
    W[[4, 17, 33]] = 0.0  # empty rows (pruned cells)
    W = sp.csr_array(W)
    W.sort_indices()
    w_ptr, w_ind, w_val = kern.as_csr_parts(W)
    kept = np.sort(rng.permutation(m)[:41])  # rays in C, in increasing position order
    r = kept.size
    pos = np.full(m, -1, dtype=np.int64)
    pos[kept] = np.arange(r)
    B = rng.standard_normal((r, r))
    cinv = B @ B.T + r * np.eye(r)
    Wd = W.toarray()[:, kept]
    expected_q = np.einsum("ij,jk,ik->i", Wd, cinv, Wd)
    cvec = rng.standard_normal(m)
    expected_wc = W @ cvec
    tile_ptr, tile_cells = kern.cell_tiles(*np.divmod(np.arange(n), nx), side)
    assert np.array_equal(np.sort(tile_cells), np.arange(n))
    sizes = []  # rays in C that each tile's rows meet
    for lo, hi in zip(tile_ptr[:-1], tile_ptr[1:], strict=True):
        rays = np.concatenate([W.indices[W.indptr[k]:W.indptr[k + 1]] for k in tile_cells[lo:hi]])
        sizes.append(np.count_nonzero(pos[np.unique(rays)] >= 0))
    lower = np.tril(cinv) + np.triu(np.full((r, r), np.nan), 1)  # only the lower is read
    results = []
    for max_union in (r, int(np.median(sizes)), 1):
        for nblk in (1, 7):
            q, wc = np.full(n, np.nan), np.full(n, np.nan)
            kern.selected_quadratic(tile_ptr, tile_cells, w_ptr, w_ind, w_val, pos, lower,
                                    cvec, max_union, nblk, q, wc)
            np.testing.assert_allclose(q, expected_q, rtol=1e-13, atol=0)
            np.testing.assert_allclose(wc, expected_wc, rtol=1e-13, atol=1e-14)
            results.append(q)
        assert np.array_equal(results[-1], results[-2])


@pytest.mark.parametrize("sigma0", [0.0, 0.2])
def test_sparse_path_over_a_ragged_set_of_unknown_cells(sigma0):
    """Truncated S over the cells outside an irregular ``zero`` mask (the tiles of the
    selected quadratic forms then hold from 1 to 64 cells), against Eq. 11 written densely
    over those cells; 0 on the fixed cells."""
    g, A, y, rng = _large_sparse_instance(31, m=80)
    iy, ix = np.divmod(np.arange(g.n), g.shape[1])
    zero = ((iy - 17.5) ** 2 + (ix - 9.0) ** 2 < 60.0) | (rng.random(g.n) < 0.2)
    unknown = np.flatnonzero(~zero)
    sigma = np.exp(0.3 * rng.standard_normal(g.n))
    mean, var = posterior(A, y, g, zeta=0.3, sigma0=sigma0, sigma=sigma.reshape(g.shape),
                          zero=zero.reshape(g.shape), correlation_method="sparse",
                          correlation_tol=1e-12)
    m_u, Sigma_u = textbook_posterior(A[:, unknown], y, dense_S(g, 0.3, unknown),
                                      sigma[unknown], sigma0)
    mean_ref, var_ref = np.zeros(g.n), np.zeros(g.n)
    mean_ref[unknown], var_ref[unknown] = m_u, np.diag(Sigma_u)
    np.testing.assert_allclose(mean.ravel(), mean_ref, rtol=0, atol=1e-8 * np.abs(mean_ref).max())
    np.testing.assert_allclose(var.ravel(), var_ref, rtol=0, atol=1e-8 * var_ref.max())
