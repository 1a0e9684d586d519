"""Batched skill rollouts for evaluation: R stochastic episodes for each of K skills in one env of K*R rows.

:func:`rollout_skills` forces the skill of every row through the ``"start_skill_id"`` reset input of the
:class:`~edl_torchrl.transforms.SkillPrior` and, when asked, the start position through the env's
``"start_state"`` reset input, then calls ``env.rollout(max_steps, policy, auto_reset=False,
break_when_any_done=False)`` once, under ``torch.no_grad()`` and the chosen exploration type. There is no
Python loop over skills or rollouts.

The env to roll out is built fresh for the K*R rows, in one of two ways:

* from a *template* env, typically the training env ``TransformedEnv(PointMazeEnv(maze, ...),
  Compose(SkillPrior(K, ...), ...))``: a new ``PointMazeEnv(template.maze, num_envs=K*R,
  max_steps=max_steps)`` with a clone of the template's transforms (the skill prior, its embedding, any
  observation normalisation; cloned SkillPriors get a private generator so evaluation never advances the
  training prior's random stream);
* from a factory ``make_env(num_envs) -> EnvBase`` (any env with a SkillPrior and, for fixed starts, a
  ``"start_state"`` reset input).

The template is never stepped or reset, so evaluation leaves the training env's state untouched.
"""
from __future__ import annotations

import dataclasses
import os
import warnings
from pathlib import Path
from typing import Any, Callable, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from edl_torchrl.envs.point_maze import SUCCESS_RADIUS
from edl_torchrl.transforms import IntrinsicReward, SkillPrior, find_transforms

from .metrics import (cell_coverage, final_state_spread, goal_success, mean_final_outside, mutual_information_estimate,
                      outside_share)

__all__ = ["SkillRollouts", "rollout_skills", "EXPLORATION_TYPES"]

#: Names accepted by ``rollout_skills(exploration=...)``. "random" samples actions (the reference's
#: stochastic evaluation, §11.23); the others take the distribution's mode, mean or deterministic sample.
EXPLORATION_TYPES = {
    "random": ExplorationType.RANDOM,
    "mode": ExplorationType.MODE,
    "mean": ExplorationType.MEAN,
    "deterministic": ExplorationType.DETERMINISTIC,
}


@dataclasses.dataclass
class SkillRollouts:
    """Trajectories of R rollouts for each of K skills.

    Attributes:
        positions: ``[K, R, T+1, 2]`` agent positions, ``positions[..., 0, :]`` the start states.
        skill_ids: ``[K]`` long, the skill index forced on each group (``"skill_id"`` of its rows).
        returns: ``[K, R]`` undiscounted episode returns of the intrinsic reward (``None`` when no reward
            was computed).
        skill_vectors: ``[K, D]`` the ``"skill"`` input each group's policy saw.
        data: the raw rollout TensorDict ``[K, R, T]`` (``None`` when not kept).
    """

    positions: Tensor
    skill_ids: Tensor
    returns: Tensor | None = None
    skill_vectors: Tensor | None = None
    data: TensorDictBase | None = None

    @property
    def num_skills(self) -> int:
        return self.positions.shape[0]

    @property
    def rollouts_per_skill(self) -> int:
        return self.positions.shape[1]

    @property
    def num_steps(self) -> int:
        return self.positions.shape[2] - 1

    @property
    def final_states(self) -> Tensor:
        """``[K, R, 2]`` the last position of every rollout."""
        return self.positions[:, :, -1, :]

    def coverage(self, maze) -> float:
        """:func:`~edl_torchrl.eval.metrics.cell_coverage` of all positions (start states included)."""
        return cell_coverage(self.positions, maze)

    def final_spread(self) -> Tensor:
        """:func:`~edl_torchrl.eval.metrics.final_state_spread`, ``[K]``."""
        return final_state_spread(self.positions)

    def mutual_information(self, num_skills: int | None = None, **kwargs: Any) -> dict[str, float]:
        """:func:`~edl_torchrl.eval.metrics.mutual_information_estimate` on the visited states
        ``positions[:, :, 1:]`` (the shared start state carries no skill information) labelled by skill.

        ``num_skills`` defaults to the number of distinct ``skill_ids`` (their indices are relabelled to
        0..K'-1, so a subset of skills is scored against log K').
        """
        labels, inverse = torch.unique(self.skill_ids, return_inverse=True)
        num_classes = num_skills if num_skills is not None else len(labels)
        states = self.positions[:, :, 1:, :]
        ids = inverse if num_skills is None else self.skill_ids
        ids = ids.to(states.device).view(-1, 1, 1).expand(states.shape[:3])
        return mutual_information_estimate(states.reshape(-1, 2), ids.reshape(-1), num_classes, **kwargs)

    def to_dict(
        self,
        maze=None,
        *,
        inside: Callable[[Tensor], Tensor] | None = None,
        goals: Tensor | None = None,
        success_radius: float = SUCCESS_RADIUS,
        mutual_information: bool = False,
        **mi_kwargs: Any,
    ) -> dict[str, Any]:
        """A JSON-ready summary.

        Args:
            maze: adds ``cell_coverage``.
            inside: ``states [N, 2] -> [N] bool`` of a region (e.g. ``Maze.in_start_room``); adds, per
                skill, ``outside_share`` (fraction of rollouts ending outside) and ``mean_final_outside``
                (its mean final state lies outside, as the original's measured anchors count it), and the
                counts ``skills_outside`` (skills with more than half of their rollouts ending outside;
                ``skills_outside_mask``) and ``skills_outside_by_mean``.
            goals: ``[K, 2]`` each skill's goal (EDL: its centroid); adds ``goal_success`` (per skill, the
                fraction of rollouts ending within ``success_radius`` of it, see
                :func:`~edl_torchrl.eval.metrics.goal_success`) and ``skills_reaching_goal`` (how many
                skills succeed on more than half of their rollouts).
            mutual_information: adds ``mi``, ``mi_log_k``, ``mi_accuracy`` (costs a classifier fit, ~0.5 s).
            **mi_kwargs: passed to :meth:`mutual_information`.
        """
        spread = self.final_spread()
        summary: dict[str, Any] = {
            "num_skills": self.num_skills,
            "rollouts_per_skill": self.rollouts_per_skill,
            "num_steps": self.num_steps,
            "final_spread": spread.tolist(),
            "mean_final_spread": float(spread.mean()),
        }
        if maze is not None:
            summary["cell_coverage"] = self.coverage(maze)
        if self.returns is not None:
            summary["mean_return"] = float(self.returns.mean())
            summary["return_per_skill"] = self.returns.mean(dim=1).tolist()
        summary["mean_final_state"] = self.final_states.mean(dim=1).tolist()
        if inside is not None:
            share = outside_share(self.positions, inside)
            by_mean = mean_final_outside(self.positions, inside)
            summary["skills_outside"] = int((share > 0.5).sum())
            summary["skills_outside_mask"] = (share > 0.5).tolist()
            summary["outside_share"] = share.tolist()
            summary["mean_final_outside"] = by_mean.tolist()
            summary["skills_outside_by_mean"] = int(by_mean.sum())
        if goals is not None:
            success = goal_success(self.positions, goals, success_radius)
            summary["goal_success"] = success.tolist()
            summary["skills_reaching_goal"] = int((success > 0.5).sum())
        if mutual_information:
            mi = self.mutual_information(**mi_kwargs)
            summary.update(mi=mi["mi"], mi_log_k=mi["log_k"], mi_accuracy=mi["accuracy"])
        return summary

    def save(self, path: str | os.PathLike) -> Path:
        """Saves the tensors (not ``data``) with ``torch.save``; reload with :meth:`load`."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save({f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "data"}, path)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, map_location: str | torch.device = "cpu") -> SkillRollouts:
        return cls(**torch.load(path, map_location=map_location, weights_only=True))


def _build_env(env, num_envs: int, max_steps: int, seed: int | None) -> EnvBase:
    """A fresh env with ``num_envs`` rows: from a factory, or rebuilt from a template env."""
    if not isinstance(env, EnvBase):
        if not callable(env):
            raise TypeError(
                f"env must be an EnvBase template (e.g. TransformedEnv(PointMazeEnv(...), SkillPrior(K))) or a "
                f"factory num_envs -> EnvBase, got {type(env).__name__}"
            )
        built = env(num_envs)
        if not isinstance(built, EnvBase) or tuple(built.batch_size) != (num_envs,):
            raise ValueError(f"the env factory must return an EnvBase with batch_size [{num_envs}], got "
                             f"{type(built).__name__} with batch_size {getattr(built, 'batch_size', None)}")
        if seed is not None:
            built.set_seed(seed)
        return built
    from edl_torchrl.envs import PointMazeEnv

    base = env.base_env if isinstance(env, TransformedEnv) else env
    if not isinstance(base, PointMazeEnv):
        raise TypeError(
            f"a template env must wrap a PointMazeEnv (got {type(base).__name__}); for other envs pass a factory "
            f"make_env(num_envs) -> EnvBase instead"
        )
    new_base = PointMazeEnv(base.maze, num_envs=num_envs, max_steps=max_steps, device=base.device, seed=seed)
    if not isinstance(env, TransformedEnv):
        return new_base
    transform = env.transform.clone()
    for prior in find_transforms(transform, SkillPrior):
        # A private generator: forced skills still draw (and discard) samples, which must not advance
        # the training prior's stream.
        prior.generator = torch.Generator(device=prior.generator.device)
        prior.generator.manual_seed(0 if seed is None else seed)
    return TransformedEnv(new_base, transform)


def _start_positions(start_state, env: EnvBase, num_skills: int, num_rollouts: int) -> Tensor | None:
    if start_state is None:
        return None
    if isinstance(start_state, str):
        if start_state not in ("center", "centre"):
            raise ValueError(f"start_state must be None, 'center', or positions [2] / [K, R, 2], got {start_state!r}")
        base = env.base_env if isinstance(env, TransformedEnv) else env
        maze = getattr(base, "maze", None)
        if maze is None:
            raise ValueError("start_state='center' needs an env with a .maze (its first start cell's centre)")
        start_state = maze.start_cells[0]
    start = torch.as_tensor(start_state, dtype=torch.float32, device=env.device)
    try:
        start = start.expand(num_skills, num_rollouts, 2)
    except RuntimeError as err:
        raise ValueError(f"start_state must broadcast to [K={num_skills}, R={num_rollouts}, 2], got "
                         f"{tuple(start.shape)}") from err
    return start.reshape(num_skills * num_rollouts, 2)


def rollout_skills(
    policy: Callable[[TensorDictBase], TensorDictBase],
    env: EnvBase | Callable[[int], EnvBase],
    *,
    rollouts_per_skill: int = 20,
    skill_ids: Sequence[int] | Tensor | None = None,
    skill_vectors: Tensor | None = None,
    start_state: Tensor | Sequence[float] | str | None = None,
    max_steps: int = 50,
    exploration: str = "random",
    reward: Callable[[TensorDictBase], Tensor] | None = None,
    seed: int | None = None,
    keep_data: bool = True,
) -> SkillRollouts:
    """Rolls out ``rollouts_per_skill`` episodes of every skill in one batched env.

    Args:
        policy: a TensorDict policy reading ``("observation", "skill")`` (e.g. the Beta actor) and writing
            ``"action"``.
        env: a template env with a :class:`~edl_torchrl.transforms.SkillPrior` among its transforms (the
            training env is fine: it is only read), or a factory ``num_envs -> EnvBase`` (see module doc).
        rollouts_per_skill: R (Appendix D: 20).
        skill_ids: the K skills to roll out (default: all skills of the prior, ``0..K-1``).
        skill_vectors: optional ``[K, D]`` override of the ``"skill"`` input of each group, e.g. blended
            codebook vectors ``w * e_i + (1 - w) * e_j`` for skill interpolation (Appendix E). ``"skill_id"``
            then holds ``skill_ids`` (default zeros): rewards that read it are meaningless for blends.
        start_state: ``None`` samples starts with the env's rule (``Maze.sample_start``); ``"center"`` uses
            the first start cell's centre; or positions broadcastable to ``[K, R, 2]``, e.g. ``[0., -0.5]``
            as the reference's skill plots.
        max_steps: T, the episode length (the reference's 50).
        exploration: one of ``"random"`` (sample actions: the reference's stochastic evaluation), ``"mode"``,
            ``"mean"``, ``"deterministic"``.
        reward: optional reward module (``td -> [*B, 1]``, e.g. ``ReverseMIReward``) or ``IntrinsicReward``
            applied to the collected transitions to get intrinsic returns. Without it, returns are the sum
            of the env's ``("next", "reward")`` when the env holds an ``IntrinsicReward`` transform, else ``None``.
        seed: seeds the env (start sampling, wall repulsion) and, through ``torch.random.fork_rng``, the
            policy's sampling, without touching the caller's global RNG state. ``None``: the global RNG.
        keep_data: keep the raw rollout TensorDict ``[K, R, T]`` in ``SkillRollouts.data``.

    Returns:
        :class:`SkillRollouts` with positions ``[K, R, T+1, 2]``.
    """
    if exploration not in EXPLORATION_TYPES:
        raise ValueError(f"exploration must be one of {sorted(EXPLORATION_TYPES)}, got {exploration!r}")
    if not isinstance(rollouts_per_skill, int) or rollouts_per_skill < 1:
        raise ValueError(f"rollouts_per_skill must be a positive int, got {rollouts_per_skill!r}")
    if not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"max_steps must be a positive int, got {max_steps!r}")
    skill_ids, skill_vectors = _resolve_skills(env, skill_ids, skill_vectors)
    num_skills, num_rollouts = skill_ids.numel(), rollouts_per_skill
    rollout_env = _build_env(env, num_skills * num_rollouts, max_steps, seed)
    prior = _forced_prior(rollout_env, skill_ids, skill_vectors)
    device = rollout_env.device
    row_skills = skill_ids.to(device).repeat_interleave(num_rollouts)
    reset_input = TensorDict({prior.start_skill_id_key: row_skills}, batch_size=[row_skills.numel()], device=device)
    starts = _start_positions(start_state, rollout_env, num_skills, num_rollouts)
    if starts is not None:
        reset_input.set("start_state", starts)
    fork_devices = [device] if device.type == "cuda" else []
    with torch.random.fork_rng(devices=fork_devices, enabled=seed is not None):
        if seed is not None:
            torch.manual_seed(seed)
        with torch.no_grad(), set_exploration_type(EXPLORATION_TYPES[exploration]):
            td, data = _play(policy, rollout_env, prior, reset_input, row_skills, starts, skill_vectors, num_rollouts,
                             max_steps)
            returns = _returns(data, reward, rollout_env)
    observations = data.get("observation")
    positions = torch.cat([observations, data.get(("next", "observation"))[:, -1:]], dim=1)
    positions = positions.reshape(num_skills, num_rollouts, max_steps + 1, -1)
    vectors = td.get(prior.skill_key).reshape(num_skills, num_rollouts, -1)[:, 0]
    return SkillRollouts(
        positions=positions,
        skill_ids=skill_ids.to(device),
        returns=returns.reshape(num_skills, num_rollouts) if returns is not None else None,
        skill_vectors=vectors,
        data=data.reshape(num_skills, num_rollouts, max_steps) if keep_data else None,
    )


def _resolve_skills(env, skill_ids, skill_vectors) -> tuple[Tensor, Tensor | None]:
    """The K skills to roll out (default: all skills of the template's prior) and optional vectors [K, D]."""
    # The number of rows depends on K, which a factory env only reveals once built: peek at the template.
    template_priors = find_transforms(env, SkillPrior) if isinstance(env, TransformedEnv) else None
    if skill_ids is None and skill_vectors is None:
        if template_priors is None:
            raise ValueError("pass skill_ids (or skill_vectors) when env is a factory")
        if not template_priors:
            raise ValueError("the template env has no SkillPrior transform; add one or pass a factory")
        skill_ids = torch.arange(template_priors[0].num_skills)
    if skill_vectors is not None:
        skill_vectors = torch.as_tensor(skill_vectors, dtype=torch.float32)
        if skill_vectors.ndim != 2:
            raise ValueError(f"skill_vectors must have shape [K, D], got {tuple(skill_vectors.shape)}")
        if skill_ids is None:
            skill_ids = torch.zeros(skill_vectors.shape[0], dtype=torch.long)
    skill_ids = torch.as_tensor(skill_ids, dtype=torch.long).flatten()
    if skill_ids.numel() == 0:
        raise ValueError("skill_ids is empty")
    if skill_vectors is not None and skill_vectors.shape[0] != skill_ids.numel():
        raise ValueError(f"skill_vectors has {skill_vectors.shape[0]} rows for {skill_ids.numel()} skill_ids")
    return skill_ids, skill_vectors


def _forced_prior(rollout_env, skill_ids: Tensor, skill_vectors: Tensor | None):
    priors = find_transforms(rollout_env, SkillPrior)
    if not priors:
        raise ValueError("the rollout env has no SkillPrior transform: skills cannot be forced")
    prior = priors[0]
    if (skill_ids < 0).any() or (skill_ids >= prior.num_skills).any():
        raise ValueError(f"skill_ids must lie in [0, {prior.num_skills}), got {skill_ids.tolist()}")
    if skill_vectors is not None and skill_vectors.shape[1] != prior.skill_dim:
        raise ValueError(f"skill_vectors must have D={prior.skill_dim} columns, got {skill_vectors.shape[1]}")
    return prior


def _play(policy, rollout_env, prior, reset_input, row_skills, starts, skill_vectors, num_rollouts, max_steps):
    """Reset with the forced skills (and starts), then one ``env.rollout``; returns (reset td, rollout data)."""
    td = rollout_env.reset(reset_input)
    if not torch.equal(td.get(prior.skill_id_key), row_skills):
        raise RuntimeError("the env did not apply the forced skills (start_skill_id)")
    if starts is not None and not torch.allclose(td.get("observation"), starts):
        raise RuntimeError("the env ignored the 'start_state' reset input; declare it in its state spec")
    if skill_vectors is not None:
        td.set(prior.skill_key, skill_vectors.to(td.device).repeat_interleave(num_rollouts, dim=0))
    data = rollout_env.rollout(max_steps, policy, tensordict=td, auto_reset=False, break_when_any_done=False)
    if data.get(("next", "done"))[:, :-1].any():
        warnings.warn("some episodes ended before max_steps; later positions of those rows follow a reset",
                      RuntimeWarning, stacklevel=3)
    return td, data


def _returns(data, reward, rollout_env) -> Tensor | None:
    """Undiscounted intrinsic returns [B] (relabelled by ``reward``, or the env's IntrinsicReward), else None."""
    if reward is not None:
        relabel = reward if isinstance(reward, IntrinsicReward) else IntrinsicReward(reward)
        data = relabel(data)
        return data.get(("next", "reward")).sum(dim=(-2, -1))
    if find_transforms(rollout_env, IntrinsicReward):
        return data.get(("next", "reward")).sum(dim=(-2, -1))
    return None
