"""Fast custom solvers, validated against the cvxpy formulations.

``tv``   total-variation minimisation, every variant of ``formulations.tv`` (Eq. 16-18)
``bcs``  Bayesian compressive sensing with EM hyper-parameters (Eq. 11, 15; Algorithm 1)

Both return :class:`seethrough.Solution` (``bcs`` a :class:`seethrough.BCSSolution`).
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {"tv": "seethrough.solvers.tv", "bcs": "seethrough.solvers.bcs"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    msg = f"module 'seethrough.solvers' has no attribute {name!r}"
    raise AttributeError(msg)


__all__ = ["tv", "bcs"]
