"""The evaluation protocol's sections (``study.report_protocol``) as section builders, with
the files they write beside the report: the findings (``findings.md``, from the tuned
baselines' validation grid ``tuning.csv``) and the decision times (``costs.csv``,
``costs.md``)."""

from __future__ import annotations

from study.document import Block, Paragraph
from study.report.inputs import ReportInputs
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
    findings,
    findings_section,
    findings_text,
    gap_section,
    power_section,
    tuned_baseline_section,
    tuning_rows,
)
from study.world.io import csv_text, write_text_atomic


def findings_blocks(report: ReportInputs) -> list[Block]:
    """The findings in words; ``tuning.csv`` and ``findings.md`` beside the report."""
    tuning = tuning_rows(report.runs, report.scenarios)
    if tuning:
        write_text_atomic(report.out_dir / TUNING_TABLE, csv_text(tuning, TUNING_COLUMNS))
    found = findings(report.runs, report.scenarios, report.table, report.learners,
                     chosen_cruises(tuning))
    write_text_atomic(report.out_dir / FINDINGS_FILE,
                      findings_text(report.config["name"], found))
    return findings_section(found)


def tuned_baselines(report: ReportInputs) -> list[Block]:
    """The scripted baselines tuned on validation episodes, beside their defaults."""
    return tuned_baseline_section(report.runs, report.scenarios, report.table)


def learners_gap(report: ReportInputs) -> list[Block]:
    """The share of the controller-to-plan gap each learner closes."""
    return gap_section(report.runs, report.scenarios, report.table, report.learners)


def costs_note(report: ReportInputs) -> list[Block]:
    """Each method's decision time per step in ``costs.md`` (machine-dependent, so not in the
    report itself), and a line that points to it."""
    costs = cost_rows(report.runs, report.scenarios, report.table)
    if not costs:
        return []
    from study.machine import machine_summary

    write_text_atomic(report.out_dir / COSTS_TABLE, csv_text(costs, COSTS_COLUMNS))
    machines = "; then ".join(machine_summary(m) for m in report.runs.machines) or "not recorded"
    write_text_atomic(report.out_dir / COSTS_FILE,
                      costs_text(report.config["name"], costs, machines))
    return [Paragraph(f"Each method's decision time per step, beside its net profit: "
                      f"[{COSTS_FILE}]({COSTS_FILE}) (measured on the machine that ran "
                      "the evaluations, so kept out of this report).")]


def power(report: ReportInputs) -> list[Block]:
    """The smallest difference the study's seeds × episodes can detect."""
    return power_section(report.runs, report.scenarios, report.learners)
