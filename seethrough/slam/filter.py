"""Rao-Blackwellised particle-filter grid SLAM (Sec. III of the paper, Eqs. 5-7).

Mapping with unknown poses: the map posterior p(x | z_{1:t}, u_{1:t-1}) is
the integral of Eq. 5 over trajectories, approximated by L particles, each a
trajectory q^[ℓ]_{1:t} with its own map built by mapping with known poses.
Per scan, the four steps of Sec. III are:

1. *Proposal* (gmapping's improved proposal, Grisetti, Stachniss and Burgard,
   IEEE T-RO 2007).  From the odometry prediction q̄ = q^[ℓ]_{t-1} ⊕ u_{t-1},
   scan matching finds the pose q̂ that maximises the particle's scan
   likelihood times the motion prior, p(z_t | q, m^[ℓ])^{1/gain} p(q | q_{t-1},
   u_{t-1}): a correlative search over the motion model's ±3 σ window and
   hill climbing on a distance field (wide basin), then hill climbing on the
   surface model (unbiased; see :mod:`seethrough.slam.likelihood`).  The
   prior keeps q̂ at the odometry along directions the scan leaves free (a
   wall seen at a grazing angle).  The target
   p(z_t | q, m) p(q | q_{t-1}, u_{t-1}) is evaluated at K poses q_j on a
   small grid around q̂; its normalised values τ_j give the Gaussian
   N(μ, Σ), μ = Σ τ_j q_j, Σ = Σ τ_j (q_j − μ)(q_j − μ)ᵀ, from which
   q^[ℓ]_t is drawn.  When the match is not trusted — fewer than
   ``min_match`` of the beams near an obstacle (unexplored space), or q̂
   farther than ``max_mahalanobis`` from the motion model's mean (an alias,
   e.g. a new wall rotated onto a mapped one) — the proposal is the motion
   model itself (FastSLAM 1.0; gmapping likewise falls back to odometry).
2. *Weights* (Eq. 7).  With the proposal π ∝ p(z | q, m) p(q | q_{t-1}, u),
   the ratio of Eq. 7 is the normaliser
   η = ∫ p(z_t | q, m) p(q | q_{t-1}, u) dq ≈ ΔV Σ_j p(z_t | q_j, m) p(q_j | …),
   ΔV the volume of a kernel cell; with the motion-model proposal it is
   p(z_t | q^[ℓ]_t, m).  Both estimate the same η, so they mix in one step.
   Weights are kept as logarithms and normalised with log-sum-exp.
3. *Resampling* when L_eff = 1 / Σ w² < ``resample_threshold`` · L
   (systematic resampling; the copies get weight 1/L), except after the last
   scan, whose weights are reported.
4. *Maps*: each particle integrates z_t at q^[ℓ]_t into its map with the
   laser's inverse sensor model (Eq. 4).  Resampling happens before this
   update, so copies of one particle share one map and the update is done
   once for them (maps are shared copy-on-write, :class:`MapPool`).  The
   reported map posterior is Σ_ℓ w^[ℓ] p(x | z_{1:t}, q^[ℓ]_{1:t}) as log-odds.

Beams are not independent, so the scan log likelihood is divided by
``gain`` (gmapping's ``lgain``) wherever it enters (proposal and weights).
The motion prior p(q | q_{t-1}, u) is the Gaussian with the exact moments of
the odometry motion model (:func:`seethrough.odometry.motion_moments`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.special import logsumexp

from seethrough._validation import check_array, check_rng, check_scalar, fail
from seethrough.grid import Grid
from seethrough.odometry import (
    OdometryNoise,
    compose,
    motion_increments,
    motion_moments,
    wrap_angle,
)
from seethrough.odometry import sample_motion as _sample_motion
from seethrough.slam.likelihood import DistanceField, SurfaceModel, beam_points, hill_climb
from seethrough.slam.maps import MapPool
from seethrough.slam.weights import (
    effective_sample_size,
    mix_log_odds,
    normalize_log_weights,
    systematic_resample,
)

__all__ = ["SlamConfig", "SlamResult", "run_slam"]


@dataclass(frozen=True, kw_only=True)
class SlamConfig:
    """Settings of :func:`run_slam` (defaults follow gmapping where it has one).

    Parameters
    ----------
    motion : OdometryNoise
        Odometry noise a1..a4 assumed by the particles' motion model.
    motion_floor : tuple of 3 float, default (1e-4, 1e-4, 1e-4)
        Variances added to the motion prior's (m², m², rad²), so that a robot
        standing still (zero motion variance) still lets scan matching move it.
    sensor_model : seethrough.laser.InverseSensorModel, optional
        Inverse sensor model of the particles' maps; default the laser's.
    sigma_hit : float, optional
        σ_hit of the likelihood field, metres; default half a cell (the coarse
        matching stage uses at least one cell).
    z_hit, z_rand : float, default 0.95, 0.05
        Mixture weights of the likelihood field.
    occupied_log_odds : float, default 0.0
        Cells with ψ above it are obstacles of the likelihood field.
    max_beams : int, default 180
        Beams used for matching and weights, evenly thinned (gmapping: lskip).
    gain : float, default 3.0
        The scan log likelihood is divided by it (gmapping: lgain).
    step_xy, step_theta : float, optional / default 0.05
        Initial hill-climbing steps, metres (default one cell) and radians.
    halvings : int, default 5
        Hill climbing stops after halving its steps this many times.
    max_iterations : int, default 100
        Cap on hill-climbing moves.
    kernel_xy, kernel_theta : float, optional
        Half-widths of the grid of poses around the match that shapes the
        Gaussian proposal; default half a cell and ``kernel_xy / 2`` radians
        (the angle that moves a point 2 m away as far as ``kernel_xy``).
    kernel_points : int, default 3
        Grid points per axis (K = kernel_points³ poses).
    proposal_floor : tuple of 3 float, optional
        Standard deviations added in quadrature to the proposal's (m, m, rad);
        default (0.05, 0.05, 0.025) × ``kernel`` half-widths.
    min_match : float, default 0.3
        Fraction of beams that must end within 2 σ_hit of an obstacle of the
        particle's map for the scan match to be trusted.
    max_mahalanobis : float, default 3.0
        The match is trusted only within this Mahalanobis distance of the
        motion model's mean (gmapping falls back to odometry when matching
        fails).  A match far outside the odometry's uncertainty is an alias:
        after a turn a ±60° laser sees a wall the map does not hold yet, and
        rotating it onto the wall already mapped fits ``min_match`` of the beams.
    resample_threshold : float, default 0.5
        Resample when L_eff < resample_threshold · L (L_th of Sec. III).
    window : int, default 1
        The surface model searches obstacle cells within ±window cells of an
        end point (gmapping: kernelSize).
    coarse : bool, default True
        Run the coarse stage (correlative window search and hill climbing on
        the distance field) before the surface model's climb.
    search_sigmas : float, default 3.0
        Half-width of the correlative search window, in standard deviations of
        the motion model for the step (0 disables the search).
    max_candidates : int, default 1500
        Cap on the window's poses; its steps (one cell, and the angle moving a
        point 4 m away by one cell) are coarsened to respect it.
    n_starts : int, default 4
        Hill climbs started from the window's best peaks over θ.
    """

    motion: OdometryNoise = field(default_factory=OdometryNoise)
    motion_floor: tuple[float, float, float] = (1e-4, 1e-4, 1e-4)
    sensor_model: Any = None
    sigma_hit: float | None = None
    z_hit: float = 0.95
    z_rand: float = 0.05
    occupied_log_odds: float = 0.0
    max_beams: int = 180
    gain: float = 3.0
    step_xy: float | None = None
    step_theta: float = 0.05
    halvings: int = 5
    max_iterations: int = 100
    kernel_xy: float | None = None
    kernel_theta: float | None = None
    kernel_points: int = 3
    proposal_floor: tuple[float, float, float] | None = None
    min_match: float = 0.3
    max_mahalanobis: float = 3.0
    resample_threshold: float = 0.5
    window: int = 1
    coarse: bool = True
    search_sigmas: float = 3.0
    max_candidates: int = 1500
    n_starts: int = 4

    def __post_init__(self) -> None:
        if not isinstance(self.motion, OdometryNoise):
            fail("config.motion", "a seethrough.odometry.OdometryNoise", self.motion)
        check_array("config.motion_floor", self.motion_floor, shape=(3,))
        if min(self.motion_floor) <= 0:
            fail("config.motion_floor", "three positive variances", self.motion_floor)
        for name in ("sigma_hit", "step_xy", "kernel_xy", "kernel_theta"):
            value = getattr(self, name)
            if value is not None:
                check_scalar(f"config.{name}", value, low=0.0, low_inclusive=False)
        check_scalar("config.z_hit", self.z_hit, low=0.0, high=1.0)
        check_scalar("config.z_rand", self.z_rand, low=0.0, high=1.0, low_inclusive=False)
        check_scalar("config.occupied_log_odds", self.occupied_log_odds)
        check_scalar("config.max_beams", self.max_beams, low=1, integer=True)
        check_scalar("config.gain", self.gain, low=0.0, low_inclusive=False)
        check_scalar("config.step_theta", self.step_theta, low=0.0, low_inclusive=False)
        check_scalar("config.halvings", self.halvings, low=0, integer=True)
        check_scalar("config.max_iterations", self.max_iterations, low=0, integer=True)
        check_scalar("config.kernel_points", self.kernel_points, low=2, integer=True)
        if self.proposal_floor is not None:
            floor = check_array("config.proposal_floor", self.proposal_floor, shape=(3,))
            if floor.min() <= 0:
                fail("config.proposal_floor", "three positive standard deviations", floor)
        check_scalar("config.min_match", self.min_match, low=0.0, high=1.0)
        check_scalar("config.max_mahalanobis", self.max_mahalanobis, low=0.0,
                     low_inclusive=False)
        check_scalar("config.resample_threshold", self.resample_threshold, low=0.0, high=1.0)
        check_scalar("config.window", self.window, low=0, integer=True)
        check_scalar("config.search_sigmas", self.search_sigmas, low=0.0)
        check_scalar("config.max_candidates", self.max_candidates, low=1, integer=True)
        check_scalar("config.n_starts", self.n_starts, low=1, integer=True)
        if not isinstance(self.coarse, bool):
            fail("config.coarse", "True or False", self.coarse)


@dataclass(frozen=True, kw_only=True)
class SlamResult:
    """Result of :func:`run_slam`.

    Attributes
    ----------
    psi : ndarray, shape (ny, nx)
        Map posterior as log-odds ψ (step 4: weighted mixture of the particle maps).
    poses : ndarray, shape (T, 3)
        Estimated trajectory: that of the particle with the largest final weight.
    trajectories : ndarray, shape (L, T, 3)
        Every final particle's trajectory.
    weights : ndarray, shape (L,)
        Final normalised weights.
    n_eff : ndarray, shape (T,)
        L_eff after each step's weight update (L at step 0).
    resampled : ndarray of int
        Steps at which the particles were resampled.
    matched : ndarray, shape (T,)
        Fraction of the particles whose scan match was trusted at each step
        (0 at step 0).
    info : dict
        ``seconds`` (total), ``seconds_per_scan`` (median over steps 1..T−1),
        ``max_maps`` (largest number of distinct maps held), ``map_bytes``
        (bytes of the map pool), ``map_copies`` (copy-on-write copies made),
        ``n_particles``.
    """

    psi: np.ndarray
    poses: np.ndarray
    trajectories: np.ndarray
    weights: np.ndarray
    n_eff: np.ndarray
    resampled: np.ndarray
    matched: np.ndarray
    info: dict[str, Any]


def _check_inputs(
    scans: Sequence[Any], odometry: Any, grid: Any, n_particles: Any, config: Any, start: Any
) -> tuple[list[Any], np.ndarray, Grid, int, SlamConfig, np.ndarray]:
    from seethrough.laser import LaserScan

    if not isinstance(grid, Grid):
        fail("grid", "a seethrough.Grid (the map's resolution and origin matter)", grid)
    scans = list(scans)
    if not scans:
        fail("scans", "at least one LaserScan", scans)
    for i, s in enumerate(scans):
        if not isinstance(s, LaserScan):
            fail(f"scans[{i}]", "a seethrough.laser.LaserScan", s)
    odo = check_array("odometry", odometry, shape=(len(scans), 3))
    n = check_scalar("n_particles", n_particles, low=1, integer=True)
    cfg = SlamConfig() if config is None else config
    if not isinstance(cfg, SlamConfig):
        fail("config", "a seethrough.slam.SlamConfig or None", cfg)
    q0 = odo[0] if start is None else check_array("start", start, shape=(3,))
    return scans, odo, grid, int(n), cfg, q0.astype(float)


def _kernel(cfg: SlamConfig, res: float) -> tuple[np.ndarray, float, np.ndarray]:
    kxy = 0.5 * res if cfg.kernel_xy is None else cfg.kernel_xy
    kth = 0.5 * kxy if cfg.kernel_theta is None else cfg.kernel_theta
    k = cfg.kernel_points
    ax = np.linspace(-1.0, 1.0, k)
    ox, oy, ot = np.meshgrid(ax * kxy, ax * kxy, ax * kth, indexing="ij")
    offsets = np.column_stack([ox.ravel(), oy.ravel(), ot.ravel()])
    cell_volume = (2 * kxy / (k - 1)) ** 2 * (2 * kth / (k - 1))
    if cfg.proposal_floor is None:
        floor = np.array([0.05 * kxy, 0.05 * kxy, 0.025 * kth])
    else:
        floor = np.asarray(cfg.proposal_floor, dtype=float)
    return offsets, float(np.log(cell_volume)), floor**2


def _search_window(cfg: SlamConfig, u: np.ndarray, res: float) -> tuple[np.ndarray, int, float]:
    """The correlative search window: ±``search_sigmas`` σ of the motion model.

    Steps are one cell and the angle that moves a point 4 m away by one cell;
    the grid is coarsened until it has at most ``max_candidates`` points.

    Returns
    -------
    offsets : ndarray, shape (C, 3)
        Offsets ordered x, then y, then θ fastest (C = n_xy² · n_θ).
    n_theta : int
        Angles in the window.
    step_xy : float
        The window's step along x and y, metres.
    """
    var = cfg.motion.variances(u)
    sd_xy = np.sqrt(var[1] + u[1] ** 2 * var[0])
    sd_th = np.sqrt(var[0] + var[2])
    half_xy = cfg.search_sigmas * sd_xy
    half_th = min(cfg.search_sigmas * sd_th, np.pi)
    step_xy, step_th = res, res / 4.0
    while True:
        n_xy = int(np.floor(half_xy / step_xy))
        n_th = int(np.floor(half_th / step_th))
        if (2 * n_xy + 1) ** 2 * (2 * n_th + 1) <= cfg.max_candidates:
            break
        step_xy, step_th = 1.5 * step_xy, 1.5 * step_th
    axy = np.arange(-n_xy, n_xy + 1) * step_xy
    ath = np.arange(-n_th, n_th + 1) * step_th
    ox, oy, ot = np.meshgrid(axy, axy, ath, indexing="ij")
    return np.column_stack([ox.ravel(), oy.ravel(), ot.ravel()]), 2 * n_th + 1, step_xy


def _window_starts(
    field: DistanceField,
    which: np.ndarray,
    guess: np.ndarray,
    window: tuple[np.ndarray, int, float],
    beams: tuple[np.ndarray, np.ndarray],
    log_prior: Any,
    n_starts: int,
) -> np.ndarray:
    """Starting poses (N, K, 3) for hill climbing: the best K peaks of the window's θ profile.

    Each angle of the window keeps its best position; the local maxima of
    that profile over θ, ranked by score + motion log prior, give up to K
    starts (fewer peaks: the best is repeated).  Several starts keep a
    rotated alias of a symmetric room (a 90° turn in a corner) from winning
    only because the grid sampled it better.
    """
    offsets, n_th, _ = window
    n = guess.shape[0]
    cand = guess[:, None, :] + offsets[None, :, :]
    sc = field.score(which, cand, *beams)[0] + log_prior(cand)
    sc = sc.reshape(n, -1, n_th)
    best_xy = np.argmax(sc, axis=1)  # (N, n_th)
    profile = np.take_along_axis(sc, best_xy[:, None, :], axis=1)[:, 0, :]
    padded = np.pad(profile, ((0, 0), (1, 1)), constant_values=-np.inf)
    peak = (profile >= padded[:, :-2]) & (profile >= padded[:, 2:])
    ranked = np.argsort(-np.where(peak, profile, -np.inf), axis=1, kind="stable")
    n_peaks = peak.sum(axis=1)
    top = ranked[:, : max(1, min(n_starts, int(n_peaks.max())))]
    # Rows with fewer peaks than K repeat their best one.
    top = np.where(np.arange(top.shape[1])[None, :] < n_peaks[:, None], top, top[:, :1])
    flat = best_xy[np.arange(n)[:, None], top] * n_th + top
    return cand[np.arange(n)[:, None], flat]


def _gaussian_log_pdf(x: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """log N(x; mean, cov) for x (N, K, 3), mean (N, 3), cov (N, 3, 3); angle wrapped."""
    d = x - mean[:, None, :]
    d[..., 2] = wrap_angle(d[..., 2])
    chol = np.linalg.cholesky(cov)
    z = np.linalg.solve(chol[:, None, :, :], d[..., None])[..., 0]
    log_det = 2.0 * np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
    return -0.5 * (np.sum(z**2, axis=-1) + log_det[:, None] + 3.0 * np.log(2.0 * np.pi))


def _mahalanobis2(q: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distances of poses q (N, 3) from N(mean, cov); angle wrapped."""
    d = q - mean
    d[:, 2] = wrap_angle(d[:, 2])
    return np.einsum("ni,ni->n", d, np.linalg.solve(cov, d[..., None])[..., 0])


def _moments_from_kernel(
    log_target: np.ndarray, offsets: np.ndarray, floor_var: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean offset, covariance and log Σ_j target_j of the sampled target (gmapping)."""
    lse = logsumexp(log_target, axis=1)
    tau = np.exp(log_target - lse[:, None])
    mean = tau @ offsets
    dev = offsets[None, :, :] - mean[:, None, :]
    cov = np.einsum("nk,nki,nkj->nij", tau, dev, dev) + np.diag(floor_var)[None]
    return mean, cov, lse


@dataclass(frozen=True)
class _Derived:
    """Settings that follow from the config and the grid's resolution."""

    res: float
    sigma_hit: float
    step_xy: float
    offsets: np.ndarray
    log_cell: float
    floor_var: np.ndarray
    motion_floor: np.ndarray

    @classmethod
    def make(cls, cfg: SlamConfig, res: float) -> _Derived:
        offsets, log_cell, floor_var = _kernel(cfg, res)
        return cls(
            res=res,
            sigma_hit=0.5 * res if cfg.sigma_hit is None else cfg.sigma_hit,
            step_xy=res if cfg.step_xy is None else cfg.step_xy,
            offsets=offsets,
            log_cell=log_cell,
            floor_var=floor_var,
            motion_floor=np.diag(np.asarray(cfg.motion_floor, dtype=float)),
        )


def _propose(
    pool: MapPool,
    live: np.ndarray,
    g: Grid,
    scan: Any,
    beams: tuple[np.ndarray, np.ndarray, np.ndarray],
    poses: np.ndarray,
    u: np.ndarray,
    cfg: SlamConfig,
    prm: _Derived,
    z_prop: np.ndarray,
    motion_draw: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Steps 1-2 for one scan: new poses q_t (L, 3), log weight increments (L,), matched share.

    Scan matching (coarse window search and climb on the distance field, then a
    climb on the surface model) gives q̂ per distinct (map, pose) pair; the
    target evaluated on the kernel around q̂ gives the Gaussian proposal and
    η of Eq. 7.  Particles whose match is not trusted take ``motion_draw``
    and the weight p(z | q, m).
    """
    dirs, ranges, normals = beams
    n = poses.shape[0]
    # Copies of one particle share map and pose: match each distinct pair once.
    key = np.column_stack([pool.slot, poses])
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    prev = poses[first]
    slots = pool.slot[first]
    guess = compose(prev, u)
    model = {"z_hit": cfg.z_hit, "z_rand": cfg.z_rand, "range_max": scan.range_max,
             "occupied_log_odds": cfg.occupied_log_odds}
    surface = SurfaceModel(pool, g, sigma_hit=prm.sigma_hit, window=cfg.window, **model)
    mean_m, cov_m = motion_moments(prev, u, cfg.motion)
    cov_m = cov_m + prm.motion_floor
    if cfg.coarse:
        field = DistanceField(pool.maps[live], g, sigma_hit=max(prm.sigma_hit, prm.res),
                              shift=0.5 * prm.res, **model)
        which = np.searchsorted(live, slots)
        window = _search_window(cfg, u, prm.res)
        if window[0].shape[0] > 1:
            # Correlative search over the motion model's window (a sharp turn can be off by
            # tens of degrees), on a field as smooth as the window is coarse; then a climb
            # from each of its best peaks, and the best climb by score + motion prior.
            smooth = field
            if window[2] > max(prm.sigma_hit, prm.res):
                smooth = DistanceField(pool.maps[live], g, shift=0.5 * prm.res,
                                       sigma_hit=window[2], **model)
            starts = _window_starts(
                smooth, which, guess, window, (dirs, ranges),
                lambda c: _gaussian_log_pdf(c, mean_m, cov_m) * cfg.gain, cfg.n_starts,
            )
        else:
            starts = guess[:, None, :]
        k = starts.shape[1]
        rows = np.repeat(which, k)
        pair = np.repeat(np.arange(slots.size), k)
        # The climbs maximise score + motion log prior (the proposal's target): along a
        # direction the scan does not constrain (a wall seen at a grazing angle, the
        # only thing a ±60° laser sees outside a structure) the pose stays where
        # odometry puts it instead of sliding on the scan's noise.
        climbed, value = hill_climb(
            lambda r, c: field.score(rows[r], c, dirs, ranges)[0]
            + cfg.gain * _gaussian_log_pdf(c, mean_m[pair[r]], cov_m[pair[r]]),
            starts.reshape(-1, 3),
            step_xy=prm.step_xy, step_theta=cfg.step_theta, halvings=cfg.halvings,
            max_iterations=cfg.max_iterations,
        )
        climbed = climbed.reshape(-1, k, 3)
        value = value.reshape(-1, k)
        guess = climbed[np.arange(climbed.shape[0]), np.argmax(value, axis=1)]
    best, _ = hill_climb(
        lambda r, c: surface.score(slots[r], c, dirs, ranges, normals)[0]
        + cfg.gain * _gaussian_log_pdf(c, mean_m[r], cov_m[r]),
        guess,
        step_xy=0.5 * prm.step_xy, step_theta=0.25 * cfg.step_theta,
        halvings=cfg.halvings, max_iterations=cfg.max_iterations,
    )
    frac = surface.score(slots, best[:, None, :], dirs, ranges, normals)[1][:, 0]
    trusted = (frac >= cfg.min_match) & (
        _mahalanobis2(best, mean_m, cov_m) <= cfg.max_mahalanobis**2
    )
    cand = best[:, None, :] + prm.offsets[None, :, :]
    log_lik = surface.score(slots, cand, dirs, ranges, normals)[0] / cfg.gain
    log_target = log_lik + _gaussian_log_pdf(cand, mean_m, cov_m)
    mu_off, cov, lse = _moments_from_kernel(log_target, prm.offsets, prm.floor_var)
    chol = np.linalg.cholesky(cov)
    # Each particle draws from the Gaussian of its distinct pair.
    q_prop = (best + mu_off)[inverse] + np.einsum("nij,nj->ni", chol[inverse], z_prop)
    q_prop[:, 2] = wrap_angle(q_prop[:, 2])
    ok = trusted[inverse]
    q_new = np.where(ok[:, None], q_prop, motion_draw)
    inc = np.empty(n)
    inc[ok] = (lse + prm.log_cell)[inverse][ok]
    bad = np.flatnonzero(~ok)
    if bad.size:
        inc[bad] = surface.score(pool.slot[bad], q_new[bad, None, :], dirs, ranges,
                                 normals)[0][:, 0] / cfg.gain
    return q_new, inc, float(ok.mean())


def run_slam(
    scans: Sequence[Any],
    odometry: Any,
    grid: Grid,
    *,
    n_particles: int = 30,
    seed: Any = None,
    config: SlamConfig | None = None,
    progress: bool = False,
    start: Any = None,
) -> SlamResult:
    """Grid SLAM with a Rao-Blackwellised particle filter (Sec. III, Eqs. 5-7).

    Parameters
    ----------
    scans : sequence of seethrough.laser.LaserScan, length T
        The laser scans z_{1:T}, in time order.
    odometry : array_like, shape (T, 3)
        Odometry pose ``(x, y, θ)`` reported at each scan (any odometry frame;
        only the increments u_t between consecutive poses are used).
    grid : Grid
        The map's grid; every pose is expressed in its frame.
    n_particles : int, default 30
        L.
    seed : int, numpy.random.Generator or None
        The only source of randomness: equal seeds give equal results.
    config : SlamConfig, optional
        Model and filter settings.
    progress : bool, default False
        Show a progress bar (tqdm).
    start : array_like, shape (3,), optional
        Pose of the first scan in the grid's frame; default ``odometry[0]``
        (odometry frame = map frame at time 0).

    Returns
    -------
    SlamResult
        Map posterior ``psi``, trajectory ``poses``, weights and filter history.

    Examples
    --------
    >>> from seethrough.odometry import simulate_run
    >>> scans, odometry = simulate_run(truth, grid, poses, seed=1)   # doctest: +SKIP
    >>> result = run_slam(scans, odometry, grid, seed=2)             # doctest: +SKIP
    >>> free, occupied, unknown = partition(result.psi, PSI_TH)      # doctest: +SKIP
    """
    from seethrough.laser import InverseSensorModel

    scans, odo, g, L, cfg, q0 = _check_inputs(scans, odometry, grid, n_particles, config, start)
    rng = check_rng(seed)
    model = InverseSensorModel() if cfg.sensor_model is None else cfg.sensor_model
    if not isinstance(model, InverseSensorModel):
        fail("config.sensor_model", "a seethrough.laser.InverseSensorModel", model)
    res = g.resolution
    prm = _Derived.make(cfg, res)
    T = len(scans)
    u = motion_increments(odo)

    t_begin = time.perf_counter()
    pool = MapPool(L, g.shape)
    poses = np.tile(q0, (L, 1))
    traj = np.empty((L, T, 3))
    traj[:, 0] = poses
    log_w = np.full(L, -np.log(L))
    n_eff = np.empty(T)
    n_eff[0] = L
    matched = np.zeros(T)
    resampled: list[int] = []
    step_seconds: list[float] = []
    max_maps = 1
    pool.update(g, scans[0], poses, np.zeros(L, dtype=np.int64), model)

    steps = range(1, T)
    if progress:
        from tqdm import tqdm

        steps = tqdm(steps, desc="slam", unit="scan")
    for t in steps:
        t_step = time.perf_counter()
        scan = scans[t]
        dirs, ranges, normals = beam_points(scan, cfg.max_beams, radius=1.5 * res)
        live = pool.live()
        max_maps = max(max_maps, live.size)
        # Draw every random number of the step up front, in a fixed order, so that the
        # stream does not depend on which particles matched.
        z_prop = rng.standard_normal((L, 3))
        motion_draw = _sample_motion(poses, u[t - 1], cfg.motion, rng)
        if ranges.size == 0:
            # Nothing to match or weigh with: the motion model is the proposal and Eq. 7's
            # likelihood is constant.
            q_new, inc = motion_draw, np.zeros(L)
        else:
            q_new, inc, matched[t] = _propose(
                pool, live, g, scan, (dirs, ranges, normals), poses, u[t - 1], cfg, prm,
                z_prop, motion_draw,
            )
        log_w = log_w + inc
        w = normalize_log_weights(log_w)
        log_w = np.log(np.maximum(w, np.finfo(float).tiny))
        n_eff[t] = effective_sample_size(w)
        poses = q_new
        traj[:, t] = poses
        groups = np.arange(L)
        # The last step keeps its weights: resampling would only add noise to the
        # reported posterior and hide which particle is best.
        if n_eff[t] < cfg.resample_threshold * L and t < T - 1:
            idx = systematic_resample(w, seed=rng)
            poses = poses[idx]
            traj = traj[idx]
            pool.resample(idx)
            log_w = np.full(L, -np.log(L))
            groups = idx
            resampled.append(t)
        pool.update(g, scan, poses, groups, model)
        step_seconds.append(time.perf_counter() - t_step)

    w = normalize_log_weights(log_w)
    # Step 4: particles sharing a map pool their weights.
    slot_w = np.bincount(pool.slot, weights=w, minlength=L)
    psi = mix_log_odds(pool.maps, slot_w / slot_w.sum())
    best_particle = int(np.argmax(w))
    info = {
        "seconds": time.perf_counter() - t_begin,
        "seconds_per_scan": float(np.median(step_seconds)) if step_seconds else 0.0,
        "max_maps": int(max(max_maps, pool.live().size)),
        "map_bytes": pool.nbytes,
        "map_copies": int(pool.copies),
        "n_particles": L,
    }
    return SlamResult(
        psi=psi,
        poses=traj[best_particle].copy(),
        trajectories=traj,
        weights=w,
        n_eff=n_eff,
        resampled=np.array(resampled, dtype=np.int64),
        matched=matched,
        info=info,
    )
