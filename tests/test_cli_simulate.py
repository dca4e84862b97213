"""``seethrough simulate`` end to end, in process."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from seethrough.cli import main
from seethrough.grid import Grid
from seethrough.maps import builtin_map
from seethrough.measurements import read_measurements, to_arrays
from seethrough.rays import ray_matrix


def test_simulate_writes_measurements_and_baseline(tmp_path: Path) -> None:
    out, base = tmp_path / "m.csv", tmp_path / "empty.csv"
    code = main(["simulate", "--map", "fig13", "--shape", "16", "16", "--rate", "10",
                 "--alpha", "2", "--K", "-40", "--eta", "2.5", "--out", str(out),
                 "--baseline", str(base)])
    assert code == 0
    df = read_measurements(out)
    assert len(df) == 26  # round(10% of 256 cells) = round(25.6)
    tx, rx, rssi = to_arrays(df)
    tx_b, rx_b, rssi_b = to_arrays(read_measurements(base))
    np.testing.assert_array_equal(tx_b, tx)
    np.testing.assert_array_equal(rx_b, rx)
    d = np.linalg.norm(tx - rx, axis=1)
    # Noiseless empty scene: the path loss of Eq. 1 alone.
    np.testing.assert_allclose(rssi_b, -40 - 25 * np.log10(d), rtol=0, atol=1e-9)
    # Baseline minus measurement is the shadowing Phi alpha with alpha = 2 on obstacles.
    alpha = 2.0 * builtin_map("fig13", (16, 16)).ravel()
    np.testing.assert_allclose(rssi_b - rssi, ray_matrix(Grid((16, 16)), tx, rx) @ alpha,
                               rtol=0, atol=1e-9)


def test_simulate_refuses_to_overwrite(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "m.csv"
    args = ["simulate", "--map", "ring", "--shape", "12", "12", "--count", "7", "--out", str(out)]
    assert main(args) == 0
    before = out.read_bytes()
    assert main([*args[:-2], "--count", "9", "--out", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert out.read_bytes() == before
    assert main([*args, "--force", "--strategy", "coordinated", "--seed", "3"]) == 0
    df = read_measurements(out)
    assert len(df) == 7
    # Coordinated, 0 deg first; 7 < 12 columns, so a partial sweep: vertical rays at the
    # midpoints of 7 equal parts of [0, 12].
    np.testing.assert_allclose(df["tx_x"], (np.arange(7) + 0.5) * 12 / 7, atol=1e-12)
    np.testing.assert_allclose(df["tx_x"], df["rx_x"], atol=1e-12)


def test_simulate_noise_and_map_file(tmp_path: Path) -> None:
    truth = np.zeros((10, 20), dtype=np.uint8)
    truth[3:6, 8:12] = 1
    np.save(tmp_path / "t.npy", truth)
    out, base = tmp_path / "n.csv", tmp_path / "b.csv"
    code = main(["simulate", "--map", str(tmp_path / "t.npy"), "--resolution", "0.5",
                 "--origin", "-2", "1", "--count", "3000", "--sigma0", "4", "--alpha", "0",
                 "--seed", "11", "--out", str(out), "--baseline", str(base)])
    assert code == 0
    tx, rx, rssi = to_arrays(read_measurements(out))
    _, _, rssi_b = to_arrays(read_measurements(base))
    # Route one cell (0.5 m) outside the 10 m x 5 m grid at origin (-2, 1).
    assert np.isclose(np.r_[tx[:, 0], rx[:, 0]].min(), -2.5)
    assert np.isclose(np.r_[tx[:, 1], rx[:, 1]].max(), 6.5)
    # alpha = 0: both files are path loss plus independent N(0, 16) noise, so their
    # difference has std 4 sqrt 2; 5 standard errors of a std estimate, s / sqrt(2 n).
    diff = rssi_b - rssi
    s = 4 * np.sqrt(2)
    assert abs(diff.std(ddof=1) - s) < 5 * s / np.sqrt(2 * diff.size)
    assert abs(diff.mean()) < 5 * s / np.sqrt(diff.size)


def test_simulate_bad_arguments(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = str(tmp_path / "m.csv")
    assert main(["simulate", "--map", "castle", "--out", out]) == 2
    assert "map: expected a built-in map" in capsys.readouterr().err
    assert main(["simulate", "--map", str(tmp_path / "no.png"), "--out", out]) == 2
    assert "no.png: map file not found" in capsys.readouterr().err
    assert main(["simulate", "--out", out, "--baseline", out]) == 2
    assert "--baseline: expected a file different from --out" in capsys.readouterr().err
    assert not Path(out).exists()
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--rate", "5", "--count", "3", "--out", out])
    assert exc.value.code == 2
    capsys.readouterr()
    for option, value, expected in (("--seed", "-1", "a whole number >= 0"),
                                    ("--seed", "1.5", "a whole number >= 0"),
                                    ("--eta", "-2", "a finite number > 0"),
                                    ("--eta", "nan", "a finite number > 0")):
        with pytest.raises(SystemExit) as exc:
            main(["simulate", option, value, "--out", out])
        assert exc.value.code == 2
        assert f"argument {option}: expected {expected}, got '{value}'" in capsys.readouterr().err
    assert main(["simulate", "--shape", "1", "1", "--out", out]) == 2
    assert "(the default rate; give --count or a larger --rate), got 15" in capsys.readouterr().err
    assert not Path(out).exists()


def test_simulate_help_has_examples(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "examples:" in text and "seethrough simulate --map" in text and "--baseline" in text
