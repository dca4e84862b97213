"""Benchmark of the ray matrix Φ (``seethrough.rays.ray_matrix``, Eq. 1-2).

Random TX/RX pairs with endpoints drawn uniformly in the grid's rectangle
widened by a quarter of its size on every side (so many segments are clipped
and some miss the grid).  Each method first makes one untimed-for-the-median
call on the same rays (for numba: the compile / cache-load call); it is kept in
the table with ``warmup=True`` and left out of the medians.

Run ``python -m experiments.bench_rays`` (``--compare`` also times the numpy
implementation on the same rays, side by side).
"""

from __future__ import annotations

import argparse
import time
import tracemalloc
from collections.abc import Sequence

import numpy as np
import pandas as pd

from seethrough import Grid
from seethrough.rays import ray_matrix


def random_rays(grid: Grid, n_rays: int, *, margin: float = 0.25, seed=0):
    """``(tx, rx)``: endpoints uniform in the grid widened by ``margin`` of its size per side."""
    rng = np.random.default_rng(seed)
    xmin, xmax, ymin, ymax = grid.extent
    wx, wy = margin * (xmax - xmin), margin * (ymax - ymin)
    lo, hi = [xmin - wx, ymin - wy], [xmax + wx, ymax + wy]
    return rng.uniform(lo, hi, (n_rays, 2)), rng.uniform(lo, hi, (n_rays, 2))


def run(
    *,
    n_rays: int = 100_000,
    shape: tuple[int, int] = (256, 256),
    repeats: int = 5,
    seed: int = 0,
    methods: Sequence[str] = ("numba",),
) -> pd.DataFrame:
    """Time ``ray_matrix`` on ``n_rays`` random rays over a grid of ``shape`` unit cells.

    Returns
    -------
    pandas.DataFrame
        One row per call: ``method, repeat, warmup, n_rays, shape, seconds,
        rays_per_second, nnz, peak_mib`` (``repeat`` 0 is the warm-up call,
        ``warmup=True``; medians should use the other rows).  ``peak_mib`` is
        the peak of memory allocated during the call (tracemalloc, which sees
        numpy's buffers).
    """
    grid = Grid(shape=shape)
    tx, rx = random_rays(grid, n_rays, seed=seed)
    rows = []
    for method in methods:
        for rep in range(repeats + 1):
            tracemalloc.start()
            t = time.perf_counter()
            phi = ray_matrix(grid, tx, rx, method=method)
            seconds = time.perf_counter() - t
            _, peak = tracemalloc.get_traced_memory()
            tracemalloc.stop()
            rows.append(
                {
                    "method": method,
                    "repeat": rep,
                    "warmup": rep == 0,
                    "n_rays": n_rays,
                    "shape": f"{shape[0]}x{shape[1]}",
                    "seconds": seconds,
                    "rays_per_second": n_rays / seconds,
                    "nnz": phi.nnz,
                    "peak_mib": peak / 2**20,
                }
            )
            del phi
    return pd.DataFrame(rows)


def summarize(df: pd.DataFrame) -> pd.DataFrame:
    """Median seconds, rays/s and peak memory per method, warm-up calls excluded."""
    timed = df[~df["warmup"]]
    out = timed.groupby("method", sort=False).agg(
        n_rays=("n_rays", "first"),
        shape=("shape", "first"),
        repeats=("seconds", "size"),
        median_seconds=("seconds", "median"),
        median_rays_per_second=("rays_per_second", "median"),
        nnz=("nnz", "first"),
        peak_mib=("peak_mib", "median"),
    )
    first = df[df["warmup"]].set_index("method")["seconds"]
    out["first_call_seconds"] = first.reindex(out.index)
    out["ratio_to_fastest"] = out["median_seconds"] / out["median_seconds"].min()
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-rays", type=int, default=100_000)
    parser.add_argument("--shape", type=int, nargs=2, default=(256, 256), metavar=("NY", "NX"))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--compare", action="store_true", help="also time method='numpy' on the same rays"
    )
    args = parser.parse_args(argv)
    methods = ("numba", "numpy") if args.compare else ("numba",)
    df = run(
        n_rays=args.n_rays, shape=tuple(args.shape), repeats=args.repeats, seed=args.seed,
        methods=methods,
    )
    summary = summarize(df)
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        print(summary.to_string(float_format=lambda v: f"{v:.4g}"))
    print("(medians exclude the first call of each method: numba compile / cache load)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
