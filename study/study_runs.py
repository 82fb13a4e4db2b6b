"""What the jobs of one study wrote, indexed for the report (``read_runs``)."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from study.results import ResultsError, StudyResults, load_results


@dataclass
class StudyRuns:
    """What the jobs of one study wrote (``study.results``), indexed for the report."""

    results: StudyResults
    scenario_toml: dict[str, str]
    table_mixture: str  # the mixture whose learners Table I shows ('' without a ladder)
    evaluate_dirs: dict[tuple[str, str, int], Path]  # Table I's jobs only
    stage_dirs: dict[tuple[str, str, int], Path]  # (stage, scenario, seed) → folder
    git_commit: str  # the code the study's jobs ran with ("A, then B" when resumed)
    machines: list[dict[str, Any]]  # the machines the jobs ran on (study/machine.py)

    @property
    def study_dir(self) -> Path:
        return self.results.folder

    @property
    def config(self) -> dict[str, Any]:
        return self.results.config

    @property
    def table_episodes(self) -> pd.DataFrame:
        """The episodes of Table I: every method, the ladder's learners on one mixture."""
        episodes = self.results.episodes
        return episodes[episodes["mixture"].isin(["", self.table_mixture])] if (
            self.table_mixture) else episodes


def table_mixture(config: dict[str, Any]) -> str:
    """Table I shows the ladder's learners trained on the expert's data (or the first)."""
    mixtures = config.get("mixtures") or []
    return "" if not mixtures else ("expert" if "expert" in mixtures else mixtures[0])


def read_runs(manifest_path: Path) -> StudyRuns:
    manifest_path = Path(manifest_path)
    if not manifest_path.exists():
        raise FileNotFoundError(f"{manifest_path}: no study manifest (run the study first)")
    results = load_results(manifest_path)
    manifest = results.manifest
    named = results.config.get("name")
    if named != manifest_path.parent.name:  # a study folder copied under another name
        raise ResultsError(f"{manifest_path}: the manifest of study '{named}', not of "
                           f"'{manifest_path.parent.name}'; report it under its own name "
                           f"(a runs folder with it in {named}/, and --name {named})")
    shown = table_mixture(results.config)
    evaluate_dirs, stage_dirs = {}, {}
    for job in results.jobs.itertuples():
        if shown and job.mixture not in ("", shown):
            continue
        if job.stage == "evaluate":
            evaluate_dirs[(job.method, job.scenario, job.seed)] = Path(job.folder)
        else:
            stage_dirs[(job.stage, job.scenario, job.seed)] = Path(job.folder)
    commits = manifest.get("git_commits") or [manifest.get("git_commit", "unknown")]
    return StudyRuns(results, manifest["scenarios"], shown, evaluate_dirs, stage_dirs,
                     ", then ".join(commits), manifest.get("machines", []))


def _read_csv(path: Path) -> list[dict[str, float]]:
    if not path.exists():
        return []
    with path.open(newline="", encoding="utf-8") as handle:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(handle)]
