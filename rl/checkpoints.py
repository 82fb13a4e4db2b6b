"""MAISAC's checkpoints: everything a killed run needs to continue as if never stopped.

A checkpoint ``out/checkpoints/step_{steps:010d}/`` holds each agent's model with its
optimisers (``agent{j}.zip``) and replay buffer (``agent{j}_buffer.pkl``), the worlds' state
and last observations (``worlds.npz``), torch's global generator (``torch_rng.pt``) and
``trainer.json``: the counters, the curve so far, the trainer's own random streams and NumPy's
and Python's global generators (SB3 samples its batches from NumPy's). Whatever a trainer
subclass adds comes from its ``save_extra`` hook (GAIL: ``discriminator.pt``).
``out/checkpoints/latest`` names the last complete one: a checkpoint is written to a temporary
folder and renamed into place, so it is either whole or absent. Older checkpoints keep their
models (the 'medium' policies of the dataset) but not their buffers.

``CHECKPOINTS`` (a ``CheckpointLayout``) is that layout, the one description of it that the
writer here and every reader use: ``python -m rl``'s checks before a resume, the study's
runners (``rl.contest``) and the ``replay`` dataset mixture (``rl.dataset.collection``). Its
file names never change: a run written before must still resume. The module imports torch and
SB3 only to write or restore a checkpoint, so that reading the layout costs nothing.
"""

from __future__ import annotations

import json
import random
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from study.world.io import atomic_folder, write_text_atomic

if TYPE_CHECKING:
    from study.world.core import NodeRepairCore


@dataclass(frozen=True)
class CheckpointLayout:
    """Where a MAISAC (or GAIL) run in ``out`` keeps its checkpoints, and the files of one."""

    folder_name: str = "checkpoints"
    pointer_name: str = "latest"
    worlds: str = "worlds.npz"
    torch_rng: str = "torch_rng.pt"
    cuda_rng: str = "torch_cuda_rng.pt"  # a run on a GPU only
    trainer_state: str = "trainer.json"
    discriminator: str = "discriminator.pt"  # GAIL's (its save_extra)
    # What trainer.json holds.
    trainer_keys: tuple[str, ...] = ("steps_done", "episodes_done", "curve", "seed_stream",
                                     "warmup_actions", "numpy_global", "python_random")

    # ---------------------------------------------------------------------- the run folder

    def folder(self, out: Path) -> Path:
        """``out/checkpoints``."""
        return Path(out) / self.folder_name

    def pointer(self, out: Path) -> Path:
        """``out/checkpoints/latest``: the file naming the last complete checkpoint."""
        return self.folder(out) / self.pointer_name

    def has_checkpoint(self, out: Path) -> bool:
        """Whether the run in ``out`` has written a checkpoint (and so is one to resume)."""
        return self.pointer(out).exists()

    def latest(self, out: Path) -> Path | None:
        """The last complete checkpoint of the run in ``out``, if any."""
        pointer = self.pointer(out)
        if not pointer.is_file():
            return None
        name = pointer.read_text(encoding="utf-8").strip()
        found = self.folder(out) / name
        return found if name and found.is_dir() else None

    # ---------------------------------------------------------------------- one checkpoint

    def step_name(self, steps: int) -> str:
        """The checkpoint's folder name at ``steps`` transitions: ``step_0000000160``."""
        return f"step_{steps:010d}"

    def is_step_name(self, name: str) -> bool:
        return re.fullmatch(r"step_\d{10}", name) is not None

    def model(self, checkpoint: Path, agent: int) -> Path:
        """Agent ``agent``'s SB3 model with its optimisers."""
        return checkpoint / f"agent{agent}.zip"

    def buffer(self, checkpoint: Path, agent: int) -> Path:
        """Agent ``agent``'s replay buffer (the latest checkpoint's only)."""
        return checkpoint / f"agent{agent}_buffer.pkl"

    def buffers(self, checkpoint: Path) -> list[Path]:
        """The replay buffers in ``checkpoint``, in agent order."""
        return sorted(checkpoint.glob("agent*_buffer.pkl"), key=lambda p: int(p.stem[5:-7]))

    def resumable_files(self, n_auvs: int, gail: bool = False) -> list[str]:
        """The files a checkpoint of ``n_auvs`` agents needs to resume from, but
        ``trainer.json`` and the GPU's generator (a run on a GPU only)."""
        agents = [path.name for j in range(n_auvs)
                  for path in (self.model(Path(), j), self.buffer(Path(), j))]
        return [*agents, self.worlds, self.torch_rng, *([self.discriminator] if gail else [])]


CHECKPOINTS = CheckpointLayout()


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


def save(trainer: Trainer, out: Path) -> Path:
    """A checkpoint of ``trainer`` at its current step in the run folder ``out``; it becomes
    the latest, and the older ones lose their replay buffers."""
    final = CHECKPOINTS.folder(out) / CHECKPOINTS.step_name(trainer.steps_done)
    with atomic_folder(final) as tmp:  # whole or absent, even on a full disk or Ctrl-C
        _write_checkpoint(trainer, tmp)
    write_text_atomic(CHECKPOINTS.pointer(out), final.name)
    _prune_buffers(CHECKPOINTS.folder(out), keep=final)
    return final


def _write_checkpoint(trainer: Trainer, tmp: Path) -> None:
    import torch

    from rl.expert import save_models
    from study.world.core import WorldArrays

    save_models(trainer.models, tmp)
    for j, model in enumerate(trainer.models):
        model.save_replay_buffer(CHECKPOINTS.buffer(tmp, j))
    np.savez(tmp / CHECKPOINTS.worlds, observations=trainer.observations,
             **{name: getattr(trainer.core.state, name) for name in WorldArrays._fields})
    torch.save(torch.get_rng_state(), tmp / CHECKPOINTS.torch_rng)
    if trainer.device.startswith("cuda"):  # SB3 draws its actions' noise on the device
        torch.save(torch.cuda.get_rng_state(trainer.device), tmp / CHECKPOINTS.cuda_rng)
    (tmp / CHECKPOINTS.trainer_state).write_text(json.dumps(_trainer_state(trainer)),
                                                 encoding="utf-8")
    trainer.save_extra(tmp)


def _trainer_state(trainer: Trainer) -> dict[str, Any]:
    """What trainer.json holds (``CheckpointLayout.trainer_keys``)."""
    numpy_state = np.random.get_state()
    python_state = random.getstate()
    return {
        "steps_done": trainer.steps_done,
        "episodes_done": trainer.episodes_done,
        "curve": trainer.curve,
        "seed_stream": trainer.seed_stream.bit_generator.state,
        "warmup_actions": trainer.warmup_actions.bit_generator.state,
        "numpy_global": [numpy_state[0], numpy_state[1].tolist(), *numpy_state[2:]],
        "python_random": [python_state[0], list(python_state[1]), python_state[2]],
    }


def _prune_buffers(folder: Path, keep: Path) -> None:
    for checkpoint in folder.glob("step_*"):
        if checkpoint != keep and checkpoint.is_dir() and not checkpoint.name.endswith(".tmp"):
            for buffer in CHECKPOINTS.buffers(checkpoint):
                buffer.unlink()


def restore(trainer: Trainer, checkpoint: Path) -> None:
    """Load ``checkpoint`` into ``trainer``, freshly built with the run's configuration."""
    import torch

    from rl import sb3_adapter
    from study.world.core import WorldArrays

    env = trainer.placeholder_env()
    state = json.loads((checkpoint / CHECKPOINTS.trainer_state).read_text(encoding="utf-8"))
    trainer.models = []
    for j in range(trainer.n_auvs):
        model = sb3_adapter.load_sac(CHECKPOINTS.model(checkpoint, j), env=env,
                                     custom_objects=trainer.sac_kwargs(j),
                                     device=trainer.device)
        model.load_replay_buffer(CHECKPOINTS.buffer(checkpoint, j))
        trainer.prepare_model(model, j, fresh=False, resumed_at=state["steps_done"])
        trainer.models.append(model)
    with np.load(checkpoint / CHECKPOINTS.worlds) as worlds:
        for name in WorldArrays._fields:
            getattr(trainer.core.state, name)[...] = worlds[name]
        trainer.observations = worlds["observations"].copy()
    _restore_trainer_state(trainer, state)
    trainer.models_ready()
    trainer.load_extra(checkpoint)
    # Last: loading the models above re-seeded the global generators.
    torch.set_rng_state(torch.load(checkpoint / CHECKPOINTS.torch_rng))
    cuda_rng = checkpoint / CHECKPOINTS.cuda_rng
    if trainer.device.startswith("cuda") and cuda_rng.exists():
        torch.cuda.set_rng_state(torch.load(cuda_rng), trainer.device)


def _restore_trainer_state(trainer: Trainer, state: dict[str, Any]) -> None:
    """The counters, the curve and the random streams of trainer.json, back in place."""
    trainer.steps_done = state["steps_done"]
    trainer.episodes_done = state["episodes_done"]
    trainer.curve = state["curve"]
    trainer.seed_stream.bit_generator.state = state["seed_stream"]
    trainer.warmup_actions.bit_generator.state = state["warmup_actions"]
    kind, keys, *rest = state["numpy_global"]
    np.random.set_state((kind, np.array(keys, dtype=np.uint32), *rest))
    version, internal, gauss = state["python_random"]
    random.setstate((version, tuple(internal), gauss))
