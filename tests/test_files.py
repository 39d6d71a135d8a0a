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
