"""``FusedClipPPOLoss``: TorchRL's ``ClipPPOLoss`` with its forward pass written in plain tensor ops.

The Learn stage runs 2000 PPO minibatch steps per epoch. On its small networks about 40% of a
``ClipPPOLoss`` step is TensorDict/TensorDictModule dispatch (``ProbabilisticActor.get_dist``, the critic's
``TensorDictModule`` call, the output TensorDicts of both, the loss's own shallow clone, ``named_apply`` of
the reduction), not arithmetic. This subclass keeps ``ClipPPOLoss``'s constructor, state_dict, keys and
outputs and computes the same values with the same tensor operations, calling the networks' inner
``nn.Module``s on tensors (tested equal to ``ClipPPOLoss``: losses, logged scalars, gradients, parameters
after a few Adam steps, running-normaliser statistics).
"""
from __future__ import annotations

from collections.abc import Mapping

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictModule, ProbabilisticTensorDictSequential, TensorDictModuleBase
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.ppo import _broadcast_advantage_to_log_weight, _check_advantage_broadcast
from torchrl.objectives.utils import _clip_value_loss, distance_loss

from edl_torchrl.modules.distributions import ScaledBeta

__all__ = ["FusedClipPPOLoss"]


class FusedClipPPOLoss(ClipPPOLoss):
    """``ClipPPOLoss`` for a :class:`~edl_torchrl.modules.ScaledBeta` actor, without per-call TensorDict work.

    Same constructor, parameters, buffers (``clip_epsilon``, ``entropy_coeff``, ``critic_coeff``), tensor keys
    and output entries as ``ClipPPOLoss`` (``loss_objective``, ``clip_fraction``, ``kl_approx``, ``entropy``,
    ``loss_entropy``, ``loss_critic``, ``ESS``, ``max_ratio``, ``mean_ratio``, plus ``value_clip_fraction`` /
    ``explained_variance`` when enabled); the same values and gradients (tested against ``ClipPPOLoss``):

    * log pi(a|s) from ``ScaledBeta`` built on the actor's concentrations, ratio r = exp(log pi - log pi_old);
    * ``loss_objective = -mean(min(r A, clip(r, 1 - eps, 1 + eps) A))`` (clipping acts on log r);
    * ``loss_entropy = -entropy_coeff * mean(H[pi])``, the analytic ScaledBeta entropy (ClipPPOLoss would
      switch to a Monte-Carlo estimate if it were not finite, which needs non-finite or zero concentrations,
      impossible with :class:`~edl_torchrl.modules.BetaConcentrations`' offset; skipping that check saves a
      host-device sync per step on CUDA);
    * ``loss_critic = critic_coeff * mean(distance(V(s), value_target))``.

    The networks run as ``ClipPPOLoss`` runs them: the actor's parameter module and then the critic, each in
    the mode the caller set (so a :class:`~edl_torchrl.modules.RunningNormalizer` in train mode updates its
    statistics exactly as under ``ClipPPOLoss``); only the TensorDict plumbing around them is skipped.

    Supported: symmetric or asymmetric ``clip_epsilon``, ``entropy_bonus``, a float ``entropy_coeff``, any
    ``critic_coeff`` / ``loss_critic_type`` / ``clip_value``, ``normalize_advantage``, ``advantage_norm``,
    ``max_importance_ratio``, ``log_explained_variance``, custom keys (``set_keys``).
    Requirements (checked, a clear error otherwise; use ``ClipPPOLoss`` for anything else):

    * ``functional=False`` (the networks' own parameters are trained; ``ClipPPOLoss`` defaults to
      ``functional=True``, hence no ``delay_actor``);
    * ``reduction="mean"`` and no loss-mask entry (``("collector", "mask")``, ``"shifted_valid"``) in the
      input; ``entropy_coeff`` a number (not a per-head mapping);
    * the actor is a ``ProbabilisticActor`` of two modules: a ``TensorDictModule`` mapping tensors to the
      distribution parameters, then a ``ScaledBeta`` (or subclass) distribution module; the critic is a
      ``TensorDictModule`` (e.g. ``ValueOperator``) writing the ``value`` key;
    * the input carries the ``advantage`` (the Learn stage computes GAE before the PPO epochs); the loss
      does not run its value estimator.
    """

    def __init__(self, actor_network=None, critic_network=None, **kwargs) -> None:
        if kwargs.get("actor") is not None:  # ClipPPOLoss's alias keywords
            actor_network = kwargs.pop("actor")
        if kwargs.get("critic") is not None:
            critic_network = kwargs.pop("critic")
        if kwargs.get("functional", True):
            raise ValueError("FusedClipPPOLoss needs functional=False (ClipPPOLoss's default, functional=True, "
                             "keeps the parameters in TensorDictParams outside the networks); use ClipPPOLoss "
                             "for functional=True")
        if kwargs.get("reduction", None) not in (None, "mean"):
            raise ValueError(f"FusedClipPPOLoss supports reduction='mean' only, got {kwargs['reduction']!r}; "
                             "use ClipPPOLoss for other reductions")
        if isinstance(kwargs.get("entropy_coeff"), Mapping):
            raise ValueError("FusedClipPPOLoss needs a float entropy_coeff (per-head mappings are for composite "
                             "distributions); use ClipPPOLoss")
        self._check_actor(actor_network)
        if critic_network is not None and not _is_plain_tensordict_module(critic_network):
            raise TypeError("FusedClipPPOLoss needs a critic that is a TensorDictModule (e.g. ValueOperator) "
                            f"calling its module on its in_keys tensors, got {type(critic_network).__name__}; "
                            "use ClipPPOLoss for other critics")
        super().__init__(actor_network, critic_network, **kwargs)
        # plain attributes (a tuple is not registered as a submodule): the state_dict stays ClipPPOLoss's
        params_module, dist_module = actor_network.module
        self._fused_actor = (params_module, dist_module)
        self._check_keys()

    @staticmethod
    def _check_actor(actor_network) -> None:
        ok = isinstance(actor_network, ProbabilisticTensorDictSequential) and len(actor_network.module) == 2
        if ok:
            params_module, dist_module = actor_network.module
            distribution_class = getattr(dist_module, "distribution_class", None)
            ok = (_is_plain_tensordict_module(params_module)
                  and isinstance(dist_module, ProbabilisticTensorDictModule)
                  and isinstance(distribution_class, type) and issubclass(distribution_class, ScaledBeta)
                  and all(key in params_module.out_keys for key in dist_module.in_keys))
        if not ok:
            raise TypeError("FusedClipPPOLoss needs a ProbabilisticActor made of a TensorDictModule that outputs "
                            "the distribution parameters and a ScaledBeta distribution module reading them "
                            "(edl_torchrl.modules.make_beta_actor); use ClipPPOLoss for other actors")

    def _check_keys(self) -> None:
        keys = self.tensor_keys
        for name in ("advantage", "value_target", "value", "sample_log_prob", "action"):
            if not isinstance(getattr(keys, name), (str, tuple)):
                raise TypeError(f"FusedClipPPOLoss needs a single {name} key, got {getattr(keys, name)!r}")
        if self._has_critic and keys.value not in self.critic_network.out_keys:
            raise ValueError(f"the critic writes {self.critic_network.out_keys}, not the value key {keys.value!r}")

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        super()._forward_value_estimator_keys(**kwargs)
        if hasattr(self, "_fused_actor"):  # set_keys after construction
            self._check_keys()

    def _distribution(self, tensordict: TensorDictBase) -> ScaledBeta:
        """The actor's ``ScaledBeta`` on the batch: what ``actor.get_dist`` builds, from tensors."""
        params_module, dist_module = self._fused_actor
        outputs = params_module.module(*[tensordict.get(key) for key in params_module.in_keys])
        if not isinstance(outputs, tuple):
            outputs = (outputs,)
        by_key = dict(zip(params_module.out_keys, outputs))
        dist_kwargs = {(name[-1] if isinstance(name, tuple) else name): by_key[key]
                       for name, key in zip(dist_module.dist_keys, dist_module.in_keys)}
        return dist_module.distribution_class(**dist_kwargs, **dist_module.distribution_kwargs)

    def _state_value(self, tensordict: TensorDictBase) -> torch.Tensor:
        critic = self.critic_network
        inputs = [tensordict.get(key) for key in critic.in_keys]
        if self.separate_losses:  # PPOLoss.loss_critic runs the critic on a detached input
            inputs = [tensor.detach() for tensor in inputs]
        outputs = critic.module(*inputs)
        if not isinstance(outputs, tuple):
            outputs = (outputs,)
        return outputs[critic.out_keys.index(self.tensor_keys.value)]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        for mask_key in self._loss_mask_keys():
            if tensordict.get(mask_key, None) is not None:
                raise ValueError(f"FusedClipPPOLoss does not support loss masks (found {mask_key!r} in the input); "
                                 "use ClipPPOLoss")
        advantage = tensordict.get(keys.advantage, None)
        if advantage is None:
            raise KeyError(f"FusedClipPPOLoss needs a precomputed {keys.advantage!r} entry (run the value "
                           "estimator, e.g. GAE, on the batch first); ClipPPOLoss can compute it in forward")
        advantage = self._maybe_normalize_advantage(advantage, tensordict, update_norm=False)
        prev_log_prob = tensordict.get(keys.sample_log_prob)
        if prev_log_prob.requires_grad:
            raise RuntimeError(f"tensordict stored {keys.sample_log_prob} requires grad.")
        action = tensordict.get(keys.action)
        if action.requires_grad:
            raise RuntimeError(f"tensordict stored {keys.action} requires grad.")

        # --- ClipPPOLoss._log_weight (no proximal policy: functional=False)
        dist = self._distribution(tensordict)
        log_prob = dist.log_prob(action)
        log_weight = (log_prob - prev_log_prob).unsqueeze(-1)
        kl_approx = (prev_log_prob - log_prob).unsqueeze(-1)
        log_is_weight = None
        if self.max_importance_ratio is not None:
            log_is_weight = torch.minimum(torch.zeros_like(log_weight),
                                          self.max_importance_ratio.log() - log_weight.detach())
        if advantage.shape != log_weight.shape:  # ClipPPOLoss's per-token broadcast and outer-product guard
            advantage = _broadcast_advantage_to_log_weight(advantage, log_weight)
            _check_advantage_broadcast(advantage, log_weight)

        # --- ClipPPOLoss.forward
        log_behav_weight = log_weight if log_is_weight is None else log_weight + log_is_weight
        with torch.no_grad():
            lw = log_behav_weight.squeeze(-1)
            ess = (2 * lw.logsumexp(0) - (2 * lw).logsumexp(0)).exp()
            batch = log_weight.shape[0]
        gain1 = log_behav_weight.exp() * advantage
        log_weight_clip = log_weight.clamp(*self._clip_bounds)
        clip_fraction = (log_weight_clip != log_weight).to(log_weight.dtype).mean()
        if log_is_weight is not None:
            log_weight_clip = log_weight_clip + log_is_weight
        gain2 = log_weight_clip.exp() * advantage
        # ClipPPOLoss takes stack([gain1, gain2]).min(-1); minimum has the same value and, where the two are
        # equal (unclipped ratios), splits the gradient in halves that add up to the same gradient of log r.
        gain = torch.minimum(gain1, gain2)

        out = {"loss_objective": (-gain).mean(), "clip_fraction": clip_fraction,
               "kl_approx": kl_approx.detach().mean()}
        if self.entropy_bonus:
            entropy = dist.entropy().unsqueeze(-1)
            out["entropy"] = entropy.detach().mean()
            out["loss_entropy"] = (-self.entropy_coeff * entropy).mean()
        if self._has_critic:
            out.update(self._critic_terms(tensordict))
        out["ESS"] = ess / batch
        with torch.no_grad():
            ratio = log_behav_weight.exp()
            out["max_ratio"] = ratio.max()
            out["mean_ratio"] = ratio.mean()
        return TensorDict(out, batch_size=[])

    def _critic_terms(self, tensordict: TensorDictBase) -> dict[str, torch.Tensor]:
        """``PPOLoss.loss_critic`` on tensors: ``loss_critic`` and the optional value-clip / explained-variance logs."""
        keys = self.tensor_keys
        target_return = tensordict.get(keys.value_target, None)
        if target_return is None:
            raise KeyError(f"the key {keys.value_target!r} (the value target written by GAE) is missing from the input")
        old_state_value = None
        if self.clip_value:
            old_state_value = tensordict.get(keys.value, None)
            if old_state_value is None:
                raise KeyError(f"clip_value is set but the key {keys.value!r} is missing from the input")
        state_value = self._state_value(tensordict)
        target_return, state_value, old_state_value = self._critic_loss_inputs(
            target_return, state_value, old_state_value)
        loss_value = distance_loss(target_return, state_value, loss_function=self.loss_critic_type)
        terms = {}
        if self.clip_value:
            loss_value, terms["value_clip_fraction"] = _clip_value_loss(
                old_state_value, state_value, self.clip_value, target_return, loss_value, self.loss_critic_type)
        terms = {"loss_critic": (self.critic_coeff * loss_value).mean(), **terms}
        if self.log_explained_variance:
            with torch.no_grad():
                target, prediction = target_return.detach(), state_value.detach()
                eps = torch.finfo(target.dtype).eps
                residual = torch.var(target - prediction, correction=0, dim=0)
                total = torch.var(target, correction=0, dim=0)
                terms["explained_variance"] = 1.0 - residual / (total + eps)
        return terms


def _is_plain_tensordict_module(module) -> bool:
    """A ``TensorDictModule`` that calls ``module(*tensors_of_in_keys)`` (no kwargs mapping, no method)."""
    return (isinstance(module, TensorDictModuleBase) and isinstance(getattr(module, "module", None), torch.nn.Module)
            and getattr(module, "_kwargs", None) is None and getattr(module, "method", None) is None
            and not getattr(module, "method_kwargs", None) and isinstance(module.in_keys, list)
            and not isinstance(module, ProbabilisticTensorDictSequential))
