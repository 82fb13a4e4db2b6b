"""``nox -s bench -- expert``: the MAISAC loop beside plain SB3, and batched collection.

1. Per-agent SAC update steps/s: MAISAC (N = 2 AUVs, one world, one gradient step per agent per
   step, 2×256 networks, batch 256) next to plain Stable-Baselines3 ``SAC.learn`` on the
   single-agent Gymnasium view of the same environment (same networks, batch size, one update
   per environment step), measured alternately in one run. Target: the multi-agent loop costs
   at most 15% more per agent-step.
2. Dataset collection: joint transitions/s of ``rl.dataset.rollout`` on the batched core (64
   worlds at once) next to stepping the PettingZoo ParallelEnv one world at a time with the
   same SAC actors. Target: at least 10×.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from rl.config import ExpertConfig, SACConfig
from rl.maisac import ExpertPolicy, MAISACTrainer
from study.world.config import load_scenario
from study.world.env import parallel_env
from study.world.gym_env import NodeRepairSingleAgentEnv
from study.world.seeding import episode_seeds

SCENARIO = "turbulent"
BATCH = 256


def _maisac(out_dir, learning_starts: int) -> MAISACTrainer:
    config = ExpertConfig(scenario=SCENARIO, steps=10**9, n_worlds=1, checkpoint_every=10**9,
                          sac=SACConfig(learning_starts=learning_starts, batch_size=BATCH))
    return MAISACTrainer(config, out_dir)


def bench_update_rate(quick: bool) -> None:
    import tempfile

    from stable_baselines3 import SAC

    steps = 150 if quick else 600
    rounds = 3 if quick else 5
    with tempfile.TemporaryDirectory() as tmp:
        trainer = _maisac(tmp, learning_starts=BATCH)
        while trainer.steps_done < BATCH + 10:  # fill past learning_starts, first updates
            trainer.step()
        plain = SAC("MlpPolicy", NodeRepairSingleAgentEnv(SCENARIO), learning_starts=BATCH,
                    batch_size=BATCH, policy_kwargs={"net_arch": [256, 256]}, device="cpu",
                    seed=0, verbose=0)
        plain.learn(BATCH + 10)
        n_agents = trainer.n_auvs
        ours, peer = [], []
        for _ in range(rounds):  # alternate so that machine noise hits both alike
            start = time.perf_counter()
            for _ in range(steps):
                trainer.step()
            ours.append(steps / (time.perf_counter() - start))  # updates/s of each agent
            start = time.perf_counter()
            plain.learn(steps, reset_num_timesteps=False)
            peer.append(steps / (time.perf_counter() - start))
    ours_rate, peer_rate = statistics.median(ours), statistics.median(peer)
    # Per agent-step: MAISAC does N agents' updates (and N actor passes) per step.
    cost_ratio = peer_rate / (ours_rate * n_agents)
    print(f"== SAC update steps/s per agent (2×256, batch {BATCH}, 1 world, UTD 1) ==")
    print(f"  MAISAC, N = {n_agents}, per agent        {ours_rate:10.1f}"
          f"   (= {ours_rate * n_agents:.1f} agent-updates/s)")
    print(f"  plain SB3 SAC.learn (single-agent) {peer_rate:10.1f}")
    print(f"  MAISAC time per agent-step / SB3's: {cost_ratio:.3f}   (target <= 1.15: "
          f"{'met' if cost_ratio <= 1.15 else 'NOT met'})")


def bench_collection(quick: bool) -> None:
    import tempfile

    from rl.dataset import rollout

    worlds = 64
    max_steps = 100 if quick else 200
    config = load_scenario(SCENARIO, max_steps=max_steps)
    with tempfile.TemporaryDirectory() as tmp:
        trainer = _maisac(tmp, learning_starts=0)
        policy = ExpertPolicy(trainer.models, deterministic=False)
        seeds = episode_seeds(0, worlds, "train")
        rollout(config, policy, seeds[:2])  # warm-up
        start = time.perf_counter()
        data = rollout(config, policy, seeds)
        batched = int(data["lengths"].sum()) / (time.perf_counter() - start)
        env = parallel_env(config)
        one_at_a_time_episodes = 2 if quick else 4
        transitions = 0
        start = time.perf_counter()
        for seed in seeds[:one_at_a_time_episodes]:
            observations, _ = env.reset(seed=seed)
            while env.agents:
                stacked = np.stack([observations[a] for a in env.possible_agents])[None]
                actions = policy.act(stacked)[0]
                observations, *_ = env.step(
                    {a: actions[j].astype(np.float32) for j, a in enumerate(env.possible_agents)})
                transitions += 1
        single = transitions / (time.perf_counter() - start)
    ratio = batched / single
    print(f"== Dataset collection, joint transitions/s (SAC actors 2×256, {max_steps} steps) ==")
    print(f"  batched core, {worlds} worlds at once       {batched:10.0f}")
    print(f"  ParallelEnv, one world at a time     {single:10.0f}")
    print(f"  ratio {ratio:.1f}x   (target >= 10x: {'met' if ratio >= 10 else 'NOT met'})")


def run(quick: bool = False) -> None:
    bench_update_rate(quick)
    bench_collection(quick)
