"""evaluate.py's agent mode: the three result files and the plot, on case studies and a test split."""

from __future__ import annotations

import csv
import json
import os
import signal
import sys
import time
from pathlib import Path

from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # evaluate.py is a top-level script

import evaluate  # noqa: E402
from moirs_gym import limits  # noqa: E402
from moirs_gym.limits import shown  # noqa: E402
from moirs_gym.outdir import MANIFEST  # noqa: E402

POLICY = ROOT / "assets" / "policies" / "ppo_design_v1.policy.zip"
CASES = [str(ROOT / "envs" / "case_I_A.yaml"), str(ROOT / "envs" / "case_I_B.yaml")]


def _read(out: Path) -> tuple[list[dict], dict, str]:
    for name in ("results.csv", "results.json", "results.md", "success.png"):
        assert (out / name).is_file(), name
    assert Image.open(out / "success.png").size[0] > 100
    # no temp files or lock left: only the manifest that lets --overwrite recognise the folder
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == [MANIFEST]
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    return rows, json.loads((out / "results.json").read_text()), (out / "results.md").read_text()


def test_case_studies_every_agent(tmp_path):
    out = tmp_path / "cases"
    argv = ["--agents", "ga,random,ppo,ppo-search,ppo-ga", "--model", str(POLICY), "--tasks", *CASES]
    assert evaluate.main([*argv, "--budget", "2,4", "--out", str(out)]) == 0
    rows, record, md = _read(out)
    # 2 tasks x (ga 2 budgets + random 2 + ppo zero-shot + best-of-2 + best-of-4 + ppo-search 2 + ppo-ga 2)
    assert len(rows) == 2 * 11 == len(record["runs"])
    assert {r["task"] for r in rows} == {"case-I-A", "case-I-B"}
    for r in rows:
        assert 1 <= int(r["evaluations"]) <= int(r["budget"])
        assert (r["objective"] != "") == (r["feasible"] == "True")
    zero = [r for r in rows if r["mode"] == "zero-shot"]
    assert len(zero) == 2 and all(r["evaluations"] == "1" and r["budget"] == "1" for r in zero)
    labels = {(s["agent"], s["budget"]) for s in record["summary"]}
    assert labels == {
        ("ga", 2),
        ("ga", 4),
        ("random", 2),
        ("random", 4),
        ("ppo zero-shot", 1),
        ("ppo best-of-k", 2),
        ("ppo best-of-k", 4),
        ("ppo-search", 2),
        ("ppo-search", 4),
        ("ppo-ga", 2),
        ("ppo-ga", 4),
    }
    for s in record["summary"]:
        assert 0.0 <= s["success_rate"] <= 1.0 and s["runs"] == 2
    assert "| ppo zero-shot | 1 | 2 |" in md and "success rate" in md


def test_test_split_and_folder_of_tasks(tmp_path, capsys, monkeypatch):
    out = tmp_path / "split"
    argv = ["--agents", "random,ppo", "--model", str(POLICY), "--distribution", "random-clutter"]
    assert evaluate.main([*argv, "--split", "test", "--n-tasks", "2", "--budget", "3", "--out", str(out)]) == 0
    rows, record, _ = _read(out)
    assert {r["task"] for r in rows} == {"random-clutter/test/0", "random-clutter/test/1"}
    assert len(rows) == 2 * (1 + 2)  # random B=3, ppo zero-shot and best-of-3
    # The same arguments give the same designs (seeded designers, deterministic evaluations).
    again = tmp_path / "again"
    assert evaluate.main([*argv, "--split", "test", "--n-tasks", "2", "--budget", "3", "--out", str(again)]) == 0
    assert [r["composition"] for r in _read(again)[0]] == [r["composition"] for r in rows]

    folder = tmp_path / "tasks"
    folder.mkdir()
    (folder / "a.yaml").write_text(Path(CASES[0]).read_text())
    out2 = tmp_path / "folder"
    assert evaluate.main(["--agents", "ga", "--tasks", str(folder), "--budget", "2", "--out", str(out2)]) == 0
    assert [r["task"] for r in _read(out2)[0]] == ["case-I-A"]

    # --combine: one table and plot of both studies; a run present twice is refused.
    ga = tmp_path / "ga"
    ga_argv = ["--agents", "ga", "--distribution", "random-clutter", "--split", "test", "--n-tasks", "2"]
    monkeypatch.setattr(sys, "argv", ["my_study.py"])  # a script that adds its designer (pytest's is "-c")
    assert evaluate.main([*ga_argv, "--budget", "2", "--out", str(ga)]) == 0
    monkeypatch.undo()
    merged = tmp_path / "merged"
    assert evaluate.main(["--combine", str(out), str(ga), "--out", str(merged)]) == 0
    rows_m, record_m, md_m = _read(merged)
    assert rows_m == rows + _read(ga)[0]
    assert {(s["agent"], s["budget"]) for s in record_m["summary"]} == {
        ("random", 3),
        ("ppo zero-shot", 1),
        ("ppo best-of-k", 3),
        ("ga", 2),
    }
    # Each source's command; run through evaluate.main from Python (as a script adding its designer does), that call.
    ga_call = f"evaluate.main({[*ga_argv, '--budget', '2', '--out', str(ga)]!r}) in my_study.py"
    assert record_m["combined"][1] == ga_call and f"- `{ga_call}`" in md_m
    assert json.loads((ga / "results.json").read_text())["command"] == ga_call
    assert evaluate.main(["--combine", str(out), str(again), "--out", str(tmp_path / "dup")]) == 2
    assert not (tmp_path / "dup").exists()
    # Rows over different tasks would compare designers on different cells: refused.
    assert evaluate.main(["--combine", str(out), str(out2), "--out", str(tmp_path / "other")]) == 2
    err = capsys.readouterr().err
    assert f"rows over different tasks: random at 3 ({out}) ran on 2 tasks, ga at 2 ({out2}) on 1" in err, err
    assert not (tmp_path / "other").exists()


def test_combine_refuses_one_designer_screened_by_two_surrogates(tmp_path, capsys):
    """Runs screened by two surrogate files were merged into one "ga screened" row; each run now records its screen."""
    shipped = ROOT / "assets" / "policies" / "dense_v1.surrogate.npz"
    other = tmp_path / "other.surrogate.npz"
    other.write_bytes(shipped.read_bytes())
    argv = ["--agents", "ga", "--tasks", CASES[0], "--budget", "4"]
    assert evaluate.main([*argv, "--surrogate", str(shipped), "--out", str(tmp_path / "a")]) == 0
    assert evaluate.main([*argv, "--surrogate", str(other), "--seeds", "1", "--out", str(tmp_path / "b")]) == 0
    rows, _, _ = _read(tmp_path / "b")
    assert rows[0]["surrogate"] == str(other.resolve()) and rows[0]["mode"] == "screened"
    assert evaluate.main(["--combine", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "ab")]) == 2
    err = capsys.readouterr().err
    screen = "assets/policies/dense_v1.surrogate.npz"  # the shipped file, by its checkout path
    assert f"ga screened was screened by {other.resolve()} here and by {screen} in {tmp_path / 'a'}" in err, err
    assert not (tmp_path / "ab").exists()
    # The same file written another way is one screen (recorded resolved).
    relative = os.path.relpath(shipped)
    assert evaluate.main([*argv, "--surrogate", relative, "--seeds", "2", "--out", str(tmp_path / "c")]) == 0
    assert evaluate.main(["--combine", str(tmp_path / "a"), str(tmp_path / "c"), "--out", str(tmp_path / "ac")]) == 0


def test_the_screened_generalist_s_setting_is_recorded_and_never_mixed(tmp_path, capsys):
    """The screened zero-shot's setting changed (agents.ppo.ZERO_SHOT_SCREEN) and records did not say theirs:
    --combine merged an earlier record's runs (1024 samples, a beam of 32) with today's into one row, and a
    study resumed from an earlier version's journal would have mixed the two too."""
    from moirs_gym.agents.ppo import ZERO_SHOT_SCREEN
    from moirs_gym.data import DENSE_POLICY, DENSE_SURROGATE

    argv = ["--agents", "ppo", "--model", str(DENSE_POLICY), "--surrogate", str(DENSE_SURROGATE)]
    argv += ["--tasks", CASES[0], "--budget", "1"]
    assert evaluate.main([*argv, "--out", str(tmp_path / "now")]) == 0
    record = json.loads((tmp_path / "now" / "results.json").read_text())
    (run,) = record["runs"]
    assert run["mode"] == "zero-shot-screened" and run["screen"] == list(ZERO_SHOT_SCREEN)
    earlier = tmp_path / "earlier"  # the same study by the version before: no setting recorded, seed 1
    earlier.mkdir()
    old = {k: v for k, v in run.items() if k != "screen"}
    (earlier / "results.json").write_text(json.dumps({**record, "runs": [{**old, "seed": 1}]}))
    assert evaluate.main(["--combine", str(tmp_path / "now"), str(earlier), "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert "ppo zero-shot-screened ran with 1024 samples and a beam of 32 x 3 here and 256 samples and a beam" in err
    assert not (tmp_path / "c").exists()
    # Resuming: the journal of an earlier version's interrupted study holds a run without its setting.
    (tmp_path / "now" / "results.json").unlink()
    journal = tmp_path / "now" / evaluate.JOURNAL
    job = evaluate.make_jobs(limits.parse_argv(evaluate.build_parser(), [*argv, "--out", str(tmp_path / "now")]))[0]
    journal.write_text(json.dumps({"job": evaluate._job_fields(job), "row": old}) + "\n")
    assert evaluate.main([*argv, "--out", str(tmp_path / "now")]) == 2
    assert "its ppo zero-shot-screened runs used 1024 samples and a beam of 32 x 3, this version 256" in (
        capsys.readouterr().err
    )


def test_combine_takes_one_policy_however_its_file_was_named(tmp_path, monkeypatch):
    """The same policy file given by a relative and by an absolute path was two policies to --combine (rows
    named it as given), and a shipped file was this install's path, another on every checkout and install."""
    from moirs_gym.data import DENSE_SURROGATE, SHIPPED_POLICY, shipped

    monkeypatch.chdir(tmp_path)
    Path("mine.policy.zip").write_bytes(POLICY.read_bytes())
    argv = ["--agents", "ppo", "--budget", "1"]
    assert evaluate.main([*argv, "--tasks", CASES[0], "--model", "mine.policy.zip", "--out", "a"]) == 0
    assert evaluate.main([*argv, "--tasks", CASES[1], "--model", str(tmp_path / "mine.policy.zip"), "--out", "b"]) == 0
    assert evaluate.main(["--combine", "a", "b", "--out", "ab"]) == 0
    rows, _, _ = _read(Path("ab"))
    assert {r["model"] for r in rows} == {str((tmp_path / "mine.policy.zip").resolve())}
    # A shipped policy and screen by their checkout paths, which --model and --surrogate find from any folder.
    screened = ["--agents", "ppo-ga", "--tasks", CASES[0], "--budget", "8", "--surrogate", str(DENSE_SURROGATE)]
    assert evaluate.main([*screened, "--model", str(SHIPPED_POLICY), "--out", "shipped"]) == 0
    rows, record, _ = _read(Path("shipped"))
    assert (rows[0]["model"], rows[0]["surrogate"]) == (
        "assets/policies/ppo_design_v1.policy.zip",
        "assets/policies/dense_v1.surrogate.npz",
    )
    assert shipped(record["runs"][0]["model"]).resolve() == SHIPPED_POLICY.resolve()
    assert shipped(record["runs"][0]["surrogate"]).resolve() == DENSE_SURROGATE.resolve()
    # A record of an earlier version named them by this machine's paths: the same files to --combine.
    assert evaluate.main([*screened[:3], CASES[1], *screened[4:], "--model", str(SHIPPED_POLICY), "--out", "new"]) == 0
    old = [{**r, "model": str(SHIPPED_POLICY), "surrogate": str(DENSE_SURROGATE)} for r in record["runs"]]
    Path("shipped", "results.json").write_text(json.dumps({**record, "runs": old}))
    assert evaluate.main(["--combine", "shipped", "new", "--out", "both"]) == 0
    # and another file as typed, relative to the folder it ran in: the file this study names absolutely
    rows_a, record_a, _ = _read(Path("a"))
    typed = [{**r, "model": "mine.policy.zip"} for r in record_a["runs"]]
    Path("a", "results.json").write_text(json.dumps({**record_a, "runs": typed}))
    assert evaluate.main(["--combine", "a", "b", "--out", "typed"]) == 0  # was "two policies"


def test_combine_refuses_two_cells_of_one_name(tmp_path, capsys):
    """Rows over different cells that share a name were compared as if on one task."""
    moved = tmp_path / "moved" / "case_I_A.yaml"
    moved.parent.mkdir()
    moved.write_text(Path(CASES[0]).read_text().replace("0.35", "0.34", 1))
    assert evaluate.main(["--agents", "ga", "--tasks", CASES[0], "--budget", "4", "--out", str(tmp_path / "a")]) == 0
    assert (
        evaluate.main(["--agents", "random", "--tasks", str(moved), "--budget", "4", "--out", str(tmp_path / "b")]) == 0
    )
    assert evaluate.main(["--combine", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "ab")]) == 2
    assert "rows over different tasks" in capsys.readouterr().err


def test_combine_refuses_a_damaged_record_in_one_line(tmp_path, capsys):
    """A results.json whose runs lack a field or hold another kind of value was a KeyError or TypeError
    traceback in the middle of the merge."""
    study = ["--agents", "random", "--tasks", CASES[0], "--budget", "2", "--out", str(tmp_path / "a")]
    assert evaluate.main(study) == 0
    capsys.readouterr()  # its progress bar
    good = json.loads((tmp_path / "a" / "results.json").read_text())
    run = good["runs"][0]
    for runs, text in [
        ("abc", "results.json's runs is not a list, got 'abc'"),
        (None, "results.json's runs is not a list, got None"),
        ([1], "results.json's runs[0] is not a run, got 1"),
        ([{}], "results.json's runs[0].agent: missing"),
        ([{k: v for k, v in run.items() if k != "dof"}], "results.json's runs[0].dof: missing"),
        ([{**run, "budget": "2"}], "results.json's runs[0].budget: got '2'"),
        ([{**run, "feasible": 1}], "results.json's runs[0].feasible: got 1"),
        ([{**run, "seed": True}], "results.json's runs[0].seed: got True"),
        ([{**run, "score": "high"}], "results.json's runs[0].score: got 'high'"),
    ]:
        bad = tmp_path / "bad"
        bad.mkdir(exist_ok=True)
        (bad / "results.json").write_text(json.dumps({**good, "runs": runs}))
        assert evaluate.main(["--combine", str(tmp_path / "a"), str(bad), "--out", str(tmp_path / "ab")]) == 2
        err = capsys.readouterr().err
        assert err.strip() == f"evaluate.py: error: --combine {bad}: {text}", err
        assert not (tmp_path / "ab").exists()


def test_combine_refuses_one_designer_run_with_two_policies(tmp_path, capsys):
    """Runs of two policies were merged into one "ppo zero-shot" row; each run now records its policy."""
    dense = ROOT / "assets" / "policies" / "ppo_dense_v1.policy.zip"
    named = {POLICY: "assets/policies/ppo_design_v1.policy.zip", dense: "assets/policies/ppo_dense_v1.policy.zip"}
    argv = ["--agents", "ppo", "--tasks", CASES[0], "--budget", "1"]
    assert evaluate.main([*argv, "--model", str(POLICY), "--out", str(tmp_path / "a")]) == 0
    assert evaluate.main([*argv, "--model", str(dense), "--seeds", "1", "--out", str(tmp_path / "b")]) == 0
    rows, record, _ = _read(tmp_path / "b")
    assert rows[0]["model"] == named[dense] and record["runs"][0]["model"] == named[dense]
    merged = ["--combine", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "ab")]
    assert evaluate.main(merged) == 2
    err = capsys.readouterr().err
    assert f"ppo zero-shot ran with policy {named[dense]} here and {named[POLICY]} in {tmp_path / 'a'}" in err, err
    assert "--seeds-are-policies" in err and not (tmp_path / "ab").exists()
    # Training seeds: policy s evaluated at seed s, one row over them (results.md's "3 training seeds").
    assert evaluate.main([*merged[:-2], "--seeds-are-policies", "--out", str(tmp_path / "ab")]) == 0
    rows, _, _ = _read(tmp_path / "ab")
    assert {(r["seed"], r["model"]) for r in rows} == {("0", named[POLICY]), ("1", named[dense])}
    # Two policies at one seed (on another task) stay refused: that seed's row would mix them.
    other = ["--agents", "ppo", "--tasks", CASES[1], "--budget", "1", "--model", str(dense)]
    assert evaluate.main([*other, "--out", str(tmp_path / "e")]) == 0
    mixed = ["--combine", str(tmp_path / "a"), str(tmp_path / "e"), "--seeds-are-policies"]
    assert evaluate.main([*mixed, "--out", str(tmp_path / "ae")]) == 2
    assert "zero-shot seed 0 ran with policy" in capsys.readouterr().err
    # A study's other designers ran with no policy, whatever its --model: they merge with a plain study.
    both = ["--agents", "random,ppo", "--model", str(POLICY), "--tasks", CASES[0], "--budget", "2"]
    assert evaluate.main([*both, "--out", str(tmp_path / "c")]) == 0
    rows, _, _ = _read(tmp_path / "c")
    assert {r["agent"]: r["model"] for r in rows} == {"random": "", "ppo": named[POLICY]}
    plain = ["--agents", "random", "--tasks", CASES[0], "--budget", "2", "--seeds", "1", "--out", str(tmp_path / "d")]
    assert evaluate.main(plain) == 0
    assert evaluate.main(["--combine", str(tmp_path / "c"), str(tmp_path / "d"), "--out", str(tmp_path / "cd")]) == 0


def test_bad_arguments_exit_2_with_one_line(tmp_path, capsys):
    out = str(tmp_path / "x")
    bad = [
        ["--agents", "ga,nope", "--tasks", CASES[0], "--out", out],
        ["--agents", "ppo", "--tasks", CASES[0], "--out", out],
        ["--agents", "ga", "--tasks", CASES[0], "--budget", "0", "--out", out],
        ["--agents", "ga", "--tasks", CASES[0], "--budget", "a,b", "--out", out],
        ["--agents", "ga", "--tasks", CASES[0], "--budget", "16,16", "--out", out],  # one study, not two
        ["--agents", "ga", "--tasks", CASES[0], "--seeds", "0,1,0", "--out", out],
        ["--agents", "ga,ga", "--tasks", CASES[0], "--out", out],  # every run twice in one table
        ["--agents", "ga", "--tasks", CASES[0], "--budget", "50,", "--out", out],  # a comma too many
        ["--agents", "ga", "--tasks", "missing.yaml", "--out", out],
        ["--agents", "ga", "--out", out],
        ["--agents", "ga", "--tasks", CASES[0], "--distribution", "random-clutter", "--out", out],
        ["--agents", "ga", "--distribution", "nope", "--out", out],
        ["--agents", "ga", "--distribution", "random-clutter", "--n-tasks", "5000", "--out", out],
        ["--agents", "ga", "--distribution", "random-dense", "--n-tasks", "201", "--out", out],  # past the suite's
        ["--agents", "ga", "--tasks", CASES[0]],
        ["--combine", str(tmp_path / "none"), "--out", out],
        ["--combine", str(tmp_path), "--agents", "ga", "--out", out],
    ]
    for argv in bad:
        assert evaluate.main(argv) == 2, argv
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == len(bad) and all(line.startswith("evaluate.py: error:") for line in lines)
    # Each line names what is wrong with the value (a repeat or an empty item read "expected integers").
    assert lines[4] == "evaluate.py: error: --budget '16,16': 16 is given twice"
    assert lines[5] == "evaluate.py: error: --seeds '0,1,0': 0 is given twice"
    assert lines[7] == "evaluate.py: error: --budget '50,': an empty item (a comma too many?)"
    assert not (tmp_path / "x").exists()


def test_one_task_given_twice_is_refused(tmp_path, capsys):
    """A case name and its file, a folder and a file in it, or a copy of a file ran the cell twice: its runs
    counted twice in the study's means and intervals (the table said 2 runs for one task)."""
    copy = tmp_path / "copy.yaml"
    copy.write_text(Path(CASES[0]).read_text())
    out = tmp_path / "x"
    for tasks, text in [
        (["case-I-A", CASES[0]], f"--tasks {CASES[0]}: given twice"),
        ([str(Path(CASES[0]).parent), CASES[0]], f"--tasks {CASES[0]}: given twice"),
        ([CASES[0], str(copy)], f"--tasks {copy}: the same task as {CASES[0]}"),
    ]:
        assert evaluate.main(["--agents", "random", "--tasks", *tasks, "--budget", "2", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.strip() == f"evaluate.py: error: {text}; each task counts once in a study's means", err
        assert not out.exists()
    # Another cell of the same name: the study's rows counted the two as one task (--combine refused the record).
    moved = tmp_path / "moved.yaml"
    moved.write_text(Path(CASES[0]).read_text().replace("0.35", "0.34", 1))
    assert (
        evaluate.main(["--agents", "random", "--tasks", CASES[0], str(moved), "--budget", "2", "--out", str(out)]) == 2
    )
    err = capsys.readouterr().err.strip()
    assert (
        err == f"evaluate.py: error: --tasks {moved}: another task named 'case-I-A' than {CASES[0]}; a study tells "
        "its tasks apart by name: rename one"
    ), err
    assert not out.exists()


def test_a_bad_task_file_among_several_is_named(tmp_path, capsys):
    """With a folder of tasks the error named only the field (tsls[0].position: ...), not which file."""
    folder = tmp_path / "cells"
    folder.mkdir()
    (folder / "a.yaml").write_text(Path(CASES[0]).read_text())
    (folder / "b.yaml").write_text("name: b\ntsls: [{position: [0.1, 0.2]}]\n")
    (folder / "c.yaml").write_bytes(b"name: \xff\n")
    argv = ["--agents", "random", "--budget", "2", "--out", str(tmp_path / "x")]
    assert evaluate.main([*argv, "--tasks", str(folder / "a.yaml"), str(folder / "b.yaml")]) == 2
    err = capsys.readouterr().err.strip()
    field = "tsls[0].position: expected a list of 3 numbers, got [0.1, 0.2]"
    assert err == f"evaluate.py: error: --tasks {folder / 'b.yaml'}: {field}", err
    assert evaluate.main([*argv, "--tasks", str(folder / "a.yaml"), str(folder / "c.yaml")]) == 2
    err = capsys.readouterr().err.strip()  # the file itself: named once, as --task names it
    name = shown(str(folder / "c.yaml"))  # quoted, and cut as any value is (xdist's tmp paths pass 80 characters)
    assert err == f"evaluate.py: error: --tasks: {name} is not UTF-8 text (byte 6 is 0xff)", err
    assert not (tmp_path / "x").exists()


def test_a_task_a_policy_or_screen_cannot_read_is_refused_before_the_study(tmp_path, capsys):
    """A task of 5 TSLs (the env holds 4) was a ValueError traceback in the first ppo or screened run, the
    study's --out left behind; `moirs-gym design` refused it already."""
    import yaml

    cell = yaml.safe_load(Path(CASES[0]).read_text())
    five = tmp_path / "five.yaml"
    five.write_text(yaml.safe_dump({**cell, "tsls": [*cell["tsls"], {"position": [0.3, 0.0, 0.5]}]}))
    out = tmp_path / "x"
    surrogate = str(ROOT / "assets" / "policies" / "dense_v1.surrogate.npz")
    for agents, extra, reader in [
        ("ppo", ["--model", str(POLICY)], "a policy"),
        ("ga,random", ["--surrogate", surrogate], "the --surrogate screen"),
    ]:
        argv = ["--agents", agents, *extra, "--tasks", str(five), "--budget", "1", "--out", str(out)]
        assert evaluate.main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"evaluate.py: error: --tasks {five}: {reader} cannot read this task (task"), err
        assert "has 5 TSLs; the environment's MAX_TSLS is 4" in err and not out.exists()
    assert evaluate.main(["--agents", "random", "--tasks", str(five), "--budget", "1", "--out", str(out)]) == 0


def test_a_rerun_after_a_crash_reuses_the_journalled_runs(tmp_path):
    out = tmp_path / "study"
    argv = ["--agents", "random", "--tasks", *CASES, "--budget", "3", "--out", str(out)]
    assert evaluate.main(argv) == 0
    first = json.loads((out / "results.json").read_text())["runs"]
    assert not (out / evaluate.JOURNAL).exists()  # removed once the files are written
    # As if the study had crashed after its first run: that run journalled (marked), then a torn line.
    job = ["random", "random", 3, ["file", CASES[0]], 0, None]
    marked = {**first[0], "seconds": 12345.0}
    (out / evaluate.JOURNAL).write_text(json.dumps({"job": job, "row": marked}) + '\n{"job": ["ga"')
    assert evaluate.main(argv) == 0
    rows = json.loads((out / "results.json").read_text())["runs"]
    assert rows[0] == marked  # reused, not rerun
    assert rows[1] == {**first[1], "seconds": rows[1]["seconds"]}  # rerun: the same design again
    assert not (out / evaluate.JOURNAL).exists()
    # The header's time is this command's, and says that the journal's run was not timed in it.
    assert "s, 1 of its runs reused from the interrupted study)" in (out / "results.md").read_text()


def test_a_rerun_refuses_runs_made_on_a_task_file_edited_since(tmp_path, capsys):
    """An interrupted study's task file was edited before the rerun: its runs would mix two cells in one row."""
    task = tmp_path / "cell.yaml"
    task.write_text(Path(CASES[0]).read_text())
    out = tmp_path / "study"
    argv = ["--agents", "random", "--tasks", str(task), "--budget", "3", "--seeds", "0,1", "--out", str(out)]
    assert evaluate.main(argv) == 0
    first = json.loads((out / "results.json").read_text())["runs"]
    job = ["random", "random", 3, ["file", str(task)], 0, None]
    journal = json.dumps({"job": job, "row": first[0]}) + "\n"  # interrupted after its first run
    (out / evaluate.JOURNAL).write_text(journal)
    task.write_text(task.read_text().replace("safety_margin: 0.01", "safety_margin: 0.05"))
    assert evaluate.main(argv) == 2
    err = capsys.readouterr().err
    assert f"--tasks {task}: the task changed since" in err and first[0]["task_key"] in err, err
    assert (out / evaluate.JOURNAL).read_text() == journal  # untouched: the user chooses
    task.write_text(task.read_text().replace("safety_margin: 0.05", "safety_margin: 0.01"))
    assert evaluate.main(argv) == 0  # the same cell again: resumed


def _interrupted_once_journalled(argv: list[str], out: Path, monkeypatch) -> str:
    """Run the study with a Ctrl-C once all its runs are journalled, before its files: the journal's text."""

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    with monkeypatch.context() as m:
        m.setattr(evaluate, "write_results", interrupted)
        assert evaluate.main(argv) == 130
    return (out / evaluate.JOURNAL).read_text()


def test_a_rerun_refuses_runs_made_with_a_policy_file_replaced_since(tmp_path, capsys, monkeypatch):
    """An interrupted study's --model (here its --fixed arms, read the same way) was replaced at the same path
    before the rerun (a policy retrained into it): the rerun mixed both files' runs in one row, named as one."""
    from moirs_gym.suite import load_suite

    arms = [load_suite().task("random-dense", "test", i).extra["generator"]["design"] for i in range(2)]
    fixed = tmp_path / "fixed.json"
    fixed.write_text(json.dumps({"fixed_arm": {"design": arms[0]}}))
    out = tmp_path / "study"
    argv = ["--agents", "fixed-arm", "--fixed", str(fixed), "--distribution", "random-dense", "--n-tasks", "2"]
    argv += ["--out", str(out)]
    journal = _interrupted_once_journalled(argv, out, monkeypatch)
    fixed.write_text(json.dumps({"fixed_arm": {"design": arms[1]}}))
    assert evaluate.main(argv) == 2
    err = capsys.readouterr().err
    assert f"evaluate.py: error: {fixed}: the file changed since" in err, err
    assert (out / evaluate.JOURNAL).read_text() == journal  # untouched: the user chooses
    fixed.write_text(json.dumps({"fixed_arm": {"design": arms[0]}}))
    assert evaluate.main(argv) == 0  # the same file again: resumed
    assert {r["composition"] for r in json.loads((out / "results.json").read_text())["runs"]} == {arms[0]}


def test_a_ctrl_c_once_the_study_is_complete_does_not_say_to_rerun_it(tmp_path, capsys, monkeypatch):
    """A Ctrl-C after the study's files were written (its journal removed) said "rerun the same command to
    finish", and the rerun was refused: the folder held a finished study."""
    out = tmp_path / "study"
    argv = ["--agents", "random", "--tasks", CASES[0], "--budget", "3", "--out", str(out)]

    table, calls = evaluate.markdown_table, []

    def interrupted(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:  # printed, once results.md has it
            raise KeyboardInterrupt
        return table(*args, **kwargs)

    monkeypatch.setattr(evaluate, "markdown_table", interrupted)
    assert evaluate.main(argv) == 130
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err == f"evaluate.py: interrupted once the study was complete; {out} holds all its results", err
    assert (out / "results.json").is_file() and not (out / evaluate.JOURNAL).exists()


def test_another_command_into_an_interrupted_study_is_refused_not_dropping_its_runs(tmp_path, capsys):
    """Finishing another study there removed the journal, and with it the interrupted study's runs."""
    out = tmp_path / "study"
    argv = ["--agents", "random", "--tasks", *CASES, "--budget", "3", "--out", str(out)]
    assert evaluate.main(argv) == 0
    first = json.loads((out / "results.json").read_text())["runs"]
    theirs = {"job": ["random", "random", 5, ["file", CASES[1]], 0, None], "row": {**first[1], "budget": 5}}
    ours = {"job": ["random", "random", 3, ["file", CASES[0]], 0, None], "row": {**first[0], "seconds": 12345.0}}
    journal = "".join(json.dumps(entry) + "\n" for entry in (ours, theirs))
    (out / evaluate.JOURNAL).write_text(journal)
    assert evaluate.main(argv) == 2
    err = capsys.readouterr().err
    assert "holds 1 finished run of another, interrupted study (e.g. agent random, budget 5, seed 0)" in err
    assert (out / evaluate.JOURNAL).read_text() == journal  # untouched
    assert evaluate.main([*argv, "--overwrite"]) == 0  # replaces it: a study of this command's runs only
    rows = json.loads((out / "results.json").read_text())["runs"]
    assert len(rows) == 2 and {r["budget"] for r in rows} == {3}


def test_design_v1_rows_are_scored_with_intervals_and_an_iqm_over_seeds(tmp_path):
    """random-dense test tasks have references: every run gets its score, the summary its CIs and IQM."""
    from moirs_gym.references import reference_for, score
    from moirs_gym.suite import load_suite

    suite = load_suite()
    tasks = [suite.task("random-dense", "test", i) for i in range(3)]
    # A "fixed" baseline file in scripts/fixed_arm.py's format: two tasks' generating arms.
    arms = [t.extra["generator"]["design"] for t in tasks[:2]]
    fixed = tmp_path / "fixed.json"
    fixed.write_text(json.dumps({"fixed_arm": {"design": arms[0]}, "fixed_portfolio": {"designs": arms}}))
    out = tmp_path / "v1"
    argv = ["--agents", "random,tpe,fixed-arm,fixed-portfolio", "--fixed", str(fixed)]
    argv += ["--distribution", "random-dense", "--n-tasks", "3", "--budget", "4", "--seeds", "0,1,2"]
    assert evaluate.main([*argv, "--out", str(out)]) == 0
    rows, record, md = _read(out)
    # Seeds 0-2 for random and tpe; the fixed arms draw nothing, so they run once a task, at seed 0.
    assert len(record["runs"]) == 2 * 3 * 3 + 2 * 3
    assert {r["seed"] for r in record["runs"] if r["agent"].startswith("fixed")} == {0}
    for r in record["runs"]:
        ref = reference_for(next(t for t in tasks if t.name == r["task"]))
        assert r["reference_objective"] == ref.objective
        assert r["score"] == score(r["feasible"], r["objective"], ref.objective)
    # The fixed arm is task 0's generating arm: feasible there, so it scores > 0 on task 0.
    own = [r for r in record["runs"] if r["agent"] == "fixed-arm" and r["task"] == tasks[0].name]
    assert all(r["feasible"] and r["score"] > 0 and r["evaluations"] == 1 for r in own)
    assert {r["evaluations"] for r in record["runs"] if r["agent"] == "fixed-portfolio"} == {2}
    for s in record["summary"]:
        assert s["score_low"] <= s["score"] <= s["score_high"]
        assert s["success_low"] <= s["success_rate"] <= s["success_high"]
        if s["agent"].startswith("fixed"):  # one seed: no spread over seeds to take an IQM of
            assert "iqm" not in s
        else:
            assert s["iqm_low"] <= s["iqm"] <= s["iqm_high"]
    assert "mean score [95 % CI]" in md and "IQM score over seeds" in md


def test_fixed_agents_default_to_the_shipped_choice_of_their_family(tmp_path, capsys):
    """Without --fixed, a family with a shipped choice runs it; a task folder has none and is refused."""
    from moirs_gym.agents.fixed import load_fixed
    from moirs_gym.data import FIXED_ARMS

    out = tmp_path / "shipped"
    argv = ["--agents", "fixed-arm,fixed-portfolio", "--distribution", "random-dense", "--n-tasks", "1"]
    assert evaluate.main([*argv, "--out", str(out)]) == 0
    runs = {r["agent"]: r for r in json.loads((out / "results.json").read_text())["runs"]}
    shipped = {k: [d.format() for d in load_fixed(FIXED_ARMS["random-dense"], k)] for k in runs}
    assert runs["fixed-arm"]["composition"] == shipped["fixed-arm"][0]
    assert runs["fixed-portfolio"]["composition"] in shipped["fixed-portfolio"]
    assert runs["fixed-portfolio"]["evaluations"] == len(shipped["fixed-portfolio"]) == 16
    assert evaluate.main(["--agents", "fixed-arm", "--tasks", "case-I-A", "--out", str(tmp_path / "case")]) == 2
    err = capsys.readouterr().err
    assert "--fixed FILE" in err and "random-dense" in err
    assert not (tmp_path / "case").exists()


def test_fixed_agents_need_a_fixed_arm_file(tmp_path, capsys):
    argv = ["--agents", "fixed-arm", "--distribution", "random-dense", "--out", str(tmp_path / "x")]
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert evaluate.main([*argv, "--fixed", str(bad)]) == 2
    assert "not a fixed_arm.py result" in capsys.readouterr().err


def test_a_fixed_portfolio_of_no_arm_or_one_arm_twice_is_refused_before_the_study(tmp_path, capsys):
    """No arms failed as "budget: ... got 0" once the study had started (its --out made); an arm listed twice
    counted twice in the budget of one evaluation."""
    from moirs_gym.data import FIXED_ARMS

    shipped = json.loads(Path(FIXED_ARMS["random-dense"]).read_text())
    out = tmp_path / "x"
    argv = ["--agents", "fixed-portfolio", "--tasks", CASES[0], "--out", str(out)]
    for designs, text in [([], "its fixed-portfolio holds 0 designs; expected 1..1000000"),
                          (["H1-H2", "H1-L2", "H1-H2"], "its fixed-portfolio lists H1-H2 twice")]:  # fmt: skip
        bad = tmp_path / "bad.json"
        bad.write_text(json.dumps({**shipped, "fixed_portfolio": {**shipped["fixed_portfolio"], "designs": designs}}))
        assert evaluate.main([*argv, "--fixed", str(bad)]) == 2
        assert capsys.readouterr().err.strip() == f"evaluate.py: error: --fixed {bad}: {text}"
        assert not out.exists()


def test_tasks_takes_case_names_as_design_does(tmp_path):
    out = tmp_path / "named"
    assert evaluate.main(["--agents", "random", "--tasks", "case-I-A", "--budget", "2", "--out", str(out)]) == 0
    assert [r["task"] for r in _read(out)[0]] == ["case-I-A"]


def test_tasks_takes_distribution_task_names_as_design_does(tmp_path, capsys):
    """``--tasks random-dense/test/1`` is the run ``--distribution random-dense --split test`` makes of task 1:
    the same served cell (no generating arm), design and reference score."""
    argv = ["--agents", "random", "--budget", "2"]
    assert evaluate.main([*argv, "--tasks", "random-dense/test/1", "case-I-A", "--out", str(tmp_path / "a")]) == 0
    named = {r["task"]: r for r in _read(tmp_path / "a")[0]}
    assert sorted(named) == ["case-I-A", "random-dense/test/1"]
    split = ["--distribution", "random-dense", "--split", "test", "--n-tasks", "2"]
    assert evaluate.main([*argv, *split, "--out", str(tmp_path / "b")]) == 0
    (drawn,) = [r for r in _read(tmp_path / "b")[0] if r["task"] == "random-dense/test/1"]
    for key in ("task_key", "composition", "objective", "reference_objective", "score"):
        assert named["random-dense/test/1"][key] == drawn[key], key
    assert drawn["reference_objective"] is not None
    capsys.readouterr()
    for bad, text in [
        (
            "nope/test/1",
            "no task family 'nope' (expected one of random-clutter, random-farm, random-dense), and no such task file",
        ),
        ("random-dense/test/1000", "index 1000 outside the test split of random-dense (0..999)"),
        (
            "./random-dense/test/1",
            "no such file or folder (nor a case study: case-I-A, case-I-B, case-II-A, case-II-B, "
            "case-III, nor a distribution task: random-dense/test/0)",
        ),  # a path, as design --task reads it
    ]:
        assert evaluate.main([*argv, "--tasks", bad, "--out", str(tmp_path / "c")]) == 2
        assert capsys.readouterr().err.strip() == f"evaluate.py: error: --tasks {bad}: {text}"
    assert evaluate.main([*argv, "--tasks", "random-dense/test/1", "random-dense/test/1", "--out", str(tmp_path / "c")])
    assert "--tasks random-dense/test/1: given twice" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()


def test_tasks_finds_the_shipped_case_files_by_their_checkout_path_from_any_folder(tmp_path, monkeypatch):
    """The docs' `--tasks envs` (and `envs/case_I_A.yaml`) from a folder without them, as a wheel user runs it."""
    monkeypatch.chdir(tmp_path)
    assert evaluate.main(["--agents", "random", "--tasks", "envs", "--budget", "1", "--out", "all"]) == 0
    assert sorted({r["task"] for r in _read(tmp_path / "all")[0]}) == sorted(
        p.stem.replace("case_", "case-").replace("_", "-") for p in (ROOT / "envs").glob("case_*.yaml")
    )
    assert evaluate.main(["--agents", "random", "--tasks", "envs/case_I_A.yaml", "--budget", "1", "--out", "one"]) == 0
    assert [r["task"] for r in _read(tmp_path / "one")[0]] == ["case-I-A"]


def test_a_deterministic_zero_shot_runs_once_a_task_and_a_screened_one_each_seed(tmp_path):
    def modes(*extra: str) -> list[tuple[str, int, int]]:
        argv = ["--agents", "ppo", "--model", str(POLICY), "--tasks", CASES[0], "--budget", "16"]
        args = evaluate.build_parser().parse_args([*argv, "--seeds", "0,1,2", *extra, "--out", str(tmp_path)])
        return sorted((j.mode, j.budget, j.seed) for j in evaluate.make_jobs(args))

    best = [("best-of-k", 16, s) for s in (0, 1, 2)]
    assert modes() == [*best, ("zero-shot", 1, 0)]  # its episode is the same whatever the seed
    surrogate = ROOT / "assets" / "policies" / "dense_v1.surrogate.npz"
    screened = modes("--surrogate", str(surrogate))  # the screen ranks seeded samples: one run per seed
    assert screened == [("best-of-k-screened", 16, s) for s in (0, 1, 2)] + [
        ("zero-shot-screened", 1, s) for s in (0, 1, 2)
    ]


def test_a_designer_registered_in_python_runs_in_a_study_and_a_design_run(tmp_path, monkeypatch, capsys):
    """docs/benchmark.md, "How to add your designer": its snippet, registered, in both entry points."""
    import numpy as np

    from moirs_gym import design_run
    from moirs_gym.agents.common import Archive, result_from
    from moirs_gym.cli import main as cli_main
    from moirs_gym.design import random_design

    def run_mine(task, *, budget, seed, workers=1, progress=None, **options):
        rng = np.random.default_rng(seed)
        with Archive(task, budget, workers, progress=progress) as archive:
            while archive.remaining > 0:
                archive.evaluate([random_design(rng, conventional_only=task.conventional_only)])
            return result_from("mine", archive, [], seed, {})

    monkeypatch.setitem(design_run.AGENTS, "mine", design_run.Agent("mine", run_mine, frozenset()))
    argv = ["--agents", "mine,random", "--tasks", CASES[0], "--budget", "3"]
    assert evaluate.main([*argv, "--jobs", "2", "--out", str(tmp_path / "x")]) == 2  # workers never saw it
    assert "registered in this process only" in capsys.readouterr().err
    assert evaluate.main([*argv, "--out", str(tmp_path / "s")]) == 0
    rows, _, md = _read(tmp_path / "s")
    assert [(r["agent"], r["mode"], r["evaluations"]) for r in rows if r["agent"] == "mine"] == [("mine", "mine", "3")]
    assert "| mine |" in md
    design = ["design", "--agent", "mine", "--task", CASES[0], "--budget", "3", "--no-verify"]
    assert cli_main([*design, "--out", str(tmp_path / "d")]) in (0, 3, 4)
    assert (tmp_path / "d" / "convergence.png").is_file() and (tmp_path / "d" / "history.csv").is_file()


def test_a_registered_designer_whose_result_is_not_the_run_asked_for_is_refused(tmp_path, monkeypatch, capsys):
    """Before, evaluate.py and design recorded whatever a registered designer returned: evaluations past
    the budget, another task's evaluation, an evaluation of another design, and None was a traceback; and
    design returned a twisted arm on a conventional-only task as feasible (evaluate.py scored it 0)."""
    import dataclasses

    import numpy as np

    from moirs_gym import design_run
    from moirs_gym.agents.common import Archive, result_from
    from moirs_gym.cli import main as cli_main
    from moirs_gym.design import Design, random_design
    from moirs_gym.task import load_task

    def spent(task, seed, archive_budget):
        rng = np.random.default_rng(seed)
        with Archive(task, archive_budget) as archive:
            while archive.remaining > 0:
                archive.evaluate([random_design(rng, conventional_only=task.conventional_only)])
            return result_from("bad", archive, [], seed, {})

    def over_budget(task, *, budget, seed, workers=1, progress=None, **options):
        return spent(task, seed, 3 * budget)

    def other_task(task, *, budget, seed, workers=1, progress=None, **options):
        return spent(load_task(CASES[1]), seed, budget)

    def other_design(task, *, budget, seed, workers=1, progress=None, **options):
        with Archive(task, budget) as archive:
            archive.evaluate(["H1-H4(-45,S2)-H3(45,C2)", "H1-L1"])
            result = result_from("bad", archive, [], seed, {})
        other = next(d for d in archive.order if d != result.design)
        return dataclasses.replace(result, design=other)  # the best design's evaluation, another design

    def nothing(task, *, budget, seed, workers=1, progress=None, **options):
        return None

    def a_string(task, *, budget, seed, workers=1, progress=None, **options):  # the composition, not a Design
        result = spent(task, seed, budget)
        return dataclasses.replace(result, design=result.evaluation.composition)

    def twisted(task, *, budget, seed, workers=1, progress=None, **options):  # case III: conventional modules only
        with Archive(task, budget) as archive:
            archive.evaluate([Design.parse("H3(30,S1)-H2-H3(S1)-L2-L4(C2)-L4(C1)")])  # feasible there, a twist 30
            return result_from("bad", archive, [], seed, {})

    def peeks(task, *, budget, seed, workers=1, progress=None, **options):  # looks at designs for free
        from moirs_gym.evaluator import evaluate as evaluate_design

        for composition in ("H1-L1", "H1-H2", "H1-L1"):
            evaluate_design(composition, task)
        return spent(task, seed, budget)

    def two_archives(task, *, budget, seed, workers=1, progress=None, **options):
        spent(task, seed, budget)
        return spent(task, seed + 1, budget)

    def under_reported(task, *, budget, seed, workers=1, progress=None, **options):
        return dataclasses.replace(spent(task, seed, budget), evaluations=1)

    cases = [
        (over_budget, "case-I-A", "agent 'bad' spent 6 evaluations, over its budget of 2"),
        (peeks, "case-I-A", "agent 'bad' asked for 3 evaluations on 'case-I-A' outside an Archive (moirs_gym.evaluate"),
        (
            two_archives,
            "case-I-A",
            "agent 'bad' evaluated 4 distinct designs through its Archives, over its budget of 2",
        ),
        (
            under_reported,
            "case-I-A",
            "agent 'bad' reported 1 evaluations, but its Archives evaluated 2 distinct designs",
        ),
        (other_task, "case-I-A", "agent 'bad' returned an evaluation on task 'case-I-B', not on 'case-I-A'"),
        (other_design, "case-I-A", "agent 'bad' returned the design H1-"),
        (nothing, "case-I-A", "agent 'bad' returned None, not a DesignResult"),
        (a_string, "case-I-A", "agent 'bad' returned a DesignResult of design 'H"),
        (twisted, "case-III", "which 'case-III' does not allow: module 1: twist 30 deg but only 0 is allowed"),
    ]
    for i, (run, task, message) in enumerate(cases):
        monkeypatch.setitem(design_run.AGENTS, "bad", design_run.Agent("bad", run, frozenset()))
        argv = ["--agents", "bad", "--tasks", task, "--budget", "2", "--out", str(tmp_path / f"s{i}")]
        assert evaluate.main(argv) == 2
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, err
        assert not (tmp_path / f"s{i}" / "results.csv").exists()
        design = ["design", "--agent", "bad", "--task", task, "--budget", "2", "--no-verify"]
        assert cli_main([*design, "--out", str(tmp_path / f"d{i}")]) == 2
        assert message in capsys.readouterr().err
        assert not (tmp_path / f"d{i}" / "design.json").exists()


def test_a_script_calling_the_entry_points_at_its_top_level_runs_them_once(tmp_path):
    """Before, each evaluator process of the design run (spawned, so it imports the script again) ran the
    script's calls too: its design call failed on the claimed --out, its study ran whole in the worker, and
    the script's own study was then refused ("holds an earlier evaluate.py run")."""
    import subprocess

    script = tmp_path / "mine.py"
    script.write_text(
        "import evaluate\n"
        "from moirs_gym.cli import main\n"
        "main(['design', '--agent', 'random', '--task', 'case-I-A', '--budget', '4', '--workers', '2',"
        " '--no-verify', '--out', 'd'])\n"
        "print('study', evaluate.main(['--agents', 'random', '--tasks', 'case-I-A', '--budget', '2', '--out', 's']))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert "another run is writing it now" not in done.stderr and "holds an earlier" not in done.stderr, done.stderr
    assert 'put the script\'s calls under `if __name__ == "__main__":`' in done.stderr  # said in each worker
    assert done.stdout.splitlines()[-1] == "study 0"  # the script's own study ran, in the script's process
    assert (tmp_path / "d" / "design.json").is_file()
    assert json.loads((tmp_path / "s" / "results.json").read_text())["command"].endswith("in mine.py")


def test_a_designer_registered_under_a_built_in_name_is_refused(tmp_path, monkeypatch, capsys):
    """Before, a designer put in design_run.AGENTS["random"] ran in place of the built-in with --jobs 1 (its rows
    labelled random, as the board's own), and with --jobs 2 the workers ran the built-in unless the script
    registered it at its top level: the same command measured one designer or the other."""
    from moirs_gym import design_run
    from moirs_gym.agents.common import Archive, result_from

    def mine(task, *, budget, seed, workers=1, progress=None, **options):
        with Archive(task, budget) as archive:
            archive.evaluate(["H1-L1"])
            return result_from("random", archive, [], seed, {})

    monkeypatch.setitem(design_run.AGENTS, "random", design_run.Agent("random", mine, frozenset({"population"})))
    for jobs in ("1", "2"):
        argv = ["--agents", "random", "--tasks", CASES[0], "--budget", "2", "--jobs", jobs]
        assert evaluate.main([*argv, "--out", str(tmp_path / jobs)]) == 2
        assert "--agents random: design_run.AGENTS holds another designer under that built-in name" in (
            capsys.readouterr().err
        )
        assert not (tmp_path / jobs).exists()


def test_an_argument_list_built_in_python_takes_paths_and_names_an_item_that_is_not_a_string(tmp_path, capsys):
    """Before, main([..., "--budget", 2]) and main([..., "--out", Path(...)]) failed in argparse with a bare
    TypeError traceback ('int' object is not subscriptable); a Path now stands for its text."""
    import pytest

    from moirs_gym.cli import main as cli_main

    argv = ["--agents", "random", "--tasks", Path(CASES[0]), "--budget", "2", "--out", tmp_path / "s"]
    assert evaluate.main(argv) == 0
    command = json.loads((tmp_path / "s" / "results.json").read_text())["command"]
    assert f"'--tasks', '{CASES[0]}'" in command and f"'--out', '{tmp_path / 's'}'" in command
    for main, args in ((evaluate.main, ["--agents", "random", "--tasks", CASES[0]]), (cli_main, ["design"])):
        with pytest.raises(SystemExit) as stop:
            main([*args, "--budget", 2, "--out", str(tmp_path / "x")])
        assert stop.value.code == 2
        assert "of the argument list is 2 (int), not a string: give '2', as a shell passes it" in (
            capsys.readouterr().err
        )
    assert not (tmp_path / "x").exists()


def test_ppo_ga_without_a_model_uses_the_shipped_dense_policy_as_design_does(tmp_path):
    from moirs_gym.data import DENSE_POLICY, recorded_path

    argv = ["--agents", "ppo-ga", "--tasks", CASES[0], "--budget", "20", "--out", str(tmp_path / "s")]
    assert evaluate.main(argv) == 0
    rows, _, _ = _read(tmp_path / "s")
    assert [r["model"] for r in rows] == [recorded_path(DENSE_POLICY)] == ["assets/policies/ppo_dense_v1.policy.zip"]
    both = ["--agents", "ppo-ga,ppo", "--tasks", CASES[0], "--out", str(tmp_path / "x")]
    assert evaluate.main(both) == 2  # ppo needs its policy named: one --model serves both


def test_an_interrupted_overwrite_study_says_to_rerun_without_overwrite(tmp_path, monkeypatch, capsys):
    """--overwrite again would drop the journal of the finished runs: the Ctrl-C line says so."""
    from moirs_gym import design_run
    from moirs_gym.agents.common import Archive

    def ctrl_c(task, *, budget, seed, workers=1, progress=None, **options):
        with Archive(task, budget, workers, progress=progress):
            raise KeyboardInterrupt  # as a Ctrl-C during this designer's run

    monkeypatch.setitem(design_run.AGENTS, "ctrl-c", design_run.Agent("ctrl-c", ctrl_c, frozenset()))
    argv = ["--tasks", CASES[0], "--budget", "2", "--out", str(tmp_path / "s")]
    assert evaluate.main(["--agents", "random", *argv]) == 0
    assert evaluate.main(["--agents", "random,ctrl-c", *argv, "--overwrite"]) == 130
    err = capsys.readouterr().err
    assert "interrupted; rerun it without --overwrite to finish (finished runs are kept)" in err, err
    assert evaluate.main(["--agents", "random,ctrl-c", *argv]) == 130  # resumed: the same command again
    assert "interrupted; rerun the same command to finish" in capsys.readouterr().err
    assert (tmp_path / "s" / "runs.partial.jsonl").is_file()

    def swallowed(task, *, budget, seed, workers=1, progress=None, **options):
        try:
            os.kill(os.getpid(), signal.SIGINT)  # a real Ctrl-C, which a library turns into its own error
            time.sleep(5)
        except KeyboardInterrupt:
            raise RuntimeError("the pool broke") from None

    monkeypatch.setitem(design_run.AGENTS, "ctrl-c", design_run.Agent("ctrl-c", swallowed, frozenset()))
    assert evaluate.main(["--agents", "random,ctrl-c", *argv]) == 130  # the hint all the same
    assert "interrupted; rerun the same command to finish" in capsys.readouterr().err


def test_a_full_disk_while_journalling_a_run_names_the_journal(tmp_path):
    """Before, the journal's append failed as a bare "[Errno 27] File too large" (or "No space left on device")."""
    import resource
    import subprocess

    def small_files() -> None:  # files past 300 bytes fail as on a full disk: the manifest fits, a run's line not
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write fails with EFBIG instead of a kill
        resource.setrlimit(resource.RLIMIT_FSIZE, (300, 300))

    out = tmp_path / "ev"
    argv = [sys.executable, str(ROOT / "evaluate.py"), "--agents", "random", "--tasks", "case-I-A", "--budget", "10"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    run = subprocess.run(
        [*argv, "--out", str(out)], env=env, capture_output=True, text=True, timeout=120, preexec_fn=small_files
    )
    assert run.returncode == 2, run.stderr[-3000:]
    assert f"evaluate.py: error: [Errno 27] writing {out / 'runs.partial.jsonl'}: File too large" in run.stderr


def test_the_table_rounds_each_figure_once():
    """The summary was rounded to 4 places and the table then printed 3: a mean of 0.05152 read 0.051."""
    run = {"agent": "ga", "mode": "ga", "budget": 10, "seed": 0, "feasible": True, "dof": 4, "evaluations": 10}
    rows = [{**run, "task": f"t{i}", "objective": 0.05152, "score": 0.05152, "seconds": 1.0} for i in range(2)]
    (summary,) = evaluate.summarize(rows)
    assert "| 0.052 [0.052, 0.052] |" in evaluate.markdown_table([summary])  # the score, and its interval
    assert "| 0.052 | 4.00 |" in evaluate.markdown_table([summary])  # the mean objective
    (recorded,) = evaluate.rounded([summary])
    assert recorded["score"] == recorded["mean_objective"] == 0.0515 and recorded["runs"] == 2


def test_combine_keeps_a_recorded_name_too_long_for_a_file_as_it_is():
    """A relative policy or screen of an older record is looked for in this folder: a name too long for the
    file system was an OSError ("File name too long", exit 2) where --combine took it as typed before."""
    long = "p" * 300
    assert evaluate._named(long) == long and evaluate._named(f"d/{long}") == f"d/{long}"


def test_a_task_index_of_thousands_of_digits_is_one_error_line(tmp_path, capsys):
    """int() refuses a string of over 4300 digits: ``--tasks random-dense/test/111...1`` (and design --task) was
    a ValueError traceback."""
    from moirs_gym.cli import main as cli_main

    name = "random-dense/test/" + "1" * 5000
    assert evaluate.main(["--agents", "random", "--budget", "2", "--tasks", name, "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err
    assert "evaluate.py: error: --tasks 'random-dense/test/111" in err and "Traceback" not in err, err
    design = ["design", "--agent", "random", "--budget", "2", "--task", name, "--out", str(tmp_path / "d")]
    assert cli_main(design) == 2
    err = capsys.readouterr().err
    assert "moirs-gym: error: " in err and "Traceback" not in err, err


def test_a_rerun_refuses_runs_made_by_other_moirs_gym_code(tmp_path, capsys, monkeypatch):
    """An interrupted study resumed after an upgrade (or an edit of the code): its table would mix two
    versions' runs, and the version string does not change between commits, so the journal records the code."""
    out = tmp_path / "study"
    argv = ["--agents", "random", "--tasks", CASES[0], "--budget", "2", "--seeds", "0,1", "--out", str(out)]
    journal = _interrupted_once_journalled(argv, out, monkeypatch)
    entries = [json.loads(line) for line in journal.splitlines()]
    assert {e["code"] for e in entries} == {evaluate.code_digest(evaluate.__file__)}, entries
    older = [{**e, "code": "0123456789abcdef"} for e in entries[:1]] + entries[1:]
    (out / evaluate.JOURNAL).write_text("".join(json.dumps(e) + "\n" for e in older))
    assert evaluate.main(argv) == 2
    err = capsys.readouterr().err
    assert "1 of its finished runs was made by other moirs-gym code" in err and "0123456789abcdef" in err, err
    assert evaluate.code_digest(evaluate.__file__) in err, err
    (out / evaluate.JOURNAL).write_text(
        "".join(json.dumps({k: v for k, v in e.items() if k != "code"}) + "\n" for e in entries)
    )
    assert evaluate.main(argv) == 0  # a journal of a version before the digest: resumed as before
    (out / evaluate.JOURNAL).write_text("".join(json.dumps(e) + "\n" for e in older))
    assert evaluate.main([*argv, "--overwrite"]) == 0  # the way out the message names
    assert json.loads((out / "results.json").read_text())["code"] == evaluate.code_digest(evaluate.__file__)
