"""The SPEC §2 frame equations: the one source of the robot's geometry, batched in numpy.

A module i maps its input-port frame ``In_i`` to its parts and its output:
``J_i = In_i · P(port, α) · Trans(0, 0, d)`` (joint frame, rigid with the input side: the casing),
``F_i = J_i · Rz(q_i)`` (the flange, which a link rides), ``In_{i+1} = F_i · Link`` with
``Link = Trans(port) · RotY(90°)`` or the identity, and ``tool0 = In_{n+1}``.
The URDF generator and the numpy IK both read these frames, so they cannot disagree.
"""

from __future__ import annotations

import functools
import math
import threading
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from moirs_gym.design import Design, Gene
from moirs_gym.geometry import Primitive, part_inertial, part_primitives
from moirs_gym.library import Library, load_library

GRAVITY = 9.81  # m/s^2, along -z (as PyBullet's setGravity(0, 0, -9.81))


def trans(x: float, y: float, z: float) -> np.ndarray:
    """Homogeneous 4x4 transform of a pure translation by (x, y, z) in metres."""
    t = np.eye(4)
    t[:3, 3] = (x, y, z)
    return t


def rot_x(a: float) -> np.ndarray:
    """Homogeneous 4x4 transform of a rotation by ``a`` radians about the x axis."""
    c, s = np.cos(a), np.sin(a)
    t = np.eye(4)
    t[1:3, 1:3] = [[c, -s], [s, c]]
    return t


def rot_y(a: float) -> np.ndarray:
    """Homogeneous 4x4 transform of a rotation by ``a`` radians about the y axis."""
    c, s = np.cos(a), np.sin(a)
    t = np.eye(4)
    t[0, 0], t[0, 2], t[2, 0], t[2, 2] = c, s, -s, c
    return t


def rot_z(a: float) -> np.ndarray:
    """Homogeneous 4x4 transform of a rotation by ``a`` radians about the z axis."""
    c, s = np.cos(a), np.sin(a)
    t = np.eye(4)
    t[:2, :2] = [[c, -s], [s, c]]
    return t


def rpy_matrix(rpy: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    """Rotation matrix of XYZ Euler angles in radians, R = Rx(r) · Ry(p) · Rz(y) (the paper's 'XYZ')."""
    r, p, y = rpy
    if r == 0 and p == 0 and y == 0:  # most obstacles and TSLs: skip three matrix products
        return np.eye(3)
    return (rot_x(r) @ rot_y(p) @ rot_z(y))[:3, :3]


def pivot_transform(port: str, alpha_deg: float, library: Library | None = None) -> np.ndarray:
    """Input-port frame -> pivot frame (twist₂) for a port and an intersecting twist α."""
    p = (library or load_library()).ports[port]
    return trans(*p.pivot_offset) @ rot_y(np.radians(p.pivot_rotation_deg + alpha_deg))


def joint_transform(port: str, alpha_deg: float, library: Library | None = None) -> np.ndarray:
    """Input-port frame -> joint frame (on the actuator axis, at the flange)."""
    lib = library or load_library()
    return pivot_transform(port, alpha_deg, lib) @ trans(0.0, 0.0, lib.ports[port].joint_offset)


def twist_unit_transform(port: str, library: Library | None = None) -> np.ndarray:
    """Input-port frame -> the twist unit's own frame (its Ip1 frame), whatever port is used."""
    lib = library or load_library()
    return pivot_transform(port, 0.0, lib) @ np.linalg.inv(pivot_transform("Ip1", 0.0, lib))


def link_transform(link: str | None, library: Library | None = None) -> np.ndarray:
    """Flange frame -> the link's output port frame (identity with no link)."""
    if link is None:
        return np.eye(4)
    return trans(*(library or load_library()).links[link].port) @ rot_y(np.pi / 2)


@dataclass(frozen=True)
class Part:
    """A rigid part of a robot: where it rides, its placement there, geometry and inertial.

    ``frame`` names the module frame it is rigid with: ``"input"`` (In_i: the twist unit),
    ``"joint"`` (J_i: the casing and actuator) or ``"flange"`` (F_i: a link module);
    ``local`` places the part's own frame in it. ``com`` and ``inertia`` are in the part frame.
    """

    module: int  # 0-based
    name: str  # twist_unit, casing, a link name, or a baseline robot's part name
    frame: str
    local: np.ndarray
    mass: float
    com: np.ndarray
    inertia: np.ndarray
    primitives: tuple[Primitive, ...]
    mesh: str | None = None  # file stem under assets/meshes, for visuals

    @property
    def moves_with(self) -> int:
        """Index of the last joint this part moves with (-1: the fixed base)."""
        return self.module if self.frame == "flange" else self.module - 1


class RowTable:
    """Arrays derived from objects (parts, modules), computed once per distinct object and kept row by
    row, so that a new chain's arrays are a fancy index of its objects' rows instead of arrays built
    object by object.

    ``derive(obj)`` gives one value per column: an array of the column's ``shape`` (``()``: a scalar),
    or for a ragged column (``shape[0]`` None) any number of rows of ``shape[1:]``, which :meth:`of`
    returns padded with zeros to the widest object's, with their counts. Objects are looked up by
    identity (hashing a part's arrays and primitives costs more than the rest of a design's set-up);
    an entry keeps its object alive, so the id is not reused.
    """

    MAX_ROWS = 1 << 14  # past this many distinct objects the table starts afresh

    def __init__(self, derive: Callable[[Any], Iterable[Any]], shapes: tuple[tuple, ...], dtypes: tuple) -> None:
        self._derive, self._shapes, self._dtypes = derive, shapes, dtypes
        self._lock = threading.Lock()  # one table serves every evaluator of the process, in any thread
        self._clear()

    def _clear(self) -> None:
        self._index: dict[int, int] = {}  # id(obj) -> row
        self._objects: list = []  # row -> obj, which keeps it alive
        # Ragged columns are padded to the widest object so far (and widened when a wider one comes).
        self._columns = [
            np.zeros((64, *((1, *s[1:]) if s[:1] == (None,) else s)), d)
            for s, d in zip(self._shapes, self._dtypes, strict=True)
        ]
        self._counts = [np.zeros(64, np.int64) if s[:1] == (None,) else None for s in self._shapes]

    def of(self, objects: Sequence) -> list:
        """Per column, the rows of ``objects`` stacked: an array (K, *shape), or for a ragged column a pair
        (rows (K, W, *shape[1:]), padded with zeros to a width W, and each object's count of them (K,))."""
        with self._lock:  # a row added, or the table cleared, under another thread's lookups lost rows
            return self._of(objects)

    def _of(self, objects: Sequence) -> list:
        if len(self._index) >= self.MAX_ROWS:
            self._clear()
        try:  # the lookups without a Python loop: map and fromiter iterate in C
            rows = np.fromiter(map(self._index.__getitem__, map(id, objects)), np.intp, len(objects))
        except KeyError:  # a new object: add it, then look all up again
            for obj in objects:
                if id(obj) not in self._index:
                    self._add(obj)
            rows = np.fromiter(map(self._index.__getitem__, map(id, objects)), np.intp, len(objects))
        return [
            column.take(rows, axis=0) if counts is None else (column.take(rows, axis=0), counts.take(rows))
            for column, counts in zip(self._columns, self._counts, strict=True)
        ]

    def _add(self, obj: object) -> None:
        row = len(self._objects)
        if row == len(self._columns[0]):  # full: double the rows
            self._columns = [np.concatenate([c, np.zeros_like(c)]) for c in self._columns]
            self._counts = [None if n is None else np.concatenate([n, np.zeros_like(n)]) for n in self._counts]
        for i, value in enumerate(self._derive(obj)):
            if self._counts[i] is None:
                self._columns[i][row] = value
                continue
            value = np.asarray(value, dtype=self._dtypes[i]).reshape((-1, *self._shapes[i][1:]))
            column = self._columns[i]
            if len(value) > column.shape[1]:  # wider than any object so far: widen the padding
                wider = np.zeros((column.shape[0], len(value), *column.shape[2:]), column.dtype)
                wider[:, : column.shape[1]] = column
                self._columns[i] = column = wider
            column[row, : len(value)] = value
            self._counts[i][row] = len(value)
        self._index[id(obj)] = row
        self._objects.append(obj)


@dataclass(frozen=True, eq=False)
class Chain:
    """A serial robot's kinematic chain and parts, precomputed once (cached per design)."""

    name: str
    design: Design | None  # None for robots that are not library compositions (UR10, Gen3)
    joint_fixed: np.ndarray  # (n, 4, 4) In_i -> J_i
    link_fixed: np.ndarray  # (n, 4, 4) F_i -> In_{i+1}
    parts: tuple[Part, ...]
    torque_nominal: np.ndarray  # (n,)
    torque_peak: np.ndarray  # (n,)
    velocity_limit: np.ndarray  # (n,) rad/s
    joint_lower: np.ndarray  # (n,) rad
    joint_upper: np.ndarray  # (n,) rad

    @property
    def dof(self) -> int:
        """Number of joints (degrees of freedom) of the chain."""
        return len(self.joint_fixed)


def library_part(module: int, name: str, frame: str, local: np.ndarray, variant: str | None = None) -> Part:
    """A part of the modular library, its geometry and inertial from :mod:`moirs_gym.geometry`."""
    inertial = part_inertial(name, variant)
    return Part(
        module=module,
        name=name,
        frame=frame,
        local=local,
        mass=inertial.mass,
        com=np.asarray(inertial.com),
        inertia=np.asarray(inertial.inertia),
        primitives=part_primitives(name),
        mesh=name,
    )


# Room for every (gene, position) of the library (200 genes at up to 6 positions): at 1024 a stream of new
# designs kept evicting modules, and each miss rebuilt the module's parts, whose new primitives and rows the
# geometry, shape and row caches downstream then derived again.
@functools.lru_cache(maxsize=4096)
def _module(gene: Gene, index: int) -> tuple[np.ndarray, np.ndarray, tuple[Part, ...], tuple[float, float, float], str]:
    """A module's fixed transforms, parts, actuator limits (nominal and peak torque, velocity) and its
    text in the notation (few distinct ones: cached, as design evaluation is hot)."""
    lib = load_library()
    port = lib.units[gene.unit].port
    parts = [
        library_part(index, "twist_unit", "input", twist_unit_transform(port, lib)),
        library_part(index, "casing", "joint", np.eye(4), gene.variant),
    ]
    if gene.link is not None:
        parts.append(library_part(index, gene.link, "flange", np.eye(4)))
    v = lib.variants[gene.variant]
    limits = (v.torque_nominal, v.torque_peak, v.velocity_limit)
    return joint_transform(port, gene.twist, lib), link_transform(gene.link, lib), tuple(parts), limits, gene.format()


_MODULE_ROWS = RowTable(lambda m: (m[0], m[1], *m[3]), ((4, 4), (4, 4), (), (), ()), (float,) * 5)


@functools.lru_cache(maxsize=512)
def build_chain(design: Design) -> Chain:
    """Precompute the fixed transforms, parts and actuator limits of a composition."""
    lib = load_library()
    modules = list(map(_module, design.genes, range(design.dof)))
    joint_fixed, link_fixed, nominal, peak, velocity = _MODULE_ROWS.of(modules)
    n = design.dof
    return Chain(
        name="-".join(m[4] for m in modules),  # design.format()
        design=design,
        joint_fixed=joint_fixed,
        link_fixed=link_fixed,
        parts=tuple(part for m in modules for part in m[2]),
        torque_nominal=nominal,
        torque_peak=peak,
        velocity_limit=velocity,
        joint_lower=_filled(n, -lib.joint_limit).copy(),
        joint_upper=_filled(n, lib.joint_limit).copy(),
    )


@functools.lru_cache(maxsize=32)
def _filled(n: int, value: float) -> np.ndarray:
    """``np.full(n, value)``, kept to be copied: a copy costs a third of ``np.full``'s wrapper and fill."""
    return np.full(n, value)


class ArrayMemo:
    """A function of small arrays whose values are remembered by the arrays' bytes: numpy arrays cannot key
    functools' caches, and for the library's few distinct transforms a look-up costs less than numpy's (BLAS's)
    small products, whose set-up is most of their cost. Callers must not change a returned array."""

    LIMIT = 4096  # past this many keys it starts afresh

    def __init__(self, compute: Callable[..., Any]) -> None:
        self._compute, self._values = compute, {}

    def __call__(self, *arrays: np.ndarray) -> Any:
        key = b"".join([a.tobytes() for a in arrays])
        value = self._values.get(key)
        if value is None:
            value = self._compute(*arrays)
            if len(self._values) > self.LIMIT:
                self._values.clear()
            self._values[key] = value
        return value


def _hop(link: np.ndarray, joint: np.ndarray | None = None) -> float:
    """The distance (m) from a joint's origin to the next one's (``link`` @ ``joint``) or, without ``joint``, to
    tool0 (``link``), as a chain's stacked products gave it, to the last bit."""
    h = (link if joint is None else np.matmul(link, joint))[:3, 3]
    return math.sqrt(h @ h)  # np.linalg.norm's, without its overhead


# The library has ~100 pairs of a link and the next joint and 5 last links: a new chain's bound is a few look-ups.
_hop_length = ArrayMemo(_hop)


@functools.lru_cache(maxsize=512)
def reach_bound(chain: Chain) -> float:
    """An upper bound of tool0's distance from the first joint's origin over all configurations.

    Consecutive joint origins (and the last one and tool0) are a fixed distance apart whatever the
    joint angles, so their sum bounds the reach (triangle inequality): farther TSLs are unreachable.
    """
    links, joints = chain.link_fixed, chain.joint_fixed
    return float(sum([*map(_hop_length, links[:-1], joints[1:]), _hop_length(links[-1])]))


@functools.lru_cache(maxsize=1)
def library_reach() -> float:
    """An upper bound of tool0's distance from the base over every design of the library (m).

    :func:`reach_bound`'s hops, each at its longest over the links, ports and twists, for the first
    joint, five joint-to-joint hops and the last link: loose (no 6-DoF arm reaches that far straight),
    but it catches a TSL no arm can reach, e.g. one written in millimetres.
    """
    lib = load_library()
    ports = {u.port for u in lib.units.values()}
    joints = [joint_transform(p, a, lib) for p in ports for a in lib.twist_angles_deg]
    links = [link_transform(k, lib) for k in (None, *lib.links)]
    first = max(math.dist(j[:3, 3], (0, 0, 0)) for j in joints)
    hop = max(math.dist((k @ j)[:3, 3], (0, 0, 0)) for k in links for j in joints)
    last = max(math.dist(k[:3, 3], (0, 0, 0)) for k in links)
    return first + (lib.rules.dof_max - 1) * hop + last


@dataclass
class Frames:
    """Forward kinematics of a batch of configurations; every array has the batch shape in front."""

    inputs: np.ndarray  # (..., n, 4, 4) input-port frames In_i
    joints: np.ndarray  # (..., n, 4, 4) joint frames J_i (before the joint turns)
    flanges: np.ndarray  # (..., n, 4, 4) F_i
    tool: np.ndarray  # (..., 4, 4) tool0

    def part_frame(self, part: Part) -> np.ndarray:
        """World pose of a part's own frame, shape (..., 4, 4)."""
        base = {"input": self.inputs, "joint": self.joints, "flange": self.flanges}[part.frame]
        return base[..., part.module, :, :] @ part.local

    def part_frames(self, chain: Chain) -> np.ndarray:
        """World poses of all the chain's parts at once, shape (..., K, 4, 4)."""
        index, local = _part_index(chain)
        stacked = np.concatenate([self.inputs, self.joints, self.flanges], axis=-3)
        return stacked[..., index, :, :] @ local

    def take(self, rows: np.ndarray) -> Frames:
        """The configurations ``rows`` of a batch of shape (B,)."""
        return Frames(self.inputs[rows], self.joints[rows], self.flanges[rows], self.tool[rows])


_FRAME_ORDER = {"input": 0, "joint": 1, "flange": 2}


@functools.lru_cache(maxsize=512)
def _mass_table(chain: Chain) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Masses (K,), local COMs (K, 3) and the last joint each part moves with (K,)."""
    parts = chain.parts
    return np.array([p.mass for p in parts]), np.array([p.com for p in parts]), np.array([p.moves_with for p in parts])


@functools.lru_cache(maxsize=512)
def _part_index(chain: Chain) -> tuple[np.ndarray, np.ndarray]:
    """Where each part's frame sits in [inputs, joints, flanges] stacked, and its local placement."""
    index = np.array([_FRAME_ORDER[p.frame] * chain.dof + p.module for p in chain.parts])
    return index, np.array([p.local for p in chain.parts])


def _rz_batch(q: np.ndarray) -> np.ndarray:
    c, s = np.cos(q), np.sin(q)
    r = np.zeros(q.shape + (4, 4))
    r[..., 0, 0], r[..., 0, 1], r[..., 1, 0], r[..., 1, 1] = c, -s, s, c
    r[..., 2, 2] = r[..., 3, 3] = 1.0
    return r


def forward(chain: Chain, q: np.ndarray, base: np.ndarray | None = None) -> Frames:
    """Frames of every module at joint angles ``q`` of shape (..., n); ``base`` is the world pose of In_1."""
    q = np.asarray(q, dtype=float)
    batch = q.shape[:-1]
    rz = _rz_batch(q)
    current = np.broadcast_to(np.eye(4) if base is None else base, batch + (4, 4))
    inputs, joints, flanges = [], [], []
    for i in range(chain.dof):
        inputs.append(current)
        j = current @ chain.joint_fixed[i]
        f = j @ rz[..., i, :, :]
        joints.append(j)
        flanges.append(f)
        current = f @ chain.link_fixed[i]
    return Frames(np.stack(inputs, -3), np.stack(joints, -3), np.stack(flanges, -3), current)


def jacobian(frames: Frames) -> np.ndarray:
    """Geometric Jacobian of tool0, shape (..., 6, n): linear rows then angular rows (world frame)."""
    z = frames.joints[..., :3, 2]
    p = frames.joints[..., :3, 3]
    tip = frames.tool[..., None, :3, 3]
    jv = np.cross(z, tip - p)
    return np.concatenate([np.swapaxes(jv, -1, -2), np.swapaxes(z, -1, -2)], axis=-2)


def gravity_torques(chain: Chain, frames: Frames, payload_kg: float = 0.0) -> np.ndarray:
    """Static joint torques (Nm) holding the arm against gravity, shape (..., n).

    Written by hand because it is the evaluator's hot path: a closed form over the parts' COMs is
    ~100x cheaper than a PyBullet round trip per configuration; tests hold it to PyBullet's
    ``calculateInverseDynamics`` at zero velocity and acceleration.
    """
    n = chain.dof
    masses, local_coms, owners = _mass_table(chain)
    poses = frames.part_frames(chain)
    coms = np.einsum("...kij,kj->...ki", poses[..., :3, :3], local_coms) + poses[..., :3, 3]  # (..., K, 3)
    if payload_kg > 0.0:
        coms = np.concatenate([coms, frames.tool[..., None, :3, 3]], axis=-2)
        masses, owners = np.append(masses, payload_kg), np.append(owners, n - 1)
    distal = (owners[None, :] >= np.arange(n)[:, None]) * masses  # (n, K)
    moment = distal @ coms  # (..., n, 3): sum of m_k c_k over parts distal to joint i
    total = distal.sum(axis=1)[:, None]  # (n, 1)
    r = moment - total * frames.joints[..., :3, 3]
    z = frames.joints[..., :3, 2]
    return GRAVITY * (z[..., 0] * r[..., 1] - z[..., 1] * r[..., 0])
