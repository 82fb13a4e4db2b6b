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

The report is a list of blocks (``study.document``: headings, paragraphs, tables, images,
bullets), written as Markdown and as HTML. Each section is one builder, a function of the report
being written (``ReportInputs``: the runs, their aggregates, the report folder) that returns its
blocks and draws its own figures; ``SECTIONS`` lists them in the report's order, and
``write_report`` writes the data files, then every section, then the two documents. The
builders are grouped by what they show: ``notes`` (the opening and the provenance), ``tables``
(Table I, the rankings, the gaps, the solvers), ``protocol`` (the evaluation protocol's
sections, ``study.report_protocol``), ``comparisons`` (P(X > Y), episode-for-episode against
the controller), ``pictures`` (figures and recordings) and ``ladder`` (the data ladder).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pandas as pd

from study.document import Block, format_number, to_html, to_markdown
from study.paired import paired, paired_differences, paired_row, paired_verdict
from study.report.comparisons import (
    ORDER_METRICS,
    PAPER_ORDER,
    Matrix,
    improvement_on,
    improvement_section,
    improvement_table,
    ordering_note,
    ordering_verdict,
    paired_section,
)
from study.report.exposure import exposure_section
from study.report.inputs import (
    COLUMN_TITLES,
    LEARNERS,
    OFFLINE_LEARNERS,
    ONLINE_LEARNERS,
    RESULT_COLUMNS,
    SCRIPTED_REFERENCES,
    Aggregates,
    ReportInputs,
    aggregate,
    learners_in_order,
)
from study.report.ladder import LADDER_METRICS, LADDER_TITLES, data_ladder_section
from study.report.notes import (
    PACKAGES,
    device_note,
    introduction,
    learner_devices,
    provenance_section,
    training_reward_note,
)
from study.report.pictures import (
    learning_curves_section,
    metrics_figure_section,
    recordings_section,
    trajectories_section,
)
from study.report.protocol import costs_note, findings_blocks, learners_gap, power, tuned_baselines
from study.report.tables import (
    PAPER_TABLE_I,
    gap_table_section,
    ranking_by,
    ranking_note,
    rankings_section,
    solver_comparison_section,
    table_i_section,
)
from study.results import EPISODE_FRAME_COLUMNS, load_results, write_frame
from study.study_runs import StudyRuns, read_runs, table_mixture
from study.world.io import copy_file_atomic, csv_text, write_text_atomic

# The old private names, as tests and callers import them.
_device_note = device_note
_training_reward_note = training_reward_note

__all__ = [
    "COLUMN_TITLES", "LADDER_METRICS", "LADDER_TITLES", "LEARNERS", "OFFLINE_LEARNERS",
    "ONLINE_LEARNERS", "ORDER_METRICS", "PACKAGES", "PAPER_ORDER", "PAPER_TABLE_I",
    "RESULT_COLUMNS", "SCRIPTED_REFERENCES", "SECTIONS", "Aggregates", "Matrix", "ReportInputs",
    "aggregate", "findings_of_report", "format_number", "improvement_on", "improvement_table",
    "learner_devices", "ordering_note", "ordering_verdict", "paired", "paired_differences",
    "paired_row", "paired_verdict", "ranking_by", "ranking_note", "write_report",
]

Section = Callable[[ReportInputs], list[Block]]

# The report, section by section, in its order.
SECTIONS: tuple[Section, ...] = (
    introduction,
    findings_blocks,
    table_i_section,
    rankings_section,
    tuned_baselines,
    improvement_section,
    paired_section,
    exposure_section,
    learners_gap,
    costs_note,
    power,
    gap_table_section,
    metrics_figure_section,
    learning_curves_section,
    trajectories_section,
    solver_comparison_section,
    data_ladder_section,
    recordings_section,
    provenance_section,
)


def write_report(manifest_path: Path, out_dir: Path) -> Path:
    """Write the study's report folder from its manifest; returns ``out_dir``."""
    runs = read_runs(manifest_path)
    report = ReportInputs(runs, aggregate(runs), Path(out_dir))
    report.figures.mkdir(parents=True, exist_ok=True)
    _write_data(runs, report.out_dir)
    blocks = [block for section in SECTIONS for block in section(report)]
    write_text_atomic(report.out_dir / "report.md", to_markdown(blocks))
    write_text_atomic(report.out_dir / "report.html",
                      to_html(blocks, f"Study {report.config['name']}", report.out_dir))
    return report.out_dir


def _write_data(runs: StudyRuns, out_dir: Path) -> None:
    """The results beside the report (CSV and Parquet), and the configs that made them."""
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


def findings_of_report(folder: Path) -> str:
    """The findings a written report folder states (``findings.md``), generated again from its
    own ``episodes.csv``, ``study.toml`` and ``tuning.csv``: the check of the sentences that the
    README quotes (tests/study/test_findings.py)."""
    from study.report_protocol import TUNING_TABLE, chosen_cruises, findings, findings_text

    results = load_results(folder)
    runs = StudyRuns(results, {}, table_mixture(results.config), {}, {}, "", [])
    tuning_path = Path(folder) / TUNING_TABLE
    tuning = pd.read_csv(tuning_path).to_dict("records") if tuning_path.exists() else []
    sentences = findings(runs, list(results.config["scenarios"]), aggregate(runs),
                         learners_in_order(runs), chosen_cruises(tuning))
    return findings_text(results.config["name"], sentences)
