"""Behaviour cloning on the suite's generating designs (agents/imitation.py, train.py's pretrain step)."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # train.py is a top-level script

import train  # noqa: E402
from moirs_gym.agents.imitation import (  # noqa: E402
    check_pretrain,
    check_source,
    clone,
    demonstrations,
    generator_actions,
    log_likelihood,
)
from moirs_gym.agents.ppo import load_config, load_model, new_model  # noqa: E402
from moirs_gym.design import Design  # noqa: E402
from moirs_gym.distributions import task_by_index  # noqa: E402
from moirs_gym.env import ACTION_GENES, STOP, DesignEnv  # noqa: E402
from moirs_gym.errors import InputError  # noqa: E402

TASKS = [task_by_index("random-dense", "train", i) for i in range(4)]


def test_generator_actions_rebuild_the_generating_design_within_the_masks():
    for task in TASKS:
        actions = generator_actions(task)
        genes = [ACTION_GENES[a] for a in actions if a != STOP]
        assert Design(tuple(genes)).format() == Design.parse(task.extra["generator"]["design"]).format()
    demos = demonstrations(TASKS)
    assert len(demos) == sum(len(generator_actions(t)) for t in TASKS) and not demos.skipped
    assert demos.masks[np.arange(len(demos)), demos.actions].all()  # every expert action is allowed where taken
    # A generating design the rules refuse is skipped and counted, not cloned.
    bad = dataclasses.replace(TASKS[0], extra={"generator": {"design": "L1-H1"}})
    assert generator_actions(bad) is None
    assert demonstrations([bad, TASKS[1]]).skipped == [bad.name]


def test_cloning_reproduces_the_generating_designs_it_was_fit_on():
    config = load_config(ROOT / "agents" / "configs" / "ppo_v1.yaml")
    env = DesignEnv(task=TASKS[0])
    model = new_model(env, config, seed=0)
    demos = demonstrations(TASKS)
    before = log_likelihood(model.policy, demos)
    rows = clone(model.policy, demos, epochs=300, batch_size=16, learning_rate=0.003, seed=0)
    after = log_likelihood(model.policy, demos)
    assert [r["epoch"] for r in rows] == list(range(1, 301)) and rows[-1]["loss"] < rows[0]["loss"]
    assert after["log_likelihood"] > before["log_likelihood"] + 2.0 and after["accuracy"] == 1.0
    # Played greedily on a task it was fit on, the policy builds that task's generating arm, which is feasible.
    obs, _ = env.reset(options={"task": TASKS[2]})
    done = False
    while not done:
        action, _ = model.predict(obs, action_masks=env.action_masks(), deterministic=True)
        obs, _, done, _, info = env.step(int(action))
    assert info["design"] == Design.parse(TASKS[2].extra["generator"]["design"]).format()
    assert info["is_success"]
    env.close()


def test_pretrain_settings_are_checked_and_named():
    assert check_pretrain({}, "c")["tasks"] == 8192
    for bad, field in (
        ({"source": "gail"}, "pretrain.source"),
        ({"tasks": 0}, "pretrain.tasks"),
        ({"tasks": 8193}, "pretrain.tasks"),
        ({"epochs": 1.5}, "pretrain.epochs"),
        ({"batch_size": True}, "pretrain.batch_size"),
        ({"learning_rate": 0}, "pretrain.learning_rate"),
        ({"lr": 0.1}, "pretrain.lr"),
    ):
        with pytest.raises(InputError, match=field.replace(".", r"\.")) as e:
            check_pretrain(bad, "c.yaml")
        assert "\n" not in str(e.value) and str(e.value).startswith("c.yaml: ")
    with pytest.raises(InputError, match="pretrain: expected a mapping"):
        check_pretrain([1], "c.yaml")
    with pytest.raises(InputError, match=r"pretrain\.source suite-generators: .*moirs/Design-v1.*moirs/CaseIA-v0"):
        check_source({"source": "suite-generators"}, "moirs/CaseIA-v0")


def _tiny(tmp_path: Path, **pretrain) -> Path:
    cfg = load_config(ROOT / "agents" / "configs" / "ppo_v1.yaml")
    cfg["ppo"].update(n_steps=32, batch_size=16, n_epochs=1)
    cfg["pretrain"] = pretrain
    cfg["eval"] = {"split": "train", "first": 8192, "n_tasks": 1, "freq": 32}
    cfg["checkpoint"] = {"freq": 32}
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def test_train_clones_before_ppo_and_keeps_the_cloned_policy(tmp_path, capsys):
    out, config = tmp_path / "run", _tiny(tmp_path, tasks=4, epochs=2, batch_size=8)
    argv = ["--env", "moirs/Design-v1", "--n-envs", "1", "--timesteps", "32", "--config", str(config)]
    assert train.main([*argv, "--out", str(out)]) == 0
    with open(out / "pretrain.csv") as f:
        assert [int(r["epoch"]) for r in csv.DictReader(f)] == [1, 2]
    record = yaml.safe_load((out / "config.yaml").read_text())
    assert record["pretrain"]["tasks"] == 4 and record["pretrain"]["skipped"] == 0
    assert record["command"].startswith(f"train.main({[*argv, '--out', str(out)]!r}) in ")  # not pytest's argv
    assert "argv" not in record["args"]
    assert record["pretrain"]["steps"] == sum(len(generator_actions(t)) for t in TASKS)
    with open(out / "eval.csv") as f:
        assert [int(r["timesteps"]) for r in csv.DictReader(f)][:2] == [0, 32]  # the cloned policy, then PPO's
    cloned = load_model(out / "checkpoints" / "ppo_0_steps.policy.zip")
    assert cloned.num_timesteps == 0 and load_model(out / "model.policy.zip").num_timesteps == 32
    assert "pretrain epoch 2:" in capsys.readouterr().out
    # Cloning needs the suite's pool: another env is one error line naming the field, before any work.
    assert train.main(["--env", "moirs/CaseIA-v0", *argv[2:], "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("train.py: error: pretrain.source") and not (tmp_path / "x").exists()
    bad = _tiny(tmp_path, epochs=0)
    assert train.main([*argv[:-1], str(bad), "--out", str(tmp_path / "y")]) == 2
    assert "pretrain.epochs: expected an integer" in capsys.readouterr().err


def test_validate_v1_scores_policies_on_validation_cells_only(capsys):
    sys.path.insert(0, str(ROOT / "scripts"))
    import validate_v1

    from moirs_gym.data import DENSE_POLICY

    assert validate_v1.main([str(DENSE_POLICY), "--tasks", "2"]) == 0
    out = capsys.readouterr().out
    assert "random-dense/train/8192.." in out
    rows = [line.split("|")[2:5] for line in out.splitlines() if line.startswith(f"| {DENSE_POLICY}")]
    assert [r[0].strip() for r in rows] == ["zero-shot 1", "best-of 16"]
    assert all(0.0 <= float(v) <= 1.0 for r in rows for v in r[1:])
    ratios = [float(line.split("|")[5]) for line in out.splitlines() if line.startswith(f"| {DENSE_POLICY}")]
    assert all(r > 0 or math.isnan(r) for r in ratios)  # nan: no feasible design
    with pytest.raises(SystemExit):  # validation cells start past the suite's training pool
        validate_v1.main([str(DENSE_POLICY), "--first", "100"])


def test_validation_references_score_against_the_ga_arm_where_it_is_lighter(tmp_path, capsys):
    sys.path.insert(0, str(ROOT / "scripts"))
    import make_references
    import validate_v1

    out = tmp_path / "refs"
    assert make_references.main(["--validation", "4", "--budget", "8", "--seeds", "0", "--out", str(out)]) == 0
    record = json.loads((out / make_references.OUTPUT).read_text())
    assert [t["task"] for t in record["tasks"]] == [f"random-dense/train/{8192 + i}" for i in range(4)]
    assert not (out / make_references.RUNS).exists()  # validation runs are no leaderboard record
    for t in record["tasks"]:
        t["objective"] = 1e-6  # lighter than any arm: every design now scores 0
    lighter = tmp_path / "lighter.json"
    lighter.write_text(json.dumps(record))
    capsys.readouterr()

    def ga_row(*extra: str) -> tuple[str, float, float]:
        assert validate_v1.main(["ga", "--tasks", "4", *extra]) == 0  # the plain GA at 200 solves some of them
        printed = capsys.readouterr().out
        cells = next(r for r in printed.splitlines() if r.startswith("| ga | ga 200")).split("|")
        return printed, float(cells[4]), float(cells[5])

    _, plain, plain_ratio = ga_row()
    printed, against, ratio = ga_row("--references", str(lighter))
    assert plain > 0.0 and against == 0.0
    assert ratio > 1e5 > plain_ratio  # the same arms, over references of 1e-6 Nm
    assert "lighter.json (4 cells there)" in printed and printed.startswith("4 validation cells ")
    assert validate_v1.main(["ga", "--tasks", "1", "--references", str(lighter)]) == 0
    printed = capsys.readouterr().out
    assert printed.startswith("1 validation cell random-dense/train/8192..;") and "(1 cell there)" in printed
    assert make_references.main(["--validation", "2", "--test-tasks", "0", "--out", str(tmp_path / "x")]) == 2
    assert "--validation runs the validation cells alone" in capsys.readouterr().err
