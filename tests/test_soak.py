"""Soak tests (slow): tens of thousands of task switches in one process keep its memory flat.

PyBullet never frees a collision shape, so every task switch of the simulator used to leave the
task's obstacle shapes behind (~0.1 MB; 3,000 ``moirs/Design-v0`` episodes grew a process by 1 GB).
Memory is the resident set size from ``/proc/self/statm``: native memory, which ``tracemalloc``
does not see, included. Growth is measured after a warm-up that loads the libraries and fills the
bounded caches that fill quickly.
"""

from __future__ import annotations

import gc
import os
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import moirs_gym  # noqa: F401  (registers the environments)
from moirs_gym.design import random_design
from moirs_gym.distributions import task_by_index
from moirs_gym.evaluator import evaluate

pytestmark = pytest.mark.slow

GROWTH_LIMIT_MB = 50.0


def rss_mb() -> float:
    gc.collect()
    return int(Path("/proc/self/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def _episode(env, rng: np.random.Generator, options: dict | None = None) -> str:
    """One episode of a random policy that takes only unmasked actions; returns its task's key."""
    _, info = env.reset(seed=int(rng.integers(2**31)), options=options)
    key, done = info["task_key"], False
    while not done:
        action = rng.choice(np.flatnonzero(info["action_mask"]))
        _, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    assert "evaluation" in info  # the episode ended with a design evaluated on its task
    return key


def test_ten_thousand_design_episodes_on_changing_tasks_keep_memory_flat():
    """10,200 ``moirs/Design-v0`` episodes, each on another task than the one before.

    The first 1,200 draw fresh tasks as the environment does by default (each generated on the
    spot, which itself switches the simulator's task dozens of times); the other 9,000 reset onto
    200 of those tasks in turn through the ``options={"task": ...}`` of ``reset``, so every episode
    still switches task without paying ~0.1 s to generate one (10,000 fresh tasks take ~15 min).
    """
    env = gym.make("moirs/Design-v0")
    rng = np.random.default_rng(0)
    for _ in range(200):  # warm-up: libraries, compiled kernels, module caches
        _episode(env, rng)
    start = rss_mb()
    pool, keys = [], []
    for i in range(1000):
        keys.append(_episode(env, rng))
        if i % 5 == 0:
            pool.append(env.unwrapped.task)
    assert len(set(keys)) == len(keys)  # fresh tasks, never the same twice
    for i in range(9000):
        task = pool[i % len(pool)]
        assert _episode(env, rng, options={"task": task}) == task.key()
    growth = rss_mb() - start
    env.close()
    assert growth < GROWTH_LIMIT_MB, f"resident memory grew {growth:.1f} MB over 10,000 episodes"


def test_ten_thousand_evaluations_alternating_tasks_keep_memory_flat():
    """12,000 evaluations of random designs, each on another task than the one before."""
    tasks = [task_by_index("random-clutter", "test", i) for i in range(20)]
    rng = np.random.default_rng(1)
    for i in range(2000):  # warm-up, and fills the shared evaluator's bounded result cache
        evaluate(random_design(rng), tasks[i % len(tasks)])
    start = rss_mb()
    for i in range(10000):
        evaluate(random_design(rng), tasks[i % len(tasks)])
    growth = rss_mb() - start
    assert growth < GROWTH_LIMIT_MB, f"resident memory grew {growth:.1f} MB over 10,000 evaluations"
