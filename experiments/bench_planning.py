"""Benchmark of one adaptive step (Sec. VII): scoring every candidate pair + BCS update.

At 64 × 64 with P = 256 positions on the square route (24 576 candidate pairs on
different sides), after m measurements, times side by side (medians over repeats):

``score``        Eq. 21 for every candidate: :meth:`Planner.next_pair` (one sparse
                 matrix–vector product over the prebuilt :class:`CandidateSet`, mask,
                 argmax);
``score_retrace`` the same scores with the candidate rays traced again (what a
                 per-step ``ray_matrix`` call would cost);
``update``       :meth:`GaussianPosterior.add`: the rank-one (bordered Cholesky)
                 update of the posterior mean and variance, O(n·m);
``sherman``      the alternative: a dense Σ̂ (n × n) updated by Sherman–Morrison, O(n²);
``resolve``      a full re-factorisation of the posterior from all m rows, O(m²n);
``step``         ``score`` + ``update`` (the target: < 50 ms).

Run ``python -m experiments.bench_planning`` (``--rates 3 10 18 --repeats 7``).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Iterator, Sequence

import numpy as np
import pandas as pd
import scipy.linalg.blas as blas

from seethrough.grid import Grid
from seethrough.planning import CandidateSet, GaussianPosterior, Planner
from seethrough.rays import ray_matrix
from seethrough.sampling import n_measurements, square_route


def _median_time(fn: Callable[..., object], repeats: int, *args: object) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn(*args)
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def _retrace(grid: Grid, cand: CandidateSet, weights: np.ndarray) -> None:
    pos = cand.route.positions
    ray_matrix(grid, pos[cand.i], pos[cand.j]) @ weights


def _update(post: GaussianPosterior, cand: CandidateSet, spare: Iterator[int],
            alpha: np.ndarray) -> None:
    k = int(next(spare))
    row = cand.A[[k]]
    post.add(row, float((row @ alpha)[0]))


def _sherman_morrison(Sigma: np.ndarray, phi: np.ndarray, noise_var: float) -> None:
    u = Sigma @ phi
    blas.dger(-1.0 / (noise_var + phi @ u), u, u, a=Sigma, overwrite_a=1)


def run(*, shape: tuple[int, int] = (64, 64), n_positions: int = 256,
        rates: Sequence[float] = (3.0, 10.0, 18.0), repeats: int = 7, zeta: float = 0.2,
        seed: int = 0, sherman: bool = True) -> pd.DataFrame:
    """Median seconds of each operation after ``rate`` % measurements (one row each)."""
    grid = Grid(shape)
    route = square_route(grid, n_positions=n_positions)
    t = time.perf_counter()
    cand = CandidateSet.build(grid, route)
    build = time.perf_counter() - t
    rng = np.random.default_rng(seed)
    alpha = np.zeros(grid.shape)
    alpha[grid.ny // 4: grid.ny // 2, grid.nx // 4: 3 * grid.nx // 4] = 1.0
    rows = []
    for rate in rates:
        m = n_measurements(grid, rate)
        pick = rng.choice(len(cand), m + repeats + 1, replace=False)
        A, spare = cand.A[pick[:m]], pick[m:]
        y = A @ alpha.ravel()
        t = time.perf_counter()
        post = GaussianPosterior(grid, zeta=zeta, sigma0=0.0, sigma=1.0, A=A, y=y,
                                 capacity=m + repeats + 2)
        resolve = time.perf_counter() - t
        planner = Planner(cand, rule="variance", posterior=post)
        for k in pick[:m]:
            planner.record(cand.A[[k]], candidate=int(k))
        planner.next_pair()  # warm the static admissible-pair cache
        score = _median_time(planner.next_pair, repeats)
        score_retrace = _median_time(_retrace, max(1, repeats // 3), grid, cand,
                                     post.variance.ravel())
        upd = _median_time(_update, repeats, post, cand, iter(spare.tolist()), alpha.ravel())
        row = {"rate": rate, "m": m, "n": grid.n, "candidates": len(cand),
               "build_candidates_s": build, "score_s": score,
               "score_retrace_s": score_retrace, "update_s": upd,
               "resolve_s": resolve, "step_s": score + upd}
        if sherman:
            # Dense Σ̂ (n × n) of the same posterior; Sherman–Morrison per new row.
            Wt = post._Wt[:, : post.m]  # noqa: SLF001
            Sigma = np.asfortranarray(post.prior_apply(np.eye(grid.n)) - Wt @ Wt.T)
            phi = cand.A[[int(spare[-1])]].toarray().ravel()
            row["sherman_s"] = _median_time(_sherman_morrison, max(1, repeats // 2), Sigma, phi,
                                            post.noise_var)
            del Sigma
        rows.append(row)
    df = pd.DataFrame(rows)
    df["step_vs_target"] = df["step_s"] / 0.050
    df["sherman_over_update"] = df.get("sherman_s", np.nan) / df["update_s"]
    df["retrace_over_score"] = df["score_retrace_s"] / df["score_s"]
    return df


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shape", type=int, nargs=2, default=(64, 64), metavar=("NY", "NX"))
    parser.add_argument("--n-positions", type=int, default=256)
    parser.add_argument("--rates", type=float, nargs="+", default=(3.0, 10.0, 18.0))
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--no-sherman", action="store_true", help="skip the dense n×n variant")
    args = parser.parse_args(argv)
    df = run(shape=tuple(args.shape), n_positions=args.n_positions, rates=args.rates,
             repeats=args.repeats, sherman=not args.no_sherman)
    with pd.option_context("display.width", 200, "display.max_columns", 30):
        print(df.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print("(seconds, medians; step = score + update, target 0.050 s at 64x64, P = 256)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
