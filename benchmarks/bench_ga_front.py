"""How well the GA searches every DoF: its best objective and its best design per DoF, per case and seed.

    python benchmarks/bench_ga_front.py --out results/ga-front                     # 5 cases x seeds 0-2, budget 3000
    python benchmarks/bench_ga_front.py --out results/ga-front-new --baseline results/ga-front   # and compare

Runs ``run_ga`` (the defaults of ``moirs-gym design``, one worker) on each case study and seed and
records its best objective and the least objective per DoF among the feasible designs it evaluated
(the front of DoF against objective, before path verification). Records go into ``--out/front.json``
(a rerun resumes: a (case, seed) already recorded is not run again). Prints, per case, the median
best objective, the least feasible DoF per seed and the paper's DoF; with ``--baseline`` also the
baseline's figures from its folder, to measure a change of the GA on the same seeds. Figures only.
"""

from __future__ import annotations

import argparse
import ast
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from moirs_gym.agents.ga import run_ga  # noqa: E402
from moirs_gym.files import write_atomic  # noqa: E402
from moirs_gym.outdir import claim_output, out_path  # noqa: E402
from moirs_gym.paper import CASES, PaperCase  # noqa: E402
from moirs_gym.task import load_task  # noqa: E402

RECORDS = "front.json"


def _record(case: PaperCase, seed: int, budget: int, params: dict) -> dict:
    task = load_task(ROOT / "envs" / case.file)
    start = time.perf_counter()
    r = run_ga(task, budget=budget, seed=seed, **params)
    return {
        "case": case.key,
        "seed": seed,
        "budget": budget,
        "params": params,
        "feasible": r.feasible,
        "objective": r.evaluation.objective if r.feasible else None,
        "composition": r.evaluation.composition,
        "dof": r.evaluation.dof,
        "best_by_dof": {str(k): v for k, v in r.best_by_dof.items()},
        "seconds": round(time.perf_counter() - start, 1),
    }


def _load(folder: Path) -> list[dict]:
    path = folder / RECORDS
    return json.loads(path.read_text()) if path.is_file() else []


def _summary(records: list[dict], case: str) -> str:
    rs = sorted((r for r in records if r["case"] == case), key=lambda r: r["seed"])
    if not rs:
        return "no records"
    best = [r["objective"] for r in rs if r["feasible"]]
    med = f"{statistics.median(best):.3f}" if best else "-"
    min_dof = [min(map(int, r["best_by_dof"]), default=None) for r in rs]
    per_dof = {}
    for r in rs:
        for k, (_, obj) in r["best_by_dof"].items():
            per_dof.setdefault(int(k), []).append(obj)
    dofs = " ".join(f"{k}:{len(v)}/{len(rs)}@{statistics.median(v):.3f}" for k, v in sorted(per_dof.items()))
    return (
        f"best objective median {med} (per seed {' '.join(f'{b:.3f}' for b in best)}); "
        f"least feasible DoF per seed {min_dof}; per DoF seeds@median {dofs}"
    )


def main() -> None:
    """Run the (case, seed) pairs not recorded yet in --out, then print each case's figures (and --baseline's)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=out_path, required=True, help=f"folder for {RECORDS} (a rerun resumes)")
    ap.add_argument("--cases", nargs="*", default=[c.key for c in CASES], choices=[c.key for c in CASES])
    ap.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1")
    ap.add_argument("--budget", type=int, default=3000)
    ap.add_argument(
        "--ga", nargs="*", default=[], metavar="NAME=VALUE", help="GA options (e.g. niches=False), as Python literals"
    )
    ap.add_argument("--baseline", type=Path, help="a folder of an earlier run of this script, to compare with")
    args = ap.parse_args()
    cases = [c for c in CASES if c.key in args.cases]
    params = {k: ast.literal_eval(v) for k, v in (p.split("=", 1) for p in args.ga)}
    with claim_output(args.out, "bench_ga_front", resume=True, staged=False, owns=(RECORDS,)) as claim:
        every = _load(claim.path)  # every budget and GA options: each kept
        records = [r for r in every if r["budget"] == args.budget and r.get("params", {}) == params]
        for case in cases:
            for seed in range(args.seeds):
                if any(r["case"] == case.key and r["seed"] == seed for r in records):
                    continue
                rec = _record(case, seed, args.budget, params)
                print(
                    f"{case.key} seed {seed}: {rec['composition']} ({rec['dof']} DoF) objective {rec['objective']} "
                    f"per DoF {rec['best_by_dof']} {rec['seconds']} s",
                    flush=True,
                )
                records.append(rec)
                every.append(rec)
                write_atomic(claim.path / RECORDS, json.dumps(every, indent=1))
    baseline = _load(args.baseline) if args.baseline else []
    records, baseline = (
        [r for r in rs if r["budget"] == args.budget and r["seed"] < args.seeds] for rs in (records, baseline)
    )
    for case in cases:
        print(f"{case.key} (paper: {case.dof} DoF)")
        print(f"  this run: {_summary(records, case.key)}")
        if args.baseline:
            print(f"  baseline: {_summary(baseline, case.key)}")


if __name__ == "__main__":
    main()
