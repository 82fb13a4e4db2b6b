"""Offline training: Minari and project datasets, evaluation, curves, resume, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from rl.config import ExpertConfig, SACConfig
from rl.dataset import collect, save_dataset
from rl.maisac import MAISACTrainer
from rl.offline import OfflineConfig, build, from_unit_actions, to_unit_actions

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def minari_root(tmp_path_factory) -> Path:
    """A small Pendulum dataset of random actions, written with Minari itself."""
    import os

    import minari
    from minari.data_collector import EpisodeBuffer

    root = tmp_path_factory.mktemp("minari")
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    env = gym.make("Pendulum-v1")
    rng = np.random.default_rng(0)
    episodes = []
    for e in range(3):
        observation, _ = env.reset(seed=e)
        obs, acts, rews, terms, truncs = [observation], [], [], [], []
        done = False
        while not done:
            action = rng.uniform(-2, 2, size=(1,)).astype(np.float32)
            observation, reward, terminated, truncated, _ = env.step(action)
            obs.append(observation)
            acts.append(action)
            rews.append(float(reward))
            terms.append(terminated)
            truncs.append(truncated)
            done = terminated or truncated
        episodes.append(EpisodeBuffer(id=e, observations=np.array(obs), actions=np.array(acts),
                                      rewards=rews, terminations=terms, truncations=truncs,
                                      infos={}))
    minari.create_dataset_from_buffers(
        "test/pendulum-random-v0", episodes, env="Pendulum-v1", eval_env="Pendulum-v1",
        algorithm_name="uniform random", author="tests", author_email="tests@localhost",
        code_permalink="tests/rl/test_offline.py", description="random Pendulum actions",
        data_format="arrow")
    yield root
    if previous is None:
        os.environ.pop("MINARI_DATASETS_PATH")
    else:
        os.environ["MINARI_DATASETS_PATH"] = previous


@pytest.fixture(scope="module")
def project_dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("expert")
    config = ExpertConfig(scenario="calm", overrides={"max_steps": 40, "n_nodes": 8}, steps=320,
                          seed=2, n_worlds=4, checkpoint_every=160, eval_episodes=2,
                          sac=SACConfig(learning_starts=80, batch_size=32, buffer_size=2000,
                                        hidden=(32, 32)))
    MAISACTrainer(config, out).train(progress=False)
    return save_dataset(collect(out, episodes=4, mixture="expert"), out / "data.npz")


def test_action_scaling_round_trips():
    space = gym.spaces.Box(np.array([-2.0, 0.0], np.float32), np.array([2.0, 10.0], np.float32))
    actions = np.array([[-2.0, 0.0], [0.0, 5.0], [2.0, 10.0]])
    unit = to_unit_actions(actions, space)
    assert np.allclose(unit, [[-1, -1], [0, 0], [1, 1]])
    assert np.allclose(from_unit_actions(unit, space), actions)


@pytest.mark.parametrize("algo", ["maicql", "bc", "iql"])
def test_minari_dataset_trains_and_reports_the_final_return(minari_root, tmp_path, algo):
    config = OfflineConfig(algo=algo, steps=30, batch_size=32, hidden=(16, 16),
                           n_action_samples=2, eval_every=15, eval_episodes=2,
                           checkpoint_every=15)
    trainer = build(config, tmp_path, minari_dataset="test/pendulum-random-v0")
    assert trainer.data.size == 3 * 200 and float(trainer.data.actions.abs().max()) <= 1
    metrics = trainer.train(progress=False)
    assert metrics["final_gradient_step"] == 30
    assert [row["gradient_step"] for row in metrics["curve"]] == [15, 30]
    assert metrics["final_return"] == metrics["curve"][-1]["return"] < 0  # Pendulum costs
    assert json.loads((tmp_path / "metrics.json").read_text())["final_return"] == \
        metrics["final_return"]
    assert list((tmp_path / "tensorboard").glob("events.out.tfevents.*"))


def test_project_dataset_evaluates_in_the_node_repair_world(project_dataset, tmp_path):
    config = OfflineConfig(algo="maicql", steps=10, batch_size=32, hidden=(16, 16),
                           n_action_samples=2, eval_episodes=2, checkpoint_every=10)
    trainer = build(config, tmp_path, dataset=str(project_dataset))
    assert trainer.data.n_agents == 2
    final = trainer.train(progress=False)["final"]
    assert {"return", "repair_rate", "energy_kj", "collisions", "net_profit"} <= set(final)


@pytest.mark.parametrize("algo", ["maicql", "iql"])
def test_resumed_training_equals_an_uninterrupted_run(minari_root, tmp_path, algo):
    config = OfflineConfig(algo=algo, steps=40, batch_size=16, hidden=(16, 16),
                           n_action_samples=2, eval_episodes=1, checkpoint_every=20)
    straight = build(config, tmp_path / "a", minari_dataset="test/pendulum-random-v0")
    straight.train(progress=False)
    half = build(config.replace(steps=20), tmp_path / "b",
                 minari_dataset="test/pendulum-random-v0")
    half.train(progress=False)
    resumed = build(config, tmp_path / "b", minari_dataset="test/pendulum-random-v0")
    assert resumed.load_checkpoint() and resumed.step_done == 20
    resumed.train(progress=False)
    mine, theirs = straight.learner.state_dict(), resumed.learner.state_dict()
    for network in ("actor", "critic", "critic_target", *(["value"] if algo == "iql" else [])):
        assert all(torch.equal(mine[network][k], theirs[network][k]) for k in mine[network])


def test_a_resumed_runs_tensorboard_equals_an_uninterrupted_runs(minari_root, tmp_path):
    """Killed after its step-100 checkpoint with steps 101-200 logged, then resumed: TensorBoard
    shows every step once, as for a run never killed (the step-100 point included)."""
    from tests.rl.test_maisac import tensorboard_scalars

    config = OfflineConfig(algo="bc", steps=200, batch_size=16, hidden=(16, 16),
                           eval_episodes=1, eval_every=50, checkpoint_every=100)
    build(config, tmp_path / "straight", minari_dataset="test/pendulum-random-v0").train(
        progress=False)
    out = tmp_path / "killed"
    first = build(config.replace(steps=100), out,
                  minari_dataset="test/pendulum-random-v0")
    first.train(progress=False)
    kept = (out / "checkpoint.pt").read_bytes()
    for _ in range(2):  # the second time from the step-100 checkpoint again: 101-200 twice
        (out / "checkpoint.pt").write_bytes(kept)
        again = build(config, out, minari_dataset="test/pendulum-random-v0")
        assert again.load_checkpoint() and again.step_done == 100
        again.train(progress=False)
    logged = tensorboard_scalars(out / "tensorboard")
    assert logged == tensorboard_scalars(tmp_path / "straight" / "tensorboard")
    assert [step for step, _ in logged["train/bc_loss"]] == [100, 200]


def cli(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    import os

    return subprocess.run([sys.executable, "-m", "rl", "train-offline", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, **(env or {})})


def test_cli_mismatched_environment_or_dataset_is_one_line_exit_2(minari_root, project_dataset,
                                                                  tmp_path):
    env = {"MINARI_DATASETS_PATH": str(minari_root)}
    wrong_env = cli("--minari-dataset", "test/pendulum-random-v0", "--eval-env",
                    "MountainCarContinuous-v0", "--steps", "5", "--out", str(tmp_path / "a"),
                    env=env)
    assert wrong_env.returncode == 2 and "does not match" in wrong_env.stderr
    assert wrong_env.stderr.count("\n") == 1
    three_auvs = tmp_path / "three.toml"
    three_auvs.write_text("n_auvs = 3\n")  # observations of another size, one more agent
    wrong_scenario = cli("--dataset", str(project_dataset), "--scenario", str(three_auvs),
                         "--steps", "5", "--out", str(tmp_path / "b"))
    assert wrong_scenario.returncode == 2 and "does not match scenario" in wrong_scenario.stderr
    broken = tmp_path / "broken.npz"
    broken.write_bytes(project_dataset.read_bytes()[:1000])
    corrupted = cli("--dataset", str(broken), "--steps", "5", "--out", str(tmp_path / "c"))
    assert corrupted.returncode == 2 and str(broken) in corrupted.stderr
    for folder in ("a", "b", "c"):
        assert not (tmp_path / folder / "checkpoint.pt").exists()  # nothing was trained


def test_sigkill_then_resume_matches_an_uninterrupted_run(minari_root, tmp_path):
    import os
    import signal
    import time

    common = ["--algo", "bc", "--minari-dataset", "test/pendulum-random-v0", "--hidden", "16,16",
              "--batch-size", "16", "--eval-episodes", "1", "--checkpoint-every", "50",
              "--seed", "3", "--quiet"]
    out = tmp_path / "killed"
    process = subprocess.Popen([sys.executable, "-m", "rl", "train-offline", *common,
                                "--steps", "10000000", "--out", str(out)], cwd=ROOT,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not (out / "checkpoint.pt").exists() and time.monotonic() < deadline:
        assert process.poll() is None
        time.sleep(0.05)
    # Kill it mid-flight, between checkpoints (well before step 2000).
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    resumed = cli("--resume", "--steps", "2000", "--out", str(out))
    assert resumed.returncode == 0, resumed.stderr
    straight = cli(*common, "--steps", "2000", "--out", str(tmp_path / "straight"))
    assert straight.returncode == 0, straight.stderr
    a = json.loads((out / "metrics.json").read_text())
    b = json.loads((tmp_path / "straight" / "metrics.json").read_text())
    assert a["final_return"] == b["final_return"] and a["final_gradient_step"] == 2000
    mine = torch.load(out / "learner.pt", weights_only=False)["actor"]
    theirs = torch.load(tmp_path / "straight" / "learner.pt", weights_only=False)["actor"]
    assert all(torch.equal(mine[k], theirs[k]) for k in mine)


def test_reward_scale_scales_only_what_the_learner_sees(project_dataset, tmp_path):
    """Same batches, rewards × 0.01 for the learner; the data and evaluations stay unscaled."""
    seen: dict[float, list[torch.Tensor]] = {}
    for scale in (1.0, 0.01):
        config = OfflineConfig(algo="bc", steps=3, batch_size=8, hidden=(8,), eval_episodes=1,
                               reward_scale=scale)
        trainer = build(config, tmp_path / str(scale), dataset=str(project_dataset))
        update = trainer.learner.update
        seen[scale] = []

        def recording(batch, update=update, log=seen[scale]):
            log.append(batch["rewards"].clone())
            return update(batch)

        trainer.learner.update = recording
        trainer.train(progress=False)
    assert any(r.abs().sum() > 0 for r in seen[1.0])
    for plain, scaled in zip(seen[1.0], seen[0.01], strict=True):
        torch.testing.assert_close(scaled, plain * 0.01)
    assert trainer.data.rewards.abs().sum() > 0  # the data itself is untouched


def test_the_derived_reward_scale_is_one_over_the_largest_reward():
    from rl.offline import derived_reward_scale

    # Agent 1 holds the largest |r| (a cost): one scale for all agents, rewards into [-1, 1].
    rewards = torch.tensor([[0.5, -2.0, 1.0], [3.0, -8.0, 0.0]])
    assert derived_reward_scale(rewards) == (0.125, 8.0)
    assert derived_reward_scale(torch.zeros(1, 4)) == (1.0, 0.0)  # nothing to scale


def rewards_seen(trainer) -> list[torch.Tensor]:
    """The rewards of every batch the trainer's learner updates on, as it sees them."""
    update, seen = trainer.learner.update, []

    def recording(batch):
        seen.append(batch["rewards"].clone())
        return update(batch)

    trainer.learner.update = recording
    trainer.train(progress=False)
    return seen


@pytest.mark.parametrize("algo", ["maicql", "bc", "iql"])
def test_the_default_reward_scale_is_recorded_and_an_explicit_one_overrides_it(
        minari_root, tmp_path, algo):
    """IQL's default: 1 / max |r| of the dataset, recorded in config.json; MAICQL and BC keep
    1; --reward-scale given (1: the rewards as recorded) wins for all."""
    from rl.offline import derived_reward_scale

    config = OfflineConfig(algo=algo, steps=3, batch_size=8, hidden=(8,), n_action_samples=2,
                           eval_episodes=1)
    derived = build(config, tmp_path / "derived", minari_dataset="test/pendulum-random-v0")
    scale, largest = derived_reward_scale(derived.data.rewards)
    assert 0 < scale < 1 and largest == float(derived.data.rewards.abs().max())
    derived_seen = rewards_seen(derived)
    given = build(config.replace(reward_scale=1), tmp_path / "given",
                  minari_dataset="test/pendulum-random-v0")
    given_seen = rewards_seen(given)
    recorded = json.loads((tmp_path / "derived" / "config.json").read_text())
    assert recorded["reward_scale"] is None  # the setting: derived, again on --resume
    if algo == "iql":
        assert recorded["source"] | {"reward_scale": scale, "reward_scale_from": "1 / max |r|",
                                     "max_abs_reward": largest} == recorded["source"]
        for plain, scaled in zip(given_seen, derived_seen, strict=True):
            torch.testing.assert_close(scaled, plain * scale)
    else:
        assert recorded["source"]["reward_scale"] == 1.0
        assert recorded["source"]["reward_scale_from"] == "default 1"
        assert all(torch.equal(a, b) for a, b in zip(given_seen, derived_seen, strict=True))
    source = json.loads((tmp_path / "given" / "config.json").read_text())["source"]
    assert (source["reward_scale"], source["reward_scale_from"]) == (1, "given")
    assert "max_abs_reward" not in source


def test_cli_records_the_derived_scale_and_resumes_with_it(minari_root, tmp_path):
    env = {"MINARI_DATASETS_PATH": str(minari_root)}
    common = ["--algo", "iql", "--minari-dataset", "test/pendulum-random-v0", "--hidden", "8",
              "--batch-size", "8", "--eval-episodes", "1", "--checkpoint-every", "5", "--quiet"]
    assert cli(*common, "--steps", "5", "--out", str(tmp_path / "a"), env=env).returncode == 0
    first = json.loads((tmp_path / "a" / "config.json").read_text())
    resumed = cli("--resume", "--steps", "10", "--out", str(tmp_path / "a"), env=env)
    assert resumed.returncode == 0, resumed.stderr
    again = json.loads((tmp_path / "a" / "config.json").read_text())
    assert again["reward_scale"] is None and again["source"] == first["source"]
    assert first["source"]["reward_scale_from"] == "1 / max |r|"
    given = cli(*common, "--steps", "5", "--reward-scale", "0.5", "--out",
                str(tmp_path / "b"), env=env)
    assert given.returncode == 0, given.stderr
    recorded = json.loads((tmp_path / "b" / "config.json").read_text())
    assert recorded["reward_scale"] == 0.5 and recorded["source"]["reward_scale"] == 0.5


def test_conservative_weight_and_actor_rate_reach_maicql(project_dataset, tmp_path):
    config = OfflineConfig(steps=1, batch_size=8, hidden=(8,), n_action_samples=2,
                           eval_episodes=1, cql_weight=0.5, actor_lr=3e-4, cql_target_gap=2.0)
    learner = build(config, tmp_path, dataset=str(project_dataset)).learner
    assert learner.config.cql_weight == 0.5 and learner.config.cql_target_gap == 2.0
    assert learner.actor_optimizer.param_groups[0]["lr"] == 3e-4


def test_expectile_and_temperature_reach_iql(project_dataset, tmp_path):
    from rl.iql import IQL

    config = OfflineConfig(algo="iql", steps=1, batch_size=8, hidden=(8,), eval_episodes=1,
                           expectile=0.9, temperature=0.5)
    learner = build(config, tmp_path, dataset=str(project_dataset)).learner
    assert isinstance(learner, IQL)
    assert learner.config.expectile == 0.9 and learner.config.temperature == 0.5
    assert learner.actor_optimizer.param_groups[0]["lr"] == 3e-4  # IQL's own, not MAICQL's


def test_cli_trains_iql_and_resumes_it(minari_root, tmp_path):
    """``train-offline --algo iql`` end to end; ``--resume --steps`` continues the same run to
    the same weights as a run straight through."""
    env = {"MINARI_DATASETS_PATH": str(minari_root)}
    common = ["--algo", "iql", "--minari-dataset", "test/pendulum-random-v0", "--hidden",
              "16,16", "--batch-size", "16", "--eval-episodes", "1", "--checkpoint-every",
              "20", "--expectile", "0.8", "--temperature", "2", "--quiet"]
    first = cli(*common, "--steps", "20", "--out", str(tmp_path / "a"), env=env)
    assert first.returncode == 0, first.stderr
    saved = json.loads((tmp_path / "a" / "config.json").read_text())
    assert saved["algo"] == "iql" and saved["expectile"] == 0.8 and saved["temperature"] == 2
    resumed = cli("--resume", "--steps", "40", "--out", str(tmp_path / "a"), env=env)
    assert resumed.returncode == 0, resumed.stderr
    straight = cli(*common, "--steps", "40", "--out", str(tmp_path / "b"), env=env)
    assert straight.returncode == 0, straight.stderr
    a = json.loads((tmp_path / "a" / "metrics.json").read_text())
    b = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert a["final_gradient_step"] == 40 and a["final_return"] == b["final_return"]
    mine = torch.load(tmp_path / "a" / "learner.pt", weights_only=False)
    theirs = torch.load(tmp_path / "b" / "learner.pt", weights_only=False)
    for network in ("actor", "critic", "critic_target", "value"):
        assert all(torch.equal(mine[network][k], theirs[network][k]) for k in mine[network])


def test_a_resumed_run_evaluates_in_its_datasets_world_with_the_overrides(project_dataset,
                                                                          tmp_path):
    """The dataset was collected with max_steps = 40: evaluations before and after a resume
    run 40-step episodes, not the preset's 1000."""
    out = tmp_path / "run"
    first = cli("--algo", "bc", "--dataset", str(project_dataset), "--steps", "10",
                "--checkpoint-every", "5", "--eval-every", "5", "--eval-episodes", "1",
                "--batch-size", "16", "--hidden", "16,16", "--out", str(out), "--quiet")
    assert first.returncode == 0, first.stderr
    (out / "metrics.json").unlink()  # as if killed after the last checkpoint
    resumed = cli("--resume", "--steps", "20", "--out", str(out), "--quiet")
    assert resumed.returncode == 0, resumed.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert [row["steps"] for row in metrics["curve"]] == [40.0] * len(metrics["curve"])
    assert metrics["config"]["source"]["scenario_config"]["max_steps"] == 40


@pytest.mark.parametrize(("flags", "message"), [
    (["--cql-weight", "-1"], "--cql-weight must be a finite number >= 0"),
    (["--cql-weight", "inf"], "--cql-weight must be a finite number >= 0"),
    (["--actor-lr", "nan"], "--actor-lr must be a finite number > 0"),
    (["--cql-target-gap", "nan"], "--cql-target-gap must be a finite number"),
    (["--algo", "iql", "--expectile", "1.5"], "--expectile must be a number in (0, 1)"),
    (["--algo", "iql", "--expectile", "0"], "--expectile must be a number in (0, 1)"),
    (["--algo", "iql", "--temperature", "nan"], "--temperature must be a finite number >= 0"),
    (["--algo", "iql", "--temperature", "-1"], "--temperature must be a finite number >= 0"),
])
def test_cli_rejects_a_bad_learner_setting(project_dataset, tmp_path, flags, message):
    run = subprocess.run([sys.executable, "-m", "rl", "train-offline", "--dataset",
                          str(project_dataset), *flags, "--out", str(tmp_path)],
                         capture_output=True, text=True)
    assert run.returncode == 2 and message in run.stderr and run.stderr.count("\n") == 1
    assert run.stderr.startswith("error: ")
    assert not any(tmp_path.iterdir())


def test_gym_expert_noisy_data_is_the_deterministic_expert_plus_clipped_noise(tmp_path,
                                                                             monkeypatch):
    import minari
    from stable_baselines3 import SAC

    from rl.gym_expert import make_gym_expert

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    summary = make_gym_expert("Pendulum-v1", 150, 2, "test/pendulum-noisy-v0",
                              tmp_path / "expert", seed=3, action_noise=0.5)
    assert summary["action_noise"] == 0.5
    expert = SAC.load(tmp_path / "expert" / "expert.zip", device="cpu")
    dataset = minari.load_dataset("test/pendulum-noisy-v0")
    assert "noise" in dataset.storage.metadata["algorithm_name"]
    for episode in dataset.iterate_episodes():
        mean = expert.predict(episode.observations[:-1], deterministic=True)[0]
        deviation = episode.actions - mean
        assert np.all(np.abs(episode.actions) <= 2.0)
        inside = np.abs(episode.actions) < 2.0
        # σ = 0.5 of the half-range 2: about 1 N·m off the mean, where nothing was clipped.
        assert 0.6 < deviation[inside].std() < 1.4
        assert (~inside).any()  # some noisy actions hit the bounds and were clipped there


def test_cli_gym_expert_refuses_bad_noise_in_one_line(tmp_path):
    for value in ("nan", "-0.1"):
        result = subprocess.run(
            [sys.executable, "-m", "rl", "gym-expert", "--minari-id", "test/x-v0",
             "--out", str(tmp_path / "out"), f"--action-noise={value}"],
            capture_output=True, text=True, cwd=ROOT, timeout=120)
        assert result.returncode == 2, result.stderr
        assert result.stderr.startswith("error: --action-noise") and \
            result.stderr.count("\n") == 1
        assert not (tmp_path / "out").exists()


def test_each_run_records_the_device_it_resolved_and_cpu_equals_auto_without_a_gpu(
        project_dataset, tmp_path, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    expert_config = json.loads((project_dataset.parent / "config.json").read_text())
    assert expert_config["device"] == "cpu"  # MAISAC's: the default auto, resolved
    learned = {}
    for device in ("auto", "cpu"):
        out = tmp_path / device
        build(OfflineConfig(algo="maicql", steps=3, batch_size=8, hidden=(8,),
                            eval_episodes=1, device=device), out,
              dataset=str(project_dataset)).train(progress=False)
        assert json.loads((out / "config.json").read_text())["device"] == "cpu"
        learned[device] = torch.load(out / "learner.pt", weights_only=False)
    for name, tensor in learned["auto"]["actor"].items():
        assert torch.equal(tensor, learned["cpu"]["actor"][name]), name
