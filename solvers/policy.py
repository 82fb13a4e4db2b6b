"""The planner as a policy: execute the full-horizon plan in the simulator.

At reset it plans every world (``solvers.planner``) and installs a target allocator that gives
each AUV the first node of its route that is still damaged and free; the AUV flies there at the
plan's cruise speed (the commanded ground velocity compensates the current within the thrust
limit), hovers and repairs, exactly like every other method. When a node fails during the
episode, that world is re-planned from where its AUVs are, for the time left. So the plan's
repair rate, energy and collisions are measured by the same simulator as every learner.

Under ``auv.assignment = "scores"`` (environment v5) the follower installs nothing: it acts
through the same action space as the learners, scoring each AUV's candidate rows by their
place in its route (earlier: higher) and the rows off its route below every route node, so
the allocator gives each AUV the first node of its route that it observes. An AUV with no
route node among its candidates holds station on its best-scored one, as the allocator mode's
follower leaves it without a target. Its actions are the decisions of the plan in the
learners' own action space: a dataset of them is a teacher's (``rl.dataset``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from solvers.planner import PlanSettings, RepairPlan, cruise_speeds, plan_bound, plan_world
from study.world.allocation import NO_TARGET
from study.world.config import ScenarioConfig
from study.world.core import MOTION_SIZE, NodeRepairCore, action_for
from study.world.exposure import EXPOSURE_NAMES
from study.world.metrics import METRIC_NAMES
from study.world.policies import GreedyController


class PlanFollower:
    def __init__(self, config: ScenarioConfig, seed: int = 0,
                 settings: PlanSettings | None = None,
                 replan_settings: PlanSettings | None = None) -> None:
        self.config = config
        self.settings = settings or PlanSettings(seed=seed)
        self.replan_settings = replan_settings or PlanSettings(
            iterations=2000, seed=seed)
        self.core: NodeRepairCore | None = None
        self.plans: list[RepairPlan] = []
        self._known_damage: np.ndarray | None = None
        self._controller = GreedyController(config)  # flies each world at its plan's speed
        self._scores = config.auv.assignment == "scores"

    def on_reset(self, core: NodeRepairCore) -> np.ndarray:
        self.core = core
        self.plans = [plan_world(core, w, self.settings) for w in range(core.batch_size)]
        self._known_damage = core.damaged.copy()
        if self._scores:
            return None  # the plan acts through its scores
        core.allocate = self.allocate  # this core's targets now follow the plans
        return core.refresh()

    def allocate(self, priority: np.ndarray, feasible: np.ndarray) -> np.ndarray:
        """Each AUV: the first node of its route that it may take now (Eqs. 12-13 hold)."""
        targets = np.full(priority.shape[:2], NO_TARGET, dtype=np.int64)
        for w, plan in enumerate(self.plans):
            taken: set[int] = set()
            for j, route in enumerate(plan.routes):
                for node in route:
                    if feasible[w, j, node] and node not in taken:
                        targets[w, j] = node
                        taken.add(node)
                        break
        return targets

    def act(self, observations: np.ndarray) -> np.ndarray:
        core = self.core
        if core is None:
            raise RuntimeError("PlanFollower.act before on_reset: the planner needs the worlds")
        failed = core.damaged & ~self._known_damage
        for w in np.flatnonzero(failed.any(axis=1)):
            # Re-plan at the speed already chosen or faster: a late failure may need haste.
            speed = self.plans[w].cruise_speed
            faster = tuple(v for v in cruise_speeds(core.config, self.replan_settings)
                           if v >= speed)
            settings = replace(self.replan_settings, cruise_speeds=faster or (speed,))
            self.plans[w] = plan_world(core, int(w), settings)
        self._known_damage = core.damaged.copy()
        self._controller.cruise_speed = np.array([[plan.cruise_speed] for plan in self.plans])
        if not self._scores:
            return self._controller.act(observations)
        scores, on_route = self.route_scores(core.candidates)
        actions = self._controller.act_towards(observations, scores.argmax(axis=-1), scores)
        actions[~on_route, :MOTION_SIZE] = action_for(core.config, 0.0, np.array([1.0, 0.0]),
                                                       frame=np.array([1.0, 0.0]))
        return actions

    def route_scores(self, candidates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Scores [B, N, K] for candidate nodes [B, N, K]: a node at place r of its AUV's
        route of length L scores 1 − r/L (in (0, 1]); off the route, by its candidate row
        (−0.5 down to −1: earlier rows rank higher in Eq. 2). Also whether each AUV has a
        route node among its candidates [B, N]."""
        batch, n_auvs, n_rows = candidates.shape
        scores = np.tile(-0.5 - 0.5 * np.arange(n_rows) / n_rows, (batch, n_auvs, 1))
        for w, plan in enumerate(self.plans):
            for j, route in enumerate(plan.routes):
                place = {node: r for r, node in enumerate(route)}
                for k, node in enumerate(candidates[w, j]):
                    if node in place:
                        scores[w, j, k] = 1.0 - place[node] / len(route)
        return scores, (scores > 0.0).any(axis=-1)


def bound_episodes(config: ScenarioConfig, episode_seeds: Sequence[int],
                   settings: PlanSettings | None = None) -> list[dict[str, float]]:
    """The planning model's upper bound on net profit for each episode (reset state), as the
    study's "bound" row: only ``net_profit`` has a value, the other metrics are NaN."""
    settings = settings or PlanSettings()
    core = NodeRepairCore(config, batch_size=len(episode_seeds))
    core.reset(list(episode_seeds))
    rows = []
    for world in range(core.batch_size):
        row = dict.fromkeys((*METRIC_NAMES, *EXPOSURE_NAMES), math.nan)
        row["net_profit"] = plan_bound(core, world, settings)
        row["steps"] = math.nan
        rows.append(row)
    return rows
