"""torch's intra-op threads, and numpy's BLAS threads, for the processes that train or run a network
(a policy, the surrogate)."""

from __future__ import annotations

import contextlib
import functools
import os
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

from moirs_gym.errors import InputError
from moirs_gym.limits import expected_integer

# torch's intra-op threads in a process that trains or runs a policy. One: on these small networks a
# second thread only fights the env processes and the evaluator for the cores (docs/ppo.md "Threads",
# measured with benchmarks/bench_threads.py); the variable (or train.py --torch-threads) overrides it.
DEFAULT_TORCH_THREADS = 1
TORCH_THREADS_VARIABLE = "MOIRS_GYM_TORCH_THREADS"
MAX_TORCH_THREADS = 64
R = TypeVar("R")


def torch_thread_count(threads: int | None = None) -> int:
    """``threads``, else ``$MOIRS_GYM_TORCH_THREADS``, else :data:`DEFAULT_TORCH_THREADS` (InputError if bad)."""
    if threads is None:
        text = os.environ.get(TORCH_THREADS_VARIABLE, "").strip()
        if not text:
            return DEFAULT_TORCH_THREADS
        try:
            threads = int(text)
        except ValueError:
            threads = 0
        if not 1 <= threads <= MAX_TORCH_THREADS:
            raise InputError(expected_integer(text, 1, MAX_TORCH_THREADS, TORCH_THREADS_VARIABLE))
    return threads


def set_torch_threads(threads: int | None = None) -> int:
    """Give torch :func:`torch_thread_count` intra-op threads in this process; returns the count."""
    import torch

    count = torch_thread_count(threads)
    torch.set_num_threads(count)
    return count


@contextlib.contextmanager
def torch_threads(threads: int | None = None) -> Iterator[int]:
    """:func:`set_torch_threads` for the block, then back to the process's count (a designer called as a library)."""
    import torch

    before = torch.get_num_threads()
    try:
        yield set_torch_threads(threads)
    finally:
        torch.set_num_threads(before)


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """numpy's BLAS at one thread for the block. The surrogate's screen is small matrix products
    (agents/surrogate.py, in numpy): with OpenBLAS's thread per core, two GA processes at once ran
    3.1 x slower (docs/ppo.md "Threads")."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield


def with_torch_threads(designer: Callable[..., R]) -> Callable[..., R]:
    """Run a designer with :func:`torch_threads` (the default count) and :func:`one_blas_thread`."""

    @functools.wraps(designer)
    def run(*args: Any, **kwargs: Any) -> R:
        with torch_threads(), one_blas_thread():
            return designer(*args, **kwargs)

    return run
