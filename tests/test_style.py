"""The code base is ruff clean and keeps its dependency direction."""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import pytest

from tests.conftest import REPO


def test_ruff_clean() -> None:
    if importlib.util.find_spec("ruff") is None:
        pytest.skip("ruff is not installed (pip install '.[test]')")
    result = subprocess.run(
        [sys.executable, "-m", "ruff", "check", "seethrough", "formulations", "experiments",
         "tests"],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 0, result.stdout + result.stderr


def test_library_never_imports_formulations_or_experiments() -> None:
    # The CLI may import them lazily inside functions; module level imports are forbidden.
    offenders = []
    for path in (REPO / "seethrough").rglob("*.py"):
        for lineno, line in enumerate(path.read_text().splitlines(), 1):
            if line.startswith(("import formulations", "from formulations", "import experiments",
                                "from experiments")):
                offenders.append(f"{path.relative_to(REPO)}:{lineno}")
    assert not offenders, offenders


def test_core_import_is_light() -> None:
    code = (
        "import sys, seethrough, seethrough.grid, seethrough.solution;"
        "heavy = [m for m in ('cvxpy', 'matplotlib', 'dask', 'numba') if m in sys.modules];"
        "print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
