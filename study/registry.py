"""The one typed registry of what a study can run: methods, and the stages that train them.

A **method** is what the study evaluates: a name (as in results.csv), a kind, and how to get
its policy — built directly (``make_policy``: baselines, solvers), loaded from the outputs of
the stages it ``needs`` (``load_policy``: the learners), or, for a method that is not a policy
(the bound), ``run_episodes``.

A **stage** is a unit of work that produces files a method needs: train the MAISAC expert,
collect its dataset, train MAICQL / BC / GAIL on it. A stage names the stages it needs (of the
same scenario and seed), validates its settings when a study config is loaded (so a typo fails
before any work starts) and runs in a folder of its own (``study.pipeline`` keys that folder by
a hash of everything that determines the stage's result).

The contestants (``solvers/``, ``rl/``) never import this module; it reaches them lazily, inside
the functions below, so loading a study config does not import torch or OR-Tools.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from study.config import ScenarioConfig
from study.policies import GreedyController, Policy, RandomPolicy

MethodKind = Literal["baseline", "solver", "learner", "bound"]

EpisodeRunner = Callable[[ScenarioConfig, int, Sequence[int]], list[dict[str, float]]]
# (scenario, study seed, {stage name: that stage's folder}) → the trained policy
PolicyLoader = Callable[[ScenarioConfig, int, Mapping[str, Path]], Policy]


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
    reward: str = "seed"  # the designed reward (study.reward_design) of a stage that uses one


@dataclass(frozen=True)
class StageSpec:
    name: str
    needs: tuple[str, ...]
    run: Callable[[StageContext], None]
    check_settings: Callable[[dict[str, Any]], None] = field(default=lambda settings: None)
    description: str = ""
    uses_reward: bool = False  # trains or records with the study's designed reward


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
    try:
        return _METHODS[name]
    except KeyError:
        raise KeyError(f"unknown method '{name}' (known: {', '.join(method_names())})") from None


def get_stage(name: str) -> StageSpec:
    try:
        return _STAGES[name]
    except KeyError:
        raise KeyError(f"unknown stage '{name}' (known: {', '.join(stage_names())})") from None


def method_names() -> list[str]:
    return list(_METHODS)


def stage_names() -> list[str]:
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


# ------------------------------------------------------------------ baselines and solvers

register_method(
    MethodSpec(
        "random",
        "baseline",
        lambda config, seed: RandomPolicy(seed),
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


def _plan_follower(config: ScenarioConfig, seed: int) -> Policy:
    from solvers.policy import PlanFollower  # the contestants are imported only when used

    return PlanFollower(config, seed)


register_method(
    MethodSpec(
        "OR-Tools plan",
        "solver",
        _plan_follower,
        "clairvoyant full-horizon plan (team orienteering, LNS), executed in the simulator",
    )
)


def _plan_bound_episodes(config: ScenarioConfig, seed: int,
                         episode_seeds: Sequence[int]) -> list[dict[str, float]]:
    from solvers.policy import bound_episodes

    return bound_episodes(config, episode_seeds)


register_method(
    MethodSpec(
        "bound",
        "bound",
        None,
        "LP-relaxation upper bound of the planning model's net profit (docs/model.md)",
        run_episodes=_plan_bound_episodes,
    )
)

# ------------------------------------------------------------------ learners and their stages

from study import stages  # noqa: E402  (the runners; they import rl/ only when they run)

register_stage(StageSpec("expert", (), stages.train_expert, stages.check_expert_settings,
                         "MAISAC: independent SAC per AUV in the simulator (the expert)",
                         uses_reward=True))
register_stage(StageSpec("dataset", ("expert",), stages.collect_dataset,
                         stages.check_dataset_settings, "roll the expert out into a dataset",
                         uses_reward=True))
register_stage(StageSpec("maicql", ("dataset",), stages.train_offline("maicql"),
                         stages.check_offline_settings, "MAICQL (Eqs. 20-24) on the dataset"))
register_stage(StageSpec("bc", ("dataset",), stages.train_offline("bc"),
                         stages.check_offline_settings, "behaviour cloning on the dataset"))
register_stage(StageSpec("iql", ("dataset",), stages.train_offline("iql"),
                         stages.check_offline_settings,
                         "IQL: implicit Q-learning per AUV on the dataset"))
register_stage(StageSpec("gail", ("dataset",), stages.train_gail, stages.check_gail_settings,
                         "GAIL: discriminators + SAC generators in the simulator"))

register_method(MethodSpec("MAICQL", "learner", None, "offline conservative Q-learning per AUV",
                           needs=("maicql",), load_policy=stages.offline_policy("maicql")))
register_method(MethodSpec("MAISAC", "learner", None, "the online expert (SAC per AUV)",
                           needs=("expert",), load_policy=stages.sac_policy("expert")))
register_method(MethodSpec("BC", "learner", None, "behaviour cloning of the expert dataset",
                           needs=("bc",), load_policy=stages.offline_policy("bc")))
register_method(MethodSpec("IQL", "learner", None,
                           "offline implicit Q-learning per AUV (in-sample, advantage-weighted)",
                           needs=("iql",), load_policy=stages.offline_policy("iql")))
register_method(MethodSpec("GAIL", "learner", None, "adversarial imitation of the dataset",
                           needs=("gail",), load_policy=stages.sac_policy("gail")))
