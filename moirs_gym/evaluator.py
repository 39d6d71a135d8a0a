"""Evaluation of a design on a task (SPEC §5): reachability, collision, torques and the objective.

``evaluate(design, task)`` runs multi-start IK for every TSL, computes the static torques of every
solution, and per TSL keeps the collision-free, torque-feasible solution of least torque (the paper
asks for the constraints to hold "for all possible inverse kinematic solutions", so any one that
works is chosen). Infeasible designs keep partial figures so rewards and penalties can be graded.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import math
import threading
import time
from collections import Counter, OrderedDict
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, TypeVar

import numpy as np
import yaml

from moirs_gym.compiled import candidates
from moirs_gym.design import Design, DesignError
from moirs_gym.errors import ctrl_c_behind
from moirs_gym.ik import IKResult, Targets, solve
from moirs_gym.kinematics import Chain, build_chain
from moirs_gym.limits import MAX_FORCED_WORKERS, SEED_LIMIT, check_count, check_seed, shown
from moirs_gym.sim import Sim
from moirs_gym.task import Task, as_task
from moirs_gym.workers import AUTO, auto_workers

# The open tallies of what this thread asks of this process's evaluators, by task key: how design_run checks that
# a registered designer spent its budget through its Archive (which evaluates untallied). Per thread, as the
# evaluations untallied are: runs side by side in threads of one process each count their own.
_TALLY = threading.local()  # .open: this thread's tallies, .depth: how many untallied() it is in


T = TypeVar("T")


@contextlib.contextmanager
def open_in_thread(registry: threading.local, item: T) -> Iterator[T]:
    """``item`` in this thread's ``registry.open`` list while the block runs (a tally, a ledger of spending)."""
    if not hasattr(registry, "open"):
        registry.open = []
    items = registry.open
    items.append(item)
    try:
        yield item
    finally:
        # by identity: list.remove compares by value, and an equal item (two empty ones, nested) is another
        del items[next(i for i, c in enumerate(items) if c is item)]


def tally() -> contextlib.AbstractContextManager[Counter]:
    """Count, while open, the evaluations this thread asks of this process's evaluators (cache hits too), by
    task key; not those :func:`untallied` (an Archive's, which its budget counts)."""
    return open_in_thread(_TALLY, Counter())


@contextlib.contextmanager
def untallied() -> Iterator[None]:
    """The evaluations this thread asks for meanwhile are left out of every :func:`tally`."""
    _TALLY.depth = getattr(_TALLY, "depth", 0) + 1
    try:
        yield
    finally:
        _TALLY.depth -= 1


DISTANCE_CAP_EXTRA = 0.05  # distances are measured up to safety margin + this, then reported as that cap


@dataclass(frozen=True)
class Settings:
    """Evaluator knobs; part of the cache key."""

    seeds: int = 16  # IK starts per TSL
    enough: int = 4  # a TSL stops after this many converged starts
    max_iterations: int = 60


@dataclass(frozen=True)
class TSLResult:
    """One TSL's chosen solution and its figures (read-only: the evaluator's cache hands it out again)."""

    index: int
    reached: bool
    position_error: float  # m
    angle_error_deg: float
    q: tuple[float, ...]  # rad
    min_distance: float  # m, over obstacles, floor and self (capped)
    min_obstacle_distance: float
    min_floor_distance: float
    min_self_distance: float
    collision_free: bool
    torques: tuple[float, ...]  # Nm
    within_torque: bool
    solutions: int  # converged IK solutions found


class ReadOnlyDict(dict):
    """A dict that refuses changes: an :class:`Evaluation`'s mappings, shared by every caller through the cache.

    By hand: ``types.MappingProxyType`` does not pickle, and evaluations cross process pools.
    """

    def _read_only(self, *args: object, **kwargs: object) -> None:
        raise TypeError("an Evaluation is read-only (the evaluator's cache shares it); change a dict(...) of it")

    __setitem__ = __delitem__ = __ior__ = clear = pop = popitem = setdefault = update = _read_only

    def __init__(self, *args: object, **kwargs: object) -> None:
        if self:  # __init__ called again on a built one would change it
            self._read_only()
        super().__init__(*args, **kwargs)

    def __reduce__(self) -> tuple:
        return type(self), (dict(self),)


yaml.SafeDumper.add_representer(ReadOnlyDict, yaml.SafeDumper.represent_dict)  # dumped as the dict it is


@dataclass(frozen=True)
class Evaluation:
    """All parts of one evaluation; ``to_dict`` is the JSON of ``moirs-gym evaluate --json``.

    Read-only (frozen, tuples): the evaluator's cache returns the same object for the same (design,
    task, seed), so a caller's change would otherwise alter every later result; ``dataclasses.replace``
    makes a changed copy."""

    composition: str
    dof: int
    task: str
    seed: int
    feasible: bool
    objective: float | None  # sum over joints of the rms torque over the TSLs (chosen solutions)
    constraints: dict[str, bool]
    tsls: tuple[TSLResult, ...]
    reached: int
    worst_position_error: float
    worst_angle_error_deg: float
    worst_penetration: float  # max over TSLs of (safety margin - min distance), >= 0
    max_torque_ratio: float  # max |tau| / tau_nom over joints and reached TSLs
    eval_seconds: float
    distance_cap: float
    settings: dict = field(default_factory=dict)
    task_key: str = ""  # Task.key() of the task evaluated on (its name alone may be another cell's)

    def __post_init__(self) -> None:
        object.__setattr__(self, "constraints", ReadOnlyDict(self.constraints))
        object.__setattr__(self, "settings", ReadOnlyDict(self.settings))

    def to_dict(self) -> dict:
        """Plain JSON/YAML data: dicts, lists, numbers, strings (a fresh copy)."""
        return _plain(asdict(self))


def _made(cls: type[T], **fields: Any) -> T:
    """``cls(**fields)`` of a frozen dataclass given every field, without its ``__init__``'s
    ``object.__setattr__`` call per field: 3-4x the cost of this, for an object per TSL and evaluation."""
    made = object.__new__(cls)
    made.__dict__.update(fields)
    if hasattr(cls, "__post_init__"):
        made.__post_init__()
    return made


def _plain(value: Any) -> Any:
    """Tuples as lists, recursively (YAML's safe dumper has no tuples)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def _seed_for(robot: str, task_key: str, seed: int) -> int:
    """The IK's RNG seed (``np.random.default_rng``'s), from (robot, task, seed) alone: results do not
    depend on evaluation order."""
    digest = hashlib.sha256(f"{robot}|{task_key}|{seed}".encode()).digest()
    return int.from_bytes(digest[:8], "little")


class Evaluator:
    """Evaluates designs on tasks with one PyBullet client and an LRU cache by (design, task, seed).

    Thread-safe by taking turns: its client and cache serve one evaluation at a time (PyBullet's
    clients are not thread-safe). For evaluations side by side use :class:`EvaluatorPool`'s processes.
    """

    def __init__(self, settings: Settings | None = None, cache_size: int = 20000) -> None:
        self._lock = threading.RLock()
        self.settings = settings or Settings()
        self._sim: Sim | None = None  # created on first use: importing costs no simulator
        self._cache: OrderedDict[tuple, Evaluation] = OrderedDict()
        self.cache_size = cache_size
        self._tasks: dict[str, tuple[Targets, np.ndarray, list[list[int]]]] = {}
        self.calls = 0
        self.cache_hits = 0

    @property
    def sim(self) -> Sim:
        """The evaluator's PyBullet simulator, started on first use (so an idle evaluator holds no client)."""
        if self._sim is None:
            self._sim = Sim()
        return self._sim

    def close(self) -> None:
        """Disconnect the PyBullet client (a later evaluation starts a new one)."""
        with self._lock:
            if self._sim is not None:
                self._sim.close()
                self._sim = None

    def __enter__(self) -> Evaluator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def evaluate(self, design: Design | Chain | str, task: Task | str, seed: int = 0) -> Evaluation:
        """Evaluate a design (a composition, or a prebuilt chain, e.g. an industrial baseline) on a task
        (a :class:`Task`, a task file or a case name). A design that breaks the library's rules is a
        :class:`~moirs_gym.design.DesignError`: its figures would describe no buildable arm."""
        task = as_task(task)
        # A Design is checked against the library's rules; a task's conventional_only is the designers'
        # to respect (a twisted arm on such a task is evaluated, and scored infeasible where it counts).
        if isinstance(design, str):
            design = Design.parse(design, conventional_only=task.conventional_only)
        elif isinstance(design, Design):
            if not _valid(design):
                design.validate()  # raises, naming the module and the rule
        elif not isinstance(design, Chain):
            raise DesignError("design", f"expected a Design, a composition string or a Chain, got {shown(design)}")
        if not (type(seed) is int and 0 <= seed < SEED_LIMIT):
            seed = check_seed(seed)
        with self._lock:
            return self._evaluate_cached(design, task, seed)

    def _evaluate_cached(self, design: Design | Chain, task: Task, seed: int) -> Evaluation:
        self.calls += 1
        chain = design if isinstance(design, Chain) else build_chain(design)
        key = (chain.name, task.key(), seed, self.settings)
        tallies = getattr(_TALLY, "open", None)
        if tallies and not getattr(_TALLY, "depth", 0):
            for counts in tallies:
                counts[key[1]] += 1
        hit = self._cache.get(key)
        if hit is not None:
            self.cache_hits += 1
            self._cache.move_to_end(key)
            return hit
        try:
            result = self._evaluate(chain, task, seed)
        except SystemError as e:  # a Ctrl-C inside a kernel: a KeyboardInterrupt, as anywhere else
            if not ctrl_c_behind(e):
                raise
            raise KeyboardInterrupt from None
        self._cache[key] = result
        if len(self._cache) > self.cache_size:
            self._cache.popitem(last=False)
        return result

    def evaluate_many(self, designs: Iterable[Design | Chain], task: Task, seed: int = 0) -> list[Evaluation]:
        """Evaluate designs on one task, in order; each result is :meth:`evaluate`'s (cache included).

        The batch entry point of :class:`EvaluatorPool` (a GA population, a random-search block). The
        per-task set-up is already done once (the task's arrays and obstacles are cached); what remains is
        per design (docs/evaluator.md, "Speed").
        """
        return [self.evaluate(d, task, seed) for d in designs]

    def _evaluate(self, chain: Chain, task: Task, seed: int) -> Evaluation:
        start = time.perf_counter()
        s = self.settings
        targets, base, repeats = self._task_arrays(task)
        tol_angle = math.radians(task.tolerance_angle_deg)  # np.radians' product
        ik = solve(
            chain,
            targets,
            _seed_for(chain.name, task.key(), seed),
            seeds=s.seeds,
            enough=s.enough,
            tol_position=task.tolerance_position,
            tol_angle=tol_angle,
            max_iterations=s.max_iterations,
            base=base,
        )
        self.sim.set_task(task)
        results, cap = self._choose(chain, task, ik, base)
        return self._summarise(chain, task, seed, _same_at_repeats(results, repeats), cap, time.perf_counter() - start)

    def _task_arrays(self, task: Task) -> tuple[Targets, np.ndarray, list[list[int]]]:
        """The task's TSLs as arrays, its base pose and its :meth:`~moirs_gym.task.Task.repeats`, computed once
        per task."""
        key = task.key()
        if key not in self._tasks:  # (a Task's values were checked when it was built)
            if len(self._tasks) > 64:
                self._tasks.clear()
            self._tasks[key] = (Targets.from_task(task), task.base_matrix(), task.repeats())
        return self._tasks[key]

    def _choose(self, chain: Chain, task: Task, ik: IKResult, base: np.ndarray) -> tuple[list[TSLResult], float]:
        """Per TSL, the solution that is collision-free and within torque limits, least torque first.

        The candidates of all TSLs are checked in rounds (one batched clearance call per round). When a
        TSL is out of reach the design is infeasible whatever else holds: then each TSL's least-torque
        solution is graded as it is, without a search for a collision-free one, and its distances are
        resolved only below the safety margin (exact penetrations, "at least the margin" otherwise).
        Returns the results and the distance cap they were measured to.
        """
        rows, start, poses, tau, within, order = candidates(chain, ik, base, task.payload_kg)
        n_tsl = len(start) - 1
        rows, start, within, order = rows.tolist(), start.tolist(), within.tolist(), order.tolist()
        solutions = [sum(row) for row in ik.converged.tolist()]  # numpy's reduction costs more for (T, S)
        reached = [s > 0 for s in solutions]
        margin = task.safety_margin
        chosen = [-1] * n_tsl  # TSL -> candidate
        search = all(reached)
        cap = margin + DISTANCE_CAP_EXTRA if search else margin
        if search:
            for r in range(max(start[t + 1] - start[t] for t in range(n_tsl))):
                # A TSL's candidates come within torque limits first: past those none can be chosen.
                pending = [
                    t
                    for t in range(n_tsl)
                    if chosen[t] < 0 and start[t] + r < start[t + 1] and within[order[start[t] + r]]
                ]
                if not pending:
                    break
                picks = [order[start[t] + r] for t in pending]
                clr = self.sim.distances(chain, poses[picks], margin, stop_below=margin)
                for t, pick, *d in zip(pending, picks, *clr, strict=True):
                    if min(d) >= margin:
                        chosen[t] = pick
        picks = [c if c >= 0 else order[start[t]] for t, c in enumerate(chosen)]
        # Measure the chosen solutions' distances in full (the search above only checked them).
        obstacles, floor, self_ = self.sim.distances(chain, poses[picks], cap)
        # Each TSL's chosen start, and its figures read from lists: cheaper than numpy's indexing by two arrays.
        starts = [rows[k] for k in picks]
        position_error = [errors[s] for errors, s in zip(ik.position_error.tolist(), starts, strict=True)]
        angle_error = [math.degrees(e[s]) for e, s in zip(ik.angle_error.tolist(), starts, strict=True)]
        qs = [q[s].tolist() for q, s in zip(ik.q, starts, strict=True)]
        torques = tau[picks].tolist()
        results = []
        for t, k in enumerate(picks):
            dmin = min(obstacles[t], floor[t], self_[t])
            results.append(
                _made(
                    TSLResult,
                    index=t,
                    reached=reached[t],
                    position_error=position_error[t],
                    angle_error_deg=angle_error[t],
                    q=tuple(qs[t]),
                    min_distance=dmin,
                    min_obstacle_distance=obstacles[t],
                    min_floor_distance=floor[t],
                    min_self_distance=self_[t],
                    collision_free=dmin >= margin,
                    torques=tuple(torques[t]),
                    within_torque=within[k],
                    solutions=solutions[t],
                )
            )
        return results, cap

    def _summarise(
        self, chain: Chain, task: Task, seed: int, results: list[TSLResult], cap: float, seconds: float
    ) -> Evaluation:
        reached = [r for r in results if r.reached]
        reach_ok = len(reached) == len(results)
        collision_ok = all(r.collision_free for r in results)
        torque_ok = all(r.within_torque for r in results)
        objective = None
        ratio = 0.0
        if reached:
            tau = [r.torques for r in reached]
            objective = torque_objective(np.array(tau))
            nominal = chain.torque_nominal.tolist()
            ratio = max(abs(x) / m for row in tau for x, m in zip(row, nominal, strict=True))
        return _made(
            Evaluation,
            composition=chain.name,
            dof=chain.dof,
            task=task.name,
            seed=seed,
            feasible=bool(reach_ok and collision_ok and torque_ok),
            objective=objective,
            constraints={"reachability": reach_ok, "collision": collision_ok, "torque": torque_ok},
            tsls=tuple(results),
            reached=len(reached),
            worst_position_error=max(r.position_error for r in results),
            worst_angle_error_deg=max(r.angle_error_deg for r in results),
            worst_penetration=max(max(0.0, task.safety_margin - r.min_distance) for r in results),
            max_torque_ratio=ratio,
            eval_seconds=seconds,
            distance_cap=cap,
            settings=dict(vars(self.settings)),  # asdict's deep copy costs more than the rest here
            task_key=task.key(),
        )


def torque_objective(torques: np.ndarray) -> float:
    """The objective of static torques (TSLs x joints): the sum over joints of each one's rms over the TSLs."""
    tau = np.asarray(torques, dtype=float)
    return float(np.sqrt((tau**2).mean(axis=0)).sum())


def _same_at_repeats(results: list[TSLResult], repeats: list[list[int]]) -> list[TSLResult]:
    """One solution for a TSL the task repeats (``repeats``: the task's :meth:`~moirs_gym.task.Task.repeats`, a
    cycle's home, written first and last): the best of the repeats' chosen ones, reached and valid first, then least
    torque. Their IK starts differ, so each found its own, and the arm would end a cycle in another configuration than
    it started it."""
    for group in repeats:
        best = min(
            (results[i] for i in group),
            key=lambda r: (not r.reached, not (r.collision_free and r.within_torque), sum(x * x for x in r.torques)),
        )
        for i in group:
            results[i] = dataclasses.replace(best, index=i)
    return results


_DEFAULT: Evaluator | None = None


_DEFAULT_LOCK = threading.Lock()


def default_evaluator() -> Evaluator:
    """The process's shared evaluator (of :func:`evaluate`), made on first use."""
    global _DEFAULT
    with _DEFAULT_LOCK:
        if _DEFAULT is None:
            # Serves one-off evaluations and task generation, whose (design, task) pairs rarely recur.
            _DEFAULT = Evaluator(cache_size=1024)
        return _DEFAULT


def evaluate(design: Design | Chain | str, task: Task | str, seed: int = 0) -> Evaluation:
    """Evaluate one design on one task with the process's shared evaluator (cached; :meth:`Evaluator.evaluate`)."""
    return default_evaluator().evaluate(design, task, seed)


@functools.lru_cache(maxsize=4096)
def _valid(design: Design) -> bool:
    """Whether a design obeys the library's rules, remembered (the cache hits of an evaluator ask again)."""
    return design.is_valid()


# -- batch evaluation in a process pool ----------------------------------------------------------
_WORKER: Evaluator | None = None


def _init_worker(settings: Settings) -> None:
    global _WORKER
    _WORKER = Evaluator(settings)


def _work(args: tuple[Design, Task, int]) -> Evaluation:
    design, task, seed = args
    return _WORKER.evaluate(design, task, seed)


class EvaluatorPool:
    """Evaluate many designs with ``workers`` processes, one PyBullet client each.

    The processes are those of the backend in use (:func:`moirs_gym.backends.current`: this
    machine's, or Ray actors). With ``workers=1`` on the local backend everything runs in this
    process. With ``workers="auto"`` on the local backend each batch goes to as many processes as pay
    for its size, the free cores and the run's ``evaluations`` if known
    (:func:`moirs_gym.workers.auto_workers`: one process, this one, for a GA population of 40 or a run
    of 3000 evaluations), the pool starting at the first batch that asks for more than one; on Ray,
    ``auto`` is one actor per CPU of the cluster (Ray is asked for to spread the work out). Results
    come back in input order and do not depend on the number of workers or the backend (each
    evaluation seeds itself from (design, task, seed)).
    """

    def __init__(
        self, workers: int | str = 1, settings: Settings | None = None, evaluations: int | None = None
    ) -> None:
        from moirs_gym import backends

        if workers != AUTO:  # not 0, -1 or 1.5 made 1 (more than the cores is the caller's choice: Ray)
            check_count(workers, "workers", 1, MAX_FORCED_WORKERS)
        self._backend = backends.current()
        self.settings = settings or Settings()
        local = self._backend.name == "local"
        self.auto, self.evaluations = workers == AUTO and local, evaluations
        if workers == AUTO and not local:
            workers = self._backend.cpus()
        self.workers = 1 if self.auto else int(workers)  # the processes evaluating (so far, for auto)
        here = local and self.workers == 1
        self._local = Evaluator(self.settings) if here else None  # builds no simulator until it evaluates
        self._pool = None
        if not here:
            self._start(self.workers)

    def _start(self, workers: int) -> None:
        # Local workers ignore Ctrl-C (this process terminates them) and die with this process.
        self._pool = self._backend.pool(workers, _init_worker, (self.settings,))
        self.workers = workers

    def map(self, designs: Sequence[Design], task: Task, seed: int = 0) -> list[Evaluation]:
        """Evaluate ``designs`` on ``task``, results in input order (the same with any number of workers)."""
        wanted = auto_workers(len(designs), self.evaluations) if self.auto else self.workers
        if wanted > 1 and self._pool is None:
            self._start(wanted)
        if self._local is not None and wanted == 1:  # for auto, also once a larger batch started the pool
            return self._local.evaluate_many(designs, task, seed)
        return self._pool.map(_work, [(d, task, seed) for d in designs])

    def close(self, terminate: bool = False) -> None:
        """Shut the workers down: wait for them, or (after an error or interrupt) terminate them."""
        if self._pool is not None:
            self._pool.close(terminate)
            self._pool = None
        if self._local is not None:
            self._local.close()

    def __enter__(self) -> EvaluatorPool:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        self.close(terminate=exc_type is not None)


def evaluate_many(
    designs: Iterable[Design], task: Task, seed: int = 0, workers: int | str = 1, settings: Settings | None = None
) -> list[Evaluation]:
    """Evaluate designs in a short-lived pool (keep an :class:`EvaluatorPool` to reuse processes)."""
    with EvaluatorPool(workers, settings) as pool:
        return pool.map(list(designs), task, seed)
