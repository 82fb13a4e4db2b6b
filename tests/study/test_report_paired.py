"""The report's paired comparison with the greedy controller, episode for episode."""

from __future__ import annotations

import numpy as np
import pandas as pd

from study.report import paired, paired_differences, paired_row, paired_verdict
from study.stats import bootstrap_iqm, bootstrap_mean


def _episodes(scores: dict[str, list[list[float]]], scenario: str = "calm") -> pd.DataFrame:
    """One row per episode from {method: [seeds][episodes] net profits}; episode e of seed s
    has episode seed 100·s + e for every method, as the study's evaluations share them."""
    rows = [{"method": method, "scenario": scenario, "seed": seed, "episode": episode,
             "episode_seed": 100 * seed + episode, "net_profit": value}
            for method, table in scores.items()
            for seed, values in enumerate(table) for episode, value in enumerate(values)]
    return pd.DataFrame(rows)


def test_the_differences_pair_each_episode_with_the_same_episode_of_the_reference():
    episodes = _episodes({"A": [[10.0, 20.0], [30.0, 50.0]],
                          "greedy controller": [[9.0, 21.0], [25.0, 50.0]]})
    shuffled = episodes.sample(frac=1.0, random_state=3)  # row order must not matter
    differences = paired_differences(shuffled, "A", "greedy controller", "calm")
    np.testing.assert_array_equal(differences, [[1.0, -1.0], [5.0, 0.0]])


def test_episodes_the_reference_did_not_fly_give_no_pairing():
    episodes = _episodes({"A": [[10.0, 20.0]], "greedy controller": [[9.0, 21.0]]})
    moved = episodes.copy()
    moved.loc[moved["method"] == "greedy controller", "episode_seed"] += 1
    assert paired_differences(moved, "A", "greedy controller", "calm") is None
    assert paired_differences(episodes, "A", "greedy controller", "turbulent") is None
    assert paired_differences(episodes, "B", "greedy controller", "calm") is None


def test_a_shared_episode_difficulty_cancels_in_the_paired_interval():
    # Seed 1's episodes are 20 points harder for both methods; A is 1 point better on each.
    reference = [[90.0, 92.0, 91.0, 93.0], [70.0, 72.0, 71.0, 73.0], [80.0, 82.0, 81.0, 83.0]]
    ours = [[v + 1.0 for v in seed] for seed in reference]
    differences = paired_differences(_episodes({"A": ours, "greedy controller": reference}),
                                     "A", "greedy controller", "calm")
    paired = bootstrap_mean([differences])
    assert paired == (1.0, 1.0, 1.0)
    unpaired = bootstrap_iqm([np.array(ours)])
    assert unpaired.high - unpaired.low > 10  # what Table I's interval carries instead


def test_the_mean_keeps_the_episode_that_decides_the_gap():
    differences = np.array([[1.0, 1.0, 1.0, -40.0]])  # three small wins, one missed repair
    assert bootstrap_mean([differences]).point == -9.25
    assert bootstrap_iqm([differences]).point == 1.0  # the trimmed mean would hide it


def test_a_row_bolds_an_interval_clear_of_zero_and_counts_seeds_and_episodes():
    ahead = np.array([[2.0, 3.0, 1.0], [1.0, 2.0, 4.0]])
    method, scenario, cell, per_seed, seeds, won = paired_row(paired("IQL", "calm", ahead))
    assert (method, scenario) == ("IQL", "`calm`")
    assert cell.startswith("**+2.17 [") and cell.endswith("]**")
    assert per_seed == "+2.00 / +2.33"
    assert (seeds, won) == ("2 of 2", "6 of 6")
    mixed = np.array([[2.0, -3.0, 1.0], [-1.0, 0.0, -4.0]])
    _, _, cell, per_seed, seeds, won = paired_row(paired("BC", "turbulent", mixed))
    assert not cell.startswith("**")
    assert per_seed == "+0.00 / -1.67"
    assert (seeds, won) == ("0 of 2", "2 of 6")


def test_the_verdict_sorts_methods_by_their_interval_and_counts_their_seeds():
    line = paired_verdict("calm", [
        paired("IQL", "calm", np.array([[2.0, 3.0, 1.0], [1.0, 2.0, 4.0]])),
        paired("BC", "calm", np.array([[2.0, -3.0, 1.0], [-1.0, 0.0, -4.0]])),
        paired("GAIL", "calm", np.array([[-2.0, -3.0, -1.0], [-1.0, -2.0, -4.0]])),
    ])
    assert line == ("`calm`: ahead: IQL (2 of 2 seeds); level: BC (0 of 2 seeds); "
                    "behind: GAIL (0 of 2 seeds).")


def test_two_methods_on_one_side_are_listed_with_a_comma():
    line = paired_verdict("rush", [
        paired("IQL", "rush", np.array([[2.0, 3.0], [1.0, 2.0]])),
        paired("BC", "rush", np.array([[1.0, 1.0], [2.0, 1.0]])),
    ])
    assert line == "`rush`: ahead: IQL (2 of 2 seeds), BC (2 of 2 seeds)."
