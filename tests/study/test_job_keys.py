"""A job's key names its folder, so the keys are a file format: the finished runs of every
study (the committed reports' among them) are found by them, and a key that changes without a
reason orphans them, while one that stays the same when its result changes reuses a stale one.

The keys of the five presets are pinned in ``data/job_keys.json``: they are the keys the
committed reports' runs were made under (compared job by job with a clone at the commit that
made them). A change to a key fails this test; if the change is meant (a result version
bumped, a setting added), ``python -m tests.study.test_job_keys`` writes the new ones, and the
commit says why. The other tests check what a key is made of, and what each job's context
carries, against the study's config read directly."""

from __future__ import annotations

import hashlib
import json
import re
import sys
from pathlib import Path

import pytest

from study.pipeline import build_jobs, load_study
from study.pipeline.jobs import EvaluationContext
from study.results import slug
from study.world.registry import StageContext, get_method, get_stage

PINNED = Path(__file__).parent / "data" / "job_keys.json"
# The five presets, and the smoke study trained on the paper's own reward (Eqs. 15-19), whose
# keys name it "seed" as they did before designed rewards had names.
PRESETS = ("smoke", "quick", "hard", "ladder", "paper", "smoke on the paper's reward")


def _study(preset: str):
    if preset == "smoke on the paper's reward":
        return load_study("smoke").model_copy(update={"reward": "paper"})
    return load_study(preset)


def _keys(preset: str, runs: Path) -> dict[str, str]:
    return {job.label: job.key for job in build_jobs(_study(preset), runs)}


@pytest.mark.parametrize("preset", PRESETS)
def test_every_presets_job_keys_are_the_pinned_ones(preset, tmp_path):
    pinned = json.loads(PINNED.read_text(encoding="utf-8"))[preset]
    keys = _keys(preset, tmp_path)
    changed = sorted(label for label in pinned if keys.get(label) != pinned[label])
    assert set(keys) == set(pinned) and not changed, (
        f"{len(changed)} keys of '{preset}' changed (first: {changed[:3]}); if meant, run "
        f"python -m tests.study.test_job_keys")


def test_a_key_is_its_place_and_seed_then_the_digest_of_its_spec(tmp_path):
    for job in build_jobs(load_study("ladder"), tmp_path) + build_jobs(load_study("quick"),
                                                                         tmp_path):
        # The digest: SHA-256 of the spec as canonical JSON (sorted keys, no spaces), which
        # job.json holds, so anyone can check a folder's name against its job.json.
        canonical = json.dumps(job.spec, sort_keys=True, separators=(",", ":"), default=str)
        digest = hashlib.sha256(canonical.encode()).hexdigest()[:12]
        context = job.context
        method = context.method if isinstance(context, EvaluationContext) else None
        place = job.spec["scenario_source"] + (f"-{job.spec['mixture']}"
                                               if "mixture" in job.spec else "")
        named = f"{slug(method)}-" if method else ""
        assert job.key == f"{named}{slug(place)}-seed{job.spec['seed']}-{digest}"
        assert re.fullmatch(r"[a-z0-9-]+-seed\d+-[0-9a-f]{12}", job.key)
        title = job.stage if method is None else f"evaluate {method}"
        where = place.replace("-", " / ", 1) if "mixture" in job.spec else place
        assert job.label == f"{title} / {where} / seed {job.spec['seed']}"


def test_each_job_carries_the_studys_settings_into_its_run(tmp_path):
    config = load_study("quick")
    jobs = build_jobs(config, tmp_path)
    by_key = {job.key: job for job in jobs}
    scenarios = config.check()
    mixture = config.stages["dataset"]["mixture"]
    assert {job.stage for job in jobs} >= {"expert", "dataset", "maicql", "evaluate"}
    for job in jobs:
        context, spec = job.context, job.spec
        # Reads the data: the dataset, or a job that needs it or a job that does.
        reads_data = job.stage == "dataset" or any(
            name == "dataset" or by_key[key].mixture for name, key in spec["inputs"].items())
        assert job.mixture == (mixture if reads_data else "")
        assert context.scenario == scenarios[spec["scenario_source"]]
        assert context.seed == spec["seed"] and spec["seed"] in config.seeds
        assert context.out_dir == tmp_path / config.name / job.stage / job.key == job.out_dir
        # Its inputs: the folders of the jobs it needs, named by their stages.
        assert tuple(spec["inputs"].values()) == job.needs
        assert context.inputs == {name: by_key[key].out_dir
                                  for name, key in spec["inputs"].items()}
        if isinstance(context, StageContext):
            stage = get_stage(job.stage)
            assert (context.stage, context.scenario_source) == (job.stage,
                                                                spec["scenario_source"])
            assert context.overrides == dict(config.overrides)
            assert context.settings == dict(config.stages.get(job.stage, {}))
            assert context.reward == config.reward
            assert spec["settings"] == stage.resolve_settings(context.settings)
            assert spec["version"] == stage.result_version
            assert ("reward" in spec) == stage.uses_reward
            assert job.work == stage.work(spec["settings"])
            assert job.prior_s_per_unit == stage.prior_s_per_unit
        else:
            method = get_method(context.method)
            recorded = config.recorded_episodes if context.seed == config.seeds[0] else 0
            assert (context.episodes, context.recorded, context.episode_set) == (
                config.episodes, recorded, config.episode_set)
            assert spec["recorded"] == recorded and spec["episodes"] == config.episodes
            assert job.work == config.episodes + recorded
            assert job.prior_s_per_unit == method.prior_seconds_per_episode(context.scenario)
    assert {job.stage for job in jobs if job.mixture} == {"dataset", "maicql", "bc", "iql",
                                                          "gail", "evaluate"}
    assert any(isinstance(j.context, EvaluationContext) and j.context.recorded > 0 for j in jobs)
    assert any(isinstance(j.context, EvaluationContext) and j.context.recorded == 0 for j in jobs)


def test_the_ladders_data_jobs_name_their_mixture_and_get_it_in_their_settings(tmp_path):
    config = load_study("ladder")
    for job in build_jobs(config, tmp_path):
        if job.stage == "dataset":
            assert job.context.settings["mixture"] == job.spec["mixture"] == job.mixture
        if job.mixture:
            assert job.spec["mixture"] == job.mixture in config.mixtures
        else:
            assert "mixture" not in job.spec


def _write_pinned() -> None:
    import tempfile

    with tempfile.TemporaryDirectory() as runs:
        keys = {preset: _keys(preset, Path(runs)) for preset in PRESETS}
    PINNED.write_text(json.dumps(keys, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    print(f"{PINNED}: {sum(map(len, keys.values()))} keys")


if __name__ == "__main__":
    sys.exit(_write_pinned())
