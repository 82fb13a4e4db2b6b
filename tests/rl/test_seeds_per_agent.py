"""Every AUV's networks start from a seed of their own (study/world/seeding.py), and a learner's
agent j starts where a single-agent learner seeded alike starts.

The seeds are worked out by hand from the documented rule: AUV j of a run with seed s has the
seed s·1000 + j, GAIL's discriminator of AUV j s·1000 + 500 + j.
"""

from __future__ import annotations

import math

import pytest
import torch

from rl.bc import BC, BCConfig
from rl.gail import Discriminator
from rl.iql import IQL, IQLConfig
from rl.maicql import MAICQL, MAICQLConfig
from rl.offline import OfflineConfig, make_learner
from study.world import seeding

OBS, ACT, HIDDEN = 5, 2, (8,)


def test_the_seeds_of_a_run_by_hand():
    assert [seeding.agent_seed(3, j) for j in range(4)] == [3000, 3001, 3002, 3003]
    assert seeding.agent_seed(0, 0) == 0 and seeding.agent_seed(0, 2) == 2
    assert seeding.agent_seed(12, 9) == 12_009
    assert [seeding.discriminator_seed(3, j) for j in range(3)] == [3500, 3501, 3502]
    assert seeding.discriminator_seed(0, 1) == 501
    assert seeding.offline_batch_seed(3) == 10 and seeding.offline_batch_seed(0) == 7
    assert seeding.discriminator_batch_seed(3) == 14
    assert seeding.solver_worker_seed(4, 2) == 4002 and seeding.solver_worker_seed(0, 3) == 3
    # 10,000 + seed·1000 + episode; seed·100,003 + episode
    assert seeding.gym_expert_episode_seed(2, 5) == 12_005
    assert seeding.gym_expert_episode_seed(0, 0) == 10_000
    assert seeding.gym_evaluation_episode_seed(2, 5) == 200_011
    assert seeding.gym_evaluation_episode_seed(0, 4) == 4


def test_no_two_seeds_of_a_run_or_of_two_runs_collide_within_ten_auvs():
    seeds = [seeding.agent_seed(s, j) for s in range(5) for j in range(10)]
    seeds += [seeding.discriminator_seed(s, j) for s in range(5) for j in range(10)]
    assert len(set(seeds)) == len(seeds) == 100


def first_layer(learner) -> torch.Tensor:
    """The weight [N, in, out] of the first layer of the learner's actor."""
    return next(learner.actor.parameters()).detach()


def nn_linear_draw(seed: int, fan_in: int, fan_out: int) -> torch.Tensor:
    """A second formula for a first layer: nn.Linear's U(−1/√in, 1/√in), drawn from the seed."""
    bound = 1.0 / math.sqrt(fan_in)
    return torch.empty(fan_in, fan_out).uniform_(-bound, bound,
                                                 generator=torch.Generator().manual_seed(seed))


SINGLE = {
    "maicql": lambda seed: MAICQL(1, OBS, ACT, [seed], MAICQLConfig(hidden=HIDDEN)),
    "iql": lambda seed: IQL(1, OBS, ACT, [seed], IQLConfig(hidden=HIDDEN)),
    "bc": lambda seed: BC(1, OBS, ACT, [seed], BCConfig(hidden=HIDDEN)),
}


@pytest.mark.parametrize("algo", sorted(SINGLE))
def test_each_agent_of_a_learner_starts_from_its_own_seed(algo):
    learner = make_learner(OfflineConfig(algo=algo, seed=3, hidden=HIDDEN), 3, OBS, ACT, "cpu")
    layers = first_layer(learner)
    assert not torch.equal(layers[0], layers[1]) and not torch.equal(layers[1], layers[2])
    for j, seed in enumerate((3000, 3001, 3002)):
        torch.testing.assert_close(layers[j], nn_linear_draw(seed, OBS, HIDDEN[0]),
                                   rtol=0, atol=0)
        single = SINGLE[algo](seed)
        for mine, theirs in zip(learner.actor.parameters(), single.actor.parameters(),
                                strict=True):
            torch.testing.assert_close(mine[j], theirs[0], rtol=0, atol=0)


def test_the_same_run_seed_gives_the_same_agents_and_another_gives_others():
    config = OfflineConfig(algo="bc", seed=5, hidden=HIDDEN)
    a = first_layer(make_learner(config, 2, OBS, ACT, "cpu"))
    b = first_layer(make_learner(config, 2, OBS, ACT, "cpu"))
    c = first_layer(make_learner(config.replace(seed=6), 2, OBS, ACT, "cpu"))
    assert torch.equal(a, b)
    assert not torch.equal(a[0], c[0]) and not torch.equal(a[1], c[1])
    torch.testing.assert_close(c[1], nn_linear_draw(6001, OBS, HIDDEN[0]), rtol=0, atol=0)


def test_gails_discriminators_start_from_their_own_seeds():
    seeds = [seeding.discriminator_seed(2, j) for j in range(2)]
    assert seeds == [2500, 2501]
    disc = Discriminator(2, OBS, ACT, HIDDEN, seeds, learning_rate=1e-3)
    weight = next(disc.net.parameters()).detach()
    assert not torch.equal(weight[0], weight[1])
    for j, seed in enumerate(seeds):
        torch.testing.assert_close(weight[j], nn_linear_draw(seed, OBS + ACT, HIDDEN[0]),
                                   rtol=0, atol=0)
