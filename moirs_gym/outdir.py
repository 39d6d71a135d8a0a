"""Output folders that never lose a user's files: every ``--out`` of the package goes through here.

The rule: a command writes into ``--out`` only what it owns, and deletes nothing it did not write.

- A missing or empty folder is taken. A non-empty one is taken only if it holds the manifest
  (:data:`MANIFEST`) of an earlier run of the same tool *and* the caller allows it (``overwrite``
  for a run that replaces it, ``resume`` for a study that continues it); a folder with any file the
  manifest does not list is never replaced. Everything else is a one-line :class:`OutputError`.
- The folder (or its staging sibling) is created and written before any work starts, so an
  unwritable ``--out`` fails at once.
- Staged runs (:meth:`OutputClaim.staged`) write into a hidden sibling ``.NAME.tmp-PID-XXXX`` that is
  renamed into place at the end: an interrupted run leaves the old folder, the new one, or none.
  A staged folder left by a killed run (its lock no longer held) is removed by the next run into the
  same ``--out``.
- Two runs into one folder: the second is refused while the first holds its lock (``flock``, so a
  killed run's lock is released by the kernel).
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import time
import uuid
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from moirs_gym.errors import InputError
from moirs_gym.files import write_atomic

MANIFEST = ".moirs-gym.json"
LOCK = ".moirs-gym.lock"


class OutputError(InputError):
    """An ``--out`` that cannot be used without losing or mixing files."""


def _listing(folder: Path) -> set[str]:
    """Every file and folder below ``folder``, as POSIX paths relative to it."""
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*")}


def read_manifest(folder: Path) -> dict | None:
    """The manifest of a folder this package wrote, or None."""
    try:
        data = json.loads((folder / MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or not isinstance(data.get("tool"), str) or not isinstance(data.get("files"), list):
        return None
    return data


def _foreign(folder: Path, manifest: dict) -> list[str]:
    """Paths below ``folder`` that the manifest does not own (an entry ending in ``/`` owns its subtree)."""
    names = [str(f) for f in manifest["files"]]
    trees = tuple(n for n in names if n.endswith("/"))
    owned = {MANIFEST, LOCK} | {n.rstrip("/") for n in names}
    for n in names:  # the folders that hold owned files
        parts = Path(n).parts
        owned |= {"/".join(parts[: i + 1]) for i in range(len(parts) - 1)}
    return sorted(p for p in _listing(folder) if p not in owned and not p.startswith(trees))


def _lock(path: Path) -> int | None:
    """An exclusive, non-blocking ``flock`` on ``path`` (created); None if another process holds it."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    return fd


def _unlock(fd: int | None) -> None:
    if fd is not None:
        os.close(fd)


def _stages(out: Path) -> list[Path]:
    return sorted(out.parent.glob(f".{out.name}.tmp-*"))


def _check_path(out_arg: str | Path, flag: str) -> Path:
    text = str(out_arg)
    if not text.strip():
        raise OutputError(f"{flag} {text!r}: empty path (an unset variable?); name a folder")
    out = Path(os.path.abspath(os.path.expanduser(text)))
    if out == Path(out.anchor):
        raise OutputError(f"{flag} {text}: the file-system root cannot be an output folder")
    if out.exists() and not out.is_dir():
        raise OutputError(f"{flag} {text}: exists and is not a folder")
    return out


@dataclass
class OutputClaim:
    """An output folder claimed for one run of ``tool``; release it with :meth:`close` (or ``with``)."""

    path: Path
    tool: str
    flag: str = "--out"
    _fds: list[int] = field(default_factory=list, repr=False)

    def __enter__(self) -> OutputClaim:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        for fd in self._fds:
            _unlock(fd)
        self._fds.clear()
        if (self.path / LOCK).exists() and read_manifest(self.path) is not None:
            (self.path / LOCK).unlink(missing_ok=True)

    def write_manifest(self, files: Iterable[str] | None = None, folder: Path | None = None, **extra) -> None:
        """Record the run's files (default: everything in the folder except the lock) in the manifest."""
        folder = folder or self.path
        names = sorted(_listing(folder) - {MANIFEST, LOCK}) if files is None else sorted(files)
        names = [n for n in names if (folder / n).is_file() or not any(m.startswith(n + "/") for m in names)]
        record = {"tool": self.tool, "version": _version(), "written": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        write_atomic(folder / MANIFEST, json.dumps({**record, **extra, "files": names}, indent=1) + "\n")

    @contextmanager
    def staged(self) -> Iterator[Path]:
        """An empty staging folder beside ``path``; on success it replaces ``path`` (with a manifest).

        On error or interruption the staging folder is removed and ``path`` is as it was.
        """
        out = self.path
        stage = out.parent / f".{out.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        stage.mkdir()
        fd = _lock(stage / LOCK)
        self._fds.append(fd)
        try:
            yield stage
            self.write_manifest(folder=stage)
            if out.exists():
                manifest = read_manifest(out)
                if _listing(out) and (manifest is None or _foreign(out, manifest)):
                    raise OutputError(f"{self.flag} {out}: files appeared in it during the run; not replacing them")
                old = out.parent / f".{out.name}.old-{stage.name.rsplit('-', 1)[-1]}"
                out.rename(old)
                stage.rename(out)
                shutil.rmtree(old, ignore_errors=True)
            else:
                stage.rename(out)
            (out / LOCK).unlink(missing_ok=True)
        finally:
            self._fds.remove(fd)
            _unlock(fd)
            if stage.exists():
                shutil.rmtree(stage, ignore_errors=True)


def _version() -> str:
    from moirs_gym import __version__

    return __version__


def claim_output(
    out_arg: str | Path,
    tool: str,
    *,
    overwrite: bool = False,
    resume: bool = False,
    staged: bool = True,
    owns: Iterable[str] = (),
    flag: str = "--out",
) -> OutputClaim:
    """Check and claim ``out_arg`` for a run of ``tool`` before any work starts.

    Args:
        out_arg: the folder the user named.
        tool: the command's name, recorded in the manifest (``design``, ``evaluate.py``, ...).
        overwrite: replace an earlier run of the same tool (``--overwrite``).
        resume: continue an earlier run of the same tool in place (a journalled study, a training run).
        staged: the run writes through :meth:`OutputClaim.staged` (else directly into the folder,
            which is created now and locked for the run).
        owns: for an unstaged run, the files it may write (``name/`` for a whole subfolder), recorded
            in the manifest now so that a run interrupted half way can be resumed.
        flag: the option's name, for messages.

    Raises:
        OutputError: the folder holds files this tool did not write, an earlier run it may not
            replace, or another run is writing it; or it cannot be created or written.
    """
    out = _check_path(out_arg, flag)
    if out.is_dir() and _listing(out) - {LOCK}:
        manifest = read_manifest(out)
        if manifest is None:
            raise OutputError(
                f"{flag} {out_arg}: folder is not empty and was not written by moirs-gym; choose a new or empty folder"
            )
        if manifest["tool"] != tool:
            raise OutputError(f"{flag} {out_arg}: holds the output of {manifest['tool']}, not {tool}; choose another")
        if not (overwrite or resume):
            hint = "--overwrite to replace it" if staged else "the same command to resume it"
            raise OutputError(f"{flag} {out_arg}: holds an earlier {tool} run; choose a new folder or pass {hint}")
        foreign = _foreign(out, manifest)
        if foreign:
            raise OutputError(f"{flag} {out_arg}: holds {foreign[0]!r}, which {tool} did not write; not replacing it")
    claim = OutputClaim(out, tool, flag)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        for stage in _stages(out):
            fd = _lock(stage / LOCK) if (stage / LOCK).exists() else None
            if fd is None and (stage / LOCK).exists():
                raise OutputError(f"{flag} {out_arg}: another run is writing it now ({stage.name})")
            _unlock(fd)
            shutil.rmtree(stage, ignore_errors=True)  # left by a killed run
        if staged:
            probe = out.parent / f".{out.name}.probe-{os.getpid()}-{uuid.uuid4().hex[:8]}"
            probe.mkdir()
            probe.rmdir()
        else:
            out.mkdir(exist_ok=True)
            fd = _lock(out / LOCK)
            if fd is None:
                raise OutputError(f"{flag} {out_arg}: another run is writing it now")
            claim._fds.append(fd)
            if read_manifest(out) is None:
                claim.write_manifest(files=owns)
    except OSError as e:
        claim.close()
        raise OutputError(f"{flag} {out_arg}: cannot write there ({e.strerror or e})") from None
    except OutputError:
        claim.close()
        raise
    return claim


def claim_file(
    out_arg: str | Path, *, overwrite: bool = False, suffixes: tuple[str, ...] = (), flag: str = "--out"
) -> Path:
    """Check an output *file* before work: not a folder, the right suffix, writable, not clobbered.

    An existing file is replaced only with ``overwrite``.
    """
    text = str(out_arg)
    if not text.strip():
        raise OutputError(f"{flag} {text!r}: empty path (an unset variable?); name a file")
    path = Path(os.path.abspath(os.path.expanduser(text)))
    if path.is_dir() or text.endswith(os.sep):
        raise OutputError(f"{flag} {text}: is a folder; name a file, e.g. {Path(text) / 'picture.png'}")
    if suffixes and path.suffix.lower() not in suffixes:
        raise OutputError(f"{flag} {text}: expected a file ending in {' or '.join(suffixes)}")
    if path.exists() and not overwrite:
        raise OutputError(f"{flag} {text}: file exists; pass --overwrite to replace it")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        probe = path.parent / f".{path.name}.probe-{os.getpid()}"
        probe.touch()
        probe.unlink()
    except OSError as e:
        raise OutputError(f"{flag} {text}: cannot write there ({e.strerror or e})") from None
    return path
