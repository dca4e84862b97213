"""The scenario file of ``seethrough map``: one YAML file names a whole mapping run.

A scenario is read with ``yaml.safe_load`` and checked completely before any
work starts: an unknown key, a value of the wrong type, a missing file or
sizes that do not fit the grid are refused with a :class:`ScenarioError` (a
``ValueError``) that names the field as a dotted path (``wireless.rate``) and,
when the scenario came from a file, the file and its line.  Relative paths
are resolved against the scenario file's folder.

Sections (``grid`` and ``wireless`` are required)::

    name: fig13-demo                 # optional label
    grid:                            # the workspace W
      shape: [48, 48]                # ny, nx
      resolution: 0.1                # metres per cell
      origin: [0.0, 0.0]             # lower-left corner of cell (0, 0), metres
    truth:                           # optional: simulation and metrics
      map: fig13                     # a built-in name (seethrough.maps) or a map file
      alpha: 20.0                    # α of obstacle cells, dB per metre
    laser:                           # Sec. III; source: simulate | ros | occupancy | bag | none
      source: simulate
      waypoints: perimeter           # a loop outside the grid, or a list [[x, y], ...] (metres)
      margin: 0.15                   # distance of the loop outside the grid edge, metres
      start: lower-right             # corner where the loop starts and ends
      entrance: [[3.45, -0.15], [3.45, 1.35]]   # driven after the loop
      step: 0.2                      # metres between scans along the route
      seed: 1
      scanner: {}                    # keyword arguments of seethrough.laser.Scanner
      model: {}                      # keyword arguments of seethrough.laser.InverseSensorModel
      psi_th: 1.0                    # ψ_th of the partition (I_f, I_o, I_u)
    wireless:                        # source: simulate | csv
      source: simulate
      strategy: random               # random | coordinated (seethrough.sampling)
      rate: 18.0                     # percent ...
      rate_of: unknown               # ... of the map (map) or of the unknown part I_u (unknown)
      sigma0: 0.5                    # σ₀ of the simulated multipath noise, dB
      seed: 2
    calibration:                     # path loss: K + eta | los: CSV | baseline: CSV
      K: -30.0
      eta: 2.0
      sigma0: 0.2                    # σ₀ of the centred RSSI, dB (default: a-priori fit)
    method:
      name: both                     # bcs | tv | both
      alpha_th: 4.0                  # α_th (dB/m); default 0.2 · truth.alpha
      wireless_only: true            # also map from the wireless data alone
      bcs: {zeta: auto, sigma0: auto, sigma_cell: 1.0, stopping: holdout}
      tv: {constraint: auto, nonneg: true}
    output: {figure: true, dpi: 110}

Other laser sources: ``{source: ros, path: map.yaml}`` (a ROS map_server map
read by :func:`seethrough.rosmap.read_ros_map`), ``{source: occupancy, path:
grid.npy}`` (an OccupancyGrid array: -1 unknown, 0..100 occupancy percent),
``{source: bag, path: run.bag, slam: true, n_particles: 30, seed: 0}`` (a
ROS bag with scans and odometry, mapped by SLAM), ``{source: none}``.  A
``csv`` wireless source is ``{source: csv, measurements: M.csv}``; ``{source:
bag}`` reads the RSSI of the laser's bag (or of ``path``).
"""

from __future__ import annotations

import copy
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from seethrough.defaults import (
    ALPHA_TH_REAL,
    ALPHA_TH_SIM,
    EM_TOL,
    PATH_LOSS_ETA,
    PATH_LOSS_K,
    PSI_TH,
    SIGMA_CELL_INIT,
    TAU_MAX_NOISY,
)
from seethrough.grid import Grid

__all__ = [
    "LASER_SOURCES",
    "METHODS",
    "WIRELESS_SOURCES",
    "Scenario",
    "ScenarioError",
    "ScenarioFileError",
    "load_scenario",
]

LASER_SOURCES = ("simulate", "ros", "occupancy", "bag", "none")
WIRELESS_SOURCES = ("simulate", "csv", "bag")
METHODS = ("bcs", "tv", "both")
TV_CONSTRAINTS = ("auto", "equality", "ball", "penalty")
DEFAULT_TRUTH_ALPHA = 1.0
"""α of obstacle cells when ``truth.alpha`` is not given (the paper's unit maps)."""


class ScenarioError(ValueError):
    """A scenario that cannot be run; ``field`` is the dotted path of the culprit."""

    def __init__(self, message: str, *, field: str = "") -> None:
        super().__init__(message)
        self.field = field


class ScenarioFileError(ScenarioError, FileNotFoundError):
    """A file named by the scenario does not exist (both a ValueError and a FileNotFoundError)."""


# --- a small declarative schema ----------------------------------------------------------

@dataclass(frozen=True)
class _Field:
    parse: Callable[[Any, str, _Context], Any]
    default: Any = None
    required: bool = False


@dataclass
class _Context:
    base_dir: Path
    source: str  # file name for messages ("" for a dict)
    text: str | None  # YAML text for line numbers

    def where(self, path: str) -> str:
        if not self.source:
            return path
        line = _line_of(self.text, path) if self.text is not None else None
        loc = f"{self.source}, line {line}" if line else self.source
        return f"{loc}: {path}"

    def fail(self, path: str, expected: str, value: Any) -> NoReturn:
        """Raise the uniform :class:`ScenarioError` for field ``path``."""
        msg = f"{self.where(path)}: expected {expected}, got {_describe(value)}"
        raise ScenarioError(msg, field=path)


def _describe(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _line_of(text: str | None, path: str) -> int | None:
    """1-based line of the dotted ``path`` in the YAML ``text`` (None when not found)."""
    import yaml

    try:
        node = yaml.compose(text or "")
    except yaml.YAMLError:
        return None
    line = None
    for part in path.split("."):
        if isinstance(node, yaml.MappingNode):
            hit = next(((k, v) for k, v in node.value if k.value == part), None)
            if hit is None:
                return line
            line = hit[0].start_mark.line + 1
            node = hit[1]
        elif isinstance(node, yaml.SequenceNode) and part.isdigit() and int(part) < len(
            node.value
        ):
            node = node.value[int(part)]
            line = node.start_mark.line + 1
        else:
            return line
    return line


def _number(
    *, low: float | None = None, high: float | None = None, strict_low: bool = False
) -> Callable[[Any, str, _Context], float]:
    def parse(value: Any, path: str, ctx: _Context) -> float:
        if isinstance(value, str):
            # PyYAML (YAML 1.1) reads 1e-1 (no dot) as a string; YAML 1.2 and users read
            # a number.
            try:
                value = float(value)
            except ValueError:
                ctx.fail(path, "a number", value)
        if isinstance(value, bool) or not isinstance(value, int | float):
            ctx.fail(path, "a number", value)
        v = float(value)
        if not math.isfinite(v):
            ctx.fail(path, "a finite number", value)
        if low is not None and (v < low or (strict_low and v == low)):
            ctx.fail(path, f"a number {'>' if strict_low else '>='} {low:g}", value)
        if high is not None and v > high:
            ctx.fail(path, f"a number <= {high:g}", value)
        return v

    return parse


def _integer(*, low: int | None = None) -> Callable[[Any, str, _Context], int]:
    def parse(value: Any, path: str, ctx: _Context) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            ctx.fail(path, "a whole number", value)
        if low is not None and value < low:
            ctx.fail(path, f"a whole number >= {low}", value)
        return int(value)

    return parse


def _optional_int(value: Any, path: str, ctx: _Context) -> int | None:
    return None if value is None else _integer(low=0)(value, path, ctx)


def _boolean(value: Any, path: str, ctx: _Context) -> bool:
    if not isinstance(value, bool):
        ctx.fail(path, "true or false", value)
    return value


def _string(value: Any, path: str, ctx: _Context) -> str:
    if not isinstance(value, str) or not value:
        ctx.fail(path, "a non-empty string", value)
    return value


def _choice(*choices: str) -> Callable[[Any, str, _Context], str]:
    def parse(value: Any, path: str, ctx: _Context) -> str:
        if not isinstance(value, str) or value not in choices:
            ctx.fail(path, "one of " + ", ".join(repr(c) for c in choices), value)
        return value

    return parse


def _auto_or(parse_number: Callable[[Any, str, _Context], float]) -> Callable[..., Any]:
    def parse(value: Any, path: str, ctx: _Context) -> float | str:
        if value == "auto":
            return "auto"
        if isinstance(value, str):
            try:
                float(value)  # YAML 1.1 reads 1e-3 (no dot) as a string
            except ValueError:
                ctx.fail(path, "'auto' or a number", value)
        return parse_number(value, path, ctx)

    return parse


def _pair(*, positive_int: bool = False) -> Callable[[Any, str, _Context], tuple]:
    def parse(value: Any, path: str, ctx: _Context) -> tuple:
        what = "a pair [ny, nx] of positive whole numbers" if positive_int else "a pair [x, y]"
        if not isinstance(value, list | tuple) or len(value) != 2:
            ctx.fail(path, what, value)
        if positive_int:
            if not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in value):
                ctx.fail(path, what, value)
            return (int(value[0]), int(value[1]))
        return tuple(_number()(v, f"{path}.{i}", ctx) for i, v in enumerate(value))

    return parse


def _points(value: Any, path: str, ctx: _Context) -> list[tuple[float, float]]:
    if not isinstance(value, list) or not value:
        ctx.fail(path, "a list of points [[x, y], ...] in metres", value)
    return [_pair()(p, f"{path}.{i}", ctx) for i, p in enumerate(value)]


def _waypoints(value: Any, path: str, ctx: _Context) -> str | list[tuple[float, float]]:
    if value == "perimeter":
        return "perimeter"
    if isinstance(value, str):
        ctx.fail(path, "'perimeter' or a list of points [[x, y], ...]", value)
    pts = _points(value, path, ctx)
    if len(set(pts)) < 2:
        ctx.fail(path, "at least two distinct points (a route to drive)", value)
    return pts


def _file(value: Any, path: str, ctx: _Context, *, folder_ok: bool = False) -> Path:
    if not isinstance(value, str | os.PathLike) or not str(value):
        ctx.fail(path, "a file path", value)
    p = Path(value).expanduser()
    if not p.is_absolute():
        p = ctx.base_dir / p
    if not (p.is_file() or (folder_ok and p.is_dir())):
        what = "file or folder" if folder_ok else "file"
        msg = f"{ctx.where(path)}: {what} {str(value)!r} not found (looked for {p})"
        raise ScenarioFileError(msg, field=path)
    return p


def _file_or_folder(value: Any, path: str, ctx: _Context) -> Path:
    """A file, or a folder (a ROS 2 bag is a folder)."""
    return _file(value, path, ctx, folder_ok=True)


def _pose(value: Any, path: str, ctx: _Context) -> tuple[float, float, float]:
    if not isinstance(value, list | tuple) or len(value) != 3:
        ctx.fail(path, "a pose [x, y, theta] (metres, radians)", value)
    return tuple(_number()(v, f"{path}.{i}", ctx) for i, v in enumerate(value))


def _kwargs(value: Any, path: str, ctx: _Context) -> dict[str, Any]:
    if not isinstance(value, dict):
        ctx.fail(path, "a mapping of keyword arguments", value)
    for key in value:
        if not isinstance(key, str):
            ctx.fail(f"{path}.{key}", "a string key", key)
    return dict(value)


def _map_ref(value: Any, path: str, ctx: _Context) -> str | Path:
    """A built-in map name or a map file."""
    if not isinstance(value, str) or not value:
        ctx.fail(path, "a built-in map name or a map file path", value)
    try:
        from seethrough.maps import BUILTIN_MAPS
    except ImportError:  # pragma: no cover - maps is part of the package
        BUILTIN_MAPS = ()
    if value in BUILTIN_MAPS:
        return value
    looks_like_file = any(sep in value for sep in "/\\") or "." in value
    if not looks_like_file:
        ctx.fail(
            path, "one of the built-in maps " + ", ".join(map(repr, BUILTIN_MAPS)) + " or a file",
            value,
        )
    return _file(value, path, ctx)


def _section(
    data: Any, spec: Mapping[str, _Field], where: str, ctx: _Context
) -> dict[str, Any]:
    if data is None:
        data = {}
    if not isinstance(data, dict):
        ctx.fail(where or "scenario", "a mapping of keys to values", data)
    for key in data:
        if key not in spec:
            path = f"{where}.{key}" if where else str(key)
            known = ", ".join(spec)
            msg = f"{ctx.where(path)}: unknown key (expected one of {known})"
            raise ScenarioError(msg, field=path)
    out: dict[str, Any] = {}
    for key, fld in spec.items():
        path = f"{where}.{key}" if where else key
        if key in data:
            out[key] = fld.parse(data[key], path, ctx)
        elif fld.required:
            msg = f"{ctx.where(where or 'scenario')}: missing required key {path!r}"
            raise ScenarioError(msg, field=path)
        else:
            out[key] = copy.deepcopy(fld.default)
    return out


def _nested(spec: Mapping[str, _Field]) -> Callable[[Any, str, _Context], dict[str, Any]]:
    def parse(value: Any, path: str, ctx: _Context) -> dict[str, Any]:
        return _section(value, spec, path, ctx)

    return parse


_GRID = {
    "shape": _Field(_pair(positive_int=True), required=True),
    "resolution": _Field(_number(low=0.0, strict_low=True), 1.0),
    "origin": _Field(_pair(), (0.0, 0.0)),
}
_TRUTH = {
    "map": _Field(_map_ref, required=True),
    "alpha": _Field(_number(low=0.0, strict_low=True), DEFAULT_TRUTH_ALPHA),
}
_LASER = {
    "source": _Field(_choice(*LASER_SOURCES), "none"),
    # simulate
    "map": _Field(_map_ref, None),
    "waypoints": _Field(_waypoints, None),
    "margin": _Field(_number(low=0.0), None),
    "start": _Field(_choice("lower-left", "lower-right", "upper-right", "upper-left"),
                    "lower-left"),
    "entrance": _Field(_points, None),
    "step": _Field(_number(low=0.0, strict_low=True), None),
    "seed": _Field(_optional_int, None),
    "scanner": _Field(_kwargs, {}),
    "model": _Field(_kwargs, {}),
    # ros / occupancy (files) / bag (a ROS 1 file or a ROS 2 folder)
    "path": _Field(_file_or_folder, None),
    # SLAM (Sec. III, mapping with unknown poses): simulate (drifting odometry) or bag
    "slam": _Field(_boolean, None),
    "n_particles": _Field(_integer(low=1), 30),
    "odometry_noise": _Field(_kwargs, {}),
    "slam_config": _Field(_kwargs, {}),
    "start_pose": _Field(_pose, None),
    "topics": _Field(_kwargs, {}),
    # every source
    "psi_th": _Field(_number(low=0.0, strict_low=True), PSI_TH),
}
_LASER_KEYS = {
    "simulate": {"map", "waypoints", "margin", "start", "entrance", "step", "seed", "scanner",
                 "model", "slam", "n_particles", "odometry_noise", "slam_config"},
    "ros": {"path"},
    "occupancy": {"path"},
    "bag": {"path", "slam", "n_particles", "seed", "model", "odometry_noise", "slam_config",
            "start_pose", "topics"},
    "none": set(),
}
_WIRELESS = {
    "source": _Field(_choice(*WIRELESS_SOURCES), required=True),
    # csv
    "measurements": _Field(_file, None),
    # bag (RSSI messages of a ROS bag; default the laser's bag)
    "path": _Field(_file_or_folder, None),
    # simulate
    "strategy": _Field(_choice("random", "coordinated"), "random"),
    "rate": _Field(_number(low=0.0, strict_low=True, high=100.0), None),
    "rate_of": _Field(_choice("map", "unknown"), "map"),
    "m": _Field(_integer(low=1), None),
    "sigma0": _Field(_number(low=0.0), 0.0),
    "seed": _Field(_optional_int, None),
    "margin": _Field(_number(low=0.0), None),
    "n_positions": _Field(_integer(low=2), None),
    "K": _Field(_number(), PATH_LOSS_K),
    "eta": _Field(_number(low=0.0, strict_low=True), PATH_LOSS_ETA),
}
_WIRELESS_KEYS = {
    "csv": {"measurements"},
    "bag": {"path"},
    "simulate": {"strategy", "rate", "rate_of", "m", "sigma0", "seed", "margin", "n_positions",
                 "K", "eta"},
}
_CALIBRATION = {
    "sigma0": _Field(_number(low=0.0), None),
    "K": _Field(_number(), None),
    "eta": _Field(_number(low=0.0, strict_low=True), None),
    "los": _Field(_file, None),
    "baseline": _Field(_file, None),
}
_BCS = {
    "zeta": _Field(_auto_or(_number(low=0.0, strict_low=True)), "auto"),
    "sigma0": _Field(_auto_or(_number(low=0.0)), "auto"),
    "sigma_cell": _Field(_number(low=0.0, strict_low=True), SIGMA_CELL_INIT),
    "update": _Field(_choice("em", "fast"), "em"),
    "max_iter": _Field(_integer(low=1), TAU_MAX_NOISY),
    "tol": _Field(_number(low=0.0, strict_low=True), EM_TOL),
    "stopping": _Field(_choice("holdout", "tol"), "holdout"),
    "folds": _Field(_integer(low=2), 5),
}
_TV = {
    "constraint": _Field(_choice(*TV_CONSTRAINTS), "auto"),
    "eps": _Field(_auto_or(_number(low=0.0)), "auto"),
    "mu": _Field(_auto_or(_number(low=0.0, strict_low=True)), "auto"),
    "norm": _Field(_choice("anisotropic", "isotropic"), "anisotropic"),
    "boundary": _Field(_choice("periodic", "neumann"), "periodic"),
    "nonneg": _Field(_boolean, True),
    "max_iter": _Field(_integer(low=1), None),
    "tol": _Field(_number(low=0.0, strict_low=True), None),
}
_METHOD = {
    "name": _Field(_choice(*METHODS), "both"),
    "alpha_th": _Field(_auto_or(_number(low=0.0)), "auto"),
    "wireless_only": _Field(_boolean, True),
    "bcs": _Field(_nested(_BCS), None),
    "tv": _Field(_nested(_TV), None),
}
_OUTPUT = {
    "figure": _Field(_boolean, True),
    "dpi": _Field(_integer(low=20), 110),
    "ros_map": _Field(_boolean, True),
}
_TOP = {
    "name": _Field(_string, None),
    "description": _Field(_string, None),
    "grid": _Field(_nested(_GRID), required=True),
    "truth": _Field(_nested(_TRUTH), None),
    "laser": _Field(_nested(_LASER), None),
    "wireless": _Field(_nested(_WIRELESS), required=True),
    "calibration": _Field(_nested(_CALIBRATION), None),
    "method": _Field(_nested(_METHOD), None),
    "output": _Field(_nested(_OUTPUT), None),
}


# --- the scenario --------------------------------------------------------------------------


@dataclass(frozen=True)
class Scenario:
    """A checked scenario: every section with its defaults filled in.

    Attributes
    ----------
    grid : Grid
        The workspace grid.
    truth, laser, wireless, calibration, method, output : dict
        The sections, normalised (paths are absolute :class:`pathlib.Path`).
    truth_map : ndarray of uint8 (ny, nx) or None
        The ground-truth binary map, loaded.
    name : str
        A label (the scenario's ``name``, or its file stem).
    base_dir : Path
        The folder relative paths were resolved against.
    source : Path or None
        The scenario file, when read from one.
    """

    grid: Grid
    truth: dict[str, Any] | None
    laser: dict[str, Any]
    wireless: dict[str, Any]
    calibration: dict[str, Any]
    method: dict[str, Any]
    output: dict[str, Any]
    truth_map: np.ndarray | None = field(repr=False, default=None)
    name: str = "scenario"
    description: str | None = None
    base_dir: Path = Path(".")
    source: Path | None = None

    @property
    def methods(self) -> tuple[str, ...]:
        """The solvers to run, ``("bcs",)``, ``("tv",)`` or ``("bcs", "tv")``."""
        name = self.method["name"]
        return ("bcs", "tv") if name == "both" else (name,)

    @property
    def integrated(self) -> bool:
        """Whether a laser map is fused (Algorithms 1 and 2) rather than wireless-only."""
        return self.laser["source"] != "none"

    def alpha_th(self) -> float:
        """α_th: as given, else 0.2·truth.alpha (the paper's 0.2 is for α = 1 maps).

        Without ground truth the default is the paper's real-data value 7 dB/m (Sec. VIII).
        """
        value = self.method["alpha_th"]
        if value != "auto":
            return float(value)
        if self.truth is not None:
            return ALPHA_TH_SIM * float(self.truth["alpha"])
        return ALPHA_TH_REAL

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of the normalised scenario (paths as text)."""

        def plain(v: Any) -> Any:
            if isinstance(v, Path):
                return str(v)
            if isinstance(v, dict):
                return {k: plain(x) for k, x in v.items()}
            if isinstance(v, list | tuple):
                return [plain(x) for x in v]
            return v

        return plain(
            {
                "name": self.name,
                "description": self.description,
                "grid": {
                    "shape": list(self.grid.shape),
                    "resolution": self.grid.resolution,
                    "origin": list(self.grid.origin),
                },
                "truth": self.truth,
                "laser": self.laser,
                "wireless": self.wireless,
                "calibration": self.calibration,
                "method": self.method,
                "output": self.output,
                "source": self.source,
            }
        )


def _check_kwargs(kwargs: dict[str, Any], cls_path: str, path: str, ctx: _Context) -> None:
    """Build ``cls(**kwargs)`` once so that a wrong keyword or value is refused up front."""
    import importlib

    module, _, name = cls_path.rpartition(".")
    cls = getattr(importlib.import_module(module), name)
    try:
        cls(**kwargs)
    except TypeError as exc:
        msg = f"{ctx.where(path)}: not accepted by {name}: {exc}"
        raise ScenarioError(msg, field=path) from exc
    except ValueError as exc:
        msg = f"{ctx.where(path)}: {exc}"
        raise ScenarioError(msg, field=path) from exc


def _load_map(ref: str | Path, grid: Grid, path: str, ctx: _Context) -> np.ndarray:
    from seethrough import maps

    try:
        if isinstance(ref, str):
            arr = maps.builtin_map(ref, shape=grid.shape)
        else:
            arr = maps.load_map(ref)
    except (ValueError, OSError) as exc:
        msg = f"{ctx.where(path)}: could not load {str(ref)!r}: {exc}"
        raise ScenarioError(msg, field=path) from exc
    arr = np.asarray(arr)
    if arr.shape != grid.shape:
        ctx.fail(
            path, f"a map of shape {grid.shape} (grid.shape)", f"a map of shape {arr.shape}"
        )
    return arr.astype(np.uint8)


def _check_laser(sc: dict[str, Any], grid: Grid, has_truth: bool, ctx: _Context) -> None:
    laser = sc["laser"]
    src = laser["source"]
    given = {k for k, f in _LASER.items() if k not in ("source", "psi_th")
             and laser[k] != f.default}
    extra = sorted(given - _LASER_KEYS[src])
    if extra:
        msg = f"{ctx.where('laser.' + extra[0])}: not used with laser.source {src!r}"
        raise ScenarioError(msg, field=f"laser.{extra[0]}")
    if laser["slam"] is None:
        laser["slam"] = src == "bag"
    if not laser["slam"]:
        for key in ("n_particles", "odometry_noise", "slam_config"):
            if laser[key] != _LASER[key].default:
                msg = f"{ctx.where('laser.' + key)}: only used with laser.slam: true"
                raise ScenarioError(msg, field=f"laser.{key}")
    for key, cls in (("odometry_noise", "seethrough.odometry.OdometryNoise"),
                     ("slam_config", "seethrough.slam.SlamConfig"),
                     ("scanner", "seethrough.laser.Scanner"),
                     ("model", "seethrough.laser.InverseSensorModel")):
        if laser[key]:
            _check_kwargs(laser[key], cls, f"laser.{key}", ctx)
    if src in ("ros", "occupancy", "bag") and laser["path"] is None:
        msg = f"{ctx.where('laser')}: missing required key 'laser.path' (laser.source {src!r})"
        raise ScenarioError(msg, field="laser.path")
    if src in ("ros", "occupancy") and laser["path"].is_dir():
        ctx.fail("laser.path", f"a file for laser.source {src!r}", str(laser["path"]))
    if src == "simulate":
        if laser["map"] is None and not has_truth:
            msg = (f"{ctx.where('laser')}: missing 'laser.map' (the map to scan); "
                   "give it or a truth.map")
            raise ScenarioError(msg, field="laser.map")
        if laser["waypoints"] is None:
            msg = f"{ctx.where('laser')}: missing required key 'laser.waypoints'"
            raise ScenarioError(msg, field="laser.waypoints")
        if isinstance(laser["waypoints"], list) and laser["margin"] is not None:
            msg = f"{ctx.where('laser.margin')}: only used with waypoints: perimeter"
            raise ScenarioError(msg, field="laser.margin")
        if isinstance(laser["waypoints"], list) and laser["start"] != "lower-left":
            msg = f"{ctx.where('laser.start')}: only used with waypoints: perimeter"
            raise ScenarioError(msg, field="laser.start")
        if laser["step"] is None:
            laser["step"] = 2.0 * grid.resolution
    if src == "occupancy":
        try:
            arr = np.load(laser["path"], allow_pickle=False)
        except (ValueError, OSError) as exc:
            msg = f"{ctx.where('laser.path')}: could not read {laser['path']}: {exc}"
            raise ScenarioError(msg, field="laser.path") from exc
        if arr.shape != grid.shape:
            ctx.fail("laser.path", f"an occupancy array of shape {grid.shape} "
                            "(grid.shape)", f"an array of shape {arr.shape}")
        if arr.dtype.kind not in "iu" or arr.min() < -1 or arr.max() > 100:
            ctx.fail("laser.path", "an OccupancyGrid array of integers -1 (unknown) "
                            "or 0..100", f"values in [{arr.min()}, {arr.max()}]")
    if src == "ros":
        from seethrough.rosmap import read_ros_map

        try:
            occ, rgrid = read_ros_map(laser["path"])
        except (ValueError, OSError) as exc:
            msg = f"{ctx.where('laser.path')}: {exc}"
            raise ScenarioError(msg, field="laser.path") from exc
        tol = 1e-6 * grid.resolution  # the YAML's decimal origin, not a shift of a cell
        if (occ.shape != grid.shape
                or not math.isclose(rgrid.resolution, grid.resolution, rel_tol=1e-6)
                or any(abs(a - b) > tol for a, b in zip(rgrid.origin, grid.origin,
                                                        strict=True))):
            ctx.fail(
                "laser.path",
                f"a ROS map of shape {grid.shape}, resolution {grid.resolution:g} and origin "
                f"[{grid.origin[0]:g}, {grid.origin[1]:g}] (the grid)",
                f"shape {occ.shape}, resolution {rgrid.resolution:g}, origin "
                f"[{rgrid.origin[0]:g}, {rgrid.origin[1]:g}]",
            )


def _check_wireless(sc: dict[str, Any], grid: Grid, has_truth: bool, ctx: _Context) -> None:
    w = sc["wireless"]
    src = w["source"]
    given = {k for k, f in _WIRELESS.items() if k != "source" and w[k] != f.default}
    extra = sorted(given - _WIRELESS_KEYS[src])
    if extra:
        msg = f"{ctx.where('wireless.' + extra[0])}: not used with wireless.source {src!r}"
        raise ScenarioError(msg, field=f"wireless.{extra[0]}")
    if src == "csv":
        if w["measurements"] is None:
            msg = f"{ctx.where('wireless')}: missing required key 'wireless.measurements'"
            raise ScenarioError(msg, field="wireless.measurements")
        from seethrough.measurements import read_measurements

        try:
            read_measurements(w["measurements"])
        except ValueError as exc:
            msg = f"{ctx.where('wireless.measurements')}: {exc}"
            raise ScenarioError(msg, field="wireless.measurements") from exc
        return
    if src == "bag":
        if w["path"] is None and sc["laser"]["source"] != "bag":
            msg = (f"{ctx.where('wireless')}: missing 'wireless.path' (the bag with the RSSI; "
                   "default the laser's bag, but laser.source is not 'bag')")
            raise ScenarioError(msg, field="wireless.path")
        return
    if not has_truth:
        msg = f"{ctx.where('wireless.source')}: simulated measurements need a truth.map"
        raise ScenarioError(msg, field="truth.map")
    if (w["rate"] is None) == (w["m"] is None):
        msg = f"{ctx.where('wireless')}: give exactly one of 'wireless.rate' and 'wireless.m'"
        raise ScenarioError(msg, field="wireless.rate")
    if w["rate_of"] == "unknown":
        if w["rate"] is None:
            msg = f"{ctx.where('wireless.rate_of')}: 'unknown' needs wireless.rate"
            raise ScenarioError(msg, field="wireless.rate_of")
        if sc["laser"]["source"] == "none":
            msg = (f"{ctx.where('wireless.rate_of')}: 'unknown' needs a laser map "
                   "(laser.source is 'none')")
            raise ScenarioError(msg, field="wireless.rate_of")


def _check_calibration(sc: dict[str, Any], ctx: _Context) -> None:
    cal = sc["calibration"]
    src = sc["wireless"]["source"]
    given = [k for k in ("los", "baseline") if cal[k] is not None]
    has_k = cal["K"] is not None or cal["eta"] is not None
    if has_k and (cal["K"] is None or cal["eta"] is None):
        missing = "calibration.eta" if cal["eta"] is None else "calibration.K"
        msg = f"{ctx.where('calibration')}: K and eta go together; missing {missing!r}"
        raise ScenarioError(msg, field=missing)
    if len(given) + has_k > 1:
        msg = (f"{ctx.where('calibration')}: give one of K + eta, los or baseline, "
               f"got {', '.join((['K, eta'] if has_k else []) + given)}")
        raise ScenarioError(msg, field="calibration")
    if src in ("csv", "bag") and not (given or has_k):
        msg = (f"{ctx.where('calibration')}: measured RSSI needs a path-loss calibration "
               "(calibration.K + eta, calibration.los or calibration.baseline)")
        raise ScenarioError(msg, field="calibration")
    if src == "simulate" and cal["baseline"] is not None:
        msg = (f"{ctx.where('calibration.baseline')}: a baseline file centres measured RSSI; "
               "simulated links are centred with K and eta")
        raise ScenarioError(msg, field="calibration.baseline")
    tv = sc["method"]["tv"]
    wants_tv = sc["method"]["name"] in ("tv", "both")
    if (wants_tv and src != "simulate" and cal["sigma0"] is None and tv["eps"] == "auto"
            and tv["mu"] == "auto"):
        msg = (f"{ctx.where('calibration')}: TV on measured data needs the noise level: "
               "set calibration.sigma0 (σ₀ of the centred RSSI, dB; ball radius "
               "σ₀·√(m + 2√(2m))), method.tv.eps, or method.tv.mu (penalty form)")
        raise ScenarioError(msg, field="calibration.sigma0")
    if tv["constraint"] == "penalty" and tv["mu"] == "auto":
        msg = f"{ctx.where('method.tv')}: constraint 'penalty' needs method.tv.mu (> 0)"
        raise ScenarioError(msg, field="method.tv.mu")
    for key in ("los", "baseline"):
        if cal[key] is not None:
            from seethrough.measurements import read_measurements

            try:
                read_measurements(cal[key])
            except ValueError as exc:
                msg = f"{ctx.where('calibration.' + key)}: {exc}"
                raise ScenarioError(msg, field=f"calibration.{key}") from exc


def load_scenario(
    scenario: str | os.PathLike[str] | Mapping[str, Any],
    *,
    base_dir: str | os.PathLike[str] | None = None,
) -> Scenario:
    """Read and check a scenario (a YAML file or an already-parsed mapping).

    Parameters
    ----------
    scenario : path or mapping
        The scenario file, or its content as a dict.
    base_dir : path, optional
        Folder for relative paths; default the scenario file's folder (the
        current folder for a mapping).

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        (a ``ValueError``) naming the field, for an unknown key, a wrong type
        or value, or sizes that do not fit the grid;
        :class:`ScenarioFileError` (also a ``FileNotFoundError``) for a
        missing file.
    """
    import yaml

    source: Path | None = None
    text: str | None = None
    if isinstance(scenario, Mapping):
        data: Any = copy.deepcopy(dict(scenario))
        base = Path(base_dir) if base_dir is not None else Path.cwd()
    else:
        source = Path(scenario)
        if not source.is_file():
            msg = f"scenario file {str(scenario)!r} not found"
            raise ScenarioFileError(msg, field="")
        text = source.read_text(encoding="utf-8")
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f"{source}, line {mark.line + 1}" if mark is not None else str(source)
            msg = f"{where}: not valid YAML ({getattr(exc, 'problem', exc)})"
            raise ScenarioError(msg, field="") from exc
        base = Path(base_dir) if base_dir is not None else source.resolve().parent
    ctx = _Context(base_dir=base, source=str(source) if source else "", text=text)
    if data is None:
        data = {}
    sc = _section(data, _TOP, "", ctx)
    for key in ("laser", "calibration", "method", "output"):
        if sc[key] is None:
            sc[key] = _section({}, {"laser": _LASER, "calibration": _CALIBRATION,
                                    "method": _METHOD, "output": _OUTPUT}[key], key, ctx)
    for key, spec in (("bcs", _BCS), ("tv", _TV)):
        if sc["method"][key] is None:
            sc["method"][key] = _section({}, spec, f"method.{key}", ctx)
    g = sc["grid"]
    grid = Grid(shape=g["shape"], resolution=g["resolution"], origin=g["origin"])

    truth_map = None
    if sc["truth"] is not None:
        truth_map = _load_map(sc["truth"]["map"], grid, "truth.map", ctx)
    _check_laser(sc, grid, truth_map is not None, ctx)
    if sc["laser"]["source"] == "simulate" and sc["laser"]["map"] is not None:
        _load_map(sc["laser"]["map"], grid, "laser.map", ctx)
    _check_wireless(sc, grid, truth_map is not None, ctx)
    _check_calibration(sc, ctx)
    name = sc["name"] or (source.stem if source else "scenario")
    return Scenario(
        grid=grid,
        truth=sc["truth"],
        laser=sc["laser"],
        wireless=sc["wireless"],
        calibration=sc["calibration"],
        method=sc["method"],
        output=sc["output"],
        truth_map=truth_map,
        name=name,
        description=sc["description"],
        base_dir=base,
        source=source,
    )
