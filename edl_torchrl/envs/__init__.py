"""Point-maze environments: geometry and physics (``Maze``), the batched TorchRL env
(``PointMazeEnv``) and single-env gymnasium versions (``PointMazeGymEnv``, ``register_gym_envs``)."""
from .gym_env import GYM_IDS, PointMazeGymEnv, register_gym_envs
from .maze import LAYOUTS, Maze, get_maze, maze_names
from .point_maze import ACTION_RANGE, PointMazeEnv

__all__ = [
    "ACTION_RANGE", "GYM_IDS", "LAYOUTS", "Maze", "PointMazeEnv", "PointMazeGymEnv",
    "get_maze", "maze_names", "register_gym_envs",
]
