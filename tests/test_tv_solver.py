"""The fast TV solver against the cvxpy optima (reference/ and fresh instances)."""

from __future__ import annotations

import importlib
import warnings

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from seethrough import ConvergenceWarning, Grid
from seethrough.solution import INFEASIBLE, MAX_ITER, OPTIMAL, USABLE_STATUSES
from seethrough.solvers import tv

formulations = pytest.importorskip("formulations")
reference = pytest.importorskip("formulations.reference")

# Objective agreement demanded by the issue: 1e-4 relative to the stored cvxpy optimum
# (Clarabel at 1e-9 gap, so the reference itself is far more accurate than this).
OBJ_RTOL = 1e-4
# Data residual of an "equality" solution relative to ‖b‖: a certified solution ends on
# an exact projection / the polished face, so only rounding remains (1e-6 leaves room
# for the alternating projections used with nonneg).  An uncertified one (status
# "max_iter", warned) carries ADMM's consensus error: 1e-4, the accuracy asked of the
# objective.
EQ_RTOL = 1e-6
EQ_RTOL_UNCERTIFIED = 1e-4

# Quick mode: every norm, constraint and boundary, and the zero / nonneg options, on the
# 16 x 16 problems, leaving out the variants that take ADMM thousands of iterations
# (anisotropic penalty, nonneg with ball / penalty / isotropic equality); --full runs all.
QUICK = {
    "fig13-16-random-noisy": [
        f"{n}-{c}-{b}{z}" for n in ("anisotropic", "isotropic") for c in ("ball", "penalty")
        for b in ("periodic", "neumann") for z in ("", "-zero")
        if not (n == "anisotropic" and c == "penalty" and b == "periodic")
    ] + ["anisotropic-equality-periodic"],
    "fig13-16-coordinated-noiseless": [
        f"{n}-equality-{b}{z}" for n in ("anisotropic", "isotropic")
        for b in ("periodic", "neumann") for z in ("", "-zero")
    ] + ["anisotropic-equality-periodic-nonneg", "isotropic-ball-periodic",
         "isotropic-penalty-neumann", "anisotropic-ball-neumann-zero"],
}


def _problems(full: bool) -> list[str]:
    names = reference.list_problems()
    return names if full else [n for n in names if n in QUICK]


def _tv_keys(ref, full: bool) -> list[str]:
    keys = [k for k in ref.solutions if not k.startswith("bcs")]
    return keys if full else [k for k in keys if k in QUICK[ref.name]]


def _check_against(ref_sol, out, A, b, *, kwargs) -> None:
    assert out.status in USABLE_STATUSES, out.info
    obj_ref = ref_sol.objective
    assert abs(out.objective - obj_ref) <= OBJ_RTOL * max(abs(obj_ref), 1.0), (
        out.objective, obj_ref, out.status, out.info.get("gap"))
    x = out.x
    r = float(np.linalg.norm(A @ x.ravel() - b))
    if kwargs.get("constraint") == "equality":
        rtol = EQ_RTOL if out.status == OPTIMAL else EQ_RTOL_UNCERTIFIED
        assert r <= rtol * max(np.linalg.norm(b), 1.0)
    elif kwargs.get("constraint") == "ball":
        assert r <= kwargs["eps"] * (1 + 1e-6) + 1e-9  # the ball, to rounding
    if kwargs.get("zero") is not None:
        assert np.all(x[np.asarray(kwargs["zero"], dtype=bool)] == 0.0)
    if kwargs.get("nonneg"):
        assert x.min() >= 0.0
    # The reported objective is the objective of x, recomputed independently.
    tv_x = formulations.tv_value(x, norm=kwargs.get("norm", "anisotropic"),
                                 boundary=kwargs.get("boundary", "periodic"))
    if kwargs.get("constraint") == "penalty":
        tv_x += kwargs["mu"] / 2 * r**2
    assert out.objective == pytest.approx(tv_x, rel=1e-9)


@pytest.mark.slow
def test_reference_problems(full, repo_root) -> None:
    """Every TV variant of every stored problem (quick mode: the 16 x 16 ones)."""
    failures = []
    for name in _problems(full):
        ref = reference.load(name)
        for key in _tv_keys(ref, full):
            sol = ref.solutions[key]
            kwargs = dict(sol.kwargs)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ConvergenceWarning)
                out = tv(ref.A, ref.b, ref.grid, tol=1e-6, max_iter=20000, **kwargs)
            if sol.status == INFEASIBLE:
                if out.status != INFEASIBLE:
                    failures.append((name, key, "expected infeasible", out.status))
                continue
            try:
                _check_against(sol, out, ref.A, ref.b, kwargs=kwargs)
            except AssertionError as err:
                failures.append((name, key, str(err)[:200]))
    assert not failures, failures


def _local_rays(shape, m, rng):
    """Random chords between two different sides of the grid (a small local generator)."""
    ny, nx = shape
    sides = rng.permuted(np.tile(np.arange(4), (m, 1)), axis=1)[:, :2]
    u = rng.random((m, 2))

    def point(side, t):
        return np.select(
            [side[:, None] == 0, side[:, None] == 1, side[:, None] == 2],
            [np.c_[t * nx, np.zeros(m)], np.c_[np.full(m, nx), t * ny],
             np.c_[t * nx, np.full(m, ny)]],
            np.c_[np.zeros(m), t * ny],
        )

    return point(sides[:, 0], u[:, 0]), point(sides[:, 1], u[:, 1])


def _instance(seed: int, ny: int, nx: int, rate: float):
    from seethrough.rays import ray_matrix

    rng = np.random.default_rng(seed)
    grid = Grid((ny, nx))
    m = max(3, int(rate * ny * nx))
    tx, rx = _local_rays((ny, nx), m, rng)
    A = ray_matrix(grid, tx, rx)
    alpha = np.zeros((ny, nx))
    y0, x0 = rng.integers(0, ny - 2), rng.integers(0, nx - 2)
    alpha[y0 : y0 + rng.integers(2, ny - y0 + 1), x0 : x0 + rng.integers(2, nx - x0 + 1)] = 1.0
    return grid, A, alpha, rng


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    ny=st.integers(6, 10),
    nx=st.integers(6, 10),
    norm=st.sampled_from(["anisotropic", "isotropic"]),
    constraint=st.sampled_from(["equality", "ball", "penalty"]),
    boundary=st.sampled_from(["periodic", "neumann"]),
    use_zero=st.booleans(),
)
def test_agrees_with_formulations_on_random_instances(
    seed, ny, nx, norm, constraint, boundary, use_zero
) -> None:
    grid, A, alpha, rng = _instance(seed, ny, nx, 0.4)
    b = A @ alpha.ravel()
    kwargs = {"norm": norm, "constraint": constraint, "boundary": boundary}
    if constraint != "equality":
        b = b + 0.05 * rng.standard_normal(b.size)
        kwargs["eps" if constraint == "ball" else "mu"] = (
            0.05 * np.sqrt(b.size) if constraint == "ball" else 100.0)
    if use_zero:
        zero = np.zeros((ny, nx), dtype=bool)
        zero[0, :] = zero[:, 0] = True  # border cells never hold the block's first row...
        zero &= alpha == 0
        kwargs["zero"] = zero
        if constraint == "equality":
            b = A @ alpha.ravel()  # keep the equality system consistent
    try:
        ref = formulations.tv(A, b, grid, **kwargs)
    except formulations.InfeasibleProblemError:
        out = tv(A, b, grid, **kwargs)
        assert out.status == INFEASIBLE
        return
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        out = tv(A, b, grid, tol=1e-7, max_iter=20000, **kwargs)
    _check_against(ref, out, A, b, kwargs=kwargs)


def test_identity_rays_analytic() -> None:
    # A = I: the only feasible map is b itself, TV known by hand (periodic, 2 x 2:
    # each difference of [[0, 1], [1, 0]] is ±1, 8 of them).
    out = tv(np.eye(4), [0.0, 1.0, 1.0, 0.0], (2, 2))
    assert out.status == OPTIMAL
    np.testing.assert_allclose(out.x, [[0, 1], [1, 0]], atol=1e-9)
    assert out.objective == pytest.approx(8.0, rel=1e-12)
    assert out.info["gap"] <= 1e-6


def test_warm_start_from_optimum_converges_immediately() -> None:
    ref = reference.load("fig13-16-coordinated-noiseless")
    for key in ("anisotropic-equality-periodic", "anisotropic-penalty-periodic",
                "anisotropic-ball-neumann-zero"):
        sol = ref.solutions[key]
        out = tv(ref.A, ref.b, ref.grid, x0=sol.x, tol=1e-6, **sol.kwargs)
        assert out.status == OPTIMAL
        # certified at x0 itself or at the first check (every 10 iterations)
        assert out.n_iter <= 10, (key, out.n_iter)
        assert abs(out.objective - sol.objective) <= OBJ_RTOL * abs(sol.objective)


def test_max_iter_too_small_warns() -> None:
    ref = reference.load("fig13-16-random-noisy")
    sol = ref.solutions["isotropic-penalty-periodic"]
    with pytest.warns(ConvergenceWarning, match="max_iter=3"):
        out = tv(ref.A, ref.b, ref.grid, max_iter=3, **sol.kwargs)
    assert out.status == MAX_ITER
    assert out.n_iter == 3
    assert len(out.history) == 3
    assert list(out.history.columns[:4]) == [
        "iteration", "objective", "primal_residual", "dual_residual"]


def test_infeasible_equality_is_reported() -> None:
    grid, A, alpha, _ = _instance(3, 8, 8, 0.3)
    A = A.toarray()
    A2 = np.vstack([A, A[:1]])  # a duplicate ray ...
    b2 = np.concatenate([A @ alpha.ravel(), [A[0] @ alpha.ravel() + 1.0]])  # ... disagreeing
    out = tv(A2, b2, grid)
    assert out.status == INFEASIBLE
    assert "ball" in out.info["message"]
    with pytest.raises(formulations.InfeasibleProblemError):
        formulations.tv(A2, b2, grid)  # the cvxpy ground truth agrees


def test_affine_projector_with_dependent_rows_matches_dense_projection() -> None:
    """Projection and multiplier with rows that are combinations of others, against lstsq."""
    import scipy.sparse as sp

    from seethrough.solvers._tv_data import AffineProjector, InconsistentData

    rng = np.random.default_rng(31)
    n = 60
    A0 = sp.random_array((25, n), density=0.2, random_state=rng, format="csr").toarray()
    # dependent rows: a duplicate, a scaled copy and a combination of three rows
    A = np.vstack([A0, A0[3], 2.5 * A0[7], A0[1] - 0.5 * A0[2] + A0[9], np.zeros(n)])
    x_true = rng.standard_normal(n)
    b = A @ x_true
    proj = AffineProjector(sp.csr_array(A), b)
    assert proj.n_dropped == 4  # three dependent rows and the empty one
    q = rng.standard_normal(n)
    # Dense reference: the minimum-norm correction q - A⁺(A q - b).
    ref = q - np.linalg.lstsq(A, A @ q - b, rcond=None)[0]
    np.testing.assert_allclose(proj.project(q), ref, rtol=0, atol=1e-10)
    g = rng.standard_normal(n)
    y = proj.expand(proj.multiplier(g))  # argmin ‖Aᵀy − g‖ on the kept rows
    y_ref = np.linalg.lstsq(A.T, g, rcond=None)[0]
    np.testing.assert_allclose(A.T @ y, A.T @ y_ref, rtol=0, atol=1e-10)
    b_bad = b.copy()
    b_bad[-2] += 1e-3  # the combination row now disagrees with its parts
    with pytest.raises(InconsistentData):
        AffineProjector(sp.csr_array(A), b_bad)


def test_a_factor_that_does_not_fit_the_data_is_reported() -> None:
    # The least-norm fit of a sound factor meets b to rounding (measured here: ~1e-16);
    # a tolerance below that makes the same check reject it, with the figures.
    from seethrough.solvers._tv_data import AffineProjector, UnreliableFactor

    rng = np.random.default_rng(0)
    A0 = sp.random_array((60, 120), density=0.3, random_state=rng, format="csr").toarray()
    A = np.vstack([A0, rng.standard_normal((10, 60)) @ A0])  # 10 dependent rows
    b = A @ rng.standard_normal(120)
    proj = AffineProjector(sp.csr_array(A), b)
    assert proj.n_dropped == 10
    x = proj.project(np.zeros(120), exact=True)
    assert np.linalg.norm(A @ x - b) <= 1e-12 * np.linalg.norm(b)
    with pytest.raises(UnreliableFactor, match="10 rays detected as dependent") as err:
        AffineProjector(sp.csr_array(A), b, check_rtol=1e-300)
    assert 0 < err.value.residual < 1e-12


def test_an_unreliable_factor_gives_status_error_not_a_wrong_map(monkeypatch) -> None:
    # Seen at 512² with coordinated rays (39,322 rays): the factor's least-norm fit missed
    # the data by 1.3 relative.  Should the pivoted factor miss it as well, the solver must
    # stop and say so instead of iterating on a wrong projection.
    import seethrough.solvers._tv_data as tv_data

    monkeypatch.setattr(tv_data.AffineProjector, "_fit_residual", lambda self: 1.3)
    grid, A, alpha, _ = _instance(3, 6, 6, 0.5)
    with pytest.warns(RuntimeWarning, match="numerically unreliable .*misses the data by 1.3"):
        out = tv(A, A @ alpha.ravel(), grid)
    assert out.status == "error" and not out.usable
    assert np.isnan(out.x).all() and out.info["fit_residual"] == 1.3


def test_pivoted_factor_projects_like_the_dense_pseudo_inverse() -> None:
    # The fallback factor (diagonal pivoting, kept block moved to the front of the memory)
    # against lstsq, with duplicate, scaled and combined rows and an empty one.
    from seethrough.solvers._tv_data import AffineProjector, InconsistentData, _factorise

    rng = np.random.default_rng(31)
    n = 60
    A0 = sp.random_array((25, n), density=0.2, random_state=rng, format="csr").toarray()
    A = np.vstack([A0, A0[3], 2.5 * A0[7], A0[1] - 0.5 * A0[2] + A0[9], np.zeros(n)])
    b = A @ rng.standard_normal(n)
    A1, b1 = sp.csr_array(A[:-1]), b[:-1]
    keep, U, slots = _factorise(A1, b1, np.arange(28), 1e-10, 1e-7, 1.0, pivoted=True)
    assert keep.size == 25 and slots is None and U.shape == (25, 25) and U.flags.f_contiguous
    K = (A1[keep] @ A1[keep].T).toarray()
    np.testing.assert_allclose(np.triu(U).T @ np.triu(U), K, rtol=0, atol=1e-12 * np.abs(K).max())
    proj = AffineProjector(sp.csr_array(A), b)
    proj._adopt(A1, b1, np.arange(28), keep, U, slots)
    q = rng.standard_normal(n)
    ref = q - np.linalg.lstsq(A, A @ q - b, rcond=None)[0]
    np.testing.assert_allclose(proj.project(q), ref, rtol=0, atol=1e-10)
    b_bad = b1.copy()
    b_bad[-1] += 1e-3  # the combination row disagrees with its parts
    with pytest.raises(InconsistentData):
        _factorise(A1, b_bad, np.arange(28), 1e-10, 1e-7, 1.0, pivoted=True)


def test_the_pivoted_fallback_holds_one_m_by_m_matrix_at_a_time(monkeypatch) -> None:
    # The first factor is freed before the second Gram matrix is made, and the kept block
    # goes to LAPACK without a copy (a strided view was copied: 2 x 12.4 GB at 512², the
    # process was killed for memory).  Peak traced memory against 8 m² bytes.
    import tracemalloc

    import seethrough.solvers._tv_data as tv_data
    from seethrough.rays import ray_matrix
    from seethrough.sampling import sample

    fit = tv_data.AffineProjector._fit_residual
    monkeypatch.setattr(tv_data.AffineProjector, "_fit_residual",
                        lambda self: 1.0 if not self.pivoted else fit(self))
    grid = Grid((48, 48))
    A = sp.csr_array(ray_matrix(grid, *sample(grid, "coordinated", rate=50.0)))
    b = A @ np.ones(grid.n)
    matrix = 8.0 * A.shape[0] ** 2
    # Once outside the measurement: one-off allocations (kernels loaded or compiled on
    # their first call, the thread choosers) are not the factor's.
    tv_data.AffineProjector(A, b)
    tracemalloc.start()
    try:
        proj = tv_data.AffineProjector(A, b)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert proj.pivoted and fit(proj) < 1e-12
    assert peak < 1.5 * matrix, (peak / matrix, A.shape)


def test_failed_rank_detection_falls_back_to_the_pivoted_factor(monkeypatch) -> None:
    # The first factor's check made to fail: the solver refactors with pivoting and still
    # reaches the cvxpy optimum.
    import seethrough.solvers._tv_data as tv_data

    fit = tv_data.AffineProjector._fit_residual
    seen = []

    def first_fails(self):
        seen.append(self.pivoted)
        return 1.0 if not self.pivoted else fit(self)

    monkeypatch.setattr(tv_data.AffineProjector, "_fit_residual", first_fails)
    grid, A, alpha, _ = _instance(7, 8, 8, 0.4)
    b = A @ alpha.ravel()
    ref = formulations.tv(A, b, grid)
    out = tv(A, b, grid, tol=1e-7)
    assert seen == [False, True]
    _check_against(ref, out, A, b, kwargs={})


@pytest.mark.parametrize("nonneg", [False, True])
def test_non_finite_iterates_stop_with_the_feasible_point_held(monkeypatch, nonneg) -> None:
    # ADMM's data step made to overflow from its third call: the solver must stop, warn and
    # return the exactly feasible least-norm start (its objective recomputed), not NaN.
    import seethrough.solvers._tv_data as tv_data

    project = tv_data.AffineProjector.project
    calls = []

    def overflowing(self, q, *, exact=False):
        out = project(self, q, exact=exact)
        calls.append(exact)
        return out if exact or len(calls) < 3 else np.full_like(out, np.inf)

    monkeypatch.setattr(tv_data.AffineProjector, "project", overflowing)
    grid, A, alpha, _ = _instance(5, 8, 8, 0.4)
    b = A @ alpha.ravel()
    with pytest.warns(ConvergenceWarning, match="non-finite residuals"):
        out = tv(A, b, grid, nonneg=nonneg)
    assert out.status == MAX_ITER and out.info["breakdown"] is not None
    x = out.x.ravel()
    assert np.isfinite(x).all()
    assert np.linalg.norm(A @ x - b) <= 1e-9 * np.linalg.norm(b)
    assert not nonneg or x.min() >= 0.0
    assert out.objective == pytest.approx(_anisotropic_tv(out.x))
    assert len(out.history) == out.n_iter


@pytest.mark.parametrize("nonneg", [False, True])
def test_non_finite_iterates_without_a_feasible_point_give_status_error(monkeypatch,
                                                                        nonneg) -> None:
    # No point held is feasible (feasible() made to refuse all) when the data step
    # overflows: the answer is status "error" with NaN, not a map made from the overflow.
    import importlib

    import seethrough.solvers._tv_data as tv_data

    tv_module = importlib.import_module("seethrough.solvers.tv")  # the name is the function
    project = tv_data.AffineProjector.project

    def overflowing(self, q, *, exact=False):
        out = project(self, q, exact=exact)
        return out if exact else np.full_like(out, np.inf)

    monkeypatch.setattr(tv_data.AffineProjector, "project", overflowing)
    monkeypatch.setattr(tv_module._ADMM, "feasible", lambda self, x: False)
    grid, A, alpha, _ = _instance(5, 8, 8, 0.4)
    with pytest.warns(RuntimeWarning, match="overflowed .*iteration 1"):
        out = tv(A, A @ alpha.ravel(), grid, nonneg=nonneg)
    assert out.status == "error" and np.isnan(out.x).all() and out.info["breakdown"] == 1


def _anisotropic_tv(x: np.ndarray) -> float:
    """Anisotropic periodic TV of Eq. 16, written out (independent of the solver)."""
    dh = np.roll(x, -1, axis=1) - x
    dv = np.roll(x, -1, axis=0) - x
    return float(np.abs(dh).sum() + np.abs(dv).sum())


@pytest.mark.parametrize("norm", ["anisotropic", "isotropic"])
def test_zero_optimum_is_certified(norm) -> None:
    """Rays that all see one cell with the same value: the constant map is the optimum (TV 0).

    A relative gap alone cannot certify an optimum of 0 (the dual bound is 0 up to
    rounding); the absolute floor of the stopping rule must.
    """
    A = np.zeros((3, 16))
    A[:, 5] = 1.0
    out = tv(A, np.ones(3), (4, 4), norm=norm)
    assert out.status == OPTIMAL
    assert abs(out.objective) < 1e-9
    np.testing.assert_allclose(out.x, np.ones((4, 4)), atol=1e-8)


def test_all_rays_empty() -> None:
    """No ray sees a cell: every map fits, the least-norm one (zero) has TV 0."""
    for constraint, kw in (("equality", {}), ("ball", {"eps": 0.1}), ("penalty", {"mu": 1.0})):
        out = tv(np.zeros((3, 16)), np.zeros(3), (4, 4), constraint=constraint, **kw)
        assert out.status == OPTIMAL
        np.testing.assert_array_equal(out.x, np.zeros((4, 4)))


@pytest.mark.parametrize(("constraint", "kw", "scale", "status"), [
    ("equality", {}, 0.0, OPTIMAL), ("equality", {}, 1.0, INFEASIBLE),
    ("ball", {"eps": 1e3}, 1.0, OPTIMAL), ("ball", {"eps": 0.1}, 1.0, INFEASIBLE),
    ("penalty", {"mu": 2.0}, 1.0, OPTIMAL), ("penalty", {"mu": 2.0}, 0.0, OPTIMAL)])
def test_every_cell_fixed_is_decided_without_iterating(constraint, kw, scale, status) -> None:
    """No unknown cell: f = 0, feasible iff the data allow it (the verdict of cvxpy)."""
    grid, A, alpha, _ = _instance(3, 6, 6, 0.4)
    b = scale * (A @ alpha.ravel())
    zero = np.ones(grid.shape, dtype=bool)
    out = tv(A, b, grid, constraint=constraint, zero=zero, **kw)
    assert out.status == status and out.n_iter == 0
    if status == OPTIMAL:
        ref = formulations.tv(A, b, grid, constraint=constraint, zero=zero, **kw)
        np.testing.assert_array_equal(out.x, np.zeros(grid.shape))
        assert out.objective == pytest.approx(ref.objective, rel=1e-9, abs=1e-9)
    else:
        assert np.isnan(out.x).all()
        with pytest.raises(formulations.InfeasibleProblemError):
            formulations.tv(A, b, grid, constraint=constraint, zero=zero, **kw)


def test_ball_whose_empty_rays_alone_exceed_eps_is_infeasible() -> None:
    grid, A, alpha, _ = _instance(4, 6, 6, 0.4)
    A = sp.vstack([A, sp.csr_array((1, grid.n))]).tocsr()  # a ray that misses the grid
    b = np.append(A[:-1] @ alpha.ravel(), 5.0)
    out = tv(A, b, grid, constraint="ball", eps=1.0)
    assert out.status == INFEASIBLE and out.n_iter == 0
    assert "rows [" in out.info["message"] and "eps = 1" in out.info["message"]
    with pytest.raises(formulations.InfeasibleProblemError):
        formulations.tv(A, b, grid, constraint="ball", eps=1.0)


def test_duplicate_empty_and_zero_only_rays() -> None:
    """Redundant rows change nothing: compare with cvxpy on the problem without them."""
    grid, A, alpha, _ = _instance(5, 9, 9, 0.35)
    A = A.toarray()
    zero = np.zeros((9, 9), dtype=bool)
    zero[0, :] = True
    alpha[zero] = 0.0
    ray_zero_only = np.zeros(81)
    ray_zero_only[:9] = 0.4  # crosses only the zero row
    A2 = np.vstack([A, A[:3], np.zeros((2, 81)), ray_zero_only, 2.0 * A[4]])
    b2 = A2 @ alpha.ravel()
    ref = formulations.tv(A, A @ alpha.ravel(), grid, zero=zero)
    for norm in ("anisotropic", "isotropic"):
        ref = formulations.tv(A, A @ alpha.ravel(), grid, zero=zero, norm=norm)
        out = tv(A2, b2, grid, zero=zero, norm=norm)
        assert out.status == OPTIMAL
        _check_against(ref, out, A2, b2, kwargs={"zero": zero, "norm": norm,
                                                  "constraint": "equality"})
    # a zero-only ray that does see something: no solution
    b3 = b2.copy()
    b3[A.shape[0] + 5] = 1.0
    assert tv(A2, b3, grid, zero=zero).status == INFEASIBLE


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"norm": "l1"}, "norm"),
        ({"constraint": "exact"}, "constraint"),
        ({"constraint": "ball"}, "eps"),
        ({"constraint": "ball", "eps": -1.0}, "eps"),
        ({"constraint": "penalty"}, "mu"),
        ({"constraint": "penalty", "mu": 0.0}, "mu"),
        ({"boundary": "reflect"}, "boundary"),
        ({"zero": np.zeros((3, 3), dtype=bool)}, "zero"),
        ({"nonneg": "yes"}, "nonneg"),
        ({"x0": np.zeros(5)}, "x0"),
        ({"tol": 0.0}, "tol"),
        ({"max_iter": -1}, "max_iter"),
        ({"callback": 3}, "callback"),
    ],
)
def test_validation(kwargs, name) -> None:
    with pytest.raises(ValueError, match=name):
        tv(np.eye(4), np.zeros(4), (2, 2), **kwargs)


def test_validation_of_data() -> None:
    with pytest.raises(ValueError, match="A"):
        tv(np.eye(3), np.zeros(3), (2, 2))
    with pytest.raises(ValueError, match="b"):
        tv(np.eye(4), np.zeros(3), (2, 2))
    with pytest.raises(ValueError, match="b"):
        tv(np.eye(4), [0, 0, np.nan, 0], (2, 2))


def test_callback_sees_every_iteration() -> None:
    seen = []
    tv(np.eye(4), [0.0, 1.0, 1.0, 0.0], (2, 2), callback=lambda k, x: seen.append((k, x.shape)))
    assert seen and seen[0] == (1, (2, 2)) and [k for k, _ in seen] == list(
        range(1, len(seen) + 1))


@pytest.mark.parametrize(("norm", "constraint"), [("anisotropic", "equality"),
                                                  ("isotropic", "equality"),
                                                  ("anisotropic", "ball")])
def test_conjugate_gradient_data_step_above_the_factor_limit(monkeypatch, norm,
                                                             constraint) -> None:
    # The path taken above DIRECT_MAX_ROWS rays (no m x m factor), forced on a small
    # problem: it warns that it is slow and still reaches the cvxpy optimum.
    import seethrough.solvers._tv_data as tv_data

    monkeypatch.setattr(tv_data, "DIRECT_MAX_ROWS", 3)
    grid, A, alpha, rng = _instance(11, 8, 8, 0.4)
    b = A @ alpha.ravel()
    kwargs = {"norm": norm, "constraint": constraint}
    if constraint == "ball":
        b = b + 0.05 * rng.standard_normal(b.size)
        kwargs["eps"] = 0.05 * np.sqrt(b.size)
    ref = formulations.tv(A, b, grid, **kwargs)
    with pytest.warns(RuntimeWarning, match="conjugate gradients"):
        out = tv(A, b, grid, tol=1e-7, max_iter=20000, **kwargs)
    _check_against(ref, out, A, b, kwargs=kwargs)


def test_the_factor_limit_follows_the_memory_available(monkeypatch) -> None:
    # m x m float64 arrays may take DIRECT_MEMORY_FRACTION of the memory available: with
    # 8e6 / 0.6 bytes free, one array of 1,000² (8e6 bytes) fits, two fit up to 707 rows.
    import seethrough.solvers._tv_data as tv_data

    monkeypatch.setattr(tv_data, "DIRECT_MEMORY_FRACTION", 0.6)
    monkeypatch.setattr(tv_data, "available_memory", lambda: 8e6 / 0.6)
    assert tv_data.direct_max_rows(1) == 1000
    assert tv_data.direct_max_rows(2) == 707  # floor(1000 / √2)
    monkeypatch.setattr(tv_data, "available_memory", lambda: None)
    assert tv_data.direct_max_rows(1) == 15000  # unknown memory: the fixed cap
    monkeypatch.setattr(tv_data, "DIRECT_MAX_ROWS", 123)
    assert tv_data.direct_max_rows(2) == 123  # a cap that is set wins


def test_available_memory_is_read_on_this_machine() -> None:
    import seethrough.solvers._tv_data as tv_data

    free = tv_data.available_memory()
    assert free is None or 1e6 < free < 1e15


def test_too_little_memory_for_the_factor_warns_with_the_sizes(monkeypatch) -> None:
    # 17 rays need 2 x 8 x 17² = 4,624 bytes for ball's two matrices; 5,000 bytes at 60 %
    # hold 1 x 17² but not 2: equality factorises, ball falls back to CG and says why.
    import seethrough.solvers._tv_data as tv_data

    monkeypatch.setattr(tv_data, "available_memory", lambda: 5000.0)
    grid, A, alpha, rng = _instance(11, 6, 6, 0.5)
    A = sp.csr_array(A)[:17]
    b = A @ alpha.ravel()
    assert tv_data.direct_max_rows(1) >= 17 > tv_data.direct_max_rows(2)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        tv(A, b, grid, max_iter=50)
    with pytest.warns(RuntimeWarning, match=r"2 m x m Gram matrices of m = 17 rays .*GB"):
        tv(A, b, grid, constraint="ball", eps=1e-3, max_iter=50)


def test_nonneg_equality_returns_a_feasible_point_with_a_valid_gap_when_stopped_early(
        monkeypatch) -> None:
    # Isotropic + f >= 0 + equality converges slowly; stopped at max_iter, the answer must
    # still be exactly feasible and its certified gap must bound the true one (cvxpy).
    # (Without the interior point method, which certifies this problem: next test.)
    monkeypatch.setattr(importlib.import_module("seethrough.solvers.tv"), "_CONE_FALLBACK",
                        False)
    ref = reference.load("fig13-16-coordinated-noiseless")
    key = "isotropic-equality-periodic-nonneg"
    sol = ref.solutions[key]
    with pytest.warns(ConvergenceWarning):
        out = tv(ref.A, ref.b, ref.grid, max_iter=3000, **sol.kwargs)
    assert out.status == MAX_ITER
    x = out.x.ravel()
    assert x.min() >= 0.0
    assert np.linalg.norm(ref.A @ x - ref.b) <= 1e-9 * np.linalg.norm(ref.b)
    true_gap = (out.objective - sol.objective) / sol.objective
    assert -1e-8 <= true_gap <= out.info["gap"] < 0.05


def test_isotropic_piecewise_constant_optimum_is_polished_and_certified_early() -> None:
    """Coordinated rays on a block map: the ℓ2-TV optimum is piecewise constant, and the
    flat-cell face gives it exactly (cvxpy's objective to rounding) long before ADMM would
    certify 1e-4 on its own (450 iterations at 64², measured)."""
    from seethrough.maps import builtin_map
    from seethrough.rays import ray_matrix
    from seethrough.sampling import sample

    # 48 x 48 at 15 %: the rays determine the map (TV of the optimum = TV of the truth);
    # on 16-32 they do not, the optimum is not piecewise constant and ADMM alone decides.
    grid = Grid((48, 48))
    tx, rx = sample(grid, "coordinated", rate=15.0, seed=0)
    A = ray_matrix(grid, tx, rx)
    b = A @ builtin_map("fig13", (48, 48)).astype(float).ravel()
    ref = formulations.tv(A, b, grid, norm="isotropic")
    out = tv(A, b, grid, norm="isotropic", tol=1e-4)
    assert out.status == OPTIMAL and out.info["polished"]
    assert out.info["gap"] <= 1e-4  # certified by the face's dual ...
    assert out.objective == pytest.approx(ref.objective, rel=1e-7)  # ... at the exact optimum
    assert out.n_iter <= 50
    _check_against(ref, out, A, b, kwargs={"norm": "isotropic", "constraint": "equality"})


@pytest.mark.parametrize(("constraint", "kw"), [("penalty", {"mu": 5e5}),
                                               ("ball", {"eps": 0.05, "norm": "isotropic"})])
def test_bound_stays_below_the_optimum_with_nearly_dependent_rays(constraint, kw) -> None:
    """A ray that nearly repeats another and measures more: the null-space completion of
    the data multiplier is not exact there, and what it adds to the dual residual must
    be charged (uncharged, the "bound" came out 126.553 above the optimum 126.515)."""
    from seethrough.rays import ray_matrix
    from seethrough.sampling import sample

    grid = Grid((8, 8))
    tx, rx = sample(grid, "random", rate=30, seed=2)
    A = ray_matrix(grid, tx, rx).toarray()
    truth = np.zeros((8, 8))
    truth[2:5, 2:6] = 1.0
    r = A[2].copy()
    r[np.flatnonzero(r)[0]] += 1e-6
    A = np.vstack([A, r])
    b = A @ truth.ravel()
    b[-1] += 0.03
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        out = tv(A, b, grid, constraint=constraint, max_iter=1000, **kw)
    ref = formulations.tv(A, b, grid, constraint=constraint, **kw)
    assert out.info["lower_bound"] <= ref.objective * (1 + 1e-7)
    if out.status == OPTIMAL:
        assert out.objective <= ref.objective * (1 + 2e-6)


def test_repeated_ray_within_the_consistency_tolerance_is_solved() -> None:
    """A repeated ray measured 1e-8 off: accepted as consistent (rounding of a measured
    value), so the answer is that of the problem without the repeat, not max_iter."""
    grid, A, alpha, _ = _instance(6, 8, 8, 0.3)
    b = A @ alpha.ravel()
    A2 = sp.vstack([A, A[[3]]]).tocsr()
    b2 = np.append(b, b[3] * (1 + 1e-8))
    out = tv(A2, b2, grid)
    ref = tv(A, b, grid)
    assert out.status == OPTIMAL and ref.status == OPTIMAL
    assert out.objective == pytest.approx(ref.objective, rel=2e-6)
    assert np.linalg.norm(A2 @ out.x.ravel() - b2) <= 2e-8 * abs(b[3])


def test_runs_without_a_feasible_point_say_whether_one_exists() -> None:
    """Non-negative equality data that need negative values, and a ball smaller than the
    least residual: infeasible, as cvxpy says, not max_iter or error."""
    grid, A, alpha, _ = _instance(7, 8, 8, 0.3)
    b = A @ alpha.ravel()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = tv(A, -b, grid, nonneg=True, max_iter=200)
    assert out.status == INFEASIBLE and "no f >= 0 satisfies" in out.info["message"]
    with pytest.raises(formulations.InfeasibleProblemError):
        formulations.tv(A, -b, grid, nonneg=True)
    A2 = sp.vstack([A, A[[2]]]).tocsr()  # one ray measured twice, 0.5 apart
    b2 = np.append(b, b[2] + 0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = tv(A2, b2, grid, constraint="ball", eps=0.1, max_iter=200)
    # least residual: the two copies split the difference, 0.5/√2 = 0.354 > 0.1
    assert out.status == INFEASIBLE and "0.353553" in out.info["message"]
    with pytest.raises(formulations.InfeasibleProblemError):
        formulations.tv(A2, b2, grid, constraint="ball", eps=0.1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ok = tv(A2, b2, grid, constraint="ball", eps=0.4, max_iter=200)
    assert ok.status != INFEASIBLE


@pytest.mark.parametrize("case", ["equality", "ball", "ball-nonneg"])
def test_infeasible_data_are_found_early_not_after_max_iter(case) -> None:
    """With no feasible point after a few hundred iterations the run asks once whether one
    exists; infeasible data then stop there (they ran all 5,000 iterations before), with
    cvxpy's verdict.  The non-negative ball used to end max_iter: the bounded trust-region
    fit stalled above the least residual, Lawson-Hanson NNLS reaches it."""
    grid, A, alpha, _ = _instance(7, 8, 8, 0.3)
    b = A @ alpha.ravel()
    A2 = sp.vstack([A, A[[2]]]).tocsr()  # one ray measured twice, 0.5 apart
    b2 = np.append(b, b[2] + 0.5)
    if case == "equality":
        args, kw = (A, -b), {"nonneg": True}
    else:
        args, kw = (A2, b2), {"constraint": "ball", "eps": 0.1, "nonneg": case == "ball-nonneg"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = tv(*args, grid, **kw)
    assert out.status == INFEASIBLE and out.n_iter < 1000, (out.status, out.n_iter)
    assert np.isnan(out.x).all()
    with pytest.raises(formulations.InfeasibleProblemError):
        formulations.tv(*args, grid, **kw)
    if case != "equality":
        # The least residual in the message: the two copies split the difference, 0.5/√2
        # (with f >= 0 as well: the NNLS optimum, where the trust-region fit stopped higher).
        assert "0.3535" in out.info["message"]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            late = tv(*args, grid, max_iter=200, **kw)  # the end-of-run check decides
        assert late.status == INFEASIBLE


@pytest.mark.parametrize("norm", ["anisotropic", "isotropic"])
def test_ball_that_holds_the_zero_map_is_solved_at_once(norm) -> None:
    grid, A, alpha, _ = _instance(8, 6, 6, 0.4)
    b = A @ alpha.ravel()
    eps = 1.01 * float(np.linalg.norm(b))
    out = tv(A, b, grid, norm=norm, constraint="ball", eps=eps)
    ref = formulations.tv(A, b, grid, norm=norm, constraint="ball", eps=eps)
    assert out.status == OPTIMAL and out.n_iter == 0 and out.objective == 0.0
    assert abs(ref.objective) < 1e-7


def test_nonneg_with_a_repeated_ray_within_tolerance_is_not_called_infeasible() -> None:
    """b of tens (dB-like) and a repeated ray 1e-8 off: the accepted mismatch (1e-6 here)
    is above HiGHS's absolute tolerance, so the LP check must read only the kept rows;
    the points held must meet the data to that mismatch."""
    grid, A, alpha, _ = _instance(6, 8, 8, 0.3)
    b = 100.0 * (A @ alpha.ravel())
    A2 = sp.vstack([A, A[[3]]]).tocsr()
    b2 = np.append(b, b[3] * (1 + 1e-8))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        out = tv(A2, b2, grid, nonneg=True, max_iter=300)
    assert out.status in (OPTIMAL, MAX_ITER)
    assert np.linalg.norm(A2 @ out.x.ravel() - b2) <= 2e-8 * abs(b[3])
    assert out.x.min() >= 0.0


@pytest.mark.parametrize("fallback", [False, True], ids=["projected-gradients", "nnls"])
def test_a_non_negative_ball_whose_clipped_fit_is_outside_still_returns_a_feasible_point(
        fallback, monkeypatch):
    """5 × 5 isotropic ball with f ≥ 0 and six dense rays (found by a randomized comparison
    with cvxpy): the least-norm fit clipped at 0 is outside the ball, so no candidate was
    ever feasible (residual 0.121 > eps = 0.116 after 5,000 iterations).  Candidates are
    now pulled towards a non-negative point inside the ball, from projected gradients or,
    when they fail (forced here), the exact non-negative least-squares point: feasible, and
    bounded on both sides of the cvxpy optimum."""
    if fallback:
        import importlib

        tv_module = importlib.import_module("seethrough.solvers.tv")
        monkeypatch.setattr(tv_module, "_nonneg_fit", lambda A, b, x_start, **kw: x_start)
    A = np.zeros((6, 25))
    for i, j, v in [
        (0, 4, 0.7042811034311235), (0, 5, 0.42649362111619027), (0, 7, 0.8473331498421475),
        (0, 12, 0.08471605567327878), (0, 15, 0.13722880032722173), (0, 16, 0.70700098305229),
        (0, 18, 0.4899821180632057), (0, 20, 0.1503734040437238), (0, 21, 0.16880965167975914),
        (1, 1, 0.40702277433588185), (1, 4, 0.4511528278395497), (1, 6, 0.6605721190618934),
        (1, 7, 0.5200638616223527), (1, 8, 0.9512725926041857), (1, 9, 0.42244866729364905),
        (1, 13, 0.9471685936418972), (1, 14, 0.2129560385453224), (1, 15, 0.5391474492358705),
        (1, 16, 0.8158923047940041), (1, 17, 0.7331229199153336), (1, 19, 0.9214526723563448),
        (1, 22, 0.44859691625457254), (1, 24, 0.47333950940491465), (2, 1, 0.8112940603755966),
        (2, 5, 0.5455881408679797), (2, 6, 0.5281472237390992), (2, 13, 0.17803651053696146),
        (2, 14, 0.694220766854384), (2, 15, 0.1782088423612631), (2, 16, 0.9253315876619927),
        (2, 17, 0.1381469186272224), (2, 20, 0.1001693965527074), (2, 21, 0.4054533454546826),
        (2, 23, 0.566303408926943), (3, 0, 0.5656094699015657), (3, 1, 0.05005325613409406),
        (3, 3, 0.7292906698252836), (3, 5, 0.6387584198639433), (3, 6, 0.48476659513158604),
        (3, 8, 0.07147593827131304), (3, 13, 0.8915931925144123), (3, 17, 0.4099924233465212),
        (3, 18, 0.6217583578097243), (3, 20, 0.5224511180084377), (3, 22, 0.4187746650278825),
        (3, 23, 0.326742882487003), (3, 24, 0.771851357650657), (4, 0, 0.10715134021144979),
        (4, 2, 0.7851394140266986), (4, 4, 0.03760883979216423), (4, 6, 0.9054672957672492),
        (4, 7, 0.8859686757456675), (4, 11, 0.6474875865828617), (4, 14, 0.9502021152914414),
        (4, 18, 0.31845223590870386), (4, 19, 0.993714437419018), (4, 20, 0.11722618538722951),
        (4, 24, 0.2761376450169012), (5, 0, 0.19642419026033986), (5, 1, 0.04230676924964305),
        (5, 3, 0.003869547434203202), (5, 4, 0.6379162365708244), (5, 6, 0.24136792149946495),
        (5, 7, 0.8995207302689378), (5, 8, 0.7938760202778936), (5, 10, 0.4185450774539923),
        (5, 17, 0.9816153490987529), (5, 18, 0.35008174416986526), (5, 19, 0.04385463072251361),
        (5, 21, 0.9559324790235699),
    ]:
        A[i, j] = v
    b = np.array([
        0.752753931696743, 2.0821184684409335, 0.06990515137709916, -0.03585338181552512,
        -0.018890008342810554, 1.5464345983521264,
    ])
    zero = np.zeros((5, 5), dtype=bool)
    zero[2, 2:4] = zero[4, :2] = True
    kw = dict(norm="isotropic", constraint="ball", eps=0.1156393763904983, boundary="neumann",
              nonneg=True, zero=zero)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        out = tv(A, b, (5, 5), tol=1e-6, max_iter=600, **kw)
    ref = formulations.tv(A, b, (5, 5), **kw)
    assert np.linalg.norm(A @ out.x.ravel() - b) <= kw["eps"] * (1 + 1e-9)
    assert out.x.min() >= 0.0
    assert out.info["lower_bound"] <= ref.objective * (1 + 1e-7)
    assert out.objective >= ref.objective * (1 - 1e-7)
    assert out.objective <= ref.objective * 1.25  # 18 % at 600 iterations, 1.8 % at 5,000


def test_nonneg_fit_reaches_the_nonnegative_least_squares_minimum() -> None:
    """The projected gradients behind a non-negative ball's anchor: with no target they
    reach Lawson-Hanson's minimum (scipy.optimize.nnls) of ½‖A x − b‖² over x ≥ 0, and
    with one they stop at a non-negative point within it."""
    import importlib

    from scipy.optimize import nnls

    from seethrough.rays import ray_matrix
    from seethrough.sampling import sample

    tv_module = importlib.import_module("seethrough.solvers.tv")
    grid = Grid((12, 12))
    tx, rx = sample(grid, "random", rate=15.0, seed=4)
    A = ray_matrix(grid, tx, rx).tocsr()
    # Data that need negative values: the least-norm fit clipped at 0 is far off.
    b = A @ np.random.default_rng(2).standard_normal(grid.n)
    x_nn, r_nn = nnls(A.toarray(), b, maxiter=50 * grid.n)
    start = np.maximum(np.linalg.lstsq(A.toarray(), b, rcond=None)[0], 0.0)
    r_start = float(np.linalg.norm(A @ start - b))
    assert r_start > 1.1 * r_nn
    x = tv_module._nonneg_fit(A, b, start, target=0.0, max_iter=20000)
    assert x.min() >= 0.0
    assert float(np.linalg.norm(A @ x - b)) <= r_nn * (1 + 1e-6)
    target = 0.5 * (r_start + r_nn)
    x_t = tv_module._nonneg_fit(A, b, start, target=target)
    assert x_t.min() >= 0.0
    assert float(np.linalg.norm(A @ x_t - b)) <= target


@pytest.mark.parametrize("case", ["full rank", "repeated rays", "coinciding on the support"])
def test_support_projection_is_the_nearest_point_of_the_affine_set(case) -> None:
    """``_project_affine`` (pivoted Cholesky of AAᵀ, refined) against the textbook
    projection v − A⁺(A v − b) with numpy's SVD pseudo-inverse, for consistent data on
    rank-deficient systems too."""
    import importlib

    tv_module = importlib.import_module("seethrough.solvers.tv")
    rng = np.random.default_rng(["full rank", "repeated rays",
                                 "coinciding on the support"].index(case))
    A = rng.random((12, 40)) * (rng.random((12, 40)) < 0.4)
    if case == "repeated rays":
        A[6:] = 2.0 * A[:6]
    elif case == "coinciding on the support":
        A[:, :20] = 0.0  # rows become combinations of a few columns' patterns
        A[4:8, 20:] = A[:4, 20:] + A[8:12, 20:]
    b = A @ rng.random(40)
    v = rng.standard_normal(40)
    want = v - np.linalg.pinv(A) @ (A @ v - b)
    got = tv_module._project_affine(sp.csr_array(A), b, v)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(A @ got, b, rtol=1e-10, atol=1e-10)


def test_nonneg_equality_that_no_map_fits_is_found_infeasible_early(monkeypatch) -> None:
    """Noisy dense rays on 16 × 32 with f ≥ 0 and zero cells (``tv_random_problems``'
    draw 115 on larger maps): no f ≥ 0 fits them, which cvxpy confirms.  HiGHS's presolve
    alone could not tell, and the run went to max_iter = 5,000 (13.6 s) before the full
    LP said so; the early question after 300 iterations now asks the full LP on problems
    this small."""
    import experiments.random_problems as rp
    import formulations

    monkeypatch.setattr(rp, "_SHAPES", ((20, 20), (24, 24), (28, 28), (32, 32), (20, 24),
                                        (16, 32), (24, 32), (32, 32)))
    p = rp.random_tv_problem(115, "equality")
    A, b, grid, kw = p["A"], p["b"], p["grid"], p["kwargs"]
    assert grid == (16, 32) and kw["nonneg"] and p["data"] == "noisy"
    with pytest.raises(formulations.InfeasibleProblemError):
        formulations.tv(A, b, grid, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = tv(A, b, grid, **kw)
    assert out.status == INFEASIBLE
    assert out.n_iter <= 400  # the early question comes after 300 iterations
