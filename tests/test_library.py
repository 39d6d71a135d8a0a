"""A user's own library: a copy of assets/library.yaml with parts added, removed or changed."""

from __future__ import annotations

from pathlib import Path

import yaml

from moirs_gym import design, jit
from moirs_gym.library import LIBRARY_FILE, Library, load_library


def edited_library(tmp_path: Path, **changes: object) -> Library:
    """The shipped library with top-level sections replaced (``twist_angles_deg=[...]``), from a temporary copy."""
    raw = yaml.safe_load(LIBRARY_FILE.read_text())
    raw.update(changes)
    path = tmp_path / "library.yaml"
    path.write_text(yaml.safe_dump(raw))
    return load_library(path)


def test_warm_up_evaluates_a_design_of_the_library_in_use(tmp_path, monkeypatch):
    # The shipped twists without -45: a fixed warm-up composition with a -45 twist was refused.
    lib = edited_library(tmp_path, twist_angles_deg=[-30, -15, 0, 15, 30, 45, 60, 75, 90])
    monkeypatch.setattr(design, "load_library", lambda: lib)
    jit.warm_up.__wrapped__()
