"""Task distributions: reproducible, disjoint splits, and random-clutter solvable by construction."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from moirs_gym import distributions as dist
from moirs_gym.design import Design
from moirs_gym.env import MAX_OBSTACLES, MAX_TSLS, encode_task
from moirs_gym.evaluator import Evaluator
from moirs_gym.kinematics import build_chain, forward
from moirs_gym.task import task_from_dict

CHECKED_TEST_TASKS = 20


@pytest.fixture(scope="module")
def clutter_test_tasks():
    return [dist.task_by_index("random-clutter", "test", i) for i in range(CHECKED_TEST_TASKS)]


def test_every_checked_clutter_test_task_is_solved_by_its_generating_design(clutter_test_tasks):
    evaluator = Evaluator()  # a fresh one: the result must not depend on the generator's cache
    try:
        for task in clutter_test_tasks:
            design = Design.parse(task.extra["generator"]["design"])
            evaluation = evaluator.evaluate(design, task)
            assert evaluation.feasible, (task.name, design.format(), evaluation.constraints)
    finally:
        evaluator.close()


def test_clutter_tasks_are_forward_kinematics_of_the_generating_design(clutter_test_tasks):
    counts = []
    for task in clutter_test_tasks:
        gen = task.extra["generator"]
        chain = build_chain(Design.parse(gen["design"]))
        tool = forward(chain, np.asarray(gen["q"]), task.base_matrix()).tool
        assert 2 <= len(task.tsls) <= 4 and len(task.obstacles) <= dist.CLUTTER_MAX_BOXES
        for tsl, pose in zip(task.tsls, tool, strict=True):
            assert tsl.mode in ("position", "axis")
            np.testing.assert_allclose(tsl.position, pose[:3, 3], atol=1e-5)
            if tsl.mode == "axis":
                np.testing.assert_allclose(tsl.rotation()[:, 2], pose[:3, 2], atol=1e-6)
            assert tsl.position[2] >= dist.CLUTTER_Z[0]
        positions = np.array([t.position for t in task.tsls])
        for a, b in itertools.combinations(positions, 2):
            assert np.linalg.norm(a - b) >= dist.CLUTTER_TSL_SPREAD - 1e-6
        for box in task.obstacles:
            assert box.type == "box"
            assert all(dist.CLUTTER_BOX_SIZE[0] <= s <= dist.CLUTTER_BOX_SIZE[1] for s in box.size)
            assert box.center[2] - box.size[2] / 2 >= 0  # not through the floor
        counts.append(len(task.obstacles))
        encode_task(task)  # fits the observation limits
    assert max(counts) >= 10  # the cells are cluttered, not empty


def test_tasks_are_reproducible_and_named():
    a = dist.task_by_index("random-clutter", "test", 5)
    dist._cached.cache_clear()
    b = dist.task_by_index("random-clutter", "test", 5)
    assert a is not b and a == b and a.key() == b.key() and a.extra == b.extra
    assert a.name == "random-clutter/test/5"
    assert task_from_dict(a.to_dict()) == a  # saved and reloaded, the task is the same
    rng1, rng2 = np.random.default_rng(9), np.random.default_rng(9)
    assert dist.sample_task("random-farm", rng1, "test").key() == dist.sample_task("random-farm", rng2, "test").key()


def test_train_and_test_splits_share_no_task():
    for name, count in (("random-farm", 200), ("random-clutter", 8)):
        train = {dist.task_by_index(name, "train", i).key() for i in range(count)}
        test = {dist.task_by_index(name, "test", i).key() for i in range(count)}
        assert len(train) == len(test) == count  # distinct within a split too
        assert not train & test


def test_farm_tasks_follow_the_case_II_layout():
    modes = set()
    for i in range(100):
        task = dist.task_by_index("random-farm", "train", i)
        assert 2 <= len(task.tsls) <= MAX_TSLS and len(task.obstacles) <= MAX_OBSTACLES
        kinds = [o.type for o in task.obstacles]
        assert kinds.count("cylinder") >= 3 * 2  # pots on at least two shelves
        tray = task.obstacles[-1]
        assert tray.type == "box"
        # The first TSL is above the tray, within its footprint; the others above pots.
        pick = np.asarray(task.tsls[0].position)
        assert np.all(np.abs(pick[:2] - np.asarray(tray.center[:2])) <= np.asarray(tray.size[:2]) / 2)
        assert pick[2] > tray.center[2] + tray.size[2] / 2
        pots = [o for o in task.obstacles if o.type == "cylinder"]
        for tsl in task.tsls[1:]:
            assert any(np.allclose(tsl.position[:2], p.center[:2]) and tsl.position[2] > p.center[2] for p in pots)
        # The tray keeps clear of the base module.
        assert abs(tray.center[1]) - tray.size[1] / 2 >= 0.12 - 1e-9
        modes |= {t.mode for t in task.tsls}
        encode_task(task)
    assert modes == {"position", "axis"}


def test_bad_arguments_raise_value_errors():
    with pytest.raises(ValueError, match="split"):
        dist.task_by_index("random-farm", "validation", 0)
    with pytest.raises(ValueError, match="distribution"):
        dist.task_by_index("random-forest", "train", 0)
    with pytest.raises(ValueError, match="outside"):
        dist.task_by_index("random-farm", "test", dist.SPLIT_SIZES["test"])
    with pytest.raises(ValueError, match="num_tasks"):
        dist.sample_task("random-farm", np.random.default_rng(0), "train", num_tasks=0)


def test_an_index_that_is_not_a_whole_number_is_refused_not_cut():
    """Before, task_by_index cut 1.5 to task 1 (named random-dense/test/1) and read True as 1 and "3" as 3."""
    for bad in (1.5, True, "3", None, float("nan")):
        with pytest.raises(dist.DistributionError, match=r"index: expected an integer, got"):
            dist.task_by_index("random-dense", "test", bad)
    assert dist.task_by_index("random-dense", "test", 2.0).name == "random-dense/test/2"  # 2e0: a whole number
    assert dist.task_by_index("random-dense", "test", np.int64(3)).name == "random-dense/test/3"


def test_a_task_name_that_names_no_task_says_what_is_wrong_with_it():
    """A mistyped family read "no such task file"; an index past the split did not name the task."""
    with pytest.raises(dist.DistributionError, match=r"'random-dens/test/5': no task family 'random-dens' \(expected"):
        dist.load_any_task("random-dens/test/5")
    with pytest.raises(dist.DistributionError, match=r"'random-dense/test/5000': index 5000 outside the test split"):
        dist.load_any_task("random-dense/test/5000")
    assert dist.load_any_task("random-dense/test/5").name == "random-dense/test/5"
    # Other scripts' digits are not an index (\d read "١٢" as 12: another name for the same task).
    assert dist.TASK_NAME.fullmatch("random-clutter/test/\u0661\u0662") is None
    assert dist.TASK_NAME.fullmatch("random-clutter/test/12") is not None


def test_an_edit_of_a_served_task_s_extra_does_not_reach_the_next_caller():
    import gymnasium as gym

    first = dist.task_by_index("random-dense", "train", 3)
    design = first.extra["generator"]["design"]
    first.extra["generator"]["design"] = "H1"  # extra is a plain dict: a notebook can edit it
    first.extra["note"] = "mine"
    again = dist.task_by_index("random-dense", "train", 3)
    assert again.extra["generator"]["design"] == design and "note" not in again.extra
    assert again == first and again.key() == first.key()
    env = gym.make("moirs/Design-v1", num_tasks=None)
    env.reset(seed=0, options={"task": "random-dense/train/3"})
    env.unwrapped.task.extra["generator"]["design"] = "H1"
    assert dist.task_by_index("random-dense", "train", 3).extra["generator"]["design"] == design
