"""The compiled kernels (IK, collision broad phase): numba with its on-disk cache, and a notice on compiling.

:func:`kernel` is ``numba.njit(cache=True)``: numba stores the machine code beside the source
(``__pycache__``) or, when the package folder is read-only, in the user's cache folder
(``~/.cache/numba``; ``NUMBA_CACHE_DIR`` overrides both), so only the first process compiles. While a
kernel compiles (a cold cache, or the source changed) the process prints :data:`NOTICE` once on
stderr, so the first evaluation's wait is explained. :func:`warm_up` compiles or loads them in this
process: a command calls it before starting worker processes, which then load the cache instead of
each compiling (and saying so) at once.
"""

from __future__ import annotations

import functools
import sys

import numba
from numba.core import event

NOTICE = "moirs-gym: compiling the IK/collision kernels (first run only, ~30 s) ..."

_KERNELS: set = set()  # the dispatchers made by kernel()
_noticed = False


def kernel(fn=None, **options):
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
    from moirs_gym.design import Design
    from moirs_gym.evaluator import Evaluator
    from moirs_gym.task import TSL, Obstacle, Task

    task = Task(
        name="warm-up",
        tsls=(TSL((0.3, 0.0, 0.4)), TSL((0.0, 0.3, 0.4))),
        obstacles=(Obstacle(type="box", center=(0.6, 0.6, 0.1), size=(0.1, 0.1, 0.1)),),
    )
    evaluator = Evaluator()
    try:
        evaluator.evaluate(Design.parse("H1-H4(-45,S2)-H3(45,S2)"), task)
    finally:
        evaluator.close()
