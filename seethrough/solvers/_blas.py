"""Run a solve with single-threaded OpenBLAS (private helper of the fast TV and BCS solvers).

The dense systems of the solvers are small (a few hundred to a few thousand
unknowns) and are solved hundreds of times; OpenBLAS' thread pool then costs
more than it gains, and far more on a loaded machine (measured: a 600 x 600
Cholesky factorisation took 0.2-0.5 s with the default threads against
7-14 ms on one thread, on 2 shared cores; the 150 EM iterations of BCS at 64²
took 33-48 s with the default threads against 5.7-6.8 s on one, with another
job on the machine, because BLAS threads then compete with numba's).  The context manager sets every
loaded OpenBLAS (numpy's and scipy's) to one thread and restores the previous
count afterwards.  Where the library or its symbol is not found (another BLAS,
another OS) it does nothing.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import re
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

T = TypeVar("T")

_PAIRS = (
    ("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
    ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
    ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
    ("openblas_get_num_threads", "openblas_set_num_threads"),
)
_HANDLES: list[tuple[object, object]] | None = None


def _handles() -> list[tuple[object, object]]:
    global _HANDLES
    if _HANDLES is not None:
        return _HANDLES
    found: list[tuple[object, object]] = []
    try:
        with open("/proc/self/maps") as fh:
            paths = sorted(set(re.findall(r"\S*openblas\S*\.so\S*", fh.read())))
    except OSError:
        paths = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for get, put in _PAIRS:
            if hasattr(lib, get) and hasattr(lib, put):
                found.append((getattr(lib, get), getattr(lib, put)))
                break
    _HANDLES = found
    return found


@contextlib.contextmanager
def single_thread_blas() -> Iterator[None]:
    """Within the block, every loaded OpenBLAS uses one thread."""
    import scipy.linalg  # noqa: F401 - make sure scipy's own OpenBLAS is loaded

    saved = []
    for get, put in _handles():
        try:
            saved.append((put, int(get())))
            put(1)
        except (OSError, ValueError):  # pragma: no cover - foreign library
            continue
    try:
        yield
    finally:
        for put, count in saved:
            put(count)


def single_threaded(fn: Callable[..., T]) -> Callable[..., T]:
    """Decorator: run ``fn`` inside :func:`single_thread_blas` (signature and docstring kept)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> T:
        with single_thread_blas():
            return fn(*args, **kwargs)

    return wrapper
