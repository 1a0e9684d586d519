"""The downstream pipeline: PPO on a sparse-reward task, over trained skills (a meta-controller) or over maze
actions (flat PPO, the no-skills baseline). ``run_downstream(settings)`` is the body of ``recipes/downstream.py``.

Both controllers get the same budget of maze steps: an episode is ``max_calls`` skill calls of H steps, or
``max_calls * H`` maze steps, and every epoch collects ``updates_per_epoch * batch_episodes`` episodes.
Success is the share of evaluation episodes that reach the task's goal region.
"""
from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Callable
from pathlib import Path

import torch
from torchrl.envs import EnvBase, TransformedEnv

from edl_torchrl.downstream import SkillsAsActionsEnv, Task, TaskEvaluator, TaskSuccess, get_task
from edl_torchrl.envs import PointMazeEnv, get_maze
from edl_torchrl.pipelines.inputs import InputError, check_device, skills_input
from edl_torchrl.options import DownstreamOptions, DownstreamSettings, RunOptions
from edl_torchrl.pipelines.trained import TrainedSkills
from edl_torchrl.stages import CollectorSource, LearnConfig, make_ppo_loss
from edl_torchrl.transforms import find_skill_prior

__all__ = ["DownstreamSetup", "build_downstream", "check_downstream_inputs", "downstream_config", "run_downstream",
           "task_env_factory"]

#: PPO minibatches per pass: a meta-controller's batch has max_calls transitions per episode, not max_steps.
META_MINIBATCHES = 4


def check_downstream_inputs(options: DownstreamOptions, device="cpu") -> tuple[Task, TrainedSkills | None, dict]:
    """The task, (for a meta-controller) the trained skills and the inputs' records (:mod:`.inputs`); one clear
    error for a missing, unfinished or wrong-maze skills run, before anything trains."""
    task = get_task(options.task)
    if options.flat:
        return task, None, {}
    try:
        skills, record = skills_input(options.skills, device=device)
    except InputError as err:
        raise InputError(f"--skills {err}") from None
    if skills.maze.name != get_maze(task.maze).name:
        raise InputError(f"--skills {options.skills} holds skills of the {skills.maze.name} maze, but task {task.name} "
                         f"is on the {task.maze} maze")
    return task, skills, {"skills": record}


def task_env_factory(task: Task, options: DownstreamOptions, skills: TrainedSkills | None,
                     device) -> Callable[[int, int], EnvBase]:
    """``make_env(num_envs, seed)``: the task on skills as actions (or on the maze itself for ``--flat``)."""
    max_calls = options.max_calls or task.max_calls
    if skills is None:
        def make_env(num_envs: int, seed: int) -> EnvBase:
            base = PointMazeEnv(task.maze, num_envs=num_envs, max_steps=max_calls * options.skill_steps,
                                device=device, seed=seed)
            return TransformedEnv(base, TaskSuccess(task))
        return make_env

    prior = find_skill_prior(skills.env)
    vectors = prior.skill_vector(torch.as_tensor(skills.skill_ids, device=prior.probs.device)).to(device)

    def make_env(num_envs: int, seed: int) -> EnvBase:
        base = SkillsAsActionsEnv(skills.actor, vectors, skills.maze, num_envs=num_envs, skill_steps=options.skill_steps,
                                  max_calls=max_calls, skill_ids=skills.skill_ids,
                                  exploration=options.skill_exploration, device=device, seed=seed)
        return TransformedEnv(base, TaskSuccess(task))
    return make_env


def downstream_config(config: LearnConfig, options: DownstreamOptions, task: Task) -> LearnConfig:
    """The PPO settings of a controller: episodes of ``max_calls`` frames (skills) or ``max_calls * H`` maze
    steps (flat); the env pays the task reward and ends successful episodes, so every final step bootstraps."""
    max_calls = options.max_calls or task.max_calls
    frames = max_calls if not options.flat else max_calls * options.skill_steps
    minibatches = META_MINIBATCHES if not options.flat else config.num_minibatches
    return dataclasses.replace(config, max_steps=frames, final_bootstrap="always", num_minibatches=minibatches)


@dataclasses.dataclass
class DownstreamSetup:
    """What ``learn`` needs for one controller: env, actor, critic, config and the parts it replaces."""

    env: EnvBase
    actor: torch.nn.Module
    critic: torch.nn.Module
    config: LearnConfig
    evaluator: TaskEvaluator
    make_env: Callable[[int, int], EnvBase]

    def learn_kwargs(self) -> dict:
        source = CollectorSource(self.env, self.config.num_envs * self.config.max_steps, rewards_included=True)
        loss = make_ppo_loss(self.actor, self.critic, self.config, action_dim=1 if isinstance(
            self.env.base_env, SkillsAsActionsEnv) else 2)
        return {"source": source, "evaluator": self.evaluator, "loss_module": loss}


def build_downstream(options: DownstreamOptions, config: LearnConfig, task: Task, skills: TrainedSkills | None,
                     run: RunOptions) -> DownstreamSetup:
    """The task env, the controller (categorical over skills, or a Beta policy on maze actions), its critic
    on the position, and the task evaluator, for ``config = downstream_config(...)``."""
    from edl_torchrl.modules import make_beta_actor, make_categorical_actor, make_value_critic
    from edl_torchrl.utils import seeded

    make_env = task_env_factory(task, options, skills, run.device)
    env = make_env(config.num_envs, run.seed)
    with seeded(run.seed):  # raw positions in: the reference's running normaliser, updated in every PPO
        # minibatch, keeps moving the controller's inputs and undoes what it learns on these small batches
        if skills is None:
            actor = make_beta_actor(2, 0, in_keys=("observation",), device=run.device)
        else:
            actor = make_categorical_actor(2, skills.num_skills, normalize_inputs=False, device=run.device)
        critic = make_value_critic(2, in_keys=("observation",), device=run.device)
    maze_steps_per_frame = 1 if skills is None else options.skill_steps
    evaluator = TaskEvaluator(make_env, episode_frames=config.max_steps, episodes=options.eval_episodes,
                              seed=run.seed, maze_steps_per_epoch=config.updates_per_epoch * config.frames_per_batch
                              * maze_steps_per_frame)
    return DownstreamSetup(env, actor, critic, config, evaluator, make_env)


def run_downstream(settings: DownstreamSettings) -> dict:
    """The downstream recipe with ``settings`` (``downstream_parser().parse_settings``): check inputs, PPO with per-epoch task
    success, final evaluation (with a random choice of actions as reference) and figures."""
    from edl_torchrl.options import run_settings
    from edl_torchrl.stages import StageRunner, learn
    from edl_torchrl.utils import make_logger

    torch.set_num_threads(1)
    run, options = settings.run, settings.options
    check_device(run.device)
    task, skills, inputs = check_downstream_inputs(options, device=run.device)
    config = downstream_config(settings.learn, options, task)
    name = "flat" if options.flat else Path(options.skills).name
    with StageRunner(run.out or f"runs/downstream_{task.name}_{name}_s{run.seed}", run_settings(
            "downstream", run, options, config), inputs=inputs, force_new=run.force_new) as runner:
        if runner.finished:
            return runner.finished_evaluation()
        setup = build_downstream(options, config, task, skills, run)
        result = learn(setup.env, setup.actor, setup.critic, config, run_dir=runner.run,
                       logger=make_logger(runner.run, run.logger), device=run.device, **setup.learn_kwargs())
        result.save(runner.run / "controller")
        final = downstream_evaluation(setup, result.per_epoch(), skills)
        runner.run.update_metrics({"evaluation": final})
        save_downstream_figures(runner.run.path, setup, task, result.per_epoch(), options.controller)
        runner.run.mark_stage_done("evaluate", task_success=final["task_success"])
    print(f"{runner.run.path}: {task.name} with {name}: success {final['task_success']:.2f} after "
          f"{final['maze_steps']:,} maze steps (random {'skills' if skills else 'actions'}: "
          f"{final['random_success']:.2f}{_best_sequence_note(final)})", file=sys.stderr)
    return final


def downstream_evaluation(setup: DownstreamSetup, per_epoch: dict, skills: TrainedSkills | None) -> dict:
    """The last epoch's success and maze steps, the best epoch's, a uniformly random controller's, and for a
    meta-controller the best fixed sequence of skills (what the skills allow without feedback)."""
    success = [s for s in per_epoch.get("task_success", []) if s is not None and math.isfinite(s)]  # evaluated epochs
    final = {"task_success": success[-1] if success else float("nan"),
             "best_task_success": max(success) if success else float("nan"),
             "maze_steps": per_epoch.get("maze_steps", [0])[-1],
             "random_success": setup.evaluator.random_success(),
             "controller": "skills" if skills is not None else "flat"}
    if skills is not None:
        final.update(skills_run=str(skills.settings.get("recipe")), num_skills=skills.num_skills)
        best = setup.evaluator.best_sequence(skills.num_skills)
        if best["best_sequence"] is not None:  # as the run's skill ids
            best["best_sequence"] = [int(skills.skill_ids[k]) for k in best["best_sequence"]]
        final.update(best)
    return final


def _best_sequence_note(final: dict) -> str:
    if final.get("best_sequence") is not None:
        return f"; best fixed sequence of skills {final['best_sequence']}: {final['best_sequence_success']:.2f}"
    if final.get("best_sequence_success") is not None:
        return "; no fixed sequence of skills reached the goal"
    return ""


def save_downstream_figures(run_dir: Path, setup: DownstreamSetup, task: Task, per_epoch: dict, controller: str) -> None:
    """``episodes.png``: the last evaluation's episodes on the maze (reached in colour); ``curves.png``."""
    from edl_torchrl.downstream import episode_paths
    from edl_torchrl.eval import plot_curves, plot_task_episodes, save_figure

    data = setup.evaluator.last_rollout
    if data is not None:
        paths, reached = episode_paths(data)
        ax = plot_task_episodes(setup.env.base_env.maze, paths, reached, task.goal, task.radius,
                                title=f"{task.name}: {controller} ({float(reached.float().mean()):.0%} reached)")
        save_figure(ax, run_dir / "episodes.png")
    keys = [k for k in ("task_success", "train_return", "entropy", "loss_critic") if k in per_epoch]
    save_figure(plot_curves(per_epoch, keys=keys, x_key="maze_steps"), run_dir / "curves.png")
