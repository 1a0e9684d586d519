"""Using the skills: sparse-reward tasks, K frozen skills as a K-action env, and task success.

* :mod:`~edl_torchrl.downstream.tasks`: :class:`Task` (a goal region in a maze), :data:`TASKS`, and the
  :class:`TaskSuccess` transform that turns a maze env (flat, or skills as actions) into the task;
* :mod:`~edl_torchrl.downstream.skill_env`: :class:`SkillsAsActionsEnv`, where action k runs skill k for
  H maze steps, so any TorchRL algorithm can drive trained skills;
* :mod:`~edl_torchrl.downstream.evaluation`: :class:`TaskEvaluator` (success rate per epoch, and the best
  fixed sequence of skills as a reference).

The pipeline that trains a meta-controller (or a flat PPO baseline) on a task is
:func:`edl_torchrl.pipelines.downstream.run_downstream` (``recipes/downstream.py``).
"""
from .evaluation import TaskEvaluator, all_action_sequences, episode_paths, first_episode_success
from .skill_env import SKILL_INPUT_KEYS, SkillsAsActionsEnv
from .tasks import TASKS, Task, TaskSuccess, get_task

__all__ = ["SKILL_INPUT_KEYS", "SkillsAsActionsEnv", "TASKS", "Task", "TaskEvaluator", "TaskSuccess",
           "all_action_sequences", "episode_paths", "first_episode_success", "get_task"]
