"""Sparse-reward tasks on the mazes, as data, and the transform that turns a maze env into one.

A :class:`Task` is a goal region (a disc of ``radius`` around ``goal``) in a maze: an episode succeeds the
first time the agent is inside it, which pays reward 1 and ends the episode; nothing else pays. The
default radius, half a cell, makes the region the goal cell's inscribed disc.
"""
from __future__ import annotations

import dataclasses

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite
from torchrl.envs.transforms import Transform

__all__ = ["TASKS", "Task", "TaskSuccess", "get_task"]


@dataclasses.dataclass(frozen=True)
class Task:
    """Reach the disc of ``radius`` around ``goal`` in ``maze`` within ``max_calls`` skill calls (a skill call
    is ``skill_steps`` env steps; a flat policy gets ``max_calls * skill_steps`` steps)."""

    name: str
    maze: str
    goal: tuple[float, float]
    radius: float = 0.5
    max_calls: int = 4

    def reached(self, positions: torch.Tensor) -> torch.Tensor:
        """``[...]`` bool: positions ``[..., 2]`` inside the goal region."""
        goal = torch.as_tensor(self.goal, dtype=positions.dtype, device=positions.device)
        return (positions - goal).norm(dim=-1) <= self.radius


#: The tasks the downstream study uses: the bottleneck maze's far corner and a cell above its start room
#: (both behind the door), and the far end of the square maze's right arm.
TASKS: dict[str, Task] = {t.name: t for t in (
    Task("bottleneck_far_corner", "bottleneck", (9.0, 9.0)),
    Task("bottleneck_above_room", "bottleneck", (2.0, 6.0)),
    Task("square_far_arm", "square", (4.0, 0.0)),
)}


def get_task(name: str) -> Task:
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; choose one of {', '.join(TASKS)}")
    return TASKS[name]


class TaskSuccess(Transform):
    """On a maze env: reward 1 and ``terminated`` the first time the agent is in the task's goal region.

    The step's positions are ``("next", "path")`` ``[N, H, 2]`` when the env reports one (a skill call of
    :class:`~edl_torchrl.downstream.SkillsAsActionsEnv` passes H positions), else ``("next", "observation")``.
    The env's own reward is replaced. The env's time limit is the task's budget, so an episode that runs
    out of it is ``terminated`` as well: nothing more can be earned there, and a value estimator must not
    bootstrap past it (else the value of the states an episode ends in, never trained, leaks into every
    failure's target).
    """

    def __init__(self, task: Task) -> None:
        super().__init__(in_keys=[], out_keys=["reward"])
        self.task = task

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        path = next_tensordict.get("path", None)
        if path is None:
            success = self.task.reached(next_tensordict.get("observation"))
        else:
            success = self.task.reached(path).any(-1)
        success = success.unsqueeze(-1)
        next_tensordict.set("reward", success.to(torch.float32))
        ended = success | next_tensordict.get("truncated", torch.zeros_like(success))
        next_tensordict.set("terminated", next_tensordict.get("terminated") | ended)
        next_tensordict.set("done", next_tensordict.get("done") | success)
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset

    def transform_reward_spec(self, reward_spec: Composite) -> Composite:
        return reward_spec

    def __repr__(self) -> str:
        return f"TaskSuccess(task={self.task.name!r}, goal={self.task.goal}, radius={self.task.radius})"
