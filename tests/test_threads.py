"""The choice between all numba threads and one (seethrough.solvers._threads)."""

from __future__ import annotations

import functools
import importlib
import warnings

import numba
import numpy as np
import pytest

from seethrough import ConvergenceWarning, Grid
from seethrough.rays import ray_matrix
from seethrough.sampling import sample
from seethrough.solvers import _threads, bcs, tv
from seethrough.solvers import _tv_data as tv_data

bcs_module = importlib.import_module("seethrough.solvers.bcs")  # the name is the function

two_threads = pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2,
                                 reason="needs two numba threads")


class _Kernel:
    """A kernel whose time (on a fake clock) depends on the numba thread count."""

    def __init__(self, cost_all: float, cost_one: float) -> None:
        self.now = 0.0
        self.cost = {True: cost_all, False: cost_one}
        self.seen: list[int] = []

    def clock(self) -> float:
        return self.now

    def __call__(self, value: int) -> int:
        threads = numba.get_num_threads()
        self.seen.append(threads)
        self.now += self.cost[threads > 1]
        return value


@two_threads
def test_the_faster_choice_is_taken_and_the_other_is_probed():
    n_all = numba.get_num_threads()
    kernel = _Kernel(cost_all=1.0, cost_one=0.1)  # a busy second core
    choice = _threads.ThreadChoice(probe_every=8, burst=2, clock=kernel.clock)
    assert [choice(kernel, k) for k in range(20)] == list(range(20))
    # Calls 0-1 try all threads, 2-3 one (the second of each timed), then one thread
    # except for the probes of all threads, two calls from every eighth.
    expected = [n_all, n_all, 1, 1] + [n_all if k % 8 < 2 else 1 for k in range(4, 20)]
    assert kernel.seen == expected
    assert choice.choice == "one"
    assert numba.get_num_threads() == n_all  # restored after every call
    # The second core is free again: the next probe (calls 24-25) notices, and from
    # then on all threads run, except for the probe of one thread at 32-33.
    kernel.cost = {True: 0.05, False: 0.1}
    kernel.seen.clear()
    for k in range(20, 40):
        choice(kernel, k)
    assert kernel.seen == [1] * 4 + [n_all] * 8 + [1] * 2 + [n_all] * 6
    assert choice.choice == "all"


@two_threads
def test_the_first_call_after_a_change_is_not_timed():
    # Waking the second thread costs the first two-thread call after one-thread ones:
    # that call must not decide.
    n_all = numba.get_num_threads()
    kernel = _Kernel(cost_all=0.05, cost_one=0.1)
    choice = _threads.ThreadChoice(probe_every=8, burst=2, clock=kernel.clock)

    def slow_after_change(value: int) -> int:
        before = len(kernel.seen)
        out = kernel(value)
        if before and kernel.seen[-2] != kernel.seen[-1]:
            kernel.now += 10.0  # the transition
        return out

    for k in range(40):
        choice(slow_after_change, k)
    # Steady two-thread calls are faster, so they are chosen despite the transitions.
    assert choice.choice == "all"
    assert kernel.seen[4:] == [1 if k % 8 < 2 else n_all for k in range(4, 40)]


@two_threads
def test_forced_choices_and_bad_arguments():
    kernel = _Kernel(cost_all=1.0, cost_one=0.1)
    for force, threads in (("all", numba.get_num_threads()), ("one", 1)):
        kernel.seen.clear()
        forced = _threads.ThreadChoice(force=force, clock=kernel.clock)
        for k in range(10):
            forced(kernel, k)
        assert kernel.seen == [threads] * 10
        assert forced.choice == force
    with pytest.raises(ValueError, match="force"):
        _threads.ThreadChoice(force="two")
    with pytest.raises(ValueError, match="probe_every"):
        _threads.ThreadChoice(probe_every=4, burst=4)
    with pytest.raises(ValueError, match="burst"):
        _threads.ThreadChoice(burst=1)
    with pytest.raises(ValueError, match="weight"):
        _threads.ThreadChoice(weight=0.0)


def _box_rays(shape: tuple[int, int], m: int, seed: int, rows: slice, cols: slice):
    """Random rays over a grid with one rectangular obstacle: (grid, A, noiseless data)."""
    grid = Grid(shape)
    tx, rx = sample(grid, "random", m=m, seed=seed)
    A = ray_matrix(grid, tx, rx)
    alpha = np.zeros(grid.shape)
    alpha[rows, cols] = 1.0
    return grid, A, A @ alpha.ravel()


def _forced(monkeypatch, module, force: str) -> list[int]:
    """Make ``module`` use a forced choice; returns a list that counts the calls made."""
    made: list[int] = []

    class Forced(_threads.ThreadChoice):
        __slots__ = ()

        def __call__(self, fn, *args):
            made.append(1)
            return super().__call__(fn, *args)

    if hasattr(module, "ThreadChoice"):
        monkeypatch.setattr(module, "ThreadChoice", functools.partial(Forced, force=force))
    else:
        monkeypatch.setattr(module, "shared_choice",
                            lambda kind, n, **options: Forced(force=force))
    return made


@two_threads
@pytest.mark.parametrize("constraint", ["equality", "ball"])
def test_tv_gives_the_same_bits_on_one_thread_and_on_all(monkeypatch, constraint):
    # 384 rays (the two-task product needs more than 128) and enough solves for the
    # Gram solver to switch to the explicit inverse (after 44), whose product is the
    # kernel whose threads are chosen: a tolerance the run cannot reach keeps it solving.
    grid, A, b = _box_rays((40, 40), 384, 3, slice(10, 25), slice(8, 30))
    kwargs = {"eps": 0.05 * float(np.linalg.norm(b))} if constraint == "ball" else {}
    if constraint == "ball":
        # The ball's second stage (after 100 iterations) works with an eigendecomposition,
        # not the Gram solver: the first stage runs all 150 here.
        monkeypatch.setattr(importlib.import_module("seethrough.solvers.tv"), "_SPLIT_AFTER",
                            10**9)
    out, calls = {}, {}
    for force in ("one", "all"):
        calls[force] = _forced(monkeypatch, tv_data, force)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            out[force] = tv(A, b, grid, constraint=constraint, max_iter=150, tol=1e-15,
                            **kwargs)
    assert len(calls["one"]) == len(calls["all"]) > 10
    assert out["one"].n_iter == out["all"].n_iter
    assert np.array_equal(out["one"].x, out["all"].x)
    assert out["one"].objective == out["all"].objective


@two_threads
def test_bcs_gives_the_same_bits_on_one_thread_and_on_all(monkeypatch):
    grid, A, y = _box_rays((24, 24), 200, 5, slice(5, 15), slice(4, 18))
    out, calls = {}, {}
    for force in ("one", "all"):
        calls[force] = _forced(monkeypatch, bcs_module, force)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out[force] = bcs(A, y, grid, zeta=2.0, max_iter=12)
    assert out["one"].n_iter == out["all"].n_iter == 12
    assert len(calls["one"]) == len(calls["all"]) == 12
    assert np.array_equal(out["one"].x, out["all"].x)
    assert np.array_equal(out["one"].variance, out["all"].variance)
    assert out["one"].sigma0 == out["all"].sigma0


def test_shared_choice_is_one_chooser_per_kind_and_size_class():
    a = _threads.shared_choice("test kind", 600, burst=3, probe_every=10)
    assert _threads.shared_choice("test kind", 1000) is a  # 600 and 1000: both 2^9..2^10-1
    assert a.burst == 3  # made with the first call's options
    assert _threads.shared_choice("test kind", 1100) is not a
    assert _threads.shared_choice("other kind", 600) is not a
