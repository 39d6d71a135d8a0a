"""A design run: run a designer on a task, then write its outputs atomically (``moirs-gym design``).

A designer is an :class:`Agent`: a callable returning :class:`moirs_gym.agents.common.DesignResult`, plus the
CLI options it accepts. :data:`AGENTS` is the registry (``ga``, ``random``, ``tpe``, ``ppo``, ``ppo-search``,
``ppo-ga``).
:func:`finish_run` writes the output folder, claimed before the run (:func:`moirs_gym.outdir.claim_output`),
through its staging folder renamed into place at the end, so an interrupted run leaves the complete
folder or none (and the manifest ``.moirs-gym.json`` that lets ``--overwrite`` replace it later):

- ``design.json``: the JSON of ``moirs-gym evaluate --json`` of the returned design, plus a ``run``
  object (agent, budget, seed, evaluations, seconds, ``workers``: the evaluator processes used at most
  at a time, with several runs the runs side by side, ``workers_requested``: ``--workers`` as given,
  parameters (a file by :func:`moirs_gym.data.recorded_path`), feasible, the moirs_gym version; with
  several runs the budget and evaluations of all of them, and ``params.runs``: each run's seed, budget,
  best design and objective), the ``front`` (the best design per DoF, see :class:`FrontEntry`) and the
  ``verification`` (status, --prefer, every design whose path was checked);
- ``robot/``: the ROS package of its URDF (package ``moirs_robot``);
- ``history.csv``: one row per generation (or block of evaluations), :data:`moirs_gym.agents.common.HISTORY_COLUMNS`
  (with :func:`run_runs`' several runs, each run's rows, its ``seed`` first);
- ``pareto.csv`` and ``pareto.png``: the front of DoF against objective, one row (point) per DoF;
- ``convergence.png``: best objective and DoF per generation (the paper's Fig. 8(a));
- ``render.png``: the design in the cell, drawn at its solution of every TSL, the TSLs marked;
- with verification, the files of :func:`moirs_gym.report.write_verification` for the returned design.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import multiprocessing as mp
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from moirs_gym import __version__
from moirs_gym.agents.common import (
    HISTORY_COLUMNS,
    RANKED,
    Designer,
    DesignResult,
    Progress,
    fitness,
    merge_results,
    spending,
)
from moirs_gym.design import Design
from moirs_gym.errors import InputError
from moirs_gym.evaluator import tally
from moirs_gym.files import code_digest, json_text, write_atomic
from moirs_gym.library import load_library
from moirs_gym.limits import shown
from moirs_gym.outdir import OutputClaim
from moirs_gym.task import Task, as_task
from moirs_gym.workers import AUTO

if TYPE_CHECKING:
    from moirs_gym.evaluator import Evaluation
    from moirs_gym.planning import PlanResult

ROS_PACKAGE = "moirs_robot"
DEFAULT_BUDGET = 3000
# `moirs-gym design --agent ga` screens with the shipped surrogate by default (when the task fits its
# layout), on this share of the children: one run lands within 1.2x of the longer runs' best about
# twice as often on each task family measured, cells unlike the surrogate's own included, and never
# without a feasible arm where every child screened did twice (docs/results.md "A screen by
# default"). --surrogate none runs the plain GA.
DESIGN_SCREEN_SHARE = 0.5


class AgentError(InputError):
    """A bad designer name, option or budget."""


@dataclass(frozen=True)
class Agent:
    """A registered designer: ``run`` is an :class:`moirs_gym.agents.common.Designer`.

    ``options`` names the optional CLI parameters it takes (e.g. ``population``); ``check(options)``
    raises :class:`AgentError` for values it cannot run with, before any work.
    """

    name: str
    run: Designer
    options: frozenset[str]
    check: Callable[[dict], None] | None = None


def _ga(task: Task, **kw: Any) -> DesignResult:
    from moirs_gym.agents.ga import run_ga

    return run_ga(task, **kw)


def _random(task: Task, **kw: Any) -> DesignResult:
    from moirs_gym.agents.random_search import run_random

    return run_random(task, **kw)


def _tpe(task: Task, **kw: Any) -> DesignResult:
    from moirs_gym.agents.tpe import run_tpe

    return run_tpe(task, **kw)


def _ppo(task: Task, **kw: Any) -> DesignResult:
    from moirs_gym.agents.ppo import run_ppo

    return run_ppo(task, **kw)


def _ppo_search(task: Task, **kw: Any) -> DesignResult:
    from moirs_gym.agents.ppo import run_search

    return run_search(task, **kw)


def _ppo_ga(task: Task, **kw: Any) -> DesignResult:
    from moirs_gym.agents.ppo import run_ppo_ga
    from moirs_gym.data import DENSE_POLICY

    return run_ppo_ga(task, **{"model": DENSE_POLICY, **kw})  # the shipped policy unless given one


def _check_ga(options: dict) -> None:
    if options.get("population", 2) < 2:
        raise AgentError(f"agent 'ga': population (--population) must be at least 2, got {options['population']}")


def _needs_model(options: dict) -> None:
    if options.get("model") is None:
        raise AgentError(
            "agent 'ppo' needs a trained policy (--model PATH); a per-task search without one is --agent "
            "ppo-search, and --agent ppo-ga starts from the shipped policy"
        )


AGENTS: dict[str, Agent] = {
    # The paper's GA; with a surrogate (an agents.surrogate file) its children and final climb are screened.
    "ga": Agent("ga", _ga, frozenset({"population", "generations", "surrogate", "screen_share"}), _check_ga),
    "random": Agent("random", _random, frozenset({"population"})),
    "tpe": Agent("tpe", _tpe, frozenset({"population"})),  # Optuna's TPE over the GA's repaired vector
    # The generalist: best of `samples` distinct designs of a policy file (model); trust_model: it may be an SB3 zip.
    "ppo": Agent(
        "ppo", _ppo, frozenset({"model", "trust_model", "samples", "surrogate", "refine_rounds"}), _needs_model
    ),
    # PPO trained on the one task for the budget (optionally warm-started from model): slow (cli --budget help).
    "ppo-search": Agent("ppo-search", _ppo_search, frozenset({"model", "trust_model"})),
    # The GA started from `samples` distinct designs of the policy (the shipped dense one unless `model`), all
    # within one budget; with a surrogate (an agents.surrogate file) its start, children and climb are screened.
    "ppo-ga": Agent(
        "ppo-ga",
        _ppo_ga,
        frozenset({"model", "trust_model", "samples", "population", "generations", "surrogate"}),
        _check_ga,
    ),
}


def run_agent(
    agent: str,
    task: Task,
    budget: int = DEFAULT_BUDGET,
    seed: int = 0,
    workers: int | str = 1,
    progress: Progress | None = None,
    **options: Any,
) -> DesignResult:
    """Run the registered designer ``agent`` on ``task``; options it does not take are an error, and so is a
    result that is not the run asked for (:func:`check_result`)."""
    check_run(agent, budget, workers, **options)
    task = as_task(task)  # a task file or a case name too, as every designer takes
    with tally() as asked, spending() as spent:
        result = AGENTS[agent].run(task, budget=budget, seed=seed, workers=workers, progress=progress, **options)
    check_result(agent, result, task, budget)
    if registered_here(agent):  # someone else's code: did it spend its budget where the budget counts?
        check_spending(agent, result, task, budget, asked[task.key()], len(spent.get(task.key(), ())))
    return result


def check_spending(agent: str, result: DesignResult, task: Task, budget: int, outside: int, archived: int) -> None:
    """Raise :class:`AgentError` for a run that evaluated designs on ``task`` outside an Archive (``outside``
    times, in this thread), or more distinct ones through its Archives (``archived``) than its budget or
    than it reported. Evaluations in processes or threads of its own are not seen."""
    if outside:
        asked = f"{outside} evaluation" + ("s" if outside > 1 else "")
        raise AgentError(
            f"agent {agent!r} asked for {asked} on {task.name!r} outside an Archive (moirs_gym.evaluate, an "
            "Evaluator or an env of its own): its budget counts what goes through agents.common.Archive"
        )
    if archived > budget:
        raise AgentError(
            f"agent {agent!r} evaluated {archived} distinct designs through its Archives, over its budget of {budget}"
        )
    if archived > result.evaluations:
        raise AgentError(
            f"agent {agent!r} reported {result.evaluations} evaluations, but its Archives evaluated {archived} "
            "distinct designs"
        )


def check_result(agent: str, result: Any, task: Task, budget: int) -> None:
    """Raise :class:`AgentError` unless ``result`` is a :class:`DesignResult` of ``task`` within ``budget``: its
    design's own evaluation on that task (a designer registered in :data:`AGENTS` is someone else's code, and
    ``evaluate.py`` and ``design`` record what it returns as the run's design, feasibility and evaluations)."""
    if not isinstance(result, DesignResult):
        raise AgentError(f"agent {agent!r} returned {shown(result)}, not a DesignResult (agents.common.result_from)")
    from moirs_gym.evaluator import Evaluation

    e = result.evaluation
    if not isinstance(result.design, Design) or not isinstance(e, Evaluation):
        raise AgentError(
            f"agent {agent!r} returned a DesignResult of design {shown(result.design)} and evaluation {shown(e)}; "
            "expected a Design and its Evaluation (agents.common.result_from)"
        )
    if result.evaluations > budget:
        raise AgentError(f"agent {agent!r} spent {result.evaluations} evaluations, over its budget of {budget}")
    if e.task_key and e.task_key != task.key():
        raise AgentError(f"agent {agent!r} returned an evaluation on task {e.task!r}, not on {task.name!r}")
    if e.composition != result.design.format():
        raise AgentError(
            f"agent {agent!r} returned the design {result.design.format()} with the evaluation of {e.composition}"
        )
    if task.conventional_only:  # the evaluator evaluates a twisted arm anyway; design would return it as feasible
        ranked = [d for designs in result.ranked_by_dof.values() for d, _ in designs]
        for d in [result.design, *ranked]:
            try:
                d.validate(conventional_only=True)
            except InputError as why:
                raise AgentError(
                    f"agent {agent!r} returned {d.format()}, which {task.name!r} does not allow: {why}"
                ) from None


def unknown_options(agent: str, options: dict) -> list[str]:
    """The options (sorted) that the registered designer ``agent`` does not take."""
    return sorted(set(options) - AGENTS[agent].options)


def check_run(agent: str, budget: int = DEFAULT_BUDGET, workers: int | str = 1, **options: Any) -> None:
    """Raise :class:`AgentError` for a run :func:`run_agent` cannot start (the CLI calls it before any work)."""
    if agent not in AGENTS:
        raise AgentError(f"unknown agent {agent!r}; expected one of {sorted(AGENTS)}")
    a = AGENTS[agent]
    unknown = unknown_options(agent, options)
    if unknown:
        raise AgentError(f"agent {agent!r} takes no option {', '.join(unknown)}")
    if budget < 1:
        raise AgentError(f"budget must be at least 1, got {budget}")
    if workers != AUTO and workers < 1:
        raise AgentError(f"workers must be auto or at least 1, got {workers}")
    if a.check is not None:
        a.check(options)


# Designers whose runs differ by seed, so that --runs N keeps the best of N: not the generalist (`ppo`),
# whose K designs are one run's samples (more of them: --samples).
RESTARTABLE = ("ga", "ppo-ga", "random", "tpe", "ppo-search")
BUILT_IN = dict(AGENTS)  # the designers every process knows; one registered later runs where it was


def registered_here(agent: str) -> bool:
    """Whether ``agent`` is a designer registered in :data:`AGENTS` by this process (docs/benchmark.md, "How
    to add your designer"), a new name or one that replaced a built-in designer: worker processes do not
    know it. Its runs differ by seed."""
    return AGENTS.get(agent) is not BUILT_IN.get(agent)


MAX_RUNS = 100


def check_runs(agent: str, runs: int, seed: int = 0) -> None:
    """Raise :class:`AgentError` for ``runs`` runs of ``agent`` that :func:`run_runs` cannot start."""
    from moirs_gym.limits import SEED_LIMIT, check_seed

    if not 1 <= runs <= MAX_RUNS:
        raise AgentError(f"runs (--runs) must be 1 to {MAX_RUNS}, got {runs}")
    if runs > 1 and agent not in RESTARTABLE and not registered_here(agent):
        raise AgentError(
            f"agent {agent!r} takes no runs ({runs}): its designs are one run's samples (more: --samples); "
            f"runs are for {', '.join(RESTARTABLE)}"
        )
    if seed + runs > SEED_LIMIT:
        check_seed(seed)  # a seed out of range (from Python) is that, not "at most -5 from that seed"
        raise AgentError(
            f"runs (--runs) {runs} from seed (--seed) {seed} would pass the largest seed {SEED_LIMIT - 1}: "
            f"at most {SEED_LIMIT - seed} from that seed"
        )


_RUN_PROGRESS = None  # in a worker of run_runs: the queue its runs' progress goes to (the parent's bar)


def _progress_to(queue: Any) -> None:
    global _RUN_PROGRESS
    _RUN_PROGRESS = queue


def _one_run(job: tuple) -> DesignResult:
    i, agent, task, budget, seed, options = job
    queue = _RUN_PROGRESS
    step = None if queue is None else lambda n, status: queue.put((i, n, status))
    return run_agent(agent, task, budget, seed, 1, step, **options)


def run_runs(
    agent: str,
    task: Task,
    runs: int,
    budget: int = DEFAULT_BUDGET,
    seed: int = 0,
    workers: int | str = AUTO,
    progress: Progress | None = None,
    **options: Any,
) -> DesignResult:
    """``runs`` independent runs of ``agent`` (seeds ``seed``, ``seed + 1``, ...), each at ``budget``, as
    one result (:func:`moirs_gym.agents.common.merge_results`): the best design of them all.

    One GA run lands on one of a cell's far-apart optima, which one depending on its seed
    (docs/results.md "How near one run lands"), so the best of several is nearer the best arm. With
    one run this is :func:`run_agent` (``workers``: its evaluators). With more, each run has one
    evaluator and ``workers`` runs go side by side (auto: :func:`moirs_gym.workers.auto_runs`, or the
    Ray cluster's CPUs) on the backend in use, reporting their progress as they go (local workers).
    The result does not depend on ``workers`` or the backend: every run carries its own seed.
    """
    check_runs(agent, runs, seed)
    if runs == 1:
        return run_agent(agent, task, budget, seed, workers, progress, **options)
    check_run(agent, budget, workers, **options)
    from moirs_gym import backends
    from moirs_gym.workers import auto_runs

    backend = backends.current()
    if workers == AUTO:
        workers = max(1, min(runs, backend.cpus())) if backend.name == "ray" else auto_runs(runs, budget)
    if registered_here(agent):  # the workers would not know it: its runs one after another, here
        workers = 1
    # Absolute paths (a Ray worker may run in another folder), whatever the workers: the same result.params.
    options = {k: str(Path(v).resolve()) if isinstance(v, Path) else v for k, v in options.items()}
    start, lock = time.perf_counter(), threading.Lock()
    results: list[DesignResult | None] = [None] * runs
    counts = [0] * runs  # each run's evaluations so far: the bar shows their sum

    def report(i: int, n: int, status: str, run_status: bool = True) -> None:
        if progress is not None:
            with lock:
                counts[i] = max(counts[i], n)
                progress(sum(counts), f"run {i + 1}/{runs}: {status}" if run_status else status)

    def read(queue: Any) -> None:
        for message in iter(queue.get, None):
            report(*message)

    if min(workers, runs) == 1:  # in this process
        for i in range(runs):
            results[i] = run_agent(agent, task, budget, seed + i, 1, functools.partial(report, i), **options)
        return merge_results(results, time.perf_counter() - start, 1)
    # Side by side: local workers send their runs' progress through a queue, which a thread here reads.
    queue = mp.get_context("spawn").SimpleQueue() if progress is not None and backend.name == "local" else None
    init = (_progress_to, (queue,)) if queue is not None else (None, ())
    reader = threading.Thread(target=read, args=(queue,), daemon=True)
    jobs = [(i, agent, task, budget, seed + i, options) for i in range(runs)]
    with backend.pool(min(workers, runs), *init) as pool:
        if queue is not None:
            reader.start()
        for i, result in pool.as_completed(_one_run, jobs):
            results[i] = result
            finished = [r for r in results if r is not None]
            best = min(finished, key=lambda r: fitness(r.evaluation)).evaluation
            status = f"f={best.objective:.3f}" if best.feasible else "infeasible"
            done = f"{len(finished)}/{runs} runs done, best {best.composition} {status}"
            report(i, result.evaluations, done, run_status=False)
    if queue is not None:  # the workers have ended, their messages sent: the reader ends after them
        queue.put(None)
        reader.join()
    return merge_results(results, time.perf_counter() - start, min(workers, runs))


# The designer settings that are files: design.json names them portably (moirs_gym.data.recorded_path).
FILE_PARAMS = ("model", "surrogate")


def design_json(result: DesignResult, workers: int | str, command: str | None = None) -> dict:
    """The ``evaluate --json`` object of the best design plus the ``run`` object describing the run
    (with the backend the evaluators ran on: the one in use, :func:`moirs_gym.backends.current`).

    Args:
        result: the run's result; its ``workers`` (the processes used) is ``run.workers``.
        workers: the workers asked for (``auto`` or a number), ``run.workers_requested``.
        command: the command that made the run, ``run.command`` (given by the CLI; None: left out).

    ``run.params`` are the result's, its files (:data:`FILE_PARAMS`) named by
    :func:`moirs_gym.data.recorded_path`: a shipped one by its checkout path, not this machine's.
    """
    from moirs_gym.backends import current
    from moirs_gym.data import recorded_path

    params = {k: recorded_path(v) if k in FILE_PARAMS else v for k, v in result.params.items()}
    return {
        **result.evaluation.to_dict(),
        "run": {
            "agent": result.agent,
            "budget": result.budget,
            "seed": result.seed,
            "evaluations": result.evaluations,
            "seconds": round(result.seconds, 3),
            "workers": result.workers,
            "workers_requested": workers,
            "backend": current().name,
            "params": params,
            "feasible": result.feasible,
            "moirs_gym": __version__,
            "code": code_digest(),
            **({} if command is None else {"command": command}),
        },
    }


def write_history(rows: list[dict], path: Path) -> None:
    """history.csv: :data:`HISTORY_COLUMNS`, and the run's ``seed`` first when it holds several runs."""
    columns = (("seed",) if any("seed" in r for r in rows) else ()) + HISTORY_COLUMNS
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(columns))
        w.writeheader()
        for row in rows:
            w.writerow({k: "" if row.get(k) is None else row[k] for k in columns})


def plot_convergence(
    rows: list[dict], path: Path, title: str, seed: int | None = None, returned: float | None = None
) -> None:
    """Best objective (left axis) and the best design's DoF (right axis) per generation, as Fig. 8(a).

    Rows of several runs (a ``seed`` each): one line per run, and the DoF of run ``seed``'s best design
    (the run whose design was returned). ``returned``: the returned design's objective, drawn as a level
    where it is not the search's best (the best had no verified path, or --prefer min-dof chose another)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs: dict = {}
    for r in rows:  # one line per run (its seed) when the rows hold several
        runs.setdefault(r.get("seed"), []).append(r)
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    try:
        feasible = any(r["best_objective"] is not None for r in rows)
        for k, (run_seed, run) in enumerate(runs.items()):
            gens = [r["generation"] for r in run]
            color = f"C{k % 10}" if len(runs) > 1 else "tab:blue" if feasible else "tab:red"
            if feasible:
                y = [float("nan") if r["best_objective"] is None else r["best_objective"] for r in run]
            else:
                y = [r["best_fitness"] for r in run]
            label = f"seed {run_seed}" if len(runs) > 1 else "the search's best"  # one run's rows name no seed
            ax.plot(gens, y, "-o", ms=3, color=color, label=label)
        best = min((r["best_objective"] for r in rows if r["best_objective"] is not None), default=None)
        marked = returned is not None and best is not None and returned > best + 1e-9
        if marked:
            ax.axhline(returned, ls=":", color="k", label=f"returned design ({returned:.3f} Nm)")
        if feasible:
            ax.set_ylabel("objective: sum of rms joint torques [Nm]", color="tab:blue" if len(runs) == 1 else "k")
        else:
            ax.set_ylabel("fitness (no feasible design: penalty)", color="tab:red" if len(runs) == 1 else "k")
        if 1 < len(runs) <= 10 or marked:  # more runs would crowd the plot: the title names the seeds
            ax.legend(fontsize=7, loc="upper right")
        ax.set_xlabel("generation")
        from matplotlib.ticker import MaxNLocator

        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax2 = ax.twinx()
        # With several runs: the DoF of run `seed`'s best design, dashed in its colour.
        seed = seed if seed in runs else next(iter(runs))
        k, best = list(runs).index(seed), runs[seed]
        color, style = ("tab:orange", "-") if len(runs) == 1 else (f"C{k % 10}", "--")
        gens = [r["generation"] for r in best]
        ax2.step(gens, [r["best_dof"] for r in best], style, where="post", color=color)
        label = "DoF of the search's best" + ("" if len(runs) == 1 else f" of seed {seed} (dashed)")
        ax2.set_ylabel(label, color=color)
        rules = load_library().rules
        ax2.set_ylim(rules.dof_min - 0.5, rules.dof_max + 0.5)
        ax2.set_yticks(range(rules.dof_min, rules.dof_max + 1))
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(path)
    finally:
        plt.close(fig)


def _csv_value(value: object) -> object:
    """A front field as a CSV cell: None empty; a list (path_other_solutions) its items space-separated,
    "none" when empty (not the empty cell of a design whose path was not found)."""
    if value is None:
        return ""
    if isinstance(value, list):
        return " ".join(map(str, value)) or "none"
    return value


def write_pareto(front: list[FrontEntry], chosen: FrontEntry | None, path: Path) -> None:
    """pareto.csv: one row per DoF of the front (:data:`PARETO_COLUMNS`), least DoF first."""
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(PARETO_COLUMNS))
        w.writeheader()
        for entry in front:
            row = entry.to_dict(entry is chosen)
            w.writerow({k: _csv_value(row[k]) for k in PARETO_COLUMNS})


def _minor_label(value: float, _position: int | None) -> str:
    """A log axis's minor label at 2, 3 and 5 of each decade only (at every one they crowd: 0.9 by 1)."""
    leading = round(value / 10 ** np.floor(np.log10(value))) if value > 0 else 0
    return f"{value:g}" if leading in (2, 3, 5) else ""


def plot_pareto(
    result: DesignResult, front: list[FrontEntry], chosen: FrontEntry | None, path: Path, title: str
) -> None:
    """pareto.png: the run's feasible designs (objective against DoF), each DoF's best checked one, the front."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=110)
    try:
        jitter = np.random.default_rng(0)  # only spreads the dots sideways; fixed, so the picture repeats
        for n, designs in result.ranked_by_dof.items():
            objectives = [obj for _, obj in designs]
            x = n + jitter.uniform(-0.12, 0.12, len(objectives))
            ax.scatter(x, objectives, s=9, color="0.7", zorder=1)
        if sum(map(len, result.ranked_by_dof.values())) > len(front):  # some grey dot shows beside the marks
            ax.scatter([], [], s=9, color="0.7", label=f"feasible designs (the {RANKED} best of each DoF)")
        marks = {
            None: ("s", "tab:blue", "best of its DoF (path not checked)"),
            True: ("o", "tab:green", "best of its DoF with a verified path"),
            False: ("X", "tab:red", "no path for any checked design of its DoF"),
        }
        for verified, (marker, color, label) in marks.items():
            entries = [f for f in front if (None if f.plan is None else f.plan.success) is verified]
            if entries:
                ax.scatter(
                    [f.dof for f in entries],
                    [f.objective for f in entries],
                    marker=marker,
                    s=60,
                    color=color,
                    edgecolor="k",
                    zorder=3,
                    label=label,
                )
        pareto = [f for f in front if f.pareto]
        if len(pareto) > 1:  # a line
            ax.plot(
                [f.dof for f in pareto], [f.objective for f in pareto], "-", color="tab:green", lw=1.2, zorder=2,
                label="Pareto front: no design of fewer DoF is as light",
            )  # fmt: skip
        if chosen is not None:
            ax.scatter(
                [chosen.dof], [chosen.objective], s=260, facecolor="none", edgecolor="k", lw=1.5, zorder=4,
                label=f"returned: {chosen.design.format()}",
            )  # fmt: skip
        rules = load_library().rules
        for f in front:  # the labels of the most DoF to the left, inside the axes
            right = f.dof < rules.dof_max
            ax.annotate(
                f.design.format(), (f.dof, f.objective), textcoords="offset points", xytext=(6 if right else -6, 4),
                ha="left" if right else "right", fontsize=6,
            )  # fmt: skip
        if not result.ranked_by_dof:
            ax.text(0.5, 0.5, "no feasible design", transform=ax.transAxes, ha="center", va="center")
        ax.set_xlabel("DoF")
        ax.set_xticks(range(rules.dof_min, rules.dof_max + 1))
        ax.set_xlim(rules.dof_min - 0.5, rules.dof_max + 0.9)
        ax.set_ylabel("objective: sum of rms joint torques [Nm]")
        objectives = [obj for designs in result.ranked_by_dof.values() for _, obj in designs]
        # Within a decade a log axis labels few of its ticks, or none: 7.9-8.6 Nm read no number at all.
        if objectives and max(objectives) >= 10 * min(objectives):
            from matplotlib.ticker import FormatStrFormatter, FuncFormatter

            ax.set_yscale("log")
            ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))
            ax.yaxis.set_minor_formatter(FuncFormatter(_minor_label))
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:  # none without a feasible design
            ax.legend(fontsize=7, loc="best")
        fig.tight_layout()
        fig.savefig(path)
    finally:
        plt.close(fig)


def write_outputs(
    result: DesignResult,
    task: Task,
    folder: Path,
    workers: int | str,
    verification: dict,
    front: list[FrontEntry] = (),
    chosen: FrontEntry | None = None,
    command: str | None = None,
) -> None:
    """Write every output file of a run into ``folder`` (a staging folder)."""
    from moirs_gym.render import render_scene, save_png
    from moirs_gym.urdf import write_ros_package

    record = {
        **design_json(result, workers, command),
        "front": [f.to_dict(f is chosen) for f in front],
        "verification": verification,
    }
    (folder / "design.json").write_text(json_text(record, indent=1) + "\n")
    write_ros_package(result.design, folder / "robot", ROS_PACKAGE)
    write_history(result.history, folder / "history.csv")
    write_pareto(front, chosen, folder / "pareto.csv")
    e = result.evaluation
    status = f"f = {e.objective:.3f} Nm" if e.feasible else "infeasible"
    runs = result.params.get("runs", [])
    seeds = f"seeds {runs[0]['seed']}-{runs[-1]['seed']}" if runs else f"seed {result.seed}"
    plot_convergence(
        result.history,
        folder / "convergence.png",
        f"{result.agent} on {task.name} ({seeds}), returned: {e.composition}, {status}",
        result.params.get("design_seed"),
        e.objective if e.feasible else None,
    )
    plot_pareto(
        result,
        front,
        chosen,
        folder / "pareto.png",
        f"{result.agent} on {task.name} ({seeds}): best design per DoF "
        f"(--prefer {verification.get('prefer', DEFAULT_PREFER)})",
    )
    title = f"{e.composition} ({e.dof} DoF) on {task.name}: {status}, at its solution of every TSL"
    save_png(render_scene(result.design, task, [t.q for t in e.tsls], title=title), folder / "render.png")


EXIT_VERIFIED = 0  # a feasible design with a verified path
EXIT_NOT_VERIFIED = 3  # a feasible design, but no path was verified (or --no-verify: not checked)
EXIT_NO_DESIGN = 4  # no feasible design within the budget
DEFAULT_VERIFY_TOP = 10
PREFERENCES = ("objective", "min-dof")  # --prefer: which design of the front a run returns
DEFAULT_PREFER = "objective"
# --prefer min-dof returns the least DoF whose objective is within this factor of the best one's
# (both verified): a lighter-torque arm with more modules wins only when it is clearly lighter.
MIN_DOF_FACTOR = 1.5
PARETO_COLUMNS = (
    "dof",
    "composition",
    "objective",
    "verified",
    "reason",
    "cycle_time",
    "path_max_abs_torque",
    "path_max_torque_ratio",
    "path_within_nominal",
    "path_objective",
    "path_other_solutions",
    "designs_checked",
    "pareto",
    "returned",
)


@dataclass
class FrontEntry:
    """The best design of one DoF: the least objective, or with verification the least one with a path.

    ``plan`` is None when the path was not checked; ``checked`` counts the designs of this DoF whose
    path was checked (the first ones without a path, then this one, or ``top`` failures); ``pareto``:
    no entry of lower DoF has an objective as low (among the verified entries when paths were checked).
    """

    design: Design
    evaluation: Evaluation
    plan: PlanResult | None = None
    checked: int = 0
    pareto: bool = False

    @property
    def dof(self) -> int:
        """The design's degrees of freedom (the front has one entry per DoF)."""
        return self.design.dof

    @property
    def objective(self) -> float:
        """The design's objective: the sum over joints of the rms static torque over the TSLs (Nm)."""
        return float(self.evaluation.objective)

    @property
    def verified(self) -> bool:
        """Whether the design's path was checked and found."""
        return self.plan is not None and self.plan.success

    def to_dict(self, returned: bool) -> dict:
        """The entry as a row of design.json's ``front`` and pareto.csv; ``returned``: the run's chosen design."""
        plan = self.plan
        ok = plan is not None and plan.success
        return {
            "dof": self.dof,
            "composition": self.design.format(),
            "objective": self.objective,
            "verified": None if plan is None else plan.success,
            "reason": None if plan is None else plan.reason,
            "cycle_time": round(plan.duration, 3) if ok else None,
            # Along the timed path (the top level of design.json: the static torques at the TSLs)
            "path_max_abs_torque": max(plan.max_torque) if ok else None,  # Nm, any joint
            "path_max_torque_ratio": plan.max_torque_ratio if ok else None,
            "path_within_nominal": plan.within_nominal if ok else None,
            # The path may join other IK solutions than the evaluator's (0-based TSLs), its objective there.
            "path_objective": plan.path_objective if ok else None,
            "path_other_solutions": plan.other_solutions if ok else None,
            "designs_checked": self.checked,
            "pareto": self.pareto,
            "returned": returned,
        }


@dataclass
class RunOutcome:
    """What a design run wrote: the folder, the result (its design the one returned) and the verdict."""

    path: Path
    result: DesignResult
    status: str  # "verified", "no verified path", "not checked", "no feasible design"
    tried: list[dict]  # every design whose path was checked, in order, with the outcome
    front: list[FrontEntry] = dataclasses.field(default_factory=list)  # the best design per DoF
    chosen: FrontEntry | None = None  # the front's entry returned (None: no feasible design)
    prefer: str = DEFAULT_PREFER
    min_dof_factor: float = MIN_DOF_FACTOR

    @property
    def exit_code(self) -> int:
        """The command's exit status for this verdict: verified, no verified path, or no feasible design."""
        if self.status == "verified":
            return EXIT_VERIFIED
        return EXIT_NO_DESIGN if self.status == "no feasible design" else EXIT_NOT_VERIFIED


def say(message: str) -> None:
    """A progress line on stderr, flushed (stdout may be a report a user pipes on)."""
    print(message, file=sys.stderr, flush=True)


def _evaluation(result: DesignResult, design: Design, task: Task) -> Evaluation:
    from moirs_gym.evaluator import evaluate

    return result.evaluation if design == result.design else evaluate(design, task, seed=result.evaluation.seed)


def verified_front(
    result: DesignResult, task: Task, top: int, say: Callable[[str], None] = say, **verify_kw: Any
) -> tuple[list[FrontEntry], list[dict]]:
    """The front of a feasible run with the paths checked (``verify_kw``: :func:`moirs_gym.planning.verify`'s
    settings); return the entries (by DoF) and every try.

    Least DoF first, each DoF's best distinct feasible designs are checked in order, up to ``top`` of
    them, until one has a path. Fallbacks stop at designs no lighter than a verified design of fewer
    DoF (dominated: neither preference of :func:`choose` can return them), so such a DoF has only its
    best design checked.
    """
    from moirs_gym.planning import verify
    from moirs_gym.report import plan_summary

    tried, front = [], {}
    for n, designs in sorted(result.ranked_by_dof.items()):
        lighter = min((f.objective for f in front.values() if f.verified), default=float("inf"))
        # Fallbacks only while they could still be returned: lighter than every verified design of fewer DoF.
        candidates = designs[:1] + [d for d in designs[1:top] if d[1] < lighter]
        for k, (design, objective) in enumerate(candidates):
            say(
                f"moirs-gym: verifying {design.format()} on {task.name}: planning a path through the TSLs (OMPL), "
                f"{n}-DoF design {k + 1} of at most {len(candidates)} ({objective:.3f} Nm) ..."
            )
            e = _evaluation(result, design, task)
            plan = verify(design, task, e, seed=e.seed, say=say, **verify_kw)
            tried.append(
                {
                    "composition": design.format(),
                    "dof": design.dof,
                    "objective": e.objective,
                    "verified": plan.success,
                    "reason": plan.reason,
                    "cycle_time": round(plan.duration, 3) if plan.success else None,
                }
            )
            say(f"moirs-gym: {plan_summary(plan)}")
            if n not in front or plan.success:
                front[n] = FrontEntry(design, e, plan)
            front[n].checked = k + 1
            if plan.success:
                break
    return [front[n] for n in sorted(front)], tried


def unverified_front(result: DesignResult, task: Task) -> list[FrontEntry]:
    """The front without path checks: the best feasible design of each DoF (by objective)."""
    return [FrontEntry(d[0][0], _evaluation(result, d[0][0], task)) for _, d in sorted(result.ranked_by_dof.items())]


def _check_selection(prefer: str, factor: float) -> None:
    if prefer not in PREFERENCES:
        raise AgentError(f"prefer must be one of {', '.join(PREFERENCES)}, got {prefer!r}")
    if not factor >= 1.0:  # also refuses nan
        raise AgentError(f"min_dof_factor must be at least 1, got {factor!r}")


def choose(front: list[FrontEntry], prefer: str, factor: float = MIN_DOF_FACTOR) -> FrontEntry | None:
    """Mark the Pareto entries of ``front`` and return the preferred one (None when none counts).

    Only verified entries count when any path was checked. ``objective``: the least objective;
    ``min-dof``: the least DoF whose objective is at most ``factor`` × the least objective.
    """
    _check_selection(prefer, factor)
    checked = any(f.plan is not None for f in front)
    counted = [f for f in front if f.verified or not checked]
    lowest = float("inf")
    for f in sorted(counted, key=lambda f: f.dof):
        f.pareto = f.objective < lowest
        lowest = min(lowest, f.objective)
    if not counted:
        return None
    best = min(counted, key=lambda f: f.objective)
    if prefer == "objective":
        return best
    return min((f for f in counted if f.objective <= factor * best.objective), key=lambda f: f.dof)


def finish_run(
    result: DesignResult,
    task: Task,
    claim: OutputClaim,
    verify: bool = True,
    workers: int | str = 1,
    verify_top: int = DEFAULT_VERIFY_TOP,
    prefer: str = DEFAULT_PREFER,
    min_dof_factor: float = MIN_DOF_FACTOR,
    say: Callable[[str], None] = say,
    alternatives: int | None = None,
    command: str | None = None,
) -> RunOutcome:
    """Write a run's outputs into the claimed folder atomically; return what was written.

    The front: the best design of each DoF the run found feasible. ``verify``: check the motion
    (OMPL, :func:`moirs_gym.planning.verify`) of each DoF's best design; when it has no path, of that
    DoF's next-best distinct feasible designs, up to ``verify_top`` per DoF (:func:`verified_front`;
    ``alternatives``: :func:`moirs_gym.planning.verify`'s, None its default). The design returned is
    the front's preferred one (:func:`choose`), among the verified ones
    (the run's best design when none verified). path.json, torques.png, path.png and report.md are
    those of the returned design; design.json, pareto.csv, pareto.png and report.md hold the front
    and every design tried and why each failed, and ``command`` (the CLI's, as typed) how it was made.
    """
    from moirs_gym.planning import DEFAULT_ALTERNATIVES
    from moirs_gym.report import infeasible_markdown, write_verification
    from moirs_gym.urdf import as_chain

    _check_selection(prefer, min_dof_factor)  # before any path is planned
    alternatives = DEFAULT_ALTERNATIVES if alternatives is None else alternatives
    tried, front, chosen = [], [], None
    if result.feasible:
        if verify:
            front, tried = verified_front(result, task, verify_top, say, alternatives=alternatives)
        else:
            front = unverified_front(result, task)
        chosen = choose(front, prefer, min_dof_factor)
    if not result.feasible:
        status = "no feasible design"
    elif not verify:
        status = "not checked"
    else:
        status = "verified" if chosen is not None else "no verified path"
    if chosen is None and front:  # nothing verified: the run's best design, with its first check
        chosen = next(f for f in front if f.dof == result.design.dof)
    if chosen is not None:
        params = result.params
        if "runs" in params:  # several runs: the one the path checks or --prefer returned a design of
            params = {**params, "design_seed": result.found_by.get(chosen.design, params["design_seed"])}
        result = dataclasses.replace(result, design=chosen.design, evaluation=chosen.evaluation, params=params)
    selection = {"prefer": prefer, "min_dof_factor": min_dof_factor}
    made = {**design_json(result, workers, command)["run"], "prefer": prefer if status == "verified" else None}
    with claim.staged() as stage:
        # The paths' planning setting (docs/verification.md, step 2), None when nothing was checked.
        planned = alternatives if verify else None
        verification = {"status": status, **selection, "alternatives": planned, "tried": tried}
        write_outputs(result, task, stage, workers, verification, front, chosen, command)
        if chosen is not None and chosen.plan is not None:
            rows = [f.to_dict(f is chosen) for f in front]
            write_verification(
                as_chain(result.design),
                task,
                chosen.plan,
                chosen.evaluation,
                stage,
                tried=tried,
                front=rows,
                runs=result.params.get("runs"),
                design_seed=result.params.get("design_seed"),
                run=made,
            )
        elif verify and not result.feasible:  # what failed where, in place of the path check
            text = infeasible_markdown(
                result.evaluation, task, result.params.get("runs"), result.params.get("design_seed"), made
            )
            write_atomic(Path(stage) / "report.md", text)
    return RunOutcome(claim.path, result, status, tried, front, chosen, prefer, min_dof_factor)
