"""The report's sentence on whether the paper's reward and Eq. 10 rank the methods alike."""

from __future__ import annotations

import math

from study.report import ranking_by, ranking_note


def _table(values: dict[str, tuple[float, float]]) -> dict:
    """(method, "calm", metric) → (IQM, low, high) from {method: (cumulative, net profit)}."""
    table = {}
    for method, (reward, profit) in values.items():
        table[(method, "calm", "cumulative_reward")] = (reward, reward, reward)
        table[(method, "calm", "net_profit")] = (profit, profit, profit)
    return table


def test_rankings_are_best_first_and_skip_missing_values():
    table = _table({"A": (10.0, 1.0), "B": (30.0, 3.0), "C": (20.0, math.nan)})
    assert ranking_by(table, ["A", "B", "C", "D"], "calm", "cumulative_reward") == ["B", "C", "A"]
    assert ranking_by(table, ["A", "B", "C", "D"], "calm", "net_profit") == ["B", "A"]


def test_agreeing_objectives_say_so():
    table = _table({"A": (10.0, 1.0), "B": (30.0, 3.0), "bound": (99.0, 99.0)})
    note = ranking_note(table, ["A", "B", "bound"], "calm")
    assert "rank the methods alike (B > A)" in note
    assert "bound" not in note  # not an executed method


def test_disagreeing_objectives_give_both_orders():
    table = _table({"plan": (10.0, 98.0), "greedy": (30.0, 95.0)})
    note = ranking_note(table, ["plan", "greedy"], "calm")
    assert "differently" in note
    assert "by the paper's reward greedy > plan" in note
    assert "by net profit plan > greedy" in note
