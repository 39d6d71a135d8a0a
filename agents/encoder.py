"""A features extractor that reads the cell as sets: each TSL attends over the obstacles.

SB3's default ``CombinedExtractor`` flattens the Dict observation into 2,716 numbers, so the policy
must learn the same obstacle features 48 times over and depends on the slot order the task file
happens to give. Here every obstacle and every TSL is embedded by one shared MLP; each TSL queries
the obstacles with cross-attention (which clutter is near *this* goal), and the sets are pooled
(masked mean and max), so the features do not depend on slot order. The design so far, the
occupancy grid and the task flags go through small linear layers beside them. No SB3 or torch
module does this for a Dict of padded sets, hence this one.
"""

from __future__ import annotations

import gymnasium as gym
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from moirs_gym.env import MAX_OBSTACLES, MAX_TSLS, OBSTACLE_FEATURES, TSL_FEATURES


def _mlp(n_in: int, dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, dim), nn.ReLU(), nn.Linear(dim, dim), nn.ReLU())


def _pool(x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Masked mean and max over a set (B, N, D) with ``valid`` (B, N); zeros for an empty set."""
    w = valid.unsqueeze(-1)
    count = w.sum(1).clamp(min=1.0)
    mean = (x * w).sum(1) / count
    maxed = x.masked_fill(w == 0, -1e4).max(1).values * (valid.sum(1, keepdim=True) > 0)
    return torch.cat([mean, maxed], dim=-1)


class SetFeatures(BaseFeaturesExtractor):
    """Permutation-invariant features of a ``moirs_gym`` observation (see the module docstring).

    Args:
        observation_space: the env's Dict space (``design``, ``tsls``, ``obstacles``, ``occupancy``, ``task``).
        dim: width of the element embeddings; the output has ``8 * dim`` features.
        heads: attention heads of the TSL -> obstacle attention.
    """

    def __init__(self, observation_space: gym.spaces.Dict, dim: int = 64, heads: int = 4) -> None:
        n_design = observation_space["design"].shape[0]
        n_grid = observation_space["occupancy"].shape[0]
        n_task = observation_space["task"].shape[0]
        super().__init__(observation_space, features_dim=8 * dim)
        self.dim = dim
        self.obstacle = _mlp(OBSTACLE_FEATURES, dim)
        self.tsl = _mlp(TSL_FEATURES, dim)
        # A learned "no obstacle" key, always present, so a TSL in an empty cell has something to attend to.
        self.empty = nn.Parameter(torch.zeros(1, 1, dim))
        self.attend = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.design = nn.Sequential(nn.Linear(n_design, 2 * dim), nn.ReLU())
        self.grid = nn.Sequential(nn.Linear(n_grid, dim), nn.ReLU())
        self.flags = nn.Sequential(nn.Linear(n_task, dim), nn.ReLU())

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Features (B, 8 * dim) of a batch of observations: pooled TSLs with the clutter they attend to, the
        pooled obstacles, then the design, occupancy grid and task flags."""
        b = obs["tsls"].shape[0]
        obstacles = obs["obstacles"].view(b, MAX_OBSTACLES, OBSTACLE_FEATURES)
        tsls = obs["tsls"].view(b, MAX_TSLS, TSL_FEATURES)
        o_valid, t_valid = obstacles[..., -1], tsls[..., -1]
        o = self.obstacle(obstacles)
        t = self.tsl(tsls)
        keys = torch.cat([self.empty.expand(b, 1, -1), o], dim=1)
        ignore = torch.cat([torch.zeros(b, 1, dtype=torch.bool, device=o.device), o_valid < 0.5], dim=1)
        near, _ = self.attend(t, keys, keys, key_padding_mask=ignore, need_weights=False)
        return torch.cat(
            [
                _pool(t + near, t_valid),  # 2 dim: the goals with their local clutter
                _pool(o, o_valid),  # 2 dim: the clutter as a whole
                self.design(obs["design"]),  # 2 dim
                self.grid(obs["occupancy"]),
                self.flags(obs["task"]),
            ],
            dim=-1,
        )
