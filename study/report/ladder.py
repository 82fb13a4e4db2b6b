"""The data ladder's section: when does conservatism pay? Every offline learner on every dataset
mixture, on the normalised score (0 random, 100 the expert) beside the repair rate and net
profit, with the datasets' own quality and the methods that learnt from no dataset."""

from __future__ import annotations

import pandas as pd

from study.document import Block, Heading, Image, Paragraph, Table, format_number, interval_cell
from study.report.inputs import ReportInputs
from study.report_protocol import REFERENCE_METHOD
from study.results import dataset_qualities

LADDER_METRICS = ("normalised_score", "repair_rate", "net_profit")
LADDER_TITLES = {"normalised_score": "Normalised score", "repair_rate": "Repair rate",
                 "net_profit": "Net profit"}


def data_ladder_section(report: ReportInputs) -> list[Block]:
    """When conservatism pays: every offline learner on every dataset mixture."""
    from study.figures import metric_bars_figure

    runs, scenarios, figures = report.runs, report.scenarios, report.figures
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
