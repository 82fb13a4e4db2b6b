"""Turbulence exposure: how close to the vortices each episode's AUVs fly, and how strong a
current they meet there.

The paper says its AUVs steer around turbulent areas; Eq. 10 does not measure that, so every
evaluation episode also records, over its AUV-steps (one AUV's position after one step):

- ``vortex_step_share``: the share of AUV-steps within ``VORTEX_REACH_CORE_RADII`` core radii
  of a vortex's centre. At 2 radii a Lamb-Oseen vortex still swirls at 0.77 of its peak speed
  (Γ/(2π·2ϱ)·(1 − e⁻⁴) against 0.1016 Γ/ϱ), so the disc is where crossing costs energy. With
  no vortices the share is 0.
- ``current_speed_mps``: the mean speed |V_c| of the current at those positions (m/s),
  background drift included.

Set against the greedy controller, which flies straight at its target, the two say whether a
learner goes around the cores (a lower share) or rides their swirl (a share like the
controller's, with less energy spent).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from study.world.core import NodeRepairCore

EXPOSURE_NAMES = ("vortex_step_share", "current_speed_mps")
VORTEX_REACH_CORE_RADII = 2.0


def near_a_vortex(positions: np.ndarray, vortex_table: np.ndarray,
                  reach_core_radii: float = VORTEX_REACH_CORE_RADII) -> np.ndarray:
    """Whether each position [..., 2] (m) lies within ``reach_core_radii`` core radii of some
    vortex's centre; ``vortex_table`` rows are the core's (x0, y0, Γ/(2π), 1/ϱ²)."""
    offsets = positions[..., None, :] - vortex_table[:, :2]  # [..., V, 2]
    # d < k·ϱ  ⇔  d²/ϱ² < k²; the table holds 1/ϱ².
    scaled = (offsets**2).sum(axis=-1) * vortex_table[:, 3]
    return (scaled < reach_core_radii**2).any(axis=-1)


class TurbulenceExposure:
    """The two exposure figures of every world of a core, accumulated step by step: call
    ``add(core, live)`` after each batched step with the worlds whose episode still counts,
    then ``of(world)`` once its episode has ended."""

    def __init__(self, core: NodeRepairCore) -> None:
        self.near_steps = np.zeros(core.batch_size)  # AUV-steps near a vortex, per world
        self.speed_sum = np.zeros(core.batch_size)  # Σ |V_c| over AUV-steps, m/s
        self.auv_steps = np.zeros(core.batch_size)

    def add(self, core: NodeRepairCore, live: np.ndarray) -> None:
        positions = core.position[live]  # [L, N, 2], after the step
        near = near_a_vortex(positions, core.current.vortex_table)
        self.near_steps[live] += near.sum(axis=1)
        self.speed_sum[live] += np.hypot(core.current_here[live, :, 0],
                                         core.current_here[live, :, 1]).sum(axis=1)
        self.auv_steps[live] += positions.shape[1]

    def of(self, world: int) -> dict[str, float]:
        """World ``world``'s figures so far (NaN before its first step)."""
        steps = self.auv_steps[world]
        if steps == 0:
            return dict.fromkeys(EXPOSURE_NAMES, float("nan"))
        return {"vortex_step_share": float(self.near_steps[world] / steps),
                "current_speed_mps": float(self.speed_sum[world] / steps)}
