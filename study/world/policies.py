"""Simple baseline policies every learner must beat: random, and a scripted controller.

A policy maps a batch of observations [B, N, D] to actions [B, N, 2] in [-1, 1]. Both baselines
read only what an AUV observes, so they run unchanged on the batched core and the ParallelEnv.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from study.world.config import ScenarioConfig
from study.world.core import ObservationLayout, action_for


class Policy(Protocol):
    """Maps observations [B, N, D] to actions [B, N, 2].

    A policy may also define ``on_reset(core) -> observations | None``, called by the evaluator
    right after the worlds are reset: the clairvoyant planner reads the worlds there and installs
    its own target allocator.
    """

    def act(self, observations: np.ndarray) -> np.ndarray: ...


class RandomPolicy:
    """Uniform actions in [-1, 1]², from its own seeded generator."""

    def __init__(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def act(self, observations: np.ndarray) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, size=(*observations.shape[:-1], 2))


class GreedyController:
    """Go straight to the assigned target, stop inside the repair radius, hover, repair.

    The allocator of Eqs. 12-13 picks the target; the controller commands a ground velocity
    towards it (the motion model compensates the current within the thrust limit), slowing so
    that it does not overshoot in the last step. With no target it stops.
    """

    def __init__(self, config: ScenarioConfig, cruise_speed: float | np.ndarray | None = None):
        """``cruise_speed``: m/s, a number or one per world shaped [B, 1]; default v_max."""
        self.config = config
        self.layout = ObservationLayout(config.n_auvs)
        self.cruise_speed = config.auv.speed_max_mps if cruise_speed is None else cruise_speed

    def act(self, observations: np.ndarray) -> np.ndarray:
        cfg = self.config
        lay = self.layout
        offset = observations[..., lay.target_offset].astype(np.float64) * cfg.diagonal_m
        distance = np.sqrt((offset**2).sum(axis=-1))
        has_target = observations[..., lay.has_target] > 0.5
        v_min, v_max = cfg.auv.speed_min_mps, cfg.auv.speed_max_mps
        # Aim to end the step a little inside the repair radius, not beyond the node.
        wanted = np.clip((distance - 0.5 * cfg.nodes.repair_radius_m) / cfg.dt_s, 0.0,
                         np.minimum(self.cruise_speed, v_max))
        speed = np.where(has_target, wanted, v_min)
        # With no target: v_min along +x (a zero direction), i.e. stop when v_min = 0.
        direction = np.where(has_target[..., None], offset, 0.0)
        return action_for(cfg, speed, direction, frame=observations[..., lay.target_direction])
