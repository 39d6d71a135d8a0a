"""Ctrl-C that a library swallows or turns into another error still stops a run as interrupted, in process."""

from __future__ import annotations

import contextlib
import signal
from pathlib import Path

import pytest


def _swallow_ctrl_c_at_first_evaluation(monkeypatch, then: BaseException | None = None) -> list:
    """The first evaluation gets a Ctrl-C and swallows it, as trimesh's import guards (``except
    BaseException``) do when it lands in their import; ``then`` is raised afterwards (numba reports
    a Ctrl-C during its cache loading as a SystemError)."""
    from moirs_gym import evaluator

    calls: list = []
    real = evaluator.Evaluator.evaluate

    def evaluate(self, *args, **kwargs):
        if not calls:
            calls.append(1)
            with contextlib.suppress(BaseException):  # the library's swallowing
                signal.raise_signal(signal.SIGINT)
            if then is not None:
                raise then
        return real(self, *args, **kwargs)

    monkeypatch.setattr(evaluator.Evaluator, "evaluate", evaluate)
    return calls


@pytest.mark.parametrize(
    "then", [None, SystemError("returned a result with an exception set")], ids=["swallowed", "turned-into-an-error"]
)
def test_a_ctrl_c_a_library_swallows_still_stops_the_design(tmp_path: Path, monkeypatch, capsys, then):
    """Before, such a Ctrl-C was lost and the run went on to the end (or ended in a traceback)."""
    from moirs_gym import cli

    calls = _swallow_ctrl_c_at_first_evaluation(monkeypatch, then)
    out = tmp_path / "out"
    args = ["design", "--task", "case-I-A", "--agent", "ga", "--budget", "60", "--workers", "1"]
    code = cli.main([*args, "--surrogate", "none", "--no-verify", "--out", str(out)])
    err = capsys.readouterr().err
    assert calls and code == 130, err[-2000:]
    assert "interrupted" in err and "Traceback" not in err
    assert not out.exists()
    from moirs_gym.errors import interrupted

    assert not interrupted()  # forgotten once the command returns: later runs in this process go on


@pytest.mark.parametrize("command", ["verify", "evaluate"])
def test_a_ctrl_c_a_library_swallows_stops_verify_and_evaluate(tmp_path: Path, monkeypatch, capsys, command: str):
    """Before, only design and train looked for a swallowed Ctrl-C: verify wrote its --out folder and
    evaluate printed its report, both exiting 0 (`timeout -s INT 1 moirs-gym verify ...` landed in trimesh's
    import, whose guard swallowed it)."""
    from moirs_gym import cli

    calls = _swallow_ctrl_c_at_first_evaluation(monkeypatch)
    out = tmp_path / "out"
    args = [command, "H1-H2(45)-L3(45,S1)", "--task", "case-II-A"]
    code = cli.main([*args, "--out", str(out)] if command == "verify" else args)
    captured = capsys.readouterr()
    assert calls and code == 130, captured.err[-2000:]
    assert captured.err.strip().endswith("moirs-gym: interrupted") and "Traceback" not in captured.err
    assert not out.exists() and not list(tmp_path.iterdir())  # no folder, no staging folder left


def test_a_ctrl_c_swallowed_by_trimesh_import_stops_at_the_import(capsys):
    """trimesh is imported on first use, inside a command's body: a Ctrl-C its import guards swallow
    stops the command there, before it writes anything."""
    from moirs_gym.errors import run_main
    from moirs_gym.geometry import import_trimesh

    went_on: list = []

    def body() -> int:
        with contextlib.suppress(BaseException):  # trimesh's import guard
            signal.raise_signal(signal.SIGINT)
        import_trimesh()
        went_on.append(1)
        return 0

    assert run_main("prog", body) == 130
    assert not went_on
    assert capsys.readouterr().err == "prog: interrupted\n"


def test_a_client_that_never_connected_is_deleted_without_a_message():
    """Ctrl-C inside BulletClient.__init__ left one without _client; pybullet_utils' __del__ then printed an
    AttributeError after the command's "interrupted" line."""
    import subprocess
    import sys

    code = "from moirs_gym.bullet import BulletClient\nclient = BulletClient.__new__(BulletClient)\ndel client\n"
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and "Error" not in run.stderr, run.stderr


def test_train_says_how_to_resume_after_an_error_a_ctrl_c_set_off(tmp_path: Path, monkeypatch, capsys):
    """Before, such an error ended train.py with a bare "interrupted" line, without its resume line."""
    import train
    from moirs_gym import jit

    jit.warm_up.cache_clear()  # its one evaluation is where the Ctrl-C lands
    calls = _swallow_ctrl_c_at_first_evaluation(monkeypatch, SystemError("returned a result with an exception set"))
    out = tmp_path / "run"
    code = train.main(["--env", "moirs/CaseIA-v0", "--timesteps", "64", "--n-envs", "1", "--out", str(out)])
    err = capsys.readouterr().err
    assert calls and code == 130, err[-2000:]
    assert "Traceback" not in err
    assert f"train.py: interrupted before the first checkpoint, so there is none to resume from; {out}" in err, err


def test_train_stops_on_a_ctrl_c_swallowed_while_the_kernels_warm_up(tmp_path: Path, monkeypatch, capsys):
    """Before, a Ctrl-C that landed in warm_up's evaluation and was swallowed there was lost: the training
    ran to its end (once for 10 minutes) and exited 0."""
    import train
    from moirs_gym import jit

    jit.warm_up.cache_clear()  # its one evaluation is where the Ctrl-C lands
    calls = _swallow_ctrl_c_at_first_evaluation(monkeypatch)
    out = tmp_path / "run"
    code = train.main(["--env", "moirs/CaseIA-v0", "--timesteps", "64", "--n-envs", "1", "--out", str(out)])
    err = capsys.readouterr().err
    assert calls and code == 130, err[-2000:]
    assert "Traceback" not in err and not (out / "model.policy.zip").exists(), err[-2000:]


def _loading(pid: int) -> bool:
    """The process has numpy's extension mapped: past the interpreter's start, in the command's imports."""
    try:
        return "numpy" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


@pytest.mark.parametrize(
    ("argv", "prog"),
    [
        (
            ["-m", "moirs_gym", "design", "--task", "case-I-A", "--agent", "ga", "--budget", "60", "--no-verify"],
            "moirs-gym",
        ),
        (["train.py", "--env", "moirs/CaseIA-v0", "--timesteps", "64"], "train.py"),
        (["evaluate.py", "--agents", "random", "--tasks", "case-I-A", "--budget", "10"], "evaluate.py"),
    ],
    ids=["moirs-gym", "train.py", "evaluate.py"],
)
def test_a_ctrl_c_while_a_command_loads_is_one_line(tmp_path: Path, argv: list[str], prog: str):
    """Before, a Ctrl-C during the imports (before run_main) printed a KeyboardInterrupt traceback."""
    import os
    import subprocess
    import sys
    import time

    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root)}
    command = [sys.executable, *argv, "--out", str(tmp_path / "out")]
    proc = subprocess.Popen(command, cwd=root, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30
    while not _loading(proc.pid) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    proc.send_signal(signal.SIGINT)
    err = proc.communicate(timeout=60)[1]
    assert proc.returncode == 130, err[-3000:]
    assert err.strip() == f"{prog}: interrupted", err[-3000:]
    assert not (tmp_path / "out").exists()


def test_importing_the_package_leaves_ctrl_c_to_its_user():
    import subprocess
    import sys

    code = "import signal, moirs_gym\nassert signal.getsignal(signal.SIGINT) is signal.default_int_handler\n"
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr


def test_the_workers_of_a_command_keep_ignoring_ctrl_c(tmp_path: Path):
    """A spawned worker gets its parent's argv (a console script's name) and imports the package again:
    the command's load-time handler took over there, and a Ctrl-C or SIGTERM made each worker print its
    own "interrupted" line and exit, instead of being ended by its parent."""
    import subprocess
    import sys

    script = tmp_path / "probe.py"
    script.write_text(
        "import signal, sys\n"
        "def handler():\n"
        "    return signal.getsignal(signal.SIGINT) is signal.SIG_IGN, signal.getsignal(signal.SIGTERM)\n"
        "if __name__ == '__main__':\n"
        "    sys.argv[0] = '/usr/local/bin/moirs-gym'  # as the console script runs\n"
        "    from moirs_gym import workers\n"
        "    with workers.pool(1) as ex:\n"
        "        print(*ex.submit(handler).result())\n"
    )
    run = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == ["True", str(signal.SIG_DFL)], run.stdout  # ignored, and SIGTERM ends it


# run_main's body, ended by a Ctrl-C whose handler runs at each line of the flag's clear() (in run_main's finally).
HANDLER_IN_CLEAR = """
import sys
from moirs_gym import errors

def trace(frame, event, arg):
    if frame.f_code.co_name == "clear" and frame.f_locals.get("self") is errors._ctrl_c:
        def line(frame, event, arg):
            if event == "line":
                errors._ctrl_c.set()  # as _on_ctrl_c does, run between two of clear's lines
            return line
        return line
    return None

def body():
    sys.settrace(trace)
    return 0

sys.exit(errors.run_main("t", body))
"""


def test_a_ctrl_c_landing_while_the_flag_is_cleared_does_not_hang_the_command():
    """The Ctrl-C flag was a threading.Event, whose set() and clear() take a lock: a Ctrl-C (or SIGTERM) whose
    handler ran while the main thread held it (a study interrupted as run_main ended) waited for it forever,
    and so did every later Ctrl-C and SIGTERM; only SIGKILL ended the command."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    try:
        done = subprocess.run([sys.executable, "-c", HANDLER_IN_CLEAR], env=env, capture_output=True, timeout=20)
    except subprocess.TimeoutExpired:
        pytest.fail("the handler waited for the lock its own thread held")
    assert done.returncode == 0, done.stderr


def test_a_full_disk_says_how_to_go_on_as_a_ctrl_c_does(capsys):
    """A full disk printed only "[Errno 28] ... writing X", not the checkpoint to resume from or that a rerun
    finishes the study, which the Ctrl-C line of the same command says."""
    import errno

    from moirs_gym.errors import EXIT_INPUT, run_main

    def full() -> int:
        raise OSError(errno.ENOSPC, "No space left on device", "out/results.csv")

    line = "train.py: interrupted; resume from the last checkpoint (512 steps): --resume out/ckpt.zip"
    assert run_main("train.py", full, interrupted_line=lambda: line) == EXIT_INPUT
    assert capsys.readouterr().err.splitlines() == [
        "train.py: error: [Errno 28] No space left on device: 'out/results.csv'",
        "train.py: stopped (the disk is full: free some space first); resume from the last checkpoint (512 steps): "
        "--resume out/ckpt.zip",
    ]
    assert run_main("moirs-gym", full) == EXIT_INPUT  # no way to go on to tell (design: --out is as it was)
    assert len(capsys.readouterr().err.splitlines()) == 1

    def denied() -> int:
        raise PermissionError(errno.EACCES, "Permission denied", "out")

    assert run_main("train.py", denied, interrupted_line=lambda: line) == EXIT_INPUT
    assert len(capsys.readouterr().err.splitlines()) == 1  # another error: resuming would not help
