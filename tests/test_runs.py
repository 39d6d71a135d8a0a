"""`moirs-gym design --runs N`: independent runs by seed, the best design of them all, the same on any workers."""

from __future__ import annotations

import contextlib
import csv
import json
from pathlib import Path

import pytest

from moirs_gym.agents.common import RANKED, fitness, merge_results
from moirs_gym.cli import main
from moirs_gym.design_run import AgentError, check_runs, run_agent, run_runs
from moirs_gym.errors import InputError
from moirs_gym.task import load_task

TASK = Path(__file__).resolve().parents[1] / "envs" / "case_I_B.yaml"
CASE_I_A = TASK.with_name("case_I_A.yaml")
TINY = {"population": 10}


@pytest.fixture(scope="module")
def singles():
    """Three real GA runs (seeds 0-2) on I-B, each on its own."""
    task = load_task(TASK)
    return task, [run_agent("ga", task, 60, seed, 1, **TINY) for seed in range(3)]


def test_merge_keeps_the_best_run_and_every_runs_designs(singles):
    task, runs = singles
    merged = merge_results(runs, seconds=1.5)
    best = min(runs, key=lambda r: fitness(r.evaluation))
    assert merged.design == best.design and merged.params["design_seed"] == best.seed
    assert merged.seed == 0 and merged.seconds == 1.5
    assert merged.evaluations == sum(r.evaluations for r in runs) and merged.budget == 180
    assert [r["seed"] for r in merged.params["runs"]] == [0, 1, 2]
    assert [r["objective"] for r in merged.params["runs"]] == [
        r.evaluation.objective if r.feasible else None for r in runs
    ]
    assert {row["seed"] for row in merged.history} == {0, 1, 2}
    assert len(merged.history) == sum(len(r.history) for r in runs)
    # Each DoF: every run's feasible designs once each, least objective first.
    for n, ranked in merged.ranked_by_dof.items():
        found = {d: o for r in runs for d, o in r.ranked_by_dof.get(n, [])}
        assert [d for d, _ in ranked] == sorted(found, key=found.get)[:RANKED]
        assert [o for _, o in ranked] == sorted(o for o in found.values())[:RANKED]
    assert set(merged.ranked_by_dof) == {n for r in runs for n in r.ranked_by_dof}


def test_run_runs_is_the_merge_of_the_single_runs_on_any_workers(singles):
    task, runs = singles
    expected = merge_results(runs, seconds=0.0)
    seen = []
    for workers in (1, 2):
        got = run_runs("ga", task, 3, 60, 0, workers, lambda n, s: seen.append(n), **TINY)
        assert got.design == expected.design
        assert got.ranked_by_dof == expected.ranked_by_dof
        assert [{**r, "seconds": 0} for r in got.params["runs"]] == [
            {**r, "seconds": 0} for r in expected.params["runs"]
        ]
        assert seen[-1] == got.evaluations == expected.evaluations
        assert got.workers == workers  # the runs that went side by side
        # The bar moves while the runs go (side by side too: the workers report through a queue), never back.
        assert len(set(seen)) > 3 and seen == sorted(seen)
        seen.clear()
    one = run_runs("ga", task, 1, 60, 2, 1, **TINY)  # one run: the designer as it is
    assert one.design == runs[2].design and "runs" not in one.params


def test_design_runs_writes_the_best_run_and_every_history(tmp_path, capsys, singles):
    _, runs = singles
    out = tmp_path / "runs"
    code = main(
        ["design", "--task", str(TASK), "--agent", "ga", "--budget", "60", "--population", "10", "--runs", "3"]
        + ["--no-verify", "--surrogate", "none", "--out", str(out)]
    )
    design = json.loads((out / "design.json").read_text())
    best = min(runs, key=lambda r: fitness(r.evaluation))
    assert code == (3 if best.feasible else 4)
    assert design["composition"] == best.evaluation.composition
    assert design["run"]["budget"] == 180 and design["run"]["evaluations"] == sum(r.evaluations for r in runs)
    assert [r["seed"] for r in design["run"]["params"]["runs"]] == [0, 1, 2]
    with open(out / "history.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0])[0] == "seed" and {r["seed"] for r in rows} == {"0", "1", "2"}
    for r in runs:  # each run's rows end at its own evaluations
        assert int([x for x in rows if x["seed"] == str(r.seed)][-1]["evaluations"]) == r.evaluations
    printed = capsys.readouterr().out
    assert f"the design returned was found by seed {best.seed}" in printed and "seed 1 " in printed


def test_the_seed_named_is_the_first_that_found_the_returned_design(tmp_path, capsys):
    """--prefer min-dof returns a design that is not the best of the runs: the seed named is the one that found it."""
    from moirs_gym.data import DENSE_SURROGATE
    from moirs_gym.design_run import DESIGN_SCREEN_SHARE

    task = load_task(CASE_I_A)
    options = {"surrogate": DENSE_SURROGATE, "screen_share": DESIGN_SCREEN_SHARE}  # as `design --agent ga`
    singles = [run_agent("ga", task, 200, seed, 1, **options) for seed in range(3)]
    out = tmp_path / "min-dof"
    main(["design", "--task", str(CASE_I_A), "--agent", "ga", "--budget", "200", "--runs", "3", "--no-verify"]
         + ["--prefer", "min-dof", "--min-dof-factor", "3", "--out", str(out)])  # fmt: skip
    design = json.loads((out / "design.json").read_text())
    best = min(singles, key=lambda r: fitness(r.evaluation))
    assert design["composition"] != best.evaluation.composition  # the case this test is about
    found = [
        r.seed
        for r in singles
        for ds in r.ranked_by_dof.values()
        if any(d.format() == design["composition"] for d, _ in ds)
    ]
    assert design["run"]["params"]["design_seed"] == found[0]
    assert f"the design returned was found by seed {found[0]}" in capsys.readouterr().out


def test_a_verified_design_of_several_runs_has_them_in_its_report(tmp_path):
    out = tmp_path / "verified"
    code = main(["design", "--task", str(TASK), "--agent", "ga", "--budget", "60", "--population", "10"]
                + ["--runs", "2", "--surrogate", "none", "--verify-top", "1", "--out", str(out)])  # fmt: skip
    design = json.loads((out / "design.json").read_text())
    if not design["feasible"]:
        pytest.fail(f"no feasible design to verify (exit {code}): pick a larger budget")
    report = (out / "report.md").read_text()
    seed = design["run"]["params"]["design_seed"]
    assert f"2 independent runs; the design above was found by seed {seed}." in report
    for r in design["run"]["params"]["runs"]:
        assert f"| {r['seed']} | {r['composition']} |" in report


def test_design_json_records_the_workers_used_and_those_asked_for(tmp_path):
    """``--workers auto`` (the default) is recorded as the processes it chose, not as "auto"."""
    argv = ["design", "--task", str(TASK), "--agent", "random", "--budget", "8", "--no-verify"]
    recorded = []
    for extra in ([], ["--runs", "2"], ["--workers", "2"]):
        out = tmp_path / f"out{len(recorded)}"
        main([*argv, *extra, "--out", str(out)])
        recorded.append(json.loads((out / "design.json").read_text())["run"])
    # auto: this process's evaluator (a budget of 8 pays for no pool), and the 2 runs one after another.
    assert [r["workers"] for r in recorded] == [1, 1, 2]
    assert [r["workers_requested"] for r in recorded] == ["auto", "auto", 2]


def test_one_run_history_has_no_seed_column(tmp_path):
    out = tmp_path / "one"
    main(["design", "--task", str(TASK), "--agent", "ga", "--budget", "20", "--population", "10"]
         + ["--no-verify", "--surrogate", "none", "--out", str(out)])  # fmt: skip
    with open(out / "history.csv") as f:
        assert "seed" not in next(csv.reader(f))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--agent", "ppo", "--model", "m.zip", "--runs", "2"], "agent 'ppo' takes no runs (2)"),
        (["--agent", "ga", "--runs", "0"], "--runs: expected an integer in 1..100, got '0'"),
        (
            ["--agent", "ga", "--runs", "3", "--seed", str(2**32 - 1)],
            "runs (--runs) 3 from seed (--seed) 4294967295 would pass the largest seed 4294967295: "
            "at most 1 from that seed",
        ),
    ],
)
def test_bad_runs_are_one_line_errors_before_any_work(tmp_path, capsys, args, message):
    model = tmp_path / "m.zip"
    model.write_bytes(b"not read: the runs are refused first")
    args = [str(model) if a == "m.zip" else a for a in args]
    out = tmp_path / "out"
    with pytest.raises(SystemExit) if "--runs: " in message else contextlib.nullcontext():  # argparse exits
        assert main(["design", "--task", str(TASK), *args, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_check_runs_names_the_value():
    with pytest.raises(AgentError, match=r"runs \(--runs\) must be 1 to 100, got 101"):
        check_runs("ga", 101)
    check_runs("ppo", 1)  # one run of any designer
    for seed in (2**32, 2**32 + 5):  # from Python: "would pass the largest seed ...: at most -5 from that seed"
        with pytest.raises(InputError, match=rf"^seed: expected an integer in 0..4294967295, got {seed}$"):
            check_runs("ga", 2, seed)


def test_convergence_draws_the_dof_of_the_run_that_found_the_design(tmp_path, monkeypatch, singles):
    """The right axis of convergence.png: the DoF line of the seed named, not of the last run drawn."""
    import matplotlib.figure

    from moirs_gym.design_run import plot_convergence

    _, runs = singles
    rows = merge_results(runs, seconds=0.0).history
    drawn = []
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda fig, path: drawn.append(fig))
    for seed in (0, 1, 2):
        plot_convergence(rows, tmp_path / "c.png", "t", seed)
        dof = drawn[-1].axes[1].lines[0].get_ydata()
        assert list(dof) == [r["best_dof"] for r in runs[seed].history]
        assert f"of seed {seed}" in drawn[-1].axes[1].get_ylabel()


def test_convergence_marks_a_returned_design_heavier_than_the_searchs_best(tmp_path, monkeypatch, singles):
    """When verification returns a design other than the search's best, its level is drawn and named."""
    import matplotlib.figure

    from moirs_gym.design_run import plot_convergence

    run = singles[1][0]
    best = min(r["best_objective"] for r in run.history if r["best_objective"] is not None)
    drawn = []
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda fig, path: drawn.append(fig))
    for returned in (None, best, 2 * best):
        plot_convergence(run.history, tmp_path / "c.png", "t", returned=returned)
    levels = [[ln for ln in fig.axes[0].lines if ln.get_label().startswith("returned design")] for fig in drawn]
    assert [len(x) for x in levels] == [0, 0, 1]
    assert levels[2][0].get_ydata()[0] == 2 * best and f"({2 * best:.3f} Nm)" in levels[2][0].get_label()
    assert drawn[2].axes[0].lines[0].get_label() == "the search's best"  # one run: no "seed None" in the legend


def test_a_registered_designer_takes_runs_one_after_another_in_this_process(tmp_path, monkeypatch):
    """Before, --runs 3 of a designer registered in Python (docs/benchmark.md) was refused as "its designs are
    one run's samples (more: --samples)", which it neither is nor takes; its runs differ by seed as the GA's.
    They run here, one after another (worker processes do not know the designer), whatever --workers says."""
    from moirs_gym import design_run

    random = design_run.AGENTS["random"]
    monkeypatch.setitem(design_run.AGENTS, "mine", design_run.Agent("mine", random.run, random.options))
    out = tmp_path / "mine"
    argv = ["design", "--agent", "mine", "--task", str(TASK), "--budget", "8", "--runs", "3", "--workers", "2"]
    assert main([*argv, "--no-verify", "--out", str(out)]) in (3, 4)
    run = json.loads((out / "design.json").read_text())["run"]
    assert [r["seed"] for r in run["params"]["runs"]] == [0, 1, 2] and run["workers"] == 1
    assert run["evaluations"] == 24 and run["budget"] == 24
    singles = [run_agent("random", load_task(TASK), 8, seed) for seed in range(3)]
    assert [r["composition"] for r in run["params"]["runs"]] == [s.evaluation.composition for s in singles]


def test_run_agent_takes_a_task_file_or_a_case_name_as_every_designer_does():
    """check_result (a result of the task asked for) read task.key() of the string it was given."""
    by_name = run_agent("random", "case-I-B", 4, 0)
    assert by_name.evaluation.task == "case-I-B"
    assert (
        by_name.design
        == run_agent("random", str(TASK), 4, 0).design
        == run_agent("random", load_task(TASK), 4, 0).design
    )


@pytest.mark.parametrize(("agent", "options"), [("ga", {}), ("random", {}), ("tpe", {}), ("ppo-ga", {})])
def test_the_built_in_designers_spend_their_budget_through_their_archive(agent, options):
    """What run_agent checks of a registered designer (check_spending) holds for the built-in ones: nothing
    evaluated on the task outside an Archive, and the distinct designs evaluated are those reported."""
    from moirs_gym.agents.common import spending
    from moirs_gym.design_run import check_spending
    from moirs_gym.evaluator import tally

    task = load_task(TASK)
    with tally() as asked, spending() as spent:
        result = run_agent(agent, task, budget=24, seed=0, **options)
    archived = len(spent[task.key()])
    assert asked[task.key()] == 0 and archived == result.evaluations == 24
    check_spending(agent, result, task, 24, asked[task.key()], archived)


def test_a_designer_made_of_built_in_runs_is_checked_as_one(monkeypatch):
    """run_agent inside a registered designer opens a tally and a ledger inside the outer ones: closing them
    removed an equal one (list.remove compares by value), so the outer run stopped counting and ended in a
    ValueError traceback ("x not in list"), not the refusal of its look outside the Archive."""
    from moirs_gym import design_run
    from moirs_gym.agents.common import _SPENDING, merge_results
    from moirs_gym.evaluator import _TALLY, evaluate

    def restarts(task, *, budget, seed, workers=1, progress=None, **options):
        runs = [run_agent("random", task, budget // 2, seed + i) for i in range(2)]
        evaluate("H1-L1", task)  # a look outside its Archives, after them
        return merge_results(runs, seconds=0.0)

    monkeypatch.setitem(design_run.AGENTS, "restarts", design_run.Agent("restarts", restarts, frozenset()))
    with pytest.raises(AgentError, match="asked for 1 evaluation on 'case-I-B' outside an Archive"):
        run_agent("restarts", load_task(TASK), 4, 0)
    assert _TALLY.open == [] and _SPENDING.open == []  # none left open, counting every later evaluation


def test_registered_designers_side_by_side_in_threads_each_count_their_own(monkeypatch):
    """The tallies and ledgers were the process's: two runs in threads of one process each counted the
    other's designs too (40 distinct designs, "over its budget of 20") and were refused."""
    import threading
    from concurrent.futures import ThreadPoolExecutor

    from moirs_gym import design_run

    first, second = threading.Event(), threading.Event()  # one run inside the other's (never two evaluating)

    def mine(task, *, budget, seed, **options):
        if seed == 1:
            first.wait(60)
        result = design_run.BUILT_IN["random"].run(task, budget=budget, seed=seed, **options)
        (first if seed == 0 else second).set()
        if seed == 0:
            second.wait(60)
        return result

    monkeypatch.setitem(design_run.AGENTS, "mine", design_run.Agent("mine", mine, frozenset()))
    task = load_task(TASK)
    with ThreadPoolExecutor(2) as pool:
        runs = list(pool.map(lambda seed: run_agent("mine", task, 20, seed), (0, 1)))
    assert [r.evaluations for r in runs] == [20, 20]
