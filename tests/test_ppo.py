"""The PPO designer: real (tiny) MaskablePPO trainings, resume, the generalist and the per-task search."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # train.py and evaluate.py are top-level scripts

import train  # noqa: E402
from moirs_gym.agents.common import fitness  # noqa: E402
from moirs_gym.agents.ppo import (  # noqa: E402
    ArchiveEnv,
    learning_rate,
    load_config,
    load_model,
    new_model,
    run_generalist,
    run_ppo_ga,
    run_search,
    sample_designs,
    save_model,
)
from moirs_gym.cli import main as cli_main  # noqa: E402
from moirs_gym.design import Design  # noqa: E402
from moirs_gym.design_run import EXIT_NO_DESIGN, EXIT_NOT_VERIFIED  # noqa: E402
from moirs_gym.env import ACTION_GENES, STOP  # noqa: E402
from moirs_gym.task import load_task  # noqa: E402

POLICY = ROOT / "assets" / "policies" / "ppo_design_v1.policy.zip"
CASE_I_A = load_task(ROOT / "envs" / "case_I_A.yaml")


def tiny_config(tmp_path: Path, eval_tasks: int = 1, freq: int = 64) -> Path:
    """The shipped config with rollouts, evaluations and checkpoints shrunk to a few hundred steps."""
    cfg = load_config()
    cfg["ppo"].update(n_steps=32, batch_size=16, n_epochs=2)
    cfg["env"] = {"num_tasks": 4} if eval_tasks > 1 else {}
    cfg["eval"] = {"split": "test", "n_tasks": eval_tasks, "freq": freq}
    cfg["checkpoint"] = {"freq": freq}
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def params(model) -> np.ndarray:
    return np.concatenate([p.detach().cpu().numpy().ravel() for p in model.policy.parameters()])


def test_tiny_training_learns_saves_reloads_designs_and_resumes(tmp_path, capsys):
    out = tmp_path / "run"
    config = tiny_config(tmp_path)
    args = ["--env", "moirs/CaseIA-v0", "--seed", "3", "--n-envs", "1", "--out", str(out), "--config", str(config)]
    assert train.main([*args, "--timesteps", "128"]) == 0
    for name in ("model.policy.zip", "config.yaml", "eval.csv", "learning_curve.png"):
        assert (out / name).is_file(), name
    assert (out / "checkpoints" / "ppo_64_steps.policy.zip").is_file()
    assert (out / "checkpoints" / "ppo_128_steps.policy.zip").is_file()
    record = yaml.safe_load((out / "config.yaml").read_text())
    assert record["config"]["ppo"]["n_steps"] == 32 and record["args"]["seed"] == 3
    assert {"torch", "stable_baselines3", "sb3_contrib", "gymnasium"} <= set(record["versions"])
    assert any(p.name.startswith("events.out.tfevents") for p in (out / "tb").rglob("*"))

    model = load_model(out / "model.policy.zip")
    assert model.num_timesteps == 128
    # The same seed builds the same initial network: training must have moved it.
    from moirs_gym.env import DesignEnv

    fresh = new_model(DesignEnv(task="case-I-A"), load_config(config), seed=3)
    assert params(fresh).shape == params(model).shape
    assert not np.allclose(params(fresh), params(model))
    # A checkpoint holds the model after its steps were trained on: PPO's updates of all 64 steps (it held
    # the model from before the last rollout's update, which a run resumed from it then never made).
    ppo_cfg = load_config(config)["ppo"]
    first = load_model(out / "checkpoints" / "ppo_64_steps.policy.zip", training=True)
    assert first._n_updates == 64 // ppo_cfg["n_steps"] * ppo_cfg["n_epochs"]
    with open(out / "eval.csv") as f:  # each evaluated step once, the final one included
        assert [int(r["timesteps"]) for r in csv.DictReader(f)] == [64, 128]

    result = run_generalist(CASE_I_A, model=model, samples=1)
    assert result.evaluations == 1 and result.agent == "ppo" and result.params["mode"] == "zero-shot"
    assert result.design.is_valid() and result.evaluation.composition == result.design.format()
    # The final policy file is what `moirs-gym design --model` takes: the same zero-shot design.
    argv = ["design", "--agent", "ppo", "--model", str(out / "model.policy.zip"), "--samples", "1", "--no-verify"]
    task = str(ROOT / "envs" / "case_I_A.yaml")
    assert cli_main([*argv, "--task", task, "--out", str(tmp_path / "d")]) in (EXIT_NOT_VERIFIED, EXIT_NO_DESIGN)
    assert json.loads((tmp_path / "d" / "design.json").read_text())["composition"] == result.design.format()

    # Resume from the first checkpoint: the step count continues (no reset) up to the new total.
    ckpt = out / "checkpoints" / "ppo_64_steps.policy.zip"
    resumed = tmp_path / "resumed"
    rargs = [a if a != str(out) else str(resumed) for a in args]
    assert train.main([*rargs, "--timesteps", "192", "--resume", str(ckpt)]) == 0
    again = load_model(resumed / "model.policy.zip", training=True)
    assert again.num_timesteps == 192 and again._n_updates > load_model(ckpt, training=True)._n_updates
    assert yaml.safe_load((resumed / "config.yaml").read_text())["started_at_timesteps"] == 64
    assert (resumed / "checkpoints" / "ppo_128_steps.policy.zip").is_file()
    assert not (resumed / "checkpoints" / "ppo_64_steps.policy.zip").exists()  # counting went on from 64
    assert again.lr_schedule(0.5) == pytest.approx(0.5 * load_config()["ppo"]["learning_rate"]["initial"])

    # Checkpoint choice on validation tasks (training-split tasks beyond any pool), never the test split.
    sys.path.insert(0, str(ROOT / "scripts"))
    import select_checkpoint

    scores = tmp_path / "validation.csv"
    choose = [str(resumed), "--tasks", "2", "--from-step", "100", "--out", str(scores)]
    capsys.readouterr()
    assert select_checkpoint.main(choose) == 2  # a case-study run has no validation family of its own
    assert "trained on moirs/CaseIA-v0 (case-I-A), not on a task family" in capsys.readouterr().err
    assert select_checkpoint.main([*choose, "--distribution", "random-clutter"]) == 0
    assert not (resumed / "validation.csv").exists()  # the run folder is train.py's: left alone
    with open(scores) as f:
        rows = list(csv.DictReader(f))
    assert [int(r["steps"]) for r in rows] == [128, 192]
    assert all(0.0 <= float(r["success_rate"]) <= 1.0 for r in rows)


def test_the_held_out_episodes_get_the_configs_reward_weights(tmp_path):
    """A config's ``env: {reward: ...}`` reaches the held-out episodes' env as the training envs' (gym.make's
    keywords), so eval/mean_reward is the reward PPO maximises: every term weighted 0 here, so every reward 0."""
    config = tiny_config(tmp_path)
    cfg = yaml.safe_load(config.read_text())
    zero = {k: 0.0 for k in ("reach", "position_error", "collision", "torque", "objective", "success")}
    config.write_text(yaml.safe_dump({**cfg, "env": {"reward": zero}}))
    out = tmp_path / "run"
    argv = ["--env", "moirs/CaseIA-v0", "--n-envs", "1", "--timesteps", "64", "--config", str(config)]
    assert train.main([*argv, "--out", str(out)]) == 0
    rewards = [float(row["mean_reward"]) for row in csv.DictReader((out / "eval.csv").open())]
    assert rewards and all(r == 0.0 for r in rewards), rewards
    assert yaml.safe_load((out / "config.yaml").read_text())["config"]["env"]["reward"] == zero


@pytest.mark.parametrize(("policy", "family"), [("ppo_design_v1", "random-clutter"), ("ppo_dense_v1", "random-dense")])
def test_checkpoints_are_chosen_on_the_family_the_run_trained_on(policy, family, tmp_path, capsys):
    """A Design-v1 run was chosen on random-clutter cells, another benchmark, without a word."""
    sys.path.insert(0, str(ROOT / "scripts"))
    import select_checkpoint

    run = tmp_path / "run"
    run.mkdir()
    (run / "model.policy.zip").write_bytes((ROOT / "assets" / "policies" / f"{policy}.policy.zip").read_bytes())
    assert select_checkpoint.main([str(run), "--tasks", "1"]) == 0
    assert f"validation tasks: {family}/train/1000000..1000000\n" in capsys.readouterr().out


def test_train_bad_arguments_exit_2(tmp_path, capsys):
    assert train.main(["--env", "moirs/Nope-v0", "--timesteps", "10", "--out", str(tmp_path / "x")]) == 2
    assert train.main(["--timesteps", "10", "--out", str(tmp_path / "x"), "--resume", "missing.zip"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 2 and all(line.startswith("train.py: error:") for line in lines)
    with pytest.raises(SystemExit) as exit_:  # a value out of range is argparse's error
        train.main(["--timesteps", "0", "--out", str(tmp_path / "x")])
    assert exit_.value.code == 2 and "--timesteps: expected an integer in 1..1000000000" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_generalist_best_of_k_is_seeded_and_keeps_the_best():
    model = load_model(POLICY)
    a = run_generalist(CASE_I_A, model=model, samples=6, seed=1)
    b = run_generalist(CASE_I_A, model=model, samples=6, seed=1)
    assert a.design == b.design and a.evaluations == b.evaluations
    expected = {"mode": "best-of-k", "samples": 6, "distinct": a.evaluations, "temperature": 1.0, "eval_seed": 0}
    assert 1 <= a.evaluations <= 6 and a.params == expected
    # The result is the best episode by the GA's fitness (feasible first, then the least objective).
    assert fitness(a.evaluation) == min(row["best_fitness"] for row in a.history)
    assert a.evaluation.composition == a.history[-1]["best_composition"]
    zero = run_generalist(CASE_I_A, model=model, samples=1, seed=0)
    assert zero.design == run_generalist(CASE_I_A, model=model, samples=1, seed=9).design  # deterministic


def test_search_spends_exactly_its_budget_and_returns_its_best(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a search writes nothing (no TensorBoard logs) where it runs
    result = run_search(CASE_I_A, budget=12, seed=0)
    assert result.evaluations == 12 and result.budget == 12 and result.params["mode"] == "search"
    assert result.agent == "ppo-search"  # as the CLI and evaluate.py name it (it said "ppo")
    assert len({row["best_composition"] for row in result.history}) >= 1
    assert result.history[-1]["evaluations"] == 12
    warm = run_search(CASE_I_A, budget=5, seed=0, model=POLICY)
    assert warm.evaluations == 5 and warm.params["model"] == str(POLICY)
    assert list(tmp_path.iterdir()) == []


def test_search_leaves_no_logger_folder_in_the_temporary_folder(tmp_path, monkeypatch):
    """Before, each ppo-search run left an empty SB3-<date-time> folder in $TMPDIR (stable-baselines3's
    default logger, made by learn()), one per run of a study, which README's list of what is written
    outside --out does not have."""
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # = $TMPDIR=tmp_path for this process
    run_search(CASE_I_A, budget=3, seed=0)
    run_search(CASE_I_A, budget=3, seed=0, model=POLICY)
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("SB3-")) == []


def test_train_main_takes_a_path_and_names_an_item_that_is_not_a_string(tmp_path, capsys):
    """Before, train.main([..., "--timesteps", 64]) failed in argparse with a bare TypeError traceback."""
    with pytest.raises(SystemExit) as stop:
        train.main(["--env", "moirs/CaseIA-v0", "--timesteps", 64, "--out", tmp_path / "run"])
    assert stop.value.code == 2
    assert "item 4 of the argument list is 64 (int), not a string: give '64'" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_learning_rate_is_constant_or_a_linear_decay_and_bad_values_name_the_field():
    assert learning_rate(3e-4) == 3e-4
    decay = learning_rate({"initial": 5e-4, "final": 1e-4})
    assert decay(1.0) == pytest.approx(5e-4) and decay(0.5) == pytest.approx(3e-4) and decay(0.0) == pytest.approx(1e-4)
    for bad in ({"initial": 1e-3}, {"start": 1, "final": 0}, -1.0, "fast", True):
        with pytest.raises(ValueError, match="ppo.learning_rate"):
            learning_rate(bad)


def test_the_shipped_config_trains_on_sb3s_current_schedule_api_without_deprecations():
    import warnings

    import gymnasium as gym
    from stable_baselines3.common.utils import LinearSchedule
    from stable_baselines3.common.vec_env import DummyVecEnv

    cfg = load_config()
    cfg["ppo"].update(n_steps=16, batch_size=16, n_epochs=1)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = new_model(DummyVecEnv([lambda: gym.make("moirs/CaseIA-v0")]), cfg, seed=0)
        model.learn(32)
    assert isinstance(model.learning_rate, LinearSchedule)  # the config's {initial, final} decay
    assert [str(w.message) for w in caught if "deprecated" in str(w.message).lower()] == []


def _play(env: ArchiveEnv, design: Design) -> None:
    env.reset()
    done = False
    for gene in design.genes:
        _, _, done, _, _ = env.step(ACTION_GENES.index(gene))
    if not done:
        env.step(STOP)


def test_archive_env_counts_unique_designs_and_refuses_past_the_budget():
    from moirs_gym.agents.common import Archive

    a, b = Design.parse("H1-L1"), Design.parse("H2-L2")
    with Archive(CASE_I_A, budget=1) as archive:
        env = ArchiveEnv(archive)
        _play(env, a)
        _play(env, a)  # a repeat is a look-up: no budget spent
        assert archive.used == 1 and archive.order == [a]
        with pytest.raises(RuntimeError, match="budget"):
            _play(env, b)


def _episode_reward(env: ArchiveEnv, design: Design) -> tuple[float, dict]:
    env.reset()
    total, done, info = 0.0, False, {}
    for action in [*(ACTION_GENES.index(g) for g in design.genes), STOP]:
        _, reward, done, _, info = env.step(action)
        total += reward
        if done:
            break
    return total, info


def test_light_arm_bonus_rewards_lower_objectives_of_feasible_designs_only():
    from moirs_gym.agents.common import Archive
    from moirs_gym.env import TAU_NOMINAL_MAX_SUM

    feasible, infeasible = Design.parse("H3(S1)-H2(30)-H3(45,S2)"), Design.parse("H1-L1")
    with Archive(CASE_I_A, budget=2) as archive:
        plain, boosted = ArchiveEnv(archive), ArchiveEnv(archive, objective_weight=2.0)
        base, _ = _episode_reward(plain, feasible)
        bonus, info = _episode_reward(boosted, feasible)
        e = archive.evaluations[feasible]
        assert e.feasible
        assert bonus - base == pytest.approx(2.0 * np.log(TAU_NOMINAL_MAX_SUM / e.objective))
        assert sum(info["reward_terms"].values()) == pytest.approx(bonus)
        assert info["reward_terms"]["light_arm"] == pytest.approx(bonus - base)
        assert _episode_reward(boosted, infeasible)[0] == pytest.approx(_episode_reward(plain, infeasible)[0])


def test_design_cli_ppo_generalist_writes_the_design_files(tmp_path):
    out = tmp_path / "d"
    argv = ["design", "--agent", "ppo", "--model", str(POLICY), "--task", str(ROOT / "envs" / "case_II_A.yaml")]
    assert cli_main([*argv, "--samples", "4", "--no-verify", "--out", str(out)]) in (EXIT_NOT_VERIFIED, EXIT_NO_DESIGN)
    for name in ("design.json", "history.csv", "convergence.png", "render.png", "robot/package.xml"):
        assert (out / name).is_file(), name
    run = json.loads((out / "design.json").read_text())["run"]
    assert run["agent"] == "ppo" and run["params"]["samples"] == 4 and 1 <= run["evaluations"] <= 4


def test_design_cli_ppo_bad_options_exit_2(tmp_path, capsys):
    task = str(ROOT / "envs" / "case_I_A.yaml")
    assert cli_main(["design", "--agent", "ppo", "--task", task, "--samples", "2", "--out", str(tmp_path / "a")]) == 2
    assert cli_main(["design", "--agent", "ga", "--task", task, "--samples", "2", "--out", str(tmp_path / "b")]) == 2
    ppo = ["design", "--agent", "ppo", "--model", str(POLICY), "--task", task, "--out", str(tmp_path / "c")]
    assert cli_main([*ppo, "--samples", "4", "--budget", "9"]) == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if line.startswith("moirs-gym: error:")]
    assert len(errors) == 3 and "not both" in errors[2] and "ppo-search" in errors[0] and "ppo-ga" in errors[0]
    with pytest.raises(SystemExit):  # argparse's range check
        cli_main([*ppo, "--samples", "0"])
    assert not any(tmp_path.iterdir())


@pytest.mark.slow
def test_training_on_the_distribution_with_subprocesses(tmp_path):
    """A few thousand steps on moirs/Design-v0 with 2 subprocess envs and held-out evaluation."""
    out = tmp_path / "dist"
    config = tiny_config(tmp_path, eval_tasks=3, freq=1024)
    argv = ["--env", "moirs/Design-v0", "--timesteps", "2048", "--n-envs", "2", "--force-workers", "--out", str(out)]
    assert train.main([*argv, "--config", str(config)]) == 0
    rows = (out / "eval.csv").read_text().strip().splitlines()
    assert rows[0].startswith("timesteps,success_rate") and len(rows) >= 3
    assert load_model(out / "model.policy.zip").num_timesteps >= 2048


# A training process that dies (SIGKILL) between sending its env processes a step and reading their results.
_KILLED_MID_STEP = """
import os, signal, time
import numpy as np
import train

vec = train.make_vec_env("moirs/CaseIA-v0", 2, 0, {})
vec.reset()
vec.step_async([np.flatnonzero(mask)[0] for mask in vec.env_method("action_masks")])
time.sleep(1.0)  # the results wait unread in the pipes
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_env_processes_of_a_killed_training_end_without_a_traceback():
    """Before, each env process printed a ConnectionResetError (or BrokenPipeError) traceback on the terminal."""
    import os
    import signal
    import subprocess

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    # stderr is read to its end: until the env processes, which share it, have exited too.
    run = subprocess.run([sys.executable, "-c", _KILLED_MID_STEP], env=env, capture_output=True, text=True, timeout=120)
    assert run.returncode == -signal.SIGKILL, run.stderr[-3000:]
    assert "Traceback" not in run.stderr and "Error" not in run.stderr, run.stderr[-3000:]


def test_best_of_k_evaluates_k_distinct_designs():
    """Sampling skips designs it already evaluated: K evaluations are K distinct designs."""
    from moirs_gym.agents.common import Archive

    result = run_generalist(load_task(ROOT / "envs" / "case_II_A.yaml"), model=POLICY, samples=8, seed=1)
    assert result.evaluations == 8 and result.params["distinct"] == 8
    with Archive(CASE_I_A, budget=5) as archive:
        designs = sample_designs(load_model(POLICY), archive, 5, temperature=2.0)
        assert len(set(designs)) == len(designs) == len(archive.evaluations) == 5
        zero_shot = run_generalist(CASE_I_A, model=POLICY, samples=1)
        assert designs[0] == zero_shot.design  # the first sample is the deterministic episode


def test_design_cli_ppo_with_a_model_alone_is_best_of_16(tmp_path):
    out = tmp_path / "d"
    argv = ["design", "--agent", "ppo", "--model", str(POLICY), "--task", str(ROOT / "envs" / "case_I_A.yaml")]
    assert cli_main([*argv, "--no-verify", "--out", str(out)]) in (EXIT_NOT_VERIFIED, EXIT_NO_DESIGN)
    run = json.loads((out / "design.json").read_text())["run"]
    assert run["params"]["samples"] == 16 and run["params"]["mode"] == "best-of-k"
    assert run["evaluations"] == run["params"]["distinct"] <= 16


def test_design_cli_ppo_ga_alone_starts_from_the_shipped_policy_screened(tmp_path):
    """--agent ppo-ga without --model: the shipped dense policy, screened by the shipped surrogate as the GA
    is; --surrogate none: the same policy, unscreened."""
    from moirs_gym.data import DENSE_POLICY, DENSE_SURROGATE, shipped

    task = str(ROOT / "envs" / "case_I_A.yaml")
    base = ["design", "--agent", "ppo-ga", "--task", task, "--budget", "60", "--no-verify"]
    assert cli_main([*base, "--out", str(tmp_path / "screened")]) == EXIT_NOT_VERIFIED  # feasible, not checked
    assert cli_main([*base, "--surrogate", "none", "--out", str(tmp_path / "plain")]) == EXIT_NOT_VERIFIED
    screened, plain = (json.loads((tmp_path / d / "design.json").read_text())["run"] for d in ("screened", "plain"))
    # Named by their checkout paths (moirs_gym.data.recorded_path), which find them on any machine.
    assert screened["params"]["model"] == plain["params"]["model"] == "assets/policies/ppo_dense_v1.policy.zip"
    assert shipped(screened["params"]["model"]).resolve() == DENSE_POLICY
    assert screened["params"]["mode"] == "policy-seeded-screened-ga" and plain["params"]["mode"] == "policy-seeded-ga"
    assert screened["params"]["surrogate"] == "assets/policies/dense_v1.surrogate.npz"
    assert shipped(screened["params"]["surrogate"]).resolve() == DENSE_SURROGATE and "surrogate" not in plain["params"]
    assert screened["evaluations"] == plain["evaluations"] == 60


@pytest.mark.parametrize("agent", ["ppo", "ppo-ga", "ppo-search"])
def test_design_cli_a_policy_refuses_a_task_it_cannot_read(tmp_path, capsys, agent):
    """More TSLs than the observation's slots: one line saying so before any work, no traceback."""
    task = yaml.safe_load((ROOT / "envs" / "case_I_A.yaml").read_text())
    task["tsls"] = [{**t, "position": [t["position"][0], t["position"][1], 0.3 + 0.02 * i]} for i, t in
                    enumerate(task["tsls"] * 2)]  # fmt: skip
    (tmp_path / "eight.yaml").write_text(yaml.safe_dump(task))
    model = [] if agent == "ppo-ga" else ["--model", str(POLICY)]
    argv = ["design", "--agent", agent, *model, "--task", str(tmp_path / "eight.yaml"), "--out", str(tmp_path / "o")]
    assert cli_main(argv) == 2
    err = capsys.readouterr().err
    assert f"--agent {agent}: a policy cannot read this task" in err and "MAX_TSLS is 4" in err
    assert "Traceback" not in err and not (tmp_path / "o").exists()


def test_policy_seeded_ga_starts_from_the_policy_designs_within_one_budget():
    first = run_ppo_ga(CASE_I_A, model=POLICY, budget=60, samples=6, population=10, seed=2)
    assert first.agent == "ppo-ga" and first.evaluations == 60
    distinct = first.params["distinct"]
    assert 1 <= distinct <= 6
    policy_rows = [r for r in first.history if r["phase"] == "ppo"]
    assert len(policy_rows) == distinct and first.history[distinct]["phase"] == "ga"
    again = run_ppo_ga(CASE_I_A, model=POLICY, budget=60, samples=6, population=10, seed=2)
    assert again.design == first.design and again.evaluations == first.evaluations


def test_set_encoder_ignores_slot_order_and_round_trips(tmp_path):
    """SetFeatures: permuting obstacle or TSL slots leaves the features unchanged; a policy file reloads it."""
    import gymnasium as gym
    import torch

    from moirs_gym.env import MAX_OBSTACLES, MAX_TSLS, OBSTACLE_FEATURES, TSL_FEATURES

    cfg = load_config(ROOT / "agents" / "configs" / "ppo_v1.yaml")
    cfg["ppo"].update(n_steps=32, batch_size=16, n_epochs=1)
    cfg["policy"]["features"] = "sets"
    env = gym.make("moirs/Design-v1")
    model = new_model(env, cfg, seed=0)
    model.learn(64)
    obs, _ = env.reset(seed=4)
    extractor = model.policy.features_extractor
    assert type(extractor).__name__ == "SetFeatures"

    def features(o):
        t, _ = model.policy.obs_to_tensor(o)
        with torch.no_grad():
            return extractor(t)

    shuffled = dict(obs)
    rng = np.random.default_rng(0)
    shuffled["obstacles"] = (
        obs["obstacles"].reshape(MAX_OBSTACLES, OBSTACLE_FEATURES)[rng.permutation(MAX_OBSTACLES)].ravel()
    )
    shuffled["tsls"] = obs["tsls"].reshape(MAX_TSLS, TSL_FEATURES)[rng.permutation(MAX_TSLS)].ravel()
    assert torch.allclose(features(obs), features(shuffled), atol=1e-5)
    moved = dict(obs)
    moved["obstacles"] = obs["obstacles"].copy()
    moved["obstacles"][OBSTACLE_FEATURES - 4] += 0.3  # the first obstacle's x half-extent
    assert not torch.allclose(features(obs), features(moved), atol=1e-5)
    path = save_model(model, tmp_path / "sets.policy.zip", env_id="moirs/Design-v1", config=cfg)
    again = load_model(path)
    assert type(again.policy.features_extractor).__name__ == "SetFeatures"
    a, _ = model.predict(obs, action_masks=env.unwrapped.action_masks(), deterministic=True)
    b, _ = again.predict(obs, action_masks=env.unwrapped.action_masks(), deterministic=True)
    assert a == b and torch.allclose(features(obs), again.policy.features_extractor(again.policy.obs_to_tensor(obs)[0]))
    env.close()
    designed = run_generalist(CASE_I_A, model=again, samples=2, seed=0)  # the reloaded policy designs
    assert designed.evaluations == designed.params["distinct"] == 2 and designed.design.dof >= 2


def test_policy_features_settings_are_checked():
    from moirs_gym.agents.ppo import policy_kwargs
    from moirs_gym.errors import InputError

    with pytest.raises(InputError, match="policy.features: expected one of flatten, sets, got 'cnn'"):
        policy_kwargs({"features": "cnn"})
    with pytest.raises(InputError, match="policy.features_dim"):
        policy_kwargs({"features": "sets", "features_dim": 3})


def test_seed_curves_mean_and_band_over_seeds(tmp_path):
    sys.path.insert(0, str(ROOT / "scripts"))
    import seed_curves

    for seed, values in enumerate([(0.1, 0.5), (0.3, 0.7), (0.2, 0.9)]):
        run = tmp_path / f"s{seed}"
        run.mkdir()
        rows = [f"{1000 * (k + 1)},{v}" for k, v in enumerate(values)]
        (run / "eval.csv").write_text("timesteps,mean_reward\n" + "\n".join(rows) + "\n")
    runs = ",".join(str(tmp_path / f"s{s}") for s in range(3))
    assert seed_curves.main(["--runs", f"sets={runs}", "--out", str(tmp_path / "out")]) == 0
    with open(tmp_path / "out" / "curves.csv", newline="") as f:
        got = list(csv.DictReader(f))
    assert [(r["timesteps"], r["seeds"]) for r in got] == [("1000", "3"), ("2000", "3")]
    assert float(got[0]["mean"]) == pytest.approx(0.2) and float(got[1]["high"]) == pytest.approx(0.9)
    assert (tmp_path / "out" / "curves.png").stat().st_size > 0


def test_seed_curves_refuses_a_recipe_or_run_given_twice_and_a_bad_eval_csv(tmp_path, capsys):
    """A label given twice dropped its first --runs without a word, one run given twice counted as two seeds,
    and a value that is no number was a ValueError traceback."""
    sys.path.insert(0, str(ROOT / "scripts"))
    import seed_curves

    for name, value in (("s0", "0.1"), ("s1", "0.3"), ("bad", "abc")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "eval.csv").write_text(f"timesteps,mean_reward\n1000,{value}\n")
    s0, s1, bad = (str(tmp_path / n) for n in ("s0", "s1", "bad"))
    out = tmp_path / "out"
    for runs, text in [
        ([f"A={s0}", f"A={s1}"], "--runs: the label 'A' is given twice"),
        ([f"A={s0},{s0}"], f"--runs: the run {s0} is given twice"),
        ([f"A={s0}", f"B={s1},{tmp_path}/./s0"], f"--runs: the run {s0} is given twice"),
        ([f"A={bad}"], f"{bad}/eval.csv: row 1: mean_reward: expected a number, got 'abc'"),
    ]:
        assert seed_curves.main([*(a for r in runs for a in ("--runs", r)), "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"seed_curves.py: error: {text}") and "Traceback" not in err, err
        assert not out.exists()


def test_shipped_design_v1_policy_loads_and_designs():
    from moirs_gym.agents.policy_file import read_description
    from moirs_gym.data import DENSE_POLICY

    description = read_description(DENSE_POLICY)
    assert description["env_id"] == "moirs/Design-v1" and description["config"]["env"]["objective_weight"] == 1.0
    result = run_generalist(CASE_I_A, model=DENSE_POLICY, samples=3, seed=0)
    assert 1 <= result.evaluations == result.params["distinct"] <= 3


def test_sampling_with_the_cells_share_of_the_first_layer_split_off_draws_the_policys_designs(monkeypatch):
    """complete_designs computes the cell's part of the first layer once: the same logits as the policy's
    own pass, and the same sampled designs as sampling through it, seed for seed."""
    import torch

    from moirs_gym.agents import ppo
    from moirs_gym.design import random_design
    from moirs_gym.distributions import task_by_index
    from moirs_gym.env import action_mask, encode_designs, encode_task

    model = load_model(ROOT / "assets" / "policies" / "ppo_dense_v1.policy.zip")
    rng = np.random.default_rng(0)
    for task in (task_by_index("random-dense", "test", 3), CASE_I_A):
        prefixes = [()] * 96 + [random_design(rng).genes[: 1 + k % 3] for k in range(32)]
        cell = {k: np.repeat(v[None], len(prefixes), 0) for k, v in encode_task(task).items()}
        obs = {"design": encode_designs(prefixes), **cell}
        masks = np.stack([action_mask(p, task.conventional_only) for p in prefixes])
        with torch.no_grad():
            theirs = model.policy.get_distribution(model.policy.obs_to_tensor(obs)[0], action_masks=masks).distribution
            ours = ppo._cell_actor(model, encode_task(task))(obs["design"])
        ours = ours.masked_fill(~torch.as_tensor(masks), -1e8)
        assert torch.allclose(torch.log_softmax(ours, -1)[torch.as_tensor(masks)], theirs.logits[masks], atol=1e-4)
        for temperature in (1.0, 2.0):
            torch.manual_seed(7)
            split = ppo.complete_designs(model, task, prefixes, temperature)
            with monkeypatch.context() as m:
                m.setattr(ppo, "_cell_actor", lambda model, task_obs: None)  # sample through the policy's pass
                torch.manual_seed(7)
                whole = ppo.complete_designs(model, task, prefixes, temperature)
            assert split == whole and len(set(split)) > 10
            for d, p in zip(split, prefixes, strict=True):
                assert d.genes[: len(p)] == p and d.is_valid(task.conventional_only)


def test_the_exponential_race_draws_what_categorical_draws_bit_for_bit():
    """complete_designs draws by ppo._race over the distinct rows only: the same actions as
    Categorical(...).sample() over every sample's row, and the generator left in the same state."""
    import torch

    from moirs_gym.agents import ppo

    rng = np.random.default_rng(0)
    for trial in range(60):
        distinct, actions = int(rng.integers(1, 300)), 201
        scale = (0.1, 1.0, 5.0, 30.0, 100.0)[trial % 5]  # up to logits far below the row's best (exp underflows)
        logits = torch.as_tensor(rng.normal(size=(distinct, actions)) * scale, dtype=torch.float32)
        allowed = torch.as_tensor(rng.random((distinct, actions)) < rng.random())
        allowed[torch.arange(distinct), torch.as_tensor(rng.integers(0, actions, distinct))] = True
        inverse = torch.as_tensor(np.concatenate([np.arange(distinct), rng.integers(0, distinct, 700)]))
        temperature = (1.0, 2.0, 0.7)[trial % 3]
        torch.manual_seed(trial)
        masked = torch.where(allowed[inverse], logits[inverse], -1e8)
        theirs = torch.distributions.Categorical(logits=masked / temperature).sample()
        state = torch.get_rng_state()
        torch.manual_seed(trial)
        ours = ppo._race(logits, allowed, inverse, temperature)
        assert torch.equal(ours, theirs) and torch.equal(torch.get_rng_state(), state)


def test_the_python_api_finds_shipped_files_by_their_checkout_path_from_any_folder(tmp_path, monkeypatch):
    """As the commands do (data.shipped): the docs name them so, and from another folder (an install, a
    user's project) load_model, Surrogate.load and load_fixed failed with 'no such file'."""
    from moirs_gym.agents.fixed import load_fixed
    from moirs_gym.agents.policy_file import PolicyFileError
    from moirs_gym.agents.surrogate import Surrogate

    monkeypatch.chdir(tmp_path)
    assert load_model("assets/policies/ppo_dense_v1.policy.zip").policy is not None
    assert Surrogate.load("assets/policies/dense_v1.surrogate.npz").meta["layout_version"] >= 1
    assert len(load_fixed("assets/suites/random-dense.fixed.json", "fixed-portfolio")) == 16
    with pytest.raises(PolicyFileError, match="assets/policies/nope.policy.zip"):
        load_model("assets/policies/nope.policy.zip")


def test_train_s_progress_bar_ends_where_its_whole_rollouts_do(tmp_path, capsys):
    """learn() runs whole rollouts (n_steps x n_envs): --timesteps 40 with rollouts of 32 trains 64 steps, and
    the bar, whose total was --timesteps, ran past it (64/40)."""
    from moirs_gym.agents.ppo import load_config

    cfg = load_config(ROOT / "agents" / "configs" / "ppo.yaml")
    cfg["ppo"].update(n_steps=32, batch_size=16, n_epochs=1)
    cfg["eval"] = {"split": "test", "n_tasks": 1, "freq": 1000}
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "run"
    argv = ["--env", "moirs/CaseIA-v0", "--n-envs", "1", "--timesteps", "40", "--config", str(config)]
    assert train.main([*argv, "--out", str(out)]) == 0
    assert yaml.safe_load((out / "config.yaml").read_text())["timesteps"] == 64
    bars = [line for line in capsys.readouterr().err.replace("\r", "\n").splitlines() if "step" in line]
    assert bars and "64/64" in bars[-1] and not any("/40 " in b for b in bars), bars[-1:]


def test_generalist_leaves_torch_rng_alone_and_threads_draw_as_alone():
    import threading

    import torch

    model = load_model(POLICY)
    case_ii_a = load_task(ROOT / "envs" / "case_II_A.yaml")

    def sampled(task, seed):
        result = run_generalist(task, model=model, samples=8, seed=seed)
        return str(result.design), repr(result.ranked_by_dof)  # every design it evaluated, ranked

    torch.manual_seed(123)
    expected = torch.rand(4)
    torch.manual_seed(123)
    alone = {"a": sampled(CASE_I_A, 0), "b": sampled(case_ii_a, 1)}
    assert torch.equal(torch.rand(4), expected)  # the caller's generator is not reseeded by seed=0
    threaded: dict[str, tuple] = {}
    for _ in range(2):
        threaded.clear()
        runs = [("a", CASE_I_A, 0), ("b", case_ii_a, 1)]
        threads = [
            threading.Thread(target=lambda k=k, t=t, s=s: threaded.update({k: sampled(t, s)})) for k, t, s in runs
        ]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        assert threaded == alone


def test_search_leaves_the_global_rngs_alone_and_runs_in_a_thread_as_alone():
    """SB3 reseeds Python's, numpy's and torch's global generators for a search: the caller's draws changed,
    and a search in a thread beside a generalist drew from the generalist's torch generator."""
    import random
    import threading

    import torch

    model = load_model(POLICY)

    def searched():
        result = run_search(CASE_I_A, budget=4, seed=3)
        return [row["best_composition"] for row in result.history], str(result.design)

    def sampled():
        return repr(run_generalist(CASE_I_A, model=model, samples=8, seed=1).ranked_by_dof)

    def draws():
        return random.random(), float(np.random.random()), float(torch.rand(1))

    random.seed(5), np.random.seed(5), torch.manual_seed(5)
    expected = draws()
    random.seed(5), np.random.seed(5), torch.manual_seed(5)
    alone = searched(), sampled()
    assert draws() == expected  # the caller's generators are where they were
    threaded: dict[str, object] = {}
    threads = [
        threading.Thread(target=lambda: threaded.update(search=searched())),
        threading.Thread(target=lambda: threaded.update(generalist=sampled())),
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert (threaded["search"], threaded["generalist"]) == alone
