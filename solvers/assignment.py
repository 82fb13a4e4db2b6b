"""Exact and heuristic solvers of the per-step assignment (Eqs. 12-13, profits from Eq. 2).

Every method solves the same problem: given a profit matrix [N, M] (AUVs × damaged nodes) and a
feasibility mask, choose pairs so that each row and each column is used at most once, making
*as many pairs as possible* and, among those, maximising the summed profit (for a cost matrix,
``maximize=False``). Methods:

- ``scipy``: ``scipy.optimize.linear_sum_assignment`` (the reference);
- ``ortools``: OR-Tools ``SimpleLinearSumAssignment`` on integer-scaled profits, padded to a
  square matrix (on a rectangular one it reports INFEASIBLE, and reading its result then
  crashes the process);
- ``cpsat``: OR-Tools CP-SAT, which also takes side constraints: ``conflicts`` lists pairs of
  columns that may not both be taken (e.g. nodes closer than the safety distance);
- ``cvxpy-lp``: the LP relaxation in cvxpy, integral by total unimodularity of the bipartite
  matching polytope, solved by HiGHS's simplex so that it returns a vertex;
- ``cvxpy-milp``: the same model with boolean variables, HiGHS branch and bound;
- ``greedy``: the world's greedy allocator.

The cardinality-first objective is one weighted problem: every feasible pair's profit is shifted
up by a constant K larger than any total a rearrangement can gain, so one more pair always wins.
Bad input (non-finite profits, a shape mismatch) and empty problems return a status, never an
exception from inside a solver. Each method also plugs into the environment as an allocator
(``allocator = "ortools"`` etc. in a scenario).
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from scipy.optimize import linear_sum_assignment

from solvers.highs import solve_with_highs
from solvers.inputs import SolverProblem, check_at_most, file_label, read_text, shown
from study.world.allocation import NO_TARGET, greedy_allocation

Method = Literal["scipy", "ortools", "cpsat", "cvxpy-lp", "cvxpy-milp", "greedy"]
METHODS: tuple[Method, ...] = ("scipy", "ortools", "cpsat", "cvxpy-lp", "cvxpy-milp", "greedy")
EXACT_METHODS: tuple[Method, ...] = ("scipy", "ortools", "cpsat", "cvxpy-lp", "cvxpy-milp")
Status = Literal["optimal", "feasible", "time_limit", "invalid", "error"]


@dataclass(frozen=True)
class Assignment:
    """A solution: for each row its column (or -1), the summed profit, how it was found."""

    status: Status
    columns: np.ndarray  # [N] int, -1 = unassigned
    value: float  # Σ profit over the chosen pairs (in the caller's sign)
    method: str
    seconds: float = 0.0
    message: str = ""
    pairs: int = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "pairs", int((self.columns != NO_TARGET).sum()))

    @property
    def ok(self) -> bool:
        return self.status in ("optimal", "feasible")


# ------------------------------------------------------------------------------ the weights


def _cardinality_weights(profit: np.ndarray, feasible: np.ndarray) -> np.ndarray:
    """Shift feasible profits so that any assignment with more pairs has a larger total."""
    n_pairs = min(profit.shape)
    values = profit[feasible]
    spread = float(values.max() - values.min()) if values.size else 0.0
    shift = -float(values.min()) + spread * (n_pairs + 1) + 1.0 if values.size else 0.0
    return np.where(feasible, profit + shift, 0.0)


def _integer_weights(weights: np.ndarray, feasible: np.ndarray) -> np.ndarray:
    """Integer weights for OR-Tools: exact when the feasible inputs are integers below 2^40
    (n·2^40 still fits int64 for n up to 8 million), else scaled so that the largest is 10^7."""
    values = weights[feasible]
    if values.size and np.all(values == np.round(values)) and values.max() < 2**40:
        return np.round(weights).astype(np.int64)
    top = float(values.max()) if values.size else 1.0
    return np.round(weights * (1e7 / max(top, 1e-300))).astype(np.int64)


# ------------------------------------------------------------------------------ methods


def _scipy(weights: np.ndarray, feasible: np.ndarray, **_: object) -> tuple[Status, np.ndarray]:
    rows, cols = linear_sum_assignment(weights, maximize=True)
    columns = np.full(weights.shape[0], NO_TARGET, dtype=np.int64)
    keep = feasible[rows, cols]
    columns[rows[keep]] = cols[keep]
    return "optimal", columns


def _ortools(weights: np.ndarray, feasible: np.ndarray, **_: object) -> tuple[Status, np.ndarray]:
    from ortools.graph.python import linear_sum_assignment as ort_lsa

    n_rows, n_cols = weights.shape
    integer = _integer_weights(weights, feasible)
    # SimpleLinearSumAssignment needs a perfect matching on a square graph (on a rectangular
    # one it reports INFEASIBLE). Padding sparsely keeps it fast: left = rows + one stand-in per
    # column, right = columns + one "unassigned" slot per row. Row r may take a feasible column
    # (cost −weight) or its own slot (0); column c's stand-in takes c (0) or any slot (0).
    # Every real assignment extends to a perfect matching of the same cost, and back.
    size = n_rows + n_cols
    real_rows, real_cols = np.nonzero(feasible)
    slot_of_row = n_cols + np.arange(n_rows)
    stand_in = n_rows + np.arange(n_cols)
    tails = [real_rows, np.arange(n_rows), stand_in, np.repeat(stand_in, n_rows)]
    heads = [real_cols, slot_of_row, np.arange(n_cols), np.tile(slot_of_row, n_cols)]
    costs = [-integer[real_rows, real_cols], np.zeros(n_rows, np.int64),
             np.zeros(n_cols, np.int64), np.zeros(n_cols * n_rows, np.int64)]
    solver = ort_lsa.SimpleLinearSumAssignment()
    solver.add_arcs_with_cost(np.concatenate(tails), np.concatenate(heads), np.concatenate(costs))
    status = solver.solve()
    columns = np.full(n_rows, NO_TARGET, dtype=np.int64)
    # The padded graph always has a perfect matching (every row its slot, every stand-in its
    # column), so a failed solve is the solver's fault. Never read right_mate after one: it
    # crashes.
    if status != solver.OPTIMAL:
        return "error", columns
    assert solver.num_nodes() == size
    for row in range(n_rows):
        col = solver.right_mate(row)
        if col < n_cols:
            columns[row] = col
    return "optimal", columns


def _cpsat(
    weights: np.ndarray,
    feasible: np.ndarray,
    conflicts: list[tuple[int, int]] | None = None,
    time_limit_s: float | None = None,
    **_: object,
) -> tuple[Status, np.ndarray]:
    from ortools.sat.python import cp_model

    n_rows = weights.shape[0]
    integer = _integer_weights(weights, feasible)
    model = cp_model.CpModel()
    rows, cols = np.nonzero(feasible)
    pairs = {(r, c): model.new_bool_var(f"x{r}_{c}") for r, c in zip(rows, cols, strict=True)}
    for r in range(n_rows):
        model.add_at_most_one(v for (row, _), v in pairs.items() if row == r)
    by_col: dict[int, list] = {}
    for (_, c), v in pairs.items():
        by_col.setdefault(int(c), []).append(v)
    for variables in by_col.values():
        model.add_at_most_one(variables)
    for a, b in conflicts or ():
        model.add(sum(by_col.get(a, [])) + sum(by_col.get(b, [])) <= 1)
    model.maximize(sum(int(integer[r, c]) * v for (r, c), v in pairs.items()))
    solver = cp_model.CpSolver()
    solver.parameters.num_workers = 1  # deterministic
    if time_limit_s is not None:
        solver.parameters.max_time_in_seconds = float(time_limit_s)
    status = _cpsat_status(solver.solve(model))
    columns = np.full(n_rows, NO_TARGET, dtype=np.int64)
    if status in ("optimal", "feasible"):
        for (r, c), v in pairs.items():
            if solver.boolean_value(v):
                columns[r] = c
    return status, columns


def _cpsat_status(result: int) -> Status:
    """CP-SAT's answer as a status. Taking no pair satisfies every constraint of the model, so
    it is never infeasible: without a solution the time limit stopped it, and an infeasible or
    invalid model is a fault of the model's construction."""
    from ortools.sat.python import cp_model

    statuses: dict[int, Status] = {cp_model.OPTIMAL: "optimal", cp_model.FEASIBLE: "feasible",
                                   cp_model.UNKNOWN: "time_limit"}
    return statuses.get(result, "error")


def _cvxpy(
    weights: np.ndarray, feasible: np.ndarray, integral: bool,
    time_limit_s: float | None = None, **_: object,
) -> tuple[Status, np.ndarray]:
    import cvxpy as cp

    n_rows, n_cols = weights.shape
    x = cp.Variable((n_rows, n_cols), boolean=integral, nonneg=not integral)
    constraints = [
        cp.sum(x, axis=1) <= 1,
        cp.sum(x, axis=0) <= 1,
        x <= feasible.astype(float),
    ]
    problem = cp.Problem(cp.Maximize(cp.sum(cp.multiply(weights, x))), constraints)
    # HiGHS solves the LP by simplex (plus crossover if it used interior point), so it returns a
    # vertex of the polytope, which total unimodularity makes integral; checked below.
    options: dict[str, object] = {}
    if time_limit_s is not None:
        options["time_limit"] = float(time_limit_s)
    try:
        solve_with_highs(problem, **options)
    except cp.error.SolverError as err:
        raise RuntimeError(str(err)) from None
    columns = np.full(n_rows, NO_TARGET, dtype=np.int64)
    # Taking no pair is feasible, so the model is never infeasible: short of a solution, either
    # HiGHS's time limit stopped it (cvxpy's "user_limit") or it failed.
    if problem.status == cp.USER_LIMIT:
        return "time_limit", columns
    if problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or x.value is None:
        return "error", columns
    values = np.asarray(x.value)
    if not np.allclose(values, np.round(values), atol=1e-6):
        return "error", columns  # a fractional LP solution would break the TU argument
    for r, c in zip(*np.nonzero(np.round(values) > 0.5), strict=True):
        columns[r] = c
    return "optimal", columns


def _greedy(weights: np.ndarray, feasible: np.ndarray, **_: object) -> tuple[Status, np.ndarray]:
    return "feasible", greedy_allocation(weights[None], feasible[None])[0]


_SOLVERS = {
    "scipy": _scipy,
    "ortools": _ortools,
    "cpsat": _cpsat,
    "cvxpy-lp": lambda w, f, **kw: _cvxpy(w, f, integral=False, **kw),
    "cvxpy-milp": lambda w, f, **kw: _cvxpy(w, f, integral=True, **kw),
    "greedy": _greedy,
}


def solve_assignment(
    profit: np.ndarray,
    feasible: np.ndarray | None = None,
    method: Method = "scipy",
    *,
    maximize: bool = True,
    conflicts: list[tuple[int, int]] | None = None,
    time_limit_s: float | None = None,
) -> Assignment:
    """Solve one assignment problem; see the module docstring for the objective."""
    start = time.perf_counter()
    profit = np.asarray(profit, dtype=np.float64)

    def result(status: Status, columns: np.ndarray, message: str = "") -> Assignment:
        chosen = columns != NO_TARGET
        value = float(profit[np.flatnonzero(chosen), columns[chosen]].sum()) if chosen.any() else 0
        return Assignment(status, columns, value, method, time.perf_counter() - start, message)

    if method not in _SOLVERS:
        return Assignment("invalid", np.zeros(0, dtype=np.int64), 0.0, method,
                          message=f"unknown method '{method}' (known: {', '.join(METHODS)})")
    if profit.ndim != 2:
        return Assignment("invalid", np.zeros(0, dtype=np.int64), 0.0, method,
                          message=f"profit must be a 2-D matrix, got shape {profit.shape}")
    n_rows = profit.shape[0]
    feasible = np.ones(profit.shape, dtype=bool) if feasible is None else np.asarray(feasible, bool)
    if feasible.shape != profit.shape:
        return result("invalid", np.full(n_rows, NO_TARGET),
                      f"feasible mask shape {feasible.shape} != profit shape {profit.shape}")
    if not np.all(np.isfinite(profit[feasible])):
        return result("invalid", np.full(n_rows, NO_TARGET), "profits must be finite")
    if not feasible.any():  # nothing to assign (e.g. no damaged node): trivially optimal
        return result("optimal", np.full(n_rows, NO_TARGET, dtype=np.int64))
    signed = profit if maximize else -profit
    weights = _cardinality_weights(signed, feasible)
    try:
        status, columns = _SOLVERS[method](
            weights, feasible, conflicts=conflicts, time_limit_s=time_limit_s
        )
    except Exception as err:  # a solver failing on valid input is reported, not raised
        return result("error", np.full(n_rows, NO_TARGET, dtype=np.int64), f"{method}: {err}")
    return result(status, columns)


# ------------------------------------------------------------------------------ files


# What an OR-Library file may declare. The largest published instance is assign800; the exact
# methods grow as n^2 (cvxpy-lp needs about 1.2 GB at n = 800), so 2000 still fits in memory.
ORLIB_MAX_SIZE = 2000
ORLIB_MAX_BYTES = 64 * 2**20  # 2000^2 costs of up to 15 characters each
ORLIB_MAX_COST = 2**53  # integers beyond it are not exact as the float64 the solvers use
_INTEGER = re.compile(r"[+-]?0*[0-9]{1,18}")  # ASCII digits, few enough for int64
_LONG_INTEGER = re.compile(r"[+-]?[0-9]+")


def _integers(label: str, tokens: list[str], what: str) -> np.ndarray:
    """The tokens as int64, or a SolverProblem naming the first that is not a small integer."""
    bad = next((token for token in tokens if _INTEGER.fullmatch(token) is None), None)
    if bad is None:
        return np.array([int(token) for token in tokens], dtype=np.int64)
    if _LONG_INTEGER.fullmatch(bad):
        raise SolverProblem(f"{label}: {what} {shown(bad)} is too large (over 18 digits)")
    raise SolverProblem(f"{label}: {what} {shown(bad)} is not an integer")


def read_orlib_assignment(path: str | Path) -> np.ndarray:
    """An OR-Library assignment instance: n, then the n×n costs row by row (rows may wrap)."""
    label = file_label(path)
    tokens = read_text(path, ORLIB_MAX_BYTES).split()
    if not tokens:
        raise SolverProblem(f"{label}: empty file (expected n followed by n*n costs)")
    n = int(_integers(label, tokens[:1], "n")[0])
    if n < 1:
        raise SolverProblem(f"{label}: n must be >= 1, got {n}")
    check_at_most(label, "n", n, ORLIB_MAX_SIZE, "rows and columns of an assignment instance")
    if len(tokens) - 1 != n * n:
        raise SolverProblem(f"{label}: expected {n * n} costs for n = {n}, found {len(tokens) - 1}")
    costs = _integers(label, tokens[1:], "cost")
    check_at_most(label, "the largest |cost|", int(np.abs(costs).max()), ORLIB_MAX_COST,
                  "the solvers compute in float64")
    return costs.astype(np.float64).reshape(n, n)


# ------------------------------------------------------------------------------ allocators


def allocate_with(method: Method, priority: np.ndarray, feasible: np.ndarray) -> np.ndarray:
    """``method`` as an allocator of the world: priorities [B, N, M] → targets [B, N]
    (registered as ``allocator = "<method>"`` by ``solvers.contest``)."""
    targets = np.full(priority.shape[:2], NO_TARGET, dtype=np.int64)
    for w in range(priority.shape[0]):
        solution = solve_assignment(priority[w], feasible[w], method)
        if not solution.ok:
            raise RuntimeError(f"allocator {method}: {solution.status} {solution.message}")
        targets[w] = solution.columns
    return targets
