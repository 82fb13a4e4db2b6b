"""Team orienteering, the node-repair planner, its MILP and bound, the plan follower, the CLI."""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from solvers.__main__ import main as solvers_main
from solvers.assignment import SolverProblem
from solvers.orienteering import (
    TIE_BREAK,
    RoutingProblem,
    read_top,
    solve_routing,
    solve_top,
)
from solvers.planner import (
    PlanSettings,
    leg_energy_and_steps,
    plan_bound,
    plan_world,
    planning_model,
    solve_plan_milp,
)
from solvers.policy import PlanFollower, bound_episodes
from study.world.evaluate import evaluate
from study.world.policies import GreedyController
from tests.worlds import placed_core, still_water

TOP_DIR = Path(__file__).resolve().parents[2] / "benchmarks" / "instances" / "top"


def euclidean_problem(points: np.ndarray, scores: np.ndarray, n_routes: int,
                      budget: float) -> RoutingProblem:
    """Depot at row 0 (start and end), customers the other rows."""
    travel = np.sqrt(((points[:, None] - points[None]) ** 2).sum(axis=-1))
    return RoutingProblem(
        score=np.concatenate([[0.0], scores]), travel=travel, cost=TIE_BREAK * travel,
        customers=np.arange(1, len(points), dtype=np.int64),
        start=np.zeros(n_routes, dtype=np.int64), end=np.zeros(n_routes, dtype=np.int64),
        budget=np.full(n_routes, budget),
    )


def brute_force_score(problem: RoutingProblem) -> float:
    """Best total score by enumerating every split of the customers and every route order."""
    customers = problem.customers.tolist()
    n_routes = problem.n_routes

    def shortest(route_set: tuple[int, ...], k: int) -> float:
        best = math.inf
        for order in itertools.permutations(route_set):
            path = [problem.start[k], *order, problem.end[k]]
            best = min(best, sum(problem.travel[a, b] for a, b in itertools.pairwise(path)))
        return best

    best = 0.0
    for labels in itertools.product(range(n_routes + 1), repeat=len(customers)):
        routes = [tuple(c for c, lab in zip(customers, labels, strict=True) if lab == k + 1)
                  for k in range(n_routes)]
        if all(shortest(r, k) <= problem.budget[k] + 1e-9 for k, r in enumerate(routes)):
            best = max(best, sum(problem.score[c] for r in routes for c in r))
    return best


def route_lengths(problem: RoutingProblem, routes: list[list[int]]) -> list[float]:
    return [sum(problem.travel[a, b] for a, b in itertools.pairwise([problem.start[k], *r,
                                                                       problem.end[k]]))
            for k, r in enumerate(routes)]


# ------------------------------------------------------------------------------ orienteering


@pytest.mark.parametrize("instance_seed", range(4))
def test_routing_finds_the_brute_force_optimum_on_small_instances(instance_seed):
    rng = np.random.default_rng(instance_seed)
    points = rng.uniform(0, 10, size=(7, 2))
    problem = euclidean_problem(points, rng.integers(1, 10, size=6).astype(float), 2, 14.0)
    solution = solve_routing(problem, iterations=300, seed=0, workers=1, time_limit_s=None)
    assert max(np.array(route_lengths(problem, solution.routes)) - problem.budget) <= 1e-9
    visited = [c for r in solution.routes for c in r]
    assert len(visited) == len(set(visited))
    assert solution.score == pytest.approx(brute_force_score(problem))


def test_routing_with_fixed_iterations_is_a_function_of_the_seed():
    instance = read_top(TOP_DIR / "p4.2.a.txt")
    first = solve_top(instance, iterations=200, seed=3, workers=2)
    again = solve_top(instance, iterations=200, seed=3, workers=2)
    assert first.feasible and first.routes == again.routes and first.score == again.score


def test_top_routes_keep_both_depots_and_real_lengths():
    instance = read_top(TOP_DIR / "p5.2.h.txt")
    result = solve_top(instance, iterations=100, seed=0, workers=1)
    n = len(instance.scores)
    assert len(result.routes) == instance.n_vehicles
    assert all(r[0] == 0 and r[-1] == n - 1 for r in result.routes)
    dist = instance.distances
    for route, length in zip(result.routes, result.lengths, strict=True):
        assert length == pytest.approx(sum(dist[a, b] for a, b in itertools.pairwise(route)))
        assert length <= instance.tmax + 1e-6
    assert result.score == sum(instance.scores[u] for r in result.routes for u in r[1:-1])


def test_ortools_warm_start_gives_feasible_routes():
    instance = read_top(TOP_DIR / "p4.3.c.txt")
    result = solve_top(instance, time_limit_s=0.5, ortools_seconds=0.2, workers=1)
    assert result.feasible and result.score > 0


def test_empty_and_unreachable_instances_return_empty_routes():
    points = np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 5.0]])
    nothing_reachable = euclidean_problem(points, np.array([3.0, 4.0]), 2, 1.0)
    solution = solve_routing(nothing_reachable, iterations=10, workers=1, time_limit_s=None)
    assert solution.routes == [[], []] and solution.score == 0.0
    no_customers = euclidean_problem(points[:1], np.zeros(0), 1, 10.0)
    assert solve_routing(no_customers, time_limit_s=0.05, workers=1).routes == [[]]


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("", "missing header"),
        ("n 3\nm 1\n", "missing header"),
        ("n 3\nk 1\ntmax 5\n0 0 0\n1 1 1\n2 2 0\n", "expected a line 'm VALUE'"),
        ("n three\nm 1\ntmax 5\n", "must be integers"),
        ("n 3\nm 1\ntmax 5\n0 0 0\n1 1 1\n", "n = 3 but 2 node lines"),
        ("n 3\nm 1\ntmax 5\n0 0 0\n1 x 1\n2 2 0\n", "three numbers"),
        ("n 3\nm 1\ntmax 5\n0 0 0\n1 1\n2 2 0\n", "three numbers"),
        ("n 3\nm 1\ntmax 5\n0 0 0\n1 nan 1\n2 2 0\n", "three finite numbers"),
        ("n 3\nm 0\ntmax 5\n0 0 0\n1 1 1\n2 2 0\n", "m >= 1"),
    ],
)
def test_malformed_top_files_name_the_file_and_the_problem(tmp_path, text, problem):
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(SolverProblem, match=problem) as err:
        read_top(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


# ------------------------------------------------------------------------------ planner


@pytest.mark.parametrize("mode", ["cartesian", "polar"])
def test_leg_model_matches_the_simulator_energy(mode):
    """The plan prices a leg exactly as the simulator charges it (same Eqs. 6-7, same steps)."""
    config = load_turbulent_single(auv__action_mode=mode)
    core = placed_core(config, [(20.0, 20.0)], [(150.0, 120.0)], [True])
    speed = 1.0
    stop_short = 0.5 * config.nodes.repair_radius_m
    energy, steps = leg_energy_and_steps(config, core.current, core.state.position[0],
                                         core.state.node_position[0], speed, stop_short,
                                         config.nodes.repair_radius_m)
    controller = GreedyController(config, cruise_speed=speed)
    observations = core.refresh()
    taken = 0
    while not core.state.repairing[0, 0]:
        observations = core.step(controller.act(observations)).observations
        taken += 1
    assert taken == steps[0, 0]
    assert core.state.energy_nav[0, 0] == pytest.approx(energy[0, 0], rel=1e-9)


def load_turbulent_single(**overrides):
    from study.world.config import load_scenario

    return load_scenario("turbulent", n_auvs=1, n_nodes=1, nodes__failure_rate_per_s=0.0,
                         nodes__damaged_fraction=1.0, **overrides)


def small_world(seed: int, n_nodes: int = 10):
    from study.world.config import load_scenario
    from study.world.core import NodeRepairCore

    config = load_scenario("turbulent", n_nodes=n_nodes, nodes__failure_rate_per_s=0.0)
    core = NodeRepairCore(config, batch_size=1)
    core.reset([seed])
    return core


@pytest.mark.parametrize("seed", [0, 1])
def test_plan_reaches_the_milp_optimum_and_the_lp_bounds_both(seed):
    core = small_world(seed)
    settings = PlanSettings(cruise_speeds=(1.0,), time_limit_s=None, seed=0)
    warm = plan_world(core, 0, PlanSettings(cruise_speeds=(1.0,), ortools_solutions=50, seed=0))
    plan = plan_world(core, 0, PlanSettings(cruise_speeds=(1.0,), seed=0))  # the study's
    milp = solve_plan_milp(planning_model(core, 0, 1.0).problem, time_limit_s=60)
    assert milp.proven_optimal
    # From OR-Tools' first solutions the search reaches the optimum; from its own
    # construction (the study's default, a tenth of the time) it came within 0.02% of it.
    assert warm.objective == pytest.approx(milp.objective, abs=1e-6)
    assert milp.objective - 0.0002 * abs(milp.objective) <= plan.objective <= milp.objective + 1e-6
    assert milp.lp_bound >= milp.objective - 1e-6
    assert plan_bound(core, 0, settings) >= milp.lp_bound - 1e-9


def test_milp_routes_respect_the_budget():
    core = small_world(2, n_nodes=20)
    problem = planning_model(core, 0, 1.5).problem
    problem = RoutingProblem(problem.score, problem.travel, problem.cost, problem.customers,
                             problem.start, problem.end, problem.budget * 0.1)  # tight
    milp = solve_plan_milp(problem, time_limit_s=60)
    assert milp.proven_optimal
    for length, budget in zip(route_lengths(problem, milp.routes), problem.budget, strict=True):
        assert length <= budget + 1e-6
    assert 0 < sum(len(r) for r in milp.routes) < len(problem.customers)


def test_plan_follower_repairs_along_its_plan_and_keeps_allocations_valid():
    config = still_water(n_nodes=12)
    follower = PlanFollower(config, seed=0, settings=PlanSettings(cruise_speeds=(1.0,),
                                                                  time_limit_s=0.2))
    episodes = evaluate(config, follower, [5, 6])
    planned = [p.planned_repairs / p.to_repair for p in follower.plans]
    for episode, rate in zip(episodes, planned, strict=True):
        assert episode["repair_rate"] == pytest.approx(rate, abs=1e-9)
    targets = follower.core.state.target
    chosen = targets[targets >= 0]
    assert len(chosen) == len(set(chosen.tolist()))


def test_bound_rows_carry_only_net_profit():
    from study.world.config import load_scenario

    rows = bound_episodes(load_scenario("calm", n_nodes=8), [1, 2],
                          PlanSettings(cruise_speeds=(1.0,)))
    assert len(rows) == 2
    for row in rows:
        assert 0 < row["net_profit"] <= 100.0
        assert all(math.isnan(v) for k, v in row.items() if k != "net_profit")


# ------------------------------------------------------------------------------ CLI


def test_cli_top_prints_the_json_the_issue_asks_for(capsys):
    code = solvers_main(["top", str(TOP_DIR / "p4.2.a.txt"), "--iterations", "50", "--workers",
                         "1", "--json"])
    assert code == 0
    payload = json.loads(capsys.readouterr().out)
    assert {"score", "routes", "lengths", "feasible"} <= payload.keys()
    assert payload["feasible"] and payload["routes"][0][0] == 0


def test_cli_assign_solves_orlib_to_its_optimum_with_clean_json():
    bench = TOP_DIR.parent / "assign" / "assign100.txt"
    out = subprocess.run([sys.executable, "-m", "solvers", "assign", str(bench), "--method",
                          "cvxpy-milp", "--json"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    payload = json.loads(out.stdout)  # nothing else on stdout (the HiGHS banner is silenced)
    assert payload["cost"] == 305 and sorted(payload["assignment"]) == list(range(100))


@pytest.mark.parametrize("command", ["top", "assign"])
def test_cli_malformed_file_is_one_line_and_exit_2(tmp_path, capsys, command):
    path = tmp_path / "broken.txt"
    path.write_text("n 3\nm 1\n" if command == "top" else "3\n1 2\n")
    assert solvers_main([command, str(path), "--json"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and str(path) in err and "\n" not in err


def test_the_plan_is_a_function_of_the_seed_not_of_the_clock(monkeypatch):
    """By default the planner counts solutions and iterations, not seconds: a clock that runs
    a hundred times faster (a loaded machine) changes nothing."""
    from solvers.planner import plan_world
    from study.world.config import load_scenario
    from study.world.core import NodeRepairCore
    from study.world.seeding import episode_seeds

    config = load_scenario("turbulent", max_steps=200)
    seeds = episode_seeds(3, 2, "test")
    first = evaluate(config, PlanFollower(config, seed=3), seeds)
    real_clock = time.perf_counter
    monkeypatch.setattr(time, "perf_counter", lambda: 100.0 * real_clock())
    assert evaluate(config, PlanFollower(config, seed=3), seeds) == first
    core = NodeRepairCore(config, 1)
    core.reset(seeds[:1])
    assert plan_world(core, 0) == plan_world(core, 0)
