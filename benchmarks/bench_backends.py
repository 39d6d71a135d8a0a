"""The cost of Ray against the local process pool: one 40-run evaluate.py study on each, side by side.

    python benchmarks/bench_backends.py [--repeats N] [--jobs 2]

Runs the same study (GA and random search at budgets 200 and 1000 on 10 test tasks of random-clutter,
seed 0: 40 runs) as two evaluate.py commands, ``--jobs N`` on the local pool and ``--backend ray``
(evaluate.py starting its own local Ray with this machine's cores, so Ray's start-up is counted), and
prints both wall times, their ratio (ray / local; the target is <= 1.2 on 2 cores) and whether the
two results.csv are identical but for the measured seconds. With ``--repeats N`` the two alternate N
times and the best time of each counts (the machine may be shared). Exit status 1 when the results
differ. The figure is in docs/scale-out.md.
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STUDY = [
    "--agents", "ga,random", "--distribution", "random-clutter", "--split", "test", "--n-tasks", "10",
    "--budget", "200,1000", "--seeds", "0",
]  # fmt: skip
RUNS = 2 * 10 * 2  # agents x tasks x budgets


def _rows(out: Path) -> list[dict]:
    """results.csv without the wall time of each run, the one column that may differ."""
    with open(out / "results.csv") as f:
        return [{k: v for k, v in r.items() if k != "seconds"} for r in csv.DictReader(f)]


def _study(backend: list[str], out: Path) -> float:
    """Seconds of one evaluate.py study into ``out`` (a new folder)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    env.pop("RAY_ADDRESS", None)  # the local Ray on this machine is what is measured
    command = [sys.executable, str(ROOT / "evaluate.py"), *STUDY, *backend, "--out", str(out)]
    start = time.perf_counter()
    subprocess.run(command, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> int:
    """Time the study on the local pool and on Ray; exit 1 when their results differ."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=1, help="alternate the two studies N times, keep the best")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="processes of the local pool")
    args = ap.parse_args()
    local_args, ray_args = ["--jobs", str(args.jobs)], ["--backend", "ray"]
    times: dict[str, list[float]] = {"local": [], "ray": []}
    with tempfile.TemporaryDirectory(prefix="bench-backends-") as tmp:
        for k in range(args.repeats):
            for name, flags in (("local", local_args), ("ray", ray_args)):
                times[name].append(_study(flags, Path(tmp) / f"{name}-{k}"))
                print(f"{name:5s} run {k + 1}: {times[name][-1]:.1f} s", flush=True)
        same = all(_rows(Path(tmp) / f"ray-{k}") == _rows(Path(tmp) / f"local-{k}") for k in range(args.repeats))
    local, ray = min(times["local"]), min(times["ray"])
    print(f"study: evaluate.py {' '.join(STUDY)} ({RUNS} runs), {os.cpu_count()} cores")
    print(f"local pool (--jobs {args.jobs}): {local:.1f} s")
    print(f"ray (--backend ray, a local Ray of {os.cpu_count()} CPUs): {ray:.1f} s")
    print(f"ratio ray / local: {ray / local:.2f} (target <= 1.20)")
    print(f"results identical (but the seconds of each run): {'yes' if same else 'NO'}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
