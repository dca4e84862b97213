"""The randomized comparison of the fast TV solver with cvxpy (experiments.random_problems)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("formulations")

from experiments.random_problems import random_tv_problem, random_tv_trial  # noqa: E402


def test_a_problem_is_a_function_of_its_seed() -> None:
    one, two = random_tv_problem(7, "ball"), random_tv_problem(7, "ball")
    assert (one["A"] != two["A"]).nnz == 0
    np.testing.assert_array_equal(one["b"], two["b"])
    assert one["kwargs"]["eps"] == two["kwargs"]["eps"]
    other = random_tv_problem(8, "ball")
    assert other["A"].shape != one["A"].shape or (other["A"] != one["A"]).nnz > 0


def test_constraint_is_validated() -> None:
    with pytest.raises(ValueError, match="constraint"):
        random_tv_problem(0, "box")


@pytest.mark.parametrize("constraint", ["equality", "ball", "penalty"])
def test_fast_and_cvxpy_agree_and_every_bound_is_below_the_optimum(constraint) -> None:
    """On the first random problems of each constraint: infeasible for both or for
    neither; where cvxpy is certified optimal, the fast solver's certified lower bound
    is not above its optimum, and a certified fast objective is within 1e-4 of it."""
    for seed in range(6):
        row = random_tv_trial(seed, constraint=constraint)
        assert (row["fast_status"] == "infeasible") == (row["ref_status"] == "infeasible")
        if row["ref_status"] != "optimal":
            continue
        assert row["bound_ok"] in (True, None)
        if row["fast_status"] == "optimal":
            assert row["rel_diff"] <= 1e-4, row


def test_a_bound_above_cvxpys_default_optimum_is_judged_by_a_tight_solve() -> None:
    """Data of 1e-6 (seed 4088730411, isotropic f ≥ 0 equality with a row of zero cells):
    Clarabel at its defaults misses A f = b by 4.6e-6 of ‖b‖ and returns an objective 8.4e-6
    below the fast solver's certified bound.  The problem scaled to ‖b‖ = 1 and solved at
    tolerances of 1e-12 has its optimum above that bound (the bound is right), which is the
    trial's verdict."""
    import formulations
    from experiments.random_problems import _bound_below

    p = random_tv_problem(4088730411, "equality")
    A, b, grid, kw = p["A"], p["b"], p["grid"], p["kwargs"]
    row = random_tv_trial(4088730411, constraint="equality")
    loose = formulations.tv(A, b, grid, **kw)
    assert _bound_below(row["lower_bound"], loose.objective) is False
    assert row["ref_tight_status"] in ("optimal", "optimal_inaccurate")
    assert row["lower_bound"] <= row["ref_tight_objective"]
    assert abs(row["ref_tight_objective"] - row["fast_objective"]) <= 1e-6 * row["fast_objective"]
    assert row["bound_ok"] is True and row["false_certificate"] == 0.0


def test_the_tight_reference_undoes_the_scaling_of_each_constraint() -> None:
    """The scaled second solve gives each problem's own optimum back (the ball's radius and
    the penalty's weight scaled with b), against the unscaled default solve, on problems
    where the default is accurate."""
    import formulations
    from experiments.random_problems import _tight_reference

    for constraint in ("equality", "ball", "penalty"):
        checked = 0
        for seed in range(40):
            p = random_tv_problem(seed, constraint)
            A, b, grid, kw = p["A"], p["b"], p["grid"], p["kwargs"]
            if p["data"] not in ("consistent", "noisy"):
                continue
            try:
                ref = formulations.tv(A, b, grid, **kw)
            except formulations.InfeasibleProblemError:
                continue
            if ref.status != "optimal" or not ref.objective > 1e-3:
                continue
            status, objective = _tight_reference(A, b, grid, kw)
            assert status in ("optimal", "optimal_inaccurate")
            assert abs(objective - ref.objective) <= 1e-6 * ref.objective, (constraint, seed)
            checked += 1
            if checked == 2:
                break
        assert checked == 2, constraint
