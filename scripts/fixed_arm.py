"""Task-blind baselines for the learned designer: the best fixed arm and the best fixed portfolio.

A designer that ignores the task can still solve many random-clutter tasks with one well-chosen
arm. This script measures how many, so that a learned designer's zero-shot and best-of-K success
can be read against what needs no look at the task at all:

1. candidates: the generating designs of training tasks ``0 .. --candidates - 1`` (each solves its
   own task by construction, so they span the arms the distribution asks for), and ``--also COMP``;
2. every candidate is evaluated on training tasks ``0 .. --fit-tasks - 1``;
3. **fixed arm**: the candidate feasible on the most of those tasks (ties: lower mean objective);
   **fixed portfolio of K**: K candidates chosen greedily for the most training tasks covered;
4. both are evaluated on test tasks ``0 .. --test-tasks - 1`` (never used to choose them): a task is
   solved by the portfolio if one of its K arms is feasible on it (K evaluations, like best-of-K).

    python scripts/fixed_arm.py --out results/fixed_arm.json
    python scripts/fixed_arm.py --distribution random-dense --out results/fixed_arm_dense.json

The JSON it writes is also what ``evaluate.py --agents fixed-arm,fixed-portfolio --fixed FILE`` runs.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from moirs_gym import limits  # noqa: E402
from moirs_gym.design import Design, DesignError  # noqa: E402
from moirs_gym.distributions import DISTRIBUTIONS, SPLIT_SIZES, task_by_index  # noqa: E402
from moirs_gym.errors import InputError, run_main  # noqa: E402
from moirs_gym.evaluator import EvaluatorPool  # noqa: E402
from moirs_gym.files import write_atomic  # noqa: E402
from moirs_gym.outdir import claim_file, out_path  # noqa: E402

PROG = "fixed_arm.py"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line, parsed; flag combinations the run could not honour are usage errors here."""
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    tasks = limits.int_range(1, limits.MAX_N_TASKS)
    p.add_argument("--distribution", default="random-clutter", choices=DISTRIBUTIONS, help="the task family")
    p.add_argument("--candidates", type=tasks, default=300, help="generating designs of training tasks to try")
    p.add_argument("--fit-tasks", type=tasks, default=200, help="training tasks the choice is made on")
    test_tasks = limits.int_range(1, SPLIT_SIZES["test"])
    p.add_argument("--test-tasks", type=test_tasks, default=200, help="held-out test tasks it is scored on")
    p.add_argument("--portfolio", type=tasks, default=16, help="K arms of the fixed portfolio")
    p.add_argument("--also", action="append", default=[], metavar="COMP", help="another candidate (repeatable)")
    p.add_argument(
        "--workers", type=limits.workers, default="auto", help="evaluator processes, at most the cores (default auto)"
    )
    limits.add_force_workers(p, "--workers")
    p.add_argument("--out", type=out_path, default=None, help="write the result as JSON here (a new .json file)")
    p.add_argument("--overwrite", action="store_true", help="replace --out if the file exists")
    args = p.parse_args(argv)
    if args.overwrite and args.out is None:  # an option the run would ignore
        p.error("--overwrite replaces --out: it needs --out")
    if args.portfolio > args.candidates:
        p.error(f"--portfolio {args.portfolio} exceeds --candidates {args.candidates}")
    return args


def feasibility(
    pool: EvaluatorPool, designs: list[Design], distribution: str, split: str, n_tasks: int
) -> tuple[np.ndarray, np.ndarray]:
    """(feasible, objective) matrices of shape (designs, tasks); objective is NaN where infeasible."""
    feasible = np.zeros((len(designs), n_tasks), dtype=bool)
    objective = np.full((len(designs), n_tasks), np.nan)
    for j in tqdm(range(n_tasks), desc=f"{split} tasks", unit="task"):
        for i, e in enumerate(pool.map(designs, task_by_index(distribution, split, j))):
            feasible[i, j] = e.feasible
            if e.feasible:
                objective[i, j] = e.objective
    return feasible, objective


def greedy_portfolio(feasible: np.ndarray, k: int) -> list[int]:
    """K rows that together cover the most columns, picked greedily (max coverage is NP-hard)."""
    chosen: list[int] = []
    covered = np.zeros(feasible.shape[1], dtype=bool)
    for _ in range(k):
        gain = (feasible & ~covered).sum(axis=1)
        gain[chosen] = -1
        best = int(np.argmax(gain + feasible.sum(axis=1) / (feasible.shape[1] + 1)))  # ties: the broader arm
        chosen.append(best)
        covered |= feasible[best]
    return chosen


def main(argv: list[str] | None = None) -> int:
    """Run the baselines; bad input (an InputError or OSError about a path) is one error line and exit 2."""
    args = parse_args(argv)
    return run_main(PROG, lambda: run(args))


def run(args: argparse.Namespace) -> int:
    """Choose the fixed arm and portfolio, score them, print (and with --out write) the JSON."""
    limits.check_workers(args.workers, "--workers", args.force_workers)
    also = []
    for comp in args.also:  # checked before the candidates are generated
        try:
            also.append(Design.parse(comp))
        except DesignError as e:
            raise InputError(f"--also {limits.shown(comp)}: {e}") from None
    start = time.perf_counter()
    out = claim_file(args.out, overwrite=args.overwrite, suffixes=(".json",)) if args.out is not None else None
    designs = list(
        dict.fromkeys(
            Design.parse(task_by_index(args.distribution, "train", i).extra["generator"]["design"])
            for i in tqdm(range(args.candidates), desc="candidates", unit="task")
        )
    )
    designs += [d for d in dict.fromkeys(also) if d not in designs]
    with EvaluatorPool(args.workers) as pool:
        fit_ok, fit_obj = feasibility(pool, designs, args.distribution, "train", args.fit_tasks)
        rate = fit_ok.mean(axis=1)
        solved = fit_ok.sum(axis=1)
        mean_obj = np.where(solved > 0, np.nansum(fit_obj, axis=1) / np.maximum(solved, 1), np.inf)
        best = int(np.lexsort((mean_obj, -rate))[0])
        portfolio = greedy_portfolio(fit_ok, min(args.portfolio, len(designs)))
        chosen = [designs[best], *(designs[i] for i in portfolio)]
        test_ok, test_obj = feasibility(pool, chosen, args.distribution, "test", args.test_tasks)
    arm_ok, port_ok = test_ok[0], test_ok[1:].any(axis=0)
    port_obj = np.nanmin(np.where(test_ok[1:], test_obj[1:], np.nan), axis=0, initial=np.inf)
    result = {
        "command": " ".join(["python", *sys.argv]),
        "distribution": args.distribution,
        "candidates": len(designs),
        "fit_tasks": args.fit_tasks,
        "test_tasks": args.test_tasks,
        "fixed_arm": {
            "design": designs[best].format(),
            "dof": designs[best].dof,
            "train_success": float(rate[best]),
            "test_success": float(arm_ok.mean()),
            "test_mean_objective": float(np.nanmean(test_obj[0])) if arm_ok.any() else None,
        },
        "fixed_portfolio": {
            "k": len(portfolio),
            "designs": [designs[i].format() for i in portfolio],
            "train_success": float(fit_ok[portfolio].any(axis=0).mean()),
            "test_success": float(port_ok.mean()),
            "test_mean_objective": float(port_obj[port_ok].mean()) if port_ok.any() else None,
        },
        "seconds": round(time.perf_counter() - start, 1),
    }
    text = json.dumps(result, indent=2)
    if out is not None:
        write_atomic(out, text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
