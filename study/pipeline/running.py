"""Running one job in its folder, and checking a finished job's outputs before they are read.

``run_job`` writes ``job.json`` (what determines the result) first and ``done.json`` (its wall
time and the SHA-256 of every file the job wrote) last; ``changed_output`` checks those
checksums, and a study clears and reruns a finished job whose outputs changed
(``verify_finished``).
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import shutil
import socket
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from study.pipeline.jobs import DONE_FILE, PROGRESS_FILE, EvaluationContext, Job
from study.world.config import ConfigError
from study.world.exposure import EXPOSURE_NAMES
from study.world.io import (
    LOCK_FILE,
    csv_text,
    file_sha256,
    folder_checksums,
    hold_folder,
    write_text_atomic,
)
from study.world.metrics import METRIC_NAMES
from study.world.progress import read_progress, reporting_to
from study.world.registry import get_method, get_stage

EPISODE_COLUMNS = ("episode", "episode_seed", *METRIC_NAMES, *EXPOSURE_NAMES, "steps")
OUTPUTS_KEY = "outputs"  # done.json: {relative path: SHA-256} of every file the job wrote


def evaluate_method(context: EvaluationContext) -> None:
    """Evaluate one method on one scenario and seed; trace and record the first episodes."""
    from study.world.evaluate import TIMING_FILE, TimedPolicy, evaluate
    from study.world.seeding import episode_seeds

    spec = get_method(context.method)
    scenario = spec.evaluation_scenario(context.scenario)
    seeds = episode_seeds(context.seed, context.episodes, context.episode_set)
    if spec.run_episodes is not None:
        episodes = spec.run_episodes(scenario, context.seed, seeds)
    else:
        timed = TimedPolicy(spec.policy(scenario, context.seed, context.inputs))
        start = time.perf_counter()
        episodes = evaluate(scenario, timed, seeds, exposure=True)
        # The rest of the loop's time is the simulator's step, the allocator's included.
        environment_s = time.perf_counter() - start - timed.seconds
        # Machine-dependent, so apart from the episodes: the report's costs file reads it.
        write_text_atomic(context.out_dir / TIMING_FILE, json.dumps(
            {"decision_s": timed.seconds, "environment_s": environment_s,
             "world_steps": timed.world_steps}))
    rows = [{"episode": i, "episode_seed": s, **e} for i, (s, e) in enumerate(
        zip(seeds, episodes, strict=True))]
    write_text_atomic(context.out_dir / "episodes.csv", csv_text(rows, EPISODE_COLUMNS))
    if spec.run_episodes is None:
        for index in range(context.recorded):
            _record(context, spec, seeds[index], index)


def _record(context: EvaluationContext, spec, episode_seed: int, index: int) -> None:
    """One episode again with a fresh policy, traced step by step, saved for the figures and
    logged to a Rerun recording."""
    from study.recording import write_recording
    from study.world.trace import save_trace, trace_episode

    scenario = spec.evaluation_scenario(context.scenario)
    policy = spec.policy(scenario, context.seed, context.inputs)
    trace = trace_episode(scenario, policy, episode_seed)
    save_trace(trace, context.out_dir / f"trace{index}.npz")
    write_recording(trace, scenario, context.out_dir / f"episode{index}.rrd",
                    method=context.method, scenario=scenario.name)


NOT_SHARED = "--runs must be a folder every node shares"
MARK_FILE = ".driver.json"  # hidden: the checks that a folder is empty or finished skip it


class FolderNotShared(RuntimeError):
    """A job's node does not see the study's folder the driver wrote (``StudyMark``)."""


@dataclass(frozen=True)
class StudyMark:
    """A token the driver writes in the study's folder before any job starts, and each job
    looks for on arrival: on a cluster the jobs exchange only folder paths, and a node that
    sees another folder at that path (its own disk, an unmounted share) would work there, out
    of the driver's sight."""

    folder: Path  # runs/<study>/, an absolute path
    token: str

    @classmethod
    def write(cls, folder: Path) -> StudyMark:
        mark = cls(Path(folder), secrets.token_hex(16))
        write_text_atomic(mark.folder / MARK_FILE, json.dumps(
            {"token": mark.token, "driver": f"pid {os.getpid()} on {socket.gethostname()}"}))
        return mark

    def remove(self) -> None:
        (self.folder / MARK_FILE).unlink(missing_ok=True)

    def check(self) -> None:
        """``FolderNotShared`` naming this node and the path unless it sees the driver's
        token there."""
        try:
            seen = json.loads((self.folder / MARK_FILE).read_text(encoding="utf-8"))["token"]
        except (OSError, ValueError, KeyError, TypeError):
            seen = None
        if seen != self.token:
            what = "another study's folder" if seen is not None else "no study folder"
            raise FolderNotShared(f"node {socket.gethostname()} sees {what} at {self.folder}: "
                                  f"{NOT_SHARED}")


DONE_GRACE_S = 30.0  # how long the driver looks for a done.json its node says it wrote


def missing_done(job: Job, grace_s: float = DONE_GRACE_S) -> str | None:
    """Why ``job``, reported finished by its node, is not finished as this process sees it
    (no ``done.json`` in its folder), or None. Looked for again for ``grace_s`` seconds,
    listing the folder each time: an NFS client may go on saying a file another node made
    is missing until its attribute cache expires (30-60 s by default)."""
    deadline = time.monotonic() + grace_s
    while True:
        with contextlib.suppress(OSError):
            if DONE_FILE in os.listdir(job.out_dir):  # a listing revalidates the folder
                return None
        if time.monotonic() >= deadline:
            break
        time.sleep(1.0)
    return (f"{FolderNotShared.__name__}: its node finished it, but {job.out_dir / DONE_FILE} "
            f"is not there as the driver sees it: {NOT_SHARED}")


def run_job(job: Job, mark: StudyMark | None = None) -> float:
    """Run one job in its folder (unless finished) and mark it done; returns its wall time.
    ``mark``: the driver's token, checked first (``StudyMark``).

    torch runs single-threaded in every job, whatever the executor, so that results do not
    depend on how jobs are spread over cores (float reductions differ between thread counts).
    """
    if mark is not None:
        mark.check()
    if job.done:
        return 0.0
    # One attempt at a time in a job's folder: a Ray retry beside an attempt on a node that
    # is cut off but still running, or a rerun beside the orphans of a lost head, is refused
    # (FolderInUse, naming the holder) instead of writing over the other's files.
    with hold_folder(job.out_dir, f"job '{job.label}'"):
        return _run_job_held(job)


def _run_job_held(job: Job) -> float:
    import torch

    if job.done:  # finished by the attempt that held the folder before
        return 0.0
    torch.set_num_threads(1)
    write_text_atomic(job.out_dir / "job.json", json.dumps(job.spec, indent=2, default=str))
    start = time.perf_counter()
    try:
        with reporting_to(job.out_dir / PROGRESS_FILE):  # its steps, for the progress line
            if isinstance(job.context, EvaluationContext):
                evaluate_method(job.context)
            else:
                get_stage(job.stage).run(job.context)
    except KeyboardInterrupt:
        raise  # stopped, not failed (Ctrl-C): no error.txt, the job stays unfinished
    except BaseException:
        # On a full disk the report may not fit either: the failure itself still counts.
        with contextlib.suppress(OSError):
            write_text_atomic(job.out_dir / "error.txt", traceback.format_exc())
        raise
    wall = time.perf_counter() - start
    (job.out_dir / "error.txt").unlink(missing_ok=True)
    write_text_atomic(job.out_dir / DONE_FILE, json.dumps({
        "wall_s": wall, "label": job.label, "finished": time.time(),
        OUTPUTS_KEY: folder_checksums(job.out_dir, exclude=(DONE_FILE, PROGRESS_FILE,
                                                            LOCK_FILE))},
        indent=1))
    return wall


def job_progress(job: Job) -> tuple[int, int] | None:
    """(steps done, steps) the running ``job`` last reported, or None."""
    return read_progress(job.out_dir / PROGRESS_FILE)


def changed_output(folder: Path) -> str | None:
    """Why a finished job's outputs can no longer be trusted (a file named in its done.json
    missing, or different), or None when they all match. A done.json from before checksums
    were recorded gets them now (adopted: from then on they are checked)."""
    done_path = Path(folder) / DONE_FILE
    try:
        done = json.loads(done_path.read_text(encoding="utf-8"))
        recorded = done.get(OUTPUTS_KEY) if isinstance(done, dict) else None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return f"{DONE_FILE} is unreadable"
    if recorded is None:
        done = done if isinstance(done, dict) else {}
        done[OUTPUTS_KEY] = folder_checksums(folder, exclude=(DONE_FILE, LOCK_FILE))
        write_text_atomic(done_path, json.dumps(done, indent=1))
        return None
    if not isinstance(recorded, dict):
        return f"{DONE_FILE} records no checksums"
    for name, digest in recorded.items():
        path = Path(folder) / name
        if not path.is_file():
            return f"{name} is missing"
        if file_sha256(path) != digest:
            return f"{name} has changed"
    return None


def verify_finished(jobs: Sequence[Job]) -> list[str]:
    """Check every finished job's outputs; a job whose outputs changed is cleared so that it
    runs again. Returns one line per such job, for the user."""
    notes = []
    for job in jobs:
        if not job.done:
            continue
        try:
            reason = changed_output(job.out_dir)
            if reason is not None:
                shutil.rmtree(job.out_dir)
                notes.append(f"note: {job.label}: {reason} since it finished; running it again")
        except OSError as err:  # a read-only folder: the study cannot redo the job
            raise ConfigError(f"{job.label}: its outputs in {job.out_dir} changed since it "
                              f"finished, and they cannot be cleared to run it again "
                              f"({err.strerror or err}); make the folder writable or remove "
                              "it") from None
    return notes
