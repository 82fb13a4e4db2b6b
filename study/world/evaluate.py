"""Episodes on the batched core: the one rollout loop, and evaluation of a policy with it.

``run_episodes`` plays one episode per seed, all worlds side by side, and hands every batched
step to a callback (``on_step``); ``evaluate`` is that loop keeping each episode's metrics, and
the offline dataset's recorder (``rl.dataset.rollout``) is that loop writing the arrays.
``relabelled_step`` is the one batched step with a designed reward in place of the built-in
one, shared by this loop and MAISAC's training loop (``rl.maisac``), which keeps its worlds
running (it resets those that end) and so steps the core itself.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import NamedTuple, Protocol

import numpy as np

from study.world.config import ScenarioConfig
from study.world.core import NodeRepairCore, StepOutput
from study.world.exposure import TurbulenceExposure
from study.world.metrics import METRIC_NAMES, episode_metrics
from study.world.policies import Policy


class RewardRelabel(Protocol):
    """A reward that replaces the built-in one (the reward-design loop's candidates):
    ``before_step(core)`` is called just before each batched step, then
    ``__call__(core, out)`` right after it (before any world is reset) returns rewards [B, N]."""

    def before_step(self, core: NodeRepairCore) -> None: ...

    def __call__(self, core: NodeRepairCore, out: StepOutput) -> np.ndarray: ...


def relabelled_step(core: NodeRepairCore, actions: np.ndarray,
                    reward_relabel: RewardRelabel | None) -> StepOutput:
    """``core.step(actions)``, with the rewards of ``reward_relabel`` in place of the built-in
    ones when one is given (the reward terms, metrics and episode returns stay built-in)."""
    if reward_relabel is None:
        return core.step(actions)
    reward_relabel.before_step(core)
    out = core.step(actions)
    rewards = np.asarray(reward_relabel(core, out), dtype=np.float64)
    return out._replace(rewards=rewards.reshape(out.rewards.shape))


class Step(NamedTuple):
    """One batched step of ``run_episodes``, as its ``on_step`` callback sees it."""

    t: int  # the step's index in the episodes (0 for the first)
    core: NodeRepairCore  # after the step
    observations: np.ndarray  # [B, N, D] what the policy saw
    actions: np.ndarray  # [B, N, 2] what it did
    out: StepOutput  # what the step returned (rewards relabelled when asked)
    live: np.ndarray  # worlds whose episode was still running at this step
    ended: np.ndarray  # the worlds among ``live`` whose episode ended at this step


def run_episodes(config: ScenarioConfig, policy: Policy, seeds: Sequence[int],
                 on_step: Callable[[Step], None], *,
                 on_start: Callable[[NodeRepairCore, np.ndarray], None] | None = None,
                 clip_actions: bool = False, max_steps: int | None = None,
                 reward_relabel: RewardRelabel | None = None) -> NodeRepairCore:
    """Run one episode per seed, all at once (one world each), calling ``on_step`` after every
    batched step; returns the core.

    ``on_start(core, observations)`` sees the first observations (after the policy's
    ``on_reset``, which may replace them). Worlds whose episode ended keep stepping until the
    last one ends (``live`` tells which still count), which changes nothing already ended. The
    loop stops when every episode has ended, or after ``max_steps`` steps. ``clip_actions``
    clips the policy's actions to [-1, 1] before the step (and in what ``on_step`` sees).
    """
    core = NodeRepairCore(config, batch_size=len(seeds))
    observations = core.reset(list(seeds))
    on_reset = getattr(policy, "on_reset", None)
    if on_reset is not None:
        replaced = on_reset(core)
        observations = observations if replaced is None else replaced
    if on_start is not None:
        on_start(core, observations)
    running = np.ones(len(seeds), dtype=bool)
    t = 0
    while running.any() and (max_steps is None or t < max_steps):
        actions = policy.act(observations)
        if clip_actions:
            actions = np.clip(actions, -1.0, 1.0)
        out = relabelled_step(core, actions, reward_relabel)
        live = np.flatnonzero(running)
        ended = live[(out.terminated | out.truncated)[live]]
        on_step(Step(t, core, observations, actions, out, live, ended))
        running[ended] = False
        observations = out.observations
        t += 1
    return core


TIMING_FILE = "timing.json"  # an evaluation job's TimedPolicy figures, beside its episodes


class TimedPolicy:
    """``policy`` with a clock on its decisions: the seconds spent in its ``on_reset`` (the
    plan's planning) and ``act`` calls, and the world-steps they decided (one world's step
    decides all its AUVs' actions), so that ``seconds / world_steps`` is its decision time per
    step. Machine-dependent: kept apart from the metrics."""

    def __init__(self, policy: Policy) -> None:
        self.policy = policy
        self.seconds = 0.0
        self.world_steps = 0

    def on_reset(self, core: NodeRepairCore):
        on_reset = getattr(self.policy, "on_reset", None)
        if on_reset is None:
            return None
        start = time.perf_counter()
        replaced = on_reset(core)
        self.seconds += time.perf_counter() - start
        return replaced

    def act(self, observations: np.ndarray) -> np.ndarray:
        start = time.perf_counter()
        actions = self.policy.act(observations)
        self.seconds += time.perf_counter() - start
        self.world_steps += observations.shape[0]
        return actions


def evaluate(
    config: ScenarioConfig, policy: Policy, seeds: Sequence[int], *, exposure: bool = False
) -> list[dict[str, float]]:
    """Run one episode per seed (all at once, one world each) and return each one's metrics
    (``METRIC_NAMES``, then with ``exposure`` the turbulence exposure's ``EXPOSURE_NAMES``,
    then the steps), taken at the step its episode ends. The study's evaluation jobs ask for
    the exposure; the trainers' own evaluations, which only select, do not."""
    results: list[dict[str, float]] = [{} for _ in seeds]
    exposures: list[TurbulenceExposure] = []  # the one accumulator, made once the core is

    def start_exposure(core: NodeRepairCore, observations: np.ndarray) -> None:
        exposures.append(TurbulenceExposure(core))

    def keep_metrics(step: Step) -> None:
        if exposure:
            exposures[0].add(step.core, step.live)
        if step.ended.size:
            metrics = episode_metrics(step.core)
            for w in step.ended:
                results[w] = {name: float(metrics[name][w]) for name in METRIC_NAMES}
                if exposure:
                    results[w] |= exposures[0].of(w)
                results[w]["steps"] = float(metrics["steps"][w])

    run_episodes(config, policy, seeds, keep_metrics,
                 on_start=start_exposure if exposure else None)
    return results


def mean_metrics(episodes: Sequence[dict[str, float]]) -> dict[str, float]:
    return {name: float(np.mean([e[name] for e in episodes])) for name in episodes[0]}
