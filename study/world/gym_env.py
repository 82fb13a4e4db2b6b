"""A single-agent Gymnasium view of the node-repair world.

The learner controls AUV ``agent``; the other AUVs (if any) follow the scripted greedy controller,
so the learner sees the same observations, actions and rewards as in the multi-agent
environment. It serves plain single-agent tools: Stable-Baselines3's ``SAC.learn`` (the speed
reference of the MAISAC loop), the GAIL generator, and Minari's ``eval_env``.

Observation ``Box(-1, 1, (19 + 2(N−1),), float32)`` and action ``Box(-1, 1, (2,), float32)`` as
in ``study.world.env``; the reward is that AUV's reward; ``terminated`` when every damaged node is
repaired, ``truncated`` at the step limit; ``info["episode_metrics"]`` at the end of an episode.
Randomness comes from ``reset(seed=...)`` through ``self.np_random``, so the environment passes
``gymnasium.utils.env_checker.check_env``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from study.world.config import ScenarioConfig, load_scenario
from study.world.core import SPACE_BOUNDS, NodeRepairCore
from study.world.metrics import METRIC_NAMES, episode_metrics
from study.world.policies import GreedyController


class NodeRepairSingleAgentEnv(gym.Env):
    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, scenario: str | ScenarioConfig = "calm", agent: int = 0,
                 **overrides: Any) -> None:
        config = scenario if isinstance(scenario, ScenarioConfig) else load_scenario(
            scenario, **overrides)
        if not 0 <= agent < config.n_auvs:
            raise ValueError(f"agent must be in 0..{config.n_auvs - 1}, got {agent}")
        self.config = config
        self.agent = agent
        self.core = NodeRepairCore(config, batch_size=1)
        self.others = GreedyController(config)
        dim = self.core.layout.size
        self.observation_space = spaces.Box(*SPACE_BOUNDS, (dim,), np.float32)
        self.action_space = spaces.Box(*SPACE_BOUNDS, (self.core.action_size,), np.float32)
        self._observations: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._observations = self.core.reset([self.np_random])
        return self._observations[0, self.agent].copy(), {}

    def step(self, action: np.ndarray):
        if self._observations is None:
            raise RuntimeError("call reset() before step()")
        actions = self.others.act(self._observations)
        actions[0, self.agent] = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        out = self.core.step(actions)
        self._observations = out.observations
        terminated, truncated = bool(out.terminated[0]), bool(out.truncated[0])
        info: dict[str, Any] = {"reward_terms": {k: float(v[0, self.agent])
                                                 for k, v in out.reward_terms.items()}}
        if terminated or truncated:
            metrics = episode_metrics(self.core)
            info["episode_metrics"] = {name: float(metrics[name][0]) for name in METRIC_NAMES}
        return (out.observations[0, self.agent].copy(), float(out.rewards[0, self.agent]),
                terminated, truncated, info)


gym.register(id="NodeRepair-v1", entry_point="study.world.gym_env:NodeRepairSingleAgentEnv")
