"""Train the generalist designer: MaskablePPO on a design environment (docs/ppo.md).

    python train.py --env moirs/Design-v0 --timesteps 150000 --seed 0 --n-envs 2 --out runs/NAME \
        [--config agents/configs/ppo.yaml] [--resume runs/NAME/checkpoints/ppo_20000_steps.policy.zip]

Writes into ``--out``: ``model.policy.zip`` (the final policy, what ``moirs-gym design --model``
takes), ``config.yaml`` (the config, the CLI arguments, versions, steps and wall time),
``checkpoints/ppo_<steps>_steps.policy.zip``, ``eval.csv`` and TensorBoard logs (``tb/``) of the
held-out evaluation (success rate, mean objective of feasible designs, mean reward, mean DoF), and
``learning_curve.png``. Policies and checkpoints are moirs-gym policy files (:mod:`moirs_gym.agents.policy_file`:
data only, loading them runs no code); both hold the optimiser state and the update count.
``--timesteps`` is the total step count of the run: a resumed run loads the checkpoint (weights,
optimiser state, step count) and trains on to that total without resetting the step counter. It
needs the run's config, env and seed, and a total above the checkpoint's steps; a stable-baselines3 zip is
resumed only with ``--trust-model``.

``--seeds 0,1,2`` trains one run per seed, each a run folder of its own, ``OUT/seed-N``: one after
another in this process, or with ``--backend ray`` each as a Ray task asking for ``--n-envs`` CPUs, on
a local Ray or the cluster at ``RAY_ADDRESS`` (docs/scale-out.md). One such run is continued with
``--seed N --out OUT/seed-N --resume CHECKPOINT``.

``--out`` follows :mod:`moirs_gym.outdir`: a new or empty folder; an earlier train.py run folder is
continued in place with ``--resume`` or replaced with ``--overwrite``; nothing else is written into.

Bad input (a flag, the config, the checkpoint) is one ``train.py: error:`` line, exit 2, found before
training starts. The caps on ``--timesteps``, ``--seed`` and ``--n-envs`` are in README "Limits".
"""

from __future__ import annotations

import argparse
import csv
import io
import re
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

import yaml

import moirs_gym
from moirs_gym import limits
from moirs_gym.agents import policy_file
from moirs_gym.agents.ppo import (
    DEFAULT_CONFIG,
    check_policy,
    evaluate_policy_on,
    load_config,
    load_model,
    new_model,
    read_config_file,
    save_model,
    versions,
)
from moirs_gym.agents.torch_threads import (
    MAX_TORCH_THREADS,
    TORCH_THREADS_VARIABLE,
    set_torch_threads,
    torch_thread_count,
)
from moirs_gym.backends import WorkerDied
from moirs_gym.errors import (
    EXIT_INPUT,
    EXIT_INTERRUPTED,
    InputError,
    one_line,
    program_name,
    raise_if_interrupted,
    run_main,
    typed_command,
)
from moirs_gym.files import append_lines, read_csv_rows, write_atomic
from moirs_gym.jit import warm_up
from moirs_gym.outdir import LOCK, MANIFEST, OutputClaim, claim_output, out_path
from moirs_gym.workers import quiet_env_workers

if TYPE_CHECKING:
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import VecEnv

TOOL = "train.py"  # the tool --out manifests record, whichever name ran it
ENTRY_POINT = "moirs-gym-train"  # the console script's name (pyproject.toml)
PROG = program_name(TOOL, ENTRY_POINT)  # the name in messages: the one the user typed
EVAL_COLUMNS = ("timesteps", "success_rate", "mean_objective", "mean_reward", "mean_dof", "mean_score", "seconds")
# What a run writes, its manifest's entries (patterns: checkpoints, SB3's TensorBoard logs): a user's file is foreign
RUN_FILES = (
    "model.policy.zip",
    "config.yaml",
    "eval.csv",
    "learning_curve.png",
    f"checkpoints/ppo_*_steps{policy_file.SUFFIX}",
    "tb/ppo_*/events.out.tfevents.*",
    "pretrain.csv",
)
PRETRAIN_COLUMNS = ("epoch", "loss", "log_likelihood", "accuracy")
MAX_SEEDS = 100  # runs of one --seeds


class UsageError(InputError):
    """A bad command-line argument: one line on stderr, exit status 2."""


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """train.py's command line, parsed: each flag's type holds its value to :mod:`moirs_gym.limits`
    (:func:`check_args` then checks them together, with the config file)."""
    p = argparse.ArgumentParser(prog=PROG, description="Train MaskablePPO on a moirs-gym design environment.")
    limits.add_version(p)
    p.add_argument("--env", default="moirs/Design-v0", help="a registered id (moirs_gym.ENV_IDS)")
    p.add_argument(
        "--timesteps",
        type=limits.int_range(1, limits.MAX_TIMESTEPS),
        required=True,
        help="total environment steps of the run, rounded up to whole rollouts (ppo.n_steps x --n-envs: 512 with "
        "the default config)",
    )
    p.add_argument("--seed", type=limits.seed, help="seed of PPO and of the environments (default 0)")
    p.add_argument("--seeds", help="comma-separated seeds: one run per seed, in OUT/seed-N (not with --seed)")
    limits.add_backend(p, "the runs of --seeds")
    p.add_argument(
        "--n-envs",
        type=limits.int_range(1, limits.MAX_FORCED_WORKERS),
        default=2,
        help="environments; >= 2 run in subprocesses, at most the cores (default 2)",
    )
    limits.add_force_workers(p, "--n-envs")
    p.add_argument(
        "--torch-threads",
        type=limits.int_range(1, MAX_TORCH_THREADS),
        help=f"torch threads of this process and of each env process (default ${TORCH_THREADS_VARIABLE}, else 1: "
        "measured fastest, docs/ppo.md)",
    )
    p.add_argument("--out", type=out_path, required=True, help="new run folder (or the run to continue: --resume)")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="PPO config YAML")
    p.add_argument("--resume", type=Path, help="checkpoint (*.policy.zip) to continue from (its step count is kept)")
    limits.add_trust_model(p, "--resume")
    p.add_argument("--overwrite", action="store_true", help="replace --out when it holds an earlier train.py run")
    return limits.parse_argv(p, argv)


def check_args(args: argparse.Namespace) -> None:
    """Check the arguments and the config file before any work (raises InputError)."""
    if args.env not in moirs_gym.ENV_IDS:
        raise UsageError(
            f"--env {limits.shown(args.env)}: not a registered id; expected one of {', '.join(moirs_gym.ENV_IDS)}"
        )
    if args.seeds is not None:
        if args.seed is not None:
            raise UsageError("give --seed or --seeds, not both")
        if args.resume is not None:
            raise UsageError("--resume continues one run: give its --seed and --out OUT/seed-N, not --seeds")
        args.seeds = seed_list(args.seeds)
    elif args.backend is not None:
        raise UsageError("--backend runs the runs of --seeds; one run trains in this process")
    args.seed = 0 if args.seed is None else args.seed
    if args.backend != "ray":  # on Ray, a node's CPUs count (train_seeds)
        limits.check_workers(args.n_envs, "--n-envs", args.force_workers)
    args.torch_threads = torch_thread_count(args.torch_threads)
    args.config = limits.readable_file(args.config, "--config")
    config = load_config(args.config)
    check_train_sections(config, args.config)
    check_env_settings(args.env, config.get("env") or {}, args.config)
    if config.get("pretrain") is not None and args.resume is None:
        from moirs_gym.agents.imitation import check_source

        check_source(config["pretrain"], args.env)
    if args.trust_model and args.resume is None:
        raise UsageError(limits.trust_model_without("--resume"))
    if args.overwrite and args.resume is not None:  # --overwrite would delete the run, checkpoint and all
        raise UsageError("--overwrite replaces a run and --resume continues it: give one of them")
    if args.resume is not None:
        args.resume = limits.readable_file(args.resume, "--resume")
        check_resume(args.resume, args.config, args.trust_model, args.env, args.timesteps, args.seed, args.out)


def ends_unfinished_run(path: Path, out: Path | None, timesteps: int) -> bool:
    """Whether ``path`` is the last checkpoint of the run of ``timesteps`` in ``out``, stopped before it wrote
    its final model (a Ctrl-C in the held-out evaluation at its end): resumed, it trains nothing more and
    writes the run's last files; else the run could not be finished as it was asked."""
    if out is None:
        return False
    out = out.expanduser()
    last = last_checkpoint(out)
    if last is None or last[0].resolve() != path.resolve() or (out / RUN_FILES[0]).exists():
        return False
    try:
        return int(read_config_file(out / "config.yaml")["args"]["timesteps"]) == timesteps
    except (OSError, ValueError, KeyError, TypeError, InputError):
        return False


def seed_list(text: str) -> list[int]:
    """The seeds of ``--seeds`` in the order given (each once: a repeat would train a seed twice)."""
    try:
        seeds = [limits.seed(v) for v in limits.comma_items(text, "--seeds")]
    except argparse.ArgumentTypeError as e:
        raise UsageError(f"--seeds {limits.shown(text)}: {e}") from None
    if len(seeds) > MAX_SEEDS:
        raise UsageError(f"--seeds: {len(seeds)} seeds; at most {MAX_SEEDS}")
    if len(set(seeds)) < len(seeds):  # 1 and 01
        raise UsageError(f"--seeds {limits.shown(text)}: a seed is given twice")
    return seeds


def check_resume(
    path: Path,
    config_path: Path,
    trust_model: bool,
    env_id: str | None = None,
    timesteps: int | None = None,
    seed: int | None = None,
    out: Path | None = None,
) -> None:
    """A checkpoint to resume: a policy file with its optimiser state, trained with ``--config``'s settings,
    on ``env_id`` with ``seed``, and fewer than ``timesteps`` steps into the run (or the last checkpoint of
    the run in ``out`` of ``timesteps``, stopped before its final model: :func:`ends_unfinished_run`).

    Resuming continues with the checkpoint's hyper-parameters, so a different ``--config`` would make
    the run's ``config.yaml`` record settings that did not run; other training tasks or validation
    tasks (the ``env`` and ``eval`` sections) or another seed would mix two runs in one run's curves
    and ``eval.csv``; another env would mix two benchmarks, and a total already reached would train
    nothing and still rewrite the run. (How often it validates and checkpoints may change.)
    """
    try:
        made = check_policy(path, trust_model)
    except InputError as e:
        raise UsageError(f"--resume: {e}") from None
    if made is None:  # a trusted stable-baselines3 zip: SB3 restores its own settings
        return
    if made.get("training") is None:
        raise UsageError(f"--resume {path}: holds no optimiser state (an exported policy); give a checkpoint")
    if env_id is not None and made.get("env_id") != env_id:
        raise UsageError(f"--resume {path} was trained on {made.get('env_id')}, not --env {env_id}: resume on its env")
    done = int(made.get("num_timesteps") or 0)
    if timesteps is not None and timesteps <= done and not ends_unfinished_run(path, out, timesteps):
        raise UsageError(
            f"--resume {path} has trained {done} steps already, --timesteps {timesteps} is the run's total: "
            "give more to continue it"
        )
    trained_seed = made["training"].get("seed")  # not in checkpoints made before it was recorded
    if seed is not None and trained_seed is not None and trained_seed != seed:
        raise UsageError(f"--resume {path} was trained with --seed {trained_seed}, not --seed {seed}: resume with it")
    config = load_config(config_path)
    env_id = made.get("env_id") or env_id
    fixed = all(_fixed_task(env_id, c.get("env") or {}) for c in (made["config"], config))
    for section in ("ppo", "policy", "env", "eval"):
        theirs, ours = made["config"].get(section) or {}, config.get(section) or {}
        free = {"freq"} | ({"num_tasks", "split"} if section == "env" and fixed else set())
        for key in sorted((set(theirs) | set(ours)) - free):  # eval.freq: only how often; a fixed task ignores two
            if theirs.get(key) != ours.get(key):
                raise UsageError(
                    f"--resume {path} was trained with {section}.{key} = {theirs.get(key)!r}, --config "
                    f"{config_path} has {ours.get(key)!r}: resume with the run's config"
                )


def _fixed_task(env_id: str | None, settings: dict[str, Any]) -> bool:
    """Whether ``env_id`` with the config's ``env`` settings trains on one fixed task (which ignores
    ``num_tasks`` and ``split``)."""
    import gymnasium as gym

    from moirs_gym.env import resolve_task

    try:
        task = {**gym.spec(env_id).kwargs, **settings}.get("task")  # every registered env names its task
        return task is not None and not isinstance(resolve_task(task), str)
    except (gym.error.Error, InputError, OSError):  # an env or task that does not load: compared key by key
        return False


# The config's sections (agents/configs/ppo.yaml) and the keys of the two only train.py reads, with their
# ranges: a misspelt one was ignored, and an eval.freq of 0 or an eval.n_tasks of 0 was a traceback once
# the env processes had started.
CONFIG_SECTIONS = ("ppo", "search", "policy", "env", "eval", "checkpoint", "pretrain")
EVAL_KEYS = ("split", "n_tasks", "first", "freq")


def check_train_sections(config: dict[str, Any], config_path: Path) -> None:
    """The config names only known sections, and its ``eval`` and ``checkpoint`` sections hold known keys of
    the right type and range (``ppo``, ``search``, ``policy`` and ``pretrain`` are :func:`load_config`'s)."""
    from moirs_gym.distributions import SPLIT_SIZES

    where = f"--config {config_path}"
    unknown = [k for k in config if k not in CONFIG_SECTIONS]
    if unknown:
        raise UsageError(f"{where}: {limits.shown(unknown[0])} is not a section; expected {', '.join(CONFIG_SECTIONS)}")
    for section, keys in (("eval", EVAL_KEYS), ("checkpoint", ("freq",))):
        values = config.get(section) or {}
        if not isinstance(values, dict):
            raise UsageError(f"{where}: {section}: expected a mapping, got {limits.shown(values)}")
        for key in values:
            if key not in keys:
                raise UsageError(limits.not_a_setting(where, section, key, keys))
    eval_cfg = config.get("eval") or {}
    split = eval_cfg.get("split", "test")
    if not isinstance(split, str) or split not in SPLIT_SIZES:
        raise UsageError(f"{where}: eval.split: expected one of {', '.join(SPLIT_SIZES)}, got {limits.shown(split)}")
    counts = [("eval", "freq", 1, limits.MAX_TIMESTEPS), ("checkpoint", "freq", 1, limits.MAX_TIMESTEPS)]
    counts += [("eval", "n_tasks", 1, limits.MAX_N_TASKS), ("eval", "first", 0, SPLIT_SIZES[split] - 1)]
    for section, key, lo, hi in counts:
        values = config.get(section) or {}
        value = values.get(key)
        if key in values and not (limits.is_int(value) and lo <= value <= hi):
            raise UsageError(f"{where}: {limits.expected_integer(value, lo, hi, f'{section}.{key}')}")
    first, n_tasks = eval_cfg.get("first", 0), eval_cfg.get("n_tasks", 100)
    if first + n_tasks > SPLIT_SIZES[split]:
        raise UsageError(
            f"{where}: eval: first {first} + n_tasks {n_tasks} is past the {split} split's {SPLIT_SIZES[split]} tasks"
        )


def check_env_settings(env_id: str, settings: dict[str, Any], config_path: Path) -> None:
    """The config's ``env`` settings make ``env_id`` here, before any file or env process: in the env
    processes a bad one was a page of tracebacks ending in a lost connection."""
    import gymnasium as gym

    try:
        gym.make(env_id, **settings).close()
    except (TypeError, ValueError) as e:
        raise UsageError(f"--config {config_path}: env: {one_line(e)}") from None


def check_train_extra() -> None:
    """The ``train`` extra is installed: SB3 logs the training to TensorBoard (checked before any file is written)."""
    try:
        from torch.utils.tensorboard import SummaryWriter  # noqa: F401  (what SB3 imports for tensorboard_log)
    except ImportError as e:
        raise UsageError(
            f"TensorBoard is not installed ({e}); install the train extra: pip install 'moirs-gym[train]'"
        ) from None


def last_checkpoint(out: Path) -> tuple[Path, int] | None:
    """The run in ``out``'s checkpoint of the most steps, and its steps; None if it has none."""
    steps = {}
    for path in out.glob("checkpoints/ppo_*_steps*.zip"):
        match = re.fullmatch(r"ppo_(\d+)_steps.*", path.name)
        if match:
            steps[path] = int(match.group(1))
    return max(steps.items(), key=lambda item: item[1]) if steps else None


def interrupted(out: Path, seed: int | None = None) -> str:
    """The Ctrl-C line of the run in ``out``: the checkpoint to resume from, or that there is none yet
    and what ``out`` holds. ``seed``: a run of ``--seeds``, named so, which continues as a run of its
    own (``--seeds`` takes no ``--resume``)."""
    run = "" if seed is None else f"seed {seed} "
    last = last_checkpoint(out)
    if last is not None:
        own = "" if seed is None else f"--seed {seed} --out {out} "
        return f"{PROG}: {run}interrupted; resume from the last checkpoint ({last[1]} steps): {own}--resume {last[0]}"

    def entry(p: Path) -> str:
        return p.name if not p.is_dir() else p.name + ("/" if any(p.iterdir()) else "/ (empty)")

    # not the lock: a seed ended on Ray (its process killed) leaves the file, though the kernel freed the lock
    kept = [entry(p) for p in sorted(out.iterdir()) if p.name != LOCK] if out.is_dir() else []
    left = f"{out} holds {', '.join(kept)}" if kept else f"nothing was written to {out}"
    return f"{PROG}: {run}interrupted before the first checkpoint, so there is none to resume from; {left}"


def make_vec_env(env_id: str, n_envs: int, seed: int, env_kwargs: dict[str, Any], torch_threads: int = 1) -> VecEnv:
    """``n_envs`` monitored envs: SubprocVecEnv for 2 or more (one evaluator per process, with ``torch_threads``
    torch threads), else DummyVecEnv."""
    import gymnasium as gym
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    def make(rank: int) -> Callable[[], Monitor]:
        def thunk() -> Monitor:
            import moirs_gym  # noqa: F401  (registers the ids in a spawned subprocess)

            if n_envs >= 2:  # an env process: Ctrl-C is for train.py, which stops it (stop_envs)
                signal.signal(signal.SIGINT, signal.SIG_IGN)
                set_torch_threads(torch_threads)

            env = Monitor(gym.make(env_id, **env_kwargs), info_keywords=("is_success",))
            env.reset(seed=seed + rank)
            return env

        return thunk

    fns = [make(i) for i in range(n_envs)]
    if n_envs >= 2:
        with quiet_env_workers():  # no traceback from them when train.py is killed
            vec = SubprocVecEnv(fns, start_method="forkserver")
    else:
        vec = DummyVecEnv(fns)
    vec.seed(seed)
    return vec


class CtrlCAtStep:
    """While training: a Ctrl-C takes effect at the next environment step (a second one at once).

    Raised from inside a checkpoint being written, KeyboardInterrupt could leave a torn zip or turn
    into another error on the way out; the step callback (:meth:`callback`) comes before the
    checkpoint's. Only the main thread can catch signals; elsewhere Ctrl-C stays as it is.
    """

    def __init__(self) -> None:
        self.pending = False
        self._previous = None

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        if self.pending:  # asked twice: at once
            raise KeyboardInterrupt
        self.pending = True

    def __enter__(self) -> CtrlCAtStep:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
        if self.pending and exc_type is None:
            raise KeyboardInterrupt

    def callback(self) -> BaseCallback:
        """The SB3 callback that raises the pending Ctrl-C."""
        from stable_baselines3.common.callbacks import BaseCallback

        owner = self

        class RaiseCtrlC(BaseCallback):
            def _on_step(self) -> bool:
                if owner.pending:
                    raise KeyboardInterrupt
                return True

        return RaiseCtrlC()


def stop_envs(vec: VecEnv) -> None:
    """Stop the env processes without SubprocVecEnv's close protocol: after Ctrl-C or an error a
    message to them may be half sent, and ``close()`` would then wait or fail."""
    processes = getattr(vec, "processes", None)
    if processes is None:  # a DummyVecEnv: the envs are in this process
        vec.close()
        return
    for process in processes:
        process.terminate()
    for process in processes:
        process.join()
    vec.closed = True


def held_out_tasks(env_id: str, split: str, n_tasks: int, first: int = 0) -> list:
    """Tasks ``first .. first + n_tasks - 1`` of ``split`` of the env's distribution (its fixed task for a case id).

    A validation set for Design-v1 is the train split past the suite's pool (``first: 8192``): tasks
    of the training distribution the policy never trains on, so checkpoints are not picked on test tasks.
    """
    import gymnasium as gym

    from moirs_gym.distributions import DISTRIBUTIONS, task_by_index

    env = gym.make(env_id)
    source = env.unwrapped.source
    env.close()
    if isinstance(source, str) and source in DISTRIBUTIONS:
        return [task_by_index(source, split, i) for i in range(first, first + n_tasks)]
    return [source]


def resume_eval_log(path: Path, steps: int) -> float:
    """Keep the rows of ``eval.csv`` up to a resumed checkpoint's ``steps`` (the resumed run trains the
    later steps again, so their rows would be there twice); return the training seconds of its last row,
    so the continued log counts the run's seconds, not the session's."""
    if not path.exists():
        return 0.0
    rows = read_csv_rows(path)
    kept = [r for r in rows if int(r["timesteps"]) <= steps]
    if len(kept) < len(rows):
        write_atomic(path, _eval_csv(kept, header=True))
    return float(kept[-1]["seconds"]) if kept else 0.0


def _eval_csv(rows: list[dict], header: bool) -> str:
    """``rows`` as lines of ``eval.csv`` (its columns in order), after its header if ``header``."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(EVAL_COLUMNS), lineterminator="\n")
    if header:
        w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def append_eval_row(path: Path, row: dict[str, float]) -> None:
    """One row appended to ``eval.csv`` (a log, row by row: an interrupted run keeps it), its header first
    in a new file; through :func:`append_lines`, so a full disk names the file and a torn row is ended."""
    lines = _eval_csv([row], header=not path.exists())  # before append_lines creates it
    with append_lines(path) as write:
        write(lines.removesuffix("\n"))


def make_callbacks(
    model: Any,
    args: argparse.Namespace,
    out: Path,
    config: dict[str, Any],
    tasks: list,
    total: int,
    seconds_before: float = 0.0,
    label: str | None = None,
) -> CallbackList:
    """Held-out evaluation (TensorBoard + eval.csv), checkpoints with the step count, a tqdm progress bar.

    ``seconds_before``: the training seconds of the run before a resume, where eval.csv's clock goes on;
    ``label``: the bar's (default :data:`PROG`)."""
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList
    from tqdm import tqdm

    from moirs_gym.env import DesignEnv

    eval_cfg, ckpt_cfg = config.get("eval") or {}, config.get("checkpoint") or {}
    eval_every, ckpt_every = int(eval_cfg.get("freq", 10000)), int(ckpt_cfg.get("freq", 10000))

    class HeldOutEval(BaseCallback):
        """Every ``eval_every`` steps: one deterministic masked episode per held-out task, of the model PPO
        has updated on the rollout in progress (as the checkpoint of that step holds it), and one of the
        final model unless that step was just evaluated."""

        def __init__(self) -> None:
            super().__init__()
            self.next_at = (model.num_timesteps // eval_every + 1) * eval_every
            self.start = time.perf_counter() - seconds_before
            # The training reward (its light_arm weight and other weights), so eval/mean_reward is what PPO maximises.
            env = config.get("env") or {}
            self.env = DesignEnv(task=tasks[0], **{k: env[k] for k in ("objective_weight", "reward") if k in env})
            # A resumed run's log may hold its final step already (stopped before its final model was written).
            rows = read_csv_rows(out / "eval.csv") if (out / "eval.csv").exists() else []
            self.due, self.last = False, int(rows[-1]["timesteps"]) if rows else None

        def run(self) -> None:
            self.due, self.last = False, self.num_timesteps
            stats = evaluate_policy_on(self.model, tasks, deterministic=True, env=self.env)
            for k, v in stats.items():
                self.logger.record(f"eval/{k}", v)
            self.logger.dump(self.num_timesteps)
            row = {"timesteps": self.num_timesteps, "seconds": round(time.perf_counter() - self.start, 1)}
            append_eval_row(out / "eval.csv", {**row, **{k: round(v, 4) for k, v in stats.items()}})

        def _on_training_start(self) -> None:
            if config.get("pretrain") is not None and self.num_timesteps == 0:  # the behaviour-cloned policy
                self.run()

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_at:
                self.next_at += eval_every
                self.due = True
            return True

        def _on_rollout_start(self) -> None:
            if self.due:
                self.run()

        def _on_training_end(self) -> None:
            if self.last != self.num_timesteps:  # the final model (eval.csv held its row twice)
                self.run()
            self.env.close()

    class Progress(BaseCallback):
        """A tqdm bar over the run's total steps (SB3's own bar needs rich, which is not a dependency)."""

        def _on_training_start(self) -> None:
            desc = label or PROG
            self.bar = tqdm(total=total, initial=self.model.num_timesteps, unit="step", desc=desc, dynamic_ncols=True)

        def _on_step(self) -> bool:
            self.bar.update(self.model.num_timesteps - self.bar.n)
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    class Checkpoints(BaseCallback):
        """Every ``ckpt_every`` steps (as SB3's CheckpointCallback counts them): a policy file to resume from.

        Written once the rollout in progress has been trained on (at the next rollout's start, or the
        run's end): written at the step itself, a checkpoint held the weights from before that
        rollout's update, so a run resumed from it never trained on those steps.
        """

        due = False

        def _on_step(self) -> bool:
            if self.n_calls % max(ckpt_every // args.n_envs, 1) == 0:
                self.due = True
            return True

        def _on_rollout_start(self) -> None:
            self.save()

        def _on_training_end(self) -> None:
            self.save()

        def save(self) -> None:
            if self.due:
                name = f"ppo_{self.num_timesteps}_steps{policy_file.SUFFIX}"
                save_model(self.model, out / "checkpoints" / name, env_id=args.env, config=config)
                self.due = False

    return CallbackList([Checkpoints(), HeldOutEval(), Progress()])


def plot_learning_curve(csv_path: Path, png_path: Path, title: str) -> None:
    """Held-out success rate and mean reward against training steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_csv_rows(csv_path)
    if not rows:
        return
    steps = [int(r["timesteps"]) for r in rows]
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    try:
        ax.plot(steps, [float(r["success_rate"]) for r in rows], "-o", ms=3, color="tab:green", label="success")
        ax.set_ylim(0, 1)
        ax.set_xlabel("environment steps")
        ax.set_ylabel("held-out success rate (zero-shot)", color="tab:green")
        ax2 = ax.twinx()
        ax2.plot(steps, [float(r["mean_reward"]) for r in rows], "--", color="tab:blue", label="mean reward")
        ax2.set_ylabel("mean episode reward", color="tab:blue")
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        write_atomic(png_path, buf.getvalue())
    finally:
        plt.close(fig)


def train(args: argparse.Namespace, command: str | None = None, label: str | None = None) -> Path:
    """Run (or resume) a training run; return the path of the final model.

    ``command``: the command line to record (default this process's: a Ray worker's is not the user's);
    ``label``: the progress bar's (default :data:`PROG`, this process's name: a Ray worker's is not the
    name the user typed).
    """
    config = load_config(args.config)
    hint = "pass --overwrite to replace it or --resume CHECKPOINT to continue it"
    resume = args.resume is not None
    with claim_output(
        args.out, TOOL, overwrite=args.overwrite, resume=resume, staged=False, owns=RUN_FILES, hint=hint
    ) as claim:
        return _train(args, config, claim, command or _command(args), label)


def _command(args: argparse.Namespace) -> str:
    """The command line the run records (:func:`typed_command`); run by another program, that program's."""
    typed = typed_command(TOOL, ENTRY_POINT, getattr(args, "argv", None))
    return typed or " ".join(["python", Path(sys.argv[0]).name, *sys.argv[1:]])


def seed_folder(out: Path, seed: int) -> Path:
    """The run folder of ``seed`` in a ``--seeds`` run's ``out``."""
    return out / f"seed-{seed}"


def _train_one(run: tuple[argparse.Namespace, str, str]) -> Path:
    return train(*run)


def train_seeds(args: argparse.Namespace) -> list[Path]:
    """``--seeds``: one training run per seed in ``OUT/seed-N``, on ``--backend``; the final models.

    ``OUT`` is claimed as a whole (its manifest owns the seed folders), each seed folder as a run.
    """
    from moirs_gym import backends

    backend = backends.get(args.backend)
    if backend.name == "ray":
        largest = backend.largest_node()
        if args.n_envs > largest and not args.force_workers:
            raise UsageError(
                f"--n-envs {args.n_envs}: more than the {largest} CPUs of the Ray cluster's largest node; add "
                "--force-workers to insist"
            )
    # Each seed folder's own files (its manifest and lock, and what a run writes), not the whole folder.
    owns = [f"{seed_folder(Path(), s).name}/{f}" for s in args.seeds for f in (*RUN_FILES, MANIFEST, LOCK)]
    with claim_output(args.out, TOOL, overwrite=args.overwrite, staged=False, owns=owns) as claim:
        runs = []
        for s in args.seeds:  # absolute paths: a Ray worker may start in another folder
            one = argparse.Namespace(**{**vars(args), "seed": s, "seeds": None, "backend": None, "overwrite": False})
            one.out, one.config = seed_folder(claim.path, s), args.config.expanduser().resolve()
            runs.append((one, _command(args), f"{PROG} seed {s}"))  # the bar: this process's name, its seed
        workers = len(runs) if backend.name == "ray" else 1  # Ray starts each when a node has its CPUs free
        finals: list = [None] * len(runs)
        with backend.pool(workers, cpus=args.n_envs) as pool:
            for i, final in pool.as_completed(_train_one, runs):
                finals[i] = final
                print(f"seed {args.seeds[i]}: model {final}", flush=True)
    return finals


def _train(
    args: argparse.Namespace, config: dict[str, Any], claim: OutputClaim, command: str, label: str | None
) -> Path:
    out = claim.path
    env_kwargs = dict(config.get("env") or {})
    warm_up()  # compile the kernels here once, not in every env process at once
    raise_if_interrupted()  # a Ctrl-C that landed in warm_up's evaluation may have been swallowed there
    set_torch_threads(args.torch_threads)
    vec = make_vec_env(args.env, args.n_envs, args.seed, env_kwargs, args.torch_threads)
    eval_cfg = config.get("eval") or {}
    tasks = held_out_tasks(
        args.env, eval_cfg.get("split", "test"), int(eval_cfg.get("n_tasks", 100)), int(eval_cfg.get("first", 0))
    )
    start = time.perf_counter()
    pretrained = None
    try:
        if args.resume is not None:
            model = load_model(
                args.resume,
                env=vec,
                trust_model=args.trust_model,
                training=True,
                seed=args.seed,
                tensorboard_log=str(out / "tb"),
            )
        else:
            model = new_model(vec, config, args.seed, tensorboard_log=str(out / "tb"))
            if config.get("pretrain") is not None:
                pretrained = behaviour_clone(model, args, config, out)
        remaining = max(args.timesteps - model.num_timesteps, 0)
        record = {
            "config": config,
            "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items() if k != "argv"},
            "command": command,
            "versions": versions(),
            "started_at_timesteps": int(model.num_timesteps),
        }
        if pretrained is not None:
            record["pretrain"] = pretrained
        write_atomic(out / "config.yaml", yaml.safe_dump(record, sort_keys=False))
        before = resume_eval_log(out / "eval.csv", int(model.num_timesteps)) if args.resume is not None else 0.0
        rollout = model.n_steps * model.n_envs  # learn() runs whole rollouts: the bar's total is where it stops
        total = int(model.num_timesteps) + -(-remaining // rollout) * rollout
        callbacks = make_callbacks(model, args, out, config, tasks, total, before, label)
        with CtrlCAtStep() as ctrl_c:
            # reset_num_timesteps=False keeps the checkpoint's count (and its schedule position) on resume.
            model.learn(
                total_timesteps=remaining,
                callback=[ctrl_c.callback(), callbacks],
                reset_num_timesteps=False,
                tb_log_name="ppo",
            )
        # The files written only now: one the user put there meanwhile is theirs (the rest are the run's own).
        last = last_checkpoint(out)
        then = "rerun it with --overwrite"
        if last is not None:  # a checkpoint of the total steps resumes only with more (check_resume)
            more = " and a larger --timesteps" if last[1] >= args.timesteps else ""
            then = f"resume from the last checkpoint ({last[1]} steps): --resume {last[0]}{more}"
        claim.check_unchanged([f"model{policy_file.SUFFIX}", "learning_curve.png"], then=then)
        final = save_model(model, out / f"model{policy_file.SUFFIX}", env_id=args.env, config=config)
        record.update(timesteps=int(model.num_timesteps), seconds=round(time.perf_counter() - start, 1))
        write_atomic(out / "config.yaml", yaml.safe_dump(record, sort_keys=False))
    except BaseException:
        stop_envs(vec)
        raise
    vec.close()
    if (out / "eval.csv").exists():
        plot_learning_curve(out / "eval.csv", out / "learning_curve.png", f"MaskablePPO on {args.env}")
    return final


def behaviour_clone(model: Any, args: argparse.Namespace, config: dict[str, Any], out: Path) -> dict[str, Any]:
    """The config's ``pretrain`` step (:mod:`moirs_gym.agents.imitation`) on a fresh model, before PPO.

    Writes ``pretrain.csv`` (one row per epoch) and the cloned policy as the 0-step checkpoint, so
    validation can choose it too; returns the summary for ``config.yaml`` (without the epoch rows).
    """
    from tqdm import tqdm

    from moirs_gym.agents.imitation import pretrain

    def log(row: dict[str, float]) -> None:
        tqdm.write(
            f"{PROG}: pretrain epoch {row['epoch']}: loss {row['loss']:.4f}, expert actions' "
            f"log-likelihood {row['log_likelihood']:.4f}, greedy accuracy {row['accuracy']:.3f}"
        )

    summary = pretrain(model, args.env, config["pretrain"], args.seed, log=log)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(PRETRAIN_COLUMNS), lineterminator="\n")
    w.writeheader()
    w.writerows({k: round(v, 5) if isinstance(v, float) else v for k, v in r.items()} for r in summary["epochs"])
    write_atomic(out / "pretrain.csv", buf.getvalue())
    save_model(model, out / "checkpoints" / f"ppo_0_steps{policy_file.SUFFIX}", env_id=args.env, config=config)
    return {k: v for k, v in summary.items() if k != "epochs"}


def _body(args: argparse.Namespace) -> int:
    check_args(args)
    try:
        check_train_extra()
        if args.seeds is not None:
            train_seeds(args)
            return 0
        final = train(args)
    except KeyboardInterrupt:
        _say_how_to_resume(args)
        return EXIT_INTERRUPTED
    except WorkerDied as e:  # a --seeds run on Ray whose worker was killed: the other seeds stopped too
        if args.seeds is None:
            raise
        print(f"{PROG}: error: {one_line(e)}", file=sys.stderr)
        _say_how_to_resume(args)
        return EXIT_INPUT
    print(f"model: {final}")
    return 0


def _how_to_resume(args: argparse.Namespace) -> str:
    """The line of every run left unfinished: the command that continues it from its last checkpoint."""
    if args.seeds is None:
        return interrupted(args.out)
    lines = []
    for s in args.seeds:
        folder = seed_folder(args.out, s)
        if folder.is_dir() and not (folder / RUN_FILES[0]).exists():  # started, not finished
            lines.append(interrupted(folder, s))
    return "\n".join(lines)


def _say_how_to_resume(args: argparse.Namespace) -> None:
    from tqdm import tqdm

    lines = _how_to_resume(args)
    if lines:
        tqdm.write(lines, sys.stderr)  # on lines of their own, above the progress bar


def main(argv: list[str] | None = None) -> int:
    """Run train.py; bad input (any InputError or OSError about a path) is one error line and exit 2."""
    args = parse_args(argv)
    args.argv = None if argv is None else limits.argv_text(argv)  # the call the run records as its command
    # An error a Ctrl-C set off in a library (not a KeyboardInterrupt, which _body answers) says it too.
    return run_main(PROG, lambda: _body(args), interrupted_line=lambda: _how_to_resume(args))


if __name__ == "__main__":
    sys.exit(main())
