"""The report's comparisons of methods two at a time: the probability of improvement P(X > Y)
of each pair of learners (with the paper's ordering tested on it), and every method against
the scripted controller on the very same episodes."""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import pandas as pd

from study.document import Block, Bullets, Heading, Image, Paragraph, Table
from study.paired import paired, paired_differences, paired_row, paired_verdict
from study.report.inputs import LEARNERS, SCRIPTED_REFERENCES, ReportInputs
from study.report_protocol import EXACT_ALLOCATOR_TWINS, controller_reference
from study.results import score_matrix
from study.stats import Interval, improvement_matrix

PAPER_ORDER = ("MAICQL", "MAISAC", "BC", "GAIL")  # Table I, best first on each column
# The metrics the paper's ordering is tested on, the study's main one and Table I's four
# columns: metric → (its short name, how the note names it).
ORDER_METRICS = {"net_profit": ("net profit", "net profit (the study's main metric)"),
                 "repair_rate": ("repair rate", "repair rate (Table I's column)"),
                 "cumulative_reward": ("cumulative reward",
                                       "cumulative reward (Table I's column)"),
                 "energy_kj": ("energy", "energy, less is better (Table I's column)"),
                 "collisions": ("collisions", "collisions, fewer is better (Table I's column)")}
LOWER_IS_BETTER = frozenset({"energy_kj", "collisions"})  # better is less

Matrix = dict[tuple[str, str], Interval]


def improvement_on(episodes: pd.DataFrame, methods: Sequence[str], scenarios: Sequence[str],
                   metric: str) -> Matrix:
    """P(X better than Y) of ``metric`` for every ordered pair of ``methods`` that were
    evaluated in all of ``scenarios``, averaged over those scenarios (rliable's tasks): each
    score is one evaluation episode, resampled seeds then episodes (``study.stats``). Better is
    higher, or lower for the metrics of ``LOWER_IS_BETTER``."""
    present = [m for m in methods if all(
        ((episodes["method"] == m) & (episodes["scenario"] == s)).any() for s in scenarios)]
    sign = -1.0 if metric in LOWER_IS_BETTER else 1.0
    scores = {m: [sign * score_matrix(episodes[(episodes["method"] == m)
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
    parts, reversed_on = [], []
    for metric, matrix in matrices.items():
        verdict, pairs = ordering_verdict(matrix, order)
        said = "; ".join(f"P({x} > {y}) = {_probability_text(p)}" for x, y, p in pairs)
        if verdict == "holds":
            said = f"the least sure pair: {said}"
        short, named = ORDER_METRICS.get(metric, (metric, metric))
        if verdict == "is contradicted":
            reversed_on.append(", ".join(f"{y} over {x}" for x, y, _ in pairs) + f" by {short}")
        parts.append(f"by {named} it **{verdict}** ({said})")
    without = f" ({', '.join(missing)} not in this study)" if missing else ""
    reversal = (f" Reversed against the paper here: {'; '.join(reversed_on)}."
                if reversed_on else "")
    return (f"`{scenario}`: the paper's ordering {' > '.join(order)}{without}: "
            f"{'; '.join(parts)}.{reversal}")


def improvement_section(report: ReportInputs) -> list[Block]:
    """P(X > Y) of net profit for every pair of learners (and against the scripted references),
    per scenario and over them, its figure, and the paper's ordering tested on it."""
    from study.figures import improvement_figure

    runs, scenarios, figures = report.runs, report.scenarios, report.figures
    methods = [m for m in report.methods if m in (*LEARNERS, *SCRIPTED_REFERENCES)]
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
            Paragraph("Table I orders MAICQL > MAISAC > BC > GAIL on each of its four "
                      "columns: cumulative reward and repair rate higher, energy and "
                      "collisions lower. Here P(X > Y) is the probability that X does better "
                      "on the metric (for energy and collisions: less). An adjacent "
                      "pair holds when its interval of P(X > Y) lies above 0.5 and "
                      "contradicts the ordering when it lies below; the ordering holds when "
                      "every pair holds, is contradicted when any pair contradicts it, and "
                      "otherwise cannot be told apart at this sample size."),
            Bullets(notes),
        ]
    return blocks


# ------------------------------------------------------------------ paired with the controller


def paired_section(report: ReportInputs) -> list[Block]:
    """Every method's net profit against the scripted controller's on the same episodes."""
    runs, scenarios = report.runs, report.scenarios
    # scripted, so it flies every method's episodes too; the tuned controller where there is one
    reference = controller_reference(runs.config["methods"])
    episodes = runs.table_episodes
    methods = [m for m in report.methods if m != reference
               and m in (*LEARNERS, *SCRIPTED_REFERENCES, *EXACT_ALLOCATOR_TWINS)]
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
