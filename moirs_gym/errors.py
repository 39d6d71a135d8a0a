"""The project's one error class for bad input: entry points print it as one line and exit 2.

Every error the package raises about what a user gave it (a composition, a task file, a flag, an
output folder, a policy file) derives from :class:`InputError`; anything else is a bug and keeps
its traceback. Entry points use :func:`run_main` so they all report the same way.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

EXIT_INPUT = 2  # argparse's status for bad usage; bad input values get the same
EXIT_INTERRUPTED = 130


class InputError(ValueError):
    """Bad input from the user; the message names the field (or flag, or file) and the value."""


def one_line(error: BaseException) -> str:
    """The error's message on one line (multi-line messages are joined)."""
    return " ".join(str(error).split())


def program_name(script: str, entry_point: str) -> str:
    """The name a tool gives itself in messages: ``entry_point`` when the user ran that console script,
    else ``script`` (``python train.py``, ``python -m ...``, a caller of ``main()``)."""
    return entry_point if Path(sys.argv[0]).name == entry_point else script


def run_main(prog: str, body: Callable[[], int]) -> int:
    """Run an entry point's ``body``; an :class:`InputError` or a file-system error becomes one line.

    ``OSError`` counts as input too: it is about a path the user named (an unwritable ``--out``, a
    full disk), and its message names the path.
    """
    try:
        return body()
    except InputError as e:
        print(f"{prog}: error: {one_line(e)}", file=sys.stderr)
        return EXIT_INPUT
    except OSError as e:
        print(f"{prog}: error: {one_line(e)}", file=sys.stderr)
        return EXIT_INPUT
