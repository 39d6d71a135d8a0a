"""Pick a training run's checkpoint by its success on validation tasks, never on the test split.

Validation tasks are training-split tasks far beyond any training pool (indices from
``--first``, default 1,000,000; a run's pool is the first ``env.num_tasks`` indices), so they are
unseen in training, and choosing on them leaves the test split for the final, unbiased figures.
Every checkpoint from ``--from-step`` on, plus the final ``model.zip``, plays one deterministic
episode per validation task; the scores (steps, success rate, mean objective) are printed, and
written as CSV to ``--out FILE.csv`` if given (a new file; the run folder is train.py's and is
left alone), and the best checkpoint (ties: the later one) is printed. ``--split test`` measures a
chosen model on other test tasks; never choose a checkpoint with it.

    python scripts/select_checkpoint.py runs/ppo-design-v1 --from-step 100000 --tasks 200 \
        --out results/ppo-design-v1.validation.csv
"""

from __future__ import annotations

import argparse
import csv
import io
import re
import sys
from pathlib import Path

from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agents.ppo import evaluate_policy_on, load_model  # noqa: E402
from moirs_gym.distributions import task_by_index  # noqa: E402
from moirs_gym.env import DesignEnv  # noqa: E402
from moirs_gym.errors import run_main  # noqa: E402
from moirs_gym.files import write_atomic  # noqa: E402
from moirs_gym.outdir import claim_file, out_path  # noqa: E402

PROG = "select_checkpoint.py"


def checkpoints(run: Path, from_step: int) -> list[tuple[int, Path]]:
    """(steps, path) of the run's checkpoints from ``from_step`` on and its final model, by steps.

    The final model is left out when a checkpoint has its step count (the same weights).
    """
    found: dict[int, Path] = {}
    for path in (run / "checkpoints").glob("ppo_*_steps.zip"):
        match = re.fullmatch(r"ppo_(\d+)_steps\.zip", path.name)
        if match and int(match.group(1)) >= from_step:
            found[int(match.group(1))] = path
    if (run / "model.zip").is_file():
        found.setdefault(int(load_model(run / "model.zip").num_timesteps), run / "model.zip")
    return sorted(found.items())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path, help="a train.py output folder")
    p.add_argument("--from-step", type=int, default=0, help="skip earlier checkpoints")
    p.add_argument("--tasks", type=int, default=200, help="validation tasks")
    p.add_argument("--first", type=int, default=1_000_000, help="index of the first validation task")
    p.add_argument("--split", default="train", choices=["train", "test"], help="test: to measure only, never to choose")
    p.add_argument("--distribution", default="random-clutter")
    p.add_argument("--out", type=out_path, help="also write the scores here (a new .csv file)")
    p.add_argument("--overwrite", action="store_true", help="replace --out if the file exists")
    args = p.parse_args(argv)
    if args.tasks < 1:
        p.error(f"--tasks must be at least 1, got {args.tasks}")
    found = checkpoints(args.run, args.from_step)
    if not found:
        p.error(f"{args.run}: no checkpoints from step {args.from_step} and no model.zip")
    return run_main(PROG, lambda: run(args, found))


def run(args: argparse.Namespace, found: list[tuple[int, Path]]) -> int:
    """Score every checkpoint on the validation tasks; print them and the best (and write --out)."""
    out = claim_file(args.out, overwrite=args.overwrite, suffixes=(".csv",)) if args.out is not None else None
    tasks = [task_by_index(args.distribution, args.split, args.first + i) for i in range(args.tasks)]
    env = DesignEnv(task=tasks[0])
    rows = []
    try:
        for steps, path in tqdm(found, desc="checkpoints", unit="ckpt"):
            stats = evaluate_policy_on(load_model(path), tasks, env=env)
            rows.append({"steps": steps, "path": str(path), **stats})
    finally:
        env.close()
    if out is not None:
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        write_atomic(out, buf.getvalue())
    for r in rows:
        print(f"{r['steps']:>8}  success {r['success_rate']:.3f}  objective {r['mean_objective']:.3f}")
    best = max(rows, key=lambda r: (r["success_rate"], r["steps"]))
    print(f"best: {best['path']} ({best['steps']} steps, validation success {best['success_rate']:.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
