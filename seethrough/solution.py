"""The one result type returned by every solver, fast or cvxpy.

Statuses come from one documented set, :data:`STATUSES`:

``"optimal"``
    converged to the stated tolerance (fast solvers) or the cvxpy solver
    reported an optimum;
``"optimal_inaccurate"``
    the solver reports a solution of reduced accuracy;
``"max_iter"``
    stopped at the iteration limit before its stopping rule held; ``x`` is
    the last iterate and a :class:`ConvergenceWarning` was issued;
``"infeasible"`` / ``"unbounded"``
    the problem has no solution / no finite optimum;
``"error"``
    the solver failed numerically.

:data:`USABLE_STATUSES` lists the statuses whose ``x`` may be used.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

OPTIMAL = "optimal"
OPTIMAL_INACCURATE = "optimal_inaccurate"
MAX_ITER = "max_iter"
INFEASIBLE = "infeasible"
UNBOUNDED = "unbounded"
ERROR = "error"

STATUSES = (OPTIMAL, OPTIMAL_INACCURATE, MAX_ITER, INFEASIBLE, UNBOUNDED, ERROR)
USABLE_STATUSES = (OPTIMAL, OPTIMAL_INACCURATE, MAX_ITER)


class ConvergenceWarning(UserWarning):
    """A solver stopped before its stopping rule held."""


class InconsistentDataWarning(RuntimeWarning):
    """σ₀ = 0 (noiseless) was asked for, but no α satisfies Φα = y (noisy or contradictory rays)."""


@dataclass(frozen=True, kw_only=True)
class Solution:
    """Result of a solve.

    Attributes
    ----------
    x : ndarray, shape (ny, nx)
        The estimate (decay coefficients α̂ for the mapping solvers).
    objective : float
        Objective value at ``x``.
    status : str
        One of :data:`STATUSES`.
    n_iter : int
        Iterations taken (0 when the solver does not report them).
    solve_time : float
        Wall-clock seconds spent solving.
    solver : str
        Name of the algorithm or the cvxpy solver used.
    history : pandas.DataFrame or None
        One row per iteration: objective and residuals (columns vary by
        solver, ``iteration`` is always first).
    info : dict
        Further solver-specific figures (residuals, certificates, duals).
    """

    x: np.ndarray
    objective: float
    status: str
    n_iter: int = 0
    solve_time: float = 0.0
    solver: str = ""
    history: pd.DataFrame | None = None
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            msg = f"status: expected one of {STATUSES}, got {self.status!r}"
            raise ValueError(msg)

    @property
    def usable(self) -> bool:
        """Whether ``status`` is in :data:`USABLE_STATUSES`."""
        return self.status in USABLE_STATUSES


@dataclass(frozen=True, kw_only=True)
class BCSSolution(Solution):
    """Result of Bayesian compressive sensing (Algorithm 1's estimation step).

    Attributes
    ----------
    variance : ndarray, shape (ny, nx)
        diag(Σ̂) of Eq. 11 for every unknown cell (0 in fixed cells).
    sigma0 : float
        Final noise standard deviation σ₀.
    sigma : ndarray, shape (ny, nx)
        Final prior standard deviations σₖ (0 in fixed cells).
    """

    variance: np.ndarray
    sigma0: float
    sigma: np.ndarray


def warn_not_converged(solver: str, n_iter: int, detail: str = "", *,
                       stacklevel: int = 3) -> None:
    """Issue the standard :class:`ConvergenceWarning` for ``status="max_iter"``.

    ``stacklevel`` counts from this function: 3 names the caller of the solver
    function that calls it; add one per wrapper in between.
    """
    msg = f"{solver} stopped at max_iter={n_iter} before converging"
    if detail:
        msg += f" ({detail})"
    msg += "; the returned x is the last iterate (status='max_iter')."
    warnings.warn(msg, ConvergenceWarning, stacklevel=stacklevel)
