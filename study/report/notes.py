"""The report's prose: its opening (what was run, the conventions, the training reward) and its
provenance (configs, code, packages, the machines and devices the jobs ran on)."""

from __future__ import annotations

import json
import platform
from importlib import metadata
from typing import Any

from study.document import Block, Bullets, Heading, Paragraph
from study.machine import git_commit
from study.report.inputs import OFFLINE_LEARNERS, ReportInputs
from study.report_protocol import episode_set, episodes_paragraph
from study.study_runs import StudyRuns

PACKAGES = ("numpy", "numba", "scipy", "torch", "stable-baselines3", "gymnasium", "pettingzoo",
            "pydantic", "ortools", "cvxpy", "highspy", "rerun-sdk", "matplotlib", "minari")


def introduction(report: ReportInputs) -> list[Block]:
    """The title, what the study ran and how every cell is computed."""
    config = report.config
    seeds = config["seeds"]
    return [
        Heading(1, f"Study `{config['name']}`"),
        Paragraph(
            f"{len(config['methods'])} methods × {len(report.scenarios)} scenarios × "
            f"{len(seeds)} seeds ({', '.join(map(str, seeds))}), {config['episodes']} "
            f"{episode_set(config)} episodes per seed, the same episode seeds for every "
            "method. Each cell is the interquartile "
            "mean (IQM) over all evaluation episodes of all seeds, with a 95% bootstrap "
            "interval that resamples seeds, then episodes within each seed (`study/stats.py`). "
            "Conventions (docs/model.md): repair rate is the team's Σ_j μ_j (Eq. 9); energy "
            "is the team's total; collisions count pair events; net profit is Eq. 10."),
        Paragraph(
            "\"LNS plan\" is the clairvoyant full-horizon plan (Eq. 11: a team orienteering "
            "problem solved by large-neighbourhood search) executed in the "
            "simulator, the optimisation reference; \"bound\" is the LP-relaxation upper bound "
            "on the planning model's net profit at reset (straight legs, no failures, no "
            "collisions), so it bounds the plan, not the simulator (docs/model.md)."),
        episodes_paragraph(config),
        Paragraph(training_reward_note(config)),
    ]


def training_reward_note(config: dict[str, Any]) -> str:
    """What the learners trained with, where it differs from what they are scored by."""
    from study.world.rewards import get_designed_reward
    from study.world.rewards.designed import DEFAULT_DESIGNED_REWARD

    name = config.get("reward", DEFAULT_DESIGNED_REWARD)
    if name == DEFAULT_DESIGNED_REWARD:
        reward = "the paper's reward (Eqs. 15-19), the one every evaluation uses"
    else:
        description = get_designed_reward(name).description
        reward = (f"the designed reward `{name}` — {description} — not the paper's; every "
                  "evaluation and every number in the tables uses the paper's reward "
                  "(Eqs. 15-19)")
    methods = config.get("methods") or ("MAISAC", *OFFLINE_LEARNERS, "GAIL")
    offline = [m for m in OFFLINE_LEARNERS if m in methods]
    learners = (f" (which {', '.join(offline[:-1])}{' and ' if len(offline) > 1 else ''}"
                f"{offline[-1]} {'learns' if len(offline) == 1 else 'learn'} from)"
                if offline else "")
    return (f"Training reward: the MAISAC expert trained with, and its dataset{learners} "
            f"records, {reward}.{_dataset_note(config)}{_stage_notes(config, methods)}")


def _stage_notes(config: dict[str, Any], methods) -> str:
    """What each stage the methods need says of its own settings (``StageSpec.report_note``)."""
    from study.world.registry import get_stage, stages_for

    stages = config.get("stages", {})
    notes = [get_stage(stage).report_note(stages.get(stage, {}))
             for stage in stages_for(methods)]
    return "".join(f" {note}" for note in notes if note)


def _dataset_note(config: dict[str, Any]) -> str:
    """Which episodes the one dataset holds, where it is not the default mixture (a ladder's
    mixtures have a section of their own)."""
    from rl.dataset import MIXTURE_NOTES

    mixture = config.get("stages", {}).get("dataset", {}).get("mixture", "expert")
    if config.get("mixtures") or mixture == "expert":
        return ""
    return f" The dataset is the `{mixture}` mixture: {MIXTURE_NOTES[mixture]}."


def provenance_section(report: ReportInputs) -> list[Block]:
    """Where every number came from: the configs, the code, the packages, the machines."""
    runs, name = report.runs, report.config["name"]
    return [
        Heading(2, "Provenance"),
        Bullets((
            "Study config: `study.toml`; scenario configs: `scenarios/*.toml` (beside this "
            "file); every job's own config: `job.json` in its folder under "
            f"`runs/{name}/`.",
            "Per-episode results: `episodes.csv`; per-seed results: `results.csv`.",
            f"Code: git commit {runs.git_commit} when the study ran; the report was written "
            f"at {git_commit()}.",
            f"Packages: {_versions()}.",
            _machine_note(runs.machines),
            device_note(runs),
        )),
    ]


def _versions() -> str:
    found = []
    for name in PACKAGES:
        try:
            found.append(f"{name} {metadata.version(name)}")
        except metadata.PackageNotFoundError:
            continue
    return ", ".join([f"Python {platform.python_version()}", *found])


def _machine_note(machines: list[dict[str, Any]]) -> str:
    """Where the jobs ran, and which numbers that decides."""
    from study.machine import machine_summary

    depends = ("The learners' numbers (MAISAC, MAICQL, BC, IQL, GAIL) are reproducible on a "
               "machine with the same CPU features and library versions, not across them: "
               "torch and the BLAS choose float kernels by CPU feature, and training amplifies "
               "their last-bit differences; the scripted controller, random, the plan and the "
               "bound do not depend on the machine (`study/machine.py`).")
    if not machines:
        return f"Machine: not recorded (a study from before machines were). {depends}"
    if len(machines) == 1:
        return f"Machine: {machine_summary(machines[0])}. {depends}"
    listed = "; then ".join(machine_summary(m) for m in machines)
    return (f"Machines: the jobs ran on {len(machines)} machines that differ in what decides "
            f"the float kernels — {listed}. {depends}")


def learner_devices(runs: StudyRuns) -> dict[str, list[str]]:
    """stage → the torch devices its jobs trained on, as each job's config.json recorded them
    (the resolved device, ``rl.device``); stages without a device (the dataset) left out."""
    devices: dict[str, set[str]] = {}
    for (stage, _, _), folder in runs.stage_dirs.items():
        try:
            recorded = json.loads((folder / "config.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if isinstance(recorded, dict) and isinstance(recorded.get("device"), str):
            devices.setdefault(stage, set()).add(recorded["device"])
    return {stage: sorted(found) for stage, found in devices.items()}


def device_note(runs: StudyRuns) -> str:
    """Which torch device each learner trained on (the evaluations all ran on the CPU)."""
    devices = learner_devices(runs)
    if not devices:
        return "Learners' device: not recorded (jobs from before the device was)."
    if {d for found in devices.values() for d in found} == {"cpu"}:
        return "Learners' device: the CPU (every learner job); every evaluation ran on the CPU."
    listed = "; ".join(f"{stage}: {', '.join(found)}" for stage, found in devices.items())
    return (f"Learners' devices (each job's config.json): {listed}; every evaluation ran on "
            "the CPU. Float rounding on a GPU differs from the CPU's, so these learners' "
            "numbers are reproducible on the same GPU model and libraries only.")
