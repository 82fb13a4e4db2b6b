"""The evaluation's clock on a policy's decisions (the report's costs file)."""

import numpy as np

from study.world.config import load_scenario
from study.world.evaluate import TimedPolicy, evaluate


def test_the_timed_policy_counts_every_decided_world_step_and_passes_on_reset_through():
    class Recorder:
        def __init__(self) -> None:
            self.resets = 0

        def on_reset(self, core):
            self.resets += 1

        def act(self, observations):
            return np.zeros((*observations.shape[:2], 2))

    config = load_scenario("calm", max_steps=7)
    inner = Recorder()
    timed = TimedPolicy(inner)
    evaluate(config, timed, [1, 2, 3])
    assert inner.resets == 1
    assert timed.world_steps == 3 * 7  # three worlds decided at each of the 7 steps
    assert timed.seconds > 0.0
