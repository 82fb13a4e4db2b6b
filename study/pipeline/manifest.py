"""The manifest of a study's runs (``runs/<study>/manifest.json``, ``study.toml`` beside it):
what the report reads, so that it never re-runs anything."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from study.machine import describe_machine, git_commit, same_kernels
from study.pipeline.config import StudyConfig
from study.pipeline.jobs import Job
from study.world.config import scenario_to_toml, to_toml
from study.world.io import write_text_atomic


def write_manifest(config: StudyConfig, jobs: Sequence[Job], runs_root: Path) -> Path:
    """``runs/<study>/manifest.json``: the study config and every job's folder, for the report."""
    study_dir = Path(runs_root) / config.name

    path = study_dir / "manifest.json"
    commits = []  # every commit this study's jobs ran at, oldest first (a study may resume)
    if path.exists():
        earlier = json.loads(path.read_text(encoding="utf-8"))
        commits = earlier.get("git_commits") or [earlier.get("git_commit", "unknown")]
    if not commits or commits[-1] != git_commit():
        commits.append(git_commit())
    # Every machine this study's jobs ran on, oldest first: the learners' numbers depend on
    # its CPU features and numeric libraries (study/machine.py says why).
    machines = earlier.get("machines", []) if path.exists() else []
    here = describe_machine()
    if not machines or not same_kernels(machines[-1], here):
        machines.append(here)
    manifest = {
        "study": config.model_dump(mode="json"),
        "git_commits": commits,
        "machines": machines,
        # the scenarios exactly as the jobs got them (resolved once, in build_jobs)
        "scenarios": {j.spec["scenario_source"]: scenario_to_toml(j.context.scenario)
                      for j in jobs},
        "jobs": [{"key": j.key, "stage": j.stage, "label": j.label,
                  "folder": str(j.out_dir.relative_to(study_dir)),
                  "method": getattr(j.context, "method", None),
                  "scenario": j.spec["scenario_source"],
                  "mixture": j.mixture,
                  "seed": j.context.seed} for j in jobs],
    }
    write_text_atomic(path, json.dumps(manifest, indent=2))
    write_text_atomic(study_dir / "study.toml", to_toml(config.model_dump(mode="json")))
    return path
