"""ScaledBeta: the reference's Beta policy distribution as one multivariate TorchRL-compatible distribution.

The reference (docs/reference.md §3.4) samples u ~ Beta(alpha, beta) per action dimension and acts with
a = (2u - 1) * 0.95; log pi is the Beta log-density of u summed over the action dims. TorchRL has no Beta
distribution, and a plain per-dimension ``torch.distributions.Beta`` gives ``[B, 2]`` log-probs, which
``ClipPPOLoss`` silently broadcasts into a per-dimension clipped objective (torchrl_notes §3). ``ScaledBeta``
is an ``Independent(Beta, 1)`` mapped affinely to [low, high], so ``log_prob`` returns one value per sample.

``log_prob`` includes the constant Jacobian ``-d * log(high - low)`` (the reference omits it; it cancels in
PPO ratios and shifts the entropy by a constant, so no gradient changes).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import distributions as D
from torch import nn

__all__ = ["ScaledBeta", "BetaConcentrations"]


class ScaledBeta(D.Independent):
    """Independent Beta over the last dim, rescaled from [0, 1] to [low, high] (default ±0.95).

    Args:
        concentration1: alpha ``[*B, A]`` (> 0).
        concentration0: beta ``[*B, A]`` (> 0).
        low, high: action bounds (floats or tensors broadcastable to ``[A]``).
        eps: clamp margin of u in (0, 1), so that boundary actions keep a finite log-prob.
    """

    arg_constraints = {}
    has_rsample = True

    def __init__(
        self,
        concentration1: torch.Tensor,
        concentration0: torch.Tensor,
        low: float | torch.Tensor = -0.95,
        high: float | torch.Tensor = 0.95,
        eps: float = 1e-6,
    ) -> None:
        if isinstance(low, (int, float)) and isinstance(high, (int, float)):
            # Python floats: no tensor creation per construction (the policy builds one per env step).
            if high <= low:
                raise ValueError(f"ScaledBeta needs high > low, got low={low}, high={high}")
            self.low, self.high, self.scale = float(low), float(high), float(high) - float(low)
            log_scale = math.log(self.scale)
        else:
            low_t = torch.as_tensor(low, dtype=concentration1.dtype, device=concentration1.device)
            high_t = torch.as_tensor(high, dtype=concentration1.dtype, device=concentration1.device)
            if (high_t <= low_t).any():
                raise ValueError(f"ScaledBeta needs high > low, got low={low}, high={high}")
            self.low, self.high, self.scale = low_t, high_t, high_t - low_t
            log_scale = torch.log(self.scale)
        self.eps = eps
        # the concentrations as given (D.Beta stacks them into a Dirichlet and indexes them back out on every
        # read); log B(alpha, beta) computed once per distribution, shared by log_prob and entropy
        self._alpha, self._beta = concentration1, concentration0
        self._log_beta_cache: torch.Tensor | None = None
        super().__init__(D.Beta(concentration1, concentration0), 1, validate_args=False)
        if isinstance(log_scale, float):
            self._log_scale_sum = log_scale * self.event_shape[-1]
        else:
            self._log_scale_sum = log_scale.expand(self.event_shape).sum()

    def _to_action(self, u: torch.Tensor) -> torch.Tensor:
        return self.low + self.scale * u.clamp(self.eps, 1 - self.eps)

    def _to_unit(self, action: torch.Tensor) -> torch.Tensor:
        return ((action - self.low) / self.scale).clamp(self.eps, 1 - self.eps)

    def sample(self, sample_shape: torch.Size = torch.Size()) -> torch.Tensor:
        with torch.no_grad():
            return self._to_action(self.base_dist.sample(sample_shape))

    def rsample(self, sample_shape: torch.Size = torch.Size()) -> torch.Tensor:
        return self._to_action(self.base_dist.rsample(sample_shape))

    def _log_beta_fn(self) -> torch.Tensor:
        if self._log_beta_cache is None:
            a, b = self._alpha, self._beta
            self._log_beta_cache = torch.lgamma(a) + torch.lgamma(b) - torch.lgamma(a + b)
        return self._log_beta_cache

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        # The Beta density written out (same value as Independent(Beta).log_prob, about half the autograd
        # nodes of torch's Dirichlet-based path: this runs in every PPO minibatch).
        u = self._to_unit(value)
        a, b = self._alpha, self._beta
        log_density = (a - 1) * torch.log(u) + (b - 1) * torch.log1p(-u) - self._log_beta_fn()
        return log_density.sum(-1) - self._log_scale_sum

    def entropy(self) -> torch.Tensor:
        a, b = self._alpha, self._beta
        entropy = (self._log_beta_fn() - (a - 1) * torch.digamma(a) - (b - 1) * torch.digamma(b)
                   + (a + b - 2) * torch.digamma(a + b))
        return entropy.sum(-1) + self._log_scale_sum

    @property
    def mean(self) -> torch.Tensor:
        return self._to_action(self.base_dist.mean)

    @property
    def mode(self) -> torch.Tensor:
        # (alpha - 1) / (alpha + beta - 2): defined because concentrations > 1 with the 1.05 offset.
        a, b = self._alpha, self._beta
        return self._to_action((a - 1) / (a + b - 2))

    @property
    def deterministic_sample(self) -> torch.Tensor:
        """Used by ``ExplorationType.DETERMINISTIC``: the mean action (always inside the bounds)."""
        return self.mean

    @property
    def variance(self) -> torch.Tensor:
        return self.base_dist.variance * self.scale**2

    @property
    def support(self):
        return D.constraints.independent(D.constraints.interval(self.low, self.high), 1)


class BetaConcentrations(nn.Module):
    """Map network outputs ``[*B, 2A]`` to ``(alpha, beta)``: softplus(x) + offset (reference §3.4: 1.05).

    The offset > 1 keeps the Beta unimodal with finite density at the edges; at x = 0 the concentrations are
    softplus(0) + 1.05 ≈ 1.743.
    """

    def __init__(self, offset: float = 1.05) -> None:
        super().__init__()
        self.offset = float(offset)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        alpha, beta = (F.softplus(x) + self.offset).chunk(2, dim=-1)
        return alpha, beta

    def extra_repr(self) -> str:
        return f"offset={self.offset}"
