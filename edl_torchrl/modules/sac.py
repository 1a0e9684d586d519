"""SAC networks for SMM: a mixture of skill-conditioned tanh-Gaussian policies and twin Q critics.

SMM (docs/reference.md §4.3) explores with a mixture of K policies π(a|s, z), z drawn once per episode by the
``SkillPrior``. Two parameterisations:

* ``separate_policies=True``: K independent MLPs, kept as stacked weights ``W[K, in, out]``. Every layer runs
  all K heads with one batched matmul and the one-hot skill selects each row's head at the end, so a
  sample's gradient reaches only its own skill's weights (exactly zero for the others) — the mixture of
  policies of the SMM paper.
* ``separate_policies=False``: one network on ``[s, one_hot(z)]``, which is what the reference code builds
  (``ReparamTrickPolicy`` on 6 inputs).

Networks follow the reference: 3 hidden layers of 128 (``num_layers`` unset → 4 in ``create_nn``; paper
Table 4 says 2: pass ``hidden=(128, 128)``), ReLU, PyTorch's default init. The policy head outputs the mean
and log-std of a Gaussian, log-std clamped to [−20, 2] (§3.5), and TorchRL's ``TanhNormal`` squashes and
scales the sample to the action spec's [−0.95, 0.95].
"""
from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from tensordict.nn import TensorDictModule

from edl_torchrl.modules.activations import MaskFreeReLU, mask_free_relu
from edl_torchrl.utils.compat import bound_size

__all__ = ["SkillMixtureMLP", "GaussianHead", "make_mixture_actor", "make_q_critic", "make_state_value"]

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
#: ``SkillMixtureMLP(routing=...)``: each row through its own head only, or all heads mixed by the skill vector.
ROUTINGS = ("gather", "dense")


class SkillMixtureMLP(nn.Module):
    """K independent ReLU MLPs with stacked weights, one per skill, selected per row by a one-hot skill.

    ``forward(observation [*B, I], skill [*B, K]) -> [*B, O]``: row b gets ``MLP_k(observation_b)`` for
    ``k = argmax skill_b``; heads a row does not select get an exact zero gradient from it.

    ``routing="gather"`` (default) runs each row through its own head only: rows are sorted by skill into a
    ``[K, m, I]`` block (m = the largest skill count, shorter heads padded with zero rows whose outputs are
    dropped) and each layer is one batched matmul, about 1/K of the arithmetic of running every head on
    every row. ``routing="dense"`` runs all heads on all rows and mixes them by the skill vector
    (``sum_k skill_bk * MLP_k(observation_b)``): K x the arithmetic, but a soft skill vector blends the heads.
    """

    def __init__(self, in_features: int, out_features: int, num_skills: int,
                 hidden: Sequence[int] = (128, 128, 128), device: torch.device | str | None = None,
                 routing: str = "gather") -> None:
        super().__init__()
        if num_skills < 1:
            raise ValueError(f"num_skills must be >= 1, got {num_skills}")
        if routing not in ROUTINGS:
            raise ValueError(f"routing must be one of {ROUTINGS}, got {routing!r}")
        sizes = [in_features, *hidden, out_features]
        self.num_skills, self.routing = num_skills, routing
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
            # nn.Linear's default init (kaiming-uniform a=sqrt(5) == U(-1/sqrt(fan_in), 1/sqrt(fan_in)))
            bound = 1.0 / math.sqrt(fan_in)
            self.weights.append(nn.Parameter(torch.empty(num_skills, fan_in, fan_out, device=device).uniform_(-bound, bound)))
            self.biases.append(nn.Parameter(torch.empty(num_skills, 1, fan_out, device=device).uniform_(-bound, bound)))

    def forward(self, observation: torch.Tensor, skill: torch.Tensor) -> torch.Tensor:
        if skill.shape[-1] != self.num_skills:
            raise ValueError(f"skill must be [*B, {self.num_skills}] (one-hot), got {tuple(skill.shape)}")
        batch_shape = observation.shape[:-1]
        flat_obs, flat_skill = observation.reshape(-1, observation.shape[-1]), skill.reshape(-1, self.num_skills)
        out = self._gathered(flat_obs, flat_skill) if self.routing == "gather" else self._dense(flat_obs, flat_skill)
        return out.reshape(*batch_shape, out.shape[-1])

    def _layers(self, x: torch.Tensor) -> torch.Tensor:
        """All K heads on ``x`` ``[K, m, I]`` (or ``[1, m, I]``, broadcast) -> ``[K, m, O]``."""
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            # bmm, then the bias: baddbmm first broadcasts the bias into its output (a slow strided copy),
            # while the add fuses with the ReLU under torch.compile
            x = torch.bmm(x.expand(self.num_skills, -1, -1) if i == 0 else x, w) + b
            if i < last:
                x = mask_free_relu(x)
        return x

    def _dense(self, observation: torch.Tensor, skill: torch.Tensor) -> torch.Tensor:
        x = self._layers(observation.unsqueeze(0))  # [K, B, O]
        select = skill.transpose(0, 1).unsqueeze(-1).to(x.dtype)  # [K, B, 1]
        return (x * select).sum(0)

    def _gathered(self, observation: torch.Tensor, skill: torch.Tensor) -> torch.Tensor:
        """Each row through its own head: rows scattered into per-head blocks padded to the largest count."""
        n, k = observation.shape[0], self.num_skills
        if n == 0:
            return observation.new_empty(0, self.weights[-1].shape[-1])
        skill_id = skill.argmax(-1)
        one_hot = torch.nn.functional.one_hot(skill_id, k)  # [n, K]
        counts = one_hot.sum(0)  # [K] (bincount's shape depends on the data)
        width = int(counts.max())  # one host read per call (free on the CPU)
        # always true (pigeonhole); under torch.compile they bound the data-dependent width for Inductor
        bound_size(width * k >= n)
        bound_size(width <= n)
        rank = (one_hot.cumsum(0) - 1).gather(1, skill_id.unsqueeze(1)).squeeze(1)  # order among its head's rows
        slot = skill_id * width + rank  # row of the padded [K * width] block
        block = observation.new_zeros(k * width, observation.shape[-1]).index_copy_(0, slot, observation)
        return self._layers(block.view(k, width, -1)).reshape(k * width, -1).index_select(0, slot)


class _SharedSkillMLP(nn.Module):
    """One ReLU MLP on ``[observation, skill]`` (the reference's conditioned policy)."""

    def __init__(self, in_features: int, out_features: int, hidden: Sequence[int], device=None) -> None:
        super().__init__()
        self.net = MLP(in_features=in_features, out_features=out_features, num_cells=list(hidden),
                       activation_class=MaskFreeReLU, device=device)

    def forward(self, observation: torch.Tensor, skill: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([observation, skill.to(observation.dtype)], -1))


class GaussianHead(nn.Module):
    """Wraps a network whose output is ``[mean, log_std]`` and returns ``(loc, scale)`` for ``TanhNormal``.

    log-std is clamped to [−20, 2] as the reference's ``ReparamTrickPolicy`` (§3.5).
    """

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, observation: torch.Tensor, skill: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc, log_std = self.net(observation, skill).chunk(2, -1)
        return loc, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX).exp()


def make_mixture_actor(
    num_skills: int,
    obs_dim: int = 2,
    action_dim: int = 2,
    *,
    hidden: Sequence[int] = (128, 128, 128),
    separate_policies: bool = True,
    routing: str = "gather",
    action_low: float = -0.95,
    action_high: float = 0.95,
    in_keys: Sequence[str] = ("observation", "skill"),
    device: torch.device | str = "cpu",
) -> ProbabilisticActor:
    """The SMM mixture actor: ``ProbabilisticActor`` with a ``TanhNormal`` on ``[action_low, action_high]``.

    Reads ``in_keys`` (observation, one-hot skill), writes ``"loc"``, ``"scale"``, ``"action"`` and
    ``"action_log_prob"``. ``separate_policies`` chooses K stacked MLPs (SMM's mixture) or one network
    conditioned on the one-hot (the reference code); ``routing`` how the K policies are evaluated
    (:class:`SkillMixtureMLP`). ``hidden=(128,)*3`` follows the reference code, ``(128, 128)`` the paper's
    Table 4.
    """
    if len(in_keys) != 2:
        raise ValueError(f"in_keys must name (observation, skill), got {in_keys!r}")
    if separate_policies:
        net = SkillMixtureMLP(obs_dim, 2 * action_dim, num_skills, hidden, device=device, routing=routing)
    else:
        net = _SharedSkillMLP(obs_dim + num_skills, 2 * action_dim, hidden, device=device)
    spec = Bounded(action_low, action_high, shape=(action_dim,), device=device)
    module = TensorDictModule(GaussianHead(net), in_keys=list(in_keys), out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        spec=spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": spec.space.low, "high": spec.space.high, "tanh_loc": False},
        return_log_prob=True,
    )


def make_q_critic(
    num_skills: int,
    obs_dim: int = 2,
    action_dim: int = 2,
    *,
    hidden: Sequence[int] = (128, 128, 128),
    in_keys: Sequence[str] = ("observation", "action", "skill"),
    device: torch.device | str = "cpu",
) -> ValueOperator:
    """Q(s, a, z): a ``ValueOperator`` MLP on ``concat(s, a, one_hot z)`` → ``"state_action_value"``.

    Shared across skills and conditioned on the one-hot, as the reference's critics (8 → 128×3 → 1).
    ``SACLoss(num_qvalue_nets=2)`` makes the twin copies.
    """
    net = MLP(in_features=obs_dim + action_dim + num_skills, out_features=1, num_cells=list(hidden),
              activation_class=MaskFreeReLU, device=device)
    return ValueOperator(net, in_keys=list(in_keys), out_keys=["state_action_value"])


def make_state_value(
    num_skills: int,
    obs_dim: int = 2,
    *,
    hidden: Sequence[int] = (128, 128, 128),
    in_keys: Sequence[str] = ("observation", "skill"),
    device: torch.device | str = "cpu",
) -> ValueOperator:
    """V(s, z): a ``ValueOperator`` MLP on ``concat(s, one_hot z)`` → ``"state_value"`` (the reference's SAC v1
    value network, 6 → 128×3 → 1; ``SACLoss(value_network=...)`` adds its polyak target)."""
    net = MLP(in_features=obs_dim + num_skills, out_features=1, num_cells=list(hidden),
              activation_class=MaskFreeReLU, device=device)
    return ValueOperator(net, in_keys=list(in_keys), out_keys=["state_value"])
