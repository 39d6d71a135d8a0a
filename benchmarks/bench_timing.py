"""Cycle time of the verified path: toppra's time-optimal timing against the stop-at-every-waypoint trapezoids.

    python benchmarks/bench_timing.py                                   # the README's I-A design
    python benchmarks/bench_timing.py --composition "H1-H2(45)-L3(45,S1)" --task envs/case_II_A.yaml

Plans once (the planner's budget is counted in validity checks, so the path repeats), then times the
same waypoints both ways. Prints per segment: toppra's timing kind and cycle time, the trapezoids'
cycle time, and the peak |τ|/τ_nom of each along its timed path. Figures only, no pass/fail.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from moirs_gym.evaluator import evaluate
from moirs_gym.planning import inverse_dynamics, time_parametrise, verify
from moirs_gym.task import load_task
from moirs_gym.urdf import as_chain

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    """Plan the design's path once, time its waypoints with toppra and with trapezoids; print per segment."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--composition", default="H3(S1)-H2(30)-H3(45,S2)")
    ap.add_argument("--task", type=Path, default=ROOT / "envs" / "case_I_A.yaml")
    args = ap.parse_args()
    task = load_task(args.task)
    chain = as_chain(args.composition)
    result = verify(args.composition, task, evaluate(args.composition, task))
    if not result.success:
        raise SystemExit(f"no verified path: {result.reason}")
    v = chain.velocity_limit
    print(f"{args.composition} on {task.name}")
    print(
        f"{'segment':>8} {'toppra timing':<40} {'toppra [s]':>10} {'trapezoids [s]':>14} {'tau ratio toppra':>16} "
        f"{'tau ratio trapezoids':>20}"
    )
    total = 0.0
    for seg in result.segments:
        t, q, qd, qdd, _, arrivals = time_parametrise(np.asarray(seg.waypoints), v, v / 0.25, 0.01)
        trap_ratio = float((np.abs(inverse_dynamics(chain, task, q, qd, qdd)) / chain.torque_nominal).max())
        mask = (result.trajectory.t >= seg.times[0]) & (result.trajectory.t <= seg.times[-1])
        fast_ratio = float((np.abs(result.trajectory.tau[mask]) / chain.torque_nominal).max())
        total += arrivals[-1]
        print(
            f"{seg.index + 1:>8} {seg.timing:<40} {seg.duration:>10.2f} {arrivals[-1]:>14.2f} {fast_ratio:>16.2f} "
            f"{trap_ratio:>20.2f}"
        )
    print(f"{'total':>8} {'':<40} {result.duration:>10.2f} {total:>14.2f}")


if __name__ == "__main__":
    main()
