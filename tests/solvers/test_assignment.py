"""The assignment solvers against scipy, against the OR-Library optima, and on bad input."""

import csv
import multiprocessing
import os
import zlib
from pathlib import Path

import numpy as np
import pytest

from solvers.assignment import (
    EXACT_METHODS,
    METHODS,
    SolverProblem,
    read_orlib_assignment,
    solve_assignment,
)
from study.world.allocation import NO_TARGET

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "instances" / "assign"


def valid(columns: np.ndarray, feasible: np.ndarray) -> bool:
    chosen = columns[columns != NO_TARGET]
    rows = np.flatnonzero(columns != NO_TARGET)
    return len(chosen) == len(set(chosen.tolist())) and bool(feasible[rows, chosen].all())


SHAPES = [(1, 1), (2, 5), (5, 2), (4, 4), (10, 30), (7, 3), (20, 50)]


@pytest.mark.parametrize("method", EXACT_METHODS)
@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("kind", ["ties", "real", "sparse"])
def test_exact_methods_match_scipy(method, shape, kind):
    rng = np.random.default_rng(zlib.crc32(repr((shape, kind)).encode()))
    if kind == "ties":  # few distinct integer values: many optimal assignments
        profit = rng.integers(0, 3, size=shape).astype(float)
        feasible = np.ones(shape, dtype=bool)
    elif kind == "real":
        profit = rng.normal(size=shape) * 10
        feasible = np.ones(shape, dtype=bool)
    else:  # sparse and negative: max cardinality must beat a larger sum with fewer pairs
        profit = rng.normal(size=shape) - 2.0
        feasible = rng.uniform(size=shape) < 0.3
    reference = solve_assignment(profit, feasible, "scipy")
    result = solve_assignment(profit, feasible, method)
    assert result.status == "optimal", result.message
    assert valid(result.columns, feasible)
    assert result.pairs == reference.pairs
    assert result.value == pytest.approx(reference.value, abs=1e-5 * (1 + abs(reference.value)))


@pytest.mark.parametrize("method", METHODS)
def test_no_damaged_node_and_empty_problems_return_a_status(method):
    nothing = solve_assignment(np.zeros((3, 4)), np.zeros((3, 4), dtype=bool), method)
    assert nothing.ok and nothing.pairs == 0 and nothing.value == 0.0
    assert nothing.columns.tolist() == [NO_TARGET] * 3
    no_nodes = solve_assignment(np.zeros((3, 0)), method=method)
    assert no_nodes.ok and no_nodes.columns.tolist() == [NO_TARGET] * 3
    no_auvs = solve_assignment(np.zeros((0, 5)), method=method)
    assert no_auvs.ok and no_auvs.pairs == 0


@pytest.mark.parametrize("method", METHODS)
def test_bad_matrices_return_invalid(method):
    assert solve_assignment(np.array([[1.0, np.nan]]), method=method).status == "invalid"
    assert solve_assignment(np.zeros(3), method=method).status == "invalid"
    mismatch = solve_assignment(np.zeros((2, 2)), np.ones((3, 2), dtype=bool), method)
    assert mismatch.status == "invalid" and "shape" in mismatch.message
    assert solve_assignment(np.zeros((2, 2)), method="magic").status == "invalid"


def test_more_auvs_than_damaged_nodes():
    profit = np.array([[1.0], [5.0], [3.0]])
    for method in METHODS:
        result = solve_assignment(profit, method=method)
        assert result.columns.tolist() == [NO_TARGET, 0, NO_TARGET], method


def test_cpsat_side_constraint_keeps_conflicting_nodes_apart():
    profit = np.array([[10.0, 9.0, 1.0], [9.0, 10.0, 1.0]])
    free = solve_assignment(profit, method="cpsat")
    assert sorted(free.columns.tolist()) == [0, 1]
    apart = solve_assignment(profit, method="cpsat", conflicts=[(0, 1)])
    assert apart.status == "optimal"
    assert 2 in apart.columns.tolist() and not {0, 1} <= set(apart.columns.tolist())
    assert apart.value == pytest.approx(11.0)


def optimal_values() -> dict[str, int]:
    with (BENCH / "optimal.csv").open() as handle:
        return {row["instance"]: int(row["optimal"]) for row in csv.DictReader(handle)}


@pytest.mark.parametrize(
    ("instance", "methods"),
    [
        ("assign100", EXACT_METHODS),
        ("assign200", ("scipy", "ortools", "cvxpy-lp", "cvxpy-milp")),
        ("assign400", ("scipy", "ortools", "cvxpy-lp")),
        ("assign800", ("scipy", "ortools")),
    ],
)
def test_or_library_optima(instance, methods):
    """The larger instances for the slower methods run in `nox -s bench -- solvers`."""
    cost = read_orlib_assignment(BENCH / f"{instance}.txt")
    for method in methods:
        result = solve_assignment(cost, method=method, maximize=False)
        assert result.status == "optimal", (method, result.message)
        assert result.pairs == cost.shape[0]
        assert result.value == optimal_values()[instance], method


def test_bad_instance_files(tmp_path):
    cases = {"empty.txt": "", "words.txt": "2\n1 2 x 4\n", "short.txt": "3\n1 2 3\n",
             "zero.txt": "0\n"}
    messages = {"empty.txt": "empty file", "words.txt": "'x' is not an integer",
                "short.txt": "expected 9 costs for n = 3, found 3", "zero.txt": "n must be >= 1"}
    for name, text in cases.items():
        path = tmp_path / name
        path.write_text(text)
        with pytest.raises(SolverProblem, match=messages[name]):
            read_orlib_assignment(path)
    with pytest.raises(SolverProblem, match="no such file"):
        read_orlib_assignment(tmp_path / "absent.txt")


@pytest.mark.parametrize("allocator", ["ortools", "cpsat", "cvxpy-lp", "cvxpy-milp"])
def test_solver_allocators_drive_the_world_like_the_exact_one(allocator):
    from study.world.config import load_scenario
    from study.world.core import NodeRepairCore

    targets = {}
    for name in ("exact", allocator):
        config = load_scenario("turbulent", allocator=name, n_auvs=3, max_steps=30)
        core = NodeRepairCore(config, 2)
        core.reset([4, 5])
        rng = np.random.default_rng(0)
        trace = []
        for _ in range(30):
            core.step(rng.uniform(-1, 1, size=(2, 3, 2)))
            trace.append(core.target.copy())
        targets[name] = np.stack(trace)
    np.testing.assert_array_equal(targets[allocator], targets["exact"])


def _solve_milp_and_exit() -> None:
    profit = np.random.default_rng(1).random((4, 5))
    result = solve_assignment(profit, np.ones((4, 5), dtype=bool), method="cvxpy-milp")
    os._exit(0 if result.status == "optimal" else 1)


def test_a_forked_child_solves_a_milp_after_its_parent_did():
    """HiGHS's MILP pool does not survive a fork; without the child's own pool its first
    MILP waits for ever (solvers/highs.py)."""
    profit = np.random.default_rng(0).random((4, 5))
    assert solve_assignment(profit, np.ones((4, 5), dtype=bool),
                            method="cvxpy-milp").status == "optimal"
    child = multiprocessing.get_context("fork").Process(target=_solve_milp_and_exit)
    child.start()
    child.join(timeout=60)
    hung = child.is_alive()
    if hung:
        child.kill()
        child.join()
    assert not hung, "the forked child's MILP hung"
    assert child.exitcode == 0
