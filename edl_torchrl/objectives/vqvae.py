"""VQ-VAE loss (docs/reference.md §4.4): reconstruction in raw units + codebook term + β · commitment."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.objectives import LossModule

from edl_torchrl.modules.vqvae import VQVAE

__all__ = ["VQVAELoss"]


class VQVAELoss(LossModule):
    """Loss of a :class:`~edl_torchrl.modules.VQVAE`, per sample summed over dims and averaged over the batch.

    ``L = ||s - ŝ||² + ||e_k* - sg(z_e)||² + β ||z_e - sg(e_k*)||²``

    * ``loss_reconstruction``: ŝ is the straight-through reconstruction, *denormalised*, so the error is in
      raw state units as in the reference (not in normalised units).
    * ``loss_codebook``: moves the selected code towards the (detached) encoding; the only gradient the
      codebook receives.
    * ``loss_commitment``: β-weighted; keeps the encoder close to its code. β defaults to 1.5, the
      reference config (the paper's grid is 0.25-1.25).

    The sum of the ``loss_*`` entries is the total loss (TorchRL convention). Also returned, without
    gradient: ``num_codes_used`` in the batch and the code ``perplexity``.

    Reads ``tensordict[self.tensor_keys.observation]`` (default ``"observation"``, change with
    :meth:`set_keys`). :meth:`loss_terms` is the same computation on a plain tensor, for lean loops.
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable input key: ``observation``, the states to reconstruct [B, state_dim]."""

        observation: str = "observation"

    default_keys = _AcceptedKeys

    def __init__(self, vqvae: VQVAE, beta: float = 1.5):
        super().__init__()
        if beta < 0:
            raise ValueError(f"beta (commitment weight) must be >= 0, got {beta}")
        self.vqvae = vqvae
        self.beta = float(beta)

    @property
    def in_keys(self):
        return [self.tensor_keys.observation]

    @property
    def out_keys(self):
        return ["loss_reconstruction", "loss_codebook", "loss_commitment", "num_codes_used", "perplexity"]

    def _forward_value_estimator_keys(self, **kwargs) -> None:  # no value estimator
        pass

    def loss_terms(self, states: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """(reconstruction, codebook, β·commitment, codes [B]) for states [B, state_dim]."""
        out = self.vqvae(states)
        reconstruction = (states - out.reconstruction).pow(2).sum(-1).mean()
        codebook = (out.z_q - out.z_e.detach()).pow(2).sum(-1).mean()
        commitment = self.beta * (out.z_e - out.z_q.detach()).pow(2).sum(-1).mean()
        return reconstruction, codebook, commitment, out.code

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        states = tensordict.get(self.tensor_keys.observation)
        states = states.reshape(-1, states.shape[-1])
        reconstruction, codebook, commitment, code = self.loss_terms(states)
        with torch.no_grad():
            counts = torch.bincount(code, minlength=self.vqvae.codebook_size).to(states.dtype)
            probs = counts / counts.sum()
            perplexity = torch.exp(-(probs * probs.clamp_min(1e-12).log()).sum())
        return TensorDict(
            loss_reconstruction=reconstruction,
            loss_codebook=codebook,
            loss_commitment=commitment,
            num_codes_used=(counts > 0).sum(),
            perplexity=perplexity,
            batch_size=[],
        )
