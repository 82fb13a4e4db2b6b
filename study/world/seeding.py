"""Every random stream of the project, derived from a run's seed in one place.

A run (a study job, a ``python -m rl`` command) has one seed. Each consumer of randomness
below gets its own stream from it, under a name, so two streams never share numbers by
accident and a reader can see where each random number comes from. Episodes come in three
disjoint sets (train, validation, test: below), so that nothing is chosen on, or learnt from,
the episodes a report publishes.

Streams of NumPy generators take a list ``[seed, TAG]`` (NumPy hashes it into an independent
stream); the integer seeds that other libraries take (SB3, torch, Gymnasium's ``reset``) are
arithmetic on the run's seed with a stride that keeps consumers apart.
"""

from __future__ import annotations

import numpy as np

from study.world.config import MAX_AUVS

# ------------------------------------------------------------------ episodes of the world
#
# Three disjoint sets of episodes (the evaluation protocol, docs/design.md):
#
#   train       what the learners see: MAISAC's and GAIL's training episodes, the datasets
#   validation  everything that chooses something: the trainers' own evaluations, the
#               dataset's reference returns, the tuning of the scripted baselines, the
#               reward-design probe, the experiment log's comparisons of settings
#   test        the report's numbers, and nothing else
#
# An episode seed's residue modulo 3 names its set, so no seed of one set can be drawn in
# another, whatever the run seed or the number of episodes (tests/world/test_seeding.py).

EPISODE_SETS = ("train", "validation", "test")
_SET_INDEX = {name: index for index, name in enumerate(EPISODE_SETS)}
_EPISODE_SEED_LIMIT = 2**31 - 1  # the episode seeds fit an int32 (SB3, Gymnasium)
_SEEDS_PER_SET = _EPISODE_SEED_LIMIT // len(EPISODE_SETS)
EVALUATION_TAG = 0x6E72  # the hashed streams of the validation and test episodes


def _check_set(episode_set: str) -> int:
    try:
        return _SET_INDEX[episode_set]
    except KeyError:
        raise ValueError(f"unknown episode set {episode_set!r} (known: "
                         f"{', '.join(EPISODE_SETS)})") from None


def in_set(value: int, episode_set: str) -> int:
    """The episode seed number ``value`` (any non-negative integer) of ``episode_set``."""
    return len(EPISODE_SETS) * (int(value) % _SEEDS_PER_SET) + _check_set(episode_set)


def episode_set_of(episode_seed: int) -> str:
    """Which set an episode seed belongs to."""
    return EPISODE_SETS[int(episode_seed) % len(EPISODE_SETS)]


def episode_seeds(seed: int, episodes: int, episode_set: str) -> list[int]:
    """The first ``episodes`` episodes of run seed ``seed`` in ``episode_set``: the same for
    every method, and a prefix of any longer list (10 validation episodes are the first 10 of
    200)."""
    index = _check_set(episode_set)
    children = np.random.SeedSequence([seed, EVALUATION_TAG, index]).spawn(episodes)
    return [in_set(child.generate_state(1)[0], episode_set) for child in children]


def training_episode_stream(seed: int) -> np.random.Generator:
    """The source of a trainer's training episodes (``training_episodes``)."""
    return np.random.default_rng([seed, 0x5EED])


def training_episodes(stream: np.random.Generator, count: int) -> list[int]:
    """``count`` more training-set episode seeds from a ``training_episode_stream``."""
    return [in_set(s, "train") for s in stream.integers(0, _SEEDS_PER_SET, size=count)]


def warmup_action_stream(seed: int) -> np.random.Generator:
    """MAISAC's random warm-up actions and the noise of its greedy warm-up."""
    return np.random.default_rng([seed, 0xAC7])


def probe_episode_seeds(seed: int, episodes: int) -> tuple[list[int], list[int]]:
    """The reward-design probe's episodes of the greedy controller and of the random policy
    (the probe helps choose a reward: validation episodes)."""
    both = episode_seeds(seed, 2 * episodes, "validation")
    return both[:episodes], both[episodes:]


# ------------------------------------------------------------------ learners' networks

# AUV j of a run with seed s: s * 1000 + j; GAIL's discriminator of AUV j: s * 1000 + 500 + j.
# Apart while j < 500, far above the largest fleet (MAX_AUVS; an index beyond it is refused).
AGENT_STRIDE = 1000
DISCRIMINATOR_OFFSET = 500


def _check_agent(agent: int) -> int:
    if not 0 <= agent < MAX_AUVS:
        raise ValueError(f"AUV index {agent}: a world has at most MAX_AUVS = {MAX_AUVS} AUVs "
                         f"(0 to {MAX_AUVS - 1})")
    return agent


def agent_seed(seed: int, agent: int) -> int:
    """The seed of AUV ``agent``'s networks (SB3's SAC, the offline learners)."""
    return seed * AGENT_STRIDE + _check_agent(agent)


def discriminator_seed(seed: int, agent: int) -> int:
    """The seed of GAIL's discriminator of AUV ``agent``."""
    return seed * AGENT_STRIDE + DISCRIMINATOR_OFFSET + _check_agent(agent)


def offline_batch_seed(seed: int) -> int:
    """The torch generator that draws the offline learners' minibatches."""
    return seed + 7


def discriminator_batch_seed(seed: int) -> int:
    """The torch generator that draws GAIL's discriminator minibatches."""
    return seed + 11


# ------------------------------------------------------------------ classic-control checks


def gym_expert_episode_seed(seed: int, episode: int) -> int:
    """``reset`` seed of episode ``episode`` of a Gymnasium expert's dataset."""
    return 10_000 + seed * AGENT_STRIDE + episode


def gym_expert_noise_stream(seed: int) -> np.random.Generator:
    """The Gaussian action noise of a Gymnasium expert's dataset."""
    return np.random.default_rng([seed, 0x4015E])


def gym_evaluation_episode_seed(seed: int, episode: int) -> int:
    """``reset`` seed of an offline learner's evaluation episode in a Gymnasium task."""
    return seed * 100_003 + episode


# ------------------------------------------------------------------ solvers

SOLVER_WORKER_STRIDE = 1000  # worker w of an LNS run with seed s draws from s * 1000 + w


def solver_worker_seed(seed: int, worker: int) -> int:
    return seed * SOLVER_WORKER_STRIDE + worker
