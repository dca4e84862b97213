"""``seethrough report``: Markdown + PNG reports from experiment results."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

EPILOG = """examples:
  seethrough report fig6_noiseless            # reads results/fig6_noiseless/results.csv
  seethrough report --results-root runs fig6_noiseless fig7_noisy
  seethrough report                           # every experiment with results
"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report",
        help="write reports/NAME.md (tables, plots, parameters) from results",
        description="Write a Markdown report with PNG plots for each named experiment.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("names", nargs="*", help="experiments (default: all with results)")
    p.add_argument("--results-root", default="results",
                   help="folder holding NAME/results.csv (default: results)")
    p.add_argument("--out", default="reports", help="report folder (default: reports)")
    p.add_argument("--force", action="store_true",
                   help="replace existing reports (keeping their command and notes)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import pandas as pd

    from experiments import registry
    from experiments.report import report_header, write_report

    root = Path(args.results_root)
    names = args.names or [n for n in registry.names() if (root / n / "results.csv").exists()]
    if not names:
        msg = f"names: expected experiments with results under {root}/NAME/results.csv, found none"
        raise ValueError(msg)
    for name in names:
        registry.get(name)
        path = root / name / "results.csv"
        if not path.exists():
            msg = f"{path}: no results for experiment {name!r}; run `seethrough experiment {name}`"
            raise FileNotFoundError(msg)
        try:
            df = pd.read_csv(path)
        except (pd.errors.EmptyDataError, pd.errors.ParserError, UnicodeDecodeError) as exc:
            msg = f"{path}: not a results table ({exc})"
            raise ValueError(msg) from exc
        # A report replaced keeps its "Reproduce with" command and its notes.
        command, notes = report_header(Path(args.out) / f"{name}.md")
        try:
            md = write_report(name, df, out_dir=args.out, force=args.force, command=command,
                              notes=notes)
        except ValueError as exc:
            msg = f"{path}: {exc}"
            raise ValueError(msg) from exc
        print(f"wrote {md}", file=sys.stderr)
    return 0
