"""URDF generation from a kinematic chain (SPEC §3): standalone files and ROS packages.

The URDF is read off :class:`moirs_gym.kinematics.Chain`, the one source of the geometry, so it holds
for any chain, not only library compositions. Tree: ``base_link`` (= In_1), then per module i the
parts riding In_i (``m{i}_twist_unit``), the parts riding J_i (``m{i}_casing``), the revolute
``joint{i}`` about J_i's z to the pure frame ``m{i}_flange`` (= F_i), the parts riding it
(``m{i}_link_S2``), and finally ``tool0`` at In_{n+1}. Every link's frame is its part's own frame,
so collisions, visuals and inertials need no further offset; every link has an explicit inertial,
as PyBullet would otherwise give it 1 kg.
"""

from __future__ import annotations

import functools
import math
import re
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from moirs_gym.data import MESH_DIR
from moirs_gym.design import Design
from moirs_gym.errors import InputError
from moirs_gym.files import write_atomic
from moirs_gym.geometry import part_mesh
from moirs_gym.kinematics import Chain, Part, build_chain
from moirs_gym.library import load_library
from moirs_gym.limits import shown

# A pure frame's tiny mass is given the inertia of a solid sphere of this radius, so that it is
# positive definite (some loaders reject a zero inertia) and still negligible.
FRAME_RADIUS = 0.01
# m: a shipped mesh whose bounds are the part's solid's to this (float32 STL) is that solid.
MESH_BOUNDS_TOLERANCE = 1e-5
# Below this cos(pitch) the rotation is treated as gimbal-locked: either branch is then exact to ~1e-8.
_GIMBAL_EPS = 1e-8
_PART_RGBA = {"input": "0.75 0.75 0.78 1", "joint": "0.20 0.30 0.55 1", "flange": "0.90 0.55 0.15 1"}
_PACKAGE_NAME_RE = re.compile(r"^[a-z](?!.*__)[a-z0-9_]*[a-z0-9]$")  # REP 144


def matrix_to_rpy(r: np.ndarray) -> tuple[float, float, float]:
    """URDF roll, pitch, yaw of a rotation matrix: R = Rz(yaw) · Ry(pitch) · Rx(roll) (fixed axes XYZ)."""
    r = np.asarray(r, dtype=float)[:3, :3]
    cp = math.hypot(r[0, 0], r[1, 0])
    pitch = math.atan2(-r[2, 0], cp)
    if cp > _GIMBAL_EPS:
        return math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])
    # Gimbal lock (pitch = ±90°): only roll ∓ yaw is defined; put it all in roll.
    return math.atan2(-r[1, 2], r[1, 1]), pitch, 0.0


def _num(x: float) -> str:
    # 12 significant digits keep FK exact to ~1e-12 m; exact zeros read better than 6e-17.
    return "0" if abs(x) < 1e-15 else format(float(x), ".12g")


def _vec(values: Iterable[float]) -> str:
    return " ".join(_num(v) for v in values)


def _origin(parent: ET.Element, t: np.ndarray) -> None:
    if np.allclose(t, np.eye(4), rtol=0.0, atol=1e-15):
        return  # URDF's default origin is the identity
    ET.SubElement(parent, "origin", xyz=_vec(t[:3, 3]), rpy=_vec(matrix_to_rpy(t)))


def _safe(name: str) -> str:
    # A minus sign of a twist becomes "m" so that H4(-45) and H4(45) stay distinct.
    return re.sub(r"[^A-Za-z0-9]+", "_", re.sub(r"(?<=[(,])-", "m", name)).strip("_") or "robot"


def as_chain(design_or_chain: Design | Chain | str) -> Chain:
    """A chain from a chain, a design or a composition string (e.g. ``"H1-H4(-45,S2)"``)."""
    if isinstance(design_or_chain, Chain):
        return design_or_chain
    if isinstance(design_or_chain, str):
        design_or_chain = Design.parse(design_or_chain)
    return build_chain(design_or_chain)


def mesh_files(chain: Chain) -> dict[str, bytes]:
    """The STL files the chain's visuals use (``{part}.stl``, one per distinct part mesh): the shipped one
    where it is the part's solid, else the solid written from the library (scripts/make_meshes.py's mesh),
    as a link of your own has no shipped mesh and one whose size you changed a stale one."""
    return {f"{stem}.stl": _mesh_file(stem) for stem in sorted({p.mesh for p in chain.parts if p.mesh})}


@functools.cache  # the library is read once per process, as part_mesh's solids are: read and compare once
def _mesh_file(stem: str) -> bytes:
    """One part's STL file for :func:`mesh_files`."""
    path, solid = MESH_DIR / f"{stem}.stl", part_mesh(stem)  # the solid is the inertial's, already built
    shipped = path.read_bytes() if path.is_file() else b""
    fits = shipped and np.allclose(stl_bounds(shipped), solid.bounds, rtol=0.0, atol=MESH_BOUNDS_TOLERANCE)
    return shipped if fits else solid.export(file_type="stl")


def stl_bounds(data: bytes) -> np.ndarray:
    """The (2, 3) bounding box, min then max, of a binary STL file's vertices."""
    count = int.from_bytes(data[80:84], "little")
    record = np.dtype([("normal", "<f4", 3), ("vertices", "<f4", (3, 3)), ("attribute", "<u2")])
    vertices = np.frombuffer(data, dtype=record, count=count, offset=84)["vertices"].reshape(-1, 3)
    return np.array([vertices.min(axis=0), vertices.max(axis=0)], dtype=float)


def _mesh_prefix(mesh_uri: str | None) -> str | None:
    if mesh_uri is None:
        return None
    if mesh_uri == "relative":
        return "meshes/"
    if mesh_uri.startswith("package://") and len(mesh_uri) > len("package://"):
        return mesh_uri.rstrip("/") + "/meshes/"
    raise ValueError(f"mesh_uri must be None, 'relative' or 'package://NAME', got {mesh_uri!r}")


class _Builder:
    """Accumulates links and joints with unique URDF-safe names."""

    def __init__(self, robot: ET.Element, mesh_prefix: str | None, visuals: bool, frame_mass: float) -> None:
        self.robot = robot
        self.mesh_prefix = mesh_prefix
        self.visuals = visuals
        self.frame_mass = frame_mass
        self.names: set[str] = set()

    def unique(self, name: str) -> str:
        base, name, k = _safe(name), _safe(name), 2
        while name in self.names:
            name, k = f"{base}_{k}", k + 1
        self.names.add(name)
        return name

    def link(self, name: str, part: Part | None = None) -> str:
        """Add a link: a part's geometry and inertial, or a pure frame (tiny inertial) when None."""
        name = self.unique(name)
        link = ET.SubElement(self.robot, "link", name=name)
        inertial = ET.SubElement(link, "inertial")
        if part is None:
            ET.SubElement(inertial, "mass", value=_num(self.frame_mass))
            i = _num(0.4 * self.frame_mass * FRAME_RADIUS**2)
            ET.SubElement(inertial, "inertia", ixx=i, ixy="0", ixz="0", iyy=i, iyz="0", izz=i)
            return name
        ET.SubElement(inertial, "origin", xyz=_vec(part.com), rpy="0 0 0")
        ET.SubElement(inertial, "mass", value=_num(part.mass))
        m = np.asarray(part.inertia, dtype=float)
        axes = {"ixx": (0, 0), "ixy": (0, 1), "ixz": (0, 2), "iyy": (1, 1), "iyz": (1, 2), "izz": (2, 2)}
        ET.SubElement(inertial, "inertia", {k: _num(m[ij]) for k, ij in axes.items()})
        mesh = self.visuals and self.mesh_prefix is not None and bool(part.mesh)
        if mesh:
            visual = ET.SubElement(link, "visual")
            ET.SubElement(ET.SubElement(visual, "geometry"), "mesh", filename=f"{self.mesh_prefix}{part.mesh}.stl")
            _material(visual, part)
        kinds = ("collision", "visual") if self.visuals and not mesh else ("collision",)
        for kind in kinds:
            for prim in part.primitives:
                element = ET.SubElement(link, kind)
                ET.SubElement(element, "origin", xyz=_vec(prim.origin), rpy="0 0 0")
                geometry = ET.SubElement(element, "geometry")
                if prim.kind == "box":
                    ET.SubElement(geometry, "box", size=_vec(prim.size))
                else:
                    ET.SubElement(geometry, "cylinder", radius=_num(prim.radius), length=_num(prim.length))
                if kind == "visual":
                    _material(element, part)
        return name

    def joint(self, name: str, kind: str, parent: str, child: str, origin: np.ndarray) -> ET.Element:
        joint = ET.SubElement(self.robot, "joint", name=self.unique(name), type=kind)
        _origin(joint, origin)
        ET.SubElement(joint, "parent", link=parent)
        ET.SubElement(joint, "child", link=child)
        return joint

    def hang(self, parts: list[Part], anchor: tuple[str, np.ndarray], prefix: str) -> tuple[str, np.ndarray]:
        """Fix parts on the frame ``anchor`` = (link, offset); return that frame re-anchored on the first part.

        What follows hangs off the first part, so the tree follows the physical assembly.
        """
        parent, offset = anchor
        first = None
        for part in parts:
            child = self.link(f"{prefix}{part.name}", part)
            self.joint(f"{child}_fixed", "fixed", parent, child, offset @ part.local)
            first = first or (child, np.linalg.inv(part.local))
        return first or anchor


def _material(visual: ET.Element, part: Part) -> None:
    material = ET.SubElement(visual, "material", name=f"moirs_{part.frame}")
    ET.SubElement(material, "color", rgba=_PART_RGBA.get(part.frame, _PART_RGBA["input"]))


def urdf_string(chain: Chain, mesh_uri: str | None = None, visuals: bool = True) -> str:
    """The URDF of a chain.

    Args:
        chain: the robot (e.g. ``build_chain(design)``).
        mesh_uri: None for primitive visuals, ``"relative"`` for ``meshes/X.stl`` beside the URDF, or
            ``"package://NAME"`` for a ROS package; parts without a mesh get primitive visuals.
        visuals: False leaves visuals out (faster to load where only collisions matter).
    """
    prefix = _mesh_prefix(mesh_uri)
    robot = ET.Element("robot", name=_safe(chain.name))
    robot.append(ET.Comment(f" {chain.name}: generated by moirs-gym from its kinematic chain "))
    b = _Builder(robot, prefix, visuals, load_library().tool_mass)
    anchor = (b.link("base_link"), np.eye(4))
    for i in range(chain.dof):
        m = f"m{i + 1}_"
        parts = [p for p in chain.parts if p.module == i]
        on = {f: [p for p in parts if p.frame == f] for f in ("input", "joint", "flange")}
        link, offset = b.hang(on["input"], anchor, m)
        link, offset = b.hang(on["joint"], (link, offset @ chain.joint_fixed[i]), m)
        flange = b.link(f"{m}flange")
        joint = b.joint(f"joint{i + 1}", "revolute", link, flange, offset)
        ET.SubElement(joint, "axis", xyz="0 0 1")
        ET.SubElement(
            joint,
            "limit",
            lower=_num(chain.joint_lower[i]),
            upper=_num(chain.joint_upper[i]),
            effort=_num(chain.torque_peak[i]),
            velocity=_num(chain.velocity_limit[i]),
        )
        link, offset = b.hang(on["flange"], (flange, np.eye(4)), f"{m}link_")
        anchor = (link, offset @ chain.link_fixed[i])
    tool = b.link("tool0")
    b.joint("tool0_fixed", "fixed", anchor[0], tool, anchor[1])
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


def _copy_meshes(chain: Chain, out_dir: Path) -> None:
    for name, data in mesh_files(chain).items():
        write_atomic(out_dir / "meshes" / name, data)


def write_urdf(
    design_or_chain: Design | Chain | str, out_dir: str | Path, filename: str = "robot.urdf", visuals: bool = True
) -> Path:
    """Write ``out_dir/filename`` with mesh visuals copied to ``out_dir/meshes/``; return the URDF's path.

    Loaders that cache by file name (PyBullet) want a fresh ``filename`` per robot. Each file is
    written atomically (no half file on a full disk); ``moirs-gym urdf`` stages the whole folder.
    """
    chain, out_dir = as_chain(design_or_chain), Path(out_dir)
    _copy_meshes(chain, out_dir)
    return write_atomic(out_dir / filename, urdf_string(chain, mesh_uri="relative", visuals=visuals))


MAINTAINER_EMAIL = "moirs-gym@users.noreply.github.com"  # package.xml's maintainer, a CoBRA export's email

# Format 3: its conditions give ROS 1 catkin and ROS 2 ament_cmake (catkin_package() refuses a package
# that does not name catkin as its build tool).
_PACKAGE_XML = """<?xml version="1.0"?>
<package format="3">
  <name>{name}</name>
  <version>0.1.0</version>
  <description>URDF of the MOIRs Mark-2 composition {robot}, generated by moirs-gym.</description>
  <maintainer email="{email}">moirs-gym</maintainer>
  <license>MIT</license>
  <buildtool_depend condition="$ROS_VERSION == 1">catkin</buildtool_depend>
  <buildtool_depend condition="$ROS_VERSION == 2">ament_cmake</buildtool_depend>
  <exec_depend>robot_state_publisher</exec_depend>
  <export>
    <build_type condition="$ROS_VERSION == 2">ament_cmake</build_type>
  </export>
</package>
"""

# Builds with ament (ROS 2) and, when ament is absent, with catkin (ROS 1).
_CMAKELISTS = """cmake_minimum_required(VERSION 3.5)
project({name})
find_package(ament_cmake QUIET)
if(ament_cmake_FOUND)
  install(DIRECTORY urdf meshes DESTINATION share/${{PROJECT_NAME}})
  ament_package()
else()
  find_package(catkin REQUIRED)
  catkin_package()
  install(DIRECTORY urdf meshes DESTINATION ${{CATKIN_PACKAGE_SHARE_DESTINATION}})
endif()
"""


MAX_PACKAGE_NAME = 200  # characters: urdf/NAME.urdf must be a file name (at most 255 bytes)


def check_package_name(name: str) -> str:
    """``name`` if it is a valid ROS package name (REP 144), else an InputError naming it."""
    if len(name) > MAX_PACKAGE_NAME:  # else the write failed, after the work, naming --out
        raise InputError(f"ROS package name {shown(name)} has {len(name)} characters; at most {MAX_PACKAGE_NAME}")
    if not _PACKAGE_NAME_RE.fullmatch(name):  # match() with $ let "ab\n" through
        raise InputError(
            f"ROS package name {name!r} must be lower-case letters, digits and single _, at least 2 characters, "
            "from a letter and not ending in _ (REP 144)"
        )
    return name


def write_ros_package(design_or_chain: Design | Chain | str, out_dir: str | Path, name: str) -> Path:
    """Write a ROS package at ``out_dir``: package.xml, CMakeLists.txt, urdf/NAME.urdf, meshes/; return the URDF."""
    check_package_name(name)
    chain, out_dir = as_chain(design_or_chain), Path(out_dir)
    _copy_meshes(chain, out_dir)
    write_atomic(out_dir / "package.xml", _PACKAGE_XML.format(name=name, robot=chain.name, email=MAINTAINER_EMAIL))
    write_atomic(out_dir / "CMakeLists.txt", _CMAKELISTS.format(name=name))
    return write_atomic(out_dir / "urdf" / f"{name}.urdf", urdf_string(chain, mesh_uri=f"package://{name}"))
