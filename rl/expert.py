"""The trained MAISAC expert: its policy, its files and fingerprints, its final evaluation.

``export_expert`` writes a run's ``expert/`` folder (the final models and ``expert.json`` with
the SHA-256 of their weights, ``sha256``, and of the zip files, ``files_sha256``) and its
``evaluation.json`` (the expert's deterministic actions on ``eval_episodes`` seeded episodes).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from rl import sb3_adapter
from rl.config import ExpertConfig
from study.world.config import ScenarioConfig
from study.world.evaluate import evaluate, mean_metrics
from study.world.io import atomic_folder, write_text_atomic
from study.world.seeding import episode_seeds


def file_sha256(paths: list[Path]) -> str:
    digest = hashlib.sha256()
    for path in paths:
        digest.update(path.read_bytes())
    return digest.hexdigest()


def weights_sha256(models: list) -> str:
    """A fingerprint of the SAC models' weights (every tensor of every policy, by name): the
    same weights give the same value, whenever and wherever they were saved. The zip files
    SB3 writes are no fingerprint: they store the time training started."""
    digest = hashlib.sha256()
    for j, model in enumerate(models):
        for name, tensor in sorted(model.policy.state_dict().items()):
            value = tensor.detach().cpu().contiguous()
            digest.update(f"{j}|{name}|{value.dtype}|{tuple(value.shape)}|".encode())
            digest.update(value.numpy().tobytes())
    return digest.hexdigest()


class ExpertPolicy:
    """The SAC actors of all AUVs as one study policy: observations [B, N, D] → actions."""

    def __init__(self, models: list, deterministic: bool = True, noise_std: float = 0.0,
                 seed: int = 0) -> None:
        self.models = models
        self.deterministic = deterministic
        self.noise_std = noise_std
        self.rng = np.random.default_rng(seed)

    def act(self, observations: np.ndarray) -> np.ndarray:
        actions = np.empty((*observations.shape[:2], self.models[0].action_space.shape[0]))
        for j, model in enumerate(self.models):
            actions[:, j] = model.predict(observations[:, j], deterministic=self.deterministic)[0]
        if self.noise_std > 0:
            actions += self.rng.normal(0.0, self.noise_std, size=actions.shape)
        return np.clip(actions, -1.0, 1.0)


def model_paths(folder: Path) -> list[Path]:
    """``agent0.zip, agent1.zip, ...`` of an expert or checkpoint folder, in agent order."""
    return sorted(Path(folder).glob("agent*.zip"), key=lambda p: int(p.stem[5:]))


def save_models(models: list, folder: Path) -> list[Path]:
    """Each agent's model as ``folder/agent{j}.zip``; the paths, in agent order."""
    paths = []
    for j, model in enumerate(models):
        model.save(folder / f"agent{j}.zip")
        paths.append(folder / f"agent{j}.zip")
    return paths


def load_models(folder: Path) -> list:
    """The SAC models ``agent0.zip, agent1.zip, ...`` of an expert or checkpoint folder."""
    paths = model_paths(folder)
    if not paths:
        raise FileNotFoundError(f"{folder}: no agent*.zip models")
    return [sb3_adapter.load_sac(path) for path in paths]


def export_expert(out_dir: Path, models: list, config: ExpertConfig, scenario: ScenarioConfig,
                  steps: int) -> Path:
    """Save ``models`` as the expert of the run in ``out_dir`` and evaluate them
    deterministically; the folder appears whole (written aside, then renamed)."""
    expert_dir = out_dir / "expert"
    with atomic_folder(expert_dir) as tmp:
        paths = save_models(models, tmp)
        seeds = episode_seeds(config.seed, config.eval_episodes, "validation")
        episodes = evaluate(scenario, ExpertPolicy(models), seeds)
        evaluation = {"episode_seeds": seeds, "episodes": episodes,
                      "mean": mean_metrics(episodes)}
        info = {"sha256": weights_sha256(models), "files_sha256": file_sha256(paths),
                "steps": steps, "scenario": config.scenario, "overrides": config.overrides,
                "n_auvs": scenario.n_auvs, "evaluation_mean": evaluation["mean"]}
        (tmp / "expert.json").write_text(json.dumps(info, indent=2), encoding="utf-8")
    write_text_atomic(out_dir / "evaluation.json", json.dumps(evaluation, indent=2))
    return expert_dir
