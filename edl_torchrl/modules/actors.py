"""Policy and critic builders: the reference's 2x128 ReLU MLPs as TorchRL modules (docs/reference.md §3.1-§3.6).

* :func:`make_beta_actor`: a ``ProbabilisticActor`` with a :class:`ScaledBeta` head reading
  ``("observation", "skill")`` (concentrations softplus + 1.05, §3.4);
* :func:`make_value_critic`: a ``ValueOperator`` V(observation, skill[, antigoal]);
* :func:`make_categorical_actor`: a ``ProbabilisticActor`` over K discrete actions (a meta-controller
  choosing skills);
* :class:`ConcatMLP`: concatenates its inputs, optionally normalises them (:class:`RunningNormalizer`, the
  reference's running normaliser, §3.2), then applies a ``torchrl.modules.MLP``.

Both builders record their arguments as the module's ``build_spec`` (:mod:`edl_torchrl.modules.specs`), so a
saved policy is rebuilt exactly.
"""
from __future__ import annotations

from typing import Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded, Categorical
from torchrl.modules import MLP, ProbabilisticActor, ValueOperator

from edl_torchrl.modules.activations import MaskFreeReLU
from edl_torchrl.modules.distributions import BetaConcentrations, ScaledBeta
from edl_torchrl.modules.specs import record_spec

__all__ = [
    "RunningNormalizer",
    "ConcatMLP",
    "make_beta_actor",
    "make_categorical_actor",
    "make_value_critic",
]


class RunningNormalizer(nn.Module):
    """The reference's running input normaliser (``base/modules/normalization.py``, docs/reference.md §3.2).

    Cumulative sums with no decay: ``sum = 0``, ``sumsq = eps``, ``count = eps`` (eps = 0.01) at init;
    ``mean = sum / count``, ``var = max(sumsq / count - mean^2, eps)`` (so std >= 0.1), output
    ``clamp((x - mean) / std, -5, 5)``. In training mode the statistics are first updated with the raw batch
    (the reference's quirk); in eval mode they are frozen. It normalises *every* input dim it sees, the
    one-hot skill dims included, as the reference does when ``normalize_inputs=true``.
    """

    def __init__(self, num_features: int, eps: float = 0.01, clip: float = 5.0, device=None) -> None:
        super().__init__()
        self.eps, self.clip = float(eps), float(clip)
        self.register_buffer("running_sum", torch.zeros(num_features, device=device))
        self.register_buffer("running_sumsq", torch.full((num_features,), self.eps, device=device))
        self.register_buffer("count", torch.full((), self.eps, device=device))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Accumulate statistics of a batch ``[..., F]``."""
        flat = x.detach().reshape(-1, x.shape[-1])
        self.running_sum += flat.sum(0)
        self.running_sumsq += flat.pow(2).sum(0)
        self.count += flat.shape[0]

    @property
    def mean(self) -> torch.Tensor:
        return self.running_sum / self.count

    @property
    def std(self) -> torch.Tensor:
        var = self.running_sumsq / self.count - self.mean.pow(2)
        return var.clamp_min(self.eps).sqrt()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.training:
            self.update(x)
        return ((x - self.mean) / self.std).clamp(-self.clip, self.clip)

    def denormalize(self, z: torch.Tensor) -> torch.Tensor:
        return z * self.std + self.mean


class ConcatMLP(nn.Module):
    """``MLP(norm(cat(inputs, -1)))``: ReLU hidden layers, PyTorch default init (as ``create_nn``, §3.1)."""

    def __init__(
        self,
        in_features: int,
        out_features: int,
        hidden: Sequence[int] = (128, 128),
        *,
        normalize_inputs: bool = False,
        activation_class: type[nn.Module] = MaskFreeReLU,
        device=None,
    ) -> None:
        super().__init__()
        self.normalizer = RunningNormalizer(in_features, device=device) if normalize_inputs else None
        self.mlp = MLP(
            in_features=in_features,
            out_features=out_features,
            num_cells=list(hidden),
            activation_class=activation_class,
            device=device,
        )

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        x = inputs[0] if len(inputs) == 1 else torch.cat(inputs, dim=-1)
        if self.normalizer is not None:
            x = self.normalizer(x)
        return self.mlp(x)


def make_beta_actor(
    obs_dim: int,
    skill_dim: int,
    hidden: Sequence[int] = (128, 128),
    in_keys: Sequence[str] = ("observation", "skill"),
    *,
    action_dim: int = 2,
    action_low: float = -0.95,
    action_high: float = 0.95,
    concentration_offset: float = 1.05,
    normalize_inputs: bool = False,
    extra_in_dim: int = 0,
    device: torch.device | str | None = None,
) -> ProbabilisticActor:
    """Beta policy pi(a | s, z) of the reference (§3.4) as a ``ProbabilisticActor``.

    The MLP maps ``cat(in_keys)`` (``obs_dim + skill_dim + extra_in_dim`` features) to 2·A values;
    alpha, beta = softplus(.) + ``concentration_offset``; the action is ScaledBeta on
    [``action_low``, ``action_high``], its summed log-prob stored under ``"action_log_prob"``.
    At init alpha ≈ beta ≈ 1.74 and the action std ≈ 0.45 (§12). The arguments are recorded as the
    actor's ``build_spec`` (see :mod:`edl_torchrl.modules.specs`).
    """
    spec = dict(obs_dim=obs_dim, skill_dim=skill_dim, hidden=tuple(hidden), in_keys=tuple(in_keys),
                action_dim=action_dim, action_low=action_low, action_high=action_high,
                concentration_offset=concentration_offset, normalize_inputs=normalize_inputs,
                extra_in_dim=extra_in_dim)
    in_dim = obs_dim + skill_dim + extra_in_dim
    net = _BetaParamsNet(
        ConcatMLP(in_dim, 2 * action_dim, hidden, normalize_inputs=normalize_inputs, device=device),
        BetaConcentrations(concentration_offset),
    )
    module = TensorDictModule(net, in_keys=list(in_keys), out_keys=["concentration1", "concentration0"])
    actor = ProbabilisticActor(
        module,
        in_keys=["concentration1", "concentration0"],
        distribution_class=ScaledBeta,
        distribution_kwargs={"low": action_low, "high": action_high},
        return_log_prob=True,
        spec=Bounded(action_low, action_high, shape=(action_dim,), device=device),
    )
    return record_spec(actor, "make_beta_actor", **spec)


class _BetaParamsNet(nn.Module):
    def __init__(self, body: ConcatMLP, head: BetaConcentrations) -> None:
        super().__init__()
        self.body, self.head = body, head

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.head(self.body(*inputs))


def make_value_critic(
    in_dim: int,
    hidden: Sequence[int] = (128, 128),
    in_keys: Sequence[str] = ("observation", "skill"),
    *,
    normalize_inputs: bool = False,
    device: torch.device | str | None = None,
) -> ValueOperator:
    """State-value critic V(cat(in_keys)) -> ``"state_value"`` (§3.6); add ``"antigoal"`` for Sibling Rivalry."""
    critic = ValueOperator(ConcatMLP(in_dim, 1, hidden, normalize_inputs=normalize_inputs, device=device),
                           in_keys=list(in_keys))
    return record_spec(critic, "make_value_critic", in_dim=in_dim, hidden=tuple(hidden), in_keys=tuple(in_keys),
                       normalize_inputs=normalize_inputs)


def make_categorical_actor(
    obs_dim: int,
    num_actions: int,
    hidden: Sequence[int] = (64, 64),
    in_keys: Sequence[str] = ("observation",),
    *,
    normalize_inputs: bool = True,
    device: torch.device | str | None = None,
) -> ProbabilisticActor:
    """pi(k | s) over ``num_actions`` discrete actions as a ``ProbabilisticActor``: an MLP on ``cat(in_keys)``
    writes ``"logits"``; the action is the index ``k`` (long) with its log-prob in ``"action_log_prob"``.
    The arguments are recorded as the actor's ``build_spec``."""
    if isinstance(num_actions, bool) or not isinstance(num_actions, int) or num_actions < 1:
        raise ValueError(f"num_actions must be a positive int, got {num_actions!r}")
    net = ConcatMLP(obs_dim, num_actions, hidden, normalize_inputs=normalize_inputs, device=device)
    actor = ProbabilisticActor(
        TensorDictModule(net, in_keys=list(in_keys), out_keys=["logits"]),
        in_keys=["logits"],
        distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
        spec=Categorical(num_actions, device=device),
    )
    return record_spec(actor, "make_categorical_actor", obs_dim=obs_dim, num_actions=num_actions,
                       hidden=tuple(hidden), in_keys=tuple(in_keys), normalize_inputs=normalize_inputs)
