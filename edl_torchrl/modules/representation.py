"""A state representation phi: S -> R^d whose steps are at most one unit long.

METRA (Park et al., ICLR 2024) trains phi under the constraint ``||phi(s) - phi(s')|| <= 1`` on every
observed transition ``(s, s')``. Distances in phi's space then lower-bound the number of env steps between
two states: a temporal distance, which goes around walls because no single step crosses them. The METRA
objective (:class:`~edl_torchrl.objectives.MetraLoss`) trains it; the METRA reward
(:class:`~edl_torchrl.rewards.MetraReward`) reads it; a learned distance to a goal can read it too.
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn
from torchrl.modules import MLP

from edl_torchrl.modules.activations import MaskFreeReLU

__all__ = ["StateRepresentation"]


class StateRepresentation(nn.Module):
    """``phi(observation [*B, obs_dim]) -> [*B, dim]``: a ReLU MLP (PyTorch's default init).

    Args:
        obs_dim: width of the observation (2 in the point mazes).
        dim: width of phi (METRA: the skill width; K for one-hot skills).
        hidden: hidden layer widths.
        input_scale: observations are multiplied by it first (the mazes' coordinates span about ±10; a
            scale keeps the first layer's inputs of order one without a data-dependent normaliser).
    """

    def __init__(self, obs_dim: int, dim: int, hidden: Sequence[int] = (256, 256), *, input_scale: float = 1.0,
                 device: torch.device | str | None = None) -> None:
        super().__init__()
        if obs_dim < 1 or dim < 1:
            raise ValueError(f"obs_dim and dim must be >= 1, got {obs_dim} and {dim}")
        self.obs_dim, self.dim, self.input_scale = int(obs_dim), int(dim), float(input_scale)
        self.net = MLP(in_features=obs_dim, out_features=dim, num_cells=list(hidden), activation_class=MaskFreeReLU,
                       device=device)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        if observation.shape[-1] != self.obs_dim:
            raise ValueError(f"observation must be [*B, {self.obs_dim}], got {tuple(observation.shape)}")
        return self.net(observation * self.input_scale)

    def step_lengths(self, observation: torch.Tensor, next_observation: torch.Tensor) -> torch.Tensor:
        """``||phi(s') - phi(s)||`` per transition ``[*B]``: at most 1 where the constraint holds."""
        return (self.forward(next_observation) - self.forward(observation)).norm(dim=-1)
