"""Task files (SPEC §4): validation errors name the field and the value; the case studies load."""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from edits import DELETE, with_item

from moirs_gym.task import TSL, Obstacle, Task, TaskError, load_task, save_task, task_from_dict, unreachable_tsl

ENVS = Path(__file__).resolve().parents[1] / "envs"
CASES = ["case_I_A", "case_I_B", "case_II_A", "case_II_B", "case_III"]

GOOD: dict[str, Any] = {
    "name": "t",
    "tsls": [
        {"position": [0.1, 0.6, 0.5]},
        {"position": [0.3, 0.0, 0.55], "rpy_deg": [0, 90, 0], "mode": "axis"},
    ],
    "obstacles": [
        {"type": "box", "center": [0.3, 0.3, 0.05], "size": [0.1, 0.1, 0.1]},
        {"type": "sphere", "center": [0.5, 0.0, 0.4], "radius": 0.05},
        {"type": "cylinder", "center": [0.2, -0.3, 0.3], "radius": 0.04, "length": 0.6},
    ],
}


# (id, path to change, new value, field named in the error, text the message must contain)
BAD_FIELDS = [
    ("missing-name", ("name",), DELETE, "name", "required"),
    ("empty-name", ("name",), "  ", "name", "'  '"),
    ("name-not-string", ("name",), 42, "name", "42"),
    ("missing-tsls", ("tsls",), DELETE, "tsls", "required"),
    ("empty-tsls", ("tsls",), [], "tsls", "[]"),
    ("tsls-not-list", ("tsls",), "abc", "tsls", "'abc'"),
    ("unknown-top-key", ("speed",), 3, "speed", "unknown key"),
    ("description-not-string", ("description",), ["a"], "description", "['a']"),
    ("unknown-tsl-key", ("tsls", 0, "orientation"), [0, 0, 0], "tsls[0].orientation", "unknown key"),
    ("tsl-not-mapping", ("tsls", 1), [0.1, 0.2, 0.3], "tsls[1]", "[0.1, 0.2, 0.3]"),
    ("tsl-missing-position", ("tsls", 0, "position"), DELETE, "tsls[0].position", "required"),
    ("bad-mode", ("tsls", 1, "mode"), "full", "tsls[1].mode", "'full'"),
    ("axis-without-rpy", ("tsls", 1, "rpy_deg"), DELETE, "tsls[1].rpy_deg", "'axis'"),
    ("position-two-numbers", ("tsls", 0, "position"), [0.1, 0.2], "tsls[0].position", "[0.1, 0.2]"),
    ("position-four-numbers", ("tsls", 0, "position"), [0, 0, 0, 0], "tsls[0].position", "[0, 0, 0, 0]"),
    ("position-nan", ("tsls", 0, "position", 1), float("nan"), "tsls[0].position[1]", "nan"),
    ("position-inf", ("tsls", 0, "position", 2), float("inf"), "tsls[0].position[2]", "inf"),
    ("position-string", ("tsls", 0, "position", 0), "0.1", "tsls[0].position[0]", "'0.1'"),
    ("position-bool", ("tsls", 0, "position", 0), True, "tsls[0].position[0]", "True"),
    ("rpy-string", ("tsls", 1, "rpy_deg"), "0 90 0", "tsls[1].rpy_deg", "'0 90 0'"),
    ("negative-safety-margin", ("safety_margin",), -0.01, "safety_margin", "-0.01"),
    ("negative-payload", ("payload_kg",), -1, "payload_kg", "-1"),
    ("tolerance-position-zero", ("tolerance",), {"position": 0}, "tolerance.position", "0"),
    ("tolerance-angle-negative", ("tolerance",), {"angle_deg": -3}, "tolerance.angle_deg", "-3"),
    ("tolerance-unknown-key", ("tolerance",), {"orientation": 3}, "tolerance.orientation", "unknown key"),
    ("base-unknown-key", ("base",), {"pos": [0, 0, 0]}, "base.pos", "unknown key"),
    ("base-position-short", ("base",), {"position": [0, 0]}, "base.position", "[0, 0]"),
    ("base-not-mapping", ("base",), [0, 0, 0], "base", "[0, 0, 0]"),
    ("floor-not-bool", ("floor",), "yes", "floor", "'yes'"),
    ("floor-int", ("floor",), 1, "floor", "1"),
    ("conventional-not-bool", ("conventional_only",), "true", "conventional_only", "'true'"),
    ("obstacles-not-list", ("obstacles",), {"type": "box"}, "obstacles", "{'type': 'box'}"),
    ("obstacle-not-mapping", ("obstacles", 0), "box", "obstacles[0]", "'box'"),
    ("box-without-size", ("obstacles", 0, "size"), DELETE, "obstacles[0].size", "required"),
    ("box-size-negative", ("obstacles", 0, "size"), [0.1, -0.1, 0.1], "obstacles[0].size[1]", "-0.1"),
    ("box-size-zero", ("obstacles", 0, "size"), [0.1, 0.1, 0], "obstacles[0].size[2]", "0"),
    ("box-with-radius", ("obstacles", 0, "radius"), 0.1, "obstacles[0].radius", "unknown key"),
    ("box-without-center", ("obstacles", 0, "center"), DELETE, "obstacles[0].center", "required"),
    ("sphere-radius-zero", ("obstacles", 1, "radius"), 0, "obstacles[1].radius", "0"),
    ("sphere-with-rpy", ("obstacles", 1, "rpy_deg"), [0, 0, 0], "obstacles[1].rpy_deg", "unknown key"),
    ("cylinder-without-length", ("obstacles", 2, "length"), DELETE, "obstacles[2].length", "required"),
    ("cylinder-length-negative", ("obstacles", 2, "length"), -0.6, "obstacles[2].length", "-0.6"),
    ("unknown-obstacle-type", ("obstacles", 1, "type"), "cone", "obstacles[1].type", "'cone'"),
    ("missing-obstacle-type", ("obstacles", 1, "type"), DELETE, "obstacles[1].type", "None"),
    ("unknown-obstacle-key", ("obstacles", 0, "colour"), "red", "obstacles[0].colour", "unknown key"),
    ("extra-not-mapping", ("extra",), [1, 2], "extra", "[1, 2]"),
    ("obstacles-left-empty", ("obstacles",), None, "obstacles", "expected a list (`[]` for none), got None"),
    ("obstacles-zero", ("obstacles",), 0, "obstacles", "got 0"),
    ("extra-left-empty", ("extra",), None, "extra", "got None"),
    # physical ranges and counts (docs/task-format.md "Limits")
    ("tolerance-1e308", ("tolerance",), {"position": 1e308}, "tolerance.position", "at most 0.1, got 1e+308"),
    ("angle-tolerance-over-180", ("tolerance",), {"angle_deg": 181}, "tolerance.angle_deg", "at most 180"),
    ("margin-400-digits", ("safety_margin",), 10**400, "safety_margin", "must be at most 1, got 1000"),
    ("payload-a-tonne", ("payload_kg",), 1000, "payload_kg", "at most 100"),
    ("position-far-away", ("tsls", 0, "position", 0), -101.0, "tsls[0].position[0]", "within ±100, got -101.0"),
    ("rpy-over-360", ("tsls", 1, "rpy_deg", 1), 400, "tsls[1].rpy_deg[1]", "within ±360"),
    ("box-kilometre", ("obstacles", 0, "size", 0), 1000, "obstacles[0].size[0]", "at most 100"),
    ("too-many-tsls", ("tsls",), [{"position": [0, 0, 0.5]}] * 33, "tsls", "33 TSLs; a task has at most 32"),
    ("too-many-obstacles", ("obstacles",), [{"type": "sphere", "center": [2, 2, 2], "radius": 0.1}] * 257,
     "obstacles", "at most 256"),
    ("name-two-lines", ("name",), "a\nb", "name", "one line"),
    ("name-too-long", ("name",), "n" * 201, "name", "at most 200 characters"),
    ("huge-value-cut-short", ("tsls",), "x" * 100_000, "tsls", "'xxxxx"),
]  # fmt: skip


@pytest.mark.parametrize(
    ("path", "value", "field", "text"), [b[1:] for b in BAD_FIELDS], ids=[b[0] for b in BAD_FIELDS]
)
def test_bad_task_field_names_field_and_value(path: tuple, value: Any, field: str, text: str):
    bad = with_item(GOOD, path, value)
    with pytest.raises(TaskError) as err:
        task_from_dict(bad)
    assert err.value.field == field, str(err.value)
    assert str(err.value).startswith(f"{field}: "), str(err.value)
    assert text in str(err.value), str(err.value)
    assert len(str(err.value)) < 300  # a huge value is quoted cut short


def test_good_task_is_accepted_with_spec_defaults():
    t = task_from_dict(GOOD)
    assert t.tolerance_position == 0.005 and t.tolerance_angle_deg == 3.0
    assert t.safety_margin == 0.01 and t.payload_kg == 0.0
    assert t.floor is True and t.conventional_only is False
    assert t.base_position == (0.0, 0.0, 0.0)
    assert [s.mode for s in t.tsls] == ["position", "axis"]
    assert [o.type for o in t.obstacles] == ["box", "sphere", "cylinder"]
    # rpy (0, 90, 0): the TSL's z axis is the world +x.
    assert np.allclose(t.tsls[1].rotation()[:, 2], [1.0, 0.0, 0.0])


def test_not_a_mapping_names_the_task():
    with pytest.raises(TaskError) as err:
        task_from_dict([GOOD])
    assert err.value.field == "task"


BAD_FILES = [
    # (file name, content or None for no file, field named, text the message must contain)
    ("nope.yaml", None, "file", "nope.yaml"),
    ("bad.yaml", "name: t\ntsls: [{position: [0, 0\n", "file", "not valid YAML/JSON: line 3, column 1: expected ','"),
    ("empty.yaml", "", "task", "None"),
    ("list.yaml", "- name: t\n", "task", "[{'name': 't'}]"),
    ("scalar.json", "42", "task", "42"),
    ("anchor.yaml", "name: &n t\ntsls: [{position: [0, 0, 1]}]\n", "file", "line 1: YAML anchors and aliases"),
    ("alias.yaml", "p: &p [0, 0, 1]\nname: t\ntsls: [{position: *p}]\n", "file", "aliases (& and *) are not"),
    ("merge.yaml", "name: t\ntsls: [{<<: {position: [0, 0, 1]}}]\n", "file", "line 2: YAML merge keys"),
    ("duplicate.yaml", "name: t\ntsls: [{position: [0, 0, 1]}]\nname: u\n", "file", "line 3: duplicate key 'name'"),
    ("deep.yaml", "[" * 40 + "]" * 40, "file", "nested more than 32 deep"),
    ("nodes.yaml", "[" + "0, " * 20_000 + "0]", "file", "more than 20000 YAML nodes"),
    ("large.yaml", "name: t\n" + "#" * (1 << 20), "file", "larger than the task-file limit of 1048576 bytes"),
    ("control.yaml", "name: t\x07\n", "file", "not valid YAML"),
    # YAML 1.2 integers, not PyYAML's 1.1: 1_0 is no 10 kg, 1:30 no 90
    ("underscore.yaml", "name: t\npayload_kg: 1_0\ntsls: [{position: [0.3, 0, 0.3]}]\n", "payload_kg", "'1_0'"),
    ("sexagesimal.yaml", "name: t\nsafety_margin: 1:30\ntsls: [{position: [0, 0, 1]}]\n", "safety_margin", "1:30"),
    # and a !!bool tag does not bring back YAML 1.1's "no" for False
    ("tagged.yaml", "name: t\nfloor: !!bool no\ntsls: [{position: [0, 0, 1]}]\n", "file", "'no' tagged !!bool"),
]


@pytest.mark.parametrize(("name", "content", "field", "text"), BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_bad_task_file(tmp_path: Path, name: str, content: str | None, field: str, text: str):
    p = tmp_path / name
    if content is not None:
        p.write_text(content)
    with pytest.raises(TaskError) as err:
        load_task(p)
    assert err.value.field == field and text in str(err.value), str(err.value)
    assert "<unicode string>" not in str(err.value)


@pytest.mark.parametrize(
    ("text", "field", "value"), [(".nan", "[1]", "nan"), (".inf", "[1]", "inf"), ("-.inf", "[1]", "-inf")]
)
def test_yaml_nan_and_inf_positions(tmp_path: Path, text: str, field: str, value: str):
    p = tmp_path / "nan.yaml"
    p.write_text(f"name: t\ntsls:\n  - {{position: [0.1, {text}, 0.2]}}\n")
    with pytest.raises(TaskError) as err:
        load_task(p)
    assert err.value.field == f"tsls[0].position{field}" and value in str(err.value)


def test_a_file_not_in_utf8_names_the_byte(tmp_path: Path):
    p = tmp_path / "latin1.yaml"
    p.write_bytes("name: caf\xe9\ntsls: [{position: [0, 0, 1]}]\n".encode("latin-1"))
    with pytest.raises(TaskError, match=r"is not UTF-8 text \(byte 9 is 0xe9\)"):
        load_task(p)


def test_a_result_of_moirs_gym_given_as_the_task_says_so(tmp_path: Path):
    """A design.json, path.json or `evaluate --json` output passed as --task was 'composition: unknown key'."""
    from moirs_gym.evaluator import evaluate

    result = tmp_path / "design.json"
    result.write_text(json.dumps(evaluate("H1-H2(45)-L3(45,S1)", "case-II-A").to_dict()))
    with pytest.raises(TaskError, match=r"^composition: this is a result of moirs-gym for the task 'case-II-A', not a"):
        load_task(result)


def test_unknown_non_string_key(tmp_path: Path):
    p = tmp_path / "keys.yaml"
    p.write_text("name: t\ntsls: [{position: [0, 0, 1]}]\n1: x\nzz: y\n")
    with pytest.raises(TaskError) as err:
        load_task(p)
    assert "unknown key" in str(err.value) and err.value.field in ("1", "zz")


def test_json_task_file(tmp_path: Path):
    p = tmp_path / "t.json"
    p.write_text(json.dumps(GOOD))
    assert load_task(p) == task_from_dict(GOOD)


def test_numbers_as_json_writes_them(tmp_path: Path):
    """1e-05 (json.dump's way) and 1e-3 are numbers, as in JSON and YAML 1.2 (PyYAML's YAML 1.1 reads strings)."""
    d = {**GOOD, "safety_margin": 1e-05, "tsls": [{"position": [0.35, 1e-05, 0.35]}]}
    p = tmp_path / "t.json"
    p.write_text(json.dumps(d))
    assert "1e-05" in p.read_text()
    assert load_task(p) == task_from_dict(d)
    p = tmp_path / "t.yaml"
    p.write_text("name: t\nsafety_margin: 1e-3\ntolerance: {position: 2E-3}\ntsls: [{position: [0.35, 0.25, 1.0e0]}]\n")
    t = load_task(p)
    assert (t.safety_margin, t.tolerance_position, t.tsls[0].position[2]) == (0.001, 0.002, 1.0)


@pytest.mark.parametrize("word", ["no", "off", "yes", "on", "n"])
def test_only_true_and_false_are_booleans(tmp_path: Path, word: str):
    """YAML 1.1's other booleans are refused, not read as a silent True or False."""
    p = tmp_path / "t.yaml"
    p.write_text(f"name: t\nfloor: {word}\ntsls: [{{position: [0.35, 0.25, 0.35]}}]\n")
    with pytest.raises(TaskError) as err:
        load_task(p)
    assert err.value.field == "floor" and f"got {word!r}" in str(err.value), str(err.value)
    p.write_text(f"name: {word}\nfloor: False\ntsls: [{{position: [0.35, 0.25, 0.35]}}]\n")
    t = load_task(p)
    assert t.name == word and t.floor is False


@pytest.mark.parametrize(
    ("obstacle", "inside", "outside"),
    [
        ({"type": "box", "center": [0.3, 0.3, 0.3], "size": [0.2, 0.1, 0.1]}, [0.39, 0.3, 0.3], [0.41, 0.3, 0.3]),
        (
            {"type": "box", "center": [0.3, 0.3, 0.3], "size": [0.2, 0.1, 0.1], "rpy_deg": [0, 0, 90]},
            [0.3, 0.39, 0.3],
            [0.39, 0.3, 0.3],
        ),
        ({"type": "sphere", "center": [0.3, 0.3, 0.3], "radius": 0.1}, [0.36, 0.36, 0.3], [0.38, 0.38, 0.3]),
        (
            {"type": "cylinder", "center": [0.3, 0.3, 0.3], "radius": 0.05, "length": 0.4},
            [0.3, 0.34, 0.49],
            [0.3, 0.34, 0.51],
        ),
    ],
    ids=["box", "turned-box", "sphere", "cylinder"],
)
def test_a_tsl_inside_an_obstacle_is_found_unreachable(obstacle: dict, inside: list, outside: list):
    """No arm reaches a TSL inside a solid: named with the obstacle (a design run refuses it up front)."""
    base = {"name": "t", "obstacles": [{"type": "box", "center": [-0.5, -0.5, 0.1], "size": [0.1] * 3}, obstacle]}
    error = unreachable_tsl(task_from_dict({**base, "tsls": [{"position": [0.1, 0.6, 0.5]}, {"position": inside}]}))
    assert error.field == "tsls[1].position" and "inside obstacles[1]" in str(error), str(error)
    assert unreachable_tsl(task_from_dict({**base, "tsls": [{"position": outside}]})) is None


def test_a_tsl_beyond_any_arms_reach_from_the_base_is_unreachable():
    """A TSL farther from the base than the library's longest arm reaches (e.g. in millimetres) is named."""
    from moirs_gym.kinematics import library_reach

    far = round(library_reach() + 0.05, 2)
    d = {"name": "t", "base": {"position": [1.0, 0.0, 0.0]}, "tsls": [{"position": [0.3, 0.0, 0.3]}]}
    assert unreachable_tsl(task_from_dict(d)) is None
    error = unreachable_tsl(task_from_dict({**d, "tsls": [*d["tsls"], {"position": [1.0 + far, 0.0, 0.0]}]}))
    assert error.field == "tsls[1].position" and f"{far:.3g} m from the base" in str(error), str(error)
    near = {**d, "tsls": [{"position": [1.0 + far - 0.1, 0.0, 0.05]}]}
    assert unreachable_tsl(task_from_dict(near)) is None  # measured from the base, not the origin


def test_a_tsl_below_the_floor_is_unreachable_unless_there_is_no_floor():
    d = {"name": "t", "tsls": [{"position": [0.3, 0.2, -0.05]}]}
    error = unreachable_tsl(task_from_dict(d))
    assert error.field == "tsls[0].position" and "below the floor" in str(error)
    assert unreachable_tsl(task_from_dict({**d, "floor": False})) is None


def test_tool0_lies_on_the_arms_last_part_whatever_the_last_module():
    """The premise of refusing a TSL near a surface: the part that carries tool0 reaches it."""
    from moirs_gym.design import Design
    from moirs_gym.env import ACTION_GENES
    from moirs_gym.kinematics import build_chain, forward

    checked = 0
    for gene in ACTION_GENES:
        design = Design.parse(f"H1-{gene.format()}")
        chain = build_chain(design)
        frames = forward(chain, np.zeros(chain.dof))
        tool = frames.tool[:3, 3]
        gaps = []
        for part in (p for p in chain.parts if p.module == chain.dof - 1):
            pose = frames.part_frame(part)
            for prim in part.primitives:
                local = pose[:3, :3].T @ (tool - pose[:3, 3]) - np.asarray(prim.origin)
                if prim.kind == "box":
                    gaps.append(np.linalg.norm(np.maximum(np.abs(local) - np.asarray(prim.size) / 2, 0.0)))
                else:
                    radial = max(np.hypot(local[0], local[1]) - prim.radius, 0.0)
                    gaps.append(np.hypot(radial, max(abs(local[2]) - prim.length / 2, 0.0)))
        assert min(gaps) < 1e-9, design.format()
        checked += 1
    assert checked == len(ACTION_GENES)


@pytest.mark.parametrize(
    "obstacle",
    [
        {"type": "box", "center": [0.4, 0.0, 0.2], "size": [0.2, 0.2, 0.2]},
        {"type": "box", "center": [0.4, 0.0, 0.2], "size": [0.2, 0.2, 0.2], "rpy_deg": [0, 0, 30]},
        {"type": "sphere", "center": [0.4, 0.0, 0.2], "radius": 0.1},
        {"type": "cylinder", "center": [0.4, 0.0, 0.2], "radius": 0.1, "length": 0.2},
    ],
    ids=["box", "turned-box", "sphere", "cylinder"],
)
def test_a_tsl_nearer_a_surface_than_the_margin_allows_is_unreachable(obstacle: dict):
    """Every arm's last part reaches tool0, which ends within tolerance_position of the TSL: nearer than
    safety_margin - tolerance_position (5 mm by default) it comes within the margin. A TSL on a table top."""

    def task(z: float, **kw) -> Task:
        return task_from_dict({"name": "t", "tsls": [{"position": [0.4, 0.0, z]}], "obstacles": [obstacle], **kw})

    error = unreachable_tsl(task(0.302))
    assert error.field == "tsls[0].position", str(error)
    assert "is 2.0 mm from obstacles[0]" in str(error) and "needs at least 5 mm" in str(error), str(error)
    assert unreachable_tsl(task(0.306)) is None
    assert unreachable_tsl(task(0.302, safety_margin=0.005)) is None  # 5 mm margin, 5 mm tolerance: 0 mm
    floor = task_from_dict({"name": "t", "tsls": [{"position": [0.4, 0.0, 0.003]}]})
    assert "is 3.0 mm from the floor" in str(unreachable_tsl(floor))


def test_obstacle_distance_is_the_euclidean_distance_to_the_solid():
    box = task_from_dict(
        {
            "name": "t",
            "tsls": [{"position": [1, 1, 1]}],
            "obstacles": [{"type": "box", "center": [0, 0, 0], "size": [2, 2, 2]}],
        }
    ).obstacles[0]
    assert box.distance((2.0, 2.0, 1.0)) == pytest.approx(np.sqrt(2))  # off an edge, not an axis gap
    assert box.distance((0.5, 0.0, 0.0)) == 0.0
    cylinder = task_from_dict(
        {
            "name": "t",
            "tsls": [{"position": [1, 1, 1]}],
            "obstacles": [{"type": "cylinder", "center": [0, 0, 0], "radius": 1, "length": 2, "rpy_deg": [90, 0, 0]}],
        }
    ).obstacles[0]
    assert cylinder.distance((0.0, 0.9, 0.0)) == 0.0  # turned: its axis along y
    assert cylinder.distance((0.0, 0.0, 2.0)) == pytest.approx(1.0)
    assert cylinder.distance((0.0, 3.0, 2.0)) == pytest.approx(np.sqrt(5))  # 2 past the cap, 1 off the side


def test_a_date_like_name_stays_a_string(tmp_path: Path):
    p = tmp_path / "t.yaml"
    p.write_text("name: 2024-01-01\ntsls: [{position: [0.35, 0.25, 0.35]}]\n")
    assert load_task(p).name == "2024-01-01"


@pytest.mark.parametrize("case", CASES)
def test_case_files_load(case: str):
    t = load_task(ENVS / f"{case}.yaml")
    assert t.name == case.replace("_", "-")
    assert t.description
    assert t.tolerance_position == 0.005 and t.safety_margin == 0.01 and t.payload_kg == 0.0
    assert t.base_position == (0.0, 0.0, 0.0)
    assert t.obstacles


@pytest.mark.parametrize("case", CASES)
def test_a_case_study_loads_by_its_name_from_any_folder(case: str, tmp_path: Path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    name = case.replace("_", "-")
    assert load_task(name) == load_task(Path(name)) == load_task(ENVS / f"{case}.yaml")


def test_a_mistyped_case_name_lists_the_cases():
    with pytest.raises(TaskError, match=r"no such task file: 'case-I-C' \(nor a case study: case-I-A, .*case-III\)"):
        load_task("case-I-C")
    with pytest.raises(TaskError, match=r"no such task file: 'missing.yaml'$"):
        load_task("missing.yaml")


@pytest.mark.parametrize(
    ("name", "meant"), [("case-ii-a", "case-II-A"), ("CASE-III", "case-III"), ("Case-i-b", "case-I-B")]
)
def test_a_case_name_in_the_wrong_case_is_refused_naming_the_right_one(name: str, meant: str):
    with pytest.raises(TaskError, match=rf"^file: no such task file: '{name}'; did you mean {meant}\?$"):
        load_task(name)


@pytest.mark.parametrize("case", CASES)
def test_case_round_trips(case: str, tmp_path: Path):
    t = load_task(ENVS / f"{case}.yaml")
    again = task_from_dict(t.to_dict())
    assert again == t and again.extra == t.extra and again.key() == t.key()
    save_task(t, tmp_path / "t.yaml")
    assert load_task(tmp_path / "t.yaml") == t


def _box_distance(p: np.ndarray, o) -> float:
    return float(np.linalg.norm(np.maximum(np.abs(p - np.asarray(o.center)) - np.asarray(o.size) / 2, 0.0)))


def _cyl_distance(p: np.ndarray, o) -> float:
    d = p - np.asarray(o.center)
    return math.hypot(max(math.hypot(d[0], d[1]) - o.radius, 0.0), max(abs(d[2]) - o.length / 2, 0.0))


@pytest.mark.parametrize("case", CASES)
def test_case_tsls_are_clear_of_obstacles(case: str):
    t = load_task(ENVS / f"{case}.yaml")
    points = [s.position for s in t.tsls] + [s["position"] for s in t.extra.get("verify_tsls", [])]
    for p in map(np.asarray, points):
        for o in t.obstacles:
            assert o.rpy_deg == (0.0, 0.0, 0.0)
            dist = _box_distance(p, o) if o.type == "box" else _cyl_distance(p, o)
            assert dist >= 0.05, (case, p, o)


def test_case_I_A_and_I_B_share_the_cell_and_II_B_and_III_the_farm():
    a, b = load_task(ENVS / "case_I_A.yaml"), load_task(ENVS / "case_I_B.yaml")
    assert a.obstacles == b.obstacles
    assert [s.position for s in a.tsls] == [(0.1, 0.6, 0.5), (0.4, 0.6, 0.4), (0.6, -0.1, 0.3), (0.4, -0.2, 0.1)]
    assert all(s.mode == "position" for s in a.tsls)
    assert [s.position for s in b.tsls] == [(0.3, 0.0, 0.55), (0.4, 0.2, 0.3)]
    assert all(s.mode == "axis" and s.rpy_deg == (0, 90, 0) for s in b.tsls)
    assert all(o.type == "box" and o.size == (0.1, 0.1, 0.1) for o in a.obstacles)
    farm_a, farm_b, iii = (load_task(ENVS / f"{c}.yaml") for c in ("case_II_A", "case_II_B", "case_III"))
    assert farm_a.obstacles == farm_b.obstacles == iii.obstacles
    assert iii.tsls == farm_b.tsls and iii.conventional_only and not farm_b.conventional_only
    assert len(farm_a.tsls) == 2 and len(farm_a.extra["verify_tsls"]) == 4
    assert len(farm_b.tsls) == 3 and all(s.mode == "axis" for s in farm_b.tsls)


def test_task_dict_round_trip_and_key():
    t = task_from_dict(GOOD)
    assert task_from_dict(t.to_dict()) == t
    assert t.key() == task_from_dict(yaml.safe_load(yaml.safe_dump(t.to_dict()))).key()
    moved = task_from_dict(with_item(GOOD, ("tsls", 0, "position"), [0.1, 0.6, 0.51]))
    assert moved.key() != t.key()
    assert task_from_dict({**GOOD, "description": "other"}).key() == t.key()


def test_a_position_mode_tsls_ignored_rpy_does_not_change_the_key():
    plain = Task(name="t", tsls=(TSL((0.3, 0.0, 0.4)),))
    assert plain.key() == "53e6f1bf96044952"  # as before: no shipped task's key (its references, caches) moves
    turned = Task(name="t", tsls=(TSL((0.3, 0.0, 0.4), (0.0, 90.0, 0.0)),))
    assert turned.key() == plain.key() and turned.to_dict() != plain.to_dict()  # the file keeps what it said
    axis = [
        Task(name="t", tsls=(TSL((0.3, 0.0, 0.4), rpy, "axis"),)).key() for rpy in ((0.0, 90.0, 0.0), (0.0, 0.0, 0.0))
    ]
    assert len({axis[0], axis[1], plain.key()}) == 3  # an orientation that counts still does


def test_task_is_hashable_and_frozen():
    t = task_from_dict(GOOD)
    assert isinstance(hash(t), int)
    with pytest.raises(AttributeError):
        t.name = "x"  # type: ignore[misc]
    assert isinstance(t, Task)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"safety_margin": -0.1}, "safety_margin: must be >= 0, got -0.1"),
        ({"tolerance_position": float("nan")}, "tolerance.position: expected a finite number, got nan"),
        ({"payload_kg": -5}, "payload_kg: must be >= 0, got -5"),
        ({"tsls": (TSL((0.35, 0.35)),)}, "tsls[0].position: expected a list of 3 numbers"),
        ({"tsls": (TSL((0.3, 0.0, 0.3), mode="bogus"),)}, "tsls[0].mode: expected one of"),
        ({"tsls": ()}, "tsls: expected a non-empty tuple of TSLs"),
        ({"floor": "no"}, "floor: expected true or false, got 'no'"),
        ({"name": ""}, "name: expected a non-empty string"),
        ({"name": "a\nb"}, "name: expected printable characters on one line, got 'a\\nb' (it holds '\\n')"),
        ({"name": "a\tb"}, "name: expected printable characters on one line, got 'a\\tb' (it holds '\\t')"),
        ({"name": "x" * 201}, "name: expected at most 200 characters, got 201"),
        ({"extra": None}, "extra: expected a mapping"),
        ({"description": 5}, "description: expected a string"),
        ({"tsls": (TSL((0.3, 0.0, 0.3)),) * 33}, "tsls: 33 TSLs; a task has at most 32"),
        ({"obstacles": (Obstacle("cone", (0.0, 0.0, 0.0)),)}, "obstacles[0].type: expected one of"),
        ({"obstacles": (Obstacle("box", (0.0, 0.0, 0.0)),)}, "obstacles[0].size: expected a list of 3 numbers"),
        (
            {"obstacles": (Obstacle("box", (0.0, 0.0, 0.0), size=(-1.0, 1.0, 1.0)),)},
            "obstacles[0].size[0]: must be > 0",
        ),
        ({"obstacles": (Obstacle("mesh", (0.0, 0.0, 0.0), file="/x.stl"),)}, "obstacles[0]: a mesh obstacle is read"),
        ({"extra": {"a": float("nan")}}, "extra.a: expected a finite number, got nan"),
        (
            {"obstacles": (Obstacle("sphere", (0.0, 0.0, 0.5), radius=0.1, rpy_deg=(0.0, 90.0, 0.0)),)},
            "obstacles[0].rpy_deg: a sphere obstacle has no rpy_deg, got (0.0, 90.0, 0.0)",
        ),
        (
            {"obstacles": (Obstacle("box", (0.0, 0.0, 0.5), size=(0.1, 0.1, 0.1), radius=-5.0),)},
            "obstacles[0].radius: a box obstacle has no radius, got -5.0",
        ),
        ({"extra": {"a": [1, {"b": object()}]}}, "extra.a[1].b: expected a mapping, list, string, number"),
        ({"extra": {1: "x"}}, "extra: expected string keys, got 1"),
    ],
)
def test_a_task_built_in_python_is_held_to_the_file_formats_limits(change: dict, message: str):
    """Built by hand or by dataclasses.replace, a bad value was used as it was (a negative margin) or failed
    deep inside (a KeyError, a numba typing error)."""
    task = load_task(ENVS / "case_I_A.yaml")
    with pytest.raises(TaskError) as err:
        dataclasses.replace(task, **change)
    assert message in str(err.value), str(err.value)


def test_a_task_built_from_lists_and_arrays_keeps_tuples():
    """Kept as lists, a Task was unhashable and could be changed after it was checked (a NaN TSL appended)."""
    tsls = [TSL(np.array([0.3, 0.0, 0.3]))]
    task = Task(name="t", tsls=tsls, obstacles=[Obstacle("box", [1, 1, 1], size=np.array([0.1, 0.1, 0.1]))])
    tsls.append(TSL((float("nan"), 0.0, 0.3)))
    assert len(task.tsls) == 1 and hash(task) == hash(dataclasses.replace(task))
    assert task.tsls[0].position == (0.3, 0.0, 0.3) and task.obstacles[0].center == (1.0, 1.0, 1.0)


def test_numpy_numbers_in_a_python_task_become_floats_and_a_tsl_5_mm_off_a_surface_is_fine():
    """np.float32 passed the check, then failed in the task key's JSON; 5.0 mm read as just under 5 mm."""
    task = load_task(ENVS / "case_I_A.yaml")
    made = dataclasses.replace(
        task, payload_kg=np.float32(0.5), base_rpy_deg=np.array([0, 0, 90]), tsls=(TSL((np.float32(0.25), 0.3, 0.4)),)
    )
    assert type(made.payload_kg) is float and made.base_rpy_deg == (0.0, 0.0, 90.0)
    assert all(type(x) is float for x in made.tsls[0].position) and made.key() and hash(made)
    box = {"type": "box", "center": [0.4, 0.0, 0.05], "size": [0.1, 0.1, 0.1]}  # its top at 0.1
    assert (
        unreachable_tsl(task_from_dict({"name": "b", "tsls": [{"position": [0.4, 0.0, 0.105]}], "obstacles": [box]}))
        is None
    )


def test_extra_holds_what_a_task_file_can_and_a_python_mesh_obstacle_its_limits(tmp_path):
    """numpy numbers in ``extra`` became a raw yaml RepresenterError in save_task; a mesh obstacle changed by
    dataclasses.replace took a negative or missing scale (a TypeError deep inside)."""
    import trimesh

    task = load_task(ENVS / "case_I_A.yaml")
    made = dataclasses.replace(task, extra={"run": {"seed": np.int64(3), "q": (np.float32(0.5), 1.0)}})
    assert made.extra == {"run": {"seed": 3, "q": [0.5, 1.0]}} and type(made.extra["run"]["seed"]) is int
    save_task(made, tmp_path / "t.yaml")
    assert load_task(tmp_path / "t.yaml").extra == made.extra
    trimesh.creation.box(extents=(0.2, 0.2, 0.2)).export(tmp_path / "b.stl")
    d = {
        "name": "m",
        "tsls": [{"position": [0.3, 0.3, 0.5]}],
        "obstacles": [{"type": "mesh", "file": "b.stl", "center": [0.5, -0.5, 0.2]}],
    }
    meshed = task_from_dict(d, base_dir=tmp_path)
    mesh = meshed.obstacles[0]
    for change, message in [
        ({"scale": (-0.001, 0.001, 0.001)}, "obstacles[0].scale[0]: must be > 0"),
        ({"scale": None}, "obstacles[0].scale: expected a list of 3 numbers"),
        ({"sha256": "abc"}, "obstacles[0]: a mesh obstacle is read from its file"),
    ]:
        with pytest.raises(TaskError, match=re.escape(message)):
            dataclasses.replace(meshed, obstacles=(dataclasses.replace(mesh, **change),))


def test_repeats_groups_the_visits_of_a_tsl_written_more_than_once():
    home, a, b = TSL((0.5, 0.0, 0.3)), TSL((0.4, 0.2, 0.3)), TSL((0.4, -0.2, 0.3))
    assert Task(name="cycle", tsls=(home, a, b, a, home)).repeats() == [[0, 4], [1, 3]]
    assert Task(name="line", tsls=(home, a, b)).repeats() == []
    # Same position, another orientation that counts: another TSL.
    posed = dataclasses.replace(home, mode="pose")
    assert Task(name="turn", tsls=(posed, dataclasses.replace(posed, rpy_deg=(0.0, 90.0, 0.0)))).repeats() == []


def test_a_position_mode_tsls_ignored_rpy_does_not_change_its_repeats():
    """Task.key() leaves out a position-mode TSL's rpy_deg; repeats() (the evaluator's same solution at a
    cycle's home) must too, or two tasks of one key (one cache entry) evaluate differently."""
    home, a = TSL((0.5, 0.0, 0.3)), TSL((0.4, 0.2, 0.3))
    plain = Task(name="cycle", tsls=(home, a, home))
    tilted = Task(name="cycle", tsls=(home, a, dataclasses.replace(home, rpy_deg=(0.0, 90.0, 0.0))))
    assert tilted.key() == plain.key()
    assert tilted.repeats() == plain.repeats() == [[0, 2]]
