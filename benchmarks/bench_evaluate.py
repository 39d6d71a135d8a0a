"""Design evaluations per second: (a) random valid designs on a random task (4 TSLs, 20 boxes), (b) each
case study; in one process and with a pool of 2 workers, or against another revision in the same run.

    python benchmarks/bench_evaluate.py [--designs N] [--profile] [--task NAME ...]
    python benchmarks/bench_evaluate.py --compare REV [--designs N] [--task NAME ...]

Every design is distinct, so the cache never answers; numba's compile is warmed up first. ``--profile``
prints the top lines of cProfile for the first task (a) in one process. ``--task design-v1`` adds a
task of the Design-v1 suite (random-dense, 48 boxes, a floor).

``--compare REV`` extracts the git revision REV (``git archive``) into a temporary folder and times its
evaluator against this tree's, one process each, on the same designs: the batches alternate between
the two (A B, then B A, ...), so both see the same machine load, and each process times only its own
evaluations. It prints evaluations/s of each and their ratio (this tree / REV), the ratio of CPU
seconds too (which a busy machine disturbs less), and on how many designs the two agree: the choices
(verdicts, objective, per TSL the chosen joint angles and their torques) and the distances, to 1e-9.
Absolute figures on a shared machine vary from run to run; the ratio is what to quote.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
# ``--serve TREE`` (the other end of --compare) imports moirs_gym from TREE, which must come first.
TREE = Path(sys.argv[sys.argv.index("--serve") + 1]) if "--serve" in sys.argv[:-1] else ROOT
sys.path.insert(0, str(TREE))

from moirs_gym.design import Design, random_design  # noqa: E402
from moirs_gym.evaluator import Evaluator, EvaluatorPool  # noqa: E402
from moirs_gym.task import load_task, task_from_dict  # noqa: E402

if TYPE_CHECKING:  # for the hints only: with --serve, TREE (another revision) is what is imported
    from moirs_gym.evaluator import Evaluation
    from moirs_gym.task import Task

CASES = ["case_I_A", "case_I_B", "case_II_A", "case_II_B", "case_III"]
RANDOM = "random (4 TSLs, 20 boxes)"
RANDOM_KEY = "random"
DESIGN_V1 = "design-v1"  # random-dense test task 4 of the Design-v1 suite: 4 TSLs, 48 boxes, a floor
TASKS = (RANDOM_KEY, *CASES, DESIGN_V1)  # --task choices
REPLY = "@@ "  # marks the server's replies on its stdout (C code may print there too)


def random_task_dict(rng: np.random.Generator, n_tsls: int = 4, n_boxes: int = 20) -> dict:
    """TSLs anywhere in a 1.4 m wide cell in front of the robot, boxes of 0.05-0.15 m around them."""
    tsls = [{"position": rng.uniform([-0.6, -0.6, 0.05], [0.7, 0.6, 0.8]).tolist()} for _ in range(n_tsls)]
    boxes = []
    while len(boxes) < n_boxes:
        center = rng.uniform([-0.8, -0.8, 0.05], [0.9, 0.8, 0.9])
        size = rng.uniform(0.05, 0.15, 3)
        if np.linalg.norm(center[:2]) < 0.2 or any(np.linalg.norm(center - t["position"]) < 0.15 for t in tsls):
            continue  # keep the base and the TSLs themselves clear
        boxes.append({"type": "box", "center": center.tolist(), "size": size.tolist()})
    return {"name": "bench-random", "tsls": tsls, "obstacles": boxes}


def task_specs(rng: np.random.Generator, names: list[str] | None = None) -> dict[str, dict]:
    """The benchmark's tasks (``names`` of :data:`TASKS`, default random and the cases) as specs both ends
    of --compare can load: a task mapping or a file path."""
    specs = {RANDOM: {"dict": random_task_dict(rng)}}  # drawn first, so that it is the same task whatever the names
    specs |= {name: {"path": str(ROOT / "envs" / f"{name}.yaml")} for name in CASES}
    if names is not None and DESIGN_V1 in names:
        from moirs_gym.suite import load_suite  # this tree's suite, as a mapping: any revision can load it

        specs[DESIGN_V1] = {"dict": load_suite().task("random-dense", "test", 4).to_dict()}
    keys = {RANDOM_KEY: RANDOM} | {name: name for name in CASES} | {DESIGN_V1: DESIGN_V1}
    return {keys[n]: specs[keys[n]] for n in (names or [RANDOM_KEY, *CASES])}


def load_spec(spec: dict) -> Task:
    """The task of a spec of :func:`task_specs`: from its mapping or its file."""
    return task_from_dict(spec["dict"]) if "dict" in spec else load_task(spec["path"])


def rate(pool: EvaluatorPool, designs: list[Design], task: Task) -> tuple[float, int]:
    """Evaluations per second of ``pool`` on ``designs``, and how many of them are feasible."""
    start = time.perf_counter()
    results = pool.map(designs, task)
    return len(designs) / (time.perf_counter() - start), sum(r.feasible for r in results)


# -- --compare: one server process per tree ------------------------------------------------------
def serve() -> None:
    """Evaluate batches sent as JSON lines on stdin with TREE's evaluator; reply with seconds and results."""
    tasks, pool = {}, EvaluatorPool(1)
    for line in sys.stdin:
        msg = json.loads(line)
        if msg["cmd"] == "task":
            tasks[msg["name"]] = load_spec(msg["spec"])
            reply: dict = {}
        else:
            task = tasks[msg["task"]]
            designs = [Design.parse(s, conventional_only=task.conventional_only) for s in msg["designs"]]
            start, cpu = time.perf_counter(), time.process_time()
            results = pool.map(designs, task)
            seconds = [time.perf_counter() - start, time.process_time() - cpu]
            reply = {"seconds": seconds, "results": [fingerprint(r) for r in results]}
        print(REPLY + json.dumps(reply), flush=True)


class Server:
    """A ``--serve`` process of ``script`` (default this benchmark, evaluating) with the moirs_gym of ``tree``."""

    def __init__(self, tree: Path, script: Path | None = None) -> None:
        cmd = [sys.executable, str(script or Path(__file__).resolve()), "--serve", str(tree)]
        env = {**os.environ, "PYTHONPATH": str(tree)}  # its subprocesses (if any) import the same tree
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)

    def ask(self, **msg: Any) -> dict:
        """Send ``msg`` as one JSON line and return the reply; an error if the process ended first."""
        self.proc.stdin.write(json.dumps(msg) + "\n")
        self.proc.stdin.flush()
        for line in self.proc.stdout:
            if line.startswith(REPLY):
                return json.loads(line[len(REPLY) :])
        raise RuntimeError(f"the --serve process ended (exit status {self.proc.wait()})")

    def close(self) -> None:
        """End the server (its stdin closed ends its loop) and wait for it."""
        self.proc.stdin.close()
        self.proc.wait()


def extract(rev: str, into: Path) -> str:
    """Write git revision ``rev`` of this repository into ``into``; its full commit id."""
    try:
        commit = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}"],
            check=True,
            capture_output=True,
            text=True,
        ).stdout.strip()
    except subprocess.CalledProcessError:
        sys.exit(f"bench_evaluate.py: error: --compare {rev}: not a revision of {ROOT}")
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return commit


def fingerprint(e: Evaluation) -> list[list]:
    """What two pipelines should agree on: the choices (verdicts, objective, per TSL the chosen joint angles
    and their torques), and the distances of those solutions."""
    choices = [e.feasible, e.reached, *e.constraints.values(), e.objective, e.max_torque_ratio]
    choices += [v for t in e.tsls for v in (t.collision_free, t.within_torque, *t.q, *t.torques)]
    distances = [e.worst_penetration]
    distances += [v for t in e.tsls for v in (t.min_obstacle_distance, t.min_floor_distance, t.min_self_distance)]
    return [choices, distances]


def same(a: list, b: list) -> bool:
    """The same values, to rounding (1e-9 in m, rad, Nm)."""
    if len(a) != len(b):
        return False
    for x, y in zip(a, b, strict=True):
        if isinstance(x, float) and isinstance(y, float):
            if not abs(x - y) <= 1e-9 * max(1.0, abs(x)):
                return False
        elif x != y:
            return False
    return True


def compare(rev: str, n_designs: int, batch: int, show: int, names: list[str] | None) -> None:
    """``--compare REV``: time REV's evaluator against this tree's on the same designs and print the rows."""
    rng = np.random.default_rng(0)
    specs = task_specs(rng, names)
    with tempfile.TemporaryDirectory(prefix="bench-compare-") as tmp:
        commit = extract(rev, Path(tmp))
        print(f"this tree ({ROOT}) against {rev} ({commit[:10]}), {n_designs} designs a task, batches of {batch}")
        print("starting both evaluators (a cold numba cache compiles, ~30 s) ...", flush=True)
        servers = {"rev": Server(Path(tmp)), "this": Server(ROOT)}
        try:
            for name, spec in specs.items():
                for s in servers.values():
                    s.ask(cmd="task", name=name, spec=spec)
            for name, spec in specs.items():  # compile (or load) the kernels, build obstacles and part bodies
                conventional = load_spec(spec).conventional_only
                warm = [random_design(rng, conventional_only=conventional).format() for _ in range(50)]
                for s in servers.values():
                    s.ask(cmd="run", task=name, designs=warm)
            head = f"{'task':28s} {rev[:12]:>12s} {'this tree':>12s} {'ratio':>7s} {'cpu':>7s}"
            print(f"{head} {'same choices, distances':>24s}")
            totals = {k: np.zeros(2) for k in servers}
            count = 0
            for name, spec in specs.items():
                conventional = load_spec(spec).conventional_only
                drawn = (random_design(rng, conventional_only=conventional).format() for _ in range(n_designs))
                designs = list(dict.fromkeys(drawn))
                seconds, agree, differ = alternate(servers, name, designs, batch)
                _row(name, seconds, len(designs), f"{agree[0]:7d} {agree[1]:7d} /{len(designs)}")
                for d, a, b in differ[:show]:
                    print(f"  differs: {d}\n    {rev}: {a}\n    this: {b}")
                totals = {k: totals[k] + seconds[k] for k in servers}
                count += len(designs)
            _row("all tasks", totals, count, "")
        finally:
            for s in servers.values():
                s.close()


def alternate(servers: dict[str, Server], task: str, designs: list[str], batch: int) -> tuple[dict, list, list]:
    """Each server's seconds over ``designs`` in batches taken in turn (A B, B A, ...), how many designs they
    agree on (choices, distances), and the designs whose results differ (with both fingerprints)."""
    seconds = {k: np.zeros(2) for k in servers}
    agree, differ = [0, 0], []
    for i in range(0, len(designs), batch):
        order = list(servers) if (i // batch) % 2 == 0 else list(servers)[::-1]
        replies = {k: servers[k].ask(cmd="run", task=task, designs=designs[i : i + batch]) for k in order}
        for k in servers:
            seconds[k] += replies[k]["seconds"]
        for d, a, b in zip(designs[i : i + batch], replies["rev"]["results"], replies["this"]["results"], strict=True):
            agreed = [same(x, y) for x, y in zip(a, b, strict=True)]
            agree = [n + ok for n, ok in zip(agree, agreed, strict=True)]
            if not all(agreed):
                differ.append((d, a, b))
    return seconds, agree, differ


def _row(label: str, seconds: dict[str, np.ndarray], n: int, tail: str) -> None:
    """Evaluations per (wall-clock) second of each, the ratio of those and the ratio of CPU seconds."""
    rev, this = n / seconds["rev"], n / seconds["this"]
    print(
        f"{label:28s} {rev[0]:10.0f}/s {this[0]:10.0f}/s {this[0] / rev[0]:6.2f}x {this[1] / rev[1]:6.2f}x {tail}",
        flush=True,
    )


def main() -> None:
    """Time the evaluator on each task (one process, then a pool of 2), or --profile, --compare or --serve."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--designs", type=int, default=2000, help="designs per row (default 2000)")
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--compare", metavar="REV", help="time this tree against git revision REV in the same run")
    parser.add_argument("--batch", type=int, default=100, help="--compare: designs per alternating batch (default 100)")
    parser.add_argument(
        "--show-differences",
        type=int,
        default=0,
        metavar="N",
        help="--compare: print N designs a task whose results differ",
    )
    parser.add_argument(
        "--task",
        action="append",
        choices=TASKS,
        help=f"a task to time (repeatable; default: random and the five cases; {DESIGN_V1}: a Design-v1 suite task, "
        "48 boxes)",
    )
    parser.add_argument("--serve", metavar="TREE", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve:
        serve()
        return
    if args.compare:
        compare(args.compare, args.designs, args.batch, args.show_differences, args.task)
        return
    rng = np.random.default_rng(0)
    tasks = {name: load_spec(spec) for name, spec in task_specs(rng, args.task).items()}
    if args.profile:
        ev = Evaluator()
        task = next(iter(tasks.values()))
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
            pool.map([random_design(rng) for _ in range(100 * workers)], next(iter(tasks.values())))  # warm-up
            for name, task in tasks.items():
                designs = [random_design(rng, conventional_only=task.conventional_only) for _ in range(args.designs)]
                per_s, feasible = rate(pool, designs, task)
                print(f"{name:28s} {workers:7d} {per_s:14.0f} {feasible:6d}/{len(designs)}", flush=True)


if __name__ == "__main__":
    main()
