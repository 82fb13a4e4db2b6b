"""Recording episodes of the batched core into the dataset layout (one rollout loop:
``study.world.evaluate.run_episodes``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from rl.dataset.schema import TERM_KEYS, empty_episodes
from study.world.config import ScenarioConfig
from study.world.core import REWARD_TERMS, NodeRepairCore
from study.world.evaluate import Step, run_episodes
from study.world.policies import Policy


def rollout(config: ScenarioConfig, policy: Policy, seeds: Sequence[int],
            max_worlds: int = 256, reward_relabel=None) -> dict[str, np.ndarray]:
    """Run one episode per seed on the batched core (``max_worlds`` at a time) and record it.

    ``reward_relabel`` (MAISAC's hook: ``before_step(core)``, then ``(core, out) → rewards``)
    replaces the recorded rewards by a designed reward's; the reward terms stay built-in.
    A policy that keeps ``labels`` after each ``act`` (not None: a teacher acting with noise,
    ``NoisyPolicy(clean_labels=True)``) has those recorded as the actions, not the ones the
    step executed."""
    chunks = [list(seeds[i:i + max_worlds]) for i in range(0, len(seeds), max_worlds)]
    parts = [_rollout_chunk(config, policy, chunk, reward_relabel) for chunk in chunks]
    return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}


def _rollout_chunk(config: ScenarioConfig, policy: Policy, seeds: list[int],
                   reward_relabel=None):
    E, T, N = len(seeds), config.max_steps, config.n_auvs
    out: dict[str, np.ndarray] = {}

    def start(core: NodeRepairCore, observations: np.ndarray) -> None:
        out.update(empty_episodes(E, T, N, observations.shape[-1], terms_known=True,
                                  A=core.action_size))
        out["episode_seeds"][:] = seeds
        out["observations"][:, 0] = observations

    def record(step: Step) -> None:
        t, live, taken = step.t, step.live, step.out
        labels = getattr(policy, "labels", None)
        out["actions"][live, t] = (step.actions if labels is None else labels)[live]
        out["rewards"][live, t] = taken.rewards[live]
        for name, key in zip(REWARD_TERMS, TERM_KEYS, strict=True):
            out[key][live, t] = taken.reward_terms[name][live]
        out["observations"][live, t + 1] = taken.observations[live]
        out["terminations"][live, t] = taken.terminated[live]
        out["truncations"][live, t] = taken.truncated[live] & ~taken.terminated[live]
        out["lengths"][step.ended] = t + 1

    run_episodes(config, policy, seeds, record, on_start=start, clip_actions=True, max_steps=T,
                 reward_relabel=reward_relabel)
    return out
