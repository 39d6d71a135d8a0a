"""The Python API checks its arguments as the CLI checks its flags: an error naming the argument, never a
silently converted value or a traceback from deep inside (found by a walk-through as a library user)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import moirs_gym  # registers the envs
from moirs_gym.agents.common import Archive, result_from
from moirs_gym.agents.ga import run_ga
from moirs_gym.design import Design, DesignError, Gene
from moirs_gym.errors import InputError
from moirs_gym.evaluator import evaluate
from moirs_gym.task import TaskError, load_task, task_from_dict

IA_BEST = "H3(S1)-H2(30)-H3(45,S2)"  # a feasible I-A arm (docs/results.md)


@pytest.mark.parametrize(
    ("design", "task", "seed", "error", "text"),
    [
        (None, "case-I-A", 0, DesignError, "expected a Design, a composition string or a Chain, got None"),
        (IA_BEST, 3, 0, TaskError, "task: expected a Task, a task file or a case name, got 3"),
        (IA_BEST, "case-I-A", -1, InputError, "seed: expected an integer in 0..4294967295, got -1"),
        (IA_BEST, "case-I-A", "0", InputError, "got '0'"),
        (IA_BEST, "case-I-A", 1.5, InputError, "got 1.5"),
        (IA_BEST, "case-I-A", 2**40, InputError, "got 1099511627776"),
        # Designs the library cannot build: their figures would describe no arm.
        (Design((Gene("H", 1), Gene("H", 4, 7, "S2"), Gene("L", 1))), "case-I-A", 0, DesignError, "twist 7 deg"),
        (Design(tuple(Gene("H", 1) for _ in range(7))), "case-I-A", 0, DesignError, "more than 3 modules"),
    ],
)
def test_evaluate_refuses_bad_arguments_naming_them(design, task, seed, error, text):
    with pytest.raises(error, match=None) as e:
        evaluate(design, task, seed)
    assert text in str(e.value), str(e.value)


def test_evaluate_takes_a_case_name_and_a_numpy_seed_as_it_takes_a_task():
    by_name = evaluate(IA_BEST, "case-I-A", np.int64(0))
    by_task = evaluate(Design.parse(IA_BEST), load_task("case-I-A"), 0)
    assert by_name is by_task and by_name.feasible  # one cache entry: the same (design, task, seed)


def test_genes_and_designs_check_their_types():
    for args, text in [
        (("H", "4"), "unit: expected an integer, got '4'"),
        (("H", 4, 45.0), "twist: expected an integer (degrees), got 45.0"),
        ((1, 4), "variant: expected a string, got 1"),
        (("H", 4, 0, 3), "link: expected a link name or None, got 3"),
    ]:
        with pytest.raises(DesignError, match="rule: gene") as e:
            Gene(*args)
        assert text in str(e.value)
    gene = Gene("H", np.int64(4), np.int32(45), "S2")  # numpy integers become ints
    assert type(gene.unit) is int and gene.format() == "H4(45,S2)" and gene == Gene("H", 4, 45, "S2")
    assert Design([Gene("H", 1), Gene("L", 2)]).genes == (Gene("H", 1), Gene("L", 2))  # a list is kept as a tuple
    with pytest.raises(DesignError, match="expected Gene objects, got 'L2'"):
        Design((Gene("H", 1), "L2"))
    vector = Design.parse("H1-H4(-45,S2)-L3(S1)").to_vector()
    assert Design.from_vector(np.asarray(vector, dtype=float)).format() == "H1-H4(-45,S2)-L3(S1)"
    broken = [float(x) for x in vector]
    broken[7] = -45.7  # the second module's twist
    with pytest.raises(DesignError, match="expected whole numbers, got -45.7"):
        Design.from_vector(broken)
    # NaN, inf and text were int()'s ValueError or OverflowError; 7 DoF read as a vector of the wrong length
    for bad, text in (
        ([float("nan")], "expected whole numbers, got nan"),
        ([2, float("inf"), *[0] * 7], "expected whole numbers, got inf"),
        ("abc", "expected a sequence of whole numbers, got 'abc'"),
        ([7] + [0] * 28, "n = 7 DoF; a design has 2..6"),
        ([3, 0, 1, 0, 0], "n = 3 needs 13 numbers (n, then 4 per gene), got 5"),
    ):
        with pytest.raises(DesignError, match=re.escape(text)):
            Design.from_vector(bad)


@pytest.mark.parametrize(
    ("options", "text"),
    [
        ({"seed": -1}, "seed: expected an integer"),
        ({"seed": None}, "seed: expected an integer"),
        ({"budget": 2.5}, "budget: expected an integer in 1..1000000, got 2.5"),
        ({"workers": 0}, "workers: expected an integer in 1..256, got 0"),
        ({"generations": 0}, "generations: expected an integer >= 1, got 0"),
        ({"mutation_rate": 5}, "mutation_rate: expected a probability in [0, 1], got 5"),
        ({"crossover_rate": -0.1}, "crossover_rate: expected a probability in [0, 1], got -0.1"),
    ],
)
def test_a_designer_refuses_bad_arguments_naming_them(options, text):
    with pytest.raises(InputError) as e:
        run_ga("case-I-A", **{"budget": 30, **options})
    assert text in str(e.value), str(e.value)


def test_a_designer_takes_a_case_name_and_the_archive_compositions():
    by_name, by_task = run_ga("case-I-A", budget=30, seed=1), run_ga(load_task("case-I-A"), budget=30, seed=1)
    assert by_name.design == by_task.design and by_name.evaluations == by_task.evaluations
    with Archive(load_task("case-I-A"), budget=3) as archive:
        with pytest.raises(InputError, match="result_from: the archive holds no evaluation"):
            result_from("mine", archive, [], 0, {})
        with pytest.raises(InputError, match="expected a sequence of designs, got one"):
            archive.evaluate(IA_BEST)
        (e,) = archive.evaluate([IA_BEST])
        assert e.composition == IA_BEST and archive.used == 1
        assert archive.evaluate([Design.parse(IA_BEST)]) == [e] and archive.used == 1  # the same design
    with pytest.raises(InputError, match="eval_seed: expected an integer"):
        Archive(load_task("case-I-A"), budget=3, eval_seed=-2)


def test_the_env_steps_integers_only_and_refuses_unknown_reset_options():
    env = gym.make("moirs/CaseIA-v0", render_size=np.array([64, 48])).unwrapped
    assert env.render_size == (64, 48)
    for action in ("3", 3.9, True):  # outside the action space: the episode ends with the penalty
        env.reset(seed=0)
        _, reward, terminated, _, info = env.step(action)
        assert terminated and reward == -3.0 and info["invalid_action"], action
    for action in (np.array([3]), np.array(3), np.int64(3), 3):  # what a policy's predict gives
        env.reset(seed=0)
        _, reward, terminated, _, _ = env.step(action)
        assert not terminated and reward == 0.0 and env.unwrapped.genes[0].format() == "H1", action
    with pytest.raises(ValueError, match="reset options take only 'task', got 'tsk'"):
        env.reset(options={"tsk": "case-I-B"})
    env.close()


def test_a_task_built_in_python_takes_numpy_numbers():
    task = task_from_dict(
        {
            "name": "np",
            "tsls": [{"position": np.array([0.3, 0.0, 0.5])}, {"position": [np.float32(0.25), np.int64(0), 0.4]}],
        }
    )
    assert task.tsls[0].position == (0.3, 0.0, 0.5) and task.tsls[1].position[1] == 0.0


def test_a_pool_and_verify_refuse_counts_that_are_not_whole_numbers_in_range():
    """0, -1 and 1.5 workers became 1 without a word; verify ran a budget of 2.5 checks."""
    from moirs_gym.evaluator import EvaluatorPool
    from moirs_gym.planning import verify

    for workers in (0, -1, 1.5, "x"):
        with pytest.raises(InputError, match=f"workers: expected an integer in 1..256, got {workers!r}"):
            EvaluatorPool(workers)
    for options, text in (({"planning_checks": 2.5}, "planning_checks: expected an integer >= 1, got 2.5"),
                          ({"simplify_checks": -1}, "simplify_checks: expected an integer >= 0, got -1")):  # fmt: skip
        with pytest.raises(InputError, match=re.escape(text)):
            verify(IA_BEST, "case-I-A", **options)
    from moirs_gym.limits import check_count

    assert check_count(2e4, "planning_checks") == 20000  # a float without a fraction is a count


def test_a_pool_at_a_scripts_top_level_names_the_main_guard(tmp_path):
    """Spawned workers import the main script again; without the guard they exit, not "killed for memory"."""
    script = tmp_path / "unguarded.py"
    script.write_text(
        "from moirs_gym.design import Design\nfrom moirs_gym.evaluator import EvaluatorPool\n"
        f"with EvaluatorPool(2) as pool:\n    pool.map([Design.parse({IA_BEST!r})] * 2, 'case-I-A')\n"
    )
    run = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    # The error's line; on a busy machine multiprocessing's resource tracker may warn after it.
    last = next((line for line in reversed(run.stderr.splitlines()) if "WorkerDied" in line), run.stderr[-2000:])
    assert run.returncode == 1 and "WorkerDied" in last and "if __name__ == '__main__':" in last, last


def test_verify_refuses_an_evaluation_of_another_design_or_task():
    from moirs_gym.planning import verify

    other = evaluate(IA_BEST, "case-I-B")
    with pytest.raises(InputError, match="evaluation: of H3\\(S1\\)-H2\\(30\\)-H3\\(45,S2\\) on 'case-I-B'"):
        verify(IA_BEST, "case-I-A", evaluation=other)


def test_shipped_files_named_by_their_checkout_path_are_found_from_any_folder(tmp_path, monkeypatch):
    """The docs' commands name shipped files as in the checkout; an installed user runs them elsewhere."""
    from moirs_gym import data
    from moirs_gym.cli import main as cli_main

    monkeypatch.chdir(tmp_path)
    assert data.shipped("assets/policies/ppo_design_v1.policy.zip") == data.SHIPPED_POLICY
    assert data.shipped("agents/configs/ppo.yaml") == data.PPO_CONFIG
    assert load_task("envs/case_I_A.yaml") == load_task("case-I-A")
    assert data.shipped("assets/nothing.zip") == Path("assets/nothing.zip")  # not shipped: as given
    (tmp_path / "envs").mkdir()
    (tmp_path / "envs" / "case_I_A.yaml").write_text("")
    assert data.shipped("envs/case_I_A.yaml") == Path("envs/case_I_A.yaml")  # the user's own file wins
    argv = ["design", "--agent", "ppo", "--model", "assets/policies/ppo_design_v1.policy.zip", "--samples", "1"]
    assert cli_main([*argv, "--task", "case-I-A", "--no-verify", "--out", str(tmp_path / "d")]) in (0, 3, 4)


def test_the_commands_say_their_version(capsys):
    from moirs_gym.cli import main as cli_main
    from moirs_gym.tools import evaluate as evaluate_script

    for main, name in ((cli_main, "moirs-gym"), (evaluate_script.main, evaluate_script.PROG)):
        with pytest.raises(SystemExit) as e:
            main(["--version"])
        assert e.value.code == 0 and capsys.readouterr().out.strip() == f"{name} {moirs_gym.__version__}"


def test_a_test_cell_reaches_designers_without_its_generating_arm():
    """The generator's arm solves a cell by construction (read from the task, it scored 0.656 on the
    v1 test split in one evaluation each): the env and evaluate.py serve test cells without it."""
    from moirs_gym.distributions import task_by_index
    from moirs_gym.tools import evaluate as evaluate_script

    full = task_by_index("random-dense", "test", 3)
    assert "design" in full.extra["generator"]  # kept in the suite, for analysis
    env = gym.make("moirs/Design-v1", split="test").unwrapped
    env.reset(seed=0)
    served = env.task
    assert "design" not in served.extra["generator"] and "q" not in served.extra["generator"]
    assert served.extra["generator"]["distribution"] == "random-dense"
    env.close()
    job_task = evaluate_script.load_job_task(("dist", "random-dense", "test", "3"))
    assert "design" not in job_task.extra["generator"] and job_task.key() == full.key()  # the same cell, scored
    train = evaluate_script.load_job_task(("dist", "random-dense", "train", "3"))
    assert "design" in train.extra["generator"]  # the training pool's arms are for learning from


def test_the_cli_takes_a_benchmark_task_by_name_and_the_env_checks_num_tasks_at_once(capsys):
    from moirs_gym.cli import main as cli_main

    assert cli_main(["evaluate", IA_BEST, "--task", "random-dense/test/0", "--json"]) in (0, 1)
    assert '"task": "random-dense/test/0"' in capsys.readouterr().out
    assert cli_main(["evaluate", IA_BEST, "--task", "random-dense/test/x"]) == 2  # not a name: a missing file
    assert "error: --task: no such task file: 'random-dense/test/x'" in capsys.readouterr().err  # the flag named
    assert cli_main(["evaluate", IA_BEST, "--task", "random-dense/test/99999"]) == 2  # a name, but no such task
    assert "error: --task: 'random-dense/test/99999': index 99999 outside" in capsys.readouterr().err
    assert cli_main(["evaluate", IA_BEST, "--task", "random-sparse/test/1"]) == 2  # no such family
    assert "error: --task: 'random-sparse/test/1': no task family 'random-sparse'" in capsys.readouterr().err
    assert cli_main(["evaluate", IA_BEST, "--task", "case-i-a"]) == 2  # names are exact; the right one is named
    assert "error: --task: no such task file: 'case-i-a'; did you mean case-I-A?" in capsys.readouterr().err
    with pytest.raises(ValueError, match="num_tasks must be at most the test split's"):
        gym.make("moirs/Design-v1", split="test", num_tasks=10**5)
    # Design-v1's test tasks past the suite's 200 have no reference: their episodes ended without a score.
    with pytest.raises(ValueError, match=r"num_tasks 201: random-dense/test holds 200 tasks, each with a reference"):
        gym.make("moirs/Design-v1", split="test", num_tasks=201)
    env = gym.make("moirs/Design-v1", split="test", num_tasks=200)
    env.close()


def test_a_twisted_arm_on_a_conventional_only_task_is_evaluated_not_refused():
    """The library's rules make a Design buildable; conventional_only is the designers' to respect
    (the fixed arms are evaluated on case III, and evaluate.py scores a twisted one infeasible)."""
    from moirs_gym.agents.fixed import run_fixed

    twisted = Design.parse("H1-H4(-45,S2)-H3(45,C2)")
    assert load_task("case-III").conventional_only
    assert evaluate(twisted, "case-III").composition == twisted.format()
    assert run_fixed("case-III", [twisted]).design == twisted
    with pytest.raises(DesignError, match="rule: conventional"):
        evaluate("H1-H4(-45,S2)-H3(45,C2)", "case-III")  # the notation, parsed for the task, as before
