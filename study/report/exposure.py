"""The report's turbulence exposure: does a method fly around the vortices or through them,
against the scripted controller's straight lines on the very same episodes
(``study.world.exposure`` measures it)."""

from __future__ import annotations

import tomllib

import numpy as np
import pandas as pd

from study.document import Block, Bullets, Heading, Paragraph, Table, interval_cell
from study.paired import paired, paired_differences
from study.report.inputs import ReportInputs, methods_in_order
from study.report_protocol import controller_reference
from study.results import score_matrix
from study.stats import bootstrap_mean
from study.world.exposure import VORTEX_REACH_CORE_RADII

SHARE = "vortex_step_share"
SPEED = "current_speed_mps"


def scenarios_with_vortices(report: ReportInputs) -> list[str]:
    """The report's scenarios whose current has at least one vortex."""
    return [s for s in report.scenarios
            if tomllib.loads(report.runs.scenario_toml.get(s, "")).get(
                "current", {}).get("vortices")]


def _mean_cell(rows: pd.DataFrame, metric: str, digits: int | None = None) -> str:
    """The mean [95%] of one method's episodes, to ``digits`` decimals (None: as Table I)."""
    scores = score_matrix(rows, metric)
    if np.isnan(scores).any():
        return "–"
    mean = bootstrap_mean([scores])
    if digits is None:
        return interval_cell(mean)
    return f"{mean.point:.{digits}f} [{mean.low:.{digits}f}, {mean.high:.{digits}f}]"


def exposure_section(report: ReportInputs) -> list[Block]:
    """Per scenario with vortices: every executed method's share of AUV-steps near a vortex
    and mean current speed met, and its share against the controller's, episode for episode."""
    episodes = report.runs.table_episodes
    reference = controller_reference(report.config["methods"])
    blocks: list[Block] = []
    sentences = []
    for scenario in scenarios_with_vortices(report):
        rows, sides = [], {"fewer": [], "as many": [], "more": []}
        for method in methods_in_order(report.runs):
            mine = episodes[(episodes["method"] == method) & (episodes["scenario"] == scenario)]
            if mine.empty or mine[SHARE].isna().all():
                continue  # not flown here, or no trajectory (the bound)
            versus = "–"
            if method != reference and (d := paired_differences(
                    episodes, method, reference, scenario, SHARE)) is not None:
                pair = paired(method, scenario, d)
                versus = (f"{pair.mean.point:+.3f} [{pair.mean.low:+.3f}, "
                          f"{pair.mean.high:+.3f}]")
                side = {"behind": "fewer", "level": "as many", "ahead": "more"}[pair.side]
                sides[side].append(f"{method} ({pair.mean.point:+.3f})")
            rows.append((method, _mean_cell(mine, SHARE, 3), _mean_cell(mine, SPEED, 2),
                         versus, _mean_cell(mine, "energy_kj")))
        if not rows:
            continue
        blocks += [Heading(3, f"Scenario `{scenario}`"),
                   Table(("Method", "AUV-steps near a vortex, mean", "Current met (m/s), mean",
                          f"Δ share against the {reference} [95%]", "Energy (kJ), mean"),
                         tuple(rows))]
        said = [f"{side}: {', '.join(names)}" for side, names in sides.items() if names]
        if said:
            sentences.append(f"`{scenario}`, steps near a vortex against the {reference}'s "
                             "straight lines (Δ share): " + "; ".join(said) + ".")
    if not blocks:
        return []
    radii = f"{VORTEX_REACH_CORE_RADII:g}"
    return [
        Heading(2, "Turbulence exposure: around the vortices or through them"),
        Paragraph(
            "The paper says its AUVs steer around turbulent areas. Every evaluation episode "
            f"records the share of its AUV-steps (one AUV's position after one step) within "
            f"{radii} core radii of a vortex's centre, where a Lamb-Oseen vortex still swirls "
            "at about three quarters of its peak speed, and the mean speed of the current met "
            f"at those positions. The {reference} flies straight at its target, so a method "
            "that steers around the cores spends fewer steps near them than it does on the "
            "same episodes; Δ is that paired difference's mean over all episodes of all seeds "
            "with its 95% bootstrap interval (fewer or more: the interval excludes 0). Means "
            "[95%], not IQMs: the share is a proportion, with no tail to trim."),
        *blocks,
        *([Bullets(tuple(sentences))] if sentences else []),
    ]

