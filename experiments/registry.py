"""Declarative experiment definitions.

An :class:`Experiment` is a name, a trial function and a parameter grid.  A
*task* is one point of the grid and one trial index; the trial function gets
the task's parameters and a seed and returns one row (a dict) or several
rows (a list of dicts) of a tidy table.  The runner
(:mod:`experiments.runner`) turns tasks into a pandas DataFrame.

Seeds are derived from ``(experiment name, trial index)`` only, so

* the result of a task never depends on the number of workers or on the
  backend (joblib, Dask, serial), and
* all grid points of one trial index share their random draws (common random
  numbers), which makes method comparisons paired.
"""

from __future__ import annotations

import itertools
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

TrialFunction = Callable[..., "dict[str, Any] | list[dict[str, Any]]"]


@dataclass(frozen=True)
class Experiment:
    """One experiment.

    Parameters
    ----------
    name : str
        Registry key, also the results and report file name.
    trial : callable
        ``trial(seed: int, **params) -> dict | list[dict]``; must be a
        module-level function (it is pickled to worker processes).
    grid : mapping of str to sequence
        Declarative parameter grid: the tasks are the Cartesian product.
    quick_grid : mapping or None
        Overrides of ``grid`` entries for the quick mode (CI).
    trials : int
        Default number of trials per grid point.
    description : str
        One line shown by ``seethrough experiment --list``.
    plot : callable or None
        ``plot(df, out_dir) -> list[Path]`` writing the report's figures.
    """

    name: str
    trial: TrialFunction
    grid: Mapping[str, Sequence[Any]]
    quick_grid: Mapping[str, Sequence[Any]] | None = None
    trials: int = 5
    quick_trials: int = 1
    description: str = ""
    plot: Callable[..., Any] | None = None
    group_by: Sequence[str] = field(default_factory=tuple)
    metrics: Sequence[str] = field(default_factory=tuple)

    def points(self, *, quick: bool = False) -> list[dict[str, Any]]:
        """The grid points, in a stable order."""
        grid = dict(self.grid)
        if quick and self.quick_grid:
            grid.update(self.quick_grid)
        keys = list(grid)
        return [dict(zip(keys, values, strict=True)) for values in itertools.product(
            *(list(grid[k]) for k in keys))]


def trial_seed(experiment: str, trial: int) -> int:
    """Seed of trial ``trial`` of ``experiment`` (independent of workers and backend)."""
    entropy = [zlib.crc32(experiment.encode("utf-8")), int(trial)]
    return int(np.random.SeedSequence(entropy).generate_state(1, dtype=np.uint32)[0])


REGISTRY: dict[str, Experiment] = {}


def register(experiment: Experiment) -> Experiment:
    """Add ``experiment`` to the registry (name must be new)."""
    if experiment.name in REGISTRY and REGISTRY[experiment.name] is not experiment:
        msg = f"experiment name {experiment.name!r} is already registered"
        raise ValueError(msg)
    REGISTRY[experiment.name] = experiment
    return experiment


def get(name: str) -> Experiment:
    """Look up a registered experiment by name (ValueError listing the known ones)."""
    _load_builtin()
    if name not in REGISTRY:
        known = ", ".join(sorted(REGISTRY)) or "none"
        msg = f"experiment: expected one of {known}, got {name!r}"
        raise ValueError(msg)
    return REGISTRY[name]


def names() -> list[str]:
    """Names of the registered experiments."""
    _load_builtin()
    return sorted(REGISTRY)


# Modules that define the built-in experiments; each calls `register` at import.
BUILTIN_MODULES: tuple[str, ...] = (
    "experiments.calibration",
    "experiments.adaptive",
    "experiments.paper",
    "experiments.verification",
    "experiments.random_problems",
    "experiments.bcs_random_problems",
)


def _load_builtin() -> None:
    import importlib

    for mod in BUILTIN_MODULES:
        importlib.import_module(mod)
