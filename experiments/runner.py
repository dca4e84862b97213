"""Running experiments: serial, joblib processes, or a Dask distributed cluster.

Every finished task is appended to the results file at once (CSV, one
``write`` per task, flushed and synced), so a killed run loses at most the
tasks in flight, and ``resume=True`` skips the tasks already in the file.
Task seeds come from :func:`experiments.registry.trial_seed`, so a table does
not depend on the number of workers or the backend.
"""

from __future__ import annotations

import csv
import io
import json
import os
import sys
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd

from experiments.registry import Experiment, get, trial_seed

RESULTS_NAME = "results.csv"


def task_key(params: dict[str, Any], trial: int) -> str:
    """A stable identifier of one task, from its parameters and trial index."""
    text = json.dumps(params, sort_keys=True, default=str) + f"#{trial}"
    return f"{zlib.crc32(text.encode('utf-8')):08x}-{trial}"


def _tasks(exp: Experiment, trials: int, quick: bool) -> list[tuple[str, int, dict[str, Any]]]:
    out = []
    for params in exp.points(quick=quick):
        for trial in range(trials):
            out.append((task_key(params, trial), trial, params))
    return out


def run_task(exp_name: str, trial_fn: Any, key: str, trial: int,
             params: dict[str, Any]) -> list[dict[str, Any]]:
    """Run one task and return its rows (module level so that workers can import it)."""
    seed = trial_seed(exp_name, trial)
    result = trial_fn(seed=seed, **params)
    rows = result if isinstance(result, list) else [result]
    out = []
    for row in rows:
        full = {"experiment": exp_name, "task": key, "trial": trial, "seed": seed}
        full.update(params)
        full.update(row)
        out.append(full)
    return out


class _ResultsFile:
    """Append-only CSV whose header widens when new columns appear."""

    def __init__(self, path: Path, columns: list[str]) -> None:
        self.path = path
        self.columns = columns

    def append(self, rows: list[dict[str, Any]]) -> None:
        if not rows:
            # A task that produced no rows leaves no trace; --resume runs it again.
            return
        new = [c for r in rows for c in r if c not in self.columns]
        if new:
            self.columns += list(dict.fromkeys(new))
            if self.path.exists():
                old = pd.read_csv(self.path)
                tmp = self.path.with_name(self.path.name + ".tmp")
                old.reindex(columns=self.columns).to_csv(tmp, index=False)
                os.replace(tmp, self.path)
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=self.columns, lineterminator="\n")
        if not self.path.exists() or self.path.stat().st_size == 0:
            writer.writeheader()
        for row in rows:
            writer.writerow({k: _plain(v) for k, v in row.items()})
        with open(self.path, "a", encoding="utf-8") as fh:
            fh.write(buf.getvalue())
            fh.flush()
            os.fsync(fh.fileno())


def _plain(value: Any) -> Any:
    if isinstance(value, list | tuple | dict):
        return json.dumps(value)
    return value


def _repair_tail(path: Path) -> None:
    """Drop a last line cut short by a kill (the file must end with a newline)."""
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        path.write_bytes(data[: data.rfind(b"\n") + 1])


def _done_keys(path: Path) -> tuple[set[str], list[str]]:
    if not path.exists() or path.stat().st_size == 0:
        return set(), []
    _repair_tail(path)
    df = pd.read_csv(path)
    return set(df["task"].astype(str)), list(df.columns)


DASK_TIMEOUT = "10s"
"""How long to wait for the Dask scheduler before giving up."""


def _dask_client(address: str) -> Any:
    """A client of the scheduler at ``address``, or a ValueError naming ``dask``."""
    from distributed import Client

    try:
        return Client(address, timeout=DASK_TIMEOUT)
    except (OSError, ValueError, TimeoutError) as exc:
        msg = (f"dask: expected the address of a running Dask scheduler (tcp://HOST:PORT), "
               f"got {address!r}, which gave: {exc}")
        raise ValueError(msg) from exc


def _iter_results(exp: Experiment, todo: list[tuple[str, int, dict[str, Any]]], *, jobs: int,
                  client: Any = None) -> Iterator[list[dict[str, Any]]]:
    if client is not None:
        from distributed import as_completed

        futures = [client.submit(run_task, exp.name, exp.trial, k, t, p, pure=False)
                   for k, t, p in todo]
        for fut in as_completed(futures):
            yield fut.result()
    elif jobs == 1:
        for k, t, p in todo:
            yield run_task(exp.name, exp.trial, k, t, p)
    else:
        from joblib import Parallel, delayed

        parallel = Parallel(n_jobs=jobs, return_as="generator_unordered")
        yield from parallel(delayed(run_task)(exp.name, exp.trial, k, t, p) for k, t, p in todo)


def run_experiment(
    experiment: str | Experiment,
    *,
    trials: int | None = None,
    jobs: int = 1,
    dask: str | None = None,
    out: str | os.PathLike[str] | None = None,
    resume: bool = False,
    force: bool = False,
    quick: bool = False,
    progress: bool = True,
) -> pd.DataFrame:
    """Run every task of an experiment and return the tidy table.

    Parameters
    ----------
    experiment : str or Experiment
        A registered name or an :class:`~experiments.registry.Experiment`.
    trials : int, optional
        Trials per grid point (default: the experiment's, or its quick one).
    jobs : int
        joblib worker processes on this machine (1 = in this process).
    dask : str, optional
        Address of a Dask distributed scheduler (``tcp://HOST:PORT``); overrides
        ``jobs``.
    out : path, optional
        Folder for ``results.csv``; without it nothing is written.
    resume : bool
        Skip the tasks already in ``out/results.csv``.
    force : bool
        Start afresh, replacing an existing ``results.csv``.
    quick : bool
        Use the experiment's quick grid (CI).
    progress : bool
        Show a progress bar on stderr (tasks done, rate, time left).

    Returns
    -------
    pandas.DataFrame
        One row per trial (or per row a trial returns), in task order.
    """
    exp = get(experiment) if isinstance(experiment, str) else experiment
    if trials is None:
        trials = exp.quick_trials if quick else exp.trials
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        msg = f"trials: expected a positive whole number, got {trials!r}"
        raise ValueError(msg)
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs == 0 or jobs < -1:
        msg = f"jobs: expected a positive whole number or -1 (all cores), got {jobs!r}"
        raise ValueError(msg)
    tasks = _tasks(exp, trials, quick)
    order = {k: i for i, (k, _, _) in enumerate(tasks)}
    # The scheduler is reached before anything is written (no empty output folder).
    client = _dask_client(dask) if dask else None
    try:
        return _run(exp, tasks, order, jobs=jobs, client=client, out=out, resume=resume,
                    force=force, progress=progress)
    finally:
        if client is not None:
            client.close()


def _run(exp: Experiment, tasks: list[tuple[str, int, dict[str, Any]]], order: dict[str, int],
         *, jobs: int, client: Any, out: str | os.PathLike[str] | None, resume: bool,
         force: bool, progress: bool) -> pd.DataFrame:
    results_file = None
    done: set[str] = set()
    rows: list[dict[str, Any]] = []
    if out is not None:
        out_dir = Path(out)
        out_dir.mkdir(parents=True, exist_ok=True)
        path = out_dir / RESULTS_NAME
        if path.exists() and not resume:
            if not force:
                msg = (f"{path} already exists; pass resume=True (--resume) to continue it "
                       "or force=True (--force) to start afresh")
                raise FileExistsError(msg)
            path.unlink()
        done, columns = _done_keys(path)
        if done:
            old = pd.read_csv(path)
            rows.extend(old[old["task"].isin(order)].to_dict("records"))
        results_file = _ResultsFile(path, columns)
    todo = [t for t in tasks if t[0] not in done]
    from tqdm.auto import tqdm

    bar = tqdm(total=len(tasks), initial=len(tasks) - len(todo), desc=exp.name, unit="trial",
               file=sys.stderr, disable=not progress)
    try:
        for task_rows in _iter_results(exp, todo, jobs=jobs, client=client):
            if results_file is not None:
                results_file.append(task_rows)
            rows.extend(task_rows)
            bar.update(1)
    finally:
        bar.close()
    df = pd.DataFrame(rows)
    if df.empty:
        return df
    df["_order"] = df["task"].map(order)
    return df.sort_values(["_order"], kind="stable").drop(columns="_order").reset_index(drop=True)
