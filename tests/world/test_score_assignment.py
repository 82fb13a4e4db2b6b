"""Environment v5, ``auv.assignment = "scores"``: the AUVs' scores pick the targets (Eqs. 12-13).

Mechanisms, checked deterministically: the candidate rows say what the card says, the scores
decide who goes where within Eqs. 12-13, the scripted controller through the scores flies
exactly the allocator mode's episodes, and the plan follower's scores give each AUV the
first node of its route that it observes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from study.world.config import ConfigError, load_scenario
from study.world.core import (
    CANDIDATE_SIZE,
    CANDIDATE_SLOTS,
    MOTION_SIZE,
    NodeRepairCore,
    ObservationLayout,
    action_size,
    spaces_mismatch,
)
from study.world.env import parallel_env
from study.world.evaluate import evaluate
from study.world.nodes import repair_priority
from study.world.policies import GreedyController

SCORES = {"auv.action_frame": "target", "auv.assignment": "scores"}


def _scores_config(name: str = "calm", **overrides):
    return load_scenario(name, **SCORES, **overrides)


def test_the_spaces_grow_by_one_score_and_one_candidate_row_per_candidate():
    config = _scores_config(n_auvs=3, **{"auv.candidates": 5})
    env = parallel_env(config)
    assert action_size(config) == MOTION_SIZE + 5
    assert env.action_space("auv_0").shape == (MOTION_SIZE + 5,)
    layout = ObservationLayout.of(config)
    assert layout.size == ObservationLayout(3).size + 5 * CANDIDATE_SIZE
    assert env.observation_space("auv_0").shape == (layout.size,)
    assert sum(width for _, width, _ in CANDIDATE_SLOTS) == CANDIDATE_SIZE
    assert spaces_mismatch(3, layout.size, MOTION_SIZE + 5) is None
    assert spaces_mismatch(3, layout.size, MOTION_SIZE + 4) is not None
    assert spaces_mismatch(3, ObservationLayout(3).size, MOTION_SIZE) is None  # allocator mode


def test_scores_need_the_target_frame():
    with pytest.raises(ConfigError, match="action_frame"):
        load_scenario("calm", **{"auv.assignment": "scores"})


def _world(config, seed: int = 4) -> tuple[NodeRepairCore, np.ndarray]:
    core = NodeRepairCore(config, 1)
    return core, core.reset([seed])


def test_candidate_rows_hold_the_open_nodes_of_highest_priority_and_their_facts():
    config = _scores_config(**{"auv.candidates": 6})
    core, obs = _world(config)
    layout, s, nodes = core.layout, core.state, config.nodes
    diagonal = math.hypot(config.width_m, config.height_m)
    for j in range(config.n_auvs):
        listed = core.candidates[0, j]
        open_nodes = np.flatnonzero(s.damaged[0])  # nobody repairs at reset
        distance = np.hypot(*(s.node_position[0, open_nodes] - s.position[0, j]).T)
        rate = np.where(s.damaged[0], s.severity[0] * nodes.transmission_rate_max,
                        nodes.transmission_rate_max)[open_nodes]
        value = repair_priority(nodes.storage_max - s.backlog[0, open_nodes], rate, distance,
                                nodes.storage_max, nodes.epsilon, nodes.epsilon_prime, nodes.xi)
        best_first = open_nodes[np.argsort(-value, kind="stable")][:6]
        assert list(listed) == list(best_first)  # no target yet: every row by priority
        for k, m in enumerate(listed):
            d = math.dist(s.node_position[0, m], s.position[0, j])
            row = obs[0, j]
            assert row[layout.candidate(k, "valid")] == 1.0
            np.testing.assert_allclose(row[layout.candidate(k, "direction")],
                                       (s.node_position[0, m] - s.position[0, j]) / d, atol=1e-6)
            assert row[layout.candidate(k, "distance")] == pytest.approx(d / diagonal, abs=1e-6)
            q = value[list(open_nodes).index(m)]
            assert row[layout.candidate(k, "priority")] == pytest.approx(q / (1 + abs(q)),
                                                                        abs=1e-6)
            assert row[layout.candidate(k, "claimed")] == 0.0  # nobody has a target yet


def test_rows_without_a_node_are_zero():
    config = _scores_config(**{"auv.candidates": 32})
    core, obs = _world(config)
    empty = np.flatnonzero(core.candidates[0, 0] < 0)
    assert empty.size == 32 - core.state.damaged[0].sum()  # more rows than damaged nodes
    for k in empty:
        start = core.layout.candidate(int(k), "valid")
        assert not obs[0, 0, start:start + CANDIDATE_SIZE].any()


def _scores_for(core: NodeRepairCore, preferred: dict[int, int]) -> np.ndarray:
    """Actions (no motion) whose scores prefer candidate row ``preferred[j]`` for AUV j."""
    actions = np.zeros((1, core.n_auvs, core.action_size))
    actions[..., MOTION_SIZE:] = -1.0
    for j, row in preferred.items():
        actions[0, j, MOTION_SIZE + row] = 1.0
    return actions


def test_the_scores_pick_the_targets_and_the_current_target_is_row_0():
    core, _ = _world(_scores_config())
    wanted = {0: 3, 1: 5}
    nodes = {j: int(core.candidates[0, j, row]) for j, row in wanted.items()}
    core.step(_scores_for(core, wanted))
    assert {j: int(core.target[0, j]) for j in wanted} == nodes
    assert [int(core.candidates[0, j, 0]) for j in wanted] == [nodes[0], nodes[1]]
    core.step(_scores_for(core, {0: 0, 1: 0}))  # row 0 keeps the target
    assert {j: int(core.target[0, j]) for j in wanted} == nodes


def test_two_auvs_wanting_one_node_the_higher_score_wins_and_eqs_12_13_hold():
    core, _ = _world(_scores_config(n_auvs=3))
    shared = int(core.candidates[0, 0, 0])
    rows = {j: int(np.flatnonzero(core.candidates[0, j] == shared)[0]) for j in range(3)}
    actions = _scores_for(core, rows)
    actions[0, 1, MOTION_SIZE + rows[1]] = 0.5  # AUV 1 wants it less than AUVs 0 and 2
    actions[0, 2, MOTION_SIZE + rows[2]] = 0.9
    actions[0, 2, MOTION_SIZE + (rows[2] + 1) % 8] = 0.2  # AUV 2's second choice
    second = int(core.candidates[0, 2, (rows[2] + 1) % 8])
    core.step(actions)
    targets = core.target[0]
    assert targets[0] == shared
    assert targets[2] == second
    assert len(set(targets.tolist())) == 3 and (targets >= 0).all()  # one AUV per node


@pytest.mark.parametrize("name", ["rush", "fleet"])
def test_the_greedy_controller_through_its_scores_flies_the_allocator_modes_episodes(name):
    allocator = load_scenario(name, **{"auv.action_frame": "target"})
    scores = load_scenario(name, **SCORES)
    seeds = [11, 12, 13]
    through_scores = evaluate(scores, GreedyController(scores), seeds)
    allocated = evaluate(allocator, GreedyController(allocator), seeds)
    for mine, theirs in zip(through_scores, allocated, strict=True):
        # The same repairs, collisions and steps; the energy to rounding (the motion is read
        # off a candidate row's direction rather than the target slot's, both float32).
        assert {k: mine[k] for k in ("repair_rate", "collisions", "steps")} == {
            k: theirs[k] for k in ("repair_rate", "collisions", "steps")}
        assert mine == pytest.approx(theirs, rel=1e-6)


def test_the_plan_follower_gives_each_auv_the_first_route_node_it_observes():
    from solvers.planner import PlanSettings
    from solvers.policy import PlanFollower

    config = _scores_config("rush")
    follower = PlanFollower(config, 0, PlanSettings(ortools_solutions=0, iterations=300),
                            PlanSettings(ortools_solutions=0, iterations=100))
    core = NodeRepairCore(config, 2)
    observations = core.reset([5, 6])
    assert follower.on_reset(core) is None  # it installs no allocator of its own
    checked = 0
    for _ in range(60):
        actions = follower.act(observations)
        expected = np.full((2, config.n_auvs), -2)
        for w, plan in enumerate(follower.plans):
            for j, route in enumerate(plan.routes):
                seen = [m for m in route if m in set(core.candidates[w, j].tolist())]
                if seen and not core.repairing[w, j]:
                    expected[w, j] = seen[0]
        observations = core.step(actions).observations
        mask = expected > -2
        assert (core.target[mask] == expected[mask]).all()
        checked += int(mask.sum())
    assert checked > 50


# ------------------------------------------------------------------ v6: a choice only when due


def test_when_free_an_auv_on_its_way_keeps_its_node_whatever_its_scores():
    config = _scores_config(**{"auv.reassign": "when_free"})
    core, _ = _world(config)
    core.step(_scores_for(core, {0: 3, 1: 5}))  # no targets yet: the scores choose
    chosen = core.target[0].copy()
    assert (chosen >= 0).all()
    for row in (4, 6, 1):  # then every other row preferred, step after step
        core.step(_scores_for(core, {0: row, 1: row}))
        assert core.target[0].tolist() == chosen.tolist()
    # The same scores every step: v5 follows them, v6 did not.
    every_step, _ = _world(_scores_config())
    every_step.step(_scores_for(every_step, {0: 3, 1: 5}))
    every_step.step(_scores_for(every_step, {0: 4, 1: 4}))
    assert every_step.target[0, 0] != chosen[0]


def test_when_free_the_kept_node_is_closed_to_the_others():
    config = _scores_config(n_auvs=3, **{"auv.reassign": "when_free"})
    core, _ = _world(config)
    core.step(_scores_for(core, {0: 0, 1: 1, 2: 2}))
    held = int(core.target[0, 0])
    # Every AUV now wants AUV 0's node first.
    actions = np.full((1, 3, core.action_size), -1.0)
    actions[..., :MOTION_SIZE] = 0.0
    for j in range(3):
        rows = np.flatnonzero(core.candidates[0, j] == held)
        if rows.size:
            actions[0, j, MOTION_SIZE + rows[0]] = 1.0
    before = core.target[0].copy()
    core.step(actions)
    assert core.target[0].tolist() == before.tolist()
    assert len(set(core.target[0].tolist())) == 3


def test_when_free_a_freed_auv_chooses_again():
    # One AUV on a node 1 m away with a 1 s repair: it repairs, is free, and its scores count.
    config = _scores_config(n_auvs=1, **{"auv.reassign": "when_free", "nodes.repair_time_s": 1.0,
                                         "nodes.failure_rate_per_s": 0.0})
    core, _ = _world(config)
    first = int(core.candidates[0, 0, 0])
    core.state.position[0, 0] = core.state.node_position[0, first] + [1.0, 0.0]
    core.refresh()
    core.step(_scores_for(core, {0: 0}))
    assert core.target[0, 0] == first and core.repairing[0, 0]
    for _ in range(3):
        if not core.repairing[0, 0] and core.target[0, 0] < 0:
            break
        core.step(_scores_for(core, {0: 0}))
    assert not core.state.damaged[0, first]
    wanted = int(core.candidates[0, 0, 2])
    core.step(_scores_for(core, {0: 2}))
    assert core.target[0, 0] == wanted


def test_every_step_is_v5_and_stays_out_of_the_job_keys():
    from study.world.config import scenario_key_dict

    default = _scores_config("rush")
    assert default.auv.reassign == "every_step"
    assert "reassign" not in scenario_key_dict(default)["auv"]
    assert scenario_key_dict(_scores_config("rush", **{"auv.reassign": "when_free"}))[
        "auv"]["reassign"] == "when_free"
