"""Tasks: task-space locations (TSLs) and a work-cell of primitive obstacles; loading and validation.

The file format is SPEC §4 (YAML, or JSON). Every error names the field and the value, and unknown
keys are errors, so a typo never silently changes a task.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from moirs_gym.errors import InputError

MODES = ("position", "axis", "pose")
OBSTACLE_TYPES = ("box", "sphere", "cylinder")


class TaskError(InputError):
    """A bad task file or task field; the message names the field (a dotted path) and the value."""

    def __init__(self, field_path: str, message: str):
        super().__init__(f"{field_path}: {message}")
        self.field = field_path


@dataclass(frozen=True)
class TSL:
    """A task-space location: where tool0 must be, and how it must be oriented (``mode``)."""

    position: tuple[float, float, float]
    rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mode: str = "position"

    def rotation(self) -> np.ndarray:
        from moirs_gym.kinematics import rpy_matrix

        return rpy_matrix(np.radians(self.rpy_deg))


@dataclass(frozen=True)
class Obstacle:
    """A box (``size``), sphere (``radius``) or cylinder (``radius``, ``length`` along its z)."""

    type: str
    center: tuple[float, float, float]
    size: tuple[float, float, float] | None = None
    radius: float | None = None
    length: float | None = None
    rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)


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

    def to_dict(self) -> dict[str, Any]:
        """The task in the file format (loadable again by :func:`task_from_dict`)."""

        def obstacle(o: Obstacle) -> dict[str, Any]:
            d = {"type": o.type, "center": list(o.center)}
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
        """A stable hash of the task's content (cache keys, task ids); computed once per task."""
        cached = self.__dict__.get("_key")
        if cached is None:
            content = {k: v for k, v in self.to_dict().items() if k not in ("description", "extra")}
            cached = hashlib.sha1(json.dumps(content, sort_keys=True).encode()).hexdigest()[:16]
            object.__setattr__(self, "_key", cached)
        return cached

    def base_matrix(self) -> np.ndarray:
        from moirs_gym.kinematics import rpy_matrix

        t = np.eye(4)
        t[:3, :3] = rpy_matrix(np.radians(self.base_rpy_deg))
        t[:3, 3] = self.base_position
        return t


def _check_keys(d: Any, allowed: set[str], where: str, required: set[str] = frozenset()) -> dict:
    if not isinstance(d, dict):
        raise TaskError(where or "task", f"expected a mapping, got {d!r}")
    unknown = sorted(set(d) - allowed, key=str)
    if unknown:
        raise TaskError(
            f"{where}.{unknown[0]}" if where else str(unknown[0]), f"unknown key (allowed: {sorted(allowed)})"
        )
    for key in sorted(required):
        if key not in d:
            raise TaskError(f"{where}.{key}" if where else key, "required field is missing")
    return d


def _number(v: Any, where: str, positive: bool = False, nonnegative: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TaskError(where, f"expected a number, got {v!r}")
    x = float(v)
    if not math.isfinite(x):
        raise TaskError(where, f"expected a finite number, got {v!r}")
    if positive and x <= 0:
        raise TaskError(where, f"must be > 0, got {v!r}")
    if nonnegative and x < 0:
        raise TaskError(where, f"must be >= 0, got {v!r}")
    return x


def _vec3(v: Any, where: str, positive: bool = False) -> tuple[float, float, float]:
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise TaskError(where, f"expected a list of 3 numbers, got {v!r}")
    return tuple(_number(x, f"{where}[{i}]", positive=positive) for i, x in enumerate(v))


def _bool(v: Any, where: str) -> bool:
    if not isinstance(v, bool):
        raise TaskError(where, f"expected true or false, got {v!r}")
    return v


def _tsl(d: Any, where: str) -> TSL:
    _check_keys(d, {"position", "rpy_deg", "mode"}, where, {"position"})
    mode = d.get("mode", "position")
    if mode not in MODES:
        raise TaskError(f"{where}.mode", f"expected one of {list(MODES)}, got {mode!r}")
    if mode != "position" and "rpy_deg" not in d:
        raise TaskError(f"{where}.rpy_deg", f"required with mode {mode!r}")
    rpy = _vec3(d["rpy_deg"], f"{where}.rpy_deg") if "rpy_deg" in d else (0.0, 0.0, 0.0)
    return TSL(position=_vec3(d["position"], f"{where}.position"), rpy_deg=rpy, mode=mode)


def _obstacle(d: Any, where: str) -> Obstacle:
    if not isinstance(d, dict):
        raise TaskError(where, f"expected a mapping, got {d!r}")
    kind = d.get("type")
    if kind not in OBSTACLE_TYPES:
        raise TaskError(f"{where}.type", f"expected one of {list(OBSTACLE_TYPES)}, got {kind!r}")
    fields = {"box": {"size", "rpy_deg"}, "sphere": {"radius"}, "cylinder": {"radius", "length", "rpy_deg"}}[kind]
    required = fields - {"rpy_deg"}
    _check_keys(d, {"type", "center"} | fields, where, {"center"} | required)
    return Obstacle(
        type=kind,
        center=_vec3(d["center"], f"{where}.center"),
        size=_vec3(d["size"], f"{where}.size", positive=True) if kind == "box" else None,
        radius=_number(d["radius"], f"{where}.radius", positive=True) if kind != "box" else None,
        length=_number(d["length"], f"{where}.length", positive=True) if kind == "cylinder" else None,
        rpy_deg=_vec3(d["rpy_deg"], f"{where}.rpy_deg") if "rpy_deg" in d else (0.0, 0.0, 0.0),
    )


TOP_KEYS = {
    "name", "description", "base", "tolerance", "safety_margin", "payload_kg", "floor",
    "conventional_only", "tsls", "obstacles", "extra",
}  # fmt: skip


def task_from_dict(d: Any) -> Task:
    """Validate a task mapping (the file format) and build a :class:`Task`."""
    _check_keys(d, TOP_KEYS, "", {"name", "tsls"})
    name = d["name"]
    if not isinstance(name, str) or not name.strip():
        raise TaskError("name", f"expected a non-empty string, got {name!r}")
    description = d.get("description", "")
    if not isinstance(description, str):
        raise TaskError("description", f"expected a string, got {description!r}")
    base = _check_keys(d.get("base", {}), {"position", "rpy_deg"}, "base")
    tol = _check_keys(d.get("tolerance", {}), {"position", "angle_deg"}, "tolerance")
    tsls = d["tsls"]
    if not isinstance(tsls, list) or not tsls:
        raise TaskError("tsls", f"expected a non-empty list of TSLs, got {tsls!r}")
    obstacles = d.get("obstacles", []) or []
    if not isinstance(obstacles, list):
        raise TaskError("obstacles", f"expected a list, got {obstacles!r}")
    extra = d.get("extra", {}) or {}
    if not isinstance(extra, dict):
        raise TaskError("extra", f"expected a mapping, got {extra!r}")
    return Task(
        name=name,
        description=description,
        base_position=_vec3(base["position"], "base.position") if "position" in base else (0.0, 0.0, 0.0),
        base_rpy_deg=_vec3(base["rpy_deg"], "base.rpy_deg") if "rpy_deg" in base else (0.0, 0.0, 0.0),
        tolerance_position=_number(tol.get("position", 0.005), "tolerance.position", positive=True),
        tolerance_angle_deg=_number(tol.get("angle_deg", 3.0), "tolerance.angle_deg", positive=True),
        safety_margin=_number(d.get("safety_margin", 0.01), "safety_margin", nonnegative=True),
        payload_kg=_number(d.get("payload_kg", 0.0), "payload_kg", nonnegative=True),
        floor=_bool(d.get("floor", True), "floor"),
        conventional_only=_bool(d.get("conventional_only", False), "conventional_only"),
        tsls=tuple(_tsl(t, f"tsls[{i}]") for i, t in enumerate(tsls)),
        obstacles=tuple(_obstacle(o, f"obstacles[{i}]") for i, o in enumerate(obstacles)),
        extra=extra,
    )


def load_task(path: str | Path) -> Task:
    """Load and validate a task file (YAML or JSON)."""
    p = Path(path)
    if not p.is_file():
        raise TaskError("file", f"no such task file: {str(p)!r}")
    try:
        raw = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        raise TaskError("file", f"{str(p)!r} is not valid YAML/JSON: {e}") from None
    return task_from_dict(raw)


def save_task(task: Task, path: str | Path) -> None:
    Path(path).write_text(yaml.safe_dump(task.to_dict(), sort_keys=False))
