"""README "Repeating a run": one command and seed give the same files under another PYTHONHASHSEED and
``--workers``, apart from the fields that record the run itself."""

from __future__ import annotations

import csv
import io
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# What README lists as the run's own record, per file: top-level keys, run keys, CSV columns.
DESIGN_KEYS, RUN_KEYS = {"eval_seconds"}, {"seconds", "command", "workers", "workers_requested"}


def _design(out: Path, hash_seed: str, workers: int) -> None:
    argv = [sys.executable, "-m", "moirs_gym", "design", "--task", "case-II-B", "--agent", "ga"]
    argv += ["--surrogate", "none", "--budget", "80", "--seed", "4", "--no-verify", "--workers", str(workers)]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONHASHSEED": hash_seed, "OPENBLAS_NUM_THREADS": "1"}
    run = subprocess.run([*argv, "--out", str(out)], env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode in (3, 4), run.stderr  # feasible unverified or infeasible: the files are written


def _without_run_record(name: str, data: bytes) -> object:
    if name == ".moirs-gym.json":
        return {k: v for k, v in json.loads(data).items() if k != "written"}
    if name == "design.json":
        d = {k: v for k, v in json.loads(data).items() if k not in DESIGN_KEYS}
        return {**d, "run": {k: v for k, v in d["run"].items() if k not in RUN_KEYS}}
    if name == "history.csv":
        return [{k: v for k, v in row.items() if k != "seconds"} for row in csv.DictReader(io.StringIO(data.decode()))]
    return data


def test_a_repeated_design_writes_the_same_files_apart_from_its_record(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    _design(a, "1", 1)
    _design(b, "2", 2)
    names = sorted(str(p.relative_to(a)) for p in a.rglob("*") if p.is_file())
    assert names == sorted(str(p.relative_to(b)) for p in b.rglob("*") if p.is_file())
    assert {"design.json", "history.csv", "pareto.csv", "robot/urdf/moirs_robot.urdf"} <= set(names)
    for name in names:
        ours, theirs = ((d / name).read_bytes() for d in (a, b))
        assert _without_run_record(name, ours) == _without_run_record(name, theirs), name
    assert json.loads((b / "design.json").read_text())["run"]["workers"] == 2  # the pool did run
