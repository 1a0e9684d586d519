"""VQ-VAE over states: EDL's Discover model (docs/reference.md §4.4).

The VQ-VAE maps a state s to the nearest of K codebook vectors e_k and decodes it back. After training,
each code k is a skill: its centroid ``c_k = decode(e_k)`` is the goal of skill k, its codebook vector e_k
is what the skill-conditioned policy sees, and the nearest-code assignment partitions the state space.

Faithful to the reference (``train_vqvae.py`` / ``VQVAEDensity``):

* inputs are normalised by a :class:`DatasetNormalizer` fitted once on the training states (mean and
  unbiased std, clamp to ±5); the decoder output is denormalised, so reconstructions are in raw units;
* encoder 2 → 128 → 128 → D and decoder D → 128 → 128 → 2 (ReLU), Xavier-uniform weights, zero biases;
* codebook K × D initialised U(−1/K, 1/K);
* straight-through estimator: the decoder reads the selected code from a *detached* codebook and its
  gradient is copied to the encoder output, so the codebook learns only through the VQ term of the loss
  (:class:`edl_torchrl.objectives.VQVAELoss`);
* no dead-code restarts (dead codes are detected by :meth:`VQVAE.dead_codes`; a restart is opt-in through
  :meth:`VQVAE.restart_dead_codes`).
"""
from __future__ import annotations

from typing import NamedTuple, Sequence

import torch
from torch import Tensor, nn

__all__ = ["DatasetNormalizer", "VQVAE", "VQVAEOutput"]


class DatasetNormalizer(nn.Module):
    """Per-dimension standardisation fitted once on a dataset (the reference's ``DatasetNormalizer``).

    ``forward(x) = clamp((x - mean) / std, -clamp, clamp)`` and ``denormalize(y) = y * std + mean``. The
    statistics are the dataset's mean and *unbiased* std (``torch.std``), with no floor, and never change
    after :meth:`fit` (unlike a running normaliser, so the frozen reward model cannot drift).
    """

    def __init__(self, dim: int, clamp: float = 5.0, enabled: bool = True, device: torch.device | str | None = None):
        super().__init__()
        self.clamp = float(clamp)
        self.enabled = bool(enabled)
        self.register_buffer("mean", torch.zeros(dim, device=device))
        self.register_buffer("std", torch.ones(dim, device=device))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool, device=device))

    @torch.no_grad()
    def fit(self, data: Tensor) -> "DatasetNormalizer":
        """Set mean and std from ``data`` [N, dim] (N >= 2)."""
        if data.ndim != 2 or data.shape[-1] != self.mean.shape[0]:
            raise ValueError(f"expected data of shape [N, {self.mean.shape[0]}], got {tuple(data.shape)}")
        if data.shape[0] < 2:
            raise ValueError("need at least 2 samples to fit a DatasetNormalizer")
        data = data.to(self.mean)
        self.mean.copy_(data.mean(0))
        self.std.copy_(data.std(0))
        if not bool((self.std > 0).all()):
            raise ValueError(f"a state dimension has zero variance (std={self.std.tolist()}); cannot normalise")
        self.fitted.fill_(True)
        return self

    def forward(self, x: Tensor) -> Tensor:
        if not self.enabled:
            return x
        return ((x - self.mean) / self.std).clamp(-self.clamp, self.clamp)

    def denormalize(self, y: Tensor) -> Tensor:
        if not self.enabled:
            return y
        return y * self.std + self.mean


class VQVAEOutput(NamedTuple):
    """What one VQ-VAE pass produces (all batch-first)."""

    z_e: Tensor  # encoder output [*B, D]
    code: Tensor  # nearest code index [*B] long
    z_q: Tensor  # codebook[code], NOT detached: gradient reaches the codebook (VQ term) [*B, D]
    reconstruction: Tensor  # decoded straight-through code, raw state units [*B, state_dim]


def _mlp(in_dim: int, hidden: Sequence[int], out_dim: int, device) -> nn.Sequential:
    """Linear/ReLU stack created without torch's default init (weights are set by ``reset_parameters``)."""
    device = torch.device(device) if device is not None else torch.device("cpu")
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.utils.skip_init(nn.Linear, in_dim, width, device=device), nn.ReLU()]
        in_dim = width
    layers.append(nn.utils.skip_init(nn.Linear, in_dim, out_dim, device=device))
    return nn.Sequential(*layers)


class VQVAE(nn.Module):
    """Vector-quantised auto-encoder of states; its codes are EDL's skills.

    Args:
        state_dim: size of a state (2 for the mazes).
        codebook_size: K, the number of codes = skills (reference: 10).
        code_size: D, the size of a codebook vector (reference: 16).
        hidden_sizes: encoder and decoder hidden widths (reference: two layers of 128).
        normalize_inputs: standardise inputs with a :class:`DatasetNormalizer` (reference: true).
        device: where parameters live.
        generator: torch.Generator used for the (Xavier / codebook) initialisation, for reproducibility
            without touching the global RNG; ``None`` uses the global RNG.
    """

    def __init__(
        self,
        state_dim: int = 2,
        codebook_size: int = 10,
        code_size: int = 16,
        hidden_sizes: Sequence[int] = (128, 128),
        normalize_inputs: bool = True,
        device: torch.device | str | None = None,
        generator: torch.Generator | None = None,
    ):
        super().__init__()
        if codebook_size < 1 or code_size < 1 or state_dim < 1:
            raise ValueError(
                f"state_dim, codebook_size and code_size must be >= 1, got {state_dim}, {codebook_size}, {code_size}"
            )
        self.state_dim, self.codebook_size, self.code_size = int(state_dim), int(codebook_size), int(code_size)
        self.hidden_sizes = tuple(int(h) for h in hidden_sizes)
        self.normalizer = DatasetNormalizer(state_dim, enabled=normalize_inputs, device=device)
        self.encoder = _mlp(state_dim, self.hidden_sizes, code_size, device)
        self.decoder = _mlp(code_size, self.hidden_sizes[::-1], state_dim, device)
        self.codebook = nn.Parameter(torch.empty(codebook_size, code_size, device=device))
        self.reset_parameters(generator)

    # ------------------------------------------------------------------ construction helpers
    @torch.no_grad()
    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """Xavier-uniform weights and zero biases (encoder, decoder); codebook U(-1/K, 1/K)."""
        for module in (*self.encoder, *self.decoder):
            if isinstance(module, nn.Linear):
                nn.init.xavier_uniform_(module.weight, generator=generator)
                nn.init.zeros_(module.bias)
        bound = 1.0 / self.codebook_size
        self.codebook.uniform_(-bound, bound, generator=generator)

    def config(self) -> dict:
        """Constructor arguments (for saving / rebuilding)."""
        return dict(
            state_dim=self.state_dim,
            codebook_size=self.codebook_size,
            code_size=self.code_size,
            hidden_sizes=list(self.hidden_sizes),
            normalize_inputs=self.normalizer.enabled,
        )

    def fit_normalizer(self, states: Tensor) -> "VQVAE":
        """Fit the input normaliser once on the training states [N, state_dim]."""
        self.normalizer.fit(states)
        return self

    # ------------------------------------------------------------------ core passes
    def _check_states(self, states: Tensor) -> None:
        if states.shape[-1] != self.state_dim:
            raise ValueError(f"expected states [..., {self.state_dim}], got {tuple(states.shape)}")

    def encode(self, states: Tensor) -> Tensor:
        """z_e(s) [*B, D]."""
        self._check_states(states)
        return self.encoder(self.normalizer(states))

    def code_distances(self, z_e: Tensor) -> Tensor:
        """Squared L2 distances from encodings [*B, D] to every codebook vector: [*B, K]."""
        codebook = self.codebook
        return (
            z_e.pow(2).sum(-1, keepdim=True)
            - 2.0 * z_e @ codebook.t()
            + codebook.pow(2).sum(-1)
        )

    def nearest_code(self, z_e: Tensor) -> Tensor:
        """argmin_k ||z_e - e_k||^2 [*B] long."""
        return self.code_distances(z_e.detach()).argmin(-1)

    def decode(self, codes: Tensor) -> Tensor:
        """Decode code vectors [*B, D] to raw-unit states [*B, state_dim] (decoder, then denormalise)."""
        return self.normalizer.denormalize(self.decoder(codes))

    def forward(self, states: Tensor) -> VQVAEOutput:
        """Encode, quantise and decode with the straight-through estimator."""
        z_e = self.encode(states)
        code = self.nearest_code(z_e)
        z_q = self.codebook[code]
        # Straight-through: the decoder sees the (detached) selected code; its gradient flows to z_e.
        decoder_input = z_e + (z_q.detach() - z_e).detach()
        return VQVAEOutput(z_e=z_e, code=code, z_q=z_q, reconstruction=self.decode(decoder_input))

    # ------------------------------------------------------------------ skill utilities (no grad)
    @torch.no_grad()
    def centroids(self) -> Tensor:
        """Skill centroids c_k = denorm(decode(e_k)) [K, state_dim]: the EDL goal of each skill."""
        return self.decode(self.codebook)

    @torch.no_grad()
    def assign(self, states: Tensor) -> Tensor:
        """Nearest-code index of each state [*B] long (the mode of q(z|s))."""
        return self.nearest_code(self.encode(states))

    @torch.no_grad()
    def posterior(self, states: Tensor) -> Tensor:
        """q(z|s): one-hot at the nearest code (paper eq. 27) [*B, K] float."""
        return torch.nn.functional.one_hot(self.assign(states), self.codebook_size).to(states.dtype)

    @torch.no_grad()
    def log_q_s_given_z(self, states: Tensor, skill_ids: Tensor | int) -> Tensor:
        """log q(s|z=k) = -||s - c_k||^2 up to a constant (the notebook's reward landscape) [*B]."""
        self._check_states(states)
        centroids = self.centroids()
        skill_ids = torch.as_tensor(skill_ids, device=states.device, dtype=torch.long)
        return -(states - centroids[skill_ids]).pow(2).sum(-1)

    @torch.no_grad()
    def code_usage(self, states: Tensor) -> Tensor:
        """How many of ``states`` [N, state_dim] are assigned to each code: [K] long."""
        return torch.bincount(self.assign(states.reshape(-1, self.state_dim)), minlength=self.codebook_size)

    @torch.no_grad()
    def dead_codes(self, states: Tensor) -> Tensor:
        """Indices of codes that no state in ``states`` is assigned to [n_dead] long."""
        return (self.code_usage(states) == 0).nonzero().flatten()

    @torch.no_grad()
    def restart_dead_codes(self, states: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """Move every dead code onto the encoding of a random training state (opt-in; the reference never does).

        Returns the indices of the restarted codes.
        """
        dead = self.dead_codes(states)
        if dead.numel():
            device = generator.device if generator is not None else states.device
            picks = torch.randint(0, states.shape[0], (dead.numel(),), generator=generator, device=device)
            self.codebook[dead] = self.encode(states[picks.to(states.device)])
        return dead
