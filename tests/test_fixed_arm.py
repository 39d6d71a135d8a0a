"""scripts/fixed_arm.py: the task-blind baselines (best fixed arm, greedy fixed portfolio)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

import fixed_arm  # noqa: E402

from moirs_gym.design import Design  # noqa: E402
from moirs_gym.distributions import task_by_index  # noqa: E402
from moirs_gym.evaluator import evaluate  # noqa: E402


def test_greedy_portfolio_covers_what_the_broadest_row_misses():
    feasible = np.array(
        [
            [1, 1, 1, 0, 0, 0],  # the broadest arm
            [1, 1, 0, 0, 0, 0],  # a subset of it: adds nothing
            [0, 0, 0, 1, 1, 0],  # the complement
            [0, 0, 0, 0, 0, 1],
        ],
        dtype=bool,
    )
    assert fixed_arm.greedy_portfolio(feasible, 3) == [0, 2, 3]
    assert fixed_arm.greedy_portfolio(feasible, 1) == [0]


def test_fixed_arm_script_chooses_on_train_and_scores_on_test(tmp_path, capsys):
    out = tmp_path / "fixed.json"
    good = "H1(15)-H4(75,S1)-H3(S1)-L3(C1)-L3(S1)-L3(C1)"
    argv = ["--candidates", "4", "--fit-tasks", "4", "--test-tasks", "3", "--portfolio", "2", "--also", good]
    assert fixed_arm.main([*argv, "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    arm, portfolio = result["fixed_arm"], result["fixed_portfolio"]
    assert result["candidates"] == 5 and portfolio["k"] == 2 and len(portfolio["designs"]) == 2
    assert portfolio["train_success"] >= arm["train_success"]  # its first pick is the broadest arm
    tests = [task_by_index("random-clutter", "test", j) for j in range(3)]
    design = Design.parse(arm["design"])
    assert arm["test_success"] == np.mean([evaluate(design, t).feasible for t in tests])
    assert fixed_arm.main(["--also", "H1-L9"]) == 2
    assert "--also 'H1-L9'" in capsys.readouterr().err


@pytest.mark.parametrize("script", ["fixed_arm", "select_checkpoint"])
def test_overwrite_without_out_is_refused(tmp_path, capsys, script):
    """--overwrite without --out was ignored: the run went on (minutes of evaluations) as if it were not there."""
    module = __import__(script)
    argv = ["--overwrite"] if script == "fixed_arm" else [str(tmp_path), "--overwrite"]
    with pytest.raises(SystemExit) as e:
        module.main(argv)
    assert e.value.code == 2 and "error: --overwrite replaces --out: it needs --out" in capsys.readouterr().err


@pytest.mark.slow
def test_the_shipped_random_dense_choice_is_what_the_script_chooses(tmp_path):
    """assets/suites/random-dense.fixed.json is the script's output at its defaults (about 3 CPU-minutes)."""
    from moirs_gym.data import FIXED_ARMS

    out = tmp_path / "fixed.json"
    assert fixed_arm.main(["--distribution", "random-dense", "--workers", "2", "--out", str(out)]) == 0
    made, shipped = (json.loads(p.read_text()) for p in (out, FIXED_ARMS["random-dense"]))
    for key in ("fixed_arm", "fixed_portfolio"):
        assert made[key] == shipped[key]
