"""The turbulence exposure of an evaluation (study.world.exposure): the share of AUV-steps near
a vortex and the current speed met, checked against the trajectory recomputed by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from study.world.config import load_scenario
from study.world.core import NodeRepairCore
from study.world.evaluate import evaluate
from study.world.exposure import (
    EXPOSURE_NAMES,
    VORTEX_REACH_CORE_RADII,
    TurbulenceExposure,
    near_a_vortex,
)
from study.world.metrics import METRIC_NAMES
from study.world.ocean import CurrentField
from study.world.policies import GreedyController, RandomPolicy
from study.world.seeding import episode_seeds
from study.world.trace import trace_episode


def _lamb_oseen_speed(points: np.ndarray, config) -> np.ndarray:
    """|V_c| at points [P, 2], the sum of Lamb-Oseen vortices written out again (the
    vortex's own term is 0 at its centre)."""
    u = np.full(len(points), config.current.background_mps[0])
    v = np.full(len(points), config.current.background_mps[1])
    for vortex in config.current.vortices:
        dx, dy = points[:, 0] - vortex.x_m, points[:, 1] - vortex.y_m
        r2 = dx**2 + dy**2
        safe = np.where(r2 > 0, r2, 1.0)
        swirl = np.where(r2 > 0, vortex.circulation_m2ps / (2 * math.pi * safe)
                         * (1 - np.exp(-safe / vortex.core_radius_m**2)), 0.0)
        u -= swirl * dy
        v += swirl * dx
    return np.hypot(u, v)


def test_near_a_vortex_is_a_disc_of_core_radii_around_each_centre():
    table = CurrentField(load_scenario("turbulent").current).vortex_table[:2]  # ϱ = 15 m
    table[1, 3] = 1.0 / 4.0**2  # the second vortex with a 4 m core (1/ϱ² exact in binary)
    x0, y0 = table[0, :2]
    x1, y1 = table[1, :2]
    points = np.array([[x0 + 29.9, y0], [x0, y0 - 30.1], [x1 + 7.9, y1], [x1 + 8.0, y1],
                       [x0 + 21.0, y0 + 21.0], [x0 + 22.0, y0 + 21.0]])
    # Within, not at: exactly 2 radii (8 m of a 4 m core) is out.
    assert near_a_vortex(points, table).tolist() == [True, False, True, False, True, False]
    # A wider reach takes in what a narrower one leaves out; the batch shape is kept. At 3
    # radii, 40 m of the first centre is in (√6 radii, 36.7 m, would leave it out).
    wider = np.vstack([points, [[x0 + 40.0, y0]]])[1:].reshape(2, 3, 2)
    assert near_a_vortex(wider, table, 3.0).tolist() == [[True, True, True],
                                                         [True, True, True]]
    assert not near_a_vortex(np.array([x0 + 45.5, y0]), table, 3.0)
    assert not near_a_vortex(points, table[:0]).any()  # no vortices: never near one


@pytest.mark.parametrize("policy", ["greedy", "random"])
def test_the_exposure_of_an_episode_is_its_trajectory_counted_by_hand(policy):
    config = load_scenario("turbulent")
    seed = episode_seeds(3, 1, "validation")[0]
    make = {"greedy": lambda: GreedyController(config),
            "random": lambda: RandomPolicy(7, 2)}[policy]
    (episode,) = evaluate(config, make(), [seed], exposure=True)
    trace = trace_episode(config, make(), seed)
    after_each_step = trace.auv_position[1:].reshape(-1, 2)  # [T·N, 2]
    near = np.zeros(len(after_each_step), dtype=bool)
    for vortex in config.current.vortices:
        distance = np.hypot(after_each_step[:, 0] - vortex.x_m,
                            after_each_step[:, 1] - vortex.y_m)
        near |= distance < VORTEX_REACH_CORE_RADII * vortex.core_radius_m
    assert 0.0 < near.mean() < 1.0  # the check means something: some steps near, some not
    assert episode["vortex_step_share"] == pytest.approx(near.mean(), abs=1e-12)
    assert episode["current_speed_mps"] == pytest.approx(
        _lamb_oseen_speed(after_each_step, config).mean(), rel=1e-9)
    assert list(episode) == [*METRIC_NAMES, *EXPOSURE_NAMES, "steps"]


def test_without_vortices_the_share_is_zero_and_the_current_is_the_drift():
    config = load_scenario("calm", current__background_mps=(0.3, -0.4))
    (episode,) = evaluate(config, GreedyController(config), [11], exposure=True)
    assert episode["vortex_step_share"] == 0.0
    assert episode["current_speed_mps"] == pytest.approx(0.5, abs=1e-12)


def test_the_trainers_evaluations_leave_the_exposure_out():
    config = load_scenario("turbulent")
    (episode,) = evaluate(config, GreedyController(config), [5])
    assert list(episode) == [*METRIC_NAMES, "steps"]


def test_only_the_live_worlds_count():
    config = load_scenario("turbulent", n_auvs=3)  # 3 AUVs: not the 2 of a position's (x, y)
    core = NodeRepairCore(config, batch_size=2)
    core.reset([1, 2])
    exposure = TurbulenceExposure(core)
    assert all(math.isnan(exposure.of(0)[name]) for name in EXPOSURE_NAMES)  # before a step
    # On a centre, far from all, and on another centre; then all three on centres.
    core.state.position[0] = [[40.0, 80.0], [0.5, 0.5], [100.0, 30.0]]
    core.state.position[1] = [[40.0, 80.0], [100.0, 30.0], [160.0, 150.0]]
    core.refresh()
    exposure.add(core, np.array([0, 1]))
    exposure.add(core, np.array([0]))  # world 1's episode has ended: it no longer counts
    assert exposure.auv_steps.tolist() == [6.0, 3.0]
    assert exposure.of(0)["vortex_step_share"] == pytest.approx(2 / 3)
    assert exposure.of(1)["vortex_step_share"] == 1.0
    drift = np.hypot(*config.current.background_mps)
    # At a centre the vortex's own current vanishes: only the others' and the drift remain.
    speeds = _lamb_oseen_speed(
        np.array([[40.0, 80.0], [0.5, 0.5], [100.0, 30.0], [160.0, 150.0]]), config)
    assert exposure.of(1)["current_speed_mps"] == pytest.approx(
        (speeds[0] + speeds[2] + speeds[3]) / 3)
    assert exposure.of(0)["current_speed_mps"] == pytest.approx(
        (speeds[0] + speeds[1] + speeds[2]) / 3)
    assert speeds[1] > drift * 0.5  # not a field without vortices by mistake
