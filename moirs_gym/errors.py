"""The project's one error class for bad input: entry points print it as one line and exit 2.

Every error the package raises about what a user gave it (a composition, a task file, a flag, an
output folder, a policy file) derives from :class:`InputError`; anything else is a bug and keeps
its traceback. Entry points use :func:`run_main` so they all report the same way.
"""

from __future__ import annotations

import errno
import os
import re
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path

EXIT_INPUT = 2  # argparse's status for bad usage; bad input values get the same
EXIT_INTERRUPTED = 130
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE, as a shell reports a command whose reader went away (`| head`)


class InputError(ValueError):
    """Bad input from the user; the message names the field (or flag, or file) and the value."""


def one_line(error: BaseException) -> str:
    """The error's message on one line (multi-line messages are joined)."""
    return " ".join(str(error).split())


def program_name(script: str, entry_point: str) -> str:
    """The name a tool gives itself in messages: ``entry_point`` when the user ran that console script,
    else ``script`` (``python train.py``, ``python -m ...``, a caller of ``main()``)."""
    return entry_point if Path(sys.argv[0]).name == entry_point else script


def typed_command(script: str, entry_point: str, argv: Sequence[str] | None = None) -> str | None:
    """The command line a result records, as the user typed it: ``moirs-gym-train ...``, ``python -m
    moirs_gym.tools.train ...`` or ``python train.py ...`` (the script's name only: records hold no local
    path); ``main(argv)`` called from Python as that call, ``train.main([...]) in SCRIPT``. None for
    another program that runs the tool's functions itself."""
    name, orig = Path(sys.argv[0]).name, getattr(sys, "orig_argv", [])
    head = orig[: len(orig) - len(sys.argv) + 1]  # python and its options, without the program's arguments
    module = head[-1] if head[-2:-1] == ["-m"] and sys.argv[0] != "-m" else None  # python -m MODULE
    if argv is not None:
        where = {"-c": "python -c", "": "an interactive python"}.get(sys.argv[0], name)
        return f"{Path(script).stem}.main({list(argv)!r}) in {where if module is None else f'python -m {module}'}"
    if name == entry_point:
        typed = [entry_point]
    elif module is not None:
        typed = ["python", "-m", module]
    elif name == script:
        typed = ["python", script]
    else:
        return None
    return " ".join([*typed, *sys.argv[1:]])


class _Flag:
    """A flag a signal handler may set. (A ``threading.Event`` takes a lock in ``set`` and ``clear``: a Ctrl-C
    whose handler ran while the main thread held it, in ``clear`` or in a first Ctrl-C's ``set``, waited for
    it forever, and so did every later Ctrl-C or SIGTERM.)"""

    def __init__(self) -> None:
        self._on = False

    def set(self) -> None:
        self._on = True

    def clear(self) -> None:
        self._on = False

    def is_set(self) -> bool:
        return self._on


_ctrl_c = _Flag()  # set by Ctrl-C during run_main's body, even if something swallowed it


def _on_ctrl_c(signum: int, frame: object) -> None:
    _ctrl_c.set()
    raise KeyboardInterrupt  # as Python's own handler does


def _default_sigterm() -> None:
    """A forked worker dies of SIGTERM as before: its pool ends it so, and this handler is its parent's."""
    if signal.getsignal(signal.SIGTERM) is _on_ctrl_c:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


os.register_at_fork(after_in_child=_default_sigterm)


# The package's commands, by how they are run: a console script's name, ``python -m MODULE``'s module, a
# checkout's top-level script (all of them say "NAME: interrupted" as run_main does). The console scripts'
# names are pyproject.toml's (tests/test_tool_names.py holds the two together).
COMMANDS = ("moirs-gym", "moirs-gym-train", "moirs-gym-evaluate")
MODULES = {"moirs_gym": "moirs-gym", "moirs_gym.cli": "moirs-gym"}
SCRIPTS = ("train.py", "evaluate.py")


def _command_loading() -> str | None:
    """The name of the package's command this process is starting, if it is one (not a library's user,
    nor a command's worker: spawn copies the parent's argv and reruns its main file in the child)."""
    # A spawn or forkserver child runs "python -c 'from multiprocessing... import ...'" and imports the
    # package while it unpickles its work, before multiprocessing.parent_process() is set.
    if any("multiprocessing" in a for a in getattr(sys, "orig_argv", ())):
        return None
    if Path(sys.argv[0]).name in COMMANDS:
        return Path(sys.argv[0]).name
    argv = getattr(sys, "orig_argv", [])
    if sys.argv[0] == "-m" and "-m" in argv[:-1]:  # python -m MODULE: argv[0] while MODULE is found
        return MODULES.get(argv[argv.index("-m") + 1])
    script = getattr(sys.modules.get("__main__"), "__file__", None)
    top = Path(__file__).resolve().parents[1]
    if script is not None and Path(script).name in SCRIPTS and Path(script).resolve().parent == top:
        return Path(script).name
    return None


def quiet_ctrl_c_while_loading() -> None:
    """In a process starting one of the package's commands: a Ctrl-C (or SIGTERM) before :func:`run_main`
    takes over says "NAME: interrupted" and exits 130, instead of a traceback from inside an import.

    It exits at once (nothing is written or started yet): an exception raised in an import could be
    swallowed by a library's import guard (trimesh's catch BaseException). A library's user keeps its own.
    """
    name = _command_loading()
    if name is None:
        return

    def stop(signum: int, frame: object) -> None:
        os.write(sys.stderr.fileno(), f"\n{name}: interrupted\n".encode())
        os._exit(EXIT_INTERRUPTED)

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, stop)
        signal.signal(signal.SIGTERM, stop)


quiet_ctrl_c_while_loading()  # moirs_gym/__init__ imports this module first


def interrupted() -> bool:
    """Whether Ctrl-C was pressed during this entry point's run."""
    return _ctrl_c.is_set()


def raise_if_interrupted() -> None:
    """Raise KeyboardInterrupt if Ctrl-C was pressed: a library can swallow the first one (trimesh's
    import guards catch BaseException), and the run must stop all the same."""
    if _ctrl_c.is_set():
        raise KeyboardInterrupt


def ctrl_c_behind(error: BaseException) -> bool:
    """Whether ``error`` was set off by a KeyboardInterrupt: numba reports a Ctrl-C that lands while a
    kernel returns as ``SystemError: CPUDispatcher(...) returned a result with an exception set``, the
    KeyboardInterrupt at the end of its chain of causes."""
    seen: set[int] = set()
    while error is not None and id(error) not in seen:
        if isinstance(error, KeyboardInterrupt):
            return True
        seen.add(id(error))
        error = error.__cause__ or error.__context__
    return False


# A script that calls an entry point at its top level runs it again in every worker process it starts:
# spawn (the pools' start method) imports the script in each worker. There, that call would be a second run.
WORKER_IMPORTING_MAIN = (
    "called while a worker process imports the script that started it (multiprocessing's spawn imports "
    "it again in each worker), so this call is refused here; put the script's calls under "
    '`if __name__ == "__main__":`'
)


def importing_main_in_a_worker() -> bool:
    """Whether this process is a multiprocessing worker still importing its parent's main script (the check
    multiprocessing itself makes before it starts a process, ``spawn._check_not_importing_main``)."""
    import multiprocessing

    return bool(getattr(multiprocessing.current_process(), "_inheriting", False))


def run_main(prog: str, body: Callable[[], int], interrupted_line: str | Callable[[], str] | None = None) -> int:
    """Run an entry point's ``body``; an :class:`InputError` or a file-system error becomes one line.

    ``OSError`` counts as input too: it is about a path the user named (an unwritable ``--out``, a
    full disk), and its message names the path. Ctrl-C is remembered (:func:`interrupted`), and an
    error it set off inside a library (numba reports one as a ``SystemError``) exits as interrupted,
    with ``interrupted_line`` (how to go on, e.g. how to resume; a callable makes it when the run
    stops, as train.py's names the last checkpoint) or, if that is empty, "PROG: interrupted".
    """

    def said() -> str:
        line = interrupted_line() if callable(interrupted_line) else interrupted_line
        return line or f"{prog}: interrupted"

    if importing_main_in_a_worker():
        print(f"{prog}: error: {WORKER_IMPORTING_MAIN}", file=sys.stderr)
        return EXIT_INPUT
    _ctrl_c.clear()
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, _on_ctrl_c) if main else None
    # SIGTERM (kill, a job scheduler, a container stopping) as Ctrl-C: staged outputs cleaned up, one line.
    previous_term = signal.signal(signal.SIGTERM, _on_ctrl_c) if main else None
    try:
        status = body()
        # A library swallowed the Ctrl-C and the body went on (one that said why it stopped keeps its status).
        if interrupted() and status not in (EXIT_INTERRUPTED, EXIT_INPUT):
            print(said(), file=sys.stderr)
            return EXIT_INTERRUPTED
        return status
    except InputError as e:
        print(f"{prog}: error: {one_line(e)}", file=sys.stderr)
        return EXIT_INPUT
    except BrokenPipeError:  # the reader of stdout stopped (`| head -1`): not an error of the command's
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # Python's flush at exit would fail again
        return EXIT_BROKEN_PIPE
    except OSError as e:
        print(f"{prog}: error: {one_line(e)}", file=sys.stderr)
        # How to go on, as after Ctrl-C: a full disk, or a worker process that died (backends.WorkerDied: a
        # study's finished runs are journalled, so a rerun finishes it).
        if e.errno in (errno.ENOSPC, errno.EDQUOT):
            stopped = "stopped (the disk is full: free some space first)"
        else:
            stopped = "stopped (a worker died)" if isinstance(e, ChildProcessError) else None
        if stopped is not None and interrupted_line is not None:
            print("\n".join(re.sub(r"\binterrupted\b", stopped, line, count=1) for line in said().splitlines()),
                  file=sys.stderr)  # fmt: skip
        return EXIT_INPUT
    except KeyboardInterrupt:  # a command whose body has no Ctrl-C message of its own
        print(said(), file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception:
        if not interrupted():
            raise
        print(said(), file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        _ctrl_c.clear()  # a caller's own code after this run (a test, a notebook) must not see it
        if main and previous is not None:
            signal.signal(signal.SIGINT, previous)
        if main and previous_term is not None:
            signal.signal(signal.SIGTERM, previous_term)
