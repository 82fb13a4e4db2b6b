"""The planning model's exact MILP and its LP relaxation (cvxpy + HiGHS), for small instances.

``solve_plan_milp`` is three steps: ``build_plan_milp`` writes the model of a
``RoutingProblem`` as sparse matrices (``PlanMILP``), ``solve_relaxed`` / ``solve_exact``
hand it to HiGHS (``Solved``: status, value, the variables), and ``decode_routes`` reads
the routes back out of the arcs used. The variables, per route k, are x_kab ∈ {0,1} for each
arc a→b (start→customer, start→end, customer→customer, customer→end), then v_kc ∈ {0,1}
(visit), then τ_kc ≥ 0 (arrival time). Constraints: one arc out of the start; in-flow =
out-flow = v_kc at each customer; Σ_k v_kc ≤ 1; MTZ τ_kc ≥ τ_ka + t_ac − (T_k + t_ac)(1 − x_kac)
(and from the start), τ_kc ≤ T_k v_kc. Valid inequalities: Σ_arcs t_ab x_kab ≤ T_k per route,
x_kac + x_kca ≤ (v_ka + v_kc)/2. Objective: Σ score·v − Σ cost·x. Built as sparse matrices so
that cvxpy compiles quickly. (``solvers.planner`` says what the planning model is.)
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from solvers.highs import solve_with_highs
from solvers.orienteering import RoutingProblem

if TYPE_CHECKING:
    import scipy.sparse as sp

Row = dict[int, float]  # column → coefficient of one constraint row
Arc = tuple[int, int, int]  # (route, from, to)


@dataclass(frozen=True)
class MILPResult:
    status: str
    objective: float  # MILP optimum (or incumbent), planning model
    proven_optimal: bool  # False: time limit hit, ``objective`` is only the incumbent
    lp_bound: float  # LP relaxation value: an upper bound of the planning model
    routes: list[list[int]]  # customer indices of the routing problem
    seconds: float


@dataclass(frozen=True)
class _Columns:
    """Where each variable sits in the one vector z: the arcs, then the visits, then the
    arrival times."""

    customers: list[int]  # the routing problem's points that may be visited, in its order
    arcs: list[Arc]
    arc_index: dict[Arc, int]
    n_routes: int

    @property
    def n_customers(self) -> int:
        return len(self.customers)

    @property
    def n_x(self) -> int:
        return len(self.arcs)

    @property
    def n_v(self) -> int:
        return self.n_routes * self.n_customers

    @property
    def n_var(self) -> int:
        return self.n_x + 2 * self.n_v

    def x(self, k: int, a: int, b: int) -> int:
        return self.arc_index[(k, a, b)]

    def v(self, k: int, c_pos: int) -> int:
        return self.n_x + k * self.n_customers + c_pos

    def tau(self, k: int, c_pos: int) -> int:
        return self.n_x + self.n_v + k * self.n_customers + c_pos


@dataclass(frozen=True)
class PlanMILP:
    """The MILP of one routing problem: maximise objective·z subject to a_eq z = eq_rhs,
    a_le z ≤ le_rhs, 0 ≤ z ≤ upper, and the first ``n_integer`` entries of z binary."""

    columns: _Columns
    a_eq: sp.csr_matrix
    eq_rhs: np.ndarray
    a_le: sp.csr_matrix
    le_rhs: np.ndarray
    objective: np.ndarray
    upper: np.ndarray

    @property
    def n_integer(self) -> int:
        return self.columns.n_x + self.columns.n_v


@dataclass(frozen=True)
class Solved:
    """One solve of a ``PlanMILP``: HiGHS's status, the objective's value (NaN if none) and
    the variables (None if none)."""

    status: str
    value: float
    z: np.ndarray | None


NOT_SOLVED = Solved("not solved", math.nan, None)


# ------------------------------------------------------------------------------ build


def _columns(problem: RoutingProblem) -> _Columns:
    customers = [int(c) for c in problem.customers]
    arcs: list[Arc] = []
    for k in range(problem.n_routes):
        s, e = int(problem.start[k]), int(problem.end[k])
        arcs += [(k, s, e)] + [(k, s, c) for c in customers] + [(k, c, e) for c in customers]
        arcs += [(k, a, b) for a in customers for b in customers if a != b]
    return _Columns(customers, arcs, {arc: i for i, arc in enumerate(arcs)}, problem.n_routes)


def _flow_rows(problem: RoutingProblem, col: _Columns) -> tuple[list[Row], list[float]]:
    """The equalities: one arc out of each start; in-flow = out-flow = v_kc."""
    customers = col.customers
    rows: list[Row] = []
    rhs: list[float] = []
    for k in range(problem.n_routes):
        s, e = int(problem.start[k]), int(problem.end[k])
        rows.append({col.x(k, s, b): 1.0 for b in [e, *customers]})
        rhs.append(1.0)
        for pos, c in enumerate(customers):
            into = {col.x(k, a, c): 1.0 for a in [s, *customers] if a != c}
            out = {col.x(k, c, b): 1.0 for b in [e, *customers] if b != c}
            rows += [{**into, col.v(k, pos): -1.0}, {**out, col.v(k, pos): -1.0}]
            rhs += [0.0, 0.0]
    return rows, rhs


def _time_rows(problem: RoutingProblem, col: _Columns) -> tuple[list[Row], list[float]]:
    """The MTZ arrival times of each route, within its budget."""
    customers = col.customers
    rows: list[Row] = []
    rhs: list[float] = []
    for k in range(problem.n_routes):
        s, e = int(problem.start[k]), int(problem.end[k])
        budget = float(problem.budget[k])
        for pos, c in enumerate(customers):
            # τ_kc ≥ t_sc − M(1 − x_ksc)  ⇔  −τ_kc + M x_ksc ≤ M − t_sc
            t_sc = float(problem.travel[s, c])
            big = budget + t_sc
            rows.append({col.tau(k, pos): -1.0, col.x(k, s, c): big})
            rhs.append(big - t_sc)
            for pos_a, a in enumerate(customers):
                if a == c:
                    continue
                t_ac = float(problem.travel[a, c])
                big = budget + t_ac
                rows.append({col.tau(k, pos_a): 1.0, col.tau(k, pos): -1.0,
                             col.x(k, a, c): big})
                rhs.append(big - t_ac)
            rows.append({col.tau(k, pos): 1.0, col.v(k, pos): -budget})  # τ ≤ T v
            rhs.append(0.0)
            # The end is reached within the budget: τ_kc + t_ce ≤ T + M(1 − x_kce).
            t_ce = float(problem.travel[c, e])
            rows.append({col.tau(k, pos): 1.0, col.x(k, c, e): t_ce})
            rhs.append(budget)
    return rows, rhs


def _visit_and_valid_rows(problem: RoutingProblem, col: _Columns
                          ) -> tuple[list[Row], list[float]]:
    """Each customer at most once; then the valid inequalities."""
    customers = col.customers
    n_c = len(customers)
    rows: list[Row] = [{col.v(k, pos): 1.0 for k in range(problem.n_routes)}
                       for pos in range(n_c)]
    rhs = [1.0] * n_c
    # Valid inequalities that the MTZ rows imply only weakly, for a much tighter relaxation:
    # each route's total travel within its budget (a knapsack over its arcs), and no 2-cycles.
    for k in range(problem.n_routes):
        rows.append({i: float(problem.travel[a, b]) for i, (kk, a, b) in enumerate(col.arcs)
                     if kk == k and problem.travel[a, b] > 0})
        rhs.append(float(problem.budget[k]))
        for pos_a, a in enumerate(customers):
            for pos_c in range(pos_a + 1, n_c):
                c = customers[pos_c]
                rows.append({col.x(k, a, c): 1.0, col.x(k, c, a): 1.0,
                             col.v(k, pos_a): -0.5, col.v(k, pos_c): -0.5})
                rhs.append(0.0)
    return rows, rhs


def _matrix(rows: list[Row], n_var: int) -> sp.csr_matrix:
    import scipy.sparse as sp

    data, r_idx, c_idx = [], [], []
    for r, row in enumerate(rows):
        for c, value in row.items():
            r_idx.append(r)
            c_idx.append(c)
            data.append(value)
    return sp.csr_matrix((data, (r_idx, c_idx)), shape=(len(rows), n_var))


def build_plan_milp(problem: RoutingProblem) -> PlanMILP:
    """The MILP of ``problem`` (the module docstring lists its rows)."""
    col = _columns(problem)
    eq_rows, eq_rhs = _flow_rows(problem, col)
    time_rows, time_rhs = _time_rows(problem, col)
    more_rows, more_rhs = _visit_and_valid_rows(problem, col)
    objective = np.zeros(col.n_var)
    for i, (_, a, b) in enumerate(col.arcs):
        objective[i] = -float(problem.cost[a, b])
    for k in range(problem.n_routes):
        for pos, c in enumerate(col.customers):
            objective[col.v(k, pos)] = float(problem.score[c])
    upper = np.concatenate([np.ones(col.n_x + col.n_v),
                            np.repeat(problem.budget, col.n_customers)])
    return PlanMILP(col, _matrix(eq_rows, col.n_var), np.array(eq_rhs),
                    _matrix(time_rows + more_rows, col.n_var), np.array(time_rhs + more_rhs),
                    objective, upper)


# ------------------------------------------------------------------------------ solve


def _solve(milp: PlanMILP, relaxed: bool, time_limit_s: float | None) -> Solved:
    import cvxpy as cp

    z = cp.Variable(len(milp.objective))
    constraints = [milp.a_eq @ z == milp.eq_rhs, milp.a_le @ z <= milp.le_rhs, z >= 0,
                   z <= milp.upper]
    if not relaxed:
        integer = cp.Variable(milp.n_integer, boolean=True)
        constraints.append(z[: milp.n_integer] == integer)
    model = cp.Problem(cp.Maximize(milp.objective @ z), constraints)
    options = {} if time_limit_s is None else {"time_limit": float(time_limit_s)}
    try:
        solve_with_highs(model, **options)
    except cp.error.SolverError as err:
        return Solved("error: " + str(err), math.nan, None)
    value = float(model.value) if model.value is not None else math.nan
    return Solved(str(model.status), value, None if z.value is None else np.asarray(z.value))


def solve_relaxed(milp: PlanMILP) -> Solved:
    """The LP relaxation: its value bounds the planning model from above."""
    return _solve(milp, relaxed=True, time_limit_s=None)


def solve_exact(milp: PlanMILP, time_limit_s: float = 60.0) -> Solved:
    """The MILP itself, within ``time_limit_s`` (then the incumbent, status not optimal)."""
    return _solve(milp, relaxed=False, time_limit_s=time_limit_s)


def decode_routes(milp: PlanMILP, problem: RoutingProblem, z: np.ndarray | None
                  ) -> list[list[int]]:
    """Each route's customers in order, following the arcs that z uses from the start."""
    if z is None:
        return []
    col = milp.columns
    used = z[: col.n_x] > 0.5
    nxt = {(k, a): b for (k, a, b), on in zip(col.arcs, used, strict=True) if on}
    routes: list[list[int]] = []
    for k in range(problem.n_routes):
        route, here = [], int(problem.start[k])
        while (k, here) in nxt and nxt[(k, here)] != int(problem.end[k]):
            here = nxt[(k, here)]
            route.append(here)
        routes.append(route)
    return routes


def solve_plan_milp(problem: RoutingProblem, time_limit_s: float = 60.0,
                    relaxation_only: bool = False) -> MILPResult:
    """Exact planning MILP and its LP relaxation (cvxpy + HiGHS; the module docstring gives
    the model). With ``relaxation_only`` only the relaxation is solved: ``lp_bound`` is then
    the answer, and the MILP's fields say "not solved"."""
    started = time.perf_counter()
    milp = build_plan_milp(problem)
    lp = solve_relaxed(milp)
    exact = NOT_SOLVED if relaxation_only else solve_exact(milp, time_limit_s)
    return MILPResult(status=exact.status, objective=exact.value,
                      proven_optimal=exact.status == "optimal", lp_bound=lp.value,
                      routes=decode_routes(milp, problem, exact.z),
                      seconds=time.perf_counter() - started)
