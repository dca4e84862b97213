"""The dual-field FISTA of the fast TV solver against a dense implementation of its steps."""

from __future__ import annotations

import importlib
import math

import numpy as np
import pytest
import scipy.sparse as sp

from seethrough.solvers import _tv_dual
from tests.conftest import dense_difference

tv_module = importlib.import_module("seethrough.solvers.tv")


def _dense_fista(A: np.ndarray, shape, periodic: bool, isotropic: bool, x: np.ndarray,
                 keep: np.ndarray, n_iter: int) -> np.ndarray:
    """FISTA on ½‖Π (Gᵀz)_u‖² over z in ∂TV(x), Π = I − Aᵀ(AAᵀ)⁺A (dense, from scratch)."""
    n = shape[0] * shape[1]
    D = dense_difference(shape, periodic)
    Pi = np.eye(keep.size) - np.linalg.pinv(A) @ A
    g = (D @ x.ravel()).reshape(2, *shape)
    top = np.abs(g).max()
    if isotropic:
        mag = np.hypot(g[0], g[1])
        moving = mag <= 1e-7 * top
        fixed = np.where(moving, 0.0, g / np.where(moving, 1.0, mag))
        free = np.stack([moving, moving])
    else:
        free = np.abs(g) <= 1e-7 * top
        fixed = np.where(free, 0.0, np.sign(g))

    def project(v):
        v = v.reshape(2, *shape)
        if isotropic:
            p = v / np.maximum(np.hypot(v[0], v[1]), 1.0)
        else:
            p = np.clip(v, -1.0, 1.0)
        return np.where(free, p, fixed).ravel()

    z = fixed.ravel().copy()
    zk, t = z.copy(), 1.0
    for _ in range(n_iter):
        r = np.zeros(n)
        r[keep] = Pi @ (D.T @ zk)[keep]
        z_new = project(zk - (D @ r) / 8.0)
        t_new = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * t * t))
        zk = z_new + (t - 1.0) / t_new * (z_new - z)
        z, t = z_new, t_new
    return z.reshape(2, *shape)


@pytest.mark.parametrize("isotropic", [False, True])
@pytest.mark.parametrize("case", ["all cells", "zero cells and a repeated ray"])
@pytest.mark.parametrize("fused_rows", [0, 1024])
@pytest.mark.parametrize("explicit", [False, True])
def test_dual_field_is_the_dense_fista(isotropic, case, fused_rows, explicit,
                                       monkeypatch) -> None:
    """The compiled loop (``fused_rows`` = 1024) and the array loop (0), with the Gram
    matrix's factor or its explicit inverse, take the steps of a dense FISTA."""
    rng = np.random.default_rng(11)
    shape = (7, 8)
    n = shape[0] * shape[1]
    A = rng.random((9, n)) * (rng.random((9, n)) < 0.3)
    zero = None
    if case != "all cells":
        A = np.vstack([A, A[2]])  # dependent: dropped by the factor, kept at a slot
        zero = np.zeros(shape, dtype=bool)
        zero[0, :3] = True
    x = np.zeros(shape)
    x[2:5, 3:6] = 1.0
    x[5, 1] = 2.0
    if zero is not None:
        x[zero] = 0.0
    b = sp.csr_array(A) @ x.ravel()
    s = tv_module._ADMM(sp.csr_array(A), b, shape, norm="isotropic" if isotropic
                        else "anisotropic", constraint="equality", eps=None, mu=None,
                        boundary="neumann", zero=zero, nonneg=False, tol=1e-6)
    s.setup()
    if case != "all cells":
        assert s.fit.gram.slots is not None
    if explicit:
        s.fit.gram.expect(10**6)
    monkeypatch.setattr(_tv_dual, "_FUSED_MAX_ROWS", fused_rows)
    z, _ = _tv_dual.dual_field(s, x, n_iter=30)
    want = _dense_fista(s.A_eff.toarray(), shape, False, isotropic, x, s.keep, 30)
    np.testing.assert_allclose(z, want, rtol=0, atol=1e-9)
    # 12 + 18 steps with the momentum carried over are the same 30 steps.
    momentum: dict = {}
    z12, _ = _tv_dual.dual_field(s, x, n_iter=12, momentum=momentum)
    z30, _ = _tv_dual.dual_field(s, x, n_iter=18, z0=z12, momentum=momentum)
    np.testing.assert_allclose(z30, want, rtol=0, atol=1e-9)


@pytest.mark.parametrize("m", [1, 3, 4, 5, 8, 11, 64, 130])
def test_cholesky_solve_is_numpys_solve(m) -> None:
    """The compiled two-sweep solve with a Cholesky factor against numpy.linalg.solve."""
    rng = np.random.default_rng(m)
    X = rng.standard_normal((m, m))
    M = X @ X.T + m * np.eye(m)
    U = np.asfortranarray(np.linalg.cholesky(M).T)
    r = rng.standard_normal(m)
    out = np.empty(m)
    _tv_dual._cholesky_solve(U.reshape(-1, order="F"), m, r, out)
    np.testing.assert_allclose(out, np.linalg.solve(M, r), rtol=1e-12, atol=1e-14)
