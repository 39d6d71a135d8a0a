"""The design environment against Gymnasium's and SB3's conventions, for every registered id."""

from __future__ import annotations

import pickle
import re
import warnings
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium.wrappers import RecordEpisodeStatistics, TimeLimit
from sb3_contrib.common.maskable.utils import get_action_masks
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import moirs_gym
from moirs_gym.design import Design, can_stop, check_gene, random_design
from moirs_gym.distributions import task_by_index
from moirs_gym.env import (
    ACTION_GENES,
    DEFAULT_REWARD,
    MAX_OBSTACLES,
    MAX_TSLS,
    STOP,
    DesignEnv,
    _gene_mask_of,
    encode_design,
    encode_designs,
    gene_mask,
)
from moirs_gym.library import load_library
from moirs_gym.references import reference_for
from moirs_gym.task import TSL, Obstacle, load_task
from moirs_gym.wrappers import ActionMaskObservation

ROOT = Path(__file__).resolve().parents[1]

STOP_ONLY = np.arange(STOP + 1) == STOP  # the mask before a reset and after the end
RANDOM_IDS = {"moirs/Design-v0", "moirs/Design-v1", "moirs/DesignFarm-v0"}
FEW_TASKS = 4  # random ids in the quick tests draw among this many tasks, so generation stays cached


def make(env_id: str, **kwargs) -> gym.Env:
    if env_id in RANDOM_IDS:
        kwargs.setdefault("num_tasks", FEW_TASKS)
    return gym.make(env_id, **kwargs)


def masked_episode(env: gym.Env, rng: np.random.Generator, seed: int | None = None) -> tuple[list, dict]:
    """One episode of a uniform random policy over the allowed actions; returns the steps and the last info."""
    obs, info = env.reset(seed=seed)
    steps = [(obs, None, info)]
    while True:
        action = int(rng.choice(np.flatnonzero(info["action_mask"])))
        obs, reward, terminated, truncated, info = env.step(action)
        steps.append((obs, reward, info))
        if terminated or truncated:
            return steps, info


def comparable(info: dict) -> dict:
    """An info without the evaluation's wall-clock time (the only part that may differ between runs)."""
    out = dict(info)
    if "evaluation" in out:
        out["evaluation"] = {k: v for k, v in out["evaluation"].items() if k != "eval_seconds"}
    return out


def assert_same(a, b) -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            assert_same(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            assert_same(x, y)
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b)
    else:
        assert a == b


def test_ids_are_registered_and_cheap_to_import():
    assert moirs_gym.ENV_IDS == [
        "moirs/Design-v0",
        "moirs/Design-v1",
        "moirs/DesignFarm-v0",
        "moirs/CaseIA-v0",
        "moirs/CaseIB-v0",
        "moirs/CaseIIA-v0",
        "moirs/CaseIIB-v0",
        "moirs/CaseIII-v0",
    ]
    for env_id in moirs_gym.ENV_IDS:
        assert gym.spec(env_id).entry_point == "moirs_gym.env:DesignEnv"


@pytest.mark.parametrize("env_id", moirs_gym.ENV_IDS)
def test_check_env(env_id):
    env = make(env_id)
    gym_check_env(env.unwrapped)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(env.unwrapped, warn=True)
    assert [str(w.message) for w in caught if "stable_baselines3" in w.filename] == []
    assert isinstance(env.observation_space, gym.spaces.Dict)
    for space in env.observation_space.values():
        assert space.dtype == np.float32 and len(space.shape) == 1
        assert space.low.min() >= -1 and space.high.max() <= 1


@pytest.mark.parametrize("env_id", ["moirs/Design-v1", "moirs/CaseIII-v0"])
def test_action_mask_observation_passes_the_checkers_and_matches_the_mask(env_id):
    env = ActionMaskObservation(make(env_id))
    gym_check_env(env)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(env, warn=True)
    assert [str(w.message) for w in caught if "stable_baselines3" in w.filename] == []
    assert env.observation_space["action_mask"] == gym.spaces.MultiBinary(STOP + 1)
    steps, info = masked_episode(env, np.random.default_rng(1), seed=4)
    for obs, _, step_info in steps:
        assert env.observation_space.contains(obs) and obs["action_mask"].dtype == np.int8
        np.testing.assert_array_equal(obs["action_mask"].astype(bool), step_info["action_mask"])
    np.testing.assert_array_equal(steps[-1][0]["action_mask"], STOP_ONLY)  # the final observation's: STOP only
    np.testing.assert_array_equal(env.get_wrapper_attr("action_masks")(), STOP_ONLY)
    with pytest.raises(ValueError, match="action_mask"):
        ActionMaskObservation(env)


def test_action_mask_observation_in_a_vector_env_is_never_all_zero():
    vec = gym.vector.SyncVectorEnv([lambda: ActionMaskObservation(make("moirs/CaseIA-v0")) for _ in range(2)])
    obs, _ = vec.reset(seed=0)
    rng, ends = np.random.default_rng(0), 0
    for _ in range(20):
        assert obs["action_mask"].any(axis=1).all()
        obs, _, terminated, _, _ = vec.step(np.array([rng.choice(np.flatnonzero(m)) for m in obs["action_mask"]]))
        ends += int(terminated.sum())
    assert ends >= 2


@pytest.mark.parametrize("page", ["README.md", "docs/env.md"])
def test_the_docs_gymnasium_example_runs_as_written(page):
    (code,) = [b for b in re.findall(r"```python\n(.*?)```", (ROOT / page).read_text(), re.S) if "gym.make" in b]
    scope: dict = {}
    exec(code, scope)
    env = scope["env"]
    assert "gym.register_envs(moirs_gym)" in code
    np.testing.assert_array_equal(scope["mask"], env.unwrapped.action_masks())
    assert scope["mask"].any() and scope["mask"].dtype == bool


@pytest.mark.parametrize("env_id", moirs_gym.ENV_IDS)
def test_episodes_are_deterministic_for_a_seed(env_id):
    runs = []
    for _ in range(2):
        env, rng = make(env_id), np.random.default_rng(7)
        runs.append([masked_episode(env, rng, seed=123 + k)[0] for k in range(3)])
    for ep_a, ep_b in zip(*runs, strict=True):
        for (obs_a, r_a, info_a), (obs_b, r_b, info_b) in zip(ep_a, ep_b, strict=True):
            assert_same(obs_a, obs_b)
            assert r_a == r_b
            assert_same(comparable(info_a), comparable(info_b))


def test_random_distributions_draw_different_tasks_per_seed():
    env = gym.make("moirs/DesignFarm-v0")
    ids = {env.reset(seed=s)[1]["task_id"] for s in range(20)}
    assert len(ids) >= 18
    assert all(i.startswith("random-farm/train/") for i in ids)
    test_env = gym.make("moirs/DesignFarm-v0", split="test")
    assert test_env.reset(seed=0)[1]["task_id"].startswith("random-farm/test/")


def _check_random_episodes(env_id: str, episodes: int, **kwargs) -> None:
    env, rng = make(env_id, **kwargs), np.random.default_rng(0)
    env.reset(seed=0)
    conventional = env.unwrapped.task.conventional_only
    completed = 0
    for _ in range(episodes):
        steps, info = masked_episode(env, rng)
        assert not info["invalid_action"]
        assert len(steps) - 1 <= moirs_gym.MAX_EPISODE_STEPS
        design = Design.parse(info["design"], validate=False)
        design.validate(conventional_only=conventional)
        assert info["is_success"] == info["evaluation"]["feasible"]
        assert info["evaluation"]["composition"] == info["design"]
        completed += 1
    assert completed == episodes


@pytest.mark.parametrize("env_id", moirs_gym.ENV_IDS)
def test_200_random_masked_episodes_complete_valid_designs(env_id):
    _check_random_episodes(env_id, 200)


@pytest.mark.slow
@pytest.mark.parametrize("env_id", moirs_gym.ENV_IDS)
def test_1000_random_masked_episodes_every_id_full_splits(env_id):
    kwargs = {"num_tasks": None} if env_id in RANDOM_IDS else {}
    _check_random_episodes(env_id, 1000, **kwargs)


@pytest.mark.parametrize("env_id", moirs_gym.ENV_IDS)
def test_invalid_actions_end_the_episode_with_the_penalty(env_id):
    env = make(env_id)
    first_masked_gene = int(np.flatnonzero(~env.reset(seed=1)[1]["action_mask"])[0])  # an L gene
    for bad in (STOP, first_masked_gene, STOP + 5, -1):  # STOP is masked before 2 modules
        obs, info = env.reset(seed=1)
        obs, reward, terminated, truncated, info = env.step(bad)
        assert (reward, terminated, truncated, info["invalid_action"]) == (
            DEFAULT_REWARD.invalid_action,
            True,
            False,
            True,
        )
        assert info["is_success"] is False and "evaluation" not in info
        ref = reference_for(env.unwrapped.task)  # scored 0, as infeasible: a mean over final infos counts it
        assert (info.get("score"), info.get("reference_objective")) == ((0.0, ref.objective) if ref else (None, None))
        assert env.observation_space.contains(obs)
        np.testing.assert_array_equal(env.unwrapped.action_masks(), STOP_ONLY)


def test_mask_is_stop_only_before_a_reset_and_after_the_end():
    env = DesignEnv("case-I-A")
    np.testing.assert_array_equal(env.action_masks(), STOP_ONLY)
    steps, info = masked_episode(env, np.random.default_rng(0), seed=0)
    assert all(i["action_mask"].any() for _, _, i in steps)
    np.testing.assert_array_equal(info["action_mask"], STOP_ONLY)
    np.testing.assert_array_equal(env.action_masks(), STOP_ONLY)
    with pytest.raises(RuntimeError, match="reset"):  # the episode is over: STOP does not continue it
        env.step(STOP)
    logits = np.where(info["action_mask"], 0.0, -np.inf)  # a -inf masked sampler stays finite
    assert np.isfinite(np.exp(logits - logits.max()).sum())


def test_cached_masks_equal_masks_computed_gene_by_gene():
    """gene_mask caches by a summary of the prefix; every random prefix must get the computed mask."""
    rng = np.random.default_rng(0)
    for _ in range(300):
        conventional = bool(rng.integers(2))
        prefix: tuple = ()
        for _ in range(int(rng.integers(0, 6))):
            allowed = np.flatnonzero(_gene_mask_of(prefix, conventional))
            if not len(allowed):
                break
            prefix = (*prefix, ACTION_GENES[int(rng.choice(allowed))])
        assert np.array_equal(gene_mask(prefix, conventional), _gene_mask_of(prefix, conventional)), prefix


def test_mask_encodes_the_assembly_rules():
    env = DesignEnv("case-II-A")
    _, info = env.reset(seed=0)
    mask = info["action_mask"]
    assert not mask[STOP]  # fewer than 2 modules
    assert all(mask[i] == (g.variant == "H") for i, g in enumerate(ACTION_GENES))  # the first module is H
    lone_l = next(i for i, g in enumerate(ACTION_GENES) if g.variant == "L" and g.unit == 1 and g.twist == 0)
    h = next(i for i, g in enumerate(ACTION_GENES) if g.variant == "H" and g.unit == 1 and g.twist == 0)
    for _ in range(3):
        _, _, _, _, info = env.step(h)
    mask = info["action_mask"]
    assert mask[STOP]  # 3 DoF may end on H
    assert not any(mask[i] for i, g in enumerate(ACTION_GENES) if g.variant == "H")  # at most 3 H
    _, _, _, _, info = env.step(lone_l)
    assert info["action_mask"][STOP] and not any(
        info["action_mask"][i] for i, g in enumerate(ACTION_GENES) if g.variant == "H"
    )
    # The mask agrees with the rule checks gene by gene.
    genes = env.genes
    for i, g in enumerate(ACTION_GENES):
        try:
            check_gene(genes, g)
            allowed = True
        except ValueError:
            allowed = False
        assert info["action_mask"][i] == allowed
    assert info["action_mask"][STOP] == can_stop(genes)


def test_conventional_only_allows_twist_zero_only():
    env = gym.make("moirs/CaseIII-v0")
    _, info = env.reset(seed=0)
    allowed = [ACTION_GENES[i] for i in np.flatnonzero(info["action_mask"][:STOP])]
    assert allowed and all(g.twist == 0 for g in allowed)
    _, info = gym.make("moirs/CaseIIB-v0").reset(seed=0)
    assert any(ACTION_GENES[i].twist != 0 for i in np.flatnonzero(info["action_mask"][:STOP]))


def test_episode_ends_when_only_stop_is_left():
    env = DesignEnv("case-I-A")
    env.reset(seed=0)
    design = Design.parse("H1-H2-H3(S1)-L1-L2-L4(C1)")
    for k, gene in enumerate(design.genes):
        _, reward, terminated, _, info = env.step(ACTION_GENES.index(gene))
        assert terminated == (k == 5)
    assert info["design"] == design.format() and "evaluation" in info
    assert reward == pytest.approx(sum(info["reward_terms"].values()))
    env.reset(seed=0)  # after the third L no gene may follow (no H after an L): ends at 4 modules (docs/env.md)
    for k, gene in enumerate(Design.parse("H1-L1-L1-L1").genes):
        _, _, terminated, _, info = env.step(ACTION_GENES.index(gene))
        assert terminated == (k == 3)
    assert "evaluation" in info


def test_vector_env_autoreset_modes_return_the_infos_docs_env_md_says():
    """docs/env.md said SAME_STEP's info held the finished episode's mask; it holds the new episode's."""
    from gymnasium.vector import AutoresetMode

    stop = np.array([STOP])
    h, l_ = (ACTION_GENES.index(g) for g in Design.parse("H1-L1").genes)
    for mode in (AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP):
        vec = gym.make_vec("moirs/CaseIA-v0", num_envs=1, vector_kwargs={"autoreset_mode": mode})
        vec.reset(seed=0)
        vec.step(np.array([h]))
        vec.step(np.array([l_]))
        obs, _, terminated, _, info = vec.step(stop)
        assert terminated[0]
        if mode == AutoresetMode.SAME_STEP:  # the reset's info; the finished episode's under final_info
            assert info["design"][0] == "" and info["action_mask"][0].sum() > 1 and not obs["design"].any()
            final = info["final_info"]
            assert final["design"][0] == "H1-L1" and "evaluation" in final and "score" in final
            np.testing.assert_array_equal(final["action_mask"][0], STOP_ONLY)
        else:  # the finished episode's info; the next step resets and ignores its action
            assert info["design"][0] == "H1-L1" and "evaluation" in info
            np.testing.assert_array_equal(info["action_mask"][0], STOP_ONLY)
            _, reward, terminated, _, info = vec.step(stop)
            assert reward[0] == 0 and not terminated[0] and info["design"][0] == ""
        vec.close()


def test_an_action_mask_samples_once_cast_to_int8():
    env = gym.make("moirs/CaseIA-v0")
    _, info = env.reset(seed=0)
    with pytest.raises(AssertionError, match="int8"):  # Gymnasium's rule, as docs/env.md says
        env.action_space.sample(mask=info["action_mask"])
    assert info["action_mask"][env.action_space.sample(mask=info["action_mask"].astype(np.int8))]


def test_generating_design_solves_its_clutter_task_through_the_env():
    task = task_by_index("random-clutter", "test", 3)
    design = Design.parse(task.extra["generator"]["design"])
    env = gym.make("moirs/Design-v0", split="test")
    _, info = env.reset(seed=0, options={"task": task})
    assert info["task_id"] == "random-clutter/test/3"
    for gene in design.genes:
        _, reward, terminated, _, info = env.step(ACTION_GENES.index(gene))
        if terminated:
            break
    if not terminated:
        _, reward, terminated, _, info = env.step(STOP)
    assert terminated and info["is_success"] and info["reward_terms"]["success"] == DEFAULT_REWARD.success
    assert info["reward_terms"]["reach"] == 1.0 and info["reward_terms"]["collision"] == 0.0
    assert reward == pytest.approx(sum(info["reward_terms"].values())) and reward > DEFAULT_REWARD.success


def _final_step(env, design: Design, bad_action: bool = False):
    """Play ``design`` gene by gene (or one action its mask refuses) to the end: the last step's reward and info."""
    _, info = env.reset(seed=0)
    if bad_action:
        _, reward, _, _, info = env.step(int(np.flatnonzero(~info["action_mask"])[0]))
        return reward, info
    for gene in design.genes:
        _, reward, terminated, _, info = env.step(ACTION_GENES.index(gene))
        if terminated:
            return reward, info
    _, reward, _, _, info = env.step(STOP)
    return reward, info


def test_the_reward_weights_are_an_argument_of_the_env_reachable_from_gym_make():
    """The weights were module constants: a researcher could not change the reward without editing the package."""
    task = task_by_index("random-clutter", "test", 3)
    design = Design.parse(task.extra["generator"]["design"])
    weights = {"success": 5.0, "reach": 0.0, "objective": 2.0, "invalid_action": -9.0}
    default, changed = (gym.make("moirs/Design-v0", task=task, reward=r) for r in (None, weights))
    (r0, i0), (r1, i1) = _final_step(default, design), _final_step(changed, design)
    assert i0["is_success"] and i1["is_success"]
    t0, t1 = i0["reward_terms"], i1["reward_terms"]
    assert (t1["success"], t1["reach"]) == (5.0, 0.0) and t1["objective"] == pytest.approx(4 * t0["objective"])
    assert t1["torque"] == t0["torque"] and r1 == pytest.approx(sum(t1.values())) and r1 != pytest.approx(r0)
    assert _final_step(changed, design, bad_action=True)[0] == -9.0
    assert changed.unwrapped.reward == DEFAULT_REWARD.__class__(**{**DEFAULT_REWARD.__dict__, **weights})


@pytest.mark.parametrize(
    ("reward", "message"),
    [
        ({"succes": 1.0}, "reward: 'succes' is not a reward weight; expected one of reach, position_error"),
        ({"success": "2"}, "reward: success must be a finite number, got '2'"),
        ({"torque": float("nan")}, "reward: torque must be a finite number, got nan"),
        ({"error_scale": 0.0}, "reward: error_scale must be > 0 (metres), got 0.0"),
        ([1.0], "reward must be a mapping of reward weights or RewardWeights, got [1.0]"),
    ],
)
def test_bad_reward_weights_are_one_error_naming_the_field(reward, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        DesignEnv(task="case-I-A", reward=reward)


def test_a_task_pinned_on_the_test_split_is_served_without_its_generating_arm():
    task = task_by_index("random-dense", "test", 5)
    assert "design" in task.extra["generator"]
    env = gym.make("moirs/Design-v1", split="test")
    env.reset(seed=0, options={"task": task})
    assert "design" not in env.unwrapped.task.extra["generator"]
    assert env.unwrapped.task.key() == task.key()  # the same cell, scored against the same reference


def test_a_task_named_as_design_task_takes_it_pins_the_same_cell_without_its_arm():
    """``random-dense/test/5`` works for ``moirs-gym design --task``; the env's ``task`` and
    ``options['task']`` took only files and case names."""
    cell = task_by_index("random-dense", "test", 5)
    env = gym.make("moirs/Design-v1", split="test")
    _, info = env.reset(seed=0, options={"task": "random-dense/test/5"})
    assert info["task_key"] == cell.key() and "design" not in env.unwrapped.task.extra["generator"]
    fixed = gym.make("moirs/Design-v0", task="random-dense/test/5")  # the test cell, on the train split too
    assert fixed.reset(seed=1)[1]["task_key"] == cell.key()
    assert "design" not in fixed.unwrapped.task.extra["generator"]
    with pytest.raises(ValueError, match=r"options\['task'\]: 'nope/test/1': no task family 'nope'"):
        env.reset(options={"task": "nope/test/1"})
    long = "a" * 300 + "/test/1"  # too long a name for a file: an OSError (File name too long), not the keyword's
    with pytest.raises(ValueError, match=r"^task: 'a+\.\.\.a+/test/1': no task family"):
        gym.make("moirs/Design-v0", task=long)


def test_options_pin_a_task_and_limits_raise():
    env = gym.make("moirs/Design-v0", num_tasks=FEW_TASKS)
    path = moirs_gym.data.ENVS_DIR / "case_II_B.yaml"
    assert env.reset(seed=0, options={"task": str(path)})[1]["task_id"] == "case-II-B"
    task = load_task(path)
    assert env.reset(seed=0, options={"task": task})[1]["task_key"] == task.key()
    assert env.reset(seed=0)[1]["task_id"].startswith("random-clutter/train/")  # back to the distribution
    too_many_tsls = replace(task, tsls=tuple(TSL((0.3, 0.0, 0.1 * k)) for k in range(MAX_TSLS + 1)))
    with pytest.raises(ValueError, match="MAX_TSLS"):
        env.reset(options={"task": too_many_tsls})
    box = Obstacle(type="box", center=(0.5, 0.5, 0.5), size=(0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="MAX_OBSTACLES"):
        env.reset(options={"task": replace(task, obstacles=(box,) * (MAX_OBSTACLES + 1))})


def test_a_failed_reset_ends_the_old_episode():
    """A reset that raised had re-seeded np_random, yet step() went on with the old episode's design."""
    env = gym.make("moirs/CaseIA-v0")
    task = load_task(moirs_gym.data.ENVS_DIR / "case_I_A.yaml")
    too_many_tsls = replace(task, tsls=tuple(TSL((0.3, 0.0, 0.1 * k)) for k in range(MAX_TSLS + 1)))
    for bad_options in ({"task": too_many_tsls}, {"tsk": task}):
        _, info = env.reset(seed=0)
        env.step(int(np.flatnonzero(info["action_mask"])[0]))
        with pytest.raises(ValueError):
            env.reset(seed=1, options=bad_options)
        np.testing.assert_array_equal(env.unwrapped.action_masks(), STOP_ONLY)
        with pytest.raises(RuntimeError, match="reset"):
            env.step(int(np.flatnonzero(info["action_mask"])[0]))
    _, info = env.reset(seed=0)  # a reset that succeeds starts a fresh episode
    assert info["design"] == "" and info["action_mask"].sum() > 1


@pytest.mark.parametrize("env_id", moirs_gym.ENV_IDS)
def test_env_pickles_and_still_steps(env_id):
    env, rng = make(env_id), np.random.default_rng(3)
    _, info = env.reset(seed=5)
    env.step(int(rng.choice(np.flatnonzero(info["action_mask"]))))
    copy = pickle.loads(pickle.dumps(env))
    mask = env.unwrapped.action_masks()
    np.testing.assert_array_equal(copy.unwrapped.action_masks(), mask)
    while True:
        action = int(rng.choice(np.flatnonzero(env.unwrapped.action_masks())))
        a, b = env.step(action), copy.step(action)
        assert_same(a[0], b[0])
        assert a[1:4] == b[1:4]
        if a[2]:
            break
    assert a[4]["design"] == b[4]["design"] and "evaluation" in b[4]


@pytest.mark.parametrize("env_id", moirs_gym.ENV_IDS)
def test_action_masks_through_wrappers(env_id):
    env = RecordEpisodeStatistics(TimeLimit(make(env_id), max_episode_steps=10))
    _, info = env.reset(seed=2)
    np.testing.assert_array_equal(env.get_wrapper_attr("action_masks")(), info["action_mask"])
    vec = DummyVecEnv([lambda: make(env_id)])
    vec.seed(2)
    vec.reset()
    masks = get_action_masks(vec)
    assert masks.shape == (1, STOP + 1) and masks.dtype == bool and masks[0].any()


@pytest.mark.parametrize("env_id", moirs_gym.ENV_IDS)
def test_sync_vector_env_runs(env_id):
    vec = gym.vector.SyncVectorEnv([lambda: make(env_id) for _ in range(2)])
    vec.reset(seed=0)
    rng, ends = np.random.default_rng(0), 0
    for _ in range(20):
        masks = np.stack(vec.call("action_masks"))
        # After an episode ends the next step resets that env and ignores its action (its mask: STOP only).
        assert masks.any(axis=1).all()
        actions = np.array([rng.choice(np.flatnonzero(m)) for m in masks])
        _, rewards, terminated, truncated, infos = vec.step(actions)
        ends += int(terminated.sum())
        assert not infos.get("invalid_action", np.zeros(2, bool)).any()
    assert ends >= 2


@pytest.mark.parametrize("env_id", moirs_gym.ENV_IDS)
def test_sb3_subproc_vec_env_runs(env_id):
    # fork keeps the test quick (spawned workers re-import torch and numba); the benchmark uses the default.
    vec = SubprocVecEnv([lambda: make(env_id) for _ in range(2)], start_method="fork")
    try:
        vec.seed(0)
        vec.reset()
        rng, ends = np.random.default_rng(0), 0
        for _ in range(16):
            masks = get_action_masks(vec)
            assert masks.shape == (2, STOP + 1) and masks.any(axis=1).all()  # SB3 resets finished envs at once
            _, _, dones, infos = vec.step(np.array([rng.choice(np.flatnonzero(m)) for m in masks]))
            ends += int(dones.sum())
            assert not any(i.get("invalid_action", False) for i in infos)
        assert ends >= 2
    finally:
        vec.close()


def test_maskable_ppo_trains_a_few_steps():
    from sb3_contrib import MaskablePPO

    vec = DummyVecEnv([lambda: make("moirs/Design-v0") for _ in range(2)])
    model = MaskablePPO("MultiInputPolicy", vec, n_steps=16, batch_size=16, n_epochs=1, seed=0, device="cpu")
    model.learn(32)
    obs = vec.reset()
    action, _ = model.predict(obs, action_masks=get_action_masks(vec), deterministic=True)
    assert get_action_masks(vec)[np.arange(2), action].all()


@pytest.mark.parametrize("env_id", moirs_gym.ENV_IDS)
def test_render_rgb_array(env_id):
    env = make(env_id, render_mode="rgb_array", render_size=(96, 72))
    _, info = env.reset(seed=0)
    empty = env.render()  # no module yet: the scene alone
    assert empty.shape == (72, 96, 3) and empty.dtype == np.uint8
    masked_episode(env, np.random.default_rng(0))
    full = env.render()
    assert full.shape == (72, 96, 3) and full.dtype == np.uint8
    assert (full != empty).any()


def test_design_encoding_decodes_back_to_the_genes():
    """Each slot of the design observation holds its gene's one-hots and the valid flag, in the documented
    order (variant, unit, twist, link incl. none); the batched encoding is the single one row by row."""
    lib = load_library()
    tables = [list(lib.rules.order), list(lib.units), list(lib.twist_angles_deg), [None, *lib.links]]
    rng = np.random.default_rng(4)
    designs = [random_design(rng).genes for _ in range(300)] + [()]
    batch = encode_designs(designs)
    assert batch.dtype == np.float32 and batch.shape == (len(designs), encode_design(()).size)
    for genes, row in zip(designs, batch, strict=True):
        assert np.array_equal(row, encode_design(genes))
        slots = row.reshape(-1, sum(map(len, tables)) + 1)
        for i, slot in enumerate(slots):
            if i >= len(genes):
                assert not slot.any()
                continue
            assert slot[-1] == 1 and slot.sum() == 5
            decoded, offset = [], 0
            for table in tables:
                decoded.append(table[int(np.flatnonzero(slot[offset : offset + len(table)])[0])])
                offset += len(table)
            g = genes[i]
            assert decoded == [g.variant, g.unit, g.twist, g.link]


@pytest.mark.parametrize(
    ("kwargs", "text"),
    [
        ({"num_tasks": 1.5}, "num_tasks must be an integer >= 1"),
        ({"num_tasks": True}, "num_tasks must be an integer >= 1"),
        ({"num_tasks": "many"}, "num_tasks must be an integer >= 1"),
        ({"eval_seed": -1}, r"eval_seed must be an integer in 0..2\*\*32-1, got -1"),
        ({"eval_seed": 2**40}, "eval_seed must be an integer"),
        ({"eval_seed": 1.7}, "eval_seed must be an integer"),
        ({"objective_weight": "x"}, "objective_weight must be a finite number"),
        ({"render_size": "big"}, "render_size must be"),
        ({"render_size": (0, 10)}, "render_size must be"),
        ({"task": "nope.yaml"}, "^task: no such task file: 'nope.yaml'$"),  # it said "file: ..."
        ({"task": "case-i-a"}, "^task: no such task file: 'case-i-a'; did you mean case-I-A"),
    ],
)
def test_bad_constructor_arguments_name_the_argument(kwargs: dict, text: str):
    """Before, 1.5 tasks became 1 and -1 a seed, and "abc" failed inside int() without the argument's name."""
    with pytest.raises(ValueError, match=text):
        gym.make("moirs/Design-v0", **kwargs)


@pytest.mark.parametrize("weight", [1, 0.5, np.int64(1), np.uint8(2), np.float32(0.5)])
def test_objective_weight_takes_any_real_number(weight):
    """np.int64(1) was refused while 1 and np.float32 were taken."""
    env = gym.make("moirs/Design-v0", objective_weight=weight)
    assert env.unwrapped.objective_weight == float(weight) and type(env.unwrapped.objective_weight) is float


@pytest.mark.parametrize("weight", [True, np.True_, "1", float("inf"), float("nan"), -1, np.int64(-1)])
def test_objective_weight_refuses_bools_strings_and_non_finite(weight):
    with pytest.raises(ValueError, match="objective_weight must be a finite number >= 0"):
        gym.make("moirs/Design-v0", objective_weight=weight)


def test_another_task_on_design_v1_is_named_short_in_the_suite_error():
    """The error held the whole Task repr, and did not say what to pass."""
    with pytest.raises(ValueError, match=r"got task 'case-I-A' \(another task .* needs num_tasks=None too\)") as e:
        gym.make("moirs/Design-v1", task=load_task(moirs_gym.data.ENVS_DIR / "case_I_A.yaml"))
    assert len(str(e.value)) < 300
    assert gym.make("moirs/Design-v1", task="case-I-A", num_tasks=None).unwrapped.source.name == "case-I-A"


def test_making_design_v0_gives_no_upgrade_warning():
    """Gymnasium told every user of v0 to upgrade to v1, a different benchmark."""
    import subprocess
    import sys

    code = "import gymnasium, moirs_gym; gymnasium.make('moirs/Design-v0').close()"
    run = subprocess.run(
        [sys.executable, "-W", "error::DeprecationWarning", "-c", code], capture_output=True, text=True
    )
    assert run.returncode == 0, run.stderr[-1000:]


def test_a_design_longer_than_the_encoding_is_refused_not_spilled_into_the_next():
    """A gene tuple past MAX_MODULES slots would have written into the next design's row of the batch."""
    genes = random_design(np.random.default_rng(0), dof=6).genes
    with pytest.raises(ValueError, match="a design of 7 modules: the encoding holds at most 6"):
        encode_designs([(*genes, genes[-1]), genes[:2]])
    assert encode_designs([]).shape == (0, encode_design(()).size)
