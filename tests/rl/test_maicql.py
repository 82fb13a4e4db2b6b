"""MAICQL: N batched agents equal N single-agent learners; the update moves the right way."""

from __future__ import annotations

import math

import torch

from rl.maicql import MAICQL, MAICQLConfig
from rl.networks import TanhGaussianActor, agent_generators

CONFIG = MAICQLConfig(hidden=(16, 16), n_action_samples=3)
OBS, ACT, BATCH = 5, 2, 12


def random_batch(n_agents: int, seed: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "observations": torch.randn(n_agents, BATCH, OBS, generator=g),
        "actions": torch.rand(n_agents, BATCH, ACT, generator=g) * 2 - 1,
        "rewards": torch.randn(n_agents, BATCH, generator=g),
        "next_observations": torch.randn(n_agents, BATCH, OBS, generator=g),
        "terminals": (torch.rand(n_agents, BATCH, generator=g) < 0.1).float(),
    }


def train_batched_and_separately(make, seeds: list[int], steps: int = 5):
    """One learner of len(seeds) batched agents and one single-agent learner per seed,
    ``make(n_agents, seeds)``, trained on the same random batches (agent j's slice to
    single learner j)."""
    batched = make(len(seeds), seeds)
    singles = [make(1, [seed]) for seed in seeds]
    for step in range(steps):
        batch = random_batch(len(seeds), step)
        batched.update(batch)
        for j, single in enumerate(singles):
            single.update({key: value[j:j + 1] for key, value in batch.items()})
    return batched, singles


def test_batched_agents_equal_separately_trained_single_agents():
    batched, singles = train_batched_and_separately(
        lambda n, seeds: MAICQL(n, OBS, ACT, seeds, CONFIG), [11, 22, 33])
    for j, single in enumerate(singles):
        for mine, theirs in zip(batched.actor.parameters(), single.actor.parameters(),
                                strict=True):
            assert torch.allclose(mine[j], theirs[0], atol=1e-5)
        for mine, theirs in zip(batched.critic_target.parameters(),
                                single.critic_target.parameters(), strict=True):
            assert torch.allclose(mine[j], theirs[0], atol=1e-5)
        assert torch.allclose(batched.log_alpha[j], single.log_alpha[0], atol=1e-6)


def test_an_agents_gradient_does_not_depend_on_the_others():
    model = MAICQL(2, OBS, ACT, [1, 2], CONFIG)
    batch = random_batch(2, 0)
    before = [p.detach().clone() for p in model.critic.parameters()]
    poisoned = {k: v.clone() for k, v in batch.items()}
    poisoned["observations"][1] = -poisoned["observations"][1]  # only agent 1's data changes
    other = MAICQL(2, OBS, ACT, [1, 2], CONFIG)
    model.update(batch)
    other.update(poisoned)
    differs = []
    for a, b, start in zip(model.critic.parameters(), other.critic.parameters(), before,
                           strict=True):
        assert torch.allclose(a[0], b[0], atol=1e-6)  # agent 0 unaffected
        assert not torch.equal(a[1], start[1])  # agent 1 learned
        differs.append(not torch.allclose(a[1], b[1]))
    assert any(differs)  # ... from its own data


def test_conservative_penalty_pushes_unseen_actions_below_dataset_actions():
    torch.manual_seed(0)
    model = MAICQL(1, OBS, ACT, [0], MAICQLConfig(hidden=(32, 32), cql_weight=5.0))
    batch = random_batch(1, 0)
    batch["actions"] = torch.full_like(batch["actions"], 0.5)  # the dataset's only action
    batch["rewards"] = torch.zeros_like(batch["rewards"])
    for _ in range(200):
        model.update(batch)
    q_data = torch.min(*model.critic(batch["observations"], batch["actions"]))
    q_far = torch.min(*model.critic(batch["observations"], -batch["actions"]))
    assert (q_data - q_far).mean() > 0.5


def test_tanh_gaussian_log_density_matches_the_change_of_variables():
    actor = TanhGaussianActor(1, OBS, ACT, (8,), agent_generators([0]))
    obs = torch.randn(1, 4, OBS)
    noise = torch.randn(1, 4, ACT)
    action, logp = actor.sample(obs, noise)
    mean, log_std = actor.distribution(obs)
    u = mean + log_std.exp() * noise
    normal = torch.distributions.Normal(mean, log_std.exp())
    expected = (normal.log_prob(u) - torch.log(1 - torch.tanh(u) ** 2)).sum(-1)
    assert torch.allclose(logp, expected, atol=1e-4)
    assert torch.all(action.abs() < 1)


def test_state_dict_round_trip_continues_identically():
    a = MAICQL(2, OBS, ACT, [5, 6], CONFIG)
    a.update(random_batch(2, 0))
    b = MAICQL(2, OBS, ACT, [7, 8], CONFIG)
    b.load_state_dict(a.state_dict())
    stats_a = a.update(random_batch(2, 1))
    stats_b = b.update(random_batch(2, 1))
    assert all(math.isclose(stats_a[k], stats_b[k], rel_tol=1e-6) for k in stats_a)


def test_many_samples_per_state_equal_samples_of_repeated_states():
    """The CQL candidates run the actor once per state: the same actions and log-densities
    as sampling K-fold repeated states."""
    actor = TanhGaussianActor(3, 5, 2, (16, 16), agent_generators([1, 2, 3]))
    obs = torch.randn(3, 7, 5, generator=torch.Generator().manual_seed(0))
    noise = torch.randn(3, 7 * 4, 2, generator=torch.Generator().manual_seed(1))
    many = actor.sample_many(obs, noise)
    repeated = actor.sample(obs.repeat_interleave(4, dim=1), noise)
    for a, b in zip(many, repeated, strict=True):
        torch.testing.assert_close(a, b)


def test_a_bf16_step_computes_the_fp32_losses_and_moves_every_parameter():
    """bf16 autocast changes the arithmetic's precision, not the update: the first step's losses
    match fp32's to bf16 precision, and every weight gets a gradient (the bf16 casts are cached
    within a region, so a cast made without gradient must never stand in for one with it)."""
    config = MAICQLConfig(hidden=(32, 32), n_action_samples=3)
    bf16 = MAICQL(2, OBS, ACT, [1, 2], config.replace(precision="bf16"))
    fp32 = MAICQL(2, OBS, ACT, [1, 2], config)
    before = [p.detach().clone() for p in (*bf16.actor.parameters(), *bf16.critic.parameters())]
    stats_bf16, stats_fp32 = bf16.update(random_batch(2, 0)), fp32.update(random_batch(2, 0))
    for key in ("critic_loss", "bellman_loss", "actor_loss", "q_data"):
        assert math.isclose(stats_bf16[key], stats_fp32[key], rel_tol=0.01, abs_tol=0.005), key
    after = [*bf16.actor.parameters(), *bf16.critic.parameters()]
    assert all(not torch.equal(a, b) for a, b in zip(after, before, strict=True))


def test_a_one_output_layer_has_the_gradients_of_its_matmul():
    """The critics' last layer is a product and a sum, not bmm (rl.networks._OneColumn): the
    same outputs as baddbmm, and gradients that pass torch's finite-difference check."""
    from rl.networks import BatchedLinear, _OneColumn

    layer = BatchedLinear(3, 6, 1, agent_generators([1, 2, 3]))
    x = torch.randn(3, 4, 6)
    torch.testing.assert_close(layer(x), torch.baddbmm(layer.bias, x, layer.weight))
    x64 = x.double().requires_grad_()
    weight64 = layer.weight.detach().double().requires_grad_()
    assert torch.autograd.gradcheck(_OneColumn.apply, (x64, weight64))


def test_lagrangian_alpha_prime_rises_above_the_target_gap_and_falls_below_it():
    """CQL's Lagrangian variant: α' ascends on α'·w·(gap − τ), per agent."""
    batch = random_batch(2, 7)
    fixed = MAICQL(2, OBS, ACT, [1, 2], CONFIG)
    stats = fixed.update(batch)
    assert torch.equal(fixed.log_alpha_prime, torch.zeros(2))  # unused with a fixed weight
    gap = stats["conservative_gap"]
    moved = {}
    for tau in (gap - 50.0, gap + 50.0):  # the first step's gap is the same for both
        learner = MAICQL(2, OBS, ACT, [1, 2], CONFIG.replace(cql_target_gap=tau))
        for step in range(3):
            learner.update(random_batch(2, 7 + step))
        moved[tau] = learner.log_alpha_prime.detach().clone()
    assert (moved[gap - 50.0] > 0).all()  # gap above its target: a stronger penalty
    assert (moved[gap + 50.0] < 0).all()  # below: a weaker one


def test_lagrangian_state_round_trips_through_state_dict():
    config = CONFIG.replace(cql_target_gap=1.0)
    learner = MAICQL(1, OBS, ACT, [3], config)
    learner.update(random_batch(1, 0))
    copy = MAICQL(1, OBS, ACT, [4], config)
    copy.load_state_dict(learner.state_dict())
    assert torch.equal(copy.log_alpha_prime, learner.log_alpha_prime)
    batch = random_batch(1, 1)
    assert learner.update(batch) == copy.update(batch)



def test_a_state_from_before_the_lagrangian_variant_still_loads():
    learner = MAICQL(2, OBS, ACT, [5, 6], CONFIG)
    learner.update(random_batch(2, 0))
    state = learner.state_dict()
    older = {key: value for key, value in state.items()
             if key not in ("log_alpha_prime", "alpha_prime_optimizer")}
    copy = MAICQL(2, OBS, ACT, [7, 8], CONFIG)
    copy.load_state_dict(older)
    assert torch.equal(copy.log_alpha_prime, torch.zeros(2))  # as built
    batch = random_batch(2, 1)
    assert learner.update(batch) == copy.update(batch)


def test_a_loaded_state_is_a_private_copy():
    """Changing the state after loading it changes nothing of the learner it was loaded into
    (torch's optimisers would otherwise share the moment tensors)."""
    learner = MAICQL(1, OBS, ACT, [3], CONFIG)
    learner.update(random_batch(1, 0))
    state = learner.state_dict()
    copy = MAICQL(1, OBS, ACT, [4], CONFIG)
    copy.load_state_dict(state)
    moments = copy.actor_optimizer.state_dict()["state"][0]["exp_avg"].clone()
    with torch.no_grad():
        state["log_alpha"].add_(1.0)
        for saved in state["actor_optimizer"]["state"].values():
            saved["exp_avg"].add_(1.0)
    assert not torch.equal(copy.log_alpha, learner.log_alpha)
    assert torch.equal(copy.actor_optimizer.state_dict()["state"][0]["exp_avg"], moments)

def test_the_cloning_term_pulls_the_policy_towards_the_data_actions():
    batch = random_batch(2, 3)
    batch["actions"] = torch.full_like(batch["actions"], 0.9)
    distances = {}
    for weight in (0.0, 50.0):
        config = CONFIG.replace(bc_weight=weight, actor_lr=1e-2)
        learner = MAICQL(2, OBS, ACT, [5, 6], config)
        for _ in range(30):
            learner.update(batch)
        distances[weight] = (learner.act(batch["observations"]) - 0.9).abs().mean(dim=(1, 2))
    assert (distances[50.0] < 0.5 * distances[0.0]).all()  # per agent
