"""The paper's figures from finished runs (see :mod:`edl_torchrl.paper.plans`): each builder returns the
Figure and a JSON-ready dict of the numbers it shows (with mean and 95 % bootstrap CI over seeds where
several ran). Every skill plot uses the same protocol: 20 stochastic rollouts per skill from a fixed start
(the start cell's centre; the square maze: the original notebook's (0, -0.5)).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from edl_torchrl.eval import (cell_coverage, plot_centroids, plot_interpolation_grid, plot_reward_landscapes,
                              plot_skills, rollout_skills)
from edl_torchrl.paper import appendix_a
from edl_torchrl.paper.plans import TREE_PRIOR, run_dir
from edl_torchrl.options import parse_box
from edl_torchrl.pipelines.trained import load_skills
from edl_torchrl.rewards import centroid_log_likelihood
from edl_torchrl.studies import bootstrap_ci

__all__ = ["BUILDERS", "ci", "start_dependence"]

ROLLOUTS = 20
NAMES = {"reverse_mi": "reverse MI", "forward_mi": "forward MI", "edl_oracle": "EDL (oracle)",
         "edl_smm": "EDL (SMM)", "edl_prior_left": "EDL (prior: left half)",
         "edl_whole_maze": "EDL, whole-maze variant"}


def ci(values) -> dict[str, Any]:
    """``{"mean", "ci95", "n", "values"}`` over seeds."""
    values = [float(v) for v in values]
    mean, low, high = bootstrap_ci(values)
    return {"mean": mean, "ci95": [low, high], "n": len(values), "values": values}


def _start(maze_name: str):
    return [0.0, -0.5] if maze_name == "square" else "center"


def _rollouts(skills, seed: int):
    return rollout_skills(skills.actor, skills.env, rollouts_per_skill=ROLLOUTS, skill_ids=skills.skill_ids,
                          start_state=_start(skills.maze.name), seed=seed, keep_data=False)


def _methods_figure(out: Path, maze: str, names: list[str], seeds: list[int], title: str):
    """One skills panel per method (seed ``seeds[0]``) and each method's coverage over seeds."""
    fig = Figure(figsize=(3.6 * len(names), 3.6), layout="constrained")
    numbers: dict[str, Any] = {"maze": maze, "rollouts_per_skill": ROLLOUTS, "methods": {}}
    for ax, name in zip(fig.subplots(1, len(names), squeeze=False)[0], names):
        coverages, outside = [], []
        for seed in seeds:
            skills = load_skills(run_dir(out, maze, name, seed))
            rollouts = _rollouts(skills, seed)
            coverages.append(cell_coverage(rollouts.positions, skills.maze))
            if skills.maze.start_room is not None:  # skills whose mean final state leaves the start room
                outside.append(rollouts.to_dict(skills.maze, inside=skills.maze.in_start_room)["skills_outside_by_mean"])
            if seed == seeds[0]:
                plot_skills(skills.maze, rollouts.positions, ax=ax, skill_ids=skills.skill_ids,
                            num_colors=max(10, max(skills.skill_ids) + 1),
                            title=f"{NAMES[name]}: coverage {coverages[-1]:.2f}")
        numbers["methods"][name] = {"cell_coverage": ci(coverages), **({"skills_outside": ci(outside)} if outside else {})}
    fig.suptitle(title, fontsize=10)
    return fig, numbers


def fig1(out: Path, seeds: list[int]):
    return _methods_figure(out, "bottleneck", ["forward_mi", "reverse_mi", "edl_oracle", "edl_whole_maze"], seeds,
                           "Figure 1: forward MI, reverse MI and EDL on the bottleneck maze, and EDL's whole-maze "
                           "variant (graph distance in Sibling Rivalry, shaping)")


def fig2(out: Path, seeds: list[int]):
    return _methods_figure(out, "square", ["reverse_mi", "forward_mi", "edl_oracle", "edl_smm"], seeds,
                           "Figure 2: the square maze")


def fig4(out: Path, seeds: list[int]):
    names = ["reverse_mi", "forward_mi", "edl_oracle", "edl_smm", "edl_prior_left"]
    fig, numbers = _methods_figure(out, "tree", names, seeds, "Figure 4: the tree maze")
    box, shares = parse_box(TREE_PRIOR), []
    for seed in seeds:
        skills = load_skills(run_dir(out, "tree", "edl_prior_left", seed))
        positions = _rollouts(skills, seed).positions.reshape(-1, 2)
        inside = ((positions[:, 0] >= box[0]) & (positions[:, 0] <= box[1]) & (positions[:, 1] >= box[2])
                  & (positions[:, 1] <= box[3]))
        shares.append(float(inside.float().mean()))
    numbers["prior"] = {"region": TREE_PRIOR, "share_of_rollout_states_inside": ci(shares)}
    return fig, numbers


def start_dependence(centre, left) -> float:
    """How much a method's skills depend on the start: the Wasserstein-1 distance between the final x positions
    of all rollouts of the run trained (and evaluated) from the centre and of the one from the left end."""
    a = np.sort(centre.final_states[..., 0].reshape(-1).cpu().numpy())
    b = np.sort(left.final_states[..., 0].reshape(-1).cpu().numpy())
    quantiles = np.linspace(0.0, 1.0, 1001)
    return float(np.abs(np.quantile(a, quantiles) - np.quantile(b, quantiles)).mean())


def fig3(out: Path, seeds: list[int]):
    names = ["reverse_mi", "forward_mi", "edl_oracle"]
    fig = Figure(figsize=(3.4 * len(names), 1.9), layout="constrained")
    axes = fig.subplots(2, len(names), squeeze=False)
    numbers: dict[str, Any] = {"metric": "W1 distance of final x positions, centre start vs left start",
                               "methods": {}}
    for col, name in enumerate(names):
        distances = []
        for seed in seeds:
            runs = [_rollouts(load_skills(run_dir(out, maze, name, seed)), seed) for maze in ("corridor", "corridor_left")]
            distances.append(start_dependence(*runs))
            if seed == seeds[0]:
                for row, (maze, rollouts) in enumerate(zip(("corridor", "corridor_left"), runs)):
                    skills = load_skills(run_dir(out, maze, name, seed))
                    plot_skills(skills.maze, rollouts.positions, ax=axes[row, col], skill_ids=skills.skill_ids,
                                num_colors=10, title=f"{NAMES[name]}, {'centre' if row == 0 else 'left'} start")
                    axes[row, col].title.set_fontsize(8)
        numbers["methods"][name] = {"start_dependence": ci(distances)}
    edl = numbers["methods"]["edl_oracle"]["start_dependence"]["values"]
    numbers["edl_smaller_than_both_mi_on_seeds"] = sum(
        all(edl[i] < numbers["methods"][m]["start_dependence"]["values"][i] for m in ("reverse_mi", "forward_mi"))
        for i in range(len(seeds)))
    fig.suptitle("Figure 3: the corridor from the centre (top) and from the left end (bottom)", fontsize=10)
    return fig, numbers


def fig6(out: Path, seeds: list[int]):
    rho = appendix_a.visitation()
    maps = {"reverse form": appendix_a.reverse_rewards(rho), "forward form": appendix_a.forward_rewards(rho)}
    fig = Figure(figsize=(7.0, 7.2), layout="constrained")
    axes = fig.subplots(2, 2)
    image = None
    for row, (name, values) in enumerate(maps.items()):
        for z in range(2):
            ax, shown = axes[row, z], np.ma.masked_invalid(np.clip(values[z].numpy(), -3.0, None))
            image = ax.imshow(shown, origin="lower", cmap="viridis", vmin=-3.0, vmax=math.log(2.0))
            ax.add_patch(Rectangle((appendix_a.START[0] - 0.5, appendix_a.START[1] - 0.5), 1, 1, fill=False,
                                   edgecolor="red", lw=2))
            ax.set_title(f"skill {z}: {name}", fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
    fig.colorbar(image, ax=axes, shrink=0.6, label="reward (clipped at -3; -inf: only the other skill goes)")
    fig.suptitle("Figure 6: reverse r = log q(z|s) + log N, forward r = log q(s|z) / sum_i q(s|z_i) + log N;\n"
                 "start tile in red; every unvisited tile gets exactly 0", fontsize=9)
    return fig, {"closed_forms": appendix_a.closed_forms(), "grid": appendix_a.GRID, "start": appendix_a.START,
                 "reverse": appendix_a.reverse_rewards(rho).tolist(), "forward": appendix_a.forward_rewards(rho).tolist()}


def fig7(out: Path, seeds: list[int]):
    seed = seeds[0]
    forward, edl = (load_skills(run_dir(out, "bottleneck", n, seed)) for n in ("forward_mi", "edl_oracle"))
    means = forward.result.model.means().detach().cpu()
    centroids = edl.layout.centroids().cpu()
    fig = Figure(figsize=(8.4, 4.0), layout="constrained")
    left, right = fig.subplots(1, 2)
    plot_centroids(forward.maze, means, ax=left, legend=False)
    left.set_title("forward MI: argmax_s q(s|z) = mu(z)", fontsize=9)
    plot_centroids(edl.maze, centroids, ax=right, legend=False, dead_codes=edl.layout.dead_codes)
    right.set_title("EDL: VQ-VAE centroids", fontsize=9)
    inside = lambda p: edl.maze.in_start_room(p).tolist()  # noqa: E731
    return fig, {"forward_mi_goals": means.tolist(), "edl_centroids": centroids.tolist(),
                 "forward_mi_goals_in_start_room": inside(means), "edl_centroids_in_start_room": inside(centroids),
                 "forward_mi_goals_outside_free_space": (edl.maze.cell_index(means) < 0).tolist()}


def _landscape(out: Path, seeds: list[int], name: str, reward_fn_of, label: str, vmin, vmax, cmap="viridis"):
    """Per-skill reward maps of run ``name`` (``reward_fn_of(skills)(states, skill_id)``), its rollouts in grey."""
    seed = seeds[0]
    skills = load_skills(run_dir(out, "bottleneck", name, seed))
    rollouts = _rollouts(skills, seed)
    reward = reward_fn_of(skills)
    fig = plot_reward_landscapes(skills.maze, reward, len(skills.skill_ids), skill_ids=skills.skill_ids,
                                 positions=rollouts.positions, mark_max=True, vmin=vmin, vmax=vmax, cmap=cmap)
    fig.suptitle(label, fontsize=10)
    grid = skills.maze.sample_uniform(20000, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        best = [grid[reward(grid, k).reshape(-1).argmax()].tolist() for k in skills.skill_ids]
    visited = [skills.maze.cell_index(positions.reshape(-1, 2)) for positions in rollouts.positions]
    best_cells = skills.maze.cell_index(torch.tensor(best))
    return fig, {"skill_ids": list(skills.skill_ids), "argmax_per_skill": best,
                 "argmax_in_a_cell_its_rollouts_visit": [bool(torch.isin(c, v)) for c, v in zip(best_cells, visited)],
                 "argmax_in_start_room": skills.maze.in_start_room(torch.tensor(best)).tolist(),
                 "cell_coverage_of_rollouts": cell_coverage(rollouts.positions, skills.maze)}


def fig8(out: Path, seeds: list[int]):
    def reward_fn_of(skills):
        def reward(states, k):
            log_q = skills.result.model.log_prob_all(states)  # [M, K]
            return log_q[:, k] - torch.logsumexp(log_q, -1) + math.log(log_q.shape[-1])
        return reward
    return _landscape(out, seeds, "forward_mi", reward_fn_of, "Figure 8: forward-MI reward per skill "
                      "(log q(s|z) - log sum_i q(s|z_i) + log K)", -5.0, math.log(10))


def fig9(out: Path, seeds: list[int]):
    def reward_fn_of(skills):
        return lambda states, k: torch.softmax(skills.result.model(states), -1)[:, k]
    return _landscape(out, seeds, "reverse_mi", reward_fn_of, "Figure 9: reverse-MI posterior q(z|s) per skill", 0.0, 1.0)


def fig10(out: Path, seeds: list[int]):
    def reward_fn_of(skills):
        centroids = skills.layout.centroids()
        return lambda states, k: centroid_log_likelihood(states.to(centroids), centroids[k])
    return _landscape(out, seeds, "edl_oracle", reward_fn_of,
                      "Figure 10: EDL reward per skill, -||s - c_k||^2 (clipped at -20)", -20.0, 0.0, cmap="bwr")


def fig11(out: Path, seeds: list[int]):
    seed = seeds[0]
    skills = load_skills(run_dir(out, "bottleneck", "edl_oracle", seed))
    chosen = torch.tensor(skills.skill_ids)[torch.randperm(len(skills.skill_ids),
                                                           generator=torch.Generator().manual_seed(seed))[:4]].tolist()
    fig, rollouts = plot_interpolation_grid(skills.maze, skills.actor, skills.env, skills.layout.codebook(), chosen,
                                            num_colors=skills.layout.num_codes, rollouts_per_skill=ROLLOUTS, seed=seed)
    finals = rollouts.final_states.mean(1).reshape(len(chosen), len(chosen), 2)
    return fig, {"skills": chosen, "weight": 0.5, "mean_final_state": finals.tolist()}


BUILDERS = {"fig1": fig1, "fig2": fig2, "fig3": fig3, "fig4": fig4, "fig6": fig6, "fig7": fig7, "fig8": fig8, "fig9": fig9,
            "fig10": fig10, "fig11": fig11}
