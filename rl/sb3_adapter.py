"""The one place that reaches into Stable-Baselines3 beyond ``learn()``: our own loops drive
SB3's ``SAC`` models, so they need parts of SB3 that its documentation does not promise.

Written against, and pinned by ``tests/rl/test_sb3_adapter.py`` for, **stable-baselines3
2.9.2** (``SB3_VERSION``, the version in ``constraints.txt``). What it relies on:

- ``OffPolicyAlgorithm._setup_learn(total_timesteps, reset_num_timesteps=...)`` prepares a
  model as ``learn()`` would (counters, the environment reset, the default logger) without
  collecting anything; with ``reset_num_timesteps=False`` it keeps ``num_timesteps``.
- ``BaseAlgorithm._update_current_progress_remaining(n, total)`` sets the progress
  ``1 − n/total`` that ``SAC.train`` feeds to the learning-rate schedule; ``SAC.train``
  adds ``gradient_steps`` to ``_n_updates``.
- ``ReplayBuffer`` keeps rows ``[buffer_size, n_envs, ...]``: ``add`` writes row ``pos`` (one
  column per world) and takes the ``TimeLimit.truncated`` of each world's info as its
  ``timeouts`` (a time-limit end bootstraps); ``pos`` wraps to 0 and sets ``full``. ``sample``
  draws its rows and columns from NumPy's global generator, then asks ``_get_samples``
  (which ``RelabelledReplayBuffer`` overrides).
- ``TensorBoardOutputFormat.writer`` is the ``SummaryWriter`` the logger writes to.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer

SB3_VERSION = "2.9.2"


class SpacesOnly(gym.Env):
    """SB3 needs an environment to learn the spaces and the number of worlds; this one is
    never stepped (the batched core is)."""

    def __init__(self, observation_space: spaces.Box, action_space: spaces.Box) -> None:
        self.observation_space = observation_space
        self.action_space = action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        return np.zeros(self.observation_space.shape, dtype=np.float32), {}

    def step(self, action):
        raise RuntimeError("MAISAC steps the batched core, not this placeholder environment")


def placeholder_env(observation_space: spaces.Box, action_space: spaces.Box, n_worlds: int):
    """A vectorised environment of ``n_worlds`` ``SpacesOnly`` copies."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    return DummyVecEnv([lambda: SpacesOnly(observation_space, action_space)] * n_worlds)


def new_sac(env, device: str = "cpu", **kwargs: Any) -> SAC:
    """``SAC("MlpPolicy", env, **kwargs)`` on ``device`` (a resolved one, ``rl.device``),
    silent."""
    return SAC("MlpPolicy", env, **kwargs, device=device, verbose=0)


def load_sac(path: Path, env=None, custom_objects: dict[str, Any] | None = None,
             device: str = "cpu") -> SAC:
    """A saved ``SAC`` model, on ``device`` (whatever device it was saved from)."""
    return SAC.load(path, env=env, device=device, custom_objects=custom_objects)


def load_replay_buffer(path: Path) -> ReplayBuffer:
    """A replay buffer saved by ``save_replay_buffer``, without a model."""
    from stable_baselines3.common.save_util import load_from_pkl

    return load_from_pkl(path)


# ------------------------------------------------------------------------------ learning


def begin_learning(model: SAC, total_timesteps: int, fresh: bool) -> None:
    """What ``learn(total_timesteps)`` does before its first step (private ``_setup_learn``);
    ``fresh=False`` keeps the model's counters (a resumed run)."""
    model._setup_learn(total_timesteps, reset_num_timesteps=fresh)


def tensorboard_logger(folder: Path, purge_after: int | None = None):
    """SB3's TensorBoard logger writing to ``folder``. With ``purge_after`` its writer starts
    with TensorBoard's purge marker at the next step, so that events logged after that step
    by an earlier, killed run are dropped, not shown twice."""
    from stable_baselines3.common.logger import TensorBoardOutputFormat, configure
    from torch.utils.tensorboard import SummaryWriter

    logger = configure(str(folder), ["tensorboard"])
    if purge_after is not None:
        for output in logger.output_formats:
            if isinstance(output, TensorBoardOutputFormat):
                output.writer.close()
                output.writer = SummaryWriter(log_dir=str(folder), purge_step=purge_after + 1)
    return logger


def time_limit_infos(terminated: np.ndarray, truncated: np.ndarray) -> list[dict[str, bool]]:
    """The per-world infos through which SB3 learns that an episode ended at its time limit
    only (so the target bootstraps through it)."""
    return [{"TimeLimit.truncated": bool(tr and not te)}
            for te, tr in zip(terminated, truncated, strict=True)]


def add_transitions(model: SAC, observations: np.ndarray, next_observations: np.ndarray,
                    actions: np.ndarray, rewards: np.ndarray, dones: np.ndarray,
                    infos: list[dict[str, bool]]) -> None:
    """One batched step's transitions (one per world, ``[B, ...]``) into the model's replay
    buffer, counted in its ``num_timesteps`` as ``learn()`` counts them."""
    model.replay_buffer.add(observations, next_observations, actions, rewards, dones, infos)
    model.num_timesteps += len(dones)


def gradient_steps(model: SAC, num_timesteps: int, total_timesteps: int, steps: int,
                   batch_size: int) -> None:
    """``steps`` SAC updates from the replay buffer, the learning-rate schedule at the
    progress of ``num_timesteps`` out of ``total_timesteps``, as ``learn()`` would do them."""
    model._update_current_progress_remaining(num_timesteps, total_timesteps)
    model.train(gradient_steps=steps, batch_size=batch_size)


def progress_remaining(model: SAC) -> float:
    """The progress (1 → 0) the last update's learning rate was scheduled at."""
    return float(model._current_progress_remaining)


def n_updates(model: SAC) -> int:
    """How many SAC updates the model has made."""
    return int(model._n_updates)


# ------------------------------------------------------------------------------ replay buffers


def filled_rows(buffer: ReplayBuffer) -> int:
    """How many rows (batched steps) of the buffer hold transitions."""
    return buffer.buffer_size if buffer.full else buffer.pos


def rows_oldest_first(buffer: ReplayBuffer) -> np.ndarray:
    """The filled rows of the buffer, oldest first (a full buffer wraps at ``pos``)."""
    if buffer.full:
        return np.concatenate([np.arange(buffer.pos, buffer.buffer_size), np.arange(buffer.pos)])
    return np.arange(buffer.pos)


class RelabelledReplayBuffer(ReplayBuffer):
    """An SB3 replay buffer whose sampled rewards come from ``reward_fn(obs, actions)``."""

    reward_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None
    # set by the trainer after creation (never pickled with the buffer)

    def _get_samples(self, batch_inds, env=None):
        samples = super()._get_samples(batch_inds, env)
        if self.reward_fn is None:
            raise RuntimeError("RelabelledReplayBuffer sampled before its reward_fn was set")
        with torch.no_grad():
            rewards = self.reward_fn(samples.observations, samples.actions).reshape(-1, 1)
        return samples._replace(rewards=rewards.to(samples.rewards.dtype))

    def __getstate__(self):
        state = self.__dict__.copy()
        state.pop("reward_fn", None)
        return state
