"""Single-env gymnasium versions of the point mazes (same physics code as ``PointMazeEnv``).

Registered (by :func:`register_gym_envs`, called on ``import edl_torchrl``) as
``edl_torchrl/BottleneckMaze-v0``, ``SquareMaze-v0``, ``CorridorMaze-v0``, ``CorridorLeftMaze-v0``
and ``TreeMaze-v0``; ``render_mode="rgb_array"`` draws the maze and the agent with matplotlib (Agg).
"""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch

from .maze import Maze, get_maze
from .point_maze import ACTION_RANGE

__all__ = ["PointMazeGymEnv", "register_gym_envs", "GYM_IDS"]

#: gymnasium id -> maze name.
GYM_IDS = {
    "edl_torchrl/BottleneckMaze-v0": "bottleneck",
    "edl_torchrl/SquareMaze-v0": "square",
    "edl_torchrl/CorridorMaze-v0": "corridor",
    "edl_torchrl/CorridorLeftMaze-v0": "corridor_left",
    "edl_torchrl/TreeMaze-v0": "tree",
}


class PointMazeGymEnv(gym.Env):
    """One point maze as a ``gymnasium.Env``: observation = position (2,), action = displacement
    in [-0.95, 0.95]^2 (clamped; non-finite actions raise ``ValueError``), reward 0, episodes
    truncated after ``max_steps`` steps. ``reset(options={"start_state": (x, y)})`` starts at a
    given position; otherwise the start follows §2.4. Randomness (start states, collision
    repulsion) comes from a ``torch.Generator`` seeded through ``reset(seed=...)``."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, maze: str | Maze = "bottleneck", max_steps: int = 50, render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
            raise ValueError(f"max_steps must be a positive int, got {max_steps!r}")
        self.maze = get_maze(maze) if isinstance(maze, str) else maze.to("cpu")
        self.max_steps, self.render_mode = max_steps, render_mode
        xmin, xmax, ymin, ymax = self.maze.bounds
        if self.maze.is_closed:
            low, high = np.array([xmin, ymin], np.float32), np.array([xmax, ymax], np.float32)
        else:
            low, high = np.full(2, -np.inf, np.float32), np.full(2, np.inf, np.float32)
        self.observation_space = gym.spaces.Box(low, high, shape=(2,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-ACTION_RANGE, ACTION_RANGE, shape=(2,), dtype=np.float32)
        self._generator = torch.Generator()
        self._seeded = False
        self._repulsion = self.maze._repulsion(self._generator, None)
        self._pos = torch.zeros(1, 2)
        self._steps = 0
        self._figure = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._generator.manual_seed(int(seed))
            self._seeded = True
        elif not self._seeded:  # first reset without a seed: derive one from gymnasium's RNG
            self._generator.manual_seed(int(self.np_random.integers(2**62)))
            self._seeded = True
        start = (options or {}).get("start_state")
        if start is not None:
            start = torch.as_tensor(np.asarray(start, dtype=np.float32)).reshape(1, 2)
            if not bool(torch.isfinite(start).all()) or int(self.maze.cell_index(start)[0]) < 0:
                raise ValueError(f"start_state {start[0].tolist()} is not a finite position inside the "
                                 f"free cells of maze {self.maze.name!r}")
            self._pos = start
        else:
            self._pos = self.maze.sample_start(1, generator=self._generator)
        self._steps = 0
        return self._observation(), {}

    def step(self, action):
        action = np.asarray(action, dtype=np.float32).reshape(-1)
        if action.shape != (2,):
            raise ValueError(f"action must have 2 components, got shape {action.shape}")
        if not np.isfinite(action).all():
            raise ValueError("PointMazeGymEnv got a non-finite action (NaN or inf)")
        delta = torch.from_numpy(np.clip(action, -ACTION_RANGE, ACTION_RANGE)).reshape(1, 2)
        self._pos, _ = self.maze._move(self._pos, delta, self._repulsion)
        self._steps += 1
        return self._observation(), 0.0, False, self._steps >= self.max_steps, {}

    def _observation(self) -> np.ndarray:
        return self._pos[0].numpy().astype(np.float32, copy=True)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._figure is None:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self._figure = Figure(figsize=(4, 4 * self._aspect()), dpi=64)
            FigureCanvasAgg(self._figure)
            ax = self._figure.add_axes((0, 0, 1, 1))
            self.maze.plot(ax)
            (self._agent,) = ax.plot([], [], "o", color="tab:red", markersize=8, zorder=3)
        x, y = self._pos[0].tolist()
        self._agent.set_data([x], [y])
        self._figure.canvas.draw()
        return np.asarray(self._figure.canvas.buffer_rgba())[..., :3].copy()

    def _aspect(self) -> float:
        xmin, xmax, ymin, ymax = self.maze.bounds
        return min(max((ymax - ymin) / (xmax - xmin), 0.25), 4.0)

    def close(self):
        self._figure = None


def register_gym_envs() -> None:
    """Register the mazes with gymnasium (idempotent)."""
    for env_id, maze in GYM_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=f"{__name__}:PointMazeGymEnv", kwargs={"maze": maze})
