"""The measurement file format: one wireless RSSI measurement per CSV row.

Columns (header on line 1, names case-sensitive, any order):

``tx_x, tx_y, rx_x, rx_y`` (required)
    positions of the transmitter and the receiver, metres, in the map frame;
``rssi`` (required)
    received signal strength, dBm;
``time`` (optional)
    time stamp, seconds (any origin);
``tx_id, rx_id`` (optional)
    identifiers of the TX and RX positions (or robots-at-positions), used to
    match links with a baseline (:func:`seethrough.channel.center_with_baseline`).
    Read as integers when every value is an integer written plainly ("7", not
    "007"), as text otherwise.

Other columns are allowed and kept (as numbers when every value parses as a
number, as text otherwise), so that a file can carry extra annotations.
Every value of ``tx_x, tx_y, rx_x, rx_y, rssi, time`` must be a finite
number; blank lines are ignored.  A bad value is reported with the file's
line number (the header is line 1) and the column.

Example::

    tx_x,tx_y,rx_x,rx_y,rssi
    -1.0,0.5,65.0,0.5,-61.7
    -1.0,1.5,65.0,1.5,-64.0
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from seethrough._validation import check_points, fail
from seethrough.outputs import atomic_file

__all__ = [
    "NUMERIC_COLUMNS",
    "OPTIONAL_COLUMNS",
    "REQUIRED_COLUMNS",
    "check_measurements",
    "describe_rows",
    "measurement_frame",
    "read_measurements",
    "to_arrays",
    "write_measurements",
]

REQUIRED_COLUMNS = ("tx_x", "tx_y", "rx_x", "rx_y", "rssi")
"""Columns every measurement file has."""
OPTIONAL_COLUMNS = ("time", "tx_id", "rx_id")
"""Columns a measurement file may have."""
NUMERIC_COLUMNS = (*REQUIRED_COLUMNS, "time")
"""Columns whose values must be finite numbers."""
_ID_COLUMNS = ("tx_id", "rx_id")


def _parse_numbers(raw: list[str], lines: list[int], column: str, where: str) -> np.ndarray:
    values = pd.to_numeric(pd.Series(raw, dtype=object).str.strip(), errors="coerce")
    arr = values.to_numpy(dtype=float)
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        i = int(bad[0])
        text = raw[i]
        try:
            float(text)
            expected = "a finite number"
        except ValueError:
            expected = "a number"
        msg = f"{where}, line {lines[i]}, column {column!r}: expected {expected}, got {text!r}"
        raise ValueError(msg)
    return arr


def _maybe_integer_ids(raw: list[str]) -> Any:
    stripped = [s.strip() for s in raw]
    try:
        as_int = np.array([int(s) for s in stripped], dtype=np.int64)
    except (ValueError, OverflowError):
        return np.array(stripped, dtype=object)
    # Only canonical integers ("7", "-3"): "007" or "+7" stay text, as written.
    if any(str(int(v)) != s for v, s in zip(as_int, stripped, strict=True)):
        return np.array(stripped, dtype=object)
    return as_int


def _maybe_numbers(raw: list[str]) -> Any:
    values = pd.to_numeric(pd.Series(raw, dtype=object).str.strip(), errors="coerce")
    if values.isna().any():
        return np.array(raw, dtype=object)
    return values.to_numpy()


def read_measurements(path: str | os.PathLike[str]) -> pd.DataFrame:
    """Read a measurement CSV file (format in the module docstring).

    Parameters
    ----------
    path : str or path-like
        The CSV file.

    Returns
    -------
    pandas.DataFrame
        One row per measurement, columns in file order; the numeric columns
        as float64.  ``df.attrs["lines"]`` holds each row's line number in
        the file.

    Raises
    ------
    FileNotFoundError
        If the file does not exist.
    ValueError
        If the file is empty or has no data row, a required column is
        missing, a column name repeats, a row has the wrong number of fields,
        or a value is missing, non-numeric, NaN or infinite (the message
        names the file, the line and the column).
    """
    path = Path(path)
    if not path.is_file():
        msg = f"{path}: measurement file not found"
        raise FileNotFoundError(msg)
    where = str(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        msg = f"{where}: expected a UTF-8 text file, got undecodable bytes ({exc.reason})"
        raise ValueError(msg) from None
    if not text.strip():
        msg = f"{where}: expected a CSV header and measurement rows, got an empty file"
        raise ValueError(msg)
    reader = csv.reader(io.StringIO(text))
    header: list[str] | None = None
    rows: list[list[str]] = []
    lines: list[int] = []
    try:
        for record in reader:
            if not record or all(not f.strip() for f in record):
                continue
            if header is None:
                header = [f.strip() for f in record]
                header_line = reader.line_num
                continue
            if len(record) != len(header):
                msg = (
                    f"{where}, line {reader.line_num}: expected {len(header)} fields "
                    f"({', '.join(header)}), got {len(record)}"
                )
                raise ValueError(msg)
            rows.append(record)
            lines.append(reader.line_num)
    except csv.Error as exc:
        msg = f"{where}, line {reader.line_num}: malformed CSV ({exc})"
        raise ValueError(msg) from None
    assert header is not None  # the file has a non-blank line
    if header_line != 1:
        msg = f"{where}: expected the header on line 1, got it on line {header_line}"
        raise ValueError(msg)
    dup = sorted({c for c in header if header.count(c) > 1})
    if dup:
        msg = f"{where}, line 1: expected distinct column names, got {', '.join(dup)} repeated"
        raise ValueError(msg)
    if "" in header:
        msg = f"{where}, line 1: expected a name for every column, got an empty one"
        raise ValueError(msg)
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        msg = (
            f"{where}, line 1: expected columns {', '.join(REQUIRED_COLUMNS)}, "
            f"missing {', '.join(missing)} (got {', '.join(header)})"
        )
        raise ValueError(msg)
    if not rows:
        msg = f"{where}: expected at least one measurement row after the header, got none"
        raise ValueError(msg)
    columns = list(zip(*rows, strict=True))
    data: dict[str, Any] = {}
    for j, name in enumerate(header):
        raw = list(columns[j])
        if name in NUMERIC_COLUMNS:
            data[name] = _parse_numbers(raw, lines, name, where)
        elif name in _ID_COLUMNS:
            data[name] = _maybe_integer_ids(raw)
        else:
            data[name] = _maybe_numbers(raw)
    same = (data["tx_x"] == data["rx_x"]) & (data["tx_y"] == data["rx_y"])
    if same.any():
        i = int(np.flatnonzero(same)[0])
        msg = (f"{where}, line {lines[i]}: expected distinct TX and RX positions (the path "
               f"loss of Eq. 1 is undefined at distance 0), got both at "
               f"({float(data['tx_x'][i]):g}, {float(data['tx_y'][i]):g})")
        raise ValueError(msg)
    df = pd.DataFrame(data, columns=header)
    df.attrs["lines"] = lines
    df.attrs["source"] = where
    return df


def check_measurements(name: str, df: Any) -> pd.DataFrame:
    """Check a measurement frame: required columns present, numeric columns finite.

    Returns the frame unchanged.  Used by every function that takes a
    measurement frame; ``name`` is the argument's name in messages.
    """
    if not isinstance(df, pd.DataFrame):
        fail(name, "a pandas DataFrame of measurements", df)
    missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
    if missing:
        fail(name, f"columns {', '.join(REQUIRED_COLUMNS)} (missing {', '.join(missing)})",
             list(df.columns))
    for col in NUMERIC_COLUMNS:
        if col not in df.columns:
            continue
        try:
            values = df[col].to_numpy(dtype=float)
        except (TypeError, ValueError):
            fail(name, f"numbers in column {col!r}", df[col].dtype)
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            msg = (
                f"{name}: expected finite numbers in column {col!r}, "
                f"got {values[bad[0]]!r} in row {int(bad[0])}"
            )
            raise ValueError(msg)
    return df


def describe_rows(df: pd.DataFrame, rows: Any, *, limit: int = 5) -> str:
    """Where rows of a measurement frame came from: ``"m.csv, line 7"``, ``"m.csv lines 3,
    7, ..."``, or ``"row 2"`` / ``"rows 0, 4"`` for a frame not read from a file."""
    rows = np.atleast_1d(np.asarray(rows, dtype=np.int64))
    more = ", ..." if rows.size > limit else ""
    lines = df.attrs.get("lines")
    if lines is not None and len(lines) == len(df):
        shown = ", ".join(str(int(lines[i])) for i in rows[:limit])
        source = df.attrs.get("source", "the measurements")
        return (f"{source}, line {shown}" if rows.size == 1
                else f"{source} lines {shown}{more}")
    shown = ", ".join(str(int(i)) for i in rows[:limit])
    return f"row {shown}" if rows.size == 1 else f"rows {shown}{more}"


def measurement_frame(
    tx: Any,
    rx: Any,
    rssi: Any,
    *,
    time: Any = None,
    tx_id: Any = None,
    rx_id: Any = None,
) -> pd.DataFrame:
    """Build a measurement frame from arrays (the inverse of :func:`to_arrays`).

    Parameters
    ----------
    tx, rx : array_like, shape (m, 2)
        Positions, metres.
    rssi : array_like, shape (m,)
        RSSI, dBm.
    time, tx_id, rx_id : array_like, shape (m,), optional
        The optional columns; left out when ``None``.
    """
    tx = check_points("tx", tx)
    m = tx.shape[0]
    rx = check_points("rx", rx, m)
    data: dict[str, Any] = {
        "tx_x": tx[:, 0], "tx_y": tx[:, 1], "rx_x": rx[:, 0], "rx_y": rx[:, 1],
    }
    for key, value in (("rssi", rssi), ("time", time), ("tx_id", tx_id), ("rx_id", rx_id)):
        if value is None:
            continue
        arr = np.asarray(value)
        if arr.shape != (m,):
            fail(key, f"a vector of length {m} (one per measurement)", arr)
        data[key] = arr
    return check_measurements("measurements", pd.DataFrame(data))


def to_arrays(df: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(tx, rx, rssi)`` arrays, shapes (m, 2), (m, 2), (m,), of a measurement frame."""
    df = check_measurements("df", df)
    tx = df[["tx_x", "tx_y"]].to_numpy(dtype=float)
    rx = df[["rx_x", "rx_y"]].to_numpy(dtype=float)
    return tx, rx, df["rssi"].to_numpy(dtype=float)


def write_measurements(
    path: str | os.PathLike[str], df: pd.DataFrame, *, force: bool = False
) -> Path:
    """Write a measurement frame as CSV, atomically.

    The required columns come first, then the optional ones present, then
    any others, in their frame order.  Floats are written with full
    precision (they read back bit for bit).

    Parameters
    ----------
    path : str or path-like
        Target file.
    df : pandas.DataFrame
        Measurements (checked as by :func:`check_measurements`).
    force : bool, default False
        Replace an existing file.

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    FileExistsError
        If ``path`` exists and ``force`` is false.
    """
    df = check_measurements("df", df)
    if len(df) == 0:
        fail("df", "at least one measurement row", df)
    known = [*REQUIRED_COLUMNS, *(c for c in OPTIONAL_COLUMNS if c in df.columns)]
    order = known + [c for c in df.columns if c not in known]
    path = Path(path)
    with atomic_file(path, force=force) as tmp:
        df.loc[:, order].to_csv(tmp, index=False, lineterminator="\n")
    return path
