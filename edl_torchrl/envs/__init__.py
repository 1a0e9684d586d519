"""Point-maze environments: geometry and physics (``Maze``), the batched TorchRL env
(``PointMazeEnv``) and single-env gymnasium versions (``register_gym_envs``)."""
from .maze import LAYOUTS, Maze, get_maze, maze_names
from .point_maze import ACTION_RANGE, PointMazeEnv

__all__ = ["ACTION_RANGE", "LAYOUTS", "Maze", "PointMazeEnv", "get_maze", "maze_names"]
