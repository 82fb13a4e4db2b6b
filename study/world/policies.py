"""Simple baseline policies every learner must beat: random, and a scripted controller.

A policy maps a batch of observations [B, N, D] to actions [B, N, A] in [-1, 1] (A = 2, the
motion command, plus one score per candidate node under ``auv.assignment = "scores"``). Both
baselines read only what an AUV observes, so they run unchanged on the batched core and the
ParallelEnv.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from study.world.config import ScenarioConfig
from study.world.core import MOTION_SIZE, ObservationLayout, action_for


class Policy(Protocol):
    """Maps observations [B, N, D] to actions [B, N, A].

    A policy may also define ``on_reset(core) -> observations | None``, called by the evaluator
    right after the worlds are reset: the clairvoyant planner reads the worlds there and installs
    its own target allocator.
    """

    def act(self, observations: np.ndarray) -> np.ndarray: ...


class RandomPolicy:
    """Uniform actions in [-1, 1]^A, from its own seeded generator (A: ``action_size``)."""

    def __init__(self, seed: int | None = None, action_size: int = MOTION_SIZE) -> None:
        self.rng = np.random.default_rng(seed)
        self.action_size = action_size

    def act(self, observations: np.ndarray) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, size=(*observations.shape[:-1], self.action_size))


class GreedyController:
    """Go straight to the assigned target, stop inside the repair radius, hover, repair.

    The allocator of Eqs. 12-13 picks the target; the controller commands a ground velocity
    towards it (the motion model compensates the current within the thrust limit), slowing so
    that it does not overshoot in the last step. With no target it stops. Under
    ``auv.assignment = "scores"`` it scores each candidate by the Eq. 2 priority its row shows,
    so the allocator picks as it would from Eq. 2 among the candidates, and sets its speed for
    its best-scored candidate.
    """

    def __init__(self, config: ScenarioConfig, cruise_speed: float | np.ndarray | None = None):
        """``cruise_speed``: m/s, a number or one per world shaped [B, 1]; default v_max."""
        self.config = config
        self.layout = ObservationLayout.of(config)
        self.cruise_speed = config.auv.speed_max_mps if cruise_speed is None else cruise_speed

    def act(self, observations: np.ndarray) -> np.ndarray:
        if self.layout.n_candidates:
            scores = candidate_priorities(self.layout, observations)
            return self.act_towards(observations, scores.argmax(axis=-1), scores)
        lay = self.layout
        offset = observations[..., lay.target_offset].astype(np.float64) * self.config.diagonal_m
        has_target = observations[..., lay.has_target] > 0.5
        return self._motion(offset, has_target, observations[..., lay.target_direction])

    def act_towards(self, observations: np.ndarray, chosen: np.ndarray,
                    scores: np.ndarray) -> np.ndarray:
        """Scores mode: the actions that fly towards candidate row ``chosen`` [B, N] (the
        scores [B, N, K] should make the allocator pick it), then the scores."""
        lay = self.layout
        row = chosen[..., None]
        valid = np.take_along_axis(observations[..., lay.candidate_slots("valid")], row, -1)[..., 0]
        distance = np.take_along_axis(
            observations[..., lay.candidate_slots("distance")], row, -1)[..., 0]
        direction = np.stack([np.take_along_axis(
            observations[..., lay.candidate_slots("direction") + axis], row, -1)[..., 0]
            for axis in (0, 1)], axis=-1).astype(np.float64)
        offset = direction * (distance * self.config.diagonal_m)[..., None]
        motion = self._motion(offset, valid > 0.5, direction)
        return np.concatenate([motion, scores], axis=-1)

    def _motion(self, offset: np.ndarray, has_target: np.ndarray,
                frame: np.ndarray) -> np.ndarray:
        """The motion command towards a target at ``offset`` [..., 2] (m) in the action frame
        whose x axis is ``frame`` (the way to the target the step will fly to)."""
        cfg = self.config
        distance = np.sqrt((offset**2).sum(axis=-1))
        v_min, v_max = cfg.auv.speed_min_mps, cfg.auv.speed_max_mps
        # Aim to end the step a little inside the repair radius, not beyond the node.
        wanted = np.clip((distance - 0.5 * cfg.nodes.repair_radius_m) / cfg.dt_s, 0.0,
                         np.minimum(self.cruise_speed, v_max))
        speed = np.where(has_target, wanted, v_min)
        # With no target: v_min along +x (a zero direction), i.e. stop when v_min = 0.
        direction = np.where(has_target[..., None], offset, 0.0)
        return action_for(cfg, speed, direction, frame=frame)


class NearestNodeController(GreedyController):
    """The greedy controller choosing by distance alone (environment v5): each AUV scores its
    candidate rows nearest first, so the allocator sends every AUV to the nearest node that no
    nearer AUV takes. Eq. 10 pays every repair the same, so on a short horizon the nearest
    node is the plan's next one more often than the most urgent (docs/model.md, "The learned
    assignment"); it needs ``auv.assignment = "scores"`` (it has nothing to score otherwise)."""

    def __init__(self, config: ScenarioConfig, cruise_speed: float | np.ndarray | None = None):
        if config.auv.assignment != "scores":
            raise ValueError("the nearest-node controller needs auv.assignment = 'scores' "
                             "(the allocator decides the targets otherwise)")
        super().__init__(config, cruise_speed)

    def act(self, observations: np.ndarray) -> np.ndarray:
        lay = self.layout
        valid = observations[..., lay.candidate_slots("valid")] > 0.5
        distance = observations[..., lay.candidate_slots("distance")].astype(np.float64)
        scores = np.where(valid, 1.0 - distance, -1.0)  # distance / diagonal ≤ 1: nearer higher
        return self.act_towards(observations, scores.argmax(axis=-1), scores)


def candidate_priorities(layout: ObservationLayout, observations: np.ndarray) -> np.ndarray:
    """Each candidate row's Eq. 2 priority as observed (Q / (1 + |Q|), monotone in Q), −1 for
    an empty row: scores under which the allocator picks as it would from Eq. 2. [B, N, K]"""
    valid = observations[..., layout.candidate_slots("valid")] > 0.5
    priority = observations[..., layout.candidate_slots("priority")].astype(np.float64)
    return np.where(valid, priority, -1.0)
