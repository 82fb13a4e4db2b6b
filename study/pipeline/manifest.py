"""The manifest of a study's runs (``runs/<study>/manifest.json``, ``study.toml`` beside it):
what the report reads, so that it never re-runs anything."""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from study.machine import describe_machine, git_commit, same_kernels
from study.pipeline.config import StudyConfig
from study.pipeline.jobs import Job
from study.world.config import scenario_to_toml, to_toml
from study.world.io import write_text_atomic


def read_earlier(path: Path) -> tuple[dict[str, Any], str | None]:
    """The manifest an earlier run of the study wrote at ``path`` ({} if none), and a note for
    the user when it could not be read: then it is set aside (renamed, never deleted) and the
    new one is rebuilt from the study's config and its jobs' own ``done.json`` files, which
    say what finished. Only its history is lost (the commits and machines of earlier runs)."""
    if not path.exists():
        return {}, None
    try:
        earlier = json.loads(path.read_text(encoding="utf-8"))
        _check_history(earlier)
        return earlier, None
    except (UnicodeDecodeError, ValueError, RecursionError) as err:  # JSONDecodeError too
        reason = "empty" if path.stat().st_size == 0 else f"not a manifest: {err}"
    stamp = time.strftime("%Y%m%d-%H%M%S")
    aside = path.with_name(f"{path.name}.unreadable-{stamp}")
    for attempt in range(2, 1000):  # never over an earlier one set aside in the same second
        if not aside.exists():
            break
        aside = path.with_name(f"{path.name}.unreadable-{stamp}-{attempt}")
    path.rename(aside)
    return {}, (f"note: {path} could not be read ({reason}); set aside as {aside.name} and "
                "rebuilt from the study's config and its jobs' done.json files (the commits "
                "and machines of earlier runs are not in it)")


def _check_history(earlier: Any) -> None:
    """``ValueError`` unless ``earlier`` is a manifest whose history the study extends: an
    object, its ``git_commits`` a list of strings, its ``machines`` a list of objects."""
    if not isinstance(earlier, dict):
        raise ValueError(f"a JSON {type(earlier).__name__}, not an object")
    commits = earlier.get("git_commits", [])
    if not isinstance(commits, list) or not all(isinstance(c, str) for c in commits):
        raise ValueError("git_commits is not a list of commits")
    machines = earlier.get("machines", [])
    if not isinstance(machines, list) or not all(isinstance(m, dict) for m in machines):
        raise ValueError("machines is not a list of machine records")


def write_manifest(config: StudyConfig, jobs: Sequence[Job], runs_root: Path) -> Path:
    """``runs/<study>/manifest.json``: the study config and every job's folder, for the report.
    An unreadable one left by an earlier run is set aside with a note (``read_earlier``)."""
    study_dir = Path(runs_root) / config.name

    path = study_dir / "manifest.json"
    earlier, note = read_earlier(path)
    if note is not None:
        print(note, file=sys.stderr)
    # Every commit this study's jobs ran at, oldest first (a study may resume).
    commits = list(earlier.get("git_commits") or [earlier.get("git_commit", "unknown")]
                   if earlier else [])
    if not commits or commits[-1] != git_commit():
        commits.append(git_commit())
    # Every machine this study's jobs ran on, oldest first: the learners' numbers depend on
    # its CPU features and numeric libraries (study/machine.py says why).
    machines = list(earlier.get("machines", []))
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
