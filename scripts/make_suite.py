"""Generate the Design-v1 task suite file (``moirs_gym.suite``): the same bytes on every run.

    python scripts/make_suite.py --workers 2 --out /tmp/design_v1.npz

Each task is a pure function of (family, split, index), so the file depends only on the generator's
code, and the evaluator's that confirms its arms: since the shipped file was made, an evaluator fix
changed a few tasks (``moirs_gym.suite.REGENERATED_OTHERWISE``), and the shipped file is kept as it is.
``tests/test_suite.py`` compares the regenerated test split with it.
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from moirs_gym import limits  # noqa: E402
from moirs_gym.distributions import generate_task  # noqa: E402
from moirs_gym.errors import InputError, run_main  # noqa: E402
from moirs_gym.outdir import claim_file  # noqa: E402
from moirs_gym.suite import SUITE_FAMILIES, SUITE_SIZES, SUITE_VERSION, encode_tasks, write_suite  # noqa: E402
from moirs_gym.task import Task  # noqa: E402

PROG = "make_suite.py"


def _make(job: tuple[str, str, int]) -> Task:
    """One (family, split, index) task; at module level so the process pool can pickle it."""
    return generate_task(*job)


def main(argv: list[str] | None = None) -> int:
    """Generate every task of the suite and write the file; bad input is one error line and exit 2."""
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, help="the suite file to write (its folder is created)")
    p.add_argument("--overwrite", action="store_true", help="replace --out if the file exists")
    p.add_argument(
        "--workers",
        type=limits.int_range(1, limits.MAX_FORCED_WORKERS),
        default=1,
        help="generator processes (default 1)",
    )
    limits.add_force_workers(p, "--workers")
    most = limits.MAX_N_TASKS
    p.add_argument(
        "--train", type=limits.int_range(1, most), default=SUITE_SIZES["train"], help="training pool size per family"
    )
    p.add_argument("--test", type=limits.int_range(0, most), default=SUITE_SIZES["test"], help="test tasks per family")
    args = p.parse_args(argv)

    def body() -> int:
        from tqdm import tqdm

        if args.out is None:
            raise InputError("--out is required")
        limits.check_workers(args.workers, "--workers", args.force_workers)
        out = claim_file(args.out, overwrite=args.overwrite, suffixes=(".npz",))  # after the checks: it makes folders
        sizes = {"test": args.test, "train": args.train}
        jobs = [(f, s, i) for f in SUITE_FAMILIES for s, n in sizes.items() for i in range(n)]
        with ProcessPoolExecutor(args.workers) as pool:
            tasks = list(tqdm(pool.map(_make, jobs, chunksize=16), total=len(jobs), desc="tasks", unit="task"))
        arrays, start = {}, 0
        for f in SUITE_FAMILIES:
            for s, n in sizes.items():
                for key, value in encode_tasks(tasks[start : start + n]).items():
                    arrays[f"{f}/{s}/{key}"] = value
                start += n
        meta = {"version": SUITE_VERSION, "families": list(SUITE_FAMILIES), "sizes": sizes}
        print(write_suite(out, arrays, meta))
        return 0

    return run_main(PROG, body)


if __name__ == "__main__":
    sys.exit(main())
