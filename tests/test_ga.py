"""GA and random search: repair keeps designs valid, budgets hold, seeds reproduce with 1 and 2 workers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from moirs_gym.agents.common import PENALTY_BASE, Archive, fitness
from moirs_gym.agents.ga import GA, chromosome_length, encode, neighbours, repair, run_ga
from moirs_gym.agents.random_search import run_random
from moirs_gym.design import Design, random_design
from moirs_gym.evaluator import evaluate
from moirs_gym.library import load_library
from moirs_gym.task import load_task

ENVS = Path(__file__).resolve().parents[1] / "envs"


@pytest.fixture(scope="module")
def task_ii_a():
    return load_task(ENVS / "case_II_A.yaml")


@pytest.fixture(scope="module")
def task_iii():
    return load_task(ENVS / "case_III.yaml")


def _wild_chromosomes(rng: np.random.Generator, count: int) -> np.ndarray:
    """Integer vectors well outside every code's range, so every repair rule gets exercised."""
    return rng.integers(-5, 15, size=(count, chromosome_length()))


@pytest.mark.parametrize("conventional", [False, True])
def test_repair_makes_any_chromosome_a_valid_design(conventional):
    rng = np.random.default_rng(1)
    dofs, variants_seen = set(), set()
    for x in _wild_chromosomes(rng, 3000):
        fixed, design = repair(x, conventional)
        assert design.is_valid(conventional)
        # Idempotent: a repaired chromosome is already valid and maps to the same design.
        again, same = repair(fixed, conventional)
        assert same == design and np.array_equal(again, fixed)
        if conventional:
            assert all(g.twist == 0 for g in design.genes)
        dofs.add(design.dof)
        variants_seen.add("".join(g.variant for g in design.genes))
    assert dofs == {2, 3, 4, 5, 6}
    assert len(variants_seen) > 10


def test_repair_rules_on_examples():
    lib = load_library()
    twists = list(lib.twist_angles_deg)
    # Six L modules, unit 3 without a link code, twist index past the end.
    x = [6] + [1, 3, 99, 0] * 6
    _, d = repair(x)
    assert [g.variant for g in d.genes] == ["H", "H", "H", "L", "L", "L"]
    assert all(g.link == "S1" and g.twist == twists[-1] for g in d.genes)
    # Four H modules: H count capped so that the last module is L; link codes dropped on units 1/2.
    x = [4] + [0, 1, 0, 3] * 4 + [0, 0, 0, 0] * 2
    _, d = repair(x)
    assert d.format() == "H1(-45)-H1(-45)-H1(-45)-L1(-45)"
    # Three H modules are allowed at 3 DoF (no last-L rule), DoF is clipped into 2..6.
    _, d = repair([3] + [0, 2, twists.index(0), 0] * 6)
    assert d.format() == "H2-H2-H2"
    assert repair([9] + [0, 1, 3, 1] * 6)[1].dof == 6
    assert repair([-1] + [0, 1, 3, 1] * 6)[1].dof == 2
    with pytest.raises(ValueError):
        repair([3, 0, 1])


def test_encode_round_trips_every_random_design():
    rng = np.random.default_rng(2)
    for _ in range(500):
        d = random_design(rng)
        assert repair(encode(d, rng))[1] == d


def test_neighbours_are_valid_and_one_change_away(task_iii, task_ii_a):
    for task, text in ((task_ii_a, "H1-H2(45)-L3(45,S1)"), (task_iii, "H1-H2-H4(S1)-L4(S1)-L1")):
        design = Design.parse(text)
        ns = neighbours(design, task.conventional_only)
        assert len(ns) == len(set(ns)) > 10 and design not in ns
        for n in ns:
            assert n.is_valid(task.conventional_only)
            assert abs(n.dof - design.dof) <= 1


def test_neighbours_hold_every_repaired_single_code_change():
    """neighbours builds a unit, twist or link change without repair; it must be what repair gives."""
    from moirs_gym.agents.ga import SLOT, _express, _repair_tables

    lib = load_library()
    rng = np.random.default_rng(4)
    for k in range(60):
        conventional = k % 3 == 0
        design = random_design(rng, conventional_only=conventional)
        base = _express(design, _repair_tables(lib).latent.copy(), lib)
        expected = set()
        for i in range(design.dof):
            s = 1 + SLOT * i
            changes = [(s + 1, u) for u in lib.units] + [(s, 1 - base[s])]
            changes += [] if conventional else [(s + 2, base[s + 2] + step) for step in (-2, -1, 1, 2)]
            if lib.units[base[s + 1]].has_link:
                changes += [(s + 3, link) for link in range(1, len(lib.links) + 1)]
            for index, value in changes:
                if 0 <= value < len(lib.twist_angles_deg) or index != s + 2:
                    x = base.copy()
                    x[index] = value
                    expected.add(repair(x, conventional)[1])
        ns = neighbours(design, conventional)
        same_dof = {n for n in ns if n.dof == design.dof}
        assert same_dof == expected - {design}
        ns.clear()  # the list is the caller's: the cached neighbourhood stays
        assert {n for n in neighbours(design, conventional) if n.dof == design.dof} == same_dof


def test_wide_neighbours_add_insertions_and_swaps():
    design = Design.parse("H1-H2(45)-L3(45,S1)")
    narrow, wide = neighbours(design), neighbours(design, wide=True)
    assert set(narrow) < set(wide) and design not in wide and len(wide) == len(set(wide))
    assert all(n.is_valid() and abs(n.dof - design.dof) <= 1 for n in wide)

    def parts(genes):  # what an insertion or a swap keeps (repair may move the H/L split)
        return [(g.unit, g.twist, g.link) for g in genes]

    # A module inserted in front (the plain neighbourhood only appends one) and the first two swapped.
    assert any(n.dof == 4 and parts(n.genes[1:]) == parts(design.genes) for n in set(wide) - set(narrow))
    swapped = [design.genes[1], design.genes[0], design.genes[2]]
    assert any(n.dof == 3 and parts(n.genes) == parts(swapped) for n in wide)


def test_migration_moves_each_islands_best_to_the_next(task_ii_a):
    designs = [Design.parse(t) for t in ("H1-H2(45)-L3(45,S1)", "H1-L1", "H1-H2-L1", "H1-H2(45)-L3(30,S1)")]
    evals = [evaluate(d, task_ii_a) for d in designs]
    rng = np.random.default_rng(0)
    xs = [encode(d, rng) for d in designs]
    groups = [(xs[:2], designs[:2], evals[:2]), (xs[2:], designs[2:], evals[2:])]
    moved = GA._migrate(groups)
    for k in (0, 1):
        src = groups[k - 1]
        best = min(range(2), key=lambda i, src=src: fitness(src[2][i]))
        worst = max(range(2), key=lambda i, k=k: fitness(groups[k][2][i]))
        assert moved[k][1][worst] == src[1][best] and moved[k][2][worst] is src[2][best]
        assert moved[k][1][1 - worst] == groups[k][1][1 - worst]  # the rest stays


def test_reliability_options_keep_the_contract(task_ii_a):
    """Islands, a first-improvement climb over the wide neighbourhood and kicks: valid designs, the whole
    budget, the same run with 1 and 2 workers."""
    options = {"islands": 2, "migration": 2, "climb": "first", "wide": True, "kick": 2, "local_fraction": 0.3}
    runs = [run_ga(task_ii_a, budget=120, seed=1, workers=w, population=10, **options) for w in (1, 2)]
    assert runs[0].design == runs[1].design and runs[0].evaluations == 120
    assert _strip_seconds(runs[0].history) == _strip_seconds(runs[1].history)
    assert {r["phase"] for r in runs[0].history} >= {"ga", "local"}
    assert runs[0].design.is_valid(task_ii_a.conventional_only)
    with Archive(task_ii_a, budget=10) as archive:
        for bad in ({"islands": 6}, {"climb": "steepest"}, {"kick": -1}, {"migration": -1}):
            with pytest.raises(ValueError):
                GA(task_ii_a, archive, np.random.default_rng(0), population=10, **bad)


def test_fitness_is_graded_and_infeasible_always_worse(task_ii_a):
    lib = load_library()
    bound = sum(v.torque_nominal * v.max_count for v in lib.variants.values())
    assert bound < PENALTY_BASE
    feasible = evaluate("H1-H2(45)-L3(45,S1)", task_ii_a)  # the paper's II-A design reaches in our cell
    assert feasible.feasible and fitness(feasible) == pytest.approx(feasible.objective)
    tiny = evaluate("H1-L1", task_ii_a)  # a 2-DoF roll-roll arm reaches nothing
    assert not tiny.feasible and tiny.reached == 0
    assert fitness(tiny) > PENALTY_BASE + 10 * len(task_ii_a.tsls) - 1e-9
    rng = np.random.default_rng(3)
    infeasible = [e for e in (evaluate(random_design(rng), task_ii_a) for _ in range(40)) if not e.feasible]
    assert all(fitness(e) > PENALTY_BASE for e in infeasible)
    # More unreached TSLs never score better than fewer.
    by_reach = sorted(infeasible, key=lambda e: e.reached)
    for a, b in zip(by_reach, by_reach[1:], strict=False):
        if a.reached < b.reached:
            assert fitness(a) > PENALTY_BASE + 10 * (len(a.tsls) - a.reached) - 1e-9


def test_tiny_ga_run_evaluates_only_valid_designs_within_budget(task_iii):
    with Archive(task_iii, budget=45) as archive:
        ga = GA(task_iii, archive, np.random.default_rng(5), population=10)
        ga.run()
        assert archive.used <= 45
        assert len(archive.order) == len(set(archive.order)) == archive.used
        for d in archive.order:
            assert d.is_valid(conventional_only=True)  # case III: every twist 0
        gens = [r["generation"] for r in ga.history]
        assert gens == sorted(gens) and len(gens) >= 3
        assert ga.history[-1]["evaluations"] == archive.used


def test_dof_passes_search_each_dof_below_the_best(task_ii_a):
    """After the GA phase, each of up to 2 DoFs below the best design's gets a GA of its own DoF only."""
    with Archive(task_ii_a, budget=600) as archive:
        ga = GA(task_ii_a, archive, np.random.default_rng(0), population=20)
        ga.run()
        rows = ga.history
        assert archive.used == 600
    passes = [r["phase"] for r in rows if r["phase"].startswith("dof ")]
    assert passes, "no DoF pass ran"
    dofs = [int(p.split()[1]) for p in dict.fromkeys(passes)]
    assert dofs == sorted(dofs, reverse=True) and len(dofs) <= 2  # most DoF first
    # Every design first evaluated in a pass has that pass's DoF (the passes fix the DoF).
    for before, row in zip(rows, rows[1:], strict=False):
        if row["phase"].startswith("dof "):
            n = int(row["phase"].split()[1])
            assert {d.dof for d in archive.order[before["evaluations"] : row["evaluations"]]} <= {n}
    # The GA phase leaves the passes their share (10 % of the budget) and the hill climb its own (5 %).
    first = next(i for i, r in enumerate(rows) if r["phase"] != "ga")
    assert 600 - rows[first - 1]["evaluations"] >= (0.1 + 0.05) * 600 - 20
    # Without passes, the GA is the paper's: a GA phase, then the hill climb.
    plain = run_ga(task_ii_a, budget=300, seed=0, population=20, dof_pass=0, local_fraction=0.1)
    assert {r["phase"] for r in plain.history} == {"ga", "local"}


def _strip_seconds(history):
    return [{k: v for k, v in row.items() if k != "seconds"} for row in history]


def test_same_seed_same_run_with_one_and_two_workers(task_ii_a):
    runs = [run_ga(task_ii_a, budget=50, seed=3, workers=w, population=10) for w in (1, 2, 1)]
    assert runs[0].design == runs[1].design == runs[2].design
    assert _strip_seconds(runs[0].history) == _strip_seconds(runs[1].history) == _strip_seconds(runs[2].history)
    assert runs[0].evaluations == runs[1].evaluations <= 50
    other = run_ga(task_ii_a, budget=50, seed=4, workers=1, population=10)
    assert _strip_seconds(other.history) != _strip_seconds(runs[0].history)


def test_random_search_budget_validity_and_seed(task_iii):
    a = run_random(task_iii, budget=30, seed=1, population=8)
    b = run_random(task_iii, budget=30, seed=1, population=8)
    assert a.evaluations == 30 and a.design == b.design
    assert _strip_seconds(a.history) == _strip_seconds(b.history)
    assert [r["evaluations"] for r in a.history] == [8, 16, 24, 30]
    assert a.design.is_valid(conventional_only=True)
    assert a.agent == "random" and a.budget == 30


def test_budget_must_be_positive(task_ii_a):
    with pytest.raises(ValueError):
        run_ga(task_ii_a, budget=0)


@pytest.mark.slow
def test_ga_beats_random_search_on_case_i_a():
    task = load_task(ENVS / "case_I_A.yaml")
    ga = run_ga(task, budget=1500, seed=0, workers=2)
    rnd = run_random(task, budget=1500, seed=0, workers=2)
    assert ga.feasible
    assert fitness(ga.evaluation) < fitness(rnd.evaluation)
