"""Where a study's jobs run: in this process, on a local process pool, or on a Ray cluster.

The scheduler (``run_graph``) is the same for all three: it submits every job whose upstream
jobs have finished, waits for any one to finish, and repeats. A failed job's downstream jobs are
skipped; independent jobs still run, so one failure loses no finished or unrelated work.

- ``serial``: one job at a time in this process (debugging, tests).
- ``process`` (the default): a pool of worker processes started with ``spawn`` (no state forked
  from the parent), one job per worker at a time. A worker exits as soon as the study process
  is gone, however it died (``_exit_with_parent``). Workers ignore Ctrl-C: the study stops
  them (``ProcessBackend.stop``), each job cleaning up as it ends.
- ``ray``: ``ray.remote`` tasks of one CPU each, on a local Ray instance or the cluster at
  ``--address``. Jobs read and write their folders under ``runs/``, so on a cluster that folder
  must be on storage every node sees. Ray is an optional extra: ``pip install -e .[ray]``.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import signal
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from typing import Any, Protocol

from study.world.config import ConfigError
from study.world.interrupts import children_ignore_interrupts
from study.world.progress import Progress

EXECUTORS = ("serial", "process", "ray")


class Backend(Protocol):
    def submit(self, function: Callable[[Any], Any], job: Any) -> Any: ...

    def wait_any(self, handles: Sequence[Any]) -> list[tuple[Any, str | None]]:
        """Block until at least one handle finished; (handle, error message or None) each."""
        ...


def _one_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[-1] if text else ''}".rstrip(": ")


class SerialBackend:
    def __init__(self) -> None:
        self._results: dict[int, str | None] = {}
        self._next = 0

    def submit(self, function: Callable[[Any], Any], job: Any) -> int:
        handle, self._next = self._next, self._next + 1
        try:
            function(job)
            self._results[handle] = None
        except Exception as err:
            self._results[handle] = _one_line(err)
        return handle

    def wait_any(self, handles: Sequence[int]) -> list[tuple[int, str | None]]:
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


class ProcessBackend:
    def __init__(self, workers: int) -> None:
        self.pool = ProcessPoolExecutor(max_workers=workers, initializer=_worker_init,
                                        mp_context=multiprocessing.get_context("spawn"))
        self._stopped = False

    def submit(self, function: Callable[[Any], Any], job: Any) -> Future:
        with children_ignore_interrupts():  # the pool starts its workers as jobs come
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

    def wait_any(self, handles: Sequence[Future]) -> list[tuple[Future, str | None]]:
        finished, _ = wait(handles, return_when=FIRST_COMPLETED)
        return [(f, None if f.exception() is None else _one_line(f.exception()))
                for f in finished]

    def close(self) -> None:
        if not self._stopped:
            self.pool.shutdown(wait=True, cancel_futures=True)


class RayBackend:
    def __init__(self, workers: int | None, address: str | None) -> None:
        try:
            import ray
        except ImportError:
            raise ConfigError("--executor ray needs Ray: pip install -e '.[ray]'") from None
        self.ray = ray
        self._started_here = not ray.is_initialized()
        if self._started_here:
            options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                       "runtime_env": {"env_vars": {"OMP_NUM_THREADS": "1"}}}
            if address is None:
                options["num_cpus"] = workers
            ray.init(address=address, **options)
        self._remote: dict[Callable, Any] = {}

    def submit(self, function: Callable[[Any], Any], job: Any) -> Any:
        if function not in self._remote:
            self._remote[function] = self.ray.remote(num_cpus=1, max_retries=0)(function)
        return self._remote[function].remote(job)

    def wait_any(self, handles: Sequence[Any]) -> list[tuple[Any, str | None]]:
        finished, _ = self.ray.wait(list(handles), num_returns=1)
        results = []
        for ref in finished:
            try:
                self.ray.get(ref)
                results.append((ref, None))
            except self.ray.exceptions.RayTaskError as err:
                cause = err.cause if isinstance(err.cause, BaseException) else err
                results.append((ref, _one_line(cause)))
        return results

    def stop(self) -> None:
        self.close()  # a local Ray instance ends its tasks as it shuts down

    def close(self) -> None:
        if self._started_here:
            self.ray.shutdown()
            self._started_here = False


@contextmanager
def make_executor(name: str, workers: int | None = None,
                  address: str | None = None) -> Iterator[Backend]:
    """The backend called ``name`` (``serial``, ``process``, ``ray``), closed on exit."""
    if name not in EXECUTORS:
        raise ConfigError(f"--executor must be one of {', '.join(EXECUTORS)}, got '{name}'")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    if address is not None and name != "ray":
        raise ConfigError("--address is for --executor ray")
    if name == "serial":
        yield SerialBackend()
        return
    count = workers or os.cpu_count() or 1
    backend: ProcessBackend | RayBackend = (
        ProcessBackend(count) if name == "process" else RayBackend(workers, address))
    try:
        yield backend
    except KeyboardInterrupt:
        backend.stop()  # Ctrl-C: the jobs in flight end now, not when they finish
        raise
    finally:
        backend.close()


def run_graph(jobs: Sequence[Any], backend: Backend, function: Callable[[Any], Any],
              progress: bool = True, label: str = "study") -> dict[str, str]:
    """Run ``function(job)`` for every job once its ``needs`` (keys of other jobs in ``jobs``;
    keys not in ``jobs`` count as finished) have finished. Returns {failed job key: message};
    jobs downstream of a failure are skipped, not counted as failed."""
    waiting = {job.key: job for job in jobs}
    running: dict[Any, Any] = {}
    failed: dict[str, str] = {}
    skipped: set[str] = set()
    per_stage = Counter(job.stage for job in jobs)
    finished_per_stage: Counter[str] = Counter()

    def note() -> str:
        return " · ".join(f"{stage} {finished_per_stage[stage]}/{count}"
                          for stage, count in per_stage.items())

    with Progress(len(jobs), label, enabled=progress) as bar:
        while waiting or running:
            busy = {job.key for job in running.values()}
            for key, job in list(waiting.items()):
                if any(n in failed or n in skipped for n in job.needs):
                    skipped.add(key)
                    del waiting[key]
                    bar.advance(note=note())
                elif not any(n in waiting or n in busy for n in job.needs):
                    running[backend.submit(function, job)] = job
                    busy.add(key)
                    del waiting[key]
            if not running:
                break
            for handle, error in backend.wait_any(list(running)):
                job = running.pop(handle)
                if error is not None:
                    failed[job.key] = error
                finished_per_stage[job.stage] += 1
                bar.advance(note=note())
    return failed

