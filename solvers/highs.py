"""Solve a cvxpy problem with HiGHS without its banner on standard output.

HiGHS prints a copyright banner to file descriptor 1 the first time a process creates a solver,
whatever the options say; on ``python -m solvers assign --json`` that would corrupt the JSON.
The banner is written by C code, so ``sys.stdout`` redirection does not catch it: the file
descriptor itself is pointed at /dev/null for the duration of the solve.

HiGHS runs branch and bound on a process-wide pool of worker threads. A forked child (a
process pool's worker, mutmut's run of a mutant) inherits the pool's bookkeeping but not its
threads, and its first MILP waits for them for ever; so each child starts a pool of its own.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import warnings
from collections.abc import Iterator
from typing import Any

_LOCK = threading.Lock()  # the descriptor swap is process-wide


def _fresh_scheduler_in_child() -> None:
    highspy = sys.modules.get("highspy")  # not imported: no pool to replace
    if highspy is not None:
        highspy.Highs.resetGlobalScheduler(False)  # False: the parent's threads are not here


os.register_at_fork(after_in_child=_fresh_scheduler_in_child)


@contextlib.contextmanager
def _stdout_to_devnull() -> Iterator[None]:
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError):  # no real descriptor 1 (e.g. a captured stream): nothing to do
        yield
        return
    with _LOCK:
        try:
            with open(os.devnull, "w") as devnull:
                os.dup2(devnull.fileno(), 1)
            yield
        finally:
            os.dup2(saved, 1)
            os.close(saved)


def solve_with_highs(problem: Any, **options: Any) -> None:
    """``problem.solve(solver=HIGHS, verbose=False, output_flag=False, **options)``, quietly."""
    import cvxpy as cp

    with _stdout_to_devnull(), warnings.catch_warnings():
        # cvxpy warns "Solution may be inaccurate" when a time limit stops HiGHS; the status
        # ("user_limit") already says so, and the callers report it.
        warnings.simplefilter("ignore", UserWarning)
        problem.solve(solver=cp.HIGHS, verbose=False, output_flag=False, **options)
