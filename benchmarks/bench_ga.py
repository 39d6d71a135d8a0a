"""How fast the GA runs: evaluator cost per design, the GA's own overhead, and a full run per case.

    python benchmarks/bench_ga.py                    # budget 3000, workers 1 and 2, case I-A
    python benchmarks/bench_ga.py --cases I_A II_B --budget 1000 --workers 2

Prints figures only (no pass/fail): ms per evaluation with 1 and 2 workers, the operators' share of a
run (selection, crossover, mutation, repair, per child), and seconds per run at the given budget.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from moirs_gym.agents.common import Archive, fitness  # noqa: E402
from moirs_gym.agents.ga import GA, run_ga  # noqa: E402
from moirs_gym.design import random_design  # noqa: E402
from moirs_gym.evaluator import EvaluatorPool  # noqa: E402
from moirs_gym.task import load_task  # noqa: E402


def main() -> None:
    """Print per case the ms per evaluation, the GA's operator cost per child and the seconds per run."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="*", default=["I_A"])
    ap.add_argument("--budget", type=int, default=3000)
    ap.add_argument("--workers", nargs="*", type=int, default=[1, 2])
    ap.add_argument("--designs", type=int, default=300, help="random designs for the per-evaluation timing")
    args = ap.parse_args()
    for case in args.cases:
        task = load_task(ROOT / "envs" / f"case_{case}.yaml")
        rng = np.random.default_rng(0)
        designs = list(
            dict.fromkeys(random_design(rng, conventional_only=task.conventional_only) for _ in range(args.designs))
        )
        for w in args.workers:
            with EvaluatorPool(w) as pool:
                pool.map(designs[:4], task)  # warm up: numba, PyBullet, worker start
                t = time.perf_counter()
                pool.map(designs[4:], task)
                ms = (time.perf_counter() - t) / (len(designs) - 4) * 1000
            print(f"{case}: {ms:.2f} ms per evaluation of a random design with {w} worker(s)")
        # The GA's operators alone: children bred from a fixed evaluated population, nothing evaluated.
        with Archive(task, budget=80) as archive:
            ga = GA(task, archive, np.random.default_rng(0), population=40)
            xs, ds = ga._initial()
            evals = archive.evaluate(ds)
            fit = np.array([fitness(e) for e in evals])
            t = time.perf_counter()
            for _ in range(2000):
                ga._offspring(xs, fit, set())
            print(f"{case}: {(time.perf_counter() - t) / 2000 * 1e6:.0f} us per child (select, cross, mutate, repair)")
        for w in args.workers:
            t = time.perf_counter()
            r = run_ga(task, budget=args.budget, seed=0, workers=w)
            status = f"f = {r.evaluation.objective:.3f}" if r.feasible else "infeasible"
            print(
                f"{case}: GA budget {args.budget}, {w} worker(s): {time.perf_counter() - t:.1f} s, "
                f"{r.evaluations} evaluations, {len(r.history)} history rows, best {r.design} ({status})"
            )


if __name__ == "__main__":
    main()
