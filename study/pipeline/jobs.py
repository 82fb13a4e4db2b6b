"""The job graph of a study: one job per stage × scenario × seed and per method × scenario ×
seed (and per dataset mixture, on the data ladder), each keyed by what decides its result.

A job's key is its folder's name, ``<label>-<hash>``; the hash covers the stage's settings as
its run resolves them (defaults included), the code's result version of the stage or method,
the resolved scenario, the seed and the keys of the jobs it reads (``build_jobs``). A job is
finished when its folder holds ``done.json`` (``study.pipeline.running`` writes it last).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from study.pipeline.config import DATASET_STAGE, StudyConfig
from study.results import slug
from study.world.config import ScenarioConfig, scenario_key_dict
from study.world.registry import StageContext, get_method, get_stage, stages_for

# Bump when a code change alters what an evaluation job writes for the same inputs (the
# protocol in evaluate_method and study.world.evaluate); a method's own code has its
# MethodSpec.result_version, a stage's its StageSpec.result_version (docs/design.md, "Job keys").
# 2: the evaluation protocol (train / validation / test episodes, study.world.seeding).
# 3: every evaluation also times its policy's decisions (timing.json; the metrics are v2's).
# 4: every evaluation also records its turbulence exposure (study.world.exposure).
EVALUATION_RESULT_VERSION = 4
PROGRESS_FILE = "progress.json"  # a running job's steps (study.world.progress.reporting_to)
DONE_FILE = "done.json"


@dataclass(frozen=True)
class EvaluationContext:
    method: str
    scenario: ScenarioConfig
    seed: int
    episodes: int
    recorded: int  # episodes to trace and record (only for the study's first seed)
    episode_set: str  # "test" or "validation" (study.world.seeding)
    inputs: dict[str, Path]
    out_dir: Path


@dataclass(frozen=True)
class Job:
    key: str  # the folder name: <label>-<hash>
    stage: str  # a registered stage, or "evaluate"
    label: str  # for people: "expert / turbulent / seed 1"
    needs: tuple[str, ...]  # keys of the jobs whose folders it reads
    context: StageContext | EvaluationContext
    spec: dict[str, Any] = field(compare=False)  # job.json: what determines the result
    mixture: str = ""  # the dataset mixture its data came from; '' for a job that reads none
    work: int = 1  # its work units (steps, episodes): the ETA's and the scheduler's cost model
    prior_s_per_unit: float = 1.0  # a unit's seconds before the study has measured its own

    @property
    def out_dir(self) -> Path:
        return self.context.out_dir

    @property
    def done(self) -> bool:
        return (self.out_dir / DONE_FILE).exists()

    @property
    def cost_group(self) -> str:
        """The jobs whose work units cost alike: a stage's, or one method's evaluations."""
        if isinstance(self.context, EvaluationContext):
            return evaluation_cost_group(self.context.method, self.spec["scenario_source"])
        return self.stage


def evaluation_cost_group(method: str, scenario: str) -> str:
    """The cost group of a method's evaluations in one scenario (a method's cost per episode
    differs by scenario: the plan's by 10× between ``calm`` and ``fleet``)."""
    return f"evaluate {method} / {scenario}"


def _digest(spec: dict[str, Any]) -> str:
    text = json.dumps(spec, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _data_stages(stage_names: Sequence[str]) -> set[str]:
    """The dataset stage and every stage that reads its data, directly or not."""
    data: set[str] = set()
    for stage in stage_names:  # upstream stages first
        if stage == DATASET_STAGE or any(n in data for n in get_stage(stage).needs):
            data.add(stage)
    return data

@dataclass
class _Cell:
    """One scenario × seed of a study's graph: what its jobs share, and the stage jobs made in
    it so far, by (stage, mixture)."""

    config: StudyConfig
    study_dir: Path
    scenario_name: str
    scenario: ScenarioConfig
    scenario_json: dict[str, Any]  # the resolved scenario, as the keys hash it
    seed: int
    data_stages: set[str]
    reward_digest: str
    made: dict[tuple[str, str | None], Job] = field(default_factory=dict)

    @property
    def single_mixture(self) -> str:
        """The mixture of the one dataset, off the ladder."""
        return self.config.stages.get(DATASET_STAGE, {}).get("mixture", "expert")

    def mixtures(self, reads_data: bool) -> tuple[str | None, ...]:
        """The mixtures a job runs once for: each of the ladder's if it reads the data, else
        one (None: its key and label name no mixture)."""
        return (self.config.mixtures or (None,)) if reads_data else (None,)

    def upstream(self, needs: Sequence[str], mixture: str | None) -> dict[str, Job]:
        """The jobs of ``needs`` that a job of ``mixture`` reads: a data stage's of the same
        mixture, any other stage's only one."""
        return {name: self.made[(name, mixture if name in self.data_stages else None)]
                for name in needs}


def build_jobs(config: StudyConfig, runs_root: Path) -> list[Job]:
    """Every job of the study, upstream jobs first.

    With ``mixtures`` (the data ladder) the data stages — the dataset and every learner that
    reads it — and the evaluations of the methods they train run once per mixture; their keys
    and labels name it. Without, no key or label names a mixture (the keys of studies from
    before the ladder stay the same)."""
    scenarios = config.check()
    stage_names = stages_for(config.methods)
    data_stages = _data_stages(stage_names)
    reward_digest = _designed_reward_digest(config.reward)
    jobs: list[Job] = []
    for scenario_name, scenario in scenarios.items():
        scenario_json = scenario_key_dict(scenario)
        for seed in config.seeds:
            cell = _Cell(config, Path(runs_root) / config.name, scenario_name, scenario,
                         scenario_json, seed, data_stages, reward_digest)
            for stage in stage_names:
                for mixture in cell.mixtures(stage in data_stages):
                    jobs.append(_stage_job(cell, stage, mixture))
            for method in config.methods:
                reads_data = any(n in data_stages for n in get_method(method).needs)
                for mixture in cell.mixtures(reads_data):
                    jobs.append(_evaluation_job(cell, method, mixture, reads_data))
    return jobs


def _stage_job(cell: _Cell, stage: str, mixture: str | None) -> Job:
    """The job of a registered stage; the jobs after it in the cell may read it."""
    stage_spec = get_stage(stage)
    upstream = cell.upstream(stage_spec.needs, mixture)
    settings = dict(cell.config.stages.get(stage, {}))
    if mixture is not None and stage == DATASET_STAGE:
        settings["mixture"] = mixture
    # Resolved: the defaults the run fills in are in the key, so a changed default reruns the
    # job; the version, so a changed computation does.
    resolved = stage_spec.resolve_settings(settings)
    spec = {"stage": stage, "settings": resolved, "version": stage_spec.result_version,
            "scenario": cell.scenario_json, "scenario_source": cell.scenario_name,
            "seed": cell.seed, "inputs": _input_keys(upstream)}
    if stage_spec.uses_reward:  # the reward's source, not its name, decides
        spec["reward"] = cell.reward_digest

    def context(out_dir: Path) -> StageContext:
        return StageContext(
            stage=stage, scenario=cell.scenario, scenario_source=cell.scenario_name,
            overrides=dict(cell.config.overrides), seed=cell.seed, settings=settings,
            inputs=_input_dirs(upstream), out_dir=out_dir, reward=cell.config.reward)

    job = _keyed_job(cell, stage, None, spec, upstream, mixture, stage in cell.data_stages,
                     context, stage_spec.work(resolved), stage_spec.prior_s_per_unit)
    cell.made[(stage, mixture)] = job
    return job


def _evaluation_job(cell: _Cell, method: str, mixture: str | None, reads_data: bool) -> Job:
    """The job that evaluates ``method`` (traced and recorded on the study's first seed)."""
    config = cell.config
    method_spec = get_method(method)
    needs = cell.upstream(method_spec.needs, mixture)
    recorded = config.recorded_episodes if cell.seed == config.seeds[0] else 0
    spec = {"stage": "evaluate", "method": method, "scenario": cell.scenario_json,
            "version": [EVALUATION_RESULT_VERSION, method_spec.result_version],
            "scenario_source": cell.scenario_name, "seed": cell.seed,
            "episodes": config.episodes, "recorded": recorded,
            "episode_set": config.episode_set, "inputs": _input_keys(needs)}
    if method_spec.scenario_overrides:
        spec["scenario_overrides"] = dict(method_spec.scenario_overrides)

    def context(out_dir: Path) -> EvaluationContext:
        return EvaluationContext(method, cell.scenario, cell.seed, config.episodes, recorded,
                                 config.episode_set, _input_dirs(needs), out_dir)

    return _keyed_job(cell, "evaluate", method, spec, needs, mixture, reads_data, context,
                      config.episodes + recorded,
                      method_spec.prior_seconds_per_episode(cell.scenario))


def _keyed_job(cell: _Cell, stage: str, method: str | None, spec: dict[str, Any],
               upstream: dict[str, Job], mixture: str | None, reads_data: bool,
               context: Callable[[Path], StageContext | EvaluationContext], work: int,
               prior_s_per_unit: float) -> Job:
    """The job that ``spec`` (with the mixture, where there is one) determines: its key
    ``[<method>-]<scenario>[-<mixture>]-seed<seed>-<hash of spec>`` names its folder,
    ``runs/<study>/<stage>/<key>/``, where ``context`` (given that folder) runs it."""
    if mixture is not None:
        spec = {**spec, "mixture": mixture}
    where = _where(cell.scenario_name, mixture)
    named, title = ("", stage) if method is None else (f"{slug(method)}-", f"{stage} {method}")
    key = f"{named}{slug(where)}-seed{cell.seed}-{_digest(spec)}"
    data_mixture = (mixture or cell.single_mixture) if reads_data else ""
    return Job(key, stage, f"{title} / {where.replace('|', ' / ')} / seed {cell.seed}",
               tuple(j.key for j in upstream.values()), context(cell.study_dir / stage / key),
               spec, data_mixture, work, prior_s_per_unit)


def _input_keys(upstream: dict[str, Job]) -> dict[str, str]:
    return {name: job.key for name, job in upstream.items()}


def _input_dirs(upstream: dict[str, Job]) -> dict[str, Path]:
    return {name: job.out_dir for name, job in upstream.items()}


def _where(scenario: str, mixture: str | None) -> str:
    return scenario if mixture is None else f"{scenario}|{mixture}"


def _designed_reward_digest(name: str) -> str:
    from study.world.rewards.designed import DEFAULT_DESIGNED_REWARD, reward_key

    if name == DEFAULT_DESIGNED_REWARD:
        # The simulator's own reward. "seed" is what this returned when the paper's reward was
        # called that (a name, not a digest: the simulator's code is versioned by the stages'
        # result versions).
        return "seed"
    return reward_key(name)
