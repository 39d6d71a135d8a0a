"""The evaluator's compiled paths against independent references: PyBullet's own quaternion-to-matrix."""

from __future__ import annotations

import numpy as np

from moirs_gym.bullet import pybullet
from moirs_gym.kinematics import rot_x, rot_z
from moirs_gym.sim import matrix_to_quaternion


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
