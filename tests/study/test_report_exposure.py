"""The report's turbulence-exposure section (study/report/exposure.py), on episodes made up so
that each figure is known."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from study.document import Bullets, Heading, Table
from study.report.exposure import exposure_section, scenarios_with_vortices
from study.report.inputs import ReportInputs
from study.results import StudyResults
from study.study_runs import StudyRuns
from study.world.config import load_scenario, scenario_to_toml

CONTROLLER = "greedy controller (tuned)"


def _report(shares: dict[str, list[list[float]]], scenarios=("calm", "turbulent")) -> ReportInputs:
    """Each method's share per [seed][episode], the same in every scenario; the current met is
    ten times the share, the energy 1 kJ."""
    rows = [{"method": method, "scenario": scenario, "mixture": "", "seed": seed,
             "episode": episode, "episode_seed": 100 * seed + episode,
             "vortex_step_share": value, "current_speed_mps": 10 * value, "energy_kj": 1.0}
            for scenario in scenarios for method, table in shares.items()
            for seed, values in enumerate(table) for episode, value in enumerate(values)]
    config = {"name": "made-up", "scenarios": list(scenarios), "methods": list(shares)}
    results = StudyResults(Path("."), config, pd.DataFrame(rows), pd.DataFrame())
    toml = {s: scenario_to_toml(load_scenario(s)) for s in scenarios}
    return ReportInputs(StudyRuns(results, toml, "", {}, {}, "", []), {}, Path("."))


def test_only_the_scenarios_with_vortices_get_a_table():
    report = _report({CONTROLLER: [[0.3, 0.3]]}, scenarios=("calm", "turbulent", "rush"))
    assert scenarios_with_vortices(report) == ["turbulent"]
    headings = [b.text for b in exposure_section(report) if isinstance(b, Heading)]
    assert headings == ["Turbulence exposure: around the vortices or through them",
                        "Scenario `turbulent`"]
    assert exposure_section(_report({CONTROLLER: [[0.3, 0.3]]}, scenarios=("calm",))) == []


def test_each_method_is_set_against_the_controller_on_the_same_episodes():
    shares = {"MAISAC": [[0.1, 0.1], [0.1, 0.1]],  # 0.2 fewer on every episode
              "BC": [[0.3, 0.3], [0.3, 0.3]],  # the controller's
              "GAIL": [[0.5, 0.5], [0.6, 0.6]],  # more
              CONTROLLER: [[0.3, 0.3], [0.3, 0.3]],
              "bound": [[np.nan, np.nan], [np.nan, np.nan]]}  # no trajectory: no row
    blocks = exposure_section(_report(shares, scenarios=("turbulent",)))
    (table,) = [b for b in blocks if isinstance(b, Table)]
    assert table.header[3] == f"Δ share against the {CONTROLLER} [95%]"
    assert [row[0] for row in table.rows] == ["MAISAC", "BC", "GAIL", CONTROLLER]
    cells = {row[0]: row for row in table.rows}
    assert cells["MAISAC"][1:4] == ("0.100 [0.100, 0.100]", "1.00 [1.00, 1.00]",
                                     "-0.200 [-0.200, -0.200]")
    assert cells["BC"][3] == "+0.000 [+0.000, +0.000]"
    assert cells[CONTROLLER][3] == "–"
    (bullets,) = [b for b in blocks if isinstance(b, Bullets)]
    assert bullets.items == (
        f"`turbulent`, steps near a vortex against the {CONTROLLER}'s straight lines (Δ "
        "share): fewer: MAISAC (-0.200); as many: BC (+0.000); more: GAIL (+0.250).",)


def test_a_report_from_before_the_exposure_loads_with_the_exposure_unknown(tmp_path):
    from study.results import EPISODE_FRAME_COLUMNS, ResultsError, load_results
    from study.world.exposure import EXPOSURE_NAMES

    row = {c: 1 for c in EPISODE_FRAME_COLUMNS if c not in EXPOSURE_NAMES}
    row |= {"method": "MAISAC", "scenario": "turbulent", "mixture": ""}
    pd.DataFrame([row]).to_csv(tmp_path / "episodes.csv", index=False)
    episodes = load_results(tmp_path).episodes
    assert list(episodes.columns) == list(EPISODE_FRAME_COLUMNS)
    assert episodes[list(EXPOSURE_NAMES)].isna().all().all()
    assert episodes.loc[0, "net_profit"] == 1.0
    # Any other column missing is still refused by name.
    pd.DataFrame([{k: v for k, v in row.items() if k != "energy_kj"}]).to_csv(
        tmp_path / "episodes.csv", index=False)
    with pytest.raises(ResultsError) as refused:
        load_results(tmp_path)
    assert str(refused.value) == f"{tmp_path}: episodes have no 'energy_kj' column"
