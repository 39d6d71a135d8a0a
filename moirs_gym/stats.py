"""Benchmark statistics as the field reports them: bootstrap confidence intervals over tasks, and the
interquartile mean (IQM) over runs × tasks with a stratified bootstrap (Agarwal et al., 2021, as in
rliable). Resampling is seeded, so a table repeats exactly.

The mean's interval is scipy's percentile bootstrap; the IQM's stratified bootstrap (runs resampled
within each task) is a few lines of numpy, as scipy has no stratified resampling.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

N_RESAMPLES = 2000
CONFIDENCE = 0.95


@dataclass(frozen=True)
class Estimate:
    """A point estimate with its 95 % bootstrap interval."""

    value: float
    low: float
    high: float

    def format(self, digits: int = 3) -> str:
        """The estimate and its interval as text, e.g. ``0.812 [0.790, 0.833]``."""
        return f"{self.value:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}]"


def mean_ci(values: Sequence[float] | np.ndarray, seed: int = 0) -> Estimate:
    """The mean of per-task values with a percentile-bootstrap interval over tasks."""
    from scipy.stats import bootstrap

    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return Estimate(float("nan"), float("nan"), float("nan"))
    if x.size == 1 or np.all(x == x[0]):  # no spread: the interval is the point
        return Estimate(float(x.mean()), float(x.mean()), float(x.mean()))
    res = bootstrap(
        (x,),
        np.mean,
        n_resamples=N_RESAMPLES,
        confidence_level=CONFIDENCE,
        method="percentile",
        rng=np.random.default_rng(seed),
    )
    return Estimate(float(x.mean()), float(res.confidence_interval.low), float(res.confidence_interval.high))


def iqm(scores: np.ndarray) -> float:
    """The interquartile mean: the mean of the middle 50 % of all values (25 % trimmed each side)."""
    x = np.sort(np.asarray(scores, dtype=float).ravel())
    n = len(x)
    lo, hi = int(np.floor(0.25 * n)), int(np.ceil(0.75 * n))
    return float(x[lo:hi].mean()) if hi > lo else float(x.mean())


def iqm_ci(scores: Sequence[Sequence[float]] | np.ndarray, seed: int = 0) -> Estimate:
    """IQM of a (runs, tasks) score matrix with a stratified bootstrap: runs resampled per task."""
    s = np.asarray(scores, dtype=float)
    if s.ndim != 2 or s.size == 0:
        raise ValueError(f"scores must be a non-empty (runs, tasks) matrix, got shape {s.shape}")
    rng = np.random.default_rng(seed)
    runs, tasks = s.shape
    stats = np.empty(N_RESAMPLES)
    cols = np.arange(tasks)
    for k in range(N_RESAMPLES):
        rows = rng.integers(0, runs, size=(runs, tasks))
        stats[k] = iqm(s[rows, cols])
    alpha = (1 - CONFIDENCE) / 2
    return Estimate(iqm(s), float(np.quantile(stats, alpha)), float(np.quantile(stats, 1 - alpha)))
