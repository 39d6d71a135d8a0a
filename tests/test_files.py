"""moirs_gym.files.write_atomic: the one atomic writer of every result file."""

from __future__ import annotations

import os
import stat

import pytest

from moirs_gym.files import write_atomic


def test_write_atomic_writes_text_and_bytes_with_ordinary_permissions(tmp_path):
    umask = os.umask(0)
    os.umask(umask)
    text = write_atomic(tmp_path / "sub" / "a.md", "héllo\n")
    data = write_atomic(tmp_path / "b.png", b"\x89PNG")
    assert text.read_text() == "héllo\n" and data.read_bytes() == b"\x89PNG"
    for path in (text, data):  # not mkstemp's private 0600: results are for sharing
        assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["a.md", "b.png", "sub"]


def test_write_atomic_leaves_the_old_file_and_no_temp_file_on_error(tmp_path):
    path = write_atomic(tmp_path / "r.json", "old")
    with pytest.raises(TypeError):
        write_atomic(path, 123)  # type: ignore[arg-type]
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["r.json"]


def test_a_full_disk_names_the_file_being_written(tmp_path):
    """A write() past the space left names no file; the error then says which one (the CLI prints it)."""
    import subprocess
    import sys

    code = (
        "import resource, signal, sys\n"
        "from moirs_gym.files import write_atomic\n"
        "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"  # the write fails with EFBIG instead of a kill
        "resource.setrlimit(resource.RLIMIT_FSIZE, (1000, 1000))\n"
        "try:\n"
        "    write_atomic(sys.argv[1], b'x' * 100_000)\n"
        "except OSError as e:\n"
        "    print(e.errno, e)\n"
    )
    target = tmp_path / "results.csv"
    done = subprocess.run([sys.executable, "-c", code, str(target)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("27 ") and f"writing {target}: File too large" in done.stdout, done.stdout
    assert list(tmp_path.iterdir()) == []  # no temp file, no half file


def test_a_full_disk_names_the_journal_being_appended_to(tmp_path):
    """/dev/full: every write() fails with ENOSPC, as on a full disk, and names no file."""
    from moirs_gym.files import append_lines, read_journal_lines

    journal = tmp_path / "runs.jsonl"
    with append_lines(journal) as write:
        write('{"run": 1}')
        write('{"run": 2}')
    assert journal.read_text() == '{"run": 1}\n{"run": 2}\n'
    torn = tmp_path / "torn.jsonl"  # a run stopped mid-line (the full disk below), then resumed
    torn.write_text('{"run": 1}\n{"run": 2, "ro')
    with append_lines(torn) as write:
        write('{"run": 3}')
        write('{"run": 4}')
    assert read_journal_lines(torn) == [{"run": 1}, {"run": 3}, {"run": 4}]  # run 3 was glued to the tear
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full here")
    with pytest.raises(OSError, match="writing /dev/full: No space left on device"), append_lines("/dev/full") as write:
        write('{"run": 1}')
