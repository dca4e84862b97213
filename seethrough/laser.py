"""Laser scans and occupancy-grid mapping with known poses (Sec. III-IV of the paper).

Three parts, one concept each:

* a 2-D laser scanner simulator (:class:`Scanner`, :func:`simulate_scan`) that casts
  the beams of a scan on a true binary map by exact grid traversal;
* occupancy-grid mapping with known poses in log-odds form (Eqs. 3-4, the
  classical form of Thrun, Burgard and Fox, *Probabilistic Robotics*, Ch. 9):
  :class:`InverseSensorModel`, :func:`update_log_odds`, :func:`occupancy_grid`;
* the split of the cells into free / occupied / unknown (Sec. IV, :func:`partition`)
  and the laser routes the robots drive (:func:`poses_along`,
  :func:`perimeter_waypoints`).

Conventions.  A pose is ``(x, y, theta)``: world metres and the heading in radians,
counter-clockwise from the world +x axis.  Beam angles are counter-clockwise from
the robot's +x (forward) axis, as in ``sensor_msgs/LaserScan``.  Space outside the
grid is free, so a pose may lie outside the grid (the robots drive around the
structure) and a beam that leaves the grid without hitting anything returns no
reading.  Ranges follow ROS REP 117: ``+inf`` = no return within ``range_max``,
``-inf`` = object closer than ``range_min``, ``NaN`` = erroneous reading.

The ray traversal is exact (every cell a segment crosses, with the length inside
it, as in Amanatides and Woo's DDA) and vectorised over all the beams of a scan:
the crossings of each beam with the vertical and horizontal grid lines are
generated in flat arrays, already in order along each beam, and merged, so there is
no Python loop per cell or per beam.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from seethrough._validation import check_array, check_rng, check_scalar, fail
from seethrough.defaults import LASER_FOV_DEG, LASER_RANGE_MAX, PSI_TH
from seethrough.grid import Grid, as_grid

__all__ = [
    "LaserScan",
    "Scanner",
    "InverseSensorModel",
    "simulate_scan",
    "simulate_scans",
    "update_log_odds",
    "occupancy_grid",
    "log_odds_to_probability",
    "probability_to_log_odds",
    "partition",
    "scan_points",
    "poses_along",
    "perimeter_waypoints",
    "traverse",
]

LASER_RANGE_MIN = 0.02
"""Minimum range of the Hokuyo URG-04LX, metres."""
LASER_ANGLE_INCREMENT_DEG = 360.0 / 1024.0
"""Angular step of the URG-04LX (1024 steps per turn, ≈ 0.35°; 683 beams over 240°)."""
LASER_NOISE_STD = 0.01
"""Range noise standard deviation, metres (the URG-04LX is specified to ±1 cm)."""


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


# --------------------------------------------------------------------------------------
# Scans
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class LaserScan:
    """One laser scan, with the fields of ``sensor_msgs/LaserScan``.

    Parameters
    ----------
    angle_min, angle_max : float
        Angles of the first and last beam, radians, counter-clockwise from the
        robot's +x axis.
    angle_increment : float
        Angle between consecutive beams, radians (non-zero; negative for a
        clockwise scanner).
    range_min, range_max : float
        Valid range interval, metres.
    ranges : ndarray of float, shape (m,)
        Range of each beam, metres; ``+inf`` no return, ``-inf`` too close,
        ``NaN`` invalid (ROS REP 117).

    Notes
    -----
    Beam ``i`` points at ``angle_min + i * angle_increment`` (what ROS consumers
    compute); ``angle_max`` is kept as given and not checked against the number
    of beams, because real drivers round it.
    """

    angle_min: float
    angle_max: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        for name in ("angle_min", "angle_max", "angle_increment"):
            object.__setattr__(self, name, check_scalar(name, getattr(self, name)))
        if self.angle_increment == 0.0:
            fail("angle_increment", "a non-zero angle (radians)", self.angle_increment)
        rmin = check_scalar("range_min", self.range_min, low=0.0)
        rmax = check_scalar("range_max", self.range_max, low=rmin, low_inclusive=False)
        ranges = check_array("ranges", self.ranges, ndim=1, finite=False)
        ranges = np.array(ranges, dtype=float)  # own copy: the scan is immutable
        ranges.setflags(write=False)
        object.__setattr__(self, "range_min", rmin)
        object.__setattr__(self, "range_max", rmax)
        object.__setattr__(self, "ranges", ranges)

    @property
    def n_beams(self) -> int:
        """Number of beams."""
        return int(self.ranges.shape[0])

    def angles(self) -> np.ndarray:
        """Beam angles ``angle_min + i * angle_increment``, radians, shape (m,)."""
        return self.angle_min + np.arange(self.n_beams) * self.angle_increment

    def valid(self) -> np.ndarray:
        """Mask of the readings that hit something: finite and in [range_min, range_max)."""
        r = self.ranges
        with np.errstate(invalid="ignore"):
            return np.isfinite(r) & (r >= self.range_min) & (r < self.range_max)

    def no_return(self) -> np.ndarray:
        """Mask of the beams that saw nothing up to range_max (``+inf`` or ≥ range_max)."""
        with np.errstate(invalid="ignore"):
            return self.ranges >= self.range_max

    def subsample(self, step: int) -> LaserScan:
        """Every ``step``-th beam, starting with the first (a cheaper scan for SLAM)."""
        k = int(check_scalar("step", step, low=1, integer=True))
        ranges = self.ranges[::k]
        return LaserScan(
            angle_min=self.angle_min,
            angle_max=self.angle_min + (ranges.size - 1) * k * self.angle_increment,
            angle_increment=k * self.angle_increment,
            range_min=self.range_min,
            range_max=self.range_max,
            ranges=ranges,
        )

    @classmethod
    def from_msg(cls, msg: Any) -> LaserScan:
        """Build a scan from any object with the ``sensor_msgs/LaserScan`` attributes.

        Works with ``rosbags`` and ``rclpy`` messages alike (``header``,
        ``intensities`` and the timing fields are ignored).
        """
        return cls(
            angle_min=float(msg.angle_min),
            angle_max=float(msg.angle_max),
            angle_increment=float(msg.angle_increment),
            range_min=float(msg.range_min),
            range_max=float(msg.range_max),
            ranges=np.asarray(msg.ranges, dtype=float),
        )


@dataclass(frozen=True)
class Scanner:
    """Configuration of the simulated 2-D laser scanner (the paper's Hokuyo URG, Sec. VIII).

    Parameters
    ----------
    range_max : float, default 5.6
        Maximum range, metres (Sec. VIII).
    range_min : float, default 0.02
        Minimum range, metres (URG-04LX).
    fov_deg : float, default 240
        Scanning angle, degrees, centred on the robot's +x axis (Sec. VIII).
    angle_increment_deg : float, default 360/1024
        Angle between beams, degrees (URG-04LX: 683 beams over 240°).
    noise_std : float, default 0.01
        Standard deviation of the additive Gaussian range noise, metres.
    keep_deg : float or None, default None
        Keep only the beams within ±``keep_deg`` degrees of the robot's +x axis.
        The paper discards readings beyond ±60° so that the laser does not see the
        robot's antenna (Sec. VIII).  The other beams are *dropped*, not set to NaN:
        the published scan's ``angle_min`` / ``angle_max`` cover only the kept
        beams, as with a driver's ``min_ang`` / ``max_ang`` settings.
    """

    range_max: float = LASER_RANGE_MAX
    range_min: float = LASER_RANGE_MIN
    fov_deg: float = LASER_FOV_DEG
    angle_increment_deg: float = LASER_ANGLE_INCREMENT_DEG
    noise_std: float = LASER_NOISE_STD
    keep_deg: float | None = None

    def __post_init__(self) -> None:
        rmin = check_scalar("range_min", self.range_min, low=0.0)
        check_scalar("range_max", self.range_max, low=rmin, low_inclusive=False)
        check_scalar("fov_deg", self.fov_deg, low=0.0, high=360.0)
        check_scalar(
            "angle_increment_deg", self.angle_increment_deg, low=0.0, low_inclusive=False
        )
        check_scalar("noise_std", self.noise_std, low=0.0)
        if self.keep_deg is not None:
            check_scalar("keep_deg", self.keep_deg, low=0.0)

    def beam_angles(self) -> np.ndarray:
        """Angles of the published beams, radians, symmetric about 0, increasing."""
        inc = self.angle_increment_deg
        n = int(math.floor(self.fov_deg / inc + 1e-9)) + 1
        deg = (np.arange(n) - 0.5 * (n - 1)) * inc
        if self.keep_deg is not None:
            deg = deg[np.abs(deg) <= self.keep_deg * (1.0 + 1e-12)]
            if deg.size == 0:
                fail("keep_deg", f"at least one beam within ±keep_deg (step {inc}°)",
                     self.keep_deg)
        return np.deg2rad(deg)


def _check_pose(pose: Any, name: str = "pose") -> np.ndarray:
    return check_array(name, pose, shape=(3,))


def _check_truth(truth: Any, grid: Grid) -> np.ndarray:
    arr = np.asarray(truth)
    if arr.shape != grid.shape:
        fail("truth", f"a binary map of shape {grid.shape} (the grid's)", arr)
    if arr.dtype != bool and (arr.dtype.kind not in "biuf" or not np.isin(arr, (0, 1)).all()):
        fail("truth", "a binary map of 0/1 (1 = obstacle)", arr)
    return arr.astype(bool)


# --------------------------------------------------------------------------------------
# Exact grid traversal, vectorised over beams
# --------------------------------------------------------------------------------------


def traverse(
    grid: Any, origin: Any, angles: Any, lengths: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every cell crossed by the beams ``origin + s·(cos a, sin a)``, ``0 ≤ s ≤ length``.

    Parameters
    ----------
    grid : Grid or (ny, nx)
    origin : array_like, shape (2,)
        Common start point of the beams, world metres (may lie outside the grid).
    angles : array_like, shape (m,)
        World angle of each beam, radians.
    lengths : array_like, shape (m,)
        Length of each beam, metres (≥ 0, finite).

    Returns
    -------
    beam : ndarray of int64, shape (N,)
        Beam index of each crossed (beam, cell) segment, ascending.
    cell : ndarray of int64, shape (N,)
        Flat index ``k = iy * nx + ix`` of the crossed cell.
    s0, s1 : ndarray of float, shape (N,)
        Distances from ``origin`` where the beam enters and leaves the cell; the
        segments of one beam come in order along the beam and tile the part of
        the beam that lies inside the grid.

    Notes
    -----
    Exact traversal (Amanatides and Woo): the beam is clipped to the grid's
    rectangle, its crossings with the interior vertical and horizontal grid lines
    are listed in order along the beam and merged, and each piece between
    consecutive crossings is assigned to the cell holding its midpoint.  Pieces
    shorter than 1e-9 cells (a beam through a grid corner) are dropped.
    """
    g = as_grid(grid)
    org = check_array("origin", origin, shape=(2,))
    ang = check_array("angles", angles, ndim=1)
    length = check_array("lengths", lengths, shape=(ang.shape[0],))
    if np.any(length < 0):
        fail("lengths", "beam lengths >= 0", length)
    return _traverse(g, org, ang, length)


def _axis_slab(u0: float, d: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Interval of s (cell units of length) where u0 + s·d lies in [0, size]."""
    with np.errstate(divide="ignore", invalid="ignore"):
        a = (0.0 - u0) / d
        b = (size - u0) / d
    lo = np.minimum(a, b)
    hi = np.maximum(a, b)
    parallel = d == 0.0
    if parallel.any():
        inside = 0.0 <= u0 <= size
        lo[parallel] = -np.inf if inside else np.inf
        hi[parallel] = np.inf if inside else -np.inf
    return lo, hi


def _line_crossings(
    u0: float, d: np.ndarray, s_in: np.ndarray, s_out: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Crossings of each beam with the lines u = integer strictly inside (s_in, s_out).

    Returns the beam index and s of each crossing, sorted by beam and, within a
    beam, along it (lines are listed in the direction of travel), and the count
    per beam.
    """
    ua = u0 + s_in * d
    ub = u0 + s_out * d
    lo = np.minimum(ua, ub)
    hi = np.maximum(ua, ub)
    first = np.floor(lo) + 1.0
    last = np.ceil(hi) - 1.0
    count = np.where(d != 0.0, np.maximum(last - first + 1.0, 0.0), 0.0).astype(np.int64)
    total = int(count.sum())
    beam = np.repeat(np.arange(d.shape[0]), count)
    if total == 0:
        return beam, np.empty(0), count
    starts = np.cumsum(count) - count
    offset = np.arange(total) - np.repeat(starts, count)
    forward = d[beam] > 0
    line = np.where(forward, first[beam] + offset, last[beam] - offset)
    s = (line - u0) / d[beam]
    return beam, s, count


def _traverse(
    grid: Grid, org: np.ndarray, ang: np.ndarray, length: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    res = grid.resolution
    # Work in cell units: u along x (columns), v along y (rows); s is in cells of length.
    u0 = (org[0] - grid.origin[0]) / res
    v0 = (org[1] - grid.origin[1]) / res
    du = np.cos(ang)
    dv = np.sin(ang)
    lo_u, hi_u = _axis_slab(u0, du, grid.nx)
    lo_v, hi_v = _axis_slab(v0, dv, grid.ny)
    s_in = np.maximum(np.maximum(lo_u, lo_v), 0.0)
    s_out = np.minimum(np.minimum(hi_u, hi_v), length / res)
    idx = np.flatnonzero(s_out > s_in)
    empty_i = np.empty(0, dtype=np.int64)
    if idx.size == 0:
        return empty_i, empty_i, np.empty(0), np.empty(0)
    du, dv, s_in, s_out = du[idx], dv[idx], s_in[idx], s_out[idx]
    nb = idx.size
    bu, su, cu = _line_crossings(u0, du, s_in, s_out)
    bv, sv, cv = _line_crossings(v0, dv, s_in, s_out)
    # Merge, per beam, [s_in, the u and v crossings (each already in order), s_out] by
    # computing each entry's final position: no generic sort.  The key beam*scale + s
    # orders (beam, s) because every s < scale.
    scale = float(s_out.max()) + 1.0
    key_u = bu * scale + su
    key_v = bv * scale + sv
    n_total = 2 * nb + bu.size + bv.size
    block = 2 * np.arange(nb) + np.cumsum(cu) - cu + np.cumsum(cv) - cv
    s = np.empty(n_total)
    beam = np.empty(n_total, dtype=np.int64)
    s[block] = s_in
    beam[block] = np.arange(nb)
    end = block + cu + cv + 1
    s[end] = s_out
    beam[end] = np.arange(nb)
    if bu.size:
        pos_u = np.arange(bu.size) + np.searchsorted(key_v, key_u, side="left") + 2 * bu + 1
        s[pos_u] = su
        beam[pos_u] = bu
    if bv.size:
        pos_v = np.arange(bv.size) + np.searchsorted(key_u, key_v, side="right") + 2 * bv + 1
        s[pos_v] = sv
        beam[pos_v] = bv
    same = beam[:-1] == beam[1:]
    b = beam[:-1][same]
    s0 = s[:-1][same]
    s1 = s[1:][same]
    piece = s1 - s0 > 1e-9
    b, s0, s1 = b[piece], s0[piece], s1[piece]
    mid = 0.5 * (s0 + s1)
    ix = np.clip(np.floor(u0 + mid * du[b]).astype(np.int64), 0, grid.nx - 1)
    iy = np.clip(np.floor(v0 + mid * dv[b]).astype(np.int64), 0, grid.ny - 1)
    return idx[b].astype(np.int64), iy * grid.nx + ix, s0 * res, s1 * res


# --------------------------------------------------------------------------------------
# Simulation
# --------------------------------------------------------------------------------------


def _cast(truth: np.ndarray, grid: Grid, pose: np.ndarray, angles: np.ndarray,
          range_max: float) -> np.ndarray:
    """Noiseless range to the first obstacle cell of each beam; inf when none within range_max."""
    world = pose[2] + angles
    beam, cell, s0, _ = _traverse(grid, pose[:2], world, np.full(angles.shape, range_max))
    r = np.full(angles.shape, np.inf)
    hit = np.flatnonzero(truth.ravel()[cell])
    if hit.size:
        # Segments come sorted by beam then s, so the first hit of a beam is its nearest.
        bh = beam[hit]
        first = np.ones(bh.shape, dtype=bool)
        first[1:] = bh[1:] != bh[:-1]
        r[bh[first]] = s0[hit[first]]
    return r


def simulate_scan(
    truth: Any,
    grid: Any,
    pose: Any,
    *,
    scanner: Scanner | None = None,
    seed: Any = None,
) -> LaserScan:
    """Simulate one laser scan of the true map from ``pose``.

    Each beam is cast on the binary map by exact grid traversal; its range is the
    distance from the scanner to the boundary of the first obstacle cell it
    enters, plus Gaussian noise of standard deviation ``scanner.noise_std``.

    Parameters
    ----------
    truth : array_like of 0/1, shape (ny, nx)
        The true binary map x (1 = obstacle).  Space outside the grid is free.
    grid : Grid or (ny, nx)
    pose : array_like, shape (3,)
        Scanner pose ``(x, y, theta)`` in world metres and radians; may lie
        outside the grid.
    scanner : Scanner, optional
        Scanner configuration; default :class:`Scanner()` (Hokuyo URG).
    seed : int, Generator or None
        Source of the range noise.

    Returns
    -------
    LaserScan
        Ranges in metres; ``+inf`` where nothing lies within ``range_max`` (also
        when the noisy reading reaches ``range_max``), ``-inf`` where the noisy
        reading falls below ``range_min`` (e.g. a pose inside an obstacle).

    Examples
    --------
    >>> import numpy as np
    >>> from seethrough import Grid
    >>> truth = np.zeros((4, 4), dtype=np.uint8); truth[:, 3] = 1
    >>> scan = simulate_scan(truth, Grid((4, 4)), (0.5, 1.5, 0.0),
    ...                      scanner=Scanner(noise_std=0.0, fov_deg=0.0))
    >>> float(scan.ranges[0])
    2.5
    """
    g = as_grid(grid)
    x = _check_truth(truth, g)
    q = _check_pose(pose)
    sc = Scanner() if scanner is None else scanner
    if not isinstance(sc, Scanner):
        fail("scanner", "a seethrough.laser.Scanner", sc)
    return _simulate(x, g, q, sc, check_rng(seed))


def _simulate(
    truth: np.ndarray, grid: Grid, pose: np.ndarray, sc: Scanner, rng: np.random.Generator
) -> LaserScan:
    angles = sc.beam_angles()
    r = _cast(truth, grid, pose, angles, sc.range_max)
    if sc.noise_std > 0:
        # Draw for every beam (not only the hits) so the stream does not depend on the map.
        r = r + rng.normal(0.0, sc.noise_std, size=r.shape)
    r[r >= sc.range_max] = np.inf
    r[r < sc.range_min] = -np.inf
    inc = math.radians(sc.angle_increment_deg)
    return LaserScan(
        angle_min=float(angles[0]),
        angle_max=float(angles[-1]),
        angle_increment=inc,
        range_min=sc.range_min,
        range_max=sc.range_max,
        ranges=r,
    )


def simulate_scans(
    truth: Any,
    grid: Any,
    poses: Any,
    *,
    scanner: Scanner | None = None,
    seed: Any = None,
) -> list[LaserScan]:
    """Simulate one scan per pose (see :func:`simulate_scan`), with one noise Generator.

    Parameters
    ----------
    poses : array_like, shape (P, 3)
        Poses ``(x, y, theta)``; one robot or several robots stacked (Eq. 3's
        product over robots is just more scans).

    Returns
    -------
    list of LaserScan, one per pose, in order.
    """
    g = as_grid(grid)
    x = _check_truth(truth, g)
    q = check_array("poses", poses, shape=(None, 3))
    sc = Scanner() if scanner is None else scanner
    if not isinstance(sc, Scanner):
        fail("scanner", "a seethrough.laser.Scanner", sc)
    rng = check_rng(seed)
    return [_simulate(x, g, p, sc, rng) for p in q]


def scan_points(scan: LaserScan, pose: Any) -> np.ndarray:
    """World ``(x, y)`` of the endpoints of the valid readings of ``scan`` taken at ``pose``.

    Returns an ``(m_valid, 2)`` array (readings that hit something only; see
    :meth:`LaserScan.valid`).
    """
    q = _check_pose(pose)
    ok = scan.valid()
    a = q[2] + scan.angles()[ok]
    r = scan.ranges[ok]
    return np.column_stack([q[0] + r * np.cos(a), q[1] + r * np.sin(a)])


# --------------------------------------------------------------------------------------
# Occupancy-grid mapping with known poses (Eqs. 3-4)
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class InverseSensorModel:
    """Inverse sensor model p(x_k | z, q) of a laser beam, in log-odds.

    With independent cells and the prior p(x_k = 1) = 1/2 (ψ₀ = 0), Eq. 4 of the
    paper becomes, in log-odds, ψ_k ← ψ_k + log(p(x_k|z,q) / (1 − p(x_k|z,q))) for
    every scan z taken at pose q: each scan adds ``l_occ`` to the cells it sees
    occupied and ``l_free`` to those it sees free, and leaves the others alone.

    Parameters
    ----------
    l_occ : float, default logit(0.7) ≈ 0.85
        Log-odds added to the cell where a beam ends (> 0).
    l_free : float, default logit(0.4) ≈ −0.41
        Log-odds added to a cell a beam passes through (< 0).
    psi_min, psi_max : float, default logit(0.12) ≈ −1.99, logit(0.97) ≈ 3.48
        Clamp bounds of ψ, so that the map stays able to change (the values of
        l_occ, l_free and the bounds are OctoMap's defaults).
    hit_depth : float, default 0.02
        How far behind the reading the beam's end is placed, metres (2 × the URG's
        1 cm range noise).  For a reading r, the cells the beam has left before r
        are free and the one cell holding the point at ``r + hit_depth`` is
        occupied; a cell the beam is still in at r but has left by
        ``r + hit_depth`` gets nothing from it.  Without the push, range noise
        would end half the beams that hit a wall in the free cell in front of it;
        with it, only readings short by more than ``hit_depth`` do (2 % for Gaussian
        noise of std ``hit_depth / 2``).  One occupied cell per beam keeps walls
        one cell thick.
    max_range_free : bool, default True
        A beam with no return (``+inf`` or ≥ ``range_max``) marks the cells up to
        ``range_max`` free (standard practice); ``False`` ignores such beams
        (for scanners that also return nothing from black or glass surfaces).

    Notes
    -----
    Readings below ``range_min`` (``-inf``) and ``NaN`` readings carry no information
    and are skipped.  Within one scan every cell is updated at most once (Eq. 4 has
    one factor per scan and robot): the cell is occupied if at least as many of the
    scan's beams end in it as pass through it, free otherwise.
    """

    l_occ: float = _logit(0.7)
    l_free: float = _logit(0.4)
    psi_min: float = _logit(0.12)
    psi_max: float = _logit(0.97)
    hit_depth: float = 0.02
    max_range_free: bool = True

    def __post_init__(self) -> None:
        check_scalar("l_occ", self.l_occ, low=0.0, low_inclusive=False)
        check_scalar("l_free", self.l_free, high=0.0, high_inclusive=False)
        check_scalar("psi_min", self.psi_min, high=0.0, high_inclusive=False)
        check_scalar("psi_max", self.psi_max, low=0.0, low_inclusive=False)
        check_scalar("hit_depth", self.hit_depth, low=0.0)
        if not isinstance(self.max_range_free, bool | np.bool_):
            fail("max_range_free", "True or False", self.max_range_free)


_DEFAULT_MODEL = InverseSensorModel()


def _check_psi(psi: Any, grid: Grid) -> np.ndarray:
    if not isinstance(psi, np.ndarray) or psi.dtype.kind != "f":
        fail("psi", f"a float numpy array of shape {grid.shape} (updated in place)", psi)
    if psi.shape != grid.shape:
        fail("psi", f"an array of shape {grid.shape} (the grid's)", psi)
    if not psi.flags.c_contiguous or not psi.flags.writeable:
        fail("psi", "a writeable C-contiguous array (updated in place)", psi)
    return psi


def update_log_odds(
    psi: np.ndarray,
    grid: Any,
    scan: LaserScan,
    pose: Any,
    *,
    model: InverseSensorModel | None = None,
) -> np.ndarray:
    """Add one scan's evidence to the log-odds map ψ, in place (Eq. 4 in log-odds form).

    Parameters
    ----------
    psi : ndarray of float, shape (ny, nx)
        Log-odds map ψ, **updated in place** (C-contiguous, writeable); start from
        ``np.zeros(grid.shape)`` for the prior p = 1/2.
    grid : Grid or (ny, nx)
    scan : LaserScan
    pose : array_like, shape (3,)
        Pose ``(x, y, theta)`` of the scanner when the scan was taken (may lie
        outside the grid).
    model : InverseSensorModel, optional
        Default :class:`InverseSensorModel()`.

    Returns
    -------
    ndarray
        ``psi`` itself (the same object), for chaining.

    Notes
    -----
    Cost: one exact traversal of the scan's beams plus a few O(n) integer counts
    (``np.bincount``); the map is not copied, so it is cheap to call per particle
    per scan (Rao-Blackwellised SLAM): about 2 ms for a 683-beam scan on a
    64 × 64 grid at 0.1 m.
    """
    g = as_grid(grid)
    _check_psi(psi, g)
    if not isinstance(scan, LaserScan):
        fail("scan", "a seethrough.laser.LaserScan", scan)
    q = _check_pose(pose)
    m = _DEFAULT_MODEL if model is None else model
    if not isinstance(m, InverseSensorModel):
        fail("model", "a seethrough.laser.InverseSensorModel", m)
    _update(psi.reshape(-1), g, scan, q, m)
    return psi


def _update(
    flat: np.ndarray, grid: Grid, scan: LaserScan, pose: np.ndarray, m: InverseSensorModel
) -> None:
    r = scan.ranges
    hit = scan.valid()
    none = scan.no_return() if m.max_range_free else np.zeros(r.shape, dtype=bool)
    use = np.flatnonzero(hit | none)
    if use.size == 0:
        return
    hit_u = hit[use]
    r_u = np.where(hit_u, r[use], scan.range_max)
    length = np.where(hit_u, r_u + m.hit_depth, scan.range_max)
    world = pose[2] + scan.angle_min + use * scan.angle_increment
    beam, cell, _, s1 = _traverse(grid, pose[:2], world, length)
    if beam.size == 0:
        return
    is_hit = hit_u[beam]
    # Free: cells the beam has left before r (no-return beams: the whole beam).
    free_limit = np.where(hit_u, r_u, np.inf)[beam]
    free = s1 <= free_limit
    # Occupied: the last piece of a hit beam, if its end (r + hit_depth) is inside the grid.
    last = np.empty(beam.shape, dtype=bool)
    last[:-1] = beam[:-1] != beam[1:]
    last[-1] = True
    occ = last & is_hit & (s1 >= length[beam] - 1e-9 * grid.resolution)
    # One update per cell per scan (Eq. 4 has one factor per scan): the beams of the scan
    # vote, and a cell is occupied if at least as many beams end in it as pass through it.
    # A beam grazing the corner of an obstacle cell may end just behind it; the other beams
    # crossing that free cell outvote it.
    n = flat.shape[0]
    n_occ = np.bincount(cell[occ], minlength=n)
    n_free = np.bincount(cell[free], minlength=n)
    cells = np.flatnonzero(n_occ + n_free)
    add = np.where(n_occ[cells] >= n_free[cells], m.l_occ, m.l_free)
    flat[cells] = np.clip(flat[cells] + add, m.psi_min, m.psi_max)


def occupancy_grid(
    grid: Any,
    scans: Sequence[LaserScan],
    poses: Any,
    *,
    model: InverseSensorModel | None = None,
) -> np.ndarray:
    """Log-odds occupancy map ψ from scans taken at known poses (Eqs. 3-4).

    Parameters
    ----------
    grid : Grid or (ny, nx)
    scans : sequence of LaserScan
        Scans of one or several robots, in time order (several robots are just
        more ``(scan, pose)`` pairs: Eq. 3 multiplies their inverse models).
    poses : array_like, shape (len(scans), 3)
        Pose of each scan.
    model : InverseSensorModel, optional

    Returns
    -------
    psi : ndarray of float, shape (ny, nx)
        ψ_k = log(p(x_k = 1 | z, q) / p(x_k = 0 | z, q)), starting from ψ₀ = 0 (p = 1/2);
        cells never seen stay at 0.
    """
    g = as_grid(grid)
    scans = list(scans)
    q = check_array("poses", poses, shape=(len(scans), 3))
    m = _DEFAULT_MODEL if model is None else model
    if not isinstance(m, InverseSensorModel):
        fail("model", "a seethrough.laser.InverseSensorModel", m)
    psi = np.zeros(g.shape)
    flat = psi.reshape(-1)
    for i, scan in enumerate(scans):
        if not isinstance(scan, LaserScan):
            fail(f"scans[{i}]", "a seethrough.laser.LaserScan", scan)
        _update(flat, g, scan, q[i], m)
    return psi


def log_odds_to_probability(psi: Any) -> np.ndarray:
    """p(x_k = 1) = 1 / (1 + exp(−ψ_k)), elementwise."""
    arr = check_array("psi", psi, finite=False)
    if np.isnan(arr).any():
        fail("psi", "log-odds without NaN", arr)
    with np.errstate(over="ignore"):
        return 1.0 / (1.0 + np.exp(-arr))


def probability_to_log_odds(p: Any, *, eps: float = 1e-12) -> np.ndarray:
    """ψ = log(p / (1 − p)), with p clipped to [eps, 1 − eps] so that 0 and 1 stay finite."""
    arr = check_array("p", p)
    if np.any((arr < 0) | (arr > 1)):
        fail("p", "probabilities in [0, 1]", arr)
    c = np.clip(arr, eps, 1.0 - eps)
    return np.log(c / (1.0 - c))


# --------------------------------------------------------------------------------------
# Free / occupied / unknown (Sec. IV)
# --------------------------------------------------------------------------------------


def partition(psi: Any, psi_th: float = PSI_TH) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split the cells into free, occupied and unknown (Sec. IV of the paper).

    I_f = {k : ψ_k ≤ −ψ_th},  I_o = {k : ψ_k ≥ ψ_th},  I_u = {k : |ψ_k| < ψ_th}.

    Parameters
    ----------
    psi : array_like of float
        Log-odds map (any shape, usually (ny, nx)); ±inf allowed, NaN refused.
    psi_th : float, default ``defaults.PSI_TH``
        Threshold ψ_th > 0.

    Returns
    -------
    free, occupied, unknown : ndarray of bool, shaped like ``psi``
        Disjoint masks covering every cell.

    Examples
    --------
    >>> free, occ, unk = partition([-2.0, -1.0, 0.5, 1.0], 1.0)
    >>> free.tolist(), occ.tolist(), unk.tolist()
    ([True, True, False, False], [False, False, False, True], [False, False, True, False])
    """
    arr = check_array("psi", psi, finite=False)
    if np.isnan(arr).any():
        fail("psi", "log-odds without NaN", arr)
    th = check_scalar("psi_th", psi_th, low=0.0, low_inclusive=False)
    free = arr <= -th
    occupied = arr >= th
    unknown = np.abs(arr) < th
    return free, occupied, unknown


# --------------------------------------------------------------------------------------
# Routes
# --------------------------------------------------------------------------------------


def poses_along(waypoints: Any, *, step: float) -> np.ndarray:
    """Poses at spacing at most ``step`` along a polyline, heading along the path.

    Parameters
    ----------
    waypoints : array_like, shape (W, 2)
        Polyline vertices ``(x, y)``, world metres, W ≥ 2.  Repeated consecutive
        points are ignored.
    step : float
        Largest distance between consecutive poses, metres (> 0).  Each segment is
        cut into ``ceil(length / step)`` equal pieces, so every waypoint is a pose.

    Returns
    -------
    poses : ndarray, shape (P, 3)
        ``(x, y, theta)``; theta is the direction of the segment the pose lies on
        (at a waypoint, the segment leaving it; at the last one, the segment
        arriving).

    Examples
    --------
    >>> poses_along([[0, 0], [1, 0], [1, 1]], step=0.5).round(3).tolist()
    [[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [1.0, 0.0, 1.571], [1.0, 0.5, 1.571], [1.0, 1.0, 1.571]]
    """
    w = check_array("waypoints", waypoints, shape=(None, 2))
    h = check_scalar("step", step, low=0.0, low_inclusive=False)
    seg = np.diff(w, axis=0)
    length = np.hypot(seg[:, 0], seg[:, 1])
    keep = length > 0
    if not keep.any():
        fail("waypoints", "at least two distinct points", w)
    start, seg, length = w[:-1][keep], seg[keep], length[keep]
    pieces = np.ceil(length / h - 1e-9).astype(np.int64)
    seg_id = np.repeat(np.arange(length.size), pieces)
    frac = (np.arange(seg_id.size) - np.repeat(np.cumsum(pieces) - pieces, pieces)) / pieces[
        seg_id
    ]
    xy = start[seg_id] + frac[:, None] * seg[seg_id]
    theta = np.arctan2(seg[:, 1], seg[:, 0])
    end = start[-1] + seg[-1]
    return np.vstack(
        [np.column_stack([xy, theta[seg_id]]), [end[0], end[1], theta[-1]]]
    )


_CORNERS = ("lower-left", "lower-right", "upper-right", "upper-left")


def perimeter_waypoints(
    grid: Any, *, margin: float | None = None, start: str = "lower-left"
) -> np.ndarray:
    """A closed counter-clockwise loop around the grid, ``margin`` metres outside it.

    Parameters
    ----------
    grid : Grid or (ny, nx)
    margin : float, optional
        Distance between the loop and the grid's edge, metres (> 0); default two
        cells.
    start : {"lower-left", "lower-right", "upper-right", "upper-left"}
        Corner where the loop starts and ends (e.g. next to an entrance, so that the
        route can continue inside).

    Returns
    -------
    waypoints : ndarray, shape (5, 2)
        The four corners, counter-clockwise, and the first one again.
    """
    g = as_grid(grid)
    d = 2.0 * g.resolution if margin is None else check_scalar(
        "margin", margin, low=0.0, low_inclusive=False
    )
    if start not in _CORNERS:
        fail("start", "one of " + ", ".join(repr(c) for c in _CORNERS), start)
    xmin, xmax, ymin, ymax = g.extent
    corners = np.array(
        [[xmin - d, ymin - d], [xmax + d, ymin - d], [xmax + d, ymax + d], [xmin - d, ymax + d]]
    )
    corners = np.roll(corners, -_CORNERS.index(start), axis=0)
    return np.vstack([corners, corners[:1]])
