"""LeafSoftUpdate: TorchRL's ``SoftUpdate`` stepping the parameter tensors themselves.

``SoftUpdate.step`` lerps whole TensorDicts (``target.data.lerp_(source.data, tau)``), which for a loss
module's nested parameter TensorDicts builds new ``.data`` views at every nesting level on every call: a
sizeable share of an SMM update, whose networks are small. This subclass keeps SoftUpdate's set-up and
checks and replaces only ``step`` with one in-place ``lerp_`` per parameter tensor, found at each call
through the loss module's public ``<name>_params`` / ``target_<name>_params`` (so it follows ``.to()`` and
``load_state_dict``).
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from torchrl.objectives import LossModule, SoftUpdate

__all__ = ["LeafSoftUpdate"]


class LeafSoftUpdate(SoftUpdate):
    """``target <- (1 - tau) target + tau source`` for the named networks of ``loss_module``.

    Args:
        loss_module: a TorchRL loss with target parameters (e.g. ``SACLoss(..., delay_qvalue=True)``).
        networks: the networks with targets, as the loss names them (``"qvalue_network"``,
            ``"value_network"``): their ``<name>_params`` are lerped into ``target_<name>_params``.
        tau: the polyak weight of the source (``SoftUpdate``'s ``tau``).
    """

    def __init__(self, loss_module: LossModule, networks: Sequence[str], *, tau: float) -> None:
        super().__init__(loss_module, tau=tau)
        if not networks:
            raise ValueError("LeafSoftUpdate needs at least one network name")
        self.networks = tuple(networks)
        for name in self.networks:
            source, target = self._pair(name)
            if list(source.keys(True, True)) != list(target.keys(True, True)):
                raise ValueError(f"{name}: the target parameters do not mirror the source parameters")

    def _pair(self, name: str):
        try:
            return getattr(self.loss_module, f"{name}_params"), getattr(self.loss_module, f"target_{name}_params")
        except AttributeError as error:
            raise ValueError(f"the loss module has no parameters and targets named {name!r}") from error

    @torch.no_grad()
    def step(self) -> None:
        if not self.initialized:
            raise RuntimeError(f"{type(self).__name__} must be initialized (init_()) before calling step()")
        weight = 1.0 - self.eps
        for name in self.networks:
            source, target = self._pair(name)
            for target_leaf, source_leaf in zip(target.values(True, True), source.values(True, True)):
                target_leaf.lerp_(source_leaf, weight)
