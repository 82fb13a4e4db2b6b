"""An SB3 SAC expert on a Gymnasium task and its Minari dataset: the classic-control check of
the offline learners (train an expert, roll it out, learn from the rollouts, compare).

``make_gym_expert`` trains ``SAC("MlpPolicy", env)`` for ``steps``, rolls the (sampled-action)
expert out for ``episodes`` episodes into a Minari dataset (``data_format="arrow"``) with the
expert's deterministic mean return and a uniform-random policy's mean return as Minari's
``ref_max_score`` / ``ref_min_score``, so that
``normalised = 100·(R − R_random)/(R_expert − R_random)``.

``action_noise`` σ > 0 makes noisy expert data instead: the expert's deterministic action plus
Gaussian noise of standard deviation σ × the action space's half-range, clipped to the space
(the noise is drawn from a generator seeded by ``seed``). The references stay the noise-free
expert's and the random policy's returns, so a learner that removes the noise can reach 100.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from study.world import seeding
from study.world.config import ConfigError
from study.world.io import atomic_file, write_text_atomic

if TYPE_CHECKING:
    import gymnasium


def _play_episode(env, act, seed: int) -> dict[str, list]:
    """One episode of ``env`` from ``reset(seed=seed)`` with actions ``act(observation)``: its
    observations (the final one included), actions, rewards, terminations and truncations."""
    observation, _ = env.reset(seed=seed)
    episode: dict[str, list] = {"observations": [observation], "actions": [], "rewards": [],
                                "terminations": [], "truncations": []}
    done = False
    while not done:
        action = act(observation)
        observation, reward, terminated, truncated, _ = env.step(action)
        episode["observations"].append(observation)
        episode["actions"].append(action)
        episode["rewards"].append(float(reward))
        episode["terminations"].append(bool(terminated))
        episode["truncations"].append(bool(truncated))
        done = terminated or truncated
    return episode


def _mean_return(env, act, episodes: int, seed: int) -> float:
    totals = [sum(_play_episode(env, act, seed + episode)["rewards"], 0.0)
              for episode in range(episodes)]
    return float(np.mean(totals))


def check_gym_env(env_id: str) -> gymnasium.Env:
    """``gym.make(env_id)`` if it is an environment SAC and the offline learners can use (Box
    observation and action spaces); else ``ConfigError`` with one line."""
    import gymnasium as gym

    try:
        env = gym.make(env_id)
    except (gym.error.Error, ImportError, ValueError, TypeError) as err:
        detail = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ConfigError(f"--env '{env_id}': cannot make it: {detail}") from None
    for what, space in (("observation", env.observation_space), ("action", env.action_space)):
        if not isinstance(space, gym.spaces.Box):
            env.close()
            raise ConfigError(f"--env '{env_id}': SAC needs a continuous (Box) {what} space, "
                              f"it has {space}")
    return env


def make_gym_expert(env_id: str, steps: int, episodes: int, dataset_id: str, out_dir: Path,
                    seed: int = 0, action_noise: float = 0.0, device: str = "cpu"
                    ) -> dict[str, Any]:
    """Train, roll out, write the Minari dataset, then ``out_dir``'s ``expert.zip`` and
    ``expert.json``. The environment and the dataset id are checked before any training; if
    writing the dataset fails, what was written of it is removed and ``out_dir`` is not
    touched. ``device``: a resolved torch device (``rl.device``), recorded in the summary."""
    import minari
    from minari.data_collector import EpisodeBuffer
    from stable_baselines3 import SAC

    from rl.dataset import check_new_minari_ids, minari_removed_on_failure

    out_dir = Path(out_dir)
    check_new_minari_ids([dataset_id])
    env = check_gym_env(env_id)
    model = SAC("MlpPolicy", env, seed=seed, device=device, verbose=0)
    model.learn(steps, progress_bar=False)
    space = env.action_space
    half_range = (space.high - space.low) / 2.0
    noise = seeding.gym_expert_noise_stream(seed)

    def data_action(observation: np.ndarray) -> np.ndarray:
        if action_noise == 0.0:
            return model.predict(observation, deterministic=False)[0]
        mean = model.predict(observation, deterministic=True)[0]
        perturbed = mean + noise.normal(0.0, action_noise, size=mean.shape) * half_range
        return np.clip(perturbed, space.low, space.high).astype(space.dtype)

    buffers = []
    for episode in range(episodes):
        played = _play_episode(env, data_action, seeding.gym_expert_episode_seed(seed, episode))
        buffers.append(EpisodeBuffer(id=episode, observations=np.asarray(played["observations"]),
                                     actions=np.asarray(played["actions"]),
                                     rewards=played["rewards"],
                                     terminations=played["terminations"],
                                     truncations=played["truncations"], infos={}))
    reference_episodes = 10
    expert_return = _mean_return(env, lambda o: model.predict(o, deterministic=True)[0],
                                 reference_episodes, 50_000)
    rng = np.random.default_rng(seed)
    random_return = _mean_return(
        env, lambda o: rng.uniform(space.low, space.high).astype(space.dtype),
        reference_episodes, 50_000)
    with minari_removed_on_failure([dataset_id]):
        minari.create_dataset_from_buffers(
            dataset_id, buffers, env=env_id, eval_env=env_id,
            algorithm_name=(f"Stable-Baselines3 SAC, {steps} steps, " + (
                f"deterministic actions + Gaussian noise σ = {action_noise} of the half-range"
                if action_noise else "sampled actions")),
            author="auv-node-repair", author_email="none@localhost",
            code_permalink="rl/gym_expert.py", description=f"SAC expert rollouts on {env_id}",
            ref_min_score=random_return, ref_max_score=expert_return,
            data_format="arrow")
    out_dir.mkdir(parents=True, exist_ok=True)
    with atomic_file(out_dir / "expert.zip", "wb") as handle:
        model.save(handle)
    summary = {"env": env_id, "dataset_id": dataset_id, "expert_steps": steps,
               "episodes": episodes, "action_noise": action_noise, "device": device,
               "expert_return": expert_return,
               "random_return": random_return, "reference_episodes": reference_episodes}
    write_text_atomic(out_dir / "expert.json", json.dumps(summary, indent=2))
    return summary


def normalised_score(value: float, expert: float, random: float) -> float:
    return 100.0 * (value - random) / (expert - random)
