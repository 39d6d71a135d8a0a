"""Output folders that never lose a user's files: every ``--out`` of the package goes through here.

The rule: a command writes into ``--out`` only what it owns, and deletes nothing it did not write.

- A missing or empty folder is taken. A non-empty one is taken only if it holds the manifest
  (:data:`MANIFEST`) of an earlier run of the same tool *and* the caller allows it (``overwrite``
  for a run that replaces it, ``resume`` for a study that continues it); a folder with any file the
  manifest does not list is never replaced. Everything else is a one-line :class:`OutputError`.
- The folder (or its staging sibling) is created, written and locked before any work starts, so an
  unwritable ``--out`` fails at once (a staged run's final renames are tried then too: an append-only
  parent, an immutable ``--out`` or a mount point), and a second run into the same ``--out`` is refused
  while the first runs: every claim starts with a ``flock`` on ``.NAME.moirs-gym.lock`` beside the
  folder (the one claim of two runs started at once), which a staged run holds to its end and an unstaged
  one until it holds the folder's own lock file (an unstaged run into an existing folder whose parent it
  may not write, or is append-only or immutable, takes only that); a killed run's lock is released by the kernel.
- Staged runs (:meth:`OutputClaim.staged`) write into a hidden sibling ``.NAME.tmp-PID-XXXX`` that is
  renamed into place at the end: an interrupted run (or a full disk) leaves the old folder, the new
  one, or none. What a killed run left beside ``--out`` is cleared by the next run into it, under the
  lock beside it, so never while another run is making it.
- Unstaged runs (a journalled study, a training run) write into the folder itself; its manifest,
  written when it is claimed, lists what they may write, so an interrupted run can be resumed; a file
  that appears there during the run is not replaced (:meth:`OutputClaim.check_unchanged`).
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import fnmatch
import glob
import json
import os
import re
import shutil
import signal
import struct
import sys
import threading
import time
import uuid
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from moirs_gym.errors import InputError, raise_if_interrupted
from moirs_gym.files import try_lock, write_atomic

MANIFEST = ".moirs-gym.json"
LOCK = ".moirs-gym.lock"
_IMMUTABLE, _APPEND_ONLY = 0x10, 0x20  # FS_IMMUTABLE_FL, FS_APPEND_FL: a folder whose entries stay where they are
_GET_FLAGS = 0x80086601  # FS_IOC_GETFLAGS (linux/fs.h), the flags lsattr prints
_DEBRIS = re.compile(r"^\.(.+)\.[a-z0-9_]{8}\.tmp$")  # write_atomic's (mkstemp's) temp file of NAME: a killed write


class OutputError(InputError):
    """An ``--out`` that cannot be used without losing or mixing files."""


def out_path(text: str) -> Path:
    """The argparse ``type`` of an ``--out``: refuses "", which ``Path("")`` would make the current folder."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"{text!r}: empty path (an unset variable?); name a folder or file")
    return Path(text)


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


def _owned(manifest: dict) -> tuple[set[str], tuple[str, ...]]:
    """The paths a manifest owns, and its owned subtrees (an entry ending in ``/``, as older manifests have).

    An entry with a ``*`` is a pattern, one ``fnmatch`` per path component (``checkpoints/ppo_*.zip``): the
    files a run may write there, so that a file of the user's beside them is not taken for one (:func:`_foreign`).
    """
    names = [str(f) for f in manifest["files"]]
    owned = {MANIFEST, LOCK} | {n.rstrip("/") for n in names if "*" not in n}
    for n in names:  # the folders that hold owned files
        parts = Path(n).parts
        owned |= {"/".join(parts[: i + 1]) for i in range(len(parts) - 1) if "*" not in "".join(parts[: i + 1])}
    return owned, tuple(n for n in names if n.endswith("/"))


def _patterned(path: str, manifest: dict, folder: bool = False) -> bool:
    """Whether ``path`` matches one of the manifest's ``*`` patterns, component by component (a ``folder``:
    the start of one, as ``tb/ppo_0`` of ``tb/ppo_*/events.*``; a file only the whole)."""
    parts = path.split("/")
    for pattern in (str(f).split("/") for f in manifest["files"] if "*" in str(f)):
        fits = len(parts) < len(pattern) if folder else len(parts) == len(pattern)
        if fits and all(map(fnmatch.fnmatchcase, parts, pattern)):
            return True
    return False


def _debris(path: str, owned: set[str], manifest: dict) -> bool:
    """Whether ``path`` is the temp file of an owned file (left by a write that was killed)."""
    folder, _, name = path.rpartition("/")
    match = _DEBRIS.match(name)
    target = "/".join(filter(None, (folder, match.group(1)))) if match else ""
    return bool(match) and (target in owned or _patterned(target, manifest))


def _foreign(folder: Path, manifest: dict) -> list[str]:
    """Paths below ``folder`` that the manifest does not own."""
    owned, trees = _owned(manifest)

    def mine(p: str) -> bool:
        patterned = _patterned(p, manifest, (folder / p).is_dir())
        return p in owned or p.startswith(trees) or patterned or _debris(p, owned, manifest)

    return sorted(p for p in _listing(folder) if not mine(p))


def _content(folder: Path) -> set[str]:
    """What a folder holds besides a manifest and a lock (a claimed folder nothing was written into is empty)."""
    return _listing(folder) - {MANIFEST, LOCK}


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink()


def _remove_old(old: Path) -> None:
    """Remove a replaced run's folder, its manifest last, so that an interrupted removal is still recognised."""
    for child in old.iterdir():
        if child.name != MANIFEST:
            _remove(child)
    (old / MANIFEST).unlink(missing_ok=True)
    old.rmdir()


def _check_path(out_arg: str | Path, flag: str) -> Path:
    text = str(out_arg)
    if not text.strip():
        raise OutputError(f"{flag} {text!r}: empty path (an unset variable?); name a folder")
    out = Path(os.path.realpath(os.path.expanduser(text)))  # a symlinked --out: its target is the folder
    if out == Path(out.anchor):
        raise OutputError(f"{flag} {text}: the file-system root cannot be an output folder")
    if out.exists() and not out.is_dir():
        raise OutputError(f"{flag} {text}: exists and is not a folder")
    home = os.path.expanduser("~")  # "~" itself when there is none (no HOME, no passwd entry)
    if home != "~" and out == Path(os.path.realpath(home)):  # even an empty one: no run's files at its top
        raise OutputError(f"{flag} {text}: is your home folder; name a new sub-folder")
    cwd = Path.cwd()
    if out == cwd or out in cwd.parents:
        raise OutputError(f"{flag} {text}: is the current folder or holds it; name a new sub-folder")
    return out


@dataclass
class OutputClaim:
    """An output folder claimed for one run of ``tool``; release it with :meth:`close` (or ``with``).

    ``stage``: for a staged claim, the hidden sibling the run writes (see :meth:`staged`).
    ``replaces``: ``path`` held an earlier run of ``tool`` when it was claimed.
    ``placed``: a staged run's outputs were renamed into place.
    """

    path: Path
    tool: str
    flag: str = "--out"
    stage: Path | None = None
    replaces: bool = False
    placed: bool = False  # a staged run's outputs are in place (an interrupt from then on did not stop it)
    _held: dict[int, Path | None] = field(default_factory=dict, repr=False)  # lock fd: the file it removes after
    _found: dict[str, tuple[int, int, int] | None] = field(default_factory=dict, repr=False)  # unstaged: as claimed

    def __enter__(self) -> OutputClaim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Release the claim: an unused staging folder is removed, the lock is released."""
        if self.stage is not None and self.stage.exists():
            shutil.rmtree(self.stage, ignore_errors=True)
        self._release()

    def _hold(self, lock: Path, out_arg: str | Path, remove: bool = True) -> int:
        """Take ``lock`` (removed when let go, if ``remove``), or refuse: another run holds it."""
        fd = try_lock(lock)
        if fd is None:
            raise OutputError(f"{self.flag} {out_arg}: another run is writing it now")
        self._held[fd] = lock if remove else None
        return fd

    def _let_go(self, fd: int) -> None:
        lock = self._held.pop(fd)
        if lock is not None:
            with contextlib.suppress(OSError):  # a folder whose entries cannot be removed (append-only) keeps it
                lock.unlink(missing_ok=True)  # while still holding it: see files.try_lock
        os.close(fd)

    def _release(self) -> None:
        for fd in list(self._held):
            self._let_go(fd)

    def write_manifest(self, files: Iterable[str] | None = None, folder: Path | None = None, **extra: Any) -> None:
        """Record the run's files (default: everything in the folder except the lock) in the manifest."""
        folder = folder or self.path
        names = sorted(_listing(folder) - {MANIFEST, LOCK}) if files is None else sorted(files)
        names = [n for n in names if (folder / n).is_file() or not any(m.startswith(n + "/") for m in names)]
        record = {"tool": self.tool, "version": _version(), "written": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        write_atomic(folder / MANIFEST, json.dumps({**record, **extra, "files": names}, indent=1) + "\n")

    def check_unchanged(
        self,
        names: Iterable[str],
        kept: Path | None = None,
        what: str = "runs",
        then: str = "rerun the same command to finish",
    ) -> None:
        """Before an unstaged run writes ``names`` in its folder: refuse (:class:`OutputError`) if one appeared
        or changed since the folder was claimed: a file of someone else's, not replaced. The error says where
        the run's ``what`` are ``kept`` (its journal, if any) and what to do ``then``, the file moved away."""
        for name in names:
            now = _identity(self.path / name)
            if now is not None and now != self._found.get(name):
                how = "changed" if self._found.get(name) else "appeared in it"
                where = "" if kept is None else f"its {what} are kept in {kept}: "
                raise OutputError(
                    f"{self.flag} {self.path}: {name} {how} during the run; not replacing it "
                    f"({where}move the file away and {then})"
                )

    @contextmanager
    def staged(self) -> Iterator[Path]:
        """The staging folder (empty); on success it replaces ``path``, with a manifest of what it holds.

        On an error (a full disk included) or an interruption the staging folder is removed and
        ``path`` is as it was; a file-system error is reported as one :class:`OutputError` naming ``path``.
        """
        if self.stage is None:
            raise RuntimeError(f"{self.path} was claimed unstaged")
        try:
            yield self.stage
            raise_if_interrupted()  # a Ctrl-C a library swallowed: the folder stays as it was all the same
            self.write_manifest(folder=self.stage)
            self._move_into_place()
        except OSError as e:
            inside = e.filename is None or str(e.filename).startswith(str(self.stage))
            what = f"{e.strerror or e}" if inside else f"{e.filename}: {e.strerror or e}"
            kept = "it was left as it was" if self.path.exists() else "nothing was written"
            raise OutputError(f"{self.flag} {self.path}: writing it failed ({what}); {kept}") from None
        finally:
            self.close()

    def _move_into_place(self) -> None:
        out, stage = self.path, self.stage
        if out.exists():
            manifest = read_manifest(out)
            if _content(out) and (
                not self.replaces or manifest is None or manifest["tool"] != self.tool or _foreign(out, manifest)
            ):
                # The finished outputs are kept beside it (not removed with the staging folder): the user chooses.
                kept = out.parent / f".{out.name}.kept-{uuid.uuid4().hex[:8]}"
                stage.rename(kept)
                self.stage = None
                raise OutputError(
                    f"{self.flag} {out}: files appeared in it during the run; not replacing them "
                    f"(this run's outputs are kept in {kept})"
                )
            access = out.stat()
            old = out.parent / f".{out.name}.old-{uuid.uuid4().hex[:8]}"
            # A Ctrl-C between the two renames left no --out at all (only its .old-X); one while the earlier
            # run was removed left it beside --out, half removed: held (delivered after) through both.
            with _signals_held():
                out.rename(old)
                stage.rename(out)
                self.placed = True
                try:
                    _remove_old(old)
                except OSError as e:  # the new run is in place: say where the rest of the earlier one is
                    print(
                        f"moirs-gym: note: {out} holds the new run, but the earlier one could not be removed "
                        f"({e.strerror or e}); what is left of it is in {old}",
                        file=sys.stderr,
                    )
        else:
            access = None
            stage.rename(out)
            self.placed = True
        if access is not None:
            _copy_access(access, out)
        self._release()


def _identity(path: Path) -> tuple[int, int, int] | None:
    """A file's inode, size and modification time (any write changes one), or None if there is none."""
    try:
        st = path.lstat()
    except FileNotFoundError:
        return None
    return st.st_ino, st.st_size, st.st_mtime_ns


def _copy_access(st: os.stat_result, onto: Path) -> None:
    """Give ``onto`` the permission bits and group ``st`` of the folder it replaced (a folder set up for a
    group, setgid included, stays so). What this user or file system may not do is left as it is: the
    run is in place already. ACLs are not copied."""
    with contextlib.suppress(OSError):
        os.chown(onto, -1, st.st_gid)  # first: it clears setgid for a non-root user
    with contextlib.suppress(OSError):
        os.chmod(onto, st.st_mode & 0o7777)


def _version() -> str:
    from moirs_gym import __version__

    return __version__


def _stage_name(out: Path) -> Path:
    return out.parent / f".{out.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"


@contextmanager
def _signals_held() -> Iterator[None]:
    """Ctrl-C and SIGTERM/SIGHUP held back (delivered after) while a user's folder is briefly elsewhere.

    Python runs its signal handlers in the main thread, so handlers that only note the signal hold it
    whichever thread the kernel gave it to; a thread's signal mask did not (torch's, tqdm's or a pool's
    threads took it, and the handler ran at once). Off the main thread no handler can be set or run there.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[int] = []
    held = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    before = {s: signal.signal(s, lambda signum, frame: got.append(signum)) for s in held}
    try:
        yield
    finally:
        for s, handler in before.items():
            if handler is not None:  # None: set outside Python, which keeps it
                signal.signal(s, handler)
        for s in dict.fromkeys(got):  # each once, as the kernel holds a pending signal
            signal.raise_signal(s)


def _check_movable(claim: OutputClaim, stage: Path, out_arg: str | Path) -> None:
    """Make the renames a staged run ends with now, so that a parent or an ``--out`` that forbids them
    (append-only, immutable, a mount point) fails before the work, not after it: the new stage is renamed
    within the parent (``claim.stage`` is its new path), and an existing ``--out`` away and back."""
    out, flag, moved = claim.path, claim.flag, _stage_name(claim.path)
    try:
        stage.rename(moved)
    except OSError as e:
        raise OutputError(f"{flag} {out_arg}: cannot rename entries in {out.parent} ({e.strerror or e})") from None
    claim.stage = moved
    if not out.exists():
        return
    away = out.parent / f".{out.name}.moved-{uuid.uuid4().hex[:8]}"  # a killed run's is restored by the next run
    with _signals_held():
        try:
            out.rename(away)
        except OSError as e:
            if os.path.ismount(out):
                why = "is a mount point, which a run cannot rename to put its output in place; name a sub-folder"
            else:
                why = f"cannot be renamed ({e.strerror or e}), as a run does to put its output in place"
            raise OutputError(f"{flag} {out_arg}: {why}") from None
        try:
            away.rename(out)
        except OSError as e:
            raise OutputError(
                f"{flag} {out_arg}: moved to {away} to check it can be renamed, and not back ({e.strerror or e})"
            ) from None


def _clear_leftovers(out: Path) -> None:
    """Remove what killed runs into ``out`` left beside it (called under the lock beside it: no run is going)."""
    pattern = glob.escape(out.name)
    ours = re.compile(rf"^\.{re.escape(out.name)}\.(tmp-\d+|old|moved)-[0-9a-f]{{8}}$")  # as claim_output names them
    for stage in (s for s in out.parent.glob(f".{pattern}.tmp-*") if ours.match(s.name)):
        shutil.rmtree(stage, ignore_errors=True)
    for moved in (m for m in out.parent.glob(f".{pattern}.moved-*") if ours.match(m.name)):  # killed in the check
        if not out.exists():
            moved.rename(out)
        elif any(moved.iterdir()):  # the user made a new --out meanwhile: the earlier one is theirs to keep
            kept = moved.with_name(f".{out.name}.kept-{moved.name[-8:]}")  # a name later runs leave alone
            with contextlib.suppress(OSError):
                moved = moved.rename(kept)  # else it is noted again by the next run
            print(f"moirs-gym: note: {moved} is {out} as it was before a run was killed; kept", file=sys.stderr)
        else:
            moved.rmdir()
    for old in out.parent.glob(f".{pattern}.old-*"):  # a run killed while replacing an earlier one
        manifest = read_manifest(old)
        empty = old.is_dir() and not any(old.iterdir())  # an empty --out it replaced
        if not ours.match(old.name) or (not empty and (manifest is None or _foreign(old, manifest))):
            continue
        if out.exists():
            try:
                _remove_old(old)
            except OSError as e:  # one it may not delete (noted when it was replaced): not this run's matter
                print(
                    f"moirs-gym: note: could not remove {old}, left by an earlier run ({e.strerror or e})",
                    file=sys.stderr,
                )
        else:
            old.rename(out)  # killed between its two renames: the earlier run comes back


def _flags(folder: Path) -> int:
    """A folder's inode flags (``lsattr``), or 0 where they cannot be read (no such folder, no such ioctl)."""
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return 0
    try:
        # The kernel reads and writes an int, whatever the ioctl's number says (lsattr passes an int too).
        return struct.unpack("i", fcntl.ioctl(fd, _GET_FLAGS, struct.pack("i", 0)))[0]
    except OSError:
        return 0
    finally:
        os.close(fd)


def _fixed_entries(folder: Path) -> str | None:
    """Why entries of ``folder`` cannot be renamed or removed (``chattr +a`` or ``+i``), or None. Where the
    flags cannot be read (no such folder yet, a file system without them) :func:`_check_movable` still
    tries the rename."""
    flags = _flags(folder)
    return "append-only" if flags & _APPEND_ONLY else "immutable" if flags & _IMMUTABLE else None


def _earlier_run(out: Path, tool: str, flag: str, out_arg: str | Path, allowed: bool, hint: str) -> bool:
    """Whether ``out`` holds an earlier run of ``tool`` that may be replaced or resumed (``allowed``); refuse
    a folder with anything else in it."""
    if not (out.is_dir() and _content(out)):
        return False
    manifest = read_manifest(out)
    if manifest is None:
        raise OutputError(
            f"{flag} {out_arg}: folder is not empty and was not written by moirs-gym; choose a new or empty folder"
        )
    if manifest["tool"] != tool:
        raise OutputError(f"{flag} {out_arg}: holds the output of {manifest['tool']}, not {tool}; choose another")
    if not allowed:
        raise OutputError(f"{flag} {out_arg}: holds an earlier {tool} run; choose a new folder or {hint}")
    foreign = _foreign(out, manifest)
    if foreign:
        raise OutputError(f"{flag} {out_arg}: holds {foreign[0]!r}, which {tool} did not write; not using it")
    return True


def claim_output(
    out_arg: str | Path,
    tool: str,
    *,
    overwrite: bool = False,
    resume: bool = False,
    staged: bool = True,
    owns: Iterable[str] = (),
    flag: str = "--out",
    hint: str = "pass --overwrite to replace it",
) -> OutputClaim:
    """Check, create and lock ``out_arg`` for a run of ``tool`` before any work starts.

    Args:
        out_arg: the folder the user named.
        tool: the command's name, recorded in the manifest (``design``, ``evaluate.py``, ...).
        overwrite: replace an earlier run of the same tool (``--overwrite``); an unstaged run's
            earlier files are removed now (they are all the tool's own: foreign files are refused).
        resume: continue an earlier run of the same tool in place (a journalled study, a training run).
        staged: the run writes through :meth:`OutputClaim.staged` (else directly into the folder,
            which is created now and locked for the run).
        owns: for an unstaged run, the files it may write (``name/`` for a whole subfolder), recorded
            in the manifest now so that a run interrupted half way can be resumed.
        flag: the option's name, for messages.
        hint: how to go on from an earlier run, for the message that refuses it.

    Raises:
        OutputError: the folder holds files this tool did not write, an earlier run it may not
            replace, or another run is writing it; or it cannot be created or written.
    """
    out = _check_path(out_arg, flag)
    fixed = _fixed_entries(out.parent)
    # An unstaged run into an existing folder writes only in it: a parent it may not write (or remove
    # entries of) is no reason to refuse it; the folder's own lock is then its one claim.
    inside = not staged and out.is_dir() and (fixed is not None or not os.access(out.parent, os.W_OK))
    if fixed is not None and not inside:  # before anything is made there: a claim's lock and stage would stay
        raise OutputError(f"{flag} {out_arg}: {out.parent} is {fixed}: entries in it cannot be renamed or removed")
    claim = OutputClaim(out, tool, flag)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        # The one claim of an --out, first: two runs started at once both saw no stage of the other's, and
        # what a killed run left beside it is cleared only while no run can be making it.
        beside = None if inside else claim._hold(out.parent / f".{out.name}{LOCK}", out_arg)
        if not inside:
            _clear_leftovers(out)
        claim.replaces = _earlier_run(out, tool, flag, out_arg, overwrite or resume, hint)
        if staged:
            if (out / LOCK).exists():  # only checked: no unstaged run writes the folder itself
                claim._let_go(claim._hold(out / LOCK, out_arg, remove=False))
            stage = _stage_name(out)
            stage.mkdir()
            claim.stage = stage
            _check_movable(claim, stage, out_arg)
        else:
            out.mkdir(exist_ok=True)
            claim._hold(out / LOCK, out_arg)
            if beside is not None:
                claim._let_go(beside)  # the folder's own lock holds it from now on (a resume takes it again)
            if claim.replaces and overwrite:
                for child in out.iterdir():  # the manifest is kept (rewritten below): a Ctrl-C here leaves a
                    if child.name not in (LOCK, MANIFEST):  # folder still recognised, not one of unknown files
                        _remove(child)
            else:
                manifest = read_manifest(out) or {"files": []}
                owned = _owned(manifest)[0]
                for p in sorted(_listing(out)):
                    if _debris(p, owned, manifest):
                        (out / p).unlink(missing_ok=True)
            earlier = (read_manifest(out) or {"files": []})["files"] if claim.replaces and not overwrite else []
            claim.write_manifest(files={*owns, *map(str, earlier)})  # a resume keeps what the earlier run owned
            claim._found = {p: _identity(out / p) for p in _listing(out)}
    except OSError as e:
        claim.close()
        raise OutputError(f"{flag} {out_arg}: cannot write there ({e.strerror or e})") from None
    except BaseException:  # a refusal, or a Ctrl-C (held while --out was renamed away, delivered here)
        claim.close()  # else its stage and lock stay beside --out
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
        example = Path(text) / f"out{suffixes[0] if suffixes else ''}"
        raise OutputError(f"{flag} {text}: is a folder; name a file in it, e.g. {example}")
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
