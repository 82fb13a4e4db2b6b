"""The offline learners' losses (MAICQL Eqs. 20-24, IQL, GAIL's discriminator) on tiny batches,
against the same formulas worked out here in float64, agent by agent and sample by sample.

The networks are the learners' own (a forward pass is not what is under test); every loss,
target, weight, statistic and gradient is recomputed here from their outputs. Two agents that
differ (weights, temperatures, batches) and a batch size other than the agent count make a
mean over the wrong axis, a swapped critic or a factor N show.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch
from scipy.special import logsumexp

import rl.maicql
from rl.bc import BC, BCConfig
from rl.gail import Discriminator
from rl.iql import IQL, IQLConfig, expectile_loss
from rl.maicql import MAICQL, MAICQLConfig

N, B, OBS, ACT, K = 2, 5, 4, 3, 2  # agents, batch, observation and action sizes, samples


def tiny_batch(seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "observations": torch.randn(N, B, OBS, generator=g),
        "actions": torch.rand(N, B, ACT, generator=g) * 2 - 1,
        "rewards": torch.randn(N, B, generator=g),
        "next_observations": torch.randn(N, B, OBS, generator=g),
        "terminals": torch.tensor([[0.0, 1.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0, 0.0]]),
    }


def f64(tensor: torch.Tensor) -> np.ndarray:
    return tensor.detach().double().numpy()


def copies(generators: list[torch.Generator]) -> list[torch.Generator]:
    """Generators that will draw what ``generators`` draw next."""
    out = []
    for generator in generators:
        twin = torch.Generator()
        twin.set_state(generator.get_state())
        out.append(twin)
    return out


def maicql(**settings) -> MAICQL:
    config = MAICQLConfig(hidden=(8, 8), n_action_samples=K, gamma=0.9, **settings)
    return MAICQL(N, OBS, ACT, [3, 4], config)


# ------------------------------------------------------------------------------ MAICQL


def test_maicql_bellman_loss_is_half_each_critics_mean_squared_error_plus_the_gaps():
    """Eqs. 20-21 with y and the gaps given: per agent ½·mean(Q₁ − y)² + ½·mean(Q₂ − y)² +
    α_cql·(gap₁ + gap₂), summed over the agents; the Bellman part and gap sum per agent."""
    model, batch = maicql(cql_weight=3.0), tiny_batch()
    y = torch.randn(N, B, generator=torch.Generator().manual_seed(5))
    gaps = [torch.tensor([0.3, -0.7]), torch.tensor([1.1, 0.4])]
    model._bellman_target = lambda batch, alpha: y
    model._conservative_gaps = lambda *args: gaps
    loss, bellman, gap_sum, q_data = model._critic_loss(batch, torch.ones(N, 1))

    q1, q2 = (f64(q) for q in model.critic(batch["observations"], batch["actions"]))
    target = f64(y)
    expected_bellman = [0.5 * np.mean((q1[j] - target[j]) ** 2)
                        + 0.5 * np.mean((q2[j] - target[j]) ** 2) for j in range(N)]
    expected_gaps = [0.3 + 1.1, -0.7 + 0.4]
    assert bellman.shape == (N,) and gap_sum.shape == (N,)
    assert f64(bellman) == pytest.approx(expected_bellman, rel=1e-6)
    assert f64(gap_sum) == pytest.approx(expected_gaps, rel=1e-6)
    assert loss.item() == pytest.approx(sum(expected_bellman) + 3.0 * sum(expected_gaps),
                                        rel=1e-6)
    assert f64(q_data) == pytest.approx(q1, rel=1e-6)


def test_maicql_conservative_gaps_are_importance_weighted_logsumexp_minus_the_data_q():
    """Eq. 21's gap of each critic: logsumexp over K uniform actions (density 2^−|A|), K policy
    actions at s and K at s' (each less its log-density), minus Q_k(s, a_D), averaged over the
    batch; the draws are each agent's own, uniform first, then s's policy noise, then s'."""
    model, batch = maicql(), tiny_batch(1)
    obs, next_obs = batch["observations"], batch["next_observations"]
    q1, q2 = model.critic(obs, batch["actions"])
    twins = copies(model.generators)
    gaps = model._conservative_gaps(obs, next_obs, q1, q2)

    uniform = torch.stack([torch.rand(B * K, ACT, generator=g) * 2 - 1 for g in twins])
    noise_here = torch.stack([torch.randn(B * K, ACT, generator=g) for g in twins])
    noise_next = torch.stack([torch.randn(B * K, ACT, generator=g) for g in twins])
    assert uniform.min() >= -1 and uniform.max() <= 1
    repeated = obs.repeat_interleave(K, dim=1)
    with torch.no_grad():
        pi_here, logp_here = model.actor.sample(repeated, noise_here)
        pi_next, logp_next = model.actor.sample(next_obs.repeat_interleave(K, dim=1),
                                                noise_next)
        sets = [(uniform, torch.full((N, B * K), ACT * math.log(0.5))),
                (pi_here, logp_here), (pi_next, logp_next)]
        for critic_index, q_data in enumerate((q1, q2)):
            expected = []
            for j in range(N):
                per_state = []
                for i in range(B):
                    rows = slice(i * K, (i + 1) * K)
                    terms = []
                    for actions, log_density in sets:
                        q = model.critic(repeated, actions)[critic_index]
                        terms += list(f64(q[j, rows]) - f64(log_density[j, rows]))
                    per_state.append(logsumexp(terms) - f64(q_data)[j, i])
                expected.append(np.mean(per_state))
            assert gaps[critic_index].shape == (N,)
            assert f64(gaps[critic_index]) == pytest.approx(expected, rel=1e-5, abs=1e-5)


def test_maicql_uniform_actions_cover_the_whole_action_box():
    draws = maicql()._uniform(2000, ACT)
    assert draws.shape == (N, 2000, ACT)
    assert draws.min() >= -1.0 and draws.max() <= 1.0
    assert draws.min() < -0.99 and draws.max() > 0.99  # both ends of [-1, 1] reached


def test_maicql_lagrangian_penalty_and_alpha_prime_gradient_by_hand():
    """α'·α·(gap₁ + gap₂ − 2τ) per agent, α' = exp(log α') clipped at 10⁶, and α' ascends on
    ½·α'·α·(gap − 2τ): the gradient of log α' is −½·α'·α·(gap − 2τ) (0 where clipped)."""
    model = maicql(cql_weight=5.0, cql_target_gap=0.7)
    with torch.no_grad():
        model.log_alpha_prime.copy_(torch.tensor([math.log(2.0), 20.0]))  # e^20 > 10⁶: clipped
    gap_sum = torch.tensor([3.0, 0.2])
    penalty = model._conservative_penalty(gap_sum)
    alpha_prime = [2.0, 1e6]
    excess = [3.0 - 1.4, 0.2 - 1.4]
    expected = [alpha_prime[j] * 5.0 * excess[j] for j in range(N)]
    assert f64(penalty) == pytest.approx(expected, rel=1e-7)
    gradient = f64(model.log_alpha_prime.grad)
    assert gradient[0] == pytest.approx(-0.5 * 2.0 * 5.0 * excess[0], rel=1e-6)
    assert gradient[1] == 0.0
    # Adam's first step moves log α' by its learning rate, against the gradient's sign.
    assert model.log_alpha_prime[0].item() == pytest.approx(
        math.log(2.0) + model.config.critic_lr, rel=1e-4)


@pytest.mark.parametrize("bc_weight", [0.4, 0.0])
def test_maicql_policy_loss_is_eq_24_plus_the_cloning_term(bc_weight):
    """Per agent mean(α_j log π(a|s) − min_k Q_k(s, a)), a ~ π(·|s) from agent j's next
    draws, plus w·mean|Q|·mean‖tanh μ(s) − a_D‖²; summed over the agents."""
    model, batch = maicql(bc_weight=bc_weight), tiny_batch(2)
    obs, data_actions = batch["observations"], batch["actions"]
    alpha = torch.tensor([[0.3], [1.7]])
    twins = copies(model.generators)
    loss, logp = model._policy_loss(obs, data_actions, alpha)

    noise = torch.stack([torch.randn(B, ACT, generator=g) for g in twins])
    with torch.no_grad():
        actions, expected_logp = model.actor.sample(obs, noise)
        q = f64(torch.min(*model.critic(obs, actions)))
        cloned = f64(model.actor.deterministic(obs))
    lp, a_data = f64(expected_logp), f64(data_actions)
    total = 0.0
    for j in range(N):
        total += np.mean(alpha[j].item() * lp[j] - q[j])
        imitation = np.mean(((cloned[j] - a_data[j]) ** 2).sum(axis=-1))
        total += bc_weight * np.mean(np.abs(q[j])) * imitation
    assert logp.shape == (N, B)
    assert f64(logp) == pytest.approx(lp, rel=1e-6)
    assert loss.item() == pytest.approx(total, rel=1e-5)


def test_maicql_temperature_loss_by_hand():
    """L_α = −Σ_j mean_b log α_j·(log π + target entropy), the target entropy −|A|."""
    model = maicql()
    with torch.no_grad():
        model.log_alpha.copy_(torch.tensor([[0.5], [-0.2]]))
    logp = torch.tensor([[1.0, -2.0, 0.5, 3.0, -1.0], [0.0, 4.0, -3.0, 2.0, 1.0]])
    expected = -sum(np.mean(log_alpha * (f64(logp[j]) - ACT))
                    for j, log_alpha in enumerate((0.5, -0.2)))
    assert model._temperature_loss(logp).item() == pytest.approx(expected, rel=1e-6)


def test_maicql_update_statistics_and_critics_held_fixed_for_the_policy(monkeypatch):
    """The statistics are the losses the optimisers stepped on, per agent (÷ N), and the gap
    per critic; the policy's step leaves the critics' gradients as the critic step left them."""
    stepped = []

    def recording_step(optimizer, loss):
        real_step(optimizer, loss)
        grads = [None if p.grad is None else p.grad.clone()
                 for group in optimizer.param_groups for p in group["params"]]
        stepped.append((optimizer, loss.item(), grads))

    real_step = rl.maicql.optimiser_step
    monkeypatch.setattr(rl.maicql, "optimiser_step", recording_step)
    model = maicql(cql_weight=2.0)
    with torch.no_grad():
        model.log_alpha.copy_(torch.tensor([[0.4], [-0.3]]))
    stats = model.update(tiny_batch(3))
    by_optimizer = {id(opt): (loss, grads) for opt, loss, grads in stepped}
    critic_total, critic_grads = by_optimizer[id(model.critic_optimizer)]
    actor_total, _ = by_optimizer[id(model.actor_optimizer)]

    assert set(stats) == {"critic_loss", "bellman_loss", "conservative_gap", "actor_loss",
                          "alpha", "alpha_prime", "q_data"}
    assert stats["critic_loss"] == pytest.approx(critic_total / N, rel=1e-6)
    assert stats["actor_loss"] == pytest.approx(actor_total / N, rel=1e-6)
    # critic_total = Σ_j (bellman_j + α_cql·gap_sum_j): the mean gap per critic follows.
    gap_per_critic = (critic_total / N - stats["bellman_loss"]) / 2.0 / 2
    assert stats["conservative_gap"] == pytest.approx(gap_per_critic, rel=1e-5, abs=1e-6)
    assert stats["alpha"] == pytest.approx((math.exp(0.4) + math.exp(-0.3)) / 2, rel=1e-6)
    assert stats["alpha_prime"] == pytest.approx(1.0)
    for parameter, grad in zip(model.critic.parameters(), critic_grads, strict=True):
        assert torch.equal(parameter.grad, grad)
    assert all(p.requires_grad for p in model.critic.parameters())


# ------------------------------------------------------------------------------ BC


@pytest.mark.parametrize("weight", [1.0, 2.0, 20.0])
def test_bc_loss_weights_the_changes_of_target(weight):
    """Σ_j mean_b w_b‖tanh μ(s_b) − a_b‖², w_b = ``decision_weight`` where the scores after the
    motion command (2 numbers) rank a row other than 0 first, else 1."""
    act_dim = 2 + 3  # the motion command, then 3 candidate scores
    g = torch.Generator().manual_seed(8)
    obs = torch.randn(N, B, OBS, generator=g)
    actions = torch.rand(N, B, act_dim, generator=g) * 2 - 1
    actions[..., 2:] = -0.5
    actions[0, 1, 3] = actions[1, 0, 4] = actions[1, 3, 3] = 0.9  # three changes of target
    actions[0, 2, 2] = 0.9  # row 0 first: no change
    model = BC(N, OBS, act_dim, [1, 2], BCConfig(hidden=(8,), decision_weight=weight))
    start = copy.deepcopy(model)
    stats = model.update({"observations": obs, "actions": actions})
    squared = ((f64(start.actor.deterministic(obs)) - f64(actions)) ** 2).sum(axis=-1)
    weights = np.ones((N, B))
    weights[0, 1] = weights[1, 0] = weights[1, 3] = weight
    expected = sum(np.mean(weights[j] * squared[j]) for j in range(N))
    assert stats["bc_loss"] == pytest.approx(expected / N, rel=1e-6)


def test_bc_loss_without_scores_weights_nothing():
    """Actions of the allocator mode (the motion command alone) have no change of target to
    weight: the loss is the plain one whatever ``decision_weight`` says."""
    g = torch.Generator().manual_seed(9)
    obs = torch.randn(N, B, OBS, generator=g)
    actions = torch.rand(N, B, 2, generator=g) * 2 - 1
    model = BC(N, OBS, 2, [1, 2], BCConfig(hidden=(8,), decision_weight=5.0))
    start = copy.deepcopy(model)
    stats = model.update({"observations": obs, "actions": actions})
    squared = ((f64(start.actor.deterministic(obs)) - f64(actions)) ** 2).sum(axis=-1)
    assert stats["bc_loss"] == pytest.approx(squared.mean(axis=1).sum() / N, rel=1e-6)


# ------------------------------------------------------------------------------ IQL


def test_iql_losses_statistics_and_gradients_by_hand():
    """One update: L_V = mean L₂^τ(min Q̄ − V), L_Q = Σ_k mean(r + γ(1 − d)V(s') − Q_k)²,
    L_π = mean min(e^{β(min Q̄ − V)}, w_max)·‖tanh μ − a‖², all from the step's starting
    weights; each network's gradient is that of the sum over agents of its own loss."""
    config = IQLConfig(hidden=(8, 8), gamma=0.9, expectile=0.8, temperature=2.0,
                       max_weight=3.0)
    model, batch = IQL(N, OBS, ACT, [5, 6], config), tiny_batch(4)
    start = copy.deepcopy(model)
    stats = model.update(batch)

    obs, act = batch["observations"], batch["actions"]
    v = start.value(obs).squeeze(-1)
    q_target = torch.min(*start.critic_target(obs, act)).detach()
    with torch.no_grad():
        next_v = start.value(batch["next_observations"]).squeeze(-1)
    y = batch["rewards"] + 0.9 * (1.0 - batch["terminals"]) * next_v
    q1, q2 = start.critic(obs, act)
    cloned = start.actor.deterministic(obs)
    u = q_target - v
    value_loss = [np.mean(np.where(f64(u[j]) < 0, 0.2, 0.8) * f64(u[j]) ** 2) for j in range(N)]
    critic_loss = [np.mean((f64(q1[j]) - f64(y[j])) ** 2) + np.mean((f64(q2[j]) - f64(y[j])) ** 2)
                   for j in range(N)]
    weights = np.minimum(np.exp(2.0 * f64(u)), 3.0)
    squared = ((f64(cloned) - f64(act)) ** 2).sum(axis=-1)
    actor_loss = [np.mean(weights[j] * squared[j]) for j in range(N)]
    assert set(stats) == {"value_loss", "critic_loss", "actor_loss", "q_data", "value",
                          "advantage", "weight"}
    assert stats["value_loss"] == pytest.approx(np.mean(value_loss), rel=1e-5)
    assert stats["critic_loss"] == pytest.approx(np.mean(critic_loss), rel=1e-5)
    assert stats["actor_loss"] == pytest.approx(np.mean(actor_loss), rel=1e-5)
    assert stats["q_data"] == pytest.approx(f64(q1).mean(), rel=1e-5)
    assert stats["value"] == pytest.approx(f64(v).mean(), rel=1e-5)
    assert stats["advantage"] == pytest.approx(f64(u).mean(), rel=1e-5)
    assert stats["weight"] == pytest.approx(weights.mean(), rel=1e-5)

    # The gradients the update left: each network's own loss, summed over the agents.
    per_agent_mean = lambda x: x.mean(dim=1).sum()  # noqa: E731
    own = {
        "value": per_agent_mean(torch.where(u < 0, 0.2, 0.8) * u.square()),
        "critic": per_agent_mean((q1 - y).square()) + per_agent_mean((q2 - y).square()),
        "actor": per_agent_mean(torch.minimum(torch.exp(2.0 * u.detach()), torch.tensor(3.0))
                                * (cloned - act).square().sum(-1)),
    }
    for name, loss in own.items():
        network, trained = getattr(start, name), getattr(model, name)
        expected = torch.autograd.grad(loss, list(network.parameters()), allow_unused=True)
        for mine, grad in zip(trained.parameters(), expected, strict=True):
            if grad is None:  # the actor's unused log-std head
                assert mine.grad is None
            else:
                assert torch.allclose(mine.grad, grad, rtol=1e-5, atol=1e-7), name


def test_iql_expectile_loss_weights_each_side_by_hand():
    u = torch.tensor([-2.0, -0.5, 0.0, 0.5, 3.0])
    expected = [0.3 * 4.0, 0.3 * 0.25, 0.0, 0.7 * 0.25, 0.7 * 9.0]
    assert f64(expectile_loss(u, 0.7)) == pytest.approx(expected, rel=1e-6)


def test_iql_in_bf16_computes_in_bf16():
    """precision = "bf16" turns the autocast on: the losses move off the fp32 ones."""
    batch = tiny_batch(5)
    fp32 = IQL(N, OBS, ACT, [5, 6], IQLConfig(hidden=(8, 8))).update(batch)
    bf16 = IQL(N, OBS, ACT, [5, 6], IQLConfig(hidden=(8, 8), precision="bf16")).update(batch)
    assert fp32["critic_loss"] != bf16["critic_loss"]
    assert fp32["critic_loss"] == pytest.approx(bf16["critic_loss"], rel=0.05)


# ------------------------------------------------------------------------------ GAIL


def gail_batch(seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    batch = {name: torch.randn(N, B, size, generator=g) for name, size in (
        ("expert_observations", OBS), ("expert_actions", ACT), ("observations", OBS),
        ("actions", ACT))}
    batch["mix"] = torch.rand(N, B, 1, generator=g)
    return batch


def input_gradient(disc: Discriminator, agent: int, point: torch.Tensor) -> torch.Tensor:
    """∇_x D_agent(x) at one input, through the batched net (a batch of one)."""
    x = torch.zeros(N, 1, point.shape[0])
    x[agent, 0] = point
    x.requires_grad_(True)
    (gradient,) = torch.autograd.grad(disc.net(x)[agent].sum(), x)
    return gradient[agent, 0]


def test_gail_gradient_penalty_at_the_interpolated_points_by_hand():
    """Σ_j mean_i (‖∇D_j(x_i)‖ − 1)², x_i = m_i·expert_i + (1 − m_i)·generated_i, for a
    non-linear discriminator (its gradient differs from point to point)."""
    disc = Discriminator(N, OBS, ACT, (16,), [0, 1], learning_rate=1e-3, gradient_penalty=1.0)
    batch = gail_batch(1)
    expert = torch.cat([batch["expert_observations"], batch["expert_actions"]], dim=-1)
    generated = torch.cat([batch["observations"], batch["actions"]], dim=-1)
    total = 0.0
    for j in range(N):
        terms = []
        for i in range(B):
            m = batch["mix"][j, i, 0]
            point = m * expert[j, i] + (1 - m) * generated[j, i]
            terms.append((input_gradient(disc, j, point).norm().item() - 1.0) ** 2)
        total += np.mean(terms)
    assert disc._penalty(batch).item() == pytest.approx(total, rel=1e-5)


@pytest.mark.parametrize("penalty", [0.5, 0.0])
def test_gail_discriminator_gradient_is_that_of_its_cross_entropy_plus_the_penalty(penalty):
    """The step's gradient: Σ_j mean BCE(D_j(expert), 1) + mean BCE(D_j(generated), 0),
    plus λ·penalty, differentiated through the penalty's input gradients too."""
    disc = Discriminator(N, OBS, ACT, (16,), [2, 3], learning_rate=1e-3,
                         gradient_penalty=penalty)
    batch = gail_batch(2)
    start = copy.deepcopy(disc)
    stats = disc.update(batch)

    expert = start.logits(batch["expert_observations"], batch["expert_actions"])
    generated = start.logits(batch["observations"], batch["actions"])
    assert expert.shape == (N, B)
    loss = (torch.nn.functional.softplus(-expert).mean(dim=1)
            + torch.nn.functional.softplus(generated).mean(dim=1)).sum()
    if penalty:  # differentiated through ∇_x D itself (a graph of the input gradients)
        expert_in = torch.cat([batch["expert_observations"], batch["expert_actions"]], dim=-1)
        generated_in = torch.cat([batch["observations"], batch["actions"]], dim=-1)
        points = batch["mix"] * expert_in + (1 - batch["mix"]) * generated_in
        points.requires_grad_(True)
        (gradient,) = torch.autograd.grad(start.net(points).sum(), points, create_graph=True)
        loss = loss + penalty * ((gradient.norm(dim=-1) - 1) ** 2).mean(dim=1).sum()
    expected = torch.autograd.grad(loss, list(start.net.parameters()))
    for mine, grad in zip(disc.net.parameters(), expected, strict=True):
        assert torch.allclose(mine.grad, grad, rtol=1e-5, atol=1e-7)
    assert stats["discriminator_loss"] == pytest.approx(loss.item() / N, rel=1e-5)


def test_gail_accuracies_count_the_logits_on_the_right_side_of_zero():
    """A discriminator that outputs its last bias alone: agent 0 says exactly 0 (neither
    side), agent 1 says 0.5 (expert) everywhere."""
    disc = Discriminator(N, OBS, ACT, (4,), [0, 1], learning_rate=1e-9)
    with torch.no_grad():
        disc.net.layers[-1].weight.zero_()
        disc.net.layers[-1].bias.copy_(torch.tensor([0.0, 0.5]).view(N, 1, 1))
    stats = disc.update(gail_batch(3))
    assert set(stats) == {"discriminator_loss", "expert_accuracy", "generator_accuracy"}
    assert stats["expert_accuracy"] == 0.5  # agent 1's logits only: 0 is not > 0
    assert stats["generator_accuracy"] == 0.0  # neither 0 nor 0.5 is < 0


def test_gail_agent_reward_is_softplus_of_that_agents_logit():
    """r_j(s, a) = softplus(D_j(s, a)) for one agent's [B, ·] batch, through a discriminator
    with two hidden layers and logits of both signs."""
    disc = Discriminator(N, OBS, ACT, (6, 5), [4, 5], learning_rate=1e-3)
    with torch.no_grad():
        disc.net.layers[-1].bias.copy_(torch.tensor([0.0, -0.05]).view(N, 1, 1))
    batch = gail_batch(4)
    obs, act = batch["observations"], batch["actions"]
    logits = disc.logits(obs, act)
    assert logits.shape == (N, B)
    assert (logits < 0).any() and (logits > 0).any()
    for j in range(N):
        reward = disc.agent_reward(j, obs[j], act[j])
        assert reward.shape == (B,)
        expected = np.log1p(np.exp(f64(logits[j])))
        assert f64(reward) == pytest.approx(expected, rel=1e-6)
