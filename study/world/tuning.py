"""The scripted baselines tuned like the learners: their free parameters chosen on validation
episodes, never on the episodes a report publishes.

The greedy controller has one free parameter, its cruise speed. ``tune_greedy_cruise`` flies it
at every speed of a grid on the first ``episodes`` validation episodes of a run seed
(``study.world.seeding``: a set disjoint from the training and the test episodes) and keeps the
speed of the highest mean net profit (Eq. 10; the mean, not the IQM, since a missed repair is
the episode that decides between two speeds; ties go to the slower speed, which flies less
energy). The study runs it as the stage ``greedy-tuning`` and evaluates the chosen speed as
the method ``greedy controller (tuned)`` beside the untuned default.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import numpy as np
from pydantic import Field, field_validator

from study.world.config import ScenarioConfig, StrictModel
from study.world.evaluate import evaluate
from study.world.policies import GreedyController
from study.world.seeding import episode_seeds

TUNING_FILE = "tuning.json"
GRID_STEP_MPS = 0.125  # the default grid: 0.5 m/s to the scenario's top speed, every 0.125 m/s
GRID_START_MPS = 0.5


class GreedyTuningConfig(StrictModel):
    """Settings of the ``greedy-tuning`` stage."""

    episodes: int = Field(20, ge=1, le=1000, description="validation episodes per speed")
    cruise_speeds_mps: tuple[float, ...] = Field(
        (), description="the grid searched (m/s); empty: from 0.5 m/s to the scenario's "
        "auv.speed_max_mps every 0.125 m/s")

    @field_validator("cruise_speeds_mps")
    @classmethod
    def _positive_and_distinct(cls, value: tuple[float, ...]) -> tuple[float, ...]:
        if any(not speed > 0 for speed in value):
            raise ValueError("every cruise speed must be above 0 m/s")
        if len(set(value)) != len(value):
            raise ValueError("a cruise speed is named twice")
        return tuple(sorted(value))


def cruise_grid(config: ScenarioConfig, speeds: Sequence[float] = ()) -> list[float]:
    """The speeds searched: ``speeds`` within the scenario's range, or the default grid; the
    scenario's top speed (the untuned controller's) is always one of them, so the tuned
    controller is never worse than the default on its validation episodes."""
    top = config.auv.speed_max_mps
    if speeds:
        outside = [s for s in speeds if s > top]
        if outside:
            raise ValueError(f"cruise speed {outside[0]} m/s is above scenario "
                             f"'{config.name}''s auv.speed_max_mps ({top} m/s)")
        return sorted({*speeds, top})
    count = int(np.floor((top - GRID_START_MPS) / GRID_STEP_MPS + 1e-9)) + 1
    grid = [round(GRID_START_MPS + i * GRID_STEP_MPS, 6) for i in range(max(count, 0))]
    return grid if grid and grid[-1] == top else [*grid, top]


def tune_greedy_cruise(config: ScenarioConfig, seed: int,
                       settings: GreedyTuningConfig) -> dict[str, Any]:
    """Every speed of the grid on the same validation episodes of ``seed``; returns the grid's
    mean metrics per speed and the chosen speed (what ``tuning.json`` holds)."""
    grid = cruise_grid(config, settings.cruise_speeds_mps)
    seeds = episode_seeds(seed, settings.episodes, "validation")
    # One batch: every speed × every episode, each world with its own cruise speed.
    speeds = np.repeat(np.asarray(grid, dtype=np.float64), len(seeds))[:, None]
    episodes = evaluate(config, GreedyController(config, cruise_speed=speeds),
                        seeds * len(grid))
    rows = []
    for index, speed in enumerate(grid):
        mine = episodes[index * len(seeds):(index + 1) * len(seeds)]
        rows.append({"cruise_speed_mps": speed,
                     **{name: float(np.mean([e[name] for e in mine])) for name in mine[0]}})
    best = max(rows, key=lambda row: (row["net_profit"], -row["cruise_speed_mps"]))
    return {"parameter": "cruise_speed_mps", "chosen": best["cruise_speed_mps"],
            "criterion": "mean net profit (Eq. 10)", "episode_set": "validation",
            "episode_seeds": seeds, "grid": rows}


def read_chosen_cruise(tuning: dict[str, Any] | str) -> float:
    """The chosen speed of a ``tuning.json`` (its text or its parsed content)."""
    data = json.loads(tuning) if isinstance(tuning, str) else tuning
    return float(data["chosen"])
