"""The UR10 and Kinova Gen3 baselines: textbook DH kinematics, loadable URDFs, and the evaluator on them."""

from __future__ import annotations

import math
import shutil
import subprocess
import uuid

import numpy as np
import pytest

from moirs_gym.baselines import ROBOTS, robot_chain
from moirs_gym.evaluator import evaluate
from moirs_gym.kinematics import forward, gravity_torques
from moirs_gym.planning import inverse_dynamics
from moirs_gym.task import TSL, Task, load_task
from moirs_gym.urdf import write_urdf


def _dh(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """The textbook standard-DH link transform Rz(θ)·Tz(d)·Tx(a)·Rx(α), written out."""
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array(
        [[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d], [0, 0, 0, 1]], dtype=float
    )


def _ur10_fk(q: np.ndarray) -> np.ndarray:
    d = [0.1273, 0, 0, 0.163941, 0.1157, 0.0922]
    a = [0, -0.612, -0.5723, 0, 0, 0]
    alpha = [math.pi / 2, 0, 0, math.pi / 2, -math.pi / 2, 0]
    t = np.eye(4)
    for i in range(6):
        t = t @ _dh(q[i], d[i], a[i], alpha[i])
    return t


def _gen3_fk(q: np.ndarray) -> np.ndarray:
    """Kinova's Gen3 7-DoF classic DH table (user guide): base frame flipped about x, θ offsets of π."""
    d = [
        -(0.1564 + 0.1284),
        -(0.0054 + 0.0064),
        -(0.2104 + 0.2104),
        -(0.0064 + 0.0064),
        -(0.2084 + 0.1059),
        0,
        -(0.1059 + 0.0615),
    ]
    alpha = [math.pi / 2] * 6 + [math.pi]
    offset = [0] + [math.pi] * 6
    t = np.diag([1.0, -1.0, -1.0, 1.0])
    for i in range(7):
        t = t @ _dh(q[i] + offset[i], d[i], 0.0, alpha[i])
    return t


@pytest.mark.parametrize("name, textbook", [("ur10", _ur10_fk), ("gen3", _gen3_fk)])
def test_forward_kinematics_matches_the_textbook_dh(name, textbook):
    chain = robot_chain(name)
    rng = np.random.default_rng(0)
    qs = rng.uniform(-np.pi, np.pi, (20, chain.dof))
    tool = forward(chain, qs).tool
    for q, t in zip(qs, tool, strict=True):
        np.testing.assert_allclose(t, textbook(q), atol=1e-12)


def test_published_reach():
    # UR10 stretched out at zero: a2 + a3 along x, d4 + d6 sideways, d1 - d5 high; the Gen3 stands 1.187 m tall.
    np.testing.assert_allclose(forward(robot_chain("ur10"), np.zeros(6)).tool[:3, 3], [-1.1843, -0.256141, 0.0116])
    np.testing.assert_allclose(forward(robot_chain("gen3"), np.zeros(7)).tool[:3, 3], [0, -0.0246, 1.1873], atol=1e-12)


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_urdf_loads_matches_fk_and_passes_check_urdf(name, tmp_path, bullet, c_output):
    chain = robot_chain(name)
    path = write_urdf(chain, tmp_path, filename=f"{name}_{uuid.uuid4().hex}.urdf")
    if shutil.which("check_urdf"):
        out = subprocess.run(["check_urdf", str(path)], capture_output=True, text=True)
        assert out.returncode == 0, out.stdout + out.stderr
    import pybullet as p

    with c_output():
        body = bullet.loadURDF(str(path), useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE)
    info = [bullet.getJointInfo(body, j) for j in range(bullet.getNumJoints(body))]
    revolute = [i[0] for i in info if i[2] == p.JOINT_REVOLUTE]
    tool = next(i[0] for i in info if i[12] == b"tool0")
    assert len(revolute) == chain.dof
    q = np.random.default_rng(1).uniform(-1.5, 1.5, chain.dof)
    for j, v in zip(revolute, q, strict=True):
        bullet.resetJointState(body, j, float(v))
    state = bullet.getLinkState(body, tool, computeForwardKinematics=True)
    np.testing.assert_allclose(state[4], forward(chain, q).tool[:3, 3], atol=1e-6)
    # The published masses are all there (with the fixed base), and torques agree with the numpy model.
    masses = sum(bullet.getDynamicsInfo(body, i[0])[0] for i in info)
    assert masses == pytest.approx(sum(ROBOTS[name].masses) + ROBOTS[name].base_mass, rel=1e-3)
    task = Task(name="none", tsls=(TSL((0.5, 0, 0.5)),))
    np.testing.assert_allclose(
        inverse_dynamics(chain, task, q[None])[0], gravity_torques(chain, forward(chain, q[None]))[0], atol=1e-3
    )


def test_zero_pose_is_free_of_self_collision():
    from moirs_gym.sim import Sim

    sim = Sim()
    sim.set_task(Task(name="open", tsls=(TSL((0.5, 0, 0.5)),), floor=False))
    try:
        for name in ROBOTS:
            chain = robot_chain(name)
            clearance = sim.clearance(chain, forward(chain, np.zeros((1, chain.dof))), 0.05)
            assert clearance.self[0] >= 0.01, name
    finally:
        sim.close()


def test_evaluator_runs_on_the_baselines_in_the_farm():
    task = load_task("envs/case_II_B.yaml")
    ur10, gen3 = evaluate(robot_chain("ur10"), task), evaluate(robot_chain("gen3"), task)
    assert ur10.composition == "ur10" and ur10.dof == 6 and len(ur10.tsls) == 3
    assert gen3.composition == "gen3" and gen3.dof == 7
    # The paper's claims on case II-B/III: the UR10 reaches every TSL but collides; the Gen3 does not reach.
    assert ur10.constraints["reachability"] and not ur10.constraints["collision"] and not ur10.feasible
    assert not gen3.constraints["reachability"] and not gen3.feasible


def test_unknown_robot():
    with pytest.raises(ValueError, match="unknown robot"):
        robot_chain("puma560")
