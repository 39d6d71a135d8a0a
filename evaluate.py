"""Benchmark scripts: compare designers on task sets (agent mode) or reproduce the paper (``--paper``).

Agent mode (docs/ppo.md)::

    python evaluate.py --agents ga,ppo,random --model assets/policies/ppo_design_v1.zip \
        --distribution random-clutter --split test --n-tasks 200 --budget 16,200 --seeds 0 --out results/cmp

    python evaluate.py --agents ga,ppo-search,ppo --model assets/policies/ppo_design_v1.zip \
        --tasks envs --budget 200 --seeds 0,1,2 --out results/cases

Agents: ``ga``, ``random`` (the budget is their unique-evaluation budget), ``ppo`` (the generalist
policy of ``--model``: zero-shot = 1 evaluation, plus best-of-K with K = each budget) and
``ppo-search`` (per-task PPO for the budget, warm-started from ``--model`` if given). One PPO episode
and one GA fitness call are each one evaluation. Writes ``results.csv`` (one row per run),
``results.json`` (runs and summary), ``results.md`` (the summary table: per agent and budget,
success rate = share of feasible designs, mean objective of the feasible ones, mean DoF, evaluations
used, wall time) and ``success.png`` (success rate against evaluations used), all atomically.
Each finished run is appended to ``OUT/runs.partial.jsonl`` (removed when the files are written):
rerunning the same command after a crash or Ctrl-C runs only the missing runs.
``--combine DIR ... --out DIR`` merges the runs of earlier output folders into one set of files (a
study run in pieces: one table and one plot).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from moirs_gym.errors import InputError
from moirs_gym.files import write_atomic

PROG = "evaluate.py"
JOURNAL = "runs.partial.jsonl"  # finished runs of a study still going (or interrupted), one JSON line each
AGENT_NAMES = ("ga", "random", "ppo", "ppo-search")
RUN_COLUMNS = (
    "agent",
    "mode",
    "budget",
    "task",
    "seed",
    "feasible",
    "objective",
    "dof",
    "composition",
    "evaluations",
    "seconds",
)
SUMMARY_COLUMNS = ("agent", "budget", "runs", "success_rate", "mean_objective", "mean_dof", "evaluations", "seconds")


class UsageError(InputError):
    """A bad command-line argument: one line on stderr, exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Compare designers on task sets, or reproduce the paper.")
    p.add_argument("--paper", action="store_true", help="reproduce the paper's tables (moirs_gym.paper)")
    p.add_argument("--agents", help=f"comma-separated designers among {', '.join(AGENT_NAMES)}")
    p.add_argument("--model", type=Path, help="trained policy zip (ppo; warm start of ppo-search)")
    p.add_argument("--tasks", nargs="+", type=Path, help="task files or folders of them (*.yaml, *.yml, *.json)")
    p.add_argument("--distribution", help="a task distribution (random-clutter, random-farm)")
    p.add_argument("--split", default="test", help="split of the distribution (default test)")
    p.add_argument("--n-tasks", type=int, default=20, help="tasks 0..N-1 of the split (default 20)")
    p.add_argument("--budget", default="16,200", help="comma-separated evaluation budgets (default 16,200)")
    p.add_argument("--seeds", default="0", help="comma-separated designer seeds (default 0)")
    p.add_argument("--jobs", type=int, default=1, help="runs in parallel processes (default 1)")
    p.add_argument("--combine", nargs="+", type=Path, metavar="DIR", help="merge the runs of earlier --out folders")
    p.add_argument("--out", type=Path, help="output folder")
    return p


def _ints(text: str, flag: str, minimum: int) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"{flag} {text}: expected comma-separated integers") from None
    if not values or min(values) < minimum:
        raise UsageError(f"{flag} {text}: expected integers >= {minimum}")
    return sorted(dict.fromkeys(values))


def _task_files(paths: Sequence[Path]) -> list[Path]:
    files: list[Path] = []
    for p in paths:
        if p.is_dir():
            found = sorted(f for f in p.iterdir() if f.suffix in (".yaml", ".yml", ".json"))
            if not found:
                raise UsageError(f"--tasks {p}: no task files (*.yaml, *.yml, *.json) in the folder")
            files += found
        elif p.is_file():
            files.append(p)
        else:
            raise UsageError(f"--tasks {p}: no such file or folder")
    return files


@dataclass(frozen=True)
class Job:
    """One designer run: ``agent`` on task ``task_ref`` at ``budget`` with ``seed``."""

    agent: str  # ga, random, ppo (generalist), ppo-search
    mode: str  # ga, random, zero-shot, best-of-k, search
    budget: int
    task_ref: tuple[str, ...]  # ("file", path) or ("dist", name, split, index)
    seed: int
    model: str | None


def load_job_task(ref: tuple[str, ...]):
    from moirs_gym.distributions import task_by_index
    from moirs_gym.task import load_task

    return load_task(ref[1]) if ref[0] == "file" else task_by_index(ref[1], ref[2], int(ref[3]))


_MODELS: dict[str, Any] = {}  # per process: a policy is loaded once and reused by every run


def run_job(job: Job) -> dict[str, Any]:
    """Run one job and return its results.csv row."""
    task = load_job_task(job.task_ref)
    if job.agent in ("ga", "random"):
        from moirs_gym.design_run import run_agent

        result = run_agent(job.agent, task, budget=job.budget, seed=job.seed)
    elif job.agent == "ppo":
        from agents.ppo import load_model, run_generalist

        if job.model not in _MODELS:
            _MODELS[job.model] = load_model(job.model)
        samples = 1 if job.mode == "zero-shot" else job.budget
        result = run_generalist(task, model=_MODELS[job.model], samples=samples, seed=job.seed)
    else:
        from agents.ppo import run_search

        result = run_search(task, budget=job.budget, seed=job.seed, model=job.model)
    e = result.evaluation
    return {
        "agent": job.agent,
        "mode": job.mode,
        "budget": job.budget,
        "task": task.name,
        "seed": job.seed,
        "feasible": bool(e.feasible),
        "objective": round(e.objective, 4) if e.feasible else None,
        "dof": e.dof,
        "composition": e.composition,
        "evaluations": result.evaluations,
        "seconds": round(result.seconds, 3),
    }


def make_jobs(args: argparse.Namespace) -> list[Job]:
    """Validate the agent-mode arguments and expand them into jobs (raises UsageError)."""
    if not args.agents:
        raise UsageError("--agents is required (or --paper)")
    if args.out is None:
        raise UsageError("--out is required")
    agents = [a.strip() for a in args.agents.split(",") if a.strip()]
    bad = [a for a in agents if a not in AGENT_NAMES]
    if bad or not agents:
        raise UsageError(
            f"--agents {args.agents}: unknown {', '.join(bad) or 'empty'}; expected {', '.join(AGENT_NAMES)}"
        )
    if "ppo" in agents and args.model is None:
        raise UsageError("--agents ppo needs a trained policy: --model PATH")
    if args.model is not None and not args.model.is_file():
        raise UsageError(f"--model {args.model}: no such file")
    budgets = _ints(args.budget, "--budget", 1)
    seeds = _ints(args.seeds, "--seeds", 0)
    if args.jobs < 1:
        raise UsageError(f"--jobs must be at least 1, got {args.jobs}")
    if (args.tasks is None) == (args.distribution is None):
        raise UsageError("give either --tasks DIR_OR_FILES or --distribution NAME")
    if args.tasks is not None:
        refs = [("file", str(f)) for f in _task_files(args.tasks)]
    else:
        from moirs_gym.distributions import DISTRIBUTIONS, SPLIT_SIZES

        if args.distribution not in DISTRIBUTIONS:
            raise UsageError(f"--distribution {args.distribution}: expected one of {', '.join(DISTRIBUTIONS)}")
        if args.split not in SPLIT_SIZES:
            raise UsageError(f"--split {args.split}: expected one of {', '.join(SPLIT_SIZES)}")
        if not 1 <= args.n_tasks <= SPLIT_SIZES[args.split]:
            raise UsageError(f"--n-tasks must be in 1..{SPLIT_SIZES[args.split]}, got {args.n_tasks}")
        refs = [("dist", args.distribution, args.split, str(i)) for i in range(args.n_tasks)]
    model = str(args.model) if args.model is not None else None
    jobs = []
    for agent in agents:
        for seed in seeds:
            for ref in refs:
                if agent == "ppo":
                    jobs.append(Job(agent, "zero-shot", 1, ref, seed, model))
                    jobs += [Job(agent, "best-of-k", b, ref, seed, model) for b in budgets if b > 1]
                else:
                    mode = "search" if agent == "ppo-search" else agent
                    jobs += [Job(agent, mode, b, ref, seed, model) for b in budgets]
    return jobs


def run_jobs(jobs: list[Job], n_jobs: int, on_row: Any = None) -> list[dict[str, Any]]:
    """Run every job (in ``n_jobs`` spawned processes if > 1) under a progress bar; rows in job order.

    ``on_row(job, row)`` is called as each run finishes (the journal of :func:`run_agents`).
    """
    from tqdm import tqdm

    rows = []
    with tqdm(total=len(jobs), unit="run", desc=PROG, dynamic_ncols=True) as bar:
        if n_jobs == 1:
            results = map(run_job, jobs)
        else:
            from moirs_gym.jit import warm_up
            from moirs_gym.workers import pool as worker_pool

            warm_up()  # compile the kernels here once, not in every worker at once
            pool = worker_pool(n_jobs)  # workers ignore Ctrl-C and die with this process
            results = pool.imap(run_job, jobs)
        try:
            for job, row in zip(jobs, results, strict=True):
                rows.append(row)
                if on_row is not None:
                    on_row(job, row)
                bar.set_postfix_str(f"{job.agent} {job.mode} B={job.budget}", refresh=False)
                bar.update()
        finally:
            if n_jobs > 1:
                pool.terminate()
    return rows


def _job_fields(job: Job) -> list:
    """A job as the journal stores it; ``json.dumps`` of it is the job's key."""
    return [job.agent, job.mode, job.budget, list(job.task_ref), job.seed, job.model]


def _job_key(job: Job) -> str:
    return json.dumps(_job_fields(job))


def read_journal(path: Path) -> dict[str, dict[str, Any]]:
    """Finished runs of an interrupted study (``JOURNAL`` in its --out), by job; a torn last line is dropped."""
    done: dict[str, dict[str, Any]] = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                entry = json.loads(line)
                done[json.dumps(entry["job"])] = entry["row"]
            except (ValueError, KeyError, TypeError):
                continue
    return done


def summarize(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (agent label, budget): runs, success rate, mean objective (feasible), mean DoF, evaluations, seconds."""
    groups: dict[tuple[str, int], list[dict]] = {}
    for r in rows:
        label = (
            "ppo zero-shot" if r["mode"] == "zero-shot" else "ppo best-of-k" if r["mode"] == "best-of-k" else r["agent"]
        )
        groups.setdefault((label, r["budget"]), []).append(r)
    out = []
    for (label, budget), rs in groups.items():
        feasible = [r["objective"] for r in rs if r["feasible"]]
        out.append(
            {
                "agent": label,
                "budget": budget,
                "runs": len(rs),
                "success_rate": round(len(feasible) / len(rs), 4),
                "mean_objective": round(sum(feasible) / len(feasible), 4) if feasible else None,
                "mean_dof": round(sum(r["dof"] for r in rs) / len(rs), 3),
                "evaluations": round(sum(r["evaluations"] for r in rs) / len(rs), 2),
                "seconds": round(sum(r["seconds"] for r in rs) / len(rs), 3),
            }
        )
    return out


def _csv_text(rows: list[dict], columns: Sequence[str]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: "" if r.get(k) is None else r[k] for k in columns})
    return buf.getvalue()


def markdown_table(summary: list[dict[str, Any]]) -> str:
    lines = [
        "| agent | budget | runs | success rate | mean objective (feasible) [Nm] | mean DoF | evaluations | "
        "wall time [s] |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s in summary:
        obj = "—" if s["mean_objective"] is None else f"{s['mean_objective']:.3f}"
        lines.append(
            f"| {s['agent']} | {s['budget']} | {s['runs']} | {100 * s['success_rate']:.1f} % | {obj} | "
            f"{s['mean_dof']:.2f} | {s['evaluations']:.1f} | {s['seconds']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def plot_success(summary: list[dict[str, Any]], path: Path, title: str) -> None:
    """Success rate against the mean evaluations used, one line per agent (PPO's two modes as one line)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines: dict[str, list[tuple[float, float]]] = {}
    for s in summary:
        name = "ppo (generalist)" if s["agent"].startswith("ppo ") else s["agent"]
        lines.setdefault(name, []).append((max(s["evaluations"], 1.0), s["success_rate"]))
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    try:
        for name, pts in sorted(lines.items()):
            pts.sort()
            ax.plot([p[0] for p in pts], [p[1] for p in pts], "-o", ms=4, label=name)
        ax.set_xscale("log")
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("evaluations used (one episode / one fitness call each)")
        ax.set_ylabel("success rate (feasible designs)")
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3, which="both")
        ax.legend()
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
    finally:
        plt.close(fig)
    write_atomic(path, buf.getvalue())


def write_results(
    rows: list[dict], args: argparse.Namespace, seconds: float, sources: list[str] | None = None
) -> list[dict]:
    """The three result files and the plot in ``args.out``; ``sources``: the commands of combined runs."""
    summary = summarize(rows)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    command = " ".join(["python", PROG, *sys.argv[1:]]) if sys.argv[0].endswith(PROG) else None
    write_atomic(out / "results.csv", _csv_text(rows, RUN_COLUMNS))
    record = {"command": command, "seconds": round(seconds, 1), "summary": summary, "runs": rows}
    if sources is not None:
        record["combined"] = sources
    write_atomic(out / "results.json", json.dumps(record, indent=1) + "\n")
    header = f"# Designer comparison\n\n`{command}` ({seconds:.0f} s)\n\n" if command else "# Designer comparison\n\n"
    if sources:
        header += "Runs of:\n\n" + "".join(f"- `{c}`\n" for c in sources) + "\n"
    write_atomic(out / "results.md", header + markdown_table(summary))
    if args.distribution:
        source = f"{args.distribution}/{args.split} x {args.n_tasks}"
    else:
        source = f"{len({r['task'] for r in rows})} tasks"
    plot_success(summary, out / "success.png", f"success rate against evaluations: {source}")
    return summary


def combine_runs(dirs: Sequence[Path]) -> tuple[list[dict], list[str], float]:
    """The runs, commands and summed seconds of earlier result folders; a run in two of them is an error."""
    rows: list[dict] = []
    sources: list[str] = []
    seconds = 0.0
    seen: dict[tuple, Path] = {}
    for d in dirs:
        path = d / "results.json"
        try:
            record = json.loads(path.read_text())
            runs = record["runs"]
        except FileNotFoundError:
            raise UsageError(f"--combine {d}: no results.json in it") from None
        except (ValueError, KeyError, TypeError) as e:
            raise UsageError(f"--combine {d}: results.json is not an evaluate.py record ({e})") from None
        for r in runs:
            key = (r["agent"], r["mode"], r["budget"], r["task"], r["seed"])
            if key in seen:
                raise UsageError(f"--combine {d}: run {key} is also in {seen[key]}")
            seen[key] = d
        rows += runs
        sources.append(record.get("command") or str(d))
        seconds += float(record.get("seconds") or 0.0)
    return rows, sources, seconds


def run_combine(args: argparse.Namespace) -> int:
    if args.out is None:
        raise UsageError("--out is required")
    if args.agents:
        raise UsageError("--combine merges earlier runs: give it without --agents")
    rows, sources, seconds = combine_runs(args.combine)
    summary = write_results(rows, args, seconds, sources)
    print(markdown_table(summary), end="")
    print(f"results in {args.out}")
    return 0


def run_agents(args: argparse.Namespace) -> int:
    """Run the study; every finished run is journalled in --out, so a rerun after a crash skips it."""
    jobs = make_jobs(args)
    start = time.perf_counter()
    args.out.mkdir(parents=True, exist_ok=True)
    journal = args.out / JOURNAL
    done = read_journal(journal)
    todo = [j for j in jobs if _job_key(j) not in done]
    if len(todo) < len(jobs):
        print(f"{PROG}: reusing {len(jobs) - len(todo)} finished runs from {journal}", file=sys.stderr)
    with open(journal, "a") as f:

        def record(job: Job, row: dict[str, Any]) -> None:
            f.write(json.dumps({"job": _job_fields(job), "row": row}) + "\n")
            f.flush()
            done[_job_key(job)] = row

        run_jobs(todo, args.jobs, on_row=record)
    rows = [done[_job_key(j)] for j in jobs]
    summary = write_results(rows, args, time.perf_counter() - start)
    journal.unlink()
    print(markdown_table(summary), end="")
    print(f"results in {args.out}")
    return 0


def run_paper(args: argparse.Namespace) -> int:
    """``--paper``: the paper reproduction (:mod:`moirs_gym.paper`)."""
    from moirs_gym import paper

    return paper.main(args)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.paper:
            return run_paper(args)
        if args.combine:
            return run_combine(args)
        return run_agents(args)
    except UsageError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; rerun the same command to finish (finished runs are kept)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
