"""MAICQL: conservative Q-learning for each AUV, trained from the dataset alone (Eqs. 20-24).

Decentralised training: agent j learns from its own observations, actions and rewards only.
All agents' networks are batched (``rl.networks``): a batch is a dict of tensors shaped
[N, B, ·], and the loss is the *sum* of the agents' mean losses, so agent j's gradient is the
gradient of its own loss whatever N is; Adam is element-wise, so one Adam over the stacked
weights equals N Adams. Every random draw of agent j (policy noise, uniform actions) comes from
agent j's own generator. Hence N batched agents equal N single-agent learners with the same
seeds and batches (tested).

The update, next to the paper (its α in Eqs. 20-21 is the conservative weight, read as CQL's
α; the entropy temperature is a separate, learned α_ent, as in CQL and SAC):

    y      = r + γ (1 − d) (min_k Q̄_k(s', a') − α_ent log π(a'|s')),   a' ~ π(·|s')
    L_Q_k  = α_cql (logsumexp_a Q_k(s, a) − Q_k(s, a_D))  +  ½ (Q_k(s, a_D) − y)²     (20, 21)
             (Lagrangian variant: α_cql·α'·(gap_k − τ), with α' ≥ 0 ascending on the same)
    Q̄_k   ← τ Q_k + (1 − τ) Q̄_k                                                    (22, 23)
    L_π    = α_ent log π(a|s) − min_k Q_k(s, a),   a ~ π(·|s)                         (24)
             + w_bc · mean|Q| · ‖tanh μ(s) − a_D‖²   (a cloning term; w_bc = 0: Eq. 24 alone)
    L_α    = −log α_ent · (log π(a|s) + target entropy)

logsumexp over actions is estimated by importance sampling (CQL(H)): K uniform actions with
density 2^−|A| and K policy actions at s and at s', each weighted by its own density.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from pydantic import Field

from rl.config import CriticConfig, Integer, Number, Precision, precision_field
from rl.networks import (
    StateDictMixin,
    actor_and_twin_critics,
    bf16_autocast,
    draws_on,
    optimiser_step,
    warn_if_bf16_is_emulated,
)


class MAICQLConfig(CriticConfig):
    """Defaults: the CQL reference settings of CORL and d3rlpy (docs/model.md); ``tau`` is the
    τ of Eqs. 22-23."""

    actor_lr: Number = Field(1e-4, gt=0, description="the policy's learning rate")
    alpha_lr: Number = Field(3e-4, gt=0, description="the entropy temperature's learning rate")
    cql_weight: Number = Field(5.0, ge=0, description="the conservative weight α of Eqs. 20-21 "
                               "(fixed, or scaled by a learned α' with cql_target_gap)")
    # CQL's Lagrangian variant (Kumar et al. 2020, "Conservative Q-Learning for Offline
    # Reinforcement Learning"; CORL's cql_lagrange with cql_target_action_gap).
    cql_target_gap: Number | None = Field(
        None, description="CQL's Lagrangian variant: the conservative gap τ that a learned "
        "α' >= 0, rising while the gap exceeds τ and falling while it is below, steers the "
        "penalty towards (none: α fixed)")
    # TD3+BC's form (Fujimoto & Gu 2021, "A Minimalist Approach to Offline Reinforcement
    # Learning": w = 0.4 is its α = 2.5). Without it, on noisy expert data a third of the
    # episodes failed outright (docs/model.md).
    bc_weight: Number = Field(0.4, ge=0, description="a behaviour-cloning term "
                              "w·mean|Q|·‖tanh μ(s) − a_D‖² in the policy loss (0: the "
                              "paper's Eq. 24 alone)")
    n_action_samples: Integer = Field(10, ge=1, le=1_000, description="K, the actions "
                                      "sampled per state (uniform and from the policy) to "
                                      "estimate logsumexp_a Q(s, a)")
    initial_alpha: Number = Field(1.0, gt=0, description="the entropy temperature's start")
    precision: Precision = precision_field()


class MAICQL(StateDictMixin):
    STATE = ("actor", "critic", "critic_target", "log_alpha", "actor_optimizer",
             "critic_optimizer", "alpha_optimizer", "log_alpha_prime", "alpha_prime_optimizer",
             "generators")
    # Checkpoints from before the Lagrangian variant lack its α' and α' optimiser.
    OPTIONAL_STATE = frozenset({"log_alpha_prime", "alpha_prime_optimizer"})

    def __init__(self, n_agents: int, obs_dim: int, act_dim: int, seeds: Sequence[int],
                 config: MAICQLConfig | None = None, device: str | torch.device = "cpu") -> None:
        self.config = config = config or MAICQLConfig()
        self.n_agents, self.obs_dim, self.act_dim = n_agents, obs_dim, act_dim
        self.device = torch.device(device)
        warn_if_bf16_is_emulated(self.device, config.precision)
        self.actor, self.critic, self.critic_target, init = actor_and_twin_critics(
            n_agents, obs_dim, act_dim, config.hidden, seeds, self.device)
        self.log_alpha = torch.full((n_agents, 1), math.log(config.initial_alpha),
                                    requires_grad=True, device=self.device)
        self.target_entropy = -float(act_dim)
        # fused: one kernel per step for all of an optimiser's weights (0.12 ms, not 0.40)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=config.actor_lr,
                                                fused=True)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(),
                                                 lr=config.critic_lr, fused=True)
        self.alpha_optimizer = torch.optim.Adam([self.log_alpha], lr=config.alpha_lr, fused=True)
        # α' of the Lagrangian variant (unused with a fixed conservative weight).
        self.log_alpha_prime = torch.zeros(n_agents, requires_grad=True, device=self.device)
        self.alpha_prime_optimizer = torch.optim.Adam([self.log_alpha_prime],
                                                      lr=config.critic_lr, fused=True)
        # Each agent's own stream for the noise of its samples (after initialisation).
        self.generators = init

    # ---------------------------------------------------------------------------- sampling

    def _normal(self, *shape: int) -> torch.Tensor:
        """Standard-normal draws [N, *shape], agent j's from agent j's generator."""
        return draws_on(self.device, *(torch.randn(*shape, generator=g) for g in self.generators))

    def _uniform(self, *shape: int) -> torch.Tensor:
        return draws_on(self.device,
                        *(torch.rand(*shape, generator=g) * 2 - 1 for g in self.generators))

    def _sample_repeated(self, obs: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
        """K policy samples per state: actions [N, B·K, A], log π [N, B·K]."""
        return self.actor.sample_many(obs, self._normal(obs.shape[1] * k, self.act_dim))

    # ---------------------------------------------------------------------------- update

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """One gradient step of every agent. ``batch``: observations, actions, rewards,
        next_observations, terminals — each [N, B, ·] (rewards and terminals [N, B]).

        In this order (the order of the draws from each agent's generator): the critics, on
        Eqs. 20-21's loss (the Lagrangian variant's α' first); the policy, on Eq. 24's loss
        with the cloning term; the entropy temperature; the target critics (Eqs. 22-23)."""
        obs, act = batch["observations"], batch["actions"]
        n = obs.shape[0]
        alpha = self.log_alpha.exp().detach()  # [N, 1]
        critic_loss, bellman, gap_sum, q_data = self._critic_loss(batch, alpha)
        optimiser_step(self.critic_optimizer, critic_loss)

        # The critics are held fixed for the policy, so no gradient of their weights is
        # computed (≈ 1% of a step's FLOPs).
        self.critic.requires_grad_(False)
        actor_loss, logp = self._policy_loss(obs, act, alpha)
        optimiser_step(self.actor_optimizer, actor_loss)
        self.critic.requires_grad_(True)

        optimiser_step(self.alpha_optimizer, self._temperature_loss(logp))
        self._update_targets()
        return {
            "critic_loss": critic_loss.item() / n,
            "bellman_loss": bellman.mean().item(),
            "conservative_gap": (gap_sum / 2).mean().item(),
            "actor_loss": actor_loss.item() / n,
            "alpha": alpha.mean().item(),
            "alpha_prime": self.log_alpha_prime.exp().mean().item(),
            "q_data": q_data.mean().item(),
        }

    def _autocast(self) -> torch.autocast:
        return bf16_autocast(self.device, self.config.precision == "bf16")

    def _critic_loss(self, batch: dict[str, torch.Tensor], alpha: torch.Tensor,
                     ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Eqs. 20-21 for both critics, summed over the agents of their per-agent means:
        ½ (Q_k(s, a_D) − y)² plus the conservative term. Also the Bellman part [N], the sum of
        the two critics' gaps [N] and Q_1(s, a_D) [N, B], for the statistics."""
        obs, act = batch["observations"], batch["actions"]
        # One autocast region per optimiser step: within it each weight is cast to bf16 once
        # (autocast caches the casts of leaf parameters) however often it is used. A cast
        # cached under no_grad carries no gradient, so in the critic region the critics are
        # first used with gradients (the target uses their copies).
        with self._autocast():
            y = self._bellman_target(batch, alpha)
            q1, q2 = (q.float() for q in self.critic(obs, act))
            bellman = 0.5 * ((q1 - y) ** 2).mean(dim=1) + 0.5 * ((q2 - y) ** 2).mean(dim=1)
            gaps = self._conservative_gaps(obs, batch["next_observations"], q1, q2)
        gap_sum = gaps[0] + gaps[1]
        return (bellman + self._conservative_penalty(gap_sum)).sum(), bellman, gap_sum, q1

    @torch.no_grad()
    def _bellman_target(self, batch: dict[str, torch.Tensor],
                        alpha: torch.Tensor) -> torch.Tensor:
        """y = r + γ (1 − d) (min_k Q̄_k(s', a') − α_ent log π(a'|s')), a' ~ π(·|s'): the
        target of Eq. 20's Bellman error, [N, B]."""
        next_obs = batch["next_observations"]
        next_act, next_logp = self.actor.sample(next_obs,
                                                self._normal(next_obs.shape[1], self.act_dim))
        target_q = torch.min(*self.critic_target(next_obs, next_act))
        soft_q = target_q - alpha * next_logp
        return (batch["rewards"] + self.config.gamma * (1.0 - batch["terminals"])
                * soft_q).float()

    def _conservative_gaps(self, obs: torch.Tensor, next_obs: torch.Tensor, q1: torch.Tensor,
                           q2: torch.Tensor) -> list[torch.Tensor]:
        """Eq. 21's gap of each critic, logsumexp_a Q_k(s, a) − Q_k(s, a_D), averaged over the
        batch ([N] each). logsumexp by importance sampling (CQL(H)): K uniform actions of
        density 2^−|A| and K policy actions at s and at s', each weighted by its density."""
        n, b = obs.shape[:2]
        k = self.config.n_action_samples
        obs_k = obs.repeat_interleave(k, dim=1)
        uniform = self._uniform(b * k, self.act_dim)
        uniform_logp = self.act_dim * math.log(0.5)
        with torch.no_grad():
            pi_act, pi_logp = self._sample_repeated(obs, k)
            next_pi_act, next_pi_logp = self._sample_repeated(next_obs, k)
        candidates: tuple[list[torch.Tensor], list[torch.Tensor]] = ([], [])
        for actions, log_density in ((uniform, uniform_logp), (pi_act, pi_logp.float()),
                                     (next_pi_act, next_pi_logp.float())):
            for critic_index, q in enumerate(self.critic(obs_k, actions)):
                candidates[critic_index].append((q.float() - log_density).view(n, b, k))
        return [(torch.logsumexp(torch.cat(c, dim=2), dim=2) - q_data).mean(dim=1)
                for c, q_data in zip(candidates, (q1, q2), strict=True)]

    def _conservative_penalty(self, gap_sum: torch.Tensor) -> torch.Tensor:
        """The conservative term of Eqs. 20-21 for each agent, [N]: α·(gap_1 + gap_2), or in
        the Lagrangian variant α'·α·(gap_1 + gap_2 − 2τ), the critics seeing α' as a
        constant (which then takes its step)."""
        cfg = self.config
        if cfg.cql_target_gap is None:
            return cfg.cql_weight * gap_sum
        target = 2.0 * cfg.cql_target_gap
        alpha_prime = self.log_alpha_prime.exp().clamp(max=1e6)
        penalty = alpha_prime.detach() * cfg.cql_weight * (gap_sum - target)
        self._update_alpha_prime(alpha_prime, gap_sum.detach() - target)
        return penalty

    def _update_alpha_prime(self, alpha_prime: torch.Tensor, excess: torch.Tensor) -> None:
        """The Lagrangian variant's min_Q max_{α' ≥ 0} α'·α·(gap − τ): one step of gradient
        ascent of α' on the same term, the gaps held fixed (``excess``: gap − τ, [N])."""
        optimiser_step(self.alpha_prime_optimizer,
              -0.5 * (alpha_prime * self.config.cql_weight * excess).sum())

    def _policy_loss(self, obs: torch.Tensor, act: torch.Tensor,
                     alpha: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Eq. 24, α_ent log π(a|s) − min_k Q_k(s, a) with a ~ π(·|s), plus the cloning term
        w_bc·mean|Q|·‖tanh μ(s) − a_D‖² (none with w_bc = 0): summed over the agents, and
        log π(a|s) [N, B] for the entropy temperature."""
        bc_weight = self.config.bc_weight
        with self._autocast():
            new_act, logp = self.actor.sample(obs, self._normal(obs.shape[1], self.act_dim))
            q_new = torch.min(*self.critic(obs, new_act))
        logp, q_new = logp.float(), q_new.float()
        per_agent = (alpha * logp - q_new).mean(dim=1)
        if bc_weight > 0:
            with self._autocast():
                cloned = self.actor.deterministic(obs).float()
            imitation = ((cloned - act) ** 2).sum(-1).mean(dim=1)
            per_agent = per_agent + bc_weight * q_new.abs().mean(dim=1).detach() * imitation
        return per_agent.sum(), logp

    def _temperature_loss(self, logp: torch.Tensor) -> torch.Tensor:
        """L_α = −log α_ent · (log π(a|s) + target entropy), towards the entropy −|A|."""
        return -(self.log_alpha * (logp.detach() + self.target_entropy)).mean(dim=1).sum()

    @torch.no_grad()
    def _update_targets(self) -> None:
        """Eqs. 22-23: Q̄ ← Q̄ + τ (Q − Q̄), all weights in one call."""
        torch._foreach_lerp_(list(self.critic_target.parameters()),
                             list(self.critic.parameters()), self.config.tau)

    # ---------------------------------------------------------------------------- policy

    @torch.no_grad()
    def act(self, observations: torch.Tensor) -> torch.Tensor:
        """Deterministic actions [N, B, A] for observations [N, B, D]."""
        return self.actor.deterministic(observations)
