"""edl_torchrl: unsupervised skill discovery (EDL and its baselines) as composable TorchRL components.

The pipeline of Campos et al. (ICML 2020), "Explore, Discover and Learn":

* ``edl_torchrl.envs``: the paper's 2-D point mazes (exact physics, batched ``EnvBase``, gymnasium envs);
* ``edl_torchrl.transforms``: ``SkillPrior`` (z ~ p(z) per episode) and ``IntrinsicReward``;
* ``edl_torchrl.rewards``: reverse/forward MI, EDL and SMM rewards, each a module ``reward(td) -> [*B, 1]``;
* ``edl_torchrl.modules`` / ``edl_torchrl.objectives``: networks (Beta actor, VQ-VAE, ...) and their losses;
* ``edl_torchrl.stages``: ``explore_oracle`` / ``explore_smm`` -> ``discover`` -> ``learn``;
* ``edl_torchrl.eval``: skill rollouts, coverage and I(S;Z) metrics, paper-style figures.

Importing the package registers the gymnasium ids ``edl_torchrl/BottleneckMaze-v0``, ``SquareMaze-v0``,
``CorridorMaze-v0`` and ``TreeMaze-v0``.
"""
from edl_torchrl.envs import Maze, PointMazeEnv, get_maze, maze_names, register_gym_envs
from edl_torchrl.eval import cell_coverage, plot_skills, rollout_skills
from edl_torchrl.modules import VQVAE, ScaledBeta, make_beta_actor, make_value_critic
from edl_torchrl.rewards import EDLDenseReward, EDLSiblingRivalryReward, ForwardMIReward, ReverseMIReward
from edl_torchrl.stages import (
    DiscoverConfig,
    LearnConfig,
    SMMConfig,
    discover,
    explore_oracle,
    explore_smm,
    learn,
)
from edl_torchrl.transforms import IntrinsicReward, SkillPrior

__version__ = "0.1.0"

register_gym_envs()

__all__ = [
    "Maze", "PointMazeEnv", "get_maze", "maze_names", "register_gym_envs",
    "SkillPrior", "IntrinsicReward",
    "ReverseMIReward", "ForwardMIReward", "EDLDenseReward", "EDLSiblingRivalryReward",
    "ScaledBeta", "make_beta_actor", "make_value_critic", "VQVAE",
    "explore_oracle", "explore_smm", "SMMConfig", "discover", "DiscoverConfig", "learn", "LearnConfig",
    "rollout_skills", "cell_coverage", "plot_skills",
]
