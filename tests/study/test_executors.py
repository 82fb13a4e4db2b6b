"""A killed study leaves no process behind: the process pool's workers exit when the study
process is gone (study.executors.local._exit_with_parent), and multiprocessing's resource tracker
follows them; the next invocation reruns the jobs the kill interrupted."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from study.executors.local import _exit_with_parent

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="finds a process's children in /proc")

# Generous: each waits for something that takes well under a second (or a few seconds on a
# loaded machine); a test fails only if it never happens.
DEADLINE_S = 20.0
START_DEADLINE_S = 180.0


def _stat(pid: int) -> tuple[str, int, int] | None:
    """(state, ppid, start time) of a process, None once it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text.rsplit(")", 1)[1].split()  # the name may hold spaces and parentheses
    return fields[0], int(fields[1]), int(fields[19])


def _descendants(pid: int) -> dict[int, int]:
    """{pid: start time} of every living descendant of ``pid``."""
    parents: dict[int, list[tuple[int, int]]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit() and (stat := _stat(int(entry))) is not None and stat[0] != "Z":
            parents.setdefault(stat[1], []).append((int(entry), stat[2]))
    found: dict[int, int] = {}
    todo = [pid]
    while todo:
        for child, start in parents.get(todo.pop(), []):
            found[child] = start
            todo.append(child)
    return found


def _alive(processes: dict[int, int]) -> dict[int, int]:
    """Those of ``processes`` still running (same pid and start time, not a zombie)."""
    return {pid: start for pid, start in processes.items()
            if (stat := _stat(pid)) is not None and stat[0] != "Z" and stat[2] == start}


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _wait_for(condition, deadline_s: float, what: str, proc: subprocess.Popen | None = None):
    end = time.monotonic() + deadline_s
    while True:
        value = condition()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"{what}: the process ended first (status {proc.returncode})")
        if time.monotonic() > end:
            pytest.fail(f"{what}: not within {deadline_s:.0f} s")
        time.sleep(0.05)


def _kill(processes: dict[int, int]) -> None:
    """Clean-up after a failure: SIGKILL those of ``processes`` (ours) that still run."""
    for pid in _alive(processes):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def _assert_all_gone(processes: dict[int, int]) -> None:
    end = time.monotonic() + DEADLINE_S
    while (left := _alive(processes)) and time.monotonic() < end:
        time.sleep(0.05)
    assert not left, "left behind: " + "; ".join(f"{p} {_cmdline(p)[:120]}" for p in left)


def test_outside_a_pool_the_watchdog_is_not_started():
    before = threading.active_count()
    _exit_with_parent()  # the test process has no multiprocessing parent
    assert threading.active_count() == before


def test_a_pool_worker_exits_when_its_parent_is_killed(tmp_path):
    """The mechanism alone: a parent with a one-worker pool (no study, no torch) is SIGKILLed
    while its worker idles, waiting for work."""
    script = textwrap.dedent("""
        import os, sys, time
        from study.executors import ProcessBackend
        backend = ProcessBackend(1)
        print(backend.pool.submit(os.getpid).result(), flush=True)
        time.sleep(600)
    """)
    parent = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, stdout=subprocess.PIPE,
                              text=True)
    seen: dict[int, int] = {}
    try:
        worker = int(parent.stdout.readline())  # the worker ran a job, so it exists
        seen = _descendants(parent.pid)
        assert worker in seen
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
        _assert_all_gone(seen)
    finally:
        parent.kill()
        parent.wait()
        parent.stdout.close()
        _kill(seen)


TINY = """
name = "killed"
scenarios = ["calm"]
methods = ["MAISAC", "random"]
seeds = [0]
episodes = 1
recorded_episodes = 0

[overrides]
max_steps = 30

# Long enough (seconds) that the expert is still training when the study is killed.
[stages.expert]
steps = 400
n_worlds = 2
eval_episodes = 1
checkpoint_every = 100
sac = { learning_starts = 40, batch_size = 16, hidden = [16], buffer_size = 1000 }
"""


@pytest.mark.slow
def test_a_killed_study_leaves_no_process_behind_and_reruns_what_it_interrupted(tmp_path):
    config = tmp_path / "killed.toml"
    config.write_text(TINY)
    command = [sys.executable, "-m", "study", "study", "--config", str(config),
               "--runs", str(tmp_path / "runs"), "--out", str(tmp_path / "reports"),
               "--executor", "process", "--workers", "2", "--quiet"]
    expert = tmp_path / "runs" / "killed" / "expert"
    study = subprocess.Popen(command, cwd=ROOT)
    seen: dict[int, int] = {}
    try:
        # A worker is inside the expert's job once its job.json exists.
        job = _wait_for(lambda: next(expert.glob("*/job.json"), None), START_DEADLINE_S,
                        "the expert job starts", study)
        seen = _descendants(study.pid)
        kinds = [_cmdline(pid) for pid in seen]
        assert any("multiprocessing.spawn" in c for c in kinds), kinds  # the pool's workers
        assert any("resource_tracker" in c for c in kinds), kinds  # and the tracker
        os.kill(study.pid, signal.SIGKILL)
        study.wait()
        _assert_all_gone(seen)
    finally:
        study.kill()
        study.wait()
        _kill(seen)

    # Almost always the kill interrupts the expert (it trains for seconds); either way the
    # same command finishes the study, rerunning whatever had not written done.json.
    interrupted = not (job.parent / "done.json").exists()
    rerun = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    study_dir = tmp_path / "runs" / "killed"
    manifest = json.loads((study_dir / "manifest.json").read_text())
    assert len(manifest["jobs"]) == 3
    assert all((study_dir / j["folder"] / "done.json").exists() for j in manifest["jobs"])
    assert (tmp_path / "reports" / "killed" / "results.csv").exists()
    if interrupted:
        assert (job.parent / "checkpoints").exists()  # it resumed in the same folder
