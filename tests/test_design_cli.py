"""`moirs-gym design`: a tiny run writes every output; interrupted runs leave complete folders or none."""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from PIL import Image

from moirs_gym.cli import main
from moirs_gym.design_run import EXIT_NO_DESIGN, EXIT_NOT_VERIFIED, EXIT_VERIFIED, PARETO_COLUMNS, choose
from moirs_gym.errors import InputError
from moirs_gym.files import code_digest
from moirs_gym.task import blocked_base, load_task

ENVS = Path(__file__).resolve().parents[1] / "envs"
EVALUATE_KEYS = {
    "composition",
    "dof",
    "task",
    "seed",
    "feasible",
    "objective",
    "constraints",
    "tsls",
    "reached",
    "worst_position_error",
    "worst_angle_error_deg",
    "worst_penetration",
    "max_torque_ratio",
    "eval_seconds",
    "distance_cap",
    "task_key",
    "settings",
}


DESIGN_DONE = (EXIT_VERIFIED, EXIT_NOT_VERIFIED, EXIT_NO_DESIGN)  # a run that finished


def _assert_complete(out: Path, agent: str, budget: int) -> dict:
    design = json.loads((out / "design.json").read_text())
    assert set(design) >= EVALUATE_KEYS
    assert design["run"]["agent"] == agent and design["run"]["budget"] == budget
    assert design["run"]["backend"] == "local"
    assert design["run"]["evaluations"] <= budget
    with open(out / "history.csv") as f:
        rows = list(csv.DictReader(f))
    assert rows and int(rows[-1]["evaluations"]) == design["run"]["evaluations"]
    with open(out / "pareto.csv") as f:  # one row per DoF of the front
        reader = csv.DictReader(f)
        assert [int(r["dof"]) for r in reader] == [e["dof"] for e in design["front"]]
        assert tuple(reader.fieldnames) == PARETO_COLUMNS
    for e in design["front"]:  # the path's torques, apart from the static ones at the TSLs of the top level
        if e["verified"]:
            assert e["path_within_nominal"] == (e["path_max_torque_ratio"] <= 1.0), e
    for name in ("convergence.png", "render.png", "pareto.png"):
        with Image.open(out / name) as img:
            img.load()
            assert img.size[0] > 100 and img.size[1] > 100
    assert (out / "robot" / "package.xml").is_file()
    assert (out / "robot" / "urdf" / "moirs_robot.urdf").is_file()
    if (out / "report.md").exists():  # how the design was made, with the designer's seed, not the IK seed
        report = (out / "report.md").read_text()
        run = design["run"]
        made = f"- designer `{agent}`, seed {run['seed']} (`--seed`), budget {budget} evaluations"
        made += f" ({run['evaluations']} used"
        assert "## How this design was made" in report and made in report, report
        assert f"moirs-gym {run['moirs_gym']} (code {code_digest()})" in report and run["code"] == code_digest()
    return design


def test_tiny_design_run_writes_every_file_and_replaces_the_folder(tmp_path, capsys):
    task = ENVS / "case_II_A.yaml"
    out = tmp_path / "run"
    code = main(
        ["design", "--task", str(task), "--agent", "ga", "--budget", "40", "--population", "10", "--out", str(out)]
    )
    first = _assert_complete(out, "ga", 40)
    argv = ["design", "--task", str(task), "--agent", "ga", "--budget", "40", "--population", "10", "--out", str(out)]
    assert first["run"]["command"].startswith(f"cli.main({argv!r}) in ")  # the call that made it, as typed
    assert f"- made by `{first['run']['command']}`" in (out / "report.md").read_text()
    # The exit status says the verdict design.json records (0 verified, 3 feasible only, 4 infeasible).
    status = first["verification"]["status"]
    assert code == {"verified": 0, "no verified path": 3, "no feasible design": 4}[status]
    assert (status == "no feasible design") != first["feasible"]
    printed = capsys.readouterr().out
    assert first["composition"] in printed
    assert ("no feasible design found" in printed) != first["feasible"]
    # design.json is the `evaluate --json` object of that design (except the time it took).
    assert main(["evaluate", first["composition"], "--task", str(task), "--json"]) == 0
    evaluated = json.loads(capsys.readouterr().out)
    assert {k: v for k, v in evaluated.items() if k != "eval_seconds"} == {
        k: v for k, v in first.items() if k not in ("eval_seconds", "run", "front", "verification")
    }
    # A second run into the same folder is refused, unless it may replace the earlier run: then it
    # replaces it whole (no file of the first run is left), and leaves no staging folder behind.
    again = ["design", "--task", str(task), "--agent", "random", "--budget", "12", "--out", str(out), "--no-verify"]
    assert main(again) == 2
    assert "earlier design run" in capsys.readouterr().err
    assert main([*again, "--overwrite"]) in (EXIT_NOT_VERIFIED, EXIT_NO_DESIGN)  # --no-verify
    _assert_complete(out, "random", 12)
    assert not (out / "report.md").exists()  # the first run's verification is gone with it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_design_rejects_bad_arguments(tmp_path, capsys):
    task = str(ENVS / "case_II_A.yaml")
    with pytest.raises(SystemExit) as exit_:  # a value out of range is argparse's error
        main(["design", "--task", task, "--agent", "ga", "--budget", "0", "--out", str(tmp_path / "a")])
    assert exit_.value.code == 2 and "--budget: expected an integer in 1..1000000, got '0'" in capsys.readouterr().err
    assert (
        main(["design", "--task", task, "--agent", "random", "--generations", "3", "--out", str(tmp_path / "b")]) == 2
    )
    assert "--agent random takes no --generations" in capsys.readouterr().err  # the flag, as given
    model = str(Path(__file__).resolve().parents[1] / "assets" / "policies" / "ppo_dense_v1.policy.zip")
    assert main(["design", "--task", task, "--agent", "ga", "--model", model, "--out", str(tmp_path / "c")]) == 2
    assert "--agent ga takes no --model\n" in capsys.readouterr().err
    assert main(["design", "--task", task, "--agent", "ga", "--population", "1", "--out", str(tmp_path / "e")]) == 2
    assert "population (--population) must be at least 2, got 1" in capsys.readouterr().err  # random takes 1
    # An option the run would ignore is refused: its user expects it to act.
    ignored = [
        (["--no-verify", "--verify-top", "3"], "--verify-top sets how many designs are verified"),
        (["--min-dof-factor", "2"], "--min-dof-factor is for --prefer min-dof, not --prefer objective"),
        (["--trust-model"], "--trust-model lets --model be a stable-baselines3 zip: it needs --model"),
    ]
    for flags, message in ignored:
        assert main(["design", "--task", task, "--agent", "ga", *flags, "--out", str(tmp_path / "d")]) == 2
        assert f"error: {message}" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def _start(task: Path, out: Path, log: Path, workers: int) -> subprocess.Popen:
    """A long design run in its own process group (so a signal reaches the workers too, like Ctrl-C)."""
    cmd = [sys.executable, "-m", "moirs_gym.cli", "design", "--task", str(task), "--agent", "ga"]
    cmd += ["--budget", "1000000", "--workers", str(workers), "--force-workers", "--out", str(out), "--overwrite"]
    with open(log, "w") as err:
        # A shell starts background jobs with SIGINT ignored, and exec keeps that: give the run the
        # default disposition back, as an interactive terminal would.
        return subprocess.Popen(
            cmd,
            stdout=subprocess.DEVNULL,
            stderr=err,
            start_new_session=True,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )


def _interrupt(out: Path, sig: signal.Signals, workers: int) -> int:
    """Start a long run into ``out``, send ``sig`` to its group once it is evaluating; return its status."""
    log = out.parent / f"{out.name}.log"
    proc = _start(ENVS / "case_I_B.yaml", out, log, workers)
    deadline = time.monotonic() + 120.0
    while "best " not in log.read_text():  # the bar's status appears after the first evaluated batch
        if time.monotonic() > deadline or proc.poll() is not None:
            proc.kill()
            pytest.fail(f"no progress: {log.read_text()[-500:]}")
        time.sleep(0.2)
    os.killpg(proc.pid, sig)
    code = proc.wait(timeout=60)
    log.unlink()
    return code


def test_ctrl_c_with_two_workers_leaves_no_folder(tmp_path):
    out = tmp_path / "fresh"
    assert _interrupt(out, signal.SIGINT, workers=2) == 130  # no hang on the pool, a clean exit
    assert not any(tmp_path.iterdir())  # neither the folder nor its staging folder


def test_killed_run_leaves_the_previous_complete_folder(tmp_path):
    out = tmp_path / "existing"
    argv = ["design", "--task", str(ENVS / "case_I_B.yaml"), "--agent", "random", "--budget", "8"]
    assert main([*argv, "--out", str(out)]) in DESIGN_DONE
    assert _interrupt(out, signal.SIGKILL, workers=1) == -signal.SIGKILL
    _assert_complete(out, "random", 8)  # the earlier complete run is still there, untouched


@pytest.mark.slow
def test_a_best_design_without_a_path_falls_back_to_a_verified_one(tmp_path):
    """Case I-A, GA seed 1 (default budget), paths between the evaluator's IK solutions only
    (``--alternatives 0``): the best 3-DoF design has no RRT-Connect path within the budget, the
    next-best 3-DoF one has one; the two best 4-DoF designs have none. A fresh process (OMPL is seeded
    once per process), so the checks repeat."""
    task = str(ENVS / "case_I_A.yaml")
    argv = [sys.executable, "-m", "moirs_gym.cli", "design", "--task", task, "--agent", "ga", "--seed", "1"]
    argv += ["--surrogate", "none", "--alternatives", "0"]  # the plain GA's run, whose designs are described above
    argv += ["--verify-top", "2", "--prefer", "min-dof", "--min-dof-factor", "4", "--out", str(tmp_path / "a")]
    run = subprocess.run(argv, capture_output=True, text=True, timeout=1800)
    assert run.returncode == EXIT_VERIFIED, run.stderr[-2000:]
    record = json.loads((tmp_path / "a" / "design.json").read_text())
    tried, front = record["verification"]["tried"], {f["dof"]: f for f in record["front"]}
    assert record["verification"]["status"] == "verified"
    # Least DoF first: the best 3-DoF design fails, the next one of its DoF is verified and returned.
    assert [t["dof"] for t in tried[:2]] == [3, 3] and tried[0]["objective"] <= tried[1]["objective"]
    assert not tried[0]["verified"] and "no path" in tried[0]["reason"] and tried[1]["verified"]
    assert record["composition"] == tried[1]["composition"] == front[3]["composition"]
    assert front[3]["returned"] and front[3]["designs_checked"] == 2
    # --verify-top caps the checks of each DoF: the two best 4-DoF designs had no path, no third was tried.
    assert front[4]["designs_checked"] == 2 and front[4]["verified"] is False
    assert sum(t["dof"] == 4 for t in tried) == 2
    assert json.loads((tmp_path / "a" / "path.json").read_text())["composition"] == record["composition"]
    report = (tmp_path / "a" / "report.md").read_text()
    assert "## Designs checked" in report and "## Best design per DoF" in report
    assert "after 1 better design without a path" in run.stdout


def test_no_verify_and_bad_verify_top_have_their_statuses(tmp_path, capsys):
    argv = ["design", "--task", str(ENVS / "case_I_B.yaml"), "--agent", "random", "--budget", "8"]
    with pytest.raises(SystemExit) as bad:  # argparse: usage and one error line
        main([*argv, "--verify-top", "0", "--out", str(tmp_path / "x")])
    assert bad.value.code == 2 and "--verify-top" in capsys.readouterr().err
    # --alternatives sets how paths are planned: with --no-verify it would not act.
    assert main([*argv, "--no-verify", "--alternatives", "0", "--out", str(tmp_path / "y")]) == 2
    assert "--alternatives" in capsys.readouterr().err and not (tmp_path / "y").exists()
    code = main([*argv, "--no-verify", "--out", str(tmp_path / "a")])
    record = json.loads((tmp_path / "a" / "design.json").read_text())
    assert code == (EXIT_NOT_VERIFIED if record["feasible"] else EXIT_NO_DESIGN)
    assert record["verification"]["tried"] == [] and not (tmp_path / "a" / "path.json").exists()


def test_front_of_dof_and_prefer_min_dof(tmp_path, capsys):
    """The best design per DoF in design.json and pareto.csv; --prefer picks the returned one from it."""
    task = str(ENVS / "case_I_A.yaml")  # GA seed 2 at 400 evaluations: feasible designs of 3, 4, 5 and 6 DoF
    argv = ["design", "--task", task, "--agent", "ga", "--seed", "2", "--budget", "400", "--population", "20"]
    argv += ["--surrogate", "none", "--no-verify"]  # the plain GA's run described above
    assert main([*argv, "--out", str(tmp_path / "objective")]) == EXIT_NOT_VERIFIED
    assert "best per DoF: " in capsys.readouterr().out
    assert main([*argv, "--prefer", "min-dof", "--min-dof-factor", "3", "--out", str(tmp_path / "min")]) == 3
    by_objective, by_dof = (json.loads((tmp_path / n / "design.json").read_text()) for n in ("objective", "min"))
    front = by_objective["front"]
    assert [{**f, "returned": None} for f in front] == [{**f, "returned": None} for f in by_dof["front"]]
    dofs = [f["dof"] for f in front]
    assert len(dofs) >= 3 and dofs == sorted(set(dofs))
    best = min(front, key=lambda f: f["objective"])
    assert by_objective["composition"] == best["composition"] and best["returned"]
    light = min((f for f in front if f["objective"] <= 3 * best["objective"]), key=lambda f: f["dof"])
    assert by_dof["composition"] == light["composition"] != best["composition"]
    assert by_dof["verification"] | {"tried": []} == {
        "status": "not checked",
        "prefer": "min-dof",
        "min_dof_factor": 3.0,
        "alternatives": None,  # nothing was planned
        "tried": [],
    }
    # Pareto: no design of fewer DoF is as light.
    for f in front:
        assert f["pareto"] == all(g["objective"] > f["objective"] for g in front if g["dof"] < f["dof"])
    assert not all(f["pareto"] for f in front)
    with open(tmp_path / "min" / "pareto.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(int(r["dof"]), r["composition"], r["returned"]) for r in rows] == [
        (f["dof"], f["composition"], str(f["returned"])) for f in by_dof["front"]
    ]
    with Image.open(tmp_path / "min" / "pareto.png") as img:
        assert img.size[0] > 300


def test_bad_prefer_and_factor_are_one_line_errors(tmp_path, capsys):
    argv = ["design", "--task", str(ENVS / "case_I_B.yaml"), "--agent", "random", "--budget", "8"]
    for bad in (["--prefer", "fewest"], ["--min-dof-factor", "0.5"], ["--min-dof-factor", "nan"]):
        with pytest.raises(SystemExit) as exit_:
            main([*argv, *bad, "--out", str(tmp_path / "x")])
        err = capsys.readouterr().err
        assert exit_.value.code == 2 and bad[0] in err and "Traceback" not in err
    assert not any(tmp_path.iterdir())


def test_choose_refuses_a_bad_preference_or_factor():
    with pytest.raises(InputError, match="prefer must be one of objective, min-dof"):
        choose([], "fewest")
    with pytest.raises(InputError, match="min_dof_factor must be at least 1"):
        choose([], "min-dof", float("nan"))
    assert choose([], "objective") is None  # an empty front: nothing to return


def test_no_feasible_design_names_the_tsl_it_fails_and_writes_a_report(tmp_path, capsys):
    """A TSL out of every arm's reach: the summary and report.md say which TSL and by how much."""
    task = tmp_path / "far.yaml"
    task.write_text("name: far\ntsls:\n  - {position: [0.35, 0.25, 0.35]}\n  - {position: [3.0, 0.0, 0.5]}\n")
    out = tmp_path / "run"
    args = ["design", "--task", str(task), "--agent", "random", "--budget", "20", "--out", str(out)]
    assert main(args) == EXIT_NO_DESIGN
    captured = capsys.readouterr()
    printed = captured.out
    assert re.search(r"fails reachability \(TSL 2: \d\.\d{3} m off\)", printed), printed
    assert "Warning" not in captured.err, captured.err  # e.g. matplotlib's of a legend without entries
    report = (out / "report.md").read_text()
    assert report.startswith("# No feasible design for far") and "fails reachability (TSL 2:" in report
    assert "## How this design was made" in report and "returned by `--prefer" not in report  # none verified
    rows = [line for line in report.splitlines() if line.startswith("| 2 | 3.000, 0.000, 0.500 |")]
    assert len(rows) == 1 and "| no |" in rows[0]
    assert "report.md" in json.loads((out / ".moirs-gym.json").read_text())["files"]
    assert main([*args, "--overwrite", "--no-verify"]) == EXIT_NO_DESIGN
    assert not (out / "report.md").exists()  # no check, no report (as for a feasible design)


def test_design_refuses_a_tsl_inside_an_obstacle_before_any_work(tmp_path, capsys):
    task = tmp_path / "blocked.yaml"
    task.write_text(
        "name: blocked\ntsls:\n  - {position: [0.35, 0.25, 0.35]}\n  - {position: [0.3, 0.0, 0.3]}\n"
        "obstacles:\n  - {type: box, center: [0.3, 0.0, 0.3], size: [0.2, 0.2, 0.2]}\n"
    )
    out = tmp_path / "run"
    assert main(["design", "--task", str(task), "--agent", "ga", "--budget", "20", "--out", str(out)]) == 2
    assert "error: tsls[1].position: [0.3, 0.0, 0.3] lies inside obstacles[0] (a box)" in capsys.readouterr().err
    assert not out.exists()
    assert main(["evaluate", "H1-H2-L3(S1)", "--task", str(task)]) in (0, 1)  # evaluating a design there is fine


def test_design_refuses_a_base_inside_an_obstacle_but_not_one_standing_on_it(tmp_path, capsys):
    """Every arm's first module stands at the base: a base in a solid leaves no design to search for."""
    stand = "name: b\nbase: {position: [0.0, 0.0, 0.8]}\ntsls:\n  - {position: [0.35, 0.25, 1.0]}\nobstacles:\n"
    table = "  - {type: box, center: [0.0, 0.0, 0.4], size: [0.6, 0.6, 0.8]}\n"  # its top face at the base
    on, inside = tmp_path / "on.yaml", tmp_path / "in.yaml"
    on.write_text(stand + table)
    inside.write_text(stand + table.replace("0.4]", "0.45]"))
    assert blocked_base(load_task(on)) is None
    sunk = tmp_path / "sunk.yaml"  # 2 mm into the floor: no arm stands there
    sunk.write_text("name: s\nbase: {position: [0.0, 0.0, -0.002]}\ntsls:\n  - {position: [0.35, 0.25, 0.4]}\n")
    assert "is below the floor (z < 0 with floor: true)" in str(blocked_base(load_task(sunk)))
    sunk.write_text(sunk.read_text().replace("-0.002", "-0.0005"))  # within the 1 mm of rounding: on it
    assert blocked_base(load_task(sunk)) is None
    out = tmp_path / "run"
    assert main(["design", "--task", str(inside), "--agent", "ga", "--budget", "20", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "error: base.position: [0.0, 0.0, 0.8] lies inside obstacles[0] (a box)" in err, err
    assert not out.exists()


def test_design_refuses_a_base_turned_into_the_floor_or_a_wall_but_not_a_ceiling_mount(tmp_path, capsys):
    """A base facing the surface it stands on: before, the run spent its whole budget and said only
    "fails collision (TSL 1)"."""
    wall = "obstacles:\n  - {type: box, center: [-0.35, 0, 0.6], size: [0.1, 1, 1]}\n"
    cases = {
        "floor": ([0, 0, 0], [180, 0, 0], "turns the base's z axis into the floor"),
        "wall": ([-0.3, 0, 0.6], [0, -90, 0], "turns the base's z axis into obstacles[0] (a box)"),
        "ceiling": ([0, 0, 1.0], [180, 0, 0], None),
        "on the wall": ([-0.3, 0, 0.6], [0, 90, 0], None),
    }
    task = tmp_path / "t.yaml"
    for name, (position, rpy, error) in cases.items():
        task.write_text(
            f"name: t\nbase: {{position: {position}, rpy_deg: {rpy}}}\ntsls: [{{position: [0.3, 0.1, 0.4]}}]\n{wall}"
        )
        blocked = blocked_base(load_task(task))
        assert (blocked is None) == (error is None), (name, blocked)
        if error is not None:
            assert str(blocked).startswith(f"base.rpy_deg: {[float(a) for a in rpy]} {error}"), str(blocked)
    task.write_text(task.read_text().replace("[-0.3, 0, 0.6]", "[0, 0, 0]").replace("[0, 90, 0]", "[180, 0, 0]"))
    out = tmp_path / "run"
    assert main(["design", "--task", str(task), "--agent", "ga", "--budget", "20", "--out", str(out)]) == 2
    assert "error: base.rpy_deg: [180.0, 0.0, 0.0] turns the base's z axis into the floor" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_the_case_study_script_runs_a_case_and_tabulates_it(tmp_path):
    """scripts/design_study.py: one real default design run of I-A, then its tables from the run's design.json."""
    out = tmp_path / "study"
    script = Path(__file__).resolve().parents[1] / "scripts" / "design_study.py"
    argv = [sys.executable, str(script), "--seeds", "1", "--cases", "I-A", "--out", str(out)]
    run = subprocess.run(argv, capture_output=True, text=True, timeout=1800)
    assert run.returncode == 0, run.stderr[-2000:]
    record = json.loads((out / "runs" / "I-A-seed0" / "design.json").read_text())
    table = (out / "study.md").read_text()
    row = next(line for line in table.splitlines() if line.startswith("| I-A |"))
    verified = record["verification"]["status"] == "verified"
    returned = next(f for f in record["front"] if f["returned"])
    rated = int(verified and bool(returned["path_within_nominal"]))
    assert f"| {int(verified)}/1 | {rated}/{int(verified)} |" in row, row
    assert f"`{record['composition']}` ({record['dof']})" in row


def test_the_case_study_script_tabulates_a_run_of_the_earlier_front_format(tmp_path, capsys):
    """A study half done before the front's path fields were renamed (max_torque_ratio, max_abs_torque) resumes."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import design_study

    out = tmp_path / "study"
    assert design_study.main(["--out", str(out), "--table-only", "--cases", "I-A", "--seeds", "1"]) == 2  # no runs yet
    run = out / "runs" / "I-A-seed0"
    argv = ["design", "--task", "case-I-A", "--agent", "ga", "--budget", "40", "--population", "10", "--out", str(run)]
    assert main(argv) in DESIGN_DONE
    record = json.loads((run / "design.json").read_text())
    for f in record["front"]:  # as the earlier version wrote them
        f["max_abs_torque"], f["max_torque_ratio"] = f.pop("path_max_abs_torque"), f.pop("path_max_torque_ratio")
        del f["path_within_nominal"]
    (run / "design.json").write_text(json.dumps(record))
    capsys.readouterr()
    assert design_study.main(["--out", str(out), "--table-only", "--cases", "I-A", "--seeds", "1"]) == 0
    assert any(line.startswith("| I-A |") for line in (out / "study.md").read_text().splitlines())
    for text in ("[1, 2]", '{"I-A-seed0": 3}', "{"):  # seconds.json edited: one error line, not a traceback
        (out / "seconds.json").write_text(text)
        assert design_study.main(["--out", str(out), "--table-only", "--cases", "I-A", "--seeds", "1"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.endswith("seconds.json: not a seconds.json of this script (run: {'seconds': S}); remove it to go on "
                            "without the times"), err  # fmt: skip


@pytest.mark.parametrize("script", ["design_study", "ga_results"])
def test_the_case_study_scripts_refuse_an_empty_cases_list(tmp_path, capsys, script):
    """--cases with no case (an empty shell variable) ran no case and wrote an empty study, exit 0."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    module = __import__(script)

    out = tmp_path / "study"
    with pytest.raises(SystemExit) as e:
        module.main(["--out", str(out), "--cases"])
    assert e.value.code == 2 and "argument --cases: expected at least one argument" in capsys.readouterr().err
    assert not out.exists()


def test_the_case_study_script_states_the_settings_its_runs_use(tmp_path):
    """design_study.py's tables say what a default run does: the screen on half, --alternatives (docs/results.md)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import design_study

    from moirs_gym.design_run import DESIGN_SCREEN_SHARE
    from moirs_gym.planning import DEFAULT_ALTERNATIVES

    header = design_study.tables(tmp_path, [], [0, 4], {}).splitlines()[0]
    assert DESIGN_SCREEN_SHARE == 0.5 and "the screen on half of the children" in header, header
    assert f"--verify-top 10 per DoF, --alternatives {DEFAULT_ALTERNATIVES}, --prefer objective" in header, header


def test_a_designer_whose_history_rows_lack_the_plotted_columns_is_one_error_line(tmp_path, monkeypatch, capsys):
    """Before, a registered designer's own history rows ({"generation": 1, "best": 1.0}) ran, then design
    failed writing its plot with a KeyError traceback; result_from now names the row and what it lacks."""
    import numpy as np

    from moirs_gym import design_run
    from moirs_gym.agents.common import Archive, history_row, result_from
    from moirs_gym.design import random_design

    def designer(row):
        def run(task, *, budget, seed, workers=1, progress=None, **options):
            rng, rows = np.random.default_rng(seed), []
            with Archive(task, budget, workers, progress=progress) as archive:
                while archive.remaining > 0:
                    archive.evaluate([random_design(rng)])
                    rows.append(row(len(rows) + 1, archive))
                return result_from("mine", archive, rows, seed, {})

        return run

    argv = ["design", "--agent", "mine", "--task", str(ENVS / "case_I_A.yaml"), "--budget", "3", "--no-verify"]
    own = designer(lambda i, archive: {"generation": i, "best": 1.0})
    monkeypatch.setitem(design_run.AGENTS, "mine", design_run.Agent("mine", own, frozenset()))
    assert main([*argv, "--out", str(tmp_path / "own")]) == 2
    err = capsys.readouterr().err
    assert "result_from: history row 0 lacks best_objective, best_dof, best_fitness" in err and "Traceback" not in err
    assert not (tmp_path / "own").exists()
    helper = designer(lambda i, archive: history_row(i, archive, list(archive.evaluations.values()), "mine"))
    monkeypatch.setitem(design_run.AGENTS, "mine", design_run.Agent("mine", helper, frozenset()))
    assert main([*argv, "--out", str(tmp_path / "rows")]) in (EXIT_NOT_VERIFIED, EXIT_NO_DESIGN)
    with open(tmp_path / "rows" / "history.csv") as f:
        assert [r["generation"] for r in csv.DictReader(f)] == ["1", "2", "3"]


def test_design_help_states_the_designers_defaults_as_they_are(capsys):
    """cli.py writes these numbers as literals (importing the designers would load torch for every command):
    a designer's default changed without its help would tell users the old one."""
    import inspect

    from moirs_gym.agents import ga, ppo
    from moirs_gym.env import MAX_OBSTACLES, MAX_TSLS

    with pytest.raises(SystemExit):
        main(["design", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    ppo_ga = inspect.signature(ppo.run_ppo_ga).parameters
    assert ppo_ga["samples"].default == ppo.PPO_GA_POPULATION == ppo.DEFAULT_SAMPLES
    assert inspect.signature(ga.GA).parameters["screen_factor"].default == ppo_ga["screen_factor"].default
    for phrase in (
        f"(default {ppo.DEFAULT_SAMPLES}; 1 = zero-shot",
        f"start the GA (default {ppo_ga['samples'].default})",
        f"at most {MAX_TSLS} TSLs and {MAX_OBSTACLES} obstacles",
        f"of each {ppo_ga['screen_factor'].default} children bred",
        f"final climb ({ga.SCREENED_LOCAL_FRACTION:.0%} of the budget)".replace("%", " %"),
        f"of {ppo.DEFAULT_CANDIDATES} policy samples ({ppo.ZERO_SHOT_SCREEN[0]} for --samples 1)",
        f"starts from the {ppo.PPO_GA_POPULATION} it ranks likeliest feasible",
        f"(default {ppo.GENERALIST_REFINE[1]}; 0: rank the samples only",
    ):
        assert phrase in text, phrase
    assert ppo.ZERO_SHOT_SCREEN[2] == ppo.GENERALIST_REFINE[1]  # one default rounds for both, as the help says


@pytest.mark.parametrize("objectives", [(7.919, 8.379, 8.587), (0.5, 1.3, 7.0)])
def test_pareto_png_numbers_its_objective_axis(objectives, tmp_path, monkeypatch):
    """A case-II-B run whose feasible designs all lay within 7.9-8.6 Nm drew a log axis without one
    number on it: within a decade the objective axis is linear, and labelled either way."""
    import matplotlib.figure

    from moirs_gym.agents.common import DesignResult
    from moirs_gym.design import Design
    from moirs_gym.design_run import plot_pareto
    from moirs_gym.evaluator import evaluate

    names = ("H1-H2(15)-L2(90)-L3(90,S1)", "H1-H2(30)-L2(90)-L3(90,S1)", "H1-H2(45)-L2(90)-L3(90,S1)")
    designs = [Design.parse(name) for name in names]
    result = DesignResult("ga", designs[0], evaluate(designs[0], "case-I-A"), [], 3, 3, 0, 0.0)
    result.ranked_by_dof = {4: list(zip(designs, objectives, strict=True))}
    saved = []
    save = matplotlib.figure.Figure.savefig
    monkeypatch.setattr(
        matplotlib.figure.Figure, "savefig", lambda fig, *a, **k: saved.append(fig) or save(fig, *a, **k)
    )
    plot_pareto(result, [], None, tmp_path / "pareto.png", "a narrow front")
    ax = saved[0].axes[0]
    saved[0].canvas.draw()
    lo, hi = ax.get_ylim()
    shown = [
        t.get_text() for t in ax.yaxis.get_ticklabels(which="both") if t.get_text() and lo <= t.get_position()[1] <= hi
    ]
    assert len(shown) >= 2, shown
    assert ax.get_yscale() == ("log" if max(objectives) >= 10 * min(objectives) else "linear")
