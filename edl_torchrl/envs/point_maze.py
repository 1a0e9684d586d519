"""``PointMazeEnv``: the paper's 2-D point mazes as a natively batched, stateful TorchRL env."""
from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from .maze import Maze, get_maze

__all__ = ["PointMazeEnv", "ACTION_RANGE", "SUCCESS_RADIUS"]

#: Per-axis bound of the displacement actions (``action_range`` of every maze used by EDL).
ACTION_RANGE = 0.95
#: A state within this distance of its goal counts as reaching it (the original's ``dist_threshold``): the
#: success bonus of the EDL rewards, Sibling Rivalry's achieved state, goal success in evaluations.
SUCCESS_RADIUS = 0.15


class PointMazeEnv(EnvBase):
    """N point mazes stepped together (``batch_size=[num_envs]``), with the exact §2.3 physics.

    * observation ``"observation"`` [N, 2]: the agent position; action ``"action"`` [N, 2]: a
      displacement, clamped to [-0.95, 0.95] (another shape, or on the CPU a non-finite action,
      raises ``ValueError``).
    * reward ``"reward"`` [N, 1]: always 0 (skill discovery supplies intrinsic rewards).
    * episodes last ``max_steps`` steps and end as truncation (``terminated`` is always False).
    * resets: start states follow §2.4 (``Maze.sample_start``); ``"_reset"`` [N, 1] resets only
      the masked rows, the others keep their state; ``env.reset(TensorDict(start_state=s,
      batch_size=[N]))`` starts the (masked) rows at the given positions ``s`` [N, 2]
      (``"start_state"`` is declared in the state spec, so ``TransformedEnv`` passes it on).
    * randomness (start states and the collision repulsion) comes from the env's own
      ``torch.Generator`` seeded by ``seed`` / ``set_seed``: the same seed gives the same rollout.
    * ``"start_state"`` is also an output: each row's episode start, carried through the episode
      (Sibling Rivalry's ``sibling_reset``). Like any TorchRL state key it is read back when a
      tensordict holding it is passed to ``reset``; auto-resets (rollout, Collector) drop it, so
      they sample fresh starts. ``env.positions`` always holds the true current state; a partial
      ``reset`` whose input lacks ``"observation"`` returns TorchRL's merge of that input for the
      rows that were not reset.

    Args:
        maze: a maze name (see ``edl_torchrl.envs.maze_names()``) or a :class:`Maze`.
        num_envs: number of parallel envs N.
        max_steps: episode length (50 in every example config).
        device: where states and outputs live.
        seed: seed of the env's generator (a random one when None).
    """

    batch_locked = True

    def __init__(
        self,
        maze: str | Maze = "bottleneck",
        num_envs: int = 1,
        max_steps: int = 50,
        device: torch.device | str = "cpu",
        seed: int | None = None,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
        if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
            raise ValueError(f"max_steps must be a positive int, got {max_steps!r}")
        if not isinstance(maze, (str, Maze)):
            raise TypeError(f"maze must be a maze name or a Maze, got {type(maze).__name__}")
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.maze = get_maze(maze, device=self.device) if isinstance(maze, str) else maze.to(self.device)
        self.num_envs, self.max_steps = num_envs, max_steps
        n = num_envs

        xmin, xmax, ymin, ymax = self.maze.bounds
        if self.maze.is_closed:  # the walls keep every position inside the bounding box
            position_spec = lambda: Bounded(  # noqa: E731
                low=torch.tensor([xmin, ymin], device=self.device).expand(n, 2),
                high=torch.tensor([xmax, ymax], device=self.device).expand(n, 2),
                shape=(n, 2), device=self.device)
        else:
            position_spec = lambda: Unbounded(shape=(n, 2), device=self.device)  # noqa: E731
        flag = lambda: Categorical(2, shape=(n, 1), dtype=torch.bool, device=self.device)  # noqa: E731
        self.observation_spec = Composite(observation=position_spec(), shape=(n,), device=self.device)
        self.action_spec = Bounded(-ACTION_RANGE, ACTION_RANGE, shape=(n, 2), device=self.device)
        self.reward_spec = Unbounded(shape=(n, 1), device=self.device)
        self.done_spec = Composite(done=flag(), terminated=flag(), truncated=flag(), shape=(n,), device=self.device)
        self.state_spec = Composite(start_state=position_spec(), shape=(n,), device=self.device)

        self._generator = torch.Generator(device=self.device)
        self._repulsion = self.maze._repulsion(self._generator, None)
        self._pos = torch.zeros(n, 2, device=self.device)
        self._steps = torch.zeros(n, 1, dtype=torch.long, device=self.device)
        self._start = torch.zeros(n, 2, device=self.device)
        self._set_seed(seed)

    # ------------------------------------------------------------------ EnvBase API
    def _set_seed(self, seed: int | None) -> None:
        if seed is None:  # a fresh seed without reseeding the global RNG
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self._seed = int(seed)
        self._generator.manual_seed(self._seed)

    def to(self, device: torch.device | str) -> "PointMazeEnv":
        """Move the env, its maze, state and generator to ``device`` (the generator restarts from the seed:
        a generator's state cannot cross device types)."""
        before = self.device
        out = super().to(device)
        if self.device != before:
            self.maze = self.maze.to(self.device)
            self._pos, self._steps, self._start = (t.to(self.device) for t in (self._pos, self._steps, self._start))
            self._generator = torch.Generator(device=self.device).manual_seed(self._seed)
            self._repulsion = self.maze._repulsion(self._generator, None)
        return out

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        n = self.num_envs
        mask = None if tensordict is None else tensordict.get("_reset", None)
        start = None if tensordict is None else tensordict.get("start_state", None)
        mask = (torch.ones(n, dtype=torch.bool, device=self.device) if mask is None
                else mask.reshape(n).to(self.device, torch.bool))
        if start is not None:
            start = self._check_start_state(start, mask)
        else:
            start = torch.zeros(n, 2, device=self.device)
            num_reset = int(mask.sum())
            if num_reset:
                start[mask] = self.maze.sample_start(num_reset, generator=self._generator)
        self._pos = torch.where(mask.unsqueeze(1), start, self._pos)
        self._steps = torch.where(mask.unsqueeze(1), 0, self._steps)
        self._start = torch.where(mask.unsqueeze(1), start, self._start)
        false = torch.zeros(n, 1, dtype=torch.bool, device=self.device)
        return TensorDict(
            observation=self._pos.clone(), start_state=self._start.clone(),  # the state stays private
            done=false, terminated=false.clone(), truncated=false.clone(),
            batch_size=self.batch_size, device=self.device,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        if action.shape != self._pos.shape:
            raise ValueError(f"PointMazeEnv needs actions of shape {list(self._pos.shape)} (a 2-D displacement per "
                             f"env), got {list(action.shape)}")
        # Non-finite actions raise on the CPU (one cheap reduction); on an accelerator that check would
        # stall every step on a host sync, so there they are left to the policy (a Beta policy cannot
        # produce them).
        if action.device.type == "cpu" and not math.isfinite(float(action.sum())):
            raise ValueError("PointMazeEnv got a non-finite action (NaN or inf)")
        action = action.clamp(-ACTION_RANGE, ACTION_RANGE)
        self._pos, _ = self.maze._move(self._pos, action.to(torch.float32), self._repulsion)
        self._steps = self._steps + 1
        truncated = self._steps >= self.max_steps
        return TensorDict(
            observation=self._pos.clone(),  # in-place edits downstream must not reach the state
            reward=torch.zeros(self.num_envs, 1, device=self.device),
            done=truncated,
            terminated=torch.zeros_like(truncated),
            truncated=truncated.clone(),
            batch_size=self.batch_size,
            device=self.device,
        )

    # ------------------------------------------------------------------ helpers
    def _check_start_state(self, start: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Validate user-given start states: [N, 2], finite and inside the free cells (masked rows)."""
        if start.shape != (self.num_envs, 2):
            raise ValueError(f"start_state must have shape [{self.num_envs}, 2], got {tuple(start.shape)}")
        start = start.to(self.device, torch.float32)
        chosen = start[mask]
        if not bool(torch.isfinite(chosen).all()):
            raise ValueError("start_state contains non-finite values")
        outside = self.maze.cell_index(chosen) < 0
        if bool(outside.any()):
            raise ValueError(f"start_state {chosen[outside][0].tolist()} lies outside the free cells "
                             f"of maze {self.maze.name!r}")
        return start

    @property
    def positions(self) -> torch.Tensor:
        """The current agent positions [N, 2] (read-only view of the env state)."""
        return self._pos

    def __repr__(self) -> str:
        return (f"PointMazeEnv(maze={self.maze.name!r}, num_envs={self.num_envs}, "
                f"max_steps={self.max_steps}, device={self.device})")
