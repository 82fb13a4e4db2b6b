"""The PettingZoo contract on both presets, with warnings as errors, and the info schema."""

import warnings

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from study.world.config import MAX_AUVS
from study.world.env import parallel_env
from study.world.metrics import METRIC_NAMES

STEP_INFO_KEYS = {"energy_j", "reward_terms", "repaired", "collisions", "target", "position",
                  "velocity"}


def test_parallel_api(preset):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(parallel_env(preset), num_cycles=1000)


def test_parallel_seed(preset):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_seed_test(lambda: parallel_env(preset), num_cycles=300)


@pytest.mark.parametrize("n_auvs", [1, 3, 10, MAX_AUVS])
def test_api_for_other_team_sizes(n_auvs):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(parallel_env("turbulent", n_auvs=n_auvs, max_steps=60), num_cycles=60)


def test_info_schema_every_step_and_metrics_at_the_end(preset):
    env = parallel_env(preset, max_steps=40)
    observations, infos = env.reset(seed=5)
    assert set(observations) == set(env.possible_agents)
    for info in infos.values():
        assert set(info) >= STEP_INFO_KEYS
    while env.agents:
        actions = {a: env.action_space(a).sample() for a in env.agents}
        observations, rewards, _, truncations, infos = env.step(actions)
        for agent, info in infos.items():
            assert set(info) >= STEP_INFO_KEYS
            assert set(info["reward_terms"]) == {"energy", "repair", "collision", "priority"}
            assert sum(info["reward_terms"].values()) == pytest.approx(rewards[agent])
            assert info["energy_j"] >= 0.0
            assert info["position"].shape == (2,)
            assert -1 <= info["target"] < env.config.n_nodes
    final = infos["auv_0"]["episode"]
    assert set(METRIC_NAMES) <= set(final)
    assert final["steps"] == 40
    assert all(truncations.values())
    assert env.agents == []


def test_spaces_are_cached_and_observations_fit(preset):
    env = parallel_env(preset, n_auvs=4)
    assert env.observation_space("auv_0") is env.observation_space("auv_0")
    assert env.observation_space("auv_0").shape == (19 + 2 * 3,)
    observations, _ = env.reset(seed=0)
    for agent, obs in observations.items():
        assert env.observation_space(agent).contains(obs)


def test_reset_without_seed_continues_the_stream():
    env = parallel_env("calm")
    first, _ = env.reset(seed=3)
    second, _ = env.reset()
    again, _ = parallel_env("calm").reset(seed=3)
    assert not np.array_equal(first["auv_0"], second["auv_0"])
    np.testing.assert_array_equal(first["auv_0"], again["auv_0"])


def test_step_after_the_end_is_an_error():
    env = parallel_env("calm", max_steps=1)
    env.reset(seed=0)
    env.step({a: env.action_space(a).sample() for a in env.agents})
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_state_is_every_observation_concatenated():
    env = parallel_env("turbulent", n_auvs=3)
    observations, _ = env.reset(seed=2)
    np.testing.assert_array_equal(env.state(), np.concatenate(list(observations.values())))
    observations, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})
    np.testing.assert_array_equal(env.state(), np.concatenate(list(observations.values())))
