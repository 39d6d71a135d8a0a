"""Pick a training run's checkpoint by its success on validation tasks, never on the test split.

Validation tasks are training-split tasks far beyond any training pool (indices from
``--first``, default 1,000,000; a run's pool is the first ``env.num_tasks`` indices), so they are
unseen in training, and choosing on them leaves the test split for the final, unbiased figures.
Every checkpoint from ``--from-step`` on, plus the final ``model.policy.zip``, plays one deterministic
episode per validation task; the scores (steps, success rate, mean objective) are printed, and
written as CSV to ``--out FILE.csv`` if given (a new file; the run folder is train.py's and is
left alone), and the best checkpoint (ties: the later one) is printed. ``--split test`` measures a
chosen model on other test tasks; never choose a checkpoint with it. The tasks are of the family the
run was trained on (its policy files record the env), unless ``--distribution`` names another. A
Design-v1 run is chosen on its validation score with ``scripts/validate_v1.py`` (this script ranks
by success).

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

import moirs_gym  # noqa: E402
from moirs_gym import limits  # noqa: E402
from moirs_gym.agents.policy_file import SUFFIX, read_description  # noqa: E402
from moirs_gym.agents.ppo import evaluate_policy_on, load_model  # noqa: E402
from moirs_gym.distributions import DISTRIBUTIONS, SPLIT_SIZES, task_by_index  # noqa: E402
from moirs_gym.env import DesignEnv  # noqa: E402
from moirs_gym.errors import InputError, run_main  # noqa: E402
from moirs_gym.files import write_atomic  # noqa: E402
from moirs_gym.outdir import claim_file, out_path  # noqa: E402

PROG = "select_checkpoint.py"


def checkpoints(run: Path, from_step: int) -> list[tuple[int, Path]]:
    """(steps, path) of the run's checkpoints from ``from_step`` on and its final model, by steps.

    The final model is left out when a checkpoint has its step count (the same weights).
    """
    found: dict[int, Path] = {}
    for path in (run / "checkpoints").glob(f"ppo_*_steps{SUFFIX}"):
        match = re.fullmatch(rf"ppo_(\d+)_steps{re.escape(SUFFIX)}", path.name)
        if match and int(match.group(1)) >= from_step:
            found[int(match.group(1))] = path
    final = run / f"model{SUFFIX}"
    if final.is_file():
        found.setdefault(read_description(final)["num_timesteps"], final)
    return sorted(found.items())


def trained_family(run: Path, policy: Path) -> str:
    """The task family of the env ``policy`` (a file of ``run``) was trained on; an error for a fixed task."""
    import gymnasium as gym

    made = read_description(policy)
    env_id = made["env_id"]
    task = gym.spec(env_id).kwargs.get("task") if env_id in moirs_gym.ENV_IDS else None
    task = ((made.get("config") or {}).get("env") or {}).get("task", task)  # the run's env settings may name another
    if task not in DISTRIBUTIONS:
        raise InputError(
            f"{run} was trained on {env_id} ({task or 'not a registered env'}), not on a task family: it has no "
            f"validation tasks of its own; give --distribution ({', '.join(DISTRIBUTIONS)})"
        )
    return task


def main(argv: list[str] | None = None) -> int:
    """Parse the command line and run; bad input (an InputError or OSError about a path) is one error line."""
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path, help="a train.py output folder")
    p.add_argument("--from-step", type=limits.int_range(0, limits.MAX_TIMESTEPS), default=0, help="skip earlier ones")
    p.add_argument("--tasks", type=limits.int_range(1, limits.MAX_N_TASKS), default=200, help="validation tasks")
    first = limits.int_range(0, SPLIT_SIZES["train"] - 1)
    p.add_argument("--first", type=first, default=1_000_000, help="index of the first validation task")
    p.add_argument("--split", default="train", choices=["train", "test"], help="test: to measure only, never to choose")
    p.add_argument(
        "--distribution", choices=DISTRIBUTIONS, help="the task family (default: that of the env the run trained on)"
    )
    p.add_argument("--out", type=out_path, help="also write the scores here (a new .csv file)")
    p.add_argument("--overwrite", action="store_true", help="replace --out if the file exists")
    args = p.parse_args(argv)
    if args.overwrite and args.out is None:  # an option the run would ignore
        p.error("--overwrite replaces --out: it needs --out")
    return run_main("select_checkpoint.py", lambda: run(args))


def run(args: argparse.Namespace) -> int:
    """Score every checkpoint on the validation tasks, print (and with --out write) the scores and the best."""
    if args.first + args.tasks > SPLIT_SIZES[args.split]:
        raise InputError(
            f"--first {args.first} --tasks {args.tasks}: past the {args.split} split's {SPLIT_SIZES[args.split]} tasks"
        )
    found = checkpoints(args.run, args.from_step)
    if not found:
        raise InputError(f"{args.run}: no checkpoints (*{SUFFIX}) from step {args.from_step} and no model{SUFFIX}")
    family = args.distribution or trained_family(args.run, found[-1][1])
    out = claim_file(args.out, overwrite=args.overwrite, suffixes=(".csv",)) if args.out is not None else None
    tasks = [task_by_index(family, args.split, args.first + i) for i in range(args.tasks)]
    print(f"validation tasks: {family}/{args.split}/{args.first}..{args.first + args.tasks - 1}")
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
