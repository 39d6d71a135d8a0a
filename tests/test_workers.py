"""``--workers auto``: the documented rule, the flag's parsing, and a pool that starts workers only for big batches."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from moirs_gym import limits
from moirs_gym.design import random_design
from moirs_gym.evaluator import EvaluatorPool
from moirs_gym.task import load_task
from moirs_gym.workers import (
    AUTO,
    DESIGNS_PER_WORKER,
    POOL_EVALUATIONS,
    RUN_POOL_EVALUATIONS,
    auto_runs,
    auto_workers,
    available_cores,
    free_cores,
)


def test_auto_gives_one_process_to_a_ga_population_and_a_worker_per_designs_per_worker():
    assert auto_workers(40, cores=2) == 1  # the GA's default population on the 2-core machine
    assert auto_workers(0, cores=8) == auto_workers(DESIGNS_PER_WORKER - 1, cores=8) == 1
    assert auto_workers(2 * DESIGNS_PER_WORKER, cores=8) == 2
    assert auto_workers(100 * DESIGNS_PER_WORKER, cores=3) == 3  # never more than the (free) cores
    assert auto_workers(100 * DESIGNS_PER_WORKER, cores=1) == 1
    # a run too short to earn the pool's start-up back: one process, whatever the batch
    assert auto_workers(100 * DESIGNS_PER_WORKER, evaluations=POOL_EVALUATIONS - 1, cores=8) == 1
    assert auto_workers(100 * DESIGNS_PER_WORKER, evaluations=POOL_EVALUATIONS, cores=8) == 8
    assert 1 <= free_cores() <= available_cores()


def test_auto_runs_go_side_by_side_once_they_hold_enough_evaluations():
    assert auto_runs(5, 3000, cores=2) == 2  # `design --runs 5` at the default budget on the 2-core machine
    assert auto_runs(2, 3000, cores=8) == 2 and auto_runs(5, 3000, cores=1) == 1  # a run a core, at most
    assert auto_runs(2, RUN_POOL_EVALUATIONS // 2 - 1, cores=8) == 1  # too short to earn the start-up back
    assert auto_runs(2, RUN_POOL_EVALUATIONS // 2, cores=8) == 2
    assert 1 <= auto_runs(4, 3000) <= free_cores()


@pytest.mark.parametrize(("text", "value"), [("auto", AUTO), (" AUTO ", AUTO), ("1", 1), ("3", 3)])
def test_workers_flag_takes_auto_or_a_count(text, value):
    assert limits.workers(text) == value


@pytest.mark.parametrize("text", ["0", "-1", "many", "1.5", "", str(limits.MAX_FORCED_WORKERS + 1)])
def test_workers_flag_refuses_anything_else_naming_auto(text):
    with pytest.raises(argparse.ArgumentTypeError, match="expected auto or an integer in 1.."):
        limits.workers(text)


def test_auto_pool_evaluates_small_batches_in_this_process_with_the_same_results():
    task = load_task("envs/case_I_B.yaml")
    rng = np.random.default_rng(1)
    designs = [random_design(rng, conventional_only=task.conventional_only) for _ in range(12)]
    with EvaluatorPool(AUTO) as auto, EvaluatorPool(1) as one:
        a, b = auto.map(designs, task), one.map(designs, task)
        assert auto._pool is None and auto.workers == 1  # no worker process was started
    strip = [{k: v for k, v in e.to_dict().items() if k != "eval_seconds"} for e in a]
    assert strip == [{k: v for k, v in e.to_dict().items() if k != "eval_seconds"} for e in b]
