"""Where the robots measure: admissible positions, random and coordinated pairs.

Sec. VI of the paper compares two ways of choosing TX/RX positions outside
the structure:

* **random** (Fig. 3 right): TX and RX at random positions of a route that
  surrounds the map, the set P of admissible positions (Sec. VII:
  ``card(P) = 256`` evenly spaced on the square around a 64 × 64 map).  Both
  ends never lie on the same side of the route (Sec. VIII, footnote 7):
  such a ray runs along the route and sees nothing of the map.
* **coordinated** (Fig. 3 left): the two robots move in parallel on either
  side of the map along a route at angle θ, so that the rays are parallel
  to each other and perpendicular to the route.  Angles are added in an
  order that keeps their spread as uniform as possible while keeping the
  earlier ones (:func:`coordinated_angles`).

The sampling rate is the number of measurements divided by the number of
cells, in percent (:func:`n_measurements`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from seethrough._validation import check_array, check_choice, check_rng, check_scalar, fail
from seethrough.defaults import N_POSITIONS
from seethrough.grid import Grid, as_grid

__all__ = [
    "BOTTOM",
    "LEFT",
    "RIGHT",
    "SIDE_NAMES",
    "STRATEGIES",
    "TOP",
    "Route",
    "coordinated_angles",
    "coordinated_pairs",
    "n_admissible_pairs",
    "n_measurements",
    "random_pair_indices",
    "random_pairs",
    "sample",
    "square_route",
]

BOTTOM, RIGHT, TOP, LEFT = 0, 1, 2, 3
SIDE_NAMES = ("bottom", "right", "top", "left")
"""Side labels of a :class:`Route`, by value 0..3."""
STRATEGIES = ("random", "coordinated")


@dataclass(frozen=True, eq=False)
class Route:
    """The admissible positions P around a map and the side each lies on.

    Attributes
    ----------
    positions : numpy.ndarray, shape (P, 2)
        ``(x, y)`` of each admissible position, metres.
    side : numpy.ndarray of int, shape (P,)
        Side of each position: 0 bottom, 1 right, 2 top, 3 left
        (:data:`SIDE_NAMES`).  Two positions with the same label are on the
        same side; random pairs never join them.
    """

    positions: np.ndarray
    side: np.ndarray

    def __post_init__(self) -> None:
        pos = check_array("positions", self.positions, shape=(None, 2))
        side = np.asarray(self.side)
        if side.shape != (pos.shape[0],) or (side.size and side.dtype.kind not in "iu"):
            fail("side", f"an integer vector of length {pos.shape[0]}", side)
        if side.size and (side.min() < 0 or side.max() > 3):
            fail("side", "labels in 0..3 (bottom, right, top, left)", side)
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "side", side.astype(np.int64))

    def __len__(self) -> int:
        return int(self.positions.shape[0])


def _margin(grid: Grid, margin: Any) -> float:
    if margin is None:
        return grid.resolution
    return check_scalar("margin", margin, low=0.0, low_inclusive=False)


def square_route(
    grid: Any, *, margin: float | None = None, n_positions: int = N_POSITIONS
) -> Route:
    """Admissible positions evenly spaced on the rectangle around the grid (Sec. VII).

    The route is the rectangle ``[xmin − margin, xmax + margin] × [ymin −
    margin, ymax + margin]`` (a square for a square grid), walked
    counter-clockwise from its lower-left corner: bottom (left to right),
    right (upward), top (right to left), left (downward).  With perimeter
    L, position k lies at arc length ``(k + ½) L / n_positions``; the
    half-step offset keeps positions off the corners whenever the number of
    positions per side comes out whole (e.g. 256 positions on a square:
    64 per side).  Should a position fall exactly on a corner, it belongs to
    the side that starts there (each side owns its first corner in the
    counter-clockwise walk, so the lower-right corner is on the right side).

    Parameters
    ----------
    grid : Grid or (ny, nx)
        The map's grid.
    margin : float, optional
        Distance of the route outside the grid, metres; default one cell.
    n_positions : int, default :data:`seethrough.defaults.N_POSITIONS` (256)
        card(P).

    Returns
    -------
    Route
    """
    grid = as_grid(grid)
    margin = _margin(grid, margin)
    p = int(check_scalar("n_positions", n_positions, low=4, integer=True))
    xmin, xmax, ymin, ymax = grid.extent
    x0, x1, y0, y1 = xmin - margin, xmax + margin, ymin - margin, ymax + margin
    w, h = x1 - x0, y1 - y0
    bounds = np.array([0.0, w, w + h, 2 * w + h, 2 * (w + h)])
    s = (np.arange(p) + 0.5) * bounds[-1] / p
    side = np.clip(np.searchsorted(bounds, s, side="right") - 1, 0, 3)
    t = s - bounds[side]
    x = np.select([side == BOTTOM, side == RIGHT, side == TOP], [x0 + t, x1, x1 - t], x0)
    y = np.select([side == BOTTOM, side == RIGHT, side == TOP], [y0, y0 + t, y1], y1 - t)
    return Route(positions=np.column_stack([x, y]), side=side)


def n_admissible_pairs(route: Route) -> int:
    """Number of unordered position pairs of ``route`` on different sides."""
    counts = np.bincount(route.side, minlength=4)
    p = len(route)
    return int((p * p - int(np.sum(counts**2))) // 2)


def random_pair_indices(
    route: Route, m: int, *, seed: Any = None, replace: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(i, j)`` into ``route.positions`` of m random TX/RX pairs.

    Each pair joins positions on different sides (footnote 7).  Without
    replacement (the default) the m links are distinct as unordered pairs,
    drawn uniformly among the admissible ones; the TX end of each link is
    then picked by a fair coin.  With ``replace=True`` each pair is an
    independent uniform draw among the admissible ordered pairs.

    Raises
    ------
    ValueError
        If ``m`` exceeds the number of admissible links without replacement.
    """
    if not isinstance(route, Route):
        fail("route", "a seethrough.sampling.Route", route)
    m = int(check_scalar("m", m, low=0, integer=True))
    rng = check_rng(seed)
    total = n_admissible_pairs(route)
    if m and total == 0:
        fail("route", "positions on at least two different sides", route.side)
    if not replace and m > total:
        fail("m", f"at most {total} distinct admissible TX/RX links of this route", m)
    p = len(route)
    side = route.side
    if not replace and p * (p - 1) // 2 <= 4_000_000:
        # Enumerate the admissible links once and draw without replacement.
        i, j = np.triu_indices(p, k=1)
        keep = side[i] != side[j]
        i, j = i[keep], j[keep]
        pick = rng.choice(i.shape[0], size=m, replace=False)
        i, j = i[pick], j[pick]
    else:
        # Rejection sampling for routes too long to enumerate (or with replacement).
        i = np.empty(0, dtype=np.int64)
        j = np.empty(0, dtype=np.int64)
        while i.shape[0] < m:
            need = m - i.shape[0]
            a = rng.integers(0, p, size=2 * need + 16)
            b = rng.integers(0, p, size=2 * need + 16)
            ok = side[a] != side[b]
            a, b = a[ok], b[ok]
            ci, cj = np.concatenate([i, a]), np.concatenate([j, b])
            if not replace:
                # Keep the first draw of every link; earlier links stay in place.
                key = np.minimum(ci, cj) * p + np.maximum(ci, cj)
                first = np.sort(np.unique(key, return_index=True)[1])
                ci, cj = ci[first], cj[first]
            i, j = ci[:m], cj[:m]
    flip = rng.random(m) < 0.5
    return np.where(flip, j, i), np.where(flip, i, j)


def random_pairs(
    route: Route, m: int, *, seed: Any = None, replace: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """m random TX/RX position pairs from a route, never both on one side (Sec. VI).

    Parameters
    ----------
    route : Route
        Admissible positions P (e.g. :func:`square_route`).
    m : int
        Number of measurements.
    seed : int, numpy.random.Generator or None
        The same seed gives the same pairs.
    replace : bool, default False
        Allow the same link more than once (see :func:`random_pair_indices`).

    Returns
    -------
    (tx, rx) : numpy.ndarray, each shape (m, 2)
    """
    i, j = random_pair_indices(route, m, seed=seed, replace=replace)
    return route.positions[i].copy(), route.positions[j].copy()


def coordinated_angles(count: int) -> np.ndarray:
    """The first ``count`` route angles, degrees in [0, 180), in the order they are added.

    The angles follow the base-2 van der Corput sequence scaled to 180°:
    0, 90, 45, 135, 22.5, 112.5, 67.5, 157.5, ...  Every new angle bisects
    one of the largest gaps left by the earlier ones, which are kept, so
    the spread stays as uniform as possible (Sec. VI); the first 2ᵏ angles
    are exactly the multiples of 180°/2ᵏ.

    Examples
    --------
    >>> coordinated_angles(4)
    array([  0.,  90.,  45., 135.])
    """
    count = int(check_scalar("count", count, low=0, integer=True))
    k = np.arange(count, dtype=np.int64)
    value = np.zeros(count)
    scale = 0.5
    while np.any(k):
        value += (k & 1) * scale
        k >>= 1
        scale /= 2
    return 180.0 * value


def _sweep(grid: Grid, theta_deg: float, n_rays: int, margin: float) -> tuple[np.ndarray, ...]:
    """n_rays parallel rays at route angle θ, offsets evenly across the grid's projection."""
    th = np.deg2rad(theta_deg)
    u = np.array([np.cos(th), np.sin(th)])  # route direction
    v = np.array([-np.sin(th), np.cos(th)])  # ray direction, perpendicular to the route
    xmin, xmax, ymin, ymax = grid.extent
    centre = np.array([(xmin + xmax) / 2, (ymin + ymax) / 2])
    w, h = grid.width, grid.height
    half_u = 0.5 * (w * abs(u[0]) + h * abs(u[1]))  # half the projection on the route
    half_v = 0.5 * (w * abs(v[0]) + h * abs(v[1]))  # half the projection on the rays
    offsets = -half_u + (np.arange(n_rays) + 0.5) * (2 * half_u / n_rays)
    foot = centre + offsets[:, None] * u
    reach = half_v + margin
    return foot - reach * v, foot + reach * v


def _full_sweep(grid: Grid, theta_deg: float) -> int:
    """Rays of one full sweep: about one per cell across the projection (nx at 0°, ny at 90°)."""
    th = np.deg2rad(theta_deg)
    span = grid.width * abs(np.cos(th)) + grid.height * abs(np.sin(th))
    return max(1, int(np.round(span / grid.resolution)))


def coordinated_pairs(
    grid: Any,
    m: int,
    *,
    margin: float | None = None,
    n_angles: int | None = None,
    angles: Any = None,
) -> tuple[np.ndarray, np.ndarray]:
    """m coordinated TX/RX pairs: parallel sweeps at successive angles (Sec. VI, Fig. 3 left).

    At route angle θ the robots move along direction ``u = (cos θ, sin θ)``
    on either side of the map and every ray points along ``v = (−sin θ,
    cos θ)``, perpendicular to the route.  The rays of one angle are
    parallel, their offsets along u evenly spaced (midpoint rule) across
    the projection of the grid on u, and each ray runs across the whole
    grid: its ends lie ``margin`` outside the grid's projection on v, TX on
    the −v side and RX on the +v side.  At 0° the rays are vertical, one
    through the centre of each column, from ``ymin − margin`` to ``ymax +
    margin``; at 90° they are horizontal, one per row.

    How m is split across angles:

    * default: angles are taken in the order of :func:`coordinated_angles`
      and each gets one full sweep, ``round(span / resolution)`` rays where
      span is the width of the grid's projection on u (nx at 0°, ny at 90°,
      about one ray per cell across), until m is reached; the last angle
      gets the rest, spread evenly across the whole projection;
    * ``n_angles`` given: exactly that many angles, m split as evenly as
      possible (the first ``m mod n_angles`` angles get one ray more);
    * ``angles`` given (degrees): those angles in that order, m split as
      with ``n_angles``.

    Parameters
    ----------
    grid : Grid or (ny, nx)
        The map's grid.
    m : int
        Number of measurements.
    margin : float, optional
        Distance of the ray ends outside the grid, metres; default one cell.
    n_angles : int, optional
        Number of angles (see above).
    angles : array_like of float, optional
        Explicit route angles in degrees (see above); excludes ``n_angles``.

    Returns
    -------
    (tx, rx) : numpy.ndarray, each shape (m, 2)
        In sweep order: all rays of the first angle, then the next angle's.
    """
    grid = as_grid(grid)
    margin = _margin(grid, margin)
    m = int(check_scalar("m", m, low=0, integer=True))
    if angles is not None and n_angles is not None:
        fail("angles", "None when n_angles is given (choose one)", angles)
    if angles is not None:
        theta = check_array("angles", angles, ndim=1)
        if theta.size == 0:
            fail("angles", "at least one angle", theta)
    elif n_angles is not None:
        theta = coordinated_angles(int(check_scalar("n_angles", n_angles, low=1, integer=True)))
    else:
        theta = None
    if theta is not None:
        base, extra = divmod(m, theta.shape[0])
        counts = [base + (k < extra) for k in range(theta.shape[0])]
    else:
        counts, used = [], 0
        k = 0
        while used < m:
            full = _full_sweep(grid, coordinated_angles(k + 1)[-1])
            counts.append(min(full, m - used))
            used += counts[-1]
            k += 1
        theta = coordinated_angles(len(counts))
    tx_parts, rx_parts = [np.empty((0, 2))], [np.empty((0, 2))]
    for angle, count in zip(theta, counts, strict=True):
        if count:
            a, b = _sweep(grid, float(angle), int(count), margin)
            tx_parts.append(a)
            rx_parts.append(b)
    return np.concatenate(tx_parts), np.concatenate(rx_parts)


def n_measurements(grid_or_n: Any, rate: float) -> int:
    """Number of measurements for a sampling rate: ``round(rate / 100 × n)``.

    The paper's sampling rate is the number of wireless measurements divided
    by the number of cells of the map, in percent (Sec. VI).  Halves round
    up.

    Parameters
    ----------
    grid_or_n : Grid, (ny, nx) or int
        The grid, its shape, or the number of cells n.
    rate : float
        Sampling rate in percent (≥ 0; may exceed 100).

    Examples
    --------
    >>> n_measurements((64, 64), 15)
    614
    """
    if isinstance(grid_or_n, int | np.integer) and not isinstance(grid_or_n, bool):
        n = int(check_scalar("grid_or_n", grid_or_n, low=1, integer=True))
    else:
        n = as_grid(grid_or_n, "grid_or_n").n
    rate = check_scalar("rate", rate, low=0.0)
    return int(np.floor(rate / 100.0 * n + 0.5))


def sample(
    grid: Any,
    strategy: str,
    *,
    rate: float | None = None,
    m: int | None = None,
    seed: Any = None,
    route: Route | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """TX/RX positions for a sampling strategy, from a count or a rate.

    Parameters
    ----------
    grid : Grid or (ny, nx)
        The map's grid.
    strategy : {"random", "coordinated"}
        :func:`random_pairs` on ``route`` or :func:`coordinated_pairs`.
    rate : float, optional
        Sampling rate in percent (:func:`n_measurements`).
    m : int, optional
        Number of measurements.  Exactly one of ``rate`` and ``m``.
    seed : int, numpy.random.Generator or None
        For ``"random"``; coordinated measurements are deterministic and
        ignore it.
    route : Route, optional
        Admissible positions for ``"random"``; default
        ``square_route(grid)``.  Not allowed with ``"coordinated"``.

    Returns
    -------
    (tx, rx) : numpy.ndarray, each shape (m, 2)
    """
    grid = as_grid(grid)
    strategy = check_choice("strategy", strategy, STRATEGIES)
    if (rate is None) == (m is None):
        fail("rate, m", "exactly one of rate and m", {"rate": rate, "m": m})
    count = n_measurements(grid, rate) if rate is not None else m
    if strategy == "random":
        return random_pairs(route if route is not None else square_route(grid), count, seed=seed)
    if route is not None:
        fail("route", "None with strategy 'coordinated' (its routes follow the angles)", route)
    return coordinated_pairs(grid, count)
