"""Interquartile mean and stratified-bootstrap confidence intervals, in the convention of rliable (Agarwal et al.,
"Deep RL at the edge of the statistical precipice", 2021).

- IQM: the mean of the middle 50% of the scores, pooled over runs (and tasks): ``floor(n / 4)`` scores are cut
  from each end, exactly as ``scipy.stats.trim_mean(scores, 0.25)`` (which rliable calls) does. Of 1..8 it keeps
  3, 4, 5, 6; of 3 scores it cuts none (the plain mean); of 4 it keeps the middle 2.
- Stratified bootstrap: each resample draws, within every task (here: env), as many runs as that task has, with
  replacement, then computes the aggregate on the pooled resample. The CI is the percentile interval of the
  resampled aggregates. A fixed seed makes it reproducible.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

TRIM_FRACTION = 0.25


def interquartile_mean(scores, axis: int | None = None) -> np.ndarray | float:
    """Mean after cutting ``floor(0.25 n)`` scores from each end (along ``axis``; None: all scores pooled)."""
    values = np.asarray(scores, dtype=np.float64)
    if axis is None:
        values, axis = values.reshape(-1), 0
    count = values.shape[axis]
    if count == 0:
        raise ValueError("interquartile_mean of no scores")
    cut = int(TRIM_FRACTION * count)
    kept = np.take(np.sort(values, axis=axis), np.arange(cut, count - cut), axis=axis)
    result = kept.mean(axis=axis)
    return float(result) if np.ndim(result) == 0 else result


@dataclass(frozen=True)
class IntervalEstimate:
    point: float  # the aggregate of the observed scores
    low: float
    high: float
    resamples: int
    confidence: float

    def contains(self, value: float) -> bool:
        return self.low <= value <= self.high


def stratified_bootstrap(strata: Sequence[Sequence[float]], statistic: Callable = interquartile_mean,
                         resamples: int = 2000, confidence: float = 0.95, seed: int = 0) -> IntervalEstimate:
    """Point estimate and percentile CI of ``statistic`` (called as ``statistic(matrix, axis=1)`` on the
    [resamples, runs] matrix of pooled resamples) over ``strata``: one list of run scores per task."""
    groups = [np.asarray(stratum, dtype=np.float64).reshape(-1) for stratum in strata]
    if not groups or any(group.size == 0 for group in groups):
        raise ValueError("stratified_bootstrap needs at least one score in every stratum")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    rng = np.random.default_rng(seed)
    resampled = [group[rng.integers(0, group.size, size=(resamples, group.size))] for group in groups]
    aggregates = np.asarray(statistic(np.concatenate(resampled, axis=1), axis=1), dtype=np.float64)
    tail = 100.0 * (1.0 - confidence) / 2.0
    low, high = np.percentile(aggregates, [tail, 100.0 - tail])
    point = float(statistic(np.concatenate(groups)[None, :], axis=1)[0])
    return IntervalEstimate(point, float(low), float(high), resamples, confidence)


def iqm_with_ci(strata: Sequence[Sequence[float]], resamples: int = 2000, confidence: float = 0.95,
                seed: int = 0) -> IntervalEstimate:
    """IQM over all runs of all strata with its stratified-bootstrap percentile CI."""
    return stratified_bootstrap(strata, interquartile_mean, resamples, confidence, seed)
