"""The ``ray`` backend: one Ray task of one CPU per job, on a local instance or a cluster, and
what it does when the cluster fails under the study (``RayBackend``; docs/usage.md, "A Ray
cluster")."""

from __future__ import annotations

import io
import os
import re
import socket
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TextIO

from study.executors.local import one_line
from study.executors.schedule import POLL_S
from study.world.config import ConfigError

NODE_RETRIES = 2  # a job whose node died runs again on another node at most this many times
HEAD_LOST_S = 20.0  # the head unanswered this long ends the study (Ray itself waits 60 s)
CONNECT_S = 5.0  # how long the driver waits for the cluster's address to answer at the start


class ClusterError(RuntimeError):
    """The cluster went away under the study (its head stopped answering); finished jobs are
    kept, and the message says so in one line."""


def _host_port(address: str) -> tuple[str, int] | None:
    """(host, port) of a ``host:port`` address, or None for one Ray resolves itself
    (``auto``, ``ray://...``); ``ConfigError`` for a port outside 1-65535."""
    host, _, port = address.rpartition(":")
    if address == "auto" or "://" in address or not host or not port.isdigit():
        return None
    if not 1 <= int(port) <= 65535:
        raise ConfigError(f"--address {address}: port {port} is not in 1-65535")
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
    except (ValueError, OverflowError) as err:  # a host name no resolver accepts ('a..b')
        return f"not a host name ({err})"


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
        self.log_path = log_path
        self.created = not log_path.exists()  # removed again if Ray never starts
        log = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        sys.stderr.flush()
        self._saved_fd = os.dup(2)
        self._saved_stream = sys.stderr
        os.dup2(log, 2)
        os.close(log)
        self._terminal = open(self._saved_fd, "w", buffering=1, encoding="utf-8",  # noqa: SIM115
                              errors="replace", closefd=False)
        self._saved_stdout = sys.stdout
        log_stream = self._saved_stream  # it writes to fd 2: the log now
        self._splits = (_SplitStream(self._terminal, log_stream),
                        _SplitStream(self._saved_stdout, log_stream))
        sys.stderr, sys.stdout = self._splits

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
        # A library may hold on to a split stream (colorama does): from now on it writes
        # where the stream it replaced writes, never to the closed descriptor below.
        stderr_split, stdout_split = self._splits
        stderr_split.terminal = stderr_split.log = self._saved_stream
        stdout_split.terminal = stdout_split.log = self._saved_stdout
        self._terminal.close()  # closefd=False: only the wrapper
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
        self._head_seen = self._head_checked = 0.0
        try:
            if self._started_here:
                self._init(workers)
            # One job per CPU the cluster has (a local instance: --workers, or every core).
            self.slots = max(int(ray.cluster_resources().get("CPU", 1)), 1)
            # The head is watched where the driver can reach it; through Ray Client
            # (ray://) the GCS address is the cluster's own, often not reachable from here.
            self._gcs = (None if address is not None and "://" in address
                         else _host_port(ray.get_runtime_context().gcs_address or ""))
            self._remote = ray.remote(num_cpus=1, max_retries=NODE_RETRIES)(_call)
        except BaseException:
            if self._started_here and ray.is_initialized():
                ray.shutdown()
            self._restore_stderr()
            if self._stderr is not None and self._stderr.created:
                self._stderr.log_path.unlink(missing_ok=True)  # nothing ran: leave no trace
            raise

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
                              f"({one_line(err)})") from None

    def submit(self, function: Callable[[Any], Any], job: Any) -> Any:
        return self._remote.remote(function, job)

    def _check_head(self) -> None:
        """``ClusterError`` once the head's GCS has refused connections (or not answered)
        for ``HEAD_LOST_S``: Ray would otherwise wait 60 s and then abort the process with
        only its own message. Checked at most once a ``POLL_S``."""
        now = time.monotonic()
        if self._gcs is None or now - self._head_checked < POLL_S:
            return
        if now - self._head_checked > 2 * POLL_S:
            # Not checked for a while (the driver was busy elsewhere): the silence has to
            # last HEAD_LOST_S from now, not from the last check.
            self._head_seen = now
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
            return one_line(err.cause if isinstance(err.cause, BaseException) else err)
        except exceptions.NodeDiedError as err:  # its node was lost, and the retries
            node = re.search(r"Node IP: ([^,\s]+)", str(err))
            where = f" (node {node.group(1)})" if node else ""
            return (f"{type(err).__name__}: the node running it was lost{where}, and so "
                    f"were its {NODE_RETRIES} retries on other nodes")
        except exceptions.RayError as err:  # its worker crashed (memory, a signal), retried
            return f"{one_line(err)} (after {NODE_RETRIES} retries)"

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


