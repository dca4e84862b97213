"""Solver choice, settings and status mapping shared by the cvxpy formulations.

Clarabel (interior point, conic) is the default and is run at tight
tolerances, because these problems are the ground truth the fast solvers
are checked against.  OSQP may be named for the problems that are QPs; SCS
is the fallback when Clarabel fails.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from importlib import metadata
from typing import Any

import cvxpy as cp

from seethrough._validation import fail
from seethrough.solution import (
    ERROR,
    INFEASIBLE,
    MAX_ITER,
    OPTIMAL,
    OPTIMAL_INACCURATE,
    UNBOUNDED,
    warn_not_converged,
)

SOLVERS = ("CLARABEL", "OSQP", "SCS")

DEFAULT_SETTINGS: dict[str, dict[str, Any]] = {
    # Ground truth: ~1e-9 on the gap and feasibility, well below any fast solver's tolerance.
    "CLARABEL": {
        "tol_gap_abs": 1e-9,
        "tol_gap_rel": 1e-9,
        "tol_feas": 1e-9,
        "tol_ktratio": 1e-7,
        "max_iter": 500,
    },
    "OSQP": {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 200_000},
    "SCS": {"eps_abs": 1e-8, "eps_rel": 1e-8, "max_iters": 200_000},
}

_PACKAGES = {"CLARABEL": "clarabel", "OSQP": "osqp", "SCS": "scs"}


def _osqp_polish_setting() -> str:
    # OSQP 1.0 renamed "polish" to "polishing".
    try:
        major = int(metadata.version("osqp").split(".")[0])
    except (metadata.PackageNotFoundError, ValueError):
        major = 0
    return "polishing" if major >= 1 else "polish"


DEFAULT_SETTINGS["OSQP"][_osqp_polish_setting()] = True

_STATUS = {
    cp.OPTIMAL: OPTIMAL,
    cp.OPTIMAL_INACCURATE: OPTIMAL_INACCURATE,
    cp.USER_LIMIT: MAX_ITER,
    cp.INFEASIBLE: INFEASIBLE,
    cp.INFEASIBLE_INACCURATE: INFEASIBLE,
    cp.UNBOUNDED: UNBOUNDED,
    cp.UNBOUNDED_INACCURATE: UNBOUNDED,
    cp.SOLVER_ERROR: ERROR,
}


class InfeasibleProblemError(ValueError):
    """The formulation has no feasible point (or no finite optimum) for this data."""


@dataclass(frozen=True)
class SolveReport:
    """What a cvxpy solve produced, in seethrough's terms."""

    status: str
    cvxpy_status: str
    solver: str
    solver_version: str
    settings: dict[str, Any]
    n_iter: int
    solve_time: float
    fallback: str


def solver_version(solver: str) -> str:
    """Installed version of a solver's Python package."""
    try:
        return metadata.version(_PACKAGES[solver])
    except metadata.PackageNotFoundError:
        return "unknown"


def check_solver(solver: Any) -> str | None:
    """Upper-case solver name, or ``None`` for the default choice."""
    if solver is None:
        return None
    if not isinstance(solver, str) or solver.upper() not in SOLVERS:
        fail("solver", "one of " + ", ".join(repr(s) for s in SOLVERS) + " (any case) or None",
             solver)
    return solver.upper()


def solve(
    problem: cp.Problem,
    *,
    solver: str | None,
    solver_options: dict[str, Any] | None,
    what_instead: str,
) -> SolveReport:
    """Solve ``problem`` and map cvxpy's status to :data:`seethrough.STATUSES`.

    Parameters
    ----------
    solver : str or None
        ``None`` means Clarabel, falling back to SCS if Clarabel fails.
    solver_options : dict or None
        Overrides of :data:`DEFAULT_SETTINGS` for the chosen solver.
    what_instead : str
        Advice put into the error raised when the problem is infeasible or
        unbounded.

    Raises
    ------
    InfeasibleProblemError
        The solver proved the problem infeasible or unbounded.
    ValueError
        OSQP was asked for a problem that is not a QP.
    """
    chosen = check_solver(solver)
    if chosen == "OSQP" and not problem.is_qp():
        fail("solver", "'CLARABEL' or 'SCS' (OSQP solves QPs only; this problem has "
             "second-order cone constraints)", solver)
    order = [chosen] if chosen is not None else ["CLARABEL", "SCS"]
    fallback = ""
    last_error: Exception | None = None
    for name in order:
        settings = {**DEFAULT_SETTINGS[name], **(solver_options or {})}
        start = time.perf_counter()
        try:
            with warnings.catch_warnings():
                # cvxpy warns about inaccurate solutions; the status carries that information.
                warnings.simplefilter("ignore", UserWarning)
                problem.solve(solver=name, **settings)
        except cp.SolverError as exc:
            last_error = exc
            fallback = f"{name} failed ({exc}); "
            continue
        wall = time.perf_counter() - start
        status = _STATUS.get(problem.status, ERROR)
        if status == ERROR and name != order[-1]:
            fallback = f"{name} returned {problem.status}; "
            continue
        break
    else:
        msg = f"solver: every solver tried ({', '.join(order)}) failed: {last_error}"
        raise ValueError(msg)
    stats = problem.solver_stats
    report = SolveReport(
        status=status,
        cvxpy_status=str(problem.status),
        solver=name,
        solver_version=solver_version(name),
        settings=settings,
        n_iter=int(stats.num_iters or 0) if stats is not None else 0,
        solve_time=float(stats.solve_time) if stats is not None and stats.solve_time else wall,
        fallback=fallback + (f"used {name}" if fallback else ""),
    )
    if status in (INFEASIBLE, UNBOUNDED):
        msg = f"the problem is {status} for this data ({name}: {problem.status}); {what_instead}"
        raise InfeasibleProblemError(msg)
    if status == MAX_ITER:
        warn_not_converged(f"cvxpy/{name}", report.n_iter, "solver iteration limit")
    return report
