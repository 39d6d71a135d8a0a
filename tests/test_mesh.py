"""Mesh obstacles (``type: mesh``): loading, the task key, collision in the evaluator and the planner's
clearance, the renderer, worker processes, and one-line errors for bad mesh input. Real STL files made
with trimesh, real PyBullet."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml

from moirs_gym import meshes
from moirs_gym import sim as sim_module
from moirs_gym.cli import main as cli_main
from moirs_gym.design import Design, random_design
from moirs_gym.env import encode_task
from moirs_gym.evaluator import EvaluatorPool, evaluate
from moirs_gym.kinematics import build_chain, forward
from moirs_gym.planning import verify
from moirs_gym.render import render_scene
from moirs_gym.sim import Sim
from moirs_gym.task import TaskError, load_task, save_task, task_from_dict, unreachable_tsl

# A tray: a 0.3 x 0.3 x 0.12 m box without its top, around a TSL reached from above (tool z down).
# The design reaches into the open tray clear of it; with the lid on (a closed box) it cannot.
TRAY = (0.3, 0.3, 0.12)
TRAY_CENTER = [0.05, -0.22, 0.13]
TSL = {"position": [0.05, -0.22, 0.16], "rpy_deg": [180, 0, 0], "mode": "axis"}
DESIGN = "H2(60)-H1(-15)-H2-L3(75,C1)-L3(90,S1)"


def closed_box(extents=TRAY, scale: float = 1.0) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=np.asarray(extents) / scale)


def open_tray(extents=TRAY, scale: float = 1.0) -> trimesh.Trimesh:
    box = closed_box(extents, scale)
    box.update_faces(box.face_normals[:, 2] < 0.5)  # drop the two triangles of the top face
    box.remove_unreferenced_vertices()
    return box


def write_stl(mesh: trimesh.Trimesh, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh.export(path)
    return path


def mesh_task(folder: Path, file: str, **obstacle) -> dict:
    return {
        "name": "tray",
        "tsls": [TSL],
        "obstacles": [{"type": "mesh", "file": file, "center": TRAY_CENTER, **obstacle}],
    }


def write_task(folder: Path, d: dict, name: str = "task.yaml") -> Path:
    path = folder / name
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return path


def test_mesh_file_is_relative_to_the_task_file(tmp_path, monkeypatch):
    stl = write_stl(open_tray(), tmp_path / "cell" / "meshes" / "tray.stl")
    path = write_task(tmp_path / "cell", mesh_task(tmp_path, "meshes/tray.stl", scale=[1, 1, 2]))
    monkeypatch.chdir(tmp_path)  # not the task's folder
    task = load_task(path)
    o = task.obstacles[0]
    assert o.type == "mesh" and Path(o.file) == stl and o.scale == (1.0, 1.0, 2.0)
    assert o.sha256 == hashlib.sha256(stl.read_bytes()).hexdigest()
    np.testing.assert_allclose(o.mesh_bounds, [[-0.15, -0.15, -0.12], [0.15, 0.15, 0.12]], atol=1e-12)
    assert task.to_dict(base_dir=tmp_path / "cell")["obstacles"][0]["file"] == "meshes/tray.stl"


def test_task_key_hashes_the_mesh_content_not_its_path(tmp_path):
    write_stl(open_tray(), tmp_path / "a" / "tray.stl")
    key = load_task(write_task(tmp_path / "a", mesh_task(tmp_path, "tray.stl"))).key()
    # The same bytes elsewhere, under another name: the same task.
    (tmp_path / "b").mkdir()
    shutil.copyfile(tmp_path / "a" / "tray.stl", tmp_path / "b" / "other.stl")
    assert load_task(write_task(tmp_path / "b", mesh_task(tmp_path, "other.stl"))).key() == key
    # Other triangles, or another scale: another task.
    write_stl(closed_box(), tmp_path / "c" / "tray.stl")
    assert load_task(write_task(tmp_path / "c", mesh_task(tmp_path, "tray.stl"))).key() != key
    assert load_task(write_task(tmp_path / "a", mesh_task(tmp_path, "tray.stl", scale=1.01), "s.yaml")).key() != key
    # Saved elsewhere, the file is written relative to the new place and the task is unchanged.
    task = load_task(tmp_path / "a" / "task.yaml")
    (tmp_path / "d" / "deeper").mkdir(parents=True)
    save_task(task, tmp_path / "d" / "deeper" / "moved.yaml")
    moved = yaml.safe_load((tmp_path / "d" / "deeper" / "moved.yaml").read_text())
    assert moved["obstacles"][0]["file"] == "../../a/tray.stl"
    assert load_task(tmp_path / "d" / "deeper" / "moved.yaml").key() == key


def _bad_file(tmp_path: Path, kind: str) -> str:
    if kind == "garbage":
        (tmp_path / "bad.ply").write_bytes(b"not a ply file at all")
        return "bad.ply"
    if kind == "empty":
        (tmp_path / "empty.stl").write_bytes(b"solid nothing\nendsolid nothing\n")
        return "empty.stl"
    if kind == "folder":
        (tmp_path / "dir.stl").mkdir()
        return "dir.stl"
    if kind in ("nan", "huge"):  # one triangle, one of its vertices NaN or 1e30 m out
        x = "nan" if kind == "nan" else "1e30"
        (tmp_path / f"{kind}.obj").write_text(f"v 0 0 0\nv {x} 0 0\nv 0 1 0\nf 1 2 3\n")
        return f"{kind}.obj"
    write_stl(open_tray(), tmp_path / "tray.stl")
    return {"missing": "nope.stl", "suffix": "tray.step"}.get(kind, "tray.stl")


@pytest.mark.parametrize(
    "kind, obstacle, field, text",
    [
        ("missing", {}, "obstacles[0].file", "no such mesh file"),
        ("folder", {}, "obstacles[0].file", "not a regular file"),
        ("suffix", {}, "obstacles[0].file", "expected a mesh file ending in .stl, .obj, .ply"),
        ("garbage", {}, "obstacles[0].file", "is not a readable PLY mesh"),
        ("empty", {}, "obstacles[0].file", "holds no triangles"),
        ("nan", {}, "obstacles[0].file", "has non-finite vertex coordinates"),
        ("huge", {}, "obstacles[0].file", "the mesh (no scale given: its units read as metres) reaches 1e+30 m"),
        ("ok", {"scale": 0}, "obstacles[0].scale", "must be > 0"),
        ("ok", {"scale": [1, -1, 1]}, "obstacles[0].scale[1]", "must be > 0"),
        ("ok", {"scale": 2000}, "obstacles[0].scale", "at most 1000"),
        ("ok", {"scale": 800}, "obstacles[0].scale", "the scaled mesh reaches 120 m"),
        ("ok", {"size": [1, 1, 1]}, "obstacles[0].size", "unknown key"),
        ("ok", {"file": 3}, "obstacles[0].file", "expected the path of a mesh file"),
    ],
)
def test_bad_mesh_input_names_the_field(tmp_path, kind, obstacle, field, text):
    d = mesh_task(tmp_path, _bad_file(tmp_path, kind))
    d["obstacles"][0].update(obstacle)
    with pytest.raises(TaskError) as e:
        load_task(write_task(tmp_path, d))
    assert e.value.field == field and text in e.value.message


def test_mesh_caps_on_file_size_and_triangles(tmp_path, monkeypatch):
    write_stl(trimesh.creation.icosphere(subdivisions=3), tmp_path / "ball.stl")  # 1,280 triangles
    path = write_task(tmp_path, mesh_task(tmp_path, "ball.stl"))
    monkeypatch.setattr(meshes, "MAX_MESH_TRIANGLES", 1000)
    with pytest.raises(TaskError, match="1280 triangles; a mesh has at most 1000"):
        load_task(path)
    monkeypatch.setattr(meshes, "MAX_MESH_BYTES", 10_000)
    with pytest.raises(TaskError, match="larger than the mesh-file limit of 10000 bytes"):
        load_task(path)


def test_a_bad_mesh_is_one_error_line_and_exit_2(tmp_path, capsys):
    path = write_task(tmp_path, mesh_task(tmp_path, "missing.stl"))
    assert cli_main(["evaluate", DESIGN, "--task", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("moirs-gym: error: obstacles[0].file: no such mesh file")


def test_the_open_tray_is_concave_and_the_closed_box_blocks(tmp_path):
    """PyBullet would collide with the tray's convex hull (a solid box) unless told the mesh is concave."""
    write_stl(open_tray(), tmp_path / "tray.stl")
    write_stl(closed_box(), tmp_path / "box.stl")
    tray = evaluate(DESIGN, load_task(write_task(tmp_path, mesh_task(tmp_path, "tray.stl"), "tray.yaml")))
    boxed = evaluate(DESIGN, load_task(write_task(tmp_path, mesh_task(tmp_path, "box.stl"), "box.yaml")))
    assert tray.feasible and tray.tsls[0].min_obstacle_distance > 0.01
    assert not boxed.feasible and not boxed.constraints["collision"] and boxed.constraints["reachability"]
    assert boxed.tsls[0].min_obstacle_distance < 0


def test_a_tsl_walled_off_by_a_closed_mesh_is_unreachable_and_an_open_one_is_not(tmp_path, capsys):
    """A closed mesh's wall is between the TSL and the base; the open tray lets the arm in (as evaluated)."""
    write_stl(open_tray(), tmp_path / "tray.stl")
    write_stl(closed_box(scale=0.5), tmp_path / "box.stl")  # scaled back to the tray's size by the task
    tray = load_task(write_task(tmp_path, mesh_task(tmp_path, "tray.stl"), "tray.yaml"))
    boxed = load_task(write_task(tmp_path, mesh_task(tmp_path, "box.stl", scale=0.5, rpy_deg=[0, 0, 30]), "box.yaml"))
    assert meshes.is_closed(meshes.mesh_of(boxed.obstacles[0].file, boxed.obstacles[0].sha256))
    assert unreachable_tsl(tray) is None  # its winding number at the TSL is ~0.59: open, so not a solid
    error = unreachable_tsl(boxed)
    assert error.field == "tsls[0].position" and "inside obstacles[0] (a closed mesh)" in str(error), str(error)
    argv = [
        "design",
        "--task",
        str(tmp_path / "box.yaml"),
        "--agent",
        "ga",
        "--budget",
        "20",
        "--out",
        str(tmp_path / "out"),
    ]
    assert cli_main(argv) == 2 and "(a closed mesh)" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    # An enclosure around the base: the arm works inside it, and a TSL beyond its wall is out of reach.
    write_stl(trimesh.creation.icosphere(subdivisions=2, radius=2.0), tmp_path / "room.stl")
    room = {"name": "room", "tsls": [TSL], "obstacles": [{"type": "mesh", "file": "room.stl", "center": [0, 0, 0]}]}
    assert unreachable_tsl(task_from_dict(room, base_dir=tmp_path)) is None
    room["tsls"] = [TSL, {"position": [2.1, 0.0, 0.3]}]
    error = unreachable_tsl(task_from_dict(room, base_dir=tmp_path))
    assert error.field == "tsls[1].position" and "outside obstacles[0] (a closed mesh around the base)" in str(error)


def test_a_tsl_nearer_a_mesh_surface_than_the_margin_allows_is_unreachable(tmp_path):
    """As for a box: tool0 on the arm's last part would come within the margin of the triangles, also of
    an open tray's floor from inside it. The mesh distance is measured in the scaled, turned mesh."""
    write_stl(closed_box(scale=0.5), tmp_path / "box.stl")  # scaled back by the task, then turned
    write_stl(open_tray(), tmp_path / "tray.stl")
    bottom = TRAY_CENTER[2] - TRAY[2] / 2

    def tsl_at(file: str, z: float, **obstacle) -> TaskError | None:
        d = mesh_task(tmp_path, file, **obstacle)
        d["tsls"] = [{**TSL, "position": [TRAY_CENTER[0], TRAY_CENTER[1], z]}]
        return unreachable_tsl(task_from_dict(d, base_dir=tmp_path))

    top = TRAY_CENTER[2] + TRAY[2] / 2
    error = tsl_at("box.stl", top + 0.002, scale=[0.5, 0.5, 0.5], rpy_deg=[0, 0, 30])
    assert error is not None and error.field == "tsls[0].position", error
    assert "is 2.0 mm from obstacles[0] (a mesh)" in str(error) and "needs at least 5 mm" in str(error), str(error)
    assert tsl_at("box.stl", top + 0.006, scale=0.5, rpy_deg=[0, 0, 30]) is None
    assert "is 3.0 mm from obstacles[0] (a mesh)" in str(tsl_at("tray.stl", bottom + 0.003))
    assert tsl_at("tray.stl", bottom + 0.006) is None


@pytest.mark.parametrize("rpy", [[0, 0, 0], [20, -35, 50]])
def test_mesh_surface_distance_matches_the_same_box_primitive_outside_it(tmp_path, rpy):
    as_mesh, as_box = _box_pair(tmp_path, rpy)
    mesh, box = as_mesh.obstacles[0], as_box.obstacles[0]
    points = np.random.default_rng(0).uniform([0.0, -0.3, 0.0], [0.7, 0.4, 0.6], size=(200, 3))
    outside = [p for p in points if not box.contains(p)]
    assert len(outside) > 100
    measured = [mesh.distance(p) for p in outside]
    np.testing.assert_allclose(measured, [box.distance(p) for p in outside], atol=1e-7)  # STL: float32
    far = max(outside, key=box.distance)
    assert mesh.distance(far, within=0.01) == 0.01 < box.distance(far)  # measured only up to ``within``


def _box_pair(tmp_path: Path, rpy: list[float]) -> tuple:
    """The same rotated box as a mesh obstacle and as a box primitive."""
    write_stl(closed_box((0.2, 0.1, 0.3)), tmp_path / "b.stl")
    pose = {"center": [0.35, 0.05, 0.3], "rpy_deg": rpy}
    as_mesh = task_from_dict(
        {"name": "m", "tsls": [TSL], "floor": False, "obstacles": [{"type": "mesh", "file": "b.stl", **pose}]},
        base_dir=tmp_path,
    )
    as_box = task_from_dict(
        {"name": "b", "tsls": [TSL], "floor": False, "obstacles": [{"type": "box", "size": [0.2, 0.1, 0.3], **pose}]}
    )
    return as_mesh, as_box


def test_mesh_clearance_matches_the_same_box_primitive(tmp_path):
    """The clearance the evaluator and the planner both use: the distance to the mesh is the distance to
    the box, less up to 1.5 mm where a corner is nearest (Bullet rounds a box's corners by its 1 mm
    collision margin; the mesh has none, so only the arm's own corners stay rounded)."""
    as_mesh, as_box = _box_pair(tmp_path, [20, -35, 60])
    rng = np.random.default_rng(3)
    sim, checked = Sim(), 0
    for _ in range(6):
        chain = build_chain(random_design(rng, dof=5))
        q = rng.uniform(chain.joint_lower, chain.joint_upper, size=(40, chain.dof))
        frames = forward(chain, q)
        sim.set_task(as_mesh)
        d_mesh = sim.clearance(chain, frames, cap=0.2).obstacles
        sim.set_task(as_box)
        d_box = sim.clearance(chain, frames, cap=0.2).obstacles
        # Clear of the box: the same distance to its surface. (Inside it, the two disagree: a mesh is
        # its surface, and a penetration is measured to the nearest triangle.)
        near = (d_box > 0) & (d_box < 0.19)
        checked += int(near.sum())
        assert np.all(d_mesh[near] <= d_box[near] + 1e-6)
        assert np.all(d_mesh[near] >= d_box[near] - 0.0015)
        assert np.all(d_box[d_mesh < 0] < 1e-6)  # a mesh collision is a box collision
    sim.close()
    assert checked > 40


def test_mesh_shapes_are_reused_and_freed_by_a_reset(tmp_path, monkeypatch):
    as_mesh, as_box = _box_pair(tmp_path, [0, 0, 0])
    sim = Sim()
    for _ in range(5):
        sim.set_task(as_mesh)
        sim.set_task(as_box)
    assert sim._mesh_triangles == 12 and sim.resets == 0  # one shape for all switches back to the mesh
    monkeypatch.setattr(sim_module, "MAX_HELD_MESH_TRIANGLES", 5)
    sim.set_task(as_mesh)  # 12 triangles held, over the cap: the switch resets the client, then rebuilds
    assert sim.resets == 1 and sim._mesh_triangles == 12
    sim.set_task(as_box)
    assert sim.resets == 2 and sim._mesh_triangles == 0
    sim.set_task(as_mesh)
    assert sim.resets == 2 and sim._mesh_triangles == 12
    chain = build_chain(random_design(np.random.default_rng(1), dof=4))
    frames = forward(chain, np.zeros((1, chain.dof)))
    after_reset = sim.clearance(chain, frames, cap=1.0).obstacles
    fresh = Sim()
    fresh.set_task(as_mesh)
    assert after_reset == pytest.approx(fresh.clearance(chain, frames, cap=1.0).obstacles, abs=1e-9)
    sim.close()
    fresh.close()


def test_worker_processes_reread_the_mesh_and_agree(tmp_path):
    write_stl(open_tray(), tmp_path / "tray.stl")
    task = load_task(write_task(tmp_path, mesh_task(tmp_path, "tray.stl")))
    rng = np.random.default_rng(5)
    designs = [Design.parse(DESIGN), *(random_design(rng) for _ in range(5))]
    with EvaluatorPool(2) as pool:
        remote = pool.map(designs, task)
    local = [evaluate(d, task) for d in designs]
    strip = [{k: v for k, v in e.to_dict().items() if k != "eval_seconds"} for e in local]
    assert strip == [{k: v for k, v in e.to_dict().items() if k != "eval_seconds"} for e in remote]
    assert remote[0].feasible


def test_a_mesh_changed_after_loading_is_an_error_not_a_silent_other_cell(tmp_path):
    write_stl(open_tray((0.31, 0.3, 0.12)), tmp_path / "tray.stl")  # content no earlier test has loaded
    task = load_task(write_task(tmp_path, mesh_task(tmp_path, "tray.stl")))
    write_stl(closed_box(), tmp_path / "tray.stl")
    meshes._CACHE.clear()  # as in a fresh worker process
    with pytest.raises(TaskError, match=r"obstacles\[\d+\]\.file: .* changed since the task was loaded"):
        evaluate(DESIGN, task)  # the field with its index (it read obstacles[].file)


def test_render_draws_the_mesh(tmp_path):
    write_stl(closed_box(), tmp_path / "box.stl")
    task = load_task(write_task(tmp_path, mesh_task(tmp_path, "box.stl")))
    empty = task_from_dict({"name": "e", "tsls": [TSL]})
    cam = {"target": [0.05, -0.22, 0.13], "distance": 1.5}
    with_box = render_scene(DESIGN, task, width=96, height=72, camera=cam)
    without = render_scene(DESIGN, empty, width=96, height=72, camera=cam)
    assert with_box.shape == (72, 96, 3)
    assert (np.abs(with_box.astype(int) - without.astype(int)).sum(axis=2) > 30).sum() > 100


def test_the_environment_sees_a_mesh_as_its_bounding_box(tmp_path):
    write_stl(closed_box(), tmp_path / "box.stl")
    task = load_task(write_task(tmp_path, mesh_task(tmp_path, "box.stl")))
    as_box = task_from_dict({"name": "b", "tsls": [TSL], "obstacles": [{"type": "box", "size": list(TRAY),
                                                                         "center": TRAY_CENTER}]})  # fmt: skip
    for key in ("obstacles", "occupancy"):
        np.testing.assert_allclose(encode_task(task)[key], encode_task(as_box)[key], atol=1e-6)


def test_the_planner_goes_around_a_mesh(tmp_path):
    """OMPL's validity checker uses the same clearance: the path between two TSLs on either side of a
    mesh post clears it (measured against the same post as a box), where the straight line does not."""
    write_stl(closed_box((0.1, 0.1, 0.5)), tmp_path / "post.stl")
    tsls = [{"position": [0.35, -0.2, 0.3]}, {"position": [0.35, 0.2, 0.3]}]
    post = {"center": [0.35, 0, 0.25]}
    box = {"type": "box", "size": [0.1, 0.1, 0.5], **post}
    task = task_from_dict(
        {"name": "post", "tsls": tsls, "obstacles": [{"type": "mesh", "file": "post.stl", **post}]}, base_dir=tmp_path
    )
    as_box = task_from_dict({"name": "b", "tsls": tsls, "obstacles": [box]})
    plan = verify(DESIGN, task, evaluate(DESIGN, task))
    assert plan.success, plan.reason
    chain, sim = build_chain(Design.parse(DESIGN)), Sim()
    sim.set_task(as_box)
    q0, q1 = np.asarray(plan.qs[0]), np.asarray(plan.qs[1])
    line = q0 + np.linspace(0.0, 1.0, 200)[:, None] * (q1 - q0)
    assert sim.clearance(chain, forward(chain, line), cap=0.1).minimum.min() < 0
    assert sim.clearance(chain, forward(chain, plan.trajectory.q), cap=0.1).minimum.min() >= task.safety_margin - 0.0015
    sim.close()
