"""LossModules TorchRL lacks (skill-model losses, ...)."""
from edl_torchrl.objectives.mi import DiscriminatorLoss, SkillModelLoss
from edl_torchrl.objectives.vqvae import VQVAELoss
from edl_torchrl.objectives.smm import FusedSACLoss, VAELoss
from edl_torchrl.objectives.soft_update import LeafSoftUpdate
from edl_torchrl.objectives.metra import MetraLoss, step_constraint
from edl_torchrl.objectives.temporal_distance import TemporalDistanceLoss

__all__ = [
    "DiscriminatorLoss",
    "SkillModelLoss",
    "VQVAELoss",
    "VAELoss",
    "FusedSACLoss",
    "LeafSoftUpdate",
    "MetraLoss",
    "step_constraint",
    "TemporalDistanceLoss",
]
