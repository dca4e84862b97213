"""``reports/reproduction.md``: the paper's qualitative claims against the experiment tables.

Each claim of Sec. VI-VIII becomes one row, decided by one rule for all claims
(stated in the report): every claim is a set of comparisons "A has a smaller
mean error than B" (means over the trials of the table, at each grid point,
for both NMSEs — of α̂ and of the binary map x̂ — and, for Fig. 13, the
misclassified hidden cells).  Means closer than :data:`TIE` tie (two exact
reconstructions) and decide nothing.  A claim is

* **reproduced** when no comparison fails (and at least one holds),
* **partly** when at least as many hold as fail,
* **not reproduced** when more fail than hold, or none holds,
* **not run** when its table is absent.

The tables are the raw CSVs that ``seethrough report`` copies into
``reports/`` (``reports/NAME.csv``).  Nothing is tuned per claim: the claims
read the experiments as registered in :mod:`experiments.paper` and
:mod:`experiments.adaptive`.

Run::

    python -m experiments.reproduction            # reads and writes reports/
    python -m experiments.reproduction --reports DIR
"""

from __future__ import annotations

import argparse
import datetime as _dt
import math
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

NMSES = ("nmse_alpha", "nmse_binary")
_SHORT = {"nmse_alpha": "NMSE α", "nmse_binary": "NMSE x", "hidden_misclassified":
          "wrong in I_u", "misclassified": "wrong cells"}

REPRODUCED, PARTLY, NOT_REPRODUCED, NOT_RUN = "reproduced", "partly", "not reproduced", "not run"
TIE = 1e-9
"""Two means closer than this (absolute; NMSEs and cell counts) are a tie, e.g. two exact
reconstructions whose NMSEs differ at 1e-31."""


@dataclass
class Comparison:
    """``better`` should have a smaller mean ``metric`` than ``worse`` at ``point``."""

    point: str
    metric: str
    better: str
    worse: str
    better_mean: float
    worse_mean: float
    n_better: int
    n_worse: int

    @property
    def tie(self) -> bool:
        """Equal to rounding (e.g. both reconstructions exact): neither better."""
        return bool(abs(self.better_mean - self.worse_mean) <= TIE)

    @property
    def holds(self) -> bool:
        return bool(self.better_mean < self.worse_mean) and not self.tie

    @property
    def fails(self) -> bool:
        return not self.holds and not self.tie

    def text(self) -> str:
        mark = "yes" if self.holds else ("tie" if self.tie else "**no**")
        return (f"{self.point}: {_SHORT.get(self.metric, self.metric)} {self.better} "
                f"{_fmt(self.better_mean)} < {self.worse} {_fmt(self.worse_mean)}: {mark}")


@dataclass
class Claim:
    """One qualitative claim of the paper and the evidence found for it."""

    key: str
    text: str
    source: str
    tables: tuple[str, ...]
    status: str = NOT_RUN
    numbers: str = ""
    trials: str = ""
    comparisons: list[Comparison] = field(default_factory=list)
    details: list[str] = field(default_factory=list)


def _fmt(v: float) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    if v == 0:
        return "0"
    a = abs(v)
    return f"{v:.2e}" if a < 1e-3 or a >= 1e4 else f"{v:.3g}"


def verdict(comparisons: Sequence[Comparison]) -> str:
    """The one rule over the decided (non-tied) comparisons.

    None fails (and one holds) → reproduced; at least as many hold as fail →
    partly; more fail than hold → not reproduced.  All tied → not reproduced
    (the claimed difference is absent).
    """
    if not comparisons:
        return NOT_RUN
    holds = sum(c.holds for c in comparisons)
    fails = sum(c.fails for c in comparisons)
    if holds == 0:
        return NOT_REPRODUCED
    if fails == 0:
        return REPRODUCED
    return PARTLY if holds >= fails else NOT_REPRODUCED


def _mean(df: pd.DataFrame, metric: str, **where: Any) -> tuple[float, int]:
    part = df
    for k, v in where.items():
        part = part[part[k] == v]
    vals = pd.to_numeric(part[metric], errors="coerce").dropna()
    return (float(vals.mean()) if len(vals) else math.nan), int(len(vals))


def _compare(df: pd.DataFrame, point: str, metric: str, better: dict[str, Any],
             worse: dict[str, Any], names: tuple[str, str], **where: Any) -> Comparison:
    b, nb = _mean(df, metric, **where, **better)
    w, nw = _mean(df, metric, **where, **worse)
    return Comparison(point, metric, names[0], names[1], b, w, nb, nw)


def _trials(df: pd.DataFrame) -> int:
    return int(df["trial"].nunique()) if "trial" in df else len(df)


def _load(reports: Path, name: str) -> pd.DataFrame | None:
    path = reports / f"{name}.csv"
    return pd.read_csv(path) if path.exists() else None


def main_rows(df: pd.DataFrame) -> pd.DataFrame:
    """The rows the claims read: BCS with the project's default stopping (hold-out).

    Rows of Algorithm 1's printed stopping rule (``bcs_stopping == "tol"``,
    fig4_5 only) are reported separately (:func:`printed_rule_note`).
    """
    if "bcs_stopping" not in df:
        return df
    return df[df["bcs_stopping"] != "tol"]


def printed_rule_note(tabs: dict[str, pd.DataFrame]) -> list[str]:
    """BCS with the printed stopping rule next to the hold-out default, where both ran."""
    lines = []
    for name, df in tabs.items():
        if "bcs_stopping" not in df or not (df["bcs_stopping"] == "tol").any():
            continue
        bcs = df[df["method"] == "bcs"]
        for (rate, sampling), part in bcs.groupby(["rate", "sampling"]):
            cells = []
            for stop in ("holdout", "tol"):
                p = part[part["bcs_stopping"] == stop]
                if p.empty:
                    continue
                cells.append(f"{stop}: NMSE α {_fmt(float(p['nmse_alpha'].mean()))}, x "
                             f"{_fmt(float(p['nmse_binary'].mean()))}, EM iterations "
                             f"{_fmt(float(p['n_iter'].mean()))}")
            lines.append(f"- {name}, BCS {sampling} {rate:g} %: " + "; ".join(cells))
    return lines


def _label(method: str, sampling: str) -> str:
    return f"{method.upper()} {sampling}"


# --- the claims ----------------------------------------------------------------------------


def claim_tv_perfect(tabs: dict[str, pd.DataFrame]) -> Claim:
    c = Claim("tv_perfect", "Coordinated TV reconstructs the map perfectly with 10 % noiseless "
              "measurements", "Sec. VI, Fig. 4", ("fig4_5_reconstructions", "fig6_noiseless"))
    parts = []
    for name in c.tables:
        df = tabs.get(name)
        if df is None:
            continue
        sel = df[(df["method"] == "tv") & (df["sampling"] == "coordinated") & (df["rate"] == 10)
                 & (df["sigma0"] == 0)]
        if not sel.empty:
            parts.append((name, sel))
    if not parts:
        return c
    ok = all(int(s["misclassified"].max()) == 0 for _, s in parts)
    c.status = REPRODUCED if ok else NOT_REPRODUCED
    c.numbers = "; ".join(
        f"{name}: wrong cells max {int(s['misclassified'].max())}, NMSE α max "
        f"{_fmt(float(s['nmse_alpha'].max()))}, NMSE x max {_fmt(float(s['nmse_binary'].max()))}"
        for name, s in parts)
    c.trials = ", ".join(f"{_trials(s)} ({name})" for name, s in parts)
    c.details.append("Rule for this claim: perfect = no misclassified cell in any trial "
                     "(x̂ = x exactly).")
    return c


def _noiseless_points(tabs: dict[str, pd.DataFrame]) -> list[tuple[str, pd.DataFrame, float]]:
    out = []
    for name in ("fig4_5_reconstructions", "fig6_noiseless"):
        df = tabs.get(name)
        if df is None:
            continue
        df = df[df["sigma0"] == 0]
        for rate in sorted(df["rate"].unique()):
            out.append((name, df, float(rate)))
    return out


def claim_coordinated_beats_random(tabs: dict[str, pd.DataFrame]) -> Claim:
    c = Claim("coordinated_beats_random", "Coordinated measurements beat random ones, for both "
              "TV and BCS (noiseless)", "Sec. VI, Figs. 4, 5, 6 left",
              ("fig4_5_reconstructions", "fig6_noiseless"))
    for name, df, rate in _noiseless_points(tabs):
        for method in ("tv", "bcs"):
            for metric in NMSES:
                c.comparisons.append(_compare(
                    df, f"{name} {rate:g} %", metric, {"sampling": "coordinated"},
                    {"sampling": "random"}, (_label(method, "coord."), _label(method, "random")),
                    method=method, rate=rate))
    return _finish(c, tabs)


def claim_bcs_beats_tv_random(tabs: dict[str, pd.DataFrame]) -> Claim:
    c = Claim("bcs_beats_tv_random", "With random measurements BCS beats TV (noiseless)",
              "Sec. VI, Figs. 4, 5, 6 left", ("fig4_5_reconstructions", "fig6_noiseless"))
    for name, df, rate in _noiseless_points(tabs):
        for metric in NMSES:
            c.comparisons.append(_compare(
                df, f"{name} {rate:g} %", metric, {"method": "bcs"}, {"method": "tv"},
                ("BCS random", "TV random"), sampling="random", rate=rate))
    return _finish(c, tabs)


def claim_fig7(tabs: dict[str, pd.DataFrame]) -> Claim:
    c = Claim("fig7_noisy", "At 15 % with σ0 = 0.1, coordinated beats random for both methods "
              "and random TV is the worst of the four", "Sec. VI, Fig. 7", ("fig7_noisy",))
    df = tabs.get("fig7_noisy")
    if df is None:
        return c
    for metric in NMSES:
        for method in ("tv", "bcs"):
            c.comparisons.append(_compare(df, "15 %, σ0 0.1", metric, {"sampling": "coordinated"},
                                          {"sampling": "random"},
                                          (_label(method, "coord."), _label(method, "random")),
                                          method=method))
        for method, sampling in (("tv", "coordinated"), ("bcs", "coordinated"),
                                 ("bcs", "random")):
            c.comparisons.append(_compare(df, "15 %, σ0 0.1", metric,
                                          {"method": method, "sampling": sampling},
                                          {"method": "tv", "sampling": "random"},
                                          (_label(method, sampling), "TV random")))
    return _finish(c, tabs)


def claim_tv_overtakes_at_high_noise(tabs: dict[str, pd.DataFrame]) -> Claim:
    c = Claim("tv_overtakes_high_noise", "At high σ0 random TV overtakes random BCS (BCS "
              "better at low σ0, TV better at the highest)", "Sec. VI, Fig. 6 right",
              ("fig6_noise",))
    df = tabs.get("fig6_noise")
    if df is None:
        return c
    sigmas = sorted(df["sigma0"].unique())
    lo, hi = float(sigmas[0]), float(sigmas[-1])
    for metric in NMSES:
        c.comparisons.append(_compare(df, f"σ0 {lo:g}", metric, {"method": "bcs"},
                                      {"method": "tv"}, ("BCS random", "TV random"),
                                      sampling="random", sigma0=lo))
        c.comparisons.append(_compare(df, f"σ0 {hi:g}", metric, {"method": "tv"},
                                      {"method": "bcs"}, ("TV random", "BCS random"),
                                      sampling="random", sigma0=hi))
    for s in sigmas:
        b = _mean(df, "nmse_alpha", method="bcs", sampling="random", sigma0=s)[0]
        t = _mean(df, "nmse_alpha", method="tv", sampling="random", sigma0=s)[0]
        bx = _mean(df, "nmse_binary", method="bcs", sampling="random", sigma0=s)[0]
        tx = _mean(df, "nmse_binary", method="tv", sampling="random", sigma0=s)[0]
        c.details.append(f"σ0 {s:g}: random BCS NMSE α {_fmt(b)}, x {_fmt(bx)}; random TV "
                         f"NMSE α {_fmt(t)}, x {_fmt(tx)}")
    return _finish(c, tabs)


def claim_variance_beats_adhoc(tabs: dict[str, pd.DataFrame]) -> Claim:
    c = Claim("variance_beats_adhoc", "Variance-based adaptive collection is at least as good "
              "as ad-hoc (at 15 % additional measurements)", "Sec. VII, Figs. 9, 10",
              ("fig10_adaptive",))
    df = tabs.get("fig10_adaptive")
    if df is None or "strategy" not in df:
        return c
    col = "additional_rate" if "additional_rate" in df else "rate"
    last = float(df[col].max())
    for metric in NMSES:
        for other in ("adhoc_bcs", "adhoc_tv"):
            if other not in set(df["strategy"]):
                continue
            cmp = _compare(df, f"+{last:.3g} %", metric, {"strategy": "variance_bcs"},
                           {"strategy": other}, ("variance-based BCS", other), **{col: last})
            c.comparisons.append(cmp)
    return _finish(c, tabs)


def _fig13_comparisons(c: Claim, df: pd.DataFrame, better: dict[str, Any],
                       worse: dict[str, Any], names: Callable[[str], tuple[str, str]],
                       methods: Sequence[str]) -> None:
    for method in methods:
        for metric in ("hidden_misclassified", *NMSES):
            where = {"method": method} if "method" not in better else {}
            c.comparisons.append(_compare(df, f"{_fmt(float(df['rate'].iloc[0]))} % of the map",
                                          metric, better, worse, names(method), **where))


def claim_integrated_beats_wireless(tabs: dict[str, pd.DataFrame]) -> Claim:
    c = Claim("integrated_beats_wireless", "Integrated mapping beats wireless-only mapping at "
              "6 % of the map (TV and BCS)", "Sec. VIII, Fig. 13", ("fig13_integrated",))
    df = tabs.get("fig13_integrated")
    if df is None:
        return c
    _fig13_comparisons(c, df, {"mapping": "integrated"}, {"mapping": "wireless_only"},
                       lambda m: (f"integrated {m.upper()}", f"wireless-only {m.upper()}"),
                       ("bcs", "tv"))
    las, _ = _mean(df, "hidden_misclassified", method="laser")
    c.details.append(f"laser only (I_u taken as free): wrong in I_u {_fmt(las)}, NMSE x "
                     f"{_fmt(_mean(df, 'nmse_binary', method='laser')[0])}")
    if "unknown_cells" in df:
        c.details.append(f"I_u: {_fmt(float(df['unknown_cells'].mean()))} cells on average; "
                         f"{_fmt(float(df['m'].mean()))} measurements = "
                         f"{_fmt(float(df['rate_of_unknown'].mean()))} % of I_u")
    return _finish(c, tabs)


def claim_integrated_bcs_beats_tv(tabs: dict[str, pd.DataFrame]) -> Claim:
    c = Claim("integrated_bcs_beats_tv", "With random measurements, integrated BCS beats "
              "integrated TV", "Sec. VIII, Fig. 13 (e, f)", ("fig13_integrated",))
    df = tabs.get("fig13_integrated")
    if df is None:
        return c
    df = df[df["mapping"] == "integrated"]
    for metric in ("hidden_misclassified", *NMSES):
        c.comparisons.append(_compare(df, "integrated", metric, {"method": "bcs"},
                                      {"method": "tv"}, ("BCS", "TV")))
    return _finish(c, tabs)


def _finish(c: Claim, tabs: dict[str, pd.DataFrame]) -> Claim:
    c.status = verdict(c.comparisons)
    if not c.comparisons:
        return c
    k = sum(x.holds for x in c.comparisons)
    ties = sum(x.tie for x in c.comparisons)
    # The failing comparisons say most; without any, the first holding ones.
    failing = [x for x in c.comparisons if x.fails]
    shown = (failing or [x for x in c.comparisons if x.holds])[:4]
    c.numbers = (f"{k} of {len(c.comparisons)} comparisons hold"
                 + (f", {ties} tie" if ties else "")
                 + (". Failing: " if failing else ". ")) + "; ".join(
        x.text() for x in shown)
    c.trials = ", ".join(f"{_trials(tabs[t])} ({t})" for t in c.tables if t in tabs)
    c.details.extend(x.text() for x in c.comparisons)
    return c


CLAIMS = (claim_tv_perfect, claim_coordinated_beats_random, claim_bcs_beats_tv_random,
          claim_fig7, claim_tv_overtakes_at_high_noise, claim_variance_beats_adhoc,
          claim_integrated_beats_wireless, claim_integrated_bcs_beats_tv)
TABLES = ("fig4_5_reconstructions", "fig6_noiseless", "fig6_noise", "fig7_noisy",
          "fig10_adaptive", "fig13_integrated")


def evaluate(tables: dict[str, pd.DataFrame]) -> list[Claim]:
    """Every claim against the given tables (name → raw experiment table)."""
    return [fn(tables) for fn in CLAIMS]


def _status_notes(tabs: dict[str, pd.DataFrame]) -> list[str]:
    """Rows and solver statuses per table and method.

    A BCS row with hold-out stopping reports ``max_iter`` by design (EM stopped
    at the chosen τ*); a TV ``max_iter`` row is a solve whose optimality gap
    was not certified within the iteration cap.
    """
    lines = []
    for name, df in tabs.items():
        if "status" not in df:
            continue
        parts = []
        for method, part in df.groupby("method") if "method" in df else [("all", df)]:
            counts = part["status"].value_counts().to_dict()
            parts.append(f"{method}: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
        lines.append(f"- {name}: {len(df)} rows, {_trials(df)} trial(s); " + "; ".join(parts))
    return lines


def render(claims: Sequence[Claim], tabs: dict[str, pd.DataFrame],
           notes: Sequence[str] = ()) -> str:
    """The Markdown text of ``reports/reproduction.md``."""
    lines = [
        "# Reproduction of the paper's claims",
        "",
        "Each qualitative claim of the paper, decided from the experiment tables in this "
        "folder by one rule for all claims.",
        "",
        f"Generated {_dt.date.today().isoformat()} by `python -m experiments.reproduction`.",
        "",
        "Rule: a claim is a set of comparisons *A has a smaller mean error than B* (means "
        "over the trials, at each grid point, for both NMSEs — ‖α̂ − α‖²/‖α‖² and "
        "‖x̂ − x‖²/‖x‖² with x̂ = U(α̂ > α_th) — and, for Fig. 13, the misclassified hidden "
        f"cells). Means within {TIE:g} of each other tie (e.g. two exact maps) and decide "
        "nothing. **reproduced**: none of the others fails; **partly**: at least as many hold "
        "as fail; **not reproduced**: more fail than hold, or none holds; **not run**: no "
        "table. Parameters are the paper's "
        "(Sec. VI) and were not tuned per claim; see each experiment's report. BCS stops "
        "EM by the project's hold-out rule (see the last sections).",
        "",
        "| claim | paper | status | numbers | trials |",
        "|---|---|---|---|---|",
    ]
    for c in claims:
        lines.append(f"| {c.text} | {c.source} | **{c.status}** | {c.numbers or '—'} | "
                     f"{c.trials or '—'} |")
    lines += ["", "## Every comparison", ""]
    for c in claims:
        lines += [f"### {c.text} — {c.status}", ""]
        if not c.details:
            lines.append(f"No table ({', '.join(c.tables)}.csv absent).")
        lines += [f"- {d}" for d in c.details]
        lines.append("")
    if notes:
        lines += ["## BCS with Algorithm 1's printed stopping rule", "",
                  "The claims read BCS with the project's default stopping (EM iterations "
                  "chosen by 5-fold hold-out prediction error, `seethrough.pipeline."
                  "algorithm1`); Algorithm 1 as printed (tol rule or τ_max) was also run "
                  "where listed:", "", *notes, ""]
    lines += ["## Tables read", "",
              "Solver status per method. BCS rows stopped at the hold-out τ* say `max_iter` "
              "by design; a TV `max_iter` row is a solve whose optimality gap was not "
              "certified within the iteration cap (its map is still used).", "",
              *(_status_notes(tabs) or ["(none)"]), ""]
    return "\n".join(lines)


def build(reports: str | os.PathLike[str] = "reports") -> Path:
    """Read the tables in ``reports``, write ``reports/reproduction.md``, return its path."""
    folder = Path(reports)
    raw = {name: df for name in TABLES if (df := _load(folder, name)) is not None}
    tabs = {name: main_rows(df) for name, df in raw.items()}
    claims = evaluate(tabs)
    text = render(claims, tabs, notes=printed_rule_note(raw))
    path = folder / "reproduction.md"
    tmp = path.with_name(f".{path.name}.tmp")
    folder.mkdir(parents=True, exist_ok=True)
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
    from experiments.report import write_index

    write_index(folder)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.reproduction",
                                     description="Write reports/reproduction.md from the "
                                                 "experiment tables.")
    parser.add_argument("--reports", default="reports", help="folder of the tables and output")
    args = parser.parse_args(argv)
    path = build(args.reports)
    print(f"wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
