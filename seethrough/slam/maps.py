"""Particle maps: a pool of log-odds maps shared copy-on-write, and a fast scan update.

Each particle of the Rao-Blackwellised filter carries its own map posterior
p(x | z_{1:t}, q^[ℓ]_{1:t}) (step 4 of Sec. III), a log-odds map ψ^[ℓ].
Particles do not own arrays: they hold a *slot* of a :class:`MapPool`.
Resampling copies slot numbers, not maps, so the copies of a particle share
its map; a map is copied only when two particles that share it are about to
integrate different scans (copy-on-write).  The pool never holds more than
``n_particles`` maps, so memory is ``n_particles × ny × nx × 8`` bytes at most
(30 particles on a 200 × 200 grid: 9.6 MB), whatever the run's length.

The update is the laser module's inverse sensor model
(:class:`seethrough.laser.InverseSensorModel`, Eq. 4 in log-odds form) applied
with the same exact grid traversal as :func:`seethrough.laser.update_log_odds`
(Amanatides and Woo), walked beam by beam in a compiled kernel instead of
vectorised over all the beams' cells: the particle filter integrates one scan
per particle per step, and the kernel does that for all particles in one call,
some 30 to 100 times faster on the sizes tested.  The arithmetic is the laser
module's, operation for operation, so the maps agree exactly (tested).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from seethrough.grid import Grid

__all__ = ["MapPool", "integrate_scans"]


@njit(cache=True)
def _slab(u0: float, d: float, size: float) -> tuple[float, float]:
    # Interval of s where u0 + s·d lies in [0, size] (laser._axis_slab, scalar form).
    if d == 0.0:
        if 0.0 <= u0 <= size:
            return -np.inf, np.inf
        return np.inf, -np.inf
    a = (0.0 - u0) / d
    b = (size - u0) / d
    return min(a, b), max(a, b)


@njit(cache=True)
def _first_last(u0: float, d: float, s_in: float, s_out: float) -> tuple[float, float, int]:
    # Integer grid lines strictly between the beam's entry and exit along one axis.
    ua = u0 + s_in * d
    ub = u0 + s_out * d
    lo = min(ua, ub)
    hi = max(ua, ub)
    first = np.floor(lo) + 1.0
    last = np.ceil(hi) - 1.0
    count = 0
    if d != 0.0:
        count = max(int(last - first + 1.0), 0)
    return first, last, count


@njit(cache=True)
def _integrate(
    pool: np.ndarray,
    hit_sum: np.ndarray,
    hit_n: np.ndarray,
    slots: np.ndarray,
    u0s: np.ndarray,
    v0s: np.ndarray,
    du: np.ndarray,
    dv: np.ndarray,
    ex: np.ndarray,
    ey: np.ndarray,
    hit: np.ndarray,
    length: np.ndarray,
    free_limit: np.ndarray,
    res: float,
    l_occ: float,
    l_free: float,
    psi_min: float,
    psi_max: float,
) -> None:
    ny = pool.shape[1]
    nx = pool.shape[2]
    n = ny * nx
    n_occ = np.zeros(n, dtype=np.int64)
    n_free = np.zeros(n, dtype=np.int64)
    touched = np.empty(n, dtype=np.int64)
    for p in range(slots.shape[0]):
        flat = pool[slots[p]].reshape(n)
        sums = hit_sum[slots[p]].reshape(n, 2)
        counts = hit_n[slots[p]].reshape(n)
        u0 = u0s[p]
        v0 = v0s[p]
        n_touched = 0
        for b in range(du.shape[1]):
            dub = du[p, b]
            dvb = dv[p, b]
            lo_u, hi_u = _slab(u0, dub, nx)
            lo_v, hi_v = _slab(v0, dvb, ny)
            s_in = max(max(lo_u, lo_v), 0.0)
            s_out = min(min(hi_u, hi_v), length[b] / res)
            if not s_out > s_in:
                continue
            fu, lu, cu = _first_last(u0, dub, s_in, s_out)
            fv, lv, cv = _first_last(v0, dvb, s_in, s_out)
            iu = 0
            iv = 0
            s_prev = s_in
            last_cell = -1
            last_s1 = 0.0
            # Walk the breakpoints [s_in, crossings merged in order (u first on ties), s_out].
            final = False
            while not final:
                su = np.inf
                if iu < cu:
                    line = fu + iu if dub > 0 else lu - iu
                    su = (line - u0) / dub
                sv = np.inf
                if iv < cv:
                    line = fv + iv if dvb > 0 else lv - iv
                    sv = (line - v0) / dvb
                if iu < cu and su <= sv:
                    s_next = su
                    iu += 1
                elif iv < cv:
                    s_next = sv
                    iv += 1
                else:
                    s_next = s_out
                    final = True
                if s_next - s_prev > 1e-9:
                    mid = 0.5 * (s_prev + s_next)
                    ix = min(max(int(np.floor(u0 + mid * dub)), 0), nx - 1)
                    iy = min(max(int(np.floor(v0 + mid * dvb)), 0), ny - 1)
                    cell = iy * nx + ix
                    if s_next * res <= free_limit[b]:
                        if n_occ[cell] == 0 and n_free[cell] == 0:
                            touched[n_touched] = cell
                            n_touched += 1
                        n_free[cell] += 1
                    last_cell = cell
                    last_s1 = s_next
                s_prev = s_next
            # Occupied: the beam's last piece, when its end lies inside the grid.
            if hit[b] and last_cell >= 0 and last_s1 * res >= length[b] - 1e-9 * res:
                if n_occ[last_cell] == 0 and n_free[last_cell] == 0:
                    touched[n_touched] = last_cell
                    n_touched += 1
                n_occ[last_cell] += 1
                # The reading's end point, for matching against the surface (gmapping's
                # per-cell mean of end points).
                sums[last_cell, 0] += ex[p, b]
                sums[last_cell, 1] += ey[p, b]
                counts[last_cell] += 1
        # One update per cell per scan: occupied if at least as many beams end in the
        # cell as pass through it (the laser module's vote).
        for i in range(n_touched):
            c = touched[i]
            add = l_occ if n_occ[c] >= n_free[c] else l_free
            flat[c] = min(max(flat[c] + add, psi_min), psi_max)
            n_occ[c] = 0
            n_free[c] = 0


def integrate_scans(
    pool: np.ndarray,
    slots: np.ndarray,
    grid: Grid,
    scan: Any,
    poses: np.ndarray,
    model: Any,
    *,
    hit_sum: np.ndarray | None = None,
    hit_n: np.ndarray | None = None,
) -> None:
    """Add one scan, taken at each of ``poses``, to the maps ``pool[slots]``, in place.

    Parameters
    ----------
    pool : ndarray, shape (capacity, ny, nx)
        Log-odds maps.
    slots : ndarray of int, shape (k,)
        Distinct slots to update, one per pose.
    grid : Grid
    scan : seethrough.laser.LaserScan
    poses : ndarray, shape (k, 3)
        Scanner poses.
    model : seethrough.laser.InverseSensorModel
    hit_sum, hit_n : ndarray, shapes (capacity, ny, nx, 2) and (capacity, ny, nx), optional
        Per-cell sums of the end points ``(x, y)`` of the readings that marked the
        cell occupied, and their number, updated in place (scratch arrays when
        not given).

    Notes
    -----
    Same result as ``update_log_odds(pool[s], grid, scan, pose, model=model)``
    for each pair (the beam selection, lengths and world angles below are the
    laser module's expressions).
    """
    r = scan.ranges
    hit = scan.valid()
    none = scan.no_return() if model.max_range_free else np.zeros(r.shape, dtype=bool)
    use = np.flatnonzero(hit | none)
    if use.size == 0 or slots.size == 0:
        return
    hit_u = hit[use]
    r_u = np.where(hit_u, r[use], scan.range_max)
    length = np.where(hit_u, r_u + model.hit_depth, scan.range_max)
    free_limit = np.where(hit_u, r_u, np.inf)
    world = poses[:, 2:3] + scan.angle_min + use * scan.angle_increment
    res = grid.resolution
    u0 = (poses[:, 0] - grid.origin[0]) / res
    v0 = (poses[:, 1] - grid.origin[1]) / res
    cos, sin = np.cos(world), np.sin(world)
    if hit_sum is None or hit_n is None:
        hit_sum = np.zeros((*pool.shape, 2))
        hit_n = np.zeros(pool.shape, dtype=np.int32)
    _integrate(
        pool, hit_sum, hit_n, np.ascontiguousarray(slots, dtype=np.int64), u0, v0, cos, sin,
        poses[:, 0:1] + r_u * cos, poses[:, 1:2] + r_u * sin,
        hit_u, length, free_limit, res,
        float(model.l_occ), float(model.l_free), float(model.psi_min), float(model.psi_max),
    )


class MapPool:
    """Log-odds maps of the particles, shared copy-on-write.

    Parameters
    ----------
    n_particles : int
        Number of particles L (also the pool's capacity).
    shape : tuple of int
        ``(ny, nx)`` of the grid.

    Attributes
    ----------
    maps : ndarray, shape (L, ny, nx)
        Log-odds ψ; only the slots in :attr:`slot` hold live maps.
    hit_sum, hit_n : ndarray, shapes (L, ny, nx, 2) and (L, ny, nx)
        Sum and number of the reading end points that fell in each cell, so that
        scan matching measures distances to the mean end point (the surface)
        instead of the cell centre, which lies half a cell behind it.
    slot : ndarray of int, shape (L,)
        The map slot of each particle (particles may share one).
    copies : int
        Copy-on-write copies made so far.
    """

    def __init__(self, n_particles: int, shape: tuple[int, int]) -> None:
        self.maps = np.zeros((n_particles, *shape))
        self.hit_sum = np.zeros((n_particles, *shape, 2))
        self.hit_n = np.zeros((n_particles, *shape), dtype=np.int32)
        self.slot = np.zeros(n_particles, dtype=np.int64)
        self.copies = 0

    @property
    def nbytes(self) -> int:
        """Bytes held by the pool."""
        return int(self.maps.nbytes + self.hit_sum.nbytes + self.hit_n.nbytes)

    def live(self) -> np.ndarray:
        """Distinct slots in use, ascending."""
        return np.unique(self.slot)

    def resample(self, index: np.ndarray) -> None:
        """Particle ℓ becomes a copy of particle ``index[ℓ]``: it shares that map."""
        self.slot = self.slot[index]

    def update(
        self, grid: Grid, scan: Any, poses: np.ndarray, groups: np.ndarray, model: Any
    ) -> None:
        """Integrate ``scan`` into every particle's map at its pose.

        Particles with the same ``groups`` label share their slot and pose and
        keep sharing the updated map; the maps of distinct groups are made
        distinct first, by copying a shared map for all its groups but one.
        """
        labels, first = np.unique(groups, return_index=True)
        g_slot = self.slot[first]
        g_pose = poses[first]
        owners = np.bincount(g_slot, minlength=self.maps.shape[0])
        free = list(np.setdiff1d(np.arange(self.maps.shape[0]), g_slot)[::-1])
        new_slot = g_slot.copy()
        for i, s in enumerate(g_slot):
            if owners[s] > 1:
                # Another group still needs this map as it was: give this group a copy.
                t = free.pop()
                self.maps[t] = self.maps[s]
                self.hit_sum[t] = self.hit_sum[s]
                self.hit_n[t] = self.hit_n[s]
                new_slot[i] = t
                owners[s] -= 1
                self.copies += 1
        integrate_scans(self.maps, new_slot, grid, scan, g_pose, model,
                        hit_sum=self.hit_sum, hit_n=self.hit_n)
        self.slot = new_slot[np.searchsorted(labels, groups)]
