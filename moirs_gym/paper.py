"""The paper's case studies reproduced (SPEC §9): GA designs, OMPL verification, baselines, claims.

:func:`reproduce` runs the GA on I-A, I-B, II-A, II-B and III (fixed seed and budget), verifies its
designs as ``moirs-gym design`` does (each DoF's best, then its next-best where one has no path; the
least-torque verified design is the case's), checks the II-A design on the neighbouring TSLs 3–6,
evaluates the UR10 and the Gen3 on II-B and every conventional 3-DoF arm on I-A, and writes
``OUT/<case>/`` (design.json, path.json, torques.png, path.png, report.md) and ``OUT/summary.json``;
``python evaluate.py --paper --out DIR`` is the command, and writes nothing outside ``DIR``.
:func:`write_docs` puts the section "## The paper reproduced" into ``docs/results.md`` (pictures
copied to ``docs/images/``) only when a maintainer asks for it with ``--update-docs``; its text names
the portable command (:func:`paper_command`), never a local path.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing
import re
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from moirs_gym.data import DOCS_DIR, ENVS_DIR
from moirs_gym.design import Design, all_designs
from moirs_gym.design_run import DEFAULT_VERIFY_TOP, MIN_DOF_FACTOR, choose, verified_front
from moirs_gym.errors import InputError
from moirs_gym.evaluator import Evaluation, EvaluatorPool, evaluate
from moirs_gym.files import write_atomic
from moirs_gym.outdir import claim_output
from moirs_gym.planning import DEFAULT_TIME_LIMIT, PlanResult
from moirs_gym.report import verify_and_write, write_verification
from moirs_gym.task import TSL, Task, load_task
from moirs_gym.urdf import as_chain

SECTION = "## The paper reproduced"
PAPER_BUDGET = 4000  # GA unique evaluations per case: the whole reproduction stays well under 15 min on 2 cores
PAPER_WORKERS = 2  # evaluator processes by default (the results do not depend on it: EvaluatorPool)
TOOL = "evaluate.py --paper"  # the manifest's tool: a paper folder is not an agent-mode one


@dataclass(frozen=True)
class PaperCase:
    """A case study and what the paper reports for it (SPEC §9; None where the paper gives no figure)."""

    key: str
    file: str
    composition: str
    dof: int
    torque_sum: float | None
    max_torque: float | None  # along the planned path
    note: str
    feasible: str = "yes"  # as the paper reports it
    path: str = "yes"


CASES = (
    PaperCase("I-A", "case_I_A.yaml", "H1-H4(-45,S2)-H3(45,C2)", 3, None, 4.0, "max torque ≈ 4 Nm along the path"),
    PaperCase("I-B", "case_I_B.yaml", "H1-H2(15)-L2-L1(-45)-L2(60)", 5, None, 3.5, "max torque ≈ 3.5 Nm"),
    PaperCase("II-A", "case_II_A.yaml", "H1-H2(45)-L3(45,S1)", 3, None, 0.6, "max torque ≈ 0.6 Nm"),
    PaperCase("II-B", "case_II_B.yaml", "H1-H1(45)-L2-L1(60)-L2(15)", 5, 4.12, 2.5, "torque sum 4.12, max ≈ 2.5 Nm"),
    PaperCase(
        "III", "case_III.yaml", "H1-H2-H4(S1)-L4(S1)-L1", 5, 6.076, None, "torque sum 6.076, ≥ 0.05 m error",
        feasible="no: ≥ 0.05 m error", path="not shown",
    ),
)  # fmt: skip


def _fmt(x: float | None, digits: int = 2) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def _design_json(evaluation: Evaluation, run: dict | None = None) -> str:
    d = evaluation.to_dict()
    if run is not None:
        d["run"] = run
    return json.dumps(d, indent=1) + "\n"


def _neighbour_task(task: Task) -> Task:
    """II-A's drop TSL followed by the neighbouring pots (extra.verify_tsls): the paper's TSLs 2–6."""
    extra = [
        TSL(tuple(t["position"]), tuple(t.get("rpy_deg", (0, 0, 0))), t.get("mode", "position"))
        for t in task.extra["verify_tsls"]
    ]
    return dataclasses.replace(task, name=f"{task.name}-neighbours", tsls=(task.tsls[1], *extra))


def _summary_row(key: str, evaluation: Evaluation, plan: PlanResult | None, seconds: float | None = None) -> dict:
    return {
        "case": key,
        "composition": evaluation.composition,
        "dof": evaluation.dof,
        "feasible": evaluation.feasible,
        "constraints": evaluation.constraints,
        "torque_sum": evaluation.objective,
        "max_torque_static": max((abs(q) for t in evaluation.tsls for q in t.torques), default=None),
        "worst_position_error": evaluation.worst_position_error,
        "path_found": None if plan is None else plan.success,
        "path_reason": None if plan is None else plan.reason,
        "max_torque_path": None if plan is None or not plan.success else max(plan.max_torque),
        "max_torque_ratio_path": None if plan is None or not plan.success else plan.max_torque_ratio,
        "seconds": seconds,
    }


def conventional_arms(task: Task, workers: int) -> dict:
    """Every conventional (all twists 0) 3-DoF composition on ``task``: how many reach, are free, are feasible.

    All of them, not a sample: a few thousand evaluate in seconds, and a sample missed the few feasible ones.
    """
    designs = all_designs(3, conventional_only=True)
    with EvaluatorPool(workers) as pool:
        evals = pool.map(designs, task, 0)
    reach = [e for e in evals if e.constraints["reachability"]]
    free = [e for e in reach if e.constraints["collision"]]
    feasible = [e for e in evals if e.feasible]
    collide = [e for e in reach if not e.constraints["collision"]]
    colliding = min(collide, key=lambda e: e.worst_penetration, default=None)
    lightest = min(feasible, key=lambda e: e.objective, default=None)
    return {
        "compositions": len(designs),
        "reach_all": len(reach),
        "reach_and_collision_free": len(free),
        "feasible": len(feasible),
        "feasible_compositions": [e.composition for e in sorted(feasible, key=lambda e: e.objective)],
        "least_colliding": None if colliding is None else colliding.composition,
        "least_penetration": None if colliding is None else colliding.worst_penetration,
        "lightest_feasible": None if lightest is None else lightest.composition,
        "lightest_feasible_torque_sum": None if lightest is None else lightest.objective,
    }


def _reproduce_case(
    case: PaperCase, out: Path, budget: int, seed: int, workers: int, time_limit: float
) -> tuple[dict, dict]:
    """One case: the GA, its designs verified as ``moirs-gym design`` verifies them, the files in
    ``out/<case>/``; return its summary row and its extra rows (II-A: the neighbouring TSLs)."""
    from moirs_gym.agents.ga import run_ga

    task = load_task(ENVS_DIR / case.file)
    t0 = time.perf_counter()
    result = run_ga(task, budget=budget, seed=seed, workers=workers)
    ga_seconds = time.perf_counter() - t0
    # Each DoF's best design verified, its next-best ones where it has no path; the least-torque
    # verified design is ours (the GA's best when none has a path).
    front, tried = verified_front(result, task, DEFAULT_VERIFY_TOP, say=lambda _: None, time_limit=time_limit)
    chosen = choose(front, "objective") or next((f for f in front if f.design == result.design), None)
    e = result.evaluation if chosen is None else chosen.evaluation
    folder = out / case.key
    run = {
        "agent": "ga",
        "budget": budget,
        "seed": seed,
        "evaluations": result.evaluations,
        "seconds": round(ga_seconds, 2),
        "ga_best": result.evaluation.composition,
        "paths_checked": tried,
    }
    write_atomic(folder / "design.json", _design_json(e, run))
    if chosen is None:  # no feasible design: its (failing) check is still the record
        plan = verify_and_write(result.design, task, folder, evaluation=e, time_limit=time_limit)
    else:
        plan = chosen.plan
        write_verification(as_chain(chosen.design), task, plan, e, folder)
    paper_eval = evaluate(Design.parse(case.composition, conventional_only=task.conventional_only), task)
    row = _summary_row(case.key, e, plan, ga_seconds)
    row["ga_best"] = {"composition": result.evaluation.composition, "torque_sum": result.evaluation.objective}
    row["designs_checked"] = len(tried)
    row["paper"] = dataclasses.asdict(case)
    row["paper_composition_on_our_cell"] = {
        "feasible": paper_eval.feasible,
        "constraints": paper_eval.constraints,
        "torque_sum": paper_eval.objective,
    }
    extra = {}
    if case.key == "II-A":
        ntask = _neighbour_task(task)
        for key, sub, composition in (
            ("II-A neighbours", "neighbours", e.composition),
            ("II-A neighbours, paper composition", "neighbours_paper_composition", case.composition),
        ):
            design = Design.parse(composition)
            ne = evaluate(design, ntask)
            nplan = verify_and_write(design, ntask, folder / sub, evaluation=ne, time_limit=time_limit)
            extra[key] = _summary_row("II-A TSLs 2-6", ne, nplan)
    return row, extra


def reproduce(
    out_dir: str | Path,
    budget: int = PAPER_BUDGET,
    seed: int = 0,
    workers: int = PAPER_WORKERS,
    time_limit: float = DEFAULT_TIME_LIMIT,
    progress: Callable[[str], None] = print,
) -> dict:
    """Run the whole reproduction into ``out_dir``; return the summary (also ``OUT/summary.json``)."""
    from moirs_gym.baselines import robot_chain
    from moirs_gym.render import render_scene, save_png

    out = Path(out_dir)
    start = time.perf_counter()
    summary: dict = {"budget": budget, "seed": seed, "workers": workers, "cases": [], "extra": {}}
    # Each case in a fresh process: OMPL takes its seed once per process, so a case's paths are then
    # those of `moirs-gym design` on it, whatever ran before (moirs_gym.planning._seed_ompl).
    spawn = multiprocessing.get_context("spawn")
    for case in CASES:
        with ProcessPoolExecutor(1, mp_context=spawn) as one:
            row, extra = one.submit(_reproduce_case, case, out, budget, seed, workers, time_limit).result()
        summary["cases"].append(row)
        summary["extra"].update(extra)
        progress(
            f"{case.key}: {row['composition']} feasible={row['feasible']} objective={_fmt(row['torque_sum'], 3)} "
            f"path={row['path_found']} ({time.perf_counter() - start:.0f} s)"
        )
        for key, n in extra.items():
            progress(f"{key}: {n['composition']} feasible={n['feasible']} path={n['path_found']}")
    ii_b = load_task(ENVS_DIR / "case_II_B.yaml")
    for name in ("ur10", "gen3"):
        chain = robot_chain(name)
        e = evaluate(chain, ii_b)
        folder = out / f"II-B-{name}"
        write_atomic(folder / "design.json", _design_json(e))
        save_png(render_scene(chain, ii_b, [t.q for t in e.tsls]), folder / "render.png")
        summary["extra"][name] = _summary_row(f"II-B {name}", e, None)
        progress(f"{name} on II-B: reach={e.constraints['reachability']} collision-free={e.constraints['collision']}")
    i_a = load_task(ENVS_DIR / "case_I_A.yaml")
    conv = conventional_arms(i_a, workers)
    shown = conv["lightest_feasible"] or conv["least_colliding"]  # the evidence against the claim, else for it
    if shown:
        arm = Design.parse(shown)
        e = evaluate(arm, i_a)
        save_png(render_scene(arm, i_a, [t.q for t in e.tsls]), out / "I-A-conventional" / "render.png")
        write_atomic(out / "I-A-conventional" / "design.json", _design_json(e))
    summary["extra"]["I-A conventional 3-DoF"] = conv
    progress(f"I-A conventional 3-DoF arms: {conv}")
    summary["claims"] = claims(summary)
    summary["seconds"] = round(time.perf_counter() - start, 1)
    write_atomic(out / "summary.json", json.dumps(summary, indent=1) + "\n")
    return summary


def claims(summary: dict) -> list[dict]:
    """The paper's claims, each checked against our numbers."""
    cases = {r["case"]: r for r in summary["cases"]}
    x = summary["extra"]
    ii_b, iii = cases["II-B"], cases["III"]
    better = ii_b["feasible"] and (not iii["feasible"] or (ii_b["torque_sum"] or 1e9) < (iii["torque_sum"] or 1e9))
    return [
        {
            "claim": "unconventional modules beat conventional-only on II-B (III)",
            "holds": bool(better),
            "ours": f"II-B {ii_b['composition']} torque sum {_fmt(ii_b['torque_sum'], 3)} (feasible "
            f"{ii_b['feasible']}) vs III {iii['composition']} {_fmt(iii['torque_sum'], 3)} "
            f"(feasible {iii['feasible']})",
        },
        {
            "claim": "the UR10 reaches the II-B TSLs but collides",
            "holds": bool(x["ur10"]["constraints"]["reachability"] and not x["ur10"]["constraints"]["collision"]),
            "ours": f"reach {x['ur10']['constraints']['reachability']}, "
            f"collision-free {x['ur10']['constraints']['collision']}",
        },
        {
            "claim": "the Kinova Gen3 does not reach the II-B TSLs",
            "holds": bool(not x["gen3"]["constraints"]["reachability"]),
            "ours": f"reach {x['gen3']['constraints']['reachability']} (worst position error "
            f"{x['gen3']['worst_position_error'] * 1000:.0f} mm)",
        },
        conventional_claim(x["I-A conventional 3-DoF"]),
    ]


def conventional_claim(conv: dict) -> dict:
    """The paper's claim on I-A's standard 3-DoF arm, judged on every composition (:func:`conventional_arms`)."""
    lightest = conv["lightest_feasible"]
    return {
        "claim": "a standard (conventional) 3-DoF arm reaches the I-A TSLs but collides",
        "holds": bool(conv["reach_all"] > 0 and conv["reach_and_collision_free"] == 0),
        "ours": f"{conv['reach_all']} of all {conv['compositions']} conventional 3-DoF compositions reach all TSLs, "
        f"{conv['reach_and_collision_free']} of them collision-free; {conv['feasible']} feasible"
        + (f" (the lightest {lightest}, torque sum {conv['lightest_feasible_torque_sum']:.3f})" if lightest else ""),
    }


def _dof_line(summary: dict) -> str:
    """The docs' DoF bullet, from the cases where our design's DoF is not the paper's."""
    shown = {r["case"]: f"{r['case']} ({r['dof']} against {r['paper']['dof']})" for r in summary["cases"]}
    more = [shown[r["case"]] for r in summary["cases"] if r["dof"] > r["paper"]["dof"]]
    fewer = [shown[r["case"]] for r in summary["cases"] if r["dof"] < r["paper"]["dof"]]
    text = (
        "- **DoF.** The GA minimises the torque sum (SPEC §5); it does not minimise DoF, so where a lighter arm "
        "with more modules exists, it wins"
    )
    text += f": here {', '.join(more)}" if more else " (here no case ends with more DoF than the paper's)"
    text += f"; fewer on {', '.join(fewer)}" if fewer else ""
    return (
        text + f". `moirs-gym design --prefer min-dof` returns the least DoF within {MIN_DOF_FACTOR:g} × the least "
        "torque."
    )


def _torque_line(summary: dict) -> str:
    """The docs' torque bullet: our torque sums and static maxima against the paper's figures."""
    sums = [r["torque_sum"] for r in summary["cases"] if r["torque_sum"] is not None]
    static = [r["max_torque_static"] for r in summary["cases"] if r["max_torque_static"] is not None]
    paper = [r["paper"]["torque_sum"] for r in summary["cases"] if r["paper"]["torque_sum"] is not None]
    along = [r["paper"]["max_torque"] for r in summary["cases"] if r["paper"]["max_torque"] is not None]
    return (
        f"- **Torques.** Our torque sums are {min(sums):.2g}–{max(sums):.2g} Nm against the paper's "
        f"{min(paper):.3g}–{max(paper):.3g}, and our largest static torque at a TSL "
        f"{min(static):.2g}–{max(static):.2g} Nm against the {min(along):g}–{max(along):g} Nm the paper reports "
        "along its paths: our inertials come from our part solids and the library's masses (assets/library.yaml), "
        "and the GA's designs keep their links short. The max |τ| on our paths is not comparable with the "
        "paper's: the time-optimal timing drives the path as fast as the actuators allow, up to 0.95 τ_nom by "
        "design (docs/verification.md), so it measures the timing, not the arm's load; the static torques at the "
        "TSLs are the comparable figure."
    )


def _conventional_line(conv: dict) -> str:
    """The docs' bullet on I-A's conventional 3-DoF arms, from every composition's evaluation."""
    text = (
        "- **Conventional 3-DoF arm in I-A.** The paper shows one standard arm, which collides. We evaluate "
        f"every conventional 3-DoF composition instead ({conv['compositions']}): "
    )
    if not conv["reach_all"]:
        return text + "none reaches all TSLs."
    text += f"{conv['reach_all']} reach all TSLs"
    if not conv["reach_and_collision_free"]:
        return text + ", and they all collide."
    text += f", {conv['reach_and_collision_free']} of them without collision"
    if not conv["feasible"]:
        return text + ", but none is feasible."
    shown = "`, `".join(conv["feasible_compositions"][:4]) + ("`, …" if conv["feasible"] > 4 else "`")
    return text + (
        f", and {conv['feasible']} are feasible (lightest first: `{shown}). So in our cell a standard 3-DoF arm "
        "can do I-A, against the paper's claim: the cell is our reconstruction, and the paper tried one arm, not all."
    )


def _short_run_text(summary: dict) -> str:
    """The docs' paragraph on a quicker run: what a smaller budget is good for, and one case alone."""
    text = (
        "A quicker run: `--budget N` (one value) sets the GA's budget per case; `python evaluate.py --paper "
        "--budget 4 --out DIR` runs every step in under a minute. That checks the pipeline, not the paper: at a "
        "small budget the GA's designs are mostly infeasible, so the table's rows and the verdict of II-B against "
        "III mean nothing (the UR10's, the Gen3's and the conventional arms' do not depend on the budget). This "
        f"section's numbers need the default budget ({PAPER_BUDGET}). There is no subset of the cases; one case "
        "at full budget is `moirs-gym design --task case-II-A --agent ga --surrogate none --seed "
        f"{summary['seed']} --budget {PAPER_BUDGET} --out DIR` (its design and paths are this section's for that case)."
    )
    if summary["budget"] < PAPER_BUDGET:  # docs written from a quick run say so where they are read
        text += f" **This section was written at budget {summary['budget']}: its GA results mean nothing.**"
    return text


def _fallback_text(summary: dict) -> str:
    """Where the GA's best design had no path: which it was, and how many designs were checked."""
    moved = [
        f"{r['case']} (the GA's best, `{r['ga_best']['composition']}` at {r['ga_best']['torque_sum']:.3f} Nm, had "
        f"none; {r['designs_checked']} designs checked)"
        for r in summary["cases"]
        if r.get("ga_best") and r["ga_best"]["composition"] != r["composition"]
    ]
    return f" Ours is not the GA's best design on {'; '.join(moved)}." if moved else ""


def paper_command(summary: dict) -> str:
    """The command that reproduces ``summary``, portable (relative, the defaults left out): for the docs."""
    options = [("--budget", summary["budget"], PAPER_BUDGET), ("--seeds", summary["seed"], 0)]
    options.append(("--jobs", summary["workers"], PAPER_WORKERS))
    extra = "".join(f" {flag} {value}" for flag, value, default in options if value != default)
    return f"python evaluate.py --paper{extra} --out results/paper"


def write_docs(summary: dict, out: Path, docs: Path | None = DOCS_DIR) -> Path:
    """Replace (or add) the section "## The paper reproduced" of ``docs/results.md``; copy the pictures.

    ``out`` is the reproduction's folder (the pictures' source); the text never names it.
    """

    def copy_image(src: Path, name: str) -> str:
        write_atomic(docs / "images" / name, src.read_bytes())
        return f"images/{name}"

    lines = [
        SECTION,
        "",
        f"`{paper_command(summary)}` (GA seed {summary['seed']}, budget {summary['budget']} "
        f"unique evaluations per case, {summary['workers']} workers; {summary['seconds']:.0f} s in all on 2 cores). "
        "As `moirs-gym design` does, the best GA design of each DoF is verified with RRT-Connect (OMPL) between "
        f"its TSL solutions, and where it has no path, that DoF's next-best designs (up to {DEFAULT_VERIFY_TOP}); "
        "ours is the least-torque verified design. Its torques are taken along the path timed "
        "time-optimally (toppra: inverse dynamics with velocities and accelerations). Our cells are our reading "
        "of the paper's (see `envs/README.md`), so the compositions differ; the behaviour is what is compared.",
        "",
        _short_run_text(summary),
        "",
        "| case | | composition | DoF | torque sum [Nm] | max \\|τ\\| at the TSLs, static [Nm] "
        "| max \\|τ\\| on path [Nm] | feasible | path found |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in summary["cases"]:
        p = r["paper"]
        pc = r["paper_composition_on_our_cell"]
        lines.append(
            f"| {r['case']} | paper | `{p['composition']}` | {p['dof']} | {_fmt(p['torque_sum'], 3)} | – | "
            f"{_fmt(p['max_torque'], 1)} | {p['feasible']} | {p['path']} |"
        )
        lines.append(
            f"| | ours | `{r['composition']}` | {r['dof']} | {_fmt(r['torque_sum'], 3)} | "
            f"{_fmt(r['max_torque_static'], 3)} | {_fmt(r['max_torque_path'], 3)}"
            f"{' (over τ_nom)' if (r['max_torque_ratio_path'] or 0) > 1 else ''} | "
            f"{'yes' if r['feasible'] else 'no'} | {'yes' if r['path_found'] else 'no'} |"
        )
        lines.append(
            f"| | paper's composition in our cell | | | {_fmt(pc['torque_sum'], 3)} | | | "
            f"{'yes' if pc['feasible'] else 'no: ' + ', '.join(k for k, v in pc['constraints'].items() if not v)} | |"
        )
    lines.append("")
    for label, key in (("our II-A design", "II-A neighbours"), ("the paper's", "II-A neighbours, paper composition")):
        n = summary["extra"][key]
        lines.append(
            f"- II-A neighbouring TSLs (the paper's TSLs 2–6), {label} `{n['composition']}`: feasible "
            f"{n['feasible']}, path found {n['path_found']}"
            + (f" ({n['path_reason']})" if n["path_reason"] else "")
            + "."
        )
    lines += [
        "",
        "### Where ours differs from the paper, and why",
        "",
        "- **Compositions.** Our cells are reconstructions (the paper gives no obstacle coordinates), and our "
        "module geometry is not the authors' exactly. The paper's compositions mostly do not fit our cells "
        "(row \"paper's composition in our cell\"), and the GA finds others. Only II-A's works in both.",
        _dof_line(summary),
        _torque_line(summary),
        "- **Paths.** A segment joins the evaluator's least-torque IK solutions. In the tight clutter two "
        "such solutions can lie in different free regions of the joint space. Then RRT-Connect finds no "
        "path within its budget of validity checks, even though other IK solutions could be joined "
        "(docs/verification.md); the next-best design of that DoF is checked then, as `moirs-gym design` "
        "does. Planning is budgeted in validity checks and seeded, and each case runs in a process of its own "
        "(OMPL takes one seed a process), so the same command gives the same paths, and a case's are those of "
        "`moirs-gym design --task case-… --agent ga --surrogate none` at the same seed and budget."
        + _fallback_text(summary),
        _conventional_line(summary["extra"]["I-A conventional 3-DoF"]),
        "",
        "### The paper's claims",
        "",
        "| claim | holds here | our numbers |",
        "|---|---|---|",
    ]
    for c in summary["claims"]:
        lines.append(f"| {c['claim']} | {'yes' if c['holds'] else 'NO'} | {c['ours']} |")
    lines += ["", "### Pictures", ""]
    for r in summary["cases"]:
        key = r["case"]
        slug = re.sub(r"[^A-Za-z0-9]+", "_", key)
        folder = out / key
        if (folder / "path.png").exists():
            lines.append(f"**{key}** `{r['composition']}`: tool path and torques along it")
            lines.append("")
            lines.append(f"![{key} path]({copy_image(folder / 'path.png', f'paper_{slug}_path.png')})")
            if (folder / "torques.png").exists():
                lines.append(f"![{key} torques]({copy_image(folder / 'torques.png', f'paper_{slug}_torques.png')})")
            lines.append("")
    for name in ("ur10", "gen3"):
        src = out / f"II-B-{name}" / "render.png"
        if src.exists():
            lines += [
                f"**{name} on II-B** (at its best IK solution of each TSL)",
                "",
                f"![{name}]({copy_image(src, f'paper_II_B_{name}.png')})",
                "",
            ]
    src = out / "I-A-conventional" / "render.png"
    if src.exists():
        conv = summary["extra"]["I-A conventional 3-DoF"]
        which = (
            f"`{conv['lightest_feasible']}` (the lightest feasible one)"
            if conv["lightest_feasible"]
            else f"`{conv['least_colliding']}` (the least colliding that reaches every TSL)"
        )
        lines += [
            f"**conventional 3-DoF arm on I-A** {which}",
            "",
            f"![conventional]({copy_image(src, 'paper_I_A_conventional.png')})",
            "",
        ]
    section = "\n".join(lines) + "\n"
    path = docs / "results.md"
    text = path.read_text() if path.exists() else "# Results\n\n"
    if SECTION in text:
        before, rest = text.split(SECTION, 1)
        nxt = re.search(r"^## ", rest, flags=re.M)
        after = rest[nxt.start() :] if nxt else ""
        text = before + section + ("\n" + after if after else "")
    else:
        text = text.rstrip("\n") + "\n\n" + section
    return write_atomic(path, text)


def main(args: argparse.Namespace) -> int:
    """``python evaluate.py --paper --out DIR [--budget N] [--seeds S] [--jobs W] [--overwrite] [--update-docs]``.

    ``args.budget`` is the GA budget per case, ``args.seeds`` the GA seed and ``args.jobs`` the evaluator
    processes, each one int: evaluate.py has checked them (one value each; defaults 4000, 0 and 2) and
    refused its agent-mode options before this runs. The outputs are staged into ``--out``
    (:mod:`moirs_gym.outdir`); ``--update-docs`` then rewrites the docs from them.
    """
    if args.out is None:
        raise InputError("--paper needs --out DIR")
    if args.update_docs and (DOCS_DIR is None or not (DOCS_DIR / "results.md").is_file()):
        where = "moirs-gym runs installed, not from a checkout" if DOCS_DIR is None else f"no {DOCS_DIR / 'results.md'}"
        raise InputError(f"--update-docs: {where}; it updates a source checkout's docs")
    with claim_output(args.out, TOOL, overwrite=args.overwrite) as claim:
        with claim.staged() as stage:
            summary = reproduce(stage, budget=args.budget, seed=args.seeds, workers=args.jobs)
        if args.update_docs:
            print(f"updated {write_docs(summary, claim.path)}")
    for c in summary["claims"]:
        print(f"{'holds' if c['holds'] else 'DOES NOT HOLD'}: {c['claim']} ({c['ours']})")
    print(f"done in {summary['seconds']:.0f} s; outputs in {claim.path}")  # absolute, as design's
    return 0
