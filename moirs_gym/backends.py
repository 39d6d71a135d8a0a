"""Where a tool's parallel work runs: this machine's processes (``local``) or a Ray cluster (``ray``).

``moirs-gym design`` (its evaluator pool), ``evaluate.py`` (the runs of a study), ``train.py --seeds``
(one training run per seed) and ``scripts/make_references.py`` (the GA runs) take ``--backend``
(:func:`moirs_gym.limits.add_backend`). Each gets a :class:`Backend` from :func:`get` and runs its
work through one interface, :class:`Pool`, so no tool has Ray code of its own:

- :meth:`Pool.map`: the results in input order (a GA population);
- :meth:`Pool.as_completed`: ``(index, result)`` as each item finishes (a study journals each run).

``local`` runs in :func:`moirs_gym.workers.pool` processes (they ignore Ctrl-C and die with this
process), or in this process for one worker. ``ray`` (the optional extra, ``pip install
"moirs-gym[ray]"``) joins the cluster at ``RAY_ADDRESS`` when it is set, else starts a local Ray
with this machine's cores, no dashboard and a small object store, once per process. A pool with an
initializer (the evaluators, each holding a PyBullet client) is a set of Ray actors; one without is
one Ray task per item. Results do not depend on the backend: every item carries its own seed.
docs/scale-out.md has the commands and the measured overhead.

Bad input is one line (:class:`BackendError`): an unknown backend, Ray not installed, an unreachable
``RAY_ADDRESS``, more workers than the cluster's CPUs without ``--force-workers``.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import socket
import sys
import threading
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

from moirs_gym.errors import InputError, one_line

BACKENDS = ("local", "ray")
RAY_EXTRA = 'pip install "moirs-gym[ray]"'
RAY_OBJECT_STORE = 100 * 2**20  # bytes, a local Ray's: items and results are small (Ray's floor is 75 MiB)
CONNECT_TIMEOUT = 5.0  # seconds to reach RAY_ADDRESS; Ray itself retries an unreachable one for minutes


class BackendError(InputError):
    """A backend that cannot be used: unknown, not installed, unreachable, or too small for the request."""


class Pool:
    """Workers that run a function over items; :meth:`close` (or ``with``) ends them.

    The function is a module-level Python function (what a process pool pickles and Ray runs remotely).
    """

    workers: int

    def map(self, fn: Callable, items: Sequence) -> list:
        """``[fn(x) for x in items]``, computed by the workers."""
        results: list = [None] * len(items)
        for i, result in self.as_completed(fn, items):
            results[i] = result
        return results

    def as_completed(self, fn: Callable, items: Sequence) -> Iterator[tuple[int, Any]]:
        """``(i, fn(items[i]))`` for every item, in the order they finish."""
        raise NotImplementedError

    def close(self, terminate: bool = False) -> None:
        """End the workers: after the work, or (``terminate``: an error or Ctrl-C) at once."""

    def __enter__(self) -> Pool:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        self.close(terminate=exc_type is not None)


def _chunksize(n: int, workers: int) -> int:
    return max(1, n // (4 * workers))  # a few chunks per worker: balanced, few round trips


class WorkerDied(ChildProcessError):
    """A local worker process died under a pool (e.g. killed for memory): the work it held is lost."""


def _died(processes: Iterable[Any]) -> WorkerDied:
    """The error for a broken pool, told by how its workers ended: a worker that exited with an error
    status failed to start or work (the executor then ends the others by signal), else one was killed."""
    codes = []
    for process in processes:
        process.join(timeout=1.0)  # reaps a worker that has just ended, so its exit status is known
        codes.append(process.exitcode)
    exited = [c for c in codes if c is not None and c > 0]
    if exited:
        return WorkerDied(
            f"a worker process exited with status {exited[0]}: its work is lost, so the run stops here (workers "
            "are spawned and import the main script again: a script that evaluates in a pool at its top level "
            "needs `if __name__ == '__main__':`)"
        )
    return WorkerDied(
        "a worker process died (killed, e.g. by the out-of-memory killer): its work is lost, so the run stops here"
    )


class LocalPool(Pool):
    """``workers`` spawned processes (:func:`moirs_gym.workers.pool`), or this process for one.

    A worker that dies fails the call at once with :class:`WorkerDied` (the executor's
    ``BrokenProcessPool``), where a ``multiprocessing.Pool`` would wait forever for the lost item.
    """

    def __init__(self, workers: int, initializer: Callable | None = None, initargs: tuple = ()) -> None:
        self.workers = workers
        self._pool = None
        self._workers: dict[int, Any] = {}  # pid -> process, as the executor started them
        if workers == 1:
            if initializer is not None:
                initializer(*initargs)
            return
        from moirs_gym.jit import warm_up
        from moirs_gym.workers import pool

        warm_up()  # compile here once (saying so), so the workers load the kernels from the cache
        self._pool = pool(workers, initializer, initargs)

    def _note_workers(self) -> None:
        """Remember the executor's processes (started on submission; it forgets one that died), so a
        broken pool can tell how they ended."""
        self._workers.update(getattr(self._pool, "_processes", None) or {})

    def map(self, fn: Callable, items: Sequence) -> list:
        """``[fn(x) for x in items]``, in chunks over the processes; a dead worker raises :class:`WorkerDied`."""
        if self._pool is None:
            return [fn(x) for x in items]
        from concurrent.futures.process import BrokenProcessPool

        try:
            results = self._pool.map(fn, items, chunksize=_chunksize(len(items), self.workers))
            self._note_workers()
            return list(results)
        except BrokenProcessPool:
            raise _died(self._workers.values()) from None

    def as_completed(self, fn: Callable, items: Sequence) -> Iterator[tuple[int, Any]]:
        """``(i, fn(items[i]))`` as each finishes; leaving early cancels the items not yet started."""
        if self._pool is None:
            yield from ((i, fn(x)) for i, x in enumerate(items))
            return
        from concurrent.futures import as_completed
        from concurrent.futures.process import BrokenProcessPool

        futures = {self._pool.submit(fn, x): i for i, x in enumerate(items)}
        self._note_workers()
        try:
            for future in as_completed(futures):
                yield futures[future], future.result()
        except BrokenProcessPool:
            raise _died(self._workers.values()) from None
        finally:
            for future in futures:  # an early exit (an error, Ctrl-C, the caller stopping): the rest never start
                future.cancel()

    def close(self, terminate: bool = False) -> None:
        """Shut the processes down: after their work, or (``terminate``) killed at once."""
        if self._pool is not None:
            if terminate:
                # The executor cannot stop running work (Python 3.14 adds terminate_workers): end its
                # processes (the private table of them), then let it wind down.
                for process in list(getattr(self._pool, "_processes", {}).values()):
                    process.kill()
            self._pool.shutdown(wait=True, cancel_futures=terminate)
            self._pool = None


class _Actor:
    """A Ray actor's state: what ``initializer`` set up in its process (e.g. an evaluator)."""

    def __init__(self, initializer: Callable, initargs: tuple) -> None:
        initializer(*initargs)

    def run(self, fn: Callable, chunk: list) -> list:
        return [fn(x) for x in chunk]


def _shippable(fn: Callable) -> None:
    """Let Ray workers unpickle ``fn``: a function of a script (``evaluate.py``, ``scripts/``) imported as a
    top-level module is not importable in them, so its module is sent by value, as ``__main__``'s is."""
    import ray

    module = sys.modules.get(fn.__module__)
    if module is not None and fn.__module__ != "__main__" and not module.__package__:
        ray.cloudpickle.register_pickle_by_value(module)


def _lost_errors(ray: Any) -> tuple[type[BaseException], ...]:
    """What ``ray.get`` raises when the process or node running an item is gone (not the item's own error)."""
    x = ray.exceptions
    # Ray's memory monitor kills a task (max_retries=0) as OutOfMemoryError, and a node whose raylet died
    # (the cluster stopped, the machine lost) fails its work as LocalRayletDiedError / NodeDiedError.
    return (x.RayActorError, x.WorkerCrashedError, x.OutOfMemoryError, x.LocalRayletDiedError, x.NodeDiedError)


def _why_lost(error: BaseException) -> str:
    name = type(error).__name__
    if name == "OutOfMemoryError":
        return "killed by Ray's memory monitor, its node low on memory"
    if name in ("LocalRayletDiedError", "NodeDiedError"):
        return "its node's Ray stopped: the raylet died, or the cluster was stopped"
    return "killed, or out of memory"


class RayPool(Pool):
    """``workers`` Ray actors (with an initializer), or at most ``workers`` Ray tasks at a time (without);
    each asks Ray for ``cpus`` CPUs, so Ray places them where the cores are free."""

    def __init__(
        self, workers: int, initializer: Callable | None = None, initargs: tuple = (), cpus: float = 1
    ) -> None:
        import ray

        self.workers, self.cpus = workers, cpus
        self._pending: dict = {}  # in-flight object ref -> (chunk start, the actor running it or None)
        self._actors = []
        self._remote: dict[Callable, Any] = {}  # fn -> its Ray remote function, made once (a worker keeps its state)
        if initializer is not None:
            _shippable(initializer)
            actor = ray.remote(_Actor).options(num_cpus=cpus)
            self._actors = [actor.remote(initializer, initargs) for _ in range(workers)]

    def _submit(self, fn: Callable, start: int, chunk: list, actor: Any) -> None:
        if actor is not None:
            ref = actor.run.remote(fn, chunk)
        else:
            if fn not in self._remote:
                import ray

                _shippable(fn)
                # Not retried: a retry would write again into a killed seed's half-written run folder,
                # and one killed by Ray's memory monitor would be retried without end; a death is
                # WorkerDied, as a local worker's, and a rerun continues a study.
                self._remote[fn] = ray.remote(fn).options(num_cpus=self.cpus, max_retries=0)
            ref = self._remote[fn].remote(chunk[0])
        self._pending[ref] = (start, actor)

    def _chunks(self, fn: Callable, items: Sequence, size: int) -> Iterator[tuple[int, list]]:
        """(start, results of items[start:start + size]) for every chunk, as they finish."""
        import ray

        queue = ((s, list(items[s : s + size])) for s in range(0, len(items), size))
        slots = list(self._actors) or [None] * self.workers
        try:
            for actor in slots:
                chunk = next(queue, None)
                if chunk is not None:
                    self._submit(fn, *chunk, actor)
            while self._pending:
                (ref,), _ = ray.wait(list(self._pending), num_returns=1)
                start, actor = self._pending.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayTaskError as e:  # the worker's own exception, the remote traceback kept
                    cause = getattr(e, "cause", None)
                    if isinstance(cause, BaseException):
                        raise cause from e
                    raise
                except _lost_errors(ray) as e:
                    raise WorkerDied(  # as a local worker's death: one line, not Ray's traceback
                        f"a Ray worker died ({type(e).__name__}: {_why_lost(e)}); the work it held is lost"
                    ) from None
                chunk = next(queue, None)
                if chunk is not None:
                    self._submit(fn, *chunk, actor)
                yield start, result if actor is not None else [result]
        except BaseException:
            self.close(terminate=True)
            raise

    def map(self, fn: Callable, items: Sequence) -> list:
        """``[fn(x) for x in items]``: chunks over the actors, or one Ray task per item without them."""
        results: list = [None] * len(items)
        size = _chunksize(len(items), self.workers) if self._actors else 1
        for start, chunk in self._chunks(fn, items, size):
            results[start : start + len(chunk)] = chunk
        return results

    def as_completed(self, fn: Callable, items: Sequence) -> Iterator[tuple[int, Any]]:
        """``(i, fn(items[i]))`` for every item, one per call, in the order they finish."""
        for start, (result,) in self._chunks(fn, items, 1):
            yield start, result

    def close(self, terminate: bool = False) -> None:
        """Kill the actors; with ``terminate`` also cancel the tasks still running."""
        import ray

        if terminate:
            for ref, (_, actor) in self._pending.items():
                if actor is None:  # an actor's call ends with the actor
                    ray.cancel(ref, force=True)
        self._pending.clear()
        for actor in self._actors:
            ray.kill(actor)
        self._actors = []


class Backend:
    """Where work runs: :meth:`pool` makes the workers, :meth:`cpus` says how many fit."""

    name = "local"

    def cpus(self) -> int:
        """CPUs the work can use at once: this machine's cores."""
        return os.cpu_count() or 1

    def largest_node(self) -> int:
        """CPUs of the largest machine: one task that asks for more can never start."""
        return self.cpus()

    def check_workers(self, workers: int | str, flag: str, force: bool) -> None:
        """Refuse more workers than :meth:`cpus` unless forced (each holds a simulator, ~250 MB; auto never does)."""
        from moirs_gym.limits import check_workers

        check_workers(workers, flag, force)

    def pool(self, workers: int, initializer: Callable | None = None, initargs: tuple = (), cpus: int = 1) -> Pool:
        """``workers`` workers that run ``initializer(*initargs)`` first (on Ray each asks for ``cpus`` CPUs)."""
        return LocalPool(workers, initializer, initargs)


class RayBackend(Backend):
    """The Ray cluster this process joined (or the local Ray it started)."""

    name = "ray"

    def cpus(self) -> int:
        """CPUs of the whole Ray cluster."""
        import ray

        return int(ray.cluster_resources().get("CPU", 0))

    def node_cpus(self) -> list[float]:
        """CPUs of each live node of the cluster (an actor must fit on one node)."""
        import ray

        return [n["Resources"].get("CPU", 0) for n in ray.nodes() if n["Alive"]]

    def largest_node(self) -> int:
        """CPUs of the cluster's largest live node: a task that asks for more never starts."""
        return int(max(self.node_cpus(), default=0))

    def check_workers(self, workers: int | str, flag: str, force: bool) -> None:
        """Refuse more workers than the cluster's CPUs unless forced (auto asks for as many as it has)."""
        cpus = self.cpus()
        if isinstance(workers, int) and workers > cpus and not force:  # auto: the cluster's CPUs
            raise BackendError(
                f"{flag} {workers}: more than the Ray cluster's {cpus} CPUs; add --force-workers to insist"
            )

    def pool(self, workers: int, initializer: Callable | None = None, initargs: tuple = (), cpus: int = 1) -> Pool:
        """A :class:`RayPool`, each worker's CPUs capped so that it fits on a node (and all actors fit at once)."""
        from moirs_gym.jit import warm_up

        warm_up()  # the workers on this machine load the kernels from the cache instead of compiling at once
        cpus = min(cpus, max(self.largest_node(), 1))
        if initializer is not None:  # actors hold their CPUs: more than fit (--force-workers) share them
            cpus = min(cpus, actor_share(self.node_cpus(), workers))
        return RayPool(workers, initializer, initargs, cpus)


def actor_share(node_cpus: Sequence[float], workers: int) -> float:
    """The most CPUs each of ``workers`` actors can ask for so that all of them fit on the nodes at once.

    An actor sits on one node: a share of the cluster's total (0.75 of 3 CPUs for 4 actors) can fit no
    node's rest (2 + 1 CPUs hold two such actors and one), and the last actor would wait forever.
    """

    def fits(share: float) -> bool:
        return sum(math.floor(c / share + 1e-9) for c in node_cpus) >= workers

    # Rounded down to Ray's resource precision (1e-4), so that k shares never exceed a node's CPUs.
    shares = [math.floor(c / k * 1e4) / 1e4 for c in node_cpus if c > 0 for k in range(1, workers + 1)]
    return max((x for x in shares if x > 0 and fits(x)), default=1.0)


# The start of an HTTP/2 connection (RFC 9113 3.4): a client's preface and empty SETTINGS frame, which a
# gRPC server such as Ray's GCS answers with a SETTINGS frame of its own (frame type 4, the 4th byte).
_HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"


def _not_grpc(sock: socket.socket) -> bool:
    """Whether the server on ``sock`` answers an HTTP/2 preface with anything but SETTINGS (or hangs up):
    another service (a web server, Redis), where ``ray.init`` would retry for minutes. Silence is no answer."""
    try:
        sock.sendall(_HTTP2_PREFACE)
        reply = sock.recv(9)
    except TimeoutError:
        return False  # a slow server: Ray's own connection tells
    except OSError:
        return True
    return len(reply) < 4 or reply[3] != 4


def _check_reachable(address: str) -> None:
    """A ``host:port`` (or ``ray://host:port``) that accepts a connection and speaks gRPC, else a
    :class:`BackendError`.

    ``ray.init`` retries for minutes an address where nothing listens, or where another service does; this
    fails in seconds.
    """
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit() or "://" in hostport:
        return  # "auto", or a form Ray parses and reports itself
    tls = os.environ.get("RAY_USE_TLS", "0").lower() in ("1", "true")  # its gRPC starts with a TLS handshake
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT) as sock:
            other = not tls and _not_grpc(sock)
    except OSError as e:
        raise BackendError(
            f"RAY_ADDRESS {address}: no Ray cluster reachable there ({one_line(e) or type(e).__name__}); start one "
            "with `ray start --head`, or unset RAY_ADDRESS to start a local Ray"
        ) from None
    if other:
        raise BackendError(
            f"RAY_ADDRESS {address}: no Ray cluster there (something else listens: it does not answer as Ray's "
            "GCS does); give the port `ray start --head` printed, or unset RAY_ADDRESS to start a local Ray"
        )


def _init(**kwargs: Any) -> None:
    """``ray.init``, keeping the command's SIGTERM handler (:func:`moirs_gym.errors.run_main`: as Ctrl-C, so
    Ray's tasks are cancelled and the line says how to go on). Ray sets its own, which exits at once (1,
    or the signal's number) with a crash report of its C++ core and no word of what was kept."""
    import ray

    main = threading.current_thread() is threading.main_thread()
    previous = signal.getsignal(signal.SIGTERM) if main else None
    try:
        ray.init(**kwargs)
    finally:
        if callable(previous):  # a Python handler; else Ray's is the only one that stops its local Ray
            signal.signal(signal.SIGTERM, previous)


def _connect_ray() -> None:
    """Join ``RAY_ADDRESS``, or start a local Ray with this machine's cores; nothing if already connected."""
    try:
        import ray
    except ImportError:
        raise BackendError(f"--backend ray: Ray is not installed; install the extra: {RAY_EXTRA}") from None
    if ray.is_initialized():  # joined before in this process (or a test's own local Ray)
        return
    address = os.environ.get("RAY_ADDRESS", "").strip()
    if not address:
        _init(
            address="local",  # not a cluster `ray start` left running on this machine
            num_cpus=os.cpu_count() or 1,
            include_dashboard=False,
            object_store_memory=RAY_OBJECT_STORE,
            logging_level="ERROR",  # Ray's start-up notices are not the command's output
        )
        return
    _check_reachable(address)
    try:
        _init(address=address, logging_level="ERROR")
    except (ConnectionError, ValueError, RuntimeError) as e:  # what ray.init raises for the address
        why = one_line(e)
        refused = type(e).__name__ == "AuthenticationError" or any(w in why.lower() for w in ("auth", "token"))
        hint = "; a cluster with token authentication also needs RAY_AUTH_MODE=token and its token here"
        raise BackendError(
            f"RAY_ADDRESS {address}: cannot join the Ray cluster ({why}){hint if refused else ''} (docs/scale-out.md)"
        ) from None


def get(name: str | None) -> Backend:
    """The backend ``name`` (None: ``local``), connected: for ``ray``, Ray is joined or started now."""
    name = "local" if name is None else name
    if name not in BACKENDS:
        from moirs_gym.limits import shown

        raise BackendError(f"--backend {shown(name)}: unknown; expected one of {', '.join(BACKENDS)}")
    if name == "local":
        return Backend()
    _connect_ray()
    return RayBackend()


_CURRENT: Backend = Backend()  # where this process's evaluator pools run (moirs_gym.evaluator.EvaluatorPool)


def current() -> Backend:
    """The backend evaluator pools use: ``local`` unless a command chose another (:func:`using`)."""
    return _CURRENT


@contextlib.contextmanager
def using(backend: Backend) -> Iterator[Backend]:
    """Run the evaluator pools made inside the block on ``backend`` (``moirs-gym design --backend``).

    Process-wide, as Ray's connection is; a Ray worker's own pools stay local.
    """
    global _CURRENT
    previous, _CURRENT = _CURRENT, backend
    try:
        yield backend
    finally:
        _CURRENT = previous
