"""Verification of a final design (SPEC §8): plan between the TSLs, time it, and check the torques.

Starting from the evaluator's chosen IK solution at each TSL, RRT-Connect (OMPL) plans a joint-space
path between consecutive TSLs; a state is valid when the robot keeps the task's safety margin δ from
the obstacles, the floor and itself (the evaluator's own PyBullet clearance). The path is simplified,
interpolated at the validity-checking resolution, time-parametrised within the actuators' speeds and
an acceleration limit, and the joint torques along it come from PyBullet's inverse dynamics on the
robot's real URDF, with velocities and accelerations.

Checking resolution: OMPL checks a motion at states ``resolution × extent`` apart (Euclidean in joint
space). We pick it so that no point of the arm moves more than 2δ between two checked states (a point
at lever arm ≤ R moves ≤ R·√n·|Δq|), so a path valid at every checked state with margin δ is also
collision-free in between (each point stays within δ of where it was checked). For the library's arms
that is a small fraction of a percent of the extent (report.md prints it); OMPL's default of 1 % would
let the tool jump several centimetres between checks.

Budget: planning and simplification stop after a number of state validity checks (OMPL termination
conditions built from a callable that reads our checker's count), with a wall-clock limit only as a
safety net, so the same command gives the same verdict and the same path on a quiet or a busy
machine (OMPL's samplers are seeded). The wall-clock times are recorded beside the counts.

Time law (``timing="toppra"``, the default): each segment, rest to rest between TSLs, is timed
time-optimally along a cubic spline through its waypoints (where the spline stays collision-free,
else through the waypoints themselves) within the actuators' speeds and ``torque_share × τ_nom``
(:func:`time_optimal`); a segment toppra cannot time falls back to trapezoids and says so in its
``timing``. ``timing="trapezoid"``: the path stops at each simplified vertex; each straight piece
follows a synchronised trapezoidal profile, every joint within ``speed_scale × velocity_limit`` and an
acceleration limit ``velocity_limit × speed_scale / accel_time`` (``accel_time`` = 0.25 s by default).
"""

from __future__ import annotations

import dataclasses
import math
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from moirs_gym.bullet import BulletClient, capture_c_output
from moirs_gym.bullet import pybullet as p
from moirs_gym.design import Design
from moirs_gym.errors import InputError
from moirs_gym.evaluator import Evaluation, evaluate, torque_objective
from moirs_gym.files import scratch_dir
from moirs_gym.kinematics import Chain, forward
from moirs_gym.limits import check_count
from moirs_gym.sim import Sim
from moirs_gym.task import Task, as_task
from moirs_gym.urdf import as_chain, write_urdf

if TYPE_CHECKING:
    from numpy.typing import ArrayLike
    from ompl.base import PlannerTerminationCondition, State

CAP_EXTRA = 0.005  # the validity checker measures distances only up to δ + this (enough to decide)
# Planning budget per segment, in validity checks: case I-A's hardest segment needs ~16,000.
DEFAULT_PLANNING_CHECKS = 100_000
DEFAULT_SIMPLIFY_CHECKS = 20_000
TIMINGS = ("toppra", "trapezoid")
# toppra's torque bound as a share of tau_nom: the constraints hold at its grid points, the headroom
# covers the samples in between (the time-optimal path runs at its bound)
TORQUE_SHARE = 0.95
TOPPRA_GRIDPOINTS = 400  # toppra's discretisation of each segment's path (its constraints hold there)
DEFAULT_TIME_LIMIT = 600.0  # s per segment: a safety net against a stuck run, not the budget
NO_PATH = "no path within the planning budget"
# A segment without a path between the evaluator's solutions tries this many pairs of other IK solutions
# at its ends (most preferred first), each with 1/ALTERNATIVE_SHARE of the planning budget: in a tight
# cell the least-torque solutions can lie in parts of the joint space no path joins (docs/verification.md).
DEFAULT_ALTERNATIVES = 8
ALTERNATIVE_SHARE = 4
ALTERNATIVE_STARTS = 64  # IK starts per TSL when looking for other solutions (the evaluator uses 16)
DISTINCT_RAD = 0.1  # two solutions are the same when no joint differs by more than this
NOT_PLANNED_IN_TIME = "stopped by the wall-clock safety limit"


@dataclass
class SegmentResult:
    """One planned motion, from the solution at TSL ``start_tsl`` to that at ``goal_tsl`` (0-based)."""

    index: int
    start_tsl: int
    goal_tsl: int
    success: bool
    status: str  # "ok", "start invalid", "goal invalid", NO_PATH ..., NOT_PLANNED_IN_TIME ...
    planning_seconds: float  # wall-clock, for information: the verdict depends on the checks only
    simplify_seconds: float
    waypoints: list[list[float]]  # simplified path vertices (rad), start and goal included
    times: list[float]  # s, when each waypoint is reached (the trajectory stops there)
    states: int  # interpolated states at the checking resolution
    planning_checks: int  # validity checks RRT-Connect used (the budget's unit)
    timing: str = ""  # how the segment was timed: "toppra (tau_nominal)", "trapezoid", ...
    # s, the segment's cycle time; None until timed (a failed segment, or one planned before a failed one
    # and so never timed: a 0 would read as a measured cycle time).
    duration: float | None = None
    # Pairs of TSL solutions planned between (1: the first pair only) and the checks all of them used.
    attempts: int = 1
    checks_all_attempts: int = 0
    path: np.ndarray | None = field(default=None, repr=False)  # (states, n) interpolated path

    def to_dict(self) -> dict:
        """The segment as JSON-ready fields, without the interpolated path (too long for path.json)."""
        d = asdict(self)
        d.pop("path")
        return d


@dataclass
class Trajectory:
    """The timed path sampled for inverse dynamics (all arrays share the first axis)."""

    t: np.ndarray  # (T,) s
    q: np.ndarray  # (T, n) rad
    qd: np.ndarray  # (T, n) rad/s
    qdd: np.ndarray  # (T, n) rad/s^2
    tau: np.ndarray  # (T, n) Nm
    tool: np.ndarray  # (T, 3) tool0 position, m
    vertex: np.ndarray  # (T,) bool: the sample is a waypoint (the arm is at rest there)


@dataclass
class PlanResult:
    """The verification of one design on one task; ``to_dict`` is ``path.json`` (without the samples)."""

    composition: str
    task: str
    seed: int
    success: bool
    reason: str  # "" on success, else what failed and where
    failed_segment: int | None
    failed_tsl: int | None
    segments: list[SegmentResult]
    # Of the timed path; None without a path (a 0 would read as a measurement that passed).
    max_torque: list[float] | None  # per joint, max |tau| along the path, Nm
    torque_nominal: list[float]
    torque_peak: list[float]
    within_nominal: bool | None
    max_torque_ratio: float | None
    duration: float | None  # s, the whole timed path
    settings: dict
    qs: list[list[float]]  # the TSL solutions the path joins
    # TSLs (0-based) whose solution on the path is another IK solution than the evaluator's, and the
    # objective (sum over joints of the rms static torque over the TSLs) at the path's solutions.
    other_solutions: list[int] = field(default_factory=list)
    path_objective: float | None = None
    trajectory: Trajectory | None = field(default=None, repr=False)

    def to_dict(self) -> dict:
        """The result as ``path.json``'s fields: its segments as dicts and a row per joint, no trajectory."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "trajectory"}
        d["segments"] = [s.to_dict() for s in self.segments]
        peaks = self.max_torque or [None] * len(self.torque_nominal)
        d["joints"] = [
            {"joint": i + 1, "max_abs_torque": m, "torque_nominal": t, "torque_peak": pk}
            for i, (m, t, pk) in enumerate(zip(peaks, self.torque_nominal, self.torque_peak, strict=True))
        ]
        return d


def lever_arm(chain: Chain) -> float:
    """An upper bound (m) on any arm point's distance from any joint axis, in every configuration."""
    reach = sum(
        np.linalg.norm(chain.joint_fixed[i, :3, 3]) + np.linalg.norm(chain.link_fixed[i, :3, 3])
        for i in range(chain.dof)
    )
    extent = 0.0
    for part in chain.parts:
        for pr in part.primitives:
            half = np.asarray(pr.size) / 2 if pr.kind == "box" else np.array([pr.radius, pr.radius, pr.length / 2])
            extent = max(
                extent, float(np.linalg.norm(part.local[:3, 3]) + np.linalg.norm(pr.origin) + np.linalg.norm(half))
            )
    return float(reach + extent)


def checking_resolution(chain: Chain, margin: float) -> float:
    """OMPL's validity-checking resolution (fraction of the space extent) for margin ``margin``: see module doc."""
    step = 2.0 * max(margin, 1e-3) / (lever_arm(chain) * math.sqrt(chain.dof))
    extent = float(np.linalg.norm(chain.joint_upper - chain.joint_lower))
    return min(0.01, step / extent)


def segment_failure(k: int, status: str) -> str:
    """How segment ``k`` (from 0) failed, as a result's reason begins: ``segment 2 (TSL 2 -> TSL 3): STATUS``."""
    return f"segment {k + 1} (TSL {k + 1} -> TSL {k + 2}): {status}"


def _first_failure(e: Evaluation) -> tuple[int, str] | None:
    """The first TSL the evaluation fails at (its index and why), or None when every TSL passes."""
    for t in e.tsls:
        if not t.reached:
            return t.index, f"TSL {t.index + 1} not reached (error {t.position_error * 1000:.1f} mm)"
        if not t.collision_free:
            return t.index, f"TSL {t.index + 1} in collision (min distance {t.min_distance * 1000:.1f} mm < δ)"
        if not t.within_torque:
            return t.index, f"TSL {t.index + 1} over the nominal torque"
    return None


_OMPL_SEEDED = False


def _seed_ompl(seed: int) -> None:
    """Seed OMPL's samplers, once per process: OMPL takes its seed before its first RNG exists and
    ignores (with a warning) any later one, so only a process's first verification is seeded."""
    global _OMPL_SEEDED
    if not _OMPL_SEEDED:
        from ompl import util as ou

        ou.RNG.setSeed(int(seed) + 1)  # OMPL reads 0 as "pick a seed"
        _OMPL_SEEDED = True


class _Planner:
    """OMPL RRT-Connect in a chain's joint space, with the PyBullet clearance as validity checker."""

    def __init__(self, chain: Chain, task: Task, sim: Sim, resolution: float, seed: int = 0) -> None:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou

        ou.setLogLevel(ou.LOG_ERROR)  # OMPL's Info lines would go to stdout (CLI --json, tests)
        _seed_ompl(seed)
        self.ob, self.og = ob, og
        self.chain, self.task, self.sim = chain, task, sim
        self.n = chain.dof
        self.base = task.base_matrix()
        self.margin = task.safety_margin
        self.space = ob.RealVectorStateSpace(self.n)
        bounds = ob.RealVectorBounds(self.n)
        for i in range(self.n):
            bounds.setLow(i, float(chain.joint_lower[i]))
            bounds.setHigh(i, float(chain.joint_upper[i]))
        self.space.setBounds(bounds)
        self.resolution = resolution
        self.checks = 0

    def valid_q(self, q: np.ndarray) -> bool:
        self.checks += 1
        if np.any(q < self.chain.joint_lower) or np.any(q > self.chain.joint_upper):
            return False
        frames = forward(self.chain, q[None], self.base)
        c = self.sim.clearance(self.chain, frames, self.margin + CAP_EXTRA, stop_below=self.margin)
        return bool(c.minimum[0] >= self.margin)

    def _state(self, q: np.ndarray) -> State:
        """A new OMPL state of the joint space holding ``q``."""
        s = self.space.allocState()
        s[0 : self.n] = [float(v) for v in q]
        return s

    def _budget(
        self, checks: int, seconds: float
    ) -> tuple[PlannerTerminationCondition, PlannerTerminationCondition, PlannerTerminationCondition]:
        """Stop after ``checks`` more validity checks (the budget), or ``seconds`` (only a safety net)."""
        ob, first = self.ob, self.checks
        work = ob.PlannerTerminationCondition(lambda: self.checks - first >= checks)
        clock = ob.timedPlannerTerminationCondition(float(seconds))
        return ob.plannerOrTerminationCondition(work, clock), work, clock  # keep the parts alive

    def plan(
        self,
        index: int,
        start_tsl: int,
        goal_tsl: int,
        qa: Sequence[float] | np.ndarray,
        qb: Sequence[float] | np.ndarray,
        planning_checks: int,
        simplify_checks: int,
        time_limit: float,
    ) -> SegmentResult:
        qa, qb = np.asarray(qa, float), np.asarray(qb, float)

        def fail(status: str, seconds: float = 0.0, checks: int = 0) -> SegmentResult:
            return SegmentResult(index, start_tsl, goal_tsl, False, status, seconds, 0.0, [], [], 0, checks)

        if not self.valid_q(qa):
            return fail("start invalid")
        if not self.valid_q(qb):
            return fail("goal invalid")
        ob, og = self.ob, self.og
        ss = og.SimpleSetup(self.space)
        n = self.n
        ss.setStateValidityChecker(lambda s: self.valid_q(np.array([s[i] for i in range(n)])))
        si = ss.getSpaceInformation()
        si.setStateValidityCheckingResolution(self.resolution)
        ss.setStartAndGoalStates(self._state(qa), self._state(qb))
        ss.setPlanner(og.RRTConnect(si))
        start, first = time.perf_counter(), self.checks
        ptc, *_parts = self._budget(planning_checks, time_limit)
        status = ss.solve(ptc)
        planning, used = time.perf_counter() - start, self.checks - first
        if not ss.haveExactSolutionPath() or status.getStatus() != ob.PlannerStatus.EXACT_SOLUTION:
            s = "s" * (planning_checks != 1)
            if used < planning_checks:
                why = f"{NOT_PLANNED_IN_TIME} ({time_limit:g} s) after {used} of {planning_checks} check{s}"
                return fail(why, planning, used)
            return fail(f"{NO_PATH} of {planning_checks} validity check{s}", planning, used)
        start = time.perf_counter()
        path = ss.getSolutionPath()
        # Not SimpleSetup.simplifySolution: it finishes a whole pass whatever the budget (7 s seen for 1 s).
        simplifier = og.PathSimplifier(si)
        simplifier.reduceVertices(path)  # greedy shortcuts between vertices: most of the gain, cheaply
        ptc, *_parts = self._budget(simplify_checks, time_limit)
        simplifier.simplify(path, ptc, False)
        simplify = time.perf_counter() - start
        vertices = np.array([path.getState(i)[0:n] for i in range(path.getStateCount())])
        path.interpolate()  # insert the states the motion validator checked
        dense = np.array([path.getState(i)[0:n] for i in range(path.getStateCount())])
        return SegmentResult(
            index,
            start_tsl,
            goal_tsl,
            True,
            "ok",
            planning,
            simplify,
            vertices.tolist(),
            [],
            len(dense),
            used,
            path=dense,
        )


def _trapezoid(distance: float, v: float, a: float) -> tuple[float, float, float]:
    """(duration, acceleration time, peak speed) of a rest-to-rest trapezoid over ``distance``."""
    if distance * a >= v * v:
        return distance / v + v / a, v / a, v
    ta = math.sqrt(distance / a)
    return 2 * ta, ta, a * ta


def time_parametrise(
    vertices: np.ndarray, v_max: np.ndarray, a_max: np.ndarray, dt: float, t0: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[float]]:
    """Sample a rest-to-rest, joint-synchronised trapezoidal profile along each straight piece.

    Returns (t, q, qd, qdd, vertex flags, arrival time of each vertex).
    """
    ts, qs, qds, qdds, flags = [np.array([t0])], [vertices[:1]], [np.zeros((1, vertices.shape[1]))], [], [[True]]
    qdds.append(np.zeros((1, vertices.shape[1])))
    arrivals, t_now = [t0], t0
    for a_q, b_q in zip(vertices[:-1], vertices[1:], strict=True):
        delta = b_q - a_q
        moving = np.abs(delta) > 1e-12
        if not moving.any():
            arrivals.append(t_now)
            continue
        # The normalised coordinate s in [0, 1]: every joint j moves delta_j * s within its limits.
        vs = float(np.min(v_max[moving] / np.abs(delta[moving])))
        acc = float(np.min(a_max[moving] / np.abs(delta[moving])))
        duration, ta, vp = _trapezoid(1.0, vs, acc)
        k = max(2, int(math.ceil(duration / dt)))
        tt = np.linspace(0.0, duration, k + 1)[1:]
        s = np.where(
            tt < ta,
            0.5 * acc * tt**2,
            np.where(tt <= duration - ta, 0.5 * acc * ta**2 + vp * (tt - ta), 1.0 - 0.5 * acc * (duration - tt) ** 2),
        )
        sd = np.where(tt < ta, acc * tt, np.where(tt <= duration - ta, vp, acc * (duration - tt)))
        sdd = np.where(tt < ta, acc, np.where(tt <= duration - ta, 0.0, -acc))
        s[-1], sd[-1] = 1.0, 0.0
        ts.append(t_now + tt)
        qs.append(a_q + s[:, None] * delta)
        qds.append(sd[:, None] * delta)
        qdds.append(sdd[:, None] * delta)
        f = np.zeros(k, dtype=bool)
        f[-1] = True
        flags.append(f)
        t_now += duration
        arrivals.append(t_now)
    return (
        np.concatenate(ts),
        np.concatenate(qs),
        np.concatenate(qds),
        np.concatenate(qdds),
        np.concatenate(flags),
        arrivals,
    )


def other_solutions(
    chain: Chain,
    task: Task,
    sim: Sim,
    seed: int,
    qs: list[list[float]],
    limit: int,
    max_iterations: int | None = None,
) -> list[list[tuple[np.ndarray, np.ndarray]]]:
    """Per TSL, up to ``limit`` valid IK solutions other than ``qs``' and each other (no joint within
    :data:`DISTINCT_RAD`), with their static torques: converged, within the nominal torques and
    collision-free by the task's margin, in the evaluator's order of preference (least torque first).
    An empty list for a TSL the task repeats (a cycle's home): its visits keep the evaluator's one solution.

    A multi-start IK of :data:`ALTERNATIVE_STARTS` starts a TSL (``max_iterations`` each, None: the
    evaluator's default), seeded from (robot, task, seed) alone, so a verification repeats; ``sim`` must
    hold the task.
    """
    from moirs_gym.compiled import candidates
    from moirs_gym.evaluator import Settings, _seed_for
    from moirs_gym.ik import Targets, solve

    base = task.base_matrix()
    ik = solve(
        chain,
        Targets.from_task(task),
        _seed_for(f"{chain.name}|other solutions", task.key(), seed),
        seeds=ALTERNATIVE_STARTS,
        enough=ALTERNATIVE_STARTS,
        tol_position=task.tolerance_position,
        tol_angle=math.radians(task.tolerance_angle_deg),
        max_iterations=Settings().max_iterations if max_iterations is None else max_iterations,
        base=base,
    )
    rows, start, poses, tau, within, order = candidates(chain, ik, base, task.payload_kg)
    repeated = {i for group in task.repeats() for i in group}
    out = []
    for t, taken in enumerate(qs):
        if t in repeated:
            out.append([])
            continue
        picks = [int(b) for b in order[start[t] : start[t + 1]] if within[b] and ik.converged[t, rows[b]]]
        clear = sim.measure(chain, poses[picks], task.safety_margin, stop_below=task.safety_margin).minimum
        found: list[tuple[np.ndarray, np.ndarray]] = []
        seen = [np.asarray(taken, float)]
        for b, d in zip(picks, clear.tolist(), strict=True):
            q = ik.q[t, rows[b]]
            if d >= task.safety_margin and all(np.abs(q - x).max() > DISTINCT_RAD for x in seen):
                found.append((q.copy(), tau[b].copy()))
                seen.append(q)
                if len(found) == limit:
                    break
        out.append(found)
    return out


def _pairs(n_starts: int, n_goals: int, limit: int) -> list[tuple[int, int]]:
    """Index pairs (start, goal) other than (0, 0), the most preferred first: by the sum of the ranks."""
    pairs = [(a, b) for a in range(n_starts) for b in range(n_goals) if a or b]
    return sorted(pairs, key=lambda ab: (ab[0] + ab[1], ab[0]))[:limit]


def _retry(
    planner: _Planner,
    k: int,
    seg: SegmentResult,
    starts: list[tuple[np.ndarray, np.ndarray]],
    goals: list[tuple[np.ndarray, np.ndarray]],
    limit: int,
    checks: int,
    simplify_checks: int,
    time_limit: float,
    say: Callable[[str], None] | None,
) -> tuple[SegmentResult, tuple[int, int] | None, str]:
    """Segment ``k``, which has no path between the evaluator's solutions, between up to ``limit`` other
    pairs of (solution, static torques) at its ends, ``checks`` each; the first pair joined is kept.

    Returns the segment (the attempt that joined, else ``seg`` with every attempt counted), the pair of
    indices into ``starts`` and ``goals`` joined (None: none) and, when none joined, what the failure's
    reason adds.
    """
    pairs = _pairs(len(starts), len(goals), limit)
    ends = "its ends" if k == 0 else "its goal"  # later segments start where the path arrived
    s_pairs, each = "s" * (len(pairs) != 1), f"{checks} check{'s' * (checks != 1)} each"
    if say is not None and pairs:
        say(
            f"moirs-gym: {planner.chain.name}: no path on segment {k + 1} between the evaluator's IK solutions; "
            f"trying up to {len(pairs)} pair{s_pairs} of other IK solutions at {ends} ({each}) ..."
        )
    stopped = 0
    for a, b in pairs:
        attempt = planner.plan(k, k, k + 1, starts[a][0], goals[b][0], checks, simplify_checks, time_limit)
        attempt.attempts = seg.attempts + 1
        attempt.checks_all_attempts = seg.checks_all_attempts + attempt.planning_checks
        if attempt.success:
            return attempt, (a, b), ""
        stopped += attempt.status.startswith(NOT_PLANNED_IN_TIME)
        seg.attempts, seg.checks_all_attempts = attempt.attempts, attempt.checks_all_attempts
    if not pairs:
        tail = f", and {ends} {'have' if k == 0 else 'has'} no other valid IK solutions"
        return seg, None, tail + ("" if k == 0 else " (it starts where the path arrived)")
    notes = [each]
    if k:
        notes.append("it starts where the path arrived")
    if stopped:
        notes.append(f"{stopped} of them {NOT_PLANNED_IN_TIME}, which says nothing of a path")
    return seg, None, f", nor between {len(pairs)} other pair{s_pairs} of IK solutions at {ends} ({'; '.join(notes)})"


def _check_solves(evaluation: Evaluation, chain: Chain, task: Task) -> None:
    """Refuse an evaluation of another task of the same name (a path between another cell's solutions
    would be verified here without a word): by its task key, or for an evaluation without one, by
    whether the solutions it counts as reaching their TSLs reach this task's."""
    if evaluation.task_key:
        if evaluation.task_key != task.key():
            raise InputError(
                f"evaluation: of another task named {task.name!r} (task key {evaluation.task_key[:12]}..., this "
                f"task's {task.key()[:12]}...): pass the design's evaluation on this task, or None to evaluate it here"
            )
        return
    q = np.array([r.q for r in evaluation.tsls], dtype=float)
    tool = forward(chain, q, task.base_matrix()).tool[:, :3, 3]
    errors = np.linalg.norm(tool - np.array([t.position for t in task.tsls]), axis=1)
    for i, (r, error) in enumerate(zip(evaluation.tsls, errors, strict=True)):
        if r.reached and error > task.tolerance_position + 1e-6:
            raise InputError(
                f"evaluation: its solution of TSL {i + 1} reaches its target but is {error:.4g} m off this "
                f"task's: an evaluation of another task named {task.name!r}"
            )


class InverseDynamics:
    """PyBullet inverse dynamics on a chain's real URDF (payload at tool0), loaded once for many queries.

    A fresh client, reset before the robot is loaded from a uniquely named file: PyBullet's dynamics
    queries go wrong after ``removeBody`` reuse, and it caches URDFs by file name.

    The robot stands upright at the origin under gravity turned into the base frame: PyBullet's
    inverse dynamics of a fixed base ignores the orientation it was loaded with, so a tilted or
    wall-mounted base got an upright arm's torques (a fixed base's position changes none).
    """

    def __init__(self, chain: Chain, task: Task) -> None:
        gravity = task.base_matrix()[:3, :3].T @ np.array([0.0, 0.0, -9.81])
        with capture_c_output():
            self.client = BulletClient(connection_mode=p.DIRECT)
        client = self.client
        try:
            client.resetSimulation()
            client.setPhysicsEngineParameter(enableFileCaching=0)
            client.setGravity(*gravity.tolist())
            with scratch_dir("moirs_id_") as tmp:
                urdf = write_urdf(chain, tmp, filename=f"robot_{uuid.uuid4().hex}.urdf", visuals=False)
                with capture_c_output():
                    self.body = client.loadURDF(
                        str(urdf), [0.0, 0.0, 0.0], useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE
                    )
            names = {client.getJointInfo(self.body, j)[12].decode(): j for j in range(client.getNumJoints(self.body))}
            if task.payload_kg > 0:
                tool = names["tool0"]
                mass = client.getDynamicsInfo(self.body, tool)[0]
                client.changeDynamics(self.body, tool, mass=mass + task.payload_kg)
        except BaseException:
            client.disconnect()
            raise

    def __call__(self, q: ArrayLike, qd: ArrayLike | None = None, qdd: ArrayLike | None = None) -> np.ndarray:
        """Torques (T, n) for rows of q, qd, qdd (zeros where None); a single row gives shape (n,)."""
        single = np.ndim(q) == 1
        q = np.atleast_2d(np.asarray(q, float))
        qd = np.zeros_like(q) if qd is None else np.atleast_2d(np.asarray(qd, float))
        qdd = np.zeros_like(q) if qdd is None else np.atleast_2d(np.asarray(qdd, float))
        out = np.empty_like(q)
        for k in range(len(q)):
            out[k] = self.client.calculateInverseDynamics(self.body, q[k].tolist(), qd[k].tolist(), qdd[k].tolist())
        return out[0] if single else out

    def close(self) -> None:
        """Disconnect the dynamics' own PyBullet client."""
        self.client.disconnect()

    def __enter__(self) -> InverseDynamics:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def inverse_dynamics(
    chain: Chain, task: Task, q: np.ndarray, qd: np.ndarray | None = None, qdd: np.ndarray | None = None
) -> np.ndarray:
    """Joint torques (T, n) from PyBullet's inverse dynamics on the chain's URDF (payload at tool0)."""
    with InverseDynamics(chain, task) as dynamics:
        return dynamics(np.atleast_2d(q), qd, qdd)


def time_optimal(
    waypoints: np.ndarray,
    v_max: np.ndarray,
    tau_max: np.ndarray,
    dynamics: InverseDynamics,
    dt: float,
    t0: float = 0.0,
    check_step: float | None = None,
    gridpoints: int = TOPPRA_GRIDPOINTS,
    bound: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """Time-optimal, rest-to-rest timing (toppra's TOPP-RA) along a cubic spline through ``waypoints``
    (a straight line for two), within |q̇| ≤ v_max and |τ| ≤ tau_max, τ from ``dynamics`` (gravity,
    inertia and Coriolis terms all count).

    Returns (t, q, qd, qdd, checks): the trajectory sampled every ``dt`` from ``t0`` and at toppra's grid
    points, and the spline at
    most ``check_step`` apart in joint space (for the caller's collision check; empty if None); or
    None when toppra finds no parametrisation (a static torque over ``tau_max`` on the path).

    toppra's constraints hold at its grid points only; with ``bound`` (the torques the samples must
    keep, e.g. τ_nom when ``tau_max`` is 0.95 τ_nom) a timing whose samples pass it, or pass ``v_max``,
    is made again on a grid 4 × finer, up to twice (a long spline on 400 points reached 1.35 τ_nom; on
    2000, 0.96).
    """
    timed = _time_optimal(waypoints, v_max, tau_max, dynamics, dt, t0, check_step, gridpoints)
    for _ in range(2):
        if timed is None or bound is None:
            break
        # The speeds too: between grid points a spline's q'(s) can peak while its joint runs at the speed
        # limit (case I-A's path: 1.006 x v_max at the samples, 1.033 between them). The time-optimal
        # motion runs at that limit, so rounding of 1e-6 is let through.
        if (np.abs(dynamics(*timed[1:4])) <= bound).all() and (np.abs(timed[2]) <= v_max * (1 + 1e-6)).all():
            break
        gridpoints *= 4
        timed = _time_optimal(waypoints, v_max, tau_max, dynamics, dt, t0, check_step, gridpoints) or timed
    return timed


def _time_optimal(
    waypoints: np.ndarray,
    v_max: np.ndarray,
    tau_max: np.ndarray,
    dynamics: InverseDynamics,
    dt: float,
    t0: float,
    check_step: float | None,
    gridpoints: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """One TOPP-RA timing on ``gridpoints`` (:func:`time_optimal`)."""
    import toppra as ta
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    ta.setup_logging("ERROR")  # its "Fail to parametrize path" warnings: a None here, handled by the caller
    chords = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
    keep = np.concatenate([[True], chords > 1e-9])  # the spline needs strictly increasing knots
    waypoints, length = waypoints[keep], float(chords.sum())
    if len(waypoints) < 2:
        return None
    ss = np.concatenate([[0.0], np.cumsum(chords[chords > 1e-9])])
    ss /= ss[-1]  # exactly [0, 1]: toppra refuses grid points past the path's own interval
    path = ta.SplineInterpolator(ss, waypoints, bc_type="clamped" if len(waypoints) > 2 else "not-a-knot")
    velocity = constraint.JointVelocityConstraint(np.stack([-v_max, v_max], axis=1))
    torque = constraint.JointTorqueConstraint(
        lambda q, qd, qdd: dynamics(q, qd, qdd),
        np.stack([-tau_max, tau_max], axis=1),
        np.zeros(len(v_max)),
        discretization_scheme=constraint.DiscretizationType.Interpolation,
    )
    grid = np.union1d(ss, np.linspace(0.0, 1.0, max(gridpoints, 3)))
    grid = grid[np.concatenate([[True], np.diff(grid) > 1e-9])]  # no near-duplicates from the union
    grid[-1] = 1.0
    instance = algo.TOPPRA([velocity, torque], path, gridpoints=grid, parametrizer="ParametrizeConstAccel")
    trajectory = instance.compute_trajectory(0.0, 0.0)
    if trajectory is None:
        return None
    duration = float(trajectory.duration)
    # Every dt, and at toppra's grid points too: its constraints hold there, and a grid interval shorter
    # than dt (a hard stop) would otherwise go unsampled. Constant acceleration in s between them.
    grid, sd = instance.problem_data.gridpoints, instance.problem_data.sd_vec
    knots = np.concatenate([[0.0], np.cumsum(2.0 * np.diff(grid) / np.maximum(sd[:-1] + sd[1:], 1e-12))])
    t = np.union1d(np.linspace(0.0, duration, max(2, int(math.ceil(duration / dt)) + 1)), knots * duration / knots[-1])
    t = t[np.concatenate([np.diff(t) > 1e-9, [True]])]
    t[-1] = duration
    q, qd, qdd = trajectory(t), trajectory(t, 1), trajectory(t, 2)
    q[0], q[-1], qd[0], qd[-1] = waypoints[0], waypoints[-1], 0.0, 0.0
    if check_step is None:
        checks = np.empty((0, waypoints.shape[1]))
    else:  # the spline's arc is at most ~1.6 x its chords here; sample it finer than the step
        checks = path(np.linspace(0.0, 1.0, int(math.ceil(2.0 * length / check_step)) + 2))
    return t0 + t, q, qd, qdd, checks


def _toppra_segment(
    seg: SegmentResult,
    chain: Chain,
    v_max: np.ndarray,
    share: float,
    dynamics: InverseDynamics,
    planner: _Planner,
    dt: float,
    t0: float,
) -> tuple[tuple[np.ndarray, ...] | None, str]:
    """toppra timing of a planned segment: a spline through its waypoints if that stays collision-free
    (checked at the planner's resolution), else the checked polyline with a stop at each waypoint;
    within τ_nom, else τ_peak. Returns (t, q, qd, qdd) or None, and how it was timed."""
    vertices = np.asarray(seg.waypoints)
    step = float(np.median(np.linalg.norm(np.diff(seg.path, axis=0), axis=1)))
    for name, bound in (("nominal", chain.torque_nominal), ("peak", chain.torque_peak)):
        limit = share * bound
        timed = time_optimal(vertices, v_max, limit, dynamics, dt, t0, check_step=step, bound=bound)
        if timed is not None and all(planner.valid_q(q) for q in timed[4]):
            return timed[:4], f"toppra spline (tau_{name})"
        pieces, start = [], t0
        for a, b in zip(vertices[:-1], vertices[1:], strict=True):
            piece = time_optimal(np.stack([a, b]), v_max, limit, dynamics, dt, start, bound=bound)
            if piece is None:
                break
            pieces.append(piece[:4] if not pieces else tuple(x[1:] for x in piece[:4]))
            start = float(piece[0][-1])
        else:
            return tuple(np.concatenate(x) for x in zip(*pieces, strict=True)), f"toppra stop at waypoints (tau_{name})"
    return None, "trapezoid (toppra: no timing within the peak torques)"


def verify(
    design_or_chain: Design | Chain | str,
    task: Task | str,
    evaluation: Evaluation | None = None,
    seed: int = 0,
    planning_checks: int = DEFAULT_PLANNING_CHECKS,
    simplify_checks: int = DEFAULT_SIMPLIFY_CHECKS,
    time_limit: float = DEFAULT_TIME_LIMIT,
    resolution: float | None = None,
    speed_scale: float = 1.0,
    accel_time: float = 0.25,
    dt: float = 0.01,
    timing: str = "toppra",
    torque_share: float = TORQUE_SHARE,
    alternatives: int = DEFAULT_ALTERNATIVES,
    say: Callable[[str], None] | None = None,
) -> PlanResult:
    """Plan, time and check the torques of a design's motion through the task's TSLs (SPEC §8).

    Args:
        design_or_chain: a composition (string or Design) or a prebuilt chain (e.g. a UR10).
        task: the task (a Task, a task file or a case name); its TSLs are visited in order.
        evaluation: the design's evaluation on ``task`` (run with ``seed`` if None); it gives the TSL
            solutions the path joins.
        seed: the evaluation's seed and the planner's.
        planning_checks: RRT-Connect's budget per segment, in state validity checks; a segment
            without a path by then fails with :data:`NO_PATH`. Counted in work, so the verdict and
            the path do not depend on the machine's speed or load.
        simplify_checks: the path simplifier's budget per segment, in validity checks.
        time_limit: wall-clock safety net per planning or simplification call (s); a segment stopped
            by it fails with :data:`NOT_PLANNED_IN_TIME` (which says nothing about whether a path exists).
        resolution: validity-checking resolution (fraction of the space extent); None: see module doc.
        speed_scale: fraction of each actuator's speed limit the trajectory uses.
        accel_time: seconds to full speed, which sets the acceleration limit.
        dt: sampling step of the trajectory for inverse dynamics (s).
        timing: ``"toppra"``: time-optimal within the actuators' speeds and nominal torques
            (:func:`time_optimal`; a segment it cannot time falls back to trapezoids, and says so
            in its ``timing``); ``"trapezoid"``: rest at every waypoint, trapezoids between them.
        torque_share: toppra keeps |τ| within this share of τ_nom (τ_peak if τ_nom is impossible).
        alternatives: a segment with no path between the evaluator's solutions then tries up to this many
            pairs of other valid IK solutions at its ends (:func:`other_solutions`; the start's only on
            the first segment, later ones start where the path has arrived), each with
            ``planning_checks // ALTERNATIVE_SHARE`` checks; the first pair joined is kept (no
            backtracking). 0: the evaluator's solutions only.
        say: told a line when a segment starts trying other solutions (it can take a while); None: silent.
    """
    if not 0 < torque_share <= 1:
        raise ValueError(f"torque_share must be in (0, 1], got {torque_share}")
    if timing not in TIMINGS:
        raise ValueError(f"timing must be one of {list(TIMINGS)}, got {timing!r}")
    task = as_task(task)
    if isinstance(design_or_chain, str):
        design_or_chain = Design.parse(design_or_chain, conventional_only=task.conventional_only)
    chain = as_chain(design_or_chain)
    check_count(planning_checks, "planning_checks", 1)  # whole counts: OMPL's termination compares them
    check_count(simplify_checks, "simplify_checks", 0)
    check_count(alternatives, "alternatives", 0)
    if not (time_limit > 0 and speed_scale > 0 and accel_time > 0 and dt > 0):
        raise ValueError("time_limit, speed_scale, accel_time and dt must be positive")
    if evaluation is None:
        evaluation = evaluate(chain if chain.design is None else chain.design, task, seed=seed)
    elif (evaluation.composition, evaluation.task, len(evaluation.tsls)) != (chain.name, task.name, len(task.tsls)):
        raise InputError(
            f"evaluation: of {evaluation.composition} on {evaluation.task!r}, not of {chain.name} on {task.name!r}: "
            "pass the design's evaluation on this task, or None to evaluate it here"
        )
    else:
        _check_solves(evaluation, chain, task)
    res = checking_resolution(chain, task.safety_margin) if resolution is None else float(resolution)
    settings = {
        "planning_checks": planning_checks,
        "simplify_checks": simplify_checks,
        "time_limit": time_limit,
        "resolution": res,
        "speed_scale": speed_scale,
        "accel_time": accel_time,
        "dt": dt,
        "planner": "RRTConnect",
        "timing": timing,
        "torque_share": torque_share,
        "safety_margin": task.safety_margin,
        "alternatives": alternatives,
        "alternative_checks": max(1, planning_checks // ALTERNATIVE_SHARE),
    }
    qs = [list(t.q) for t in evaluation.tsls]
    torques = [np.asarray(t.torques, float) for t in evaluation.tsls]  # static, at qs
    other: set[int] = set()  # TSLs whose solution on the path is not the evaluator's
    nominal, peak = chain.torque_nominal.tolist(), chain.torque_peak.tolist()

    def result(
        success: bool,
        reason: str,
        segments: list[SegmentResult],
        seg: int | None = None,
        tsl: int | None = None,
        traj: Trajectory | None = None,
    ) -> PlanResult:
        max_tau = np.abs(traj.tau).max(axis=0).tolist() if traj is not None else None
        ratio = float(np.max(np.asarray(max_tau) / chain.torque_nominal)) if traj is not None else None
        return PlanResult(
            composition=chain.name,
            task=task.name,
            seed=seed,
            success=success,
            reason=reason,
            failed_segment=seg,
            failed_tsl=tsl,
            segments=segments,
            max_torque=max_tau,
            torque_nominal=nominal,
            torque_peak=peak,
            within_nominal=None if traj is None else bool(ratio <= 1.0),
            max_torque_ratio=ratio,
            duration=float(traj.t[-1]) if traj is not None else None,
            settings=settings,
            qs=qs,
            other_solutions=sorted(other),
            path_objective=torque_objective(torques) if success else None,
            trajectory=traj,
        )

    failure = _first_failure(evaluation)
    if failure is not None:
        return result(False, f"design not feasible: {failure[1]}", [], tsl=failure[0])
    sim = Sim()
    dynamics = None
    try:
        sim.set_task(task)
        planner = _Planner(chain, task, sim, res, seed)
        segments, others = [], None
        for k in range(len(qs) - 1):
            seg = planner.plan(k, k, k + 1, qs[k], qs[k + 1], planning_checks, simplify_checks, time_limit)
            seg.checks_all_attempts = seg.planning_checks
            tail = ""
            if not seg.success and seg.status.startswith(NO_PATH) and alternatives > 0:
                if others is None:  # once: the IK of every TSL
                    iterations = evaluation.settings.get("max_iterations")
                    others = other_solutions(chain, task, sim, seed, qs, alternatives, iterations)
                starts = [(qs[k], torques[k]), *(others[k] if k == 0 else [])]
                goals = [(qs[k + 1], torques[k + 1]), *others[k + 1]]
                budget = settings["alternative_checks"], simplify_checks, time_limit
                seg, pair, tail = _retry(planner, k, seg, starts, goals, alternatives, *budget, say)
                if pair is not None:
                    a, b = pair
                    (qs[k], torques[k]), (qs[k + 1], torques[k + 1]) = starts[a], goals[b]
                    qs[k], qs[k + 1] = [float(x) for x in qs[k]], [float(x) for x in qs[k + 1]]
                    other.update(t for t, i in ((k, a), (k + 1, b)) if i)
            segments.append(seg)
            if not seg.success:
                reason = segment_failure(k, seg.status) + tail
                return result(False, reason, segments, seg=k)
        dynamics = InverseDynamics(chain, task)
        v_max = chain.velocity_limit * speed_scale
        a_max = v_max / accel_time
        parts, t0 = [], 0.0
        # With a single TSL the "path" is holding that pose.
        for seg in segments or [None]:
            vertices = np.asarray(seg.waypoints) if seg is not None else np.array([qs[0]])
            timed = None
            if timing == "toppra" and seg is not None:
                timed, seg.timing = _toppra_segment(seg, chain, v_max, torque_share, dynamics, planner, dt, t0)
            if timed is None:
                if seg is not None and not seg.timing:
                    seg.timing = "trapezoid"
                t, q, qd, qdd, flags, arrivals = time_parametrise(vertices, v_max, a_max, dt, t0)
            else:
                t, q, qd, qdd = timed
                flags = np.linalg.norm(qd, axis=1) < 1e-12  # at rest: the TSLs, and waypoints if it stops
                gaps = np.linalg.norm(q[None, :, :] - vertices[:, None, :], axis=2)
                arrivals = [float(t[i]) for i in gaps.argmin(axis=1)]
                arrivals[0], arrivals[-1] = float(t[0]), float(t[-1])
            if seg is not None:
                seg.times = arrivals
                seg.duration = arrivals[-1] - arrivals[0]
            if parts:  # the segment starts where the previous one stopped: drop the repeated sample
                t, q, qd, qdd, flags = t[1:], q[1:], qd[1:], qdd[1:], flags[1:]
            parts.append((t, q, qd, qdd, flags))
            t0 = arrivals[-1]
        t, q, qd, qdd, flags = (np.concatenate(x) for x in zip(*parts, strict=True))
        tau = dynamics(q, qd, qdd)
    finally:
        sim.close()
        if dynamics is not None:
            dynamics.close()
    tool = forward(chain, q, task.base_matrix()).tool[:, :3, 3]
    traj = Trajectory(t, q, qd, qdd, tau, tool, flags)
    return result(True, "", segments, traj=traj)
