"""The batched core's Python side, against values worked out here: the reset's draws in the
order its reproducibility contract states, a reset world as fresh as a new one, the state's
shapes and types, ``action_for`` (the inverse of the step's action mapping) by hand, and the
one-line reasons of ``spaces_mismatch``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from study.world.allocation import NO_TARGET
from study.world.config import load_scenario
from study.world.core import (
    CANDIDATE_SIZE,
    MOTION_SIZE,
    REWARD_TERMS,
    NodeRepairCore,
    ObservationLayout,
    WorldArrays,
    action_for,
    spaces_mismatch,
)
from study.world.policies import GreedyController


def test_a_reset_draws_the_world_in_the_order_of_its_contract():
    """Node positions, backlogs, arrival rates, severities, the damaged nodes, the failure
    times, the AUVs' positions: one generator per world, in that order (core.reset_worlds)."""
    config = load_scenario("calm", **{"nodes.failure_rate_per_s": 1e-3, "dt_s": 2.0,
                                      "max_steps": 300})
    nodes, M, N = config.nodes, config.n_nodes, config.n_auvs
    region = np.array([config.width_m, config.height_m])
    horizon = config.max_steps * config.dt_s  # 300 steps of 2 s
    core = NodeRepairCore(config, 2)
    core.reset([11, 12])
    for world, seed in enumerate([11, 12]):
        rng = np.random.default_rng(seed)
        margin = nodes.placement_margin_m
        node_position = rng.uniform(margin, region - margin, size=(M, 2))
        backlog = rng.uniform(0.0, nodes.initial_backlog_max, M) * nodes.storage_max
        arrival = rng.uniform(nodes.arrival_rate_min, nodes.arrival_rate_max, M)
        severity = rng.uniform(nodes.severity_min, nodes.severity_max, M)
        damaged = np.zeros(M, dtype=bool)
        damaged[rng.choice(M, size=config.n_damaged_at_reset, replace=False)] = True
        times = rng.exponential(1.0 / nodes.failure_rate_per_s, M)
        never = (times > horizon) | damaged
        positions = rng.uniform(0.0, region, size=(N, 2))
        np.testing.assert_array_equal(core.node_position[world], node_position)
        np.testing.assert_array_equal(core.backlog[world], backlog)
        np.testing.assert_array_equal(core.arrival_rate[world], arrival)
        np.testing.assert_array_equal(core.severity[world], severity)
        np.testing.assert_array_equal(core.damaged[world], damaged)
        assert damaged.sum() == config.n_damaged_at_reset == core.to_repair[world] == 12
        # Failures after the time limit never happen, and a node damaged now has none.
        np.testing.assert_array_equal(core.failure_time[world][~never], times[~never])
        assert np.isinf(core.failure_time[world][never]).all()
        assert (~never).sum() > 0 and (never & ~damaged).sum() > 0  # both kinds occur
        np.testing.assert_array_equal(core.position[world], positions)
        # Positions inside the region; the nodes at least the margin from its edges.
        assert (positions >= 0).all() and (positions <= region).all()
        assert (node_position >= margin).all() and (node_position <= region - margin).all()
    # A generator seeds as it is: the draws go on from where it stands.
    generator = np.random.default_rng(11)
    again = NodeRepairCore(config, 1)
    again.reset([generator])
    np.testing.assert_array_equal(again.node_position[0], core.node_position[0])
    assert not np.array_equal(generator.uniform(size=3), np.random.default_rng(11).uniform(size=3))


def _fresh_state(config, seed: int) -> WorldArrays:
    core = NodeRepairCore(config, 1)
    core.reset([seed])
    return core.state


def test_a_reset_world_is_as_fresh_as_a_new_one_and_the_others_are_untouched():
    config = load_scenario("turbulent")
    core = NodeRepairCore(config, 2)
    observations = core.reset([3, 4])
    controller = GreedyController(config)
    for _ in range(120):  # energy, returns, repairs, reward terms, a repair under way
        observations = core.step(controller.act(observations)).observations
    assert core.state.repaired.sum() > 0 and (core.state.episode_return != 0).all()
    untouched = {name: np.copy(getattr(core.state, name)[..., 1, :] if name == "term_totals"
                               else getattr(core.state, name)[1]) for name in WorldArrays._fields}
    core.reset_worlds(np.array([0]), [9])
    fresh = _fresh_state(config, 9)
    for name in WorldArrays._fields:
        now = getattr(core.state, name)
        if name == "term_totals":  # [4, B, N]
            np.testing.assert_array_equal(now[:, 0], getattr(fresh, name)[:, 0], err_msg=name)
            np.testing.assert_array_equal(now[:, 1], untouched[name], err_msg=name)
        elif name == "open_nodes":  # only the first open_count entries mean anything
            count = core.state.open_count[0]
            assert count == fresh.open_count[0] > 0
            np.testing.assert_array_equal(now[0, :count], fresh.open_nodes[0, :count])
            np.testing.assert_array_equal(now[1], untouched[name], err_msg=name)
        else:
            np.testing.assert_array_equal(now[0], getattr(fresh, name)[0], err_msg=name)
            np.testing.assert_array_equal(now[1], untouched[name], err_msg=name)
    # Fresh means zero: nothing flown, spent, earned or repaired yet.
    s = core.state
    for name in ("t", "velocity", "repair_left", "repaired", "collisions", "energy_nav",
                 "energy_hover", "episode_return", "team_repair_rate"):
        assert (getattr(s, name)[0] == 0).all(), name
    assert (s.term_totals[:, 0] == 0).all() and not s.repairing[0].any()
    totals = core.term_totals_by_name()
    assert list(totals) == list(REWARD_TERMS)
    np.testing.assert_array_equal(totals[REWARD_TERMS[0]], core.state.term_totals[0])
    totals[REWARD_TERMS[0]][:] = 123.0  # a copy: the core's own totals stay
    assert (core.state.term_totals[0] != 123.0).all()
    with pytest.raises(ValueError, match=r"^need 2 seeds, got 1$"):
        core.reset([1])
    with pytest.raises(ValueError):
        core.reset_worlds(np.array([0, 1]), [1])


def test_the_state_has_the_documented_shapes_and_types():
    config = load_scenario("calm")
    B, N, M = 3, config.n_auvs, config.n_nodes
    core = NodeRepairCore(config, B)
    assert NodeRepairCore(config).batch_size == 1
    s = core.state
    shapes = {"t": (B,), "position": (B, N, 2), "velocity": (B, N, 2),
              "current_here": (B, N, 2), "node_position": (B, M, 2), "term_totals": (4, B, N),
              "in_contact": (B, N, N), "candidates": (B, N, 1), "open_nodes": (B, M)}
    for name, shape in shapes.items():
        assert getattr(s, name).shape == shape, name
    integers = ("t", "to_repair", "target", "repaired", "collisions", "open_nodes",
                "open_count", "candidates")
    for name in integers:
        assert getattr(s, name).dtype == np.int64, name
    for name in ("damaged", "repairing", "in_contact"):
        assert getattr(s, name).dtype == np.bool_, name
    assert (s.target == NO_TARGET).all()
    # Read access by name, and a plain AttributeError for anything else.
    assert core.position is s.position
    with pytest.raises(AttributeError, match=r"^no_such_array$"):
        _ = core.no_such_array
    with pytest.raises(ValueError, match="batch_size must be >= 1, got 0"):
        NodeRepairCore(config, 0)
    scores = load_scenario("calm", **{"auv.assignment": "scores", "auv.candidates": 5,
                                      "auv.action_frame": "target"})
    assert NodeRepairCore(scores, 2).state.candidates.shape == (2, N, 5)


def _config(mode: str, frame: str = "world"):
    # v_min 0.5, v_max 1.25: a range narrower than 1 m/s, not starting at 0.
    return load_scenario("calm", **{"auv.action_mode": mode, "auv.action_frame": frame,
                                    "auv.speed_min_mps": 0.5, "auv.speed_max_mps": 1.25})


def test_action_for_in_the_cartesian_world_frame_by_hand():
    config = _config("cartesian")
    # 0.8 m/s is (0.8 − 0.5)/0.75 = 0.4 of the range; along (3, 4)/5 and along a short
    # (0.3, 0.4), whose length is below 1.
    np.testing.assert_allclose(action_for(config, 0.8, np.array([3.0, 4.0])), [0.24, 0.32])
    np.testing.assert_allclose(action_for(config, 0.8, np.array([0.3, 0.4])), [0.24, 0.32])
    # A zero direction means +x; speeds beyond the range are clipped to it.
    np.testing.assert_allclose(action_for(config, 0.8, np.array([0.0, 0.0])), [0.4, 0.0])
    np.testing.assert_allclose(action_for(config, 3.0, np.array([0.0, -2.0])), [0.0, -1.0])
    np.testing.assert_allclose(action_for(config, 0.1, np.array([1.0, 0.0])), [0.0, 0.0])
    # Batched: [..., 2] in, [..., 2] out, speeds per row.
    batch = action_for(config, np.array([0.5, 1.25]), np.array([[1.0, 0.0], [0.0, 1.0]]))
    np.testing.assert_allclose(batch, [[0.0, 0.0], [0.0, 1.0]])


def test_action_for_in_the_polar_world_frame_by_hand():
    config = _config("polar")
    # a0 = 2·0.4 − 1 = −0.2; a1 = the heading / π.
    np.testing.assert_allclose(action_for(config, 0.8, np.array([0.0, 5.0])), [-0.2, 0.5])
    np.testing.assert_allclose(action_for(config, 1.25, np.array([-1.0, -1.0])),
                               [1.0, -0.75])


def test_action_for_in_the_target_frame_by_hand():
    config = _config("cartesian", "target")
    needs_frame = r"^auv\.action_frame = 'target': action_for needs the frame$"
    with pytest.raises(ValueError, match=needs_frame):
        action_for(config, 0.8, np.array([1.0, 0.0]))
    east = np.array([1.0, 0.0])
    # Target due north: east is 90° to its right, (0, −1) in the frame.
    np.testing.assert_allclose(action_for(config, 0.8, east, frame=np.array([0.0, 1.0])),
                               [0.0, -0.4], atol=1e-12)
    # Target due west: east is straight behind, (−1, 0).
    np.testing.assert_allclose(action_for(config, 0.8, east, frame=np.array([-1.0, 0.0])),
                               [-0.4, 0.0], atol=1e-12)
    # Target along (0.6, 0.8): east is (0.6, −0.8) in the frame.
    np.testing.assert_allclose(action_for(config, 0.8, east, frame=np.array([0.6, 0.8])),
                               [0.24, -0.32], atol=1e-12)
    # No target (a zero frame): the world frame.
    north = np.array([0.0, 1.0])
    np.testing.assert_allclose(action_for(config, 0.8, north, frame=np.zeros(2)), [0.0, 0.4],
                               atol=1e-12)
    polar = _config("polar", "target")
    np.testing.assert_allclose(action_for(polar, 0.8, east, frame=np.array([0.0, 1.0])),
                               [-0.2, -0.5], atol=1e-12)


def test_action_for_commands_what_the_step_flies_in_still_water():
    """The inverse, end to end: the ground velocity the step flies for the action that
    action_for gives is the speed and direction asked for (calm water has no current)."""
    config = load_scenario("calm", **{"auv.action_mode": "cartesian"})
    assert config.current.vortices == () and tuple(config.current.background_mps) == (0, 0)
    core = NodeRepairCore(config, 1)
    core.reset([0])
    heading = math.radians(30.0)
    direction = np.array([math.cos(heading), math.sin(heading)])
    actions = np.zeros((1, config.n_auvs, core.action_size))
    actions[0, :, :MOTION_SIZE] = action_for(config, 1.5, np.tile(direction, (config.n_auvs, 1)))
    core.step(actions)
    np.testing.assert_allclose(core.velocity[0], 1.5 * np.tile(direction, (config.n_auvs, 1)),
                               rtol=1e-9)


def test_spaces_mismatch_names_what_is_wrong_in_one_line():
    base = ObservationLayout(3).size
    assert spaces_mismatch(3, base, MOTION_SIZE) is None
    assert spaces_mismatch(3, base + 2 * CANDIDATE_SIZE, MOTION_SIZE + 2) is None
    assert spaces_mismatch(3, base - 1, MOTION_SIZE) == (
        f"observations of size {base - 1}, the node-repair world's with 3 AUVs are of size "
        f"{base} (+ {CANDIDATE_SIZE} per candidate under score assignment)")
    assert spaces_mismatch(3, base + 1, MOTION_SIZE) is not None  # not a whole candidate row
    assert spaces_mismatch(3, base + 2 * CANDIDATE_SIZE, MOTION_SIZE + 3) == (
        f"actions of size {MOTION_SIZE + 3}, the node-repair world's are of size "
        f"{MOTION_SIZE + 2} (with observations of size {base + 2 * CANDIDATE_SIZE}: "
        f"2 candidates)")


def test_the_fused_greedy_step_flies_as_the_allocator_called_from_python():
    """The step runs the greedy allocator compiled into its kernel; any other allocator is
    called from Python. The greedy one called from Python (a wrapper, so not the fused path)
    gives the same episodes."""
    from study.world.allocation import greedy_allocation

    config = load_scenario("turbulent", **{"nodes.failure_rate_per_s": 2e-3})
    fused, called = NodeRepairCore(config, 3), NodeRepairCore(config, 3)
    called.allocate = lambda priority, feasible: greedy_allocation(priority, feasible)
    observations = [core.reset([5, 6, 7]) for core in (fused, called)]
    controllers = [GreedyController(config), GreedyController(config)]
    retargets = 0
    for _ in range(300):
        before = fused.target.copy()
        for i, core in enumerate((fused, called)):
            observations[i] = core.step(controllers[i].act(observations[i])).observations
        np.testing.assert_array_equal(fused.target, called.target)
        np.testing.assert_array_equal(fused.position, called.position)
        retargets += int((fused.target != before).sum())
    np.testing.assert_array_equal(observations[0], observations[1])
    assert retargets > 10  # the allocations did change along the way
