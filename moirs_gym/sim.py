"""One thin PyBullet wrapper that owns its client: obstacles as one body, robot parts, distances.

The evaluator poses robot parts from numpy forward kinematics instead of loading a URDF per design:
building a PyBullet multibody costs ~3 ms (and ``removeBody`` reuse corrupts PyBullet's dynamics
queries), while re-posing pooled single-part bodies costs microseconds. Dynamics queries (inverse
dynamics along a path) load the real URDF in a client reset for each robot: see
:func:`inverse_dynamics`.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import numpy as np

from moirs_gym.bullet import BulletClient, capture_c_output
from moirs_gym.bullet import pybullet as p
from moirs_gym.geometry import Primitive
from moirs_gym.jit import kernel
from moirs_gym.kinematics import Chain, Frames, rpy_matrix
from moirs_gym.task import MESH, Obstacle, Task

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
# Below this w a rotation is near a half turn, where 4wx = m21 - m12 (etc.) no longer gives x's sign.
HALF_TURN_W = 1e-3


def matrix_to_quaternion(r: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> quaternions (..., 4) as PyBullet's (x, y, z, w), w >= 0."""
    r = np.asarray(r, dtype=float)
    return _quaternions(np.ascontiguousarray(r.reshape(-1, 3, 3))).reshape(r.shape[:-2] + (4,))


@kernel
def _quaternions(rotations):
    out = np.empty((rotations.shape[0], 4))
    for i in range(rotations.shape[0]):
        _quaternion(rotations[i], out[i])
    return out


@kernel
def _quaternion(m, out):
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
        self._obstacle_boxes = np.zeros((0, 2, 3))
        self.resets = 0  # client resets that freed dead shapes (see MAX_DEAD_SHAPES)

    def _forget_bodies(self) -> None:
        """Drop every cached body and shape id (the client holds none after a reset)."""
        self._shapes: dict[tuple, int] = {}
        self._pool: dict[int, list[int]] = {}
        self._robots: dict[str, _Robot] = {}
        self.obstacle_body: int | None = None
        self.floor_body: int | None = None  # one floor for every task that has one
        self.mesh_bodies: list[int] = []  # one static body per mesh obstacle (see _mesh_body)
        self._obstacle_shapes = 0  # collision shapes of the current obstacle body
        self._dead_shapes = 0  # shapes of removed obstacle bodies, still held by PyBullet
        self._mesh_shapes: dict[tuple, int] = {}  # (sha256, scale) -> a static concave mesh shape
        self._mesh_triangles = 0  # held by those shapes

    def close(self) -> None:
        self.client.disconnect()

    # -- obstacles -------------------------------------------------------------------------------
    def set_task(self, task: Task) -> None:
        """Build the task's obstacles as one static body of compound shapes (the floor as another); no-op
        for the same task.

        Compound shapes of up to 16 obstacles, not one link per obstacle: building and removing a
        49-link multibody took ~3 ms a task, which dominated environments that switch cells every
        episode.
        """
        key = task.key()
        if key == self._task_key:
            return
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
        prims = []
        for o in task.obstacles:
            if o.type == MESH:
                self.mesh_bodies.append(self._mesh_body(o))
                continue
            params = {"origin": o.center, "quat": obstacle_quaternion(o)}
            if o.type == "box":
                params["size"] = o.size
            else:
                params["radius"] = o.radius
            if o.type == "cylinder":
                params["length"] = o.length
            prims.append((o.type, params))
        self._obstacle_boxes = obstacle_aabbs(task.obstacles)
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
        self._task_key = key

    def _mesh_body(self, o: Obstacle) -> int:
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
            mesh = mesh_of(o.file, o.sha256)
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
        """Pooled bodies, spheres and checked pairs of a chain (cached by the chain's name)."""
        robot = self._robots.get(chain.name)
        if robot is not None:
            return robot
        taken: dict[int, int] = {}
        bodies, spheres = [], []
        for part in chain.parts:
            shape = self._shape(part.primitives)
            pool = self._pool.setdefault(shape, [])
            i = taken.get(shape, 0)
            if i == len(pool):
                pool.append(self.client.createMultiBody(baseMass=0, baseCollisionShapeIndex=shape))
            taken[shape] = i + 1
            bodies.append(pool[i])
            spheres.append(covering_spheres(part.primitives))
        n_parts = len(chain.parts)
        owner = np.repeat(np.arange(n_parts), [len(r) for _, r in spheres])
        checked = np.zeros((n_parts, n_parts), dtype=bool)
        pairs = np.array(self_pairs(chain), dtype=int).reshape(-1, 2)
        checked[pairs[:, 0], pairs[:, 1]] = True
        # Every sphere pair of every checked part pair, and which part pair it belongs to.
        sa, sb = np.nonzero(checked[owner][:, owner])
        pair_id = np.full((n_parts, n_parts), -1)
        pair_id[pairs[:, 0], pairs[:, 1]] = np.arange(len(pairs))
        robot = _Robot(
            bodies=bodies,
            movable=np.array([part.moves_with >= 0 for part in chain.parts]),
            sphere_centers=np.concatenate([c for c, _ in spheres]),
            sphere_radii=np.concatenate([r for _, r in spheres]),
            sphere_owner=owner,
            pairs=pairs,
            sphere_pairs=(sa, sb),
            sphere_pair_id=pair_id[owner[sa], owner[sb]],
        )
        if len(self._robots) > 256:
            self._robots.clear()
        self._robots[chain.name] = robot
        return robot

    def clearance(self, chain: Chain, frames: Frames, cap: float, stop_below: float | None = None) -> Clearance:
        """Distances of every configuration in ``frames`` (batch of shape (B,)), each capped at ``cap``.

        The first module's fixed parts sit on the floor and are not checked against it. With
        ``stop_below`` (a yes/no check, e.g. against the safety margin) only distances under it are
        resolved and a configuration's checks stop at the first one: a configuration that passes
        reports ``stop_below`` everywhere, one that fails an upper bound of its distances.
        """
        cid = self.client._client
        robot = self._robot(chain)
        poses = frames.part_frames(chain)  # (B, K, 4, 4)
        batch, n_parts = poses.shape[:2]
        reach = cap if stop_below is None else min(cap, stop_below)  # how far distances are resolved
        quats = matrix_to_quaternion(poses[..., :3, :3])
        pa, pb = robot.pairs[:, 0], robot.pairs[:, 1]
        near_obstacle, near_floor, near_pair = _broad_phase(
            np.ascontiguousarray(poses),
            robot.sphere_centers,
            robot.sphere_radii,
            robot.sphere_owner,
            self._obstacle_boxes,
            self.floor,
            robot.movable,
            robot.sphere_pairs[0],
            robot.sphere_pairs[1],
            robot.sphere_pair_id,
            len(pa),
            reach,
        )
        out_obs = np.full(batch, reach)
        out_floor = np.full(batch, reach)
        out_self = np.full(batch, reach)
        bodies, floor = robot.bodies, self.floor_body
        obstacle_bodies = [b for b in (self.obstacle_body, *self.mesh_bodies) if b is not None]
        positions, orientations = poses[..., :3, 3].tolist(), quats.tolist()  # PyBullet parses lists fastest
        stop = -np.inf if stop_below is None else stop_below
        for b in range(batch):
            # The broad phase is conservative: a part it does not flag has nothing within reach.
            on_obstacle, on_floor = near_obstacle[b], near_floor[b] & robot.movable
            need = on_obstacle | on_floor
            need_pairs = np.flatnonzero(near_pair[b])
            placed = need.copy()
            placed[pa[need_pairs]] = True
            placed[pb[need_pairs]] = True
            for k in np.flatnonzero(placed):
                p.resetBasePositionAndOrientation(bodies[k], positions[b][k], orientations[b][k], physicsClientId=cid)
            lowest = reach
            for k in np.flatnonzero(need):
                if on_obstacle[k]:
                    for obstacle in obstacle_bodies:
                        for pt in p.getClosestPoints(bodies[k], obstacle, reach, physicsClientId=cid):
                            out_obs[b] = min(out_obs[b], pt[8])
                if on_floor[k]:
                    for pt in p.getClosestPoints(bodies[k], floor, reach, physicsClientId=cid):
                        out_floor[b] = min(out_floor[b], pt[8])
                lowest = min(out_obs[b], out_floor[b])
                if lowest < stop:
                    break
            if lowest < stop:
                continue
            for i in need_pairs:
                for pt in p.getClosestPoints(bodies[pa[i]], bodies[pb[i]], reach, physicsClientId=cid):
                    out_self[b] = min(out_self[b], pt[8])
                if out_self[b] < stop:
                    break
        return Clearance(out_obs, out_floor, out_self, reach)


@kernel
def _broad_phase(poses, s_centers, s_radii, s_owner, boxes, floor, movable, sa, sb, s_pair, n_pairs, reach):
    """Which parts may be within ``reach`` of an obstacle (AABBs) or the floor, and which checked part
    pairs may be within ``reach`` of each other, from spheres covering each part (compiled: it runs
    for every candidate configuration, and its arrays are too small for numpy to pay off)."""
    n_b, n_k = poses.shape[0], poses.shape[1]
    n_s, n_o = s_centers.shape[0], boxes.shape[0]
    near_obs = np.zeros((n_b, n_k), dtype=np.bool_)
    near_floor = np.zeros((n_b, n_k), dtype=np.bool_)
    near_pair = np.zeros((n_b, n_pairs), dtype=np.bool_)
    centers = np.empty((n_s, 3))
    for b in range(n_b):
        for s in range(n_s):
            k = s_owner[s]
            for r in range(3):
                centers[s, r] = (
                    poses[b, k, r, 0] * s_centers[s, 0]
                    + poses[b, k, r, 1] * s_centers[s, 1]
                    + poses[b, k, r, 2] * s_centers[s, 2]
                    + poses[b, k, r, 3]
                )
            rad = s_radii[s] + reach
            if floor and movable[k] and centers[s, 2] < rad:
                near_floor[b, k] = True
            if not near_obs[b, k]:
                for o in range(n_o):
                    d2 = 0.0
                    for r in range(3):
                        g = max(0.0, boxes[o, 0, r] - centers[s, r], centers[s, r] - boxes[o, 1, r])
                        d2 += g * g
                    if d2 < rad * rad:
                        near_obs[b, k] = True
                        break
        for i in range(sa.shape[0]):
            pid = s_pair[i]
            if near_pair[b, pid]:
                continue
            d2 = 0.0
            for r in range(3):
                g = centers[sa[i], r] - centers[sb[i], r]
                d2 += g * g
            lim = s_radii[sa[i]] + s_radii[sb[i]] + reach
            if d2 < lim * lim:
                near_pair[b, pid] = True
    return near_obs, near_floor, near_pair


@dataclass
class _Robot:
    bodies: list[int]
    movable: np.ndarray
    sphere_centers: np.ndarray  # (S, 3) in the owning part's frame
    sphere_radii: np.ndarray
    sphere_owner: np.ndarray
    pairs: np.ndarray  # (P, 2) part pairs checked for self-collision
    sphere_pairs: tuple[np.ndarray, np.ndarray]  # sphere indices of every sphere pair of those part pairs
    sphere_pair_id: np.ndarray  # (SP,) the part pair each sphere pair belongs to


def self_pairs(chain: Chain) -> list[tuple[int, int]]:
    """Part pairs checked for self-collision.

    Skipped: parts rigid with each other (same moving body), whose distance never changes; a
    joint's casing, coaxial with the joint, against the parts riding that joint's flange, whose
    distance is fixed by the assembly too; and parts of the same module, which the module's design
    keeps clear at every twist slot and joint angle (our box/cylinder envelopes over-approximate the
    nested twist unit, casing and link clamp there). Every other pair of parts is checked.
    """
    parts = chain.parts
    pairs = []
    for a, b in itertools.combinations(range(len(parts)), 2):
        pa, pb = parts[a], parts[b]
        if pa.moves_with == pb.moves_with or pa.module == pb.module:
            continue
        lo, hi = (pa, pb) if pa.moves_with < pb.moves_with else (pb, pa)
        if lo.frame == "joint" and lo.module == hi.moves_with:
            continue
        pairs.append((a, b))
    return pairs
