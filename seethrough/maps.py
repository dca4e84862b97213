"""Binary obstacle maps: built-in test maps and map files.

A map is a ``uint8`` array shaped ``(ny, nx)`` with 1 for an obstacle cell
and 0 for a free one; row 0 is the bottom of the map (smallest y), as for
:class:`seethrough.grid.Grid`.

Built-in maps (:data:`BUILTIN_MAPS`) are drawn in fractional coordinates
``(u, v) ∈ [0, 1]²`` (u along x, v along y), so they exist at any shape; a
rectangle ``[u0, u1) × [v0, v1)`` covers columns ``round(u0·nx) ..
round(u1·nx) − 1`` (at least one) and likewise for rows:

``"fig13"``
    an approximation of the structure of Fig. 12 / Fig. 13(a) of the paper:
    a closed rectangular structure (outer walls from 1/16 to 15/16 of each
    side, walls 1/16 thick) with an entrance gap in the bottom wall near
    the lower-right corner; inside, an L-shaped inner wall closes off the
    upper-left room, which holds a block.  A laser outside sees the outer
    walls and, through the entrance, the hall and the near faces of the L;
    the back of the L and the block are hidden (the upper-left room is not
    connected to the outside at all).
``"room"``
    a square room (walls 1/16 thick) with a door in the left wall and a
    pillar inside.
``"two_blocks"``
    two solid rectangles of different sizes.
``"cross"``
    a plus-shaped solid in the middle.
``"ring"``
    an elliptical ring (a circle on a square grid), 1/8 of the side thick.

:func:`sample_maps` gives the maps used a priori to estimate ζ (Eq. 12):
every built-in map but ``fig13``, plus an L-shaped wall.

Files (:func:`load_map`): ``.npy`` arrays in map orientation, ``.png`` and
``.pgm`` images (dark = obstacle).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from seethrough._validation import check_choice, check_shape, fail

__all__ = [
    "BUILTIN_MAPS",
    "builtin_map",
    "load_map",
    "map_from_spec",
    "sample_maps",
]

BUILTIN_MAPS = ("fig13", "room", "two_blocks", "cross", "ring")
"""Names accepted by :func:`builtin_map`."""

_IMAGE_THRESHOLD = 0.5


def _check_shape(shape: Any) -> tuple[int, int]:
    return check_shape("shape", shape)


class _Canvas:
    """A map being drawn in fractional coordinates."""

    def __init__(self, shape: tuple[int, int]) -> None:
        self.ny, self.nx = shape
        self.x = np.zeros(shape, dtype=np.uint8)

    def _span(self, f0: float, f1: float, n: int) -> slice:
        i0 = min(int(round(f0 * n)), n - 1)
        i1 = max(int(round(f1 * n)), i0 + 1)
        return slice(i0, min(i1, n))

    def rect(self, u0: float, u1: float, v0: float, v1: float, value: int = 1) -> None:
        self.x[self._span(v0, v1, self.ny), self._span(u0, u1, self.nx)] = value

    def frame(self, lo: float, hi: float, t: float) -> None:
        """Walls of thickness t on the boundary of the square [lo, hi]²."""
        self.rect(lo, hi, lo, lo + t)
        self.rect(lo, hi, hi - t, hi)
        self.rect(lo, lo + t, lo, hi)
        self.rect(hi - t, hi, lo, hi)

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        u = (np.arange(self.nx) + 0.5) / self.nx
        v = (np.arange(self.ny) + 0.5) / self.ny
        return np.meshgrid(u, v)


def _fig13(c: _Canvas) -> None:
    t = 1 / 16
    c.frame(1 / 16, 15 / 16, t)
    c.rect(10 / 16, 13 / 16, 1 / 16, 2 / 16, value=0)  # entrance, lower right
    # L-shaped inner wall joined to the left and top walls: closes the upper-left room.
    c.rect(2 / 16, 10 / 16, 8 / 16, 9 / 16)
    c.rect(9 / 16, 10 / 16, 8 / 16, 14 / 16)
    c.rect(4 / 16, 6 / 16, 10.5 / 16, 12.5 / 16)  # block inside the hidden room


def _room(c: _Canvas) -> None:
    c.frame(2 / 16, 14 / 16, 1 / 16)
    c.rect(2 / 16, 3 / 16, 7 / 16, 9 / 16, value=0)  # door, left wall
    c.rect(9 / 16, 11 / 16, 9 / 16, 11 / 16)  # pillar


def _two_blocks(c: _Canvas) -> None:
    c.rect(3 / 16, 7 / 16, 3 / 16, 9 / 16)
    c.rect(9 / 16, 13 / 16, 10 / 16, 13 / 16)


def _cross(c: _Canvas) -> None:
    c.rect(7 / 16, 9 / 16, 3 / 16, 13 / 16)
    c.rect(3 / 16, 13 / 16, 7 / 16, 9 / 16)


def _ring(c: _Canvas) -> None:
    u, v = c.centres()
    r = np.hypot(u - 0.5, v - 0.5)
    c.x[(r >= 0.25) & (r < 0.375)] = 1


def _l_wall(c: _Canvas) -> None:
    c.rect(3 / 16, 5 / 16, 3 / 16, 13 / 16)
    c.rect(3 / 16, 12 / 16, 3 / 16, 5 / 16)


_DRAW = {
    "fig13": _fig13,
    "room": _room,
    "two_blocks": _two_blocks,
    "cross": _cross,
    "ring": _ring,
}


def builtin_map(name: str = "fig13", shape: tuple[int, int] = (64, 64)) -> np.ndarray:
    """A built-in binary map (see the module docstring for each).

    Parameters
    ----------
    name : str, default "fig13"
        One of :data:`BUILTIN_MAPS`.
    shape : (ny, nx), default (64, 64)
        Grid shape (the paper's simulations use 64 × 64).

    Returns
    -------
    numpy.ndarray of uint8, shape (ny, nx)
        1 = obstacle, row 0 = bottom.
    """
    name = check_choice("name", name, BUILTIN_MAPS)
    canvas = _Canvas(_check_shape(shape))
    _DRAW[name](canvas)
    return canvas.x


def sample_maps(shape: tuple[int, int] = (64, 64)) -> list[np.ndarray]:
    """Maps for estimating ζ a priori (Sec. IV-A, Eq. 12), all different from ``fig13``.

    Returns ``room``, ``two_blocks``, ``cross``, ``ring`` and an L-shaped
    wall, each shaped ``shape``.
    """
    maps = [builtin_map(name, shape) for name in BUILTIN_MAPS if name != "fig13"]
    canvas = _Canvas(_check_shape(shape))
    _l_wall(canvas)
    return [*maps, canvas.x]


# --- files ------------------------------------------------------------------------------


def _binary_from_intensity(img: np.ndarray, path: Path) -> np.ndarray:
    """Dark (intensity < 0.5 of full scale) is an obstacle; image row 0 is the top."""
    if img.ndim != 2 or img.size == 0:
        msg = f"{path}: expected a 2-D image, got an array of shape {img.shape}"
        raise ValueError(msg)
    return np.ascontiguousarray((img < _IMAGE_THRESHOLD)[::-1]).astype(np.uint8)


def _read_png(path: Path) -> np.ndarray:
    import matplotlib.image as mpimg

    try:
        img = np.asarray(mpimg.imread(path), dtype=float)
    except Exception as exc:  # PIL raises many types for a bad file
        msg = f"{path}: cannot read the PNG image ({exc})"
        raise ValueError(msg) from None
    if img.ndim == 3:
        if img.shape[2] not in (1, 2, 3, 4):
            msg = f"{path}: expected a gray or RGB(A) image, got {img.shape[2]} channels"
            raise ValueError(msg)
        # Gray (+alpha) or RGB(+alpha); the alpha channel is ignored.
        img = img[..., 0] if img.shape[2] <= 2 else img[..., :3] @ [0.299, 0.587, 0.114]
    if img.dtype.kind in "iu" or img.max(initial=0) > 1.0:
        img = img / 255.0
    return _binary_from_intensity(img, path)


def _pgm_tokens(data: bytes, count: int, path: Path) -> tuple[list[int], int]:
    """The first ``count`` header integers of a PGM and the offset just after the last."""
    tokens: list[int] = []
    pos = 2
    while len(tokens) < count:
        while pos < len(data) and data[pos : pos + 1].isspace():
            pos += 1
        if pos < len(data) and data[pos : pos + 1] == b"#":
            while pos < len(data) and data[pos : pos + 1] not in (b"\n", b"\r"):
                pos += 1
            continue
        start = pos
        while pos < len(data) and not data[pos : pos + 1].isspace() and data[pos] != ord("#"):
            pos += 1
        if start == pos:
            msg = f"{path}: truncated PGM header (expected width, height and maxval)"
            raise ValueError(msg)
        word = data[start:pos]
        if not word.isdigit():
            msg = f"{path}: expected a whole number in the PGM header, got {word!r}"
            raise ValueError(msg)
        tokens.append(int(word))
    return tokens, pos


def _read_pgm(path: Path) -> np.ndarray:
    data = path.read_bytes()
    magic = data[:2]
    if magic not in (b"P2", b"P5"):
        msg = f"{path}: expected a PGM file starting with P2 or P5, got {magic!r}"
        raise ValueError(msg)
    (width, height, maxval), pos = _pgm_tokens(data, 3, path)
    if width < 1 or height < 1 or not 1 <= maxval <= 65535:
        msg = (
            f"{path}: expected width, height >= 1 and 1 <= maxval <= 65535, "
            f"got {width}, {height}, {maxval}"
        )
        raise ValueError(msg)
    n = width * height
    if magic == b"P5":
        # Exactly one whitespace byte separates maxval from the raster.
        raster = data[pos + 1 :]
        dtype = np.dtype(">u2") if maxval > 255 else np.dtype(np.uint8)
        if len(raster) < n * dtype.itemsize:
            msg = (
                f"{path}: expected {n} pixels ({width} x {height}), "
                f"got {len(raster) // dtype.itemsize}"
            )
            raise ValueError(msg)
        values = np.frombuffer(raster, dtype=dtype, count=n).astype(float)
    else:
        body = b"\n".join(line.split(b"#", 1)[0] for line in data[pos:].splitlines())
        words = body.split()
        if len(words) < n:
            msg = f"{path}: expected {n} pixels ({width} x {height}), got {len(words)}"
            raise ValueError(msg)
        try:
            values = np.array([int(w) for w in words[:n]], dtype=float)
        except ValueError:
            msg = f"{path}: expected whole-number pixel values in the P2 raster"
            raise ValueError(msg) from None
    if values.max(initial=0) > maxval:
        msg = f"{path}: expected pixel values <= maxval {maxval}, got {values.max():g}"
        raise ValueError(msg)
    return _binary_from_intensity(values.reshape(height, width) / maxval, path)


def _read_npy(path: Path) -> np.ndarray:
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as exc:
        msg = f"{path}: cannot read the .npy array ({exc})"
        raise ValueError(msg) from None
    if arr.ndim != 2 or arr.size == 0:
        msg = f"{path}: expected a 2-D map array, got shape {arr.shape}"
        raise ValueError(msg)
    if arr.dtype != bool:
        if arr.dtype.kind not in "biuf" or not np.isin(arr, (0, 1)).all():
            msg = f"{path}: expected values 0/1 or bool, got dtype {arr.dtype}"
            if arr.dtype.kind in "biuf":
                extra = np.setdiff1d(np.unique(arr[np.isfinite(arr)]), (0, 1))[:3]
                msg += f" with values such as {extra.tolist()}"
            raise ValueError(msg)
    return arr.astype(np.uint8)


def load_map(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a binary map from a file.

    Formats, by file suffix (case-insensitive):

    ``.npy``
        a 2-D array of 0/1 (any integer or float type) or bool, already in
        map orientation (row 0 = bottom);
    ``.png``
        an image read with matplotlib; RGB is turned into gray with the
        Rec. 601 weights, alpha is ignored;
    ``.pgm``
        a plain (P2) or raw (P5) portable graymap, 8 or 16 bit.

    For images, a pixel darker than half of full scale is an obstacle
    (threshold 0.5), and since an image's row 0 is its TOP, rows are flipped
    so that the map's row 0 is the bottom (the image looks like the map
    drawn with y up).

    Returns
    -------
    numpy.ndarray of uint8, shape (ny, nx)

    Raises
    ------
    FileNotFoundError
        If the file does not exist.
    ValueError
        For an unknown suffix or a bad file (the message names the file).
    """
    path = Path(path)
    if not path.is_file():
        msg = f"{path}: map file not found"
        raise FileNotFoundError(msg)
    suffix = path.suffix.lower()
    readers = {".npy": _read_npy, ".png": _read_png, ".pgm": _read_pgm}
    if suffix not in readers:
        msg = f"{path}: expected a map file ending in .npy, .png or .pgm, got {suffix or 'none'!r}"
        raise ValueError(msg)
    return readers[suffix](path)


def map_from_spec(spec: str | os.PathLike[str], shape: tuple[int, int] = (64, 64)) -> np.ndarray:
    """A built-in map by name (drawn at ``shape``) or a map file (its own shape).

    Used by the command line: ``--map fig13`` or ``--map walls.png``.
    """
    text = os.fspath(spec)
    if text in BUILTIN_MAPS:
        return builtin_map(text, shape)
    path = Path(text)
    if path.suffix.lower() in (".npy", ".png", ".pgm") or path.exists():
        return load_map(path)
    fail("map", f"a built-in map ({', '.join(BUILTIN_MAPS)}) or a .npy/.png/.pgm file", text)
    raise AssertionError  # unreachable
