"""Input validation shared by every public function.

One place for the checks made at the boundary of the library, so that every
message has the same form: the argument's name, what was expected, and what
was given.  ``ValueError`` is raised for bad values, ``TypeError`` for bad
types.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np
import scipy.sparse as sp


def _describe(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return f"array of shape {value.shape} and dtype {value.dtype}"
    if sp.issparse(value):
        return f"sparse matrix of shape {value.shape}"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def fail(name: str, expected: str, value: Any) -> None:
    """Raise ``ValueError`` with the uniform message."""
    msg = f"{name}: expected {expected}, got {_describe(value)}"
    raise ValueError(msg)


def check_choice(name: str, value: Any, choices: Iterable[str]) -> str:
    """Return ``value`` if it is one of ``choices``; raise otherwise."""
    choices = tuple(choices)
    if not isinstance(value, str) or value not in choices:
        fail(name, "one of " + ", ".join(repr(c) for c in choices), value)
    return value


def check_scalar(
    name: str,
    value: Any,
    *,
    low: float | None = None,
    high: float | None = None,
    low_inclusive: bool = True,
    high_inclusive: bool = True,
    integer: bool = False,
    allow_inf: bool = False,
) -> float:
    """Return ``value`` as a float (or int) after checking its range."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        msg = f"{name}: expected a {'whole' if integer else 'real'} number, got {_describe(value)}"
        raise TypeError(msg)
    if integer and not float(value).is_integer():
        fail(name, "a whole number", value)
    v = float(value)
    if np.isnan(v) or (np.isinf(v) and not allow_inf):
        fail(name, "a finite number", value)
    if low is not None and (v < low or (v == low and not low_inclusive)):
        fail(name, f"a number {'>=' if low_inclusive else '>'} {low}", value)
    if high is not None and (v > high or (v == high and not high_inclusive)):
        fail(name, f"a number {'<=' if high_inclusive else '<'} {high}", value)
    return int(v) if integer else v


def check_array(
    name: str,
    value: Any,
    *,
    ndim: int | None = None,
    shape: tuple[int | None, ...] | None = None,
    finite: bool = True,
    dtype: Any = float,
) -> np.ndarray:
    """Convert ``value`` to an array and check its dimensions and values.

    ``shape`` may contain ``None`` for a free axis.
    """
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError):
        msg = f"{name}: expected a numeric array, got {_describe(value)}"
        raise TypeError(msg) from None
    if ndim is not None and arr.ndim != ndim:
        fail(name, f"a {ndim}-D array", arr)
    if shape is not None:
        ok = arr.ndim == len(shape) and all(
            s is None or s == a for s, a in zip(shape, arr.shape, strict=False)
        )
        if not ok:
            want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
            fail(name, f"an array of shape {want}", arr)
    if finite and arr.dtype.kind in "fc" and not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr.ravel()))[0])
        msg = f"{name}: expected finite values, got NaN or inf at flat index {bad}"
        raise ValueError(msg)
    return arr


def check_points(name: str, value: Any, m: int | None = None) -> np.ndarray:
    """An (m, 2) float array of x, y positions in metres."""
    return check_array(name, value, shape=(m, 2))


def check_mask(name: str, value: Any, shape: tuple[int, int]) -> np.ndarray:
    """A boolean mask shaped like the grid (``None`` is returned as ``None``)."""
    if value is None:
        return None  # type: ignore[return-value]
    arr = np.asarray(value)
    if arr.shape != tuple(shape):
        fail(name, f"a boolean mask of shape {tuple(shape)}", arr)
    if arr.dtype != bool:
        if arr.dtype.kind not in "biu" or not np.isin(arr, (0, 1)).all():
            fail(name, "a boolean mask (True/False or 0/1)", arr)
        arr = arr.astype(bool)
    return arr


def check_matrix(name: str, value: Any, n: int) -> sp.csr_array:
    """A measurement matrix with ``n`` columns, returned as a CSR array."""
    if sp.issparse(value):
        mat = sp.csr_array(value, dtype=float)
    else:
        dense = check_array(name, value, ndim=2)
        mat = sp.csr_array(dense)
    if mat.shape[1] != n:
        fail(name, f"a matrix with {n} columns (one per grid cell)", value)
    if not np.all(np.isfinite(mat.data)):
        msg = f"{name}: expected finite entries, got NaN or inf"
        raise ValueError(msg)
    return mat


def check_vector(name: str, value: Any, m: int) -> np.ndarray:
    """A finite float vector of length ``m``."""
    arr = check_array(name, value)
    if arr.ndim != 1 or arr.shape[0] != m:
        fail(name, f"a vector of length {m} (one per row of A)", arr)
    return arr


def check_rng(seed: Any) -> np.random.Generator:
    """A ``numpy.random.Generator`` from a seed, a Generator, or ``None``."""
    if isinstance(seed, np.random.Generator):
        return seed
    if seed is None or isinstance(seed, int | np.integer):
        return np.random.default_rng(seed)
    msg = f"seed: expected an int, None or numpy.random.Generator, got {_describe(seed)}"
    raise TypeError(msg)


def check_shape(name: str, shape: Any) -> tuple[int, int]:
    """A grid shape ``(ny, nx)`` of positive whole numbers."""
    try:
        ny, nx = (int(s) for s in shape)
        ok = all(float(s) == int(s) for s in shape) and ny >= 1 and nx >= 1
    except (TypeError, ValueError):
        ok = False
    if not ok:
        fail(name, "a pair (ny, nx) of positive whole numbers", shape)
    return ny, nx
