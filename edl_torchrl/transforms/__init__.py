"""Env transforms that know skills and rewards."""
from edl_torchrl.transforms.intrinsic_reward import IntrinsicReward
from edl_torchrl.transforms.lookup import find_skill_prior, find_transforms
from edl_torchrl.transforms.skill_prior import SkillPrior
from edl_torchrl.transforms.unit_skill_prior import UnitSkillPrior, evaluation_directions

__all__ = ["IntrinsicReward", "SkillPrior", "UnitSkillPrior", "evaluation_directions", "find_skill_prior", "find_transforms"]
