"""Team orienteering: m routes, each within a budget, collecting as much score as possible.

One solver serves the plain Team Orienteering Problem (Chao, Golden & Wasil 1996: Euclidean
lengths, one budget tmax per route, both depots fixed) and the node-repair planner of
``solvers.planner`` (travel time with service time as the budget, energy as a cost). It works on
a ``RoutingProblem``:

    maximise  Σ_{visited customers} score_i  −  Σ_{arcs used} cost_ij
    s.t.      each route k runs start_k → customers → end_k with Σ travel_ij ≤ budget_k,
              each customer visited at most once.

For the TOP, travel = Euclidean length and cost = 10⁻⁶ × length (a tie-break that prefers the
shorter of two solutions with the same score, which frees budget for later insertions).

The search is a large-neighbourhood search with simulated-annealing acceptance, compiled with
numba (``solvers.lns_kernels``). Each iteration removes a few customers (at random, a run of one
route, or the customers around a random one), re-inserts unvisited customers greedily by
(score − added cost) / added travel with random noise, shortens every route by 2-opt and relocation
(exact deltas for asymmetric matrices via prefix sums), and accepts the result by the annealing
rule. Several independent searches run on threads (one per core) and the best is kept. With a
fixed ``iterations`` the result is a function of the seed; with a time limit it also depends on
the machine's speed.
"""

from __future__ import annotations

import itertools
import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from solvers.inputs import SolverProblem, check_at_most, file_label, read_text, shown
from solvers.lns_kernels import EPS as EPS  # re-exported: its old import path
from solvers.lns_kernels import improve_routes, route_sums, routes_objective, run_search
from study.world.seeding import SOLVER_WORKER_STRIDE, solver_worker_seed

TIE_BREAK = 1e-6  # cost per unit length in the TOP: far below one unit of score
ORTOOLS_SAFEGUARD_S = 30.0  # time cap of a solution-limited OR-Tools run (never reached)
RESTART_AFTER = 2000  # iterations without a new best before going back to the best
TEMPERATURE_START, TEMPERATURE_END = 4.0, 0.05  # × the mean customer score
SEED_STRIDE = SOLVER_WORKER_STRIDE  # worker w of a run with seed s: numba stream s * 1000 + w
MAX_SEED = 2**32 // SEED_STRIDE - 1  # numba's seeds are 32-bit: larger ones wrap onto smaller


@dataclass(frozen=True)
class RoutingProblem:
    """A prize-collecting multi-route problem (see the module docstring)."""

    score: np.ndarray  # [n] (0 for depots)
    travel: np.ndarray  # [n, n] counts against the budget
    cost: np.ndarray  # [n, n] subtracted from the objective
    customers: np.ndarray  # [c] indices of the points that may be visited
    start: np.ndarray  # [m] start point of each route
    end: np.ndarray  # [m] end point of each route
    budget: np.ndarray  # [m]

    @property
    def n_routes(self) -> int:
        return int(self.start.shape[0])


@dataclass(frozen=True)
class RoutingSolution:
    routes: list[list[int]]  # customers of each route, in order (no depots)
    objective: float  # Σ score − Σ cost
    score: float  # Σ score
    travel: list[float]  # per route
    iterations: int
    seconds: float


# ------------------------------------------------------------------------------ driver
# (the compiled search itself is solvers/lns_kernels.py)


class _Search:
    """One independent search: its own arrays and random stream."""

    def __init__(self, problem: RoutingProblem, initial: list[list[int]] | None) -> None:
        n = problem.travel.shape[0]
        m = problem.n_routes
        self.problem = problem
        self.seq = np.zeros((m, max(len(problem.customers), 1) + 1), dtype=np.int64)
        self.count = np.zeros(m, dtype=np.int64)
        self.where = np.full(n, -1, dtype=np.int64)
        for k, route in enumerate(initial or []):
            for t, u in enumerate(route):
                self.seq[k, t] = u
                self.where[u] = k
            self.count[k] = len(route)
        self.used = np.array([route_sums(self.seq, self.count, k, problem.start, problem.end,
                                          problem.travel) for k in range(m)])
        prefix = np.zeros((4, self.seq.shape[1] + 2))
        improve_routes(self.seq, self.count, self.used, self.where, problem.customers,
                       problem.start, problem.end, problem.budget, problem.score, problem.travel,
                       problem.cost, 0.0, 1.0, prefix)
        self.best_seq = self.seq.copy()
        self.best_count = self.count.copy()
        self.best_value = np.array([self.objective()])
        self.iterations = 0

    def objective(self) -> float:
        p = self.problem
        return float(routes_objective(self.seq, self.count, p.start, p.end, p.score, p.cost))

    def run(self, iterations: int, t_start: float, t_end: float, seed: int) -> None:
        p = self.problem
        run_search(self.seq, self.count, self.used, self.where, p.customers, p.start, p.end,
                   p.budget, p.score, p.travel, p.cost, iterations, t_start, t_end, seed,
                   self.best_seq, self.best_count, self.best_value, RESTART_AFTER)
        self.iterations += iterations

    def best_routes(self) -> list[list[int]]:
        return [self.best_seq[k, : self.best_count[k]].tolist() for k in range(len(self.count))]


def solve_routing(
    problem: RoutingProblem,
    *,
    time_limit_s: float | None = 10.0,
    iterations: int | None = None,
    seed: int = 0,
    workers: int | None = None,
    initial: list[list[int]] | None = None,
    ortools_seconds: float = 0.0,
    ortools_solutions: int = 0,
) -> RoutingSolution:
    """Run the search for ``time_limit_s`` seconds in all (or exactly ``iterations`` per
    worker), starting from ``initial`` routes, or from OR-Tools routing given
    ``ortools_seconds`` of the budget (or until it has found ``ortools_solutions`` solutions:
    reproducible), or from a greedy construction. The search's compiled code is loaded (or,
    the first time on a machine, compiled) before the clock starts."""
    if iterations is None and not math.isfinite(time_limit_s or 0.0):
        raise ValueError(f"time_limit_s must be finite, got {time_limit_s}")  # it would never end
    if iterations is not None and iterations < 0:
        raise ValueError(f"iterations must be >= 0, got {iterations}")
    if workers is not None and workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    _ensure_compiled()
    started = time.perf_counter()
    problem = _reachable_only(problem)
    if initial is None and ortools_solutions > 0 and len(problem.customers):
        initial = ortools_routes(problem, ORTOOLS_SAFEGUARD_S, solution_limit=ortools_solutions)
    elif initial is None and ortools_seconds > 0 and len(problem.customers):
        initial = ortools_routes(problem, ortools_seconds)
    n_workers = workers or max(1, min(os.cpu_count() or 1, 4))
    searches = [_Search(problem, initial) for _ in range(n_workers)]
    scale = max(float(np.mean(problem.score[problem.customers])) if len(problem.customers) else 1,
                1e-9)
    # Annealing temperatures in units of the mean customer score (tuned on the TOP set).
    t_start, t_end = TEMPERATURE_START * scale, TEMPERATURE_END * scale
    if iterations is not None:
        chunks = [(iterations, t_start, t_end)]
    else:
        chunks = None

    def work(index: int) -> None:
        search = searches[index]
        worker_seed = solver_worker_seed(seed, index)
        if chunks is not None:
            for round_index, (its, a, b) in enumerate(chunks):
                search.run(its, a, b, worker_seed + round_index)
            return
        # A small margin for the last chunk and for reading the result back.
        deadline = started + float(time_limit_s or 0.0) * 0.995 - 0.02
        round_index = 0
        chunk = 50
        while True:
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                break
            # The temperature follows the share of the time budget already used.
            frac = 1.0 - remaining / max(float(time_limit_s or 1.0), 1e-9)
            a = t_start * (t_end / t_start) ** frac
            tick = time.perf_counter()
            search.run(chunk, a, max(a * 0.97, t_end), worker_seed + round_index)
            spent = time.perf_counter() - tick
            round_index += 1
            # Aim for about 0.05 s per chunk so the deadline is kept.
            chunk = int(max(10, min(5000, chunk * 0.05 / max(spent, 1e-4))))

    if n_workers == 1:
        work(0)
    else:
        with ThreadPoolExecutor(n_workers) as pool:
            list(pool.map(work, range(n_workers)))
    best = max(searches, key=lambda s: s.best_value[0])
    routes = best.best_routes()
    score = float(sum(problem.score[u] for route in routes for u in route))
    travel = [_path_sum(problem.travel, problem.start[k], route, problem.end[k])
              for k, route in enumerate(routes)]
    return RoutingSolution(routes, float(best.best_value[0]), score, travel,
                           sum(s.iterations for s in searches), time.perf_counter() - started)


_COMPILED = False


def _ensure_compiled() -> None:
    """Compile (or load from numba's cache) the search on a two-customer problem, once per
    process, so that compilation never eats into a time limit."""
    global _COMPILED
    if _COMPILED:
        return
    _COMPILED = True
    points = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    travel = np.sqrt(((points[:, None] - points[None]) ** 2).sum(axis=-1))
    tiny = RoutingProblem(np.array([0.0, 1.0, 1.0, 0.0]), travel, TIE_BREAK * travel,
                          np.array([1, 2]), np.array([0]), np.array([3]), np.array([3.0]))
    _Search(tiny, None).run(2, 1.0, 0.1, 0)


def ortools_routes(problem: RoutingProblem, time_limit_s: float = 1.0,
                   solution_limit: int | None = None) -> list[list[int]]:
    """A first solution from plain OR-Tools routing: optional customers as disjunctions
    penalised by their score, a travel dimension capped at each route's budget, guided local
    search. Travel is scaled up and rounded *up* to integers, so its routes are feasible.
    With ``solution_limit`` the search stops after that many solutions, so its result does not
    depend on the machine's speed (``time_limit_s`` is then only a safeguard)."""
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    n = problem.travel.shape[0]
    m = problem.n_routes
    manager = pywrapcp.RoutingIndexManager(n, m, [int(v) for v in problem.start],
                                           [int(v) for v in problem.end])
    routing = pywrapcp.RoutingModel(manager)
    scale = 1000.0 / max(float(np.max(problem.budget)), 1e-9) * 1000.0
    travel = np.ceil(np.minimum(problem.travel, 1e12) * scale).astype(np.int64)
    # One integer scale for scores (the drop penalties) and costs keeps their ratio exact; it is
    # as large as int64 allows, so that tiny costs (the TOP's length tie-break) keep resolution
    # and guided local search has real arc costs to work on.
    total = float(problem.score[problem.customers].sum()) + float(np.max(problem.cost)) * n
    value_scale = 1e15 / max(total, 1e-9)
    cost = np.round(problem.cost * value_scale).astype(np.int64)

    def travel_cb(i: int, j: int) -> int:
        return int(travel[manager.IndexToNode(i), manager.IndexToNode(j)])

    def cost_cb(i: int, j: int) -> int:
        return int(cost[manager.IndexToNode(i), manager.IndexToNode(j)])

    travel_index = routing.RegisterTransitCallback(travel_cb)
    routing.SetArcCostEvaluatorOfAllVehicles(routing.RegisterTransitCallback(cost_cb))
    capacities = [math.floor(b * scale) for b in problem.budget]
    routing.AddDimensionWithVehicleCapacity(travel_index, 0, capacities, True, "travel")
    for u in problem.customers:
        routing.AddDisjunction([manager.NodeToIndex(int(u))],
                               round(problem.score[u] * value_scale))
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    params.local_search_metaheuristic = (
        routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH)
    params.time_limit.FromMilliseconds(max(int(time_limit_s * 1000), 1))
    if solution_limit is not None:
        params.solution_limit = int(solution_limit)
    solution = routing.SolveWithParameters(params)
    if solution is None:
        return [[] for _ in range(m)]
    routes = []
    for k in range(m):
        index = routing.Start(k)
        route = []
        index = solution.Value(routing.NextVar(index))
        while not routing.IsEnd(index):
            route.append(manager.IndexToNode(index))
            index = solution.Value(routing.NextVar(index))
        routes.append(route)
    return routes


def _path_sum(matrix: np.ndarray, start: int, route: list[int], end: int) -> float:
    path = [start, *route, end]
    return float(sum(matrix[a, b] for a, b in itertools.pairwise(path)))


def _reachable_only(problem: RoutingProblem) -> RoutingProblem:
    """Drop customers that no route could reach and come back from within its budget."""
    keep = []
    for u in problem.customers:
        detour = problem.travel[problem.start, u] + problem.travel[u, problem.end]
        if np.any(detour <= problem.budget + EPS) and problem.score[u] > 0:
            keep.append(u)
    return RoutingProblem(problem.score, problem.travel, problem.cost,
                          np.asarray(keep, dtype=np.int64), problem.start, problem.end,
                          problem.budget)


# ------------------------------------------------------------------------------ the TOP


@dataclass(frozen=True)
class TOPInstance:
    name: str
    coords: np.ndarray  # [n, 2]; row 0 is the start depot, row n-1 the end depot
    scores: np.ndarray  # [n]
    n_vehicles: int
    tmax: float

    @property
    def distances(self) -> np.ndarray:
        diff = self.coords[:, None, :] - self.coords[None, :, :]
        return np.sqrt((diff**2).sum(axis=-1))


@dataclass(frozen=True)
class TOPResult:
    score: float
    routes: list[list[int]]  # 0-based indices in file order, both depots included
    lengths: list[float]  # real Euclidean lengths
    feasible: bool
    seconds: float
    iterations: int

    def as_dict(self) -> dict:
        return {"score": self.score, "routes": self.routes, "lengths": self.lengths,
                "feasible": self.feasible, "seconds": round(self.seconds, 3),
                "iterations": self.iterations}


# What a TOP file may declare. The published instances have at most 102 nodes and 4 routes;
# the travel and cost matrices are n x n floats (32 MB each at 2000 nodes) and every search
# worker keeps three m x n route tables.
TOP_MAX_NODES = 2000
TOP_MAX_ROUTES = 100
TOP_MAX_BYTES = 2**20  # 2000 node lines of three long numbers take a fifth of it
TOP_MAX_MAGNITUDE = 1e150  # |x|, |y|, |score|: squared distances and summed scores stay finite


def read_top(path: str | Path) -> TOPInstance:
    """Read a Chao et al. TOP instance (``n N``, ``m M``, ``tmax T``, then N lines x y score)."""
    label = file_label(path)
    lines = [line.split() for line in read_text(path, TOP_MAX_BYTES).splitlines()]
    lines = [line for line in lines if line]
    header = {}
    for expected, line in zip(("n", "m", "tmax"), lines[:3], strict=False):
        if len(line) != 2 or line[0] != expected:
            raise SolverProblem(f"{label}: expected a line '{expected} VALUE', "
                                f"got {shown(' '.join(line))}")
        header[expected] = line[1]
    if len(header) < 3:
        raise SolverProblem(f"{label}: missing header lines (need n, m and tmax)")
    try:
        n, m, tmax = int(header["n"]), int(header["m"]), float(header["tmax"])
    except ValueError:
        raise SolverProblem(f"{label}: n and m must be integers and tmax a number") from None
    if n < 2 or m < 1 or not math.isfinite(tmax) or tmax < 0:
        raise SolverProblem(f"{label}: need n >= 2, m >= 1 and tmax >= 0 (got {n}, {m}, {tmax})")
    check_at_most(label, "n", n, TOP_MAX_NODES, "nodes of a TOP instance")
    check_at_most(label, "m", m, max(n - 2, 1), "more routes than the n - 2 customers cannot help")
    check_at_most(label, "m", m, TOP_MAX_ROUTES, "routes of a TOP instance")
    rows = lines[3:]
    if len(rows) != n:
        raise SolverProblem(f"{label}: header says n = {n} but {len(rows)} node lines follow")
    not_three_numbers = SolverProblem(f"{label}: node lines must be three numbers 'x y score'")
    if any(len(row) != 3 for row in rows):
        raise not_three_numbers
    try:
        table = np.array([[float(v) for v in row] for row in rows])
    except ValueError:
        raise not_three_numbers from None
    if not np.all(np.isfinite(table)):
        raise SolverProblem(f"{label}: node lines must be three finite numbers 'x y score'")
    check_at_most(label, "the largest |x|, |y| or |score|", float(np.abs(table).max()),
                  TOP_MAX_MAGNITUDE, "distances and sums must stay finite")
    return TOPInstance(Path(path).stem.replace(".txt", ""), table[:, :2], table[:, 2], m, tmax)


def top_problem(instance: TOPInstance) -> RoutingProblem:
    n = len(instance.scores)
    dist = instance.distances
    score = instance.scores.astype(np.float64).copy()
    score[[0, n - 1]] = 0.0
    return RoutingProblem(
        score=score, travel=dist, cost=TIE_BREAK * dist,
        customers=np.arange(1, n - 1, dtype=np.int64),
        start=np.zeros(instance.n_vehicles, dtype=np.int64),
        end=np.full(instance.n_vehicles, n - 1, dtype=np.int64),
        budget=np.full(instance.n_vehicles, instance.tmax),
    )


def solve_top(instance: TOPInstance, time_limit_s: float = 10.0, seed: int = 0,
              iterations: int | None = None, workers: int | None = None,
              ortools_seconds: float | None = None) -> TOPResult:
    """Solve a TOP instance: OR-Tools routing for a tenth of the time as the warm start, then
    the search; lengths are re-checked with real Euclidean distances."""
    n = len(instance.scores)
    if ortools_seconds is None:
        ortools_seconds = 0.1 * time_limit_s if iterations is None else 0.0
    solution = solve_routing(top_problem(instance), time_limit_s=time_limit_s, seed=seed,
                             iterations=iterations, workers=workers,
                             ortools_seconds=ortools_seconds)
    routes = [[0, *route, n - 1] for route in solution.routes]
    dist = instance.distances
    lengths = [float(sum(dist[a, b] for a, b in itertools.pairwise(r))) for r in routes]
    visited = [u for r in routes for u in r[1:-1]]
    feasible = (all(length <= instance.tmax + 1e-6 for length in lengths)
                and len(visited) == len(set(visited)))
    score = float(sum(instance.scores[u] for u in set(visited)))
    return TOPResult(score, routes, lengths, feasible, solution.seconds, solution.iterations)
