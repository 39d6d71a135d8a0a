"""The learned designer: sb3-contrib's MaskablePPO with ``MultiInputPolicy`` on :class:`moirs_gym.env.DesignEnv`.

Two ways to design with it, both returning :class:`agents.common.DesignResult` through an
:class:`agents.common.Archive` (so budgets count unique evaluated designs, exactly as for the GA):

- **generalist** (:func:`run_generalist`): a policy trained on a task distribution (``train.py``)
  designs for a new task zero-shot (``samples=1``: one deterministic, masked episode = 1 evaluation)
  or best-of-K (``samples=K``: K sampled episodes = at most K evaluations; the best is kept by
  :func:`agents.common.fitness`, i.e. the best feasible design, else the least infeasible one);
- **per-task search** (:func:`run_search`): PPO trained on the one task until ``budget`` unique
  designs have been evaluated (one episode = one evaluation; repeats are free look-ups, as in the
  GA), optionally warm-started from a generalist; the best design it evaluated is the result.

Every evaluation of an episode goes through the run's archive (:class:`ArchiveEnv`), so the
reward PPO learns from and the result come from the same evaluations.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from agents.common import Archive, DesignResult, Progress, history_row, result_from
from moirs_gym import MAX_EPISODE_STEPS
from moirs_gym.design import Design
from moirs_gym.env import TAU_NOMINAL_MAX_SUM, DesignEnv
from moirs_gym.evaluator import Evaluation, Settings
from moirs_gym.task import Task

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_CONFIG = ROOT / "agents" / "configs" / "ppo.yaml"
# Safety stop of the per-task search: a converged policy repeats designs (free look-ups), so the
# run also ends after this many episodes per unit of budget even if the budget is not spent.
MAX_EPISODES_PER_EVALUATION = 10


def load_config(path: str | Path | None = None) -> dict[str, Any]:
    """The PPO config (``agents/configs/ppo.yaml`` by default): ``ppo``, ``policy``, ``env``, ``eval``, ... ."""
    with open(path or DEFAULT_CONFIG) as f:
        config = yaml.safe_load(f)
    if not isinstance(config, dict) or "ppo" not in config:
        raise ValueError(f"{path or DEFAULT_CONFIG}: a PPO config needs a 'ppo' mapping")
    return config


def policy_kwargs(config: dict[str, Any]) -> dict[str, Any]:
    """``policy_kwargs`` for MaskablePPO from the config's ``policy`` section (net_arch, activation)."""
    import torch

    policy = dict(config.get("policy") or {})
    kwargs: dict[str, Any] = {}
    if "net_arch" in policy:
        kwargs["net_arch"] = policy["net_arch"]
    if "activation" in policy:
        kwargs["activation_fn"] = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[policy["activation"]]
    return kwargs


def learning_rate(value: Any) -> float | Any:
    """The config's ``ppo.learning_rate``: a number, or ``{initial: a, final: b}`` for a linear decay.

    The decay runs over the whole ``--timesteps`` of a run (SB3's progress, which a resumed run
    continues), so the last updates are small and the final policy is not a noisy late one.
    """
    from stable_baselines3.common.utils import get_linear_fn

    if isinstance(value, dict):
        if set(value) != {"initial", "final"}:
            raise ValueError(f"ppo.learning_rate: expected a number or {{initial, final}}, got keys {sorted(value)}")
        return get_linear_fn(float(value["initial"]), float(value["final"]), 1.0)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value <= 0:
        raise ValueError(f"ppo.learning_rate: expected a positive number or {{initial, final}}, got {value!r}")
    return float(value)


def new_model(env: Any, config: dict[str, Any], seed: int, tensorboard_log: str | None = None, verbose: int = 0):
    """A fresh MaskablePPO with the config's hyper-parameters on ``env`` (a Gymnasium env or a VecEnv)."""
    from sb3_contrib import MaskablePPO

    ppo = dict(config["ppo"])
    if "learning_rate" in ppo:
        ppo["learning_rate"] = learning_rate(ppo["learning_rate"])
    return MaskablePPO(
        "MultiInputPolicy",
        env,
        seed=seed,
        device="cpu",
        tensorboard_log=tensorboard_log,
        verbose=verbose,
        policy_kwargs=policy_kwargs(config),
        **ppo,
    )


def load_model(path: str | Path, env: Any = None, **overrides: Any):
    """Load a MaskablePPO zip (CPU); ``overrides`` replace saved attributes (e.g. ``n_steps``).

    The zip's TensorBoard folder (where it was trained, e.g. ``runs/NAME/tb``, relative) is dropped
    unless ``tensorboard_log`` is given: a warm-started search would otherwise log into the current folder.
    """
    from sb3_contrib import MaskablePPO

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no policy file {path}")
    return MaskablePPO.load(path, env=env, device="cpu", **{"tensorboard_log": None, **overrides})


def save_model(model: Any, path: str | Path) -> Path:
    """Save a model zip atomically (SB3 writes to a path, so through a temp file beside it and a rename).

    The temp file is named as :func:`moirs_gym.files.write_atomic`'s, which output folders know as debris.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        model.save(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def export_policy(src: str | Path, dst: str | Path) -> Path:
    """Copy a trained model with a fresh optimiser state: the zip to ship (a third of a checkpoint's size).

    The Adam moments are only needed to resume training exactly (``train.py --resume`` takes a
    checkpoint); designing with the policy, or warm-starting a per-task search, does not use them.
    """
    model = load_model(src)
    p = model.policy
    p.optimizer = p.optimizer_class(p.parameters(), lr=model.lr_schedule(1.0), **p.optimizer_kwargs)
    return save_model(model, dst)


class _ArchiveEvaluator:
    """Stands in for the env's evaluator: every evaluation goes through (and is counted by) an archive."""

    def __init__(self, archive: Archive):
        self.archive = archive

    def evaluate(self, design: Design, task: Task, seed: int = 0) -> Evaluation:
        if task.key() != self.archive.task.key() or seed != self.archive.eval_seed:
            raise ValueError("an ArchiveEnv evaluates its archive's task with its archive's seed only")
        (e,) = self.archive.evaluate([design])
        if e is None:
            raise RuntimeError("the evaluation budget is spent; the run should have stopped before this episode")
        return e

    def close(self) -> None:  # the archive owns the pool
        pass


class ArchiveEnv(DesignEnv):
    """A :class:`DesignEnv` on one fixed task whose end-of-episode evaluations go through ``archive``.

    ``objective_weight`` > 0 adds ``objective_weight * ln(TAU_NOMINAL_MAX_SUM / objective)`` to the
    reward of a feasible design (``reward_terms["search_objective"]``): the env's own objective term
    moves the reward by only ~0.01 per Nm, too little for a per-task search to tell good feasible
    designs from poor ones; the log keeps the push equal per halving of the objective.
    """

    def __init__(self, archive: Archive, objective_weight: float = 0.0):
        super().__init__(task=archive.task, eval_seed=archive.eval_seed)
        self._archive_evaluator = _ArchiveEvaluator(archive)
        self.objective_weight = float(objective_weight)

    @property
    def evaluator(self) -> _ArchiveEvaluator:  # type: ignore[override]
        return self._archive_evaluator

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        e = self.evaluation if terminated and "reward_terms" in info else None
        if self.objective_weight > 0 and e is not None and e.feasible and e.objective:
            bonus = self.objective_weight * float(np.log(TAU_NOMINAL_MAX_SUM / max(e.objective, 1e-6)))
            info["reward_terms"] = {**info["reward_terms"], "search_objective": bonus}
            reward += bonus
        return obs, reward, terminated, truncated, info


def rollout(model: Any, env: DesignEnv, deterministic: bool, options: dict | None = None) -> tuple[float, dict]:
    """One masked episode of ``model`` on ``env``; returns (return, final info)."""
    obs, info = env.reset(options=options)
    total, done = 0.0, False
    while not done:
        action, _ = model.predict(obs, action_masks=env.action_masks(), deterministic=deterministic)
        obs, reward, terminated, truncated, info = env.step(int(action))
        total += float(reward)
        done = terminated or truncated
    return total, info


def run_generalist(
    task: Task,
    *,
    model: str | Path | Any,
    samples: int = 1,
    seed: int = 0,
    workers: int = 1,
    progress: Progress | None = None,
    eval_seed: int = 0,
    settings: Settings | None = None,
    budget: int | None = None,
) -> DesignResult:
    """Design for ``task`` with a trained policy: zero-shot (``samples=1``, deterministic) or best-of-K.

    Args:
        task: the new task.
        model: a MaskablePPO policy or the path of its zip.
        samples: K episodes; 1 = one deterministic episode, K > 1 = K stochastic episodes (seeded by ``seed``).
        seed: seeds the sampling (torch's generator) of best-of-K.
        workers: evaluator processes (a single episode at a time: 1 is the sensible value).
        progress: called after each new evaluation with (evaluations so far, status).
        eval_seed, settings: the evaluator's seed and settings.
        budget: if given, caps the unique evaluations (default: ``samples``).
    """
    import torch

    if samples < 1:
        raise ValueError(f"samples must be at least 1, got {samples}")
    policy = load_model(model) if isinstance(model, (str, Path)) else model
    torch.manual_seed(seed)
    history: list[dict] = []
    with Archive(task, min(samples, budget or samples), workers, eval_seed, settings, progress) as archive:
        env = ArchiveEnv(archive)
        for k in range(samples):
            if archive.remaining == 0:
                break
            _, info = rollout(policy, env, deterministic=samples == 1)
            if "evaluation" in info:
                history.append(history_row(k, archive, [archive.evaluations[Design.parse(info["design"])]], "ppo"))
        if archive.best is None:  # the policy only ever took invalid actions (it is masked: should not happen)
            raise RuntimeError("the policy produced no complete design")
        params = {"mode": "zero-shot" if samples == 1 else "best-of-k", "samples": samples, "eval_seed": eval_seed}
        if isinstance(model, (str, Path)):
            params["model"] = str(model)
        return result_from("ppo", archive, history, seed, params)


def run_search(
    task: Task,
    *,
    budget: int = 3000,
    seed: int = 0,
    workers: int = 1,
    progress: Progress | None = None,
    model: str | Path | None = None,
    config: str | Path | dict | None = None,
    eval_seed: int = 0,
    settings: Settings | None = None,
) -> DesignResult:
    """Per-task search: train PPO on ``task`` until ``budget`` unique designs are evaluated; return the best.

    Args:
        task: the task.
        budget: unique evaluations (one episode = one evaluation; repeated designs are free look-ups).
        seed: seeds PPO (network init, sampling).
        workers: evaluator processes (episodes run one at a time: 1 is the sensible value).
        progress: called after each new evaluation.
        model: warm start from this generalist policy (its weights; the config's ``search`` section
            sets the rollout and learning-rate values for the short per-task run).
        config: the PPO config (path or dict; default ``agents/configs/ppo.yaml``).
        eval_seed, settings: the evaluator's seed and settings.
    """
    from stable_baselines3.common.callbacks import BaseCallback

    cfg = config if isinstance(config, dict) else load_config(config)
    search = dict(cfg.get("search") or {})
    objective_weight = float(search.pop("objective_weight", 0.0))
    history: list[dict] = []

    with Archive(task, budget, workers, eval_seed, settings, progress) as archive:
        env = ArchiveEnv(archive, objective_weight)
        if model is not None:
            policy = load_model(model, env=env, **search)
            policy.set_random_seed(seed)
        else:
            policy = new_model(env, {**cfg, "ppo": {**cfg["ppo"], **search}}, seed)

        class _Budget(BaseCallback):
            """Stops training when the budget is spent (checked after every step, before the next episode)."""

            def __init__(self) -> None:
                super().__init__()
                self.episodes = 0

            def _on_step(self) -> bool:
                for done, info in zip(self.locals["dones"], self.locals["infos"], strict=True):
                    if done and "evaluation" in info:
                        self.episodes += 1
                        e = archive.evaluations[Design.parse(info["design"])]
                        history.append(history_row(self.episodes, archive, [e], "ppo-search"))
                return archive.remaining > 0 and self.episodes < MAX_EPISODES_PER_EVALUATION * budget

        steps = MAX_EPISODES_PER_EVALUATION * budget * MAX_EPISODE_STEPS  # an upper bound: the callback stops first
        policy.learn(total_timesteps=steps, callback=_Budget(), reset_num_timesteps=True)
        params = {"mode": "search", "eval_seed": eval_seed, "objective_weight": objective_weight, **search}
        if model is not None:
            params["model"] = str(model)
        return result_from("ppo", archive, history, seed, params)


def run_ppo(
    task: Task,
    *,
    budget: int = 3000,
    seed: int = 0,
    workers: int = 1,
    progress: Progress | None = None,
    model: str | Path | None = None,
    samples: int | None = None,
    **kw: Any,
) -> DesignResult:
    """``moirs-gym design --agent ppo``: best-of-``samples`` with ``model`` if ``samples`` is given, else search."""
    if samples is not None:
        if model is None:
            raise ValueError("--samples needs a trained policy (--model PATH)")
        return run_generalist(
            task, model=model, samples=samples, seed=seed, workers=workers, progress=progress, budget=budget, **kw
        )
    return run_search(task, budget=budget, seed=seed, workers=workers, progress=progress, model=model, **kw)


def evaluate_policy_on(
    model: Any, tasks: Sequence[Task], deterministic: bool = True, env: DesignEnv | None = None
) -> dict[str, float]:
    """Success rate, mean objective of feasible designs, mean reward and mean DoF of one episode per task.

    Used by the training callback on held-out tasks. ``env``: a plain :class:`DesignEnv` to reuse
    (its evaluator's PyBullet client and caches are kept between calls); one is made and closed if None.
    """
    own = env is None
    env = env or DesignEnv(task=tasks[0])
    rewards, successes, objectives, dofs = [], [], [], []
    try:
        for task in tasks:
            total, info = rollout(model, env, deterministic, options={"task": task})
            rewards.append(total)
            successes.append(bool(info.get("is_success", False)))
            ev = info.get("evaluation")
            if ev is not None:
                dofs.append(ev["dof"])
                if ev["feasible"]:
                    objectives.append(ev["objective"])
    finally:
        if own:
            env.close()
    return {
        "success_rate": float(np.mean(successes)),
        "mean_objective": float(np.mean(objectives)) if objectives else float("nan"),
        "mean_reward": float(np.mean(rewards)),
        "mean_dof": float(np.mean(dofs)) if dofs else float("nan"),
    }
