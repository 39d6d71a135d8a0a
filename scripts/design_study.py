"""``moirs-gym design`` on the paper's five case studies for several GA seeds, and the paper table.

Each run is one ``moirs-gym design --task envs/case_X.yaml --agent ga --seed S --workers W`` at the
default settings otherwise (budget, verification, --verify-top, --prefer objective), in a fresh
process (OMPL is seeded once per process, so each run repeats as the command would), into
``--out/runs/<case>-seed<S>/`` with its console output in ``--out/logs/``. A rerun resumes: a run
whose folder holds its design.json is not run again. Then, from the runs' design.json files:

- how many runs end with a verified design (exit status 0), per case;
- the paper table: per case, our verified min-DoF design and our verified least-torque design (over
  all seeds, from each run's front: the best design per DoF with its path checked) beside the paper's
  (DoF, torque sum, max |τ| along the path, cycle time, path found); and, per run, what
  ``--prefer min-dof`` would return (the least DoF within ``MIN_DOF_FACTOR`` × the least objective).

The tables go into ``--out/study.md`` and are printed. Nothing is written outside ``--out``.

    nice python scripts/design_study.py --out results/design-study            # 5 cases x seeds 0-4
    python scripts/design_study.py --out results/design-study --table-only     # the tables again
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from moirs_gym import limits  # noqa: E402
from moirs_gym.design_run import (  # noqa: E402
    DEFAULT_BUDGET,
    DEFAULT_VERIFY_TOP,
    DESIGN_SCREEN_SHARE,
    MIN_DOF_FACTOR,
)
from moirs_gym.errors import InputError, run_main  # noqa: E402
from moirs_gym.evaluator import evaluate  # noqa: E402
from moirs_gym.files import write_atomic  # noqa: E402
from moirs_gym.library import load_library  # noqa: E402
from moirs_gym.outdir import claim_output, out_path  # noqa: E402
from moirs_gym.paper import CASES, PaperCase  # noqa: E402
from moirs_gym.planning import DEFAULT_ALTERNATIVES  # noqa: E402
from moirs_gym.task import load_task  # noqa: E402
from moirs_gym.workers import die_with_parent  # noqa: E402

PROG = "design_study.py"
RUNS, LOGS, TABLES = "runs", "logs", "study.md"
# Whether the paper shows a planned RRT-Connect path for the case (III: a composition with ≥ 0.05 m
# error at the TSLs, no path shown).
PAPER_PATH = {"I-A": "yes", "I-B": "yes", "II-A": "yes", "II-B": "yes", "III": "not shown"}


def _name(case: str, seed: int) -> str:
    return f"{case}-seed{seed}"


def _run(case: PaperCase, seed: int, workers: int, out: Path) -> dict:
    """One ``moirs-gym design`` run in a fresh process; its exit status and wall-clock seconds."""
    folder, log = out / RUNS / _name(case.key, seed), out / LOGS / f"{_name(case.key, seed)}.log"
    cmd = [sys.executable, "-m", "moirs_gym.cli", "design", "--task", str(ROOT / "envs" / case.file)]
    cmd += ["--agent", "ga", "--seed", str(seed), "--workers", str(workers), "--out", str(folder), "--overwrite"]
    start = time.perf_counter()
    with open(log, "w") as f:
        die = functools.partial(die_with_parent, os.getpid())  # a killed study leaves no design run going
        code = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=_env(), preexec_fn=die).returncode
    if code not in (0, 3, 4):
        raise RuntimeError(f"{' '.join(cmd)} failed with status {code}; see {log}")
    return {"exit": code, "seconds": round(time.perf_counter() - start, 1)}


def _env() -> dict:
    # The checkout's code, as the script's own imports; tqdm's bar is noise in a log.
    return {**os.environ, "PYTHONPATH": str(ROOT), "TQDM_DISABLE": "1"}


def _record(out: Path, case: str, seed: int) -> dict | None:
    path = out / RUNS / _name(case, seed) / "design.json"
    if not path.is_file():
        return None
    record = json.loads(path.read_text())
    for f in record.get("front", []):  # a run made before the front's path fields were named so
        if "path_max_torque_ratio" not in f and "max_torque_ratio" in f:
            f["path_max_abs_torque"], f["path_max_torque_ratio"] = f.pop("max_abs_torque"), f.pop("max_torque_ratio")
            ratio = f["path_max_torque_ratio"]
            f["path_within_nominal"] = None if ratio is None else ratio <= 1.0
    return record


def _fmt(x: float | None, digits: int = 3) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def _static_torque(composition: str, case: PaperCase) -> float:
    """The largest |τ| of any joint at the evaluator's TSL solutions (gravity and payload, at rest)."""
    e = evaluate(composition, load_task(ROOT / "envs" / case.file))
    return max(abs(tau) for t in e.tsls for tau in t.torques)


def min_dof_choice(front: list[dict], factor: float = MIN_DOF_FACTOR) -> dict | None:
    """What ``--prefer min-dof`` returns from a run's front (as design_run.choose, on design.json rows)."""
    verified = [f for f in front if f["verified"]]
    if not verified:
        return None
    best = min(f["objective"] for f in verified)
    return min((f for f in verified if f["objective"] <= factor * best), key=lambda f: f["dof"])


def _share(share: float) -> str:
    return {0.5: "half", 1.0: "all"}.get(share, f"{share:g}")


def tables(out: Path, cases: list[PaperCase], seeds: list[int], meta: dict) -> str:
    """The markdown: verified runs per case, the paper table, the per-run fronts."""
    which = f"seed {seeds[0]}" if len(seeds) == 1 else f"seeds {seeds[0]}–{seeds[-1]}"
    lines = [
        f"{len(cases)} case{'s' * (len(cases) != 1)} × GA {which}, one `moirs-gym design --agent ga --seed S "
        f"--workers 1` each at the default settings (budget {DEFAULT_BUDGET}, the screen on "
        f"{_share(DESIGN_SCREEN_SHARE)} of the children, --verify-top {DEFAULT_VERIFY_TOP} per DoF, "
        f"--alternatives {DEFAULT_ALTERNATIVES}, --prefer objective).",
        "",
        "| case | runs verified | of them within τ_nom on the path | returned designs (DoF) | least verified DoF per "
        "seed | --prefer min-dof per seed | run seconds (median) |",
        "|---|---:|---:|---|---|---|---:|",
    ]
    found = {}
    for case in cases:
        recs = [(s, _record(out, case.key, s)) for s in seeds]
        recs = [(s, r) for s, r in recs if r is not None]
        found[case.key] = recs
        verified = [r for _, r in recs if r["verification"]["status"] == "verified"]
        rated = [r for r in verified if next(f for f in r["front"] if f["returned"])["path_within_nominal"]]
        least = [min((f["dof"] for f in r["front"] if f["verified"]), default=None) for _, r in recs]
        pick = [min_dof_choice(r["front"]) for _, r in recs]
        seconds = [meta[_name(case.key, s)]["seconds"] for s, _ in recs if _name(case.key, s) in meta]
        lines.append(
            f"| {case.key} | {len(verified)}/{len(recs)} | {len(rated)}/{len(verified)} | "
            + ", ".join(f"`{r['composition']}` ({r['dof']})" for _, r in recs)
            + f" | {', '.join('–' if n is None else str(n) for n in least)} | "
            + ", ".join("–" if p is None else f"{p['dof']} ({p['objective']:.3f})" for p in pick)
            + f" | {_fmt(statistics.median(seconds) if seconds else None, 0)} |"
        )
    nominal = ", ".join(f"{v.torque_nominal:g} Nm for {name}" for name, v in load_library().variants.items())
    lines += [
        "",
        "The paper table: per case, over the seeds' fronts (the best design per DoF whose path was verified), "
        "our verified design with the least DoF (then the least objective) and our verified design with the "
        "least torque sum, beside the paper's. Torque sum = the objective, the sum over joints of the rms "
        "static torque over the TSLs; max |τ| on the path and the cycle time are along the planned path timed "
        "by toppra (docs/verification.md), which runs the path as fast as the torque and speed limits allow, so "
        f"its peak is usually 0.95 τ_nom of some joint ({nominal}); above 1, the path passes "
        "where even the static torque exceeds τ_nom (a path found, but not within the actuators' rating). The "
        "static max |τ| at the TSLs is the design's own figure.",
        "",
        "| case | | composition | DoF | torque sum [Nm] | max \\|τ\\| on path [Nm] | max \\|τ\\|/τ_nom on path "
        "| max \\|τ\\| at the TSLs, static [Nm] | cycle time [s] | path found |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for case in cases:
        lines.append(
            f"| {case.key} | paper | `{case.composition}` | {case.dof} | {_fmt(case.torque_sum)} | "
            f"{_fmt(case.max_torque, 1)} | – | – | – | {PAPER_PATH[case.key]} |"
        )
        fronts = [(s, f) for s, r in found[case.key] for f in r["front"] if f["verified"]]
        if not fronts:
            lines.append("| | ours | no verified design | | | | | | | no |")
            continue
        least_dof = min(fronts, key=lambda x: (x[1]["dof"], x[1]["objective"]))
        least_torque = min(fronts, key=lambda x: x[1]["objective"])
        for label, (seed, f) in (("ours, min DoF", least_dof), ("ours, least torque", least_torque)):
            lines.append(
                f"| | {label} (seed {seed}) | `{f['composition']}` | {f['dof']} | {f['objective']:.3f} | "
                f"{_fmt(f['path_max_abs_torque'], 2)} | {_fmt(f['path_max_torque_ratio'], 2)} | "
                f"{_static_torque(f['composition'], case):.2f} | "
                f"{_fmt(f['cycle_time'], 1)} | yes |"
            )
    lines += ["", "Each run's front (DoF: objective, path verified or not):", ""]
    for case in cases:
        for seed, r in found[case.key]:
            cells = [
                f"{f['dof']}: {f['objective']:.3f} {'✓' if f['verified'] else '✗'}" + (" (returned)" * f["returned"])
                for f in r["front"]
            ]
            lines.append(f"- {case.key} seed {seed}: " + ("; ".join(cells) or "no feasible design"))
    return "\n".join(lines) + "\n"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line, parsed; --workers beyond the cores needs --force-workers (checked in :func:`run`)."""
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=out_path, required=True, help="study folder (runs/, logs/, study.md); reruns resume")
    ap.add_argument("--seeds", type=limits.int_range(1, 100), default=5, help="GA seeds 0..N-1 (default 5)")
    ap.add_argument("--cases", nargs="+", default=[c.key for c in CASES], choices=[c.key for c in CASES])
    ap.add_argument("--workers", type=limits.int_range(1, limits.MAX_FORCED_WORKERS), default=1)
    limits.add_force_workers(ap, "--workers")
    ap.add_argument("--table-only", action="store_true", help="only rebuild the tables from the runs in --out")
    return ap.parse_args(argv)


def _read_seconds(path: Path) -> dict:
    """seconds.json, the search time of each run so far (none yet: empty); a file edited into something else
    is one error line, not a traceback in the tables."""
    if not path.is_file():
        return {}
    try:
        meta = json.loads(path.read_text())
        if all(isinstance(v, dict) and isinstance(v["seconds"], (int, float)) for v in meta.values()):
            return meta
    except (ValueError, KeyError, AttributeError, TypeError):
        pass
    raise InputError(
        f"{path}: not a seconds.json of this script (run: {{'seconds': S}}); remove it to go on without the times"
    )


def run(args: argparse.Namespace) -> int:
    """Run the design runs not done yet in --out (unless --table-only), then write and print the tables."""
    limits.check_workers(args.workers, "--workers", args.force_workers)
    seeds = list(range(args.seeds))
    owns = (f"{RUNS}/", f"{LOGS}/", TABLES, "seconds.json")
    with claim_output(args.out, PROG, resume=True, staged=False, owns=owns) as claim:
        out = claim.path
        (out / RUNS).mkdir(exist_ok=True)
        (out / LOGS).mkdir(exist_ok=True)
        meta_path = out / "seconds.json"
        meta = _read_seconds(meta_path)
        cases = [c for c in CASES if c.key in args.cases]
        if not args.table_only:
            for case in cases:
                for seed in seeds:
                    if _record(out, case.key, seed) is not None:
                        continue
                    meta[_name(case.key, seed)] = _run(case, seed, args.workers, out)
                    write_atomic(meta_path, json.dumps(meta, indent=1))
                    r = _record(out, case.key, seed)
                    print(
                        f"{case.key} seed {seed}: {r['verification']['status']}, {r['composition']} "
                        f"({meta[_name(case.key, seed)]['seconds']} s)",
                        flush=True,
                    )
        missing = [(c.key, s) for c in cases for s in seeds if _record(out, c.key, s) is None]
        if missing:
            runs = f"{len(missing)} runs have" if len(missing) != 1 else "1 run has"
            raise InputError(f"{runs} no design.json in {out / RUNS} (e.g. {missing[0]}); run them")
        text = tables(out, cases, seeds, meta)
        claim.check_unchanged([TABLES], kept=out / RUNS)  # a file the user put there meanwhile is theirs
        write_atomic(out / TABLES, text)
        print(text)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run the study; bad input (an InputError or OSError about a path) is one error line and exit 2."""
    args = parse_args(argv)
    return run_main(PROG, lambda: run(args))


if __name__ == "__main__":
    sys.exit(main())
