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

import numba
import numpy as np

from seethrough.solvers._lapack_pair import _symv_columns
from seethrough.solvers._tv_kernels import adjoint_into, dual_field_step, grad, grad_adjoint

_FUSED_MAX_ROWS = 1024
"""Equality data with at most this many rows (after the dependent ones are dropped) run the
whole FISTA loop in one compiled call (:func:`_fista_equality`): the array loop spent about
half of a step between its calls (measured, 100 steps with the explicit inverse: 48², 346
rays, 8.0 ms against 17; 64², 614 rays, 21 ms against 43; 80², 960 rays, 47 ms against
60).  Above it the symmetric product (on both cores in the array loop, on one here) is
most of a step."""


def dual_field(s: Any, x: np.ndarray, *, n_iter: int = 200, refit_every: int = 1,
               g: np.ndarray | None = None, z0: np.ndarray | None = None,
               momentum: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(z, y)`` (scaled units of the solver state ``s``) for the primal point ``x``.

    ``g`` replaces ``D x`` as the gradient whose zeros and directions define
    ∂TV (ADMM's shrunk differences, which have exact zeros).  ``z0`` (a field
    returned by an earlier call for the same ``x``) continues from it; with the
    same ``momentum`` dict passed to both calls, FISTA's extrapolated point and
    step count carry over too, so that 50 + 50 steps are the 100 of one call
    (at 128² coordinated, restarting at the 50-step check of ``_tv_polish`` took
    0.43-0.58 s against 0.39-0.45 s with the momentum kept).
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

    z = fixed_z.copy() if z0 is None else project(z0)
    zk, t = z.copy(), 1.0
    if momentum is not None and "zk" in momentum:
        zk, t = momentum["zk"], momentum["t"]
    step = 1.0 / 8.0  # 1 / ‖D‖² for the 2-D forward differences
    ny, nx = s.shape
    gram = getattr(s.fit, "gram", None) if y_fixed is None else None
    fused = (gram is not None and refit_every == 1 and n_iter > 0
             and gram.M.shape[0] <= _FUSED_MAX_ROWS)
    if y_fixed is None and not fused:
        s.fit.expect_solves(n_iter // refit_every + 2)
    if fused:
        # The compiled loop's solves do not count towards the Gram solver's switch to
        # the explicit inverse: with the factor they cost 0.10 ms against 0.05 at
        # m = 614, so 100 steps lose 5 ms where making the inverse costs 10-12 ms.
        slots = np.empty(0, np.int64) if gram.slots is None else gram.slots.astype(np.int64)
        t = _fista_equality(z, zk, n_iter, t, np.ascontiguousarray(free),
                            np.ascontiguousarray(fixed_z, dtype=float), step, periodic,
                            s.isotropic, *_unsigned_csr(s.fit, "A"),
                            *_unsigned_csr(s.fit, "AT"), gram.M.reshape(-1, order="F"),
                            gram.M.shape[0], gram.explicit, slots, keep.astype(np.int64))
        if momentum is not None:
            momentum.update(zk=zk, t=t)
        return z, fit_y(z)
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
    if momentum is not None:
        momentum.update(zk=zk, t=t)
    return z, fit_y(z)


def _unsigned_csr(fit: Any, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``fit.<name>`` as CSR arrays with uint32 indices (made once per fit)."""
    cache = fit.__dict__.setdefault("_unsigned_csr", {})
    if name not in cache:
        M = getattr(fit, name)
        cache[name] = (M.indptr.astype(np.uint32), M.indices.astype(np.uint32),
                       np.ascontiguousarray(M.data, dtype=float))
    return cache[name]


@numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def _csr_times(indptr, indices, data, x, out):  # pragma: no cover - compiled
    """``out ← M x`` for M in CSR arrays, row by row.

    Unsigned indices (no negative-index wrap to test) and reassociated sums let the
    row's dot product vectorise: measured at 64², 614 rays, 27 µs against scipy's 52
    (int32 indices: 94-141 µs)."""
    for i in range(out.size):
        acc = 0.0
        for p in range(indptr[i], indptr[i + 1]):
            acc += data[p] * x[indices[p]]
        out[i] = acc


@numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def _cholesky_solve(u_flat, m, r, out):  # pragma: no cover - compiled
    """``out ← (UᵀU)⁻¹ r`` for U upper triangular, ``u_flat`` its Fortran array.

    Uᵀh = r by dot products with U's columns, then U x = h by axpys with them, both
    four columns at a time so that each load of h serves four of them (measured on
    one core: m = 614, 100 µs against 164 one column at a time and 105 for two BLAS
    dtrsv; m = 1,023, 332 against 684).
    """
    j = 0
    while j + 4 <= m:  # forward, blocks of four
        c0 = u_flat[j * m:j * m + j]
        c1 = u_flat[(j + 1) * m:(j + 1) * m + j]
        c2 = u_flat[(j + 2) * m:(j + 2) * m + j]
        c3 = u_flat[(j + 3) * m:(j + 3) * m + j]
        a0 = a1 = a2 = a3 = 0.0
        for i in range(j):
            hi = out[i]
            a0 += c0[i] * hi
            a1 += c1[i] * hi
            a2 += c2[i] * hi
            a3 += c3[i] * hi
        acc = (a0, a1, a2, a3)
        for q in range(4):  # the 4 × 4 diagonal block
            jq = j + q
            v = r[jq] - acc[q]
            for p in range(q):
                v -= u_flat[jq * m + j + p] * out[j + p]
            out[jq] = v / u_flat[jq * m + jq]
        j += 4
    while j < m:  # forward, the last m mod 4 columns
        col = u_flat[j * m:j * m + j]
        acc1 = 0.0
        for i in range(j):
            acc1 += col[i] * out[i]
        out[j] = (r[j] - acc1) / u_flat[j * m + j]
        j += 1
    j1 = m
    j0 = m - m % 4
    while j1 > 0:  # backward: the last m mod 4 columns, then blocks of four
        for jj in range(j1 - 1, j0 - 1, -1):  # within the block
            xj = out[jj] / u_flat[jj * m + jj]
            out[jj] = xj
            for i in range(j0, jj):
                out[i] -= u_flat[jj * m + i] * xj
        if j1 - j0 == 4:
            c0 = u_flat[j0 * m:j0 * m + j0]
            c1 = u_flat[(j0 + 1) * m:(j0 + 1) * m + j0]
            c2 = u_flat[(j0 + 2) * m:(j0 + 2) * m + j0]
            c3 = u_flat[(j0 + 3) * m:(j0 + 3) * m + j0]
            x0, x1, x2, x3 = out[j0], out[j0 + 1], out[j0 + 2], out[j0 + 3]
            for i in range(j0):
                out[i] -= c0[i] * x0 + c1[i] * x1 + c2[i] * x2 + c3[i] * x3
        else:
            for jj in range(j0, j1):
                col = u_flat[jj * m:jj * m + j0]
                xj = out[jj]
                for i in range(j0):
                    out[i] -= col[i] * xj
        j1 = j0
        j0 = max(j1 - 4, 0)


@numba.njit(cache=True, nogil=True)
def _fista_equality(z, zk, n_iter, t, free, fixed, step, periodic, isotropic, a_ptr, a_idx,
                    a_val, at_ptr, at_idx, at_val, gram_flat, mg, explicit, slots,
                    keep):  # pragma: no cover - compiled
    """The loop of :func:`dual_field` for the equality constraint, in place on z and zk,
    from the momentum count ``t``; returns the count reached.

    Each step: u = (Dᵀ zk)_u, y = (AAᵀ)⁻¹ A u, then the projected gradient step on
    ½‖u − Aᵀy‖² with momentum.  ``gram_flat`` is the m_g × m_g upper triangle (Fortran
    order) of the explicit inverse (``explicit``) or of the Cholesky factor U, UᵀU = AAᵀ
    (two triangular solves); the kept rows sit at ``slots`` when some were dropped.
    """
    ny, nx = z.shape[1], z.shape[2]
    n_u = keep.size
    m = a_ptr.size - 1
    div = np.empty((ny, nx))
    full = np.zeros((ny, nx))  # the zero cells stay 0
    div_flat = div.reshape(-1)
    full_flat = full.reshape(-1)
    u = np.empty(n_u)
    r = np.empty(m)
    h_in = np.zeros(mg)
    h_out = np.empty(mg)
    y = np.empty(m)
    aty = np.empty(n_u)
    for _ in range(n_iter):
        adjoint_into(zk, periodic, div)
        for i in range(n_u):
            u[i] = div_flat[keep[i]]
        _csr_times(a_ptr, a_idx, a_val, u, r)
        if slots.size:
            for i in range(m):
                h_in[slots[i]] = r[i]
        else:
            h_in[:] = r
        if explicit:
            h_out[:] = 0.0
            _symv_columns(gram_flat, mg, h_in, 0, mg, h_out)
        else:
            _cholesky_solve(gram_flat, mg, h_in, h_out)
        if slots.size:
            for i in range(m):
                y[i] = h_out[slots[i]]
        else:
            y[:] = h_out
        _csr_times(at_ptr, at_idx, at_val, y, aty)
        for i in range(n_u):
            full_flat[keep[i]] = u[i] - aty[i]
        t_new = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * t * t))
        dual_field_step(zk, z, full, free, fixed, step, (t - 1.0) / t_new, periodic,
                        isotropic)
        t = t_new
    return t
