"""The library of reference problems in ``reference/``: generate, list, load.

Each problem is a map, TX/RX rays, the ray matrix A, the measurements b (with
or without noise) and a ``zero`` mask, together with the cvxpy optima of

* every TV variant of :func:`formulations.tv` — 2 norms × 3 constraints ×
  2 boundaries, key ``"{norm}-{constraint}-{boundary}"`` such as
  ``"anisotropic-equality-periodic"``, with ``"-zero"`` (cells of the mask
  fixed to 0) and / or ``"-nonneg"`` appended for the variants with those
  options;
* :func:`formulations.bcs_map` with σ₀ = 0 and σ₀ > 0 and a small and a large
  ζ, key ``"bcs-{noiseless|noisy}-zeta{ζ}"`` (e.g. ``"bcs-noisy-zeta0.2"``),
  with the same suffixes.

Stored as one ``<name>.npz`` (``numpy.savez_compressed``; arrays only, read
with ``allow_pickle=False``) and one ``<name>.json`` (parameters, provenance
and, per solution, objective, status, solver, settings and certificate
figures).  ``reference/README.md`` documents the fields.

Regenerate (overwrites the stored files)::

    python -m formulations.reference --force

Use::

    from formulations import reference
    ref = reference.load("fig13-16-coordinated-noiseless")
    sol = ref.solutions["anisotropic-equality-periodic"]
    seethrough.solvers.tv(ref.A, ref.b, ref.grid, **sol.kwargs)   # compare with sol.x
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from formulations._solve import DEFAULT_SETTINGS, InfeasibleProblemError, solver_version
from formulations.differences import BOUNDARIES, NORMS
from formulations.total_variation import CONSTRAINTS
from seethrough.channel import ball_radius
from seethrough.grid import Grid

FORMAT_VERSION = 1
REFERENCE_DIR = Path(__file__).resolve().parents[1] / "reference"
"""The repository's ``reference/`` folder (the default for every function here)."""

ALPHA_OBSTACLE = 1.0
"""Decay coefficient α (dB per metre) of an obstacle cell in the reference maps."""
ZETA_SMALL = 0.2
"""ζ of the paper's simulations (Sec. VI): S nearly diagonal on unit cells."""
ZETA_LARGE = 2.0
"""A large ζ (two cells): S dense and far from diagonal."""
SIGMA_CELL = 1.0
"""σₖ of every unknown cell (σ_init,cell of Sec. VI)."""
SIGMA0_BCS_NOISELESS_DATA = 0.1
"""σ₀ of the noisy BCS variant when the problem's data are noiseless."""

REFERENCE_SETTINGS = {
    "CLARABEL": {**DEFAULT_SETTINGS["CLARABEL"], "max_iter": 1000},
}
"""Solver settings of the stored solutions (Clarabel at ~1e-9 gap and feasibility)."""


@dataclass(frozen=True)
class ProblemSpec:
    """How one reference problem is made."""

    name: str
    map_name: str
    shape: tuple[int, int]
    strategy: str
    rate: float
    sigma0: float
    seed: int
    extra_variants: tuple[str, ...] = ()  # "zero", "nonneg"
    description: str = ""


PROBLEMS = (
    ProblemSpec("fig13-16-coordinated-noiseless", "fig13", (16, 16), "coordinated", 30.0, 0.0,
                101, ("zero", "nonneg"),
                "Small Fig. 13 structure, coordinated rays, exact data; zero and nonneg variants."),
    ProblemSpec("fig13-16-random-noisy", "fig13", (16, 16), "random", 30.0, 0.1, 102, ("zero",),
                "Small Fig. 13 structure, random rays, sigma0 = 0.1; zero variants."),
    ProblemSpec("room-24-random-noiseless", "room", (24, 24), "random", 25.0, 0.0, 103, (),
                "Room with a door and a pillar, random rays, exact data."),
    ProblemSpec("two_blocks-32-coordinated-noisy", "two_blocks", (32, 32), "coordinated", 20.0,
                0.05, 104, (),
                "Two blocks, coordinated rays, sigma0 = 0.05: A is rank deficient, so the "
                "equality-constrained variants are infeasible (stored as such)."),
    ProblemSpec("fig13-64-coordinated-noiseless", "fig13", (64, 64), "coordinated", 10.0, 0.0,
                105, (), "The paper's Fig. 4 setting: 64 x 64, 10 % coordinated, noiseless."),
    ProblemSpec("fig13-64-random-noisy", "fig13", (64, 64), "random", 15.0, 0.1, 106, (),
                "The paper's Fig. 7 setting: 64 x 64, 15 % random, sigma0 = 0.1."),
)


# ----------------------------------------------------------------------------------- loading
@dataclass(frozen=True)
class ReferenceSolution:
    """One stored optimum.

    Attributes
    ----------
    key : str
        Variant key (see the module docstring).
    kind : {"tv", "bcs"}
    kwargs : dict
        Keyword arguments that reproduce it: ``formulations.tv(A, b, grid,
        **kwargs)`` or ``formulations.bcs_map(A, b, grid, **kwargs)`` (the
        ``zero`` mask included as an array when used).
    status : str
        seethrough status; ``"infeasible"`` entries have ``x = None``.
    x : ndarray (ny, nx) or None
    y : ndarray (m,) or None
        TV: multiplier of the data term (see :func:`formulations.total_variation.duals`).
    objective : float
    record : dict
        Everything stored in the JSON for this solution (certificate,
        solver, version, settings, residuals, message).
    """

    key: str
    kind: str
    kwargs: dict[str, Any]
    status: str
    x: np.ndarray | None
    y: np.ndarray | None
    objective: float
    record: dict[str, Any]


@dataclass(frozen=True)
class ReferenceProblem:
    """A stored problem: data, parameters and its solutions (keyed by variant)."""

    name: str
    grid: Grid
    A: sp.csr_array
    b: np.ndarray
    zero: np.ndarray
    truth: np.ndarray
    tx: np.ndarray
    rx: np.ndarray
    params: dict[str, Any]
    solutions: dict[str, ReferenceSolution] = field(default_factory=dict)


def list_problems(directory: str | Path | None = None) -> list[str]:
    """Names of the stored problems (one ``<name>.json`` + ``<name>.npz`` each)."""
    folder = Path(directory) if directory is not None else REFERENCE_DIR
    return sorted(p.stem for p in folder.glob("*.json") if p.with_suffix(".npz").exists())


def load(name: str, directory: str | Path | None = None) -> ReferenceProblem:
    """Load a stored problem (arrays with ``allow_pickle=False``)."""
    folder = Path(directory) if directory is not None else REFERENCE_DIR
    json_path, npz_path = folder / f"{name}.json", folder / f"{name}.npz"
    if not json_path.exists() or not npz_path.exists():
        msg = (f"name: expected one of {list_problems(folder)}, got {name!r} "
               f"({json_path.name} / {npz_path.name} not found in {folder})")
        raise FileNotFoundError(msg)
    meta = json.loads(json_path.read_text())
    with np.load(npz_path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    A = sp.csr_array((arrays["A_data"], arrays["A_indices"], arrays["A_indptr"]),
                     shape=tuple(int(s) for s in arrays["A_shape"]))
    g = meta["grid"]
    grid = Grid(shape=tuple(g["shape"]), resolution=g["resolution"], origin=tuple(g["origin"]))
    zero = arrays["zero"].astype(bool)
    solutions = {}
    for rec in meta["solutions"]:
        key = rec["key"]
        kwargs = dict(rec["options"])
        if kwargs.pop("zero", False):
            kwargs["zero"] = zero
        solutions[key] = ReferenceSolution(
            key=key, kind=rec["kind"], kwargs=kwargs, status=rec["status"],
            x=arrays.get(f"x__{key}"), y=arrays.get(f"y__{key}"),
            objective=float(rec["objective"]) if rec["objective"] is not None else float("nan"),
            record=rec,
        )
    return ReferenceProblem(name=name, grid=grid, A=A, b=arrays["b"], zero=zero,
                            truth=arrays["truth"], tx=arrays["tx"], rx=arrays["rx"],
                            params=meta, solutions=solutions)


# -------------------------------------------------------------------------------- generation
def _laser_free(truth: np.ndarray) -> np.ndarray:
    """Free cells connected to the outside: what a laser outside would see as free (I_f)."""
    from scipy import ndimage

    labels, _ = ndimage.label(truth == 0)
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    return np.isin(labels, border[border > 0])


def variant_key(norm: str, constraint: str, boundary: str, *, zero: bool = False,
                nonneg: bool = False) -> str:
    """Key of a TV variant, e.g. ``"isotropic-ball-neumann-zero"``."""
    return f"{norm}-{constraint}-{boundary}" + ("-zero" if zero else "") + (
        "-nonneg" if nonneg else "")


def bcs_key(sigma0: float, zeta: float, *, zero: bool = False, nonneg: bool = False) -> str:
    """Key of a BCS variant, e.g. ``"bcs-noisy-zeta0.2"``."""
    return f"bcs-{'noisy' if sigma0 > 0 else 'noiseless'}-zeta{zeta:g}" + (
        "-zero" if zero else "") + ("-nonneg" if nonneg else "")


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in ("numpy", "scipy", "cvxpy", "clarabel", "seethrough"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "unknown"
    return out


def _record(key: str, kind: str, options: dict[str, Any], run: Any, A: sp.csr_array,
            b: np.ndarray) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Solve one variant; its JSON record and its arrays."""
    try:
        sol = run()
    except InfeasibleProblemError as exc:
        return ({"key": key, "kind": kind, "options": options, "status": "infeasible",
                 "objective": None, "message": str(exc), "solver": "CLARABEL",
                 "solver_version": solver_version("CLARABEL")}, {})
    cert = sol.info.get("certificate", {})
    residual = A @ sol.x.ravel() - b
    rec = {
        "key": key, "kind": kind, "options": options, "status": sol.status,
        "objective": sol.objective,
        "data_residual": float(np.linalg.norm(residual)),
        "certificate": cert,
        "solver": sol.solver, "solver_version": sol.info.get("solver_version"),
        "cvxpy_version": sol.info.get("cvxpy_version"),
        "solver_settings": sol.info.get("solver_settings"),
        "cvxpy_status": sol.info.get("cvxpy_status"),
        "n_iter": sol.n_iter, "solve_time": sol.solve_time,
    }
    if kind == "bcs":
        rec["factor"] = sol.info.get("factor")
    arrays = {f"x__{key}": sol.x}
    if kind == "tv":
        arrays[f"y__{key}"] = sol.info["y"]
    return rec, arrays


def _build_problem(spec: ProblemSpec) -> dict[str, Any]:
    from seethrough import maps, rays, sampling

    grid = Grid(shape=spec.shape, resolution=1.0)
    truth = ALPHA_OBSTACLE * maps.builtin_map(spec.map_name, spec.shape).astype(float)
    rng = np.random.default_rng(spec.seed)
    tx, rx = sampling.sample(grid, spec.strategy, rate=spec.rate, seed=rng)
    A = rays.ray_matrix(grid, tx, rx)
    b = A @ truth.ravel() + spec.sigma0 * rng.standard_normal(A.shape[0])
    return {"grid": grid, "truth": truth, "tx": tx, "rx": rx, "A": A, "b": b,
            "zero": _laser_free(truth)}


def generate_problem(spec: ProblemSpec, out_dir: Path, *, force: bool = False,
                     verbose: bool = True) -> tuple[Path, Path]:
    """Build one problem, solve every variant, write ``<name>.npz`` and ``<name>.json``."""
    import formulations
    from seethrough.outputs import atomic_file

    data = _build_problem(spec)
    grid, A, b, zero = data["grid"], data["A"], data["b"], data["zero"]
    m = A.shape[0]
    eps = ball_radius(spec.sigma0, m) if spec.sigma0 > 0 else 0.01 * float(np.linalg.norm(b))
    mu = 1.0 / spec.sigma0**2 if spec.sigma0 > 0 else 1e3
    settings = REFERENCE_SETTINGS["CLARABEL"]
    records, arrays = [], {}

    def log(text: str) -> None:
        if verbose:
            print(f"  {spec.name}: {text}", file=sys.stderr, flush=True)

    extras = [(False, False)]
    if "zero" in spec.extra_variants:
        extras.append((True, False))
    if "nonneg" in spec.extra_variants:
        extras.append((False, True))
    for use_zero, nonneg in extras:
        for norm in NORMS:
            for constraint in CONSTRAINTS:
                for boundary in BOUNDARIES:
                    key = variant_key(norm, constraint, boundary, zero=use_zero, nonneg=nonneg)
                    options = {"norm": norm, "constraint": constraint, "boundary": boundary,
                               "eps": eps if constraint == "ball" else None,
                               "mu": mu if constraint == "penalty" else None,
                               "zero": use_zero, "nonneg": nonneg}

                    def run(o: dict[str, Any] = options) -> Any:
                        kw = {**o, "zero": zero if o["zero"] else None}
                        return formulations.tv(A, b, grid, solver="CLARABEL",
                                               solver_options=settings, **kw)

                    rec, arr = _record(key, "tv", options, run, A, b)
                    records.append(rec)
                    arrays.update(arr)
                    log(f"{key}: {rec['status']}")
    sigma0_noisy = spec.sigma0 if spec.sigma0 > 0 else SIGMA0_BCS_NOISELESS_DATA
    bcs_extras = [(False, False)] + ([(True, False)] if "zero" in spec.extra_variants else [])
    if "nonneg" in spec.extra_variants:
        bcs_extras.append((False, True))
    for use_zero, nonneg in bcs_extras:
        for sigma0 in (0.0, sigma0_noisy):
            for zeta in (ZETA_SMALL, ZETA_LARGE):
                key = bcs_key(sigma0, zeta, zero=use_zero, nonneg=nonneg)
                options = {"zeta": zeta, "sigma": SIGMA_CELL, "sigma0": sigma0,
                           "zero": use_zero, "nonneg": nonneg}

                def run(o: dict[str, Any] = options) -> Any:
                    kw = {**o, "zero": zero if o["zero"] else None}
                    return formulations.bcs_map(A, b, grid, solver="CLARABEL",
                                                solver_options=settings, **kw)

                rec, arr = _record(key, "bcs", options, run, A, b)
                records.append(rec)
                arrays.update(arr)
                log(f"{key}: {rec['status']}")

    meta = {
        "format_version": FORMAT_VERSION,
        "name": spec.name,
        "description": spec.description,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": "python -m formulations.reference --force",
        "versions": _versions(),
        "grid": {"shape": list(grid.shape), "resolution": grid.resolution,
                 "origin": list(grid.origin)},
        "map": spec.map_name,
        "alpha_obstacle": ALPHA_OBSTACLE,
        "strategy": spec.strategy,
        "rate": spec.rate,
        "m": int(m),
        "seed": spec.seed,
        "sigma0": spec.sigma0,
        "rank_A": int(np.linalg.matrix_rank(A.toarray())),
        "eps": eps,
        "mu": mu,
        "zero": "free cells connected to the grid border (what a laser outside sees free)",
        "solver_settings": {"CLARABEL": settings, "version": solver_version("CLARABEL")},
        "npz": f"{spec.name}.npz",
        "solutions": records,
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    npz_path, json_path = out_dir / f"{spec.name}.npz", out_dir / f"{spec.name}.json"
    with atomic_file(npz_path, force=force) as tmp:
        with open(tmp, "wb") as handle:
            np.savez_compressed(
                handle, A_data=A.data, A_indices=A.indices, A_indptr=A.indptr,
                A_shape=np.array(A.shape), b=b, truth=data["truth"], tx=data["tx"],
                rx=data["rx"], zero=zero, **arrays)
    with atomic_file(json_path, force=force) as tmp:
        tmp.write_text(json.dumps(meta, indent=1, default=_json_default) + "\n")
    for path in (npz_path, json_path):
        path.chmod(0o644)  # the temporary files were private
    return npz_path, json_path


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    msg = f"cannot store {type(value).__name__} in JSON"
    raise TypeError(msg)


def generate(out_dir: str | Path | None = None, *, names: Any = None, force: bool = False,
             verbose: bool = True) -> list[Path]:
    """(Re)generate the reference problems (all, or those in ``names``).

    Parameters
    ----------
    out_dir : path, optional
        Default: the repository's ``reference/``.
    names : iterable of str, optional
        Subset of :data:`PROBLEMS` by name.
    force : bool
        Replace existing files (otherwise ``FileExistsError``).
    """
    folder = Path(out_dir) if out_dir is not None else REFERENCE_DIR
    known = {spec.name: spec for spec in PROBLEMS}
    chosen = list(known) if names is None else list(names)
    unknown = [n for n in chosen if n not in known]
    if unknown:
        msg = f"names: expected names from {sorted(known)}, got {unknown}"
        raise ValueError(msg)
    if not force:
        existing = [p for n in chosen for p in (folder / f"{n}.npz", folder / f"{n}.json")
                    if p.exists()]
        if existing:
            msg = f"{existing[0]} already exists; pass force=True (--force) to replace it"
            raise FileExistsError(msg)
    paths: list[Path] = []
    for name in chosen:
        paths.extend(generate_problem(known[name], folder, force=force, verbose=verbose))
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m formulations.reference",
        description="Regenerate the reference problems and their cvxpy solutions.")
    parser.add_argument("--out", default=None, help="output folder (default: reference/)")
    parser.add_argument("--only", nargs="+", default=None, metavar="NAME",
                        help="problems to regenerate (default: all)")
    parser.add_argument("--force", action="store_true", help="replace existing files")
    parser.add_argument("--list", action="store_true", help="list the problem names and exit")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    if args.list:
        for spec in PROBLEMS:
            print(f"{spec.name}: {spec.description}")
        return 0
    try:
        paths = generate(args.out, names=args.only, force=args.force, verbose=not args.quiet)
    except (ValueError, FileExistsError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for path in paths:
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
