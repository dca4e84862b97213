"""``seethrough experiment``: run a tradeoff experiment into a results table."""

from __future__ import annotations

import argparse
import sys

EPILOG = """examples:
  seethrough experiment --list
  seethrough experiment fig6_noiseless --trials 5 --jobs 2 --out results/fig6_noiseless
  seethrough experiment fig6_noiseless --out results/fig6_noiseless --resume
  seethrough experiment fig6_noiseless --dask tcp://127.0.0.1:8786 --out results/fig6_noiseless
  seethrough experiment fig13_integrated --quick --out results/quick --force

Every finished trial is appended to OUT/results.csv at once; a killed run continues
with --resume and loses nothing. Seeds come from (experiment, trial index), so the
table does not depend on --jobs or on the backend.
"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "experiment",
        help="run a tradeoff experiment (tidy table of trials)",
        description="Run a registered experiment; one row per trial in OUT/results.csv.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("name", nargs="?", help="experiment name (see --list)")
    p.add_argument("--list", action="store_true", help="list the experiments and exit")
    p.add_argument("--trials", type=int, default=None, help="trials per grid point")
    p.add_argument("--jobs", type=int, default=1, help="joblib worker processes (-1: all cores)")
    p.add_argument("--dask", metavar="ADDRESS", default=None,
                   help="Dask scheduler address, e.g. tcp://HOST:8786 (instead of --jobs)")
    p.add_argument("--out", default=None, help="results folder (default: results/NAME)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run")
    p.add_argument("--force", action="store_true",
                   help="replace existing results (and, with --report, the report)")
    p.add_argument("--quick", action="store_true", help="small grid for a quick check (CI)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--report", action="store_true",
                   help="also write reports/NAME.md from the results")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from experiments import registry
    from experiments.runner import run_experiment

    if args.list:
        for name in registry.names():
            print(f"{name:28s} {registry.get(name).description}")
        return 0
    if not args.name:
        msg = "name: expected an experiment name (see seethrough experiment --list), got nothing"
        raise ValueError(msg)
    out = args.out or f"results/{args.name}"
    if args.report:
        from seethrough.outputs import check_target

        registry.get(args.name)  # an unknown name is named before the report path
        check_target(f"reports/{args.name}.md", force=args.force, name="--report")
    df = run_experiment(args.name, trials=args.trials, jobs=args.jobs, dask=args.dask, out=out,
                        resume=args.resume, force=args.force, quick=args.quick,
                        progress=not args.quiet)
    print(f"{len(df)} rows in {out}/results.csv", file=sys.stderr)
    if args.report:
        from experiments.report import write_report

        md = write_report(args.name, df, command=" ".join(["seethrough", *sys.argv[1:]]),
                          force=args.force)
        print(f"report: {md}", file=sys.stderr)
    return 0
