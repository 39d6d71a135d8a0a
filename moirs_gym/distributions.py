"""Seeded task distributions for the design environment: random cluttered cells and vertical farms.

Every task is a pure function of (distribution, split, index): its RNG comes from a
``numpy.random.SeedSequence`` whose spawn key holds the split's code and the index, so the train and
test splits draw from disjoint streams and never share a task, and a held-out task can be rebuilt
anywhere with :func:`task_by_index`. ``random-clutter`` tasks are solvable by construction: their TSLs
are forward kinematics of a random valid design at collision-free, torque-feasible configurations,
their boxes are kept only when clear of that design there, and the evaluator confirms it.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import os
import re
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from moirs_gym.design import Design, random_design
from moirs_gym.errors import InputError
from moirs_gym.evaluator import Evaluator, default_evaluator
from moirs_gym.kinematics import build_chain, forward, gravity_torques
from moirs_gym.limits import is_int, shown
from moirs_gym.sim import BROAD_PHASE_SLACK, covering_spheres
from moirs_gym.task import TSL, Obstacle, Task, load_task

DISTRIBUTIONS = ("random-clutter", "random-farm", "random-dense")
SPLITS = ("train", "test")
SPLIT_SIZES = {"train": 2**31, "test": 1000}  # indices 0 .. size-1 of each split
_SPLIT_CODES = {"train": 0, "test": 1}
_ENTROPY = {
    "random-clutter": 0x4D4F4952_01,
    "random-farm": 0x4D4F4952_02,
    "random-dense": 0x4D4F4952_03,
}  # "MOIR" + family

# random-clutter: the region the TSLs and boxes are drawn in (base frame, metres). It lies inside the
# environment's normalised observation range (|x|, |y| <= 1, 0 <= z <= 1).
CLUTTER_XY = 0.9
CLUTTER_Z = (0.05, 0.9)
# Both random families: each task's δ, and its number of TSLs (inclusive; the shipped suite was drawn so).
SAFETY_MARGIN = 0.01  # m
TSL_COUNT = (2, 4)
CLUTTER_MAX_BOXES = 20
CLUTTER_BOX_SIZE = (0.05, 0.15)
CLUTTER_TSL_SPREAD = 0.15  # m, least distance between two TSLs of a task
CLUTTER_CLEAR_EXTRA = 0.02  # m, generating design's clearance beyond the safety margin (floor, self, boxes)
CLUTTER_TORQUE_SHARE = 0.9  # generating configurations keep |tau| <= this share of tau_nom
_Q_BATCH = 64
_CLEARANCE_CHUNK = 8  # candidate configurations measured per clearance call (see spread_configurations)
_FLOOR_ONLY = Task(name="floor-only", tsls=(TSL((0.0, 0.0, 0.0)),))  # one object: its key is hashed once


class DistributionError(InputError):
    """An unknown distribution or split, or an index outside its split."""


def _check_split(split: str) -> None:
    """Refuse a split that is not one of :data:`SPLITS` (a DistributionError naming them)."""
    if split not in SPLITS:
        raise DistributionError(f"unknown split {split!r}; expected one of {list(SPLITS)}")


def _generator(name: str, split: str, index: int) -> np.random.Generator:
    if name not in DISTRIBUTIONS:
        raise DistributionError(f"unknown task distribution {name!r}; expected one of {list(DISTRIBUTIONS)}")
    _check_split(split)
    size = SPLIT_SIZES[split]
    if not 0 <= int(index) < size:
        raise DistributionError(f"index {index} outside the {split} split of {name} (0..{size - 1})")
    seq = np.random.SeedSequence(_ENTROPY[name], spawn_key=(_SPLIT_CODES[split], int(index)))
    return np.random.default_rng(seq)


def matrix_to_xyz_euler(r: np.ndarray) -> tuple[float, float, float]:
    """Degrees (r, p, y) with R = Rx(r) · Ry(p) · Rz(y), the TSL convention of :func:`rpy_matrix`."""
    sp = float(np.clip(r[0, 2], -1.0, 1.0))
    if abs(sp) < 1.0 - 1e-9:
        roll, yaw = math.atan2(-r[1, 2], r[2, 2]), math.atan2(-r[0, 1], r[0, 0])
    else:  # gimbal lock: only roll ± yaw is defined; put it all in roll
        roll, yaw = math.atan2(r[2, 1], r[1, 1]), 0.0
    return tuple(float(math.degrees(a)) for a in (roll, math.asin(sp), yaw))


# -- random-clutter --------------------------------------------------------------------------------
def tool_tsls(
    design: Design, q: np.ndarray, rng: np.random.Generator, decimals: int, angle_decimals: int | None = None
) -> tuple[TSL, ...]:
    """TSLs at the tool frames of ``design`` at configurations ``q``, each in position or axis mode (drawn with
    ``rng``); positions rounded to ``decimals``, axis angles to ``angle_decimals`` (None: not rounded)."""
    tool = forward(build_chain(design), q).tool
    modes = rng.choice(["position", "axis"], size=len(q))

    def rpy(r: np.ndarray) -> tuple[float, float, float]:
        angles = matrix_to_xyz_euler(r)
        return angles if angle_decimals is None else tuple(round(a, angle_decimals) for a in angles)

    return tuple(
        TSL(
            position=tuple(float(v) for v in np.round(tool[i, :3, 3], decimals)),
            rpy_deg=rpy(tool[i, :3, :3]) if modes[i] == "axis" else (0.0, 0.0, 0.0),
            mode=str(modes[i]),
        )
        for i in range(len(q))
    )


def spread_configurations(
    design: Design,
    n_tsls: int,
    rng: np.random.Generator,
    evaluator: Evaluator,
    margin: float,
    in_region: Callable[[np.ndarray], np.ndarray],
    batch: int,
    spread: float,
    torque_share: float,
) -> np.ndarray | None:
    """``n_tsls`` joint configurations of a batch of ``batch`` random ones whose tool points are at least
    ``spread`` apart and ``in_region`` (a mask of the (B, 3) tool positions), with the design clear of
    the floor and itself by ``margin`` and within ``torque_share`` of tau_nom; None when too few."""
    chain = build_chain(design)
    q = rng.uniform(chain.joint_lower, chain.joint_upper, size=(batch, chain.dof))
    frames = forward(chain, q)
    tool = frames.tool[:, :3, 3]
    inside = in_region(tool)
    if np.count_nonzero(inside) < n_tsls:  # too few whatever the torques (often so in a small region)
        return None
    tau = gravity_torques(chain, frames, 0.0)
    ok = (np.abs(tau) <= torque_share * chain.torque_nominal).all(-1) & inside
    candidates = np.flatnonzero(ok).tolist()
    if len(candidates) < n_tsls:
        return None
    sim = evaluator.sim
    sim.set_task(_FLOOR_ONLY)
    poses = frames.part_frames(chain)
    chosen: list[int] = []
    clear: dict[int, bool] = {}  # candidate -> clear of the floor and itself by the margin

    def spread_out(i: int) -> bool:
        return not any(np.linalg.norm(tool[i] - tool[j]) < spread for j in chosen)

    # Greedy in index order: a candidate is taken when it is spread out from those taken and clear.
    # Clearances are measured a chunk at a time (one call for the next candidates that may be taken):
    # each configuration's distances are independent of the others', so the choice is the one-by-one
    # greedy's, at a fraction of the calls.
    for n, i in enumerate(candidates):
        if not spread_out(i):
            continue
        if i not in clear:
            chunk = [c for c in candidates[n:] if spread_out(c)][:_CLEARANCE_CHUNK]
            measured = sim.measure(chain, poses[chunk], margin, stop_below=margin, stand=False).minimum >= margin
            clear.update(zip(chunk, measured.tolist(), strict=True))
        if clear[i]:
            chosen.append(i)
            if len(chosen) == n_tsls:
                return q[chosen]
    return None


def _in_clutter_region(tool: np.ndarray) -> np.ndarray:
    return (np.abs(tool[:, :2]) <= CLUTTER_XY).all(-1) & (tool[:, 2] >= CLUTTER_Z[0]) & (tool[:, 2] <= CLUTTER_Z[1])


def _clear_boxes(design: Design, q: np.ndarray, boxes: list[Obstacle], evaluator: Evaluator, margin: float) -> list:
    """The boxes whose distance to the design's parts at every configuration in ``q`` is >= margin.

    A box whose distance to the spheres covering the parts (:func:`arm_spheres`) is at least the margin
    plus the broad phase's slack is kept without a PyBullet query: the clearance call would skip every
    query of it (its broad phase bounds by the same spheres) and report the margin. Only the boxes near
    the arm, a few in ten, get an obstacle body and the call.
    """
    if not boxes:
        return []
    chain = build_chain(design)
    frames = forward(chain, q)
    lo = np.array([np.subtract(b.center, np.divide(b.size, 2)) for b in boxes])
    hi = np.array([np.add(b.center, np.divide(b.size, 2)) for b in boxes])
    # 1e-6 m: far above the rounding between this numpy bound and the compiled one.
    far = box_distances(lo, hi, *arm_spheres(design, q)) >= margin + BROAD_PHASE_SLACK + 1e-6
    sim, kept = evaluator.sim, []
    for k, box in enumerate(boxes):
        if not far[k]:
            task = Task(name=f"clutter-box-{k}", tsls=(TSL((0.0, 0.0, 0.0)),), obstacles=(box,), floor=False)
            sim.set_task(task)
            clr = sim.clearance(chain, frames, margin + 0.05, stop_below=margin, stand=False)
            if not (clr.obstacles >= margin).all():
                continue
        kept.append(box)
    return kept


def arm_spheres(design: Design, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World centres (M, 3) and radii (M,) of spheres covering every part of the arm at every row of ``q``."""
    chain = build_chain(design)
    poses = forward(chain, np.atleast_2d(q)).part_frames(chain)  # (B, K, 4, 4)
    centers, radii = [], []
    for k, part in enumerate(chain.parts):
        c, r = covering_spheres(part.primitives)
        world = poses[:, k, None, :3, :3] @ c[None, :, :, None]
        centers.append((world[..., 0] + poses[:, k, None, :3, 3]).reshape(-1, 3))
        radii.append(np.tile(r, len(poses)))
    return np.concatenate(centers), np.concatenate(radii)


def box_distances(lo: np.ndarray, hi: np.ndarray, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Lower bounds (N,) on the distance from each axis-aligned box [lo, hi] to the union of spheres."""
    gap = np.maximum(np.maximum(lo[:, None, :] - centers[None], centers[None] - hi[:, None, :]), 0.0)
    return (np.linalg.norm(gap, axis=2) - radii[None]).min(axis=1)


def _random_boxes(rng: np.random.Generator, count: int) -> list[Obstacle]:
    """Axis-aligned boxes in the clutter region, resting anywhere from the floor up (not through it)."""
    boxes = []
    for _ in range(count):
        size = rng.uniform(*CLUTTER_BOX_SIZE, size=3)
        xy = rng.uniform(-CLUTTER_XY, CLUTTER_XY, size=2)
        z = rng.uniform(size[2] / 2, CLUTTER_Z[1])
        boxes.append(Obstacle(type="box", center=(float(xy[0]), float(xy[1]), float(z)), size=tuple(map(float, size))))
    return boxes


def _clutter_task(rng: np.random.Generator, name: str, evaluator: Evaluator) -> Task:
    margin = SAFETY_MARGIN + CLUTTER_CLEAR_EXTRA
    while True:  # each attempt succeeds often; a failed one draws everything anew
        design = random_design(rng)
        n_tsls = int(rng.integers(TSL_COUNT[0], TSL_COUNT[1] + 1))
        q = spread_configurations(
            design,
            n_tsls,
            rng,
            evaluator,
            margin,
            _in_clutter_region,
            _Q_BATCH,
            CLUTTER_TSL_SPREAD,
            CLUTTER_TORQUE_SHARE,
        )
        if q is None:
            continue
        tsls = tool_tsls(design, q, rng, decimals=6)
        boxes = _clear_boxes(
            design, q, _random_boxes(rng, int(rng.integers(0, 2 * CLUTTER_MAX_BOXES + 1))), evaluator, margin
        )
        extra = {"generator": {"distribution": "random-clutter", "design": design.format(), "q": q.round(9).tolist()}}
        task = Task(
            name=name,
            description="Random cluttered cell; TSLs are forward kinematics of the generating design in extra.",
            tsls=tsls,
            obstacles=tuple(boxes[:CLUTTER_MAX_BOXES]),
            safety_margin=SAFETY_MARGIN,
            extra=extra,
        )
        confirmed = confirm_task(design, task, evaluator, functools.partial(_blocking_boxes, evaluator=evaluator))
        if confirmed is not None:
            return confirmed


def confirm_task(
    design: Design, task: Task, evaluator: Evaluator, blocking: Callable[[Design, Task, list], set[Obstacle]]
) -> Task | None:
    """``task`` once its generating ``design`` is feasible on it under the evaluator, else None.

    The evaluator's IK may pick other solutions than the generating ones; a box in their way would
    make the task unsolvable for the evaluator, so the boxes ``blocking(design, task, qs)`` names at its
    solutions ``qs`` are dropped and the check repeats (3 evaluations at most). A TSL its seeds miss,
    or a torque over the limit, gives None: the caller draws anew.
    """
    for _ in range(3):
        ev = evaluator.evaluate(design, task)
        if ev.feasible:
            return task
        if not ev.constraints["reachability"] or not ev.constraints["torque"]:
            return None
        blocked = blocking(design, task, [r.q for r in ev.tsls])
        if not blocked:
            return None
        task = dataclasses.replace(task, obstacles=tuple(o for o in task.obstacles if o not in blocked))
    return None


def _blocking_boxes(design: Design, task: Task, qs: list, evaluator: Evaluator) -> set[Obstacle]:
    chain = build_chain(design)
    frames = forward(chain, np.asarray(qs, dtype=float), task.base_matrix())
    sim, cap, blocked = evaluator.sim, task.safety_margin + 0.05, set()
    for k, box in enumerate(task.obstacles):
        sim.set_task(Task(name=f"clutter-box-{k}", tsls=task.tsls, obstacles=(box,), floor=False))
        if (sim.clearance(chain, frames, cap, stand=False).obstacles < task.safety_margin).any():
            blocked.add(box)
    return blocked


# -- random-farm -----------------------------------------------------------------------------------
def _farm_task(rng: np.random.Generator, name: str) -> Task:
    """A vertical-farm cell like case II: posts, back panel, 2-3 shelves of pots, a tray beside the robot."""
    u = rng.uniform
    front, depth, width, y0 = u(0.18, 0.30), u(0.45, 0.60), u(0.45, 0.60), u(-0.10, 0.10)
    n_shelves = int(rng.integers(2, 4))
    first_top, spacing = u(0.10, 0.22), u(0.22, 0.30)
    tops = [first_top + k * spacing for k in range(n_shelves)]
    pot_r, pot_h = u(0.030, 0.040), u(0.06, 0.08)
    height = tops[-1] + pot_h + u(0.02, 0.08)
    back = front + depth
    post, thick = 0.03, 0.02
    obstacles: list[Obstacle] = []

    def box(center: Sequence[float], size: Sequence[float]) -> None:
        obstacles.append(Obstacle(type="box", center=tuple(map(float, center)), size=tuple(map(float, size))))

    for x in (front + post / 2, back - post / 2):
        for y in (y0 - width / 2 + post / 2, y0 + width / 2 - post / 2):
            box((x, y, height / 2), (post, post, height))
    box((back - 0.01, y0, height / 2), (0.02, width, height))
    for top in tops:
        box(((front + back) / 2, y0, top - thick / 2), (depth, width, thick))
    cols = int(rng.integers(3, 6))
    ys = y0 + np.linspace(-1, 1, cols) * (width / 2 - post - pot_r - 0.02)
    rows_first = int(rng.integers(1, 4))
    xs = front + post + pot_r + 0.02 + np.arange(3) * min(0.14, (depth - 2 * post - 2 * pot_r - 0.04) / 2)
    pots: list[tuple[int, float, float]] = []  # (shelf, x, y) of every pot
    for s, top in enumerate(tops):
        for x in xs[: rows_first if s == 0 else 1]:
            for y in ys:
                pots.append((s, float(x), float(y)))
                obstacles.append(
                    Obstacle(type="cylinder", center=(float(x), float(y), top + pot_h / 2), radius=pot_r, length=pot_h)
                )
    # The tray beside the robot, left or right, clear of the base module and of the cell.
    tray = (u(0.25, 0.35), u(0.25, 0.35), u(0.08, 0.12))
    side = 1.0 if rng.random() < 0.5 else -1.0
    tray_x = u(-0.10, front - tray[0] / 2 - 0.02)  # wholly in front of the cell
    tray_y = side * (0.12 + tray[1] / 2 + u(0.0, 0.05))  # its near edge >= 0.12 m from the base axis
    box((tray_x, tray_y, tray[2] / 2), tray)
    # TSLs: pick above the tray, then 1-3 front-row pots; all position (II-A) or all axis (II-B).
    axis = rng.random() < 0.5
    tsls = [
        TSL(
            position=(
                float(tray_x + u(-0.05, 0.05)),
                float(tray_y + u(-0.05, 0.05)),
                float(tray[2] + 0.06),
            ),
            rpy_deg=(180.0, 0.0, 0.0) if axis else (0.0, 0.0, 0.0),
            mode="axis" if axis else "position",
        )
    ]
    front_pots = [p for p in pots if p[1] == float(xs[0])]
    for k in rng.choice(len(front_pots), size=int(rng.integers(1, 4)), replace=False):
        s, x, y = front_pots[int(k)]
        tsls.append(
            TSL(
                position=(x, y, float(tops[s] + pot_h + 0.06)),
                rpy_deg=(0.0, 90.0, 0.0) if axis else (0.0, 0.0, 0.0),
                mode="axis" if axis else "position",
            )
        )
    return Task(
        name=name,
        description="Randomised vertical-farm cell (case II layout); not guaranteed solvable.",
        tsls=tuple(tsls),
        obstacles=tuple(obstacles),
        extra={"generator": {"distribution": "random-farm", "shelf_tops": [round(t, 6) for t in tops]}},
    )


# -- public API ------------------------------------------------------------------------------------
# Large enough for a training pool of 8192 tasks per process (a task is a few kB).
@functools.lru_cache(maxsize=16384)
def _cached(name: str, split: str, index: int) -> Task:
    from moirs_gym.suite import has_task, load_suite

    if has_task(name, split, index):  # pre-generated (moirs_gym.suite): a file read, not a generation
        _generator(name, split, index)  # the same checks of the name, split and index
        return load_suite().task(name, split, index)
    return generate_task(name, split, index)


def generate_task(name: str, split: str, index: int) -> Task:
    """Task ``index`` of a split drawn by its generator (what the suite file stores; not cached)."""
    rng = _generator(name, split, index)
    task_name = f"{name}/{split}/{index}"
    if name == "random-clutter":
        return _clutter_task(rng, task_name, default_evaluator())
    if name == "random-dense":
        from moirs_gym.dense import dense_task

        return dense_task(rng, task_name, default_evaluator())
    return _farm_task(rng, task_name)


def task_by_index(name: str, split: str, index: int) -> Task:
    """The task ``index`` of a split of a distribution (reproducible anywhere; cached per process).

    Args:
        name: ``"random-clutter"`` or ``"random-farm"``.
        split: ``"train"`` or ``"test"``; the two never share a task.
        index: 0 .. ``SPLIT_SIZES[split] - 1``: an integer, or a float without a fraction (1.5 is refused,
            not cut to task 1; a bool or a string is refused too).
    """
    whole = isinstance(index, float | np.floating) and float(index).is_integer()
    if not (is_int(index) or whole):
        raise DistributionError(f"index: expected an integer, got {shown(index)}")
    return _own_extra(_cached(name, split, int(index)))


def _own_extra(task: Task) -> Task:
    """The cached task with an ``extra`` of its own: a caller's edit of it (``extra`` is a plain dict) stays in
    that caller's copy, not in the task every later call, the env and the other designers are served."""
    mine = copy.copy(task)  # no new checks, and the task's key is kept
    object.__setattr__(mine, "extra", copy.deepcopy(task.extra))
    return mine


def held_out(task: Task) -> Task:
    """A task as a designer may see it on the test split: without its generating arm (the generator's
    ``design`` and joint configuration ``q`` in ``extra``), which solves the cell by construction.

    The env and evaluate.py serve test tasks so; the suite file and :func:`task_by_index` keep it (for
    analysis and the tests), and a designer that reads it there is not playing the benchmark.
    """
    generator = task.extra.get("generator")
    if not isinstance(generator, dict) or not {"design", "q"} & set(generator):
        return task
    extra = {**task.extra, "generator": {k: v for k, v in generator.items() if k not in ("design", "q")}}
    return dataclasses.replace(task, extra=extra)


def served_task(name: str, split: str, index: int) -> Task:
    """:func:`task_by_index` as a designer is given it: a test task :func:`held_out`."""
    task = task_by_index(name, split, index)
    return held_out(task) if split == "test" else task


# A distribution task's name: family/split/index, in ASCII (\d and \w would read other scripts' digits); an index
# of at most 19 digits (past every split's size, and int() refuses a string of over 4300 digits: a traceback).
TASK_NAME = re.compile(r"([A-Za-z0-9_-]+)/(train|test)/([0-9]{1,19})")


def named_task(name: str | Path) -> tuple[str, str, int] | None:
    """(family, split, index) of a distribution task named ``family/split/index``; None for another name or
    a file of that name. A name of no family is a DistributionError (not "no such file"); an index past its
    split is the task's to refuse (:func:`task_by_index`)."""
    m = TASK_NAME.fullmatch(str(name))
    if m is None or os.path.exists(name):  # os.path's: a name too long for a file is none, not an OSError
        return None
    family, split, index = m[1], m[2], int(m[3])
    if family not in DISTRIBUTIONS:
        raise DistributionError(
            f"no task family {shown(family)} (expected one of {', '.join(DISTRIBUTIONS)}), and no such task file"
        )
    return family, split, index


def load_any_task(name: str | Path) -> Task:
    """A task file, a case study (``case-I-A``) or a distribution task by name (``random-dense/test/0``;
    a test task :func:`held_out`): what the CLI's ``--task`` takes."""
    try:
        ref = named_task(name)
        return load_task(name) if ref is None else served_task(*ref)
    except DistributionError as e:
        raise DistributionError(f"{shown(str(name))}: {e}") from None


def sample_task(name: str, rng: np.random.Generator, split: str = "train", num_tasks: int | None = None) -> Task:
    """A task of the split drawn with ``rng``: a uniform index among the first ``num_tasks`` (default all)."""
    _check_split(split)
    size = SPLIT_SIZES[split]
    limit = size if num_tasks is None else int(num_tasks)
    if not 1 <= limit <= size:
        raise DistributionError(f"num_tasks {num_tasks} must be in 1..{size} for the {split} split")
    index = int(rng.integers(limit))
    if not draws_repeat(split, num_tasks):
        return _cached.__wrapped__(name, split, index)  # a fresh task: caching it would only fill memory
    return task_by_index(name, split, index)


def draws_repeat(split: str, num_tasks: int | None) -> bool:
    """Whether :func:`sample_task` draws from a pool that fits the task cache (so tasks recur and are cached).

    A larger pool (the whole train split by default: 2**31 tasks) gives a new task at nearly every
    draw; those are generated without being cached (a task holds ~10 kB).
    """
    limit = SPLIT_SIZES[split] if num_tasks is None else int(num_tasks)
    return limit <= _cached.cache_parameters()["maxsize"]
