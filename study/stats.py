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

Paired differences (a learner minus the scripted controller on the very same episodes, which
every method shares) get their plain mean with the same interval: the episode's own difficulty,
common to both, cancels, and the mean keeps the episodes that decide the gap.

Beside the IQM, pairs of methods get their probability of improvement P(X > Y) (Agarwal et al.
2021, and rliable's ``probability_of_improvement``): the probability that a score drawn from X
beats one drawn from Y, a tie counting one half, i.e. the Mann-Whitney U statistic divided by
the number of pairs, averaged over the tasks (here the groups). Its interval resamples X and Y
independently, each seeds then episodes within each group, as for the IQM (rliable's
stratified independent bootstrap, one level deeper).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np
from scipy.stats import norm, rankdata

DEFAULT_REPLICATES = 2000


class Interval(NamedTuple):
    point: float
    low: float
    high: float


NAN_INTERVAL = Interval(float("nan"), float("nan"), float("nan"))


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


def _as_groups(groups: Sequence[np.ndarray]) -> list[np.ndarray]:
    arrays = [np.atleast_2d(np.asarray(g, dtype=float)) for g in groups]
    if not arrays or any(a.size == 0 for a in arrays):
        raise ValueError("need at least one non-empty group")
    return arrays


def _percentile_interval(point: float, estimates: np.ndarray, level: float) -> Interval:
    """The point estimate with the central ``level`` of its bootstrap replicates."""
    tail = (1.0 - level) / 2.0
    low, high = np.quantile(estimates, [tail, 1.0 - tail])
    return Interval(float(point), float(low), float(high))


def _resample_group(scores: np.ndarray, replicates: int, rng: np.random.Generator) -> np.ndarray:
    """[R, S·E]: seeds drawn with replacement, then episodes within each drawn seed."""
    n_seeds, n_episodes = scores.shape
    seeds = rng.integers(n_seeds, size=(replicates, n_seeds))
    episodes = rng.integers(n_episodes, size=(replicates, n_seeds, n_episodes))
    return scores[seeds[:, :, None], episodes].reshape(replicates, n_seeds * n_episodes)


def _bootstrap(groups: Sequence[np.ndarray], statistic, level: float, replicates: int,
               seed: int) -> Interval:
    """``statistic(scores, axis)`` of all scores of ``groups`` and its percentile-bootstrap
    interval, resampling seeds then episodes within each group (the strata)."""
    arrays = _as_groups(groups)
    pooled = np.concatenate([a.ravel() for a in arrays])
    if np.isnan(pooled).any():
        return NAN_INTERVAL
    rng = np.random.default_rng(seed)
    samples = np.concatenate([_resample_group(a, replicates, rng) for a in arrays], axis=1)
    return _percentile_interval(float(statistic(pooled, axis=None)),
                                statistic(samples, axis=1), level)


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
    return _bootstrap(groups, iqm, level, replicates, seed)


def bootstrap_mean(
    groups: Sequence[np.ndarray],
    level: float = 0.95,
    replicates: int = DEFAULT_REPLICATES,
    seed: int = 0,
) -> Interval:
    """The mean of all scores of ``groups`` with the same two-level interval as
    ``bootstrap_iqm``. For paired differences (a method minus a reference on the same
    episodes), where a trimmed mean would drop exactly the episodes that decide the gap."""
    return _bootstrap(groups, np.mean, level, replicates, seed)


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray | float:
    """P(X > Y) of the scores along the last axis of ``x`` [..., n] and ``y`` [..., m]: the
    share of the n·m pairs (x_i, y_j) with x_i > y_j, a tie counting one half.

    That share is U_X / (n·m), U_X the Mann-Whitney statistic, and U_X = (rank sum of the
    x's in the pooled scores) − n(n+1)/2 with tied scores given their mean rank; counting it
    from ranks costs a sort of n + m scores, not n·m comparisons, which the bootstrap repeats.
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    n, m = x.shape[-1], y.shape[-1]
    if n == 0 or m == 0:
        raise ValueError("probability_of_improvement of no scores")
    ranks = rankdata(np.concatenate([x, y], axis=-1), axis=-1)  # method "average": ties ½
    u_x = ranks[..., :n].sum(axis=-1) - n * (n + 1) / 2
    result = u_x / (n * m)
    return float(result) if result.ndim == 0 else result


def bootstrap_improvement(
    x_groups: Sequence[np.ndarray],
    y_groups: Sequence[np.ndarray],
    level: float = 0.95,
    replicates: int = DEFAULT_REPLICATES,
    seed: int = 0,
) -> Interval:
    """P(X > Y) averaged over the groups (tasks; the k-th of ``x_groups`` against the k-th of
    ``y_groups``, each [seeds, episodes]) and its percentile-bootstrap interval.

    X and Y are resampled independently (they are separate training runs), each seeds then
    episodes within each group; NaN scores give a NaN interval; a fixed ``seed`` makes the
    interval reproducible.
    """
    xs, ys = _as_groups(x_groups), _as_groups(y_groups)
    if len(xs) != len(ys):
        raise ValueError(f"{len(xs)} groups of X against {len(ys)} of Y")
    if any(np.isnan(a).any() for a in (*xs, *ys)):
        return NAN_INTERVAL
    pairs = list(zip(xs, ys, strict=True))
    point = np.mean([probability_of_improvement(x.ravel(), y.ravel()) for x, y in pairs])
    rng = np.random.default_rng(seed)
    estimates = np.mean([probability_of_improvement(_resample_group(x, replicates, rng),
                                                    _resample_group(y, replicates, rng))
                         for x, y in pairs], axis=0)
    return _percentile_interval(point, estimates, level)


def improvement_matrix(
    scores: Mapping[str, Sequence[np.ndarray]],
    level: float = 0.95,
    replicates: int = DEFAULT_REPLICATES,
    seed: int = 0,
) -> dict[tuple[str, str], Interval]:
    """(X, Y) → P(X > Y) with its interval for every ordered pair of distinct names of
    ``scores`` (name → its groups, in the same group order for every name).

    Each unordered pair is bootstrapped once, X before Y in ``scores``' order, and P(Y > X) is
    its mirror 1 − P(X > Y) with the interval [1 − high, 1 − low] (same replicates): the two
    cells of a pair always agree, and a pair's interval does not depend on which other names
    are in the matrix.
    """
    names = list(scores)
    matrix: dict[tuple[str, str], Interval] = {}
    for i, x in enumerate(names):
        for y in names[i + 1:]:
            p = bootstrap_improvement(scores[x], scores[y], level, replicates, seed)
            matrix[(x, y)] = p
            matrix[(y, x)] = Interval(1.0 - p.point, 1.0 - p.high, 1.0 - p.low)
    return matrix


# ------------------------------------------------------------------ power

# A two-sided test at 5% with 80% power detects a difference of (z_0.975 + z_0.8) standard
# errors of the estimated difference: 1.960 + 0.842 = 2.80 (the normal approximation).
DETECTABLE_Z = float(norm.ppf(0.975) + norm.ppf(0.80))


class VarianceComponents(NamedTuple):
    """A score's variance split by level: between training seeds (what one more seed
    averages out) and between episodes of one seed (what one more episode averages out)."""

    between_seeds: float
    within_seed: float


def variance_components(scores: np.ndarray) -> VarianceComponents:
    """The two levels of a [seeds, episodes] score matrix (one-way random effects, method of
    moments): within = the pooled variance of episodes within a seed, between = the variance
    of the seed means less what their episodes contribute to it (at least 0)."""
    data = np.asarray(scores, dtype=float)
    seeds, episodes = data.shape
    within = float(data.var(axis=1, ddof=1).mean()) if episodes > 1 else 0.0
    seed_means = data.mean(axis=1)
    between = float(seed_means.var(ddof=1)) - within / episodes if seeds > 1 else 0.0
    return VarianceComponents(max(between, 0.0), within)


def mean_variance(parts: Sequence[VarianceComponents], seeds: int, episodes: int) -> float:
    """The variance of a sum of independent means, each of ``seeds`` × ``episodes`` scores."""
    return sum(p.between_seeds / seeds + p.within_seed / (seeds * episodes) for p in parts)


def detectable_difference(parts: Sequence[VarianceComponents], seeds: int,
                          episodes: int) -> float:
    """The smallest true difference a study of ``seeds`` × ``episodes`` finds with 80% power
    at 5% (two-sided): one part for a paired difference (both methods on the same episodes),
    two for two independently trained methods."""
    return DETECTABLE_Z * float(np.sqrt(mean_variance(parts, seeds, episodes)))


def seeds_needed(parts: Sequence[VarianceComponents], episodes: int,
                 difference: float) -> int:
    """The fewest seeds (at ``episodes`` each) that detect ``difference`` as above."""
    per_seed = sum(p.between_seeds + p.within_seed / episodes for p in parts)
    return max(int(np.ceil(DETECTABLE_Z**2 * per_seed / difference**2)), 1)
