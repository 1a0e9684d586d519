"""Per-skill Sibling Rivalry diagnostics of a trained EDL+SR run (``recipes/sr_skill_stats.py``)."""
from __future__ import annotations

import torch
from torchrl.envs import TransformedEnv

from edl_torchrl.stages.sibling_rivalry import SR_EPSILON, SiblingRivalry

__all__ = ["sr_skill_stats"]


def sr_skill_stats(skills, pairs: int = 100, seed: int = 0) -> list[dict]:
    """Per-skill Sibling Rivalry diagnostics of a trained EDL+SR run (``pipelines.trained.load_skills``):
    for every skill in use, ``pairs`` sibling pairs from the run's training start rule; per skill the
    success rate, the share kept by the inclusion rule, the return (mean, std), the critic's V(s0), and
    where the maze has a start room the share of episodes ending outside it and the returns of those
    that leave and of those that stay."""
    from edl_torchrl.envs import PointMazeEnv
    from edl_torchrl.rewards.specs import make_edl_reward

    options = skills.settings.get("EDLOptions", {})
    if options.get("reward") != "sr":
        raise ValueError(f"not an EDL+SR run (reward={options.get('reward')!r})")
    if options.get("distance", "euclidean") != "euclidean" or options.get("shaping"):
        raise ValueError("sr_skill_stats replays the original's Euclidean SR reward; this run was trained with "
                         f"--distance {options.get('distance')} --shaping {options.get('shaping')}")
    maze, layout, device = skills.maze, skills.layout, skills.env.device
    env = TransformedEnv(PointMazeEnv(maze, num_envs=2 * pairs, device=device, seed=seed),
                         layout.skill_prior(seed=seed, only_used=options.get("skill_prior", "used") == "used",
                                            device=device))
    reward = make_edl_reward("sr", layout.reward_model, rectify=options.get("anti_goal", "rectified") == "rectified")
    starts = maze.start_sampler(options.get("oracle_starts", 0.0)) if options.get("oracle_starts") else None
    source = SiblingRivalry(env, reward.to(device), epsilon=options.get("sr_epsilon", SR_EPSILON),
                            start_sampler=starts, seed=seed)
    critic, centroids = skills.result.critic, layout.centroids()
    inside = maze.in_start_room if maze.start_room is not None else None
    rows = []
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        for k in skills.skill_ids:
            batch, outcome = source.rollout_pairs(skills.actor, skill_ids=torch.full((pairs,), k, dtype=torch.long))
            returns = batch.get(("next", "reward")).sum((-2, -1))
            with torch.no_grad():
                v0 = critic(batch[:, 0].clone()).get("state_value").squeeze(-1)
            row = {"skill": k, "centroid": [round(float(c), 2) for c in centroids[k]],
                   "success": float(outcome.success.float().mean()), "included": float(outcome.include.float().mean()),
                   "return": float(returns.mean()), "return_std": float(returns.std()), "v0": float(v0.mean())}
            if inside is not None:
                out = ~inside(batch.get(("next", "observation"))[:, -1])
                row["outside"] = float(out.float().mean())
                row["return_outside"] = float(returns[out].mean()) if out.any() else None
                row["return_inside"] = float(returns[~out].mean()) if (~out).any() else None
            rows.append(row)
    return rows
