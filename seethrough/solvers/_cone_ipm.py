"""A dense primal-dual interior point method for small second-order cone QPs (private).

Solves ::

    minimise    ½ xᵀP x + qᵀx
    subject to  G x + s = h,   A x = b,   s ∈ K = R₊ˡ × Q^{d₁} × … × Q^{d_r}

where Q^d = {(u₀, u₁) ∈ R × R^{d−1}: u₀ ≥ ‖u₁‖} is the second-order cone, by the
path-following method with Nesterov-Todd scaling and Mehrotra's predictor-corrector
of L. Vandenberghe, "The CVXOPT linear and quadratic cone program solvers" (2010),
§§ 2-5, written here from those equations:

* the Jordan product on Q^d is ``u ∘ v = (uᵀv, u₀ v₁ + v₀ u₁)`` with identity
  ``e = (1, 0)``; on R₊ it is the elementwise product;
* the NT scaling W (symmetric, block diagonal) satisfies ``W z = W⁻¹ s = λ``; on
  R₊ ``W = diag(√(s/z))``; on Q^d ``W = β (2 v vᵀ − J)`` with ``J = diag(1, −I)``,
  ``β = (sᵀJs / zᵀJz)^{1/4}``, ``v = (w̄ + e) / √(2(w̄₀ + 1))``,
  ``w̄ = (s̄ + J z̄) / (2γ)``, ``s̄ = s/√(sᵀJs)``, ``z̄ = z/√(zᵀJz)``,
  ``γ = √((1 + z̄ᵀs̄)/2)``;
* each Newton system ``P Δx + AᵀΔy + GᵀΔz = r_x``, ``A Δx = r_y``,
  ``G Δx − W² Δz = r_z`` is reduced to ``(P + GᵀW⁻²G + AᵀA) Δx + AᵀΔy = …``
  (Cholesky, with a Schur complement for Δy), followed by two steps of
  iterative refinement on the unreduced system; equality rows that each have a
  variable of their own, weighted by P and in no cone (the residuals r = A f − b
  of a penalty), are instead eliminated together with those variables, which adds
  A_fᵀ diag(P_rr/c²) A_f to the matrix on the other variables and needs no Schur
  complement;
* the start is that of CVXOPT's ``coneqp`` (the Newton system at W = I, shifted
  into the cone interior).

Dense linear algebra throughout: meant for a few thousand variables at most (the
TV fallback of :mod:`seethrough.solvers._tv_cone`).  It returns the last iterate
and whether the stopping rule held; callers that need a guarantee check the point
and the multipliers themselves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

__all__ = ["ConeProblem", "ConeResult", "solve"]

_STEP = 0.99  # fraction of the step to the cone boundary
_DENSE_CONE = 16  # cones of more rows have their part of the Newton matrix formed densely


@dataclass
class ConeProblem:
    """The data of the cone QP above.  ``G`` and ``A`` may be sparse; ``P`` dense or None.

    The rows of ``G`` / ``h`` are ordered as ``K``: ``n_linear`` rows of R₊, then the
    second-order cones, ``soc_dims`` giving their dimensions in order.  When the
    variables from ``n_dense`` on enter ``P + GᵀW⁻²G + AᵀA`` only on its diagonal (for
    every scaling W, e.g. epigraph variables of separate cones), say so: they are then
    eliminated before the dense factorisation.
    """

    q: np.ndarray
    G: sp.csr_array
    h: np.ndarray
    n_linear: int
    soc_dims: list[int]
    A: sp.csr_array | None = None
    b: np.ndarray | None = None
    P: np.ndarray | sp.csr_array | None = None
    n_dense: int | None = None


@dataclass
class ConeResult:
    """The iterate ``x, y, s, z`` nearest to the stopping rule; ``converged`` when it held."""

    x: np.ndarray
    y: np.ndarray
    s: np.ndarray
    z: np.ndarray
    converged: bool
    n_iter: int
    primal_objective: float
    dual_objective: float


def _jnorm2(u: np.ndarray) -> np.ndarray:
    """u₀² − ‖u₁‖² of each row, as (u₀ − ‖u₁‖)(u₀ + ‖u₁‖): without the cancellation of
    the difference of squares near the cone's boundary."""
    r = np.linalg.norm(u[:, 1:], axis=1)
    return (u[:, 0] - r) * (u[:, 0] + r)


class _Cones:
    """R₊ˡ × Q^{d₁} × … on flat vectors; cones of equal dimension handled as one array."""

    def __init__(self, n_linear: int, soc_dims: list[int]) -> None:
        self.n_lin = n_linear
        self.groups: list[tuple[int, int, int]] = []  # (start, dim, count), contiguous
        start = n_linear
        i = 0
        while i < len(soc_dims):
            d = soc_dims[i]
            j = i
            while j < len(soc_dims) and soc_dims[j] == d:
                j += 1
            self.groups.append((start, d, j - i))
            start += d * (j - i)
            i = j
        self.size = start
        self.degree = n_linear + len(soc_dims)

    def blocks(self, u: np.ndarray):
        """(count, dim) views of the cone groups of ``u``."""
        return [u[s:s + d * c].reshape(c, d) for s, d, c in self.groups]

    def identity(self) -> np.ndarray:
        e = np.zeros(self.size)
        e[:self.n_lin] = 1.0
        for blk in self.blocks(e):
            blk[:, 0] = 1.0
        return e

    def product(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """u ∘ v."""
        out = np.empty_like(u)
        out[:self.n_lin] = u[:self.n_lin] * v[:self.n_lin]
        for bu, bv, bo in zip(self.blocks(u), self.blocks(v), self.blocks(out), strict=True):
            bo[:, 0] = np.einsum("ij,ij->i", bu, bv)
            bo[:, 1:] = bu[:, :1] * bv[:, 1:] + bv[:, :1] * bu[:, 1:]
        return out

    def divide(self, lam: np.ndarray, r: np.ndarray) -> np.ndarray:
        """u with lam ∘ u = r (lam in the cone interior)."""
        out = np.empty_like(r)
        out[:self.n_lin] = r[:self.n_lin] / lam[:self.n_lin]
        for bl, br, bo in zip(self.blocks(lam), self.blocks(r), self.blocks(out), strict=True):
            l0, l1 = bl[:, 0], bl[:, 1:]
            det = _jnorm2(bl)
            u0 = (l0 * br[:, 0] - np.einsum("ij,ij->i", l1, br[:, 1:])) / det
            bo[:, 0] = u0
            bo[:, 1:] = (br[:, 1:] - u0[:, None] * l1) / l0[:, None]
        return out

    def margin(self, u: np.ndarray) -> float:
        """min over the blocks of the least eigenvalue (u₀ − ‖u₁‖ on Q, u on R₊)."""
        vals = [u[:self.n_lin].min(initial=math.inf)]
        for blk in self.blocks(u):
            vals.append(float((blk[:, 0] - np.linalg.norm(blk[:, 1:], axis=1)).min()))
        return float(min(vals))

    def max_step(self, u: np.ndarray, du: np.ndarray) -> float:
        """Largest α with u + α du in the cone (u in its interior); inf if unbounded."""
        lin = du[:self.n_lin] < 0
        alpha = float((-u[:self.n_lin][lin] / du[:self.n_lin][lin]).min(initial=math.inf))
        for bu, bd in zip(self.blocks(u), self.blocks(du), strict=True):
            # First positive root of (u₀ + α d₀)² − ‖u₁ + α d₁‖² (positive at α = 0).
            qa = bd[:, 0] ** 2 - np.einsum("ij,ij->i", bd[:, 1:], bd[:, 1:])
            qb = 2.0 * (bu[:, 0] * bd[:, 0] - np.einsum("ij,ij->i", bu[:, 1:], bd[:, 1:]))
            qc = _jnorm2(bu)
            disc = qb * qb - 4.0 * qa * qc
            real = disc >= 0
            root = np.sqrt(np.where(real, disc, 0.0))
            qq = -0.5 * (qb + np.where(qb >= 0, root, -root))
            with np.errstate(divide="ignore", invalid="ignore"):
                r1 = np.where(qa != 0, qq / qa, np.inf)
                r2 = np.where(qq != 0, qc / qq, np.inf)
            r1 = np.where(real & (r1 > 0), r1, np.inf)
            r2 = np.where(real & (r2 > 0), r2, np.inf)
            alpha = min(alpha, float(np.minimum(r1, r2).min(initial=math.inf)))
        return alpha

    def shifted_inside(self, u: np.ndarray) -> np.ndarray:
        """u, or u + (1 + a) e when a = −margin(u) ≥ 0 (CVXOPT's start)."""
        a = -self.margin(u)
        return u if a < 0 else u + (1.0 + a) * self.identity()


class _Scaling:
    """The NT scaling W of (s, z) and λ = W z."""

    def __init__(self, cones: _Cones, s: np.ndarray, z: np.ndarray) -> None:
        self.cones = cones
        nl = cones.n_lin
        self.d = np.sqrt(s[:nl] / z[:nl])
        self.beta: list[np.ndarray] = []
        self.v: list[np.ndarray] = []
        for bs, bz in zip(cones.blocks(s), cones.blocks(z), strict=True):
            ns = np.sqrt(_jnorm2(bs))
            nz = np.sqrt(_jnorm2(bz))
            sb = bs / ns[:, None]
            zb = bz / nz[:, None]
            gamma = np.sqrt(0.5 * (1.0 + np.einsum("ij,ij->i", sb, zb)))
            wb = sb.copy()
            wb[:, 0] += zb[:, 0]
            wb[:, 1:] -= zb[:, 1:]
            wb /= (2.0 * gamma)[:, None]
            v = wb.copy()
            v[:, 0] += 1.0
            v /= np.sqrt(2.0 * (wb[:, 0] + 1.0))[:, None]
            self.beta.append(np.sqrt(ns / nz))
            self.v.append(v)
        self.lam = self.apply(z)

    def _factors(self, group: int, inverse: bool) -> tuple[np.ndarray, np.ndarray]:
        """(v or J v, β or 1/β) of a cone group: W = β(2vvᵀ − J), W⁻¹ = (2Jv(Jv)ᵀ − J)/β."""
        v, beta = self.v[group], self.beta[group]
        if not inverse:
            return v, beta
        jv = v.copy()
        jv[:, 1:] *= -1.0
        return jv, 1.0 / beta

    def apply(self, u: np.ndarray, inverse: bool = False) -> np.ndarray:
        """W u (or W⁻¹ u) for a vector u."""
        out = np.empty_like(u)
        nl = self.cones.n_lin
        out[:nl] = u[:nl] / self.d if inverse else u[:nl] * self.d
        for g, (start, dim, cnt) in enumerate(self.cones.groups):
            vv, scale = self._factors(g, inverse)
            blk = u[start:start + dim * cnt].reshape(cnt, dim)
            res = 2.0 * vv * np.einsum("ij,ij->i", vv, blk)[:, None] - blk
            res[:, 1:] += 2.0 * blk[:, 1:]  # − J u
            out[start:start + dim * cnt] = (scale[:, None] * res).ravel()
        return out

    def inverse_square_terms(self, group: int, index: int) -> tuple[np.ndarray, np.ndarray,
                                                                     float]:
        """(u, Ju, 1/β) of one cone of a group, with W⁻¹ = (2uuᵀ − J)/β there, so that
        W⁻² = (I + 4(uᵀu)uuᵀ − 2u(Ju)ᵀ − 2(Ju)uᵀ)/β² (J² = I)."""
        u, inv_beta = self._factors(group, inverse=True)
        v, _ = self._factors(group, inverse=False)  # J u = v
        return u[index], v[index], float(inv_beta[index])

    def block_matrix(self, inverse: bool = True, max_dim: int | None = None) -> sp.csr_array:
        """W⁻¹ (or W) as a sparse block-diagonal matrix (without the cones of more than
        ``max_dim`` rows, if given)."""
        nl = self.cones.n_lin
        rows = [np.arange(nl)]
        cols = [np.arange(nl)]
        vals = [1.0 / self.d if inverse else self.d]
        for g, (start, dim, cnt) in enumerate(self.cones.groups):
            if max_dim is not None and dim > max_dim:
                continue  # left out (zero rows and columns)
            vv, scale = self._factors(g, inverse)
            blk = 2.0 * vv[:, :, None] * vv[:, None, :]
            blk[:, 0, 0] -= 1.0
            idx = np.arange(1, dim)
            blk[:, idx, idx] += 1.0
            blk *= scale[:, None, None]
            base = (start + dim * np.arange(cnt))[:, None, None]
            ii, jj = np.meshgrid(np.arange(dim), np.arange(dim), indexing="ij")
            rows.append((base + ii).ravel())
            cols.append((base + jj).ravel())
            vals.append(blk.ravel())
        size = self.cones.size
        return sp.csr_array((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                            shape=(size, size))


class _KKT:
    """Solves the Newton system for one scaling (factor once, solve many).

    ``H = P + GᵀW⁻²G + AᵀA`` is formed sparse.  Its trailing block from variable
    ``n_dense`` on must be diagonal (checked; else everything is dense): those
    variables are eliminated first, and only the Schur complement on the leading
    ``n_dense`` is factored densely.  With ``private`` (see :func:`_private_columns`)
    the equality rows and their own variables are eliminated instead of being added
    as AᵀA and a Schur complement of the rows.
    """

    def __init__(self, prob: ConeProblem, scaling: _Scaling | None, cones: _Cones,
                 private: tuple[np.ndarray, np.ndarray, sp.csr_array] | None = None,
                 grams: dict | None = None) -> None:
        self.prob, self.scaling = prob, scaling
        grams = {} if grams is None else grams
        G = prob.G
        n = G.shape[1]
        k = n if prob.n_dense is None else prob.n_dense
        # Cones of many rows (a ball of m + 1) have dense blocks of W⁻¹: their part of H
        # is formed densely on the leading variables when they touch only those.
        big = [(start, dim * cnt) for start, dim, cnt in cones.groups if dim > _DENSE_CONE]
        big_rows = np.concatenate([np.arange(a, a + r) for a, r in big]) if big \
            else np.zeros(0, dtype=np.int64)
        g_big = G[big_rows] if big else None
        if g_big is not None and g_big.nnz and sp.find(g_big)[1].max() >= k:
            big, big_rows, g_big = [], np.zeros(0, dtype=np.int64), None
        w_inv = sp.identity(G.shape[0], format="csr") if scaling is None \
            else scaling.block_matrix(inverse=True, max_dim=_DENSE_CONE if big else None)
        if big:
            keep_rows = np.ones(G.shape[0], dtype=bool)
            keep_rows[big_rows] = False
            w_inv = w_inv[keep_rows][:, keep_rows]
            g_bar = w_inv @ G[keep_rows]
        else:
            g_bar = w_inv @ G
        H = sp.csr_array(g_bar.T @ g_bar)
        if prob.P is not None:
            H = H + sp.csr_array(prob.P)
        A = prob.A
        self.has_eq = A is not None and A.shape[0] > 0
        self.private = private if self.has_eq else None
        if self.has_eq:
            self.A = sp.csr_array(A)
            if self.private is None:
                H = H + self.A.T @ self.A
        H = sp.csr_array(H)
        h_dd = H[k:, k:]
        d = h_dd.diagonal()
        if abs(h_dd).sum() > np.abs(d).sum() * (1 + 1e-15) or not (d > 0).all():
            k = n  # not diagonal after all
            d = np.zeros(0)
            if self.private is not None:  # the rows' variables are not trailing then
                self.private = None
                H = sp.csr_array(H + self.A.T @ self.A)
        self.k = k
        # Ridges relative to each diagonal entry keep the factors defined where the problem
        # leaves a direction free (e.g. the constants, with periodic differences and empty
        # rays); the refinement in solve() removes their effect.  (Relative to the largest
        # entry instead, they swamped the small ones near the optimum, where W⁻² spans many
        # decades: dual residuals grew from 1e-8 to 1e-4 on an 8 × 8 problem.)
        self.d = d * (1 + 1e-13)
        self.h_fd = sp.csr_array(H[:k, k:])
        h_ff = H[:k, :k].toarray()
        if g_big is not None:
            for gi, (start, dim, cnt) in enumerate(cones.groups):
                if dim <= _DENSE_CONE:
                    continue
                for c in range(cnt):
                    if (gi, c) not in grams:
                        a = start + c * dim
                        g_b = sp.csr_array(G[a:a + dim, :k])
                        grams[gi, c] = (g_b, (g_b.T @ g_b).toarray())
                    g_b, gram = grams[gi, c]
                    if scaling is None:
                        h_ff += gram
                        continue
                    # G_bᵀW⁻²G_b as G_bᵀG_b, formed once, and a rank-2 term (measured on a
                    # 32² ball of 1,529 rays: the dense W⁻¹G_b and its Gram took 0.04 s a
                    # step).
                    u, ju, inv_beta = scaling.inverse_square_terms(gi, c)
                    pu = g_b.T @ u
                    pj = g_b.T @ ju
                    h_ff += inv_beta**2 * gram
                    h_ff += (4.0 * inv_beta**2 * float(u @ u)) * np.outer(pu, pu)
                    cross = (2.0 * inv_beta**2) * np.outer(pu, pj)
                    h_ff -= cross
                    h_ff -= cross.T
        if k < n:
            h_ff -= (self.h_fd @ sp.diags_array(1.0 / self.d) @ self.h_fd.T).toarray()
        if self.private is not None:
            # Rows A_f f + c_i r_i = b_i whose r_i appear nowhere else: eliminating r and
            # the rows' multipliers adds A_fᵀ diag(P_rr / c²) A_f, a k × k term, where the
            # Schur complement of the rows would be m × m (measured on a 32² penalty with
            # 1,470 rays: 0.63 s per Newton step).
            cols, c, a_f = self.private
            self.a_f, self.c, self.r_cols = a_f, c, cols
            self.d_r = self.d[cols - k]
            h_ff += (a_f.T @ sp.diags_array(self.d_r / c**2) @ a_f).toarray()
        h_ff[np.diag_indices(k)] += 1e-13 * np.abs(np.diag(h_ff)) + 1e-300
        self.chol = sla.cho_factor(h_ff, lower=True, check_finite=False)
        if self.has_eq and self.private is None:
            X = self._solve_h(self.A.T.toarray())
            S = self.A @ X
            S[np.diag_indices_from(S)] *= 1.0 + 1e-13
            self.schur = sla.cho_factor(S, lower=True, check_finite=False)
            self.X = X

    def _solve_h(self, r: np.ndarray) -> np.ndarray:
        """H⁻¹ r (r a vector or a matrix) by the block elimination above."""
        k = self.k
        if k == r.shape[0]:
            return sla.cho_solve(self.chol, r, check_finite=False)
        dd = self.d[:, None] if r.ndim == 2 else self.d
        u_d = r[k:] / dd
        x_f = sla.cho_solve(self.chol, r[:k] - self.h_fd @ u_d, check_finite=False)
        return np.concatenate([x_f, u_d - (self.h_fd.T @ x_f) / dd])

    def _w2_inv(self, u: np.ndarray) -> np.ndarray:
        if self.scaling is None:
            return u
        return self.scaling.apply(self.scaling.apply(u, inverse=True), inverse=True)

    def _w2(self, u: np.ndarray) -> np.ndarray:
        if self.scaling is None:
            return u
        return self.scaling.apply(self.scaling.apply(u))

    def _reduced(self, rx, ry, rz):
        G = self.prob.G
        r1 = rx + G.T @ self._w2_inv(rz)
        if self.private is not None:
            return self._reduced_private(r1, ry, rz)
        if self.has_eq:
            r1 = r1 + self.A.T @ ry
            u = self._solve_h(r1)
            dy = sla.cho_solve(self.schur, self.A @ u - ry, check_finite=False)
            dx = u - self.X @ dy
        else:
            dy = np.zeros(0)
            dx = self._solve_h(r1)
        dz = self._w2_inv(G @ dx - rz)
        return dx, dy, dz

    def _reduced_private(self, r1, ry, rz):
        """The Newton step with the private columns eliminated (see ``__init__``):
        Δr = (r_y − A_f Δf) / c and Δy = (r1_r − P_rr Δr) / c."""
        k, cols, c, d_r = self.k, self.r_cols, self.c, self.d_r
        r_r = r1[cols]
        rhs = r1[:k] - self.a_f.T @ (r_r / c - d_r * ry / c**2)
        u_d = r1[k:] / self.d
        u_d[cols - k] = 0.0  # their coupling to f is zero: eliminated above instead
        x_f = sla.cho_solve(self.chol, rhs - self.h_fd @ u_d, check_finite=False)
        dx = np.concatenate([x_f, u_d - (self.h_fd.T @ x_f) / self.d])
        dr = (ry - self.a_f @ x_f) / c
        dx[cols] = dr
        dy = (r_r - d_r * dr) / c
        dz = self._w2_inv(self.prob.G @ dx - rz)
        return dx, dy, dz

    def solve(self, rx, ry, rz, refine: int = 2):
        """(Δx, Δy, Δz) with P Δx + AᵀΔy + GᵀΔz = rx, A Δx = ry, G Δx − W²Δz = rz."""
        dx, dy, dz = self._reduced(rx, ry, rz)
        prob = self.prob
        for _ in range(refine):
            ex = rx - (prob.G.T @ dz)
            if prob.P is not None:
                ex = ex - prob.P @ dx
            if self.has_eq:
                ex = ex - self.A.T @ dy
                ey = ry - self.A @ dx
            else:
                ey = ry
            ez = rz - (prob.G @ dx - self._w2(dz))
            cx, cy, cz = self._reduced(ex, ey, ez)
            dx, dy, dz = dx + cx, dy + cy, dz + cz
        return dx, dy, dz


def _private_columns(A: sp.csr_array, G: sp.csr_array, P: np.ndarray | sp.csr_array | None,
                     k: int) -> tuple[np.ndarray, np.ndarray, sp.csr_array] | None:
    """The columns r_i, coefficients c_i and leading block A_f = A[:, :k] if every equality
    row i has exactly one entry among the trailing variables (from ``k`` on), in a column
    of its own that no cone and no off-diagonal entry of P touches and P weighs
    positively; else None."""
    tail = sp.csr_array(A[:, k:])
    m = A.shape[0]
    if tail.nnz != m or not np.all(np.diff(tail.indptr) == 1):
        return None
    cols = tail.indices + k
    if np.unique(cols).size != m:
        return None
    if P is None or sp.csc_array(G)[:, cols].nnz:
        return None
    P = sp.csr_array(P)
    p_cols = sp.csc_array(P)[:, cols]
    diag = P.diagonal()[cols]
    if p_cols.nnz != m or not np.all(diag > 0):
        return None
    return cols, tail.data.astype(float), sp.csr_array(A[:, :k])


def _direction(cones: _Cones, sc: _Scaling, kkt: _KKT, residual: tuple, rc: np.ndarray):
    """The Newton direction for the residuals (r_x, r_y, r_z) and the complementarity
    target ``λ ∘ (W Δz + W⁻¹ Δs) = rc``: Δs = W(λ ⊘ rc) − W²Δz, and
    G Δx − W²Δz = −r_z − W(λ ⊘ rc)."""
    rx, ry, rz = residual
    t = sc.apply(cones.divide(sc.lam, rc))
    dx, dy, dz = kkt.solve(-rx, -ry, -rz - t)
    ds = t - sc.apply(sc.apply(dz))
    return dx, dy, dz, ds


def solve(prob: ConeProblem, *, max_iter: int = 60, feastol: float = 1e-9,
          reltol: float = 1e-9) -> ConeResult:
    """Solve ``prob`` (see the module docstring).

    Stops when the residuals are at most ``feastol`` relative to the data and the
    duality gap sᵀz at most ``reltol`` relative to the objective (or ``reltol`` absolute
    below an objective of 1), or after ``max_iter`` iterations or once the residuals
    grow again (rounding); the iterate nearest to that rule is returned.
    """
    cones = _Cones(prob.n_linear, prob.soc_dims)
    G, h, q = prob.G, prob.h, prob.q
    if G.shape[0] != cones.size:
        msg = f"G has {G.shape[0]} rows; the cones need {cones.size}"
        raise ValueError(msg)
    A = prob.A
    b = prob.b if prob.b is not None else np.zeros(0)
    m_eq = 0 if A is None else A.shape[0]
    P = prob.P
    e = cones.identity()

    private = (None if m_eq == 0 else _private_columns(
        sp.csr_array(A), G, P, G.shape[1] if prob.n_dense is None else prob.n_dense))
    grams: dict = {}  # (G_b, G_bᵀG_b) of the cones formed densely, made once
    kkt = _KKT(prob, None, cones, private, grams)
    x, y, z = kkt.solve(-q, b if m_eq else np.zeros(0), h)
    s = cones.shifted_inside(-z)
    z = cones.shifted_inside(z)

    def residuals(x, y, s, z):
        rx = q + G.T @ z
        px = np.zeros_like(x) if P is None else P @ x
        rx = rx + px
        ry = np.zeros(0)
        if m_eq:
            rx = rx + A.T @ y
            ry = A @ x - b
        rz = G @ x + s - h
        return rx, ry, rz, px

    scale_x = max(1.0, float(np.linalg.norm(q)))
    scale_p = max(1.0, float(np.linalg.norm(np.concatenate([b, h]))))
    converged = False
    n_done = 0
    pobj = dobj = math.nan
    best = (math.inf, x, y, s, z, pobj, dobj)
    for it in range(1, max_iter + 1):
        n_done = it
        rx, ry, rz, px = residuals(x, y, s, z)
        gap = float(s @ z)
        pobj = 0.5 * float(x @ px) + float(q @ x)
        dobj = -0.5 * float(x @ px) - float(h @ z) - (float(b @ y) if m_eq else 0.0)
        pres = math.hypot(float(np.linalg.norm(ry)), float(np.linalg.norm(rz))) / scale_p
        dres = float(np.linalg.norm(rx)) / scale_x
        merit = max(pres / feastol, dres / feastol, gap / (reltol * max(1.0, abs(pobj))))
        if not math.isfinite(merit):
            break
        if merit < best[0]:
            best = (merit, x, y, s, z, pobj, dobj)
        if merit <= 1.0:
            converged = True
            break
        if merit > 1e6 * best[0] or not gap > 0:
            break  # rounding has taken over (the residuals grow again)
        mu = gap / cones.degree
        try:
            sc = _Scaling(cones, s, z)
            kkt = _KKT(prob, sc, cones, private, grams)
        except (np.linalg.LinAlgError, FloatingPointError, ValueError):
            break
        lam = sc.lam
        lam2 = cones.product(lam, lam)

        residual = (rx, ry, rz)
        _, _, dza, dsa = _direction(cones, sc, kkt, residual, -lam2)
        a_aff = min(1.0, cones.max_step(s, dsa), cones.max_step(z, dza))
        sigma = (max(float((s + a_aff * dsa) @ (z + a_aff * dza)), 0.0) / gap) ** 3
        cross = cones.product(sc.apply(dsa, inverse=True), sc.apply(dza))
        dx, dy, dz, ds = _direction(cones, sc, kkt, residual, -lam2 - cross + sigma * mu * e)
        alpha = min(1.0, _STEP * min(cones.max_step(s, ds), cones.max_step(z, dz)))
        if not (alpha > 0 and math.isfinite(alpha)):
            break
        x, y, s, z = x + alpha * dx, y + alpha * dy, s + alpha * ds, z + alpha * dz
    _, x, y, s, z, pobj, dobj = best
    return ConeResult(x=x, y=y, s=s, z=z, converged=converged, n_iter=n_done,
                      primal_objective=pobj, dual_objective=dobj)
