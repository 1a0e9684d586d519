"""VAEDensity: the density model q(s'|z) of SMM's novelty reward (docs/reference.md §4.3).

A Gaussian VAE over x = [s', one_hot(z)] (6 dims on the mazes). Encoder x → 128×3 → (μ, log σ²) of a
64-dim code, decoder code → 128×3 → x̂, as the reference's ``VAEDensity`` (no input normaliser). The decoder
reconstructs the one-hot dims too, as the reference does.

``novelty(x)`` = Σ_dims (x − x̂)² with a *sampled* code (stochastic, as the reference); it is large where the
VAE has seen few states of that skill, so it rewards visiting rarely seen (s', z).
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn
from torchrl.modules import MLP

from edl_torchrl.modules.activations import MaskFreeReLU

__all__ = ["VAEDensity"]


class VAEDensity(nn.Module):
    """Gaussian VAE density model over ``[state, skill]`` inputs.

    Args:
        input_dim: width of x (state dim + skill dim; 2 + 4 on the mazes).
        code_size: latent size (reference 64).
        hidden: hidden widths of encoder and decoder (reference (128, 128, 128): ``num_layers`` 4).
        device: parameter device.

    ``forward(x)`` returns ``(reconstruction, mu, logvar)`` with a reparameterised code sample.
    """

    def __init__(self, input_dim: int, code_size: int = 64, hidden: Sequence[int] = (128, 128, 128),
                 device: torch.device | str | None = None) -> None:
        super().__init__()
        if input_dim < 1 or code_size < 1:
            raise ValueError(f"input_dim and code_size must be >= 1, got {input_dim}, {code_size}")
        self.input_dim, self.code_size = int(input_dim), int(code_size)
        self.encoder = MLP(in_features=input_dim, out_features=2 * code_size, num_cells=list(hidden),
                           activation_class=MaskFreeReLU, device=device)
        self.decoder = MLP(in_features=code_size, out_features=input_dim, num_cells=list(hidden),
                           activation_class=MaskFreeReLU, device=device)

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mu, logvar)`` of q(c | x), each ``[*B, code_size]``."""
        mu, logvar = self.encoder(x).chunk(2, -1)
        return mu, logvar

    def decode(self, code: torch.Tensor) -> torch.Tensor:
        return self.decoder(code)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        if x.shape[-1] != self.input_dim:
            raise ValueError(f"VAEDensity expects inputs [*B, {self.input_dim}], got {tuple(x.shape)}")
        mu, logvar = self.encode(x)
        code = mu + (0.5 * logvar).exp() * torch.randn_like(mu)
        return self.decode(code), mu, logvar

    def novelty(self, x: torch.Tensor) -> torch.Tensor:
        """Σ over input dims of (x − x̂)² with a sampled code, ``[*B]`` (the reference's novelty)."""
        reconstruction, _, _ = self(x)
        return (x - reconstruction).pow(2).sum(-1)

    @staticmethod
    def make_input(state: torch.Tensor, skill: torch.Tensor) -> torch.Tensor:
        """x = [state, skill] (skill: the one-hot the policy sees)."""
        return torch.cat([state, skill.to(state.dtype)], -1)
