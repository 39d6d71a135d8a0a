"""Train the generalist designer: MaskablePPO on a design environment (docs/ppo.md).

    python train.py --env moirs/Design-v0 --timesteps 150000 --seed 0 --n-envs 2 --out runs/NAME \
        [--config agents/configs/ppo.yaml] [--resume runs/NAME/checkpoints/ppo_20000_steps.zip]

Writes into ``--out``: ``model.zip`` (the final policy), ``config.yaml`` (the config, the CLI
arguments, versions, steps and wall time), ``checkpoints/ppo_<steps>_steps.zip``, ``eval.csv`` and
TensorBoard logs (``tb/``) of the held-out evaluation (success rate, mean objective of feasible
designs, mean reward, mean DoF), and ``learning_curve.png``. ``--timesteps`` is the total step count
of the run: a resumed run loads the checkpoint (weights, optimiser state, step count) and trains on
to that total without resetting the step counter.
"""

from __future__ import annotations

import argparse
import csv
import io
import platform
import re
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import yaml

import moirs_gym
from agents.ppo import DEFAULT_CONFIG, evaluate_policy_on, load_config, load_model, new_model, save_model
from moirs_gym.errors import InputError
from moirs_gym.files import write_atomic
from moirs_gym.jit import warm_up

PROG = "train.py"
EVAL_COLUMNS = ("timesteps", "success_rate", "mean_objective", "mean_reward", "mean_dof", "seconds")


class UsageError(InputError):
    """A bad command-line argument: one line on stderr, exit status 2."""


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog=PROG, description="Train MaskablePPO on a moirs-gym design environment.")
    p.add_argument("--env", default="moirs/Design-v0", help="a registered id (moirs_gym.ENV_IDS)")
    p.add_argument("--timesteps", type=int, required=True, help="total environment steps of the run")
    p.add_argument("--seed", type=int, default=0, help="seed of PPO and of the environments (default 0)")
    p.add_argument("--n-envs", type=int, default=2, help="environments; >= 2 run in subprocesses (default 2)")
    p.add_argument("--out", type=Path, required=True, help="run folder")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="PPO config YAML")
    p.add_argument("--resume", type=Path, help="checkpoint zip to continue from (its step count is kept)")
    return p.parse_args(argv)


def check_args(args: argparse.Namespace) -> None:
    if args.env not in moirs_gym.ENV_IDS:
        raise UsageError(f"--env {args.env}: not a registered id; expected one of {', '.join(moirs_gym.ENV_IDS)}")
    if args.timesteps < 1:
        raise UsageError(f"--timesteps must be at least 1, got {args.timesteps}")
    if args.n_envs < 1:
        raise UsageError(f"--n-envs must be at least 1, got {args.n_envs}")
    if not args.config.is_file():
        raise UsageError(f"--config {args.config}: no such file")
    if args.resume is not None and not args.resume.is_file():
        raise UsageError(f"--resume {args.resume}: no such file")


def check_train_extra() -> None:
    """The ``train`` extra is installed: SB3 logs the training to TensorBoard (checked before any file is written)."""
    try:
        from torch.utils.tensorboard import SummaryWriter  # noqa: F401  (what SB3 imports for tensorboard_log)
    except ImportError as e:
        raise UsageError(
            f"TensorBoard is not installed ({e}); install the train extra: pip install 'moirs-gym[train]'"
        ) from None


def interrupted(out: Path) -> str:
    """The Ctrl-C line: the checkpoint to resume from, or that there is none yet and what --out holds."""
    steps = {}
    for path in out.glob("checkpoints/ppo_*_steps*.zip"):
        match = re.fullmatch(r"ppo_(\d+)_steps.*", path.name)
        if match:
            steps[path] = int(match.group(1))
    if steps:
        last = max(steps, key=steps.get)
        return f"{PROG}: interrupted; resume from the last checkpoint ({steps[last]} steps): --resume {last}"

    def entry(p: Path) -> str:
        return p.name if not p.is_dir() else p.name + ("/" if any(p.iterdir()) else "/ (empty)")

    kept = [entry(p) for p in sorted(out.iterdir())] if out.is_dir() else []
    left = f"{out} holds {', '.join(kept)}" if kept else f"nothing was written to {out}"
    return f"{PROG}: interrupted before the first checkpoint, so there is none to resume from; {left}"


def make_vec_env(env_id: str, n_envs: int, seed: int, env_kwargs: dict[str, Any]):
    """``n_envs`` monitored envs: SubprocVecEnv for 2 or more (one evaluator per process), else DummyVecEnv."""
    import gymnasium as gym
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    def make(rank: int):
        def thunk():
            import moirs_gym  # noqa: F401  (registers the ids in a spawned subprocess)

            if n_envs >= 2:  # an env process: Ctrl-C is for train.py, which stops it (stop_envs)
                signal.signal(signal.SIGINT, signal.SIG_IGN)

            env = Monitor(gym.make(env_id, **env_kwargs), info_keywords=("is_success",))
            env.reset(seed=seed + rank)
            return env

        return thunk

    fns = [make(i) for i in range(n_envs)]
    vec = SubprocVecEnv(fns, start_method="forkserver") if n_envs >= 2 else DummyVecEnv(fns)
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

    def _handler(self, signum, frame) -> None:
        if self.pending:  # asked twice: at once
            raise KeyboardInterrupt
        self.pending = True

    def __enter__(self) -> CtrlCAtStep:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
        if self.pending and exc_type is None:
            raise KeyboardInterrupt

    def callback(self):
        """The SB3 callback that raises the pending Ctrl-C."""
        from stable_baselines3.common.callbacks import BaseCallback

        owner = self

        class RaiseCtrlC(BaseCallback):
            def _on_step(self) -> bool:
                if owner.pending:
                    raise KeyboardInterrupt
                return True

        return RaiseCtrlC()


def stop_envs(vec) -> None:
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


def held_out_tasks(env_id: str, split: str, n_tasks: int) -> list:
    """The first ``n_tasks`` tasks of ``split`` of the env's distribution (its fixed task for a case id)."""
    import gymnasium as gym

    from moirs_gym.distributions import DISTRIBUTIONS, task_by_index

    env = gym.make(env_id)
    source = env.unwrapped.source
    env.close()
    if isinstance(source, str) and source in DISTRIBUTIONS:
        return [task_by_index(source, split, i) for i in range(n_tasks)]
    return [source]


def versions() -> dict[str, str]:
    import gymnasium
    import numpy
    import sb3_contrib
    import stable_baselines3
    import torch

    return {
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "torch": str(torch.__version__),
        "gymnasium": gymnasium.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "sb3_contrib": sb3_contrib.__version__,
        "moirs_gym": getattr(moirs_gym, "__version__", "dev"),
    }


def make_callbacks(model: Any, args: argparse.Namespace, config: dict[str, Any], tasks: list, total: int):
    """Held-out evaluation (TensorBoard + eval.csv), checkpoints with the step count, a tqdm progress bar."""
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
    from tqdm import tqdm

    from moirs_gym.env import DesignEnv

    out: Path = args.out
    eval_cfg, ckpt_cfg = config.get("eval") or {}, config.get("checkpoint") or {}
    eval_every, ckpt_every = int(eval_cfg.get("freq", 10000)), int(ckpt_cfg.get("freq", 10000))

    class HeldOutEval(BaseCallback):
        """Every ``eval_every`` steps: one deterministic masked episode per held-out task."""

        def __init__(self) -> None:
            super().__init__()
            self.next_at = (model.num_timesteps // eval_every + 1) * eval_every
            self.start = time.perf_counter()
            self.env = DesignEnv(task=tasks[0])

        def run(self) -> None:
            stats = evaluate_policy_on(self.model, tasks, deterministic=True, env=self.env)
            for k, v in stats.items():
                self.logger.record(f"eval/{k}", v)
            self.logger.dump(self.num_timesteps)
            path = out / "eval.csv"
            new = not path.exists()
            with open(path, "a", newline="") as f:  # a log, appended row by row (survives an interrupt)
                w = csv.DictWriter(f, fieldnames=list(EVAL_COLUMNS))
                if new:
                    w.writeheader()
                row = {"timesteps": self.num_timesteps, "seconds": round(time.perf_counter() - self.start, 1)}
                w.writerow({**row, **{k: round(v, 4) for k, v in stats.items()}})

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_at:
                self.next_at += eval_every
                self.run()
            return True

        def _on_training_end(self) -> None:
            self.run()
            self.env.close()

    class Progress(BaseCallback):
        """A tqdm bar over the run's total steps (SB3's own bar needs rich, which is not a dependency)."""

        def _on_training_start(self) -> None:
            self.bar = tqdm(total=total, initial=self.model.num_timesteps, unit="step", desc=PROG, dynamic_ncols=True)

        def _on_step(self) -> bool:
            self.bar.update(self.model.num_timesteps - self.bar.n)
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    checkpoints = CheckpointCallback(
        save_freq=max(ckpt_every // args.n_envs, 1), save_path=str(out / "checkpoints"), name_prefix="ppo"
    )
    return CallbackList([checkpoints, HeldOutEval(), Progress()])


def plot_learning_curve(csv_path: Path, png_path: Path, title: str) -> None:
    """Held-out success rate and mean reward against training steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(csv_path) as f:
        rows = list(csv.DictReader(f))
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


def train(args: argparse.Namespace) -> Path:
    """Run (or resume) a training run; return the path of the final model."""
    config = load_config(args.config)
    args.out.mkdir(parents=True, exist_ok=True)
    env_kwargs = dict(config.get("env") or {})
    warm_up()  # compile the kernels here once, not in every env process at once
    vec = make_vec_env(args.env, args.n_envs, args.seed, env_kwargs)
    eval_cfg = config.get("eval") or {}
    tasks = held_out_tasks(args.env, eval_cfg.get("split", "test"), int(eval_cfg.get("n_tasks", 100)))
    start = time.perf_counter()
    try:
        if args.resume is not None:
            model = load_model(args.resume, env=vec, tensorboard_log=str(args.out / "tb"))
        else:
            model = new_model(vec, config, args.seed, tensorboard_log=str(args.out / "tb"))
        remaining = max(args.timesteps - model.num_timesteps, 0)
        record = {
            "config": config,
            "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
            "command": " ".join([Path(sys.executable).name, *sys.argv]),
            "versions": versions(),
            "started_at_timesteps": int(model.num_timesteps),
        }
        write_atomic(args.out / "config.yaml", yaml.safe_dump(record, sort_keys=False))
        callbacks = make_callbacks(model, args, config, tasks, args.timesteps)
        with CtrlCAtStep() as ctrl_c:
            # reset_num_timesteps=False keeps the checkpoint's count (and its schedule position) on resume.
            model.learn(
                total_timesteps=remaining,
                callback=[ctrl_c.callback(), callbacks],
                reset_num_timesteps=False,
                tb_log_name="ppo",
            )
        final = args.out / "model.zip"
        save_model(model, final)
        record.update(timesteps=int(model.num_timesteps), seconds=round(time.perf_counter() - start, 1))
        write_atomic(args.out / "config.yaml", yaml.safe_dump(record, sort_keys=False))
    except BaseException:
        stop_envs(vec)
        raise
    vec.close()
    if (args.out / "eval.csv").exists():
        plot_learning_curve(args.out / "eval.csv", args.out / "learning_curve.png", f"MaskablePPO on {args.env}")
    return final


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        check_args(args)
        check_train_extra()
        final = train(args)
    except (UsageError, FileNotFoundError, ValueError) as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        from tqdm import tqdm

        tqdm.write(interrupted(args.out), sys.stderr)  # on a line of its own, above the progress bar
        return 130
    print(f"model: {final}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
