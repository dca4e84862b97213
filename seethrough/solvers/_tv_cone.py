"""Small TV problems as a second-order cone programme, for runs ADMM leaves uncertified.

Private helper of :mod:`seethrough.solvers.tv`.  Every variant of Eq. 16-18 over the
unknown cells ``keep`` is the cone QP of :mod:`seethrough.solvers._cone_ipm` in
``x = (f, t)``:

* anisotropic: ``minimise Σ_e t_e`` with ``±(D f)_e ≤ t_e`` (two rows of R₊ per
  difference that involves an unknown cell);
* isotropic: ``minimise Σ_k t_k`` with ``(t_k, (D_h f)_k, (D_v f)_k) ∈ Q³``;
* ``"equality"``: ``A f = b``; ``"ball"``: ``(eps, b − A f) ∈ Q^{m+1}``;
  ``"penalty"``: ``+ (μ/2)‖r‖²`` with ``A f − r = b``; ``nonneg``: ``f ∈ R₊``;

with b (and eps) divided by max |b| first, so that the interior point method's
tolerances are relative to the data (the problem is homogeneous; μ becomes
μ·max |b|).  Its multipliers give the certificate's pair: ``z = u⁺ − u⁻`` of
the two rows of each difference, or minus the (u₁, u₂) part of each cell's cone;
``y`` minus the multiplier of the equality rows (for the penalty those of
``A f − r = b``, ``μ (b − A f)`` at the optimum) or minus the vector part of the ball's
cone multiplier.  So ``Dᵀz = Aᵀy`` (+ the bound's
multiplier), the convention of :mod:`seethrough.solvers._tv_certificate`.

Used once ADMM has spent ``wait(cells, constraint)`` iterations uncertified on at most
``MAX_CELLS`` unknown cells (above 576, only at the end of a run that reached ``max_iter``,
but for the penalty): ADMM's slow tail
on small problems (mostly the isotropic norm and penalties with data of 1e±6), where
the interior point method needs 10-30 dense Newton steps.  Its point is made feasible
by the solver's own projector and certified like any ADMM multiplier, so a poor answer
cannot give a false certificate; when it does not certify, ADMM goes on.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from seethrough.solvers import _cone_ipm
from seethrough.solvers._tv_certificate import unknown_differences
from seethrough.solvers._tv_metric_split import certified_stage

MAX_CELLS = 1024
"""Largest number of unknown cells handed to the interior point method (32²: its dense
Newton matrix has a row per unknown cell)."""
WAITS = ((144, 500), (256, 1000), (576, 2000))
"""ADMM iterations before the stage, by the most unknown cells they apply to: about as
many as cost what the method does, so that a run which would have certified soon after
costs at most about twice as much, and a stalled one is not left to ``max_iter``.
Measured on random rays at 15 % (every variant, noiseless or σ₀ = 0.1), the method
alone: 12² 0.06-0.11 s, 16² 0.09-0.22 s, 24² 0.22-0.46 s, against ADMM's 0.19-0.23 ms
per iteration there; 32² 0.74-1.64 s, 3,000-8,000 iterations' worth (a 32² ball that
ADMM certified at iteration 4,100 in 0.67 s took 1.36 s with the stage after 2,000).
Above the last entry the stage runs only when ``max_iter`` is spent (noiseless
isotropic f ≥ 0 data at 28²-32²: max_iter = 5,000 in 0.9-1.0 s, then the method in
0.6-1.3 s)."""


PENALTY_WAITS = ((144, 500), (256, 1000), (MAX_CELLS, 2000))
"""``WAITS`` of the penalty, whose method costs less (its rows go with their residual
variables: 32² at 15 % random rays 0.73-0.87 s, about 1,500 ADMM iterations, against
1.7-1.9 s for the ball), so that 577-1,024 cells wait 2,000 iterations, not ``max_iter``.
Measured on the penalty problems of 768-1,024 cells among 300 seeds of
``tv_random_problems`` drawn on 20²-32² maps: see ``docs/solvers.md``."""


def wait(cells: int, constraint: str = "equality") -> int | None:
    """ADMM iterations before the stage for ``cells`` unknown cells (``WAITS``, or
    ``PENALTY_WAITS`` for ``constraint="penalty"``), or None: only at the end of the
    run."""
    for top, iterations in PENALTY_WAITS if constraint == "penalty" else WAITS:
        if cells <= top:
            return iterations
    return None


MAX_ROWS = 2048
"""... and of rays for the ball (the equality keeps at most one independent row per
unknown cell, and the penalty's rows are eliminated with their residual variables, see
``_cone_ipm._private_columns``): the ball's cone has m + 1 dense rows of the Newton
matrix (32 MB at 2,048)."""


def available(s: Any) -> bool:
    """Whether the solver state ``s`` (``tv._ADMM``) is small enough for this stage."""
    m = s.A_eff.shape[0]
    return 0 < s.keep.size <= MAX_CELLS and 0 < m and (s.constraint != "ball"
                                                       or m <= MAX_ROWS)


def cone_problem(s: Any) -> tuple[_cone_ipm.ConeProblem, dict]:
    """The cone QP of the solver state ``s`` (scaled rays) and what maps its answer back.

    Variables ``x = (f, t)``, and ``r`` last for the penalty."""
    n = s.n
    n_u = s.keep.size
    D, nonempty = unknown_differences(s.shape, s.periodic, s.keep)
    A = sp.csr_array(s.A_eff)
    m = A.shape[0]
    scale = float(np.abs(s.b_eff).max(initial=0.0))
    scale = scale if scale > 0 else 1.0
    b = s.b_eff / scale
    lin_blocks, lin_h = [], []
    soc_blocks, soc_h, soc_dims = [], [], []
    if s.isotropic:
        cells = np.flatnonzero(nonempty[:n] | nonempty[n:])
        n_t = cells.size
        # Rows (t_k, (D_h f)_k, (D_v f)_k) of s = h − G x, cell after cell.
        t_rows = -sp.identity(n_t, format="csr")
        stacked = sp.vstack([sp.hstack([sp.csr_array((n_t, n_u)), t_rows]),
                             sp.hstack([-D[cells], sp.csr_array((n_t, n_t))]),
                             sp.hstack([-D[n + cells], sp.csr_array((n_t, n_t))])]).tocsr()
        interleave = (np.arange(3)[None, :] * n_t + np.arange(n_t)[:, None]).ravel()
        soc_blocks.append(stacked[interleave])
        soc_h.append(np.zeros(3 * n_t))
        soc_dims += [3] * n_t
        maps = {"cells": cells}
    else:
        edges = np.flatnonzero(nonempty)
        n_t = edges.size
        De = D[edges]
        eye = sp.identity(n_t, format="csr")
        lin_blocks += [sp.hstack([De, -eye]), sp.hstack([-De, -eye])]
        lin_h.append(np.zeros(2 * n_t))
        maps = {"edges": edges}
    if s.nonneg:
        lin_blocks.append(sp.hstack([-sp.identity(n_u, format="csr"), sp.csr_array((n_u, n_t))]))
        lin_h.append(np.zeros(n_u))
    a_eq = b_eq = P = None
    q = np.concatenate([np.zeros(n_u), np.ones(n_t)])
    if s.constraint == "equality":
        a_eq = sp.hstack([A, sp.csr_array((m, n_t))]).tocsr()
        b_eq = b
    elif s.constraint == "ball":
        soc_blocks.append(sp.vstack([sp.csr_array((1, n_u + n_t)),
                                     sp.hstack([A, sp.csr_array((m, n_t))])]).tocsr())
        soc_h.append(np.concatenate([[s.eps / scale], b]))
        soc_dims.append(m + 1)
    else:
        # The residual r = A f − b as variables (A f − r = b, objective (μ/2)‖r‖²): with
        # P = μ AᵀA instead, the linear term −μAᵀb dwarfs an objective that the data nearly
        # fit (seen: 3e5 against 4.6), and the gap rule lost the digits that mattered.
        mu = s.mu * scale
        a_eq = sp.hstack([A, sp.csr_array((m, n_t)), -sp.identity(m, format="csr")]).tocsr()
        b_eq = b
        P = sp.diags_array(np.concatenate([np.zeros(n_u + n_t), np.full(m, mu)])).tocsr()
        q = np.concatenate([q, np.zeros(m)])
        lin_blocks = [sp.hstack([blk, sp.csr_array((blk.shape[0], m))]) for blk in lin_blocks]
        soc_blocks = [sp.hstack([blk, sp.csr_array((blk.shape[0], m))]) for blk in soc_blocks]
    n_linear = sum(blk.shape[0] for blk in lin_blocks)
    G = sp.vstack(lin_blocks + soc_blocks).tocsr()
    h = np.concatenate(lin_h + soc_h) if lin_h or soc_h else np.zeros(0)
    prob = _cone_ipm.ConeProblem(q=q, G=G, h=h, n_linear=n_linear, soc_dims=soc_dims,
                                 A=a_eq, b=b_eq, P=P, n_dense=n_u)
    maps.update(scale=scale, n_t=n_t, n_linear=n_linear)
    return prob, maps


def dual_pair(s: Any, res: _cone_ipm.ConeResult, maps: dict) -> tuple[np.ndarray, np.ndarray]:
    """The certificate's (z, y) from the cone multipliers (see the module docstring)."""
    n, n_t = s.n, maps["n_t"]
    z = np.zeros(2 * n)
    if s.isotropic:
        cells = maps["cells"]
        start = maps["n_linear"]
        u = res.z[start:start + 3 * n_t].reshape(n_t, 3)
        z[cells] = -u[:, 1]
        z[n + cells] = -u[:, 2]
    else:
        z[maps["edges"]] = res.z[:n_t] - res.z[n_t:2 * n_t]
    # The multiplier of A f = b (or of A f − r = b, μ r at the optimum) or the vector part
    # of the ball cone's.
    y = -res.z[-s.A_eff.shape[0]:] if s.constraint == "ball" else -res.y
    return z.reshape(2, *s.shape), y


def solve_cone(s: Any, first: dict) -> dict | None:
    """The interior point method's optimum for ``s`` after the ADMM result ``first``.

    A result dict like ``tv._ADMM.run``'s (no iterations; ``info["stage"]`` is
    ``"cone ipm"``) holding the better of the two points and bounds, or None when
    the method fails or returns no finite point.
    """
    t0 = time.perf_counter()
    prob, maps = cone_problem(s)
    try:
        res = _cone_ipm.solve(prob)
    except (np.linalg.LinAlgError, ValueError, FloatingPointError):
        return None
    if not (np.isfinite(res.x).all() and np.isfinite(res.z).all()
            and np.isfinite(res.y).all()):
        return None
    z, y = dual_pair(s, res, maps)
    f = res.x[:s.keep.size] * maps["scale"]
    return certified_stage(s, first, f, z, y, stage="cone ipm", ipm_iterations=res.n_iter,
                           ipm_converged=res.converged, ipm_seconds=time.perf_counter() - t0)
