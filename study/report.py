"""The comparison report, written only from the files a study's jobs wrote (never re-runs).

Input: ``runs/<study>/manifest.json`` (the study config and every job's folder). Output, in
``reports/<study>/``: ``results.csv`` (one row per method × scenario × seed, each the mean over
that seed's evaluation episodes), ``episodes.csv``, ``figures/*.png``, ``report.md``, a
self-contained ``report.html`` (the same content, images embedded), ``recordings/*.rrd`` (Rerun),
and the configs that made it (``study.toml``, ``scenarios/*.toml``).

Tables give the interquartile mean over all evaluation episodes of all seeds with a 95%
two-level bootstrap interval (``study.stats``), and each pair of learners' probability of
improvement P(X > Y) of net profit with its interval, with a line per scenario on whether the
paper's ordering holds (docs/design.md, "Statistics").
"""

from __future__ import annotations

import itertools
import json
import math
import platform
import shutil
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import pandas as pd

from study.document import (
    Block,
    Bullets,
    Heading,
    Image,
    Paragraph,
    Table,
    format_number,
    interval_cell,
    to_html,
    to_markdown,
)
from study.machine import git_commit
from study.paired import paired, paired_differences, paired_row, paired_verdict
from study.report_protocol import REFERENCE_METHOD
from study.results import (
    EPISODE_FRAME_COLUMNS,
    PER_SEED_COLUMNS,
    dataset_qualities,
    load_results,
    score_matrix,
    slug,
    write_frame,
)
from study.stats import Interval, improvement_matrix
from study.study_runs import StudyRuns, _read_csv, read_runs, table_mixture
from study.world.config import load_scenario
from study.world.io import copy_file_atomic, csv_text, write_text_atomic
from study.world.metrics import METRIC_NAMES

RESULT_COLUMNS = PER_SEED_COLUMNS

COLUMN_TITLES = {
    "cumulative_reward": "Cumulative reward",
    "repair_rate": "Repair rate",
    "energy_kj": "Energy (kJ)",
    "collisions": "Collisions",
    "net_profit": "Net profit (Eq. 10)",
}

# The paper's Table I (one run each, no spread; units unstated: energy looks like kJ).
PAPER_TABLE_I = (
    ("MAICQL", -753.0, 0.93, 137.39, 1.2),
    ("MAISAC", -783.0, 0.90, 143.57, 2.6),
    ("BC", -1053.0, 0.55, 156.94, 5.5),
    ("GAIL", -1276.52, 0.39, 167.81, 5.7),
)


PACKAGES = ("numpy", "numba", "scipy", "torch", "stable-baselines3", "gymnasium", "pettingzoo",
            "pydantic", "ortools", "cvxpy", "highspy", "rerun-sdk", "matplotlib", "minari")

ONLINE_LEARNERS = {"MAISAC": "expert", "GAIL": "gail"}  # method → stage with its curve
OFFLINE_LEARNERS = {"MAICQL": "maicql", "BC": "bc", "IQL": "iql"}


# ------------------------------------------------------------------ aggregates


Aggregates = dict[tuple[str, str, str], tuple[float, float, float]]


def aggregate(runs: StudyRuns) -> Aggregates:
    """(method, scenario, metric) → (IQM, low, high) over Table I's episodes."""
    table: Aggregates = {}
    for metric in METRIC_NAMES:
        frame = runs.results.intervals(metric, by=("method", "scenario"),
                                       episodes=runs.table_episodes)
        for row in frame.itertuples(index=False):
            table[(row.method, row.scenario, metric)] = (row.iqm, row.low, row.high)
    # Insertion order method-major, as the jobs came (the figures keep it).
    order = list(dict.fromkeys((m, s) for m, s, _ in table))
    return {(m, s, metric): table[(m, s, metric)] for m, s in order for metric in METRIC_NAMES}


# ------------------------------------------------------------------ the report


def _versions() -> str:
    found = []
    for name in PACKAGES:
        try:
            found.append(f"{name} {metadata.version(name)}")
        except metadata.PackageNotFoundError:
            continue
    return ", ".join([f"Python {platform.python_version()}", *found])


def _methods_in_order(runs: StudyRuns) -> list[str]:
    return list(runs.config["methods"])


def _table_i(runs: StudyRuns, table, scenario: str) -> Table:
    """The IQMs of every metric, then the plain means the IQM trims (study.report_protocol)."""
    from study.report_protocol import MEAN_TITLES, mean_cells

    rows = []
    for method in _methods_in_order(runs):
        if (method, scenario, METRIC_NAMES[0]) in table:
            iqms = (interval_cell(table[(method, scenario, m)]) for m in METRIC_NAMES)
            rows.append((method, *iqms, *mean_cells(runs.table_episodes, method, scenario)))
    return Table(("Method", *(f"{COLUMN_TITLES[m]}, IQM" for m in METRIC_NAMES), *MEAN_TITLES),
                 tuple(rows))


def _gap_table(runs: StudyRuns, table, scenarios: list[str]) -> Table | None:
    """Net profit of every method against the LNS plan and against the bound."""
    if not any((REFERENCE_METHOD, s, "net_profit") in table for s in scenarios):
        return None
    rows = []
    for method in _methods_in_order(runs):
        cells = []
        for scenario in scenarios:
            value = table.get((method, scenario, "net_profit"), (math.nan,) * 3)[0]
            for reference in (REFERENCE_METHOD, "bound"):
                ref = table.get((reference, scenario, "net_profit"), (math.nan,) * 3)[0]
                gap = 100.0 * (ref - value) / abs(ref) if ref and not math.isnan(ref) else math.nan
                cells.append("–" if math.isnan(gap) else f"{gap:+.1f}%")
        rows.append((method, *cells))
    header = ["Method"]
    for scenario in scenarios:
        header += [f"{scenario}: gap to plan", f"{scenario}: gap to bound"]
    return Table(tuple(header), tuple(rows))


def ranking_by(table, methods: list[str], scenario: str, metric: str) -> list[str]:
    """The methods with a value of ``metric`` in ``scenario``, best (largest IQM) first; ties
    keep the study's order."""
    have = [m for m in methods if (m, scenario, metric) in table
            and not math.isnan(table[(m, scenario, metric)][0])]
    return sorted(have, key=lambda m: -table[(m, scenario, metric)][0])


def ranking_note(table, methods: list[str], scenario: str) -> str:
    """One sentence: do the paper's reward (Table I's cumulative reward) and Eq. 10's net
    profit rank the methods of ``scenario`` alike? The bound is no executed method."""
    executed = [m for m in methods if m != "bound"]
    by_reward = ranking_by(table, executed, scenario, "cumulative_reward")
    by_profit = ranking_by(table, executed, scenario, "net_profit")
    if by_reward == by_profit:
        return (f"`{scenario}`: the paper's reward and Eq. 10's net profit rank the methods "
                f"alike ({' > '.join(by_profit)}).")
    return (f"`{scenario}`: the paper's reward and Eq. 10's net profit rank the methods "
            f"differently (by the paper's reward {' > '.join(by_reward)}; by net profit "
            f"{' > '.join(by_profit)}), since the paper's R2 pays the repair level every step "
            "and so rewards repairing early, which Eq. 10 does not pay for.")


# ------------------------------------------------------------------ probability of improvement


LEARNERS = (*ONLINE_LEARNERS, *OFFLINE_LEARNERS)  # the trained methods: the matrix's rows
# columns only, for reference
SCRIPTED_REFERENCES = ("greedy controller", "greedy controller (tuned)",
                       "nearest-node controller", REFERENCE_METHOD)
PAPER_ORDER = ("MAICQL", "MAISAC", "BC", "GAIL")  # Table I's repair rates, best first
ORDER_METRICS = {"net_profit": "net profit (the study's main metric)",
                 "repair_rate": "repair rate (Table I's column)"}

Matrix = dict[tuple[str, str], Interval]


def improvement_on(episodes: pd.DataFrame, methods: Sequence[str], scenarios: Sequence[str],
                   metric: str) -> Matrix:
    """P(X > Y) of ``metric`` for every ordered pair of ``methods`` that were evaluated in all
    of ``scenarios``, averaged over those scenarios (rliable's tasks): each score is one
    evaluation episode, resampled seeds then episodes (``study.stats``)."""
    present = [m for m in methods if all(
        ((episodes["method"] == m) & (episodes["scenario"] == s)).any() for s in scenarios)]
    scores = {m: [score_matrix(episodes[(episodes["method"] == m)
                                        & (episodes["scenario"] == s)], metric)
                  for s in scenarios] for m in present}
    return improvement_matrix(scores)


def _probability_text(p: Interval) -> str:
    return "–" if math.isnan(p.point) else f"{p.point:.2f} [{p.low:.2f}, {p.high:.2f}]"


def _probability_cell(p: Interval) -> str:
    told_apart = p.low > 0.5 or p.high < 0.5  # False for NaN
    return f"**{_probability_text(p)}**" if told_apart else _probability_text(p)


def improvement_table(matrix: Matrix, methods: Sequence[str]) -> Table | None:
    """Rows: the learners X; columns: the learners and the scripted references Y; each cell
    P(X > Y) [95% interval], bold where the interval excludes ½."""
    named = {name for pair in matrix for name in pair}
    rows = [m for m in methods if m in LEARNERS and m in named]
    columns = rows + [m for m in methods if m in SCRIPTED_REFERENCES and m in named]
    if not rows or len(columns) < 2:
        return None
    return Table(("P(row > column)", *columns), tuple(
        (x, *("–" if x == y else _probability_cell(matrix[(x, y)]) for y in columns))
        for x in rows))


def ordering_verdict(matrix: Matrix, order: Sequence[str]
                     ) -> tuple[str, list[tuple[str, str, Interval]]]:
    """Whether ``order[0] > order[1] > …`` holds, is contradicted or cannot be told apart, and
    the adjacent pairs that say so. A pair holds when its interval of P(X > Y) lies above ½
    and contradicts when it lies below; the ordering holds when every pair holds and is
    contradicted when any pair contradicts it (a NaN interval tells nothing)."""
    pairs = [(x, y, matrix[(x, y)]) for x, y in itertools.pairwise(order)]
    against = [pair for pair in pairs if pair[2].high < 0.5]
    if against:
        return "is contradicted", against
    unsure = [pair for pair in pairs if not pair[2].low > 0.5]
    if unsure:
        return "cannot be told apart at this sample size", unsure
    return "holds", [min(pairs, key=lambda pair: pair[2].low)]


def ordering_note(matrices: dict[str, Matrix], scenario: str) -> str:
    """One line: the paper's ordering in ``scenario`` on each metric of ``matrices``."""
    named = {name for matrix in matrices.values() for pair in matrix for name in pair}
    order = [m for m in PAPER_ORDER if m in named]
    if len(order) < 2:
        return f"`{scenario}`: fewer than two of the paper's {', '.join(PAPER_ORDER)} here."
    missing = [m for m in PAPER_ORDER if m not in order]
    parts = []
    for metric, matrix in matrices.items():
        verdict, pairs = ordering_verdict(matrix, order)
        said = "; ".join(f"P({x} > {y}) = {_probability_text(p)}" for x, y, p in pairs)
        if verdict == "holds":
            said = f"the least sure pair: {said}"
        parts.append(f"by {ORDER_METRICS.get(metric, metric)} it **{verdict}** ({said})")
    without = f" ({', '.join(missing)} not in this study)" if missing else ""
    return (f"`{scenario}`: the paper's ordering {' > '.join(order)}{without}: "
            f"{'; '.join(parts)}.")


def _improvement_section(runs: StudyRuns, scenarios: list[str], figures: Path) -> list[Block]:
    from study.figures import improvement_figure

    methods = [m for m in _methods_in_order(runs) if m in (*LEARNERS, *SCRIPTED_REFERENCES)]
    if sum(m in LEARNERS for m in methods) < 2:
        return []
    episodes = runs.table_episodes
    blocks: list[Block] = [
        Heading(2, "Probability of improvement"),
        Paragraph(
            "P(X > Y) is the probability that one evaluation episode of the row's method "
            "scores a higher net profit (Eq. 10) than one of the column's, a tie counting one "
            "half (the normalised Mann-Whitney U statistic; Agarwal et al., NeurIPS 2021, and "
            "rliable), over all episodes of all seeds; above 0.5 the row tends to beat the "
            "column. The 95% interval resamples each method on its own, seeds then episodes "
            "within each seed, like the IQM's; **bold**: the interval excludes 0.5. Rows are "
            "the learners; the scripted controller and the plan are columns for reference. "
            "The last table averages P over the scenarios (rliable's tasks)."),
    ]
    matrices = {f"`{s}`": improvement_on(episodes, methods, [s], "net_profit")
                for s in scenarios}
    if len(scenarios) > 1:
        matrices["mean over the scenarios"] = improvement_on(episodes, methods, scenarios,
                                                             "net_profit")
    for name, matrix in matrices.items():
        table = improvement_table(matrix, methods)
        if table is not None:
            blocks += [Heading(3, f"Net profit, {name}"), table]
    learners = [m for m in methods if m in LEARNERS]
    panels = {name.strip("`"): [(f"{x} > {y}", *matrix[(x, y)])
                                for i, x in enumerate(learners) for y in learners[i + 1:]
                                if (x, y) in matrix] for name, matrix in matrices.items()}
    if any(panels.values()):
        improvement_figure(panels, figures / "improvement.png",
                           title="Probability of improvement, net profit")
        blocks.append(Image("figures/improvement.png", "P(X > Y) of net profit for each pair "
                            "of learners (bar: 95% interval; coloured where it excludes 0.5)."))
    ranked = [m for m in PAPER_ORDER if m in methods]
    if len(ranked) >= 2:
        notes = tuple(ordering_note({metric: improvement_on(episodes, ranked, [s], metric)
                                     for metric in ORDER_METRICS}, s) for s in scenarios)
        blocks += [
            Heading(3, "The paper's ordering"),
            Paragraph("Table I orders the repair rate MAICQL > MAISAC > BC > GAIL. An adjacent "
                      "pair holds when its interval of P(X > Y) lies above 0.5 and "
                      "contradicts the ordering when it lies below; the ordering holds when "
                      "every pair holds, is contradicted when any pair contradicts it, and "
                      "otherwise cannot be told apart at this sample size."),
            Bullets(notes),
        ]
    return blocks


# ------------------------------------------------------------------ paired with the controller


def _paired_section(runs: StudyRuns, scenarios: list[str]) -> list[Block]:
    from study.report_protocol import controller_reference

    # scripted, so it flies every method's episodes too; the tuned controller where there is one
    reference = controller_reference(runs.config["methods"])
    episodes = runs.table_episodes
    methods = [m for m in _methods_in_order(runs)
               if m in (*LEARNERS, *SCRIPTED_REFERENCES) and m != reference]
    found = [paired(m, s, d) for m in methods for s in scenarios
             if (d := paired_differences(episodes, m, reference, s)) is not None]
    if not found:
        return []
    rows = tuple(paired_row(pair) for pair in found)
    verdicts = tuple(paired_verdict(s, [p for p in found if p.scenario == s])
                     for s in scenarios if any(p.scenario == s for p in found))
    return [
        Heading(2, f"Against the {reference}, episode for episode"),
        Paragraph(
            f"Every method flies the same episodes (the same episode seeds), and so does the "
            f"scripted {reference}, so each episode's net profit (Eq. 10) can be "
            "compared with the controller's on that very episode: the episode's own "
            "difficulty, which moves every method's score together and makes most of the "
            "seed-to-seed spread of Table I, cancels. Δ is the mean of those differences over "
            "all episodes of all seeds (a plain mean: a missed repair is the episode that "
            "decides the gap, which a trimmed mean would drop), with a 95% bootstrap interval "
            "that resamples seeds, then episodes within each seed, pairs kept together; "
            "**bold**: the interval excludes 0. Per seed: that seed's mean difference."),
        Table(("Method", "Scenario", "Δ net profit [95%]", "Δ per seed", "seeds ahead",
               "episodes ahead"), rows),
        Paragraph(f"Against the {reference} (ahead or behind: the interval excludes "
                  "0; level: it does not; in brackets, the seeds whose mean is ahead):"),
        Bullets(verdicts),
    ]


def _learning_curves(runs: StudyRuns, scenario: str, figures: Path, table) -> list[Block]:
    from study.figures import learning_curve_figure

    # The scripted controller's and the plan's evaluation returns (IQM), as reference lines.
    references = {method: table[(method, scenario, "cumulative_reward")][0]
                  for method in SCRIPTED_REFERENCES
                  if (method, scenario, "cumulative_reward") in table}
    blocks: list[Block] = []
    for title, learners, x_key, y_key, what in (
        ("online", ONLINE_LEARNERS, "env_steps", "episode_return",
         "training-episode return against environment steps"),
        ("offline", OFFLINE_LEARNERS, "gradient_step", "return",
         "evaluation return of the deterministic policy against gradient steps"),
    ):
        curves: dict[str, list[list[tuple[float, float]]]] = {}
        for method, stage in learners.items():
            per_seed = []
            for seed in runs.config["seeds"]:
                folder = runs.stage_dirs.get((stage, scenario, seed))
                rows = _read_csv(folder / "curve.csv") if folder else []
                if rows:
                    per_seed.append([(r[x_key], r[y_key]) for r in rows])
            if per_seed:
                curves[method] = per_seed
        if curves:
            name = f"fig4_{title}_{scenario}.png"
            learning_curve_figure(curves, figures / name, ylabel="return",
                                  xlabel=x_key.replace("_", " "),
                                  title=f"{scenario}: {title} learners", references=references)
            lines = (f"; dashed: the evaluation return of the {' and the '.join(references)}"
                     if references else "")
            blocks.append(Image(f"figures/{name}", f"Fig. 4 ({scenario}, {title} learners): "
                                f"{what}; mean over seeds, band min–max{lines}."))
    return blocks


def _trajectories(runs: StudyRuns, scenario: str, out_dir: Path, label: str) -> list[Block]:
    from study.figures import trajectory_figure
    from study.world.trace import load_trace

    seed = runs.config["seeds"][0]
    traces = {}
    for method in _methods_in_order(runs):
        folder = runs.evaluate_dirs.get((method, scenario, seed))
        if folder is not None and (folder / "trace0.npz").exists():
            traces[method] = load_trace(folder / "trace0.npz")
    if not traces:
        return []
    config = load_scenario(out_dir / "scenarios" / f"{scenario}.toml")  # as the study ran it
    name = f"{label}_trajectories_{scenario}.png"
    trajectory_figure(traces, config, out_dir / "figures" / name,
                      title=f"{scenario}: first evaluation episode, seed {seed}")
    return [Image(f"figures/{name}", f"{label.capitalize()} ({scenario}): AUV paths of each "
                  "method over the current field (colour: current speed), nodes by final state.")]


def _copy_recordings(runs: StudyRuns, out_dir: Path) -> list[str]:
    target = out_dir / "recordings"
    shutil.rmtree(target, ignore_errors=True)
    copied = []
    for (method, scenario, _seed), folder in sorted(runs.evaluate_dirs.items()):
        for rrd in sorted(folder.glob("episode*.rrd")):
            name = f"{slug(method)}_{scenario}_{rrd.stem}.rrd"
            target.mkdir(parents=True, exist_ok=True)
            copy_file_atomic(rrd, target / name)
            copied.append(f"recordings/{name}")
    return copied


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


def _device_note(runs: StudyRuns) -> str:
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


def _training_reward_note(config: dict[str, Any]) -> str:
    """What the learners trained with, where it differs from what they are scored by."""
    from study.world.rewards import get_designed_reward
    from study.world.rewards.designed import DEFAULT_DESIGNED_REWARD, RENAMED_REWARDS

    name = config.get("reward", DEFAULT_DESIGNED_REWARD)
    name = RENAMED_REWARDS.get(name, name)  # a manifest from before the rename
    if name == DEFAULT_DESIGNED_REWARD:
        reward = "the paper's reward (Eqs. 15-19), the one every evaluation uses"
    else:
        description = get_designed_reward(name).description
        reward = (f"the designed reward `{name}` — {description} — not the paper's; every "
                  "evaluation and every number in the tables uses the paper's reward "
                  "(Eqs. 15-19)")
    fill = {"random": "uniform random actions",
            "greedy": "the scripted greedy controller with noise (a demonstration warm start)"}
    methods = config.get("methods") or ("MAISAC", *OFFLINE_LEARNERS, "GAIL")
    online = [(stage, m) for m, stage in ONLINE_LEARNERS.items() if m in methods]
    warmups = [f"{method}'s {fill[config.get('stages', {}).get(stage, {}).get('warmup', 'random')]}"
               for stage, method in online]
    offline = [m for m in OFFLINE_LEARNERS if m in methods]
    learners = (f" (which {', '.join(offline[:-1])}{' and ' if len(offline) > 1 else ''}"
                f"{offline[-1]} {'learns' if len(offline) == 1 else 'learn'} from)"
                if offline else "")
    penalty = (config.get("stages", {}).get("gail", {}).get("discriminator", {})
               .get("gradient_penalty", 0.0))
    penalised = (f" (each with a gradient penalty, λ = {penalty:g}: Gulrajani et al. 2017, as "
                 "in DAC)" if penalty else "")
    gail = (f" GAIL's generators learn from their discriminators{penalised}."
            if "GAIL" in methods else "")
    return (f"Training reward: the MAISAC expert trained with, and its dataset{learners} "
            f"records, {reward}.{_dataset_note(config)}{gail} Replay buffers before learning "
            f"starts: {'; '.join(warmups)}.")


def _dataset_note(config: dict[str, Any]) -> str:
    """Which episodes the one dataset holds, where it is not the default mixture (a ladder's
    mixtures have a section of their own)."""
    from rl.dataset import MIXTURE_NOTES

    mixture = config.get("stages", {}).get("dataset", {}).get("mixture", "expert")
    if config.get("mixtures") or mixture == "expert":
        return ""
    return f" The dataset is the `{mixture}` mixture: {MIXTURE_NOTES[mixture]}."


def write_report(manifest_path: Path, out_dir: Path) -> Path:
    """Write the study's report folder from its manifest; returns ``out_dir``."""
    from study.figures import metric_bars_figure
    from study.report_protocol import (
        COSTS_COLUMNS,
        COSTS_FILE,
        COSTS_TABLE,
        FINDINGS_FILE,
        TUNING_COLUMNS,
        TUNING_TABLE,
        chosen_cruises,
        cost_rows,
        costs_text,
        episode_set,
        episodes_paragraph,
        findings,
        findings_section,
        findings_text,
        gap_section,
        power_section,
        tuned_baseline_section,
        tuning_rows,
    )

    runs = read_runs(manifest_path)
    out_dir = Path(out_dir)
    figures = out_dir / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    config = runs.config
    scenarios = list(config["scenarios"])
    table = aggregate(runs)

    per_seed = runs.results.per_seed
    episodes = runs.results.episodes
    write_text_atomic(out_dir / "results.csv", csv_text(per_seed.to_dict("records"),
                                                        RESULT_COLUMNS))
    write_text_atomic(out_dir / "episodes.csv", csv_text(episodes.to_dict("records"),
                                                         EPISODE_FRAME_COLUMNS))
    write_frame(per_seed, out_dir / "results.parquet")
    write_frame(episodes, out_dir / "episodes.parquet")
    copy_file_atomic(runs.study_dir / "study.toml", out_dir / "study.toml")
    for name, text in runs.scenario_toml.items():
        write_text_atomic(out_dir / "scenarios" / f"{name}.toml", text)

    seeds = config["seeds"]
    blocks: list[Block] = [
        Heading(1, f"Study `{config['name']}`"),
        Paragraph(
            f"{len(config['methods'])} methods × {len(scenarios)} scenarios × {len(seeds)} "
            f"seeds ({', '.join(map(str, seeds))}), {config['episodes']} "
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
        Paragraph(_training_reward_note(config)),
    ]
    learners = [m for m in _methods_in_order(runs) if m in LEARNERS]
    tuning = tuning_rows(runs, scenarios)
    if tuning:
        write_text_atomic(out_dir / TUNING_TABLE, csv_text(tuning, TUNING_COLUMNS))
    found = findings(runs, scenarios, table, learners, chosen_cruises(tuning))
    write_text_atomic(out_dir / FINDINGS_FILE, findings_text(config["name"], found))
    blocks += findings_section(found)
    blocks += [
        Heading(2, "Table I: every method, both scenarios"),
        Paragraph("Each metric's IQM [95%], then the plain means of net profit and collisions "
                  "[95%], which the IQM's trimming would hide (a rare collision or missed "
                  "repair falls in the trimmed quarter), and the share of episodes with at "
                  "least one collision."),
    ]
    for scenario in scenarios:
        blocks += [Heading(3, f"Scenario `{scenario}`"), _table_i(runs, table, scenario)]
    blocks += [
        Heading(3, "The paper's Table I, for comparison"),
        Paragraph("One run each, no spread reported; absolute values depend on constants the "
                  "paper does not state, so compare orderings and ratios, not numbers."),
        Table(("Method", "Cumulative reward", "Repair rate", "Energy", "Collisions"),
              tuple((n, f"{r:g}", f"{m:g}", f"{e:g}", f"{c:g}")
                    for n, r, m, e, c in PAPER_TABLE_I)),
    ]
    blocks += [
        Heading(3, "The two objectives' rankings (IQM)"),
        Bullets(tuple(ranking_note(table, _methods_in_order(runs), s) for s in scenarios)),
    ]
    blocks += tuned_baseline_section(runs, scenarios, table)
    blocks += _improvement_section(runs, scenarios, figures)
    blocks += _paired_section(runs, scenarios)
    blocks += gap_section(runs, scenarios, table, learners)
    costs = cost_rows(runs, scenarios, table)
    if costs:
        write_text_atomic(out_dir / COSTS_TABLE, csv_text(costs, COSTS_COLUMNS))
        from study.machine import machine_summary

        machines = "; then ".join(machine_summary(m) for m in runs.machines) or "not recorded"
        write_text_atomic(out_dir / COSTS_FILE, costs_text(config["name"], costs, machines))
        blocks += [Paragraph(f"Each method's decision time per step, beside its net profit: "
                             f"[{COSTS_FILE}]({COSTS_FILE}) (measured on the machine that ran "
                             "the evaluations, so kept out of this report).")]
    blocks += power_section(runs, scenarios, learners)
    gaps = _gap_table(runs, table, scenarios)
    if gaps is not None:
        blocks += [
            Heading(2, "Gap to the optimisation reference"),
            Paragraph("Net profit (IQM) below the LNS plan and below the bound, in % of "
                      "the reference; negative: better than the reference."),
            gaps,
        ]
    bars = [{"method": m, "scenario": s, "metric": metric, "iqm": v[0], "low": v[1],
             "high": v[2]} for (m, s, metric), v in table.items()]
    metric_bars_figure(bars, figures / "metrics.png")
    blocks += [Image("figures/metrics.png", "Every metric by method and scenario (IQM, 95% "
                     "bootstrap interval).")]
    curves = [b for s in scenarios for b in _learning_curves(runs, s, figures, table)]
    if curves:
        blocks += [Heading(2, "Fig. 4: learning curves"), *curves]
    for number, scenario in enumerate(scenarios, start=5):  # the paper's Figs. 5 and 6
        pictures = _trajectories(runs, scenario, out_dir, f"fig{number}")
        if pictures:
            blocks += [Heading(2, f"Fig. {number}: trajectories, `{scenario}`"), *pictures]
    blocks += _solver_comparison(runs, table, scenarios)
    blocks += _data_ladder(runs, scenarios, figures)
    recordings = _copy_recordings(runs, out_dir)
    if recordings:
        blocks += [
            Heading(2, "Rerun recordings"),
            Paragraph(f"The first evaluation episode of seed {seeds[0]} of every method and "
                      "scenario: `python -m study inspect "
                      f"reports/{config['name']}/recordings` opens them (or `rerun FILE.rrd`)."),
            Bullets(tuple(f"`{r}`" for r in recordings)),
        ]
    blocks += [
        Heading(2, "Provenance"),
        Bullets((
            "Study config: `study.toml`; scenario configs: `scenarios/*.toml` (beside this "
            "file); every job's own config: `job.json` in its folder under "
            f"`runs/{config['name']}/`.",
            "Per-episode results: `episodes.csv`; per-seed results: `results.csv`.",
            f"Code: git commit {runs.git_commit} when the study ran; the report was written "
            f"at {git_commit()}.",
            f"Packages: {_versions()}.",
            _machine_note(runs.machines),
            _device_note(runs),
        )),
    ]
    write_text_atomic(out_dir / "report.md", to_markdown(blocks))
    write_text_atomic(out_dir / "report.html",
                      to_html(blocks, f"Study {config['name']}", out_dir))
    return out_dir


def findings_of_report(folder: Path) -> str:
    """The findings a written report folder states (``findings.md``), generated again from its
    own ``episodes.csv``, ``study.toml`` and ``tuning.csv``: the check of the sentences that the
    README quotes (tests/study/test_findings.py)."""
    from study.report_protocol import TUNING_TABLE, chosen_cruises, findings, findings_text

    results = load_results(folder)
    runs = StudyRuns(results, {}, table_mixture(results.config), {}, {}, "", [])
    tuning_path = Path(folder) / TUNING_TABLE
    tuning = pd.read_csv(tuning_path).to_dict("records") if tuning_path.exists() else []
    learners = [m for m in _methods_in_order(runs) if m in LEARNERS]
    sentences = findings(runs, list(results.config["scenarios"]), aggregate(runs), learners,
                         chosen_cruises(tuning))
    return findings_text(results.config["name"], sentences)


def _solver_comparison(runs: StudyRuns, table, scenarios: list[str]) -> list[Block]:
    methods = [m for m in (*SCRIPTED_REFERENCES, "bound")
               if any((m, s, "net_profit") in table for s in scenarios)]
    if len(methods) < 2:
        return []
    rows = tuple((m, *(interval_cell(table.get((m, s, "net_profit"), (math.nan,) * 3))
                       for s in scenarios)) for m in methods)
    return [
        Heading(2, "Solver comparison"),
        Paragraph("Net profit (IQM, 95% interval) of the scripted allocation controller "
                  "(Eqs. 12-13 each step; at its default and its tuned cruise speed), the "
                  "clairvoyant plan and its bound. The solvers' "
                  "own benchmarks against published instances: `nox -s bench -- solvers`."),
        Table(("Method", *scenarios), rows),
    ]


LADDER_METRICS = ("normalised_score", "repair_rate", "net_profit")
LADDER_TITLES = {"normalised_score": "Normalised score", "repair_rate": "Repair rate",
                 "net_profit": "Net profit"}


def _data_ladder(runs: StudyRuns, scenarios: list[str], figures: Path) -> list[Block]:
    """When conservatism pays: every offline learner on every dataset mixture."""
    from study.figures import metric_bars_figure

    mixtures = list(runs.config.get("mixtures") or [])
    if not mixtures:
        return []
    episodes = runs.results.episodes
    learned = episodes[episodes["mixture"] != ""]
    references = episodes[(episodes["mixture"] == "")
                          & episodes["method"].isin(["MAISAC", "greedy controller",
                                                     REFERENCE_METHOD, "random"])]
    intervals = {metric: runs.results.intervals(metric, episodes=learned)
                 for metric in LADDER_METRICS}
    reference_intervals = {metric: runs.results.intervals(metric, episodes=references)
                           for metric in LADDER_METRICS}
    learners = list(dict.fromkeys(learned["method"]))
    data = dataset_qualities(runs.results.jobs)
    blocks: list[Block] = [
        Heading(2, "The data ladder: when does conservatism pay?"),
        Paragraph(
            f"{', '.join(learners)} trained on each dataset mixture of the same expert "
            f"({', '.join(f'`{m}`' for m in mixtures)}; `rl/dataset/collection.py` says how "
            "each is made) and evaluated like every other method. The normalised score is "
            "100·(R − R_random)/(R_expert − R_random), with R the episode's cumulative reward "
            "(the paper's reward) and the two references the dataset of the same scenario "
            "and seed stores (the expert's and a random policy's mean return on its "
            "reference episodes): 0 is random, 100 the expert. Cells: IQM over all episodes "
            "of all seeds, 95% bootstrap interval (seeds, then episodes). The last rows "
            "score the methods that learnt from no dataset on the same scale. The data "
            "column is the rung itself: the dataset's own normalised return (its episodes' "
            "mean return under the paper's reward, from the recorded reward terms), the mean "
            "over seeds with their range; – where the terms are unknown (`replay` reads "
            "rewards out of the expert's replay buffer)."),
    ]
    for scenario in scenarios:
        rows = []
        for mixture in mixtures:
            quality = _data_cell(data, scenario, mixture)
            for learner in learners:
                cells = [_ladder_cell(intervals[m], learner, scenario, mixture)
                         for m in LADDER_METRICS]
                if any(c != "–" for c in cells):
                    rows.append((f"`{mixture}`", quality, learner, *cells))
        for method in dict.fromkeys(references["method"]):
            cells = [_ladder_cell(reference_intervals[m], method, scenario, "")
                     for m in LADDER_METRICS]
            rows.append(("(none)", "–", method, *cells))
        blocks += [Heading(3, f"Scenario `{scenario}`"),
                   Table(("Mixture", "Data (normalised)", "Method",
                          *(LADDER_TITLES[m] for m in LADDER_METRICS)), tuple(rows))]
    bars = [{"metric": f"{row.scenario}: normalised score", "scenario": row.mixture,
             "method": row.method, "iqm": row.iqm, "low": row.low, "high": row.high}
            for row in intervals["normalised_score"].itertuples(index=False)]
    if bars:
        metric_bars_figure(bars, figures / "ladder.png",
                           title="Normalised score by dataset mixture (0 random, 100 expert)")
        blocks.append(Image("figures/ladder.png", "The data ladder: each offline learner's "
                            "normalised score (IQM, 95% bootstrap interval) on each dataset "
                            "mixture, per scenario."))
    return blocks


def _data_cell(data: pd.DataFrame, scenario: str, mixture: str) -> str:
    values = data[(data["scenario"] == scenario) & (data["mixture"] == mixture)][
        "normalised_return"].dropna()
    if values.empty:
        return "–"
    mean, low, high = (format_number(v) for v in (values.mean(), values.min(), values.max()))
    return f"{mean} ({low}–{high})"


def _ladder_cell(frame: pd.DataFrame, method: str, scenario: str, mixture: str) -> str:
    found = frame[(frame["method"] == method) & (frame["scenario"] == scenario)
                  & (frame["mixture"] == mixture)]
    if found.empty:
        return "–"
    row = found.iloc[0]
    return interval_cell((row["iqm"], row["low"], row["high"]))
