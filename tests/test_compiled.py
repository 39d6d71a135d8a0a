"""The evaluator's compiled paths against independent references: PyBullet's own quaternion-to-matrix, the
numpy kinematics, and PyBullet asked about every pair of bodies without the broad phase."""

from __future__ import annotations

import itertools

import numpy as np
import trimesh

from moirs_gym.bullet import pybullet
from moirs_gym.compiled import candidates
from moirs_gym.design import Design, random_design
from moirs_gym.ik import IKResult
from moirs_gym.kinematics import build_chain, forward, gravity_torques, rot_x, rot_z, rpy_matrix
from moirs_gym.sim import Sim, matrix_to_quaternion
from moirs_gym.task import BASE_DEPTH, task_from_dict


def _half_turns(rng: np.random.Generator, count: int) -> np.ndarray:
    """Rotations by exactly pi about random axes, axis-aligned ones and ones built from joint frames."""
    axes = rng.normal(size=(count, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    turns = [2 * np.outer(a, a) - np.eye(3) for a in axes]
    turns += [np.diag(d) for d in ([1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0])]
    turns += [(rot_z(t) @ rot_x(np.pi) @ rot_z(-t))[:3, :3] for t in rng.uniform(-np.pi, np.pi, count)]
    return np.array(turns)


def test_quaternions_rebuild_their_rotations_in_pybullet_even_near_half_turns(bullet):
    rng = np.random.default_rng(3)
    q = rng.normal(size=(300, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    general = np.array([np.reshape(bullet.getMatrixFromQuaternion(v.tolist()), (3, 3)) for v in q])
    turns = _half_turns(rng, 100)
    near = turns @ np.array([rot_x(e)[:3, :3] for e in rng.choice([1e-12, 1e-9, 1e-6, 1e-3], len(turns))])
    for rotations in (general, turns, near):
        quats = matrix_to_quaternion(rotations)
        assert (quats[:, 3] >= 0).all()
        back = np.array([np.reshape(pybullet.getMatrixFromQuaternion(v.tolist()), (3, 3)) for v in quats])
        # The components come from square roots of the diagonal: good to ~sqrt(machine epsilon).
        np.testing.assert_allclose(back, rotations, rtol=0, atol=1e-7)


def test_candidates_poses_torques_and_order_equal_the_numpy_reference():
    """compiled.candidates: the converged starts of each TSL (else its closest attempt), their part poses and
    torques as kinematics computes them, and their order (within torque limits first, then least effort)."""
    rng = np.random.default_rng(4)
    for _ in range(150):
        chain = build_chain(random_design(rng))
        q = rng.uniform(-np.pi, np.pi, (3, 6, chain.dof))
        converged = rng.random((3, 6)) < 0.5
        converged[0] = False  # an unreached TSL: its closest attempt stands for it
        perr, aerr = rng.random((3, 6)), rng.random((3, 6))
        perr[0, 1] = np.inf  # a start that never ran
        ik = IKResult(q=q, position_error=perr, angle_error=aerr, converged=converged, iterations=0)
        base = np.block([[rpy_matrix(rng.uniform(-1, 1, 3)), rng.normal(size=(3, 1))], [np.zeros((1, 3)), 1.0]])
        rows, start, poses, tau, within, order = candidates(chain, ik, base, 0.7)
        for t in range(3):
            block = slice(start[t], start[t + 1])
            score = perr[t] + 0.3 * aerr[t]
            expected = np.flatnonzero(converged[t]) if converged[t].any() else [np.argmin(score)]
            np.testing.assert_array_equal(rows[block], expected)
            frames = forward(chain, q[t, rows[block]], base)
            np.testing.assert_allclose(poses[block], frames.part_frames(chain), rtol=0, atol=1e-12)
            np.testing.assert_allclose(tau[block], gravity_torques(chain, frames, 0.7), rtol=0, atol=1e-11)
            np.testing.assert_array_equal(within[block], (np.abs(tau[block]) <= chain.torque_nominal).all(-1))
            preferred = np.lexsort(((tau[block] ** 2).sum(-1), ~within[block]))
            np.testing.assert_array_equal(order[block] - start[t], preferred)


def _cell(rng: np.random.Generator, n_boxes: int, floor: bool, mesh: str | None = None) -> dict:
    """A task of random boxes, some turned about z, around the robot (and a mesh obstacle, a tray)."""
    boxes = [
        {
            "type": "box",
            "center": rng.uniform([-0.7, -0.7, 0.0], [0.7, 0.7, 0.7]).tolist(),
            "size": rng.uniform(0.05, 0.3, 3).tolist(),
            "rpy_deg": [0.0, 0.0, float(rng.choice([0.0, rng.uniform(0, 90)]))],
        }
        for _ in range(n_boxes)
    ]
    if mesh is not None:
        boxes.append({"type": "mesh", "file": mesh, "center": rng.uniform([-0.5, -0.5, 0.1], [0.5, 0.5, 0.5]).tolist()})
    return {
        "name": f"cell-{rng.integers(1 << 30)}",
        "tsls": [{"position": [0.4, 0.0, 0.3]}],
        "obstacles": boxes,
        "floor": floor,
    }


def _reference_pairs(chain) -> list[tuple[int, int]]:
    """The self-collision rule of docs/evaluator.md, written out pair by pair."""
    pairs = []
    for a, b in itertools.combinations(range(len(chain.parts)), 2):
        pa, pb = chain.parts[a], chain.parts[b]
        if pa.moves_with == pb.moves_with or pa.module == pb.module:
            continue
        lo, hi = (pa, pb) if pa.moves_with < pb.moves_with else (pb, pa)
        if lo.frame == "joint" and lo.module == hi.moves_with:
            continue
        pairs.append((a, b))
    return pairs


def _brute_force(sim: Sim, chain, poses: np.ndarray, reach: float) -> np.ndarray:
    """Obstacle, floor and self distances (capped at ``reach``) from every query, no broad phase."""
    robot = sim._robot(chain)
    out = np.full((len(poses), 3), reach)
    for b, pose in enumerate(poses):
        for k, body in enumerate(robot.bodies):
            pybullet.resetBasePositionAndOrientation(
                body, pose[k, :3, 3].tolist(), matrix_to_quaternion(pose[k, :3, :3]).tolist(), sim.client._client
            )
        obstacles = [body for body in (sim.obstacle_body, *sim.mesh_bodies) if body is not None]
        for k, part in enumerate(chain.parts):
            # The first module's fixed parts stand on the floor, a table or a wall: they count only inside one.
            counts = (lambda d: True) if part.moves_with >= 0 else (lambda d: d < -BASE_DEPTH)
            for body in obstacles:  # every link of each
                for pt in pybullet.getClosestPoints(robot.bodies[k], body, reach, physicsClientId=sim.client._client):
                    out[b, 0] = min(out[b, 0], pt[8]) if counts(pt[8]) else out[b, 0]
            if sim.floor:
                for pt in pybullet.getClosestPoints(
                    robot.bodies[k], sim.floor_body, reach, physicsClientId=sim.client._client
                ):
                    out[b, 1] = min(out[b, 1], pt[8]) if counts(pt[8]) else out[b, 1]
        for a, c in _reference_pairs(chain):
            for pt in pybullet.getClosestPoints(
                robot.bodies[a], robot.bodies[c], reach, physicsClientId=sim.client._client
            ):
                out[b, 2] = min(out[b, 2], pt[8])
    return out


def test_clearance_equals_every_query_without_the_broad_phase(tmp_path):
    """The broad phase skips only queries that cannot change a distance: the same figures as asking PyBullet
    about every part against every obstacle (compound links of up to 16, mesh bodies), the floor and every
    checked part."""
    tray = trimesh.creation.box(extents=(0.3, 0.3, 0.12))
    tray.update_faces(tray.face_normals[:, 2] < 0.5)  # open at the top: a concave mesh
    tray.export(tmp_path / "tray.stl")
    rng = np.random.default_rng(5)
    sim = Sim()
    compared = near = 0
    try:
        for i in range(12):
            mesh = "tray.stl" if i % 3 == 1 else None
            d = _cell(rng, int(rng.integers(0, 16 if i < 6 else 50)), floor=i % 4 != 3, mesh=mesh)
            task = task_from_dict(d, base_dir=tmp_path)
            sim.set_task(task)
            for _ in range(6):
                chain = build_chain(random_design(rng))
                frames = forward(chain, rng.uniform(-np.pi, np.pi, (4, chain.dof)), task.base_matrix())
                for cap in (0.02, 0.07):
                    clr = sim.clearance(chain, frames, cap)
                    found = np.column_stack([clr.obstacles, clr.floor, clr.self])
                    expected = _brute_force(sim, chain, frames.part_frames(chain), cap)
                    np.testing.assert_array_equal(found, expected)
                    check = sim.clearance(chain, frames, cap, stop_below=0.02)
                    np.testing.assert_array_equal(check.minimum >= 0.02, expected.min(axis=1) >= 0.02)
                    compared += 1
                    near += int((expected < cap).sum())
    finally:
        sim.close()
    assert compared == 144 and near > 200  # plenty of configurations near or in something


def test_a_fixed_part_s_depth_follows_the_poses_given_not_the_first_call_s():
    """Sim.measure takes any poses: the same chain and task with its fixed parts 5 cm lower sinks them into the
    floor (the moving parts where they were: a feasible design's solution of case I-A, clear of everything)."""
    from moirs_gym.evaluator import evaluate
    from moirs_gym.task import load_task

    task = load_task("case-I-A")
    design = "H1-H3(-15,S1)-L2(-15)-L4(45,S2)"
    e = evaluate(design, task)
    chain = build_chain(Design.parse(design))
    fixed = [k for k, part in enumerate(chain.parts) if part.moves_with < 0]
    sim = Sim()
    try:
        sim.set_task(task)
        poses = forward(chain, np.array([e.tsls[0].q]), task.base_matrix()).part_frames(chain)
        lower = poses.copy()
        lower[:, fixed, 2, 3] -= 0.05
        standing, sunk, again = (sim.measure(chain, p, 0.1).floor[0] for p in (poses, lower, poses))
        assert e.feasible and fixed and standing > 0 and sunk < -0.04 and again == standing, (standing, sunk)
        fresh = Sim()
        fresh.set_task(task)
        assert fresh.measure(chain, lower, 0.1).floor[0] == sunk
        fresh.close()
    finally:
        sim.close()
