"""Random search: uniformly drawn valid designs with the same budget interface as the GA (the floor to beat)."""

from __future__ import annotations

import numpy as np

from moirs_gym.agents.common import Archive, DesignResult, Progress, history_row, result_from, run_inputs
from moirs_gym.design import random_design
from moirs_gym.evaluator import Settings
from moirs_gym.library import LibraryError, load_library
from moirs_gym.task import Task


def run_random(
    task: Task,
    *,
    budget: int = 3000,
    seed: int = 0,
    workers: int = 1,
    progress: Progress | None = None,
    population: int = 40,
    eval_seed: int = 0,
    settings: Settings | None = None,
) -> DesignResult:
    """Evaluate ``budget`` distinct random valid designs (``design.random_design``); return the best.

    Designs are drawn in blocks of ``population`` (one history row per block, like a GA generation),
    so the history and the batch sizes match the GA's at the same budget. Repeated draws are skipped
    and cost nothing; the run also ends if many draws in a row are repeats (a tiny design space).
    """
    task = run_inputs(task, budget, seed, workers)
    order = load_library().rules.order
    if len(order) != 2:  # random_design draws the first and the last variant only
        raise LibraryError(f"rules.order {list(order)}: random search draws two variants")
    rng = np.random.default_rng(seed)
    history: list[dict] = []
    with Archive(task, budget, workers, eval_seed, settings, progress) as archive:
        block = 0
        while archive.remaining > 0:
            want = min(population, archive.remaining)
            batch: dict = {}
            for _ in range(50 * want):
                if len(batch) == want:
                    break
                d = random_design(rng, conventional_only=task.conventional_only)
                if d not in archive.evaluations:
                    batch[d] = None
            if not batch:
                break
            evals = archive.evaluate(list(batch))
            history.append(history_row(block, archive, evals, "random"))
            block += 1
        return result_from("random", archive, history, seed, {"population": population, "eval_seed": eval_seed})
