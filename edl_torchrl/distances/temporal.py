"""A learned temporal distance ``||phi(a) - phi(b)||``, phi trained on explored transitions (``--distance temporal``).

The general form of the whole-maze variant's wall-aware distance: it needs no graph, only transitions, so it
carries over to state spaces where no graph fits. Built from what the Explore stage has: its states, each
stepped by the simulator (``Maze.move``, the rule the env and the oracle's starts use) with uniform random
actions. phi is trained by :class:`~edl_torchrl.objectives.TemporalDistanceLoss` (pairs spread apart, each
transition's phi step at most its own length), then frozen.

What it sees is limited by what a smooth network can draw. Walls of zero thickness (the bottleneck maze's
start room) put explored states 0.04 apart on either side of a line that the way round makes several units
long; a network whose steps are at most their length everywhere near the wall cannot jump there, so phi keeps
the straight line across such walls. Where walls are blocked cells (the tree maze) it learns the way round
(``benchmarks/temporal_distance_quality.py`` scores both against the explored graph).

Goals are checked as the graph's are, through :attr:`TemporalDistance.nodes` (a farthest-point sample of
the explored states): a goal that no explored state reaches in one step is moved onto the nearest one within
``max_shift`` (:meth:`goals_on_explored`) or refused (:meth:`check_reachable`). phi cannot tell whether the
explored set connects a goal to the start; ``--distance graph`` can.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import torch
from torch import Tensor, nn
from tqdm.auto import tqdm

from edl_torchrl.distances.graph import (DisconnectedGoalError, anchor_nodes, check_provenance,
                                         farthest_point_sample, move_unseen_goals, read_distance, save_distance,
                                         states_fingerprint)
from edl_torchrl.envs.maze import Maze
from edl_torchrl.modules.representation import StateRepresentation
from edl_torchrl.objectives.temporal_distance import TemporalDistanceLoss
from edl_torchrl.utils.run import seeded

__all__ = ["TemporalDistance", "TemporalDistanceConfig", "explored_transitions"]


@dataclasses.dataclass(frozen=True)
class TemporalDistanceConfig:
    """How phi is trained (defaults: ``benchmarks/temporal_distance_quality.py``'s)."""

    dim: int = 16                 # width of phi
    hidden: tuple[int, ...] = (256, 256)
    updates: int = 16000          # Adam steps of phi and of the dual
    batch_size: int = 256         # transitions and pairs per step
    lr: float = 3e-3
    dual_init: float = 30.0       # METRA's
    slack: float = 1e-3           # METRA's
    transitions_per_state: int = 8
    input_scale: float = 0.1      # the mazes' coordinates span about +-10

    def __post_init__(self) -> None:
        for name in ("dim", "updates", "batch_size", "transitions_per_state"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.lr <= 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")


def explored_transitions(maze: Maze, states: Tensor, repeats: int,
                         generator: torch.Generator) -> tuple[Tensor, Tensor]:
    """``(s, s')``: ``repeats`` uniform random actions from each explored state ``[N, 2]``, stepped by the
    simulator; steps a wall stopped (``s' = s``) are dropped."""
    s = states.repeat(repeats, 1)
    action = (torch.rand(s.shape, generator=generator, device=generator.device).to(s) * 2 - 1) * 0.95
    s_next = maze.move(s, action, repulsion=0.0)
    moved = (s_next - s).norm(dim=-1) > 1e-3
    return s[moved], s_next[moved]


class TemporalDistance(nn.Module):
    """``||phi(a) - phi(b)||`` (see the module docstring); a :class:`~edl_torchrl.distances.StateDistance`.

    Build it with :meth:`fit`. Args: the trained ``phi``; ``nodes [M, 2]``, explored states used to check goals;
    ``maze``; ``goals [K, 2]`` for :meth:`to_goal`; ``fingerprint`` of the explored states; ``maze_name``.
    """

    def __init__(self, phi: StateRepresentation, nodes: Tensor, maze: Maze, goals: Tensor | None = None, *,
                 anchors: int = 8, step_limit: float = 0.95, fingerprint: str = "", maze_name: str | None = None):
        super().__init__()
        self.phi = phi.requires_grad_(False).eval()
        self.maze_name, self.fingerprint = maze.name if maze_name is None else maze_name, fingerprint
        self.anchors, self.step_limit = min(int(anchors), nodes.shape[0]), float(step_limit)
        self._mazes = {maze.device: maze}
        self.fit_summary: dict[str, float] = {}  # the last training step's spread, dual lambda, violation
        self.register_buffer("nodes", nodes.float().clone())
        goals = torch.zeros(0, 2) if goals is None else torch.as_tensor(goals)
        self.register_buffer("goals", goals.to(self.nodes.device, torch.float32).clone())

    @classmethod
    def fit(cls, states: Tensor, maze: Maze, goals: Tensor | None = None,
            config: TemporalDistanceConfig = TemporalDistanceConfig(), *, num_nodes: int = 1024, seed: int = 0,
            progress: bool = False) -> "TemporalDistance":
        """phi trained on the transitions of the explored ``states [N, 2]``, seeded by ``seed`` (its own
        generator; phi's initialisation under :func:`~edl_torchrl.utils.run.seeded`)."""
        states = torch.as_tensor(states).to(maze.device, torch.float32).reshape(-1, 2)
        if states.shape[0] < 2:
            raise ValueError(f"a temporal distance needs at least 2 explored states, got {states.shape[0]}")
        generator = torch.Generator(device=maze.device).manual_seed(int(seed))
        with seeded(int(seed), maze.device):
            phi = StateRepresentation(2, config.dim, config.hidden, input_scale=config.input_scale,
                                      device=maze.device)
        summary = train_phi(phi, states, explored_transitions(maze, states, config.transitions_per_state, generator),
                            config, generator, progress)
        nodes = states[farthest_point_sample(states, min(int(num_nodes), states.shape[0]), generator)]
        distance = cls(phi, nodes, maze, goals, fingerprint=states_fingerprint(states))
        distance.fit_summary = summary
        return distance

    def _maze(self, device: torch.device) -> Maze:
        if device not in self._mazes:
            self._mazes[device] = next(iter(self._mazes.values())).to(device)
        return self._mazes[device]

    # ------------------------------------------------------------------ queries
    @torch.no_grad()
    def pairwise(self, a: Tensor, b: Tensor) -> Tensor:
        """Distance between states ``a [*B, 2]`` and ``b [*B, 2]`` -> ``[*B]``."""
        return (self.phi(a.float()) - self.phi(b.float())).norm(dim=-1)

    @torch.no_grad()
    def to_goal(self, states: Tensor, goal_id: Tensor) -> Tensor:
        """Distance from states ``[*B, 2]`` to goals ``goal_id [*B]``."""
        if self.goals.shape[0] == 0:
            raise ValueError("this distance was built without goals: pass goals to fit() or use pairwise()")
        return (self.phi(states.float()) - self.phi(self.goals)[goal_id.long()]).norm(dim=-1)

    @torch.no_grad()
    def to_all_goals(self, states: Tensor) -> Tensor:
        """Distance from states ``[*B, 2]`` to every goal -> ``[*B, K]``."""
        return (self.phi(states.float()).unsqueeze(-2) - self.phi(self.goals)).norm(dim=-1)

    def with_goals(self, goals: Tensor) -> "TemporalDistance":
        """The same phi and provenance with another goal table."""
        moved = TemporalDistance(self.phi, self.nodes, self._maze(self.nodes.device), goals, anchors=self.anchors,
                                 step_limit=self.step_limit, fingerprint=self.fingerprint, maze_name=self.maze_name)
        moved.fit_summary = dict(self.fit_summary)
        return moved

    # ------------------------------------------------------------------ goals and checks
    def _unseen(self, points: Tensor) -> Tensor:
        """Which of ``points [K, 2]`` no node reaches in one unobstructed step ``[K]``."""
        _, cost = anchor_nodes(self._maze(points.device), self.nodes, points, self.anchors, self.step_limit, True)
        return ~torch.isfinite(cost).any(dim=-1)

    def goals_on_explored(self, states: Tensor, max_shift: float = 0.5) -> tuple[Tensor, list[dict]]:
        """Goals no explored state reaches in one step moved onto the nearest explored state within ``max_shift``,
        as ``ExploredGraphDistance.goals_on_explored`` does; returns the goals and one record per move."""
        if self.goals.shape[0] == 0:
            return self.goals.clone(), []
        return move_unseen_goals(self.goals, self._unseen(self.goals), states, max_shift)

    def check_reachable(self, starts: Tensor, goal_ids: list[int] | None = None) -> None:
        """Raise :class:`DisconnectedGoalError` naming every goal (id and position) that no explored state
        reaches in one step, or all of them when no explored state reaches the start states ``[S, 2]``."""
        goal_ids = list(range(self.goals.shape[0])) if goal_ids is None else list(goal_ids)
        if bool(self._unseen(starts.to(self.nodes).reshape(-1, 2)).all()):
            bad = goal_ids
        else:
            unseen = self._unseen(self.goals[goal_ids]) if goal_ids else torch.zeros(0, dtype=torch.bool)
            bad = [k for k, flag in zip(goal_ids, unseen.tolist()) if flag]
        if bad:
            names = [f"skill {k} at ({float(self.goals[k, 0]):.2f}, {float(self.goals[k, 1]):.2f})" for k in bad]
            raise DisconnectedGoalError(f"the explored states never reach {', '.join(names)}: explore more (more "
                                        "states, or a longer SMM run), or drop those goals")

    def check_built_for(self, maze: Maze, states: Tensor | None = None, goals: Tensor | None = None) -> None:
        """Refuse (ValueError) when this distance was built for another maze, explored set or goal table."""
        check_provenance(self, "temporal distance", maze, states, goals)

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | Path) -> Path:
        """``temporal_distance.pt`` (phi and buffers) and ``temporal_distance.json`` (what it was built for)."""
        return save_distance(self, path, "temporal_distance")

    def meta(self) -> dict:
        return {"maze": self.maze_name, "fingerprint": self.fingerprint, "nodes": int(self.nodes.shape[0]),
                "anchors": self.anchors, "step_limit": self.step_limit, "dim": self.phi.dim,
                "hidden": [layer.out_features for layer in self.phi.net if isinstance(layer, nn.Linear)][:-1],
                "input_scale": self.phi.input_scale, "fit": self.fit_summary}

    @classmethod
    def load(cls, path: str | Path, maze: Maze, states: Tensor | None = None,
             goals: Tensor | None = None) -> "TemporalDistance":
        """Load a saved distance, refusing one built for another maze (or, given them, other states or goals)."""
        meta, state = read_distance(path, "temporal_distance", maze.device)
        phi = StateRepresentation(2, meta["dim"], meta["hidden"], input_scale=meta["input_scale"], device=maze.device)
        distance = cls(phi, state["nodes"], maze, state["goals"], anchors=meta["anchors"],
                       step_limit=meta["step_limit"], fingerprint=meta["fingerprint"], maze_name=meta["maze"])
        distance.load_state_dict(state)
        distance.fit_summary = dict(meta.get("fit", {}))
        distance.check_built_for(maze, states, goals)
        return distance


def train_phi(phi: StateRepresentation, states: Tensor, transitions: tuple[Tensor, Tensor],
              config: TemporalDistanceConfig, generator: torch.Generator, progress: bool = False) -> dict:
    """``config.updates`` steps of :class:`TemporalDistanceLoss` on ``transitions`` and random pairs of
    ``states``; returns the last step's diagnostics (spread, dual lambda, constraint violation)."""
    loss_module = TemporalDistanceLoss(phi, dual_init=config.dual_init, slack=config.slack).to(states.device)
    phi_opt = torch.optim.Adam(phi.parameters(), lr=config.lr)
    dual_opt = torch.optim.Adam([loss_module.log_dual], lr=config.lr)
    s, s_next = transitions
    device = generator.device
    out = None
    for _ in tqdm(range(config.updates), desc="temporal distance", disable=not progress, dynamic_ncols=True):
        t = torch.randint(s.shape[0], (config.batch_size,), generator=generator, device=device).to(s.device)
        a, b = torch.randint(states.shape[0], (2, config.batch_size), generator=generator, device=device).to(s.device)
        out = loss_module(s[t], s_next[t], states[a], states[b])
        phi_opt.zero_grad(set_to_none=True)
        out["loss_phi"].backward()
        phi_opt.step()
        dual_opt.zero_grad(set_to_none=True)
        out["loss_dual"].backward()
        dual_opt.step()
    return {k: float(v.detach()) for k, v in out.items() if v.ndim == 0} if out is not None else {}
