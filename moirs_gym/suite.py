"""The Design-v1 task suite: pre-generated tasks of the v1 families in one versioned, compact file.

Generating a ``random-dense`` task costs ~20–35 ms (configurations, clearance, a confirming
evaluation; docs/env.md, "Generation speed"); an environment that draws a new task every episode
would spend most of its time there. The suite holds the test split (indices 0 ..
``SUITE_SIZES["test"] - 1``) and the training pool (0 .. ``SUITE_SIZES["train"] - 1``) of each family
in :data:`SUITE_FILE`, written by ``scripts/make_suite.py`` (the tasks are pure functions of their
index, and the file is a zip with fixed timestamps, so the script wrote the same bytes on every run).
:func:`moirs_gym.distributions.task_by_index` reads tasks from it; indices beyond it are generated as before.

The file, not the generator, defines the suite: the environments, the references and the leaderboard
use the stored tasks. A generator that depends on the evaluator cannot stay bit-identical to it
through a fix of the evaluator: since the quaternion fix (``sim.matrix_to_quaternion`` near half
turns, which posed ~0.04 % of part bodies wrongly), the generator's confirming evaluation of a
candidate arm comes out the other way at a few indices, and it draws another task there
(:data:`REGENERATED_OTHERWISE`; of the training pool, about 1 % of the indices compared).

Layout (numpy arrays in an ``.npz``; positions and sizes in 0.1 mm, angles in 0.01°, so the file holds
every task exactly as generated, since the generator rounds to those units):
``{family}/{split}/n_tsls`` (N,), ``tsl_position`` (N, T, 3), ``tsl_rpy`` (N, T, 3), ``tsl_mode`` (N, T),
``n_boxes`` (N,), ``box_center`` (N, B, 3), ``box_size`` (N, B, 3), ``design`` (N,) and ``region`` (N,)
strings, ``q`` (N, T, 6) (the generating configurations, NaN-padded); and ``meta`` (a JSON string).
"""

from __future__ import annotations

import functools
import io
import json
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np

from moirs_gym.data import SUITE_FILE
from moirs_gym.errors import InputError
from moirs_gym.task import MODES, TSL, Obstacle, Task

SUITE_VERSION = "design-v1.0"
SUITE_FAMILIES = ("random-dense",)
SUITE_SIZES = {"test": 200, "train": 8192}
# Validation cells: the family's train-split tasks past the training pool, so never trained on nor a test task.
VALIDATION_FAMILY, VALIDATION_FIRST = SUITE_FAMILIES[0], SUITE_SIZES["train"]
# Test-split indices whose regeneration no longer equals the stored task (module doc); the stored one counts.
REGENERATED_OTHERWISE = {"random-dense": (142,)}
MAX_TSLS, MAX_BOXES, MAX_DOF = 4, 48, 6
# Stored integers per metre and per degree; division by these gives the generator's rounded floats exactly.
_PER_M, _PER_DEG = 10_000, 100


class SuiteError(InputError):
    """A missing, corrupt or mismatched suite (or reference) file; the message names the file."""


def _units(values: Sequence[float] | np.ndarray, per: int, where: str) -> np.ndarray:
    scaled = np.round(np.asarray(values, dtype=float) * per)
    if not np.array_equal(scaled / per, np.asarray(values, dtype=float)) or np.abs(scaled).max(initial=0) > 32767:
        raise ValueError(f"{where}: values are not multiples of 1/{per} within the int16 range")
    return scaled.astype(np.int16)


def encode_tasks(tasks: list[Task]) -> dict[str, np.ndarray]:
    """The arrays of one (family, split) of the suite for ``tasks`` (index order), see the module doc."""
    n = len(tasks)
    out = {
        "n_tsls": np.zeros(n, np.int8),
        "tsl_position": np.zeros((n, MAX_TSLS, 3), np.int16),
        "tsl_rpy": np.zeros((n, MAX_TSLS, 3), np.int16),
        "tsl_mode": np.zeros((n, MAX_TSLS), np.int8),
        "n_boxes": np.zeros(n, np.int8),
        "box_center": np.zeros((n, MAX_BOXES, 3), np.int16),
        "box_size": np.zeros((n, MAX_BOXES, 3), np.int16),
        "q": np.full((n, MAX_TSLS, MAX_DOF), np.nan),
    }
    designs, regions = [], []
    for i, t in enumerate(tasks):
        if len(t.tsls) > MAX_TSLS or len(t.obstacles) > MAX_BOXES or any(o.type != "box" for o in t.obstacles):
            raise ValueError(f"{t.name}: does not fit the suite layout")
        out["n_tsls"][i], out["n_boxes"][i] = len(t.tsls), len(t.obstacles)
        for k, tsl in enumerate(t.tsls):
            out["tsl_position"][i, k] = _units(tsl.position, _PER_M, t.name)
            out["tsl_rpy"][i, k] = _units(tsl.rpy_deg, _PER_DEG, t.name)
            out["tsl_mode"][i, k] = MODES.index(tsl.mode)
        for k, o in enumerate(t.obstacles):
            out["box_center"][i, k] = _units(o.center, _PER_M, t.name)
            out["box_size"][i, k] = _units(o.size, _PER_M, t.name)
        gen = t.extra["generator"]
        q = np.asarray(gen["q"], dtype=float)
        out["q"][i, : q.shape[0], : q.shape[1]] = q
        designs.append(gen["design"])
        regions.append(gen["region"])
    out["design"] = np.array(designs, dtype="U64")
    out["region"] = np.array(regions, dtype="U16")
    return out


def write_suite(path: str | Path, arrays: dict[str, np.ndarray], meta: dict) -> Path:
    """Write the suite as an ``.npz`` with fixed timestamps and order, so the same tasks give the same bytes."""
    from moirs_gym.files import write_atomic

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for name, array in sorted({**arrays, "meta": np.array(json.dumps(meta, sort_keys=True))}.items()):
            data = io.BytesIO()
            np.lib.format.write_array(data, np.asarray(array), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            z.writestr(info, data.getvalue())
    return write_atomic(path, buf.getvalue())


@dataclass(frozen=True)
class Suite:
    """A loaded suite: its version and per (family, split) arrays; :meth:`task` rebuilds one task."""

    path: Path
    version: str
    arrays: Mapping[str, np.ndarray]

    def size(self, family: str, split: str) -> int:
        """How many tasks the suite holds for a family's split (0 when it has none)."""
        a = self.arrays.get(f"{family}/{split}/n_tsls")
        return 0 if a is None else len(a)

    def task(self, family: str, split: str, index: int) -> Task:
        """Task ``index`` of a split, exactly as the generator made it (its name ``family/split/index``)."""
        size = self.size(family, split)
        if not 0 <= index < size:
            raise SuiteError(f"{self.path}: index {index} outside the {family} {split} split (0..{size - 1})")
        a = {k.rsplit("/", 1)[1]: v for k, v in self.arrays.items() if k.startswith(f"{family}/{split}/")}
        tsls = tuple(
            TSL(
                position=tuple(float(v) / _PER_M for v in a["tsl_position"][index, k]),
                rpy_deg=tuple(float(v) / _PER_DEG for v in a["tsl_rpy"][index, k]),
                mode=MODES[int(a["tsl_mode"][index, k])],
            )
            for k in range(int(a["n_tsls"][index]))
        )
        boxes = tuple(
            Obstacle(
                type="box",
                center=tuple(float(v) / _PER_M for v in a["box_center"][index, k]),
                size=tuple(float(v) / _PER_M for v in a["box_size"][index, k]),
            )
            for k in range(int(a["n_boxes"][index]))
        )
        q = a["q"][index]
        q = q[: len(tsls)]
        q = q[:, ~np.isnan(q).all(axis=0)]
        from moirs_gym.dense import task_description
        from moirs_gym.distributions import SAFETY_MARGIN

        return Task(
            name=f"{family}/{split}/{index}",
            description=task_description(),
            tsls=tsls,
            obstacles=boxes,
            safety_margin=SAFETY_MARGIN,
            extra={
                "generator": {
                    "distribution": family,
                    "design": str(a["design"][index]),
                    "region": str(a["region"][index]),
                    "q": q.tolist(),
                }
            },
        )


@functools.lru_cache(maxsize=4)
def load_suite(path: str | Path = SUITE_FILE) -> Suite:
    """Load a suite file (cached per process, so its arrays are read-only: an edit would change every later
    task); a missing, corrupt or other-version file is a :class:`SuiteError`."""
    path = Path(path)
    if not path.is_file():
        raise SuiteError(f"{path}: no such suite file (regenerate it with scripts/make_suite.py)")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(str(arrays.pop("meta")))
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as e:
        raise SuiteError(f"{path}: not a readable suite file ({' '.join(str(e).split())[:120]})") from None
    if meta.get("version") != SUITE_VERSION:
        raise SuiteError(f"{path}: suite version {meta.get('version')!r}, this moirs-gym reads {SUITE_VERSION!r}")
    for array in arrays.values():
        array.setflags(write=False)
    return Suite(path, meta["version"], MappingProxyType(arrays))


def has_task(family: str, split: str, index: int) -> bool:
    """Whether the shipped suite covers task ``index`` of the split (a family of the suite, index in range)."""
    return family in SUITE_FAMILIES and 0 <= index < SUITE_SIZES.get(split, 0)
