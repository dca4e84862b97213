"""A dual field for a given primal point (private helper of the fast TV solver).

Used to certify a warm start ``x0`` before any ADMM iteration: ADMM's
multipliers start from nothing, but the optimality conditions at ``x0`` pin
most of z (``z = ∂‖·‖`` of the non-zero differences) and leave a box / disc
on the cells whose gradient vanishes.  The remaining freedom is chosen by
accelerated projected gradient (FISTA, Beck & Teboulle 2009) on

    min_z  ½ ‖Π (Gᵀz − Aᵀy₀)‖²   over z in ∂TV(x0),

where ``Π`` removes the part in the range of ``Aᵀ`` for the equality
constraint (y is then free) and is the identity for the ball / penalty,
whose multiplier y₀ follows from the residual of x0.  The result only seeds
:func:`seethrough.solvers._tv_certificate.certify`, which makes it exactly
feasible and measures the gap, so an inexact minimiser costs accuracy of the
bound, never its validity.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from seethrough.solvers._tv_kernels import adjoint_into, dual_field_step, grad, grad_adjoint


def dual_field(s: Any, x: np.ndarray, *, n_iter: int = 200, refit_every: int = 1,
               g: np.ndarray | None = None, z0: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """``(z, y)`` (scaled units of the solver state ``s``) for the primal point ``x``.

    ``g`` replaces ``D x`` as the gradient whose zeros and directions define
    ∂TV (ADMM's shrunk differences, which have exact zeros).  ``z0`` (a field
    returned by an earlier call for the same ``x``) continues from it.
    """
    periodic, keep = s.periodic, s.keep
    if g is None:
        g = grad(x, periodic)
    top = max(float(np.abs(g).max(initial=0.0)), 1e-300)
    if s.isotropic:
        mag = np.hypot(g[0], g[1])
        moving = mag <= 1e-7 * top  # cells whose gradient vanishes: z in the unit disc
        fixed_z = np.where(moving, 0.0, g / np.where(moving, 1.0, mag))
        free = np.stack([moving, moving])
    else:
        free = np.abs(g) <= 1e-7 * top
        fixed_z = np.where(free, 0.0, np.sign(g))
    x_u = x.ravel()[keep]
    if s.constraint == "penalty":
        y_fixed = s.mu * (s.b - s.A_u @ x_u)
    elif s.constraint == "ball":
        r = s.b - s.A_u @ x_u
        nr = float(np.linalg.norm(r))
        y_fixed = r / nr if nr > 0 else np.zeros_like(r)  # direction; scaled by LS below
    else:
        y_fixed = None
    d_fixed = s.A_eff.T @ y_fixed if s.constraint == "ball" else None

    def fit_y(z: np.ndarray) -> np.ndarray:
        return fit_from(grad_adjoint(z, periodic).ravel()[keep])

    def fit_from(u: np.ndarray) -> np.ndarray:  # y for the divergence u = (Gᵀz)_u
        if y_fixed is None:
            return s.fit.multiplier(u)
        if s.constraint == "ball":
            return max(float(d_fixed @ u) / max(float(d_fixed @ d_fixed), 1e-300), 0.0) * y_fixed
        return y_fixed

    def project(z: np.ndarray) -> np.ndarray:
        if s.isotropic:
            mag = np.maximum(np.hypot(z[0], z[1]), 1.0)
            zp = z / mag
        else:
            zp = np.clip(z, -1.0, 1.0)
        return np.where(free, zp, fixed_z)

    if y_fixed is None:
        s.fit.expect_solves(n_iter // refit_every + 2)
    z = fixed_z.copy() if z0 is None else project(z0)
    zk, t = z.copy(), 1.0
    step = 1.0 / 8.0  # 1 / ‖D‖² for the 2-D forward differences
    ny, nx = s.shape
    y = fit_y(z)
    aty = s.AT_eff @ y
    full = np.zeros(ny * nx)  # the zero cells stay 0
    div = np.empty((ny, nx))
    all_cells = keep.size == ny * nx
    fixed_c = np.ascontiguousarray(fixed_z, dtype=float)
    free_c = np.ascontiguousarray(free)
    for k in range(n_iter):
        adjoint_into(zk, periodic, div)
        u = div.ravel() if all_cells else div.ravel()[keep]
        if k % refit_every == 0:
            # y eliminated (refitted at the extrapolated point, one Gram solve per step):
            # the step is then a gradient step of ½‖Π Gᵀz‖².
            y = fit_from(u)
            aty = s.AT_eff @ y
        full[keep] = u - aty
        t_new = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * t * t))
        # z ← Π(zk − step · D full), zk ← z + (t − 1)/t_new · (z − z_old), in one sweep.
        dual_field_step(zk, z, full.reshape(ny, nx), free_c, fixed_c, step,
                        (t - 1.0) / t_new, periodic, s.isotropic)
        t = t_new
    return z, fit_y(z)
