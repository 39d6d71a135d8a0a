"""What long commands say while they work: the path verification of ``moirs-gym design``, train.py's
missing-extra error and its Ctrl-C line."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from moirs_gym.cli import main

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # train.py is a top-level script

import train  # noqa: E402


def test_design_says_when_the_path_verification_starts_and_how_it_ended(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["design", "--task", str(ROOT / "envs" / "case_I_B.yaml"), "--agent", "random", "--budget", "40"]
    code = main([*argv, "--out", str(out)])
    err = [line.split("\r")[-1] for line in capsys.readouterr().err.splitlines()]
    record = json.loads((out / "design.json").read_text())
    tried = record["verification"]["tried"]
    assert record["feasible"] and tried and code == (0 if any(t["verified"] for t in tried) else 3)
    # One line as each check starts and one as it ends, for every design checked, in order.
    for t in tried:
        name = f"{t['composition']} on case-I-B"
        starts = [i for i, line in enumerate(err) if line.startswith(f"moirs-gym: verifying {name}: ")]
        ends = [i for i, line in enumerate(err) if line.startswith(f"moirs-gym: {name}: ")]
        assert len(starts) == 1 and len(ends) == 1 and starts[0] < ends[0], err
        verdict = err[ends[0]]
        assert ("path found" in verdict) == t["verified"]
        if not t["verified"]:
            assert f"verification FAILED: {t['reason']}" in verdict
    path = json.loads((out / "path.json").read_text())
    assert path["composition"] == record["composition"]
    # Without verification there is nothing to announce.
    assert main([*argv, "--out", str(tmp_path / "quiet"), "--no-verify"]) == 3
    assert "verif" not in capsys.readouterr().err


def test_train_without_tensorboard_is_one_line_before_any_file(tmp_path, monkeypatch, capsys):
    # SB3 looks for TensorBoard once, when first imported: imported here first, it keeps the real one for
    # the tests after this one, whichever order they run in.
    import stable_baselines3.common.logger  # noqa: F401
    import stable_baselines3.common.utils  # noqa: F401

    # What an environment without the `train` extra looks like to an import.
    monkeypatch.setitem(sys.modules, "tensorboard", None)
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)
    out = tmp_path / "run"
    assert train.main(["--env", "moirs/CaseIA-v0", "--timesteps", "64", "--n-envs", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("train.py: error: TensorBoard is not installed"), err
    assert "pip install 'moirs-gym[train]'" in err[0]
    assert not out.exists()


def test_train_interrupt_line_names_the_last_checkpoint_or_what_is_left(tmp_path):
    out = tmp_path / "run"
    none = "train.py: interrupted before the first checkpoint, so there is none to resume from"
    assert train.interrupted(out) == f"{none}; nothing was written to {out}"
    (out / "checkpoints").mkdir(parents=True)
    (out / "config.yaml").write_text("{}\n")
    assert train.interrupted(out) == f"{none}; {out} holds checkpoints/ (empty), config.yaml"
    for steps in (128, 1024, 256):
        (out / "checkpoints" / f"ppo_{steps}_steps.zip").write_bytes(b"")
    last = out / "checkpoints" / "ppo_1024_steps.zip"
    resume = f"resume from the last checkpoint (1024 steps): --resume {last}"
    assert train.interrupted(out) == f"train.py: interrupted; {resume}"
    # A run of --seeds continues as a run of its own: the line gives its --seed and --out too.
    own = f"resume from the last checkpoint (1024 steps): --seed 3 --out {out} --resume {last}"
    assert train.interrupted(out, 3) == f"train.py: seed 3 interrupted; {own}"


def test_a_reader_that_stops_early_is_no_error(tmp_path):
    """`moirs-gym evaluate ... | head -1`: the pipe closes before the command writes; exit 141 (as SIGPIPE), quietly."""
    import subprocess

    argv = [sys.executable, "-m", "moirs_gym.cli", "evaluate", "H1-H2-L3(S1)", "--task", "case-I-A", "--json"]
    run = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=tmp_path)
    run.stdout.close()  # the reader is gone before the first line
    err = run.stderr.read().decode()
    assert run.wait() == 141 and err == "", err


def test_design_s_verdict_counts_one_design_in_the_singular(tmp_path):
    """The verdict line said "NO path verified for the 1 designs checked" and "after 1 better design(s)"."""
    from moirs_gym.agents.common import DesignResult
    from moirs_gym.cli import design_summary
    from moirs_gym.design import Design
    from moirs_gym.design_run import FrontEntry, RunOutcome
    from moirs_gym.evaluator import evaluate
    from moirs_gym.planning import verify
    from moirs_gym.task import as_task

    task, design = as_task("case-II-A"), Design.parse("H1-H2(45)-L3(45,S1)")
    evaluation = evaluate(design, task)
    result = DesignResult("ga", design, evaluation, [], 1, 1, 0, 0.0)
    for plan, checked, said in [
        (verify(design, task, evaluation, planning_checks=1, alternatives=0), 1, "for the 1 design checked ("),
        (verify(design, task, evaluation), 2, ", after 1 better design without a path"),
    ]:
        assert plan.success == (checked == 2)  # no path in 1 check; one in the default budget
        chosen = FrontEntry(design, evaluation, plan, checked=checked)
        status = "verified" if plan.success else "no verified path"
        outcome = RunOutcome(tmp_path, result, status, [chosen.to_dict(True)], [chosen], chosen)
        assert said in design_summary(outcome)


def test_design_counts_one_evaluation_in_the_singular(tmp_path, capsys):
    """The zero-shot designer evaluates one design: '1 evaluation in', not '1 evaluations in'."""
    policy = ROOT / "assets" / "policies" / "ppo_design_v1.policy.zip"
    argv = ["design", "--agent", "ppo", "--model", str(policy), "--samples", "1", "--task", "case-I-B", "--no-verify"]
    assert main([*argv, "--out", str(tmp_path / "run")]) in (3, 4)
    assert "\n1 evaluation in " in "\n" + capsys.readouterr().out
