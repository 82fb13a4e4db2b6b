"""The greedy controller tuned on validation episodes (study.world.tuning)."""

from __future__ import annotations

import numpy as np
import pytest

from study.world.config import load_scenario
from study.world.evaluate import evaluate
from study.world.policies import GreedyController
from study.world.seeding import episode_set_of
from study.world.tuning import (
    GreedyTuningConfig,
    cruise_grid,
    read_chosen_cruise,
    tune_greedy_cruise,
)


def _small():
    return load_scenario("calm", n_auvs=2, max_steps=120)


def test_the_default_grid_runs_from_half_a_metre_a_second_to_the_top_speed():
    config = load_scenario("calm")
    assert config.auv.speed_max_mps == 2.0
    assert cruise_grid(config) == [0.5 + 0.125 * i for i in range(13)]
    slower = load_scenario("calm", **{"auv.speed_max_mps": 1.3})
    assert cruise_grid(slower)[-2:] == [1.25, 1.3]  # the top speed always, off the step


def test_a_given_grid_gets_the_top_speed_and_refuses_a_speed_above_it():
    config = load_scenario("calm")
    assert cruise_grid(config, (1.0, 0.75)) == [0.75, 1.0, 2.0]
    with pytest.raises(ValueError, match=r"cruise speed 2\.5 m/s is above"):
        cruise_grid(config, (1.0, 2.5))


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="above 0"):
        GreedyTuningConfig(cruise_speeds_mps=(0.0, 1.0))
    with pytest.raises(ValueError, match="twice"):
        GreedyTuningConfig(cruise_speeds_mps=(1.0, 1.0))
    with pytest.raises(ValueError):
        GreedyTuningConfig(episodes=0)


def test_the_tuning_keeps_the_best_mean_of_validation_episodes_each_speed_flown_alone():
    config = _small()
    result = tune_greedy_cruise(config, 3, GreedyTuningConfig(
        episodes=3, cruise_speeds_mps=(0.75, 1.25)))
    assert result["episode_set"] == "validation"
    assert {episode_set_of(s) for s in result["episode_seeds"]} == {"validation"}
    speeds = [row["cruise_speed_mps"] for row in result["grid"]]
    assert speeds == [0.75, 1.25, 2.0]
    for row in result["grid"]:  # the batched grid equals each speed evaluated on its own
        alone = evaluate(config, GreedyController(config, cruise_speed=row["cruise_speed_mps"]),
                         result["episode_seeds"])
        np.testing.assert_allclose(row["net_profit"],
                                   np.mean([e["net_profit"] for e in alone]), rtol=1e-12)
    best = max(result["grid"], key=lambda row: row["net_profit"])
    assert read_chosen_cruise(result) == best["cruise_speed_mps"]


def test_a_tie_goes_to_the_slower_speed(monkeypatch):
    import study.world.tuning as tuning

    def flat(config, policy, seeds):
        return [{"net_profit": 1.0, "repair_rate": 0.5} for _ in seeds]

    monkeypatch.setattr(tuning, "evaluate", flat)
    result = tuning.tune_greedy_cruise(_small(), 0, GreedyTuningConfig(
        episodes=2, cruise_speeds_mps=(1.0, 1.5)))
    assert result["chosen"] == 1.0

