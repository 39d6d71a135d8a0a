"""When do evaluator worker processes pay? One batch of designs in one process against a pool of N workers.

    python benchmarks/bench_workers.py [--batches 10 40 100 400] [--workers 2] [--task envs/case_II_B.yaml]

For each batch size: new random designs (the cache never answers) evaluated by ``EvaluatorPool(1)``
and by ``EvaluatorPool(N)`` in alternating rounds, both pools started (and warmed up) beforehand;
prints ms per batch of each, their ratio, and the pool's start-up time. ``--workers auto``
(``moirs_gym.workers.auto_workers``) is derived from these figures: docs/evaluator.md, "Workers".
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from moirs_gym.design import random_design  # noqa: E402
from moirs_gym.evaluator import EvaluatorPool  # noqa: E402
from moirs_gym.task import load_task  # noqa: E402


def main() -> None:
    """Time batches of each size on a pool of 1 and of --workers in alternating rounds; print the ratios."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[10, 40, 100, 400])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=6, help="batches timed per size and pool (default 6)")
    parser.add_argument("--task", type=Path, default=ROOT / "envs" / "case_II_B.yaml")
    args = parser.parse_args()
    task = load_task(args.task)
    rng = np.random.default_rng(0)

    def fresh(n: int) -> list:
        return [random_design(rng, conventional_only=task.conventional_only) for _ in range(n)]

    start = time.perf_counter()
    many = EvaluatorPool(args.workers)
    many.map(fresh(4 * args.workers), task)  # every worker up: imports, kernels from the cache, the task
    startup = time.perf_counter() - start
    one = EvaluatorPool(1)
    one.map(fresh(20), task)
    pools = {1: one, args.workers: many}
    print(f"pool of {args.workers} started and warmed up in {startup:.1f} s; task {task.name}")
    print(f"{'batch':>6s} {'1 process ms':>13s} {f'{args.workers} workers ms':>13s} {'ratio':>6s}")
    try:
        for size in args.batches:
            seconds = dict.fromkeys(pools, 0.0)
            for r in range(args.rounds):
                for w in pools if r % 2 == 0 else list(pools)[::-1]:
                    designs = fresh(size)
                    t = time.perf_counter()
                    pools[w].map(designs, task)
                    seconds[w] += time.perf_counter() - t
            a, b = (seconds[w] / args.rounds * 1e3 for w in pools)
            print(f"{size:6d} {a:13.1f} {b:13.1f} {a / b:5.2f}x", flush=True)
    finally:
        many.close()
        one.close()


if __name__ == "__main__":
    main()
