"""The objective of a learned temporal distance: phi spreads explored states apart, one step at a time.

``d(a, b) = ||phi(a) - phi(b)||`` is trained to be as large as the dynamics allow (TLDR, Bae et al., CoRL 2024;
the constraint is METRA's, Park et al., ICLR 2024):

* maximise ``mean ||phi(a) - phi(b)||`` over random pairs of explored states,
* subject to ``||phi(s') - phi(s)|| <= ||s' - s||`` on every explored transition ``(s, s')``: METRA's ``<= 1``
  with each step measured by its own length, so that ``d`` comes in the state space's units and is at most
  the length of the shortest feasible path. No transition crosses a wall, so nothing stops phi from putting
  the two sides of a wall far apart; only the way round does.

The constraint is enforced by METRA's dual gradient descent (:func:`~edl_torchrl.objectives.metra.step_constraint`).
"""
from __future__ import annotations

import math

import torch
from tensordict import TensorDict
from torch import Tensor, nn

from edl_torchrl.objectives.metra import _check_dual, step_constraint

__all__ = ["TemporalDistanceLoss"]


class TemporalDistanceLoss(nn.Module):
    """``forward(s, s_next, a, b) -> TensorDict(loss_phi, loss_dual, dual_lambda, spread, constraint_violation)``.

    Args:
        phi: the representation ``[*B, D] -> [*B, d]`` being trained.
        dual_init: lambda's initial value (METRA: 30).
        slack: eps, the penalty's cap (METRA: 1e-3).
    ``s, s_next [B, D]`` are transitions that moved (``s_next != s``); ``a, b [B, D]`` random pairs of explored
    states. ``spread`` is the mean pair distance, ``constraint_violation`` the share of transitions whose phi
    step is longer than their own length by more than 10 eps.
    """

    def __init__(self, phi: nn.Module, *, dual_init: float = 30.0, slack: float = 1e-3) -> None:
        super().__init__()
        _check_dual(dual_init, slack)
        self.phi, self.slack = phi, float(slack)
        self.log_dual = nn.Parameter(torch.tensor(math.log(dual_init)))

    def forward(self, s: Tensor, s_next: Tensor, a: Tensor, b: Tensor) -> TensorDict:
        length = (s_next - s).norm(dim=-1, keepdim=True)
        if bool((length <= 0).any()):
            raise ValueError("every transition must move (drop the steps a wall stopped: they constrain nothing)")
        constraint = step_constraint((self.phi(s_next) - self.phi(s)) / length, self.log_dual, self.slack)
        spread = (self.phi(a) - self.phi(b)).norm(dim=-1).mean()
        return TensorDict(loss_phi=-spread + constraint["phi_term"], loss_dual=constraint["loss_dual"],
                          dual_lambda=constraint["dual_lambda"], spread=spread.detach(),
                          constraint_violation=constraint["constraint_violation"])
