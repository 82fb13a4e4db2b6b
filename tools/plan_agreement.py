"""Where a trained learner leaves the LNS plan (environment v5, score assignment).

The plan is flown on the first episodes of the learner's seed in an episode set, and at every
state it reaches the learner is asked what it would score (its actions are not flown). Counted
over the steps where an AUV is on its way (its plan has a node among its candidates): how
often the two put the same candidate row first, how often each keeps row 0 (the AUV's current
target, or the nearest open node when it has none), and how often the learner follows the
plan where the plan takes another row, the steps that carry its route's order.

    python tools/plan_agreement.py runs/hard/bc/fleet-seed0-653050e0ecfd [--episodes 5]

The folder is a finished offline learner's (bc, maicql or iql) of a study in environment v5;
its job.json gives the scenario, as the study resolved it, and the seed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

# A learner's stage → the method that flies it.
LEARNER_OF_STAGE = {"bc": "BC", "maicql": "MAICQL", "iql": "IQL"}


def agreement(plan_scores: np.ndarray, learner_scores: np.ndarray) -> dict[str, float]:
    """The counts of the module's docstring from the two policies' candidate scores, each
    [steps, K] over the AUV-steps where the plan has a route node among the candidates (its
    score of a route node is > 0). Shares are NaN where nothing was counted."""
    plan_first, learner_first = plan_scores.argmax(-1), learner_scores.argmax(-1)
    same = plan_first == learner_first
    takes_another = plan_first != 0

    def share(values: np.ndarray) -> float:
        return float(values.mean()) if values.size else float("nan")

    return {"auv_steps": int(plan_first.size), "same_row": share(same),
            "plan_keeps_row_0": share(plan_first == 0),
            "learner_keeps_row_0": share(learner_first == 0),
            "same_where_the_plan_takes_another": share(same[takes_another]),
            "learner_takes_another_where_the_plan_keeps_row_0":
                share(learner_first[~takes_another] != 0)}


def fly_plan_and_ask(folder: Path, episodes: int, episode_set: str) -> dict[str, float]:
    """The plan flown on the learner's episodes, the learner asked at every state."""
    from study.world.config import ConfigError, scenario_from_dict
    from study.world.core import MOTION_SIZE
    from study.world.evaluate import evaluate
    from study.world.registry import get_method
    from study.world.seeding import episode_seeds

    job_file = folder / "job.json"
    try:
        job = json.loads(job_file.read_text(encoding="utf-8"))
        method = LEARNER_OF_STAGE[job["stage"]]
        seed = int(job["seed"])
        scenario = scenario_from_dict(job["scenario"], str(job_file))
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise ConfigError(f"{folder}: not a finished offline learner's folder of a study "
                          f"({type(err).__name__}: {err})") from None
    if scenario.auv.assignment != "scores":
        raise ConfigError(f"{folder}: scenario '{scenario.name}' has auv.assignment = "
                          f"'{scenario.auv.assignment}'; the learners score candidates only "
                          "under 'scores' (environment v5)")
    learner = get_method(method).policy(scenario, seed, {job["stage"]: folder})
    plan = get_method("LNS plan").policy(scenario, seed)
    plan_rows: list[np.ndarray] = []
    learner_rows: list[np.ndarray] = []

    class PlanAskingLearner:
        def on_reset(self, core):
            return plan.on_reset(core)

        def act(self, observations: np.ndarray) -> np.ndarray:
            flown = plan.act(observations)
            asked = learner.act(observations)
            plan_scores, learner_scores = flown[..., MOTION_SIZE:], asked[..., MOTION_SIZE:]
            on_route = plan_scores.max(axis=-1) > 0
            plan_rows.append(plan_scores[on_route])
            learner_rows.append(np.asarray(learner_scores)[on_route])
            return flown

    evaluate(scenario, PlanAskingLearner(), episode_seeds(seed, episodes, episode_set))
    counts = agreement(np.concatenate(plan_rows), np.concatenate(learner_rows))
    return {"scenario": scenario.name, "seed": seed, "learner": method, **counts}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="a finished offline learner's job folder")
    parser.add_argument("--episodes", type=int, default=5, help="episodes flown (default 5)")
    parser.add_argument("--episode-set", choices=("validation", "test"), default="validation")
    args = parser.parse_args(argv)
    if not 1 <= args.episodes <= 1000:
        parser.error(f"--episodes must be in 1..1000, got {args.episodes}")
    from study.world.config import ConfigError

    try:
        found = fly_plan_and_ask(args.folder, args.episodes, args.episode_set)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(json.dumps(found, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
