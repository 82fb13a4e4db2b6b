"""Behaviour cloning: each agent regresses its own dataset actions, all agents batched.

    L_BC = Σ_j  mean_{(s, a) ∈ D_j} w(a)·‖tanh(μ_j(s)) − a‖²

The policy is the deterministic mean of the same tanh-Gaussian actor as MAICQL's, so the two
differ only in how they learn. Same interface as ``rl.maicql.MAICQL``.

w(a) is 1, or under score assignment (environment v5) ``decision_weight`` for an action whose
scores rank a candidate other than row 0 (the AUV's current target, or the nearest open node
when it has none) first: a change of target. The LNS plan changes targets on about 2% of its
steps, and those steps carry the order of its route (docs/experiment-log.md, "Where the
learners leave the plan").
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from pydantic import Field

from rl.config import ConfigModel, Hidden, Number, hidden_field
from rl.networks import StateDictMixin, TanhGaussianActor, agent_generators, optimiser_step
from study.world.core import MOTION_SIZE


class BCConfig(ConfigModel):
    hidden: Hidden = hidden_field()
    learning_rate: Number = Field(3e-4, gt=0, description="Adam's learning rate (CORL's BC)")
    decision_weight: Number = Field(
        1.0, ge=1, le=1_000, description="the weight of a transition whose recorded scores "
        "rank a candidate other than row 0 first (a change of target, under score "
        "assignment); 1: every transition alike")


class BC(StateDictMixin):
    STATE = ("actor", "optimizer")

    def __init__(self, n_agents: int, obs_dim: int, act_dim: int, seeds: Sequence[int],
                 config: BCConfig | None = None, device: str | torch.device = "cpu") -> None:
        self.config = config = config or BCConfig()
        self.n_agents = n_agents
        self.device = torch.device(device)
        self.actor = TanhGaussianActor(n_agents, obs_dim, act_dim, config.hidden,
                                       agent_generators(seeds)).to(self.device)
        self.optimizer = torch.optim.Adam(self.actor.parameters(), lr=config.learning_rate)

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        predicted = self.actor.deterministic(batch["observations"])
        actions = batch["actions"]
        squared = ((predicted - actions) ** 2).sum(-1)  # [N, B]
        if self.config.decision_weight != 1.0 and actions.shape[-1] > MOTION_SIZE:
            changes = actions[..., MOTION_SIZE:].argmax(dim=-1) != 0
            squared = torch.where(changes, self.config.decision_weight, 1.0) * squared
        loss = squared.mean(dim=1).sum()
        optimiser_step(self.optimizer, loss)
        return {"bc_loss": loss.item() / self.n_agents}

    @torch.no_grad()
    def act(self, observations: torch.Tensor) -> torch.Tensor:
        return self.actor.deterministic(observations)
