"""CoBRA / Timor task JSON (``moirs-gym task import`` / ``task export``): the case studies round-trip to
the same task key, a CoBRA cell with a mesh imports and evaluates, the tolerance mapping, and one-line
errors naming the CoBRA element that cannot be mapped. The CoBRA files here are written from the
format's schema, not copied from Timor's samples."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import re
from pathlib import Path
from typing import Any

import pytest
import trimesh
from edits import DELETE, with_item

from moirs_gym.cli import main as cli_main
from moirs_gym.cobra import cobra_to_task, import_task, task_to_cobra
from moirs_gym.evaluator import evaluate
from moirs_gym.task import TaskError, load_task, task_from_dict

ROOT = Path(__file__).resolve().parents[1]
CASES = sorted((ROOT / "envs").glob("case_*.yaml"))
DESIGN = "H2(60)-H1(-15)-H2-L3(75,C1)-L3(90,S1)"  # reaches into the open tray of test_mesh.py


def call(argv: list[str]) -> int:
    try:
        return cli_main(argv)
    except SystemExit as e:
        return e.code


def translation(x: float, y: float, z: float) -> list[list[float]]:
    return [[1, 0, 0, x], [0, 1, 0, y], [0, 0, 1, z], [0, 0, 0, 1]]


# Tool z pointing down (a rotation of 180 degrees about x), at the tray's centre.
DOWN = [[1, 0, 0, 0.05], [0, -1, 0, -0.22], [0, 0, -1, 0.16], [0, 0, 0, 1]]

# A CoBRA task of our own: a reach goal with the tool z axis down and the rotation about it free
# (N_z close to 1, Theta_R free), a fixed base, and a tray modelled in millimetres as an STL mesh.
CELL: dict[str, Any] = {
    "header": {
        "ID": "tray-cell",
        "version": "2023",
        "taskName": "tray cell",
        "author": ["a tester"],
        "affiliation": ["a lab"],
        "email": ["tester@example.org"],
        "tags": ["mesh", "pick"],
        "date": "2026-12-01",
        "timeStepSize": 0.01,
        "gravity": [0, 0, -9.81],
    },
    "constraints": [
        {"type": "basePlacement", "pose": {"nominal": translation(0, 0, 0)}},
        {"type": "joint", "parts": ["q", "tau"]},
        {"type": "collisionFree"},
        {"type": "selfCollisionFree"},
        {"type": "allGoalsFulfilled"},
    ],
    "obstacles": [
        {
            "ID": "tray",
            "name": "a tray, in mm",
            "collision": [
                {
                    "type": "mesh",
                    "parameters": {"file": "meshes/tray.stl", "scale": 0.001},
                    "pose": translation(0.05, -0.22, 0.13),
                }
            ],
        },
    ],
    "goals": [
        {
            "ID": "pick",
            "type": "reach",
            "goalPose": {
                "nominal": DOWN,
                "toleranceProjection": ["r_sph", "N_z", "Theta_R"],
                "tolerance": [[0.0, 0.005], [math.cos(math.radians(1.5)), 1.0], [-math.pi, math.pi]],
            },
        }
    ],
}  # fmt: skip


def write_mesh(folder: Path, closed: bool) -> None:
    box = trimesh.creation.box(extents=(300, 300, 120))  # millimetres
    if not closed:
        box.update_faces(box.face_normals[:, 2] < 0.5)  # no top face: an open tray
        box.remove_unreferenced_vertices()
    (folder / "meshes").mkdir(parents=True, exist_ok=True)
    box.export(folder / "meshes" / "tray.stl")


def write_cell(folder: Path, doc: dict | None = None, name: str = "tray-cell.json") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(json.dumps(CELL if doc is None else doc, indent=2))
    return path


@pytest.mark.parametrize("case", CASES, ids=lambda p: p.stem)
def test_case_studies_export_and_reimport_to_the_same_task_key(case, tmp_path, capsys):
    exported, back = tmp_path / f"{case.stem}.json", tmp_path / "back.yaml"
    assert call(["task", "export", str(case), "--out", str(exported)]) == 0
    assert call(["task", "import", str(exported), "--out", str(back)]) == 0
    assert capsys.readouterr().out.split() == [str(exported), str(back)]
    assert load_task(back).key() == load_task(case).key()
    doc = json.loads(exported.read_text())
    assert doc["header"]["ID"] == case.stem and doc["header"]["taskName"] == load_task(case).name
    assert [g["type"] for g in doc["goals"]] == ["reach"] * len(load_task(case).tsls)


def test_a_cobra_cell_with_a_mesh_imports_and_evaluates(tmp_path, capsys):
    """The open tray lets the design reach in; the closed box (the same file with a lid) does not."""
    results = {}
    for closed in (False, True):
        folder = tmp_path / ("closed" if closed else "open")
        write_mesh(folder, closed)
        out = tmp_path / f"{folder.name}.yaml"
        assert call(["task", "import", str(write_cell(folder)), "--out", str(out)]) == 0
        task = load_task(out)
        o = task.obstacles[0]
        assert o.type == "mesh" and o.scale == (0.001, 0.001, 0.001) and Path(o.file) == folder / "meshes" / "tray.stl"
        assert [t.mode for t in task.tsls] == ["axis"] and task.tolerance_angle_deg == 3.0
        assert task.name == "tray cell" and task.extra["cobra"]["header"]["author"] == ["a tester"]
        results[closed] = evaluate(DESIGN, task)
    assert results[False].feasible
    assert not results[True].feasible and not results[True].constraints["collision"]
    assert results[True].constraints["reachability"]


def test_a_mesh_task_round_trips_and_its_file_stays_found(tmp_path):
    write_mesh(tmp_path / "cell", closed=False)
    task, _ = import_task(write_cell(tmp_path / "cell"))
    out = tmp_path / "exports" / "tray-cell.json"
    out.parent.mkdir()
    doc, notes = task_to_cobra(task, out)
    # The description is import's own, made from the header that is written back: nothing is lost.
    assert not any("description" in n for n in notes), notes
    edited = task_to_cobra(dataclasses.replace(task, description="the tray on line 4"), out)[1]
    assert "description: not written, as CoBRA has no place for it" in edited
    mesh = doc["obstacles"][0]["collision"][0]["parameters"]
    assert mesh == {"file": "../cell/meshes/tray.stl", "scale": 0.001}  # relative to the new file's folder
    out.write_text(json.dumps(doc))
    again, _ = import_task(out)
    assert again.key() == task.key()
    assert again.extra["cobra"]["header"]["email"] == ["tester@example.org"]  # the header travels along


def test_an_unsupported_goal_type_is_one_error_line_naming_the_goal(tmp_path, capsys):
    doc = copy.deepcopy(CELL)
    doc["goals"].append({"ID": "weld", "type": "follow", "trajectory": {"pose": []}})
    out = tmp_path / "task.yaml"
    assert call(["task", "import", str(write_cell(tmp_path, doc)), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "moirs-gym: error: goals[1] (ID 'weld').type: goal type 'follow' is not supported: moirs-gym maps 'reach' "
        "and 'at' goals to TSLs, and reads 'returnTo' and 'pause'"
    ]
    assert not out.exists()


def _with(path: tuple, value: Any, doc: dict | None = None) -> dict:
    return with_item(CELL if doc is None else doc, path, value)


GOAL = ("goals", 0, "goalPose")
AT = "goals[0] (ID 'pick').goalPose"  # how errors name it


@pytest.mark.parametrize(
    "path, value, field, text",
    [
        (("goals", 0, "type"), "pick", "goals[0] (ID 'pick').type", "goal type 'pick' is not supported"),
        (("goals", 0, "duration"), 2.0, "goals[0] (ID 'pick').duration", "unknown key"),
        ((*GOAL, "toleranceProjection"), ["phi_sph", "N_z", "Theta_R"], f"{AT}.tolerance[0] ('phi_sph')",
         "tolerance projection 'phi_sph' is not supported"),
        ((*GOAL, "toleranceProjection"), ["Theta_R", "N_z", "Theta_R"], f"{AT}.tolerance[2] ('Theta_R')",
         "Theta_R is given twice"),
        ((*GOAL, "tolerance"), [[0, 0.005]], f"{AT}.tolerance",
         "1 interval for 3 projections"),
        ((*GOAL, "toleranceProjection"), ["r_sph"], f"{AT}.tolerance",
         "3 intervals for 1 projection in"),
        ((*GOAL, "tolerance"), [[0.001, 0.005], [0.9, 1], [-4, 4]], f"{AT}.tolerance[0] ('r_sph')",
         "excludes the nominal position"),
        ((*GOAL, "tolerance"), [[0, 0.005], [0.9, 0.99], [-4, 4]], f"{AT}",
         "N_z in [0.9, 0.99]"),
        ((*GOAL, "tolerance"), [[0, 0.005], [0.9, 1], [-0.1, 0.1]], f"{AT}",
         "with Theta_R up to 0.1 is not supported"),
        # A position tolerance of 0 was refused naming the goal but neither the projection nor its interval.
        ((*GOAL, "tolerance"), [[0, 0], [0.9, 1], [-4, 4]], f"{AT}.tolerance[0] ('r_sph')",
         "the interval [0.0, 0.0] is a position tolerance of 0"),
        (GOAL, {"nominal": DOWN, "toleranceProjection": ["z", "N_z", "Theta_R"], "tolerance": [[0, 0.05], [0.9, 1],
         [-4, 4]]}, f"{AT}.tolerance[0] ('z')", "the interval [0.0, 0.05] has the nominal position on its edge"),
        # A rotation tolerance of 0 was refused as the task's angle tolerance, naming only 'goals'.
        ((*GOAL, "tolerance"), [[0, 0.005], [1, 1], [-4, 4]], f"{AT}",
         "N_z in [1.0, 1.0] is a rotation tolerance of 0, which cannot be met"),
        (GOAL, {"nominal": DOWN, "toleranceProjection": ["r_sph", "Theta_R"], "tolerance": [[0, 0.005], [0, 0]]},
         f"{AT}", "Theta_R in [0.0, 0.0] is a rotation tolerance of 0, which cannot be met"),
        ((*GOAL, "toleranceFrame"), ["nominal", "world", "nominal"], f"{AT}.tolerance[1] ('N_z')",
         "in the world frame is not supported"),
        ((*GOAL, "nominal"), [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]], f"{AT}.nominal",
         "expected a 4x4 matrix"),
        ((*GOAL, "nominal"), [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
         f"{AT}.nominal", "is not a rotation"),
        ((*GOAL, "nominal"), [[0.7071, -0.7071, 0, 0], [0.7071, 0.7071, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
         f"{AT}.nominal", "R^T R is 1.9e-05 off the identity, det R = 0.999981): write it to 9 digits"),
        ((*GOAL, "nominal"), translation(500, 0, 0), f"{AT}.nominal[0][3]", "within ±100"),
        (("header", "gravity"), [0, 0, -1.62], "header.gravity", "moirs-gym computes torques under [0.0, 0.0, -9.81]"),
        (("header", "ID"), DELETE, "header.ID", "required field is missing"),
        # An empty ID names a task without a taskName: it was blamed on the taskName the file did not have.
        (("header",), {k: v for k, v in CELL["header"].items() if k != "taskName"} | {"ID": ""}, "header.ID",
         "expected a non-empty ID when there is no taskName (the task's name), got ''"),
        (("header", "author"), [["nested"]], "header.author", "expected at most 100 strings"),
        (("header", "timeStepSize"), 0, "header.timeStepSize", "must be > 0"),
        (("header", "tags"), ["moirs-gym:colour=1"], "header.tags[0] ('moirs-gym:colour=1')", "unknown moirs-gym tag"),
        (("header", "tags"), ["moirs-gym:safety_margin=-1"], "header.tags (moirs-gym:safety_margin)",
         "as moirs-gym safety_margin: must be >= 0"),
        (("objects",), [{"ID": "part", "collision": []}], "objects", "CoBRA objects are not supported"),
        (("constraints", 1), {"type": "endEffector", "v_max": 1.0}, "constraints[1].type",
         "constraint type 'endEffector' is not supported"),
        (("constraints",), [*CELL["constraints"], {"type": "allGoalsFulfilledInOrder", "order": ["drop"]}],
         "constraints[5].order", "names no goal: 'drop'"),
        (("constraints",), [*CELL["constraints"], CELL["constraints"][0]], "constraints[5]",
         "a second basePlacement constraint"),
        (("obstacles", 0, "collision", 0, "type"), "capsule", "obstacles[0] (ID 'tray').collision[0].type",
         "expected box, cylinder, sphere or mesh"),
        (("obstacles", 0, "collision", 0, "parameters", "file"), "meshes/gone.stl",
         "obstacles[0] (ID 'tray').collision[0]", "as moirs-gym obstacles[0].file: no such mesh file"),
        (("goals",), [], "goals", "no goals"),
        # Our count limits named our fields (tsls, obstacles), which a CoBRA file does not have.
        (("goals",), [{**CELL["goals"][0], "ID": str(i)} for i in range(33)], "goals",
         "as moirs-gym tsls: 33 TSLs; a task has at most 32"),
        (("obstacles",), [{"ID": str(i), "collision": [{"type": "sphere", "parameters": {"r": 0.01}}]}
                          for i in range(257)],
         "obstacles[].collision", "as moirs-gym obstacles: 257 obstacles; a task has at most 256"),
        # A base's tolerance was read unchecked: a number, or a projection that is no string, was a TypeError.
        (("constraints", 0, "pose", "tolerance"), 0, "constraints[0].pose.tolerance", "expected a list, got 0"),
        (("constraints", 0, "pose", "toleranceProjection"), "r_sph", "constraints[0].pose.toleranceProjection",
         "expected a list, got 'r_sph'"),
        (("constraints", 0, "pose"), {"nominal": translation(0, 0, 0), "toleranceProjection": [7],
         "tolerance": [[0, 0.1]]}, "constraints[0].pose.toleranceProjection[0]", "expected a string, got 7"),
        (("constraints", 0, "pose"), {"nominal": translation(0, 0, 0), "toleranceProjection": ["r_sph"],
         "tolerance": [[0, 0.1], [0, 0.1]]}, "constraints[0].pose.tolerance", "2 intervals for 1 projections"),
        (("constraints", 0, "pose"), {"nominal": translation(0, 0, 0), "toleranceProjection": ["r_sph"],
         "tolerance": [0.1]}, "constraints[0].pose.tolerance[0]", "expected [lower, upper], got 0.1"),
    ],
)  # fmt: skip
def test_what_cannot_be_mapped_is_an_error_naming_the_cobra_element(tmp_path, path, value, field, text):
    write_mesh(tmp_path, closed=False)
    with pytest.raises(TaskError) as e:
        import_task(write_cell(tmp_path, _with(path, value)))
    assert e.value.field == field and text in e.value.message, str(e.value)


@pytest.mark.parametrize(
    "content, text",
    [
        ('{"header": {"ID": "a", "ID": "b"}, "goals": []}', "duplicate key 'ID'"),
        ('{"header": {"ID": NaN}, "goals": []}', "NaN is not a number a task may hold"),
        ('{"header": ', "is not valid JSON"),
        ("[" * 100_000 + "]" * 100_000, "nested too deep"),
    ],
)
def test_a_bad_json_file_is_a_file_error(tmp_path, content, text):
    path = tmp_path / "t.json"
    path.write_text(content)
    with pytest.raises(TaskError, match=text) as e:
        import_task(path)
    assert e.value.field == "file"


def _goal(projections: list[str], tolerance: list[list[float]], nominal=None, **extra) -> dict:
    pose = {
        "nominal": nominal or translation(0.3, 0.1, 0.4),
        "toleranceProjection": projections,
        "tolerance": tolerance,
    }
    return {"ID": str(len(projections)), "type": "reach", "goalPose": pose, **extra}


def _import(goals: list[dict], tmp_path: Path, **doc) -> tuple:
    d = {"header": {"ID": "t", "taskName": "t"}, "goals": goals, **doc}
    return cobra_to_task(d, tmp_path / "t.json")


def test_tolerance_mapping(tmp_path):
    # r_sph is the position tolerance; Theta_R a pose TSL's angle.
    task, notes = _import([_goal(["r_sph", "Theta_R"], [[0, 0.004], [-0.05, 0.05]])], tmp_path)
    assert task.tsls[0].mode == "pose" and task.tolerance_position == 0.004
    assert task.tolerance_angle_deg == pytest.approx(math.degrees(0.05), abs=1e-9) and notes == []
    # An asymmetric Theta_R: Timor accepts angles up to max(upper, -lower).
    task, _ = _import([_goal(["r_sph", "Theta_R"], [[0, 0.004], [-0.02, 0.06]])], tmp_path)
    assert task.tolerance_angle_deg == pytest.approx(math.degrees(0.06), abs=1e-9)
    # No rotation tolerance, or a free one: a position TSL.
    for goal in (_goal(["r_sph"], [[0, 0.01]]), _goal(["r_sph", "Theta_R"], [[0, 0.01], [-3.14159265, 3.14159265]])):
        task, _ = _import([goal], tmp_path)
        assert task.tsls[0].mode == "position"
    # N_z >= c with a free Theta_R: an axis TSL, angle 2 acos(c).
    task, _ = _import([_goal(["r_sph", "N_z"], [[0, 0.01], [math.cos(math.radians(2.5)), 1]])], tmp_path)
    assert task.tsls[0].mode == "axis" and task.tolerance_angle_deg == 5.0
    # x/y/z boxes and r_cyl: the largest ball inside, noted as stricter.
    task, notes = _import([_goal(["x", "y", "z"], [[-0.01, 0.02], [-0.03, 0.03], [-0.02, 0.008]])], tmp_path)
    assert task.tolerance_position == 0.008 and "largest ball inside" in notes[0]
    task, notes = _import([_goal(["r_cyl", "z"], [[0, 0.006], [-0.01, 0.01]])], tmp_path)
    assert task.tolerance_position == 0.006 and "r_cyl/z" in notes[0]
    # One tolerance per task: the tightest goal's; above our cap it is lowered to it.
    task, notes = _import([_goal(["r_sph"], [[0, 0.01]]), {**_goal(["r_sph"], [[0, 0.003]]), "ID": "b"}], tmp_path)
    assert task.tolerance_position == 0.003 and any("tightest" in n for n in notes)
    task, notes = _import([_goal(["r_sph"], [[0, 0.5]])], tmp_path)
    assert task.tolerance_position == 0.1 and any("lowered" in n for n in notes)


def test_cobra_defaults_and_what_is_noted(tmp_path):
    base = {"type": "basePlacement", "pose": {"nominal": translation(0.2, 0, 0.5), "toleranceProjection": ["x"],
                                              "tolerance": [[-0.1, 0.1]]}}  # fmt: skip
    task, notes = _import([_goal(["r_sph"], [[0, 0.01]], type="at")], tmp_path, constraints=[base, None, {}])
    # CoBRA has no floor, safety margin or payload: a collision is contact, the cell is its obstacles.
    assert (task.floor, task.safety_margin, task.payload_kg, task.conventional_only) == (False, 0.0, 0.0, False)
    assert task.base_position == (0.2, 0.0, 0.5)
    assert any("'at' goals" in n for n in notes) and any("base stands at the nominal pose" in n for n in notes)


def test_primitive_obstacles_keep_their_sizes_and_poses(tmp_path):
    """Box edges, sphere and cylinder radii and lengths as CoBRA writes them; the pose's rotation."""
    turned = [[0, -1, 0, 1.0], [1, 0, 0, 0.5], [0, 0, 1, 0.2], [0, 0, 0, 1]]  # 90 degrees about z
    geometries = [
        {"type": "box", "parameters": {"x": 0.2, "y": 0.4, "z": 0.6}, "pose": turned},
        {"type": "sphere", "parameters": {"r": 0.1}, "pose": translation(-1, 0, 0.3)},
        {"type": "cylinder", "parameters": {"r": 0.05, "z": 0.5}, "pose": translation(0, 1, 0.3)},
        {"type": "cylinder", "parameters": {"radius": 0.06, "length": 0.4}},
        # Timor reads each of r/radius and z/length on its own; the mixed spelling was refused.
        {"type": "cylinder", "parameters": {"r": 0.07, "length": 0.3}},
    ]
    task, _ = _import([_goal(["r_sph"], [[0, 0.01]])], tmp_path, obstacles=[{"ID": "o", "collision": geometries}])
    box, sphere, *cylinders = task.obstacles
    assert (box.type, box.size, box.center, box.rpy_deg) == ("box", (0.2, 0.4, 0.6), (1.0, 0.5, 0.2), (0.0, 0.0, 90.0))
    assert (sphere.type, sphere.radius, sphere.center) == ("sphere", 0.1, (-1.0, 0.0, 0.3))
    assert [(c.type, c.radius, c.length) for c in cylinders] == [("cylinder", 0.05, 0.5), ("cylinder", 0.06, 0.4),
                                                                 ("cylinder", 0.07, 0.3)]  # fmt: skip
    assert cylinders[0].center == (0.0, 1.0, 0.3) and cylinders[1].center == (0.0, 0.0, 0.0)


def test_order_constraint_must_follow_the_goals(tmp_path):
    goals = [_goal(["r_sph"], [[0, 0.01]]), {**_goal(["r_sph"], [[0, 0.01]]), "ID": "b"}]
    ok = {"type": "allGoalsFulfilledInOrder", "order": ["1", "b"]}
    assert len(_import(goals, tmp_path, constraints=[ok])[0].tsls) == 2
    with pytest.raises(TaskError, match="differs from the goals' order"):
        _import(goals, tmp_path, constraints=[{**ok, "order": ["b", "1"]}])
    # Integer IDs are taken as Timor takes them, as strings.
    numbered = [{**goals[0], "ID": 7}, {**goals[1], "ID": 8}]
    assert len(_import(numbered, tmp_path, constraints=[{**ok, "order": [7, 8]}])[0].tsls) == 2


def test_a_return_visits_its_goal_again_and_a_pause_adds_no_tsl(tmp_path):
    """CoBRA's returnTo (the joint state of an earlier goal, or of the start) is a repeated TSL, which an arm takes
    with one configuration; a pause stands still, which the path does at every TSL."""
    a, b = _goal(["r_sph"], [[0, 0.01]], translation(0.3, 0.1, 0.4)), _goal(["r_sph"], [[0, 0.01]])
    b = {**b, "ID": "b", "goalPose": {**b["goalPose"], "nominal": translation(0.2, -0.3, 0.5)}}
    back = {"ID": "back", "type": "returnTo", "returnToGoal": "b"}
    wait = {"ID": "wait", "type": "pause", "duration": 0.4}
    order = {"type": "allGoalsFulfilledInOrder", "order": ["1", "b", "back"]}  # Timor's samples leave pauses out
    task, notes = _import([a, b, wait, back, {"ID": "home", "type": "returnTo"}], tmp_path, constraints=[order])
    assert [t.position for t in task.tsls] == [(0.3, 0.1, 0.4), (0.2, -0.3, 0.5), (0.2, -0.3, 0.5), (0.3, 0.1, 0.4)]
    assert task.repeats() == [[0, 3], [1, 2]]
    assert "goals[2] (ID 'wait'): a pause of 0.4 s adds no TSL; the path rests at every TSL" in notes
    assert "goals[4] (ID 'home'): returns to the start of the motion, which is the first TSL in moirs-gym" in notes
    # Exported, a repeated TSL is a return to its first visit; imported again, the same task.
    doc, _ = task_to_cobra(task, tmp_path / "out.json")
    assert [g["type"] for g in doc["goals"]] == ["reach", "reach", "returnTo", "returnTo"]
    assert [g.get("returnToGoal") for g in doc["goals"]] == [None, None, "2", "1"]
    assert cobra_to_task(doc, tmp_path / "out.json")[0].key() == task.key()
    for goals, field, text in [
        ([a, {**back, "returnToGoal": "later"}, {**b, "ID": "later"}], "goals[1] (ID 'back').returnToGoal",
         "names no earlier reach, at or returnTo goal: 'later'"),
        ([a, wait, {**back, "returnToGoal": "wait"}], "goals[2] (ID 'back').returnToGoal",
         "names no earlier reach, at or returnTo goal: 'wait'"),
        ([{"ID": "home", "type": "returnTo"}, a], "goals[0] (ID 'home')", "a return to the start before any reach"),
        ([a, {**wait, "duration": 0}], "goals[1] (ID 'wait').duration", "expected a number > 0, got 0"),
        ([a, {"ID": "wait", "type": "pause"}], "goals[1] (ID 'wait').duration", "required field is missing"),
        ([wait], "goals", "no reach or at goal"),
    ]:  # fmt: skip
        with pytest.raises(TaskError) as e:
            _import(goals, tmp_path)
        assert e.value.field == field and text in str(e.value), str(e.value)


def test_meshes_are_found_in_the_package_folder_of_a_namespaced_id(tmp_path):
    """A CoBRA task is stored as <package>/<ID>.json; its mesh files are relative to <package>."""
    write_mesh(tmp_path / "pkg", closed=False)
    doc = _with(("header", "ID"), "cells/tray")
    doc["obstacles"][0]["collision"][0]["parameters"]["file"] = "package://meshes/tray.stl"
    task, _ = import_task(write_cell(tmp_path / "pkg" / "cells", doc, "tray.json"))
    assert Path(task.obstacles[0].file) == tmp_path / "pkg" / "meshes" / "tray.stl"
    # Exported where its ID fits the path, the ID is kept; elsewhere the file's name is the ID.
    assert task_to_cobra(task, tmp_path / "pkg" / "cells" / "tray.json")[0]["header"]["ID"] == "cells/tray"
    assert task_to_cobra(task, tmp_path / "x" / "mine.json")[0]["header"]["ID"] == "mine"


def test_export_carries_what_cobra_cannot_say_in_tags(tmp_path):
    task = task_from_dict(
        {
            "name": "tagged",
            "description": "a cell of ours",
            "extra": {"owner": "line 4"},
            "tolerance": {"position": 0.002, "angle_deg": 7.5},
            "safety_margin": 0.03,
            "payload_kg": 1.5,
            "floor": False,
            "conventional_only": True,
            "tsls": [{"position": [0.3, 0, 0.4]}],
        }
    )
    doc, notes = task_to_cobra(task, tmp_path / "tagged.json")
    assert doc["header"]["tags"] == [
        "moirs-gym:safety_margin=0.03",
        "moirs-gym:payload_kg=1.5",
        "moirs-gym:floor=false",
        "moirs-gym:conventional_only=true",
        "moirs-gym:tolerance.angle_deg=7.5",  # no goal carries the angle: only position TSLs
    ]
    assert doc["goals"][0]["goalPose"]["toleranceProjection"] == ["r_sph"]
    assert any("header tags" in n for n in notes)
    assert "description, extra.owner: not written, as CoBRA has no place for them" in notes
    alone = task_from_dict({"name": "described", "description": "mine", "tsls": [{"position": [0.3, 0, 0.4]}]})
    assert "description: not written, as CoBRA has no place for it" in task_to_cobra(alone, tmp_path / "d.json")[1]
    assert cobra_to_task(json.loads(json.dumps(doc)), tmp_path / "tagged.json")[0].key() == task.key()


def test_export_header_has_the_lists_the_schema_requires(tmp_path):
    """TaskSchema.json requires author, affiliation and email, each with at least one item, emails
    being addresses: a task of our own has no header to carry them, so export writes moirs-gym's."""
    header = task_to_cobra(load_task(CASES[0]), tmp_path / "case.json")[0]["header"]
    for key in ("author", "affiliation", "email"):
        assert len(header[key]) >= 1 and all(isinstance(x, str) for x in header[key]), (key, header[key])
    assert all(re.fullmatch(r"[^@\s]+@[^@\s]+\.[^@\s]+", x) for x in header["email"]), header["email"]


def test_an_unevenly_scaled_mesh_exports_with_a_note(tmp_path):
    write_mesh(tmp_path / "cell", closed=False)
    task, _ = import_task(write_cell(tmp_path / "cell"))
    d = task.to_dict(base_dir=tmp_path / "cell")
    d["obstacles"][0]["scale"] = [0.001, 0.002, 0.001]
    uneven = task_from_dict(d, base_dir=tmp_path / "cell")
    doc, notes = task_to_cobra(uneven, tmp_path / "cell" / "uneven.json")
    assert doc["obstacles"][0]["collision"][0]["parameters"]["scale"] == [0.001, 0.002, 0.001]
    assert any(n.startswith("obstacle [0]: a mesh scaled unevenly") for n in notes), notes
    assert not any("unevenly" in n for n in task_to_cobra(task, tmp_path / "cell" / "even.json")[1])


def test_task_command_output_rules(tmp_path, capsys):
    case = str(CASES[0])
    assert call(["task", "export", case, "--out", str(tmp_path / "a.yaml")]) == 2
    assert "expected a file ending in .json" in capsys.readouterr().err
    (tmp_path / "a.json").write_text("mine")
    assert call(["task", "export", case, "--out", str(tmp_path / "a.json")]) == 2
    assert "file exists; pass --overwrite" in capsys.readouterr().err and (tmp_path / "a.json").read_text() == "mine"
    assert call(["task", "export", case, "--out", str(tmp_path / "a.json"), "--overwrite"]) == 0
    assert call(["task", "import", str(tmp_path / "a.json"), "--out", str(tmp_path / "b.json")]) == 2
    assert "expected a file ending in .yaml or .yml" in capsys.readouterr().err


def test_a_cobra_file_given_as_a_task_names_the_import_command(tmp_path, capsys):
    exported = tmp_path / "cell.json"
    assert call(["task", "export", str(ROOT / "envs" / "case_I_A.yaml"), "--out", str(exported)]) == 0
    capsys.readouterr()
    assert call(["evaluate", "H1-H2-L3(S1)", "--task", str(exported)]) == 2
    err = capsys.readouterr().err
    assert "this is a CoBRA/Timor task file; convert it with `moirs-gym task import" in err, err
