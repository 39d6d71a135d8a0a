"""The ``moirs-gym`` command line: one function per subcommand, registered in :data:`COMMANDS`.

To add a subcommand, write ``_args_NAME(parser)`` and ``cmd_NAME(args) -> int`` and add a row to
:data:`COMMANDS`. Bad input (a composition, a task file, an argument value) is reported as one
``moirs-gym: error: ...`` line on stderr with exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from moirs_gym.design import Design
from moirs_gym.errors import InputError
from moirs_gym.task import load_task

PROG = "moirs-gym"
EXIT_USAGE = 2  # argparse's status for bad usage; bad input values get the same


class CLIError(InputError):
    """A bad argument value found after parsing (reported like an argparse error)."""


def _composition(text: str) -> Design:
    return Design.parse(text)


def _joint_angles(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise CLIError(f"--q {text!r}: expected comma-separated joint angles in radians, e.g. 0,0.5,-1.2") from None


def _args_urdf(p: argparse.ArgumentParser) -> None:
    p.add_argument("composition", help='e.g. "H1-H4(-45,S2)-H3(45,C2)"')
    p.add_argument("--out", required=True, type=Path, help="output folder (robot.urdf and meshes/, or the package)")
    p.add_argument("--ros-package", metavar="NAME", help="write a ROS package NAME at --out instead")


def cmd_urdf(args: argparse.Namespace) -> int:
    """Write a composition's URDF (with meshes), or a ROS package; print the URDF's path."""
    from moirs_gym.urdf import write_ros_package, write_urdf

    design = _composition(args.composition)
    print(write_ros_package(design, args.out, args.ros_package) if args.ros_package else write_urdf(design, args.out))
    return 0


def _args_render(p: argparse.ArgumentParser) -> None:
    p.add_argument("composition", help='e.g. "H1-H4(-45,S2)-H3(45,C2)"')
    p.add_argument("--task", type=Path, help="task file (YAML/JSON): obstacles and TSLs to draw")
    p.add_argument(
        "--q",
        action="append",
        default=[],
        metavar="Q1,Q2,...",
        help="joint angles in radians (write --q=-0.5,1,0 when the first is negative); repeat to overlay poses",
    )
    p.add_argument("--out", required=True, type=Path, help="PNG file to write")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)


def cmd_render(args: argparse.Namespace) -> int:
    """Render a composition (in a task's cell, at the given poses) to a PNG; print its path."""
    from moirs_gym.render import render_scene, save_png

    design = _composition(args.composition)
    task = load_task(args.task) if args.task else None
    qs = [_joint_angles(q) for q in args.q]
    for q in qs:
        if len(q) != design.dof:
            raise CLIError(f"--q {','.join(map(str, q))}: {design.format()} has {design.dof} joints, not {len(q)}")
    if args.width <= 0 or args.height <= 0:
        raise CLIError(f"--width/--height must be positive, got {args.width} x {args.height}")
    print(save_png(render_scene(design, task, qs or None, args.width, args.height), args.out))
    return 0


def _robot_names() -> tuple[str, ...]:
    from moirs_gym.baselines import ROBOTS

    return tuple(ROBOTS)


def _design_or_robot(args: argparse.Namespace, task):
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
    p.add_argument("--task", required=True, type=Path, help="task file (YAML/JSON)")
    p.add_argument("--seed", type=int, default=0, help="seed of the multi-start IK (default 0)")
    p.add_argument("--json", action="store_true", help="print exactly one JSON object")
    p.add_argument("--urdf-out", type=Path, metavar="DIR", help="also write the evaluated URDF (as `urdf` does)")


def cmd_evaluate(args: argparse.Namespace) -> int:
    """Evaluate a composition on a task: reachability, collision, torques and the objective."""
    import json

    from moirs_gym.evaluator import evaluate

    task = load_task(args.task)
    design = _design_or_robot(args, task)
    result = evaluate(design, task, seed=args.seed)
    if args.urdf_out:
        from moirs_gym.urdf import write_urdf

        write_urdf(design, args.urdf_out)
    if args.json:
        print(json.dumps(result.to_dict()))
        return 0
    print(format_evaluation(result))
    return 0


def _args_verify(p: argparse.ArgumentParser) -> None:
    p.add_argument("composition", nargs="?", help='e.g. "H1-H2(45)-L3(45,S1)" (or --robot)')
    p.add_argument("--robot", choices=_robot_names(), help="verify an industrial arm instead of a composition")
    p.add_argument("--task", required=True, type=Path, help="task file (YAML/JSON)")
    p.add_argument("--out", required=True, type=Path, help="folder for path.json, torques.png, path.png, report.md")
    p.add_argument("--seed", type=int, default=0, help="seed of the evaluation (default 0)")
    p.add_argument("--time-limit", type=float, default=2.0, help="RRT-Connect seconds per segment (default 2)")


def cmd_verify(args: argparse.Namespace) -> int:
    """Plan the motion through the TSLs (OMPL), time it, check the torques along it; write the report.

    Exit status 0 when a path was found, 1 when the design fails verification (the files say why).
    """
    from moirs_gym.report import verify_and_write

    if args.time_limit <= 0:
        raise CLIError(f"--time-limit must be positive, got {args.time_limit}")
    task = load_task(args.task)
    result = verify_and_write(_design_or_robot(args, task), task, args.out, seed=args.seed, time_limit=args.time_limit)
    if result.success:
        print(
            f"{result.composition} on {result.task}: path found ({len(result.segments)} segments, "
            f"{result.duration:.1f} s), max |tau|/tau_nom {result.max_torque_ratio:.2f}"
        )
    else:
        print(f"{result.composition} on {result.task}: verification FAILED: {result.reason}")
    print(f"outputs in {args.out}")
    return 0 if result.success else 1


def format_evaluation(e) -> str:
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
    from moirs_gym.design_run import AGENTS, DEFAULT_BUDGET

    p.add_argument("--task", required=True, type=Path, help="task file (YAML/JSON)")
    p.add_argument("--agent", required=True, choices=sorted(AGENTS), help="the designer")
    p.add_argument("--budget", type=int, default=DEFAULT_BUDGET, help=f"unique evaluations (default {DEFAULT_BUDGET})")
    p.add_argument("--seed", type=int, default=0, help="seed of the designer (default 0)")
    p.add_argument("--workers", type=int, default=1, help="evaluator processes (default 1)")
    p.add_argument("--population", type=int, help="population / batch size (default: the agent's)")
    p.add_argument("--generations", type=int, help="GA generations at most (default: the agent's)")
    p.add_argument("--model", type=Path, help="ppo: trained policy zip (generalist with --samples, else warm start)")
    p.add_argument("--samples", type=int, help="ppo: best of K policy episodes (1 = zero-shot, deterministic)")
    p.add_argument("--no-verify", action="store_true", help="skip the motion-planning verification of the result")
    p.add_argument("--out", required=True, type=Path, help="output folder (replaced atomically when the run ends)")


def cmd_design(args: argparse.Namespace) -> int:
    """Design a composition for a task with a designer; write design.json, robot/, history, plots."""
    from tqdm import tqdm

    from moirs_gym.design_run import finish_run, run_agent

    task = load_task(args.task)
    counts = {k: getattr(args, k) for k in ("population", "generations", "samples") if getattr(args, k) is not None}
    for k, v in {"budget": args.budget, "workers": args.workers, **counts}.items():
        if v < 1:
            raise CLIError(f"--{k} must be at least 1, got {v}")
    options = {**counts, **({"model": args.model} if args.model is not None else {})}
    if args.model is not None and not args.model.is_file():
        raise CLIError(f"--model {args.model}: no such file")
    total = min(args.budget, args.samples) if args.samples else args.budget
    with tqdm(total=total, unit="eval", desc=f"{args.agent} {task.name}", dynamic_ncols=True) as bar:

        def progress(done: int, status: str) -> None:
            bar.update(done - bar.n)
            bar.set_postfix_str(status, refresh=False)

        try:
            result = run_agent(args.agent, task, args.budget, args.seed, args.workers, progress, **options)
            out = finish_run(result, task, args.out, verify=not args.no_verify, workers=args.workers)
        except KeyboardInterrupt:
            bar.close()  # ends the bar's line, so the message gets a line of its own
            # Outputs are staged and renamed into place at the end, so nothing partial is left behind.
            print(f"{PROG}: interrupted; {args.out} not written", file=sys.stderr)
            return 130
    e = result.evaluation
    if e.feasible:
        print(f"best design: {e.composition} ({e.dof} DoF), feasible, objective {e.objective:.3f} Nm")
    else:
        failing = ", ".join(k for k, ok in e.constraints.items() if not ok)
        print(f"no feasible design found; best infeasible: {e.composition} ({e.dof} DoF), fails {failing}")
    print(f"{result.evaluations} evaluations in {result.seconds:.1f} s; outputs in {out}")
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
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description="Design modular manipulators from the MOIRs Mark-2 library."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (help_text, add_args, run) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        add_args(p)
        p.set_defaults(run=run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit status (0 ok, 2 bad usage or input)."""
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except (ValueError, OSError) as e:
        # DesignError, TaskError and CLIError are ValueErrors, as is a library's complaint about an
        # argument (e.g. a bad ROS package name); one line, so multi-line messages are joined.
        print(f"{PROG}: error: {' '.join(str(e).split())}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
