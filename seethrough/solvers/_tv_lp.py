"""Small anisotropic equality problems as a linear programme (HiGHS), certified here.

Private helper of :mod:`seethrough.solvers.tv`.  Anisotropic TV with the equality
constraint (Eq. 17) is the LP ``min 1ᵀ(p + q)`` subject to ``D f − p + q = 0``,
``A f = b``, ``p, q ≥ 0`` (and ``f ≥ 0`` with ``nonneg``), over the unknown cells.
On random rays its optimum is a vertex with as many regions as A has independent
rows, which ADMM approaches slowly (see ``_tv_metric_split``).  For small maps an
interior point method with crossover to that vertex is faster: HiGHS (Huangfu & Hall,
"Parallelizing the dual revised simplex method", Math. Prog. Comp. 2018; its IPM,
Galabova & Hall 2020) through ``scipy.optimize.linprog``.  Measured on random rays at
15 % with tol 1e-4, whole solves with this stage (the first 100 ADMM iterations, then
HiGHS's IPM) against the ADMM stages alone, interleaved in one process on a quiet
machine (second of two runs, two draws): 12² 0.04 s against 0.12-0.33 s; 16² 0.06 s
against 0.18-0.21 s; 20² 0.08-0.09 s against 0.25-0.33 s; 24² 0.12 s against
0.19-0.26 s; 28² 0.17-0.18 s against 0.26-0.35 s; 32² 0.25-0.26 s against 0.30-0.33 s;
36² 0.40-0.42 s against 0.27-0.30 s; 40² 0.68-0.77 s against 0.38-0.51 s; hence
``MAX_CELLS``.  (With another job on the second core the ADMM stages slow down more:
32² took 0.77-0.91 s then.)  Coordinated rays certify within the first 100 iterations
and never reach this stage.

HiGHS's answer is not taken on trust: its point is projected onto ``A f = b`` by the
solver's own projector and its duals (``z`` of the difference rows, ``y`` of the rays)
go through the solver's certificate (:meth:`seethrough.solvers.tv._ADMM.lower_bound`),
like any ADMM multiplier.  When HiGHS fails or its point does not certify, the
solver goes on as without this stage.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from seethrough.solvers._tv_certificate import unknown_differences
from seethrough.solvers._tv_metric_split import certified_stage

MAX_CELLS = 1024
"""Largest number of unknown cells handed to HiGHS (32²; see the module docstring:
faster than ADMM up to 32², slower from 36²)."""
TIME_LIMIT = 5.0
"""Seconds HiGHS may take (20 times its 0.25 s at 32²); past them ADMM goes on.  Its
tolerances are absolute: with b of 5e6 unscaled, a 28² problem took 37 s (scaled, 0.3 s)."""


def available(s: Any) -> bool:
    """Whether the solver state ``s`` (``tv._ADMM``) is a small anisotropic equality."""
    return (s.constraint == "equality" and not s.isotropic and 0 < s.keep.size <= MAX_CELLS
            and s.A_eff.shape[0] > 0)


def solve_vertex(s: Any, first: dict) -> dict | None:
    """The LP's optimum for the solver state ``s`` after the ADMM result ``first``.

    Returns a result dict like ``tv._ADMM.run``'s (no iterations; ``info["stage"]`` is
    ``"lp vertex"``, ``info["lp_seconds"]`` HiGHS's time) holding the better of
    ``first``'s point and HiGHS's, or None when HiGHS does not return an optimum.
    """
    t0 = time.perf_counter()
    D, nonempty = unknown_differences(s.shape, s.periodic, s.keep)
    edges = np.flatnonzero(nonempty)
    De = sp.csr_array(D[edges])
    A = sp.csr_array(s.A_eff)
    n, e, m = A.shape[1], edges.size, A.shape[0]
    eye = sp.identity(e, format="csr")
    a_eq = sp.vstack([sp.hstack([De, -eye, eye]),
                      sp.hstack([A, sp.csr_array((m, 2 * e))])]).tocsc()
    # The LP is homogeneous in b (f and the objective scale with it, the duals do not):
    # HiGHS gets b / max|b|, its tolerances being absolute.
    scale = float(np.abs(s.b_eff).max(initial=0.0))
    scale = scale if scale > 0 else 1.0
    b_eq = np.concatenate([np.zeros(e), s.b_eff / scale])
    cost = np.concatenate([np.zeros(n), np.ones(2 * e)])
    low = 0.0 if s.nonneg else None
    bounds = [(low, None)] * n + [(0.0, None)] * (2 * e)
    res = linprog(cost, A_eq=a_eq, b_eq=b_eq, bounds=bounds, method="highs-ipm",
                  options={"time_limit": TIME_LIMIT})
    seconds = time.perf_counter() - t0
    if res.status != 0 or res.x is None or res.eqlin is None:
        return None
    # linprog's marginals ν satisfy c − A_eqᵀν ≥ 0: for f, Dᵀν_D + Aᵀν_A = 0 (or ≤ 0 with
    # f ≥ 0), and |ν_D| ≤ 1 from p and q.  The certificate's pair has Dᵀz = Aᵀy.
    nu = np.asarray(res.eqlin.marginals, dtype=float)
    z = np.zeros(2 * s.n)
    z[edges] = -nu[:e]
    return certified_stage(s, first, res.x[:n] * scale, z.reshape(2, *s.shape), nu[e:],
                           stage="lp vertex", lp_seconds=seconds)
