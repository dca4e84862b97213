"""The measurement CSV format: reading, writing, and every rejected input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from seethrough import measurements as ms

HEADER = "tx_x,tx_y,rx_x,rx_y,rssi"


def _write(tmp_path: Path, text: str, name: str = "m.csv") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_read_minimal_file(tmp_path: Path) -> None:
    path = _write(tmp_path, f"{HEADER}\n-1,0.5,65,0.5,-61.75\n0, 1e-3 ,2,3,-40\n")
    df = ms.read_measurements(path)
    assert list(df.columns) == list(ms.REQUIRED_COLUMNS)
    np.testing.assert_array_equal(df["rssi"], [-61.75, -40.0])
    np.testing.assert_array_equal(df["tx_y"], [0.5, 1e-3])
    tx, rx, rssi = ms.to_arrays(df)
    np.testing.assert_array_equal(tx, [[-1, 0.5], [0, 1e-3]])
    np.testing.assert_array_equal(rx, [[65, 0.5], [2, 3]])
    np.testing.assert_array_equal(rssi, [-61.75, -40.0])


def test_round_trip_with_optional_and_extra_columns(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    m = 20
    df = pd.DataFrame(
        {
            "note": [f"run {i}" for i in range(m)],  # extra column: kept
            "rssi": rng.normal(-60, 10, m),
            "tx_x": rng.uniform(-5, 5, m), "tx_y": rng.uniform(-5, 5, m),
            "rx_x": rng.uniform(-5, 5, m), "rx_y": rng.uniform(-5, 5, m),
            "time": np.arange(m) * 0.1,
            "tx_id": rng.integers(0, 256, m), "rx_id": rng.integers(0, 256, m),
        }
    )
    path = ms.write_measurements(tmp_path / "out" / "m.csv", df)
    back = ms.read_measurements(path)
    # Required, then optional, then the rest.
    assert list(back.columns) == [*ms.REQUIRED_COLUMNS, "time", "tx_id", "rx_id", "note"]
    for col in df.columns:
        if df[col].dtype.kind == "f":
            np.testing.assert_array_equal(back[col].to_numpy(), df[col].to_numpy())  # bit for bit
        else:
            assert back[col].tolist() == df[col].tolist()
    assert back["tx_id"].dtype.kind == "i"
    # Text ids stay text.
    df2 = df.assign(tx_id=[f"r{i}" for i in range(m)])
    back2 = ms.read_measurements(ms.write_measurements(tmp_path / "m2.csv", df2))
    assert back2["tx_id"].tolist() == df2["tx_id"].tolist()


def test_write_refuses_to_overwrite(tmp_path: Path) -> None:
    df = ms.measurement_frame([[0, 0]], [[1, 0]], [-40.0])
    path = ms.write_measurements(tmp_path / "m.csv", df)
    with pytest.raises(FileExistsError, match="m.csv already exists"):
        ms.write_measurements(path, ms.measurement_frame([[0, 0]], [[2, 0]], [-50.0]))
    assert ms.read_measurements(path)["rssi"].tolist() == [-40.0]
    ms.write_measurements(path, ms.measurement_frame([[0, 0]], [[2, 0]], [-50.0]), force=True)
    assert ms.read_measurements(path)["rssi"].tolist() == [-50.0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.csv"]  # no temporary left


def test_write_rejects_bad_frames(tmp_path: Path) -> None:
    pattern = r"df: expected columns .* \(missing tx_y, rx_x, rx_y, rssi\), got \['tx_x'\]"
    with pytest.raises(ValueError, match=pattern):
        ms.write_measurements(tmp_path / "a.csv", pd.DataFrame({"tx_x": [0.0]}))
    bad = ms.measurement_frame([[0, 0]], [[1, 0]], [-40.0]).assign(rssi=[np.nan])
    with pytest.raises(ValueError, match="df: expected finite numbers in column 'rssi'"):
        ms.write_measurements(tmp_path / "a.csv", bad)
    assert not (tmp_path / "a.csv").exists()


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        # Missing columns are named; the header is line 1.
        ("tx_x,tx_y,rx_x,rssi\n0,0,1,-40\n", r"line 1: expected columns .* missing rx_y"),
        ("a,b\n1,2\n", r"line 1: expected columns .* missing tx_x, tx_y, rx_x, rx_y, rssi"),
        # Non-numeric value: file line 3, the column, what was given.
        (f"{HEADER}\n0,0,1,0,-40\n0,0,1,x0,-40\n",
         r"line 3, column 'rx_y': expected a number, got 'x0'"),
        (f"{HEADER}\n0,0,1,0,-40\n0,0,1,0,-40\n0,0,1,0,nan\n",
         r"line 4, column 'rssi': expected a finite number, got 'nan'"),
        (f"{HEADER}\n0,inf,1,0,-40\n",
         r"line 2, column 'tx_y': expected a finite number, got 'inf'"),
        (f"{HEADER}\n0,,1,0,-40\n", r"line 2, column 'tx_y': expected a number, got ''"),
        (f"{HEADER},time\n0,0,1,0,-40,soon\n",
         r"line 2, column 'time': expected a number, got 'soon'"),
        # Blank lines count in the line numbers (the file's own numbering).
        (f"{HEADER}\n0,0,1,0,-40\n\n\n0,0,1,0,loud\n",
         r"line 5, column 'rssi': expected a number, got 'loud'"),
        (f"{HEADER}\n0,0,1,0\n", r"line 2: expected 5 fields \(tx_x, .*\), got 4"),
        ("", r"expected a CSV header and measurement rows, got an empty file"),
        ("\n  \n", r"got an empty file"),
        (f"{HEADER}\n", r"expected at least one measurement row after the header, got none"),
        (f"{HEADER},rssi\n0,0,1,0,-40,-41\n", r"line 1: expected distinct column names, got rssi"),
        (f"\n{HEADER}\n0,0,1,0,-40\n", r"expected the header on line 1, got it on line 2"),
    ],
)
def test_read_rejects_bad_files(tmp_path: Path, text: str, pattern: str) -> None:
    path = _write(tmp_path, text, "bad.csv")
    with pytest.raises(ValueError, match=r"bad\.csv.*" + pattern):
        ms.read_measurements(path)


def test_read_ids_and_encoding(tmp_path: Path) -> None:
    path = _write(tmp_path, f"{HEADER},tx_id,rx_id\n0,0,1,0,-40,007,3\n0,0,1,0,-40,8,-2\n")
    df = ms.read_measurements(path)
    assert df["tx_id"].tolist() == ["007", "8"]  # leading zero: kept as written
    assert df["rx_id"].tolist() == [3, -2] and df["rx_id"].dtype.kind == "i"
    (tmp_path / "latin.csv").write_bytes(f"{HEADER},note\n0,0,1,0,-40,".encode() + b"\xe9\n")
    with pytest.raises(ValueError, match="latin.csv: expected a UTF-8 text file"):
        ms.read_measurements(tmp_path / "latin.csv")


def test_read_missing_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nope.csv: measurement file not found"):
        ms.read_measurements(tmp_path / "nope.csv")


def test_measurement_frame_checks_lengths() -> None:
    with pytest.raises(ValueError, match="rssi: expected a vector of length 2"):
        ms.measurement_frame([[0, 0], [1, 1]], [[1, 0], [2, 2]], [-40.0])
    with pytest.raises(ValueError, match=r"rx: expected an array of shape \(2, 2\)"):
        ms.measurement_frame([[0, 0], [1, 1]], [[1, 0]], [-40.0, -41.0])


def test_file_errors_found_after_reading_name_the_line(tmp_path: Path) -> None:
    from seethrough.channel import center_with_baseline

    path = tmp_path / "m.csv"
    path.write_text("tx_x,tx_y,rx_x,rx_y,rssi\n0,0,1,1,-40\n2,3,2,3,-41\n")
    with pytest.raises(ValueError, match=r"m\.csv, line 3: expected distinct TX and RX "
                       r"positions .* got both at \(2, 3\)"):
        ms.read_measurements(path)
    path.write_text("tx_x,tx_y,rx_x,rx_y,rssi\n0,0,1,1,-40\n0,0,2,1,-41\n")
    base = tmp_path / "b.csv"
    base.write_text("tx_x,tx_y,rx_x,rx_y,rssi\n1,1,0,0,-30\n")  # the first link, reversed
    with pytest.raises(ValueError, match=r"none for .*m\.csv, line 3 \(tx_x=0, tx_y=0, "
                       r"rx_x=2, rx_y=1\); 1 row\(s\) unmatched"):
        center_with_baseline(ms.read_measurements(path), ms.read_measurements(base))


def test_describe_rows_names_file_lines_or_row_numbers(tmp_path: Path) -> None:
    path = tmp_path / "m.csv"
    path.write_text("tx_x,tx_y,rx_x,rx_y,rssi\n\n0,0,1,1,-40\n0,0,2,1,-41\n0,0,3,1,-42\n")
    df = ms.read_measurements(path)  # a blank line 2: data on lines 3-5
    assert ms.describe_rows(df, 1) == f"{path}, line 4"
    assert ms.describe_rows(df, [0, 2], limit=1) == f"{path} lines 3, ..."
    plain = ms.measurement_frame(np.zeros((3, 2)), np.ones((3, 2)), np.zeros(3))
    assert ms.describe_rows(plain, [0, 2]) == "rows 0, 2"
