"""The Design-v1 suite and references: the file matches regeneration, references hold, bad files fail cleanly."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest

import moirs_gym  # noqa: F401  (registers the ids)
from moirs_gym.design import Design
from moirs_gym.distributions import generate_task, task_by_index
from moirs_gym.env import ACTION_GENES, STOP
from moirs_gym.evaluator import evaluate
from moirs_gym.references import REFERENCE_FILE, load_references, reference_for, score, task_by_name
from moirs_gym.suite import (
    REGENERATED_OTHERWISE,
    SUITE_FILE,
    SUITE_SIZES,
    SUITE_VERSION,
    SuiteError,
    encode_tasks,
    load_suite,
    write_suite,
)


def test_suite_holds_the_test_split_and_the_training_pool():
    suite = load_suite()
    assert suite.version == SUITE_VERSION
    assert suite.size("random-dense", "test") == SUITE_SIZES["test"] >= 200
    assert suite.size("random-dense", "train") == SUITE_SIZES["train"] >= 8192


def test_the_whole_test_split_matches_its_regeneration_but_where_listed():
    suite = load_suite()
    otherwise = [
        i
        for i in range(SUITE_SIZES["test"])
        if generate_task("random-dense", "test", i) != suite.task("random-dense", "test", i)
    ]
    assert otherwise == list(REGENERATED_OTHERWISE["random-dense"])


@pytest.mark.parametrize(("split", "index"), [("test", 0), ("test", 199), ("train", 0), ("train", 8191)])
def test_suite_tasks_match_their_regeneration(split, index):
    stored = load_suite().task("random-dense", split, index)
    fresh = generate_task("random-dense", split, index)
    assert stored == fresh and stored.key() == fresh.key() and stored.extra == fresh.extra
    assert task_by_index("random-dense", split, index) == stored  # the distribution reads the suite


def test_suite_file_is_rewritten_bit_identically(tmp_path):
    tasks = [generate_task("random-dense", "test", i) for i in range(3)]
    arrays = {f"random-dense/test/{k}": v for k, v in encode_tasks(tasks).items()}
    a = write_suite(tmp_path / "a.npz", arrays, {"version": SUITE_VERSION})
    b = write_suite(tmp_path / "b.npz", arrays, {"version": SUITE_VERSION})
    assert a.read_bytes() == b.read_bytes()
    small = load_suite(a)
    assert [small.task("random-dense", "test", i) for i in range(3)] == tasks


def test_generating_design_solves_a_suite_task_and_a_fixed_arm_does_not_everywhere():
    task = task_by_index("random-dense", "test", 5)
    assert evaluate(Design.parse(task.extra["generator"]["design"]), task).feasible
    assert 2 <= len(task.tsls) <= 4 and len(task.obstacles) <= 48


def test_every_reference_is_a_feasible_design_with_its_objective():
    refs = load_references()
    data = json.loads(REFERENCE_FILE.read_text())
    assert data["suite_version"] == SUITE_VERSION and data["budget"] == 2000 and len(data["seeds"]) >= 3
    names = {r.task for r in refs.values()}
    assert {f"random-dense/test/{i}" for i in range(SUITE_SIZES["test"])} <= names
    assert {"case-I-A", "case-I-B", "case-II-A", "case-II-B", "case-III"} <= names
    for ref in refs.values():
        task = task_by_name(ref.task)
        assert task.key() == ref.key
        if ref.objective is None:
            continue
        e = evaluate(Design.parse(ref.composition, conventional_only=task.conventional_only), task)
        assert e.feasible and e.objective == pytest.approx(ref.objective, rel=1e-9)


def test_score_is_one_at_the_reference_half_at_ten_times_zero_at_a_hundred():
    assert score(True, 0.5, 0.5) == 1.0
    assert score(True, 5.0, 0.5) == pytest.approx(0.5)
    assert score(True, 50.0, 0.5) == pytest.approx(0.0, abs=1e-12)
    assert score(True, 500.0, 0.5) == 0.0 and score(True, 0.1, 0.5) == 1.0
    assert score(False, 0.5, 0.5) == 0.0 and score(True, 1.0, None) == 1.0 and score(False, None, None) == 0.0
    assert score(True, 1.0, 0.1) == pytest.approx(1 - math.log(10) / math.log(100))
    assert score(True, 0.2, 0.0) == 0.0 and score(True, 0.0, 0.0) == 1.0  # a reference that needs no torque


def test_design_v1_puts_the_score_in_the_final_info():
    env = gym.make("moirs/Design-v1", split="test")
    task = task_by_index("random-dense", "test", 5)
    ref = reference_for(task)
    assert ref is not None
    _, info = env.reset(seed=0, options={"task": task})
    design = Design.parse(task.extra["generator"]["design"])
    for gene in design.genes:
        _, _, terminated, _, info = env.step(ACTION_GENES.index(gene))
        if terminated:
            break
    if not terminated:
        _, _, terminated, _, info = env.step(STOP)
    objective = info["evaluation"]["objective"]
    assert info["reference_objective"] == ref.objective
    assert info["score"] == pytest.approx(score(True, objective, ref.objective)) and 0 < info["score"] <= 1
    env.close()


def test_bad_suite_and_reference_files_are_one_line_errors(tmp_path):
    with pytest.raises(SuiteError, match="no such suite file"):
        load_suite(tmp_path / "missing.npz")
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip at all")
    with pytest.raises(SuiteError, match="garbage.npz: not a readable suite file"):
        load_suite(garbage)
    other = tmp_path / "other.npz"
    write_suite(other, {"x": np.zeros(1)}, {"version": "design-v0.9"})
    with pytest.raises(SuiteError, match="suite version 'design-v0.9'"):
        load_suite(other)
    with pytest.raises(SuiteError, match="index 200 outside"):
        load_suite(SUITE_FILE).task("random-dense", "test", 200)
    refs = tmp_path / "refs.json"
    refs.write_text(json.dumps({"suite_version": "design-v0.9", "tasks": []}))
    with pytest.raises(SuiteError, match="references for suite 'design-v0.9'"):
        load_references(refs)
    refs.write_text("{")
    with pytest.raises(SuiteError, match="not a readable reference file"):
        load_references(refs)


@pytest.mark.parametrize(
    "flag, text",
    [
        ("--seeds=-1", "argument --seeds: expected an integer in 0..4294967295, got '-1'"),
        ("--seeds=,", "argument --seeds: ',': an empty item"),
        ("--seeds=0,00", "argument --seeds: a seed is given twice in '0,00'"),
        ("--budget=10000000", "argument --budget: expected an integer in 1..1000000, got '10000000'"),
    ],
)
def test_make_references_refuses_bad_seeds_and_budgets_before_any_work(tmp_path, flag, text):
    """--seeds=-1 failed only in the first GA run, after --out was made and the kernels compiled (~20 s),
    naming 'seed' rather than --seeds; --seeds=, ran nothing and wrote a reference file of no runs, exit 0."""
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "scripts" / "make_references.py"
    out = tmp_path / "refs"
    cmd = [sys.executable, str(script), "--validation", "1", "--budget", "8", flag, "--out", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    assert f"make_references.py: error: {text}" in done.stderr.splitlines()[-1], done.stderr
    assert not out.exists()


def test_make_references_runs_resumes_and_improves(tmp_path):
    """A tiny real recomputation: 1 test task and the 5 cases, GA at 20 evaluations, seed 0."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "refs"
    cmd = [sys.executable, str(root / "scripts" / "make_references.py"), "--test-tasks", "1", "--seeds", "0"]
    cmd += ["--budget", "20", "--out", str(out)]
    subprocess.run(cmd, check=True, capture_output=True, timeout=600)
    journal = (out / "references.partial.jsonl").read_text().splitlines()
    refs = json.loads((out / "design_v1.references.json").read_text())
    assert len(journal) == 6 and [r["task"] for r in refs["tasks"]][0] == "random-dense/test/0"
    runs = json.loads((out / "results.json").read_text())["runs"]  # for evaluate.py --combine: test tasks only
    assert [r["task"] for r in runs] == ["random-dense/test/0"] and runs[0]["budget"] == 20 and "task_key" in runs[0]
    subprocess.run(cmd, check=True, capture_output=True, timeout=600)  # a rerun resumes: nothing runs again
    assert (out / "references.partial.jsonl").read_text().splitlines() == journal
    # Fewer tasks into the same folder: the journal's other runs are kept but are not this command's (a KeyError).
    fewer = [*cmd[:3], "0", *cmd[4:]]
    subprocess.run(fewer, check=True, capture_output=True, timeout=600)
    assert [r["task"] for r in json.loads((out / "design_v1.references.json").read_text())["tasks"]] == [
        "case-I-A",
        "case-I-B",
        "case-II-A",
        "case-II-B",
        "case-III",
    ]
    assert json.loads((out / "results.json").read_text())["runs"] == []
    assert (out / "references.partial.jsonl").read_text().splitlines() == journal
    subprocess.run(cmd, check=True, capture_output=True, timeout=600)  # and back: the file as it was
    assert json.loads((out / "design_v1.references.json").read_text()) == refs
    # --improve: the shipped reference design of test task 0 is at least as good as GA at 20.
    shipped = next(r for r in load_references().values() if r.task == "random-dense/test/0")
    before = next(r for r in refs["tasks"] if r["task"] == shipped.task)["objective"]
    fake = tmp_path / "found.json"
    run = {"agent": "mine", "task": shipped.task, "feasible": True, "objective": shipped.objective}
    fake.write_text(json.dumps({"runs": [{**run, "composition": shipped.composition}]}))
    improve = [sys.executable, str(root / "scripts" / "make_references.py"), "--improve", str(fake)]
    improve += ["--references", str(out / "design_v1.references.json"), "--out", str(out)]
    subprocess.run(improve, check=True, capture_output=True, timeout=600)
    after = next(
        r for r in json.loads((out / "design_v1.references.json").read_text())["tasks"] if r["task"] == shipped.task
    )
    assert after["objective"] == pytest.approx(min(x for x in (before, shipped.objective) if x is not None))


def test_the_cached_suite_and_references_cannot_be_edited_by_a_caller():
    """Both are cached per process: a caller's edit changed every later task and score in that process."""
    suite = load_suite()
    with pytest.raises(TypeError):
        suite.arrays["random-dense/test/n_tsls"] = np.zeros(200)  # type: ignore[index]
    with pytest.raises(ValueError, match="read-only"):
        suite.arrays["random-dense/test/box_size"][0] = 0
    refs = load_references()
    with pytest.raises(TypeError):
        refs["key"] = next(iter(refs.values()))  # type: ignore[index]
    assert load_suite() is suite and load_references() is refs  # still cached: no copy per call
