"""Benchmark scripts: compare designers on task sets (agent mode) or reproduce the paper (``--paper``).

Agent mode (docs/ppo.md)::

    python evaluate.py --agents ga,ppo,random --model assets/policies/ppo_design_v1.policy.zip \
        --distribution random-clutter --split test --n-tasks 200 --budget 16,200 --seeds 0 --out results/cmp

    python evaluate.py --agents ga,ppo-search,ppo --model assets/policies/ppo_design_v1.policy.zip \
        --tasks envs --budget 200 --seeds 0,1,2 --out results/cases

Agents: ``ga``, ``random`` (the budget is their unique-evaluation budget), ``ppo`` (the generalist
policy of ``--model``: zero-shot = 1 evaluation, plus best-of-K with K = each budget) and
``ppo-search`` (per-task PPO for the budget, warm-started from ``--model`` if given) and ``ppo-ga``
(16 distinct designs of ``--model`` start the GA, all within the budget). The designers that draw
nothing (the fixed arms, and ``ppo``'s zero-shot without ``--surrogate``) run once per task, at the
first of ``--seeds``. ``--model`` is
a policy file (``*.policy.zip``); a stable-baselines3 zip only with ``--trust-model`` (loading one
runs the code pickled in it). One PPO episode and one GA fitness call are each one evaluation.
Writes ``results.csv`` (one row per run), ``results.json`` (runs and summary), ``results.md`` (the
summary table: per agent and budget, success rate = share of feasible designs, mean objective of
the feasible ones, mean DoF, evaluations used, wall time) and ``success.png`` (success rate against
evaluations used), all atomically.
Each finished run is appended to ``OUT/runs.partial.jsonl`` (removed when the files are written):
rerunning the same command after a crash or Ctrl-C runs only the missing runs (another command into
that folder is refused while the journal holds runs it does not ask for, and so is a rerun whose
``--model``, ``--surrogate`` or ``--fixed`` file, task file or moirs-gym code changed since the
journalled runs).
``--combine DIR ... --out DIR`` merges the runs of earlier output folders into one set of files (a
study run in pieces: one table and one plot).

Bad input (a flag, a task file, a policy file) is one ``evaluate.py: error:`` line, exit 2, found
before any run starts; options of one mode given to another (``--paper --agents ga``) are errors.
The caps on budgets, seeds, tasks, jobs and runs are in README "Limits".
``--out`` follows :mod:`moirs_gym.outdir`: a new or empty folder, or one holding an earlier run of
evaluate.py (its manifest ``.moirs-gym.json``) with ``--overwrite``; the agent mode writes into the
folder as it goes (so an interrupted study resumes), ``--combine`` and ``--paper`` stage theirs.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import moirs_gym  # noqa: F401  # isort: skip  (first: a Ctrl-C while the command loads is one line)
import numpy as np

from moirs_gym import __version__, limits
from moirs_gym.data import CASE_TASKS, ENVS_DIR, shipped
from moirs_gym.errors import InputError, one_line, program_name, run_main, typed_command
from moirs_gym.files import append_lines, code_digest, read_journal_lines, write_atomic
from moirs_gym.outdir import claim_output, out_path

if TYPE_CHECKING:
    from moirs_gym.task import Task

TOOL = "evaluate.py"  # the tool --out manifests record, whichever name ran it
ENTRY_POINT = "moirs-gym-evaluate"  # the console script's name (pyproject.toml)
PROG = program_name(TOOL, ENTRY_POINT)  # the name in messages: the one the user typed
JOURNAL = "runs.partial.jsonl"  # finished runs of a study still going (or interrupted), one JSON line each
AGENT_NAMES = ("ga", "random", "tpe", "ppo", "ppo-search", "ppo-ga", "fixed-arm", "fixed-portfolio")
SCREENED_AGENTS = ("ga", "ppo", "ppo-ga")  # the agents --surrogate screens
MODEL_AGENTS = ("ppo", "ppo-search", "ppo-ga")  # the agents --model is for
FIXED_AGENTS = ("fixed-arm", "fixed-portfolio")  # task-blind: scripts/fixed_arm.py chose them on training tasks
RUN_COLUMNS = (
    "agent",
    "mode",
    "budget",
    "task",
    "task_key",
    "seed",
    "feasible",
    "objective",
    "dof",
    "composition",
    "evaluations",
    "seconds",
    "reference_objective",
    "score",
    "model",
    "surrogate",
)
DEFAULT_BUDGETS, DEFAULT_SPLIT, DEFAULT_N_TASKS = "16,200", "test", 20  # agent mode's
MAX_STUDY_RUNS = 100_000  # runs of one study (agents x seeds x tasks x budgets)
MAX_LIST = 100  # values of --budget / --seeds
AGENT_MODE_OPTIONS = ("agents", "model", "surrogate", "tasks", "distribution", "split", "n_tasks")
RESULT_FILES = ("results.csv", "results.json", "results.md", "success.png")
# A table row per designer: the modes that are designers of their own, by label (else the agent's name).
MODE_LABELS = {
    "zero-shot": "ppo zero-shot",
    "best-of-k": "ppo best-of-k",
    "zero-shot-screened": "ppo zero-shot screened",
    "best-of-k-screened": "ppo best-of-k screened",
}


class UsageError(InputError):
    """A bad command-line argument: one line on stderr, exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    """evaluate.py's flags: a study of designers on task sets, ``--combine`` of earlier ones, or ``--paper``."""
    p = argparse.ArgumentParser(prog=PROG, description="Compare designers on task sets, or reproduce the paper.")
    limits.add_version(p)
    p.add_argument("--paper", action="store_true", help="reproduce the paper's tables (moirs_gym.paper)")
    p.add_argument("--agents", help=f"comma-separated designers among {', '.join(AGENT_NAMES)}")
    p.add_argument("--model", type=Path, help="policy file, *.policy.zip (ppo, ppo-ga; warm start of ppo-search)")
    limits.add_trust_model(p, "--model")
    p.add_argument(
        "--fixed",
        type=Path,
        help="fixed-arm, fixed-portfolio: the JSON of scripts/fixed_arm.py, a checkout's script (default for "
        "--distribution random-clutter and random-dense: the shipped choice made on its training tasks)",
    )
    p.add_argument(
        "--surrogate",
        type=Path,
        help="ga, ppo, ppo-ga: screen with this learned surrogate (*.surrogate.npz): the GA (of ga and ppo-ga) "
        "evaluates the children and climb neighbours it ranks first, ppo the designs it ranks first of 1024 policy "
        "samples (zero-shot: 256) and their neighbours; every such agent of the study is screened (modes screened, "
        "*-screened)",
    )
    p.add_argument(
        "--tasks",
        nargs="+",  # as typed (not Path, which reads ./random-dense/test/3 as the task name without its ./)
        help="task files, folders of them (*.yaml, *.yml, *.json), case names (case-I-A) or distribution tasks "
        "(random-dense/test/0, as design --task takes them; a test task without its generating arm)",
    )
    p.add_argument("--distribution", help="a task distribution (random-clutter, random-farm, random-dense)")
    p.add_argument("--split", help=f"split of the distribution (default {DEFAULT_SPLIT})")
    p.add_argument(
        "--n-tasks",
        type=limits.int_range(1, limits.MAX_N_TASKS),
        help=f"tasks 0..N-1 of the split (default {DEFAULT_N_TASKS})",
    )
    p.add_argument(
        "--budget", help=f"comma-separated evaluation budgets (default {DEFAULT_BUDGETS}; --paper: one, default 4000)"
    )
    p.add_argument("--seeds", help="comma-separated designer seeds (default 0; --paper: one)")
    workers = limits.int_range(1, limits.MAX_FORCED_WORKERS)
    p.add_argument(
        "--jobs",
        type=workers,
        help="runs at a time, at most the cores (default 1; with --backend ray: the cluster's CPUs; --paper: "
        "evaluator processes, default 2)",
    )
    limits.add_force_workers(p, "--jobs")
    limits.add_backend(p, "the study's runs")
    p.add_argument("--combine", nargs="+", type=Path, metavar="DIR", help="merge the runs of earlier --out folders")
    p.add_argument(
        "--seeds-are-policies",
        action="store_true",
        help="--combine: a designer's runs may come from several policies, one per seed (training seeds)",
    )
    p.add_argument("--out", type=out_path, help="new output folder (or the folder of an interrupted study: resumes it)")
    p.add_argument("--overwrite", action="store_true", help="replace --out when it holds an earlier evaluate.py run")
    p.add_argument(
        "--update-docs",
        action="store_true",
        help="--paper, for maintainers: also rewrite docs/results.md's paper section and docs/images/paper_*.png",
    )
    return p


def _ints(text: str, flag: str, minimum: int, maximum: int) -> list[int]:
    shown = limits.shown(text)
    items = limits.comma_items(text, flag)  # its own error for a repeated or an empty item
    try:
        values = [int(v) for v in items]
    except ValueError:
        raise UsageError(f"{flag} {shown}: expected comma-separated integers") from None
    if not values or min(values) < minimum or max(values) > maximum:
        raise UsageError(f"{flag} {shown}: expected integers in {minimum}..{maximum}")
    if len(values) > MAX_LIST:
        raise UsageError(f"{flag}: {len(values)} values; at most {MAX_LIST}")
    repeated = next((v for i, v in enumerate(values) if v in values[:i]), None)
    if repeated is not None:  # 50 and 050
        raise UsageError(f"{flag} {shown}: {repeated} is given twice")
    return sorted(values)


def _budgets(args: argparse.Namespace, default: str) -> list[int]:
    return _ints(args.budget if args.budget is not None else default, "--budget", 1, limits.MAX_BUDGET)


def _seeds(args: argparse.Namespace) -> list[int]:
    return _ints("0" if args.seeds is None else args.seeds, "--seeds", 0, limits.SEED_LIMIT - 1)


def _refuse_options(args: argparse.Namespace, mode: str, names: Sequence[str]) -> None:
    """Options of another mode are an error, not silently ignored."""
    given = [f"--{n.replace('_', '-')}" for n in names if getattr(args, n) is not None]
    if given:
        raise UsageError(f"{mode} does not take {', '.join(given)}")


def _task_refs(texts: Sequence[str]) -> list[tuple[str, ...]]:
    """``--tasks``' task references: ("file", path) for files, folders of them and case names, ("dist",
    family, split, index) for a distribution task named as ``moirs-gym design --task`` takes it."""
    from moirs_gym.distributions import DistributionError, named_task

    refs: list[tuple[str, ...]] = []
    for text in texts:
        p = shipped(Path(text))  # envs, envs/case_I_A.yaml: the installed ones, from any folder
        named = text if len(text) <= limits.MAX_SHOWN else limits.shown(text)  # as typed
        # os.path's tests: a name too long for the file system is no such file, not an OSError
        if os.path.isdir(p):
            found = sorted(f for f in p.iterdir() if f.suffix in (".yaml", ".yml", ".json"))
            if not found:
                raise UsageError(f"--tasks {p}: no task files (*.yaml, *.yml, *.json) in the folder")
            refs += [("file", str(f)) for f in found]
        elif os.path.isfile(p):
            refs.append(("file", str(p)))
        elif str(p) in CASE_TASKS:  # a case study by name, as --task takes it elsewhere
            refs.append(("file", str(ENVS_DIR / CASE_TASKS[str(p)])))
        else:
            try:
                ref = named_task(text)
            except DistributionError as e:  # a family that is not there (an index: its loading below)
                raise UsageError(f"--tasks {named}: {e}") from None
            if ref is None:
                raise UsageError(
                    f"--tasks {named}: no such file or folder (nor a case study: {', '.join(CASE_TASKS)}, nor a "
                    "distribution task: random-dense/test/0)"
                )
            refs.append(("dist", *map(str, ref)))
    return refs


def ref_name(ref: tuple[str, ...]) -> str:
    """A task reference as ``--tasks`` takes it: the file's path, or family/split/index."""
    return ref[1] if ref[0] == "file" else "/".join(ref[1:])


@dataclass(frozen=True)
class Job:
    """One designer run: ``agent`` on task ``task_ref`` at ``budget`` with ``seed``."""

    agent: str  # ga, random, ppo (generalist), ppo-search
    mode: str  # ga, random, zero-shot, best-of-k, search
    budget: int
    task_ref: tuple[str, ...]  # ("file", path) or ("dist", name, split, index)
    seed: int
    model: str | None
    trust_model: bool = False  # --model may be a stable-baselines3 zip (not part of the run's identity)
    fixed: str | None = None  # fixed-arm, fixed-portfolio: the scripts/fixed_arm.py result they come from
    surrogate: str | None = None  # SCREENED_AGENTS: the learned screen (agents/surrogate.py)


def load_job_task(ref: tuple[str, ...]) -> Task:
    """The task of a reference of :func:`_task_refs`: a task file, or a distribution task as designers are served it."""
    from moirs_gym.distributions import served_task
    from moirs_gym.task import load_task

    # Designers never see a test cell's generating arm (served_task).
    return load_task(ref[1]) if ref[0] == "file" else served_task(ref[1], ref[2], int(ref[3]))


_MODELS: dict[str, Any] = {}  # per process: a policy (or surrogate) is loaded once and reused by every run


def _policy(path: str, trust_model: bool = False) -> Any:
    from moirs_gym.agents.ppo import load_model

    if path not in _MODELS:
        _MODELS[path] = load_model(path, trust_model=trust_model)
    return _MODELS[path]


def _surrogate(path: str | None) -> Any:
    from moirs_gym.agents.surrogate import Surrogate

    if path is not None and ("surrogate", path) not in _MODELS:
        _MODELS["surrogate", path] = Surrogate.load(path)
    return None if path is None else _MODELS["surrogate", path]


def run_job(job: Job) -> dict[str, Any]:
    """Run one job and return its results.csv row."""
    task = load_job_task(job.task_ref)
    if job.agent in ("ga", "random", "tpe") or job.agent not in AGENT_NAMES:  # a registered designer too
        from moirs_gym.design_run import run_agent

        screen = {} if job.surrogate is None else {"surrogate": _surrogate(job.surrogate)}
        result = run_agent(job.agent, task, budget=job.budget, seed=job.seed, **screen)
    elif job.agent in FIXED_AGENTS:
        from moirs_gym.agents.fixed import load_fixed, run_fixed

        result = run_fixed(task, load_fixed(job.fixed, job.agent), name=job.agent)
    elif job.agent == "ppo":
        from moirs_gym.agents.ppo import run_generalist

        samples = 1 if job.mode.startswith("zero-shot") else job.budget
        policy = _policy(job.model, job.trust_model)
        result = run_generalist(task, model=policy, samples=samples, seed=job.seed, surrogate=_surrogate(job.surrogate))
    elif job.agent == "ppo-ga":
        from moirs_gym.agents.ppo import run_ppo_ga

        result = run_ppo_ga(
            task,
            model=_policy(job.model, job.trust_model),
            budget=job.budget,
            seed=job.seed,
            surrogate=_surrogate(job.surrogate),
        )
    else:
        from moirs_gym.agents.ppo import run_search

        result = run_search(task, budget=job.budget, seed=job.seed, model=job.model, trust_model=job.trust_model)
    e = result.evaluation
    feasible = bool(e.feasible) and result.design.is_valid(task.conventional_only)
    return {
        "agent": job.agent,
        "mode": job.mode,
        "budget": job.budget,
        "task": task.name,
        "task_key": task.key(),
        "seed": job.seed,
        "feasible": feasible,
        "objective": round(e.objective, 6) if feasible else None,  # 4 places scored a reference's own arm 0.99998
        "dof": e.dof,
        "composition": e.composition,
        "evaluations": result.evaluations,
        "seconds": round(result.seconds, 3),
        "model": _recorded(job.model) if job.agent in MODEL_AGENTS else None,  # its policy file
        "surrogate": _recorded(job.surrogate),  # its screen's file, or None
        "screen": _screen_of(result.params) if job.agent == "ppo" and job.surrogate is not None else None,
    }


def _screen_of(params: dict[str, Any]) -> list[int]:
    """A screened generalist's (candidates, beam width, rounds), which its results depend on."""
    return [params["candidates"], params["refine_width"], params["refine_rounds"]]


def _named(recorded: str | None) -> str | None:
    """A row's file as :func:`_recorded` names it, for a record of an earlier version too: it wrote a shipped
    file by this machine's absolute path, another as typed. A relative one is read from this folder (where
    ``--combine`` runs, as its studies did) if it is there; else it stays as it is."""
    # os.path's isfile, not Path's: a name too long for the file system is no such file, not an OSError
    if recorded is None or not (Path(recorded).is_absolute() or os.path.isfile(shipped(Path(recorded)))):
        return recorded
    return _recorded(shipped(Path(recorded)))


def _recorded(path: str | Path | None) -> str | None:
    """How a run's row names its policy or screen file: one name however the file was written, on any
    backend (a shipped one by its checkout path, as design.json does: the same on every install and
    checkout, so ``--combine`` compares studies of two machines; another by its absolute path)."""
    from moirs_gym.data import recorded_path

    return None if path is None else recorded_path(Path(path).expanduser())


def agent_names() -> tuple[str, ...]:
    """The designers a study can run: the built-in ones, then any registered in
    :data:`moirs_gym.design_run.AGENTS` in this process (docs/benchmark.md, "How to add your designer")."""
    from moirs_gym.design_run import AGENTS

    return (*AGENT_NAMES, *(a for a in AGENTS if a not in AGENT_NAMES))


def make_jobs(args: argparse.Namespace) -> list[Job]:
    """Validate the agent-mode arguments and expand them into jobs (raises UsageError)."""
    if not args.agents:
        raise UsageError("--agents is required (or --paper)")
    if args.out is None:
        raise UsageError("--out is required")
    agents = limits.comma_items(args.agents, "--agents")
    names = agent_names()
    bad = [a for a in agents if a not in names]
    if bad:  # (an empty item is comma_items' error)
        raise UsageError(f"--agents {args.agents}: unknown {', '.join(bad)}; expected {', '.join(names)}")
    if args.trust_model and args.model is None:  # before the shipped default stands in for --model
        raise UsageError(limits.trust_model_without("--model"))
    if args.model is None and "ppo-ga" in agents and not {"ppo", "ppo-search"} & set(agents):
        from moirs_gym.data import DENSE_POLICY

        args.model = DENSE_POLICY  # as moirs-gym design --agent ppo-ga: the shipped Design-v1 policy
    needs = [a for a in agents if a in ("ppo", "ppo-ga")]
    if needs and args.model is None:
        raise UsageError(f"--agents {','.join(needs)} needs a trained policy: --model PATH")
    if args.model is not None and not set(MODEL_AGENTS) & set(agents):
        raise UsageError(f"--model is for the agents ppo, ppo-search and ppo-ga, not {args.agents}")
    fixed = [a for a in agents if a in FIXED_AGENTS]
    if fixed and args.fixed is None:
        from moirs_gym.data import FIXED_ARMS

        if args.distribution not in FIXED_ARMS:
            raise UsageError(
                f"--agents {','.join(fixed)} needs the result of scripts/fixed_arm.py: --fixed FILE "
                f"(shipped for --distribution {' and '.join(FIXED_ARMS)} only)"
            )
        args.fixed = FIXED_ARMS[args.distribution]  # chosen on this family's training tasks
    if args.fixed is not None and not fixed:
        raise UsageError(f"--fixed is for the agents {' and '.join(FIXED_AGENTS)}, not {args.agents}")
    if args.surrogate is not None:
        if not set(SCREENED_AGENTS) & set(agents):
            raise UsageError(f"--surrogate is for the agents {', '.join(SCREENED_AGENTS)}, not {args.agents}")
        from moirs_gym.agents.surrogate import SurrogateFileError

        try:
            args.surrogate = limits.readable_file(args.surrogate, "--surrogate")
            _surrogate(str(args.surrogate))
        except SurrogateFileError as e:
            raise UsageError(f"--surrogate: {e}") from None
    if args.fixed is not None:
        from moirs_gym.agents.fixed import load_fixed

        args.fixed = limits.readable_file(args.fixed, "--fixed")
        for kind in fixed:
            load_fixed(args.fixed, kind)
    if args.model is not None:
        from moirs_gym.agents.ppo import check_policy

        args.model = limits.readable_file(args.model, "--model")
        try:
            check_policy(args.model, args.trust_model)
        except InputError as e:
            raise UsageError(f"--model: {e}") from None
    budgets = _budgets(args, DEFAULT_BUDGETS)
    seeds = _seeds(args)
    if (args.tasks is None) == (args.distribution is None):
        raise UsageError("give either --tasks DIR_OR_FILES or --distribution NAME")
    if args.tasks is not None:
        if args.split is not None or args.n_tasks is not None:
            raise UsageError("--split and --n-tasks choose tasks of a --distribution, not of --tasks")
        refs = _task_refs(args.tasks)
    else:
        from moirs_gym.distributions import DISTRIBUTIONS, SPLIT_SIZES

        args.split = DEFAULT_SPLIT if args.split is None else args.split
        args.n_tasks = DEFAULT_N_TASKS if args.n_tasks is None else args.n_tasks
        if args.distribution not in DISTRIBUTIONS:
            raise UsageError(
                f"--distribution {limits.shown(args.distribution)}: expected one of {', '.join(DISTRIBUTIONS)}"
            )
        if args.split not in SPLIT_SIZES:
            raise UsageError(f"--split {limits.shown(args.split)}: expected one of {', '.join(SPLIT_SIZES)}")
        if not 1 <= args.n_tasks <= SPLIT_SIZES[args.split]:
            raise UsageError(f"--n-tasks must be in 1..{SPLIT_SIZES[args.split]}, got {args.n_tasks}")
        from moirs_gym.suite import SUITE_FAMILIES, SUITE_SIZES

        held = SUITE_SIZES["test"]
        if args.distribution in SUITE_FAMILIES and args.split == "test" and args.n_tasks > held:
            # Past them no task has a reference, so no row of the table could show the benchmark's score.
            raise UsageError(
                f"--n-tasks {args.n_tasks}: {args.distribution}/test holds {held} tasks, each with a reference "
                f"objective (the benchmark's score); give at most {held}"
            )
        refs = [("dist", args.distribution, args.split, str(i)) for i in range(args.n_tasks)]
    runs_of = {"ppo": 1 + sum(b > 1 for b in budgets), **dict.fromkeys(FIXED_AGENTS, 1)}
    per_ref = sum(runs_of.get(a, len(budgets)) for a in agents)
    if per_ref * len(seeds) * len(refs) > MAX_STUDY_RUNS:
        raise UsageError(f"{per_ref * len(seeds) * len(refs)} runs; a study has at most {MAX_STUDY_RUNS}")
    if args.tasks is not None:  # every task file is checked before the first run
        seen: dict[str, str] = {}
        named: dict[str, str] = {}  # task name -> its file
        for ref in refs:
            where = ref_name(ref)
            try:
                task = load_job_task(ref)
                key = task.key()
            except InputError as e:  # which of the files: a folder's error named only the field
                from moirs_gym.task import TaskError

                if isinstance(e, TaskError) and e.field == "file":  # the file itself: its message names it
                    raise UsageError(f"--tasks: {one_line(e.message)}") from None
                raise UsageError(f"--tasks {where}: {one_line(e)}") from None
            # One cell twice (a file and its case name, a folder and a file in it): its runs counted twice.
            if key in seen:
                again = "given twice" if seen[key] == where else f"the same task as {seen[key]}"
                raise UsageError(f"--tasks {where}: {again}; each task counts once in a study's means")
            # Two cells of one name: the rows group runs by task name, so they counted as one task (and
            # --combine refused the study's own results.json).
            if task.name in named:
                raise UsageError(
                    f"--tasks {where}: another task named {limits.shown(task.name)} than {named[task.name]}; "
                    "a study tells its tasks apart by name: rename one"
                )
            seen[key], named[task.name] = where, where
            # A policy or a screen reads a task through the env's fixed slots, as `moirs-gym design` checks: a
            # task of more TSLs or obstacles was a ValueError traceback in the first such run.
            readers = [a for a in agents if a in MODEL_AGENTS or (args.surrogate is not None and a in SCREENED_AGENTS)]
            if readers:
                from moirs_gym.agents.surrogate import misfit

                why = misfit(task)
                if why:
                    reader = "a policy" if set(readers) & set(MODEL_AGENTS) else "the --surrogate screen"
                    raise UsageError(
                        f"--tasks {where}: {reader} cannot read this task ({why}) for --agents {','.join(readers)}"
                    )
    if args.model is not None:  # and the policy file: one that cannot load fails here, not in a worker
        _policy(str(args.model), args.trust_model)
    model = str(args.model) if args.model is not None else None
    trust = bool(args.trust_model)
    screen = str(args.surrogate) if args.surrogate is not None else None  # SCREENED_AGENTS' jobs only
    jobs = []
    for agent in agents:
        for seed in seeds:
            # A designer that draws nothing (the fixed arms, the policy's unscreened deterministic episode)
            # gives every seed the same design: it runs once, at the first seed.
            again = seed != seeds[0]
            for ref in refs:
                if agent in FIXED_AGENTS:  # task-blind: one run, its budget the number of arms
                    from moirs_gym.agents.fixed import load_fixed

                    k = len(load_fixed(args.fixed, agent))
                    jobs += [] if again else [Job(agent, agent, k, ref, seed, None, False, str(args.fixed))]
                elif agent == "ppo":
                    tag = "" if screen is None else "-screened"
                    modes = [] if again and screen is None else [("zero-shot", 1)]
                    modes += [("best-of-k", b) for b in budgets if b > 1]
                    jobs += [Job(agent, m + tag, b, ref, seed, model, trust, surrogate=screen) for m, b in modes]
                else:
                    sur = screen if agent in SCREENED_AGENTS else None
                    mode = "search" if agent == "ppo-search" else "screened" if sur else agent
                    jobs += [Job(agent, mode, b, ref, seed, model, trust, surrogate=sur) for b in budgets]
    return jobs


def portable(job: Job) -> Job:
    """The job with absolute file paths, which a worker of another folder (a Ray worker) can open."""

    def absolute(path: str | None) -> str | None:
        return None if path is None else str(Path(path).expanduser().resolve())

    ref = ("file", absolute(job.task_ref[1])) if job.task_ref[0] == "file" else job.task_ref
    return replace(
        job, task_ref=ref, model=absolute(job.model), fixed=absolute(job.fixed), surrogate=absolute(job.surrogate)
    )


def run_jobs(jobs: list[Job], n_jobs: int, on_row: Any = None, backend: Any = None) -> list[dict[str, Any]]:
    """Run every job, ``n_jobs`` at a time, on ``backend`` (:mod:`moirs_gym.backends`; default local)
    under a progress bar; rows in job order.

    ``on_row(job, row)`` is called as each run finishes (the journal of :func:`run_agents`).
    """
    from tqdm import tqdm

    from moirs_gym import backends

    backend = backend or backends.get("local")
    rows: list = [None] * len(jobs)
    with tqdm(total=len(jobs), unit="run", desc=PROG, dynamic_ncols=True) as bar, backend.pool(n_jobs) as pool:
        for i, row in pool.as_completed(run_job, jobs if backend.name == "local" else [portable(j) for j in jobs]):
            job = jobs[i]
            if row.get("model") is not None:  # named here, not where a Ray worker read it: one row on any backend
                row = {**row, "model": _recorded(job.model)}
            if row.get("surrogate") is not None:
                row = {**row, "surrogate": _recorded(job.surrogate)}
            rows[i] = row
            if on_row is not None:
                on_row(job, row)
            bar.set_postfix_str(f"{job.agent} {job.mode} B={job.budget}", refresh=False)
            bar.update()
    return rows


def _job_fields(job: Job) -> list:
    """A job as the journal stores it; ``json.dumps`` of it is the job's key."""
    fields = [job.agent, job.mode, job.budget, list(job.task_ref), job.seed, job.model]
    fields += [] if job.fixed is None else [job.fixed]
    return fields if job.surrogate is None else [*fields, {"surrogate": job.surrogate}]


def _job_key(job: Job) -> str:
    return json.dumps(_job_fields(job))


def journal_runs(entries: list[Any]) -> dict[str, dict[str, Any]]:
    """Finished runs of an interrupted study by job, from the entries of its journal (``JOURNAL`` in its --out,
    read by :func:`moirs_gym.files.read_journal_lines`, which drops a torn last line)."""
    done: dict[str, dict[str, Any]] = {}
    for entry in entries:
        try:
            done[json.dumps(entry["job"])] = entry["row"]
        except (KeyError, TypeError):
            continue
    return done


def table_row(run: dict[str, Any]) -> tuple[str, int]:
    """The row of the table a run counts in: its designer's label and its budget."""
    mode = run["mode"]
    return (f"{run['agent']} screened" if mode == "screened" else MODE_LABELS.get(mode, run["agent"])), run["budget"]


def summarize(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (agent label, budget): runs, success rate, mean objective (feasible), mean DoF, evaluations, seconds.

    With 95 % bootstrap intervals over tasks (:mod:`moirs_gym.stats`) of the success rate and, where
    the tasks have reference objectives (Design-v1), of the mean score; with 3 or more seeds also the
    interquartile mean of the scores over seeds x tasks with a stratified bootstrap interval.
    """
    from moirs_gym.stats import iqm_ci, mean_ci

    groups: dict[tuple[str, int], list[dict]] = {}
    for r in rows:
        groups.setdefault(table_row(r), []).append(r)
    out = []
    for (label, budget), rs in groups.items():
        feasible = [r["objective"] for r in rs if r["feasible"]]
        tasks = sorted({r["task"] for r in rs})
        by_task = {t: [r for r in rs if r["task"] == t] for t in tasks}
        success = mean_ci([np.mean([r["feasible"] for r in by_task[t]]) for t in tasks])
        row = {
            "agent": label,
            "budget": budget,
            "runs": len(rs),
            "success_rate": len(feasible) / len(rs),
            "success_low": success.low,
            "success_high": success.high,
            "mean_objective": sum(feasible) / len(feasible) if feasible else None,
            "mean_dof": sum(r["dof"] for r in rs) / len(rs),
            "evaluations": sum(r["evaluations"] for r in rs) / len(rs),
            "seconds": _mean_or_none([r["seconds"] for r in rs]),
        }
        if all(r.get("score") is not None for r in rs):
            score = mean_ci([np.mean([r["score"] for r in by_task[t]]) for t in tasks])
            row.update(score=score.value, score_low=score.low, score_high=score.high)
            seeds = sorted({r["seed"] for r in rs})
            cells = {(r["seed"], r["task"]): r["score"] for r in rs}
            if len(seeds) >= 3 and len(cells) == len(seeds) * len(tasks):
                matrix = np.array([[cells[(sd, t)] for t in tasks] for sd in seeds])
                e = iqm_ci(matrix)
                row.update(iqm=e.value, iqm_low=e.low, iqm_high=e.high)
        out.append(row)
    return out


def _mean_or_none(values: list) -> float | None:
    """The mean of the values that were measured (runs imported from elsewhere may lack a wall time)."""
    known = [v for v in values if v is not None]
    return sum(known) / len(known) if known else None


# results.json's places per summary figure (the rest: 4). The Markdown table formats the unrounded figures:
# rounded twice, to 4 places and then to 3, 0.05152 read 0.051.
SUMMARY_PLACES = {"mean_dof": 3, "evaluations": 2, "seconds": 3}


def rounded(summary: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The summary as results.json records it: each float to its :data:`SUMMARY_PLACES`."""
    return [
        {k: round(v, SUMMARY_PLACES.get(k, 4)) if isinstance(v, float) else v for k, v in row.items()}
        for row in summary
    ]


def _csv_text(rows: list[dict], columns: Sequence[str]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: "" if r.get(k) is None else r[k] for k in columns})
    return buf.getvalue()


def markdown_table(summary: list[dict[str, Any]]) -> str:
    """The summary as a Markdown table; the score columns only when the tasks have references."""
    scored = any("score" in s for s in summary)
    iqm = any("iqm" in s for s in summary)
    head = "| agent | budget | runs |"
    head += " mean score [95 % CI] |" if scored else ""
    head += " IQM score over seeds [95 % CI] |" if iqm else ""
    head += " success rate [95 % CI] | mean objective (feasible) [Nm] | mean DoF | evaluations | wall time [s] |"
    lines = [head, "|---|---:|---:|" + "---:|" * (scored + iqm) + "---:|---:|---:|---:|---:|"]
    for s in summary:
        obj = "—" if s["mean_objective"] is None else f"{s['mean_objective']:.3f}"
        cells = f"| {s['agent']} | {s['budget']} | {s['runs']} |"
        if scored:
            cells += f" {s['score']:.3f} [{s['score_low']:.3f}, {s['score_high']:.3f}] |" if "score" in s else " — |"
        if iqm:
            cells += f" {s['iqm']:.3f} [{s['iqm_low']:.3f}, {s['iqm_high']:.3f}] |" if "iqm" in s else " — |"
        cells += (
            f" {100 * s['success_rate']:.1f} % [{100 * s.get('success_low', s['success_rate']):.1f}, "
            f"{100 * s.get('success_high', s['success_rate']):.1f}] | {obj} | {s['mean_dof']:.2f} | "
            f"{s['evaluations']:.1f} | {'—' if s['seconds'] is None else format(s['seconds'], '.2f')} |"
        )
        lines.append(cells)
    return "\n".join(lines) + "\n"


def plot_success(summary: list[dict[str, Any]], path: Path, title: str) -> None:
    """Mean score (where the tasks have references, else the success rate) against the mean evaluations
    used, log x, one line per agent with its 95 % interval as a band (PPO's two modes as one line)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scored = all("score" in s for s in summary)
    key = "score" if scored else "success_rate"
    lo, hi = ("score_low", "score_high") if scored else ("success_low", "success_high")
    lines: dict[str, list[tuple[float, float, float, float]]] = {}
    for s in summary:
        name = "ppo (generalist)" if s["agent"].startswith("ppo ") else s["agent"]
        point = (max(s["evaluations"], 1.0), s[key], s.get(lo, s[key]), s.get(hi, s[key]))
        lines.setdefault(name, []).append(point)
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    try:
        for name, pts in sorted(lines.items()):
            pts.sort()
            x = [p[0] for p in pts]
            (line,) = ax.plot(x, [p[1] for p in pts], "-o", ms=4, label=name)
            ax.fill_between(x, [p[2] for p in pts], [p[3] for p in pts], color=line.get_color(), alpha=0.15, lw=0)
        ax.set_xscale("log")
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("evaluations used (one episode / one fitness call each)")
        ax.set_ylabel("mean score (1 = reference objective)" if scored else "success rate (feasible designs)")
        ax.set_title(title + " (bands: 95 % bootstrap CI over tasks)", fontsize=9)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
    finally:
        plt.close(fig)
    write_atomic(path, buf.getvalue())


def scored(rows: list[dict]) -> list[dict]:
    """The rows with ``reference_objective`` and ``score`` (None where the task has no reference)."""
    from moirs_gym.references import REFERENCE_FILE, ReferenceLibraryError, load_references, score

    try:
        refs = load_references() if REFERENCE_FILE.is_file() else {}  # by task key: the content, not the name
    except ReferenceLibraryError as e:  # another library's best objectives: no scores, rather than wrong ones
        print(f"{PROG}: no scores: {e}", file=sys.stderr)
        refs = {}
    out = []
    for r in rows:
        ref = refs.get(r.get("task_key"))
        out.append(
            {
                **r,
                "reference_objective": None if ref is None else ref.objective,
                "score": None if ref is None else score(r["feasible"], r["objective"], ref.objective),
            }
        )
    return out


def write_results(
    rows: list[dict],
    args: argparse.Namespace,
    out: Path,
    seconds: float,
    sources: list[str] | None = None,
    reused: int = 0,
) -> list[dict]:
    """The result files (:data:`RESULT_FILES`) in ``out``; ``sources``: the commands of combined runs;
    ``reused``: the runs a resumed study took from its journal (not in ``seconds``).

    Every run on a task with a reference objective is scored against the current reference file
    here, not when it ran, so combined studies and improved references give one consistent table.
    """
    rows = scored(rows)
    summary = summarize(rows)
    command = typed_command(TOOL, ENTRY_POINT, getattr(args, "argv", None))
    write_atomic(out / "results.csv", _csv_text(rows, RUN_COLUMNS))
    record = {"command": command, "seconds": round(seconds, 1), "summary": rounded(summary), "runs": rows}
    record["moirs_gym"] = __version__  # the version that wrote the study, and its code (one version, many commits)
    record["code"] = code_digest(__file__)
    if sources is not None:
        record["combined"] = sources
    write_atomic(out / "results.json", json.dumps(record, indent=1) + "\n")
    took = f"{seconds:.0f} s" + (f", {reused} of its runs reused from the interrupted study" if reused else "")
    took = f"{seconds:.0f} s, its sources' times summed" if sources else took
    header = f"# Designer comparison\n\n`{command}` ({took})\n\n" if command else "# Designer comparison\n\n"
    if sources:
        header += "Runs of:\n\n" + "".join(f"- `{c}`\n" for c in sources) + "\n"
    write_atomic(out / "results.md", header + markdown_table(summary))
    if args.distribution:
        source = f"{args.distribution}/{args.split} x {args.n_tasks}"
    else:
        source = f"{len({r['task'] for r in rows})} tasks"
    measure = "mean score" if all("score" in row for row in summary) else "success rate"
    plot_success(summary, out / "success.png", f"{measure} against evaluations: {source}")
    return summary


# The fields of a results.json run that --combine reads, with their types (None allowed for the last two):
# an edited or damaged record was a KeyError or TypeError traceback in the middle of the merge.
RUN_FIELDS = {"agent": str, "mode": str, "task": str, "budget": int, "seed": int, "dof": int, "evaluations": int,
              "feasible": bool, "objective": (int, float, type(None)), "seconds": (int, float, type(None))}  # fmt: skip


def _check_runs(runs: Any, folder: Path) -> None:
    """``runs`` (a results.json's) is a list of runs holding :data:`RUN_FIELDS` (raises UsageError)."""
    if not isinstance(runs, list):
        raise UsageError(f"--combine {folder}: results.json's runs is not a list, got {limits.shown(runs)}")
    for i, r in enumerate(runs):
        if not isinstance(r, dict):
            raise UsageError(f"--combine {folder}: results.json's runs[{i}] is not a run, got {limits.shown(r)}")
        for name, kind in RUN_FIELDS.items():
            value = r.get(name)
            counted = kind is bool or not isinstance(value, bool)  # True is an int to isinstance
            if name not in r or not (isinstance(value, kind) and counted):
                got = f"got {limits.shown(value)}" if name in r else "missing"
                raise UsageError(f"--combine {folder}: results.json's runs[{i}].{name}: {got}")
        score = r.get("score")  # only Design-v1's tasks have one
        if score is not None and (isinstance(score, bool) or not isinstance(score, int | float)):
            raise UsageError(f"--combine {folder}: results.json's runs[{i}].score: got {limits.shown(score)}")


def combine_runs(dirs: Sequence[Path], seeds_are_policies: bool = False) -> tuple[list[dict], list[str], float]:
    """The runs, commands and summed seconds of earlier result folders; a run in two of them is an error.

    One designer's runs come from one policy, or with ``seeds_are_policies`` from one policy per seed
    (a study of training seeds: policy s evaluated at seed s, so a row over seeds is over training seeds).
    """
    rows: list[dict] = []
    sources: list[str] = []
    seconds = 0.0
    seen: dict[tuple, Path] = {}
    models: dict[Any, dict] = {}  # (agent, mode) -> policy file -> the first folder with it
    screens: dict[Any, dict] = {}  # (agent, mode) -> surrogate file -> the first folder with it
    settings: dict[Any, dict] = {}  # screened ppo mode -> its setting -> the first folder with it
    for d in dirs:
        path = d / "results.json"
        try:
            record = json.loads(path.read_text())
            runs = record["runs"]
        except FileNotFoundError:
            raise UsageError(f"--combine {d}: no results.json in it") from None
        except (ValueError, KeyError, TypeError) as e:
            raise UsageError(f"--combine {d}: results.json is not an evaluate.py record ({e})") from None
        _check_runs(runs, d)
        for r in runs:
            key = (r["agent"], r["mode"], r["budget"], r["task"], r["seed"])
            if key in seen:
                raise UsageError(f"--combine {d}: run {key} is also in {seen[key]}")
            seen[key] = d
            # One table compares one policy per designer (older records do not say theirs, and some gave
            # every row of a study the --model of its ppo agents).
            if "model" in r and r["agent"] in MODEL_AGENTS:
                group = (r["agent"], r["mode"], r["seed"]) if seeds_are_policies else (r["agent"], r["mode"])
                other = _second(models, group, _named(r["model"]), d)
                if other:
                    (first, there), second = other
                    what = f"{r['agent']} {r['mode']}" + (f" seed {r['seed']}" if seeds_are_policies else "")
                    hint = "" if seeds_are_policies else " (--seeds-are-policies: one policy per seed)"
                    raise UsageError(
                        f"--combine {d}: {what} ran with policy {second} here and {first} in {there}: one table "
                        f"compares one policy per designer{hint}"
                    )
            # and one screen per screened designer (records before it was recorded do not say theirs)
            if r.get("surrogate") is not None:
                other = _second(screens, (r["agent"], r["mode"]), _named(r["surrogate"]), d)
                if other:
                    (first, there), second = other
                    raise UsageError(
                        f"--combine {d}: {r['agent']} {r['mode']} was screened by {second} here and by {first} in "
                        f"{there}: one table compares one screen per designer"
                    )
            # and one setting of the screened generalist (records before it was recorded ran EARLIER_SCREEN)
            if r["agent"] == "ppo" and r["mode"].endswith("-screened"):
                other = _second(settings, r["mode"], _setting(r.get("screen")), d)
                if other:
                    (first, there), second = other
                    raise UsageError(
                        f"--combine {d}: ppo {r['mode']} ran with {second} here and {first} in {there}: one table "
                        "compares one setting per designer"
                    )
        rows += runs
        sources.append(record.get("command") or str(d))
        seconds += float(record.get("seconds") or 0.0)
    _check_same_tasks(rows, seen)
    return rows, sources, seconds


def _second(groups: dict[Any, dict], group: Any, value: str, folder: Path) -> tuple[tuple[str, Path], str] | None:
    """Note that ``folder``'s runs of ``group`` ran with ``value`` (a policy file, a screen, a setting); once
    the group has two values (one table compares one of each per designer): the first with its folder, and
    the second."""
    used = groups.setdefault(group, {})
    used.setdefault(value, folder)
    if len(used) < 2:
        return None
    (first, there), (second, _) = list(used.items())[:2]
    return (first, there), second


def _setting(screen: Sequence[int] | None) -> str:
    """A screened ppo run's setting (a row's ``screen``), in words; None: a record from before it was
    recorded, which ran the earlier one."""
    from moirs_gym.agents.ppo import EARLIER_SCREEN

    candidates, width, rounds = screen or EARLIER_SCREEN
    return f"{candidates} samples and a beam of {width} x {rounds}"


def _check_same_tasks(rows: list[dict], folder: dict[tuple, Path]) -> None:
    """Refuse rows over different tasks: each row's figures are means over its own tasks, so side by
    side they would compare designers on different cells. (Studies of other tasks of one set may be
    merged, as long as every row ends up on all of them.)"""
    tasks: dict[tuple[str, int], set[str]] = {}
    where: dict[tuple[str, int], Path] = {}
    for r in rows:
        row = table_row(r)
        tasks.setdefault(row, set()).add(r.get("task_key") or r["task"])  # two cells may share a name
        where.setdefault(row, folder[(r["agent"], r["mode"], r["budget"], r["task"], r["seed"])])
    if not tasks:
        return
    (first, ours), *rest = tasks.items()
    for row, theirs in rest:
        if theirs != ours:
            missing = sorted(ours - theirs) or sorted(theirs - ours)
            named = {r.get("task_key") or r["task"]: r["task"] for r in rows}[missing[0]]
            raise UsageError(
                f"--combine: rows over different tasks: {first[0]} at {first[1]} ({where[first]}) ran on {len(ours)} "
                f"tasks, {row[0]} at {row[1]} ({where[row]}) on {len(theirs)} (e.g. {named} is in only one, or "
                "another cell of that name is in the other); one table compares designers on the same tasks"
            )


def run_combine(args: argparse.Namespace) -> int:
    """``--combine``: merge earlier studies' runs into one results folder at ``--out``; return the exit status."""
    if args.out is None:
        raise UsageError("--out is required")
    _refuse_options(args, "--combine (it merges earlier runs)", (*AGENT_MODE_OPTIONS, "budget", "seeds", "backend"))
    rows, sources, seconds = combine_runs(args.combine, args.seeds_are_policies)
    with claim_output(args.out, TOOL, overwrite=args.overwrite) as claim, claim.staged() as stage:
        summary = write_results(rows, args, stage, seconds, sources)
    print(markdown_table(summary), end="")
    print(f"results in {args.out}")
    return 0


def _check_one_study(done: dict[str, dict], wanted: set[str], journal: Path) -> None:
    """Refuse journalled runs of another study (another command was interrupted in this folder):
    finishing this study would drop them with the journal."""
    other = [k for k in done if k not in wanted]
    if other:
        example = json.loads(other[0])
        raise UsageError(
            f"--out {journal.parent} holds {len(other)} finished run{'s' * (len(other) != 1)} of another, "
            f"interrupted study (e.g. agent {example[0]}, budget {example[2]}, seed {example[4]}): rerun that "
            "study's command to finish it, give another --out, or pass --overwrite to replace it"
        )


def _check_tasks_unchanged(done: dict[str, dict[str, Any]], jobs: list[Job], journal: Path) -> None:
    """Refuse to resume a study whose task files changed since its finished runs: its table would mix
    runs on the old and the new cell under one name. (A distribution's tasks are fixed by their index.)"""
    keys: dict[str, str] = {}
    for job in jobs:
        row = done.get(_job_key(job))
        if row is None or job.task_ref[0] != "file":
            continue
        path = job.task_ref[1]
        if path not in keys:
            keys[path] = load_job_task(job.task_ref).key()
        if row.get("task_key") != keys[path]:
            raise UsageError(
                f"--tasks {path}: the task changed since {journal} recorded runs on it (task key "
                f"{row.get('task_key')}, now {keys[path]}): give another --out, or pass --overwrite to start again"
            )


def _check_settings_unchanged(done: dict[str, dict[str, Any]], jobs: list[Job], journal: Path) -> None:
    """Refuse to resume a study whose screened generalist's journalled runs had other settings (an earlier
    version's): its table would mix runs of two settings under one designer."""
    from moirs_gym.agents.ppo import screen_settings

    for job in jobs:
        row = done.get(_job_key(job))
        if row is None or job.agent != "ppo" or job.surrogate is None:
            continue
        samples = 1 if job.mode.startswith("zero-shot") else job.budget
        then, now = _setting(row.get("screen")), _setting(screen_settings(samples))
        if then != now:
            raise UsageError(
                f"--out {journal.parent}: its ppo {job.mode} runs used {then}, this version {now}: give another "
                "--out, or pass --overwrite to start again"
            )


def _job_files(job: Job) -> list[str]:
    """The files a job's designer reads besides its task: its policy, its screen, its fixed arms."""
    return [str(f) for f in (job.model, job.surrogate, job.fixed) if f is not None]


def _digests(jobs: list[Job]) -> dict[str, str]:
    """The sha256 of each file the study's designers read (:func:`_job_files`), by its path."""
    import hashlib

    files = {f for job in jobs for f in _job_files(job)}
    return {f: hashlib.sha256(Path(f).expanduser().read_bytes()).hexdigest() for f in sorted(files)}


def _check_files_unchanged(entries: list[Any], digests: dict[str, str], journal: Path) -> None:
    """Refuse to resume a study whose policy, screen or fixed-arm file was replaced since its finished runs (a
    policy retrained into the same path): its table would mix two policies' runs under one name. ``entries``:
    the journal's. Journals of earlier versions, which did not record the files, are resumed as before."""
    for entry in entries:
        recorded = entry.get("files") if isinstance(entry, dict) else None
        if not isinstance(recorded, dict):
            continue
        for path, digest in recorded.items():
            if path in digests and digests[path] != digest:
                raise UsageError(
                    f"{path}: the file changed since {journal} recorded runs made with it: give another --out, "
                    "or pass --overwrite to start again"
                )


def _check_code_unchanged(entries: list[Any], journal: Path) -> None:
    """Refuse to resume a study whose finished runs were made by other moirs-gym code (upgraded or edited
    since): its table would mix two versions' runs. Journals of earlier versions, which did not record
    the code, are resumed as before."""
    now = code_digest(__file__)
    other = [e for e in entries if isinstance(e, dict) and e.get("code", now) != now]
    if other:
        n = len(other)
        raise UsageError(
            f"--out {journal.parent}: {n} of its finished runs {'was' if n == 1 else 'were'} made by other "
            f"moirs-gym code (version {other[0].get('moirs_gym')}, code {other[0]['code']}; this is "
            f"{__version__}, code {now}): give another --out, or pass --overwrite to start again"
        )


def run_agents(args: argparse.Namespace) -> int:
    """Run the study; every finished run is journalled in --out, so a rerun after a crash skips it."""
    from moirs_gym import backends

    jobs = make_jobs(args)
    backend = backends.get(args.backend)
    if args.jobs is None:
        args.jobs = backend.cpus() if backend.name == "ray" else 1
    backend.check_workers(args.jobs, "--jobs", args.force_workers)
    from moirs_gym.design_run import registered_here

    replaced = sorted(a for a in {j.agent for j in jobs} if a in AGENT_NAMES and registered_here(a))
    if replaced:  # its rows would carry the built-in's name, as the board's own rows of that designer do
        raise UsageError(
            f"--agents {','.join(replaced)}: design_run.AGENTS holds another designer under that built-in name in "
            "this process; register yours under a name of its own"
        )
    mine = sorted({j.agent for j in jobs} - set(AGENT_NAMES))
    if mine and (args.jobs > 1 or backend.name != "local"):  # other processes do not know the registration
        raise UsageError(f"--agents {','.join(mine)}: registered in this process only, so run it with --jobs 1")
    start = time.perf_counter()
    resume = (args.out.expanduser() / JOURNAL).is_file()  # an interrupted study: the same command resumes it
    with claim_output(
        args.out, TOOL, overwrite=args.overwrite, resume=resume, staged=False, owns=(*RESULT_FILES, JOURNAL)
    ) as claim:
        journal = claim.path / JOURNAL
        entries = read_journal_lines(journal)  # read once, for the runs and the files they were made with
        done = journal_runs(entries)
        _check_one_study(done, {_job_key(j) for j in jobs}, journal)
        _check_code_unchanged(entries, journal)
        _check_tasks_unchanged(done, jobs, journal)
        _check_settings_unchanged(done, jobs, journal)
        digests = _digests(jobs)
        _check_files_unchanged(entries, digests, journal)
        todo = [j for j in jobs if _job_key(j) not in done]
        if len(todo) < len(jobs):
            reused = len(jobs) - len(todo)
            print(f"{PROG}: reusing {reused} finished run{'s' * (reused != 1)} from {journal}", file=sys.stderr)
        code = {"moirs_gym": __version__, "code": code_digest(__file__)}
        with append_lines(journal) as write:

            def record(job: Job, row: dict[str, Any]) -> None:
                files = {f: digests[f] for f in _job_files(job)}
                entry = {"job": _job_fields(job), "row": row, **({"files": files} if files else {}), **code}
                write(json.dumps(entry))
                done[_job_key(job)] = row

            run_jobs(todo, args.jobs, on_row=record, backend=backend)
        rows = [done[_job_key(j)] for j in jobs]
        claim.check_unchanged(RESULT_FILES, kept=journal)  # a file the user put there meanwhile is theirs
        summary = write_results(rows, args, claim.path, time.perf_counter() - start, reused=len(jobs) - len(todo))
        args.written = True  # the study is complete: a Ctrl-C from now on has nothing left to finish
        journal.unlink()
    print(markdown_table(summary), end="")
    print(f"results in {args.out}")
    return 0


def run_paper(args: argparse.Namespace) -> int:
    """``--paper``: the paper reproduction (:mod:`moirs_gym.paper`)."""
    from moirs_gym import paper

    _refuse_options(args, "--paper", (*AGENT_MODE_OPTIONS, "combine", "backend"))
    if args.out is None:
        raise UsageError("--paper needs --out DIR")
    # One GA run per case: a list of budgets or seeds would be a study, which --paper is not.
    budgets = _budgets(args, str(paper.PAPER_BUDGET))
    if len(budgets) > 1:
        raise UsageError(f"--paper runs one budget per case: got --budget {args.budget}")
    seeds = _seeds(args)
    if len(seeds) > 1:
        raise UsageError(f"--paper runs one seed: got --seeds {args.seeds}")
    args.budget, args.seeds = budgets[0], seeds[0]
    if args.jobs is None:
        args.jobs = min(paper.PAPER_WORKERS, os.cpu_count() or 1)
    limits.check_workers(args.jobs, "--jobs", args.force_workers)
    return paper.main(args)


def _body(args: argparse.Namespace) -> int:
    if args.update_docs and not args.paper:
        raise UsageError("--update-docs goes with --paper (it writes the paper section of the docs)")
    if args.seeds_are_policies and not args.combine:
        raise UsageError("--seeds-are-policies goes with --combine")
    if args.paper:
        return run_paper(args)
    if args.combine:
        return run_combine(args)
    return run_agents(args)


def main(argv: list[str] | None = None) -> int:
    """Run evaluate.py; bad input (any InputError or OSError about a path) is one error line and exit 2."""
    args = limits.parse_argv(build_parser(), argv)
    # what results.json records as the command (a path as its text, as parse_argv reads it)
    args.argv = None if argv is None else limits.argv_text(argv)
    # --overwrite again would remove the finished runs' journal and start the study afresh
    again = "rerun it without --overwrite" if args.overwrite and not args.paper else "rerun the same command"
    line = f"{PROG}: interrupted; {again} to finish (finished runs are kept)"
    written = f"{PROG}: interrupted once the study was complete; {args.out} holds all its results"
    args.written = False
    return run_main(PROG, lambda: _body(args), interrupted_line=lambda: written if args.written else line)


if __name__ == "__main__":
    sys.exit(main())
