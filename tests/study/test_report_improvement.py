"""The report's probability-of-improvement tables and its line on the paper's ordering."""

from __future__ import annotations

import itertools
import math

import pandas as pd
import pytest

from study.report import (
    improvement_on,
    improvement_table,
    ordering_note,
    ordering_verdict,
)
from study.stats import Interval


def _matrix(pairs: dict[tuple[str, str], tuple[float, float, float]]) -> dict:
    """Both cells of every pair from the first: P(Y > X) = 1 − P(X > Y)."""
    matrix = {}
    for (x, y), (point, low, high) in pairs.items():
        matrix[(x, y)] = Interval(point, low, high)
        matrix[(y, x)] = Interval(1 - point, 1 - high, 1 - low)
    return matrix


ORDER = ("A", "B", "C")


def test_an_ordering_holds_when_every_adjacent_interval_lies_above_half():
    verdict, pairs = ordering_verdict(_matrix({("A", "B"): (0.8, 0.6, 0.9),
                                               ("B", "C"): (0.7, 0.55, 0.85)}), ORDER)
    assert verdict == "holds"
    assert [(x, y) for x, y, _ in pairs] == [("B", "C")]  # the least sure pair


def test_one_pair_below_half_contradicts_the_ordering_whatever_the_others():
    verdict, pairs = ordering_verdict(_matrix({("A", "B"): (0.5, 0.3, 0.7),
                                               ("B", "C"): (0.2, 0.1, 0.4)}), ORDER)
    assert verdict == "is contradicted"
    assert [(x, y) for x, y, _ in pairs] == [("B", "C")]


def test_an_interval_across_half_cannot_tell_the_pair_apart():
    matrix = _matrix({("A", "B"): (0.8, 0.6, 0.9), ("B", "C"): (0.55, 0.4, 0.7)})
    verdict, pairs = ordering_verdict(matrix, ORDER)
    assert verdict == "cannot be told apart at this sample size"
    assert [(x, y) for x, y, _ in pairs] == [("B", "C")]
    nan = _matrix({("A", "B"): (0.8, 0.6, 0.9), ("B", "C"): (math.nan,) * 3})
    assert ordering_verdict(nan, ORDER)[0] == "cannot be told apart at this sample size"


def _episodes(scores: dict[tuple[str, str], list[list[float]]]) -> pd.DataFrame:
    """One row per episode from {(method, scenario): [seeds][episodes] net profits}."""
    rows = [{"method": method, "scenario": scenario, "seed": seed, "episode": episode,
             "net_profit": value, "repair_rate": value / 100, "energy_kj": value}
            for (method, scenario), table in scores.items()
            for seed, values in enumerate(table) for episode, value in enumerate(values)]
    return pd.DataFrame(rows)


def test_improvement_on_scores_episodes_and_averages_over_scenarios():
    episodes = _episodes({
        ("MAICQL", "calm"): [[10, 11], [12, 13]], ("BC", "calm"): [[1, 2], [3, 4]],
        ("MAICQL", "rough"): [[1, 2], [3, 4]], ("BC", "rough"): [[10, 11], [12, 13]],
        ("GAIL", "calm"): [[5, 5], [5, 5]],  # not in `rough`: left out of the mean over both
    })
    calm = improvement_on(episodes, ["MAICQL", "BC", "GAIL"], ["calm"], "net_profit")
    assert calm[("MAICQL", "BC")] == (1.0, 1.0, 1.0)
    assert calm[("GAIL", "BC")] == (1.0, 1.0, 1.0) and calm[("BC", "GAIL")] == (0.0, 0.0, 0.0)
    both = improvement_on(episodes, ["MAICQL", "BC", "GAIL"], ["calm", "rough"], "net_profit")
    assert set(both) == {("MAICQL", "BC"), ("BC", "MAICQL")}
    assert both[("MAICQL", "BC")] == pytest.approx((0.5, 0.5, 0.5))  # 1 on calm, 0 on rough


def test_the_table_has_learner_rows_and_reference_columns_and_bolds_clear_cells():
    matrix = _matrix({("MAICQL", "BC"): (0.9, 0.7, 1.0), ("MAICQL", "greedy controller"):
                      (0.5, 0.3, 0.7), ("BC", "greedy controller"): (0.2, 0.1, 0.3)})
    table = improvement_table(matrix, ["MAICQL", "BC", "greedy controller", "random"])
    assert table.header == ("P(row > column)", "MAICQL", "BC", "greedy controller")
    assert table.rows == (
        ("MAICQL", "–", "**0.90 [0.70, 1.00]**", "0.50 [0.30, 0.70]"),
        ("BC", "**0.10 [0.00, 0.30]**", "–", "**0.20 [0.10, 0.30]**"),
    )


def test_the_note_names_each_metric_its_verdict_and_the_methods_missing():
    holds = _matrix({("MAICQL", "MAISAC"): (0.8, 0.6, 0.9), ("MAISAC", "BC"): (0.9, 0.8, 1.0)})
    against = _matrix({("MAICQL", "MAISAC"): (0.3, 0.1, 0.45),
                       ("MAISAC", "BC"): (0.9, 0.8, 1.0)})
    note = ordering_note({"net_profit": holds, "repair_rate": against}, "calm")
    assert note.startswith("`calm`: the paper's ordering MAICQL > MAISAC > BC (GAIL not in "
                           "this study): ")
    assert ("by net profit (the study's main metric) it **holds** (the least sure pair: "
            "P(MAICQL > MAISAC) = 0.80 [0.60, 0.90])") in note
    assert ("by repair rate (Table I's column) it **is contradicted** (P(MAICQL > MAISAC) = "
            "0.30 [0.10, 0.45])") in note


def test_less_energy_is_better_and_a_reversed_ordering_is_said():
    episodes = _episodes({("MAICQL", "calm"): [[10, 11], [12, 13]],
                          ("BC", "calm"): [[1, 2], [3, 4]]})
    energy = improvement_on(episodes, ["MAICQL", "BC"], ["calm"], "energy_kj")
    assert energy[("BC", "MAICQL")] == (1.0, 1.0, 1.0)  # BC flies on less: better
    note = ordering_note({"energy_kj": energy}, "calm")
    assert "by energy, less is better (Table I's column) it **is contradicted**" in note
    assert note.endswith("Reversed against the paper here: BC over MAICQL by energy.")


def test_an_interval_that_touches_half_tells_nothing():
    """Only an interval wholly above ½ holds, and only one wholly below contradicts."""
    touching_below = _matrix({("A", "B"): (0.8, 0.6, 0.9), ("B", "C"): (0.3, 0.1, 0.5)})
    assert ordering_verdict(touching_below, ORDER)[0] == \
        "cannot be told apart at this sample size"
    touching_above = _matrix({("A", "B"): (0.8, 0.6, 0.9), ("B", "C"): (0.7, 0.5, 0.9)})
    assert ordering_verdict(touching_above, ORDER)[0] == \
        "cannot be told apart at this sample size"


def test_the_note_word_for_word_with_two_reversed_pairs_and_an_unnamed_metric():
    both_against = _matrix({("MAICQL", "MAISAC"): (0.3, 0.1, 0.45),
                            ("MAISAC", "BC"): (0.2, 0.05, 0.4)})
    holds = _matrix({("MAICQL", "MAISAC"): (0.8, 0.6, 0.9), ("MAISAC", "BC"): (0.9, 0.7, 1.0)})
    note = ordering_note({"repair_rate": both_against, "made_up": holds}, "fleet")
    assert note == (
        "`fleet`: the paper's ordering MAICQL > MAISAC > BC (GAIL not in this study): "
        "by repair rate (Table I's column) it **is contradicted** (P(MAICQL > MAISAC) = "
        "0.30 [0.10, 0.45]; P(MAISAC > BC) = 0.20 [0.05, 0.40]); by made_up it **holds** "
        "(the least sure pair: P(MAICQL > MAISAC) = 0.80 [0.60, 0.90]). Reversed against the "
        "paper here: MAISAC over MAICQL, BC over MAISAC by repair rate.")


def test_the_note_with_every_method_and_none_reversed_ends_at_its_verdicts():
    order = ("MAICQL", "MAISAC", "BC", "GAIL")
    holds = _matrix({(x, y): (0.9, 0.7, 1.0) for x, y in itertools.pairwise(order)})
    note = ordering_note({"net_profit": holds}, "calm")
    assert note == ("`calm`: the paper's ordering MAICQL > MAISAC > BC > GAIL: by net profit "
                    "(the study's main metric) it **holds** (the least sure pair: "
                    "P(MAICQL > MAISAC) = 0.90 [0.70, 1.00]).")


def test_the_note_of_a_scenario_with_one_of_the_papers_methods():
    note = ordering_note({"net_profit": _matrix({("MAICQL", "IQL"): (0.9, 0.7, 1.0)})}, "calm")
    assert note == "`calm`: fewer than two of the paper's MAICQL, MAISAC, BC, GAIL here."


def test_the_note_lists_every_missing_method_and_every_reversed_metric():
    against = _matrix({("MAICQL", "MAISAC"): (0.2, 0.1, 0.3)})
    note = ordering_note({"net_profit": against, "repair_rate": against}, "rush")
    assert note.startswith("`rush`: the paper's ordering MAICQL > MAISAC (BC, GAIL not in "
                           "this study): ")
    assert note.endswith("Reversed against the paper here: MAISAC over MAICQL by net profit; "
                         "MAISAC over MAICQL by repair rate.")
