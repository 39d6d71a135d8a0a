"""benchmarks/bench_one_run.py's ratios: one GA run against the longer runs and the best known design."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("bench_one_run", ROOT / "benchmarks" / "bench_one_run.py")
bench = importlib.util.module_from_spec(spec)
sys.modules["bench_one_run"] = bench
spec.loader.exec_module(bench)


def _rec(task: str, seed: int, budget: int, objective: float | None) -> dict:
    return {"task": task, "seed": seed, "budget": budget, "feasible": objective is not None, "objective": objective}


def test_ratios_against_the_longer_runs_and_the_best_known():
    names = ["random-clutter/test/0", "random-clutter/test/1", "random-clutter/test/2", "random-clutter/test/3"]
    records = [
        _rec(names[0], 0, 10, 2.0), _rec(names[0], 1, 30, 1.0), _rec(names[0], 2, 30, None),  # 2x the best
        _rec(names[1], 0, 10, None), _rec(names[1], 1, 30, 1.0), _rec(names[1], 2, 30, 3.0),  # single infeasible
        _rec(names[2], 0, 10, None), _rec(names[2], 1, 30, None), _rec(names[2], 2, 30, None),  # nobody solved it
        _rec(names[3], 0, 10, 1.0), _rec(names[3], 1, 30, None),  # a longer run missing: left out
    ]  # fmt: skip
    rows = {r["task"]: r for r in bench.ratios(records, names, budget=10, factor=3, runs=2)}
    assert set(rows) == set(names[:3])
    assert rows[names[0]]["to_longer"] == rows[names[0]]["to_known"] == 2.0
    assert math.isinf(rows[names[1]]["to_longer"])
    assert rows[names[2]]["to_longer"] is None and rows[names[2]]["to_known"] is None
    line = bench.summary(list(rows.values()), "to_longer")
    assert "within 1.2x on 0% (0/2; 1 single runs infeasible; 1 runs on unsolved tasks)" in line


def test_the_best_known_includes_the_shipped_reference():
    name = "random-dense/test/0"
    ref = bench.reference_for(bench.task_by_name(name)).objective
    records = [_rec(name, 0, 10, 4 * ref), _rec(name, 1, 30, 8 * ref)]
    (row,) = bench.ratios(records, [name], budget=10, factor=3, runs=1)
    assert row["to_longer"] == 0.5 and math.isclose(row["to_known"], 4.0)


def test_arms_of_about_zero_torque_count_as_equal():
    name = "random-clutter/test/6"  # a cell with arms of ~0 torque (1e-17 and 1e-35 Nm in GA runs)
    records = [_rec(name, 0, 10, 7e-17), _rec(name, 1, 30, 3e-35)]
    (row,) = bench.ratios(records, [name], budget=10, factor=3, runs=1)
    assert row["to_longer"] == row["to_known"] == 1.0


def test_single_runs_with_other_ga_options_are_measured_against_the_same_longer_runs():
    name = "random-clutter/test/0"
    variant = {"population": 80}
    records = [_rec(name, 0, 10, 3.0), {**_rec(name, 0, 10, 1.5), "params": variant}, _rec(name, 1, 30, 2.0)]
    (default,) = bench.ratios(records, [name], budget=10, factor=3, runs=1)
    (other,) = bench.ratios(records, [name], budget=10, factor=3, runs=1, single_params=variant)
    assert (default["to_longer"], default["to_known"]) == (1.5, 2.0)  # the variant's 1.5 is the best known
    assert (other["to_longer"], other["to_known"]) == (0.75, 1.0)
    assert bench.parse_args(["--single", "population=80", "--out", "x"]).single == [("population", 80)]


def test_several_single_seeds_give_one_row_each():
    name = "random-clutter/test/0"
    records = [_rec(name, 0, 10, 3.0), _rec(name, 1, 10, 1.0), _rec(name, 1, 30, 2.0), _rec(name, 2, 10, 9.0)]
    rows = bench.ratios(records, [name], budget=10, factor=3, runs=1, single_seeds=3)
    assert [(r["seed"], r["to_longer"], r["to_known"]) for r in rows] == [(0, 1.5, 3.0), (1, 0.5, 1.0), (2, 4.5, 9.0)]
    assert bench.ratios(records, [name], budget=10, factor=3, runs=1) == rows[:1]  # seed 0 only by default
    assert bench.parse_args(["--single-seeds", "3", "--out", "x"]).single_seeds == 3


def test_the_lightest_of_a_tasks_single_runs_is_one_row_and_needs_them_all():
    names = ["random-clutter/test/0", "random-clutter/test/1"]
    records = [
        _rec(names[0], 0, 10, 3.0), _rec(names[0], 1, 10, None), _rec(names[0], 2, 10, 5.0), _rec(names[0], 1, 30, 2.0),
        _rec(names[1], 0, 10, 1.0), _rec(names[1], 1, 30, 1.0),  # seeds 1 and 2 of the single run missing
    ]  # fmt: skip
    rows = bench.ratios(records, names, budget=10, factor=3, runs=1, single_seeds=3, best_of=True)
    assert [(r["task"], r["seed"], r["to_longer"], r["to_known"]) for r in rows] == [(names[0], None, 1.5, 1.5)]


def test_a_setting_against_its_own_longer_runs():
    name = "random-clutter/test/0"
    variant = {"climb": "first"}
    records = [
        {**_rec(name, 0, 10, 2.0), "params": variant},
        _rec(name, 1, 30, 4.0),  # the defaults' longer run
        {**_rec(name, 1, 30, 1.0), "params": variant},  # the setting's own: it moves the best
    ]
    (against_defaults,) = bench.ratios(records, [name], budget=10, factor=3, runs=1, single_params=variant)
    (own,) = bench.ratios(records, [name], 10, 3, 1, single_params=variant, longer_params=variant)
    assert against_defaults["to_longer"] == 0.5 and own["to_longer"] == 2.0 and own["to_known"] == 2.0
    assert bench.parse_args(["--longer-too", "--out", "x"]).longer_too


def test_screened_single_runs_are_a_setting_of_their_own(tmp_path, capsys):
    name = "random-clutter/test/0"
    screened = {"surrogate": "s.npz"}
    records = [_rec(name, 0, 10, 3.0), {**_rec(name, 0, 10, 1.5), "params": screened}, _rec(name, 1, 30, 2.0)]
    (row,) = bench.ratios(records, [name], budget=10, factor=3, runs=1, single_params=screened)
    assert row["to_longer"] == 0.75
    assert bench.parse_args(["--surrogate", "s.npz", "--out", "x"]).surrogate == Path("s.npz")
    missing = tmp_path / "missing.surrogate.npz"
    assert bench.main(["--tasks", "1", "--surrogate", str(missing), "--out", str(tmp_path / "out")]) == 2
    assert "--surrogate" in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_a_setting_against_the_defaults_single_runs():
    names = ["random-clutter/test/0", "random-clutter/test/1"]
    v = {"screen_share": 0.5}
    records = [
        _rec(names[0], 0, 10, 4.0), {**_rec(names[0], 0, 10, 1.0), "params": v},  # 4x lighter
        _rec(names[0], 1, 10, 1.0), {**_rec(names[0], 1, 10, 1.0), "params": v},  # the same
        _rec(names[1], 0, 10, 1.0), {**_rec(names[1], 0, 10, 4.0), "params": v},  # 4x heavier
        _rec(names[1], 1, 10, None), {**_rec(names[1], 1, 10, 1.0), "params": v},  # no pair: one infeasible
    ]  # fmt: skip
    paired = bench.against_defaults(records, names, 10, v, seeds=2)
    assert paired["pairs"] == 3 and math.isclose(paired["geomean"], 1.0)
    assert math.isclose(paired["better"], 1 / 3) and math.isclose(paired["worse"], 1 / 3)
    assert bench.against_defaults(records, names[:1], 10, v, seeds=1)["geomean"] == 0.25
    assert bench.against_defaults(records, names, 10, {"population": 80}, seeds=2) is None


def test_single_runs_of_the_policy_seeded_ga(tmp_path, capsys):
    """--policy: the single runs are run_ppo_ga's, recorded with their options; GA-only options are refused."""
    from moirs_gym.data import DENSE_POLICY

    rec = bench.run_record(("case-I-A", 0, 40, {"policy": str(DENSE_POLICY), "population": 8}))
    assert rec["params"] == {"policy": str(DENSE_POLICY), "population": 8} and rec["evaluations"] == 40
    plain = bench.run_record(("case-I-A", 0, 40, {}))
    assert plain["params"] == {} and plain["evaluations"] == 40
    argv = ["--policy", str(DENSE_POLICY), "--single", "climb=first", "--tasks", "0", "--out", str(tmp_path / "o")]
    assert bench.main(argv) == 2
    assert "--single climb: not an option of the policy-seeded GA" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
