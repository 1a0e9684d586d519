"""The MI baselines' recipe: PPO skills rewarded by a mutual-information model trained alongside (§4.1-§4.2).

    python recipes/mi_baseline.py --method reverse_mi --maze bottleneck --epochs 50 --seed 0

``recipes/reverse_mi.py`` and ``recipes/forward_mi.py`` are this script with the method fixed. Writes into
``--out`` (default ``runs/<method>_<maze>_s<seed>``): ``config.json``, ``metrics.json`` (per-epoch curves and
final values: cell coverage, eval return, discriminator accuracy or skill-model loss, I(S;Z) estimate),
``skills.png`` (20 stochastic rollouts per skill from a fixed start), ``random_states.png`` (states of an
untrained policy, 100 rollouts per skill), ``curves.png``, TorchRL CSV logs and checkpoints. Re-running with
the same ``--out`` resumes from the last checkpoint.
"""
from __future__ import annotations

import argparse
import dataclasses

import torch
from torchrl.envs import TransformedEnv

from edl_torchrl.envs import PointMazeEnv, get_maze
from edl_torchrl.eval import plot_curves, plot_skills, plot_states, save_figure
from edl_torchrl.eval.rollouts import rollout_skills
from edl_torchrl.cli import mi_parser
from edl_torchrl.modules import GaussianSkillModel, SkillDiscriminator, make_beta_actor, make_value_critic
from edl_torchrl.rewards import ForwardMIReward, ReverseMIReward
from edl_torchrl.stages import LearnConfig, learn
from edl_torchrl.transforms import SkillPrior
from edl_torchrl.utils import RunDir, seed_everything


def make_reward(method: str, k: int, normalize: bool, device: str):
    """The method's reward and the name of its model's training metric."""
    if method == "reverse_mi":  # log q(z|s') - log p(z), discriminator on s' (§4.1)
        return ReverseMIReward(SkillDiscriminator(k, normalize_inputs=normalize, device=device), k), "disc_accuracy"
    if method == "forward_mi":  # log q(s'|z) - log 1/K sum_i q(s'|z_i), Gaussian skill model (§4.2)
        return ForwardMIReward(GaussianSkillModel(k, normalize_inputs=normalize, device=device), k), "model_loss"
    raise ValueError(f"unknown method {method!r}; choose reverse_mi or forward_mi")


def parse_args(argv=None, method: str | None = None, description: str | None = None) -> argparse.Namespace:
    return mi_parser(method, description or __doc__.splitlines()[0]).parse_args(argv)


def main(argv=None, method: str | None = None, description: str | None = None) -> dict:
    args = parse_args(argv, method, description)
    torch.set_num_threads(1)
    method = args.method
    run = RunDir(args.out or f"runs/{method}_{args.maze}_s{args.seed}")
    seed_everything(args.seed)
    k, maze = args.skills, get_maze(args.maze)
    normalize = "tree" in args.maze  # the reference turns input normalisation on only for the tree maze (§8.1)
    config = LearnConfig(epochs=args.epochs, updates_per_epoch=args.updates_per_epoch, num_envs=args.num_envs,
                         eval_rollouts_per_skill=args.eval_rollouts, seed=args.seed, logger=args.logger, adam=args.adam,
                         progress=not args.no_progress)
    run.save_config({**vars(args), "normalize_inputs": normalize, "learn": dataclasses.asdict(config)})

    # env with the skill prior, Beta policy, critic, and the method's reward (its model trains alongside)
    env = TransformedEnv(PointMazeEnv(maze, num_envs=config.env_rows(trains_model=True), max_steps=config.max_steps,
                                      device=args.device, seed=args.seed),
                         SkillPrior(k, seed=args.seed, device=args.device))
    actor = make_beta_actor(2, k, normalize_inputs=normalize, device=args.device)
    critic = make_value_critic(2 + k, normalize_inputs=normalize, device=args.device)
    untrained_actor = make_beta_actor(2, k, device=args.device)
    reward, model_metric = make_reward(method, k, normalize, args.device)
    reward = reward.to(args.device)

    # learn: reward model on batch A, PPO on batch B, evaluation every epoch, checkpoints
    result = learn(env, actor, critic, config, reward=reward, run_dir=run, device=args.device)
    result.save(run / "learn")

    # evaluate: stochastic rollouts from a fixed start (the notebook's s0 for the square maze)
    start = [0.0, -0.5] if args.maze in ("square", "square_a") else "center"
    rollouts = rollout_skills(actor, env, rollouts_per_skill=args.eval_rollouts, start_state=start, reward=reward,
                              seed=args.seed)
    inside = maze.in_start_room if maze.start_room is not None else None
    final = rollouts.to_dict(maze, inside=inside, mutual_information=True)
    final.pop("skills_outside_mask", None)
    final.update({model_metric: result.final.get(model_metric)}, env_steps=result.final.get("env_steps"),
                 wall_time=result.final.get("wall_time"))
    if method == "forward_mi":  # the method's "goal states" mu(z_i) (Appendix Fig. 7)
        final["skill_means"] = reward.skill_model.means().detach().tolist()
    run.update_metrics({"evaluation": final})

    # figures: skills, states of an untrained policy (Appendix D), learning curves
    save_figure(plot_skills(maze, rollouts.positions, title=f"{method} ({args.maze})").figure, run / "skills.png")
    random_rollouts = rollout_skills(untrained_actor, env, rollouts_per_skill=5 * args.eval_rollouts,
                                     start_state=start, seed=args.seed)
    save_figure(plot_states(maze, random_rollouts.positions.reshape(-1, 2), title="random policy").figure,
                run / "random_states.png")
    curves = result.per_epoch()
    keys = [key for key in ("eval_return", "cell_coverage", model_metric, "train_return") if key in curves]
    save_figure(plot_curves(curves, keys=keys, x_key="epoch"), run / "curves.png")
    print(f"{method} {args.maze}: coverage {final['cell_coverage']:.3f}, return {final['mean_return']:.1f} "
          f"(max {50 * torch.log(torch.tensor(float(k))).item():.1f}), I(S;Z) {final['mi']:.2f} / {final['mi_log_k']:.2f} "
          f"-> {run.path}")
    return final


if __name__ == "__main__":
    main()
