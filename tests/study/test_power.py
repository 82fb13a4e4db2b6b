"""The report's power figures (study.stats): variance components and detectable differences,
checked against values worked by hand."""

from __future__ import annotations

import numpy as np
import pytest

from study.stats import (
    DETECTABLE_Z,
    VarianceComponents,
    detectable_difference,
    seeds_needed,
    variance_components,
)


def test_the_components_of_a_hand_worked_matrix():
    # Seeds [1, 3] and [5, 7]: each seed's episode variance is 2 (ddof 1); the seed means 2
    # and 6 have variance 8, of which 2 / 2 episodes is episode noise: 7 between seeds.
    assert variance_components(np.array([[1.0, 3.0], [5.0, 7.0]])) == (7.0, 2.0)


def test_seed_means_closer_than_their_episode_noise_give_no_between_seed_part():
    scores = np.array([[0.0, 10.0], [1.0, 9.0]])  # means 5 and 5: all of it is episodes
    between, within = variance_components(scores)
    assert between == 0.0 and within == pytest.approx((50 + 32) / 2)


def test_the_detectable_difference_is_z_standard_errors():
    z = 1.959964 + 0.841621  # the normal quantiles of 97.5% and 80%, from a table
    assert pytest.approx(z, abs=1e-5) == DETECTABLE_Z
    part = VarianceComponents(7.0, 2.0)
    # One paired part at 2 seeds × 2 episodes: SE² = 7/2 + 2/4 = 4, SE = 2.
    assert detectable_difference([part], 2, 2) == pytest.approx(z * 2.0)
    # Two independent methods: the variances add.
    assert detectable_difference([part, part], 2, 2) == pytest.approx(z * np.sqrt(8.0))
    # More episodes shrink only the episode part.
    assert detectable_difference([part], 2, 10**9) == pytest.approx(z * np.sqrt(3.5))


def test_the_seeds_a_difference_needs():
    part = VarianceComponents(7.0, 2.0)
    # 2.8016² · 2 · (7 + 2/2) / 1² = 125.58 → 126 seeds
    assert seeds_needed([part, part], 2, 1.0) == 126
    assert seeds_needed([part, part], 2, 100.0) == 1
    # At that many seeds the difference is detectable, at one fewer it is not.
    assert detectable_difference([part, part], 126, 2) <= 1.0 < detectable_difference(
        [part, part], 125, 2)


def test_one_episode_or_one_seed_has_no_variance_at_that_level():
    """A seed of one episode says nothing of the spread within a seed, one seed nothing of the
    spread between seeds: each is 0, not NaN (ddof = 1 of one value) and not a guess."""
    one_episode = variance_components(np.array([[1.0], [3.0], [8.0]]))
    assert one_episode.within_seed == 0.0
    assert one_episode.between_seeds == pytest.approx(np.var([1.0, 3.0, 8.0], ddof=1))
    one_seed = variance_components(np.array([[1.0, 3.0, 8.0]]))
    assert one_seed.between_seeds == 0.0
    assert one_seed.within_seed == pytest.approx(np.var([1.0, 3.0, 8.0], ddof=1))


def test_seeds_needed_scales_with_the_square_of_the_difference():
    # (z_0.975 + z_0.80)² ≈ 7.849 times 8 (between 7 + within 2 / 2 episodes) over d²:
    # 15.7, 6.98 and 2.51 seeds, rounded up.
    part = variance_components(np.array([[1.0, 3.0], [5.0, 7.0]]))
    assert [seeds_needed([part], 2, d) for d in (2.0, 3.0, 5.0)] == [16, 7, 3]
