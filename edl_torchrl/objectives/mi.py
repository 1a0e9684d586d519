"""LossModules of the MI baselines' skill models (docs/reference.md §4.1, §4.2).

* :class:`DiscriminatorLoss`: cross-entropy CE(q(. | s'), z), mean over the batch, times ``lambda`` (1);
* :class:`SkillModelLoss`: mean over the batch of ||s' - mu(z)||^2 (summed over state dims), times ``lambda``.

Both read ``"skill_id"`` and ``("next", "observation")`` and return a TensorDict with ``loss_*`` (the only
entries to sum and backpropagate) and detached diagnostics (``accuracy``, ``mse``).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives import LossModule

__all__ = ["DiscriminatorLoss", "SkillModelLoss"]


class _SkillModelLossBase(LossModule):
    @dataclass
    class _AcceptedKeys:
        """Configurable entries: ``state`` (the discriminated state) and ``skill_id``."""

        state: NestedKey = ("next", "observation")
        skill_id: NestedKey = "skill_id"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(self, model: nn.Module, *, state_key: NestedKey, skill_id_key: NestedKey, coeff: float) -> None:
        super().__init__()
        self.model = model
        self.coeff = float(coeff)
        self.set_keys(state=state_key, skill_id=skill_id_key)

    @property
    def functional(self) -> bool:
        return False

    @property
    def in_keys(self):
        return [self.tensor_keys.state, self.tensor_keys.skill_id]

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass


class DiscriminatorLoss(_SkillModelLossBase):
    """Cross-entropy of a skill discriminator q(z | s') on (s', z) pairs; reports ``accuracy``.

    Args:
        discriminator: module mapping states to ``[*B, K]`` logits (:class:`SkillDiscriminator`).
        coeff: the reference's ``im_params.lambda`` (1).
    """

    out_keys = ["loss_discriminator", "accuracy"]

    def __init__(self, discriminator: nn.Module, *, state_key: NestedKey = ("next", "observation"),
                 skill_id_key: NestedKey = "skill_id", coeff: float = 1.0) -> None:
        super().__init__(discriminator, state_key=state_key, skill_id_key=skill_id_key, coeff=coeff)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        state = tensordict.get(self.tensor_keys.state)
        skill_id = tensordict.get(self.tensor_keys.skill_id).long()
        logits = self.model(state)
        logits = logits.reshape(-1, logits.shape[-1])
        target = skill_id.reshape(-1)
        loss = F.cross_entropy(logits, target)
        accuracy = (logits.detach().argmax(-1) == target).float().mean()
        return TensorDict(loss_discriminator=self.coeff * loss, accuracy=accuracy)


class SkillModelLoss(_SkillModelLossBase):
    """Squared error of a Gaussian skill model q(s' | z): mean_batch ||s' - mu(z)||^2; reports ``mse``.

    With a normalising skill model (``normalize_inputs=True``) the error is measured in normalised units and
    the model's output normaliser is updated after the loss, as the reference's ``SkillDynamics``.
    """

    out_keys = ["loss_skill_model", "mse"]

    def __init__(self, skill_model: nn.Module, *, state_key: NestedKey = ("next", "observation"),
                 skill_id_key: NestedKey = "skill_id", coeff: float = 1.0) -> None:
        super().__init__(skill_model, state_key=state_key, skill_id_key=skill_id_key, coeff=coeff)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        state = tensordict.get(self.tensor_keys.state)
        skill_id = tensordict.get(self.tensor_keys.skill_id).long()
        normalizer = getattr(self.model, "output_normalizer", None)
        if normalizer is not None:
            target = ((state - normalizer.mean) / normalizer.std).clamp(-normalizer.clip, normalizer.clip)
            prediction = self.model.forward_normalized(skill_id)
        else:
            target, prediction = state, self.model(skill_id)
        mse = (target - prediction).pow(2).sum(-1).mean()
        if normalizer is not None:
            self.model.update_normalizer(state)
        return TensorDict(loss_skill_model=self.coeff * mse, mse=mse.detach())
