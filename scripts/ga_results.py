"""Run the GA and random search on the paper's case studies and write the table into docs/results.md.

For every case (envs/case_*.yaml) and seed, both designers run with the same budget (the CLI's
default) and workers, as ``moirs-gym design`` does; the paper's own compositions are evaluated with
our evaluator beside them. Raw per-run records go to ``results/ga_results.json`` (reused on a rerun
with the same budget, so an interrupted study resumes); the markdown section "Genetic algorithm and
random search on the case studies" of docs/results.md is replaced, other sections are kept.

    python scripts/ga_results.py --workers 2            # 5 cases x 5 seeds x {ga, random}
    python scripts/ga_results.py --table-only           # rewrite the section from the records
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

from agents.common import fitness  # noqa: E402
from moirs_gym import limits  # noqa: E402
from moirs_gym.design_run import DEFAULT_BUDGET, run_agent  # noqa: E402
from moirs_gym.errors import InputError, run_main  # noqa: E402
from moirs_gym.evaluator import evaluate  # noqa: E402
from moirs_gym.files import write_atomic  # noqa: E402
from moirs_gym.task import load_task  # noqa: E402

HEADING = "## Genetic algorithm and random search on the case studies"

# SPEC §9: the paper's result per case. III's units 4 carry links the paper does not name: S1 here.
CASES = {
    "I-A": ("case_I_A.yaml", "H1-H4(-45,S2)-H3(45,C2)", "3 DoF, all H, max torque ≈ 4 Nm on the path"),
    "I-B": ("case_I_B.yaml", "H1-H2(15)-L2-L1(-45)-L2(60)", "5 DoF, no links, max torque ≈ 3.5 Nm"),
    "II-A": ("case_II_A.yaml", "H1-H2(45)-L3(45,S1)", "3 DoF, max torque ≈ 0.6 Nm"),
    "II-B": ("case_II_B.yaml", "H1-H1(45)-L2-L1(60)-L2(15)", "5 DoF, no links, torque sum 4.12"),
    "III": ("case_III.yaml", "H1-H2-H4(S1)-L4(S1)-L1", "5 DoF conventional, torque sum 6.076, error ≥ 0.05 m"),
}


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


def table(records: list[dict], papers: dict, budget: int, seeds: int, workers: int) -> str:
    """The markdown section: the main table, the paper's compositions in our evaluator, behaviour checks."""
    lines = [
        f"Budget {budget} unique evaluations per run, {seeds} seeds (0–{seeds - 1}) per case and designer, "
        f"{workers} evaluator workers, GA defaults (population 40, elitism 2, tournament 3, uniform crossover "
        "0.9, per-slot mutation 1/n, DoF mutation 0.15, last 10 % of the budget for a hill climb). "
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
    lines += [
        "",
        "Least objective per DoF among the feasible designs the GA evaluated (over all its seeds):",
        "",
        "| case | " + " | ".join(f"{n} DoF" for n in range(2, 7)) + " |",
        "|---|" + "---|" * 5,
    ]
    for case in CASES:
        per: dict[int, tuple[str, float]] = {}
        for r in records:
            if r["case"] == case and r["agent"] == "ga":
                for k, (comp, obj) in r["best_by_dof"].items():
                    if int(k) not in per or obj < per[int(k)][1]:
                        per[int(k)] = (comp, obj)
        cells = [f"{per[n][1]:.3f} `{per[n][0]}`" if n in per else "none" for n in range(2, 7)]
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="ga_results.py", description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=limits.int_range(1, limits.MAX_BUDGET), default=DEFAULT_BUDGET)
    ap.add_argument("--seeds", type=limits.int_range(1, 100), default=5, help="seeds 0..N-1")
    ap.add_argument("--workers", type=limits.int_range(1, limits.MAX_FORCED_WORKERS), default=2)
    limits.add_force_workers(ap, "--workers")
    ap.add_argument("--cases", nargs="*", default=list(CASES), choices=list(CASES))
    ap.add_argument("--records", type=Path, default=ROOT / "results" / "ga_results.json")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results.md")
    ap.add_argument("--table-only", action="store_true", help="only rewrite the section from the records")
    args = ap.parse_args(argv)
    return run_main("ga_results.py", lambda: run(args))


def run(args: argparse.Namespace) -> int:
    limits.check_workers(args.workers, "--workers", args.force_workers)
    try:
        records = json.loads(args.records.read_text()) if args.records.exists() else []
        records = [r for r in records if r["budget"] == args.budget]
    except (ValueError, KeyError, TypeError) as e:
        raise InputError(f"--records {args.records}: not a ga_results.py record ({e})") from None
    if not args.table_only:
        for case in args.cases:
            for agent in ("ga", "random"):
                for seed in range(args.seeds):
                    if any(r["case"] == case and r["agent"] == agent and r["seed"] == seed for r in records):
                        continue
                    rec = _record(case, agent, seed, args.budget, args.workers)
                    print(
                        f"{case} {agent} seed {seed}: {rec['composition']} feasible={rec['feasible']} "
                        f"objective={_fmt(rec['objective'])} {rec['seconds']:.1f}s",
                        flush=True,
                    )
                    records.append(rec)
                    write_atomic(args.records, json.dumps(records, indent=1))
    papers = {case: _paper(case) for case in CASES}
    write_section(args.out, table(records, papers, args.budget, args.seeds, args.workers))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
