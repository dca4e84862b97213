"""Fast total-variation minimisation: every variant of ``formulations.tv`` (Eqs. 16-18).

The problem, with ``f`` the map on the unknown cells (the ``zero`` cells,
Φ_las f = 0 of Eq. 18, are eliminated: they are fixed to 0 and are not
unknowns), ``TV`` of Eq. 16 and ``A`` the ray matrix Φ::

    "equality"  min TV(f)                     s.t. A f = b            (Eq. 17/18)
    "ball"      min TV(f)                     s.t. ‖A f − b‖₂ ≤ eps
    "penalty"   min TV(f) + (mu/2) ‖A f − b‖₂²

optionally with ``f ≥ 0`` (``nonneg``).  See :func:`tv`.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import pandas as pd
import scipy.linalg as sla
import scipy.sparse as sp
from scipy.optimize import lsq_linear, nnls

from seethrough._validation import (
    check_array,
    check_choice,
    check_mask,
    check_matrix,
    check_scalar,
    check_vector,
    fail,
)
from seethrough.grid import as_grid
from seethrough.operators import BOUNDARIES
from seethrough.solution import (
    ERROR,
    INFEASIBLE,
    MAX_ITER,
    OPTIMAL,
    ConvergenceWarning,
    Solution,
    warn_not_converged,
)
from seethrough.solvers import _tv_cone as tv_cone
from seethrough.solvers import _tv_lp as tv_lp
from seethrough.solvers import _tv_metric_split as metric_split
from seethrough.solvers._blas import single_thread_blas
from seethrough.solvers._tv_certificate import Repairer, certify, dual_value
from seethrough.solvers._tv_data import (
    AffineProjector,
    GraphProjector,
    InconsistentData,
    RidgeFit,
    UnreliableFactor,
    direct_max_rows,
    gram_matrices,
)
from seethrough.solvers._tv_dual import dual_field
from seethrough.solvers._tv_kernels import (
    LaplacianSolver,
    fused_v_step,
    fused_w_step,
    grad,
    grad_adjoint,
    tv_value,
)
from seethrough.solvers._tv_polish import polish

NORMS = ("anisotropic", "isotropic")
CONSTRAINTS = ("equality", "ball", "penalty")
SOLVER_NAME = "seethrough.tv/admm"

_RELAX = 1.6  # over-relaxation of ADMM (Eckstein & Bertsekas 1992), 1.5-1.8 is customary
_CHECK_EVERY = 10  # iterations between certificate / polish attempts
_BALANCE_EVERY = 10  # iterations between penalty adaptations (residual balancing)
_SIGMA_RATIO = 1.0  # sigma / rho of the data split (measured: 0.3-10 change little)
_FEASIBILITY_AT = 300
"""A run with no feasible point after this many iterations asks once whether one exists
(:func:`_no_feasible_point`): infeasible data used to run all ``max_iter`` iterations first
(5,000 iterations, 0.4-4 s on 8 × 8 and 32 × 32 problems)."""
_EARLY_LP_ENTRIES = 4e5
"""Up to this many entries of A (32² at 15 %: 1.6e5; 32² with 390 rays) the early
feasibility question of f ≥ 0 equality data is the full LP, not HiGHS's presolve alone:
on feasible data 13 ms at 24² and 29 ms at 32² (48², 8e5 entries: 0.25 s, against 45 ms
for the presolve).  Noisy rays that no f ≥ 0 fits, which the presolve cannot decide, ran
all 5,000 iterations to be declared infeasible: 13.6 s on 16 × 32 with 154 rays, 26 s on
32² with 197 dense rays; the LP says so in 0.3 s each."""
_SPLIT_AFTER = 100
"""Iterations of the first stage before the second (anisotropic or isotropic penalty, every
cell unknown, no bound; see :func:`_two_stages`).  Coordinated equality data certify
within 10-20."""
_SETTLED_GAP = 0.05  # nonneg: the relaxation is near its optimum ...
_BINDING = 1e-2  # ... and f >= 0 binds: stop it and go on with the bound
_SUPPORT_MAX_ENTRIES = 5e7  # dense A_F of the support point: at most 400 MB
_SUPPORT_ROUNDS = 8
"""Supports tried per support point, each without the cells the last one made negative
(measured at 64² random rays, f ≥ 0 equality: 5-8 rounds from the ADMM iterate)."""
_ANCHOR_ITERS = 2000  # projected-gradient steps of a non-negative ball's anchor
_DENSE_NNLS_ENTRIES = 4e6  # ... and, should they fail, dense Lawson-Hanson up to this m·n
_SHIFT_STEPS = 100  # golden-section steps of the penalty's constant shift (0.618¹⁰⁰ ≈ 1e-21)
_NONNEG_SPLIT = True
"""f ≥ 0 (every cell unknown, equality or ball): the stage after the
relaxation is ``_tv_metric_split.run_nonneg_split`` (its exact data step and the bound
split ``p = f``) rather than this module's ADMM with ``p = f`` added."""
_LP_VERTEX = True
"""Anisotropic equality problems of at most ``_tv_lp.MAX_CELLS`` unknown cells that the
first 100 iterations (or, with f ≥ 0, the relaxation) have not certified go to HiGHS's
LP solver, whose point and duals are certified here (``_tv_lp``)."""
_CONE_FALLBACK = True
"""Problems of at most ``_tv_cone.MAX_CELLS`` unknown cells that ``_tv_cone.wait(cells)``
iterations leave uncertified are handed to the interior point method of ``_tv_cone``, whose
point and multipliers are certified here."""
_CONE_END_MIN = 2000
"""Where the stage comes only at the end of a run, it does so when ``max_iter`` is at least
this (a smaller cap is a budget the caller chose)."""
_RELAX_CAP = 300
"""... and the relaxation without f ≥ 0 runs at most this many iterations before it
(measured at 64² random rays, a ball of σ₀ = 0.01: with the default budget, max_iter / 4
= 1,250, of which the relaxation used all, 2,330 iterations in all; with 300, 1,430)."""
_POINT_EVERY = 4
"""Ball / penalty: checks between tries of the point's multiplier while the field's is the
better one.  Each try is a repair (3-5 ms at 64², 16 ms at 128²): on the noisy benchmark's
cases, where it never wins, the tries cost 4-5 % of the solve (at every check, 5-30 %);
every 8 checks cost a randomized set of 200 small ball problems 5 % more iterations."""


def _validate(A, b, grid, norm, constraint, eps, mu, boundary, zero, nonneg, x0, tol, max_iter,
              callback):
    grid = as_grid(grid)
    A = check_matrix("A", A, grid.n)
    b = check_vector("b", b, A.shape[0])
    norm = check_choice("norm", norm, NORMS)
    constraint = check_choice("constraint", constraint, CONSTRAINTS)
    boundary = check_choice("boundary", boundary, BOUNDARIES)
    if constraint == "ball":
        if eps is None:
            fail("eps", "a radius >= 0 with constraint='ball'", eps)
        eps = check_scalar("eps", eps, low=0.0)
    else:
        eps = None
    if constraint == "penalty":
        if mu is None:
            fail("mu", "a weight > 0 with constraint='penalty'", mu)
        mu = check_scalar("mu", mu, low=0.0, low_inclusive=False)
    else:
        mu = None
    zero = check_mask("zero", zero, grid.shape)
    if not isinstance(nonneg, bool | np.bool_):
        fail("nonneg", "True or False", nonneg)
    if x0 is not None:
        x0 = check_array("x0", x0)
        if x0.shape not in (grid.shape, (grid.n,)):
            fail("x0", f"an array of shape {grid.shape} (or ({grid.n},))", x0)
        x0 = x0.reshape(grid.shape)
    tol = check_scalar("tol", tol, low=0.0, low_inclusive=False, high=1.0)
    max_iter = check_scalar("max_iter", max_iter, low=0, integer=True)
    if callback is not None and not callable(callback):
        fail("callback", "a callable or None", callback)
    return grid, A, b, norm, constraint, eps, mu, boundary, zero, bool(nonneg), x0, tol, max_iter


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
    x0: Any = None,
    tol: float = 1e-6,
    max_iter: int = 5000,
    callback: Callable[[int, np.ndarray], Any] | None = None,
) -> Solution:
    """Minimise TV (Eq. 16) subject to the ray data: Eq. 17, Eq. 18 and noisy variants.

    Same arguments, meaning and return type as ``formulations.tv`` (the cvxpy
    ground truth), plus ``x0``, ``tol``, ``max_iter`` and ``callback``.

    Parameters
    ----------
    A : sparse or dense matrix, shape (m, ny*nx)
        Ray matrix Φ (:func:`seethrough.rays.ray_matrix`).  Duplicate,
        dependent and empty rows are allowed.
    b : array, shape (m,)
        Measurements (centred RSSI ỹ).
    grid : Grid or (ny, nx)
    norm : {"anisotropic", "isotropic"}
        ℓ1 or ℓ2 norm of the per-cell gradient ``D_{i,j}(f)`` of Eq. 16.
    constraint : {"equality", "ball", "penalty"}
        ``A f = b`` (Eq. 17); ``‖A f − b‖₂ ≤ eps``; or the objective
        ``TV(f) + (mu/2)‖A f − b‖₂²``.
    eps, mu : float
        Required with ``"ball"`` (radius ≥ 0; 0 is solved as ``"equality"``,
        the same problem) resp. ``"penalty"`` (weight > 0).
    boundary : {"periodic", "neumann"}
        Difference past the last column / row (:mod:`seethrough.operators`).
    zero : bool array (ny, nx), optional
        Cells fixed to 0 (I_f, Φ_las of Eq. 18).  They are eliminated from
        the unknowns; the differences between them and their neighbours are
        part of TV as usual.
    nonneg : bool, default False
        Add ``f ≥ 0``.
    x0 : array (ny, nx), optional
        Warm start (e.g. the solution of a neighbouring problem).  Its
        multipliers are estimated from the optimality conditions at ``x0``
        and ``x0`` is put to the certificate before the first iteration.  That
        certifies it when its face is polished and certified as in a cold run
        (the reference problems' anisotropic equality, penalty and ball
        optima: at once or at the first check); otherwise the estimated
        multipliers are poor (relative gaps 0.04-0.36 on 8 × 8 optima of
        every variant) and the run can take as many iterations as a cold
        start, or more (an 8 × 8 isotropic non-negative optimum: 1,610 against
        730).
    tol : float, default 1e-6
        Relative optimality gap at which to stop (see Notes).  1e-6 keeps the
        returned objective well inside the 1e-4 agreement with Clarabel's
        optimum that the tests demand.
    max_iter : int, default 5000
        ADMM iteration cap.
    callback : callable, optional
        ``callback(k, x)`` after iteration ``k`` with the current map (ny, nx).

    Returns
    -------
    Solution
        ``x`` (ny, nx) with the ``zero`` cells exactly 0; ``objective`` TV(x)
        (+ the penalty); ``status`` ``"optimal"``, ``"max_iter"`` (with a
        :class:`~seethrough.ConvergenceWarning`), ``"infeasible"`` (an
        inconsistent equality system: ``info["message"]`` suggests
        ``constraint="ball"``; a ball whose rays that meet no unknown cell
        alone exceed eps; no unknown cell and data that f = 0 does not meet;
        when a run reaches no feasible point: non-negative equality data
        that need negative values, a ball smaller than the least residual;
        asked after 300 iterations with none, cheaply (HiGHS's presolve, dense
        fits of small problems), and fully at the end of such a run)
        or ``"error"`` with a ``RuntimeWarning`` (the
        Cholesky factor of ``A Aᵀ`` does not reproduce the data: rays dependent
        to within rounding, beyond what its rank detection resolves; or
        iterates that overflowed before any feasible point was held; ``x`` is
        NaN); ``history`` one row per iteration
        (``iteration, objective, primal_residual, dual_residual, rho, gap``);
        ``info``: ``gap`` (certified relative gap), ``lower_bound``,
        ``residual`` (‖A x − b‖₂ in the units of b), ``polished``, ``y`` (data
        multiplier), ``dropped_rows``, ``pivoted_factor`` (the factor of
        ``A Aᵀ`` was redone with pivoting, see Notes), and ``stage`` when a
        later stage ended the run (``"metric split"``, ``"nonneg metric
        split"``, ``"lp vertex"`` with ``lp_seconds``, ``"cone ipm"`` with
        ``ipm_iterations``, ``ipm_converged`` and ``ipm_seconds``; see Notes).

    Notes
    -----
    **Algorithm.**  ADMM (Boyd et al., "Distributed optimization and
    statistical learning via the alternating direction method of
    multipliers", 2011) on the splitting ``w = D f`` (TV prox: soft
    thresholding), ``v = f`` with ``v`` in the data set, ``p = f`` with
    ``p ≥ 0`` (only with ``nonneg``).  The f-step solves
    ``(ρ DᵀD + σ I) f = …``, diagonalised by the 2-D FFT (periodic) or DCT
    (neumann), which is TVAL3's observation (C. Li, PhD thesis, Rice 2009,
    the solver the paper uses) carried to an exact step.  The data step is
    the Euclidean projection onto ``{A f = b}`` (Cholesky of ``A Aᵀ`` once,
    with rank detection for duplicate / empty rows) or onto the graph
    ``{(v, t): t = A v}`` followed by the prox of the ball / penalty; a run
    that keeps solving with the factor turns it into the explicit inverse
    (one two-thread symmetric product per solve instead of two triangular
    solves; returned points are refined to rounding-level residuals, see
    ``seethrough.solvers._tv_data.GramSolver``).  Zero
    cells are pinned in the data step.  ρ = σ is adapted by residual
    balancing (Boyd et al. §3.4.1) and over-relaxation 1.6 is used.  The
    shrinkage, dual updates and residuals of one iteration run as two fused
    numba sweeps over the grid.  The m × m factor is built whenever it fits
    in 60 % of the memory available (8 m² bytes; two such matrices for
    ``"ball"`` / ``"penalty"``; ``seethrough.solvers._tv_data.direct_max_rows``).
    Measured on 2 cores: 256 × 256 at 15 % (9,830 rays) takes 3.4-3.8 s to
    factor; at 362 × 362 (19,657 rays, 3.1 GB) the whole anisotropic solve
    took 65 s with coordinated and 165 s with random rays, at 512 × 512
    (39,322 rays, 12.4 GB) 12.5 and 19 min.  Above that the data step uses
    conjugate gradients, which converge too slowly on rays to be useful, and
    the solver warns.  The factor's rank detection (no pivoting) is checked
    once: when its least-norm fit misses the data (seen at 512 × 512 with
    39,322 coordinated rays: 1,797 rays dropped as dependent, the fit off by
    1.3 relative to ‖b‖) the factor is redone with diagonal pivoting
    (LAPACK ``dpstrf``, one thread), and if that fit misses too the status is
    ``"error"`` instead of iterations on a wrong projection.  Iterates that
    overflow stop the run with the best feasible point held.

    With ``nonneg`` the problem without ``f ≥ 0`` is solved first (a
    quarter of ``max_iter``): when its certified optimum is non-negative it
    is optimal for the constrained problem as well; otherwise ADMM
    continues from it with the split ``p = f ≥ 0``.  Dense linear algebra
    runs on one BLAS thread (see ``_blas``).

    **Second stage.**  The anisotropic problems and the isotropic penalty
    (up to ``nnz(A) · m ≤ 3e8``) with every cell unknown and no bound
    continue, when the first 100 iterations have not certified them
    and a feasible point is held, with two-block ADMM whose data step is exact
    in the metric of D (``f = argmin ‖Df − g‖²`` over ``{Af = b}``, the ball,
    or with the penalty added, through ``A L⁺ Aᵀ`` formed once;
    ``seethrough.solvers._tv_metric_split``), up to ``nnz(A) · m ≤ 3e8``
    (64² at 15 %: 3.4e7; for the penalty 2e9, 128²).  Measured at 64², 15 %,
    tol 1e-4: random rays, equality, certified in 1,100-1,320 iterations
    (0.8-1.2 s) where the first
    stage alone ended at max_iter = 5,000 (3.0-3.4 s, certified gaps
    1.7e-4-3.5e-4); on noisy data the penalty in 380-530 iterations
    (0.4-0.7 s) against 2,730-3,000 (2.0-2.1 s), the ball in 380-540
    (0.5-0.9 s) against 1,110-1,320 (0.8-1.0 s); at 128² the penalty in
    540-640 (7.6-8.6 s) where the first stage ended at max_iter = 3,000
    (16-18 s).  Its certificates come from the averaged multiplier, with
    projections, at a schedule that thins out far from the tolerance
    (``_tv_metric_split.next_certificate``): random equality data then
    certified in 1,040-1,110 iterations instead of 1,200-1,320, the ball in
    410 instead of 540, and 32² random equality data in 1,320-1,640 instead
    of 2,040-2,180; the isotropic penalty at 64² in 230-470 iterations
    against 450-820 (0.36-0.55 s against 0.37-0.64 s).  ``info["stage"]`` is
    then ``"metric split"``.

    **Small LPs.**  Anisotropic equality problems of at most
    ``_tv_lp.MAX_CELLS`` unknown cells that the first 100 iterations (or,
    with ``nonneg``, the relaxation) have not certified are solved as the LP
    they are by HiGHS (interior point with crossover, ``scipy.optimize.linprog``);
    its point is projected onto ``A f = b`` and its duals are certified here
    like ADMM's (``info["stage"] == "lp vertex"``); if HiGHS fails or its
    point does not certify, ADMM goes on.  Random rays at 15 %, tol 1e-4,
    quiet machine: 16² in 0.06 s against 0.18-0.21 s for the ADMM stages, 32²
    in 0.25-0.26 s against 0.30-0.33 s, at the exact vertex.

    **Small cone programmes.**  Problems of every variant with at most
    ``_tv_cone.MAX_CELLS`` = 1,024 unknown cells that 500 iterations (1,000 above
    144 cells, 2,000 above 256; when ``max_iter`` is larger; above 576 cells at
    the end of a run of at least 2,000) leave uncertified go to a primal-dual
    interior point method for second-order cone QPs (Nesterov-Todd scaling,
    Mehrotra's predictor-corrector, after Vandenberghe's account of CVXOPT;
    ``seethrough.solvers._cone_ipm``); its point and multipliers are certified
    here like ADMM's (``info["stage"] == "cone ipm"``), and if they do not
    certify, ADMM goes on from its best point for the rest of ``max_iter``.
    This is ADMM's slow tail on small problems: of the 600 random problems
    of ``experiments.random_problems`` (4 × 4 to 16 × 16, every variant and
    corner case) 16 ended at max_iter = 5,000 after 0.5-2.2 s; each now
    certifies in 0.16-0.40 s (10-30 Newton steps, 0.05-0.16 s in all).

    **Support identification and polishing.**  Every 10 iterations (backing
    off geometrically), the differences that ADMM's shrinkage sets to zero
    (for the isotropic norm: the cells whose whole gradient it sets to zero)
    define regions of equal value; the reduced problem on that face (a
    least-squares system in one value per region) is solved exactly and
    checked as below.  For the anisotropic norm this gives the exact LP
    vertex once the support has settled, typically long before ADMM
    converges; for the isotropic norm it gives the exact optimum when that is
    piecewise constant (measured at 64² with coordinated rays: certified at
    iteration 10 instead of 450), and otherwise ADMM goes on.  The face's
    dual field comes from FISTA (Beck & Teboulle 2009) on the free part of
    ∂TV, whose steps run as two fused numba sweeps (0.18 ms a step at 64²),
    or, for equality data with up to 1,024 rays, as one compiled loop (0.2-0.3
    ms a step at 64² with the sparse products and the Gram solve inside);
    the face is tried first, and the certificate at the ADMM iterate is
    computed only when the face does not certify.

    **Stopping rule.**  Stop with ``status="optimal"`` when a primal point
    ``x`` (feasible to rounding for ``"equality"``; ``‖Ax − b‖ ≤ eps(1 + tol)``
    for ``"ball"``) and an exactly dual-feasible pair ``(z, y)`` (the ADMM
    multipliers, or the polished face's, corrected by a minimum-norm graph
    Laplacian solve, pulled towards the unit ball by over-relaxed alternating
    projections, and scaled into it) give
    ``(P(x) − D(z, y)) ≤ tol · max(|P(x)|, 1e-9 P(x⁰), 1e-12)`` — a certified
    relative duality gap, with an absolute floor a billionth of the starting
    point's objective P(x⁰) so that an optimum of 0 (a constant map that fits
    the data) can be certified (the dual objective is maximised in closed form over the
    part of y that empty / dependent rays leave free; and D is at least 0, the value
    of the multiplier 0, since P ≥ 0).  With every cell unknown, the constant
    map that fits the data best is tried before the first iteration: where it is
    feasible (and not negative, with ``nonneg``) and its objective is within the
    gap of 0 (TV 0, data fitted), the multiplier 0 certifies it at once
    (``n_iter`` = 0).  What is left of the
    dual equality after the correction (a face's edges cannot always carry
    it) is charged by weak duality with a residual r, P(f*) ≥ D(y) + rᵀf*,
    through a bound on the optimum's values that its TV gives (``c·P(x)``
    per unit of ‖r‖₁, see ``_ADMM._residual_charge``), not through the
    current point.  Certificates are computed every 10 iterations (in the
    second stage, more rarely while the gap is far from ``tol``).  Otherwise
    stop at ``max_iter`` with ``status="max_iter"`` and a
    ``ConvergenceWarning``.

    Examples
    --------
    >>> import numpy as np
    >>> sol = tv(np.eye(4), [0.0, 1.0, 1.0, 0.0], (2, 2))
    >>> bool(np.allclose(sol.x, [[0, 1], [1, 0]])), sol.status
    (True, 'optimal')
    """
    with single_thread_blas():
        return _tv(A, b, grid, norm=norm, constraint=constraint, eps=eps, mu=mu,
                   boundary=boundary, zero=zero, nonneg=nonneg, x0=x0, tol=tol,
                   max_iter=max_iter, callback=callback)


def _tv(A, b, grid, *, norm, constraint, eps, mu, boundary, zero, nonneg, x0, tol, max_iter,
        callback) -> Solution:
    t_start = time.perf_counter()
    (grid, A, b, norm, constraint, eps, mu, boundary, zero, nonneg, x0, tol,
     max_iter) = _validate(A, b, grid, norm, constraint, eps, mu, boundary, zero, nonneg, x0,
                           tol, max_iter, callback)
    if constraint == "ball" and eps == 0.0:
        # ‖Af − b‖ ≤ 0 is A f = b: the equality solver reaches it exactly (the ball's
        # ADMM would only approach it).
        constraint, eps = "equality", None
    trivial = _rays_without_unknowns(A, b, grid, zero=zero, constraint=constraint, eps=eps,
                                     mu=mu, t_start=t_start)
    if trivial is not None:
        return trivial
    solver = _ADMM(A, b, grid.shape, norm=norm, constraint=constraint, eps=eps, mu=mu,
                   boundary=boundary, zero=zero, nonneg=nonneg, tol=tol)
    try:
        solver.setup()
    except InconsistentData as err:
        msg = (f"the equality system A f = b has no solution ({err}; rows "
               f"{err.rows[:5].tolist()}{'...' if err.rows.size > 5 else ''}): noisy or "
               "duplicate rays, or rays through zero cells only with b != 0; use "
               "constraint='ball' with eps >= the noise norm, or constraint='penalty'")
        return Solution(x=np.full(grid.shape, np.nan), objective=math.nan, status=INFEASIBLE,
                        n_iter=0, solve_time=time.perf_counter() - t_start, solver=SOLVER_NAME,
                        info={"message": msg, "inconsistent_rows": err.rows})
    except UnreliableFactor as err:
        msg = (f"{SOLVER_NAME}: the Cholesky factor of A Aᵀ is numerically unreliable ({err}): "
               "rays that are dependent to within rounding; use constraint='ball' with a "
               "small eps (its Gram matrix I + A Aᵀ is well conditioned), or fewer rays")
        warnings.warn(msg, RuntimeWarning, stacklevel=3)
        return Solution(x=np.full(grid.shape, np.nan), objective=math.nan, status=ERROR,
                        n_iter=0, solve_time=time.perf_counter() - t_start, solver=SOLVER_NAME,
                        info={"message": msg, "fit_residual": err.residual,
                              "dropped_rows": err.n_dropped})
    if not solver.proj.direct:
        arrays = gram_matrices(constraint)
        m = solver.A_u.shape[0]
        warnings.warn(
            f"{SOLVER_NAME}: the {arrays} m x m Gram matri{'x' if arrays == 1 else 'ces'} of "
            f"m = {m} rays ({arrays * 8e-9 * m * m:.1f} GB) exceed the cap of "
            f"{direct_max_rows(arrays)} rays (the memory available, see "
            "seethrough.solvers._tv_data.direct_max_rows); the data step uses conjugate "
            "gradients, which converge slowly on rays (minutes per iteration on 512 x 512): "
            "use a coarser grid or fewer rays", RuntimeWarning, stacklevel=3)
    result = None
    # Small problems go to the interior point method of _tv_cone once ADMM has spent
    # tv_cone.wait(cells) iterations on them uncertified (ADMM goes on if that does not
    # certify), or, above its sizes, at the end of the run.
    cone, stage_iter = False, max_iter
    if _CONE_FALLBACK and tv_cone.available(solver):
        wait = tv_cone.wait(solver.keep.size, solver.constraint)
        if wait is None:
            cone = max_iter >= _CONE_END_MIN
        elif max_iter > wait:
            cone, stage_iter = True, wait
    if nonneg and max_iter > 0:
        # Solve the relaxation without f >= 0 first: when its certified optimum is
        # non-negative it is optimal for the constrained problem too (λ = 0 is a valid
        # bound multiplier), and the relaxation converges much faster than the ADMM
        # with the extra split.  Otherwise continue from it with the bound; the
        # relaxation is cut short once it is near its optimum (certified gap 5 %) and
        # clearly negative (below -1 % of its peak), where f >= 0 is binding anyway
        # (measured on the demo's 48 x 48 problems: 900-1,250 relaxation iterations saved).
        budget = min(max(min(max_iter, 50), max_iter // 4), stage_iter)
        if _NONNEG_SPLIT and metric_split.available_nonneg(solver):
            budget = min(budget, _RELAX_CAP)
        solver.nonneg = False
        relaxed = solver.run(x0=x0, max_iter=budget, callback=callback, stop_if_negative=True)
        x_r = relaxed["x"]
        top = float(np.abs(x_r).max(initial=0.0))
        solver.nonneg = True
        solver._x_ls = None
        if relaxed["info"]["breakdown"] is not None:
            # The relaxation's point need not be >= 0: the nearest feasible one, if any.
            x_c = solver.primal_candidate(np.maximum(x_r, 0.0)) if np.isfinite(x_r).all() \
                else x_r
            feasible = np.isfinite(x_c).all() and solver.feasible(x_c)
            relaxed["x"] = x_c if feasible else np.full(grid.shape, np.nan)
            relaxed["objective"] = solver.objective(x_c) if feasible else math.nan
            # The relaxation's lower bound is one for the problem with f >= 0 as well.
            lb = relaxed["info"]["lower_bound"]
            gap = (solver.relative_gap(relaxed["objective"], lb)
                   if feasible and math.isfinite(lb) else math.inf)
            relaxed["gap"] = relaxed["info"]["gap"] = gap
            result = relaxed
        elif relaxed["info"]["infeasible"]:
            result = relaxed  # no f at all fits the data: none with f >= 0 either
        elif relaxed["converged"] and x_r.min(initial=0.0) >= -1e-9 * max(top, 1e-300):
            x_r = np.maximum(x_r, 0.0)
            relaxed["x"] = x_r
            relaxed["objective"] = solver.objective(x_r)
            relaxed["info"]["relaxation"] = "f >= 0 not binding: optimum of the relaxation"
            result = relaxed
        else:
            result = _nonneg_stages(solver, relaxed, max_iter=stage_iter, callback=callback)
    if result is None:
        result = _two_stages(solver, x0=x0, max_iter=stage_iter, callback=callback)
    if (cone and not result["converged"] and max_iter > 0
            and result["info"]["breakdown"] is None and not result["info"]["infeasible"]):
        result = _cone_stage(solver, result, max_iter=max_iter, callback=callback)
    broke = result["info"]["breakdown"]
    x_end = result["x"]
    if constraint != "penalty" and not (np.isfinite(x_end).all() and solver.feasible(x_end)):
        # No feasible point was reached: decide whether there is one at all (only here,
        # where it is otherwise unknown, so runs that succeed pay nothing for it), unless
        # the run's early question (after _FEASIBILITY_AT iterations with none, cheap
        # verdicts only) already found that there is none.
        why = result["info"]["infeasible"] or _no_feasible_point(solver, nonneg=nonneg)
        if why is not None:
            return Solution(x=np.full(grid.shape, np.nan), objective=math.nan,
                            status=INFEASIBLE, n_iter=result["n_iter"],
                            solve_time=time.perf_counter() - t_start, solver=SOLVER_NAME,
                            history=result["history"], info={**result["info"], "message": why})
    if broke is not None and not np.isfinite(result["x"]).all():
        msg = (f"{SOLVER_NAME}: the iterates overflowed (non-finite residuals at iteration "
               f"{broke}) before any feasible point was found; check the scale of A and b")
        warnings.warn(msg, RuntimeWarning, stacklevel=3)
        return Solution(x=np.full(grid.shape, np.nan), objective=math.nan, status=ERROR,
                        n_iter=result["n_iter"], solve_time=time.perf_counter() - t_start,
                        solver=SOLVER_NAME, history=result["history"],
                        info={**result["info"], "message": msg})
    status = OPTIMAL if result["converged"] else MAX_ITER
    if broke is not None:
        warnings.warn(f"{SOLVER_NAME} stopped at iteration {broke}: non-finite residuals "
                      "(overflow); the best feasible point found so far is returned "
                      f"(status='max_iter', certified relative gap {result['gap']:.3g})",
                      ConvergenceWarning, stacklevel=3)
    elif not result["converged"]:
        warn_not_converged(SOLVER_NAME, result["n_iter"],
                           f"certified relative gap {result['gap']:.3g} > tol={tol:g}",
                           stacklevel=4)  # tv -> _tv -> here
    return Solution(x=result["x"], objective=result["objective"], status=status,
                    n_iter=result["n_iter"], solve_time=time.perf_counter() - t_start,
                    solver=SOLVER_NAME, history=result["history"], info=result["info"])


def _rays_without_unknowns(A, b, grid, *, zero, constraint, eps, mu, t_start
                           ) -> Solution | None:
    """The cases decided at once (rays that meet no unknown cell, ‖b‖ ≤ eps), or ``None``.

    Such a ray adds bᵢ to the residual whatever f is.  ``"ball"``: when those
    rows alone exceed eps, nothing is feasible.  When no ray meets an unknown
    cell at all (every cell in ``zero``, or every ray through zero cells only),
    f = 0 is optimal (TV ≥ 0 = TV(0), and the data term does not depend on f),
    feasible iff b = 0 (equality) or ‖b‖ ≤ eps (ball).
    """
    keep = np.ones(grid.n, dtype=bool) if zero is None else ~zero.ravel()
    live = np.asarray(abs(sp.csr_array(A)) @ keep.astype(float)).ravel() > 0
    dead_norm = float(np.linalg.norm(b[~live]))
    rows = np.flatnonzero(~live)
    shown = f"{rows[:5].tolist()}{'...' if rows.size > 5 else ''}"

    def solution(status: str, objective: float, message: str) -> Solution:
        x = np.zeros(grid.shape) if status == OPTIMAL else np.full(grid.shape, np.nan)
        return Solution(x=x, objective=objective, status=status, n_iter=0,
                        solve_time=time.perf_counter() - t_start, solver=SOLVER_NAME,
                        info={"message": message, "rays_without_unknowns": rows})

    if constraint == "ball" and dead_norm > eps * (1 + 1e-9):
        return solution(INFEASIBLE, math.nan,
                        f"the {rows.size} rays that meet no unknown cell (rows {shown}) "
                        f"alone leave a residual {dead_norm:.6g} > eps = {eps:.6g}: no f is "
                        "feasible (rays outside the grid, or through fixed cells only)")
    if constraint == "ball" and float(np.linalg.norm(b)) <= eps:
        # f = 0 meets the data (‖0·A − b‖ ≤ eps) and TV(0) = 0 is the least TV: optimal.
        return solution(OPTIMAL, 0.0, "‖b‖ <= eps: f = 0 is feasible and has TV 0")
    if live.any():
        return None
    if constraint == "penalty":
        return solution(OPTIMAL, 0.5 * mu * dead_norm**2,
                        "no ray meets an unknown cell: f = 0 is optimal")
    if constraint == "equality" and dead_norm > 0:
        return solution(INFEASIBLE, math.nan,
                        f"no ray meets an unknown cell, and b != 0 (norm {dead_norm:.6g}): "
                        "A f = b has no solution (rays outside the grid, or through fixed "
                        "cells only)")
    return solution(OPTIMAL, 0.0, "no ray meets an unknown cell: f = 0 is optimal")


def _no_feasible_point(solver: _ADMM, *, nonneg: bool, early: bool = False) -> str | None:
    """Why no f satisfies the data constraint (and f ≥ 0), or ``None`` if some f does.

    On the solver's (scaled) arrays.  Equality with ``nonneg``: an LP
    feasibility problem (HiGHS through ``scipy.optimize.linprog``) on the rows
    the projector kept (the others were accepted as consistent combinations of
    them, and HiGHS's absolute tolerance would refuse their accepted mismatch
    at a large scale of b).  Ball: the least residual min ‖Af − b‖ against
    eps (dense least squares; over f ≥ 0 with ``nonneg``, Lawson-Hanson NNLS up
    to 1e7 entries of A; above, ``scipy.optimize.lsq_linear`` with LSMR),
    trusted only when the fit converged.  (Equality without ``nonneg`` is decided by the
    projector's consistency check.)  ``early`` (asked during a run that may still
    find a point): only the cheap verdicts, HiGHS's presolve (the full LP took
    0.8 s at 64² and over 3 minutes at 128² on feasible data; the full LP up to
    ``_EARLY_LP_ENTRIES`` entries of A) and dense fits of
    at most 4e6 entries (Lawson-Hanson NNLS: 2 s at 64²); otherwise no verdict,
    and the run goes on.  At the end of a run the LP is solved in full up to
    1e7 entries of A (presolve only above), the dense fits up to 4e7.
    """
    from scipy.optimize import linprog

    if solver.constraint == "equality":
        if not nonneg:
            return None
        A_k, b_k = solver.proj.A, solver.proj.b
        # The full LP only where it is affordable (64²: 0.8 s; 128²: no answer in 3 min),
        # and early only on small problems (_EARLY_LP_ENTRIES).
        entries = A_k.shape[0] * A_k.shape[1]
        presolve_only = (early and entries > _EARLY_LP_ENTRIES) or entries > 1e7
        res = linprog(np.zeros(A_k.shape[1]), A_eq=A_k, b_eq=b_k, bounds=(0, None),
                      method="highs", options={"maxiter": 0} if presolve_only else {})
        if res.status == 2:
            return ("no f >= 0 satisfies A f = b (HiGHS: the LP feasibility problem is "
                    "infeasible): the data need negative values; drop nonneg or use "
                    "constraint='ball'")
        return None
    A_u, b_u = solver.A_u, solver.b
    bounds = (0.0, np.inf) if nonneg else (-np.inf, np.inf)
    entries = A_u.shape[0] * A_u.shape[1]
    dense_max = 4e6 if early else 4e7  # dense: 320 MB at most
    if early and entries > dense_max:
        return None
    if nonneg and entries <= min(dense_max, 1e7):
        x_fit = _dense_nnls(A_u, b_u)
        if x_fit is None:
            return None  # no verdict
    else:
        dense = entries <= dense_max and not nonneg  # bounded: LSMR, the dense fit stalls
        fit = lsq_linear(A_u.toarray() if dense else A_u, b_u, bounds=bounds, tol=1e-12,
                         lsq_solver="exact" if dense else "lsmr", max_iter=10000,
                         lsmr_maxiter=None if dense else 10 * A_u.shape[1])
        if fit.status <= 0:
            return None  # not converged: no verdict
        x_fit = fit.x
    r = float(np.linalg.norm(A_u @ x_fit - b_u))
    if r > solver.eps * (1 + 1e-6) + 1e-12 * max(float(np.linalg.norm(b_u)), 1e-300):
        return (f"the least residual min ‖A f − b‖{' over f >= 0' if nonneg else ''} is "
                f"{r * solver.a_scale:.6g} > eps = {solver.eps * solver.a_scale:.6g}: no f is "
                "feasible; raise eps or use constraint='penalty'")
    return None


def _cone_stage(solver, result: dict, *, max_iter: int, callback) -> dict:
    """``result`` (uncertified) followed by the interior point method of ``_tv_cone``,
    and by the first stage's ADMM from the best point for the rest of ``max_iter`` when
    that does not certify."""
    rescued = tv_cone.solve_cone(solver, result)
    if rescued is not None and rescued["converged"]:
        return _merge(result, rescued)
    left = max_iter - result["n_iter"]
    if left <= 0:
        return result
    x_held = result["x"]
    # (With no feasible point held yet, e.g. a ball ADMM has not reached in these
    # iterations, the run goes on from its last point all the same.)
    more = solver.run(x0=x_held if np.isfinite(x_held).all() else None, max_iter=left,
                      callback=_offset_callback(callback, result["n_iter"]))
    merged = _merge(result, more)
    if not merged["converged"] and result["gap"] < merged["gap"]:
        # The earlier stages' point and bound were the better pair: keep them, with the
        # iterations and history of the whole run.
        return {**result, "n_iter": merged["n_iter"], "history": merged["history"]}
    return merged


def _offset_callback(callback, n1: int):
    """``callback`` with its iteration counted after ``n1`` earlier ones (or None)."""
    return None if callback is None else (lambda k, x: callback(k + n1, x))


def _merge(first: dict, second: dict) -> dict:
    """``second`` continued after ``first``: iterations and histories added up."""
    h2 = second["history"].copy()
    h2["iteration"] += first["n_iter"]
    second["history"] = pd.concat([first["history"], h2], ignore_index=True)
    second["n_iter"] += first["n_iter"]
    return second


def _two_stages(solver, *, x0, max_iter, callback) -> dict:
    """The ADMM of :meth:`_ADMM.run`, then, if it has not certified after
    ``_SPLIT_AFTER`` iterations, the two-block ADMM of ``_tv_metric_split``
    (anisotropic or isotropic penalty, every cell unknown, no bound).

    The first stage certifies coordinated rays within 10-20 iterations (its
    setup is a sparse Gram matrix); the second, whose setup forms
    ``A L⁺ Aᵀ``, is the faster one on random rays (see that module).
    """
    lp = _LP_VERTEX and tv_lp.available(solver)
    if not ((lp or metric_split.available(solver)) and max_iter > _SPLIT_AFTER):
        return solver.run(x0=x0, max_iter=max_iter, callback=callback)
    first = solver.run(x0=x0, max_iter=_SPLIT_AFTER, callback=callback)
    if first["converged"] or first["info"]["breakdown"] is not None:
        return first
    if lp:
        vertex = tv_lp.solve_vertex(solver, first)
        if vertex is not None and vertex["converged"]:
            return _merge(first, vertex)
        if not metric_split.available(solver):
            return _merge(first, solver.run(x0=first["x"], max_iter=max_iter - first["n_iter"],
                                            callback=_offset_callback(callback, first["n_iter"])))
    n1 = first["n_iter"]
    shifted = _offset_callback(callback, n1)
    second = None
    if solver.feasible(first["x"]):
        # (A ball with no feasible point yet stays with the first stage, which asks
        # whether one exists at all.)
        try:
            second = metric_split.run_metric_split(solver, first, max_iter=max_iter - n1,
                                                   callback=shifted)
        except np.linalg.LinAlgError:
            pass  # A L⁺ Aᵀ singular (some Aᵀλ constant)
    if second is None:
        # The first stage goes on from its point.
        second = solver.run(x0=first["x"], max_iter=max_iter - n1, callback=shifted)
    return _merge(first, second)


def _nonneg_stages(solver, relaxed, *, max_iter, callback) -> dict:
    """f >= 0 binding: ADMM with the split p = f >= 0, from the relaxation's solution.

    (Measured and dropped: an active-set stage fixing ADMM's bound cells to 0
    solved the restricted problem fast, but its multipliers on those cells are
    not pinned by it and failed to certify the original problem.)
    """
    left = max(max_iter - relaxed["n_iter"], 0)
    start = np.maximum(relaxed["x"], 0.0)
    rest = None
    if _LP_VERTEX and tv_lp.available(solver) and left > 0:
        vertex = tv_lp.solve_vertex(solver, relaxed)
        if vertex is not None and vertex["converged"]:
            return _merge(relaxed, vertex)
    if (_NONNEG_SPLIT and metric_split.available_nonneg(solver) and left > 0
            and np.isfinite(start).all()):
        n1 = relaxed["n_iter"]
        shifted = _offset_callback(callback, n1)
        try:
            rest = metric_split.run_nonneg_split(
                solver, dict(relaxed, x=start), max_iter=left, callback=shifted,
                ask_infeasible=lambda: _no_feasible_point(solver, nonneg=True, early=True),
                ask_after=_FEASIBILITY_AT)
        except np.linalg.LinAlgError:
            rest = None
    if rest is None:
        rest = solver.run(x0=start, max_iter=left, callback=callback)
    return _merge(relaxed, rest)


def _dense_nnls(A: sp.csr_array, b: np.ndarray) -> np.ndarray | None:
    """argmin ‖A x − b‖ over x ≥ 0 by Lawson-Hanson's active set (``scipy.optimize.nnls``
    on the dense A), or None if it does not converge.

    It ends at the exact minimiser; the bounded trust-region fit of ``lsq_linear``
    stalled short of it (status -1 on an 8 × 8 problem; at 64², 81 s and a residual 90
    times the minimum, against 2 s for nnls).
    """
    try:
        return nnls(A.toarray(), b, maxiter=50 * A.shape[1])[0]
    except RuntimeError:
        return None


def _nonneg_fit(A: sp.csr_array, b: np.ndarray, x_start: np.ndarray, *, target: float,
                max_iter: int = _ANCHOR_ITERS) -> np.ndarray:
    """A point x ≥ 0 with ``‖A x − b‖ ≤ target`` if projected gradients find one.

    FISTA (Beck & Teboulle 2009) on ½‖A x − b‖² over x ≥ 0 from ``x_start`` (≥ 0),
    stopped once the residual is at most ``target`` (checked every 10 steps) or after
    ``max_iter`` steps; the point with the least residual seen is returned.  The step
    is 1/L with L from 20 power iterations on AᵀA from the all-ones vector, 1.1×:
    for the non-negative A of rays they approach the largest eigenvalue from below
    (the caller checks the residual, so a short step costs iterations, not validity).
    """
    AT = sp.csr_array(A.T)
    q = np.ones(A.shape[1])
    lam = 0.0
    for _ in range(20):
        q = AT @ (A @ q)
        lam = float(np.linalg.norm(q))
        if lam == 0.0:
            return x_start
        q /= lam
    step = 1.0 / (1.1 * lam)
    x = x_start.copy()
    best, best_r = x, float(np.linalg.norm(A @ x - b))
    yk, t = x.copy(), 1.0
    for k in range(1, max_iter + 1):
        x_new = np.maximum(yk - step * (AT @ (A @ yk - b)), 0.0)
        t_new = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * t * t))
        yk = x_new + ((t - 1.0) / t_new) * (x_new - x)
        x, t = x_new, t_new
        if k % 10 == 0:
            r = float(np.linalg.norm(A @ x - b))
            if r < best_r:
                best, best_r = x, r
            if r <= target:
                break
    return best


def _project_affine(A: sp.csr_array, b: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The point of ``{A x = b}`` nearest ``v`` (A with fewer rows than columns).

    ``x = v − Aᵀh`` with ``AAᵀh = A v − b``: AAᵀ from the sparse product, factored by
    Cholesky with diagonal pivoting (LAPACK dpstrf), which stops at its numerical rank
    (rays that coincide on these cells make AAᵀ singular: 73 of 85 supports on a 64²
    problem).  Any solution h gives the same Aᵀh (null(AAᵀ) = null(Aᵀ)), so the leading
    block of the factor is enough; up to three steps of iterative refinement take out
    the rounding that small pivots amplify.  For an inconsistent system the result
    misses b, which the caller checks.  Measured on 64² random rays (614 rays, about
    3,000 cells, f ≥ 0 equality): a support point took 0.86 s with AAᵀ made dense and
    an SVD least squares, 0.12 s with this, and whole solves 18-37 s against 3.7-14 s.
    """
    G = np.asfortranarray((A @ A.T).toarray())
    r = A @ v - b
    c, piv, rank, info = sla.lapack.dpstrf(G, lower=1)
    if info < 0:
        msg = f"dpstrf: argument {-info} is invalid"
        raise ValueError(msg)
    p = piv[:rank] - 1
    L = c[:rank, :rank]

    def solve(rhs: np.ndarray) -> np.ndarray:
        h = np.zeros_like(rhs)
        if rank:
            t = sla.solve_triangular(L, rhs[p], lower=True, check_finite=False)
            h[p] = sla.solve_triangular(L, t, lower=True, trans="T", check_finite=False)
        return h

    x = v - A.T @ solve(r)
    # Iterative refinement: the small pivots of nearly dependent rays amplify rounding.
    res = A @ x - b
    norm = float(np.linalg.norm(res))
    for _ in range(3):
        x_new = x - A.T @ solve(res)
        res_new = A @ x_new - b
        norm_new = float(np.linalg.norm(res_new))
        if not norm_new < 0.5 * norm:
            break
        x, res, norm = x_new, res_new, norm_new
    return x


class _ADMM:
    """State and iterations of the solver of :func:`tv` (private)."""

    def __init__(self, A, b, shape, *, norm, constraint, eps, mu, boundary, zero, nonneg, tol):
        self.shape = shape
        self.n = shape[0] * shape[1]
        self.isotropic = norm == "isotropic"
        self.constraint = constraint
        self.periodic = boundary == "periodic"
        self.nonneg = nonneg
        self.tol = tol
        zero_flat = np.zeros(self.n, dtype=bool) if zero is None else zero.ravel()
        self.zero_flat = zero_flat
        self.keep = np.flatnonzero(~zero_flat)
        # Scale the rays so that the mean squared row norm is 1: the data step then
        # weighs like the other splits and eps / mu follow (eps/a, mu a²).
        A_u = sp.csr_array(A[:, self.keep]) if self.keep.size < self.n else A
        row2 = float(A_u.multiply(A_u).sum()) / max(A_u.shape[0], 1)
        self.a_scale = math.sqrt(row2) if row2 > 0 else 1.0
        self.A_orig, self.b_orig = A, b
        self.A_u = sp.csr_array(A_u / self.a_scale)
        self.b = b / self.a_scale
        self.eps = None if eps is None else eps / self.a_scale
        self.mu = None if mu is None else mu * self.a_scale**2

    # ------------------------------------------------------------------ setup
    def setup(self) -> None:
        if self.constraint == "equality":
            self.proj = AffineProjector(self.A_u, self.b)
            self.fit = self.proj
            self.A_eff, self.b_eff = self.proj.A, self.proj.b
        else:
            # Decided once: the first m × m array lowers the memory the second would see.
            direct = self.A_u.shape[0] <= direct_max_rows(gram_matrices(self.constraint))
            self.proj = GraphProjector(self.A_u, direct=direct)
            self.fit = RidgeFit(self.A_u, direct=direct)
            self.A_eff, self.b_eff = self.A_u, self.b
            self._x_ls: np.ndarray | None = None
        self._x_ls = None
        self._pn_b = None
        self._ray_bound: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._ell: np.ndarray | None = None  # row sums A 1 of the kept rays
        self._shift_terms: np.ndarray | None = None  # see _shifted
        self._shift_s: np.ndarray | None = None
        # Equality: the rows dropped as dependent keep the mismatch the projector accepted
        # as consistent (up to 1e-7 of max|b|), so feasibility allows it (otherwise data
        # inconsistent at 1e-9-1e-7 ran to max_iter with no point ever feasible).
        self._eq_slack = self.proj.accepted_residual if self.constraint == "equality" else 0.0
        self._n_candidates = 0  # stalled nonneg candidates seen, for the support back-off
        # The point's multiplier (multiplier_from_point) is tried at every check while it
        # beats the field's, else every _POINT_EVERY checks.
        self._point_won = False
        self._since_point = _POINT_EVERY - 1
        self._next_support = 0
        # The equality projector holds Aᵀ of its kept rows already.
        self.AT_eff = self.proj.AT if self.constraint == "equality" else sp.csr_array(self.A_eff.T)
        self.lap = LaplacianSolver(self.shape, self.periodic)
        self._repairer: Repairer | None = None
        self._gap_floor = 0.0  # set by run() from its starting point
        self._infeasible: str | None = None  # set by run()

    def repairer(self) -> Repairer:
        if self._repairer is None:
            self._repairer = Repairer(self.shape, self.periodic, self.keep, None)
        return self._repairer

    # ------------------------------------------------------------ objectives
    def data_term(self, x_u: np.ndarray) -> float:
        if self.constraint == "penalty":
            r = self.A_u @ x_u - self.b
            return 0.5 * self.mu * float(r @ r)
        return 0.0

    def objective(self, x: np.ndarray) -> float:
        return tv_value(grad(x, self.periodic), self.isotropic) + self.data_term(
            x.ravel()[self.keep])

    def data_residual(self, x_u: np.ndarray) -> float:
        """‖A x − b‖ in scaled units."""
        return float(np.linalg.norm(self.A_u @ x_u - self.b))

    def feasible(self, x: np.ndarray) -> bool:
        x_u = x.ravel()[self.keep]
        if self.nonneg and x_u.min(initial=0.0) < 0:
            return False
        scale = max(float(np.linalg.norm(self.b)), 1e-300)
        if self.constraint == "equality":
            return self.data_residual(x_u) <= 1e-9 * scale + (1 + 1e-6) * self._eq_slack
        if self.constraint == "ball":
            return self.data_residual(x_u) <= self.eps * (1 + 1e-9) + 1e-12 * scale
        return True

    def embed(self, x_u: np.ndarray) -> np.ndarray:
        x = np.zeros(self.n)
        x[self.keep] = x_u
        return x.reshape(self.shape)

    def primal_candidate(self, v: np.ndarray) -> np.ndarray:
        """A feasible point near the ADMM iterate ``v`` (pinned zero cells)."""
        x_u = v.ravel()[self.keep].copy()
        if self.constraint == "equality":
            v_u = x_u
            x_u = self.proj.project(x_u, exact=True)
            if self.nonneg:
                # Alternating projections onto {A x = b} and {x >= 0}, ending on the
                # bound; their residual is checked by feasible().
                tol_r = (1e-10 * max(float(np.linalg.norm(self.b)), 1e-300)
                         + (1 + 1e-7) * self._eq_slack)  # the accepted mismatch (setup)
                for _ in range(20):
                    x_u = np.maximum(x_u, 0.0)
                    if self.data_residual(x_u) <= tol_r:
                        break
                    x_u = self.proj.project(x_u, exact=True)
                x_u = np.maximum(x_u, 0.0)
                if self.data_residual(x_u) > tol_r:
                    # Geometric back-off (every 1.25× more calls), so that the dense
                    # solves cost a bounded fraction of the run.
                    self._n_candidates += 1
                    if self._n_candidates >= self._next_support:
                        self._next_support = max(self._n_candidates + 1,
                                                 int(1.25 * self._n_candidates))
                        x_u = self._support_point(v_u, x_u, tol_r)
            return self.embed(x_u)
        if self.nonneg:
            x_u = np.maximum(x_u, 0.0)
        if self.constraint == "penalty":
            x_u = self._shifted(x_u)
        if self.constraint == "ball":
            r = self.data_residual(x_u)
            if r > self.eps:
                # Pull toward the least-squares point x_ls (residual r_ls <= eps when
                # the ball is feasible): the residual is convex along the segment.
                if self._x_ls is None:
                    self._x_ls = self._ball_anchor()
                r_ls = self.data_residual(self._x_ls)
                if r_ls < self.eps:
                    lam = (r - self.eps) / (r - r_ls)
                    lam = min(1.0, lam * (1 + 1e-9) + 1e-15)
                    x_u = (1 - lam) * x_u + lam * self._x_ls
        return self.embed(x_u)

    def _shifted(self, x_u: np.ndarray) -> np.ndarray:
        """Penalty: ``x_u + c`` with the constant c that minimises the objective.

        A constant added to the unknown cells changes TV only on the differences
        between unknown and zero cells, and the data term is a quadratic in c with
        minimiser ``c_d = ℓᵀ(b − A x)/ℓᵀℓ`` (ℓ = A 1): without zero cells the best c is
        ``c_d`` (and ``≥ −min x`` with f ≥ 0), exactly.  With zero cells the objective
        is convex in c: every TV term that changes is minimised at a c between the
        zeros ``−g/s`` of its changing differences ``g + c s`` (s = ±1, between an
        unknown and a zero cell), so the minimiser lies between those zeros and ``c_d``,
        where a golden-section search finds it.

        Why: ADMM moves the constant mode through the data split only, and with μ‖a‖²
        small (or ρ grown large) it barely moves.  Measured on 4 × 4 to 6 × 6 problems
        whose optimum is nearly constant: the iterate stayed 0.6 to 6,880 times above the
        optimum after 2,000-5,000 iterations; the shifted candidates certify in 90-530
        (``tests/test_tv_certificate.py``).
        """
        if self._ell is None:
            self._ell = self.A_eff @ np.ones(self.A_eff.shape[1])
        ell = self._ell
        ll = float(ell @ ell)
        r = self.b_eff - self.A_eff @ x_u
        lr = float(ell @ r)
        c_data = lr / ll if ll > 0 else 0.0
        c_low = -float(x_u.min()) if self.nonneg and x_u.size else -math.inf
        if self._shift_terms is None:
            u = self.embed(np.ones(self.keep.size))
            s_u = grad(u, self.periodic)
            self._shift_terms = np.flatnonzero((s_u != 0).any(axis=0).ravel())
            self._shift_s = s_u.reshape(2, -1)[:, self._shift_terms]
        cells = self._shift_terms
        if cells.size == 0:
            c = max(c_data, c_low)
            return x_u + c if c != 0 and math.isfinite(c) else x_u
        x = self.embed(x_u)
        g = grad(x, self.periodic).reshape(2, -1)[:, cells]
        s_c = self._shift_s
        half_mu = 0.5 * self.mu

        def value(c: float) -> float:  # objective(x + c) − objective(x)
            t = g + c * s_c
            tv_c = (np.hypot(t[0], t[1]).sum() if self.isotropic else np.abs(t).sum())
            return float(tv_c) + half_mu * (c * c * ll - 2.0 * c * lr)

        # Each changing difference is g + c·s with s = ±1: zero at c = −g/s.
        roots = -g[s_c != 0] / s_c[s_c != 0]
        lo = min(c_data, float(roots.min()))
        hi = max(c_data, float(roots.max()))
        lo = max(lo, c_low)
        hi = max(hi, lo)
        phi = (math.sqrt(5.0) - 1.0) / 2.0
        a, b = lo, hi
        c1, c2 = b - phi * (b - a), a + phi * (b - a)
        v1, v2 = value(c1), value(c2)
        for _ in range(_SHIFT_STEPS):
            if b - a <= 1e-15 * max(abs(a), abs(b), 1e-300):
                break
            if v1 <= v2:
                b, c2, v2 = c2, c1, v1
                c1 = b - phi * (b - a)
                v1 = value(c1)
            else:
                a, c1, v1 = c1, c2, v2
                c2 = a + phi * (b - a)
                v2 = value(c2)
        c, v = (c1, v1) if v1 <= v2 else (c2, v2)
        base = value(0.0) if c_low <= 0.0 else math.inf
        return x_u + c if v < base else x_u

    def _ball_anchor(self) -> np.ndarray:
        """A point inside the ball (x ≥ 0 with ``nonneg``) towards which ball candidates
        are pulled: the least-norm fit; with ``nonneg`` the fit clipped at 0 if that stays
        in the ball, else a non-negative point with residual at most eps/4 from projected
        gradients (:func:`_nonneg_fit`), else the non-negative least-squares point,
        inside the ball whenever any point is (the clipped fit alone left a feasible
        5 × 5 ball problem without a feasible point after 20,000 iterations).

        The exact non-negative least squares only as the last resort (Lawson-Hanson's
        ``scipy.optimize.nnls`` on the dense A up to ``_DENSE_NNLS_ENTRIES``, else
        ``scipy.optimize.lsq_linear``): at 64² with 15 % of rays they took 4-10 s and
        23-39 s, the projected gradients 14-63 ms.  (eps/4 rather than eps/2: on three
        64² problems stopped at max_iter the candidates pulled towards it end 0.3-2 %
        lower, as low as with the exact point.)
        """
        x_ls = self.fit.least_norm(self.b)
        if not self.nonneg:
            return x_ls
        clipped = np.maximum(x_ls, 0.0)
        if self.data_residual(clipped) < self.eps:
            return clipped
        x_pg = _nonneg_fit(self.A_u, self.b, clipped, target=0.25 * self.eps)
        if self.data_residual(x_pg) < self.eps:
            return x_pg
        x_nn = None
        if self.A_u.shape[0] * self.A_u.shape[1] <= _DENSE_NNLS_ENTRIES:
            x_nn = _dense_nnls(self.A_u, self.b)
        if x_nn is None:
            fit = lsq_linear(self.A_u, self.b, bounds=(0.0, np.inf), tol=1e-12,
                             lsmr_tol="auto", max_iter=2000)
            x_nn = fit.x
        return min((clipped, x_pg, np.maximum(x_nn, 0.0)), key=self.data_residual)

    def _support_point(self, v_u: np.ndarray, x_u: np.ndarray, tol_r: float) -> np.ndarray:
        """A point of {A x = b, x ≥ 0} on the support of ``x_u``, or ``x_u`` if none is found.

        Alternating projections converge slowly once many cells sit on the bound
        (measured: no feasible point in 20,000 iterations on a 16 × 16 isotropic
        problem).  Here the cells outside the support are pinned to 0 and ``v`` is
        projected exactly onto ``{A_F x_F = b}`` (least squares when the support
        has fewer cells than rays); cells that come out negative leave the support.
        """
        # The projector's kept rays: the dropped ones are combinations of them, so a point
        # that meets these meets all up to the accepted mismatch (which tol_r allows).
        A, b = self.A_eff, self.b_eff
        support = np.flatnonzero(x_u > 0)
        for _ in range(_SUPPORT_ROUNDS):
            if support.size == 0 or A.shape[0] * support.size > _SUPPORT_MAX_ENTRIES:
                break
            A_S = sp.csr_array(A[:, support])
            if support.size <= A.shape[0]:
                x_F = np.linalg.lstsq(A_S.toarray(), b, rcond=None)[0]
            else:
                x_F = _project_affine(A_S, b, v_u[support])
            cand = np.zeros_like(x_u)
            cand[support] = np.maximum(x_F, 0.0)
            # Cells at rounding level below 0 (seen: -3e-19 with values of order 1) are
            # clipped, not taken out: the residual check below sees what that changes.
            tiny = 1e-12 * float(np.abs(x_F).max(initial=0.0))
            if x_F.min(initial=0.0) >= -tiny:
                if self.data_residual(cand) <= tol_r:
                    return cand
                break
            support = support[x_F > tiny]
        return x_u

    # --------------------------------------------------------- certificates
    def multipliers_from_field(self, z: np.ndarray, lam_v: np.ndarray) -> list[np.ndarray]:
        """Candidate data multipliers y (scaled units) matched to the dual field.

        ``Aᵀy`` fitted to ``Gᵀz``; with ``nonneg`` also to ADMM's data
        multiplier ``-λ_v`` (there ``Gᵀz − Aᵀy`` is the bound's multiplier).
        """
        out = [self.fit.multiplier(grad_adjoint(z, self.periodic).ravel()[self.keep])]
        if self.nonneg:
            out.append(self.fit.multiplier(-lam_v.ravel()[self.keep]))
        return out

    def multiplier_from_point(self, x_u: np.ndarray, z: np.ndarray) -> np.ndarray | None:
        """The data multiplier that the optimality conditions give at the point ``x_u``.

        Penalty: ``y = μ (b − A x)``, the optimum's multiplier when x is optimal.  Ball:
        ``y = λ (b − A x)`` with λ ≥ 0 fitted by least squares to ``Aᵀy ≈ Gᵀz`` (the
        multiplier of an active ball is along its residual).  None for the equality
        constraint and where no such λ > 0 exists.  On a point near the optimum it is
        near the optimal multiplier even when the field's fit is not (measured on 5 × 5 to
        16 × 16 penalty problems with zero cells whose objectives were right to 1e-9: the
        field's bounds left gaps of 1.6e-5 to 1e9 after 5,000 iterations; these certify
        at 160-550).
        """
        r = self.b_eff - self.A_eff @ x_u
        if self.constraint == "penalty":
            return self.mu * r
        if self.constraint != "ball":
            return None
        atr = self.AT_eff @ r
        den = float(atr @ atr)
        if not den > 0:
            return None
        lam = float(atr @ grad_adjoint(z, self.periodic).ravel()[self.keep]) / den
        return lam * r if lam > 0 else None

    def lower_bound(self, z: np.ndarray, y: np.ndarray, x_u: np.ndarray,
                    repairer: Repairer | None = None, n_project: int = 0,
                    objective: float | None = None) -> tuple[float, np.ndarray]:
        """A certified lower bound on the optimum from an approximate dual pair.

        ``x_u`` is a feasible point and ``objective`` its objective (computed
        when not given); it bounds what the dual residual can cost
        (:meth:`_residual_charge`), and the projections of :func:`certify` stop
        once the bound is within half the tolerance of it.
        """
        rep = repairer or self.repairer()
        if rep.fft is not None:
            y = self._sum_free(y)
        stop_gamma = 1.0
        if objective is not None and self.constraint != "penalty":
            # Equality and ball: the dual value of (z, y)/γ is D(y)/γ, so any γ up to
            # D(y)/(objective·(1 − tol/2)) certifies (the rest of tol covers rounding).
            dual_y = dual_value(y, self.b_eff, self.constraint, self.eps or 0.0, 1.0)
            goal = objective - 0.5 * self.tol * abs(objective)
            if dual_y > 0 and goal > 0:
                stop_gamma = dual_y / goal
        cert = certify(z, y, A_u=self.A_eff, AT_u=self.AT_eff, repairer=rep,
                       isotropic=self.isotropic, nonneg=self.nonneg, active=None,
                       n_project=n_project, stop_gamma=stop_gamma)
        y_c = cert.y / cert.gamma
        z_c = cert.z / cert.gamma
        primal = self.objective(self.embed(x_u)) if objective is None else objective
        gtz = grad_adjoint(z_c, self.periodic).ravel()[self.keep]
        candidates = [(z_c, y_c, gtz)]
        if self.constraint != "equality":
            yy = self._complete_null(y_c)
            if yy is not y_c:
                # The completion lies in null(Aᵀ) only as far as the ridge fit resolves
                # it: with nearly dependent rays Aᵀ of it is not 0 (measured: 0.057 on an
                # 8 × 8 penalty problem; 1e-7 per cell at 64², where the charge below would
                # cost 8e-5 of the objective), so the field is corrected for what it changes
                # (leaving the certified residual, with nonneg the bound's multiplier λ ≥ 0,
                # as it was) and the pair scaled back into the box.  (With every cell
                # unknown its Σ Aᵀy, 1.6e-6 on a 32² ball, is shifted out first: no field
                # can carry it.)
                if rep.fft is not None:
                    yy = self._sum_free(yy)
                delta, _ = rep.correction(self.AT_eff @ (yy - y_c))
                z2 = z_c + delta
                mag = np.hypot(z2[0], z2[1]) if self.isotropic else np.abs(z2)
                g2 = max(1.0, float(mag.max(initial=0.0)))
                z2, yy = z2 / g2, yy / g2
                candidates.insert(0, (z2, yy, grad_adjoint(z2, self.periodic).ravel()[self.keep]))
        best_val, best_y, best_z = -math.inf, y_c, z_c
        for zz, cand, gz in candidates:
            val = dual_value(cand, self.b_eff, self.constraint, self.eps or 0.0,
                             self.mu or 1.0)
            val -= self._residual_charge(gz - self.AT_eff @ cand, gz, primal)
            if val > best_val:
                best_val, best_y, best_z = val, cand, zz
        self._last_z = best_z
        return best_val, best_y

    def _sum_free(self, y: np.ndarray) -> np.ndarray:
        """y shifted along the row sums ℓ = A 1 so that Σ Aᵀy = ℓᵀy = 0 (with ``nonneg``
        only a positive sum is removed): with every cell unknown Σ Gᵀz = 0, so a dual
        pair needs it."""
        if self._ell is None:
            self._ell = self.A_eff @ np.ones(self.A_eff.shape[1])
        ell = self._ell
        shift = float(ell @ y)
        if self.nonneg:
            shift = max(shift, 0.0)
        return y - shift * ell / max(float(ell @ ell), 1e-300)

    def _residual_charge(self, res: np.ndarray, gtz: np.ndarray, primal: float) -> float:
        """What the residual ``res = Gᵀz − Aᵀy`` of a dual pair can cost its bound.

        Weak duality with a residual: ``P(f*) ≥ D(y) + resᵀf*`` for every
        optimum f*, so the bound is ``D(y) − max |resᵀf*|`` over the optima —
        which the current point does not bound (``‖res‖∞ ‖x‖₁``, used before,
        let an infeasible face dual "certify" a point 0.3 % above the optimum).
        The optima's values are bounded instead, for any feasible x with
        objective ``primal``:

        * along a path of the grid ``|f*_k − f*_j| ≤ c·TV(f*) ≤ c·P(x)`` (c = 1
          for the ℓ1 norm; √2 for the ℓ2 norm, since a path may use both
          differences of a cell), so with a zero cell ``|f*_k| ≤ c·P(x)``;
        * through any ray i with row sum ℓ_i ≠ 0, ``a_iᵀf* = f*_j ℓ_i +
          a_iᵀ(f* − f*_j 1)`` and ``|a_iᵀf*| ≤ |b_i| + s`` (s = 0, eps, or
          √(2 P(x)/μ) for the penalty) give ``|f*_j| ≤ (|b_i| + s + ‖a_i‖₁
          c·P(x)) / |ℓ_i|`` for every j;

        and the charge is that bound times ‖res‖₁ (with ``nonneg`` only the
        negative part of res counts: the rest is the bound's multiplier).  With
        every cell unknown and res summing to 0 up to rounding (y is shifted so
        that Σ Aᵀy = 0 = Σ Gᵀz), ``resᵀf* = resᵀ(f* − f*_j 1)`` gives the
        smaller ``c·P(x)·‖res‖₁`` as well.
        """
        bad = np.maximum(-res, 0.0) if self.nonneg else np.abs(res)
        l1 = float(bad.sum())
        if l1 == 0.0:
            return 0.0
        spread = (math.sqrt(2.0) if self.isotropic else 1.0) * max(primal, 0.0)
        value = self._value_bound(spread, primal)
        if self.keep.size < self.n:
            value = min(value, spread)
        charge = value * l1
        if self.keep.size == self.n and not self.nonneg:
            total = abs(float(res.sum()))
            scale = float(np.abs(gtz).sum()) + float(np.abs(gtz - res).sum())
            if total <= 1e-12 * scale:
                charge = min(charge, spread * (l1 + total))
        return charge

    def _value_bound(self, spread: float, primal: float) -> float:
        """A bound on every |f*_j| through the rays (see :meth:`_residual_charge`)."""
        if self._ray_bound is None:
            A = sp.csr_array(self.A_eff)
            ell = A @ np.ones(A.shape[1])
            a1 = abs(A) @ np.ones(A.shape[1])
            use = ell != 0
            self._ray_bound = (np.abs(self.b_eff[use]), np.abs(ell[use]), a1[use])
        b_i, ell_i, a1_i = self._ray_bound
        if b_i.size == 0:
            return math.inf
        if self.constraint == "equality":
            slack = 0.0
        elif self.constraint == "ball":
            slack = self.eps
        else:
            slack = math.sqrt(2.0 * max(primal, 0.0) / self.mu)
        return float(np.min((b_i + slack + a1_i * spread) / ell_i))

    def _complete_null(self, y: np.ndarray) -> np.ndarray:
        """Best dual-objective component of y in null(Aᵀ) (free: Aᵀy is unchanged).

        Rows that are empty or dependent leave part of y undetermined by the
        field; the ball / penalty dual objective is maximised over it in closed form.
        """
        if not self.fit.direct:
            return y
        if self._pn_b is None:
            self._pn_b = self.fit.null_part(self.b)
        pnb = self._pn_b
        beta = float(np.linalg.norm(pnb))
        if beta <= 1e-12 * max(float(np.linalg.norm(self.b)), 1e-300):
            return y
        y_r = y - self.fit.null_part(y)
        if self.constraint == "penalty":
            return y_r + self.mu * pnb
        r = float(np.linalg.norm(y_r))
        if self.eps <= beta:
            return y_r
        t = beta * r / math.sqrt(self.eps**2 - beta**2)
        return y_r + (t / beta) * pnb

    # ------------------------------------------------------------------ run
    def run(self, *, x0, max_iter, callback, stop_if_negative=False):
        ny, nx = self.shape
        periodic, iso = self.periodic, self.isotropic
        keep = self.keep
        zero = self.zero_flat.reshape(self.shape)
        eq = self.constraint == "equality"
        has_p = self.nonneg

        # Initial point: the least-norm data fit (the paper's α⁰ of Algorithm 2) or x0.
        if x0 is None:
            if eq:
                v_u = self.proj.project(np.zeros(keep.size), exact=True)
            else:
                v_u, _ = self.proj.project(np.zeros(keep.size), self.b)
            f = self.embed(v_u)
        else:
            f = np.where(zero, 0.0, x0)
        scale_f = max(float(np.abs(f).max(initial=0.0)), 1e-12)
        w = grad(f, periodic)
        v = f.copy()
        p = np.maximum(f, 0.0) if has_p else None
        uw = np.zeros_like(w)
        uv = np.zeros_like(f)
        up = np.zeros_like(f) if has_p else None
        t = self.A_u @ f.ravel()[keep] if not eq else None
        s = t.copy() if not eq else None
        ut = np.zeros_like(t) if not eq else None
        if x0 is not None:
            # A warm start carries no multipliers: estimate them from the subgradient.
            # Differences at rounding level (a solver's optimum) count as zero.
            g0 = np.where(np.abs(w) > 1e-7 * max(float(np.abs(w).max(initial=0.0)), 1e-300),
                          w, 0.0)
            w = g0
            # The multipliers consistent with x0 (FISTA on the free part of ∂TV(x0)).
            z0, _ = dual_field(self, f)
        rho = 1.0 / scale_f  # differences of a map of amplitude scale_f, duals in [-1, 1]
        sigma = rho * _SIGMA_RATIO
        if x0 is not None:
            uw = z0 / rho

        hist = metric_split.new_history()
        best = {"x": self.primal_candidate(v), "obj": math.inf, "lb": -math.inf, "gap": math.inf,
                "polished": False, "y": None}
        best["obj"] = self.objective(best["x"]) if self.feasible(best["x"]) else math.inf
        # The early verdict of _no_feasible_point, asked at most once per run (the
        # relaxation without f >= 0 and the stage with it ask separately): None (not
        # asked), "" (a point exists, or no cheap verdict) or why none exists.
        self._infeasible = None
        # Absolute floor of the relative gap (see the stopping rule of tv).
        self._gap_floor = 1e-9 * best["obj"] if math.isfinite(best["obj"]) else 0.0
        self._constant_map(best)
        converged = best["gap"] <= self.tol
        breakdown = None  # the iteration whose residuals came out non-finite
        it = 0
        if x0 is not None:
            # A warm start at the optimum is certified before any iteration.
            self._check(best, v=v, z=rho * uw, lam_v=sigma * uv, w=w, do_polish=True)
            converged = best["gap"] <= self.tol
        if converged:
            max_iter = 0
        next_polish = 0
        binding = False
        qv_full = np.empty(self.shape)
        dw = np.empty_like(w)
        no_extra = np.zeros(self.shape)
        extra_dual = extra_rhs = no_extra
        rhs = self._rhs(w, uw, v, uv, p, up, rho, sigma)
        c = 2 * sigma if has_p else sigma
        for it in range(1, max_iter + 1):
            # ---- block 1: f (and s for ball / penalty)
            f = self.lap.solve(rhs, rho, c)
            if not eq:
                q = t - ut
                if self.constraint == "penalty":
                    s = (self.mu * self.b + sigma * q) / (self.mu + sigma)
                else:
                    d = q - self.b
                    nd = float(np.linalg.norm(d))
                    s = self.b + d * (self.eps / nd) if nd > self.eps else q
            # ---- block 2 with over-relaxation: w (shrinkage, fused), then the data step
            s_gw, tv_g, s_g = fused_w_step(f, w, uw, v, uv, qv_full, dw, 1.0 / rho, _RELAX,
                                         periodic, iso)
            qv = qv_full.ravel()[keep]
            if eq:
                v_u = self.proj.project(qv)
            else:
                sr = _RELAX * s + (1 - _RELAX) * t
                v_u, t_new = self.proj.project(qv, sr + ut)
                t_old = t
                t = t_new
            v_new = self.embed(v_u)
            r_pri2 = s_gw
            if has_p:
                fr_p = _RELAX * f + (1 - _RELAX) * p
                p_old = p
                p = np.maximum(fr_p + up, 0.0)
                up += fr_p - p
                r_pri2 += float(np.sum((f - p) ** 2))
                extra_dual = sigma * (p - p_old)
                extra_rhs = sigma * (p - up)
            if not eq:
                ut += sr - t
            # ---- uv, residuals (Boyd et al. §3.3) and the next right-hand side, fused
            s_fv, r_dual2 = fused_v_step(f, v, v_new, uv, dw, w, uw, extra_dual, extra_rhs, rhs,
                                         rho, sigma, _RELAX, periodic)
            v = v_new
            r_pri2 += s_fv
            if not eq:
                r_pri2 += float(np.sum((s - t) ** 2))
                r_dual2 += float(np.sum((sigma * (t - t_old)) ** 2))
            r_pri, r_dual = math.sqrt(r_pri2), math.sqrt(r_dual2)
            if not math.isfinite(r_pri + r_dual):
                # Overflow or NaN in the iterates: stop with the best point held (a
                # certified one, or none), never with a non-finite map.
                breakdown = it
                it -= 1  # this iteration's state is lost
                break
            hist["iteration"].append(it)
            hist["objective"].append(tv_g + self.data_term(f.ravel()[keep]))
            hist["primal_residual"].append(r_pri)
            hist["dual_residual"].append(r_dual)
            hist["rho"].append(rho)
            gap_now = math.nan

            if it % _CHECK_EVERY == 0 or it == max_iter:
                if it >= next_polish:
                    # Back off geometrically while the face is not identified, so that
                    # polishing costs a bounded fraction of the run.
                    next_polish = it + max(_CHECK_EVERY, int(0.25 * it))
                    tried = self._check(best, v=v, z=rho * uw, lam_v=sigma * uv, w=w,
                                        do_polish=True)
                    if iso and tried and best["gap"] > self.tol:
                        # An isotropic face's dual (FISTA with a Gram solve per step) costs
                        # about 20-100 iterations: after a failed one, wait twice as long.
                        next_polish = it + max(_CHECK_EVERY, it)
                else:
                    self._check(best, v=v, z=rho * uw, lam_v=sigma * uv, w=w, do_polish=False)
                gap_now = best["gap"]
                if (not math.isfinite(best["obj"]) and it >= _FEASIBILITY_AT
                        and self.constraint != "penalty" and self._infeasible is None):
                    self._infeasible = _no_feasible_point(self, nonneg=self.nonneg,
                                                          early=True) or ""
                if best["gap"] <= self.tol:
                    converged = True
                elif stop_if_negative and best["gap"] <= _SETTLED_GAP:
                    xb = best["x"]
                    binding = xb.min(initial=0.0) < -_BINDING * float(np.abs(xb).max(initial=0.0))
            hist["gap"].append(gap_now)
            if callback is not None:
                callback(it, v.copy())
            if converged or binding or self._infeasible:
                break
            # ---- residual balancing
            if it % _BALANCE_EVERY == 0:
                nw = max(math.sqrt(s_g), float(np.linalg.norm(w)), 1e-300)
                nu = max(float(np.linalg.norm(rho * uw)), 1e-300)
                ratio = (r_pri / nw) / max(r_dual / nu, 1e-300)
                if ratio > 5.0 or ratio < 0.2:
                    factor = min(max(math.sqrt(ratio), 0.1), 10.0)
                    rho *= factor
                    sigma *= factor
                    uw /= factor
                    uv /= factor
                    if has_p:
                        up /= factor
                    if not eq:
                        ut /= factor
                    rhs = self._rhs(w, uw, v, uv, p, up, rho, sigma)
                    c = 2 * sigma if has_p else sigma
        x = best["x"]
        if not math.isfinite(best["obj"]):
            # After a breakdown v is not finite: no candidate can be made from it.
            x = self.primal_candidate(v) if breakdown is None else np.full(self.shape, np.nan)
        objective = self.objective(x)
        x_u = x.ravel()[keep]
        lower, y_out = self.reported_bound(best["lb"], best["y"])
        info = {
            "gap": best["gap"],
            "lower_bound": lower,
            "y": y_out,
            "residual": self.data_residual(x_u) * self.a_scale,
            "polished": best["polished"],
            "dropped_rows": int(getattr(self.proj, "n_dropped", 0)),
            "pivoted_factor": bool(getattr(self.proj, "pivoted", False)),
            "rho": rho,
            "breakdown": breakdown,
            "infeasible": self._infeasible or None,
        }
        history = pd.DataFrame(hist)
        return {"x": x, "objective": objective, "n_iter": it, "converged": converged,
                "gap": best["gap"], "history": history, "info": info, "z": best.get("z"),
                "y_scaled": best["y"], "lower_bound": best["lb"]}

    def _rhs(self, w, uw, v, uv, p, up, rho, sigma) -> np.ndarray:
        """Right-hand side of the f-step ``(ρ DᵀD + c I) f = rhs``."""
        rhs = rho * grad_adjoint(w - uw, self.periodic) + sigma * (v - uv)
        if p is not None:
            rhs += sigma * (p - up)
        return rhs

    def _check(self, best, *, v, z, lam_v, w, do_polish, n_project=0) -> bool:
        """The polished face, then (unless the face certifies) the certificate at the ADMM
        iterate (with up to ``n_project`` projections of :func:`certify`); whether a face's
        dual was computed (a polished point better than the best one held)."""
        x = self.primal_candidate(v)
        x_u = x.ravel()[self.keep]
        obj = self.objective(x) if self.feasible(x) else math.inf
        tried = False
        if do_polish:
            # The face first: when it certifies, the iterate's own bound (a full-grid
            # repair, 2-4 ms at 64², 10-20 at 128²) is not needed.  Faces no better than
            # the iterate are still skipped.
            pol = polish(self, w=w, z=z, v=v, best_objective=min(best["obj"], obj))
            if pol is not None:
                self._update_best(best, pol["x"], pol["objective"], pol["lower_bound"],
                                  pol["y"], polished=True, z=pol["z"])
                tried = True
                if pol["gap"] <= self.tol:
                    return True
        if math.isfinite(obj):
            field_lb = -math.inf
            for y in self.multipliers_from_field(z, lam_v):
                lb, yy = self.lower_bound(z, y, x_u, n_project=n_project, objective=obj)
                field_lb = max(field_lb, lb)
                self._update_best(best, x, obj, lb, yy, polished=False, z=self._last_z)
            self._since_point += 1
            if self._point_won or self._since_point >= _POINT_EVERY:
                y = self.multiplier_from_point(x_u, z)
                if y is not None:
                    self._since_point = 0
                    lb, yy = self.lower_bound(z, y, x_u, n_project=n_project, objective=obj)
                    self._point_won = lb > field_lb
                    self._update_best(best, x, obj, lb, yy, polished=False, z=self._last_z)
        return tried

    def _y_original(self, y: np.ndarray) -> np.ndarray:
        """A multiplier of the scaled rows back in the units of ``b`` (all rows)."""
        y = y / self.a_scale
        if self.constraint == "equality":
            return self.proj.expand(y)
        return y

    def _constant_map(self, best: dict) -> None:
        """Offer ``best`` the constant map that fits the data best, with the bound 0.

        With every cell unknown a constant map has TV 0, so where it is feasible (and, with
        f ≥ 0, not negative) its objective is 0 for the equality and the ball, and the
        penalty's data term alone for the penalty: an optimum that the multiplier 0 (value
        0, a bound since P ≥ 0) certifies exactly.  ADMM approaches such an optimum only to
        rounding, which the relative gap cannot see as converged (measured on
        ``tv_random_problems``: one ray across an 8 × 8 map with f ≥ 0, equality, ball and
        penalty, TV 1e-14-7e-11 after max_iter = 5,000 iterations, 0.9-1.1 s each).
        """
        if self.keep.size != self.n:
            return  # a zero cell: only the constant 0 has TV 0, and it is the start's scale
        ell = self.A_u @ np.ones(self.n)
        size = float(ell @ ell)
        if not size > 0.0:
            return
        c = float(ell @ self.b) / size
        if self.nonneg and c < 0.0:
            c = 0.0
        x = np.full(self.shape, c)
        if not self.feasible(x):
            return
        obj = self.objective(x)
        # Only a certified one is taken: a penalty's constant map with a data term left
        # would replace the first stage's multipliers by 0 in what the next stage starts from.
        if self.relative_gap(obj, 0.0) <= self.tol:
            self._update_best(best, x, obj, 0.0, np.zeros(self.A_eff.shape[0]),
                              polished=False, z=np.zeros((2, *self.shape)))

    def _update_best(self, best, x, obj, lb, y, *, polished, z=None):
        if not math.isfinite(obj):
            return
        lb_best = max(best["lb"], lb)
        if obj < best["obj"] or not math.isfinite(best["obj"]):
            best.update(x=x, obj=obj, polished=polished)
        if lb >= best["lb"]:
            best["y"] = y
            best["z"] = z
        best["lb"] = lb_best
        best["gap"] = self.relative_gap(best["obj"], best["lb"])

    def gap_scale(self, objective: float) -> float:
        """Denominator of the relative gap: max(|P(x)|, 1e-9 P(x⁰), 1e-12)."""
        return max(abs(objective), self._gap_floor, 1e-12)

    def relative_gap(self, objective: float, lower_bound: float) -> float:
        """(P(x) − max(D, 0)) / :meth:`gap_scale`: P ≥ 0, so the multiplier 0 (value 0) is
        a bound too.  It certifies rounding-level optima of 0 whose other bounds cancel
        badly (measured: a 4 × 4 ball of radius 7e4 around data of 1e6, TV 1.6e-10 at a
        constant map, ended at max_iter = 5,000 with the best other bound −150)."""
        return max(objective - max(lower_bound, 0.0), 0.0) / self.gap_scale(objective)

    def reported_bound(self, lower_bound: float, y: np.ndarray | None) -> tuple[float, Any]:
        """``info["lower_bound"]`` and ``info["y"]`` (in the units of b) of a bound held
        internally (negative ones are replaced by 0 and the multiplier 0)."""
        if not math.isfinite(lower_bound):
            return math.nan, None if y is None else self._y_original(y)
        if lower_bound < 0.0:
            return 0.0, None if y is None else np.zeros_like(self._y_original(y))
        return lower_bound, None if y is None else self._y_original(y)
