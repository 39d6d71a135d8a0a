"""train.py and evaluate.py name themselves as the user typed them (the script or its console entry point) in
errors, progress bars and hints, and record one tool in their ``--out`` manifests, so a folder made under
one name resumes under the other."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from moirs_gym import errors

ROOT = Path(__file__).resolve().parents[1]
# pyproject.toml's console scripts (test_packaging checks the wheel has them)
# (read by a pattern: tomllib is Python 3.11's, and the project runs on 3.10)
PYPROJECT = (ROOT / "pyproject.toml").read_text()
SCRIPTS_TABLE = re.search(r"^\[project\.scripts\]\n(.*?)(?:\n\[|\Z)", PYPROJECT, re.M | re.S)[1]
ENTRY_POINTS = dict(re.findall(r'^([\w-]+) = "([\w.:]+)"$', SCRIPTS_TABLE, re.M))
TASK = str(ROOT / "envs" / "case_I_A.yaml")
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}


def entry_point(tmp_path: Path, name: str) -> list[str]:
    """The console script ``name`` as pip writes it (pyproject's target, imported and called), run with this
    interpreter: its ``sys.argv[0]`` ends in ``name``, as the installed one's does."""
    module, function = ENTRY_POINTS[name].split(":")
    path = tmp_path / "bin" / name
    path.parent.mkdir(exist_ok=True)
    path.write_text(f"import sys\nfrom {module} import {function}\nsys.exit({function}())\n")
    return [sys.executable, str(path)]


def script(name: str) -> list[str]:
    return [sys.executable, str(ROOT / name)]


def run(argv: list[str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(argv, cwd=cwd, env=ENV, capture_output=True, text=True)


def test_the_commands_the_errors_name_are_the_console_scripts():
    # errors.COMMANDS (how a command knows it is one) repeats pyproject's names: a renamed script would
    # otherwise lose its "NAME: interrupted" line without a test failing.
    assert set(errors.COMMANDS) == set(ENTRY_POINTS) and len(ENTRY_POINTS) == 3


# Per tool: a flag argparse refuses, and a value the tool itself refuses (one line through run_main).
BAD = {
    "train.py": (
        ["--timesteps", "32", "--out", "o", "--no-such-flag"],
        ["--timesteps", "32", "--out", "o", "--resume", "x.zip"],
    ),
    "evaluate.py": (["--tasks", TASK, "--no-such-flag"], ["--agents", "no-such-agent", "--tasks", TASK, "--out", "o"]),
}


@pytest.mark.parametrize(("name", "file"), [("moirs-gym-train", "train.py"), ("moirs-gym-evaluate", "evaluate.py")])
def test_bad_input_names_the_command_typed(tmp_path, name, file):
    unknown, refused = BAD[file]
    typed = run([*entry_point(tmp_path, name), *unknown], tmp_path)
    assert typed.returncode == 2 and f"{name}: error: unrecognized arguments: --no-such-flag" in typed.stderr
    assert typed.stderr.startswith(f"usage: {name} ") and file not in typed.stderr
    typed = run([*entry_point(tmp_path, name), *refused], tmp_path)
    assert typed.returncode == 2 and typed.stderr.startswith(f"{name}: error: ") and file not in typed.stderr
    assert len(typed.stderr.splitlines()) == 1
    plain = run([*script(file), *refused], tmp_path)
    assert plain.returncode == 2 and plain.stderr.startswith(f"{file}: error: ") and name not in plain.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bin"]  # nothing written


def test_an_evaluate_study_resumes_and_is_refused_across_the_two_names(tmp_path):
    argv = ["--agents", "random", "--tasks", TASK, "--budget", "2", "--out", "study"]
    assert run([*script("evaluate.py"), *argv], tmp_path).returncode == 0
    manifest = json.loads((tmp_path / "study" / ".moirs-gym.json").read_text())
    assert manifest["tool"] == "evaluate.py"
    finished = run([*entry_point(tmp_path, "moirs-gym-evaluate"), *argv], tmp_path)
    # Refused as an earlier run of the same tool (not another tool's folder), under the name typed.
    assert finished.returncode == 2 and finished.stderr.startswith("moirs-gym-evaluate: error: ")
    assert "holds an earlier evaluate.py run" in finished.stderr and "--overwrite" in finished.stderr
    (tmp_path / "study" / "runs.partial.jsonl").write_text("")  # as an interrupted study leaves it
    resumed = run([*entry_point(tmp_path, "moirs-gym-evaluate"), *argv], tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    assert "moirs-gym-evaluate: " in resumed.stderr and "evaluate.py" not in resumed.stderr  # the progress bar
    assert not (tmp_path / "study" / "runs.partial.jsonl").exists()
    assert json.loads((tmp_path / "study" / ".moirs-gym.json").read_text())["tool"] == "evaluate.py"
    recorded = json.loads((tmp_path / "study" / "results.json").read_text())["command"]
    assert recorded == " ".join(["moirs-gym-evaluate", *argv])
    back = run([*script("evaluate.py"), *argv, "--overwrite"], tmp_path)  # and the other way round
    assert back.returncode == 0, back.stderr
    assert json.loads((tmp_path / "study" / "results.json").read_text())["command"] == " ".join(
        ["python", "evaluate.py", *argv, "--overwrite"]
    )


def test_a_study_run_from_python_c_records_that_call(tmp_path):
    argv = ["--agents", "random", "--tasks", TASK, "--budget", "2", "--out", "study"]
    code = f"import sys, evaluate; sys.exit(evaluate.main({argv!r}))"
    ran = run([sys.executable, "-c", code], tmp_path)
    assert ran.returncode == 0, ran.stderr
    recorded = json.loads((tmp_path / "study" / "results.json").read_text())["command"]
    assert recorded == f"evaluate.main({argv!r}) in python -c"


@pytest.mark.slow
def test_a_training_run_started_with_train_py_resumes_with_moirs_gym_train(tmp_path):
    from moirs_gym.agents.ppo import load_config

    cfg = load_config()
    cfg["ppo"].update(n_steps=32, batch_size=16, n_epochs=1)
    cfg.update(env={}, eval={"split": "test", "n_tasks": 1, "freq": 32}, checkpoint={"freq": 32})
    (tmp_path / "tiny.yaml").write_text(yaml.safe_dump(cfg))
    argv = ["--env", "moirs/CaseIA-v0", "--n-envs", "1", "--config", "tiny.yaml", "--out", "run"]
    first = run([*script("train.py"), *argv, "--timesteps", "32"], tmp_path)
    assert first.returncode == 0, first.stderr
    ckpt = "run/checkpoints/ppo_32_steps.policy.zip"
    resumed = run([*entry_point(tmp_path, "moirs-gym-train"), *argv, "--timesteps", "64", "--resume", ckpt], tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    assert (tmp_path / "run" / "checkpoints" / "ppo_64_steps.policy.zip").is_file()
    assert "moirs-gym-train: " in resumed.stderr and "train.py:" not in resumed.stderr  # the progress bar
    assert json.loads((tmp_path / "run" / ".moirs-gym.json").read_text())["tool"] == "train.py"
    # The command as typed, as evaluate.py records it (not "python .../bin/moirs-gym-train ...")
    recorded = yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())["command"]
    assert recorded == " ".join(["moirs-gym-train", *argv, "--timesteps", "64", "--resume", ckpt])


@pytest.mark.slow
def test_the_bars_of_training_seeds_on_ray_say_the_name_typed_and_their_seed(tmp_path):
    """A Ray worker's own argv is Ray's, so the bar it drew called itself train.py whatever was typed, and
    every seed's bar looked alike; each is labelled by this process: the name typed and the seed."""
    from moirs_gym.agents.ppo import load_config

    cfg = load_config()
    cfg["ppo"].update(n_steps=32, batch_size=16, n_epochs=1)
    cfg.update(env={}, eval={"split": "test", "n_tasks": 1, "freq": 32}, checkpoint={"freq": 32})
    (tmp_path / "tiny.yaml").write_text(yaml.safe_dump(cfg))
    argv = ["--env", "moirs/CaseIA-v0", "--n-envs", "1", "--config", "tiny.yaml", "--timesteps", "32"]
    argv += ["--seeds", "3,5", "--backend", "ray", "--out", "runs"]
    env = {**ENV, "RAY_DEDUP_LOGS": "0"}  # Ray's de-duplication takes the two seeds' bars for one (numbers aside)
    env.pop("RAY_ADDRESS", None)  # a local Ray of its own
    ran = subprocess.run(
        [*entry_point(tmp_path, "moirs-gym-train"), *argv], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert ran.returncode == 0, ran.stderr
    for seed in (3, 5):  # forwarded by Ray from the worker that ran the seed
        assert f"moirs-gym-train seed {seed}: 100%" in ran.stderr, ran.stderr
    assert "train.py: " not in ran.stderr, ran.stderr


def test_a_study_run_as_a_module_records_python_m(tmp_path):
    """``python -m moirs_gym.tools.evaluate`` recorded ``python evaluate.py ...``, a command that fails from
    the folder it ran in (no evaluate.py there)."""
    argv = ["--agents", "random", "--tasks", TASK, "--budget", "2", "--out", "study"]
    ran = run([sys.executable, "-m", "moirs_gym.tools.evaluate", *argv], tmp_path)
    assert ran.returncode == 0, ran.stderr
    recorded = json.loads((tmp_path / "study" / "results.json").read_text())["command"]
    assert recorded == " ".join(["python", "-m", "moirs_gym.tools.evaluate", *argv])


@pytest.mark.parametrize(
    ("argv0", "orig", "call", "recorded"),
    [
        ("/venv/bin/moirs-gym-train", ["/venv/bin/python", "/venv/bin/moirs-gym-train"], None, "moirs-gym-train --x 1"),
        ("/src/train.py", ["python3", "-m", "moirs_gym.tools.train"], None, "python -m moirs_gym.tools.train --x 1"),
        ("../src/train.py", ["python3", "../src/train.py"], None, "python train.py --x 1"),
        ("mine.py", ["python", "mine.py"], None, None),  # another program running the tool's functions itself
        ("mine.py", ["python", "mine.py"], ["--x", "2"], "train.main(['--x', '2']) in mine.py"),
        ("-c", ["python", "-c", "..."], ["--x", "2"], "train.main(['--x', '2']) in python -c"),
        (
            "/lib/pytest/__main__.py",
            ["python", "-m", "pytest"],
            ["--x", "2"],
            "train.main(['--x', '2']) in python -m pytest",
        ),
    ],
)
def test_the_command_recorded_is_the_one_typed(monkeypatch, argv0, orig, call, recorded):
    """train.main([...]) from Python recorded the process's own command line as the run's."""
    from moirs_gym.errors import typed_command

    monkeypatch.setattr(sys, "argv", [argv0, "--x", "1"])
    monkeypatch.setattr(sys, "orig_argv", [*orig, "--x", "1"])
    assert typed_command("train.py", "moirs-gym-train", call) == recorded


def test_a_design_run_records_the_command_typed(tmp_path):
    argv = ["design", "--task", TASK, "--agent", "random", "--budget", "4", "--no-verify", "--out", "d"]
    ran = run([sys.executable, "-m", "moirs_gym", *argv], tmp_path)
    assert ran.returncode in (3, 4), ran.stderr  # not verified: feasible (3) or not (4)
    assert json.loads((tmp_path / "d" / "design.json").read_text())["run"]["command"] == " ".join(
        ["python", "-m", "moirs_gym", *argv]
    )


def test_a_script_s_own_m_flag_is_not_python_m(monkeypatch):
    """``python mine.py -m fast`` calling train.main([...]) recorded ``... in python -m fast``: the first
    ``-m`` anywhere in the command line, the script's arguments too, was read as python's."""
    from moirs_gym.errors import typed_command

    monkeypatch.setattr(sys, "argv", ["mine.py", "-m", "fast"])
    monkeypatch.setattr(sys, "orig_argv", ["python", "-X", "dev", "mine.py", "-m", "fast"])
    assert typed_command("train.py", "moirs-gym-train", ["--x"]) == "train.main(['--x']) in mine.py"
    monkeypatch.setattr(sys, "argv", ["/src/train.py", "-m", "fast"])
    monkeypatch.setattr(sys, "orig_argv", ["python", "-X", "dev", "-m", "moirs_gym.tools.train", "-m", "fast"])
    assert typed_command("train.py", "moirs-gym-train") == "python -m moirs_gym.tools.train -m fast"
