"""The verification's torque figure: its legend lists only lines that are drawn within the axes."""

from __future__ import annotations

import dataclasses

import matplotlib.pyplot as plt
import numpy as np
import pytest

from moirs_gym.evaluator import evaluate
from moirs_gym.kinematics import forward
from moirs_gym.planning import verify
from moirs_gym.report import (
    front_markdown,
    infeasible_markdown,
    plan_summary,
    report_markdown,
    torque_figure,
    torque_plot,
)
from moirs_gym.task import TSL, Obstacle, Task
from moirs_gym.urdf import as_chain

ARM = "H1-H2(45)-L3(45,S1)"


@pytest.fixture(scope="module")
def plan():
    """A real verified path of a 3-joint arm between two poses in an empty cell."""
    chain = as_chain(ARM)
    qs = np.array([[0.4, 0.6, -0.8], [1.6, 0.9, -0.4]])
    tool = forward(chain, qs).tool[:, :3, 3]
    task = Task(name="two poses", tsls=tuple(TSL(tuple(map(float, p))) for p in tool))
    e = evaluate(chain.design, task)
    tsls = [
        dataclasses.replace(t, q=list(map(float, q)), reached=True, collision_free=True, within_torque=True)
        for t, q in zip(e.tsls, qs, strict=True)
    ]
    result = verify(chain, task, dataclasses.replace(e, tsls=tsls, feasible=True), time_limit=5.0)
    assert result.success and result.trajectory is not None
    return result


def _nominal_lines(ax) -> list[float]:
    return sorted(line.get_ydata()[0] for line in ax.get_lines() if line.get_linestyle() == "--")


def _figure(result):
    fig = torque_plot(result)
    axes = [ax for ax in fig.axes if ax.get_ylabel().startswith("joint")]
    legend = [t.get_text() for lg in fig.legends for t in lg.get_texts()]
    legend += [t.get_text() for ax in axes if ax.get_legend() for t in ax.get_legend().get_texts()]
    boxes = [" ".join(t.get_text() for t in ax.texts) for ax in axes]
    lines = [_nominal_lines(ax) for ax in axes]
    limits = [ax.get_ylim() for ax in axes]
    plt.close(fig)
    return legend, boxes, lines, limits


def test_nominal_lines_only_where_they_fit_and_the_legend_follows(plan):
    peaks = np.asarray(plan.max_torque)
    fitting = dataclasses.replace(plan, torque_nominal=list(2 * peaks))
    legend, boxes, lines, limits = _figure(fitting)
    assert "±τ_nom" in legend
    for nom, drawn, (lo, hi), box in zip(2 * peaks, lines, limits, boxes, strict=True):
        assert drawn == pytest.approx([-nom, nom]) and lo < -nom and nom < hi and "off-scale" not in box

    far = dataclasses.replace(plan, torque_nominal=list(100 * peaks))
    legend, boxes, lines, limits = _figure(far)
    assert "±τ_nom" not in legend and legend  # the torque curve is still explained
    assert all(drawn == [] for drawn in lines)
    assert all("off-scale" in box for box in boxes)

    # A torque over τ_nom (a path timed within τ_peak only) stays on the axes, with the τ_nom lines.
    over = dataclasses.replace(plan, torque_nominal=list(peaks / 2.3))
    legend, boxes, lines, limits = _figure(over)
    for most, drawn, (lo, hi) in zip(peaks, lines, limits, strict=True):
        assert drawn == pytest.approx([-most / 2.3, most / 2.3]) and lo < -most and most < hi

    # Mixed: joint 1 fits, the others do not; the legend names the line that joint 1's axis shows.
    mixed = dataclasses.replace(plan, torque_nominal=[2 * peaks[0], *(100 * peaks[1:])])
    legend, boxes, lines, limits = _figure(mixed)
    assert "±τ_nom" in legend and len(lines[0]) == 2 and all(drawn == [] for drawn in lines[1:])
    assert "off-scale" not in boxes[0] and all("off-scale" in b for b in boxes[1:])


def test_real_nominal_limits_in_the_written_figure(plan, tmp_path):
    legend, boxes, lines, limits = _figure(plan)
    for nom, drawn, (lo, hi), box in zip(plan.torque_nominal, lines, limits, boxes, strict=True):
        if drawn:
            assert lo < -nom and nom < hi and "off-scale" not in box
        else:
            assert "off-scale" in box and hi < nom
    assert ("±τ_nom" in legend) == any(lines)
    path = torque_figure(plan, tmp_path / "torques.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_failed_verification_draws_no_path_between_the_tsls(tmp_path):
    """path.png of a design with no path: the arm at its TSL solutions and the verdict, no tool line."""
    from PIL import Image

    from moirs_gym.render import render_scene
    from moirs_gym.report import path_figure
    from moirs_gym.task import load_task

    task = load_task("case-I-A")
    design = "H1-H4(-45,S2)-H3(45,C2)"  # the paper's: it misses TSL 1 in our cell
    e = evaluate(design, task)
    result = verify(design, task, e)
    assert not result.success
    img = np.asarray(Image.open(path_figure(as_chain(design), task, result, tmp_path / "path.png")).convert("RGB"))
    title = f"{result.composition} on {result.task}: NO PATH: {result.reason}"
    assert np.array_equal(img, render_scene(design, task, [np.asarray(q) for q in result.qs], 800, 600, title=title))


def test_a_path_over_the_nominal_torques_says_so_in_every_verdict(plan):
    """A path timed within τ_peak only (a static torque over τ_nom on it) is found, but not within the
    ratings the evaluator holds the TSLs to: the one-line summary and report.md say so."""
    assert plan.within_nominal and "within the nominal torques" in plan_summary(plan)
    peaks = np.asarray(plan.max_torque)
    over = dataclasses.replace(plan, torque_nominal=list(peaks / 2), within_nominal=False, max_torque_ratio=2.0)
    line = plan_summary(over)
    assert "path found" in line and "2.00: OVER the nominal torque on the path (within the peak torques only)" in line
    n = len(plan.segments)
    assert f"({n} segment{'s' * (n != 1)}, cycle time {plan.duration:.1f} s)" in line
    beyond = dataclasses.replace(over, torque_peak=list(peaks / 1.5))
    assert "(OVER the peak torques too)" in plan_summary(beyond)
    chain = as_chain(ARM)
    task = Task(
        name="two poses",
        tsls=tuple(TSL(tuple(map(float, p))) for p in forward(chain, np.array(plan.qs)).tool[:, :3, 3]),
    )
    e = evaluate(chain.design, task)
    assert "**Result: path found, max |tau|/tau_nom 2.00: OVER the nominal torque" in report_markdown(task, over, e)
    row = {"dof": 3, "composition": ARM, "objective": 1.0, "verified": True, "reason": "", "cycle_time": 1.0}
    row |= {"path_max_abs_torque": 3.0, "path_max_torque_ratio": 2.0, "path_within_nominal": False}
    row |= {"designs_checked": 1, "pareto": True, "returned": True}
    assert "2.00 (**over τ_nom**)" in front_markdown([row])
    assert "(**over τ_nom**)" not in front_markdown(
        [{**row, "path_max_torque_ratio": 0.9, "path_within_nominal": True}]
    )


def test_a_failed_verification_s_report_lists_only_what_was_done():
    """A segment without a path was neither simplified nor timed: no 0.00 figures, and no timing claimed."""
    design = "H1-H3(C1)-L2(45)-L1(15)-L3(90,C2)"
    e = evaluate(design, "case-I-A")
    result = verify(design, "case-I-A", e, planning_checks=50, alternatives=0)
    assert not result.success and "no path within the planning budget of 50" in result.reason
    from moirs_gym.task import load_task

    text = report_markdown(load_task("case-I-A"), result, e)
    assert "simplifying, timing and the torques along the path: not done" in text
    assert "timed time-optimally" not in text and "PyBullet's inverse dynamics" not in text
    row = next(line for line in text.splitlines() if line.startswith("| 1 | TSL 1"))
    assert row.endswith("| – | 0 | 0 | – | – |"), row


def test_the_no_feasible_design_report_tells_a_collision_from_a_clear_tsl():
    """Its clearances were printed in metres to 3 decimals: 9.8 mm against a margin of 10 mm (a collision)
    read "0.010", as a clear TSL's does, and the table had no collision column."""
    table = Obstacle("box", (0.45, 0.0, 0.15), size=(0.3, 0.8, 0.3))
    tsls = (TSL((0.35, 0.15, 0.45)), TSL((0.3, -0.25, 0.4), (180.0, 0.0, 0.0), "axis"), TSL((0.05, 0.4, 0.55)))
    task = Task(name="near", tsls=(*tsls, TSL((1.5, 1.0, 1.2))), obstacles=(table,), base_position=(0.0, 0.0, 0.2))
    e = evaluate("H4(15,S2)-H1(15)-H3(60,S1)-L4(75,C1)-L1(30)-L4(15,C2)", task)
    rows = {line.split(" | ")[0]: line.split(" | ") for line in infeasible_markdown(e, task).splitlines()}
    assert "clearance [mm] (δ = 10)" in rows["| TSL"] and "collision-free" in rows["| TSL"]
    for t in e.tsls:
        cells = rows[f"| {t.index + 1}"]
        mm = f"{t.min_distance * 1000:.1f}"
        assert cells[6] == (f"≥ {mm}" if t.min_distance >= e.distance_cap else mm)
        assert cells[7] == ("yes" if t.collision_free else "no")
    assert any(not t.collision_free and t.min_distance > 0.0095 for t in e.tsls)  # the case "0.010" hid


def test_a_one_tsl_path_s_torque_figure_draws_its_sample():
    """A one-TSL task's path is one sample at rest: drawn as a line alone, every axis came out empty (its
    legend naming a line drawn nowhere), and report.md said "the 1 TSLs"."""
    task = Task(name="one", tsls=(TSL((0.3, 0.1, 0.4)),))
    arm = "H1-H3(15,C1)-H2(30)-L2-L1(-30)-L2(30)"
    result = verify(arm, task)
    assert result.success and len(result.trajectory.t) == 1
    fig = torque_plot(result)
    try:
        for ax in fig.axes:
            (line,) = ax.lines[:1]
            assert line.get_marker() == "o" and len(line.get_xdata()) == 1
        (handle,) = fig.legends[0].legend_handles
        assert handle.get_marker() == "o"
    finally:
        plt.close(fig)
    text = report_markdown(task, result, evaluate(arm, task))
    assert "the evaluator's solutions at the 1 TSL (task-space locations" in text
