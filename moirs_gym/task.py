"""Tasks: task-space locations (TSLs) and a work-cell of obstacles; loading and validation.

The file format is docs/task-format.md (YAML, or JSON). Every error names the field and the value, and unknown
keys are errors, so a typo never silently changes a task. A task file is read with a loader that
refuses anchors and aliases (a few hundred bytes of nested aliases expand to gigabytes), duplicate
keys and merge keys, and bounds the file's size, nesting and node count; numbers must be finite and
within the physical ranges below, checked before any work (docs/task-format.md "Limits").
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from moirs_gym.data import CASE_TASKS, ENVS_DIR, shipped
from moirs_gym.errors import InputError
from moirs_gym.files import read_at_most
from moirs_gym.limits import shown

MODES = ("position", "axis", "pose")
OBSTACLE_TYPES = ("box", "sphere", "cylinder")  # the primitives (the environment's one-hot encodes these)
MESH = "mesh"  # a triangle mesh from a file (moirs_gym.meshes)
# Each type's keys besides type and center (a sphere is not turned); the others' are refused.
OBSTACLE_FIELDS = {
    "box": {"size", "rpy_deg"},
    "sphere": {"radius"},
    "cylinder": {"radius", "length", "rpy_deg"},
    MESH: {"file", "scale", "rpy_deg"},
}

# Limits of a task (docs/task-format.md "Limits"). The case files are under 5 kB, with at most 6 TSLs and 34 obstacles.
MAX_TASK_BYTES = 1 << 20  # a task file's size (1 MiB)
MAX_YAML_DEPTH = 32  # nesting of mappings and lists in a task file
MAX_YAML_NODES = 20_000  # scalars, mappings and lists in a task file (parsing them takes about 1 s)
MAX_TASK_TSLS = 32  # an evaluation's cost grows with the TSLs (IK starts per TSL)
MAX_TASK_OBSTACLES = 256  # and with the obstacles (one PyBullet link each)
MAX_NAME_CHARS = 200
MAX_COORDINATE = 100.0  # m: |x|, |y|, |z| of TSL positions, obstacle centres and the base
MAX_ANGLE_DEG = 360.0  # |roll|, |pitch|, |yaw|
MAX_TOLERANCE_POSITION = 0.1  # m
MAX_TOLERANCE_ANGLE_DEG = 180.0
MAX_SAFETY_MARGIN = 1.0  # m
MAX_OBSTACLE_SIZE = 100.0  # m: box sizes, radii, cylinder lengths
MAX_PAYLOAD_KG = 100.0
MAX_MESH_SCALE = 1000.0  # a mesh's scale factors (CAD files in millimetres take 0.001)
MAX_TASK_MESH_TRIANGLES = 200_000  # over a task's distinct meshes (each mesh: moirs_gym.meshes.MAX_MESH_TRIANGLES)


class TaskError(InputError):
    """A bad task file or task field; the message names the field (a dotted path) and the value."""

    def __init__(self, field_path: str, message: str) -> None:
        super().__init__(f"{field_path}: {message}")
        self.field = field_path
        self.message = message

    def __reduce__(self) -> tuple[type[TaskError], tuple[str, str]]:  # picklable, so a worker process can report it
        return type(self), (self.field, self.message)


def _as_tuples(obj: object, names: tuple[str, ...]) -> None:
    """A frozen dataclass's vector fields given as a list or an array, as a tuple of floats: hashable,
    and unchangeable after its Task checked them."""
    for name in names:
        v = getattr(obj, name)
        if type(v) is tuple and all(type(x) is float for x in v):  # the usual case, as files give it
            continue
        if isinstance(v, list | tuple | np.ndarray) and np.ndim(v) == 1:
            v = v.tolist() if isinstance(v, np.ndarray) else v
            numbers = all(isinstance(x, int | float | np.integer | np.floating) and not isinstance(x, bool) for x in v)
            object.__setattr__(obj, name, tuple(float(x) for x in v) if numbers else tuple(v))


@dataclass(frozen=True)
class TSL:
    """A task-space location: where tool0 must be, and how it must be oriented (``mode``)."""

    position: tuple[float, float, float]
    rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mode: str = "position"

    def __post_init__(self) -> None:
        _as_tuples(self, ("position", "rpy_deg"))  # its values are checked in its Task

    def rotation(self) -> np.ndarray:
        """The orientation (3x3) asked of tool0, from ``rpy_deg`` (whether it counts depends on ``mode``)."""
        from moirs_gym.kinematics import rpy_matrix

        return rpy_matrix(np.radians(self.rpy_deg))

    @property
    def counted_rpy_deg(self) -> tuple[float, float, float]:
        """The orientation that makes this TSL what it is: ``rpy_deg``, or zeros in position mode, where no
        evaluation reads it (the task's key and its repeated TSLs go by this)."""
        return (0.0, 0.0, 0.0) if self.mode == "position" else self.rpy_deg


@dataclass(frozen=True)
class Obstacle:
    """A box (``size``), sphere (``radius``), cylinder (``radius``, ``length`` along its z) or mesh.

    A mesh's triangles come from ``file`` (an absolute path), scaled by ``scale`` and placed with its
    own origin at ``center``; ``sha256`` is the digest of the file's bytes, which the task key uses.
    """

    type: str
    center: tuple[float, float, float]
    size: tuple[float, float, float] | None = None
    radius: float | None = None
    length: float | None = None
    rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    file: str | None = None
    scale: tuple[float, float, float] | None = None
    sha256: str | None = None
    # A mesh's scaled vertex bounds in its own frame, ((lo), (hi)): known once the file is read.
    mesh_bounds: tuple[tuple[float, float, float], tuple[float, float, float]] | None = field(
        default=None, compare=False, repr=False
    )

    def __post_init__(self) -> None:
        _as_tuples(self, ("center", "size", "rpy_deg", "scale"))  # its values are checked in its Task

    def half_extents(self) -> np.ndarray:
        """Half-extents (3,) of a box, sphere or cylinder's bounding box in its own frame (a mesh: mesh_bounds)."""
        if self.type == "box":
            return np.asarray(self.size, dtype=float) / 2
        if self.type == "sphere":
            return np.full(3, float(self.radius))
        if self.type == "cylinder":
            return np.array([self.radius, self.radius, self.length / 2])
        raise ValueError(f"a {self.type} obstacle has no half-extents; use its mesh_bounds")

    def rotation(self) -> np.ndarray:
        """The obstacle's orientation (3x3) in the world frame, from ``rpy_deg``."""
        from moirs_gym.kinematics import rpy_matrix

        return np.eye(3) if not any(self.rpy_deg) else rpy_matrix(np.radians(self.rpy_deg))

    def contains(self, point: tuple[float, float, float], depth: float = 0.0) -> bool:
        """Whether ``point`` lies strictly inside this box, sphere or cylinder (deeper than ``depth``), or
        inside a closed mesh (an open one, a tray, encloses nothing: an arm reaches in through its opening)."""
        local = self.rotation().T @ (np.asarray(point, dtype=float) - self.center)
        if self.type == MESH:
            from moirs_gym.meshes import is_closed, mesh_of, winding_number

            mesh = mesh_of(self.file, self.sha256)
            return is_closed(mesh) and abs(winding_number(mesh, local / np.asarray(self.scale))) > 0.5
        if self.type == "sphere":
            return bool(np.linalg.norm(local) < self.radius - depth)
        h = self.half_extents() - depth
        if self.type == "cylinder":
            return bool(np.hypot(local[0], local[1]) < self.radius - depth and abs(local[2]) < h[2])
        return bool(np.all(np.abs(local) < h))

    def distance(self, point: tuple[float, float, float], within: float = math.inf) -> float:
        """The distance (m) from ``point`` to this box, sphere or cylinder (0 inside it) or to a mesh's
        surface (inside or out: PyBullet collides with its triangles); a mesh measures only up to
        ``within`` and returns that when its surface is farther."""
        local = self.rotation().T @ (np.asarray(point, dtype=float) - self.center)
        if self.type == MESH:
            from moirs_gym.meshes import mesh_of, surface_distance

            return surface_distance(mesh_of(self.file, self.sha256), local, np.asarray(self.scale), within)
        if self.type == "sphere":
            return max(float(np.linalg.norm(local)) - self.radius, 0.0)
        if self.type == "cylinder":
            radial = max(float(np.hypot(local[0], local[1])) - self.radius, 0.0)
            return float(np.hypot(radial, max(abs(local[2]) - self.length / 2, 0.0)))
        if self.type == "box":
            return float(np.linalg.norm(np.maximum(np.abs(local) - self.half_extents(), 0.0)))
        raise ValueError(f"distance: not for a {self.type} obstacle")


@dataclass(frozen=True)
class Task:
    """A design task: the TSLs in path order, the work-cell, and the evaluation's tolerances."""

    name: str
    tsls: tuple[TSL, ...]
    obstacles: tuple[Obstacle, ...] = ()
    description: str = ""
    base_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tolerance_position: float = 0.005
    tolerance_angle_deg: float = 3.0
    safety_margin: float = 0.01
    payload_kg: float = 0.0
    floor: bool = True
    conventional_only: bool = False
    extra: dict[str, Any] = field(default_factory=dict, compare=False, hash=False)

    def __post_init__(self) -> None:
        # Lists as tuples and numpy numbers as floats: a Task is hashable, its key's JSON takes it, and
        # what was checked cannot change after the check.
        for name in ("tsls", "obstacles"):
            if isinstance(getattr(self, name), list):
                object.__setattr__(self, name, tuple(getattr(self, name)))
        _as_tuples(self, ("base_position", "base_rpy_deg"))
        for name in ("tolerance_position", "tolerance_angle_deg", "safety_margin", "payload_kg"):
            if isinstance(getattr(self, name), np.integer | np.floating):
                object.__setattr__(self, name, float(getattr(self, name)))
        if isinstance(self.extra, dict) and self.extra:
            object.__setattr__(self, "extra", _plain(self.extra, "extra"))
        _check_built(self)

    def to_dict(self, base_dir: str | Path | None = None) -> dict[str, Any]:
        """The task in the file format (loadable again by :func:`task_from_dict`).

        Mesh files are written relative to ``base_dir`` (the folder of the task file to be written),
        or as absolute paths.
        """

        def obstacle(o: Obstacle) -> dict[str, Any]:
            d = {"type": o.type, "center": list(o.center)}
            if o.type == MESH:
                file = os.path.relpath(o.file, base_dir) if base_dir is not None else o.file
                return {"type": MESH, "file": file, "scale": list(o.scale), **d, "rpy_deg": list(o.rpy_deg)}
            if o.type == "box":
                d["size"] = list(o.size)
            else:
                d["radius"] = o.radius
            if o.type == "cylinder":
                d["length"] = o.length
            if o.type != "sphere":
                d["rpy_deg"] = list(o.rpy_deg)
            return d

        out = {
            "name": self.name,
            "description": self.description,
            "base": {"position": list(self.base_position), "rpy_deg": list(self.base_rpy_deg)},
            "tolerance": {"position": self.tolerance_position, "angle_deg": self.tolerance_angle_deg},
            "safety_margin": self.safety_margin,
            "payload_kg": self.payload_kg,
            "floor": self.floor,
            "conventional_only": self.conventional_only,
            "tsls": [{"position": list(t.position), "rpy_deg": list(t.rpy_deg), "mode": t.mode} for t in self.tsls],
            "obstacles": [obstacle(o) for o in self.obstacles],
        }
        if self.extra:
            out["extra"] = self.extra
        return out

    def key(self) -> str:
        """A stable hash of the task's content (cache keys, task ids); computed once per task.

        A mesh counts by its file's content (SHA-256), not by where the file is; a TSL by its
        :attr:`TSL.counted_rpy_deg` (zeros in position mode: the keys of tasks without an rpy there stay).
        """
        cached = self.__dict__.get("_key")
        if cached is None:
            content = {k: v for k, v in self.to_dict().items() if k not in ("description", "extra")}
            for d, t in zip(content["tsls"], self.tsls, strict=True):
                d["rpy_deg"] = list(t.counted_rpy_deg)
            for d, o in zip(content["obstacles"], self.obstacles, strict=True):
                if o.type == MESH:
                    d["file"] = o.sha256
            cached = hashlib.sha1(json.dumps(content, sort_keys=True).encode()).hexdigest()[:16]
            object.__setattr__(self, "_key", cached)
        return cached

    def repeats(self) -> list[list[int]]:
        """The indices of each TSL the task visits more than once (a cycle's home, written first and last),
        one list per such TSL: an arm must take the same configuration at each of its visits."""
        groups: dict[tuple, list[int]] = {}
        for i, t in enumerate(self.tsls):
            # As key() counts them: else two tasks of one key would evaluate differently.
            groups.setdefault((t.position, t.mode, t.counted_rpy_deg), []).append(i)
        return [g for g in groups.values() if len(g) > 1]

    def base_matrix(self) -> np.ndarray:
        """The robot base's pose (4x4) in the world frame, from ``base_position`` and ``base_rpy_deg``."""
        from moirs_gym.kinematics import rpy_matrix

        t = np.eye(4)
        t[:3, :3] = rpy_matrix(np.radians(self.base_rpy_deg))
        t[:3, 3] = self.base_position
        return t


# A task file's omitted fields take the Task's own defaults, so the two can never disagree.
TASK_DEFAULTS: dict[str, Any] = {f.name: f.default for f in fields(Task) if f.default is not MISSING}


def _check_keys(d: Any, allowed: set[str], where: str, required: set[str] = frozenset()) -> dict:
    if not isinstance(d, dict):
        raise TaskError(where or "task", f"expected a mapping, got {shown(d)}")
    unknown = sorted(set(d) - allowed, key=str)
    if unknown:
        key = shown(unknown[0]) if not isinstance(unknown[0], str) else unknown[0][:MAX_NAME_CHARS]
        raise TaskError(f"{where}.{key}" if where else key, f"unknown key (allowed: {sorted(allowed)})")
    for key in sorted(required):
        if key not in d:
            raise TaskError(f"{where}.{key}" if where else key, "required field is missing")
    return d


def _number(v: Any, where: str, bound: float, positive: bool = False, nonnegative: bool = False) -> float:
    """A finite number within ``bound``: |x| <= bound, or 0 < x <= bound (``positive``), or 0 <= x <= bound."""
    if isinstance(v, bool | np.bool_) or not isinstance(v, int | float | np.integer | np.floating):
        raise TaskError(where, f"expected a number, got {shown(v)}")
    span = f"at most {bound:g}" if positive or nonnegative else f"within ±{bound:g}"
    try:
        x = float(v)
    except OverflowError:  # an integer of hundreds of digits
        raise TaskError(where, f"must be {span}, got {shown(v)}") from None
    if not math.isfinite(x):
        raise TaskError(where, f"expected a finite number, got {shown(v)}")
    if positive and x <= 0:
        raise TaskError(where, f"must be > 0, got {shown(v)}")
    if nonnegative and x < 0:
        raise TaskError(where, f"must be >= 0, got {shown(v)}")
    if abs(x) > bound:
        raise TaskError(where, f"must be {span}, got {shown(v)}")
    return x


def _vec3(v: Any, where: str, bound: float, positive: bool = False) -> tuple[float, float, float]:
    if isinstance(v, np.ndarray) and v.ndim == 1:  # a task built in Python: an array is as good as a list
        v = v.tolist()
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise TaskError(where, f"expected a list of 3 numbers, got {shown(v)}")
    return tuple(_number(x, f"{where}[{i}]", bound, positive=positive) for i, x in enumerate(v))


def _bool(v: Any, where: str) -> bool:
    if not isinstance(v, bool):
        raise TaskError(where, f"expected true or false, got {shown(v)}")
    return v


def _tsl(d: Any, where: str) -> TSL:
    _check_keys(d, {"position", "rpy_deg", "mode"}, where, {"position"})
    mode = d.get("mode", "position")
    if mode not in MODES:
        raise TaskError(f"{where}.mode", f"expected one of {list(MODES)}, got {shown(mode)}")
    if mode != "position" and "rpy_deg" not in d:
        raise TaskError(f"{where}.rpy_deg", f"required with mode {mode!r}")
    rpy = _vec3(d["rpy_deg"], f"{where}.rpy_deg", MAX_ANGLE_DEG) if "rpy_deg" in d else (0.0, 0.0, 0.0)
    return TSL(position=_vec3(d["position"], f"{where}.position", MAX_COORDINATE), rpy_deg=rpy, mode=mode)


def _scale(v: Any, where: str) -> tuple[float, float, float]:
    """A mesh's scale: one factor, or one per axis; each > 0."""
    if isinstance(v, (list, tuple)):
        return _vec3(v, where, MAX_MESH_SCALE, positive=True)
    x = _number(v, where, MAX_MESH_SCALE, positive=True)
    return (x, x, x)


def _mesh_obstacle(d: dict, where: str, base_dir: Path | None) -> Obstacle:
    from moirs_gym.meshes import read_mesh

    _check_keys(d, {"type", "center"} | OBSTACLE_FIELDS[MESH], where, {"file", "center"})
    file = d["file"]
    if not isinstance(file, str) or not file.strip() or "\0" in file:
        raise TaskError(f"{where}.file", f"expected the path of a mesh file, got {shown(file)}")
    path = Path(base_dir or ".", file).absolute() if not os.path.isabs(file) else Path(file)
    path = Path(os.path.normpath(path))
    scale = _scale(d.get("scale", 1.0), f"{where}.scale")
    mesh = read_mesh(path, f"{where}.file")
    bounds = mesh.bounds * np.asarray(scale)
    if np.abs(bounds).max() > MAX_OBSTACLE_SIZE:
        scaled = "the scaled mesh" if "scale" in d else "the mesh (no scale given: its units read as metres)"
        raise TaskError(
            f"{where}.scale" if "scale" in d else f"{where}.file",
            f"{scaled} reaches {np.abs(bounds).max():.4g} m from its origin; at most {MAX_OBSTACLE_SIZE:g}",
        )
    return Obstacle(
        type=MESH,
        center=_vec3(d["center"], f"{where}.center", MAX_COORDINATE),
        rpy_deg=_vec3(d["rpy_deg"], f"{where}.rpy_deg", MAX_ANGLE_DEG) if "rpy_deg" in d else (0.0, 0.0, 0.0),
        file=str(path),
        scale=scale,
        sha256=mesh.sha256,
        mesh_bounds=tuple(tuple(float(x) for x in row) for row in bounds),
    )


def _obstacle(d: Any, where: str, base_dir: Path | None = None) -> Obstacle:
    if not isinstance(d, dict):
        raise TaskError(where, f"expected a mapping, got {shown(d)}")
    kind = d.get("type")
    if kind == MESH:
        return _mesh_obstacle(d, where, base_dir)
    if kind not in OBSTACLE_TYPES:
        raise TaskError(f"{where}.type", f"expected one of {[*OBSTACLE_TYPES, MESH]}, got {shown(kind)}")
    fields = OBSTACLE_FIELDS[kind]
    required = fields - {"rpy_deg"}
    _check_keys(d, {"type", "center"} | fields, where, {"center"} | required)
    return Obstacle(
        type=kind,
        center=_vec3(d["center"], f"{where}.center", MAX_COORDINATE),
        size=_vec3(d["size"], f"{where}.size", MAX_OBSTACLE_SIZE, positive=True) if kind == "box" else None,
        radius=_number(d["radius"], f"{where}.radius", MAX_OBSTACLE_SIZE, positive=True) if kind != "box" else None,
        length=_number(d["length"], f"{where}.length", MAX_OBSTACLE_SIZE, positive=True)
        if kind == "cylinder"
        else None,
        rpy_deg=_vec3(d["rpy_deg"], f"{where}.rpy_deg", MAX_ANGLE_DEG) if "rpy_deg" in d else (0.0, 0.0, 0.0),
    )


def _check_name(name: Any) -> str:
    if not isinstance(name, str) or not name.strip():
        raise TaskError("name", f"expected a non-empty string, got {shown(name)}")
    if len(name) > MAX_NAME_CHARS:
        raise TaskError("name", f"expected at most {MAX_NAME_CHARS} characters, got {len(name)}")
    if not name.isprintable():  # a tab, a newline, an escape or a bidirectional control
        bad = next(c for c in name if not c.isprintable())
        raise TaskError("name", f"expected printable characters on one line, got {shown(name)} (it holds {bad!r})")
    return name


def _fine3(v: Any, where: str, bound: float, positive: bool = False) -> None:
    """:func:`_vec3`'s check, fast for the usual three floats (a test split serves every task by a copy)."""
    usual = type(v) is tuple and len(v) == 3 and all(type(x) is float and -bound <= x <= bound for x in v)
    if not (usual and (not positive or min(v) > 0)):
        _vec3(v, where, bound, positive=positive)


def _plain(value: Any, where: str, depth: int = 0) -> Any:
    """``extra``'s data as a task file holds it (mappings with string keys, lists, strings, finite numbers,
    booleans, None; numpy numbers become Python's), so that it saves and loads again."""
    if depth > MAX_YAML_DEPTH:
        raise TaskError(where, f"nested deeper than {MAX_YAML_DEPTH} levels")
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, int | float | np.integer | np.floating):
        value = value.item() if isinstance(value, np.generic) else value
        if isinstance(value, float) and not math.isfinite(value):
            raise TaskError(where, f"expected a finite number, got {shown(value)}")
        return value
    if isinstance(value, dict):
        for k in value:
            if not isinstance(k, str):
                raise TaskError(where, f"expected string keys, got {shown(k)}")
        return {k: _plain(v, f"{where}.{k}", depth + 1) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v, f"{where}[{i}]", depth + 1) for i, v in enumerate(value)]
    raise TaskError(where, f"expected a mapping, list, string, number, boolean or null, got {shown(value)}")


def _check_built(task: Task) -> None:
    """A Task built in Python (or by ``dataclasses.replace``) is held to the file format's rules, each
    error naming the field: ``evaluate`` takes a Task, and a bad value failed deep inside (a KeyError,
    a numba typing error) or was used as it was (a negative margin)."""
    _check_name(task.name)
    if not isinstance(task.description, str):
        raise TaskError("description", f"expected a string, got {shown(task.description)}")
    if not isinstance(task.extra, dict):
        raise TaskError("extra", f"expected a mapping, got {shown(task.extra)}")
    if not isinstance(task.tsls, tuple) or not task.tsls:
        raise TaskError("tsls", f"expected a non-empty tuple of TSLs, got {shown(task.tsls)}")
    if len(task.tsls) > MAX_TASK_TSLS:
        raise TaskError("tsls", f"{len(task.tsls)} TSLs; a task has at most {MAX_TASK_TSLS}")
    if not isinstance(task.obstacles, tuple):
        raise TaskError("obstacles", f"expected a tuple of obstacles, got {shown(task.obstacles)}")
    if len(task.obstacles) > MAX_TASK_OBSTACLES:
        raise TaskError("obstacles", f"{len(task.obstacles)} obstacles; a task has at most {MAX_TASK_OBSTACLES}")
    _fine3(task.base_position, "base.position", MAX_COORDINATE)
    _fine3(task.base_rpy_deg, "base.rpy_deg", MAX_ANGLE_DEG)
    _number(task.tolerance_position, "tolerance.position", MAX_TOLERANCE_POSITION, positive=True)
    _number(task.tolerance_angle_deg, "tolerance.angle_deg", MAX_TOLERANCE_ANGLE_DEG, positive=True)
    _number(task.safety_margin, "safety_margin", MAX_SAFETY_MARGIN, nonnegative=True)
    _number(task.payload_kg, "payload_kg", MAX_PAYLOAD_KG, nonnegative=True)
    _bool(task.floor, "floor")
    _bool(task.conventional_only, "conventional_only")
    for i, t in enumerate(task.tsls):
        if not isinstance(t, TSL):
            raise TaskError(f"tsls[{i}]", f"expected a TSL, got {shown(t)}")
        if t.mode not in MODES:
            raise TaskError(f"tsls[{i}].mode", f"expected one of {list(MODES)}, got {shown(t.mode)}")
        _fine3(t.position, f"tsls[{i}].position", MAX_COORDINATE)
        _fine3(t.rpy_deg, f"tsls[{i}].rpy_deg", MAX_ANGLE_DEG)
    for i, o in enumerate(task.obstacles):
        where = f"obstacles[{i}]"
        if not isinstance(o, Obstacle):
            raise TaskError(where, f"expected an Obstacle, got {shown(o)}")
        if o.type not in (*OBSTACLE_TYPES, MESH):
            raise TaskError(f"{where}.type", f"expected one of {[*OBSTACLE_TYPES, MESH]}, got {shown(o.type)}")
        _fine3(o.center, f"{where}.center", MAX_COORDINATE)
        _fine3(o.rpy_deg, f"{where}.rpy_deg", MAX_ANGLE_DEG)
        for key in ("size", "radius", "length", "file", "scale", "rpy_deg"):  # another type's field: a mistake
            unset = (0.0, 0.0, 0.0) if key == "rpy_deg" else None
            if key not in OBSTACLE_FIELDS[o.type] and getattr(o, key) != unset:
                raise TaskError(f"{where}.{key}", f"a {o.type} obstacle has no {key}, got {shown(getattr(o, key))}")
        if o.type == MESH:
            read = isinstance(o.file, str) and isinstance(o.sha256, str) and re.fullmatch(r"[0-9a-f]{64}", o.sha256)
            if not (read and o.mesh_bounds is not None):
                raise TaskError(where, "a mesh obstacle is read from its file by task_from_dict or load_task")
            _fine3(o.scale, f"{where}.scale", MAX_MESH_SCALE, positive=True)
        if o.type == "box":
            _fine3(o.size, f"{where}.size", MAX_OBSTACLE_SIZE, positive=True)
        if o.type in ("sphere", "cylinder"):
            _number(o.radius, f"{where}.radius", MAX_OBSTACLE_SIZE, positive=True)
        if o.type == "cylinder":
            _number(o.length, f"{where}.length", MAX_OBSTACLE_SIZE, positive=True)


TOP_KEYS = {
    "name", "description", "base", "tolerance", "safety_margin", "payload_kg", "floor",
    "conventional_only", "tsls", "obstacles", "extra",
}  # fmt: skip


def task_from_dict(d: Any, base_dir: str | Path | None = None) -> Task:
    """Validate a task mapping (the file format) and build a :class:`Task`.

    Relative mesh files are found in ``base_dir`` (the task file's folder), else the current directory.
    """
    if isinstance(d, dict) and {"header", "goals"} <= set(d):  # not ours: CoBRA's (Timor's) task JSON
        raise TaskError(
            "header", "this is a CoBRA/Timor task file; convert it with `moirs-gym task import FILE --out CELL.yaml`"
        )
    if isinstance(d, dict) and {"composition", "task"} <= set(d):  # design.json, path.json, evaluate --json
        raise TaskError(
            "composition",
            f"this is a result of moirs-gym for the task {shown(d['task'])}, not a task file; "
            "pass the task file it was made for",
        )
    _check_keys(d, TOP_KEYS, "", {"name", "tsls"})
    name = _check_name(d["name"])
    description = d.get("description", "")
    if not isinstance(description, str):
        raise TaskError("description", f"expected a string, got {shown(description)}")
    base = _check_keys(d.get("base", {}), {"position", "rpy_deg"}, "base")
    tol = _check_keys(d.get("tolerance", {}), {"position", "angle_deg"}, "tolerance")
    tsls = d["tsls"]
    if not isinstance(tsls, list) or not tsls:
        raise TaskError("tsls", f"expected a non-empty list of TSLs, got {shown(tsls)}")
    if len(tsls) > MAX_TASK_TSLS:
        raise TaskError("tsls", f"{len(tsls)} TSLs; a task has at most {MAX_TASK_TSLS}")
    obstacles = d.get("obstacles", [])
    if not isinstance(obstacles, list):  # an empty "obstacles:" too (null): a list left unfilled, not "none"
        raise TaskError("obstacles", f"expected a list (`[]` for none), got {shown(obstacles)}")
    if len(obstacles) > MAX_TASK_OBSTACLES:
        raise TaskError("obstacles", f"{len(obstacles)} obstacles; a task has at most {MAX_TASK_OBSTACLES}")
    extra = d.get("extra", {})
    if not isinstance(extra, dict):
        raise TaskError("extra", f"expected a mapping (`{{}}` for none), got {shown(extra)}")
    position = (
        _vec3(base["position"], "base.position", MAX_COORDINATE)
        if "position" in base
        else TASK_DEFAULTS["base_position"]
    )
    checked = dict(  # checked here, so that a bad one fails before any mesh is read
        name=name,
        description=description,
        base_position=position,
        base_rpy_deg=(
            _vec3(base["rpy_deg"], "base.rpy_deg", MAX_ANGLE_DEG)
            if "rpy_deg" in base
            else TASK_DEFAULTS["base_rpy_deg"]
        ),
        tolerance_position=_number(
            tol.get("position", TASK_DEFAULTS["tolerance_position"]),
            "tolerance.position",
            MAX_TOLERANCE_POSITION,
            positive=True,
        ),
        tolerance_angle_deg=_number(
            tol.get("angle_deg", TASK_DEFAULTS["tolerance_angle_deg"]),
            "tolerance.angle_deg",
            MAX_TOLERANCE_ANGLE_DEG,
            positive=True,
        ),
        safety_margin=_number(
            d.get("safety_margin", TASK_DEFAULTS["safety_margin"]), "safety_margin", MAX_SAFETY_MARGIN, nonnegative=True
        ),
        payload_kg=_number(
            d.get("payload_kg", TASK_DEFAULTS["payload_kg"]), "payload_kg", MAX_PAYLOAD_KG, nonnegative=True
        ),
        floor=_bool(d.get("floor", TASK_DEFAULTS["floor"]), "floor"),
        conventional_only=_bool(d.get("conventional_only", TASK_DEFAULTS["conventional_only"]), "conventional_only"),
        tsls=tuple(_tsl(t, f"tsls[{i}]") for i, t in enumerate(tsls)),
        extra=extra,
    )
    # Obstacles last: a mesh is read from its file, after every cheap check has passed. The Task is
    # built once, with them (building one checks it: a second, obstacle-less one checked it all twice).
    base_dir = Path(base_dir) if base_dir is not None else None
    built = tuple(_obstacle(o, f"obstacles[{i}]", base_dir) for i, o in enumerate(obstacles))
    triangles = sum(_triangles(o) for o in {o.sha256: o for o in built if o.type == MESH}.values())
    if triangles > MAX_TASK_MESH_TRIANGLES:
        raise TaskError(
            "obstacles", f"its meshes have {triangles} triangles; a task has at most {MAX_TASK_MESH_TRIANGLES}"
        )
    return Task(**checked, obstacles=built)


BASE_DEPTH = 0.001  # m: a base this deep in a solid is in it, not standing on its face (rounding)


def blocked_base(task: Task) -> TaskError | None:
    """The error for a base inside a box, sphere or cylinder or below the floor (each deeper than
    BASE_DEPTH), None if it is in none: every arm's first module stands at the base, so no design could
    be collision-free. (A closed mesh may enclose the base: the arm works inside it, :func:`unreachable_tsl`.)"""
    if task.floor and task.base_position[2] < -BASE_DEPTH:
        return TaskError(
            "base.position",
            f"{shown(list(task.base_position))} is below the floor (z < 0 with floor: true): every arm's first "
            "module would stand in it",
        )
    for j, o in enumerate(task.obstacles):
        if o.type != MESH and o.contains(task.base_position, BASE_DEPTH):
            return TaskError(
                "base.position",
                f"{shown(list(task.base_position))} lies inside obstacles[{j}] (a {o.type}): every arm's first "
                "module would stand in it",
            )
    # A base turned into the surface it stands on (a ceiling mount left at z = 0, a wall mount facing the
    # wall): the first module's twist unit, which never moves, has its centre inside it on either input port.
    from moirs_gym.kinematics import twist_unit_transform
    from moirs_gym.library import load_library

    lib = load_library()
    local = np.array([*lib.twist_unit.center, 1.0])
    centres = [(task.base_matrix() @ twist_unit_transform(port, lib) @ local)[:3] for port in lib.ports]
    facing = f"{shown(list(task.base_rpy_deg))} turns the base's z axis into"
    if task.floor and all(c[2] < -BASE_DEPTH for c in centres):
        return TaskError("base.rpy_deg", f"{facing} the floor: every arm's first module would stand in it")
    for j, o in enumerate(task.obstacles):
        if o.type != MESH and all(o.contains(c, BASE_DEPTH) for c in centres):
            return TaskError(
                "base.rpy_deg", f"{facing} obstacles[{j}] (a {o.type}): every arm's first module would stand in it"
            )
    return None


def unreachable_tsl(task: Task) -> TaskError | None:
    """The error for the first TSL no arm can reach, None if there is none: beyond any arm's reach
    (:func:`moirs_gym.kinematics.library_reach`, about 3.3 m from the base), below the floor, inside a box,
    sphere or cylinder (tool0 would stand in it), or on the other side of a closed mesh's surface from
    the base (PyBullet collides with a mesh's triangles only, so an arm may work inside an enclosure
    mesh, but no arm crosses its wall). Also one nearer to the floor or to an obstacle's surface
    than ``safety_margin - tolerance_position``: tool0 lies on the arm's last part (a test checks every
    last module), which would then come within the margin. A design run refuses such a task, which
    would otherwise spend its whole budget and report only "infeasible"; evaluating designs on it is
    fine."""
    from moirs_gym.kinematics import library_reach

    base_inside = {j: o.contains(task.base_position) for j, o in enumerate(task.obstacles) if o.type == MESH}
    reach = library_reach() + task.tolerance_position
    near = task.safety_margin - task.tolerance_position - 1e-9  # tool0 may end this far off (1e-9: rounding)

    def too_near(gap: float, what: str) -> str:
        return (
            f"is {gap * 1000:.1f} mm from {what}: tool0 lies on the arm's last part, so every arm would come "
            f"within safety_margin ({task.safety_margin * 1000:g} mm) of it; a TSL needs at least "
            f"{(task.safety_margin - task.tolerance_position) * 1000:g} mm (safety_margin - tolerance_position)"
        )

    for i, t in enumerate(task.tsls):
        where, at = f"tsls[{i}].position", shown(list(t.position))
        if (far := math.dist(t.position, task.base_position)) > reach:
            return TaskError(
                where, f"{at} is {far:.3g} m from the base; no arm of the library reaches {reach:.2f} m (metres?)"
            )
        if task.floor and t.position[2] < 0:
            return TaskError(where, f"{at} is below the floor (z < 0 with floor: true)")
        if task.floor and t.position[2] < near:
            return TaskError(where, f"{at} {too_near(t.position[2], 'the floor')}")
        for j, o in enumerate(task.obstacles):
            if base_inside.get(j) and not o.contains(t.position):
                return TaskError(where, f"{at} lies outside obstacles[{j}] (a closed mesh around the base)")
            if not base_inside.get(j) and o.contains(t.position):
                return TaskError(where, f"{at} lies inside obstacles[{j}] (a {'closed ' * (o.type == MESH)}{o.type})")
            if (gap := o.distance(t.position, within=max(near, 0.0))) < near:
                return TaskError(where, f"{at} {too_near(gap, f'obstacles[{j}] (a {o.type})')}")
    return None


def _triangles(o: Obstacle) -> int:
    from moirs_gym.meshes import mesh_of

    return len(mesh_of(o.file, o.sha256).faces)


_YAML12_BOOLS = {"true": True, "True": True, "TRUE": True, "false": False, "False": False, "FALSE": False}


class _Refused(yaml.YAMLError):
    """YAML that parses but that a task file may not contain (aliases, duplicate keys, too many nodes)."""

    def __init__(self, mark: yaml.Mark | None, message: str) -> None:
        super().__init__(f"line {mark.line + 1}: {message}" if mark is not None else message)


class TaskLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` for task files: no anchors, aliases, merge or duplicate keys; bounded depth and nodes.

    Aliases are refused outright rather than counted: a task file never needs them, and refusing them
    is the only way an expansion ("billion laughs") can never start.
    """

    KIND = "a task file"  # what its messages call the file (agents.ppo reads its configs with it too)

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0
        self._nodes = 0

    def compose_node(self, parent: yaml.Node | None, index: yaml.Node | int | None) -> yaml.Node | None:
        """The base class's node, refused if it is an anchor or alias or goes past the node or depth limits."""
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None) is not None:
            raise _Refused(event.start_mark, f"YAML anchors and aliases (& and *) are not allowed in {self.KIND}")
        self._nodes += 1
        if self._nodes > MAX_YAML_NODES:
            raise _Refused(event.start_mark, f"more than {MAX_YAML_NODES} YAML nodes (values, lists, mappings)")
        self._depth += 1
        if self._depth > MAX_YAML_DEPTH:
            raise _Refused(event.start_mark, f"lists and mappings nested more than {MAX_YAML_DEPTH} deep")
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_int(self, node: yaml.ScalarNode) -> int:
        """An integer read as decimal digits only (YAML 1.2), refused when too long for Python to read."""
        try:
            return int(self.construct_scalar(node), 10)  # decimal, as YAML 1.2 and JSON: 010 is 10
        except ValueError:  # Python reads at most 4300 digits
            raise _Refused(node.start_mark, "an integer too long to read (or, tagged !!int, not decimal)") from None

    def construct_bool(self, node: yaml.Node) -> bool:
        """A boolean from YAML 1.2's true or false only, never 1.1's yes, no, on or off."""
        text = self.construct_scalar(node)
        if text not in _YAML12_BOOLS:  # a !!bool tag would make YAML 1.1's "no" False again
            raise _Refused(node.start_mark, f"{shown(text)} tagged !!bool: only true and false are booleans")
        return _YAML12_BOOLS[text]

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        """The base class's mapping, refused when it has a merge key or a duplicate key."""
        seen = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                raise _Refused(key_node.start_mark, f"YAML merge keys (<<) are not allowed in {self.KIND}")
            key = self.construct_object(key_node, deep=deep)
            try:
                duplicate = key in seen
            except TypeError:  # an unhashable key: the base class reports it
                break
            if duplicate:
                raise _Refused(key_node.start_mark, f"duplicate key {shown(key)}")
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


TaskLoader.add_constructor("tag:yaml.org,2002:int", TaskLoader.construct_int)
TaskLoader.add_constructor("tag:yaml.org,2002:bool", TaskLoader.construct_bool)

# Plain scalars read as YAML 1.2 (and JSON) read them, not as PyYAML's YAML 1.1: 1e-3 and 1.0e3 are numbers
# (1.1 wants a dot and a signed exponent, so a file json.dump wrote could fail), only true/false are
# booleans (1.1 turns "no", "off" and "y" into False), integers are decimal digits (1.1 reads 1_0 as 10,
# 1:30 as 90 and 010 as 8) and dates stay strings.
_YAML11 = {"tag:yaml.org,2002:bool", "tag:yaml.org,2002:float", "tag:yaml.org,2002:int", "tag:yaml.org,2002:timestamp"}
TaskLoader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers if tag not in _YAML11]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
TaskLoader.add_implicit_resolver("tag:yaml.org,2002:bool", re.compile(f"^(?:{'|'.join(_YAML12_BOOLS)})$"), list("tTfF"))
TaskLoader.add_implicit_resolver("tag:yaml.org,2002:int", re.compile(r"^[-+]?[0-9]+$"), list("-+0123456789"))
TaskLoader.add_implicit_resolver(  # after int's, so "12" stays an int
    "tag:yaml.org,2002:float",
    re.compile(
        r"^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$"
    ),
    list("-+0123456789."),
)


def read_yaml(text: str, loader_class: type[TaskLoader] = TaskLoader) -> Any:
    """The one YAML/JSON document of ``text``, read with ``loader_class`` (raises yaml.YAMLError)."""
    loader = loader_class(text)  # its reader already refuses control characters
    try:
        return loader.get_single_data()
    finally:
        loader.dispose()


def parse_task_text(text: str, source: str = "task") -> Any:
    """The YAML/JSON document of a task file's text, read with :class:`TaskLoader` (raises TaskError)."""
    if len(text) > MAX_TASK_BYTES:
        raise TaskError("file", f"{shown(source)} is larger than the task-file limit of {MAX_TASK_BYTES} bytes")
    try:
        return read_yaml(text)
    except _Refused as e:
        raise TaskError("file", f"{shown(source)}: {e}") from None
    except yaml.YAMLError as e:
        raise TaskError("file", f"{shown(source)} is not valid YAML/JSON: {_yaml_problem(e)}") from None


def _yaml_problem(e: yaml.YAMLError) -> str:
    """PyYAML's complaint by line and column, without its snippet and its name for the text ("<unicode string>")."""
    problem, mark = getattr(e, "problem", None), getattr(e, "problem_mark", None)
    if problem is None or mark is None:
        return str(e).replace(' in "<unicode string>"', "")
    text = f"line {mark.line + 1}, column {mark.column + 1}: {problem}"
    context, start = getattr(e, "context", None), getattr(e, "context_mark", None)
    if context and start is not None:
        text += f" ({context} from line {start.line + 1}, column {start.column + 1})"
    return text


def as_task(task: Task | str | Path, name: str = "task") -> Task:
    """A :class:`Task` as the Python API takes one: a Task, a task file or a case-study name (``case-I-A``)."""
    if isinstance(task, Task):
        return task
    if isinstance(task, str | Path):
        return load_task(task)
    raise TaskError(name, f"expected a Task, a task file or a case name, got {shown(task)}")


def read_task_bytes(p: Path) -> bytes:
    """A task or CoBRA file's bytes; a TaskError if it cannot be read or is over :data:`MAX_TASK_BYTES`."""
    try:
        data = read_at_most(p, MAX_TASK_BYTES)
    except OSError as e:
        raise TaskError("file", f"cannot read {shown(str(p))}: {e.strerror}") from None
    if data is None:
        raise TaskError("file", f"{shown(str(p))} is larger than the task-file limit of {MAX_TASK_BYTES} bytes")
    return data


def load_task(path: str | Path) -> Task:
    """Load and validate a task file (YAML or JSON, UTF-8, at most :data:`MAX_TASK_BYTES`) or a case study by name.

    A name of :data:`moirs_gym.data.CASE_TASKS` (``case-I-A``) loads that case's shipped file.
    """
    p = ENVS_DIR / CASE_TASKS[str(path)] if str(path) in CASE_TASKS else shipped(path)
    if not os.path.isfile(p):  # os.path's: a name too long for the file system is no such file, not an OSError
        what = "not a regular file" if os.path.exists(p) else "no such task file"
        # Case names are exact (a task's name keys its references and results), so a name that differs from
        # one only in case is refused, naming the one surely meant.
        meant = next((name for name in CASE_TASKS if name.lower() == str(path).lower()), None)
        if p.suffix:
            names = ""
        elif meant:
            names = f"; did you mean {meant}?"
        else:  # a mistyped name
            names = f" (nor a case study: {', '.join(CASE_TASKS)})"
        raise TaskError("file", f"{what}: {shown(str(p))}{names}")
    data = read_task_bytes(p)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise TaskError("file", f"{shown(str(p))} is not UTF-8 text (byte {e.start} is {data[e.start]:#04x})") from None
    return task_from_dict(parse_task_text(text, str(p)), base_dir=p.parent)


def task_yaml(task: Task, path: str | Path) -> str:
    """The task as the YAML text of a task file to be written at ``path`` (mesh files relative to it)."""
    return yaml.safe_dump(task.to_dict(base_dir=Path(path).absolute().parent), sort_keys=False)


def save_task(task: Task, path: str | Path) -> None:
    """Write ``task`` as a YAML task file at ``path``, atomically (mesh files are referred to relative to it)."""
    from moirs_gym.files import write_atomic

    write_atomic(Path(path), task_yaml(task, path))
