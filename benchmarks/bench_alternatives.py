"""What joining other IK solutions does for a design run's verification, on the five case studies.

    python benchmarks/bench_alternatives.py --alternatives 0    # the evaluator's IK solutions only (before)
    python benchmarks/bench_alternatives.py                     # the default retry of other solutions

Per case and seed: one GA run as ``moirs-gym design --agent ga`` makes it (half its children screened
by the shipped surrogate, one evaluator; the same designs whatever ``--alternatives``), then its front
verified as the command verifies it (:func:`moirs_gym.design_run.verified_front`) with
``--alternatives`` pairs of other IK solutions tried at a segment's ends (default
:data:`moirs_gym.planning.DEFAULT_ALTERNATIVES`). Prints per run the DoFs verified, the design
``--prefer objective`` returns and its objective (and the objective at its path's solutions), the
validity checks spent and the seconds, and the totals. Run each setting in its own process: OMPL is
seeded once per process, so a second verification in the same one draws on from the first. Figures
only, no pass/fail; the verdicts are budgeted in checks, so they repeat on any machine.
"""

from __future__ import annotations

import argparse
import time

from moirs_gym.agents.ga import run_ga
from moirs_gym.data import CASE_TASKS, DENSE_SURROGATE
from moirs_gym.design_run import DEFAULT_VERIFY_TOP, DESIGN_SCREEN_SHARE, FrontEntry, choose, verified_front
from moirs_gym.planning import DEFAULT_ALTERNATIVES
from moirs_gym.task import as_task

CASES = tuple(CASE_TASKS)


def _quiet(line: str) -> None:
    """verified_front's progress lines: not shown."""


def _summary(front: list[FrontEntry]) -> tuple[str, str, int]:
    """A verified front's DoFs verified, the design ``--prefer objective`` returns, and the checks spent."""
    chosen = choose(front, "objective")
    verified = [f.dof for f in front if f.verified]
    checks = sum(s.checks_all_attempts for f in front if f.plan for s in f.plan.segments)
    if chosen is None or not chosen.verified:
        returned = "none verified"
    else:
        at_path = chosen.plan.path_objective
        returned = f"{chosen.design.format()} {chosen.objective:.3f} Nm (at its path's solutions {at_path:.3f})"
    return f"{verified or '-'}", returned, checks


def main() -> None:
    """Run the GA and verify its front on each case and seed at the --alternatives asked for; print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=int, default=3000, help="GA evaluations a run (default 3000)")
    parser.add_argument("--seeds", default="0", help="GA seeds, comma-separated (default 0)")
    parser.add_argument("--tasks", default=",".join(CASES), help="case studies (default all five)")
    parser.add_argument(
        "--alternatives",
        type=int,
        default=DEFAULT_ALTERNATIVES,
        help=f"pairs of other IK solutions a segment tries (default {DEFAULT_ALTERNATIVES}; 0: before)",
    )
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    verified_all = checks_all = seconds_all = 0
    for name in args.tasks.split(","):
        task = as_task(name)
        for seed in seeds:
            result = run_ga(
                task, budget=args.budget, seed=seed, surrogate=DENSE_SURROGATE, screen_share=DESIGN_SCREEN_SHARE
            )
            start = time.perf_counter()
            front, _ = verified_front(result, task, DEFAULT_VERIFY_TOP, _quiet, alternatives=args.alternatives)
            seconds = time.perf_counter() - start
            verified, returned, checks = _summary(front)
            verified_all += sum(f.verified for f in front)
            checks_all += checks
            seconds_all += seconds
            print(
                f"{name} seed {seed} alternatives {args.alternatives}: DoFs of {[f.dof for f in front]} verified "
                f"{verified}; returns {returned}; {checks} checks, {seconds:.0f} s",
                flush=True,
            )
    print(
        f"alternatives {args.alternatives}: {verified_all} front entries verified, {checks_all} checks, "
        f"{seconds_all:.0f} s"
    )


if __name__ == "__main__":
    main()
