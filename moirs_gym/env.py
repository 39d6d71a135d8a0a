"""The Gymnasium design environment (SPEC §6): build a modular manipulator one gene per step.

Each step appends one gene (variant, unit, twist, link) or STOP, drawn from one flat ``Discrete``
action table; :meth:`DesignEnv.action_masks` (read by sb3-contrib's MaskablePPO) and
``info["action_mask"]`` mark the actions the assembly rules allow (and
:class:`moirs_gym.wrappers.ActionMaskObservation` puts the mask in the observation). At the end of an
episode the design is evaluated on the episode's task and the reward is computed from the
evaluation. The observation encoding, limits and reward formula are documented in ``docs/env.md``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import astuple, dataclass
from itertools import chain
from numbers import Real
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from moirs_gym.dense import DENSE_MAX_BOXES
from moirs_gym.design import Design, Gene, all_genes, can_append, can_stop
from moirs_gym.distributions import (
    DISTRIBUTIONS,
    SPLIT_SIZES,
    SPLITS,
    DistributionError,
    draws_repeat,
    held_out,
    load_any_task,
    sample_task,
)
from moirs_gym.evaluator import Evaluation, Evaluator
from moirs_gym.kinematics import build_chain
from moirs_gym.library import load_library
from moirs_gym.limits import is_int
from moirs_gym.sim import obstacle_aabb
from moirs_gym.task import MESH, MODES, OBSTACLE_TYPES, Task, TaskError

# Observation limits and scales.
MAX_MODULES = load_library().rules.dof_max
MAX_TSLS = 4
MAX_OBSTACLES = DENSE_MAX_BOXES  # random-dense fills every slot; the case-II/III farms have 34 obstacles
WORKSPACE_SCALE = 1.0  # m: base-frame positions are divided by this and clipped to [-1, 1]
GRID_SHAPE = (16, 16, 8)  # occupancy cells over x, y in [-1, 1] m and z in [0, 1] m of the base frame
PAYLOAD_SCALE = 5.0  # kg
MARGIN_SCALE = 0.1  # m
TOLERANCE_SCALE = 0.05  # m


@dataclass(frozen=True)
class RewardWeights:
    """The weights and scales of the end-of-episode reward's terms (docs/env.md, "Reward"); a
    :class:`DesignEnv`'s ``reward`` argument. The defaults are Design-v0's and Design-v1's reward."""

    reach: float = 1.0
    position_error: float = 0.5
    collision: float = 0.5
    torque: float = 0.5
    objective: float = 0.5
    success: float = 2.0
    invalid_action: float = -3.0  # below the worst reward a completed design can get with the defaults (-2)
    error_scale: float = 0.25  # m of worst position error for the full error penalty
    penetration_scale: float = 0.05  # m of worst penetration (below the safety margin) for the full collision penalty

    @classmethod
    def of(cls, value: RewardWeights | Mapping[str, Any] | None) -> RewardWeights:
        """``value`` as weights: None the defaults, a mapping overrides the fields it names (a config's
        ``env: {reward: {success: 3.0}}``); an unknown field or a value that is not a finite number (a
        scale: > 0) is a ValueError naming it."""
        if value is None:
            return cls()
        if isinstance(value, cls):
            return value
        if not isinstance(value, Mapping):
            raise ValueError(f"reward must be a mapping of reward weights or RewardWeights, got {value!r}")
        fields = list(cls.__dataclass_fields__)
        for key, v in value.items():
            if key not in fields:
                raise ValueError(f"reward: {key!r} is not a reward weight; expected one of {', '.join(fields)}")
            if not (isinstance(v, Real) and not isinstance(v, bool) and np.isfinite(float(v))):
                raise ValueError(f"reward: {key} must be a finite number, got {v!r}")
            if key.endswith("_scale") and not float(v) > 0:
                raise ValueError(f"reward: {key} must be > 0 (metres), got {v!r}")
        return cls(**{k: float(v) for k, v in value.items()})


DEFAULT_REWARD = RewardWeights()


@dataclass(frozen=True)
class _GeneValues:
    """The values each gene field can take, in the order of its one-hot slot (links: None first, no link)."""

    variants: tuple[str, ...]
    units: tuple[int, ...]
    twists: tuple[int, ...]
    links: tuple[str | None, ...]


_LIBRARY = load_library()
_GENE_VALUES = _GeneValues(
    variants=tuple(_LIBRARY.rules.order),
    units=tuple(_LIBRARY.units),
    twists=tuple(_LIBRARY.twist_angles_deg),
    links=(None, *_LIBRARY.links),
)
DESIGN_FEATURES = sum(len(values) for values in astuple(_GENE_VALUES)) + 1
TSL_FEATURES = 3 + len(MODES) + 3 + 3 + 1  # position, mode one-hot, z axis, x axis, valid
OBSTACLE_FEATURES = len(OBSTACLE_TYPES) + 3 + 3 + 1  # type one-hot, centre, AABB half-extents, valid
TASK_FEATURES = 4  # conventional_only, payload, safety margin, position tolerance
# Nm: the largest sum of tau_nom a valid design can have
TAU_NOMINAL_MAX_SUM = float(sum(v.max_count * v.torque_nominal for v in _LIBRARY.variants.values()))
MIN_OBJECTIVE = 1e-6  # Nm: floor of the objective inside the light_arm log


# The action table: every gene in isolation (conventional-only tasks mask the twisted ones), then STOP.
ACTION_GENES: tuple[Gene, ...] = tuple(all_genes(conventional_only=False))
STOP = len(ACTION_GENES)

# The version of the observation and action layout (the spaces, the encodings, the action table):
# policy files record it and an env with another version refuses them. Bump it with any change to
# either (docs/env.md), or a trained policy would silently read the new observations wrongly.
LAYOUT_VERSION = 1


def gene_mask(prefix: tuple[Gene, ...], conventional_only: bool) -> np.ndarray:
    """Which genes of the action table may follow ``prefix`` (the rules of :func:`check_gene`), read-only.

    :func:`check_gene` looks at a prefix only through its length, its last variant and its count of
    each variant, so the masks are cached by those (a few dozen keys): computing one costs ~0.9 ms of
    check_gene calls, and caching by the whole prefix missed on a fifth of the steps of random episodes.
    tests/test_env.py checks the cache against :func:`_gene_mask_of` on random prefixes.
    """
    # The sorted variants say the counts of each (Counter costs several times more: a sampling hot path).
    variants = tuple(sorted([g.variant for g in prefix]))
    key = (len(prefix), prefix[-1].variant if prefix else None, variants, bool(conventional_only))
    mask = _MASKS.get(key)
    if mask is None:
        mask = _MASKS[key] = _gene_mask_of(prefix, conventional_only)
    return mask


_MASKS: dict[tuple, np.ndarray] = {}


def action_mask(genes: tuple[Gene, ...], conventional_only: bool) -> np.ndarray:
    """Bool mask over the action table (genes, then STOP) of what the assembly rules allow after ``genes``."""
    mask = np.zeros(STOP + 1, dtype=bool)
    mask[:STOP] = gene_mask(genes, conventional_only)
    mask[STOP] = can_stop(genes)
    return mask


def _gene_mask_of(prefix: tuple[Gene, ...], conventional_only: bool) -> np.ndarray:
    """:func:`gene_mask` computed, gene by gene."""
    allowed = (can_append(prefix, gene, conventional_only) for gene in ACTION_GENES)
    mask = np.fromiter(allowed, dtype=bool, count=len(ACTION_GENES))
    mask.flags.writeable = False
    return mask


def resolve_task(task: Task | str | Path, name: str = "task") -> Task | str:
    """A Task, a distribution name (kept as the name), a case name (``case-II-A``), a distribution task
    (``random-dense/test/0``; a test task without its generating arm) or a task file; a missing file is a
    TaskError naming the keyword ``name``, as the env's other keywords' errors do."""
    if isinstance(task, Task):
        return task
    if isinstance(task, str) and task in DISTRIBUTIONS:
        return task
    if isinstance(task, (str, Path)):
        try:
            return load_any_task(task)  # a case name, a distribution task or a file
        except DistributionError as e:
            raise TaskError(name, str(e)) from None
        except TaskError as e:
            if e.field == "file":  # the file itself (else a field in it, which its message names)
                raise TaskError(name, e.message) from None
            raise
    raise TypeError(f"task must be a Task, a path, a case name or one of {list(DISTRIBUTIONS)}, got {task!r}")


def _to_base(task: Task) -> tuple[np.ndarray, np.ndarray]:
    base = task.base_matrix()
    return base[:3, :3].T, base[:3, 3]


TASK_KEYS = ("tsls", "obstacles", "occupancy", "task")  # encode_task's parts: the observation fixed over an episode


def encode_task(task: Task) -> dict[str, np.ndarray]:
    """The task part of the observation (``tsls``, ``obstacles``, ``occupancy``, ``task``), base frame.

    Raises:
        ValueError: the task has more TSLs than MAX_TSLS or more obstacles than MAX_OBSTACLES.
    """
    if len(task.tsls) > MAX_TSLS:
        raise ValueError(f"task {task.name!r} has {len(task.tsls)} TSLs; the environment's MAX_TSLS is {MAX_TSLS}")
    if len(task.obstacles) > MAX_OBSTACLES:
        raise ValueError(
            f"task {task.name!r} has {len(task.obstacles)} obstacles; "
            f"the environment's MAX_OBSTACLES is {MAX_OBSTACLES}"
        )
    r_inv, t = _to_base(task)
    tsls = np.zeros((MAX_TSLS, TSL_FEATURES), dtype=np.float32)
    for i, tsl in enumerate(task.tsls):
        rot = r_inv @ tsl.rotation()
        mode = MODES.index(tsl.mode)
        z = rot[:, 2] if tsl.mode in ("axis", "pose") else np.zeros(3)
        x = rot[:, 0] if tsl.mode == "pose" else np.zeros(3)
        pos = np.clip(r_inv @ (np.asarray(tsl.position) - t) / WORKSPACE_SCALE, -1, 1)
        tsls[i] = [*pos, *np.eye(len(MODES))[mode], *z, *x, 1.0]
    obstacles = np.zeros((MAX_OBSTACLES, OBSTACLE_FEATURES), dtype=np.float32)
    lo_hi = np.zeros((0, 2, 3))
    if task.obstacles:
        n, n_types = len(task.obstacles), len(OBSTACLE_TYPES)
        local, rot, centre, kinds = np.zeros((n, 3)), np.zeros((n, 3, 3)), np.zeros((n, 3)), []
        for i, o in enumerate(task.obstacles):
            if o.type == MESH:  # seen as the box of its world bounds
                lo, hi = obstacle_aabb(o)
                local[i], rot[i], centre[i] = (hi - lo) / 2, np.eye(3), (lo + hi) / 2
            else:
                local[i], centre[i] = o.half_extents(), o.center
                rot[i] = np.eye(3) if o.type == "sphere" else o.rotation()
            kinds.append(OBSTACLE_TYPES.index("box" if o.type == MESH else o.type))
        half = np.einsum("nij,nj->ni", np.abs(r_inv @ rot), local)
        centre = (centre - t) @ r_inv.T
        lo_hi = np.stack([centre - half, centre + half], axis=1)
        obstacles[:n, :n_types] = np.eye(n_types)[kinds]
        obstacles[:n, n_types : n_types + 3] = np.clip(centre / WORKSPACE_SCALE, -1, 1)
        obstacles[:n, n_types + 3 : n_types + 6] = np.clip(half / WORKSPACE_SCALE, 0, 1)
        obstacles[:n, -1] = 1.0
    flags = [
        float(task.conventional_only),
        min(task.payload_kg / PAYLOAD_SCALE, 1.0),
        min(task.safety_margin / MARGIN_SCALE, 1.0),
        min(task.tolerance_position / TOLERANCE_SCALE, 1.0),
    ]
    return {
        "tsls": tsls.ravel(),
        "obstacles": obstacles.ravel(),
        "occupancy": occupancy_grid(lo_hi).ravel(),
        "task": np.asarray(flags, dtype=np.float32),
    }


def occupancy_grid(boxes: np.ndarray) -> np.ndarray:
    """Cells of GRID_SHAPE (over x, y in [-1, 1] m, z in [0, 1] m, scaled) touched by any AABB (N, 2, 3)."""
    lo = np.array([-1.0, -1.0, 0.0]) * WORKSPACE_SCALE
    shape = np.array(GRID_SHAPE)
    cell = np.array([2.0, 2.0, 1.0]) * WORKSPACE_SCALE / shape
    boxes = np.asarray(boxes, dtype=float).reshape(-1, 2, 3)
    a = np.clip(np.floor((boxes[:, 0] - lo) / cell).astype(int), 0, shape)
    b = np.clip(np.ceil((boxes[:, 1] - lo) / cell).astype(int), 0, shape)
    # Per box and axis, the cells its [a, b) range covers; a cell is occupied if all three axes are covered.
    x, y, z = ((np.arange(n) >= a[:, [k]]) & (np.arange(n) < b[:, [k]]) for k, n in enumerate(GRID_SHAPE))
    return (np.einsum("ni,nj,nk->ijk", *(m.astype(np.float32) for m in (x, y, z))) > 0).astype(np.float32)


def encode_design(genes: tuple[Gene, ...]) -> np.ndarray:
    """MAX_MODULES slots of one-hots (variant, unit, twist, link incl. none) and a valid flag, flattened."""
    return encode_designs([genes])[0]


def encode_designs(designs: Sequence[tuple[Gene, ...]]) -> np.ndarray:
    """:func:`encode_design` of each gene tuple, as rows of one float32 array. Per gene one dict
    look-up, the rows copied in one go: the policy's sampling and the screen encode thousands a task
    (no Python loop per design: the look-ups run in ``map``, each gene's slot is numpy's)."""
    genes = list(chain.from_iterable(designs))
    ids = list(map(_GENE_ROWS.known.get, genes))
    if None in ids:  # a gene not seen before: a row of its own
        ids = list(map(_GENE_ROWS.index, genes))
    lengths = np.fromiter(map(len, designs), dtype=np.intp, count=len(designs))
    if len(designs) and lengths.max() > MAX_MODULES:  # its slots would run into the next design's
        raise ValueError(f"a design of {int(lengths.max())} modules: the encoding holds at most {MAX_MODULES}")
    # Each gene's row of the designs' MAX_MODULES slots: its index in ``genes``, shifted by its design's
    # first slot less that design's first gene.
    shift = np.arange(len(designs)) * MAX_MODULES - (np.cumsum(lengths) - lengths)
    slots = np.arange(len(genes)) + np.repeat(shift, lengths)
    out = np.zeros((len(designs) * MAX_MODULES, DESIGN_FEATURES), dtype=np.float32)
    out[slots] = _GENE_ROWS.table()[ids]
    return out.reshape(len(designs), MAX_MODULES * DESIGN_FEATURES)


class _GeneTable:
    """Each gene's slot encoding (its one-hots and the valid flag), as rows of a table built as genes appear."""

    def __init__(self) -> None:
        self.known: dict[Gene, int] = {}  # gene -> its row
        self._rows: list[np.ndarray] = []
        self._table = np.zeros((0, DESIGN_FEATURES), dtype=np.float32)

    def index(self, gene: Gene) -> int:
        i = self.known.get(gene)
        if i is None:
            i = self.known[gene] = len(self._rows)
            row, offset = np.zeros(DESIGN_FEATURES, dtype=np.float32), 0
            for table, value in (
                (_GENE_VALUES.variants, gene.variant),
                (_GENE_VALUES.units, gene.unit),
                (_GENE_VALUES.twists, gene.twist),
                (_GENE_VALUES.links, gene.link),
            ):
                row[offset + table.index(value)] = 1.0
                offset += len(table)
            row[-1] = 1.0
            self._rows.append(row)
        return i

    def table(self) -> np.ndarray:
        if len(self._table) < len(self._rows):
            self._table = np.stack(self._rows)
        return self._table


_GENE_ROWS = _GeneTable()


def reward_terms(
    evaluation: Evaluation, objective_weight: float = 0.0, weights: RewardWeights = DEFAULT_REWARD
) -> dict[str, float]:
    """The weighted terms of the end-of-episode reward (they sum to the reward; docs/env.md).

    ``objective_weight`` > 0 adds ``light_arm = objective_weight * ln(TAU_NOMINAL_MAX_SUM / objective)``
    for a feasible design: the ``objective`` term moves the reward by only ~0.01 per Nm, too little
    to tell a 0.1 Nm arm from a 5 Nm one; the log pushes equally for every halving of the objective.
    """
    e = evaluation
    n = max(len(e.tsls), 1)
    objective = 1.0 if e.objective is None else min(e.objective / TAU_NOMINAL_MAX_SUM, 1.0)
    light = 0.0
    if objective_weight > 0 and e.feasible and e.objective is not None:
        light = objective_weight * float(np.log(TAU_NOMINAL_MAX_SUM / max(e.objective, MIN_OBJECTIVE)))
    w = weights
    return {
        "reach": w.reach * e.reached / n,
        "position_error": -w.position_error * min(e.worst_position_error / w.error_scale, 1.0),
        "collision": -w.collision * min(e.worst_penetration / w.penetration_scale, 1.0),
        "torque": -w.torque * min(max(e.max_torque_ratio - 1.0, 0.0), 1.0),
        "objective": -w.objective * objective,
        "success": w.success if e.feasible else 0.0,
        "light_arm": light,
    }


def benchmark_score(evaluation: Evaluation | None, task: Task) -> dict[str, float | None]:
    """``score`` and ``reference_objective`` of a design on a task with a Design-v1 reference, else {}.

    ``evaluation`` None: no design (an invalid action), which scores 0 as an infeasible one does, so a
    mean over episodes' final infos counts it.
    """
    from moirs_gym.references import reference_for, score

    ref = reference_for(task)
    if ref is None:
        return {}
    feasible, objective = (False, None) if evaluation is None else (evaluation.feasible, evaluation.objective)
    return {"reference_objective": ref.objective, "score": score(feasible, objective, ref.objective)}


class DesignEnv(gym.Env):
    """Design a MOIRs Mark-2 manipulator for a task, one gene per step.

    Description:
        The agent composes an arm module by module for the episode's work-cell (its task-space
        locations and obstacles); the finished design is evaluated (multi-start IK, collision with
        the task's margin, torques) and rewarded once, at the end.

    Action Space:
        ``Discrete(STOP + 1)``: one (variant, unit, twist, link) gene per action (``ACTION_GENES``), then
        ``STOP``. :meth:`action_masks` and ``info["action_mask"]`` mark the actions the assembly
        rules allow now; any other ends the episode as invalid.

    Observation Space:
        A ``Dict`` of float32 boxes: ``design`` (the genes so far), ``tsls``, ``obstacles`` (fixed slots,
        ``MAX_TSLS`` and ``MAX_OBSTACLES``), ``occupancy`` (a voxel grid) and ``task`` (payload, margin,
        tolerances). It is in the robot's base frame: it does not say whether the task has a floor, how
        high the base stands or how it is tilted relative to gravity (every shipped task has an upright
        base at the origin on a floor; docs/env.md, "Encoding losses").

    Rewards:
        0 on every step but the last; then :func:`reward_terms` of the evaluation, weighted by ``reward``
        (:class:`RewardWeights`) and ``objective_weight``; an invalid action ``reward.invalid_action``.

    Termination:
        STOP (allowed from the library's least DoF on), a gene after which the rules allow nothing but
        STOP (at the most DoF, or e.g. the third L of H1-L1-L1-L1), or an invalid action; the design is
        evaluated at the end unless the action was invalid. Registered ids truncate at
        ``moirs_gym.MAX_EPISODE_STEPS`` (the most genes and STOP), which an episode never reaches.

    Registered Configurations:
        ``moirs/Design-v0`` (random-clutter), ``moirs/Design-v1`` (random-dense, the suite's tasks, scored
        in ``info["score"]``), ``moirs/DesignFarm-v0`` and one fixed case study each
        (``moirs/CaseIA-v0`` ... ``moirs/CaseIII-v0``): ``moirs_gym.ENV_IDS``.

    Args:
        task: ``"random-clutter"`` or ``"random-farm"`` (a task drawn at each reset), a case name
            (``"case-II-A"``), a distribution task by name (``"random-dense/test/0"``, served without its
            generating arm), a task file path or a :class:`Task` (fixed).
        split: ``"train"`` or ``"test"`` split of a random distribution (fixed tasks ignore it).
        num_tasks: draw only among the first ``num_tasks`` tasks of the split (default: all);
            ``"suite"``: the tasks of the split that the shipped suite holds (:mod:`moirs_gym.suite`).
            Fixed tasks ignore it, as they do ``split`` (one training config serves every env).
        render_mode: None or ``"rgb_array"``.
        eval_seed: the evaluator's seed (evaluations are deterministic in (design, task, seed)).
        render_size: (width, height) of rendered frames.
        objective_weight: weight of the ``light_arm`` reward term, ln(46.8 Nm / objective) for a
            feasible design (0: off, the Design-v0 reward; see :func:`reward_terms`).
        reward: the other terms' weights and scales, :class:`RewardWeights` or a mapping of the fields
            to change (``{"success": 3.0}``); None: the defaults.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(
        self,
        task: Task | str | Path = "random-clutter",
        split: str = "train",
        num_tasks: int | str | None = None,
        render_mode: str | None = None,
        eval_seed: int = 0,
        render_size: tuple[int, int] = (320, 240),
        objective_weight: float = 0.0,
        reward: RewardWeights | Mapping[str, Any] | None = None,
    ) -> None:
        if split not in SPLITS:
            raise ValueError(f"split must be one of {list(SPLITS)}, got {split!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.source = resolve_task(task)
        self.split = split
        named = self.source if isinstance(self.source, str) else self.source.name  # not a Task's page-long repr
        from moirs_gym.suite import SUITE_FAMILIES, SUITE_SIZES

        if num_tasks == "suite":
            if self.source not in SUITE_FAMILIES:
                raise ValueError(
                    f"num_tasks='suite' needs a suite family {list(SUITE_FAMILIES)}, got task {named!r} (another "
                    "task on an env registered with the suite, e.g. moirs/Design-v1, needs num_tasks=None too)"
                )
            num_tasks = SUITE_SIZES[split]
        if num_tasks is not None and not (is_int(num_tasks) and num_tasks >= 1):
            raise ValueError(f"num_tasks must be an integer >= 1, 'suite' or None, got {num_tasks!r}")
        if num_tasks is not None and num_tasks > SPLIT_SIZES[split]:  # not only at the first reset
            raise ValueError(
                f"num_tasks must be at most the {split} split's {SPLIT_SIZES[split]} tasks, got {num_tasks}"
            )
        held = SUITE_SIZES["test"]
        if self.source in SUITE_FAMILIES and split == "test" and num_tasks is not None and num_tasks > held:
            # Past them no task has a reference: their episodes would end without the benchmark's score.
            raise ValueError(
                f"num_tasks {num_tasks}: {named}/test holds {held} tasks, each with a reference objective (the "
                f"benchmark's score in info); give at most {held}, as evaluate.py --n-tasks"
            )
        self.num_tasks = num_tasks
        self.render_mode = render_mode
        if not (is_int(eval_seed) and 0 <= eval_seed < 2**32):
            raise ValueError(f"eval_seed must be an integer in 0..2**32-1, got {eval_seed!r}")
        self.eval_seed = int(eval_seed)
        size = tuple(render_size) if isinstance(render_size, tuple | list | np.ndarray) else ()
        if not (len(size) == 2 and all(is_int(v) and 1 <= v <= 4096 for v in size)):
            raise ValueError(f"render_size must be (width, height) in pixels, 1..4096 each, got {render_size!r}")
        self.render_size = tuple(int(v) for v in size)
        # Any real number (np.int64 as well as np.float32), but not a bool, as is_int refuses one elsewhere.
        number = isinstance(objective_weight, Real) and not isinstance(objective_weight, bool)
        if not (number and 0.0 <= float(objective_weight) < float("inf")):
            raise ValueError(f"objective_weight must be a finite number >= 0, got {objective_weight!r}")
        self.objective_weight = float(objective_weight)
        self.reward = RewardWeights.of(reward)
        self.action_space = spaces.Discrete(STOP + 1)
        self.observation_space = spaces.Dict(
            {
                "design": spaces.Box(0.0, 1.0, (MAX_MODULES * DESIGN_FEATURES,), np.float32),
                "tsls": spaces.Box(-1.0, 1.0, (MAX_TSLS * TSL_FEATURES,), np.float32),
                "obstacles": spaces.Box(-1.0, 1.0, (MAX_OBSTACLES * OBSTACLE_FEATURES,), np.float32),
                "occupancy": spaces.Box(0.0, 1.0, (int(np.prod(GRID_SHAPE)),), np.float32),
                "task": spaces.Box(0.0, 1.0, (TASK_FEATURES,), np.float32),
            }
        )
        self._evaluator: Evaluator | None = None
        self.task: Task | None = None
        self.genes: tuple[Gene, ...] = ()
        self.evaluation: Evaluation | None = None
        self._task_obs: dict[str, np.ndarray] = {}
        self._done = False

    # -- Gymnasium API ---------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """Start an episode with no modules on a task: ``options["task"]`` if given, else the env's own or one drawn."""
        super().reset(seed=seed)
        # Until the new episode is set up the old one is over: a reset that raises (a bad option, a
        # task over the limits) has re-seeded np_random already, so step() must not continue the old one.
        self._done = True
        unknown = sorted(set(options or {}) - {"task"}, key=str)
        if unknown:  # a typo ("tsk") would otherwise draw a random task without a word
            raise ValueError(f"reset options take only 'task', got {', '.join(map(repr, unknown))}")
        pinned = (options or {}).get("task")
        if pinned is not None:
            task = resolve_task(pinned, "options['task']")
            if isinstance(task, str):
                raise ValueError(
                    f"options['task'] must be a Task, a task file or a task name (random-dense/test/0), got the "
                    f"distribution {task!r}"
                )
            task = held_out(task) if self.split == "test" else task  # as a drawn one: task_by_index keeps the arm
        elif isinstance(self.source, Task):
            task = self.source
        else:
            task = sample_task(self.source, self.np_random, self.split, self.num_tasks)
            task = held_out(task) if self.split == "test" else task  # a test cell without its solution
        self._task_obs = encode_task(task)
        self.task = task
        self.genes, self.evaluation, self._done = (), None, False
        return self._obs(), self._info()

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict]:
        """Add the action's module, or end the episode: STOP (or no module left) evaluates the design for the
        reward, a masked-out or malformed action ends it with the invalid-action penalty."""
        if self._done or self.task is None:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        mask = self.action_masks()
        # An integer (or a one-element integer array, as a policy's predict gives); anything else, "3" or
        # 3.9 included, lies outside the action space.
        if isinstance(action, np.ndarray) and action.size == 1 and np.issubdtype(action.dtype, np.integer):
            action = action.reshape(())[()]
        a = int(action) if is_int(action) else -1
        if not 0 <= a < len(mask) or not mask[a]:
            self._done = True
            info = self._info(invalid_action=True, is_success=False, **benchmark_score(None, self.task))
            return self._obs(), self.reward.invalid_action, True, False, info
        if a != STOP:
            self.genes = (*self.genes, ACTION_GENES[a])
            # The episode also ends when nothing but STOP is left: at the maximum DoF, or after the
            # third L (no H may follow an L), e.g. H1-L1-L1-L1.
            if self._gene_mask().any():
                return self._obs(), 0.0, False, False, self._info()
        self._done = True
        evaluation = self.evaluator.evaluate(Design(self.genes), self.task, self.eval_seed)
        self.evaluation = evaluation
        terms = reward_terms(evaluation, self.objective_weight, self.reward)
        info = self._info(
            invalid_action=False,
            is_success=bool(evaluation.feasible),
            reward_terms=terms,
            evaluation=evaluation.to_dict(),
            **benchmark_score(evaluation, self.task),
        )
        return self._obs(), float(sum(terms.values())), True, False, info

    def action_masks(self) -> np.ndarray:
        """Bool mask over the action table (genes, then STOP) of what the assembly rules allow now.

        Never all False: before the first reset and after the end of an episode it is STOP alone, so
        a sampler that masks with -inf stays finite on the step a Gymnasium vector env spends
        resetting a finished env (NEXT_STEP autoreset: that step's action is ignored).
        """
        if self._done or self.task is None:
            mask = np.zeros(STOP + 1, dtype=bool)
            mask[STOP] = True
            return mask
        return action_mask(self.genes, self.task.conventional_only)

    def render(self) -> np.ndarray | None:
        """The current design in the task's cell: at its evaluated TSL solutions, else at the zero pose."""
        if self.render_mode != "rgb_array" or self.task is None:
            return None
        from moirs_gym.render import render_scene  # loads PyBullet; only when rendering

        qs = None
        if self.evaluation is not None and self.genes:
            qs = [r.q for r in self.evaluation.tsls]
        width, height = self.render_size
        return render_scene(build_chain(Design(self.genes)), self.task, qs=qs, width=width, height=height)

    def close(self) -> None:
        """Free the evaluator's PyBullet client (a later episode starts a new one)."""
        if self._evaluator is not None:
            self._evaluator.close()
            self._evaluator = None

    # -- helpers ---------------------------------------------------------------------------------
    @property
    def evaluator(self) -> Evaluator:
        """This env's evaluator, created on first use (its PyBullet client stays in this process)."""
        if self._evaluator is None:
            # Fresh tasks at every reset never repeat a (design, task) pair: nothing worth caching.
            fresh = isinstance(self.source, str) and not draws_repeat(self.split, self.num_tasks)
            self._evaluator = Evaluator(cache_size=0) if fresh else Evaluator()
        return self._evaluator

    @property
    def design(self) -> Design:
        """The design assembled so far in this episode."""
        return Design(self.genes)

    def _gene_mask(self) -> np.ndarray:
        return gene_mask(self.genes, self.task.conventional_only)

    def _obs(self) -> dict[str, np.ndarray]:
        return {"design": encode_design(self.genes), **{k: v.copy() for k, v in self._task_obs.items()}}

    def _info(self, **extra: Any) -> dict[str, Any]:
        return {
            "action_mask": self.action_masks(),
            "design": Design(self.genes).format(),
            "task_id": self.task.name,
            "task_key": self.task.key(),
            **extra,
        }

    def __getstate__(self) -> dict[str, Any]:
        # The evaluator owns a PyBullet client, which does not pickle; a copy makes its own.
        state = self.__dict__.copy()
        state["_evaluator"] = None
        return state
