"""The ``random-dense`` task family (Design-v1): cells whose free space hugs one arm's shape.

A random valid *generating* design is posed at 2–4 spread, collision-free, torque-feasible
configurations in one TSL region of the cell (near or far, low or high); their tool frames become
the TSLs (position or axis, mixed). Then many candidate boxes (0.04–0.2 m) are drawn across the whole
cell and kept only where they clear the generating arm at all its configurations by the safety
margin + 2 cm, preferring boxes near the arm, up to :data:`DENSE_MAX_BOXES`. The cell is therefore
solvable by construction (and the evaluator confirms it), while an arm of another shape, one fixed
arm for every cell above all, meets boxes wherever the generating arm does not go.

The clearance test is geometric (numpy): each robot part is covered by the evaluator's broad-phase
spheres (:func:`moirs_gym.sim.covering_spheres`), and a box is kept when every sphere is far enough
from it. The spheres contain the parts, so the test is conservative, and it is vectorised over
hundreds of candidate boxes at once, where building a PyBullet body per candidate would cost
milliseconds each.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from moirs_gym.design import Design, random_design
from moirs_gym.distributions import (
    SAFETY_MARGIN,
    TSL_COUNT,
    arm_spheres,
    box_distances,
    confirm_task,
    spread_configurations,
    tool_tsls,
)
from moirs_gym.evaluator import Evaluator
from moirs_gym.task import Obstacle, Task

DENSE_MAX_BOXES = 48  # also the environment's obstacle slots (env.MAX_OBSTACLES)
DENSE_CANDIDATES = 600  # candidate boxes drawn per task
DENSE_BOX_SIZE = (0.04, 0.2)  # m, edge lengths
DENSE_CELL_XY = 1.0  # m, candidate box centres in |x|, |y| <= this
DENSE_CELL_TOP = 1.0  # m, candidate box centres up to this height
DENSE_CLEAR_EXTRA = 0.02  # m beyond the safety margin between the generating arm and every box
DENSE_NEAR_SCALE = 0.08  # m: a box's chance to be kept falls by e per this much distance from the arm
DENSE_TSL_SPREAD = 0.15  # m, least distance between two TSLs of a task
DENSE_TORQUE_SHARE = 0.9  # generating configurations keep |tau| <= this share of tau_nom
# TSL regions (base frame): radial distance of the tool from the base axis and its height, in metres.
REGIONS = {
    "near-low": ((0.2, 0.55), (0.05, 0.4)),
    "near-high": ((0.2, 0.55), (0.4, 0.9)),
    "far-low": ((0.5, 0.95), (0.05, 0.4)),
    "far-high": ((0.5, 0.95), (0.4, 0.9)),
}
_Q_BATCH = 96
_ROUND = 4  # decimals of the positions and sizes stored in the task (0.1 mm), so the suite file holds it exactly


def _in_region(region: str) -> Callable[[np.ndarray], np.ndarray]:
    """A mask of tool positions (B, 3) inside a TSL region (radial distance from the base axis, height)."""
    (r_lo, r_hi), (z_lo, z_hi) = REGIONS[region]

    def inside(tool: np.ndarray) -> np.ndarray:
        radial = np.linalg.norm(tool[:, :2], axis=1)
        return (radial >= r_lo) & (radial <= r_hi) & (tool[:, 2] >= z_lo) & (tool[:, 2] <= z_hi)

    return inside


def _candidate_boxes(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Centres and sizes (N, 3) of candidate boxes across the cell, resting anywhere from the floor up."""
    size = rng.uniform(*DENSE_BOX_SIZE, size=(DENSE_CANDIDATES, 3))
    xy = rng.uniform(-DENSE_CELL_XY, DENSE_CELL_XY, size=(DENSE_CANDIDATES, 2))
    z = rng.uniform(size[:, 2] / 2, DENSE_CELL_TOP)
    return np.round(np.column_stack([xy, z]), _ROUND), np.round(size, _ROUND)


def dense_task(rng: np.random.Generator, name: str, evaluator: Evaluator) -> Task:
    """One ``random-dense`` task drawn with ``rng`` (see the module doc); solvable, checked by ``evaluator``."""
    margin = SAFETY_MARGIN + DENSE_CLEAR_EXTRA
    while True:  # an attempt fails only when a batch of configurations yields too few; draw anew
        design = random_design(rng)
        n_tsls = int(rng.integers(TSL_COUNT[0], TSL_COUNT[1] + 1))
        region = str(rng.choice(list(REGIONS)))
        q = spread_configurations(
            design,
            n_tsls,
            rng,
            evaluator,
            margin,
            _in_region(region),
            _Q_BATCH,
            DENSE_TSL_SPREAD,
            DENSE_TORQUE_SHARE,
        )
        if q is None:
            continue
        tsls = tool_tsls(design, q, rng, decimals=_ROUND, angle_decimals=2)
        centers, sizes = _candidate_boxes(rng)
        lo, hi = centers - sizes / 2, centers + sizes / 2
        distance = box_distances(lo, hi, *arm_spheres(design, q))
        clear = np.flatnonzero(distance >= margin)
        # Prefer the boxes near the arm, so the free space hugs its shape.
        weight = np.exp(-(distance[clear] - margin) / DENSE_NEAR_SCALE)
        take = min(DENSE_MAX_BOXES, len(clear))
        picked = np.sort(rng.choice(clear, size=take, replace=False, p=weight / weight.sum())) if take else clear
        boxes = tuple(
            Obstacle(type="box", center=tuple(map(float, centers[i])), size=tuple(map(float, sizes[i]))) for i in picked
        )
        extra = {
            "generator": {
                "distribution": "random-dense",
                "design": design.format(),
                "region": region,
                "q": q.round(9).tolist(),
            }
        }
        task = Task(
            name=name,
            description=task_description(),
            tsls=tsls,
            obstacles=boxes,
            safety_margin=SAFETY_MARGIN,
            extra=extra,
        )
        confirmed = confirm_task(design, task, evaluator, _blocking)
        if confirmed is not None:
            return confirmed


def _blocking(design: Design, task: Task, qs: list) -> set[Obstacle]:
    """The boxes within the safety margin of the generating arm at the evaluator's solutions ``qs``."""
    spheres = arm_spheres(design, np.asarray(qs, dtype=float))
    lo = np.array([np.subtract(o.center, np.divide(o.size, 2)) for o in task.obstacles]).reshape(-1, 3)
    hi = np.array([np.add(o.center, np.divide(o.size, 2)) for o in task.obstacles]).reshape(-1, 3)
    near = box_distances(lo, hi, *spheres) < task.safety_margin
    return {o for o, n in zip(task.obstacles, near, strict=True) if n}


def task_description() -> str:
    """The ``description`` every random-dense task carries: what the cell is and why it is solvable."""
    return "Random dense cell hugging the generating design in extra; solvable by construction."
