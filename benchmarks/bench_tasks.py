"""Milliseconds per fresh task of each random family: what an environment drawing a new task every episode
waits for (``generate_task``; the suite's tasks are read, not generated). In one process, or against another
revision in the same run.

    python benchmarks/bench_tasks.py [--tasks N] [--profile FAMILY]
    python benchmarks/bench_tasks.py --compare REV [--tasks N] [--batch B]

The tasks are train-split indices from 10**6 on (past the suite, so random-dense is generated too), the
same in both trees; each process warms up (numba kernels, chains) on other indices first. ``--profile``
prints cProfile's top lines for one family.

``--compare REV`` works as ``bench_evaluate.py --compare`` does, with its helpers: REV is extracted with
``git archive``, one process per tree generates the tasks, batches alternating between the two (A B, then
B A, ...) so both see the same load, each timing only its own work. It prints ms per task of each, the
speed-up (REV's time / this tree's) in wall-clock and in CPU seconds, and on how many tasks the two trees
agree (the whole task: its mapping, extra included). On a shared machine, quote the ratio.
"""

from __future__ import annotations

import argparse
import cProfile
import hashlib
import json
import pstats
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

# First: with ``--serve TREE`` it puts TREE's moirs_gym first on sys.path.
from bench_evaluate import REPLY, ROOT, Server, extract  # noqa: I001

from moirs_gym.distributions import DISTRIBUTIONS, generate_task

if TYPE_CHECKING:  # for the hints only: with --serve, TREE (another revision) is what is imported
    from moirs_gym.task import Task

FIRST = 10**6  # first train index timed (the suite holds 0 .. 8191)
WARM = 3  # tasks per family generated before timing, at indices below FIRST


def fingerprint(task: Task) -> str:
    """A digest of the whole task (its mapping, extra included): the same in two trees iff the tasks are."""
    return hashlib.sha1(json.dumps(task.to_dict(), sort_keys=True).encode()).hexdigest()


def serve() -> None:
    """Generate the tasks asked for on stdin (JSON lines) with this tree's generator; reply with seconds and
    fingerprints."""
    for line in sys.stdin:
        msg = json.loads(line)
        start, cpu = time.perf_counter(), time.process_time()
        tasks = [generate_task(msg["family"], "train", i) for i in msg["indices"]]
        seconds = [time.perf_counter() - start, time.process_time() - cpu]
        print(REPLY + json.dumps({"seconds": seconds, "tasks": [fingerprint(t) for t in tasks]}), flush=True)


def compare(rev: str, n_tasks: int, batch: int) -> None:
    """``--compare REV``: time REV's task generator against this tree's on the same indices and print the rows."""
    with tempfile.TemporaryDirectory(prefix="bench-tasks-") as tmp:
        commit = extract(rev, Path(tmp))
        script = Path(__file__).resolve()
        print(f"this tree ({ROOT}) against {rev} ({commit[:10]}), {n_tasks} tasks a family, batches of {batch}")
        servers = {"rev": Server(Path(tmp), script), "this": Server(ROOT, script)}
        try:
            for family in DISTRIBUTIONS:
                for s in servers.values():
                    s.ask(family=family, indices=list(range(FIRST - WARM, FIRST)))
            print(f"{'family':16s} {rev[:12]:>17s} {'this tree':>17s} {'speed-up':>9s} {'cpu':>7s} {'same tasks':>11s}")
            for family in DISTRIBUTIONS:
                seconds = {k: [0.0, 0.0] for k in servers}
                same = 0
                for i in range(FIRST, FIRST + n_tasks, batch):
                    indices = list(range(i, min(i + batch, FIRST + n_tasks)))
                    order = list(servers) if (i - FIRST) // batch % 2 == 0 else list(servers)[::-1]
                    replies = {k: servers[k].ask(family=family, indices=indices) for k in order}
                    for k in servers:
                        seconds[k] = [a + b for a, b in zip(seconds[k], replies[k]["seconds"], strict=True)]
                    same += sum(a == b for a, b in zip(replies["rev"]["tasks"], replies["this"]["tasks"], strict=True))
                ms = {k: 1000 * seconds[k][0] / n_tasks for k in servers}
                cpu = seconds["rev"][1] / seconds["this"][1]
                print(
                    f"{family:16s} {ms['rev']:9.2f} ms/task {ms['this']:9.2f} ms/task {ms['rev'] / ms['this']:8.2f}x "
                    f"{cpu:6.2f}x {same:7d}/{n_tasks}",
                    flush=True,
                )
        finally:
            for s in servers.values():
                s.close()


def main() -> None:
    """Print ms per fresh task of each family, or --profile one, or --compare or --serve."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", type=int, default=40, help="tasks timed per family (default 40)")
    parser.add_argument("--compare", metavar="REV", help="time this tree against git revision REV in the same run")
    parser.add_argument("--batch", type=int, default=5, help="--compare: tasks per alternating batch (default 5)")
    parser.add_argument("--profile", choices=DISTRIBUTIONS, metavar="FAMILY", help="cProfile one family's tasks")
    parser.add_argument("--serve", metavar="TREE", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve:
        serve()
        return
    if args.compare:
        compare(args.compare, args.tasks, args.batch)
        return
    indices = range(FIRST, FIRST + args.tasks)
    for family in DISTRIBUTIONS:
        for i in range(FIRST - WARM, FIRST):
            generate_task(family, "train", i)
    if args.profile:
        prof = cProfile.Profile()
        prof.runcall(lambda: [generate_task(args.profile, "train", i) for i in indices])
        pstats.Stats(prof).sort_stats("cumtime").print_stats(20)
        return
    print(f"{'family':16s} {'ms/task':>9s}")
    for family in DISTRIBUTIONS:
        start = time.perf_counter()
        for i in indices:
            generate_task(family, "train", i)
        print(f"{family:16s} {1000 * (time.perf_counter() - start) / args.tasks:9.2f}", flush=True)


if __name__ == "__main__":
    main()
