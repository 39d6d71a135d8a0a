"""The built wheel carries everything moirs-gym loads, under moirs_gym only, and runs installed, from anywhere."""

from __future__ import annotations

import json
import os
import re
import shutil
import site
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from moirs_gym import data
from moirs_gym.files import code_digest

ROOT = Path(__file__).resolve().parents[1]
# Not copied to build from: run outputs, caches and build leftovers (the build must not write into the checkout).
_NOT_SOURCES = {".git", "runs", "results", "out", "build", "dist", "__pycache__", ".pytest_cache", ".ruff_cache"}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel built, without the network, from a copy of the checkout with a user's script at its top (where
    docs/benchmark.md's "How to add your designer" puts one, beside evaluate.py)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(
        ROOT, src, ignore=lambda d, names: [n for n in names if n in _NOT_SOURCES or n.endswith(".egg-info")]
    )
    (src / "my_designer.py").write_text("import evaluate\n")
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check"]
    subprocess.run([*pip, "wheel", "-q", "--no-deps", "--no-build-isolation", "--no-index", "-w", tmp, src], check=True)
    (found,) = tmp.glob("moirs_gym-*.whl")
    return found


def test_the_checkout_finds_the_subpackages_where_pyproject_installs_them():
    tomllib = pytest.importorskip("tomllib")
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert config["package-dir"] == data.CHECKOUT_FOLDERS
    tools = {m.rpartition(".")[0] for m in config["py-modules"]}  # train.py and evaluate.py, named one by one
    assert sorted([*config["packages"], *tools]) == sorted(["moirs_gym", *data.CHECKOUT_FOLDERS])
    assert data.CHECKOUT == ROOT


def test_the_code_runs_on_the_oldest_python_pyproject_allows():
    """requires-python says 3.10 while the machines here have 3.11 only: vermin reads every module for
    what needs a newer Python (tomllib, ExceptionGroup, typing.Self, ...), as no run here can."""
    oldest = re.search(r'^requires-python = ">=(3\.\d+)"$', (ROOT / "pyproject.toml").read_text(), re.M).group(1)
    folders = ["moirs_gym", *data.CHECKOUT_FOLDERS.values(), "scripts", "benchmarks", "tests"]
    sources = [ROOT / n for n in folders if n != "."]
    run = subprocess.run(
        [sys.executable, "-c", "import sys, vermin; sys.exit(vermin.main())", "--no-tips", "--eval-annotations"]
        + ["--backport", "typing_extensions", f"-t={oldest}-", "--violations", *map(str, sources)]
        + [str(ROOT / "train.py"), str(ROOT / "evaluate.py")],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stdout + run.stderr


def test_the_wheel_builds_without_a_setuptools_deprecation(tmp_path):
    """Every build warned of two deprecations setuptools will turn into errors: ``license = { text = "MIT" }``
    (no longer built from 2027-02-18) and the data folders (configs/, meshes/, policies/, suites/) as "packages
    absent from the packages configuration" (``include-package-data``, while package-data names them all)."""
    src = tmp_path / "src"
    shutil.copytree(
        ROOT, src, ignore=lambda d, names: [n for n in names if n in _NOT_SOURCES or n.endswith(".egg-info")]
    )
    code = (
        "import sys, warnings; from setuptools import build_meta; "
        "from setuptools.warnings import SetuptoolsDeprecationWarning as W; "
        "warnings.simplefilter('error', W); print(build_meta.build_wheel(sys.argv[1]))"
    )
    built = subprocess.run([sys.executable, "-c", code, str(tmp_path)], cwd=src, capture_output=True, text=True)
    assert built.returncode == 0, built.stderr
    wheel = zipfile.ZipFile(tmp_path / built.stdout.strip().splitlines()[-1])
    (metadata,) = [n for n in wheel.namelist() if n.endswith(".dist-info/METADATA")]
    assert "License-Expression: MIT\n" in wheel.read(metadata).decode()
    assert "moirs_gym/assets/policies/dense_v1.surrogate.npz" in wheel.namelist()  # the data files all the same


def test_the_wheel_holds_moirs_gym_only_with_every_data_file(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    dist_info = wheel.name.split("-py")[0] + ".dist-info"
    assert {n.split("/")[0] for n in names} == {"moirs_gym", dist_info}  # no bare agents (or any other) package
    for folder, package in (("agents", "agents"), ("assets", "assets"), ("envs", "envs")):
        for f in (ROOT / folder).rglob("*"):
            if f.is_file() and "__pycache__" not in f.parts:
                assert f"moirs_gym/{package}/{f.relative_to(ROOT / folder).as_posix()}" in names
    # only the two scripts: the tools package took every *.py file at the checkout's top, a user's own too
    assert {n for n in names if n.startswith("moirs_gym/tools/")} == {
        "moirs_gym/tools/train.py",
        "moirs_gym/tools/evaluate.py",
    }
    assert zipfile.ZipFile(wheel).read(f"{dist_info}/licenses/LICENSE") == (ROOT / "LICENSE").read_bytes()
    entry_points = zipfile.ZipFile(wheel).read(f"{dist_info}/entry_points.txt").decode()
    for script in ("moirs-gym = moirs_gym.cli:main", "moirs-gym-train = ", "moirs-gym-evaluate = "):
        assert script in entry_points


def _venv_with_wheel(wheel: Path, tmp: Path) -> Path:
    """A fresh venv holding the wheel; the dependencies come from this interpreter's site-packages.

    They are added as plain paths (a .pth line), so their own .pth hooks (an editable install of this
    checkout among them) do not run: the venv's moirs_gym is the wheel's, nothing else.
    """
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", venv], check=True)
    python = venv / "bin" / "python"
    purelib = subprocess.run(
        [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], check=True, capture_output=True
    )
    deps = [p for p in [*site.getsitepackages(), site.getusersitepackages()] if Path(p).is_dir()]
    (Path(purelib.stdout.decode().strip()) / "_deps.pth").write_text("".join(f"{p}\n" for p in deps))
    subprocess.run(
        [python, "-m", "pip", "--disable-pip-version-check", "install", "-q", "--no-deps", "--no-index"]
        + ["--ignore-installed", wheel],
        check=True,
    )
    return venv


_CHECK = """
import importlib.metadata, json, pathlib
import gymnasium as gym
import moirs_gym
from moirs_gym import data
import moirs_gym.agents.ga, moirs_gym.tools.train, moirs_gym.tools.evaluate

root = pathlib.Path(moirs_gym.__file__).parent
modules = (moirs_gym.agents.ga, moirs_gym.tools.train, moirs_gym.tools.evaluate)
assert all(pathlib.Path(m.__file__).is_relative_to(root) for m in modules)
assert data.CHECKOUT is None and data.DOCS_DIR is None
gym.register_envs(moirs_gym)
for env_id in moirs_gym.ENV_IDS:
    env = gym.make(env_id)
    obs, info = env.reset(seed=0)
    env.step(int(info["action_mask"].nonzero()[0][0]))
    env.close()
print(json.dumps({"root": str(root), "version": moirs_gym.__version__, "policy": str(data.SHIPPED_POLICY)}))
"""


@pytest.mark.slow
def test_the_installed_wheel_designs_and_makes_every_env_from_another_directory(wheel, tmp_path):
    venv = _venv_with_wheel(wheel, tmp_path)
    bin_ = venv / "bin"
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}

    def run(*argv, ok=(0,)) -> str:
        p = subprocess.run(argv, cwd=elsewhere, env=env, capture_output=True, text=True)
        assert p.returncode in ok, p.stderr
        return p.stdout

    found = json.loads(run(bin_ / "python", "-c", _CHECK).splitlines()[-1])
    assert Path(found["root"]).is_relative_to(venv)
    assert found["version"] == wheel.name.split("-")[1]  # from the installed package's metadata
    assert Path(found["policy"]).is_relative_to(venv)

    # 3: feasible, not verified (--no-verify); 4: no feasible design at this budget
    run(bin_ / "moirs-gym", "design", "--task", "case-I-A", "--agent", "ga", "--budget", "40", "--no-verify",
        "--out", "ga", ok=(3, 4))  # fmt: skip
    design = json.loads((elsewhere / "ga" / "design.json").read_text())
    assert design["task"] == "case-I-A" and design["run"]["agent"] == "ga"
    assert design["run"]["moirs_gym"] == found["version"]
    assert design["run"]["code"] == code_digest()  # the same files installed: the same digest as the checkout's
    assert sorted(p.name for p in (elsewhere / "ga" / "robot" / "meshes").iterdir())  # the library's meshes

    run(bin_ / "moirs-gym", "design", "--task", "case-II-A", "--agent", "ppo", "--model", found["policy"],
        "--samples", "1", "--no-verify", "--out", "ppo", ok=(3, 4))  # fmt: skip
    assert json.loads((elsewhere / "ppo" / "design.json").read_text())["run"]["agent"] == "ppo"
    for script in ("moirs-gym-train", "moirs-gym-evaluate"):
        assert "usage:" in run(bin_ / script, "--help")
    assert run(bin_ / "python", "-m", "moirs_gym", "--version").startswith("moirs-gym ")
    # A docs command naming a shipped case file by its checkout path, where there is no checkout.
    run(bin_ / "moirs-gym-evaluate", "--agents", "random", "--tasks", "envs/case_I_A.yaml", "--budget", "1",
        "--out", "ev")  # fmt: skip
    assert json.loads((elsewhere / "ev" / "results.json").read_text())["runs"][0]["task"] == "case-I-A"
    assert sorted(p.name for p in elsewhere.iterdir()) == ["ev", "ga", "ppo"]  # nothing written beside the outputs


def test_the_sdist_holds_what_its_tests_and_docs_need(tmp_path):
    """An sdist carried tests/test_*.py without conftest.py, their helpers, data and the scripts they run."""
    import tarfile

    src = tmp_path / "src"
    shutil.copytree(
        ROOT, src, ignore=lambda d, names: [n for n in names if n in _NOT_SOURCES or n.endswith(".egg-info")]
    )
    code = "import sys; from setuptools import build_meta; print(build_meta.build_sdist(sys.argv[1]))"
    built = subprocess.run([sys.executable, "-c", code, str(tmp_path)], cwd=src, check=True, capture_output=True)
    name = built.stdout.decode().strip().splitlines()[-1]
    with tarfile.open(tmp_path / name) as sdist:
        files = {Path(*Path(n).parts[1:]).as_posix() for n in sdist.getnames()}
    tracked = subprocess.run(["git", "-C", ROOT, "ls-files"], capture_output=True, text=True).stdout.split()
    wanted = {f for f in tracked if f.split("/")[0] in ("tests", "docs", "scripts", "benchmarks")}
    wanted = {f for f in wanted if f.endswith((".py", ".json", ".md", ".png", ".yaml"))}
    assert {"tests/conftest.py", "tests/edits.py", "tests/data/fresh_tasks.json", "docs/ppo.md"} <= wanted
    assert wanted - files == set() and "LICENSE" in files
