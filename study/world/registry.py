"""The one typed registry of what a study can run: methods, and the stages that train them.

A **method** is what the study evaluates: a name (as in results.csv), a kind, and how to get
its policy — built directly (``make_policy``: baselines, solvers), loaded from the outputs of
the stages it ``needs`` (``load_policy``: the learners), or, for a method that is not a policy
(the bound), ``run_episodes``.

A **stage** is a unit of work that produces files a method needs: train the MAISAC expert,
collect its dataset, train MAICQL / BC / IQL / GAIL on it. A stage names the stages it needs (of
the same scenario and seed), validates its settings when a study config is loaded (so a typo
fails before any work starts) and runs in a folder of its own (``study.pipeline`` keys that
folder by a hash of everything that determines the stage's result).

The registry sits in the world so that the contestants can register themselves: each package
that enters the study declares, in its ``pyproject.toml``, a module under the entry-point group
``auv_node_repair.contestants`` that calls ``register_method`` / ``register_stage`` (and
``study.world.allocation.register_allocator``) when imported: ``rl.contest`` and
``solvers.contest`` here, and a user's own package the same way. The registry imports them on
first use, so neither the world nor the experiment names a contestant. Those modules import
torch or OR-Tools only inside the functions they register, so loading a study config stays
cheap.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from study.world.config import ScenarioConfig
from study.world.contestants import load_contestants, lookup
from study.world.core import action_size
from study.world.policies import GreedyController, NearestNodeController, Policy, RandomPolicy

MethodKind = Literal["baseline", "solver", "learner", "bound"]

EpisodeRunner = Callable[[ScenarioConfig, int, Sequence[int]], list[dict[str, float]]]
# (scenario, study seed, {stage name: that stage's folder}) → the trained policy
PolicyLoader = Callable[[ScenarioConfig, int, Mapping[str, Path]], Policy]

# The episode the methods' prior costs were measured on: the quick study's scenarios (calm and
# turbulent: 2 AUVs, 30 nodes, 1000 steps of 1 s), in its committed report.
REFERENCE_EPISODE = ScenarioConfig()
MIN_PRIOR_SCALE = 0.01  # no episode is free: a policy is loaded and stepped whatever its size


def agent_steps_scale(scenario: ScenarioConfig) -> float:
    """An evaluation episode's cost relative to REFERENCE_EPISODE's for a method whose cost is
    its policy's and the simulator's work each step for each AUV: AUVs × steps."""
    return (scenario.n_auvs * scenario.max_steps
            / (REFERENCE_EPISODE.n_auvs * REFERENCE_EPISODE.max_steps))


@dataclass(frozen=True)
class MethodSpec:
    """A method of the study. Exactly one of ``make_policy``, ``load_policy`` (with ``needs``)
    and ``run_episodes`` says how it is evaluated; ``run_episodes`` maps (scenario, seed,
    episode seeds) to one metrics dict per episode, NaN where it has no value."""

    name: str  # as it appears in results.csv and the report
    kind: MethodKind
    make_policy: Callable[[ScenarioConfig, int], Policy] | None
    description: str = ""
    run_episodes: EpisodeRunner | None = None
    needs: tuple[str, ...] = ()  # stages whose outputs load_policy reads
    load_policy: PolicyLoader | None = None
    # Raises ValueError (one line) for a scenario the method cannot run in, e.g. one too large
    # for it; called when a study or a run is checked, before any work starts.
    check_scenario: Callable[[ScenarioConfig], None] | None = None
    # Bumped by a developer when a code change alters the method's results for the same
    # inputs: its evaluation jobs then get new keys and run again (docs/design.md, "Job keys").
    result_version: int = 1
    # The ETA's and the scheduler's guess of one evaluation episode's cost, in seconds, until
    # the study has measured its own (docs/design.md, "The ETA"): on the quick study's
    # scenarios (REFERENCE_EPISODE), times ``prior_scale(scenario)``, an episode's cost there
    # relative to theirs (by default its AUV-steps, ``agent_steps_scale``): use
    # ``prior_seconds_per_episode``.
    prior_s_per_episode: float = 0.1  # the quick study's learners: 0.02-0.15 s an episode
    prior_scale: Callable[[ScenarioConfig], float] | None = None
    # Settings of the scenario that this method's evaluations replace (load_scenario's
    # overrides), e.g. the exact allocator in place of the greedy one; in the job's key.
    scenario_overrides: Mapping[str, Any] = field(default_factory=dict)

    def evaluation_scenario(self, scenario: ScenarioConfig) -> ScenarioConfig:
        """The scenario this method is evaluated in: the study's, with its overrides."""
        if not self.scenario_overrides:
            return scenario
        from study.world.config import load_scenario

        return load_scenario(scenario, **self.scenario_overrides)

    def prior_seconds_per_episode(self, scenario: ScenarioConfig) -> float:
        """The prior cost of one evaluation episode of this method in ``scenario``, seconds."""
        scale = (self.prior_scale or agent_steps_scale)(scenario)
        return self.prior_s_per_episode * max(scale, MIN_PRIOR_SCALE)

    def check(self, config: ScenarioConfig) -> None:
        """``ValueError`` with one line if this method cannot run in ``config``."""
        if self.check_scenario is not None:
            self.check_scenario(config)

    def policy(self, config: ScenarioConfig, seed: int,
               inputs: Mapping[str, Path] | None = None) -> Policy:
        """The policy to evaluate for ``seed`` (trained methods read their stages' folders)."""
        if self.load_policy is not None:
            missing = [name for name in self.needs if not inputs or name not in inputs]
            if missing:
                raise ValueError(f"method '{self.name}' needs the outputs of stage "
                                 f"'{missing[0]}': run it in a study (python -m study study)")
            return self.load_policy(config, seed, inputs or {})
        if self.make_policy is None:
            raise ValueError(f"method '{self.name}' is not a policy")
        return self.make_policy(config, seed)


@dataclass(frozen=True)
class StageContext:
    """Everything a stage run gets; plain data, so it crosses process and Ray boundaries."""

    stage: str
    scenario: ScenarioConfig
    scenario_source: str  # the preset name or TOML path the scenario was loaded from
    overrides: dict[str, Any]
    seed: int
    settings: dict[str, Any]
    inputs: dict[str, Path]  # stage name → folder of a finished upstream stage
    out_dir: Path
    reward: str = "paper"  # the designed reward (study.world.rewards) of a stage that uses one


@dataclass(frozen=True)
class StageSpec:
    name: str
    needs: tuple[str, ...]
    run: Callable[[StageContext], None]
    check_settings: Callable[[dict[str, Any]], None] = field(default=lambda settings: None)
    description: str = ""
    uses_reward: bool = False  # trains or records with the study's designed reward
    # The settings exactly as the run resolves them, defaults included (its config model's
    # validated dump): the study hashes these into the job's key, so that a changed default
    # reruns the job. Called with checked settings.
    resolve_settings: Callable[[dict[str, Any]], dict[str, Any]] = field(
        default=lambda settings: dict(settings))
    # Bumped by a developer when a code change alters what the stage produces for the same
    # settings: its jobs and everything downstream get new keys (docs/design.md, "Job keys").
    result_version: int = 1
    # The cost model of the ETA and the scheduler: a job's work units (steps, episodes) from
    # its resolved settings, and a unit's seconds until the study has measured its own.
    work: Callable[[dict[str, Any]], int] = field(default=lambda settings: 1)
    prior_s_per_unit: float = 1.0
    # A sentence the report's training note adds about this stage's settings as the study
    # gives them ("" for none): the report names no contestant's settings itself.
    report_note: Callable[[dict[str, Any]], str] = field(default=lambda settings: "")


_METHODS: dict[str, MethodSpec] = {}
_STAGES: dict[str, StageSpec] = {}


def register_method(spec: MethodSpec) -> None:
    if spec.name in _METHODS:
        raise ValueError(f"method '{spec.name}' is already registered")
    unknown = [name for name in spec.needs if name not in _STAGES]
    if unknown:
        raise ValueError(f"method '{spec.name}' needs unknown stage '{unknown[0]}'")
    _METHODS[spec.name] = spec


def register_stage(spec: StageSpec) -> None:
    if spec.name in _STAGES:
        raise ValueError(f"stage '{spec.name}' is already registered")
    unknown = [name for name in spec.needs if name not in _STAGES]
    if unknown:  # registering upstream stages first keeps the graph acyclic
        raise ValueError(f"stage '{spec.name}' needs unknown stage '{unknown[0]}'")
    _STAGES[spec.name] = spec


def get_method(name: str) -> MethodSpec:
    return lookup(_METHODS, "method", name, method_names)


def get_stage(name: str) -> StageSpec:
    return lookup(_STAGES, "stage", name, stage_names)


def method_names() -> list[str]:
    load_contestants()
    return list(_METHODS)


def stage_names() -> list[str]:
    load_contestants()
    return list(_STAGES)


def stages_for(methods: Sequence[str]) -> list[str]:
    """Every stage the methods need, upstream stages first."""
    wanted: set[str] = set()

    def visit(name: str) -> None:
        if name not in wanted:
            wanted.add(name)
            for upstream in get_stage(name).needs:
                visit(upstream)

    for method in methods:
        for name in get_method(method).needs:
            visit(name)
    return [name for name in _STAGES if name in wanted]  # registration order is topological



# ------------------------------------------------------------------ the world's own baselines

register_method(
    MethodSpec(
        "random",
        "baseline",
        lambda config, seed: RandomPolicy(seed, action_size(config)),
        "uniform random actions",
    )
)
register_method(
    MethodSpec(
        "greedy controller",
        "baseline",
        lambda config, seed: GreedyController(config),
        "go to the allocated target (Eqs. 12-13), hover, repair",
    )
)


def _check_scores_mode(config: ScenarioConfig) -> None:
    if config.auv.assignment != "scores":
        raise ValueError(f"method 'nearest-node controller': scenario '{config.name}' has "
                         "auv.assignment = 'allocator'; it needs 'scores' (environment v5)")


register_method(
    MethodSpec(
        "nearest-node controller",
        "baseline",
        lambda config, seed: NearestNodeController(config),
        "the greedy controller scoring its candidate nodes by distance alone (v5)",
        check_scenario=_check_scores_mode,
    )
)

# The same rules with the exact assignment of Eqs. 12-13 (scipy's linear_sum_assignment) in
# place of the greedy allocator, so that a report measures the greedy one's shortfall.
EXACT_ALLOCATOR = {"allocator": "exact"}
register_method(
    MethodSpec(
        "greedy controller (exact allocator)",
        "baseline",
        lambda config, seed: GreedyController(config),
        "the greedy controller with the exact assignment each step (Eqs. 12-13)",
        scenario_overrides=EXACT_ALLOCATOR,
    )
)
register_method(
    MethodSpec(
        "nearest-node controller (exact allocator)",
        "baseline",
        lambda config, seed: NearestNodeController(config),
        "the nearest-node controller with the exact assignment of its scores each step (v5)",
        check_scenario=_check_scores_mode,
        scenario_overrides=EXACT_ALLOCATOR,
    )
)


# ------------------------------------------------------------------ the greedy controller, tuned

TUNING_STAGE = "greedy-tuning"


def _tuning_settings(settings: dict[str, Any]):
    from pydantic import ValidationError

    from study.world.config import ConfigError, validation_error_line
    from study.world.tuning import GreedyTuningConfig

    try:
        return GreedyTuningConfig.model_validate(settings)
    except ValidationError as err:
        raise ConfigError(validation_error_line(err, f"stages.{TUNING_STAGE}",
                                                GreedyTuningConfig)) from None


def _run_greedy_tuning(context: StageContext) -> None:
    import json

    from study.world.io import write_text_atomic
    from study.world.tuning import TUNING_FILE, tune_greedy_cruise

    result = tune_greedy_cruise(context.scenario, context.seed,
                                _tuning_settings(context.settings))
    write_text_atomic(context.out_dir / TUNING_FILE, json.dumps(result, indent=2))


def _tuned_greedy(config: ScenarioConfig, seed: int, inputs: Mapping[str, Path]) -> Policy:
    from study.world.tuning import TUNING_FILE, read_chosen_cruise

    text = (inputs[TUNING_STAGE] / TUNING_FILE).read_text(encoding="utf-8")
    return GreedyController(config, cruise_speed=read_chosen_cruise(text))


def _check_tuning_grid(settings: dict[str, Any]) -> None:
    _tuning_settings(settings)


register_stage(StageSpec(
    TUNING_STAGE, (), _run_greedy_tuning, _check_tuning_grid,
    "the greedy controller's cruise speed chosen on validation episodes (study.world.tuning)",
    resolve_settings=lambda settings: _tuning_settings(settings).model_dump(mode="json"),
    work=lambda resolved: int(resolved["episodes"]), prior_s_per_unit=0.5))
register_method(
    MethodSpec(
        "greedy controller (tuned)",
        "baseline",
        None,
        "the greedy controller at the cruise speed of the best mean net profit on validation "
        "episodes (stage greedy-tuning)",
        needs=(TUNING_STAGE,),
        load_policy=_tuned_greedy,
    )
)
