"""The screened zero-shot's settings side by side: quality and time, paired run by run.

    python benchmarks/bench_zero_shot.py [--split validation|test] [--first N] [--cells 300] [--seeds 0]
        [--settings 1024x32x3,256x8x3]

Each setting is ``CANDIDATESxWIDTHxROUNDS``: the policy samples the surrogate ranks and its beam search
from them (``run_generalist(task, model=POLICY, samples=1, surrogate=SURROGATE, candidates=C,
refine_width=W, refine_rounds=R)``, the shipped dense policy and surrogate). On ``--cells`` cells from
``--first`` (validation: ``random-dense`` train-split cells from 8192, never trained on, scored against
the cell's generating design as ``scripts/validate_v1.py`` does; test: the leaderboard's test tasks from
0, scored against the shipped references) and each sampling seed of ``--seeds``, it prints per setting
the mean score, the share solved, the median seconds a design (inference and its one evaluation; the
settings interleaved run by run, so under the same load) and the paired differences of the score and
of the share solved to the first setting's, with 95 % bootstrap intervals. Figures only, no pass/fail.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from moirs_gym.agents.ppo import load_model, run_generalist
from moirs_gym.agents.surrogate import Surrogate
from moirs_gym.agents.torch_threads import torch_threads
from moirs_gym.data import DENSE_POLICY, DENSE_SURROGATE
from moirs_gym.design import Design
from moirs_gym.distributions import task_by_index
from moirs_gym.evaluator import Evaluator
from moirs_gym.references import reference_for, score
from moirs_gym.stats import mean_ci
from moirs_gym.suite import VALIDATION_FAMILY, VALIDATION_FIRST


def setting(text: str) -> tuple[int, int, int]:
    """The argparse type of a --settings item: ``CANDIDATESxWIDTHxROUNDS`` as three ints."""
    parts = text.split("x")
    if len(parts) != 3 or not all(p.isdigit() for p in parts):
        raise argparse.ArgumentTypeError(f"{text!r}: expected CANDIDATESxWIDTHxROUNDS, e.g. 256x8x3")
    return int(parts[0]), int(parts[1]), int(parts[2])


def main() -> None:
    """Run every setting on the cells and seeds, interleaved; print each one's figures and its paired differences."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", choices=("validation", "test"), default="validation", help="(default validation)")
    parser.add_argument("--first", type=int, help=f"first cell (default {VALIDATION_FIRST} for validation, 0 for test)")
    parser.add_argument("--cells", type=int, default=300, help="cells (default 300)")
    parser.add_argument("--seeds", type=lambda s: [int(x) for x in s.split(",")], default=[0], help="sampling seeds")
    parser.add_argument(
        "--settings",
        type=lambda s: [setting(x) for x in s.split(",")],
        default=[(1024, 32, 3), (256, 8, 3)],
        help="comma-separated CANDIDATESxWIDTHxROUNDS, the first the baseline (default 1024x32x3,256x8x3)",
    )
    args = parser.parse_args()
    test = args.split == "test"
    first = args.first if args.first is not None else 0 if test else VALIDATION_FIRST
    family, split = ("random-dense", "test") if test else (VALIDATION_FAMILY, "train")
    tasks = [task_by_index(family, split, i) for i in range(first, first + args.cells)]
    if test:
        refs = [getattr(reference_for(t), "objective", None) for t in tasks]
    else:
        with Evaluator() as evaluator:
            refs = [evaluator.evaluate(Design.parse(t.extra["generator"]["design"]), t).objective for t in tasks]
    policy, surrogate = load_model(DENSE_POLICY), Surrogate.load(DENSE_SURROGATE)
    scores: dict[tuple, list[float]] = {s: [] for s in args.settings}
    solved: dict[tuple, list[float]] = {s: [] for s in args.settings}
    seconds: dict[tuple, list[float]] = {s: [] for s in args.settings}
    with torch_threads():
        run_generalist(tasks[0], model=policy, surrogate=surrogate)  # warm: numba, caches
        for seed in args.seeds:
            for task, ref in zip(tasks, refs, strict=True):
                for s in args.settings:
                    start = time.perf_counter()
                    e = run_generalist(
                        task,
                        model=policy,
                        samples=1,
                        seed=seed,
                        surrogate=surrogate,
                        candidates=s[0],
                        refine_width=s[1],
                        refine_rounds=s[2],
                    ).evaluation
                    seconds[s].append(time.perf_counter() - start)
                    scores[s].append(score(e.feasible, e.objective, ref))
                    solved[s].append(float(e.feasible))
    base = args.settings[0]
    seeds = ",".join(map(str, args.seeds))
    print(f"{args.cells} {args.split} cells {family}/{split}/{first}.., sampling seeds {seeds}")
    print("| candidates, beam | mean score | solved | median s a design | score - the first's | solved - the first's |")
    print("|---|---:|---:|---:|---:|---:|")
    for s in args.settings:
        diff = mean_ci(np.subtract(scores[s], scores[base]))
        more = mean_ci(np.subtract(solved[s], solved[base]))
        print(
            f"| {s[0]}, {s[1]} x {s[2]} | {np.mean(scores[s]):.4f} | {np.mean(solved[s]):.1%} | "
            f"{np.median(seconds[s]):.3f} | {diff.format(4)} | {more.format(3)} |"
        )


if __name__ == "__main__":
    main()
