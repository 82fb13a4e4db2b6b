"""The command line, run as a real process: smoke runs and bad input."""

import csv
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "study", *args], capture_output=True, text=True, timeout=300,
        cwd=cwd or ROOT,
    )


def test_run_smoke_writes_metrics_and_config(tmp_path):
    out = tmp_path / "run"
    result = cli("run", "--scenario", "turbulent", "--set", "max_steps=50", "--episodes", "2",
                 "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "repair_rate" in result.stdout
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["scenario"] == "turbulent" and len(metrics["episodes"]) == 2
    assert "max_steps = 50" in (out / "scenario.toml").read_text()


def test_study_smoke_preset_runs_end_to_end(tmp_path):
    """The smoke preset through the CLI on the default process pool: every stage, every
    method, both scenarios, the report and the recordings."""
    result = cli("study", "--preset", "smoke", "--runs", str(tmp_path / "runs"),
                 "--out", str(tmp_path / "reports"), "--quiet")
    assert result.returncode == 0, result.stderr
    folder = tmp_path / "reports" / "smoke"
    with (folder / "results.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert list(rows[0]) == ["method", "scenario", "mixture", "seed", "cumulative_reward",
                             "repair_rate", "energy_kj", "collisions", "net_profit",
                             "normalised_score", "episodes"]
    methods = {"MAICQL", "MAISAC", "BC", "IQL", "GAIL", "LNS plan", "greedy controller",
               "greedy controller (tuned)", "random", "bound"}
    assert len(rows) == len(methods) * 2  # methods × scenarios × the one seed
    assert {r["method"] for r in rows} == methods
    for row in rows:
        if row["method"] == "bound":  # the bound has a net profit and nothing else
            assert row["repair_rate"] == "nan" and float(row["net_profit"]) > 0
    report = (folder / "report.md").read_text()
    assert "### Scenario `turbulent`" in report and "Table I" in report
    assert (folder / "study.toml").exists() and (folder / "scenarios" / "calm.toml").exists()
    assert len(list((folder / "recordings").glob("*.rrd"))) == 9 * 2  # every policy × scenario
    assert not list(tmp_path.rglob("*.tmp"))


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        ("n_auvs = 17\n", "broken.toml: n_auvs = 17"),
        ("[nodes]\nrepair_radius_m = -3\n", "nodes.repair_radius_m = -3"),
        ("[energy]\nwatts = 3\n", "unknown key 'energy.watts'"),
        ("n_auvs = = 2\n", "broken.toml: invalid TOML"),
    ],
)
def test_bad_scenario_file_is_one_line_exit_2_and_writes_nothing(tmp_path, content, expected):
    broken = tmp_path / "broken.toml"
    broken.write_text(content)
    out = tmp_path / "out"
    result = cli("run", "--scenario", str(broken), "--out", str(out))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert expected in lines[0]
    assert "Traceback" not in result.stderr
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (("run", "--set", "n_nodes=0"), "n_nodes = 0"),
        (("run", "--set", "n_auvs"), "must look like key=value"),
        (("run", "--method", "telepathy"), "unknown method 'telepathy'"),
        (("run", "--scenario", "stormy"), "unknown scenario 'stormy'"),
        (("study", "--seeds", "a,b"), "--seeds must be comma-separated integers"),
        (("study", "--methods", "random,oracle"), "unknown method 'oracle'"),
        (("study", "--scenarios", "calm,missing.toml"), "missing.toml: no such scenario file"),
        (("study", "--name", "../escape"), "name = '../escape'"),
    ],
)
def test_bad_arguments_are_one_line_exit_2(tmp_path, args, expected):
    result = cli(*args, "--out", str(tmp_path / "out"))
    assert result.returncode == 2, result.stdout
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert expected in lines[0]
    assert not (tmp_path / "out").exists()


def test_scenario_command_prints_the_resolved_config():
    result = cli("scenario", "--scenario", "turbulent", "--set", "n_auvs=3")
    assert result.returncode == 0
    assert "n_auvs = 3" in result.stdout
    assert len(tomllib.loads(result.stdout)["current"]["vortices"]) == 4
