"""One thin PyBullet wrapper that owns its client: obstacles as one body, robot parts, distances.

The evaluator poses robot parts from numpy forward kinematics instead of loading a URDF per design:
building a PyBullet multibody costs ~3 ms (and ``removeBody`` reuse corrupts PyBullet's dynamics
queries), while re-posing pooled single-part bodies costs microseconds. Dynamics queries (inverse
dynamics along a path) load the real URDF in a client reset for each robot: see
:func:`inverse_dynamics`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from moirs_gym.bullet import BulletClient, capture_c_output
from moirs_gym.bullet import pybullet as p
from moirs_gym.geometry import Primitive
from moirs_gym.jit import kernel
from moirs_gym.kinematics import Chain, Frames, Part, RowTable, rpy_matrix
from moirs_gym.task import BASE_DEPTH, MESH, Obstacle, Task

FLOOR_THICKNESS = 0.1
FLOOR_HALF_SIZE = 5.0
# PyBullet never frees a collision shape (``removeCollisionShape`` only warns "TODO: dealloc"), so each
# task switch leaves its obstacle shapes behind, ~4 kB each. Past this many the client is reset, which
# frees them all: native memory stays within a few MB however many tasks a process sees.
MAX_DEAD_SHAPES = 1024
SHAPES_PER_COMPOUND = 16  # createCollisionShapeArray silently drops shapes past the 16th
# Mesh shapes are kept for reuse by content (a task switch back to a mesh cell costs nothing); past
# this many triangles held, the next task switch resets the client, which frees them.
MAX_HELD_MESH_TRIANGLES = 1_000_000
BOX, CYLINDER = 0, 1  # primitive kinds of the broad phase
# m: the broad phase skips a query only when its lower bound shows this much more than the distance
# resolved, far above PyBullet's own error, so that no skipped query could have found a point.
BROAD_PHASE_SLACK = 1e-3
# Below this w a rotation is near a half turn, where 4wx = m21 - m12 (etc.) no longer gives x's sign.
HALF_TURN_W = 1e-3


def matrix_to_quaternion(r: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> quaternions (..., 4) as PyBullet's (x, y, z, w), w >= 0."""
    r = np.asarray(r, dtype=float)
    return _quaternions(np.ascontiguousarray(r.reshape(-1, 3, 3))).reshape(r.shape[:-2] + (4,))


@kernel
def _quaternions(rotations: np.ndarray) -> np.ndarray:
    """Quaternions (N, 4) of rotation matrices (N, 3, 3), one :func:`_quaternion` each."""
    out = np.empty((rotations.shape[0], 4))
    for i in range(rotations.shape[0]):
        _quaternion(rotations[i], out[i])
    return out


@kernel
def _quaternion(m: np.ndarray, out: np.ndarray) -> None:
    """The quaternion of rotation matrix ``m`` (its top-left 3x3) into ``out`` (x, y, z, w).

    Each component's size comes from the diagonal, its sign from the off-diagonal terms: those of x,
    y and z from 4wx = m21 - m12 and so on while w is not near zero. Near a half turn those terms are
    rounding noise, so the signs come from the largest of x, y, z and the sums 4xy = m01 + m10 etc.
    """
    m00, m11, m22 = m[0, 0], m[1, 1], m[2, 2]
    w = np.sqrt(max(0.0, 1.0 + m00 + m11 + m22)) / 2
    x = np.sqrt(max(0.0, 1.0 + m00 - m11 - m22)) / 2
    y = np.sqrt(max(0.0, 1.0 - m00 + m11 - m22)) / 2
    z = np.sqrt(max(0.0, 1.0 - m00 - m11 + m22)) / 2
    if w > HALF_TURN_W:
        x = np.copysign(x, m[2, 1] - m[1, 2])
        y = np.copysign(y, m[0, 2] - m[2, 0])
        z = np.copysign(z, m[1, 0] - m[0, 1])
    elif x >= y and x >= z:
        y = np.copysign(y, m[0, 1] + m[1, 0])
        z = np.copysign(z, m[0, 2] + m[2, 0])
        w = np.copysign(w, m[2, 1] - m[1, 2])
    elif y >= z:
        x = np.copysign(x, m[0, 1] + m[1, 0])
        z = np.copysign(z, m[1, 2] + m[2, 1])
        w = np.copysign(w, m[0, 2] - m[2, 0])
    else:
        x = np.copysign(x, m[0, 2] + m[2, 0])
        y = np.copysign(y, m[1, 2] + m[2, 1])
        w = np.copysign(w, m[1, 0] - m[0, 1])
    if w < 0.0:  # q and -q are the same rotation: keep w >= 0
        x, y, z, w = -x, -y, -z, -w
    out[0], out[1], out[2], out[3] = x, y, z, w


@functools.lru_cache(maxsize=256)
def covering_spheres(primitives: tuple[Primitive, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Spheres (centres (S, 3) in the part frame, radii (S,)) that cover a part's primitives.

    Long primitives are cut into near-cubic pieces first, so the broad phase stays tight for links.
    """
    centers, radii = [], []
    for prim in primitives:
        half = (
            np.asarray(prim.size) / 2 if prim.kind == "box" else np.array([prim.radius, prim.radius, prim.length / 2])
        )
        axis = int(np.argmax(half))
        pieces = max(1, int(np.ceil(half[axis] / max(np.sort(half)[1], 1e-9))))
        piece = half.copy()
        piece[axis] = half[axis] / pieces
        for k in range(pieces):
            c = np.asarray(prim.origin, dtype=float).copy()
            c[axis] += -half[axis] + (2 * k + 1) * piece[axis]
            centers.append(c)
            radii.append(float(np.linalg.norm(piece)))
    return np.array(centers), np.array(radii)


def _shape_args(prims: list[tuple[str, dict]]) -> dict:
    """Arguments of ``createCollisionShapeArray`` for (kind, params) primitives."""
    kinds = {"box": p.GEOM_BOX, "sphere": p.GEOM_SPHERE, "cylinder": p.GEOM_CYLINDER}
    return {
        "shapeTypes": [kinds[k] for k, _ in prims],
        "halfExtents": [list(np.asarray(d.get("size", (0, 0, 0))) / 2) for _, d in prims],
        "radii": [d.get("radius", 0.0) for _, d in prims],
        "lengths": [d.get("length", 0.0) for _, d in prims],
        "collisionFramePositions": [list(d["origin"]) for _, d in prims],
        "collisionFrameOrientations": [list(d.get("quat", (0, 0, 0, 1))) for _, d in prims],
    }


def obstacle_quaternion(o: Obstacle) -> list[float]:
    """An obstacle's orientation as PyBullet's quaternion (x, y, z, w), from its ``rpy_deg``."""
    if not any(o.rpy_deg):  # most obstacles; the same quaternion matrix_to_quaternion gives, without its cost
        return [0.0, 0.0, 0.0, 1.0]
    return list(matrix_to_quaternion(o.rotation()))


def obstacle_aabb(o: Obstacle) -> np.ndarray:
    """World axis-aligned bounds of an obstacle, shape (2, 3): lower and upper corners."""
    if o.type == MESH:  # the bounds of its (rotated) local bounding box
        lo, hi = np.asarray(o.mesh_bounds)
        corners = np.array([[(lo, hi)[(k >> a) & 1][a] for a in range(3)] for k in range(8)])
        world = corners @ rpy_matrix(np.radians(o.rpy_deg)).T + np.asarray(o.center)
        return np.array([world.min(axis=0), world.max(axis=0)])
    half = o.half_extents() if o.type == "sphere" else np.abs(o.rotation()) @ o.half_extents()
    return np.array([np.asarray(o.center) - half, np.asarray(o.center) + half])


def obstacle_aabbs(obstacles: tuple[Obstacle, ...]) -> np.ndarray:
    """World axis-aligned bounds of obstacles, shape (N, 2, 3)."""
    return np.array([obstacle_aabb(o) for o in obstacles]).reshape(-1, 2, 3)


@dataclass
class Clearance:
    """Signed distances (m) of each configuration to obstacles, floor and itself; exact below ``cap``,
    and ``cap`` where nothing is nearer than that."""

    obstacles: np.ndarray  # (B,)
    floor: np.ndarray  # (B,)
    self: np.ndarray  # (B,)
    cap: float

    @property
    def minimum(self) -> np.ndarray:
        """Each configuration's nearest distance (B,): to obstacles, floor or itself."""
        return np.minimum(np.minimum(self.obstacles, self.floor), self.self)

    def row(self, b: int) -> tuple[float, float, float]:
        """The obstacle, floor and self distances of configuration ``b``."""
        return float(self.obstacles[b]), float(self.floor[b]), float(self.self[b])


class Sim:
    """A PyBullet DIRECT client holding a task's obstacles and a pool of robot-part bodies."""

    def __init__(self) -> None:
        with capture_c_output():  # connect prints "argv[0]=" from C
            self.client = BulletClient(connection_mode=p.DIRECT)
        self._forget_bodies()
        self._task_key: str | None = None
        self.floor = False  # whether the current task has a floor
        # The broad phase's query targets (see set_task): each one (body, link) of PyBullet's, the
        # bounding boxes of its obstacles (target t's are _boxes[_target_start[t]:_target_start[t + 1]])
        # and of all of them together.
        self._targets: list[tuple[int, int]] = []
        self._boxes = np.zeros((0, 2, 3))
        self._target_start = np.zeros(1, dtype=np.int64)
        self._target_boxes = np.zeros((0, 2, 3))
        self.resets = 0  # client resets that freed dead shapes (see MAX_DEAD_SHAPES)

    def _forget_bodies(self) -> None:
        """Drop every cached body and shape id (the client holds none after a reset)."""
        self._shapes: dict[tuple, int] = {}
        self._shape_ids: dict[int, tuple[tuple, int]] = {}  # id(primitives) -> (primitives, shape)
        self._pool: dict[int, list[int]] = {}
        self._robots: dict[str, _Robot] = {}
        self._sunk_cache: dict[tuple, tuple[float, float]] = {}  # Sim._sunk, for the current task
        self.obstacle_body: int | None = None
        self.floor_body: int | None = None  # one floor for every task that has one
        self.mesh_bodies: list[int] = []  # one static body per mesh obstacle (see _mesh_body)
        self._obstacle_shapes = 0  # collision shapes of the current obstacle body
        self._dead_shapes = 0  # shapes of removed obstacle bodies, still held by PyBullet
        self._mesh_shapes: dict[tuple, int] = {}  # (sha256, scale) -> a static concave mesh shape
        self._mesh_triangles = 0  # held by those shapes

    def close(self) -> None:
        """Disconnect the PyBullet client, freeing its bodies and shapes."""
        self.client.disconnect()

    # -- obstacles -------------------------------------------------------------------------------
    def set_task(self, task: Task) -> None:
        """Build the task's obstacles as one static body of compound shapes (the floor as another); no-op
        for the same task.

        Compound shapes of up to 16 obstacles, not one link per obstacle: building and removing a
        49-link multibody took ~3 ms a task, which dominated environments that switch cells every
        episode. Each link, mesh body and the floor is one query target of the broad phase.
        """
        key = task.key()
        if key == self._task_key:
            return
        self._sunk_cache = {}
        if self.obstacle_body is not None:
            self.client.removeBody(self.obstacle_body)
            self.obstacle_body = None
            self._dead_shapes += self._obstacle_shapes
        for body in self.mesh_bodies:
            self.client.removeBody(body)
        self.mesh_bodies = []
        if self._dead_shapes > MAX_DEAD_SHAPES or self._mesh_triangles > MAX_HELD_MESH_TRIANGLES:
            # Robot parts are rebuilt on demand; distances do not depend on body ids.
            self.client.resetSimulation()
            self._forget_bodies()
            self.resets += 1
        prims, solids, meshes = [], [], []  # and the indices of each kind's obstacles
        for i, o in enumerate(task.obstacles):
            if o.type == MESH:
                self.mesh_bodies.append(self._mesh_body(o, f"obstacles[{i}].file"))
                meshes.append(i)
                continue
            solids.append(i)
            params = {"origin": o.center, "quat": obstacle_quaternion(o)}
            if o.type == "box":
                params["size"] = o.size
            else:
                params["radius"] = o.radius
            if o.type == "cylinder":
                params["length"] = o.length
            prims.append((o.type, params))
        self._obstacle_shapes = len(prims)
        if prims:
            # createCollisionShapeArray keeps only its first 16 shapes: one compound link per 16 obstacles.
            shapes = [
                self.client.createCollisionShapeArray(**_shape_args(prims[i : i + SHAPES_PER_COMPOUND]))
                for i in range(0, len(prims), SHAPES_PER_COMPOUND)
            ]
            k = len(shapes) - 1
            self.obstacle_body = self.client.createMultiBody(
                baseMass=0,
                baseCollisionShapeIndex=shapes[0],
                linkMasses=[0] * k,
                linkCollisionShapeIndices=shapes[1:],
                linkVisualShapeIndices=[-1] * k,
                linkPositions=[[0, 0, 0]] * k,
                linkOrientations=[[0, 0, 0, 1]] * k,
                linkInertialFramePositions=[[0, 0, 0]] * k,
                linkInertialFrameOrientations=[[0, 0, 0, 1]] * k,
                linkParentIndices=[0] * k,
                linkJointTypes=[p.JOINT_FIXED] * k,
                linkJointAxis=[[0, 0, 1]] * k,
            )
        self.floor = task.floor
        if task.floor and self.floor_body is None:
            size = (2 * FLOOR_HALF_SIZE, 2 * FLOOR_HALF_SIZE, FLOOR_THICKNESS)
            shape = self.client.createCollisionShapeArray(**_shape_args([("box", {"origin": (0, 0, 0), "size": size})]))
            self.floor_body = self.client.createMultiBody(
                baseMass=0, baseCollisionShapeIndex=shape, basePosition=(0.0, 0.0, -FLOOR_THICKNESS / 2)
            )
        # The broad phase's targets: the obstacle body's links (the base is link -1), then the mesh bodies.
        links = [solids[i : i + SHAPES_PER_COMPOUND] for i in range(0, len(solids), SHAPES_PER_COMPOUND)]
        members = [*links, *([i] for i in meshes)]
        self._targets = [(self.obstacle_body, link) for link in range(-1, len(links) - 1)]
        self._targets += [(body, -1) for body in self.mesh_bodies]
        boxes = obstacle_aabbs(task.obstacles)
        self._boxes = np.ascontiguousarray(boxes[np.concatenate(members)] if members else boxes)
        self._target_start = np.cumsum([0] + [len(m) for m in members]).astype(np.int64)
        self._target_boxes = np.array([[boxes[m, 0].min(axis=0), boxes[m, 1].max(axis=0)] for m in members])
        self._target_boxes = self._target_boxes.reshape(-1, 2, 3)
        self._task_key = key

    def _mesh_body(self, o: Obstacle, where: str) -> int:
        """A static body of a mesh obstacle: its triangles as a concave mesh, without collision margin.

        PyBullet traps avoided: it makes a convex hull of a mesh unless told otherwise
        (GEOM_FORCE_CONCAVE_TRIMESH); it caches mesh files by name (the triangles are passed as arrays,
        scaled here); and a triangle mesh keeps a 1 mm collision margin, which shortens its distances to
        boxes and cylinders by 1-2 mm, and which ``changeDynamics`` removes only for a body's base,
        not for a link of the obstacle body. The shape is kept for reuse by content and scale.
        """
        from moirs_gym.meshes import mesh_of

        key = (o.sha256, o.scale)
        if key not in self._mesh_shapes:
            mesh = mesh_of(o.file, o.sha256, where)
            self._mesh_shapes[key] = self.client.createCollisionShape(
                p.GEOM_MESH,
                vertices=(mesh.vertices * np.asarray(o.scale)).tolist(),
                indices=mesh.faces.ravel().tolist(),
                flags=p.GEOM_FORCE_CONCAVE_TRIMESH,
            )
            self._mesh_triangles += len(mesh.faces)
        body = self.client.createMultiBody(
            baseMass=0,
            baseCollisionShapeIndex=self._mesh_shapes[key],
            basePosition=list(o.center),
            baseOrientation=obstacle_quaternion(o),
        )
        self.client.changeDynamics(body, -1, collisionMargin=0.0)
        return body

    def _sunk(self, robot: _Robot, poses: np.ndarray, reach: float) -> tuple[float, float]:
        """How deep the first module's fixed parts (posed by ``poses``, (K, 4, 4)) are inside the obstacles and
        the floor: the least distance under -BASE_DEPTH of each, else inf (they stand on them). The same for
        every configuration of the task and for every design with the same fixed parts, so found once per
        ``reach``, the query's threshold (PyBullet's penetration depths depend on it by ~0.5 mm)."""
        fixed = robot.fixed
        placed = poses[list(fixed), :3, :].tobytes()  # the task's base pose, in every caller of the package
        if robot.sunk[0] == (self._task_key, reach, placed):  # this robot's, for this task: the common case
            return robot.sunk[1]
        key = (tuple(robot.shapes[k] for k in fixed), placed, reach)
        if key not in self._sunk_cache:
            cid = self.client._client
            targets = [*((t, False) for t in self._targets), *([((self.floor_body, -1), True)] if self.floor else [])]
            depth = {False: np.inf, True: np.inf}
            for k in fixed:
                m, part = poses[k], robot.bodies[k]
                quat = matrix_to_quaternion(m[:3, :3]).tolist()
                p.resetBasePositionAndOrientation(part, m[:3, 3].tolist(), quat, cid)
                for (body, link), is_floor in targets:
                    for pt in p.getClosestPoints(part, body, reach, linkIndexB=link, physicsClientId=cid):
                        if pt[8] < -BASE_DEPTH:
                            depth[is_floor] = min(depth[is_floor], pt[8])
            self._sunk_cache[key] = (depth[False], depth[True])
        robot.sunk = ((self._task_key, reach, placed), self._sunk_cache[key])
        return robot.sunk[1]

    # -- robot parts -----------------------------------------------------------------------------
    def _shape(self, prims: tuple[Primitive, ...]) -> int:
        if prims not in self._shapes:
            spec = [
                (pr.kind, {"origin": pr.origin, "size": pr.size, "radius": pr.radius, "length": pr.length})
                for pr in prims
            ]
            self._shapes[prims] = self.client.createCollisionShapeArray(**_shape_args(spec))
        return self._shapes[prims]

    def _robot(self, chain: Chain) -> _Robot:
        """Pooled bodies and broad-phase geometry of a chain (cached by the chain's name)."""
        robot = self._robots.get(chain.name)
        if robot is not None:
            return robot
        taken: dict[int, int] = {}  # shape -> bodies of it taken by this chain
        bodies, shapes = [], []
        for part in chain.parts:
            # Shapes by the primitives' identity first: hashing them costs more than the rest of a design's set-up.
            hit = self._shape_ids.get(id(part.primitives))
            if hit is None:
                hit = self._shape_ids[id(part.primitives)] = (part.primitives, self._shape(part.primitives))
            shape = hit[1]
            pool = self._pool.setdefault(shape, [])
            i = taken.get(shape, 0)
            if i == len(pool):
                pool.append(self.client.createMultiBody(baseMass=0, baseCollisionShapeIndex=shape))
            taken[shape] = i + 1
            bodies.append(pool[i])
            shapes.append(shape)
        joints, hulls, (spheres, sphere_count), (primitives, primitive_count) = _ROBOT_ROWS.of(chain.parts)
        fixed = tuple(k for k, joint in enumerate(joints[:, 0].tolist()) if joint < 0)  # flatnonzero costs more
        robot = _Robot(bodies, joints, spheres, sphere_count, primitives, primitive_count, hulls, tuple(shapes), fixed)
        if len(self._robots) > 256:
            self._robots.clear()
        if len(self._shape_ids) > 4096:
            self._shape_ids.clear()
        self._robots[chain.name] = robot
        return robot

    def clearance(
        self, chain: Chain, frames: Frames, cap: float, stop_below: float | None = None, stand: bool = True
    ) -> Clearance:
        """Distances of every configuration in ``frames`` (batch of shape (B,)), each capped at ``cap``.

        The first module's fixed parts never move: they stand on the floor, a table or a wall, so they
        count against the floor and the obstacles only where they are inside one (deeper than
        :data:`~moirs_gym.task.BASE_DEPTH`), not within the safety margin of it (:meth:`_sunk`).
        ``stand=False``: against the obstacles they count as any part, and not against the floor (the
        task generators' rule, which keeps boxes clear of the base housing; their tasks stay as they were). With
        ``stop_below`` (a yes/no check, e.g. against the safety margin) only distances under it are
        resolved and a configuration's checks stop at the first one: a configuration that passes
        reports ``stop_below`` everywhere, one that fails an upper bound of its distances.
        """
        reach = cap if stop_below is None else min(cap, stop_below)
        return self.measure(chain, frames.part_frames(chain), reach, stop_below, stand)

    def measure(
        self, chain: Chain, poses: np.ndarray, reach: float, stop_below: float | None = None, stand: bool = True
    ) -> Clearance:
        """Distances of the part poses ``poses`` (B, K, 4, 4), resolved up to ``reach`` (reported as ``reach``
        beyond it); a configuration's checks stop at its first distance under ``stop_below``; ``stand``:
        :meth:`clearance`.

        A configuration none of whose distances is under ``stop_below`` is thus measured in full (to
        ``reach``), and one that has such a distance reports an upper bound of its distances.
        """
        return Clearance(*map(np.array, self.distances(chain, poses, reach, stop_below, stand)), reach)

    def distances(
        self, chain: Chain, poses: np.ndarray, reach: float, stop_below: float | None = None, stand: bool = True
    ) -> tuple[list[float], list[float], list[float]]:
        """:meth:`measure`'s obstacle, floor and self distances as lists, for the evaluator, which reads them
        one by one (arrays made from them and read back cost more than the rest of a small batch's glue)."""
        cid = self.client._client
        robot = self._robot(chain)
        poses = np.ascontiguousarray(poses, dtype=float)
        batch = poses.shape[0]
        plan = _broad_phase(
            poses,
            robot.spheres,
            robot.sphere_count,
            robot.primitives,
            robot.primitive_count,
            robot.hulls,
            self._boxes,
            self._target_start,
            self._target_boxes,
            self.floor,
            robot.joints,
            reach,
            BROAD_PHASE_SLACK,
            stop_below is None,
            stand,
        )
        # PyBullet parses lists fastest; the plan is walked in plain Python, one call per pose and query.
        # A pose becomes lists only when its part is placed (most parts of most configurations never are).
        quats = plan[0]
        near, near_bound, near_start, pairs, pair_bound, pair_start = (a.tolist() for a in plan[1:])
        positions = poses[:, :, :3, 3]
        bodies, floor = robot.bodies, len(self._targets)  # the floor's target comes after the others
        targets = [*self._targets, (self.floor_body, -1)]
        sunk_obs, sunk_floor = self._sunk(robot, poses[0], reach) if batch and stand else (reach, reach)
        closest, place = p.getClosestPoints, p.resetBasePositionAndOrientation
        full = stop_below is None
        stop = -np.inf if full else stop_below
        out_obs, out_floor, out_self = [reach] * batch, [reach] * batch, [reach] * batch
        posed = [-1] * len(bodies)  # the configuration each part's body was last posed for
        for b in range(batch):
            at, turn = positions[b], quats[b]
            d_obs, d_floor = min(reach, sunk_obs), min(reach, sunk_floor)
            lowest = min(d_obs, d_floor)
            part = -1
            for j in range(near_start[b], near_start[b + 1]):
                k, t = near[j]
                if not full and k != part:  # a part's obstacles are all checked before stopping
                    lowest = min(d_obs, d_floor)
                    if lowest < stop:
                        break
                    part = k
                if near_bound[j] >= (d_floor if t == floor else d_obs):
                    continue  # nothing nearer than what was found already
                if posed[k] != b:
                    place(bodies[k], at[k].tolist(), turn[k].tolist(), cid)
                    posed[k] = b
                body, link = targets[t]
                for pt in closest(bodies[k], body, reach, linkIndexB=link, physicsClientId=cid):
                    if t == floor:
                        d_floor = min(d_floor, pt[8])
                    else:
                        d_obs = min(d_obs, pt[8])
            lowest = min(d_obs, d_floor)
            out_obs[b], out_floor[b] = d_obs, d_floor
            if lowest < stop:
                continue
            d_self = reach
            for j in range(pair_start[b], pair_start[b + 1]):
                if pair_bound[j] >= d_self:
                    if full:
                        break  # the pairs come nearest first: none of the rest can be nearer
                    continue
                ka, kb = pairs[j]
                for k in (ka, kb):
                    if posed[k] != b:
                        place(bodies[k], at[k].tolist(), turn[k].tolist(), cid)
                        posed[k] = b
                for pt in closest(bodies[ka], bodies[kb], reach, physicsClientId=cid):
                    d_self = min(d_self, pt[8])
                if d_self < stop:
                    break
            out_self[b] = d_self
        return out_obs, out_floor, out_self


@kernel
def _gap(
    ca: np.ndarray,
    ra: np.ndarray,
    kind_a: float,
    half_a: np.ndarray,
    cb: np.ndarray,
    rb: np.ndarray,
    kind_b: float,
    half_b: np.ndarray,
    enough: float,
) -> float:
    """A lower bound of the signed distance between two primitives (centres, rotations, kinds, half
    extents): the largest gap between their projections onto the line of centres, the 3 + 3 axes of
    their frames and the 9 cross products of those axes (separating axes: the signed distance of two
    convex solids is the largest such gap over all directions). Stops once a gap reaches ``enough``."""
    d0, d1, d2 = cb[0] - ca[0], cb[1] - ca[1], cb[2] - ca[2]
    norm = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    best = -np.inf
    for axis in range(16):
        if axis == 0:
            if norm < 1e-12:
                continue
            u0, u1, u2 = d0 / norm, d1 / norm, d2 / norm
        elif axis < 4:
            u0, u1, u2 = ra[0, axis - 1], ra[1, axis - 1], ra[2, axis - 1]
        elif axis < 7:
            u0, u1, u2 = rb[0, axis - 4], rb[1, axis - 4], rb[2, axis - 4]
        else:
            i, j = (axis - 7) // 3, (axis - 7) % 3
            u0 = ra[1, i] * rb[2, j] - ra[2, i] * rb[1, j]
            u1 = ra[2, i] * rb[0, j] - ra[0, i] * rb[2, j]
            u2 = ra[0, i] * rb[1, j] - ra[1, i] * rb[0, j]
            n = np.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
            if n < 1e-6:
                continue  # parallel axes: the face axes cover them
            u0, u1, u2 = u0 / n, u1 / n, u2 / n
        reach_a = _support(ra, kind_a, half_a, u0, u1, u2)
        reach_b = _support(rb, kind_b, half_b, u0, u1, u2)
        gap = abs(u0 * d0 + u1 * d1 + u2 * d2) - reach_a - reach_b
        if gap > best:
            best = gap
            if best >= enough:
                break
    return best


@kernel
def _by_bound(rows: np.ndarray, bounds: np.ndarray, first: int, last: int) -> None:
    """Sort ``rows[first:last]`` and ``bounds[first:last]`` in place, least bound first."""
    if last - first > 1:
        order = first + np.argsort(bounds[first:last])
        rows[first:last] = rows[order]
        bounds[first:last] = bounds[order]


@kernel
def _box_gap2(box: np.ndarray, c: np.ndarray) -> float:
    """The squared distance from point ``c`` to the axis-aligned box ``box`` (lower and upper corners)."""
    d2 = 0.0
    for r in range(3):
        g = max(0.0, box[0, r] - c[r], c[r] - box[1, r])
        d2 += g * g
    return d2


@kernel
def _separated(bound: float) -> float:
    """``bound`` where it shows the two sides apart, else -inf: in penetration PyBullet reports its own
    contact depths, which no geometric bound holds (they can exceed the true penetration depth)."""
    return bound if bound >= 0.0 else -np.inf


@kernel
def _support(r: np.ndarray, kind: float, half: np.ndarray, u0: float, u1: float, u2: float) -> float:
    """Half the width of a primitive (rotation ``r``, half extents) along the unit vector ``u``."""
    x = r[0, 0] * u0 + r[1, 0] * u1 + r[2, 0] * u2
    y = r[0, 1] * u0 + r[1, 1] * u1 + r[2, 1] * u2
    z = r[0, 2] * u0 + r[1, 2] * u1 + r[2, 2] * u2
    if kind == CYLINDER:  # a z-axis cylinder: half[0] is its radius, half[2] half its length
        return half[2] * abs(z) + half[0] * np.sqrt(max(0.0, 1.0 - z * z))
    return half[0] * abs(x) + half[1] * abs(y) + half[2] * abs(z)


@kernel
def _broad_phase(
    poses: np.ndarray,
    spheres: np.ndarray,
    s_count: np.ndarray,
    prims: np.ndarray,
    p_count: np.ndarray,
    hulls: np.ndarray,
    boxes: np.ndarray,
    t_start: np.ndarray,
    t_boxes: np.ndarray,
    floor: bool,
    joints: np.ndarray,
    reach: float,
    slack: float,
    nearest_first: bool,
    stand: bool,
) -> tuple[np.ndarray, ...]:
    """The plan of a clearance call: per configuration, the (part, target) queries against the
    obstacles and floor and the checked part pairs to query against each other, each with a lower bound
    of the distances its query can find, and every part's orientation as a PyBullet quaternion.

    A target is one PyBullet (body, link) holding obstacles ``boxes[t_start[t]:t_start[t + 1]]``
    (bounding boxes; ``t_boxes[t]`` holds them all), and target ``len(t_boxes)`` is the floor; a
    target's bound is the least of its obstacles'. The bounds come from spheres covering each part
    (against the obstacles' bounding boxes, the floor and each other) and from separating axes of the
    parts' primitives (and their height above the floor). They bound PyBullet's distances from below
    (its shapes, rounded by their collision margin, lie inside ours) wherever those are apart;
    ``slack`` is taken off them, far more than PyBullet's own error, so a query is skipped only when
    its two sides are apart and it cannot find anything nearer than ``reach`` or than a distance
    already found.
    With ``nearest_first`` the queries of a configuration come in order of their bounds (so that the
    caller can stop early), else in the order of the parts and pairs. Compiled: it runs for every
    candidate configuration, on arrays too small for numpy to pay off.
    """
    n_b, n_k = poses.shape[0], poses.shape[1]
    n_t = t_boxes.shape[0]
    n_p = n_k * (n_k - 1) // 2
    quats = np.empty((n_b, n_k, 4))
    near = np.empty((n_b * n_k * (n_t + 1), 2), dtype=np.int64)  # (part, target) queries
    near_bound = np.empty(n_b * n_k * (n_t + 1))
    near_start = np.zeros(n_b + 1, dtype=np.int64)
    pairs = np.empty((n_b * n_p, 2), dtype=np.int64)
    pair_bound = np.empty(n_b * n_p)
    pair_start = np.zeros(n_b + 1, dtype=np.int64)
    centers = np.empty((n_k, spheres.shape[1], 3))  # world centres of the spheres
    p_centers = np.empty((n_k, prims.shape[1], 3))  # and of the primitives
    h_centers = np.empty((n_k, 3))  # and of the parts' hulls
    box_center = np.empty(3)
    box_half = np.empty(3)
    eye = np.eye(3)  # the obstacle boxes' axes
    lim = reach + slack
    n_near = n_pairs = 0
    for b in range(n_b):
        for k in range(n_k):
            m = poses[b, k]
            _quaternion(m, quats[b, k])
            for s in range(s_count[k]):
                sph = spheres[k, s]
                for r in range(3):
                    centers[k, s, r] = m[r, 0] * sph[0] + m[r, 1] * sph[1] + m[r, 2] * sph[2] + m[r, 3]
            for q in range(p_count[k]):
                prim = prims[k, q]
                for r in range(3):
                    p_centers[k, q, r] = m[r, 0] * prim[1] + m[r, 1] * prim[2] + m[r, 2] * prim[3] + m[r, 3]
            for r in range(3):
                h_centers[k, r] = m[r, 0] * hulls[k, 0] + m[r, 1] * hulls[k, 1] + m[r, 2] * hulls[k, 2] + m[r, 3]
        first = n_near
        for k in range(n_k):
            m = poses[b, k]
            for t in range(n_t + 1):
                if joints[k, 0] < 0 and stand:  # a fixed part, which stands on what it touches: Sim._sunk
                    continue
                if t == n_t:  # the floor: its primitives' lowest point is their distance
                    if not floor or joints[k, 0] < 0:  # (stand=False: the fixed parts stand on it)
                        continue
                    bound = np.inf
                    for q in range(p_count[k]):
                        lowest = p_centers[k, q, 2] - _support(m, prims[k, q, 0], prims[k, q, 4:], 0.0, 0.0, 1.0)
                        bound = min(bound, lowest)
                else:
                    if _box_gap2(t_boxes[t], h_centers[k]) >= (hulls[k, 3] + lim) ** 2:
                        continue  # the whole part is far from all of the target's obstacles
                    bound = np.inf  # the least of its obstacles' bounds
                    for o in range(t_start[t], t_start[t + 1]):
                        enough = min(lim, bound)  # an obstacle's bound matters only below this
                        if _box_gap2(boxes[o], h_centers[k]) >= (hulls[k, 3] + enough) ** 2:
                            continue
                        by_spheres = np.inf
                        for s in range(s_count[k]):
                            d2 = _box_gap2(boxes[o], centers[k, s])
                            if d2 < (spheres[k, s, 3] + enough) ** 2:
                                by_spheres = min(by_spheres, np.sqrt(d2) - spheres[k, s, 3])
                        if by_spheres >= enough:
                            continue
                        for r in range(3):
                            box_center[r] = (boxes[o, 0, r] + boxes[o, 1, r]) / 2
                            box_half[r] = (boxes[o, 1, r] - boxes[o, 0, r]) / 2
                        by_axes = np.inf
                        for q in range(p_count[k]):
                            gap = _gap(
                                p_centers[k, q],
                                m,
                                prims[k, q, 0],
                                prims[k, q, 4:],
                                box_center,
                                eye,
                                float(BOX),
                                box_half,
                                enough,
                            )
                            by_axes = min(by_axes, gap)
                        bound = min(bound, max(by_spheres, by_axes))
                        if bound < slack:
                            break  # the query runs whatever the other obstacles' bounds (see _separated)
                if bound < lim:
                    near[n_near, 0], near[n_near, 1] = k, t
                    near_bound[n_near] = _separated(bound - slack)
                    n_near += 1
        if nearest_first:
            _by_bound(near, near_bound, first, n_near)
        near_start[b + 1] = n_near
        first = n_pairs
        for ka in range(n_k):
            for kb in range(ka + 1, n_k):
                if not _checked(joints, ka, kb):
                    continue
                d2 = 0.0
                for r in range(3):
                    g = h_centers[ka, r] - h_centers[kb, r]
                    d2 += g * g
                if d2 >= (hulls[ka, 3] + hulls[kb, 3] + lim) ** 2:
                    continue  # the two parts are far apart
                by_spheres = np.inf
                for s in range(s_count[ka]):
                    for t in range(s_count[kb]):
                        d2 = 0.0
                        for r in range(3):
                            g = centers[ka, s, r] - centers[kb, t, r]
                            d2 += g * g
                        if d2 < (spheres[ka, s, 3] + spheres[kb, t, 3] + lim) ** 2:
                            by_spheres = min(by_spheres, np.sqrt(d2) - spheres[ka, s, 3] - spheres[kb, t, 3])
                if by_spheres >= lim:
                    continue
                by_axes = np.inf
                for q in range(p_count[ka]):
                    for w in range(p_count[kb]):
                        ra, rb = poses[b, ka], poses[b, kb]
                        gap = _gap(
                            p_centers[ka, q],
                            ra,
                            prims[ka, q, 0],
                            prims[ka, q, 4:],
                            p_centers[kb, w],
                            rb,
                            prims[kb, w, 0],
                            prims[kb, w, 4:],
                            lim,
                        )
                        by_axes = min(by_axes, gap)
                bound = max(by_spheres, by_axes)
                if bound < lim:
                    pairs[n_pairs, 0], pairs[n_pairs, 1] = ka, kb
                    pair_bound[n_pairs] = _separated(bound - slack)
                    n_pairs += 1
        if nearest_first:
            _by_bound(pairs, pair_bound, first, n_pairs)
        pair_start[b + 1] = n_pairs
    return (
        quats,
        near[:n_near],
        near_bound[:n_near],
        near_start,
        pairs[:n_pairs],
        pair_bound[:n_pairs],
        pair_start,
    )


@dataclass(frozen=True)
class PartGeometry:
    """A part's primitives as arrays for the broad phase, in the part's frame."""

    spheres: np.ndarray  # (S, 4): centre and radius of spheres covering the part
    primitives: np.ndarray  # (P, 7): kind (BOX or CYLINDER), origin, half extents ((r, r, half length) of a cylinder)
    hull: np.ndarray  # (4,): a sphere holding all of them, the broad phase's first test


@functools.lru_cache(maxsize=256)
def _part_geometry(primitives: tuple[Primitive, ...]) -> PartGeometry:
    centers, radii = covering_spheres(primitives)
    rows = [
        (CYLINDER if pr.kind == "cylinder" else BOX, *pr.origin)
        + (tuple(np.asarray(pr.size) / 2) if pr.kind == "box" else (pr.radius, pr.radius, pr.length / 2))
        for pr in primitives
    ]
    middle = (centers.min(axis=0) + centers.max(axis=0)) / 2
    hull = np.append(middle, (np.linalg.norm(centers - middle, axis=1) + radii).max())
    return PartGeometry(np.column_stack([centers, radii]), np.array(rows, dtype=float).reshape(-1, 7), hull)


_GEOMETRY: dict[int, tuple[tuple[Primitive, ...], PartGeometry]] = {}


def part_geometry(primitives: tuple[Primitive, ...]) -> PartGeometry:
    """The broad-phase geometry of a part's primitives, looked up by the tuple's identity first.

    Hashing the primitives costs more than the rest of a new design's set-up; a part's tuple lives as
    long as its chain's cached modules, and the entry keeps it alive, so its id is not reused meanwhile.
    """
    hit = _GEOMETRY.get(id(primitives))
    if hit is not None and hit[0] is primitives:
        return hit[1]
    if len(_GEOMETRY) > 4096:
        _GEOMETRY.clear()
    geometry = _part_geometry(primitives)
    _GEOMETRY[id(primitives)] = (primitives, geometry)
    return geometry


def _robot_row(part: Part) -> tuple:
    """A part's rows of :class:`_Robot`: its joints row, hull, spheres and primitives."""
    geometry = part_geometry(part.primitives)
    moves = (part.moves_with, part.module, part.frame == "joint")
    return moves, geometry.hull, geometry.spheres, geometry.primitives


_ROBOT_ROWS = RowTable(_robot_row, ((3,), (4,), (None, 4), (None, 7)), (np.int64, float, float, float))


@dataclass
class _Robot:
    bodies: list[int]
    joints: np.ndarray  # (K, 3) per part: the last joint it moves with, its module, whether it is a casing
    spheres: np.ndarray  # (K, S, 4) each part's PartGeometry.spheres, padded: part k's are spheres[k, :sphere_count[k]]
    sphere_count: np.ndarray  # (K,)
    primitives: np.ndarray  # (K, P, 7) PartGeometry.primitives likewise
    primitive_count: np.ndarray  # (K,)
    hulls: np.ndarray  # (K, 4) PartGeometry.hull of each part
    shapes: tuple[int, ...] = ()  # each part's collision shape
    fixed: tuple[int, ...] = ()  # the parts that never move: the first module's fixed parts (Sim._sunk)
    sunk: tuple[tuple, tuple[float, float]] = ((), (0.0, 0.0))  # ((task key, reach, poses), Sim._sunk's answer)


@kernel
def _checked(joints: np.ndarray, a: int, b: int) -> bool:
    """Whether parts ``a`` and ``b`` (rows of :class:`_Robot` ``joints``) are checked for self-collision.

    Skipped: parts rigid with each other (same moving body), whose distance never changes; a
    joint's casing, coaxial with the joint, against the parts riding that joint's flange, whose
    distance is fixed by the assembly too; and parts of the same module, which the module's design
    keeps clear at every twist slot and joint angle (our box/cylinder envelopes over-approximate the
    nested twist unit, casing and link clamp there). Every other pair of parts is checked.
    """
    if joints[a, 0] == joints[b, 0] or joints[a, 1] == joints[b, 1]:
        return False
    lo, hi = (a, b) if joints[a, 0] < joints[b, 0] else (b, a)  # lo: the part nearer the base
    return not (joints[lo, 2] and joints[lo, 1] == joints[hi, 0])
