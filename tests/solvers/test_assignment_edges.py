"""The assignment solvers' edges: CP-SAT's statuses and time limit, side constraints on
columns no AUV can reach, the greedy method's status, the allocator's errors, and the OR-Library
reader's messages word for word."""

from __future__ import annotations

import re

import numpy as np
import pytest
from ortools.sat.python import cp_model

from solvers import assignment
from solvers.assignment import (
    ORLIB_MAX_SIZE,
    _cpsat_status,
    _integer_weights,
    allocate_with,
    read_orlib_assignment,
    solve_assignment,
)
from solvers.inputs import SolverProblem
from study.world.allocation import NO_TARGET


def test_cpsat_statuses_map_to_ours():
    assert _cpsat_status(cp_model.OPTIMAL) == "optimal"
    assert _cpsat_status(cp_model.FEASIBLE) == "feasible"
    assert _cpsat_status(cp_model.UNKNOWN) == "time_limit"
    assert _cpsat_status(cp_model.INFEASIBLE) == "error"  # taking no pair is always feasible
    assert _cpsat_status(cp_model.MODEL_INVALID) == "error"


def test_cpsat_stopped_before_it_starts_says_time_limit_and_assigns_nothing():
    profit = np.random.default_rng(0).random((60, 60))
    stopped = solve_assignment(profit, method="cpsat", time_limit_s=0.0)
    assert stopped.status == "time_limit" and not stopped.ok
    assert stopped.columns.tolist() == [NO_TARGET] * 60 and stopped.value == 0


def test_cpsat_with_time_to_spare_is_optimal():
    profit = np.random.default_rng(1).random((6, 7))
    timed = solve_assignment(profit, method="cpsat", time_limit_s=30.0)
    assert timed.status == "optimal"
    assert timed.value == pytest.approx(solve_assignment(profit, method="scipy").value)


@pytest.mark.parametrize("conflict", [(0, 2), (2, 0)])
def test_a_conflict_with_a_column_no_auv_can_take_changes_nothing(conflict):
    """Column 2 is infeasible for every AUV, so it has no variables; a conflict naming it
    (either side) still solves, to the unconstrained optimum."""
    profit = np.array([[10.0, 1.0, 50.0], [1.0, 10.0, 50.0]])
    feasible = np.array([[True, True, False], [True, True, False]])
    result = solve_assignment(profit, feasible, method="cpsat", conflicts=[conflict])
    assert result.status == "optimal", result.message
    assert result.columns.tolist() == [0, 1] and result.value == pytest.approx(20.0)


def test_the_greedy_method_is_feasible_not_optimal():
    result = solve_assignment(np.array([[3.0, 2.0], [2.0, 0.0]]), method="greedy")
    assert result.status == "feasible" and result.ok
    assert result.columns.tolist() == [0, 1]  # the largest first: 3 + 0, where 2 + 2 = 4 is best


def test_an_allocator_respects_each_worlds_feasibility():
    priority = np.array([[[5.0, 1.0], [4.0, 1.0]], [[5.0, 1.0], [4.0, 1.0]]])
    feasible = np.array([[[True, True], [True, True]], [[False, True], [True, False]]])
    targets = allocate_with("scipy", priority, feasible)
    assert targets.dtype == np.int64
    assert targets.tolist() == [[0, 1], [1, 0]]  # world 1: AUV 0 may not take node 0


def test_an_allocator_whose_solver_fails_names_it_and_why():
    priority = np.array([[[1.0, np.nan]]])
    with pytest.raises(RuntimeError, match=re.escape("allocator cpsat: invalid profits must "
                                                     "be finite")):
        allocate_with("cpsat", priority, np.ones((1, 1, 2), dtype=bool))


def test_a_one_by_one_instance_reads(tmp_path):
    path = tmp_path / "one.txt"
    path.write_text("1\n7\n")
    cost = read_orlib_assignment(path)
    assert cost.dtype == np.float64 and cost.tolist() == [[7.0]]


@pytest.mark.parametrize(("text", "message"), [
    ("1234567890123456789\n", "{f}: n '1234567890123456789' is too large (over 18 digits)"),
    ("2\n1 2 3 12345678901234567890\n",
     "{f}: cost '12345678901234567890' is too large (over 18 digits)"),
    ("2 x\n1 2 3\n", "{f}: cost 'x' is not an integer"),
    ("n\n", "{f}: n 'n' is not an integer"),
    ("0\n", "{f}: n must be >= 1, got 0"),
    (f"{ORLIB_MAX_SIZE + 1}\n", f"{{f}}: n = {ORLIB_MAX_SIZE + 1} exceeds the limit "
     f"{ORLIB_MAX_SIZE} (rows and columns of an assignment instance)"),
])
def test_a_bad_instance_gets_its_one_line_word_for_word(tmp_path, text, message):
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(SolverProblem) as caught:
        read_orlib_assignment(path)
    assert str(caught.value) == message.format(f=path)


@pytest.mark.parametrize("method", ["cvxpy-lp", "cvxpy-milp"])
def test_highs_stopped_before_it_starts_says_time_limit(method):
    profit = np.random.default_rng(0).random((60, 60))
    stopped = solve_assignment(profit, method=method, time_limit_s=0.0)
    assert stopped.status == "time_limit" and stopped.pairs == 0
    timed = solve_assignment(profit[:5, :6], method=method, time_limit_s=30.0)
    assert timed.status == "optimal"


@pytest.mark.parametrize("method", ["scipy", "ortools", "cpsat", "cvxpy-lp", "cvxpy-milp"])
def test_cardinality_first_even_when_one_pair_alone_is_worth_more(method):
    """AUV 1 can only take node 1. Node 1 alone to AUV 0 is worth 10; both AUVs assigned,
    0 + 0. More pairs win: every AUV that can work, works."""
    profit = np.array([[0.0, 10.0], [0.0, 0.0]])
    feasible = np.array([[True, True], [False, True]])
    result = solve_assignment(profit, feasible, method=method)
    assert result.columns.tolist() == [0, 1] and result.value == 0.0


@pytest.mark.parametrize("method", ["scipy", "ortools", "cpsat", "cvxpy-lp", "cvxpy-milp"])
def test_cardinality_first_when_every_profit_is_negative_and_close(method):
    """Profits far below 0 and within 1 of each other: the shift must lift them above 0
    (by their minimum), not only by their spread, or taking no pair looks best."""
    profit = np.array([[-100.0, -99.0], [-99.0, -100.0]])
    result = solve_assignment(profit, method=method)
    assert result.columns.tolist() == [1, 0] and result.value == -198.0


def test_integer_weights_are_exact_below_two_to_the_forty_and_scaled_to_ten_million_else():
    mask = np.array([[True, True, False]])
    exact = _integer_weights(np.array([[1000.0, 2.0**40 - 1, 5.5]]), mask)
    assert exact.dtype == np.int64 and exact[0, :2].tolist() == [1000, 2**40 - 1]
    for top in (2.0**40, 1.5 * 2.0**40):  # at and above the bound: scaled
        scaled = _integer_weights(np.array([[top, top / 2, 0.0]]), mask)
        assert scaled.dtype == np.int64 and scaled[0, :2].tolist() == [10_000_000, 5_000_000]
    fractions = _integer_weights(np.array([[0.5, 0.25, 9.0]]), mask)  # the infeasible 9 aside
    assert fractions.dtype == np.int64 and fractions[0, :2].tolist() == [10_000_000, 5_000_000]


def test_the_greedy_allocator_is_the_greedy_method_not_the_exact_one():
    priority = np.array([[[3.0, 2.0], [2.0, 0.0]]])
    feasible = np.ones((1, 2, 2), dtype=bool)
    assert allocate_with("greedy", priority, feasible).tolist() == [[0, 1]]
    assert allocate_with("scipy", priority, feasible).tolist() == [[1, 0]]


def test_a_cost_beyond_float64s_integers_is_refused_word_for_word(tmp_path):
    path = tmp_path / "huge.txt"
    path.write_text(f"1\n{2**53 + 1}\n")
    with pytest.raises(SolverProblem) as caught:
        read_orlib_assignment(path)
    assert str(caught.value) == (f"{path}: the largest |cost| = {2**53 + 1} exceeds the limit "
                                 f"{2**53} (the solvers compute in float64)")


def test_an_unknown_method_and_a_matrix_of_another_rank_are_invalid_word_for_word():
    unknown = solve_assignment(np.ones((2, 2)), method="simplex")
    assert (unknown.status, unknown.value, unknown.method, unknown.pairs) == \
        ("invalid", 0.0, "simplex", 0)
    assert unknown.columns.dtype == np.int64 and unknown.columns.shape == (0,)
    assert unknown.message == ("unknown method 'simplex' (known: scipy, ortools, cpsat, "
                               "cvxpy-lp, cvxpy-milp, greedy)")
    flat = solve_assignment(np.ones(3), method="cpsat")
    assert (flat.status, flat.value, flat.method, flat.columns.shape) == \
        ("invalid", 0.0, "cpsat", (0,))
    assert flat.columns.dtype == np.int64
    assert flat.message == "profit must be a 2-D matrix, got shape (3,)"


def test_a_solver_that_raises_is_reported_as_an_error_not_raised(monkeypatch):
    def failing(weights, feasible, **_):
        raise ValueError("out of memory")

    monkeypatch.setitem(assignment._SOLVERS, "ortools", failing)
    failed = solve_assignment(np.ones((3, 2)), method="ortools")
    assert (failed.status, failed.method, failed.message, failed.value) == \
        ("error", "ortools", "ortools: out of memory", 0)
    assert failed.columns.dtype == np.int64 and failed.columns.tolist() == [NO_TARGET] * 3


def test_a_solution_records_its_method_its_time_and_no_message():
    solved = solve_assignment(np.array([[1.0, 2.0], [3.0, 1.0]]))
    assert solved.method == "scipy" and solved.message == ""  # scipy: the default
    assert 0.0 <= solved.seconds < 60.0
    empty = solve_assignment(np.ones((2, 3)), np.zeros((2, 3), dtype=bool), method="cpsat")
    assert empty.status == "optimal" and empty.columns.dtype == np.int64
    assert empty.columns.tolist() == [NO_TARGET, NO_TARGET] and empty.value == 0


def test_a_mask_of_zeros_and_ones_means_what_a_boolean_one_does():
    profit = np.array([[1.0, 5.0], [2.0, 1.0]])
    ones_and_zeros = np.array([[1, 0], [1, 1]])
    for method in ("scipy", "cpsat"):
        as_int = solve_assignment(profit, ones_and_zeros, method=method)
        as_bool = solve_assignment(profit, ones_and_zeros.astype(bool), method=method)
        assert as_int.columns.tolist() == as_bool.columns.tolist() == [0, 1], method


def test_equal_profits_still_fill_every_feasible_pair():
    """With every profit equal the spread is 0: the infeasible pairs, weighted 0, must stay
    below the feasible ones, or scipy's full assignment takes one and a pair is lost."""
    feasible = np.array([[True, True], [True, False]])
    for method in ("scipy", "ortools", "cpsat", "cvxpy-lp"):
        result = solve_assignment(np.zeros((2, 2)), feasible, method=method)
        assert result.columns.tolist() == [1, 0], method
