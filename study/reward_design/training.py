"""Train with a candidate reward on a short budget, and score the result by the objectives.

The candidate's rewards drive MAISAC (``rl.maisac``) through its ``reward_relabel`` hook: each
batched step of the B training worlds becomes one batch of B transitions for the sandboxed
reward, whose answer replaces the built-in reward in the replay buffers. The trained policy is
then evaluated by ``study.world.evaluate`` (the trainer's deterministic evaluation at the end), and
the score is the mean net profit (Eq. 10). rl/ is a contestant, so it is imported inside
``train_with_reward`` only.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field

from study.world.config import ScenarioConfig, StrictModel
from study.world.core import REWARD_TERMS, action_size
from study.world.policies import GreedyController, RandomPolicy
from study.world.rewards.relabel import CandidateRewardHook, RewardFunction
from study.world.rewards.state import Rollout, concatenate, record_rollout
from study.world.seeding import probe_episode_seeds


class TrainingBudget(StrictModel):
    """The short MAISAC run that tries one candidate (rl.config.ExpertConfig's fields)."""

    steps: int = Field(20_000, ge=1, le=10_000_000, description="joint transitions in all")
    n_worlds: int = Field(8, ge=1, le=4096, description="worlds stepped side by side; the "
                          "sandbox is called once per batched step with this many")
    eval_episodes: int = Field(10, ge=1, le=10_000)
    learning_starts: int = Field(2_000, ge=0)
    batch_size: int = Field(256, ge=1, le=65_536)
    buffer_size: int = Field(100_000, ge=1_000, le=10_000_000)
    hidden: tuple[int, ...] = Field((256, 256), min_length=1)
    warmup: Literal["random", "greedy"] = "greedy"
    torch_threads: int = Field(1, ge=1, le=256, description="torch.set_num_threads for the run")
    probe_episodes: int = Field(2, ge=1, le=64, description="episodes per probe policy "
                                "(greedy and random) on which a candidate is checked first")


def probe_rollouts(config: ScenarioConfig, episodes: int, seed: int) -> Rollout:
    """Whole episodes of the greedy controller and of random actions (fixed seeds): the
    transitions on which a candidate is first checked and described."""
    greedy_seeds, random_seeds = probe_episode_seeds(seed, episodes)
    greedy = record_rollout(config, GreedyController(config), greedy_seeds)
    random = record_rollout(config, RandomPolicy(seed, action_size(config)), random_seeds)
    return Rollout(state=concatenate([greedy.state, random.state]),
                   rewards=np.concatenate([greedy.rewards, random.rewards]),
                   terms={k: np.concatenate([greedy.terms[k], random.terms[k]])
                          for k in REWARD_TERMS})


def probe_statistics(rewards: np.ndarray, probe: Rollout) -> dict[str, Any]:
    """The candidate's rewards on the probe: spread, and correlation with each built-in term."""
    flat = rewards.ravel()

    def correlation(term: np.ndarray) -> float:
        other = term.ravel()
        if flat.std() == 0 or other.std() == 0:
            return 0.0
        return float(np.corrcoef(flat, other)[0, 1])

    return {"transitions": int(rewards.shape[0]), "mean": float(flat.mean()),
            "std": float(flat.std()), "min": float(flat.min()), "max": float(flat.max()),
            "correlation": {term: correlation(probe.terms[term]) for term in REWARD_TERMS}}


def train_with_reward(reward: RewardFunction, scenario: str, overrides: dict[str, Any],
                      budget: TrainingBudget, seed: int, out_dir: Path,
                      config: ScenarioConfig) -> dict[str, Any]:
    """Train MAISAC on ``reward`` for ``budget.steps`` and evaluate it; returns the training
    summary and the evaluation means (``study.world.metrics.METRIC_NAMES``)."""
    import torch

    from rl.config import ExpertConfig, SACConfig
    from rl.maisac import MAISACTrainer

    torch.set_num_threads(budget.torch_threads)

    expert = ExpertConfig(
        scenario=scenario, overrides=overrides, steps=budget.steps, seed=seed,
        n_worlds=budget.n_worlds, checkpoint_every=budget.steps,
        eval_episodes=budget.eval_episodes, warmup=budget.warmup,
        sac=SACConfig(learning_starts=budget.learning_starts, batch_size=budget.batch_size,
                      buffer_size=budget.buffer_size, hidden=budget.hidden),
    )
    hook = CandidateRewardHook(reward, config)
    trainer = MAISACTrainer(expert, out_dir, reward_relabel=hook)
    trainer.train(progress=False)
    evaluation = json.loads((Path(out_dir) / "evaluation.json").read_text(encoding="utf-8"))
    return {"training": hook.summary(trainer.steps_done), "evaluation": evaluation["mean"]}
