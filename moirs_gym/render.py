"""Headless pictures of a robot in its work-cell (PyBullet DIRECT + TinyRenderer, no display needed).

The arm is drawn at one or several joint configurations (overlaid), with the task's obstacles as
coloured primitives and a floor. The TSLs are marked over the picture, so that an arm reaching into
them cannot hide them: a numbered disc for each TSL's position (a small sphere marks it in the
scene too), plus an arrow along the tool z direction an axis TSL asks for, or the three axes of a
pose TSL. The camera frames the arm and the TSLs, not the whole cell (a farm's shelves would shrink
the arm to a few pixels), from the direction where the obstacles block the fewest sight lines to the
arm; an optional title names what is shown.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import math
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from moirs_gym.bullet import BulletClient, capture_c_output
from moirs_gym.bullet import pybullet as p
from moirs_gym.design import Design
from moirs_gym.errors import InputError
from moirs_gym.files import scratch_dir, write_atomic
from moirs_gym.kinematics import Chain, rpy_matrix
from moirs_gym.limits import MAX_IMAGE_SIZE
from moirs_gym.task import MESH, Obstacle, Task, as_task
from moirs_gym.urdf import as_chain, matrix_to_rpy, write_urdf

if TYPE_CHECKING:
    from PIL import ImageDraw, ImageFont

DEFAULT_CAMERA = {"azimuth": -50.0, "elevation": 35.0, "fov": 40.0}  # degrees
_OBSTACLE_RGBA = [0.55, 0.62, 0.70, 1.0]
_FLOOR_RGBA = [0.93, 0.93, 0.90, 1.0]
_TSL_RGBA = [0.85, 0.10, 0.15, 1.0]
_TSL_RADIUS = 0.02  # metres: visible at cell scale without hiding the tool
_ARROW_LENGTH = 0.15  # metres: a TSL's direction arrow, drawn over the picture
_AXIS_RGB = ((230, 30, 30), (20, 170, 40), (0, 120, 255))  # x, y, z arrows of a TSL
_MARKER_RGB = (200, 20, 30)
_MARGIN = 1.2  # room around the framed content
_SKY_TOP, _SKY_BOTTOM = (0.78, 0.85, 0.95), (0.98, 0.98, 1.0)  # background gradient, top to bottom
# Camera directions tried when none is given, in order of preference: round the robot-side azimuth at
# the default elevation, then higher up, towards a view from above (which sees past walls and boxes).
_AZIMUTH_OFFSETS = (0.0, 45.0, -45.0, 90.0, -90.0, 135.0, -135.0, 180.0)  # degrees
_ELEVATIONS = (DEFAULT_CAMERA["elevation"], 60.0, 80.0)  # degrees
_OBSTACLE_GROUP = 1 << 6  # collision filter group of the obstacles alone (no default group uses the bit)


def _quaternion(client: BulletClient, rotation: np.ndarray) -> Sequence[float]:
    """PyBullet's quaternion of a rotation matrix, through the client's own Euler conversion."""
    return client.getQuaternionFromEuler(matrix_to_rpy(rotation))


def _obstacle_shapes(client: BulletClient, o: Obstacle) -> tuple[int, int]:
    """The obstacle's visual shape (drawn) and collision shape (what the camera's sight lines test)."""
    if o.type == MESH:
        from moirs_gym.meshes import mesh_of

        mesh = mesh_of(o.file, o.sha256)
        vertices = (mesh.vertices * np.asarray(o.scale)).tolist()
        # Both windings: TinyRenderer culls one side, and a cell's mesh is often an open surface.
        faces = np.concatenate([mesh.faces, mesh.faces[:, ::-1]])
        visual = client.createVisualShape(
            p.GEOM_MESH, vertices=vertices, indices=faces.ravel().tolist(), rgbaColor=_OBSTACLE_RGBA
        )
        # The triangles themselves: PyBullet would otherwise test rays against the mesh's convex hull.
        collision = client.createCollisionShape(
            p.GEOM_MESH, vertices=vertices, indices=mesh.faces.ravel().tolist(), flags=p.GEOM_FORCE_CONCAVE_TRIMESH
        )
        return visual, collision
    kind = {"box": p.GEOM_BOX, "sphere": p.GEOM_SPHERE, "cylinder": p.GEOM_CYLINDER}[o.type]
    size = {"halfExtents": [s / 2 for s in o.size]} if o.type == "box" else {"radius": o.radius}
    # A cylinder's length is "length" to createVisualShape and "height" to createCollisionShape.
    length, height = ({"length": o.length}, {"height": o.length}) if o.type == "cylinder" else ({}, {})
    visual = client.createVisualShape(kind, **size, **length, rgbaColor=_OBSTACLE_RGBA)
    return visual, client.createCollisionShape(kind, **size, **height)


def _obstacle_radius(o: Obstacle) -> float:
    """Radius of a sphere about the centre that bounds the obstacle (for framing)."""
    if o.type == MESH:  # the centre is the mesh's origin: its farthest bounding-box corner
        return float(np.linalg.norm(np.abs(np.asarray(o.mesh_bounds)).max(axis=0)))
    if o.type == "box":
        return 0.5 * math.dist((0, 0, 0), o.size)
    if o.type == "sphere":
        return o.radius
    return math.hypot(o.radius, o.length / 2)


def _static_body(
    client: BulletClient, shape: int, position: Sequence[float], rotation: np.ndarray | None = None, collision: int = -1
) -> int:
    """A static body, drawn by its visual ``shape``; a ``collision`` shape only for the camera's sight lines."""
    orientation = (0, 0, 0, 1) if rotation is None else _quaternion(client, rotation)
    return client.createMultiBody(
        baseMass=0,
        baseCollisionShapeIndex=collision,
        baseVisualShapeIndex=shape,
        basePosition=list(position),
        baseOrientation=orientation,
    )


def _add_tsl(client: BulletClient, position: np.ndarray) -> None:
    """A small sphere marking a TSL's position in the scene (visual only)."""
    _static_body(client, client.createVisualShape(p.GEOM_SPHERE, radius=_TSL_RADIUS, rgbaColor=_TSL_RGBA), position)


def _projector(
    view: Sequence[float], projection: Sequence[float], width: int, height: int
) -> Callable[[np.ndarray], np.ndarray]:
    """World points (N x 3) to pixel coordinates (N x 2) through PyBullet's (column-major) camera matrices."""
    m = np.asarray(projection, dtype=float).reshape(4, 4).T @ np.asarray(view, dtype=float).reshape(4, 4).T

    def project(x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(np.asarray(x, dtype=float))
        clip = np.hstack([x, np.ones((len(x), 1))]) @ m.T
        ndc = clip[:, :2] / np.maximum(clip[:, 3:4], 1e-9)
        return np.stack([(ndc[:, 0] + 1) / 2 * width, (1 - ndc[:, 1]) / 2 * height], axis=-1)

    return project


@functools.lru_cache(maxsize=8)
def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    """DejaVu Sans, which matplotlib ships: Pillow's own font has no Greek (δ in a verdict drew as a box)."""
    import matplotlib
    from PIL import ImageFont

    try:
        return ImageFont.truetype(str(Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"), size)
    except OSError:
        return ImageFont.load_default(size=size)


def _arrow(
    draw: ImageDraw.ImageDraw, start: np.ndarray, end: np.ndarray, color: tuple[int, int, int], width: int
) -> None:
    """A 2-D arrow from ``start`` to ``end`` (pixels) with a filled head, outlined in white (readable on
    the arm and on the cell alike)."""
    d = end - start
    length = float(np.hypot(*d))
    if length < 1.0:
        return
    u, n = d / length, np.array([-d[1], d[0]]) / length
    head = min(4.0 * width + 4.0, 0.5 * length)
    base = end - u * head
    tip = [tuple(end), tuple(base + n * head * 0.5), tuple(base - n * head * 0.5)]
    draw.line([tuple(start), tuple(base)], fill=(255, 255, 255), width=width + 4)
    draw.polygon(tip, fill=color, outline=(255, 255, 255), width=2)
    draw.line([tuple(start), tuple(base)], fill=color, width=width)


def _draw_markers(img: np.ndarray, task: Task, project: Callable[[np.ndarray], np.ndarray], scale: int) -> np.ndarray:
    """The TSLs over the rendered picture: numbered discs, and the direction arrows of axis and pose TSLs."""
    from PIL import Image, ImageDraw

    out = Image.fromarray(img)
    draw = ImageDraw.Draw(out)
    font = _font(max(10, scale // 40))
    r = max(6, scale // 60)
    for k, t in enumerate(task.tsls):
        position = np.asarray(t.position, dtype=float)
        p0 = project(position)[0]
        for axis in {"position": (), "axis": (2,), "pose": (0, 1, 2)}[t.mode]:
            tip = project(position + t.rotation()[:, axis] * _ARROW_LENGTH)[0]
            _arrow(draw, p0, tip, _AXIS_RGB[axis], max(2, r // 3))
        # A sphere's disc: red, outlined in white.
        draw.ellipse([p0[0] - r, p0[1] - r, p0[0] + r, p0[1] + r], fill=_MARKER_RGB, outline=(255, 255, 255), width=2)
        label = f"TSL {k + 1}"
        x, y = p0[0] + r + 3, p0[1] - r - font.size
        box = draw.textbbox((x, y), label, font=font)
        draw.rectangle([box[0] - 2, box[1] - 1, box[2] + 2, box[3] + 1], fill=(255, 255, 255))
        draw.text((x, y), label, fill=_MARKER_RGB, font=font)
    return np.asarray(out)


def _title_sizes(width: int) -> tuple[int, int]:
    size = max(11, min(20, width // 45))
    return size, max(9, size * 3 // 4)


def _band_height(width: int, legend: str) -> int:
    """Pixels of the title band of a picture ``width`` wide: the title, and the legend line if any."""
    size, small = _title_sizes(width)
    return size + small + 16 if legend else size + 10


def _draw_title(img: np.ndarray, title: str, legend: str) -> np.ndarray:
    """``title`` (and the smaller ``legend`` line) on the white band across the top of the picture."""
    from PIL import Image, ImageDraw

    out = Image.fromarray(img)
    draw = ImageDraw.Draw(out)
    size, small = _title_sizes(out.size[0])
    for text, y, pt, color in ((title, 4, size, (20, 20, 20)), (legend, size + 9, small, (90, 90, 90))):
        font = _font(pt)
        while pt > 6 and draw.textlength(text, font=font) > out.size[0] - 16:  # a long line: smaller, not cut
            pt -= 1
            font = _font(pt)
        draw.text((8, y), text, fill=color, font=font)
    return np.asarray(out)


def marker_legend(task: Task) -> str:
    """What the TSL markers of ``task`` mean, in one line (for a picture's title band)."""
    modes = {t.mode for t in task.tsls}
    parts = ["red disc: a TSL (tool position)"]
    if "axis" in modes:
        parts.append("blue arrow: the tool z direction it asks for")
    if "pose" in modes:
        parts.append("red/green/blue arrows: the tool x/y/z axes it asks for")
    return "; ".join(parts)


def _camera_matrices(points: np.ndarray, width: int, height: int, camera: dict) -> tuple[list, list, np.ndarray]:
    """View and projection matrices that frame ``points`` (N x 3) from the camera's direction, and the eye."""
    az, el = math.radians(camera["azimuth"]), math.radians(camera["elevation"])
    fov_v = math.radians(camera["fov"])
    aspect = width / height
    lo, hi = points.min(axis=0), points.max(axis=0)
    target = np.asarray(camera.get("target", (lo + hi) / 2), dtype=float)
    back = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])  # target -> eye
    forward = -back
    right = np.cross(forward, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    tan_v = math.tan(fov_v / 2)
    tan_h = tan_v * aspect

    def fit(target: np.ndarray) -> float:
        # The smallest distance at which every point lies inside both half-angles of the view.
        rel = points - target
        lateral = np.maximum(np.abs(rel @ right) / tan_h, np.abs(rel @ up) / tan_v)
        return max(float((lateral * _MARGIN - rel @ forward).max()), 0.1)

    distance = camera.get("distance")
    if "target" not in camera:
        # Centre the content's projection, not its 3-D box (perspective makes the two differ).
        for _ in range(3):
            d = fit(target) if distance is None else float(distance)
            rel = points - target
            depth = np.maximum(d + rel @ forward, 1e-6)
            u, v = (rel @ right) / depth, (rel @ up) / depth
            target = target + d * (right * (u.max() + u.min()) / 2 + up * (v.max() + v.min()) / 2)
    distance = fit(target) if distance is None else float(distance)
    eye = target + back * distance
    extent = float(np.linalg.norm(hi - lo)) + distance
    view = p.computeViewMatrix(eye.tolist(), target.tolist(), up.tolist())
    projection = p.computeProjectionMatrixFOV(math.degrees(fov_v), aspect, 0.01, 2.0 * extent)
    return view, projection, eye


def _auto_azimuth(task: Task | None, base: np.ndarray) -> float:
    """A camera azimuth (degrees) on the robot's side of the cell, looking past the robot into it.

    From the default view a cell standing beyond the robot (a vertical farm) would hide the arm.
    """
    if task is None or not task.obstacles:
        return DEFAULT_CAMERA["azimuth"]
    away = base[:2, 3] - np.mean([o.center for o in task.obstacles], axis=0)[:2]
    if np.linalg.norm(away) < 0.1:
        return DEFAULT_CAMERA["azimuth"]
    return math.degrees(math.atan2(away[1], away[0])) + 35.0


_PATH_RGB = (230, 60, 20)  # a tool path: orange-red, distinct from the grey cell and the blue arm


@dataclasses.dataclass
class _Scene:
    """A robot in its cell, built in a PyBullet client."""

    robots: list[int]  # a body per configuration
    obstacles: list[int]
    framed: np.ndarray  # N x 3: what the camera frames (the arm, the TSLs and their arrows, the path)
    sights: np.ndarray  # M x 3: what the camera should see past the obstacles (link box centres, the TSLs)


def _build_scene(
    client: BulletClient,
    chain: Chain,
    task: Task | None,
    qs: list[np.ndarray],
    path: np.ndarray | None,
    frame_cell: bool,
) -> _Scene:
    """The arm at each of ``qs``, the task's obstacles, TSLs and its floor (if it has one), in ``client``."""
    # URDFs are cached by file name; the name below is unique, and caching is off besides.
    client.setPhysicsEngineParameter(enableFileCaching=0)
    base = np.eye(4) if task is None else task.base_matrix()
    framed, robots, sights = [base[:3, 3]], [], []
    with scratch_dir("moirs_render_") as tmp:
        urdf = write_urdf(chain, tmp, filename=f"robot_{uuid.uuid4().hex}.urdf")
        for q in qs:
            body = client.loadURDF(
                str(urdf), base[:3, 3].tolist(), _quaternion(client, base[:3, :3]), useFixedBase=True
            )
            robots.append(body)
            revolute = [j for j in range(client.getNumJoints(body)) if client.getJointInfo(body, j)[2] != p.JOINT_FIXED]
            for j, angle in zip(revolute, q, strict=True):
                client.resetJointState(body, j, float(angle))
            for link in range(-1, client.getNumJoints(body)):
                box = client.getAABB(body, link)
                framed.extend(box)
                sights.append(np.mean(box, axis=0))
    obstacles, cell = [], []  # the rest of the cell: under the floor, not framed
    for o in task.obstacles if task else ():
        visual, collision = _obstacle_shapes(client, o)
        body = _static_body(client, visual, o.center, rpy_matrix(np.radians(o.rpy_deg)), collision)
        # A mask of all groups: a ray tests it against the ray's own group too.
        client.setCollisionFilterGroupMask(body, -1, _OBSTACLE_GROUP, -1)
        obstacles.append(body)
        cell.extend(np.asarray(o.center) + s * _obstacle_radius(o) for s in (-1.0, 1.0))
    for t in task.tsls if task else ():
        position = np.asarray(t.position, dtype=float)
        _add_tsl(client, position)
        framed.append(position)
        sights.append(position)
        axes = {"position": (), "axis": (2,), "pose": (0, 1, 2)}[t.mode]
        framed.extend(position + t.rotation()[:, k] * _ARROW_LENGTH for k in axes)
    if path is not None:
        framed.extend(np.asarray(path, dtype=float).reshape(-1, 3))
    framed = np.asarray(framed + (cell if frame_cell else []), dtype=float)
    # The floor spans everything with a border; it is not framed (it would only shrink the arm). A cell
    # without one (floor: false, every CoBRA import) has none drawn: the arm may reach below z = 0 there.
    if task is None or task.floor:
        every = np.concatenate([framed, np.asarray(cell, dtype=float).reshape(-1, 3)])
        lo, hi = every.min(axis=0), every.max(axis=0)
        half = np.maximum((hi - lo)[:2] / 2 + 0.15, 0.2)
        floor = client.createVisualShape(p.GEOM_BOX, halfExtents=[*half, 0.002], rgbaColor=_FLOOR_RGBA)
        _static_body(client, floor, [*((lo + hi)[:2] / 2), -0.002])
    return _Scene(robots, obstacles, framed, np.asarray(sights, dtype=float))


def _view_camera(client: BulletClient, scene: _Scene, width: int, height: int, camera: dict) -> dict:
    """``camera`` (a complete one), turned to the candidate direction whose sight lines from the eye to
    ``scene.sights`` cross the fewest obstacles; the first such in order of preference (deterministic).

    A wall or box between the default eye and the arm would fill the picture instead of the arm.
    """
    fewest, best = None, camera
    sights = scene.sights.tolist()
    for elevation in _ELEVATIONS:
        for offset in _AZIMUTH_OFFSETS:
            candidate = {**camera, "azimuth": camera["azimuth"] + offset, "elevation": elevation}
            eye = _camera_matrices(scene.framed, width, height, candidate)[2]
            eyes = [eye.tolist()] * len(sights)
            # Both ways: Bullet misses a shape that a ray starts inside (an eye inside a box, say).
            hits = [
                client.rayTestBatch(start, end, collisionFilterMask=_OBSTACLE_GROUP)
                for start, end in ((eyes, sights), (sights, eyes))
            ]
            blocked = sum(a[0] >= 0 or b[0] >= 0 for a, b in zip(*hits, strict=True))
            if blocked == 0:
                return candidate
            if fewest is None or blocked < fewest:
                fewest, best = blocked, candidate
    return best


def render_scene(
    chain: Chain | Design | str,
    task: Task | str | Path | None = None,
    qs: Sequence[Sequence[float]] | None = None,
    width: int = 640,
    height: int = 480,
    camera: dict | None = None,
    title: str | None = None,
    path: np.ndarray | None = None,
    frame_cell: bool = False,
) -> np.ndarray:
    """Render the robot (at each configuration in ``qs``, overlaid; default the zero pose) in the task's cell.

    Args:
        chain: the robot, as a chain, a design or a composition string.
        task: obstacles, TSLs (marked over the picture) and base pose to draw (a Task, a task file or a
            case name); None draws the robot on a floor only.
        qs: joint configurations (radians), one arm drawn per configuration.
        width, height: image size in pixels.
        camera: overrides of ``DEFAULT_CAMERA`` (``azimuth``, ``elevation``, ``fov`` in degrees) and
            optionally ``target`` (xyz) and ``distance`` (metres); by default it frames the arm, the
            TSLs and ``path``, from the robot's side of the cell, turned (round the arm and up towards
            a view from above) where obstacles would hide the arm or the TSLs. A given ``azimuth`` or
            ``elevation`` fixes the direction.
        title: a line drawn on a white band across the top (with what the TSL markers mean below it);
            the scene is rendered below the band, so nothing of it is hidden.
        path: tool positions (N x 3) drawn as a polyline over the scene (a verified path).
        frame_cell: frame every obstacle too (the whole cell), not only the arm, the TSLs and the path.

    Returns:
        The image, uint8 of shape (height, width, 3).
    """
    if not (0 < width <= MAX_IMAGE_SIZE and 0 < height <= MAX_IMAGE_SIZE):
        raise InputError(f"image size must be 1..{MAX_IMAGE_SIZE} pixels a side, got {width} x {height}")
    task = None if task is None else as_task(task)  # a case name or a file too, as evaluate takes
    if isinstance(chain, str):  # and a composition read by the cell's rules, as evaluate reads it
        chain = Design.parse(chain, conventional_only=task is not None and task.conventional_only)
    chain = as_chain(chain)
    qs = [np.zeros(chain.dof)] if qs is None or len(qs) == 0 else [np.asarray(q, dtype=float) for q in qs]
    for q in qs:
        if q.shape != (chain.dof,) or not np.isfinite(q).all():
            raise ValueError(f"a configuration of {chain.name} has {chain.dof} finite joint angles, got {q.tolist()}")
    unknown = sorted(set(camera or {}) - {*DEFAULT_CAMERA, "target", "distance"})
    if unknown:  # a typo ("azimut") was ignored without a word
        raise ValueError(f"camera: unknown keys {unknown}; expected {[*DEFAULT_CAMERA, 'target', 'distance']}")
    legend = marker_legend(task) if task is not None and task.tsls else ""
    band = _band_height(width, legend) if title and height >= 4 * _band_height(width, legend) else 0
    scene_h = height - band
    base = np.eye(4) if task is None else task.base_matrix()
    cam = {**DEFAULT_CAMERA, "azimuth": _auto_azimuth(task, base), **(camera or {})}
    with capture_c_output():  # PyBullet prints its argv on connect
        client = BulletClient(connection_mode=p.DIRECT)
    try:
        scene = _build_scene(client, chain, task, qs, path, frame_cell)
        if scene.obstacles and not {"azimuth", "elevation"} & set(camera or {}):
            cam = _view_camera(client, scene, width, scene_h, cam)
        view, projection, _ = _camera_matrices(scene.framed, width, scene_h, cam)
        _, _, rgba, _, seg = client.getCameraImage(
            width,
            scene_h,
            viewMatrix=view,
            projectionMatrix=projection,
            renderer=p.ER_TINY_RENDERER,
            lightDirection=[0.6, -0.4, 1.0],
            shadow=1,
        )
    finally:
        client.disconnect()
    img = np.asarray(rgba, dtype=np.uint8).reshape(scene_h, width, 4)[:, :, :3].copy()
    # TinyRenderer clears to a flat colour; a soft sky gradient behind the scene reads better.
    background = np.asarray(seg).reshape(scene_h, width) < 0
    t = np.linspace(0.0, 1.0, scene_h)[:, None]
    sky = 255.0 * ((1 - t) * np.asarray(_SKY_TOP) + t * np.asarray(_SKY_BOTTOM))
    img[background] = np.broadcast_to(sky[:, None, :], (scene_h, width, 3))[background].astype(np.uint8)
    project = _projector(view, projection, width, scene_h)
    if path is not None and len(path) > 1:
        img = _draw_path(img, project(np.asarray(path, dtype=float).reshape(-1, 3)))
    if task is not None and task.tsls:
        img = _draw_markers(img, task, project, min(width, scene_h))
    if band:
        img = np.concatenate([np.full((band, width, 3), 255, dtype=np.uint8), img])
        img = _draw_title(img, title, legend)
    return img


def _draw_path(img: np.ndarray, xy: np.ndarray) -> np.ndarray:
    from PIL import Image, ImageDraw

    out = Image.fromarray(img)
    ImageDraw.Draw(out).line([tuple(p) for p in xy], fill=_PATH_RGB, width=3, joint="curve")
    return np.asarray(out)


IMAGE_FORMATS = {".png": "PNG", ".jpg": "JPEG", ".jpeg": "JPEG"}  # file suffix -> Pillow format


def _encode(img: np.ndarray, fmt: str) -> bytes:
    from PIL import Image

    if np.asarray(img).dtype != np.uint8:  # a float image in [0, 1] became an all-black picture
        raise ValueError(f"an image to save must be uint8 (0..255), got {np.asarray(img).dtype}")
    buf = io.BytesIO()
    Image.fromarray(np.asarray(img)).save(buf, format=fmt, **({"quality": 92} if fmt == "JPEG" else {}))
    return buf.getvalue()


def save_image(img: np.ndarray, path: str | Path) -> Path:
    """Write an image atomically in the format its suffix names: PNG, or JPEG (quality 92) for .jpg/.jpeg."""
    fmt = IMAGE_FORMATS.get(Path(path).suffix.lower())
    if fmt is None:
        raise ValueError(f"{path}: expected a file ending in {', '.join(IMAGE_FORMATS)}")
    return write_atomic(path, _encode(img, fmt))


def save_png(img: np.ndarray, path: str | Path) -> Path:
    """Write an image as PNG atomically (:func:`moirs_gym.files.write_atomic`): the package's own figures."""
    return write_atomic(path, _encode(img, "PNG"))
