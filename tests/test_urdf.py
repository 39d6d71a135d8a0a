"""The generated URDF against yourdfpy, PyBullet, check_urdf and an independent reading of SPEC §2."""

from __future__ import annotations

import dataclasses
import math
import shutil
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import yaml
import yourdfpy

from moirs_gym.design import Design, random_design
from moirs_gym.kinematics import build_chain, forward
from moirs_gym.library import LIBRARY_FILE
from moirs_gym.urdf import MESH_DIR, matrix_to_rpy, urdf_string, write_ros_package, write_urdf

# The library read straight from its YAML, so the checks below do not go through library.py.
LIB = yaml.safe_load(LIBRARY_FILE.read_text())
N_RANDOM = 300
# Every unit, every link, both variants, and a 6-DoF arm.
SAMPLE = [
    "H1-H2-L3(S1)-L4(30,S2)",
    "H3(C1)-H4(-45,C2)-L1(90)",
    "H1-H4(-45,S2)-H3(45,C2)",
    "H2-H2(15)-H1-L4(75,C1)-L2-L1",
]


def _t(x: float, y: float, z: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])


def spec_tool0(design: Design, q: np.ndarray) -> np.ndarray:
    """tool0 from SPEC §2 as written: pivot = Trans(offset)·RotY(rot + α), joint = pivot·Trans(0, 0, d),
    the joint turns about its z, a link's port is Trans(origin)·RotY(90°), and tool0 is the last output."""
    t = np.eye(4)
    for gene, angle in zip(design.genes, q, strict=True):
        port = LIB["ports"][LIB["units"][gene.unit]["port"]]
        t = t @ _t(*port["pivot_offset"]) @ _ry(math.radians(port["pivot_rotation_deg"] + gene.twist))
        t = t @ _t(0, 0, port["joint_offset"]) @ _rz(angle)
        if gene.link is not None:
            t = t @ _t(*LIB["links"][gene.link]["port"]) @ _ry(math.pi / 2)
    return t


def _load_bullet(bullet, path: Path) -> tuple[int, list[int], dict[str, int]]:
    body = bullet.loadURDF(str(path), useFixedBase=True, flags=bullet.URDF_USE_INERTIA_FROM_FILE)
    info = [bullet.getJointInfo(body, j) for j in range(bullet.getNumJoints(body))]
    revolute = [j for j, i in enumerate(info) if i[2] == bullet.JOINT_REVOLUTE]
    return body, revolute, {i[12].decode(): j for j, i in enumerate(info)}


def _bullet_pose(bullet, body: int, link: int) -> np.ndarray:
    state = bullet.getLinkState(body, link, computeForwardKinematics=True)
    t = np.eye(4)
    t[:3, :3] = np.reshape(bullet.getMatrixFromQuaternion(state[5]), (3, 3))
    t[:3, 3] = state[4]
    return t


@pytest.fixture(scope="module")
def mesh_dir(tmp_path_factory) -> Path:
    """A folder with the meshes, where URDFs with relative mesh paths can be written side by side."""
    out = tmp_path_factory.mktemp("urdfs")
    shutil.copytree(MESH_DIR, out / "meshes")
    return out


def test_random_compositions_load_and_agree(bullet, c_output, mesh_dir, caplog):
    rng = np.random.default_rng(20240601)
    designs = [random_design(rng) for _ in range(N_RANDOM)]
    assert len({d.dof for d in designs}) == 5
    worst = {"yourdfpy": 0.0, "pybullet": 0.0, "spec": 0.0}
    for k, design in enumerate(designs):
        path = mesh_dir / f"robot_{k}.urdf"
        path.write_text(urdf_string(build_chain(design), mesh_uri="relative"))
        robot = yourdfpy.URDF.load(str(path), load_meshes=False, build_collision_scene_graph=False)
        assert robot.validate(), design
        assert robot.actuated_joint_names == [f"joint{i + 1}" for i in range(design.dof)]
        bullet.resetSimulation()
        with c_output() as printed:
            body, revolute, links = _load_bullet(bullet, path)
        assert not [line for line in printed if "warning" in line.lower()], (design, printed)
        assert len(revolute) == design.dof
        for q in rng.uniform(-math.pi, math.pi, (3, design.dof)):
            robot.update_cfg(q)
            for j, angle in zip(revolute, q, strict=True):
                bullet.resetJointState(body, j, angle)
            ours = forward(build_chain(design), q).tool
            yd = robot.get_transform("tool0", "base_link")
            pb = _bullet_pose(bullet, body, links["tool0"])
            spec = spec_tool0(design, q)
            for name, pose in (("yourdfpy", yd), ("pybullet", pb), ("spec", spec)):
                worst[name] = max(worst[name], float(np.abs(pose[:3, 3] - ours[:3, 3]).max()))
            assert np.allclose(yd[:3, :3], spec[:3, :3], atol=1e-6)
            assert np.allclose(pb[:3, :3], spec[:3, :3], atol=1e-5)  # PyBullet keeps poses in float32
    assert worst["yourdfpy"] < 1e-6 and worst["pybullet"] < 1e-6 and worst["spec"] < 1e-9, worst
    assert not [r for r in caplog.records if r.levelname in ("WARNING", "ERROR")]


def test_every_link_has_an_explicit_inertial_and_pybullet_masses_match(bullet, mesh_dir):
    design = Design.parse(SAMPLE[0])
    text = urdf_string(build_chain(design))
    root = ET.fromstring(text)
    links = root.findall("link")
    assert all(link.find("inertial/mass") is not None for link in links)
    names = [link.get("name") for link in links] + [j.get("name") for j in root.findall("joint")]
    assert len(names) == len(set(names))
    path = mesh_dir / "inertial_check.urdf"
    path.write_text(text)
    bullet.resetSimulation()
    body, _, by_name = _load_bullet(bullet, path)
    for link in links[1:]:  # base_link is the fixed base: PyBullet gives it mass 0
        index = by_name[link.get("name")]
        assert bullet.getDynamicsInfo(body, index)[0] == pytest.approx(float(link.find("inertial/mass").get("value")))


def _library_mass(design: Design) -> float:
    total = 0.0
    for gene in design.genes:
        v = LIB["variants"][gene.variant]
        total += LIB["twist_unit"]["mass"] + v["actuator_mass"] + v["casing_mass"]
        total += LIB["links"][gene.link]["mass"] if gene.link else 0.0
    return total


def test_module_masses_are_the_spec_numbers():
    assert _library_mass(Design.parse("H1-H1")) == pytest.approx(2 * 0.9555, abs=1e-12)
    assert _library_mass(Design.parse("H1-L1")) == pytest.approx(0.9555 + 0.7225, abs=1e-12)


@pytest.mark.parametrize("composition", SAMPLE + [random_design(np.random.default_rng(7)).format() for _ in range(6)])
def test_total_mass_is_the_library_sum(composition):
    design = Design.parse(composition)
    root = ET.fromstring(urdf_string(build_chain(design), mesh_uri="relative"))
    masses = [float(link.find("inertial/mass").get("value")) for link in root.findall("link")]
    frames = [link for link in root.findall("link") if link.find("collision") is None]
    # base_link, one flange per module, tool0
    assert len(frames) == design.dof + 2
    assert sum(masses) - len(frames) * LIB["frames"]["tool_mass"] == pytest.approx(_library_mass(design), abs=1e-6)


@pytest.mark.parametrize("composition", SAMPLE)
def test_exports_pass_check_urdf(composition, tmp_path):
    standalone = write_urdf(composition, tmp_path / "plain")
    package = write_ros_package(composition, tmp_path / "pkg", "moirs_test_arm")
    for path in (standalone, package):
        result = subprocess.run(["check_urdf", str(path)], capture_output=True, text=True)
        assert result.returncode == 0, result.stdout + result.stderr
    text = package.read_text()
    assert "package://moirs_test_arm/meshes/" in text and 'filename="meshes/' not in text
    for uri in ET.fromstring(standalone.read_text()).iter("mesh"):
        assert (standalone.parent / uri.get("filename")).is_file()
    for uri in ET.fromstring(text).iter("mesh"):
        assert (package.parents[1] / uri.get("filename").removeprefix("package://moirs_test_arm/")).is_file()
    _check_package_xml(package.parents[1] / "package.xml", "moirs_test_arm")


def _check_package_xml(path, name: str) -> None:
    """catkin_pkg (the parser of ROS 1's catkin and of colcon for ROS 2) reads it: catkin as ROS 1's build
    tool (its catkin_package() refuses a package without), ament_cmake as ROS 2's, and nothing undeclared."""
    import warnings

    from catkin_pkg.package import parse_package

    for ros, tool, build_type in (("1", "catkin", "catkin"), ("2", "ament_cmake", "ament_cmake")):
        pkg = parse_package(str(path))
        with warnings.catch_warnings():  # catkin_pkg's use of pyparsing's old names
            warnings.simplefilter("ignore", DeprecationWarning)
            pkg.evaluate_conditions({"ROS_VERSION": ros})
        pkg.validate()
        assert pkg.name == name and [d.name for d in pkg.buildtool_depends if d.evaluated_condition] == [tool]
        assert pkg.get_build_type() == build_type
        assert [d.name for d in pkg.exec_depends] == ["robot_state_publisher"]  # no xacro: there is no xacro file


def test_limits_effort_velocity_and_names():
    design = Design.parse("H1-H4(-45,S2)-L3(45,C2)")
    chain = build_chain(design)
    root = ET.fromstring(urdf_string(chain))
    joints = [j for j in root.findall("joint") if j.get("type") == "revolute"]
    assert [j.get("name") for j in joints] == ["joint1", "joint2", "joint3"]
    for j, joint in enumerate(joints):
        limit = joint.find("limit").attrib
        assert float(limit["effort"]) == pytest.approx(LIB["variants"][design.genes[j].variant]["torque_peak"])
        assert float(limit["velocity"]) == pytest.approx(chain.velocity_limit[j])
        assert float(limit["lower"]) == pytest.approx(chain.joint_lower[j])
        assert joint.find("axis").get("xyz") == "0 0 1"
    links = [link.get("name") for link in root.findall("link")]
    assert links[:4] == ["base_link", "m1_twist_unit", "m1_casing", "m1_flange"]
    assert "m2_link_S2" in links and "m3_link_C2" in links and links[-1] == "tool0"
    assert root.get("name") != ET.fromstring(urdf_string(build_chain(Design.parse("H1-H4(45,S2)-L3(45,C2)")))).get(
        "name"
    )


def test_matrix_to_rpy_round_trips_including_gimbal_lock():
    def rpy_to_matrix(r, p, y):
        return (_rz(y) @ _ry(p) @ np.array(_rx(r)))[:3, :3]

    def _rx(a):
        c, s = math.cos(a), math.sin(a)
        return [[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]]

    rng = np.random.default_rng(3)
    cases = [tuple(a) for a in rng.uniform(-math.pi, math.pi, (200, 3))]
    cases += [(0.3, s * math.pi / 2, -1.1) for s in (1, -1)] + [(0.2, s * (math.pi / 2 - 1e-9), 0.4) for s in (1, -1)]
    for r, p, y in cases:
        m = rpy_to_matrix(r, p, y)
        assert np.allclose(rpy_to_matrix(*matrix_to_rpy(m)), m, atol=1e-9), (r, p, y)


def test_generic_chain_parts_and_frames(bullet, mesh_dir):
    """A chain that is not a library composition: parts with offsets, a module without an input part."""
    chain = build_chain(Design.parse("H1-H4(-45,S2)-L3(45,C2)"))
    offset = np.array([[0, -1, 0, 0.01], [1, 0, 0, 0.02], [0, 0, 1, -0.03], [0, 0, 0, 1.0]])
    parts = tuple(
        dataclasses.replace(p, local=p.local @ offset, mesh=None)
        for p in chain.parts
        if not (p.module == 1 and p.frame == "input")
    )
    chain = dataclasses.replace(chain, parts=parts, name="generic test arm")
    path = mesh_dir / "generic.urdf"
    path.write_text(urdf_string(chain, mesh_uri="relative"))
    bullet.resetSimulation()
    body, revolute, links = _load_bullet(bullet, path)
    q = np.array([0.4, -1.0, 2.0])
    for j, angle in zip(revolute, q, strict=True):
        bullet.resetJointState(body, j, angle)
    frames = forward(chain, q)
    names = {"input": "", "joint": "", "flange": "link_"}
    for part in parts:
        pose = _bullet_pose(bullet, body, links[f"m{part.module + 1}_{names[part.frame]}{part.name}"])
        assert np.allclose(pose, frames.part_frame(part), atol=1e-6)
    assert np.allclose(_bullet_pose(bullet, body, links["tool0"]), frames.tool, atol=1e-6)


def test_warning_capture_sees_pybullet_warnings(bullet, c_output, tmp_path):
    """Control for the no-warning checks: a link without an inertial makes PyBullet warn, and we see it."""
    root = ET.fromstring(urdf_string(build_chain(Design.parse("H1-H2"))))
    tool = next(link for link in root.findall("link") if link.get("name") == "tool0")
    tool.remove(tool.find("inertial"))
    path = tmp_path / "no_inertial.urdf"
    path.write_text(ET.tostring(root, encoding="unicode"))
    with c_output() as printed:
        _load_bullet(bullet, path)
    assert any("warning" in line.lower() for line in printed)
