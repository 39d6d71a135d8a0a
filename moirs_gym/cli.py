"""The ``moirs-gym`` command line: one function per subcommand, registered in :data:`COMMANDS`.

To add a subcommand, write ``_args_NAME(parser)`` and ``cmd_NAME(args) -> int`` and add a row to
:data:`COMMANDS`. Bad input (a composition, a task file, an argument value) is reported as one
``moirs-gym: error: ...`` line on stderr with exit status 2, never a traceback; flags are checked
against the caps of :mod:`moirs_gym.limits` before any work (README "Limits").
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Sequence
from contextlib import nullcontext
from pathlib import Path
from typing import TYPE_CHECKING

from moirs_gym import limits
from moirs_gym.design import Design
from moirs_gym.distributions import DistributionError, load_any_task
from moirs_gym.errors import InputError, interrupted, run_main, typed_command
from moirs_gym.library import load_library
from moirs_gym.outdir import OutputClaim, claim_file, claim_output, out_path
from moirs_gym.task import Task, TaskError, blocked_base, unreachable_tsl

if TYPE_CHECKING:
    from moirs_gym.agents.common import DesignResult
    from moirs_gym.design_run import RunOutcome
    from moirs_gym.evaluator import Evaluation
    from moirs_gym.kinematics import Chain

PROG = "moirs-gym"


class CLIError(InputError):
    """A bad argument value found after parsing (reported like an argparse error)."""


def _task(text: str) -> Task:
    """``--task``: a task file, a case study or a distribution task; a missing file or task names the flag."""
    try:
        return load_any_task(text)
    except TaskError as e:
        if e.field == "file":  # the file itself, not a field in it
            raise TaskError("--task", e.message) from None
        raise
    except DistributionError as e:  # a task name outside its family or split
        raise TaskError("--task", str(e)) from None


def _composition(text: str) -> Design:
    return Design.parse(text)


def _joint_angles(text: str) -> list[float]:
    try:
        return [limits.parse_finite(v) for v in text.split(",")]
    except (ValueError, OverflowError):
        raise CLIError(
            f"--q {limits.shown(text)}: expected comma-separated finite joint angles in radians, e.g. 0,0.5,-1.2"
        ) from None


_Q_ROUNDING = 0.01  # rad: --q may round a limit of pi (3.142)

_OVERWRITE_HELP = "replace --out when it holds an earlier run of this command (never files it did not write)"


def _args_urdf(p: argparse.ArgumentParser) -> None:
    p.add_argument("composition", help='e.g. "H1-H4(-45,S2)-H3(45,C2)"')
    p.add_argument(
        "--out", required=True, type=out_path, help="new output folder (robot.urdf and meshes/, or the package)"
    )
    p.add_argument("--ros-package", metavar="NAME", help="write a ROS package NAME at --out instead")
    p.add_argument("--overwrite", action="store_true", help=_OVERWRITE_HELP)


def _write_urdf_folder(design: Design, claim: OutputClaim, ros_package: str | None = None) -> Path:
    """The URDF (+ meshes) or ROS package of ``design``, staged into the claimed folder; the URDF's path."""
    from moirs_gym.urdf import write_ros_package, write_urdf

    with claim.staged() as stage:
        urdf = write_ros_package(design, stage, ros_package) if ros_package else write_urdf(design, stage)
    return claim.path / urdf.relative_to(stage)


def cmd_urdf(args: argparse.Namespace) -> int:
    """Write a composition's URDF (with meshes), or a ROS package; print the URDF's path."""
    from moirs_gym.urdf import check_package_name

    design = _composition(args.composition)
    if args.ros_package is not None:  # "" is a bad name, not "no package"
        try:
            check_package_name(args.ros_package)
        except InputError as e:
            raise CLIError(f"--ros-package: {e}") from None
    with claim_output(args.out, "urdf", overwrite=args.overwrite) as claim:
        print(_write_urdf_folder(design, claim, args.ros_package))
    return 0


def _args_render(p: argparse.ArgumentParser) -> None:
    p.add_argument("composition", help='e.g. "H1-H4(-45,S2)-H3(45,C2)"')
    p.add_argument("--task", type=Path, help="task file (YAML/JSON) or case-study name: obstacles and TSLs to draw")
    p.add_argument(
        "--q",
        action="append",
        default=[],
        metavar="Q1,Q2,...",
        help="joint angles in radians, within the joints' limits of ±pi (write --q=-0.5,1,0 when the first is "
        "negative); repeat to overlay poses "
        "(default: with --task, the evaluator's solution at each TSL, as design's render.png; without, all zero)",
    )
    p.add_argument(
        "--view",
        choices=("arm", "cell"),
        default="arm",
        help="what the camera frames: the arm and the TSLs (default), or the whole cell, every obstacle too",
    )
    p.add_argument("--out", required=True, type=out_path, help="image file to write: .png, or .jpg/.jpeg (JPEG)")
    size = limits.int_range(1, limits.MAX_IMAGE_SIZE)
    p.add_argument("--width", type=size, default=640, help=f"pixels, at most {limits.MAX_IMAGE_SIZE} (default 640)")
    p.add_argument("--height", type=size, default=480, help=f"pixels, at most {limits.MAX_IMAGE_SIZE} (default 480)")
    p.add_argument("--overwrite", action="store_true", help="replace --out if the file exists")


def cmd_render(args: argparse.Namespace) -> int:
    """Render a composition (in a task's cell, at the given poses) to a PNG or JPEG; print its path."""
    from moirs_gym.evaluator import evaluate
    from moirs_gym.render import IMAGE_FORMATS, render_scene, save_image

    if len(args.q) > limits.MAX_POSES:
        raise CLIError(f"--q given {len(args.q)} times; at most {limits.MAX_POSES} poses")
    if args.view == "cell" and args.task is None:  # no cell to frame: the picture was the default one
        raise CLIError("--view cell frames a task's work-cell: it needs --task")
    task = _task(args.task) if args.task else None
    # As evaluate and verify read it: a conventional-only cell's rules hold for the arm drawn in it.
    design = Design.parse(args.composition, conventional_only=task is not None and task.conventional_only)
    qs = [_joint_angles(q) for q in args.q]
    limit = load_library().joint_limit
    for q in qs:
        if len(q) != design.dof:
            raise CLIError(
                f"--q {limits.shown(','.join(map(str, q)))}: {design.format()} has {design.dof} joints, not {len(q)}"
            )
        # Past the joints' limits is no pose of the arm, and usually degrees given for radians (a rounded pi passes).
        beyond = next((i for i, v in enumerate(q) if abs(v) > limit + _Q_ROUNDING), None)
        if beyond is not None:
            raise CLIError(
                f"--q {limits.shown(','.join(map(str, q)))}: joint {beyond + 1} at {q[beyond]:g} rad is beyond "
                f"its limit of ±{limit:.5f} rad (±{math.degrees(limit):g}°); --q takes radians"
            )
    out = claim_file(args.out, overwrite=args.overwrite, suffixes=tuple(IMAGE_FORMATS))
    if not qs and task is not None:  # where the arm stands at each TSL (its best attempt where it misses)
        qs = [t.q for t in evaluate(design, task).tsls]
    image = render_scene(design, task, qs or None, args.width, args.height, frame_cell=args.view == "cell")
    print(save_image(image, out))
    return 0


def _robot_names() -> tuple[str, ...]:
    from moirs_gym.baselines import ROBOTS

    return tuple(ROBOTS)


def _design_or_robot(args: argparse.Namespace, task: Task) -> Design | Chain:
    """The composition argument, or the industrial robot of ``--robot`` (exactly one of them)."""
    if (args.composition is None) == (args.robot is None):
        raise CLIError("give a COMPOSITION or --robot, not both" if args.robot else "give a COMPOSITION or --robot")
    if args.robot is not None:
        from moirs_gym.baselines import robot_chain

        return robot_chain(args.robot)
    return Design.parse(args.composition, conventional_only=task.conventional_only)


def _args_evaluate(p: argparse.ArgumentParser) -> None:
    p.add_argument("composition", nargs="?", help='e.g. "H1-H4(-45,S2)-H3(45,C2)" (or --robot)')
    p.add_argument("--robot", choices=_robot_names(), help="evaluate an industrial arm instead of a composition")
    p.add_argument(
        "--task",
        required=True,
        type=Path,
        help="task file (YAML/JSON), case-study name (case-I-A, ...) or distribution task (random-dense/test/0)",
    )
    p.add_argument("--seed", type=limits.seed, default=0, help="seed of the multi-start IK (default 0)")
    p.add_argument("--json", action="store_true", help="print exactly one JSON object (non-finite numbers as null)")
    p.add_argument(
        "--urdf-out", type=out_path, metavar="DIR", help="also write the evaluated URDF into a new folder (as `urdf`)"
    )
    p.add_argument("--overwrite", action="store_true", help="replace --urdf-out when it holds an earlier `urdf`")


def cmd_evaluate(args: argparse.Namespace) -> int:
    """Evaluate a composition on a task: reachability, collision, torques and the objective."""
    from moirs_gym.evaluator import evaluate
    from moirs_gym.files import json_text

    if args.overwrite and args.urdf_out is None:  # an option the run would ignore
        raise CLIError("--overwrite replaces --urdf-out: it needs --urdf-out")
    task = _task(args.task)
    design = _design_or_robot(args, task)
    claim = claim_output(args.urdf_out, "urdf", overwrite=args.overwrite, flag="--urdf-out") if args.urdf_out else None
    with claim or nullcontext():
        result = evaluate(design, task, seed=args.seed)
        if claim:
            _write_urdf_folder(design, claim)
    if args.json:
        print(json_text(result.to_dict()))
        return 0
    print(format_evaluation(result))
    return 0


def _args_verify(p: argparse.ArgumentParser) -> None:
    from moirs_gym.planning import ALTERNATIVE_SHARE, DEFAULT_ALTERNATIVES, DEFAULT_PLANNING_CHECKS, DEFAULT_TIME_LIMIT

    p.add_argument("composition", nargs="?", help='e.g. "H1-H2(45)-L3(45,S1)" (or --robot)')
    p.add_argument("--robot", choices=_robot_names(), help="verify an industrial arm instead of a composition")
    p.add_argument(
        "--task",
        required=True,
        type=Path,
        help="task file (YAML/JSON), case-study name (case-I-A, ...) or distribution task (random-dense/test/0)",
    )
    p.add_argument(
        "--out",
        required=True,
        type=out_path,
        help="new folder for path.json, trajectory.csv, torques.png, path.png, report.md",
    )
    p.add_argument("--seed", type=limits.seed, default=0, help="seed of the evaluation (default 0)")
    p.add_argument(
        "--planning-checks",
        type=limits.int_range(1, limits.MAX_PLANNING_CHECKS),
        default=DEFAULT_PLANNING_CHECKS,
        help=f"RRT-Connect's budget per segment in validity checks (default {DEFAULT_PLANNING_CHECKS}): "
        "the verdict does not depend on the machine's speed",
    )
    p.add_argument(
        "--alternatives",
        type=limits.int_range(0, 100),
        default=DEFAULT_ALTERNATIVES,
        help=f"a segment with no path between the evaluator's IK solutions tries up to this many pairs of other "
        f"valid IK solutions at its ends, each with 1/{ALTERNATIVE_SHARE} of --planning-checks "
        f"(default {DEFAULT_ALTERNATIVES}; 0: the evaluator's solutions only)",
    )
    p.add_argument(
        "--time-limit",
        type=limits.float_range(0.0, limits.MAX_TIME_LIMIT),
        default=DEFAULT_TIME_LIMIT,
        help=f"wall-clock safety net per segment in seconds, at most {limits.MAX_TIME_LIMIT:g} "
        f"(default {DEFAULT_TIME_LIMIT:g}); a stop by it is reported as such",
    )
    p.add_argument("--overwrite", action="store_true", help=_OVERWRITE_HELP)


def cmd_verify(args: argparse.Namespace) -> int:
    """Plan the motion through the TSLs (OMPL), time it, check the torques along it; write the report.

    Exit status 0 when a path was found, 1 when the design fails verification (the files say why).
    """
    from moirs_gym.design_run import say
    from moirs_gym.report import plan_summary, verify_and_write

    task = _task(args.task)
    design = _design_or_robot(args, task)
    settings = {"time_limit": args.time_limit, "planning_checks": args.planning_checks}
    settings["alternatives"] = args.alternatives
    settings["say"] = say  # a retry's line: it can take a while
    with claim_output(args.out, "verify", overwrite=args.overwrite) as claim, claim.staged() as stage:
        result = verify_and_write(design, task, stage, seed=args.seed, **settings)
    print(plan_summary(result))
    print(f"outputs in {claim.path}")  # absolute, as design's: the same folder whatever the cwd later
    return 0 if result.success else 1


def format_evaluation(e: Evaluation) -> str:
    """A short human-readable report of an :class:`~moirs_gym.evaluator.Evaluation`."""
    objective = "n/a" if e.objective is None else f"{e.objective:.3f} Nm"
    lines = [
        f"{e.composition} ({e.dof} DoF) on {e.task}: {'FEASIBLE' if e.feasible else 'infeasible'}, "
        f"objective (sum of rms torques) {objective}",
        "constraints: " + ", ".join(f"{k} {'ok' if v else 'FAILS'}" for k, v in e.constraints.items()),
    ]
    for t in e.tsls:
        lines.append(
            f"  TSL {t.index + 1}: {'reached' if t.reached else 'NOT reached'} "
            f"(err {t.position_error * 1000:.1f} mm, {t.angle_error_deg:.1f} deg), "
            f"min distance {t.min_distance * 1000:.1f} mm, torques [{', '.join(f'{v:.2f}' for v in t.torques)}] Nm"
        )
    lines.append(f"evaluated in {e.eval_seconds * 1000:.1f} ms")
    return "\n".join(lines)


def _args_design(p: argparse.ArgumentParser) -> None:
    from moirs_gym.design_run import (
        AGENTS,
        DEFAULT_BUDGET,
        DEFAULT_PREFER,
        DEFAULT_VERIFY_TOP,
        DESIGN_SCREEN_SHARE,
        MAX_RUNS,
        MIN_DOF_FACTOR,
        PREFERENCES,
    )
    from moirs_gym.planning import DEFAULT_ALTERNATIVES

    p.add_argument(
        "--task",
        required=True,
        type=Path,
        help="task file (YAML/JSON), case-study name (case-I-A, ...) or distribution task (random-dense/test/0)",
    )
    p.add_argument("--agent", required=True, choices=sorted(AGENTS), help="the designer")
    p.add_argument(
        "--budget",
        type=limits.int_range(1, limits.MAX_BUDGET),
        help=f"unique evaluations, at most {limits.MAX_BUDGET} (default {DEFAULT_BUDGET}; ppo: --samples). "
        "ppo-search trains PPO on the task for the budget: ~0.7 s an evaluation on a busy 2-core machine, "
        "35 min at the default",
    )
    p.add_argument("--seed", type=limits.seed, default=0, help="seed of the designer (default 0)")
    p.add_argument(
        "--runs",
        type=limits.int_range(1, MAX_RUNS),
        default=1,
        help="independent runs (seeds SEED, SEED+1, ...), each at --budget, and the best design of them all "
        "(default 1; not for ppo); design.json's budget and evaluations are then those of all the runs. "
        "One GA run finds one of a cell's optima, by its seed: the lightest of 5 lands within 1.2x of longer "
        "runs' best on 54%% of 105 test tasks, one run on 20%% (docs/results.md)",
    )
    p.add_argument(
        "--workers",
        type=limits.workers,
        default="auto",
        help="evaluator processes, at most the cores; auto (default): as many as pay for the designer's batches "
        "(one for a GA population of 40 on 2 cores). With --runs: how many runs go side by side, one "
        "evaluator each (auto: one per free core once the runs hold 3000 evaluations in all, else one "
        "after another in this process)",
    )
    limits.add_force_workers(p, "--workers")
    limits.add_backend(p, "the evaluators (--workers)")
    p.add_argument(
        "--population",
        type=limits.int_range(1, limits.MAX_POPULATION),
        help=f"population / batch size, at most {limits.MAX_POPULATION} (default: the agent's)",
    )
    p.add_argument(
        "--generations",
        type=limits.int_range(1, limits.MAX_GENERATIONS),
        help=f"GA generations at most, up to {limits.MAX_GENERATIONS} (default: the agent's)",
    )
    p.add_argument(
        "--model",
        type=Path,
        help="ppo: the trained policy file; ppo-ga: the same (default: the shipped "
        "assets/policies/ppo_dense_v1.policy.zip); ppo-search: optional warm start",
    )
    limits.add_trust_model(p, "--model")
    p.add_argument(
        "--samples",
        type=limits.int_range(1, limits.MAX_SAMPLES),
        help="ppo: best of K distinct policy designs, K evaluations (default 16; 1 = zero-shot, deterministic); "
        "ppo-ga: K policy designs start the GA (default 16)",
    )
    p.add_argument(
        "--surrogate",
        metavar="FILE|none",
        help="a learned screen (*.surrogate.npz, docs/ppo.md). ga and ppo-ga: by default the shipped one "
        "(assets/policies/dense_v1.surrogate.npz) when the task fits it (at most 4 TSLs and 48 obstacles): of "
        "each 4 children bred the GA evaluates the one it ranks likeliest feasible and light (on --screen-share "
        "of the children), and in the final climb (20 %% of the budget) the neighbours it ranks first; none: the "
        "plain GA (the paper's). ppo: evaluate the K designs it ranks likeliest feasible of 1024 policy samples "
        "(256 for --samples 1) and of the neighbours its beam search finds from them (no evaluations); ppo-ga: "
        "the GA, screened so, starts from the 16 it ranks likeliest feasible of the policy samples",
    )
    p.add_argument(
        "--screen-share",
        type=limits.float_range(0.0, 1.0),
        metavar="S",
        help=f"ga with a screen: the share of its children the screen picks, the others bred as without it "
        f"(default {DESIGN_SCREEN_SHARE:g}; 1: all, as evaluate.py --surrogate)",
    )
    p.add_argument(
        "--refine-rounds",
        type=limits.int_range(0, limits.MAX_REFINE_ROUNDS),
        help="ppo with --surrogate: rounds of its beam search from the policy's samples (default 3; 0: rank the "
        "samples only, the better choice on cells unlike Design-v1's, docs/ppo.md)",
    )
    p.add_argument(
        "--no-verify",
        action="store_true",
        help="skip the motion-planning check of the result (then the exit status is 3: not verified)",
    )
    p.add_argument(
        "--verify-top",
        type=limits.int_range(1, limits.MAX_VERIFY_TOP),
        help=f"per DoF, check the paths of up to K best distinct feasible designs until one has a path (default "
        f"{DEFAULT_VERIFY_TOP})",
    )
    p.add_argument(
        "--alternatives",
        type=limits.int_range(0, 100),
        help=f"a path segment with no path between the evaluator's IK solutions tries up to this many pairs of "
        f"other valid IK solutions at its ends (default {DEFAULT_ALTERNATIVES}; 0: the evaluator's only; verify's "
        "--alternatives)",
    )
    p.add_argument(
        "--prefer",
        choices=PREFERENCES,
        default=DEFAULT_PREFER,
        help="which design of the front (the best verified design per DoF) to return: the least objective, or "
        f"the least DoF whose objective is within --min-dof-factor of it (default {DEFAULT_PREFER})",
    )
    p.add_argument(
        "--min-dof-factor",
        type=limits.float_range(1.0, limits.MAX_MIN_DOF_FACTOR),
        metavar="F",
        help=f"--prefer min-dof: how many times the least objective a design of fewer DoF may have (default "
        f"{MIN_DOF_FACTOR:g})",
    )
    p.add_argument("--out", required=True, type=out_path, help="new output folder (written when the run ends)")
    p.add_argument("--overwrite", action="store_true", help=_OVERWRITE_HELP)


def _check_applies(args: argparse.Namespace) -> None:
    """Refuse an option the run would ignore (a user who gives one expects it to act), then fill defaults."""
    from moirs_gym.design_run import DEFAULT_VERIFY_TOP, MIN_DOF_FACTOR

    if args.no_verify and args.verify_top is not None:
        raise CLIError("--verify-top sets how many designs are verified: it does not go with --no-verify")
    if args.no_verify and args.alternatives is not None:
        raise CLIError("--alternatives is how paths are planned: it does not go with --no-verify")
    if args.min_dof_factor is not None and args.prefer != "min-dof":
        raise CLIError(f"--min-dof-factor is for --prefer min-dof, not --prefer {args.prefer}")
    if args.trust_model and args.model is None:
        raise CLIError(limits.trust_model_without("--model"))
    args.verify_top = DEFAULT_VERIFY_TOP if args.verify_top is None else args.verify_top
    args.min_dof_factor = MIN_DOF_FACTOR if args.min_dof_factor is None else args.min_dof_factor


def cmd_design(args: argparse.Namespace) -> int:
    """Design a composition for a task with a designer; write design.json, robot/, history, plots.

    Exit status 0 when the design's path was verified, 3 when a feasible design was found but no
    path was verified (or --no-verify), 4 when no feasible design was found, 2 for bad input.
    """
    from tqdm import tqdm

    from moirs_gym import backends
    from moirs_gym.design_run import DEFAULT_BUDGET, DESIGN_SCREEN_SHARE, check_run, check_runs, finish_run, run_runs

    _check_applies(args)
    if args.agent == "ppo" and args.samples is not None and args.budget is not None:
        raise CLIError("--agent ppo --samples K spends K evaluations: give --samples or --budget, not both")
    if args.budget is None:
        if args.agent == "ppo":
            from moirs_gym.agents.ppo import DEFAULT_SAMPLES

            args.budget = args.samples if args.samples is not None else DEFAULT_SAMPLES
        else:
            args.budget = DEFAULT_BUDGET
    if args.samples is not None and args.agent not in ("ppo", "ppo-ga"):
        raise CLIError(f"--samples is for --agent ppo and ppo-ga, not {args.agent}")
    if args.model is not None:
        args.model = limits.readable_file(args.model, "--model")
    given = None if args.surrogate in (None, "none") else Path(args.surrogate)
    if args.refine_rounds is not None and (args.agent != "ppo" or given is None):
        raise CLIError("--refine-rounds is for --agent ppo with --surrogate")
    if args.surrogate is not None and args.agent not in ("ga", "ppo", "ppo-ga"):
        raise CLIError(f"--surrogate is for --agent ga, ppo and ppo-ga, not {args.agent}")
    if given is not None:
        from moirs_gym.agents.surrogate import Surrogate

        given = limits.readable_file(given, "--surrogate")
        Surrogate.load(given)  # a bad file fails before any work
    if args.screen_share is not None and (args.agent != "ga" or args.surrogate == "none"):
        raise CLIError("--screen-share is for --agent ga with a screen (not --surrogate none)")
    task = _task(args.task)
    from moirs_gym.agents.surrogate import misfit

    why = misfit(task)  # a policy and a screen read the task through the env's fixed slots
    if why and args.agent in ("ppo", "ppo-ga", "ppo-search"):
        raise CLIError(f"--agent {args.agent}: a policy cannot read this task ({why}); --agent ga can")
    unworkable = blocked_base(task) or unreachable_tsl(task)
    if unworkable is not None:
        raise unworkable
    if args.agent == "ppo-ga" and args.model is None:  # its shipped policy: refused now, not after the screen's note
        from moirs_gym.agents.ppo import check_policy
        from moirs_gym.data import DENSE_POLICY

        check_policy(DENSE_POLICY)
    args.surrogate = _design_screen(args.agent, given, args.surrogate == "none", why)
    if args.surrogate is not None and args.agent == "ga" and args.screen_share is None:
        args.screen_share = DESIGN_SCREEN_SHARE
    if args.surrogate is None:
        args.screen_share = None
    chosen = ("population", "generations", "samples", "surrogate", "screen_share", "refine_rounds")
    counts = {k: getattr(args, k) for k in chosen if getattr(args, k) is not None}
    options = {**counts, **({"model": args.model, "trust_model": args.trust_model} if args.model is not None else {})}
    from moirs_gym.design_run import unknown_options

    unknown = [k for k in unknown_options(args.agent, options) if k != "trust_model"]  # it goes with --model
    if unknown:  # named as the user gave them (check_run names the Python options)
        flags = ", ".join("--" + k.replace("_", "-") for k in unknown)
        raise CLIError(f"--agent {args.agent} takes no {flags}")
    check_run(args.agent, args.budget, args.workers, **options)
    check_runs(args.agent, args.runs, args.seed)
    if args.model is not None:  # before any work: an SB3 zip without --trust-model, a damaged file
        from moirs_gym.agents.ppo import check_policy

        check_policy(args.model, args.trust_model)
    claim = claim_output(args.out, "design", overwrite=args.overwrite)  # before the run: a bad --out fails now
    try:  # Ray takes seconds to join or start: only once every check that needs no Ray has passed
        backend = backends.get(args.backend)
        backend.check_workers(args.workers, "--workers", args.force_workers)
    except BaseException:
        claim.close()
        raise
    total = min(args.budget, args.samples) if args.samples and args.agent == "ppo" else args.budget * args.runs
    with claim, backends.using(backend):
        try:
            screened = " screened" if args.surrogate is not None else ""
            desc = f"{args.agent}{screened} {task.name}"
            with tqdm(total=total, unit="eval", desc=desc, dynamic_ncols=True) as bar:

                def progress(done: int, status: str) -> None:
                    bar.set_postfix_str(status, refresh=False)  # shown by the update's redraw
                    bar.update(done - bar.n)

                result = run_runs(
                    args.agent, task, args.runs, args.budget, args.seed, args.workers, progress, **options
                )
            outcome = finish_run(
                result,
                task,
                claim,
                verify=not args.no_verify,
                workers=args.workers,
                verify_top=args.verify_top,
                prefer=args.prefer,
                min_dof_factor=args.min_dof_factor,
                alternatives=args.alternatives,
                command=typed_command("cli.py", PROG, getattr(args, "argv", None)),
            )
        except BaseException as e:
            if not (isinstance(e, KeyboardInterrupt) or interrupted()):  # numba can turn Ctrl-C into a SystemError
                raise
            bar.close()  # ends the bar's line, so the message gets a line of its own
            # Outputs are staged and renamed into place at the end, so nothing partial is left behind.
            if claim.placed:  # at the very end: the run's outputs were in place already
                print(f"{PROG}: interrupted; {args.out} holds this run's outputs all the same", file=sys.stderr)
            else:
                print(f"{PROG}: interrupted; {args.out} left as it was", file=sys.stderr)
            return 130
    print(design_summary(outcome))
    if outcome.front:
        print(front_summary(outcome))
    if args.runs > 1:
        print(runs_summary(outcome.result))
    n = result.evaluations
    print(f"{n} evaluation{'s' * (n != 1)} in {result.seconds:.1f} s; outputs in {outcome.path}")
    return outcome.exit_code


# The designers the shipped screen guides unless told otherwise (--surrogate none): the GA's one run at 3000
# lands nearer the best known arm with it (docs/results.md "A screen by default"), and the policy-seeded
# GA at 200 scores 0.626 with it against 0.421 without on the Design-v1 test cells (docs/ppo.md).
SCREENED_BY_DEFAULT = ("ga", "ppo-ga")


def _design_screen(agent: str, given: Path | None, none: bool, why: str | None) -> Path | None:
    """The run's screen: ``--surrogate FILE``; by default for ``ga`` and ``ppo-ga`` the shipped one if it can
    read the task (``why``: the task's misfit, None if it can) and was made for the library in use (else
    the plain GA, said on stderr); None for ``--surrogate none`` and the other agents' default."""
    from moirs_gym.data import DENSE_SURROGATE

    if none or (given is None and agent not in SCREENED_BY_DEFAULT):
        return None
    if given is not None:
        if why:
            raise CLIError(f"--surrogate {given}: it cannot read this task: {why}")
        return given
    if why:
        # Only the GA gets here: a policy agent cannot read such a task at all (cmd_design refuses it).
        print(f"{PROG}: the plain GA, unscreened: the shipped screen cannot read this task ({why})", file=sys.stderr)
        return None
    from moirs_gym.agents.surrogate import LibraryMismatch, Surrogate

    try:
        Surrogate.load(DENSE_SURROGATE)
    except LibraryMismatch as e:  # a library of the user's own: the default screen does not apply, as above
        print(f"{PROG}: the plain GA, unscreened: {e}", file=sys.stderr)
        return None
    return DENSE_SURROGATE


def runs_summary(result: DesignResult) -> str:
    """One line: each run's best objective by seed (``--runs``), and the first run that found the returned design."""
    runs = result.params["runs"]
    each = ", ".join(f"seed {r['seed']} " + (f"{r['objective']:.3f}" if r["feasible"] else "infeasible") for r in runs)
    seed = result.params["design_seed"]
    return f"{len(runs)} runs, best objective [Nm]: {each}; the design returned was found by seed {seed}"


def design_summary(outcome: RunOutcome) -> str:
    """One line: the returned design and its verdict (feasible, path verified or why not)."""
    from moirs_gym.report import failing_tsls, torque_verdict

    e = outcome.result.evaluation
    if outcome.status == "no feasible design":
        return f"no feasible design found; best infeasible: {e.composition} ({e.dof} DoF), fails {failing_tsls(e)}"
    head = f"design: {e.composition} ({e.dof} DoF), feasible, objective {e.objective:.3f} Nm"
    chosen = outcome.chosen
    if outcome.prefer == "min-dof":
        head += f" (--prefer min-dof: the least DoF within {outcome.min_dof_factor:g}x the least objective)"
    if outcome.status == "not checked":
        return f"{head}; path not checked (--no-verify)"
    if outcome.status == "verified":
        before = chosen.checked - 1
        fallback = f", after {before} better design{'s' * (before != 1)} without a path" if before else ""
        over = "" if chosen.plan.within_nominal else f"; {torque_verdict(chosen.plan)}"
        return f"{head}; path verified, cycle time {chosen.plan.duration:.1f} s{fallback}{over}"
    checked = "the 1 design" if len(outcome.tried) == 1 else f"the {len(outcome.tried)} designs"
    return f"{head}; NO path verified for {checked} checked (this one: {chosen.plan.reason})"


def front_summary(outcome: RunOutcome) -> str:
    """One line: the front, i.e. the best design per DoF, with its path check."""
    cells = []
    for f in outcome.front:
        check = {None: "", True: ", verified", False: ", no path"}[None if f.plan is None else f.plan.success]
        cells.append(f"{f.dof} DoF {f.objective:.3f} Nm{check}{' (returned)' if f is outcome.chosen else ''}")
    return "best per DoF: " + "; ".join(cells) + " (pareto.csv)"


def _args_task(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    imp = sub.add_parser(
        "import",
        help="read a CoBRA/Timor task JSON and write it as a moirs-gym task file",
        description="Read a CoBRA/Timor task JSON and write it as a moirs-gym task file (docs/task-format.md).",
    )
    imp.add_argument("file", type=Path, help="CoBRA task JSON")
    imp.add_argument("--out", required=True, type=out_path, help="task file to write (.yaml or .yml)")
    imp.add_argument("--overwrite", action="store_true", help="replace --out if the file exists")
    exp = sub.add_parser(
        "export",
        help="write a moirs-gym task file as CoBRA/Timor task JSON",
        description="Write a moirs-gym task file as CoBRA/Timor task JSON (docs/task-format.md).",
    )
    exp.add_argument("task", type=Path, help="moirs-gym task file (YAML/JSON)")
    exp.add_argument(
        "--out", required=True, type=out_path, help="CoBRA file to write (.json); its name without .json is the task ID"
    )
    exp.add_argument("--overwrite", action="store_true", help="replace --out if the file exists")


def cmd_task(args: argparse.Namespace) -> int:
    """Convert between CoBRA task JSON and moirs-gym task files; print the written file's path.

    What had to be approximated (a tolerance taken as a ball inside it, a base tolerance not used)
    is printed as ``moirs-gym: note:`` lines on stderr.
    """
    from moirs_gym.cobra import cobra_json, import_task, task_to_cobra
    from moirs_gym.files import write_atomic
    from moirs_gym.task import task_yaml

    if args.action == "import":
        out = claim_file(args.out, overwrite=args.overwrite, suffixes=(".yaml", ".yml"))
        task, notes = import_task(args.file)
        write_atomic(out, task_yaml(task, out))
    else:
        out = claim_file(args.out, overwrite=args.overwrite, suffixes=(".json",))
        doc, notes = task_to_cobra(_task(args.task), out)
        write_atomic(out, cobra_json(doc))
    for note in notes:
        print(f"{PROG}: note: {note}", file=sys.stderr)
    print(out)
    return 0


# name -> (help, add the arguments, run); other modules' commands are added here the same way.
COMMANDS: dict[str, tuple[str, Callable[[argparse.ArgumentParser], None], Callable[[argparse.Namespace], int]]] = {
    "urdf": ("write the URDF (+ meshes, or a ROS package) of a composition", _args_urdf, cmd_urdf),
    "render": ("render a composition, optionally in a task's work-cell, to a PNG", _args_render, cmd_render),
    "evaluate": (
        "evaluate a composition on a task (reach, collision, torques, objective)",
        _args_evaluate,
        cmd_evaluate,
    ),
    "verify": (
        "plan a composition's motion through a task's TSLs (OMPL) and check the torques along it",
        _args_verify,
        cmd_verify,
    ),
    "design": ("design a composition for a task with the GA, random search or PPO", _args_design, cmd_design),
    "task": ("convert tasks between CoBRA/Timor JSON and moirs-gym task files (import, export)", _args_task, cmd_task),
}


def build_parser() -> argparse.ArgumentParser:
    """The ``moirs-gym`` parser: one subparser per row of :data:`COMMANDS`, each with its own flags."""
    parser = argparse.ArgumentParser(
        prog=PROG, description="Design modular manipulators from the MOIRs Mark-2 library."
    )
    limits.add_version(parser)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (help_text, add_args, run) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        add_args(p)
        p.set_defaults(run=run)
    return parser


def _read_library() -> int:
    """Read the library first (exit status 0): modules read it as they are imported, the parser's too,
    so a bad library file is one error line here, not a traceback from an import."""
    load_library()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit status (0 ok, 2 bad usage or input).

    Only the project's own :class:`~moirs_gym.errors.InputError` (and OSError about a path) becomes
    one ``moirs-gym: error:`` line; anything else is a bug and keeps its traceback.
    """
    status = run_main(PROG, _read_library)
    if status:
        return status
    args = limits.parse_argv(build_parser(), argv)
    args.argv = None if argv is None else limits.argv_text(argv)  # the call design.json records as its command
    return run_main(PROG, lambda: args.run(args))


if __name__ == "__main__":
    sys.exit(main())
