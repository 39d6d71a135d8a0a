"""Run the GA and random search on the paper's case studies and tabulate them (docs/results.md).

For every case (envs/case_*.yaml) and seed, both designers run with the same budget (the CLI's
default) and workers, as ``moirs-gym design`` does; the paper's own compositions are evaluated with
our evaluator beside them. Everything goes into ``--out`` (:mod:`moirs_gym.outdir`): the per-run
records ``ga_results.json`` (reused on a rerun with the same budget, so an interrupted study
resumes) and the tables ``ga_results.md``. ``--update-docs`` (for maintainers) also replaces the
tables of docs/results.md's section "Genetic algorithm and random search on the case studies" (the
text around them is kept). A table is only written from complete records: ``--table-only`` with
records missing is an error, never an emptied table.

    python scripts/ga_results.py --out results/ga              # 5 cases x 5 seeds x {ga, random}
    python scripts/ga_results.py --table-only --out results/ga --update-docs  # the docs' tables from the records
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from moirs_gym import limits  # noqa: E402
from moirs_gym.agents.common import fitness  # noqa: E402
from moirs_gym.design_run import DEFAULT_BUDGET, run_agent  # noqa: E402
from moirs_gym.errors import InputError, run_main  # noqa: E402
from moirs_gym.evaluator import evaluate  # noqa: E402
from moirs_gym.files import write_atomic  # noqa: E402
from moirs_gym.library import load_library  # noqa: E402
from moirs_gym.outdir import claim_output, out_path  # noqa: E402
from moirs_gym.paper import CASES as PAPER_CASES  # noqa: E402
from moirs_gym.task import load_task  # noqa: E402

PROG = "ga_results.py"
HEADING = "## Genetic algorithm and random search on the case studies"
RECORDS, TABLES = "ga_results.json", "ga_results.md"  # in --out
DOCS = ROOT / "docs" / "results.md"  # written only with --update-docs
AGENTS = ("ga", "random")

# SPEC §9: the paper's result per case (file and composition: moirs_gym.paper's), as this page sums it up.
# III's units 4 carry links the paper does not name: S1 there.
_FIGURES = {
    "I-A": "3 DoF, all H, max torque ≈ 4 Nm on the path",
    "I-B": "5 DoF, no links, max torque ≈ 3.5 Nm",
    "II-A": "3 DoF, max torque ≈ 0.6 Nm",
    "II-B": "5 DoF, no links, torque sum 4.12",
    "III": "5 DoF conventional, torque sum 6.076, error ≥ 0.05 m",
}
CASES = {c.key: (c.file, c.composition, _FIGURES[c.key]) for c in PAPER_CASES}


def _record(case: str, agent: str, seed: int, budget: int, workers: int) -> dict:
    task = load_task(ROOT / "envs" / CASES[case][0])
    start = time.perf_counter()
    r = run_agent(agent, task, budget, seed, workers)
    e = r.evaluation
    return {
        "case": case,
        "agent": agent,
        "seed": seed,
        "budget": budget,
        "workers": workers,
        "composition": e.composition,
        "dof": e.dof,
        "feasible": e.feasible,
        "objective": e.objective,
        "fitness": fitness(e),
        "constraints": e.constraints,
        "evaluations": r.evaluations,
        "seconds": time.perf_counter() - start,
        "best_by_dof": {str(k): v for k, v in r.best_by_dof.items()},
    }


def _paper(case: str) -> dict:
    task = load_task(ROOT / "envs" / CASES[case][0])
    e = evaluate(CASES[case][1], task)
    return {
        "feasible": e.feasible,
        "objective": e.objective,
        "failing": [k for k, ok in e.constraints.items() if not ok],
        "worst_position_error": e.worst_position_error,
        "worst_penetration": e.worst_penetration,
        "reached": e.reached,
        "tsls": len(e.tsls),
    }


def _fmt(x: float | None, digits: int = 3) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def _spread(values: list[float]) -> str:
    if not values:
        return "–"
    return f"{statistics.median(values):.3f} [{min(values):.3f}–{max(values):.3f}]"


def table(records: list[dict], papers: dict, budget: int, seeds: int, workers: int | str) -> str:
    """The markdown section: the main table, the paper's compositions in our evaluator, behaviour checks."""
    lines = [
        f"Budget {budget} unique evaluations per run, {seeds} seed{'s' * (seeds != 1)} "
        f"({'0' if seeds == 1 else f'0–{seeds - 1}'}) per case and designer, "
        f"{workers} evaluator workers, GA defaults (population 40, elitism 2, tournament 3, uniform crossover "
        "0.9, per-slot mutation 1/n, DoF mutation 0.15, then DoF passes on 10 % of the budget for up to 2 DoFs "
        "below the best design's, and a hill climb on the last 5 %). "
        "Objective = sum over joints of the rms static torque over the TSLs (Nm), lower is better; "
        "median [min–max] over the seeds that found a feasible design. Seconds are wall-clock per run on "
        "the 2-core machine, shared with other jobs while the study ran.",
        "",
        "| case | paper (SPEC §9) | GA: best design (best seed) | DoF | GA objective | GA feasible | GA s (median) "
        "| random: feasible | random objective | GA beats random |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for case, (_, paper_design, paper_figures) in CASES.items():
        ga = [r for r in records if r["case"] == case and r["agent"] == "ga"]
        rnd = [r for r in records if r["case"] == case and r["agent"] == "random"]
        if not ga or not rnd:
            continue
        best = min(ga, key=lambda r: r["fitness"])
        ga_obj = [r["objective"] for r in ga if r["feasible"]]
        rnd_obj = [r["objective"] for r in rnd if r["feasible"]]
        best_rnd = min(rnd, key=lambda r: r["fitness"])
        beats = best["fitness"] < best_rnd["fitness"] and (
            statistics.median(r["fitness"] for r in ga) < statistics.median(r["fitness"] for r in rnd)
        )
        lines.append(
            f"| {case} | `{paper_design}`: {paper_figures} | `{best['composition']}`"
            f"{'' if best['feasible'] else ' (infeasible)'} | {best['dof']} | {_spread(ga_obj)} | "
            f"{len(ga_obj)}/{len(ga)} | {statistics.median(r['seconds'] for r in ga):.0f} | "
            f"{len(rnd_obj)}/{len(rnd)} | {_spread(rnd_obj)} | "
            f"{'yes' if beats else 'NO'} (best {_fmt(best['fitness'])} vs {_fmt(best_rnd['fitness'])}) |"
        )
    lines += [
        "",
        "GA beats random: the best GA run's fitness is lower than the best random run's, and so is the "
        "median over seeds (fitness = objective when feasible; infeasible designs score above any feasible one).",
        "",
        "The paper's compositions in our evaluator (same task files; IK seed 0):",
        "",
        "| case | paper composition | feasible | objective | fails | reached TSLs | worst position error (m) "
        "| worst penetration of δ (m) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for case, (_, paper_design, _) in CASES.items():
        p = papers[case]
        lines.append(
            f"| {case} | `{paper_design}` | {'yes' if p['feasible'] else 'no'} | {_fmt(p['objective'])} | "
            f"{', '.join(p['failing']) or '–'} | {p['reached']}/{p['tsls']} | {p['worst_position_error']:.3f} | "
            f"{p['worst_penetration']:.3f} |"
        )
    rules = load_library().rules
    dofs = range(rules.dof_min, rules.dof_max + 1)
    lines += [
        "",
        "Least objective per DoF among the feasible designs the GA evaluated (over all its seeds):",
        "",
        "| case | " + " | ".join(f"{n} DoF" for n in dofs) + " |",
        "|---|" + "---|" * len(dofs),
    ]
    for case in CASES:
        per: dict[int, tuple[str, float]] = {}
        for r in records:
            if r["case"] == case and r["agent"] == "ga":
                for k, (comp, obj) in r["best_by_dof"].items():
                    if int(k) not in per or obj < per[int(k)][1]:
                        per[int(k)] = (comp, obj)
        cells = [f"{per[n][1]:.3f} `{per[n][0]}`" if n in per else "none" for n in dofs]
        if any(r["case"] == case for r in records):
            lines.append(f"| {case} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


BEGIN, END = "<!-- ga_results.py: begin -->", "<!-- ga_results.py: end -->"


def write_section(path: Path, tables: str) -> None:
    """Put ``tables`` between our markers in docs/results.md; the hand-written text around them is kept.

    Without the markers, our section (its heading and the markers) is appended to the page.
    """
    text = path.read_text() if path.exists() else "# Results\n"
    block = f"{BEGIN}\n{tables}{END}"
    if BEGIN in text and END in text:
        text = text[: text.index(BEGIN)] + block + text[text.index(END) + len(END) :]
    else:
        text = text.rstrip("\n") + f"\n\n{HEADING}\n\n{block}\n"
    write_atomic(path, text)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line, parsed; the flags that conflict with each other are refused in :func:`run`."""
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=limits.int_range(1, limits.MAX_BUDGET), default=DEFAULT_BUDGET)
    ap.add_argument("--seeds", type=limits.int_range(1, 100), default=5, help="seeds 0..N-1")
    ap.add_argument("--workers", type=limits.workers, default="auto", help="evaluator processes (default auto)")
    limits.add_force_workers(ap, "--workers")
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    ap.add_argument("--out", type=out_path, required=True, help=f"study folder ({RECORDS}, {TABLES}); reruns resume")
    ap.add_argument("--overwrite", action="store_true", help="discard the records of an earlier study in --out")
    ap.add_argument("--table-only", action="store_true", help="only rebuild the tables from the records in --out")
    ap.add_argument("--update-docs", action="store_true", help="maintainers: also rewrite docs/results.md's tables")
    return ap.parse_args(argv)


def missing(records: list[dict], cases: list[str], seeds: int) -> list[tuple[str, str, int]]:
    """The (case, agent, seed) runs of the study that have no record."""
    have = {(r["case"], r["agent"], r["seed"]) for r in records}
    return [(c, a, s) for c in cases for a in AGENTS for s in range(seeds) if (c, a, s) not in have]


def run(args: argparse.Namespace) -> int:
    """Run the missing records (unless --table-only), then write the tables (and, if asked, the docs')."""
    limits.check_workers(args.workers, "--workers", args.force_workers)
    if args.table_only and args.overwrite:
        raise InputError("--table-only rebuilds the tables from the records: --overwrite would discard them")
    if args.update_docs and set(args.cases) != set(CASES):
        raise InputError("--update-docs rewrites the tables of every case: leave out --cases")
    if args.update_docs and not DOCS.is_file():
        raise InputError(f"--update-docs: no {DOCS}; it updates a source checkout's docs")
    if args.table_only and not (args.out.expanduser() / RECORDS).is_file():
        raise InputError(f"--table-only: no {RECORDS} in --out {args.out}; run the study first")
    with claim_output(
        args.out, PROG, overwrite=args.overwrite, resume=True, staged=False, owns=(RECORDS, TABLES)
    ) as claim:
        path = claim.path / RECORDS
        every = json.loads(path.read_text()) if path.is_file() else []  # all budgets: each is kept
        records = [r for r in every if r["budget"] == args.budget]
        if not args.table_only:
            for case, agent, seed in missing(records, args.cases, args.seeds):
                rec = _record(case, agent, seed, args.budget, args.workers)
                print(
                    f"{case} {agent} seed {seed}: {rec['composition']} feasible={rec['feasible']} "
                    f"objective={_fmt(rec['objective'])} {rec['seconds']:.1f}s",
                    flush=True,
                )
                records.append(rec)
                every.append(rec)
                write_atomic(path, json.dumps(every, indent=1))
        gaps = missing(records, args.cases, args.seeds)
        if gaps:
            runs = f"{len(gaps)} runs of the study have" if len(gaps) != 1 else "1 run of the study has"
            raise InputError(
                f"--table-only: {runs} no record at budget {args.budget} in {path} "
                f"(e.g. {' '.join(map(str, gaps[0]))}); run it without --table-only first"
            )
        records = [r for r in records if r["case"] in args.cases and r["seed"] < args.seeds]
        workers = "/".join(sorted({str(r["workers"]) for r in records}))
        papers = {case: _paper(case) for case in CASES}
        tables = table(records, papers, args.budget, args.seeds, workers)
        claim.check_unchanged([TABLES], kept=path)  # a file the user put there meanwhile is theirs
        write_atomic(claim.path / TABLES, f"{HEADING}\n\n{tables}")
        print(f"wrote {claim.path / TABLES}")
        if args.update_docs:
            write_section(DOCS, tables)
            print(f"updated {DOCS}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run the study; bad input (an InputError or OSError about a path) is one error line and exit 2."""
    args = parse_args(argv)
    return run_main(PROG, lambda: run(args))


if __name__ == "__main__":
    sys.exit(main())
