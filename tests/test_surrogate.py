"""The GA's learned screen: real GA runs for data, a real (tiny) fit, the file, the screened GA and climb."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # evaluate.py is a top-level script
sys.path.insert(0, str(ROOT / "scripts"))

from moirs_gym.agents.common import Archive  # noqa: E402
from moirs_gym.agents.ga import CHUNK, GA, neighbours  # noqa: E402
from moirs_gym.agents.ppo import run_ppo_ga  # noqa: E402
from moirs_gym.agents.surrogate import (  # noqa: E402
    POS_WEIGHT,
    Surrogate,
    SurrogateFileError,
    cell_features,
    collect_cell,
    fit,
)
from moirs_gym.data import DENSE_POLICY, DENSE_SURROGATE  # noqa: E402
from moirs_gym.design import Design, random_design  # noqa: E402
from moirs_gym.distributions import task_by_index  # noqa: E402
from moirs_gym.env import LAYOUT_VERSION, encode_design  # noqa: E402
from moirs_gym.errors import InputError  # noqa: E402
from moirs_gym.library import load_library  # noqa: E402

CELLS = [task_by_index("random-dense", "train", i) for i in range(3)]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> tuple[Surrogate, Path, list[dict]]:
    records = [collect_cell(("random-dense", "train", i, 30)) for i in range(3)]
    surrogate = fit(records, CELLS, epochs=1, hidden=16)  # with the objective head, as shipped
    path = surrogate.save(tmp_path_factory.mktemp("surrogate") / "tiny.surrogate.npz")
    return surrogate, path, records


def test_collect_records_every_design_of_the_ga_run_and_the_generator(tiny):
    _, _, records = tiny
    for i, record in enumerate(records):
        assert record["index"] == i and record["task"] == CELLS[i].name
        designs = [row[0] for row in record["evaluations"]]
        assert len(designs) == len(set(designs)) == 31  # the budget and the generating design
        assert designs[0] == CELLS[i].extra["generator"]["design"] and record["evaluations"][0][1] is True


def test_a_saved_surrogate_loads_to_the_same_scores(tiny):
    surrogate, path, _ = tiny
    designs = [random_design(np.random.default_rng(s)) for s in range(12)]
    again = Surrogate.load(path)
    assert again.meta == json.loads(json.dumps(surrogate.meta))
    np.testing.assert_allclose(again.scores(CELLS[0], designs), surrogate.scores(CELLS[0], designs), rtol=1e-6)
    np.testing.assert_allclose(again.screen(CELLS[0])(designs), surrogate.scores(CELLS[0], designs), rtol=1e-6)
    assert surrogate.meta["held_out"]["cells"] == 1 and surrogate.meta["trained_on"]["cells"] == 2


def test_bad_surrogate_files_are_refused_in_one_line(tiny, tmp_path):
    surrogate, path, _ = tiny
    with pytest.raises(SurrogateFileError, match="no such file"):
        Surrogate.load(tmp_path / "missing.surrogate.npz")
    junk = tmp_path / "junk.surrogate.npz"
    junk.write_bytes(b"not an npz")
    with pytest.raises(SurrogateFileError, match="not a moirs-gym surrogate file"):
        Surrogate.load(junk)
    other = Surrogate(surrogate.weights, {**surrogate.meta, "layout_version": LAYOUT_VERSION + 1})
    with pytest.raises(SurrogateFileError, match=f"layout version {LAYOUT_VERSION + 1}.*version {LAYOUT_VERSION}"):
        Surrogate.load(other.save(tmp_path / "other.surrogate.npz"))
    cut = {**surrogate.weights, "head.4.weight": surrogate.weights["head.4.weight"][:, :-1]}
    with pytest.raises(SurrogateFileError, match="weights do not fit its description \\(head.4.weight\\)"):
        Surrogate.load(Surrogate(cut, surrogate.meta).save(tmp_path / "cut.surrogate.npz"))
    pickled = tmp_path / "pickled.surrogate.npz"
    np.savez(pickled, meta=np.array([{"format": "x"}], dtype=object))
    with pytest.raises(SurrogateFileError, match=str(pickled)):
        Surrogate.load(pickled)


def test_a_surrogate_file_that_unpacks_to_too_much_is_refused_before_reading(tmp_path):
    """A 3 MB file holding 300 MB of zeros was read whole (700 MB of memory) before "weights do not fit";
    ten times that exhausted the machine. Its members' unpacked sizes are checked first."""
    import zipfile

    from moirs_gym.data import DENSE_SURROGATE

    bomb = tmp_path / "bomb.surrogate.npz"
    with zipfile.ZipFile(DENSE_SURROGATE) as src, zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as out:
        for info in src.infolist():
            out.writestr(info.filename, src.read(info))
        with out.open("w/bomb.npy", "w", force_zip64=True) as f:  # streamed: the test holds 1 MB at a time
            np.lib.format.write_array_header_1_0(f, {"descr": "<f4", "fortran_order": False, "shape": (300 << 18,)})
            for _ in range(300):
                f.write(bytes(1 << 20))
    assert bomb.stat().st_size < 5 << 20
    with pytest.raises(SurrogateFileError, match=r"unpacks to 31\d{7} bytes, more than a surrogate file may"):
        Surrogate.load(bomb)


def test_the_objective_head_ranks_by_feasibility_and_lightness(tiny, tmp_path):
    import torch

    surrogate, _, records = tiny
    assert surrogate.meta["objective"] is True
    assert set(surrogate.meta["held_out"]) == {"cells", "feasible_in_top_quarter", "lightest_in_top_quarter"}
    designs = [random_design(np.random.default_rng(i)) for i in range(12)]
    c = torch.from_numpy(cell_features(CELLS[0])).expand(len(designs), -1)
    d = torch.from_numpy(np.stack([encode_design(x.genes) for x in designs]))
    with torch.no_grad():
        logit, log_objective = surrogate.net()(c, d).numpy().T
    probability = 1 / (1 + np.exp(-(logit - np.log(POS_WEIGHT))))
    for w in (0.0, 2.0):
        keyed = Surrogate(surrogate.weights, surrogate.meta, objective_weight=w)
        np.testing.assert_allclose(keyed.scores(CELLS[0], designs), np.log(probability) - w * log_objective, rtol=1e-4)
    plain = fit(records, CELLS, epochs=1, hidden=16, objective=False)  # a feasibility-only file still loads
    again = Surrogate.load(plain.save(tmp_path / "plain.surrogate.npz"))
    assert again.meta["objective"] is False
    with torch.no_grad():
        np.testing.assert_allclose(again.scores(CELLS[0], designs), plain.net()(c, d).numpy(), rtol=1e-5)


def test_the_shipped_screen_in_numpy_scores_as_its_torch_network():
    import torch

    shipped = Surrogate.load(DENSE_SURROGATE)
    task = task_by_index("random-dense", "test", 3)
    designs = [random_design(np.random.default_rng(i)) for i in range(64)]
    c = torch.from_numpy(cell_features(task)).unsqueeze(0)
    d = torch.from_numpy(np.stack([encode_design(x.genes) for x in designs]))
    with torch.no_grad():
        logit, log_objective = shipped.net()(c, d).numpy().T
    expected = torch.nn.functional.logsigmoid(torch.from_numpy(logit - np.log(POS_WEIGHT))).numpy() - log_objective
    np.testing.assert_allclose(shipped.scores(task, designs), expected, rtol=1e-4, atol=1e-4)
    assert len(set(np.round(expected, 3))) > 32  # distinct scores: the check can fail


def test_screened_climb_tries_the_best_scored_neighbours_first(tiny):
    surrogate, _, _ = tiny
    task = CELLS[0]
    start = Design.parse(task.extra["generator"]["design"])
    screen = surrogate.screen(task)
    options = neighbours(start, task.conventional_only, load_library())
    expected = [options[i] for i in np.argsort(-screen(options), kind="stable")[:CHUNK]]
    with Archive(task, 1 + CHUNK) as archive:
        archive.evaluate([start])
        GA(task, archive, np.random.default_rng(0), population=10, screen=screen).hill_climb(0)
        assert archive.order[1:] == expected


def test_screened_ga_evaluates_the_best_scored_of_each_bred_set():
    task = CELLS[0]
    asked: list[int] = []

    def screen(designs):
        asked.append(len(designs))
        return np.array([-float(d.dof) for d in designs])  # prefers short arms: visible in the result

    runs = []
    for _ in range(2):
        asked.clear()
        with Archive(task, 80) as archive:
            ga = GA(task, archive, np.random.default_rng(5), population=10, screen=screen, screen_factor=3)
            ga.run()
            runs.append([d.format() for d in archive.order])
    assert runs[0] == runs[1] and len(runs[0]) == 80  # deterministic, within the budget
    assert asked.count(3) >= 20  # the children bred in threes (the climb asks about its neighbours too)
    with Archive(task, 80) as archive:
        GA(task, archive, np.random.default_rng(5), population=10).run()
        plain = [d.format() for d in archive.order]
    assert plain[:10] == runs[0][:10]  # the same first population: the screen picks children only
    n = 40
    dof = lambda xs: np.mean([x.count("-") + 1 for x in xs[10:n]])  # noqa: E731
    assert dof(runs[0]) < dof(plain)


def test_a_screen_share_picks_only_that_share_of_the_children():
    task = CELLS[0]
    asked: list[int] = []

    def screen(designs):
        asked.append(len(designs))
        return np.zeros(len(designs))

    def bred_sets(share: float) -> int:
        asked.clear()
        with Archive(task, 80) as archive:
            GA(task, archive, np.random.default_rng(5), population=10, screen=screen, screen_share=share).run()
        return asked.count(4)

    every, half, none = bred_sets(1.0), bred_sets(0.5), bred_sets(0.0)
    assert none == 0 and 0.25 * every < half < 0.75 * every  # the climb asks about more than 4 at once
    with pytest.raises(InputError, match="screen_share must be in \\[0, 1\\], got 1.5"), Archive(task, 10) as archive:
        GA(task, archive, np.random.default_rng(0), screen=screen, screen_share=1.5)


def test_policy_seeded_ga_with_the_shipped_surrogate():
    task = task_by_index("random-dense", "test", 0)
    result = run_ppo_ga(task, model=DENSE_POLICY, surrogate=DENSE_SURROGATE, budget=60, seed=1)
    assert result.evaluations == 60 and result.params["mode"] == "policy-seeded-screened-ga"
    assert result.params["screen_factor"] == 4 and result.params["surrogate"] == str(DENSE_SURROGATE)
    assert result.params["local_fraction"] == 0.2 and result.params["candidates"] == 1024  # the screened defaults
    assert 16 < result.params["distinct_candidates"] <= 1024  # its start: the top 16 of the policy's samples
    assert result.history[0]["phase"] == "ppo screened"
    # The GA's population is the start itself: its first generation adds no random design to the 16.
    first_ga = next(h for h in result.history if h["phase"] == "ga")
    assert result.params["population"] == 16 and result.params["distinct"] == 16 and first_ga["evaluations"] == 16
    again = run_ppo_ga(task, model=DENSE_POLICY, surrogate=DENSE_SURROGATE, budget=60, seed=1)
    assert again.design == result.design


def test_screened_ga_records_its_screen_and_differs_from_the_plain_ga(tmp_path):
    from moirs_gym.agents.ga import LOCAL_FRACTION, SCREENED_LOCAL_FRACTION, run_ga
    from moirs_gym.cli import main as cli_main

    task = task_by_index("random-dense", "test", 0)
    screened = run_ga(task, budget=60, population=10, seed=1, surrogate=DENSE_SURROGATE)
    assert screened.evaluations == 60 and screened.params["mode"] == "screened"
    assert screened.params["local_fraction"] == SCREENED_LOCAL_FRACTION != LOCAL_FRACTION
    assert screened.params["screen_factor"] == 4 and screened.params["surrogate"] == str(DENSE_SURROGATE)
    plain = run_ga(task, budget=60, population=10, seed=1)
    assert "mode" not in plain.params and "local_fraction" not in plain.params
    trace = lambda r: [(h["phase"], h["evaluations"], h["best_composition"]) for h in r.history]  # noqa: E731
    assert trace(plain)[0] == trace(screened)[0]  # the same random start: the screen picks children only
    assert trace(plain) != trace(screened)
    out = tmp_path / "design"
    args = ["design", "--agent", "ga", "--task", "case-I-A", "--budget", "30", "--population", "10", "--no-verify"]
    assert cli_main([*args, "--surrogate", str(DENSE_SURROGATE), "--out", str(out)]) in (3, 4)
    run = json.loads((out / "design.json").read_text())["run"]
    assert run["params"]["mode"] == "screened" and run["evaluations"] == 30


def test_design_json_names_the_shipped_surrogate_portably_and_a_users_by_its_absolute_path(tmp_path, monkeypatch):
    """The shipped file by the checkout path that finds it on any machine (not this one's folders), the same
    with --runs (whose runs get absolute paths); a user's file where it was read, not as typed."""
    import shutil

    from moirs_gym.cli import main as cli_main
    from moirs_gym.data import shipped

    monkeypatch.chdir(tmp_path)  # outside the checkout: the name resolves through the package, as installed
    shutil.copy(DENSE_SURROGATE, "mine.npz")
    args = ["design", "--agent", "ga", "--task", "case-I-A", "--budget", "20", "--population", "10", "--no-verify"]
    recorded = {}
    for name, extra in {"shipped": [], "mine": ["--surrogate", "mine.npz"]}.items():
        for runs in ("1", "2"):
            assert cli_main([*args, *extra, "--runs", runs, "--out", f"{name}{runs}"]) in (3, 4)
            recorded[name, runs] = json.loads(Path(f"{name}{runs}", "design.json").read_text())["run"]["params"]
    assert {k: p["surrogate"] for k, p in recorded.items()} == {
        ("shipped", "1"): "assets/policies/dense_v1.surrogate.npz",
        ("shipped", "2"): "assets/policies/dense_v1.surrogate.npz",
        ("mine", "1"): str(tmp_path / "mine.npz"),
        ("mine", "2"): str(tmp_path / "mine.npz"),
    }
    assert shipped(recorded["shipped", "1"]["surrogate"]) == DENSE_SURROGATE


def test_design_ga_screens_by_default_and_none_runs_the_plain_ga(tmp_path, capsys):
    from moirs_gym.agents.ga import run_ga
    from moirs_gym.cli import main as cli_main
    from moirs_gym.design_run import DESIGN_SCREEN_SHARE
    from moirs_gym.references import task_by_name

    args = ["design", "--agent", "ga", "--task", "case-I-A", "--budget", "40", "--population", "10", "--no-verify"]
    record = lambda name: json.loads((tmp_path / name / "design.json").read_text())  # noqa: E731
    task = task_by_name("case-I-A")
    assert cli_main([*args, "--out", str(tmp_path / "default")]) in (3, 4)
    assert "ga screened case-I-A" in capsys.readouterr().err  # the progress bar says so
    params = record("default")["run"]["params"]
    assert params["mode"] == "screened" and params["surrogate"] == "assets/policies/dense_v1.surrogate.npz"
    assert params["screen_share"] == DESIGN_SCREEN_SHARE < 1
    same = run_ga(task, budget=40, population=10, surrogate=DENSE_SURROGATE, screen_share=DESIGN_SCREEN_SHARE)
    assert record("default")["composition"] == same.evaluation.composition
    assert cli_main([*args, "--surrogate", "none", "--out", str(tmp_path / "plain")]) in (3, 4)
    assert "mode" not in record("plain")["run"]["params"]
    assert record("plain")["composition"] == run_ga(task, budget=40, population=10).evaluation.composition
    assert cli_main([*args, "--screen-share", "1", "--out", str(tmp_path / "all")]) in (3, 4)
    assert record("all")["run"]["params"]["screen_share"] == 1.0
    capsys.readouterr()
    assert cli_main([*args, "--surrogate", "none", "--screen-share", "0.5", "--out", str(tmp_path / "x")]) == 2
    assert "--screen-share is for --agent ga with a screen" in capsys.readouterr().err
    with pytest.raises(SystemExit) as bad:
        cli_main([*args, "--screen-share", "1.5", "--out", str(tmp_path / "x")])
    assert bad.value.code == 2 and "--screen-share" in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_a_task_the_screen_cannot_read_runs_the_plain_ga_by_default(tmp_path, capsys):
    from moirs_gym.cli import main as cli_main
    from moirs_gym.env import MAX_TSLS

    text = (ROOT / "envs" / "case_I_A.yaml").read_text()
    task = tmp_path / "five.yaml"
    task.write_text(text.replace("tsls:\n", "tsls:\n  - {position: [0.3, 0.3, 0.9]}\n", 1))  # clear of the boxes
    args = ["design", "--agent", "ga", "--task", str(task), "--budget", "20", "--population", "10", "--no-verify"]
    assert cli_main([*args, "--out", str(tmp_path / "plain")]) in (3, 4)
    err = capsys.readouterr().err
    assert "the plain GA, unscreened: the shipped screen cannot read this task" in err and f"{MAX_TSLS + 1} TSLs" in err
    assert "mode" not in json.loads((tmp_path / "plain" / "design.json").read_text())["run"]["params"]
    assert cli_main([*args, "--surrogate", str(DENSE_SURROGATE), "--out", str(tmp_path / "x")]) == 2
    assert "it cannot read this task" in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_make_surrogate_script_resumes_and_keeps_foreign_folders(tmp_path):
    import make_surrogate  # scripts/ is not a package

    out = tmp_path / "s"
    assert make_surrogate.main(["--cells", "2", "--budget", "10", "--epochs", "1", "--out", str(out)]) == 0
    journal = (out / make_surrogate.JOURNAL).read_text()
    assert len(journal.splitlines()) == 2 and Surrogate.load(out / make_surrogate.OUTPUT)
    assert make_surrogate.main(["--cells", "2", "--budget", "10", "--epochs", "1", "--out", str(out)]) == 0
    assert (out / make_surrogate.JOURNAL).read_text() == journal  # nothing collected again
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    assert make_surrogate.main(["--cells", "2", "--out", str(mine)]) == 2
    assert (mine / "notes.txt").read_text() == "keep" and len(list(mine.iterdir())) == 1


def test_evaluate_runs_the_screened_ppo_ga_as_its_own_mode(tmp_path, capsys):
    import evaluate

    out = tmp_path / "study"
    base = ["--agents", "ppo-ga", "--model", str(DENSE_POLICY), "--distribution", "random-dense", "--split", "test"]
    base += ["--n-tasks", "1", "--budget", "30", "--seeds", "0", "--out", str(out)]
    assert evaluate.main([*base, "--surrogate", str(DENSE_SURROGATE)]) == 0
    rows = json.loads((out / "results.json").read_text())["runs"]
    assert [(r["agent"], r["mode"], r["evaluations"]) for r in rows] == [("ppo-ga", "screened", 30)]
    base[1], base[-1] = "ppo", str(tmp_path / "generalist")
    assert evaluate.main([*base, "--surrogate", str(DENSE_SURROGATE)]) == 0
    generalist = json.loads((tmp_path / "generalist" / "results.json").read_text())["runs"]
    modes = sorted((r["mode"], r["evaluations"]) for r in generalist)
    assert modes == [("best-of-k-screened", 30), ("zero-shot-screened", 1)]
    plain = {**rows[0], "mode": "ppo-ga", "score": 0.0}
    table = evaluate.summarize([rows[0], plain])
    assert sorted((t["agent"], t["runs"]) for t in table) == [("ppo-ga", 1), ("ppo-ga screened", 1)]
    with_ga = ["--agents", "random,ga", *base[4:-1], str(tmp_path / "ga"), "--surrogate", str(DENSE_SURROGATE)]
    assert evaluate.main(with_ga) == 0
    ga_rows = json.loads((tmp_path / "ga" / "results.json").read_text())["runs"]
    assert sorted((r["agent"], r["mode"]) for r in ga_rows) == [("ga", "screened"), ("random", "random")]
    labels = sorted(t["agent"] for t in evaluate.summarize([{**r, "score": 0.0} for r in ga_rows]))
    assert labels == ["ga screened", "random"]
    assert evaluate.main(["--agents", "tpe", "--surrogate", str(DENSE_SURROGATE), "--out", str(tmp_path / "x")]) == 2
    assert "--surrogate is for the agents ga, ppo, ppo-ga, not tpe" in capsys.readouterr().err


def test_design_cli_refuses_a_surrogate_for_another_agent_and_a_bad_file(tmp_path, capsys):
    from moirs_gym.cli import main as cli_main

    args = ["design", "--task", "case-I-A", "--budget", "20", "--no-verify"]
    assert cli_main([*args, "--agent", "tpe", "--surrogate", str(DENSE_SURROGATE), "--out", str(tmp_path / "a")]) == 2
    assert "--surrogate is for --agent ga, ppo and ppo-ga, not tpe" in capsys.readouterr().err
    bad = tmp_path / "bad.surrogate.npz"
    bad.write_bytes(b"junk")
    ppo_ga = ["--agent", "ppo-ga", "--model", str(DENSE_POLICY), "--surrogate", str(bad), "--out", str(tmp_path / "b")]
    assert cli_main([*args, *ppo_ga]) == 2
    assert f"surrogate file {bad}: not a moirs-gym surrogate file" in capsys.readouterr().err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_screened_generalist_evaluates_the_top_ranked_of_its_samples():
    import torch

    from moirs_gym.agents.ppo import complete_designs, load_model, run_generalist, screened_designs

    task = task_by_index("random-dense", "test", 3)
    policy, surrogate = load_model(DENSE_POLICY), Surrogate.load(DENSE_SURROGATE)
    torch.manual_seed(7)
    pool = list(dict.fromkeys(complete_designs(policy, task, [()] * 64)))
    assert all(d.is_valid(task.conventional_only) for d in pool) and len(pool) > 4
    feasibility = surrogate.scores(task, pool, objective_weight=0.0)  # the generalist's ranking (GENERALIST_...)
    assert not np.allclose(feasibility, surrogate.scores(task, pool))  # the GA's, with the objective term
    expected = [pool[i] for i in np.argsort(-feasibility, kind="stable")[:4]]
    torch.manual_seed(7)
    with Archive(task, 4) as archive:
        chosen, distinct = screened_designs(policy, archive, 4, surrogate, candidates=64)
        assert chosen == expected and distinct == len(pool) and archive.order == expected
    unrefined = {"candidates": 64, "refine_width": 0, "spread_out": False}
    result = run_generalist(task, model=policy, samples=4, seed=7, surrogate=surrogate, **unrefined)
    assert result.evaluations == 4 and result.params["mode"] == "best-of-k-screened"
    assert result.design in expected and result.params["distinct_candidates"] == len(pool)
    zero = run_generalist(task, model=policy, samples=1, seed=7, surrogate=surrogate, **unrefined)
    assert zero.evaluations == 1 and zero.design == expected[0] and zero.params["mode"] == "zero-shot-screened"


def test_screened_generalist_refines_its_samples_by_default():
    import torch

    from moirs_gym.agents.ppo import GENERALIST_REFINE, GENERALIST_SPREAD, complete_designs, load_model, run_generalist
    from moirs_gym.agents.surrogate import refine, spread

    task = task_by_index("random-dense", "test", 3)
    policy, surrogate = load_model(DENSE_POLICY), Surrogate.load(DENSE_SURROGATE)
    torch.manual_seed(7)
    pool = list(dict.fromkeys(complete_designs(policy, task, [()] * 64)))
    ranked = refine(task, pool, surrogate.screen(task, objective_weight=0.0), *GENERALIST_REFINE)
    found = spread(task, ranked, 4)
    assert not set(found) <= set(pool)  # the search found designs the policy did not sample
    result = run_generalist(task, model=policy, samples=4, seed=7, surrogate=surrogate, candidates=64)
    assert result.evaluations == 4 and result.design in found
    assert (result.params["refine_width"], result.params["refine_rounds"]) == GENERALIST_REFINE
    assert result.params["spread_out"] is GENERALIST_SPREAD is True


def test_the_screened_zero_shot_picks_from_its_own_fewer_samples_and_narrower_beam():
    """Zero-shot has its own defaults (ZERO_SHOT_SCREEN), inside the 50 ms a design of the Design-v1 issue;
    best-of-K keeps its larger ones, and a setting given wins over either."""
    import torch

    from moirs_gym.agents.ppo import (
        DEFAULT_CANDIDATES,
        GENERALIST_REFINE,
        ZERO_SHOT_SCREEN,
        complete_designs,
        load_model,
        run_generalist,
    )
    from moirs_gym.agents.surrogate import refine

    task = task_by_index("random-dense", "test", 5)
    policy, surrogate = load_model(DENSE_POLICY), Surrogate.load(DENSE_SURROGATE)
    candidates, width, rounds = ZERO_SHOT_SCREEN
    assert candidates < DEFAULT_CANDIDATES and width < GENERALIST_REFINE[0]
    torch.manual_seed(7)
    pool = list(dict.fromkeys(complete_designs(policy, task, [()] * candidates)))
    top = refine(task, pool, surrogate.screen(task, objective_weight=0.0), width, rounds)[0]
    zero = run_generalist(task, model=policy, samples=1, seed=7, surrogate=surrogate)
    assert zero.design == top and zero.params["distinct_candidates"] == len(pool)
    got = [zero.params[k] for k in ("candidates", "refine_width", "refine_rounds")]
    assert tuple(got) == ZERO_SHOT_SCREEN
    best = run_generalist(task, model=policy, samples=2, seed=7, surrogate=surrogate)
    got = [best.params[k] for k in ("candidates", "refine_width", "refine_rounds")]
    assert tuple(got) == (DEFAULT_CANDIDATES, *GENERALIST_REFINE)
    wide = run_generalist(task, model=policy, samples=1, seed=7, surrogate=surrogate, refine_width=32)
    assert (wide.params["candidates"], wide.params["refine_width"]) == (candidates, 32)


def test_spread_skips_designs_one_gene_from_a_picked_one():
    from moirs_gym.agents.surrogate import spread

    task = CELLS[0]
    a, b = (Design.parse(t) for t in ("H1-H2(90)-L3(S1)", "H2(45)-H1-L1-L3(C2)"))
    near_a = neighbours(a, task.conventional_only)[:2]
    ranked = [a, *near_a, b]
    assert spread(task, ranked, 2) == [a, b]
    assert spread(task, ranked, 3) == [a, b, near_a[0]]  # too few far apart: the skipped fill up, in order
    assert spread(task, ranked, 1) == [a] and spread(task, ranked, 9) == [a, b, *near_a]


def test_refine_climbs_the_score_over_neighbours_without_evaluating():
    from moirs_gym.agents.surrogate import refine

    task = CELLS[0]
    pool = list(dict.fromkeys(random_design(np.random.default_rng(s)) for s in range(8)))
    short = lambda ds: np.array([-float(d.dof) for d in ds])  # noqa: E731 (prefers short arms)
    assert refine(task, pool, short, 4, 0) == sorted(pool, key=lambda d: d.dof)  # rounds 0: a stable ranking
    found = refine(task, pool, short, 4, 2)
    dof_min = load_library().rules.dof_min
    assert set(pool) < set(found) and all(d.is_valid() for d in found)
    assert found[0].dof == max(min(d.dof for d in pool) - 2, dof_min)  # two rounds: two modules shorter at most
    surrogate = Surrogate.load(DENSE_SURROGATE)
    score = surrogate.screen(task, objective_weight=0.0)
    best = refine(task, pool, score, 8, 1)
    top = score(best[:1])[0]  # scores of one batch and of another agree to float32 rounding
    assert top > score(pool).max() and np.isclose(top, score(best).max(), rtol=1e-5)


def test_refine_ranks_ties_the_same_whatever_the_str_hash_seed():
    """The beam keeps its ``width`` best: among designs of one score the same ones under any
    PYTHONHASHSEED (a set's order would pick them by their hashes: another ranking per process)."""
    import os
    import subprocess

    code = (
        "import numpy as np; from moirs_gym.agents.surrogate import refine; "
        "from moirs_gym.design import random_design; from moirs_gym.distributions import task_by_index; "
        "pool = list(dict.fromkeys(random_design(np.random.default_rng(s)) for s in range(8))); "
        "short = lambda ds: np.array([-float(d.dof) for d in ds]); "  # ties: every design of a DoF
        "print(' '.join(map(str, refine(task_by_index('random-dense', 'train', 0), pool, short, 4, 2))))"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1"}
    run = [sys.executable, "-c", code]
    ranked = [
        subprocess.run(run, env={**env, "PYTHONHASHSEED": seed}, capture_output=True, text=True, check=True).stdout
        for seed in ("1", "2")
    ]
    assert ranked[0] and ranked[0] == ranked[1]


def test_design_cli_sets_the_generalists_beam_rounds(tmp_path, capsys):
    from moirs_gym.cli import main as cli_main

    args = ["design", "--agent", "ppo", "--model", str(DENSE_POLICY), "--task", "case-I-A", "--samples", "2"]
    args += ["--no-verify"]
    assert cli_main([*args, "--refine-rounds", "1", "--out", str(tmp_path / "a")]) == 2  # no --surrogate
    assert "--refine-rounds is for --agent ppo with --surrogate" in capsys.readouterr().err
    screened = [*args, "--surrogate", str(DENSE_SURROGATE)]
    assert cli_main([*screened, "--refine-rounds", "0", "--out", str(tmp_path / "b")]) in (3, 4)
    run = json.loads((tmp_path / "b" / "design.json").read_text())["run"]
    assert run["params"]["refine_rounds"] == 0 and run["evaluations"] == 2
    assert cli_main([*screened, "--out", str(tmp_path / "c")]) in (3, 4)
    from moirs_gym.agents.ppo import GENERALIST_REFINE

    params = json.loads((tmp_path / "c" / "design.json").read_text())["run"]["params"]
    assert params["refine_rounds"] == GENERALIST_REFINE[1] > 0
