"""The reports' exact-allocator rows: a scripted rule evaluated with the exact assignment of
Eqs. 12-13 in place of the greedy allocator (MethodSpec.scenario_overrides), timed per step."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from study.pipeline import build_jobs, load_study
from study.pipeline.jobs import EvaluationContext
from study.pipeline.running import evaluate_method
from study.world.config import load_scenario
from study.world.evaluate import TIMING_FILE, evaluate
from study.world.metrics import METRIC_NAMES
from study.world.policies import GreedyController
from study.world.registry import get_method
from study.world.seeding import episode_seeds

TWIN = "greedy controller (exact allocator)"


def test_the_twin_is_the_rule_in_the_scenario_with_the_exact_allocator():
    calm = load_scenario("calm")
    assert calm.allocator == "greedy"
    assert get_method(TWIN).evaluation_scenario(calm) == load_scenario("calm", allocator="exact")
    assert get_method("greedy controller").evaluation_scenario(calm) is calm
    nearest = get_method("nearest-node controller (exact allocator)")
    assert nearest.evaluation_scenario(calm).allocator == "exact"


def test_the_override_is_in_the_job_key_and_only_in_the_twins(tmp_path):
    config = load_study(None, name="twins", scenarios=("calm",), seeds=(0,), episodes=1,
                        methods=("greedy controller", TWIN))
    specs = {job.label.split(" / ")[0]: job.spec for job in build_jobs(config, tmp_path)
             if job.stage == "evaluate"}
    assert specs[f"evaluate {TWIN}"]["scenario_overrides"] == {"allocator": "exact"}
    assert "scenario_overrides" not in specs["evaluate greedy controller"]


def test_the_evaluation_flies_the_exact_allocator_and_times_the_simulator(tmp_path):
    calm = load_scenario("calm")
    context = EvaluationContext(TWIN, calm, 0, 3, 0, "validation", {}, tmp_path)
    evaluate_method(context)
    written = pd.read_csv(tmp_path / "episodes.csv")
    seeds = episode_seeds(0, 3, "validation")
    exact = evaluate(load_scenario("calm", allocator="exact"), GreedyController(calm), seeds)
    greedy = evaluate(calm, GreedyController(calm), seeds)
    for metric in METRIC_NAMES:
        # the CSV keeps 6 significant digits
        assert written[metric].tolist() == pytest.approx([e[metric] for e in exact],
                                                         rel=1e-5), metric
    # The check means something: on these episodes the two allocators part ways.
    assert [e["net_profit"] for e in exact] != [e["net_profit"] for e in greedy]
    timing = json.loads((tmp_path / TIMING_FILE).read_text())
    assert timing["world_steps"] == 3 * calm.max_steps
    assert timing["environment_s"] > 0.0 and timing["decision_s"] > 0.0
