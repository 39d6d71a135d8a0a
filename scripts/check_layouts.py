"""Quick solvability check of the case-study layouts in ``envs/``.

For every case file: are the TSLs clear of the obstacles, and how many random valid compositions
reach all its TSLs? The inverse kinematics here is a small batched damped-least-squares solver of
this script's own (position error, plus the tool z-axis error in ``axis`` mode, several random
restarts per TSL), built on :func:`moirs_gym.kinematics.forward`; it is a layout check, not the
evaluator. Besides plain reachability (obstacles ignored) it reports an *approximate* collision
check of the reaching solutions: every part primitive of the arm as an oriented box (cylinders by
their bounding box), every obstacle as an oriented box inflated by the safety margin, the floor,
no self-collision. A design counts as "reach+free" when every TSL has some IK solution that passes.

Usage: ``python scripts/check_layouts.py [--samples 3000] [--restarts 8] [--seed 0] [CASE ...]``, a CASE
being a file stem (``case_I_A``) or the name the table prints (``case-I-A``).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from moirs_gym import limits  # noqa: E402
from moirs_gym.design import Design, random_design  # noqa: E402
from moirs_gym.errors import InputError, run_main  # noqa: E402
from moirs_gym.kinematics import Chain, build_chain, forward, jacobian  # noqa: E402
from moirs_gym.paper import CASES as PAPER_CASES  # noqa: E402
from moirs_gym.task import Obstacle, Task, load_task  # noqa: E402

# Which random compositions to draw per case (DoF), and the composition the paper reports (moirs_gym.paper's).
_PAPER = {Path(c.file).stem: c.composition for c in PAPER_CASES}
_DOFS = {"case_I_A": (3,), "case_I_B": (5, 6), "case_II_A": (3,), "case_II_B": (5, 6), "case_III": (5, 6)}
CASES: dict[str, dict] = {stem: {"dof": dof, "paper": _PAPER[stem]} for stem, dof in _DOFS.items()}
ROT_WEIGHT = 0.3  # metres per radian of tool-axis error in the IK's error vector


# ----------------------------------------------------------------------------- geometry helpers
def _rpy(rpy_deg: tuple[float, float, float]) -> np.ndarray:
    from moirs_gym.kinematics import rpy_matrix

    return rpy_matrix(np.radians(rpy_deg))


def point_distance(p: np.ndarray, o: Obstacle) -> float:
    """Distance from a point to an obstacle's surface (0 inside)."""
    c = np.asarray(o.center)
    if o.type == "sphere":
        return max(float(np.linalg.norm(p - c)) - o.radius, 0.0)
    local = _rpy(o.rpy_deg).T @ (p - c)
    if o.type == "box":
        return float(np.linalg.norm(np.maximum(np.abs(local) - np.asarray(o.size) / 2, 0.0)))
    radial = max(float(np.hypot(local[0], local[1])) - o.radius, 0.0)
    axial = max(abs(float(local[2])) - o.length / 2, 0.0)
    return float(np.hypot(radial, axial))


def obstacle_boxes(task: Task) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Obstacles as oriented boxes (centres (M,3), axes (M,3,3) as columns, half sizes (M,3)), inflated by δ."""
    centres, axes, halves = [], [], []
    for o in task.obstacles:
        if o.type == "box":
            h = np.asarray(o.size) / 2
        elif o.type == "sphere":
            h = np.full(3, o.radius)
        else:
            h = np.array([o.radius, o.radius, o.length / 2])
        centres.append(o.center)
        axes.append(np.eye(3) if o.type == "sphere" else _rpy(o.rpy_deg))
        halves.append(h + task.safety_margin)
    return np.array(centres).reshape(-1, 3), np.array(axes).reshape(-1, 3, 3), np.array(halves).reshape(-1, 3)


def obb_overlap(
    ca: np.ndarray, ra: np.ndarray, ha: np.ndarray, cb: np.ndarray, rb: np.ndarray, hb: np.ndarray
) -> np.ndarray:
    """Separating-axis test, every box of set A (K) against every box of set B (M): (K, M) bool."""
    t = cb[None, :, :] - ca[:, None, :]  # (K, M, 3)
    a_ax = np.swapaxes(ra, -1, -2)[:, None, :, :]  # (K, 1, 3, 3) rows = axes
    b_ax = np.swapaxes(rb, -1, -2)[None, :, :, :]  # (1, M, 3, 3)
    a_ax, b_ax = np.broadcast_arrays(a_ax, b_ax)
    cross = np.cross(a_ax[:, :, :, None, :], b_ax[:, :, None, :, :]).reshape(*a_ax.shape[:2], 9, 3)
    axes = np.concatenate([a_ax, b_ax, cross], axis=2)  # (K, M, 15, 3)
    norm = np.linalg.norm(axes, axis=-1, keepdims=True)
    valid = norm[..., 0] > 1e-9
    axes = axes / np.where(norm > 1e-9, norm, 1.0)
    proj_a = np.abs(np.einsum("kmlx,kmix->kmli", axes, a_ax)) @ ha[:, None, :, None]
    proj_b = np.abs(np.einsum("kmlx,kmix->kmli", axes, b_ax)) @ hb[None, :, :, None]
    dist = np.abs(np.einsum("kmlx,kmx->kml", axes, t))
    separated = valid & (dist > proj_a[..., 0] + proj_b[..., 0])
    return ~separated.any(axis=-1)


def arm_boxes(design: Design, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The arm's part primitives at one configuration as oriented boxes, and whether each may touch the floor."""
    chain = build_chain(design)
    frames = forward(chain, q)
    centres, axes, halves, floor_ok = [], [], [], []
    for part in chain.parts:
        t = frames.part_frame(part)
        for prim in part.primitives:
            centres.append(t[:3, :3] @ np.asarray(prim.origin) + t[:3, 3])
            axes.append(t[:3, :3])
            if prim.kind == "box":
                halves.append(np.asarray(prim.size) / 2)
            else:
                halves.append(np.array([prim.radius, prim.radius, prim.length / 2]))
            floor_ok.append(part.module == 0 and part.frame != "flange")
    return np.array(centres), np.array(axes), np.array(halves), np.array(floor_ok)


def collision_free(
    design: Design, q: np.ndarray, task: Task, obstacles: tuple[np.ndarray, np.ndarray, np.ndarray]
) -> bool:
    """Approximate: no arm primitive within δ of an obstacle or (but the first module's) of the floor."""
    ca, ra, ha, floor_ok = arm_boxes(design, q)
    if task.floor:
        lowest = ca[:, 2] - np.einsum("kj,kj->k", np.abs(ra[:, 2, :]), ha)
        if np.any((lowest < task.safety_margin) & ~floor_ok):
            return False
    if len(obstacles[0]) == 0:
        return True
    return not obb_overlap(ca, ra, ha, *obstacles).any()


# ----------------------------------------------------------------------------- batched IK
def stacked_chain(designs: list[Design]) -> Chain:
    """One chain whose fixed transforms carry a design axis: forward() then runs all designs at once."""
    chains = [build_chain(d) for d in designs]
    jf = np.stack([c.joint_fixed for c in chains], axis=1)[:, :, None]  # (n, D, 1, 4, 4)
    lf = np.stack([c.link_fixed for c in chains], axis=1)[:, :, None]
    return dataclasses.replace(chains[0], name="stack", design=None, joint_fixed=jf, link_fixed=lf)


def solve_ik(
    designs: list[Design], task: Task, restarts: int, rng: np.random.Generator, iterations: int = 120
) -> tuple[np.ndarray, np.ndarray]:
    """IK of every design (same DoF) at every TSL from ``restarts`` random seeds.

    Returns ``ok`` (D, T, R) bool and the joint angles ``q`` (D, T, R, n).
    """
    n, d_count, t_count = designs[0].dof, len(designs), len(task.tsls)
    chain = stacked_chain(designs)
    pt = np.repeat(np.array([t.position for t in task.tsls]), restarts, axis=0)  # (T*R, 3)
    zt = np.repeat(np.array([t.rotation()[:, 2] for t in task.tsls]), restarts, axis=0)
    oriented = np.repeat(np.array([t.mode != "position" for t in task.tsls]), restarts)
    q = rng.uniform(-np.pi, np.pi, (d_count, t_count * restarts, n))
    lam2 = 0.03**2
    for it in range(iterations):
        if it == iterations // 2:  # re-seed the restarts that are still far off
            far = np.linalg.norm(pt - forward(chain, q).tool[..., :3, 3], axis=-1) > 0.05
            q = np.where(far[..., None], rng.uniform(-np.pi, np.pi, q.shape), q)
        fr = forward(chain, q)
        p, z = fr.tool[..., :3, 3], fr.tool[..., :3, 2]
        jac = jacobian(fr)
        e_p = pt - p
        e_r = np.cross(z, zt) * oriented[:, None]
        # Only the tool axis matters: drop the angular velocity about the tool z axis.
        proj = np.eye(3) - z[..., :, None] * z[..., None, :]
        j_r = (proj @ jac[..., 3:, :]) * oriented[:, None, None] * ROT_WEIGHT
        jj = np.concatenate([jac[..., :3, :], j_r], axis=-2)
        e = np.concatenate([e_p, e_r * ROT_WEIGHT], axis=-1)
        a = jj @ np.swapaxes(jj, -1, -2) + lam2 * np.eye(6)
        dq = (np.swapaxes(jj, -1, -2) @ np.linalg.solve(a, e[..., None]))[..., 0]
        step = np.linalg.norm(dq, axis=-1, keepdims=True)
        dq = dq * np.minimum(1.0, 0.4 / np.maximum(step, 1e-12))
        q = (q + dq + np.pi) % (2 * np.pi) - np.pi
    fr = forward(chain, q)
    pos_err = np.linalg.norm(pt - fr.tool[..., :3, 3], axis=-1)
    cos = np.clip(np.einsum("...i,...i->...", fr.tool[..., :3, 2], zt), -1.0, 1.0)
    ang_err = np.where(oriented, np.degrees(np.arccos(cos)), 0.0)
    ok = (pos_err <= task.tolerance_position) & (ang_err <= task.tolerance_angle_deg)
    return ok.reshape(d_count, t_count, restarts), q.reshape(d_count, t_count, restarts, n)


def check_designs(
    designs: list[Design], task: Task, restarts: int, rng: np.random.Generator, chunk: int = 400
) -> tuple[np.ndarray, np.ndarray]:
    """(reach, reach_free) bool arrays over designs: all TSLs reached, and reached collision-free (approx.)."""
    obstacles = obstacle_boxes(task)
    reach = np.zeros(len(designs), bool)
    free = np.zeros(len(designs), bool)
    by_dof: dict[int, list[int]] = {}
    for i, d in enumerate(designs):
        by_dof.setdefault(d.dof, []).append(i)
    for idx in by_dof.values():
        for s in range(0, len(idx), chunk):
            part = idx[s : s + chunk]
            ok, q = solve_ik([designs[i] for i in part], task, restarts, rng)
            for k, i in enumerate(part):
                reach[i] = bool(ok[k].any(axis=-1).all())
                if reach[i]:
                    free[i] = all(
                        any(collision_free(designs[i], q[k, t, r], task, obstacles) for r in np.flatnonzero(ok[k, t]))
                        for t in range(len(task.tsls))
                    )
    return reach, free


def tsl_clearance(task: Task) -> float:
    """The smallest distance from any TSL (main or extra.verify_tsls) to any obstacle."""
    points = [np.asarray(t.position) for t in task.tsls]
    points += [np.asarray(t["position"]) for t in task.extra.get("verify_tsls", [])]
    if not task.obstacles:
        return float("inf")
    return min(point_distance(p, o) for p in points for o in task.obstacles)


def verify_task(task: Task) -> Task | None:
    """The task with its ``extra.verify_tsls`` as the TSLs (same cell), or None when it has none."""
    from moirs_gym.task import task_from_dict

    extra = task.extra.get("verify_tsls")
    if not extra:
        return None
    d = task.to_dict()
    d["tsls"], d["name"] = list(extra), task.name + "-verify"
    d.pop("extra", None)
    return task_from_dict(d)


def case_stem(name: str) -> str:
    """The envs/ file stem of a case given by stem (``case_I_A``) or by the name the table prints (``case-I-A``)."""
    stem = name.replace("-", "_")
    if stem not in CASES:
        raise InputError(f"unknown case {limits.shown(name)}; expected one of {', '.join(CASES)} (or with - for _)")
    return stem


def main(argv: list[str] | None = None) -> int:
    """Run the layout check on the cases named (all by default); exit 1 when a case looks unsolvable."""
    ap = argparse.ArgumentParser(prog="check_layouts.py", description=__doc__.splitlines()[0])
    ap.add_argument("cases", nargs="*", default=list(CASES), help="case file stems under envs/, or the case names")
    ap.add_argument("--samples", type=limits.int_range(1, 100_000), default=3000, help="random compositions per case")
    ap.add_argument("--restarts", type=limits.int_range(1, 1000), default=8, help="IK seeds per TSL")
    ap.add_argument("--seed", type=limits.seed, default=0)
    args = ap.parse_args(argv)
    return run_main("check_layouts.py", lambda: run(case_stems(args.cases), args))


def case_stems(names: list[str]) -> list[str]:
    """The stems of the cases named, each once: case-I-A and case_I_A ran and printed the case twice."""
    stems = [case_stem(n) for n in names]
    twice = next((n for n, s in zip(names, stems, strict=True) if stems.count(s) > 1), None)
    if twice is not None:
        given = " and ".join(n for n in names if case_stem(n) == case_stem(twice))
        raise InputError(f"case {limits.shown(twice)} is given twice (as {given})")
    return stems


def run(stems: list[str], args: argparse.Namespace) -> int:
    """Check each case and print the table; 1 when a TSL is within 5 cm of an obstacle or no design is reach+free."""
    rows, bad = [], 0
    for stem in stems:
        t0 = time.perf_counter()
        task = load_task(ROOT / "envs" / f"{stem}.yaml")
        spec, rng = CASES[stem], np.random.default_rng(args.seed)
        designs = [
            random_design(rng, dof=int(rng.choice(spec["dof"])), conventional_only=task.conventional_only)
            for _ in range(args.samples)
        ]
        reach, free = check_designs(designs, task, args.restarts, rng)
        paper = Design.parse(spec["paper"])
        p_reach, p_free = check_designs([paper], task, 4 * args.restarts, rng)
        clearance = tsl_clearance(task)
        vt = verify_task(task)
        verify = "n/a"
        if vt is not None:  # of the designs that pass, how many pass the verification TSLs too; the paper's
            both = list(np.flatnonzero(free))
            _, v_free = check_designs([designs[i] for i in both] + [paper], vt, 4 * args.restarts, rng)
            verify = f"{int(np.sum(v_free[:-1]))}/{len(both)}, paper: {'free' if v_free[-1] else 'no'}"
        example = next((designs[i].format() for i in np.flatnonzero(free)), "-")
        rows.append(
            (
                task.name,
                len(task.tsls),
                len(task.obstacles),
                f"{clearance:.3f}",
                "/".join(map(str, spec["dof"])),
                f"{reach.sum()}/{len(designs)} ({100 * reach.mean():.2f}%)",
                f"{free.sum()} ({100 * free.mean():.2f}%)",
                verify,
                f"{spec['paper']}: {'reach' if p_reach[0] else 'no'}{'+free' if p_free[0] else ''}",
                example,
                f"{time.perf_counter() - t0:.0f}s",
            )
        )
        bad += clearance < 0.05 or free.sum() == 0
    header = (
        "case", "TSLs", "obst", "min clear", "DoF", "reach (no obst)", "reach+free",
        "verify TSLs", "paper composition", "example reach+free", "time",
    )  # fmt: skip
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    for r in [header, tuple("-" * w for w in widths), *rows]:
        print("| " + " | ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)) + " |")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
