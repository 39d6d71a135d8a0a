"""The evaluator's forward kinematics and static torques of candidate configurations, compiled.

The same equations as :func:`moirs_gym.kinematics.forward`, ``Frames.part_frames`` and
:func:`moirs_gym.kinematics.gravity_torques` (which stay the reference, numpy and readable), in numba
kernels over a batch: for the handful of IK solutions of one design numpy's per-call overhead is most
of the cost. Tests hold the two to each other (to rounding: numpy's matrix products go through BLAS,
whose sums are ordered differently).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from moirs_gym.jit import kernel
from moirs_gym.kinematics import _FRAME_ORDER, GRAVITY, Chain, RowTable

if TYPE_CHECKING:
    from moirs_gym.ik import IKResult

UNREACHED_ANGLE_WEIGHT = 0.3  # m per rad: how an unreached TSL's closest attempt weighs its angle error


@kernel
def _pose(
    jf: np.ndarray,
    lf: np.ndarray,
    base: np.ndarray,
    q: np.ndarray,
    codes: np.ndarray,
    local: np.ndarray,
    mass_com: np.ndarray,
    payload: float,
    frames: np.ndarray,
    cur: np.ndarray,
    moment: np.ndarray,
    poses: np.ndarray,
    tau: np.ndarray,
) -> None:
    """One configuration ``q`` (n,): its part poses into ``poses`` (K, 4, 4), joint torques into ``tau`` (n,).

    ``codes``, ``local`` and ``mass_com`` are a chain's :class:`Tables`; ``frames`` (3n, 4, 4), ``cur``
    (4, 4) and ``moment`` (3,) are scratch space.
    """
    n = q.shape[0]
    cur[:, :] = base
    for i in range(n):
        frames[i] = cur  # In_i, then J_i and F_i, numbered as kinematics._part_index does
        jnt = frames[n + i]
        for r in range(3):
            for c in range(4):
                jnt[r, c] = cur[r, 0] * jf[i, 0, c] + cur[r, 1] * jf[i, 1, c] + cur[r, 2] * jf[i, 2, c]
            jnt[r, 3] += cur[r, 3]
        jnt[3, 3] = 1.0
        cq, sq = np.cos(q[i]), np.sin(q[i])
        fl = frames[2 * n + i]
        for r in range(3):
            fl[r, 0] = cq * jnt[r, 0] + sq * jnt[r, 1]
            fl[r, 1] = -sq * jnt[r, 0] + cq * jnt[r, 1]
            fl[r, 2] = jnt[r, 2]
            fl[r, 3] = jnt[r, 3]
        fl[3, 3] = 1.0
        for r in range(3):
            for c in range(4):
                cur[r, c] = fl[r, 0] * lf[i, 0, c] + fl[r, 1] * lf[i, 1, c] + fl[r, 2] * lf[i, 2, c]
            cur[r, 3] += fl[r, 3]
    for k in range(codes.shape[0]):
        f = frames[codes[k, 0] * n + codes[k, 1]]
        for r in range(3):
            for c in range(4):
                poses[k, r, c] = f[r, 0] * local[k, 0, c] + f[r, 1] * local[k, 1, c] + f[r, 2] * local[k, 2, c]
            poses[k, r, 3] += f[r, 3]
        poses[k, 3, :] = 0.0
        poses[k, 3, 3] = 1.0
    # Joint i holds every part that moves with it or a later joint, and the payload at tool0 (cur).
    for i in range(n):
        total = payload
        for r in range(3):
            moment[r] = payload * cur[r, 3]
        for k in range(codes.shape[0]):
            if codes[k, 2] >= i:
                mass = mass_com[k, 0]
                total += mass
                for r in range(3):
                    com = (
                        poses[k, r, 0] * mass_com[k, 1]
                        + poses[k, r, 1] * mass_com[k, 2]
                        + poses[k, r, 2] * mass_com[k, 3]
                    )
                    moment[r] += mass * (com + poses[k, r, 3])
        jnt = frames[n + i]
        rx = moment[0] - total * jnt[0, 3]
        ry = moment[1] - total * jnt[1, 3]
        tau[i] = GRAVITY * (jnt[0, 2] * ry - jnt[1, 2] * rx)


@kernel
def _candidates(
    converged: np.ndarray,
    perr: np.ndarray,
    aerr: np.ndarray,
    q: np.ndarray,
    jf: np.ndarray,
    lf: np.ndarray,
    base: np.ndarray,
    codes: np.ndarray,
    local: np.ndarray,
    mass_com: np.ndarray,
    payload: float,
    nominal: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The candidate solutions of every TSL and their poses, torques and order of preference.

    A TSL's candidates are its converged IK solutions or, when none converged, its closest attempt.
    Returns the candidates' start index (B,), the first candidate of each TSL (T + 1,), part poses
    (B, K, 4, 4), torques (B, n), whether within the nominal torques (B,), and per TSL its candidates
    (global indices) in order of preference: within the torque limits first, then least sum of squared
    torques (ties keep the order of the starts, as a stable sort).
    """
    n_t, n_s, n = q.shape
    rows = np.empty(n_t * n_s, dtype=np.int64)
    start = np.zeros(n_t + 1, dtype=np.int64)
    count = 0
    for t in range(n_t):
        for s in range(n_s):
            if converged[t, s]:
                rows[count] = s
                count += 1
        if count == start[t]:  # unreached: the attempt of least position + weighted angle error
            best, pick = np.inf, 0
            for s in range(n_s):
                score = perr[t, s] + UNREACHED_ANGLE_WEIGHT * aerr[t, s]
                if np.isfinite(score) and score < best:
                    best, pick = score, s
            rows[count] = pick
            count += 1
        start[t + 1] = count
    rows = rows[:count]
    poses = np.zeros((count, codes.shape[0], 4, 4))
    tau = np.empty((count, n))
    within = np.empty(count, dtype=np.bool_)
    effort = np.empty(count)
    frames = np.zeros((3 * n, 4, 4))
    cur, moment = np.empty((4, 4)), np.empty(3)
    for t in range(n_t):
        for b in range(start[t], start[t + 1]):
            _pose(
                jf,
                lf,
                base,
                q[t, rows[b]],
                codes,
                local,
                mass_com,
                payload,
                frames,
                cur,
                moment,
                poses[b],
                tau[b],
            )
            within[b] = True
            effort[b] = 0.0
            for i in range(n):
                within[b] = within[b] and abs(tau[b, i]) <= nominal[i]
                effort[b] += tau[b, i] * tau[b, i]
    order = np.arange(count)
    for t in range(n_t):  # insertion sort of each TSL's few candidates (stable)
        for j in range(start[t] + 1, start[t + 1]):
            cand = order[j]
            m = j
            while m > start[t] and _prefer(within, effort, cand, order[m - 1]):
                order[m] = order[m - 1]
                m -= 1
            order[m] = cand
    return rows, start, poses, tau, within, order


@kernel
def _prefer(within: np.ndarray, effort: np.ndarray, a: int, b: int) -> bool:
    """Whether candidate ``a`` comes strictly before ``b``: within the torque limits first, then less effort."""
    if within[a] != within[b]:
        return within[a]
    return effort[a] < effort[b]


@dataclass(frozen=True)
class Tables:
    """A chain's per-part arrays for the kernels."""

    codes: np.ndarray  # (K, 3): the part's frame (0 input, 1 joint, 2 flange), module, last joint it moves with
    local: np.ndarray  # (K, 4, 4) its placement in that frame
    mass_com: np.ndarray  # (K, 4): its mass and centre of mass (in the part frame)


_ROWS = RowTable(
    lambda part: ((_FRAME_ORDER[part.frame], part.module, part.moves_with), part.local, (part.mass, *part.com)),
    ((3,), (4, 4), (4,)),
    (np.int64, float, float),
)


@functools.lru_cache(maxsize=512)
def tables(chain: Chain) -> Tables:
    """The chain's per-part arrays, gathered from rows kept per part (cached per chain)."""
    return Tables(*_ROWS.of(chain.parts))


def candidates(chain: Chain, ik: IKResult, base: np.ndarray, payload_kg: float) -> tuple[np.ndarray, ...]:
    """:func:`_candidates` of an :class:`moirs_gym.ik.IKResult`."""
    t = tables(chain)
    return _candidates(
        ik.converged,
        ik.position_error,
        ik.angle_error,
        ik.q,
        chain.joint_fixed,
        chain.link_fixed,
        base,
        t.codes,
        t.local,
        t.mass_com,
        float(payload_kg),
        chain.torque_nominal,
    )
