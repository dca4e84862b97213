"""Figures of the mapping results (Fig. 13 of the paper: truth, laser, four reconstructions).

Matplotlib is used through its object-oriented API (``Figure`` with an Agg
canvas), never ``pyplot``: nothing here changes a global backend or opens a
window, so the functions are safe in a server, a test or a notebook.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from seethrough._validation import check_array, check_mask, fail
from seethrough.grid import Grid, as_grid

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["Panel", "laser_image", "plot_panels", "save_figure"]

UNKNOWN_GRAY = 0.5
"""Value (gray) of unknown cells I_u in a laser-only image (0 free = white, 1 obstacle = black)."""


@dataclass(frozen=True)
class Panel:
    """One image of a figure.

    Attributes
    ----------
    title : str
        Panel title (e.g. ``"(e) integrated BCS"``).
    image : ndarray (ny, nx)
        Values in [0, 1] for a map (0 free → white, 1 obstacle → black,
        0.5 unknown → gray), any real values for a coefficient map.
    kind : {"map", "alpha"}
        ``"map"``: gray scale on [0, 1]; ``"alpha"``: a colour scale with a colour bar.
    note : str
        A line under the title (e.g. the misclassified cells).
    """

    title: str
    image: np.ndarray
    kind: str = "map"
    note: str = ""


def laser_image(free: Any, occupied: Any, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Image of a laser partition: 0 in I_f, 1 in I_o, :data:`UNKNOWN_GRAY` in I_u (Fig. 13 b)."""
    f = np.asarray(free)
    shp = tuple(f.shape) if shape is None else tuple(shape)
    f = check_mask("free", free, shp)
    o = check_mask("occupied", occupied, shp)
    if np.any(f & o):
        fail("free, occupied", "disjoint masks", int(np.sum(f & o)))
    img = np.full(shp, UNKNOWN_GRAY)
    img[f] = 0.0
    img[o] = 1.0
    return img


def plot_panels(
    panels: Sequence[Panel],
    grid: Grid | tuple[int, int],
    *,
    ncols: int = 3,
    unknown: Any = None,
    path_xy: Any = None,
    suptitle: str | None = None,
    panel_size: float = 2.9,
) -> Figure:
    """A grid of map panels in world coordinates (metres).

    Parameters
    ----------
    panels : sequence of Panel
        The images, row by row.
    grid : Grid or (ny, nx)
        Their grid (``extent`` of every image).
    ncols : int
        Panels per row.
    unknown : boolean mask (ny, nx), optional
        I_u; its outline is drawn (dashed red) on every panel so that the
        hidden part can be compared at a glance.
    path_xy : array (P, 2), optional
        A route (x, y) drawn on the first ``"map"`` panel whose title starts
        with "(b)" or contains "laser" (the scan route).
    suptitle : str, optional
        Figure title.
    panel_size : float
        Size of one panel, inches.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    g = as_grid(grid)
    if not panels:
        fail("panels", "at least one Panel", panels)
    for i, p in enumerate(panels):
        check_array(f"panels[{i}].image", p.image, shape=g.shape)
    unk = check_mask("unknown", unknown, g.shape) if unknown is not None else None
    route = None if path_xy is None else check_array("path_xy", path_xy, shape=(None, 2))
    ncols = max(1, min(int(ncols), len(panels)))
    nrows = -(-len(panels) // ncols)
    fig = Figure(figsize=(panel_size * ncols, (panel_size + 0.35) * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    ext = g.extent
    view = list(ext)
    if route is not None and route.size:
        # Widen every panel alike so that a route driven outside the grid stays in view.
        pad = 0.5 * g.resolution
        view = [min(ext[0], route[:, 0].min() - pad), max(ext[1], route[:, 0].max() + pad),
                min(ext[2], route[:, 1].min() - pad), max(ext[3], route[:, 1].max() + pad)]
    route_drawn = False
    for ax, p in zip(axes.ravel(), panels, strict=False):
        if p.kind == "alpha":
            im = ax.imshow(p.image, origin="lower", extent=ext, cmap="viridis",
                           interpolation="nearest")
            fig.colorbar(im, ax=ax, shrink=0.8, label="dB/m")
        else:
            ax.imshow(p.image, origin="lower", extent=ext, cmap="gray_r", vmin=0.0, vmax=1.0,
                      interpolation="nearest")
        if unk is not None and unk.any() and not unk.all():
            xs = np.linspace(ext[0], ext[1], g.nx + 1)
            ys = np.linspace(ext[2], ext[3], g.ny + 1)
            xc = 0.5 * (xs[:-1] + xs[1:])
            yc = 0.5 * (ys[:-1] + ys[1:])
            ax.contour(xc, yc, unk.astype(float), levels=[0.5], colors="tab:red",
                       linewidths=0.8, linestyles="dashed")
        if route is not None and not route_drawn and (
            p.title.startswith("(b)") or "laser" in p.title.lower()
        ):
            ax.plot(route[:, 0], route[:, 1], color="tab:blue", lw=0.8)
            route_drawn = True
        ax.set_title(p.title if not p.note else f"{p.title}\n{p.note}", fontsize=9)
        ax.set_xlim(view[0], view[1])
        ax.set_ylim(view[2], view[3])
        ax.tick_params(labelsize=7)
        ax.set_aspect("equal")
    for ax in axes.ravel()[len(panels):]:
        ax.set_axis_off()
    if suptitle:
        fig.suptitle(suptitle, fontsize=10)
    return fig


def save_figure(fig: Figure, path: str | os.PathLike[str], *, dpi: int = 110) -> Path:
    """Write ``fig`` to ``path`` (format from the suffix) with the Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    path = Path(path)
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=dpi)
    return path
