"""The learned designer: sb3-contrib's MaskablePPO with ``MultiInputPolicy`` on :class:`moirs_gym.env.DesignEnv`.

Two ways to design with it, both returning :class:`moirs_gym.agents.common.DesignResult` through an
:class:`moirs_gym.agents.common.Archive` (so budgets count unique evaluated designs, exactly as for the GA):

- **generalist** (:func:`run_generalist`): a policy trained on a task distribution (``train.py``)
  designs for a new task zero-shot (``samples=1``: one deterministic, masked episode = 1 evaluation)
  or best-of-K (``samples=K``: K sampled episodes = at most K evaluations; the best is kept by
  :func:`moirs_gym.agents.common.fitness`, i.e. the best feasible design, else the least infeasible one);
- **per-task search** (:func:`run_search`): PPO trained on the one task until ``budget`` unique
  designs have been evaluated (one episode = one evaluation; repeats are free look-ups, as in the
  GA), optionally warm-started from a generalist; the best design it evaluated is the result.

Every evaluation of an episode goes through the run's archive (:class:`ArchiveEnv`), so the
reward PPO learns from and the result come from the same evaluations.
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from moirs_gym import MAX_EPISODE_STEPS
from moirs_gym.agents import policy_file
from moirs_gym.agents.common import (
    Archive,
    DesignResult,
    Progress,
    gc_paused,
    history_row,
    result_from,
    run_inputs,
)
from moirs_gym.agents.policy_file import POLICY_CLASS, PolicyFileError
from moirs_gym.agents.torch_threads import with_torch_threads
from moirs_gym.data import PPO_CONFIG as DEFAULT_CONFIG
from moirs_gym.data import shipped
from moirs_gym.design import Design, Gene
from moirs_gym.env import (
    ACTION_GENES,
    LAYOUT_VERSION,
    STOP,
    DesignEnv,
    action_mask,
    encode_designs,
    encode_task,
)
from moirs_gym.errors import InputError, one_line
from moirs_gym.evaluator import Evaluation, Settings
from moirs_gym.files import read_at_most
from moirs_gym.library import fingerprint
from moirs_gym.limits import MAX_SAMPLES, check_count, expected_integer, not_a_setting, shown
from moirs_gym.task import MAX_TASK_BYTES, Task, TaskLoader, _yaml_problem, read_yaml

if TYPE_CHECKING:
    from sb3_contrib import MaskablePPO

# Safety stop of the per-task search: a converged policy repeats designs (free look-ups), so the
# run also ends after this many episodes per unit of budget even if the budget is not spent.
MAX_EPISODES_PER_EVALUATION = 10
DEFAULT_SAMPLES = 16  # --agent ppo --model FILE alone: best of 16 distinct designs
REPEAT_HEATING, MAX_TEMPERATURE = 1.5, 20.0  # sample_designs: how a repeated design raises the temperature
# Screened generalist: policy designs sampled (not evaluated) for the surrogate to rank; 1024 beat 256 on
# validation (docs/ppo.md) and costs ~0.05 s a task (benchmarks/bench_generalist.py).
DEFAULT_CANDIDATES, MAX_CANDIDATES = 1024, 1 << 16
# ... ranked by feasibility alone: with one evaluation a feasible arm is what counts (zero-shot solved
# 5.0 % of 300 validation cells so, 2.3 % with the surrogate's objective term; docs/ppo.md).
GENERALIST_OBJECTIVE_WEIGHT = 0.0
# ... and refined by the surrogate's beam search (width, rounds; surrogate.refine) before K are evaluated:
# best-of-16 scored 0.363 against 0.247 on 300 validation cells (zero-shot 0.095 against 0.056), at 0.6 s
# more a task (bench_generalist.py); the policy-seeded GA's start is not refined (0.702 against 0.773:
# too alike to breed from).
GENERALIST_REFINE = (32, 3)
# ... and its K picks spread out (surrogate.spread: none one gene from another while the ranking has
# others): best-of-16 scored 0.381 against 0.363 and 0.317 against 0.308 on two sets of 300
# validation cells (docs/ppo.md).
GENERALIST_SPREAD = True
# The screened zero-shot's one pick (samples=1) is taken from fewer samples and a narrower beam
# (candidates, width, rounds): on 900 validation cells it scored 0.077 against 0.079 with the above
# (paired difference -0.0015 [-0.0217, +0.0180]) in 0.46 x the time a design, its evaluation included (docs/ppo.md).
ZERO_SHOT_SCREEN = (256, 8, 3)
# What records written before the screened generalist's settings were recorded ran (evaluate.py --combine).
EARLIER_SCREEN = (DEFAULT_CANDIDATES, *GENERALIST_REFINE)


def screen_settings(samples: int) -> tuple[int, int, int]:
    """The screened generalist's default (candidates, beam width, rounds) for ``samples`` designs."""
    return ZERO_SHOT_SCREEN if samples == 1 else (DEFAULT_CANDIDATES, *GENERALIST_REFINE)


# The policy-seeded GA's population: the policy's 16 designs and no random top-up, so its few
# evaluations go to more generations of them. At 200 evaluations on 300 validation cells the screened
# one scored 0.821 and 0.815 (GA seeds 0, 1) against 0.773 and 0.770 with the GA's 40 (12: 0.805,
# 0.806; 20: 0.798, 0.800), the unscreened 0.644 against 0.573 (docs/ppo.md).
PPO_GA_POPULATION = 16
_MASKED_LOGIT = -1e8  # a forbidden action's logit, as sb3-contrib's MaskableCategorical sets it


# MaskablePPO keyword arguments a config (or a policy file's description) may set, with their checks;
# nothing else reaches the constructor (no paths, devices or classes).
_INT_SETTINGS = {"n_steps": 1 << 16, "batch_size": 1 << 16, "n_epochs": 1000, "stats_window_size": 1 << 16}
_NUMBER_SETTINGS = {"gamma", "gae_lambda", "clip_range", "ent_coef", "vf_coef", "max_grad_norm", "objective_weight"}
_OPTIONAL_NUMBER_SETTINGS = {"clip_range_vf", "target_kl"}
# The ranges of the numbers: a discount or a GAE lambda above 1, a negative clip range or coefficient trained
# without a word (a clip range of -1 clamps every ratio to 0..2 reversed, SB3 checks none of them).
_UNIT_SETTINGS = {"gamma", "gae_lambda"}  # in [0, 1]
_POSITIVE_SETTINGS = {"clip_range", "clip_range_vf", "max_grad_norm", "target_kl"}  # > 0 (the others >= 0)
PPO_SETTINGS = frozenset(
    {"learning_rate", "normalize_advantage", *_INT_SETTINGS, *_NUMBER_SETTINGS, *_OPTIONAL_NUMBER_SETTINGS}
    - {"objective_weight"}
)
ACTIVATIONS = {"tanh": "Tanh", "relu": "ReLU"}  # config name -> torch.nn class
EXTRACTORS = (
    "flatten",
    "sets",
)  # config policy.features: SB3's CombinedExtractor, moirs_gym.agents.encoder.SetFeatures
MAX_LAYERS, MAX_UNITS = 16, 4096


class ConfigLoader(TaskLoader):
    """A config is read as a task file is: YAML 1.2 scalars, no anchors or aliases (a few hundred bytes of nested
    aliases took 22 GB of memory printing a bad policy.net_arch), no duplicate or merge keys, bounded size."""

    KIND = "a config"


def read_config_file(where: str | Path) -> Any:
    """The YAML document of a config file (a PPO config, or a run's ``config.yaml``), read as task files are:
    bounded in size, no aliases or tags; a bad file is an :class:`InputError` naming it. OSError passes."""
    try:
        data = read_at_most(where, MAX_TASK_BYTES)  # never more than a task file may hold
        if data is None:
            raise InputError(f"{where}: larger than a config may be ({MAX_TASK_BYTES} bytes)")
        return read_yaml(data.decode("utf-8"), ConfigLoader)
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        problem = _yaml_problem(e) if isinstance(e, yaml.YAMLError) else one_line(e)
        raise InputError(f"{where}: not a valid YAML config: {problem}") from None


def load_config(path: str | Path | None = None) -> dict[str, Any]:
    """The PPO config (``agents/configs/ppo.yaml`` by default): ``ppo``, ``policy``, ``env``, ``eval``, ... ."""
    return check_config(read_config_file(path or DEFAULT_CONFIG), str(path or DEFAULT_CONFIG))


def check_config(config: Any, where: str) -> dict[str, Any]:
    """``config`` if its ``ppo``, ``search``, ``policy`` and ``pretrain`` sections hold known, well-typed values."""
    if not isinstance(config, dict) or not isinstance(config.get("ppo"), dict):
        raise InputError(f"{where}: a PPO config needs a 'ppo' mapping")
    for section, allowed in (("ppo", PPO_SETTINGS), ("search", PPO_SETTINGS | {"objective_weight"})):
        values = config.get(section) or {}
        if not isinstance(values, dict):
            raise InputError(f"{where}: '{section}' should be a mapping, got {values!r}")
        for key, value in values.items():
            if key not in allowed:
                raise InputError(not_a_setting(where, section, key, sorted(allowed)))
            _check_setting(f"{section}.{key}", value, where)
    policy_kwargs(config.get("policy") or {}, where)
    if config.get("pretrain") is not None:
        from moirs_gym.agents.imitation import check_pretrain

        check_pretrain(config["pretrain"], where)
    return config


def _finite(value: Any) -> bool:
    """A finite int or float, not a bool (an integer too large for a float is not one)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def _check_setting(name: str, value: Any, where: str) -> None:
    key = name.split(".")[-1]
    number = _finite(value)
    if key == "learning_rate":
        try:
            learning_rate(value, name)
        except InputError as e:
            raise InputError(f"{where}: {e}") from None
    elif key in _INT_SETTINGS:
        if not (isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= _INT_SETTINGS[key]):
            raise InputError(f"{where}: {expected_integer(value, 1, _INT_SETTINGS[key], name)}")
    elif key == "normalize_advantage":
        if not isinstance(value, bool):
            raise InputError(f"{where}: {name}: expected true or false, got {value!r}")
    elif not (number or (value is None and key in _OPTIONAL_NUMBER_SETTINGS)):
        raise InputError(f"{where}: {name}: expected a number, got {shown(value)}")
    elif value is None:
        pass
    elif key in _UNIT_SETTINGS and not 0 <= value <= 1:
        raise InputError(f"{where}: {name}: expected a number in [0, 1], got {shown(value)}")
    elif key in _POSITIVE_SETTINGS and not value > 0:
        raise InputError(f"{where}: {name}: expected a number > 0, got {shown(value)}")
    elif value < 0:
        raise InputError(f"{where}: {name}: expected a number >= 0, got {shown(value)}")


def policy_kwargs(policy: Any, where: str = "config") -> dict[str, Any]:
    """MaskablePPO's ``policy_kwargs`` from a config's ``policy`` section: ``net_arch``, ``activation``,
    ``features`` (``flatten``, SB3's default, or ``sets``: :class:`moirs_gym.agents.encoder.SetFeatures`)
    and ``features_dim``."""
    import torch

    if not isinstance(policy, dict) or set(policy) - {"net_arch", "activation", "features", "features_dim"}:
        raise InputError(
            f"{where}: policy: expected a mapping of net_arch, activation, features and features_dim, got {policy!r}"
        )
    kwargs: dict[str, Any] = {}
    features = policy.get("features", "flatten")
    if features not in EXTRACTORS:
        raise InputError(f"{where}: policy.features: expected one of {', '.join(EXTRACTORS)}, got {features!r}")
    dim = policy.get("features_dim", 64)
    if isinstance(dim, bool) or not isinstance(dim, int) or not 4 <= dim <= 1024 or dim % 4:
        raise InputError(f"{where}: policy.features_dim: expected a multiple of 4 in 4..1024, got {dim!r}")
    if features == "sets":
        from moirs_gym.agents.encoder import SetFeatures

        kwargs.update(features_extractor_class=SetFeatures, features_extractor_kwargs={"dim": dim})
    if "net_arch" in policy:
        arch = policy["net_arch"]
        nets = list(arch.values()) if isinstance(arch, dict) and set(arch) == {"pi", "vf"} else [arch]
        for net in nets:
            if not (
                isinstance(net, list)
                and len(net) <= MAX_LAYERS
                and all(isinstance(n, int) and not isinstance(n, bool) and 1 <= n <= MAX_UNITS for n in net)
            ):
                raise InputError(
                    f"{where}: policy.net_arch: expected up to {MAX_LAYERS} layer sizes in 1..{MAX_UNITS} "
                    f"(or {{pi: [...], vf: [...]}}), got {arch!r}"
                )
        kwargs["net_arch"] = arch
    if "activation" in policy:
        if policy["activation"] not in ACTIVATIONS:
            raise InputError(
                f"{where}: policy.activation: expected one of {', '.join(ACTIVATIONS)}, got {policy['activation']!r}"
            )
        kwargs["activation_fn"] = getattr(torch.nn, ACTIVATIONS[policy["activation"]])
    return kwargs


def learning_rate(value: Any, name: str = "ppo.learning_rate") -> float | Any:
    """The config's ``ppo.learning_rate``: a number, or ``{initial: a, final: b}`` for a linear decay.

    The decay runs over the whole ``--timesteps`` of a run (SB3's progress, which a resumed run
    continues), so the last updates are small and the final policy is not a noisy late one.
    """
    from stable_baselines3.common.utils import LinearSchedule

    if isinstance(value, dict):
        if set(value) != {"initial", "final"}:
            raise InputError(f"{name}: expected a number or {{initial, final}}, got keys {sorted(value, key=str)}")
        ends = [value["initial"], value["final"]]
        if not all(_finite(v) and v >= 0 for v in ends):
            raise InputError(f"{name}: initial and final should be numbers >= 0, got {shown(ends)}")
        return LinearSchedule(float(value["initial"]), float(value["final"]), 1.0)
    if not (_finite(value) and value > 0):  # an integer too large for a float is not one
        raise InputError(f"{name}: expected a positive number or {{initial, final}}, got {shown(value)}")
    return float(value)


def new_model(
    env: Any, config: dict[str, Any], seed: int | None, tensorboard_log: str | None = None, verbose: int = 0
) -> MaskablePPO:
    """A fresh MaskablePPO with the config's hyper-parameters on ``env`` (a Gymnasium env or a VecEnv)."""
    from sb3_contrib import MaskablePPO

    ppo = dict(config["ppo"])
    if "learning_rate" in ppo:
        ppo["learning_rate"] = learning_rate(ppo["learning_rate"])
    return MaskablePPO(
        POLICY_CLASS,
        env,
        seed=seed,
        device="cpu",
        tensorboard_log=tensorboard_log,
        verbose=verbose,
        policy_kwargs=policy_kwargs(config.get("policy") or {}),
        **ppo,
    )


def versions() -> dict[str, str]:
    """The versions a run or a policy file records: Python and the packages that shape a policy."""
    import platform

    import gymnasium
    import sb3_contrib
    import stable_baselines3
    import torch

    import moirs_gym

    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "torch": str(torch.__version__),
        "gymnasium": gymnasium.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "sb3_contrib": sb3_contrib.__version__,
        "moirs_gym": moirs_gym.__version__,
    }


def check_policy(path: str | Path, trust_model: bool = False) -> dict[str, Any] | None:
    """Check ``--model`` before any work: its description, layout and config (not its tensors).

    Returns the description, or None for a stable-baselines3 zip (allowed only with ``trust_model``).
    """
    if policy_file.check_safe(path, trust_model) == "sb3":
        _check_spaces(load_model(path, trust_model=True), path)
        return None
    description = policy_file.read_description(path)
    env = DesignEnv()
    policy_file.check_layout(path, description, env.observation_space, env.action_space)
    _rebuild_config(description, f"policy file {path}")
    return description


def _check_spaces(model: Any, path: str | Path) -> None:
    """A (trusted) SB3 model's spaces are DesignEnv's: the designers feed it the env's observations."""
    env = DesignEnv()
    theirs, ours = model.observation_space, env.observation_space
    if theirs != ours or model.action_space != env.action_space:
        keys = sorted(theirs.spaces) if hasattr(theirs, "spaces") else theirs
        raise InputError(
            f"{path}: its observation space ({keys}) is not DesignEnv's ({sorted(ours.spaces)}); the designers "
            "feed a policy the env's own observations (train without ActionMaskObservation: MaskablePPO takes "
            "the masks from env.action_masks())"
        )


def _rebuild_config(description: dict[str, Any], where: str) -> dict[str, Any]:
    """The config a policy file's model is rebuilt from: its training config with its network."""
    config = description["config"]
    if isinstance(config, dict):  # a read file's is (its description is checked); save_model's may not be
        config = {**config, "policy": description["policy_kwargs"]}
    return check_config(config, where)


def load_model(
    path: str | Path,
    env: Any = None,
    *,
    trust_model: bool = False,
    training: bool = False,
    seed: int | None = None,
    tensorboard_log: str | None = None,
    **ppo: Any,
) -> MaskablePPO:
    """Rebuild a MaskablePPO (CPU) from a policy file (:mod:`moirs_gym.agents.policy_file`); an SB3 zip only if trusted.

    Args:
        path: a policy file, or with ``trust_model`` a stable-baselines3 zip; a shipped one may be named by
            its checkout path (``assets/policies/...``) from any folder, as on the command line.
        env: the env or VecEnv it will run on (default: a :class:`DesignEnv`, enough to design with);
            a policy made for another observation layout is refused.
        trust_model: read a stable-baselines3 zip; that unpickles its entries, which runs any code
            they hold, so only for files whose source is trusted.
        training: also restore the optimiser state and the update count (``train.py --resume``); a
            file without them (an exported policy) is refused.
        seed: seeds PPO as :func:`new_model` does (None: no seeding).
        tensorboard_log: as for :func:`new_model`.
        ppo: hyper-parameters that replace the file's (e.g. the per-task search's ``n_steps``).
    """
    path = shipped(path)
    if policy_file.check_safe(path, trust_model) == "sb3":
        from sb3_contrib import MaskablePPO

        return MaskablePPO.load(path, env=env, device="cpu", tensorboard_log=tensorboard_log, **ppo)
    pf = policy_file.read(path, optimizer=training)
    d, where = pf.description, f"policy file {path}"
    if training and pf.optimizer is None:
        raise PolicyFileError(f"{where} holds no optimiser state (an exported policy); resuming needs a checkpoint")
    config = _rebuild_config(d, where)
    env = DesignEnv() if env is None else env
    policy_file.check_layout(path, d, env.observation_space, env.action_space)
    model = new_model(env, {**config, "ppo": {**config["ppo"], **ppo}}, seed, tensorboard_log)
    try:
        model.policy.load_state_dict(pf.weights, strict=True)
    except RuntimeError as e:
        raise PolicyFileError(
            f"{where}: its weights do not fit the network it describes ({one_line(e)[:300]})"
        ) from None
    if pf.optimizer is not None:
        _load_optimizer(model.policy, pf.optimizer, where)
        model._n_updates = d["training"]["n_updates"]
    model.num_timesteps = d["num_timesteps"]
    return model


def _load_optimizer(policy: Any, state: dict[str, Any], where: str) -> None:
    """Restore the optimiser state; its Adam moments must have the shapes of the parameters they follow."""
    params = list(policy.parameters())
    moments = state["state"]
    fits = isinstance(moments, dict) and all(
        isinstance(i, int)
        and 0 <= i < len(params)
        and isinstance(m, dict)
        and all(tuple(getattr(m[k], "shape", ())) == params[i].shape for k in ("exp_avg", "exp_avg_sq") if k in m)
        for i, m in moments.items()
    )
    try:
        if not fits:
            raise ValueError("moments of other shapes than the parameters")
        policy.optimizer.load_state_dict(state)
    except (ValueError, KeyError, TypeError) as e:  # torch's complaints about the file's optimiser state
        raise PolicyFileError(f"{where}: its optimiser state does not fit the network ({one_line(e)[:300]})") from None


def save_model(model: Any, path: str | Path, *, env_id: str, config: dict[str, Any], training: bool = True) -> Path:
    """Write ``model`` as a policy file trained on ``env_id`` with ``config``, atomically.

    ``training``: also the optimiser state and the update count, so ``train.py --resume`` continues
    exactly (a checkpoint, three times the size); without them it is a policy to design with.

    Raises:
        InputError: ``config`` is not one :func:`load_model` rebuilds the model from (checked here, so
            no file is written that loading would refuse).
    """
    p = model.policy
    names = {cls: name for name, cls in ACTIVATIONS.items()}
    if p.activation_fn.__name__ not in names:
        raise ValueError(f"save_model: activation {p.activation_fn.__name__} is none of {', '.join(ACTIVATIONS)}")
    description = {
        "format": policy_file.FORMAT,
        "format_version": policy_file.FORMAT_VERSION,
        "algorithm": policy_file.ALGORITHM,
        "policy_class": POLICY_CLASS,
        "env_id": env_id,
        "layout_version": LAYOUT_VERSION,
        "library": fingerprint(),
        **policy_file.space_layout(model.observation_space, model.action_space),
        "policy_kwargs": {"net_arch": p.net_arch, "activation": names[p.activation_fn.__name__], **_features(p)},
        "config": config,
        "num_timesteps": int(model.num_timesteps),
        "versions": versions(),
    }
    if training:
        # The seed too: a resumed run must go on with it (train.py refuses another --seed).
        seeded = {"seed": int(model.seed)} if model.seed is not None else {}
        description["training"] = {"n_updates": int(model._n_updates), **seeded}
    _rebuild_config(description, f"save_model {path}: config")
    return policy_file.write(path, description, p.state_dict(), p.optimizer.state_dict() if training else None)


def _features(policy: Any) -> dict[str, Any]:
    """The ``policy`` section's extractor settings of a built policy (none for SB3's default)."""
    from moirs_gym.agents.encoder import SetFeatures

    extractor = policy.features_extractor
    return {"features": "sets", "features_dim": extractor.dim} if isinstance(extractor, SetFeatures) else {}


def export_policy(
    src: str | Path, dst: str | Path, *, trust_model: bool = False, record: str | Path | None = None
) -> Path:
    """Write ``src``'s policy without its optimiser state: the file to ship (Adam's moments are 2/3 of a checkpoint).

    The Adam moments are only needed to resume training exactly (``train.py --resume`` takes a
    checkpoint); designing with the policy, or warm-starting a per-task search, does not use them.
    With ``trust_model``, ``src`` may be a stable-baselines3 zip (loading it runs the code pickled
    in it): it is converted, and ``record``, the ``config.yaml`` train.py wrote beside it, gives the
    env id and the config it was trained with (a zip does not say).
    """
    if policy_file.check_safe(src, trust_model) == "policy":
        pf = policy_file.read(src)
        description = {k: v for k, v in pf.description.items() if k != "training"}
        return policy_file.write(dst, description, pf.weights)
    if record is None:
        raise InputError(
            f"export_policy {src}: converting a stable-baselines3 zip needs record= (its run's config.yaml)"
        )
    run = read_config_file(record)
    if not isinstance(run, dict) or not isinstance(run.get("args"), dict) or "env" not in run["args"]:
        raise InputError(f"export_policy record {record}: not a train.py config.yaml (no args.env)")
    config = check_config(run.get("config"), f"{record} config")
    model = load_model(src, trust_model=True)
    differ = {
        k: (getattr(model, k), v)
        for k, v in config["ppo"].items()
        if isinstance(getattr(model, k, None), (int, float)) and getattr(model, k) != v
    }
    if differ:
        raise InputError(f"export_policy: {src} was not trained with {record}'s config (model, config: {differ})")
    made = {"env_id": run["args"]["env"], "layout_version": LAYOUT_VERSION}
    made.update(policy_file.space_layout(model.observation_space, model.action_space))
    fresh = DesignEnv()
    policy_file.check_layout(src, made, fresh.observation_space, fresh.action_space)
    return save_model(model, dst, env_id=run["args"]["env"], config=config, training=False)


class _ArchiveEvaluator:
    """Stands in for the env's evaluator: every evaluation goes through (and is counted by) an archive."""

    def __init__(self, archive: Archive) -> None:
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

    ``objective_weight``: the env's ``light_arm`` reward term (:func:`moirs_gym.env.reward_terms`),
    which a per-task search needs to tell good feasible designs from poor ones.
    """

    def __init__(self, archive: Archive, objective_weight: float = 0.0) -> None:
        super().__init__(task=archive.task, eval_seed=archive.eval_seed, objective_weight=objective_weight)
        self._archive_evaluator = _ArchiveEvaluator(archive)

    @property
    def evaluator(self) -> _ArchiveEvaluator:  # type: ignore[override]
        """The archive's stand-in evaluator, so every episode's evaluation counts against the run's budget."""
        return self._archive_evaluator


_GLOBAL_RNGS_LOCK = threading.RLock()


@contextlib.contextmanager
def _seeded_rngs(seed: int) -> Iterator[None]:
    """torch's global generator seeded with ``seed`` for the policy's draws (SB3's ``predict`` samples from it),
    then given back as it was, with Python's and numpy's global ones (SB3's ``set_random_seed`` reseeds all
    three): the caller's are not reseeded, and designers in other threads wait, so their draws do not
    interleave (the same seed gives the same designs in a thread as alone)."""
    import random

    import torch

    with _GLOBAL_RNGS_LOCK, torch.random.fork_rng(devices=[]):
        python, numpy = random.getstate(), np.random.get_state()
        try:
            torch.manual_seed(seed)
            yield
        finally:
            random.setstate(python)
            np.random.set_state(numpy)


def _act(model: Any, obs: dict, mask: np.ndarray, deterministic: bool, temperature: float) -> int:
    """One masked action; a temperature above 1 flattens the policy's distribution (more exploration)."""
    if deterministic or temperature == 1.0:
        action, _ = model.predict(obs, action_masks=mask, deterministic=deterministic)
        return int(action)
    return _draw(model, obs, mask, temperature)[0]


def _draw(model: Any, obs: dict, masks: np.ndarray, temperature: float) -> list[int]:
    """Masked actions drawn from the policy's distribution at ``temperature`` (one per observation of a batch)."""
    import torch

    obs_t, _ = model.policy.obs_to_tensor(obs)
    with torch.no_grad():
        logits = model.policy.get_distribution(obs_t, action_masks=masks).distribution.logits
        return torch.distributions.Categorical(logits=logits / temperature).sample().reshape(-1).tolist()


def _race(logits: Any, allowed: Any, inverse: Any, temperature: float) -> Any:
    """``Categorical(logits=masked[inverse] / temperature).sample()`` for ``logits`` masked to ``allowed``
    (the forbidden ones at ``_MASKED_LOGIT``): the same actions and generator state, cheaper.

    The rows' distributions are computed once per distinct row, not per sample: Categorical's
    normalisation (``logits - logsumexp``) and softmax work row by row. The logsumexp is ATen's own
    (amax, exp of the differences, sum, log, add the max) but exponentiates 0 for a forbidden action
    and zeroes it after: its exp underflows to 0 anyway, and torch takes ~70 times as long over an
    underflowing exp as over another. Then, for one sample a row, torch's ``multinomial`` is an
    exponential race (ATen's Distributions.cpp): ``argmax(p / q)`` with ``q`` drawn by ``exponential_``
    in the shape of ``p`` (every sample's row: the generator advances as before), after checks that
    ``p`` holds no NaN, inf or negative value, which the softmax of finite logits never gives. The same
    draws and generator state bit for bit (tests/test_ppo.py), and the same probabilities.
    """
    import torch

    logits, forbidden = torch.where(allowed, logits, _MASKED_LOGIT) / temperature, ~allowed
    top = logits.amax(-1, keepdim=True)
    exp = (logits - top).masked_fill_(forbidden, 0.0).exp_().masked_fill_(forbidden, 0.0)
    probs = torch.softmax(logits - exp.sum(-1, keepdim=True).log_().add_(top), -1)[inverse]
    q = torch.empty_like(probs).exponential_(1)
    return torch.div(probs, q, out=q).argmax(-1)


def rollout(
    model: Any, env: DesignEnv, deterministic: bool, options: dict | None = None, temperature: float = 1.0
) -> tuple[float, dict]:
    """One masked episode of ``model`` on ``env``; returns (return, final info)."""
    obs, info = env.reset(options=options)
    total, done = 0.0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(
            _act(model, obs, env.action_masks(), deterministic, temperature)
        )
        total += float(reward)
        done = terminated or truncated
    return total, info


def sample_designs(
    policy: Any, archive: Archive, k: int, temperature: float = 1.0, history: list[dict] | None = None
) -> list[Design]:
    """Up to ``k`` distinct designs of ``policy`` on the archive's task, each evaluated once through it.

    The first episode is the deterministic (zero-shot) one; then sampled episodes until ``k``
    distinct designs are evaluated or ``MAX_EPISODES_PER_EVALUATION * k`` episodes ran. A confident
    policy repeats itself (a repeat is a free archive look-up, but adds nothing), so after each
    repeat the temperature rises by ``REPEAT_HEATING`` (up to ``MAX_TEMPERATURE``), and drops back
    to ``temperature`` once a new design comes.
    """
    env = ArchiveEnv(archive)
    designs: list[Design] = []
    heat = temperature
    for episode in range(MAX_EPISODES_PER_EVALUATION * k):
        if len(designs) >= k or archive.remaining == 0:
            break
        _, info = rollout(policy, env, deterministic=episode == 0, temperature=heat)
        design = Design.parse(info["design"]) if "evaluation" in info else None
        if design is None or design in designs:
            heat = min(heat * REPEAT_HEATING, MAX_TEMPERATURE)  # a repeat: sample further from the mode
            continue
        heat = temperature
        designs.append(design)
        if history is not None:
            history.append(history_row(len(designs), archive, [archive.evaluations[design]], "ppo"))
    return designs


def _cell_actor(model: Any, task_obs: dict[str, np.ndarray]) -> Any:
    """The policy's action logits for a batch of design rows on one cell, or None if it cannot be split.

    With the flattening features extractor the policy's first layer reads the cell's 2,584 numbers and
    the design's 132; the cell's share is the same for every sample, so it is computed once (over 1024
    samples a gene that layer was most of a pass). The same logits as the policy's, up to rounding.
    """
    import torch
    from stable_baselines3.common.torch_layers import CombinedExtractor
    from torch import nn

    policy = model.policy
    extractor, net = policy.pi_features_extractor, policy.mlp_extractor.policy_net
    if not (
        isinstance(extractor, CombinedExtractor)
        and all(isinstance(m, nn.Flatten) for m in extractor.extractors.values())
        and "design" in extractor.extractors
        and len(net) > 0
        and isinstance(net[0], nn.Linear)
    ):
        return None
    first = net[0]
    with torch.no_grad():
        bias, start = first.bias.clone(), 0
        for key in extractor.extractors:  # the order the extractor concatenates its parts in
            width = int(np.prod(policy.observation_space[key].shape))
            weight = first.weight[:, start : start + width]
            if key == "design":
                design_weight = weight
            else:
                bias += weight @ torch.as_tensor(task_obs[key], dtype=torch.float32).reshape(-1)
            start += width

    def logits(designs: np.ndarray) -> Any:
        with torch.no_grad():
            hidden = net[1:](nn.functional.linear(torch.as_tensor(designs, dtype=torch.float32), design_weight, bias))
            return policy.action_net(hidden)

    return logits


def complete_designs(
    model: Any, task: Task, prefixes: Sequence[tuple[Gene, ...]], temperature: float = 1.0
) -> list[Design]:
    """The policy's sampled completion of each design prefix on ``task``, as its masked episodes would
    go, without evaluating: the open prefixes advance together, one batched policy pass per gene,
    until STOP or until nothing but STOP is allowed."""
    with gc_paused():  # thousands of prefixes and designs a task (refine's reason)
        return _complete_designs(model, task, prefixes, temperature)


def _complete_designs(model: Any, task: Task, prefixes: Sequence[tuple[Gene, ...]], temperature: float) -> list[Design]:
    import torch

    task_obs = encode_task(task)
    actor = _cell_actor(model, task_obs)
    cons = task.conventional_only
    # The samples share most of their prefixes: each distinct prefix is a node of a tree, and its mask,
    # encoding and (with ``actor``) logits are computed once for all the samples standing on it.
    nodes: list[tuple[Gene, ...]] = []
    masks: list[np.ndarray] = []
    opens: list[bool] = []  # whether a gene may still follow
    rows: dict[int, np.ndarray] = {}
    children: dict[tuple[int, int], int] = {}
    start: dict[tuple[Gene, ...], int] = {}
    # A mask turns on the prefix's length, last variant and variants only (env.gene_mask's cache key, and
    # can_stop's rules), so it is computed once per key; a node's key follows from its parent's.
    keys: list[tuple[int, str | None, tuple[str, ...]]] = []
    by_key: dict[tuple[int, str | None, tuple[str, ...]], tuple[np.ndarray, bool]] = {}

    def node_of(prefix: tuple[Gene, ...], key: tuple[int, str | None, tuple[str, ...]]) -> int:
        entry = by_key.get(key)
        if entry is None:
            mask = action_mask(prefix, cons)
            entry = by_key[key] = mask, bool(mask[:STOP].any())
        nodes.append(prefix)
        keys.append(key)
        masks.append(entry[0])
        opens.append(entry[1])
        return len(nodes) - 1

    at = []  # the node each sample stands on
    for prefix in map(tuple, prefixes):
        if prefix not in start:
            variants = tuple(sorted(g.variant for g in prefix))
            start[prefix] = node_of(prefix, (len(prefix), prefix[-1].variant if prefix else None, variants))
        at.append(start[prefix])
    open_ = [i for i, n in enumerate(at) if opens[n]]
    while open_:
        here = np.array([at[i] for i in open_])
        unique, inverse = np.unique(here, return_inverse=True)
        new = [int(n) for n in unique if n not in rows]
        if new:
            rows.update(zip(new, encode_designs([nodes[n] for n in new]), strict=True))
        designs = np.stack([rows[int(n)] for n in unique])
        allowed = np.stack([masks[int(n)] for n in unique])
        if actor is None:
            obs = {"design": designs[inverse], **{k: np.repeat(v[None], len(open_), 0) for k, v in task_obs.items()}}
            actions = _draw(model, obs, allowed[inverse], temperature)
        else:  # the actor's logits carry no gradient
            actions = _race(actor(designs), torch.as_tensor(allowed), torch.as_tensor(inverse), temperature).tolist()
        still = []
        for i, a in zip(open_, actions, strict=True):
            if a != STOP:
                n = children.get((at[i], a))
                if n is None:
                    (length, _, variants), gene = keys[at[i]], ACTION_GENES[a]
                    key = length + 1, gene.variant, tuple(sorted((*variants, gene.variant)))
                    n = children[at[i], a] = node_of((*nodes[at[i]], gene), key)
                at[i] = n
                if opens[n]:
                    still.append(i)
        open_ = still
    return [Design.of_genes(nodes[n]) for n in at]


def screened_designs(
    policy: Any,
    archive: Archive,
    k: int,
    surrogate: Any,
    candidates: int = DEFAULT_CANDIDATES,
    temperature: float = 1.0,
    history: list[dict] | None = None,
    refine_width: int = 0,
    refine_rounds: int = 0,
    spread_out: bool = False,
) -> tuple[list[Design], int]:
    """The ``k`` designs the surrogate ranks most likely feasible among ``candidates`` policy samples
    (and, with ``refine_rounds``, the neighbours a beam search of ``refine_width`` finds from them:
    :func:`moirs_gym.agents.surrogate.refine`), evaluated through the archive; returns them and the
    number of distinct candidates sampled. ``spread_out``: no two of them one gene apart while the
    ranking has others (:func:`moirs_gym.agents.surrogate.spread`)."""
    from moirs_gym.agents.surrogate import refine, spread

    task = archive.task
    pool = list(dict.fromkeys(complete_designs(policy, task, [()] * candidates, temperature)))
    score = surrogate.screen(task, GENERALIST_OBJECTIVE_WEIGHT)
    ranked = refine(task, pool, score, refine_width, refine_rounds)
    n = min(k, archive.remaining)
    chosen = spread(task, ranked, n) if spread_out else ranked[:n]
    evaluations = archive.evaluate(chosen)
    if history is not None:
        history.append(history_row(1, archive, [e for e in evaluations if e is not None], "ppo screened"))
    return chosen, len(pool)


def _check_candidates(candidates: int) -> None:
    if not 1 <= candidates <= MAX_CANDIDATES:
        raise InputError(f"candidates must be in 1..{MAX_CANDIDATES}, got {candidates}")


def _policy_of(model: str | Path | Any, trust_model: bool) -> Any:
    return load_model(model, trust_model=trust_model) if isinstance(model, (str, Path)) else model


@with_torch_threads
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
    trust_model: bool = False,
    temperature: float = 1.0,
    surrogate: str | Path | Any | None = None,
    candidates: int | None = None,
    refine_width: int | None = None,
    refine_rounds: int | None = None,
    spread_out: bool = GENERALIST_SPREAD,
) -> DesignResult:
    """Design for ``task`` with a trained policy: zero-shot (``samples=1``, deterministic) or best-of-K.

    With a ``surrogate`` (:mod:`moirs_gym.agents.surrogate`), the K evaluated designs are instead the
    K that it ranks most likely feasible among ``candidates`` sampled ones and the neighbours its beam
    search finds from them (:func:`screened_designs`): still K evaluations, the sampling, search and
    ranking cost none.

    Args:
        task: the new task.
        model: a MaskablePPO model or the path of its policy file (:func:`load_model`).
        samples: K distinct designs (:func:`sample_designs`); 1 = the deterministic episode only.
        seed: seeds the sampling (torch's generator) of best-of-K.
        workers: evaluator processes (a single episode at a time: 1 is the sensible value).
        progress: called after each new evaluation with (evaluations so far, status).
        eval_seed, settings: the evaluator's seed and settings.
        budget: if given, caps the unique evaluations (default: ``samples``).
        trust_model: ``model`` may be a stable-baselines3 zip (loading it runs the code it holds).
        temperature: of the sampled episodes (1: the policy's own distribution).
        surrogate: a :class:`moirs_gym.agents.surrogate.Surrogate` or its file, to screen samples with.
        candidates: with a surrogate, the policy designs sampled for it to rank (default
            :data:`DEFAULT_CANDIDATES`; zero-shot, that of :data:`ZERO_SHOT_SCREEN`).
        refine_width, refine_rounds: with a surrogate, its beam search from the samples (:func:`screened_designs`;
            default :data:`GENERALIST_REFINE`; zero-shot, that of :data:`ZERO_SHOT_SCREEN`).
        spread_out: with a surrogate, no two of the K one gene apart while others rank (:func:`screened_designs`).
    """
    task = run_inputs(task, budget, seed, workers)
    from moirs_gym.agents.surrogate import load_surrogate

    check_count(samples, "samples", 1, MAX_SAMPLES)
    given = (candidates, refine_width, refine_rounds)
    defaults = screen_settings(samples)
    candidates, refine_width, refine_rounds = (d if g is None else g for g, d in zip(given, defaults, strict=True))
    _check_candidates(candidates)
    policy = _policy_of(model, trust_model)
    screen = load_surrogate(surrogate)
    history: list[dict] = []
    with (
        _seeded_rngs(seed),
        Archive(task, min(samples, budget or samples), workers, eval_seed, settings, progress) as archive,
    ):
        if screen is None:
            designs = sample_designs(policy, archive, samples, temperature, history)
        else:
            refined = {"refine_width": refine_width, "refine_rounds": refine_rounds, "spread_out": spread_out}
            designs, pooled = screened_designs(
                policy, archive, samples, screen, candidates, temperature, history, **refined
            )
        if archive.best is None:  # the policy only ever took invalid actions (it is masked: should not happen)
            raise RuntimeError("the policy produced no complete design")
        params = {
            "mode": ("zero-shot" if samples == 1 else "best-of-k") + ("" if screen is None else "-screened"),
            "samples": samples,
            "distinct": len(designs),
            "temperature": temperature,
            "eval_seed": eval_seed,
        }
        if screen is not None:
            params.update(candidates=candidates, distinct_candidates=pooled)
            params.update(refine_width=refine_width, refine_rounds=refine_rounds, spread_out=spread_out)
            if isinstance(surrogate, (str, Path)):
                params["surrogate"] = str(surrogate)
        if isinstance(model, (str, Path)):
            params["model"] = str(model)
        return result_from("ppo", archive, history, seed, params)


@with_torch_threads
def run_ppo_ga(
    task: Task,
    *,
    model: str | Path | Any,
    budget: int = 200,
    seed: int = 0,
    workers: int = 1,
    progress: Progress | None = None,
    samples: int = 16,
    population: int = PPO_GA_POPULATION,
    generations: int = 200,
    eval_seed: int = 0,
    settings: Settings | None = None,
    trust_model: bool = False,
    temperature: float = 1.0,
    surrogate: str | Path | Any | None = None,
    screen_factor: int = 4,
    local_fraction: float | None = None,
    candidates: int = DEFAULT_CANDIDATES,
    refine_width: int = 0,
    refine_rounds: int = 0,
) -> DesignResult:
    """Policy-seeded GA: ``samples`` distinct policy designs start the GA, which spends the rest of ``budget``.

    The GA's ``population`` is :data:`PPO_GA_POPULATION`, the start's size: random designs fill
    in only where the policy gave fewer distinct ones (or a larger population is asked for).

    With a ``surrogate`` (a :class:`moirs_gym.agents.surrogate.Surrogate` or its file) the start is
    instead the ``samples`` designs it ranks likeliest feasible of ``candidates`` policy samples (as
    the screened generalist), the GA evaluates only the child it ranks first of each
    ``screen_factor`` it breeds, and its final climb tries the neighbours it ranks first;
    ``local_fraction`` (the climb's share of the budget) is then the GA's screened default unless
    given (:data:`moirs_gym.agents.ga.SCREENED_LOCAL_FRACTION`). Everything goes through one archive,
    so the policy's evaluations count against the same budget.
    """
    task = run_inputs(task, budget, seed, workers)
    from moirs_gym.agents.ga import GA
    from moirs_gym.agents.surrogate import load_surrogate

    _check_candidates(candidates)
    policy = _policy_of(model, trust_model)
    screen = load_surrogate(surrogate)
    with _seeded_rngs(seed), Archive(task, budget, workers, eval_seed, settings, progress) as archive:
        history: list[dict] = []
        if screen is None:
            designs = sample_designs(policy, archive, min(samples, budget), temperature, history)
        else:
            designs, distinct = screened_designs(
                policy,
                archive,
                min(samples, budget),
                screen,
                candidates,
                temperature,
                history,
                refine_width,
                refine_rounds,
            )
        ga = GA(
            task,
            archive,
            np.random.default_rng(seed),
            population,
            generations,
            initial=designs,
            screen=screen.screen(task) if screen is not None else None,
            screen_factor=screen_factor,
            local_fraction=local_fraction,
        )
        ga.run()
        params = {
            "mode": "policy-seeded-ga" if screen is None else "policy-seeded-screened-ga",
            "samples": samples,
            "distinct": len(designs),
            "population": population,
            "generations": generations,
            "temperature": temperature,
            "eval_seed": eval_seed,
        }
        if screen is not None:
            params.update(screen_factor=screen_factor, candidates=candidates, distinct_candidates=distinct)
            params.update(refine_width=refine_width, refine_rounds=refine_rounds)
        if screen is not None or local_fraction is not None:
            params["local_fraction"] = ga.local_fraction
        if isinstance(surrogate, (str, Path)):
            params["surrogate"] = str(surrogate)
        if isinstance(model, (str, Path)):
            params["model"] = str(model)
        return result_from("ppo-ga", archive, history + ga.history, seed, params)


def run_record(job: tuple) -> dict:
    """:func:`moirs_gym.agents.ga.run_record` for the policy-seeded GA: ``job`` is (task name, seed,
    budget, options), the options :func:`run_ppo_ga`'s with ``policy``, the policy file (in the record as
    given); module level, so a process pool can run it."""
    from moirs_gym.agents.ga import study_record
    from moirs_gym.references import task_by_name

    name, seed, budget, params = job
    options = {k: v for k, v in params.items() if k != "policy"}
    result = run_ppo_ga(task_by_name(name), model=params["policy"], budget=budget, seed=seed, **options)
    return study_record(name, seed, budget, params, result)


@with_torch_threads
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
    trust_model: bool = False,
) -> DesignResult:
    """Per-task search: train PPO on ``task`` until ``budget`` unique designs are evaluated; return the best.

    Args:
        task: the task.
        budget: unique evaluations (one episode = one evaluation; repeated designs are free look-ups).
        seed: seeds PPO (network init, sampling).
        workers: evaluator processes (episodes run one at a time: 1 is the sensible value).
        progress: called after each new evaluation.
        model: warm start from this generalist's policy file (its weights and hyper-parameters; the
            config's ``search`` section sets the rollout and learning-rate values for the short run).
        config: the PPO config (path or dict; default ``agents/configs/ppo.yaml``).
        eval_seed, settings: the evaluator's seed and settings.
        trust_model: ``model`` may be a stable-baselines3 zip (loading it runs the code it holds).
    """
    task = run_inputs(task, budget, seed, workers)
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import Logger

    cfg = config if isinstance(config, dict) else load_config(config)
    search = dict(cfg.get("search") or {})
    objective_weight = float(search.pop("objective_weight", 0.0))
    history: list[dict] = []

    with _seeded_rngs(seed), Archive(task, budget, workers, eval_seed, settings, progress) as archive:
        env = ArchiveEnv(archive, objective_weight)
        if model is not None:
            policy = load_model(model, env=env, trust_model=trust_model, **search)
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
        # A logger that writes nowhere: learn() would otherwise make SB3's default one, whose folder
        # $TMPDIR/SB3-<date-time> it creates (empty) on every run.
        policy.set_logger(Logger(folder=None, output_formats=[]))
        policy.learn(total_timesteps=steps, callback=_Budget(), reset_num_timesteps=True)
        params = {"mode": "search", "eval_seed": eval_seed, "objective_weight": objective_weight, **search}
        if model is not None:
            params["model"] = str(model)
        return result_from("ppo-search", archive, history, seed, params)


def run_ppo(
    task: Task,
    *,
    budget: int | None = None,
    seed: int = 0,
    workers: int = 1,
    progress: Progress | None = None,
    model: str | Path | None = None,
    samples: int = DEFAULT_SAMPLES,
    **kw: Any,
) -> DesignResult:
    """``moirs-gym design --agent ppo --model FILE``: the generalist, best of ``samples`` distinct designs."""
    if model is None:
        raise InputError("--agent ppo needs a trained policy (--model PATH); a per-task search is --agent ppo-search")
    return run_generalist(
        task, model=model, samples=samples, seed=seed, workers=workers, progress=progress, budget=budget, **kw
    )


def evaluate_policy_on(
    model: Any, tasks: Sequence[Task], deterministic: bool = True, env: DesignEnv | None = None
) -> dict[str, float]:
    """Success rate, mean objective of feasible designs, mean reward, mean DoF and mean score of one episode per task.

    Used by the training callback on held-out tasks. ``env``: a plain :class:`DesignEnv` to reuse
    (its evaluator's PyBullet client and caches are kept between calls); one is made and closed if None.
    """
    own = env is None
    env = env or DesignEnv(task=tasks[0])
    rewards, successes, objectives, dofs, scores = [], [], [], [], []
    try:
        for task in tasks:
            total, info = rollout(model, env, deterministic, options={"task": task})
            rewards.append(total)
            successes.append(bool(info.get("is_success", False)))
            if "score" in info:
                scores.append(info["score"])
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
        "mean_score": float(np.mean(scores)) if scores else float("nan"),  # tasks with a Design-v1 reference
    }
