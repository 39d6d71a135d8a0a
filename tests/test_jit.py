"""Compiled kernels: numba's on-disk cache (also for a read-only package) and the one-line compile notice."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numba
import pytest

from moirs_gym import jit

ROOT = Path(__file__).resolve().parents[1]


def _twice(x):
    return 2 * x


def _thrice(x):
    return 3 * x


def test_notice_once_when_kernels_compile_and_none_from_a_warm_cache(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path))  # a cold cache of our own
    monkeypatch.setattr(jit, "_noticed", False)
    assert jit.kernel(_twice)(4) == 8
    assert jit.kernel(_thrice)(4) == 12  # a second kernel compiling: no second notice
    assert capsys.readouterr().err == jit.NOTICE + "\n"
    assert any(tmp_path.rglob("*.nbi"))  # the machine code went to the cache
    monkeypatch.setattr(jit, "_noticed", False)
    warm = jit.kernel(_twice)  # as a new process sees it: the cache answers, nothing compiles
    assert warm(5) == 10 and sum(warm.stats.cache_hits.values()) == 1
    assert capsys.readouterr().err == ""
    numba.njit(_thrice)(1)  # a kernel of someone else's compiling says nothing
    assert capsys.readouterr().err == ""


def _read_only(path: Path) -> list[str]:
    """A command prefix that runs with ``path`` read-only: a private read-only bind mount as root
    (root ignores permission bits), else permission bits."""
    if os.geteuid() != 0:
        for p in [path, *path.rglob("*")]:
            p.chmod(p.stat().st_mode & ~0o222)
        return []
    if shutil.which("unshare") is None:
        pytest.skip("root without unshare: cannot make a read-only folder")
    probe = subprocess.run(["unshare", "--mount", "true"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip(f"no private mount namespace here: {probe.stderr.decode().strip()}")
    mount = f'mount --bind {path} {path} && mount -o remount,bind,ro {path} && exec "$@"'
    return ["unshare", "--mount", "sh", "-c", mount, "sh"]


@pytest.mark.slow
def test_read_only_package_compiles_once_into_the_user_cache(tmp_path):
    """A package folder nobody may write (a system install): the first process compiles, with the
    notice, into the user's cache folder; the next one loads it silently."""
    pkg = tmp_path / "pkg"
    for name in ("moirs_gym", "assets"):
        shutil.copytree(ROOT / name, pkg / name, ignore=shutil.ignore_patterns("__pycache__"))
    prefix = _read_only(pkg)
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(PYTHONPATH=str(pkg), XDG_CACHE_HOME=str(tmp_path / "cache"), PYTHONDONTWRITEBYTECODE="1")
    command = [*prefix, sys.executable, "-c", "from moirs_gym import jit; jit.warm_up()"]
    first = subprocess.run(command, env=env, capture_output=True, text=True, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    assert jit.NOTICE in first.stderr.splitlines()
    cached = sorted(p.name.split("-")[0] for p in (tmp_path / "cache" / "moirs-gym" / "numba").rglob("*.nbi"))
    assert {"ik._solve_batch", "sim._broad_phase"} <= set(cached)
    assert not list(pkg.rglob("*.nbi"))
    second = subprocess.run(command, env=env, capture_output=True, text=True, cwd=tmp_path)
    assert second.returncode == 0 and jit.NOTICE not in second.stderr, second.stderr


@pytest.mark.slow
def test_with_no_cache_folder_to_write_it_compiles_into_a_temporary_one_and_runs(tmp_path):
    """A system install run by a user without a home (HOME=/nonexistent): numba found no cache folder
    and the import failed ("no locator available"); now each run compiles into a temporary folder."""
    pkg = tmp_path / "pkg"
    for name in ("moirs_gym", "assets"):
        shutil.copytree(ROOT / name, pkg / name, ignore=shutil.ignore_patterns("__pycache__"))
    prefix = _read_only(pkg)
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME")}
    env.update(PYTHONPATH=str(pkg), HOME="/proc/nonexistent", PYTHONDONTWRITEBYTECODE="1")
    code = "from moirs_gym import jit; jit.warm_up(); print(jit.numba.config.CACHE_DIR)"
    run = subprocess.run([*prefix, sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=tmp_path)
    assert run.returncode == 0 and jit.NOTICE in run.stderr.splitlines(), run.stderr
    used = run.stdout.strip().splitlines()[-1]
    assert "moirs-gym-numba-" in used and not Path(used).exists()  # removed at exit
    assert not list(pkg.rglob("*.nbi"))


def test_a_relative_xdg_cache_home_is_ignored_not_made_in_the_current_folder(tmp_path, monkeypatch):
    """XDG_CACHE_HOME=cache (relative; the XDG spec says to ignore it) made ./cache/moirs-gym/numba wherever
    a command ran, a file outside its --out."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("XDG_CACHE_HOME", "cache")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))  # the folder used instead: ~/.cache
    assert jit.cache_dir() == str(tmp_path / "home" / ".cache" / "moirs-gym" / "numba")
    assert not (tmp_path / "cache").exists()


def test_the_kernels_cache_in_the_user_cache_folder_not_beside_the_source():
    assert (os.environ.get("NUMBA_CACHE_DIR") or jit.cache_dir()) == numba.config.CACHE_DIR
    if "NUMBA_CACHE_DIR" not in os.environ:
        assert Path(numba.config.CACHE_DIR).parts[-2:] == ("moirs-gym", "numba")
