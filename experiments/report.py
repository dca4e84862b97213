"""Reports from experiment tables: Markdown + PNG + CSV in ``reports/``.

A report has the summary table (mean, median and a 95 % interval over
trials for every metric and group), the figures the experiment draws, the
parameters, the package versions and the date.  ``reports/README.md``
indexes every report present.  Files are written to temporary names and
renamed; an existing report is replaced only when asked (``force``).
"""

from __future__ import annotations

import datetime as _dt
import importlib.metadata
import os
import re
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats

from experiments.registry import Experiment, get

PACKAGES = ("seethrough", "numpy", "scipy", "pandas", "cvxpy", "clarabel", "numba")


def versions() -> dict[str, str]:
    """Versions of the packages a result depends on."""
    out = {}
    for name in PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def summarise(df: pd.DataFrame, group_by: Sequence[str], metrics: Sequence[str]) -> pd.DataFrame:
    """Mean, median and a 95 % t-interval of the mean of each metric per group.

    With one trial the interval is undefined and reported as NaN.
    """
    group_by = [g for g in group_by if g in df.columns]
    metrics = [m for m in metrics if m in df.columns]
    rows = []
    groups = df.groupby(group_by, sort=False, dropna=False) if group_by else [((), df)]
    for key, part in groups:
        key = key if isinstance(key, tuple) else (key,)
        row: dict[str, Any] = dict(zip(group_by, key, strict=True))
        row["n_trials"] = int(part["trial"].nunique()) if "trial" in part else len(part)
        for m in metrics:
            v = pd.to_numeric(part[m], errors="coerce").dropna().to_numpy(float)
            row[f"{m}_mean"] = float(v.mean()) if v.size else np.nan
            row[f"{m}_median"] = float(np.median(v)) if v.size else np.nan
            if v.size > 1:
                half = stats.t.ppf(0.975, v.size - 1) * v.std(ddof=1) / np.sqrt(v.size)
                row[f"{m}_ci_low"], row[f"{m}_ci_high"] = row[f"{m}_mean"] - half, row[
                    f"{m}_mean"] + half
            else:
                row[f"{m}_ci_low"] = row[f"{m}_ci_high"] = np.nan
        rows.append(row)
    return pd.DataFrame(rows)


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def _write_csv(path: Path, df: pd.DataFrame) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    df.to_csv(tmp, index=False)
    os.replace(tmp, path)


def _markdown_table(df: pd.DataFrame, floatfmt: str = ".4g") -> str:
    cols = list(df.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, r in df.iterrows():
        cells = []
        for c in cols:
            v = r[c]
            if isinstance(v, float | np.floating):
                cells.append("" if np.isnan(v) else format(float(v), floatfmt))
            else:
                cells.append(str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_report(
    experiment: str | Experiment,
    df: pd.DataFrame,
    *,
    out_dir: str | os.PathLike[str] = "reports",
    command: str | None = None,
    notes: str = "",
    force: bool = False,
) -> Path:
    """Write ``out_dir/NAME.md`` (+ ``NAME.csv``, ``NAME_summary.csv``, PNGs).

    Everything is made in a temporary folder beside the report and moved into
    place at the end, so a failure leaves the previous report as it was.  An
    existing ``NAME.md`` is replaced only with ``force=True``.  ``df`` must
    have the experiment's grid columns and metrics (``ValueError`` naming the
    missing ones).

    Returns the path of the Markdown file.
    """
    exp = get(experiment) if isinstance(experiment, str) else experiment
    out = Path(out_dir)
    md = out / f"{exp.name}.md"
    if md.exists() and not force:
        msg = f"{md} already exists; pass force=True (--force) to replace the report"
        raise FileExistsError(msg)
    missing = [c for c in (*exp.group_by, *exp.metrics) if c not in df.columns]
    if missing:
        msg = (f"results: expected the columns of experiment {exp.name!r} "
               f"({', '.join(map(str, missing))} missing), got {', '.join(map(str, df.columns))}")
        raise ValueError(msg)
    out.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{exp.name}.", suffix=".tmp", dir=out))
    try:
        _write_report_files(exp, df, staging, command=command, notes=notes)
        for f in sorted(staging.iterdir()):
            os.replace(f, out / f.name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    write_index(out)
    return md


def report_header(md: str | os.PathLike[str]) -> tuple[str | None, str]:
    """The "Reproduce with" command and the notes of an existing report (None, "" if none).

    ``seethrough report --force`` passes them on, so that regenerating a report from
    new results keeps how it was made and what its table means.
    """
    path = Path(md)
    if not path.exists():
        return None, ""
    text = path.read_text(encoding="utf-8")
    head = text.split("\n## Summary", 1)[0]
    command = None
    found = re.search(r"\nReproduce with:\n\n```bash\n(.*?)\n```\n", head, re.S)
    if found:
        command = found.group(1)
        head = head[found.end():]
    else:
        # Without a command the notes follow the "Generated ..." line.
        gen = re.search(r"\nGenerated [^\n]*\n", head)
        head = head[gen.end():] if gen else ""
    return command, head.strip()


def _write_report_files(exp: Experiment, df: pd.DataFrame, out: Path, *, command: str | None,
                        notes: str) -> None:
    metrics = list(exp.metrics) or [c for c in df.columns if df[c].dtype.kind in "fi"
                                    and c not in ("trial", "seed")]
    summary = summarise(df, exp.group_by, metrics)
    _write_csv(out / f"{exp.name}.csv", df)
    _write_csv(out / f"{exp.name}_summary.csv", summary)
    figures: list[Path] = []
    if exp.plot is not None:
        figures = [Path(p) for p in exp.plot(df, out) or []]
    grid = {k: list(v) for k, v in exp.grid.items()}
    n_trials = df["trial"].nunique() if "trial" in df else len(df)
    lines = [
        f"# {exp.name}",
        "",
        exp.description,
        "",
        f"Generated {_dt.date.today().isoformat()} from {n_trials} trial(s) per grid point,"
        f" {len(df)} rows.",
    ]
    if command:
        lines += ["", "Reproduce with:", "", "```bash", command, "```"]
    if notes:
        lines += ["", notes]
    lines += ["", "## Summary (mean, median, 95 % t-interval of the mean over trials)", ""]
    show = [c for c in summary.columns if not c.endswith(("_ci_low", "_ci_high"))]
    lines.append(_markdown_table(summary[show]))
    ci_cols = [c for c in summary.columns if c.endswith(("_ci_low", "_ci_high"))]
    if ci_cols and summary[ci_cols].notna().any().any():
        lines += ["", "95 % intervals:", "", _markdown_table(summary[list(exp.group_by)
                                                                    + ci_cols])]
    for fig in figures:
        lines += ["", f"![{fig.stem}]({fig.name})"]
    lines += ["", "## Parameters", "", "```", *(f"{k}: {v}" for k, v in grid.items()), "```"]
    lines += ["", "## Package versions", "", *(f"- {k} {v}" for k, v in versions().items())]
    lines += ["", f"Raw table: [{exp.name}.csv]({exp.name}.csv); summary: "
                  f"[{exp.name}_summary.csv]({exp.name}_summary.csv)", ""]
    _write_text(out / f"{exp.name}.md", "\n".join(lines))


def write_index(out_dir: str | os.PathLike[str] = "reports") -> Path:
    """(Re)write ``reports/README.md`` listing every report in the folder."""
    out = Path(out_dir)
    entries = []
    for md in sorted(out.glob("*.md")):
        if md.name == "README.md":
            continue
        first = md.read_text(encoding="utf-8").splitlines()[:3]
        desc = next((ln for ln in first[1:] if ln.strip()), "")
        entries.append(f"- [{md.stem}]({md.name}){': ' + desc if desc else ''}")
    text = "\n".join(["# Reports", "", "Generated by `seethrough report`; one file per experiment.",
                      "", *entries, ""])
    path = out / "README.md"
    _write_text(path, text)
    return path
