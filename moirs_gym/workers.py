"""Worker process pools that leave nothing behind, and how many workers pay (``--workers auto``).

Every process pool of the package (the local backend of :mod:`moirs_gym.backends`: the evaluator's,
``evaluate.py --jobs``, ``make_references.py --workers``) comes from :func:`pool`:

- workers start with SIGINT ignored (a spawned process keeps an ignored signal). Ctrl-C reaches the
  whole foreground process group; only the parent handles it, then terminates the pool. A worker
  interrupted mid-task would print a traceback of its own.
- a worker that dies fails the work it held at once (``BrokenProcessPool``), instead of a hang.
- on Linux each worker asks the kernel for SIGKILL when its parent dies (``prctl(PR_SET_PDEATHSIG)``),
  so a parent killed with SIGKILL, which runs no cleanup, leaves no orphan workers computing on.

``train.py``'s env processes (stable-baselines3's ``SubprocVecEnv``) come from SB3; :func:`quiet_env_workers`
has them end quietly when train.py is gone.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing as mp
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
AUTO = "auto"  # --workers auto: auto_workers() per batch
# When a pool of evaluator processes pays (benchmarks/bench_workers.py; docs/evaluator.md, "Workers"):
# a batch must hold this many designs per worker, or the pool's traffic per batch (pickled designs and
# evaluations, ~5 kB each) costs more than a second core saves; ...
DESIGNS_PER_WORKER = 100
# ... and the run must hold this many evaluations, or the pool's start-up (~5 s: each worker imports
# the package and loads the kernels) costs more than it can save (at most half of ~1 ms an evaluation).
POOL_EVALUATIONS = 10_000


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity, else the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def free_cores(cores: int | None = None) -> int:
    """The available cores that other processes leave idle (by the 1-minute load average, which
    counts this process too), at least 1."""
    cores = available_cores() if cores is None else cores
    try:
        load = os.getloadavg()[0]
    except OSError:  # no load average here
        return cores
    return max(1, min(cores, round(cores + 1 - load)))


def auto_workers(batch: int, evaluations: int | None = None, cores: int | None = None) -> int:
    """The evaluator processes that evaluate a batch of ``batch`` designs fastest, in a run of about
    ``evaluations`` (None: unknown, taken as enough): one per :data:`DESIGNS_PER_WORKER` designs of
    the batch, at most the :func:`free_cores` (or ``cores``), and 1 for runs under :data:`POOL_EVALUATIONS`."""
    if evaluations is not None and evaluations < POOL_EVALUATIONS:
        return 1
    cores = free_cores() if cores is None else cores
    return max(1, min(cores, batch // DESIGNS_PER_WORKER))


# Runs side by side pay once they hold this many evaluations in all (benchmarks/bench_runs.py, II-B, idle
# 2-core machine: 2 GA runs of 500 0.66x the time in one process, of 1500 1.14x, of 3000 1.48x; 4 of 3000
# 1.71x): a worker process's start-up (~2 s) against a whole run's work, not one batch's as for evaluators.
RUN_POOL_EVALUATIONS = 3000


def auto_runs(runs: int, evaluations: int, cores: int | None = None) -> int:
    """The processes for ``runs`` independent design runs of ``evaluations`` each: one a run, at most the
    :func:`free_cores` (or ``cores``), and 1 when all of them hold under :data:`RUN_POOL_EVALUATIONS`."""
    if runs * evaluations < RUN_POOL_EVALUATIONS:
        return 1
    cores = free_cores() if cores is None else cores
    return max(1, min(cores, runs))


def die_with_parent(parent: int) -> None:
    """Have this process killed when ``parent`` (the process that started it) dies; exit if it has already."""
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)


def _init(parent: int, initializer: Callable | None, initargs: tuple) -> None:
    die_with_parent(parent)
    if initializer is not None:
        initializer(*initargs)


def pool(processes: int, initializer: Callable | None = None, initargs: tuple = ()) -> ProcessPoolExecutor:
    """A spawn-context executor of ``processes`` workers that ignore SIGINT and die with this process.

    An executor, not a ``multiprocessing.Pool``: when a worker dies (killed for memory, say) its
    futures fail with ``BrokenProcessPool`` at once, where a ``Pool`` starts another worker and waits
    forever for the lost item. Its workers are started here, with SIGINT ignored (a spawned process
    keeps an ignored signal), from the calling thread, which must outlive the pool (the death signal
    follows the creating thread), such as the main thread.
    """
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        executor = ProcessPoolExecutor(
            processes, mp.get_context("spawn"), initializer=_init, initargs=(os.getpid(), initializer, initargs)
        )
        for _ in range(processes):  # each submit starts a worker while none is idle: all of them now
            executor.submit(int)
        return executor
    finally:
        if main:
            signal.signal(signal.SIGINT, previous)


def _env_worker(remote: object, parent_remote: object, env_fn_wrapper: object) -> None:
    from stable_baselines3.common.vec_env import subproc_vec_env

    # The pipe's one peer is the training process: killed (SIGKILL runs no cleanup), it resets the pipe
    # under a recv or breaks it under a send; SB3 ends quietly only on EOFError.
    with contextlib.suppress(ConnectionResetError, BrokenPipeError, EOFError):
        # SB3's own loop here: quiet_env_workers swaps it only in the process that starts the env
        # processes, which forkserver (or spawn) starts afresh.
        subproc_vec_env._worker(remote, parent_remote, env_fn_wrapper)


@contextlib.contextmanager
def quiet_env_workers() -> Iterator[None]:
    """While a ``SubprocVecEnv(..., start_method="forkserver")`` is made: its env processes, whose pipe to
    this process breaks when this process dies, end without a traceback on the terminal."""
    from stable_baselines3.common.vec_env import subproc_vec_env

    own = subproc_vec_env._worker
    subproc_vec_env._worker = _env_worker  # SubprocVecEnv.__init__ names its process target by this global
    try:
        yield
    finally:
        subproc_vec_env._worker = own
