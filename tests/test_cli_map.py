"""`seethrough map` (scenario file and measured-data forms) and `seethrough demo`."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from seethrough.cli import main
from seethrough.cli.map import parse_grid


def _scenario_file(tmp_path: Path) -> Path:
    data = {
        "name": "cli",
        "grid": {"shape": [16, 16], "resolution": 0.3},
        "truth": {"map": "two_blocks", "alpha": 10.0},
        "laser": {"source": "none"},
        "wireless": {"source": "simulate", "strategy": "coordinated", "rate": 25.0,
                     "sigma0": 0.0},
        "method": {"name": "tv"},
    }
    path = tmp_path / "cli.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_scenario_command_writes_and_refuses_to_overwrite(tmp_path: Path, capsys) -> None:
    path = _scenario_file(tmp_path)
    out = tmp_path / "out"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["map", str(path), "--out", str(out), "--quiet"]) == 0
    x = np.load(out / "tv_wireless" / "map.npy")
    truth = np.load(out / "truth.npy")
    summary = json.loads((out / "summary.json").read_text())
    wrong = int((x != truth).sum())
    assert summary["metrics"]["tv_wireless"]["misclassified"] == wrong
    # Noiseless coordinated rays at 25 %: TV with the equality constraint (sigma0 = 0,
    # "auto") maps two blocks almost exactly (Sec. VI: coordinated TV is near perfect).
    assert summary["methods"]["tv_wireless"]["parameters"]["constraint"] == "equality"
    assert wrong <= 8
    capsys.readouterr()
    assert main(["map", str(path), "--out", str(out), "--quiet"]) == 2
    assert "already exists" in capsys.readouterr().err


def test_bad_command_lines_name_the_option(tmp_path: Path, capsys) -> None:
    path = _scenario_file(tmp_path)
    assert main(["map", str(path), "--grid", "4,4,1"]) == 2
    assert "--grid: not used with a scenario file" in capsys.readouterr().err
    assert main(["map", "--measurements", str(path), "--grid", "4,x,1", "--out", "o"]) == 2
    assert "--grid: expected NY,NX,RESOLUTION" in capsys.readouterr().err
    assert main(["map", "--measurements", str(path), "--grid", "4,4,1", "--out", "o",
                 "--tv-constraint", "penalty"]) == 2
    assert "--mu: required with --tv-constraint penalty" in capsys.readouterr().err
    csv = tmp_path / "m.csv"
    csv.write_text("tx_x,tx_y,rx_x,rx_y,rssi\n0,0,3,3,-40\n")
    for flags, expected in ((["--sigma0", "-1"], "--sigma0: expected a number >= 0"),
                            (["--method", "bcs", "--zeta", "0"], "--zeta: expected a number > 0")):
        assert main(["map", "--measurements", str(csv), "--grid", "4,4,1", "--K", "-30",
                     "--eta", "2", "--out", str(tmp_path / "o"), *flags]) == 2
        assert expected in capsys.readouterr().err
    assert main(["map", "--measurements", str(path), "--grid", "4,4,1", "--out", "o"]) == 2
    assert "--sigma0: TV on measured data needs the noise level" in capsys.readouterr().err
    assert parse_grid("48,64,0.1,-1,2.5") == {
        "shape": [48, 64], "resolution": 0.1, "origin": [-1.0, 2.5]
    }


def test_measured_data_with_baseline_matches_cvxpy(tmp_path: Path) -> None:
    import formulations
    from seethrough.grid import Grid
    from seethrough.rays import ray_matrix

    meas, base = tmp_path / "m.csv", tmp_path / "b.csv"
    assert main(["simulate", "--map", "two_blocks", "--shape", "16", "16", "--resolution",
                 "0.2", "--count", "70", "--sigma0", "0.5", "--alpha", "20", "--seed", "3",
                 "--out", str(meas), "--baseline", str(base)]) == 0
    out = tmp_path / "real"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["map", "--measurements", str(meas), "--baseline", str(base), "--grid",
                     "16,16,0.2", "--method", "tv", "--alpha-th", "4", "--mu", "2.5",
                     "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    tv = summary["methods"]["tv_wireless"]
    # Only --mu given: the penalty form, non-negative.
    assert tv["parameters"]["constraint"] == "penalty" and tv["parameters"]["nonneg"]
    assert tv["parameters"]["mu"] == 2.5
    # Independent centring: the empty-scene RSSI of the same link minus the measured one.
    m, b = pd.read_csv(meas), pd.read_csv(base)
    cols = ["tx_x", "tx_y", "rx_x", "rx_y"]
    np.testing.assert_array_equal(m[cols].to_numpy(), b[cols].to_numpy())
    y = b["rssi"].to_numpy() - m["rssi"].to_numpy()
    grid = Grid((16, 16), 0.2)
    A = ray_matrix(grid, m[["tx_x", "tx_y"]].to_numpy(), m[["rx_x", "rx_y"]].to_numpy())
    ref = formulations.tv(A, y, grid, constraint="penalty", mu=tv["parameters"]["mu"],
                          nonneg=True)
    # TV stops at a certified relative gap of 1e-4 (pipeline.TV_TOL); Clarabel's optimum
    # is accurate to ~1e-8, so the objectives agree to a few 1e-4.
    assert tv["solution"]["objective"] == pytest.approx(ref.objective, rel=5e-4)
    alpha = np.load(out / "tv_wireless" / "alpha.npy")
    assert alpha.min() >= -1e-9
    np.testing.assert_array_equal(np.load(out / "tv_wireless" / "map.npy"), alpha > 4.0)


def test_demo_claim_and_table(tmp_path: Path, capsys) -> None:
    out = tmp_path / "demo-out"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["demo", "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    truth = np.load(out / "truth.npy")
    psi = np.load(out / "laser" / "psi.npy")
    hidden = np.abs(psi) < 1.0
    wrong = {}
    for label in ("bcs", "tv", "bcs_wireless", "tv_wireless"):
        x = np.load(out / label / "map.npy")
        wrong[label] = int(((x != truth) & hidden).sum())
        assert summary["metrics"][label]["hidden_misclassified"] == wrong[label]
    # The claim of Fig. 13: fusing the laser map maps the hidden part better.
    assert wrong["bcs"] < wrong["bcs_wireless"]
    assert wrong["tv"] < wrong["tv_wireless"]
    assert f"integrated BCS: {wrong['bcs']} hidden cells wrong, fewer" in text
    assert f"integrated TV: {wrong['tv']} hidden cells wrong, fewer" in text
    # 18 % of the unknown part, as in Sec. VIII.
    m, n_u = summary["measurements"], summary["partition"]["unknown"]
    assert m == round(0.18 * n_u)
    assert (out / "figure.png").exists()


def test_links_that_miss_the_grid(tmp_path: Path, capsys) -> None:
    """All links off the grid (an origin mismatch): an error and no output; some off: named."""
    meas, base = tmp_path / "m.csv", tmp_path / "b.csv"
    assert main(["simulate", "--map", "two_blocks", "--shape", "12", "12", "--resolution",
                 "0.2", "--count", "30", "--sigma0", "0.5", "--alpha", "20", "--seed", "3",
                 "--out", str(meas), "--baseline", str(base)]) == 0
    capsys.readouterr()
    out = tmp_path / "off"
    assert main(["map", "--measurements", str(meas), "--baseline", str(base), "--grid",
                 "12,12,0.2,50,50", "--method", "tv", "--sigma0", "0.5", "--out", str(out),
                 "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "none of the 30 links crosses the grid (x 50 to 52.4, y 50 to 52.4 m)" in err
    assert not out.exists() and not list(tmp_path.glob(".off*"))
    # One link far outside, measured like the others: named by its file line (2 = the
    # first data line), and the run goes on.
    far = pd.read_csv(meas)
    far.loc[0, ["tx_x", "tx_y", "rx_x", "rx_y"]] = [100.0, 100.0, 200.0, 200.0]
    far.to_csv(meas, index=False)
    b = pd.read_csv(base)
    b.loc[0, ["tx_x", "tx_y", "rx_x", "rx_y"]] = [100.0, 100.0, 200.0, 200.0]
    b.to_csv(base, index=False)
    with pytest.warns(UserWarning, match=r"of 30 links miss the grid .*m\.csv lines 2\b"):
        assert main(["map", "--measurements", str(meas), "--baseline", str(base), "--grid",
                     "12,12,0.2", "--method", "tv", "--sigma0", "0.5",
                     "--out", str(tmp_path / "ok"), "--quiet"]) == 0
