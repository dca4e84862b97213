"""The randomized comparison of the fast BCS posterior with a dense textbook
(experiments.bcs_random_problems)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from experiments.bcs_random_problems import (
    _correlation,
    random_bcs_problem,
    random_bcs_trial,
    textbook_posterior,
)


def _well_conditioned(seed: int, m: int = 12, n: int = 20):
    rng = np.random.default_rng(seed)
    A = rng.random((m, n)) * (rng.random((m, n)) < 0.5)
    S = _correlation((4, 5), 0.7, np.arange(n))
    sigma = rng.uniform(0.5, 2.0, n)
    y = A @ rng.standard_normal(n)
    return A, y, S, sigma


@pytest.mark.parametrize("seed", range(3))
def test_textbook_is_eq_11_with_dense_inverses(seed) -> None:
    """σ₀ > 0: Σ = (ΦᵀΦ/σ₀² + R⁻¹)⁻¹ and α̂ = ΣΦᵀy/σ₀² (Eq. 11) on a well-conditioned R,
    and the trace, residual and γ that the updates read."""
    A, y, S, sigma = _well_conditioned(seed)
    s0 = 0.3
    R = np.outer(sigma, sigma) * S
    Sigma = np.linalg.inv(A.T @ A / s0**2 + np.linalg.inv(R))
    mean = Sigma @ A.T @ y / s0**2
    got = textbook_posterior(A, y, S, sigma, s0)
    np.testing.assert_allclose(got["mean"], mean, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got["var"], np.diag(Sigma), rtol=1e-9)
    np.testing.assert_allclose(got["gamma"], 1 - np.diag(Sigma) / sigma**2, rtol=1e-8)
    assert math.isclose(got["trace_asa"], np.trace(A @ Sigma @ A.T), rel_tol=1e-9)
    assert math.isclose(got["resid2"], float(np.sum((y - A @ mean) ** 2)), rel_tol=1e-9)
    dof = A.shape[0] - (A.shape[1] - np.trace(np.linalg.solve(R, Sigma)))
    assert math.isclose(got["dof"], dof, rel_tol=1e-9)


def test_textbook_noiseless_limit_is_the_pseudo_inverse() -> None:
    """σ₀ = 0: α̂ = RΦᵀ(ΦRΦᵀ)⁺y, Σ = R − RΦᵀ(ΦRΦᵀ)⁺ΦR, and the problem is posed."""
    A, y, S, sigma = _well_conditioned(5)
    R = np.outer(sigma, sigma) * S
    Cp = np.linalg.pinv(A @ R @ A.T, hermitian=True)
    got = textbook_posterior(A, y, S, sigma, 0.0)
    assert got["posed"]
    np.testing.assert_allclose(got["mean"], R @ A.T @ Cp @ y, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got["var"], np.diag(R - R @ A.T @ Cp @ A @ R), rtol=1e-8,
                               atol=1e-12)


def test_noiseless_data_outside_the_range_are_not_posed() -> None:
    """A repeated ray with two values: no map fits both, so σ₀ = 0 is not compared."""
    A, _, S, sigma = _well_conditioned(6, m=4)
    A = np.vstack([A, A[:1]])
    y = np.append(A[:4] @ np.ones(A.shape[1]), A[0] @ np.ones(A.shape[1]) + 1.0)
    assert not textbook_posterior(A, y, S, sigma, 0.0)["posed"]


def _extended_woodbury_mean(A, y, S, sigma, s0):
    """α̂ = RAᵀ(σ₀²I + ARAᵀ)⁻¹y in extended precision (Gaussian elimination, partial
    pivoting, on numpy's longdouble)."""
    ld = np.longdouble
    R = np.outer(sigma.astype(ld), sigma.astype(ld)) * S.astype(ld)
    Al = A.astype(ld)
    C = Al @ R @ Al.T + ld(s0) ** 2 * np.eye(A.shape[0], dtype=ld)
    M = np.concatenate([C, y.astype(ld)[:, None]], axis=1)
    k_max = C.shape[0]
    for k in range(k_max):
        p = k + int(np.argmax(np.abs(M[k:, k])))
        M[[k, p]] = M[[p, k]]
        M[k + 1:] -= np.outer(M[k + 1:, k] / M[k, k], M[k])
    x = np.zeros(k_max, dtype=ld)
    for k in range(k_max - 1, -1, -1):
        x[k] = (M[k, -1] - M[k, k + 1:k_max] @ x[k + 1:]) / M[k, k]
    return (R @ Al.T @ x).astype(float)


def test_textbook_and_fast_posterior_agree_with_extended_precision() -> None:
    """Seed 44 (σ₀ = 0.005 of a data scale of 1, C's condition 6e6): an information-form
    textbook with (I + BᵀB/σ₀²)⁻¹ lost 2e-5 of α̂ here.  The SVD form and the fast
    solver both agree with an extended-precision Woodbury solve."""
    from seethrough.solvers.bcs import posterior

    p = random_bcs_problem(44)
    A, y, shape, zeta, zero = p["A"], p["y"], p["shape"], p["zeta"], p["zero"]
    assert zero is None and p["sigma0"] > 0
    cells = np.arange(A.shape[1])
    S = _correlation(shape, zeta, cells)
    sig = p["sigma"].ravel()
    exact = _extended_woodbury_mean(A, y, S, sig, p["sigma0"])
    scale = np.abs(exact).max()
    text = textbook_posterior(A, y, S, sig, p["sigma0"])["mean"]
    fast, _ = posterior(A, y, shape, zeta=zeta, sigma0=p["sigma0"], sigma=p["sigma"])
    assert np.abs(text - exact).max() <= 1e-11 * scale
    assert np.abs(fast.ravel() - exact).max() <= 1e-11 * scale


@pytest.mark.parametrize(("form", "method"), [("auto", "dense"), ("auto", "sparse"),
                                              ("measurement", "fft"), ("cell", "dense")])
def test_first_trials_pass_with_every_error_within_1e_6(form, method) -> None:
    """The fast posterior and three EM / fast-rule iterations against the textbook on the
    first random problems (every in-regime, posed row within 1e-6)."""
    compared = 0
    for seed in range(40):
        row = random_bcs_trial(seed, form=form, correlation_method=method)
        assert row["exception"] == ""
        assert row["failed"] == 0.0, row
        if row["posed"] and row["in_regime"]:
            compared += 1
            assert row["worst_error"] <= 1e-6
    assert compared >= 3


def test_a_forced_form_outside_its_regime_is_reported_not_failed() -> None:
    """Seed 46: 46 rays on 36 cells, σ₀ = 0, ζ = 13 cells.  The measurement form forced
    there misses diag Σ by 3e-5 of its largest value (rounding of σ_k²(1 − q_k) on
    variances of 1e-8 σ_k²); auto takes the cell form and is within 1e-6."""
    forced = random_bcs_trial(46, form="measurement", correlation_method="dense")
    auto = random_bcs_trial(46, form="auto", correlation_method="dense")
    assert forced["m"] > forced["n_unknown"] and forced["posed"]
    assert not forced["in_regime"] and forced["failed"] == 0.0
    assert forced["var_error"] > 1e-6
    assert auto["in_regime"] and auto["worst_error"] <= 1e-6



@pytest.mark.parametrize("seed", [854984837, 2551927091, 648320671])
def test_truncated_s_is_exact_where_an_explicit_inverse_cancels(seed, monkeypatch) -> None:
    """Three of the five problems (of 1,500) where the truncated S missed diag Σ by
    2e-6-3e-4 of its largest value: ζ = 0.2 cells, σ_k over four decades, σ₀ = 0 or
    small.  Its q_k = w_kᵀC⁻¹w_k read from an explicit C⁻¹ cancelled; the rows whose
    rounding estimate is large are now recomputed as sums of squares, which brings the
    error to that of the dense path.  Without the recomputation the miss is back."""
    import seethrough.solvers._bcs_engine as engine

    sparse = random_bcs_trial(seed, form="auto", correlation_method="sparse")
    dense = random_bcs_trial(seed, form="auto", correlation_method="dense")
    assert sparse["in_regime"] and sparse["posed"] and sparse["failed"] == 0.0
    assert sparse["var_error"] <= 1e-8
    assert sparse["var_error"] <= 10 * max(dense["var_error"], 1e-10)
    monkeypatch.setattr(engine, "QUADRATIC_TOL", math.inf)
    unfixed = random_bcs_trial(seed, form="auto", correlation_method="sparse")
    assert unfixed["var_error"] > 1e-6


@pytest.mark.slow
def test_truncated_s_on_a_larger_map_matches_the_textbook(monkeypatch) -> None:
    """Trial 168 of ``bcs_larger_problems`` (40², 1,180 rays, ζ = 0.2 cells, σ_k over four
    decades, σ₀ = 0), one of the three of 200 where the truncated S read from the
    explicit C⁻¹ missed diag Σ (by 1.9e-5 of its largest value)."""
    import seethrough.solvers._bcs_engine as engine
    from experiments.bcs_random_problems import larger_bcs_trial

    seed = 3779372339
    row = larger_bcs_trial(seed, correlation_method="sparse")
    assert row["shape"] == "40x40" and row["m"] == 1180 and row["zeta"] == 0.2
    assert row["in_regime"] and row["posed"] and row["sigma0"] == 0.0
    assert row["var_error"] <= 1e-8 and row["mean_error"] <= 1e-8
    monkeypatch.setattr(engine, "QUADRATIC_TOL", math.inf)
    unfixed = larger_bcs_trial(seed, correlation_method="sparse")
    assert unfixed["var_error"] > 1e-6
