"""Every registered experiment runs from the command line in its quick mode (as in CI)."""

from __future__ import annotations

import pandas as pd
import pytest

from experiments import registry
from experiments.runner import RESULTS_NAME
from seethrough.cli import main


@pytest.mark.slow
@pytest.mark.parametrize("name", registry.names())
def test_experiment_runs_from_the_cli_in_quick_mode(name: str, tmp_path) -> None:
    out = tmp_path / name
    assert main(["experiment", name, "--quick", "--trials", "1", "--out", str(out),
                 "--quiet"]) == 0
    df = pd.read_csv(out / RESULTS_NAME)
    exp = registry.get(name)
    # One trial per quick grid point, each task present once in the file.
    assert df["task"].nunique() == len(exp.points(quick=True))
    assert set(df["experiment"]) == {name}
    missing = [m for m in exp.metrics if m not in df.columns]
    assert not missing, missing
