"""Shortest-path distance through a graph over explored states, with single env steps as edges.

Built only from what the Explore stage has: its states and the simulator's step (``Maze.move``, the same rule
the env and the oracle's start sampler use). Nothing reads the maze's wall table, so the same construction
works for any explored set, oracle or SMM, and for any maze the simulator can step.

* Nodes: ``num_landmarks`` explored states chosen by farthest-point sampling (even cover of what was explored).
* Edges: pairs of nodes one action apart (``|dx|, |dy| < step_limit``) whose straight step is unobstructed in
  both directions (the simulator moves exactly onto the other node); weight = Euclidean length.
* All-pairs shortest paths (Floyd-Warshall, vectorised over node pairs; a one-off cost at build time).
* A query state joins the graph through its ``anchors`` nearest nodes that it reaches in one unobstructed
  step; two states one unobstructed step apart are at their Euclidean distance.

States that no node sees (outside what was explored) fall back to their nearest node, and pairs in parts of
the graph that do not connect get :attr:`ExploredGraphDistance.far`, a finite "farther than anything" value,
so rewards stay finite. :meth:`ExploredGraphDistance.check_reachable` refuses such goals before training.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch
from torch import Tensor, nn

from edl_torchrl.envs.maze import Maze

__all__ = ["DisconnectedGoalError", "ExploredGraphDistance", "anchor_nodes", "check_provenance",
           "farthest_point_sample", "move_unseen_goals", "states_fingerprint"]

#: An edge's straight step must land within this of the other node (float32 positions up to ~10).
STEP_TOLERANCE = 1e-4


class DisconnectedGoalError(ValueError):
    """A goal that the explored graph does not connect to the start states."""


def states_fingerprint(states: Tensor) -> str:
    """A content hash of a state set (what a distance was built from), for provenance checks."""
    data = states.detach().to("cpu", torch.float32).contiguous().numpy().tobytes()
    return hashlib.sha256(data).hexdigest()[:16]


def farthest_point_sample(points: Tensor, m: int, generator: torch.Generator | None = None) -> Tensor:
    """Indices ``[m]`` of ``m`` points of ``points [N, D]`` chosen greedily farthest from those already chosen
    (the first at random): an even cover of the set. A one-off build step, vectorised over the points."""
    n = points.shape[0]
    if not 0 < m <= n:
        raise ValueError(f"cannot choose {m} of {n} points")
    chosen = torch.empty(m, dtype=torch.long, device=points.device)
    current = int(torch.randint(n, (1,), generator=generator, device=generator.device if generator else "cpu"))
    nearest = torch.full((n,), float("inf"), device=points.device)
    for i in range(m):
        chosen[i] = current
        nearest = torch.minimum(nearest, (points - points[current]).norm(dim=-1))
        current = int(nearest.argmax())
    return chosen


def one_step_reach(maze: Maze, src: Tensor, dst: Tensor, step_limit: float) -> Tensor:
    """Whether one action moves ``src [*B, 2]`` exactly onto ``dst [*B, 2]`` (no wall in between) -> ``[*B]``."""
    delta = dst - src
    within = delta.abs().amax(dim=-1) < step_limit
    moved = maze.move(src, torch.where(within.unsqueeze(-1), delta, torch.zeros_like(delta)), repulsion=0.0)
    return within & ((moved - dst).norm(dim=-1) < STEP_TOLERANCE)


def anchor_nodes(maze: Maze, nodes: Tensor, states: Tensor, anchors: int, step_limit: float,
                 strict: bool = False) -> tuple[Tensor, Tensor]:
    """The ``anchors`` nearest of ``nodes [M, 2]`` to each state ``[N, 2]`` (indices ``[N, a]``) with the length
    of the one unobstructed step to each (``[N, a]``, inf where a wall is in the way). Unless ``strict``, a state
    that sees none of them keeps its nearest one at its straight-line length (outside what was explored)."""
    cost, index = torch.cdist(states, nodes).topk(anchors, dim=-1, largest=False)
    seen = one_step_reach(maze, states.unsqueeze(1).expand(-1, anchors, -1), nodes[index], step_limit)
    visible = torch.where(seen, cost, torch.full_like(cost, float("inf")))
    if not strict:
        visible[:, 0] = torch.where(~seen.any(dim=-1), cost[:, 0], visible[:, 0])
    return index, visible


def move_unseen_goals(goals: Tensor, unseen: Tensor, states: Tensor, max_shift: float) -> tuple[Tensor, list[dict]]:
    """``goals [K, 2]`` with each goal flagged in ``unseen [K]`` moved onto its nearest of the explored ``states``
    when that lies within ``max_shift``; one record (skill, from, to, shift) per move. Farther goals stay."""
    goals, moves = goals.clone(), []
    ids = unseen.nonzero().flatten().tolist()
    if not ids:
        return goals, moves
    states = states.reshape(-1, 2).to(goals)
    gap, nearest = torch.cdist(goals[ids], states).min(dim=-1)
    for k, shift, index in zip(ids, gap.tolist(), nearest.tolist()):
        if shift <= max_shift:
            moves.append({"skill": k, "from": goals[k].tolist(), "to": states[index].tolist(), "shift": shift})
            goals[k] = states[index]
    return goals, moves


def check_provenance(distance, what: str, maze: Maze, states: Tensor | None, goals: Tensor | None) -> None:
    """Refuse (ValueError) a ``distance`` (with ``maze_name``, ``fingerprint`` and ``goals``) built for another
    maze than ``maze``, from other explored ``states`` or for other ``goals`` (each checked when given)."""
    if maze.name != distance.maze_name:
        raise ValueError(f"this {what} was built for maze {distance.maze_name!r}, not {maze.name!r}")
    if states is not None and states_fingerprint(states.reshape(-1, 2)) != distance.fingerprint:
        raise ValueError(f"this {what} was built from another set of explored states "
                         f"(fingerprint {distance.fingerprint}, these states {states_fingerprint(states)})")
    if goals is not None and (goals.shape != distance.goals.shape
                              or not torch.allclose(goals.to(distance.goals), distance.goals)):
        raise ValueError(f"this {what} was built for other goals than these")


def save_distance(distance: nn.Module, path: str | Path, stem: str) -> Path:
    """``<stem>.pt`` (the module's state on the CPU) and ``<stem>.json`` (its ``meta()``: what it was built for)
    in ``path``."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    torch.save({k: v.cpu() for k, v in distance.state_dict().items()}, path / f"{stem}.pt")
    (path / f"{stem}.json").write_text(json.dumps(distance.meta(), indent=2))
    return path


def read_distance(path: str | Path, stem: str, device: torch.device) -> tuple[dict, dict]:
    """What :func:`save_distance` wrote: the ``meta()`` record and the state, loaded onto ``device``."""
    path = Path(path)
    meta = json.loads((path / f"{stem}.json").read_text())
    return meta, torch.load(path / f"{stem}.pt", map_location=device, weights_only=True)


def _edge_lengths(nodes: Tensor, maze: Maze, step_limit: float) -> Tensor:
    """``[M, M]`` edge weights: Euclidean length where both one-step moves succeed, inf elsewhere, 0 on the diagonal."""
    m = nodes.shape[0]
    delta = nodes.unsqueeze(0) - nodes.unsqueeze(1)  # [i, j] = n_j - n_i
    candidate = (delta.abs().amax(-1) < step_limit) & ~torch.eye(m, dtype=torch.bool, device=nodes.device)
    i, j = candidate.nonzero(as_tuple=True)
    ok = torch.zeros(m, m, dtype=torch.bool, device=nodes.device)
    ok[i, j] = one_step_reach(maze, nodes[i], nodes[j], step_limit)
    ok = ok & ok.T  # both directions
    weights = torch.where(ok, delta.norm(dim=-1), torch.full((m, m), float("inf"), device=nodes.device))
    return weights.fill_diagonal_(0.0)


def all_pairs_shortest_paths(weights: Tensor) -> Tensor:
    """Floyd-Warshall on a dense ``[M, M]`` weight matrix (inf = no edge); each relaxation is one tensor op."""
    dist = weights.clone()
    for k in range(dist.shape[0]):
        torch.minimum(dist, dist[:, k : k + 1] + dist[k : k + 1, :], out=dist)
    return dist


class ExploredGraphDistance(nn.Module):
    """Shortest-path distance through explored states (see the module docstring); a :class:`StateDistance`.

    Build it with :meth:`build`. Buffers follow ``.to()``; the simulator is moved with them on first use.

    Args:
        nodes: ``[M, 2]`` graph nodes (explored states).
        table: ``[M, M]`` shortest-path lengths between nodes (inf where they do not connect).
        maze: the maze whose step defines edges and anchors.
        goals: ``[K, 2]`` goals for :meth:`to_goal` (EDL: the layout's centroids), or None.
        anchors: nodes a query state may join the graph through.
        step_limit: the largest action per axis (the env's 0.95).
        fingerprint: content hash of the states the graph was built from (:func:`states_fingerprint`).
        maze_name: the maze it was built for (default ``maze.name``; a loaded graph keeps its own).
    """

    def __init__(self, nodes: Tensor, table: Tensor, maze: Maze, goals: Tensor | None = None, *, anchors: int = 8,
                 step_limit: float = 0.95, fingerprint: str = "", maze_name: str | None = None):
        super().__init__()
        if nodes.ndim != 2 or table.shape != (nodes.shape[0], nodes.shape[0]):
            raise ValueError(f"nodes [M, 2] and table [M, M] expected, got {tuple(nodes.shape)}, {tuple(table.shape)}")
        self.maze_name, self.fingerprint = maze.name if maze_name is None else maze_name, fingerprint
        self.anchors, self.step_limit = min(int(anchors), nodes.shape[0]), float(step_limit)
        self._mazes = {maze.device: maze}
        self.register_buffer("nodes", nodes.float().clone())
        self.register_buffer("table", table.float().clone())
        finite = self.table[torch.isfinite(self.table)]
        self.register_buffer("far", finite.max() + 1.0 if finite.numel() else torch.tensor(1.0))
        self.register_buffer("goals", torch.zeros(0, 2) if goals is None else torch.as_tensor(goals).float().clone())
        self.register_buffer("goal_table", self._goal_table(self.goals))

    # ------------------------------------------------------------------ construction
    @classmethod
    def build(cls, states: Tensor, maze: Maze, goals: Tensor | None = None, *, num_landmarks: int = 1024,
              anchors: int = 8, step_limit: float = 0.95, seed: int = 0) -> "ExploredGraphDistance":
        """The graph over ``num_landmarks`` of the explored ``states [N, 2]`` (all of them if fewer)."""
        states = torch.as_tensor(states).to(maze.device, torch.float32).reshape(-1, 2)
        if states.shape[0] < 2:
            raise ValueError(f"a graph distance needs at least 2 explored states, got {states.shape[0]}")
        generator = torch.Generator(device=maze.device).manual_seed(int(seed))
        nodes = states[farthest_point_sample(states, min(int(num_landmarks), states.shape[0]), generator)]
        table = all_pairs_shortest_paths(_edge_lengths(nodes, maze, step_limit))
        return cls(nodes, table, maze, goals, anchors=anchors, step_limit=step_limit,
                   fingerprint=states_fingerprint(states))

    def _maze(self, device: torch.device) -> Maze:
        if device not in self._mazes:
            self._mazes[device] = next(iter(self._mazes.values())).to(device)
        return self._mazes[device]

    def _goal_table(self, goals: Tensor) -> Tensor:
        if goals.shape[0] == 0:
            return torch.zeros(0, self.nodes.shape[0], device=self.nodes.device)
        index, cost = self.anchor(goals)
        return (cost.unsqueeze(-1) + self.table[index]).amin(dim=1)  # [K, M]

    # ------------------------------------------------------------------ queries
    def anchor(self, states: Tensor, strict: bool = False) -> tuple[Tensor, Tensor]:
        """The nodes ``[N, a]`` each state ``[N, 2]`` joins the graph through, with their step lengths ``[N, a]``
        (inf for nodes not one unobstructed step away). Unless ``strict``, a state that sees no node joins
        through its nearest one (outside what was explored)."""
        return anchor_nodes(self._maze(states.device), self.nodes, states, self.anchors, self.step_limit, strict)

    def pairwise(self, a: Tensor, b: Tensor, strict: bool = False) -> Tensor:
        """Distance between states ``a [*B, 2]`` and ``b [*B, 2]`` -> ``[*B]``."""
        shape = a.shape[:-1]
        a, b = a.reshape(-1, 2).float(), b.reshape(-1, 2).float()
        index_a, cost_a = self.anchor(a, strict)
        index_b, cost_b = self.anchor(b, strict)
        via = cost_a.unsqueeze(-1) + self.table[index_a.unsqueeze(-1), index_b.unsqueeze(1)] + cost_b.unsqueeze(1)
        direct = self._direct(a, b)
        return self._finite(torch.minimum(via.amin(dim=(1, 2)), direct), strict).reshape(shape)

    def to_goal(self, states: Tensor, goal_id: Tensor, strict: bool = False) -> Tensor:
        """Distance from states ``[*B, 2]`` to goals ``goal_id [*B]`` of the table built at construction."""
        if self.goals.shape[0] == 0:
            raise ValueError("this distance was built without goals: pass goals to build() or use pairwise()")
        shape = states.shape[:-1]
        states, goal_id = states.reshape(-1, 2).float(), goal_id.reshape(-1).long()
        index, cost = self.anchor(states, strict)
        via = (cost + self.goal_table[goal_id.unsqueeze(-1), index]).amin(dim=-1)
        direct = self._direct(states, self.goals[goal_id])
        return self._finite(torch.minimum(via, direct), strict).reshape(shape)

    def to_all_goals(self, states: Tensor) -> Tensor:
        """Distance from states ``[*B, 2]`` to every goal -> ``[*B, K]`` (each state joins the graph once)."""
        shape = states.shape[:-1]
        flat = states.reshape(-1, 2).float()
        index, cost = self.anchor(flat)
        via = (cost.unsqueeze(0) + self.goal_table[:, index]).amin(dim=-1)  # [K, N]
        k = self.goals.shape[0]
        direct = self._direct(flat.repeat(k, 1), self.goals.repeat_interleave(flat.shape[0], dim=0)).reshape(k, -1)
        return self._finite(torch.minimum(via, direct), False).T.reshape(*shape, k)

    def _direct(self, a: Tensor, b: Tensor) -> Tensor:
        seen = one_step_reach(self._maze(a.device), a, b, self.step_limit)
        return torch.where(seen, (a - b).norm(dim=-1), torch.full_like(a[:, 0], float("inf")))

    def _finite(self, d: Tensor, strict: bool) -> Tensor:
        return d if strict else torch.where(torch.isfinite(d), d, self.far)

    def with_goals(self, goals: Tensor) -> "ExploredGraphDistance":
        """The same graph (nodes, paths, provenance) with another goal table."""
        return ExploredGraphDistance(self.nodes, self.table, self._maze(self.nodes.device), goals,
                                     anchors=self.anchors, step_limit=self.step_limit,
                                     fingerprint=self.fingerprint, maze_name=self.maze_name)

    def goals_on_explored(self, states: Tensor, max_shift: float = 0.5) -> tuple[Tensor, list[dict]]:
        """The goal table with every goal that no node reaches in one unobstructed step (a VQ-VAE centroid
        decoded inside a wall, say) moved onto its nearest explored state of ``states [N, 2]``, when that
        state lies within ``max_shift``; farther goals stay, for :meth:`check_reachable` to refuse.
        Returns the goals ``[K, 2]`` and one record per move (skill, from, to, shift)."""
        if self.goals.shape[0] == 0:
            return self.goals.clone(), []
        _, cost = self.anchor(self.goals, strict=True)
        return move_unseen_goals(self.goals, ~torch.isfinite(cost).any(dim=-1), states, max_shift)

    # ------------------------------------------------------------------ checks
    def check_built_for(self, maze: Maze, states: Tensor | None = None, goals: Tensor | None = None) -> None:
        """Refuse (ValueError) when this distance was built for another maze, explored set or goal table."""
        check_provenance(self, "graph distance", maze, states, goals)

    def check_reachable(self, starts: Tensor, goal_ids: list[int] | None = None) -> None:
        """Raise :class:`DisconnectedGoalError` naming every goal (id and position) that the graph does not
        connect to any of the start states ``[S, 2]``, or that no explored state sees."""
        goal_ids = list(range(self.goals.shape[0])) if goal_ids is None else list(goal_ids)
        index_s, cost_s = self.anchor(starts.to(self.nodes).reshape(-1, 2), strict=True)
        if not goal_ids:
            return
        ids = torch.as_tensor(goal_ids, dtype=torch.long, device=self.nodes.device)
        index_g, cost_g = self.anchor(self.goals[ids], strict=True)  # [K, a]
        paths = self.table[index_s.reshape(-1)][:, index_g.reshape(-1)]  # [S * a, K * a]
        total = cost_s.reshape(-1, 1) + paths + cost_g.reshape(1, -1)
        reach = total.isfinite().reshape(-1, len(goal_ids), self.anchors).any(dim=2).any(dim=0)  # [K]
        if not bool(reach.all()):
            bad = [f"skill {k} at ({float(self.goals[k, 0]):.2f}, {float(self.goals[k, 1]):.2f})"
                   for k, ok in zip(goal_ids, reach.tolist()) if not ok]
            raise DisconnectedGoalError(
                f"the explored states do not connect {', '.join(bad)} to the start: explore more (more states, "
                "or a longer SMM run), or drop those goals")

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | Path) -> Path:
        """``graph_distance.pt`` (buffers) and ``graph_distance.json`` (what it was built for) in ``path``."""
        return save_distance(self, path, "graph_distance")

    def meta(self) -> dict:
        return {"maze": self.maze_name, "fingerprint": self.fingerprint, "nodes": int(self.nodes.shape[0]),
                "anchors": self.anchors, "step_limit": self.step_limit,
                "connected_share": float(torch.isfinite(self.table).float().mean())}

    @classmethod
    def load(cls, path: str | Path, maze: Maze, states: Tensor | None = None,
             goals: Tensor | None = None) -> "ExploredGraphDistance":
        """Load a saved distance, refusing one built for another maze (or, given them, other states or goals)."""
        meta, state = read_distance(path, "graph_distance", maze.device)
        distance = cls(state["nodes"], state["table"], maze, state["goals"], anchors=meta["anchors"],
                       step_limit=meta["step_limit"], fingerprint=meta["fingerprint"], maze_name=meta["maze"])
        distance.check_built_for(maze, states, goals)
        return distance
