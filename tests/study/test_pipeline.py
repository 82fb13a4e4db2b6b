"""The study pipeline: job graph, config hashing, skipping, resuming, failures, executors,
and the report it writes from the runs alone."""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from study.cli import main
from study.pipeline import StudyError, build_jobs, load_study, run_study
from study.report import RESULT_COLUMNS
from study.results import ResultsError
from study.world import registry
from study.world.config import ConfigError

TINY_STAGES = {
    "expert": {"steps": 120, "n_worlds": 2, "eval_episodes": 1, "checkpoint_every": 60,
               "sac": {"learning_starts": 40, "batch_size": 16, "hidden": [16],
                       "buffer_size": 1000}},
    "dataset": {"episodes": 2},
    "maicql": {"steps": 6, "batch_size": 16, "hidden": [16], "eval_every": 3,
               "eval_episodes": 1, "n_action_samples": 2},
    "bc": {"steps": 6, "batch_size": 16, "hidden": [16], "eval_episodes": 1},
}


def tiny_study(name: str = "tiny", **fields):
    settings = {"name": name, "scenarios": ("calm",), "seeds": (0,), "episodes": 2,
                "methods": ("MAICQL", "MAISAC", "BC", "LNS plan", "greedy controller",
                            "random", "bound"),
                "overrides": {"max_steps": 30}, "stages": TINY_STAGES, **fields}
    return load_study(None, **settings)


def done_times(runs: Path) -> dict[str, float]:
    return {p.parent.name: p.stat().st_mtime_ns for p in runs.rglob("done.json")}


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """One tiny study run to the end with the in-process executor."""
    root = tmp_path_factory.mktemp("study")
    config = tiny_study()
    out = run_study(config, root / "runs", root / "reports", executor="serial", progress=False)
    return config, root, out


# ------------------------------------------------------------------ config


def test_presets_load_and_validate():
    from study.pipeline import STUDY_PRESETS

    for preset in (p for p in STUDY_PRESETS if p != "ladder"):  # the ladder's methods: below
        config = load_study(preset)
        assert config.name == preset
        assert set(config.methods) >= {"MAICQL", "MAISAC", "BC", "IQL", "GAIL", "LNS plan",
                                       "greedy controller", "random", "bound"}
    assert len(load_study("quick").seeds) >= 3 and load_study("quick").episodes >= 10
    assert len(load_study("paper").seeds) >= 5 and load_study("paper").episodes >= 10
    ladder = load_study("ladder")
    from rl.dataset import MIXTURES

    # Every mixture but the deterministic expert's (the quick study's data, which came after
    # the ladder's committed report; it is the `expert` rung without SAC's sampling) and the
    # plan's (a teacher of environment v5, where the scores pick the targets).
    assert set(MIXTURES) - set(ladder.mixtures) == {"expert-deterministic", "plan",
                                                    "plan-noisy", "plan-dart",
                                                    "plan-expert"}
    assert len(ladder.seeds) >= 3
    assert {"MAICQL", "BC", "IQL"} <= set(ladder.methods)
    assert set(ladder.scenarios) == {"calm", "turbulent"}


def test_the_hard_preset_is_the_quick_one_on_the_hard_scenarios_with_the_learned_assignment():
    hard, quick = load_study("hard"), load_study("quick")
    assert hard.name == "hard" and hard.scenarios == ("rush", "fleet")
    # Environment v5 (the AUVs' scores pick the targets, the nearest nodes their candidates),
    # the plan's decisions as the offline data, Eq. 10 as the training reward; every other
    # learner setting is the quick preset's.
    assert hard.reward == "net-profit-steps"
    assert hard.overrides == {**quick.overrides, "auv.assignment": "scores",
                              "auv.candidates_by": "distance"}
    assert hard.stages["dataset"] == {**quick.stages["dataset"], "mixture": "plan"}
    assert ({k: v for k, v in hard.stages.items() if k != "dataset"}
            == {k: v for k, v in quick.stages.items() if k != "dataset"})
    assert set(hard.methods) == {*quick.methods, "nearest-node controller",
                                 "nearest-node controller (exact allocator)"}
    different = {"name", "scenarios", "reward", "overrides", "stages", "methods"}
    assert ({k: v for k, v in hard.model_dump().items() if k not in different}
            == {k: v for k, v in quick.model_dump().items() if k not in different})


def test_a_base_lays_the_preset_under_the_file_table_by_table(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('base = "quick"\nname = "mine"\nseeds = [4]\n'
                    '[stages.maicql]\nsteps = 7\n')
    mine, quick = load_study(path), load_study("quick")
    assert mine.name == "mine" and mine.seeds == (4,)
    assert mine.stages["maicql"]["steps"] == 7
    # The rest of the stage's table, and every other stage, come from the base.
    assert ({k: v for k, v in mine.stages["maicql"].items() if k != "steps"}
            == {k: v for k, v in quick.stages["maicql"].items() if k != "steps"})
    assert mine.stages["expert"] == quick.stages["expert"] and mine.reward == quick.reward


def test_a_ladder_replaces_its_bases_one_dataset_mixture(tmp_path):
    """quick names one mixture; a study on it with ``mixtures`` runs those instead (naming
    both in one file stays an error)."""
    assert load_study("quick").stages["dataset"]["mixture"] == "expert-deterministic"
    path = tmp_path / "rungs.toml"
    path.write_text('base = "quick"\nname = "rungs"\nmixtures = ["random", "expert"]\n')
    rungs = load_study(path)
    assert rungs.mixtures == ("random", "expert") and "mixture" not in rungs.stages["dataset"]
    assert rungs.stages["dataset"]["episodes"] == load_study("quick").stages["dataset"]["episodes"]
    path.write_text('name = "both"\nmixtures = ["random"]\n[stages.dataset]\nmixture = "noisy"\n')
    with pytest.raises(ConfigError, match="mixtures both set"):
        load_study(path)


def test_a_based_study_may_take_its_name_from_the_command_line(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('base = "quick"\nseeds = [4]\n')
    assert load_study(path, name="mine").name == "mine"


@pytest.mark.parametrize(("text", "message"), [
    ('base = "nonsense"\nname = "x"\n', "must name a study preset"),
    ('base = 3\nname = "x"\n', "must name a study preset"),
    ('base = "quick"\n', "must set its own name"),
])
def test_a_bad_base_is_one_line(tmp_path, text, message):
    path = tmp_path / "mine.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_study(path)


@pytest.mark.parametrize(("fields", "message"), [
    ({"methods": ("MAICQL", "nonsense")}, "unknown method 'nonsense'"),
    ({"stages": {"expert": {"stepz": 3}}}, "stepz"),
    ({"stages": {"dataset": {"medium_target": 100}}}, "medium_target: must be a number "
     "between 0 and 100"),
    ({"stages": {"maicql": {"precision": "fp8"}}}, "precision"),
    ({"stages": {"maicql": {"cql_weight": -1.0}}}, "cql_weight must be a finite number >= 0"),
    ({"stages": {"maicql": {"actor_lr": 0}}}, "actor_lr must be a finite number > 0"),
    ({"stages": {"maicql": {"cql_weight": math.inf}}}, "cql_weight must be a finite number"),
    ({"stages": {"maicql": {"cql_target_gap": math.nan}}}, "cql_target_gap must be a finite"),
    ({"stages": {"dataset": {"mixture": "golden"}}}, "mixture"),
    ({"stages": {"teleport": {}}}, "teleport"),
    ({"stages": {"expert": {"seed": 3}}}, "set by the study"),
    ({"stages": {"expert": {"device": "gpu"}}}, "stages.expert: device = 'gpu': must be auto, "
     "cpu, cuda or cuda:K"),
    ({"stages": {"gail": {"device": "cuda:99"}}}, "stages.gail.device cuda:99: torch sees"),
    ({"stages": {"maicql": {"device": "cuda:x"}}}, "stages.maicql.device must be auto, cpu, "
     "cuda or cuda:K"),
    ({"stages": {"iql": {"device": "cuda:99"}}}, "stages.iql.device cuda:99: torch sees"),
    ({"overrides": {"n_auvs": 17}}, "n_auvs"),
    ({"episodes": 0}, "episodes"),
    ({"recorded_episodes": 5, "episodes": 2}, "recorded_episodes"),
    ({"overrides": {"n_auvs": -1}}, "n_auvs"),
    ({"mixtures": ("expert", "golden")}, "unknown mixture 'golden'"),
    ({"mixtures": ("expert", "expert")}, "a mixture is named twice"),
    ({"mixtures": ("expert",), "stages": {**TINY_STAGES, "dataset": {"mixture": "random"}}},
     "both set"),
])
def test_invalid_study_fails_before_work_with_one_line(fields, message):
    with pytest.raises(ConfigError, match=message) as err:
        tiny_study(**fields)
    assert "\n" not in str(err.value)


def test_cli_rejects_a_bad_study_with_status_2_and_writes_nothing(tmp_path, capsys):
    runs = tmp_path / "runs"
    status = main(["study", "--preset", "smoke", "--methods", "MAICQL,bogus", "--runs",
                   str(runs), "--out", str(tmp_path / "reports")])
    err = capsys.readouterr().err.strip()
    assert status == 2 and err.startswith("error:") and "bogus" in err and "\n" not in err
    assert not runs.exists()


def test_cli_rejects_an_unknown_executor(tmp_path, capsys):
    status = main(["study", "--preset", "smoke", "--methods", "random", "--executor", "slurm",
                   "--runs", str(tmp_path / "r"), "--out", str(tmp_path / "o")])
    assert status == 2 and "--executor" in capsys.readouterr().err


# ------------------------------------------------------------------ the job graph


def test_graph_has_one_job_per_stage_and_method_and_upstream_first(tmp_path):
    config = tiny_study(seeds=(0, 1))
    jobs = build_jobs(config, tmp_path)
    stages = [j.stage for j in jobs]
    assert stages.count("expert") == stages.count("dataset") == 2  # per scenario × seed
    assert stages.count("evaluate") == len(config.methods) * 2
    seen: set[str] = set()
    for job in jobs:
        assert set(job.needs) <= seen, f"{job.label} comes before what it needs"
        seen.add(job.key)
    assert all(j.out_dir.parent.parent == tmp_path / "tiny" for j in jobs)


def test_the_ladder_repeats_the_data_stages_per_mixture_and_nothing_else(tmp_path):
    plain = build_jobs(tiny_study(), tmp_path)
    ladder = build_jobs(tiny_study(mixtures=("random", "expert")), tmp_path)
    stages = [j.stage for j in ladder]
    assert stages.count("expert") == 1  # one expert makes every mixture
    assert stages.count("dataset") == stages.count("maicql") == stages.count("bc") == 2
    evaluated = [j.spec["method"] for j in ladder if j.stage == "evaluate"]
    assert evaluated.count("MAICQL") == evaluated.count("BC") == 2
    assert evaluated.count("MAISAC") == evaluated.count("greedy controller") == 1
    datasets = [j for j in ladder if j.stage == "dataset"]
    assert [j.context.settings["mixture"] for j in datasets] == ["random", "expert"]
    assert [j.label for j in datasets] == ["dataset / calm / random / seed 0",
                                           "dataset / calm / expert / seed 0"]
    # Each learner reads its own mixture's dataset.
    for job in ladder:
        if job.stage in ("maicql", "bc"):
            source = next(d for d in datasets if d.key in job.needs)
            assert source.spec["mixture"] == job.spec["mixture"]
    # Without a ladder the keys are those of a study from before it: no mixture in them.
    assert all("mixture" not in j.spec for j in plain)
    assert {j.key for j in plain if j.stage == "expert"} == {
        j.key for j in ladder if j.stage == "expert"}


@pytest.mark.slow
def test_a_ladder_study_reports_every_learner_on_every_mixture(tmp_path):
    config = tiny_study(name="ladder-tiny", mixtures=("random", "expert"),
                        methods=("MAICQL", "BC", "MAISAC", "greedy controller", "random"))
    out = run_study(config, tmp_path / "runs", tmp_path / "reports", executor="serial",
                    progress=False)
    from study.results import load_results

    per_seed = load_results(out).per_seed
    learned = per_seed[per_seed["mixture"] != ""]
    assert sorted(zip(learned["method"], learned["mixture"], strict=True)) == [
        ("BC", "expert"), ("BC", "random"), ("MAICQL", "expert"), ("MAICQL", "random")]
    # The random policy sits near 0 on the scale its own kind of run defines (other seeds).
    assert per_seed["normalised_score"].notna().all()
    text = (out / "report.md").read_text()
    assert "The data ladder" in text and "figures/ladder.png" in text
    # Each mixture's row names the data's own normalised return, as its metadata stores it.
    from rl.dataset import read_metadata

    stored = {j.mixture: read_metadata(Path(j.folder) / "dataset.npz")["normalised_return"]
              for j in load_results(tmp_path / "runs" / config.name).jobs.itertuples()
              if j.stage == "dataset"}
    from study.report import format_number

    assert "| Data (normalised) |" in text
    value = format_number(stored["random"])
    assert f"| `random` | {value} ({value}–{value}) |" in text  # one seed: its range is it
    assert (out / "figures" / "ladder.png").stat().st_size > 1000
    # Table I shows the learners trained on the expert mixture only: one row each.
    table_i = text.split("### Scenario `calm`")[1].split("###")[0]
    assert table_i.count("| MAICQL |") == 1


def test_changing_one_stage_changes_only_its_keys_and_downstream(tmp_path):
    base = {j.label: j.key for j in build_jobs(tiny_study(), tmp_path)}
    stages = {**TINY_STAGES, "maicql": {**TINY_STAGES["maicql"], "steps": 7}}
    changed = {j.label: j.key for j in build_jobs(tiny_study(stages=stages), tmp_path)}
    different = {label for label in base if base[label] != changed[label]}
    assert different == {"maicql / calm / seed 0", "evaluate MAICQL / calm / seed 0"}


@contextlib.contextmanager
def changed_default(model, name: str, value, *containers):
    """``model``'s field ``name`` with another default, as if the code's default changed;
    ``containers``: the models that hold ``model`` (their validators are rebuilt too)."""
    original = model.model_fields[name]
    field = copy.copy(original)
    field.default = value

    def rebuild() -> None:
        for each in (model, *containers):
            each.model_rebuild(force=True)

    model.model_fields[name] = field
    rebuild()
    try:
        yield
    finally:
        model.model_fields[name] = original
        rebuild()


def _keys(config, root) -> dict[str, str]:
    return {j.label: j.key for j in build_jobs(config, root)}


def test_a_changed_default_changes_the_keys_of_the_jobs_that_read_it_and_only_them(tmp_path):
    from rl.config import ExpertConfig, SACConfig
    from rl.iql import IQLConfig
    from rl.offline import OfflineConfig

    base = _keys(tiny_study(), tmp_path)
    with changed_default(OfflineConfig, "actor_lr", 2e-4):  # MAICQL's, not named in TINY
        changed = _keys(tiny_study(), tmp_path)
    assert {k for k in base if base[k] != changed[k]} == {"maicql / calm / seed 0",
                                                          "evaluate MAICQL / calm / seed 0"}
    # The expert's: everything downstream of it.
    with changed_default(SACConfig, "tau", 0.01, ExpertConfig):
        changed = _keys(tiny_study(), tmp_path)
    assert {k for k in base if base[k] != changed[k]} == {
        "expert / calm / seed 0", "dataset / calm / seed 0", "maicql / calm / seed 0",
        "bc / calm / seed 0", "evaluate MAICQL / calm / seed 0",
        "evaluate MAISAC / calm / seed 0", "evaluate BC / calm / seed 0"}
    with changed_default(IQLConfig, "actor_lr", 1e-3):  # a learner the study does not run
        assert _keys(tiny_study(), tmp_path) == base


def test_the_medium_target_is_in_the_keys_of_the_mixtures_that_use_it_only(tmp_path):
    ladder = {"methods": ("BC",), "mixtures": ("expert", "medium", "medium-replay", "replay")}
    stages = {**TINY_STAGES, "dataset": {**TINY_STAGES.get("dataset", {}),
                                         "medium_target": 25.0}}
    base = _keys(tiny_study(**ladder), tmp_path)
    changed = _keys(tiny_study(**ladder, stages=stages), tmp_path)
    different = {label for label in base if base[label] != changed[label]}
    assert different == {f"{stage} / calm / {mixture} / seed 0"
                         for stage in ("dataset", "bc", "evaluate BC")
                         for mixture in ("medium", "medium-replay")}


def test_a_reward_scale_left_out_keys_maicql_and_bc_as_scale_1_and_iql_as_derived():
    """The derived default (IQL's alone) reruns no MAICQL or BC job: left out, their scale is
    the 1 they apply; IQL's is derived from the data, so it is another job than scale 1."""
    for stage, same in (("maicql", True), ("bc", True), ("iql", False)):
        resolve = registry.get_stage(stage).resolve_settings
        assert (resolve({"steps": 40}) == resolve({"steps": 40, "reward_scale": 1.0})) is same
        # "derived" (what a study file based on a preset with a scale writes) is left out.
        assert resolve({"steps": 40, "reward_scale": "derived"}) == resolve({"steps": 40})


def test_a_based_study_can_ask_for_the_derived_reward_scale_again(tmp_path):
    study = tmp_path / "derived.toml"
    study.write_text('base = "quick"\nname = "derived"\n'
                     '[stages.iql]\nreward_scale = "derived"\n', encoding="utf-8")
    config = load_study(str(study))
    assert load_study("quick").stages["iql"]["reward_scale"] == 0.01
    iql = [job for job in build_jobs(config, tmp_path) if job.stage == "iql"]
    assert iql and all(job.spec["settings"]["reward_scale"] is None for job in iql)
    bad = tmp_path / "bad.toml"
    bad.write_text('base = "quick"\nname = "bad"\n[stages.iql]\nreward_scale = "derive"\n',
                   encoding="utf-8")
    with pytest.raises(ConfigError, match="reward_scale"):
        load_study(str(bad))


def test_a_result_version_changes_the_keys_of_its_jobs_and_downstream(tmp_path, monkeypatch):
    base = _keys(tiny_study(), tmp_path)
    bc = registry.get_stage("bc")
    monkeypatch.setitem(registry._STAGES, "bc",
                        dataclasses.replace(bc, result_version=bc.result_version + 1))
    changed = _keys(tiny_study(), tmp_path)
    assert {k for k in base if base[k] != changed[k]} == {"bc / calm / seed 0",
                                                          "evaluate BC / calm / seed 0"}
    monkeypatch.setitem(registry._STAGES, "bc", bc)
    greedy = registry.get_method("greedy controller")
    monkeypatch.setitem(registry._METHODS, "greedy controller",
                        dataclasses.replace(greedy, result_version=2))
    changed = _keys(tiny_study(), tmp_path)
    assert {k for k in base if base[k] != changed[k]} == {
        "evaluate greedy controller / calm / seed 0"}


def test_a_changed_scenario_default_changes_every_key_of_that_scenario(tmp_path):
    from study.world.config import NodeConfig, ScenarioConfig

    base = _keys(tiny_study(), tmp_path)
    with changed_default(ScenarioConfig, "nodes", NodeConfig(repair_time_s=7.0)):
        changed = _keys(tiny_study(), tmp_path)
    assert all(base[k] != changed[k] for k in base)


@pytest.mark.parametrize(("field", "unchanged", "changed"),
                         [("others_offsets", "diagonal", "squashed"), ("idle", "free", "hold")])
def test_later_auv_options_are_in_the_keys_and_their_unchanged_defaults_are_not(
        tmp_path, field, unchanged, changed):
    """auv.others_offsets (v3) and auv.idle (v4) came after runs were keyed: at their default
    (the earlier behaviour) no key names them, so those runs keep their keys; any other value
    is another run of every job."""
    plain = build_jobs(tiny_study(), tmp_path)
    named = build_jobs(tiny_study(overrides={"max_steps": 30,
                                             f"auv.{field}": unchanged}), tmp_path)
    other = build_jobs(tiny_study(overrides={"max_steps": 30, f"auv.{field}": changed}),
                       tmp_path)
    assert [j.key for j in named] == [j.key for j in plain]
    assert all(field not in j.spec["scenario"]["auv"] for j in plain)
    assert all(a.key != b.key for a, b in zip(plain, other, strict=True))
    assert other[0].spec["scenario"]["auv"][field] == changed


def test_the_learned_assignments_options_are_keyed_only_when_used(tmp_path):
    """auv.assignment, auv.candidates and auv.candidates_by (v5) came after runs were keyed."""
    plain = build_jobs(tiny_study(), tmp_path)
    assert all(not {"assignment", "candidates", "candidates_by"} & set(j.spec["scenario"]["auv"])
               for j in plain)
    scores = {"max_steps": 30, "auv.action_frame": "target", "auv.assignment": "scores"}
    learned = build_jobs(tiny_study(overrides=scores), tmp_path)
    nearest = build_jobs(tiny_study(overrides={**scores, "auv.candidates_by": "distance"}),
                         tmp_path)
    assert len({j.key for j in (*plain, *learned, *nearest)}) == 3 * len(plain)
    assert nearest[0].spec["scenario"]["auv"]["candidates_by"] == "distance"


def test_only_the_first_seed_records(tmp_path):
    jobs = build_jobs(tiny_study(seeds=(0, 1)), tmp_path)
    recorded = {(j.context.method, j.context.seed): j.context.recorded
                for j in jobs if j.stage == "evaluate"}
    assert recorded[("greedy controller", 0)] == 1 and recorded[("greedy controller", 1)] == 0


# ------------------------------------------------------------------ running


def test_every_job_finishes_with_its_config_beside_it(finished):
    config, root, _ = finished
    for job in build_jobs(config, root / "runs"):
        assert job.done, job.label
        assert json.loads((job.out_dir / "job.json").read_text())["stage"] == job.stage
    greedy = next(j for j in build_jobs(config, root / "runs")
                  if j.label.startswith("evaluate greedy"))
    assert (greedy.out_dir / "trace0.npz").exists() and (greedy.out_dir / "episode0.rrd").exists()


def test_rerunning_skips_finished_jobs(finished):
    config, root, _ = finished
    before = done_times(root / "runs")
    run_study(config, root / "runs", root / "reports", executor="serial", progress=False)
    assert done_times(root / "runs") == before


def test_changing_one_method_reruns_only_what_depends_on_it(finished, tmp_path):
    _, root, _ = finished
    runs = tmp_path / "runs"
    shutil.copytree(root / "runs", runs)
    before = done_times(runs)
    stages = {**TINY_STAGES, "bc": {**TINY_STAGES["bc"], "steps": 4}}
    run_study(tiny_study(stages=stages), runs, tmp_path / "reports", executor="serial",
              progress=False)
    after = done_times(runs)
    new = set(after) - set(before)
    assert {name.split("-")[0] for name in new} == {"calm", "bc"}  # bc stage + "bc-calm-..."
    assert len(new) == 2
    assert all(after[k] == before[k] for k in before)  # nothing finished was redone


def test_a_changed_default_reruns_the_affected_jobs_and_only_them(finished, tmp_path):
    from rl.offline import OfflineConfig

    config, root, _ = finished
    runs = tmp_path / "runs"
    shutil.copytree(root / "runs", runs)
    before = done_times(runs)
    with changed_default(OfflineConfig, "actor_lr", 2e-4):
        run_study(config, runs, tmp_path / "reports", executor="serial", progress=False)
        rerun = {j.key: j.label for j in build_jobs(config, runs)}
    after = done_times(runs)
    assert sorted(rerun[k] for k in set(after) - set(before)) == [
        "evaluate MAICQL / calm / seed 0", "maicql / calm / seed 0"]
    assert all(after[k] == before[k] for k in before)  # nothing else was redone


def test_a_failed_stage_keeps_finished_work_and_names_itself(tmp_path, monkeypatch):
    spec = registry.get_stage("dataset")

    def broken(context):
        raise RuntimeError("disk on fire")

    monkeypatch.setitem(registry._STAGES, "dataset", dataclasses.replace(spec, run=broken))
    config = tiny_study("fails")
    with pytest.raises(StudyError, match=r"stage 'dataset / calm / seed 0' failed: "
                                         r"RuntimeError: disk on fire") as err:
        run_study(config, tmp_path / "runs", tmp_path / "reports", executor="serial",
                  progress=False)
    assert "\n" not in str(err.value)
    jobs = {j.label: j for j in build_jobs(config, tmp_path / "runs")}
    assert jobs["expert / calm / seed 0"].done
    assert jobs["evaluate greedy controller / calm / seed 0"].done  # independent work ran
    assert not jobs["dataset / calm / seed 0"].done
    assert "disk on fire" in (jobs["dataset / calm / seed 0"].out_dir / "error.txt").read_text()
    assert not jobs["maicql / calm / seed 0"].out_dir.exists()  # downstream never started
    assert not (tmp_path / "reports").exists()

    monkeypatch.setitem(registry._STAGES, "dataset", spec)  # fixed: the study resumes
    expert_done = (jobs["expert / calm / seed 0"].out_dir / "done.json").stat().st_mtime_ns
    run_study(config, tmp_path / "runs", tmp_path / "reports", executor="serial",
              progress=False)
    assert all(j.done for j in build_jobs(config, tmp_path / "runs"))
    assert (jobs["expert / calm / seed 0"].out_dir / "done.json").stat().st_mtime_ns == \
        expert_done


def _episode_files(runs: Path) -> dict[str, str]:
    return {p.parent.name: p.read_text() for p in sorted(runs.rglob("episodes.csv"))}


def test_the_process_pool_gives_identical_results(finished, tmp_path):
    config, root, _ = finished
    run_study(config, tmp_path / "runs", tmp_path / "reports", executor="process", workers=2,
              progress=False)
    assert _episode_files(tmp_path / "runs") == _episode_files(root / "runs")


def test_the_ray_executor_gives_identical_results(finished, tmp_path):
    pytest.importorskip("ray", reason="Ray is an optional extra: pip install -e '.[ray]'")
    config, root, _ = finished
    run_study(config, tmp_path / "runs", tmp_path / "reports", executor="ray", workers=2,
              progress=False)
    assert _episode_files(tmp_path / "runs") == _episode_files(root / "runs")


# ------------------------------------------------------------------ the report


def test_results_csv_has_one_row_per_method_scenario_seed(finished):
    config, _, out = finished
    lines = (out / "results.csv").read_text().splitlines()
    assert tuple(lines[0].split(",")) == RESULT_COLUMNS
    rows = [dict(zip(RESULT_COLUMNS, line.split(","), strict=True)) for line in lines[1:]]
    assert sorted(r["method"] for r in rows) == sorted(config.methods)
    assert all(r["scenario"] == "calm" and r["seed"] == "0" for r in rows)
    # The learners of the dataset name its mixture; the others learnt from no dataset.
    mixtures = {r["method"]: r["mixture"] for r in rows}
    assert mixtures["MAICQL"] == mixtures["BC"] == "expert"
    assert mixtures["MAISAC"] == mixtures["random"] == ""
    # Scores normalised by the dataset's references: the expert's return is 100 on average
    # over the reference episodes, not necessarily on these; random is near 0, finite.
    assert all(math.isfinite(float(r["normalised_score"])) for r in rows
               if r["method"] != "bound")


def test_results_load_as_dataframes_from_runs_and_from_the_report(finished):
    from study.results import load_results

    config, root, out = finished
    from_runs = load_results(root / "runs" / "tiny")
    from_report = load_results(out)
    assert len(from_runs.episodes) == len(config.methods) * config.episodes
    assert list(from_runs.episodes.columns) == list(from_report.episodes.columns)
    # The report's files hold the same numbers (to the 6 digits of the CSVs).
    merged = from_runs.per_seed.merge(from_report.per_seed, on=["method", "scenario", "seed"])
    assert len(merged) == len(config.methods)
    for metric in ("repair_rate", "net_profit", "normalised_score"):  # the bound: NaN repair
        assert np.allclose(merged[f"{metric}_x"], merged[f"{metric}_y"], rtol=1e-5,
                           equal_nan=True), metric
    # Every method flew the same episodes, all of them test episodes (the protocol).
    from study.world.seeding import episode_set_of

    flown = from_runs.episodes.groupby("method")["episode_seed"].apply(tuple)
    assert flown.nunique() == 1
    assert {episode_set_of(s) for s in from_runs.episodes["episode_seed"]} == {"test"}
    interval = from_runs.intervals("repair_rate", by=("method",))
    row = interval[interval["method"] == "greedy controller"].iloc[0]
    assert row["low"] <= row["iqm"] <= row["high"]
    assert (out / "results.parquet").exists() and (out / "episodes.parquet").exists()


def test_results_of_a_folder_without_any_is_a_one_line_error(tmp_path, capsys):
    from study.results import ResultsError, load_results

    with pytest.raises(ResultsError, match="no study results here"):
        load_results(tmp_path)
    assert main(["report", "--name", "nothing", "--runs", str(tmp_path), "--out",
                 str(tmp_path / "reports")]) == 2
    assert capsys.readouterr().err.startswith("error: ")
    assert not (tmp_path / "reports").exists()


def test_report_has_the_tables_figures_and_provenance(finished):
    _, _, out = finished
    text = (out / "report.md").read_text()
    for needed in ("Table I", "paper's Table I", "Gap to the optimisation reference",
                   "Fig. 4", "Fig. 5", "Provenance", "git commit", "torch", "Training reward",
                   "Machine: ", "CPU features", "Probability of improvement",
                   "The paper's ordering"):
        assert needed in text, needed
    images = [re.search(r"\]\(([^)]+)\)$", line).group(1) for line in text.splitlines()
              if line.startswith("![")]
    assert images and all((out / image).stat().st_size > 1000 for image in images)
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") == len(images)
    assert 'src="figures' not in page  # self-contained
    assert list((out / "recordings").glob("*.rrd"))


def test_the_costs_file_gives_every_policys_decision_time_beside_its_score(finished):
    import csv

    config, _, out = finished
    with (out / "costs.csv").open(encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    policies = {m for m in config.methods if m != "bound"}  # the bound decides nothing
    assert {row["method"] for row in rows} == policies
    steps = {(r["method"], r["scenario"]): int(r["world_steps"]) for r in rows}
    # Every world's every step decided, for each seed: at least the episodes' own steps.
    assert all(n >= len(config.seeds) * config.episodes for n in steps.values())
    assert all(float(r["decision_ms_per_step"]) > 0 for r in rows)
    assert all(float(r["environment_ms_per_step"]) > 0 for r in rows)
    assert "costs.md" in (out / "report.md").read_text()
    assert "simulator ms per step" in (out / "costs.md").read_text()


def test_the_manifest_records_the_machine_once_per_kind(finished, tmp_path):
    from study.machine import LIBRARIES_KEY, MACHINE_KEYS, describe_machine
    from study.pipeline import write_manifest

    config, root, _ = finished
    manifest = json.loads((root / "runs" / "tiny" / "manifest.json").read_text())
    here = describe_machine()
    assert [{k: m[k] for k in MACHINE_KEYS} for m in manifest["machines"]] == [
        {k: here[k] for k in MACHINE_KEYS}]
    runs = tmp_path / "runs"
    shutil.copytree(root / "runs", runs)
    path = runs / "tiny" / "manifest.json"
    earlier = json.loads(path.read_text())
    earlier["machines"][0]["cpu_features"] = ["avx2"]  # as if it had run elsewhere first
    path.write_text(json.dumps(earlier))
    write_manifest(config, build_jobs(config, runs), runs)
    machines = json.loads(path.read_text())["machines"]
    assert len(machines) == 2 and machines[1]["cpu_features"] == here["cpu_features"]
    write_manifest(config, build_jobs(config, runs), runs)  # the same machine again: no entry
    assert len(json.loads(path.read_text())["machines"]) == 2

    def resumed_after(last: dict) -> list[dict]:
        path.write_text(json.dumps(dict(earlier, machines=[last])))
        write_manifest(config, build_jobs(config, runs), runs)
        return json.loads(path.read_text())["machines"]

    # A manifest from before the loaded libraries were recorded: the same machine all the same.
    old = {k: v for k, v in here.items() if k != LIBRARIES_KEY}
    assert resumed_after(old) == [old]
    # The same build of OpenBLAS on other kernels (OPENBLAS_CORETYPE): another machine.
    other = copy.deepcopy(here)
    blas = next(lib for lib in other[LIBRARIES_KEY] if lib["user_api"] == "blas")
    blas["architecture"] = "Haswell" if blas["architecture"] == "SkylakeX" else "SkylakeX"
    machines = resumed_after(other)
    assert len(machines) == 2 and machines[0] == other


def test_report_names_the_training_reward_and_the_warm_start():
    from study.report import _training_reward_note

    default = _training_reward_note({"reward": "paper", "stages": {}})
    assert "the paper's reward (Eqs. 15-19)" in default and "designed" not in default
    assert default.count("uniform random actions") == 2
    designed = _training_reward_note({"reward": "net-profit-steps",
                                      "stages": {"expert": {"warmup": "greedy"}}})
    assert "designed reward `net-profit-steps`" in designed
    assert ("MAISAC's replay buffer starts with the scripted greedy controller with noise"
            in designed)
    assert "GAIL's generators start with uniform random actions" in designed
    assert "(which MAICQL, BC and IQL learn from)" in designed
    ladder = _training_reward_note({"reward": "paper", "methods": ["MAICQL", "IQL", "MAISAC"]})
    assert "(which MAICQL and IQL learn from)" in ladder and "GAIL" not in ladder
    assert "mixture" not in default  # the default dataset: nothing to say
    assert "gradient penalty" not in default
    penalised = _training_reward_note(
        {"reward": "paper", "stages": {"gail": {"discriminator": {"gradient_penalty": 10.0}}}})
    assert "learn from their discriminators (each with a gradient penalty, λ = 10" in penalised
    deterministic = _training_reward_note(
        {"reward": "paper", "stages": {"dataset": {"mixture": "expert-deterministic"}}})
    assert "The dataset is the `expert-deterministic` mixture: the trained expert's " \
        "deterministic actions" in deterministic


def test_report_reads_files_only_and_refuses_unfinished_runs(finished, tmp_path):
    from study.report import write_report

    _, root, _ = finished
    runs = tmp_path / "runs"
    shutil.copytree(root / "runs", runs)
    write_report(runs / "tiny" / "manifest.json", tmp_path / "again")
    assert (tmp_path / "again" / "results.csv").read_text() == \
        (root / "reports" / "tiny" / "results.csv").read_text()
    next(runs.rglob("evaluate/random-*/done.json")).unlink()
    with pytest.raises(ResultsError, match="has not finished"):
        write_report(runs / "tiny" / "manifest.json", tmp_path / "third")
    assert not (tmp_path / "third").exists()  # nothing written


@pytest.mark.parametrize("damage", ["edit", "garble", "delete"])
def test_a_finished_jobs_changed_output_is_refused_then_redone(finished, tmp_path, damage,
                                                               capsys):
    from study.report import write_report

    config, root, _ = finished
    runs = tmp_path / "runs"
    shutil.copytree(root / "runs", runs)
    episodes = next(runs.rglob("evaluate/random-*/episodes.csv"))
    original = episodes.read_text()
    if damage == "edit":  # one changed number
        lines = original.splitlines()
        fields = lines[1].split(",")
        fields[3] = "0.533"
        episodes.write_text("\n".join([lines[0], ",".join(fields), *lines[2:]]) + "\n")
    elif damage == "garble":
        episodes.write_bytes(b"\x00\xff garbage")
    else:
        episodes.unlink()
    with pytest.raises(ResultsError, match="since its job finished") as err:
        write_report(runs / "tiny" / "manifest.json", tmp_path / "report")
    assert "\n" not in str(err.value) and not (tmp_path / "report").exists()
    # The study notices, says so, runs that job again and gets the same numbers.
    run_study(config, runs, tmp_path / "reports", executor="serial", progress=False)
    assert "evaluate random / calm / seed 0" in capsys.readouterr().err
    assert episodes.read_text() == original
    assert (tmp_path / "reports" / "tiny" / "results.csv").read_text() == \
        (root / "reports" / "tiny" / "results.csv").read_text()


def test_a_done_json_without_checksums_is_adopted_by_the_study(finished, tmp_path):
    from study.report import write_report

    config, root, _ = finished
    runs = tmp_path / "runs"
    shutil.copytree(root / "runs", runs)
    for done in runs.rglob("done.json"):  # as a study from before checksums left them
        record = json.loads(done.read_text())
        del record["outputs"]
        done.write_text(json.dumps(record))
    with pytest.raises(ResultsError, match="records no checksums"):
        write_report(runs / "tiny" / "manifest.json", tmp_path / "report")
    def outputs() -> dict[Path, int]:
        return {p: p.stat().st_mtime_ns for p in runs.rglob("*")
                if p.is_file() and p.name not in ("done.json", "manifest.json", "study.toml")}

    before = outputs()
    run_study(config, runs, tmp_path / "reports", executor="serial", progress=False)
    assert outputs() == before  # nothing ran again
    assert all("outputs" in json.loads(d.read_text()) for d in runs.rglob("done.json"))


# ------------------------------------------------------------------ designed rewards


def _constant_reward_folder(folder: Path) -> Path:
    from study.world.rewards import DesignedReward
    from study.world.rewards.designed import DESIGNED_REWARD_FILE

    reward = DesignedReward("constant-one", "import numpy as np\n\n\ndef reward(state):\n"
                            "    return np.ones_like(state['energy_j'])\n",
                            "a test reward", "written by the test")
    folder.mkdir(parents=True)
    (folder / DESIGNED_REWARD_FILE).write_text(reward.to_json())
    return folder


def test_a_named_designed_reward_drives_the_expert_and_the_dataset(tmp_path):
    from rl.dataset import load_dataset

    folder = _constant_reward_folder(tmp_path / "design")
    config = tiny_study("designed", methods=("MAICQL",), reward=str(folder))
    default = {j.label: j.key for j in build_jobs(tiny_study("designed", methods=("MAICQL",)),
                                                  tmp_path / "runs")}
    jobs = build_jobs(config, tmp_path / "runs")
    assert all(default[j.label] != j.key for j in jobs)  # the reward is in every key downstream
    run_study(config, tmp_path / "runs", tmp_path / "reports", executor="serial",
              progress=False)
    dataset_job = next(j for j in jobs if j.stage == "dataset")
    dataset = load_dataset(dataset_job.out_dir / "dataset.npz")
    lengths = dataset.arrays["lengths"]
    rewards = dataset.arrays["rewards"]
    recorded = [rewards[e, :lengths[e]] for e in range(len(lengths))]
    assert all((r == 1.0).all() for r in recorded)
    assert dataset.metadata["reward"] == str(folder)


def test_an_unknown_designed_reward_fails_at_load(tmp_path):
    with pytest.raises(ConfigError, match="reward = 'nowhere'"):
        tiny_study(reward="nowhere")


def test_gails_discriminator_settings_are_in_its_key_and_checked():
    """GAIL's discriminator table is in its key; a gradient penalty of 0 (none) leaves the key
    of the runs made before the setting existed."""
    resolve = registry.get_stage("gail").resolve_settings
    plain = resolve({"steps": 40})
    assert "gradient_penalty" not in plain["discriminator"]
    assert resolve({"steps": 40, "discriminator": {"gradient_penalty": 0.0}}) == plain
    penalised = resolve({"steps": 40, "discriminator": {"gradient_penalty": 10.0}})
    assert penalised["discriminator"]["gradient_penalty"] == 10.0
    assert resolve({"steps": 40, "discriminator": {"update_every": 8}}) != plain
    check = registry.get_stage("gail").check_settings
    for settings, message in (
            ({"discriminator": {"bogus": 1}}, "stages.gail.discriminator: unknown key 'bogus'"),
            ({"discriminator": {"gradient_penalty": -1}}, "gradient_penalty must be"),
            ({"discriminator": {"dataset": "x.npz"}}, "set by the study"),
            ({"discriminator": 3}, "must be a table")):
        with pytest.raises(ConfigError, match=re.escape(message)):
            check(settings)


def test_bcs_decision_weight_is_in_its_key_only_away_from_one_and_checked():
    """At 1 (every transition alike) BC's decision weight leaves the key of the runs made
    before the setting existed; another weight is another run; below 1 is refused."""
    resolve = registry.get_stage("bc").resolve_settings
    plain = resolve({"steps": 40})
    assert "decision_weight" not in plain["learner"]
    assert resolve({"steps": 40, "decision_weight": 1.0}) == plain
    weighted = resolve({"steps": 40, "decision_weight": 20.0})
    assert weighted["learner"]["decision_weight"] == 20.0 and weighted != plain
    assert "decision_weight" not in registry.get_stage("maicql").resolve_settings({})["learner"]
    with pytest.raises(ConfigError, match=re.escape("decision_weight")):
        registry.get_stage("bc").check_settings({"decision_weight": 0.5})


def test_the_warmup_cruise_is_in_an_experts_key_only_where_it_changes_the_run():
    """Left out, or beside a random warm-up, the cruise speed changes nothing, and the key is
    the one the runs of the committed reports have; a greedy warm-up's cruise is another run."""
    for stage in ("expert", "gail"):
        resolve = registry.get_stage(stage).resolve_settings
        plain = resolve({"steps": 40})
        assert "warmup_cruise_mps" not in plain
        assert resolve({"steps": 40, "warmup_cruise_mps": 1.0}) == plain
        greedy = resolve({"steps": 40, "warmup": "greedy"})
        cruising = resolve({"steps": 40, "warmup": "greedy", "warmup_cruise_mps": 1.0})
        assert "warmup_cruise_mps" not in greedy and cruising["warmup_cruise_mps"] == 1.0
