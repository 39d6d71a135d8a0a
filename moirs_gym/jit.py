"""The compiled kernels (IK, collision broad phase): numba with its on-disk cache, and a notice on compiling.

:func:`kernel` is ``numba.njit(cache=True)``, its machine code kept in the user's cache folder
(:func:`cache_dir`: ``$XDG_CACHE_HOME/moirs-gym/numba``, by default ``~/.cache/moirs-gym/numba``;
``NUMBA_CACHE_DIR`` overrides it), never in the installed package, so only the first process compiles. While a
kernel compiles (a cold cache, or the source changed) the process prints :data:`NOTICE` once on
stderr, so the first evaluation's wait is explained. :func:`warm_up` compiles or loads them in this
process: a command calls it before starting worker processes, which then load the cache instead of
each compiling (and saying so) at once.
"""

from __future__ import annotations

import atexit
import functools
import os
import shutil
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numba
from numba.core import event


def cache_dir() -> str:
    """The folder numba caches our kernels in: the user's cache folder if it can be written, else a
    temporary folder of this process and its workers (each run compiles again, but runs).

    Not beside the source, numba's default: that writes into an installed package (which
    ``pip uninstall`` then leaves behind) and fails where the package and the home folder are read-only.
    """
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    try:
        # A relative XDG_CACHE_HOME is invalid (the XDG spec: ignore it); it made a cache in the current folder.
        base = (Path(xdg) if os.path.isabs(xdg) else Path.home() / ".cache") / "moirs-gym" / "numba"
        base.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=base):
            return str(base)
    except (OSError, RuntimeError):  # RuntimeError: no home folder to be found
        path = tempfile.mkdtemp(prefix="moirs-gym-numba-")
        atexit.register(shutil.rmtree, path, ignore_errors=True)
        os.environ["NUMBA_CACHE_DIR"] = path  # spawned workers load what this process compiles
        return path


if not numba.config.CACHE_DIR:  # NUMBA_CACHE_DIR (read when numba was imported) wins
    numba.config.CACHE_DIR = cache_dir()

NOTICE = "moirs-gym: compiling the IK/collision kernels (first run only, ~30 s) ..."

_KERNELS: set = set()  # the dispatchers made by kernel()
_noticed = False


def kernel(fn: Callable | None = None, **options: Any) -> Callable:
    """``numba.njit(cache=True, **options)``, as a bare decorator or with options."""
    if fn is None:
        return functools.partial(kernel, **options)
    dispatcher = numba.njit(cache=True, **options)(fn)
    _KERNELS.add(dispatcher)
    return dispatcher


class _Notice(event.Listener):
    """Prints NOTICE when the first of our kernels starts compiling (numba fires no event on a cache hit)."""

    def on_start(self, ev: event.Event) -> None:
        global _noticed
        if not _noticed and ev.data["dispatcher"] in _KERNELS:
            from tqdm import tqdm  # writes around a progress bar the command may be showing

            _noticed = True
            tqdm.write(NOTICE, sys.stderr)

    def on_end(self, ev: event.Event) -> None:
        pass


event.register("numba:compile", _Notice())


@functools.cache
def warm_up() -> None:
    """Compile (or load from the cache) every kernel with the types the evaluator uses: one tiny evaluation."""
    from moirs_gym.design import Design, all_genes, can_append, can_stop
    from moirs_gym.evaluator import Evaluator
    from moirs_gym.task import TSL, Obstacle, Task

    task = Task(
        name="warm-up",
        tsls=(TSL((0.3, 0.0, 0.4)), TSL((0.0, 0.3, 0.4))),
        obstacles=(Obstacle(type="box", center=(0.6, 0.6, 0.1), size=(0.1, 0.1, 0.1)),),
    )
    # Any design compiles the same kernels: the library's first valid one, as a fixed one may not be in it.
    genes, prefix = all_genes(), ()
    while not can_stop(prefix):
        prefix = (*prefix, next(g for g in genes if can_append(prefix, g)))
    evaluator = Evaluator()
    try:
        evaluator.evaluate(Design(prefix), task)
    finally:
        evaluator.close()
