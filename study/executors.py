"""Where a study's jobs run: in this process, on a local process pool, or on a Ray cluster.

The scheduler (``run_graph``, ``Schedule``) is the same for all three: it keeps as many jobs
running as the backend has slots, each time starting the ready job (its upstream jobs finished)
with the longest remaining chain of expected cost behind it (critical path first; a cheap first
job of a cost group not yet measured goes before), and waits for any one to finish. A job's
expected cost is its work units (steps, episodes) × its stage's seconds per unit measured in
this run, or the stage's stated prior until then; the same model gives the ETA of the progress
line. A failed job's downstream jobs are skipped; independent jobs
still run, so one failure loses no finished or unrelated work. The order never changes a
result: each job is deterministic given its own settings and seed.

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

import io
import multiprocessing
import multiprocessing.connection
import os
import re
import signal
import socket
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Protocol, TextIO

from rich.console import Console

from study.world.config import ConfigError
from study.world.interrupts import children_ignore_interrupts
from study.world.progress import Clock, Progress

EXECUTORS = ("serial", "process", "ray")
POLL_S = 1.0  # how often the progress line reads the running jobs' reports
# A running job's remaining time (Schedule.running_left_s): its own rate is trusted fully from
# this share of its steps on, blended with the cost model's below it (a few steps after the
# start-up say little of the rate); one past its expected cost has this share of its elapsed
# time left (a job that overran once tends to run on a while); and never less than a poll.
TRUST_SHARE = 0.2
OVERRUN_SHARE = 0.5
MIN_LEFT_S = POLL_S
# A cost group's first job starts before the longest chains when it is this cheap against the
# ETA (Schedule.probes): an early measurement of each group for a small delay.
PROBE_SHARE = 0.05
PACE_OUTLIER = 3.0  # a finished job further off its prior is left out of the machine's pace


class Backend(Protocol):
    slots: int  # jobs it runs at once

    def submit(self, function: Callable[[Any], Any], job: Any) -> Any: ...

    def wait_any(self, handles: Sequence[Any],
                 timeout: float | None = None) -> list[tuple[Any, str | None]]:
        """Block until at least one handle finished, or ``timeout`` seconds passed (then
        none may have); (handle, error message or None) each."""
        ...


class GraphJob(Protocol):
    """What the scheduler reads of a job (``study.pipeline.Job`` is one)."""

    @property
    def key(self) -> str: ...
    @property
    def label(self) -> str: ...
    @property
    def stage(self) -> str: ...
    @property
    def needs(self) -> tuple[str, ...]: ...  # keys of the jobs it reads
    @property
    def work(self) -> int: ...  # work units (steps, episodes)
    @property
    def prior_s_per_unit(self) -> float: ...  # a unit's seconds until measured
    @property
    def cost_group(self) -> str: ...  # jobs whose units cost alike: a stage, or one method


def _one_line(err: BaseException) -> str:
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
            self._results[handle] = _one_line(err)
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
        return [(f, None if f.exception() is None else _one_line(f.exception()))
                for f in finished]

    def close(self) -> None:
        if not self._stopped:
            self.pool.shutdown(wait=True, cancel_futures=True)


NODE_RETRIES = 2  # a job whose node died runs again on another node at most this many times
HEAD_LOST_S = 20.0  # the head unanswered this long ends the study (Ray itself waits 60 s)
CONNECT_S = 5.0  # how long the driver waits for the cluster's address to answer at the start


class ClusterError(RuntimeError):
    """The cluster went away under the study (its head stopped answering); finished jobs are
    kept, and the message says so in one line."""


def _host_port(address: str) -> tuple[str, int] | None:
    """(host, port) of a ``host:port`` address, or None for one Ray resolves itself
    (``auto``, ``ray://...``)."""
    host, _, port = address.rpartition(":")
    if address == "auto" or "://" in address or not host or not port.isdigit():
        return None
    return host.strip("[]"), int(port)


def _answers(host: str, port: int, timeout: float) -> str | None:
    """None if something accepts a TCP connection at ``host:port`` within ``timeout`` s, else
    why not ('connection refused', 'no answer in 5 s', a name that does not resolve)."""
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return None
    except TimeoutError:
        return f"no answer in {timeout:.0f} s"
    except OSError as err:
        return (err.strerror or str(err)).lower()


class _StderrToFile:
    """Ray's own log lines in a log file, the study's on the terminal.

    After a fault (a node lost) Ray writes multi-line raylet and GCS log dumps to the driver,
    twice: its C++ core and its loggers straight to file descriptor 2, and its error listener,
    from its own threads (named ``ray_...``), to ``sys.stdout``. Here fd 2 points at the
    study's ``ray.log``, and ``sys.stdout`` and ``sys.stderr`` become ``_SplitStream``s: what
    Ray's threads write goes to the log, what any other thread writes (the progress display,
    the notes) to the terminal."""

    def __init__(self, log_path: Path) -> None:
        log_path.parent.mkdir(parents=True, exist_ok=True)
        sys.stderr.flush()
        self._saved_fd = os.dup(2)
        self._saved_stream = sys.stderr
        log = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(log, 2)
        os.close(log)
        terminal = open(self._saved_fd, "w", buffering=1, encoding="utf-8",  # noqa: SIM115
                        errors="replace", closefd=False)
        self._saved_stdout = sys.stdout
        log_stream = self._saved_stream  # it writes to fd 2: the log now
        sys.stderr = _SplitStream(terminal, log_stream)
        sys.stdout = _SplitStream(self._saved_stdout, log_stream)

    def log_only(self) -> None:
        """From now on every thread's lines go to the log (Ray's shutdown prints there)."""
        for stream in (sys.stdout, sys.stderr):
            if isinstance(stream, _SplitStream):
                stream.log_only = True

    def restore(self) -> None:
        if self._saved_fd < 0:
            return
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(self._saved_fd, 2)
        os.close(self._saved_fd)
        sys.stderr, sys.stdout = self._saved_stream, self._saved_stdout
        self._saved_fd = -1


class _SplitStream(io.TextIOBase):
    """A text stream that is the terminal for every thread but Ray's own (``_StderrToFile``)."""

    def __init__(self, terminal: TextIO, log: TextIO) -> None:
        self.terminal, self.log = terminal, log
        self.log_only = False  # while Ray shuts down: it flushes its held-back lines then

    def _target(self) -> TextIO:
        if self.log_only or threading.current_thread().name.startswith("ray_"):
            return self.log
        return self.terminal

    def write(self, text: str) -> int:
        return self._target().write(text)

    def flush(self) -> None:
        self.terminal.flush()
        self.log.flush()

    def isatty(self) -> bool:
        try:
            return self.terminal.isatty()
        except ValueError:  # closed: a library kept this stream past the study (colorama)
            return False

    def fileno(self) -> int:
        return self.terminal.fileno()

    @property
    def encoding(self) -> str:  # type: ignore[override]
        return self.terminal.encoding


def _call(function: Callable[[Any], Any], job: Any) -> Any:
    """The one remote function: ``function(job)`` on a node (a function Ray can wrap, for any
    callable the study passes, a ``functools.partial`` included)."""
    return function(job)


class RayBackend:
    """One Ray task of one CPU per job, on a local instance or the cluster at ``address``.

    Faults, each one line and exit status (``docs/usage.md``, "A Ray cluster"): an address
    where nothing answers, or a token the cluster refuses, is a ``ConfigError`` (exit 2)
    within ``CONNECT_S``; a node that dies under a job makes Ray run the job again on another
    node, at most ``NODE_RETRIES`` times, and then the job fails alone, naming its node; a head
    that stops answering for ``HEAD_LOST_S`` ends the study with ``ClusterError`` (exit 1).
    Ray's own log lines go to ``log_path`` when given (``_StderrToFile``)."""

    def __init__(self, workers: int | None, address: str | None,
                 log_path: Path | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise ConfigError("--executor ray needs Ray: pip install -e '.[ray]'") from None
        self.ray = ray
        self.address = address
        target = _host_port(address) if address is not None else None
        if target is not None and (why := _answers(*target, CONNECT_S)) is not None:
            raise ConfigError(f"--address {address}: nothing answers there ({why}); start "
                              "the cluster (ray start --head) or give its head's address")
        self._stderr = _StderrToFile(log_path) if log_path is not None else None
        self._started_here = not ray.is_initialized()
        self._head_lost = False
        try:
            if self._started_here:
                self._init(workers)
            # One job per CPU the cluster has (a local instance: --workers, or every core).
            self.slots = max(int(ray.cluster_resources().get("CPU", 1)), 1)
        except BaseException:
            self._restore_stderr()
            raise
        self._gcs = _host_port(ray.get_runtime_context().gcs_address or "")
        self._head_seen = time.monotonic()
        self._head_checked = 0.0
        self._remote = ray.remote(num_cpus=1, max_retries=NODE_RETRIES)(_call)

    def _init(self, workers: int | None) -> None:
        options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                   "runtime_env": {"env_vars": {"OMP_NUM_THREADS": "1"}}}
        if self.address is None:
            options["num_cpus"] = workers
        try:
            self.ray.init(address=self.address, **options)
        except Exception as err:
            text = str(err)
            if "InvalidAuthToken" in text or isinstance(
                    err, getattr(self.ray.exceptions, "AuthenticationError", ())):
                raise ConfigError(
                    f"--address {self.address}: the cluster refused this process's "
                    "authentication token (missing or not the cluster's): give the study the "
                    "cluster's RAY_AUTH_MODE=token and RAY_AUTH_TOKEN (ray get-auth-token on "
                    "the head prints it)") from None
            if self.address is None:
                raise
            raise ConfigError(f"--address {self.address}: Ray could not join the cluster "
                              f"({_one_line(err)})") from None

    def submit(self, function: Callable[[Any], Any], job: Any) -> Any:
        return self._remote.remote(function, job)

    def _check_head(self) -> None:
        """``ClusterError`` once the head's GCS has refused connections (or not answered)
        for ``HEAD_LOST_S``: Ray would otherwise wait 60 s and then abort the process with
        only its own message. Checked at most once a ``POLL_S``."""
        now = time.monotonic()
        if self._gcs is None or now - self._head_checked < POLL_S:
            return
        self._head_checked = now
        if _answers(*self._gcs, timeout=POLL_S) is None:
            self._head_seen = now
        elif now - self._head_seen >= HEAD_LOST_S:
            self._head_lost = True
            raise ClusterError(f"the Ray head at {self._gcs[0]}:{self._gcs[1]} has not "
                               f"answered for {HEAD_LOST_S:.0f} s; the jobs still running "
                               "are lost, the finished ones kept: start the cluster again "
                               "and run the same command")

    def wait_any(self, handles: Sequence[Any],
                 timeout: float | None = None) -> list[tuple[Any, str | None]]:
        # Never one long wait: the head is checked between short ones.
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            self._check_head()
            step = POLL_S if deadline is None else max(min(POLL_S, deadline - time.monotonic()),
                                                       0.0)
            finished, _ = self.ray.wait(list(handles), num_returns=1, timeout=step)
            if finished or (deadline is not None and time.monotonic() >= deadline):
                break
        return [(ref, self._error(ref)) for ref in finished]

    def _error(self, ref: Any) -> str | None:
        """None if the task finished, else its failure in one line."""
        exceptions = self.ray.exceptions
        try:
            self.ray.get(ref)
            return None
        except exceptions.RayTaskError as err:  # the job itself raised
            return _one_line(err.cause if isinstance(err.cause, BaseException) else err)
        except exceptions.RayError as err:  # its worker or node was lost, retries spent
            node = re.search(r"Node IP: ([^,\s]+)", str(err))
            where = f" (node {node.group(1)})" if node else ""
            return (f"{type(err).__name__}: the node running it was lost{where}, and so "
                    f"were its {NODE_RETRIES} retries on other nodes")

    def _restore_stderr(self) -> None:
        if self._stderr is not None:
            self._stderr.restore()

    def stop(self) -> None:
        self.close()  # a local Ray instance ends its tasks as it shuts down

    def close(self) -> None:
        if self._head_lost:
            # Not shut down: that would wait on the head. The process ends soon, and Ray
            # still writes as it does (the tasks it could not end, at exit): fd 2 stays on
            # the log until then, and only the study's own lines reach the terminal.
            self._started_here = False
            return
        try:
            if self._started_here:
                if self._stderr is not None:
                    self._stderr.log_only()
                self.ray.shutdown()
            self._started_here = False
        finally:
            self._restore_stderr()


@contextmanager
def make_executor(name: str, workers: int | None = None, address: str | None = None,
                  log_path: Path | None = None) -> Iterator[Backend]:
    """The backend called ``name`` (``serial``, ``process``, ``ray``), closed on exit.
    ``log_path``: where Ray's own log lines go instead of the terminal."""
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
        ProcessBackend(count) if name == "process" else RayBackend(workers, address, log_path))
    try:
        yield backend
    except KeyboardInterrupt:
        backend.stop()  # Ctrl-C: the jobs in flight end now, not when they finish
        raise
    finally:
        backend.close()


class Schedule:
    """The state of a run of a job graph: which jobs wait, run, finished, failed or were
    skipped; their expected costs; the order to start them in; the ETA.

    Expected cost of a job = its work units × its cost group's seconds per unit: measured in
    this run (the summed wall seconds of the group's finished jobs over their summed units),
    else its prior scaled by the machine's pace (the finished jobs' wall seconds over what
    their priors predicted: the priors were measured on one machine, and a machine twice as
    fast is so for every stage; a job more than ``PACE_OUTLIER`` off its prior is left out
    of the pace); and never less than the elapsed seconds per unit of a job of the group still
    running (one that overran says the group is that slow at least).

    A running job's remaining time (``running_left_s``) blends two estimates: the cost model's,
    max(cost − e, ``OVERRUN_SHARE``·e) after e seconds, and, once it reported d of t steps, its
    own rate's, e·(t − d)/d, weighted by min(d/t ÷ ``TRUST_SHARE``, 1). So a first report of a
    few steps after the job's start-up (imports, a warm-up) moves the estimate by at most about
    e ÷ ``TRUST_SHARE`` instead of e·t/d, and from ``TRUST_SHARE`` of its steps on the job's own
    rate rules. A running job always has at least ``MIN_LEFT_S`` left: one past its expected cost
    has a share of its elapsed time still to go, never 0 (the ETA reads 0 only when nothing is
    left).

    A job's chain is its remaining cost plus the longest chain among the jobs that read it;
    ready jobs start longest chain first (ties: the graph's order), after the probes: the first
    job of each group not yet measured where it costs at most ``PROBE_SHARE`` of the ETA
    (``probes``). The ETA is the larger of the remaining work spread over the slots and the
    longest chain: neither can be beaten, and on a full pool the first rules. It is the
    model's estimate as it stands; the progress line limits how far the value it shows moves
    between two redraws (``Progress.shown_eta``)."""

    def __init__(self, jobs: Sequence[GraphJob], slots: int, clock: Clock,
                 progress_of: Callable[[Any], tuple[int, int] | None] | None = None) -> None:
        self.jobs = {job.key: job for job in jobs}
        self.slots = max(slots, 1)
        self.clock = clock
        self.progress_of = progress_of
        self.waiting: dict[str, GraphJob] = dict(self.jobs)
        self.started: dict[str, float] = {}  # running jobs: key → when started
        self.finished: set[str] = set()
        self.failed: dict[str, str] = {}
        self.skipped: set[str] = set()
        self._order = {key: i for i, key in enumerate(self.jobs)}
        self._readers: dict[str, list[str]] = {key: [] for key in self.jobs}
        for job in jobs:
            for need in job.needs:
                if need in self._readers:
                    self._readers[need].append(job.key)
        self._measured: dict[str, tuple[float, int]] = {}  # group → (seconds, units)
        # The finished jobs within PACE_OUTLIER of their priors: what the priors predicted
        # for them, and what they took (the machine's pace).
        self._predicted_s = 0.0
        self._paced_s = 0.0

    # -------------------------------------------------------------- costs

    def pace(self) -> float:
        """The finished jobs' wall seconds over their priors' seconds (1 before any), leaving
        out a job more than a factor ``PACE_OUTLIER`` off its prior: that says its prior
        misjudged it (its own group is measured now), not that the machine is that slow."""
        return self._paced_s / self._predicted_s if self._predicted_s > 0 else 1.0

    def seconds_per_unit(self, job: GraphJob) -> float:
        seconds, units = self._measured.get(job.cost_group, (0.0, 0))
        rate = seconds / units if units else job.prior_s_per_unit * self.pace()
        # A running job of the group that has taken longer than this rate allows is the best
        # evidence there is before the group's first job ends (a prior 10x too low, say).
        now = self.clock()
        for key, began in self.started.items():
            other = self.jobs[key]
            if other.cost_group == job.cost_group and other.work > 0:
                rate = max(rate, (now - began) / other.work)
        return rate

    def running_left_s(self, job: GraphJob, elapsed: float) -> float:
        """Expected seconds left of a job that has run ``elapsed`` seconds (see the class)."""
        expected = job.work * self.seconds_per_unit(job)
        left = max(expected - elapsed, OVERRUN_SHARE * elapsed)
        report = self.progress_of(job) if self.progress_of is not None else None
        if report is not None and report[0] > 0:
            done, total = min(report[0], report[1]), report[1]
            own = elapsed * (total - done) / done
            trust = min(done / total / TRUST_SHARE, 1.0)
            left = trust * own + (1.0 - trust) * left
        return max(left, MIN_LEFT_S)

    def remaining_s(self, key: str) -> float:
        """Expected seconds left of the job ``key`` (0 once it is no longer pending)."""
        job = self.jobs[key]
        if key in self.started:
            return self.running_left_s(job, self.clock() - self.started[key])
        return job.work * self.seconds_per_unit(job) if key in self.waiting else 0.0

    def chains(self) -> dict[str, float]:
        """Each pending job's remaining cost plus the longest chain of its readers."""
        chain: dict[str, float] = {}

        def of(key: str) -> float:
            if key not in chain:
                downstream = [of(r) for r in self._readers[key] if r in self.waiting]
                chain[key] = self.remaining_s(key) + max(downstream, default=0.0)
            return chain[key]

        for key in sorted(self.jobs, key=self._order.__getitem__, reverse=True):
            if key in self.waiting or key in self.started:
                of(key)  # readers come later in the graph: no deep recursion
        return chain

    def eta_s(self) -> float:
        return self._eta(self.chains())

    def _eta(self, chains: dict[str, float]) -> float:
        if not chains:
            return 0.0
        work = sum(self.remaining_s(key) for key in chains)
        return max(work / self.slots, max(chains.values()))

    # -------------------------------------------------------------- running

    def skip_blocked(self) -> list[GraphJob]:
        """Take out (and return) every waiting job downstream of a failure."""
        blocked = []
        for key, job in list(self.waiting.items()):  # the graph's order: upstream first
            if any(n in self.failed or n in self.skipped for n in job.needs):
                self.skipped.add(key)
                del self.waiting[key]
                blocked.append(job)
        return blocked

    def next_jobs(self) -> list[GraphJob]:
        """The ready jobs to start now, to fill the free slots: probes first (``probes``),
        then longest chain first."""
        free = self.slots - len(self.started)
        if free <= 0:
            return []
        ready = [job for job in self.waiting.values()
                 if not any(n in self.waiting or n in self.started for n in job.needs)]
        chains = self.chains()
        ready.sort(key=lambda job: (-chains[job.key], self._order[job.key]))
        probes = self.probes(ready, self._eta(chains))
        ready.sort(key=lambda job: job.key not in probes)  # stable: chains within each
        return ready[:free]

    def probes(self, ready: Sequence[GraphJob], eta: float) -> set[str]:
        """Of ``ready`` (in start order), the first job of each cost group that has no job
        finished or running, where its expected cost is at most ``PROBE_SHARE`` of the ETA.
        Until a group's first job ends its cost is a prior's guess, and one that is far off
        (a scenario it misjudges) is better found while other work is left than at the end,
        where nothing else runs beside it and the ETA misses by all of it; a cheap job costs
        the longest chain little for that."""
        known = set(self._measured) | {self.jobs[key].cost_group for key in self.started}
        probes: dict[str, str] = {}
        for job in ready:
            group = job.cost_group
            if (group not in known and group not in probes
                    and self.remaining_s(job.key) <= PROBE_SHARE * eta):
                probes[group] = job.key
        return set(probes.values())

    def start(self, job: GraphJob) -> None:
        del self.waiting[job.key]
        self.started[job.key] = self.clock()

    def end(self, job: GraphJob, error: str | None) -> None:
        began = self.started.pop(job.key)
        if error is not None:
            self.failed[job.key] = error
            return
        self.finished.add(job.key)
        seconds, units = self._measured.get(job.cost_group, (0.0, 0))
        self._measured[job.cost_group] = (seconds + self.clock() - began, units + job.work)
        predicted, took = job.work * job.prior_s_per_unit, self.clock() - began
        if predicted / PACE_OUTLIER <= took <= predicted * PACE_OUTLIER:
            self._predicted_s += predicted
            self._paced_s += took

    def running_rows(self) -> list[str]:
        """One row per running job: 'label d/t' where it reported its steps, else 'label Ns'
        (the seconds since it started: an evaluation or a plan reports no steps)."""
        parts = []
        for key, began in self.started.items():
            report = self.progress_of(self.jobs[key]) if self.progress_of is not None else None
            if report is not None:
                parts.append(f"{self.jobs[key].label} {report[0]}/{report[1]}")
            else:
                parts.append(f"{self.jobs[key].label} {self.clock() - began:.0f}s")
        return parts


def run_graph(jobs: Sequence[GraphJob], backend: Backend, function: Callable[[Any], Any],
              progress: bool = True, label: str = "study", clock: Clock = time.monotonic,
              progress_of: Callable[[Any], tuple[int, int] | None] | None = None,
              stream: TextIO | None = None,
              console: Console | None = None,
              check_finished: Callable[[Any], str | None] | None = None) -> dict[str, str]:
    """Run ``function(job)`` for every job once its ``needs`` (keys of other jobs in ``jobs``;
    keys not in ``jobs`` count as finished) have finished, at most ``backend.slots`` at a time,
    in ``Schedule.next_jobs``'s order (longest remaining chain first, after the probes).
    Returns {failed job key: message}; jobs downstream of a failure are skipped, not counted as
    failed. ``progress_of(job)``: the (steps done, steps) a running job reported, for its row
    and the ETA. ``stream``/``console``: where the progress goes (``Progress``).
    ``check_finished(job)``: why a job that ended without error cannot count as finished here
    (its outputs not where this process looks, say), or None; such a job counts as failed."""
    schedule = Schedule(jobs, getattr(backend, "slots", 1), clock, progress_of)
    running: dict[Any, GraphJob] = {}
    per_stage = Counter(job.stage for job in jobs)
    finished_per_stage: Counter[str] = Counter()

    def note() -> str:
        return " · ".join(f"{stage} {finished_per_stage[stage]}/{count}"
                          for stage, count in per_stage.items())

    with Progress(len(jobs), label, enabled=progress, clock=clock, stream=stream,
                  remaining=schedule.eta_s, rows=schedule.running_rows,
                  console=console) as bar:
        while schedule.waiting or running:
            for _ in schedule.skip_blocked():
                bar.advance(note=note())
            for job in schedule.next_jobs():
                schedule.start(job)
                running[backend.submit(function, job)] = job
            if not running:
                break
            ended = backend.wait_any(list(running), timeout=POLL_S if progress else None)
            for handle, error in ended:
                job = running.pop(handle)
                if error is None and check_finished is not None:
                    error = check_finished(job)
                schedule.end(job, error)
                finished_per_stage[job.stage] += 1
                bar.advance(note=note())
            if not ended:
                bar.refresh(note=note())
    return schedule.failed
