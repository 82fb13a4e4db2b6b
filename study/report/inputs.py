"""What every section of the report is built from (``ReportInputs``): the study's runs, the
aggregates of its tables, the report folder; and the names the sections share."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from study.report_protocol import REFERENCE_METHOD
from study.results import PER_SEED_COLUMNS
from study.study_runs import StudyRuns
from study.world.metrics import METRIC_NAMES

RESULT_COLUMNS = PER_SEED_COLUMNS

COLUMN_TITLES = {
    "cumulative_reward": "Cumulative reward",
    "repair_rate": "Repair rate",
    "energy_kj": "Energy (kJ)",
    "collisions": "Collisions",
    "net_profit": "Net profit (Eq. 10)",
}

ONLINE_LEARNERS = {"MAISAC": "expert", "GAIL": "gail"}  # method → stage with its curve
OFFLINE_LEARNERS = {"MAICQL": "maicql", "BC": "bc", "IQL": "iql"}
LEARNERS = (*ONLINE_LEARNERS, *OFFLINE_LEARNERS)  # the trained methods: the matrix's rows
# columns only, for reference
SCRIPTED_REFERENCES = ("greedy controller", "greedy controller (tuned)",
                       "nearest-node controller", REFERENCE_METHOD)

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


def methods_in_order(runs: StudyRuns) -> list[str]:
    """The study's methods, in the order its config names them (every table's rows)."""
    return list(runs.config["methods"])


def learners_in_order(runs: StudyRuns) -> list[str]:
    """The study's trained methods (``LEARNERS``), in its order."""
    return [m for m in methods_in_order(runs) if m in LEARNERS]


@dataclass(frozen=True)
class ReportInputs:
    """One report being written: a section reads ``runs`` and ``table`` and writes its figures
    (and any file of its own) into ``out_dir``."""

    runs: StudyRuns
    table: Aggregates
    out_dir: Path

    @property
    def config(self) -> dict[str, Any]:
        return self.runs.config

    @property
    def scenarios(self) -> list[str]:
        return list(self.config["scenarios"])

    @property
    def figures(self) -> Path:
        return self.out_dir / "figures"

    @property
    def methods(self) -> list[str]:
        return methods_in_order(self.runs)

    @property
    def learners(self) -> list[str]:
        return learners_in_order(self.runs)
