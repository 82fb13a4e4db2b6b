"""A study's results as tidy pandas DataFrames, for the report and for a notebook.

    >>> from study.results import load_results
    >>> results = load_results("runs/quick")           # or "reports/quick" (a report folder)
    >>> results.episodes.groupby(["method", "scenario"])["repair_rate"].mean()
    >>> results.intervals("net_profit")                 # IQM and 95% bootstrap interval

``episodes`` has one row per evaluation episode: method, scenario, mixture (the dataset an
offline-trained method learnt from; empty for a method that learnt from none), seed, episode,
episode_seed, every metric of ``study.world.metrics``, steps and ``normalised_score``. ``per_seed``
has one row per method × scenario × mixture × seed: each metric's mean over that seed's
episodes, and the episode count.

The normalised score is D4RL's, 100·(R − R_random)/(R_expert − R_random), with R the episode's
cumulative reward (the paper's reward) and the two references that the dataset of the same
scenario and seed stores in its metadata (the expert's and a random policy's mean return on the
same episode seeds; ``rl.dataset``). 0 is random, 100 the expert. It is NaN where the study
collected no dataset for that scenario and seed.

From a runs folder (``runs/<study>/``) every number is read from the jobs' own files, each
first checked against the SHA-256 its job recorded in ``done.json`` when it finished; from a
report folder (``reports/<study>/``) from its ``episodes.parquet`` (or ``episodes.csv``).
Anything that cannot be read gives ``ResultsError``, one line naming the file.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from study.stats import Interval, bootstrap_iqm
from study.world.exposure import EXPOSURE_NAMES
from study.world.metrics import METRIC_NAMES

KEYS = ("method", "scenario", "mixture", "seed")
EPISODE_FIELDS = ("episode", "episode_seed", *METRIC_NAMES, *EXPOSURE_NAMES, "steps")
EPISODE_FRAME_COLUMNS = (*KEYS, *EPISODE_FIELDS, "normalised_score")
PER_SEED_COLUMNS = (*KEYS, *METRIC_NAMES, "normalised_score", "episodes")
DATASET_STAGE = "dataset"
DATASET_FILE = "dataset.npz"


def slug(text: str) -> str:
    """A folder-name form of a method or scenario name: 'LNS plan' → 'lns-plan'."""
    return re.sub(r"[^A-Za-z0-9]+", "-", text).strip("-").lower()



class ResultsError(ValueError):
    """Results that cannot be read or used; the message is one line naming the file."""


@dataclass
class StudyResults:
    """The evaluation episodes of one study (``episodes``), and where each job's files are."""

    folder: Path
    config: dict[str, Any]  # the study config as the manifest (or study.toml) records it
    episodes: pd.DataFrame
    jobs: pd.DataFrame  # one row per job: key, stage, label, folder, method, scenario, …
    manifest: dict[str, Any] = field(default_factory=dict)  # runs/<study>/manifest.json

    @property
    def per_seed(self) -> pd.DataFrame:
        """One row per method × scenario × mixture × seed: each metric's mean, and the count."""
        frame = self.episodes
        grouped = frame.groupby(list(KEYS), sort=False, dropna=False)
        means = grouped[[*METRIC_NAMES, "normalised_score"]].mean()
        means["episodes"] = grouped.size()
        return means.reset_index()[list(PER_SEED_COLUMNS)]

    def intervals(self, metric: str, by: Sequence[str] = ("method", "scenario", "mixture"),
                  episodes: pd.DataFrame | None = None) -> pd.DataFrame:
        """IQM over all episodes of all seeds of each group of ``by``, with its 95%
        two-level bootstrap interval (``study.stats``): columns ``by`` + iqm, low, high."""
        frame = self.episodes if episodes is None else episodes
        rows = []
        for key, group in frame.groupby(list(by), sort=False, dropna=False):
            point, low, high = seed_interval(group, metric)
            rows.append((*(key if isinstance(key, tuple) else (key,)), point, low, high))
        return pd.DataFrame(rows, columns=[*by, "iqm", "low", "high"])


def score_matrix(episodes: pd.DataFrame, metric: str) -> np.ndarray:
    """[seeds, episodes] of one metric of one group (seeds in ascending order)."""
    ordered = episodes.sort_values(["seed", "episode"], kind="stable")
    counts = ordered.groupby("seed").size()
    if counts.nunique() != 1:
        raise ResultsError(f"{metric}: the seeds have different numbers of episodes "
                           f"({dict(counts)})")
    return ordered[metric].to_numpy(dtype=float).reshape(len(counts), int(counts.iloc[0]))


def seed_interval(episodes: pd.DataFrame, metric: str) -> Interval:
    """The IQM of one group's episodes and its seeds-then-episodes bootstrap interval."""
    return bootstrap_iqm([score_matrix(episodes, metric)])


# ------------------------------------------------------------------ loading


def load_results(path: str | Path) -> StudyResults:
    """A study's results from its runs folder (``runs/<name>`` or its ``manifest.json``) or
    from a report folder (``reports/<name>``)."""
    path = Path(path)
    if path.name == "manifest.json" or (path / "manifest.json").exists():
        return _from_runs(path if path.name == "manifest.json" else path / "manifest.json")
    if (path / "episodes.parquet").exists() or (path / "episodes.csv").exists():
        return _from_report(path)
    raise ResultsError(f"{path}: no study results here (expected a runs folder with "
                       "manifest.json, or a report folder with episodes.parquet or episodes.csv)")


def _from_runs(manifest_path: Path) -> StudyResults:
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
        jobs = manifest["jobs"]
        config = manifest["study"]
        if not isinstance(jobs, list) or not isinstance(config, dict):
            raise TypeError("its jobs are not a list or its study not an object")
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError,
            RecursionError) as err:
        raise ResultsError(f"{manifest_path}: not a study manifest ({_reason(err)})") from None
    study_dir = manifest_path.parent
    job_rows = []
    known = _known_names()
    for job in jobs:
        _check_known(manifest_path, job, *known)
        folder = study_dir / job["folder"]
        if not (folder / "done.json").exists():
            raise ResultsError(f"{folder}: job '{job['label']}' has not finished (run the "
                               "study again to finish it)")
        job_rows.append({"key": job["key"], "stage": job["stage"], "label": job["label"],
                         "folder": folder, "method": job.get("method"),
                         "scenario": job["scenario"], "mixture": job.get("mixture") or "",
                         "seed": int(job["seed"])})
    job_frame = pd.DataFrame(job_rows, columns=["key", "stage", "label", "folder", "method",
                                                "scenario", "mixture", "seed"])
    references = _dataset_references(job_frame)
    parts = []
    for job in job_rows:
        if job["stage"] != "evaluate":
            continue
        frame = _read_episodes(verified_file(job["folder"], "episodes.csv"))
        for column in KEYS:
            frame.insert(KEYS.index(column), column, job[column])
        parts.append(frame)
    episodes = (pd.concat(parts, ignore_index=True) if parts
                else pd.DataFrame(columns=list(EPISODE_FRAME_COLUMNS)))
    episodes["normalised_score"] = _normalised(episodes, references)
    return StudyResults(study_dir, config, _typed(episodes), job_frame, manifest)


def _known_names() -> tuple[list[str], list[str]]:
    """The project's stages and methods, read once per manifest."""
    from study.world.registry import method_names, stage_names

    return stage_names(), method_names()


def _check_known(manifest_path: Path, job: dict[str, Any], stages: list[str],
                 methods: list[str]) -> None:
    """``ResultsError`` for a manifest job whose stage or method this project does not know:
    its files cannot have been written by this code, so nothing of it is trusted."""
    if not isinstance(job, dict):
        raise ResultsError(f"{manifest_path}: a job entry is not an object ({job!r:.60})")
    stage, method = job.get("stage"), job.get("method")
    if stage != "evaluate" and stage not in stages:
        raise ResultsError(f"{manifest_path}: job '{job.get('label')}' names stage {stage!r}, "
                           f"which this project does not know (its stages: evaluate, "
                           f"{', '.join(stages)})")
    if stage == "evaluate" and method not in methods:
        raise ResultsError(f"{manifest_path}: job '{job.get('label')}' names method "
                           f"{method!r}, which this project does not know (its methods: "
                           f"{', '.join(methods)})")


def _from_report(folder: Path) -> StudyResults:
    parquet, csv = folder / "episodes.parquet", folder / "episodes.csv"
    try:
        # An empty mixture reads back as NaN from the CSV; _typed makes it '' again.
        episodes = pd.read_parquet(parquet) if parquet.exists() else pd.read_csv(csv)
    except Exception as err:  # pyarrow and pandas raise many kinds for a broken file
        raise ResultsError(f"{parquet if parquet.exists() else csv}: cannot read it "
                           f"({_reason(err)})") from None
    _fill_exposure(episodes)
    missing = [c for c in (*KEYS, *EPISODE_FIELDS) if c not in episodes.columns]
    if missing == ["mixture"]:  # a report written before the data ladder
        episodes.insert(2, "mixture", "")
    elif missing:
        raise ResultsError(f"{folder}: episodes have no '{missing[0]}' column")
    if "normalised_score" not in episodes.columns:
        episodes["normalised_score"] = math.nan
    config: dict[str, Any] = {}
    if (folder / "study.toml").exists():
        import tomllib

        config = tomllib.loads((folder / "study.toml").read_text(encoding="utf-8"))
    empty = pd.DataFrame(columns=["key", "stage", "label", "folder", "method", "scenario",
                                  "mixture", "seed"])
    return StudyResults(folder, config, _typed(episodes), empty)


def _fill_exposure(episodes: pd.DataFrame) -> None:
    """Episodes evaluated before the turbulence exposure (evaluation v4) get its columns,
    NaN: unknown."""
    for name in EXPOSURE_NAMES:
        if name not in episodes.columns:
            episodes[name] = math.nan


def _typed(episodes: pd.DataFrame) -> pd.DataFrame:
    episodes = episodes[list(EPISODE_FRAME_COLUMNS)].copy()
    for column in ("method", "scenario", "mixture"):
        # object first: a column read back all empty is float NaN, which "" cannot fill
        episodes[column] = episodes[column].astype(object).fillna("").astype(str)
    for column in ("seed", "episode", "episode_seed"):
        episodes[column] = episodes[column].astype("int64")
    # steps and the exposure: NaN for the bound
    for column in (*METRIC_NAMES, *EXPOSURE_NAMES, "steps", "normalised_score"):
        episodes[column] = episodes[column].astype(float)
    return episodes.reset_index(drop=True)


def verified_file(folder: Path, name: str) -> Path:
    """``folder/name``, once it matches the checksum its job's done.json recorded for it."""
    from study.world.io import file_sha256

    path, done_path = Path(folder) / name, Path(folder) / "done.json"
    try:
        recorded = json.loads(done_path.read_text(encoding="utf-8")).get("outputs")
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError):
        raise ResultsError(f"{done_path}: unreadable") from None
    if not isinstance(recorded, dict):
        raise ResultsError(f"{done_path}: records no checksums of the job's outputs (it "
                           "finished before they were recorded): run the study again, which "
                           "checks and records them")
    if name not in recorded:
        raise ResultsError(f"{path}: its job did not write it")
    if not path.is_file():
        raise ResultsError(f"{path}: missing since its job finished: run the study again to "
                           "redo the job")
    if file_sha256(path) != recorded[name]:
        raise ResultsError(f"{path}: changed since its job finished (checksum mismatch): run "
                           "the study again to redo the job")
    return path


def _read_episodes(path: Path) -> pd.DataFrame:
    try:
        frame = pd.read_csv(path)
    except FileNotFoundError:
        raise ResultsError(f"{path}: missing (the job is marked done; delete its done.json "
                           "to run it again)") from None
    except Exception as err:
        raise ResultsError(f"{path}: cannot read it ({_reason(err)})") from None
    _fill_exposure(frame)
    missing = [c for c in EPISODE_FIELDS if c not in frame.columns]
    if missing:
        raise ResultsError(f"{path}: no '{missing[0]}' column")
    try:
        return frame[list(EPISODE_FIELDS)].astype(float).astype(
            {c: "int64" for c in ("episode", "episode_seed")})
    except (ValueError, TypeError) as err:
        raise ResultsError(f"{path}: not numbers ({_reason(err)})") from None


def _dataset_references(jobs: pd.DataFrame) -> dict[tuple[str, int], tuple[float, float]]:
    """(scenario, seed) → (random, expert) reference returns of that scenario's and seed's
    dataset (every mixture's dataset of one expert stores the same references)."""
    references: dict[tuple[str, int], tuple[float, float]] = {}
    for job in jobs[jobs["stage"] == DATASET_STAGE].itertuples():
        key = (job.scenario, job.seed)
        if key not in references:
            references[key] = dataset_references(verified_file(Path(job.folder),
                                                               DATASET_FILE))
    return references


def dataset_qualities(jobs: pd.DataFrame) -> pd.DataFrame:
    """One row per dataset job (scenario, mixture, seed) with the data's own normalised return
    as its metadata stores it: NaN where it has none (reward terms unknown, as in ``replay``,
    or a file from before it was stored)."""
    from rl.dataset import DatasetError, read_metadata

    rows = []
    for job in jobs[jobs["stage"] == DATASET_STAGE].itertuples():
        if not (Path(job.folder) / DATASET_FILE).exists():  # a report's copy has no runs
            continue
        try:
            value = read_metadata(verified_file(Path(job.folder), DATASET_FILE)).get(
                "normalised_return")
        except DatasetError as err:
            raise ResultsError(str(err)) from None
        rows.append((job.scenario, job.mixture, job.seed,
                     float(value) if isinstance(value, int | float) else math.nan))
    return pd.DataFrame(rows, columns=["scenario", "mixture", "seed", "normalised_return"])


def dataset_references(path: Path) -> tuple[float, float]:
    """The (random, expert) reference returns a dataset file's metadata stores."""
    from rl.dataset import DatasetError, read_metadata

    try:
        metadata = read_metadata(path)
    except DatasetError as err:
        raise ResultsError(str(err)) from None
    found = metadata.get("reference_returns")
    values = (found.get("random"), found.get("expert")) if isinstance(found, dict) else ()
    if len(values) != 2 or not all(isinstance(v, int | float) and math.isfinite(v)
                                   for v in values):
        raise ResultsError(f"{path}: the metadata holds no finite reference returns "
                           "(reference_returns.random and .expert) to normalise scores with")
    if values[0] == values[1]:
        raise ResultsError(f"{path}: the expert's and the random policy's reference returns "
                           f"are equal ({values[0]}): no scale to normalise scores with")
    return float(values[0]), float(values[1])


def _normalised(episodes: pd.DataFrame,
                references: dict[tuple[str, int], tuple[float, float]]) -> np.ndarray:
    table = pd.DataFrame([(scenario, seed, low, high)
                          for (scenario, seed), (low, high) in references.items()],
                         columns=["scenario", "seed", "random_return", "expert_return"])
    table = table.astype({"scenario": str, "seed": "int64"})
    keys = episodes[["scenario", "seed"]].astype({"scenario": str, "seed": "int64"})
    joined = keys.merge(table, how="left", on=["scenario", "seed"])  # keeps the left order
    from rl.dataset import normalised_score

    return normalised_score(episodes["cumulative_reward"].to_numpy(float),
                            joined["random_return"].to_numpy(float),
                            joined["expert_return"].to_numpy(float))


def _reason(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return text[0] if text else type(err).__name__


# ------------------------------------------------------------------ writing


def write_frame(frame: pd.DataFrame, path: Path) -> None:
    """A DataFrame as Parquet, written to a temporary file and renamed into place."""
    from study.world.io import atomic_file

    with atomic_file(path, "wb") as handle:
        frame.to_parquet(handle, index=False)
