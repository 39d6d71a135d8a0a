"""CoBRA / Timor task JSON to and from moirs-gym tasks (``moirs-gym task import`` and ``task export``).

CoBRA (the benchmark of the Timor toolbox) describes a task as JSON: a header, goals with a nominal
4x4 ``goalPose`` and tolerances given as projections (``toleranceProjection`` + ``tolerance``
intervals), constraints such as ``basePlacement``, and obstacles whose collision geometry is boxes,
cylinders, spheres and meshes. The mapping, what is approximated and what is refused are in
docs/task-format.md ("CoBRA task files"). In short:

- ``reach`` and ``at`` goals become TSLs, in the goals' order; a ``returnTo`` goal visits its goal's TSL
  again (a repeated TSL, which an arm takes with one configuration, as CoBRA's return to the same joint
  state asks), and a ``pause`` adds no TSL (noted); any other goal type is refused.
- ``r_sph`` is our position tolerance; ``x``/``y``/``z`` boxes and ``r_cyl`` become the largest ball
  inside them (stricter). ``Theta_R`` is a ``pose`` TSL's angle; ``N_z`` ≥ c with a free ``Theta_R``
  (CoBRA's way to leave the rotation about the tool axis free) is an ``axis`` TSL with angle
  2·acos(c), and our ``axis`` TSLs are exported that way, so they round-trip exactly.
- A task has one tolerance for all its TSLs: the tightest goal's.
- What CoBRA cannot say (safety margin, payload, floor, conventional-only, an unused angle
  tolerance) travels in ``moirs-gym:KEY=VALUE`` header tags, so export then import gives the same
  task key.
"""

from __future__ import annotations

import datetime
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from moirs_gym import kinematics
from moirs_gym.files import json_text
from moirs_gym.kinematics import rpy_matrix
from moirs_gym.limits import shown
from moirs_gym.task import (
    MAX_COORDINATE,
    MAX_TOLERANCE_POSITION,
    MESH,
    TASK_DEFAULTS,
    Obstacle,
    Task,
    TaskError,
    _check_keys,
    _number,
    read_task_bytes,
    task_from_dict,
)
from moirs_gym.urdf import MAINTAINER_EMAIL

GOAL_TYPES = ("reach", "at")  # the goals with a pose of their own; CoBRA also has pick, place, follow, ...
RETURN_TO, PAUSE = "returnTo", "pause"  # a return to an earlier goal's joint state; standing still
GRAVITY = (0.0, 0.0, -kinematics.GRAVITY)  # the only gravity our torques are computed under
TAG = "moirs-gym:"
TAG_FIELDS = ("safety_margin", "payload_kg", "floor", "conventional_only", "tolerance.angle_deg")
# Constraints our evaluation always enforces (collisions, joint limits, torques at every TSL).
ENFORCED = ("joint", "collisionFree", "selfCollisionFree", "allGoalsFulfilled", "validAssembly", "alwaysTrue")
JOINT_PARTS = ("q", "dq", "ddq", "tau")
HEADER_KEYS = {
    "ID", "taskID", "version", "taskName", "author", "affiliation", "email", "tags", "date", "timeStepSize", "gravity",
}  # fmt: skip
POSE_KEYS = {"nominal", "toleranceProjection", "tolerance", "toleranceFrame"}
VERSION = "2023"  # the header version written on export (Timor 1.x reads it)
ANGLE_DIGITS = 9  # imported angles are rounded to 1e-9 degrees: 4x4 matrices carry float noise
FREE_ANGLE = math.pi - 1e-6  # a Theta_R bound this large leaves the rotation free (files write 3.14159265)
ORTHONORMAL_TOLERANCE = 1e-6  # matrices written with 9 digits (0.707106781) are rotations
MAX_HEADER_ITEMS = 100  # authors, affiliations, emails, tags: kept in the task's extra


# -- reading ------------------------------------------------------------------------------------
def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict:
    out = {}
    for k, v in pairs:
        if k in out:
            raise TaskError("file", f"duplicate key {shown(k)}")
        out[k] = v
    return out


def _no_constant(name: str) -> None:
    raise TaskError("file", f"{name} is not a number a task may hold")


def read_cobra(path: str | Path) -> Any:
    """The JSON document of a CoBRA task file (UTF-8, at most the task-file limit, no duplicate keys)."""
    p = Path(path)
    if not p.is_file():
        raise TaskError("file", f"{'not a regular file' if p.exists() else 'no such CoBRA task file'}: {shown(str(p))}")
    data = read_task_bytes(p)
    try:
        return json.loads(data.decode("utf-8"), object_pairs_hook=_no_duplicates, parse_constant=_no_constant)
    except UnicodeDecodeError as e:
        raise TaskError("file", f"{shown(str(p))} is not UTF-8 text (byte {e.start})") from None
    except json.JSONDecodeError as e:
        raise TaskError("file", f"{shown(str(p))} is not valid JSON: {e.msg} (line {e.lineno})") from None
    except RecursionError:
        raise TaskError("file", f"{shown(str(p))}: lists and objects nested too deep") from None


# -- checks in CoBRA's terms --------------------------------------------------------------------------
def _list(v: Any, where: str) -> list:
    if not isinstance(v, list):
        raise TaskError(where, f"expected a list, got {shown(v)}")
    return v


def _text(v: Any, where: str) -> str:
    if not isinstance(v, str):
        raise TaskError(where, f"expected a string, got {shown(v)}")
    return v


def _id(v: Any, where: str) -> str:
    """An ID: a string, or an integer as Timor takes it (``str(ID)``)."""
    if isinstance(v, bool) or not isinstance(v, (str, int)):
        raise TaskError(where, f"expected a string, got {shown(v)}")
    return str(v)


def _header(header: Any) -> dict:
    """The header, its fields checked (they are kept in the imported task's ``extra``)."""
    _check_keys(header, HEADER_KEYS, "header")
    for key in ("version", "taskName", "date"):
        if key in header:
            _text(header[key], f"header.{key}")
    for key in ("author", "affiliation", "email", "tags"):
        items = _list(header.get(key, []), f"header.{key}")
        if len(items) > MAX_HEADER_ITEMS or not all(isinstance(x, str) for x in items):
            raise TaskError(f"header.{key}", f"expected at most {MAX_HEADER_ITEMS} strings, got {shown(items)}")
    if "timeStepSize" in header:
        _number(header["timeStepSize"], "header.timeStepSize", math.inf, positive=True)
    return header


def _interval(v: Any, where: str) -> tuple[float, float]:
    if not isinstance(v, list) or len(v) != 2:
        raise TaskError(where, f"expected [lower, upper], got {shown(v)}")
    lo, hi = (_number(x, where, math.inf) for x in v)
    if lo > hi:
        raise TaskError(where, f"lower bound above upper bound: {shown(v)}")
    return lo, hi


def _angle_deg(radians: float) -> float:
    deg = round(math.degrees(radians), ANGLE_DIGITS) + 0.0  # + 0.0: no -0.0 in a task
    return 180.0 if deg == -180.0 else deg


def _xyz_euler(r: np.ndarray) -> tuple[float, float, float]:
    """Radians (a, b, c) with R = Rx(a) · Ry(b) · Rz(c) (:func:`rpy_matrix`), b in [-90°, 90°].

    The pitch comes from atan2, exact to the last bits even at ±90° where asin loses half of them
    (``distributions.matrix_to_xyz_euler`` keeps asin: generated tasks depend on its exact values).
    """
    cos_b = math.hypot(r[0, 0], r[0, 1])
    pitch = math.atan2(r[0, 2], cos_b)
    if cos_b > 1e-9:
        return math.atan2(-r[1, 2], r[2, 2]), pitch, math.atan2(-r[0, 1], r[0, 0])
    return math.atan2(r[2, 1], r[1, 1]), pitch, 0.0  # gimbal lock: only roll ± yaw is defined; all in roll


def _pose(v: Any, where: str) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Position and XYZ Euler angles (degrees, canonical) of a 4x4 homogeneous transform."""
    rows = _list(v, where)
    if len(rows) != 4 or not all(isinstance(r, list) and len(r) == 4 for r in rows):
        raise TaskError(where, f"expected a 4x4 matrix (4 rows of 4 numbers), got {shown(v)}")
    m = np.array([[_number(x, f"{where}[{i}][{j}]", math.inf) for j, x in enumerate(r)] for i, r in enumerate(rows)])
    if not np.allclose(m[3], (0, 0, 0, 1), atol=1e-9):
        raise TaskError(f"{where}[3]", f"the last row of a homogeneous transform is [0, 0, 0, 1], got {m[3].tolist()}")
    r = m[:3, :3]
    off = float(np.abs(r.T @ r - np.eye(3)).max())
    if off > ORTHONORMAL_TOLERANCE or np.linalg.det(r) < 0:
        raise TaskError(
            where,
            f"its 3x3 rotation part is not a rotation (orthonormal within {ORTHONORMAL_TOLERANCE:g}, determinant +1; "
            f"R^T R is {off:.2g} off the identity, det R = {np.linalg.det(r):.6g}): write it to 9 digits",
        )
    if off > 1e-12:  # written to a few digits: the nearest exact rotation
        u, _, vt = np.linalg.svd(r)
        r = u @ vt
    position = tuple(_number(float(x), f"{where}[{i}][3]", MAX_COORDINATE) for i, x in enumerate(m[:3, 3]))
    return position, tuple(_angle_deg(a) for a in _xyz_euler(r))


def _constraint(c: Any, where: str, goal_level: bool) -> dict | None:
    """A constraint checked for support; None for the empty constraint, else the constraint."""
    if c is None or c == {}:
        return None
    if not isinstance(c, dict) or "type" not in c:
        raise TaskError(where, f"expected a constraint with a type, got {shown(c)}")
    kind = c["type"]
    task_level = ("basePlacement", "allGoalsFulfilledInOrder", "allGoalsFulfilled")
    if goal_level and kind in task_level:
        raise TaskError(f"{where}.type", f"{shown(kind)} is a task-level constraint, not a goal's")
    if kind == "joint":
        _check_keys(c, {"type", "parts"}, where, {"parts"})
        parts = _list(c["parts"], f"{where}.parts")
        bad = [x for x in parts if x not in JOINT_PARTS]
        if bad:
            raise TaskError(f"{where}.parts", f"expected some of {list(JOINT_PARTS)}, got {shown(bad[0])}")
    elif kind == "basePlacement":
        _check_keys(c, {"type", "pose"}, where, {"pose"})
        _check_keys(c["pose"], POSE_KEYS, f"{where}.pose", {"nominal"})
    elif kind == "allGoalsFulfilledInOrder":
        _check_keys(c, {"type", "order"}, where, {"order"})
        c = {**c, "order": [_id(x, f"{where}.order") for x in _list(c["order"], f"{where}.order")]}
    elif kind in ENFORCED:
        _check_keys(c, {"type"}, where)
    else:
        raise TaskError(
            f"{where}.type",
            f"constraint type {shown(kind)} is not supported (moirs-gym takes basePlacement, "
            f"allGoalsFulfilledInOrder and {', '.join(ENFORCED)}, which its evaluation always enforces)",
        )
    return c


# -- goals ----------------------------------------------------------------------------------------
def _goal_tolerance(pose: dict, where: str, notes: list[str]) -> tuple[float, str, float | None]:
    """(position tolerance m, TSL mode, angle tolerance degrees or None) of a goal's ``goalPose``."""
    names = _list(pose.get("toleranceProjection", []), f"{where}.toleranceProjection")
    values = _list(pose.get("tolerance", []), f"{where}.tolerance")
    if len(names) != len(values):
        counts = (
            f"{len(values)} interval{'s' * (len(values) != 1)} for {len(names)} projection{'s' * (len(names) != 1)}"
        )
        raise TaskError(f"{where}.tolerance", f"{counts} in toleranceProjection")
    frames = pose.get("toleranceFrame", ["nominal"] * len(names))
    if not isinstance(frames, list) or len(frames) != len(names) or any(f not in ("nominal", "world") for f in frames):
        raise TaskError(f"{where}.toleranceFrame", f"expected 'nominal' or 'world' per projection, got {shown(frames)}")
    radius, inner, rotation = math.inf, [], {}
    for k, (name, value, frame) in enumerate(zip(names, values, frames, strict=True)):
        w = f"{where}.tolerance[{k}] ({shown(name)})"
        lo, hi = _interval(value, w)
        if name in ("r_sph", "r_cyl"):
            if lo > 0:
                raise TaskError(
                    w, f"a lower bound above 0 ({lo:g}) excludes the nominal position; moirs-gym cannot map it"
                )
            if hi <= 0:
                raise TaskError(w, f"the interval {[lo, hi]} is a position tolerance of 0; moirs-gym needs one > 0")
            radius = min(radius, hi)
            if name == "r_cyl":
                inner.append(name)
        elif name in ("x", "y", "z"):
            if not lo <= 0 <= hi:
                raise TaskError(w, f"the interval {[lo, hi]} excludes the nominal position; moirs-gym cannot map it")
            if lo == 0 or hi == 0:
                raise TaskError(w, f"the interval {[lo, hi]} has the nominal position on its edge: a ball about it "
                                   "inside has radius 0; moirs-gym needs one > 0")  # fmt: skip
            radius = min(radius, -lo, hi)
            inner.append(name)
        elif name in ("N_x", "N_y", "N_z", "Theta_R"):
            if frame != "nominal":
                raise TaskError(w, "a rotation tolerance in the world frame is not supported (only 'nominal')")
            if name in rotation:
                raise TaskError(w, f"{name} is given twice")
            rotation[name] = (lo, hi)
        else:
            raise TaskError(
                w,
                f"tolerance projection {shown(name)} is not supported (moirs-gym maps r_sph, r_cyl, x, y, z, "
                "Theta_R, and N_z with a free Theta_R)",
            )
    if radius == math.inf:
        raise TaskError(where, "no position tolerance (r_sph, r_cyl or x, y, z): a moirs-gym TSL needs one")
    if inner:
        notes.append(f"{where}: the {'/'.join(dict.fromkeys(inner))} tolerance is taken as the largest ball inside it, "
                     f"radius {radius:g} m (stricter)")  # fmt: skip
    for axis in ("N_x", "N_y"):
        if axis in rotation and not (rotation[axis][0] <= -1 and rotation[axis][1] >= 1):
            raise TaskError(
                where, f"a bounded {axis} tolerance is not supported (only N_z, for a free tool-axis rotation)"
            )
    lo_t, hi_t = rotation.get("Theta_R", (-math.pi, math.pi))
    if lo_t > 0:
        raise TaskError(where, f"a Theta_R lower bound above 0 ({lo_t:g}) excludes the nominal orientation")
    theta = max(hi_t, -lo_t)  # Timor accepts a rotation angle up to hi, or up to -lo with the axis flipped
    lo_z, hi_z = rotation.get("N_z", (-1.0, 1.0))
    if lo_z > -1:  # the rotation axis within acos(lo_z) of the tool's z axis
        if hi_z < 1 or lo_z <= 0 or theta < FREE_ANGLE:
            raise TaskError(
                where,
                f"N_z in {[lo_z, hi_z]} with Theta_R up to {theta:g} is not supported (moirs-gym maps N_z in [c, 1], "
                "0 < c, with a free Theta_R: a free rotation about the tool's z axis)",
            )
        tilt = 2.0 * math.acos(min(lo_z, 1.0))  # a rotation about such an axis tilts z by at most this
        mode, angle, given = "axis", _angle_deg(tilt), f"N_z in {[lo_z, hi_z]}"
    elif theta >= FREE_ANGLE:
        return radius, "position", None
    else:
        mode, angle, given = "pose", _angle_deg(theta), f"Theta_R in {[lo_t, hi_t]}"
    if angle == 0:  # else the task's check would name only 'goals', not this goal
        raise TaskError(where, f"{given} is a rotation tolerance of 0, which cannot be met; moirs-gym needs one > 0")
    return radius, mode, angle


def _goal(g: Any, i: int, notes: list[str]) -> tuple[str, str, dict, float, float | None]:
    """(goal ID, where, TSL mapping, position tolerance, angle tolerance) of one goal."""
    if not isinstance(g, dict):
        raise TaskError(f"goals[{i}]", f"expected a goal (a mapping), got {shown(g)}")
    gid = g.get("ID")
    where = f"goals[{i}]" + (f" (ID {shown(gid)})" if gid is not None else "")
    kind = g.get("type")
    if kind not in (*GOAL_TYPES, RETURN_TO, PAUSE):
        raise TaskError(
            f"{where}.type",
            f"goal type {shown(kind)} is not supported: moirs-gym maps 'reach' and 'at' goals to TSLs, and reads "
            "'returnTo' and 'pause'",
        )
    keys = {RETURN_TO: {"returnToGoal"}, PAUSE: {"duration"}}.get(kind, {"goalPose"})
    _check_keys(g, {"ID", "type", "constraints", *keys}, where, {"ID", *keys - {"returnToGoal"}})
    gid = _id(gid, f"{where}.ID")
    for j, c in enumerate(_list(g.get("constraints", []), f"{where}.constraints")):
        _constraint(c, f"{where}.constraints[{j}]", goal_level=True)
    if kind in (RETURN_TO, PAUSE):  # resolved by cobra_to_task, which knows the other goals
        return gid, where, {"type": kind, **{k: g[k] for k in keys if k in g}}, math.inf, None
    pose = _check_keys(g["goalPose"], POSE_KEYS, f"{where}.goalPose", {"nominal"})
    position, rpy = _pose(pose["nominal"], f"{where}.goalPose.nominal")
    radius, mode, angle = _goal_tolerance(pose, f"{where}.goalPose", notes)
    tsl = {"position": list(position), "rpy_deg": list(rpy), "mode": mode}
    return gid, where, tsl, radius, angle


def _visits(goals: list[tuple], notes: list[str]) -> list[tuple]:
    """The TSL goals of :func:`_goal`'s ``goals``, in order: a ``returnTo`` as its goal's TSL again (none
    named: the first, where moirs-gym's path starts), a ``pause`` left out (the path rests at every TSL)."""
    visits, tsl_of = [], {}
    for gid, where, tsl, radius, angle in goals:
        kind = tsl.get("type")
        if kind == PAUSE:
            duration = tsl["duration"]
            if isinstance(duration, bool) or not isinstance(duration, int | float) or not duration > 0:
                raise TaskError(f"{where}.duration", f"expected a number > 0, got {shown(duration)}")
            notes.append(f"{where}: a pause of {duration:g} s adds no TSL; the path rests at every TSL")
            continue
        if kind == RETURN_TO:
            target = tsl.get("returnToGoal")
            if target is None:
                if not visits:
                    raise TaskError(where, "a return to the start before any reach or at goal")
                notes.append(f"{where}: returns to the start of the motion, which is the first TSL in moirs-gym")
                target = visits[0][0]
            target = _id(target, f"{where}.returnToGoal")
            if target not in tsl_of:
                raise TaskError(
                    f"{where}.returnToGoal", f"names no earlier reach, at or returnTo goal: {shown(target)}"
                )
            visits.append((gid, where, *tsl_of[target]))
        else:
            visits.append((gid, where, tsl, radius, angle))
        tsl_of[gid] = visits[-1][2:]
    return visits


# -- obstacles ------------------------------------------------------------------------------------
def _stored_as(path: Path, task_id: str) -> bool:
    """Whether ``path`` is ``<package>/<ID>.json``, the way CoBRA stores a task (an ID may hold folders)."""
    parts, stem = Path(task_id).parts, path.absolute().with_suffix("").parts
    return bool(parts) and len(stem) > len(parts) and stem[-len(parts) :] == parts


def _package_dir(path: Path, task_id: str) -> Path:
    """The folder a task's mesh files are relative to: its package folder, else the file's own folder."""
    if _stored_as(path, task_id):
        return Path(*path.absolute().with_suffix("").parts[: -len(Path(task_id).parts)])
    return path.absolute().parent


def _geometry(g: Any, where: str, package: Path) -> dict:
    """One collision geometry as a moirs-gym obstacle mapping."""
    _check_keys(g, {"type", "pose", "parameters"}, where, {"type"})
    center, rpy = _pose(g["pose"], f"{where}.pose") if "pose" in g else ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    kind, params = g["type"], g.get("parameters", {})
    w = f"{where}.parameters"
    out = {"type": kind, "center": list(center), "rpy_deg": list(rpy)}
    if kind == "box":
        _check_keys(params, {"x", "y", "z"}, w, {"x", "y", "z"})
        out["size"] = [params[k] for k in "xyz"]
    elif kind == "sphere":
        _check_keys(params, {"r"}, w, {"r"})
        return {"type": kind, "center": list(center), "radius": params["r"]}
    elif kind == "cylinder":
        # Timor reads r or radius, and z or length, each on its own: {"r", "length"} is a cylinder too.
        names = ("radius" if "radius" in params else "r", "length" if "length" in params else "z")
        _check_keys(params, set(names), w, set(names))
        out["radius"], out["length"] = (params[k] for k in names)
    elif kind == MESH:
        _check_keys(params, {"file", "scale"}, w, {"file"})
        file = _text(params["file"], f"{w}.file").removeprefix("package://")
        out["file"] = file if os.path.isabs(file) else str(package / file)
        out["scale"] = params.get("scale", 1.0)
    else:
        raise TaskError(f"{where}.type", f"expected box, cylinder, sphere or mesh, got {shown(kind)}")
    return out


# -- import ---------------------------------------------------------------------------------------
def _tags(header: dict) -> tuple[list[str], dict[str, Any]]:
    """The header's own tags, and the values of its ``moirs-gym:`` tags."""
    own, values = [], {}
    for k, tag in enumerate(header.get("tags", [])):
        if not tag.startswith(TAG):
            own.append(tag)
            continue
        key, _, value = tag[len(TAG) :].partition("=")
        where = f"header.tags[{k}] ({shown(tag)})"
        if key not in TAG_FIELDS:
            raise TaskError(where, f"unknown moirs-gym tag (known: {', '.join(TAG_FIELDS)})")
        if key in values:
            raise TaskError(where, f"{key} is given twice")
        try:
            values[key] = json.loads(value)
        except json.JSONDecodeError:
            raise TaskError(where, f"expected {TAG}{key}=VALUE with a JSON value, got {shown(value)}") from None
    return own, values


def _description(task_id: str, tags: list[str]) -> str:
    """The description import gives a task: export knows it as its own and does not note it as lost."""
    return f"Imported from the CoBRA task {task_id}" + (f" ({', '.join(tags)})" if tags else "")


def cobra_to_task(doc: Any, path: str | Path) -> tuple[Task, list[str]]:
    """A moirs-gym task from a CoBRA task document read from ``path``, and notes on what was approximated.

    Raises:
        TaskError: naming the CoBRA element that cannot be mapped (an unsupported goal type,
            tolerance, constraint or geometry) or is malformed.
    """
    path, notes = Path(path), []
    _check_keys(doc, {"header", "frames", "obstacles", "objects", "constraints", "goals"}, "", {"header", "goals"})
    header = _header(doc["header"])
    if not ("ID" in header or "taskID" in header):
        raise TaskError("header.ID", "required field is missing")
    task_id = _id(header.get("ID", header.get("taskID")), "header.ID")
    gravity = header.get("gravity", list(GRAVITY))
    if not isinstance(gravity, list) or len(gravity) != 3 or not np.allclose(_floats(gravity), GRAVITY, atol=1e-6):
        raise TaskError("header.gravity", f"moirs-gym computes torques under {list(GRAVITY)}, got {shown(gravity)}")
    for key in ("frames", "objects"):
        if _list(doc.get(key, []), key):
            raise TaskError(key, f"CoBRA {key} are not supported (moirs-gym tasks have none)")
    own_tags, values = _tags(header)

    goals = _list(doc["goals"], "goals")
    if not goals:
        raise TaskError("goals", "no goals: a moirs-gym task needs at least one reach or at goal")
    every = [_goal(g, i, notes) for i, g in enumerate(goals)]
    ids = [gid for gid, *_ in every]
    if len(set(ids)) != len(ids):
        raise TaskError("goals", f"goal IDs repeat: {shown(ids)}")
    parsed = _visits(every, notes)
    if not parsed:
        raise TaskError("goals", "no reach or at goal: a moirs-gym task needs at least one TSL")
    if any(g.get("type") == "at" for g in goals):
        notes.append("'at' goals are TSLs like 'reach' goals: moirs-gym's evaluation is static")
    # CoBRA's names for our fields (the longest prefix wins); the obstacles are the collision geometries.
    origin = {"name": "header.taskName", "tolerance": "goals", "tsls": "goals", "obstacles": "obstacles[].collision"}
    origin |= {f"tsls[{i}]": where for i, (_, where, *_) in enumerate(parsed)}

    base = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    based = False
    for j, c in enumerate(_list(doc.get("constraints", []), "constraints")):
        where = f"constraints[{j}]"
        c = _constraint(c, where, goal_level=False)
        if c is None:
            continue
        if c["type"] == "basePlacement":
            if based:
                raise TaskError(where, "a second basePlacement constraint")
            based, origin["base"] = True, where
            base = _pose(c["pose"]["nominal"], f"{where}.pose.nominal")
            projections = _list(c["pose"].get("toleranceProjection", []), f"{where}.pose.toleranceProjection")
            projections = [_text(v, f"{where}.pose.toleranceProjection[{k}]") for k, v in enumerate(projections)]
            tolerances = _list(c["pose"].get("tolerance", []), f"{where}.pose.tolerance")
            if len(tolerances) != len(projections):
                raise TaskError(
                    f"{where}.pose.tolerance",
                    f"{len(tolerances)} intervals for {len(projections)} projections in toleranceProjection",
                )
            if any(max(map(abs, _interval(v, f"{where}.pose.tolerance[{k}]"))) > 0 for k, v in enumerate(tolerances)):
                notes.append(f"{where}: the base stands at the nominal pose; its tolerance ({', '.join(projections)}) "
                             "is not used (stricter)")  # fmt: skip
        elif c["type"] == "allGoalsFulfilledInOrder":
            order = c["order"]
            missing = [x for x in order if x not in ids]
            if missing:
                raise TaskError(f"{where}.order", f"names no goal: {shown(missing[0])}")
            if [x for x in ids if x in order] != order:
                raise TaskError(f"{where}.order", "differs from the goals' order; list the goals in that order")

    obstacles, package = [], _package_dir(path, task_id)
    for i, ob in enumerate(_list(doc.get("obstacles", []), "obstacles")):
        if not isinstance(ob, dict):
            raise TaskError(f"obstacles[{i}]", f"expected an obstacle (a mapping), got {shown(ob)}")
        where = f"obstacles[{i}]" + (f" (ID {shown(ob['ID'])})" if "ID" in ob else "")
        collision = _list(ob.get("collision"), f"{where}.collision")
        if not collision:
            raise TaskError(f"{where}.collision", "no collision geometry")
        for k, g in enumerate(collision):
            origin[f"obstacles[{len(obstacles)}]"] = f"{where}.collision[{k}]"
            obstacles.append(_geometry(g, f"{where}.collision[{k}]", package))

    radii = {r for *_, r, _ in parsed}
    angles = {a for *_, a in parsed if a is not None}
    if len(radii) > 1 or len(angles) > 1:
        notes.append("goals have different tolerances; a moirs-gym task has one, the tightest goal's, for every TSL")
    radius = min(radii)
    if radius > MAX_TOLERANCE_POSITION:
        notes.append(f"position tolerance {radius:g} m lowered to moirs-gym's limit of {MAX_TOLERANCE_POSITION:g} m")
        radius = MAX_TOLERANCE_POSITION
    if angles and "tolerance.angle_deg" in values:
        raise TaskError("header.tags", f"{TAG}tolerance.angle_deg is given, but goals set the angle tolerance")
    name = header.get("taskName") or task_id
    if not header.get("taskName") and not task_id.strip():  # else blamed on header.taskName, which it lacks
        raise TaskError(
            "header.ID", f"expected a non-empty ID when there is no taskName (the task's name), got {shown(task_id)}"
        )
    angle = min(angles) if angles else values.get("tolerance.angle_deg", TASK_DEFAULTS["tolerance_angle_deg"])
    kept = {k: v for k, v in header.items() if k not in ("tags", "taskName")} | {"tags": own_tags}
    d = {
        "name": name,
        "description": _description(task_id, own_tags),
        "base": {"position": list(base[0]), "rpy_deg": list(base[1])},
        "tolerance": {"position": radius, "angle_deg": angle},
        # CoBRA has no safety margin, floor or payload: a collision is contact, the cell is its obstacles.
        "safety_margin": values.get("safety_margin", 0.0),
        "payload_kg": values.get("payload_kg", 0.0),
        "floor": values.get("floor", False),
        "conventional_only": values.get("conventional_only", False),
        "tsls": [tsl for _, _, tsl, _, _ in parsed],
        "obstacles": obstacles,
        "extra": {"cobra": {"header": kept}},
    }
    for key in TAG_FIELDS[:4]:
        origin[key] = f"header.tags ({TAG}{key})"
    try:
        return task_from_dict(d), notes
    except TaskError as e:  # name the CoBRA element the bad value came from
        prefix = max(
            (k for k in origin if e.field == k or e.field.startswith((f"{k}.", f"{k}["))), key=len, default=None
        )
        if prefix is None:
            raise
        raise TaskError(origin[prefix], f"as moirs-gym {e.field}: {e.message}") from None


def _floats(values: list) -> list[float]:
    return [_number(x, "header.gravity", math.inf) for x in values]


def import_task(path: str | Path) -> tuple[Task, list[str]]:
    """Read a CoBRA task file as a moirs-gym task; also the notes on what was approximated."""
    return cobra_to_task(read_cobra(path), path)


# -- export ---------------------------------------------------------------------------------------
def _matrix(position: Sequence[float], rpy_deg: Sequence[float]) -> list[list[float]]:
    m = np.eye(4)
    m[:3, :3] = rpy_matrix(np.radians(rpy_deg))
    m[:3, 3] = position
    return [[float(x) for x in row] for row in m]


def _cobra_geometry(o: Obstacle, package: Path) -> dict:
    pose = _matrix(o.center, o.rpy_deg)
    if o.type == "box":
        params = dict(zip("xyz", o.size, strict=True))
    elif o.type == "sphere":
        params = {"r": o.radius}
    elif o.type == "cylinder":
        params = {"r": o.radius, "z": o.length}
    else:
        scale = o.scale[0] if len(set(o.scale)) == 1 else list(o.scale)
        params = {"file": os.path.relpath(o.file, package), "scale": scale}
    return {"type": o.type, "parameters": params, "pose": pose}


def _tolerance(task: Task, mode: str) -> dict:
    """A TSL's tolerance as projections: r_sph, with Theta_R (pose) or N_z and a free Theta_R (axis)."""
    out = {"toleranceProjection": ["r_sph"], "tolerance": [[0.0, task.tolerance_position]]}
    angle = math.radians(task.tolerance_angle_deg)
    if mode == "pose":
        out["toleranceProjection"].append("Theta_R")
        out["tolerance"].append([-angle, angle])
    elif mode == "axis":  # rotations about an axis within angle/2 of z tilt z by at most angle
        out["toleranceProjection"] += ["N_z", "Theta_R"]
        out["tolerance"] += [[math.cos(angle / 2), 1.0], [-math.pi, math.pi]]
    return out


def task_to_cobra(task: Task, out: str | Path) -> tuple[dict, list[str]]:
    """The CoBRA task document of a moirs-gym task to be written at ``out``, and notes on the mapping.

    The task ID is the file's name without ``.json`` (Timor loads a task only from ``<ID>.json``),
    unless the task came from a CoBRA file whose ID the path already ends in. Mesh files are written
    relative to the task's package folder (the file's folder, or above it for an ID with folders).
    """
    out = Path(out).absolute()
    notes: list[str] = []
    cobra = task.extra.get("cobra", {}) if isinstance(task.extra.get("cobra"), dict) else {}
    old = cobra.get("header", {}) if isinstance(cobra.get("header"), dict) else {}
    old_id = str(old.get("ID", old.get("taskID", "")))
    task_id = old_id if old_id and _stored_as(out, old_id) else out.stem
    package = _package_dir(out, task_id)
    goals_oriented = any(t.mode != "position" for t in task.tsls)
    tags = [t for t in old.get("tags", []) if isinstance(t, str) and not t.startswith(TAG)]
    described = task.description != (_description(old_id, tags) if old else "")  # import's own says nothing new
    settings = {
        "safety_margin": task.safety_margin,
        "payload_kg": task.payload_kg,
        "floor": task.floor,
        "conventional_only": task.conventional_only,
    }
    if not goals_oriented:
        settings["tolerance.angle_deg"] = task.tolerance_angle_deg
    tags += [f"{TAG}{k}={json.dumps(v)}" for k, v in settings.items()]
    header = {
        "ID": task_id,
        "version": old.get("version", VERSION),
        "taskName": task.name,
        "author": old.get("author", ["moirs-gym"]),
        "affiliation": old.get("affiliation", [""]),
        # The schema wants at least one address (minItems 1, format email): [] and [""] are invalid.
        "email": old.get("email", [MAINTAINER_EMAIL]),
        "tags": tags,
        "date": old.get("date", datetime.date.today().isoformat()),
        "timeStepSize": old.get("timeStepSize", 0.01),
        "gravity": list(GRAVITY),
    }
    ids = [str(i + 1) for i in range(len(task.tsls))]
    # A TSL visited again is a return to its first visit's joint state, as moirs-gym evaluates it.
    first_visit = {i: group[0] for group in task.repeats() for i in group[1:]}
    goals = [
        {"ID": gid, "type": RETURN_TO, "returnToGoal": ids[first_visit[i]]}
        if i in first_visit
        else {
            "ID": gid,
            "type": "reach",
            "goalPose": {"nominal": _matrix(t.position, t.rpy_deg), **_tolerance(task, t.mode)},
        }
        for i, (gid, t) in enumerate(zip(ids, task.tsls, strict=True))
    ]
    constraints = [
        {
            "type": "basePlacement",
            "pose": {
                "nominal": _matrix(task.base_position, task.base_rpy_deg),
                "toleranceProjection": ["r_sph", "Theta_R"],
                "tolerance": [[0.0, 0.0], [0.0, 0.0]],
            },
        },
        {"type": "joint", "parts": ["q", "dq", "tau"]},
        {"type": "collisionFree"},
        {"type": "selfCollisionFree"},
        {"type": "allGoalsFulfilled"},
        {"type": "allGoalsFulfilledInOrder", "order": ids},
    ]
    obstacles = [
        {"ID": str(i + 1), "name": f"{o.type} {i + 1}", "collision": [_cobra_geometry(o, package)]}
        for i, o in enumerate(task.obstacles)
    ]
    if any(t.mode == "axis" for t in task.tsls):
        notes.append(
            "axis TSLs are written as CoBRA's free rotation about the tool axis (N_z in [cos(angle/2), 1], "
            "free Theta_R): a CoBRA solver meets them more strictly than moirs-gym does"
        )
    own_extra = sorted(k for k in task.extra if k != "cobra")
    if described or own_extra:
        dropped = ["description"] * described + [f"extra.{k}" for k in own_extra]
        them = "them" if len(dropped) > 1 else "it"
        notes.append(f"{', '.join(dropped)}: not written, as CoBRA has no place for {them}")
    uneven = [i for i, o in enumerate(task.obstacles) if o.type == "mesh" and len(set(o.scale)) > 1]
    if uneven:
        notes.append(
            f"obstacle{'s' * (len(uneven) != 1)} {', '.join(f'[{i}]' for i in uneven)}: a mesh scaled unevenly "
            "is written with a list of 3 factors, which moirs-gym reads back but Timor's schema (one number) "
            "does not allow"
        )
    if task.safety_margin > 0 or task.floor or task.payload_kg > 0 or task.conventional_only:
        notes.append(
            "CoBRA has no safety margin, floor, payload or conventional-only flag: they are kept in "
            f"'{TAG}' header tags, which CoBRA solvers ignore"
        )
    doc = {"header": header, "constraints": constraints, "obstacles": obstacles, "goals": goals}
    return doc, notes


def _dumps(v: Any, pad: str) -> str:
    inner = pad + "  "
    if isinstance(v, dict) and v:
        items = [f"{inner}{json_text(k)}: {_dumps(x, inner)}" for k, x in v.items()]
        return "{\n" + ",\n".join(items) + f"\n{pad}}}"
    numbers = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v) if isinstance(v, list) else False
    if isinstance(v, list) and v and not numbers:
        return "[\n" + ",\n".join(inner + _dumps(x, inner) for x in v) + f"\n{pad}]"
    return json_text(v)


def cobra_json(doc: dict) -> str:
    """The document as indented JSON, each list of numbers (a matrix row, an interval) on one line."""
    return _dumps(doc, "") + "\n"
