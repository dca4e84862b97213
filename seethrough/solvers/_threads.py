"""All numba threads or one, chosen by timing, for a kernel called many times (private).

The two-task kernels of ``_lapack_pair`` (and the ``prange`` loops of the BCS
kernels) assume the second core is free.  When it is not — another job on a
2-core machine, or two joblib workers each running a solver — every parallel
region waits for a thread the scheduler has not run yet, about one time slice.
Measured on 2 cores with another solver process running: the symmetric
product of the TV data step at m = 614 took 7.7 ms on two threads against
0.05 ms on one (0.03 ms on two when the machine is idle); at m = 2,458 the
mean was 2.4 ms against 1.1 (0.6 ms idle).  A 64² noisy (``"ball"``) TV solve
then took 11 s instead of about 2.5 s.

:class:`ThreadChoice` runs the kernel on one thread or on all of them,
whichever has been faster lately: an exponentially weighted mean of each
choice's wall time, the other choice tried again for a few calls in a row
every ``probe_every`` calls so that a change of load is noticed.  Only calls
that follow a call made the same way are timed: the first call after a
change pays for waking the second thread (or finds its data out of cache),
which the steady state does not (measured in the ADMM loop at m = 614 on an
idle machine: a lone two-thread call among one-thread ones took 0.125 ms,
and the choice it suggested made the run 5-10 % slower than two threads
throughout).  Each BCS run has a chooser of its own; the TV Gram product and
the factorisations of ``_lapack_pair`` share one per kind and size class
across the process (:func:`shared_choice`), so that a program that solves
many problems of a size learns the choice once: a fresh chooser spends its
first calls on trials, and under load each trial on two threads waits for the
busy core (measured at 64² coordinated rays, 23 products per solve, with other
jobs on the second core: the products of five solves took 140 ms with a
chooser per solve, 18 ms with the shared one).  The kernels it is used for
give the same bits on any number of threads (their split into tasks depends
only on the sizes; ``tests/test_lapack_pair.py`` and ``tests/test_threads.py``
check this), so the choice changes the time, never the result.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any, TypeVar

import numba

T = TypeVar("T")


class ThreadChoice:
    """Call a parallel kernel on all numba threads or on one, whichever is faster now.

    Parameters
    ----------
    probe_every : int, default 64
        Every this many calls the choice that is not the current best runs for
        ``burst`` calls in a row (``burst - 1`` of them timed).
    burst : int, default 4
        Length of a probe (and of the first trial of each choice), ≥ 2.
    weight : float, default 0.25
        Weight of the newest time in each choice's running mean.
    force : {None, "all", "one"}
        Always the given choice (for tests and measurements).
    clock : callable, default time.perf_counter
        The timer (seconds).
    """

    __slots__ = ("burst", "calls", "clock", "cost", "force", "last", "probe_every",
                 "updated", "weight")

    def __init__(self, *, probe_every: int = 64, burst: int = 4, weight: float = 0.25,
                 force: str | None = None,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        if force not in (None, "all", "one"):
            msg = f"force: expected None, 'all' or 'one', got {force!r}"
            raise ValueError(msg)
        if not (isinstance(burst, int) and burst >= 2):
            msg = f"burst: expected an integer >= 2, got {burst!r}"
            raise ValueError(msg)
        if not (isinstance(probe_every, int) and probe_every > burst):
            msg = f"probe_every: expected an integer > burst = {burst}, got {probe_every!r}"
            raise ValueError(msg)
        if not 0.0 < weight <= 1.0:
            msg = f"weight: expected a number in (0, 1], got {weight!r}"
            raise ValueError(msg)
        self.probe_every = probe_every
        self.burst = burst
        self.weight = weight
        self.force = force
        self.clock = clock
        self.cost = {True: math.nan, False: math.nan}  # keyed by "parallel"
        self.updated = {True: -1, False: -1}  # the call that last timed each choice
        self.last: bool | None = None  # how the previous call ran
        self.calls = 0

    def _parallel(self) -> bool:
        if self.force is not None:
            return self.force == "all"
        k = self.calls
        if k < 2 * self.burst:  # first trials: a burst of each
            return k < self.burst
        best = self.choice == "all"
        return (not best) if k % self.probe_every < self.burst else best

    def __call__(self, fn: Callable[..., T], *args: Any) -> T:
        """``fn(*args)`` with the thread count chosen (and restored afterwards)."""
        n_all = numba.get_num_threads()
        if n_all == 1:
            return fn(*args)
        parallel = self._parallel()
        if not parallel:
            numba.set_num_threads(1)
        t = self.clock()
        try:
            return fn(*args)
        finally:
            dt = self.clock() - t
            if not parallel:
                numba.set_num_threads(n_all)
            if self.last is parallel:  # a steady-state call: timed
                old = self.cost[parallel]
                # A mean last updated before the latest probe is stale: replaced.
                stale = math.isnan(old) or self.calls - self.updated[parallel] > self.burst + 2
                self.cost[parallel] = dt if stale else old + self.weight * (dt - old)
                self.updated[parallel] = self.calls
            self.last = parallel
            self.calls += 1

    @property
    def choice(self) -> str:
        """The choice regular calls make now: ``"all"`` or ``"one"``."""
        if self.force is not None:
            return self.force
        return "one" if self.cost[False] < self.cost[True] else "all"


_SHARED: dict[tuple[str, int], ThreadChoice] = {}


def shared_choice(kind: str, n: int, **options: Any) -> ThreadChoice:
    """The process's chooser for kernels of ``kind`` on n rows (n within a factor of 2).

    Made with ``options`` (see :class:`ThreadChoice`) at the first call for a key.
    """
    key = (kind, int(n).bit_length())
    choice = _SHARED.get(key)
    if choice is None:
        choice = _SHARED[key] = ThreadChoice(**options)
    return choice
