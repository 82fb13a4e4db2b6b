"""IQL: implicit Q-learning for each AUV, trained from the dataset alone (Kostrikov, Nair &
Levine, "Offline Reinforcement Learning with Implicit Q-Learning", ICLR 2022).

IQL never evaluates an action that is not in the dataset: the value V(s) is an upper expectile
of the target critics' Q(s, a_D) over the dataset's actions (an in-sample estimate of
max_a Q(s, a) over the actions the data support), the critics regress onto r + γV(s'), and the
policy is extracted by advantage-weighted regression onto the dataset's actions.

Decentralised like ``rl.maicql``: agent j learns from its own observations, actions and
rewards; all agents' networks are batched (``rl.networks``, [N, B, ·] tensors), every loss is
the *sum* over agents of each agent's mean loss, so agent j's gradient is its own whatever N
is, and Adam is element-wise, so N batched agents equal N single-agent learners with the same
seeds and batches (tested). The update draws no random numbers.

The update (τ: the expectile; ρ: the soft target rate, ``tau``; Q̄: the target critics):

    L_V   = mean L₂^τ(min_k Q̄_k(s, a) − V(s)),     L₂^τ(u) = |τ − 1(u < 0)|·u²
    L_Q   = Σ_k mean (r + γ (1 − d) V(s') − Q_k(s, a))²
    L_π   = mean min(exp(β·(min_k Q̄_k(s, a) − V(s))), w_max) · ‖tanh μ(s) − a‖²
    Q̄_k  ← Q̄_k + ρ (Q_k − Q̄_k)

with (s, a, r, s', d) from the dataset. As in CORL's implementation, V(s') in L_Q and
V(s), min_k Q̄_k(s, a) in the advantage of L_π are those *before* this step's updates, so the
three losses depend on the step's starting weights alone and are each minimised by one Adam
step of their own network (one backward pass for all three; each loss reaches only its own
network's weights), then the target critics move.

L_π is advantage-weighted regression (AWR) with a Gaussian policy of fixed variance, which is
advantage-weighted behaviour cloning of the deterministic policy tanh μ(s) — CORL's
deterministic-policy option. With β = 0 every weight is 1 and L_π is exactly the loss of
``rl.bc``: IQL differs from the project's BC by the weights alone (tested).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from pydantic import Field

from rl.config import CriticConfig, Number, Precision, precision_field
from rl.networks import (
    BatchedMLP,
    StateDictMixin,
    actor_and_twin_critics,
    bf16_autocast,
    warn_if_bf16_is_emulated,
)


class IQLConfig(CriticConfig):
    """Defaults: the IQL paper's MuJoCo locomotion settings, as CORL and d3rlpy take them
    (docs/model.md); ``tau`` is the soft target rate ρ."""

    value_lr: Number = Field(3e-4, gt=0, description="the value's learning rate")
    actor_lr: Number = Field(3e-4, gt=0, description="the policy's learning rate")
    expectile: Number = Field(0.7, gt=0, lt=1, description="τ, the expectile of the value "
                              "loss L₂^τ (0.5: V is the mean; towards 1: the maximum)")
    temperature: Number = Field(3.0, ge=0, description="β, the inverse temperature of the "
                                "advantage weights exp(β·A) (0: behaviour cloning)")
    max_weight: Number = Field(100.0, gt=0, description="w_max, the clip of exp(β·A) "
                               "(CORL's EXP_ADV_MAX)")
    precision: Precision = precision_field()


def expectile_loss(u: torch.Tensor, expectile: float) -> torch.Tensor:
    """L₂^τ(u) = |τ − 1(u < 0)|·u², element-wise."""
    return torch.where(u < 0, 1.0 - expectile, expectile) * u.square()


def advantage_weights(advantage: torch.Tensor, temperature: float,
                      max_weight: float) -> torch.Tensor:
    """min(exp(β·A), w_max), element-wise (exp may overflow to inf; the clip catches it)."""
    return torch.exp(temperature * advantage).clamp_(max=max_weight)


class IQL(StateDictMixin):
    STATE = ("actor", "critic", "critic_target", "value", "actor_optimizer",
             "critic_optimizer", "value_optimizer")

    def __init__(self, n_agents: int, obs_dim: int, act_dim: int, seeds: Sequence[int],
                 config: IQLConfig | None = None, device: str | torch.device = "cpu") -> None:
        self.config = config = config or IQLConfig()
        self.n_agents, self.obs_dim, self.act_dim = n_agents, obs_dim, act_dim
        self.device = torch.device(device)
        warn_if_bf16_is_emulated(self.device, config.precision)
        self.actor, self.critic, self.critic_target, init = actor_and_twin_critics(
            n_agents, obs_dim, act_dim, config.hidden, seeds, self.device)
        self.value = BatchedMLP(n_agents, [obs_dim, *config.hidden, 1], init).to(self.device)
        # The actor's log-std head is never used (the policy is tanh μ(s)); Adam skips it.
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=config.actor_lr,
                                                fused=True)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(),
                                                 lr=config.critic_lr, fused=True)
        self.value_optimizer = torch.optim.Adam(self.value.parameters(), lr=config.value_lr,
                                                fused=True)
        self._target_params = list(self.critic_target.parameters())
        self._critic_params = list(self.critic.parameters())
        self._optimizers = (self.value_optimizer, self.critic_optimizer, self.actor_optimizer)

    # ---------------------------------------------------------------------------- update

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """One gradient step of every agent. ``batch``: observations, actions, rewards,
        next_observations, terminals — each [N, B, ·] (rewards and terminals [N, B])."""
        cfg = self.config
        obs, act = batch["observations"], batch["actions"]
        reward, done, next_obs = batch["rewards"], batch["terminals"], batch["next_observations"]

        # One autocast region: each weight is cast to bf16 once. V is first used with
        # gradients, so that the cast it caches carries them (a cast cached under no_grad
        # would not); the target critics are separate weights without gradients.
        with bf16_autocast(self.device, cfg.precision == "bf16"):
            v = self.value(obs).squeeze(-1).float()  # [N, B]
            with torch.no_grad():
                q_target = torch.min(*self.critic_target(obs, act)).float()
                next_v = self.value(next_obs).squeeze(-1).float()
                y = reward + cfg.gamma * (1.0 - done) * next_v
            q1, q2 = (q.float() for q in self.critic(obs, act))
            cloned = self.actor.deterministic(obs).float()

        u = q_target - v
        value_loss = expectile_loss(u, cfg.expectile).mean(dim=1)  # [N]
        critic_loss = ((q1 - y).square().mean(dim=1) + (q2 - y).square().mean(dim=1))
        advantage = u.detach()
        weights = advantage_weights(advantage, cfg.temperature, cfg.max_weight)
        actor_loss = (weights * (cloned - act).square().sum(-1)).mean(dim=1)

        # Each loss reaches only its own network's weights: one backward pass for all three
        # is the three separate ones.
        for optimizer in self._optimizers:
            optimizer.zero_grad(set_to_none=True)
        (value_loss.sum() + critic_loss.sum() + actor_loss.sum()).backward()
        for optimizer in self._optimizers:
            optimizer.step()

        # Q̄ ← Q̄ + ρ (Q − Q̄), all weights in one call.
        with torch.no_grad():
            torch._foreach_lerp_(self._target_params, self._critic_params, cfg.tau)

        losses = torch.stack([value_loss.mean(), critic_loss.mean(), actor_loss.mean(),
                              q1.mean(), v.mean(), advantage.mean(), weights.mean()]).tolist()
        return dict(zip(("value_loss", "critic_loss", "actor_loss", "q_data", "value",
                         "advantage", "weight"), losses, strict=True))

    # ---------------------------------------------------------------------------- policy

    @torch.no_grad()
    def act(self, observations: torch.Tensor) -> torch.Tensor:
        """Deterministic actions [N, B, A] for observations [N, B, D]."""
        return self.actor.deterministic(observations)
