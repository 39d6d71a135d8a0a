"""Time a design of the screened generalist: policy sampling, the surrogate's ranking, its beam search.

    python benchmarks/bench_generalist.py [--cells 10] [--candidates 1024]

On ``--cells`` Design-v1 test cells, with the shipped dense policy and surrogate and one torch thread
(as the designers run): seconds a task to sample the candidates (``complete_designs``), to rank them
(``Surrogate.screen``) and to run the beam search of ``GENERALIST_REFINE`` (``surrogate.refine``, the
ranking included), and the total of sampling and search: the screened zero-shot's inference time
before its one evaluation. For comparison, ``zero-shot`` times the unscreened zero-shot designer whole
(``run_generalist(task, model=POLICY, samples=1)``: its deterministic masked episode and the one
evaluation of its design). Figures only, no pass/fail.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from moirs_gym.agents.ppo import (
    GENERALIST_OBJECTIVE_WEIGHT,
    GENERALIST_REFINE,
    complete_designs,
    load_model,
    run_generalist,
)
from moirs_gym.agents.surrogate import Surrogate, refine
from moirs_gym.agents.torch_threads import torch_threads
from moirs_gym.data import DENSE_POLICY, DENSE_SURROGATE
from moirs_gym.distributions import task_by_index


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=int, default=10, help="Design-v1 test cells (default 10)")
    parser.add_argument("--candidates", type=int, default=1024, help="policy samples a task (default 1024)")
    args = parser.parse_args()
    policy, surrogate = load_model(DENSE_POLICY), Surrogate.load(DENSE_SURROGATE)
    width, rounds = GENERALIST_REFINE
    times: dict[str, list[float]] = {"sample": [], "rank": [], "beam": []}
    zero_shot = []
    with torch_threads():
        run_generalist(task_by_index("random-dense", "test", args.cells), model=policy)  # warm: numba, caches
        for i in range(args.cells):
            task = task_by_index("random-dense", "test", i)
            torch.manual_seed(i)
            start = time.perf_counter()
            pool = list(dict.fromkeys(complete_designs(policy, task, [()] * args.candidates)))
            sampled = time.perf_counter()
            score = surrogate.screen(task, GENERALIST_OBJECTIVE_WEIGHT)
            refine(task, pool, score, width, 0)
            ranked = time.perf_counter()
            refine(task, pool, score, width, rounds)
            searched = time.perf_counter()
            times["sample"].append(sampled - start)
            times["rank"].append(ranked - sampled)
            times["beam"].append(searched - ranked)  # it ranks the pool again first, as run_generalist does
            start = time.perf_counter()
            run_generalist(task, model=policy, samples=1)
            zero_shot.append(time.perf_counter() - start)
    total = np.add(times["sample"], times["beam"])
    print(f"{args.cells} test cells, {args.candidates} candidates, beam {width} x {rounds}; seconds a task:")
    print(f"{'part':>9s} {'median':>8s} {'max':>8s}")
    for name, values in [*times.items(), ("total", total), ("zero-shot", zero_shot)]:
        print(f"{name:>9s} {np.median(values):8.3f} {np.max(values):8.3f}")


if __name__ == "__main__":
    main()
