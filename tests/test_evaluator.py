"""The evaluator against independent recomputation: yourdfpy FK, a fresh PyBullet client, the URDF's inertials."""

from __future__ import annotations

import dataclasses
import itertools
import json
import pickle
import subprocess
import sys
import threading

import numpy as np
import pytest
import yaml
import yourdfpy

from moirs_gym.bullet import BulletClient, capture_c_output, pybullet
from moirs_gym.design import random_design
from moirs_gym.evaluator import Evaluator, EvaluatorPool, Settings, evaluate
from moirs_gym.ik import Targets, solve
from moirs_gym.kinematics import build_chain, forward, library_reach, reach_bound, rpy_matrix
from moirs_gym.task import task_from_dict
from moirs_gym.urdf import write_urdf

G = 9.81


def clutter_task(rng: np.random.Generator, n_boxes: int = 12, n_tsls: int = 3, mode: str = "position") -> dict:
    """A task dict with random boxes and TSLs in a 0.8 m cube in front of the robot."""
    tsls = [
        {"position": [float(v) for v in rng.uniform([0.1, -0.5, 0.1], [0.6, 0.5, 0.6])], "mode": mode}
        | ({"rpy_deg": [float(v) for v in rng.uniform(-180, 180, 3)]} if mode != "position" else {})
        for _ in range(n_tsls)
    ]
    boxes = [
        {
            "type": "box",
            "center": [float(v) for v in rng.uniform([-0.7, -0.7, 0.05], [0.7, 0.7, 0.7])],
            "size": [float(v) for v in rng.uniform(0.05, 0.15, 3)],
            "rpy_deg": [0.0, 0.0, float(rng.uniform(0, 90))],
        }
        for _ in range(n_boxes)
    ]
    return {"name": f"clutter-{rng.integers(1 << 30)}", "tsls": tsls, "obstacles": boxes}


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    """Evaluations of random designs on random cluttered tasks, with each design's URDF."""
    rng = np.random.default_rng(7)
    ev = Evaluator()
    out = []
    for i in range(24):
        task = task_from_dict(clutter_task(rng, mode=["position", "axis"][i % 2]))
        design = random_design(rng, dof=int(rng.integers(3, 7)))
        e = ev.evaluate(design, task)
        urdf = write_urdf(design, tmp_path_factory.mktemp(f"robot{i}"), filename=f"robot_{i}.urdf")
        out.append((design, task, e, urdf))
    return out


def _pose(urdf_model: yourdfpy.URDF, q: list[float], link: str) -> np.ndarray:
    urdf_model.update_cfg(np.asarray(q))
    return urdf_model.get_transform(link, urdf_model.base_link)


def test_tool0_at_reported_q_matches_yourdfpy(evaluated):
    checked = 0
    for _design, task, e, urdf in evaluated:
        model = yourdfpy.URDF.load(str(urdf), load_meshes=False, build_collision_scene_graph=False)
        for t, tsl in zip(e.tsls, task.tsls, strict=True):
            tool = _pose(model, t.q, "tool0")
            err = np.linalg.norm(tool[:3, 3] - np.asarray(tsl.position))
            assert err == pytest.approx(t.position_error, abs=1e-6)
            if tsl.mode == "axis":
                cos = np.clip(tool[:3, 2] @ tsl.rotation()[:, 2], -1, 1)
                assert np.degrees(np.arccos(cos)) == pytest.approx(t.angle_error_deg, abs=1e-4)
            if t.reached:
                assert err <= task.tolerance_position
                checked += 1
    assert checked > 10


def _link_graph(model: yourdfpy.URDF) -> dict:
    """For each link: its rigid body (the nearest revolute joint above it) and its module prefix."""
    parent_joint = {j.child: j for j in model.robot.joints}
    body = {}
    for link in model.link_map:
        name, joint = link, parent_joint.get(link)
        while joint is not None and joint.type == "fixed":
            name = joint.parent
            joint = parent_joint.get(name)
        body[link] = joint.name if joint is not None else "base"
    return {"body": body, "parent_joint": parent_joint}


def _quaternion(rot: np.ndarray) -> list[float]:
    """(x, y, z, w) of a rotation matrix (pybullet's Euler helper uses another order than ours)."""
    w = np.sqrt(max(0.0, 1 + np.trace(rot))) / 2
    return [(rot[2, 1] - rot[1, 2]) / (4 * w), (rot[0, 2] - rot[2, 0]) / (4 * w), (rot[1, 0] - rot[0, 1]) / (4 * w), w]


def _fresh_distances(urdf, q, task, cap):
    """Obstacle, floor and self distances from a new PyBullet client loading the URDF (independent of sim.py)."""
    with capture_c_output():
        c = BulletClient(connection_mode=pybullet.DIRECT)
    try:
        c.setPhysicsEngineParameter(enableFileCaching=0)
        base = task.base_matrix()
        robot = c.loadURDF(
            str(urdf),
            basePosition=base[:3, 3].tolist(),
            baseOrientation=_quaternion(base[:3, :3]),
            useFixedBase=True,
            flags=pybullet.URDF_USE_IMPLICIT_CYLINDER,
        )
        revolute = [j for j in range(c.getNumJoints(robot)) if c.getJointInfo(robot, j)[2] == pybullet.JOINT_REVOLUTE]
        for j, v in zip(revolute, q, strict=True):
            c.resetJointState(robot, j, v)
        obstacles = []
        for o in task.obstacles:
            shape = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=[s / 2 for s in o.size])
            quat = _quaternion(rpy_matrix(np.radians(o.rpy_deg)))
            obstacles.append(c.createMultiBody(0, shape, basePosition=o.center, baseOrientation=quat))
        floor = c.createMultiBody(
            0, c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=[5, 5, 0.05]), basePosition=[0, 0, -0.05]
        )
        model = yourdfpy.URDF.load(str(urdf), load_meshes=False, build_collision_scene_graph=False)
        graph = _link_graph(model)
        names = {c.getJointInfo(robot, j)[12].decode(): j for j in range(c.getNumJoints(robot))}
        parts = [n for n in names if n.startswith("m") and "_flange" not in n and model.link_map[n].collisions]
        d_obs = d_floor = d_self = cap
        for n in parts:
            # The first module's fixed parts stand on the floor, a table or a wall: they count only inside.
            counts = (lambda d: d < -0.001) if graph["body"][n] == "base" else (lambda d: True)
            for ob in obstacles:
                for pt in c.getClosestPoints(robot, ob, cap, linkIndexA=names[n]):
                    d_obs = min(d_obs, pt[8]) if counts(pt[8]) else d_obs
            for pt in c.getClosestPoints(robot, floor, cap, linkIndexA=names[n]):
                d_floor = min(d_floor, pt[8]) if counts(pt[8]) else d_floor
        joints = {j.name: j for j in model.robot.joints}
        for a, b in itertools.combinations(parts, 2):
            ba, bb = graph["body"][a], graph["body"][b]
            if ba == bb or a.split("_")[0] == b.split("_")[0]:
                continue  # rigid together, or within one module
            casing_of = {joints[x].parent: x for x in (ba, bb) if x != "base"}
            if casing_of.get(a) == bb or casing_of.get(b) == ba:
                continue  # a joint's casing against the parts riding its flange
            for pt in c.getClosestPoints(robot, robot, cap, linkIndexA=names[a], linkIndexB=names[b]):
                d_self = min(d_self, pt[8])
        return d_obs, d_floor, d_self
    finally:
        c.disconnect()


def test_distances_match_a_fresh_pybullet_client(evaluated):
    compared = 0
    for _design, task, e, urdf in evaluated[:12]:
        for t in e.tsls:
            d_obs, d_floor, d_self = _fresh_distances(urdf, t.q, task, e.distance_cap)
            assert t.min_obstacle_distance == pytest.approx(d_obs, abs=2e-4)
            assert t.min_floor_distance == pytest.approx(d_floor, abs=2e-4)
            assert t.min_self_distance == pytest.approx(d_self, abs=2e-4)
            assert t.collision_free == (min(d_obs, d_floor, d_self) >= task.safety_margin)
            compared += min(d_obs, d_floor, d_self) < e.distance_cap
    assert compared > 5  # enough configurations actually near something


# A base on a table top, on a wall, and lying in the floor: the first module touches the first two (no
# collision: it stands on them) and is 45 mm inside the last (a collision wherever the arm reaches).
STANDING = {
    "table": {"base": {"position": [0, 0, 0.3]}, "obstacles": [{"center": [0, 0, 0.15], "size": [0.6, 0.6, 0.3]}]},
    "wall": {
        "base": {"position": [0, 0, 0.6], "rpy_deg": [0, 90, 0]},
        "obstacles": [{"center": [-0.05, 0, 0.6], "size": [0.1, 1.0, 1.2]}],
    },
    "in the floor": {"base": {"position": [0, 0, 0], "rpy_deg": [0, 90, 0]}, "obstacles": []},
}


@pytest.mark.parametrize("where", list(STANDING))
def test_the_first_module_stands_on_a_table_or_wall_but_not_in_the_floor(where, tmp_path):
    d = STANDING[where]
    at = np.asarray(d["base"]["position"], dtype=float)
    obstacles = [{"type": "box", **o} for o in d["obstacles"]]
    rng = np.random.default_rng(3)
    tsls = [{"position": (at + rng.uniform([0.15, -0.3, 0.1], [0.45, 0.3, 0.4])).tolist()} for _ in range(3)]
    if where == "wall":  # in front of the wall, which faces +x
        tsls = [{"position": [0.3, float(y), 0.6 + float(z)]} for y, z in rng.uniform(-0.3, 0.3, (3, 2))]
    task = task_from_dict({"name": where, "base": d["base"], "tsls": tsls, "obstacles": obstacles})
    solved = []
    for i in range(6):
        design = random_design(rng, dof=int(rng.integers(3, 7)))
        e = evaluate(design, task)
        urdf = write_urdf(design, tmp_path / f"r{i}", filename=f"robot_{i}.urdf")
        for t in (t for t in e.tsls if t.reached):
            d_obs, d_floor, d_self = _fresh_distances(urdf, t.q, task, e.distance_cap)
            assert t.min_obstacle_distance == pytest.approx(d_obs, abs=2e-4)
            assert t.min_floor_distance == pytest.approx(d_floor, abs=2e-4)
            solved.append(t)
    assert len(solved) >= 3
    if where == "in the floor":  # the base block is inside the ground at every solution
        assert all(t.min_floor_distance < -0.04 and not t.collision_free for t in solved)
    else:  # touching its table or wall is no collision (it made every solution one)
        assert any(t.min_obstacle_distance > task.safety_margin for t in solved)


def _gravity_from_urdf(model: yourdfpy.URDF, q: list[float]) -> np.ndarray:
    """Static torques from the URDF's inertials alone: tau_i = z_i . sum_k (c_k - p_i) x m_k g."""
    model.update_cfg(np.asarray(q))
    revolute = [j for j in model.robot.joints if j.type == "revolute"]
    below = {}  # links downstream of each joint
    children = {}
    for j in model.robot.joints:
        children.setdefault(j.parent, []).append(j)
    for joint in revolute:
        stack, links = [joint.child], []
        while stack:
            link = stack.pop()
            links.append(link)
            stack += [j.child for j in children.get(link, [])]
        below[joint.name] = links
    tau = []
    for joint in revolute:
        frame = model.get_transform(joint.child, model.base_link)
        p, z = frame[:3, 3], frame[:3, :3] @ np.asarray(joint.axis)
        total = np.zeros(3)
        for link in below[joint.name]:
            inertial = model.link_map[link].inertial
            origin = np.eye(4) if inertial.origin is None else inertial.origin
            world = model.get_transform(link, model.base_link) @ origin
            total += np.cross(world[:3, 3] - p, inertial.mass * np.array([0, 0, G]))
        tau.append(z @ total)
    return np.array(tau)


def test_torques_match_the_urdf_inertials_and_pybullet(evaluated):
    with capture_c_output():
        c = BulletClient(connection_mode=pybullet.DIRECT)
    c.setPhysicsEngineParameter(enableFileCaching=0)
    c.setGravity(0, 0, -G)
    try:
        for _design, _task, e, urdf in evaluated:
            model = yourdfpy.URDF.load(str(urdf), load_meshes=False, build_collision_scene_graph=False)
            c.resetSimulation()  # removeBody reuse corrupts PyBullet's inverse dynamics
            c.setGravity(0, 0, -G)
            robot = c.loadURDF(str(urdf), useFixedBase=True, flags=pybullet.URDF_USE_INERTIA_FROM_FILE)
            movable = [j for j in range(c.getNumJoints(robot)) if c.getJointInfo(robot, j)[2] != pybullet.JOINT_FIXED]
            for t in e.tsls:
                by_hand = _gravity_from_urdf(model, t.q)
                zeros = [0.0] * len(movable)
                bullet = np.array(c.calculateInverseDynamics(robot, list(t.q), zeros, zeros))
                # The URDF's frames carry a tiny explicit mass (1e-6 kg), hence the tolerance.
                np.testing.assert_allclose(t.torques, by_hand, atol=1e-4)
                np.testing.assert_allclose(t.torques, bullet, atol=1e-3)
                assert t.within_torque == bool((np.abs(t.torques) <= build_chain(_design).torque_nominal).all())
    finally:
        c.disconnect()


def test_objective_is_the_sum_of_rms_torques(evaluated):
    for _design, _task, e, _urdf in evaluated:
        reached = [t for t in e.tsls if t.reached]
        if not reached:
            assert e.objective is None
            continue
        tau = np.array([t.torques for t in reached])
        assert e.objective == pytest.approx(np.sqrt((tau**2).mean(axis=0)).sum())
        assert e.feasible == (e.constraints["reachability"] and e.constraints["collision"] and e.constraints["torque"])


@pytest.mark.parametrize("mode", [0, 1])
def test_ik_reaches_fk_targets(mode):
    """>= 99 % of 500 targets made by forward kinematics of the same design (no obstacles)."""
    rng = np.random.default_rng(100 + mode)
    s = Settings()
    hits = 0
    for _ in range(500):
        chain = build_chain(random_design(rng, dof=int(rng.integers(2, 7))))
        tool = forward(chain, rng.uniform(chain.joint_lower, chain.joint_upper, (1, chain.dof))).tool
        targets = Targets(tool[:, :3, 3], tool[:, :3, :3], np.array([mode]))
        seed = int(rng.integers(1 << 63))
        r = solve(chain, targets, seed, seeds=s.seeds, enough=s.enough, max_iterations=s.max_iterations)
        hits += bool(r.converged.any())
    assert hits / 500 >= 0.99


def test_reach_bound_bounds_forward_kinematics():
    rng = np.random.default_rng(8)
    for _ in range(200):
        chain = build_chain(random_design(rng))
        f = forward(chain, rng.uniform(-np.pi, np.pi, (50, chain.dof)))
        reach = np.linalg.norm(f.tool[:, :3, 3] - chain.joint_fixed[0][:3, 3], axis=1)
        assert reach.max() <= reach_bound(chain) + 1e-9


def test_library_reach_bounds_every_designs_reach_from_the_base():
    rng = np.random.default_rng(9)
    bounds = []
    for _ in range(2000):
        chain = build_chain(random_design(rng))
        bounds.append(np.linalg.norm(chain.joint_fixed[0][:3, 3]) + reach_bound(chain))
    assert max(bounds) <= library_reach() < 2 * max(bounds)


def test_deterministic_for_a_seed_and_cached():
    rng = np.random.default_rng(3)
    task = task_from_dict(clutter_task(rng))
    design = random_design(rng, dof=4)
    a = Evaluator().evaluate(design, task, seed=5).to_dict()
    ev = Evaluator()
    b = ev.evaluate(design, task, seed=5)
    assert ev.evaluate(design, task, seed=5) is b and ev.cache_hits == 1
    b = b.to_dict()
    for d in (a, b):
        d.pop("eval_seconds")
    assert a == b


def test_results_are_the_objects_their_constructors_make():
    """The evaluator builds its results without their dataclasses' __init__ (_made): the same objects."""
    rng = np.random.default_rng(5)
    e = Evaluator().evaluate(random_design(rng, dof=4), task_from_dict(clutter_task(rng)))
    for made in (e, *e.tsls):
        fields = {f.name: getattr(made, f.name) for f in dataclasses.fields(made)}
        built = type(made)(**fields)
        assert vars(made) == vars(built)
        assert {k: type(v) for k, v in vars(made).items()} == {k: type(v) for k, v in vars(built).items()}


def test_a_result_is_read_only_since_the_cache_hands_it_out_again():
    rng = np.random.default_rng(3)
    task = task_from_dict(clutter_task(rng))
    e = Evaluator().evaluate(random_design(rng, dof=4), task)
    with pytest.raises(dataclasses.FrozenInstanceError):
        e.objective = 99.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        e.tsls[0].reached = True
    with pytest.raises(TypeError):
        e.tsls[0].q[0] = 123.0  # a tuple
    for change in (
        lambda: e.constraints.__setitem__("collision", False),  # it changed the next caller's result too
        lambda: e.settings.update(seeds=1),
        lambda: e.constraints.pop("torque"),
    ):
        with pytest.raises(TypeError, match="read-only"):
            change()
    again = pickle.loads(pickle.dumps(e))  # evaluations cross process pools
    assert again == e and dataclasses.replace(e, feasible=not e.feasible).constraints == e.constraints
    with pytest.raises(TypeError, match="read-only"):
        again.constraints["collision"] = False  # still read-only where it arrives
    with pytest.raises(TypeError, match="read-only"):
        e.constraints.__init__({"z": 1})
    assert yaml.safe_load(yaml.safe_dump(dataclasses.asdict(e)))["constraints"] == dict(e.constraints)
    d = e.to_dict()
    assert type(d["constraints"]) is dict and type(d["settings"]) is dict
    assert isinstance(d["tsls"], list) and isinstance(d["tsls"][0]["q"], list)  # plain JSON/YAML data


def test_threads_sharing_an_evaluator_take_turns_and_agree_with_one_thread():
    """PyBullet's client is not thread-safe: two threads on one evaluator once ended the process."""
    rng = np.random.default_rng(21)
    tasks = [task_from_dict(clutter_task(rng)) for _ in range(2)]
    designs = [random_design(rng) for _ in range(25)]

    def strip(e):
        return {k: v for k, v in e.to_dict().items() if k != "eval_seconds"}

    with Evaluator(cache_size=0) as alone:
        expected = [[strip(alone.evaluate(d, t)) for d in designs] for t in tasks]
    shared, got = Evaluator(cache_size=0), [None, None]

    def work(i: int) -> None:
        got[i] = [strip(shared.evaluate(d, tasks[i])) for d in designs]

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    shared.close()
    assert got == expected


THREADS_OF_THEIR_OWN = """
import json, threading
import numpy as np
from moirs_gym.design import random_design
from moirs_gym.evaluator import Evaluator
from moirs_gym.task import load_task

task, rng = load_task("case-I-A"), np.random.default_rng(5)
designs = [[random_design(rng) for _ in range(12)] for _ in range(2)]
strip = lambda e: {k: v for k, v in e.to_dict().items() if k != "eval_seconds"}
got, errors = [[], []], []

def work(i):
    try:
        for _ in range(4):  # a new evaluator each round: its client's connect swaps stdout for PyBullet's banner
            with Evaluator(cache_size=0) as evaluator:
                got[i].append([strip(evaluator.evaluate(d, task)) for d in designs[i]])
    except BaseException as e:
        errors.append(repr(e))

threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
for t in threads:
    t.start()
for t in threads:
    t.join()
with Evaluator(cache_size=0) as alone:
    expected = [[strip(alone.evaluate(d, task)) for d in ds] for ds in designs]
print(json.dumps({"errors": errors, "same": all(rounds == [e] * 4 for rounds, e in zip(got, expected))}))
"""


def test_evaluators_of_their_own_in_two_threads_agree_with_one_thread_and_keep_stdout():
    """Two evaluators in two threads shared the chains' row tables unguarded (a KeyError or IndexError now and
    then), and their clients' connects swapped stdout at once: one restored the other's temp file as
    stdout, and what the program printed after that was lost (it seemed to end silently)."""
    for _ in range(3):
        out = subprocess.run([sys.executable, "-c", THREADS_OF_THEIR_OWN], capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stderr
        assert out.stdout.strip(), "the program's output was lost"
        assert json.loads(out.stdout.strip().splitlines()[-1]) == {"errors": [], "same": True}


def test_pool_matches_one_process():
    rng = np.random.default_rng(11)
    task = task_from_dict(clutter_task(rng))
    designs = [random_design(rng) for _ in range(16)]
    with EvaluatorPool(1) as one, EvaluatorPool(2) as two:
        a, b = one.map(designs, task), two.map(designs, task)
    strip = [{k: v for k, v in e.to_dict().items() if k != "eval_seconds"} for e in a]
    assert strip == [{k: v for k, v in e.to_dict().items() if k != "eval_seconds"} for e in b]


def test_unreachable_and_blocked_tsls_give_clear_results():
    task = task_from_dict(
        {
            "name": "odd",
            "tsls": [{"position": [3.0, 0.0, 0.5]}, {"position": [0.3, 0.0, 0.3]}],
            "obstacles": [{"type": "box", "center": [0.3, 0.0, 0.3], "size": [0.2, 0.2, 0.2]}],
        }
    )
    e = evaluate("H1-H2-L3(S2)-L4(C2)", task)
    assert not e.feasible and not e.constraints["reachability"]
    assert not e.tsls[0].reached and e.tsls[0].position_error > 1.0
    assert e.tsls[1].min_obstacle_distance < 0  # inside the box, whatever it reaches
    assert e.worst_penetration > 0.01


def test_non_finite_targets_raise():
    task = task_from_dict({"name": "nan", "tsls": [{"position": [0.3, 0.0, 0.3]}]})
    bad = type(task.tsls[0])(position=(float("nan"), 0.0, 0.3))
    with pytest.raises(ValueError, match=r"tsls\[0\]\.position\[0\]: expected a finite number"):  # built: refused
        type(task)(name="nan", tsls=(bad,))


def test_cli_json_has_the_documented_keys(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "moirs_gym.cli", "evaluate", "H1-H4(-45,S2)-H3(45,S2)", "--task", "envs/case_I_A.yaml",
         "--json", "--urdf-out", str(tmp_path / "u")],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    d = json.loads(out.stdout)  # exactly one JSON object, nothing else on stdout
    for key in ("composition", "dof", "feasible", "objective", "constraints", "tsls", "eval_seconds"):
        assert key in d
    assert set(d["constraints"]) == {"reachability", "collision", "torque"}
    for t in d["tsls"]:
        for key in ("index", "reached", "position_error", "angle_error_deg", "q", "min_distance", "torques"):
            assert key in t
    assert (tmp_path / "u" / "robot.urdf").is_file()


@pytest.mark.parametrize(
    "args, message",
    [
        (["H1-L1-H1", "--task", "envs/case_I_A.yaml"], "variant-order"),
        (["H1-H2", "--task", "missing.yaml"], "no such task file"),
        (["H1-H2(15)", "--task", "envs/case_III.yaml"], "conventional-only"),
    ],
)
def test_cli_bad_input(args, message):
    out = subprocess.run([sys.executable, "-m", "moirs_gym.cli", "evaluate", *args], capture_output=True, text=True)
    assert out.returncode == 2
    assert message in out.stderr and "Traceback" not in out.stderr


def _rss_kb() -> int:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS"))


@pytest.mark.slow
def test_5000_evaluations_match_fresh_processes_and_memory_stays_flat(tmp_path):
    rng = np.random.default_rng(2024)
    task_dict = clutter_task(rng, n_boxes=20, n_tsls=4)
    task = task_from_dict(task_dict)
    designs = [random_design(rng) for _ in range(5000)]
    ev = Evaluator(cache_size=0)  # measure the simulator, not the evaluation cache
    for _ in range(1000):  # fill the bounded chain caches first
        ev.evaluate(random_design(rng), task)
    sample = list(range(0, 5000, 125))
    before = _rss_kb()
    results = {}
    for i, d in enumerate(designs):
        e = ev.evaluate(d, task)
        if i in sample:
            results[i] = e
    after = _rss_kb()
    print(f"RSS before {before / 1024:.1f} MiB, after {after / 1024:.1f} MiB")
    assert after - before < 10 * 1024
    (tmp_path / "task.json").write_text(json.dumps(task_dict))
    (tmp_path / "designs.json").write_text(json.dumps([designs[i].format() for i in sample]))
    script = (
        "import json,sys; from moirs_gym.design import Design; from moirs_gym.evaluator import Evaluator;"
        "from moirs_gym.task import load_task; t=load_task(sys.argv[1]);"
        "print(json.dumps([Evaluator().evaluate(Design.parse(s), t).to_dict() for s in json.load(open(sys.argv[2]))]))"
    )
    out = subprocess.run(
        [sys.executable, "-c", script, str(tmp_path / "task.json"), str(tmp_path / "designs.json")],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    fresh = json.loads(out.stdout)
    for i, f in zip(sample, fresh, strict=True):
        mine = results[i].to_dict()
        mine.pop("eval_seconds")
        f.pop("eval_seconds")
        assert mine == f


def test_a_repeated_tsl_gets_one_solution():
    """A cycle's home written first and last: each copy found its own IK solution (other random starts), so the
    arm ended the cycle in another configuration than it started it."""
    task = task_from_dict(
        {
            "name": "cycle",
            "tsls": [{"position": [0.35, 0.2, 0.35]}, {"position": [0.3, -0.2, 0.3]}, {"position": [0.35, 0.2, 0.35]}],
        }
    )
    for composition in ("H1-H4(-45,S2)-H3(45,C2)", "H1-H2(90)-H3(S2)-L1-L4(S1)"):
        e = evaluate(composition, task)
        assert [r.index for r in e.tsls] == [0, 1, 2]
        assert dataclasses.replace(e.tsls[2], index=0) == e.tsls[0], composition


def test_ctrl_c_inside_a_kernel_is_a_keyboard_interrupt_and_the_evaluator_goes_on(monkeypatch):
    # numba turns a Ctrl-C landing as a kernel returns into this SystemError (its cause the KeyboardInterrupt);
    # a notebook's Ctrl-C (or `except KeyboardInterrupt`) must see a KeyboardInterrupt.
    import moirs_gym.evaluator as evaluator_module

    def interrupted(*args, **kwargs):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as ctrl_c:
            raise SystemError(
                "CPUDispatcher(<function _solve_batch>) returned a result with an exception set"
            ) from ctrl_c

    def broken(*args, **kwargs):
        raise SystemError("a real one")

    task = task_from_dict({"name": "ki", "tsls": [{"position": [0.3, 0.0, 0.4]}]})
    ev = Evaluator()
    for kernel, raised in ((interrupted, KeyboardInterrupt), (broken, SystemError)):
        with monkeypatch.context() as m:
            m.setattr(evaluator_module, "solve", kernel)
            with pytest.raises(raised):
                ev.evaluate("H1-H4(-45,S2)-H3(45,S2)", task)
    after, fresh = (e.evaluate("H1-H4(-45,S2)-H3(45,S2)", task) for e in (ev, Evaluator()))
    assert dataclasses.replace(after, eval_seconds=0.0) == dataclasses.replace(fresh, eval_seconds=0.0)
