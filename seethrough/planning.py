"""Adaptive wireless data collection: the next TX/RX positions from the current map (Sec. VII).

The robots stand on the admissible positions P of a :class:`~seethrough.sampling.Route`.
After each measurement the next pair (ξ₁,t+1, ξ₂,t+1) is chosen among the admissible
pairs F_t of Eq. 19 by one of two rules over the occupied and unknown cells I_{o,u}:

* ad-hoc (Eq. 20): argmax φ_{o,u}ᵀ(p₁, p₂) · exp(−c), c the column sums of Φ_{o,u,t}
  (the rays measured so far): the new ray crosses the cells crossed least;
* variance-based (Eq. 21, BCS only): argmax φ_{o,u}ᵀ(p₁, p₂) · diag(Σ̂_{o,u,t}): the new
  ray crosses the cells the current BCS posterior is least sure about.

Every candidate ray of the route (all unordered pairs of positions on different sides)
is traced once into one sparse matrix (:class:`CandidateSet`), so a rule scores every
candidate with one sparse matrix–vector product.

The BCS posterior of Eq. 11 is kept at fixed hyper-parameters in its
*measurement-space* form (:class:`GaussianPosterior`)::

    G = Φ R Φᵀ + σ₀² I = L Lᵀ,   W = L⁻¹ Φ R,   z = L⁻¹ ỹ
    α̂ = Wᵀ z,                    Σ̂ = R − Wᵀ W,   diag(Σ̂) = σ∘σ − Σᵢ Wᵢ²

which equals Eq. 11 by the Woodbury identity (S is applied exactly by
:func:`seethrough.correlation.correlation`: dense or FFT).  One new row φ borders the
Cholesky factor L (``l = W φ``, ``λ² = φᵀRφ + σ₀² − ‖l‖²``) and appends one row
``(φᵀR − lᵀW)/λ`` to W, in O(n·m) time for m measurements and n cells.  This form was
chosen over a dense Σ̂ with Sherman–Morrison (O(n²) per row and n² memory) because m ≪ n
during collection, and because it never inverts R: EM (Eq. 15) drives many σₖ to 0, which
makes R singular, and σ₀ = 0 (noiseless data) is its exact limit.  For σ₀ = 0 the noise
variance is floored at a tiny *jitter* (see :class:`GaussianPosterior`) so that G stays
positive definite when a new ray is a combination of earlier ones.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
import scipy.sparse as sp

from seethrough._validation import (
    check_array,
    check_choice,
    check_mask,
    check_matrix,
    check_points,
    check_rng,
    check_scalar,
    check_vector,
    fail,
)
from seethrough.correlation import correlation
from seethrough.defaults import (
    EM_TOL,
    INITIAL_RATE,
    SIGMA_CELL_INIT,
    TAU_MAX,
    ZETA,
)
from seethrough.grid import Grid, as_grid
from seethrough.rays import LOG10_E, ray_matrix
from seethrough.sampling import Route, n_measurements, random_pair_indices

__all__ = [
    "DEFAULT_JITTER",
    "METHODS",
    "RULES",
    "AdaptiveResult",
    "CandidateSet",
    "Choice",
    "GaussianPosterior",
    "Planner",
    "adaptive_collection",
    "adhoc_weights",
    "admissible_pairs",
    "nmse",
    "plan_next",
    "variance_weights",
]

RULES = ("variance", "adhoc", "random")
"""Selection rules: Eq. 21, Eq. 20, and a uniform draw among the admissible pairs."""
METHODS = ("bcs", "tv")
"""Reconstruction methods updated during the collection."""
DEFAULT_JITTER = 1e-10
"""Relative floor of the noise variance, see :class:`GaussianPosterior`."""


# --------------------------------------------------------------------------- admissible set


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped into [−π, π)."""
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def _per_robot(name: str, value: Any, *, low: float = 0.0) -> np.ndarray:
    """A scalar or a pair of per-robot limits as a (2,) float array (∞ allowed)."""
    arr = np.atleast_1d(np.asarray(value, dtype=float))
    if arr.shape == (1,):
        arr = np.repeat(arr, 2)
    if arr.shape != (2,) or np.isnan(arr).any() or (arr < low).any():
        fail(name, f"a number >= {low} (or one per robot, 2 numbers; inf allowed)", value)
    return arr


def admissible_pairs(
    route: Route,
    *,
    current: Any = None,
    d_max: Any = math.inf,
    headings: Any = None,
    max_rotation: Any = math.inf,
    same_side: bool = False,
) -> np.ndarray:
    """The admissible set F_t of Eq. 19 as a boolean (P, P) mask.

    Entry ``[a, b]`` is True when robot 1 (TX) may go to position ``a`` and robot 2
    (RX) to position ``b`` of ``route``:

    * ‖ξᵢ,t − pᵢ‖ ≤ d_max for both robots (the maximum step of Eq. 19);
    * both directional antennas can be aligned along the segment 𝓛(p₁, p₂): robot 1
      must point along p₁ → p₂ and robot 2 along p₂ → p₁; the rotation from the
      robot's current antenna heading, wrapped to [−π, π), must not exceed its
      ``max_rotation`` (unlimited by default);
    * p₁ ≠ p₂ and, unless ``same_side``, the two positions are on different sides of
      the route (a ray along one side sees nothing of the map, Sec. VIII fn. 7).

    Parameters
    ----------
    route : Route
        The admissible positions P and their sides.
    current : array (2, 2), optional
        ξ₁,t and ξ₂,t, the robots' current positions (rows, metres).  Needed when
        ``d_max`` is finite.
    d_max : float or (2,), default inf
        Maximum step of each robot, metres.
    headings : array (2,), optional
        Current antenna headings of robots 1 and 2, radians (x axis = 0,
        counter-clockwise).  Needed when ``max_rotation`` is finite.
    max_rotation : float or (2,), default inf
        Largest antenna rotation of each robot, radians.
    same_side : bool, default False
        Allow both positions on the same side.

    Returns
    -------
    numpy.ndarray of bool, shape (P, P)
    """
    if not isinstance(route, Route):
        fail("route", "a seethrough.sampling.Route", route)
    pos = route.positions
    p = len(route)
    dmax = _per_robot("d_max", d_max)
    rot = _per_robot("max_rotation", max_rotation)
    mask = ~np.eye(p, dtype=bool)
    if not same_side:
        mask &= route.side[:, None] != route.side[None, :]
    if np.isfinite(dmax).any():
        if current is None:
            fail("current", "the robots' positions (2, 2) when d_max is finite", current)
        cur = check_points("current", current, 2)
        for robot, axis in ((0, 1), (1, 0)):
            if np.isfinite(dmax[robot]):
                near = np.hypot(*(pos - cur[robot]).T) <= dmax[robot]
                mask &= np.expand_dims(near, axis)
    if np.isfinite(rot).any() and (rot < np.pi).any():
        if headings is None:
            fail("headings", "the antenna headings (2,) when max_rotation is finite", headings)
        head = check_array("headings", headings, shape=(2,))
        d = pos[None, :, :] - pos[:, None, :]  # d[a, b] = p_b − p_a
        theta = np.arctan2(d[..., 1], d[..., 0])  # robot 1 at a points at b
        if rot[0] < np.pi:
            mask &= np.abs(_wrap(theta - head[0])) <= rot[0]
        if rot[1] < np.pi:
            mask &= np.abs(_wrap(theta + np.pi - head[1])) <= rot[1]
    return mask


# --------------------------------------------------------------------------- candidate rays


@dataclass(frozen=True, eq=False)
class CandidateSet:
    """Every candidate ray of a route, traced once (Eq. 20-21 score them all at once).

    Attributes
    ----------
    grid : Grid
    route : Route
    i, j : numpy.ndarray of int, shape (N,)
        Route indices of the two ends of each candidate, ``i < j``, in lexicographic
        order: candidate indices define the tie rule of :meth:`Planner.next_pair`.
    A : scipy.sparse.csr_array, shape (N, n)
        Row c is φᵀ(p_i[c], p_j[c]) (:func:`seethrough.rays.ray_matrix`).
    lookup : numpy.ndarray of int, shape (P, P)
        Candidate index of the unordered pair {a, b} (symmetric), −1 if not a candidate.
    """

    grid: Grid
    route: Route
    i: np.ndarray
    j: np.ndarray
    A: sp.csr_array
    lookup: np.ndarray = field(repr=False)

    @classmethod
    def build(cls, grid: Any, route: Route, *, same_side: bool = False) -> CandidateSet:
        """Trace the candidate rays of ``route`` on ``grid``.

        Parameters
        ----------
        grid : Grid or (ny, nx)
        route : Route
        same_side : bool, default False
            Also include pairs on the same side of the route (all P(P−1)/2 pairs).
        """
        grid = as_grid(grid)
        if not isinstance(route, Route):
            fail("route", "a seethrough.sampling.Route", route)
        p = len(route)
        i, j = np.triu_indices(p, k=1)
        if not same_side:
            keep = route.side[i] != route.side[j]
            i, j = i[keep], j[keep]
        pos = route.positions
        distinct = np.any(pos[i] != pos[j], axis=1)
        i, j = i[distinct], j[distinct]
        A = ray_matrix(grid, pos[i], pos[j])
        lookup = np.full((p, p), -1, dtype=np.int64)
        lookup[i, j] = np.arange(i.size)
        lookup[j, i] = np.arange(i.size)
        return cls(grid=grid, route=route, i=i, j=j, A=A, lookup=lookup)

    def __len__(self) -> int:
        return int(self.i.size)

    def scores(self, weights: Any) -> np.ndarray:
        """φᵀ(p_i, p_j) · w for every candidate: one sparse product (Eq. 20-21)."""
        w = np.asarray(weights, dtype=float).ravel()
        if w.shape != (self.grid.n,):
            fail("weights", f"a vector of {self.grid.n} cell weights", weights)
        return self.A @ w

    def index(self, a: Any, b: Any) -> np.ndarray:
        """Candidate indices of the pairs (a, b) of route positions (−1 if none)."""
        return self.lookup[np.asarray(a), np.asarray(b)]


def adhoc_weights(A: Any, grid: Any, *, zero: Any = None) -> np.ndarray:
    """exp(−c) of Eq. 20, c the column sums of Φ_{o,u,t}; 0 on the ``zero`` cells.

    Parameters
    ----------
    A : sparse or dense (m, n)
        The rays measured so far, Φ_t.
    grid : Grid or (ny, nx)
    zero : bool (ny, nx), optional
        I_f: the laser-free cells, which do not count.

    Returns
    -------
    numpy.ndarray, shape (n,)
    """
    grid = as_grid(grid)
    mat = check_matrix("A", A, grid.n)
    c = np.asarray(mat.sum(axis=0)).ravel()
    return _weights_from_colsum(c, check_mask("zero", zero, grid.shape))


def _weights_from_colsum(c: np.ndarray, zero: np.ndarray | None) -> np.ndarray:
    w = np.exp(-c)
    if zero is not None:
        w[zero.ravel()] = 0.0
    return w


def variance_weights(variance: Any, grid: Any, *, zero: Any = None) -> np.ndarray:
    """diag(Σ̂_{o,u,t}) of Eq. 21 on the grid; 0 on the ``zero`` cells."""
    grid = as_grid(grid)
    v = check_array("variance", variance).ravel().copy()
    if v.shape != (grid.n,):
        fail("variance", f"one value per cell ({grid.n})", variance)
    z = check_mask("zero", zero, grid.shape)
    if z is not None:
        v[z.ravel()] = 0.0
    return v


# --------------------------------------------------------------------------- BCS posterior


class GaussianPosterior:
    """The BCS posterior of Eq. 11 at fixed hyper-parameters, updated one row at a time.

    With R = (σσᵀ)∘S (Sec. IV-A; σₖ = 0 on the ``zero`` cells, which fixes α_f = 0 as in
    Eq. 8) the posterior N(α̂, Σ̂) of α given ỹ = Φα + ω is kept as::

        G = Φ R Φᵀ + σ_eff² I = L Lᵀ,   W = L⁻¹ Φ R (m × n),   z = L⁻¹ ỹ
        α̂ = Wᵀ z,   Σ̂ = R − Wᵀ W

    which is Eq. 11 (``Σ̂ = (ΦᵀΦ/σ₀² + R⁻¹)⁻¹``, ``α̂ = Σ̂Φᵀỹ/σ₀²``) by the Woodbury
    identity whenever R is invertible, and its limit otherwise.  :meth:`add` appends a
    row in O(n·m): ``l = Wφ``, ``λ² = φᵀRφ + σ_eff² − ‖l‖²`` (the bordered Cholesky
    pivot, which is also the predictive variance of the new measurement), new row of W
    ``(Rφ − Wᵀl)/λ``, ``z_new = (ỹ − lᵀz)/λ``; then α̂ += w z_new and diag(Σ̂) −= w².
    L itself is never needed.

    Noise floor: ``σ_eff² = max(σ₀², jitter · ρ)`` with ρ = max σₖ² · max(ny, nx) ·
    (resolution · log10 e)², the prior energy φᵀRφ of a straight ray across the grid
    at ζ → 0.  With the default jitter 1e-10 the floor only acts when σ₀ is (nearly)
    0 — where it keeps G positive definite when a ray repeats or is a combination of
    earlier ones — and changes α̂ by a relative ~1e-10.  Each pivot λ² is also floored
    at σ_eff², its exact lower bound (λ² = σ_eff² + φᵀΣ̂φ), against rounding.

    Parameters
    ----------
    grid : Grid or (ny, nx)
    zeta : float
        ζ, metres (≥ 0; 0 means S = I).
    sigma0 : float
        σ₀, noise standard deviation (≥ 0).
    sigma : float or array (ny, nx)
        Prior standard deviations σₖ (≥ 0).
    zero : bool (ny, nx), optional
        Cells fixed to 0 (I_f).
    A, y : optional
        Initial measurements (rows Φ and ỹ), factorised in one batch.
    jitter : float, default :data:`DEFAULT_JITTER`
    capacity : int, optional
        Number of rows to preallocate (grows by doubling).
    """

    def __init__(
        self,
        grid: Any,
        *,
        zeta: float,
        sigma0: float,
        sigma: Any,
        zero: Any = None,
        A: Any = None,
        y: Any = None,
        jitter: float = DEFAULT_JITTER,
        capacity: int | None = None,
    ) -> None:
        self.grid = as_grid(grid)
        self.zeta = check_scalar("zeta", zeta, low=0.0)
        self.sigma0 = check_scalar("sigma0", sigma0, low=0.0)
        self.jitter = check_scalar("jitter", jitter, low=0.0)
        n = self.grid.n
        if np.ndim(sigma) == 0:
            s = np.full(n, check_scalar("sigma", sigma, low=0.0))
        else:
            s = check_array("sigma", sigma, shape=self.grid.shape).ravel().copy()
            if (s < 0).any():
                fail("sigma", "standard deviations >= 0", sigma)
        self.zero = check_mask("zero", zero, self.grid.shape)
        if self.zero is not None:
            s[self.zero.ravel()] = 0.0
        self.s = s
        # S of Sec. IV-A on the whole grid (exact: dense for small grids, else FFT
        # circulant embedding); σ = 0 on the fixed cells restricts R to the unknowns.
        self._S = None if self.zeta == 0.0 else correlation(self.grid, self.zeta, tol=0.0)
        rho = float(np.max(s * s, initial=0.0)) * max(self.grid.shape) * (
            self.grid.resolution * LOG10_E) ** 2
        self.noise_var = max(self.sigma0**2, self.jitter * rho)
        if self.noise_var == 0.0:
            self.noise_var = self.jitter if self.jitter > 0 else np.finfo(float).tiny
        self.m = 0
        self._Wt = np.zeros((n, max(int(capacity or 0), 16)))  # Wᵀ, n × capacity
        self._z = np.zeros(self._Wt.shape[1])
        self._mean = np.zeros(n)
        self._var = s * s  # diag R: S has a unit diagonal
        if A is not None:
            mat = check_matrix("A", A, n)
            self._batch(mat, check_vector("y", y, mat.shape[0]))
        elif y is not None:
            fail("y", "None when A is None", y)

    # -- helpers ---------------------------------------------------------------------

    def prior_apply(self, u: np.ndarray) -> np.ndarray:
        """R u = σ ∘ S(σ ∘ u), for u of shape (n,) or (k, n) (row-wise)."""
        v = self.s * u
        if self._S is None:  # ζ = 0: S = I
            return self.s * v
        return self.s * (self._S.apply_rows(np.atleast_2d(v)).reshape(v.shape))

    def _reserve(self, extra: int) -> None:
        need = self.m + extra
        cap = self._Wt.shape[1]
        if need <= cap:
            return
        new = max(need, 2 * cap)
        wt = np.zeros((self.grid.n, new))
        wt[:, : self.m] = self._Wt[:, : self.m]
        z = np.zeros(new)
        z[: self.m] = self._z[: self.m]
        self._Wt, self._z = wt, z

    def _batch(self, A: sp.csr_array, y: np.ndarray) -> None:
        """Factorise the first rows at once (O(m²n)); only when the state is empty."""
        import scipy.linalg as sla

        m = A.shape[0]
        if m == 0:
            return
        B = self.prior_apply(A.toarray())  # rows of Φ R (R is symmetric)
        G = np.asarray(A @ B.T)
        G[np.diag_indices(m)] += self.noise_var
        try:
            L = np.linalg.cholesky(G)
        except np.linalg.LinAlgError:
            # Rounding made a nearly singular G indefinite: fall back to row by row,
            # whose pivots are floored.
            for r in range(m):
                self.add(A[[r]], y[r])
            return
        self._reserve(m)
        W = sla.solve_triangular(L, B, lower=True, check_finite=False)
        self._Wt[:, :m] = W.T
        self._z[:m] = sla.solve_triangular(L, y, lower=True, check_finite=False)
        self.m = m
        self._mean = W.T @ self._z[:m]
        self._var = self.s * self.s - np.einsum("ij,ij->j", W, W)

    # -- public ----------------------------------------------------------------------

    def predict(self, phi: Any) -> tuple[float, float]:
        """Predictive mean φᵀα̂ and variance φᵀΣ̂φ + σ_eff² of a measurement along φ."""
        row = self._row(phi)
        _, gamma, l_vec = self._pivot(row)
        mean = float(row.data @ self._mean[row.indices])
        return mean, max(gamma - float(l_vec @ l_vec), self.noise_var)

    def _row(self, phi: Any) -> sp.csr_array:
        row = phi if sp.issparse(phi) else sp.csr_array(np.atleast_2d(np.asarray(phi, float)))
        row = sp.csr_array(row, dtype=float)
        row.sum_duplicates()
        if row.shape != (1, self.grid.n):
            fail("phi", f"one row of {self.grid.n} cells", phi)
        return row

    def _pivot(self, row: sp.csr_array) -> tuple[np.ndarray, float, np.ndarray]:
        nz, vals = row.indices, row.data
        dense = np.zeros(self.grid.n)
        dense[nz] = vals
        b = self.prior_apply(dense)  # R φ
        l_vec = np.einsum("i,ij->j", vals, self._Wt[nz, : self.m])  # W φ = L⁻¹ Φ R φ
        gamma = float(vals @ b[nz]) + self.noise_var
        return b, gamma, l_vec

    def add(self, phi: Any, y: float) -> float:
        """Append one measurement ỹ along φ (bordered Cholesky update).

        Returns
        -------
        float
            The pivot λ² = φᵀΣ̂φ + σ_eff² before the update (predictive variance).
        """
        row = self._row(phi)
        y = check_scalar("y", y)
        b, gamma, l_vec = self._pivot(row)
        lam2 = max(gamma - float(l_vec @ l_vec), self.noise_var)
        lam = math.sqrt(lam2)
        self._reserve(1)
        m = self.m
        # einsum, not BLAS gemv: single-threaded and steady when the cores are shared
        # (a 2-thread OpenBLAS gemv of this size was 3x slower under load).
        w = (b - np.einsum("ij,j->i", self._Wt[:, :m], l_vec)) / lam
        zn = (y - float(l_vec @ self._z[:m])) / lam
        self._Wt[:, m] = w
        self._z[m] = zn
        self.m = m + 1
        self._mean += zn * w
        self._var -= w * w
        np.maximum(self._var, 0.0, out=self._var)  # rounding below the exact bound 0
        return lam2

    @property
    def mean(self) -> np.ndarray:
        """α̂ (ny, nx) of Eq. 11 (0 on fixed cells)."""
        return self._mean.reshape(self.grid.shape).copy()

    @property
    def variance(self) -> np.ndarray:
        """diag(Σ̂) (ny, nx) of Eq. 11 (0 on fixed cells)."""
        return self._var.reshape(self.grid.shape).copy()


# --------------------------------------------------------------------------- planner


@dataclass(frozen=True)
class Choice:
    """One chosen pair: candidate index, route positions of robots 1 and 2, its score.

    ``predicted_mean`` and ``predicted_var`` (φᵀα̂ and φᵀΣ̂φ + σ₀² of the pair's
    measurement before it is taken) are filled by :meth:`Planner.plan` when the planner
    has a posterior, NaN otherwise.
    """

    candidate: int
    p1: int
    p2: int
    score: float
    predicted_mean: float = math.nan
    predicted_var: float = math.nan


class Planner:
    """State of the adaptive collection: measured rays, robot poses, and a rule.

    The planner keeps the column sums c of Φ_t (Eq. 20), the measured candidates, the
    robots' positions and antenna headings (Eq. 19) and, for the variance rule, a
    :class:`GaussianPosterior` whose variance it reads (Eq. 21).

    Tie rule of :meth:`next_pair`: among the admissible candidates of maximal score
    (exact equality) the lowest candidate index wins (candidates are ordered
    lexicographically by route indices ``(i, j)``, ``i < j``).  The candidate's
    orientation is ``p1 = i, p2 = j`` unless only the reverse is admissible; when both
    are, the one with the smaller total travel ‖ξ₁ − p₁‖ + ‖ξ₂ − p₂‖ wins, and ``(i, j)``
    on equal travel.

    Parameters
    ----------
    candidates : CandidateSet
    rule : {"variance", "adhoc", "random"}
    zero : bool (ny, nx), optional
        I_f: free cells; they carry no weight in Eq. 20-21.
    posterior : GaussianPosterior, optional
        Needed by the variance rule.
    d_max, max_rotation : float or (2,)
        See :func:`admissible_pairs`.
    exclude_measured : bool, default True
        Never choose a pair already measured (in either orientation).  Without it the
        variance score of a measured ray need not drop to 0 (Eq. 21 sums variances,
        it is not φᵀΣ̂φ), so a rule may pick the same pair again.
    seed : int or Generator, optional
        For the random rule.
    """

    def __init__(
        self,
        candidates: CandidateSet,
        *,
        rule: str = "variance",
        zero: Any = None,
        posterior: GaussianPosterior | None = None,
        d_max: Any = math.inf,
        max_rotation: Any = math.inf,
        exclude_measured: bool = True,
        seed: Any = None,
    ) -> None:
        if not isinstance(candidates, CandidateSet):
            fail("candidates", "a CandidateSet", candidates)
        self.candidates = candidates
        self.grid = candidates.grid
        self.route = candidates.route
        self.rule = check_choice("rule", rule, RULES)
        self.posterior = posterior
        self.zero = check_mask("zero", zero, self.grid.shape)
        self.d_max = _per_robot("d_max", d_max)
        self.max_rotation = _per_robot("max_rotation", max_rotation)
        self.exclude_measured = bool(exclude_measured)
        self.rng = check_rng(seed)
        self.colsum = np.zeros(self.grid.n)
        self.measured = np.zeros(len(candidates), dtype=bool)
        self.current: np.ndarray | None = None  # (2, 2) ξ₁, ξ₂
        self.headings: np.ndarray | None = None  # (2,)
        self._static = None  # F when it does not depend on the robots' state
        self._static_pairs: tuple[np.ndarray, np.ndarray] | None = None

    # -- state -------------------------------------------------------------------------

    def move(self, p1: Any, p2: Any) -> None:
        """Put robot 1 at ``p1`` and robot 2 at ``p2`` (metres), antennas facing each other."""
        a = check_array("p1", p1, shape=(2,))
        b = check_array("p2", p2, shape=(2,))
        self.current = np.vstack([a, b])
        d = b - a
        th = math.atan2(d[1], d[0])
        self.headings = np.array([th, float(_wrap(np.array(th + np.pi)))])

    def record(self, row: Any, *, candidate: int | None = None) -> None:
        """Count one measured ray (a sparse row of Φ) in c and the measured set."""
        r = sp.csr_array(row)
        np.add.at(self.colsum, r.indices, r.data)
        if candidate is not None and candidate >= 0:
            self.measured[candidate] = True

    # -- choice ------------------------------------------------------------------------

    def mask(self) -> np.ndarray:
        """F_t (Eq. 19) for the robots' current state, (P, P)."""
        dynamic = np.isfinite(self.d_max).any() or (self.max_rotation < np.pi).any()
        if not dynamic:
            if self._static is None:
                self._static = admissible_pairs(self.route)
            return self._static
        if self.current is None:
            # Before the first measurement the robots may start anywhere.
            return admissible_pairs(self.route)
        return admissible_pairs(self.route, current=self.current, d_max=self.d_max,
                                headings=self.headings, max_rotation=self.max_rotation)

    def weights(self) -> np.ndarray | None:
        """Cell weights of the rule: exp(−c) (Eq. 20) or diag(Σ̂) (Eq. 21)."""
        if self.rule == "adhoc":
            return _weights_from_colsum(self.colsum, self.zero)
        if self.rule == "variance":
            if self.posterior is None:
                fail("posterior", "a GaussianPosterior for rule='variance'", None)
            return variance_weights(self.posterior._var, self.grid, zero=self.zero)
        return None

    def next_pair(self) -> Choice:
        """argmax over F_t of Eq. 20 / 21 (or a uniform draw for ``rule='random'``).

        Raises
        ------
        ValueError
            If no candidate is admissible.
        """
        c = self.candidates
        F = self.mask()
        if F is self._static and self._static_pairs is not None:
            fwd, rev = self._static_pairs
        else:
            fwd, rev = F[c.i, c.j], F[c.j, c.i]
            if F is self._static:
                self._static_pairs = (fwd, rev)
        ok = fwd | rev
        if self.exclude_measured:
            ok &= ~self.measured
        if not ok.any():
            msg = ("planner: no admissible pair left (every pair of F_t is measured or "
                   "d_max / max_rotation exclude all); relax the limits or allow repeats")
            raise ValueError(msg)
        w = self.weights()
        if w is None:
            k = int(self.rng.choice(np.flatnonzero(ok)))
            score = math.nan
        else:
            s = c.scores(w)
            s = np.where(ok, s, -np.inf)
            k = int(np.argmax(s))  # first maximum: the lowest candidate index
            score = float(s[k])
        i, j = int(c.i[k]), int(c.j[k])
        p1, p2 = i, j
        if not fwd[k]:
            p1, p2 = j, i
        elif rev[k] and self.current is not None:
            pos = self.route.positions
            t_fwd = np.hypot(*(pos[[i, j]] - self.current).T).sum()
            t_rev = np.hypot(*(pos[[j, i]] - self.current).T).sum()
            if t_rev < t_fwd:
                p1, p2 = j, i
        return Choice(candidate=k, p1=p1, p2=p2, score=score)

    def plan(self, k: int) -> list[Choice]:
        """The next k pairs, greedily: choose one, add it with its predicted measurement.

        Each chosen ray is counted in c and, for the variance rule, added to the
        posterior with its predicted mean φᵀα̂ as the measurement, which leaves α̂
        unchanged and updates diag(Σ̂) exactly as the real measurement would (the
        posterior covariance does not depend on ỹ).  The planner's state is restored
        afterwards.
        """
        k = int(check_scalar("k", k, low=1, integer=True))
        saved = (self.colsum.copy(), self.measured.copy(), self.current, self.headings)
        post = self.posterior
        if post is not None:
            saved_post = (post.m, post._mean.copy(), post._var.copy())
        out = []
        try:
            for _ in range(k):
                ch = self.next_pair()
                row = self.candidates.A[[ch.candidate]]
                if post is not None:
                    mean, var = post.predict(row)
                    ch = dataclasses.replace(ch, predicted_mean=mean, predicted_var=var)
                    post.add(row, mean)
                self.record(row, candidate=ch.candidate)
                pos = self.route.positions
                self.move(pos[ch.p1], pos[ch.p2])
                out.append(ch)
        finally:
            self.colsum, self.measured, self.current, self.headings = saved
            if post is not None:
                post.m, post._mean, post._var = saved_post
        return out


# --------------------------------------------------------------------------- online loop


def nmse(estimate: Any, truth: Any) -> float:
    """‖x̂ − x‖² / ‖x‖² (NaN-free: ValueError when ‖x‖ = 0)."""
    e = np.asarray(estimate, dtype=float)
    t = np.asarray(truth, dtype=float)
    if e.shape != t.shape:
        fail("estimate", f"an array of shape {t.shape}", e)
    den = float(np.sum(t * t))
    if den == 0.0:
        fail("truth", "a map with at least one non-zero cell (NMSE divides by ‖x‖²)", t)
    return float(np.sum((e - t) ** 2) / den)


@dataclass(frozen=True)
class AdaptiveResult:
    """Result of :func:`adaptive_collection`.

    Attributes
    ----------
    history : pandas.DataFrame
        One row per step (step 0 = after the initial random measurements): ``step,
        n_measurements, rate`` (total, percent of the cells), ``additional_rate``,
        ``pair`` (route indices of robots 1 and 2), ``tx_x, tx_y, rx_x, rx_y, score``
        (NaN for the random rule and step 0), ``y``, ``nmse`` (α̂ vs the truth; NaN
        without a truth, and for TV on steps where the estimate was not re-solved),
        ``refreshed`` (hyper-parameters re-estimated / TV re-solved at this step),
        ``status, n_iter, solve_time`` (of that solve and posterior rebuild, else "", 0,
        0), ``time`` (seconds of the whole step: choice, measurement, update).
    estimate : ndarray (ny, nx)
        Final α̂.
    variance : ndarray (ny, nx) or None
        Final diag(Σ̂) (BCS).
    tx, rx : ndarray (m, 2)
        Every measurement's positions (initial ones first).
    y : ndarray (m,)
        The centred measurements ỹ.
    pairs : ndarray of int (m, 2)
        Route indices of each measurement's (robot 1, robot 2) positions.
    n_initial : int
        Number of initial random measurements.
    solution : Solution or None
        The last solver result (BCS EM refresh or TV solve).
    hyper : dict
        Final BCS hyper-parameters (``sigma0``, ``sigma``) or TV options.
    """

    history: pd.DataFrame
    estimate: np.ndarray
    variance: np.ndarray | None
    tx: np.ndarray
    rx: np.ndarray
    y: np.ndarray
    pairs: np.ndarray
    n_initial: int
    solution: Any
    hyper: dict[str, Any]


def _solve_bcs(A: sp.csr_array, y: np.ndarray, grid: Grid, *, zeta: float, sigma0: float,
               sigma_cell: float, zero: Any, options: dict[str, Any]) -> Any:
    from seethrough.solvers import bcs

    kw = {"update": "em", "tol": EM_TOL, "max_iter": TAU_MAX}
    kw.update(options)
    return bcs(A, y, grid, zeta=zeta, sigma0=sigma0, sigma_cell=sigma_cell, zero=zero, **kw)


def _solve_tv(A: sp.csr_array, y: np.ndarray, grid: Grid, *, zero: Any, x0: Any,
              options: dict[str, Any]) -> Any:
    from seethrough.solvers import tv

    if x0 is None:
        from seethrough.pipeline import least_squares_start

        x0 = least_squares_start(A, y, grid, zero=zero)  # Algorithm 2's start
    if options.get("nonneg", False):
        x0 = np.maximum(x0, 0.0)
    return tv(A, y, grid, zero=zero, x0=x0, **options)


def adaptive_collection(
    source: Any,
    grid: Any,
    route: Route,
    *,
    rule: str = "variance",
    method: str = "bcs",
    initial_rate: float = INITIAL_RATE,
    n_steps: int | None = None,
    final_rate: float | None = None,
    zero: Any = None,
    zeta: float = ZETA,
    sigma0: float = 0.0,
    sigma_cell: float = SIGMA_CELL_INIT,
    refresh_every: int = 1,
    refresh_at: Any = None,
    truth: Any = None,
    d_max: Any = math.inf,
    max_rotation: Any = math.inf,
    exclude_measured: bool = True,
    candidates: CandidateSet | None = None,
    bcs_options: dict[str, Any] | None = None,
    tv_options: dict[str, Any] | None = None,
    jitter: float = DEFAULT_JITTER,
    seed: Any = None,
    callback: Callable[[dict[str, Any]], Any] | None = None,
) -> AdaptiveResult:
    """Collect wireless measurements adaptively (Sec. VII, Eq. 19-21, Fig. 8-10).

    1. ``round(initial_rate/100 · n)`` random pairs of the route
       (:func:`seethrough.sampling.random_pair_indices`) are measured and the map
       reconstructed: BCS (Algorithm 1's EM, :func:`seethrough.solvers.bcs`) or TV
       (:func:`seethrough.solvers.tv` from Algorithm 2's least-squares start).
    2. Each step the rule picks the next pair of F_t (Eq. 19-21), the robots move there,
       the measurement ỹ is simulated (ỹ = φᵀα + ω, ω ~ N(0, σ₀²), noiseless by
       default) or asked from ``measure(p1, p2)``, and the reconstruction is updated:

       * BCS: the posterior mean and variance by a rank-one update at fixed
         hyper-parameters (:class:`GaussianPosterior`, O(n·m)); every
         ``refresh_every`` steps (and at the last step) the hyper-parameters σ₀, σₖ are
         re-estimated by EM from scratch (Algorithm 1 with σ_init,comm = ``sigma0``,
         σ_init,cell = ``sigma_cell``) and the posterior rebuilt at them;
       * TV: every ``refresh_every`` steps (and at the last step) a TV solve warm
         started from the previous estimate (x0 = α̂_{t−1}).  The ad-hoc rule does not
         read the TV estimate, so ``refresh_every`` > 1 only thins the history's NMSE.

    Parameters
    ----------
    source : array (ny, nx) or callable
        The true decay map α (measurements are simulated), or ``measure(p1, p2) ->
        y_tilde``: called with the two positions (arrays (2,), metres) of robots 1 and
        2, it returns the centred measurement ỹ (a real robot driver).
    grid : Grid or (ny, nx)
    route : Route
        The admissible positions P.
    rule : {"variance", "adhoc", "random"}
        Eq. 21 (BCS only), Eq. 20, or a uniform draw among the admissible pairs.
    method : {"bcs", "tv"}
    initial_rate : float, default 3
        Initial random measurements, percent of the cells (Sec. VII: 3 %).
    n_steps, final_rate : int / float
        Number of adaptive steps, or the total rate (percent) to stop at; exactly one.
    zero : bool (ny, nx), optional
        The laser partition's free cells I_f: fixed to 0 in the reconstruction, no
        weight in Eq. 20/21 (only I_{o,u} counts).  None: wireless-only.
    zeta : float, default 0.2
        ζ of the BCS prior, metres.
    sigma0 : float, default 0
        Noise standard deviation of the simulated measurements and σ_init,comm.
    sigma_cell : float, default 1
        σ_init,cell.
    refresh_every : int, default 1
        Steps between EM refreshes (BCS) or TV solves.
    refresh_at : sequence of int, optional
        Explicit steps at which to refresh (instead of every ``refresh_every``); the
        last step always refreshes.
    truth : array (ny, nx), optional
        α for the NMSE when ``source`` is a callable.
    d_max, max_rotation : float or (2,)
        Limits of Eq. 19 (:func:`admissible_pairs`); unlimited by default.
    exclude_measured : bool, default True
        Never measure the same pair twice.
    candidates : CandidateSet, optional
        Prebuilt candidates of ``route`` on ``grid`` (reuse across runs).
    bcs_options, tv_options : dict, optional
        Extra keyword arguments of :func:`seethrough.solvers.bcs` (default update "em",
        tol 1e-3, max_iter 150) / :func:`seethrough.solvers.tv` (default equality
        constraint, as in Eq. 17 for noiseless data).
    jitter : float
        Noise floor of :class:`GaussianPosterior`.
    seed : int or Generator, optional
        Initial pairs, the random rule and the simulated noise; the same seed gives
        the same run.
    callback : callable, optional
        Called after every step (step 0 included) with a dict: that step's history row
        plus ``"estimate"`` (the current α̂, (ny, nx)) and ``"variance"`` (diag Σ̂ or
        None).

    Returns
    -------
    AdaptiveResult
    """
    grid = as_grid(grid)
    if not isinstance(route, Route):
        fail("route", "a seethrough.sampling.Route", route)
    rule = check_choice("rule", rule, RULES)
    method = check_choice("method", method, METHODS)
    if rule == "variance" and method != "bcs":
        fail("rule", "'adhoc' or 'random' with method='tv' (Eq. 21 needs the BCS variance)",
             rule)
    measure = source if callable(source) else None
    alpha_true = None
    if measure is None:
        alpha_true = check_array("source", source, shape=grid.shape)
    if truth is not None:
        alpha_true = check_array("truth", truth, shape=grid.shape)
    zero = check_mask("zero", zero, grid.shape)
    initial_rate = check_scalar("initial_rate", initial_rate, low=0.0)
    m0 = n_measurements(grid, initial_rate)
    if (n_steps is None) == (final_rate is None):
        fail("n_steps, final_rate", "exactly one of n_steps and final_rate",
             {"n_steps": n_steps, "final_rate": final_rate})
    if n_steps is not None:
        steps = int(check_scalar("n_steps", n_steps, low=0, integer=True))
    else:
        total = n_measurements(grid, check_scalar("final_rate", final_rate, low=initial_rate))
        steps = total - m0
    refresh_every = int(check_scalar("refresh_every", refresh_every, low=1, integer=True))
    if refresh_at is not None:
        at = check_array("refresh_at", refresh_at, ndim=1)
        if at.size and (np.any(at != np.round(at)) or at.min() < 0):
            fail("refresh_at", "whole step numbers >= 0", refresh_at)
        refresh_steps = {int(v) for v in at}
    zeta = check_scalar("zeta", zeta, low=0.0)
    sigma0 = check_scalar("sigma0", sigma0, low=0.0)
    sigma_cell = check_scalar("sigma_cell", sigma_cell, low=0.0, low_inclusive=False)
    rng = check_rng(seed)
    if candidates is None:
        candidates = CandidateSet.build(grid, route)
    elif candidates.route is not route or candidates.grid.shape != grid.shape:
        fail("candidates", "a CandidateSet built for this grid and route", candidates)
    bcs_opts = dict(bcs_options or {})
    tv_opts = {"constraint": "equality"}
    tv_opts.update(tv_options or {})
    pos = route.positions

    def take(p1: int, p2: int) -> tuple[sp.csr_array, float, int]:
        cand = int(candidates.lookup[p1, p2])
        row = (candidates.A[[cand]] if cand >= 0
               else ray_matrix(grid, pos[[p1]], pos[[p2]]))
        if measure is not None:
            y = check_scalar("measure(p1, p2)", measure(pos[p1].copy(), pos[p2].copy()))
        else:
            y = float((row @ alpha_true.ravel())[0])
            if sigma0 > 0:
                y += sigma0 * float(rng.standard_normal())
        return row, y, cand

    # 1. Initial random measurements.
    i0, j0 = random_pair_indices(route, m0, seed=rng)
    rows: list[sp.csr_array] = []
    ys: list[float] = []
    pairs: list[tuple[int, int]] = []
    planner = Planner(candidates, rule=rule, zero=zero, d_max=d_max,
                      max_rotation=max_rotation, exclude_measured=exclude_measured,
                      seed=rng)
    for a, b in zip(i0.tolist(), j0.tolist(), strict=True):
        row, y, cand = take(a, b)
        rows.append(row)
        ys.append(y)
        pairs.append((a, b))
        planner.record(row, candidate=cand)
    if pairs:
        planner.move(pos[pairs[-1][0]], pos[pairs[-1][1]])

    state: dict[str, Any] = {"solution": None, "estimate": np.zeros(grid.shape),
                             "posterior": None, "sigma0": sigma0, "sigma": None}

    def refresh() -> tuple[str, int, float]:
        t_solve = time.perf_counter()
        A = sp.vstack(rows, format="csr") if rows else sp.csr_array((0, grid.n))
        y = np.asarray(ys, dtype=float)
        if method == "bcs":
            if A.shape[0]:
                sol = _solve_bcs(A, y, grid, zeta=zeta, sigma0=sigma0, sigma_cell=sigma_cell,
                                 zero=zero, options=bcs_opts)
                s0, sig = float(sol.sigma0), np.asarray(sol.sigma, dtype=float)
            else:
                sol, s0, sig = None, sigma0, np.full(grid.shape, sigma_cell)
            post = GaussianPosterior(grid, zeta=zeta, sigma0=s0, sigma=sig, zero=zero, A=A,
                                     y=y, jitter=jitter, capacity=A.shape[0] + steps + 1)
            state.update(solution=sol, posterior=post, estimate=post.mean, sigma0=s0,
                         sigma=sig)
            planner.posterior = post
        else:
            if A.shape[0] == 0:
                return "", 0, 0.0
            x0 = None if state["solution"] is None else state["estimate"]  # warm start
            sol = _solve_tv(A, y, grid, zero=zero, x0=x0, options=tv_opts)
            state.update(solution=sol, estimate=np.asarray(sol.x, dtype=float))
        sol = state["solution"]
        seconds = time.perf_counter() - t_solve
        return (sol.status, int(sol.n_iter), seconds) if sol is not None else ("", 0, seconds)

    history: list[dict[str, Any]] = []

    def row_of(step: int, choice: Choice | None, y: float, refreshed: bool,
               solved: tuple[str, int, float], seconds: float) -> dict[str, Any]:
        m = len(ys)
        current = method == "bcs" or refreshed
        err = (nmse(state["estimate"], alpha_true) if alpha_true is not None and current
               else math.nan)
        p1, p2 = (choice.p1, choice.p2) if choice is not None else (-1, -1)
        out = {
            "step": step, "n_measurements": m, "rate": 100.0 * m / grid.n,
            "additional_rate": 100.0 * (m - m0) / grid.n, "pair": (p1, p2),
            "tx_x": pos[p1, 0] if p1 >= 0 else math.nan,
            "tx_y": pos[p1, 1] if p1 >= 0 else math.nan,
            "rx_x": pos[p2, 0] if p2 >= 0 else math.nan,
            "rx_y": pos[p2, 1] if p2 >= 0 else math.nan,
            "score": choice.score if choice is not None else math.nan, "y": y,
            "nmse": err, "refreshed": refreshed, "status": solved[0], "n_iter": solved[1],
            "solve_time": solved[2], "time": seconds,
        }
        return out

    def info() -> dict[str, Any]:
        out = dict(history[-1])
        post = state["posterior"]
        out["estimate"] = np.array(state["estimate"], dtype=float, copy=True)
        out["variance"] = post.variance if (method == "bcs" and post is not None) else None
        return out

    t = time.perf_counter()
    solved = refresh()
    history.append(row_of(0, None, math.nan, True, solved, time.perf_counter() - t))
    if callback is not None:
        callback(info())

    # 2. Adaptive steps.
    for step in range(1, steps + 1):
        t = time.perf_counter()
        choice = planner.next_pair()
        row, y, cand = take(choice.p1, choice.p2)
        rows.append(row)
        ys.append(y)
        pairs.append((choice.p1, choice.p2))
        planner.record(row, candidate=cand)
        planner.move(pos[choice.p1], pos[choice.p2])
        if refresh_at is not None:
            due = step in refresh_steps or step == steps
        else:
            due = step % refresh_every == 0 or step == steps
        solved: tuple[str, int, float] = ("", 0, 0.0)
        if due:
            solved = refresh()
        elif method == "bcs":
            state["posterior"].add(row, y)
            state["estimate"] = state["posterior"].mean
        history.append(row_of(step, choice, y, due, solved, time.perf_counter() - t))
        if callback is not None:
            callback(info())

    post = state["posterior"]
    ij = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    hyper: dict[str, Any]
    if method == "bcs":
        hyper = {"sigma0": state["sigma0"], "sigma": state["sigma"], "zeta": zeta}
    else:
        hyper = dict(tv_opts)
    return AdaptiveResult(
        history=pd.DataFrame(history),
        estimate=np.asarray(state["estimate"], dtype=float),
        variance=post.variance if post is not None else None,
        tx=pos[ij[:, 0]].copy(), rx=pos[ij[:, 1]].copy(),
        y=np.asarray(ys, dtype=float), pairs=ij, n_initial=m0,
        solution=state["solution"], hyper=hyper,
    )


def _route_index(route: Route, points: np.ndarray, tol: float) -> np.ndarray:
    """Index of the route position at each point (within ``tol``), −1 where none."""
    if points.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    d = np.hypot(points[:, None, 0] - route.positions[None, :, 0],
                 points[:, None, 1] - route.positions[None, :, 1])
    k = np.argmin(d, axis=1)
    return np.where(d[np.arange(points.shape[0]), k] <= tol, k, -1)


def plan_next(
    grid: Any,
    route: Route,
    *,
    tx: Any,
    rx: Any,
    y: Any,
    k: int = 1,
    rule: str = "variance",
    zero: Any = None,
    zeta: float = ZETA,
    sigma0: float = 0.0,
    sigma_cell: float = SIGMA_CELL_INIT,
    current: Any = None,
    headings: Any = None,
    d_max: Any = math.inf,
    max_rotation: Any = math.inf,
    exclude_measured: bool = True,
    candidates: CandidateSet | None = None,
    bcs_options: dict[str, Any] | None = None,
    seed: Any = None,
) -> pd.DataFrame:
    """The next ``k`` TX/RX pairs given the measurements so far (``seethrough plan``).

    The measured rays Φ_t are traced from ``tx, rx``; for the variance rule BCS
    (:func:`seethrough.solvers.bcs`, EM from σ_init,comm = ``sigma0``, σ_init,cell =
    ``sigma_cell``) estimates the hyper-parameters and the posterior is built at them.
    The pairs are then chosen greedily (:meth:`Planner.plan`): each one is added with
    its predicted measurement before the next is chosen.

    Parameters
    ----------
    grid : Grid or (ny, nx)
    route : Route
        The admissible positions P.
    tx, rx : array (m, 2)
        Positions of the measurements so far (m may be 0).  Those on route positions
        (within 1e-6 of the cell size) are excluded from the choice.
    y : array (m,)
        Their centred values ỹ.
    k : int
        Number of pairs.
    rule : {"variance", "adhoc", "random"}
    zero : bool (ny, nx), optional
        Laser-free cells I_f.
    zeta, sigma0, sigma_cell : float
        BCS prior and EM starting values.
    current : array (2, 2), optional
        Robots' positions; default the last measurement's (tx, rx).
    headings : array (2,), optional
        Antenna headings, radians; default facing each other on the last measurement.
    d_max, max_rotation, exclude_measured
        See :func:`admissible_pairs` and :class:`Planner`.
    candidates : CandidateSet, optional
    bcs_options : dict, optional
        Extra arguments of :func:`seethrough.solvers.bcs`.
    seed : int or Generator, optional
        For the random rule.

    Returns
    -------
    pandas.DataFrame
        One row per pair in order: ``rank, p1, p2, tx_x, tx_y, rx_x, rx_y, score,
        predicted_mean, predicted_std`` (the last two NaN without a posterior).
    """
    grid = as_grid(grid)
    if not isinstance(route, Route):
        fail("route", "a seethrough.sampling.Route", route)
    rule = check_choice("rule", rule, RULES)
    tx = check_array("tx", tx, shape=(None, 2))
    rx = check_array("rx", rx, shape=(tx.shape[0], 2))
    y = check_vector("y", y, tx.shape[0])
    zero = check_mask("zero", zero, grid.shape)
    if candidates is None:
        candidates = CandidateSet.build(grid, route)
    A = ray_matrix(grid, tx, rx) if tx.shape[0] else sp.csr_array((0, grid.n))
    planner = Planner(candidates, rule=rule, zero=zero, d_max=d_max,
                      max_rotation=max_rotation, exclude_measured=exclude_measured, seed=seed)
    tol = 1e-6 * grid.resolution
    a, b = _route_index(route, tx, tol), _route_index(route, rx, tol)
    for r in range(A.shape[0]):
        cand = int(candidates.lookup[a[r], b[r]]) if a[r] >= 0 and b[r] >= 0 else -1
        planner.record(A[[r]], candidate=cand)
    if current is not None:
        cur = check_points("current", current, 2)
        planner.move(cur[0], cur[1])
    elif tx.shape[0]:
        planner.move(tx[-1], rx[-1])
    if headings is not None:
        planner.headings = check_array("headings", headings, shape=(2,))
    if rule == "variance":
        if A.shape[0]:
            sol = _solve_bcs(A, y, grid, zeta=zeta, sigma0=sigma0, sigma_cell=sigma_cell,
                             zero=zero, options=dict(bcs_options or {}))
            s0, sig = float(sol.sigma0), np.asarray(sol.sigma, dtype=float)
        else:
            s0, sig = sigma0, np.full(grid.shape, sigma_cell)
        planner.posterior = GaussianPosterior(grid, zeta=zeta, sigma0=s0, sigma=sig,
                                              zero=zero, A=A, y=y, capacity=A.shape[0] + k)
    choices = planner.plan(k)
    pos = route.positions
    return pd.DataFrame([{
        "rank": r + 1, "p1": ch.p1, "p2": ch.p2,
        "tx_x": float(pos[ch.p1, 0]), "tx_y": float(pos[ch.p1, 1]),
        "rx_x": float(pos[ch.p2, 0]), "rx_y": float(pos[ch.p2, 1]),
        "score": ch.score, "predicted_mean": ch.predicted_mean,
        "predicted_std": math.sqrt(ch.predicted_var) if np.isfinite(ch.predicted_var)
        else math.nan,
    } for r, ch in enumerate(choices)])
