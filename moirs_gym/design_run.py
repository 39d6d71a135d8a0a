"""A design run: run a designer on a task, then write its outputs atomically (``moirs-gym design``).

A designer is an :class:`Agent`: a callable returning :class:`agents.common.DesignResult`, plus the
CLI options it accepts. :data:`AGENTS` is the registry (``ga``, ``random``, ``ppo``; others add theirs).
:func:`finish_run` writes the output folder through a staging folder next to it, renamed into place
at the end, so an interrupted run leaves the complete folder or none:

- ``design.json``: the JSON of ``moirs-gym evaluate --json`` of the best design, plus a ``run`` object
  (agent, budget, seed, evaluations, seconds, workers, parameters, feasible);
- ``robot/``: the ROS package of its URDF (package ``moirs_robot``);
- ``history.csv``: one row per generation (or block of evaluations), :data:`agents.common.HISTORY_COLUMNS`;
- ``convergence.png``: best objective and DoF per generation (the paper's Fig. 8(a));
- ``render.png``: the design in the cell, drawn at its solution of every TSL.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import sys
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from agents.common import HISTORY_COLUMNS, DesignResult, Progress
from moirs_gym.task import Task

ROS_PACKAGE = "moirs_robot"
DEFAULT_BUDGET = 3000


@dataclass(frozen=True)
class Agent:
    """A designer: ``run(task, budget=, seed=, workers=, progress=, **options) -> DesignResult``.

    ``options`` names the optional CLI parameters it takes (e.g. ``population``).
    """

    name: str
    run: Callable[..., DesignResult]
    options: frozenset[str]


def _ga(task: Task, **kw) -> DesignResult:
    from agents.ga import run_ga

    return run_ga(task, **kw)


def _random(task: Task, **kw) -> DesignResult:
    from agents.random_search import run_random

    return run_random(task, **kw)


def _ppo(task: Task, **kw) -> DesignResult:
    from agents.ppo import run_ppo

    return run_ppo(task, **kw)


AGENTS: dict[str, Agent] = {
    "ga": Agent("ga", _ga, frozenset({"population", "generations"})),
    "random": Agent("random", _random, frozenset({"population"})),
    # model: a trained policy zip (warm start, or the generalist with samples); samples: best-of-K episodes
    "ppo": Agent("ppo", _ppo, frozenset({"model", "samples"})),
}


def run_agent(
    agent: str,
    task: Task,
    budget: int = DEFAULT_BUDGET,
    seed: int = 0,
    workers: int = 1,
    progress: Progress | None = None,
    **options,
) -> DesignResult:
    """Run the registered designer ``agent`` on ``task``; options it does not take are an error."""
    if agent not in AGENTS:
        raise ValueError(f"unknown agent {agent!r}; expected one of {sorted(AGENTS)}")
    a = AGENTS[agent]
    unknown = set(options) - a.options
    if unknown:
        raise ValueError(f"agent {agent!r} takes no option {', '.join(sorted(unknown))}")
    if budget < 1:
        raise ValueError(f"budget must be at least 1, got {budget}")
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    return a.run(task, budget=budget, seed=seed, workers=workers, progress=progress, **options)


@contextmanager
def staged_dir(out_dir: str | Path) -> Iterator[Path]:
    """Yield an empty folder beside ``out_dir``; on success it replaces ``out_dir``, on error it is removed.

    The only moment ``out_dir`` is missing is between two renames (an old folder is moved aside first,
    then deleted), so readers and interruptions see either the old complete folder, the new one, or none.
    """
    out = Path(out_dir).absolute()
    out.parent.mkdir(parents=True, exist_ok=True)
    tag = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
    stage = out.parent / f".{out.name}.tmp-{tag}"
    stage.mkdir()
    try:
        yield stage
        if out.exists():
            old = out.parent / f".{out.name}.old-{tag}"
            out.rename(old)
            stage.rename(out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            stage.rename(out)
    finally:
        if stage.exists():
            shutil.rmtree(stage, ignore_errors=True)


def design_json(result: DesignResult, workers: int) -> dict:
    """The ``evaluate --json`` object of the best design plus the ``run`` object describing the run."""
    return {
        **result.evaluation.to_dict(),
        "run": {
            "agent": result.agent,
            "budget": result.budget,
            "seed": result.seed,
            "evaluations": result.evaluations,
            "seconds": round(result.seconds, 3),
            "workers": workers,
            "params": result.params,
            "feasible": result.feasible,
        },
    }


def write_history(rows: list[dict], path: Path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(HISTORY_COLUMNS))
        w.writeheader()
        for row in rows:
            w.writerow({k: "" if row.get(k) is None else row[k] for k in HISTORY_COLUMNS})


def plot_convergence(rows: list[dict], path: Path, title: str) -> None:
    """Best objective (left axis) and the best design's DoF (right axis) per generation, as Fig. 8(a)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gens = [r["generation"] for r in rows]
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    try:
        if any(r["best_objective"] is not None for r in rows):
            obj = [float("nan") if r["best_objective"] is None else r["best_objective"] for r in rows]
            ax.plot(gens, obj, "-o", ms=3, color="tab:blue", label="best objective (feasible)")
            ax.set_ylabel("objective: sum of rms joint torques [Nm]", color="tab:blue")
        else:
            ax.plot(gens, [r["best_fitness"] for r in rows], "-o", ms=3, color="tab:red", label="best penalty")
            ax.set_ylabel("fitness (no feasible design: penalty)", color="tab:red")
        ax.set_xlabel("generation")
        ax2 = ax.twinx()
        ax2.step(gens, [r["best_dof"] for r in rows], where="post", color="tab:orange", label="DoF of best")
        ax2.set_ylabel("DoF of the best design", color="tab:orange")
        ax2.set_ylim(1.5, 6.5)
        ax2.set_yticks(range(2, 7))
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(path)
    finally:
        plt.close(fig)


def write_outputs(result: DesignResult, task: Task, folder: Path, workers: int) -> None:
    """Write every output file of a run into ``folder`` (a staging folder)."""
    from moirs_gym.render import render_scene, save_png
    from moirs_gym.urdf import write_ros_package

    (folder / "design.json").write_text(json.dumps(design_json(result, workers), indent=1) + "\n")
    write_ros_package(result.design, folder / "robot", ROS_PACKAGE)
    write_history(result.history, folder / "history.csv")
    e = result.evaluation
    status = f"f = {e.objective:.3f} Nm" if e.feasible else "infeasible"
    plot_convergence(
        result.history,
        folder / "convergence.png",
        f"{result.agent} on {task.name} (seed {result.seed}): {e.composition}, {status}",
    )
    save_png(render_scene(result.design, task, [t.q for t in e.tsls]), folder / "render.png")


def finish_run(result: DesignResult, task: Task, out_dir: str | Path, verify: bool = True, workers: int = 1) -> Path:
    """Write a run's outputs into ``out_dir`` atomically and return it.

    ``verify``: also run the OMPL verification (SPEC §8, :func:`moirs_gym.report.verify_and_write`)
    of the best design, writing path.json, torques.png, path.png and report.md into the same staging
    folder before it is renamed into place.
    """
    with staged_dir(out_dir) as stage:
        write_outputs(result, task, stage, workers)
        if verify:
            from tqdm import tqdm

            from moirs_gym.report import plan_summary, verify_and_write

            # Planning takes seconds to minutes after the designer's bar has filled: say what runs.
            name = f"{result.evaluation.composition} on {task.name}"
            tqdm.write(f"moirs-gym: verifying {name}: planning a path through the TSLs (OMPL) ...", sys.stderr)
            plan = verify_and_write(
                result.design, task, stage, evaluation=result.evaluation, seed=result.evaluation.seed
            )
            tqdm.write(f"moirs-gym: {plan_summary(plan)}", sys.stderr)
    return Path(out_dir)
