"""The backends on this machine: ``serial`` (in this process) and ``process`` (a pool of
``spawn`` workers that exit with the study and ignore Ctrl-C)."""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import signal
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any

from study.world.interrupts import children_ignore_interrupts


def one_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[-1] if text else ''}".rstrip(": ")



class SerialBackend:
    slots = 1

    def __init__(self) -> None:
        self._results: dict[int, str | None] = {}
        self._next = 0

    def submit(self, function: Callable[[Any], Any], job: Any) -> int:
        handle, self._next = self._next, self._next + 1
        try:
            function(job)
            self._results[handle] = None
        except Exception as err:
            self._results[handle] = one_line(err)
        return handle

    def wait_any(self, handles: Sequence[int],
                 timeout: float | None = None) -> list[tuple[int, str | None]]:
        return [(h, self._results.pop(h)) for h in handles]


PARENT_GONE_EXIT = 75  # a worker's exit status when the study process died under it


def _exit_with_parent() -> None:
    """Start a daemon thread that ends this worker the moment its parent (the study) is gone.

    A pool's workers otherwise outlive a killed study (SIGKILL, the OOM killer): they finish
    their in-flight jobs and then wait for work forever, and multiprocessing's resource tracker
    waits for them. The thread blocks on ``multiprocessing.parent_process().sentinel``: with
    ``spawn`` on POSIX, the read end of a pipe whose only write end the parent holds until the
    worker has exited, so it reaches EOF exactly when the parent dies (on Windows: a handle on
    the parent process). No polling, no platform branch. ``os._exit`` ends the job where it is:
    its outputs are written to temporary files and renamed (``study.world.io``) and ``done.json``
    last, so the job counts as unfinished and runs again on the next ``study`` invocation, like
    any killed job. The resource tracker exits by itself once the study and every worker closed
    their ends of its pipe. (The thread needs the GIL: a job inside C code that holds it exits
    when that call returns; torch and the compiled kernels release it.)

    Not ``prctl(PR_SET_PDEATHSIG)``: Linux only, and it fires when the *thread* that spawned the
    worker exits, not the process. Not polling ``os.getppid()``: a delay per poll, and under a
    subreaper the orphan's new parent is not pid 1.
    """
    parent = multiprocessing.parent_process()
    if parent is None:  # not a multiprocessing child (a backend used in-process)
        return

    def watch() -> None:
        multiprocessing.connection.wait([parent.sentinel])
        os._exit(PARENT_GONE_EXIT)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


STOPPED_EXIT = 76  # a worker's exit status when the study stopped it (Ctrl-C)
STOP_GRACE_S = 10.0  # how long a stopped worker may take to clean up before it is killed


class JobStopped(KeyboardInterrupt):
    """Raised in a worker's job when the study stops it: an interruption, not a failure, so
    it unwinds like Ctrl-C (temporary files removed, no error.txt) and the job stays
    unfinished, to run again next time."""


_job_running = False  # in a worker: whether a job is running now (else SIGTERM just exits)


def _stop_worker(signum: int, frame: object) -> None:
    if _job_running:
        raise JobStopped
    os._exit(STOPPED_EXIT)


def _run_in_worker(function: Callable[[Any], Any], job: Any) -> Any:
    global _job_running
    _job_running = True
    try:
        return function(job)
    except JobStopped:
        os._exit(STOPPED_EXIT)  # cleaned up; the study that stopped us reads no result
    finally:
        _job_running = False


def _worker_init() -> None:
    # Before torch is imported in the worker: one thread per job, the cores go to the pool.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    # Ctrl-C reaches the whole process group; only the study acts on it, and stops the
    # workers with SIGTERM (ProcessBackend.stop). Ignored already from the worker's start
    # (children_ignore_interrupts); said again here for a pool started otherwise.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _stop_worker)
    _exit_with_parent()


def _worker_ready() -> None:
    """A no-op job: its result says a worker has started."""


class ProcessBackend:
    def __init__(self, workers: int) -> None:
        self.slots = workers
        self.pool = ProcessPoolExecutor(max_workers=workers, initializer=_worker_init,
                                        mp_context=multiprocessing.get_context("spawn"))
        self._stopped = False
        # Start every worker now (the pool starts one per submit while none is idle), ignoring
        # SIGINT from its first instruction: while this process ignores SIGINT, a Ctrl-C that
        # another of its threads takes is lost, so that window is here, before any job, and
        # never again while jobs run.
        with children_ignore_interrupts():
            started = [self.pool.submit(_worker_ready) for _ in range(workers)]
        for future in started:
            future.result()

    def submit(self, function: Callable[[Any], Any], job: Any) -> Future:
        return self.pool.submit(_run_in_worker, function, job)

    def stop(self) -> None:
        """End every job in flight now (Ctrl-C): each worker gets SIGTERM, its job unwinds
        (its temporary files removed, no error.txt, unfinished) and the worker exits; one
        still running after ``STOP_GRACE_S`` (inside a long C call) is killed."""
        # ProcessPoolExecutor has no public handle on its processes.
        workers = list((self.pool._processes or {}).values())
        for worker in workers:
            if worker.is_alive():
                worker.terminate()
        deadline = time.monotonic() + STOP_GRACE_S
        for worker in workers:
            worker.join(max(deadline - time.monotonic(), 0.0))
            if worker.is_alive():
                worker.kill()
                worker.join()
        # Every worker is gone: the pool's own thread notices at once, closes its queues
        # (their semaphores would otherwise be reported leaked at exit) and ends.
        self.pool.shutdown(wait=True, cancel_futures=True)
        self._stopped = True

    def wait_any(self, handles: Sequence[Future],
                 timeout: float | None = None) -> list[tuple[Future, str | None]]:
        finished, _ = wait(handles, timeout=timeout, return_when=FIRST_COMPLETED)
        return [(f, None if f.exception() is None else one_line(f.exception()))
                for f in finished]

    def close(self) -> None:
        if not self._stopped:
            self.pool.shutdown(wait=True, cancel_futures=True)


