"""EDL on any maze: Explore -> Discover -> Learn -> Evaluate (Campos et al., 2020).

    python recipes/edl.py --maze square --reward sr --explore oracle --epochs 50 --seed 0
    python recipes/edl.py --maze square --reward dense              # EDL without Sibling Rivalry (ablation)
    python recipes/edl.py --maze tree --explore smm --smm-buffer runs/smm_tree_s0 --smm-epoch 5

Stages (each an artifact in ``--out``, so a re-run resumes from the last finished stage or checkpoint):

1. Explore: states from the oracle (uniform p(s), 4096 samples) or an SMM run (``--smm-buffer`` = an SMM
   run directory or a states memmap; without it, SMM is trained first into ``--out/explore_smm``).
2. Discover: a VQ-VAE fit on those states (``discover/``: model, loss curve, centroids, code partition).
3. Learn: PPO on the EDL reward of the frozen VQ-VAE, the policy conditioned on the codebook vector e_z.
   ``--reward sr`` (default, the reference's EDL+SR) plays sibling pairs with Sibling Rivalry, gamma = 1,
   no final bootstrap and 3 hidden layers (as the reference runs it); ``dense`` is the reference's EDL
   without SR (1[d <= 0.15] - d); ``loglik`` the paper's -||s' - c_z||^2; ``posterior`` q(z|s').
4. Evaluate: 20 stochastic rollouts per skill from the start cell's centre: ``cell_coverage``, skill plot,
   per-skill reward landscapes (Appendix Fig. 10), learning curves; everything in ``metrics.json``.
"""
from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import torch
from torchrl.envs import TransformedEnv

from edl_torchrl.envs import PointMazeEnv, get_maze
from edl_torchrl.eval import (
    plot_curves,
    plot_reward_landscapes,
    plot_skill_epochs,
    plot_skills,
    rollout_skills,
    save_figure,
)
from edl_torchrl.modules import make_beta_actor, make_value_critic
from edl_torchrl.objectives.sibling_rivalry import SR_HIDDEN_SIZES, SiblingRivalry
from edl_torchrl.rewards.edl import SUCCESS_RADIUS, make_edl_reward
from edl_torchrl.cli import edl_parser
from edl_torchrl.stages.discovery import DiscoverConfig, FixedCentroids, discover
from edl_torchrl.stages.exploration import explore_oracle, load_states, save_states
from edl_torchrl.stages.learning import LearnConfig, learn
from edl_torchrl.utils import RunDir

def build_parser(description: str = __doc__, **defaults):
    """The recipe's flags (``edl_torchrl.cli.edl_parser``); ``defaults`` overrides them."""
    return edl_parser(description, **defaults)


def explore_states(args, maze, run: RunDir):
    """Stage 1. Oracle samples, or the states of an SMM run (trained here when no buffer is given)."""
    if args.explore == "oracle":
        return explore_oracle(maze, args.num_samples, generator=torch.Generator().manual_seed(args.seed))
    from edl_torchrl.stages.exploration import SMMArtifact, SMMConfig, explore_smm

    source = Path(args.smm_buffer) if args.smm_buffer else None
    if source is not None and not (source / "smm_artifact.json").exists():
        return load_states(source)  # a states memmap
    if source is not None:
        smm = SMMArtifact.load(source, load_modules=False)
    else:  # the reference's per-maze SMM settings (square / tree), trained here
        smm = explore_smm(maze, SMMConfig.for_maze(args.maze), run_dir=run / "explore_smm", device=args.device,
                          seed=args.seed, progress=not args.no_progress)
    return smm.states(args.smm_epoch)


def build_learner(args, maze, artifact):
    """Env with EDL's skill prior, reward, actor/critic and (for sr) the Sibling Rivalry batch source."""
    sr = args.reward == "sr"
    num_envs = 2 * args.num_pairs if sr else args.num_pairs
    env = TransformedEnv(PointMazeEnv(maze, num_envs=num_envs, max_steps=50, device=args.device, seed=args.seed),
                         make_skill_prior(args, artifact, args.seed))
    reward_kwargs = {"rectify": args.anti_goal == "rectified"} if sr else {}
    reward = make_edl_reward(args.reward, artifact.reward_model, **reward_kwargs).to(args.device)
    layers = args.hidden_layers or (len(SR_HIDDEN_SIZES) if sr else 2)
    hidden = (128,) * layers
    code_size = artifact.code_size
    actor = make_beta_actor(2, code_size, hidden, device=args.device)
    critic_keys = ("observation", "skill", "antigoal") if sr else ("observation", "skill")
    critic = make_value_critic(2 + code_size + (2 if sr else 0), hidden, in_keys=critic_keys, device=args.device)
    starts = mixed_start_sampler(maze, args.oracle_starts) if args.oracle_starts else None
    source = SiblingRivalry(env, reward, epsilon=args.sr_epsilon, start_sampler=starts, seed=args.seed) if sr else None
    return env, reward, actor, critic, source


def mixed_start_sampler(maze, oracle_fraction: float):
    """Start states drawn from the oracle p(s) with probability ``oracle_fraction``, else from the start cell."""
    if not 0.0 <= oracle_fraction <= 1.0:
        raise ValueError(f"oracle_fraction must be in [0, 1], got {oracle_fraction}")

    def sample(n: int, generator: torch.Generator) -> torch.Tensor:
        start_cell = maze.sample_start(n, generator=generator)
        oracle = maze.sample_uniform(n, generator=generator)
        use_oracle = torch.rand(n, 1, generator=generator, device=start_cell.device) < oracle_fraction
        return torch.where(use_oracle, oracle, start_cell)
    return sample


class EDLEvaluator:
    """Per-epoch evaluation: coverage of R rollouts per skill from the start cell's centre, how many skills
    reach their centroid on most rollouts, and the return.

    The skills are the ones the prior samples (``--skill-prior``). The return is the reference's
    ``cumulative_rew``: for sr, a0's return over ``R`` fresh sibling pairs; else the mean intrinsic return
    of the skill rollouts.
    """

    def __init__(self, args, maze, artifact, env, reward):
        self.env, self.maze, self.seed, self.rollouts = env, maze, args.seed, args.eval_rollouts
        self.reward = None if args.reward == "sr" else reward
        self.skill_ids = eval_skills(args, artifact)
        self.goals = artifact.centroids().to(args.device)[torch.as_tensor(self.skill_ids, device=args.device)]
        self.pairs = None
        if args.reward == "sr":
            eval_env = TransformedEnv(PointMazeEnv(maze, num_envs=2 * args.eval_rollouts, device=args.device,
                                                   seed=args.seed + 1), make_skill_prior(args, artifact, args.seed + 1))
            self.pairs = SiblingRivalry(eval_env, reward, epsilon=args.sr_epsilon, seed=args.seed + 1)

    def __call__(self, actor, epoch: int) -> dict:
        seed = self.seed + 1 + 1000 * epoch  # per-epoch seeds: identical numbers after a resume
        rollouts = rollout_skills(actor, self.env, rollouts_per_skill=self.rollouts, skill_ids=self.skill_ids,
                                  start_state="center", reward=self.reward, seed=seed, keep_data=False)
        inside = self.maze.in_start_room if self.maze.start_room is not None else None
        summary = rollouts.to_dict(self.maze, inside=inside, goals=self.goals, success_radius=SUCCESS_RADIUS)
        metrics = {"cell_coverage": summary["cell_coverage"], "final_spread": summary["mean_final_spread"],
                   "skills_reaching_goal": summary["skills_reaching_goal"],
                   # per skill (lists in skill order self.skill_ids): what the skills x epochs heat maps show
                   "skill_goal_success": summary["goal_success"], "skill_final_spread": summary["final_spread"],
                   "skill_mean_final": summary["mean_final_state"]}
        if inside is not None:
            metrics.update(skills_outside=summary["skills_outside"], skills_outside_by_mean=summary["skills_outside_by_mean"],
                           skill_outside_share=summary["outside_share"], skill_mean_final_outside=summary["mean_final_outside"])
        if rollouts.returns is not None:
            metrics["eval_return"] = float(rollouts.returns.mean())
        if self.pairs is not None:
            self.pairs.generator.manual_seed(seed)
            self.pairs.prior.set_seed(seed)
            self.pairs.env.set_seed(seed)
            device = torch.device(self.pairs.env.device)
            with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
                torch.manual_seed(seed)
                stats = self.pairs.evaluate(actor)
            metrics.update(stats, eval_return=stats["sr_a0_return"])
        return metrics


def make_skill_prior(args, artifact, seed: int):
    """EDL's skill prior: codebook vectors as skills, uniform over the codes in use (``--skill-prior all``: K)."""
    return artifact.skill_prior(seed=seed, only_used=args.skill_prior == "used", device=args.device)


def eval_skills(args, artifact) -> list[int]:
    return artifact.used_codes if args.skill_prior == "used" else list(range(artifact.num_codes))


def learn_config(args, source) -> LearnConfig:
    overrides = source.learn_overrides if source is not None else {}
    return LearnConfig(epochs=args.epochs, updates_per_epoch=args.updates_per_epoch, num_envs=args.num_pairs,
                       seed=args.seed, progress=not args.no_progress, adam=args.adam,
                       normalize_advantage_per_skill=args.advantage_norm == "skill", **overrides)


def evaluate(args, maze, artifact, env, reward, actor, run: RunDir) -> dict:
    """Stage 4. Rollouts from the start cell's centre, coverage and the figures."""
    rollouts = rollout_skills(actor, env, rollouts_per_skill=args.eval_rollouts, skill_ids=eval_skills(args, artifact),
                              start_state="center", seed=args.seed, keep_data=False)
    inside = maze.in_start_room if maze.start_room is not None else None
    centroids = artifact.centroids().to(args.device)
    metrics = rollouts.to_dict(maze, inside=inside, goals=centroids[rollouts.skill_ids.to(args.device)],
                               success_radius=SUCCESS_RADIUS, mutual_information=True)
    metrics.pop("skills_outside_mask", None)
    metrics["dead_codes"] = artifact.dead_codes
    save_figure(plot_skills(maze, rollouts.positions), run / "skills.png")
    landscape = plot_reward_landscapes(maze, lambda s, k: -(s.to(centroids) - centroids[k]).pow(2).sum(-1),
                                       artifact.num_codes)
    save_figure(landscape, run / "reward_landscapes.png")
    per_epoch = run.read_metrics().get("per_epoch", {})
    keys = [k for k in ("eval_return", "cell_coverage", "skills_reaching_goal", "train_return", "sr_success", "sr_dist_to_goal",
                        "loss_critic") if per_epoch.get(k)]
    if keys:
        save_figure(plot_curves(per_epoch, keys, x_key="epoch" if "epoch" in per_epoch else None), run / "curves.png")
    panels = {name: per_epoch[key] for name, key in (("rollouts ending outside the start room", "skill_outside_share"),
                                                    ("rollouts reaching the centroid", "skill_goal_success"))
              if per_epoch.get(key)}
    if panels:
        save_figure(plot_skill_epochs(panels, skill_ids=eval_skills(args, artifact)), run / "skills_by_epoch.png")
    return metrics


def run(args) -> dict:
    torch.set_num_threads(1)
    maze = get_maze(args.maze, device=args.device)
    out = args.out or f"runs/edl_{args.reward}_{maze.name}_s{args.seed}"
    run_dir = RunDir(out)
    run_dir.save_config({**run_dir.read_config(), "recipe": vars(args)})
    times = {}

    layout = None
    if args.centroids is not None:  # a fixed layout replaces Explore and Discover
        layout = FixedCentroids.from_json(args.centroids, codebook_seed=args.codebook_seed, maze=maze)
        run_dir.save_config({**run_dir.read_config(), "fixed_centroids": layout.summary()})

    # 1. Explore -------------------------------------------------------------------------------------
    tic = time.perf_counter()
    states = None
    if layout is None and run_dir.stage_done("explore"):
        states = load_states(run_dir / "explore")
    elif layout is None:
        states = explore_states(args, maze, run_dir)
        save_states(states, run_dir / "explore")
        run_dir.mark_stage_done("explore", source=args.explore, num_states=int(states.shape[0]))
    times["explore"] = time.perf_counter() - tic

    # 2. Discover ------------------------------------------------------------------------------------
    tic = time.perf_counter()
    if layout is not None:
        artifact = layout
    else:
        discover_config = DiscoverConfig(num_iterations=args.vqvae_iterations, compile=args.compile_vqvae)
        artifact = discover(states, discover_config, run_dir=run_dir / "discover", device=args.device, seed=args.seed,
                            maze=maze, progress=not args.no_progress)
        run_dir.mark_stage_done("discover", **{k: v for k, v in artifact.summary().items() if k != "centroids"})
    run_dir.update_metrics({"discover": artifact.summary()})
    times["discover"] = time.perf_counter() - tic

    # 3. Learn ---------------------------------------------------------------------------------------
    tic = time.perf_counter()
    torch.manual_seed(args.seed)  # network initialisation
    env, reward, actor, critic, source = build_learner(args, maze, artifact)
    config = learn_config(args, source)
    completion = lambda batch: reward.distance(batch[:, -1]).squeeze(-1) <= SUCCESS_RADIUS  # noqa: E731
    result = learn(env, actor, critic, config, reward=None if source is not None else reward, model_loss=None,
                   source=source, evaluator=EDLEvaluator(args, maze, artifact, env, reward),
                   completion_fn=completion if source is None and hasattr(reward, "distance") else None,
                   run_dir=run_dir, device=args.device)
    result.save(run_dir / "policy")
    run_dir.mark_stage_done("learn", epochs=len(result.history))
    times["learn"] = time.perf_counter() - tic

    # 4. Evaluate ------------------------------------------------------------------------------------
    tic = time.perf_counter()
    final = evaluate(args, maze, artifact, env, reward, actor, run_dir)
    times["evaluate"] = time.perf_counter() - tic
    final["stage_time_s"] = times
    final["learn_s_per_epoch"] = (sum(r.get("epoch_time", 0.0) for r in result.history) / len(result.history)
                                  if result.history else None)
    run_dir.update_metrics({"evaluation": final})
    run_dir.mark_stage_done("evaluate", cell_coverage=final["cell_coverage"])
    print(f"{out}: cell_coverage={final['cell_coverage']:.2f} "
          + (f"skills_outside_start_room={final['skills_outside']} " if "skills_outside" in final else "")
          + f"skills_reaching_goal={final['skills_reaching_goal']}/{final['num_skills']} "
          + f"eval_return={result.final.get('eval_return', float('nan')):.1f}  "
          + " ".join(f"{k}={v:.0f}s" for k, v in times.items()), file=sys.stderr)
    return final


def main(argv=None) -> dict:
    return run(build_parser().parse_args(argv))


if __name__ == "__main__":
    main()
