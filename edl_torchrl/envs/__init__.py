"""Point-maze environments: geometry and physics (``Maze``), the batched TorchRL env
(``PointMazeEnv``), single-env gymnasium versions (``PointMazeGymEnv``, ``register_gym_envs``) and a
physics soak (``soak_move``)."""
from .gym_env import GYM_IDS, PointMazeGymEnv, register_gym_envs
from .maze import LAYOUTS, Maze, get_maze, maze_names
from .point_maze import ACTION_RANGE, SUCCESS_RADIUS, PointMazeEnv
from .soak import SoakReport, crosses_wall, soak_move

__all__ = [
    "ACTION_RANGE", "GYM_IDS", "SUCCESS_RADIUS", "LAYOUTS", "Maze", "PointMazeEnv", "PointMazeGymEnv",
    "SoakReport", "crosses_wall", "get_maze", "maze_names", "register_gym_envs", "soak_move",
]
