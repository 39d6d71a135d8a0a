"""Triangle meshes of ``type: mesh`` obstacles: read with trimesh, validated, cached by content.

A task keeps each mesh's file path and the SHA-256 of its bytes (the task key hashes the content, not
the path). The triangles are read once per process and cached by that digest; a worker process that
receives the task re-reads the file and checks that it still holds the same bytes.
"""

from __future__ import annotations

import hashlib
import io
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from moirs_gym.geometry import import_trimesh
from moirs_gym.limits import shown
from moirs_gym.task import TaskError

MESH_FORMATS = {".stl": "stl", ".obj": "obj", ".ply": "ply"}  # file suffix -> trimesh file type
MAX_MESH_BYTES = 16 << 20  # 16 MiB: a binary STL of the triangle cap below is 5 MB, an ASCII one ~25 MB
# PyBullet refuses a concave mesh of more than 524,288 indices (~174,000 triangles); its triangles
# are copied into every process that evaluates the task.
MAX_MESH_TRIANGLES = 100_000
_MAX_CACHED_TRIANGLES = 2_000_000


@dataclass(frozen=True, eq=False)
class Mesh:
    """A mesh as read from its file: unscaled, in the file's own frame."""

    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int32, indices into vertices
    sha256: str

    @property
    def bounds(self) -> np.ndarray:
        """Lower and upper corners of the vertices, shape (2, 3)."""
        return np.array([self.vertices.min(axis=0), self.vertices.max(axis=0)])


_CACHE: dict[str, Mesh] = {}
_CLOSED: dict[str, bool] = {}  # by digest: is_closed


def _remember(mesh: Mesh) -> Mesh:
    while _CACHE and sum(len(m.faces) for m in _CACHE.values()) + len(mesh.faces) > _MAX_CACHED_TRIANGLES:
        del _CACHE[next(iter(_CACHE))]  # the oldest
    _CACHE[mesh.sha256] = mesh
    return mesh


def read_mesh(path: str | Path, where: str) -> Mesh:
    """Read and validate a mesh file (STL, OBJ or PLY, at most :data:`MAX_MESH_BYTES`).

    Errors are :class:`~moirs_gym.task.TaskError` naming ``where`` (the obstacle's ``file`` field).
    Only the file's own bytes are parsed: an OBJ's material library is never opened.
    """
    p = Path(path)
    fmt = MESH_FORMATS.get(p.suffix.lower())
    if fmt is None:
        raise TaskError(where, f"{shown(str(p))}: expected a mesh file ending in {', '.join(MESH_FORMATS)}")
    if not p.is_file():
        raise TaskError(where, f"{'not a regular file' if p.exists() else 'no such mesh file'}: {shown(str(p))}")
    try:
        with open(p, "rb") as f:
            data = f.read(MAX_MESH_BYTES + 1)
    except OSError as e:
        raise TaskError(where, f"cannot read {shown(str(p))}: {e.strerror}") from None
    if len(data) > MAX_MESH_BYTES:
        raise TaskError(where, f"{shown(str(p))} is larger than the mesh-file limit of {MAX_MESH_BYTES} bytes")
    digest = hashlib.sha256(data).hexdigest()
    if digest in _CACHE:
        return _CACHE[digest]
    trimesh = import_trimesh()
    # Unprocessed first: processing drops the triangles of a NaN vertex (then "no triangles" misleads) and
    # warns of huge ones on stderr; the file's own numbers are checked, then it is processed.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        try:
            loaded = trimesh.load(io.BytesIO(data), file_type=fmt, force="mesh", process=False)
        except Exception as e:  # noqa: BLE001 - third-party parsers raise anything on a malformed file
            unreadable = f"{shown(str(p))} is not a readable {fmt.upper()} mesh ({type(e).__name__})"
            raise TaskError(where, unreadable) from None
        vertices = np.asarray(getattr(loaded, "vertices", ()), dtype=float).reshape(-1, 3)
        faces = np.asarray(getattr(loaded, "faces", ()), dtype=np.int64).reshape(-1, 3)
        if not np.isfinite(vertices).all():
            raise TaskError(where, f"{shown(str(p))} has non-finite vertex coordinates")
        if len(faces) and not ((faces >= 0) & (faces < len(vertices))).all():
            raise TaskError(where, f"{shown(str(p))} has triangles naming vertices it does not have")
        processed = trimesh.Trimesh(vertices=vertices, faces=faces, process=True) if len(faces) else None
    if processed is not None:
        vertices, faces = np.asarray(processed.vertices, dtype=float), np.asarray(processed.faces, dtype=np.int64)
    if len(faces) == 0:
        raise TaskError(where, f"{shown(str(p))} holds no triangles (an empty or unreadable {fmt.upper()} file)")
    if len(faces) > MAX_MESH_TRIANGLES:
        raise TaskError(where, f"{shown(str(p))} has {len(faces)} triangles; a mesh has at most {MAX_MESH_TRIANGLES}")
    return _remember(Mesh(vertices=vertices, faces=faces.astype(np.int32), sha256=digest))


def is_closed(mesh: Mesh) -> bool:
    """Whether every edge of the mesh is shared by exactly two triangles (a watertight surface)."""
    if mesh.sha256 not in _CLOSED:
        edges = np.sort(mesh.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        _CLOSED[mesh.sha256] = bool((np.unique(edges, axis=0, return_counts=True)[1] == 2).all())
    return _CLOSED[mesh.sha256]


def winding_number(mesh: Mesh, point: np.ndarray) -> float:
    """The generalised winding number of ``mesh`` around ``point`` (mesh frame): ±1 inside a closed mesh,
    0 outside (Jacobson et al. 2013, the sum of the triangles' solid angles).

    By hand: trimesh's ``contains`` needs rtree, which is not a dependency here.
    """
    t = mesh.vertices[mesh.faces] - np.asarray(point, dtype=float)  # (F, 3 corners, 3)
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    la, lb, lc = (np.linalg.norm(v, axis=1) for v in (a, b, c))
    det = np.einsum("ij,ij->i", a, np.cross(b, c))
    dot = la * lb * lc + np.einsum("ij,ij->i", a, b) * lc + np.einsum("ij,ij->i", b, c) * la
    dot += np.einsum("ij,ij->i", c, a) * lb
    return float(np.arctan2(det, dot).sum() / (2 * np.pi))


def surface_distance(mesh: Mesh, point: np.ndarray, scale: np.ndarray, within: float) -> float:
    """The distance from ``point`` (mesh frame, scaled) to the scaled mesh's nearest triangle, or ``within``
    when no triangle is nearer than that (only triangles whose bounding box is that near are measured)."""
    triangles = mesh.vertices[mesh.faces] * scale  # (F, 3 corners, 3)
    point = np.asarray(point, dtype=float)
    near = np.all((triangles.min(axis=1) - within <= point) & (point <= triangles.max(axis=1) + within), axis=1)
    if not near.any():
        return within
    trimesh = import_trimesh()
    closest = trimesh.triangles.closest_point(triangles[near], np.broadcast_to(point, (int(near.sum()), 3)))
    return min(float(np.linalg.norm(closest - point, axis=1).min()), within)


def mesh_of(file: str, sha256: str, where: str = "obstacles[].file") -> Mesh:
    """The mesh a loaded task names, from this process's cache or its file (which must still hold it);
    ``where``: the field its errors name."""
    mesh = _CACHE.get(sha256) or read_mesh(file, where)
    if mesh.sha256 != sha256:
        raise TaskError(where, f"{shown(file)} changed since the task was loaded; load the task again")
    return mesh
