"""The offline dataset: rollouts, mixtures, round trip, corruption, Minari export, CLI."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rl.config import ExpertConfig, SACConfig
from rl.dataset import (
    MIXTURES,
    TERM_KEYS,
    DatasetError,
    EpsilonRandomPolicy,
    bisect_epsilon,
    collect,
    data_normalised_return,
    export_minari,
    load_dataset,
    rollout,
    save_dataset,
)
from rl.maisac import MAISACTrainer
from study.world.config import load_scenario
from study.world.env import parallel_env
from study.world.policies import GreedyController

ROOT = Path(__file__).resolve().parents[2]
OVERRIDES = {"max_steps": 40, "n_nodes": 8}


def _train_expert(out: Path, overrides: dict, steps: int, eval_episodes: int) -> Path:
    """A tiny MAISAC expert on `calm` (the scenario shrunk by ``overrides``) in ``out``."""
    config = ExpertConfig(scenario="calm", overrides=overrides, steps=steps, seed=1, n_worlds=4,
                          checkpoint_every=160, eval_episodes=eval_episodes,
                          sac=SACConfig(learning_starts=80, batch_size=32, buffer_size=2000,
                                        hidden=(32, 32)))
    MAISACTrainer(config, out).train(progress=False)
    return out


@pytest.fixture(scope="module")
def expert_run(tmp_path_factory) -> Path:
    return _train_expert(tmp_path_factory.mktemp("expert"), OVERRIDES, 480, 2)


@pytest.fixture(scope="module")
def expert_dataset(expert_run):
    return collect(expert_run, episodes=5, mixture="expert", seed=0)


def test_rollout_records_what_the_parallel_env_shows():
    """The batched recorder and the PettingZoo environment agree step by step."""
    config = load_scenario("turbulent", **OVERRIDES)
    data = rollout(config, GreedyController(config), [11, 12])
    env = parallel_env(config)
    for e, seed in enumerate([11, 12]):
        observations, _ = env.reset(seed=seed)
        controller = GreedyController(config)
        for t in range(int(data["lengths"][e])):
            stacked = np.stack([observations[a] for a in env.possible_agents])
            assert np.allclose(stacked, data["observations"][e, t], atol=1e-6)
            actions = controller.act(stacked[None])[0]
            observations, rewards, *_ = env.step(
                {a: actions[j] for j, a in enumerate(env.possible_agents)})
            assert np.allclose([rewards[a] for a in env.possible_agents],
                               data["rewards"][e, t], atol=1e-5)
        assert not env.agents  # the recorded length is where the environment ended


def test_collected_arrays_have_the_documented_layout(expert_dataset):
    a = expert_dataset.arrays
    E, T, N = 5, 40, 2
    assert a["observations"].shape[:3] == (E, T + 1, N)
    assert a["actions"].shape == (E, T, N, 2) and a["rewards"].shape == (E, T, N)
    assert np.all(np.abs(a["actions"]) <= 1)
    terms = sum(a[key] for key in TERM_KEYS)
    assert np.allclose(terms, a["rewards"], atol=1e-4)  # the terms sum to the reward
    ends = a["terminations"] | a["truncations"]
    for e in range(E):
        L = a["lengths"][e]
        assert ends[e, L - 1] and not ends[e, : L - 1].any()
        assert not a["terminations"][e, L - 1] or not a["truncations"][e, L - 1]
    meta = expert_dataset.metadata
    assert meta["mixture"] == "expert" and len(meta["expert_sha256"]) == 64
    assert set(meta["reference_returns"]) >= {"expert", "random"}
    flat = expert_dataset.agent_transitions(1)
    assert len(flat["rewards"]) == int(a["lengths"].sum())


def test_round_trip_keeps_every_array_and_the_metadata(expert_dataset, tmp_path):
    path = save_dataset(expert_dataset, tmp_path / "d.npz")
    loaded = load_dataset(path)
    assert set(loaded.arrays) == set(expert_dataset.arrays)
    for key, value in expert_dataset.arrays.items():
        assert np.array_equal(loaded.arrays[key], value, equal_nan=True)
    assert loaded.metadata == expert_dataset.metadata
    assert not list(tmp_path.glob("*.tmp"))


def test_corrupted_or_truncated_files_are_refused_naming_the_file(expert_dataset, tmp_path):
    path = save_dataset(expert_dataset, tmp_path / "d.npz")
    blob = path.read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(blob[: len(blob) // 2])
    flipped = tmp_path / "flipped.npz"
    middle = len(blob) // 2
    flipped.write_bytes(blob[:middle] + bytes([blob[middle] ^ 0xFF]) + blob[middle + 1:])
    for bad in (truncated, flipped):
        with pytest.raises(DatasetError) as err:
            load_dataset(bad)
        assert str(bad) in str(err.value) and "\n" not in str(err.value)
    # Arrays rewritten consistently but without the checksum following: refused too.
    tampered = dict(expert_dataset.arrays)
    tampered["rewards"] = tampered["rewards"] + 1.0
    with np.load(path) as data:
        meta = data["metadata"]
    forged = tmp_path / "forged.npz"
    np.savez(forged, metadata=meta, **tampered)
    with pytest.raises(DatasetError, match="checksum mismatch"):
        load_dataset(forged)


@pytest.mark.parametrize("mixture", ["noisy", "medium", "random", "replay", "medium-replay",
                                     "medium-expert", "expert-deterministic"])
def test_every_mixture_collects_valid_episodes(expert_run, mixture, tmp_path):
    dataset = collect(expert_run, episodes=4, mixture=mixture, seed=0)
    loaded = load_dataset(save_dataset(dataset, tmp_path / f"{mixture}.npz"))
    assert loaded.n_episodes == 4
    assert [p["source"] for p in loaded.metadata["parts"]] == [s for s, _ in MIXTURES[mixture]]
    if mixture == "replay":  # rewards from the buffer, reward terms unknown
        assert np.isnan(loaded.arrays[TERM_KEYS[0]]).all()
        assert np.all(loaded.arrays["episode_seeds"] == -1)
    if mixture == "replay":
        assert loaded.metadata["normalised_return"] is None  # the terms are unknown
    else:
        assert np.isfinite(loaded.metadata["normalised_return"])
    if mixture in ("medium", "medium-expert"):
        medium = loaded.metadata["parts"][0]
        assert 0 < medium["epsilon"] < 1 and np.isfinite(medium["medium_normalised_return"])
    if mixture == "medium-replay":
        part = loaded.metadata["parts"][0]
        assert part["epsilons"][0] == 1.0 and part["epsilons"] == sorted(part["epsilons"],
                                                                         reverse=True)


def test_the_deterministic_expert_data_are_the_actions_it_is_evaluated_with(expert_run):
    """``expert-deterministic`` records tanh(μ(s)), the action of the expert's evaluation, at
    every recorded step; ``expert`` records SAC's samples around it."""
    from rl.expert import ExpertPolicy, load_models

    policy = ExpertPolicy(load_models(expert_run / "expert"))
    for mixture, exact in (("expert-deterministic", True), ("expert", False)):
        data = collect(expert_run, episodes=2, mixture=mixture, seed=0)
        lengths = data.arrays["lengths"]
        valid = np.arange(data.arrays["actions"].shape[1])[None, :] < lengths[:, None]
        observations = data.arrays["observations"][:, :-1][valid]  # [steps, N, D]
        recorded = data.arrays["actions"][valid]
        assert np.allclose(policy.act(observations), recorded, atol=1e-6) == exact


def test_the_medium_rungs_are_reproducible_and_medium_replay_rolls_out_every_level(
        expert_run):
    first = collect(expert_run, episodes=5, mixture="medium-replay", seed=3)
    again = collect(expert_run, episodes=5, mixture="medium-replay", seed=3)
    for key, value in first.arrays.items():
        assert np.array_equal(value, again.arrays[key], equal_nan=True), key
    part = first.metadata["parts"][0]
    assert len(part["epsilons"]) == 5 and part["epsilons"][0] == 1.0
    # Up to the medium policy itself: the one the same collection calibrates (on as many
    # reference episodes: min(episodes, 10)).
    medium = collect(expert_run, episodes=5, mixture="medium", seed=3).metadata["parts"][0]
    assert part["epsilons"][-1] == medium["epsilon"]
    short = collect(expert_run, episodes=2, mixture="medium-replay", seed=3)
    short_medium = collect(expert_run, episodes=2, mixture="medium", seed=3)
    assert short.metadata["parts"][0]["epsilons"] == [
        1.0, short_medium.metadata["parts"][0]["epsilon"]]


def test_a_mixture_with_fewer_episodes_than_parts_is_one_line(expert_run):
    with pytest.raises(DatasetError, match="needs at least 2 episodes"):
        collect(expert_run, episodes=1, mixture="medium-expert", seed=0)


def test_the_epsilon_random_policy_mixes_with_probability_epsilon():
    class Constant:
        def act(self, observations):
            return np.full((*observations.shape[:-1], 2), 0.25)

    observations = np.zeros((500, 4, 3))
    assert np.all(EpsilonRandomPolicy(Constant(), 0.0, seed=1).act(observations) == 0.25)
    everything = EpsilonRandomPolicy(Constant(), 1.0, seed=1).act(observations)
    assert np.all(np.abs(everything) <= 1) and not np.any(everything == 0.25)
    mixed = EpsilonRandomPolicy(Constant(), 0.3, seed=1).act(observations)
    replaced = np.any(mixed != 0.25, axis=-1)  # per AUV: both components replaced together
    assert np.all(np.any(mixed == 0.25, axis=-1) != replaced)
    assert 0.25 < replaced.mean() < 0.35
    # The same seed draws the same numbers at every ε: ε only moves the threshold.
    again = EpsilonRandomPolicy(Constant(), 0.6, seed=1).act(observations)
    assert np.all(again[replaced] == mixed[replaced])


def test_the_bisection_finds_the_epsilon_of_the_target_score():
    probed = []

    def score(epsilon: float) -> float:
        probed.append(epsilon)
        return 100.0 * (1.0 - epsilon) ** 2

    epsilon, found = bisect_epsilon(score, target=40.0, steps=7)
    assert abs(epsilon - (1 - 0.4 ** 0.5)) <= 1 / 128 and abs(found - 40.0) < 2.0
    assert len(probed) == 7 and probed[:3] == [0.5, 0.25, 0.375]  # halving towards 0.368
    assert found == score(epsilon)  # the score of the ε it returns, not an interpolation


def test_the_data_normalised_return_sums_the_recorded_terms_within_each_episode():
    E, T, N = 2, 4, 2
    arrays = {key: np.zeros((E, T, N), dtype=np.float32) for key in TERM_KEYS}
    arrays["lengths"] = np.array([4, 2])
    arrays[TERM_KEYS[1]][:, :, 0] = 1.0  # AUV 0: one per step
    arrays[TERM_KEYS[2]][:, :, 1] = 3.0  # AUV 1: three per step, in another term
    arrays[TERM_KEYS[0]][1, 2:] = np.nan  # padding: ignored
    # Returns per AUV: (4, 12) in episode 0 and (2, 6) in episode 1, mean 6; references 1
    # and 11: 50.
    assert data_normalised_return(arrays, {"random": 1.0, "expert": 11.0}) == 50.0
    arrays[TERM_KEYS[0]][0, 0, 0] = np.nan  # an unknown term inside an episode
    assert data_normalised_return(arrays, {"random": 1.0, "expert": 5.0}) is None


def test_minari_export_loads_with_minari(expert_dataset, tmp_path, monkeypatch):
    import minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    ids = export_minari(expert_dataset, "node-repair/test-expert")
    assert ids == ["node-repair/test-expert-agent0-v0", "node-repair/test-expert-agent1-v0"]
    loaded = minari.load_dataset(ids[1])
    assert loaded.total_episodes == 5
    episode = next(iter(loaded.iterate_episodes()))
    L = int(expert_dataset.arrays["lengths"][0])
    assert np.allclose(episode.observations, expert_dataset.arrays["observations"][0, :L + 1, 1])
    assert np.allclose(episode.actions, expert_dataset.arrays["actions"][0, :L, 1])


def test_cli_collect_bad_input_is_one_line_exit_2(expert_run, tmp_path):
    def run(*args):
        return subprocess.run([sys.executable, "-m", "rl", "collect", *args], cwd=ROOT,
                              capture_output=True, text=True, timeout=120)

    unknown = run("--expert", str(expert_run), "--episodes", "2", "--mixture", "superb",
                  "--out", str(tmp_path / "x.npz"))
    assert unknown.returncode == 2 and "mixture 'superb'" in unknown.stderr
    nothing = run("--expert", str(tmp_path), "--episodes", "2", "--out", str(tmp_path / "y.npz"))
    assert nothing.returncode == 2 and "no trained expert" in nothing.stderr
    assert not (tmp_path / "x.npz").exists() and not (tmp_path / "y.npz").exists()


def test_the_metadata_alone_reads_and_a_dataset_without_references_is_refused(
        expert_dataset, tmp_path):
    import dataclasses
    import json

    from rl.dataset import read_metadata
    from study.results import ResultsError, dataset_references

    path = save_dataset(expert_dataset, tmp_path / "d.npz")
    assert read_metadata(path) == load_dataset(path).metadata
    random_return, expert_return = dataset_references(path)
    references = expert_dataset.metadata["reference_returns"]
    assert (random_return, expert_return) == (references["random"], references["expert"])
    for broken, message in (({"expert": 1.0}, "no finite reference returns"),
                            ({"expert": float("nan"), "random": 0.0}, "no finite"),
                            ({"expert": 2.0, "random": 2.0}, "are equal")):
        metadata = {**expert_dataset.metadata, "reference_returns": broken}
        bad = save_dataset(dataclasses.replace(expert_dataset, metadata=metadata),
                           tmp_path / "bad.npz")
        with pytest.raises(ResultsError, match=message) as err:
            dataset_references(bad)
        assert str(bad) in str(err.value) and "\n" not in str(err.value)
    not_ours = tmp_path / "other.npz"
    np.savez(not_ours, metadata=np.array(json.dumps({"format": "something else"})))
    with pytest.raises(DatasetError, match="expected 'node-repair-dataset'"):
        read_metadata(not_ours)


def test_the_checksum_covers_the_metadata_and_version_1_files_still_load(expert_dataset,
                                                                         tmp_path):
    import json

    from rl.dataset import checksum

    path = save_dataset(expert_dataset, tmp_path / "d.npz")
    with np.load(path) as data:
        arrays = {key: data[key] for key in data.files if key != "metadata"}
        metadata = json.loads(str(data["metadata"]))
    assert metadata["version"] == 2
    edited = tmp_path / "edited.npz"
    np.savez(edited, metadata=np.array(json.dumps({**metadata, "scenario_name": "turbulent"})),
             **arrays)
    with pytest.raises(DatasetError, match="checksum mismatch"):
        load_dataset(edited)
    # A version-1 file (its checksum covers the arrays only) is still read.
    old = {**metadata, "version": 1, "checksum": checksum(arrays)}
    version_1 = tmp_path / "v1.npz"
    np.savez(version_1, metadata=np.array(json.dumps(old)), **arrays)
    assert load_dataset(version_1).metadata["version"] == 1


@pytest.fixture(scope="module")
def scores_expert_run(tmp_path_factory) -> Path:
    """An expert of environment v5 (the scores pick the targets): the teacher mixtures' world."""
    overrides = {**OVERRIDES, "auv.action_frame": "target", "auv.assignment": "scores",
                 "auv.candidates": 4}
    return _train_expert(tmp_path_factory.mktemp("scores-expert"), overrides, 160, 1)


@pytest.mark.parametrize("mixture", ["plan", "plan-noisy", "plan-dart", "plan-expert"])
def test_the_teacher_mixtures_record_the_plan_in_the_learners_action_space(scores_expert_run,
                                                                            mixture):
    from solvers.policy import PlanFollower

    dataset = collect(scores_expert_run, episodes=2, mixture=mixture, seed=0)
    actions = dataset.arrays["actions"]
    assert actions.shape[-1] == 2 + 4  # the motion, then one score per candidate
    assert [p["source"] for p in dataset.metadata["parts"]] == [s for s, _ in MIXTURES[mixture]]
    if mixture == "plan":
        # The recorded actions are the plan follower's own, step for step.
        config = load_scenario("calm", **OVERRIDES, **{"auv.action_frame": "target",
                                                       "auv.assignment": "scores",
                                                       "auv.candidates": 4})
        again = rollout(config, PlanFollower(config, 0), dataset.arrays["episode_seeds"].tolist())
        np.testing.assert_array_equal(again["actions"], actions)
        # At the start some AUV of each episode scores a node of its route above the rest.
        assert (actions[:, 0, :, 2:].max(axis=-1) > 0).any(axis=-1).all()


def test_dart_records_the_teachers_clean_actions_at_the_states_its_noise_reaches(
        scores_expert_run):
    """plan-dart and plan-noisy fly the same noisy episodes (the same noise generator): the
    same states, but plan-dart stores what the plan itself would do there."""
    dart = collect(scores_expert_run, episodes=2, mixture="plan-dart", seed=0).arrays
    noisy = collect(scores_expert_run, episodes=2, mixture="plan-noisy", seed=0).arrays
    plan = collect(scores_expert_run, episodes=2, mixture="plan", seed=0).arrays
    np.testing.assert_array_equal(dart["observations"], noisy["observations"])
    np.testing.assert_array_equal(dart["rewards"], noisy["rewards"])
    valid = np.arange(dart["actions"].shape[1])[None, :] < dart["lengths"][:, None]
    # From the same reset state the labels are the clean plan's first actions ...
    np.testing.assert_array_equal(dart["actions"][:, 0], plan["actions"][:, 0])
    # ... and the executed (stored by plan-noisy) ones are those plus clipped noise.
    difference = np.abs(noisy["actions"] - dart["actions"])[valid]
    assert difference.max() > 0.05 and (np.abs(dart["actions"][valid]) <= 1.0).all()
    # Off the plan's own route: the noise took the episodes elsewhere.
    assert not np.array_equal(dart["observations"][:, 5], plan["observations"][:, 5])
