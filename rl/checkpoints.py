"""MAISAC's checkpoints: everything a killed run needs to continue as if never stopped.

A checkpoint ``out/checkpoints/step_{steps:010d}/`` holds each agent's model with its
optimisers (``agent{j}.zip``) and replay buffer (``agent{j}_buffer.pkl``), the worlds' state
and last observations (``worlds.npz``), torch's global generator (``torch_rng.pt``) and
``trainer.json``: the counters, the curve so far, the trainer's own random streams and NumPy's
and Python's global generators (SB3 samples its batches from NumPy's). Whatever a trainer
subclass adds comes from its ``save_extra`` hook. ``out/checkpoints/latest`` names the last
complete one: a checkpoint is written to a temporary folder and renamed into place, so it is
either whole or absent. Older checkpoints keep their models (the 'medium' policies of the
dataset) but not their buffers.
"""

from __future__ import annotations

import json
import random
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from rl import sb3_adapter
from rl.expert import save_models
from study.world.core import NodeRepairCore, WorldArrays
from study.world.io import atomic_folder, write_text_atomic


class Trainer(Protocol):
    """What a checkpoint holds of a trainer (``rl.maisac.MAISACTrainer``) and its hooks."""

    models: list
    core: NodeRepairCore
    observations: np.ndarray
    n_auvs: int
    device: str  # resolved (rl.device)
    steps_done: int
    episodes_done: int
    curve: list[dict[str, float]]
    seed_stream: np.random.Generator
    warmup_actions: np.random.Generator

    def placeholder_env(self) -> Any: ...

    def sac_kwargs(self, agent: int) -> dict[str, Any]: ...

    def prepare_model(self, model: Any, agent: int, fresh: bool,
                      resumed_at: int | None = None) -> None: ...

    def models_ready(self) -> None: ...

    def save_extra(self, folder: Path) -> None: ...

    def load_extra(self, folder: Path) -> None: ...


def step_name(steps: int) -> str:
    return f"step_{steps:010d}"

CUDA_RNG_FILE = "torch_cuda_rng.pt"  # a run on a GPU only


def latest(folder: Path) -> Path | None:
    """The last complete checkpoint under ``folder`` (``folder/latest``), if any."""
    pointer = folder / "latest"
    if not pointer.exists():
        return None
    found = folder / pointer.read_text(encoding="utf-8").strip()
    return found if found.is_dir() else None


def save(trainer: Trainer, folder: Path) -> Path:
    """A checkpoint of ``trainer`` at its current step under ``folder``; it becomes the latest,
    and the older ones lose their replay buffers."""
    final = folder / step_name(trainer.steps_done)
    with atomic_folder(final) as tmp:  # whole or absent, even on a full disk or Ctrl-C
        _write_checkpoint(trainer, tmp)
    write_text_atomic(folder / "latest", final.name)
    _prune_buffers(folder, keep=final)
    return final


def _write_checkpoint(trainer: Trainer, tmp: Path) -> None:
    save_models(trainer.models, tmp)
    for j, model in enumerate(trainer.models):
        model.save_replay_buffer(tmp / f"agent{j}_buffer.pkl")
    np.savez(tmp / "worlds.npz", observations=trainer.observations,
             **{name: getattr(trainer.core.state, name) for name in WorldArrays._fields})
    torch.save(torch.get_rng_state(), tmp / "torch_rng.pt")
    if trainer.device.startswith("cuda"):  # SB3 draws its actions' noise on the device
        torch.save(torch.cuda.get_rng_state(trainer.device), tmp / CUDA_RNG_FILE)
    numpy_state = np.random.get_state()
    python_state = random.getstate()
    trainer_state = {
        "steps_done": trainer.steps_done,
        "episodes_done": trainer.episodes_done,
        "curve": trainer.curve,
        "seed_stream": trainer.seed_stream.bit_generator.state,
        "warmup_actions": trainer.warmup_actions.bit_generator.state,
        "numpy_global": [numpy_state[0], numpy_state[1].tolist(), *numpy_state[2:]],
        "python_random": [python_state[0], list(python_state[1]), python_state[2]],
    }
    (tmp / "trainer.json").write_text(json.dumps(trainer_state), encoding="utf-8")
    trainer.save_extra(tmp)


def _prune_buffers(folder: Path, keep: Path) -> None:
    for checkpoint in folder.glob("step_*"):
        if checkpoint != keep and checkpoint.is_dir() and not checkpoint.name.endswith(".tmp"):
            for buffer in checkpoint.glob("agent*_buffer.pkl"):
                buffer.unlink()


def restore(trainer: Trainer, checkpoint: Path) -> None:
    """Load ``checkpoint`` into ``trainer``, freshly built with the run's configuration."""
    env = trainer.placeholder_env()
    state = json.loads((checkpoint / "trainer.json").read_text(encoding="utf-8"))
    trainer.models = []
    for j in range(trainer.n_auvs):
        model = sb3_adapter.load_sac(checkpoint / f"agent{j}.zip", env=env,
                                     custom_objects=trainer.sac_kwargs(j),
                                     device=trainer.device)
        model.load_replay_buffer(checkpoint / f"agent{j}_buffer.pkl")
        trainer.prepare_model(model, j, fresh=False, resumed_at=state["steps_done"])
        trainer.models.append(model)
    with np.load(checkpoint / "worlds.npz") as worlds:
        for name in WorldArrays._fields:
            getattr(trainer.core.state, name)[...] = worlds[name]
        trainer.observations = worlds["observations"].copy()
    trainer.steps_done = state["steps_done"]
    trainer.episodes_done = state["episodes_done"]
    trainer.curve = state["curve"]
    trainer.seed_stream.bit_generator.state = state["seed_stream"]
    trainer.warmup_actions.bit_generator.state = state["warmup_actions"]
    kind, keys, *rest = state["numpy_global"]
    np.random.set_state((kind, np.array(keys, dtype=np.uint32), *rest))
    version, internal, gauss = state["python_random"]
    random.setstate((version, tuple(internal), gauss))
    trainer.models_ready()
    trainer.load_extra(checkpoint)
    # Last: loading the models above re-seeded the global generators.
    torch.set_rng_state(torch.load(checkpoint / "torch_rng.pt"))
    if trainer.device.startswith("cuda") and (checkpoint / CUDA_RNG_FILE).exists():
        torch.cuda.set_rng_state(torch.load(checkpoint / CUDA_RNG_FILE), trainer.device)
