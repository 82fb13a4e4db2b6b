"""Aggregate scores the way the field recommends: interquartile mean with bootstrap CIs.

Why the interquartile mean (IQM): with a handful of seeds a plain mean is pulled around by one
lucky or unlucky run and a median throws most of the data away; the IQM (the mean of the middle
50% of the scores) is robust like the median and efficient like the mean (Agarwal et al.,
"Deep RL at the edge of the statistical precipice", NeurIPS 2021; the rliable library).

Each score here is one evaluation episode of one training seed. The confidence interval is a
percentile bootstrap that resamples at both levels where the randomness comes from:

1. the training seeds, with replacement (seed-to-seed variability of training), then
2. the evaluation episodes within each drawn seed, with replacement (episode variability).

When several groups are pooled (e.g. both scenarios in one aggregate) each group is its own
stratum and is resampled separately, keeping its size, so no group's weight changes between
bootstrap replicates: rliable's stratified bootstrap, with the groups as its tasks. Within one
group with a single seed the procedure reduces to an episode bootstrap.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

DEFAULT_REPLICATES = 2000


class Interval(NamedTuple):
    point: float
    low: float
    high: float


def iqm(scores: np.ndarray, axis: int | None = None) -> np.ndarray | float:
    """Interquartile mean: the mean of the scores between the 25th and 75th percentiles,
    trimming ⌊n/4⌋ scores from each end (so n < 4 keeps every score, as scipy's trim_mean)."""
    data = np.asarray(scores, dtype=float)
    if axis is None:
        data, axis = data.ravel(), 0
    data = np.sort(np.moveaxis(data, axis, -1), axis=-1)
    n = data.shape[-1]
    if n == 0:
        raise ValueError("iqm of no scores")
    cut = n // 4
    middle = data[..., cut:n - cut]
    result = middle.mean(axis=-1)
    return float(result) if result.ndim == 0 else result


def _resample_group(scores: np.ndarray, replicates: int, rng: np.random.Generator) -> np.ndarray:
    """[R, S·E]: seeds drawn with replacement, then episodes within each drawn seed."""
    n_seeds, n_episodes = scores.shape
    seeds = rng.integers(n_seeds, size=(replicates, n_seeds))
    episodes = rng.integers(n_episodes, size=(replicates, n_seeds, n_episodes))
    return scores[seeds[:, :, None], episodes].reshape(replicates, n_seeds * n_episodes)


def bootstrap_iqm(
    groups: Sequence[np.ndarray],
    level: float = 0.95,
    replicates: int = DEFAULT_REPLICATES,
    seed: int = 0,
) -> Interval:
    """IQM of all scores of ``groups`` (each [seeds, episodes]) and its percentile-bootstrap
    interval, resampling seeds then episodes within each group (the strata).

    NaN scores (a metric a method does not have) give a NaN interval; a fixed ``seed`` makes
    the interval reproducible.
    """
    arrays = [np.atleast_2d(np.asarray(g, dtype=float)) for g in groups]
    if not arrays or any(a.size == 0 for a in arrays):
        raise ValueError("bootstrap_iqm needs at least one non-empty group")
    pooled = np.concatenate([a.ravel() for a in arrays])
    if np.isnan(pooled).any():
        return Interval(float("nan"), float("nan"), float("nan"))
    rng = np.random.default_rng(seed)
    samples = np.concatenate([_resample_group(a, replicates, rng) for a in arrays], axis=1)
    estimates = iqm(samples, axis=1)
    tail = (1.0 - level) / 2.0
    low, high = np.quantile(estimates, [tail, 1.0 - tail])
    return Interval(float(iqm(pooled)), float(low), float(high))
