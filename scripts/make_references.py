"""Recompute the Design-v1 reference objectives (``moirs_gym.references``): the GA on every test task.

    python scripts/make_references.py --workers 2 --out results/references
    python scripts/make_references.py --improve results/cmp/results.json --out results/references
    python scripts/make_references.py --validation 300 --seeds 0 --workers 2 --out results/validation-references

For each test task of the suite and each of the five case studies, the GA at ``--budget`` (2000)
unique evaluations with seeds ``--seeds`` (0,1,2); the best feasible design of all runs is the
reference, and tasks no run solves are listed with ``objective: null``. Runs are spread over
``--workers`` processes (one GA per process: a GA population of 40 is faster in one process than
split over two); with ``--backend ray`` each run is a Ray task, on a local Ray or the cluster at
``RAY_ADDRESS`` (docs/scale-out.md), ``--workers`` of them at a time (default: the cluster's CPUs).
Each finished run is journalled in ``OUT/references.partial.jsonl``, so rerunning the same command
after a crash runs only the missing ones. ``--improve FILE`` (evaluate.py's
``results.json``, repeatable) re-evaluates the feasible designs found there and keeps those better
than the current references (``--references``, default the shipped file). Writes
``OUT/design_v1.references.json`` (copy it to ``assets/suites/`` to ship it) and ``OUT/results.json``:
the GA runs as an evaluate.py record, scored against those references, so that
``evaluate.py --combine OUT ...`` puts "GA at 2000" in the leaderboard without running it again.
``--validation N`` runs the GA instead on the first N validation cells (``random-dense`` train-split
tasks from 8192, past the training pool) and writes their reference file only, for
``scripts/validate_v1.py --references``: validation scored against the GA's arms, not only against each
cell's generating design.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from moirs_gym import backends, limits  # noqa: E402
from moirs_gym.agents.ga import run_record  # noqa: E402
from moirs_gym.data import CASE_TASKS, REFERENCE_FILE  # noqa: E402
from moirs_gym.errors import InputError, run_main  # noqa: E402
from moirs_gym.files import append_lines, read_journal_lines, write_atomic  # noqa: E402
from moirs_gym.library import fingerprint  # noqa: E402
from moirs_gym.outdir import out_path  # noqa: E402
from moirs_gym.references import task_by_name as task_named  # noqa: E402

PROG = "make_references.py"
JOURNAL = "references.partial.jsonl"
OUTPUT = REFERENCE_FILE.name  # the shipped file's name: a run's output can replace it
RUNS = "results.json"  # the GA runs as an evaluate.py record, for `evaluate.py --combine`
CASES = tuple(CASE_TASKS)


def _best(rows: list[dict], names: list[str]) -> list[dict]:
    out = []
    for name in names:
        feasible = [r for r in rows if r["task"] == name and r["feasible"]]
        best = min(feasible, key=lambda r: r["objective"]) if feasible else None
        out.append(
            {
                "task": name,
                "key": task_named(name).key(),
                "objective": None if best is None else best["objective"],
                "composition": None if best is None else best["composition"],
                "found_by": "none of the runs" if best is None else best["found_by"],
            }
        )
    return out


def _as_evaluate_runs(rows: list[dict], refs: list[dict]) -> list[dict]:
    """The GA runs on the suite's test tasks in evaluate.py's results.json format, scored against the references."""
    from moirs_gym.design import Design
    from moirs_gym.references import score

    best = {r["task"]: r["objective"] for r in refs}
    keys = {r["task"]: r["key"] for r in refs}
    return [
        {
            "agent": "ga",
            "mode": "ga",
            "budget": r["budget"],
            "task": r["task"],
            "task_key": keys[r["task"]],
            "seed": r["seed"],
            "feasible": r["feasible"],
            "objective": None if r["objective"] is None else round(r["objective"], 4),
            "dof": r.get("dof") or Design.parse(r["composition"], validate=False).dof,
            "composition": r["composition"],
            "evaluations": r["evaluations"],
            "seconds": r.get("seconds"),
            "reference_objective": best[r["task"]],
            "score": score(r["feasible"], r["objective"], best[r["task"]]),
        }
        for r in sorted(rows, key=lambda r: (r["task"], r["seed"]))
        if r["task"] not in CASES  # the leaderboard is over the suite's test tasks
    ]


def _improve(refs: list[dict], files: list[Path]) -> int:
    """Replace references by better feasible designs of evaluate.py results (re-evaluated here)."""
    from moirs_gym.design import Design
    from moirs_gym.evaluator import evaluate

    by_name, better = {r["task"]: r for r in refs}, 0
    for f in files:
        try:
            runs = json.loads(f.read_text())["runs"]
        except (OSError, ValueError, KeyError) as e:
            raise InputError(f"--improve {f}: not an evaluate.py results.json ({e})") from None
        for run in runs:
            ref = by_name.get(run.get("task"))
            if ref is None or not run.get("feasible"):
                continue
            if ref["objective"] is not None and run["objective"] >= ref["objective"]:
                continue
            task = task_named(ref["task"])
            e = evaluate(Design.parse(run["composition"], conventional_only=task.conventional_only), task)
            if e.feasible and (ref["objective"] is None or e.objective < ref["objective"]):
                ref.update(objective=e.objective, composition=e.composition, found_by=f"{run['agent']} ({f.name})")
                better += 1
    return better


def seed_list(text: str) -> list[int]:
    """The argparse type of ``--seeds``: comma-separated seeds, each a seed (0..2**32-1) given once, sorted."""
    try:
        seeds = [limits.seed(v) for v in limits.comma_items(text, "--seeds")]
    except InputError as e:  # an empty item or one given twice
        raise argparse.ArgumentTypeError(str(e).removeprefix("--seeds ")) from None
    if len(set(seeds)) < len(seeds):  # 1 and 01
        raise argparse.ArgumentTypeError(f"a seed is given twice in {limits.shown(text)}")
    return sorted(seeds)


def main(argv: list[str] | None = None) -> int:
    """Run the GA runs not journalled yet (or --improve) and write the references; bad input is one error line."""
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument("--out", type=out_path, required=True, help="output folder (journal and the reference file)")
    p.add_argument(
        "--workers",
        type=limits.int_range(1, limits.MAX_FORCED_WORKERS),
        help="GA runs at a time (default 1; with --backend ray: the cluster's CPUs)",
    )
    p.add_argument(
        "--budget",
        type=limits.int_range(1, limits.MAX_BUDGET),
        default=2000,
        help="unique evaluations per GA run (default 2000)",
    )
    p.add_argument("--seeds", type=seed_list, default="0,1,2", help="GA seeds (default 0,1,2)")
    p.add_argument("--test-tasks", type=int, default=None, help="test tasks 0..N-1 of each family (default: all)")
    p.add_argument("--validation", type=int, default=None, metavar="N", help="the first N validation cells instead")
    p.add_argument("--improve", type=Path, action="append", default=[], metavar="RESULTS_JSON")
    p.add_argument("--references", type=Path, help="references to improve (default: the shipped file)")
    limits.add_backend(p, "the GA runs")
    limits.add_force_workers(p, "--workers")
    args = p.parse_args(argv)

    def body() -> int:
        from tqdm import tqdm

        from moirs_gym.outdir import claim_output
        from moirs_gym.suite import SUITE_FAMILIES, SUITE_SIZES, SUITE_VERSION, VALIDATION_FAMILY, VALIDATION_FIRST

        backend = backends.get(args.backend)
        if args.workers is None:
            args.workers = backend.cpus() if backend.name == "ray" else 1
        backend.check_workers(args.workers, "--workers", args.force_workers)
        seeds = args.seeds
        n_test = SUITE_SIZES["test"] if args.test_tasks is None else args.test_tasks
        if not 0 <= n_test <= SUITE_SIZES["test"]:
            raise InputError(f"--test-tasks must be in 0..{SUITE_SIZES['test']}, got {n_test}")
        if args.validation is None:
            names = [f"{f}/test/{i}" for f in SUITE_FAMILIES for i in range(n_test)] + list(CASES)
        else:
            if args.test_tasks is not None or args.improve:
                raise InputError("--validation runs the validation cells alone: not with --test-tasks or --improve")
            if not 1 <= args.validation <= 10_000:
                raise InputError(f"--validation must be in 1..10000, got {args.validation}")
            names = [f"{VALIDATION_FAMILY}/train/{VALIDATION_FIRST + i}" for i in range(args.validation)]
        with claim_output(args.out, PROG, staged=False, resume=True, owns=[JOURNAL, OUTPUT, RUNS]) as claim:
            if args.improve:
                source = args.references or REFERENCE_FILE
                try:
                    refs = json.loads(Path(source).read_text())["tasks"]
                except (OSError, ValueError, KeyError) as e:
                    raise InputError(f"--references {source}: not a reference file ({e})") from None
                better = _improve(refs, args.improve)
                print(f"{better} reference{'s' * (better != 1)} improved")
            else:
                journal = claim.path / JOURNAL
                rows = read_journal_lines(journal)
                done = {(r["task"], r["seed"], r["budget"]) for r in rows}
                jobs = [(n, s, args.budget) for n in names for s in seeds if (n, s, args.budget) not in done]
                with backend.pool(args.workers) as pool, append_lines(journal) as log:
                    done_runs = pool.as_completed(run_record, jobs)
                    for _, row in tqdm(done_runs, total=len(jobs), desc="GA runs", unit="run"):
                        log(json.dumps(row))
                        rows.append(row)
                for r in rows:
                    r.setdefault("found_by", f"ga budget {r['budget']} seed {r['seed']}")
                # This command's tasks, seeds and budget: the journal keeps earlier commands' other runs too.
                wanted = set(names)
                rows = [r for r in rows if r["budget"] == args.budget and r["task"] in wanted and r["seed"] in seeds]
                refs = _best(rows, names)
            record = {
                "suite_version": SUITE_VERSION,
                "library": fingerprint(),
                "budget": args.budget,
                "seeds": seeds,
                "tasks": refs,
            }
            runs_too = not args.improve and args.validation is None
            kept = None if args.improve else claim.path / JOURNAL
            claim.check_unchanged([OUTPUT, RUNS] if runs_too else [OUTPUT], kept=kept)  # a file put there meanwhile
            out = write_atomic(claim.path / OUTPUT, json.dumps(record, indent=1) + "\n")
            if runs_too:
                runs = _as_evaluate_runs(rows, refs)
                command = " ".join(["python", "scripts/make_references.py", *sys.argv[1:]])
                write_atomic(claim.path / RUNS, json.dumps({"command": command, "runs": runs}, indent=1) + "\n")
            solved = sum(r["objective"] is not None for r in refs)
            print(f"{solved}/{len(refs)} tasks solved; references in {out}")
        return 0

    # the journal keeps each finished GA run: the same command runs only the others (--improve runs none)
    again = f"{PROG}: interrupted; rerun the same command to finish (finished runs are kept)"
    return run_main(PROG, body, interrupted_line=lambda: "" if args.improve else again)


if __name__ == "__main__":
    sys.exit(main())
