"""Fresh tasks (generated, not read from the suite) are those the generator made before it was made faster:
random-clutter and random-farm against tests/data/fresh_tasks.json (written by main before the change, see
its note), random-dense against the tasks the suite file stores."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from moirs_gym.distributions import generate_task
from moirs_gym.suite import load_suite

FIXTURE = Path(__file__).parent / "data" / "fresh_tasks.json"
REFERENCE = json.loads(FIXTURE.read_text())["tasks"]
# Suite tasks regenerated here, beyond test_suite's four: both splits, the ends of each.
SUITE_INDICES = [("test", i) for i in (1, 2, 3, 100, 198)] + [("train", i) for i in (1, 2, 4000, 8190)]


def assert_same_fields(fresh: dict, stored: dict, where: str) -> None:
    """``fresh`` and ``stored`` (task mappings) alike field by field, naming the first field that differs."""
    assert sorted(fresh) == sorted(stored), where
    for key in stored:
        if isinstance(stored[key], list) and key in ("tsls", "obstacles"):
            assert len(fresh[key]) == len(stored[key]), f"{where}: {key}"
            for i, (a, b) in enumerate(zip(fresh[key], stored[key], strict=True)):
                assert a == b, f"{where}: {key}[{i}]"
        else:
            assert fresh[key] == stored[key], f"{where}: {key}"


@pytest.mark.parametrize("entry", REFERENCE, ids=[e["task"]["name"] for e in REFERENCE])
def test_fresh_tasks_are_those_main_generated(entry):
    family, split, index = entry["task"]["name"].split("/")
    task = generate_task(family, split, int(index))
    assert_same_fields(json.loads(json.dumps(task.to_dict())), entry["task"], task.name)  # JSON: as stored
    assert task.key() == entry["key"]


def test_the_fixture_covers_every_family_and_both_splits():
    names = [e["task"]["name"].split("/") for e in REFERENCE]
    assert {(f, s) for f, s, _ in names} == {
        (f, s) for f in ("random-clutter", "random-farm", "random-dense") for s in ("train", "test")
    }
    clutter = [e["task"] for e in REFERENCE if e["task"]["name"].startswith("random-clutter")]
    assert sum(len(t["obstacles"]) for t in clutter) >= 5 * len(clutter)  # cluttered: the box tests ran


@pytest.mark.parametrize(("split", "index"), SUITE_INDICES)
def test_dense_tasks_regenerate_as_the_suite_stores_them(split, index):
    stored = load_suite().task("random-dense", split, index)
    fresh = generate_task("random-dense", split, index)
    assert_same_fields(fresh.to_dict(), stored.to_dict(), fresh.name)
    assert fresh.extra == stored.extra
