"""The planner and the bound fly the scenario's own vehicles: their cruise speeds come from the
scenario's speed range (auv.speed_min_mps..auv.speed_max_mps), not from fixed numbers."""

from __future__ import annotations

import pytest

from solvers.planner import (
    DEFAULT_CRUISE_SPEEDS,
    PlanSettings,
    cruise_speeds,
    plan_bound,
    plan_bounds_by_speed,
    plan_world,
)
from study.world.config import load_scenario
from study.world.core import NodeRepairCore


def _world(**overrides) -> NodeRepairCore:
    config = load_scenario("calm", nodes__failure_rate_per_s=0.0, **{"n_nodes": 8, **overrides})
    core = NodeRepairCore(config, batch_size=1)
    core.reset([1])
    return core


@pytest.mark.parametrize("preset", ["calm", "turbulent"])
def test_the_default_range_tries_exactly_the_speeds_it_always_tried(preset):
    """[0, 2] m/s: the plans and bounds of every committed report are computed as before."""
    assert cruise_speeds(load_scenario(preset)) == DEFAULT_CRUISE_SPEEDS == (0.5, 0.75, 1.0,
                                                                               1.5, 2.0)


@pytest.mark.parametrize(("low", "high", "expected"), [
    (0.0, 0.3, (0.3,)),
    (0.0, 1.2, (0.5, 0.75, 1.0, 1.2)),
    (1.0, 2.0, (1.0, 1.5, 2.0)),
    (0.0, 3.0, (0.5, 0.75, 1.0, 1.5, 2.0, 3.0)),
    (2.5, 2.5, (2.5,)),
])
def test_cruise_speeds_fit_the_scenario_range(low, high, expected):
    config = load_scenario("calm", auv__speed_min_mps=low, auv__speed_max_mps=high)
    assert cruise_speeds(config) == expected
    # explicit candidates are clipped into the range too
    clipped = cruise_speeds(config, PlanSettings(cruise_speeds=(0.1, 10.0)))
    assert clipped == tuple(sorted({min(max(0.1, low), high), high}))


@pytest.mark.parametrize("max_steps", [100, 200])
def test_the_bound_falls_when_the_speed_limit_falls(max_steps):
    """A horizon too short to repair every node at a crawl: the slower the vehicles may go,
    the less any plan can repair (with fixed speeds of 0.5-2 m/s the bound stayed put)."""
    bounds = [plan_bound(_world(n_nodes=30, max_steps=max_steps, auv__speed_max_mps=v))
              for v in (2.0, 1.0, 0.3, 0.05)]
    assert bounds == sorted(bounds, reverse=True) and len(set(bounds)) == 4, bounds
    assert list(plan_bounds_by_speed(_world(auv__speed_max_mps=0.3))) == [0.3]


def test_the_plan_says_which_speeds_it_tried_and_flies_one_of_them():
    core = _world(auv__speed_max_mps=1.2)
    plan = plan_world(core, 0, PlanSettings(iterations=200))
    assert plan.speeds_tried == (0.5, 0.75, 1.0, 1.2)
    assert plan.cruise_speed in plan.speeds_tried
