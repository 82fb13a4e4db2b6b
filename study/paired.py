"""Each method against a reference on the very same episodes (the report's paired table): the
[seeds, episodes] differences, their mean with its interval, and the verdict."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from study.results import score_matrix
from study.stats import Interval, bootstrap_mean

PAIR_KEYS = ["seed", "episode_seed"]


def paired_differences(episodes: pd.DataFrame, method: str, reference: str, scenario: str,
                       metric: str = "net_profit") -> np.ndarray | None:
    """[seeds, episodes] of ``method``'s ``metric`` minus ``reference``'s on the same episode
    (same training seed, same episode seed), or None where the two did not fly the same
    episodes."""
    def one(name: str) -> pd.DataFrame:
        rows = episodes[(episodes["method"] == name) & (episodes["scenario"] == scenario)]
        return rows[[*PAIR_KEYS, "episode", metric]]

    ours, theirs = one(method), one(reference)
    if ours.empty or len(ours) != len(theirs):
        return None
    joined = ours.merge(theirs, on=PAIR_KEYS, suffixes=("", "_reference"))
    if len(joined) != len(ours):
        return None
    joined["difference"] = joined[metric] - joined[f"{metric}_reference"]
    return score_matrix(joined, "difference")


@dataclass(frozen=True)
class Paired:
    """One method against the controller in one scenario: the [seeds, episodes] differences
    and their mean with its interval (bootstrapped once, for the table and the verdict)."""

    method: str
    scenario: str
    differences: np.ndarray
    mean: Interval

    @property
    def side(self) -> str:
        """ahead or behind where the interval excludes 0, else level."""
        return "ahead" if self.mean.low > 0 else "behind" if self.mean.high < 0 else "level"

    @property
    def seeds_ahead(self) -> int:
        return int((self.differences.mean(axis=1) > 0).sum())


def paired(method: str, scenario: str, differences: np.ndarray) -> Paired:
    return Paired(method, scenario, differences, bootstrap_mean([differences]))


def paired_row(pair: Paired) -> tuple[str, ...]:
    """One row of the paired table: the mean difference [95%], bold where the interval
    excludes 0; each seed's mean difference; the episodes won."""
    mean, differences = pair.mean, pair.differences
    cell = f"{mean.point:+.2f} [{mean.low:+.2f}, {mean.high:+.2f}]"
    if pair.side != "level":
        cell = f"**{cell}**"
    seeds = differences.mean(axis=1)
    return (pair.method, f"`{pair.scenario}`", cell, " / ".join(f"{d:+.2f}" for d in seeds),
            f"{pair.seeds_ahead} of {len(seeds)}",
            f"{int((differences > 0).sum())} of {differences.size}")


def paired_verdict(scenario: str, pairs: Sequence[Paired]) -> str:
    """One line per scenario: the methods ahead of the controller (interval above 0), behind
    it (interval below 0) and level with it, each with the seeds on which it is ahead."""
    groups: dict[str, list[str]] = {"ahead": [], "level": [], "behind": []}
    for pair in pairs:
        groups[pair.side].append(
            f"{pair.method} ({pair.seeds_ahead} of {len(pair.differences)} seeds)")
    said = [f"{side}: {', '.join(names)}" for side, names in groups.items() if names]
    return f"`{scenario}`: " + "; ".join(said) + "."
