"""Where moirs-gym's data lives: the one module that knows (library, meshes, case studies, suite, config, policy).

The repository keeps ``agents/``, ``assets/``, ``envs/``, ``train.py`` and ``evaluate.py`` beside
``moirs_gym/``; an install (a wheel, ``pip install .``) puts them inside it as ``moirs_gym.agents``,
``moirs_gym.assets``, ``moirs_gym.envs`` and ``moirs_gym.tools`` (``package-dir`` in pyproject.toml).
In a source checkout (``PYTHONPATH`` or an editable install) this module finds them by the same
names in the checkout (:data:`CHECKOUT_FOLDERS`), so imports and :func:`importlib.resources.files`
work the same in both. ``moirs_gym/__init__.py`` imports it first.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from importlib.abc import MetaPathFinder
from importlib.machinery import ModuleSpec
from importlib.resources import files
from importlib.util import find_spec, spec_from_file_location
from pathlib import Path
from types import ModuleType

import moirs_gym

# The checkout's folder of each subpackage an install puts inside moirs_gym: pyproject.toml's package-dir.
CHECKOUT_FOLDERS = {
    "moirs_gym.agents": "agents",
    "moirs_gym.assets": "assets",
    "moirs_gym.envs": "envs",
    "moirs_gym.tools": ".",  # train.py and evaluate.py
}


def _checkout() -> Path | None:
    """The source checkout moirs_gym runs from, or None for an installed one (its subpackages inside it)."""
    package = Path(moirs_gym.__file__).resolve().parent
    if (package / "agents").is_dir() or not (package.parent / "pyproject.toml").is_file():
        return None
    return package.parent


class _CheckoutFinder(MetaPathFinder):
    """Finds the subpackages of :data:`CHECKOUT_FOLDERS` in the checkout (before any other moirs-gym install)."""

    def __init__(self, root: Path) -> None:
        self.root = root

    def find_spec(
        self, name: str, path: Sequence[str] | None = None, target: ModuleType | None = None
    ) -> ModuleSpec | None:
        if name not in CHECKOUT_FOLDERS:
            return None
        folder = self.root / CHECKOUT_FOLDERS[name]
        if (folder / "__init__.py").is_file():
            return spec_from_file_location(name, folder / "__init__.py", submodule_search_locations=[str(folder)])
        spec = ModuleSpec(name, None, is_package=True)  # a folder of modules without __init__.py: a namespace
        spec.submodule_search_locations = [str(folder)]
        return spec


CHECKOUT = _checkout()
if CHECKOUT is not None:
    sys.meta_path.insert(0, _CheckoutFinder(CHECKOUT))


def _package_dir(package: str) -> Path:
    """A data package's folder; PyBullet, trimesh and numpy read files by name, so it must be on disk."""
    folder = files(package)
    if not isinstance(folder, Path):
        raise ImportError(f"{package} is not a folder on disk ({folder}); install moirs-gym unzipped (pip does)")
    return folder


ASSETS = _package_dir("moirs_gym.assets")
LIBRARY_FILE = ASSETS / "library.yaml"  # every number of the module library (moirs_gym.library)
MESH_DIR = ASSETS / "meshes"  # the units' and links' STL meshes, copied beside generated URDFs
SUITE_FILE = ASSETS / "suites" / "design_v1.npz"  # the Design-v1 task suite (moirs_gym.suite)
REFERENCE_FILE = ASSETS / "suites" / "design_v1.references.json"  # its reference objectives
SHIPPED_POLICY = ASSETS / "policies" / "ppo_design_v1.policy.zip"  # the generalist trained on moirs/Design-v0
DENSE_POLICY = ASSETS / "policies" / "ppo_dense_v1.policy.zip"  # trained on moirs/Design-v1 (docs/ppo.md)
DENSE_SURROGATE = ASSETS / "policies" / "dense_v1.surrogate.npz"  # the GA's learned screen (docs/ppo.md)
# The task-blind baselines' arms per task family, chosen on its training tasks by scripts/fixed_arm.py
# (evaluate.py --agents fixed-arm,fixed-portfolio uses them when --fixed is not given).
FIXED_ARMS = {f: ASSETS / "suites" / f"{f}.fixed.json" for f in ("random-clutter", "random-dense")}
ENVS_DIR = _package_dir("moirs_gym.envs")  # the case-study task files
CASE_TASKS = {  # a case study's name (moirs_gym.task.load_task, --task, DesignEnv) -> its file in ENVS_DIR
    "case-I-A": "case_I_A.yaml",
    "case-I-B": "case_I_B.yaml",
    "case-II-A": "case_II_A.yaml",
    "case-II-B": "case_II_B.yaml",
    "case-III": "case_III.yaml",
}


def shipped(path: str | Path) -> Path:
    """``path``, or, when it names a shipped file or folder by its checkout path (``assets/policies/...``,
    ``envs/case_I_A.yaml``, ``envs``, ``agents/configs/ppo_v1.yaml``) and no such one is here, the
    installed one: the docs' commands name shipped files so, and run from any folder of an install too."""
    p = Path(path)
    # os.path's exists, not Path's: a name too long for the file system is "not there", not an OSError.
    if os.path.exists(p) or p.is_absolute() or not p.parts:
        return p
    for package, folder in CHECKOUT_FOLDERS.items():
        if folder != "." and p.parts[0] == folder and find_spec(package) is not None:
            candidate = Path(find_spec(package).submodule_search_locations[0]).joinpath(*p.parts[1:])
            if candidate.exists():
                return candidate
    return p


def recorded_path(path: str | Path) -> str:
    """How a record (``design.json``) names the file ``path``: a shipped one (in a data folder of
    :data:`CHECKOUT_FOLDERS`) by its checkout path, e.g. ``assets/policies/dense_v1.surrogate.npz``, which
    :func:`shipped` finds in a checkout and an install alike, so records of two machines compare; any other
    file by its absolute path (where this machine read it)."""
    p = Path(path).resolve()
    for package, folder in CHECKOUT_FOLDERS.items():
        spec = find_spec(package) if folder != "." else None  # "." is the whole checkout, not a data folder
        if spec is not None:
            root = Path(spec.submodule_search_locations[0]).resolve()
            if p.is_relative_to(root):
                return Path(folder, p.relative_to(root)).as_posix()
    return str(p)


# train.py's default --config; the designers' folder is looked up, not imported (the core never imports them)
PPO_CONFIG = Path(find_spec("moirs_gym.agents").submodule_search_locations[0]) / "configs" / "ppo.yaml"
DOCS_DIR = None if CHECKOUT is None else CHECKOUT / "docs"  # written only by --update-docs, in a checkout
