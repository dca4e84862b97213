"""Particle weights: log-space normalisation, effective sample size, resampling, map mixing.

Steps 2-4 of the RBPF of Sec. III of the paper: the weights of Eq. 7 are
kept as logarithms and normalised with log-sum-exp, so that likelihoods of
hundreds of beams never underflow; L_eff = 1 / Σ_ℓ (w^[ℓ])² decides when to
resample (step 3); the reported map posterior is the weighted mixture
Σ_ℓ w^[ℓ] p(x | z_{1:t}, q^[ℓ]_{1:t}) (step 4), returned as log-odds ψ.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.special import logsumexp

from seethrough._validation import check_array, check_rng, check_scalar, fail

__all__ = [
    "effective_sample_size",
    "mix_log_odds",
    "normalize_log_weights",
    "systematic_resample",
]


def normalize_log_weights(log_w: Any) -> np.ndarray:
    """Normalised weights w_ℓ = exp(log w_ℓ − logsumexp(log w)) (they sum to 1).

    Parameters
    ----------
    log_w : array_like, shape (L,)
        Unnormalised log weights; ``-inf`` allowed (weight 0), not all of them.

    Returns
    -------
    ndarray, shape (L,)
    """
    lw = check_array("log_w", log_w, ndim=1, finite=False)
    if lw.size == 0 or np.isnan(lw).any() or np.isposinf(lw).any() or np.isneginf(lw).all():
        fail("log_w", "log weights without NaN or +inf, not all -inf", lw)
    return np.exp(lw - logsumexp(lw))


def effective_sample_size(weights: Any) -> float:
    """L_eff = 1 / Σ_ℓ (w^[ℓ])² of normalised weights (step 3 of Sec. III).

    Between 1 (one particle carries all the weight) and L (uniform weights).
    """
    w = check_array("weights", weights, ndim=1)
    if w.size == 0 or np.any(w < 0) or not np.isclose(w.sum(), 1.0, rtol=0, atol=1e-9):
        fail("weights", "non-negative weights summing to 1", w)
    return float(1.0 / np.sum(w**2))


def systematic_resample(
    weights: Any, *, seed: Any = None, offset: float | None = None
) -> np.ndarray:
    """Low-variance (systematic) resampling: L indices drawn with probability w (step 3).

    One uniform u ~ U[0, 1) places L equally spaced pointers (u + i) / L,
    i = 0..L−1, on the cumulative weights; particle ℓ is picked once for each
    pointer in [Σ_{j<ℓ} w_j, Σ_{j≤ℓ} w_j).  Each particle is picked
    ⌊L w_ℓ⌋ or ⌈L w_ℓ⌉ times (Thrun et al., *Probabilistic Robotics*, Table 4.4).

    Parameters
    ----------
    weights : array_like, shape (L,)
        Normalised weights.
    seed : int, numpy.random.Generator or None
        Source of u.
    offset : float in [0, 1), optional
        Use this u instead of a random one (for checks by hand).

    Returns
    -------
    ndarray of int, shape (L,)
        Indices of the selected particles, ascending.
    """
    w = check_array("weights", weights, ndim=1)
    if w.size == 0 or np.any(w < 0) or not np.isclose(w.sum(), 1.0, rtol=0, atol=1e-9):
        fail("weights", "non-negative weights summing to 1", w)
    n = w.size
    if offset is None:
        u = check_rng(seed).uniform()
    else:
        u = check_scalar("offset", offset, low=0.0, high=1.0, high_inclusive=False)
    pointers = (u + np.arange(n)) / n
    cumulative = np.cumsum(w)
    cumulative[-1] = 1.0  # guard against rounding leaving the last pointer past the end
    return np.searchsorted(cumulative, pointers, side="right").astype(np.int64)


def mix_log_odds(psis: Any, weights: Any) -> np.ndarray:
    """Log-odds of the mixture Σ_ℓ w_ℓ p_ℓ of per-particle maps (step 4 of Sec. III).

    With p_ℓ = σ(ψ_ℓ), the mixture's log-odds is
    ψ = log Σ_ℓ w_ℓ σ(ψ_ℓ) − log Σ_ℓ w_ℓ σ(−ψ_ℓ), evaluated with log-sum-exp
    and log σ(x) = −log(1 + e^{−x}), so saturated cells stay finite.

    Parameters
    ----------
    psis : array_like, shape (L, ny, nx)
        Log-odds maps of the particles.
    weights : array_like, shape (L,)
        Non-negative weights summing to 1.

    Returns
    -------
    ndarray, shape (ny, nx)
    """
    ps = np.asarray(psis)
    if ps.dtype.kind != "f":
        ps = check_array("psis", psis)
    w = check_array("weights", weights, ndim=1)
    if ps.ndim < 1 or ps.shape[0] != w.size:
        fail("psis", f"one map per weight ({w.size})", ps)
    if np.any(w < 0) or not np.isclose(w.sum(), 1.0, rtol=0, atol=1e-9):
        fail("weights", "non-negative weights summing to 1", w)
    # A running log-sum-exp over the particles: memory of two maps, not of L copies.
    log_occ = np.full(ps.shape[1:], -np.inf)
    log_free = np.full(ps.shape[1:], -np.inf)
    for k in np.flatnonzero(w > 0):
        p = ps[k]
        if not np.all(np.isfinite(p)):
            fail("psis", "finite log-odds", p)
        lw = np.log(w[k])
        np.logaddexp(log_occ, lw - np.logaddexp(0.0, -p), out=log_occ)
        np.logaddexp(log_free, lw - np.logaddexp(0.0, p), out=log_free)
    return log_occ - log_free
