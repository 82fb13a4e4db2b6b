"""What the optimisation package enters into the study (``study.world.registry``).

Imported through the ``auv_node_repair.contestants`` entry point (pyproject.toml). It registers

- the method ``LNS plan``: the clairvoyant full-horizon repair plan (team orienteering,
  LNS; ``solvers.planner``), executed in the simulator by ``solvers.policy.PlanFollower``;
- the method ``bound``: the LP relaxation's upper bound on the plan's net profit;
- the allocators ``ortools``, ``cpsat``, ``cvxpy-lp`` and ``cvxpy-milp``: Eqs. 12-13 solved
  exactly each step (``allocator = "ortools"`` in a scenario).

OR-Tools and cvxpy are imported only when one of these runs.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from study.world.allocation import Allocator, register_allocator
from study.world.config import ScenarioConfig
from study.world.policies import Policy
from study.world.registry import REFERENCE_EPISODE, MethodSpec, register_method

ALLOCATOR_METHODS = ("ortools", "cpsat", "cvxpy-lp", "cvxpy-milp")


def _plan_follower(config: ScenarioConfig, seed: int) -> Policy:
    from solvers.policy import PlanFollower

    return PlanFollower(config, seed)


def _plan_bound_episodes(config: ScenarioConfig, seed: int,
                         episode_seeds: Sequence[int]) -> list[dict[str, float]]:
    from solvers.policy import bound_episodes

    return bound_episodes(config, episode_seeds)


# The bound's LP has one variable per AUV and arc between damaged nodes: HiGHS took ~30 s for
# 40,000 of them (4 AUVs, 100 damaged nodes) and minutes and gigabytes for 400,000 (10 AUVs,
# 200 damaged nodes); the largest world a scenario allows (study.world.config.MAX_AUVS AUVs,
# all of the at most 500 nodes damaged) would need millions. The presets need ~500.
MAX_BOUND_ARCS = 20_000


def _bound_arcs(config: ScenarioConfig) -> int:
    """The bound's LP variables: one per AUV and arc between damaged nodes (and the depot)."""
    damaged = config.n_damaged_at_reset
    return config.n_auvs * (damaged * damaged + damaged + 1)


def _check_bound_size(config: ScenarioConfig) -> None:
    damaged, arcs = config.n_damaged_at_reset, _bound_arcs(config)
    if arcs > MAX_BOUND_ARCS:
        raise ValueError(f"method 'bound': scenario '{config.name}' gives an LP of {arcs} arcs "
                         f"({config.n_auvs} AUVs x {damaged} damaged nodes), more than the "
                         f"{MAX_BOUND_ARCS} it solves in reasonable time; leave 'bound' out or "
                         "use fewer AUVs or damaged nodes")


# The prior cost of an evaluation episode relative to the quick study's (REFERENCE_EPISODE;
# MethodSpec.prior_seconds_per_episode), fitted to one core's CPU seconds an episode on the
# presets (an AMD EPYC): the plan calm 2.9, turbulent 3.4, rush 2.4, fleet 34, almost all of it
# the first plan's search (the hard study's run: 24 s on fleet against the quick study's 2.7);
# the bound calm 0.20, rush 0.21, fleet 1.1. So the plan's prior on rush is 2.0 s, on fleet 27.
PLAN_SIZE_EXPONENT = 1.8  # the first plan's search over damaged nodes × AUVs
REPLAN_SHARE = 0.1  # a re-plan after a failure, over the first plan's cost
BOUND_SIZE_EXPONENT = 0.8  # HiGHS on the LP's arcs


def _plan_work(config: ScenarioConfig) -> float:
    damaged = max(config.n_damaged_at_reset, 1)
    failures = ((config.n_nodes - damaged) * config.nodes.failure_rate_per_s
                * config.max_steps * config.dt_s)  # expected failures: one re-plan each
    return (damaged * config.n_auvs) ** PLAN_SIZE_EXPONENT * (1.0 + REPLAN_SHARE * failures)


def _plan_cost_scale(config: ScenarioConfig) -> float:
    return _plan_work(config) / _plan_work(REFERENCE_EPISODE)


def _bound_cost_scale(config: ScenarioConfig) -> float:
    return (_bound_arcs(config) / _bound_arcs(REFERENCE_EPISODE)) ** BOUND_SIZE_EXPONENT


def _allocator(method: str) -> Allocator:
    def allocate(priority: np.ndarray, feasible: np.ndarray) -> np.ndarray:
        from solvers.assignment import allocate_with

        return allocate_with(method, priority, feasible)

    allocate.__name__ = allocate.__qualname__ = f"{method.replace('-', '_')}_allocation"
    return allocate


register_method(MethodSpec(
    "LNS plan", "solver", _plan_follower,
    "clairvoyant full-horizon plan (team orienteering, LNS), executed in the simulator",
    prior_s_per_episode=2.7,  # the quick study's 27-33 s for 11 episodes (2-core AMD EPYC)
    prior_scale=_plan_cost_scale,
    result_version=2))  # 2: the search starts from its own construction, not OR-Tools
register_method(MethodSpec(
    "bound", "bound", None,
    "LP-relaxation upper bound of the planning model's net profit over the cruise speeds of "
    "the scenario's speed range (docs/model.md)",
    run_episodes=_plan_bound_episodes, check_scenario=_check_bound_size,
    prior_scale=_bound_cost_scale))
for _method in ALLOCATOR_METHODS:
    register_allocator(_method, _allocator(_method))
