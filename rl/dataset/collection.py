"""Collecting a dataset of a mixture from a trained MAISAC expert (``MIXTURES``).

The rungs follow D4RL's definitions by measured quality (Fu et al., "D4RL: Datasets for Deep
Data-Driven Reinforcement Learning", 2020): ``medium`` is a policy whose return is about a
third of the expert's. A checkpoint picked by its step count is no such policy here (the
expert a third into its training already repairs everything), so ``medium`` weakens the
final expert instead: each AUV's action is, with probability ε, a uniform random one, and ε
is found by bisection on the reference episodes so that the normalised return
100·(R − R_random)/(R_expert − R_random) lands on ``medium_target`` (40 by default).
``medium-replay`` is what an agent improving from random to that policy would have
recorded: equal shares of episodes at ε falling evenly from 1 to the medium one's.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from rl.checkpoints import CHECKPOINTS
from rl.dataset.replay import replay_episodes
from rl.dataset.rollouts import rollout
from rl.dataset.schema import FORMAT, VERSION, Dataset, DatasetError, pad_and_join
from study.world.config import ScenarioConfig, load_scenario, scenario_to_toml
from study.world.core import action_size
from study.world.evaluate import evaluate, mean_metrics
from study.world.policies import Policy, RandomPolicy
from study.world.seeding import episode_seeds

ArrayOrFloat = TypeVar("ArrayOrFloat", float, np.ndarray)

NOISE_STD = 0.3
MEDIUM_TARGET = 40.0  # the medium policy's normalised return: D4RL's "about a third" and more
MEDIUM_BISECTIONS = 7  # ε to 1/128: a step in ε moves the return by about a point
MEDIUM_REPLAY_LEVELS = 5  # ε = 1, …, ε_medium: the stages of the improving agent
MIXTURES: dict[str, tuple[tuple[str, float], ...]] = {
    "expert": (("expert", 1.0),),
    "expert-deterministic": (("deterministic", 1.0),),
    "noisy": (("noisy", 1.0),),
    "medium": (("medium", 1.0),),
    "random": (("random", 1.0),),
    "replay": (("replay", 1.0),),
    "medium-replay": (("medium-replay", 1.0),),
    "medium-expert": (("medium", 0.5), ("expert", 0.5)),
    # The optimiser as the teacher (environment v5: its decisions are scores in the learners'
    # own action space), alone, with its actions noised (the noisy actions stored, or its
    # clean ones: DART), and half with the expert's.
    "plan": (("plan", 1.0),),
    "plan-noisy": (("plan-noisy", 1.0),),
    "plan-dart": (("plan-dart", 1.0),),
    "plan-expert": (("plan", 0.5), ("expert", 0.5)),
}
MEDIUM_SOURCES = ("medium", "medium-replay")
TEACHER = "LNS plan"  # the registered method the plan mixtures record
MIXTURE_NOTES = {  # for people: what each mixture's episodes are
    "expert": "the trained expert's sampled actions, as SAC explores",
    "expert-deterministic": "the trained expert's deterministic actions, the ones it is "
                            "evaluated with",
    "noisy": f"the deterministic expert plus Gaussian action noise σ = {NOISE_STD}",
    "medium": "the expert weakened by ε-random actions to a calibrated normalised return",
    "random": "uniform random actions",
    "replay": "the expert's own replay buffer, its most recent complete episodes",
    "medium-replay": "ε falling from 1 to the medium policy's, an agent improving up to medium",
    "medium-expert": "half medium, half expert",
    "plan": f"the {TEACHER} method (it re-plans from where the AUVs are after each failure)",
    "plan-noisy": f"the {TEACHER} method's actions plus Gaussian noise σ = {NOISE_STD}",
    "plan-dart": f"the {TEACHER} method's own actions, at the states it reaches with Gaussian "
                 f"noise σ = {NOISE_STD} on what it does (DART)",
    "plan-expert": f"half the {TEACHER} method's, half the expert's",
}


def uses_medium(mixture: str) -> bool:
    """Whether the mixture rolls out the calibrated medium policy (so ``medium_target``
    determines its data)."""
    return any(source in MEDIUM_SOURCES for source, _ in MIXTURES[mixture])


class EpsilonRandomPolicy:
    """``base``'s action, except that each AUV's is replaced, with probability ``epsilon``
    each step, by a uniform random one (its own seeded generator)."""

    def __init__(self, base: Policy, epsilon: float, seed: int) -> None:
        self.base = base
        self.epsilon = epsilon
        self.rng = np.random.default_rng(seed)

    def act(self, observations: np.ndarray) -> np.ndarray:
        actions = np.asarray(self.base.act(observations), dtype=float)
        # Both draws every step, whatever ε: the same seed gives the same random numbers at
        # every ε, so the return falls smoothly as ε grows and the bisection converges.
        replace = self.rng.random(actions.shape[:-1]) < self.epsilon
        random_actions = self.rng.uniform(-1.0, 1.0, size=actions.shape)
        return np.where(replace[..., None], random_actions, actions)


class NoisyPolicy:
    """``base``'s actions plus Gaussian noise of standard deviation ``std``, clipped to the
    action box (its own seeded generator); ``on_reset`` passes through to ``base``.

    With ``clean_labels`` it also keeps ``base``'s own actions of the step in ``labels``, and
    ``rollout`` records those instead of the noisy ones it executed: DART's data (Laskey et
    al., "DART: Noise Injection for Robust Imitation Learning", CoRL 2017), the teacher's
    decisions at the states off its route that a learner's errors lead to."""

    def __init__(self, base: Policy, std: float, seed: int, clean_labels: bool = False) -> None:
        self.base = base
        self.std = std
        self.rng = np.random.default_rng(seed)
        self.clean_labels = clean_labels
        self.labels: np.ndarray | None = None

    def on_reset(self, core):
        on_reset = getattr(self.base, "on_reset", None)
        return None if on_reset is None else on_reset(core)

    def act(self, observations: np.ndarray) -> np.ndarray:
        actions = np.asarray(self.base.act(observations), dtype=float)
        if self.clean_labels:
            self.labels = np.clip(actions, -1.0, 1.0)
        return np.clip(actions + self.rng.normal(0.0, self.std, size=actions.shape), -1.0, 1.0)


def normalised_score(value: ArrayOrFloat, random_return: ArrayOrFloat,
                     expert_return: ArrayOrFloat) -> ArrayOrFloat:
    """100·(R − R_random)/(R_expert − R_random), elementwise: 0 is the random policy, 100 the
    expert (D4RL's normalised score). The one formula: the datasets' and the report's."""
    return 100.0 * (value - random_return) / (expert_return - random_return)


def normalised(value: float, references: dict[str, float]) -> float:
    """``normalised_score`` against a dataset's ``references``; ``DatasetError`` when the two
    references are equal (there is no scale)."""
    if references["expert"] == references["random"]:
        raise DatasetError(f"the expert's and the random policy's reference returns are equal "
                           f"({references['expert']}): no scale to normalise returns with")
    return float(normalised_score(value, references["random"], references["expert"]))


def calibrate_medium(config: ScenarioConfig, models: list, seed: int, seeds: Sequence[int],
                     references: dict[str, float], target: float = MEDIUM_TARGET
                     ) -> tuple[float, float]:
    """The ε whose ε-random expert scores nearest ``target`` normalised on ``seeds``, found
    by bisection (the return falls as ε grows), and that score."""
    from rl.expert import ExpertPolicy

    def score(epsilon: float) -> float:
        policy = EpsilonRandomPolicy(ExpertPolicy(models), epsilon, seed)
        return normalised(mean_metrics(evaluate(config, policy, seeds))["cumulative_reward"],
                          references)

    return bisect_epsilon(score, target)


def bisect_epsilon(score: Callable[[float], float], target: float,
                   steps: int = MEDIUM_BISECTIONS) -> tuple[float, float]:
    """Of the ε ∈ (0, 1) a bisection for ``score(ε) = target`` probes (score falling in ε),
    the one scoring nearest the target, and its score."""
    low, high = 0.0, 1.0  # ε scoring above the target, ε scoring below it
    tried: list[tuple[float, float]] = []
    for _ in range(steps):
        middle = (low + high) / 2
        tried.append((middle, score(middle)))
        if tried[-1][1] > target:
            low = middle
        else:
            high = middle
    return min(tried, key=lambda probe: abs(probe[1] - target))


def collect(expert_dir: Path, episodes: int, mixture: str = "expert", seed: int = 0,
            max_worlds: int = 256, reward_relabel=None, reward_name: str = "built-in",
            medium_target: float = MEDIUM_TARGET) -> Dataset:
    """Roll the expert of a MAISAC run out into a dataset of the named mixture; with
    ``reward_relabel`` the rewards are the designed reward ``reward_name``'s (see rollout).
    ``medium_target``: the normalised return the medium policy is calibrated to."""
    import torch

    from rl.expert import file_sha256

    if mixture not in MIXTURES:
        raise DatasetError(f"unknown mixture '{mixture}' (known: {', '.join(MIXTURES)})")
    run_dir, info, config = read_expert(expert_dir)
    expert_path = run_dir / "expert"
    torch.manual_seed(seed)
    models = _load_models(expert_path)
    seeds_all = episode_seeds(seed, episodes, "train")
    reference_seeds = episode_seeds(seed, min(episodes, 10), "validation")
    references = reference_returns(config, models, seed, reference_seeds)
    medium_epsilon, medium_score = (
        calibrate_medium(config, models, seed, reference_seeds, references, medium_target)
        if uses_medium(mixture) else (float("nan"), float("nan")))
    sources = _Sources(run_dir, config, models, seed, max_worlds, reward_relabel,
                       medium_epsilon, medium_score)
    parts, described = [], []
    for source, seeds in _part_seeds(mixture, seeds_all):
        arrays, note = sources.part(source, seeds)
        parts.extend(arrays)
        described.append(note)
    arrays = pad_and_join(parts)
    metadata = {
        "format": FORMAT,
        "version": VERSION,
        "mixture": mixture,
        "reward": reward_name,
        "parts": described,
        "scenario_name": info["scenario"],
        "scenario_overrides": info["overrides"],
        "scenario_toml": scenario_to_toml(config),
        "n_agents": config.n_auvs,
        "collection_seed": seed,
        "expert_sha256": info["sha256"],
        "expert_steps": info["steps"],
        "reference_returns": {**references,
                              "episode_seeds": reference_seeds,
                              "what": "mean over AUVs of each AUV's undiscounted return"},
        # The data's own quality on the same scale (the paper's reward, from the recorded
        # terms): the rung a dataset is, measured rather than named.
        "normalised_return": data_normalised_return(arrays, references),
        "expert_files_sha256": file_sha256(sorted(expert_path.glob("agent*.zip"))),
    }
    return Dataset(arrays, metadata)


def reference_returns(config: ScenarioConfig, models: list, seed: int,
                      reference_seeds: list[int]) -> dict[str, float]:
    """The mean returns of the deterministic expert and of the random policy on the
    reference episodes: the 100 and the 0 of the normalised score."""
    from rl.expert import ExpertPolicy

    expert_return = mean_metrics(evaluate(config, ExpertPolicy(models), reference_seeds))
    random_return = mean_metrics(evaluate(config, RandomPolicy(seed, action_size(config)),
                                          reference_seeds))
    return {"expert": expert_return["cumulative_reward"],
            "random": random_return["cumulative_reward"]}


def _part_seeds(mixture: str, seeds_all: list[int]) -> list[tuple[str, list[int]]]:
    """Each part of ``mixture`` (its source) with its share of the episodes' seeds, the last
    part taking what rounding left; ``DatasetError`` if a part would have none."""
    episodes, parts, offset = len(seeds_all), [], 0
    for source, share in MIXTURES[mixture]:
        count = episodes - offset if source == MIXTURES[mixture][-1][0] else round(share * episodes)
        seeds = seeds_all[offset:offset + count]
        offset += count
        if not seeds:
            raise DatasetError(f"mixture '{mixture}' needs at least {len(MIXTURES[mixture])} "
                               f"episodes (one per part), got {episodes}")
        parts.append((source, seeds))
    return parts


@dataclass(frozen=True)
class _Sources:
    """What the parts of one collection are recorded from: the expert's run and models, the
    calibrated medium policy, how to roll out."""

    run_dir: Path
    config: ScenarioConfig
    models: list
    seed: int
    max_worlds: int
    reward_relabel: Any
    medium_epsilon: float
    medium_score: float

    def part(self, source: str, seeds: list[int]
             ) -> tuple[list[dict[str, np.ndarray]], dict[str, Any]]:
        """The episodes of one part (``source`` on ``seeds``) and its entry in the metadata's
        ``parts``."""
        from rl.expert import ExpertPolicy

        if source == "replay":
            return self._replay(len(seeds))
        if source == "medium-replay":
            return self._medium_replay(seeds)
        if source == "medium":
            policy = EpsilonRandomPolicy(ExpertPolicy(self.models), self.medium_epsilon,
                                         self.seed)
            note = {"epsilon": self.medium_epsilon, "medium_normalised_return": self.medium_score}
        else:
            policy, note = _source_policy(source, self.models, self.seed, self.config)
        arrays = rollout(self.config, policy, seeds, self.max_worlds, self.reward_relabel)
        return [arrays], {"source": source, "episodes": len(seeds), **note}

    def _replay(self, count: int) -> tuple[list[dict[str, np.ndarray]], dict[str, Any]]:
        """The most recent complete episodes of the expert's replay buffers (its latest
        checkpoint's)."""
        checkpoint = CHECKPOINTS.latest(self.run_dir)
        paths = CHECKPOINTS.buffers(checkpoint) if checkpoint is not None else []
        if len(paths) != self.config.n_auvs:
            raise DatasetError(f"{self.run_dir}: no checkpoint with the replay buffers of its "
                               f"{self.config.n_auvs} AUVs (checkpoints/latest)")
        arrays = replay_episodes(paths, count)
        return [arrays], {"source": "replay", "episodes": int(arrays["lengths"].size),
                          "checkpoint": checkpoint.name}

    def _medium_replay(self, seeds: list[int]
                       ) -> tuple[list[dict[str, np.ndarray]], dict[str, Any]]:
        """Even steps in ε from random to the medium policy, as many as there are episodes up
        to MEDIUM_REPLAY_LEVELS, so the medium level itself is always rolled out."""
        from rl.expert import ExpertPolicy

        levels = np.linspace(1.0, self.medium_epsilon, min(MEDIUM_REPLAY_LEVELS, len(seeds)))
        shares = np.array_split(np.asarray(seeds), levels.size)
        parts = []
        for level, (epsilon, level_seeds) in enumerate(zip(levels, shares, strict=True)):
            policy = EpsilonRandomPolicy(ExpertPolicy(self.models), float(epsilon),
                                         self.seed + level)
            parts.append(rollout(self.config, policy, level_seeds.tolist(), self.max_worlds,
                                 self.reward_relabel))
        return parts, {"source": "medium-replay", "episodes": len(seeds),
                       "epsilons": [float(e) for e in levels],
                       "medium_normalised_return": self.medium_score}


EXPERT_INFO_KEYS = ("scenario", "overrides", "sha256", "steps")


def read_expert(expert_dir: Path) -> tuple[Path, dict[str, Any], ScenarioConfig]:
    """The run folder of a trained MAISAC expert (``expert_dir`` is the run folder or its
    ``expert/`` subfolder), its ``expert.json`` and its scenario; ``DatasetError`` (one line)
    when there is no usable expert there. Reads nothing but ``expert.json``."""
    from study.world.config import ConfigError

    run_dir = Path(expert_dir)
    if run_dir.name == "expert" and not (run_dir / "expert").is_dir():
        run_dir = run_dir.parent
    info_path = run_dir / "expert" / "expert.json"
    if not info_path.is_file():
        raise DatasetError(f"{expert_dir}: no trained expert here (expected expert/expert.json)")
    try:
        info = json.loads(info_path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise DatasetError(f"{info_path}: not valid JSON (truncated or corrupted?)") from None
    missing = [key for key in EXPERT_INFO_KEYS if not isinstance(info, dict) or key not in info]
    if missing or not isinstance(info["overrides"], dict):
        raise DatasetError(f"{info_path}: not a MAISAC expert's expert.json (needs "
                           f"{', '.join(EXPERT_INFO_KEYS)})")
    try:
        config = load_scenario(info["scenario"], **info["overrides"])
    except ConfigError as err:
        raise DatasetError(f"{info_path}: {err}") from None
    return run_dir, info, config


def _load_models(folder: Path) -> list:
    """The SAC models of an expert or checkpoint folder; ``DatasetError`` if they cannot be
    loaded (missing, truncated, corrupted)."""
    from rl.expert import load_models

    try:
        return load_models(folder)
    except Exception as err:  # SB3 and zipfile raise many kinds for a broken model file
        detail = str(err).splitlines()[0] if str(err) else ""
        raise DatasetError(f"{folder}: cannot load the SAC models ({type(err).__name__}: "
                           f"{detail})") from None


def _source_policy(source: str, models: list, seed: int, config: ScenarioConfig):
    from rl.expert import ExpertPolicy

    if source == "expert":
        return ExpertPolicy(models, deterministic=False), {}
    if source == "deterministic":  # the actions the expert is evaluated with
        return ExpertPolicy(models, deterministic=True), {}
    if source == "noisy":
        return ExpertPolicy(models, deterministic=True, noise_std=NOISE_STD, seed=seed), {
            "noise_std": NOISE_STD}
    if source == "random":
        return RandomPolicy(seed, action_size(config)), {}
    if source in ("plan", "plan-noisy", "plan-dart"):
        # Through the registry: the solvers register the method, rl does not import them.
        from study.world.registry import get_method

        teacher = get_method(TEACHER).policy(config, seed)
        if source == "plan":
            return teacher, {"teacher": TEACHER}
        note = {"teacher": TEACHER, "noise_std": NOISE_STD}
        if source == "plan-noisy":
            return NoisyPolicy(teacher, NOISE_STD, seed), note
        return NoisyPolicy(teacher, NOISE_STD, seed, clean_labels=True), {
            **note, "recorded_actions": "the teacher's own (DART)"}
    raise DatasetError(f"unknown source '{source}'")


def data_normalised_return(arrays: dict[str, np.ndarray], references: dict[str, float]
                           ) -> float | None:
    """The dataset's mean return per AUV under the paper's reward (the sum of its recorded
    reward terms, Eqs. 15-19), normalised; None where the terms are unknown (replay)."""
    from rl.dataset.schema import TERM_KEYS

    terms = np.stack([arrays[key] for key in TERM_KEYS]).astype(np.float64)
    valid = np.arange(terms.shape[2])[None, :] < arrays["lengths"][:, None]  # [E, T]
    if np.isnan(terms[:, valid]).any():
        return None
    returns = np.where(valid[None, :, :, None], terms, 0.0).sum(axis=(0, 2))  # [E, N]
    return normalised(float(returns.mean()), references)
