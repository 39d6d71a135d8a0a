"""``python -m moirs_gym``: the ``moirs-gym`` command (:mod:`moirs_gym.cli`)."""

from __future__ import annotations

from moirs_gym.cli import main

raise SystemExit(main())
