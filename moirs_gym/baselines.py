"""Industrial baselines (SPEC §9): the UR10 and the Kinova Gen3 (7-DoF) as kinematic chains.

Both are rebuilt from published kinematic parameters as standard Denavit–Hartenberg chains,
``T_i = Rz(θ_i + offset_i) · Tz(d_i) · Tx(a_i) · Rx(α_i)``, so the evaluator, the URDF generator, the
renderer and the planner take them like any composition. In chain terms joint i's frame is DH frame
i-1 rotated by the joint offset (``joint_fixed``) and ``link_fixed = Tz(d) Tx(a) Rx(α)``; tool0 is the
last DH frame (the flange).

Collision geometry follows the DH lines: per joint a housing (a cylinder along the joint axis, rigid
with the proximal body, like the paper's casings) and per link a tube along each non-zero d and a
offset (rigid with the distal body), trimmed near the joints so the next body's tube does not touch
it when the joint turns. The real UR10's lateral shoulder/elbow offsets (≈0.18/0.14 m) are lumped
into d4 as its DH table does, so here the upper arm and forearm lie in one plane. Each body's
published mass sits at the centroid of its geometry, with the inertia of solid cylinders.

Sources and assumptions:
- UR10: Universal Robots' DH table (d1 0.1273, a2 -0.612, a3 -0.5723, d4 0.163941, d5 0.1157,
  d6 0.0922; α = π/2, 0, 0, π/2, -π/2, 0) and link masses 7.1, 12.7, 4.27, 2.0, 2.0, 0.365 kg (the
  same UR "DH parameters" page); joint speeds 120°/s (base, shoulder, elbow) and 180°/s (wrists),
  ranges ±360° (UR10 datasheet). Torques: UR does not publish nominal joint torques; we take the
  commonly quoted peak torques of its joint sizes, 330 Nm (size 4: base, shoulder), 150 Nm (size 3:
  elbow) and 54 Nm (size 1: wrists), as both nominal and peak: an assumption that favours the UR10.
- Gen3 7-DoF: Kinova's classic DH table from the Gen3 user guide (base → frame 0 Rx(π); d =
  -(0.1564+0.1284), -(0.0054+0.0064), -(0.2104+0.2104), -(0.0064+0.0064), -(0.2084+0.1059), 0,
  -(0.1059+0.0615); α = π/2 ×6, then π; θ offsets 0, π, π, π, π, π, π); masses of the shoulder, two
  half-arms, forearm, two spherical-wrist links and bracelet 1.377, 1.1636, 1.1636, 0.9302, 0.6781,
  0.6781, 0.5 kg; torques 39 Nm (large actuators, joints 1–4) and 9 Nm (small, 5–7); speeds 1.39 /
  1.22 rad/s; ranges ±128.9° (joint 2), ±147.8° (4), ±120.3° (6), the rest continuous (±2π here).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from moirs_gym.geometry import Primitive
from moirs_gym.kinematics import Chain, Part, rot_x, rot_z, trans


@dataclass(frozen=True)
class DHRobot:
    """A robot's published parameters (see the module doc for sources)."""

    name: str
    alpha: tuple[float, ...]
    a: tuple[float, ...]
    d: tuple[float, ...]
    offset: tuple[float, ...]  # joint angle offsets, rad
    masses: tuple[float, ...]  # kg of the moving bodies 1..n
    radius: tuple[float, ...]  # m, per joint: housing radius (and the tube radius of the link after it)
    torque: tuple[float, ...]  # Nm
    speed: tuple[float, ...]  # rad/s
    limit: tuple[float, ...]  # rad, symmetric
    base: tuple[tuple[float, ...], ...] = tuple(map(tuple, np.eye(4)))  # world -> DH frame 0
    base_height: float = 0.0  # m, height of the fixed base housing (0: up to joint 2's axis)
    base_mass: float = 4.0
    # m from a joint's housing radius to the trimmed end of a tube meeting it (more than δ = 0.01, and
    # more than a turning housing's corner reaches where joints follow closely, as on the Gen3)
    gap: float = 0.02
    lateral: tuple[float, ...] | None = None  # m, per link: its a-tube's offset along the joint axis
    tube_radius: tuple[float, ...] | None = None  # m, per link (default: the next joint's housing radius)
    housing: tuple[tuple[float, float], ...] | None = None  # per joint: span along its axis (default ±radius)


UR10 = DHRobot(
    name="ur10",
    alpha=(math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0),
    a=(0.0, -0.612, -0.5723, 0.0, 0.0, 0.0),
    d=(0.1273, 0.0, 0.0, 0.163941, 0.1157, 0.0922),
    offset=(0.0,) * 6,
    masses=(7.1, 12.7, 4.27, 2.0, 2.0, 0.365),
    radius=(0.075, 0.075, 0.06, 0.045, 0.045, 0.045),
    # The real arm's links sit beside its DH lines: the upper arm 0.176 m out along the shoulder axis,
    # the forearm 0.137 m back (the rest of d4 is the wrist's); geometry only, the kinematics is DH.
    lateral=(0.0, 0.176, 0.039, 0.0, 0.0, 0.0),
    tube_radius=(0.075, 0.06, 0.05, 0.045, 0.045, 0.045),
    housing=((0.0, 0.0), (-0.075, 0.251), (-0.011, 0.236), (-0.006, 0.045), (-0.045, 0.045), (-0.045, 0.045)),
    torque=(330.0, 330.0, 150.0, 54.0, 54.0, 54.0),
    speed=(math.radians(120),) * 3 + (math.radians(180),) * 3,
    limit=(2 * math.pi,) * 6,
    base_mass=7.1,
)

GEN3 = DHRobot(
    name="gen3",
    alpha=(math.pi / 2,) * 6 + (math.pi,),
    a=(0.0,) * 7,
    d=(
        -(0.1564 + 0.1284),
        -(0.0054 + 0.0064),
        -(0.2104 + 0.2104),
        -(0.0064 + 0.0064),
        -(0.2084 + 0.1059),
        0.0,
        -(0.1059 + 0.0615),
    ),
    offset=(0.0,) + (math.pi,) * 6,
    masses=(1.377, 1.1636, 1.1636, 0.9302, 0.6781, 0.6781, 0.5),
    radius=(0.045,) * 4 + (0.038,) * 3,
    torque=(39.0,) * 4 + (9.0,) * 3,
    speed=(1.39,) * 4 + (1.22,) * 3,
    limit=(
        2 * math.pi,
        math.radians(128.9),
        2 * math.pi,
        math.radians(147.8),
        2 * math.pi,
        math.radians(120.3),
        2 * math.pi,
    ),
    base=tuple(map(tuple, rot_x(math.pi))),
    base_height=0.1564,
    base_mass=1.697,
    gap=0.04,
)

ROBOTS = {"ur10": UR10, "gen3": GEN3}


def _align_z(direction: np.ndarray) -> np.ndarray:
    """A rotation (3x3) whose z axis is ``direction`` (unit)."""
    z = direction / np.linalg.norm(direction)
    helper = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def _cylinder(p0: np.ndarray, p1: np.ndarray, radius: float) -> tuple[np.ndarray, Primitive]:
    """(placement, primitive) of a cylinder from p0 to p1: the part frame at p0 with z towards p1."""
    local = np.eye(4)
    local[:3, :3] = _align_z(p1 - p0)
    local[:3, 3] = p0
    length = float(np.linalg.norm(p1 - p0))
    return local, Primitive("cylinder", (0.0, 0.0, length / 2), radius=radius, length=length)


def _inertia(prims: list[tuple[np.ndarray, Primitive]], mass: float) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """Split ``mass`` over cylinders by volume: (mass, com, inertia about the com) in each part frame."""
    volumes = np.array([pr.radius**2 * pr.length for _, pr in prims])
    out = []
    for (_, pr), v in zip(prims, volumes, strict=True):
        m = mass * v / volumes.sum()
        r, h = pr.radius, pr.length
        ixx = m * (3 * r * r + h * h) / 12
        out.append((m, np.array(pr.origin), np.diag([ixx, ixx, m * r * r / 2])))
    return out


def _parts(robot: DHRobot, link_fixed: list[np.ndarray]) -> tuple[Part, ...]:
    """Housings and tubes (see the module doc), each moving body's mass split over its pieces by volume."""
    n = len(robot.d)
    # bodies[b]: pieces (module, frame, name, placement, primitive) rigid with body b (0 = the fixed base)
    bodies: list[list[tuple[int, str, str, np.ndarray, Primitive]]] = [[] for _ in range(n + 1)]
    towards = math.copysign(1.0, robot.d[0] or 1.0)  # DH frame 0's z may point down (Gen3)
    height = robot.base_height or abs(robot.d[0]) or 2 * robot.radius[0]
    bodies[0].append(("joint", 0, "base", *_cylinder(np.zeros(3), np.array([0, 0, towards * height]), robot.radius[0])))
    for i in range(1, n):  # joint i's housing, on its axis about its DH frame origin, rigid with body i
        r = robot.radius[i]
        z0, z1 = robot.housing[i] if robot.housing else (-r, r)
        bodies[i].append(("joint", i, "housing", *_cylinder(np.array([0, 0, z0]), np.array([0, 0, z1]), r)))
    for i in range(n):  # link i's tubes in the flange frame F_i, rigid with body i + 1
        last = i == n - 1
        r = robot.tube_radius[i] if robot.tube_radius else robot.radius[i] if last else robot.radius[i + 1]
        d, a = robot.d[i], robot.a[i]
        side = robot.lateral[i] if robot.lateral else 0.0
        # Beside the DH line (side != 0) a tube starts clear of the joint it leaves (its housing spans the side).
        start_trim = robot.radius[i] + robot.gap if side == 0 else 0.0
        end_trim = 0.0 if last else robot.radius[i + 1] + robot.gap
        corner, end = np.array([0.0, 0.0, d]), np.array([a, 0.0, d])
        legs = [(np.zeros(3), corner, start_trim, end_trim if abs(a) < 1e-9 else 0.0)]
        legs.append((corner + [0, 0, side], end + [0, 0, side], start_trim if abs(d) < 1e-9 else 0.0, end_trim))
        for p0, p1, t0, t1 in legs:
            length = float(np.linalg.norm(p1 - p0))
            if length - t0 - t1 >= 0.02:
                u = (p1 - p0) / length
                bodies[i + 1].append(("flange", i, "link", *_cylinder(p0 + u * t0, p1 - u * t1, r)))
        if last:  # the flange plate under tool0
            tool, axis = link_fixed[i][:3, 3], link_fixed[i][:3, 2]
            bodies[n].append(("flange", i, "flange", *_cylinder(tool - 0.02 * axis, tool, r)))
    parts = []
    for b, pieces in enumerate(bodies):
        mass = robot.base_mass if b == 0 else robot.masses[b - 1]
        prims = [(local, prim) for _, _, _, local, prim in pieces]
        for k, ((frame, module, name, local, prim), (m, com, inertia)) in enumerate(
            zip(pieces, _inertia(prims, mass), strict=True)
        ):
            parts.append(Part(module, f"body{b}_{name}{k}", frame, local, m, com, inertia, (prim,), None))
    # The URDF generator and the self-collision pairs read parts module by module, in order.
    return tuple(sorted(parts, key=lambda p: (p.module, ("input", "joint", "flange").index(p.frame))))


@functools.cache
def robot_chain(name: str) -> Chain:
    """The chain of an industrial robot: ``"ur10"`` or ``"gen3"``."""
    if name not in ROBOTS:
        raise ValueError(f"unknown robot {name!r}; expected one of {sorted(ROBOTS)}")
    robot = ROBOTS[name]
    n = len(robot.d)
    joint_fixed = [rot_z(robot.offset[i]) for i in range(n)]
    joint_fixed[0] = np.asarray(robot.base) @ joint_fixed[0]
    link_fixed = [trans(0, 0, robot.d[i]) @ trans(robot.a[i], 0, 0) @ rot_x(robot.alpha[i]) for i in range(n)]
    return Chain(
        name=name,
        design=None,
        joint_fixed=np.array(joint_fixed),
        link_fixed=np.array(link_fixed),
        parts=_parts(robot, link_fixed),
        torque_nominal=np.array(robot.torque),
        torque_peak=np.array(robot.torque),
        velocity_limit=np.array(robot.speed),
        joint_lower=-np.array(robot.limit),
        joint_upper=np.array(robot.limit),
    )
