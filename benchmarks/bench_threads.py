"""Training throughput against torch's thread count: the policy's predict and gradient step, and train.py's loop.

    python benchmarks/bench_threads.py [--threads 1 2] [--chunks 4] [--env moirs/Design-v0]

(a) in this process: one ``predict`` (what each env step costs the policy) and one forward and
backward pass over a batch of 128 observations (what each minibatch of an update costs), each
timed in alternating blocks per thread count; (b) ``model.learn`` as train.py runs it
(MaskablePPO with the default config, 2 SubprocVecEnv envs), one rollout of 512 steps and its
update per chunk, the chunks alternating between the thread counts. Prints ms per call and steps/s
per thread count, and each count's ratio to the first. Figures only, no pass/fail; on a shared
machine the ratios are what to quote.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from moirs_gym.agents.ppo import load_config, new_model  # noqa: E402
from train import make_vec_env  # noqa: E402

if TYPE_CHECKING:
    from sb3_contrib import MaskablePPO
    from stable_baselines3.common.vec_env import VecEnv


def _timed(fn: Callable[[], object], repeats: int) -> float:
    """Mean seconds of one call of ``fn`` over ``repeats`` calls."""
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats


def policy_costs(
    model: MaskablePPO, env: VecEnv, threads: list[int], blocks: int = 6
) -> dict[int, tuple[float, float]]:
    """Seconds of one predict and of one forward + backward pass over 128 observations, per thread count."""
    import torch

    obs, masks = [], []
    ob = env.reset()
    while len(obs) < 128:
        mask = np.stack(env.env_method("action_masks"))
        obs.append(ob)
        masks.append(mask)
        actions = [np.random.default_rng(len(obs)).choice(np.flatnonzero(m)) for m in mask]
        ob, *_ = env.step(np.array(actions))
    one = {k: v[:1] for k, v in obs[0].items()}
    batch = {k: np.concatenate([o[k] for o in obs])[:128] for k in obs[0]}
    batch_masks = np.concatenate(masks)[:128]
    tensor, _ = model.policy.obs_to_tensor(batch)
    actions = torch.as_tensor(batch_masks.argmax(axis=1))

    def predict() -> None:
        model.predict(one, action_masks=masks[0][:1], deterministic=True)

    def gradient() -> None:
        model.policy.zero_grad()
        values, log_prob, entropy = model.policy.evaluate_actions(tensor, actions, action_masks=batch_masks)
        (values.mean() - log_prob.mean() - entropy.mean()).backward()

    times = {t: [0.0, 0.0] for t in threads}
    for block in range(blocks):
        for t in threads if block % 2 == 0 else threads[::-1]:
            torch.set_num_threads(t)
            times[t][0] += _timed(predict, 50) / blocks
            times[t][1] += _timed(gradient, 5) / blocks
    return {t: (p, g) for t, (p, g) in times.items()}


def learn_rates(model: MaskablePPO, threads: list[int], chunks: int) -> dict[int, float]:
    """Steps/s of ``model.learn`` per thread count, chunks of one rollout alternating between the counts."""
    import torch

    steps = model.n_steps * model.n_envs
    seconds = dict.fromkeys(threads, 0.0)
    for chunk in range(chunks):
        for t in threads if chunk % 2 == 0 else threads[::-1]:
            torch.set_num_threads(t)
            start = time.perf_counter()
            model.learn(total_timesteps=steps, reset_num_timesteps=False)
            seconds[t] += time.perf_counter() - start
            print(f"  chunk {chunk + 1}/{chunks}, {t} thread(s): {steps / (time.perf_counter() - start):.0f} steps/s")
    return {t: chunks * steps / s for t, s in seconds.items()}


def main() -> None:
    """Time predict, the gradient step and model.learn per torch thread count; print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts (default 1 2)")
    parser.add_argument("--chunks", type=int, default=4, help="rollouts timed per thread count (default 4)")
    parser.add_argument("--env", default="moirs/Design-v0")
    args = parser.parse_args()
    first = args.threads[0]
    config = load_config()
    env = make_vec_env(args.env, 2, 0, dict(config.get("env") or {}))
    try:
        model = new_model(env, config, seed=0)
        model.learn(total_timesteps=model.n_steps * model.n_envs)  # warm-up: compile, tasks, first update
        costs = policy_costs(model, env, args.threads)
        rates = learn_rates(model, args.threads, args.chunks)
    finally:
        env.close()
    print(f"{'threads':>7s} {'predict ms':>11s} {'grad step ms':>13s} {'train steps/s':>14s} {'vs ' + str(first):>7s}")
    for t in args.threads:
        p, g = costs[t]
        print(f"{t:7d} {p * 1e3:11.2f} {g * 1e3:13.1f} {rates[t]:14.0f} {rates[t] / rates[first]:6.2f}x")


if __name__ == "__main__":
    main()
