"""The paper reproduction (moirs_gym.paper, ``evaluate.py --paper``): its options and claims, real evaluator."""

from __future__ import annotations

import json
import os
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # evaluate.py is a top-level script

import evaluate  # noqa: E402
from moirs_gym import paper  # noqa: E402
from moirs_gym.design import Design, all_designs  # noqa: E402
from moirs_gym.task import load_task  # noqa: E402


@pytest.mark.parametrize(
    ("option", "message"),
    [
        (["--seeds", "3,4,5"], "--paper runs one seed: got --seeds 3,4,5"),
        (["--budget", "4,5"], "--paper runs one budget per case: got --budget 4,5"),
    ],
)
def test_paper_refuses_a_list_it_would_cut_to_one_value(tmp_path, capsys, option, message):
    out = tmp_path / "paper"
    # --budget 4: the old code, which kept one value, would finish the run in seconds and exit 0
    argv = ["--paper", "--budget", "4", *option] if option[0] == "--seeds" else ["--paper", *option]
    assert evaluate.main([*argv, "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [f"evaluate.py: error: {message}"]
    assert not out.exists()  # refused before any work


def test_paper_honours_jobs_1(tmp_path, monkeypatch, capsys):
    """``--jobs 1`` runs one evaluator process (it was made 2); a tiny but real reproduction."""
    out = tmp_path / "paper"
    monkeypatch.chdir(tmp_path)
    assert evaluate.main(["--paper", "--budget", "4", "--seeds", "3", "--jobs", "1", "--out", "paper"]) == 0
    assert capsys.readouterr().out.endswith(f"; outputs in {os.path.realpath(out)}\n")  # absolute, as design's
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["workers"], summary["budget"], summary["seed"]) == (1, 4, 3)
    command = "python evaluate.py --paper --budget 4 --seeds 3 --jobs 1 --out results/paper"
    assert paper.paper_command(summary) == command  # the docs name what ran


def test_all_designs_lists_every_valid_composition_once():
    designs = all_designs(3, conventional_only=True)
    # The first module H, H before L, units 1/2 bare, 3/4 with one of 4 links, twist 0: 3 splits x 10^3.
    assert len(designs) == len(set(designs)) == 3000
    assert all(d.is_valid(conventional_only=True) for d in designs)
    assert Design.parse("H1-H4(C2)-H4(S2)") in designs and Design.parse("H1-L4(C2)-L4(S2)") in designs


def test_conventional_claim_is_judged_on_every_composition():
    """A random sample of 2000 (~1,090 distinct) missed the 4 feasible arms; all 3,000 are evaluated."""
    conv = paper.conventional_arms(load_task("case-I-A"), workers=2)
    assert conv["compositions"] == 3000
    assert conv["feasible"] >= 1 and conv["reach_and_collision_free"] >= conv["feasible"]
    assert "H1-H4(C2)-H4(S2)" in conv["feasible_compositions"]  # FEASIBLE, 3.862 Nm (moirs-gym evaluate)
    claim = paper.conventional_claim(conv)
    assert not claim["holds"]
    assert f"{conv['reach_all']} of all 3000 conventional 3-DoF compositions reach all TSLs" in claim["ours"]
    assert f"; {conv['feasible']} feasible (the lightest {conv['lightest_feasible']}" in claim["ours"]
    assert "H1-H4(C2)-H4(S2)" in paper._conventional_line(conv)  # the docs' bullet names the feasible arms


def _cells(line: str) -> list[str]:
    return [c.strip() for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]]


def test_every_paper_row_in_the_docs_shows_the_papers_path_torque():
    """The design study's table and the reproduction's both show CASES' figure (II-B's 2.5 was "–" in one)."""
    header, seen = None, 0
    for line in (ROOT / "docs" / "results.md").read_text().splitlines():
        if line.startswith("| case |"):
            header = _cells(line)
        cells = _cells(line) if line.startswith("|") else []
        case = next((c for c in paper.CASES if cells[:2] == [c.key, "paper"]), None)
        if case is not None:
            assert cells[header.index("max \\|τ\\| on path [Nm]")] == paper._fmt(case.max_torque, 1), line
            seen += 1
    assert seen == 2 * len(paper.CASES)


def test_docs_written_from_a_small_budget_say_their_ga_results_mean_nothing():
    assert "mean nothing" in paper._short_run_text({"budget": paper.PAPER_BUDGET, "seed": 0})
    assert "written at budget 4" not in paper._short_run_text({"budget": paper.PAPER_BUDGET, "seed": 0})
    assert "**This section was written at budget 4" in paper._short_run_text({"budget": 4, "seed": 0})
