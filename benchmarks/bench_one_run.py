"""How near one GA run at the default budget lands to the best known design, per task.

For each task (the first ``--tasks`` test tasks of each random family, and the five case studies):
one GA run at ``--budget`` (seed 0), and ``--runs`` GA runs at ``--factor`` × the budget (seeds
1..runs), each a separate run of the GA at its defaults, as ``moirs-gym design --agent ga`` makes
it (one evaluator each, runs spread over ``--workers`` processes). Per task it reports the ratio of
the single run's objective to

- the best of the longer runs (the issue's measure), and
- the best known objective: the least of every run recorded here (other ``--single`` settings
  included) and the shipped reference (``assets/suites/design_v1.references.json``; Design-v1 test
  tasks and the cases only).

``--single-seeds N`` makes N single runs per task (seeds 0..N-1) and takes the ratios over tasks × seeds:
one seed's luck moves a task's ratio by a factor of several, so a setting is compared on more runs.
It then also reports the lightest of a task's N single runs against the same longer runs: how near
N restarts at the budget (N × the evaluations) would land.
``--single KEY=VALUE`` runs the single runs with other GA options (e.g. ``population=80``), against
the same longer runs at the defaults, to see whether a setting lands nearer in one run.
``--surrogate FILE`` screens the single runs with a learned screen (``run_ga(..., surrogate=FILE)``).
``--longer-too`` gives the longer runs the ``--single`` options as well: a better GA also moves the
best of the longer runs, so a setting is measured against its own. ``--policy FILE`` makes the single
runs the policy-seeded GA from that policy (``run_ppo_ga``, as ``moirs-gym design --agent ppo-ga``;
with ``--surrogate``, screened as it is there), against the same longer GA runs.

An infeasible single run counts as an infinite ratio; a task no run solves is left out (and counted);
objectives under ``moirs_gym.env.MIN_OBJECTIVE`` (1e-6 Nm; arms of ~0 torque) count as it.
Prints, per family and over all: the median and 90th percentile of the ratios and the share within
1.2×. Records go to ``--out/records.json`` after each run, so a rerun with the same ``--out``
resumes; nothing is written outside ``--out``.

    nice python benchmarks/bench_one_run.py --out results/one-run                     # 50+50+5 tasks, 5 runs at 3x
    nice python benchmarks/bench_one_run.py --tasks 10 --runs 2 --out results/one-run-small
    nice python benchmarks/bench_one_run.py --tasks 10 --runs 2 --single population=80 --out results/one-run-small
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from moirs_gym import backends, limits  # noqa: E402
from moirs_gym.agents import ga, ppo  # noqa: E402
from moirs_gym.agents.surrogate import Surrogate  # noqa: E402
from moirs_gym.data import CASE_TASKS  # noqa: E402
from moirs_gym.design_run import DEFAULT_BUDGET  # noqa: E402
from moirs_gym.env import MIN_OBJECTIVE  # noqa: E402
from moirs_gym.errors import InputError, run_main  # noqa: E402
from moirs_gym.files import write_atomic  # noqa: E402
from moirs_gym.outdir import claim_output, out_path  # noqa: E402
from moirs_gym.references import reference_for, task_by_name  # noqa: E402

PROG = "bench_one_run.py"
RECORDS = "records.json"
FAMILIES = ("random-clutter", "random-dense")
NEAR = 1.2  # the "near-best" factor


def task_names(tasks: int) -> list[str]:
    """The benchmark's tasks: test tasks 0..tasks-1 of each random family, then the case studies."""
    return [f"{f}/test/{i}" for f in FAMILIES for i in range(tasks)] + list(CASE_TASKS)


def family(name: str) -> str:
    """The family a task name belongs to, ``cases`` for a case study: what the report groups by."""
    return name.split("/")[0] if "/" in name else "cases"


def _key(task: str, seed: int, budget: int, params: dict) -> tuple:
    return task, seed, budget, json.dumps(params, sort_keys=True)


def _record_key(r: dict) -> tuple:
    return _key(r["task"], r["seed"], r["budget"], r.get("params", {}))


def ratios(
    records: list[dict],
    names: list[str],
    budget: int,
    factor: int,
    runs: int,
    single_params: dict | None = None,
    single_seeds: int = 1,
    longer_params: dict | None = None,
    best_of: bool = False,
) -> list[dict]:
    """Per task with all its runs recorded and per single seed: the single run's (with GA options
    ``single_params``) ratio to the longer runs' (with ``longer_params``) best and to the best known (every
    run recorded for the task, and its reference). ``best_of``: instead one row per task, seed None, for
    the lightest of its ``single_seeds`` single runs against the longer runs (restarts' ceiling)."""
    by = {_record_key(r): r for r in records}
    rows = []
    for name in names:
        longer = [by.get(_key(name, s, budget * factor, longer_params or {})) for s in range(1, runs + 1)]
        if None in longer:
            continue
        best_long = min((r["objective"] for r in longer if r["feasible"]), default=None)
        ref = reference_for(task_by_name(name))
        known = [r["objective"] for r in records if r["task"] == name and r["feasible"]]
        known += [ref.objective] if ref and ref.objective is not None else []
        best_known = min(known, default=None)
        singles = [by.get(_key(name, seed, budget, single_params or {})) for seed in range(single_seeds)]
        if best_of:
            if None not in singles:
                lightest = min(singles, key=lambda r: r["objective"] if r["feasible"] else math.inf)
                rows.append(
                    {
                        "task": name,
                        "seed": None,
                        "to_longer": _ratio(lightest, best_long),
                        "to_known": _ratio(lightest, best_known),
                    }
                )
            continue
        for seed, single in enumerate(singles):
            if single is not None:
                rows.append(
                    {
                        "task": name,
                        "seed": seed,
                        "to_longer": _ratio(single, best_long),
                        "to_known": _ratio(single, best_known),
                    }
                )
    return rows


def against_defaults(records: list[dict], names: list[str], budget: int, params: dict, seeds: int) -> dict | None:
    """The single runs with ``params`` against the defaults' on the same tasks and seeds, where both are
    feasible: the geometric mean of the objective ratio and the shares better and worse; None if no pair."""
    by = {_record_key(r): r for r in records}
    logs = []
    for name in names:
        for seed in range(seeds):
            a, b = by.get(_key(name, seed, budget, params)), by.get(_key(name, seed, budget, {}))
            if a and b and a["feasible"] and b["feasible"]:
                logs.append(math.log(_ratio(a, b["objective"])))
    if not logs:
        return None
    logs = np.array(logs)
    return {
        "pairs": len(logs),
        "geomean": float(np.exp(logs.mean())),
        "better": float(np.mean(logs < 0)),
        "worse": float(np.mean(logs > 0)),
    }


def _ratio(single: dict, best: float | None) -> float | None:
    """The single run's objective over ``best``; None when nothing solved the task (no measure of the run)."""
    if best is None:
        return None
    if not single["feasible"]:
        return math.inf
    # Some cells have arms of ~0 torque (1e-17, 1e-35 Nm: rounding noise), whose ratios would say nothing.
    return max(single["objective"], MIN_OBJECTIVE) / max(best, MIN_OBJECTIVE)


def summary(rows: list[dict], key: str) -> str:
    """One line on the ratios in column ``key``: median, 90th percentile, share within :data:`NEAR`."""
    values = np.array([r[key] for r in rows if r[key] is not None], dtype=float)
    unsolved = sum(r[key] is None for r in rows)
    if not len(values):
        return f"no solved task ({unsolved} unsolved)"
    finite = np.where(np.isfinite(values), values, np.inf)
    return (
        f"median {np.median(finite):.2f}x, p90 {np.quantile(finite, 0.9, method='higher'):.2f}x, "
        f"within {NEAR}x on {np.mean(finite <= NEAR):.0%} ({int(np.sum(finite <= NEAR))}/{len(values)}; "
        f"{int(np.sum(~np.isfinite(values)))} single runs infeasible; {unsolved} runs on unsolved tasks)"
    )


def report(rows: list[dict], what: str = "one run") -> None:
    """Per family and over all, the ratios of ``rows`` (``what``: the runs they measure)."""
    for fam in (*FAMILIES, "cases", "all"):
        sel = [r for r in rows if fam == "all" or family(r["task"]) == fam]
        if sel:
            print(f"{fam} ({len({r['task'] for r in sel})} tasks, {len(sel)} rows)")
            longer, known = f"{what} / best of the longer runs:", f"{what} / best known:"
            print(f"  {longer} {summary(sel, 'to_longer')}")
            print(f"  {known.ljust(len(longer))} {summary(sel, 'to_known')}")


def run_record(job: tuple) -> dict:
    """A record of one run: the policy-seeded GA if its options name a ``policy``, else the GA."""
    return (ppo.run_record if "policy" in job[3] else ga.run_record)(job)


def _ga_option(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` as a GA option (the value read as JSON, so numbers are numbers)."""
    key, sep, value = text.partition("=")
    options = set(inspect.signature(ga.GA).parameters) - {"task", "archive", "rng", "library", "initial", "screen"}
    if not sep or key not in options:
        raise argparse.ArgumentTypeError(f"{text!r}: expected KEY=VALUE with KEY one of {sorted(options)}")
    try:
        return key, json.loads(value)
    except ValueError:
        return key, value


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line, parsed; the checks that need several flags or files are in :func:`run`."""
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", type=limits.int_range(0, 200), default=50, help="test tasks 0..N-1 of each family")
    ap.add_argument("--budget", type=limits.int_range(1, limits.MAX_BUDGET), default=DEFAULT_BUDGET)
    ap.add_argument("--runs", type=limits.int_range(1, 20), default=5, help="longer runs per task (seeds 1..N)")
    ap.add_argument("--factor", type=limits.int_range(1, 10), default=3, help="their budget: this × --budget")
    ap.add_argument("--no-cases", action="store_true", help="leave out the five case studies")
    ap.add_argument(
        "--single-seeds",
        type=limits.int_range(1, 20),
        default=1,
        help="single runs per task (seeds 0..N-1): the ratios over tasks x seeds, less luck of one seed",
    )
    ap.add_argument(
        "--single",
        metavar="KEY=VALUE",
        action="append",
        type=_ga_option,
        default=[],
        help="a GA option of the single runs (repeatable, e.g. population=80): does it land nearer?",
    )
    ap.add_argument(
        "--surrogate",
        type=Path,
        help="the single runs screened by this learned screen (run_ga's surrogate; e.g. "
        "assets/policies/dense_v1.surrogate.npz)",
    )
    ap.add_argument(
        "--policy",
        type=Path,
        help="the single runs are the policy-seeded GA from this policy file (run_ppo_ga; e.g. "
        "assets/policies/ppo_dense_v1.policy.zip)",
    )
    ap.add_argument(
        "--longer-too",
        action="store_true",
        help="the longer runs with the --single options too: a setting against its own longer runs",
    )
    ap.add_argument("--workers", type=limits.int_range(1, limits.MAX_FORCED_WORKERS), default=2)
    limits.add_force_workers(ap, "--workers")
    ap.add_argument("--out", type=out_path, required=True, help=f"folder of {RECORDS}; a rerun resumes")
    return ap.parse_args(argv)


def run(args: argparse.Namespace) -> int:
    """Run the runs not recorded yet in --out, then print the ratios (and the options against the defaults)."""
    limits.check_workers(args.workers, "--workers", args.force_workers)
    if args.policy is not None:
        limits.readable_file(args.policy, "--policy")
        ga_only = sorted(k for k, _ in args.single if k not in inspect.signature(ppo.run_ppo_ga).parameters)
        if ga_only:
            raise InputError(f"--single {', '.join(ga_only)}: not an option of the policy-seeded GA (--policy)")
    if args.surrogate is not None:
        Surrogate.load(limits.readable_file(args.surrogate, "--surrogate"))  # a bad file fails before any run
    if args.budget * args.factor > limits.MAX_BUDGET:
        raise InputError(f"--budget × --factor = {args.budget * args.factor} exceeds {limits.MAX_BUDGET}")
    names = [n for n in task_names(args.tasks) if not (args.no_cases and family(n) == "cases")]
    with claim_output(args.out, PROG, resume=True, staged=False, owns=(RECORDS,)) as claim:
        path = claim.path / RECORDS
        records = json.loads(path.read_text()) if path.is_file() else []
        done = {_record_key(r) for r in records}
        single = dict(args.single)
        if args.surrogate is not None:
            single["surrogate"] = str(args.surrogate)
        if args.policy is not None:
            single["policy"] = str(args.policy)
        jobs = [(n, s, args.budget, single) for n in names for s in range(args.single_seeds)]
        longer_params = single if args.longer_too else {}
        jobs += [(n, s, args.budget * args.factor, longer_params) for n in names for s in range(1, args.runs + 1)]
        # Long runs first: fewer idle workers at the end.
        jobs = sorted((j for j in jobs if _key(*j) not in done), key=lambda j: -j[2])
        with backends.get("local").pool(args.workers) as pool:
            for k, (_, rec) in enumerate(pool.as_completed(run_record, jobs), 1):
                records.append(rec)
                write_atomic(path, json.dumps(records, indent=1))
                print(
                    f"[{k}/{len(jobs)}] {rec['task']} seed {rec['seed']} budget {rec['budget']}: "
                    f"{rec['composition']} {rec['objective']} ({rec['seconds']:.0f} s)",
                    flush=True,
                )
    options = " ".join(f"{k}={v}" for k, v in single.items()) or "defaults"
    longer = f"{args.runs} runs at {args.factor}x ({args.budget * args.factor}" + (
        ", same options)" if args.longer_too else ")"
    )
    designer = "policy-seeded GA" if args.policy is not None else "GA"
    print(f"one {designer} run at {args.budget} ({options}; seeds 0-{args.single_seeds - 1}) vs {longer}")
    measure = (records, names, args.budget, args.factor, args.runs, single, args.single_seeds, longer_params)
    report(ratios(*measure))
    if args.single_seeds > 1:  # what restarts could reach: n runs' evaluations for the lightest of them
        n = args.single_seeds
        print(f"the lightest of the {n} single runs of a task ({n} x {args.budget} evaluations) vs {longer}")
        report(ratios(*measure, best_of=True), "lightest")
    if single:
        for fam in (*FAMILIES, "cases", "all"):
            chosen = [n for n in names if fam == "all" or family(n) == fam]
            paired = against_defaults(records, chosen, args.budget, single, args.single_seeds)
            if paired:
                print(
                    f"{fam}: objective against the defaults' single runs (same tasks and seeds, both feasible): "
                    f"geometric mean {paired['geomean']:.2f}x over {paired['pairs']} pairs, better on "
                    f"{paired['better']:.0%}, worse on {paired['worse']:.0%}"
                )
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; bad input (an InputError or OSError about a path) is one error line and exit 2."""
    args = parse_args(argv)
    return run_main(PROG, lambda: run(args))


if __name__ == "__main__":
    sys.exit(main())
