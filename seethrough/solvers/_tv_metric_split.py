"""Second stage of the fast TV solver: ADMM with the data step exact in the metric of D.

Private helper of :mod:`seethrough.solvers.tv`.  For the anisotropic
equality (Eq. 17), ball and penalty problems and the isotropic penalty, with every
cell unknown and no bound, ``min TV(w)`` (+ ``(μ/2)‖Af − b‖²``) subject to ``w = D f`` (and
``A f = b`` or ``‖A f − b‖ ≤ eps``) is split into two blocks only:

* the f-step ``f = argmin ‖D f − g‖²`` over ``{A f = b}`` (``g = w − u``) is
  solved exactly.  Its optimality conditions ``DᵀD f + Aᵀλ = Dᵀg``,
  ``A f = b`` give, with ``L = DᵀD`` (diagonal in the FFT / DCT basis, null
  space the constants), ``f = L⁺(Dᵀg − Aᵀλ) + c·1`` where ``ℓᵀλ = 0``
  (``ℓ = A 1``, the row sums) and ``(A L⁺ Aᵀ) λ = A L⁺ Dᵀg − b + c ℓ``; the
  m × m matrix ``M = A L⁺ Aᵀ`` is formed and factored once.  For the
  penalty, ``A f − b = (ρ/μ) λ``: the same with ``M + (ρ/μ) I`` (ρ is held
  fixed in this stage, so the factor is made once); for the ball, the same
  with the shift δ at which ‖A f − b‖ = eps (a scalar search on M's
  eigendecomposition, :class:`BallMetricProjector`);
* the w-step is the TV prox (soft thresholding, or its group form for the isotropic
  norm), with over-relaxation.

The first stage (:meth:`seethrough.solvers.tv._ADMM.run`) splits the data
set off as well (``v = f``), which keeps its f-step an FFT solve and its
setup a sparse Gram matrix, and identifies the LP vertex of coordinated rays
within 10-20 iterations.  With random rays the optimum is a vertex with as
many regions as A has independent rows (measured at 64² with 614 random rays:
595 regions, rank 595, 3,173 non-zero differences of 8,192), which that
splitting approaches slowly: 3,000 iterations left the objective 3.7e-4 above
the optimum.  This stage reached 1e-4 in 600-700 iterations, and certifies
the 1e-4 gap in 1,100-1,320 on the same problems with the bound from a
weighted average of its multiplier (the last multiplier's bound lags: 1.1e-4
against 2.7e-5 after 3,000 iterations); with ``_PROJECTIONS`` projections in
its certificate, in 1,040-1,110.  On noisy data (σ₀ = 0.1, μ = 1/σ₀²)
the anisotropic penalty certified in 330-1,080 iterations at 32² and 64²,
where the first stage took 2,100-3,000, and the ball in 230-740 against
710-1,320.  Forming M costs ``nnz(A) · m``
multiply-adds, so the stage is used only up to ``_MAX_WORK``.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np
import pandas as pd
import scipy.linalg as sla
import scipy.sparse as sp

from seethrough.solvers._tv_data import GramSolver
from seethrough.solvers._tv_kernels import LaplacianSolver, adjoint_into, fused_w_step, grad

_MAX_WORK = 3e8
"""Largest ``nnz(A) · m`` for which M is formed for the equality and the ball (64² at 15 %:
2.4e7-3.4e7).  At 128² (1.1e9) forming and factoring M takes 2 s and the ball's
eigendecomposition 4 s, while the first stage certifies random equality data at 50-120
iterations (about 1 s) and the ball in 1,800-1,900 (8.6-9.3 s; with this stage: 12.7 s)."""
_MAX_WORK_PENALTY = 2e9
"""... and for the penalty, which the first stage does not certify within 3,000 iterations
at 128² (16-18 s); this stage did in 580-640 (7.6-8.1 s, of which 1.9-2.0 s setup)."""
_PIVOT_RTOL = 1e-12  # smallest squared pivot of M's factor, relative to the largest
_CHUNK = 32
"""Rays whose L⁺ aᵢ are held at once while M is formed (their transforms stay in cache:
measured, forming M took 32-33 ms against 70-77 ms with 256 at 64², 835-878 ms against
1,135-1,183 ms at 128², 2.5-2.7 ms against 4.4-4.6 ms at 32²; the same bits, each row's
sum being the same whatever the chunk)."""
_RELAX = 1.9  # measured at 64² random: 1,100-1,320 iterations against 1,210-1,550 at 1.6
_CHECK_EVERY = 10
_PROJECTIONS = 10
"""Projections of the certificate (:func:`seethrough.solvers._tv_certificate.certify`) for
the averaged multiplier, the one whose bound certifies (measured at 64² random: the last
multiplier's bound improved on it at 1 of 346 checks).  Measured at tol 1e-4 against none:
64² random equality certified in 1,040-1,110 iterations against 1,200-1,320 (5 and 20
projections: within 20 of 10), the ball in 410 against 540, 32² random equality in
1,320-1,640 against 2,040-2,180."""
_ETA = 2.0
"""Averaging weight (η + 1)/(k + η) (measured at 64² random: η = 2 certified in 1,210-1,550
iterations at relaxation 1.6, η = 1 and 4 in 1,250-1,700, the average restarted at powers of
two in 1,500-1,850)."""
_RHO = 10.0
"""ρ times the map's amplitude (measured at 64² random: 10-20 certified first; 5 and 40 took
up to 1.3-1.7 times as many iterations).  The isotropic norm is given this stage for the
penalty only, up to ``_MAX_WORK``.  Measured at tol 1e-4 on the noisy benchmark's data
(σ₀ = 0.1, μ = 1/σ₀², two draws, second of two runs): isotropic penalty at 64² 230-470
iterations against 450-820, 0.36-0.55 s against 0.37-0.64 s; at 32² 220-320 against
300-490, 0.10-0.19 s against 0.10-0.20 s; at 128² 320-560 against 820-930 but 4.3-5.7 s
against 4.1-4.7 s (the setup), so not there.  With μ = 1e6 on 201 noisy repeated rays
(16², ``tv_random_problems`` seed 4093491831) the first stage ended at max_iter = 5,000 with
its objective 1.6e-3 above cvxpy's; this stage certified 1e-4 in 400 iterations.  Isotropic
equality at 64² random took 260-480 iterations after the first stage's 100, against 390-740
for the first stage alone, but 0.33-0.53 s against 0.22-0.47 s; the isotropic ball 180-550
against 240-750, 0.09-0.63 s against 0.08-0.54 s (slower on 6 of 8)."""


_SPARSE_CHECKS = 0.1
"""Fraction of the iterations so far, per unit of (gap / tol − 1), between certificates far
from the tolerance (see :func:`next_certificate`)."""
_MAX_STRIDE = 0.25  # ... at most this fraction of the iterations so far


def next_certificate(it: int, gap: float, tol: float, every: int) -> int:
    """The iteration at which to compute the next certificate, after one at ``it`` whose
    certified relative gap was ``gap``.

    Every ``every`` iterations near the tolerance; far from it, after about
    ``0.1 · it · (gap/tol − 1)`` iterations (a multiple of ``every``), at most
    ``it / 4``.  The bound that certifies here is the averaged multiplier's,
    which rises smoothly (the gap falls about like 1/k), so sparser
    certificates move where a run stops by at most a stride; they were a
    quarter to a third of the iterations' work at 64² (measured at 64² random
    rays: 110-122 certificates became 19-30, with the same certifying
    iteration on all three draws).  The first stage keeps certificates every
    10 iterations: its bound comes from the last multiplier and jumps about
    (a 16² random problem that it certified at iteration 3,780 was still at a
    gap of 1.6e-4 at 5,000 with this schedule).  A gap that is not finite
    keeps the stride ``every``.
    """
    ratio = gap / tol
    if not math.isfinite(ratio) or ratio <= 1.0:
        return it + every
    stride = min(_SPARSE_CHECKS * (ratio - 1.0), _MAX_STRIDE) * it
    return it + max(every, int(stride) // every * every)


def work(A: sp.csr_array) -> float:
    """Multiply-adds to form ``M = A L⁺ Aᵀ``."""
    return float(A.nnz) * A.shape[0]


class _MetricStep:
    """What both f-steps share: A, Aᵀ, the row sums ℓ = A 1 and ``M = A L⁺ Aᵀ``."""

    def __init__(self, A: sp.csr_array, b: np.ndarray, lap: LaplacianSolver) -> None:
        self.A, self.b, self.lap = A, b, lap
        self.AT = sp.csr_array(A.T)
        self.shape = lap.shape
        self._div = np.empty(self.shape)
        self.ell = A @ np.ones(A.shape[1])

    def _metric_matrix(self) -> np.ndarray:
        """``M = A L⁺ Aᵀ`` (Fortran order)."""
        A, m = self.A, self.A.shape[0]
        M = np.empty((m, m))
        for start in range(0, m, _CHUNK):
            stop = min(start + _CHUNK, m)
            rays = A[start:stop].toarray().reshape(stop - start, *self.shape)
            # Rows of M: (L⁺aᵢ)ᵀ Aᵀ, dense times sparse (measured 2.5× faster than
            # A times the dense block at 64²).
            M[start:stop] = self.lap.pinv(rays).reshape(stop - start, -1) @ self.AT
        return np.asfortranarray(0.5 * (M + M.T))

    def _unconstrained(self, g: np.ndarray, periodic: bool) -> np.ndarray:
        """``L⁺ Dᵀ g``: the minimiser of ‖D f − g‖² with mean 0."""
        adjoint_into(g, periodic, self._div)
        return self.lap.pinv(self._div)

    def _corrected(self, vq: np.ndarray, lam: np.ndarray, c: float) -> np.ndarray:
        """``f = vq − L⁺ Aᵀ λ + c·1``."""
        return vq - self.lap.pinv((self.AT @ lam).reshape(self.shape)) + c


class MetricProjector(_MetricStep):
    """``f = argmin ‖D f − g‖²`` over ``{A f = b}`` on the full grid (see the module);
    with ``shift`` = ρ/μ the penalty's step (``A f − b = shift · λ``).

    Raises ``numpy.linalg.LinAlgError`` when ``M + shift · I`` is not positive
    definite (some ``Aᵀλ`` constant, which ``L⁺`` does not see).
    """

    def __init__(self, A: sp.csr_array, b: np.ndarray, lap: LaplacianSolver, *,
                 shift: float = 0.0) -> None:
        super().__init__(A, b, lap)
        self.shift = shift
        M = self._metric_matrix()
        M[np.diag_indices(M.shape[0])] += shift
        U, info = sla.lapack.dpotrf(M, lower=0, overwrite_a=1, clean=1)
        if info != 0:
            msg = f"A L⁺ Aᵀ is not positive definite (dpotrf {info})"
            raise np.linalg.LinAlgError(msg)
        d = np.abs(np.diag(U))
        if d.size and not d.min() ** 2 > _PIVOT_RTOL * d.max() ** 2:
            # Positive only by rounding: some Aᵀλ is (nearly) constant.
            msg = "A L⁺ Aᵀ is singular to working precision"
            raise np.linalg.LinAlgError(msg)
        U = np.asfortranarray(U)
        self.gram = GramSolver(U, self._matvec)
        self.m_ell = sla.cho_solve((U, False), self.ell)
        self.ell_m_ell = float(self.ell @ self.m_ell)
        if not self.ell_m_ell > 0:
            msg = "ℓᵀ M⁻¹ ℓ is not positive"
            raise np.linalg.LinAlgError(msg)

    def _matvec(self, h: np.ndarray) -> np.ndarray:
        return self.A @ self.lap.pinv((self.AT @ h).reshape(self.shape)).ravel() + self.shift * h

    def project(self, g: np.ndarray, periodic: bool) -> np.ndarray:
        """The f-step for the difference field ``g`` (2, ny, nx)."""
        vq = self._unconstrained(g, periodic)
        h = self.gram.solve(self.A @ vq.ravel() - self.b)
        c = -float(self.ell @ h) / self.ell_m_ell
        return self._corrected(vq, h + c * self.m_ell, c)


class BallMetricProjector(_MetricStep):
    """``f = argmin ‖D f − g‖²`` over ``{‖A f − b‖ ≤ eps}`` on the full grid.

    When the nearest unconstrained minimiser ``L⁺Dᵀg + c·1`` (c the best
    constant) is outside the ball, the minimiser has ``A f − b = δ λ`` for the
    δ > 0 at which that residual has norm eps: the penalty step with shift δ.
    M's eigendecomposition ``Q Λ Qᵀ`` (made once) turns the residual into a
    function of δ on m numbers (:func:`ball_shift`), so each step costs two
    products with Q.
    """

    def __init__(self, A: sp.csr_array, b: np.ndarray, lap: LaplacianSolver, *,
                 eps: float) -> None:
        super().__init__(A, b, lap)
        self.ell2 = float(self.ell @ self.ell)
        if not self.ell2 > 0:
            msg = "no ray meets the grid"
            raise np.linalg.LinAlgError(msg)
        lam, Q = sla.eigh(self._metric_matrix(), overwrite_a=True, check_finite=False)
        self.eig = np.maximum(lam, 0.0)  # M is positive semi-definite: rounding below 0
        self.Q = Q
        self.QT = np.ascontiguousarray(Q.T)
        self.ell_hat = self.QT @ self.ell
        self.eps = eps
        self.delta = 1.0  # the last step's shift: the next search starts there

    def project(self, g: np.ndarray, periodic: bool) -> np.ndarray:
        """The f-step for the difference field ``g`` (2, ny, nx)."""
        vq = self._unconstrained(g, periodic)
        r = self.A @ vq.ravel() - self.b
        c0 = -float(self.ell @ r) / self.ell2
        if float(np.linalg.norm(r + c0 * self.ell)) <= self.eps:
            return vq + c0
        rh = self.QT @ r
        self.delta, c = ball_shift(self.eig, rh, self.ell_hat, self.eps, self.delta)
        return self._corrected(vq, self.Q @ ((rh + c * self.ell_hat) / (self.eig + self.delta)),
                               c)


@numba.njit(cache=True, nogil=True)
def _ball_residual(eig, rh, lh, delta):  # pragma: no cover - compiled
    """``(‖A f − b‖, c)`` of the shifted step in M's eigenbasis (see BallMetricProjector;
    with ``lh`` = 0, no constant: c = 0, as in :class:`NonnegMetricStep`)."""
    s1 = 0.0
    s2 = 0.0
    for i in range(eig.size):
        d = 1.0 / (eig[i] + delta)
        s1 += d * lh[i] * rh[i]
        s2 += d * lh[i] * lh[i]
    c = -s1 / s2 if s2 > 0.0 else 0.0
    acc = 0.0
    for i in range(eig.size):
        t = delta / (eig[i] + delta) * (rh[i] + c * lh[i])
        acc += t * t
    return math.sqrt(acc), c


@numba.njit(cache=True, nogil=True)
def ball_shift(eig, rh, lh, eps, delta0):  # pragma: no cover - compiled
    """The shift δ > 0 with residual norm eps, and its constant c.

    The residual grows with δ (from the least residual at δ → 0 to that of the
    unconstrained step at δ → ∞): bracketed from ``delta0`` by factors of 4,
    then regula falsi (Illinois) on log δ to 1e-13 relative.
    """
    lo = delta0
    r_lo, c = _ball_residual(eig, rh, lh, lo)
    hi, r_hi = lo, r_lo
    if r_lo < eps:
        for _ in range(400):
            hi *= 4.0
            r_hi, c = _ball_residual(eig, rh, lh, hi)
            if r_hi >= eps:
                break
    else:
        for _ in range(400):
            lo /= 4.0
            r_lo, c = _ball_residual(eig, rh, lh, lo)
            if r_lo < eps:
                break
        if r_lo >= eps:
            return lo, c  # no δ reaches eps: the ball is below the least residual
    a, b = math.log(lo), math.log(hi)
    fa, fb = r_lo - eps, r_hi - eps
    t, side = b, 0
    for _ in range(200):
        t = (a * fb - b * fa) / (fb - fa) if fb != fa else 0.5 * (a + b)
        r_t, c = _ball_residual(eig, rh, lh, math.exp(t))
        ft = r_t - eps
        if abs(ft) <= 1e-13 * eps or b - a <= 1e-15 * max(abs(b), 1.0):
            break
        if ft * fb > 0:
            b, fb = t, ft
            if side == -1:
                fa *= 0.5
            side = -1
        else:
            a, fa = t, ft
            if side == 1:
                fb *= 0.5
            side = 1
    return math.exp(t), c


def available(s: Any) -> bool:
    """Whether the solver state ``s`` (``tv._ADMM``) admits this stage."""
    if s.nonneg or s.keep.size != s.n or s.A_eff.shape[0] == 0:
        return False
    if s.isotropic and s.constraint != "penalty":
        return False
    cap = _MAX_WORK_PENALTY if s.constraint == "penalty" and not s.isotropic else _MAX_WORK
    if work(s.A_eff) > cap:
        return False
    if s.constraint == "equality":
        return getattr(s.proj, "gram", None) is not None
    return bool(getattr(s.fit, "direct", False))  # ball, penalty


def run_metric_split(s: Any, first: dict, *, max_iter: int, callback) -> dict:
    """ADMM of this module from the result ``first`` of the first stage, whose
    point ``first["x"]`` is feasible (the caller's condition).

    Returns a result dict like ``tv._ADMM.run`` (iterations counted from 1);
    the best point and bound of ``first`` are kept.  Raises
    ``numpy.linalg.LinAlgError`` when the stage cannot be set up.
    """
    periodic, iso = s.periodic, s.isotropic
    f = first["x"]
    best = best_from(s, first)
    rho = _RHO / max(float(np.abs(f).max(initial=0.0)), 1e-12)
    if s.constraint == "ball":
        proj = BallMetricProjector(s.A_eff, s.b_eff, s.lap, eps=s.eps)
    else:
        # Penalty: the data term (μ/2)‖Af − b‖² enters the f-step as the shift ρ/μ of M.
        shift = rho / s.mu if s.constraint == "penalty" else 0.0
        proj = MetricProjector(s.A_eff, s.b_eff, s.lap, shift=shift)
    w = grad(f, periodic)
    z0 = first["z"]
    u = (np.clip(z0, -1.0, 1.0) / rho) if z0 is not None else np.zeros_like(w)
    z_avg = np.zeros_like(w)
    no_lam = np.zeros(s.shape)
    scratch, div, dw = np.empty(s.shape), np.empty(s.shape), np.empty_like(w)
    hist = new_history()
    converged, breakdown, next_polish, it = best["gap"] <= s.tol, None, 0, 0
    next_check = 0
    for it in range(1, (0 if converged else max_iter) + 1):
        f = proj.project(w - u, periodic)
        # w ← shrink(relaxed D f + u), u ← its remainder, dw = the change of w: one sweep.
        s_gw, tv_f, _ = fused_w_step(f, w, u, no_lam, no_lam, scratch, dw, 1.0 / rho,
                                     _RELAX, periodic, iso)
        adjoint_into(dw, periodic, div)
        r_pri = math.sqrt(s_gw)
        r_dual = rho * float(np.linalg.norm(div))
        if not math.isfinite(r_pri + r_dual):
            breakdown = it
            it -= 1
            break
        _average(z_avg, rho * u, it)
        _record(hist, it, tv_f + s.data_term(f.ravel()), r_pri, r_dual, rho)
        gap_now = math.nan
        if it % _CHECK_EVERY == 0 and it >= min(next_polish, next_check) or it == max_iter:
            do_polish = it >= next_polish
            if do_polish:
                # Faces of random rays rarely settle before the bound certifies: try
                # one at doubling intervals only.
                next_polish = it + max(_CHECK_EVERY, it)
            s._check(best, v=f, z=rho * u, lam_v=no_lam, w=w, do_polish=do_polish)
            if best["gap"] > s.tol:
                s._check(best, v=f, z=z_avg, lam_v=no_lam, w=w, do_polish=False,
                         n_project=_PROJECTIONS)
            gap_now = best["gap"]
            converged = best["gap"] <= s.tol
            next_check = next_certificate(it, best["gap"], s.tol, _CHECK_EVERY)
        hist["gap"].append(gap_now)
        if callback is not None:
            callback(it, f.copy())
        if converged:
            break
    return stage_result(s, first, best, n_iter=it, converged=converged, hist=hist,
                        rho=rho, breakdown=breakdown, stage="metric split")


def _average(avg: np.ndarray, value: np.ndarray, it: int) -> None:
    """Polynomial-decay average, in place (weights growing like k², Shamir & Zhang 2013):
    early multipliers are far off and weigh little."""
    gamma = (_ETA + 1.0) / (it + _ETA)
    avg *= 1.0 - gamma
    avg += gamma * value


def _record(hist: dict, it: int, objective: float, r_pri: float, r_dual: float,
            rho: float) -> None:
    """One iteration's row of a stage's history (its gap is appended after the check)."""
    for key, value in (("iteration", it), ("objective", objective),
                       ("primal_residual", r_pri), ("dual_residual", r_dual), ("rho", rho)):
        hist[key].append(value)


def new_history() -> dict[str, list]:
    """The empty columns of a stage's history (one row per iteration)."""
    return {k: [] for k in ("iteration", "objective", "primal_residual", "dual_residual",
                            "rho", "gap")}


def best_from(s: Any, first: dict) -> dict:
    """A stage's best point and bound to start from: the earlier result ``first``'s (its
    point counts only when finite and feasible)."""
    x = first["x"]
    held = bool(np.isfinite(x).all() and s.feasible(x))
    best = {"x": x, "obj": s.objective(x) if held else math.inf, "lb": first["lower_bound"],
            "polished": first["info"]["polished"], "y": first["y_scaled"], "z": first["z"]}
    best["gap"] = s.relative_gap(best["obj"], best["lb"]) if held else math.inf
    return best


def stage_result(s: Any, first: dict, best: dict, *, n_iter: int, converged: bool,
                 hist: dict, **info: Any) -> dict:
    """A stage's result dict, like ``tv._ADMM.run``'s, from its best point and bound."""
    x = best["x"]
    out_info = dict(first["info"])
    lower, y_out = s.reported_bound(best["lb"], best["y"])
    out_info.update(gap=best["gap"], lower_bound=lower,
                    residual=s.data_residual(x.ravel()[s.keep]) * s.a_scale,
                    polished=best["polished"], y=y_out, **info)
    return {"x": x, "objective": s.objective(x), "n_iter": n_iter, "converged": converged,
            "gap": best["gap"], "history": pd.DataFrame(hist), "info": out_info,
            "z": best.get("z"), "y_scaled": best["y"], "lower_bound": best["lb"]}


_CERTIFY_PROJECTIONS = 10


def certified_stage(s: Any, first: dict, f_u: np.ndarray, z: np.ndarray, y: np.ndarray, *,
                    stage: str, **info: Any) -> dict | None:
    """A stage's result from another solver's point ``f_u`` (unknown cells) and dual pair.

    Nothing is taken on trust: the point is made feasible by the solver's own projector
    (``s.primal_candidate``) and the pair (``z`` (2, ny, nx), ``y`` on the scaled rays)
    goes through its certificate (``s.lower_bound``), like an ADMM multiplier.  The
    result holds the better of ``first``'s point and bound and these (no iterations;
    ``info["stage"]`` is ``stage``); None when the point is not finite and feasible.
    """
    x = s.primal_candidate(s.embed(np.asarray(f_u, dtype=float)))
    if not (np.isfinite(x).all() and s.feasible(x)):
        return None
    best = best_from(s, first)
    obj = s.objective(x)
    lb, yy = s.lower_bound(z, y, x.ravel()[s.keep], n_project=_CERTIFY_PROJECTIONS,
                           objective=obj)
    s._update_best(best, x, obj, lb, yy, polished=False, z=s._last_z)
    hist = new_history()
    return stage_result(s, first, best, n_iter=0, converged=best["gap"] <= s.tol, hist=hist,
                        stage=stage, **info)


# ----------------------------------------------------------------------------- f >= 0
_KAPPA = 1.0
"""σ/ρ of the bound split ``p = f`` in :func:`run_nonneg_split` (measured at 64² random,
equality and a tight ball: 0.3, 1 and 3 reached 1e-4 of the optimum in 250-300 resp.
510-570 iterations, 1 the fewest)."""


def available_nonneg(s: Any) -> bool:
    """Whether :func:`run_nonneg_split` applies to the solver state ``s`` (``tv._ADMM``)."""
    # Unlike the stage above, for either norm (measured at 64², isotropic, f ≥ 0: balls of
    # σ₀ = 0.01-0.1 certified in 390-930 iterations against 560-2,360 with p = f added to
    # the first stage; noiseless equality 5,000 both, 7.1 s against 13.1 s).
    if not s.nonneg or s.keep.size != s.n or s.A_eff.shape[0] == 0:
        return False
    if s.constraint not in ("equality", "ball") or work(s.A_eff) > _MAX_WORK:
        return False
    if s.constraint == "equality":
        return getattr(s.proj, "gram", None) is not None
    return bool(getattr(s.fit, "direct", False))


class NonnegMetricStep:
    """``f = argmin ‖D f − g‖² + κ ‖f − h‖²`` over ``{A f = b}`` or ``{‖A f − b‖ ≤ eps}``.

    With ``L = DᵀD + κ I`` (positive definite, diagonal in the FFT / DCT basis) the
    optimality conditions ``L f − Dᵀg − κh + Aᵀy = 0`` give ``f = f₀ − L⁻¹Aᵀy`` with
    ``f₀ = L⁻¹(Dᵀg + κh)`` and ``y = M⁻¹(A f₀ − b)`` (equality, ``M = A L⁻¹ Aᵀ``
    factored once) or ``y = (A f − b)/δ``, ``A f − b = δ (M + δ I)⁻¹(A f₀ − b)`` with the
    δ > 0 that puts the residual on the sphere of radius eps (ball, from M's
    eigendecomposition, made once; :func:`ball_shift` without a constant).  ``y`` (the
    step's data multiplier) is kept.
    """

    def __init__(self, A: sp.csr_array, b: np.ndarray, lap: LaplacianSolver, *,
                 kappa: float, eps: float | None) -> None:
        self.A, self.b, self.lap, self.kappa, self.eps = A, b, lap, kappa, eps
        self.AT = sp.csr_array(A.T)
        self.shape = lap.shape
        self._div = np.empty(self.shape)
        m = A.shape[0]
        M = np.empty((m, m))
        for start in range(0, m, _CHUNK):
            stop = min(start + _CHUNK, m)
            rays = A[start:stop].toarray().reshape(stop - start, *self.shape)
            M[start:stop] = self.lap.solve(rays, 1.0, kappa).reshape(stop - start, -1) @ self.AT
        M = np.asfortranarray(0.5 * (M + M.T))
        self.y = np.zeros(m)
        if eps is None:
            U, info = sla.lapack.dpotrf(M, lower=0, overwrite_a=1, clean=1)
            d = np.abs(np.diag(U))
            if info != 0 or (d.size and not d.min() ** 2 > _PIVOT_RTOL * d.max() ** 2):
                msg = f"A L⁻¹ Aᵀ is not positive definite to working precision (dpotrf {info})"
                raise np.linalg.LinAlgError(msg)
            self.gram = GramSolver(np.asfortranarray(U), self._matvec)
        else:
            lam, Q = sla.eigh(M, overwrite_a=True, check_finite=False)
            self.eig = np.maximum(lam, 0.0)
            self.Q, self.QT = Q, np.ascontiguousarray(Q.T)
            self._no_ell = np.zeros(m)
            self.delta = 1.0  # the last step's shift: the next search starts there

    def _matvec(self, h: np.ndarray) -> np.ndarray:
        return self.A @ self.lap.solve((self.AT @ h).reshape(self.shape), 1.0,
                                       self.kappa).ravel()

    def project(self, g: np.ndarray, h: np.ndarray, periodic: bool) -> np.ndarray:
        """The f-step for the difference field ``g`` (2, ny, nx) and the bound's ``h``."""
        adjoint_into(g, periodic, self._div)
        self._div += self.kappa * h
        f0 = self.lap.solve(self._div, 1.0, self.kappa)
        r0 = self.A @ f0.ravel() - self.b
        if self.eps is None:
            y = self.gram.solve(r0)
        elif float(np.linalg.norm(r0)) <= self.eps:
            self.y = np.zeros_like(r0)
            return f0
        else:
            rh = self.QT @ r0
            self.delta, _ = ball_shift(self.eig, rh, self._no_ell, self.eps, self.delta)
            y = self.Q @ (rh / (self.eig + self.delta))
        self.y = y
        return f0 - self.lap.solve((self.AT @ y).reshape(self.shape), 1.0, self.kappa)


def run_nonneg_split(s: Any, first: dict, *, max_iter: int, callback,
                     ask_infeasible: Any = None, ask_after: int = 0) -> dict:
    """ADMM for f ≥ 0 (equality or ball, either norm, every cell unknown) from the result
    ``first`` of the relaxation: the blocks are f (with the data set, exactly:
    :class:`NonnegMetricStep`) and (w, p) with ``w = D f`` (the TV prox) and
    ``p = f`` (clipping at 0), both over-relaxed.

    At a fixed point ``Dᵀz + σ u_p + Aᵀ(ρ y) = 0`` with ``z = ρ u`` and ``y`` the f-step's
    data multiplier, so ``(z, −ρ y)`` is a dual pair whose field residual
    ``Dᵀz − Aᵀ(−ρy) = −σ u_p`` is the bound's multiplier (≥ 0 where p = 0); it is
    certified as in the first stage (:meth:`tv._ADMM.lower_bound`), for the last pair
    and for the polynomial-decay average of the pairs.  With no feasible point after
    ``ask_after`` iterations in all, ``ask_infeasible()`` is asked once whether there is
    one (a reason why not, or "" / None); a reason stops the stage.

    Measured at 64² with 15 % rays, f ≥ 0, tol = 1e-4, two draws each (iterations in
    all, against the first stage's ADMM with the split ``p = f`` added): random rays,
    noiseless equality 450-750 (480-880), balls of σ₀ = 0.01 1,100-1,430 (5,000,
    max_iter), 0.0316 930-970 (4,540-5,000), 0.1 500-700 (1,620-1,830), 0.316 480-530
    (870-980), 1.0 700-760 (500); coordinated rays, balls of σ₀ = 0.01-0.316
    360-1,760 (740-3,410), 1.0 360-540 (450-510).  Solve times fell in proportion
    (σ₀ = 0.01 random: 2.4-4.4 s against 11.7-12.1 s on a slow day).
    """
    periodic, iso = s.periodic, s.isotropic
    f = first["x"]
    best = best_from(s, first)
    rho = _RHO / max(float(np.abs(f).max(initial=0.0)), 1e-12)
    sigma = _KAPPA * rho
    proj = NonnegMetricStep(s.A_eff, s.b_eff, s.lap, kappa=_KAPPA,
                            eps=s.eps if s.constraint == "ball" else None)
    w = grad(f, periodic)
    p = np.maximum(f, 0.0)
    u = np.zeros_like(w)
    up = np.zeros_like(f)
    z_avg = np.zeros_like(w)
    y_avg = np.zeros(s.A_eff.shape[0])
    no_lam = np.zeros(s.shape)
    scratch, div, dw = np.empty(s.shape), np.empty(s.shape), np.empty_like(w)
    hist = new_history()
    converged, breakdown, it, next_check = best["gap"] <= s.tol, None, 0, 0
    n_before, infeasible = first["n_iter"], None
    for it in range(1, (0 if converged else max_iter) + 1):
        f = proj.project(w - u, p - up, periodic)
        y = -rho * proj.y
        s_gw, tv_f, _ = fused_w_step(f, w, u, no_lam, no_lam, scratch, dw, 1.0 / rho,
                                     _RELAX, periodic, iso)
        fr = _RELAX * f + (1.0 - _RELAX) * p
        p_old = p
        p = np.maximum(fr + up, 0.0)
        up += fr - p
        adjoint_into(dw, periodic, div)
        r_pri = math.sqrt(s_gw + float(np.sum((f - p) ** 2)))
        r_dual = float(np.linalg.norm(rho * div + sigma * (p - p_old)))
        if not math.isfinite(r_pri + r_dual):
            breakdown = it
            it -= 1
            break
        _average(z_avg, rho * u, it)
        _average(y_avg, y, it)
        _record(hist, it, tv_f, r_pri, r_dual, rho)
        gap_now = math.nan
        if it % _CHECK_EVERY == 0 and it >= next_check or it == max_iter:
            x = s.primal_candidate(p)
            if s.feasible(x):
                obj = s.objective(x)
                x_u = x.ravel()[s.keep]
                for zz, yy, k in ((rho * u, y, 0), (z_avg, y_avg, _PROJECTIONS)):
                    lb, y_c = s.lower_bound(zz, yy, x_u, n_project=k, objective=obj)
                    s._update_best(best, x, obj, lb, y_c, polished=False, z=s._last_z)
            gap_now = best["gap"]
            converged = best["gap"] <= s.tol
            next_check = next_certificate(it, best["gap"], s.tol, _CHECK_EVERY)
            if (not math.isfinite(best["obj"]) and ask_infeasible is not None
                    and infeasible is None and it + n_before >= ask_after):
                infeasible = ask_infeasible() or ""
        hist["gap"].append(gap_now)
        if callback is not None:
            callback(it, f.copy())
        if converged or infeasible:
            break
    return stage_result(s, first, best, n_iter=it, converged=converged, hist=hist,
                        rho=rho, breakdown=breakdown, stage="nonneg metric split",
                        infeasible=infeasible or None)
