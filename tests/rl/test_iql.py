"""IQL: N batched agents equal N single-agent learners; the expectile, the clipped advantage
weights and β = 0 as behaviour cloning; state round trip; bf16; the stage settings."""

from __future__ import annotations

import math

import pytest
import torch

from rl.bc import BC, BCConfig
from rl.iql import IQL, IQLConfig, advantage_weights, expectile_loss
from tests.rl.test_maicql import ACT, OBS, random_batch, train_batched_and_separately

CONFIG = IQLConfig(hidden=(16, 16))


def test_batched_agents_equal_separately_trained_single_agents():
    batched, singles = train_batched_and_separately(
        lambda n, seeds: IQL(n, OBS, ACT, seeds, CONFIG), [11, 22, 33])
    for j, single in enumerate(singles):
        for network in ("actor", "critic", "critic_target", "value"):
            for mine, theirs in zip(getattr(batched, network).parameters(),
                                    getattr(single, network).parameters(), strict=True):
                assert torch.allclose(mine[j], theirs[0], atol=1e-5), network


def test_an_agents_update_does_not_depend_on_the_others():
    batch = random_batch(2, 0)
    poisoned = {k: v.clone() for k, v in batch.items()}
    poisoned["rewards"][1] = poisoned["rewards"][1] + 5.0  # only agent 1's data changes
    a, b = IQL(2, OBS, ACT, [1, 2], CONFIG), IQL(2, OBS, ACT, [1, 2], CONFIG)
    for _ in range(2):  # the rewards reach V and the actor through Q from the second step on
        a.update(batch)
        b.update(poisoned)
    for network in ("actor", "critic", "value"):
        pairs = list(zip(getattr(a, network).parameters(), getattr(b, network).parameters(),
                         strict=True))
        assert all(torch.equal(x[0], y[0]) for x, y in pairs), network  # agent 0 unaffected
        assert any(not torch.equal(x[1], y[1]) for x, y in pairs), network


def _expectile(samples: torch.Tensor, tau: float) -> float:
    """The constant v minimising mean L₂^τ(samples − v), by a direct search."""
    v = torch.zeros((), dtype=torch.float64, requires_grad=True)
    optimizer = torch.optim.LBFGS([v], max_iter=100, line_search_fn="strong_wolfe")

    def closure() -> torch.Tensor:
        optimizer.zero_grad()
        loss = expectile_loss(samples.double() - v, tau).mean()
        loss.backward()
        return loss

    optimizer.step(closure)
    return float(v.detach())


def test_expectile_loss_is_asymmetric():
    u = torch.tensor([-2.0, -0.5, 0.5, 2.0])
    assert torch.allclose(expectile_loss(u, 0.9), torch.tensor([0.4, 0.025, 0.225, 3.6]))
    assert torch.allclose(expectile_loss(u, 0.5), 0.5 * u**2)
    samples = torch.tensor([0.0, 1.0, 2.0, 7.0])
    assert math.isclose(_expectile(samples, 0.5), 2.5, abs_tol=1e-6)  # the mean
    # 0.9·Σ_{q>v}(q − v) = 0.1·Σ_{q<v}(v − q) at v = 5.5: above the mean, below the max
    assert math.isclose(_expectile(samples, 0.9), 5.5, abs_tol=1e-6)


@pytest.mark.parametrize("expectile", [0.5, 0.9])
def test_the_value_fitted_to_fixed_q_targets_is_their_expectile(expectile):
    """One state, many dataset actions: with the critics held fixed (learning rate 0, so the
    targets stay their initial copies), V(s) settles at the τ-expectile of Q̄(s, a_i) — the
    mean at τ = 0.5, above it at τ = 0.9."""
    # critic_lr 0 is outside the settings' range (model_copy does not validate): fixed critics.
    config = CONFIG.model_copy(update={"expectile": expectile, "critic_lr": 0.0,
                                       "value_lr": 3e-3})
    learner = IQL(1, OBS, ACT, [4], config)
    g = torch.Generator().manual_seed(0)
    batch = {"observations": torch.randn(1, 1, OBS, generator=g).expand(1, 64, OBS),
             "actions": torch.rand(1, 64, ACT, generator=g) * 2 - 1,
             "rewards": torch.zeros(1, 64), "terminals": torch.zeros(1, 64),
             "next_observations": torch.randn(1, 64, OBS, generator=g)}
    for _ in range(300):
        learner.update(batch)
    with torch.no_grad():
        q = torch.min(*learner.critic_target(batch["observations"], batch["actions"]))[0]
        v = float(learner.value(batch["observations"][:, :1])[0, 0, 0])
    spread, mean = float(q.max() - q.min()), float(q.mean())
    assert spread > 0.01  # the targets differ from action to action
    assert abs(v - _expectile(q, expectile)) < 0.01 * spread
    if expectile == 0.5:
        assert abs(v - mean) < 0.01 * spread
    else:
        assert mean + 0.1 * spread < v < float(q.max())


def test_advantage_weights_are_clipped_at_max_weight():
    advantage = torch.tensor([-1e3, -1.0, 0.0, 0.5, 10.0, 1e3])
    weights = advantage_weights(advantage, 3.0, 100.0)
    assert torch.allclose(weights[:4], torch.exp(3.0 * advantage[:4]))
    assert torch.equal(weights[4:], torch.tensor([100.0, 100.0]))  # exp(3000) = inf, clipped
    assert weights[0] == 0.0
    # In the update: a huge temperature saturates every positive advantage at the clip.
    learner = IQL(2, OBS, ACT, [1, 2], CONFIG.replace(temperature=1e4,
                                                          max_weight=7.0))
    stats = learner.update(random_batch(2, 0))
    assert 0.0 < stats["weight"] <= 7.0 and math.isfinite(stats["actor_loss"])


def test_temperature_zero_makes_the_policy_loss_behaviour_cloning():
    """β = 0: every weight is 1, so the actor takes BC's steps on BC's loss (same seeds, same
    initial policy, the same learning rate)."""
    iql = IQL(2, OBS, ACT, [5, 6], CONFIG.replace(temperature=0.0))
    bc = BC(2, OBS, ACT, [5, 6], BCConfig(hidden=CONFIG.hidden))
    for a, b in zip(iql.actor.parameters(), bc.actor.parameters(), strict=True):
        assert torch.equal(a, b)
    for step in range(4):
        batch = random_batch(2, step)
        stats_iql, stats_bc = iql.update(batch), bc.update(batch)
        assert stats_iql["weight"] == 1.0
        assert math.isclose(stats_iql["actor_loss"], stats_bc["bc_loss"], rel_tol=1e-6)
    for a, b in zip(iql.actor.parameters(), bc.actor.parameters(), strict=True):
        torch.testing.assert_close(a, b)


def test_state_dict_round_trip_continues_identically():
    a = IQL(2, OBS, ACT, [5, 6], CONFIG)
    for step in range(3):
        a.update(random_batch(2, step))
    b = IQL(2, OBS, ACT, [7, 8], CONFIG)
    b.load_state_dict(a.state_dict())
    for step in range(3, 6):
        batch = random_batch(2, step)
        assert a.update(batch) == b.update(batch)
    for network in ("actor", "critic", "critic_target", "value"):
        for x, y in zip(getattr(a, network).parameters(), getattr(b, network).parameters(),
                        strict=True):
            assert torch.equal(x, y), network


def test_a_bf16_step_gives_finite_losses_near_fp32_and_moves_every_trained_weight():
    config = IQLConfig(hidden=(32, 32))
    bf16 = IQL(2, OBS, ACT, [1, 2], config.replace(precision="bf16"))
    fp32 = IQL(2, OBS, ACT, [1, 2], config)
    # The actor's log-std head is not part of IQL's policy: it gets no gradient.
    trained = [*bf16.actor.trunk.parameters(), *bf16.actor.mean.parameters(),
               *bf16.critic.parameters(), *bf16.value.parameters()]
    before = [p.detach().clone() for p in trained]
    stats_bf16, stats_fp32 = bf16.update(random_batch(2, 0)), fp32.update(random_batch(2, 0))
    assert all(math.isfinite(v) for v in stats_bf16.values())
    for key in ("value_loss", "critic_loss", "actor_loss", "q_data"):
        assert math.isclose(stats_bf16[key], stats_fp32[key], rel_tol=0.02, abs_tol=0.005), key
    assert all(not torch.equal(a, b) for a, b in zip(trained, before, strict=True))
    for step in range(1, 20):
        assert all(math.isfinite(v) for v in bf16.update(random_batch(2, step)).values())


def test_a_bad_expectile_is_refused():
    for value in (0.0, 1.0, 1.5, math.nan, True):
        with pytest.raises(ValueError, match="expectile"):
            CONFIG.replace(expectile=value)


@pytest.mark.parametrize(("settings", "message"), [
    ({"expectile": 1.0}, "expectile must be a number in \\(0, 1\\)"),
    ({"expectile": 0}, "expectile must be a number in \\(0, 1\\)"),
    ({"expectile": math.nan}, "expectile must be a number in \\(0, 1\\)"),
    ({"expectile": True}, "expectile must be a number in \\(0, 1\\)"),
    ({"temperature": -1.0}, "temperature must be a finite number >= 0"),
    ({"temperature": math.inf}, "temperature must be a finite number"),
])
def test_stage_settings_refuse_a_bad_iql_setting(settings, message):
    from rl.contest import check_offline_stage_settings
    from study.world.config import ConfigError

    with pytest.raises(ConfigError, match=message) as err:
        check_offline_stage_settings(settings, "iql")
    assert "\n" not in str(err.value) and str(err.value).startswith("stages.iql.")


def test_stage_settings_accept_iql_settings_and_the_registry_has_iql():
    from rl.contest import check_offline_stage_settings
    from study.world.registry import get_method, get_stage

    check_offline_stage_settings({"expectile": 0.9, "temperature": 0, "steps": 10}, "iql")
    assert get_stage("iql").needs == ("dataset",)
    method = get_method("IQL")
    assert method.kind == "learner" and method.needs == ("iql",)
