"""Score Design-v1 policies on validation cells, never on the test tasks (docs/ppo.md).

    python scripts/validate_v1.py MODEL.policy.zip [MODEL ...] [--tasks 100] [--first 8192] [--ga] [--seed 0]
        [--surrogate FILE] [--references FILE]

Validation cells are ``random-dense`` train-split tasks from ``--first`` (8192: past the suite's
training pool, so no policy trained on them). They have no reference objective, so each design is
scored against the cell's generating design (feasible by construction, evaluated here): the
benchmark's ``clip(1 - log(objective / ref) / log(100), 0, 1)`` with that design's objective as
``ref``. That reads higher than the test score (the GA's references are lighter than most
generators) and serves to compare policies, not as a leaderboard figure. ``--references FILE`` (from
``scripts/make_references.py --validation N``) scores against the lighter of the generating design
and the GA's arm there instead, a score that, like the test score, rewards arms lighter than the
generator. Per model it prints success, mean score and the median ratio of the feasible designs'
objectives to their cells' references, of zero-shot (1 evaluation), best-of-16 distinct (16) and,
with ``--ga``, the policy-seeded GA at 200 evaluations (and, with ``--surrogate``, zero-shot and
best-of-16 of the designs that surrogate ranks first among 1024 policy samples and its beam search
from them, and the policy-seeded GA with its children screened by it); ``ga`` as a MODEL gives the
plain GA at 200 (and, with ``--surrogate``, the GA screened by it).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from moirs_gym import limits  # noqa: E402
from moirs_gym.errors import run_main  # noqa: E402
from moirs_gym.suite import VALIDATION_FAMILY, VALIDATION_FIRST  # noqa: E402

PROG = "validate_v1.py"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """The command line, parsed (None: ``sys.argv``); the files it names are checked in the run."""
    p = argparse.ArgumentParser(prog=PROG, description="Score Design-v1 policies on validation cells.")
    p.add_argument("models", nargs="+", help="policy files (*.policy.zip), or 'ga' for the plain GA at 200")
    p.add_argument("--tasks", type=limits.int_range(1, 10_000), default=100, help="validation cells (default 100)")
    p.add_argument(
        "--first",
        type=limits.int_range(VALIDATION_FIRST, 1 << 30),
        default=VALIDATION_FIRST,
        help=f"first cell's index ({VALIDATION_FIRST})",
    )
    p.add_argument("--ga", action="store_true", help="also the policy-seeded GA at 200 evaluations")
    p.add_argument("--seed", type=limits.seed, default=0, help="sampling and GA seed (default 0)")
    p.add_argument(
        "--surrogate",
        type=Path,
        help="also zero-shot, best-of-16 and the policy-seeded GA (for 'ga': the GA) screened by this *.surrogate.npz",
    )
    p.add_argument(
        "--references",
        type=Path,
        help="score against the lighter of the generating design and this file's arm (make_references.py --validation)",
    )
    return p.parse_args(argv)


def rows(
    model: str, tasks: list, refs: list[float], ga: bool, seed: int, surrogate: Path | None = None
) -> list[tuple[str, float, float, float]]:
    """(mode, success, mean score, median objective / reference of the feasible designs) of one model (or
    'ga') on the cells."""
    from moirs_gym.agents.ga import run_ga
    from moirs_gym.agents.ppo import load_model, run_generalist, run_ppo_ga
    from moirs_gym.references import score

    def summary(mode: str, results: list) -> tuple[str, float, float, float]:
        e = [r.evaluation for r in results]
        scores = [score(x.feasible, x.objective, ref) for x, ref in zip(e, refs, strict=True)]
        ratios = [x.objective / ref for x, ref in zip(e, refs, strict=True) if x.feasible and ref > 0]
        ratio = float(np.median(ratios)) if ratios else float("nan")
        return mode, float(np.mean([x.feasible for x in e])), float(np.mean(scores)), ratio

    if model == "ga":
        out = [summary("ga 200", [run_ga(t, budget=200, seed=seed) for t in tasks])]
        if surrogate is not None:
            from moirs_gym.agents.surrogate import Surrogate

            screen = Surrogate.load(surrogate)
            out.append(summary("ga screened 200", [run_ga(t, budget=200, seed=seed, surrogate=screen) for t in tasks]))
        return out
    policy = load_model(model)
    out = [
        summary(f"{m} {k}", [run_generalist(t, model=policy, samples=k, seed=seed) for t in tasks])
        for m, k in (("zero-shot", 1), ("best-of", 16))
    ]
    if ga:
        out.append(summary("ppo-ga 200", [run_ppo_ga(t, model=policy, budget=200, seed=seed) for t in tasks]))
    if surrogate is not None:
        from moirs_gym.agents.surrogate import Surrogate

        screen = Surrogate.load(surrogate)
        for m, k in (("zero-shot screened", 1), ("best-of screened", 16)):
            runs = [run_generalist(t, model=policy, samples=k, seed=seed, surrogate=screen) for t in tasks]
            out.append(summary(f"{m} {k}", runs))
        screened = [run_ppo_ga(t, model=policy, budget=200, seed=seed, surrogate=screen) for t in tasks]
        out.append(summary("ppo-ga screened 200", screened))
    return out


def _body(args: argparse.Namespace) -> int:
    from moirs_gym.agents.ppo import check_policy
    from moirs_gym.design import Design
    from moirs_gym.distributions import task_by_index
    from moirs_gym.evaluator import Evaluator

    for m in args.models:
        if m != "ga":
            check_policy(limits.readable_file(Path(m), "MODEL"))
    if args.surrogate is not None:
        from moirs_gym.agents.surrogate import Surrogate

        Surrogate.load(limits.readable_file(args.surrogate, "--surrogate"))  # a bad file fails before any work
    found = {}
    if args.references is not None:  # a bad file fails before any work
        from moirs_gym.references import load_references

        found = load_references(limits.readable_file(args.references, "--references"))
    tasks = [task_by_index(VALIDATION_FAMILY, "train", i) for i in range(args.first, args.first + args.tasks)]
    evaluator = Evaluator()
    refs = [evaluator.evaluate(Design.parse(t.extra["generator"]["design"]), t).objective for t in tasks]
    evaluator.close()
    against = "the generating design"
    if args.references is not None:
        arms = [found.get(t.key()) for t in tasks]
        refs = [r if a is None or a.objective is None else min(r, a.objective) for r, a in zip(refs, arms, strict=True)]
        matched = sum(a is not None for a in arms)
        there = f"{matched} cell{'s' * (matched != 1)} there"
        against = f"the lighter of the generating design and the arm of {args.references.name} ({there})"
    cells = f"{len(tasks)} validation cell{'s' * (len(tasks) != 1)}"
    print(f"{cells} {VALIDATION_FAMILY}/train/{args.first}..; score against {against}")
    print("| model | designer | success | mean score | median objective / reference (feasible) |")
    print("|---|---|---:|---:|---:|")
    for m in args.models:
        for mode, success, mean, ratio in rows(m, tasks, refs, args.ga, args.seed, args.surrogate):
            print(f"| {m} | {mode} | {success:.3f} | {mean:.4f} | {ratio:.2f} |", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Score the models on the validation cells; bad input is one error line and exit 2."""
    args = parse_args(argv)
    return run_main(PROG, lambda: _body(args))


if __name__ == "__main__":
    sys.exit(main())
