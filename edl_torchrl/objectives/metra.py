"""METRA's representation objective and its dual variable (Park et al., ICLR 2024).

phi maximises the reward ``(phi(s') - phi(s))^T z`` on replay transitions subject to
``||phi(s) - phi(s')||^2 <= 1``, by dual gradient descent with a slack eps:

* ``loss_phi = -mean[ reward + lambda * min(eps, 1 - ||phi(s) - phi(s')||^2) ]`` (lambda held fixed);
* ``loss_dual = log(lambda) * mean[ min(eps, 1 - ||phi(s) - phi(s')||^2) ]`` (phi held fixed): lambda grows
  while the constraint is violated on average and shrinks once it holds with slack.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn

if TYPE_CHECKING:  # a type only: objectives never import rewards
    from edl_torchrl.rewards.metra import MetraReward

__all__ = ["MetraLoss", "step_constraint"]


def step_constraint(steps: torch.Tensor, log_dual: torch.Tensor, slack: float) -> dict[str, torch.Tensor]:
    """The constraint ``||phi(s') - phi(s)|| <= 1`` on ``steps = phi(s') - phi(s)`` ``[B, d]`` by dual gradient
    descent: ``phi_term`` (add it to phi's loss; lambda held fixed), ``loss_dual`` (lambda's loss; phi held
    fixed), ``dual_lambda`` and ``constraint_violation`` (share of steps longer than 1 + 10 eps)."""
    squared = steps.pow(2).sum(-1)
    penalty = (1.0 - squared).clamp(max=slack)
    dual = log_dual.exp()
    return {"phi_term": -(dual.detach() * penalty).mean(), "loss_dual": log_dual * penalty.detach().mean(),
            "dual_lambda": dual.detach(),
            "constraint_violation": (squared.detach().sqrt() > 1.0 + 10 * slack).float().mean()}


def _check_dual(dual_init: float, slack: float) -> None:
    if dual_init <= 0 or slack < 0:
        raise ValueError(f"dual_init must be > 0 and slack >= 0, got {dual_init} and {slack}")


class MetraLoss(nn.Module):
    """``forward(td) -> TensorDict(loss_phi, loss_dual, dual_lambda, phi_objective, constraint_violation)``.

    Args:
        reward: the :class:`~edl_torchrl.rewards.MetraReward` whose phi is trained.
        dual_init: lambda's initial value (METRA: 30).
        slack: eps, the penalty's cap (METRA: 1e-3).
    ``constraint_violation`` is the share of the batch's transitions with ``||Delta phi|| > 1 + 10 eps``.
    """

    def __init__(self, reward: MetraReward, *, dual_init: float = 30.0, slack: float = 1e-3) -> None:
        super().__init__()
        _check_dual(dual_init, slack)
        self.reward, self.slack = reward, float(slack)
        self.log_dual = nn.Parameter(torch.tensor(math.log(dual_init)))

    @property
    def phi(self) -> nn.Module:
        return self.reward.phi

    def forward(self, td: TensorDictBase) -> TensorDict:
        steps = self.reward.phi_steps(td)
        objective = (steps * self.reward.directions(td)).sum(-1)
        constraint = step_constraint(steps, self.log_dual, self.slack)
        return TensorDict(loss_phi=-objective.mean() + constraint["phi_term"], loss_dual=constraint["loss_dual"],
                          dual_lambda=constraint["dual_lambda"], phi_objective=objective.detach().mean(),
                          constraint_violation=constraint["constraint_violation"])
