"""The evaluation protocol's parts of the report (docs/design.md, "The evaluation protocol").

- which episodes every number is on (the test set; a validation study says so);
- the scripted baselines tuned on validation episodes beside their defaults, and the tuned
  controller as the reference a learner is "ahead of";
- the mean beside the IQM where the trimming hides a tail (net profit, collisions), and the
  share of episodes with a collision;
- the power of the comparison: the smallest difference its seeds × episodes can detect;
- the share of the controller-to-plan gap each learner closes, where the plan leads;
- each method's decision time per step beside its score, in a file of its own (``costs.md``:
  timings depend on the machine and the load, the report itself does not);
- the findings in words, generated from the test-set tables (``findings``), so that a rerun
  that changes the ranking changes the sentences (the README quotes them; a test checks).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from study.document import Block, Bullets, Heading, Paragraph, Table, interval_cell
from study.paired import paired, paired_differences
from study.results import score_matrix
from study.stats import (
    DETECTABLE_Z,
    VarianceComponents,
    bootstrap_mean,
    detectable_difference,
    seeds_needed,
    variance_components,
)

if TYPE_CHECKING:
    from study.study_runs import StudyRuns

REFERENCE_METHOD = "LNS plan"  # the optimisation reference every method is measured against
DEFAULT_CONTROLLER = "greedy controller"
TUNED_CONTROLLER = "greedy controller (tuned)"
NEAREST_CONTROLLER = "nearest-node controller"  # environment v5's scripted choice by distance
# The scripted rules again with the exact assignment (Eqs. 12-13) in place of the greedy
# allocator → the rule itself (study.world.registry's twins)
EXACT_ALLOCATOR_TWINS = {"greedy controller (exact allocator)": DEFAULT_CONTROLLER,
                         "nearest-node controller (exact allocator)": NEAREST_CONTROLLER}
TUNING_STAGE = "greedy-tuning"
FINDINGS_FILE = "findings.md"
TUNING_TABLE = "tuning.csv"  # the tuned baselines' validation grid, beside the report
TUNING_COLUMNS = ("scenario", "seed", "cruise_speed_mps", "validation_net_profit", "chosen")
COSTS_FILE = "costs.md"  # decision time per step beside net profit (machine-dependent)
COSTS_TABLE = "costs.csv"
COSTS_COLUMNS = ("method", "scenario", "net_profit_iqm", "decision_ms_per_step",
                 "environment_ms_per_step", "world_steps")
SIDE_WORDS = {"ahead": "ahead of it", "level": "level with it", "behind": "behind it"}
ONE_POINT = 1.0  # the difference of net profit whose sample size the power section gives
# The controller-to-plan gap is shared out only where the plan leads the controller by more
# than this (net-profit points): below it the share is noise over a small denominator.
MIN_GAP = 2.0


def controller_reference(methods: Sequence[str]) -> str:
    """The controller a learner is measured against: the tuned one where the study has it."""
    return TUNED_CONTROLLER if TUNED_CONTROLLER in methods else DEFAULT_CONTROLLER


def strongest_controller(methods: Sequence[str], table, scenario: str) -> str:
    """The scripted controller of highest net profit (IQM) in ``scenario``: the greedy one
    (tuned where tuned), in environment v5 the nearest-node one, or either with the exact
    allocator. Picked on the report's own episodes, it can only make a learner's lead
    smaller, never larger."""
    present = [m for m in (controller_reference(methods), NEAREST_CONTROLLER,
                           *EXACT_ALLOCATOR_TWINS)
               if m in methods and (m, scenario, "net_profit") in table]
    if not present:
        return controller_reference(methods)
    return max(present, key=lambda m: table[(m, scenario, "net_profit")][0])


def episode_set(config: dict) -> str:
    return str(config.get("episode_set", "test"))


def episodes_paragraph(config: dict) -> Paragraph:
    """Which episodes the numbers are on, and which episodes chose what."""
    chosen = ("The training episodes, the validation episodes (on which every setting, "
              "the trainers' own evaluations and the tuned baselines' parameters were chosen) "
              "and the test episodes are three disjoint sets with their own seed streams "
              "(`study/world/seeding.py`).")
    if episode_set(config) == "validation":
        return Paragraph("**Every number in this report is on validation episodes**: this "
                         "study compares settings, and its figures are for choosing them, "
                         f"not for publishing. {chosen}")
    return Paragraph(f"**Every number in this report is on test episodes**, used for nothing "
                     f"but this report. {chosen}")


# ------------------------------------------------------------------ what the IQM hides


def mean_cells(episodes: pd.DataFrame, method: str, scenario: str) -> tuple[str, str, str]:
    """Net profit's and collisions' plain means [95%] and the share of episodes with at
    least one collision: what the IQM trims away."""
    rows = episodes[(episodes["method"] == method) & (episodes["scenario"] == scenario)]
    cells = []
    for metric in ("net_profit", "collisions"):
        scores = score_matrix(rows, metric)
        cells.append("–" if np.isnan(scores).any() else interval_cell(bootstrap_mean([scores])))
    collisions = rows["collisions"].to_numpy(dtype=float)
    share = "–" if np.isnan(collisions).any() else f"{(collisions > 0).mean():.2f}"
    return cells[0], cells[1], share


MEAN_TITLES = ("Net profit, mean", "Collisions, mean", "Episodes with a collision")


# ------------------------------------------------------------------ the tuned baselines


def _tuning(runs: StudyRuns, scenario: str, seed: int) -> dict | None:
    from study.world.tuning import TUNING_FILE

    folder = runs.stage_dirs.get((TUNING_STAGE, scenario, seed))
    if folder is None or not (folder / TUNING_FILE).exists():
        return None
    return json.loads((folder / TUNING_FILE).read_text(encoding="utf-8"))


def tuning_rows(runs: StudyRuns, scenarios: Sequence[str]) -> list[dict]:
    """Every speed of every tuning job (``tuning.csv``): what was chosen, on what."""
    rows = []
    for scenario in scenarios:
        for seed in runs.config["seeds"]:
            tuning = _tuning(runs, scenario, seed)
            for row in tuning["grid"] if tuning else []:
                rows.append({"scenario": scenario, "seed": seed,
                             "cruise_speed_mps": row["cruise_speed_mps"],
                             "validation_net_profit": row["net_profit"],
                             "chosen": int(row["cruise_speed_mps"] == tuning["chosen"])})
    return rows


def chosen_cruises(rows: Sequence[dict]) -> dict[str, list[float]]:
    """scenario → the tuned controller's cruise speed of each seed, from ``tuning_rows`` (or
    a ``tuning.csv`` read back)."""
    chosen: dict[str, list[float]] = {}
    for row in rows:
        if int(row["chosen"]):
            chosen.setdefault(str(row["scenario"]), []).append(float(row["cruise_speed_mps"]))
    return chosen


def _speeds_text(speeds: Sequence[float]) -> str:
    if speeds and len(set(speeds)) == 1:
        return f"{speeds[0]:g} m/s on every seed"
    return " / ".join(f"{s:g}" for s in speeds) + " m/s (seed by seed)"


def _validation_net_profit(tuning: dict, speed: float) -> float:
    return next(row["net_profit"] for row in tuning["grid"] if row["cruise_speed_mps"] == speed)


def tuned_baseline_section(runs: StudyRuns, scenarios: Sequence[str], table) -> list[Block]:
    """The tuned controller beside the default: the chosen speeds, their validation figures
    and the test figures."""
    rows = []
    for scenario in scenarios:
        tunings = [t for seed in runs.config["seeds"]
                   if (t := _tuning(runs, scenario, seed)) is not None]
        if not tunings:
            continue
        speeds = [float(t["chosen"]) for t in tunings]
        top = max(row["cruise_speed_mps"] for row in tunings[0]["grid"])  # the default's
        default = np.mean([_validation_net_profit(t, top) for t in tunings])
        tuned = np.mean([_validation_net_profit(t, t["chosen"]) for t in tunings])
        test = [interval_cell(table.get((m, scenario, "net_profit"), (math.nan,) * 3))
                for m in (DEFAULT_CONTROLLER, TUNED_CONTROLLER)]
        rows.append((f"`{scenario}`", _speeds_text(speeds),
                     f"{default:.2f} → {tuned:.2f}",
                     *test))
    if not rows:
        return []
    grid = tunings[0]["grid"]
    return [
        Heading(2, "The scripted baselines, tuned"),
        Paragraph(
            "The greedy controller's one free parameter, its cruise speed, is chosen for each "
            "scenario and seed on validation episodes: every speed from "
            f"{grid[0]['cruise_speed_mps']:g} to {grid[-1]['cruise_speed_mps']:g} m/s "
            f"({len(grid)} speeds) on the seed's first {len(tunings[0]['episode_seeds'])} "
            "validation episodes, keeping the highest mean net profit "
            "(`study/world/tuning.py`). The default flies at the scenario's top speed. A "
            "learner is ahead of the controller only if it is ahead of the tuned one. The "
            "LNS plan searches its cruise speeds itself."),
        Table(("Scenario", "Chosen cruise", "Validation mean net profit, default → tuned",
               "Test net profit, default (IQM)", "Test net profit, tuned (IQM)"),
              tuple(rows)),
    ]


# ------------------------------------------------------------------ power


def _components(episodes: pd.DataFrame, method: str, scenario: str) -> VarianceComponents:
    rows = episodes[(episodes["method"] == method) & (episodes["scenario"] == scenario)]
    return variance_components(score_matrix(rows, "net_profit"))


def _mean_components(parts: Sequence[VarianceComponents]) -> VarianceComponents:
    """The typical method's components: each level's variance averaged over the methods."""
    return VarianceComponents(float(np.mean([p.between_seeds for p in parts])),
                              float(np.mean([p.within_seed for p in parts])))


def power_rows(runs: StudyRuns, scenarios: Sequence[str], learners: Sequence[str]
               ) -> list[tuple[str, ...]]:
    """Per scenario: the detectable difference of net profit between two learners and
    between a learner and the controller on the same episodes, and the seeds a 1-point
    difference would need (at the study's episodes per seed)."""
    episodes = runs.table_episodes
    seeds, per_seed = len(runs.config["seeds"]), int(runs.config["episodes"])
    reference = controller_reference(runs.config["methods"])
    rows = []
    for scenario in scenarios:
        present = [m for m in learners if ((episodes["method"] == m)
                                           & (episodes["scenario"] == scenario)).any()]
        if not present:
            continue
        parts = [_components(episodes, m, scenario) for m in present]
        typical = _mean_components(parts)
        pair = [typical, typical]  # two independently trained learners
        differences = [paired_differences(episodes, m, reference, scenario) for m in present]
        paired_parts = [variance_components(d) for d in differences if d is not None]
        cells = [f"`{scenario}`", f"{math.sqrt(typical.between_seeds):.2f}",
                 f"{math.sqrt(typical.within_seed):.2f}",
                 f"{detectable_difference(pair, seeds, per_seed):.2f}",
                 f"{seeds_needed(pair, per_seed, ONE_POINT)}"]
        if paired_parts:
            paired_typical = _mean_components(paired_parts)
            cells += [f"{detectable_difference([paired_typical], seeds, per_seed):.2f}",
                      f"{seeds_needed([paired_typical], per_seed, ONE_POINT)}"]
        else:
            cells += ["–", "–"]
        rows.append(tuple(cells))
    return rows


def power_section(runs: StudyRuns, scenarios: Sequence[str], learners: Sequence[str]
                  ) -> list[Block]:
    rows = power_rows(runs, scenarios, learners)
    if not rows:
        return []
    seeds, per_seed = len(runs.config["seeds"]), int(runs.config["episodes"])
    reference = controller_reference(runs.config["methods"])
    return [
        Heading(2, "What this sample can tell apart"),
        Paragraph(
            f"From the learners' own spread of net profit: its standard deviation between "
            f"seeds (of a seed's true mean) and between the episodes of one seed, the "
            f"smallest true difference of mean net profit that {seeds} seeds × {per_seed} "
            f"episodes find with 80% power in a two-sided test at 5% ({DETECTABLE_Z:.2f} "
            "standard errors, the normal approximation), for two learners trained apart and "
            f"for a learner against the {reference} on the same episodes (the episode's "
            "difficulty cancels); and the seeds, at the same episodes per seed, that a "
            f"difference of {ONE_POINT:g} point would need. With 3 seeds the between-seed "
            "part is itself a rough estimate: read these as sizes, not as exact figures. "
            "Two methods whose difference is below the detectable one and whose intervals "
            "overlap cannot be told apart by this study, which is not evidence that they are "
            "equal."),
        Table(("Scenario", "SD between seeds", "SD between episodes",
               "Detectable, two learners", f"Seeds for {ONE_POINT:g} point, two learners",
               "Detectable, paired with the controller",
               f"Seeds for {ONE_POINT:g} point, paired"), tuple(rows)),
    ]


# ------------------------------------------------------------------ the gap to the plan


def gap_share(table, method: str, controller: str, scenario: str) -> float:
    """(method − controller) / (plan − controller) of net profit (IQM); NaN where the plan
    leads the controller by MIN_GAP or less, or a figure is missing."""
    cells = [table.get((m, scenario, "net_profit"), (math.nan,))[0]
             for m in (method, controller, REFERENCE_METHOD)]
    learner, base, plan = cells
    if any(math.isnan(c) for c in cells) or plan - base <= MIN_GAP:
        return math.nan
    return (learner - base) / (plan - base)


def gap_section(runs: StudyRuns, scenarios: Sequence[str], table, learners: Sequence[str]
                ) -> list[Block]:
    """Per learner and scenario: the share of the controller-to-plan gap it closes, against
    the greedy controller and against the strongest scripted controller."""
    methods = runs.config["methods"]
    greedy = controller_reference(methods)
    columns = [(s, c) for s in scenarios
               for c in dict.fromkeys((greedy, strongest_controller(methods, table, s)))
               if any(not math.isnan(gap_share(table, m, c, s)) for m in learners)]
    if not columns:
        return []
    shown = [*learners, *(m for m in (NEAREST_CONTROLLER,) if m in methods)]
    rows = tuple((method, *("–" if math.isnan(x := gap_share(table, method, c, s))
                            else f"{100 * x:.0f}%" for s, c in columns)) for method in shown)
    return [
        Heading(2, "The gap between the controllers and the plan"),
        Paragraph(
            f"How much of the lead of the {REFERENCE_METHOD} over a scripted controller each "
            "method closes: (method − controller) / (plan − controller), net profit IQM; 0% "
            "is the controller's figure, 100% the plan's, below 0 behind the controller. "
            f"Against the {greedy}, and, where it is stronger, against the strongest scripted "
            f"controller of the scenario; only where the plan leads by more than {MIN_GAP:g} "
            "points."),
        Table(("Method", *(f"`{s}` vs {c}" for s, c in columns)), rows),
    ]


# ------------------------------------------------------------------ decision costs


def cost_rows(runs: StudyRuns, scenarios: Sequence[str], table) -> list[dict]:
    """Per method and scenario: net profit (IQM), the milliseconds its policy took to decide
    one world's step (its ``on_reset`` included) and the simulator's step took (the allocator
    included; NaN for an evaluation from before it was timed), over every seed's evaluation;
    only methods whose evaluations timed their decisions (``timing.json``)."""
    from study.world.evaluate import TIMING_FILE

    rows = []
    for scenario in scenarios:
        for method in runs.config["methods"]:
            seconds = environment = steps = 0.0
            for seed in runs.config["seeds"]:
                folder = runs.evaluate_dirs.get((method, scenario, seed))
                path = folder / TIMING_FILE if folder is not None else None
                if path is None or not path.is_file():
                    continue
                timing = json.loads(path.read_text(encoding="utf-8"))
                seconds += float(timing["decision_s"])
                environment += float(timing.get("environment_s", math.nan))
                steps += float(timing["world_steps"])
            if steps:
                rows.append({"method": method, "scenario": scenario,
                             "net_profit_iqm": table[(method, scenario, "net_profit")][0],
                             "decision_ms_per_step": 1000.0 * seconds / steps,
                             "environment_ms_per_step": 1000.0 * environment / steps,
                             "world_steps": int(steps)})
    return rows


def costs_text(study: str, rows: Sequence[dict], machine: str) -> str:
    """``costs.md``: each method's decision time per step beside its net profit."""
    lines = [f"# Decision costs of the `{study}` study", "",
             "Milliseconds a method's policy took to decide one world's step (all its AUVs' "
             "actions; for the plan its planning at reset and its re-plans included), averaged "
             "over every evaluation step of every seed, with all worlds of a seed decided in "
             "one batch; the milliseconds the simulator's step took (physics, nodes, and "
             "the allocator of Eqs. 12-13: compare a rule with its exact-allocator twin); and "
             "its net profit (IQM, Table I of report.md). Timings depend on "
             "the machine and its load, so they live here and not in the report.", "",
             f"Machine: {machine}.", "",
             "| Method | Scenario | Net profit (IQM) | decision ms per step | simulator ms per "
             "step | Steps timed |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {r['method']} | `{r['scenario']}` | {r['net_profit_iqm']:.2f} | "
              f"{r['decision_ms_per_step']:.3f} | {_ms(r['environment_ms_per_step'])} | "
              f"{r['world_steps']} |" for r in rows]
    return "\n".join(lines) + "\n"


def _ms(value: float) -> str:
    return "–" if math.isnan(value) else f"{value:.3f}"


# ------------------------------------------------------------------ findings


def findings(runs: StudyRuns, scenarios: Sequence[str], table, learners: Sequence[str],
             cruises: dict[str, list[float]]) -> list[str]:
    """One item of up to three sentences per scenario (each under 60 words) on who beats
    whom, from the tables of this report alone (``cruises``: ``chosen_cruises``), so that the
    README can quote them checked."""
    episodes = runs.table_episodes
    where = episode_set(runs.config)
    said = []
    for scenario in scenarios:
        present = [m for m in learners if (m, scenario, "net_profit") in table]
        if not present:
            continue
        reference = strongest_controller(runs.config["methods"], table, scenario)
        best = max(present, key=lambda m: table[(m, scenario, "net_profit")][0])
        best_iqm = table[(best, scenario, "net_profit")][0]
        sentence = (f"`{scenario}` ({where} episodes): the best learner by net profit is "
                    f"{best} ({best_iqm:.2f} IQM)")
        pairs = [paired(m, scenario, d) for m in present
                 if (d := paired_differences(episodes, m, reference, scenario)) is not None]
        if pairs:
            cruise = cruises.get(scenario, [])
            at = f" at {_speeds_text(cruise)}" if reference == TUNED_CONTROLLER and cruise else ""
            groups = {side: [f"{p.method} ({p.mean.point:+.2f} [{p.mean.low:+.2f}, "
                             f"{p.mean.high:+.2f}])" for p in pairs if p.side == side]
                      for side in ("ahead", "level", "behind")}
            parts = [f"{SIDE_WORDS[side]}: {', '.join(names)}" for side, names in groups.items()
                     if names]
            sentence += (f". Against the {reference}{at}, episode for episode (mean Δ net "
                         f"profit [95%]), {'; '.join(parts)}")
        plan = table.get((REFERENCE_METHOD, scenario, "net_profit"))
        if plan is not None and plan[0] and not math.isnan(plan[0]):
            sentence += (f". The best learner reaches {best_iqm / plan[0]:.3f} of the "
                         f"{REFERENCE_METHOD}'s {plan[0]:.2f}")
            share = gap_share(table, best, reference, scenario)
            if not math.isnan(share):
                sentence += f" and closes {100 * share:.0f}% of its lead over the {reference}"
        said.append(sentence + ".")
    return said


def findings_text(study: str, sentences: Sequence[str]) -> str:
    """``findings.md``: the findings as the README quotes them."""
    lines = [f"What the `{study}` study finds (net profit, Eq. 10; generated from its tables):",
             "", *(f"- {s}" for s in sentences)]
    return "\n".join(lines) + "\n"


def findings_section(sentences: Sequence[str]) -> list[Block]:
    if not sentences:
        return []
    return [Heading(2, "Findings"),
            Paragraph("Generated from the tables below (a rerun that changes them changes "
                      "these sentences); \"ahead\" or \"behind\": the interval of the mean "
                      "paired difference excludes 0, \"level\": it does not."),
            Bullets(tuple(sentences))]
