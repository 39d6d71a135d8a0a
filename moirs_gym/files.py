"""File-system helpers: the one atomic writer, journals, strict JSON, ``flock`` locks, private scratch folders.

Every result file of the package and its scripts goes through :func:`write_atomic`, every journal of
finished runs and every CSV log through :func:`append_lines` (both name the file a full disk failed to
write; :func:`read_journal_lines` and :func:`read_csv_rows` skip a line it tore); every
temporary folder (a URDF for PyBullet to load) through :func:`scratch_dir`, so none outlives a killed process.
"""

from __future__ import annotations

import csv
import fcntl
import functools
import hashlib
import importlib.util
import json
import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

_UMASK = os.umask(0)
os.umask(_UMASK)
SCRATCH_LOCK = ".lock"
_UNLOCKED_GRACE = 60.0  # seconds: a scratch folder without its lock file yet is being created, unless older


@contextmanager
def _naming(path: Path) -> Iterator[None]:
    """An OSError that names no file (a full disk's ``write()``) names ``path``, the one being written."""
    try:
        yield
    except OSError as e:
        if e.filename is None:
            raise OSError(e.errno, f"writing {path}: {e.strerror}") from e
        raise


def write_atomic(path: str | Path, data: str | bytes) -> Path:
    """Write a file through a temp file in its folder and a rename, so readers never see half of it.

    The file gets the permissions a plain ``open`` would give (mkstemp's temp file is private). The
    temp file is ``.NAME.XXXXXXXX.tmp``; on any error (a full disk) it is removed and ``path`` is as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        with _naming(path):
            raise
    return path


@contextmanager
def append_lines(path: str | Path) -> Iterator[Callable[[str], None]]:
    """``path`` (a journal) open to append to: ``write(line)`` writes one line and flushes it, so an
    interrupted run keeps every line written; an OSError writing it (a full disk) names ``path``."""
    path = Path(path)
    # A line torn by a crash or a full disk is ended first: the next line glued to it would be lost too.
    torn = [_torn(path)]
    # Unbuffered: a buffered file would retry a write the disk refused when it is closed, and fail unnamed.
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)

    def write(line: str) -> None:
        data = ("\n" * torn[0] + line + "\n").encode()
        with _naming(path):
            while data:
                data = data[os.write(fd, data) :]
        torn[0] = False

    try:
        yield write
    finally:
        os.close(fd)


def _torn(path: Path) -> bool:
    """Whether the file ``path`` ends in a partial line (not empty, no final newline)."""
    if not path.is_file() or path.stat().st_size == 0:
        return False
    with path.open("rb") as f:
        f.seek(-1, os.SEEK_END)
        return f.read(1) != b"\n"


def read_at_most(path: str | Path, limit: int) -> bytes | None:
    """A file's bytes, or None when it holds more than ``limit``: never more than ``limit + 1`` bytes are
    read, whatever the file claims to be (a FIFO, ``/dev/zero``). OSError passes."""
    with open(path, "rb") as f:
        data = f.read(limit + 1)
    return data if len(data) <= limit else None


def read_journal_lines(path: str | Path) -> list[Any]:
    """The JSON lines of an append-only journal; a torn line (a crash mid-write) is skipped."""
    path = Path(path)
    rows = []
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except ValueError:
                continue
    return rows


def read_csv_rows(path: str | Path) -> list[dict[str, str]]:
    """The rows of a CSV log (appended row by row) that hold every column: a torn row is skipped."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        rows = [r for r in reader if None not in r and None not in r.values()]
    # A row torn just after its last comma has every column, the last one empty (float('') in its readers).
    return [r for r in rows if r[reader.fieldnames[-1]] != ""] if rows else rows


@functools.cache
def code_digest(*scripts: str) -> str:
    """A short sha256 of the code that makes results: moirs-gym's modules, its designers and their configs,
    the module library, and ``scripts`` (paths of the running tools). The version string does not change
    between commits, so a journal that keeps runs for a rerun records this instead."""
    digest = hashlib.sha256()
    files = sorted(Path(__file__).parent.glob("*.py"))
    for package, patterns in (
        ("moirs_gym.agents", ("*.py", "configs/*.yaml")),
        ("moirs_gym.assets", ("library.yaml",)),
    ):
        spec = importlib.util.find_spec(package)
        folder = Path(next(iter(spec.submodule_search_locations)))  # type: ignore[union-attr]
        files += sorted(f for pattern in patterns for f in folder.glob(pattern))
    for path in (*files, *map(Path, scripts)):
        digest.update(f"{path.name}\0{len(data := path.read_bytes())}\0".encode() + data)
    return digest.hexdigest()[:16]


def _finite(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def json_text(obj: Any, indent: int | None = None) -> str:
    """``obj`` as strict JSON: a non-finite float (nan, inf), which JSON cannot hold, is written as null."""
    return json.dumps(_finite(obj), indent=indent, allow_nan=False)


def try_lock(path: str | Path) -> int | None:
    """An exclusive, non-blocking ``flock`` on ``path`` (created): its descriptor, or None if another holds it.

    The kernel releases the lock when its process dies, so a killed run never leaves a folder locked.
    A lock file unlinked by its holder between our open and our flock is retried on the new file.
    """
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return None
        try:
            if os.fstat(fd).st_ino == os.stat(path).st_ino:
                return fd
        except FileNotFoundError:
            pass
        os.close(fd)


def _remove_if_stale(folder: Path) -> None:
    """Remove a scratch folder of ours whose process is gone (its lock is free)."""
    try:
        st = folder.lstat()
    except FileNotFoundError:
        return
    if not folder.is_dir() or folder.is_symlink() or st.st_uid != os.getuid():
        return
    lock = folder / SCRATCH_LOCK
    if not lock.exists():
        if time.time() - st.st_mtime > _UNLOCKED_GRACE:
            shutil.rmtree(folder, ignore_errors=True)
        return
    try:
        fd = try_lock(lock)
    except OSError:
        return
    if fd is not None:
        shutil.rmtree(folder, ignore_errors=True)
        os.close(fd)


@contextmanager
def scratch_dir(prefix: str) -> Iterator[Path]:
    """A private folder in the system temp dir, removed on exit.

    It holds a locked file while in use; folders with ``prefix`` whose lock is free (left by a killed
    process, which cannot clean up) are removed first, so a SIGKILL leaves nothing behind for long.
    """
    root = Path(tempfile.gettempdir())
    for old in root.glob(f"{prefix}*"):
        _remove_if_stale(old)
    path = Path(tempfile.mkdtemp(prefix=prefix, dir=root))
    fd = try_lock(path / SCRATCH_LOCK)
    try:
        yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)
        if fd is not None:
            os.close(fd)
