"""The study: train, collect, plan, evaluate every method × scenario × seed, then report.

A study is a typed config (``StudyConfig``; presets ``smoke``, ``quick``, ``paper``). It becomes
a graph of jobs:

    expert → dataset → maicql, bc, gail      (stages: one job per scenario × seed)
    evaluate                                  (one job per method × scenario × seed)

Each job runs in ``runs/<study>/<stage>/<label>-<hash>/``, where the hash covers everything that
determines its result: the stage's settings as its run resolves them (defaults included), the
code's result version of the stage or method, the resolved scenario, the seed and the hashes of
the jobs it reads. A job is finished when its ``done.json`` exists (written last); ``job.json``
beside it records the config that made it. Re-running a study skips finished jobs, resumes an
interrupted one from its checkpoints, and reruns only the jobs whose config (or whose upstream
jobs' config) changed. Jobs run on an executor (``study.executors``: in-process, a local process
pool, or Ray); each job is deterministic given its seed, so the executor does not change results.

The report (``study.report``) is written from ``runs/<study>/manifest.json`` and the files the
jobs wrote; it never re-runs anything.

One module a job of the pipeline: ``config`` (``StudyConfig``, the presets, ``load_study``),
``jobs`` (the graph and its keys, ``build_jobs``), ``running`` (one job in its folder, the
checksums of a finished job's outputs), ``manifest`` (what the report reads); this module runs
a study (``run_study``) and keeps every name importable from ``study.pipeline``.
"""

from __future__ import annotations

import functools
import os
import sys
from pathlib import Path

from study.pipeline.config import (
    DATASET_STAGE,
    MAX_EPISODES,
    MAX_NAME_LENGTH,
    STUDY_PRESETS,
    StudyConfig,
    check_study_name,
    load_study,
)
from study.pipeline.jobs import (
    DONE_FILE,
    EVALUATION_RESULT_VERSION,
    PROGRESS_FILE,
    EvaluationContext,
    Job,
    build_jobs,
    evaluation_cost_group,
)
from study.pipeline.manifest import write_manifest
from study.pipeline.running import (
    EPISODE_COLUMNS,
    NOT_SHARED,
    OUTPUTS_KEY,
    FolderNotShared,
    StudyMark,
    changed_output,
    evaluate_method,
    job_progress,
    missing_done,
    run_job,
    verify_finished,
)
from study.world.config import ConfigError
from study.world.io import hold_folder

__all__ = [
    "DATASET_STAGE", "DONE_FILE", "EPISODE_COLUMNS", "EVALUATION_RESULT_VERSION",
    "MAX_EPISODES", "MAX_NAME_LENGTH", "NOT_SHARED", "OUTPUTS_KEY", "PROGRESS_FILE", "RAY_LOG",
    "STUDY_PRESETS", "EvaluationContext", "FolderNotShared", "Job", "StudyConfig",
    "StudyError", "StudyMark", "absolute", "build_jobs", "changed_output",
    "check_separate_folders", "check_study_name", "evaluate_method", "evaluation_cost_group",
    "job_progress", "load_study", "run_job", "run_study", "write_manifest",
]


def check_separate_folders(runs_root: Path, reports_root: Path, name: str) -> None:
    """``ConfigError`` if the study's report folder and its runs folder are one folder, or
    one lies inside the other: the report would be written over the jobs it is read from."""
    runs, report = (Path(runs_root) / name).resolve(), (Path(reports_root) / name).resolve()
    if runs == report or runs in report.parents or report in runs.parents:
        raise ConfigError(f"--runs {runs_root} and --out {reports_root}: the study's runs "
                          f"({runs}) and its report ({report}) would share a folder; give "
                          "them different folders")


RAY_LOG = "ray.log"  # runs/<study>/: Ray's own log lines, kept off the terminal


class StudyError(RuntimeError):
    """A job failed; the finished jobs are kept and the message names the failed stage."""


def run_study(config: StudyConfig, runs_root: Path = Path("runs"),
              reports_root: Path = Path("reports"), executor: str = "process",
              workers: int | None = None, address: str | None = None,
              progress: bool = True) -> Path:
    """Run every unfinished job of the study, then write ``reports_root/<name>/``.

    The study's folder ``runs_root/<name>/`` is owned by this process throughout
    (``hold_folder``): a second study of the same name and runs folder is refused with
    ``FolderInUse`` naming this one, so that no job ever runs twice at once."""
    from study.executors import make_executor
    from study.report import write_report

    # Absolute before any job is sent: a job on another node (or a Ray worker started in
    # another folder) reads the same path the driver means.
    runs_root, reports_root = absolute(runs_root), absolute(reports_root)
    study_dir = runs_root / config.name
    jobs = build_jobs(config, runs_root)
    check_separate_folders(runs_root, reports_root, config.name)
    # The lock outside the executor: it is let go only once every worker has stopped. (A bad
    # --executor, --workers or --address still leaves nothing: the lock removes the folder
    # it made, empty.)
    with hold_folder(study_dir, "--runs"), \
            make_executor(executor, workers=workers, address=address,
                          log_path=study_dir / RAY_LOG) as backend:
        for note in verify_finished(jobs):
            print(note, file=sys.stderr)
        manifest = write_manifest(config, jobs, runs_root)
        pending = [job for job in jobs if not job.done]
        failures = _run_pending(pending, backend, study_dir, progress, config.name)
        if failures:
            first_key, message = next(iter(failures.items()))
            first = next(j for j in jobs if j.key == first_key)
            if NOT_SHARED in message:  # the setup, not the job: bad input
                raise ConfigError(f"--runs {runs_root}: job '{first.label}': "
                                  f"{message.split(': ', 1)[-1]}")
            more = f" (and {len(failures) - 1} more)" if len(failures) > 1 else ""
            details = first.out_dir / "error.txt"
            raise StudyError(f"stage '{first.label}' failed: {message}{more}; finished stages "
                             f"are kept in {study_dir}"
                             + (f", details in {details}" if details.exists() else ""))
    return write_report(manifest, reports_root / config.name)


def _run_pending(pending: list[Job], backend, study_dir: Path, progress: bool,
                 name: str) -> dict[str, str]:
    """Run the unfinished jobs; {failed job key: message}. The driver's mark is in the
    study's folder only while they run (``StudyMark``): like the lock, it belongs to a run."""
    from study.executors import run_graph

    if not pending:
        return {}
    mark = StudyMark.write(study_dir)
    try:
        return run_graph(pending, backend, functools.partial(run_job, mark=mark),
                         progress=progress, label=f"study {name}", progress_of=job_progress,
                         check_finished=missing_done)
    finally:
        mark.remove()


def absolute(path: Path) -> Path:
    """``path`` made absolute against this process's working folder, ``..`` taken out and
    symbolic links kept (a link every node has means the same on each). The working folder
    as the shell named it (``$PWD``, where it is this folder): ``os.getcwd()`` resolves its
    links, into a path the other nodes may not have."""
    here = os.getcwd()
    shell = os.environ.get("PWD")
    if shell and os.path.isabs(shell):
        try:
            if os.path.samefile(shell, here):
                here = shell
        except OSError:
            pass
    return Path(os.path.normpath(os.path.join(here, path)))
