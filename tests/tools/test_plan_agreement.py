"""tools/plan_agreement.py: its counts on scores worked by hand, and its refusals."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from study.world.config import load_scenario, scenario_key_dict

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("plan_agreement",
                                               ROOT / "tools" / "plan_agreement.py")
plan_agreement = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(plan_agreement)


def test_the_counts_on_scores_worked_by_hand():
    # Five AUV-steps, 3 candidate rows. The plan: row 0, 0, 2, 1, 0; the learner: 0, 1, 2, 0, 0.
    plan = np.array([[0.9, 0.1, 0.2], [0.8, -0.5, -0.6], [0.1, 0.2, 0.9], [0.3, 0.7, -1.0],
                     [1.0, 0.0, 0.0]])
    learner = np.array([[0.5, 0.1, 0.0], [0.0, 0.4, 0.1], [0.0, 0.0, 0.2], [0.6, 0.5, 0.0],
                        [0.9, -0.9, 0.8]])
    counts = plan_agreement.agreement(plan, learner)
    assert counts == {"auv_steps": 5, "same_row": 3 / 5, "plan_keeps_row_0": 3 / 5,
                      "learner_keeps_row_0": 3 / 5,
                      "same_where_the_plan_takes_another": 1 / 2,
                      "learner_takes_another_where_the_plan_keeps_row_0": 1 / 3}


def test_nothing_counted_gives_nan_shares():
    counts = plan_agreement.agreement(np.zeros((0, 4)), np.zeros((0, 4)))
    assert counts["auv_steps"] == 0 and math.isnan(counts["same_row"])


def _job_folder(tmp_path: Path, job: dict) -> Path:
    folder = tmp_path / "bc" / "calm-seed0-0123456789ab"
    folder.mkdir(parents=True)
    (folder / "job.json").write_text(json.dumps(job), encoding="utf-8")
    return folder


def test_a_folder_without_a_learners_job_is_refused_in_one_line(tmp_path, capsys):
    assert plan_agreement.main([str(tmp_path)]) == 2
    error = capsys.readouterr().err
    assert error.startswith(f"error: {tmp_path}: not a finished offline learner's folder")
    assert error.count("\n") == 1
    folder = _job_folder(tmp_path, {"stage": "expert", "seed": 0, "scenario": {}})
    assert plan_agreement.main([str(folder)]) == 2
    assert "not a finished offline learner's folder" in capsys.readouterr().err


def test_a_learner_of_the_allocator_mode_is_refused(tmp_path, capsys):
    calm = scenario_key_dict(load_scenario("calm"))
    folder = _job_folder(tmp_path, {"stage": "bc", "seed": 0, "scenario": calm})
    assert plan_agreement.main([str(folder)]) == 2
    assert "auv.assignment = 'allocator'" in capsys.readouterr().err


def test_a_bad_episode_count_is_refused(tmp_path):
    with pytest.raises(SystemExit) as exited:
        plan_agreement.main([str(tmp_path), "--episodes", "0"])
    assert exited.value.code == 2
