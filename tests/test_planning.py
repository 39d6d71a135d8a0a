"""Verification: RRT-Connect paths checked independently, clean failures, torques along a path, repeatability."""

from __future__ import annotations

import dataclasses
import uuid
from pathlib import Path

import numpy as np
import pytest

from moirs_gym.errors import InputError
from moirs_gym.evaluator import evaluate
from moirs_gym.kinematics import forward, gravity_torques
from moirs_gym.planning import (
    NO_PATH,
    NOT_PLANNED_IN_TIME,
    checking_resolution,
    time_optimal,
    time_parametrise,
    verify,
)
from moirs_gym.report import _short_reason, report_markdown
from moirs_gym.sim import Sim
from moirs_gym.task import TSL, Obstacle, Task
from moirs_gym.urdf import as_chain, write_urdf

ARM = "H1-H2(45)-L3(45,S1)"
MARGIN = 0.01


def _valid(sim: Sim, chain, task: Task, q: np.ndarray) -> bool:
    c = sim.clearance(chain, forward(chain, q[None], task.base_matrix()), MARGIN + 0.02)
    return bool(c.minimum[0] >= MARGIN + 0.01)


def _with_solutions(task: Task, chain, qs: list[np.ndarray]):
    """The task's evaluation with its TSL solutions replaced by ``qs`` (valid configurations we chose)."""
    e = evaluate(chain.design, task)
    tsls = [
        dataclasses.replace(t, q=list(map(float, q)), reached=True, collision_free=True, within_torque=True)
        for t, q in zip(e.tsls, qs, strict=True)
    ]
    return dataclasses.replace(e, tsls=tsls, feasible=True)


@pytest.fixture(scope="module")
def simple_case():
    """Two valid configurations far apart, their tool positions as TSLs, and three boxes between them."""
    chain = as_chain(ARM)
    rng = np.random.default_rng(3)
    sim = Sim()
    empty = Task(name="empty", tsls=(TSL((0.3, 0.0, 0.3)),), safety_margin=MARGIN)
    sim.set_task(empty)
    while True:
        qa, qb = rng.uniform(-2.5, 2.5, 3), rng.uniform(-2.5, 2.5, 3)
        if np.linalg.norm(qa - qb) > 2.5 and _valid(sim, chain, empty, qa) and _valid(sim, chain, empty, qb):
            break
    tool = forward(chain, np.stack([qa, qb])).tool[:, :3, 3]
    boxes = []
    while len(boxes) < 3:
        centre = rng.uniform(-0.5, 0.5, 3) * [1, 1, 0] + [0, 0, rng.uniform(0.1, 0.5)]
        box = Obstacle("box", tuple(map(float, centre)), size=(0.08, 0.08, 0.08))
        trial = dataclasses.replace(empty, obstacles=(*boxes, box), name=f"trial{len(boxes)}_{uuid.uuid4().hex}")
        sim.set_task(trial)
        if np.linalg.norm(centre) > 0.2 and _valid(sim, chain, trial, qa) and _valid(sim, chain, trial, qb):
            boxes.append(box)
    sim.close()
    task = Task(
        name="simple", tsls=(TSL(tuple(map(float, tool[0]))), TSL(tuple(map(float, tool[1])))), obstacles=tuple(boxes)
    )
    evaluation = _with_solutions(task, chain, [qa, qb])
    return chain, task, evaluation, verify(chain, task, evaluation, simplify_checks=2000)


def _independent_distances(chain, task: Task, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Min distance of each state to the obstacles and to the floor, from a fresh PyBullet client
    with the robot loaded from its URDF and one body per obstacle (nothing shared with moirs_gym.sim)."""
    import pybullet as p
    from pybullet_utils.bullet_client import BulletClient

    client = BulletClient(connection_mode=p.DIRECT)
    try:
        client.setPhysicsEngineParameter(enableFileCaching=0)
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            urdf = write_urdf(chain, tmp, filename=f"check_{uuid.uuid4().hex}.urdf", visuals=False)
            robot = client.loadURDF(str(urdf), useFixedBase=True, flags=p.URDF_USE_IMPLICIT_CYLINDER)
        joints = [j for j in range(client.getNumJoints(robot)) if client.getJointInfo(robot, j)[2] == p.JOINT_REVOLUTE]
        # Links rigid with the base sit on the floor: not checked against it.
        moving = set()
        for j in range(client.getNumJoints(robot)):
            parent = client.getJointInfo(robot, j)[16]
            if j in joints or parent in moving:
                moving.add(j)
        obstacles = [
            client.createMultiBody(
                baseMass=0,
                baseCollisionShapeIndex=client.createCollisionShape(p.GEOM_BOX, halfExtents=[s / 2 for s in o.size]),
                basePosition=list(o.center),
            )
            for o in task.obstacles
        ]
        floor = client.createMultiBody(
            baseMass=0,
            baseCollisionShapeIndex=client.createCollisionShape(p.GEOM_BOX, halfExtents=[5, 5, 0.05]),
            basePosition=[0, 0, -0.05],
        )
        d_obs, d_floor = np.full(len(states), np.inf), np.full(len(states), np.inf)
        for k, q in enumerate(states):
            for j, angle in zip(joints, q, strict=True):
                client.resetJointState(robot, j, float(angle))
            client.performCollisionDetection()
            for body in obstacles:
                for pt in client.getClosestPoints(robot, body, 0.1):
                    d_obs[k] = min(d_obs[k], pt[8])
            for pt in client.getClosestPoints(robot, floor, 0.1):
                if pt[3] in moving:
                    d_floor[k] = min(d_floor[k], pt[8])
        return d_obs, d_floor
    finally:
        client.disconnect()


def test_path_found_and_every_interpolated_state_collision_free(simple_case):
    chain, task, _, result = simple_case
    assert result.success, result.reason
    (segment,) = result.segments
    assert segment.status == "ok" and segment.states == len(segment.path) >= 2
    np.testing.assert_allclose(segment.path[0], result.qs[0], atol=1e-9)
    np.testing.assert_allclose(segment.path[-1], result.qs[1], atol=1e-9)
    # The interpolated path is at the checking resolution: consecutive states no further apart than it.
    extent = np.linalg.norm(chain.joint_upper - chain.joint_lower)
    steps = np.linalg.norm(np.diff(segment.path, axis=0), axis=1)
    assert steps.max() <= checking_resolution(chain, MARGIN) * extent * 1.01
    d_obs, d_floor = _independent_distances(chain, task, segment.path)
    assert d_obs.min() >= MARGIN - 1e-3, d_obs.min()
    assert d_floor.min() >= MARGIN - 1e-3, d_floor.min()
    # The boxes matter: the straight joint-space line between the solutions hits them or the floor.
    line = np.linspace(result.qs[0], result.qs[1], 200)
    d_line_obs, d_line_floor = _independent_distances(chain, task, line)
    assert min(d_line_obs.min(), d_line_floor.min()) < MARGIN or len(segment.waypoints) >= 2


def test_time_optimal_trajectory_within_speed_and_torque_limits_at_rest_at_the_tsls(simple_case):
    chain, _, evaluation, result = simple_case
    traj = result.trajectory
    (segment,) = result.segments
    assert segment.timing.startswith("toppra")
    assert np.all(np.diff(traj.t) > 0) and np.all(np.diff(traj.t) <= result.settings["dt"] + 1e-9)
    # toppra's constraints hold at its grid points; a timing whose samples pass them is made again finer.
    assert np.all(np.abs(traj.qd) <= chain.velocity_limit * (1 + 1e-4))
    assert np.all(np.abs(traj.tau) <= chain.torque_nominal) and result.within_nominal
    np.testing.assert_allclose(traj.q[[0, -1]], [evaluation.tsls[0].q, evaluation.tsls[1].q], atol=1e-9)
    np.testing.assert_allclose(traj.qd[[0, -1]], 0.0, atol=1e-9)
    assert len(segment.times) == len(segment.waypoints) and segment.times == sorted(segment.times)
    assert segment.duration == pytest.approx(result.duration)
    d = result.to_dict()
    assert d["success"] and len(d["joints"]) == chain.dof and "path" not in d["segments"][0]
    assert d["max_torque"] == pytest.approx(np.abs(traj.tau).max(axis=0).tolist())


def test_a_spline_whose_samples_pass_a_speed_limit_is_timed_again_on_a_finer_grid():
    """toppra's speed constraint holds at its grid points only; between them a spline's slope can peak
    while its joint runs at the limit. On 400 points these samples passed it by 0.4 % (case I-A's
    path: 0.6 % at the samples, 3.3 % between them), though report.md says "within 1 x the speed limits"."""
    waypoints = np.array([[0.0, 0.0, 0.0], [1.0, 0.8, -0.5], [0.2, 1.6, 0.4], [1.2, 2.0, -0.3]])
    v_max, free = np.array([1.2, 1.2, 2.1]), np.full(3, 1e3)  # no torque binds: speeds only

    def no_torque(q, qd, qdd):
        return np.zeros_like(np.asarray(q, dtype=float))

    t, q, qd, qdd, _ = time_optimal(waypoints, v_max, free, no_torque, 0.01, bound=free)
    assert (np.abs(qd) <= v_max * (1 + 1e-4)).all(), (np.abs(qd) / v_max).max(axis=0)
    np.testing.assert_allclose(q[[0, -1]], waypoints[[0, -1]], atol=1e-9)


def test_trapezoid_timing_rests_at_every_waypoint(simple_case):
    chain, task, evaluation, _ = simple_case
    result = verify(chain, task, evaluation, simplify_checks=2000, timing="trapezoid")
    traj = result.trajectory
    assert np.all(np.abs(traj.qd) <= chain.velocity_limit * (1 + 1e-9))
    (segment,) = result.segments
    assert len(segment.times) == len(segment.waypoints)
    np.testing.assert_allclose(traj.q[traj.vertex], np.asarray(segment.waypoints), atol=1e-9)
    np.testing.assert_allclose(traj.qd[traj.vertex], 0.0, atol=1e-9)


@pytest.mark.slow
def test_toppra_on_a_case_path_is_faster_than_trapezoids_and_within_nominal_torque():
    """Case I-A with the GA's design: the time-optimal timing keeps every |τ| ≤ τ_nom on a path
    that the trapezoids (rest at every waypoint) take longer over."""
    from moirs_gym.task import load_task

    task = load_task(Path(__file__).resolve().parent.parent / "envs" / "case_I_A.yaml")
    design = "H3(S1)-H2(30)-H3(45,S2)"
    evaluation = evaluate(design, task)
    fast = verify(design, task, evaluation)
    assert fast.success and all(s.timing.startswith("toppra") for s in fast.segments)
    assert np.all(np.abs(fast.trajectory.tau) <= np.asarray(fast.torque_nominal)) and fast.within_nominal
    # Torque-limited: toppra holds 0.95 τ_nom at its grid points, and those are sampled (every dt alone
    # came within 3e-8 of it, and missed the grid's short intervals).
    assert fast.max_torque_ratio == pytest.approx(0.95, abs=1e-9)
    # The trapezoids over the same waypoints (verify's defaults: full speed, 0.25 s to reach it).
    v = as_chain(design).velocity_limit
    trapezoids = sum(time_parametrise(np.asarray(s.waypoints), v, v / 0.25, dt=0.01)[5][-1] for s in fast.segments)
    assert fast.duration < trapezoids


@pytest.mark.slow
def test_a_long_spline_is_timed_again_on_a_finer_grid_until_its_samples_keep_the_nominal_torque():
    """toppra's constraints hold at its 400 grid points: between them this 6-DoF arm's base joints
    reached 1.35 τ_nom, reported as "OVER nominal" on a path that passed; a 4 x finer grid keeps it."""
    design = "H1(-15)-H1(15)-H4(C1)-L2(90)-L1(30)-L4(15,C2)"
    result = verify(design, "case-I-A")
    assert result.success and all(s.timing == "toppra spline (tau_nominal)" for s in result.segments)
    assert result.within_nominal and result.max_torque_ratio <= 1.0, result.max_torque_ratio


def test_walled_off_goal_fails_cleanly_within_the_planning_budget():
    """Body 1 (rigid with joint 1's output) reaches further than a hanging wall's distance from the axis,
    so joint 1 cannot pass 0, and the joint limit (±π) closes the other way round: no path exists."""
    chain = as_chain(ARM)
    wall = Obstacle("box", (-(0.085 + 1.5), 0.0, 0.155 + 1.5), size=(3.0, 6.0, 3.0))
    probe = Task(name=f"wall_{uuid.uuid4().hex}", tsls=(TSL((0.3, 0, 0.3)),), obstacles=(wall,))
    sim = Sim()
    sim.set_task(probe)
    rng = np.random.default_rng(0)
    found = []
    for q1 in (-(np.pi - 0.15), np.pi - 0.15):
        for _ in range(2000):
            q = np.array([q1, *rng.uniform(-np.pi, np.pi, 2)])
            if _valid(sim, chain, probe, q):
                found.append(q)
                break
    assert len(found) == 2
    assert not _valid(sim, chain, probe, np.array([0.0, *found[0][1:]]))
    sim.close()
    tool = forward(chain, np.stack(found)).tool[:, :3, 3]
    task = Task(name="walled", tsls=(TSL(tuple(tool[0])), TSL(tuple(tool[1]))), obstacles=(wall,))
    evaluation = _with_solutions(task, chain, found)
    result = verify(chain, task, evaluation, planning_checks=3000)
    assert not result.success
    seg = result.segments[0]
    assert result.failed_segment == 0 and seg.status == f"{NO_PATH} of 3000 validity checks"
    assert 3000 <= seg.planning_checks < 4000  # stopped by the count, within one extension's motion check
    assert "segment 1" in result.reason and "no path" in result.reason
    # Nothing was timed: no figures that would read as measurements (a ratio of 0 passes "<= 1").
    d = result.to_dict()
    assert d["max_torque"] is d["max_torque_ratio"] is d["duration"] is d["within_nominal"] is None
    assert [j["max_abs_torque"] for j in d["joints"]] == [None] * chain.dof
    # A wall-clock stop before the budget is spent says so, and never claims that no path exists.
    timed = verify(chain, task, evaluation, planning_checks=10**9, time_limit=0.05)
    assert timed.segments[0].status.startswith(NOT_PLANNED_IN_TIME) and "no path" not in timed.reason
    # A segment planned before the failing one was never timed either: its cycle time was 0.0 in path.json
    # and "0.00" in report.md's segment table.
    qs = [found[0] + np.array([0.0, 0.05, 0.0]), found[0], found[1]]
    tool = forward(chain, np.stack(qs)).tool[:, :3, 3]
    three = Task(name="walled, three TSLs", tsls=tuple(TSL(tuple(map(float, p))) for p in tool), obstacles=(wall,))
    evaluation = _with_solutions(three, chain, qs)
    result = verify(chain, three, evaluation, planning_checks=3000, alternatives=0)
    first = result.segments[0]
    assert result.failed_segment == 1 and first.success and first.timing == "" and first.duration is None
    assert result.to_dict()["segments"][0]["duration"] is None
    text = report_markdown(three, result, evaluation)
    assert next(line for line in text.splitlines() if line.startswith("| 1 | TSL 1")).endswith("| – | – |")
    # path.png's title: the failing segment's own status; what other IK solutions gave is left to report.md.
    assert _short_reason(result) == result.reason  # alternatives=0: nothing more to say
    longer = dataclasses.replace(result, reason=result.reason + ", nor between 8 other pairs of IK solutions")
    assert _short_reason(longer) == f"{result.reason} (more in report.md)"


def _path_json_of_a_fresh_verify(tmp_path: Path, arm: str, task: str, *flags: str) -> dict:
    """``moirs-gym verify``'s path.json, in a process of its own: OMPL is seeded once per process, so a
    verdict after other tests' plans in this one would depend on which ran first."""
    import json
    import subprocess
    import sys

    out = tmp_path / uuid.uuid4().hex
    command = [sys.executable, "-m", "moirs_gym", "verify", arm, "--task", task, "--out", str(out), *flags]
    run = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert run.returncode in (0, 1), run.stderr[-2000:]
    return {"stdout": run.stdout, "stderr": run.stderr, **json.loads((out / "path.json").read_text())}


def test_a_segment_the_evaluator_s_solutions_cannot_join_is_planned_between_other_ik_solutions(tmp_path):
    """On case I-A the GA's 5-DoF arm's least-torque solutions at TSL 1 and 2 lie where no path joins
    them (as for all six 5-DoF designs of the README's run, whose lighter front went unverified); other
    valid solutions at the segment's ends are joined. The path's solutions are checked independently:
    they reach their TSLs, keep the margin, and the objective at them is PyBullet's static torques'."""
    from moirs_gym.planning import DISTINCT_RAD, InverseDynamics
    from moirs_gym.task import as_task

    arm, task = "H1-H3(C1)-L2(45)-L1(15)-L3(90,C2)", as_task("case-I-A")
    chain, evaluation = as_chain(arm), evaluate(arm, task)
    assert evaluation.feasible
    alone = _path_json_of_a_fresh_verify(tmp_path, arm, task.name, "--planning-checks", "40000", "--alternatives", "0")
    assert not alone["success"] and alone["failed_segment"] == 0 and alone["segments"][0]["attempts"] == 1
    result = _path_json_of_a_fresh_verify(tmp_path, arm, task.name, "--planning-checks", "40000")
    assert result["success"] and result["other_solutions"], result["reason"]
    first = result["segments"][0]
    assert first["attempts"] > 1 and first["checks_all_attempts"] > 40000
    qs = np.array(result["qs"])
    for t in range(len(task.tsls)):
        moved = np.abs(qs[t] - evaluation.tsls[t].q).max()
        assert (moved > DISTINCT_RAD) == (t in result["other_solutions"])
    for seg in result["segments"]:  # the path starts and ends at the solutions it names
        np.testing.assert_allclose(seg["waypoints"][0], qs[seg["start_tsl"]], atol=1e-9)
        np.testing.assert_allclose(seg["waypoints"][-1], qs[seg["goal_tsl"]], atol=1e-9)
    tool = forward(chain, qs, task.base_matrix()).tool[:, :3, 3]
    reach = np.linalg.norm(tool - np.array([t.position for t in task.tsls]), axis=1)
    assert (reach <= task.tolerance_position + 1e-9).all()
    sim = Sim()
    sim.set_task(task)
    clear = sim.clearance(chain, forward(chain, qs, task.base_matrix()), task.safety_margin + 0.02).minimum
    sim.close()
    assert (clear >= task.safety_margin).all()
    with InverseDynamics(chain, task) as dynamics:
        tau = dynamics(qs)
    # The URDF's frames carry a tiny explicit mass (1e-6 kg), hence the tolerance (as in test_evaluator).
    assert result["path_objective"] == pytest.approx(float(np.sqrt((tau**2).mean(axis=0)).sum()), abs=1e-3)
    tsls = ", ".join(str(t + 1) for t in result["other_solutions"])  # messages count from 1
    assert f"other IK solutions than the evaluator's at TSL {tsls}" in result["stdout"]
    # The retry can take a while: a line says it has started (none without it).
    assert "no path on segment 1 between the evaluator's IK solutions; trying up to" in result["stderr"]
    assert "trying up to" not in alone["stderr"]


def test_one_other_pair_and_one_check_are_said_in_the_singular():
    """The retry's line and the reason said "up to 1 pairs" and "(1 checks each)"."""
    said: list[str] = []
    result = verify("H1-H2(45)-L3(45,S1)", "case-II-A", planning_checks=2, alternatives=1, say=said.append)
    assert not result.success
    assert said == [
        "moirs-gym: H1-H2(45)-L3(45,S1): no path on segment 1 between the evaluator's IK solutions; "
        "trying up to 1 pair of other IK solutions at its ends (1 check each) ..."
    ]
    assert result.reason.endswith(", nor between 1 other pair of IK solutions at its ends (1 check each)")


def test_a_budget_of_one_check_is_said_in_the_singular(tmp_path):
    """The reason and report.md said "a budget of 1 validity checks" and "1 checks each"."""
    from moirs_gym.report import verify_and_write
    from moirs_gym.task import as_task

    result = verify_and_write(ARM, as_task("case-II-A"), tmp_path, planning_checks=1, alternatives=1)
    assert not result.success and f"{NO_PATH} of 1 validity check, nor between" in result.reason, result.reason
    report = (tmp_path / "report.md").read_text()
    assert "a budget of 1 validity check per segment" in report and "(1 check each)" in report
    assert ", 1 check each, the first pair joined kept" in report
    assert "checks each" not in report and "1 validity checks" not in report


def test_a_tsl_the_task_repeats_keeps_one_solution_when_others_are_tried(tmp_path):
    """A cycle's home (TSL 1 again at the end) must end the path where it began: the retry over other IK
    solutions moved only one visit's solution (the start of the first segment, or the last goal). In a
    fresh process with a fixed task name (the name is in the task key, which seeds the IK), so the verdict
    does not depend on the tests before it."""
    from moirs_gym.task import as_task, save_task

    base = as_task("case-I-A")
    task = dataclasses.replace(base, name="home_cycle", tsls=(*base.tsls, base.tsls[0]))
    save_task(task, tmp_path / "home.yaml")
    arm = "H1-H3(C1)-L2(45)-L1(15)-L3(90,C2)"
    evaluation = evaluate(arm, task)
    assert evaluation.feasible and evaluation.tsls[0].q == evaluation.tsls[-1].q
    result = _path_json_of_a_fresh_verify(tmp_path, arm, str(tmp_path / "home.yaml"), "--planning-checks", "4000")
    assert any(s["attempts"] > 1 for s in result["segments"])  # other solutions were tried
    assert result["qs"][0] == result["qs"][-1] and not {0, len(task.tsls) - 1} & set(result["other_solutions"])


def test_a_segment_no_other_pair_joins_says_how_many_pairs_it_tried():
    """With a budget too small for any pair, the reason names the retry and its budget, and the segment
    counts every attempt (the evaluator's pair and the others)."""
    arm = "H1-H3(C1)-L2(45)-L1(15)-L3(90,C2)"
    result = verify(arm, "case-I-A", planning_checks=8, simplify_checks=0, alternatives=3)
    assert not result.success and result.failed_segment == 0
    assert result.reason.endswith("nor between 3 other pairs of IK solutions at its ends (2 checks each)"), (
        result.reason
    )
    assert result.segments[0].attempts == 4
    assert result.segments[0].checks_all_attempts > result.segments[0].planning_checks


def test_infeasible_design_reports_the_failing_tsl():
    task = Task(name="far", tsls=(TSL((0.3, 0.0, 0.3)), TSL((3.0, 0.0, 0.3))))
    result = verify(ARM, task)
    assert not result.success and result.failed_tsl == 1 and result.segments == []
    assert "TSL 2 not reached" in result.reason


def test_an_evaluation_of_another_task_of_the_same_name_is_refused(simple_case):
    """It was checked by name only, so a path between another cell's solutions was verified here."""
    chain, task, evaluation, _ = simple_case
    moved = dataclasses.replace(task, tsls=(TSL((0.3, 0.2, 0.3)), task.tsls[1]))
    with pytest.raises(InputError, match="evaluation: of another task named 'simple' \\(task key"):
        verify(chain, moved, evaluation)
    # Other obstacles at the same TSLs: another cell too, which the solutions' positions cannot tell.
    walled = dataclasses.replace(task, obstacles=task.obstacles[:1])
    with pytest.raises(InputError, match="of another task named 'simple'"):
        verify(chain, walled, evaluation)
    # An evaluation without a task key (made before it was recorded): its solutions must reach this task's TSLs.
    keyless = dataclasses.replace(evaluation, task_key="")
    with pytest.raises(InputError, match="TSL 1 reaches its target but is .* off this task.s: an evaluation"):
        verify(chain, moved, keyless)


def test_torques_along_a_slow_path_approach_the_static_torques(simple_case):
    chain, task, evaluation, _ = simple_case
    slow = verify(chain, task, evaluation, simplify_checks=2000, speed_scale=0.01, dt=0.5)
    assert slow.success
    traj = slow.trajectory
    static = gravity_torques(chain, forward(chain, traj.q, task.base_matrix()), task.payload_kg)
    scale = np.abs(static).max()
    assert scale > 0.05
    # gravity_torques is the evaluator's static model (itself held to PyBullet in test_evaluator).
    np.testing.assert_allclose(traj.tau, static, atol=0.01 * scale)
    # At normal speed the dynamic terms show: the slow path is not trivially the same.
    fast = simple_case[3].trajectory
    fast_static = gravity_torques(chain, forward(chain, fast.q, task.base_matrix()))
    assert np.abs(fast.tau - fast_static).max() > 0.01 * scale


def test_payload_adds_its_weight_at_the_tool(simple_case):
    chain, task, evaluation, _ = simple_case
    heavy = dataclasses.replace(task, payload_kg=0.5)
    from moirs_gym.planning import inverse_dynamics

    q = np.asarray(evaluation.tsls[0].q)[None]
    expected = gravity_torques(chain, forward(chain, q, heavy.base_matrix()), 0.5)
    np.testing.assert_allclose(inverse_dynamics(chain, heavy, q), expected, atol=1e-3)


@pytest.mark.parametrize("rpy", [(30.0, 20.0, 10.0), (90.0, 0.0, 0.0)], ids=["tilted", "wall"])
def test_path_torques_on_a_tilted_base_are_the_static_model_s(simple_case, rpy):
    """PyBullet's inverse dynamics of a fixed base ignores the orientation it was loaded with: a wall-mounted
    arm's path torques were an upright arm's (off by up to 7.7 Nm)."""
    from moirs_gym.planning import inverse_dynamics

    chain, task, _, _ = simple_case
    tilted = dataclasses.replace(task, base_rpy_deg=rpy, base_position=(0.1, 0.2, 0.3), payload_kg=0.5)
    q = np.random.default_rng(0).uniform(-1.5, 1.5, (6, chain.dof))
    expected = gravity_torques(chain, forward(chain, q, tilted.base_matrix()), 0.5)
    assert np.abs(expected - gravity_torques(chain, forward(chain, q, task.base_matrix()), 0.5)).max() > 0.1
    np.testing.assert_allclose(inverse_dynamics(chain, tilted, q), expected, atol=1e-3)


def test_time_parametrisation_is_a_synchronised_trapezoid():
    vertices = np.array([[0.0, 0.0], [1.0, -0.5]])
    v, a = np.array([1.0, 2.0]), np.array([4.0, 4.0])
    t, q, qd, qdd, flags, arrivals = time_parametrise(vertices, v, a, dt=0.001)
    # Joint 1 limits the motion: 1 rad at 1 rad/s with 0.25 s ramps takes 1.25 s.
    assert arrivals[-1] == pytest.approx(1.25)
    assert np.abs(qd[:, 0]).max() == pytest.approx(1.0)
    np.testing.assert_allclose(q[:, 1], -0.5 * q[:, 0])  # joints move in step
    np.testing.assert_allclose(q[-1], vertices[-1])
    assert flags[0] and flags[-1] and flags.sum() == 2


def _check_trajectory_csv(path: Path, plan: dict) -> None:
    """trajectory.csv is the timed path path.json sums up: it starts and ends at the TSL solutions, its time
    runs to the path's duration, its torques peak at path.json's max_torque and the waypoints are at rest."""
    assert path.is_file() == plan["success"]
    if not plan["success"]:
        return
    rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    header = path.read_text().splitlines()[0].split(",")
    n = len(plan["joints"])
    assert header == ["t", *(f"{k}{j}" for k in ("q", "qd", "qdd", "tau") for j in range(1, n + 1)),
                      "tool_x", "tool_y", "tool_z", "waypoint"]  # fmt: skip
    t, q, qd, tau, waypoint = (
        rows[:, 0],
        rows[:, 1 : 1 + n],
        rows[:, 1 + n : 1 + 2 * n],
        rows[:, 1 + 3 * n : 1 + 4 * n],
        rows[:, -1],
    )
    assert t[0] == 0 and np.all(np.diff(t) >= 0) and t[-1] == pytest.approx(plan["duration"], rel=1e-6)
    np.testing.assert_allclose(q[0], plan["qs"][0], atol=1e-8)
    np.testing.assert_allclose(q[-1], plan["qs"][-1], atol=1e-8)
    np.testing.assert_allclose(np.abs(tau).max(axis=0), plan["max_torque"], rtol=1e-6)
    assert waypoint[0] == waypoint[-1] == 1 and np.abs(qd[waypoint == 1]).max() < 1e-6


def test_cli_verify_writes_the_report(simple_case, tmp_path, capsys):
    import json

    from moirs_gym.cli import main
    from moirs_gym.task import save_task

    _, task, _, _ = simple_case
    save_task(task, tmp_path / "task.yaml")
    status = main(
        ["verify", ARM, "--task", str(tmp_path / "task.yaml"), "--out", str(tmp_path / "v"), "--time-limit", "5"]
    )
    out = json.loads((tmp_path / "v" / "path.json").read_text())
    assert {p.name for p in (tmp_path / "v").iterdir()} >= {"path.json", "torques.png", "path.png", "report.md"}
    assert status == (0 if out["success"] else 1)
    assert len(out["joints"]) == 3 and out["joints"][0]["torque_nominal"] > 0
    assert "![torques](torques.png)" in (tmp_path / "v" / "report.md").read_text() or not out["success"]
    _check_trajectory_csv(tmp_path / "v" / "trajectory.csv", out)
    assert main(["verify", "--task", str(tmp_path / "task.yaml"), "--out", str(tmp_path / "w")]) == 2
    assert "COMPOSITION or --robot" in capsys.readouterr().err


def test_cli_evaluate_an_industrial_robot(capsys):
    import json

    from moirs_gym.cli import main

    assert main(["evaluate", "--robot", "ur10", "--task", "envs/case_II_B.yaml", "--json"]) == 0
    e = json.loads(capsys.readouterr().out)
    assert e["composition"] == "ur10" and e["dof"] == 6 and e["constraints"]["reachability"]


def _verify_in_a_fresh_process(out, burners: int = 0) -> dict:
    """``moirs-gym verify`` of the README's I-A design in a new process, beside ``burners`` busy loops."""
    import json
    import subprocess
    import sys

    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(burners)]
    try:
        task = Path(__file__).resolve().parent.parent / "envs" / "case_I_A.yaml"
        cmd = [sys.executable, "-m", "moirs_gym.cli", "verify", "H3(S1)-H2(30)-H3(45,S2)", "--task", str(task)]
        subprocess.run([*cmd, "--out", str(out)], check=True, capture_output=True, timeout=900)
    finally:
        for b in busy:
            b.kill()
            b.wait()
    return json.loads((out / "path.json").read_text())


@pytest.mark.slow
def test_the_same_verification_gives_the_same_path_on_a_busy_machine(tmp_path):
    """The budget is counted in validity checks, so CPU load changes the planning time, not the path."""
    quiet = _verify_in_a_fresh_process(tmp_path / "quiet")
    busy = _verify_in_a_fresh_process(tmp_path / "busy", burners=2)
    assert quiet["success"] and busy["success"]
    for a, b in zip(quiet["segments"], busy["segments"], strict=True):
        assert a["planning_checks"] == b["planning_checks"] and a["waypoints"] == b["waypoints"]
