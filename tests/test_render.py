"""Pictures a person can read: TSL markers over the scene, a title band, and the arm framed large."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from moirs_gym.bullet import BulletClient, capture_c_output
from moirs_gym.bullet import pybullet as p
from moirs_gym.design import Design
from moirs_gym.distributions import task_by_index
from moirs_gym.evaluator import evaluate
from moirs_gym.render import (
    _AXIS_RGB,
    _MARKER_RGB,
    DEFAULT_CAMERA,
    _auto_azimuth,
    _build_scene,
    _camera_matrices,
    _view_camera,
    marker_legend,
    render_scene,
)
from moirs_gym.task import load_task
from moirs_gym.urdf import as_chain

ENVS = Path(__file__).resolve().parents[1] / "envs"


def _pixels(img: np.ndarray, rgb) -> np.ndarray:
    """(row, column) of every pixel of exactly this colour."""
    return np.argwhere((img == np.asarray(rgb, dtype=np.uint8)).all(axis=-1))


@pytest.mark.parametrize(
    ("case", "composition", "arrows", "spread"),
    [
        ("case_I_B.yaml", "H3(S1)-H2-H1(15)-L2-L2(-15)-L3(C1)", True, 0.1),  # axis TSLs: an arrow each
        # position TSLs in the farm: framed by the whole cell (the shelves) they were 0.14 of the picture apart
        ("case_II_A.yaml", "H1-L1(45)-L3(45,S1)", False, 0.3),
    ],
)
def test_tsl_markers_title_and_framing(case, composition, arrows, spread):
    task = load_task(ENVS / case)
    qs = [t.q for t in evaluate(composition, task).tsls]
    title = f"{composition} on {task.name}"
    img = render_scene(composition, task, qs, 640, 480, title=title)
    assert img.shape == (480, 640, 3)
    # The title band: white across the top, with dark text in it; the scene starts below it.
    band = img[:30]
    assert (band == 255).all(axis=-1).mean() > 0.8
    assert (band.max(axis=-1) < 80).sum() > 100
    # One red disc per TSL, visible although the tool is at the TSL (drawn over the scene).
    discs = _pixels(img, _MARKER_RGB)
    assert len(discs) > 60 * len(task.tsls)
    # An axis TSL's direction is an arrow; a position TSL has none.
    assert (len(_pixels(img, _AXIS_RGB[2])) > 40) == arrows
    # The camera frames the arm and the TSLs, not the whole cell: the TSLs lie well apart in the picture.
    assert max(np.ptp(discs[:, 0]) / 480, np.ptp(discs[:, 1]) / 640) > spread
    assert "blue arrow" in marker_legend(task) if arrows else "arrow" not in marker_legend(task)


def test_no_title_no_band():
    task = load_task(ENVS / "case_I_A.yaml")
    img = render_scene("H1-H2-L3(S1)", task, width=320, height=240)
    assert img.shape == (240, 320, 3)
    assert (img[:20] == 255).all(axis=-1).mean() < 0.5  # sky, not a white band


def test_render_scene_takes_a_case_name_and_refuses_what_it_would_draw_wrong(tmp_path):
    """As evaluate and verify do, a case name is a task; a NaN angle, a camera key's typo and a float image
    were drawn, ignored and saved all black without a word."""
    from moirs_gym.render import save_image

    by_name = render_scene("H1-H2-L3(S1)", "case-I-A", width=160, height=120)
    assert (by_name == render_scene("H1-H2-L3(S1)", load_task(ENVS / "case_I_A.yaml"), width=160, height=120)).all()
    with pytest.raises(ValueError, match="3 finite joint angles"):
        render_scene("H1-H2-L3(S1)", qs=[[0.0, float("nan"), 0.0]], width=160, height=120)
    with pytest.raises(ValueError, match=r"camera: unknown keys \['azimut'\]"):
        render_scene("H1-H2-L3(S1)", camera={"azimut": 30}, width=160, height=120)
    with pytest.raises(ValueError, match=r"rule: conventional-only"):  # the cell's rules, as evaluate reads them
        render_scene("H1-H2(45)", "case-III", width=160, height=120)
    with pytest.raises(ValueError, match="must be uint8"):
        save_image(by_name / 255.0, tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()


def test_the_render_command_draws_the_tsl_solutions_and_frames_the_cell_when_asked(tmp_path):
    """With --task and no --q, the arm stands at its evaluator solutions (as design's render.png draws it);
    --view cell frames the shelves too, so the picture changes."""
    from PIL import Image

    from moirs_gym.cli import main

    comp, task = "H1-H2(45)-L3(45,S1)", load_task("case-II-A")
    shots = {}
    for name, extra in (("default", []), ("zero", ["--q", "0,0,0"]), ("cell", ["--view", "cell"])):
        out = tmp_path / f"{name}.png"
        argv = ["render", comp, "--task", "case-II-A", *extra, "--width", "320", "--height", "240", "--out", str(out)]
        assert main(argv) == 0
        shots[name] = np.asarray(Image.open(out).convert("RGB"))
    at_tsls = render_scene(comp, task, [t.q for t in evaluate(comp, task).tsls], 320, 240)
    assert np.array_equal(shots["default"], at_tsls) and not np.array_equal(shots["default"], shots["zero"])
    changed = np.all(shots["default"] != shots["cell"], axis=-1).mean()
    assert changed > 0.05  # another framing, not the same picture


def test_the_camera_looks_past_the_box_that_hid_the_arm():
    """random-clutter/test/0: from the robot's side (the camera's one direction before) a box stands
    between the eye and the arm at three of its four TSLs, and the picture showed the box. The camera
    turns till nearly all of the arm is in sight; a direction the caller gives is kept."""
    task = task_by_index("random-clutter", "test", 0)
    generator = task.extra["generator"]  # the arm that solves the cell, at one configuration per TSL
    chain = as_chain(Design.parse(generator["design"]))
    qs = [np.asarray(q) for q in generator["q"]]
    width, height = 160, 120
    robot_side = {**DEFAULT_CAMERA, "azimuth": _auto_azimuth(task, task.base_matrix())}
    with capture_c_output():
        client = BulletClient(connection_mode=p.DIRECT)
    try:
        scene = _build_scene(client, chain, task, qs, None, False)
        chosen = _view_camera(client, scene, width, height, robot_side)

        def arm_pixels(camera: dict) -> int:
            view, projection, _ = _camera_matrices(scene.framed, width, height, camera)
            seg = client.getCameraImage(width, height, view, projection, renderer=p.ER_TINY_RENDERER)[4]
            return int(np.isin(np.asarray(seg), scene.robots).sum())

        seen = [arm_pixels(camera) for camera in (robot_side, chosen)]
        for body in scene.obstacles:
            client.removeBody(body)
        whole = [arm_pixels(camera) for camera in (robot_side, chosen)]
    finally:
        client.disconnect()
    assert seen[0] < 0.5 * whole[0]  # the box hides most of the arm from the robot's side
    assert seen[1] > 0.9 * whole[1]
    picture = render_scene(chain, task, qs, width, height)
    assert np.array_equal(picture, render_scene(chain, task, qs, width, height, camera=chosen))
    assert not np.array_equal(picture, render_scene(chain, task, qs, width, height, camera=robot_side))


def test_a_cell_without_a_floor_is_drawn_without_one():
    """A task with floor: false (every CoBRA import) has no floor to draw: one would hide the arm below z = 0."""
    task = load_task(ENVS / "case_I_A.yaml")
    chain = as_chain(Design.parse("H1-H2-L3(S1)"))
    bodies = {}
    for floor in (True, False):
        with capture_c_output():
            client = BulletClient(connection_mode=p.DIRECT)
        try:
            _build_scene(client, chain, dataclasses.replace(task, floor=floor), [np.zeros(3)], None, False)
            bodies[floor] = client.getNumBodies()
        finally:
            client.disconnect()
    assert bodies[True] == bodies[False] + 1 > 1
