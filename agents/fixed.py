"""Task-blind baselines: a fixed arm, or a fixed portfolio of K arms, chosen once on training tasks.

``scripts/fixed_arm.py`` chooses them (the arm feasible on the most training tasks; K arms covering
the most, greedily) and writes them to a JSON file; this designer evaluates them on a new task
through the same :class:`moirs_gym.agents.common.Archive` as every designer, so the fixed arm spends one
evaluation and the portfolio K, and the better of them is the result. They are the baselines that
would embarrass a designer that does not look at the task.
"""

from __future__ import annotations

import json
from pathlib import Path

from moirs_gym.agents.common import Archive, DesignResult, Progress, history_row, result_from, run_inputs
from moirs_gym.data import shipped
from moirs_gym.design import Design
from moirs_gym.errors import InputError
from moirs_gym.evaluator import Settings
from moirs_gym.limits import MAX_BUDGET
from moirs_gym.task import Task

KINDS = ("fixed-arm", "fixed-portfolio")


def load_fixed(path: str | Path, kind: str) -> list[Design]:
    """The designs of ``kind`` in a ``scripts/fixed_arm.py`` result file (a shipped one also by its checkout
    path, ``assets/suites/...``, from any folder)."""
    if kind not in KINDS:
        raise InputError(f"fixed baseline {kind!r}: expected one of {list(KINDS)}")
    try:
        data = json.loads(shipped(path).read_text())
        comps = [data["fixed_arm"]["design"]] if kind == "fixed-arm" else data["fixed_portfolio"]["designs"]
        designs = [Design.parse(c) for c in comps]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise InputError(f"--fixed {path}: not a fixed_arm.py result ({' '.join(str(e).split())[:120]})") from None
    # Its size is the run's budget: none failed as "budget: ... got 0" once the study had started, and an arm
    # listed twice counted twice in the budget of one evaluation.
    if not 1 <= len(designs) <= MAX_BUDGET:
        raise InputError(f"--fixed {path}: its {kind} holds {len(designs)} designs; expected 1..{MAX_BUDGET}")
    twice = next((d for i, d in enumerate(designs) if d in designs[:i]), None)
    if twice is not None:
        raise InputError(f"--fixed {path}: its {kind} lists {twice.format()} twice")
    return designs


def run_fixed(
    task: Task,
    designs: list[Design],
    *,
    name: str = "fixed",
    workers: int = 1,
    progress: Progress | None = None,
    eval_seed: int = 0,
    settings: Settings | None = None,
) -> DesignResult:
    """Evaluate the fixed ``designs`` on ``task`` (one evaluation each); the best is the result.

    Designs the task does not allow (a twisted arm on a ``conventional_only`` task) are skipped.
    """
    task = run_inputs(task, None, 0, workers)
    allowed = [d for d in designs if d.is_valid(task.conventional_only)] or designs[:1]
    with Archive(task, len(allowed), workers, eval_seed, settings, progress) as archive:
        evals = archive.evaluate(allowed)
        history = [history_row(0, archive, [e for e in evals if e is not None], name)]
        return result_from(name, archive, history, 0, {"designs": [d.format() for d in allowed]})
