"""Estimating the correlation length ζ of the BCS prior from sample maps (Sec. IV-A1).

The prior covariance of Algorithm 1 is R = (σσᵀ)∘S with the exponential
correlation S_k1k2 = exp(−‖ξ_k1 − ξ_k2‖/ζ).  ζ is fixed a priori from a set
𝒳 of binary maps: Eq. 12 of the paper pools, over the maps, the fraction of
cell pairs at distance d ± ε whose values agree,

    γ(d) = Σ_x Σ_{(k1,k2) ∈ B(x,d)} ¬(x_k1 ⊕ x_k2) / Σ_x |B(x,d)|,

and fits an exponential γ(d) ≈ exp(−d/ζ) to it at the distances D = [d_1..d_M].

The counts are computed for every lag offset (δy, δx) at once with FFT
autocorrelations — agreements at a lag are autocorr(x) + autocorr(1 − x) and
the number of in-grid pairs is autocorr(1) = (ny − |δy|)(nx − |δx|) — then
the lags are binned by their length in metres.  No loop runs over pairs.

About the fit.  The paper prints ζ̂ = −DᵀΓ / DᵀD with Γ = log γ(D).  That
expression is the least-squares slope c of log γ(d) ≈ −c·d, i.e. it estimates
1/ζ (its unit is 1/metre, while ζ is a length).  :func:`fit_zeta` returns the
length ζ̂ = 1/c = −DᵀD / DᵀΓ, so that γ(d) = exp(−d/ζ) gives back ζ exactly.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from scipy.signal import fftconvolve

from seethrough._validation import check_array, check_scalar, fail
from seethrough.grid import Grid, as_grid

__all__ = [
    "DEFAULT_N_DISTANCES",
    "correlation_function",
    "default_distances",
    "estimate_zeta",
    "fit_zeta",
    "lag_counts",
]

DEFAULT_N_DISTANCES = 5
"""Default number of fit distances: D = resolution · [1, 2, ..., 5]."""


def default_distances(grid: Grid | tuple[int, int]) -> np.ndarray:
    """The default fit distances D = resolution · [1, ..., DEFAULT_N_DISTANCES] (metres).

    With the default ε = resolution / 2 the bins around these distances are
    the disjoint annuli of lag lengths [k − ½, k + ½) cells, so every lag up
    to 5½ cells is counted exactly once.
    """
    g = as_grid(grid)
    return g.resolution * np.arange(1, DEFAULT_N_DISTANCES + 1, dtype=float)


def _check_map(name: str, value: Any) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim != 2 or arr.size == 0:
        fail(name, "a non-empty 2-D binary map (ny, nx)", arr)
    if arr.dtype == bool:
        return arr.astype(float)
    if arr.dtype.kind not in "biuf" or not np.isin(arr, (0, 1)).all():
        fail(name, "a binary map with values 0 and 1", arr)
    return arr.astype(float)


def _as_maps(maps: Any) -> list[np.ndarray]:
    if isinstance(maps, np.ndarray) and maps.ndim == 2:
        maps = [maps]
    elif isinstance(maps, np.ndarray) and maps.ndim == 3:
        maps = list(maps)
    if not isinstance(maps, Iterable):
        fail("maps", "a sequence of binary maps (ny, nx)", maps)
    out = [_check_map(f"maps[{i}]", m) for i, m in enumerate(maps)]
    if not out:
        fail("maps", "at least one binary map", maps)
    return out


def _autocorr(a: np.ndarray) -> np.ndarray:
    # Linear (not circular) autocorrelation at every lag, shape (2ny-1, 2nx-1);
    # the values are integer counts, so rounding removes the FFT's rounding noise.
    return np.rint(fftconvolve(a, a[::-1, ::-1], mode="full"))


def lag_counts(x: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Agreeing and total ordered cell pairs of a binary map at every lag offset.

    Parameters
    ----------
    x : array_like, shape (ny, nx)
        Binary map (0/1).

    Returns
    -------
    dy, dx : ndarray of int, shape (2ny-1, 2nx-1)
        Lag offsets in cells (rows, columns).
    agree : ndarray, shape (2ny-1, 2nx-1)
        Number of ordered pairs (k1, k2) with k2 − k1 = (dy, dx) and x_k1 = x_k2,
        i.e. Σ ¬(x_k1 ⊕ x_k2) = autocorr(x) + autocorr(1 − x).
    total : ndarray, shape (2ny-1, 2nx-1)
        Number of ordered in-grid pairs at that lag, (ny − |dy|)(nx − |dx|).
    """
    xm = _check_map("x", x)
    ny, nx = xm.shape
    agree = _autocorr(xm) + _autocorr(1.0 - xm)
    dy, dx = np.meshgrid(np.arange(-(ny - 1), ny), np.arange(-(nx - 1), nx), indexing="ij")
    total = (ny - np.abs(dy)) * (nx - np.abs(dx)).astype(float)
    return dy, dx, agree, total


def correlation_function(
    maps: Any,
    grid: Grid | tuple[int, int],
    distances: Any,
    *,
    eps: float | None = None,
) -> np.ndarray:
    """γ(d) of Eq. 12: fraction of cell pairs at distance d ± ε that agree, pooled over maps.

    Parameters
    ----------
    maps : sequence of array_like (ny, nx), or one 2-D map, or a 3-D stack
        The sample maps 𝒳 (binary).  They may differ in shape; all use the
        cell size of ``grid``.
    grid : Grid or (ny, nx)
        Only ``grid.resolution`` is used: it turns lags in cells into metres.
    distances : array_like, shape (M,)
        Distances d (metres, ≥ 0).
    eps : float, optional
        Half-width ε of each distance bin (metres); default ``grid.resolution / 2``.

    Returns
    -------
    gamma : ndarray, shape (M,)
        γ(d_i) = Σ_x agreeing pairs / Σ_x pairs in B(x, d_i); ordered pairs
        (k1, k2), including k1 = k2 when d_i ≤ ε.

    Raises
    ------
    ValueError
        If no cell pair of any map lies within ε of some distance (γ would be 0/0).
    """
    g = as_grid(grid)
    mats = _as_maps(maps)
    d = check_array("distances", distances, ndim=1)
    if d.size == 0 or np.any(d < 0):
        fail("distances", "a non-empty 1-D array of distances >= 0 (metres)", d)
    e = g.resolution / 2 if eps is None else check_scalar("eps", eps, low=0.0)
    agree_sum = np.zeros(d.size)
    total_sum = np.zeros(d.size)
    for x in mats:  # one FFT per map; pairs are never enumerated
        dy, dx, agree, total = lag_counts(x)
        r = g.resolution * np.hypot(dy, dx).ravel()
        inbin = np.abs(r[None, :] - d[:, None]) <= e  # (M, lags)
        agree_sum += inbin @ agree.ravel()
        total_sum += inbin @ total.ravel()
    empty = np.flatnonzero(total_sum == 0)
    if empty.size:
        msg = (
            f"distances: no cell pair lies within eps={e:g} m of distance "
            f"{d[empty[0]]:g} m in any map; choose distances between 0 and the map size "
            "or a larger eps"
        )
        raise ValueError(msg)
    return agree_sum / total_sum


def fit_zeta(distances: Any, gamma: Any) -> float:
    """Least-squares exponential fit γ(d) ≈ exp(−d/ζ); returns ζ̂ = −DᵀD / DᵀΓ.

    Parameters
    ----------
    distances : array_like, shape (M,)
        D, metres (not all zero).
    gamma : array_like, shape (M,)
        γ(D), in (0, 1].

    Returns
    -------
    float
        ζ̂ in metres; ``inf`` when γ = 1 at every distance (a constant map:
        perfectly correlated cells).

    Notes
    -----
    Γ = log γ(D); minimising ‖Γ + c·D‖² gives c = −DᵀΓ / DᵀD, the
    expression printed in Sec. IV-A1, which is the decay rate 1/ζ.  ζ̂ is its
    reciprocal (see the module docstring).

    Examples
    --------
    >>> import numpy as np
    >>> d = np.array([0.1, 0.2, 0.3])
    >>> round(fit_zeta(d, np.exp(-d / 0.25)), 12)
    0.25
    """
    d = check_array("distances", distances, ndim=1)
    gam = check_array("gamma", gamma, shape=(d.size,))
    if not np.any(d > 0):
        fail("distances", "at least one positive distance", d)
    if np.any(gam <= 0) or np.any(gam > 1 + 1e-12):
        bad = int(np.flatnonzero((gam <= 0) | (gam > 1 + 1e-12))[0])
        msg = (
            f"gamma: expected values in (0, 1], got {gam[bad]!r} at distance {d[bad]:g} m "
            "(no agreeing pair there: log γ is undefined; choose other distances)"
        )
        raise ValueError(msg)
    big_gamma = np.log(np.minimum(gam, 1.0))
    slope = -float(d @ big_gamma) / float(d @ d)  # = 1/ζ̂, the paper's −DᵀΓ/DᵀD
    if slope <= 0.0:
        return float("inf")
    return 1.0 / slope


def estimate_zeta(
    maps: Any | None,
    grid: Grid | tuple[int, int],
    *,
    distances: Sequence[float] | np.ndarray | None = None,
    eps: float | None = None,
) -> float:
    """ζ̂ from a set of sample maps (Sec. IV-A1, Eq. 12 and the exponential fit).

    Parameters
    ----------
    maps : sequence of binary maps, or None
        The set 𝒳; ``None`` uses the built-in set
        ``seethrough.maps.sample_maps(grid.shape)``.
    grid : Grid or (ny, nx)
        Gives the cell size (metres) and, for ``maps=None``, the map shape.
    distances : array_like, optional
        D in metres; default :func:`default_distances` (1 to 5 cells).
    eps : float, optional
        Bin half-width ε, metres; default ``grid.resolution / 2``.

    Returns
    -------
    float
        ζ̂ in metres (see :func:`fit_zeta`).
    """
    g = as_grid(grid)
    if maps is None:
        from seethrough.maps import sample_maps

        maps = sample_maps(g.shape)
    d = default_distances(g) if distances is None else check_array("distances", distances, ndim=1)
    gamma = correlation_function(maps, g, d, eps=eps)
    return fit_zeta(d, gamma)
