"""Total-variation minimisation in cvxpy: Eqs. 16-18 and their noisy variants.

The problems, for an image F (ny, nx) with f = vec(F) in cell order k::

    "equality"  min TV(f)                      s.t. b = A f              (Eq. 17)
    "ball"      min TV(f)                      s.t. ‖A f − b‖₂ ≤ eps
    "penalty"   min TV(f) + (mu/2)‖A f − b‖₂²                            (TVAL3's TV/L2)

each optionally with ``F[zero] = 0`` (the laser-free cells I_f: the rows
Φ_las f = 0 of Eq. 18) and with ``F ≥ 0`` (``nonneg``; an extension beyond
the paper, which leaves the sign of α free).  TV is Eq. 16 with the norm and
boundary of :mod:`formulations.differences`.

The discrete gradient is carried as variables ``gx, gy`` tied to F by the
constraints ``gx = Dx F, gy = Dy F``: the objective is then TV of g, and the
duals of those two constraints are the dual field p used by the optimality
certificate (:mod:`formulations.certificates`).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from formulations import _solve
from formulations.certificates import Certificate, tv_certificate
from formulations.differences import BOUNDARIES, NORMS, forward_differences, sum_of_norms
from seethrough._validation import (
    check_choice,
    check_mask,
    check_matrix,
    check_scalar,
    check_vector,
    fail,
)
from seethrough.grid import Grid, as_grid
from seethrough.solution import ERROR, OPTIMAL, OPTIMAL_INACCURATE, Solution

CONSTRAINTS = ("equality", "ball", "penalty")


@dataclass(frozen=True)
class TVModel:
    """A built TV problem with handles on the parts the certificate needs."""

    problem: cp.Problem
    F: cp.Variable
    gx: cp.Variable
    gy: cp.Variable
    gradient: tuple[cp.Constraint, cp.Constraint]
    data: cp.Constraint | None
    nonneg: cp.Constraint | None
    A: sp.csr_array
    b: np.ndarray
    grid: Grid
    options: dict[str, Any]


def _validated(
    A: Any, b: Any, grid: Any, norm: Any, constraint: Any, eps: Any, mu: Any, boundary: Any,
    zero: Any, nonneg: Any,
) -> dict[str, Any]:
    grid = as_grid(grid)
    A = check_matrix("A", A, grid.n)
    b = check_vector("b", b, A.shape[0])
    norm = check_choice("norm", norm, NORMS)
    constraint = check_choice("constraint", constraint, CONSTRAINTS)
    boundary = check_choice("boundary", boundary, BOUNDARIES)
    if constraint == "ball":
        if eps is None:
            fail("eps", "a radius >= 0 with constraint='ball' (e.g. formulations.ball_radius"
                 "(sigma0, m))", eps)
        eps = check_scalar("eps", eps, low=0.0)
    if constraint == "penalty":
        if mu is None:
            fail("mu", "a weight > 0 with constraint='penalty'", mu)
        mu = check_scalar("mu", mu, low=0.0, low_inclusive=False)
    zero = check_mask("zero", zero, grid.shape)
    if not isinstance(nonneg, bool | np.bool_):
        fail("nonneg", "True or False", nonneg)
    return {
        "A": A, "b": b, "grid": grid, "norm": norm, "constraint": constraint,
        "eps": eps if constraint == "ball" else None,
        "mu": mu if constraint == "penalty" else None,
        "boundary": boundary, "zero": zero, "nonneg": bool(nonneg),
    }


def _build(opts: dict[str, Any]) -> TVModel:
    A, b, grid = opts["A"], opts["b"], opts["grid"]
    F = cp.Variable(grid.shape, name="F")
    f = cp.vec(F, order="C")  # cell order k = iy*nx + ix, matching the columns of A
    gx = cp.Variable(grid.shape, name="gx")
    gy = cp.Variable(grid.shape, name="gy")
    dx, dy = forward_differences(F, boundary=opts["boundary"])
    gradient = (gx == dx, gy == dy)
    tv = sum_of_norms(gx, gy, norm=opts["norm"])  # TV(f), Eq. 16

    constraints: list[cp.Constraint] = list(gradient)
    data: cp.Constraint | None = None
    if opts["constraint"] == "equality":
        data = A @ f == b  # Eq. 17
        objective = tv
    elif opts["constraint"] == "ball":
        data = cp.SOC(cp.Constant(opts["eps"]), A @ f - b)  # ‖A f − b‖₂ ≤ eps
        objective = tv
    else:
        objective = tv + opts["mu"] / 2 * cp.sum_squares(A @ f - b)
    if data is not None:
        constraints.append(data)
    if opts["zero"] is not None and opts["zero"].any():
        constraints.append(F[opts["zero"]] == 0)  # Φ_las f = 0, Eq. 18
    nonneg = None
    if opts["nonneg"]:
        nonneg = F >= 0
        constraints.append(nonneg)
    problem = cp.Problem(cp.Minimize(objective), constraints)
    options = {k: opts[k] for k in ("norm", "constraint", "eps", "mu", "boundary", "zero",
                                    "nonneg")}
    return TVModel(problem, F, gx, gy, gradient, data, nonneg, A, b, grid, options)


def tv_problem(
    A: Any,
    b: Any,
    grid: Any,
    *,
    norm: str = "anisotropic",
    constraint: str = "equality",
    eps: float | None = None,
    mu: float | None = None,
    boundary: str = "periodic",
    zero: Any = None,
    nonneg: bool = False,
) -> tuple[cp.Problem, cp.Variable]:
    """The TV minimisation problem of Eqs. 16-18 as a cvxpy problem (not solved).

    Parameters
    ----------
    A : sparse or dense matrix, shape (m, ny*nx)
        Measurement matrix Φ, columns in the cell order of :class:`seethrough.Grid`.
    b : array, shape (m,)
        Measurements (centred RSSI ỹ).
    grid : Grid or (ny, nx)
    norm : {"anisotropic", "isotropic"}
        ℓ1 or ℓ2 norm of the per-cell gradient in Eq. 16.
    constraint : {"equality", "ball", "penalty"}
        ``b = A f`` (Eq. 17); ``‖A f − b‖₂ ≤ eps``; or the objective
        ``TV(f) + (mu/2)‖A f − b‖₂²``.
    eps : float, required with ``constraint="ball"``
        Radius; :func:`ball_radius` gives one from σ₀.
    mu : float, required with ``constraint="penalty"``
    boundary : {"periodic", "neumann"}
        Difference past the last column / row (see :mod:`formulations.differences`).
    zero : bool array (ny, nx), optional
        Cells fixed to 0 (I_f; the Φ_las rows of Eq. 18).
    nonneg : bool
        Add F ≥ 0 (an extension beyond the paper).

    Returns
    -------
    problem : cvxpy.Problem
        Constraints, in this order: ``gx = Dx F``, ``gy = Dy F``, the data
        constraint (equality / ball), ``F[zero] = 0``, ``F ≥ 0`` (the last
        three when they apply).
    F : cvxpy.Variable, shape (ny, nx)
        The image; ``cvxpy.vec(F, order="C")`` is f in cell order.

    Examples
    --------
    >>> import numpy as np
    >>> problem, F = tv_problem(np.eye(4), [0.0, 1.0, 1.0, 0.0], (2, 2))
    >>> _ = problem.solve(solver="CLARABEL")
    >>> bool(np.allclose(F.value, [[0, 1], [1, 0]], atol=1e-6))
    True
    """
    model = _build(_validated(A, b, grid, norm, constraint, eps, mu, boundary, zero, nonneg))
    return model.problem, model.F


def _advice(opts: dict[str, Any]) -> str:
    if opts["constraint"] == "equality":
        return ("with noisy data b = A f (with the zero / nonneg constraints) may have no "
                "solution: use constraint='ball' with eps = formulations.ball_radius(sigma0, m), "
                "or constraint='penalty'")
    if opts["constraint"] == "ball":
        return "eps is too small for this data and these constraints: raise eps or use 'penalty'"
    return "check the zero mask and nonneg options"


def duals(model: TVModel) -> tuple[np.ndarray, np.ndarray]:
    """Dual field ``p`` (2, ny, nx) and data multiplier ``y`` (m,) of a solved model.

    Signs follow the Lagrangian ``TV(g) − pᵀ(g − D F) + yᵀ(b − A f) + ...``,
    for which dual feasibility is ``p ∈ ∂‖·‖(g)`` per cell and
    ``Dᵀp = Aᵀy`` on the free cells (see :func:`tv_certificate`).

    cvxpy's Lagrangian is ``f + λᵀ(lhs − rhs)``: the dual of ``g == D F``
    is −p and that of ``A f == b`` is −y; the dual of the cone
    ``SOC(eps, A f − b)`` is the pair (‖y‖, y).  The penalty has no data
    constraint: y = mu (b − A f), the stationarity of its quadratic term.
    """
    p = -np.stack([np.asarray(c.dual_value, dtype=float) for c in model.gradient])
    opts = model.options
    if opts["constraint"] == "equality":
        y = -np.asarray(model.data.dual_value, dtype=float).ravel()
    elif opts["constraint"] == "ball":
        y = np.asarray(model.data.dual_value[1], dtype=float).ravel()
    else:
        # Stationarity of (mu/2)‖r‖² in the residual r = A f − b.
        y = opts["mu"] * (model.b - model.A @ np.asarray(model.F.value, dtype=float).ravel())
    return p, y


CERTIFIED_RTOL = 1e-6
"""An "optimal" whose certificate leaves a larger relative gap is reported as inaccurate."""


def tv(
    A: Any,
    b: Any,
    grid: Any,
    *,
    norm: str = "anisotropic",
    constraint: str = "equality",
    eps: float | None = None,
    mu: float | None = None,
    boundary: str = "periodic",
    zero: Any = None,
    nonneg: bool = False,
    solver: str | None = None,
    solver_options: dict[str, Any] | None = None,
) -> Solution:
    """Solve the TV problem of :func:`tv_problem` (Eqs. 16-18) with cvxpy.

    Arguments as :func:`tv_problem`, plus:

    Parameters
    ----------
    solver : {"CLARABEL", "OSQP", "SCS"} or None
        Case-insensitive.  ``None``: Clarabel at tight tolerances, SCS if
        Clarabel fails.  OSQP only for the QPs (anisotropic with
        ``"equality"`` or ``"penalty"``).
    solver_options : dict, optional
        Overrides of the solver settings (``formulations._solve.DEFAULT_SETTINGS``).

    Returns
    -------
    Solution
        ``x`` (ny, nx) with the ``zero`` cells set to exactly 0 and, with
        ``nonneg``, negatives of solver-tolerance size clipped to 0;
        ``objective`` is TV(x) (+ the penalty) evaluated in numpy at that
        ``x``; ``info["certificate"]`` the optimality certificate
        (:class:`formulations.certificates.Certificate` as a dict),
        ``info["p"]``, ``info["y"]`` the duals, plus solver name, version,
        settings and cvxpy's status.

    Raises
    ------
    formulations.InfeasibleProblemError
        (a ValueError) when the problem has no solution, saying what to use instead.
    """
    opts = _validated(A, b, grid, norm, constraint, eps, mu, boundary, zero, nonneg)
    model = _build(opts)
    report = _solve.solve(model.problem, solver=solver, solver_options=solver_options,
                          what_instead=_advice(opts))
    info: dict[str, Any] = {
        "cvxpy_status": report.cvxpy_status,
        "solver_version": report.solver_version,
        "solver_settings": report.settings,
        "cvxpy_version": cp.__version__,
        "cvxpy_value": model.problem.value,
        "fallback": report.fallback,
        "options": {k: v for k, v in opts.items() if k in ("norm", "constraint", "eps", "mu",
                                                            "boundary", "nonneg")},
    }
    solver_name = f"cvxpy/{report.solver}"
    if model.F.value is None or report.status == ERROR:
        warnings.warn(f"{solver_name} failed ({report.cvxpy_status}); x is NaN (status='error')",
                      RuntimeWarning, stacklevel=2)
        return Solution(x=np.full(opts["grid"].shape, np.nan), objective=math.nan,
                        status=ERROR, n_iter=report.n_iter, solve_time=report.solve_time,
                        solver=solver_name, info=info)
    x = np.asarray(model.F.value, dtype=float).copy()
    if opts["zero"] is not None:
        x[opts["zero"]] = 0.0
    if opts["nonneg"]:
        x = np.maximum(x, 0.0)
    p, y = duals(model)
    cert: Certificate = tv_certificate(
        opts["A"], opts["b"], opts["grid"], x, p=p, y=y, norm=opts["norm"],
        constraint=opts["constraint"], eps=opts["eps"], mu=opts["mu"],
        boundary=opts["boundary"], zero=opts["zero"], nonneg=opts["nonneg"],
    )
    info.update(certificate=cert.as_dict(), p=p, y=y)
    status = report.status
    # (An optimum of 0 has no relative gap to speak of: the gap must also exceed 1e-9 of
    # ‖b‖, the scale TV takes from the data.)
    floor = 1e-9 * float(np.linalg.norm(opts["b"]))
    if status == OPTIMAL and cert.relative_gap > CERTIFIED_RTOL and abs(cert.gap) > floor:
        # Clarabel's tolerances are absolute: on data of a small scale (b ~ 1e-6) it stops
        # "optimal" 2e-4 from the optimum, which its own certificate shows.
        status = OPTIMAL_INACCURATE
        warnings.warn(f"{solver_name} reported optimal, but the certificate's relative gap is "
                      f"{cert.relative_gap:.3g} > {CERTIFIED_RTOL:g} (status="
                      "'optimal_inaccurate'; rescale the data or tighten the solver's "
                      "absolute tolerances)", RuntimeWarning, stacklevel=2)
    return Solution(x=x, objective=cert.primal_objective, status=status,
                    n_iter=report.n_iter, solve_time=report.solve_time, solver=solver_name,
                    info=info)
