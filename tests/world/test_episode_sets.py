"""The evaluation protocol's three episode sets: disjoint by construction, and each consumer
draws from the set the protocol gives it."""

from __future__ import annotations

import numpy as np
import pytest

from study.world import seeding
from study.world.seeding import (
    EPISODE_SETS,
    episode_seeds,
    episode_set_of,
    in_set,
    training_episode_stream,
    training_episodes,
)


@pytest.mark.parametrize("run_seed", [0, 1, 2, 7, 2**31 - 1])
def test_the_three_sets_share_no_episode_seed(run_seed):
    drawn = {name: set(episode_seeds(run_seed, 500, name)) for name in EPISODE_SETS}
    drawn["train"] |= set(training_episodes(training_episode_stream(run_seed), 500))
    for name, seeds in drawn.items():
        assert {episode_set_of(s) for s in seeds} == {name}
    for a in EPISODE_SETS:
        for b in EPISODE_SETS:
            if a != b:
                assert not drawn[a] & drawn[b]


def test_no_seed_of_one_set_can_be_drawn_in_another_whatever_the_number():
    # in_set maps every integer into its set: the residue mod 3 names the set, so two sets'
    # images are disjoint for all values, not only for those drawn above.
    values = np.random.default_rng(5).integers(0, 2**40, size=2000)
    for value in values:
        images = [in_set(int(value), name) for name in EPISODE_SETS]
        assert [i % 3 for i in images] == [0, 1, 2]
        assert all(0 <= i < 2**31 - 1 for i in images)
        assert [episode_set_of(i) for i in images] == list(EPISODE_SETS)


def test_the_seeds_of_different_run_seeds_and_sets_differ_and_a_shorter_list_is_a_prefix():
    assert episode_seeds(0, 10, "test") == episode_seeds(0, 30, "test")[:10]
    assert episode_seeds(0, 10, "test") != episode_seeds(1, 10, "test")
    assert len(set(episode_seeds(3, 1000, "validation"))) == 1000


def test_an_unknown_set_is_refused_in_one_line():
    with pytest.raises(ValueError, match=r"unknown episode set .tset.*train, validation, test"):
        episode_seeds(0, 3, "tset")


def test_the_reward_design_probe_flies_validation_episodes():
    greedy, random = seeding.probe_episode_seeds(4, 3)
    assert len(greedy) == len(random) == 3 and not set(greedy) & set(random)
    assert {episode_set_of(s) for s in greedy + random} == {"validation"}
