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
    OUTPUTS_KEY,
    changed_output,
    evaluate_method,
    job_progress,
    run_job,
    verify_finished,
)
from study.world.config import ConfigError
from study.world.io import hold_folder

__all__ = [
    "DATASET_STAGE", "DONE_FILE", "EPISODE_COLUMNS", "EVALUATION_RESULT_VERSION",
    "MAX_EPISODES", "MAX_NAME_LENGTH", "OUTPUTS_KEY", "PROGRESS_FILE", "STUDY_PRESETS",
    "EvaluationContext", "Job", "StudyConfig", "StudyError", "build_jobs", "changed_output",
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
    from study.executors import make_executor, run_graph
    from study.report import write_report

    jobs = build_jobs(config, runs_root)
    check_separate_folders(runs_root, reports_root, config.name)
    # The lock outside the executor: it is let go only once every worker has stopped. (A bad
    # --executor, --workers or --address still leaves nothing: the lock removes the folder
    # it made, empty.)
    with hold_folder(Path(runs_root) / config.name, "--runs"), \
            make_executor(executor, workers=workers, address=address) as backend:
        for note in verify_finished(jobs):
            print(note, file=sys.stderr)
        manifest = write_manifest(config, jobs, runs_root)
        pending = [job for job in jobs if not job.done]
        failures = run_graph(pending, backend, run_job, progress=progress,
                             label=f"study {config.name}",
                             progress_of=job_progress) if pending else {}
        if failures:
            first_key, message = next(iter(failures.items()))
            first = next(j for j in jobs if j.key == first_key)
            more = f" (and {len(failures) - 1} more)" if len(failures) > 1 else ""
            details = first.out_dir / "error.txt"
            raise StudyError(f"stage '{first.label}' failed: {message}{more}; finished stages "
                             f"are kept in {Path(runs_root) / config.name}"
                             + (f", details in {details}" if details.exists() else ""))
    return write_report(manifest, Path(reports_root) / config.name)
