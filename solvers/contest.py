"""What the optimisation package enters into the study (``study.world.registry``).

Imported through the ``auv_node_repair.contestants`` entry point (pyproject.toml). It registers

- the method ``OR-Tools plan``: the clairvoyant full-horizon repair plan (team orienteering,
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
from study.world.registry import MethodSpec, register_method

ALLOCATOR_METHODS = ("ortools", "cpsat", "cvxpy-lp", "cvxpy-milp")


def _plan_follower(config: ScenarioConfig, seed: int) -> Policy:
    from solvers.policy import PlanFollower

    return PlanFollower(config, seed)


def _plan_bound_episodes(config: ScenarioConfig, seed: int,
                         episode_seeds: Sequence[int]) -> list[dict[str, float]]:
    from solvers.policy import bound_episodes

    return bound_episodes(config, episode_seeds)


# The bound's LP has one variable per AUV and arc between damaged nodes: HiGHS took ~30 s for
# 40,000 of them (4 AUVs, 100 damaged nodes) and minutes and gigabytes for the largest world
# the scenario allows (10 AUVs, 200 damaged nodes). The presets need ~500.
MAX_BOUND_ARCS = 20_000


def _check_bound_size(config: ScenarioConfig) -> None:
    damaged = config.n_damaged_at_reset
    arcs = config.n_auvs * (damaged * damaged + damaged + 1)
    if arcs > MAX_BOUND_ARCS:
        raise ValueError(f"method 'bound': scenario '{config.name}' gives an LP of {arcs} arcs "
                         f"({config.n_auvs} AUVs x {damaged} damaged nodes), more than the "
                         f"{MAX_BOUND_ARCS} it solves in reasonable time; leave 'bound' out or "
                         "use fewer AUVs or damaged nodes")


def _allocator(method: str) -> Allocator:
    def allocate(priority: np.ndarray, feasible: np.ndarray) -> np.ndarray:
        from solvers.assignment import allocate_with

        return allocate_with(method, priority, feasible)

    allocate.__name__ = allocate.__qualname__ = f"{method.replace('-', '_')}_allocation"
    return allocate


register_method(MethodSpec(
    "OR-Tools plan", "solver", _plan_follower,
    "clairvoyant full-horizon plan (team orienteering, LNS), executed in the simulator",
    prior_s_per_episode=2.7))  # the quick study's 27-33 s for 11 episodes (2-core AMD EPYC)
register_method(MethodSpec(
    "bound", "bound", None,
    "LP-relaxation upper bound of the planning model's net profit over the cruise speeds of "
    "the scenario's speed range (docs/model.md)",
    run_episodes=_plan_bound_episodes, check_scenario=_check_bound_size))
for _method in ALLOCATOR_METHODS:
    register_allocator(_method, _allocator(_method))
