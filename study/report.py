"""Comparison report from the files a study wrote (never re-runs anything).

Reads ``results.csv`` (one row per method × scenario × seed, each the mean over that seed's
evaluation episodes) and writes ``report.md``: per scenario, each metric's mean over seeds with
a 95% Student-t confidence interval across seeds, beside the seed paper's Table I.
"""

from __future__ import annotations

import csv
import math
import platform
import subprocess
from collections import defaultdict
from importlib import metadata
from pathlib import Path

import numpy as np
from scipy import stats

from study.io import write_text_atomic
from study.metrics import METRIC_NAMES

COLUMN_TITLES = {
    "cumulative_reward": "Cumulative reward",
    "repair_rate": "Repair rate",
    "energy_kj": "Energy (kJ)",
    "collisions": "Collisions",
    "net_profit": "Net profit (Eq. 10)",
}

# The seed's Table I (one run each, no spread; units unstated: energy looks like kJ).
SEED_TABLE_I = (
    ("MAICQL", -753.0, 0.93, 137.39, 1.2),
    ("MAISAC", -783.0, 0.90, 143.57, 2.6),
    ("BC", -1053.0, 0.55, 156.94, 5.5),
    ("GAIL", -1276.52, 0.39, 167.81, 5.7),
)

PACKAGES = ("numpy", "numba", "scipy", "gymnasium", "pettingzoo", "pydantic", "ortools", "cvxpy",
            "highspy")


def mean_and_ci(values: list[float], level: float = 0.95) -> tuple[float, float, float]:
    """Mean and a Student-t confidence interval across seeds (no interval for one seed)."""
    data = np.asarray(values, dtype=float)
    mean = float(data.mean())
    if data.size < 2:
        return mean, math.nan, math.nan
    t_quantile = stats.t.ppf(0.5 + level / 2, data.size - 1)
    half = float(t_quantile * data.std(ddof=1) / math.sqrt(data.size))
    return mean, mean - half, mean + half


def _cell(values: list[float]) -> str:
    if all(math.isnan(v) for v in values):
        return "–"  # e.g. the bound has only a net profit
    mean, low, high = mean_and_ci(values)
    if math.isnan(low):
        return f"{mean:.3g}"
    return f"{mean:.4g} [{low:.4g}, {high:.4g}]"


def read_results(path: Path) -> list[dict[str, str]]:
    with path.open(newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def _git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5,
            cwd=Path(__file__).parent,
        )
        # Changes to the code count; the reports being written right now do not.
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", ":/",
             ":(exclude,top)reports"], capture_output=True, text=True, timeout=5,
            cwd=Path(__file__).parent,
        )
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"
    commit = out.stdout.strip() or "unknown"
    return commit + (" (with uncommitted changes)" if dirty.stdout.strip() else "")


def _versions() -> str:
    found = []
    for name in PACKAGES:
        try:
            found.append(f"{name} {metadata.version(name)}")
        except metadata.PackageNotFoundError:
            continue
    return ", ".join([f"Python {platform.python_version()}", *found])


def write_report(out_dir: Path, study_config) -> Path:
    """Write ``report.md`` from ``results.csv`` in ``out_dir``."""
    rows = read_results(out_dir / "results.csv")
    grouped: dict[str, dict[str, dict[str, list[float]]]] = defaultdict(
        lambda: defaultdict(lambda: defaultdict(list))
    )
    for row in rows:
        for metric in METRIC_NAMES:
            grouped[row["scenario"]][row["method"]][metric].append(float(row[metric]))
    seeds = sorted({int(r["seed"]) for r in rows})
    lines = [
        f"# Study `{study_config.name}`",
        "",
        f"Methods evaluated on the same {study_config.episodes} episodes per seed "
        f"(seeds {', '.join(map(str, seeds))}); each cell is the mean over seeds of the "
        "per-seed episode mean, with a 95% Student-t confidence interval across seeds in "
        "brackets. Conventions (docs/model.md): repair rate is the team's Σ_j μ_j (Eq. 9); "
        "energy is the team's total; collisions count pair events; net profit is Eq. 10.",
        "",
    ]
    methods_seen = {row["method"] for row in rows}
    if "OR-Tools plan" in methods_seen or "bound" in methods_seen:
        lines += [
            "\"OR-Tools plan\" is the clairvoyant full-horizon plan (Eq. 11) executed in the "
            "simulator; \"bound\" is the LP-relaxation upper bound on the net profit of the "
            "planning model at reset (straight legs, no failures, no collisions), so it bounds "
            "the plan, not the simulator: see docs/model.md.",
            "",
        ]
    header = "| Method | " + " | ".join(COLUMN_TITLES[m] for m in METRIC_NAMES) + " |"
    rule = "|---" * (len(METRIC_NAMES) + 1) + "|"
    for scenario, methods in grouped.items():
        lines += [f"## Scenario `{scenario}`", "", header, rule]
        for method, metrics in methods.items():
            cells = " | ".join(_cell(metrics[m]) for m in METRIC_NAMES)
            lines.append(f"| {method} | {cells} |")
        lines.append("")
    lines += [
        "## The seed paper's Table I, for comparison",
        "",
        "One run each, no spread reported; absolute values depend on constants the paper does "
        "not state, so compare orderings and ratios, not numbers.",
        "",
        "| Method | Cumulative reward | Repair rate | Energy | Collisions |",
        "|---|---|---|---|---|",
        *(f"| {n} | {r} | {m} | {e} | {c} |" for n, r, m, e, c in SEED_TABLE_I),
        "",
        "## Provenance",
        "",
        "- Study config: `study.toml`; scenario configs: `scenarios/*.toml` (beside this file).",
        "- Per-episode results: `episodes.csv`; per-seed results: `results.csv`.",
        f"- Code: git commit {_git_commit()}.",
        f"- Packages: {_versions()}.",
        "",
    ]
    path = out_dir / "report.md"
    write_text_atomic(path, "\n".join(lines))
    return path
