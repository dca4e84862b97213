"""Ground-truth formulations in cvxpy (Sec. IV and V of the paper).

The fast solvers of :mod:`seethrough.solvers` are checked against these.  The
code is written to read like the mathematics, so that a new variant can be
prototyped by taking a problem and adding to it::

    problem, F = formulations.tv_problem(A, b, grid, constraint="ball", eps=0.5)
    weighted = problem.objective.expr + 0.1 * cvxpy.sum_squares(F)
    variant = cvxpy.Problem(cvxpy.Minimize(weighted), problem.constraints + [F <= 2])
    variant.solve(solver="CLARABEL")

``tv_problem``, ``tv``    TV minimisation, Eqs. 16-18, every norm / constraint / boundary
``bcs_map``               MAP estimate of Eq. 11 with the prior of Sec. IV-A
``ball_radius``           eps for the "ball" constraint from σ₀
``certificates``          duality-gap certificates of solved instances
``reference``             the stored reference problems (``reference/``)

This package imports :mod:`seethrough`; :mod:`seethrough` never imports it.
"""

from __future__ import annotations

import importlib
from typing import Any

from formulations import bcs, certificates, differences
from formulations._solve import SOLVERS, InfeasibleProblemError
from formulations.bcs import bcs_map, correlation, prior_cov, prior_factor
from formulations.certificates import Certificate, bcs_certificate, tv_certificate
from formulations.differences import forward_differences, tv_expression, tv_value
from formulations.total_variation import CONSTRAINTS, tv, tv_problem
from seethrough.channel import ball_radius


def __getattr__(name: str) -> Any:
    # ``reference`` is loaded on first use so that ``python -m formulations.reference``
    # does not find it already imported by the package.
    if name == "reference":
        return importlib.import_module("formulations.reference")
    msg = f"module 'formulations' has no attribute {name!r}"
    raise AttributeError(msg)


__all__ = [
    "tv_problem",
    "tv",
    "bcs_map",
    "ball_radius",
    "correlation",
    "prior_cov",
    "prior_factor",
    "forward_differences",
    "tv_expression",
    "tv_value",
    "Certificate",
    "tv_certificate",
    "bcs_certificate",
    "bcs",
    "certificates",
    "differences",
    "reference",
    "InfeasibleProblemError",
    "SOLVERS",
    "CONSTRAINTS",
]
