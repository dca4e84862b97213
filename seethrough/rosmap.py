"""ROS occupancy maps in and out: map_server YAML + image, and ``nav_msgs/OccupancyGrid``.

Occupancy values follow ``nav_msgs/OccupancyGrid``: an ``int8`` per cell, ``-1``
unknown, ``0`` free … ``100`` occupied (a percentage).  Arrays are shaped
``(ny, nx)`` with row ``iy`` along y, as everywhere in seethrough, so cell
``(0, 0)`` is the map's lower-left corner; an image's *top* row is the map's last
row (``ny - 1``), as map_server does.

The map_server YAML fields and their meaning are those of nav2's ``map_io``:

``image``
    Image file, relative to the YAML file's folder unless absolute.  PGM (P2 or P5,
    8 or 16 bit, read here) or any image Pillow reads (PNG, BMP, ...).
``resolution``
    Metres per cell.
``origin``
    ``[x, y, yaw]``: world pose of the lower-left pixel's lower-left corner.  The
    grids of seethrough are axis-aligned, so ``yaw`` must be 0 (|yaw| ≤ 1e-9);
    another yaw is refused with a ``ValueError`` rather than silently ignored.
``negate``
    0 / 1: if 1, dark pixels are free and light pixels occupied.
``occupied_thresh``, ``free_thresh``
    Thresholds on ``occ = 1 - shade`` (``occ = shade`` if negated), where ``shade``
    is the pixel's brightness in [0, 1]: the mean of its R, G, B channels (a gray
    pixel counts three times), divided by the largest value.  In trinary mode an
    image with an alpha channel also averages in its alpha (map_server's legacy
    behaviour): ``shade = (R + G + B + A) / 4``.
``mode`` (optional, default ``trinary``)
    ``trinary``: ``occ > occupied_thresh`` → 100, ``occ < free_thresh`` → 0, else −1.
    ``scale``: a pixel that is not fully opaque → −1; otherwise as trinary outside
    the thresholds and ``rint((occ - free) / (occupied - free) * 100)`` between them.
    ``raw``: the pixel value itself, ``round(shade * 255)``, is the occupancy if it
    lies in 0..100, else −1 (``negate`` is ignored).

Writing follows nav2's ``map_saver``: trinary pixels are 254 (free, value ≤
``rint(100·free_thresh)``), 0 (occupied, value ≥ ``rint(100·occupied_thresh)``) and
205 (unknown or in between); scale pixels are ``(100 - value)/100`` gray with
unknown transparent (so scale maps are written as PNG); raw pixels are the value
itself, 255 for unknown.  Trinary maps round-trip values −1 / 0 / 100 and raw maps
round-trip every value.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from seethrough._validation import check_array, check_choice, check_scalar, fail
from seethrough.grid import Grid, as_grid
from seethrough.outputs import atomic_file

__all__ = [
    "MODES",
    "read_ros_map",
    "write_ros_map",
    "read_image",
    "read_occupancy_grid",
    "to_occupancy_grid",
    "check_occupancy",
    "occupancy_to_log_odds",
    "log_odds_to_occupancy",
    "LOG_ODDS_CLAMP",
]

MODES = ("trinary", "scale", "raw")
"""map_server's image interpretation modes."""

FREE_THRESH = 0.196
"""free_thresh written by default (ROS map_saver's): the unknown gray 205 reads back as −1."""
OCCUPIED_THRESH = 0.65
"""occupied_thresh written by default (map_saver's)."""
LOG_ODDS_CLAMP = math.log(999.0)
"""Default |ψ| bound when converting occupancy to log-odds: logit(0.999) ≈ 6.91, so that
occupancy 0 and 100 map to finite ψ that convert back to 0 and 100."""

UNKNOWN = -1
FREE = 0
OCCUPIED = 100

_REQUIRED = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh")


# --------------------------------------------------------------------------------------
# Images
# --------------------------------------------------------------------------------------


def _pgm_tokens(data: bytes, path: Path, count: int) -> tuple[list[bytes], int]:
    """The first ``count`` whitespace-separated header tokens (skipping # comments)."""
    tokens: list[bytes] = []
    i, n = 0, len(data)
    while len(tokens) < count:
        while i < n and data[i : i + 1].isspace():
            i += 1
        if i < n and data[i : i + 1] == b"#":
            while i < n and data[i : i + 1] not in (b"\n", b"\r"):
                i += 1
            continue
        if i >= n:
            msg = f"{path}: truncated PGM header (expected magic, width, height, maxval)"
            raise ValueError(msg)
        j = i
        while j < n and not data[j : j + 1].isspace() and data[j : j + 1] != b"#":
            j += 1
        tokens.append(data[i:j])
        i = j
    return tokens, i


def _read_pgm(path: Path, data: bytes) -> np.ndarray:
    """A PGM (P2 plain or P5 binary, maxval ≤ 65535) as gray levels in [0, 1], shape (h, w)."""
    tokens, end = _pgm_tokens(data, path, 4)
    magic = tokens[0]
    try:
        width, height, maxval = (int(t) for t in tokens[1:])
    except ValueError:
        msg = f"{path}: bad PGM header {b' '.join(tokens).decode(errors='replace')!r}"
        raise ValueError(msg) from None
    if width < 1 or height < 1 or not 0 < maxval < 65536:
        msg = f"{path}: bad PGM size or maxval ({width} x {height}, maxval {maxval})"
        raise ValueError(msg)
    n = width * height
    if magic == b"P5":
        # Exactly one whitespace character separates maxval from the raster.
        raster = data[end + 1 :]
        dtype = np.dtype(">u2") if maxval > 255 else np.dtype(np.uint8)
        if len(raster) < n * dtype.itemsize:
            msg = f"{path}: truncated PGM raster ({len(raster)} bytes for {width} x {height})"
            raise ValueError(msg)
        values = np.frombuffer(raster, dtype=dtype, count=n).astype(float)
    else:
        try:
            values = np.array(data[end:].split(), dtype=float)
        except ValueError:
            msg = f"{path}: non-numeric pixel in plain PGM raster"
            raise ValueError(msg) from None
        if values.size < n:
            msg = f"{path}: truncated PGM raster ({values.size} values for {width} x {height})"
            raise ValueError(msg)
        values = values[:n]
    if values.max(initial=0) > maxval:
        msg = f"{path}: PGM pixel above maxval {maxval}"
        raise ValueError(msg)
    return (values / maxval).reshape(height, width)


def read_image(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a map image as brightness channels in [0, 1].

    Returns
    -------
    rgb : ndarray, shape (h, w, 3)
        Red, green, blue in [0, 1] (a gray image repeats its level).
    alpha : ndarray, shape (h, w), or None
        Opacity in [0, 1] (1 = opaque) if the image has an alpha channel.

    Raises
    ------
    FileNotFoundError
        If the file does not exist.
    ValueError
        If the file is not an image (naming the file).
    """
    p = Path(path)
    if not p.is_file():
        msg = f"{p}: image file not found"
        raise FileNotFoundError(msg)
    data = p.read_bytes()
    if data[:2] in (b"P2", b"P5") and (len(data) < 3 or data[2:3].isspace() or data[2:3] == b"#"):
        gray = _read_pgm(p, data)
        return np.repeat(gray[:, :, None], 3, axis=2), None
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(p) as im:
            im.load()
            img = im
    except (UnidentifiedImageError, OSError, SyntaxError) as exc:
        msg = f"{p}: not an image file Pillow can read ({exc})"
        raise ValueError(msg) from None
    mode = img.mode
    if mode in ("I;16", "I;16B", "I;16L", "I"):
        arr = np.asarray(img, dtype=float)
        top = 65535.0 if mode.startswith("I;16") or arr.max(initial=0) > 255 else 255.0
        gray = np.clip(arr / top, 0.0, 1.0)
        return np.repeat(gray[:, :, None], 3, axis=2), None
    if mode == "F":
        msg = f"{p}: floating-point images are not map images (mode 'F')"
        raise ValueError(msg)
    has_alpha = mode in ("LA", "La", "RGBA", "RGBa", "PA") or (
        mode == "P" and "transparency" in img.info
    ) or (mode in ("L", "RGB") and "transparency" in img.info)
    if mode in ("L", "1") and not has_alpha:
        gray = np.asarray(img.convert("L"), dtype=float) / 255.0
        return np.repeat(gray[:, :, None], 3, axis=2), None
    rgba = np.asarray(img.convert("RGBA" if has_alpha else "RGB"), dtype=float) / 255.0
    return rgba[:, :, :3], (rgba[:, :, 3] if has_alpha else None)


def _image_to_occupancy(
    rgb: np.ndarray,
    alpha: np.ndarray | None,
    *,
    mode: str,
    negate: bool,
    occupied_thresh: float,
    free_thresh: float,
) -> np.ndarray:
    """nav2 map_io's pixel → occupancy rules, image orientation (top row first)."""
    total = rgb.sum(axis=2)
    if mode == "trinary" and alpha is not None:
        shade = (total + alpha) / 4.0
    else:
        shade = total / 3.0
    if mode == "raw":
        value = np.round(shade * 255.0)
        out = np.where((value >= FREE) & (value <= OCCUPIED), value, UNKNOWN)
        return out.astype(np.int8)
    occ = shade if negate else 1.0 - shade
    out = np.full(occ.shape, UNKNOWN, dtype=np.int8)
    if mode == "scale":
        between = np.rint((occ - free_thresh) / (occupied_thresh - free_thresh) * 100.0)
        out[:] = np.clip(between, FREE, OCCUPIED).astype(np.int8)
    out[occ > occupied_thresh] = OCCUPIED
    out[occ < free_thresh] = FREE
    if mode == "scale" and alpha is not None:
        out[alpha < 1.0] = UNKNOWN
    return out


# --------------------------------------------------------------------------------------
# YAML
# --------------------------------------------------------------------------------------


def _field_number(doc: dict, key: str, path: Path) -> float:
    value = doc[key]
    if isinstance(value, str):
        # yaml-cpp (used by map_server) reads 1e-05 as a number; PyYAML keeps it a string.
        try:
            value = float(value)
        except ValueError:
            pass
    if isinstance(value, bool) or not isinstance(value, int | float):
        msg = f"{path}: field '{key}': expected a number, got {value!r}"
        raise ValueError(msg)
    if not math.isfinite(value):
        msg = f"{path}: field '{key}': expected a finite number, got {value!r}"
        raise ValueError(msg)
    return float(value)


def _read_yaml(path: Path) -> dict:
    import yaml

    if not path.is_file():
        msg = f"{path}: map YAML file not found"
        raise FileNotFoundError(msg)
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        msg = f"{path}: malformed YAML{where}: {getattr(exc, 'problem', exc)}"
        raise ValueError(msg) from None
    except UnicodeDecodeError:
        msg = f"{path}: not a text (YAML) file"
        raise ValueError(msg) from None
    if not isinstance(doc, dict):
        msg = f"{path}: expected a YAML mapping with fields {', '.join(_REQUIRED)}, got {doc!r}"
        raise ValueError(msg[:300])
    return doc


def _parse_map_yaml(path: Path) -> dict[str, Any]:
    doc = _read_yaml(path)
    for key in _REQUIRED:
        if key not in doc:
            msg = f"{path}: missing field '{key}' (map_server needs {', '.join(_REQUIRED)})"
            raise ValueError(msg)
    image = doc["image"]
    if not isinstance(image, str) or not image.strip():
        msg = f"{path}: field 'image': expected a file name, got {image!r}"
        raise ValueError(msg)
    resolution = _field_number(doc, "resolution", path)
    if resolution <= 0:
        msg = f"{path}: field 'resolution': expected metres per cell > 0, got {resolution!r}"
        raise ValueError(msg)
    origin = doc["origin"]
    if not isinstance(origin, list | tuple) or len(origin) != 3:
        msg = f"{path}: field 'origin': expected [x, y, yaw], got {origin!r}"
        raise ValueError(msg)
    ox, oy, yaw = (_field_number({"origin": v}, "origin", path) for v in origin)
    if abs(yaw) > 1e-9:
        msg = (
            f"{path}: field 'origin': yaw {yaw!r} is not supported (seethrough grids are "
            "axis-aligned); rotate the map image so that yaw is 0"
        )
        raise ValueError(msg)
    negate = doc["negate"]
    if isinstance(negate, bool):
        negate = int(negate)
    if not isinstance(negate, int) or negate not in (0, 1):
        msg = f"{path}: field 'negate': expected 0 or 1, got {negate!r}"
        raise ValueError(msg)
    occ_th = _field_number(doc, "occupied_thresh", path)
    free_th = _field_number(doc, "free_thresh", path)
    if not 0.0 <= occ_th <= 1.0:
        msg = f"{path}: field 'occupied_thresh': expected a number in [0, 1], got {occ_th!r}"
        raise ValueError(msg)
    if not 0.0 <= free_th <= 1.0:
        msg = f"{path}: field 'free_thresh': expected a number in [0, 1], got {free_th!r}"
        raise ValueError(msg)
    if not free_th < occ_th:
        msg = (
            f"{path}: fields 'free_thresh' and 'occupied_thresh': expected "
            f"free_thresh < occupied_thresh, got {free_th!r} and {occ_th!r}"
        )
        raise ValueError(msg)
    mode = doc.get("mode", "trinary")
    if mode is None:
        mode = "trinary"
    if not isinstance(mode, str) or mode.lower() not in MODES:
        msg = f"{path}: field 'mode': expected one of {', '.join(MODES)}, got {mode!r}"
        raise ValueError(msg)
    image_path = Path(image)
    if not image_path.is_absolute():
        image_path = path.parent / image_path
    return {
        "image": image_path,
        "resolution": resolution,
        "origin": (ox, oy),
        "negate": bool(negate),
        "occupied_thresh": occ_th,
        "free_thresh": free_th,
        "mode": mode.lower(),
    }


def read_ros_map(yaml_path: str | os.PathLike[str]) -> tuple[np.ndarray, Grid]:
    """Read a map_server map (YAML + image) as an occupancy array and its grid.

    Parameters
    ----------
    yaml_path : path
        The map's YAML file (fields described in the module docstring).

    Returns
    -------
    occupancy : ndarray of int8, shape (ny, nx)
        −1 unknown, 0 free … 100 occupied; row 0 is the image's bottom row.
    grid : Grid
        ``Grid(shape=(height, width), resolution, origin=(x, y))``.

    Raises
    ------
    FileNotFoundError
        The YAML file or its image is missing (naming the file and the field).
    ValueError
        Malformed YAML, a missing or bad field, or an image that cannot be read.

    Examples
    --------
    >>> import tempfile, pathlib, numpy as np
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> _ = (d / "m.pgm").write_bytes(b"P5 2 1 255\\n" + bytes([0, 254]))
    >>> _ = (d / "m.yaml").write_text("image: m.pgm\\nresolution: 0.5\\norigin: [1.0, 2.0, 0.0]\\n"
    ...                               "negate: 0\\noccupied_thresh: 0.65\\nfree_thresh: 0.196\\n")
    >>> occ, grid = read_ros_map(d / "m.yaml")
    >>> occ.tolist(), grid.resolution, grid.origin
    ([[100, 0]], 0.5, (1.0, 2.0))
    """
    path = Path(yaml_path)
    meta = _parse_map_yaml(path)
    image = meta["image"]
    if not image.is_file():
        msg = f"{path}: field 'image': image file {image} not found"
        raise FileNotFoundError(msg)
    try:
        rgb, alpha = read_image(image)
    except ValueError as exc:
        msg = f"{path}: field 'image': {exc}"
        raise ValueError(msg) from None
    occ = _image_to_occupancy(
        rgb,
        alpha,
        mode=meta["mode"],
        negate=meta["negate"],
        occupied_thresh=meta["occupied_thresh"],
        free_thresh=meta["free_thresh"],
    )
    occupancy = np.ascontiguousarray(np.flipud(occ))
    grid = Grid(shape=occupancy.shape, resolution=meta["resolution"], origin=meta["origin"])
    return occupancy, grid


def check_occupancy(name: str, value: Any, shape: tuple[int, int] | None = None) -> np.ndarray:
    """An occupancy array (−1, 0..100) as int8; ``ValueError`` naming ``name`` otherwise."""
    arr = np.asarray(value)
    if arr.dtype.kind not in "biuf":
        fail(name, "occupancy values (integers −1 … 100)", arr)
    if shape is not None and arr.shape != tuple(shape):
        fail(name, f"an occupancy array of shape {tuple(shape)}", arr)
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        fail(name, "finite occupancy values −1 … 100", arr)
    if arr.dtype.kind == "f" and np.any(arr != np.round(arr)):
        fail(name, "whole-number occupancy values −1 … 100", arr)
    bad = (arr < UNKNOWN) | (arr > OCCUPIED)
    if np.any(bad):
        k = int(np.flatnonzero(bad.ravel())[0])
        msg = (
            f"{name}: expected values −1 (unknown) or 0 … 100 (occupancy percent), got "
            f"{arr.ravel()[k]!r} at flat index {k}"
        )
        raise ValueError(msg)
    return arr.astype(np.int8)


def _pgm_bytes(pixels: np.ndarray) -> bytes:
    h, w = pixels.shape
    return f"P5\n{w} {h}\n255\n".encode("ascii") + pixels.astype(np.uint8).tobytes()


def write_ros_map(
    yaml_path: str | os.PathLike[str],
    occupancy: Any,
    grid: Any,
    *,
    force: bool = False,
    mode: str = "trinary",
    occupied_thresh: float = OCCUPIED_THRESH,
    free_thresh: float = FREE_THRESH,
) -> tuple[Path, Path]:
    """Write an occupancy array as a map_server map: the YAML and its image beside it.

    Parameters
    ----------
    yaml_path : path
        Where to write the YAML; the image goes beside it with the same stem
        (``.pgm`` in trinary and raw modes, ``.png`` in scale mode, which needs
        transparency for unknown cells).
    occupancy : array_like, shape (ny, nx)
        −1 unknown, 0 … 100 occupancy percent; row 0 is the bottom of the image.
    grid : Grid or (ny, nx)
        Gives the resolution and origin (yaw 0).
    force : bool, default False
        Replace existing files.
    mode : {"trinary", "scale", "raw"}
        Pixel encoding (module docstring); raw round-trips every value.
    occupied_thresh, free_thresh : float
        Thresholds written to the YAML (and used to choose trinary pixels).  In
        trinary mode they must read the written pixels back to what they encode:
        free_thresh in (1/255, 50/255] and occupied_thresh < 1.

    Returns
    -------
    (yaml_path, image_path) : tuple of Path

    Notes
    -----
    Each file is written atomically (temporary file, then rename), the image first,
    so the YAML never points at a missing or half-written image.
    """
    import yaml

    g = as_grid(grid)
    occ = check_occupancy("occupancy", occupancy, g.shape)
    mode = check_choice("mode", mode, MODES)
    occ_th = check_scalar("occupied_thresh", occupied_thresh, low=0.0, high=1.0)
    free_th = check_scalar("free_thresh", free_thresh, low=0.0, high=1.0)
    if not free_th < occ_th:
        fail("free_thresh", f"a threshold below occupied_thresh = {occ_th}", free_thresh)
    if mode == "trinary":
        # Pixels 254 (occ = 1/255), 205 (occ = 50/255) and 0 (occ = 1) must read back as
        # free, unknown and occupied.
        if not 1.0 / 255.0 < free_th <= 50.0 / 255.0:
            fail("free_thresh", "a value in (1/255, 50/255] so that the trinary pixels 254 "
                 "and 205 read back as free and unknown", free_thresh)
        if not occ_th < 1.0:
            fail("occupied_thresh", "a value below 1 so that black reads back as occupied",
                 occupied_thresh)
    target = Path(yaml_path)
    image_path = target.with_suffix(".png" if mode == "scale" else ".pgm")
    if image_path == target:
        fail("yaml_path", "a path whose suffix is not the image's (e.g. map.yaml)", str(target))
    for p in (target, image_path):
        if p.exists() and not force:
            msg = f"{p} already exists; pass force=True (--force on the command line) to replace it"
            raise FileExistsError(msg)
    # Image rows run top to bottom: flip so the last grid row is the first image row.
    img = np.flipud(occ).astype(np.int16)
    unknown = (img < 0) | (img > OCCUPIED)
    if mode == "trinary":
        pixels = np.full(img.shape, 205, dtype=np.uint8)
        pixels[(img <= round(free_th * 100)) & ~unknown] = 254
        pixels[(img >= round(occ_th * 100)) & ~unknown] = 0
    elif mode == "raw":
        pixels = np.where(unknown, 255, img).astype(np.uint8)
    else:
        gray = np.where(unknown, 128, np.rint((100 - img) / 100.0 * 255.0)).astype(np.uint8)
        alpha = np.where(unknown, 0, 255).astype(np.uint8)
        pixels = np.stack([gray, alpha], axis=2)
    with atomic_file(image_path, force=force) as tmp:
        if mode == "scale":
            from PIL import Image

            Image.fromarray(pixels, mode="LA").save(tmp, format="PNG")
        else:
            tmp.write_bytes(_pgm_bytes(pixels))
    doc = {
        "image": image_path.name,
        "mode": mode,
        "resolution": float(g.resolution),
        "origin": [float(g.origin[0]), float(g.origin[1]), 0.0],
        "negate": 0,
        "occupied_thresh": float(occ_th),
        "free_thresh": float(free_th),
    }
    with atomic_file(target, force=force) as tmp:
        tmp.write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))
    return target, image_path


# --------------------------------------------------------------------------------------
# nav_msgs/OccupancyGrid
# --------------------------------------------------------------------------------------


def read_occupancy_grid(
    data: Any,
    *,
    width: int,
    height: int,
    resolution: float,
    origin: Any = (0.0, 0.0),
) -> tuple[np.ndarray, Grid]:
    """Occupancy array and grid from the fields of a ``nav_msgs/OccupancyGrid`` message.

    Parameters
    ----------
    data : array_like of int, length width * height
        The message's ``data``: row-major, row 0 at the map's origin (bottom),
        −1 unknown, 0 … 100 occupancy percent.
    width, height : int
        ``info.width`` (cells along x) and ``info.height`` (cells along y).
    resolution : float
        ``info.resolution``, metres per cell.
    origin : (x, y) or (x, y, yaw)
        ``info.origin`` position (and yaw, which must be 0).

    Returns
    -------
    occupancy : ndarray of int8, shape (height, width)
    grid : Grid
    """
    w = int(check_scalar("width", width, low=1, integer=True))
    h = int(check_scalar("height", height, low=1, integer=True))
    res = check_scalar("resolution", resolution, low=0.0, low_inclusive=False)
    org = check_array("origin", origin)
    if org.shape not in ((2,), (3,)):
        fail("origin", "(x, y) or (x, y, yaw)", org)
    if org.shape == (3,) and abs(org[2]) > 1e-9:
        fail("origin", "yaw 0 (seethrough grids are axis-aligned)", org)
    arr = np.asarray(data)
    if arr.ndim != 1 or arr.shape[0] != w * h:
        fail("data", f"a flat array of width * height = {w * h} values", arr)
    occ = check_occupancy("data", arr).reshape(h, w)
    return occ, Grid(shape=(h, w), resolution=res, origin=(float(org[0]), float(org[1])))


def to_occupancy_grid(occupancy: Any, grid: Any) -> dict[str, Any]:
    """The fields of a ``nav_msgs/OccupancyGrid`` for an occupancy array.

    Returns a dict with ``data`` (flat int8, row-major), ``width``, ``height``,
    ``resolution`` and ``origin`` ``(x, y, 0.0)``: the inverse of
    :func:`read_occupancy_grid`.
    """
    g = as_grid(grid)
    occ = check_occupancy("occupancy", occupancy, g.shape)
    return {
        "data": occ.ravel().copy(),
        "width": g.nx,
        "height": g.ny,
        "resolution": g.resolution,
        "origin": (g.origin[0], g.origin[1], 0.0),
    }


# --------------------------------------------------------------------------------------
# Occupancy <-> log-odds ψ
# --------------------------------------------------------------------------------------


def _clamp_bounds(clamp: Any) -> tuple[float, float]:
    if isinstance(clamp, tuple | list):
        if len(clamp) != 2:
            fail("clamp", "a bound c > 0 or a pair (low < 0, high > 0)", clamp)
        lo = check_scalar("clamp", clamp[0], high=0.0, high_inclusive=False)
        hi = check_scalar("clamp", clamp[1], low=0.0, low_inclusive=False)
        return lo, hi
    c = check_scalar("clamp", clamp, low=0.0, low_inclusive=False)
    return -c, c


def occupancy_to_log_odds(occ: Any, *, clamp: Any = LOG_ODDS_CLAMP) -> np.ndarray:
    """Log-odds ψ of an occupancy array: −1 → 0, p = occ/100 → log(p / (1 − p)), clamped.

    Parameters
    ----------
    occ : array_like of int
        −1 unknown, 0 … 100 occupancy percent (ROS convention).
    clamp : float or (float, float), default logit(0.999) ≈ 6.91
        ψ is clipped to [−clamp, clamp] (or [low, high]); 0 and 100 would otherwise
        be ∓inf.  With the default, :func:`log_odds_to_occupancy` returns the input,
        except 50 (p = 1/2, ψ = 0: no information), which comes back as −1.

    Returns
    -------
    psi : ndarray of float, shaped like ``occ``
        Feed it to :func:`seethrough.laser.partition`.
    """
    arr = check_occupancy("occ", occ).astype(float)
    lo, hi = _clamp_bounds(clamp)
    p = arr / 100.0
    with np.errstate(divide="ignore", invalid="ignore"):  # unknown (p < 0) is set below
        psi = np.log(p) - np.log1p(-p)
    psi = np.clip(psi, lo, hi)
    psi[arr < 0] = 0.0
    return psi


def log_odds_to_occupancy(psi: Any, *, psi_th: float | None = None) -> np.ndarray:
    """Occupancy array (int8, −1 / 0 … 100) of a log-odds map ψ.

    Parameters
    ----------
    psi : array_like of float
        Log-odds; ±inf allowed, NaN refused.
    psi_th : float, optional
        If given, the trinary map of the partition of Sec. IV: 0 where ψ ≤ −ψ_th,
        100 where ψ ≥ ψ_th, −1 elsewhere.  If not, the percentage
        ``round(100 / (1 + exp(−ψ)))``, with ψ = 0 exactly (the prior: a cell no scan
        has touched) reported as −1 unknown.
    """
    arr = check_array("psi", psi, finite=False)
    if np.isnan(arr).any():
        fail("psi", "log-odds without NaN", arr)
    if psi_th is not None:
        th = check_scalar("psi_th", psi_th, low=0.0, low_inclusive=False)
        out = np.full(arr.shape, UNKNOWN, dtype=np.int8)
        out[arr <= -th] = FREE
        out[arr >= th] = OCCUPIED
        return out
    with np.errstate(over="ignore"):
        p = 1.0 / (1.0 + np.exp(-arr))
    out = np.rint(100.0 * p).astype(np.int8)
    out[arr == 0.0] = UNKNOWN
    return out
