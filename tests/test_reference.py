"""The stored reference problems load, and their solutions check out with plain numpy.

Every stored x is re-evaluated here with an implementation written for this
test (numpy rolls / diffs, a dense prior), not with formulations' code.
"""

from __future__ import annotations

import json
import re
from datetime import datetime

import numpy as np
import pytest
import scipy.sparse as sp

from formulations import reference

NAMES = reference.list_problems()
TV_KEY = re.compile(r"^(anisotropic|isotropic)-(equality|ball|penalty)-(periodic|neumann)"
                    r"(-zero)?(-nonneg)?$")
BCS_KEY = re.compile(r"^bcs-(noiseless|noisy)-zeta[0-9.]+(-zero)?(-nonneg)?$")


def _tv(X: np.ndarray, norm: str, boundary: str) -> float:
    """Eq. 16 with numpy: the usual circular difference (|.| is sign-blind) or a zero last one."""
    if boundary == "periodic":
        dx = np.roll(X, -1, axis=1) - X
        dy = np.roll(X, -1, axis=0) - X
    else:
        dx = np.diff(X, axis=1, append=X[:, -1:])
        dy = np.diff(X, axis=0, append=X[-1:, :])
    if norm == "anisotropic":
        return float(np.abs(dx).sum() + np.abs(dy).sum())
    return float(np.sqrt(dx**2 + dy**2).sum())


def test_library_is_small_and_complete(repo_root):
    assert 5 <= len(NAMES) <= 7
    files = list((repo_root / "reference").glob("*"))
    assert sum(f.stat().st_size for f in files) < 5 * 1024**2
    assert (repo_root / "reference" / "README.md").exists()
    shapes = {tuple(reference.load(n).grid.shape) for n in NAMES}
    assert min(shapes) == (16, 16) and max(shapes) == (64, 64)


@pytest.mark.parametrize("name", NAMES)
def test_problem_loads_with_provenance(name, repo_root):
    with np.load(repo_root / "reference" / f"{name}.npz", allow_pickle=False) as data:
        assert all(data[k].dtype != object for k in data.files)
    meta = json.loads((repo_root / "reference" / f"{name}.json").read_text())
    for field in ("format_version", "created", "command", "versions", "grid", "map", "strategy",
                  "rate", "m", "seed", "sigma0", "eps", "mu", "solver_settings", "solutions"):
        assert field in meta, field
    datetime.fromisoformat(meta["created"])
    assert {"cvxpy", "clarabel", "numpy"} <= set(meta["versions"])

    ref = reference.load(name)
    m, n = ref.A.shape
    assert isinstance(ref.A, sp.csr_array) and n == ref.grid.n and m == meta["m"]
    assert ref.b.shape == (m,) and ref.zero.shape == ref.grid.shape and ref.zero.dtype == bool
    # The data are Φα (+ noise of the stated σ0) for the stored truth.
    misfit = np.linalg.norm(ref.b - ref.A @ ref.truth.ravel())
    if meta["sigma0"] == 0:
        assert misfit <= 1e-12 * np.linalg.norm(ref.b)
    else:
        assert 0.5 < misfit / (meta["sigma0"] * np.sqrt(m)) < 1.5  # a χ_m draw, m ≥ 77
    tv_keys = [k for k in ref.solutions if TV_KEY.match(k)]
    base = {k for k in tv_keys if not k.endswith(("-zero", "-nonneg"))}
    assert len(base) == 12
    assert all(TV_KEY.match(k) or BCS_KEY.match(k) for k in ref.solutions)
    assert {"bcs-noiseless-zeta0.2", "bcs-noisy-zeta0.2", "bcs-noiseless-zeta2",
            "bcs-noisy-zeta2"} <= set(ref.solutions)
    for rec in meta["solutions"]:
        for field in ("key", "kind", "options", "status", "solver", "solver_version"):
            assert field in rec, (rec["key"], field)
        if rec["status"] != "infeasible":
            assert {"certificate", "solver_settings", "cvxpy_version", "n_iter"} <= set(rec)


def test_zero_and_nonneg_variants_exist_somewhere():
    keys = {k for n in NAMES for k in reference.load(n).solutions}
    assert any(k.endswith("-zero") for k in keys) and any(k.endswith("-nonneg") for k in keys)


def _distance_from_range(A: sp.csr_array, b: np.ndarray) -> float:
    """‖b − P b‖ with P the projector on range(A) = range(A Aᵀ) (an m × m eigenproblem)."""
    gram = (A @ A.T).toarray()
    values, vectors = np.linalg.eigh(gram)
    basis = vectors[:, values > 1e-10 * values.max()]
    return float(np.linalg.norm(b - basis @ (basis.T @ b)))


@pytest.mark.parametrize("name", NAMES)
def test_stored_tv_solutions_reproduce_objective_and_residual(name):
    ref = reference.load(name)
    b_norm = np.linalg.norm(ref.b)
    off_range = None
    for key, sol in ref.solutions.items():
        if sol.kind != "tv":
            continue
        opts = sol.record["options"]
        if sol.status == "infeasible":
            # Independent check of the verdict: b is not in the range of A.
            assert opts["constraint"] == "equality" and not opts["nonneg"], key
            if off_range is None:
                off_range = _distance_from_range(ref.A, ref.b)
            assert off_range > 1e-6 * b_norm, key
            assert "ball" in sol.record["message"]
            continue
        x = sol.x
        residual = np.linalg.norm(ref.A @ x.ravel() - ref.b)
        value = _tv(x, opts["norm"], opts["boundary"])
        if opts["constraint"] == "penalty":
            value += opts["mu"] / 2 * residual**2
        # 1e-10: the same float64 x summed in another order.
        assert value == pytest.approx(sol.objective, rel=1e-10), key
        assert residual == pytest.approx(sol.record["data_residual"], rel=1e-8, abs=1e-12), key
        if opts["constraint"] == "equality":
            assert residual <= 1e-7 * b_norm, key  # Clarabel feasibility 1e-9, relative
        if opts["constraint"] == "ball":
            assert residual <= opts["eps"] * (1 + 1e-7), key
        if opts["zero"]:
            assert np.all(x[ref.zero] == 0), key
        if opts["nonneg"]:
            assert x.min() >= 0, key
        cert = sol.record["certificate"]
        assert cert["relative_gap"] <= 1e-6 and cert["primal_residual"] <= 1e-7 * b_norm, key


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_stored_bcs_solutions_reproduce_objective(name, full):
    ref = reference.load(name)
    if ref.grid.n > 1024 and not full:
        pytest.skip("64 x 64 priors checked with --full (dense 4096 x 4096 solves)")
    iy, ix = np.divmod(np.arange(ref.grid.n), ref.grid.nx)
    cx = ref.grid.origin[0] + (ix + 0.5) * ref.grid.resolution
    cy = ref.grid.origin[1] + (iy + 0.5) * ref.grid.resolution
    distance = np.hypot(cx[:, None] - cx[None, :], cy[:, None] - cy[None, :])
    for key, sol in ref.solutions.items():
        if sol.kind != "bcs" or sol.status == "infeasible":
            continue
        opts = sol.record["options"]
        keep = ~ref.zero.ravel() if opts["zero"] else np.ones(ref.grid.n, bool)
        R = opts["sigma"] ** 2 * np.exp(-distance[np.ix_(keep, keep)] / opts["zeta"])
        alpha = sol.x.ravel()
        assert np.all(alpha[~keep] == 0), key
        residual = ref.b - ref.A @ alpha
        value = 0.5 * alpha[keep] @ np.linalg.solve(R, alpha[keep])
        if opts["sigma0"] > 0:
            value += residual @ residual / (2 * opts["sigma0"] ** 2)
        else:
            assert np.linalg.norm(residual) <= 1e-7 * np.linalg.norm(ref.b), key
        # 1e-6: R⁻¹ applied by a dense solve here, through the Cholesky factor when stored.
        assert value == pytest.approx(sol.objective, rel=1e-6), key
        if opts["nonneg"]:
            assert alpha.min() >= -1e-9, key
        assert sol.record["certificate"]["relative_gap"] <= 1e-6, key
