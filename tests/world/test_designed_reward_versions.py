"""Each built-in designed reward's version stands for what it computes.

A study keys the jobs that trained with a built-in reward by its name and version
(``study.world.rewards.designed.reward_key``), not by its source text, so that a comment can be
reworded without rerunning them. What a version computes is pinned here instead: every
built-in's rewards on one fixed rollout, summarised and recorded in
``data/designed_reward_versions.json`` under "name version". A change to what a reward
computes fails this test until its version is bumped in ``BUILT_IN_VERSIONS`` and the new
outputs are recorded (``python -m tests.world.test_designed_reward_versions`` prints them)."""

from __future__ import annotations

import json
import sys
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from study.world.config import load_scenario
from study.world.policies import GreedyController
from study.world.rewards.designed import (
    _VERSION_1_KEYS,
    BUILT_IN_VERSIONS,
    DEFAULT_DESIGNED_REWARD,
    get_designed_reward,
    reward_key,
)
from study.world.rewards.sandbox import run_trusted
from study.world.rewards.state import record_rollout

RECORDED = Path(__file__).parent / "data" / "designed_reward_versions.json"


@cache
def _rollout_state() -> dict[str, np.ndarray]:
    """Turbulent water (a current to fight), a short horizon (the deadline knee's last steps),
    the greedy controller at full speed (the speed knees' excess)."""
    config = load_scenario("turbulent", max_steps=150)
    return record_rollout(config, GreedyController(config), [3, 4]).state


def _summary(name: str) -> list[float]:
    """Sum, sum of squares, first, last, largest and smallest reward of the rollout."""
    rewards = np.asarray(run_trusted(get_designed_reward(name).source)(_rollout_state()),
                         dtype=np.float64)
    return [float(rewards.sum()), float((rewards**2).sum()), float(rewards.flat[0]),
            float(rewards.flat[-1]), float(rewards.max()), float(rewards.min())]


def _label(name: str) -> str:
    return f"{name} {BUILT_IN_VERSIONS[name]}"


@pytest.mark.parametrize("name", sorted(BUILT_IN_VERSIONS))
def test_a_built_in_computes_what_its_version_recorded(name):
    recorded = json.loads(RECORDED.read_text(encoding="utf-8"))
    assert _label(name) in recorded, (
        f"no outputs recorded for {_label(name)}: run python -m "
        "tests.world.test_designed_reward_versions and add its line")
    assert _summary(name) == pytest.approx(recorded[_label(name)], rel=1e-9, abs=1e-12), (
        f"{name} computes something else than version {BUILT_IN_VERSIONS[name]} did: bump its "
        "version in BUILT_IN_VERSIONS and record the new outputs")


def test_version_1_keeps_the_keys_the_jobs_had_and_a_new_version_gets_a_new_key(monkeypatch):
    for name in BUILT_IN_VERSIONS:
        if name != DEFAULT_DESIGNED_REWARD:
            assert reward_key(name) == _VERSION_1_KEYS[name]
    monkeypatch.setitem(BUILT_IN_VERSIONS, "net-profit-steps", 2)
    bumped = reward_key("net-profit-steps")
    assert bumped != _VERSION_1_KEYS["net-profit-steps"] and len(bumped) == 64


def test_a_reward_of_the_design_loop_is_keyed_by_its_source(monkeypatch):
    from study.world.rewards import designed

    mine = designed.DesignedReward("a-loop-reward", get_designed_reward("paper").source,
                                   "a copy", "test")
    monkeypatch.setitem(designed._REGISTRY, mine.name, mine)  # gone after the test
    assert reward_key("a-loop-reward") == mine.sha256


if __name__ == "__main__":  # print the outputs of every built-in at its version, to record
    json.dump({_label(name): _summary(name) for name in sorted(BUILT_IN_VERSIONS)}, sys.stdout,
              indent=1)
    print()
