"""What every designer shares: the evaluation archive with its budget, the fitness, history rows, results.

A designer (GA, random search, later PPO) is a callable ``agent(task, *, budget, seed, workers,
progress, **params) -> DesignResult``. It spends its budget through an :class:`Archive`, which
evaluates each distinct design once (duplicates are dictionary look-ups and cost nothing) and
refuses to go past the budget, so every designer is compared at the same number of evaluations.
"""

from __future__ import annotations

import gc
import math
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from moirs_gym.design import Design
from moirs_gym.errors import InputError, raise_if_interrupted
from moirs_gym.evaluator import Evaluation, EvaluatorPool, Settings, open_in_thread, untallied
from moirs_gym.library import load_library
from moirs_gym.limits import MAX_BUDGET, MAX_FORCED_WORKERS, MAX_VERIFY_TOP, check_count, check_seed, shown
from moirs_gym.task import Task, as_task
from moirs_gym.workers import AUTO

# Called with (unique evaluations so far, short status text) after each batch; the CLI drives tqdm with it.
Progress = Callable[[int, str], None]


@runtime_checkable
class Designer(Protocol):
    """The one interface of every designer: a task in, a :class:`DesignResult` out.

    It spends at most ``budget`` unique evaluations, all through one :class:`Archive`
    (``with Archive(task, budget, workers, progress=progress) as archive: ... archive.evaluate(designs)``),
    and returns :func:`result_from` of that archive, so every designer is compared on the same count.
    """

    def __call__(
        self, task: Task, *, budget: int, seed: int, workers: int = 1, progress: Progress | None = None, **options: Any
    ) -> DesignResult: ...


def _max_objective() -> float:
    """An upper bound of any feasible objective: every |tau| <= tau_nom, so f <= the largest sum of tau_nom."""
    lib = load_library()
    return float(sum(v.torque_nominal * v.max_count for v in lib.variants.values()))


# Infeasible fitness starts here; a feasible objective can never reach it (see _max_objective).
PENALTY_BASE = 10.0 * math.ceil(_max_objective() / 10.0 + 1.0)


def fitness(e: Evaluation) -> float:
    """Lower is better. Feasible: the objective. Infeasible: PENALTY_BASE plus a graded penalty.

    The penalty grades how far the design is from feasible so a search can climb towards it:
    10 per unreached TSL (reach dominates, as nothing else counts without it), the worst position
    error in units of 5 cm, the worst angle error in units of 15 degrees, the worst penetration of
    the safety margin in centimetres, and 5 per unit of torque ratio over 1.
    """
    if e.feasible:
        return float(e.objective)
    unreached = len(e.tsls) - e.reached
    return float(
        PENALTY_BASE
        + 10.0 * unreached
        + e.worst_position_error / 0.05
        + e.worst_angle_error_deg / 15.0
        + e.worst_penetration / 0.01
        + 5.0 * max(0.0, e.max_torque_ratio - 1.0)
    )


@contextmanager
def gc_paused() -> Iterator[None]:
    """Python's cyclic garbage collector off inside (on again after, if it was on).

    For the loops that build designs by the thousand (the policy's sampling, a beam search's
    neighbourhoods): collections during them promote their short-lived objects, which then trigger full
    collections, each walking every object of the process, torch's and the policy's too (~0.25 s). Paused,
    those objects die unseen: over bench_generalist.py's loop on 60 cells, 6 ms of full collections a
    task against 18 ms. Designs, genes and their tuples hold no cycles: reference counting frees them.
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


RANKED = MAX_VERIFY_TOP  # feasible designs of each DoF a result keeps, ranked by objective (all --verify-top may check)


def run_inputs(task: Task | str, budget: int | None = 1, seed: int = 0, workers: int | str = 1) -> Task:
    """The arguments every designer takes, checked as the CLI checks its flags (an InputError naming the
    argument: a seed of -1 or 1.5, a budget of 2.5, 0 workers); returns the task (a Task, a task file
    or a case name)."""
    if budget is not None:
        check_count(budget, "budget", 1, MAX_BUDGET)
    check_seed(seed)
    if workers != AUTO:
        check_count(workers, "workers", 1, MAX_FORCED_WORKERS)
    return as_task(task)


_SPENDING = threading.local()  # .open: this thread's open ledgers of spending()


def spending() -> AbstractContextManager[dict[str, set[Design]]]:
    """The designs every :class:`Archive` evaluates in this thread while open, by task key: what a run spent,
    however many Archives it opened (runs side by side in threads each see their own)."""
    return open_in_thread(_SPENDING, {})


class Archive:
    """Every evaluation of a run, by design, with the budget of unique evaluations.

    One :class:`EvaluatorPool` is created per archive (i.e. per run) and reused for every batch.
    Batches are evaluated in the order given and the pool keeps that order, so the run does not
    depend on the number of workers.
    """

    def __init__(
        self,
        task: Task,
        budget: int,
        workers: int | str = 1,
        eval_seed: int = 0,
        settings: Settings | None = None,
        progress: Progress | None = None,
    ) -> None:
        check_count(budget, "budget", 1, MAX_BUDGET)
        self.task, self.budget, self.eval_seed = as_task(task), int(budget), check_seed(eval_seed, "eval_seed")
        self.pool = EvaluatorPool(workers, settings, evaluations=self.budget)  # the budget: for workers=auto
        self.progress = progress
        self.evaluations: dict[Design, Evaluation] = {}
        self.order: list[Design] = []  # designs in the order they were first evaluated
        self.start = time.perf_counter()
        self.best: Design | None = None

    @property
    def used(self) -> int:
        """Unique designs evaluated so far (what the budget counts)."""
        return len(self.evaluations)

    @property
    def remaining(self) -> int:
        """Evaluations left in the budget."""
        return self.budget - self.used

    @property
    def seconds(self) -> float:
        """Wall-clock seconds since the archive was opened (the run's time)."""
        return time.perf_counter() - self.start

    def evaluate(self, designs: Sequence[Design | str]) -> list[Evaluation | None]:
        """Evaluations of ``designs`` (Designs or compositions) in order; new designs past the budget get
        None (not evaluated)."""
        if isinstance(designs, str | Design):  # one design would be read as a sequence of characters/genes
            raise InputError(f"designs: expected a sequence of designs, got one: {shown(designs)}")
        cu = self.task.conventional_only
        designs = [Design.parse(d, conventional_only=cu) if isinstance(d, str) else d for d in designs]
        new: list[Design] = []
        seen = set()
        for d in designs:
            if d not in self.evaluations and d not in seen and len(new) < self.remaining:
                new.append(d)
                seen.add(d)
        if new:
            with untallied():  # counted here, against the budget
                evaluated = self.pool.map(new, self.task, self.eval_seed)
            for ledger in getattr(_SPENDING, "open", ()):
                ledger.setdefault(self.task.key(), set()).update(new)
            for d, e in zip(new, evaluated, strict=True):
                self.evaluations[d] = e
                self.order.append(d)
                if self.best is None or fitness(e) < fitness(self.evaluations[self.best]):
                    self.best = d
            if self.progress is not None:
                self.progress(self.used, self.status())
            raise_if_interrupted()  # a Ctrl-C that something swallowed during the evaluations
        return [self.evaluations.get(d) for d in designs]

    def status(self) -> str:
        """The progress line's text: the best design so far and its objective (empty before any)."""
        if self.best is None:
            return ""
        e = self.evaluations[self.best]
        return f"best {e.composition} " + (f"f={e.objective:.3f}" if e.feasible else "infeasible")

    def best_feasible_objective(self) -> float | None:
        """The best design's objective if it is feasible, else None (no feasible design yet)."""
        if self.best is None or not self.evaluations[self.best].feasible:
            return None
        return self.evaluations[self.best].objective

    def close(self, error: bool = False) -> None:
        """Shut the pool down; after an error (e.g. Ctrl-C) terminate it instead of waiting."""
        self.pool.close(terminate=error)

    def __enter__(self) -> Archive:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        self.close(error=exc_type is not None)


HISTORY_COLUMNS = (
    "generation",
    "best_objective",
    "mean_objective",
    "best_dof",
    "feasible_fraction",
    "evaluations",
    "seconds",
    "best_fitness",
    "best_composition",
    "phase",
)


# The columns of a history row that design's history.csv and convergence.png cannot do without.
PLOTTED_COLUMNS = ("generation", "best_objective", "best_dof", "best_fitness")


def history_row(generation: int, archive: Archive, population: Sequence[Evaluation], phase: str) -> dict:
    """One history row: the run's best so far, and the feasible share and mean objective of ``population``."""
    feasible = [e.objective for e in population if e.feasible]
    best = archive.evaluations[archive.best]
    return {
        "generation": generation,
        "best_objective": archive.best_feasible_objective(),
        "mean_objective": sum(feasible) / len(feasible) if feasible else None,
        "best_dof": best.dof,
        "feasible_fraction": len(feasible) / len(population) if population else 0.0,
        "evaluations": archive.used,
        "seconds": round(archive.seconds, 3),
        "best_fitness": fitness(best),
        "best_composition": best.composition,
        "phase": phase,
    }


@dataclass
class DesignResult:
    """What a designer returns: its best design, that design's evaluation, and how it got there."""

    agent: str
    design: Design
    evaluation: Evaluation
    history: list[dict]
    evaluations: int  # unique designs evaluated (<= budget)
    budget: int
    seed: int
    seconds: float
    params: dict = field(default_factory=dict)
    # DoF -> the run's distinct feasible designs of that DoF, least objective first (at most RANKED
    # each): the front of DoF against objective, and what a path check falls back on when a design
    # has no path.
    ranked_by_dof: dict[int, list[tuple[Design, float]]] = field(default_factory=dict)
    # Of several runs merged (merge_results): the seed of the first run that found each ranked design.
    found_by: dict[Design, int] = field(default_factory=dict)
    # The evaluator processes the run used at most at a time (what workers="auto" chose); of several runs
    # merged, the runs that went side by side.
    workers: int = 1

    @property
    def feasible(self) -> bool:
        """Whether the returned design meets every constraint of the task."""
        return self.evaluation.feasible

    @property
    def best_by_dof(self) -> dict[int, tuple[str, float]]:
        """DoF -> (composition, objective) of the best feasible design of that DoF the run evaluated."""
        return {n: (designs[0][0].format(), designs[0][1]) for n, designs in self.ranked_by_dof.items()}


def result_from(agent: str, archive: Archive, history: list[dict], seed: int, params: dict) -> DesignResult:
    """The result of a finished run: the archive's best design (least fitness, first found on ties).

    ``history``: rows of :func:`history_row` (:data:`HISTORY_COLUMNS`), or none (one row of the whole run)."""
    best = archive.best
    if best is None:
        raise InputError("result_from: the archive holds no evaluation; a designer evaluates at least one design")
    for i, row in enumerate(history):
        missing = [k for k in PLOTTED_COLUMNS if not isinstance(row, dict) or k not in row]
        if missing:
            raise InputError(
                f"result_from: history row {i} lacks {', '.join(missing)} (got {shown(row)}); "
                "make the rows with agents.common.history_row, or give none"
            )
    if not history:  # a designer that kept none: one row of the whole run, for the convergence plot and CSV
        history = [history_row(0, archive, list(archive.evaluations.values()), agent)]
    by_dof: dict[int, list[tuple[Design, float]]] = {}
    for d in archive.order:
        e = archive.evaluations[d]
        if e.feasible:
            by_dof.setdefault(e.dof, []).append((d, e.objective))
    ranked = {n: sorted(designs, key=lambda x: x[1])[:RANKED] for n, designs in sorted(by_dof.items())}
    return DesignResult(
        agent=agent,
        design=best,
        evaluation=archive.evaluations[best],
        history=history,
        evaluations=archive.used,
        budget=archive.budget,
        seed=seed,
        seconds=archive.seconds,
        params=params,
        ranked_by_dof=ranked,
        workers=archive.pool.workers,
    )


def merge_results(results: Sequence[DesignResult], seconds: float, workers: int = 1) -> DesignResult:
    """One result of independent runs of a designer on the same task (seeds differ): the best design of
    them all (least fitness; the earlier run on ties), each DoF's distinct feasible designs of every run
    ranked together, every run's history rows tagged with its ``seed``, and the evaluations and budgets
    summed (a design found by two runs counts twice: each evaluated it). ``seed`` is the first run's,
    ``params["design_seed"]`` that of the run whose design it returns (``found_by``: of every ranked
    design); ``seconds``: the wall time of them all; ``workers``: how many of them ran side by side."""
    best = min(results, key=lambda r: fitness(r.evaluation))  # min keeps the first of equals
    by_dof: dict[int, dict[Design, float]] = {}
    found_by: dict[Design, int] = {}
    for r in results:
        for n, designs in r.ranked_by_dof.items():
            for d, objective in designs:
                by_dof.setdefault(n, {}).setdefault(d, objective)
                found_by.setdefault(d, r.seed)
    ranked = {n: sorted(ds.items(), key=lambda x: x[1])[:RANKED] for n, ds in sorted(by_dof.items())}
    runs = [
        {
            "seed": r.seed,
            "budget": r.budget,
            "feasible": r.feasible,
            "objective": r.evaluation.objective if r.feasible else None,
            "composition": r.evaluation.composition,
            "evaluations": r.evaluations,
            "seconds": round(r.seconds, 3),
        }
        for r in results
    ]
    return DesignResult(
        agent=best.agent,
        design=best.design,
        evaluation=best.evaluation,
        history=[{**row, "seed": r.seed} for r in results for row in r.history],
        evaluations=sum(r.evaluations for r in results),
        budget=sum(r.budget for r in results),
        seed=results[0].seed,
        seconds=seconds,
        params={**best.params, "runs": runs, "design_seed": best.seed},
        ranked_by_dof=ranked,
        found_by={d: found_by[d] for designs in ranked.values() for d, _ in designs},
        workers=workers,
    )
