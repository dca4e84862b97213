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
