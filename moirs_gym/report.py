"""The verification's files: path.json, trajectory.csv, torques.png, path.png and report.md (all written atomically)."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from moirs_gym.evaluator import Evaluation
from moirs_gym.files import write_atomic
from moirs_gym.kinematics import Chain, forward
from moirs_gym.planning import PlanResult, segment_failure
from moirs_gym.render import render_scene, save_png
from moirs_gym.task import Task

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from moirs_gym.design import Design


def torque_figure(result: PlanResult, path: str | Path) -> Path:
    """Write :func:`torque_plot` as a PNG."""
    import matplotlib.pyplot as plt

    fig = torque_plot(result)
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=110)
    finally:
        plt.close(fig)
    return write_atomic(path, buf.getvalue())


def torque_plot(result: PlanResult) -> Figure:
    """Each joint's torque along the timed path with ±τ_nom dashed (like the paper's torque figures).

    A joint whose τ_nom is far above its torques gets an axis scaled to the torques, without the
    ±τ_nom lines (its label says "off-scale"); the legend lists only lines drawn in the figure.
    Returns the matplotlib figure (the caller closes it).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    traj = result.trajectory
    n = len(result.max_torque)
    fig, axes = plt.subplots(n, 1, figsize=(7.0, 1.5 + 1.2 * n), sharex=True, squeeze=False)
    arrivals = [s.times[-1] for s in result.segments if s.times][:-1]
    # A one-TSL task's path is one sample at rest, which a line alone does not draw: mark the samples then.
    marker = "o" if len(traj.t) == 1 else ""
    nominal_drawn = False
    for j, ax in enumerate(axes[:, 0]):
        ax.plot(traj.t, traj.tau[:, j], color="C0", lw=1.2, marker=marker, ms=4)
        nom = result.torque_nominal[j]
        most = max(result.max_torque[j], 1e-6)
        # Nominal limits far above the path's torques would flatten the curve: show both when they fit.
        fits = nom < 6 * most
        if fits:
            for sign in (1, -1):
                ax.axhline(sign * nom, color="C3", ls="--", lw=1.0)
            nominal_drawn = True
        span = max(nom * 1.15, most * 1.1) if fits else most * 1.4  # a torque over τ_nom stays in view
        ax.set_ylim(-span, span)
        for t in arrivals:
            ax.axvline(t, color="0.6", ls=":", lw=0.8)
        ax.set_ylabel(f"joint {j + 1}\n[Nm]")
        ax.text(
            0.99,
            0.92,
            f"max |τ| {result.max_torque[j]:.3f} / τ_nom {nom:g}" + ("" if fits else " (off-scale)"),
            transform=ax.transAxes,
            ha="right",
            va="top",
            fontsize=8,
        )
        ax.grid(alpha=0.3)
    handles = [Line2D([], [], color="C0", lw=1.2, marker=marker, ms=4, label="τ along the path")]
    if nominal_drawn:
        handles.append(Line2D([], [], color="C3", ls="--", lw=1.0, label="±τ_nom"))
    axes[-1, 0].set_xlabel("time [s]   (dotted: arrival at a TSL)")
    fig.suptitle(f"{result.composition} on {result.task}: joint torques along the path", fontsize=10)
    fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, 0.96), ncol=2, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    return fig


def _short_reason(result: PlanResult) -> str:
    """The failure for a picture's title: a segment's own status without what the other IK solutions gave
    (a title of a few hundred characters shrank to an unreadable size; report.md has the whole reason)."""
    k = result.failed_segment
    if k is None or k >= len(result.segments):
        return result.reason
    short = segment_failure(k, result.segments[k].status)
    return short if short == result.reason else f"{short} (more in report.md)"


def path_figure(
    chain: Chain, task: Task, result: PlanResult, path: str | Path, width: int = 800, height: int = 600
) -> Path:
    """The robot at every TSL in the cell with tool0's path drawn over it (TSLs marked), titled with the verdict."""
    qs = [np.asarray(q) for q in result.qs]
    tool = None  # without a path, no line: one between the TSLs would read as a path
    if result.success and result.trajectory is not None:
        tool = result.trajectory.tool
    elif result.success:
        tool = forward(chain, np.array(qs), task.base_matrix()).tool[:, :3, 3]
    over = "" if result.within_nominal else ", OVER the nominal torque"
    status = f"path found{over}" if result.success else f"NO PATH: {_short_reason(result)}"
    title = f"{result.composition} on {result.task}: {status}"
    return save_png(render_scene(chain, task, qs, width, height, title=title, path=tool), path)


def report_markdown(task: Task, result: PlanResult, evaluation: Evaluation) -> str:
    """report.md: what was checked, the outcome per segment and per joint, and the figures."""
    s = result.settings
    lines = [
        f"# Verification of {result.composition} on {result.task}",
        "",
        f"**Result: {'path found, ' + torque_verdict(result) if result.success else 'FAILED, ' + result.reason}**",
        "",
        "What was checked:",
        f"- the evaluator's solutions at the {len(task.tsls)} TSL{'s' * (len(task.tsls) != 1)} (task-space "
        f"locations; IK seed {result.seed}): "
        f"{'feasible' if evaluation.feasible else 'NOT feasible'} "
        f"({', '.join(f'{k} ' + ('ok' if v else 'FAILS') for k, v in evaluation.constraints.items())});",
        f"- RRT-Connect (OMPL) in joint space between consecutive TSL solutions, a budget of "
        f"{s['planning_checks']} validity check{'s' * (s['planning_checks'] != 1)} per segment "
        f"(a safety net of {s['time_limit']:g} s); "
        f"a state is valid when the robot keeps δ = {s['safety_margin']:g} m from the obstacles, the floor and "
        f"itself; states checked every {s['resolution'] * 100:.3f} % of the joint-space extent (no arm point "
        "moves more than 2δ between checks);",
    ]
    if s.get("alternatives") and result.segments:
        lines.append(
            f"- a segment without a path between the evaluator's solutions: up to {s['alternatives']} "
            f"pair{'s' * (s['alternatives'] != 1)} of other "
            "valid IK solutions at its ends (converged, collision-free, within τ_nom; the first segment's start "
            f"too, later ones start where the path arrived), {s['alternative_checks']} "
            f"check{'s' * (s['alternative_checks'] != 1)} each, the first "
            "pair joined kept;"
        )
    if result.success:
        lines += [
            f"- the path simplified ({s['simplify_checks']} check{'s' * (s['simplify_checks'] != 1)}), then timed "
            + (
                f"time-optimally (toppra) within {s['speed_scale']:g} × the actuators' speed limits and "
                f"{s['torque_share']:g} × τ_nom (× τ_peak where no timing stays within τ_nom, a static torque over "
                "it on the path: the segment's timing says which): along a spline through the waypoints where it "
                "stays collision-free, else stopping at each waypoint;"
                if s["timing"] == "toppra"
                else f"with a rest at each waypoint and a synchronised trapezoid between waypoints at ≤ "
                f"{s['speed_scale']:g} × the actuators' speed limits, full speed reached in {s['accel_time']:g} s;"
            ),
            f"- joint torques along the timed path (sampled every {s['dt']:g} s, and at toppra's grid points) from "
            f"PyBullet's inverse dynamics on the robot's URDF, with velocities and accelerations (payload "
            f"{task.payload_kg:g} kg at tool0).",
        ]
    else:  # a found path would have had these done next
        lines.append("- simplifying, timing and the torques along the path: not done, as no path was found.")
    lines.append("")
    if result.segments:
        lines += [
            "| segment | from → to | status | planning checks | pairs tried (their checks) | planning [s] | "
            "simplify [s] | waypoints | states checked on path | timing | cycle time [s] |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for seg in result.segments:
            ok = seg.success  # a failed segment was neither simplified nor timed
            simplify, cycle = _cell(seg.simplify_seconds if ok else None, 2), _cell(seg.duration, 2)
            lines.append(
                f"| {seg.index + 1} | TSL {seg.start_tsl + 1} → TSL {seg.goal_tsl + 1} | {seg.status} | "
                f"{seg.planning_checks} | {seg.attempts} ({seg.checks_all_attempts}) | {seg.planning_seconds:.2f} | "
                f"{simplify} | "
                f"{len(seg.waypoints)} | {seg.states} | {seg.timing or '–'} | {cycle} |"
            )
        lines.append("")
    if result.success:
        lines += ["| joint | max \\|τ\\| [Nm] | τ_nom [Nm] | ratio |", "|---|---|---|---|"]
        for j, (m, nom) in enumerate(zip(result.max_torque, result.torque_nominal, strict=True)):
            lines.append(f"| {j + 1} | {m:.3f} | {nom:g} | {m / nom:.2f} |")
        note = other_solutions_note(result)
        if note:
            lines += [
                "",
                f"The path joins {note}; the design's objective, {evaluation.objective:.3f} Nm, is the evaluator's, at "
                "its own solutions.",
            ]
        lines += [
            "",
            f"Cycle time {result.duration:.2f} s; peak |τ|/τ_nom along the timed path {result.max_torque_ratio:.2f}.",
            "",
            "![torques](torques.png)",
            "",
        ]
    lines += ["![path](path.png)", ""]
    return "\n".join(lines)


def write_verification(
    chain: Chain,
    task: Task,
    result: PlanResult,
    evaluation: Evaluation,
    out_dir: str | Path,
    tried: list[dict] | None = None,
    front: list[dict] | None = None,
    runs: list[dict] | None = None,
    design_seed: int | None = None,
    run: dict | None = None,
) -> dict:
    """Write path.json, trajectory.csv and torques.png (when a path exists), path.png and report.md into ``out_dir``.

    A design run adds ``front`` (its best design per DoF, the rows of design.json's ``front``) and
    ``tried`` (every design whose path it checked), listed in report.md; one of several runs
    (``--runs``) adds ``runs`` (design.json's ``run.params.runs``) and the ``design_seed`` that found
    the design; ``run``: design.json's ``run`` object with the run's ``prefer``, for how it was made.
    """
    out = Path(out_dir)
    files = {"path.json": write_atomic(out / "path.json", json.dumps(result.to_dict(), indent=1) + "\n")}
    if result.trajectory is not None:
        files["trajectory.csv"] = write_atomic(out / "trajectory.csv", trajectory_csv(result))
        files["torques.png"] = torque_figure(result, out / "torques.png")
    files["path.png"] = path_figure(chain, task, result, out / "path.png")
    text = report_markdown(task, result, evaluation)
    text += (front_markdown(front) if front else "") + (tried_markdown(tried) if tried else "")
    text += runs_markdown(runs, design_seed) if runs else ""
    text += run_markdown(run) if run else ""
    files["report.md"] = write_atomic(out / "report.md", text)
    return files


def trajectory_csv(result: PlanResult) -> str:
    """trajectory.csv: the timed path as it was sampled for its torques, one row a sample, so a controller or
    a check outside moirs-gym can use the motion itself (path.json holds only the waypoints and their times)."""
    traj = result.trajectory
    assert traj is not None
    n = traj.q.shape[1]
    names = ["t"] + [f"{quantity}{j + 1}" for quantity in ("q", "qd", "qdd", "tau") for j in range(n)]
    names += ["tool_x", "tool_y", "tool_z", "waypoint"]
    data = np.column_stack([traj.t, traj.q, traj.qd, traj.qdd, traj.tau, traj.tool, traj.vertex.astype(float)])
    buf = io.StringIO()
    np.savetxt(buf, data, delimiter=",", fmt="%.9g", header=",".join(names), comments="")
    return buf.getvalue()


def failing_tsls(evaluation: Evaluation) -> str:
    """Which constraints an evaluation fails, each with the TSLs that fail it (1-based, as in the reports),
    e.g. ``reachability (TSL 3: 1.470 m off), collision (TSL 1)``."""
    checks = {
        "reachability": lambda t: not t.reached,
        "collision": lambda t: t.reached and not t.collision_free,
        "torque": lambda t: t.reached and not t.within_torque,
    }
    parts = []
    for name, ok in evaluation.constraints.items():
        if ok:
            continue
        bad = [t for t in evaluation.tsls if name in checks and checks[name](t)]
        shown = [
            f"TSL {t.index + 1}" + (f": {t.position_error:.3f} m off" if name == "reachability" else "") for t in bad
        ]
        parts.append(name + (f" ({', '.join(shown)})" if shown else ""))
    return ", ".join(parts)


def infeasible_markdown(
    evaluation: Evaluation,
    task: Task,
    runs: list[dict] | None = None,
    design_seed: int | None = None,
    run: dict | None = None,
) -> str:
    """report.md of a run that found no feasible design: its best design and, per TSL, what failed there."""
    e = evaluation
    lines = [
        f"# No feasible design for {task.name}",
        "",
        f"No design the run evaluated reaches every TSL without collision and within its actuators' torques. "
        f"Its best design, `{e.composition}` ({e.dof} DoF), fails {failing_tsls(e)}.",
        "",
        f"| TSL | position [m] | mode | reached | position error [m] | angle error [°] | clearance [mm] "
        f"(δ = {task.safety_margin * 1000:g}) | collision-free | torque ok |",
        "|---:|---|---|---|---:|---:|---:|---|---|",
    ]
    yes_no = {True: "yes", False: "no"}
    for t, r in zip(task.tsls, e.tsls, strict=True):
        where = ", ".join(f"{x:.3f}" for x in t.position)
        # In mm to 0.1: a clearance of 9.8 mm against a margin of 10 read "0.010" in metres, as a clear one does;
        # distances are measured up to the cap only.
        clearance = f"{'≥ ' if r.min_distance >= e.distance_cap else ''}{r.min_distance * 1000:.1f}"
        lines.append(
            f"| {r.index + 1} | {where} | {t.mode} | {yes_no[r.reached]} | {r.position_error:.3f} | "
            f"{r.angle_error_deg:.1f} | {clearance} | {yes_no[r.collision_free]} | {yes_no[r.within_torque]} |"
        )
    lines += [
        "",
        f"A TSL missed by far may lie beyond any arm's reach from the base at {list(task.base_position)}; one "
        f"missed by little, or a collision, may yield to a larger `--budget` or more `--runs`.",
    ]
    text = "\n".join(lines) + "\n"
    return text + (runs_markdown(runs, design_seed) if runs else "") + (run_markdown(run) if run else "")


def runs_markdown(runs: list[dict], design_seed: int | None) -> str:
    """The independent runs of ``moirs-gym design --runs`` (a section of report.md): each one's best design."""
    lines = ["", "## Runs", "", f"{len(runs)} independent runs; the design above was found by seed {design_seed}.", ""]
    lines += ["| seed | best design | objective [Nm] | evaluations |", "|---:|---|---:|---:|"]
    for r in runs:
        objective = _cell(r["objective"]) if r["feasible"] else "infeasible"
        lines.append(f"| {r['seed']} | {r['composition']} | {objective} | {r['evaluations']} |")
    return "\n".join(lines) + "\n"


def run_markdown(run: dict) -> str:
    """How a design run was made (a section of report.md, from design.json's ``run`` object and ``prefer``)."""
    surrogate = (run.get("params") or {}).get("surrogate")
    items = [f"made by `{run['command']}`"] if run.get("command") else []
    items += [
        f"designer `{run['agent']}`, seed {run['seed']} (`--seed`), budget {run['budget']} evaluations "
        f"({run['evaluations']} used, {run['seconds']:.1f} s of search; the path checks come on top)",
        f"screened by the surrogate `{Path(surrogate).name}`" if surrogate else "no surrogate screen",
    ]
    if run.get("prefer"):
        items.append(f"returned by `--prefer {run['prefer']}` among the verified designs")
    code = f" (code {run['code']})" if "code" in run else ""  # a design.json of a version before the digest
    items.append(
        f"moirs-gym {run['moirs_gym']}{code}; the objective is the sum over joints of each joint's rms static torque "
        "over the TSLs [Nm]; every setting is in `design.json` (`run`)"
    )
    return "\n## How this design was made\n\n" + "".join(f"- {item}\n" for item in items)


def _cell(x: float | None, digits: int = 3) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def _ratio_cell(f: dict) -> str:
    ratio = _cell(f["path_max_torque_ratio"], 2)
    return ratio if f["path_within_nominal"] in (None, True) else f"{ratio} (**over τ_nom**)"


def front_markdown(front: list[dict]) -> str:
    """The run's best design per DoF and its path check (a section of report.md, like pareto.csv)."""
    lines = [
        "",
        "## Best design per DoF",
        "",
        "Per DoF, the least-objective feasible design with a verified path (or, when none of its checked "
        "designs had one, the least-objective design); Pareto: no design of fewer DoF is as light.",
        "",
        "| DoF | composition | objective [Nm] | path | cycle time [s] | max \\|τ\\| [Nm] | max \\|τ\\|/τ_nom "
        "| designs checked | Pareto | returned |",
        "|---:|---|---:|---|---:|---:|---:|---:|---|---|",
    ]
    for f in front:
        path = {None: "not checked", True: "verified", False: f"no: {f['reason']}"}[f["verified"]]
        lines.append(
            f"| {f['dof']} | {f['composition']} | {f['objective']:.3f} | {path} | {_cell(f['cycle_time'], 2)} | "
            f"{_cell(f['path_max_abs_torque'], 2)} | {_ratio_cell(f)} | {f['designs_checked']} | "
            f"{'yes' if f['pareto'] else ''} | "
            f"{'**yes**' if f['returned'] else ''} |"
        )
    return "\n".join(lines) + "\n"


def tried_markdown(tried: list[dict]) -> str:
    """The designs a design run checked, in order, and how each fared (a section of report.md)."""
    lines = [
        "",
        "## Designs checked",
        "",
        "In the order checked: per DoF, its best distinct feasible designs, least objective first, until one "
        "had a path:",
        "",
        "| # | composition | DoF | objective [Nm] | path | why not |",
        "|---|---|---:|---:|---|---|",
    ]
    for k, t in enumerate(tried):
        ok = "verified" if t["verified"] else "no"
        lines.append(f"| {k + 1} | {t['composition']} | {t['dof']} | {t['objective']:.3f} | {ok} | {t['reason']} |")
    return "\n".join(lines) + "\n"


def torque_verdict(result: PlanResult) -> str:
    """The path's torques against the actuators' ratings, in a few words."""
    ratio = f"max |tau|/tau_nom {result.max_torque_ratio:.2f}"
    if result.within_nominal:
        return f"{ratio}, within the nominal torques"
    over_peak = any(m > p for m, p in zip(result.max_torque, result.torque_peak, strict=True))
    within = "OVER the peak torques too" if over_peak else "within the peak torques only"
    return f"{ratio}: OVER the nominal torque on the path ({within})"


def other_solutions_note(result: PlanResult) -> str:
    """Where the path joins other IK solutions than the evaluator's, and the objective at its own ("" if nowhere)."""
    if not result.other_solutions:
        return ""
    tsls = ", ".join(str(t + 1) for t in result.other_solutions)
    return (
        f"other IK solutions than the evaluator's at TSL {tsls}, the objective at the path's solutions "
        f"{result.path_objective:.3f} Nm"
    )


def plan_summary(result: PlanResult) -> str:
    """One line: path found (segments, cycle time, torques against the ratings), or why verification failed."""
    if not result.success:
        return f"{result.composition} on {result.task}: verification FAILED: {result.reason}"
    n = len(result.segments)
    note = other_solutions_note(result)
    return (
        f"{result.composition} on {result.task}: path found ({n} segment{'s' * (n != 1)}, cycle time "
        f"{result.duration:.1f} s{'; ' + note if note else ''}), {torque_verdict(result)}"
    )


def verify_and_write(
    design_or_chain: Design | Chain | str,
    task: Task,
    out_dir: str | Path,
    evaluation: Evaluation | None = None,
    seed: int = 0,
    **kw: Any,
) -> PlanResult:
    """Verify a design (:func:`moirs_gym.planning.verify`, ``kw`` its settings); write its files into ``out_dir``."""
    from moirs_gym.evaluator import evaluate
    from moirs_gym.planning import verify
    from moirs_gym.urdf import as_chain

    chain = as_chain(design_or_chain)
    if evaluation is None:
        evaluation = evaluate(chain if chain.design is None else chain.design, task, seed=seed)
    result = verify(chain, task, evaluation, seed=seed, **kw)
    write_verification(chain, task, result, evaluation, out_dir)
    return result
