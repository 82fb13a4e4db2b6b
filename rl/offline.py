"""Offline training: a learner (MAICQL, IQL or BC), a dataset, an evaluator, checkpoints, curves.

The learners (``ALGOS``): MAICQL (``rl.maicql``, conservative Q-learning per AUV, Eqs. 20-24),
IQL (``rl.iql``, implicit Q-learning per AUV: expectile values and advantage-weighted
cloning, never an action outside the data) and BC (``rl.bc``); all share one interface and
one checkpoint format (``Learner``).

Data sources:
- the project's multi-agent datasets (``rl.dataset``): agent j's own transitions, all agents
  stacked as [N, T, ·]; evaluated in the node-repair world (``study.world.evaluate``) with the
  repair rate, energy, collisions and net profit of every episode;
- any Minari dataset with Box spaces (one agent), evaluated in a Gymnasium environment whose
  spaces must match the dataset's. Actions are mapped to [−1, 1] by the action space's bounds
  for learning and back for acting.

The learner sees the rewards × ``reward_scale``: the one given, or by default, for IQL,
1 / max |r| of the dataset (``derived_reward_scale``; its weights exp(β·A) are in reward units),
1 for MAICQL and BC; the scale applied and where it came from are recorded in config.json's
``source``. Evaluations keep the true rewards.

The trainer runs ``steps`` gradient steps; every ``eval_every`` steps (0: only at the end) it
evaluates the deterministic policy and appends a row to ``curve.csv`` (gradient step,
evaluation return, and for node-repair the episode metrics), also logged to TensorBoard. It
checkpoints every ``checkpoint_every`` steps (learner, optimisers, the batch-sampling and
per-agent generators, the curve) to a temporary file renamed into place; ``resume`` continues
from it after a kill. At the end it evaluates over ``eval_episodes`` episodes and writes
``metrics.json`` with ``final_return`` — the final policy's score, never the best checkpoint's.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol, get_args

import numpy as np
import torch
from pydantic import Field, field_validator

from rl.bc import BC, BCConfig
from rl.config import (
    MAX_SEED,
    ConfigModel,
    Hidden,
    Integer,
    Number,
    Precision,
    check_settings,
    field_of,
    read_json_object,
)
from rl.device import Device, device_field, resolve_device
from rl.iql import IQL, IQLConfig
from rl.maicql import MAICQL, MAICQLConfig
from study.world import seeding
from study.world.config import ConfigError, ScenarioConfig, load_scenario, scenario_from_dict
from study.world.io import atomic_file, csv_text, write_text_atomic
from study.world.progress import Progress


class OfflineDataError(ValueError):
    """A dataset that cannot be trained on, or that does not match its environment."""


class Learner(Protocol):
    device: torch.device  # where its networks are; batches and observations go there

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]: ...
    def act(self, observations: torch.Tensor) -> torch.Tensor: ...
    def state_dict(self) -> dict: ...
    def load_state_dict(self, state: dict) -> None: ...


# ------------------------------------------------------------------------------ data


@dataclass
class OfflineData:
    """Transitions of N agents, [N, T, ·] tensors, actions in [−1, 1]."""

    observations: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    next_observations: torch.Tensor
    terminals: torch.Tensor
    source: str

    @property
    def n_agents(self) -> int:
        return int(self.observations.shape[0])

    @property
    def size(self) -> int:
        return int(self.observations.shape[1])

    def to(self, device: torch.device) -> OfflineData:
        """The same transitions on ``device`` (itself when they are there already)."""
        if self.observations.device == device:
            return self
        return OfflineData(self.observations.to(device), self.actions.to(device),
                           self.rewards.to(device), self.next_observations.to(device),
                           self.terminals.to(device), self.source)

    def sample(self, batch_size: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
        # Drawn by the CPU generator, then moved: the same batches on every device.
        index = torch.randint(self.size, (batch_size,), generator=generator).to(
            self.observations.device)
        return {"observations": self.observations[:, index], "actions": self.actions[:, index],
                "rewards": self.rewards[:, index],
                "next_observations": self.next_observations[:, index],
                "terminals": self.terminals[:, index]}


def project_data(path: Path) -> tuple[OfflineData, dict[str, Any]]:
    """A project dataset file as per-agent transitions, plus its metadata."""
    from rl.dataset import DatasetError, load_dataset

    try:
        dataset = load_dataset(path)
    except DatasetError as err:
        raise OfflineDataError(str(err)) from None
    parts = [dataset.agent_transitions(j) for j in range(dataset.n_agents)]

    def stack(key: str) -> torch.Tensor:
        return torch.as_tensor(np.stack([p[key] for p in parts]), dtype=torch.float32)

    data = OfflineData(stack("observations"), stack("actions"), stack("rewards"),
                       stack("next_observations"), stack("terminals"), str(path))
    return data, dataset.metadata


def minari_data(dataset_id: str) -> tuple[OfflineData, Any]:
    """A Minari dataset with Box spaces as one agent's transitions; also returns the dataset."""
    import gymnasium as gym
    import minari

    try:
        dataset = minari.load_dataset(dataset_id)
    except Exception as err:  # minari raises several kinds for a missing or broken dataset
        raise OfflineDataError(f"Minari dataset '{dataset_id}': cannot load: "
                               f"{str(err).splitlines()[0] if str(err) else type(err).__name__}"
                               ) from None
    obs_space, act_space = dataset.observation_space, dataset.action_space
    if not isinstance(obs_space, gym.spaces.Box) or not isinstance(act_space, gym.spaces.Box):
        raise OfflineDataError(f"Minari dataset '{dataset_id}': needs Box observation and "
                               f"action spaces, has {obs_space} and {act_space}")
    obs, act, rew, nxt, term = [], [], [], [], []
    for episode in dataset.iterate_episodes():
        observations = np.asarray(episode.observations, dtype=np.float32)
        obs.append(observations[:-1])
        nxt.append(observations[1:])
        act.append(np.asarray(episode.actions, dtype=np.float32))
        rew.append(np.asarray(episode.rewards, dtype=np.float32))
        term.append(np.asarray(episode.terminations, dtype=np.float32))
    if not obs:
        raise OfflineDataError(f"Minari dataset '{dataset_id}': holds no episodes")
    actions = to_unit_actions(np.concatenate(act), act_space)

    def tensor(parts: list[np.ndarray] | np.ndarray) -> torch.Tensor:
        value = np.concatenate(parts) if isinstance(parts, list) else parts
        return torch.as_tensor(value, dtype=torch.float32)[None]

    return OfflineData(tensor(obs), tensor(actions), tensor(rew), tensor(nxt), tensor(term),
                       f"minari:{dataset_id}"), dataset


def to_unit_actions(actions: np.ndarray, space) -> np.ndarray:
    low, high = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
    return np.clip(2.0 * (actions - low) / (high - low) - 1.0, -1.0, 1.0)


def from_unit_actions(actions: np.ndarray, space) -> np.ndarray:
    low, high = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
    return low + (np.asarray(actions, np.float64) + 1.0) * 0.5 * (high - low)


# ------------------------------------------------------------------------------ evaluation


class GymEvaluator:
    """Mean return of the deterministic policy in a Gymnasium environment (one agent)."""

    def __init__(self, env, env_id: str, data: OfflineData, seed: int) -> None:
        self.env = env
        obs_shape = self.env.observation_space.shape
        act_shape = self.env.action_space.shape
        if data.n_agents != 1:
            raise OfflineDataError(f"{data.source}: {data.n_agents} agents, a Gymnasium "
                                   "environment evaluates one")
        if obs_shape != tuple(data.observations.shape[2:]) or act_shape != tuple(
                data.actions.shape[2:]):
            raise OfflineDataError(
                f"{data.source} does not match --eval-env '{env_id}': dataset observations "
                f"{tuple(data.observations.shape[2:])} and actions "
                f"{tuple(data.actions.shape[2:])}, environment {obs_shape} and {act_shape}")
        self.seed = seed

    def __call__(self, learner: Learner, episodes: int) -> dict[str, float]:
        returns = []
        for episode in range(episodes):
            reset_seed = seeding.gym_evaluation_episode_seed(self.seed, episode)
            observation, _ = self.env.reset(seed=reset_seed)
            total, done = 0.0, False
            while not done:
                obs = torch.as_tensor(np.asarray(observation, np.float32))[None, None]
                action = learner.act(obs.to(learner.device))[0, 0].cpu().numpy()
                observation, reward, terminated, truncated, _ = self.env.step(
                    from_unit_actions(action, self.env.action_space).astype(np.float32))
                total += float(reward)
                done = terminated or truncated
            returns.append(total)
        return {"return": float(np.mean(returns))}


class NodeRepairEvaluator:
    """The study's evaluation protocol in the node-repair world (all episodes at once)."""

    def __init__(self, scenario: ScenarioConfig, data: OfflineData, seed: int) -> None:
        from study.world.core import ObservationLayout, action_size

        dim, act_dim = ObservationLayout.of(scenario).size, action_size(scenario)
        found = (data.n_agents, data.observations.shape[2], data.actions.shape[2])
        if found != (scenario.n_auvs, dim, act_dim):
            raise OfflineDataError(
                f"{data.source} does not match scenario '{scenario.name}': dataset has "
                f"{found[0]} agents with {found[1]} observations and {found[2]} actions, the "
                f"scenario {scenario.n_auvs} AUVs with {dim} and {act_dim}")
        self.scenario, self.seed = scenario, seed

    def __call__(self, learner: Learner, episodes: int) -> dict[str, float]:
        from study.world.evaluate import evaluate, mean_metrics
        from study.world.seeding import episode_seeds

        means = mean_metrics(evaluate(self.scenario, LearnerPolicy(learner),
                                      episode_seeds(self.seed, episodes, "validation")))
        return {"return": means.pop("cumulative_reward"), **means}


class LearnerPolicy:
    """An offline learner as a study policy: observations [B, N, D] → actions [B, N, A]
    (the learner itself works agent-major, [N, B, ·])."""

    def __init__(self, learner: Learner) -> None:
        self.learner = learner

    @torch.no_grad()
    def act(self, observations: np.ndarray) -> np.ndarray:
        obs = torch.as_tensor(observations, dtype=torch.float32).transpose(0, 1)
        actions = self.learner.act(obs.to(self.learner.device))
        return actions.transpose(0, 1).cpu().numpy().astype(np.float64)


def load_trained_policy(run_dir: Path, n_agents: int, obs_dim: int,
                        act_dim: int) -> LearnerPolicy:
    """The final policy of a finished ``train-offline`` run (``learner.pt``), for evaluation,
    on the CPU whatever device it trained on (the study evaluates there)."""
    run_dir = Path(run_dir)
    config_path, weights = run_dir / "config.json", run_dir / "learner.pt"
    if not weights.exists() or not config_path.exists():
        raise FileNotFoundError(f"{run_dir}: no finished offline run (learner.pt, config.json)")
    config = check_settings(OfflineConfig, read_json_object(config_path), str(config_path))
    learner = make_learner(config, n_agents, obs_dim, act_dim, "cpu")
    learner.load_state_dict(torch.load(weights, weights_only=False, map_location="cpu"))
    return LearnerPolicy(learner)


# ------------------------------------------------------------------------------ training


Algo = Literal["maicql", "bc", "iql"]
ALGOS = get_args(Algo)
LEARNERS = {"maicql": (MAICQL, MAICQLConfig), "bc": (BC, BCConfig), "iql": (IQL, IQLConfig)}
# The run's settings that each learner reads (its config's fields of the same names); the
# others keep their learner's defaults (IQL's learning rates are its own: --actor-lr is
# MAICQL's).
LEARNER_SETTINGS = {
    "maicql": ("hidden", "n_action_samples", "precision", "cql_weight", "actor_lr",
               "cql_target_gap", "bc_weight"),
    "iql": ("hidden", "precision", "expectile", "temperature"),
    "bc": ("hidden", "decision_weight"),
}


class OfflineConfig(ConfigModel):
    """A train-offline run. The learners' settings are their configs' fields (the same
    defaults, ranges and descriptions); the run's config.json holds these fields."""

    algo: Algo = Field("maicql", description="the learner")
    steps: Integer = Field(20_000, ge=1, description="gradient steps")
    seed: Integer = Field(0, ge=0, le=MAX_SEED, description="the random seed of the "
                          "networks, the batches and the evaluation episodes")
    batch_size: Integer = Field(256, ge=1, le=65_536, description="transitions per agent per "
                                "gradient step")
    hidden: Hidden = field_of(MAICQLConfig, "hidden")
    n_action_samples: Integer = field_of(MAICQLConfig, "n_action_samples")
    precision: Precision = field_of(MAICQLConfig, "precision")
    eval_every: Integer = Field(0, ge=0, description="gradient steps between evaluations (0: "
                                "only at the end)")
    eval_episodes: Integer = Field(10, ge=1, le=10_000, description="episodes per evaluation")
    checkpoint_every: Integer = Field(5_000, ge=1, description="gradient steps between "
                                      "checkpoints")
    reward_scale: Number | None = Field(
        None, gt=0, description="rewards × this as the learner sees them (evaluations keep the "
        "true rewards); none (or \"derived\", which a study file can write): derived from the "
        "dataset, 1 / max |r| for IQL and 1 for MAICQL and BC (the run's config.json records "
        "it under source)")
    cql_weight: Number = field_of(MAICQLConfig, "cql_weight")
    actor_lr: Number = field_of(MAICQLConfig, "actor_lr")
    cql_target_gap: Number | None = field_of(MAICQLConfig, "cql_target_gap")
    bc_weight: Number = field_of(MAICQLConfig, "bc_weight")
    expectile: Number = field_of(IQLConfig, "expectile")
    temperature: Number = field_of(IQLConfig, "temperature")
    decision_weight: Number = field_of(BCConfig, "decision_weight")
    device: Device = device_field()
    source: dict[str, Any] = Field(default_factory=dict, description="what was trained on "
                                   "and evaluated in, for the record")

    @field_validator("reward_scale", mode="before")
    @classmethod
    def _derived_is_none(cls, value: Any) -> Any:
        # TOML has no null: a study based on a preset that gives a scale writes "derived" to
        # ask for the default again (the same resolved setting, so the same job keys).
        return None if value == "derived" else value


# The learners whose defaults depend on the rewards' units, and so get a data-derived scale
# by default: IQL's advantage weights exp(β·A) are in reward units. MAICQL's defaults were
# measured at scale 1 (docs/model.md) and BC reads no rewards.
DERIVED_REWARD_SCALE = ("iql",)


def derived_reward_scale(rewards: torch.Tensor) -> tuple[float, float]:
    """(scale, max |r|): the scale 1 / max |r| over all of the dataset's rewards, so that every
    reward the learner sees lies in [−1, 1] (1 when every reward is 0)."""
    largest = float(rewards.abs().max()) if rewards.numel() else 0.0
    return (1.0 / largest if largest > 0 else 1.0), largest


def reward_scale_setting(config: OfflineConfig) -> Number | None:
    """The run's reward scale without its data: the one given, else 1 for the learners that
    derive none, else None (derived from the data)."""
    if config.reward_scale is None and config.algo not in DERIVED_REWARD_SCALE:
        return 1.0
    return config.reward_scale


def resolved_reward_scale(config: OfflineConfig, data: OfflineData) -> dict[str, Any]:
    """The reward scale the run applies and where it came from, for the run's record:
    ``{"reward_scale": s, "reward_scale_from": "given" | "default 1" | "1 / max |r|"}``,
    with ``max_abs_reward`` when it was derived."""
    setting = reward_scale_setting(config)
    if setting is not None:
        return {"reward_scale": setting,
                "reward_scale_from": "given" if config.reward_scale is not None else "default 1"}
    scale, largest = derived_reward_scale(data.rewards)
    return {"reward_scale": scale, "reward_scale_from": "1 / max |r|",
            "max_abs_reward": largest}


def check_offline_settings(data: dict[str, Any], source: str) -> OfflineConfig:
    """The settings of a train-offline run as its config.json holds them (the fields of
    ``OfflineConfig`` but ``source``; a missing one, from an older run, takes its default),
    checked: ``ConfigError`` with one line naming ``source`` and the setting."""
    if "source" in data:
        raise ConfigError(f"{source}: source is the run's record, not a setting")
    return check_settings(OfflineConfig, data, source)


def make_learner(config: OfflineConfig, n_agents: int, obs_dim: int, act_dim: int,
                 device: str) -> Learner:
    """The run's learner on ``device`` (a resolved one, ``rl.device.resolve_device``)."""
    agent_seeds = [seeding.agent_seed(config.seed, j) for j in range(n_agents)]
    learner, learner_config = LEARNERS[config.algo]
    settings = {key: getattr(config, key) for key in LEARNER_SETTINGS[config.algo]}
    return learner(n_agents, obs_dim, act_dim, agent_seeds, learner_config(**settings), device)


class OfflineTrainer:
    def __init__(self, config: OfflineConfig, data: OfflineData, evaluator, out_dir: Path):
        # The resolved device goes into the config, so config.json records where it ran.
        device = resolve_device(config.device)
        # The scale applied is recorded beside the data it was derived from (the setting itself
        # stays as given, so that a resumed run derives it again from the same data).
        scale = resolved_reward_scale(config, data)
        self.reward_scale = float(scale["reward_scale"])
        self.config = config = config.replace(device=device, source={**config.source, **scale})
        self.data, self.evaluator = data.to(torch.device(device)), evaluator
        self.out_dir = Path(out_dir)
        torch.manual_seed(config.seed)
        self.learner = make_learner(config, data.n_agents, data.observations.shape[2],
                                    data.actions.shape[2], device)
        self.batches = torch.Generator().manual_seed(seeding.offline_batch_seed(config.seed))
        self.step_done = 0
        self.curve: list[dict[str, float]] = []

    @property
    def checkpoint_path(self) -> Path:
        return self.out_dir / "checkpoint.pt"

    def save_checkpoint(self) -> None:
        state = {"learner": self.learner.state_dict(), "batches": self.batches.get_state(),
                 "step": self.step_done, "curve": self.curve, "torch": torch.get_rng_state()}
        with atomic_file(self.checkpoint_path, "wb") as handle:
            torch.save(state, handle)

    def load_checkpoint(self) -> bool:
        if not self.checkpoint_path.exists():
            return False
        # On the CPU: the generators' states are CPU tensors; load_state_dict moves the rest.
        state = torch.load(self.checkpoint_path, weights_only=False, map_location="cpu")
        self.learner.load_state_dict(state["learner"])
        self.batches.set_state(state["batches"])
        torch.set_rng_state(state["torch"])
        self.step_done, self.curve = state["step"], state["curve"]
        return True

    def _evaluate(self, episodes: int, writer) -> dict[str, float]:
        """Evaluate the current policy: a curve row, also logged to TensorBoard."""
        scores = self.evaluator(self.learner, episodes)
        for key, value in scores.items():
            writer.add_scalar(f"eval/{key}", value, self.step_done)
        row = {"gradient_step": self.step_done, **scores}
        self.curve.append(row)
        return row

    def train(self, progress: bool = True, writer=None) -> dict[str, Any]:
        config = self.config
        self.out_dir.mkdir(parents=True, exist_ok=True)
        write_text_atomic(self.out_dir / "config.json", json.dumps(config.model_dump(), indent=2))
        if writer is None:
            from torch.utils.tensorboard import SummaryWriter

            # Resumed: TensorBoard drops what a killed run logged after its checkpoint (the
            # checkpoint's own step was logged before the checkpoint was saved).
            writer = SummaryWriter(str(self.out_dir / "tensorboard"),
                                   purge_step=self.step_done + 1 if self.step_done else None)
        with Progress(config.steps, config.algo.upper(), unit="step", enabled=progress,
                      start_at=self.step_done) as bar:
            while self.step_done < config.steps:
                batch = self.data.sample(config.batch_size, self.batches)
                if self.reward_scale != 1.0:  # Q-values of order 1 whatever the reward's units
                    batch["rewards"] = batch["rewards"] * self.reward_scale
                stats = self.learner.update(batch)
                self.step_done += 1
                bar.advance()
                if self.step_done % 100 == 0:
                    for key, value in stats.items():
                        writer.add_scalar(f"train/{key}", value, self.step_done)
                if config.eval_every and self.step_done % config.eval_every == 0 and (
                        self.step_done < config.steps):
                    self._evaluate(config.eval_episodes, writer)
                    self._write_curve()
                if self.step_done % config.checkpoint_every == 0:
                    self.save_checkpoint()
        final = self._evaluate(config.eval_episodes, writer)
        writer.close()
        self.save_checkpoint()
        self._write_curve()
        metrics = {"final_return": final["return"], "final": final,
                   "final_gradient_step": self.step_done, "eval_episodes": config.eval_episodes,
                   "curve": self.curve, "config": config.model_dump()}
        with atomic_file(self.out_dir / "learner.pt", "wb") as handle:
            torch.save(self.learner.state_dict(), handle)
        # Last: metrics.json is what makes the run look finished.
        write_text_atomic(self.out_dir / "metrics.json", json.dumps(metrics, indent=2))
        return metrics

    def _write_curve(self) -> None:
        columns = list(self.curve[0]) if self.curve else ["gradient_step", "return"]
        write_text_atomic(self.out_dir / "curve.csv", csv_text(self.curve, columns))


def build(config: OfflineConfig, out_dir: Path, *, dataset: str | None = None,
          minari_dataset: str | None = None, eval_env: str | None = None,
          scenario: str | None = None,
          scenario_config: Mapping[str, Any] | None = None) -> OfflineTrainer:
    """The trainer for a project dataset (``dataset``, evaluated in the dataset's scenario with
    its overrides, or in ``scenario``, or in the exact ``scenario_config`` a run recorded) or
    a Minari dataset (``minari_dataset`` + ``eval_env``, or the dataset's own evaluation
    env). The resolved scenario is recorded in the config's ``source``, so that a resumed run
    evaluates in the same world."""
    if (dataset is None) == (minari_dataset is None):
        raise OfflineDataError("give exactly one of --dataset FILE and --minari-dataset ID")
    if dataset is not None:
        data, metadata = project_data(Path(dataset))
        if scenario_config is not None:
            world = scenario_from_dict(scenario_config, "the run's recorded scenario")
        elif scenario is not None:
            world = load_scenario(scenario)
        else:
            world = load_scenario(metadata["scenario_name"], **metadata["scenario_overrides"])
        evaluator = NodeRepairEvaluator(world, data, config.seed)
        source = {"dataset": str(dataset), "scenario": world.name,
                  "scenario_config": world.model_dump(mode="json"),
                  "dataset_checksum": metadata.get("checksum")}
    else:
        import gymnasium as gym

        import study.world.gym_env  # noqa: F401  (registers NodeRepair-v1 for exported datasets)

        data, minari_dataset_obj = minari_data(minari_dataset)
        try:
            if eval_env is not None:
                env, env_id = gym.make(eval_env), eval_env
            else:  # the evaluation environment recorded in the dataset
                env = minari_dataset_obj.recover_environment(eval_env=True)
                env_id = env.spec.id if env.spec is not None else "(from the dataset)"
        except Exception as err:
            raise OfflineDataError(f"evaluation environment '{eval_env or minari_dataset}': "
                                   f"cannot make it: {str(err).splitlines()[0]}") from None
        evaluator = GymEvaluator(env, env_id, data, config.seed)
        source = {"minari_dataset": minari_dataset, "eval_env": env_id}
    config = config.replace(source=source)
    return OfflineTrainer(config, data, evaluator, out_dir)
