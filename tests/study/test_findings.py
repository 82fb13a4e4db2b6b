"""The report's findings are generated from its test-set tables, and the README quotes the
committed quick report's findings as they are generated again from its own files."""

from __future__ import annotations

import math
import re
from pathlib import Path
from types import SimpleNamespace

import pandas as pd
import pytest

from study.report import findings_of_report
from study.report_protocol import (
    NEAREST_CONTROLLER,
    TUNED_CONTROLLER,
    controller_reference,
    findings,
    strongest_controller,
)

ROOT = Path(__file__).resolve().parents[2]


def _runs(offsets: dict[str, float]) -> tuple[SimpleNamespace, dict]:
    """Learners whose every episode is the tuned controller's plus an offset, 2 seeds × 3
    episodes, and the plan 10 points above the controller."""
    base = [[90.0, 80.0, 85.0], [70.0, 95.0, 75.0]]
    methods = {TUNED_CONTROLLER: 0.0, "LNS plan": 10.0, **offsets}
    rows = [{"method": m, "scenario": "calm", "seed": s, "episode": e,
             "episode_seed": 3 * (10 * s + e) + 2, "net_profit": v + offset}
            for m, offset in methods.items() for s, seed_scores in enumerate(base)
            for e, v in enumerate(seed_scores)]
    episodes = pd.DataFrame(rows)
    table = {(m, "calm", "net_profit"): (float(g["net_profit"].mean()),) * 3
             for m, g in episodes.groupby("method")}
    config = {"methods": list(methods), "seeds": [0, 1], "episodes": 3,
              "episode_set": "test", "name": "t"}
    return SimpleNamespace(table_episodes=episodes, config=config), table


def test_the_sentence_follows_the_tables():
    runs, table = _runs({"MAISAC": 2.0, "BC": -3.0})
    [said] = findings(runs, ["calm"], table, ["MAISAC", "BC"], {"calm": [1.0, 1.0]})
    assert said.startswith("`calm` (test episodes): the best learner by net profit is MAISAC")
    assert ". Against the greedy controller (tuned) at 1 m/s on every seed" in said
    # each sentence short enough to read (the README quotes them)
    assert all(len(sentence.split()) < 60 for sentence in re.split(r"\. (?=[A-Z])", said))
    assert "ahead of it: MAISAC (+2.00 [+2.00, +2.00])" in said
    assert "behind it: BC (-3.00 [-3.00, -3.00])" in said
    plan = table[("LNS plan", "calm", "net_profit")][0]
    best = table[("MAISAC", "calm", "net_profit")][0]
    assert f"reaches {best / plan:.3f} of the LNS plan's {plan:.2f}" in said


def test_a_rerun_that_changes_the_ranking_changes_the_words():
    runs, table = _runs({"MAISAC": -3.0, "BC": 2.0})
    [said] = findings(runs, ["calm"], table, ["MAISAC", "BC"], {"calm": [0.75, 1.0]})
    assert "best learner by net profit is BC" in said
    assert "ahead of it: BC" in said and "behind it: MAISAC" in said
    assert "at 0.75 / 1 m/s (seed by seed)" in said


def test_the_reference_is_the_tuned_controller_where_the_study_has_it():
    assert controller_reference(["MAISAC", "greedy controller", TUNED_CONTROLLER]) == \
        TUNED_CONTROLLER
    assert controller_reference(["MAISAC", "greedy controller"]) == "greedy controller"


def test_against_a_stronger_nearest_node_rule_word_for_word():
    """The reference is the strongest scripted controller (here the nearest-node rule: no
    cruise named), and the share of its gap to the plan is the best learner's."""
    runs, table = _runs({NEAREST_CONTROLLER: 4.0, "BC": 6.0})  # the tuned one's 82.50 + 4, + 6
    said = findings(runs, ["calm"], table, ["BC"], {"calm": [1.0, 1.0]})
    assert said == [
        "`calm` (test episodes): the best learner by net profit is BC (88.50 IQM). Against the "
        "nearest-node controller, episode for episode (mean Δ net profit [95%]), ahead of it: "
        "BC (+2.00 [+2.00, +2.00]). The best learner reaches 0.957 of the LNS plan's 92.50 and "
        "closes 33% of its lead over the nearest-node controller."]


def test_a_weaker_nearest_node_rule_leaves_the_tuned_controller_the_reference():
    runs, table = _runs({NEAREST_CONTROLLER: -4.0, "BC": 2.0})
    assert strongest_controller(runs.config["methods"], table, "calm") == TUNED_CONTROLLER
    [said] = findings(runs, ["calm"], table, ["BC"], {"calm": [1.0, 1.0]})
    assert "Against the greedy controller (tuned) at 1 m/s on every seed," in said
    assert said.endswith("closes 20% of its lead over the greedy controller (tuned).")


def test_without_any_controller_in_the_tables_the_reference_is_the_studys():
    methods = ["BC", "greedy controller", TUNED_CONTROLLER]
    assert strongest_controller(methods, {}, "calm") == TUNED_CONTROLLER


def test_a_scenario_without_learners_is_skipped_and_the_next_one_said():
    runs, table = _runs({"BC": 2.0})
    said = findings(runs, ["rough", "calm"], table, ["BC"], {})
    assert len(said) == 1 and said[0].startswith("`calm` ")


@pytest.mark.parametrize("plan", [None, (0.0, -1.0, 1.0), (math.nan, 1.0, 2.0)])
def test_no_share_of_the_plan_without_a_plan_figure(plan):
    """No plan, a plan of IQM 0 or NaN: the sentence stops after the paired comparison."""
    runs, table = _runs({"BC": 2.0})
    key = ("LNS plan", "calm", "net_profit")
    if plan is None:
        del table[key]
    else:
        table[key] = plan
    [said] = findings(runs, ["calm"], table, ["BC"], {"calm": [1.0, 1.0]})
    assert said.endswith("ahead of it: BC (+2.00 [+2.00, +2.00]).")


def _readme_block() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    found = re.search(r"<!-- findings: reports/quick -->\n(.*?)<!-- /findings -->", text,
                      re.DOTALL)
    assert found, "README.md has no <!-- findings: reports/quick --> block"
    return found.group(1)


def test_the_committed_quick_report_states_what_its_own_files_give():
    folder = ROOT / "reports" / "quick"
    generated = findings_of_report(folder)
    assert (folder / "findings.md").read_text(encoding="utf-8") == generated
    assert _readme_block() == generated, (
        "README.md's findings differ from reports/quick's: copy reports/quick/findings.md "
        "between the README's findings markers")
