"""Reward modules ``reward(td) -> Tensor[*B, 1]`` on transition tensordicts."""
from edl_torchrl.rewards.mi import ForwardMIReward, ReverseMIReward, log_prior
from edl_torchrl.rewards.edl import (
    EDLDenseReward,
    EDLGoalReward,
    EDLLogLikelihoodReward,
    EDLPosteriorReward,
    EDLSiblingRivalryReward,
    centroid_log_likelihood,
    goal_table,
)
from edl_torchrl.rewards.specs import EDL_REWARDS, EDLRewardSpec, edl_reward_spec, make_edl_reward
from edl_torchrl.rewards.metra import MetraReward, skill_directions
from edl_torchrl.rewards.shaping import PotentialShaping
from edl_torchrl.rewards.smm import SMMReward

__all__ = [
    "ForwardMIReward",
    "ReverseMIReward",
    "log_prior",
    "EDLDenseReward",
    "EDLGoalReward",
    "EDLLogLikelihoodReward",
    "EDLPosteriorReward",
    "EDLSiblingRivalryReward",
    "centroid_log_likelihood",
    "goal_table",
    "EDL_REWARDS",
    "EDLRewardSpec",
    "edl_reward_spec",
    "make_edl_reward",
    "MetraReward",
    "skill_directions",
    "PotentialShaping",
    "SMMReward",
]
