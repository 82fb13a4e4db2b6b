"""GAIL: a discriminator per AUV and independent SAC generators trained in the world.

Each AUV j has a discriminator D_j(s, a) → logit (expert = 1), trained by binary cross-entropy
on its own expert transitions (from the dataset) against its own generator transitions (from
its replay buffer):

    L_D = Σ_j  −E_expert[log σ(D_j)] − E_generator[log(1 − σ(D_j))]

The generators are the MAISAC learners (``rl.maisac``) with one change: the reward of a sampled
batch is recomputed from the current discriminator *at sample time*,
r_j(s, a) = softplus(D_j(s, a)) = −log(1 − σ(D_j(s, a))), so no stale reward is ever learned
from (the environment's reward stays in the buffer only for the record). The learning curve
still reports the true episode return, repair rate, energy, collisions and net profit.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import Field

from rl.checkpoints import CHECKPOINTS
from rl.config import (
    ConfigModel,
    ExpertConfig,
    Hidden,
    Integer,
    Number,
    check_settings,
    hidden_field,
    read_json_object,
)
from rl.device import resolve_device
from rl.maisac import MAISACTrainer
from rl.networks import BatchedMLP, StateDictMixin, agent_generators, optimiser_step
from rl.sb3_adapter import RelabelledReplayBuffer, filled_rows
from study.world import seeding
from study.world.config import load_scenario
from study.world.core import NodeRepairCore
from study.world.io import write_text_atomic


class Discriminator(StateDictMixin):
    """D_j(s, a) for every agent, batched; ``update`` is one step of L_D."""

    STATE = ("net", "optimizer")

    def __init__(self, n_agents: int, obs_dim: int, act_dim: int, hidden: tuple[int, ...],
                 seeds: list[int], learning_rate: float, device: str = "cpu",
                 gradient_penalty: float = 0.0) -> None:
        # Initialised on the CPU (the agents' generators are CPU ones), then moved.
        self.net = BatchedMLP(n_agents, [obs_dim + act_dim, *hidden, 1],
                              agent_generators(seeds)).to(device)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=learning_rate)
        self.gradient_penalty = gradient_penalty

    def logits(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, act], dim=-1)).squeeze(-1)

    def agent_reward(self, agent: int, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """softplus(D_agent(s, a)) for a batch of one agent's transitions [B, ·] → [B]."""
        x = torch.cat([obs, act], dim=-1)
        for i, layer in enumerate(self.net.layers):
            x = torch.addmm(layer.bias[agent], x, layer.weight[agent])
            if i < len(self.net.layers) - 1:
                x = torch.relu(x)
        return torch.nn.functional.softplus(x.squeeze(-1))

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        expert = self.logits(batch["expert_observations"], batch["expert_actions"])
        generated = self.logits(batch["observations"], batch["actions"])
        bce = torch.nn.functional.binary_cross_entropy_with_logits
        loss = (bce(expert, torch.ones_like(expert), reduction="none").mean(dim=1)
                + bce(generated, torch.zeros_like(generated), reduction="none").mean(dim=1)).sum()
        if self.gradient_penalty > 0:
            loss = loss + self.gradient_penalty * self._penalty(batch)
        optimiser_step(self.optimizer, loss)
        return {"discriminator_loss": loss.item() / expert.shape[0],
                "expert_accuracy": (expert > 0).float().mean().item(),
                "generator_accuracy": (generated < 0).float().mean().item()}

    def _penalty(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Σ_j E[(‖∇_x D_j(x)‖ − 1)²] at points x on the segments between expert and generator
        pairs, at the fractions ``batch["mix"]`` [N, B, 1] (Gulrajani et al. 2017; the
        discriminator of DAC, Kostrikov et al. 2019): a discriminator that cannot turn sharply
        from expert to generator keeps paying the generator for coming closer."""
        expert = torch.cat([batch["expert_observations"], batch["expert_actions"]], dim=-1)
        generated = torch.cat([batch["observations"], batch["actions"]], dim=-1)
        mix = batch["mix"]
        points = (mix * expert + (1.0 - mix) * generated).requires_grad_(True)
        (gradient,) = torch.autograd.grad(self.net(points).sum(), points, create_graph=True)
        return ((gradient.norm(dim=-1) - 1.0) ** 2).mean(dim=1).sum()


class GAILConfig(ConfigModel):
    """GAIL's discriminators, one per AUV (Ho & Ermon 2016); the SAC generators are MAISAC's
    (``ExpertConfig``)."""

    dataset: str = Field(min_length=1, description="the demonstrations: a dataset file "
                         "(python -m rl collect)")
    hidden: Hidden = hidden_field()
    learning_rate: Number = Field(3e-4, gt=0, le=1, description="the discriminators' "
                                  "learning rate")
    batch_size: Integer = Field(256, ge=1, le=65_536, description="transitions per "
                                "discriminator update, from the demonstrations and the buffers")
    update_every: Integer = Field(4, ge=1, le=1_000_000, description="batched steps between "
                                  "discriminator updates")
    gradient_penalty: Number = Field(0.0, ge=0, le=1_000, description="λ of the gradient "
                                     "penalty on the discriminator, (‖∇D‖ − 1)² between expert "
                                     "and generator inputs (DAC's 10); 0: none")


def read_gail_config(path: Path) -> GAILConfig:
    """A run's ``gail.json``, checked: ``ConfigError`` with one line naming the file and the
    setting when it is unreadable, of the wrong shape, has unknown keys or bad values."""
    return check_settings(GAILConfig, read_json_object(path, "the GAIL run's settings"),
                          str(path))


class GAILTrainer(MAISACTrainer):
    def __init__(self, config: ExpertConfig, out_dir: Path,
                 gail: GAILConfig | None = None) -> None:
        out_dir = Path(out_dir)
        saved = out_dir / "gail.json"
        if gail is None:
            if not saved.exists():
                raise FileNotFoundError(f"{out_dir}: no gail.json (which dataset?)")
            gail = read_gail_config(saved)
        self.gail = gail
        device = resolve_device(config.device)
        self._expert = {key: value.to(device)
                        for key, value in self._load_expert(Path(gail.dataset)).items()}
        n_agents, _, obs_dim = self._expert["observations"].shape
        act_dim = self._expert["actions"].shape[2]
        # Checked before MAISACTrainer.__init__, which starts the TensorBoard logs.
        scenario = load_scenario(config.scenario, **config.overrides)
        scenario_dim = NodeRepairCore(scenario, 1).layout.size
        if n_agents != scenario.n_auvs or obs_dim != scenario_dim:
            raise ValueError(f"{gail.dataset} does not match scenario '{scenario.name}': "
                             f"dataset has {n_agents} agents with {obs_dim} observations, the "
                             f"scenario {scenario.n_auvs} AUVs with {scenario_dim}")
        self.discriminator = Discriminator(n_agents, obs_dim, act_dim, gail.hidden,
                                           [seeding.discriminator_seed(config.seed, j)
                                            for j in range(n_agents)], gail.learning_rate,
                                           device, gail.gradient_penalty)
        self._disc_batches = torch.Generator().manual_seed(
            seeding.discriminator_batch_seed(config.seed))
        super().__init__(config, out_dir)  # attaches the rewards (models_ready)
        out_dir.mkdir(parents=True, exist_ok=True)
        write_text_atomic(saved, json.dumps(gail.model_dump(mode="json"), indent=2))

    @staticmethod
    def _load_expert(path: Path) -> dict[str, torch.Tensor]:
        from rl.dataset import load_dataset

        dataset = load_dataset(path)
        parts = [dataset.agent_transitions(j) for j in range(dataset.n_agents)]
        return {key: torch.as_tensor(np.stack([p[key] for p in parts]), dtype=torch.float32)
                for key in ("observations", "actions")}

    # The hooks of MAISACTrainer.

    def sac_kwargs(self, agent: int) -> dict[str, Any]:
        return {"replay_buffer_class": RelabelledReplayBuffer}

    def models_ready(self) -> None:
        """Each agent's buffer samples its rewards from its discriminator (again after a
        checkpoint's models were loaded, with fresh buffers)."""
        for j, model in enumerate(self.models):
            model.replay_buffer.reward_fn = (
                lambda obs, act, j=j: self.discriminator.agent_reward(j, obs, act))

    def after_step(self) -> None:
        steps = self.steps_done // self.config.n_worlds
        if (steps % self.gail.update_every == 0
                and self.models[0].replay_buffer.size() * self.config.n_worlds
                >= self.gail.batch_size):
            self._update_discriminator()

    def _update_discriminator(self) -> dict[str, float]:
        size = self._expert["observations"].shape[1]
        index = torch.randint(size, (self.gail.batch_size,),
                              generator=self._disc_batches).to(self.device)
        generated_obs, generated_act = [], []
        for model in self.models:
            upper = filled_rows(model.replay_buffer)
            rows = torch.randint(upper, (self.gail.batch_size,), generator=self._disc_batches)
            cols = torch.randint(model.replay_buffer.n_envs, (self.gail.batch_size,),
                                 generator=self._disc_batches)
            generated_obs.append(torch.as_tensor(
                model.replay_buffer.observations[rows.numpy(), cols.numpy()]))
            generated_act.append(torch.as_tensor(
                model.replay_buffer.actions[rows.numpy(), cols.numpy()]))
        batch = {"expert_observations": self._expert["observations"][:, index],
                 "expert_actions": self._expert["actions"][:, index],
                 "observations": torch.stack(generated_obs).float().to(self.device),
                 "actions": torch.stack(generated_act).float().to(self.device)}
        if self.discriminator.gradient_penalty > 0:  # drawn only then: other runs unchanged
            batch["mix"] = torch.rand((len(self.models), self.gail.batch_size, 1),
                                      generator=self._disc_batches).to(self.device)
        stats = self.discriminator.update(batch)
        for model in self.models:
            for key, value in stats.items():
                model.logger.record(f"gail/{key}", value)
        return stats

    def save_extra(self, folder: Path) -> None:
        torch.save({"discriminator": self.discriminator.state_dict(),
                    "batches": self._disc_batches.get_state()}, folder / CHECKPOINTS.discriminator)

    def load_extra(self, folder: Path) -> None:
        # On the CPU: the batch generator's state is a CPU tensor; load_state_dict moves the
        # weights to the discriminator's device.
        state = torch.load(folder / CHECKPOINTS.discriminator, weights_only=False,
                           map_location="cpu")
        self.discriminator.load_state_dict(state["discriminator"])
        self._disc_batches.set_state(state["batches"])
