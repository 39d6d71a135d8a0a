"""Reference objectives of the Design-v1 benchmark, and the per-task score against them.

For every test task of the suite and the five case studies, :data:`REFERENCE_FILE` holds the best
feasible objective known (the GA at 2000 unique evaluations over 3 seeds, or any better design found
later by any designer), with its composition; tasks no run solved are listed with ``objective: null``.
``scripts/make_references.py`` recomputes it. A design's **score** on a task is

    s = clip(1 - log(objective / reference) / log(100), 0, 1)  for a feasible design, else 0,

1 at the reference, 0.5 at 10x its objective, 0 at 100x. A log scale, because the best objectives
of different cells span orders of magnitude (0.01-2 Nm), and a plain ratio would read 0.1 for an arm
at 0.1 Nm where 0.01 Nm was possible.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from moirs_gym.data import CASE_TASKS, REFERENCE_FILE
from moirs_gym.library import differences, fingerprint, recorded_fingerprint
from moirs_gym.suite import SUITE_VERSION, SuiteError
from moirs_gym.task import Task, load_task

SCORE_RANGE = 100.0  # an objective this many times the reference scores 0


class ReferenceLibraryError(SuiteError):
    """A reference file made for another module library than the one in use."""


@dataclass(frozen=True)
class Reference:
    """The best known design of one task: ``objective`` None when no run found a feasible design."""

    task: str  # the task's name
    key: str  # Task.key(): the content hash the reference belongs to
    objective: float | None
    composition: str | None
    found_by: str  # e.g. "ga budget 2000 seed 1"


def score(feasible: bool, objective: float | None, reference: float | None) -> float:
    """The task score of a design (module doc); ``reference`` None: no run solved the task, so any
    feasible design is the best known (1), else 0."""
    if not feasible or objective is None:
        return 0.0
    if reference is None:
        return 1.0
    if objective <= 0:
        return 1.0
    if reference <= 0:  # a reference arm that needs no torque: any that does is infinitely heavier
        return 0.0
    return float(min(max(1.0 - math.log(objective / reference) / math.log(SCORE_RANGE), 0.0), 1.0))


@functools.lru_cache(maxsize=4)
def load_references(path: str | Path = REFERENCE_FILE) -> Mapping[str, Reference]:
    """The references by task key, read-only (cached per process: an edit would change every later score); a
    file of another suite version or a corrupt one is a :class:`SuiteError`."""
    path = Path(path)
    if not path.is_file():
        raise SuiteError(f"{path}: no such reference file (recompute it with scripts/make_references.py)")
    try:
        data = json.loads(path.read_text())
        version, rows = data["suite_version"], data["tasks"]
        refs = {r["key"]: Reference(r["task"], r["key"], r["objective"], r["composition"], r["found_by"]) for r in rows}
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise SuiteError(f"{path}: not a readable reference file ({' '.join(str(e).split())[:120]})") from None
    if version != SUITE_VERSION:
        raise SuiteError(f"{path}: references for suite {version!r}, this moirs-gym's suite is {SUITE_VERSION!r}")
    # The best objective known depends on the library; a file without a fingerprint (the shipped one) is the shipped's.
    made = recorded_fingerprint(data)
    if made is None:
        raise SuiteError(f"{path}: its 'library' should map library parts to hashes")
    differ = differences(made, fingerprint())
    if differ:
        raise ReferenceLibraryError(
            f"{path}: references for another module library than this one ({differ}); "
            "recompute them with scripts/make_references.py"
        )
    return MappingProxyType(refs)


def task_by_name(name: str) -> Task:
    """A distribution task by its name (``family/split/index``) or a case study (``case-II-A``)."""
    from moirs_gym.distributions import TASK_NAME, task_by_index

    m = TASK_NAME.fullmatch(name)
    if m:
        return task_by_index(m[1], m[2], int(m[3]))
    if name in CASE_TASKS:
        return load_task(name)
    raise SuiteError(f"task {name!r}: neither a distribution task (family/split/index) nor a case study")


def reference_for(task: Task, path: str | Path = REFERENCE_FILE) -> Reference | None:
    """The reference of ``task`` (matched by content, so a case file anywhere matches), or None; None too when
    the shipped references were made for another library than the one in use (the env then gives no score)."""
    if Path(path) == REFERENCE_FILE and not REFERENCE_FILE.is_file():
        return None
    try:
        return load_references(path).get(task.key())
    except ReferenceLibraryError:
        if Path(path) != REFERENCE_FILE:
            raise
        return None
