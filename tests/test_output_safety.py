"""Never lose a user's files (issue 14): every ``--out`` takes only what its command owns.

Every command and script that writes an ``--out`` is pointed at a folder of the user's own files, at
the current folder, at "", at an unwritable path, at a home folder and at the parent of a git
checkout: each must refuse in one line (exit 2) and leave every file as it was. Then the rules for
earlier runs (``--overwrite``, resume, the lock of a running run, what killed runs leave) are run for
real, and the checkout (docs/ included) must come out of it all unchanged.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest
import yaml
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # evaluate.py and train.py are top-level scripts
sys.path.insert(0, str(ROOT / "scripts"))

import design_study  # noqa: E402
import fixed_arm  # noqa: E402
import ga_results  # noqa: E402
import make_meshes  # noqa: E402
import make_references  # noqa: E402
import make_suite  # noqa: E402
import make_surrogate  # noqa: E402
import select_checkpoint  # noqa: E402

import evaluate  # noqa: E402
import train  # noqa: E402
from moirs_gym import paper  # noqa: E402
from moirs_gym.agents.ppo import load_config  # noqa: E402
from moirs_gym.cli import main as cli_main  # noqa: E402
from moirs_gym.design_run import EXIT_NO_DESIGN, EXIT_NOT_VERIFIED, EXIT_VERIFIED  # noqa: E402
from moirs_gym.files import scratch_dir  # noqa: E402
from moirs_gym.outdir import LOCK, MANIFEST, OutputError, claim_output  # noqa: E402

TASK = str(ROOT / "envs" / "case_I_A.yaml")
COMP = "H1-H4(-45,S2)-H3(45,C2)"
DESIGN_DONE = (EXIT_VERIFIED, EXIT_NOT_VERIFIED, EXIT_NO_DESIGN)  # a design run that finished
POLICY = ROOT / "assets" / "policies" / "ppo_design_v1.policy.zip"
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}  # subprocesses run this tree's code


def call(main, argv: list[str]) -> int:
    """An entry point's exit status (argparse exits with SystemExit)."""
    try:
        return main(argv)
    except SystemExit as e:
        return e.code


def snapshot(folder: Path) -> dict[str, str]:
    """Every path below ``folder`` with its content's hash ("dir" for folders, a symlink's target)."""
    out = {}
    for p in sorted(folder.rglob("*")):
        key = p.relative_to(folder).as_posix()
        if p.is_symlink():
            out[key] = f"-> {os.readlink(p)}"
        elif p.is_dir():
            out[key] = "dir"
        else:
            out[key] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def checkout_state() -> tuple[str, dict[str, str]]:
    """The checkout's git status and its docs/ (which no command may touch without --update-docs)."""
    status = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain"], capture_output=True, text=True)
    return status.stdout, snapshot(ROOT / "docs")


def error_lines(capsys) -> list[str]:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return [line for line in err.splitlines() if "error:" in line]


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Path:
    """A real (tiny) evaluate.py study: the input of --combine."""
    out = tmp_path_factory.mktemp("study") / "s"
    assert evaluate.main(["--agents", "random", "--tasks", TASK, "--budget", "2", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def train_run(tmp_path_factory) -> Path:
    """A train.py-like run folder holding only a policy: the input of select_checkpoint.py."""
    run = tmp_path_factory.mktemp("trained") / "run"
    run.mkdir()
    shutil.copyfile(POLICY, run / "model.policy.zip")
    return run


@pytest.fixture(scope="module")
def cobra_file(tmp_path_factory) -> Path:
    """A CoBRA task file: the input of ``task import``."""
    out = tmp_path_factory.mktemp("cobra") / "case-I-A.json"
    assert cli_main(["task", "export", TASK, "--out", str(out)]) == 0
    return out


# name -> (entry point, argv for an --out, suffix of an output file or None for a folder)
TOOLS = {
    "design": (cli_main, lambda o, d: ["design", "--task", TASK, "--agent", "ga", "--budget", "8", "--out", o], None),
    "verify": (cli_main, lambda o, d: ["verify", COMP, "--task", TASK, "--time-limit", "0.2", "--out", o], None),
    "urdf": (cli_main, lambda o, d: ["urdf", COMP, "--out", o], None),
    "urdf --ros-package": (cli_main, lambda o, d: ["urdf", COMP, "--ros-package", "arm", "--out", o], None),
    "evaluate --urdf-out": (cli_main, lambda o, d: ["evaluate", COMP, "--task", TASK, "--urdf-out", o], None),
    "render": (cli_main, lambda o, d: ["render", COMP, "--width", "64", "--height", "48", "--out", o], ".png"),
    "task export": (cli_main, lambda o, d: ["task", "export", TASK, "--out", o], ".json"),
    "task import": (cli_main, lambda o, d: ["task", "import", str(d["cobra"]), "--out", o], ".yaml"),
    "evaluate.py": (
        evaluate.main,
        lambda o, d: ["--agents", "random", "--tasks", TASK, "--budget", "2", "--out", o],
        None,
    ),
    "evaluate.py --combine": (evaluate.main, lambda o, d: ["--combine", str(d["study"]), "--out", o], None),
    "evaluate.py --paper": (
        evaluate.main,
        lambda o, d: ["--paper", "--budget", "4", "--update-docs", "--out", o],
        None,
    ),
    "train.py": (
        train.main,
        lambda o, d: ["--env", "moirs/CaseIA-v0", "--timesteps", "64", "--n-envs", "1", "--out", o],
        None,
    ),
    "ga_results.py": (
        ga_results.main,
        lambda o, d: ["--budget", "2", "--seeds", "1", "--cases", "I-A", "--workers", "1", "--out", o],
        None,
    ),
    "make_meshes.py": (make_meshes.main, lambda o, d: ["--out", o], None),
    "make_suite.py": (make_suite.main, lambda o, d: ["--train", "1", "--test", "1", "--out", o], ".npz"),
    "fixed_arm.py": (
        fixed_arm.main,
        lambda o, d: ["--candidates", "1", "--fit-tasks", "1", "--test-tasks", "1", "--portfolio", "1", "--out", o],
        ".json",
    ),
    "select_checkpoint.py": (select_checkpoint.main, lambda o, d: [str(d["run"]), "--tasks", "1", "--out", o], ".csv"),
}
TARGETS = ("user folder", "user file", "current folder", "empty", "unwritable", "home", "empty home", "checkout parent")
CASES = [(tool, t) for tool, (_, _, suffix) in TOOLS.items() for t in TARGETS if suffix or t != "user file"]


@pytest.mark.parametrize("tool, target", CASES)
def test_every_out_refuses_what_it_does_not_own(
    tool, target, tmp_path, monkeypatch, capsys, study, train_run, cobra_file
):
    main, argv, suffix = TOOLS[tool]
    # The user's world: files in the current folder, a folder of their own, a home, a git checkout.
    monkeypatch.chdir(tmp_path)
    (tmp_path / "todo.txt").write_text("the user's\n")
    (tmp_path / "mine" / "data").mkdir(parents=True)
    (tmp_path / "mine" / "notes.txt").write_text("keep me\n")
    (tmp_path / "mine" / "data" / "raw.csv").write_text("1,2\n")
    (tmp_path / "mine" / f"picture{suffix or '.txt'}").write_text("the user's own file\n")
    home = tmp_path / "home"
    (home / ".ssh").mkdir(parents=True)
    (home / ".ssh" / "id_ed25519").write_text("secret\n")
    monkeypatch.setenv("HOME", str(home))
    if target == "empty home":  # refused for being the home, not only for holding files
        (tmp_path / "new-home").mkdir()
        monkeypatch.setenv("HOME", str(tmp_path / "new-home"))
    repo = tmp_path / "src" / "repo"
    repo.mkdir(parents=True)
    (repo / "main.py").write_text("print('hi')\n")
    git = ["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t"]
    for cmd in (["init", "-q"], ["add", "main.py"], ["commit", "-qm", "first"]):
        subprocess.run([*git, *cmd], check=True, capture_output=True)
    out = {
        "user folder": "mine",
        "user file": f"mine/picture{suffix}",
        "current folder": ".",
        "empty": "",
        "unwritable": f"/proc/x{suffix or ''}",
        "home": "~",
        "empty home": "~",
        "checkout parent": str(tmp_path / "src"),
    }[target]
    before, checkout = snapshot(tmp_path), checkout_state()

    assert call(main, argv(out, {"study": study, "run": train_run, "cobra": cobra_file})) == 2
    assert len(error_lines(capsys)) == 1
    assert snapshot(tmp_path) == before  # nothing deleted, changed or added, in the cwd or anywhere
    assert checkout_state() == checkout
    assert not Path("/proc/x").exists()


def _design(out: str, *extra: str) -> list[str]:
    return ["design", "--task", TASK, "--agent", "random", "--budget", "8", "--no-verify", "--out", out, *extra]


def test_design_earlier_run_overwrite_and_a_users_file(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert cli_main(_design("run", "--seed", "1")) in DESIGN_DONE
    assert json.loads(Path("run/design.json").read_text())["run"]["seed"] == 1
    manifest = json.loads(Path("run", MANIFEST).read_text())
    assert manifest["tool"] == "design" and "design.json" in manifest["files"]
    first = snapshot(tmp_path)
    assert cli_main(_design("run", "--seed", "2")) == 2  # an earlier run: not without --overwrite
    assert "earlier design run" in error_lines(capsys)[0] and snapshot(tmp_path) == first
    assert cli_main(_design("run", "--seed", "2", "--overwrite")) in DESIGN_DONE
    assert json.loads(Path("run/design.json").read_text())["run"]["seed"] == 2
    replaced = snapshot(tmp_path)
    Path("run/my_notes.md").write_text("the user's notes on this run\n")
    assert cli_main(_design("run", "--seed", "3", "--overwrite")) == 2  # never replaces a file it did not write
    assert "my_notes.md" in error_lines(capsys)[0]
    assert snapshot(tmp_path) == {**replaced, "run/my_notes.md": snapshot(tmp_path)["run/my_notes.md"]}
    assert sorted(os.listdir(tmp_path)) == ["run"]  # no staging folder, nothing else in the cwd


def test_design_refused_while_another_run_writes_and_cleaned_after_it_is_killed(tmp_path, capsys):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "moirs_gym.cli", *_design(str(out))]
    cmd[cmd.index("8")] = "1000000"  # runs until killed
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while not list(tmp_path.glob(".run.tmp-*")):  # claimed (and locked) before any work
            assert proc.poll() is None and time.monotonic() < deadline, "the first run did not start"
            time.sleep(0.1)
        assert cli_main(_design(str(out))) == 2
        assert "another run is writing it now" in error_lines(capsys)[0]
        assert cli_main(_design(str(out), "--overwrite")) == 2  # not even with --overwrite
        error_lines(capsys)
    finally:
        proc.kill()
        proc.wait()
    [stage] = tmp_path.glob(".run.tmp-*")  # what the killed run leaves: removed by the next run
    assert cli_main(_design(str(out))) in DESIGN_DONE
    assert not stage.exists() and sorted(os.listdir(tmp_path)) == ["run"]


def test_verify_earlier_run_and_overwrite(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    argv = ["verify", "H1-H2(45)-L3(45,S1)", "--task", str(ROOT / "envs" / "case_II_A.yaml"), "--out", "v"]
    argv += ["--time-limit", "0.3"]
    assert cli_main(argv) in (0, 1)  # 1: no path in the time (the files say so)
    assert {"path.json", "path.png", "report.md", MANIFEST} <= set(os.listdir("v"))
    assert capsys.readouterr().out.splitlines()[-1] == f"outputs in {os.path.realpath('v')}"  # absolute, as design's
    assert cli_main(argv) == 2 and "earlier verify run" in error_lines(capsys)[0]
    assert cli_main(["urdf", COMP, "--out", "v", "--overwrite"]) == 2  # another command's folder
    assert "holds the output of verify" in error_lines(capsys)[0]
    assert cli_main([*argv, "--overwrite"]) in (0, 1)
    assert sorted(os.listdir(tmp_path)) == ["v"]


def test_urdf_earlier_run_overwrite_and_ros_package(tmp_path, capsys):
    out = tmp_path / "robot"
    assert cli_main(["urdf", COMP, "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == str(out / "robot.urdf")
    assert cli_main(["urdf", COMP, "--out", str(out)]) == 2
    assert "--overwrite" in error_lines(capsys)[0]
    assert cli_main(["urdf", COMP, "--out", str(out), "--ros-package", "arm", "--overwrite"]) == 0
    assert capsys.readouterr().out.strip() == str(out / "urdf" / "arm.urdf")
    assert not (out / "robot.urdf").exists()  # replaced whole: nothing of the earlier run is left
    assert sorted(p.name for p in tmp_path.iterdir()) == ["robot"]


def _limited(limit: int):
    def preexec() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG instead
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return preexec


@pytest.mark.parametrize("ros", [False, True])
def test_urdf_on_a_full_disk_leaves_no_half_folder_and_keeps_the_earlier_run(tmp_path, ros):
    """A real write failure (RLIMIT_FSIZE: no file may grow past 5 kB, like a disk that fills up)."""
    out = tmp_path / "robot"
    extra = ["--ros-package", "arm"] if ros else []
    cmd = [sys.executable, "-m", "moirs_gym.cli", "urdf", COMP, "--out", str(out), *extra]
    full = subprocess.run(cmd, cwd=tmp_path, env=ENV, capture_output=True, text=True, preexec_fn=_limited(5000))
    assert full.returncode == 2 and full.stderr.count("\n") == 1 and "File too large" in full.stderr
    assert not any(tmp_path.iterdir())  # no folder, no half folder, no 0-byte mesh, no staging folder
    # An earlier run in --out is kept whole when its replacement fails.
    assert subprocess.run(cmd, cwd=tmp_path, env=ENV, capture_output=True).returncode == 0
    before = snapshot(tmp_path)
    again = subprocess.run([*cmd, "--overwrite"], cwd=tmp_path, env=ENV, capture_output=True, preexec_fn=_limited(5000))
    assert again.returncode == 2 and snapshot(tmp_path) == before


def test_render_file_rules_and_jpeg(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    argv = ["render", COMP, "--width", "80", "--height", "60", "--out"]
    assert cli_main([*argv, "pic.png"]) == 0
    assert Image.open("pic.png").format == "PNG"
    assert cli_main([*argv, "pic.png"]) == 2 and "--overwrite" in error_lines(capsys)[0]
    assert cli_main([*argv, "pic.png", "--overwrite"]) == 0
    assert cli_main([*argv, "pic.jpg"]) == 0
    with Image.open("pic.jpg") as img:
        assert img.format == "JPEG" and img.size == (80, 60)  # real JPEG bytes, not a PNG named .jpg
    Path("out").mkdir()
    assert cli_main([*argv, "out"]) == 2  # a folder: named in the message, not a temp file's name
    assert cli_main([*argv, "pic.gif"]) == 2
    errors = error_lines(capsys)
    assert "out: is a folder" in errors[0] and ".png" in errors[1] and ".tmp" not in " ".join(errors)
    assert sorted(os.listdir(tmp_path)) == ["out", "pic.jpg", "pic.png"]


def test_render_removes_the_temp_folders_of_killed_renders(tmp_path, monkeypatch):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {**ENV, "TMPDIR": str(tmp)}
    # A process killed while its temporary URDF folder exists, as a render killed half way.
    killed = "import os, signal\nfrom moirs_gym.files import scratch_dir\n"
    killed += "with scratch_dir('moirs_render_'):\n    os.kill(os.getpid(), signal.SIGKILL)\n"
    assert subprocess.run([sys.executable, "-c", killed], env=env).returncode == -signal.SIGKILL
    [stale] = tmp.glob("moirs_render_*")
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    with scratch_dir("moirs_render_") as live:  # a render running now: its folder is kept
        cmd = [sys.executable, "-m", "moirs_gym.cli", "render", COMP, "--width", "64", "--height", "48"]
        done = subprocess.run([*cmd, "--out", str(tmp_path / "p.png")], cwd=tmp_path, env=env, capture_output=True)
        assert done.returncode == 0, done.stderr
        assert not stale.exists() and live.is_dir()
    assert not any(tmp.iterdir())
    assert sorted(os.listdir(tmp_path)) == ["p.png", "tmp"]


def test_evaluate_study_earlier_run_resume_overwrite_and_lock(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    argv = ["--agents", "random", "--tasks", TASK, "--budget", "2", "--out", "study"]
    assert evaluate.main(argv) == 0
    done = snapshot(tmp_path)
    assert evaluate.main(argv) == 2 and "--overwrite" in error_lines(capsys)[0]  # finished: not rerun into
    assert snapshot(tmp_path) == done
    # Interrupted (its journal is there): the same command resumes it, as documented.
    (tmp_path / "study" / evaluate.JOURNAL).write_text("")
    assert evaluate.main(argv) == 0 and not (tmp_path / "study" / evaluate.JOURNAL).exists()
    assert evaluate.main([*argv, "--overwrite"]) == 0
    # A second run while one writes the folder (holds its lock) is refused.
    with claim_output("study", evaluate.TOOL, resume=True, staged=False, owns=evaluate.RESULT_FILES):
        assert evaluate.main([*argv, "--overwrite"]) == 2
        assert "another run is writing it now" in error_lines(capsys)[0]
    (tmp_path / "study" / "notes.md").write_text("the user's\n")
    before = snapshot(tmp_path)
    assert evaluate.main([*argv, "--overwrite"]) == 2 and "notes.md" in error_lines(capsys)[0]
    assert evaluate.main(["--combine", "study", "--out", "study", "--overwrite"]) == 2
    assert evaluate.main([*argv[:-2], "--out", "other", "--update-docs"]) == 2  # --update-docs is --paper's
    error_lines(capsys)
    assert snapshot(tmp_path) == before
    assert sorted(os.listdir(tmp_path)) == ["study"]


def test_combine_is_staged_and_replaces_only_with_overwrite(tmp_path, monkeypatch, capsys, study):
    monkeypatch.chdir(tmp_path)
    assert evaluate.main(["--combine", str(study), "--out", "all"]) == 0
    assert json.loads(Path("all", MANIFEST).read_text())["tool"] == evaluate.TOOL
    assert evaluate.main(["--combine", str(study), "--out", "all"]) == 2
    assert evaluate.main(["--combine", str(study), "--out", "all", "--overwrite"]) == 0
    assert len(error_lines(capsys)) == 1
    assert sorted(os.listdir(tmp_path)) == ["all"]


def _tiny_config(folder: Path) -> Path:
    cfg = load_config()
    cfg["ppo"].update(n_steps=32, batch_size=16, n_epochs=1)
    cfg.update(env={}, eval={"split": "test", "n_tasks": 1, "freq": 32}, checkpoint={"freq": 32})
    path = folder / "tiny.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def test_train_refuses_an_earlier_run_and_keeps_tensorboard_under_out(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    config = _tiny_config(tmp_path)
    argv = ["--env", "moirs/CaseIA-v0", "--timesteps", "32", "--n-envs", "1", "--config", str(config), "--out", "run"]
    assert train.main(argv) == 0
    assert any((tmp_path / "run" / "tb").rglob("events.out.tfevents*"))  # TensorBoard under --out only
    trained = snapshot(tmp_path)
    assert train.main(argv) == 2
    assert "--resume" in error_lines(capsys)[0] and snapshot(tmp_path) == trained
    assert sorted(os.listdir(tmp_path)) == ["run", "tiny.yaml"]


def test_a_model_file_put_in_a_train_out_during_the_run_is_not_replaced(tmp_path, monkeypatch, capsys):
    """train.py writes in place: its final model replaced a file of that name the user had put there meanwhile."""
    out = tmp_path / "run"
    save_model = train.save_model

    def meanwhile(model, path, **kw):
        if path.parent.name == "checkpoints":  # during the run: the user's file, dropped in
            (out / "model.policy.zip").write_text("mine\n")
        return save_model(model, path, **kw)

    monkeypatch.setattr(train, "save_model", meanwhile)
    argv = ["--env", "moirs/CaseIA-v0", "--timesteps", "32", "--n-envs", "1", "--config", str(_tiny_config(tmp_path))]
    assert train.main([*argv, "--out", str(out)]) == 2
    ckpt = out / "checkpoints" / "ppo_32_steps.policy.zip"
    assert error_lines(capsys) == [
        f"train.py: error: --out {out}: model.policy.zip appeared in it during the run; not replacing it "
        f"(move the file away and resume from the last checkpoint (32 steps): --resume {ckpt} and a larger --timesteps)"
    ]
    assert (out / "model.policy.zip").read_text() == "mine\n" and not (out / "learning_curve.png").exists()
    (out / "model.policy.zip").rename(tmp_path / "mine.txt")  # moved away: resuming finishes the run
    monkeypatch.setattr(train, "save_model", save_model)
    assert train.main([*argv[:2], "--timesteps", "64", *argv[4:], "--out", str(out), "--resume", str(ckpt)]) == 0
    assert (out / "model.policy.zip").stat().st_size > 10 and (out / "learning_curve.png").is_file()


def test_a_full_disk_names_train_eval_csv_and_a_row_it_tore_is_ended(tmp_path):
    """eval.csv was appended through a buffered file: a full disk failed as a bare "[Errno 28] No space
    left on device" (the flush names no file), and the next run's first row was glued to a torn one."""
    log = tmp_path / "eval.csv"
    row = dict.fromkeys(train.EVAL_COLUMNS, 0.5)
    train.append_eval_row(log, {**row, "timesteps": 64})
    with log.open("a") as f:
        f.write("128,0.2")  # a row the full disk tore
    train.append_eval_row(log, {**row, "timesteps": 192})
    lines = log.read_text().splitlines()
    assert lines == [
        ",".join(train.EVAL_COLUMNS),
        "64,0.5,0.5,0.5,0.5,0.5,0.5",
        "128,0.2",
        "192,0.5,0.5,0.5,0.5,0.5,0.5",
    ]
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full here")
    full = tmp_path / "full" / "eval.csv"
    full.parent.mkdir()
    full.symlink_to("/dev/full")  # every write() fails with ENOSPC, as on a full disk
    with pytest.raises(OSError, match=f"writing {full}: No space left on device"):
        train.append_eval_row(full, row)


def test_a_row_a_full_disk_tore_in_eval_csv_is_skipped_by_its_readers(tmp_path):
    """A resumed run's resume_eval_log, the end-of-run plot and seed_curves.py failed on it (float(None))."""
    import seed_curves

    run = tmp_path / "run"
    run.mkdir()
    log = run / "eval.csv"
    row = dict.fromkeys(train.EVAL_COLUMNS, 0.5)
    train.append_eval_row(log, {**row, "timesteps": 64, "seconds": 3.0})
    with log.open("a") as f:
        f.write("128,0.2")  # the run stopped here: a full disk
    train.append_eval_row(log, {**row, "timesteps": 192, "seconds": 9.0})  # a resumed run's next row
    assert train.resume_eval_log(log, 192) == 9.0  # resumed at step 192: every row kept
    train.plot_learning_curve(log, run / "learning_curve.png", "t")
    assert Image.open(run / "learning_curve.png").size[0] > 0
    assert seed_curves.read_curve(run, "mean_reward") == {64: 0.5, 192: 0.5}


def test_a_row_torn_just_after_its_last_comma_in_eval_csv_is_skipped_too(tmp_path):
    """Such a row holds every column, its last one (seconds) empty: resume_eval_log raised float('')."""
    log = tmp_path / "eval.csv"
    train.append_eval_row(log, {**dict.fromkeys(train.EVAL_COLUMNS, 0.5), "timesteps": 64, "seconds": 3.0})
    with log.open("a") as f:
        f.write("128,0.2,0.3,0.4,5,0.6,")  # a full disk took the seconds
    assert train.resume_eval_log(log, 128) == 3.0


@pytest.mark.slow
def test_train_overwrite_replaces_and_resume_continues_in_place(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    config = _tiny_config(tmp_path)
    argv = ["--env", "moirs/CaseIA-v0", "--n-envs", "1", "--config", str(config), "--out", "run"]
    assert train.main([*argv, "--timesteps", "64"]) == 0
    assert train.main([*argv, "--timesteps", "32", "--overwrite"]) == 0
    rows = Path("run/eval.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["32"]  # the earlier run's rows are gone with it (each step once)
    assert not Path("run/checkpoints/ppo_64_steps.policy.zip").exists()
    ckpt = "run/checkpoints/ppo_32_steps.policy.zip"
    assert train.main([*argv, "--timesteps", "64", "--resume", ckpt]) == 0  # continues in place
    assert Path("run/checkpoints/ppo_64_steps.policy.zip").is_file()
    # Resumed again from step 32: the steps after it are trained again, so their rows are replaced, and
    # the seconds go on from the checkpoint's row instead of restarting at 0.
    assert train.main([*argv, "--timesteps", "96", "--resume", ckpt]) == 0
    with open("run/eval.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["timesteps"]) for r in rows] == [32, 64, 96]
    seconds = [float(r["seconds"]) for r in rows]
    assert seconds == sorted(seconds) and seconds[1] > seconds[0]
    Path("run/mine.txt").write_text("the user's\n")
    assert train.main([*argv, "--timesteps", "96", "--resume", ckpt]) == 2
    assert train.main([*argv, "--timesteps", "32", "--overwrite"]) == 2
    assert all("mine.txt" in line for line in error_lines(capsys))
    assert Path("run/mine.txt").read_text() == "the user's\n"


def test_train_stopped_in_its_final_evaluation_resumes_from_its_last_checkpoint(tmp_path, monkeypatch, capsys):
    """A Ctrl-C in the held-out evaluation at a run's end, after its last checkpoint: train.py said to resume
    from that checkpoint, which was refused (it has trained the run's total), so the run had no final model."""
    monkeypatch.chdir(tmp_path)
    config = _tiny_config(tmp_path)
    argv = ["--env", "moirs/CaseIA-v0", "--n-envs", "1", "--config", str(config), "--out", "run", "--timesteps", "64"]
    ckpt = "run/checkpoints/ppo_64_steps.policy.zip"
    evaluate_policy_on = train.evaluate_policy_on

    def ctrl_c_at_the_end(*args, **kwargs):
        if Path(ckpt).exists():
            raise KeyboardInterrupt
        return evaluate_policy_on(*args, **kwargs)

    with monkeypatch.context() as m:
        m.setattr(train, "evaluate_policy_on", ctrl_c_at_the_end)
        assert train.main(argv) == 130
    assert f"resume from the last checkpoint (64 steps): --resume {ckpt}" in capsys.readouterr().err
    assert not Path("run/model.policy.zip").exists()
    assert train.main([*argv, "--resume", ckpt]) == 0  # trains nothing more: the final evaluation and model
    assert Path("run/model.policy.zip").is_file() and Path("run/learning_curve.png").is_file()
    with open("run/eval.csv", newline="") as f:
        assert [int(r["timesteps"]) for r in csv.DictReader(f)] == [32, 64]
    assert train.main([*argv, "--resume", ckpt]) == 2  # a finished run: nothing left to train
    assert "has trained 64 steps already" in error_lines(capsys)[-1]


def test_ga_results_writes_only_under_out_and_never_empties_a_table(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    checkout = checkout_state()
    assert ga_results.main(["--table-only", "--out", "fresh"]) == 2  # a fresh clone has no records
    assert "no ga_results.json" in error_lines(capsys)[0] and not Path("fresh").exists()
    study = ["--budget", "3", "--seeds", "1", "--cases", "I-A", "--workers", "1", "--out", "ga"]
    assert ga_results.main(study) == 0
    records = json.loads(Path("ga", ga_results.RECORDS).read_text())
    assert {(r["case"], r["agent"]) for r in records} == {("I-A", "ga"), ("I-A", "random")}
    tables = Path("ga", ga_results.TABLES).read_text()
    assert tables.startswith(ga_results.HEADING) and "| I-A |" in tables and str(tmp_path) not in tables
    assert ga_results.main([*study, "--table-only"]) == 0  # rebuilt from the records
    assert Path("ga", ga_results.TABLES).read_text() == tables
    more = [*study[:-6], "--cases", "I-A", "II-A", "--table-only", "--out", "ga"]
    assert ga_results.main(more) == 2  # II-A has no records: an error, not a table without it
    assert "no record" in error_lines(capsys)[0] and Path("ga", ga_results.TABLES).read_text() == tables
    assert sorted(os.listdir(tmp_path)) == ["ga"] and checkout_state() == checkout


def test_a_tables_file_put_in_a_ga_results_out_during_the_study_is_not_replaced(tmp_path, monkeypatch, capsys):
    """ga_results.py writes in place: its tables replaced a file of that name the user had put there meanwhile."""
    out = tmp_path / "ga"
    record = ga_results._record

    def meanwhile(*a):
        (out / ga_results.TABLES).write_text("my notes\n")  # the user's file, dropped in while the study runs
        return record(*a)

    monkeypatch.setattr(ga_results, "_record", meanwhile)
    argv = ["--budget", "2", "--seeds", "1", "--cases", "I-A", "--workers", "1", "--out", str(out)]
    assert ga_results.main(argv) == 2
    records = out / ga_results.RECORDS
    assert error_lines(capsys) == [
        f"ga_results.py: error: --out {out}: {ga_results.TABLES} appeared in it during the run; not replacing it "
        f"(its runs are kept in {records}: move the file away and rerun the same command to finish)"
    ]
    assert (out / ga_results.TABLES).read_text() == "my notes\n" and len(json.loads(records.read_text())) == 2
    (out / ga_results.TABLES).rename(tmp_path / "notes.md")  # moved away: the same command finishes from the records
    monkeypatch.setattr(ga_results, "_record", record)
    assert ga_results.main(argv) == 0
    tables = (out / ga_results.TABLES).read_text()
    assert tables.startswith(ga_results.HEADING) and ", 1 seed (0) per case and designer," in tables
    records.write_text(json.dumps(json.loads(records.read_text())[:1]))  # one of the two runs without its record
    assert ga_results.main([*argv, "--table-only"]) == 2
    assert "--table-only: 1 run of the study has no record at budget 2" in error_lines(capsys)[0]


@pytest.mark.parametrize("script", ["make_references", "make_surrogate"])
def test_an_output_put_in_a_make_references_or_make_surrogate_out_during_the_run_is_not_replaced(
    script, tmp_path, monkeypatch, capsys
):
    """Both write in place: their output file replaced one of that name the user had put there meanwhile."""
    from moirs_gym.agents import surrogate

    out = tmp_path / "out"
    # the script, the function it calls between its journalled runs and its output, and its arguments
    script_module, module, hook, what, argv = {
        "make_references": (make_references, make_references, "_best", "runs", ["--validation", "1", "--budget", "8"]),
        "make_surrogate": (
            make_surrogate,
            surrogate,
            "fit",
            "cells",
            ["--cells", "2", "--budget", "8", "--epochs", "1"],
        ),
    }[script]
    real = getattr(module, hook)

    def meanwhile(*a, **kw):  # after the journalled runs, before the output is written: the user's file
        (out / script_module.OUTPUT).write_text("mine\n")
        return real(*a, **kw)

    monkeypatch.setattr(module, hook, meanwhile)
    assert script_module.main([*argv, "--out", str(out)]) == 2
    journal = out / script_module.JOURNAL
    assert error_lines(capsys) == [
        f"{script}.py: error: --out {out}: {script_module.OUTPUT} appeared in it during the run; not replacing it "
        f"(its {what} are kept in {journal}: move the file away and rerun the same command to finish)"
    ]
    assert (out / script_module.OUTPUT).read_text() == "mine\n" and journal.stat().st_size > 0


def test_a_tables_file_put_in_a_design_study_out_during_the_study_is_not_replaced(tmp_path, monkeypatch, capsys):
    """design_study.py writes in place: its tables replaced a file of that name the user had put there meanwhile."""
    out = tmp_path / "study"
    argv = ["--seeds", "1", "--cases", "I-A", "--table-only", "--out", str(out)]
    assert design_study.main(argv) == 2 and "1 run has no design.json" in error_lines(capsys)[0]
    run = ["design", "--task", str(ROOT / "envs" / "case_I_A.yaml"), "--agent", "ga", "--budget", "8"]
    assert cli_main([*run, "--no-verify", "--out", str(out / design_study.RUNS / "I-A-seed0")]) in DESIGN_DONE
    capsys.readouterr()
    real = design_study.tables

    def meanwhile(*a):
        (out / design_study.TABLES).write_text("my notes\n")  # the user's file, dropped in while the study runs
        return real(*a)

    monkeypatch.setattr(design_study, "tables", meanwhile)
    assert design_study.main(argv) == 2
    assert error_lines(capsys) == [
        f"design_study.py: error: --out {out}: {design_study.TABLES} appeared in it during the run; not replacing it "
        f"(its runs are kept in {out / design_study.RUNS}: move the file away and rerun the same command to finish)"
    ]
    assert (out / design_study.TABLES).read_text() == "my notes\n"
    (out / design_study.TABLES).rename(tmp_path / "notes.md")  # moved away: the same command finishes
    monkeypatch.setattr(design_study, "tables", real)
    assert design_study.main(argv) == 0
    assert (out / design_study.TABLES).read_text().startswith("1 case × GA seed 0, one `moirs-gym design")


def test_make_references_improve_counts_one_reference_in_the_singular(tmp_path, capsys):
    refs, results = tmp_path / "refs.json", tmp_path / "results.json"
    refs.write_text(json.dumps({"tasks": [{"task": "case-I-A", "objective": 99.0, "composition": "H1-H2"}]}))
    better = {"task": "case-I-A", "feasible": True, "objective": 0.231, "composition": "H3(S1)-H2(30)-H3(45,S2)"}
    results.write_text(json.dumps({"runs": [{**better, "agent": "ga"}]}))  # the shipped reference's design
    argv = ["--improve", str(results), "--references", str(refs), "--out", str(tmp_path / "out")]
    assert make_references.main(argv) == 0
    assert capsys.readouterr().out.splitlines()[0] == "1 reference improved"


def test_design_with_a_warm_started_policy_leaves_nothing_in_the_cwd(tmp_path, monkeypatch):
    """The shipped policy was trained with TensorBoard in runs/ppo-design-v2/tb: a search from it logs nowhere."""
    monkeypatch.chdir(tmp_path)
    argv = ["design", "--task", TASK, "--agent", "ppo", "--model", str(POLICY), "--budget", "2", "--no-verify"]
    assert cli_main([*argv, "--out", "d"]) in (EXIT_NOT_VERIFIED, EXIT_NO_DESIGN)  # --no-verify
    assert sorted(os.listdir(tmp_path)) == ["d"]  # no runs/ppo-design-v2/tb from the policy's own training


def test_the_paper_command_in_the_docs_is_portable():
    summary = {"budget": paper.PAPER_BUDGET, "seed": 0, "workers": 2}
    assert paper.paper_command(summary) == "python evaluate.py --paper --out results/paper"
    summary = {"budget": 8, "seed": 3, "workers": 2}
    assert paper.paper_command(summary) == "python evaluate.py --paper --budget 8 --seeds 3 --out results/paper"


@pytest.mark.slow
def test_paper_reproduction_writes_only_its_out_and_docs_only_when_asked(tmp_path, monkeypatch):
    """A real (tiny) reproduction, then the docs writer on a copy of docs/: no local path in its text."""
    monkeypatch.chdir(tmp_path)
    checkout = checkout_state()
    with claim_output("paper", paper.TOOL) as claim, claim.staged() as stage:
        summary = paper.reproduce(stage, budget=4, workers=2, time_limit=0.2)
    assert (tmp_path / "paper" / "summary.json").is_file() and (tmp_path / "paper" / "I-A" / "design.json").is_file()
    assert checkout_state() == checkout  # the reproduction wrote nothing outside its --out
    docs = tmp_path / "docs"
    shutil.copytree(ROOT / "docs", docs)
    page = paper.write_docs(summary, tmp_path / "paper", docs)
    text = page.read_text()
    assert "python evaluate.py --paper --budget 4 --out results/paper" in text
    assert str(tmp_path) not in text and str(ROOT) not in text
    assert text.count(paper.SECTION) == 1 and "## Learned designer" in text  # the other sections are kept
    assert checkout_state() == checkout
    assert sorted(os.listdir(tmp_path)) == ["docs", "paper"]


def test_what_killed_runs_leave_is_cleaned_up_or_restored(tmp_path):
    """A killed write's temp file, a run killed between its two renames, a staging folder of a dead run."""
    with claim_output(tmp_path / "study", "t", staged=False, owns=["results.json"]):
        pass
    debris = tmp_path / "study" / ".results.json.k2j4x9ab.tmp"  # write_atomic's (mkstemp's), left by a SIGKILL
    debris.write_text("half")
    with claim_output(tmp_path / "study", "t", resume=True, staged=False, owns=["results.json"]):
        assert not debris.exists()  # ours: removed; a file of the user's would have been refused
    # Killed after moving the earlier run aside, before moving the new one in: the earlier run comes back.
    with claim_output(tmp_path / "run", "t") as claim, claim.staged() as stage:
        (stage / "a.txt").write_text("earlier")
    (tmp_path / "run").rename(tmp_path / ".run.old-1234abcd")
    with claim_output(tmp_path / "run", "t", overwrite=True) as claim:
        assert (tmp_path / "run" / "a.txt").read_text() == "earlier" and claim.replaces
    assert sorted(os.listdir(tmp_path)) == ["run", "study"]


def test_a_killed_staged_run_s_lock_and_stage_go_with_the_next_run_into_its_out_only(tmp_path, capsys):
    """A SIGKILLed staged run leaves its claim lock (.NAME.moirs-gym.lock) and its stage beside --out: the next
    run into that --out removes both; a run into another --out, even one whose name shares a prefix, neither."""
    names = ["out", "out2", "a", "a.b"]
    killed = "import os, signal, sys\nfrom moirs_gym.outdir import claim_output\n"
    killed += "claims = [claim_output(os.path.join(sys.argv[1], n), 't') for n in sys.argv[2:]]\n"
    killed += "os.kill(os.getpid(), signal.SIGKILL)\n"
    done = subprocess.run([sys.executable, "-c", killed, str(tmp_path), *names], env=ENV)
    assert done.returncode == -signal.SIGKILL

    def left(name: str) -> list[str]:  # the claim lock and the stages beside --out ``name``
        ours = re.compile(rf"\.{re.escape(name)}\.(moirs-gym\.lock|tmp-\d+-[0-9a-f]{{8}})")
        return sorted(p.name for p in tmp_path.iterdir() if ours.fullmatch(p.name))

    assert all(len(left(n)) == 2 for n in names), os.listdir(tmp_path)  # each: its lock and its stage
    live = claim_output(tmp_path / "out2", "t")  # a run into out2 going on meanwhile
    for name in ["a", "out", "a.b"]:  # "a" before "a.b", "out" beside a live "out2": no glob reaches the other
        kept = {n: left(n) for n in names if n != name}
        with claim_output(tmp_path / name, "t") as claim, claim.staged() as stage:
            (stage / "x.txt").write_text(name)
        assert left(name) == [] and {n: left(n) for n in kept} == kept
    assert (tmp_path / "a.b" / "x.txt").read_text() == "a.b"
    with pytest.raises(OutputError, match="another run is writing it now"):
        claim_output(tmp_path / "out2", "t")
    with live, live.staged() as stage:
        (stage / "x.txt").write_text("out2")
    assert sorted(os.listdir(tmp_path)) == sorted(names)


def test_files_of_the_user_s_that_look_like_a_run_s_are_kept(tmp_path, capsys):
    """Names near ours are not ours: a run's own are exact (mkstemp's 8 characters, claim_output's PID and hex)."""
    owns = ["results.json", "checkpoints/ppo_*_steps.policy.zip", "tb/ppo_*/events.out.tfevents.*"]
    with claim_output(tmp_path / "run", "t", staged=False, owns=owns):
        (tmp_path / "run" / "checkpoints").mkdir()
        (tmp_path / "run" / "checkpoints" / "ppo_8_steps.policy.zip").write_text("a checkpoint")
        (tmp_path / "run" / "tb" / "ppo_0").mkdir(parents=True)
        (tmp_path / "run" / "tb" / "ppo_0" / "events.out.tfevents.1.vm.2.0").write_text("a log")
    mine = [tmp_path / "run" / "checkpoints" / "BEST_keep_me.policy.zip", tmp_path / "run" / "tb" / "NOTES.txt"]
    mine += [tmp_path / "run" / ".results.json.bak.tmp", tmp_path / "run" / "tb" / "ppo_notes.txt"]
    for path in mine:  # each alone: an --overwrite (which removes the run's files) is refused, the file kept
        path.write_text("mine")
        with pytest.raises(OutputError, match=f"holds '{path.relative_to(tmp_path / 'run')}'"):
            claim_output(tmp_path / "run", "t", overwrite=True, staged=False, owns=owns)
        assert path.read_text() == "mine"
        path.unlink()
    with claim_output(tmp_path / "run", "t", overwrite=True, staged=False, owns=owns):  # the run's own only: replaced
        assert sorted(os.listdir(tmp_path / "run")) == sorted([LOCK, MANIFEST])
    # Beside a staged --out: a backup named like a staging folder, a copy named like a replaced run.
    with claim_output(tmp_path / "proj", "t") as claim, claim.staged() as stage:
        (stage / "a.txt").write_text("run")
    backup, copy = tmp_path / ".proj.tmp-backup", tmp_path / ".proj.old-mycopy"
    backup.mkdir()
    (backup / "thesis.tex").write_text("mine")
    os.utime(backup, (time.time() - 600,) * 2)  # old: a dead run's would be removed
    shutil.copytree(tmp_path / "proj", copy)
    annotated = tmp_path / ".proj.old-0123abcd"  # a replaced run's name, with a file of the user's added
    shutil.copytree(tmp_path / "proj", annotated)
    (annotated / "annot.txt").write_text("mine")
    with claim_output(tmp_path / "proj", "t", overwrite=True) as claim, claim.staged() as stage:
        (stage / "a.txt").write_text("again")
    assert (backup / "thesis.tex").read_text() == "mine" and (copy / "a.txt").read_text() == "run"
    assert (annotated / "annot.txt").read_text() == "mine"


def test_a_resumed_run_keeps_what_its_earlier_manifest_owned(tmp_path):
    """A run folder of an earlier version owns whole folders (``checkpoints/``); resumed twice by a version that
    owns patterns in them, its files stay its own (the first resume rewrote the manifest without them)."""
    with claim_output(tmp_path / "run", "t", staged=False, owns=["checkpoints/", "eval.csv"]):
        (tmp_path / "run" / "checkpoints").mkdir()
        (tmp_path / "run" / "checkpoints" / "ppo_32_steps.zip").write_text("an SB3 checkpoint")
    owns = ["checkpoints/ppo_*_steps.policy.zip", "eval.csv"]
    for _ in range(2):
        with claim_output(tmp_path / "run", "t", resume=True, staged=False, owns=owns):
            pass
    assert (tmp_path / "run" / "checkpoints" / "ppo_32_steps.zip").is_file()


def test_an_empty_folder_keeps_its_permissions_and_group(tmp_path):
    """A staged run replaces the folder by a rename: the new one gets the old one's mode (setgid too) and group."""
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o2775)
    group = 54321 if os.geteuid() == 0 else os.getgid()  # root may give any group; a user, their own
    os.chown(shared, -1, group)
    assert cli_main(["urdf", COMP, "--out", str(shared)]) == 0
    st = shared.stat()
    assert st.st_mode & 0o7777 == 0o2775 and st.st_gid == group and (shared / "robot.urdf").is_file()


@pytest.mark.parametrize("tool", ["evaluate.py", "train.py"])
def test_the_current_folder_is_refused_by_the_commands_that_write_in_place(tmp_path, monkeypatch, capsys, tool):
    monkeypatch.chdir(tmp_path)
    if tool == "evaluate.py":
        code = evaluate.main(["--agents", "random", "--tasks", "case-I-A", "--budget", "2", "--out", "."])
    else:
        code = train.main(["--env", "moirs/CaseIA-v0", "--timesteps", "32", "--out", "."])
    assert code == 2 and "is the current folder or holds it" in error_lines(capsys)[0]
    assert list(tmp_path.iterdir()) == []


def test_a_symlinked_out_is_written_through_and_kept(tmp_path):
    target = tmp_path / "disk" / "run"
    target.parent.mkdir()
    (tmp_path / "run").symlink_to(target)
    for overwrite in (False, True):
        assert cli_main(["urdf", COMP, "--out", str(tmp_path / "run"), *(["--overwrite"] if overwrite else [])]) == 0
    assert (tmp_path / "run").is_symlink() and (target / "robot.urdf").is_file()
    assert sorted(os.listdir(target.parent)) == ["run"]


def test_the_suite_and_reference_scripts_refuse_more_workers_than_cores_unless_forced(tmp_path, capsys):
    import make_references
    import make_surrogate

    more = str((os.cpu_count() or 1) + 1)
    for main, extra in (
        (make_suite.main, ["--train", "1", "--test", "1", "--out", str(tmp_path / "x.npz")]),
        (make_references.main, ["--test-tasks", "1", "--seeds", "0", "--budget", "5", "--out", str(tmp_path / "x")]),
        (make_surrogate.main, ["--out", str(tmp_path / "x")]),
    ):
        assert main([*extra, "--workers", more]) == 2
        assert f"--workers {more}: more than this machine's" in error_lines(capsys)[0]
    assert list(tmp_path.iterdir()) == []


def test_make_suite_checks_its_sizes_and_workers_before_making_any_folder(tmp_path, capsys):
    out = tmp_path / "a" / "b" / "s.npz"
    for extra in (["--train", "-5"], ["--train", "0"], ["--test", "-1"], ["--workers", "0"], ["--workers", "257"]):
        with pytest.raises(SystemExit) as stop:  # argparse's own refusal
            make_suite.main(["--out", str(out), *extra])
        assert stop.value.code == 2 and f"argument {extra[0]}: expected an integer in" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()  # refused before claim_file made the folders


def test_a_results_file_put_in_an_evaluate_out_during_the_study_is_not_replaced(tmp_path, monkeypatch, capsys):
    """evaluate.py writes in place: its result files replaced one the user had put there meanwhile."""
    from moirs_gym import design_run

    out = tmp_path / "s"
    random = design_run.AGENTS["random"]

    def meanwhile(task, **kw):
        (out / "results.md").write_text("my notes\n")  # the user's file, dropped in while the study runs
        return random.run(task, **kw)

    monkeypatch.setitem(design_run.AGENTS, "mine", design_run.Agent("mine", meanwhile, random.options))
    argv = ["--agents", "mine", "--tasks", TASK, "--budget", "2", "--out", str(out)]
    assert evaluate.main(argv) == 2
    journal = out / "runs.partial.jsonl"
    assert error_lines(capsys) == [
        f"evaluate.py: error: --out {out}: results.md appeared in it during the run; not replacing it (its runs "
        f"are kept in {journal}: move the file away and rerun the same command to finish)"
    ]
    assert (out / "results.md").read_text() == "my notes\n" and journal.is_file()
    (out / "results.md").rename(tmp_path / "notes.md")  # moved away: the same command finishes from the journal
    monkeypatch.setitem(design_run.AGENTS, "mine", design_run.Agent("mine", random.run, random.options))
    assert evaluate.main(argv) == 0
    assert "reusing 1 finished run from" in capsys.readouterr().err and not journal.exists()
    assert all((out / name).is_file() for name in evaluate.RESULT_FILES)


def _chattr(flag: str, path: Path) -> None:
    """``chattr FLAG PATH``, or skip: it needs root (CAP_LINUX_IMMUTABLE) and a file system that has it."""
    if os.geteuid() != 0 or shutil.which("chattr") is None:
        pytest.skip("chattr needs root")
    done = subprocess.run(["chattr", flag, str(path)], capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"chattr {flag}: {done.stderr.strip()}")


def test_an_out_that_cannot_be_renamed_into_place_is_refused_before_the_work(tmp_path, capsys):
    """A staged run ends by renaming its stage to --out (and an existing --out away): an append-only parent
    or an immutable --out refused it only then, after the work, as "writing it failed"."""
    parent, out = tmp_path / "append-only", tmp_path / "immutable"
    parent.mkdir()
    out.mkdir()
    try:
        _chattr("+a", parent)  # entries may be added to it, not renamed or removed
        with pytest.raises(OutputError, match=rf"--out {parent}/run: {parent} is append-only: entries in it cannot"):
            claim_output(parent / "run", "t")
        assert os.listdir(parent) == []  # refused before its lock or stage was made there, which would stay
        _chattr("+i", out)
        argv = ["design", "--task", TASK, "--agent", "ga", "--budget", "8", "--no-verify", "--out", str(out)]
        assert cli_main(argv) == 2
        assert error_lines(capsys) == [
            f"moirs-gym: error: --out {out}: cannot be renamed (Operation not permitted), as a run does to put "
            "its output in place"
        ]
    finally:
        subprocess.run(["chattr", "-a", "-i", str(parent), str(out)], capture_output=True)
    assert os.listdir(out) == [] and sorted(os.listdir(tmp_path)) == ["append-only", "immutable"]
    # A run killed between the check's two renames left --out under its hidden name: it comes back.
    (tmp_path / "immutable").rename(tmp_path / ".immutable.moved-0123abcd")
    with claim_output(out, "t") as claim, claim.staged() as stage:
        (stage / "a.txt").write_text("new")
    assert sorted(os.listdir(tmp_path)) == ["append-only", "immutable"] and (out / "a.txt").is_file()


def test_an_unstaged_run_into_an_existing_folder_needs_nothing_of_its_parent(tmp_path):
    """An unstaged run (a study, a training run) writes only in --out: into an existing folder whose parent is
    append-only or immutable it ran before the claim lock beside --out, and must still run, making nothing
    beside it; a second run into it is refused by the folder's own lock."""
    parent = tmp_path / "parent"
    (parent / "run").mkdir(parents=True)
    for flag in ("+a", "+i"):
        try:
            _chattr(flag, parent)
            with claim_output(parent / "run", "t", staged=False, owns=["a.txt"]) as claim:
                with pytest.raises(OutputError, match="another run is writing it now"):
                    claim_output(parent / "run", "t", staged=False, resume=True)
                (claim.path / "a.txt").write_text("x")
            assert os.listdir(parent) == ["run"]
            with pytest.raises(OutputError, match=f"{parent} is {'append-only' if flag == '+a' else 'immutable'}"):
                claim_output(parent / "run", "t", overwrite=True)  # a staged run renames in the parent
        finally:
            subprocess.run(["chattr", "-a", "-i", str(parent)], capture_output=True)
        assert os.listdir(parent) == ["run"] and sorted(os.listdir(parent / "run")) == [".moirs-gym.json", "a.txt"]
        shutil.rmtree(parent / "run")
        (parent / "run").mkdir()


def test_a_ctrl_c_while_an_unstaged_overwrite_clears_the_folder_leaves_it_recognised(tmp_path, monkeypatch):
    """An unstaged --overwrite removes the earlier run's files before the run: it removed the manifest among
    them, so a Ctrl-C there left files and no manifest, and every later run refused the folder as not written
    by moirs-gym. The manifest stays until it is rewritten."""
    from moirs_gym import outdir

    out = tmp_path / "out"
    with claim_output(out, "t", staged=False, owns=["a.txt", "b.txt"]) as claim:
        (claim.path / "a.txt").write_text("earlier")
        (claim.path / "b.txt").write_text("earlier")
    real = outdir._remove

    def interrupted(path):  # the first file removed, then Ctrl-C
        real(path)
        raise KeyboardInterrupt

    monkeypatch.setattr(Path, "iterdir", lambda self: iter(sorted(self / n for n in os.listdir(self))))  # manifest 1st
    monkeypatch.setattr(outdir, "_remove", interrupted)
    with pytest.raises(KeyboardInterrupt):
        claim_output(out, "t", staged=False, overwrite=True, owns=["a.txt", "b.txt"])
    monkeypatch.undo()
    assert (out / MANIFEST).is_file()
    with claim_output(out, "t", staged=False, overwrite=True, owns=["a.txt", "b.txt"]) as claim:
        assert claim.replaces
    assert sorted(os.listdir(out)) == [MANIFEST]


# A staged run replacing an earlier --out (argv[1]), Ctrl-C'd just after --out is renamed away.
BETWEEN_RENAMES = """
import os, signal, sys
from pathlib import Path
from moirs_gym.outdir import claim_output
out = Path(sys.argv[1])
with claim_output(out, "t") as claim, claim.staged() as stage:
    (stage / "a.txt").write_text("earlier")
real = Path.rename
def rename(self, target):
    done = real(self, target)
    if self == out:  # --out renamed away: Ctrl-C now
        os.kill(os.getpid(), signal.SIGINT)
    return done
try:
    with claim_output(out, "t", overwrite=True) as claim, claim.staged() as stage:
        (stage / "a.txt").write_text("new")
        Path.rename = rename  # after the claim's own rename check
except KeyboardInterrupt:
    sys.exit(130)
"""


def test_a_ctrl_c_between_the_final_renames_leaves_an_out(tmp_path):
    """A staged run replacing an earlier one renames --out away, then its stage into place: a Ctrl-C between
    the two left no --out at all (only .NAME.old-X, restored by a later run), where README says an interrupted
    run leaves the folder as it was. The two renames are one step now: the Ctrl-C lands after them. (In a
    process of its own: a signal blocked in this thread only may be taken by another thread's.)"""
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-c", BETWEEN_RENAMES, str(out)], env=ENV, capture_output=True, text=True)
    assert done.returncode == 130, done.stderr
    assert (out / "a.txt").read_text() == "new"


# A staged run replacing an earlier --out (argv[1]), Ctrl-C'd while the earlier run is being removed.
WHILE_REMOVING = """
import os, signal, sys
from pathlib import Path
from moirs_gym import outdir
from moirs_gym.outdir import claim_output
out = Path(sys.argv[1])
with claim_output(out, "t") as claim, claim.staged() as stage:
    (stage / "a.txt").write_text("earlier")
real = outdir._remove_old
def remove_old(old):
    os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C now, the new run in place
    real(old)
outdir._remove_old = remove_old
claim = claim_output(out, "t", overwrite=True)
try:
    with claim.staged() as stage:
        (stage / "a.txt").write_text("new")
except KeyboardInterrupt:
    sys.exit(130 if claim.placed else 1)
"""


def test_a_ctrl_c_while_the_earlier_run_is_removed_leaves_nothing_beside_out(tmp_path):
    """A Ctrl-C while a staged run removed the earlier run it replaced left that run beside --out
    (.NAME.old-X) until a later run into it, and the claim did not tell that its outputs were in place:
    `design` said "interrupted; OUT left as it was" of an --out holding the new run."""
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-c", WHILE_REMOVING, str(out)], env=ENV, capture_output=True, text=True)
    assert done.returncode == 130, done.stderr
    assert (out / "a.txt").read_text() == "new"
    assert sorted(os.listdir(tmp_path)) == ["out"]


def test_what_a_run_killed_in_the_claim_s_rename_check_left_is_restored_removed_or_kept(tmp_path, capsys):
    """The check renames an existing --out away and back: a run killed between left it as .NAME.moved-X. The
    next run puts it back; if the user has made a new --out meanwhile, an empty one is removed and one with
    files is kept (it may be an earlier run the user had asked to replace, or had not yet)."""
    out = tmp_path / "out"
    with claim_output(out, "t") as claim, claim.staged() as stage:
        (stage / "a.txt").write_text("earlier")
    moved = tmp_path / ".out.moved-0123abcd"
    out.rename(moved)
    with claim_output(out, "t", overwrite=True) as claim:  # restored, then replaced as asked
        assert claim.replaces and (out / "a.txt").read_text() == "earlier"
    assert sorted(os.listdir(tmp_path)) == ["out"]
    out.rename(moved)
    out.mkdir()  # the user made a new, empty --out
    claim_output(out, "t").close()
    kept = tmp_path / ".out.kept-0123abcd"  # under a name the next runs leave alone: noted once, not every run
    assert sorted(os.listdir(tmp_path)) == [kept.name, "out"] and (kept / "a.txt").read_text() == "earlier"
    assert f"note: {kept} is {out} as it was before a run was killed; kept" in capsys.readouterr().err
    empty = tmp_path / ".out.moved-4567cdef"
    empty.mkdir()
    claim_output(out, "t").close()
    assert sorted(os.listdir(tmp_path)) == [kept.name, "out"] and "note" not in capsys.readouterr().err


def test_an_earlier_out_kept_beside_is_renamed_after_its_own_folder(tmp_path, capsys):
    """.NAME.moved-X became .NAME.kept-X by replacing every ".moved-" in it: of an --out named a.moved-b, the
    kept folder was .a.kept-b.kept-X, named as if it were the --out a.kept-b's."""
    out = tmp_path / "a.moved-b"
    moved = tmp_path / ".a.moved-b.moved-0123abcd"
    moved.mkdir()
    (moved / "a.txt").write_text("earlier")
    out.mkdir()  # the user made a new, empty --out
    claim_output(out, "t").close()
    assert sorted(os.listdir(tmp_path)) == [".a.moved-b.kept-0123abcd", "a.moved-b"]
    capsys.readouterr()


def test_leftovers_beside_out_are_cleared_under_the_claim_only(tmp_path):
    """What killed runs leave beside --out is cleared under the lock beside it: a run that finds that lock held
    touches nothing there (it had restored a live run's --out, mid-check, under it), and a stage a run left
    before it locked it is removed at once (it refused every run for a minute as 'starting into it now')."""
    out = tmp_path / "out"
    live = claim_output(out, "t")
    mid_check = tmp_path / ".out.old-0123abcd"  # as the live run's check had named --out, renamed away
    mid_check.mkdir()
    before = sorted(os.listdir(tmp_path))
    with pytest.raises(OutputError, match="another run is writing it now"):
        claim_output(out, "t")
    assert sorted(os.listdir(tmp_path)) == before and not out.exists()
    live.close()
    mid_check.rmdir()
    unlocked = tmp_path / ".out.tmp-12345-0123abcd"  # a run killed before it locked its stage
    unlocked.mkdir()
    with claim_output(out, "t") as claim, claim.staged() as stage:
        (stage / "a.txt").write_text("new")
    assert sorted(os.listdir(tmp_path)) == ["out"]


TRIALS = 8  # unfixed, both claimed the folder in about one trial in five
# A staged run into argv[2] started at the instant argv[1]: two of these race for one --out.
RACER = """
import sys, time
from moirs_gym.outdir import OutputError, claim_output
at, out, me = float(sys.argv[1]), sys.argv[2], sys.argv[3]
time.sleep(max(at - time.time() - 0.01, 0))
while time.time() < at:  # both at once, to the microsecond
    pass
try:
    with claim_output(out, "t") as claim, claim.staged() as stage:
        (stage / "who.txt").write_text(me)
        time.sleep(0.2)  # the other claims it meanwhile
except OutputError as e:
    print(e)
    sys.exit(2)
"""


def test_two_runs_started_at_the_same_instant_into_one_out_one_refuses_at_once(tmp_path):
    """Both runs looked for the other's staging folder before either had made one: both ran, and the one
    that finished second said files "appeared in it during the run" (or lost its outputs on a rename)."""
    for trial in range(TRIALS):
        out = tmp_path / f"run{trial}"
        at = str(time.time() + 0.5)  # after both have started and imported
        racers = [
            subprocess.Popen(
                [sys.executable, "-c", RACER, at, str(out), me], env=ENV, stdout=subprocess.PIPE, text=True
            )
            for me in "ab"
        ]
        said = [r.communicate(timeout=60)[0] for r in racers]
        codes = [r.returncode for r in racers]
        assert sorted(codes) == [0, 2], (trial, said)
        assert "another run is" in said[codes.index(2)] or "holds an earlier t run" in said[codes.index(2)], said
        assert (out / "who.txt").read_text() == "ab"[codes.index(0)]
    assert sorted(os.listdir(tmp_path)) == sorted(f"run{i}" for i in range(TRIALS))  # nothing kept beside, no lock


def test_an_earlier_run_that_cannot_be_removed_leaves_the_new_run_in_place(tmp_path, monkeypatch, capsys):
    """The new run is already in place when the earlier one's removal fails (a file it may not delete):
    not an error claiming the folder was left as it was, but a note saying where the rest is."""
    from moirs_gym import outdir

    with claim_output(tmp_path / "run", "t") as claim, claim.staged() as stage:
        (stage / "a.txt").write_text("earlier")

    def refuse(old):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(outdir, "_remove_old", refuse)
    with claim_output(tmp_path / "run", "t", overwrite=True) as claim, claim.staged() as stage:
        (stage / "a.txt").write_text("new")
    assert (tmp_path / "run" / "a.txt").read_text() == "new"
    left = [p for p in tmp_path.iterdir() if p.name.startswith(".run.old-")]
    assert len(left) == 1 and (left[0] / "a.txt").read_text() == "earlier"
    err = capsys.readouterr().err
    assert "holds the new run, but the earlier one could not be removed (Operation not permitted)" in err
    assert str(left[0]) in err
    with claim_output(tmp_path / "run", "t", overwrite=True) as claim, claim.staged() as stage:  # a later run
        (stage / "a.txt").write_text("later")
    assert (tmp_path / "run" / "a.txt").read_text() == "later"
    assert f"could not remove {left[0]}, left by an earlier run" in capsys.readouterr().err


def test_files_appearing_in_out_during_a_run_keep_both_theirs_and_the_runs_outputs(tmp_path):
    """A user's file dropped into --out while a run writes: it is not replaced, and the run's finished
    outputs are not thrown away either, but kept beside it under a name the error gives."""
    from moirs_gym.outdir import OutputError

    out = tmp_path / "run"
    with pytest.raises(OutputError) as err, claim_output(out, "t") as claim, claim.staged() as stage:
        (stage / "design.json").write_text("{}")
        out.mkdir()  # the user's file appears while the run writes
        (out / "notes.txt").write_text("mine")
    assert (out / "notes.txt").read_text() == "mine" and sorted(os.listdir(out)) == ["notes.txt"]
    kept = [p for p in tmp_path.iterdir() if p.name.startswith(".run.kept-")]
    assert len(kept) == 1 and (kept[0] / "design.json").read_text() == "{}"
    assert "files appeared in it during the run" in str(err.value) and str(kept[0]) in str(err.value)


def test_a_ctrl_c_held_while_the_claim_renames_out_away_leaves_no_stage_to_refuse_the_next_run(tmp_path: Path):
    """The claim holds Ctrl-C while an existing --out is renamed away and back, so it lands in claim_output
    just after: its stage was left, and the next run was refused as 'starting into it now' for a minute."""
    from moirs_gym import errors

    out = tmp_path / "out"
    out.mkdir()

    renames = []

    def press_ctrl_c_while_held(frame, event, arg):  # just after the check renamed --out away
        if event == "c_return" and getattr(arg, "__name__", "") == "rename":
            renames.append(frame)
            if len(renames) == 2:  # the stage's rename, then --out's
                sys.setprofile(None)
                os.kill(os.getpid(), signal.SIGINT)  # to the process, as a terminal's: any thread may take it
                assert not out.exists()

    previous = signal.signal(signal.SIGINT, errors._on_ctrl_c)
    idle = threading.Event()
    other = threading.Thread(target=idle.wait)  # as torch's or tqdm's: the kernel gives it the signal
    other.start()
    try:
        sys.setprofile(press_ctrl_c_while_held)
        with pytest.raises(KeyboardInterrupt):
            claim_output(out, "design")
    finally:
        sys.setprofile(None)
        idle.set()
        other.join()
        signal.signal(signal.SIGINT, previous)
        errors._ctrl_c.clear()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"] and len(renames) == 2
    claim_output(out, "design").close()
