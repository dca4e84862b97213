"""Likelihood-field measurement model and scan matching against particle maps.

The measurement model p(z_t | q_t, m) of the particle filter (Eq. 7 of the
paper) is the *likelihood field* of Thrun et al., *Probabilistic Robotics*,
Sec. 6.4: each beam end point, projected from pose q, is scored by its
distance d to the nearest obstacle of the particle's map m,

    p(z_b | q, m) = z_hit N(d; 0, σ_hit²) + z_rand / r_max,

and beams are taken independent: log p(z | q, m) = Σ_b log p(z_b | q, m).
End points with no obstacle near score z_rand / r_max.

Two distances, for two stages of scan matching:

* :class:`DistanceField` — the distance to the nearest obstacle cell centre
  (cells with ψ > ``occupied_log_odds``) of each distinct particle map, exact
  up to 4 σ_hit, sampled bilinearly.  It reaches far, so hill
  climbing from a poor odometry guess finds the right basin.  Because a
  reading ends on the obstacle's surface, half a cell in front of the centre
  of the cell it marks, the end points are pushed ``shift`` (half a cell)
  further along their beams for this stage.
* :class:`SurfaceModel` — the distance to the mean end point of the readings
  that marked each obstacle cell (gmapping's per-cell point accumulator),
  searched in a (2w+1)² window of cells around the end point.  It measures to
  the surface itself, so the match is not biased by the grid, and it is the
  likelihood used for the proposal and the weights.

Scan matching (gmapping, Grisetti et al. 2007) maximises a score by hill
climbing in (x, y, θ): try ±step along each axis, move to the best
improvement, halve the steps when none improves, stop after a number of
halvings.  All particles climb in lock step; the scores are compiled loops.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numba import njit

from seethrough.grid import Grid

__all__ = ["DistanceField", "SurfaceModel", "beam_points", "hill_climb"]


def beam_points(
    scan: Any, max_beams: int, *, radius: float, neighbours: int = 8
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Directions, ranges and surface normals of at most ``max_beams`` valid readings.

    Valid readings (:meth:`seethrough.laser.LaserScan.valid`) are thinned evenly
    (gmapping's beam skip), as consecutive beams are far from independent.  The
    normal of the surface at a reading's end point is the minor axis of the end
    points of up to ``neighbours`` valid readings on each side that lie within
    ``radius`` of it (all readings, not only the kept ones); it is zero where
    fewer than 4 points lie there or they do not line up (minor/major spread
    above 1/4), e.g. at corners and edges.

    Returns
    -------
    directions : ndarray, shape (B, 2)
        Unit beam directions in the scanner frame.
    ranges : ndarray, shape (B,)
    normals : ndarray, shape (B, 2)
        Unit normals in the scanner frame, or zero rows.
    """
    ok = np.flatnonzero(scan.valid())
    a_all = scan.angle_min + ok * scan.angle_increment
    r_all = np.asarray(scan.ranges[ok], dtype=float)
    pts = np.column_stack([r_all * np.cos(a_all), r_all * np.sin(a_all)])
    keep = np.arange(ok.size)
    if ok.size > max_beams:
        keep = np.round(np.linspace(0, ok.size - 1, max_beams)).astype(np.int64)
    normals = np.zeros((keep.size, 2))
    if ok.size >= 4:
        offs = np.arange(-neighbours, neighbours + 1)
        idx = keep[:, None] + offs[None, :]
        inside = (idx >= 0) & (idx < ok.size)
        nb = pts[np.clip(idx, 0, ok.size - 1)]
        close = inside & (np.hypot(*(nb - pts[keep][:, None, :]).transpose(2, 0, 1)) <= radius)
        count = close.sum(axis=1)
        w = close / np.maximum(count, 1)[:, None]
        mean = np.einsum("bk,bkd->bd", w, nb)
        dev = nb - mean[:, None, :]
        cov = np.einsum("bk,bki,bkj->bij", w, dev, dev)
        evals, evecs = np.linalg.eigh(cov)
        line = (count >= 4) & (evals[:, 0] <= 0.0625 * evals[:, 1])
        normals[line] = evecs[line, :, 0]
    return np.column_stack([np.cos(a_all[keep]), np.sin(a_all[keep])]), r_all[keep], normals


@njit(cache=True)
def _score_field(
    field: np.ndarray,
    which: np.ndarray,
    poses: np.ndarray,
    points: np.ndarray,
    ox: float,
    oy: float,
    res: float,
    near: float,
) -> tuple[np.ndarray, np.ndarray]:
    n, c = poses.shape[0], poses.shape[1]
    h, w = field.shape[1], field.shape[2]
    score = np.zeros((n, c))
    frac = np.zeros((n, c))
    nb = points.shape[0]
    for i in range(n):
        f = field[which[i]]
        for j in range(c):
            x, y, th = poses[i, j, 0], poses[i, j, 1], poses[i, j, 2]
            ct, st = np.cos(th), np.sin(th)
            total = 0.0
            good = 0
            for b in range(nb):
                px = x + ct * points[b, 0] - st * points[b, 1]
                py = y + st * points[b, 0] + ct * points[b, 1]
                # Padded field: samples on cell centres, one cell of "far" around.
                fx = min(max((px - ox) / res + 0.5, 0.0), w - 1.000001)
                fy = min(max((py - oy) / res + 0.5, 0.0), h - 1.000001)
                ix = int(fx)
                iy = int(fy)
                ax = fx - ix
                ay = fy - iy
                v = ((f[iy, ix] * (1 - ax) + f[iy, ix + 1] * ax) * (1 - ay)
                     + (f[iy + 1, ix] * (1 - ax) + f[iy + 1, ix + 1] * ax) * ay)
                total += v
                if v > near:
                    good += 1
            score[i, j] = total
            frac[i, j] = good / nb if nb > 0 else 0.0
    return score, frac


@njit(cache=True)
def _score_surface(
    psi: np.ndarray,
    hit_sum: np.ndarray,
    hit_n: np.ndarray,
    slots: np.ndarray,
    poses: np.ndarray,
    points: np.ndarray,
    normals: np.ndarray,
    ox: float,
    oy: float,
    res: float,
    occupied: float,
    window: int,
    inv_two_var: float,
    norm: float,
    floor: float,
    near_d2: float,
) -> tuple[np.ndarray, np.ndarray]:
    n, c = poses.shape[0], poses.shape[1]
    ny, nx = psi.shape[1], psi.shape[2]
    score = np.zeros((n, c))
    frac = np.zeros((n, c))
    nb = points.shape[0]
    far = np.log(floor)
    for i in range(n):
        s = slots[i]
        for j in range(c):
            x, y, th = poses[i, j, 0], poses[i, j, 1], poses[i, j, 2]
            ct, st = np.cos(th), np.sin(th)
            total = 0.0
            good = 0
            for b in range(nb):
                px = x + ct * points[b, 0] - st * points[b, 1]
                py = y + st * points[b, 0] + ct * points[b, 1]
                cx = int(np.floor((px - ox) / res))
                cy = int(np.floor((py - oy) / res))
                best = np.inf
                bx = 0.0
                by = 0.0
                for jy in range(max(cy - window, 0), min(cy + window + 1, ny)):
                    for jx in range(max(cx - window, 0), min(cx + window + 1, nx)):
                        k = hit_n[s, jy, jx]
                        if k > 0 and psi[s, jy, jx] > occupied:
                            dx = px - hit_sum[s, jy, jx, 0] / k
                            dy = py - hit_sum[s, jy, jx, 1] / k
                            d2 = dx * dx + dy * dy
                            if d2 < best:
                                best = d2
                                bx = dx
                                by = dy
                if best < np.inf:
                    nx_ = ct * normals[b, 0] - st * normals[b, 1]
                    ny_ = st * normals[b, 0] + ct * normals[b, 1]
                    if nx_ != 0.0 or ny_ != 0.0:
                        # Distance to the surface through the mean end point, along the
                        # reading's normal: the offset along the surface says nothing.
                        dn = bx * nx_ + by * ny_
                        best = dn * dn
                    total += np.log(norm * np.exp(-best * inv_two_var) + floor)
                    if best < near_d2:
                        good += 1
                else:
                    total += far
            score[i, j] = total
            frac[i, j] = good / nb if nb > 0 else 0.0
    return score, frac


def _model_constants(sigma_hit: float, z_hit: float, z_rand: float, range_max: float) -> tuple:
    norm = z_hit / (np.sqrt(2.0 * np.pi) * sigma_hit)
    floor = z_rand / range_max
    return norm, floor


@njit(cache=True)
def _stamp_fields(
    maps: np.ndarray, occupied: float, table: np.ndarray, far: float
) -> np.ndarray:
    # Each obstacle cell stamps the log likelihood of its neighbourhood (table, indexed
    # by the offset); a cell keeps the largest value, i.e. that of its nearest obstacle.
    u, ny, nx = maps.shape
    r = (table.shape[0] - 1) // 2
    field = np.full((u, ny + 2, nx + 2), far)
    for k in range(u):
        for iy in range(ny):
            for ix in range(nx):
                if not maps[k, iy, ix] > occupied:
                    continue
                for dy in range(max(-r, -iy), min(r, ny - 1 - iy) + 1):
                    for dx in range(max(-r, -ix), min(r, nx - 1 - ix) + 1):
                        v = table[dy + r, dx + r]
                        if v > field[k, iy + dy + 1, ix + dx + 1]:
                            field[k, iy + dy + 1, ix + dx + 1] = v
    return field


class DistanceField:
    """Log likelihood fields (distance to obstacle cell centres) of a set of maps.

    Distances are exact (Euclidean, between cell centres) up to 4 σ_hit, where
    the Gaussian term has fallen below 1/3000 of its peak; beyond, the field
    is the far value log(z_rand / r_max).  Each obstacle cell stamps its
    neighbourhood in a compiled loop, which is cheaper than a full distance
    transform per particle map.

    Parameters
    ----------
    maps : ndarray, shape (U, ny, nx)
        Log-odds maps.
    grid : Grid
    sigma_hit, z_hit, z_rand, range_max : float
        The likelihood-field model (metres for σ_hit and r_max).
    occupied_log_odds : float
        Cells with ψ above it are obstacles.
    shift : float
        Distance the end points are pushed along their beams, metres.
    """

    def __init__(
        self,
        maps: np.ndarray,
        grid: Grid,
        *,
        sigma_hit: float,
        z_hit: float,
        z_rand: float,
        range_max: float,
        occupied_log_odds: float,
        shift: float,
    ) -> None:
        self.grid = grid
        self.shift = float(shift)
        norm, floor = _model_constants(sigma_hit, z_hit, z_rand, range_max)
        # "Matching" end points: within 2 σ_hit of an obstacle.
        self.near = float(np.log(norm * np.exp(-2.0) + floor))
        far = float(np.log(floor))
        r = int(np.ceil(4.0 * sigma_hit / grid.resolution))
        off = np.arange(-r, r + 1) * grid.resolution
        d2 = off[:, None] ** 2 + off[None, :] ** 2
        table = np.log(norm * np.exp(-0.5 * d2 / sigma_hit**2) + floor)
        table[d2 > (r * grid.resolution) ** 2 * (1 + 1e-12)] = far
        # One cell of padding at the far value: clipped lookups off the grid score as
        # "no obstacle near".
        self.field = _stamp_fields(
            np.ascontiguousarray(maps, dtype=float), float(occupied_log_odds), table, far
        )

    def score(
        self, which: np.ndarray, poses: np.ndarray, directions: np.ndarray, ranges: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """log p(z | q, m) and the fraction of matching beams for poses ``(N, C, 3)``.

        ``which`` (N,) selects each row's map (index into the maps given).
        """
        pts = directions * (ranges + self.shift)[:, None]
        g = self.grid
        return _score_field(
            self.field, np.ascontiguousarray(which, dtype=np.int64),
            np.ascontiguousarray(poses, dtype=float), pts, g.origin[0], g.origin[1],
            g.resolution, self.near,
        )


class SurfaceModel:
    """Likelihood field measured to the mean reading end point of each obstacle cell.

    Parameters
    ----------
    pool : MapPool
        The particles' maps with their end-point accumulators.
    grid : Grid
    sigma_hit, z_hit, z_rand, range_max : float
        The likelihood-field model.
    occupied_log_odds : float
        Cells with ψ above it are obstacles.
    window : int
        Obstacle cells are searched within ±window cells of the end point.
    """

    def __init__(
        self,
        pool: Any,
        grid: Grid,
        *,
        sigma_hit: float,
        z_hit: float,
        z_rand: float,
        range_max: float,
        occupied_log_odds: float,
        window: int,
    ) -> None:
        self.pool = pool
        self.grid = grid
        self.norm, self.floor = _model_constants(sigma_hit, z_hit, z_rand, range_max)
        self.inv_two_var = 0.5 / sigma_hit**2
        self.near_d2 = (2.0 * sigma_hit) ** 2
        self.occupied = float(occupied_log_odds)
        self.window = int(window)

    def score(
        self,
        slots: np.ndarray,
        poses: np.ndarray,
        directions: np.ndarray,
        ranges: np.ndarray,
        normals: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """log p(z | q, m) and the fraction of matching beams for poses ``(N, C, 3)``.

        ``slots`` (N,) are the map slots of the pool; ``normals`` (B, 2) the
        readings' surface normals (zero rows: Euclidean distance).
        """
        g = self.grid
        p = self.pool
        return _score_surface(
            p.maps, p.hit_sum, p.hit_n, np.ascontiguousarray(slots, dtype=np.int64),
            np.ascontiguousarray(poses, dtype=float), directions * ranges[:, None], normals,
            g.origin[0], g.origin[1], g.resolution, self.occupied, self.window,
            self.inv_two_var, self.norm, self.floor, self.near_d2,
        )


_MOVES = np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=float
)


def hill_climb(
    score: Callable[[np.ndarray, np.ndarray], np.ndarray],
    start: np.ndarray,
    *,
    step_xy: float,
    step_theta: float,
    halvings: int,
    max_iterations: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Maximise a scan score over poses from ``start`` (gmapping's optimiser), per particle.

    Parameters
    ----------
    score : callable
        ``score(rows, poses)`` → ``(n, C)`` scores of candidate poses ``(n, C, 3)``
        for the particles ``rows`` (indices into ``start``).
    start : ndarray, shape (N, 3)
        Initial guesses.
    step_xy, step_theta : float
        Initial steps, metres and radians.
    halvings : int
        Stop a particle after its steps were halved this many times.
    max_iterations : int
        Cap on moves (a safeguard; each move strictly improves the score).

    Returns
    -------
    best : ndarray, shape (N, 3)
    value : ndarray, shape (N,)
    """
    best = start.copy()
    rows = np.arange(best.shape[0])
    value = score(rows, best[:, None, :])[:, 0]
    scale = np.tile(np.array([step_xy, step_xy, step_theta]), (best.shape[0], 1))
    n_halved = np.zeros(best.shape[0], dtype=np.int64)
    active = np.ones(best.shape[0], dtype=bool)
    for _ in range(max_iterations):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        cand = best[idx, None, :] + _MOVES[None, :, :] * scale[idx, None, :]
        s = score(idx, cand)
        k = np.argmax(s, axis=1)
        top = s[np.arange(idx.size), k]
        better = top > value[idx]
        up = idx[better]
        best[up] = cand[better, k[better]]
        value[up] = top[better]
        down = idx[~better]
        scale[down] *= 0.5
        n_halved[down] += 1
        active[down[n_halved[down] > halvings]] = False
    return best, value
