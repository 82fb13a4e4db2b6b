"""The batched node-repair core: B independent worlds stepped at once on arrays [B, N, ·].

This is the one transition function of the project. The PettingZoo ``ParallelEnv`` in
``study.world.env`` is a view over it with B = 1; data collection and evaluation use it directly
with large B. Every world draws all its randomness at reset from its own generator (node
layout, backlogs, arrival rates, the damaged set, severities, scheduled failure times and AUV
starts), so stepping is deterministic and a batch of B worlds equals B separate worlds.

The step is compiled with numba: plain loops over worlds, AUVs and nodes, written next to the
equations they implement (docs/design.md says why: both the one-world and the 1024-world speed
targets are out of reach of array-at-a-time numpy). Large batches are split into ranges of
worlds stepped on all cores at once (the compiled loops release the GIL). It stays one file
over 600 lines on purpose: the step's eight parts below share the world's array layout and
numba compiles them together, so splitting them would scatter one equation-ordered loop over
modules whose cached kernels numba would not invalidate together. One step of one world, in
order:

 1. action → commanded ground velocity u (``auv.action_mode``: "cartesian", u = (a0, a1)·v_max
    with ‖u‖ clipped to v_max, or "polar", speed from a0 and heading a1·π); an AUV that is
    repairing holds station (u = 0), and so does one without a target under
    ``auv.idle = "hold"``;
 2. through-water velocity w = u − V_c(x), capped at the thrust limit; the AUV moves with the
    ground velocity V_c(x) + w and stops at the region's border;
 3. energy: P(‖mean of the through-water velocity at start, midpoint and end‖)·dt (Eqs. 6-7),
    booked as hover energy (Eq. 5) for an AUV holding station to repair;
 4. repairs: a repair in progress counts down and, when done, restores the node and counts it
    for its AUV (Eq. 9); an AUV that ends the step within the repair radius of its damaged
    target starts one;
 5. nodes: backlogs evolve, scheduled failures happen;
 6. collisions (closer than the collision distance, counted once per approach) and the
    reward terms R1-R4 (Eqs. 15-18);
 7. termination (nothing left to repair, no failure pending) or truncation (time limit);
 8. the repair priorities of Eq. 2 for the allocator (Eqs. 12-13), which picks next targets;
    then observations.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from operator import attrgetter
from typing import NamedTuple

import numpy as np

from study.world.allocation import NO_TARGET, _greedy_world, get_allocator, greedy_allocation
from study.world.config import ScenarioConfig
from study.world.energy import (
    drag_exponent,
    drag_power_coefficient,
    mean_relative_velocity,
    propulsion_power_w,
)
from study.world.kernels import world_helper, world_kernel
from study.world.nodes import repair_priority
from study.world.ocean import CurrentField, current_at
from study.world.threads import run_in_chunks

REWARD_TERMS = ("energy", "repair", "collision", "priority")
# Each agent's spaces (study.world.env, study.world.gym_env): an action is MOTION_SIZE numbers
# (the motion command), then under ``auv.assignment = "scores"`` one score per candidate node
# (``action_size``); every entry of an action or an observation lies within SPACE_BOUNDS.
MOTION_SIZE = 2
ACTION_SIZE = MOTION_SIZE  # the action of the allocator mode (environment v0-v4)
SPACE_BOUNDS = (-1.0, 1.0)
# What a kept target is worth to the allocator under ``auv.reassign = "when_free"`` (v6): above
# any score, which the step clips to SPACE_BOUNDS.
KEPT_TARGET_SCORE = 2.0
ENERGY, REPAIR, COLLISION, PRIORITY = range(4)


# One AUV's observation, slot by slot, in order: (name, width, what it holds). This table is the
# one source of the layout: ``ObservationLayout``'s slices and indices are built from it, the
# compiled step writes through the offsets derived from it (``_O_*`` below), and the
# environment card's table (study/world/env.py) is checked against it by a test. After the last
# slot come the other AUVs' offsets, 2 numbers each (``others_start``). It lives in this file
# because numba freezes the offsets into the cached kernels, and numba's cache notices only
# changes to the file that defines the kernels.
OBSERVATION_SLOTS: tuple[tuple[str, int, str], ...] = (
    ("position", 2, "own position, 2x/W − 1 and 2y/H − 1"),
    ("velocity", 2, "own ground velocity / v_max"),
    ("current", 2, "the current at its position / v_max"),
    ("target_offset", 2, "offset to its target node / region diagonal (0 without a target)"),
    ("has_target", 1, "1 if a target is assigned"),
    ("target_backlog", 1, "the target's backlog fraction 1 − θ/θ_max"),
    ("target_deficit", 1, "the target's transmission deficit 1 − ℓ/ℓ_max"),
    ("repairing", 1, "1 while holding station to repair"),
    ("repair_progress", 1, "fraction of the repair time done"),
    ("near_border", 1, "1 within the border margin"),
    ("damaged_fraction", 1, "fraction of nodes currently damaged"),
    ("time_left", 1, "fraction of the episode left"),
    # The approach at the scale an AUV acts on (v1): the offset / diagonal above spans only
    # ±0.02 over the 6 m repair radius, so a policy that reads it must divide by a tiny norm.
    ("target_direction", 2, "unit vector towards the target (0 without one)"),
    ("target_distance", 1, "distance to the target / the approach radius d_r of Eq. 18, ≤ 1"),
)


# Under ``auv.assignment = "scores"`` (v5) the observation ends with K candidate rows, one per
# node the AUV may score, each of these slots in order. Row 0 is the AUV's current target when
# it has one; the others are the open nodes (damaged, nobody repairing them) of highest Eq. 2
# priority for this AUV, best first (or the nearest, ``auv.candidates_by = "distance"``). A row
# without a node is all zeros.
CANDIDATE_SLOTS: tuple[tuple[str, int, str], ...] = (
    ("valid", 1, "1 if the row holds a node"),
    ("direction", 2, "unit vector towards the node"),
    ("distance", 1, "distance to the node / region diagonal"),
    ("priority", 1, "Eq. 2's priority Q for this AUV, as Q / (1 + |Q|)"),
    ("backlog", 1, "the node's backlog fraction 1 − θ/θ_max"),
    ("deficit", 1, "the node's transmission deficit 1 − ℓ/ℓ_max"),
    ("claimed", 1, "1 if another AUV has the node as its target"),
    ("nearest_other", 1, "the nearest other free AUV's distance to it / diagonal (1: none)"),
)
CANDIDATE_SIZE = sum(width for _, width, _ in CANDIDATE_SLOTS)


class ObservationLayout:
    """Where each quantity sits in an AUV's observation vector (all entries in [-1, 1]).

    One class attribute per entry of ``OBSERVATION_SLOTS``: a slice for a slot of several
    numbers, an index for one (``position = slice(0, 2)``, ``has_target = 8``, ...); then
    ``others_start``, where the other AUVs' offsets begin, 2 each, in agent order (/ the
    region diagonal, or / (d + d_s) with ``auv.others_offsets = "squashed"``); then, with
    ``n_candidates`` > 0, that many candidate rows of ``CANDIDATE_SIZE`` from
    ``candidates_start`` (``candidate(k, slot)`` says where a slot of row k sits).
    """

    others_start: int

    def __init__(self, n_auvs: int, n_candidates: int = 0) -> None:
        self.n_auvs = n_auvs
        self.n_candidates = n_candidates

    @classmethod
    def of(cls, config: ScenarioConfig) -> ObservationLayout:
        """The layout of a scenario's observations (its AUVs, and its candidates if any)."""
        return cls(config.n_auvs, candidate_count(config))

    @property
    def candidates_start(self) -> int:
        return self.others_start + 2 * (self.n_auvs - 1)

    @property
    def size(self) -> int:
        return self.candidates_start + CANDIDATE_SIZE * self.n_candidates

    def candidate(self, k: int, slot: str) -> slice | int:
        """Where ``slot`` of candidate row k sits (a slice for a slot of several numbers)."""
        base = self.candidates_start + CANDIDATE_SIZE * k + _CANDIDATE_OFFSETS[slot]
        width = _CANDIDATE_WIDTHS[slot]
        return slice(base, base + width) if width > 1 else base

    def candidate_slots(self, slot: str) -> np.ndarray:
        """The indices of ``slot`` (its first number) in every candidate row: [K]."""
        first = self.candidates_start + _CANDIDATE_OFFSETS[slot]
        return first + CANDIDATE_SIZE * np.arange(self.n_candidates)

    @classmethod
    def slots(cls) -> list[tuple[str, slice | int, str]]:
        """(name, slice or index, what it holds) of every slot, in order, ``others_start``
        last (as ``slice(others_start, None)``)."""
        rows = [(name, getattr(cls, name), text) for name, _, text in OBSERVATION_SLOTS]
        others = ("offsets to the other AUVs / diagonal (or / (d + d_s), squashed), 2 each, "
                  "in agent order")
        return [*rows, ("others_start", slice(cls.others_start, None), others)]


def _build_layout() -> None:
    start = 0
    for name, width, _ in OBSERVATION_SLOTS:
        setattr(ObservationLayout, name, slice(start, start + width) if width > 1 else start)
        start += width
    ObservationLayout.others_start = start


_build_layout()
_CANDIDATE_OFFSETS = {name: sum(w for _, w, _ in CANDIDATE_SLOTS[:i])
                      for i, (name, _, _) in enumerate(CANDIDATE_SLOTS)}
_CANDIDATE_WIDTHS = {name: width for name, width, _ in CANDIDATE_SLOTS}


def candidate_count(config: ScenarioConfig) -> int:
    """K, the candidate rows of an observation and scores of an action (0: allocator mode)."""
    return config.auv.candidates if config.auv.assignment == "scores" else 0


def action_size(config: ScenarioConfig) -> int:
    """The numbers of one AUV's action: the motion command, then one score per candidate."""
    return MOTION_SIZE + candidate_count(config)


def spaces_mismatch(n_auvs: int, obs_dim: int, act_dim: int) -> str | None:
    """Why observations of ``obs_dim`` and actions of ``act_dim`` numbers are not those of a
    node-repair world of ``n_auvs`` AUVs (in either assignment mode); None if they are."""
    base = ObservationLayout(n_auvs).size
    extra = obs_dim - base
    if extra < 0 or extra % CANDIDATE_SIZE:
        return (f"observations of size {obs_dim}, the node-repair world's with {n_auvs} AUVs "
                f"are of size {base} (+ {CANDIDATE_SIZE} per candidate under score assignment)")
    n_candidates = extra // CANDIDATE_SIZE
    if act_dim != MOTION_SIZE + n_candidates:
        return (f"actions of size {act_dim}, the node-repair world's are of size "
                f"{MOTION_SIZE + n_candidates} (with observations of size {obs_dim}: "
                f"{n_candidates} candidates)")
    return None


def _offset(name: str) -> int:
    where = getattr(ObservationLayout, name)
    return where.start if isinstance(where, slice) else where


# The offsets the compiled step writes at. Module-level integers are compile-time constants to
# numba, so a write through them costs what a literal index did.
_O_POSITION = _offset("position")
_O_VELOCITY = _offset("velocity")
_O_CURRENT = _offset("current")
_O_TARGET_OFFSET = _offset("target_offset")
_O_HAS_TARGET = _offset("has_target")
_O_TARGET_BACKLOG = _offset("target_backlog")
_O_TARGET_DEFICIT = _offset("target_deficit")
_O_REPAIRING = _offset("repairing")
_O_REPAIR_PROGRESS = _offset("repair_progress")
_O_NEAR_BORDER = _offset("near_border")
_O_DAMAGED_FRACTION = _offset("damaged_fraction")
_O_TIME_LEFT = _offset("time_left")
_O_TARGET_DIRECTION = _offset("target_direction")
_O_TARGET_DISTANCE = _offset("target_distance")
_O_OTHERS = ObservationLayout.others_start
_C_VALID = _CANDIDATE_OFFSETS["valid"]
_C_DIRECTION = _CANDIDATE_OFFSETS["direction"]
_C_DISTANCE = _CANDIDATE_OFFSETS["distance"]
_C_PRIORITY = _CANDIDATE_OFFSETS["priority"]
_C_BACKLOG = _CANDIDATE_OFFSETS["backlog"]
_C_DEFICIT = _CANDIDATE_OFFSETS["deficit"]
_C_CLAIMED = _CANDIDATE_OFFSETS["claimed"]
_C_NEAREST_OTHER = _CANDIDATE_OFFSETS["nearest_other"]


class WorldArrays(NamedTuple):
    """The whole mutable state of B worlds. Shapes: B worlds, N AUVs, M nodes."""

    t: np.ndarray  # [B] steps taken
    position: np.ndarray  # [B, N, 2] m
    velocity: np.ndarray  # [B, N, 2] ground velocity of the last step, m/s
    current_here: np.ndarray  # [B, N, 2] V_c at each AUV, m/s
    node_position: np.ndarray  # [B, M, 2] m
    backlog: np.ndarray  # [B, M] θ_max − θ_i, data units
    arrival_rate: np.ndarray  # [B, M] λ_i, units/s
    severity: np.ndarray  # [B, M] fraction of ℓ_max a node keeps while damaged
    damaged: np.ndarray  # [B, M] bool
    failure_time: np.ndarray  # [B, M] s; inf: no failure pending
    to_repair: np.ndarray  # [B] 𝓑: nodes damaged so far this episode
    target: np.ndarray  # [B, N] node index or -1
    repairing: np.ndarray  # [B, N] bool: holding station over the target
    repair_left: np.ndarray  # [B, N] s
    repaired: np.ndarray  # [B, N] 𝓑_j^c
    collisions: np.ndarray  # [B, N] C_j, events this AUV took part in
    in_contact: np.ndarray  # [B, N, N] bool, closer than the collision distance now
    energy_nav: np.ndarray  # [B, N] J
    energy_hover: np.ndarray  # [B, N] J
    episode_return: np.ndarray  # [B, N]
    term_totals: np.ndarray  # [4, B, N] episode sums of the weighted reward terms
    team_repair_rate: np.ndarray  # [B] Σ_j μ_j after the last step
    open_nodes: np.ndarray  # [B, M] indices of the damaged nodes nobody is repairing, first
    open_count: np.ndarray  # [B] how many entries of open_nodes are valid
    candidates: np.ndarray  # [B, N, K] the nodes of each AUV's candidate rows, -1 for none


# What the compiled step reads of a scenario: (kernel name, type, source), one row per constant.
# The source is a dotted path into ``ScenarioConfig`` or a function of the config (a derived
# constant or a unit conversion). ``Params`` and ``params_of`` are both built from this list,
# so a new scenario constant is one row here, plus its use in the kernel.
PARAMETERS: tuple[tuple[str, type, str | Callable[[ScenarioConfig], object]], ...] = (
    ("width", float, "width_m"),
    ("height", float, "height_m"),
    ("dt", float, "dt_s"),
    ("max_steps", int, "max_steps"),
    ("speed_min", float, "auv.speed_min_mps"),
    ("speed_max", float, "auv.speed_max_mps"),
    # Action mode: (a0, a1) a ground-velocity vector (True) or (speed, heading).
    ("cartesian", bool, lambda c: c.auv.action_mode == "cartesian"),
    # Action frame: directions relative to the way to the target (True) or the world's axes.
    ("target_frame", bool, lambda c: c.auv.action_frame == "target"),
    # The other AUVs' offsets: / (d + d_s) (True, v3) or / the region diagonal.
    ("squashed_others", bool, lambda c: c.auv.others_offsets == "squashed"),
    # An AUV without a target holds station (True, v4) or is commanded by its action.
    ("idle_hold", bool, lambda c: c.auv.idle == "hold"),
    # The AUVs' scores pick the targets (True, v5), or the allocator from Eq. 2 alone.
    ("score_assignment", bool, lambda c: c.auv.assignment == "scores"),
    # Under scores, an AUV bound for a node keeps it until it is free again (True, v6).
    ("reassign_when_free", bool, lambda c: c.auv.reassign == "when_free"),
    ("n_candidates", int, candidate_count),
    # The candidate rows after the target: the nearest open nodes (True) or by Eq. 2.
    ("candidates_by_distance", bool, lambda c: c.auv.candidates_by == "distance"),
    ("thrust_limit", float, "auv.thrust_limit_mps"),
    ("collision_distance", float, "auv.collision_distance_m"),
    ("safety_distance", float, "auv.safety_distance_m"),
    ("border_margin", float, "auv.border_margin_m"),
    ("power_coefficient", float, lambda c: drag_power_coefficient(c.energy)),
    ("power_exponent", int, lambda c: drag_exponent(c.energy)),
    ("hotel_power", float, "energy.hotel_power_w"),
    ("storage_max", float, "nodes.storage_max"),
    ("rate_max", float, "nodes.transmission_rate_max"),
    ("epsilon", float, "nodes.epsilon"),
    ("epsilon_prime", float, "nodes.epsilon_prime"),
    ("xi", float, "nodes.xi"),
    ("repair_radius", float, "nodes.repair_radius_m"),
    ("repair_time", float, "nodes.repair_time_s"),
    ("w_energy", float, "reward.energy_weight"),
    ("w_repair", float, "reward.repair_weight"),
    ("w_collision", float, "reward.collision_weight"),
    ("w_priority", float, "reward.priority_weight"),
    ("energy_scale", float, "reward.energy_scale_j"),
    ("priority_offset", float, "reward.priority_offset_m"),
    ("priority_radius", float, "reward.priority_radius_m"),
    # R2 from μ(t) itself (True) or from its increment.
    ("repair_level", bool, lambda c: c.reward.repair_term == "level"),
)

Params = NamedTuple("Params", [(name, kind) for name, kind, _ in PARAMETERS])
Params.__doc__ = """Scenario constants the compiled step reads: a flat, typed view of
``ScenarioConfig`` (a tuple of scalars, which numba passes by value), one field per row of
``PARAMETERS``."""


def _read(config: ScenarioConfig, source: str | Callable[[ScenarioConfig], object]) -> object:
    return source(config) if callable(source) else attrgetter(source)(config)


def params_of(config: ScenarioConfig) -> Params:
    """The ``Params`` of a scenario, each value converted to its row's type."""
    return Params(*(kind(_read(config, source)) for _, kind, source in PARAMETERS))


def action_for(config: ScenarioConfig, speed: np.ndarray | float,
               direction: np.ndarray, frame: np.ndarray | None = None) -> np.ndarray:
    """The actions [..., 2] that command a ground speed (m/s) along ``direction`` [..., 2].

    The inverse of the step's action mapping in either ``auv.action_mode``; ``direction`` need
    not be of unit length, and a zero direction means +x. The speed is clipped to
    [v_min, v_max], the range an action can command. With ``auv.action_frame = "target"``,
    ``frame`` [..., 2] is the unit vector towards each AUV's target (the observation's
    ``target_direction``; zero without one: the world frame).
    """
    auv = config.auv
    v_min, v_max = auv.speed_min_mps, auv.speed_max_mps
    direction = np.asarray(direction, dtype=np.float64)
    if auv.action_frame == "target":
        if frame is None:
            raise ValueError("auv.action_frame = 'target': action_for needs the frame")
        fx, fy = (np.asarray(frame, dtype=np.float64)[..., k] for k in (0, 1))
        world = (fx == 0.0) & (fy == 0.0)
        fx = np.where(world, 1.0, fx)
        # The frame's coordinates of the direction: rotate by minus the frame's angle.
        direction = np.stack([direction[..., 0] * fx + direction[..., 1] * fy,
                              direction[..., 1] * fx - direction[..., 0] * fy], axis=-1)
    # Fraction of the speed range: the polar a0 maps it to [-1, 1], the cartesian norm is it.
    fraction = np.clip((np.asarray(speed, dtype=np.float64) - v_min) / max(v_max - v_min, 1e-12),
                       0.0, 1.0)
    actions = np.empty((*direction.shape[:-1], 2))
    if auv.action_mode == "polar":
        actions[..., 0] = 2.0 * fraction - 1.0
        actions[..., 1] = np.arctan2(direction[..., 1], direction[..., 0]) / np.pi
        return actions
    length = np.sqrt((direction**2).sum(axis=-1))
    unit_x = np.where(length > 0, direction[..., 0] / np.where(length > 0, length, 1.0), 1.0)
    unit_y = np.where(length > 0, direction[..., 1] / np.where(length > 0, length, 1.0), 0.0)
    actions[..., 0] = unit_x * fraction
    actions[..., 1] = unit_y * fraction
    return actions


class StepOutput(NamedTuple):
    """What one batched step returns. Shapes: B worlds, N AUVs."""

    observations: np.ndarray  # [B, N, obs_dim] float32
    rewards: np.ndarray  # [B, N]
    reward_terms: dict[str, np.ndarray]  # each [B, N], weighted, summing to ``rewards``
    terminated: np.ndarray  # [B] bool
    truncated: np.ndarray  # [B] bool
    energy_j: np.ndarray  # [B, N] joules spent this step


# ------------------------------------------------------------------------------ compiled step
# The helpers are inlined: passing the whole state tuple to a real call per node would copy it.


@world_helper
def _transmission_rate(s: WorldArrays, p: Params, b: int, m: int) -> float:
    """ℓ_i: the full rate when healthy, the kept fraction of it when damaged."""
    return p.rate_max * s.severity[b, m] if s.damaged[b, m] else p.rate_max


@world_helper
def _finish_repair(s: WorldArrays, b: int, j: int) -> None:
    s.damaged[b, s.target[b, j]] = False
    s.repaired[b, j] += 1
    s.repairing[b, j] = False
    s.target[b, j] = -1


@world_helper
def _commanded_velocity(a0: float, a1: float, speed_min: float, speed_max: float,
                        cartesian: bool) -> tuple[float, float]:
    """The ground velocity (m/s) an action (a0, a1) commands; see ``action_for``."""
    a0 = min(max(a0, -1.0), 1.0)
    a1 = min(max(a1, -1.0), 1.0)
    span = speed_max - speed_min
    if not cartesian:  # speed from a0, heading a1·π (the authors' code)
        speed = speed_min + (a0 + 1.0) * 0.5 * span
        return speed * math.cos(a1 * math.pi), speed * math.sin(a1 * math.pi)
    # (a0, a1) is the direction; its norm, clipped to 1, sets the speed within [v_min, v_max].
    norm = math.sqrt(a0 * a0 + a1 * a1)
    if norm == 0.0:  # no direction: v_min along +x, as the polar mode's a1 = 0
        return speed_min, 0.0
    scale = (speed_min + min(norm, 1.0) * span) / norm
    return a0 * scale, a1 * scale


@world_helper
def _move_and_spend(s, p, vortices, background, actions, step_energy, b: int, j: int) -> None:
    """Steps 1-3 for AUV j of world b: motion under the current, then Eqs. 5-7."""
    dt = p.dt
    # 1. Commanded ground velocity; station-keeping while repairing (and, with
    #    ``auv.idle = "hold"``, without a target).
    ux, uy = _commanded_velocity(actions[b, j, 0], actions[b, j, 1], p.speed_min,
                                 p.speed_max, p.cartesian)
    m = s.target[b, j]
    if p.target_frame and m >= 0:  # rotate the frame's x axis onto the way to the target
        fx, fy = _towards(s, b, j, m, _node_distance(s, b, j, m))
        if fx != 0.0 or fy != 0.0:
            ux, uy = ux * fx - uy * fy, ux * fy + uy * fx
    if s.repairing[b, j] or (p.idle_hold and m < 0):
        ux = 0.0
        uy = 0.0
    # 2. Through-water velocity w = u − V_c(x0), capped by the thrust limit.
    cx0 = s.current_here[b, j, 0]
    cy0 = s.current_here[b, j, 1]
    wx = ux - cx0
    wy = uy - cy0
    w_norm = math.sqrt(wx * wx + wy * wy)
    if w_norm > p.thrust_limit:
        wx *= p.thrust_limit / w_norm
        wy *= p.thrust_limit / w_norm
    x0 = s.position[b, j, 0]
    y0 = s.position[b, j, 1]
    x1 = min(max(x0 + (cx0 + wx) * dt, 0.0), p.width)  # the border stops the AUV
    y1 = min(max(y0 + (cy0 + wy) * dt, 0.0), p.height)
    gx = (x1 - x0) / dt
    gy = (y1 - y0) / dt
    # 3. Eq. 6: through-water velocity g − V_c at start, midpoint and end, averaged;
    #    Eq. 7 (or Eq. 5 when holding station): power at that mean speed, times dt.
    cxm, cym = current_at(0.5 * (x0 + x1), 0.5 * (y0 + y1), vortices, background)
    cx1, cy1 = current_at(x1, y1, vortices, background)
    mean_x = mean_relative_velocity(gx - cx0, gx - cxm, gx - cx1)
    mean_y = mean_relative_velocity(gy - cy0, gy - cym, gy - cy1)
    mean_speed = math.sqrt(mean_x * mean_x + mean_y * mean_y)
    energy = propulsion_power_w(mean_speed, p.power_coefficient, p.power_exponent,
                                p.hotel_power) * dt
    step_energy[b, j] = energy
    if s.repairing[b, j]:
        s.energy_hover[b, j] += energy
    else:
        s.energy_nav[b, j] += energy
    s.position[b, j, 0] = x1
    s.position[b, j, 1] = y1
    s.velocity[b, j, 0] = gx
    s.velocity[b, j, 1] = gy
    s.current_here[b, j, 0] = cx1
    s.current_here[b, j, 1] = cy1


@world_helper
def _node_distance(s: WorldArrays, b: int, j: int, m: int) -> float:
    dx = s.position[b, j, 0] - s.node_position[b, m, 0]
    dy = s.position[b, j, 1] - s.node_position[b, m, 1]
    return math.sqrt(dx * dx + dy * dy)


@world_helper
def _towards(s: WorldArrays, b: int, j: int, m: int, distance: float) -> tuple[float, float]:
    """The unit vector from AUV j to node m, ``distance`` apart; (0, 0) on the node. The
    observation's target_direction and the target frame of the actions."""
    if distance <= 0.0:
        return 0.0, 0.0
    return ((s.node_position[b, m, 0] - s.position[b, j, 0]) / distance,
            (s.node_position[b, m, 1] - s.position[b, j, 1]) / distance)


@world_helper
def _pair_distance(s: WorldArrays, b: int, j: int, k: int) -> float:
    dx = s.position[b, j, 0] - s.position[b, k, 0]
    dy = s.position[b, j, 1] - s.position[b, k, 1]
    return math.sqrt(dx * dx + dy * dy)


@world_helper
def _repair_step(s, p, previous_target, b: int) -> None:
    """Step 4 for world b: finish the repairs in progress, then start new ones on arrival."""
    n_auvs = s.position.shape[1]
    for j in range(n_auvs):
        previous_target[b, j] = s.target[b, j]
        if s.repairing[b, j]:
            s.repair_left[b, j] -= p.dt
            if s.repair_left[b, j] <= 1e-9:
                _finish_repair(s, b, j)
    for j in range(n_auvs):
        m = s.target[b, j]
        if (m >= 0 and not s.repairing[b, j] and s.damaged[b, m]
                and _node_distance(s, b, j, m) <= p.repair_radius):
            s.repairing[b, j] = True
            s.repair_left[b, j] = p.repair_time
            if p.repair_time <= 0.0:
                _finish_repair(s, b, j)


@world_helper
def _node_step(s, p, b: int) -> tuple[bool, bool]:
    """Step 5 for world b: backlog b_i += (λ_i − ℓ_i)·dt within [0, θ_max], and the scheduled
    failures. Returns (a failure still scheduled, a node damaged now)."""
    now = s.t[b] * p.dt
    pending = False
    any_damaged = False
    for m in range(s.node_position.shape[1]):
        rate = _transmission_rate(s, p, b, m)
        backlog = s.backlog[b, m] + (s.arrival_rate[b, m] - rate) * p.dt
        s.backlog[b, m] = min(max(backlog, 0.0), p.storage_max)
        if s.failure_time[b, m] <= now:
            s.damaged[b, m] = True
            s.failure_time[b, m] = np.inf
            s.to_repair[b] += 1
        pending |= s.failure_time[b, m] < np.inf
        any_damaged |= s.damaged[b, m]
    return pending, any_damaged


@world_helper
def _collide_and_reward(s, p, rewards, terms, step_energy, previous_target, b: int) -> float:
    """Step 6 for world b: collisions (rising edge of contact) and rewards R1-R4. Returns the
    team's repair rate now (Σ_j 𝓑_j^c / 𝓑, Eq. 16's sum)."""
    n_auvs = s.position.shape[1]
    repaired_total = 0
    for j in range(n_auvs):
        repaired_total += s.repaired[b, j]
    rate_now = repaired_total / max(s.to_repair[b], 1)
    repair_signal = rate_now if p.repair_level else rate_now - s.team_repair_rate[b]
    s.team_repair_rate[b] = rate_now
    for j in range(n_auvs):
        closeness = 0.0
        for k in range(n_auvs):
            if k == j:
                continue
            d = _pair_distance(s, b, j, k)
            contact = d < p.collision_distance
            if contact and not s.in_contact[b, j, k]:
                s.collisions[b, j] += 1
            s.in_contact[b, j, k] = contact
            # Eq. 17 read as min(d, d_s)/d_s − 1 ∈ [−1, 0]: zero beyond d_s.
            closeness += min(d, p.safety_distance) / p.safety_distance - 1.0
        # R1 (Eq. 15): this step's energy, normalised.
        terms[ENERGY, b, j] = -p.w_energy * step_energy[b, j] / p.energy_scale
        # R2 (Eq. 16): the team's repair rate, the same for every AUV.
        terms[REPAIR, b, j] = p.w_repair * repair_signal
        # R3 (Eq. 17), averaged over the other N − 1 AUVs.
        terms[COLLISION, b, j] = p.w_collision * closeness / max(n_auvs - 1, 1)
        # R4 (Eq. 18): 1/(D + o) within d_r of the target that was being approached.
        m = previous_target[b, j]
        r_priority = 0.0
        if m >= 0:
            distance = _node_distance(s, b, j, m)
            if distance <= p.priority_radius:
                r_priority = p.w_priority / (distance + p.priority_offset)
        terms[PRIORITY, b, j] = r_priority
        reward = 0.0
        for term in range(4):
            reward += terms[term, b, j]
            s.term_totals[term, b, j] += terms[term, b, j]
        rewards[b, j] = reward
        s.episode_return[b, j] += reward
    return rate_now


@world_helper
def _step_world(s, p, vortices, background, actions, rewards, terms, step_energy,
                terminated, truncated, previous_target, priority, feasible, b: int) -> None:
    """Steps 1-8 for world b."""
    n_auvs = s.position.shape[1]
    # Steps 1-3: motion and energy.
    for j in range(n_auvs):
        _move_and_spend(s, p, vortices, background, actions, step_energy, b, j)
    s.t[b] += 1
    _repair_step(s, p, previous_target, b)  # step 4
    pending, any_damaged = _node_step(s, p, b)  # step 5
    rate_now = _collide_and_reward(s, p, rewards, terms, step_energy, previous_target, b)

    # Step 7: episode end. With R2 as a level, an early finish would forfeit the level
    # reward of the steps it saved: pay it now, so finishing never loses to loitering.
    terminated[b] = not any_damaged and not pending
    if terminated[b] and p.repair_level:
        bonus = p.w_repair * rate_now * (p.max_steps - s.t[b])
        for j in range(n_auvs):
            terms[REPAIR, b, j] += bonus
            s.term_totals[REPAIR, b, j] += bonus
            rewards[b, j] += bonus
            s.episode_return[b, j] += bonus
    truncated[b] = s.t[b] >= p.max_steps and not terminated[b]
    # Step 8: priorities for the next allocation.
    _priorities_world(s, p, priority, feasible, b)


@world_kernel
def _step_worlds(s, p, vortices, background, actions, rewards, terms, step_energy,
                 terminated, truncated, previous_target, priority, feasible,
                 start: int, stop: int) -> None:
    """Steps 1-8 for worlds start … stop − 1 (threads share the batch by ranges)."""
    for b in range(start, stop):
        _step_world(s, p, vortices, background, actions, rewards, terms, step_energy,
                    terminated, truncated, previous_target, priority, feasible, b)


@world_kernel
def _step_greedy_observe(s, p, vortices, background, actions, rewards, terms, step_energy,
                         terminated, truncated, previous_target, priority, feasible,
                         new_target, auv_taken, node_taken, obs, start: int, stop: int) -> None:
    """The whole step for worlds start … stop − 1 with the greedy allocator, in one pass."""
    for b in range(start, stop):
        _step_world(s, p, vortices, background, actions, rewards, terms, step_energy,
                    terminated, truncated, previous_target, priority, feasible, b)
        _greedy_world(priority, feasible, s.open_nodes, s.open_count, new_target, auv_taken,
                      node_taken, b)
        _observe_world(s, p, new_target, obs, b)


@world_helper
def _node_urgency(s: WorldArrays, p: Params, b: int, m: int) -> float:
    """The node's part of Eq. 2, θ_max / ((θ_i + ε)(ℓ_i + ε')): the priority at distance 0."""
    return repair_priority(p.storage_max - s.backlog[b, m], _transmission_rate(s, p, b, m), 0.0,
                           p.storage_max, p.epsilon, p.epsilon_prime, p.xi)


@world_helper
def _priorities_world(s, p, priority, feasible, b: int) -> None:
    """Eq. 2 for every free AUV × open node (damaged, nobody repairing it).

    Lists the open nodes in ``s.open_nodes``; only the pairs of free AUVs and open nodes are
    feasible, and only their priorities are written.
    """
    n_auvs, n_nodes = s.position.shape[1], s.node_position.shape[1]
    count = 0
    for m in range(n_nodes):
        for j in range(n_auvs):
            feasible[b, j, m] = False
        if not s.damaged[b, m]:
            continue
        claimed = False
        for j in range(n_auvs):
            claimed |= s.repairing[b, j] and s.target[b, j] == m
        if claimed:
            continue
        s.open_nodes[b, count] = m
        count += 1
        urgency = _node_urgency(s, p, b, m)  # the node's part of Eq. 2 once, then −ξ d each
        for j in range(n_auvs):
            if not s.repairing[b, j]:
                feasible[b, j, m] = True
                priority[b, j, m] = urgency - p.xi * _node_distance(s, b, j, m)
    s.open_count[b] = count


@world_helper
def _choose_candidates(s: WorldArrays, p: Params, b: int, j: int) -> None:
    """AUV j's candidate nodes: its current target first, then the open nodes of highest
    Eq. 2 priority for it, or the nearest (ties: the lower index); none while it repairs."""
    first = 0
    for k in range(p.n_candidates):
        s.candidates[b, j, k] = NO_TARGET
    if s.repairing[b, j]:
        return
    if s.target[b, j] >= 0:
        s.candidates[b, j, 0] = s.target[b, j]
        first = 1
    for k in range(first, p.n_candidates):
        best_value = -np.inf
        best_node = NO_TARGET
        for i in range(s.open_count[b]):
            m = s.open_nodes[b, i]
            listed = False
            for earlier in range(k):
                listed |= s.candidates[b, j, earlier] == m
            if listed:
                continue
            distance = _node_distance(s, b, j, m)
            if p.candidates_by_distance:
                value = -distance
            else:
                value = _node_urgency(s, p, b, m) - p.xi * distance
            if value > best_value:
                best_value = value
                best_node = m
        if best_node < 0:
            return
        s.candidates[b, j, k] = best_node


@world_helper
def _observe_candidates(s: WorldArrays, p: Params, o: np.ndarray, b: int, j: int,
                        diagonal: float) -> None:
    """AUV j's candidate rows (CANDIDATE_SLOTS), after its candidates are chosen."""
    n_auvs = s.position.shape[1]
    start = _O_OTHERS + 2 * (n_auvs - 1)
    for k in range(p.n_candidates):
        col = start + k * CANDIDATE_SIZE
        for i in range(CANDIDATE_SIZE):
            o[col + i] = 0.0
        m = s.candidates[b, j, k]
        if m < 0:
            continue
        distance = _node_distance(s, b, j, m)
        value = _node_urgency(s, p, b, m) - p.xi * distance
        claimed = 0.0
        nearest = diagonal
        for other in range(n_auvs):
            if other == j:
                continue
            if s.target[b, other] == m:
                claimed = 1.0
            if not s.repairing[b, other]:
                nearest = min(nearest, _node_distance(s, b, other, m))
        o[col + _C_VALID] = 1.0
        o[col + _C_DIRECTION], o[col + _C_DIRECTION + 1] = _towards(s, b, j, m, distance)
        o[col + _C_DISTANCE] = distance / diagonal
        o[col + _C_PRIORITY] = value / (1.0 + abs(value))
        o[col + _C_BACKLOG] = s.backlog[b, m] / p.storage_max
        o[col + _C_DEFICIT] = 1.0 - _transmission_rate(s, p, b, m) / p.rate_max
        o[col + _C_CLAIMED] = claimed
        o[col + _C_NEAREST_OTHER] = nearest / diagonal


@world_helper
def _observe_world(s, p, new_target, obs, b: int) -> None:
    """Adopt the allocator's targets (an AUV that is repairing keeps its own; under score
    assignment the targets were adopted at the step's start), then observe."""
    n_auvs, n_nodes = s.position.shape[1], s.node_position.shape[1]
    diagonal = math.sqrt(p.width * p.width + p.height * p.height)
    damaged_count = 0
    for m in range(n_nodes):
        damaged_count += s.damaged[b, m]
    for j in range(n_auvs):
        if not s.repairing[b, j] and not p.score_assignment:
            s.target[b, j] = new_target[b, j]
    for j in range(n_auvs):
        x, y = s.position[b, j, 0], s.position[b, j, 1]
        o = obs[b, j]
        o[_O_POSITION] = 2.0 * x / p.width - 1.0
        o[_O_POSITION + 1] = 2.0 * y / p.height - 1.0
        o[_O_VELOCITY] = s.velocity[b, j, 0] / p.speed_max
        o[_O_VELOCITY + 1] = s.velocity[b, j, 1] / p.speed_max
        o[_O_CURRENT] = s.current_here[b, j, 0] / p.speed_max
        o[_O_CURRENT + 1] = s.current_here[b, j, 1] / p.speed_max
        m = s.target[b, j]
        if m >= 0:
            o[_O_TARGET_OFFSET] = (s.node_position[b, m, 0] - x) / diagonal
            o[_O_TARGET_OFFSET + 1] = (s.node_position[b, m, 1] - y) / diagonal
            o[_O_HAS_TARGET] = 1.0
            o[_O_TARGET_BACKLOG] = s.backlog[b, m] / p.storage_max
            o[_O_TARGET_DEFICIT] = 1.0 - _transmission_rate(s, p, b, m) / p.rate_max
            distance = _node_distance(s, b, j, m)
            o[_O_TARGET_DIRECTION], o[_O_TARGET_DIRECTION + 1] = _towards(s, b, j, m, distance)
            o[_O_TARGET_DISTANCE] = distance / p.priority_radius
        else:
            o[_O_TARGET_OFFSET] = 0.0
            o[_O_TARGET_OFFSET + 1] = 0.0
            o[_O_HAS_TARGET] = 0.0
            o[_O_TARGET_BACKLOG] = 0.0
            o[_O_TARGET_DEFICIT] = 0.0
            o[_O_TARGET_DIRECTION] = 0.0
            o[_O_TARGET_DIRECTION + 1] = 0.0
            o[_O_TARGET_DISTANCE] = 0.0
        o[_O_REPAIRING] = s.repairing[b, j]
        progress = 1.0 - s.repair_left[b, j] / p.repair_time if p.repair_time > 0 else 1.0
        o[_O_REPAIR_PROGRESS] = progress if s.repairing[b, j] else 0.0
        o[_O_NEAR_BORDER] = (x <= p.border_margin or y <= p.border_margin
                             or x >= p.width - p.border_margin or y >= p.height - p.border_margin)
        o[_O_DAMAGED_FRACTION] = damaged_count / n_nodes
        o[_O_TIME_LEFT] = 1.0 - s.t[b] / p.max_steps
        col = _O_OTHERS
        for k in range(n_auvs):
            if k != j:
                # Squashed, the safety band (d < d_s) spans half the unit radius rather
                # than 3.5% of it (d_s / diagonal); far AUVs keep their direction.
                scale = diagonal
                if p.squashed_others:
                    scale = _pair_distance(s, b, j, k) + p.safety_distance
                o[col] = (s.position[b, k, 0] - x) / scale
                o[col + 1] = (s.position[b, k, 1] - y) / scale
                col += 2
        if p.score_assignment:
            _choose_candidates(s, p, b, j)
            _observe_candidates(s, p, o, b, j, diagonal)
        for i in range(o.shape[0]):
            o[i] = min(max(o[i], -1.0), 1.0)


@world_kernel
def _observe_worlds(s, p, new_target, obs, start: int, stop: int) -> None:
    for b in range(start, stop):
        _observe_world(s, p, new_target, obs, b)


@world_kernel
def _score_matrices(s, p, actions, priority, feasible, start: int, stop: int) -> None:
    """The team's scores as the allocator's input (v5): AUV j may take only the nodes of its
    candidate rows, each valued at its score for that row (clipped to [-1, 1]). Under
    ``reassign_when_free`` (v6) an AUV with a target may take only it, valued above any
    score, so that every allocator leaves it there."""
    n_auvs, n_nodes = s.position.shape[1], s.node_position.shape[1]
    for b in range(start, stop):
        for j in range(n_auvs):
            for m in range(n_nodes):
                feasible[b, j, m] = False
            if s.repairing[b, j]:
                continue
            if p.reassign_when_free and s.target[b, j] >= 0:
                feasible[b, j, s.target[b, j]] = True
                priority[b, j, s.target[b, j]] = KEPT_TARGET_SCORE
                continue
            for k in range(p.n_candidates):
                m = s.candidates[b, j, k]
                if m >= 0:
                    feasible[b, j, m] = True
                    priority[b, j, m] = min(max(actions[b, j, MOTION_SIZE + k], -1.0), 1.0)


@world_kernel
def _adopt_targets(s, new_target, start: int, stop: int) -> None:
    """Every AUV that is not repairing takes its allocated target (-1: none)."""
    for b in range(start, stop):
        for j in range(s.target.shape[1]):
            if not s.repairing[b, j]:
                s.target[b, j] = new_target[b, j]


@world_kernel
def _priorities_all(s, p, priority, feasible) -> None:
    for b in range(s.t.shape[0]):
        _priorities_world(s, p, priority, feasible, b)


@world_kernel
def _prepare_world(s, vortices, background, collision_distance: float, b: int) -> None:
    """Derived state of a freshly drawn world: local current and contacts."""
    n_auvs = s.position.shape[1]
    for j in range(n_auvs):
        u, v = current_at(s.position[b, j, 0], s.position[b, j, 1], vortices, background)
        s.current_here[b, j, 0] = u
        s.current_here[b, j, 1] = v
        for k in range(n_auvs):
            s.in_contact[b, j, k] = k != j and _pair_distance(s, b, j, k) < collision_distance


# ------------------------------------------------------------------------------ the core


class NodeRepairCore:
    """B independent node-repair worlds of one scenario."""

    def __init__(self, config: ScenarioConfig, batch_size: int = 1) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.config = config
        self.batch_size = batch_size
        self.n_auvs = config.n_auvs
        self.n_nodes = config.n_nodes
        self.layout = ObservationLayout.of(config)
        self.action_size = action_size(config)
        self.current = CurrentField(config.current)
        self.allocate = get_allocator(config.allocator)
        self.params = params_of(config)
        self._region = np.array([config.width_m, config.height_m])
        B, N, M = batch_size, self.n_auvs, self.n_nodes
        self.state = WorldArrays(
            t=np.zeros(B, dtype=np.int64),
            position=np.zeros((B, N, 2)),
            velocity=np.zeros((B, N, 2)),
            current_here=np.zeros((B, N, 2)),
            node_position=np.zeros((B, M, 2)),
            backlog=np.zeros((B, M)),
            arrival_rate=np.zeros((B, M)),
            severity=np.ones((B, M)),
            damaged=np.zeros((B, M), dtype=np.bool_),
            failure_time=np.full((B, M), np.inf),
            to_repair=np.zeros(B, dtype=np.int64),
            target=np.full((B, N), NO_TARGET, dtype=np.int64),
            repairing=np.zeros((B, N), dtype=np.bool_),
            repair_left=np.zeros((B, N)),
            repaired=np.zeros((B, N), dtype=np.int64),
            collisions=np.zeros((B, N), dtype=np.int64),
            in_contact=np.zeros((B, N, N), dtype=np.bool_),
            energy_nav=np.zeros((B, N)),
            energy_hover=np.zeros((B, N)),
            episode_return=np.zeros((B, N)),
            term_totals=np.zeros((4, B, N)),
            team_repair_rate=np.zeros(B),
            open_nodes=np.zeros((B, M), dtype=np.int64),
            open_count=np.zeros(B, dtype=np.int64),
            candidates=np.full((B, N, max(candidate_count(config), 1)), NO_TARGET,
                               dtype=np.int64),
        )
        # Output buffers, reused every step (results are copied out).
        self._obs = np.zeros((B, N, self.layout.size), dtype=np.float32)
        self._rewards = np.zeros((B, N))
        self._terms = np.zeros((4, B, N))
        self._step_energy = np.zeros((B, N))
        self._terminated = np.zeros(B, dtype=np.bool_)
        self._truncated = np.zeros(B, dtype=np.bool_)
        self._priority = np.zeros((B, N, M))
        self._feasible = np.zeros((B, N, M), dtype=np.bool_)
        self._actions = np.zeros((B, N, self.action_size))
        self._previous_target = np.zeros((B, N), dtype=np.int64)
        self._new_target = np.zeros((B, N), dtype=np.int64)  # allocator scratch space
        self._auv_taken = np.zeros((B, N), dtype=np.bool_)
        self._node_taken = np.zeros((B, M), dtype=np.bool_)

    def __getattr__(self, name: str):
        # Read access to the state arrays by name: core.position, core.damaged, ...
        state = self.__dict__.get("state")
        if state is not None and name in WorldArrays._fields:
            return getattr(state, name)
        raise AttributeError(name)

    # ---------------------------------------------------------------------------- derived

    @property
    def energy(self) -> np.ndarray:
        """G_j (Eq. 8) so far, joules: [B, N]."""
        return self.state.energy_nav + self.state.energy_hover

    @property
    def transmission_rate(self) -> np.ndarray:
        """ℓ_i: [B, M] units/s."""
        s, rate_max = self.state, self.config.nodes.transmission_rate_max
        return np.where(s.damaged, s.severity * rate_max, rate_max)

    @property
    def free_storage(self) -> np.ndarray:
        """θ_i: [B, M]."""
        return self.config.nodes.storage_max - self.state.backlog

    def repair_rate_per_auv(self) -> np.ndarray:
        """μ_j = 𝓑_j^c / 𝓑 (Eq. 9): [B, N]; 0 where nothing needed repair."""
        return self.state.repaired / np.maximum(self.state.to_repair, 1)[:, None]

    def term_totals_by_name(self) -> dict[str, np.ndarray]:
        return {name: self.state.term_totals[i].copy() for i, name in enumerate(REWARD_TERMS)}

    # ---------------------------------------------------------------------------- reset

    def reset(self, seeds: list[int | None] | list[np.random.Generator]) -> np.ndarray:
        """Reset every world, world b from ``seeds[b]``; returns observations [B, N, D]."""
        if len(seeds) != self.batch_size:
            raise ValueError(f"need {self.batch_size} seeds, got {len(seeds)}")
        return self.reset_worlds(np.arange(self.batch_size), seeds)

    def reset_worlds(
        self, worlds: np.ndarray, seeds: list[int | None] | list[np.random.Generator]
    ) -> np.ndarray:
        """Reset the listed worlds (the others are untouched); returns all observations.

        A seed is an int, None (fresh entropy) or a ``numpy.random.Generator`` to draw from.
        """
        cfg, s = self.config, self.state
        nodes = cfg.nodes
        N, M = self.n_auvs, self.n_nodes
        margin = nodes.placement_margin_m
        horizon = cfg.max_steps * cfg.dt_s
        for w, seed in zip(np.asarray(worlds), seeds, strict=True):
            rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
            # The order of the draws is part of the reproducibility contract: keep it.
            s.node_position[w] = rng.uniform(margin, self._region - margin, size=(M, 2))
            s.backlog[w] = rng.uniform(0.0, nodes.initial_backlog_max, M) * nodes.storage_max
            s.arrival_rate[w] = rng.uniform(nodes.arrival_rate_min, nodes.arrival_rate_max, M)
            s.severity[w] = rng.uniform(nodes.severity_min, nodes.severity_max, M)
            damaged = np.zeros(M, dtype=bool)
            damaged[rng.choice(M, size=cfg.n_damaged_at_reset, replace=False)] = True
            if nodes.failure_rate_per_s > 0:
                times = rng.exponential(1.0 / nodes.failure_rate_per_s, M)
            else:
                times = np.full(M, np.inf)
            # A failure after the time limit never happens; a node damaged now has none.
            times[(times > horizon) | damaged] = np.inf
            s.damaged[w] = damaged
            s.failure_time[w] = times
            s.position[w] = rng.uniform(0.0, self._region, size=(N, 2))
            s.t[w] = 0
            s.velocity[w] = 0.0
            s.to_repair[w] = damaged.sum()
            s.target[w] = NO_TARGET
            s.repairing[w] = False
            s.repair_left[w] = 0.0
            s.repaired[w] = 0
            s.collisions[w] = 0
            s.energy_nav[w] = 0.0
            s.energy_hover[w] = 0.0
            s.episode_return[w] = 0.0
            s.term_totals[:, w] = 0.0
            s.team_repair_rate[w] = 0.0
        return self.refresh(worlds)

    def refresh(self, worlds: np.ndarray | None = None) -> np.ndarray:
        """Recompute what derives from positions (local current, contacts, distances,
        targets) for the listed worlds, e.g. after placing AUVs or nodes by hand; returns
        all observations."""
        s = self.state
        worlds = np.arange(self.batch_size) if worlds is None else np.asarray(worlds)
        for w in worlds:
            _prepare_world(s, self.current.vortex_table, self.current.background,
                           self.config.auv.collision_distance_m, int(w))
        # Re-allocating the untouched worlds gives them the targets they already have: the
        # allocation is a deterministic function of a state that has not changed.
        _priorities_all(s, self.params, self._priority, self._feasible)
        return self._finish_step()

    # ---------------------------------------------------------------------------- step

    def step(self, actions: np.ndarray) -> StepOutput:
        """Advance every world by dt. ``actions`` [B, N, A] in [-1, 1]: the motion command, read
        per ``auv.action_mode`` (a ground-velocity vector, or speed and heading), then under
        ``auv.assignment = "scores"`` one score per candidate row, from which the allocator
        picks the targets before anything moves."""
        self._actions[...] = actions
        if self.params.score_assignment:
            run_in_chunks(_score_matrices, self.batch_size, self.state, self.params,
                          self._actions, self._priority, self._feasible)
            run_in_chunks(_adopt_targets, self.batch_size, self.state,
                          self.allocate(self._priority, self._feasible))
        step_args = (
            self.state, self.params, self.current.vortex_table, self.current.background,
            self._actions, self._rewards, self._terms, self._step_energy,
            self._terminated, self._truncated, self._previous_target,
            self._priority, self._feasible,
        )
        if self.allocate is greedy_allocation and not self.params.score_assignment:
            # One pass per world: step, allocate, observe (one hand-off to the threads).
            run_in_chunks(_step_greedy_observe, self.batch_size, *step_args,
                          self._new_target, self._auv_taken, self._node_taken, self._obs)
            observations = self._obs.copy()
        else:
            run_in_chunks(_step_worlds, self.batch_size, *step_args)
            observations = self._finish_step()
        terms = self._terms.copy()
        return StepOutput(
            observations=observations,
            rewards=self._rewards.copy(),
            reward_terms={name: terms[i] for i, name in enumerate(REWARD_TERMS)},
            terminated=self._terminated.copy(),
            truncated=self._truncated.copy(),
            energy_j=self._step_energy.copy(),
        )

    def _finish_step(self) -> np.ndarray:
        """Allocate targets (Eqs. 12-13) from the priorities just computed, then observe.
        Under score assignment the targets stay: the next step's scores pick them."""
        new_target = (self.state.target if self.params.score_assignment
                      else self.allocate(self._priority, self._feasible))
        run_in_chunks(_observe_worlds, self.batch_size, self.state, self.params, new_target,
                      self._obs)
        return self._obs.copy()
