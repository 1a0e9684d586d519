"""VAELoss: the loss of SMM's density model (edl_reference.md §4.3).

``loss_vae = coeff * (beta * mean_batch[ sum_code KL(N(mu, sigma^2) || N(0, I)) ] + mean_{batch, dims}[(x - x_hat)^2])``

with x = [s', one_hot(z)]. The KL is summed over the code dims but the reconstruction error is averaged over
the input dims, as the reference (a quirk, §11.9, kept because it sets the KL/reconstruction balance).
Reference values: beta 0.5, coeff (``density_params.lambda``) 1.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from edl_torchrl.modules.vae import VAEDensity

__all__ = ["VAELoss"]


class VAELoss(LossModule):
    """Beta-VAE loss of a :class:`VAEDensity` on ``[state, skill]``; returns ``loss_vae``, ``reconstruction``, ``kl``.

    Args:
        density: the VAE.
        beta: weight of the KL term (reference 0.5).
        coeff: overall weight (reference ``density_params.lambda`` = 1).
        state_key, skill_key: entries read (defaults: s' and the one-hot skill).
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable entries: ``state`` (modelled state) and ``skill`` (the one-hot skill vector)."""

        state: NestedKey = ("next", "observation")
        skill: NestedKey = "skill"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_vae", "reconstruction", "kl"]

    def __init__(self, density: VAEDensity, *, beta: float = 0.5, coeff: float = 1.0,
                 state_key: NestedKey = ("next", "observation"), skill_key: NestedKey = "skill") -> None:
        super().__init__()
        if beta < 0:
            raise ValueError(f"beta must be >= 0, got {beta}")
        self.density = density
        self.beta, self.coeff = float(beta), float(coeff)
        self.set_keys(state=state_key, skill=skill_key)

    @property
    def functional(self) -> bool:
        return False

    @property
    def in_keys(self):
        return [self.tensor_keys.state, self.tensor_keys.skill]

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        x = VAEDensity.make_input(tensordict.get(self.tensor_keys.state), tensordict.get(self.tensor_keys.skill))
        reconstruction, mu, logvar = self.density(x)
        kl = 0.5 * (mu.pow(2) + logvar.exp() - 1.0 - logvar).sum(-1).mean()
        recon = (x - reconstruction).pow(2).mean()
        loss = self.coeff * (self.beta * kl + recon)
        return TensorDict(loss_vae=loss, reconstruction=recon.detach(), kl=kl.detach())
