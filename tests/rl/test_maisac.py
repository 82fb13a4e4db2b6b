"""MAISAC: smoke training, checkpoint/resume equivalence, and a real SIGKILL resumed."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from rl.config import ExpertConfig, SACConfig, load_expert_config
from rl.maisac import MAISACTrainer, load_models
from study.world.config import ConfigError

ROOT = Path(__file__).resolve().parents[2]
TINY_SCENARIO = {"max_steps": 40, "n_nodes": 8}


def tiny_config(steps: int = 320, checkpoint_every: int = 160) -> ExpertConfig:
    return ExpertConfig(scenario="calm", overrides=TINY_SCENARIO, steps=steps, seed=3,
                        n_worlds=4, checkpoint_every=checkpoint_every, eval_episodes=2,
                        sac=SACConfig(learning_starts=80, batch_size=32, buffer_size=2000,
                                      hidden=(32, 32)))


def read_curve(folder: Path) -> list[dict[str, str]]:
    with (folder / "curve.csv").open(newline="") as handle:
        return list(csv.DictReader(handle))


def actor_parameters(models) -> list[torch.Tensor]:
    return [p.detach().clone() for m in models for p in m.policy.parameters()]


def test_smoke_training_writes_expert_curve_tensorboard_and_evaluation(tmp_path):
    expert = MAISACTrainer(tiny_config(), tmp_path).train(progress=False)
    assert sorted(p.name for p in expert.glob("agent*.zip")) == ["agent0.zip", "agent1.zip"]
    info = json.loads((expert / "expert.json").read_text())
    assert info["steps"] == 320 and len(info["sha256"]) == 64
    curve = read_curve(tmp_path)
    # 4 worlds of 40 steps: 4 episodes end every 160 transitions.
    assert [int(r["env_steps"]) for r in curve] == [160] * 4 + [320] * 4
    assert [int(r["episode"]) for r in curve] == list(range(8))
    assert all(0 <= float(r["repair_rate"]) <= 1 for r in curve)
    assert list((tmp_path / "tensorboard" / "agent0").glob("events.out.tfevents.*"))
    evaluation = json.loads((tmp_path / "evaluation.json").read_text())
    assert len(evaluation["episodes"]) == 2 and "net_profit" in evaluation["mean"]
    # Learning happened: the actors moved away from their initialisation.
    fresh = MAISACTrainer(tiny_config(), tmp_path / "fresh")
    moved = [not torch.equal(a, b) for a, b in zip(actor_parameters(load_models(expert)),
                                                    actor_parameters(fresh.models), strict=True)]
    assert any(moved)


def test_resume_from_a_checkpoint_equals_an_uninterrupted_run(tmp_path):
    straight = MAISACTrainer(tiny_config(), tmp_path / "straight")
    straight.train(progress=False)
    first_half = MAISACTrainer(tiny_config(steps=160), tmp_path / "resumed")
    first_half.train(progress=False)
    resumed = MAISACTrainer.resume(tmp_path / "resumed", steps=320)
    assert resumed.steps_done == 160
    resumed.train(progress=False)
    assert read_curve(tmp_path / "resumed") == read_curve(tmp_path / "straight")
    for a, b in zip(actor_parameters(resumed.models), actor_parameters(straight.models),
                    strict=True):
        assert torch.equal(a, b)
    assert np.array_equal(resumed.observations, straight.observations)


def tensorboard_scalars(folder: Path) -> dict[str, list[tuple[int, float]]]:
    """What TensorBoard shows: every scalar series as (step, value), purges applied."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(folder), size_guidance={"scalars": 0})
    events.Reload()
    return {tag: [(e.step, e.value) for e in events.Scalars(tag)]
            for tag in events.Tags()["scalars"]}


def test_a_resumed_runs_logs_and_fingerprint_equal_an_uninterrupted_runs(tmp_path):
    """A run killed after a checkpoint logged past it; resumed, TensorBoard shows each step
    once, as in a run never killed, and the expert's fingerprint is that run's."""
    straight = MAISACTrainer(tiny_config(), tmp_path / "straight")
    straight.train(progress=False)
    out = tmp_path / "killed"
    MAISACTrainer(tiny_config(steps=160), out).train(progress=False)
    kept = tmp_path / "step_160"
    shutil.copytree(out / "checkpoints" / "step_0000000160", kept)
    MAISACTrainer.resume(out, steps=320).train(progress=False)  # logs 160 … 320
    # As if killed just before the 320 checkpoint: back to the 160 one, and resume again.
    shutil.rmtree(out / "checkpoints" / "step_0000000160")
    shutil.copytree(kept, out / "checkpoints" / "step_0000000160")
    (out / "checkpoints" / "latest").write_text("step_0000000160")
    MAISACTrainer.resume(out, steps=320).train(progress=False)  # logs 160 … 320 again
    for agent in ("agent0", "agent1"):
        logged = tensorboard_scalars(out / "tensorboard" / agent)
        assert logged == tensorboard_scalars(tmp_path / "straight" / "tensorboard" / agent)
        assert [step for step, _ in logged["rollout/episode_return"]] == [160, 320]
    fingerprints = [json.loads((folder / "expert" / "expert.json").read_text())["sha256"]
                    for folder in (tmp_path / "straight", out)]
    assert fingerprints[0] == fingerprints[1]


def test_sigkill_then_resume_continues_the_curve_without_gap_or_repeat(tmp_path):
    out = tmp_path / "run"
    args = [sys.executable, "-m", "rl", "train-expert", "--scenario", "calm",
            "--set", "max_steps=40", "--set", "n_nodes=8", "--seed", "3", "--n-worlds", "4",
            "--checkpoint-every", "160", "--eval-episodes", "2", "--learning-starts", "80",
            "--batch-size", "32", "--buffer-size", "2000", "--hidden", "32,32",
            "--out", str(out), "--quiet"]
    process = subprocess.Popen([*args, "--steps", "100000"], cwd=ROOT,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    latest = out / "checkpoints" / "latest"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:
        if latest.exists() and latest.read_text().strip() >= "step_0000000480":
            break
        assert process.poll() is None, process.stderr.read().decode()
        time.sleep(0.05)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    process.stderr.close()
    assert process.returncode == -signal.SIGKILL
    done = subprocess.run([*args, "--steps", "800", "--resume"], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    curve = read_curve(out)
    assert [int(r["episode"]) for r in curve] == list(range(20))  # 800 / 40 episodes
    steps = [int(r["env_steps"]) for r in curve]
    assert steps == sorted(steps) and steps[-1] == 800
    reference = MAISACTrainer(tiny_config(steps=800), tmp_path / "reference")
    reference.train(progress=False)
    assert curve == read_curve(tmp_path / "reference")


def test_bad_expert_config_is_one_line():
    with pytest.raises(ConfigError, match=r"sac\.batch_size = 0") as err:
        load_expert_config(sac={"batch_size": 0})
    assert "\n" not in str(err.value)
    with pytest.raises(ConfigError, match=r"unknown key 'sac\.gama'"):
        load_expert_config(sac={"gama": 0.9})


def test_cli_refuses_to_overwrite_a_run_and_to_resume_nothing(tmp_path):
    def run(*extra):
        return subprocess.run([sys.executable, "-m", "rl", "train-expert", "--out",
                               str(tmp_path / "x"), *extra], cwd=ROOT, capture_output=True,
                              text=True, timeout=120)

    missing = run("--resume")
    assert missing.returncode == 2 and "no run to resume" in missing.stderr
    bad = run("--steps", "0")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "steps" in bad.stderr


def test_greedy_warmup_fills_the_buffers_with_the_scripted_controller(tmp_path):
    from study.world.policies import GreedyController

    config = tiny_config().model_copy(update={"warmup": "greedy", "warmup_noise": 0.0})
    trainer = MAISACTrainer(config, tmp_path)
    expected = np.clip(GreedyController(trainer.scenario).act(trainer.observations), -1, 1)
    assert np.array_equal(trainer._act(trainer.observations), expected)
    trainer.step()
    stored = trainer.models[0].replay_buffer.actions[0]  # first row: the 4 worlds, agent 0
    assert np.allclose(stored, expected[:, 0], atol=1e-6)
    with pytest.raises(ConfigError, match="warmup"):
        load_expert_config(warmup="teleport")


def test_the_greedy_warmup_cruises_at_its_own_speed_where_one_is_given(tmp_path):
    config = tiny_config().model_copy(update={"warmup": "greedy", "warmup_noise": 0.0,
                                              "warmup_cruise_mps": 0.5, "overrides": {
                                                  **TINY_SCENARIO,
                                                  "auv.action_mode": "cartesian"}})
    trainer = MAISACTrainer(config, tmp_path)
    actions = trainer._act(trainer.observations)  # cartesian: u = a·v_max
    layout = trainer.core.layout
    has_target = trainer.observations[..., layout.has_target] > 0.5
    speed = np.linalg.norm(actions, axis=-1) * trainer.scenario.auv.speed_max_mps
    assert has_target.any()
    assert np.allclose(speed[has_target], 0.5)
    assert np.allclose(speed[~has_target], trainer.scenario.auv.speed_min_mps)
    with pytest.raises(ConfigError, match="warmup_cruise_mps"):
        load_expert_config(warmup_cruise_mps=0.0)


def test_reward_scale_applies_to_the_buffers_only(tmp_path):
    plain = MAISACTrainer(tiny_config(), tmp_path / "plain")
    scaled = MAISACTrainer(tiny_config().model_copy(update={"reward_scale": 0.01}),
                           tmp_path / "scaled")
    for trainer in (plain, scaled):
        for _ in range(10):  # warm-up steps: the same random actions in both
            trainer.step()
    a = plain.models[1].replay_buffer.rewards[:10]
    b = scaled.models[1].replay_buffer.rewards[:10]
    assert np.allclose(b, 0.01 * a, rtol=1e-5) and np.abs(a).sum() > 0
    assert np.array_equal(plain.core.episode_return, scaled.core.episode_return)


def test_approach_shaping_is_the_discounted_change_of_minus_the_target_distance():
    from rl.maisac import approach_shaping
    from study.world.core import ObservationLayout

    layout, diagonal = ObservationLayout(1), 100.0
    obs = np.zeros((3, 1, layout.size), dtype=np.float32)
    obs[:, 0, layout.has_target] = 1.0
    obs[:, 0, layout.target_offset] = [0.3, 0.4]  # 50 m away
    after = obs.copy()
    after[0, 0, layout.target_offset] = [0.06, 0.08]  # 10 m away
    after[1, 0, layout.has_target] = 0.0  # no target any more: Φ = 0
    terminated = np.array([False, False, True])  # world 2 ends: the absorbing state has Φ = 0
    shaped = approach_shaping(layout, obs, after, terminated, 0.9, 2.0, diagonal)
    np.testing.assert_allclose(shaped[:, 0], [0.9 * -20.0 + 100.0, 100.0, 100.0], rtol=1e-6)


def test_shaping_changes_the_buffer_rewards_but_not_the_curve(tmp_path):
    from rl.maisac import approach_shaping

    # Warm-up only (learning starts at the end): both runs take the same random actions.
    base = tiny_config(steps=160)
    base = base.model_copy(update={"sac": base.sac.model_copy(update={"learning_starts": 160})})
    plain = MAISACTrainer(base, tmp_path / "plain")
    shaped = MAISACTrainer(base.model_copy(update={"approach_shaping": 0.5}), tmp_path / "shaped")
    plain.train(progress=False)
    shaped.train(progress=False)
    assert read_curve(tmp_path / "shaped") == read_curve(tmp_path / "plain")
    buffer = shaped.models[1].replay_buffer
    terminated = buffer.dones[:40] * (1 - buffer.timeouts[:40]) > 0.5
    expected = np.stack([
        approach_shaping(shaped.core.layout, buffer.observations[t][:, None],
                         buffer.next_observations[t][:, None], terminated[t], base.sac.gamma,
                         0.5, shaped.scenario.diagonal_m)[:, 0]
        for t in range(40)])
    added = buffer.rewards[:40] - plain.models[1].replay_buffer.rewards[:40]
    np.testing.assert_allclose(added, expected, rtol=1e-4, atol=1e-3)
    assert np.abs(added).max() > 0.1


@pytest.mark.parametrize("time_limit", ["bootstrap", "terminal"])
def test_the_time_limit_is_a_timeout_or_a_true_end_in_the_buffers(tmp_path, time_limit):
    # The tiny scenario's episodes are cut at 40 steps; warm-up only, so nothing learns.
    config = tiny_config(steps=160).model_copy(update={"time_limit": time_limit})
    trainer = MAISACTrainer(config, tmp_path)
    for _ in range(40):
        trainer.step()
    assert trainer.episodes_done == config.n_worlds  # each world ended once, at the limit
    buffer = trainer.models[0].replay_buffer
    last = buffer.dones[39] > 0.5  # the 4 worlds' step at the limit
    assert last.all()
    expected = 0.0 if time_limit == "terminal" else 1.0
    assert np.array_equal(buffer.timeouts[39], np.full(4, expected))
    assert not buffer.timeouts[:39].any()
