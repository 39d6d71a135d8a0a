"""PyBullet, imported once and quietly: its C banner would otherwise corrupt ``--json`` output."""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
import tempfile
import threading
from collections.abc import Iterator


@contextlib.contextmanager
def capture_c_output() -> Iterator[list[str]]:
    """Capture what C code prints to file descriptors 1 and 2 (PyBullet's warnings bypass ``sys.stdout``).

    Yields a list that holds the captured lines once the block exits.
    """
    with _CAPTURING:
        yield from _capture()


# One capture at a time in the process: two threads' swaps of the descriptors interleaved, and one restored the
# other's temp file as stdout (what the program printed after that was lost). Reentrant, for nested captures.
_CAPTURING = threading.RLock()


def _capture() -> Iterator[list[str]]:
    lines: list[str] = []
    libc = ctypes.CDLL(None)
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    with tempfile.TemporaryFile() as tmp:
        try:
            libc.fflush(None)
            for fd in (1, 2):
                os.dup2(tmp.fileno(), fd)
            yield lines
        finally:
            # C stdio buffers output to a file: flush it into the temp file before switching back.
            libc.fflush(None)
            for fd, old in zip((1, 2), saved, strict=True):
                os.dup2(old, fd)
                os.close(old)
            tmp.seek(0)
            lines.extend(tmp.read().decode(errors="replace").splitlines())


with capture_c_output():
    import pybullet
    from pybullet_utils.bullet_client import BulletClient as _BulletClient


class BulletClient(_BulletClient):
    """pybullet_utils' client, whose ``__del__`` does not fail on a client that never connected.

    Ctrl-C inside ``__init__`` leaves it without ``_client``; the base class's ``__del__`` then asks
    the pybullet module for one (its ``__getattr__``) and prints an AttributeError after the
    command's "interrupted" line.
    """

    def __del__(self) -> None:
        if "_client" in self.__dict__:
            super().__del__()


__all__ = ["BulletClient", "capture_c_output", "pybullet"]
