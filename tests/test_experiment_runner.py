"""The experiment runner: worker independence, resume after a kill, Dask, reports."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from experiments import registry
from experiments.report import summarise, write_report
from experiments.runner import RESULTS_NAME, run_experiment

NAME = "channel_calibration"
KEY = ["task", "experiment", "trial", "seed", "n_los", "sigma0"]


def _canon(df: pd.DataFrame) -> pd.DataFrame:
    return df.sort_values("task").reset_index(drop=True)


def _assert_same(a: pd.DataFrame, b: pd.DataFrame) -> None:
    a, b = _canon(a), _canon(b)
    assert list(a["task"]) == list(b["task"])
    for col in ("K_error", "eta_error", "sigma0_hat"):
        # Same seeds, same arithmetic: equal to the last bit (CSV keeps 17 digits).
        np.testing.assert_array_equal(a[col].to_numpy(float), b[col].to_numpy(float))


def test_trial_seed_depends_only_on_experiment_and_trial() -> None:
    s = [registry.trial_seed(NAME, t) for t in range(20)]
    assert len(set(s)) == 20
    assert s == [registry.trial_seed(NAME, t) for t in range(20)]
    assert registry.trial_seed("other", 0) != s[0]


def test_grid_is_the_cartesian_product() -> None:
    exp = registry.get(NAME)
    pts = exp.points()
    assert len(pts) == len(exp.grid["n_los"]) * len(exp.grid["sigma0"])
    assert {(p["n_los"], p["sigma0"]) for p in pts} == {
        (a, b) for a in exp.grid["n_los"] for b in exp.grid["sigma0"]}


def test_results_do_not_depend_on_workers() -> None:
    serial = run_experiment(NAME, quick=True, trials=3, progress=False)
    parallel = run_experiment(NAME, quick=True, trials=3, jobs=2, progress=False)
    assert len(serial) == 2 * 2 * 3
    _assert_same(serial, parallel)


def test_results_file_matches_returned_table(tmp_path) -> None:
    df = run_experiment(NAME, quick=True, trials=2, out=tmp_path, progress=False)
    on_disk = pd.read_csv(tmp_path / RESULTS_NAME)
    _assert_same(df, on_disk)
    with pytest.raises(FileExistsError, match="resume"):
        run_experiment(NAME, quick=True, trials=2, out=tmp_path, progress=False)


def test_resume_after_truncated_write_loses_nothing(tmp_path) -> None:
    full = run_experiment(NAME, quick=True, trials=3, progress=False)
    out = tmp_path / "run"
    run_experiment(NAME, quick=True, trials=3, out=out, progress=False)
    path = out / RESULTS_NAME
    lines = path.read_text().splitlines(keepends=True)
    # Keep the header and 4 finished tasks, then half of the next line, as a kill mid-write.
    path.write_text("".join(lines[:5]) + lines[5][: len(lines[5]) // 2])
    kept = pd.read_csv(path, nrows=4)
    resumed = run_experiment(NAME, quick=True, trials=3, out=out, resume=True, progress=False)
    _assert_same(full, resumed)
    _assert_same(full, pd.read_csv(path))
    # The finished rows were kept, not recomputed: the file still starts with them.
    head = pd.read_csv(path, nrows=4)
    pd.testing.assert_frame_equal(head[kept.columns], kept)


@pytest.mark.slow
def test_kill_and_resume_from_the_command_line(tmp_path) -> None:
    out = tmp_path / "killed"
    env = dict(os.environ, PYTHONHASHSEED="0")
    cmd = [sys.executable, "-m", "seethrough", "experiment", NAME, "--trials", "15", "--out",
           str(out), "--quiet"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    path = out / RESULTS_NAME
    deadline = time.time() + 60
    while time.time() < deadline:
        if path.exists() and path.read_text().count("\n") > 20:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    n_before = pd.read_csv(path).shape[0] if path.stat().st_size else 0
    total = len(registry.get(NAME).points()) * 15
    assert 0 < n_before < total, "the run should have been killed midway"
    resumed = run_experiment(NAME, trials=15, out=out, resume=True, progress=False)
    assert len(resumed) == total
    assert resumed["task"].is_unique
    reference = run_experiment(NAME, trials=15, progress=False)
    _assert_same(reference, resumed)


def test_dask_local_cluster_gives_the_same_table() -> None:
    distributed = pytest.importorskip("distributed")
    serial = run_experiment(NAME, quick=True, trials=2, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        on_dask = run_experiment(NAME, quick=True, trials=2, dask=cluster.scheduler_address,
                                 progress=False)
    _assert_same(serial, on_dask)


def test_calibration_errors_shrink_like_one_over_root_n() -> None:
    # The OLS error of η̂ has standard deviation σ0 / (10 * sd(log10 d) * sqrt(N)); check the
    # RMS over trials is within a factor 2 of it (50 trials: RMS has ~10% spread).
    exp = registry.get(NAME)
    one_point = registry.Experiment(name=NAME, trial=exp.trial,
                                    grid={"n_los": [100], "sigma0": [5.0]})
    part = run_experiment(one_point, trials=50, progress=False)
    rms = float(np.sqrt(np.mean(part["eta_error"] ** 2)))
    sd_log10d = (np.log(20.0) - np.log(1.0)) / np.sqrt(12) / np.log(10)
    expected = 5.0 / (10 * sd_log10d * np.sqrt(100))
    assert expected / 2 < rms < expected * 2


def test_summary_and_report(tmp_path) -> None:
    df = run_experiment(NAME, quick=True, trials=3, progress=False)
    summary = summarise(df, ["n_los", "sigma0"], ["eta_error"])
    part = df[(df["n_los"] == 10) & (df["sigma0"] == 1.0)]["eta_error"].to_numpy()
    row = summary[(summary["n_los"] == 10) & (summary["sigma0"] == 1.0)].iloc[0]
    mean, sd = part.mean(), part.std(ddof=1)
    half = stats.t.ppf(0.975, len(part) - 1) * sd / np.sqrt(len(part))
    assert row["eta_error_mean"] == pytest.approx(mean, rel=1e-12)
    assert row["eta_error_median"] == pytest.approx(np.median(part), rel=1e-12)
    assert row["eta_error_ci_low"] == pytest.approx(mean - half, rel=1e-12)
    assert row["n_trials"] == 3
    md = write_report(NAME, df, out_dir=tmp_path)
    text = md.read_text()
    assert "## Summary" in text and "## Package versions" in text
    assert (tmp_path / "channel_calibration.png").exists()
    assert "channel_calibration" in (tmp_path / "README.md").read_text()


def test_cli_experiment_and_report(tmp_path, monkeypatch) -> None:
    from seethrough.cli import main

    out = tmp_path / "results" / NAME
    assert main(["experiment", NAME, "--quick", "--out", str(out), "--quiet"]) == 0
    assert main(["experiment", NAME, "--quick", "--out", str(out), "--quiet"]) == 2
    assert main(["experiment", NAME, "--quick", "--out", str(out), "--quiet", "--resume"]) == 0
    assert pd.read_csv(out / RESULTS_NAME).shape[0] == 2 * 2 * registry.get(NAME).quick_trials
    assert main(["report", NAME, "--results-root", str(tmp_path / "results"), "--out",
                 str(tmp_path / "reports")]) == 0
    assert (tmp_path / "reports" / f"{NAME}.md").exists()
    report_args = ["report", NAME, "--results-root", str(tmp_path / "results"), "--out",
                   str(tmp_path / "reports")]
    before = (tmp_path / "reports" / f"{NAME}.md").read_text()
    assert main(report_args) == 2  # an existing report is replaced only with --force
    assert main([*report_args, "--force"]) == 0
    # A report made with a command and notes keeps both when it is regenerated.
    df = pd.read_csv(out / RESULTS_NAME)
    write_report(NAME, df, out_dir=tmp_path / "reports", force=True,
                 command="seethrough experiment x --jobs 2\nseethrough report x",
                 notes="What the table means.\n\nA second paragraph.")
    assert main([*report_args, "--force"]) == 0
    again = (tmp_path / "reports" / f"{NAME}.md").read_text()
    assert "```bash\nseethrough experiment x --jobs 2\nseethrough report x\n```" in again
    assert "What the table means.\n\nA second paragraph.\n\n## Summary" in again
    # A table without the experiment's columns: refused, naming the file; nothing written.
    (out / RESULTS_NAME).write_text("a,b\n1,2\n")
    (tmp_path / "reports" / f"{NAME}.md").write_text(before)
    assert main([*report_args, "--force"]) == 2
    assert (tmp_path / "reports" / f"{NAME}.md").read_text() == before
    assert not list((tmp_path / "reports").glob(".*"))
    # --report with a report in place: refused before any trial runs (no results written).
    monkeypatch.chdir(tmp_path)
    (tmp_path / "reports").mkdir(exist_ok=True)
    (tmp_path / "reports" / f"{NAME}.md").write_text(before)
    fresh = tmp_path / "fresh"
    assert main(["experiment", NAME, "--quick", "--out", str(fresh), "--quiet", "--report"]) == 2
    assert not fresh.exists()
    assert main(["experiment", "no_such_experiment", "--quick"]) == 2


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="trials"):
        run_experiment(NAME, trials=0, progress=False)
    with pytest.raises(ValueError, match="jobs"):
        run_experiment(NAME, jobs=0, progress=False)
    with pytest.raises(ValueError, match="experiment"):
        registry.get("nope")
