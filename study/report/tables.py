"""The report's tables of every method's scores: Table I (and the paper's), the two objectives'
rankings, the gap to the optimisation reference and the solver comparison."""

from __future__ import annotations

import math

from study.document import Block, Bullets, Heading, Paragraph, Table, interval_cell
from study.paired import paired, paired_differences
from study.report.inputs import (
    COLUMN_TITLES,
    SCRIPTED_REFERENCES,
    ReportInputs,
    methods_in_order,
)
from study.report_protocol import (
    EXACT_ALLOCATOR_TWINS,
    MEAN_TITLES,
    REFERENCE_METHOD,
    mean_cells,
)
from study.study_runs import StudyRuns
from study.world.metrics import METRIC_NAMES

# The paper's Table I (one run each, no spread; units unstated: energy looks like kJ).
PAPER_TABLE_I = (
    ("MAICQL", -753.0, 0.93, 137.39, 1.2),
    ("MAISAC", -783.0, 0.90, 143.57, 2.6),
    ("BC", -1053.0, 0.55, 156.94, 5.5),
    ("GAIL", -1276.52, 0.39, 167.81, 5.7),
)


def table_i_section(report: ReportInputs) -> list[Block]:
    """Table I for every scenario, then the paper's own for comparison."""
    blocks: list[Block] = [
        Heading(2, "Table I: every method, both scenarios"),
        Paragraph("Each metric's IQM [95%], then the plain means of net profit and collisions "
                  "[95%], which the IQM's trimming would hide (a rare collision or missed "
                  "repair falls in the trimmed quarter), and the share of episodes with at "
                  "least one collision."),
    ]
    for scenario in report.scenarios:
        blocks += [Heading(3, f"Scenario `{scenario}`"),
                   _table_i(report.runs, report.table, scenario)]
    return [
        *blocks,
        Heading(3, "The paper's Table I, for comparison"),
        Paragraph("One run each, no spread reported; absolute values depend on constants the "
                  "paper does not state, so compare orderings and ratios, not numbers."),
        Table(("Method", "Cumulative reward", "Repair rate", "Energy", "Collisions"),
              tuple((n, f"{r:g}", f"{m:g}", f"{e:g}", f"{c:g}")
                    for n, r, m, e, c in PAPER_TABLE_I)),
    ]


def _table_i(runs: StudyRuns, table, scenario: str) -> Table:
    """The IQMs of every metric, then the plain means the IQM trims (study.report_protocol)."""
    rows = []
    for method in methods_in_order(runs):
        if (method, scenario, METRIC_NAMES[0]) in table:
            iqms = (interval_cell(table[(method, scenario, m)]) for m in METRIC_NAMES)
            rows.append((method, *iqms, *mean_cells(runs.table_episodes, method, scenario)))
    return Table(("Method", *(f"{COLUMN_TITLES[m]}, IQM" for m in METRIC_NAMES), *MEAN_TITLES),
                 tuple(rows))


def rankings_section(report: ReportInputs) -> list[Block]:
    """Whether the paper's reward and Eq. 10's net profit rank the methods alike."""
    return [
        Heading(3, "The two objectives' rankings (IQM)"),
        Bullets(tuple(ranking_note(report.table, report.methods, s) for s in report.scenarios)),
    ]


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


def gap_table_section(report: ReportInputs) -> list[Block]:
    """Every method's net profit below the LNS plan's and the bound's."""
    gaps = _gap_table(report.methods, report.table, report.scenarios)
    if gaps is None:
        return []
    return [
        Heading(2, "Gap to the optimisation reference"),
        Paragraph("Net profit (IQM) below the LNS plan and below the bound, in % of "
                  "the reference; negative: better than the reference."),
        gaps,
    ]


def _gap_table(methods: list[str], table, scenarios: list[str]) -> Table | None:
    """Net profit of every method against the LNS plan and against the bound."""
    if not any((REFERENCE_METHOD, s, "net_profit") in table for s in scenarios):
        return None
    rows = []
    for method in methods:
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


def solver_comparison_section(report: ReportInputs) -> list[Block]:
    """The scripted controllers (with the greedy and the exact allocator), the plan and the
    bound side by side, and what the exact assignment changes, episode for episode."""
    table, scenarios = report.table, report.scenarios
    methods = [m for m in (*SCRIPTED_REFERENCES, *EXACT_ALLOCATOR_TWINS, "bound")
               if any((m, s, "net_profit") in table for s in scenarios)]
    if len(methods) < 2:
        return []
    rows = tuple((m, *(interval_cell(table.get((m, s, "net_profit"), (math.nan,) * 3))
                       for s in scenarios)) for m in methods)
    return [
        Heading(2, "Solver comparison"),
        Paragraph("Net profit (IQM, 95% interval) of the scripted allocation controller "
                  "(Eqs. 12-13 each step; at its default and its tuned cruise speed, and with "
                  "the exact assignment in place of the greedy allocator), the "
                  "clairvoyant plan and its bound. The solvers' "
                  "own benchmarks against published instances: `nox -s bench -- solvers`."),
        Table(("Method", *scenarios), rows),
        *_allocator_shortfall(report),
    ]


def _allocator_shortfall(report: ReportInputs) -> list[Block]:
    """Each rule with the exact allocator against itself with the greedy one, paired."""
    episodes, lines = report.runs.table_episodes, []
    for exact, greedy in EXACT_ALLOCATOR_TWINS.items():
        for scenario in report.scenarios:
            differences = paired_differences(episodes, exact, greedy, scenario)
            if differences is None:
                continue
            mean = paired(exact, scenario, differences).mean
            lines.append(f"`{scenario}`, the {greedy}: {mean.point:+.2f} [{mean.low:+.2f}, "
                         f"{mean.high:+.2f}] net profit with the exact allocator")
    if not lines:
        return []
    return [Paragraph("The greedy allocator's shortfall, episode for episode (the exact "
                      "assignment's net profit minus the greedy allocator's on the same "
                      "episodes, mean [95%]; the time each takes per step: costs.md):"),
            Bullets(tuple(lines))]
