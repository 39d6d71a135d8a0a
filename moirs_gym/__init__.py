"""moirs-gym: design custom modular manipulators (MOIRs Mark-2) for cluttered work-cells.

Importing the package registers the Gymnasium environments listed in :data:`ENV_IDS` (only the
registry entries: the environment module, the simulator and the evaluator load on ``gymnasium.make``).
"""

from __future__ import annotations

# Before the slow imports: in a process starting one of the package's commands, this one makes a Ctrl-C
# while they load one "interrupted" line, not a traceback (errors.quiet_ctrl_c_while_loading).
from moirs_gym import errors  # noqa: F401  # isort: skip
import warnings
from importlib.metadata import PackageNotFoundError, version

from gymnasium.envs.registration import register

# First: in a source checkout, moirs_gym.data makes moirs_gym.agents, .assets and .envs importable.
from moirs_gym import data  # noqa: F401

try:
    __version__ = version("moirs-gym")
except PackageNotFoundError:  # running from a checkout that was never installed
    __version__ = "0.0.0+unknown"

MAX_EPISODE_STEPS = 7  # at most 6 genes and STOP: the episode always ends before the limit

# id -> keyword arguments of moirs_gym.env.DesignEnv (a task distribution or a case study)
_ENV_KWARGS = {
    "moirs/Design-v0": {"task": "random-clutter"},
    # v1: the random-dense family, trained on the suite's pool (moirs_gym.suite), scored in info["score"]
    "moirs/Design-v1": {"task": "random-dense", "num_tasks": "suite"},
    "moirs/DesignFarm-v0": {"task": "random-farm"},
    "moirs/CaseIA-v0": {"task": "case-I-A"},
    "moirs/CaseIB-v0": {"task": "case-I-B"},
    "moirs/CaseIIA-v0": {"task": "case-II-A"},
    "moirs/CaseIIB-v0": {"task": "case-II-B"},
    "moirs/CaseIII-v0": {"task": "case-III"},
}

ENV_IDS: list[str] = []
for _env_id, _kwargs in _ENV_KWARGS.items():
    register(
        id=_env_id,
        entry_point="moirs_gym.env:DesignEnv",
        kwargs=dict(_kwargs),
        max_episode_steps=MAX_EPISODE_STEPS,
    )
    ENV_IDS.append(_env_id)

# Gymnasium reads v1 as the newer version of v0 and tells everyone who makes v0 to upgrade; here they are
# two benchmarks (v0 random-clutter, v1 the dense suite), and v0 is the one train.py trains on by default.
warnings.filterwarnings(
    "ignore", message=r".*The environment moirs/Design-v0 is out of date", category=DeprecationWarning
)

__all__ = ["ENV_IDS", "MAX_EPISODE_STEPS", "__version__"]
