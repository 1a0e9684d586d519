"""Env transforms that know skills and rewards."""
from edl_torchrl.transforms.intrinsic_reward import IntrinsicReward
from edl_torchrl.transforms.lookup import find_skill_prior, find_transforms
from edl_torchrl.transforms.skill_prior import SkillPrior

__all__ = ["IntrinsicReward", "SkillPrior", "find_skill_prior", "find_transforms"]
