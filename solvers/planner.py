"""The clairvoyant full-horizon plan of one episode (Eq. 11), and its exact MILP and bound.

Given the damaged nodes, the AUVs' starts and the current field of a freshly reset world, plan
each AUV's sequence of repairs to maximise

    δ·μ − ω·G   =   Σ_{repaired i} δ/𝓑  −  ω Σ_j G_j        (Eq. 10 without collisions)

within the horizon. This is a team orienteering problem with a cost (``solvers.orienteering``):
- travel time of a leg = its ground distance at the cruise speed (less half the repair radius,
  where the AUV stops), rounded up to whole steps, plus the repair time at its end;
- cost of a leg = ω × (the leg's energy + the hover energy of the repair at its end), where the
  leg's energy comes from the *same* energy model as the simulator: the straight leg is flown
  step by step at the cruise speed, each step priced by Eqs. 6-7 on the current field, with the
  thrust limit; the hover energy is Eq. 5 at the node for the repair time;
- every route ends wherever it is (a free end point).

The plan tries a few cruise speeds within the scenario's own speed range
(``auv.speed_min_mps``..``auv.speed_max_mps``; ``cruise_speeds``) and keeps the best; the plan
and the bound say which speeds they tried. ``solve_plan_milp`` solves the same
planning model exactly (cvxpy + HiGHS, MTZ time constraints) for small instances and its LP
relaxation is an upper bound. Both bound the *planning model*: the simulator adds collisions,
failures during the episode and the discretisation of arrival, which the model leaves out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from solvers.milp import MILPResult as MILPResult  # re-exported: its old import path
from solvers.milp import solve_plan_milp
from solvers.orienteering import RoutingProblem, solve_routing
from study.world.config import ScenarioConfig
from study.world.core import NodeRepairCore
from study.world.energy import drag_exponent, drag_power_coefficient
from study.world.ocean import CurrentField

# The cruise speeds tried by default (m/s), before they are fitted to a scenario's speed range.
# In the default range [0, 2] m/s they are tried as they are (so are the plans and the bound).
DEFAULT_CRUISE_SPEEDS = (0.5, 0.75, 1.0, 1.5, 2.0)


@dataclass(frozen=True)
class PlanSettings:
    """How hard the planner searches. By default by counts, not seconds — the search stops after
    ``iterations`` (and OR-Tools, if it builds the first plan, after ``ortools_solutions``
    solutions) — so a plan is a function of the seed alone, not of the machine's load (the
    study's "one seed, one result"). ``iterations=None`` searches for ``time_limit_s`` instead,
    with ``ortools_seconds`` of it for OR-Tools. 5000 iterations matched or beat 0.3 s of the
    timed search on the presets. By default the search starts from its own greedy
    construction: OR-Tools' first solutions cost 10-30× the search's time for +1.3 net profit
    on ``fleet`` and −0.5 on ``rush`` (validation episodes, docs/experiment-log.md, "The
    plan's first solution")."""

    # m/s, tried in turn after ``cruise_speeds`` fits them to the scenario's speed range;
    # None: DEFAULT_CRUISE_SPEEDS and the scenario's own top speed.
    cruise_speeds: tuple[float, ...] | None = None
    iterations: int | None = 5000  # per cruise speed
    ortools_solutions: int = 0  # OR-Tools solutions before its first plan (0: no OR-Tools)
    time_limit_s: float = 0.3  # per cruise speed, when iterations is None
    ortools_seconds: float = 0.1  # of which OR-Tools builds the first solution
    workers: int = 1
    seed: int = 0


@dataclass(frozen=True)
class RepairPlan:
    routes: list[list[int]]  # world node indices, in repair order, per AUV
    cruise_speed: float
    objective: float  # planned δ·μ − ω·G
    planned_repairs: int
    planned_energy_j: float
    to_repair: int  # 𝓑 the plan assumed (nodes damaged at planning time)
    speeds_tried: tuple[float, ...] = ()  # the cruise speeds the plan was chosen among


@dataclass(frozen=True)
class PlanningModel:
    """The routing problem of one world plus the bookkeeping to read a plan back."""

    problem: RoutingProblem
    nodes: np.ndarray  # customer index c ↔ world node nodes[c]
    cruise_speed: float
    score_per_repair: float
    omega_per_j: float


# ------------------------------------------------------------------------------ leg costs


def cruise_speeds(config: ScenarioConfig, settings: PlanSettings = PlanSettings()
                  ) -> tuple[float, ...]:
    """The cruise speeds to try in ``config``: each candidate of ``settings`` (by default
    ``DEFAULT_CRUISE_SPEEDS`` and the scenario's top speed) clipped into the scenario's range
    ``auv.speed_min_mps``..``auv.speed_max_mps``, without repeats, slowest first.

    A plan at a speed the vehicles cannot fly would plan (and bound) for vehicles the
    scenario does not have; clipping keeps every speed that fits unchanged, so in the default
    range [0, 2] m/s the speeds are exactly ``DEFAULT_CRUISE_SPEEDS``."""
    low, high = config.auv.speed_min_mps, config.auv.speed_max_mps
    candidates = (settings.cruise_speeds if settings.cruise_speeds is not None
                  else (*DEFAULT_CRUISE_SPEEDS, high))
    return tuple(sorted({min(max(float(v), low), high) for v in candidates}))



def leg_energy_and_steps(
    config: ScenarioConfig, field: CurrentField, origins: np.ndarray, targets: np.ndarray,
    speed: float, stop_short_m: float, arrive_within_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Energy (J) and whole steps of flying straight from each origin to each target.

    ``origins`` [P, 2], ``targets`` [Q, 2] → arrays [P, Q]. Each step commands the ground velocity
    ``speed`` towards a point ``stop_short_m`` before the target (slower on the last step, as the
    scripted controller does), caps the through-water velocity at the thrust limit, and prices
    the step by Eqs. 6-7 exactly as the simulator does. The leg ends with the first step that
    ends within ``arrive_within_m`` of the target (the simulator starts the repair then).
    """
    dt = config.dt_s
    k = drag_power_coefficient(config.energy)
    exponent = drag_exponent(config.energy)
    thrust = config.auv.thrust_limit_mps
    position = np.broadcast_to(origins[:, None, :], (len(origins), len(targets), 2)).copy()
    goal = np.broadcast_to(targets[None, :, :], position.shape)
    energy = np.zeros(position.shape[:2])
    steps = np.zeros(position.shape[:2], dtype=np.int64)
    current = field.velocity(position)
    max_steps = config.max_steps
    for _ in range(max_steps):
        offset = goal - position
        distance = np.sqrt((offset**2).sum(axis=-1))
        active = distance > arrive_within_m
        if not active.any():
            break
        step_speed = np.clip((distance - stop_short_m) / dt, 0.0, speed)
        direction = offset / np.maximum(distance, 1e-12)[..., None]
        commanded = direction * step_speed[..., None]
        through = commanded - current
        norm = np.sqrt((through**2).sum(axis=-1, keepdims=True))
        through *= np.minimum(1.0, thrust / np.maximum(norm, 1e-12))
        end = position + (current + through) * dt
        ground = (end - position) / dt
        mid_end = field.velocity(np.stack(((position + end) * 0.5, end), axis=2))
        mean = ((ground - current) + (ground - mid_end[:, :, 0]) + (ground - mid_end[:, :, 1])) / 3
        step_energy = (k * np.sqrt((mean**2).sum(axis=-1)) ** exponent
                       + config.energy.hotel_power_w) * dt
        energy += np.where(active, step_energy, 0.0)
        steps += active
        position = np.where(active[..., None], end, position)
        current = np.where(active[..., None], mid_end[:, :, 1], current)
    return energy, steps


def planning_model(core: NodeRepairCore, world: int, cruise_speed: float,
                   horizon_s: float | None = None) -> PlanningModel:
    """The planning model of one world as it is now (damaged nodes, AUV positions)."""
    config = core.config
    state = core.state
    nodes = np.flatnonzero(state.damaged[world])
    # A node being repaired right now is finished by its AUV: leave it out of the plan.
    busy = {int(state.target[world, j]) for j in range(config.n_auvs) if state.repairing[world, j]}
    nodes = np.array([m for m in nodes if m not in busy], dtype=np.int64)
    n_cust, n_auvs = len(nodes), config.n_auvs
    starts = state.position[world].copy()
    points = np.concatenate([state.node_position[world, nodes], starts])  # customers, starts
    stop_short = 0.5 * config.nodes.repair_radius_m
    energy, steps = leg_energy_and_steps(config, core.current, points, points[:n_cust],
                                         cruise_speed, stop_short, config.nodes.repair_radius_m)
    dt = config.dt_s
    repair_time = config.nodes.repair_time_s
    hover_power = drag_power_coefficient(config.energy) * np.sqrt(
        (core.current.velocity(points[:n_cust]) ** 2).sum(axis=-1)
    ) ** drag_exponent(config.energy) + config.energy.hotel_power_w
    omega = config.profit.omega_per_kj / 1000.0
    size = n_cust + n_auvs + 1  # + the free end point
    end = size - 1
    travel = np.zeros((size, size))
    cost = np.zeros((size, size))
    # Into a customer: fly there, then the repair. (The next leg starts from the node itself,
    # though the AUV stopped up to a repair radius short of it: a small, documented optimism.)
    travel[: n_cust + n_auvs, :n_cust] = steps * dt + math.ceil(repair_time / dt - 1e-9) * dt
    cost[: n_cust + n_auvs, :n_cust] = omega * (energy + hover_power[None, :] * repair_time)
    big = 1e9  # no arc into a start point
    travel[:, n_cust:end] = big
    # An AUV that is repairing now starts its plan when that repair is done.
    busy_left = np.where(state.repairing[world], state.repair_left[world], 0.0)
    horizon = (config.max_steps - state.t[world]) * dt if horizon_s is None else horizon_s
    to_repair = max(int(state.to_repair[world]), 1)
    score = np.zeros(size)
    score[:n_cust] = config.profit.delta / to_repair
    problem = RoutingProblem(
        score=score, travel=travel, cost=cost,
        customers=np.arange(n_cust, dtype=np.int64),
        start=np.arange(n_cust, n_cust + n_auvs, dtype=np.int64),
        end=np.full(n_auvs, end, dtype=np.int64),
        budget=np.maximum(horizon - busy_left, 0.0),
    )
    return PlanningModel(problem, nodes, cruise_speed, config.profit.delta / to_repair, omega)


def plan_world(core: NodeRepairCore, world: int = 0,
               settings: PlanSettings = PlanSettings()) -> RepairPlan:
    """The best plan over the cruise speeds tried (``cruise_speeds``), for one world of a
    core; ties go to the slower speed."""
    best: RepairPlan | None = None
    speeds = cruise_speeds(core.config, settings)
    for speed in speeds:
        model = planning_model(core, world, speed)
        if settings.iterations is not None:
            solution = solve_routing(model.problem, time_limit_s=None,
                                     iterations=settings.iterations, seed=settings.seed,
                                     workers=settings.workers,
                                     ortools_solutions=settings.ortools_solutions)
        else:
            solution = solve_routing(model.problem, time_limit_s=settings.time_limit_s,
                                     seed=settings.seed, workers=settings.workers,
                                     ortools_seconds=settings.ortools_seconds)
        routes = [[int(model.nodes[c]) for c in route] for route in solution.routes]
        repairs = sum(len(r) for r in solution.routes)
        energy = (repairs * model.score_per_repair - solution.objective) / max(model.omega_per_j,
                                                                              1e-300)
        plan = RepairPlan(routes, speed, solution.objective, repairs,
                          energy if model.omega_per_j > 0 else math.nan,
                          max(int(core.state.to_repair[world]), 1), speeds)
        if best is None or plan.objective > best.objective + 1e-12:
            best = plan
    assert best is not None
    return best


def plan_bounds_by_speed(core: NodeRepairCore, world: int = 0,
                         settings: PlanSettings = PlanSettings()) -> dict[float, float]:
    """The LP relaxation's bound of the planning model at each cruise speed tried
    (``cruise_speeds``: the scenario's own speed range), by speed."""
    return {speed: solve_plan_milp(planning_model(core, world, speed).problem,
                                   relaxation_only=True).lp_bound
            for speed in cruise_speeds(core.config, settings)}


def plan_bound(core: NodeRepairCore, world: int = 0,
               settings: PlanSettings = PlanSettings()) -> float:
    """An upper bound on δ·μ − ω·G of every plan of the planning model (any cruise speed
    tried, ``plan_bounds_by_speed``): the largest LP relaxation over those speeds. See
    docs/model.md for what it does and does not bound."""
    return max(plan_bounds_by_speed(core, world, settings).values())
