"""Target allocation (Eqs. 12-13): valid one-to-one assignments; exact is optimal."""

import itertools

import numpy as np
import pytest

from study.world.allocation import (
    NO_TARGET,
    assignment_value,
    exact_allocation,
    get_allocator,
    greedy_allocation,
)
from study.world.config import MAX_AUVS


def brute_force_best(priority: np.ndarray, feasible: np.ndarray) -> tuple[int, float]:
    """(most pairs, best value among assignments with that many pairs) by enumeration."""
    n_auvs, n_nodes = priority.shape
    best = (0, 0.0)
    options = [[NO_TARGET] + [m for m in range(n_nodes) if feasible[j, m]] for j in range(n_auvs)]
    for choice in itertools.product(*options):
        taken = [m for m in choice if m != NO_TARGET]
        if len(taken) != len(set(taken)):
            continue
        value = sum(priority[j, m] for j, m in enumerate(choice) if m != NO_TARGET)
        key = (len(taken), value)
        if key[0] > best[0] or (key[0] == best[0] and value > best[1] + 1e-12):
            best = key
    return best


def assert_valid(targets: np.ndarray, feasible: np.ndarray) -> None:
    for w in range(targets.shape[0]):
        chosen = [m for m in targets[w] if m != NO_TARGET]
        assert len(chosen) == len(set(chosen)), "a node got two AUVs"
        for j, m in enumerate(targets[w]):
            if m != NO_TARGET:
                assert feasible[w, j, m]


@pytest.mark.parametrize(("n_auvs", "n_nodes"), [(1, 1), (2, 5), (3, 2), (4, 4), (5, 3), (3, 7)])
def test_exact_matches_enumeration_and_greedy_is_valid(n_auvs, n_nodes):
    rng = np.random.default_rng(n_auvs * 10 + n_nodes)
    batch = 40
    priority = rng.normal(size=(batch, n_auvs, n_nodes)).round(1)  # rounding makes ties
    feasible = rng.uniform(size=(batch, n_auvs, n_nodes)) < 0.7
    exact = exact_allocation(priority, feasible)
    greedy = greedy_allocation(priority, feasible)
    assert_valid(exact, feasible)
    assert_valid(greedy, feasible)
    exact_value = assignment_value(priority, exact)
    greedy_value = assignment_value(priority, greedy)
    for w in range(batch):
        pairs, value = brute_force_best(priority[w], feasible[w])
        assert (exact[w] != NO_TARGET).sum() == pairs
        assert exact_value[w] == pytest.approx(value)
        greedy_pairs = (greedy[w] != NO_TARGET).sum()
        assert greedy_pairs <= pairs
        if greedy_pairs == pairs:
            assert greedy_value[w] <= value + 1e-9


def test_greedy_takes_as_many_pairs_as_possible_when_every_pair_is_feasible():
    rng = np.random.default_rng(1)
    for n_auvs, n_nodes in [(2, 30), (5, 3), (10, 500), (MAX_AUVS, 500)]:
        priority = rng.normal(size=(8, n_auvs, n_nodes))
        targets = greedy_allocation(priority, np.ones_like(priority, dtype=bool))
        assert ((targets != NO_TARGET).sum(axis=1) == min(n_auvs, n_nodes)).all()


def test_greedy_can_be_suboptimal_and_exact_is_not():
    # AUV 0 prefers node 0 slightly, but AUV 1 can only use node 0.
    priority = np.array([[[5.0, 4.9], [4.0, -10.0]]])
    feasible = np.array([[[True, True], [True, False]]])
    assert greedy_allocation(priority, feasible)[0].tolist() == [0, NO_TARGET]
    assert exact_allocation(priority, feasible)[0].tolist() == [1, 0]


@pytest.mark.parametrize("allocator", [greedy_allocation, exact_allocation])
def test_nothing_feasible_gives_no_targets(allocator):
    priority = np.zeros((3, 2, 4))
    targets = allocator(priority, np.zeros_like(priority, dtype=bool))
    assert (targets == NO_TARGET).all()


def test_greedy_breaks_ties_by_lowest_index():
    priority = np.ones((1, 2, 3))
    targets = greedy_allocation(priority, np.ones_like(priority, dtype=bool))
    assert targets[0].tolist() == [0, 1]


def test_registry_names_and_errors():
    assert get_allocator("greedy") is greedy_allocation
    assert get_allocator("exact") is exact_allocation
    with pytest.raises(KeyError, match="unknown allocator 'nope'"):
        get_allocator("nope")


def test_environment_runs_with_the_exact_allocator():
    from study.world.config import load_scenario
    from study.world.core import NodeRepairCore
    from study.world.policies import GreedyController

    repaired = {}
    for name in ("greedy", "exact"):
        config = load_scenario("calm", allocator=name, nodes__failure_rate_per_s=0.0)
        core = NodeRepairCore(config, 3)
        obs = core.reset([0, 1, 2])
        controller = GreedyController(config)
        done = np.zeros(3, dtype=bool)
        for _ in range(config.max_steps):
            out = core.step(controller.act(obs))
            obs = out.observations
            for w in range(3):  # every step: one node per AUV, one AUV per node, all damaged
                chosen = [m for m in core.target[w] if m != NO_TARGET]
                assert len(chosen) == len(set(chosen))
                assert all(core.damaged[w, m] for m in chosen)
            done |= out.terminated
            if done.all():
                break
        assert done.all()
        repaired[name] = core.repaired.sum(axis=1)
    np.testing.assert_array_equal(repaired["exact"], repaired["greedy"])


def test_exact_assigns_every_auv_it_can_before_it_weighs_priorities():
    """Eqs. 12-13 first, Eq. 11 second: a chain where the only matching of all five AUVs uses
    five pairs of priority −L, and shifting every AUV one node along would score 0 on four
    pairs but leave the fifth AUV on an infeasible node. The infeasible pair's penalty must
    outweigh 5·L, however large L is."""
    large = 1e7
    priority = np.zeros((1, 5, 5))
    feasible = np.zeros_like(priority, dtype=bool)
    for i in range(5):
        priority[0, i, i], feasible[0, i, i] = -large, True
        if i < 4:
            feasible[0, i, i + 1] = True
    targets = exact_allocation(priority, feasible)
    assert targets.dtype == np.int64
    assert targets[0].tolist() == [0, 1, 2, 3, 4]


def test_exact_drops_the_infeasible_pair_a_full_assignment_would_need():
    """AUVs 0 and 1 can reach only node 0, AUV 2 nodes 1 and 2: at most two feasible pairs,
    so one of AUVs 0 and 1 gets no target rather than an infeasible node."""
    priority = np.array([[[5.0, 1.0, 1.0], [4.0, 1.0, 1.0], [0.0, 2.0, 3.0]]])
    feasible = np.array([[[True, False, False], [True, False, False], [False, True, True]]])
    targets = exact_allocation(priority, feasible)
    assert targets[0].tolist() == [0, NO_TARGET, 2]
    greedy = greedy_allocation(priority, feasible)
    assert greedy.dtype == np.int64 and greedy[0].tolist() == [0, NO_TARGET, 2]


def test_a_registered_allocator_is_the_one_a_world_gets():
    from study.world import allocation

    def first_feasible(priority: np.ndarray, feasible: np.ndarray) -> np.ndarray:
        return np.where(feasible.any(axis=2), feasible.argmax(axis=2), NO_TARGET)

    allocation.register_allocator("first-feasible (test)", first_feasible)
    try:
        assert get_allocator("first-feasible (test)") is first_feasible
        assert "first-feasible (test)" in allocation.allocator_names()
    finally:
        del allocation._ALLOCATORS["first-feasible (test)"]
    with pytest.raises(KeyError):
        get_allocator("first-feasible (test)")
