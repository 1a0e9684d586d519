"""Reward modules ``reward(td) -> Tensor[*B, 1]`` on transition tensordicts."""
from edl_torchrl.rewards.mi import ForwardMIReward, ReverseMIReward, log_prior

__all__ = ["ForwardMIReward", "ReverseMIReward", "log_prior"]
