"""Multi-start numerical inverse kinematics, batched over TSLs and seeds in numpy.

Written by hand because neither PyBullet's IK (one seed per call, ~55 % convergence on orientation
targets) nor the other listed libraries solve thousands of small problems per second: here every
(TSL, seed) pair is one row of a batch and one damped-least-squares step moves them all at once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from moirs_gym.jit import kernel
from moirs_gym.kinematics import ArrayMemo, Chain, reach_bound
from moirs_gym.pcg import uniform, words

if TYPE_CHECKING:
    from moirs_gym.task import Task

MODE_CODES = {"position": 0, "axis": 1, "pose": 2}


@dataclass(frozen=True)
class Targets:
    """TSLs as arrays: positions (T, 3), rotations (T, 3, 3) and mode codes (T,)."""

    positions: np.ndarray
    rotations: np.ndarray
    modes: np.ndarray

    @classmethod
    def from_task(cls, task: Task) -> Targets:
        """The arrays of a task's TSLs, in the task's order (the kernels take no Python objects)."""
        return cls(
            positions=np.array([t.position for t in task.tsls], dtype=float),
            rotations=np.array([t.rotation() for t in task.tsls], dtype=float),
            modes=np.array([MODE_CODES[t.mode] for t in task.tsls], dtype=np.int64),
        )

    def __len__(self) -> int:
        return len(self.positions)


@dataclass
class IKResult:
    """Solutions of every (TSL, seed) problem: q (T, S, n), errors (T, S) and converged (T, S)."""

    q: np.ndarray
    position_error: np.ndarray  # metres
    angle_error: np.ndarray  # radians (0 for position mode)
    converged: np.ndarray
    iterations: int


@kernel
def _fk_tool(
    jf: np.ndarray,
    lf: np.ndarray,
    base: np.ndarray,
    q: np.ndarray,
    zs: np.ndarray,
    ps: np.ndarray,
    tool: np.ndarray,
    j: np.ndarray,
    f: np.ndarray,
) -> None:
    """tool0 (4x4 into ``tool``) and each joint's axis z_i and origin p_i (into ``zs``, ``ps``); ``j`` and
    ``f`` (4, 4) are scratch space."""
    n = q.shape[0]
    t = tool
    t[:, :] = base
    for i in range(n):
        for r in range(3):
            for c in range(4):
                j[r, c] = t[r, 0] * jf[i, 0, c] + t[r, 1] * jf[i, 1, c] + t[r, 2] * jf[i, 2, c]
            j[r, 3] += t[r, 3]
        cq, sq = np.cos(q[i]), np.sin(q[i])
        for r in range(3):
            zs[i, r] = j[r, 2]
            ps[i, r] = j[r, 3]
            f[r, 0] = cq * j[r, 0] + sq * j[r, 1]
            f[r, 1] = -sq * j[r, 0] + cq * j[r, 1]
            f[r, 2] = j[r, 2]
            f[r, 3] = j[r, 3]
        for r in range(3):
            for c in range(4):
                t[r, c] = f[r, 0] * lf[i, 0, c] + f[r, 1] * lf[i, 1, c] + f[r, 2] * lf[i, 2, c]
            t[r, 3] += f[r, 3]


@kernel
def _measure_one(tool: np.ndarray, pos_t: np.ndarray, rot_t: np.ndarray, mode: int) -> tuple[float, float]:
    """Position error (m) and angle error (rad) of tool0 against one TSL; the angle counts in axis (1) and
    pose (2) mode only."""
    dx, dy, dz = pos_t[0] - tool[0, 3], pos_t[1] - tool[1, 3], pos_t[2] - tool[2, 3]
    perr = np.sqrt(dx * dx + dy * dy + dz * dz)
    aerr = 0.0
    if mode == 1:
        cos = tool[0, 2] * rot_t[0, 2] + tool[1, 2] * rot_t[1, 2] + tool[2, 2] * rot_t[2, 2]
        aerr = np.arccos(min(1.0, max(-1.0, cos)))
    elif mode == 2:
        tr = 0.0
        for a in range(3):
            for b in range(3):
                tr += tool[b, a] * rot_t[b, a]
        aerr = np.arccos(min(1.0, max(-1.0, (tr - 1.0) / 2.0)))
    return perr, aerr


@kernel
def _cross(a0: float, a1: float, a2: float, b0: float, b1: float, b2: float) -> tuple[float, float, float]:
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@kernel
def _solve_batch(
    jf: np.ndarray,
    lf: np.ndarray,
    base: np.ndarray,
    pos_t: np.ndarray,
    rot_t: np.ndarray,
    modes: np.ndarray,
    entropy: np.ndarray,
    seeds: int,
    first_joint: np.ndarray,
    reach: float,
    lo: np.ndarray,
    hi: np.ndarray,
    tol_p: float,
    tol_a: float,
    max_iter: int,
    damping: float,
    w: float,
    max_step: float,
    enough: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Every start of every TSL in turn; a TSL stops once ``enough`` starts have converged, and once one TSL
    has failed the others stop at their first success. A TSL farther than ``reach`` from ``first_joint``
    (the first joint's origin) gets a single start. The ``seeds`` starts of each TSL are uniform in the
    joint limits, drawn from ``np.random.default_rng(entropy)`` (``entropy``: :func:`moirs_gym.pcg.words`).
    Returns q, the errors, whether each start converged and the iterations run."""
    n_t, n_s, n = pos_t.shape[0], seeds, lo.shape[0]
    # rng.uniform(lo, hi, (n_t, n_s, n)), draw for draw: lo + (hi - lo) * rng.random(...)
    q_out = uniform(entropy, n_t * n_s * n).reshape((n_t, n_s, n))
    for ti in range(n_t):
        for si in range(n_s):
            for r in range(n):
                q_out[ti, si, r] = lo[r] + (hi[r] - lo[r]) * q_out[ti, si, r]
    converged = np.zeros((n_t, n_s), dtype=np.bool_)
    perr_out = np.full((n_t, n_s), np.inf)
    aerr_out = np.full((n_t, n_s), np.inf)
    iters = 0
    zs = np.empty((n, 3))
    ps = np.empty((n, 3))
    tool = np.empty((4, 4))
    j_scratch = np.empty((4, 4))
    f_scratch = np.empty((4, 4))
    jac = np.empty((6, n))
    e = np.empty(6)
    a = np.empty((n, n))
    g = np.empty(n)
    lam2 = damping * damping
    failed = False
    for ti in range(n_t):
        found = 0
        mode = modes[ti]
        need = 1 if failed else enough
        dx, dy, dz = pos_t[ti, 0] - first_joint[0], pos_t[ti, 1] - first_joint[1], pos_t[ti, 2] - first_joint[2]
        for si in range(1 if np.sqrt(dx * dx + dy * dy + dz * dz) > reach else n_s):
            if found >= need:
                break
            q = q_out[ti, si]
            best = np.inf
            stall = 0
            for _ in range(max_iter):
                iters += 1
                _fk_tool(jf, lf, base, q, zs, ps, tool, j_scratch, f_scratch)
                perr, aerr = _measure_one(tool, pos_t[ti], rot_t[ti], mode)
                perr_out[ti, si], aerr_out[ti, si] = perr, aerr
                if perr <= tol_p and aerr <= tol_a:
                    converged[ti, si] = True
                    found += 1
                    break
                score = perr + w * aerr
                if score < best * 0.999:
                    best = score
                    stall = 0
                else:
                    stall += 1
                    if stall >= 6:
                        break
                for r in range(3):
                    e[r] = pos_t[ti, r] - tool[r, 3]
                    e[3 + r] = 0.0
                zt0, zt1, zt2 = tool[0, 2], tool[1, 2], tool[2, 2]
                if mode == 1:
                    for r in range(3):
                        e[3 + r] = w * (rot_t[ti, r, 2] - tool[r, 2])
                elif mode == 2:
                    for k in range(3):
                        c0, c1, c2 = _cross(
                            tool[0, k], tool[1, k], tool[2, k], rot_t[ti, 0, k], rot_t[ti, 1, k], rot_t[ti, 2, k]
                        )
                        e[3] += 0.5 * w * c0
                        e[4] += 0.5 * w * c1
                        e[5] += 0.5 * w * c2
                for i in range(n):
                    v0, v1, v2 = _cross(
                        zs[i, 0],
                        zs[i, 1],
                        zs[i, 2],
                        tool[0, 3] - ps[i, 0],
                        tool[1, 3] - ps[i, 1],
                        tool[2, 3] - ps[i, 2],
                    )
                    jac[0, i], jac[1, i], jac[2, i] = v0, v1, v2
                    if mode == 0:
                        jac[3, i] = jac[4, i] = jac[5, i] = 0.0
                    elif mode == 1:
                        r0, r1, r2 = _cross(zs[i, 0], zs[i, 1], zs[i, 2], zt0, zt1, zt2)
                        jac[3, i], jac[4, i], jac[5, i] = w * r0, w * r1, w * r2
                    else:
                        jac[3, i], jac[4, i], jac[5, i] = w * zs[i, 0], w * zs[i, 1], w * zs[i, 2]
                # (J^T J + lambda^2 I) dq = J^T e, by Cholesky (n <= 6).
                for r in range(n):
                    s = 0.0
                    for k in range(6):
                        s += jac[k, r] * e[k]
                    g[r] = s
                    for c in range(r + 1):
                        s = 0.0
                        for k in range(6):
                            s += jac[k, r] * jac[k, c]
                        a[r, c] = s
                    a[r, r] += lam2
                for r in range(n):
                    for c in range(r + 1):
                        s = a[r, c]
                        for k in range(c):
                            s -= a[r, k] * a[c, k]
                        a[r, c] = np.sqrt(s) if r == c else s / a[c, c]
                for r in range(n):
                    s = g[r]
                    for k in range(r):
                        s -= a[r, k] * g[k]
                    g[r] = s / a[r, r]
                for r in range(n - 1, -1, -1):
                    s = g[r]
                    for k in range(r + 1, n):
                        s -= a[k, r] * g[k]
                    g[r] = s / a[r, r]
                norm = 0.0
                for r in range(n):
                    norm += g[r] * g[r]
                norm = np.sqrt(norm)
                scale = 1.0 if norm <= max_step else max_step / norm
                for r in range(n):
                    v = q[r] + scale * g[r]
                    if hi[r] - lo[r] >= 2.0 * np.pi - 1e-9:
                        # A joint whose range is the whole circle: wrap, as the joint itself does. The
                        # remainder of an offset already in [0, 2 pi) is the offset itself: no fmod then.
                        off = v - lo[r]
                        v = lo[r] + (off if 0.0 <= off < 2.0 * np.pi else off % (2.0 * np.pi))
                    q[r] = min(hi[r], max(lo[r], v))
        failed = failed or found == 0
    return q_out, perr_out, aerr_out, converged, iters


# The first joint's origin (``base`` @ ``joint``, its position): a task has one base and the library ~20 first joints.
_first_joint = ArrayMemo(lambda base, joint: (base @ joint)[:3, 3])


def solve(
    chain: Chain,
    targets: Targets,
    entropy: int,
    seeds: int = 16,
    enough: int | None = None,
    tol_position: float = 0.005,
    tol_angle: float = np.radians(3.0),
    max_iterations: int = 60,
    base: np.ndarray | None = None,
    damping: float = 0.03,
    ang_weight: float = 0.3,
    max_step: float = 0.6,
) -> IKResult:
    """Damped least squares from up to ``seeds`` random starts per TSL, drawn uniformly in the joint limits
    by ``np.random.default_rng(entropy)`` (an integer in [0, 2**64)).

    A TSL stops once ``enough`` starts have converged (default: all of them may run); a start stops
    when within tolerance or after 6 steps without improvement, so an unreachable TSL is cheap. Once a
    TSL has failed (the design is then infeasible), later TSLs stop at their first success, and TSLs
    farther than the arm can reach get a single start.
    """
    base = np.eye(4) if base is None else np.asarray(base, dtype=float)
    # A TSL beyond the arm's reach gets a single start: enough for a graded "closest attempt".
    first_joint, reach = _first_joint(base, chain.joint_fixed[0]), reach_bound(chain) + tol_position
    modes = np.asarray(targets.modes, dtype=np.int64)
    q, perr, aerr, converged, iters = _solve_batch(
        chain.joint_fixed, chain.link_fixed, base,
        targets.positions, targets.rotations, modes, words(entropy), seeds, first_joint, reach,
        chain.joint_lower, chain.joint_upper, tol_position, tol_angle, max_iterations, damping,
        ang_weight, max_step, seeds if enough is None else enough,
    )  # fmt: skip
    return IKResult(q=q, position_error=perr, angle_error=aerr, converged=converged, iterations=int(iters))
