"""``nox -s bench -- stages [--preset P]``: what a study preset costs on this machine, per stage.

It answers "how long does the paper-scale study take on the machine I have" from measurements,
not priors. Each stage of the preset runs for real, twice, on one scenario and one seed, with
a small budget and with a larger one (the study's own jobs and code, one torch thread per job
as in a study, one job at a time):

    wall(job) = fixed + units × seconds_per_unit

so the difference of the two walls over the difference of their units is the stage's rate
after its fixed costs (start-up, SAC's random-action warm-up, the final evaluation), and the
intercept is those fixed costs (negative where a probe's first units are cheaper than the
rest: SAC's random warm-up transitions carry no gradient step). A throwaway run of the smoke
preset first pays the process's imports and compilation. The larger budget adds a stage's
usual extra units, or fewer where the small probe shows that they would take more than about
a minute. The evaluations of every method are probed the same way (episodes). MAICQL and IQL
are also probed with ``precision = "bf16"`` (CPU autocast) on the same data, from a tenth of
the fp32 budget: a CPU without bf16 instructions emulates it at many times the fp32 cost. The
probes of the offline learners evaluate only at their end; the full budget's evaluations
every ``eval_every`` steps are added at the per-episode cost that the learner's own
evaluation job measured.

Every job of the full preset then costs ``intercept + work × seconds_per_unit`` of its stage;
the benchmark prints, per stage, the rate, one job and all jobs, and the totals: core-hours,
the wall time on this machine's cores (at least the sum over the cores, at least the longest
chain), and the longest chain of jobs (the wall time on a cluster with a core per job).
Learning curves are not measured here: a budget's cost assumes its rate stays what it was at
the probe's size (SAC's replay buffer sampling does not grow with its size; the checkpoints'
buffer copies, every ``checkpoint_every`` transitions, are not in the probe).
"""

from __future__ import annotations

import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from study.executors import SerialBackend, run_graph
from study.pipeline import (
    Job,
    StudyConfig,
    build_jobs,
    evaluation_cost_group,
    load_study,
    run_job,
)

# The budget setting of each stage, its small probe and how many units the large probe adds
# at most (--quick: half). SAC learns only after 5000 random joint transitions, so both expert
# probes are past that, and the rate is the learning one.
PROBES: dict[str, tuple[str, int, int]] = {
    "greedy-tuning": ("episodes", 2, 8),  # validation episodes per cruise speed
    "expert": ("steps", 6_000, 3_000),
    "gail": ("steps", 6_000, 3_000),
    "dataset": ("episodes", 4, 8),
    "maicql": ("steps", 100, 150),
    "iql": ("steps", 500, 1_000),
    "bc": ("steps", 1_000, 2_000),
}
EVALUATION_PROBE = (1, 3)  # episodes per seed
BF16_STAGES = ("maicql", "iql")  # the learners with a precision setting
# bf16 probes start at a tenth of the fp32 budget: without bf16 instructions (AVX2) autocast
# emulates it, and a step can cost 20 times a fp32 one.
BF16_SMALL_FRACTION = 10
# The large probe's extra units are cut to about this many seconds of work where the small
# probe shows a unit to be that dear (--quick: a third).
EXTRA_WORK_S = 60.0
OFFLINE_METHODS = {"maicql": "MAICQL", "iql": "IQL", "bc": "BC"}  # stage: its method


@dataclass(frozen=True)
class Rate:
    """A stage's cost model: ``fixed_s + units × s_per_unit`` seconds for one job."""

    s_per_unit: float
    fixed_s: float

    def seconds(self, units: int) -> float:
        return max(0.0, self.fixed_s + units * self.s_per_unit)


def fit_rate(small: tuple[int, float], large: tuple[int, float]) -> Rate:
    """The line through two probes, each (units, wall seconds)."""
    (u1, w1), (u2, w2) = small, large
    if u2 <= u1:
        raise ValueError(f"the large probe must have more units than the small ({u2} <= {u1})")
    slope = max(0.0, (w2 - w1) / (u2 - u1))  # noise cannot make a job cheaper when longer
    return Rate(slope, w1 - u1 * slope)


def extra_units(stage: str, small: tuple[int, float], quick: bool,
                known_fixed_s: float = 0.0) -> int:
    """How many units the large probe adds to the small one: the stage's most, fewer where the
    small probe (units, wall; less a fixed cost known from another probe) says that would be
    more than ``EXTRA_WORK_S`` of work."""
    most = PROBES[stage][2] // (2 if quick else 1)
    units, wall = small
    per_unit = max(wall - known_fixed_s, 1e-9) / units  # at most the true cost: wall ≥ work
    budget_s = EXTRA_WORK_S / (3 if quick else 1)
    return max(1, min(most, int(budget_s / per_unit)))


def probe_config(preset: StudyConfig, budgets: Mapping[str, int], episodes: int,
                 precision: str | None = None) -> StudyConfig:
    """The preset on its first scenario and seed, with the stages' budgets ``budgets``,
    ``episodes`` evaluation episodes, and ``precision`` for ``BF16_STAGES`` if given."""
    stages: dict[str, dict[str, Any]] = {k: dict(v) for k, v in preset.stages.items()}
    for stage, units in budgets.items():
        settings = stages.setdefault(stage, {})
        settings[PROBES[stage][0]] = units
        if "eval_every" in settings:  # evaluate only at the end, as the full budget's last
            settings["eval_every"] = 0
    if precision is not None:
        for stage in BF16_STAGES:
            stages.setdefault(stage, {})["precision"] = precision
    return preset.model_copy(update={"name": "probe", "seeds": preset.seeds[:1],
                                     "scenarios": preset.scenarios[:1], "episodes": episodes,
                                     "stages": stages})


def _measured(jobs: Sequence[Job]) -> dict[str, tuple[int, float]]:
    import json

    walls: dict[str, tuple[int, float]] = {}
    for job in jobs:
        done = json.loads((job.out_dir / "done.json").read_text())
        walls[job.cost_group] = (job.work, float(done["wall_s"]))
    return walls


def _run(config: StudyConfig, runs: Path, what: str) -> dict[str, tuple[int, float]]:
    """Run the probe's unfinished jobs; {cost group: (units, wall seconds)} of all its jobs."""
    print(f"  probing {what} …", flush=True)
    jobs = build_jobs(config, runs)
    failed = run_graph([j for j in jobs if not j.done], SerialBackend(), run_job,
                       progress=False)
    if failed:
        raise RuntimeError(f"a probe job failed: {next(iter(failed.values()))}")
    return _measured(jobs)


def measure(preset: StudyConfig, quick: bool) -> dict[str, dict[str, Rate]]:
    """{precision: {cost group: Rate}}: fp32 for every stage and evaluation, bf16 for
    ``BF16_STAGES``. One runs folder per probe size, so that the bf16 probes reuse the fp32
    probes' experts and datasets (the same budgets, the same keys)."""
    small = {stage: spec[1] for stage, spec in PROBES.items()}
    with tempfile.TemporaryDirectory() as tmp:
        # Imports, compilation and first allocations happen once per process: in a throwaway
        # run of every code path (the smoke preset), not in the first probe they would inflate.
        smoke = load_study("smoke")
        _run(smoke.model_copy(update={"scenarios": smoke.scenarios[:1]}), Path(tmp) / "warm-up",
             "nothing, warming up (the smoke preset, not timed)")
        size0, size1 = Path(tmp) / "small", Path(tmp) / "large"
        walls0 = _run(probe_config(preset, small, EVALUATION_PROBE[0]), size0,
                      "fp32, small budgets")
        large = {s: n + extra_units(s, walls0[s], quick) for s, n in small.items()}
        walls1 = _run(probe_config(preset, large, EVALUATION_PROBE[1]), size1,
                      "fp32, large budgets")
        fp32 = {group: fit_rate(walls0[group], walls1[group]) for group in walls0}
        small16 = {**small, **{s: max(1, small[s] // BF16_SMALL_FRACTION) for s in BF16_STAGES}}
        bf16_0 = _run(probe_config(preset, small16, EVALUATION_PROBE[0], "bf16"), size0,
                      "bf16, small budgets")
        large16 = {**large, **{s: small16[s] + extra_units(s, bf16_0[s], quick,
                                                           fp32[s].fixed_s)
                               for s in BF16_STAGES}}
        bf16_1 = _run(probe_config(preset, large16, EVALUATION_PROBE[1], "bf16"), size1,
                      "bf16, large budgets")
        bf16 = {s: fit_rate(bf16_0[s], bf16_1[s]) for s in BF16_STAGES}
    return {"fp32": fp32, "bf16": bf16}


def in_training_evaluation_s(job: Job, rates: Mapping[str, Rate]) -> float:
    """The evaluations an offline learner runs every ``eval_every`` steps before its last
    (which the probe's fixed cost holds), at its method's measured seconds per episode."""
    settings = getattr(job.context, "settings", {})
    every = int(settings.get("eval_every") or 0)
    if not every or job.stage not in OFFLINE_METHODS:
        return 0.0
    evaluations = max(0, job.work // every - 1)
    group = evaluation_cost_group(OFFLINE_METHODS[job.stage], job.spec["scenario_source"])
    per_episode = rates[group].s_per_unit
    return evaluations * int(settings.get("eval_episodes", 10)) * per_episode


def project(jobs: Sequence[Job], rates: Mapping[str, Rate]) -> dict[str, float]:
    """Each job's projected seconds."""
    return {job.key: rates[job.cost_group].seconds(job.work)
            + in_training_evaluation_s(job, rates) for job in jobs}


def longest_chain(jobs: Sequence[Job], seconds: Mapping[str, float]) -> float:
    """The longest path of ``needs`` through the jobs (upstream jobs first), in seconds."""
    finish: dict[str, float] = {}
    for job in jobs:
        finish[job.key] = seconds[job.key] + max((finish[n] for n in job.needs if n in finish),
                                                 default=0.0)
    return max(finish.values(), default=0.0)


def _hours(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:.0f} s"
    if seconds < 3600:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.2f} h"


UNITS = {"expert": "transitions", "gail": "transitions", "dataset": "episodes",
         "maicql": "steps", "iql": "steps", "bc": "steps"}  # the rest: evaluation episodes


def rate_text(group: str, rate: Rate) -> str:
    """Units/s where a unit is short (transitions, gradient steps), else seconds per unit."""
    unit = UNITS.get(group, "episode")
    if rate.s_per_unit == 0:  # the larger probe took no longer: lost in the fixed cost's noise
        return "too small to measure"
    if rate.s_per_unit < 0.5:
        return f"{1 / rate.s_per_unit:,.1f} {unit}/s"
    return f"{rate.s_per_unit:.2f} s per {unit.rstrip('s')}"


def table(jobs: Sequence[Job], rates: dict[str, dict[str, Rate]], cores: int) -> str:
    """The per-stage table (fp32 rows, then the bf16 rows of ``BF16_STAGES``) and the totals,
    in fp32 and with those stages in bf16."""
    stages = list(dict.fromkeys(j.cost_group for j in jobs))
    lines = ["| stage | jobs | units per job | rate | intercept s | one job | all jobs |",
             "|---|---|---|---|---|---|---|"]
    for precision in ("fp32", "bf16"):
        chosen = {**rates["fp32"], **(rates["bf16"] if precision == "bf16" else {})}
        for group in stages:
            rate = rates[precision].get(group)
            if rate is None:
                continue
            members = [j for j in jobs if j.cost_group == group]
            each = list(project(members, chosen).values())
            label = group if precision == "fp32" else f"{group} (bf16)"
            lines.append(f"| {label} | {len(members)} | {members[0].work} | "
                         f"{rate_text(group, rate)} | {rate.fixed_s:.1f} | "
                         f"{_hours(max(each))} | {_hours(sum(each))} |")
    for precision in ("fp32", "bf16"):
        chosen = dict(rates["fp32"])
        if precision == "bf16":
            chosen.update(rates["bf16"])
        seconds = project(jobs, chosen)
        total, chain = sum(seconds.values()), longest_chain(jobs, seconds)
        what = "fp32" if precision == "fp32" else f"bf16 for {', '.join(BF16_STAGES)}"
        lines.append(f"  {what}: {total / 3600:.1f} core-hours; on {cores} cores at least "
                     f"{_hours(max(total / cores, chain))}; a cluster with a core per job: "
                     f"{_hours(chain)} (the longest chain)")
    return "\n".join(lines)


def run(quick: bool = False, preset: str = "paper") -> None:
    from study.machine import describe_machine

    config = load_study(preset)
    machine = describe_machine()
    print(f"== What the {preset} preset costs, per stage{' (quick)' if quick else ''}: "
          f"{machine['cpu']}, {machine['cores']} cores, one torch thread per job ==")
    rates = measure(config, quick)
    with tempfile.TemporaryDirectory() as tmp:
        jobs = build_jobs(config, Path(tmp))
    for measured in rates.values():
        measured.update(other_scenarios(jobs, measured, config.scenarios[0]))
    print(table(jobs, rates, int(machine["cores"])))


def other_scenarios(jobs: Sequence[Job], rates: Mapping[str, Rate],
                    probed: str) -> dict[str, Rate]:
    """The probes run the preset's first scenario only: each other scenario's evaluations are
    projected at the rate measured for the same method there (close for scenarios of one size,
    as calm and turbulent; a scenario of another size needs its own probe, ``--preset`` with
    it first)."""
    found = {}
    for job in jobs:
        method = getattr(job.context, "method", None)
        if method is not None and job.cost_group not in rates:
            same = rates.get(evaluation_cost_group(method, probed))
            if same is not None:
                found[job.cost_group] = same
    return found

