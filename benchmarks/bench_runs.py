"""Do runs side by side pay? ``moirs-gym design --runs R`` in one process against R runs over N processes.

    python benchmarks/bench_runs.py [--runs 4] [--budget 3000] [--workers 2] [--rounds 2] [--task case-II-B]

Times :func:`moirs_gym.design_run.run_runs` of the GA at its defaults (as ``moirs-gym design --agent ga``
runs it: the shipped screen on half of the children) with ``workers=1`` (the runs one after another in
this process) and ``workers=N`` (N processes, each started for the call, so their start-up counts), in
alternating rounds; prints the wall seconds of each, their ratio, and whether both returned the same
design (they must: every run carries its seed). ``--workers auto`` for runs
(``moirs_gym.workers.auto_runs``) is read from these figures: docs/evaluator.md, "Workers".
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from moirs_gym.data import DENSE_SURROGATE  # noqa: E402
from moirs_gym.design_run import DESIGN_SCREEN_SHARE, run_runs  # noqa: E402
from moirs_gym.references import task_by_name  # noqa: E402


def main() -> None:
    """Time run_runs with 1 and with --workers processes in alternating rounds; print both and the ratio."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=4)
    parser.add_argument("--budget", type=int, default=3000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=2, help="timings of each (default 2)")
    parser.add_argument("--task", default="case-II-B", help="a case study's name or a test task's (default case-II-B)")
    args = parser.parse_args()
    task = task_by_name(args.task)
    options = {"surrogate": DENSE_SURROGATE, "screen_share": DESIGN_SCREEN_SHARE}
    run_runs("ga", task, 1, 200, 0, 1, **options)  # warm: numba's kernels, the surrogate, caches
    times: dict[int, list[float]] = {1: [], args.workers: []}
    designs = set()
    for _ in range(args.rounds):
        for workers in times:
            start = time.perf_counter()
            result = run_runs("ga", task, args.runs, args.budget, 0, workers, **options)
            times[workers].append(time.perf_counter() - start)
            designs.add(result.design.format())
    one, many = (min(t) for t in times.values())
    print(f"{args.runs} GA runs at {args.budget} on {task.name}, best of {args.rounds} rounds:")
    print(f"  one process   {one:7.1f} s")
    print(f"  {args.workers} processes {many:7.1f} s   ({one / many:.2f}x)")
    print(f"  the same design from both: {len(designs) == 1} ({', '.join(sorted(designs))})")


if __name__ == "__main__":
    main()
