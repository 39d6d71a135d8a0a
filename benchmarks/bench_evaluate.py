"""Design evaluations per second: (a) random valid designs on a random task (4 TSLs, 20 boxes), (b) each
case study; in one process and with a pool of 2 workers.

    python benchmarks/bench_evaluate.py [--designs N] [--profile]

Every design is distinct, so the cache never answers; numba's compile is warmed up first. ``--profile``
prints the top lines of cProfile for (a) in one process. Profile of (a) when this docstring was written
(tottime, 2,000 designs, 6.2 s in all under cProfile):

    _solve_batch (ik.py, numba)        0.96 s   multi-start IK, 4 TSLs x up to 16 starts
    getClosestPoints (pybullet)        0.81 s   78,000 narrow-phase queries
    clearance (sim.py)                 0.41 s   its Python, around the numba broad phase
    _choose (evaluator.py)             0.26 s   ordering the IK solutions, batching the checks
    resetBasePositionAndOrientation    0.24 s   posing the pooled part bodies
    _robot (sim.py)                    0.20 s   per-design set-up of bodies and checked pairs
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from moirs_gym.design import random_design  # noqa: E402
from moirs_gym.evaluator import Evaluator, EvaluatorPool  # noqa: E402
from moirs_gym.task import load_task, task_from_dict  # noqa: E402

CASES = ["case_I_A", "case_I_B", "case_II_A", "case_II_B", "case_III"]


def random_task(rng: np.random.Generator, n_tsls: int = 4, n_boxes: int = 20):
    """TSLs anywhere in a 1.4 m wide cell in front of the robot, boxes of 0.05-0.15 m around them."""
    tsls = [{"position": rng.uniform([-0.6, -0.6, 0.05], [0.7, 0.6, 0.8]).tolist()} for _ in range(n_tsls)]
    boxes = []
    while len(boxes) < n_boxes:
        center = rng.uniform([-0.8, -0.8, 0.05], [0.9, 0.8, 0.9])
        size = rng.uniform(0.05, 0.15, 3)
        if np.linalg.norm(center[:2]) < 0.2 or any(np.linalg.norm(center - t["position"]) < 0.15 for t in tsls):
            continue  # keep the base and the TSLs themselves clear
        boxes.append({"type": "box", "center": center.tolist(), "size": size.tolist()})
    return task_from_dict({"name": "bench-random", "tsls": tsls, "obstacles": boxes})


def rate(pool: EvaluatorPool, designs, task) -> tuple[float, int]:
    start = time.perf_counter()
    results = pool.map(designs, task)
    return len(designs) / (time.perf_counter() - start), sum(r.feasible for r in results)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--designs", type=int, default=2000, help="designs per row (default 2000)")
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    tasks = {"random (4 TSLs, 20 boxes)": random_task(rng)}
    tasks |= {name: load_task(ROOT / "envs" / f"{name}.yaml") for name in CASES}
    if args.profile:
        ev = Evaluator()
        task = tasks["random (4 TSLs, 20 boxes)"]
        for d in [random_design(rng) for _ in range(200)]:
            ev.evaluate(d, task)
        designs = [random_design(rng) for _ in range(args.designs)]
        prof = cProfile.Profile()
        prof.runcall(lambda: [ev.evaluate(d, task) for d in designs])
        pstats.Stats(prof).sort_stats("tottime").print_stats(12)
        return
    print(f"{'task':28s} {'workers':>7s} {'evaluations/s':>14s} {'feasible':>9s}")
    for workers in (1, 2):
        with EvaluatorPool(workers) as pool:
            pool.map([random_design(rng) for _ in range(100 * workers)], tasks["random (4 TSLs, 20 boxes)"])  # warm-up
            for name, task in tasks.items():
                designs = [random_design(rng, conventional_only=task.conventional_only) for _ in range(args.designs)]
                per_s, feasible = rate(pool, designs, task)
                print(f"{name:28s} {workers:7d} {per_s:14.0f} {feasible:6d}/{len(designs)}", flush=True)


if __name__ == "__main__":
    main()
