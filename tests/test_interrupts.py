"""Interrupted runs (slow): Ctrl-C and SIGKILL of ``moirs-gym design``, ``evaluate.py`` and ``train.py``.

Each command runs as a real process in its own session; Ctrl-C is SIGINT to the whole process group,
as a terminal sends it. After the signal: Ctrl-C exits with status 130 and one line saying so (no
traceback from the command or its workers); neither signal leaves a visible partial ``--out`` of a
staged command nor a worker process behind; an ``evaluate.py`` study rerun resumes from its journal.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
CASE = str(ROOT / "envs" / "case_I_A.yaml")
WAIT = 600.0  # s: a generous cap on waiting for a condition on a loaded machine (not a speed test)

pytestmark = pytest.mark.slow


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


class Run:
    """A command started in its own session, stderr to a file, with its descendants tracked by pid."""

    def __init__(self, argv: list[str], cwd: Path):
        self.err_path = cwd / f"stderr-{time.monotonic_ns()}.txt"
        with open(self.err_path, "wb") as err:  # the child keeps its own descriptor
            # A shell starts background jobs with SIGINT ignored, and exec keeps that: give the run the
            # default disposition back, as an interactive terminal would.
            self.proc = subprocess.Popen(
                argv,
                cwd=cwd,
                env=_env(),
                stdout=subprocess.DEVNULL,
                stderr=err,
                start_new_session=True,
                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
            )
        self.seen: dict[int, str] = {}  # descendant pid -> its start time (tells a reused pid apart)

    @property
    def stderr(self) -> str:
        return self.err_path.read_text(errors="replace")

    def descendants(self) -> dict[int, str]:
        """Live descendants now (by parent pid), remembered for the orphan check."""
        parents = {}
        for entry in Path("/proc").iterdir():
            if entry.name.isdigit():
                stat = _stat(int(entry.name))
                if stat is not None:
                    parents[int(entry.name)] = stat
        found, frontier = {}, {self.proc.pid}
        while frontier:
            kids = {pid for pid, st in parents.items() if st[1] in frontier and pid not in found}
            found.update({pid: parents[pid][2] for pid in kids})
            frontier = kids
        self.seen.update(found)
        return found

    def wait_for(self, condition, what: str) -> None:
        deadline = time.monotonic() + WAIT
        while not condition():
            self.descendants()
            assert self.proc.poll() is None, f"exited ({self.proc.returncode}) before {what}:\n{self.stderr[-2000:]}"
            assert time.monotonic() < deadline, f"no {what} within {WAIT} s:\n{self.stderr[-2000:]}"
            time.sleep(0.2)
        self.descendants()

    def interrupt(self) -> int:
        """Ctrl-C: SIGINT to the process group. Returns the exit status."""
        os.killpg(self.proc.pid, signal.SIGINT)
        return self._finish()

    def kill(self) -> int:
        self.proc.kill()
        return self._finish()

    def terminate(self) -> int:
        """SIGTERM to the command alone, as ``kill`` and job schedulers send it."""
        self.proc.terminate()
        return self._finish()

    def _finish(self) -> int:
        return self.proc.wait(timeout=WAIT)

    def orphans(self) -> list[int]:
        """Descendants seen while it ran, or members of its process group, still alive after a few seconds.

        A worker computing on after its parent died would live far longer than that (the long runs below).
        """
        deadline = time.monotonic() + 5.0
        while True:
            alive = [pid for pid, start in self.seen.items() if (_stat(pid) or (0, 0, None))[2] == start]
            alive += [pid for pid in _group(self.proc.pid) if pid not in alive]
            if not alive or time.monotonic() > deadline:
                return alive
            time.sleep(0.2)


def _stat(pid: int) -> tuple[str, int, str] | None:
    """(state, parent pid, start time) of a live, non-zombie process; None otherwise."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()
    if fields[0] in ("Z", "X"):
        return None
    return fields[0], int(fields[1]), fields[19]


def _group(pgid: int) -> list[int]:
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and _stat(int(entry.name)) is not None:
            try:
                if os.getpgid(int(entry.name)) == pgid:
                    pids.append(int(entry.name))
            except ProcessLookupError:
                continue
    return pids


def _said_interrupted(stderr: str, prefix: str) -> str:
    """The one line of stderr saying the run was interrupted (its own line, not glued to a progress bar).

    Fails on a traceback (of the command or of a worker) or on a second such line.
    """
    lines = [chunk.split("\r")[-1].strip() for chunk in stderr.split("\n")]
    lines = [ln for ln in lines if ln and not re.search(r"\d+%\|", ln)]  # progress-bar redraws
    assert "Traceback" not in stderr and not any("KeyboardInterrupt" in ln for ln in lines), stderr[-3000:]
    said = [ln for ln in lines if "interrupted" in ln]
    assert len(said) == 1 and said[0].startswith(f"{prefix}: interrupted"), stderr[-3000:]
    return said[0]


def _workers(run: Run, cpu_seconds: float = 0.0) -> int:
    """Python processes below the run that have used at least ``cpu_seconds`` of CPU."""
    return sum(1 for pid in run.descendants() if "python" in _cmdline(pid) and _cpu(pid) >= cpu_seconds)


def _cpu(pid: int) -> float:
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return 0.0
    fields = text[text.rindex(")") + 2 :].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


# -- moirs-gym design --------------------------------------------------------------------------------
def _design(tmp_path: Path, out: Path, extra: tuple[str, ...]) -> Run:
    argv = [sys.executable, "-m", "moirs_gym.cli", "design", "--task", CASE, "--agent", "ga", *extra]
    argv += ["--budget", "100000", "--generations", "100000", "--workers", "2", "--out", str(out)]
    return Run(argv, tmp_path)


def _evaluating(run: Run) -> bool:
    """The GA's pool is up (two worker processes) and its bar counts evaluations."""
    return _workers(run) >= 2 and any(f" {n}/100000" in run.stderr for n in range(50, 10000))


def _runs_computing(run: Run) -> bool:
    """Two runs side by side (``--runs 2``), each in a worker process that has computed for a while."""
    return _workers(run, cpu_seconds=3.0) >= 2


@pytest.mark.parametrize("how", ["interrupt", "terminate", "kill"])
@pytest.mark.parametrize(
    ("extra", "ready"), [((), _evaluating), (("--runs", "2"), _runs_computing)], ids=["evaluators", "runs"]
)
def test_design_interrupted_leaves_no_out_folder_and_no_workers(tmp_path, how, extra, ready):
    out = tmp_path / "out"
    run = _design(tmp_path, out, extra)
    run.wait_for(lambda: ready(run), "two worker processes at work")
    status = getattr(run, how)()
    if how in ("interrupt", "terminate"):  # SIGTERM as Ctrl-C: the staging folder is removed too
        assert status == 130, run.stderr[-2000:]
        _said_interrupted(run.stderr, "moirs-gym")
        assert not list(tmp_path.glob(".out*"))
    else:
        assert status == -signal.SIGKILL
    assert run.orphans() == []
    assert not out.exists()  # outputs are staged in a hidden folder, renamed into place only at the end


# -- evaluate.py -------------------------------------------------------------------------------------
def _study(out: Path) -> list[str]:
    argv = [sys.executable, str(ROOT / "evaluate.py"), "--agents", "random", "--tasks", CASE, "--budget", "100"]
    return [*argv, "--seeds", ",".join(map(str, range(40))), "--jobs", "2", "--out", str(out)]


def _journal(out: Path) -> int:
    path = out / "runs.partial.jsonl"
    return len(path.read_text().splitlines()) if path.is_file() else 0


@pytest.mark.parametrize("how", ["interrupt", "kill"])
def test_evaluate_study_interrupted_then_resumed(tmp_path, how):
    out = tmp_path / "study"
    run = Run(_study(out), tmp_path)
    run.wait_for(lambda: _journal(out) >= 2 and _workers(run) >= 2, "two journalled runs")
    status = getattr(run, how)()
    if how == "interrupt":
        assert status == 130, run.stderr[-2000:]
        _said_interrupted(run.stderr, "evaluate.py")
    else:
        assert status == -signal.SIGKILL
    assert run.orphans() == []
    done = _journal(out)
    assert 2 <= done < 40
    again = Run(_study(out), tmp_path)  # the same command
    assert again._finish() == 0, again.stderr[-2000:]
    assert again.orphans() == []
    assert f"reusing {done} finished runs" in again.stderr
    rows = (out / "results.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 40 and not (out / "runs.partial.jsonl").exists()


def test_evaluate_killed_mid_run_leaves_no_workers(tmp_path):
    """Workers busy with long runs die with the killed parent instead of finishing them."""
    argv = [sys.executable, str(ROOT / "evaluate.py"), "--agents", "random", "--tasks", CASE, "--budget", "100000"]
    run = Run([*argv, "--seeds", "0,1", "--jobs", "2", "--out", str(tmp_path / "long")], tmp_path)
    run.wait_for(lambda: _workers(run, cpu_seconds=5.0) >= 2, "two busy workers")
    assert run.kill() == -signal.SIGKILL
    assert run.orphans() == []


# -- train.py ----------------------------------------------------------------------------------------
def _tiny_config(tmp_path: Path, checkpoint_every: int) -> Path:
    from moirs_gym.agents.ppo import load_config

    cfg = load_config()
    cfg["ppo"].update(n_steps=32, batch_size=16, n_epochs=2)
    cfg["env"] = {}
    cfg["eval"] = {"split": "test", "n_tasks": 1, "freq": 10**9}
    cfg["checkpoint"] = {"freq": checkpoint_every}
    path = tmp_path / f"tiny-{checkpoint_every}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def _train(tmp_path: Path, out: Path, checkpoint_every: int) -> Run:
    argv = [sys.executable, str(ROOT / "train.py"), "--env", "moirs/CaseIA-v0", "--timesteps", "10000000"]
    argv += ["--n-envs", "2", "--out", str(out), "--config", str(_tiny_config(tmp_path, checkpoint_every))]
    return Run(argv, tmp_path)


def _stepping(run: Run) -> bool:
    return _workers(run) >= 2 and any(f" {n}/10000000" in run.stderr for n in range(64, 100000))


@pytest.mark.parametrize("checkpoints", [True, False])
def test_train_ctrl_c_names_the_last_checkpoint_or_says_there_is_none(tmp_path, checkpoints):
    out = tmp_path / "run"
    run = _train(tmp_path, out, 128 if checkpoints else 10**9)
    if checkpoints:
        run.wait_for(lambda: len(list(out.glob("checkpoints/ppo_*"))) >= 2, "two checkpoints")
    else:
        run.wait_for(lambda: _stepping(run), "training steps")
    assert run.interrupt() == 130, run.stderr[-2000:]
    said = _said_interrupted(run.stderr, "train.py")
    if checkpoints:
        steps = {int(p.name.split("_")[1]): p for p in out.glob("checkpoints/ppo_*_steps*.zip")}
        assert f"--resume {steps[max(steps)]}" in said
    else:
        assert "none to resume from" in said and "config.yaml" in said
        assert not list(out.glob("checkpoints/*"))
    assert run.orphans() == []


def test_train_killed_leaves_no_workers(tmp_path):
    run = _train(tmp_path, tmp_path / "run", 10**9)
    run.wait_for(lambda: _stepping(run), "training steps")
    assert run.kill() == -signal.SIGKILL
    assert run.orphans() == []


# -- moirs-gym verify ----------------------------------------------------------------------------------
def test_verify_ctrl_c_mid_planning_is_one_line_and_no_out_folder(tmp_path):
    """A command without a Ctrl-C handler of its own: run_main's one line, no traceback, no --out left."""
    out = tmp_path / "vf"
    argv = [sys.executable, "-m", "moirs_gym.cli", "verify", "H1(-15)-H1(15)-L4(90,C1)-L1-L4(15,S2)"]
    argv += ["--task", CASE, "--planning-checks", "100000000", "--time-limit", "3600", "--out", str(out)]
    run = Run(argv, tmp_path)
    # The whole command takes ~12 s of CPU (imports and IK ~3 s, then planning and timing): 10 s let it finish first.
    run.wait_for(lambda: _cpu(run.proc.pid) >= 5.0, "planning under way")
    assert run.interrupt() == 130
    _said_interrupted(run.stderr, "moirs-gym")
    assert not out.exists() and not list(tmp_path.glob(".vf*"))


def test_a_killed_case_study_script_leaves_no_design_run_going(tmp_path):
    """scripts/design_study.py runs each design in a child process, which dies with it (PR_SET_PDEATHSIG)."""
    argv = [sys.executable, str(ROOT / "scripts" / "design_study.py"), "--seeds", "1", "--cases", "I-A"]
    run = Run([*argv, "--out", str(tmp_path / "study")], tmp_path)
    run.wait_for(lambda: _workers(run, cpu_seconds=2.0) >= 1, "its design run computing")
    assert any("moirs_gym.cli" in _cmdline(pid) for pid in run.descendants())
    assert run.kill() == -signal.SIGKILL
    assert run.orphans() == []
