"""Skill evaluation: metrics, plots, and batched skill rollouts."""
from .metrics import (
    cell_coverage,
    final_state_spread,
    goal_success,
    max_state_entropy,
    mutual_information_estimate,
    skills_outside,
    state_entropy,
    visited_cells,
)
from .plots import (
    plot_centroids,
    plot_curves,
    plot_maze,
    plot_partition,
    plot_reward_landscapes,
    plot_skill_panels,
    plot_skills,
    plot_states,
    save_figure,
    skill_colors,
)
from .rollouts import EXPLORATION_TYPES, SkillRollouts, rollout_skills

__all__ = [
    "rollout_skills",
    "SkillRollouts",
    "EXPLORATION_TYPES",
    "cell_coverage",
    "visited_cells",
    "final_state_spread",
    "skills_outside",
    "goal_success",
    "mutual_information_estimate",
    "state_entropy",
    "max_state_entropy",
    "skill_colors",
    "plot_maze",
    "plot_skills",
    "plot_skill_panels",
    "plot_states",
    "plot_reward_landscapes",
    "plot_curves",
    "plot_centroids",
    "plot_partition",
    "save_figure",
]
