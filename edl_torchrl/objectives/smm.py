"""Losses of the SMM explore stage: ``VAELoss`` (the density model) and ``FusedSACLoss`` (a faster SACLoss).

VAELoss (docs/reference.md §4.3):

``loss_vae = coeff * (beta * mean_batch[ sum_code KL(N(mu, sigma^2) || N(0, I)) ] + mean_{batch, dims}[(x - x_hat)^2])``

with x = [s', one_hot(z)]. The KL is summed over the code dims but the reconstruction error is averaged over
the input dims, as the reference (a quirk, §11.9, kept because it sets the KL/reconstruction balance).
Reference values: beta 0.5, coeff (``density_params.lambda``) 1.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.modules import TanhNormal
from torchrl.modules.distributions.utils import safetanh_noeps
from torchrl.objectives import LossModule, SACLoss

from edl_torchrl.modules.activations import mask_free_relu
from edl_torchrl.modules.vae import VAEDensity

__all__ = ["VAELoss", "FusedSACLoss"]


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


ACTOR_Q = ("min", "first")
"""What the actor loss maximises: ``min_i Q_i`` (TorchRL's SAC v2) or ``Q_1`` alone (the reference, §6)."""


class FusedSACLoss(SACLoss):
    """TorchRL's ``SACLoss`` (v2, fixed or learnt alpha) with its forward pass fused into plain tensor ops.

    Same constructor, parameters (``actor_network_params``, ``qvalue_network_params``, target copies),
    ``SoftUpdate`` and value estimator (TD(0) with ``("next", "terminated")``) as ``SACLoss``; the same losses
    and gradients (tested against ``SACLoss`` with identical noise):

    * ``loss_qvalue = mean_b sum_i (Q_i(s, a) - y)^2``, ``y = r + gamma (1 - terminated)
      (min_i Q_targ_i(s', a') - alpha log pi(a'|s'))``, ``a' ~ pi(.|s')`` without gradient;
    * ``loss_actor = mean_b [alpha log pi(a~|s) - min_i Q_i(s, a~)]`` through the reparameterised a~, with
      the Q parameters detached; ``actor_q="first"`` uses ``Q_1(s, a~)`` instead, as the reference's SAC
      (§6; not a ``SACLoss`` option).

    What is fused: SACLoss runs the twin critics through ``functorch.vmap`` over a TensorDict of stacked
    parameters and the actor through ``ProbabilisticActor.get_dist`` (a ``TanhNormal`` object per call),
    which costs several times the SMM networks' own arithmetic on CPU. Here the twin critics are one batched
    matmul per layer on the stacked parameters, and the tanh-Gaussian sample and log-prob are written out
    (TorchRL's ``safetanh`` and the ``TanhNormal`` formula, including the action-scale Jacobian).

    Requirements (checked): the actor is a ``ProbabilisticActor`` with a ``TanhNormal`` whose first module
    maps ``in_keys`` to ``(loc, scale)``; the Q network is a ``ValueOperator`` over a
    ``torchrl.modules.MLP`` of ``Linear`` layers with ReLU activations reading
    ``("observation", "action", "skill")``-like keys, concatenated in order; ``loss_function`` "l2" or
    "smooth_l1"; no prioritised weights, ``reduction="mean"``.
    """

    def __init__(self, actor_network, qvalue_network, *, actor_q: str = "min", **kwargs) -> None:
        if actor_q not in ACTOR_Q:
            raise ValueError(f"actor_q must be one of {ACTOR_Q}, got {actor_q!r}")
        self.actor_q = actor_q
        if kwargs.get("value_network") is not None:
            raise ValueError("FusedSACLoss implements SAC v2 (no value network)")
        if kwargs.get("reduction", "mean") != "mean":
            raise ValueError("FusedSACLoss supports reduction='mean' only")
        super().__init__(actor_network, qvalue_network, **kwargs)
        if self.loss_function not in ("l2", "smooth_l1"):
            raise ValueError(f"FusedSACLoss supports loss_function 'l2' or 'smooth_l1', got {self.loss_function!r}")
        dist_module = actor_network.module[-1] if len(actor_network.module) == 2 else None
        if getattr(dist_module, "distribution_class", None) is not TanhNormal:
            raise TypeError("FusedSACLoss needs a ProbabilisticActor (loc/scale module + TanhNormal)")
        dist_kwargs = dist_module.distribution_kwargs
        if dist_kwargs.get("tanh_loc", False):
            raise ValueError("FusedSACLoss needs TanhNormal(tanh_loc=False)")
        low = torch.as_tensor(dist_kwargs.get("low", -1.0), dtype=torch.float32)
        high = torch.as_tensor(dist_kwargs.get("high", 1.0), dtype=torch.float32)
        self.register_buffer("_action_loc", (high + low) / 2, persistent=False)
        self.register_buffer("_action_scale", (high - low) / 2, persistent=False)
        # the (loc, scale) module, called directly: it shares its parameters with ``actor_network_params``
        # (kept out of the module tree so that the state_dict is exactly SACLoss's)
        self.__dict__["_actor_head"] = actor_network.module[0]
        self._actor_in_keys = list(self._actor_head.in_keys)
        mlp = getattr(qvalue_network, "module", None)
        layers = list(mlp.children()) if isinstance(mlp, torch.nn.Sequential) else []
        linear_ids = [i for i, m in enumerate(layers) if isinstance(m, torch.nn.Linear)]
        others = [m for m in layers if not isinstance(m, torch.nn.Linear)]
        if not linear_ids or any(not isinstance(m, torch.nn.ReLU) for m in others) \
                or len(others) != len(linear_ids) - 1:
            raise TypeError("FusedSACLoss needs a Q network that is an MLP of Linear layers with ReLU between them")
        self._q_keys = [(("module", str(i), "weight"), ("module", str(i), "bias")) for i in linear_ids]
        self._q_in_keys = list(qvalue_network.in_keys)

    def _q_layers(self, params) -> list[tuple[torch.Tensor, torch.Tensor]]:
        return [(params.get(w), params.get(b)) for w, b in self._q_keys]

    def _twin_q(self, layers, inputs: list[torch.Tensor]) -> torch.Tensor:
        """``[n, B]`` values of the ``n`` critics stacked in ``layers`` on ``concat(inputs)`` ``[B, in]``."""
        x = torch.cat(inputs, -1)
        x = x.unsqueeze(0).expand(layers[0][0].shape[0], *x.shape)
        last = len(layers) - 1
        for i, (weight, bias) in enumerate(layers):
            x = torch.bmm(x, weight.transpose(1, 2)) + bias.unsqueeze(1)  # see SkillMixtureMLP._layers
            if i < last:
                x = mask_free_relu(x)
        return x.squeeze(-1)

    def _sample(self, inputs: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised ``TanhNormal`` sample and its log-prob (TorchRL's formula and RNG order)."""
        loc, scale = self._actor_head.module(*inputs)
        eps = torch.empty_like(loc).normal_()
        pre_tanh = loc + eps * scale
        log_prob = -((pre_tanh - loc) ** 2) / (2 * scale**2) - scale.log() - math.log(math.sqrt(2 * math.pi))
        # log|d tanh(u)/du| = 2 (log 2 - u - softplus(-2u)), plus the affine map's log-scale
        log_det = 2.0 * (math.log(2.0) - pre_tanh - F.softplus(-2.0 * pre_tanh)) + self._action_scale.log()
        action = safetanh_noeps(pre_tanh) * self._action_scale + self._action_loc
        return action, (log_prob - log_det).sum(-1)

    def _distance(self, prediction: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        if self.loss_function == "l2":
            return (prediction - target).pow(2)
        return F.smooth_l1_loss(prediction, target, reduction="none")

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        action_key = keys.action
        next_td = tensordict.get("next")
        with torch.no_grad():  # SACLoss's alpha: exp(log_alpha), log_alpha clamped to its bounds if it has any
            log_alpha = self.log_alpha
            if self.min_log_alpha is not None or self.max_log_alpha is not None:
                log_alpha = log_alpha.clamp(self.min_log_alpha, self.max_log_alpha)
            alpha = log_alpha.exp()
        with self.actor_network_params.to_module(self.actor_network):  # the loss's own actor parameters
            return self._losses(tensordict, next_td, alpha)

    def _losses(self, tensordict: TensorDictBase, next_td: TensorDictBase, alpha: torch.Tensor) -> TensorDictBase:
        keys = self.tensor_keys
        action_key = keys.action
        with torch.no_grad():
            next_inputs = [next_td.get(k) for k in self._actor_in_keys]
            next_action, next_log_prob = self._sample(next_inputs)
            next_q_inputs = [next_action if k == action_key else next_td.get(k) for k in self._q_in_keys]
            next_q = self._twin_q(self._q_layers(self.target_qvalue_network_params), next_q_inputs)
            next_value = (next_q - alpha * next_log_prob).min(0)[0]
            reward = next_td.get(keys.reward).squeeze(-1)
            not_terminated = (~next_td.get(keys.terminated)).squeeze(-1).to(reward.dtype)
            target = reward + self.value_estimator.gamma * not_terminated * next_value
        q_inputs = [tensordict.get(k) for k in self._q_in_keys]
        prediction = self._twin_q(self._q_layers(self.qvalue_network_params), q_inputs)
        loss_qvalue = self._distance(prediction, target.expand_as(prediction)).sum(0).mean()

        inputs = [tensordict.get(k) for k in self._actor_in_keys]
        new_action, log_prob = self._sample(inputs)
        detached = [(w.detach(), b.detach()) for w, b in self._q_layers(self.qvalue_network_params)]
        if self.actor_q == "first":  # the reference: Q1 only (more optimistic than the min of the twins)
            detached = [(w[:1], b[:1]) for w, b in detached]
        new_q_inputs = [new_action if k == action_key else tensordict.get(k) for k in self._q_in_keys]
        actor_value = self._twin_q(detached, new_q_inputs).min(0)[0]
        loss_actor = (alpha * log_prob - actor_value).mean()
        target_entropy = self.target_entropy
        loss_alpha = (-self.log_alpha * (log_prob.detach() + target_entropy) if target_entropy is not None
                      else torch.zeros_like(log_prob)).mean()
        tensordict.set(keys.priority, (prediction.detach() - target).abs().max(0)[0])
        return TensorDict(loss_actor=loss_actor, loss_qvalue=loss_qvalue, loss_alpha=loss_alpha,
                          alpha=alpha, entropy=-log_prob.detach().mean(), batch_size=[])
