"""MAISAC: independent SAC learners (Stable-Baselines3), one per AUV, trained together.

Each AUV j has its own SB3 ``SAC``: its own actor, twin critics, entropy coefficient and replay
buffer, fed only with its own observations, actions and rewards (independent learners,
decentralised execution). SB3 has no multi-agent loop, so this module runs one:

    for every batched step of the B worlds:
        a_j = SAC_j(o_j)             (warm-up actions during the first ``learning_starts``)
        o', r, terminated, truncated = core.step(a)
        buffer_j.add(o_j, o'_j, a_j, r_j, done, TimeLimit.truncated)   # truncation bootstraps
        SAC_j.train(gradient_steps, batch_size)

so every update is SB3's own ``SAC.train``. Worlds that end are reset from a seeded stream.

The units: this module is the training loop and the trainer's hooks; ``rl.sb3_adapter`` is the
one place that touches SB3's private API; ``rl.checkpoints`` writes and restores checkpoints;
``rl.expert`` exports the final models and evaluates them.

Outputs of a run in ``out/``: ``config.json``; ``curve.csv`` (one row per finished episode:
environment steps, return, repair rate, energy, collisions, net profit — the report's Fig. 4);
``tensorboard/agent{j}/`` (SB3's logger); ``checkpoints/step_*/`` every ``checkpoint_every``
transitions (models with optimisers, replay buffers, world state, every random stream,
counters, the curve so far) and ``checkpoints/latest``; at the end ``expert/`` (the final
models and ``expert.json`` with the SHA-256 of their weights, ``sha256``, and of the zip files,
``files_sha256``) and ``evaluation.json``.

``resume`` continues a run that was killed — SIGKILL included — from its last complete
checkpoint: a checkpoint is written to a temporary folder and renamed into place, so it is
either whole or absent. The curve is restored from the checkpoint, so it continues with no gap
and no repeated step, and the continued run equals an uninterrupted one.
"""

from __future__ import annotations

import json
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from rl import checkpoints, sb3_adapter
from rl.checkpoints import CHECKPOINTS
from rl.config import ExpertConfig
from rl.device import resolve_device
from rl.expert import ExpertPolicy, export_expert, file_sha256, load_models, weights_sha256
from study.world import seeding
from study.world.config import ScenarioConfig, load_scenario
from study.world.core import NodeRepairCore, ObservationLayout, action_size
from study.world.evaluate import RewardRelabel, relabelled_step
from study.world.io import csv_text, write_text_atomic
from study.world.metrics import METRIC_NAMES, episode_metrics
from study.world.policies import GreedyController
from study.world.progress import Progress

__all__ = ["CURVE_COLUMNS", "ExpertPolicy", "MAISACTrainer", "RewardRelabel",
           "approach_shaping", "file_sha256", "load_models", "weights_sha256"]

CURVE_COLUMNS = ("env_steps", "episode", "episode_return", "repair_rate", "energy_kj",
                 "collisions", "net_profit")
LOGGED = ("episode_return", "repair_rate", "energy_kj", "collisions", "net_profit")


def _spaces(scenario: ScenarioConfig) -> tuple[spaces.Box, spaces.Box]:
    core = NodeRepairCore(scenario, 1)
    return (spaces.Box(-1.0, 1.0, (core.layout.size,), np.float32),
            spaces.Box(-1.0, 1.0, (core.action_size,), np.float32))


class MAISACTrainer:
    """The training loop. Hooks for subclasses (GAIL, ``rl.gail``): ``sac_kwargs`` (more
    ``SAC(...)`` arguments), ``models_ready`` (after the models are built or loaded),
    ``after_step`` (after each batched step and its updates), ``save_extra`` / ``load_extra``
    (more files in a checkpoint); and ``reward_relabel`` (a designed reward, not checkpointed:
    give it again on resume)."""

    def __init__(self, config: ExpertConfig, out_dir: Path,
                 reward_relabel: RewardRelabel | None = None) -> None:
        # The resolved device goes into the config, so config.json records where it ran.
        self.device = resolve_device(config.device)
        self.config = config = config.model_copy(update={"device": self.device})
        self.reward_relabel = reward_relabel
        self.out_dir = Path(out_dir)
        self.scenario = load_scenario(config.scenario, **config.overrides)
        self.core = NodeRepairCore(self.scenario, config.n_worlds)
        self.n_auvs = self.scenario.n_auvs
        self._scripted = GreedyController(self.scenario, cruise_speed=config.warmup_cruise_mps)
        self.action_size = action_size(self.scenario)
        self.steps_done = 0  # joint transitions, all worlds together
        self.episodes_done = 0
        self.curve: list[dict[str, float]] = []
        self.seed_stream = seeding.training_episode_stream(config.seed)
        self.warmup_actions = seeding.warmup_action_stream(config.seed)
        self.models = [self._new_model(j) for j in range(self.n_auvs)]
        _seed_everything(config.seed)  # after the models, whose constructors re-seed
        self.observations = self.core.reset(self._episode_seeds(config.n_worlds))
        self.models_ready()

    # ---------------------------------------------------------------------------- hooks

    def sac_kwargs(self, agent: int) -> dict[str, Any]:
        """More ``SAC(...)`` arguments for agent ``agent`` (GAIL gives its replay buffer)."""
        return {}

    def models_ready(self) -> None:
        """Called once the models are built, and again once a checkpoint's are loaded."""

    def after_step(self) -> None:
        """Called at the end of every ``step`` (GAIL: its discriminator's updates)."""

    def save_extra(self, folder: Path) -> None:
        """Anything a subclass adds to a checkpoint (GAIL: its discriminators)."""

    def load_extra(self, folder: Path) -> None:
        """Read back what ``save_extra`` wrote."""

    # ---------------------------------------------------------------------------- models

    def placeholder_env(self):
        return sb3_adapter.placeholder_env(*_spaces(self.scenario), self.config.n_worlds)

    def _new_model(self, agent: int):
        sac = self.config.sac
        model = sb3_adapter.new_sac(
            self.placeholder_env(), self.device, **self.sac_kwargs(agent),
            learning_rate=sac.learning_rate, buffer_size=sac.buffer_size, learning_starts=0,
            batch_size=sac.batch_size, tau=sac.tau, gamma=sac.gamma, train_freq=1,
            gradient_steps=sac.gradient_steps, ent_coef=sac.ent_coef,
            policy_kwargs={"net_arch": list(sac.hidden)},
            seed=seeding.agent_seed(self.config.seed, agent),
        )
        self.prepare_model(model, agent, fresh=True)
        return model

    def prepare_model(self, model, agent: int, fresh: bool,
                      resumed_at: int | None = None) -> None:
        """SB3's set-up of a learn() call, and its TensorBoard logger (a resumed run's drops
        the events logged after its checkpoint's step ``resumed_at``, see
        ``sb3_adapter.tensorboard_logger``)."""
        sb3_adapter.begin_learning(model, self.config.steps, fresh=fresh)
        folder = self.out_dir / "tensorboard" / f"agent{agent}"
        model.set_logger(sb3_adapter.tensorboard_logger(folder, purge_after=resumed_at))

    def _episode_seeds(self, count: int) -> list[int]:
        return seeding.training_episodes(self.seed_stream, count)

    # ---------------------------------------------------------------------------- training

    def _act(self, observations: np.ndarray) -> np.ndarray:
        if self.steps_done < self.config.sac.learning_starts:
            shape = (*observations.shape[:2], self.action_size)
            if self.config.warmup == "greedy":  # demonstrations of the scripted controller
                noise = self.warmup_actions.normal(0.0, self.config.warmup_noise, size=shape)
                return np.clip(self._scripted.act(observations) + noise, -1.0, 1.0)
            return self.warmup_actions.uniform(-1.0, 1.0, size=shape)
        actions = np.empty((*observations.shape[:2], self.action_size))
        for j, model in enumerate(self.models):
            actions[:, j] = model.predict(observations[:, j], deterministic=False)[0]
        return actions

    def step(self) -> None:
        """One batched step of every world, then one round of updates for every agent.
        Episode returns, curves and evaluations keep the built-in reward; the buffers get
        ``reward_relabel``'s when one is given, shaped and scaled."""
        config, core = self.config, self.core
        actions = self._act(self.observations)
        out = relabelled_step(core, actions, self.reward_relabel)
        done = out.terminated | out.truncated
        # With the time left in the observation the time limit is a true end (Pardo et al.,
        # "Time Limits in Reinforcement Learning", ICML 2018); SB3 bootstraps through it.
        final = done if config.time_limit == "terminal" else out.terminated
        infos = sb3_adapter.time_limit_infos(final, out.truncated)
        rewards = out.rewards
        if config.approach_shaping > 0:
            rewards = rewards + approach_shaping(self.core.layout, self.observations,
                                                 out.observations, final,
                                                 config.sac.gamma, config.approach_shaping,
                                                 self.scenario.diagonal_m)
        for j, model in enumerate(self.models):
            sb3_adapter.add_transitions(model, self.observations[:, j], out.observations[:, j],
                                        actions[:, j].astype(np.float32),
                                        rewards[:, j] * config.reward_scale, done, infos)
        self.steps_done += config.n_worlds
        self.observations = out.observations
        ended = np.flatnonzero(done)
        if ended.size:
            self._record_episodes(ended)
            self.observations = core.reset_worlds(ended, self._episode_seeds(ended.size))
        if self.steps_done >= config.sac.learning_starts:
            for model in self.models:
                if model.replay_buffer.size() * config.n_worlds >= config.sac.batch_size:
                    sb3_adapter.gradient_steps(model, self.steps_done, config.steps,
                                               config.sac.gradient_steps, config.sac.batch_size)
        self.after_step()

    def _record_episodes(self, worlds: np.ndarray) -> None:
        metrics = episode_metrics(self.core)
        for w in worlds:
            row = {"env_steps": self.steps_done, "episode": self.episodes_done,
                   "episode_return": float(metrics["cumulative_reward"][w]),
                   **{k: float(metrics[k][w]) for k in METRIC_NAMES if k != "cumulative_reward"}}
            self.curve.append(row)
            self.episodes_done += 1
        last = self.curve[-1]
        for model in self.models:
            for key in LOGGED:
                model.logger.record(f"rollout/{key}", last[key])
            model.logger.dump(step=self.steps_done)

    def train(self, progress: bool = True) -> Path:
        """Train to ``config.steps`` (checkpointing on the way), evaluate, save the expert."""
        config = self.config
        self.out_dir.mkdir(parents=True, exist_ok=True)
        write_text_atomic(self.out_dir / "config.json",
                          json.dumps(config.model_dump(mode="json"), indent=2))
        bar = Progress(config.steps, "MAISAC", unit="step", start_at=self.steps_done,
                       enabled=progress)
        with bar:
            while self.steps_done < config.steps:
                before = self.steps_done
                self.step()
                bar.advance(self.steps_done - before,
                            note=f"episodes {self.episodes_done}")
                if self.steps_done // config.checkpoint_every > before // config.checkpoint_every:
                    self.save_checkpoint()
        latest = self.latest_checkpoint()
        if not latest or latest.name != CHECKPOINTS.step_name(self.steps_done):
            self.save_checkpoint()
        return self.finish()

    def _write_curve(self) -> None:
        write_text_atomic(self.out_dir / "curve.csv", csv_text(self.curve, CURVE_COLUMNS))

    # ---------------------------------------------------------------------------- checkpoints

    def latest_checkpoint(self) -> Path | None:
        return CHECKPOINTS.latest(self.out_dir)

    def save_checkpoint(self) -> Path:
        final = checkpoints.save(self, self.out_dir)
        self._write_curve()
        return final

    @classmethod
    def resume(cls, out_dir: Path, steps: int | None = None,
               device: str | None = None) -> MAISACTrainer:
        """A trainer continued from the last complete checkpoint of ``out_dir`` (started
        again when it was killed before its first checkpoint); ``device``: another device
        than the one it ran on (where it runs, not what it learns: the setting is no part of
        the run's result but through float rounding)."""
        out_dir = Path(out_dir)
        config_path = out_dir / "config.json"
        if not config_path.exists():
            raise FileNotFoundError(f"{out_dir}: no config.json, nothing to resume")
        data = json.loads(config_path.read_text(encoding="utf-8"))
        if steps is not None:
            data["steps"] = steps
        if device is not None:
            data["device"] = device
        trainer = cls(ExpertConfig.model_validate(data), out_dir)
        checkpoint = trainer.latest_checkpoint()
        if checkpoint is not None:
            checkpoints.restore(trainer, checkpoint)
        return trainer

    # ---------------------------------------------------------------------------- the expert

    def finish(self) -> Path:
        """Save the final models as the expert and evaluate them deterministically."""
        expert_dir = export_expert(self.out_dir, self.models, self.config, self.scenario,
                                   self.steps_done)
        self._write_curve()
        return expert_dir


def approach_shaping(layout: ObservationLayout, observations: np.ndarray,
                     next_observations: np.ndarray, terminated: np.ndarray, gamma: float,
                     weight: float, diagonal_m: float) -> np.ndarray:
    """Potential-based shaping F = γΦ(s') − Φ(s) (Ng, Harada & Russell 1999), [B, N].

    Φ = −weight × the distance (m) to the AUV's assigned target, 0 without one: approaching
    pays now what the repair pays only on arrival. The target is a function of the state (the
    allocator is deterministic), so Φ is a potential and the optimal policy is unchanged; the
    absorbing state after termination has Φ = 0.
    """

    def potential(obs: np.ndarray) -> np.ndarray:
        offset = obs[..., layout.target_offset].astype(np.float64) * diagonal_m
        has_target = obs[..., layout.has_target] > 0.5
        return np.where(has_target, -weight * np.sqrt((offset**2).sum(axis=-1)), 0.0)

    after = np.where(terminated[:, None], 0.0, potential(next_observations))
    return gamma * after - potential(observations)


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
