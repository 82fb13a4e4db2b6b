"""Episode traces: the episode the evaluator runs, recorded faithfully, saved and loaded."""

import numpy as np
import pytest

from study.world.config import ScenarioConfig, load_scenario
from study.world.evaluate import evaluate
from study.world.policies import GreedyController, RandomPolicy
from study.world.seeding import episode_seeds
from study.world.trace import (
    EpisodeTrace,
    NodeState,
    TraceError,
    load_trace,
    node_states,
    save_trace,
    trace_episode,
)


def small(preset: str = "turbulent", **overrides) -> ScenarioConfig:
    # Failures during the episode, so nodes go healthy → damaged → under repair → repaired.
    base = {"max_steps": 250, "n_nodes": 12, "nodes__failure_rate_per_s": 2e-3}
    base.update(overrides)
    return load_scenario(preset, **base)


@pytest.fixture(scope="module")
def greedy_trace() -> EpisodeTrace:
    config = small()
    return trace_episode(config, GreedyController(config), episode_seeds(0, 1, "test")[0])


def test_metrics_equal_the_batched_evaluation(preset):
    config = small(preset)
    seeds = episode_seeds(3, 4, "test")
    evaluated = evaluate(config, GreedyController(config), seeds)
    for seed, expected in zip(seeds, evaluated, strict=True):
        trace = trace_episode(config, GreedyController(config), seed)
        assert trace.metrics == expected
        assert trace.steps == expected["steps"]


def test_random_policy_trace_equals_its_evaluation():
    config = small()
    (expected,) = evaluate(config, RandomPolicy(7), [11])
    trace = trace_episode(config, RandomPolicy(7), 11)
    assert trace.metrics == expected
    assert trace.steps == config.max_steps  # random actions do not finish the job


def test_recorded_arrays_add_up_to_the_metrics(greedy_trace):
    trace, metrics = greedy_trace, greedy_trace.metrics
    T, N, M = trace.steps, trace.n_auvs, trace.n_nodes
    assert trace.auv_position.shape == (T + 1, N, 2) and trace.node_position.shape == (M, 2)
    assert trace.node_state.shape == (T + 1, M) and trace.reward_terms.shape == (T, N, 4)
    assert trace.energy_j[0].sum() == 0 and trace.team_repair_rate[0] == 0
    assert trace.energy_j[-1].sum() / 1000 == pytest.approx(metrics["energy_kj"], rel=1e-12)
    assert trace.rewards.sum(axis=0).mean() == pytest.approx(metrics["cumulative_reward"],
                                                             rel=1e-9)
    assert trace.team_repair_rate[-1] == pytest.approx(metrics["repair_rate"])
    assert trace.collisions[-1].sum() / 2 == metrics["collisions"]
    assert np.all(np.diff(trace.energy_j, axis=0) > 0)  # every step costs energy
    # The energy term is −w·(step energy)/scale, so it follows the energy increments.
    rw = small().reward
    np.testing.assert_allclose(
        trace.reward_terms[:, :, trace.term_names.index("energy")],
        -rw.energy_weight * np.diff(trace.energy_j, axis=0) / rw.energy_scale_j, rtol=1e-9)


def test_node_states_follow_the_repair_cycle(greedy_trace):
    trace = greedy_trace
    states = trace.node_state
    seen = {NodeState(code) for code in np.unique(states)}
    assert seen == set(NodeState)  # the episode shows every state
    # Each node only moves forward: healthy → damaged → under repair → repaired.
    assert np.all(np.diff(states.astype(int), axis=0) >= 0)
    # A node is under repair exactly when an AUV holds station over it as its target.
    for t in range(trace.steps + 1):
        held = set(trace.target[t][trace.repairing[t]])
        assert held == set(np.flatnonzero(states[t] == NodeState.UNDER_REPAIR))
    final = states[-1]
    needed = np.count_nonzero(final != NodeState.HEALTHY)
    assert np.count_nonzero(final == NodeState.REPAIRED) / needed == pytest.approx(
        trace.metrics["repair_rate"])


def test_node_states_from_hand_made_arrays():
    damaged = np.array([False, True, True, False, False])
    ever = np.array([False, True, True, True, False])
    target = np.array([2, 1])
    repairing = np.array([True, False])  # AUV 0 repairs node 2; AUV 1 heads for node 1
    codes = node_states(damaged, ever, target, repairing)
    assert list(codes) == [NodeState.HEALTHY, NodeState.DAMAGED, NodeState.UNDER_REPAIR,
                           NodeState.REPAIRED, NodeState.HEALTHY]


class _StartInTheCorner:
    """A policy whose on_reset moves every AUV to (5, 5) and hands back new observations."""

    def __init__(self, config: ScenarioConfig) -> None:
        self.inner = GreedyController(config)

    def on_reset(self, core):
        core.state.position[:] = 5.0
        return core.refresh()

    def act(self, observations: np.ndarray) -> np.ndarray:
        return self.inner.act(observations)


def test_the_policy_reset_hook_shapes_the_recorded_episode():
    config = small(n_auvs=1)
    (expected,) = evaluate(config, _StartInTheCorner(config), [5])
    trace = trace_episode(config, _StartInTheCorner(config), 5)
    assert trace.metrics == expected
    np.testing.assert_array_equal(trace.auv_position[0], [[5.0, 5.0]])


def test_save_and_load_give_the_same_trace(greedy_trace, tmp_path):
    path = save_trace(greedy_trace, tmp_path / "traces" / "greedy.npz")
    assert [p.name for p in path.parent.iterdir()] == ["greedy.npz"]  # no temporary left
    loaded = load_trace(path)
    for name in ("scenario", "seed", "dt_s", "term_names", "metrics"):
        assert getattr(loaded, name) == getattr(greedy_trace, name)
    for name in ("auv_position", "node_position", "node_state", "energy_j", "reward_terms",
                 "team_repair_rate", "collisions", "target", "repairing"):
        expected, got = getattr(greedy_trace, name), getattr(loaded, name)
        assert got.dtype == expected.dtype
        np.testing.assert_array_equal(got, expected)


def test_a_file_that_is_not_a_trace_is_refused_by_name(tmp_path):
    broken = tmp_path / "broken.npz"
    broken.write_bytes(b"not a zip archive")
    with pytest.raises(TraceError, match=r"broken\.npz"):
        load_trace(broken)
    other = tmp_path / "other.npz"
    np.savez_compressed(other, meta=np.array('{"format": "something else"}'))
    with pytest.raises(TraceError, match=r"other\.npz"):
        load_trace(other)
