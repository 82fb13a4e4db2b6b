"""The stage-cost benchmark's arithmetic (``benchmarks/stages.py``) on made-up walls and the
paper preset's real job graph: the fit, the probes' settings, the in-training evaluations, the
longest chain and the totals. No timing is asserted (speed lives in the benchmark)."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks.stages import (
    BF16_STAGES,
    EXTRA_WORK_S,
    PROBES,
    Rate,
    extra_units,
    fit_rate,
    in_training_evaluation_s,
    longest_chain,
    probe_config,
    project,
    table,
)
from study.pipeline import build_jobs, evaluation_cost_group, load_study


def test_two_probes_give_the_rate_and_the_fixed_cost():
    rate = fit_rate((1000, 12.0), (3000, 28.0))  # 8 ms a unit after 4 s of fixed cost
    assert rate.s_per_unit == pytest.approx(0.008)
    assert rate.fixed_s == pytest.approx(4.0)
    assert rate.seconds(100_000) == pytest.approx(804.0)
    # Noise that makes the longer probe quicker is no negative rate.
    assert fit_rate((10, 5.0), (20, 4.0)) == Rate(0.0, 5.0)
    with pytest.raises(ValueError, match="more units"):
        fit_rate((20, 1.0), (20, 2.0))


def test_probes_shrink_budgets_to_one_seed_and_scenario_and_keep_everything_else():
    paper = load_study("paper")
    budgets = {stage: spec[1] for stage, spec in PROBES.items()}
    probe = probe_config(paper, budgets, episodes=1)
    for stage, (setting, units, _) in PROBES.items():
        assert probe.stages[stage][setting] == units
    assert probe.seeds == paper.seeds[:1] and probe.scenarios == paper.scenarios[:1]
    assert probe.episodes == 1
    assert probe.stages["maicql"]["eval_every"] == 0  # one evaluation, at the end
    assert probe.stages["maicql"]["cql_weight"] == paper.stages["maicql"]["cql_weight"]
    assert probe.stages["expert"]["sac"] == paper.stages["expert"]["sac"]
    assert probe.reward == paper.reward and probe.overrides == paper.overrides
    assert "precision" not in probe.stages["maicql"]
    bf16 = probe_config(paper, budgets, episodes=1, precision="bf16")
    assert all(bf16.stages[s]["precision"] == "bf16" for s in BF16_STAGES)
    assert paper.stages["maicql"]["steps"] == 100_000  # the preset itself is left alone


def test_the_large_probe_adds_fewer_units_where_a_unit_is_dear():
    most = PROBES["maicql"][2]
    assert extra_units("maicql", (100, 30.0), quick=False) == most  # 0.3 s a step: all
    assert extra_units("maicql", (100, 10.0), quick=True) == most // 2  # 0.1 s a step
    # 5 s a step (bf16 emulated): about EXTRA_WORK_S of work.
    assert extra_units("maicql", (10, 50.0), quick=False) == int(EXTRA_WORK_S / 5.0)
    # A fixed cost known from the fp32 probes is taken off first: 25 s of the 30 are fixed.
    assert extra_units("maicql", (10, 30.0), quick=False, known_fixed_s=25.0) == int(
        EXTRA_WORK_S / 0.5)
    assert extra_units("maicql", (1, 1e6), quick=False) == 1  # never none


def _rates(jobs) -> dict[str, Rate]:
    return {job.cost_group: Rate(0.01, 2.0) for job in jobs}


def test_offline_learners_pay_for_their_evaluations_every_eval_every_steps(tmp_path: Path):
    jobs = build_jobs(load_study("paper"), tmp_path)
    rates = _rates(jobs)
    maicql = next(j for j in jobs if j.stage == "maicql")
    rates[evaluation_cost_group("MAICQL", maicql.spec["scenario_source"])] = Rate(1.5, 0.0)
    # 100k steps, an evaluation of 10 episodes every 5000: 19 before the last one.
    assert in_training_evaluation_s(maicql, rates) == pytest.approx(19 * 10 * 1.5)
    expert = next(j for j in jobs if j.stage == "expert")
    assert in_training_evaluation_s(expert, rates) == 0.0
    seconds = project(jobs, rates)
    assert seconds[maicql.key] == pytest.approx(2.0 + 100_000 * 0.01 + 19 * 10 * 1.5)
    assert seconds[expert.key] == pytest.approx(2.0 + 400_000 * 0.01)


def test_the_longest_chain_follows_needs(tmp_path: Path):
    jobs = build_jobs(load_study("paper"), tmp_path)
    seconds = {job.key: {"expert": 100.0, "dataset": 10.0, "maicql": 1000.0}.get(job.stage, 1.0)
               for job in jobs}
    # expert → dataset → MAICQL → its evaluation.
    assert longest_chain(jobs, seconds) == pytest.approx(100 + 10 + 1000 + 1)
    text = table(jobs, {"fp32": _rates(jobs), "bf16": {}}, cores=2)
    assert "| expert | 10 | 400000 |" in text and "evaluate LNS plan" in text
    assert "on 2 cores at least" in text and "core-hours" in text
