"""The documented caps on what a command may be asked for, and the argparse types that enforce them.

Every entry point (``moirs-gym``, ``train.py``, ``evaluate.py``, ``scripts/``) checks its flags with
these before any work, so an absurd value is a one-line error instead of a hang, a crash or a
meaningless result. README "Limits" lists them; the task file's own limits are in :mod:`moirs_gym.task`
(docs/task-format.md).
"""

from __future__ import annotations

import argparse
import math
import os
import reprlib
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np

from moirs_gym.errors import InputError

SEED_LIMIT = 2**32  # seeds are 0 <= seed < 2**32: numpy's legacy seeding and OMPL take 32 bits
MAX_BUDGET = 1_000_000  # unique evaluations of one design run (a GA run of 3000 takes minutes)
MAX_POPULATION = 1000  # GA population / random-search block
MAX_GENERATIONS = 100_000
MAX_SAMPLES = 100_000  # best-of-K policy episodes
MAX_REFINE_ROUNDS = 20  # rounds of the screened generalist's beam search
MAX_N_TASKS = 10_000  # tasks of a distribution in one study (evaluate.py --n-tasks)
MAX_TIMESTEPS = 10**9  # train.py --timesteps
MAX_IMAGE_SIZE = 4096  # render --width / --height, pixels
MAX_POSES = 64  # render --q overlays
MAX_TIME_LIMIT = 3600.0  # verify --time-limit, seconds per segment
MAX_MIN_DOF_FACTOR = 100.0  # design --min-dof-factor: a design of fewer DoF may be this many times heavier
MAX_VERIFY_TOP = 50  # design --verify-top: the designs of a DoF a result keeps ranked (agents.common.RANKED is this)
MAX_PLANNING_CHECKS = 10**8  # verify --planning-checks, validity checks per segment (hours of planning)
MAX_FORCED_WORKERS = 256  # worker processes even with --force-workers (each holds an evaluator, ~250 MB)
MAX_SHOWN = 80  # characters of a bad value quoted in an error message


class _BoundedRepr(reprlib.Repr):
    """A few items and levels of a container, never the whole of it; any integer."""

    def repr_int(self, x: int, level: int) -> str:
        if x.bit_length() > 12_000:  # Python refuses to print more than 4300 digits
            return f"<an integer of {x.bit_length()} bits>"
        return super().repr_int(x, level)


_REPR = _BoundedRepr()
_REPR.maxstring = _REPR.maxother = _REPR.maxlong = MAX_SHOWN


def comma_items(text: str, flag: str) -> list[str]:
    """The items of a comma-separated option (``--agents ga,tpe``), each given once, none empty (a
    trailing comma is a typo, and a repeated item would count its runs twice)."""
    items = [v.strip() for v in text.split(",")]
    if "" in items:
        raise InputError(f"{flag} {shown(text)}: an empty item (a comma too many?)")
    repeated = next((v for i, v in enumerate(items) if v in items[:i]), None)
    if repeated is not None:
        raise InputError(f"{flag} {shown(text)}: {repeated} is given twice")
    return items


def shown(value: object) -> str:
    """``repr(value)`` cut to about :data:`MAX_SHOWN` characters: an error message never prints a huge value.

    Cheap for any value (a deeply nested list, a list of millions), unlike ``repr``.
    """
    text = _REPR.repr(value)
    return text if len(text) <= MAX_SHOWN else text[: MAX_SHOWN - 3] + "..."


def not_a_setting(where: str, section: str, key: object, allowed: Iterable[str]) -> str:
    """The message for a config key no setting has: ``key`` as typed when it is a short printable string
    (``ppo.n_step``), else :func:`shown` (a number, or text an error line should not print raw)."""
    plain = isinstance(key, str) and key.isprintable() and len(key) <= MAX_SHOWN
    return f"{where}: {section}.{key if plain else shown(key)} is not a setting; expected one of {', '.join(allowed)}"


def expected_integer(value: object, lo: int, hi: int | None = None, name: str | None = None) -> str:
    """The message for ``value`` that is not an integer in ``lo..hi`` (``>= lo`` without ``hi``), led by
    ``name`` when given (argparse leads with the option's name itself)."""
    bound = f"in {lo}..{hi}" if hi is not None else f">= {lo}"
    return f"{name + ': ' if name else ''}expected an integer {bound}, got {shown(value)}"


def int_range(lo: int, hi: int) -> Callable[[str], int]:
    """An argparse type: an integer in ``lo..hi``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {shown(text)}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(expected_integer(text, lo, hi))
        return value

    return parse


def parse_finite(text: str) -> float:
    """A finite float from ``text`` (raises ValueError for nan, inf and non-numbers)."""
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(text)
    return value


def finite_float(text: str) -> float:
    """An argparse type: any finite number (nan and inf are refused)."""
    try:
        return parse_finite(text)
    except (ValueError, OverflowError):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {shown(text)}") from None


def float_range(lo: float, hi: float) -> Callable[[str], float]:
    """An argparse type: a finite number in the interval (``lo``, ``hi``]."""

    def parse(text: str) -> float:
        value = finite_float(text)
        if not lo < value <= hi:
            raise argparse.ArgumentTypeError(f"expected a number in ({lo:g}, {hi:g}], got {shown(text)}")
        return value

    return parse


seed = int_range(0, SEED_LIMIT - 1)  # the argparse type of every --seed


def is_int(value: object) -> bool:
    """An integer (Python's or numpy's) and not a bool: True would pass as 1, 2.5 would be cut to 2."""
    return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)


def check_seed(value: object, name: str = "seed") -> int:
    """A seed of the Python API as the CLI's ``--seed`` takes it: an integer in 0..2**32-1 (InputError)."""
    if not (is_int(value) and 0 <= value < SEED_LIMIT):
        raise InputError(expected_integer(value, 0, SEED_LIMIT - 1, name))
    return int(value)


def check_count(value: object, name: str, minimum: int = 1, maximum: int | None = None) -> int:
    """A count of the Python API (a budget, a number of workers): an integer in ``minimum..maximum``, or
    a float without a fraction (``2e4``; 2.5 is refused, not cut to 2)."""
    whole = isinstance(value, float | np.floating) and float(value).is_integer()
    if not ((is_int(value) or whole) and value >= minimum and (maximum is None or value <= maximum)):
        raise InputError(expected_integer(value, minimum, maximum, name))
    return int(value)


def workers(text: str) -> int | str:
    """The argparse type of an evaluator ``--workers``: ``auto`` (as many as pay for each batch,
    :func:`moirs_gym.workers.auto_workers`) or a process count in 1..:data:`MAX_FORCED_WORKERS`."""
    from moirs_gym.workers import AUTO

    if text.strip().lower() == AUTO:
        return AUTO
    try:
        return int_range(1, MAX_FORCED_WORKERS)(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"expected auto or an integer in 1..{MAX_FORCED_WORKERS}, got {shown(text)}"
        ) from None


def check_workers(workers: int | str, flag: str, force: bool) -> None:
    """Refuse more worker processes than cores unless forced (each holds a simulator, ~250 MB).

    ``auto`` never asks for more than the cores.
    """
    cores = os.cpu_count() or 1
    if isinstance(workers, int) and workers > cores and not force:
        raise InputError(f"{flag} {workers}: more than this machine's {cores} cores; add --force-workers to insist")


def add_force_workers(parser: argparse.ArgumentParser, flag: str) -> None:
    """The ``--force-workers`` flag of a tool whose ``flag`` starts worker processes."""
    parser.add_argument(
        "--force-workers",
        action="store_true",
        help=f"allow {flag} above the number of cores (at most {MAX_FORCED_WORKERS})",
    )


def add_backend(parser: argparse.ArgumentParser, work: str) -> None:
    """The ``--backend`` flag of a tool whose ``work`` can run on Ray (:mod:`moirs_gym.backends` checks it)."""
    from moirs_gym.backends import BACKENDS, RAY_EXTRA

    parser.add_argument(
        "--backend",
        metavar="{" + ",".join(BACKENDS) + "}",
        help=f"local (default): {work} in this machine's processes; ray: on the Ray cluster at RAY_ADDRESS, else on "
        f"a local Ray with this machine's cores (needs the extra: {RAY_EXTRA}; docs/scale-out.md)",
    )


def add_trust_model(parser: argparse.ArgumentParser, flag: str) -> None:
    """The ``--trust-model`` flag of a tool that reads a policy file from ``flag``."""
    parser.add_argument(
        "--trust-model",
        action="store_true",
        help=f"let {flag} be a stable-baselines3 zip: loading one runs the code pickled in it, so only for a file "
        "whose source you trust",
    )


def trust_model_without(flag: str) -> str:
    """The error of ``--trust-model`` given without ``flag``, the file it would let be a stable-baselines3 zip."""
    return f"--trust-model lets {flag} be a stable-baselines3 zip: it needs {flag}"


def argv_text(argv: Sequence[object]) -> list[object]:
    """A list a caller built in Python (``main([...])``) with each path (``os.PathLike``) as its text."""
    return [os.fspath(a) if isinstance(a, os.PathLike) else a for a in argv]


def parse_argv(parser: argparse.ArgumentParser, argv: Sequence[object] | None) -> argparse.Namespace:
    """``parser.parse_args(argv)`` of a list a caller built in Python (``main([...])``): a path
    (``os.PathLike``) stands for its text (:func:`argv_text`), and any other item that is not a string is
    argparse's error naming it (argparse itself fails on one with a bare ``TypeError``, ``'int' object is
    not subscriptable``)."""
    if argv is not None:
        argv = argv_text(argv)
        for i, a in enumerate(argv):
            if not isinstance(a, str):
                parser.error(
                    f"item {i + 1} of the argument list is {shown(a)} ({type(a).__name__}), not a string: "
                    f"give {str(a)!r}, as a shell passes it"
                )
    return parser.parse_args(argv)


def add_version(parser: argparse.ArgumentParser) -> None:
    """``--version``: the installed moirs-gym's version (what every run records)."""
    import moirs_gym

    parser.add_argument("--version", action="version", version=f"%(prog)s {moirs_gym.__version__}")


def readable_file(path: Path, flag: str) -> Path:
    """``path`` if it is a readable file (a shipped file by its checkout path too: :func:`moirs_gym.data.shipped`),
    else an :class:`InputError` naming ``flag``."""
    from moirs_gym.data import shipped

    path = shipped(path)
    named = str(path) if len(str(path)) <= MAX_SHOWN else shown(str(path))  # a page-long name, cut
    if not os.path.isfile(path):  # os.path's: a name too long for the file system is no such file, not an OSError
        raise InputError(f"{flag} {named}: no such file")
    if not os.access(path, os.R_OK):
        raise InputError(f"{flag} {named}: not readable")
    return path
