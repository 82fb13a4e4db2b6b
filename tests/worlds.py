"""Test helpers: small controlled worlds built on the real core."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from study.world.config import ScenarioConfig, load_scenario
from study.world.core import NodeRepairCore
from study.world.core import action_for as core_action_for


def still_water(**overrides) -> ScenarioConfig:
    """The calm preset with no random failures: deterministic layouts for physics tests."""
    base = {"nodes__failure_rate_per_s": 0.0}
    base.update(overrides)
    return load_scenario("calm", **base)


def placed_core(
    config: ScenarioConfig,
    auv_positions: list[tuple[float, float]],
    node_positions: list[tuple[float, float]] | None = None,
    damaged: list[bool] | None = None,
    seed: int = 0,
) -> NodeRepairCore:
    """A one-world core reset from ``seed``, then with AUVs (and nodes) placed by hand."""
    core = NodeRepairCore(config, batch_size=1)
    core.reset([seed])
    core.state.position[0] = np.asarray(auv_positions, dtype=float)
    if node_positions is not None:
        core.state.node_position[0] = np.asarray(node_positions, dtype=float)
    if damaged is not None:
        core.state.damaged[0] = np.asarray(damaged)
        core.state.to_repair[0] = int(np.sum(damaged))
    core.refresh()
    return core


def action_for(config: ScenarioConfig, speed: float, heading_rad: float) -> np.ndarray:
    """The action (a0, a1) that commands a ground speed and heading, in the config's mode."""
    return core_action_for(config, speed, np.array([np.cos(heading_rad), np.sin(heading_rad)]))


def synthetic_dataset(path: Path) -> Path:
    """A small dataset of valid shapes and values, no expert needed."""
    from rl.dataset import Dataset, save_dataset
    from rl.dataset.schema import FORMAT, empty_episodes
    from study.world.core import ObservationLayout

    episodes, steps, agents = 3, 20, 2
    rng = np.random.default_rng(0)
    arrays = empty_episodes(episodes, steps, agents, ObservationLayout(agents).size, True)
    for key in ("observations", "actions"):
        arrays[key][...] = rng.uniform(-1, 1, arrays[key].shape)
    arrays["rewards"][...] = rng.normal(size=arrays["rewards"].shape)
    arrays["lengths"][...] = steps
    arrays["truncations"][:, -1] = True
    save_dataset(Dataset(arrays, {"format": FORMAT, "mixture": "expert", "n_agents": agents,
                                  "scenario_name": "calm",
                                  "scenario_overrides": {"n_nodes": 4, "max_steps": steps}}),
                 path)
    return path
