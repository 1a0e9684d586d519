"""IntrinsicReward: write ``reward_module(transition)`` into ``("next", "reward")``.

One transform serves the three places an intrinsic reward is needed (torchrl_notes §2.4):

* a collected PPO batch, right before GAE: ``IntrinsicReward(reward)(batch)`` (calls :meth:`forward`);
* replay-buffer samples: ``ReplayBuffer(..., transform=IntrinsicReward(reward))`` recomputes the reward at
  every ``sample()`` from raw ``(s, z, a, s')``, leaving the storage untouched;
* inside an env (``TransformedEnv(env, Compose(SkillPrior(K), IntrinsicReward(reward), RewardSum()))``),
  for evaluation rollouts with frozen models.

The reward module is any ``nn.Module`` with ``forward(td) -> Tensor[*B, 1]`` reading transition keys (root
``"observation"``, ``"skill_id"``, ``"skill"``, ``"action"`` and ``("next", ...)``). The env's own reward is
kept once under ``("next", "extrinsic_reward")``: applying the transform twice (e.g. a second relabelling
with an updated model) does not overwrite it with the previous intrinsic value.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

__all__ = ["IntrinsicReward"]


class IntrinsicReward(Transform):
    """Replace the reward by an intrinsic one computed on transitions with the current reward module.

    Args:
        reward_module: ``nn.Module`` mapping a transition TensorDict to a ``[*B, 1]`` reward.
        reward_key: where the learner reads its reward (inside ``"next"``).
        extrinsic_key: where the env's reward is kept (inside ``"next"``); ``None`` drops it.
        scale: multiplier ν applied to the module's output (the reference's ``im_params.nu``, 1 by default).
        grad: compute under ``torch.no_grad()`` unless True (rewards are targets, never differentiated).
    """

    def __init__(
        self,
        reward_module: nn.Module,
        *,
        reward_key: str = "reward",
        extrinsic_key: str | None = "extrinsic_reward",
        scale: float = 1.0,
        grad: bool = False,
    ) -> None:
        if not callable(reward_module):
            raise TypeError(f"reward_module must be a callable nn.Module, got {type(reward_module).__name__}")
        super().__init__(in_keys=[], out_keys=[reward_key])
        self.reward_module = reward_module
        self.reward_key, self.extrinsic_key = reward_key, extrinsic_key
        self.scale = float(scale)
        self.grad = bool(grad)

    def _compute(self, transition: TensorDictBase) -> torch.Tensor:
        with torch.set_grad_enabled(self.grad):
            reward = self.reward_module(transition)
        if isinstance(reward, TensorDictBase):  # a TensorDictModule: read its reward entry
            reward = reward.get(("next", self.reward_key))
        expected = (*transition.batch_size, 1)
        if reward.shape != expected:
            if reward.shape == transition.batch_size:
                reward = reward.unsqueeze(-1)
            else:
                raise ValueError(
                    f"reward_module must return shape {list(expected)} (or {list(transition.batch_size)}), "
                    f"got {list(reward.shape)}"
                )
        return reward * self.scale if self.scale != 1.0 else reward

    def _write(self, transition: TensorDictBase, next_td: TensorDictBase) -> None:
        # Write into next_td directly: parent.set("next", child) may store a cast copy (torchrl_notes §2.3).
        if self.extrinsic_key is not None and self.extrinsic_key not in next_td.keys():
            extrinsic = next_td.get(self.reward_key, None)
            if extrinsic is None:
                extrinsic = torch.zeros(*next_td.batch_size, 1, device=next_td.device)
            next_td.set(self.extrinsic_key, extrinsic)
        next_td.set(self.reward_key, self._compute(transition))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Relabel a transition TensorDict (collected batch, replay-buffer sample) in place and return it."""
        next_td = tensordict.get("next", None)
        if next_td is None:
            raise KeyError('IntrinsicReward.forward needs transition data with a "next" entry (s, z, a, next s)')
        self._write(tensordict, next_td)
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        transition = tensordict.exclude("next")
        transition.set("next", next_tensordict)
        self._write(transition, next_tensordict)
        return next_tensordict

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict

    def transform_reward_spec(self, reward_spec: Composite) -> Composite:
        if self.reward_key not in reward_spec.keys():
            reward_spec[self.reward_key] = Unbounded(shape=(*reward_spec.shape, 1), device=reward_spec.device)
        if self.extrinsic_key is not None:
            reward_spec[self.extrinsic_key] = reward_spec[self.reward_key].clone()
        return reward_spec

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}({type(self.reward_module).__name__}, extrinsic_key={self.extrinsic_key!r})"
