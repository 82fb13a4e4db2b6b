"""The batched core: equal to separate worlds, reproducible, and correct event by event."""

import numpy as np
import pytest

from study.world.config import load_scenario
from study.world.core import NodeRepairCore
from study.world.env import parallel_env
from study.world.policies import GreedyController
from tests.worlds import action_for, placed_core, still_water


def rollout(core: NodeRepairCore, steps: int, action_seed: int):
    rng = np.random.default_rng(action_seed)
    trace = []
    for _ in range(steps):
        out = core.step(rng.uniform(-1, 1, size=(core.batch_size, core.n_auvs, 2)))
        trace.append(out)
    return trace


@pytest.mark.parametrize("batch", [3, 70])  # 70 exercises the two-core kernels
def test_batched_core_equals_separate_worlds(preset, batch):
    config = load_scenario(preset, max_steps=120)
    seeds = list(range(100, 100 + batch))
    batched = NodeRepairCore(config, batch)
    obs_b = batched.reset(seeds)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(120, batch, config.n_auvs, 2))
    singles = [NodeRepairCore(config, 1) for _ in seeds]
    obs_s = [core.reset([seed]) for core, seed in zip(singles, seeds, strict=True)]
    for w in range(batch):
        np.testing.assert_array_equal(obs_b[w], obs_s[w][0])
    for t in range(120):
        out_b = batched.step(actions[t])
        for w, core in enumerate(singles):
            out_s = core.step(actions[t, w][None])
            np.testing.assert_array_equal(out_b.observations[w], out_s.observations[0])
            np.testing.assert_array_equal(out_b.rewards[w], out_s.rewards[0])
            np.testing.assert_array_equal(out_b.energy_j[w], out_s.energy_j[0])
            assert out_b.terminated[w] == out_s.terminated[0]
            assert out_b.truncated[w] == out_s.truncated[0]
    for w, core in enumerate(singles):
        np.testing.assert_array_equal(batched.repaired[w], core.repaired[0])
        np.testing.assert_array_equal(batched.energy[w], core.energy[0])


def test_parallel_env_is_the_core_with_one_world(preset):
    env = parallel_env(preset, max_steps=50)
    core = NodeRepairCore(env.config, 1)
    observations, _ = env.reset(seed=11)
    core_obs = core.reset([np.random.default_rng(11)])
    np.testing.assert_array_equal(np.stack([observations[a] for a in env.agents]), core_obs[0])
    rng = np.random.default_rng(1)
    while env.agents:
        actions = rng.uniform(-1, 1, size=(env.config.n_auvs, 2)).astype(np.float32)
        observations, rewards, *_ = env.step(dict(zip(env.agents, actions, strict=True)))
        out = core.step(actions[None])
        np.testing.assert_array_equal(np.stack(list(observations.values())), out.observations[0])
        np.testing.assert_array_equal(list(rewards.values()), out.rewards[0])


def test_same_seed_same_episode_different_seed_different_episode(preset):
    config = load_scenario(preset, max_steps=200)
    runs = []
    for seed in (7, 7, 8):
        core = NodeRepairCore(config, 2)
        core.reset([seed, seed + 1])
        trace = rollout(core, 200, action_seed=0)
        runs.append(np.stack([o.rewards for o in trace]))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])


def test_reset_worlds_leaves_the_others_alone():
    config = load_scenario("turbulent")
    core = NodeRepairCore(config, 3)
    core.reset([1, 2, 3])
    rollout(core, 30, action_seed=4)
    before = {name: getattr(core.state, name).copy() for name in core.state._fields}
    core.reset_worlds(np.array([1]), [99])
    for name, value in before.items():
        now = getattr(core.state, name)
        if name == "term_totals":
            np.testing.assert_array_equal(now[:, [0, 2]], value[:, [0, 2]])
        else:
            np.testing.assert_array_equal(now[[0, 2]], value[[0, 2]], err_msg=name)
    assert core.t[1] == 0 and core.t[0] == 30


@pytest.mark.parametrize("mode", ["cartesian", "polar"])
def test_greedy_controller_repairs_everything_and_the_episode_terminates(preset, mode):
    config = load_scenario(preset, nodes__failure_rate_per_s=0.0, auv__action_mode=mode)
    core = NodeRepairCore(config, 4)
    observations = core.reset([0, 1, 2, 3])
    controller = GreedyController(config)
    done = np.zeros(4, dtype=bool)
    for _ in range(config.max_steps):
        out = core.step(controller.act(observations))
        observations = out.observations
        assert not (out.terminated & out.truncated).any()
        done |= out.terminated
        if done.all():
            break
    assert done.all()
    np.testing.assert_array_equal(core.repaired.sum(axis=1), core.to_repair)
    assert (core.to_repair == config.n_damaged_at_reset).all()


def test_repair_takes_the_repair_time_and_counts_for_its_auv():
    config = still_water(n_auvs=2, nodes__repair_time_s=3.0)
    n = config.n_nodes
    nodes = [(60.0, 100.0)] + [(20.0 + 5 * i, 20.0) for i in range(n - 1)]
    core = placed_core(config, [(50.0, 100.0), (180.0, 180.0)], nodes,
                       [True] + [False] * (n - 1))
    assert core.target[0, 0] == 0 and core.target[0, 1] == -1  # one damaged node, nearer AUV
    go = np.array([[action_for(config, 2.0, 0.0), action_for(config, 0.0, 0.0)]])
    steps = 0
    while not core.repairing[0, 0]:
        core.step(go)
        steps += 1
    assert steps == 2  # 50 → 52 → 54 m, within 6 m of the node at 60 m
    for _ in range(2):
        core.step(go)
        assert core.damaged[0, 0] and core.repairing[0, 0]
    out = core.step(go)
    assert not core.damaged[0, 0]
    assert core.repaired[0].tolist() == [1, 0]
    assert core.repair_rate_per_auv()[0].tolist() == [1.0, 0.0]
    assert out.terminated[0]  # nothing left to repair, no failures scheduled


def test_collisions_count_once_per_approach():
    config = still_water(nodes__damaged_fraction=0.0)
    core = placed_core(config, [(100.0, 100.0), (110.0, 100.0)])
    towards = np.array([[action_for(config, 1.0, 0.0), action_for(config, 1.0, np.pi)]])
    away = np.array([[action_for(config, 1.0, np.pi), action_for(config, 1.0, 0.0)]])
    hold = np.array([[action_for(config, 0.0, 0.0)] * 2])
    for _ in range(3):  # 10 → 8 → 6 → 4 m: contact on the third step
        core.step(towards)
    assert core.collisions[0].tolist() == [1, 1]
    for _ in range(5):  # staying in contact is the same collision
        core.step(hold)
    assert core.collisions[0].tolist() == [1, 1]
    for _ in range(3):
        core.step(away)
    for _ in range(3):
        core.step(towards)
    assert core.collisions[0].tolist() == [2, 2]


def test_safety_term_is_zero_beyond_the_safety_distance():
    config = still_water(nodes__damaged_fraction=0.0)
    hold = np.array([[action_for(config, 0.0, 0.0)] * 2])
    far = placed_core(config, [(100.0, 100.0), (112.0, 100.0)]).step(hold)
    assert far.reward_terms["collision"][0].tolist() == [0.0, 0.0]
    near = placed_core(config, [(100.0, 100.0), (104.0, 100.0)]).step(hold)
    # Eq. 17: 2 · (min(d, d_s)/d_s − 1) with d = 4, d_s = 10.
    np.testing.assert_allclose(near.reward_terms["collision"][0], 2 * (0.4 - 1.0))


def test_failures_during_the_episode_raise_the_repair_count():
    config = load_scenario("calm", nodes__failure_rate_per_s=0.01)
    core = NodeRepairCore(config, 8)
    core.reset(list(range(8)))
    before = core.to_repair.copy()
    rollout(core, 300, action_seed=0)
    assert (core.to_repair > before).all()


def test_level_repair_reward_is_paid_to_the_time_limit_on_termination():
    config = still_water(n_auvs=1, nodes__repair_time_s=0.0, max_steps=100)
    n = config.n_nodes
    core = placed_core(config, [(100.0, 100.0)], [(100.0, 100.0)] * n,
                       [True] + [False] * (n - 1))
    out = core.step(np.array([[action_for(config, 0.0, 0.0)]]))
    assert out.terminated[0]
    # μ = 1 reached at t = 1 and held for the 99 steps saved, plus this step's own level.
    assert out.reward_terms["repair"][0, 0] == pytest.approx(5.0 * (1 + 99))


def test_greedy_controller_flies_the_same_episode_in_every_action_encoding():
    # The controller commands ground velocities; the action mode and frame only change their
    # encoding (the target frame is read from the float32 observation, hence the tolerance).
    cores = {}
    for mode in ("cartesian", "polar"):
        for frame in ("world", "target"):
            config = load_scenario("turbulent", auv__action_mode=mode, auv__action_frame=frame)
            core = NodeRepairCore(config, 2)
            observations = core.reset([5, 6])
            controller = GreedyController(config)
            for _ in range(300):
                observations = core.step(controller.act(observations)).observations
            cores[mode, frame] = core
    reference = cores["cartesian", "world"]
    assert reference.repaired.sum() > 0
    for core in cores.values():
        np.testing.assert_allclose(core.position, reference.position, atol=1e-4)
        np.testing.assert_array_equal(core.repaired, reference.repaired)


def test_observation_gives_the_target_direction_and_distance_at_the_approach_scale():
    config = still_water(n_auvs=2)
    n = config.n_nodes
    nodes = [(62.0, 104.0)] + [(20.0 + 5 * i, 20.0) for i in range(n - 1)]
    lay = NodeRepairCore(config, 1).layout
    core = placed_core(config, [(50.0, 100.0), (180.0, 180.0)], nodes,
                       [True] + [False] * (n - 1))
    obs = core.refresh()[0]
    assert core.target[0].tolist() == [0, -1]
    distance = np.hypot(12.0, 4.0)
    np.testing.assert_allclose(obs[0, lay.target_direction], [12 / distance, 4 / distance],
                               rtol=1e-6)
    assert obs[0, lay.target_distance] == pytest.approx(distance / 30.0, rel=1e-6)
    # The coarse offset is still there; the other AUV's offset follows the new entries.
    np.testing.assert_allclose(obs[0, lay.target_offset] * config.diagonal_m, [12, 4], rtol=1e-5)
    np.testing.assert_allclose(obs[0, lay.others_start:] * config.diagonal_m, [130, 80],
                               rtol=1e-5)
    # No target: direction and distance are 0, like the offset.
    assert obs[1, lay.has_target] == 0
    assert obs[1, lay.target_direction].tolist() == [0, 0] and obs[1, lay.target_distance] == 0
    # Beyond the approach radius the distance saturates at 1.
    core.state.position[0, 0] = (150.0, 100.0)
    far = core.refresh()[0]
    assert far[0, lay.target_distance] == 1.0
    np.testing.assert_allclose(np.linalg.norm(far[0, lay.target_direction]), 1.0, rtol=1e-6)


def test_squashed_offsets_give_the_other_auvs_at_the_safety_scale():
    """auv.others_offsets = "squashed" (v3): offset / (d + d_s), so a neighbour 5 m away (the
    collision distance) reads as a vector of length 1/3 along the way to it; nothing else moves."""
    n_nodes = still_water(n_auvs=3).n_nodes
    nodes = [(20.0 + 5 * i, 20.0) for i in range(n_nodes)]
    positions = [(100.0, 100.0), (103.0, 104.0), (100.0, 190.0)]  # 5 m and 90 m away
    cores = {mode: placed_core(still_water(n_auvs=3, auv__others_offsets=mode), positions,
                               nodes, [False] * n_nodes)
             for mode in ("diagonal", "squashed")}
    squashed, diagonal = (cores[mode].refresh()[0] for mode in ("squashed", "diagonal"))
    start = cores["squashed"].layout.others_start
    d_s = 10.0
    np.testing.assert_allclose(squashed[0, start:], [3 / 15, 4 / 15, 0, 90 / 100], rtol=1e-6)
    np.testing.assert_allclose(np.hypot(*squashed[0, start:start + 2]), 5 / (5 + d_s), rtol=1e-6)
    # The neighbour sees the same pair from its side.
    np.testing.assert_allclose(squashed[1, start:start + 2], [-3 / 15, -4 / 15], rtol=1e-6)
    # Every slot before the offsets is the diagonal mode's.
    np.testing.assert_array_equal(squashed[:, :start], diagonal[:, :start])
    np.testing.assert_allclose(diagonal[0, start:start + 2] * still_water().diagonal_m, [3, 4],
                               rtol=1e-5)


def test_idle_hold_keeps_an_auv_without_a_target_on_station_and_nothing_else_changes():
    """auv.idle = "hold" (v4): the AUV with no target stays put, against the current too (and
    pays for it as navigation energy); the one with a target moves exactly as under "free"."""
    n_nodes = still_water().n_nodes
    nodes = [(60.0, 100.0)] + [(20.0 + 5 * i, 20.0) for i in range(n_nodes - 1)]
    positions = [(100.0, 100.0), (150.0, 150.0)]
    cores = {}
    for idle in ("free", "hold"):
        config = load_scenario("turbulent", nodes__failure_rate_per_s=0.0, auv__idle=idle)
        core = placed_core(config, positions, nodes, [True] + [False] * (n_nodes - 1))
        core.refresh()
        assert core.target[0].tolist() == [0, -1]
        full_speed_east = np.array([[action_for(config, 2.0, 0.0)] * 2])
        core.step(full_speed_east)
        cores[idle] = core
    free, hold = cores["free"], cores["hold"]
    np.testing.assert_array_equal(hold.position[0, 1], positions[1])
    assert hold.energy[0, 1] > 0 and hold.energy_hover[0, 1] == 0  # station-keeping, booked as nav
    assert np.linalg.norm(free.position[0, 1] - positions[1]) > 1.0  # free: it flew off
    np.testing.assert_array_equal(hold.position[0, 0], free.position[0, 0])
    assert hold.energy[0, 0] == free.energy[0, 0]


def test_greedy_controller_flies_the_same_episodes_whatever_idle_auvs_do():
    # The controller stops without a target, which is what "hold" imposes: identical to the bit.
    runs = {}
    for idle in ("free", "hold"):
        config = load_scenario("turbulent", auv__idle=idle)
        core = NodeRepairCore(config, 3)
        observations = core.reset([1, 2, 3])
        controller = GreedyController(config)
        idle_steps = 0
        for _ in range(400):
            observations = core.step(controller.act(observations)).observations
            idle_steps += int((core.target < 0).sum())
        runs[idle] = core
        assert idle_steps > 0  # some AUVs were idle on the way
    np.testing.assert_array_equal(runs["free"].position, runs["hold"].position)
    np.testing.assert_array_equal(runs["free"].energy, runs["hold"].energy)


def test_the_largest_fleet_runs_and_a_batch_of_it_equals_separate_worlds():
    """N = MAX_AUVS (16) with 300 nodes: observations of 19 + 2·15 entries, all in the
    agents' space, and a batch of 70 worlds (the two-core kernels) equal to separate ones."""
    from study.world.config import MAX_AUVS
    from study.world.core import SPACE_BOUNDS

    config = load_scenario("turbulent", n_auvs=MAX_AUVS, n_nodes=300, max_steps=30)
    seeds = list(range(70))
    batched = NodeRepairCore(config, len(seeds))
    assert batched.reset(seeds).shape == (70, 16, 49)
    singles = {w: NodeRepairCore(config, 1) for w in (0, 69)}
    for w, core in singles.items():
        core.reset([seeds[w]])
    rng = np.random.default_rng(0)
    for _ in range(30):
        actions = rng.uniform(-1, 1, size=(70, MAX_AUVS, 2))
        out = batched.step(actions)
        low, high = SPACE_BOUNDS
        assert np.all((out.observations >= low) & (out.observations <= high))
        for w, core in singles.items():
            np.testing.assert_array_equal(core.step(actions[w][None]).observations[0],
                                          out.observations[w])
    env = parallel_env("turbulent", n_auvs=MAX_AUVS, n_nodes=300, max_steps=5)
    observations, _ = env.reset(seed=0)
    assert len(observations) == MAX_AUVS
