"""LossModules TorchRL lacks (skill-model losses, ...)."""
from edl_torchrl.objectives.mi import DiscriminatorLoss, SkillModelLoss
from edl_torchrl.objectives.vqvae import VQVAELoss

__all__ = ["DiscriminatorLoss", "SkillModelLoss", "VQVAELoss"]
