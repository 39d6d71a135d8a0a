"""Fuzz: hundreds of generated bad inputs, each a clean error in bounded time and memory.

Compositions, task-file mutations (every required key removed, wrong types, NaN/inf, huge and
negative sizes, unknown types and keys, too many TSLs or obstacles, alias bombs, deep nesting,
binary garbage) and bad flags go through the CLI, ``evaluate.py`` and ``train.py`` in-process and
through the Python API; a few go through real processes under a memory limit. Each must fail with
exit status 2 and one error line (or argparse's usage and error line), never a traceback, before any
work: no case here runs a search, so the whole file takes seconds.
"""

from __future__ import annotations

import copy
import json
import os
import random
import resource
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # train.py and evaluate.py are top-level scripts

from edits import DELETE, with_item  # noqa: E402

import evaluate  # noqa: E402
import train  # noqa: E402
from moirs_gym import limits  # noqa: E402
from moirs_gym.cli import main as cli_main  # noqa: E402
from moirs_gym.design import Design, DesignError  # noqa: E402
from moirs_gym.errors import InputError  # noqa: E402
from moirs_gym.task import MAX_TASK_BYTES, MAX_TASK_OBSTACLES, MAX_TASK_TSLS, TaskError, load_task, task_from_dict  # noqa: E402

CASE = str(ROOT / "envs" / "case_II_A.yaml")
CORES = os.cpu_count() or 1
MAX_MESSAGE = 600  # characters: an error line quotes the value, cut short, never all of it
NAN, INF = float("nan"), float("inf")

GOOD: dict[str, Any] = {
    "name": "fuzz",
    "description": "a valid task every mutation starts from",
    "base": {"position": [0.0, 0.0, 0.0], "rpy_deg": [0.0, 0.0, 0.0]},
    "tolerance": {"position": 0.005, "angle_deg": 3.0},
    "safety_margin": 0.01,
    "payload_kg": 0.0,
    "floor": True,
    "conventional_only": False,
    "tsls": [
        {"position": [0.1, 0.4, 0.3], "mode": "position"},
        {"position": [0.3, 0.0, 0.35], "rpy_deg": [0, 90, 0], "mode": "axis"},
    ],
    "obstacles": [
        {"type": "box", "center": [0.3, 0.3, 0.05], "size": [0.1, 0.1, 0.1], "rpy_deg": [0, 0, 10]},
        {"type": "sphere", "center": [0.5, 0.0, 0.4], "radius": 0.05},
        {"type": "cylinder", "center": [0.2, -0.3, 0.3], "radius": 0.04, "length": 0.2, "rpy_deg": [0, 0, 0]},
    ],
    "extra": {"note": "kept as is"},
}


def _nested(depth: int) -> list:
    """A list nested ``depth`` deep: its repr would overflow the recursion limit."""
    top = inner = []
    for _ in range(depth):
        inner.append([])
        inner = inner[0]
    return top


def _set(path: tuple, value: Any) -> dict:
    return with_item(GOOD, path, value)


# -- task mutations ---------------------------------------------------------------------------------
REQUIRED = [
    ("name",), ("tsls",), ("tsls", 0, "position"), ("tsls", 1, "rpy_deg"), ("obstacles", 0, "type"),
    ("obstacles", 0, "center"), ("obstacles", 0, "size"), ("obstacles", 1, "radius"), ("obstacles", 2, "radius"),
    ("obstacles", 2, "length"), ("obstacles", 1, "center"),
]  # fmt: skip
SIGNED = [  # numbers that may be negative: bounded by the coordinate and angle ranges
    ("base", "position", 0), ("base", "rpy_deg", 2), ("tsls", 0, "position", 1), ("tsls", 1, "rpy_deg", 0),
    ("obstacles", 0, "center", 2), ("obstacles", 2, "rpy_deg", 1),
]  # fmt: skip
POSITIVE = [  # numbers that must be > 0, with an upper bound
    ("tolerance", "position"), ("tolerance", "angle_deg"), ("obstacles", 0, "size", 0), ("obstacles", 1, "radius"),
    ("obstacles", 2, "length"),
]  # fmt: skip
NONNEGATIVE = [("safety_margin",), ("payload_kg",)]  # >= 0, with an upper bound
VECTORS = [("base", "position"), ("tsls", 0, "position"), ("tsls", 1, "rpy_deg"), ("obstacles", 0, "size")]
NOT_A_NUMBER = [NAN, INF, -INF, 1e308, -1e308, 10**400, -(10**400), "0.1", None, True, [0.1], {"x": 1}]
HUGE_OR_NEGATIVE = [0, -1e-9, -1, -1e6, 1e6]
NOT_A_VECTOR = [None, "0 0 0", 7, [0, 0], [0, 0, 0, 0], {"x": 0}, [[0, 0, 0]]]
MAPPINGS = [(), ("base",), ("tolerance",), ("tsls", 0), ("obstacles", 0), ("obstacles", 1)]
WRONG_TYPES = [
    (("name",), 42), (("name",), ""), (("name",), "x" * 10_000), (("name",), "two\nlines"), (("name",), None),
    (("description",), ["a"]), (("floor",), "yes"), (("floor",), 1), (("conventional_only",), "true"),
    (("tsls",), []), (("tsls",), {}), (("tsls",), "tsl"), (("tsls", 0), [0.1, 0.2, 0.3]), (("tsls", 0), None),
    (("tsls", 0, "mode"), "sideways"), (("tsls", 0, "mode"), 3), (("tsls", 0, "mode"), ["axis"]),
    (("obstacles",), {"type": "box"}), (("obstacles", 0), "box"), (("obstacles", 0, "type"), "cone"),
    (("obstacles", 0, "type"), None), (("obstacles", 0, "type"), ["box"]), (("obstacles", 1, "type"), "cylinder"),
    (("base",), [0, 0, 0]), (("tolerance",), 0.1), (("extra",), [1, 2]),
    (("tsls",), [{"position": [0, 0, 0.5]}] * (MAX_TASK_TSLS + 1)),
    (("tsls",), [{"position": [0, 0, 0.5]}] * 1000), (("tsls",), list(range(10**6))), (("tsls",), _nested(100_000)),
    (("tsls", 0, "position"), [10**5000, 0, 0]), (("tsls", 0, "position"), _nested(100_000)),
    (("obstacles",), [{"type": "sphere", "center": [2, 2, 2], "radius": 0.1}] * (MAX_TASK_OBSTACLES + 1)),
]  # fmt: skip


def _id(path: tuple, value: Any) -> str:
    return f"{'.'.join(map(str, path))}={limits.shown(value)[:20]}"


def task_mutations() -> list[tuple[str, dict]]:
    cases = [(f"missing-{'.'.join(map(str, p))}", _set(p, DELETE)) for p in REQUIRED]
    for p in SIGNED:
        cases += [(_id(p, v), _set(p, v)) for v in [*NOT_A_NUMBER, 1e3, -1e3]]
    for p in POSITIVE:
        cases += [(_id(p, v), _set(p, v)) for v in NOT_A_NUMBER + HUGE_OR_NEGATIVE]
    for p in NONNEGATIVE:
        cases += [(_id(p, v), _set(p, v)) for v in NOT_A_NUMBER + HUGE_OR_NEGATIVE[1:]]
    for p in VECTORS:
        cases += [(_id(p, v), _set(p, v)) for v in NOT_A_VECTOR]
    cases += [(f"unknown-key-in-{'.'.join(map(str, p)) or 'top'}", _set((*p, "colour"), "red")) for p in MAPPINGS]
    cases += [(_id(p, v), _set(p, v)) for p, v in WRONG_TYPES]
    cases += [("not-a-mapping-list", [GOOD]), ("not-a-mapping-none", None), ("not-a-mapping-str", "task")]
    return cases


TASK_MUTATIONS = task_mutations()


def test_the_good_task_is_good():
    """Every mutation starts from a valid task, so each one's error is the mutation's."""
    assert task_from_dict(copy.deepcopy(GOOD)).name == "fuzz"


@pytest.mark.parametrize("task", [t for _, t in TASK_MUTATIONS], ids=[i for i, _ in TASK_MUTATIONS])
def test_task_mutation_is_a_task_error(task):
    with pytest.raises(TaskError) as err:
        task_from_dict(task)
    assert len(str(err.value)) < MAX_MESSAGE and "\n" not in str(err.value)


# -- task files -------------------------------------------------------------------------------------
def _laughs(levels: int, width: int) -> str:
    lines = ['a0: &a0 "lol"']
    lines += [f"a{k}: &a{k} [{', '.join([f'*a{k - 1}'] * width)}]" for k in range(1, levels)]
    return "\n".join(lines) + "\nname: bomb\ntsls: [{position: [0, 0, 0.5]}]\n"


TASK_TEXT = "name: t\ntsls: [{position: [0.1, 0.4, 0.3]}]\n"
TASK_JSON = '{"name": "t", "tsls": [{"position": [0.1, 0.4, 0.3]}]}'
garbage = random.Random(0)
BAD_FILES: list[tuple[str, bytes | None]] = [
    ("missing", None),
    ("empty", b""),
    ("alias-bomb", _laughs(9, 9).encode()),
    ("one-anchor", b"name: &n t\ntsls: [{position: [0, 0, 0.5]}]\n"),
    ("alias-of-tsl", b"x: &p [0, 0, 0.5]\nname: t\ntsls: [{position: *p}]\n"),
    ("merge-key", b"name: t\ntsls: [{<<: {position: [0, 0, 0.5]}}]\n"),
    ("duplicate-top-key", (TASK_TEXT + "name: u\n").encode()),
    ("duplicate-nested-key", b"name: t\ntsls: [{position: [0, 0, 0.5], position: [1, 1, 1]}]\n"),
    ("deep-flow-list", b"[" * 100_000 + b"]" * 100_000),
    ("deep-block-mapping", "".join(f"{' ' * i}k:\n" for i in range(200)).encode()),
    ("many-nodes", ("name: t\ntsls: [{position: [0, 0, 0.5]}]\nextra: {v: [" + "1," * 30_000 + "1]}\n").encode()),
    ("too-large", (TASK_TEXT + "#" * MAX_TASK_BYTES).encode()),
    ("nul-bytes", b"name: t\x00\ntsls: []\n"),
    ("latin-1", "name: caf\xe9\ntsls: [{position: [0, 0, 0.5]}]\n".encode("latin-1")),
    ("utf-16", TASK_TEXT.encode("utf-16")),
    *((f"garbage-{k}", bytes(garbage.randrange(256) for _ in range(512))) for k in range(4)),
    ("control-characters", b"name: t\x07\x1b[31m\ntsls: [{position: [0, 0, 0.5]}]\n"),
    ("bad-syntax", b"name: t\ntsls: [{position: [0, 0\n"),
    ("tab-indent", b"name: t\ntsls:\n\t- position: [0, 0, 0.5]\n"),
    ("two-documents", (TASK_TEXT + "---\n" + TASK_TEXT).encode()),
    ("python-tag", b"name: !!python/object/apply:os.system [echo hi]\ntsls: [{position: [0, 0, 0.5]}]\n"),
    ("unknown-tag", b"name: !custom t\ntsls: [{position: [0, 0, 0.5]}]\n"),
    ("timestamp-number", b"name: t\ntsls: [{position: [2024-01-01, 0, 0.5]}]\n"),
    ("yaml-nan", b"name: t\ntsls: [{position: [.nan, 0, 0.5]}]\n"),
    ("yaml-inf-margin", (TASK_TEXT + "safety_margin: .inf\n").encode()),
    ("json-NaN", b'{"name": "t", "tsls": [{"position": [NaN, 0, 0.5]}]}'),
    ("json-huge-int", (TASK_JSON[:-1] + ', "payload_kg": 1' + "0" * 400 + "}").encode()),
    ("int-of-5000-digits", (TASK_TEXT + "payload_kg: 1" + "0" * 5000 + "\n").encode()),
    ("json-tolerance-1e308", b'{"name": "t", "tsls": [{"position": [0, 0, 0.5]}], "tolerance": {"position": 1e308}}'),
    ("list-document", b"- name: t\n"),
    ("scalar-document", b"42"),
    ("unhashable-key", b"[1, 2]: x\nname: t\n"),
    ("thousand-tsls", ("name: t\ntsls:\n" + "  - {position: [0.1, 0.2, 0.3]}\n" * 1000).encode()),
]  # fmt: skip


def _write(tmp_path: Path, name: str, content: bytes | None) -> Path:
    path = tmp_path / f"{name}.yaml"
    if content is not None:
        path.write_bytes(content)
    return path


@pytest.mark.parametrize(("name", "content"), BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_bad_task_file_is_a_task_error(tmp_path, name, content):
    with pytest.raises(TaskError) as err:
        load_task(_write(tmp_path, name, content))
    assert len(str(err.value)) < MAX_MESSAGE


def test_a_folder_is_not_a_task_file(tmp_path):
    with pytest.raises(TaskError, match="not a regular file"):
        load_task(tmp_path)


# -- compositions -----------------------------------------------------------------------------------
BAD_COMPOSITIONS = [
    "", " ", "-", "H1-", "-H1", "H1--H2", "X1", "H9", "H0", "h", "H", "1", "H1-H3", "L1-H2", "H1-L2-H1",
    "H1-H2(45", "H1-H2)45(", "H1-H2(((S1)))", "H1-H4(-45,S2,Z)", "H1-H4(S2,S2)", "H1-H2(7)", "H1-H2(9" + "9" * 30 + ")",
    "H1-H2(45,S9)", "H1-H2(S1)", "H1-H3(45)", "-".join(["H1"] * 7), "-".join(["H1"] * 1000), "H1-H2\x00",
    "Η1-Η2", "H1\nH2", "H1;rm -rf /", "H1-H2(nan)", "H1-H2(1e3)", "H1-H2(+-45)", "H1-L2(45,S1)-L3(C2)-L4",
]  # fmt: skip


@pytest.mark.parametrize("text", BAD_COMPOSITIONS)
def test_bad_composition_is_a_design_error(text):
    with pytest.raises(DesignError):
        Design.parse(text)


# -- the command lines ------------------------------------------------------------------------------
def _check_clean(main: Callable, argv: list[str], prog: str, capsys) -> str:
    """Run ``main(argv)``: exit 2 and one error line (after argparse's usage, if it is argparse's)."""
    try:
        code = main(argv)
    except SystemExit as e:  # argparse
        code = e.code
    err = capsys.readouterr().err
    assert code == 2, (argv, err[-2000:])
    assert "Traceback" not in err, err[-2000:]
    lines = err.rstrip("\n").splitlines()
    errors = [i for i, line in enumerate(lines) if ": error: " in line]
    assert errors == [len(lines) - 1], err[-2000:]  # the last line, and the only one
    if len(lines) > 1:  # argparse: usage lines, then "PROG COMMAND: error: ..."
        assert lines[0].startswith("usage: ") and lines[-1].startswith(prog), err
    else:
        assert lines[0].startswith(f"{prog}: error: "), err
    assert len(lines[-1]) < MAX_MESSAGE, lines[-1][:MAX_MESSAGE]
    return lines[-1]


def cli_cases(tmp: str) -> list[list[str]]:
    task = ["--task", CASE]
    out = ["--out", f"{tmp}/out"]
    design = ["design", *task, "--agent"]
    cases = [["urdf", c, *out] for c in BAD_COMPOSITIONS[:20]]
    cases += [["evaluate", c, *task] for c in BAD_COMPOSITIONS[20:]]
    cases += [["urdf", "H1-H2", *out, "--ros-package", name] for name in ("", "Bad-Name", "1abc", "a b", "ABC", "_x")]
    cases += [["render", "H1-H2", "--out", f"{tmp}/x.png", f"--{side}", v] for side in ("width", "height")
              for v in ("0", "-1", "4097", "100000", "abc", "1e3", "")]  # fmt: skip
    cases += [["render", "H1-H2", "--out", f"{tmp}/x.png", f"--q={q}"] for q in
              ("nan,0", "0,inf", "-inf,0", "1,2,3", "1", "a,b", "", ",", "1e999,0", "0x1,0")]  # fmt: skip
    cases += [["render", "H1-H2", "--out", f"{tmp}/x.png", *["--q=0,0"] * (limits.MAX_POSES + 1)]]
    for seed in ("-1", "-2", str(2**32), str(2**70), "abc", "1.5", ""):
        cases += [["evaluate", "H1-H2", *task, "--seed", seed], ["verify", "H1-H2", *task, *out, "--seed", seed]]
        cases += [[*design, "ga", *out, "--seed", seed]]
    cases += [["verify", "H1-H2", *task, *out, "--time-limit", t] for t in ("nan", "inf", "-1", "0", "3601", "abc")]
    cases += [
        ["evaluate", "H1-H2", "--robot", "ur10", *task], ["evaluate", *task], ["evaluate", "--robot", "nope", *task],
        ["evaluate", "H1-H2", "--task", f"{tmp}/missing.yaml"], ["verify", *task, *out], ["render", "H1-H2"],
        ["nope"], [], ["design", "--agent", "ga", *out],
    ]  # fmt: skip
    for flag, values in {
        "--budget": ("0", "-1", str(limits.MAX_BUDGET + 1), str(10**30), "abc", "1e3"),
        "--population": ("0", "-5", str(limits.MAX_POPULATION + 1), str(10**9)),
        "--generations": ("0", str(limits.MAX_GENERATIONS + 1)),
        "--workers": ("0", "-1", "1000", str(CORES + 1)),
    }.items():
        cases += [[*design, "ga", *out, flag, v] for v in values]
    cases += [
        [*design, "ga", *out, "--population", "1"], [*design, "ga", *out, "--samples", "2"],
        [*design, "random", *out, "--generations", "3"], [*design, "nope", *out],
        [*design, "ppo", *out, "--samples", "2"], [*design, "ppo", *out, "--samples", "0"],
        [*design, "ppo", *out, "--samples", str(limits.MAX_SAMPLES + 1)],
        [*design, "ppo", *out, "--samples", "4", "--budget", "10"],
        [*design, "ppo", *out, "--model", f"{tmp}/missing.zip"], [*design, "ga", *out, "--model", CASE],
        ["design", "--task", f"{tmp}/bomb.yaml", "--agent", "ga", *out],
        ["design", "--task", f"{tmp}/tsls.yaml", "--agent", "ga", *out],
        ["evaluate", "H1-H2", "--task", f"{tmp}/bomb.yaml"], ["render", "H1-H2", "--task", f"{tmp}/deep.yaml", *out],
        ["verify", "H1-H2", "--task", f"{tmp}/garbage.yaml", *out],
        # Options the run would ignore (they were: a user who gives one expects it to act).
        ["evaluate", "H1-H2", *task, "--overwrite"], ["render", "H1-H2", "--view", "cell", "--out", f"{tmp}/x.png"],
    ]  # fmt: skip
    return cases


def _bad_task_files(tmp: Path) -> None:
    (tmp / "bomb.yaml").write_text(_laughs(9, 9))
    (tmp / "tsls.yaml").write_text("name: t\ntsls:\n" + "  - {position: [0.1, 0.2, 0.3]}\n" * 1000)
    (tmp / "deep.yaml").write_text("[" * 10_000 + "]" * 10_000)
    (tmp / "garbage.yaml").write_bytes(bytes(range(256)))
    (tmp / "notazip.zip").write_text("not a zip")
    (tmp / "config.yaml").write_text("ppo: [1, 2")
    (tmp / "config-list.yaml").write_text("- ppo\n")
    (tmp / "a-file").write_text("")


CLI_CASES = cli_cases("{tmp}")


@pytest.fixture
def bad_files(tmp_path) -> Path:
    _bad_task_files(tmp_path)
    return tmp_path


@pytest.mark.parametrize("argv", CLI_CASES, ids=[" ".join(a)[:60] for a in CLI_CASES])
def test_cli_bad_input_is_one_clean_line(argv, bad_files, capsys):
    _check_clean(cli_main, [a.format(tmp=bad_files) for a in argv], "moirs-gym", capsys)
    assert not (bad_files / "out").exists()  # checked before any work: nothing written


def evaluate_cases() -> list[list[str]]:
    task, out = ["--tasks", CASE], ["--out", "{tmp}/out"]
    ga = ["--agents", "ga", *task, *out]
    cases = [["--agents", a, *task, *out] for a in ("nope", "", ",", "ga,nope", "GA")]
    cases += [[*ga, "--budget", b] for b in ("0", "-1", "abc", "1,,x", str(limits.MAX_BUDGET + 1), "1," * 101)]
    cases += [[*ga, "--seeds", s] for s in ("-1", str(2**32), str(2**70), "abc", ",".join(map(str, range(101))))]
    cases += [[*ga, "--jobs", j] for j in ("0", "-1", "1000", str(CORES + 1))]
    dist = ["--agents", "ga", "--distribution", "random-clutter", *out]
    cases += [[*dist, "--n-tasks", n] for n in ("0", "-1", "5000", str(10**9), "abc")]
    cases += [
        [*dist, "--split", "validation"], ["--agents", "ga", "--distribution", "nope", *out],
        [*ga, "--distribution", "random-clutter"], ["--agents", "ga", *out], ["--agents", "ga", *task],
        [*ga, "--split", "train"], [*ga, "--n-tasks", "3"],
        [*dist, "--n-tasks", "1000", "--seeds", ",".join(map(str, range(100))), "--budget", "1,2"],
        *(["--agents", "ga", "--tasks", f"{{tmp}}/{name}", *out] for name in
          ("missing.yaml", "bomb.yaml", "garbage.yaml", "deep.yaml", "tsls.yaml", "")),
        ["--agents", "ppo", *task, *out], ["--agents", "ppo", *task, *out, "--model", "{tmp}/missing.zip"],
        ["--agents", "ppo", *task, *out, "--model", "{tmp}/notazip.zip"], [*ga, "--model", "{tmp}/notazip.zip"],
        ["--agents", "ga", *task, "--budget", "1", "--out", "{tmp}/a-file/out"],
        ["--paper", "--agents", "ga", *out], ["--paper", *task, *out], ["--paper", "--n-tasks", "5", *out],
        ["--paper", "--model", "{tmp}/notazip.zip", *out], ["--paper"], ["--paper", "--budget", "abc", *out],
        ["--paper", "--seeds", "-1", *out], ["--paper", "--jobs", "1000", *out],
        ["--combine", "{tmp}", *out], ["--combine", "{tmp}", "--budget", "3", *out],
        ["--combine", "{tmp}", *task, *out], ["--combine", "{tmp}"], ["--jobs", "x"],
    ]  # fmt: skip
    return cases


EVALUATE_CASES = evaluate_cases()


@pytest.mark.parametrize("argv", EVALUATE_CASES, ids=[" ".join(a)[:60] for a in EVALUATE_CASES])
def test_evaluate_script_bad_input_is_one_clean_line(argv, bad_files, capsys):
    _check_clean(evaluate.main, [a.format(tmp=bad_files) for a in argv], "evaluate.py", capsys)
    assert not (bad_files / "out").exists()


TRAIN_CASES = [
    *(["--timesteps", "10", "--seed", s] for s in ("-1", str(2**32), str(2**70), "abc")),
    *(["--timesteps", t] for t in ("0", "-5", str(10**10), "abc", "1e3")),
    *(["--timesteps", "10", "--n-envs", n] for n in ("0", "1000", str(CORES + 1))),
    ["--timesteps", "10", "--env", "moirs/Nope-v0"],
    ["--timesteps", "10", "--config", "{tmp}/missing.yaml"],
    ["--timesteps", "10", "--config", "{tmp}/config.yaml"],
    ["--timesteps", "10", "--config", "{tmp}/config-list.yaml"],
    ["--timesteps", "10", "--config", "{tmp}/garbage.yaml"],
    ["--timesteps", "10", "--resume", "{tmp}/missing.zip"],
    ["--timesteps", "10"],
]


@pytest.mark.parametrize("argv", TRAIN_CASES, ids=[" ".join(a)[:60] for a in TRAIN_CASES])
def test_train_script_bad_input_is_one_clean_line(argv, bad_files, capsys):
    argv = [a.format(tmp=bad_files) for a in argv]
    if "--out" not in argv and argv != ["--timesteps", "10"]:
        argv += ["--out", str(bad_files / "out")]
    _check_clean(train.main, argv, "train.py", capsys)
    assert not (bad_files / "out").exists()


LONG = "x" * 300  # a file name longer than the file system's 255 bytes: os.stat raises ENAMETOOLONG


@pytest.mark.parametrize(
    "main, prog, argv, flag",
    [
        (cli_main, "moirs-gym", ["render", "H1-H2", "--task", f"{LONG}.yaml", "--out"], "--task: no such task file: "),
        (cli_main, "moirs-gym", ["verify", "H1-H2", "--task", f"random-dense/test/{9**300}", "--out"], "--task: "),
        (
            cli_main,
            "moirs-gym",
            ["design", "--task", CASE, "--agent", "ppo", "--model", f"{LONG}.zip", "--out"],
            "--model '",
        ),
        (evaluate.main, "evaluate.py", ["--agents", "ga", "--tasks", f"{LONG}.yaml", "--out"], "--tasks '"),
        (train.main, "train.py", ["--timesteps", "10", "--config", f"{LONG}.yaml", "--out"], "--config '"),
    ],
)
def test_a_file_name_too_long_names_the_flag_and_is_cut(tmp_path, capsys, main, prog, argv, flag):
    """Path.exists() raises for such a name: the OSError's line named no flag and quoted the whole name."""
    line = _check_clean(main, [*argv, str(tmp_path / "out.png")], prog, capsys)
    assert line.startswith(f"{prog}: error: {flag}") and "..." in line and LONG not in line, line
    assert not (tmp_path / "out.png").exists()


def test_the_fuzz_has_hundreds_of_cases():
    total = len(TASK_MUTATIONS) + len(BAD_FILES) + len(BAD_COMPOSITIONS)
    total += len(CLI_CASES) + len(EVALUATE_CASES) + len(TRAIN_CASES)
    assert total >= 400, total


def test_json_output_is_strict_json(capsys):
    """``--json`` never prints NaN or Infinity (not JSON): a non-finite number is null."""
    from moirs_gym.files import json_text

    assert json.loads(json_text({"a": NAN, "b": [INF, 1.5], "c": {"d": -INF}})) == {
        "a": None,
        "b": [None, 1.5],
        "c": {"d": None},
    }
    assert cli_main(["evaluate", "H1-H2(45)-L3(45,S1)", "--task", CASE, "--json"]) == 0
    json.loads(capsys.readouterr().out, parse_constant=lambda c: pytest.fail(f"{c} is not JSON"))


def test_input_errors_survive_pickling():
    """A worker process reports a bad task or composition through a pickle: it must come back whole."""
    import pickle

    for error in (TaskError("tsls[0].position", "expected a list"), DesignError("dof", "too many", 3)):
        again = pickle.loads(pickle.dumps(error))
        assert type(again) is type(error) and str(again) == str(error)
        assert isinstance(again, InputError)


# -- real processes, under a memory limit ------------------------------------------------------------
MEMORY_LIMIT = 1536 * 2**20  # address space of each process: an expansion or a huge image would hit it


def _limited() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))


@pytest.mark.parametrize(
    "argv",
    [
        ["-m", "moirs_gym.cli", "evaluate", "H1-H2", "--task", "{tmp}/bomb.yaml"],
        ["-m", "moirs_gym.cli", "render", "H1-H2", "--task", "{tmp}/deep.yaml", "--out", "{tmp}/x.png"],
        ["-m", "moirs_gym.cli", "design", "--task", "{tmp}/tsls.yaml", "--agent", "ga", "--out", "{tmp}/d"],
        ["-m", "moirs_gym.cli", "render", "H1-H2", "--width", "100000", "--height", "100000", "--out", "{tmp}/x.png"],
        [str(ROOT / "evaluate.py"), "--agents", "ga", "--tasks", "{tmp}/bomb.yaml", "--out", "{tmp}/e"],
        [str(ROOT / "scripts" / "check_layouts.py"), "case-I-X"],
    ],
    ids=["alias-bomb", "deep-nesting", "1000-tsls", "huge-render", "evaluate.py-alias-bomb", "check_layouts"],
)
def test_bad_input_in_a_real_process_fails_fast_within_memory(argv, bad_files):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, *(a.format(tmp=bad_files) for a in argv)]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=60, preexec_fn=_limited, env=env)
    assert result.returncode == 2, result.stderr[-2000:]
    assert "Traceback" not in result.stderr and "MemoryError" not in result.stderr, result.stderr[-2000:]
    assert result.stderr.strip().splitlines()[-1].count(": error: ") == 1, result.stderr
    assert len(result.stderr) < 2000


def test_check_layouts_takes_the_case_names_its_table_prints():
    sys.path.insert(0, str(ROOT / "scripts"))
    import check_layouts

    names = {yaml.safe_load((ROOT / "envs" / f"{stem}.yaml").read_text())["name"] for stem in check_layouts.CASES}
    assert names == {"case-I-A", "case-I-B", "case-II-A", "case-II-B", "case-III"}
    assert {check_layouts.case_stem(n) for n in names} == set(check_layouts.CASES)
    with pytest.raises(InputError, match="case-I-X"):
        check_layouts.case_stem("case-I-X")
    with pytest.raises(InputError, match="case 'case-I-A' is given twice \\(as case-I-A and case_I_A\\)"):
        check_layouts.case_stems(["case-I-A", "case-II-A", "case_I_A"])  # it ran and printed the case twice
