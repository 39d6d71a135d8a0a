"""A library optimiser as a baseline: Optuna's TPE sampler over the GA's repaired design vector.

So the benchmark's table is not only our own code: the chromosome of :mod:`moirs_gym.agents.ga` (DoF, then per
slot variant, unit, twist index and link code) is a set of Optuna categorical/integer parameters,
each trial is repaired to a valid design (:func:`moirs_gym.agents.ga.repair`) and evaluated through the same
:class:`moirs_gym.agents.common.Archive` as every other designer, so budgets count unique evaluations.
Trials are asked in batches of ``population`` (Optuna's constant-liar TPE), evaluated together, then
told; a trial whose design repeats an evaluated one is told the archived fitness at no cost.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from moirs_gym.agents.common import Archive, DesignResult, Progress, fitness, history_row, result_from, run_inputs
from moirs_gym.agents.ga import SLOT, chromosome_length, repair
from moirs_gym.evaluator import Settings
from moirs_gym.library import Library, load_library
from moirs_gym.task import Task

if TYPE_CHECKING:
    import optuna

# A run ends when this many batches in a row bring no new design (TPE converged on a small space).
MAX_STALE_BATCHES = 20


def _suggest(trial: optuna.Trial, lib: Library) -> np.ndarray:
    rules = lib.rules
    x = np.zeros(chromosome_length(lib), dtype=np.int64)
    x[0] = trial.suggest_int("dof", rules.dof_min, rules.dof_max)
    for k in range(rules.dof_max):
        base = 1 + SLOT * k
        x[base] = trial.suggest_int(f"v{k}", 0, 1)
        x[base + 1] = trial.suggest_categorical(f"u{k}", sorted(lib.units))
        x[base + 2] = trial.suggest_int(f"a{k}", 0, len(lib.twist_angles_deg) - 1)
        x[base + 3] = trial.suggest_categorical(f"l{k}", list(range(1, len(lib.links) + 1)))
    return x


def run_tpe(
    task: Task,
    *,
    budget: int = 3000,
    seed: int = 0,
    workers: int = 1,
    progress: Progress | None = None,
    population: int = 40,
    eval_seed: int = 0,
    settings: Settings | None = None,
) -> DesignResult:
    """Minimise :func:`moirs_gym.agents.common.fitness` with Optuna's TPE for ``budget`` unique evaluations."""
    task = run_inputs(task, budget, seed, workers)
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    lib = load_library()
    sampler = optuna.samplers.TPESampler(seed=seed, constant_liar=True)
    study = optuna.create_study(direction="minimize", sampler=sampler)
    history: list[dict] = []
    with Archive(task, budget, workers, eval_seed, settings, progress) as archive:
        block = stale = 0
        while archive.remaining > 0 and stale < MAX_STALE_BATCHES:
            trials, designs = [], []
            for _ in range(min(population, archive.remaining)):
                trial = study.ask()
                _, design = repair(_suggest(trial, lib), task.conventional_only, lib)
                trials.append(trial)
                designs.append(design)
            fresh = list(dict.fromkeys(d for d in designs if d not in archive.evaluations))
            fresh = fresh[: archive.remaining]
            evals = archive.evaluate(fresh) if fresh else []
            for trial, design in zip(trials, designs, strict=True):
                e = archive.evaluations.get(design)
                if e is None:  # past the budget: this batch asked more than it may evaluate
                    study.tell(trial, state=optuna.trial.TrialState.FAIL)
                else:
                    study.tell(trial, fitness(e))
            stale = 0 if fresh else stale + 1
            if evals:
                history.append(history_row(block, archive, evals, "tpe"))
                block += 1
        return result_from("tpe", archive, history, seed, {"population": population, "eval_seed": eval_seed})
