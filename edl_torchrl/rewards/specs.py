"""The EDL recipes' rewards (``--reward``): one :class:`EDLRewardSpec` per name in :data:`EDL_REWARDS`.

A spec says everything the pipeline needs to know about a reward, so that nothing downstream tests names or
attributes: how to build it from a skill layout's ``reward_model``, whether it is Sibling Rivalry's terminal
reward (the recipe then collects sibling pairs), whether it needs the VQ-VAE itself, whether its model trains
alongside the policy (``reward.make_loss()``), whether reaching the goal completes an episode (the final-step
bootstrap rule of EDL without SR), and what ``reward_landscapes.png`` draws (and its colour limits).

A new reward is its module (anywhere) plus one entry in :data:`EDL_REWARDS`; the CLI's choices and help, the
pipeline and the figures read the registry.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from edl_torchrl.rewards.edl import (SUCCESS_RADIUS, EDLDenseReward, EDLLogLikelihoodReward, EDLPosteriorReward,
                                     EDLSiblingRivalryReward, centroid_log_likelihood, goal_table)
from edl_torchrl.rewards.mi import ReverseMIReward

__all__ = ["EDL_REWARDS", "REWARD_HELP", "EDLRewardSpec", "edl_reward_spec", "make_edl_reward", "reward_help"]

#: (reward module, states [N, 2], skill k) -> the value drawn at each state for skill k.
Landscape = Callable[[nn.Module, Tensor, int], Tensor]


@dataclass(frozen=True)
class EDLRewardSpec:
    """How the EDL recipes build and use one reward (see the module docstring)."""

    build: Callable[..., nn.Module]
    help: str
    sibling_rivalry: bool = False
    needs_vqvae: bool = False
    trains_model: bool = False
    completes_at_goal: bool = False
    landscape: Landscape | None = None
    landscape_limits: tuple[float | None, float | None] = (None, None)


def _goal_landscape(value: Callable[[Tensor, Tensor], Tensor]) -> Landscape:
    return lambda reward, states, k: value(states, reward.centroids[k].to(states))


def _posterior_landscape(reward: nn.Module, states: Tensor, k: int) -> Tensor:
    return (reward.vqvae.assign(states.to(reward.vqvae.codebook.device)) == k).float().cpu()


def _discriminator_landscape(reward: nn.Module, states: Tensor, k: int) -> Tensor:
    device = next(reward.discriminator.parameters()).device
    with torch.no_grad():
        return reward.discriminator(states.to(device)).log_softmax(-1)[..., k].cpu()


def _discriminator_reward(goals, **_: object) -> nn.Module:
    from edl_torchrl.modules import SkillDiscriminator

    num_skills = goal_table(goals).shape[0]
    return ReverseMIReward(SkillDiscriminator(num_skills), num_skills)


#: ``--reward`` name -> its spec.
EDL_REWARDS: dict[str, EDLRewardSpec] = {
    "dense": EDLRewardSpec(EDLDenseReward, "1[d <= 0.15] - d, EDL without SR", completes_at_goal=True,
                           landscape=_goal_landscape(lambda s, c: (s - c).norm(dim=-1).le(SUCCESS_RADIUS).float()
                                                     - (s - c).norm(dim=-1))),
    "loglik": EDLRewardSpec(
        EDLLogLikelihoodReward, "-||s' - c_z||^2, the paper's log q(s'|z)", completes_at_goal=True,
        landscape=_goal_landscape(centroid_log_likelihood), landscape_limits=(-20.0, 0.0)),  # the paper's Fig. 10
    "sr": EDLRewardSpec(EDLSiblingRivalryReward, "EDL + Sibling Rivalry's terminal reward with an anti-goal (the "
                        "paper's EDL)", sibling_rivalry=True,
                        landscape=_goal_landscape(lambda s, c: -(s - c).norm(dim=-1))),
    "posterior": EDLRewardSpec(EDLPosteriorReward, "q(z|s'), the VQ-VAE's nearest-code posterior", needs_vqvae=True,
                               landscape=_posterior_landscape),
    "discriminator": EDLRewardSpec(_discriminator_reward, "log q(z|s') - log p(z) with a skill discriminator "
                                   "trained alongside the policy (reverse MI on EDL's skills)", trains_model=True,
                                   landscape=_discriminator_landscape),
}


def edl_reward_spec(name: str) -> EDLRewardSpec:
    """The spec of ``--reward name`` (a ``ValueError`` naming the known rewards otherwise)."""
    if name not in EDL_REWARDS:
        raise ValueError(f"unknown EDL reward {name!r}; choose one of {tuple(EDL_REWARDS)}")
    return EDL_REWARDS[name]


def make_edl_reward(name: str, reward_model, **kwargs) -> nn.Module:
    """Build the EDL reward ``name`` from a skill layout's ``reward_model`` (goal table or VQ-VAE)."""
    return edl_reward_spec(name).build(reward_model, **kwargs)


def reward_help() -> str:
    """The ``--reward`` flag's help: every registered reward and what it is."""
    return "EDL's reward: " + "; ".join(f"{name} ({spec.help})" for name, spec in EDL_REWARDS.items())


#: The ``--reward`` flag's help text.
REWARD_HELP = reward_help()
