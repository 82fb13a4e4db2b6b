"""GAIL: rewards relabelled at sample time, the discriminator separates, resume is exact."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import torch

from rl.config import ExpertConfig, SACConfig
from rl.dataset import collect, save_dataset
from rl.gail import Discriminator, GAILConfig, GAILTrainer
from rl.maisac import MAISACTrainer

SCENARIO = {"max_steps": 40, "n_nodes": 8}


def tiny(steps: int = 320, scenario: dict | None = None) -> ExpertConfig:
    return ExpertConfig(scenario="calm", overrides=scenario or SCENARIO, steps=steps, seed=4,
                        n_worlds=4, checkpoint_every=160, eval_episodes=2,
                        sac=SACConfig(learning_starts=80, batch_size=32, buffer_size=2000,
                                      hidden=(32, 32)))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("expert")
    MAISACTrainer(tiny(), out).train(progress=False)
    return save_dataset(collect(out, episodes=3, mixture="expert"), out / "data.npz")


def gail_config(dataset: Path) -> GAILConfig:
    return GAILConfig(dataset=str(dataset), hidden=(16, 16), batch_size=32, update_every=2)


def test_sampled_rewards_are_the_current_discriminators(dataset, tmp_path):
    trainer = GAILTrainer(tiny(), tmp_path, gail_config(dataset))
    trainer.train(progress=False)
    buffer = trainer.models[1].replay_buffer
    samples = buffer.sample(64)
    expected = trainer.discriminator.agent_reward(1, samples.observations, samples.actions)
    assert torch.allclose(samples.rewards.squeeze(-1), expected.float(), atol=1e-6)
    # Change the discriminator: the same transitions now carry the new reward.
    with torch.no_grad():
        trainer.discriminator.net.layers[-1].bias[1] += 1.0
    again = buffer._get_samples(torch.arange(8).numpy())
    fresh = trainer.discriminator.agent_reward(1, again.observations, again.actions)
    assert torch.allclose(again.rewards.squeeze(-1), fresh.float(), atol=1e-6)
    with (tmp_path / "curve.csv").open() as handle:
        assert len(list(csv.DictReader(handle))) == 8  # true episode metrics are still logged


def test_discriminator_separates_expert_from_generator_data():
    torch.manual_seed(0)
    disc = Discriminator(2, 3, 2, (16,), [0, 1], learning_rate=1e-2)
    expert_obs, expert_act = torch.randn(2, 64, 3), torch.full((2, 64, 2), 0.5)
    gen_obs, gen_act = torch.randn(2, 64, 3), torch.full((2, 64, 2), -0.5)
    for _ in range(100):
        stats = disc.update({"expert_observations": expert_obs, "expert_actions": expert_act,
                             "observations": gen_obs, "actions": gen_act})
    assert stats["expert_accuracy"] == 1.0 and stats["generator_accuracy"] == 1.0
    assert torch.all(disc.agent_reward(0, expert_obs[0], expert_act[0])
                     > disc.agent_reward(0, gen_obs[0], gen_act[0]))


def test_the_gradient_penalty_is_the_input_gradients_distance_from_norm_one():
    """A linear discriminator D_j(x) = w_j·x + b_j has the gradient w_j everywhere, so the
    penalty is Σ_j (‖w_j‖ − 1)² wherever the interpolation points fall."""
    disc = Discriminator(2, 3, 2, (), [0, 1], learning_rate=1e-2, gradient_penalty=10.0)
    generator = torch.Generator().manual_seed(1)
    batch = {name: torch.randn(2, 16, size, generator=generator) for name, size in (
        ("expert_observations", 3), ("expert_actions", 2), ("observations", 3),
        ("actions", 2))}
    batch["mix"] = torch.rand(2, 16, 1, generator=generator)
    weights = disc.net.layers[0].weight.detach()  # [N, in, out = 1]
    expected = ((weights.squeeze(-1).norm(dim=-1) - 1.0) ** 2).sum()
    assert torch.allclose(disc._penalty(batch), expected, atol=1e-6)
    # Its step moves each w_j's norm towards 1.
    with torch.no_grad():
        disc.net.layers[0].weight.mul_(5.0 / weights.squeeze(-1).norm(dim=-1)[:, None, None])
    before = disc._penalty(batch).item()
    for _ in range(20):
        disc.update(batch)
    assert disc._penalty(batch).item() < before


def test_a_gradient_penalty_changes_the_run_and_is_recorded(dataset, tmp_path):
    plain = GAILTrainer(tiny(steps=160), tmp_path / "a", gail_config(dataset))
    plain.train(progress=False)
    penalised = GAILTrainer(tiny(steps=160), tmp_path / "b",
                            gail_config(dataset).model_copy(update={"gradient_penalty": 10.0}))
    penalised.train(progress=False)
    assert not torch.equal(plain.discriminator.net.layers[0].weight,
                           penalised.discriminator.net.layers[0].weight)
    assert GAILTrainer.resume(tmp_path / "b").gail.gradient_penalty == 10.0


def test_resumed_gail_equals_an_uninterrupted_run(dataset, tmp_path):
    straight = GAILTrainer(tiny(), tmp_path / "a", gail_config(dataset))
    straight.train(progress=False)
    GAILTrainer(tiny(steps=160), tmp_path / "b", gail_config(dataset)).train(progress=False)
    resumed = GAILTrainer.resume(tmp_path / "b", steps=320)
    assert resumed.steps_done == 160
    resumed.train(progress=False)
    for a, b in zip(straight.discriminator.net.parameters(),
                    resumed.discriminator.net.parameters(), strict=True):
        assert torch.equal(a, b)
    for a, b in zip(straight.models[0].policy.parameters(), resumed.models[0].policy.parameters(),
                    strict=True):
        assert torch.equal(a, b)


def test_dataset_of_another_shape_is_refused(dataset, tmp_path):
    with pytest.raises(ValueError, match="does not match scenario"):
        GAILTrainer(tiny(scenario={**SCENARIO, "n_auvs": 3}), tmp_path, gail_config(dataset))
