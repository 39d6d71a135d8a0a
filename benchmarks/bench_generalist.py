"""Time a design of the screened generalist: policy sampling, the surrogate's ranking, its beam search.

    python benchmarks/bench_generalist.py [--cells 10]

On ``--cells`` Design-v1 test cells, with the shipped dense policy and surrogate and one torch thread
(as the designers run), for the screened zero-shot's settings (``ZERO_SHOT_SCREEN``) and best-of-K's
(``DEFAULT_CANDIDATES`` samples, the beam of ``GENERALIST_REFINE``), the two interleaved task by task:
seconds a task to sample the candidates (``complete_designs``), to rank them (``Surrogate.screen``)
and to run the beam search (``surrogate.refine``, the ranking included), and the total of sampling and
search, the inference time before the evaluations. For comparison, ``unscreened`` times the
unscreened zero-shot designer whole (``run_generalist(task, model=POLICY, samples=1)``: its
deterministic masked episode and the one evaluation of its design). Figures only, no pass/fail.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from moirs_gym.agents.ppo import (
    DEFAULT_SAMPLES,
    GENERALIST_OBJECTIVE_WEIGHT,
    complete_designs,
    load_model,
    run_generalist,
    screen_settings,
)
from moirs_gym.agents.surrogate import Surrogate, refine
from moirs_gym.agents.torch_threads import torch_threads
from moirs_gym.data import DENSE_POLICY, DENSE_SURROGATE
from moirs_gym.distributions import task_by_index

SETTINGS = {"zero-shot": screen_settings(1), "best-of-K": screen_settings(DEFAULT_SAMPLES)}  # run_generalist's


def main() -> None:
    """Time sampling, ranking and beam search of both settings on the cells, and the unscreened zero-shot."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=int, default=10, help="Design-v1 test cells (default 10)")
    args = parser.parse_args()
    policy, surrogate = load_model(DENSE_POLICY), Surrogate.load(DENSE_SURROGATE)
    times = {name: {"sample": [], "rank": [], "beam": []} for name in SETTINGS}
    unscreened = []
    with torch_threads():
        run_generalist(task_by_index("random-dense", "test", args.cells), model=policy)  # warm: numba, caches
        for i in range(args.cells):
            task = task_by_index("random-dense", "test", i)
            for name, (candidates, width, rounds) in SETTINGS.items():
                torch.manual_seed(i)
                start = time.perf_counter()
                pool = list(dict.fromkeys(complete_designs(policy, task, [()] * candidates)))
                sampled = time.perf_counter()
                score = surrogate.screen(task, GENERALIST_OBJECTIVE_WEIGHT)
                refine(task, pool, score, width, 0)
                ranked = time.perf_counter()
                refine(task, pool, score, width, rounds)
                searched = time.perf_counter()
                times[name]["sample"].append(sampled - start)
                times[name]["rank"].append(ranked - sampled)
                times[name]["beam"].append(searched - ranked)  # it ranks the pool again first, as run_generalist does
            start = time.perf_counter()
            run_generalist(task, model=policy, samples=1)
            unscreened.append(time.perf_counter() - start)
    print(f"{args.cells} test cells; seconds a task:")
    print(f"{'settings':>24s} {'part':>6s} {'median':>8s} {'max':>8s}")
    for name, (candidates, width, rounds) in SETTINGS.items():
        label = f"{name} ({candidates}, {width} x {rounds})"
        parts = times[name]
        for part, values in [*parts.items(), ("total", np.add(parts["sample"], parts["beam"]))]:
            print(f"{label:>24s} {part:>6s} {np.median(values):8.3f} {np.max(values):8.3f}")
    print(f"{'unscreened zero-shot':>24s} {'whole':>6s} {np.median(unscreened):8.3f} {np.max(unscreened):8.3f}")


if __name__ == "__main__":
    main()
