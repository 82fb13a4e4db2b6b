"""The study's aggregate statistics: IQM, probability of improvement and the two-level
stratified bootstrap."""

import math

import numpy as np
import pytest
from scipy import stats

from study.stats import (
    bootstrap_improvement,
    bootstrap_iqm,
    improvement_matrix,
    iqm,
    probability_of_improvement,
)


def test_iqm_trims_a_quarter_from_each_end():
    scores = np.array([100.0, 1, 2, 3, 4, 5, 6, -50])  # 8 scores: drop 2 from each end
    assert iqm(scores) == pytest.approx(np.mean([2, 3, 4, 5]))


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 9, 10, 17])
def test_iqm_agrees_with_scipy_trim_mean(n):
    scores = np.random.default_rng(n).normal(size=n)
    assert iqm(scores) == pytest.approx(stats.trim_mean(scores, 0.25))


def test_iqm_along_an_axis_equals_rowwise():
    table = np.random.default_rng(0).normal(size=(5, 12))
    assert np.allclose(iqm(table, axis=1), [iqm(row) for row in table])


def test_bootstrap_is_reproducible_and_contains_the_point():
    groups = [np.random.default_rng(1).normal(10, 2, size=(3, 10))]
    first = bootstrap_iqm(groups, seed=7)
    assert first == bootstrap_iqm(groups, seed=7)
    assert first.low <= first.point <= first.high
    assert first.point == pytest.approx(iqm(groups[0]))


def test_identical_scores_give_a_zero_width_interval():
    interval = bootstrap_iqm([np.full((3, 10), 4.5)])
    assert interval == (4.5, 4.5, 4.5)


def test_seed_spread_widens_the_interval():
    """Two seeds far apart: resampling seeds (not only episodes) must show it."""
    rng = np.random.default_rng(2)
    episodes = rng.normal(0, 0.1, size=(2, 20))
    apart = episodes + np.array([[0.0], [10.0]])
    narrow = bootstrap_iqm([episodes])
    wide = bootstrap_iqm([apart])
    assert (wide.high - wide.low) > 20 * (narrow.high - narrow.low)


def test_strata_keep_their_weight():
    """A stratum of all-zero scores and one of all-ones: every replicate pools 30 of each,
    so the IQM never moves (an unstratified bootstrap would wobble)."""
    interval = bootstrap_iqm([np.zeros((3, 10)), np.ones((3, 10))])
    assert interval.low == interval.high == interval.point == pytest.approx(0.5)


def test_nan_scores_give_a_nan_interval():
    interval = bootstrap_iqm([np.array([[1.0, math.nan]])])
    assert all(math.isnan(v) for v in interval)


def test_no_scores_is_an_error():
    with pytest.raises(ValueError, match="non-empty"):
        bootstrap_iqm([np.empty((0, 3))])


# ------------------------------------------------------------------ probability of improvement


def test_probability_of_improvement_counts_pairs_with_ties_as_half():
    # x = 3 beats 1 and 2 and ties 3; x = 4 beats all three: (2 + ½ + 3) / 6 pairs.
    assert probability_of_improvement([3.0, 4.0], [1.0, 2.0, 3.0]) == pytest.approx(5.5 / 6)
    # Below, tied, above: 0 + ½ + 1 of 3 pairs.
    assert probability_of_improvement([1.0, 2.0, 3.0], [2.0]) == pytest.approx(0.5)
    assert probability_of_improvement([5.0, 6.0], [1.0, 2.0]) == 1.0
    assert probability_of_improvement([1.0, 2.0], [5.0, 6.0]) == 0.0


def test_probability_of_improvement_is_the_normalised_mann_whitney_u():
    rng = np.random.default_rng(3)
    x, y = rng.integers(0, 5, size=12).astype(float), rng.integers(0, 5, size=7).astype(float)
    u = stats.mannwhitneyu(x, y).statistic  # scipy's U of x counts ties one half
    assert probability_of_improvement(x, y) == pytest.approx(u / (12 * 7))


def test_probability_of_improvement_along_the_last_axis_equals_a_pair_count():
    rng = np.random.default_rng(4)
    x = rng.integers(0, 4, size=(6, 9)).astype(float)  # small integers: many ties
    y = rng.integers(0, 4, size=(6, 5)).astype(float)
    counted = [np.mean((a[:, None] > b[None, :]) + 0.5 * (a[:, None] == b[None, :]))
               for a, b in zip(x, y, strict=True)]
    assert np.allclose(probability_of_improvement(x, y), counted)


def test_probability_of_improvement_is_symmetric():
    rng = np.random.default_rng(5)
    x, y = rng.integers(0, 3, size=10).astype(float), rng.normal(1, 1, size=8).round()
    assert probability_of_improvement(x, y) + probability_of_improvement(y, x) == (
        pytest.approx(1.0))


def test_bootstrap_improvement_is_reproducible_and_contains_the_point():
    rng = np.random.default_rng(6)
    x, y = rng.normal(1.0, 1.0, size=(3, 10)), rng.normal(0.0, 1.0, size=(3, 10))
    first = bootstrap_improvement([x], [y], seed=7)
    assert first == bootstrap_improvement([x], [y], seed=7)
    assert 0.0 <= first.low <= first.point <= first.high <= 1.0
    assert first.point == pytest.approx(probability_of_improvement(x.ravel(), y.ravel()))


def test_separated_and_identical_scores_give_zero_width_intervals():
    low, high = np.zeros((3, 10)), np.ones((3, 10))
    assert bootstrap_improvement([high], [low]) == (1.0, 1.0, 1.0)
    assert bootstrap_improvement([low], [low]) == (0.5, 0.5, 0.5)  # every pair a tie


def test_improvement_averages_over_tasks_and_keeps_each_task():
    """X beats Y on one task and loses on the other: 0.5 in every replicate, since each task
    is resampled on its own (pooling the tasks' scores would not give 0.5 here)."""
    x = [np.full((3, 10), 10.0), np.full((3, 10), 0.0)]
    y = [np.full((3, 10), 5.0), np.full((3, 10), 100.0)]
    assert bootstrap_improvement(x, y) == (0.5, 0.5, 0.5)


def test_seed_spread_shows_in_the_improvement_interval():
    """One seed of X far above Y and one far below: P is ½, but the replicates that draw one
    seed twice give 0 or 1, so the interval spans nearly everything."""
    rng = np.random.default_rng(8)
    y = rng.normal(0.0, 0.1, size=(2, 20))
    x = rng.normal(0.0, 0.1, size=(2, 20)) + np.array([[5.0], [-5.0]])
    interval = bootstrap_improvement([x], [y])
    assert interval.point == pytest.approx(0.5)
    assert interval.low < 0.05 and interval.high > 0.95


def test_improvement_matrix_mirrors_each_pair_and_ignores_the_others():
    rng = np.random.default_rng(9)
    scores = {name: [rng.normal(mean, 1.0, size=(3, 8))] for name, mean in
              (("A", 1.0), ("B", 0.0), ("C", 0.5))}
    matrix = improvement_matrix(scores, seed=3)
    assert set(matrix) == {(x, y) for x in scores for y in scores if x != y}
    for (x, y), p in matrix.items():
        q = matrix[(y, x)]
        assert p.point + q.point == pytest.approx(1.0)
        assert (p.low, p.high) == pytest.approx((1.0 - q.high, 1.0 - q.low))
    # A pair's interval is its own bootstrap, whatever else is in the matrix.
    assert matrix[("A", "B")] == bootstrap_improvement(scores["A"], scores["B"], seed=3)
    assert matrix[("A", "C")] == improvement_matrix({"A": scores["A"], "C": scores["C"]},
                                                    seed=3)[("A", "C")]


def test_improvement_of_nan_scores_is_nan_and_groups_must_pair_up():
    assert all(math.isnan(v) for v in bootstrap_improvement([np.array([[1.0, math.nan]])],
                                                            [np.ones((1, 2))]))
    with pytest.raises(ValueError, match="groups"):
        bootstrap_improvement([np.ones((1, 2))], [np.ones((1, 2))] * 2)


# ------------------------------------------------------------ the edges mutation testing found


def test_the_errors_name_what_is_missing():
    from study.stats import bootstrap_mean

    with pytest.raises(ValueError, match=r"^need at least one non-empty group$"):
        bootstrap_mean([])
    with pytest.raises(ValueError, match=r"^iqm of no scores$"):
        iqm([])
    for x, y in (([], [1.0]), ([1.0], [])):
        with pytest.raises(ValueError, match=r"^probability_of_improvement of no scores$"):
            probability_of_improvement(x, y)


def test_one_score_against_one_is_a_pair_and_a_plain_float():
    assert probability_of_improvement([2.0], [1.0]) == 1.0
    assert type(probability_of_improvement([2.0], [1.0, 3.0])) is float
    assert type(iqm([1.0, 2.0, 3.0, 4.0])) is float


def test_the_default_seed_is_zero_and_fixes_the_interval():
    from study.stats import bootstrap_mean

    groups = [np.array([[1.0, 5.0, 2.0, 8.0], [3.0, 9.0, 4.0, 0.0]])]
    others = [np.array([[2.0, 4.0, 6.0, 1.0], [7.0, 3.0, 5.0, 2.0]])]
    for bootstrap in (bootstrap_iqm, bootstrap_mean):
        assert bootstrap(groups) == bootstrap(groups, seed=0) == bootstrap(groups)
        assert bootstrap(groups) != bootstrap(groups, seed=1)
    assert bootstrap_improvement(groups, others) == bootstrap_improvement(groups, others, seed=0)
    assert bootstrap_improvement(groups, others) != bootstrap_improvement(groups, others, seed=1)
    matrix = improvement_matrix({"a": groups, "b": others})
    assert matrix == improvement_matrix({"a": groups, "b": others}, seed=0)
    assert matrix != improvement_matrix({"a": groups, "b": others}, seed=1)


def test_one_seed_still_resamples_its_episodes():
    """With a single seed the seed draw is fixed: all the interval's width comes from drawing
    episodes within it."""
    low, high = bootstrap_iqm([np.array([[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]])])[1:]
    assert low < high


def test_the_interval_is_the_central_level_of_the_replicates():
    from study.stats import _percentile_interval

    replicates = np.arange(101.0)  # the q-quantile of 0 … 100 is 100·q
    assert _percentile_interval(50.0, replicates, 0.9) == pytest.approx((50.0, 5.0, 95.0))
    assert _percentile_interval(50.0, replicates, 0.5) == pytest.approx((50.0, 25.0, 75.0))
