"""moirs_gym.stats: bootstrap intervals and the IQM, against direct computations."""

from __future__ import annotations

import numpy as np
import pytest

from moirs_gym.stats import iqm, iqm_ci, mean_ci


def test_mean_interval_brackets_the_mean_and_shrinks_with_more_tasks():
    rng = np.random.default_rng(1)
    few, many = rng.uniform(0, 1, 20), rng.uniform(0, 1, 2000)
    a, b = mean_ci(few), mean_ci(many)
    assert a.low < a.value < a.high and a.value == pytest.approx(few.mean())
    assert b.low < b.value < b.high and (b.high - b.low) < (a.high - a.low) / 4
    assert mean_ci(few) == a  # seeded: the same table twice
    assert mean_ci([0.5, 0.5, 0.5]).low == mean_ci([0.5, 0.5, 0.5]).high == 0.5


def test_iqm_trims_a_quarter_each_side():
    assert iqm(np.arange(8)) == pytest.approx(np.mean([2, 3, 4, 5]))
    assert iqm(np.array([1, 1, 1, 1, 1, 1, 100, -100])) == pytest.approx(1.0)


def test_iqm_interval_is_stratified_over_tasks():
    rng = np.random.default_rng(2)
    scores = rng.uniform(0, 1, (3, 200))
    e = iqm_ci(scores)
    assert e.low <= e.value <= e.high
    # Identical runs: resampling runs within a task changes nothing, so the interval collapses.
    same = np.repeat(scores[:1], 3, axis=0)
    s = iqm_ci(same)
    assert s.low == pytest.approx(s.value) == pytest.approx(s.high)
    with pytest.raises(ValueError, match="runs, tasks"):
        iqm_ci(np.zeros(3))
