"""The share of the controller-to-plan gap a learner closes (the report's gap table)."""

import math

from study.report_protocol import MIN_GAP, REFERENCE_METHOD, gap_share


def _table(learner: float, controller: float, plan: float) -> dict:
    return {("BC", "rush", "net_profit"): (learner, 0.0, 0.0),
            ("greedy controller (tuned)", "rush", "net_profit"): (controller, 0.0, 0.0),
            (REFERENCE_METHOD, "rush", "net_profit"): (plan, 0.0, 0.0)}


def test_the_share_is_the_learners_part_of_the_gap():
    assert gap_share(_table(75.0, 70.0, 90.0), "BC", "greedy controller (tuned)", "rush") == 0.25
    assert gap_share(_table(60.0, 70.0, 90.0), "BC", "greedy controller (tuned)",
                     "rush") == -0.5  # behind the controller
    assert gap_share(_table(90.0, 70.0, 90.0), "BC", "greedy controller (tuned)", "rush") == 1.0


def test_no_share_where_the_plan_barely_leads_or_a_figure_is_missing():
    small = _table(71.0, 70.0, 70.0 + MIN_GAP)
    assert math.isnan(gap_share(small, "BC", "greedy controller (tuned)", "rush"))
    assert math.isnan(gap_share(_table(75.0, 70.0, 90.0), "IQL", "greedy controller (tuned)",
                                "rush"))


def test_the_strongest_controller_is_the_reference_where_the_study_has_several():
    from study.report_protocol import NEAREST_CONTROLLER, strongest_controller

    table = _table(75.0, 70.0, 90.0)
    methods = ["BC", "greedy controller (tuned)", NEAREST_CONTROLLER, REFERENCE_METHOD]
    assert strongest_controller(methods, table, "rush") == "greedy controller (tuned)"
    table[(NEAREST_CONTROLLER, "rush", "net_profit")] = (82.0, 0.0, 0.0)
    assert strongest_controller(methods, table, "rush") == NEAREST_CONTROLLER
    # Against it the learner is behind: a stronger reference only shrinks its lead.
    assert gap_share(table, "BC", NEAREST_CONTROLLER, "rush") == (75.0 - 82.0) / (90.0 - 82.0)
    assert strongest_controller(methods[:2], table, "rush") == "greedy controller (tuned)"


def test_a_rule_with_the_exact_allocator_can_be_the_strongest_controller():
    from study.report_protocol import (
        EXACT_ALLOCATOR_TWINS,
        NEAREST_CONTROLLER,
        strongest_controller,
    )

    exact = "nearest-node controller (exact allocator)"
    assert EXACT_ALLOCATOR_TWINS[exact] == NEAREST_CONTROLLER
    table = _table(75.0, 70.0, 90.0)
    table[(NEAREST_CONTROLLER, "rush", "net_profit")] = (82.0, 0.0, 0.0)
    table[(exact, "rush", "net_profit")] = (84.0, 0.0, 0.0)
    methods = ["BC", "greedy controller (tuned)", NEAREST_CONTROLLER, exact, REFERENCE_METHOD]
    assert strongest_controller(methods, table, "rush") == exact
    # A study that does not fly the twin is not measured against it.
    assert strongest_controller(methods[:3], table, "rush") == NEAREST_CONTROLLER
