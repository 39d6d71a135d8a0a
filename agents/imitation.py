"""Behaviour cloning before PPO: fit the policy to the Design-v1 suite's generating designs (docs/ppo.md).

Every ``random-dense`` task of the shipped suite (:mod:`moirs_gym.suite`) stores the design its cell
was built around: an arm feasible for that cell by construction. Played gene by gene in the
environment (:data:`moirs_gym.env.ACTION_GENES`, then STOP where the episode does not end by
itself), it is a demonstration of "fit the arm to the cell": an observation, its action mask and
the expert's action at each step. :func:`clone` fits the MaskablePPO policy's masked action
distribution to them by cross-entropy (the policy's own ``evaluate_actions``, one Adam optimiser),
so PPO starts from the generator's prior over arms, given the cell, instead of from a uniform policy.

The config section (``train.py --config``)::

    pretrain:
      source: suite-generators   # the only source: the generating designs of the env's suite pool
      tasks: 8192                # the first N tasks of the suite's training pool
      epochs: 6                  # validation log-likelihood is best at 5-10 (docs/ppo.md)
      batch_size: 256
      learning_rate: 0.001
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from moirs_gym.design import Design, DesignError
from moirs_gym.env import ACTION_GENES, STOP, TASK_KEYS, DesignEnv, gene_mask
from moirs_gym.errors import InputError
from moirs_gym.limits import expected_integer, not_a_setting
from moirs_gym.task import Task

if TYPE_CHECKING:
    import torch

SOURCES = ("suite-generators",)
MAX_EPOCHS, MAX_BATCH = 10_000, 1 << 16
_GENE_INDEX = {g: i for i, g in enumerate(ACTION_GENES)}


def check_pretrain(section: Any, where: str) -> dict[str, Any]:
    """The config's ``pretrain`` section with its defaults, if every value is known and well typed."""
    from moirs_gym.suite import SUITE_SIZES

    defaults = {"source": SOURCES[0], "tasks": SUITE_SIZES["train"], "epochs": 6, "batch_size": 256}
    if not isinstance(section, dict):
        raise InputError(f"{where}: pretrain: expected a mapping, got {section!r}")
    unknown = set(section) - {*defaults, "learning_rate"}
    if unknown:
        key = sorted(unknown, key=str)[0]
        raise InputError(not_a_setting(where, "pretrain", key, sorted({*defaults, "learning_rate"})))
    values = {**defaults, "learning_rate": 0.001, **section}
    if values["source"] not in SOURCES:
        raise InputError(f"{where}: pretrain.source: expected one of {', '.join(SOURCES)}, got {values['source']!r}")
    for key, top in (("tasks", SUITE_SIZES["train"]), ("epochs", MAX_EPOCHS), ("batch_size", MAX_BATCH)):
        v = values[key]
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= top:
            raise InputError(f"{where}: {expected_integer(v, 1, top, f'pretrain.{key}')}")
    lr = values["learning_rate"]
    if isinstance(lr, bool) or not isinstance(lr, (int, float)) or not 0 < lr < 1:
        raise InputError(f"{where}: pretrain.learning_rate: expected a number in (0, 1), got {lr!r}")
    return values


def check_source(section: dict[str, Any], env_id: str) -> None:
    """``suite-generators`` needs an env that trains on a suite family (``moirs/Design-v1``)."""
    import moirs_gym

    if not _suite_family(env_id):
        suite_ids = [i for i in moirs_gym.ENV_IDS if _suite_family(i)]
        raise InputError(
            f"pretrain.source {section.get('source', SOURCES[0])}: needs an env that trains on the suite's pool "
            f"({', '.join(suite_ids)}), not --env {env_id}"
        )


def _suite_family(env_id: str) -> str | None:
    """The suite family an env id trains on (its pool), or None."""
    import gymnasium as gym

    from moirs_gym.suite import SUITE_FAMILIES

    kwargs = gym.spec(env_id).kwargs
    return kwargs.get("task") if kwargs.get("task") in SUITE_FAMILIES and kwargs.get("num_tasks") == "suite" else None


def generator_actions(task: Task) -> list[int] | None:
    """The action sequence that builds ``task``'s generating design, or None if the masks refuse a step.

    STOP ends it unless the last gene leaves nothing but STOP (the env then ends the episode itself).
    """
    try:
        design = Design.parse(task.extra["generator"]["design"], conventional_only=task.conventional_only)
    except (DesignError, KeyError, TypeError):
        return None
    actions, prefix = [], ()
    for gene in design.genes:
        i = _GENE_INDEX.get(gene)
        if i is None or not gene_mask(prefix, task.conventional_only)[i]:
            return None
        actions.append(i)
        prefix = (*prefix, gene)
    if gene_mask(prefix, task.conventional_only).any():
        actions.append(STOP)
    return actions


@dataclass
class Demonstrations:
    """Expert steps: per task its fixed observation parts; per step its task, design part, mask and action."""

    task_obs: dict[str, np.ndarray]  # key -> (tasks, n)
    step_task: np.ndarray  # (steps,) index into task_obs
    design: np.ndarray  # (steps, n) the observation's design part
    masks: np.ndarray  # (steps, actions) bool
    actions: np.ndarray  # (steps,)
    skipped: list[str] = field(default_factory=list)  # tasks whose generating design the masks refuse

    def __len__(self) -> int:
        return len(self.actions)

    def observations(self, index: np.ndarray) -> dict[str, np.ndarray]:
        """The env observations of steps ``index``: each step's design part with its task's fixed parts."""
        t = self.step_task[index]
        return {"design": self.design[index], **{k: v[t] for k, v in self.task_obs.items()}}


def demonstrations(tasks: Sequence[Task]) -> Demonstrations:
    """Play each task's generating design in a :class:`DesignEnv` (no evaluation: the last action is not stepped)."""
    env = DesignEnv(task=tasks[0])
    parts: dict[str, list] = {k: [] for k in TASK_KEYS}
    step_task, designs, masks, actions, skipped = [], [], [], [], []
    try:
        for task in tasks:
            plan = generator_actions(task)
            if plan is None:
                skipped.append(task.name)
                continue
            obs, _ = env.reset(options={"task": task})
            t = len(parts["task"])
            for k in TASK_KEYS:
                parts[k].append(obs[k])
            for n, a in enumerate(plan):
                mask = env.action_masks()
                if not mask[a]:  # generator_actions checked the gene rules; the env must agree
                    raise RuntimeError(f"{task.name}: the env masks step {n} of its generating design")
                step_task.append(t)
                designs.append(obs["design"])
                masks.append(mask)
                actions.append(a)
                if n < len(plan) - 1:
                    obs, *_ = env.step(a)
    finally:
        env.close()
    if not actions:
        raise InputError(f"pretrain: none of the {len(tasks)} tasks has a generating design the env allows")
    return Demonstrations(
        task_obs={k: np.stack(v) for k, v in parts.items()},
        step_task=np.asarray(step_task),
        design=np.stack(designs),
        masks=np.stack(masks),
        actions=np.asarray(actions),
        skipped=skipped,
    )


def _batch(demos: Demonstrations, index: np.ndarray) -> tuple[dict[str, torch.Tensor], torch.Tensor, np.ndarray]:
    import torch

    obs = {k: torch.as_tensor(v) for k, v in demos.observations(index).items()}
    return obs, torch.as_tensor(demos.actions[index]), demos.masks[index]


def log_likelihood(policy: Any, demos: Demonstrations, batch_size: int = 1024) -> dict[str, float]:
    """Mean log-likelihood of the expert actions and the share the policy's greedy (masked) action matches."""
    import torch

    total, hits = 0.0, 0
    with torch.no_grad():
        for start in range(0, len(demos), batch_size):
            obs, actions, masks = _batch(demos, np.arange(start, min(start + batch_size, len(demos))))
            dist = policy.get_distribution(obs, action_masks=masks)
            total += float(dist.log_prob(actions).sum())
            hits += int((dist.distribution.probs.argmax(dim=1) == actions).sum())
    return {"log_likelihood": total / len(demos), "accuracy": hits / len(demos)}


def clone(
    policy: Any,
    demos: Demonstrations,
    *,
    epochs: int,
    batch_size: int,
    learning_rate: float,
    seed: int,
    log: Callable[[dict[str, float]], None] | None = None,
) -> list[dict[str, float]]:
    """Fit ``policy``'s masked action distribution to ``demos`` by cross-entropy; one row per epoch.

    The loss does not reach the value head's own layers (a shared features extractor moves with the
    policy). A row: epoch, mean training loss, and the expert actions' log-likelihood and greedy accuracy.
    """
    import torch

    rng = np.random.default_rng(seed)
    optimiser = torch.optim.Adam(policy.parameters(), lr=learning_rate)
    policy.set_training_mode(True)
    rows = []
    for epoch in range(1, epochs + 1):
        order, losses = rng.permutation(len(demos)), []
        for start in range(0, len(order), batch_size):
            obs, actions, masks = _batch(demos, order[start : start + batch_size])
            _, log_prob, _ = policy.evaluate_actions(obs, actions, action_masks=masks)
            loss = -log_prob.mean()
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            losses.append(loss.item())
        policy.set_training_mode(False)
        row = {"epoch": epoch, "loss": float(np.mean(losses)), **log_likelihood(policy, demos)}
        policy.set_training_mode(True)
        rows.append(row)
        if log is not None:
            log(row)
    policy.set_training_mode(False)
    return rows


def pretrain(
    model: Any, env_id: str, section: dict[str, Any], seed: int, log: Callable[[dict[str, float]], None] | None = None
) -> dict[str, Any]:
    """Behaviour-clone ``model`` (a MaskablePPO) on the generating designs of the first ``tasks`` pool tasks.

    Returns a summary for the run's record: demonstrations, skipped tasks, the per-epoch rows.
    """
    from moirs_gym.distributions import task_by_index

    section = check_pretrain(section, "config")
    check_source(section, env_id)
    family = _suite_family(env_id)
    demos = demonstrations([task_by_index(family, "train", i) for i in range(section["tasks"])])
    rows = clone(
        model.policy,
        demos,
        epochs=section["epochs"],
        batch_size=section["batch_size"],
        learning_rate=float(section["learning_rate"]),
        seed=seed,
        log=log,
    )
    return {
        "tasks": section["tasks"],
        "steps": len(demos),
        "skipped": len(demos.skipped),
        "skipped_tasks": demos.skipped[:20],
        "epochs": rows,
    }
