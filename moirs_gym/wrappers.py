"""Wrappers of :class:`moirs_gym.env.DesignEnv` for frameworks that read the action mask from the observation."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class ActionMaskObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Adds the action mask to the (Dict) observation: ``obs["action_mask"]``, int8 0/1 over the action table.

    The convention of RLlib's and TorchRL's action-masking examples and of PettingZoo, whose policies
    see the mask as part of the observation; sb3-contrib's MaskablePPO reads ``env.action_masks()``
    instead, which still works through this wrapper (``get_wrapper_attr``). As
    :meth:`~moirs_gym.env.DesignEnv.action_masks`, the mask is never all zero.
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)  # env.spec records the wrapper (gym.make can rebuild it)
        gym.ObservationWrapper.__init__(self, env)
        if not isinstance(env.observation_space, spaces.Dict) or "action_mask" in env.observation_space.spaces:
            raise ValueError(f"ActionMaskObservation needs a Dict observation without 'action_mask', got {env}")
        self.observation_space = spaces.Dict(
            {**env.observation_space.spaces, "action_mask": spaces.MultiBinary(int(env.action_space.n))}
        )

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        """The env's observation with the current action mask added as ``action_mask`` (int8)."""
        return {**observation, "action_mask": self.env.get_wrapper_attr("action_masks")().astype(np.int8)}
