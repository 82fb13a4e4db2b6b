"""The one typed registry of methods a study can evaluate.

Each method is a name, a kind and a factory that builds a policy for a scenario and a seed.
The baselines register here; the solvers and learners add theirs with ``register_method``.
A study config naming an unknown method fails at load, before any work starts.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

from study.config import ScenarioConfig
from study.policies import GreedyController, Policy, RandomPolicy

MethodKind = Literal["baseline", "solver", "learner", "bound"]


EpisodeRunner = Callable[[ScenarioConfig, int, Sequence[int]], list[dict[str, float]]]


@dataclass(frozen=True)
class MethodSpec:
    """A method of the study. Policies are evaluated in the simulator; a method that is not a
    policy (the bound) gives ``run_episodes`` instead: (scenario, seed, episode seeds) → one
    metrics dict per episode, NaN where it has no value."""

    name: str  # as it appears in results.csv and the report
    kind: MethodKind
    make_policy: Callable[[ScenarioConfig, int], Policy] | None
    description: str = ""
    run_episodes: EpisodeRunner | None = None


_METHODS: dict[str, MethodSpec] = {}


def register_method(spec: MethodSpec) -> None:
    if spec.name in _METHODS:
        raise ValueError(f"method '{spec.name}' is already registered")
    _METHODS[spec.name] = spec


def get_method(name: str) -> MethodSpec:
    try:
        return _METHODS[name]
    except KeyError:
        raise KeyError(f"unknown method '{name}' (known: {', '.join(method_names())})") from None


def method_names() -> list[str]:
    return list(_METHODS)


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
