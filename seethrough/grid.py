"""The workspace grid W (Sec. II of the paper).

Cells are squares of side ``resolution`` metres.  ``origin`` is the world
position of the lower-left corner of cell (0, 0).  x grows with the column
index ``ix`` and y with the row index ``iy``; the flat index of a cell is
``k = iy * nx + ix`` (row-major, as in a ROS ``nav_msgs/OccupancyGrid``).
Every map array is shaped ``(ny, nx)``, so ``map[iy, ix]`` is cell
``(iy, ix)`` and ``map.ravel()[k]`` is cell ``k``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from seethrough._validation import check_array, check_scalar, check_shape, fail


@dataclass(frozen=True, init=False)
class Grid:
    """A regular 2-D grid of square cells.

    Parameters
    ----------
    shape : tuple of int
        ``(ny, nx)``: number of rows (along y) and columns (along x).
    resolution : float, default 1.0
        Side of a cell in metres.
    origin : tuple of float, default (0.0, 0.0)
        World ``(x, y)`` of the lower-left corner of cell (0, 0), metres.

    Examples
    --------
    >>> g = Grid(shape=(2, 3), resolution=0.5, origin=(1.0, 0.0))
    >>> g.n
    6
    >>> g.centers()[:2]
    array([[1.25, 0.25],
           [1.75, 0.25]])
    >>> g.world_to_cell([[1.9, 0.6]])
    (array([1]), array([1]))
    """

    shape: tuple[int, int]
    resolution: float
    origin: tuple[float, float]

    def __init__(
        self,
        shape: tuple[int, int],
        resolution: float = 1.0,
        origin: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        ny, nx = check_shape("shape", shape)
        res = check_scalar("resolution", resolution, low=0.0, low_inclusive=False)
        org = check_array("origin", origin, shape=(2,))
        object.__setattr__(self, "shape", (ny, nx))
        object.__setattr__(self, "resolution", res)
        object.__setattr__(self, "origin", (float(org[0]), float(org[1])))

    @property
    def ny(self) -> int:
        """Number of rows (cells along y)."""
        return self.shape[0]

    @property
    def nx(self) -> int:
        """Number of columns (cells along x)."""
        return self.shape[1]

    @property
    def n(self) -> int:
        """Number of cells, ``ny * nx``."""
        return self.shape[0] * self.shape[1]

    @property
    def width(self) -> float:
        """Extent along x in metres."""
        return self.nx * self.resolution

    @property
    def height(self) -> float:
        """Extent along y in metres."""
        return self.ny * self.resolution

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(xmin, xmax, ymin, ymax)`` in metres (matplotlib's ``extent``)."""
        x0, y0 = self.origin
        return (x0, x0 + self.width, y0, y0 + self.height)

    def centers(self) -> np.ndarray:
        """Cell centres ξ_cm,k as an ``(n, 2)`` array of ``(x, y)``, in cell order k."""
        iy, ix = np.divmod(np.arange(self.n), self.nx)
        return np.column_stack(self.cell_to_world(iy, ix))

    def cell_to_world(self, iy: Any, ix: Any) -> tuple[np.ndarray, np.ndarray]:
        """World ``(x, y)`` of the centres of cells ``(iy, ix)``."""
        x = self.origin[0] + (np.asarray(ix, dtype=float) + 0.5) * self.resolution
        y = self.origin[1] + (np.asarray(iy, dtype=float) + 0.5) * self.resolution
        return x, y

    def world_to_cell(self, points: Any) -> tuple[np.ndarray, np.ndarray]:
        """Row and column ``(iy, ix)`` of the cells holding ``points`` (``(m, 2)`` x, y).

        A point on an edge between cells belongs to the cell above / to the
        right of it (floor rule).  Points outside the grid get indices
        outside ``[0, ny) x [0, nx)``; test them with :meth:`contains`.
        """
        pts = check_array("points", points, shape=(None, 2))
        ix = np.floor((pts[:, 0] - self.origin[0]) / self.resolution).astype(np.int64)
        iy = np.floor((pts[:, 1] - self.origin[1]) / self.resolution).astype(np.int64)
        return iy, ix

    def contains(self, points: Any) -> np.ndarray:
        """Boolean mask of the points inside the grid's closed rectangle."""
        pts = check_array("points", points, shape=(None, 2))
        xmin, xmax, ymin, ymax = self.extent
        return (
            (pts[:, 0] >= xmin) & (pts[:, 0] <= xmax) & (pts[:, 1] >= ymin) & (pts[:, 1] <= ymax)
        )

    def flat_index(self, iy: Any, ix: Any) -> np.ndarray:
        """Flat cell index ``k = iy * nx + ix``."""
        return np.asarray(iy) * self.nx + np.asarray(ix)


def as_grid(grid: Any, name: str = "grid") -> Grid:
    """Accept a :class:`Grid` or an ``(ny, nx)`` shape (unit cells at the origin)."""
    if isinstance(grid, Grid):
        return grid
    if isinstance(grid, tuple | list) and len(grid) == 2:
        try:
            return Grid(shape=tuple(grid))
        except ValueError:
            pass
    fail(name, "a seethrough.Grid or a (ny, nx) shape", grid)
    raise AssertionError  # unreachable; keeps type checkers happy
