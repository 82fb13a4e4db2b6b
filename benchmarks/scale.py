"""``nox -s bench -- scale``: how each cost grows with the fleet N and the network M, in one run.

For N ∈ {2, 4, 8, 16} AUVs and M ∈ {30, 100, 300} nodes (turbulent):

1. the batched core's agent-steps/s at B = 1024 worlds (256 with ``--quick``) and the
   PettingZoo ParallelEnv's joint steps/s (B = 1);
2. the time of one allocation of one world (its priorities [N, M] and feasibility after a
   step) by the greedy allocator the step uses and by OR-Tools' linear sum assignment;
3. the plan's solve time (``solvers.planner.plan_world`` at one cruise speed, 1 m/s) and its
   gap to the planning model's LP bound, where the LP fits ``MAX_BOUND_ARCS``;
4. the time of one gradient step of MAICQL, IQL and BC at each N (2×256, batch 256, the
   paper's sizes; every agent has its own networks, batched).

It prints a table, fits each cost's growth ``cost ∝ N^a · M^b`` by least squares in log-log
(the learners: ``N^a``) and writes ``reports/bench/scale.png`` (log-log, one panel per cost)
and ``scale.csv``. Every cost is timed as a median of rounds after a warm-up (compilation
excluded); the learners' N are timed in interleaved rounds, so that a shared machine's drift
hits every N alike.
"""

from __future__ import annotations

import csv
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from study.world.config import load_scenario
from study.world.core import ACTION_SIZE, NodeRepairCore

FLEETS = (2, 4, 8, 16)
NETWORKS = (30, 100, 300)
OUT = Path("reports/bench")
BATCH = 256  # transitions per agent per gradient step
HIDDEN = (256, 256)


@dataclass(frozen=True)
class Cost:
    """One measured cost: what, its unit, and the value at each (N, M) (M = 0: N alone)."""

    name: str
    unit: str
    values: dict[tuple[int, int], float]
    higher_is_better: bool = False
    fitted: bool = True  # a quality, not a cost (the plan's gap, often 0): no growth fit


def _median_seconds(work: Callable[[], object], rounds: int) -> float:
    times = []
    for _ in range(rounds):
        start = time.perf_counter()
        work()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _core(n_auvs: int, n_nodes: int, batch: int) -> NodeRepairCore:
    core = NodeRepairCore(load_scenario("turbulent", n_auvs=n_auvs, n_nodes=n_nodes), batch)
    core.reset(list(range(batch)))
    return core


def core_rate(n_auvs: int, n_nodes: int, batch: int, steps: int) -> float:
    """Agent-steps/s of the batched core (greedy allocator, fused into the step)."""
    core = _core(n_auvs, n_nodes, batch)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(8, batch, n_auvs, ACTION_SIZE))

    def work() -> None:
        for i in range(steps):
            out = core.step(actions[i % 8])
            done = np.flatnonzero(out.terminated | out.truncated)
            if done.size:
                core.reset_worlds(done, [int(d) + i for d in done])

    work()  # warm-up (compiles on a fresh checkout)
    return steps * batch * n_auvs / _median_seconds(work, 3)


def env_rate(n_auvs: int, n_nodes: int, steps: int) -> float:
    """Joint steps/s of the PettingZoo ParallelEnv (one world, per-agent dicts)."""
    from study.world.env import parallel_env

    env = parallel_env("turbulent", n_auvs=n_auvs, n_nodes=n_nodes)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = [{a: rng.uniform(-1, 1, ACTION_SIZE).astype(np.float32)
                for a in env.possible_agents} for _ in range(16)]

    def work() -> None:
        for i in range(steps):
            env.step(actions[i % 16])
            if not env.agents:
                env.reset()

    work()
    return steps / _median_seconds(work, 3)


def allocation_seconds(n_auvs: int, n_nodes: int, repeats: int) -> dict[str, float]:
    """Seconds per allocation of one world by the greedy allocator and by OR-Tools' linear
    sum assignment, on the priorities and feasibility of a world after some steps."""
    from solvers.assignment import allocate_with
    from study.world.allocation import greedy_allocation

    core = _core(n_auvs, n_nodes, 1)
    for _ in range(5):
        core.step(np.zeros((1, n_auvs, ACTION_SIZE)))
    priority, feasible = core._priority.copy(), core._feasible.copy()  # the step's own
    found = {}
    for name, allocate in (("greedy", greedy_allocation),
                           ("OR-Tools LSA", lambda p, f: allocate_with("ortools", p, f))):
        allocate(priority, feasible)  # warm-up

        def work(allocate=allocate) -> None:
            for _ in range(repeats):
                allocate(priority, feasible)

        found[name] = _median_seconds(work, 3) / repeats
    return found


def plan_and_gap(n_auvs: int, n_nodes: int, iterations: int) -> tuple[float, float | None]:
    """The plan's solve time (s) at 1 m/s and its gap (% of the bound) to the planning
    model's LP bound; the gap is None where the LP exceeds ``MAX_BOUND_ARCS``."""
    from solvers.contest import MAX_BOUND_ARCS
    from solvers.planner import PlanSettings, plan_world, planning_model, solve_plan_milp

    core = _core(n_auvs, n_nodes, 1)
    settings = PlanSettings(cruise_speeds=(1.0,), iterations=iterations)
    start = time.perf_counter()
    plan = plan_world(core, 0, settings)
    seconds = time.perf_counter() - start
    damaged = int(core.damaged[0].sum())
    if n_auvs * (damaged * damaged + damaged + 1) > MAX_BOUND_ARCS:
        return seconds, None
    bound = solve_plan_milp(planning_model(core, 0, 1.0).problem, relaxation_only=True).lp_bound
    return seconds, 100.0 * (bound - plan.objective) / max(abs(bound), 1e-12)


def learner_step(algo: str, n_agents: int, precision: str = "fp32",
                 device: str = "cpu") -> Callable[[], None]:
    """One gradient step of ``algo`` ('maicql', 'iql', 'bc') with ``n_agents`` agents of the
    node-repair observation size for that fleet, on random batches (the step's cost does not
    depend on the numbers)."""
    import torch

    from rl.offline import OfflineConfig, make_learner
    from study.world.core import ObservationLayout

    obs_dim = ObservationLayout(n_agents).size
    config = OfflineConfig(algo=algo, hidden=HIDDEN, batch_size=BATCH, precision=precision)
    learner = make_learner(config, n_agents, obs_dim, ACTION_SIZE, device)
    g = torch.Generator().manual_seed(0)
    batch = {"observations": torch.randn(n_agents, BATCH, obs_dim, generator=g),
             "actions": torch.rand(n_agents, BATCH, ACTION_SIZE, generator=g) * 2 - 1,
             "rewards": torch.randn(n_agents, BATCH, generator=g),
             "next_observations": torch.randn(n_agents, BATCH, obs_dim, generator=g),
             "terminals": torch.zeros(n_agents, BATCH)}
    batch = {key: value.to(learner.device) for key, value in batch.items()}

    def step() -> None:
        learner.update(batch)

    step()  # warm-up
    return step


def interleaved_seconds(steps: dict[int, Callable[[], None]], rounds: int,
                        per_round: int) -> dict[int, float]:
    """Seconds per call of each of ``steps``, run ``per_round`` times each in turn for
    ``rounds`` rounds (sums over rounds: the drift of a shared machine hits each alike)."""
    totals = dict.fromkeys(steps, 0.0)
    for _ in range(rounds):
        for key, step in steps.items():
            start = time.perf_counter()
            for _ in range(per_round):
                step()
            totals[key] += time.perf_counter() - start
    return {key: total / (rounds * per_round) for key, total in totals.items()}


def growth_exponents(values: dict[tuple[int, int], float]) -> tuple[float, float | None]:
    """(a, b) of the least-squares fit log cost = c + a log N + b log M (b None when M does
    not vary); cells without a value (None, NaN, ≤ 0) left out."""
    cells = [(n, m, v) for (n, m), v in values.items()
             if v is not None and np.isfinite(v) and v > 0]
    n = np.log([c[0] for c in cells])
    m = np.log([max(c[1], 1) for c in cells])
    y = np.log([c[2] for c in cells])
    with_m = len(set(m)) > 1
    columns = [np.ones_like(n), n, *([m] if with_m else [])]
    solution = np.linalg.lstsq(np.stack(columns, axis=1), y, rcond=None)[0]
    return float(solution[1]), float(solution[2]) if with_m else None


def measure(quick: bool, fleets: Sequence[int] = FLEETS,
            networks: Sequence[int] = NETWORKS) -> list[Cost]:
    """Every cost of the module docstring at every size."""
    batch = 256 if quick else 1024
    core, env, greedy, lsa, plan, gap = ({} for _ in range(6))
    for n_auvs in fleets:
        for n_nodes in networks:
            key = (n_auvs, n_nodes)
            print(f"  measuring N = {n_auvs}, M = {n_nodes} ...", flush=True)
            core[key] = core_rate(n_auvs, n_nodes, batch, 5 if quick else 20)
            env[key] = env_rate(n_auvs, n_nodes, 200 if quick else 1000)
            allocation = allocation_seconds(n_auvs, n_nodes, 20 if quick else 100)
            greedy[key], lsa[key] = allocation["greedy"], allocation["OR-Tools LSA"]
            plan[key], gap[key] = plan_and_gap(n_auvs, n_nodes, 500 if quick else 5000)
    costs = [Cost(f"batched core (B = {batch})", "agent-steps/s", core, True),
             Cost("ParallelEnv", "joint steps/s", env, True),
             Cost("greedy allocation", "s/step", greedy),
             Cost("OR-Tools LSA allocation", "s/step", lsa),
             Cost("plan (1 m/s)", "s", plan),
             Cost("plan gap to LP bound", "%", gap, fitted=False)]
    for algo in ("maicql", "iql", "bc"):
        print(f"  measuring {algo.upper()} gradient steps ...", flush=True)
        steps = {n: learner_step(algo, n) for n in fleets}
        seconds = interleaved_seconds(steps, 2 if quick else 5, 1 if quick else 3)
        costs.append(Cost(f"{algo.upper()} gradient step (2×256)", "s/step",
                          {(n, 0): s for n, s in seconds.items()}))
    return costs


def table(costs: list[Cost]) -> str:
    """The costs as text: one row per size, one column per cost."""
    sizes = sorted({key for cost in costs for key in cost.values if key[1]})
    grid = [c for c in costs if any(m for _, m in c.values)]
    per_n = [c for c in costs if c not in grid]
    lines = ["      N     M " + "".join(f"{c.name[:22]:>24}" for c in grid),
             "             " + "".join(f"{c.unit:>24}" for c in grid)]
    for n, m in sizes:
        cells = [grid_cost.values.get((n, m)) for grid_cost in grid]
        lines.append(f"  {n:5d} {m:5d} " + "".join(
            f"{'—':>24}" if v is None else f"{v:24.4g}" for v in cells))
    lines += ["", "      N " + "".join(f"{c.name[:30]:>32}" for c in per_n)]
    for n in sorted({n for c in per_n for n, _ in c.values}):
        lines.append(f"  {n:5d} " + "".join(f"{c.values[(n, 0)]:32.4g}" for c in per_n))
    lines += ["", "  growth fitted as cost ∝ N^a · M^b (least squares in log-log):"]
    for cost in (c for c in costs if c.fitted):
        a, b = growth_exponents(cost.values)
        in_m = "" if b is None else f"   b = {b:5.2f}"
        lines.append(f"    {cost.name:34s} a = {a:5.2f}{in_m}")
    return "\n".join(lines)


def figure(costs: list[Cost], path: Path, caption: str) -> None:
    """Log-log panels, one per cost: cost against N, one line per M."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = 3
    rows = -(-len(costs) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 3.3 * rows))
    for ax, cost in zip(axes.flat, costs, strict=False):
        for m in sorted({m for _, m in cost.values}):
            points = sorted((n, v) for (n, mm), v in cost.values.items()
                            if mm == m and v is not None and v > 0)
            if points:
                ax.plot(*zip(*points, strict=True), marker="o", label=f"M = {m}" if m else None)
        ax.set(xscale="log", yscale="log", xlabel="N (AUVs)", ylabel=cost.unit,
               title=cost.name)
        fleets = sorted({n for n, _ in cost.values})
        ax.set_xticks(fleets, labels=[str(n) for n in fleets])
        ax.set_xticks([], minor=True)  # log axes' minor labels (3×10⁰) would crowd N
        if any(m for _, m in cost.values):
            ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(costs):]:
        ax.set_visible(False)
    fig.suptitle(caption, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_csv(costs: list[Cost], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["cost", "unit", "n_auvs", "n_nodes", "value"])
        for cost in costs:
            for (n, m), value in sorted(cost.values.items()):
                writer.writerow([cost.name, cost.unit, n, m or "", "" if value is None else value])


def run(quick: bool = False) -> None:
    import torch

    from study.machine import describe_machine

    torch.set_num_threads(2)
    machine = describe_machine()
    where = f"{machine['cpu']}, {machine['cores']} cores, torch on 2 threads"
    print(f"== Scaling with N (AUVs) and M (nodes){' (quick)' if quick else ''}: {where} ==")
    costs = measure(quick)
    print(table(costs))
    figure(costs, OUT / "scale.png", f"nox -s bench -- scale{' --quick' if quick else ''}: "
           f"{where}")
    write_csv(costs, OUT / "scale.csv")
    print(f"  wrote {OUT / 'scale.png'} and {OUT / 'scale.csv'}")
