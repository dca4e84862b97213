"""Support identification and polishing for the TV problems.

Private helper of :mod:`seethrough.solvers.tv`.  With the ℓ1 (anisotropic)
norm of Eq. 16 the equality problem is a linear programme; its solution sits
on a face where a set Z of differences vanishes.  Cells joined by Z edges
form regions of one common value, so on that face ``f = P c`` (``P`` the
region indicator, one unknown per region) and the data reduce to the small
system ``(A P) c = b``.  Once ADMM's shrinkage has found Z, this system is
solved exactly (least squares / the KKT system of the face for the ball and
penalty variants), and the face's dual — signs of the non-zero differences
fixed, the rest of z corrected on Z by a graph-Laplacian solve — certifies
the result (see :mod:`seethrough.solvers._tv_certificate`).

With the ℓ2 (isotropic) norm the problem is a second-order cone programme
and has no vertices, but when its solution is piecewise constant (a map
that the rays determine exactly, typical of coordinated rays) it is again
``P c`` on the face of the cells whose whole gradient vanishes, and the same
least-squares solve gives it exactly.  The dual then has z = ∇f/|∇f| fixed
on the other cells and z free in the unit disc on the flat ones (FISTA from
ADMM's multiplier, then the Laplacian correction).  When the solution is not
piecewise constant the face's system is inconsistent or its objective no
better than ADMM's point, and the attempt stops there (a few ms).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numba
import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from seethrough.solvers._tv_certificate import Repairer
from seethrough.solvers._tv_dual import dual_field
from seethrough.solvers._tv_kernels import grad, grad_adjoint

# FISTA iterations for the face dual, started from ADMM's multiplier (measured: 20 certify 64²
# coordinated at ADMM iteration 20 in 0.063 s; 100 from z = 0 took 0.1 s, 5-10 delay it to 40-70).
_FISTA = 20
# ... run only when ADMM's own multiplier leaves the face's gap at most this (anisotropic
# faces; measured on 60 faces at 32²-256², equality / ball / penalty: the faces FISTA
# certified started at 0.41-0.62 (128² and 256² coordinated: 0.61-0.62), and above 0.9
# FISTA never moved the gap by more than 0.02).  The isotropic faces always take the
# first 20 steps (one certified from 0.56).
_FISTA_GO = 0.9
# The isotropic face's dual (unit discs instead of boxes) needs more: measured at 64²
# coordinated, 100 certify the first face (ADMM iteration 10, gap 3e-12); 50 certify at
# iteration 20; 20 leave gaps of 1e-3.
_FISTA_ISO = 100
_FISTA_ISO_CHECKS = (50, _FISTA_ISO)
_EARLY_CHECK_ROWS = 1024
"""Steps at which the isotropic face's field is tried, the first only with more rays than
``_EARLY_CHECK_ROWS`` (each step solves with the m × m Gram matrix, the check costs about
one pass over the grid's certificate): measured on the coordinated benchmark, interleaved,
128² (2,458 rays) 0.39-0.45 s against 0.62-0.71 s with the 100 alone; 64² (614 rays),
where the 50 do not certify, 0.041-0.044 s against 0.036-0.038 s."""
_ISO_GO_ON = 0.5
# ... and another 200 when the 100 leave the gap within 1 % but above tol (at the default
# tol = 1e-6 they reach 1e-4-1e-6 only: 64² coordinated reference problem, periodic /
# neumann, then certified at ADMM iteration 40 / 320 in 0.44 / 0.64 s against 1,150 /
# 1,280 iterations in 1.3 / 1.6 s).
_ISO_CLOSE = 1e-2
_FISTA_ISO_MORE = 200
# Isotropic faces with more regions than this fraction of the rays are not tried: a
# piecewise-constant optimum that the rays pin down has far fewer regions (9-50 for the
# benchmark maps against 614-9,830 rays), and the face's least-squares solve costs K³.
_ISO_MAX_REGIONS = 0.25
# Faces with more regions than this fraction of the rays are not tried when their
# least-squares solve (about m K² multiply-adds for BᵀB) exceeds _SMALL_FACE_WORK.
# Measured on the benchmark's instances (32²-128², random and coordinated rays, equality
# / ball / penalty, both norms): every face that certified had at most 0.40 m regions
# (most 0.01-0.08 m); the faces above 0.25 m, none of which certified, cost 4-128 ms
# of a 64² solve (8-23 %) and 0.2-2.2 s of a 128² ball or penalty.  A random-ray vertex
# has K = rank(A) regions, but ADMM's zero set does not reach it exactly (see
# ``_tv_metric_split``).  Small faces stay: at 32² their uncertified points still
# helped a coordinated penalty certify (1,820 iterations, against 2,000 and the cone
# stage without them).
_MAX_REGIONS = 0.5
_SMALL_FACE_WORK = 1e7
# The face's dense system A P has m × K entries: at most 2 GB of them (binds only above
# 256², where m ≤ 9,830 rays give at most 0.8 GB; at 512², K ≤ 6,357 regions).
_FACE_MAX_ENTRIES = 2.5e8


@functools.lru_cache(maxsize=8)
def _edge_ends(shape: tuple[int, int], periodic: bool) -> tuple[np.ndarray, np.ndarray,
                                                                 np.ndarray]:
    """For every edge (flat index into (2, ny, nx)): its two cells and whether it exists.

    Cached per grid (read-only arrays): a face is polished several times per solve."""
    ny, nx = shape
    n = ny * nx
    k = np.arange(n)
    iy, ix = np.divmod(k, nx)
    a_h = k
    b_h = iy * nx + (ix + 1) % nx
    a_v = k
    b_v = ((iy + 1) % ny) * nx + ix
    valid_h = (ix < nx - 1) | periodic
    valid_v = (iy < ny - 1) | periodic
    a = np.concatenate([a_h, a_v])
    b = np.concatenate([b_h, b_v])
    valid = np.concatenate([valid_h, valid_v]) & (a != b)
    for arr in (a, b, valid):
        arr.flags.writeable = False
    return a, b, valid


@numba.njit(cache=True, nogil=True)
def _root(parent, x):  # pragma: no cover - numba
    """The root of x's tree, halving the path on the way."""
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@numba.njit(cache=True, nogil=True)
def _component_labels(a, b, sel, zero_flat):  # pragma: no cover - numba
    """Components of the graph on n + 1 nodes (cells and a ground node n) with the edges
    (a[e], b[e]) where ``sel[e]`` and (k, n) for the zero cells k, by union-find.

    Components are numbered in the order of their smallest node, as
    ``scipy.sparse.csgraph.connected_components`` numbers them.
    """
    n = zero_flat.size
    parent = np.arange(n + 1)
    for e in range(a.size):
        if sel[e]:
            ra, rb = _root(parent, a[e]), _root(parent, b[e])
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
    for k in range(n):
        if zero_flat[k]:
            rk, rg = _root(parent, k), _root(parent, n)
            if rk != rg:
                parent[max(rk, rg)] = min(rk, rg)
    label = np.empty(n + 1, dtype=np.int64)
    of_root = np.full(n + 1, -1, dtype=np.int64)
    count = 0
    for k in range(n + 1):
        r = _root(parent, k)
        if of_root[r] < 0:
            of_root[r] = count
            count += 1
        label[k] = of_root[r]
    return label


def regions(shape: tuple[int, int], periodic: bool, zero_flat: np.ndarray,
            joined: np.ndarray) -> tuple[np.ndarray, int]:
    """Label the cells by the components of the graph of ``joined`` edges.

    Zero cells are tied to one ground node.  Returns ``(label, ground)``:
    ``label`` (n,) and the ground's label.  Union-find: 0.026 ms at 64² against
    0.19-0.32 ms for scipy's ``connected_components`` on a sparse graph of the same
    edges, which numbers the components the same way (a test): about 1 ms less per
    64² coordinated anisotropic solve (medians of 40, interleaved: 27.0 → 25.9 ms,
    and 22.6 → 21.8 ms with the edge ends cached for both).
    """
    a, b, valid = _edge_ends(shape, periodic)
    label = _component_labels(a, b, np.asarray(joined, dtype=bool).ravel() & valid,
                              np.asarray(zero_flat, dtype=bool).ravel())
    return label[:-1], int(label[-1])


def _indicator(lab_u: np.ndarray, free: np.ndarray) -> tuple[sp.csc_array, np.ndarray]:
    """Sparse (n_u, K) indicator of the free regions, and their labels."""
    ids = np.flatnonzero(free)
    col = np.full(free.size, -1, dtype=np.int64)
    col[ids] = np.arange(ids.size)
    cc = col[lab_u]
    rows = np.flatnonzero(cc >= 0)
    P = sp.csc_array((np.ones(rows.size), (rows, cc[rows])), shape=(lab_u.size, ids.size))
    return P, ids


def polish(s: Any, *, w: np.ndarray, z: np.ndarray, v: np.ndarray,
           best_objective: float = np.inf) -> dict | None:
    """Try a face: ADMM's zero differences, or (every other call) thresholded |D v|.

    Faces whose polished objective cannot beat ``best_objective`` are not
    certified (the certificate's Laplacian solves are the costly part).
    """
    count = s.__dict__.get("_polish_calls", 0)
    s._polish_calls = count + 1
    gv = np.abs(grad(v, s.periodic))
    if s.isotropic:
        # A face of the ℓ2 TV: cells whose whole gradient vanishes (both differences).
        gv = np.broadcast_to(np.hypot(gv[0], gv[1]), gv.shape)
        flat_w = (w[0] == 0) & (w[1] == 0)
        faces = [np.stack([flat_w, flat_w])]
    else:
        faces = [w == 0]
    top = float(gv.max(initial=0.0))
    if count % 2 == 1:
        faces += [gv <= 1e-3 * top, gv <= 1e-2 * top]
    best = None
    for joined in faces:
        out = _polish_face(s, joined=joined.ravel(), w=w, z=z, v=v,
                           best_objective=best_objective)
        if out is not None and (best is None or out["gap"] < best["gap"]):
            best = out
        if best is not None and best["gap"] <= s.tol:
            break
    return best


def _polish_face(s: Any, *, joined: np.ndarray, w: np.ndarray, z: np.ndarray,
                 v: np.ndarray, best_objective: float = np.inf) -> dict | None:
    """Solve the face identified by the zeros of ``w`` exactly; certify it.

    ``s`` is the solver state (``seethrough.solvers.tv._ADMM``); ``w`` the
    shrunk differences, ``z`` the TV multiplier field, ``v`` the data iterate.
    Returns ``None`` when the face gives no usable point.
    """
    shape, periodic, keep = s.shape, s.periodic, s.keep
    A, b = s.A_eff, s.b_eff
    label, ground = regions(shape, periodic, s.zero_flat, joined)
    lab_u = label[keep]
    nlab = max(int(label.max()), ground) + 1
    free = np.ones(nlab, dtype=bool)
    free[ground] = False
    present = np.zeros(nlab, dtype=bool)
    present[lab_u] = True
    free &= present
    v_u = v.ravel()[keep]
    # Signs of the differences that cross between regions (the linear part of TV on
    # the face); ADMM's own sign where its shrinkage kept the difference.
    sign_w = np.where(w != 0, np.sign(w), np.sign(grad(v, periodic)))
    sign_w.ravel()[joined] = 0.0
    scale_b = max(float(np.linalg.norm(b)), 1e-300)
    c = None
    for _ in range(10):  # nonneg: ground regions that come out negative, then re-solve
        P, ids = _indicator(lab_u, free)
        K = ids.size
        if K == 0 or K > A.shape[0]:
            return None  # more regions than rays: not a vertex, the face is not settled yet
        if K * A.shape[0] > _FACE_MAX_ENTRIES:
            return None
        if K > _MAX_REGIONS * A.shape[0] and K * K * A.shape[0] > _SMALL_FACE_WORK:
            return None
        if s.isotropic and K > _ISO_MAX_REGIONS * A.shape[0]:
            return None
        AP = A @ P
        B = np.asarray(AP.toarray()) if sp.issparse(AP) else np.asarray(AP)
        counts = np.asarray(P.sum(axis=0)).ravel()
        c0 = (P.T @ v_u) / counts
        try:
            cho = (np.linalg.cholesky(B.T @ B), True)
        except np.linalg.LinAlgError:
            return None  # regions the rays cannot tell apart: not a vertex
        if s.constraint == "equality":
            c = c0 + sla.cho_solve(cho, B.T @ (b - B @ c0))
            if np.linalg.norm(B @ c - b) > 1e-9 * scale_b:
                return None
        else:
            gvec = P.T @ grad_adjoint(sign_w, periodic).ravel()[keep]
            if s.constraint == "penalty":
                c = sla.cho_solve(cho, B.T @ b - gvec / s.mu)
            else:
                c_ls = sla.cho_solve(cho, B.T @ b)
                r_ls = float(np.linalg.norm(b - B @ c_ls))
                if r_ls > s.eps:
                    return None
                h = sla.cho_solve(cho, gvec)
                d = float(np.linalg.norm(B @ h))
                tau = math.sqrt(max(s.eps**2 - r_ls**2, 0.0)) / d if d > 0 else 0.0
                c = c_ls - tau * h
        if not s.nonneg:
            break
        cscale = float(np.abs(c).max(initial=0.0))
        neg = c < -1e-12 * cscale  # rounding-level negatives are clipped below, not grounded
        if not neg.any():
            c = np.maximum(c, 0.0)
            break
        free[ids[neg]] = False
    else:
        return None
    x_u = P @ c
    x = s.embed(x_u)
    if not s.feasible(x):
        return None
    obj = s.objective(x)
    if obj > best_objective * (1 + 1e-12) + 1e-300:
        return None  # no better than a point already held: nothing to certify

    # ---- dual of the face: signs fixed where the polished differences are non-zero
    gp = grad(x, periodic)
    flat = gp.ravel()
    _, _, valid = _edge_ends(shape, periodic)
    if s.isotropic:
        # z is g/|g| on the cells with a non-zero gradient, free (in the disc) elsewhere.
        # Gradients at rounding level count as zero: sub-regions of one region of the
        # optimum come out of the least-squares solve equal to ~1e-16, and fixing z to
        # the direction of that noise makes the face's dual infeasible (measured at 64²
        # coordinated: gap 0.85-0.9 on every face until the exact one was hit).
        mag = np.hypot(gp[0], gp[1])
        mag = np.where(mag <= 1e-10 * float(np.abs(x).max(initial=0.0)), 0.0, mag)
        moving = np.stack([mag == 0, mag == 0]).ravel()
        rep_edges = np.flatnonzero(moving & valid)
        nz = ~moving
        fixed = (gp / np.where(mag == 0, 1.0, mag)).ravel()
    else:
        rep_edges = np.flatnonzero((flat == 0) & valid)
        nz = flat != 0
        fixed = np.sign(flat)
    # The Laplacian of a face is factorised once and reused while the face recurs.
    cache = s.__dict__.setdefault("_repairers", {})
    key = hash(rep_edges.tobytes())
    rep = cache.get(key)
    if rep is None:
        rep = Repairer(shape, periodic, keep, rep_edges)
        if len(cache) > 8:
            cache.clear()
        cache[key] = rep
    lb, yy, zz = -math.inf, None, None
    # Starting fields on the free edges, tried until one certifies (the best bound is
    # kept): ADMM's multiplier; FISTA on the face's dual from it (the one that
    # certifies in the measured runs: gaps 0.41 / 2e-6 at 64² coordinated, 0.035 /
    # 1e-5 at 128² random).  (Dropped: z = 0, the smoothest flow, tried last; on about
    # 100 faces at 32²-128² it never certified and never beat the other two.)
    # Isotropic: FISTA goes on from its 20th step (to _FISTA_ISO in all) only when those
    # already bring the gap within _ISO_GO_ON (measured on the exact faces at 48²: 0.1-0.3
    # after 20 steps); a face whose point is far from optimal is not worth the longer run.
    gap_seen = [math.inf]

    def starts():
        if s.isotropic:
            z_in = z / np.maximum(np.hypot(z[0], z[1]), 1.0)
        else:
            z_in = np.clip(z, -1.0, 1.0)
        yield z_in.ravel()
        if _FISTA and (s.isotropic or gap_seen[0] <= _FISTA_GO):
            z_f = dual_field(s, x, n_iter=_FISTA, z0=z_in)[0]
            yield z_f.ravel()
            if s.isotropic and gap_seen[0] <= _ISO_GO_ON:
                # FISTA restarts here (as it always did after its first 20 steps; carrying
                # the momentum over measured the same at 64² and 128² coordinated) and
                # keeps it between the later checks.
                momentum: dict = {}
                done = _FISTA
                early = s.A_eff.shape[0] > _EARLY_CHECK_ROWS
                for target in _FISTA_ISO_CHECKS if early else (_FISTA_ISO,):
                    z_f = dual_field(s, x, n_iter=target - done, z0=z_f,
                                     momentum=momentum)[0]
                    done = target
                    yield z_f.ravel()
                if gap_seen[0] <= _ISO_CLOSE:
                    yield dual_field(s, x, n_iter=_FISTA_ISO_MORE, z0=z_f)[0].ravel()

    for start in starts():
        zc = start.copy()
        zc[nz] = fixed[nz]
        zc = zc.reshape(2, *shape)
        gtz = grad_adjoint(zc, periodic).ravel()[keep]
        rhs = P.T @ gtz
        if s.constraint == "penalty":
            y = s.mu * (b - B @ c)  # the face's KKT multiplier: Bᵀy = PᵀGᵀz
        else:
            y0 = s.fit.multiplier(gtz)
            if s.constraint == "ball":
                r = b - B @ c
                d = B.T @ r
                y0 = max(float(d @ rhs) / max(float(d @ d), 1e-300), 0.0) * r
            y = y0 + B @ sla.cho_solve(cho, rhs - B.T @ y0)  # least change: Bᵀy = rhs
        lb_i, yy_i = s.lower_bound(zc, y, x_u, repairer=rep, n_project=20, objective=obj)
        if lb_i > lb:
            lb, yy, zz = lb_i, yy_i, s._last_z
        gap_seen[0] = s.relative_gap(obj, lb)
        if gap_seen[0] <= s.tol:
            break
    gap = s.relative_gap(obj, lb)
    return {"x": x, "objective": obj, "lower_bound": lb, "y": yy, "z": zz, "regions": K,
            "gap": gap}
