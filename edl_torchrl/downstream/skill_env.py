"""``SkillsAsActionsEnv``: K frozen skills as the K discrete actions of a TorchRL env.

Action ``k`` runs skill ``k``'s policy pi(a | s, z_k) for ``skill_steps`` steps of the maze (the
skill length, 50 by default); the env's step returns where the agent ended (``"observation"``) and
every position it passed (``"path"`` ``[N, skill_steps, 2]``, so a task transform can tell whether the
call went through a goal on the way). An episode is ``max_calls`` skill calls. The reward is 0, as in
:class:`~edl_torchrl.envs.PointMazeEnv`: a task transform (:class:`~edl_torchrl.downstream.TaskSuccess`)
supplies it, so any TorchRL algorithm can drive the skills on any task.

The maze steps run in a :class:`~edl_torchrl.envs.PointMazeEnv` of the same batch (the physics stays
in one place); the skill policy is frozen and samples its actions (``exploration="random"``, the
evaluation protocol of the skills), from torch's global RNG as every TorchRL policy does.
"""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.utils import set_exploration_type

from edl_torchrl.envs import PointMazeEnv
from edl_torchrl.eval.rollouts import EXPLORATION_TYPES

__all__ = ["SkillsAsActionsEnv", "SKILL_INPUT_KEYS"]

#: What a skill policy may read: the agent position and the skill vector.
SKILL_INPUT_KEYS = ("observation", "skill")


class SkillsAsActionsEnv(EnvBase):
    """N envs (``batch_size=[num_envs]``) whose action ``[N]`` (long, in ``[0, K)``) picks one of K skills.

    Args:
        skill_policy: a TorchRL policy reading ``"observation"`` and ``"skill"`` and writing ``"action"``
            (a trained skill actor); frozen here (no gradients, eval mode).
        skill_vectors: ``[K, D]`` the skill input of each action (rows of the run's one-hot or codebook).
        maze: a maze name or :class:`~edl_torchrl.envs.Maze`.
        num_envs: N.
        skill_steps: maze steps per skill call (H).
        max_calls: skill calls per episode (truncation after that many).
        skill_ids: optional ``[K]`` ids of the skills in their run (kept for reports; default ``0..K-1``).
        exploration: how the skill policy acts: "random" (samples), "mode", "mean" or "deterministic".
        device, seed: where it runs; the seed of the maze env's generator (start states, repulsion).
    """

    batch_locked = True

    def __init__(self, skill_policy: nn.Module, skill_vectors: torch.Tensor, maze, *, num_envs: int = 1,
                 skill_steps: int = 50, max_calls: int = 4, skill_ids=None, exploration: str = "random",
                 device: torch.device | str = "cpu", seed: int | None = None) -> None:
        for name, value in (("skill_steps", skill_steps), ("max_calls", max_calls)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if exploration not in EXPLORATION_TYPES:
            raise ValueError(f"exploration must be one of {sorted(EXPLORATION_TYPES)}, got {exploration!r}")
        skill_vectors = torch.as_tensor(skill_vectors, dtype=torch.float32)
        if skill_vectors.ndim != 2 or skill_vectors.shape[0] < 1:
            raise ValueError(f"skill_vectors must have shape [K, D], got {tuple(skill_vectors.shape)}")
        _check_policy_inputs(skill_policy)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.maze_env = PointMazeEnv(maze, num_envs=num_envs, max_steps=skill_steps * max_calls, device=self.device,
                                     seed=seed)
        self.skill_steps, self.max_calls, self.exploration = skill_steps, max_calls, exploration
        self.skill_policy = skill_policy.to(self.device).eval().requires_grad_(False)
        self.register_buffer("skill_vectors", skill_vectors.to(self.device))
        num_skills = skill_vectors.shape[0]
        ids = torch.arange(num_skills) if skill_ids is None else torch.as_tensor(skill_ids, dtype=torch.long)
        if ids.shape != (num_skills,):
            raise ValueError(f"skill_ids must have one id per skill vector ({num_skills}), got {tuple(ids.shape)}")
        self.register_buffer("skill_ids", ids.to(self.device))
        self._calls = torch.zeros(num_envs, 1, dtype=torch.long, device=self.device)
        self._make_specs(num_envs, num_skills)

    def _make_specs(self, n: int, num_skills: int) -> None:
        maze_specs = self.maze_env
        self.observation_spec = Composite(
            observation=maze_specs.observation_spec["observation"].clone(),
            path=Unbounded(shape=(n, self.skill_steps, 2), device=self.device), shape=(n,), device=self.device)
        self.action_spec = Categorical(num_skills, shape=(n,), device=self.device)
        self.reward_spec = maze_specs.reward_spec.clone()
        self.done_spec = maze_specs.done_spec.clone()

    @property
    def num_skills(self) -> int:
        return self.skill_vectors.shape[0]

    @property
    def maze(self):
        return self.maze_env.maze

    @property
    def positions(self) -> torch.Tensor:
        """The current agent positions [N, 2]."""
        return self.maze_env.positions

    def to(self, device: torch.device | str) -> "SkillsAsActionsEnv":
        """Move the env, its maze env, skill policy and tables to ``device``."""
        self.maze_env.to(device)
        out = super().to(device)
        self._calls = self._calls.to(self.device)
        return out

    def _set_seed(self, seed: int | None) -> None:
        self.maze_env.set_seed(seed)

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        n = self.batch_size[0]
        mask = None if tensordict is None else tensordict.get("_reset", None)
        mask = (torch.ones(n, 1, dtype=torch.bool, device=self.device) if mask is None
                else mask.reshape(n, 1).to(self.device, torch.bool))
        self.maze_env.reset(TensorDict(_reset=mask, batch_size=[n], device=self.device))
        self._calls = torch.where(mask, 0, self._calls)
        position = self.maze_env.positions.clone()
        false = torch.zeros(n, 1, dtype=torch.bool, device=self.device)
        return TensorDict(observation=position, path=position.unsqueeze(1).expand(n, self.skill_steps, 2).clone(),
                          done=false, terminated=false.clone(), truncated=false.clone(),
                          batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        skill = self.skill_vectors[self._skill_index(tensordict.get("action"))]
        path = self._run_skill(skill)
        self._calls = self._calls + 1
        truncated = self._calls >= self.max_calls
        return TensorDict(observation=path[:, -1].clone(), path=path,
                          reward=torch.zeros(self.batch_size[0], 1, device=self.device),
                          done=truncated, terminated=torch.zeros_like(truncated), truncated=truncated.clone(),
                          batch_size=self.batch_size, device=self.device)

    def _skill_index(self, action: torch.Tensor) -> torch.Tensor:
        n = self.batch_size[0]
        if action.shape[-1:] == (self.num_skills,) and action.shape[:-1] == (n,):  # a one-hot action
            action = action.argmax(-1)
        if action.shape != (n,):
            raise ValueError(f"SkillsAsActionsEnv needs actions of shape [{n}] (a skill index per env), got "
                             f"{list(action.shape)}")
        action = action.to(torch.long)
        # checked on every device: one sync per call of H maze steps is cheap, a device-side assert is not clear
        if bool(((action < 0) | (action >= self.num_skills)).any()):
            raise ValueError(f"skill indices must lie in [0, {self.num_skills}), got {action.tolist()}")
        return action

    @torch.no_grad()
    def _run_skill(self, skill: torch.Tensor) -> torch.Tensor:
        """``skill_steps`` maze steps of the skill policy with inputs ``skill`` [N, D]: the positions [N, H, 2]."""
        n = self.batch_size[0]
        path = torch.empty(n, self.skill_steps, 2, device=self.device)
        step = TensorDict(observation=self.maze_env.positions.clone(), skill=skill, batch_size=[n], device=self.device)
        with set_exploration_type(EXPLORATION_TYPES[self.exploration]):
            for t in range(self.skill_steps):
                self.skill_policy(step)
                position = self.maze_env.step(step.select("action")).get(("next", "observation"))
                path[:, t] = position
                step = TensorDict(observation=position, skill=skill, batch_size=[n], device=self.device)
        return path

    def __repr__(self) -> str:
        return (f"SkillsAsActionsEnv(maze={self.maze.name!r}, num_envs={self.batch_size[0]}, skills={self.num_skills}, "
                f"skill_steps={self.skill_steps}, max_calls={self.max_calls}, device={self.device})")


def _check_policy_inputs(policy: nn.Module) -> None:
    in_keys = getattr(policy, "in_keys", None)
    if in_keys is None:
        return
    unknown = [k for k in in_keys if k not in SKILL_INPUT_KEYS]
    if unknown:
        raise ValueError(f"the skill policy reads {unknown}; SkillsAsActionsEnv gives it only {list(SKILL_INPUT_KEYS)}")
