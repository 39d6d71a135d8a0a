"""The genetic algorithm of the paper (its design method), as the baseline every designer must beat.

Chromosome: the paper's design vector as integers, ``[n, (v, u, a, l) x 6]``: DoF n, then six gene
slots of variant code v (0 = H, 1 = L), unit u (1..4), twist index a (into the library's twist
angles) and link code l (1..4 = S1, S2, C1, C2). Slots past n are inactive but kept, and so is the
link code of a unit that carries no link: they are latent material that a DoF or unit mutation
expresses again (the paper's variable-length vector, kept at a fixed length so crossover lines up).

Assembly rules are enforced by **repair**, not by penalties. The paper allows "valid assemblies
only ... otherwise penalties"; with penalties most offspring of a variable-DoF vector break a rule
(first module H, H before L, at most 3 of each, last L above 3 DoF, links on units 3/4 only) and
each of them would spend an evaluation to learn nothing. Repair maps every chromosome to the
nearest valid design (see :func:`repair`) and writes it back (Lamarckian), so every evaluation in
the budget is spent on a buildable arm. Penalties are kept for what only the evaluator can tell:
reach, collision and torque (:func:`moirs_gym.agents.common.fitness`).

Operators: tournament selection, uniform (or one-point) crossover over gene slots, per-slot
mutation (unit, twist by 1-2 slots, link, variant) and DoF +-1, elitism, children that repeat an
evaluated design are mutated again (duplicates cost no budget but waste a population slot), and a
final best-improvement hill climb of the best design over its single-gene neighbours with a
reserved share of the budget.

A screen (``screen``, e.g. :meth:`moirs_gym.agents.surrogate.Surrogate.screen`) breeds
``screen_factor`` children per slot and keeps the one it scores highest, so only that one is
evaluated; breeding costs no evaluations. The final climb then tries neighbours in the screen's
order, first improvement (as ``climb="first"``), and gets ``SCREENED_LOCAL_FRACTION`` of the budget
unless ``local_fraction`` is given. ``screen_share`` below 1 lets the screen pick only that share of
the children (each slot drawn at random), the others bred as without it: ``moirs-gym design --agent
ga`` screens half by default (``moirs_gym.design_run.DESIGN_SCREEN_SHARE``): in 125 measured runs it
always found a feasible arm, where the full screen missed in 2, and it did better on the case studies
(docs/results.md, "A screen by default"). Without a screen the GA is unchanged, seed for seed.
:func:`run_ga` takes the surrogate itself (``surrogate``: a file or a loaded one).

DoF passes (the front of DoF against objective): the objective has no DoF term, and the GA phase
spends its budget where the least objective is, often at 5-6 DoF, leaving fewer DoF with poor
designs or none feasible. After it, each of up to ``dof_pass`` DoFs below the best design's (most
DoF first) gets a small GA of its own with the DoF fixed, seeded with the run's best designs of
that DoF and those one module shorter than its best designs of one DoF more, on an equal share of
``dof_fraction`` of the budget; a DoF whose pass finds no feasible design ends the descent. The
hill climb then also restarts from each DoF's best design (over neighbours of that DoF or one
less). ``dof_pass=0, local_fraction=0.1`` is the GA without them (the earlier default, seed for seed).

Options for a more reliable single run, measured and not the default (docs/results.md, "How near one
run lands"): ``islands`` (the population split into sub-populations that breed apart, ``migration``
generations between ring migrations), ``climb="first"`` (a first-improvement climb over neighbours in
random order, ``CHUNK`` at a time), ``wide`` (neighbours also with a module inserted anywhere or two
neighbouring modules swapped) and ``kick`` (iterated local search: once the restarts are spent, climbs
start ``kick`` random neighbour moves away from the best design).

Everything is drawn from one ``numpy`` generator seeded by ``seed``, and batches are evaluated in
a fixed order, so a seed gives the same run with any number of workers.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from moirs_gym.agents.common import Archive, DesignResult, Progress, fitness, history_row, result_from, run_inputs
from moirs_gym.design import Design, Gene, random_design
from moirs_gym.errors import InputError
from moirs_gym.evaluator import Evaluation, Settings
from moirs_gym.library import Library, LibraryError, load_library
from moirs_gym.limits import check_count
from moirs_gym.task import Task

if TYPE_CHECKING:
    from moirs_gym.agents.surrogate import Surrogate

SLOT = 4  # v, u, a, l
CHUNK = 8  # a first-improvement climb's batch of neighbours (fixed: a run is the same with any workers)
LOCAL_FRACTION = 0.05  # the budget's share kept for the final climb
# ... with a screen, which orders the climb's neighbours: 0.2 beat 0.05 and 0.4 on validation (docs/ppo.md).
SCREENED_LOCAL_FRACTION = 0.2


def chromosome_length(library: Library | None = None) -> int:
    """Integers in a chromosome: the DoF, then one slot of (v, u, a, l) per module the library allows."""
    return 1 + SLOT * (library or load_library()).rules.dof_max


def _variant_split(n: int, lib: Library) -> tuple[int, int]:
    """The allowed range of the number of first-variant (H) modules in an n-module arm."""
    rules = lib.rules
    first, last = rules.order[0], rules.order[-1]
    lo = max(1, n - lib.variants[last].max_count)
    hi = min(lib.variants[first].max_count, n - 1 if n > rules.last_variant_above_dof else n)
    return lo, hi


@dataclass(frozen=True)
class _RepairTables:
    """What :func:`repair` and :func:`neighbours` look up per library: code ranges, latent codes, and the
    genes and verdicts seen before."""

    low: np.ndarray
    high: np.ndarray
    zero_twist: int
    latent: np.ndarray  # what encode draws from default_rng(0), the neighbourhoods' latent parts
    genes: dict[tuple[int, int, int, int], Gene]
    valid_splits: set[tuple[int, int, bool]]
    # (design, conventional_only, wide) -> its neighbourhood: a surrogate's beam search and its
    # spread-out picks ask again about the designs they kept, the GA's climb about its current one.
    neighbourhoods: dict[tuple[Design, bool, bool], tuple[Design, ...]]


# Neighbourhoods kept per library before starting afresh: ~8 KiB each (~50 designs), so ~16 MiB; a
# screened best-of-K asks about ~100 designs a task, a GA's climb about a few hundred a run.
NEIGHBOURHOOD_CACHE = 1 << 11


_TABLES: dict[int, tuple[Library, _RepairTables]] = {}


def _repair_tables(lib: Library) -> _RepairTables:
    entry = _TABLES.get(id(lib))
    if entry is None or entry[0] is not lib:
        rules, units, twists = lib.rules, sorted(lib.units), list(lib.twist_angles_deg)
        if len(rules.order) != 2 or rules.first_variant != rules.order[0] or rules.last_variant != rules.order[-1]:
            order = list(rules.order)
            raise LibraryError(f"rules.order {order}: the GA's encoding takes two variants, first then last")
        # The bounds of n, then of each slot's codes; link 0 ("no link") becomes S1, dropped if unused.
        low = np.array([rules.dof_min, *(0, units[0], 0, 1) * rules.dof_max])
        high = np.array([rules.dof_max, *(1, units[-1], len(twists) - 1, len(lib.links)) * rules.dof_max])
        latent = _latent(np.random.default_rng(0), lib)
        latent.flags.writeable = False  # shared: neighbours copy it
        entry = lib, _RepairTables(low, high, twists.index(0), latent, {}, set(), {})
        _TABLES[id(lib)] = entry
    return entry[1]


def repair(
    x: Sequence[int], conventional_only: bool = False, library: Library | None = None
) -> tuple[np.ndarray, Design]:
    """Map any integer chromosome to a valid design; return the repaired chromosome and the design.

    Steps: n is clipped to the DoF range; out-of-range codes are clipped; the active variants are
    sorted H before L (never H after L), and the number of H modules is clipped so that the first
    module is H, neither variant exceeds its max count and, above 3 DoF, the last module is L; a
    unit that carries a link gets its link code (0 becomes S1), one that carries none drops it
    (the code stays latent); conventional-only tasks get every twist 0.
    """
    lib = library or load_library()
    t = _repair_tables(lib)
    x = np.asarray(x, dtype=np.int64)
    if x.shape != (chromosome_length(lib),):
        raise ValueError(f"a chromosome has {chromosome_length(lib)} integers, got shape {x.shape}")
    # Past the clip, plain Python: on 25 integers numpy's per-call dispatch costs more than the work
    # (a hot path: a screened GA run repairs ~12,000 chromosomes, a screened best-of-16 its whole beam).
    n, *slots = np.minimum(np.maximum(x, t.low), t.high).tolist()
    design = _repaired(n, slots, conventional_only, lib, t)
    return np.array([n, *slots], dtype=np.int64), design


def _repaired(n: int, slots: list[int], conventional_only: bool, lib: Library, t: _RepairTables) -> Design:
    """:func:`repair` past the clip, on codes in range: the design; ``slots`` repaired in place."""
    rules = lib.rules
    lo, hi = _variant_split(n, lib)
    n_first = min(max(sum(slots[SLOT * i] == 0 for i in range(n)), lo), hi)
    for i in range(n):
        slots[SLOT * i] = int(i >= n_first)
    if conventional_only:
        slots[2::SLOT] = [t.zero_twist] * rules.dof_max
    genes, unknown = [], False
    for i in range(n):
        key = tuple(slots[SLOT * i : SLOT * i + SLOT])
        gene = t.genes.get(key)
        if gene is None:
            gene = _coded_gene(key, t, lib)
            unknown = unknown or gene.unit not in lib.units  # a code between two units' codes: validate says so
        genes.append(gene)
    design = Design.of_genes(tuple(genes))
    # A gene of known codes is valid on its own, so validity turns on the DoF and the H count only.
    split = (n, n_first, conventional_only)
    if unknown or split not in t.valid_splits:
        design.validate(conventional_only, lib)
        t.valid_splits.add(split)
    return design


def _coded_gene(key: tuple[int, int, int, int], t: _RepairTables, lib: Library) -> Gene:
    """The gene of a slot's codes (variant, unit, twist, link), in range, not in ``t.genes`` yet; added
    there unless its unit is none."""
    v, u, a, lk = key
    unit = lib.units.get(u)
    link = list(lib.links)[lk - 1] if unit is not None and unit.has_link else None
    gene = Gene(lib.rules.order[v], u, lib.twist_angles_deg[a], link)
    if unit is not None:
        t.genes[key] = gene
    return gene


def encode(design: Design, rng: np.random.Generator, library: Library | None = None) -> np.ndarray:
    """A chromosome that repairs to ``design``; its latent parts (inactive slots, unused links) are random."""
    lib = library or load_library()
    return _express(design, _latent(rng, lib), lib)


def _latent(rng: np.random.Generator, lib: Library) -> np.ndarray:
    """A chromosome of random codes (n left 0), the latent material :func:`_express` writes a design over."""
    units, dof_max = sorted(lib.units), lib.rules.dof_max
    x = np.zeros(chromosome_length(lib), dtype=np.int64)
    slots = x[1:].reshape(dof_max, SLOT)
    slots[:, 0] = rng.integers(0, 2, dof_max)
    slots[:, 1] = rng.integers(units[0], units[-1] + 1, dof_max)
    slots[:, 2] = rng.integers(0, len(lib.twist_angles_deg), dof_max)
    slots[:, 3] = rng.integers(1, len(lib.links) + 1, dof_max)
    return x


def _express(design: Design, x: np.ndarray, lib: Library) -> np.ndarray:
    """``x`` with ``design`` written over its first slots and its DoF (in place; returned)."""
    twists, links = list(lib.twist_angles_deg), list(lib.links)
    x[0] = design.dof
    slots = x[1:].reshape(lib.rules.dof_max, SLOT)
    for i, g in enumerate(design.genes):
        slots[i, :3] = lib.rules.order.index(g.variant), g.unit, twists.index(g.twist)
        if g.link is not None:
            slots[i, 3] = 1 + links.index(g.link)
    return x


def neighbours(
    design: Design, conventional_only: bool = False, library: Library | None = None, wide: bool = False
) -> list[Design]:
    """Every distinct valid design one gene change away: unit, twist +-1/+-2 slots, link, variant, DoF +-1.

    Removing a module shifts the later ones down; adding one appends the next (latent) slot; ``wide``
    also inserts that slot before each module and swaps each two neighbouring modules. The candidates
    are repaired, so the list holds valid designs only, in a fixed order.
    """
    lib = library or load_library()
    tables, key = _repair_tables(lib), (design, bool(conventional_only), bool(wide))
    cached = tables.neighbourhoods.get(key)
    if cached is None:
        if len(tables.neighbourhoods) >= NEIGHBOURHOOD_CACHE:
            tables.neighbourhoods.clear()
        cached = tables.neighbourhoods[key] = _neighbourhood(design, conventional_only, lib, wide, tables)
    return list(cached)


def _neighbourhood(
    design: Design, conventional_only: bool, lib: Library, wide: bool, tables: _RepairTables
) -> tuple[Design, ...]:
    """:func:`neighbours`, computed."""
    # Latent parts from a fixed generator's draws: the neighbourhood depends on the design only. The
    # chromosomes are lists of codes, all in range (repair's clip would change nothing): plain Python,
    # as in repair.
    codes = _express(design, tables.latent.copy(), lib).tolist()
    candidates: list[list[int] | Design] = []  # chromosomes to repair, or designs repair would give
    n, n_twist, n_link = design.dof, len(lib.twist_angles_deg), len(lib.links)

    def changed(index: int, value: int) -> None:
        module, field = divmod(index - 1, SLOT)
        if index > 0 and field:  # a unit, twist or link code of a module: the variants, and so validity, stay
            codes_of = codes[index - field : index - field + SLOT]
            codes_of[field] = value
            key = tuple(codes_of)
            genes = list(design.genes)
            genes[module] = tables.genes.get(key) or _coded_gene(key, tables, lib)
            candidates.append(Design.of_genes(tuple(genes)))
            return
        x = codes.copy()
        x[index] = value
        candidates.append(x)

    def slot(i: int) -> list[int]:
        return codes[1 + SLOT * i : 1 + SLOT * (i + 1)]

    for i in range(n):
        s = 1 + SLOT * i
        for u in sorted(lib.units):
            if u != codes[s + 1]:
                changed(s + 1, u)
        if not conventional_only:
            for step in (-2, -1, 1, 2):
                if 0 <= codes[s + 2] + step < n_twist:
                    changed(s + 2, codes[s + 2] + step)
        if lib.units[codes[s + 1]].has_link:
            for k in range(1, n_link + 1):
                if k != codes[s + 3]:
                    changed(s + 3, k)
        changed(s, 1 - codes[s])
        if n > lib.rules.dof_min:  # module i removed: the later ones shift down, its slot goes last
            candidates.append([n - 1, *codes[1:s], *codes[s + SLOT :], *slot(i)])
    if n < lib.rules.dof_max:
        changed(0, n + 1)
        if wide:  # the latent slot inserted before each module
            for i in range(n):
                before, after = codes[1 : 1 + SLOT * i], codes[1 + SLOT * i : 1 + SLOT * n]
                candidates.append([n + 1, *before, *slot(n), *after, *codes[1 + SLOT * (n + 1) :]])
    if wide:  # two neighbouring modules swapped
        for i in range(n - 1):
            x = codes.copy()
            x[1 + SLOT * i : 1 + SLOT * (i + 2)] = slot(i + 1) + slot(i)
            candidates.append(x)
    out = dict.fromkeys(
        c if isinstance(c, Design) else _repaired(c[0], c[1:], conventional_only, lib, tables) for c in candidates
    )
    out.pop(design, None)
    return tuple(out)


class GA:
    """One GA run on one task; see the module docstring. Use :func:`run_ga` for the agent interface."""

    def __init__(
        self,
        task: Task,
        archive: Archive,
        rng: np.random.Generator,
        population: int = 40,
        generations: int = 200,
        elite: int = 2,
        tournament: int = 3,
        crossover: str = "uniform",
        crossover_rate: float = 0.9,
        mutation_rate: float | None = None,
        dof_mutation_rate: float = 0.15,
        local_fraction: float | None = None,
        dof_pass: int = 2,
        dof_fraction: float = 0.1,
        pass_population: int = 20,
        islands: int = 1,
        migration: int = 0,
        climb: str = "best",
        wide: bool = False,
        kick: int = 0,
        library: Library | None = None,
        initial: Sequence[Design] = (),
        screen: Callable[[Sequence[Design]], np.ndarray] | None = None,
        screen_factor: int = 4,
        screen_share: float = 1.0,
    ) -> None:
        if population < 2:
            raise InputError(f"population must be at least 2, got {population}")
        check_count(generations, "generations", 1)
        check_count(elite, "elite", 0)
        check_count(tournament, "tournament", 1)
        rates = {"crossover_rate": crossover_rate, "dof_mutation_rate": dof_mutation_rate}
        rates.update({} if mutation_rate is None else {"mutation_rate": mutation_rate})
        for name, rate in rates.items():
            if isinstance(rate, bool) or not isinstance(rate, int | float) or not 0.0 <= rate <= 1.0:
                raise InputError(f"{name}: expected a probability in [0, 1], got {rate!r}")
        if crossover not in ("uniform", "one-point"):
            raise ValueError(f"crossover must be 'uniform' or 'one-point', got {crossover!r}")
        self.task, self.archive, self.rng = task, archive, rng
        self.lib = library or load_library()
        self.population, self.generations = int(population), int(generations)
        self.elite, self.tournament = min(int(elite), population - 1), int(tournament)
        self.crossover, self.crossover_rate = crossover, crossover_rate
        self.mutation_rate = mutation_rate  # per active slot; None: 1 / n
        self.dof_mutation_rate = dof_mutation_rate
        if local_fraction is None:
            local_fraction = LOCAL_FRACTION if screen is None else SCREENED_LOCAL_FRACTION
        self.local_fraction = float(local_fraction)
        # Evaluations kept back for the final hill climb (the GA phase stops when only these are left).
        self.reserve = int(round(local_fraction * archive.budget))
        if dof_pass < 0 or not 0.0 <= dof_fraction < 1.0 - local_fraction or pass_population < 2:
            raise ValueError(
                f"dof_pass must be >= 0, dof_fraction in [0, 1 - local_fraction), pass_population >= 2; "
                f"got {dof_pass}, {dof_fraction}, {pass_population}"
            )
        # The DoF passes: up to dof_pass DoFs below the best design's get their own GA, dof_fraction of
        # the budget in all (the GA phase also leaves these for them).
        self.dof_pass, self.pass_population = int(dof_pass), int(pass_population)
        self.pass_reserve = int(round(dof_fraction * archive.budget)) if self.dof_pass else 0
        if not 1 <= islands <= population // 2 or migration < 0 or climb not in ("best", "first") or kick < 0:
            raise ValueError(
                f"islands must be in [1, population / 2], migration >= 0, climb 'best' or 'first', kick >= 0; "
                f"got {islands}, {migration}, {climb!r}, {kick}"
            )
        # The GA phase's population split into islands that breed apart; every `migration` generations each
        # island's best replaces the worst of the next (a ring).
        self.islands, self.migration = int(islands), int(migration)
        # The final climb: best- or first-improvement, over the wide neighbourhood or not, with kicks.
        self.climb, self.wide, self.kick = climb, bool(wide), int(kick)
        self._fixed_dof = False  # True during a DoF pass: no DoF mutation
        self.conventional = task.conventional_only
        self.history: list[dict] = []
        self.seeds = tuple(initial)  # designs to start from (e.g. a policy's samples); random ones fill the rest
        if screen_factor < 1:
            raise InputError(f"screen_factor must be at least 1, got {screen_factor}")
        # A learned screen (agents/surrogate.py): each child is the best-scored of screen_factor bred ones.
        self.screen, self.screen_factor = screen, int(screen_factor)
        if not 0.0 <= screen_share <= 1.0:
            raise InputError(f"screen_share must be in [0, 1], got {screen_share}")
        # The share of child slots the screen picks; the others are bred as without it, so a screen
        # that misjudges a cell cannot steer the whole population.
        self.screen_share = float(screen_share)

    # -- operators ---------------------------------------------------------------------------------
    def _repair(self, x: np.ndarray) -> tuple[np.ndarray, Design]:
        return repair(x, self.conventional, self.lib)

    def _select(self, fit: np.ndarray) -> int:
        contenders = self.rng.choice(len(fit), size=min(self.tournament, len(fit)), replace=False)
        return int(contenders[np.argmin(fit[contenders])])

    def _cross(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        dof_max = self.lib.rules.dof_max
        if self.crossover == "uniform":
            take_b = self.rng.random(dof_max) < 0.5
        else:
            take_b = np.arange(dof_max) >= self.rng.integers(1, dof_max)
        child = a.copy()
        child[0] = b[0] if self.rng.random() < 0.5 else a[0]
        cs, bs = child[1:].reshape(dof_max, SLOT), b[1:].reshape(dof_max, SLOT)
        cs[take_b] = bs[take_b]
        return child

    def _mutate(self, x: np.ndarray) -> np.ndarray:
        rng, lib = self.rng, self.lib
        x = x.copy()
        rules = lib.rules
        if not self._fixed_dof and rng.random() < self.dof_mutation_rate:
            x[0] = int(np.clip(x[0] + rng.choice((-1, 1)), rules.dof_min, rules.dof_max))
        n = int(x[0])
        slots = x[1:].reshape(rules.dof_max, SLOT)
        rate = self.mutation_rate if self.mutation_rate is not None else 1.0 / n
        ops = ["unit", "link", "variant"] + ([] if self.conventional else ["twist", "twist"])
        units, n_twist, n_link = sorted(lib.units), len(lib.twist_angles_deg), len(lib.links)
        for i in range(n):
            if rng.random() >= rate:
                continue
            op = ops[int(rng.integers(len(ops)))]
            if op == "unit":
                slots[i, 1] = rng.choice([u for u in units if u != slots[i, 1]])
            elif op == "twist":
                step = int(rng.choice((-2, -1, 1, 2)))
                slots[i, 2] = int(np.clip(slots[i, 2] + step, 0, n_twist - 1))
            elif op == "link":
                slots[i, 3] = rng.choice([k for k in range(1, n_link + 1) if k != slots[i, 3]])
            else:
                slots[i, 0] = 1 - slots[i, 0]
        return x

    def _offspring(self, xs: list[np.ndarray], fit: np.ndarray, taken: set[Design]) -> tuple[np.ndarray, Design]:
        """One child; with a screen (not in a DoF pass), the best-scored of ``screen_factor`` bred ones."""
        if self.screen is None or self.screen_factor == 1 or self._fixed_dof:
            return self._bred(xs, fit, taken)
        if self.screen_share < 1.0 and self.rng.random() >= self.screen_share:  # no draw at 1: same runs
            return self._bred(xs, fit, taken)
        candidates = [self._bred(xs, fit, taken) for _ in range(self.screen_factor)]
        scores = self.screen([d for _, d in candidates])
        return candidates[int(np.argmax(scores))]

    def _bred(self, xs: list[np.ndarray], fit: np.ndarray, taken: set[Design]) -> tuple[np.ndarray, Design]:
        a = xs[self._select(fit)]
        child = self._cross(a, xs[self._select(fit)]) if self.rng.random() < self.crossover_rate else a.copy()
        child, design = self._repair(self._mutate(child))
        # A repeat costs no budget but wastes a slot of the population: mutate it again a few times.
        for _ in range(8):
            if design not in taken and design not in self.archive.evaluations:
                break
            child, design = self._repair(self._mutate(child))
        return child, design

    # -- run ---------------------------------------------------------------------------------------
    def _initial(self) -> tuple[list[np.ndarray], list[Design]]:
        xs, designs, taken = [], [], set()
        for d in self.seeds:
            x, d = self._repair(encode(d, self.rng, self.lib))
            if d not in taken and len(xs) < self.population:
                taken.add(d)
                xs.append(x)
                designs.append(d)
        for _ in range(20 * self.population):
            if len(xs) == self.population:
                break
            d = random_design(self.rng, conventional_only=self.conventional, library=self.lib)
            if d not in taken:
                taken.add(d)
                x, d = self._repair(encode(d, self.rng, self.lib))
                xs.append(x)
                designs.append(d)
        return xs, designs

    def _keep(
        self, xs: list[np.ndarray], designs: list[Design], evals: list[Evaluation | None]
    ) -> tuple[list[np.ndarray], list[Design], list[Evaluation]]:
        """Drop the members the budget left unevaluated."""
        kept = [(x, d, e) for x, d, e in zip(xs, designs, evals, strict=True) if e is not None]
        return [k[0] for k in kept], [k[1] for k in kept], [k[2] for k in kept]

    def run(self) -> None:
        """The whole run: the GA generations, the DoF passes, then the final climb, into the archive and history."""
        xs, designs = self._initial()
        xs, designs, evals = self._keep(xs, designs, self.archive.evaluate(designs))
        self.history.append(history_row(0, self.archive, evals, "ga"))
        keep = self.reserve + self.pass_reserve
        k = self.islands  # island i: members i, i + k, ... (a tiny budget can leave an island empty)
        groups = [(xs[i::k], designs[i::k], evals[i::k]) for i in range(k) if designs[i::k]]
        generation = self._evolve(groups, keep, 0, self.population // k, "ga")
        generation = self.dof_passes(generation)
        self.hill_climb(generation)

    def _evolve(self, groups: list[tuple[list, list, list]], keep: int, generation: int, size: int, phase: str) -> int:
        """Breed generations of each island (``groups`` of chromosomes, designs, evaluations) at ``size``
        members until ``self.generations`` of them or only ``keep`` evaluations are left; return the number
        of the last generation."""
        start = generation
        while generation - start < self.generations and self.archive.remaining > keep:
            generation += 1
            taken: set[Design] = set()
            bred = []  # per island: its elites' indices, its children's chromosomes and designs
            for xs, designs, evals in groups:
                fit = np.array([fitness(e) for e in evals])
                # Elites: the best distinct designs, carried over unchanged.
                elite_idx, seen = [], set()
                for i in np.argsort(fit, kind="stable"):
                    if designs[i] not in seen and len(elite_idx) < self.elite:
                        elite_idx.append(int(i))
                        seen.add(designs[i])
                taken |= seen
                children, child_designs = [], []
                while len(children) < size - len(elite_idx):
                    x, d = self._offspring(xs, fit, taken)
                    children.append(x)
                    child_designs.append(d)
                    taken.add(d)
                bred.append((elite_idx, children, child_designs))
            # Only this phase's share of the budget: the rest stays for the later phases (the last islands'
            # children are the ones cut).
            share = self.archive.remaining - keep
            all_designs = [d for _, _, cd in bred for d in cd]
            new = [d for d in dict.fromkeys(all_designs) if d not in self.archive.evaluations]
            cut = set(new[share:])
            results = iter(self.archive.evaluate([d for d in all_designs if d not in cut]))
            next_groups, everyone = [], []
            for (xs, designs, evals), (elite_idx, children, child_designs) in zip(groups, bred, strict=True):
                kept = [(x, d) for x, d in zip(children, child_designs, strict=True) if d not in cut]
                cx, cd, ce = self._keep([x for x, _ in kept], [d for _, d in kept], [next(results) for _ in kept])
                group = (
                    [xs[i] for i in elite_idx] + cx,
                    [designs[i] for i in elite_idx] + cd,
                    [evals[i] for i in elite_idx] + ce,
                )
                next_groups.append(group)
                everyone += group[2]
            groups = next_groups
            self.history.append(history_row(generation, self.archive, everyone, phase))
            if len(groups) > 1 and self.migration and (generation - start) % self.migration == 0:
                groups = self._migrate(groups)
        return generation

    @staticmethod
    def _migrate(groups: list[tuple[list, list, list]]) -> list[tuple[list, list, list]]:
        """Each island's best design replaces the worst member of the next island of the ring (unless there)."""
        best = [min(range(len(g[2])), key=lambda i, g=g: fitness(g[2][i])) for g in groups]
        moved = []
        for k, (xs, designs, evals) in enumerate(groups):
            src, b = groups[k - 1], best[k - 1]
            xs, designs, evals = list(xs), list(designs), list(evals)
            if src[1][b] not in designs:
                worst = max(range(len(evals)), key=lambda i: fitness(evals[i]))
                xs[worst], designs[worst], evals[worst] = src[0][b], src[1][b], src[2][b]
            moved.append((xs, designs, evals))
        return moved

    def _pass_initial(self, n: int, size: int) -> tuple[list[np.ndarray], list[Design]]:
        """A DoF pass's first population: the run's best n-DoF designs so far (by fitness, up to half),
        the designs one module shorter than its best (n+1)-DoF ones, then random n-DoF designs."""
        ranked = sorted(self.archive.order, key=lambda d: fitness(self.archive.evaluations[d]))
        own = [d for d in ranked if d.dof == n][: self.pass_population // 2]
        longer = [d for d in ranked if d.dof == n + 1][: max(1, self.pass_population // 4)]
        shorter = [x for d in longer for x in neighbours(d, self.conventional, self.lib) if x.dof == n]
        chosen = list(dict.fromkeys(own + shorter))[: self.pass_population]
        for _ in range(20 * self.pass_population):
            if len(chosen) >= self.pass_population:
                break
            d = random_design(self.rng, dof=n, conventional_only=self.conventional, library=self.lib)
            if d not in chosen:
                chosen.append(d)
        # No more new designs than the pass may evaluate.
        fresh = [d for d in chosen if d not in self.archive.evaluations][:size]
        chosen = [d for d in chosen if d in self.archive.evaluations or d in fresh]
        pairs = [self._repair(encode(d, self.rng, self.lib)) for d in chosen]
        return [x for x, _ in pairs], [d for _, d in pairs]

    def dof_passes(self, generation: int) -> int:
        """Search the DoFs below the best design's, one at a time, most DoF first: a GA of
        ``pass_population`` with the DoF fixed, on an equal share of the passes' budget each.

        The GA phase spends most of its budget where the least objective is, often at 5-6 DoF, and a
        lower DoF can be left with no feasible design at all; these passes give the front of DoF against
        objective (what ``--prefer min-dof`` chooses from) designs worth comparing. A DoF whose pass ends
        without a feasible design ends the descent; what is left goes to the hill climb.
        """
        best = self.archive.best
        dofs = list(range(best.dof - 1, self.lib.rules.dof_min - 1, -1))[: self.dof_pass] if self.pass_reserve else []
        self._fixed_dof = True
        try:
            for k, n in enumerate(dofs):
                share = (self.archive.remaining - self.reserve) // (len(dofs) - k)
                if share < 1:
                    break
                keep = self.archive.remaining - share
                xs, designs = self._pass_initial(n, share)
                xs, designs, evals = self._keep(xs, designs, self.archive.evaluate(designs))
                if len(xs) < 2:
                    break
                generation += 1
                self.history.append(history_row(generation, self.archive, evals, f"dof {n}"))
                generation = self._evolve([(xs, designs, evals)], keep, generation, self.pass_population, f"dof {n}")
                if not any(self.archive.evaluations[d].feasible for d in self.archive.order if d.dof == n):
                    break
        finally:
            self._fixed_dof = False
        return generation

    def _climb_start(self, climbed: set[Design]) -> tuple[Design | None, bool]:
        """Where the next climb starts, and whether it stays at its DoF (or below): the best design first;
        then (with DoF passes) the best feasible design of each DoF, least DoF first; then the best
        design not yet climbed from, or with ``kick`` one that many random moves from the best."""
        ranked = sorted(self.archive.order, key=lambda d: fitness(self.archive.evaluations[d]))
        if ranked and ranked[0] not in climbed:
            return ranked[0], False
        if self.dof_pass:
            best_by_dof: dict[int, Design] = {}
            for d in ranked:
                if self.archive.evaluations[d].feasible:
                    best_by_dof.setdefault(d.dof, d)
            for _, d in sorted(best_by_dof.items()):
                if d not in climbed:
                    return d, True
        if self.kick:
            return self._kicked(ranked[0], climbed), False
        return next((d for d in ranked if d not in climbed), None), False

    def _kicked(self, best: Design, climbed: set[Design]) -> Design | None:
        """An evaluated design ``self.kick`` random neighbour moves from ``best``, not climbed from yet."""
        for _ in range(50):
            d = best
            for _ in range(self.kick):
                options = neighbours(d, self.conventional, self.lib, self.wide)
                d = options[int(self.rng.integers(len(options)))]
            if d not in climbed:
                return d if self.archive.evaluate([d])[0] is not None else None
        return None

    def hill_climb(self, generation: int) -> None:
        """Best-improvement descent over :func:`neighbours` until the budget is spent (``climb="first"``:
        each step moves to the best of the first batch of ``CHUNK`` neighbours, in random order, that improves;
        with a screen, the same in the screen's order).

        It starts from the best design; at a local optimum it restarts (:meth:`_climb_start`): with DoF
        passes from the best feasible design of each DoF in turn, over its neighbours of that DoF or one
        less, then from the best evaluated design not yet climbed from (with ``kick``: from a design
        ``kick`` random moves away from the best), so the reserve is used in full (random search also
        spends all of it).
        """
        climbed: set[Design] = set()
        while self.archive.remaining > 0:
            current, same_dof = self._climb_start(climbed)
            if current is None:
                return
            while self.archive.remaining > 0:
                climbed.add(current)
                neigh = neighbours(current, self.conventional, self.lib, self.wide)
                if same_dof:  # or one module less: fewer modules and a lower objective is better on both counts
                    neigh = [d for d in neigh if d.dof <= current.dof]
                if self.screen is not None or self.climb == "first":
                    # First improvement, in the screen's order (the likeliest improvements first), else at random.
                    if self.screen is not None:
                        order = np.argsort(-self.screen(neigh), kind="stable")
                    else:
                        order = self.rng.permutation(len(neigh))
                    neigh = [neigh[i] for i in order]
                    now, k = fitness(self.archive.evaluations[current]), 0
                    for k in range(0, len(neigh), CHUNK):
                        evals = self.archive.evaluate(neigh[k : k + CHUNK])
                        if any(e is not None and fitness(e) < now for e in evals) or None in evals:
                            break
                    neigh = neigh[: k + CHUNK]
                scored = [(fitness(e), i) for i, e in enumerate(self.archive.evaluate(neigh)) if e is not None]
                if not scored:
                    break
                generation += 1
                self.history.append(
                    history_row(
                        generation, self.archive, [self.archive.evaluations[neigh[i]] for _, i in scored], "local"
                    )
                )
                best_fit, best_i = min(scored)
                if best_fit >= fitness(self.archive.evaluations[current]):
                    break
                current = neigh[best_i]


def run_ga(
    task: Task,
    *,
    budget: int = 3000,
    seed: int = 0,
    workers: int = 1,
    progress: Progress | None = None,
    population: int = 40,
    generations: int = 200,
    eval_seed: int = 0,
    settings: Settings | None = None,
    surrogate: str | Path | Surrogate | None = None,
    **params: Any,
) -> DesignResult:
    """Run the GA on ``task`` until ``generations`` or ``budget`` unique evaluations; return the best design.

    Args:
        task: the task (its ``conventional_only`` restricts every twist to 0).
        budget: unique designs evaluated at most (duplicates are looked up, not counted).
        seed: seeds the GA's random generator; the same seed gives the same run with any ``workers``.
        workers: evaluator processes (one pool for the whole run).
        progress: called after each batch with (evaluations so far, status).
        population, generations: GA sizes; the GA phase stops at whichever of its share of the budget and
            ``generations`` comes first, and the DoF passes and the final climb then spend the rest.
        eval_seed: the evaluator's IK seed (0, as ``moirs-gym evaluate``), the same for every GA seed.
        settings: evaluator settings (default :class:`~moirs_gym.evaluator.Settings`).
        surrogate: a learned screen (:class:`moirs_gym.agents.surrogate.Surrogate` or its file) that picks
            which bred children are evaluated and orders the final climb (the module docstring).
        **params: further :class:`GA` options (elite, tournament, crossover, mutation_rate, ...).
    """
    task = run_inputs(task, budget, seed, workers)
    from moirs_gym.agents.surrogate import load_surrogate
    from moirs_gym.agents.torch_threads import one_blas_thread

    screen = load_surrogate(surrogate)
    threads = one_blas_thread() if screen is not None else contextlib.nullcontext()  # the screen's products
    with threads, Archive(task, budget, workers, eval_seed, settings, progress) as archive:
        rng = np.random.default_rng(seed)
        ga = GA(
            task,
            archive,
            rng,
            population,
            generations,
            screen=None if screen is None else screen.screen(task),
            **params,
        )
        ga.run()
        used = {"population": population, "generations": generations, "eval_seed": eval_seed, **params}
        if screen is not None:
            used.update(mode="screened", screen_factor=ga.screen_factor, local_fraction=ga.local_fraction)
            if isinstance(surrogate, (str, Path)):
                used["surrogate"] = str(surrogate)
        return result_from("ga", archive, ga.history, seed, used)


def run_record(job: tuple) -> dict:
    """One GA run on a named task (``family/split/index`` or a case), as a study's record.

    ``job`` is (task name, seed, budget), or with a fourth item, :func:`run_ga` options (at the defaults
    otherwise); module level, so a process pool can run it.
    """
    from moirs_gym.references import task_by_name

    name, seed, budget, *rest = job
    params = rest[0] if rest else {}
    return study_record(name, seed, budget, params, run_ga(task_by_name(name), budget=budget, seed=seed, **params))


def study_record(name: str, seed: int, budget: int, params: dict, result: DesignResult) -> dict:
    """A design run's record for a study: the task, seed, budget and options, and what it found."""
    e = result.evaluation
    return {
        "task": name,
        "seed": seed,
        "budget": budget,
        "params": params,
        "feasible": bool(e.feasible),
        "objective": e.objective if e.feasible else None,
        "composition": e.composition,
        "dof": e.dof,
        "evaluations": result.evaluations,
        "seconds": round(result.seconds, 3),
    }
