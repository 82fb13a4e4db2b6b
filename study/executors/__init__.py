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

Modules: ``schedule`` (the scheduler, its cost model and the ETA), ``local`` (the serial and
process backends), ``ray_cluster`` (the Ray backend and what it does when a cluster fails);
this module picks a backend (``make_executor``) and keeps every public name importable from
``study.executors``.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from study.executors.local import ProcessBackend, SerialBackend
from study.executors.ray_cluster import (
    CONNECT_S,
    HEAD_LOST_S,
    NODE_RETRIES,
    ClusterError,
    RayBackend,
)
from study.executors.schedule import (
    MIN_LEFT_S,
    POLL_S,
    Backend,
    GraphJob,
    Schedule,
    run_graph,
)
from study.world.config import ConfigError

__all__ = [
    "CONNECT_S", "EXECUTORS", "HEAD_LOST_S", "MIN_LEFT_S", "NODE_RETRIES", "POLL_S", "Backend",
    "ClusterError", "GraphJob", "ProcessBackend", "RayBackend", "Schedule", "SerialBackend",
    "make_executor", "run_graph",
]

EXECUTORS = ("serial", "process", "ray")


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


