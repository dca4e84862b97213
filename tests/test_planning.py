"""Tests of seethrough.planning: adaptive data collection (Sec. VII, Eq. 19-21).

References are independent of the code under test: the dense Eq. 11 posterior with
R = (σσᵀ)∘exp(−d/ζ) formed from cdist, per-pair ray matrices traced one ray at a time,
the admissible set checked pair by pair with math.atan2 / math.hypot, and the NMSE of
the experiment recomputed from the estimate.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy.spatial.distance import cdist

from seethrough.grid import Grid
from seethrough.planning import (
    CandidateSet,
    GaussianPosterior,
    Planner,
    adaptive_collection,
    adhoc_weights,
    admissible_pairs,
)
from seethrough.rays import ray_matrix
from seethrough.sampling import Route, square_route


def _has_bcs() -> bool:
    try:
        from seethrough.solvers import bcs  # noqa: F401
    except (ImportError, AttributeError):
        return False
    return True


needs_bcs = pytest.mark.skipif(not _has_bcs(), reason="seethrough.solvers.bcs not available")


def one_ray(grid: Grid, a: np.ndarray, b: np.ndarray):
    """φᵀ of one ray, traced alone by the pure-numpy implementation of ray_matrix."""
    return ray_matrix(grid, np.atleast_2d(a), np.atleast_2d(b), method="numpy")


def dense_prior(grid: Grid, zeta: float, sigma: np.ndarray) -> np.ndarray:
    """R = (σσᵀ)∘S with [S]_{k1 k2} = exp(−‖ξ_k1 − ξ_k2‖/ζ) (Sec. IV-A), dense."""
    c = grid.centers()
    return np.outer(sigma, sigma) * np.exp(-cdist(c, c) / zeta)


def _problem(rng: np.random.Generator, m: int = 30):
    """A small grid with a laser partition, and m rays that cross its unknown cells."""
    grid = Grid((12, 10), resolution=0.5, origin=(-1.0, 2.0))
    zero = rng.random(grid.shape) < 0.15
    sigma = rng.uniform(0.3, 1.5, grid.shape)
    route = square_route(grid, n_positions=48)
    cand = CandidateSet.build(grid, route)
    keep = np.flatnonzero(~zero.ravel())
    long_enough = np.flatnonzero(np.asarray(cand.A[:, keep].sum(axis=1)).ravel() > 1.0)
    A = cand.A[rng.choice(long_enough, m, replace=False)]
    alpha = rng.random(grid.n) * (~zero.ravel())
    return grid, zero, sigma, A, A @ alpha, keep


@pytest.mark.parametrize("sigma0", [0.4, 0.0])
def test_rank_one_posterior_matches_dense_eq11(sigma0: float) -> None:
    rng = np.random.default_rng(11)
    grid, zero, sigma, A, y, keep = _problem(rng)
    zeta = 0.6
    post = GaussianPosterior(grid, zeta=zeta, sigma0=sigma0, sigma=sigma, zero=zero,
                             A=A[:12], y=y[:12], capacity=4)  # capacity 4: growth is exercised
    for r in range(12, A.shape[0]):
        post.add(A[[r]], y[r])
    R = dense_prior(grid, zeta, sigma.ravel())[np.ix_(keep, keep)]
    Au = A[:, keep].toarray()
    if sigma0 > 0:
        # Eq. 11 as printed.
        Sigma = np.linalg.inv(Au.T @ Au / sigma0**2 + np.linalg.inv(R))
        mean = Sigma @ Au.T @ y / sigma0**2
    else:
        # Its σ₀ → 0 limit: the Gaussian conditioned on Φα = ỹ exactly.
        K = R @ Au.T @ np.linalg.inv(Au @ R @ Au.T)
        mean, Sigma = K @ y, R - K @ Au @ R
    # 1e-8: both sides are exact formulas; rounding grows with cond(G) ~ 1e3, and the
    # σ₀ = 0 jitter floor (1e-10 relative) perturbs the limit by ~1e-9.
    np.testing.assert_allclose(post.mean.ravel()[keep], mean, rtol=0, atol=1e-8)
    np.testing.assert_allclose(post.variance.ravel()[keep], np.diag(Sigma), rtol=0, atol=1e-8)
    # Free cells are fixed to 0 (Eq. 8): no mean, no variance.
    assert np.all(post.mean[zero] == 0) and np.all(post.variance[zero] == 0)
    # Predictive variance of a new ray = φᵀΣ̂φ + σ₀² (the bordered pivot).
    phi = A[[0]].toarray().ravel()[keep] * 0.5 + A[[1]].toarray().ravel()[keep]
    row = np.zeros(grid.n)
    row[keep] = phi
    pm, pv = post.predict(row)
    np.testing.assert_allclose(pm, phi @ mean, atol=1e-8)
    np.testing.assert_allclose(pv, phi @ Sigma @ phi + sigma0**2, atol=1e-8)


@needs_bcs
def test_rank_one_posterior_matches_bcs_posterior() -> None:
    from seethrough.solvers import bcs as bcs_module

    posterior = getattr(__import__("seethrough.solvers.bcs", fromlist=["posterior"]),
                        "posterior", None)
    if posterior is None:  # pragma: no cover - depends on the other module
        pytest.skip(f"{bcs_module.__module__} has no posterior()")
    rng = np.random.default_rng(12)
    grid, zero, sigma, A, y, _ = _problem(rng)
    post = GaussianPosterior(grid, zeta=0.4, sigma0=0.3, sigma=sigma, zero=zero)
    for r in range(A.shape[0]):
        post.add(A[[r]], y[r])
    mean, var = posterior(A, y, grid, zeta=0.4, sigma0=0.3, sigma=sigma, zero=zero)
    # 1e-8: two exact evaluations of Eq. 11 at the same hyper-parameters.
    np.testing.assert_allclose(post.mean, np.asarray(mean).reshape(grid.shape), atol=1e-8)
    np.testing.assert_allclose(post.variance, np.asarray(var).reshape(grid.shape), atol=1e-8)


def test_candidate_scores_equal_per_pair_rays() -> None:
    rng = np.random.default_rng(3)
    grid = Grid((10, 9), resolution=0.7, origin=(-1.0, 2.0))
    route = square_route(grid, n_positions=28)
    cand = CandidateSet.build(grid, route)
    pos, side = route.positions, route.side
    expected = [(a, b) for a in range(len(route)) for b in range(a + 1, len(route))
                if side[a] != side[b]]
    assert list(zip(cand.i.tolist(), cand.j.tolist(), strict=True)) == expected
    w = rng.random(grid.n)
    brute = np.array([(one_ray(grid, pos[a], pos[b]) @ w)[0] for a, b in expected])
    # 1e-12: the same in-cell lengths summed in a different order.
    np.testing.assert_allclose(cand.scores(w), brute, rtol=1e-12, atol=1e-12)
    # Eq. 20 weights from rays measured one by one.
    zero = rng.random(grid.shape) < 0.3
    meas = rng.choice(len(expected), 7, replace=False)
    c = np.zeros(grid.n)
    for k in meas:
        a, b = expected[k]
        c += one_ray(grid, pos[a], pos[b]).toarray().ravel()
    ref = np.where(zero.ravel(), 0.0, np.exp(-c))
    np.testing.assert_allclose(adhoc_weights(cand.A[meas], grid, zero=zero), ref, atol=1e-12)
    # The planner's choice is the brute-force argmax over the unmeasured pairs.
    planner = Planner(cand, rule="adhoc", zero=zero)
    for k in meas:
        planner.record(cand.A[[k]], candidate=int(k))
    scores = [(one_ray(grid, pos[a], pos[b]) @ ref)[0] if k not in meas else -np.inf
              for k, (a, b) in enumerate(expected)]
    best = int(np.argmax(scores))
    choice = planner.next_pair()
    assert choice.candidate == best
    assert {choice.p1, choice.p2} == set(expected[best])
    np.testing.assert_allclose(choice.score, scores[best], rtol=1e-12)


def test_admissible_mask_matches_pair_by_pair_check() -> None:
    rng = np.random.default_rng(5)
    grid = Grid((8, 8))
    route = square_route(grid, n_positions=24)
    pos, side = route.positions, route.side
    current = rng.uniform(-1, 9, (2, 2))
    headings = rng.uniform(-math.pi, math.pi, 2)
    d_max, rot = (5.0, 7.0), (0.9, 2.0)
    mask = admissible_pairs(route, current=current, d_max=d_max, headings=headings,
                            max_rotation=rot)

    def turn(angle: float, heading: float) -> float:
        d = (angle - heading) % (2 * math.pi)
        return min(d, 2 * math.pi - d)

    P = len(route)
    ref = np.zeros((P, P), dtype=bool)
    for a in range(P):
        for b in range(P):
            if a == b or side[a] == side[b]:
                continue
            if math.hypot(*(pos[a] - current[0])) > d_max[0]:
                continue
            if math.hypot(*(pos[b] - current[1])) > d_max[1]:
                continue
            th = math.atan2(pos[b][1] - pos[a][1], pos[b][0] - pos[a][0])
            back = math.atan2(pos[a][1] - pos[b][1], pos[a][0] - pos[b][0])
            ref[a, b] = turn(th, headings[0]) <= rot[0] and turn(back, headings[1]) <= rot[1]
    assert ref.any() and not ref.all()  # the case exercises every constraint
    np.testing.assert_array_equal(mask, ref)
    # Unlimited: every pair of different sides.
    free = admissible_pairs(route)
    np.testing.assert_array_equal(free, side[:, None] != side[None, :])


def test_tie_rule_lowest_candidate_index() -> None:
    grid = Grid((6, 6))
    # Positions 0 and 2 coincide, as do 1 and 3: the pairs (0, 1), (0, 3), (1, 2), (2, 3)
    # trace the same ray, so their scores tie exactly.
    pts = np.array([[-1.0, 1.5], [7.0, 4.5], [-1.0, 1.5], [7.0, 4.5], [3.0, -1.0]])
    route = Route(positions=pts, side=np.array([3, 1, 3, 1, 0]))
    cand = CandidateSet.build(grid, route)
    planner = Planner(cand, rule="adhoc")
    first = planner.next_pair()
    # Lexicographic candidates: (0,1) (0,3) (0,4) (1,2) (1,4) (2,3) (2,4) (3,4); the
    # longest ray, crossing the whole grid, is shared by (0,1), (0,3), (1,2), (2,3).
    assert (first.candidate, first.p1, first.p2) == (0, 0, 1)
    # After measuring (0, 1) its cells weigh less, equally for the three rays that trace
    # it again; they still score highest (checked by brute force) and tie exactly, so
    # the lowest index, (0, 3), wins.
    planner.record(cand.A[[0]], candidate=0)
    w = np.exp(-one_ray(grid, pts[0], pts[1]).toarray().ravel())
    brute = np.array([(one_ray(grid, pts[a], pts[b]) @ w)[0]
                      for a, b in zip(cand.i, cand.j, strict=True)])
    assert brute[1] == brute[3] == brute[5] == brute[1:].max()
    second = planner.next_pair()
    assert (second.candidate, second.p1, second.p2) == (1, 0, 3)
    # Both orientations admissible: the smaller total travel wins.
    planner.move(pts[1], pts[0])
    assert (planner.next_pair().p1, planner.next_pair().p2) == (3, 0)
    # Only the reverse orientation admissible: robot 1 cannot reach position 0 or 2.
    planner = Planner(cand, rule="adhoc", d_max=(1.0, math.inf))
    planner.move(pts[1], pts[4])
    ch = planner.next_pair()
    assert (ch.candidate, ch.p1, ch.p2) == (0, 1, 0)


@needs_bcs
def test_loop_is_reproducible_from_seed() -> None:
    grid = Grid((16, 16))
    route = square_route(grid, n_positions=64)
    alpha = np.zeros(grid.shape)
    alpha[5:10, 4:12] = 1.0
    kw = {"rule": "random", "method": "bcs", "n_steps": 12, "refresh_every": 6,
          "sigma0": 0.05, "initial_rate": 5.0, "bcs_options": {"max_iter": 5}}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # EM may stop at max_iter; irrelevant here
        a = adaptive_collection(alpha, grid, route, seed=7, **kw)
        b = adaptive_collection(alpha, grid, route, seed=7, **kw)
        c = adaptive_collection(alpha, grid, route, seed=8, **kw)
    np.testing.assert_array_equal(a.pairs, b.pairs)
    np.testing.assert_array_equal(a.y, b.y)
    np.testing.assert_array_equal(a.estimate, b.estimate)
    assert not np.array_equal(a.pairs, c.pairs)
    # Noise was drawn: ỹ differs from φᵀα by about σ₀.
    clean = ray_matrix(grid, a.tx, a.rx) @ alpha.ravel()
    assert 0.02 < np.std(a.y - clean) < 0.1


@needs_bcs
def test_callback_driven_loop_measures_the_chosen_pairs() -> None:
    grid = Grid((16, 16))
    route = square_route(grid, n_positions=64)
    alpha = np.zeros(grid.shape)
    alpha[3:7, 8:13] = 1.0
    calls: list[tuple[np.ndarray, np.ndarray]] = []

    def measure(p1: np.ndarray, p2: np.ndarray) -> float:
        calls.append((p1.copy(), p2.copy()))
        return float((one_ray(grid, p1, p2) @ alpha.ravel())[0])

    steps: list[int] = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = adaptive_collection(measure, grid, route, rule="variance", n_steps=6,
                                  refresh_every=3, truth=alpha, seed=1,
                                  bcs_options={"max_iter": 5},
                                  callback=lambda info: steps.append(info["step"]))
    assert len(calls) == res.y.size == res.n_initial + 6
    np.testing.assert_array_equal(np.array([c[0] for c in calls]), res.tx)
    np.testing.assert_array_equal(np.array([c[1] for c in calls]), res.rx)
    h = res.history
    chosen = np.array([list(p) for p in h["pair"].iloc[1:]])
    np.testing.assert_array_equal(chosen, res.pairs[res.n_initial:])
    assert steps == list(range(7))
    # With the truth known the NMSE is reported at every BCS step.
    est_err = np.sum((res.estimate - alpha) ** 2) / np.sum(alpha**2)
    np.testing.assert_allclose(h["nmse"].iloc[-1], est_err, rtol=1e-12)


@needs_bcs
def test_quick_experiment_rows_and_nmse() -> None:
    from experiments import adaptive

    params = dict(adaptive.EXPERIMENT.points(quick=True)[0])
    params.update(strategy="variance_bcs", shape=20, n_positions=80, max_additional=4.0,
                  em_max_iter=10)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rows, res = adaptive.run_strategy(3, **params)
    columns = {"map", "method", "sampling", "rate", "additional_rate", "sigma0", "nmse_alpha",
               "nmse_binary", "misclassified", "solve_time", "n_iter", "status"}
    assert all(columns <= set(r) for r in rows)
    assert [r["additional_rate"] for r in rows] == sorted(r["additional_rate"] for r in rows)
    assert rows[0]["additional_rate"] == 0 and rows[-1]["rate"] == pytest.approx(
        100 * res.y.size / 20**2)
    from seethrough.maps import builtin_map

    x = builtin_map("fig13", (20, 20)).astype(float)
    last = rows[-1]
    # NMSE of Sec. VI written out: ‖α̂ − α‖² / ‖α‖² with α = x, and of x̂ = U(α̂ > 0.2).
    np.testing.assert_allclose(last["nmse_alpha"],
                               ((res.estimate - x) ** 2).sum() / (x**2).sum(), rtol=1e-12)
    x_hat = (res.estimate > 0.2).astype(float)
    np.testing.assert_allclose(last["nmse_binary"], ((x_hat - x) ** 2).sum() / x.sum())
    assert last["misclassified"] == int((x_hat != x).sum())


def test_greedy_plan_updates_the_variance_between_choices() -> None:
    rng = np.random.default_rng(21)
    grid = Grid((9, 9))
    route = square_route(grid, n_positions=36)
    cand = CandidateSet.build(grid, route)
    meas = rng.choice(len(cand), 6, replace=False)
    A = cand.A[meas]
    post = GaussianPosterior(grid, zeta=0.8, sigma0=0.1, sigma=1.0, A=A, y=rng.random(6))
    planner = Planner(cand, rule="variance", posterior=post)
    for k in meas:
        planner.record(cand.A[[k]], candidate=int(k))
    R = dense_prior(grid, 0.8, np.ones(grid.n))
    Phi = cand.A.toarray()
    expected = []
    rows = A.toarray()
    taken = set(meas.tolist())
    for _ in range(3):
        # Eq. 11 covariance in measurement-space form; it does not depend on ỹ.
        G = rows @ R @ rows.T + 0.1**2 * np.eye(rows.shape[0])
        Sigma = R - R @ rows.T @ np.linalg.solve(G, rows @ R)
        score = Phi @ np.diag(Sigma)
        score[list(taken)] = -np.inf
        best = int(np.argmax(score))
        expected.append(best)
        taken.add(best)
        rows = np.vstack([rows, Phi[best]])
    var_before = post.variance
    plan = planner.plan(3)
    assert [c.candidate for c in plan] == expected
    # The planner's state is restored after planning.
    np.testing.assert_array_equal(post.variance, var_before)
    assert planner.measured.sum() == 6


def test_plan_command_json_is_greedy_adhoc(tmp_path) -> None:
    import json

    from seethrough.cli import main
    from seethrough.measurements import measurement_frame, write_measurements

    rng = np.random.default_rng(4)
    grid = Grid((12, 12))
    route = square_route(grid, n_positions=32)
    pos, side = route.positions, route.side
    pairs = [(a, b) for a in range(32) for b in range(a + 1, 32) if side[a] != side[b]]
    meas = [pairs[k] for k in rng.choice(len(pairs), 5, replace=False)]
    tx = np.array([pos[a] for a, _ in meas])
    rx = np.array([pos[b] for _, b in meas])
    csv = tmp_path / "meas.csv"
    write_measurements(csv, measurement_frame(tx, rx, rng.normal(-60, 3, 5)))
    out = tmp_path / "next.json"
    code = main(["plan", "--grid", "12,12,1", "--n-positions", "32", "--measurements",
                 str(csv), "--rule", "adhoc", "--k", "2", "--json", str(out)])
    assert code == 0
    got = json.loads(out.read_text())["pairs"]
    # Brute force: Eq. 20 over unmeasured pairs, the first choice counted before the second.
    c = sum(one_ray(grid, pos[a], pos[b]).toarray().ravel() for a, b in meas)
    done = set(meas)
    for entry in got:
        scores = [(one_ray(grid, pos[a], pos[b]) @ np.exp(-c))[0]
                  if (a, b) not in done else -np.inf for a, b in pairs]
        best = pairs[int(np.argmax(scores))]
        assert {entry["p1"], entry["p2"]} == set(best)
        np.testing.assert_allclose(entry["score"], max(scores), rtol=1e-9)  # JSON rounding
        c = c + one_ray(grid, pos[best[0]], pos[best[1]]).toarray().ravel()
        done.add(best)
    assert set(got[0]) == {"rank", "p1", "p2", "tx_x", "tx_y", "rx_x", "rx_y", "score"}
    # Current positions far from the route: refused, naming the option.
    assert main(["plan", "--grid", "12,12,1", "--n-positions", "32", "--measurements",
                 str(csv), "--rule", "adhoc", "--position", "100", "100", "200", "200"]) == 2
