"""SkillPrior: sample a skill z ~ p(z) at every (partial) reset and carry it through the episode.

The transform writes two entries (DESIGN.md vocabulary):

* ``"skill_id"`` ``[*B]`` long: the sampled index z;
* ``"skill"`` ``[*B, D]`` float: what the networks see, ``one_hot(z)`` (D = K) by default, or the row
  ``embedding[z]`` of a registered table ``[K, D]`` (EDL passes its VQ-VAE codebook, so skills can also be
  interpolated by overriding ``"skill"``).

Skills are drawn from the transform's own ``torch.Generator`` (seed it with ``seed=`` or
:meth:`SkillPrior.set_seed`), so a run's skill sequence does not depend on the global RNG.

A reset input ``"start_skill_id"`` ``[*B]`` long forces the skill of the rows being reset (negative values
mean "sample as usual"). It is declared in the *state* spec, because :class:`~torchrl.envs.TransformedEnv`
passes only reset keys and state keys to ``reset``. Auto-resets inside rollouts and collectors strip every
non-reset key, so forced skills apply only to explicit ``env.reset(td)`` calls.
"""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, OneHot, Unbounded
from torchrl.envs.transforms import Transform

__all__ = ["SkillPrior"]


class SkillPrior(Transform):
    """Skill prior p(z) over ``num_skills`` skills, sampled at reset and constant within an episode.

    Args:
        num_skills: K, the number of skills.
        probs: optional ``[K]`` non-negative weights of a categorical p(z) (normalised here); ``None`` is
            uniform. Zero weights exclude skills (e.g. EDL samples only the codes in use).
        embedding: optional ``[K, D]`` table; ``"skill"`` is then ``embedding[z]`` instead of a one-hot.
            Stored as a buffer (moves with ``.to(device)``, saved in ``state_dict``).
        seed: seed of the transform's private generator (``None``: drawn from the global RNG once).
        skill_id_key, skill_key, start_skill_id_key: entry names (defaults follow DESIGN.md).
        device: device of the buffers (``probs``, ``embedding``; they follow ``.to(device)``). Skills are
            drawn on the CPU with a CPU generator and moved to that device: the draws and the generator's
            state (saved in ``state_dict``) do not depend on the device.
    """

    def __init__(
        self,
        num_skills: int,
        probs: Sequence[float] | torch.Tensor | None = None,
        embedding: torch.Tensor | None = None,
        *,
        seed: int | None = None,
        skill_id_key: str = "skill_id",
        skill_key: str = "skill",
        start_skill_id_key: str = "start_skill_id",
        device: torch.device | str | None = None,
    ) -> None:
        if not isinstance(num_skills, int) or num_skills < 1:
            raise ValueError(f"num_skills must be a positive int, got {num_skills!r}")
        super().__init__(in_keys=[], out_keys=[skill_id_key, skill_key])
        self.num_skills = num_skills
        self.skill_id_key, self.skill_key, self.start_skill_id_key = skill_id_key, skill_key, start_skill_id_key
        device = torch.device(device) if device is not None else torch.device("cpu")
        if probs is None:
            probs_t = torch.full((num_skills,), 1.0 / num_skills)
        else:
            probs_t = torch.as_tensor(probs, dtype=torch.float32).flatten()
            if probs_t.numel() != num_skills:
                raise ValueError(f"probs must have num_skills={num_skills} entries, got {probs_t.numel()}")
            if (probs_t < 0).any() or not torch.isfinite(probs_t).all() or probs_t.sum() <= 0:
                raise ValueError("probs must be finite, non-negative and not all zero")
            probs_t = probs_t / probs_t.sum()
        self.register_buffer("probs", probs_t.to(device))
        if embedding is not None:
            embedding = torch.as_tensor(embedding, dtype=torch.float32).detach()
            if embedding.ndim != 2 or embedding.shape[0] != num_skills:
                raise ValueError(f"embedding must have shape [num_skills={num_skills}, D], got {tuple(embedding.shape)}")
            self.register_buffer("embedding", embedding.clone().to(device))
        else:
            self.embedding = None
        self.generator = torch.Generator()  # CPU: follows any .to(device) of the transform
        self.set_seed(seed)

    # ------------------------------------------------------------------ public helpers
    @property
    def skill_dim(self) -> int:
        """D, the width of ``"skill"``: K for one-hot, the embedding width otherwise."""
        return self.num_skills if self.embedding is None else self.embedding.shape[1]

    def set_seed(self, seed: int | None) -> None:
        """Re-seed the private generator (``None`` draws a seed from the global RNG)."""
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self.generator.manual_seed(int(seed))

    def sample(self, n: int) -> torch.Tensor:
        """Draw ``n`` skill indices from p(z) with the private generator (on ``probs``' device)."""
        skills = torch.multinomial(self.probs.cpu(), n, replacement=True, generator=self.generator)
        return skills.to(self.probs.device, non_blocking=True)

    def skill_vector(self, skill_id: torch.Tensor) -> torch.Tensor:
        """The network input for indices ``skill_id`` ``[*B]``: one-hot ``[*B, K]`` or ``embedding[z]``."""
        if self.embedding is None:
            return F.one_hot(skill_id, self.num_skills).to(self.probs.dtype)
        return self.embedding[skill_id]

    def log_prob(self, skill_id: torch.Tensor) -> torch.Tensor:
        """log p(z) for indices ``skill_id`` (``-inf`` for excluded skills)."""
        return self.probs.log()[skill_id]

    def get_extra_state(self) -> dict:
        """The generator state travels with ``state_dict`` (also when nested in a Compose / TransformedEnv),
        so a resumed run draws the same skill sequence."""
        return {"generator_state": self.generator.get_state()}

    def set_extra_state(self, state: dict) -> None:
        if state and "generator_state" in state:
            self.generator.set_state(state["generator_state"])

    # ------------------------------------------------------------------ env hooks
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        # Sample for every row: the env keeps the old values of rows whose "_reset" is False.
        batch_shape = tensordict_reset.batch_size
        n = batch_shape.numel()
        skill_id = self.sample(n).view(batch_shape).to(tensordict_reset.device or self.probs.device)
        forced = tensordict.get(self.start_skill_id_key, None) if tensordict is not None else None
        if forced is not None:
            forced = forced.to(skill_id.device).reshape(batch_shape).long()
            if (forced >= self.num_skills).any():
                raise ValueError(f"start_skill_id must be < num_skills={self.num_skills}")
            skill_id = torch.where(forced >= 0, forced, skill_id)
        tensordict_reset.set(self.skill_id_key, skill_id)
        tensordict_reset.set(self.skill_key, self.skill_vector(skill_id))
        # The reset input is consumed: leave "sample" (-1) behind so that it never leaks into later resets.
        tensordict_reset.set(self.start_skill_id_key, torch.full_like(skill_id, -1))
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(self.skill_id_key, tensordict.get(self.skill_id_key))
        next_tensordict.set(self.skill_key, tensordict.get(self.skill_key))
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Outside an env: fill ``"skill"`` from an existing ``"skill_id"``, or sample both if absent."""
        if self.skill_id_key not in tensordict.keys():
            skill_id = self.sample(tensordict.batch_size.numel()).view(tensordict.batch_size)
            tensordict.set(self.skill_id_key, skill_id.to(tensordict.device or self.probs.device))
        tensordict.set(self.skill_key, self.skill_vector(tensordict.get(self.skill_id_key)))
        return tensordict

    # ------------------------------------------------------------------ specs
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape, device = observation_spec.shape, observation_spec.device
        observation_spec[self.skill_id_key] = Categorical(self.num_skills, shape=shape, dtype=torch.long, device=device)
        if self.embedding is None:
            observation_spec[self.skill_key] = OneHot(
                self.num_skills, shape=(*shape, self.num_skills), dtype=torch.float32, device=device
            )
        else:
            low = self.embedding.min(0).values.expand(*shape, self.skill_dim)
            high = self.embedding.max(0).values.expand(*shape, self.skill_dim)
            if (high > low).all():
                observation_spec[self.skill_key] = Bounded(low.clone(), high.clone(), dtype=torch.float32, device=device)
            else:
                observation_spec[self.skill_key] = Unbounded(shape=(*shape, self.skill_dim), dtype=torch.float32, device=device)
        return observation_spec

    def transform_state_spec(self, state_spec: Composite) -> Composite:
        # Declared so that TransformedEnv.reset keeps it; -1 (or any negative) means "sample".
        state_spec[self.start_skill_id_key] = Bounded(
            -1, self.num_skills - 1, shape=state_spec.shape, dtype=torch.long, device=state_spec.device
        )
        return state_spec

    def __repr__(self) -> str:
        kind = "one-hot" if self.embedding is None else f"embedding[{self.num_skills}, {self.skill_dim}]"
        return f"{self.__class__.__name__}(num_skills={self.num_skills}, {kind})"
