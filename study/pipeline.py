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
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import re
import shutil
import sys
import time
import tomllib
import traceback
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, ValidationError, field_validator, model_validator

from study.machine import describe_machine, git_commit, same_kernels
from study.results import slug
from study.world.config import (
    ConfigError,
    ScenarioConfig,
    StrictModel,
    deep_merge,
    load_scenario,
    read_toml,
    scenario_key_dict,
    scenario_to_toml,
    to_toml,
    validation_error_line,
)
from study.world.io import (
    csv_text,
    file_sha256,
    folder_checksums,
    hold_folder,
    write_text_atomic,
)
from study.world.metrics import METRIC_NAMES
from study.world.progress import read_progress, reporting_to
from study.world.registry import StageContext, get_method, get_stage, method_names, stages_for

STUDY_PRESETS = ("smoke", "quick", "paper", "ladder", "hard")
DATASET_STAGE = "dataset"  # the stage whose data the offline learners read (one per mixture)
EPISODE_COLUMNS = ("episode", "episode_seed", *METRIC_NAMES, "steps")
# Bump when a code change alters what an evaluation job writes for the same inputs (the
# protocol in evaluate_method and study.world.evaluate); a method's own code has its
# MethodSpec.result_version, a stage's its StageSpec.result_version (docs/design.md, "Job keys").
# 2: the evaluation protocol (train / validation / test episodes, study.world.seeding).
# 3: every evaluation also times its policy's decisions (timing.json; the metrics are v2's).
EVALUATION_RESULT_VERSION = 3


MAX_NAME_LENGTH = 100  # a study's name names folders; file systems allow 255 bytes a name
MAX_EPISODES = 100_000  # evaluation episodes per seed: every episode's row is held in memory


def check_study_name(value: str) -> str:
    """A study name that is safe as one folder name (no path separators, no '..')."""
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", value):
        raise ValueError("must be letters, digits, '_', '-' or '.' (it names a folder)")
    if len(value) > MAX_NAME_LENGTH:
        raise ValueError(f"is {len(value)} characters long, more than {MAX_NAME_LENGTH}")
    return value


class StudyConfig(StrictModel):
    """What a study runs: methods × scenarios × seeds, and the settings of every stage."""

    name: str = Field("quick", description="runs go to runs/<name>/, reports to reports/<name>/")
    scenarios: tuple[str, ...] = Field(("calm", "turbulent"), min_length=1)
    methods: tuple[str, ...] = Field(
        ("MAICQL", "MAISAC", "BC", "IQL", "GAIL", "LNS plan", "greedy controller",
         "random", "bound"), min_length=1)
    seeds: tuple[Annotated[int, Field(ge=0, le=2**31 - 1)], ...] = Field((0, 1, 2),
                                                                          min_length=1)
    episodes: int = Field(10, ge=1, le=MAX_EPISODES, description="evaluation episodes per seed")
    episode_set: Literal["test", "validation"] = Field(
        "test", description="the episodes every method is evaluated on: 'test' (a report's "
        "numbers) or 'validation' (a study that compares settings, for the experiment log)")
    recorded_episodes: int = Field(
        1, ge=0, le=100, description="episodes of the first seed traced and recorded to Rerun "
        "per method × scenario")
    overrides: dict[str, Any] = Field(
        default_factory=dict, description="scenario overrides applied to every scenario")
    stages: dict[str, dict[str, Any]] = Field(
        default_factory=dict,
        description="settings per stage: expert, dataset, maicql, bc, iql, gail")
    mixtures: tuple[str, ...] = Field(
        (), description="the data ladder: the dataset stage and every stage that learns from "
        "its data run once per mixture (rl.dataset.MIXTURES); empty: one dataset, of "
        "stages.dataset.mixture")
    reward: str = Field(
        "paper", description="the designed reward the expert trains with and the dataset "
        "records: 'paper' (Eqs. 15-19), another registered one, or a "
        "`python -m study design-reward` output folder")

    @field_validator("name")
    @classmethod
    def _safe_name(cls, value: str) -> str:
        return check_study_name(value)

    @field_validator("reward")
    @classmethod
    def _current_reward_name(cls, value: str) -> str:
        from study.world.rewards.designed import current_reward_name

        return current_reward_name(value)  # an old spelling: its new one, with a warning

    @field_validator("methods")
    @classmethod
    def _known_methods(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        unknown = [m for m in value if m not in method_names()]
        if unknown:
            raise ValueError(f"unknown method {unknown[0]!r} (known: {', '.join(method_names())})")
        if len(set(value)) != len(value):
            raise ValueError("a method is named twice")
        return value

    @field_validator("seeds")
    @classmethod
    def _distinct_seeds(cls, value: tuple[int, ...]) -> tuple[int, ...]:
        if len(set(value)) != len(value):
            raise ValueError("a seed is named twice")
        return value

    @field_validator("mixtures")
    @classmethod
    def _known_mixtures(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        from rl.dataset import MIXTURES

        unknown = [m for m in value if m not in MIXTURES]
        if unknown:
            raise ValueError(f"unknown mixture {unknown[0]!r} (known: {', '.join(MIXTURES)})")
        if len(set(value)) != len(value):
            raise ValueError("a mixture is named twice")
        return value

    @model_validator(mode="after")
    def _one_mixture_setting(self) -> StudyConfig:
        if self.mixtures and "mixture" in self.stages.get(DATASET_STAGE, {}):
            raise ValueError("stages.dataset.mixture and mixtures both set: the ladder's "
                             "mixtures replace the dataset stage's one mixture")
        return self

    @model_validator(mode="after")
    def _recorded_within_episodes(self) -> StudyConfig:
        if self.recorded_episodes > self.episodes:
            raise ValueError(f"recorded_episodes ({self.recorded_episodes}) exceeds episodes "
                             f"({self.episodes})")
        return self

    def resolved_scenarios(self) -> dict[str, ScenarioConfig]:
        """Load every scenario now, so that a bad one fails before any work starts."""
        return {name: load_scenario(name, **self.overrides) for name in self.scenarios}

    def check(self) -> dict[str, ScenarioConfig]:
        """Everything that can fail before work starts: scenarios and stage settings."""
        scenarios = self.resolved_scenarios()
        for method in self.methods:
            for scenario in scenarios.values():
                try:
                    get_method(method).check(scenario)
                except ValueError as err:
                    raise ConfigError(str(err)) from None
        from study.world.rewards import get_designed_reward

        try:
            reward = get_designed_reward(self.reward)
            if not reward.trusted:  # generated code: the checks its job would run, now
                from study.world.rewards.checks import check_source

                check_source(reward.source)
        except (KeyError, ValueError) as err:
            raise ConfigError(f"reward = {self.reward!r}: {err.args[0]}") from None
        for stage, settings in self.stages.items():
            try:
                spec = get_stage(stage)
            except KeyError as err:
                raise ConfigError(f"stages.{stage}: {err.args[0]}") from None
            spec.check_settings(settings)
        return scenarios


def _preset_text(name: str) -> str:
    return resources.files("study").joinpath("studies", f"{name}.toml").read_text("utf-8")


def _study_data(source: str | Path, seen: tuple[str, ...] = ()) -> tuple[dict[str, Any], bool]:
    """A study file's table with its ``base`` preset's laid under it, and whether it had one:
    a study that differs from a preset in its scenarios alone says only that, and keeps the
    preset's learner settings when they change. Tables merge key by key; the base's ``name``
    is not inherited (two studies must not share a runs folder), nor its dataset stage's
    ``mixture`` by a file that names ``mixtures`` (a ladder replaces it)."""
    label = str(source)
    if label in STUDY_PRESETS:
        data = tomllib.loads(_preset_text(label))
    else:
        data = read_toml(Path(source), "study", f" (presets: {', '.join(STUDY_PRESETS)})")
    if "base" not in data:
        return data, False
    base = data.pop("base")
    if not isinstance(base, str) or base not in STUDY_PRESETS:
        raise ConfigError(f"{label}: base = {base!r}: must name a study preset "
                          f"({', '.join(STUDY_PRESETS)})")
    if base in (*seen, label):
        raise ConfigError(f"{label}: base = {base!r} leads back to itself")
    inherited, _ = _study_data(base, (*seen, label))
    inherited.pop("name", None)
    if data.get("mixtures"):  # a ladder's mixtures replace the base's one dataset mixture
        inherited.get("stages", {}).get(DATASET_STAGE, {}).pop("mixture", None)
    return deep_merge(inherited, data), True


def load_study(source: str | Path | None = None, **fields: Any) -> StudyConfig:
    """A study from a preset name (``smoke``, ``quick``, ``paper``, ``ladder``, ``hard``) or a
    TOML file, with ``fields`` on top; one-line ``ConfigError`` naming the field when anything
    is invalid. A file's ``base = "<preset>"`` lays that preset's settings under its own."""
    data: dict[str, Any] = {}
    label = "study"
    if source is not None:
        label = str(source)
        data, based = _study_data(source)
    data.update({k: v for k, v in fields.items() if v is not None})
    if source is not None and based and "name" not in data:
        raise ConfigError(f"{label}: a study with a base must set its own name (in the file "
                          "or with --name: the base's would share its runs folder)")
    try:
        config = StudyConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(validation_error_line(err, label, StudyConfig)) from None
    config.check()
    return config


# ------------------------------------------------------------------ the job graph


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


def build_jobs(config: StudyConfig, runs_root: Path) -> list[Job]:
    """Every job of the study, upstream jobs first.

    With ``mixtures`` (the data ladder) the data stages — the dataset and every learner that
    reads it — and the evaluations of the methods they train run once per mixture; their keys
    and labels name it. Without, no key or label names a mixture (the keys of studies from
    before the ladder stay the same)."""
    scenarios = config.check()
    study_dir = Path(runs_root) / config.name
    jobs: list[Job] = []
    stage_names = stages_for(config.methods)
    data_stages = _data_stages(stage_names)
    mixtures: tuple[str | None, ...] = config.mixtures or (None,)
    single_mixture = config.stages.get(DATASET_STAGE, {}).get("mixture", "expert")
    reward_digest = _designed_reward_digest(config.reward)
    for scenario_name, scenario in scenarios.items():
        scenario_json = scenario_key_dict(scenario)
        for seed in config.seeds:
            made: dict[tuple[str, str | None], Job] = {}  # (stage, mixture) → its job
            for stage in stage_names:
                spec_ = get_stage(stage)
                for mixture in mixtures if stage in data_stages else (None,):
                    upstream = {name: made[(name, mixture if name in data_stages else None)]
                                for name in spec_.needs}
                    settings = dict(config.stages.get(stage, {}))
                    if mixture is not None and stage == DATASET_STAGE:
                        settings["mixture"] = mixture
                    # Resolved: the defaults the run fills in are in the key, so a changed
                    # default reruns the job; the version, so a changed computation does.
                    resolved = spec_.resolve_settings(settings)
                    spec = {"stage": stage, "settings": resolved,
                            "version": spec_.result_version,
                            "scenario": scenario_json, "scenario_source": scenario_name,
                            "seed": seed, "inputs": {n: j.key for n, j in upstream.items()}}
                    if spec_.uses_reward:  # the reward's source, not its name, decides
                        spec["reward"] = reward_digest
                    if mixture is not None:
                        spec["mixture"] = mixture
                    where = _where(scenario_name, mixture)
                    key = f"{slug(where)}-seed{seed}-{_digest(spec)}"
                    context = StageContext(
                        stage=stage, scenario=scenario, scenario_source=scenario_name,
                        overrides=dict(config.overrides), seed=seed, settings=settings,
                        inputs={n: j.out_dir for n, j in upstream.items()},
                        out_dir=study_dir / stage / key, reward=config.reward)
                    made[(stage, mixture)] = Job(
                        key, stage, f"{stage} / {where.replace('|', ' / ')} / seed {seed}",
                        tuple(j.key for j in upstream.values()), context, spec,
                        (mixture or single_mixture) if stage in data_stages else "",
                        spec_.work(resolved), spec_.prior_s_per_unit)
                    jobs.append(made[(stage, mixture)])
            for method in config.methods:
                method_spec = get_method(method)
                needs_names = method_spec.needs
                reads_data = any(n in data_stages for n in needs_names)
                for mixture in mixtures if reads_data else (None,):
                    needs = {name: made[(name, mixture if name in data_stages else None)]
                             for name in needs_names}
                    recorded = config.recorded_episodes if seed == config.seeds[0] else 0
                    spec = {"stage": "evaluate", "method": method, "scenario": scenario_json,
                            "version": [EVALUATION_RESULT_VERSION, method_spec.result_version],
                            "scenario_source": scenario_name, "seed": seed,
                            "episodes": config.episodes, "recorded": recorded,
                            "episode_set": config.episode_set,
                            "inputs": {n: j.key for n, j in needs.items()}}
                    if mixture is not None:
                        spec["mixture"] = mixture
                    where = _where(scenario_name, mixture)
                    key = f"{slug(method)}-{slug(where)}-seed{seed}-{_digest(spec)}"
                    context = EvaluationContext(method, scenario, seed, config.episodes,
                                                recorded, config.episode_set,
                                                {n: j.out_dir for n, j in needs.items()},
                                                study_dir / "evaluate" / key)
                    jobs.append(Job(key, "evaluate",
                                    f"evaluate {method} / {where.replace('|', ' / ')} / seed "
                                    f"{seed}", tuple(j.key for j in needs.values()), context,
                                    spec, (mixture or single_mixture) if reads_data else "",
                                    config.episodes + recorded,
                                    method_spec.prior_seconds_per_episode(scenario)))
    return jobs


def _where(scenario: str, mixture: str | None) -> str:
    return scenario if mixture is None else f"{scenario}|{mixture}"


def _designed_reward_digest(name: str) -> str:
    from study.world.rewards import get_designed_reward
    from study.world.rewards.designed import DEFAULT_DESIGNED_REWARD

    if name == DEFAULT_DESIGNED_REWARD:
        # The simulator's own reward. "seed" is what this returned when the paper's reward was
        # called that (a name, not a digest: the simulator's code is versioned by the stages'
        # result versions).
        return "seed"
    return get_designed_reward(name).sha256


# ------------------------------------------------------------------ running one job


def evaluate_method(context: EvaluationContext) -> None:
    """Evaluate one method on one scenario and seed; trace and record the first episodes."""
    from study.world.evaluate import TIMING_FILE, TimedPolicy, evaluate
    from study.world.seeding import episode_seeds

    spec = get_method(context.method)
    seeds = episode_seeds(context.seed, context.episodes, context.episode_set)
    if spec.run_episodes is not None:
        episodes = spec.run_episodes(context.scenario, context.seed, seeds)
    else:
        timed = TimedPolicy(spec.policy(context.scenario, context.seed, context.inputs))
        episodes = evaluate(context.scenario, timed, seeds)
        # Machine-dependent, so apart from the episodes: the report's costs file reads it.
        write_text_atomic(context.out_dir / TIMING_FILE, json.dumps(
            {"decision_s": timed.seconds, "world_steps": timed.world_steps}))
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

    policy = spec.policy(context.scenario, context.seed, context.inputs)
    trace = trace_episode(context.scenario, policy, episode_seed)
    save_trace(trace, context.out_dir / f"trace{index}.npz")
    write_recording(trace, context.scenario, context.out_dir / f"episode{index}.rrd",
                    method=context.method, scenario=context.scenario.name)


def run_job(job: Job) -> float:
    """Run one job in its folder (unless finished) and mark it done; returns its wall time.

    torch runs single-threaded in every job, whatever the executor, so that results do not
    depend on how jobs are spread over cores (float reductions differ between thread counts).
    """
    if job.done:
        return 0.0
    import torch

    torch.set_num_threads(1)
    job.out_dir.mkdir(parents=True, exist_ok=True)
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
        OUTPUTS_KEY: folder_checksums(job.out_dir, exclude=(DONE_FILE, PROGRESS_FILE))},
        indent=1))
    return wall


def job_progress(job: Job) -> tuple[int, int] | None:
    """(steps done, steps) the running ``job`` last reported, or None."""
    return read_progress(job.out_dir / PROGRESS_FILE)


PROGRESS_FILE = "progress.json"  # a running job's steps (study.world.progress.reporting_to)
DONE_FILE = "done.json"
OUTPUTS_KEY = "outputs"  # done.json: {relative path: SHA-256} of every file the job wrote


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
        done[OUTPUTS_KEY] = folder_checksums(folder, exclude=(DONE_FILE,))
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


def _verified(jobs: Sequence[Job]) -> list[str]:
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
        for note in _verified(jobs):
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
