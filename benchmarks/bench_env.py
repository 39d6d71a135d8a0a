"""Throughput of the design environment under a random masked policy: episodes/s and steps/s.

Runs each env id in one process (a plain env; the ids interleaved in rounds) and in SB3's
SubprocVecEnv with 2 workers (masks through ``env_method("action_masks")``), and prints a table. Usage:

    python benchmarks/bench_env.py [--episodes 300] [--ids moirs/Design-v0 moirs/CaseIIA-v0]
    python benchmarks/bench_env.py --episodes 600 --ids moirs/Design-v1 moirs/CaseIA-v0 --no-subproc  # the v1 ratio
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import SubprocVecEnv
from tqdm import tqdm

import moirs_gym

RANDOM_IDS = ("moirs/Design-v0", "moirs/Design-v1", "moirs/DesignFarm-v0")
DEFAULT_IDS = ["moirs/Design-v0", "moirs/Design-v1", "moirs/DesignFarm-v0", "moirs/CaseIA-v0", "moirs/CaseIIB-v0"]


def _make(env_id: str, num_tasks: int | None) -> Callable[[], gym.Env]:
    """A maker of the env (what SubprocVecEnv takes); ``num_tasks`` only when given."""
    kwargs = {"num_tasks": num_tasks} if num_tasks else {}
    return lambda: gym.make(env_id, **kwargs)


def bench_single(
    env_ids: list[str], episodes: int, num_tasks: int | None, rounds: int = 10, seed: int = 0
) -> dict[str, tuple[float, float]]:
    """Episodes/s and steps/s of each id in one process, run in interleaved rounds.

    Each round gives every id ``episodes / rounds`` episodes, so a change in the machine's load hits
    all ids alike and their ratios hold on a busy machine.
    """
    envs = {i: _make(i, num_tasks if i in RANDOM_IDS else None)() for i in env_ids}
    rngs = {i: np.random.default_rng(seed) for i in env_ids}
    steps, seconds = dict.fromkeys(env_ids, 0), dict.fromkeys(env_ids, 0.0)
    for env in envs.values():
        env.reset(seed=seed)
    per_round = max(1, episodes // rounds)
    for _ in tqdm(range(rounds), desc="1 process, interleaved", leave=False):
        for env_id, env in envs.items():
            start = time.perf_counter()
            for _ in range(per_round):
                _, info = env.reset()
                done = False
                while not done:
                    mask = info["action_mask"]
                    _, _, terminated, truncated, info = env.step(int(rngs[env_id].choice(np.flatnonzero(mask))))
                    steps[env_id] += 1
                    done = terminated or truncated
            seconds[env_id] += time.perf_counter() - start
    for env in envs.values():
        env.close()
    return {i: (per_round * rounds / seconds[i], steps[i] / seconds[i]) for i in env_ids}


def bench_subproc(
    env_id: str, episodes: int, num_tasks: int | None, workers: int = 2, seed: int = 0
) -> tuple[float, float]:
    """Episodes/s and steps/s of one id in SubprocVecEnv with ``workers`` envs (masks through ``env_method``)."""
    vec = SubprocVecEnv([_make(env_id, num_tasks) for _ in range(workers)])
    try:
        rng = np.random.default_rng(seed)
        vec.seed(seed)
        vec.reset()
        done_episodes, steps = 0, 0
        bar = tqdm(total=episodes, desc=f"{env_id} x{workers}", leave=False)
        start = time.perf_counter()
        while done_episodes < episodes:
            masks = np.stack(vec.env_method("action_masks"))
            _, _, dones, _ = vec.step(np.array([rng.choice(np.flatnonzero(m)) for m in masks]))
            steps += workers
            done_episodes += int(dones.sum())
            bar.update(int(dones.sum()))
        seconds = time.perf_counter() - start
        bar.close()
    finally:
        vec.close()
    return done_episodes / seconds, steps / seconds


def main() -> None:
    """Time every id asked for, in one process and (unless --no-subproc) in SubprocVecEnv; print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=300, help="episodes per configuration")
    parser.add_argument("--ids", nargs="+", default=DEFAULT_IDS, choices=moirs_gym.ENV_IDS)
    parser.add_argument("--num-tasks", type=int, default=None, help="random ids: draw among this many tasks")
    parser.add_argument("--no-subproc", action="store_true", help="only the one-process rows")
    args = parser.parse_args()
    single = bench_single(args.ids, args.episodes, args.num_tasks)
    rows = []
    for env_id in args.ids:
        rows.append((env_id, "1 process", *single[env_id]))
        if not args.no_subproc:
            n_tasks = args.num_tasks if env_id in RANDOM_IDS else None
            rows.append((env_id, "SubprocVecEnv(2)", *bench_subproc(env_id, args.episodes, n_tasks)))
    print(f"random masked policy, {args.episodes} episodes per row, num_tasks={args.num_tasks}")
    print(f"| {'env id':<22} | {'runner':<16} | {'episodes/s':>10} | {'steps/s':>8} |")
    print(f"|{'-' * 24}|{'-' * 18}|{'-' * 12}|{'-' * 10}|")
    for env_id, runner, eps, sps in rows:
        print(f"| {env_id:<22} | {runner:<16} | {eps:>10.1f} | {sps:>8.1f} |")
    base = {r[0]: r[3] for r in rows if r[1] == "1 process"}.get("moirs/CaseIA-v0")
    if base:  # the Design-v1 target: a random id within 80 % of a fixed case's steps/s, interleaved in one run
        for env_id, runner, _, sps in rows:
            if runner == "1 process":
                print(f"{env_id}: {sps / base:.2f} x moirs/CaseIA-v0's steps/s (1 process)")


if __name__ == "__main__":
    main()
