"""LossModules TorchRL lacks (skill-model losses, ...)."""
from edl_torchrl.objectives.mi import DiscriminatorLoss, SkillModelLoss

__all__ = ["DiscriminatorLoss", "SkillModelLoss"]
