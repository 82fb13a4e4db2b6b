"""The named random streams of a run (study/world/seeding.py): each is NumPy's generator over
``[seed, TAG]``, the same on every call and apart from the others.

The tags are written out here: a changed tag would change every run's numbers (the training
episodes of a committed study, a dataset's warm-up actions), so the streams are checked against
NumPy's generator over the list built by hand, and the episode seeds by hand from the rule
"episode seed = 3·v + (0 train, 1 validation, 2 test), v < ⌊(2³¹ − 1)/3⌋ = 715,827,882".
"""

from __future__ import annotations

import numpy as np
import pytest

from study.world import seeding
from study.world.config import MAX_AUVS

TAGS = {
    seeding.training_episode_stream: 0x5EED,
    seeding.warmup_action_stream: 0xAC7,
    seeding.gym_expert_noise_stream: 0x4015E,
}
PER_SET = 715_827_882  # (2**31 - 1) // 3


@pytest.mark.parametrize("stream", list(TAGS), ids=lambda f: f.__name__)
@pytest.mark.parametrize("seed", [0, 3, 2**31 - 1])
def test_a_stream_is_numpys_generator_over_the_seed_and_its_tag(stream, seed):
    expected = np.random.default_rng([seed, TAGS[stream]]).random(8)
    np.testing.assert_array_equal(stream(seed).random(8), expected)
    np.testing.assert_array_equal(stream(seed).random(8), expected)  # the same every call


def test_the_streams_of_one_seed_differ_and_so_do_one_streams_seeds():
    draws = [stream(4).random(4) for stream in TAGS]
    for i, a in enumerate(draws):
        for b in draws[i + 1:]:
            assert not np.array_equal(a, b)
    for stream in TAGS:
        assert not np.array_equal(stream(4).random(4), stream(5).random(4))


def test_the_training_episodes_by_hand():
    values = np.random.default_rng([7, 0x5EED]).integers(0, PER_SET, size=20)
    assert seeding.training_episodes(seeding.training_episode_stream(7), 20) == [
        3 * int(v) for v in values]
    # A stream goes on where it stopped: 5 then 15 are the same 20.
    stream = seeding.training_episode_stream(7)
    assert (seeding.training_episodes(stream, 5) + seeding.training_episodes(stream, 15)
            == [3 * int(v) for v in values])


def test_the_evaluation_episodes_by_hand():
    for index, name in enumerate(seeding.EPISODE_SETS):
        children = np.random.SeedSequence([2, 0x6E72, index]).spawn(6)
        expected = [3 * (int(c.generate_state(1)[0]) % PER_SET) + index for c in children]
        assert seeding.episode_seeds(2, 6, name) == expected


def test_in_set_and_episode_set_of_by_hand():
    assert seeding.in_set(5, "train") == 15
    assert seeding.in_set(5, "validation") == 16
    assert seeding.in_set(5, "test") == 17
    assert seeding.in_set(PER_SET + 2, "test") == 8  # the value wraps at 715,827,882
    assert seeding.in_set(PER_SET - 1, "test") == 2_147_483_645  # the largest test seed
    assert [seeding.episode_set_of(s) for s in (0, 1, 2, 3, 2_147_483_645)] == [
        "train", "validation", "test", "train", "test"]
    assert seeding.probe_episode_seeds(1, 2) == (seeding.episode_seeds(1, 4, "validation")[:2],
                                                 seeding.episode_seeds(1, 4, "validation")[2:])


# The largest run seed of an expert (rl.config.MAX_EXPERT_SEED): SB3 seeds NumPy's global
# generator with its AUVs' seeds, and that takes seeds below 2^32.
LARGEST_EXPERT_SEED = (2**32 - MAX_AUVS) // seeding.AGENT_STRIDE


@pytest.mark.parametrize("seed", [0, 1, 12, LARGEST_EXPERT_SEED])
def test_the_seeds_of_the_largest_fleet_are_apart_and_in_their_runs_range(seed):
    agents = [seeding.agent_seed(seed, j) for j in range(MAX_AUVS)]
    discriminators = [seeding.discriminator_seed(seed, j) for j in range(MAX_AUVS)]
    start = seed * seeding.AGENT_STRIDE
    assert agents == list(range(start, start + MAX_AUVS))
    assert discriminators == list(range(start + 500, start + 500 + MAX_AUVS))
    assert max(discriminators) < start + seeding.AGENT_STRIDE  # not the next run's
    assert max(agents) < 2**32


def test_no_two_seeds_of_runs_of_the_largest_fleet_collide():
    seeds = [f(s, j) for f in (seeding.agent_seed, seeding.discriminator_seed)
             for s in range(5) for j in range(MAX_AUVS)]
    assert len(set(seeds)) == len(seeds) == 2 * 5 * MAX_AUVS


@pytest.mark.parametrize("agent", [MAX_AUVS, -1])
def test_an_auv_index_beyond_the_largest_fleet_has_no_seed(agent):
    expected = (rf"^AUV index {agent}: a world has at most MAX_AUVS = {MAX_AUVS} AUVs "
                rf"\(0 to {MAX_AUVS - 1}\)$")
    for seed_of in (seeding.agent_seed, seeding.discriminator_seed):
        with pytest.raises(ValueError, match=expected):
            seed_of(3, agent)
