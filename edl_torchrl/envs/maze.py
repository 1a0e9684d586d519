"""Point-maze geometry: the paper's layouts as data, and the exact, batched collision rule.

A maze is a set of unit cells centred on integer coordinates and a set of unit walls on the
half-integer grid (``docs/reference.md`` §2.2). Only the walls matter for the dynamics; the cells
define the free space (oracle prior, coverage) and the start/goal cells define resets.

``Maze.move`` implements §2.3 exactly and fully vectorised: walls are stored as a dense boolean
table indexed by (cell, side), so a step costs a handful of tensor ops per bounce, independent of
the number of walls.
"""
from __future__ import annotations

import copy
import math
import textwrap
from collections import deque
from collections.abc import Callable, Sequence

import torch

__all__ = ["Maze", "get_maze", "maze_names", "LAYOUTS"]

#: Sides of a cell, in the tie-break order of §2.3 (alphabetical: down < left < right < up).
DOWN, LEFT, RIGHT, UP = 0, 1, 2, 3
#: Bounce cap of the reference ``move`` (at this depth the contact point is returned, no repulsion).
MAX_DEPTH = 3
#: Default repulsion: U[0, MAX_REPULSION) pushes the agent back from a wall after a collision.
MAX_REPULSION = 0.01
#: Fraction used by the reference to find the cell the agent is in just before a crossing.
PRE_CROSSING = 0.999
#: Margin of the start-state rejection rule (§2.4).
START_MARGIN = 0.05
#: Options of ``Maze(corner_rule=...)``.
CORNER_RULES = ("reference", "exact")
#: Collision fraction of an axis that does not collide (fractions of real collisions are in [0, 1]).
_NEVER = 1e4

Cell = tuple[int, int]
# A unit wall: ("h", i, j) lies between cells (i, j) and (i, j + 1) (y = j + 0.5);
#              ("v", i, j) lies between cells (i, j) and (i + 1, j) (x = i + 0.5).
UnitWall = tuple[str, int, int]


class Maze:
    """A point maze: unit cells, unit walls, start and goal cells, and the §2.3 dynamics.

    Args:
        cells: integer cell centres ``[(x, y), ...]`` (list or tensor [C, 2]).
        walls: axis-aligned wall segments ``[((x0, y0), (x1, y1)), ...]`` whose end points lie on
            the half-integer grid; a segment of length k counts as k unit walls.
        start_cells: cells where episodes start (§2.4); defaults to the first cell.
        goal_cells: task-goal cells (only used by baselines' ``complete`` flag); defaults to the
            cell farthest (in moves) from the first start cell.
        name: a label.
        device: where the tensors live.
        start_room: optional (xmin, xmax, ymin, ymax) of the room the start cell lies in, for mazes
            whose start region is a room with a door (the bottleneck maze's 5 x 5 block); evaluation
            counts skills that leave it (:meth:`in_start_room`).
        corner_rule: how ``move`` finds the cell the agent is in just before crossing a boundary.
            ``"exact"`` (default): the crossing order decides (the other axis' cell has changed
            iff it crossed earlier; ties count as the y crossing first), so walls are never
            crossed; everywhere else identical to the reference. ``"reference"`` (the original
            code, §2.3, for bit-level comparisons): ``round(pos + 0.999 r delta)``; near a grid
            corner (when the two axes cross within ~0.1 % of the step of each other) this uses
            the wrong cell and the agent passes through a wall corner (about 1.7e-5 of random
            steps: in a 12.5M-step run some 200 steps would cross walls, e.g. leave the
            bottleneck's start room without using the door, or, in the square and tree mazes,
            enter a wall block and from there the outside). The original does this too, in
            float64: it is its rule, not a rounding effect, so the reference rule keeps it. The
            default departs from the code here because the paper's claims rest on walls being
            walls.

    Under both rules a collision's contact point is kept inside the cell it has reached (see
    ``_settle_other_axis``): without that, a float32 step aimed within ~1e-7 of a corner where
    two walls meet (about one step in 8M with random actions) could end outside the maze. The
    original has the same structure in float64, where it escapes only for a step aimed at a
    corner to within float64 rounding (~1e-16; never seen in practice); ``benchmarks/maze_physics.py``
    soaks every maze and rule and prints escapes per million steps.

    Raises:
        ValueError: walls off the half-integer grid or not axis-aligned, cells that are not
            integer or repeated, start/goal cells that are not cells, or cells that cannot be
            reached from the first start cell.
    """

    def __init__(
        self,
        cells: Sequence[Sequence[int]] | torch.Tensor,
        walls: Sequence[Sequence[Sequence[float]]],
        start_cells: Sequence[Sequence[int]] | torch.Tensor | None = None,
        goal_cells: Sequence[Sequence[int]] | torch.Tensor | None = None,
        name: str = "custom",
        device: torch.device | str = "cpu",
        corner_rule: str = "exact",
        start_room: Sequence[float] | None = None,
    ) -> None:
        if corner_rule not in CORNER_RULES:
            raise ValueError(f"corner_rule must be one of {CORNER_RULES}, got {corner_rule!r}")
        self.name, self.corner_rule = name, corner_rule
        cell_list = _as_cells(cells, "cells")
        if not cell_list:
            raise ValueError("a maze needs at least one cell")
        if len(set(cell_list)) != len(cell_list):
            raise ValueError("cells contain duplicates")
        cell_set = set(cell_list)
        start_list = _as_cells(start_cells, "start_cells") if start_cells is not None else [cell_list[0]]
        if not start_list:
            raise ValueError("start_cells is empty")
        for cell in start_list:
            if cell not in cell_set:
                raise ValueError(f"start cell {cell} is not one of the maze's cells")
        unit_walls = _split_walls(walls)
        distances = _reachable(start_list[0], cell_set, unit_walls)
        unreachable = sorted(cell_set - distances.keys())
        if unreachable:
            raise ValueError(
                f"cells {unreachable[:8]}{' ...' if len(unreachable) > 8 else ''} cannot be reached "
                f"from the start cell {start_list[0]}: the maze is disconnected"
            )
        if goal_cells is None:
            goal_list = [max(cell_list, key=lambda c: (distances[c], cell_list.index(c)))]
        else:
            goal_list = _as_cells(goal_cells, "goal_cells")
            for cell in goal_list:
                if cell not in cell_set:
                    raise ValueError(f"goal cell {cell} is not one of the maze's cells")

        self._cell_list, self._unit_walls = cell_list, unit_walls
        self.start_room = _check_room(start_room, start_list[0]) if start_room is not None else None
        self.is_closed = all(_side_wall(c, side) in unit_walls for c in cell_list for side in range(4)
                             if _neighbour(c, side) not in cell_set)
        self._build_tables(cell_list, start_list, goal_list, unit_walls, torch.device(device))

    # ------------------------------------------------------------------ construction helpers
    def _build_tables(self, cells, starts, goals, unit_walls, device) -> None:
        """Dense lookup tables: cell index per grid square and a wall flag per (grid square, side)."""
        touched = list(cells)
        for kind, i, j in unit_walls:
            touched += [(i, j), (i, j + 1)] if kind == "h" else [(i, j), (i + 1, j)]
        pad = 2  # far enough that clamped out-of-grid positions see no walls
        xs, ys = [c[0] for c in touched], [c[1] for c in touched]
        self._grid_x0, self._grid_y0 = min(xs) - pad, min(ys) - pad
        self._grid_w, self._grid_h = max(xs) - min(xs) + 2 * pad + 1, max(ys) - min(ys) + 2 * pad + 1
        cell_lookup = torch.full((self._grid_w * self._grid_h,), -1, dtype=torch.long)
        for index, cell in enumerate(cells):
            cell_lookup[self._grid_flat(cell)] = index
        wall_table = torch.zeros(self._grid_w * self._grid_h * 4, dtype=torch.bool)
        for gx in range(self._grid_w):
            for gy in range(self._grid_h):
                cell = (gx + self._grid_x0, gy + self._grid_y0)
                for side in range(4):
                    if _side_wall(cell, side) in unit_walls:
                        wall_table[self._grid_flat(cell) * 4 + side] = True
        # float tables for the hot path, indexed by (grid square, step in {-1, 0, 1}): the wall
        # crossed when leaving the square along x (left/none/right) or y (down/none/up).
        sides = wall_table.view(-1, 4).float()
        none = torch.zeros_like(sides[:, :1])
        wall_table_x = torch.cat((sides[:, LEFT:LEFT + 1], none, sides[:, RIGHT:RIGHT + 1]), 1).reshape(-1)
        wall_table_y = torch.cat((sides[:, DOWN:DOWN + 1], none, sides[:, UP:UP + 1]), 1).reshape(-1)
        self._cell_lookup, self._wall_table = cell_lookup.to(device), wall_table.to(device)
        self._wall_table_xy = torch.cat((wall_table_x, wall_table_y)).to(device)
        # per-axis constants of the [2, N] hot path (row 0 = x, row 1 = y), as [2, 1] columns
        column = lambda a, b: torch.tensor([[float(a)], [float(b)]], device=device)  # noqa: E731
        x0, y0, w, h = self._grid_x0, self._grid_y0, self._grid_w, self._grid_h
        self._grid_origin, self._grid_origin_flipped = column(x0, y0), column(y0, x0)
        self._grid_max, self._grid_max_flipped = column(w - 1, h - 1), column(h - 1, w - 1)
        # flat index: x crossing -> table_x[(gx * h + gy) * 3 + step + 1]; y -> table_y[...] (offset)
        self._index_weight_own, self._index_weight_other = column(3 * h, 3), column(3, 3 * h)
        self._table_offset = column(1, 1 + wall_table_x.numel())
        largest = max(abs(x0), abs(x0 + w), abs(y0), abs(y0 + h)) + 1.0
        self._min_repulsion = largest * 2.0**-22  # >= 2 float32 ulps of any wall coordinate
        self.cells = torch.tensor(cells, dtype=torch.float32, device=device)
        self.start_cells = torch.tensor(starts, dtype=torch.float32, device=device)
        self.goal_cells = torch.tensor(goals, dtype=torch.float32, device=device)
        segments = []
        for kind, i, j in sorted(unit_walls):
            if kind == "h":
                segments.append(((i - 0.5, j + 0.5), (i + 0.5, j + 0.5)))
            else:
                segments.append(((i + 0.5, j - 0.5), (i + 0.5, j + 0.5)))
        #: Unit walls as segments [W, 2 (end points), 2 (x, y)].
        self.walls = torch.tensor(segments, dtype=torch.float32, device=device).reshape(-1, 2, 2)
        cx, cy = [c[0] for c in cells], [c[1] for c in cells]
        #: (xmin, xmax, ymin, ymax) of the free space.
        self.bounds = (min(cx) - 0.5, max(cx) + 0.5, min(cy) - 0.5, max(cy) + 0.5)

    def _grid_flat(self, cell: Cell) -> int:
        return (cell[0] - self._grid_x0) * self._grid_h + (cell[1] - self._grid_y0)

    @classmethod
    def from_ascii(
        cls,
        text: str,
        start_xy: tuple[int, int] = (0, 0),
        name: str = "custom",
        device: torch.device | str = "cpu",
        corner_rule: str = "exact",
        start_room: Sequence[float] | None = None,
    ) -> Maze:
        """Build a maze from an ASCII map in the style of ``docs/reference.md`` §2.5.

        Wall lines (``+---+   +``) alternate with cell lines (``| S   . |###``), top row = largest y;
        each cell is 4 characters wide. In a cell line the centre character is ``.`` (free cell),
        ``S`` (start cell), ``G`` (goal cell) or ``#``/space (no cell); ``|`` marks a vertical wall.
        In a wall line ``---`` marks a horizontal wall. The first ``S`` (reading order) gets the
        integer coordinates ``start_xy``. Without ``G``, the goal defaults as in :class:`Maze`.
        """
        lines = [line.rstrip() for line in textwrap.dedent(text).strip("\n").splitlines()]
        lines = [line for line in lines if line.strip()]
        if len(lines) < 3 or len(lines) % 2 == 0:
            raise ValueError("an ASCII maze alternates wall lines and cell lines, starting and "
                             f"ending with a wall line (got {len(lines)} non-empty lines)")
        width = max(len(line) for line in lines)
        lines = [line.ljust(width) for line in lines]
        num_cols = (width - 1) // 4 + 1
        cells, starts, goals, walls = [], [], [], []
        for row, line in enumerate(lines):
            allowed = set("+- ") if row % 2 == 0 else set("| .SG#")
            bad = set(line) - allowed
            if bad:
                raise ValueError(f"line {row + 1} of the ASCII maze has unexpected characters "
                                 f"{sorted(bad)}; allowed here: {sorted(allowed)}")
            for col in range(num_cols):
                if row % 2 == 0:
                    if col * 4 + 2 < width and line[col * 4 + 2] == "-":
                        walls.append(("h", col, row // 2))  # above cell row row//2 (grid units)
                else:
                    if line[col * 4] == "|":
                        walls.append(("v", col, row // 2))  # left of column col
                    centre = line[col * 4 + 2] if col * 4 + 2 < width else " "
                    if centre in ".SG":
                        cells.append((col, row // 2))
                        if centre == "S":
                            starts.append((col, row // 2))
                        if centre == "G":
                            goals.append((col, row // 2))
        if not starts:
            raise ValueError("the ASCII maze has no start cell 'S'")
        # ASCII (col, row) -> maze coordinates: x = col + ox, y = oy - row, first S at start_xy.
        ox, oy = start_xy[0] - starts[0][0], start_xy[1] + starts[0][1]
        to_xy = lambda c: (c[0] + ox, oy - c[1])  # noqa: E731
        segments = []
        for kind, col, row in walls:
            x, y = col + ox, oy - row
            if kind == "h":  # on top of cell row `row` -> y + 0.5
                segments.append(((x - 0.5, y + 0.5), (x + 0.5, y + 0.5)))
            else:  # left side of column `col`, in cell row `row`
                segments.append(((x - 0.5, y - 0.5), (x - 0.5, y + 0.5)))
        return cls(
            cells=[to_xy(c) for c in cells],
            walls=segments,
            start_cells=[to_xy(c) for c in starts],
            goal_cells=[to_xy(c) for c in goals] if goals else None,
            name=name,
            device=device,
            corner_rule=corner_rule,
            start_room=start_room,
        )

    # ------------------------------------------------------------------ properties
    @property
    def device(self) -> torch.device:
        return self.cells.device

    @property
    def num_cells(self) -> int:
        return self.cells.shape[0]

    @property
    def num_unit_walls(self) -> int:
        return len(self._unit_walls)

    def to(self, device: torch.device | str) -> Maze:
        """This maze with its tensors on ``device`` (``self`` when already there)."""
        device = torch.device(device)
        if device == self.device:
            return self
        other = copy.copy(self)
        for attr in ("cells", "start_cells", "goal_cells", "walls", "_cell_lookup", "_wall_table", "_wall_table_xy",
                     "_grid_origin", "_grid_origin_flipped", "_grid_max", "_grid_max_flipped",
                     "_index_weight_own", "_index_weight_other", "_table_offset"):
            setattr(other, attr, getattr(self, attr).to(device))
        return other

    def __repr__(self) -> str:
        return (f"Maze(name={self.name!r}, num_cells={self.num_cells}, num_unit_walls={self.num_unit_walls}, "
                f"bounds={self.bounds}, device={self.device})")

    # ------------------------------------------------------------------ dynamics
    def move(
        self,
        pos: torch.Tensor,
        delta: torch.Tensor,
        generator: torch.Generator | None = None,
        repulsion: float | None = None,
    ) -> torch.Tensor:
        """Apply displacements with the exact collision rule of §2.3 (batched).

        Args:
            pos: positions [..., 2].
            delta: displacements [..., 2], each component strictly inside (-1, 1) (actions are at
                most 0.95), so that each axis crosses at most one cell boundary.
            generator: draws the repulsion U[0, 0.01) after each collision (global RNG if None).
            repulsion: a fixed repulsion instead of the random one (the §2.3 test vectors use 0.005).
                Repulsions are floored at ~2 float32 ulps of the largest wall coordinate (~3e-6
                for the paper's mazes) so that a float32 agent never rests exactly on a wall.

        Returns:
            the new positions [..., 2], float64 if either input is float64, else float32. Every
            returned position lies in the free cells when ``pos`` does (with the ``"reference"``
            corner rule, except where that rule cuts a wall corner, as the original does).
        """
        if pos.shape[-1:] != (2,) or delta.shape != pos.shape:
            raise ValueError(f"move expects pos and delta of the same shape [..., 2], got "
                             f"{tuple(pos.shape)} and {tuple(delta.shape)}")
        if pos.numel():
            if not math.isfinite(float(pos.sum()) + float(delta.sum())) and not (
                    torch.isfinite(pos).all() and torch.isfinite(delta).all()):
                raise ValueError("move got non-finite positions or displacements")
            low, high = torch.aminmax(delta)
            if not (float(high) < 1.0 and float(low) > -1.0):
                raise ValueError("move needs |delta| < 1 per axis (actions are bounded by 0.95)")
        shape = pos.shape
        dtype = torch.float64 if torch.float64 in (pos.dtype, delta.dtype) else torch.float32
        pos = pos.reshape(-1, 2).to(device=self.device, dtype=dtype)
        delta = delta.reshape(-1, 2).to(device=self.device, dtype=dtype)
        new_pos, _ = self._move(pos, delta, self._repulsion(generator, repulsion))
        return new_pos.reshape(shape)

    def _repulsion(self, generator: torch.Generator | None, repulsion: float | None):
        """A function n -> [2, n] (or a float): the repulsions of n rows' x and y collisions."""
        # Float32 guard: the reference works in float64; in float32 a repulsion below about an
        # ulp of the wall coordinate (probability ~1e-4 per collision) would leave the agent
        # exactly on the wall, where banker's rounding can place it in the cell behind the wall.
        # So repulsions are at least `_min_repulsion` (~2 ulps of the largest wall coordinate).
        if repulsion is not None:
            value = max(float(repulsion), self._min_repulsion)
            return lambda n: value

        def draw(n: int):
            rho = torch.rand((2, n), generator=generator, device=self.device).mul_(MAX_REPULSION)
            return rho.clamp_min_(self._min_repulsion)

        return draw

    @staticmethod
    def _no_repulsion(n: int):
        return 0.0

    def _move(self, pos: torch.Tensor, delta: torch.Tensor, rho_fn) -> tuple[torch.Tensor, torch.Tensor]:
        """§2.3 on [N, 2] float32 tensors, no input checks.

        Returns (new_pos [N, 2], blocked [N]: 1.0 where the step hit a wall, else 0.0)."""
        # axis-major [2, N] layout: both axes in one op, per-axis constants broadcast as [2, 1]
        # (column copies are cheap; a [N, 2] transpose or [N, 2]-by-[2] broadcasting is not)
        axes_pos = torch.stack((pos[:, 0], pos[:, 1]))
        axes_delta = torch.stack((delta[:, 0], delta[:, 1]))
        axes_out, blocked = self._move_axes(axes_pos, axes_delta, rho_fn)
        out = torch.empty_like(pos)
        out[:, 0] = axes_out[0]
        out[:, 1] = axes_out[1]
        return out, blocked

    def _move_axes(self, pos: torch.Tensor, delta: torch.Tensor, rho_fn) -> tuple[torch.Tensor, torch.Tensor]:
        """The collision rule on axis-major [2, N] tensors (row 0 = x, row 1 = y): the hot path.

        Each loop iteration is one recursion level of the reference, for all rows at once, in
        float arithmetic only (0/1 float flags instead of boolean masks, which are several
        times slower on CPU): rows without a collision finish (``pos + delta``, leftover 0); a
        colliding row moves to the contact point, is pushed back along the collision axis and
        keeps only the other axis' leftover. Every collision zeroes one leftover axis for good,
        so a row collides at most twice and at most once per axis (hence one repulsion draw per
        axis and call, and at most two levels); the depth cap (exact contact at depth 3) is
        kept for fidelity but never reached. Returns (new positions [2, N], collided-at-all
        as a 0/1 float [N]).
        """
        rho = None
        blocked = None
        moving_axes = 2  # upper bound on the number of non-zero leftover axes of any row
        for depth in range(MAX_DEPTH + 1):
            if moving_axes == 0:
                break
            moving_axes -= 1
            hit, frac, step, bound, cell, first_flags = self._detect(pos, delta, order=depth == 0)
            collided = torch.maximum(hit[0], hit[1])
            if blocked is None:
                blocked = collided
            # rows without a collision are unchanged by a further level, so the early exit is only an
            # optimisation: taken on the CPU, skipped elsewhere (it would cost a host sync per level)
            if pos.device.type == "cpu" and not float(collided.sum()):
                break
            # fraction of the step at which each axis collides (>= _NEVER - 1 where it does not)
            when = torch.add(frac, 1.0 - hit, alpha=_NEVER)  # exact where hit (adds 0)
            # first collision wins; ties: down < left/right < up, i.e. y first iff step_y < 0
            y_first = torch.sign(when[0] - when[1]).mul_(2.0).sub_(step[1]).clamp_(0.0, 1.0)
            on_axis = hit * torch.stack((1.0 - y_first, y_first))  # one-hot collision axis (or 0)
            first = torch.minimum(when[0], when[1])
            scale = (first - 1.0).mul_(collided).add_(1.0)  # first, or 1 where nothing collides
            contact = torch.addcmul(pos, scale, delta)
            if depth < MAX_DEPTH:
                if rho is None:
                    rho = rho_fn(pos.shape[1])
                # collision axis: the wall's coordinate (= the contact point) pushed back by rho;
                # other axis: the contact point, kept on the side of its own boundary that the
                # crossing order decided. Blend by the 0/1 axis flags.
                pos = torch.addcmul(contact, on_axis, (bound - step * rho).sub_(contact))
                if depth == 0:  # later levels move along one axis only: nothing to settle
                    pos = self._settle_other_axis(pos, on_axis, cell, step, first_flags, hit)
                delta = on_axis.flip(0).mul_(delta).mul_(1.0 - first)  # slide along the wall
            else:
                pos, delta = contact, torch.zeros_like(delta)
        return pos + delta, blocked

    def _settle_other_axis(self, pos, on_axis, cell, step, first_flags, hit) -> torch.Tensor:
        """Keep the contact point's non-colliding coordinate inside the cell it has reached.

        After a collision on one axis, the other axis has passed its boundary iff it reached it
        first and no wall stands there (``first_flags``, ``hit``). In exact arithmetic the contact point
        lies inside that cell; in floating point, when both crossings happen at almost the same
        fraction of the step (next to a corner where two walls meet), it can land on the
        boundary or just past it, and rounding half to even then places the agent in the cell
        behind a wall (outside the maze, say), from which no later crossing is detected. So
        that coordinate is clamped into the cell, at least ``_min_repulsion`` (~2 float32 ulps)
        from its sides: a change of at most that much, and only next to a boundary.
        """
        reached = torch.addcmul(cell, step, first_flags.mul_(1.0 - hit))
        half = 0.5 - self._min_repulsion
        inside = torch.clamp(pos, reached - half, reached + half)
        return torch.addcmul(pos, on_axis.flip(0), inside.sub_(pos))

    def _detect(self, pos: torch.Tensor, delta: torch.Tensor, order: bool = True):
        """Per-axis boundary crossings of ``pos -> pos + delta`` ([2, N]) and the walls blocking them.

        Returns (hit, frac, step, bound, cell, first_flags), each [2, N]: hit = 1.0 where the crossed
        boundary is a wall of the cell the agent is in just before crossing; frac = the fraction
        of the step at which the boundary is reached (meaningful where a boundary is crossed);
        step = round(pos + delta) - round(pos) in {-1, 0, 1} (= sign(delta) where crossing);
        bound = round(pos) + step / 2, the boundary crossed; cell = round(pos); first_flags = 1.0
        where this axis reaches its boundary before the other axis reaches its own (ties: y
        first; None when ``order`` is False and the rule is "reference").
        """
        cell = torch.round(pos)  # half to even, like np.round
        step = torch.round(pos + delta).sub_(cell)
        bound = torch.add(cell, step, alpha=0.5)
        # r = (boundary - pos) / delta; where nothing is crossed the denominator is delta + 2 so
        # that |r| <= 0.5 stays small and finite there (the wall tables' step-0 entries mask it)
        frac = (bound - pos).div_(torch.addcmul(delta, step, step, value=-2.0).add_(2.0))  # step² = |step|
        first_flags = None
        if order or self.corner_rule == "exact":  # x strictly first; y first on ties
            first_flags = torch.stack((frac[0] < frac[1], frac[1] <= frac[0])).to(pos.dtype)
        # cell just before each crossing, in the *other* axis' coordinate (row 0: the y of the
        # cell before the x crossing; row 1: the x before the y crossing). On the crossing axis
        # it is always the current cell.
        if self.corner_rule == "reference":  # round(pos + 0.999 r delta)
            before = torch.round(torch.addcmul(pos.flip(0), frac, delta.flip(0), value=PRE_CROSSING))
        else:  # "exact": the other axis' cell has changed iff it crossed first
            before = torch.addcmul(cell, step, first_flags).flip(0)
        own = torch.minimum((cell - self._grid_origin).clamp_(min=0.0), self._grid_max)
        other = torch.minimum((before - self._grid_origin_flipped).clamp_(min=0.0), self._grid_max_flipped)
        index = torch.addcmul(step + self._table_offset, own, self._index_weight_own)
        index = torch.addcmul(index, other, self._index_weight_other).long()
        hit = self._wall_table_xy.index_select(0, index.view(-1)).view_as(pos).to(pos.dtype)
        return hit, frac, step, bound, cell, first_flags

    # ------------------------------------------------------------------ sampling
    def sample_uniform(
        self,
        n: int,
        generator: torch.Generator | None = None,
        predicate: Callable[[torch.Tensor], torch.Tensor] | None = None,
        max_rounds: int = 1000,
    ) -> torch.Tensor:
        """The oracle prior p(s): a uniform cell plus a U([-0.5, 0.5]^2) offset (§2.4), [n, 2].

        ``predicate`` ([M, 2] -> [M] bool) defines a user prior by rejection sampling, as the
        reference's ``sample_dataset(condition_fn=...)``.
        """
        def draw(m: int) -> torch.Tensor:
            index = torch.randint(self.num_cells, (m,), generator=generator, device=self.device)
            offset = torch.rand((m, 2), generator=generator, device=self.device) - 0.5
            return self.cells[index] + offset

        if predicate is None:
            return draw(_check_count(n))

        def accept(s: torch.Tensor) -> torch.Tensor:
            keep = torch.as_tensor(predicate(s), device=self.device)
            if keep.shape != s.shape[:1] or keep.dtype != torch.bool:
                raise TypeError(f"predicate must map [M, 2] states to a [M] bool tensor, got "
                                f"{keep.dtype} of shape {tuple(keep.shape)}")
            return keep

        return _rejection_sample(_check_count(n), draw, accept, max_rounds, "predicate")

    def sample_start(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """Start states (§2.4), [n, 2]: a uniform start cell plus an offset u ~ U([-0.5, 0.5]^2),
        kept only if ``move(s, 0.05 * sign(u))`` is unobstructed (a 0.05 margin from walls)."""
        offsets = {}

        def draw(m: int) -> torch.Tensor:
            index = torch.randint(self.start_cells.shape[0], (m,), generator=generator, device=self.device)
            offsets["last"] = torch.rand((m, 2), generator=generator, device=self.device) - 0.5
            return self.start_cells[index] + offsets["last"]

        def accept(s: torch.Tensor) -> torch.Tensor:
            _, blocked = self._move(s, START_MARGIN * torch.sign(offsets["last"]), self._no_repulsion)
            return blocked == 0

        return _rejection_sample(_check_count(n), draw, accept, 1000, "start rule")

    def start_sampler(self, oracle_fraction: float = 0.0) -> Callable[[int, torch.Generator], torch.Tensor]:
        """A start-state sampler ``(n, generator) -> [n, 2]``: the start rule (:meth:`sample_start`), or with
        probability ``oracle_fraction`` an oracle state (:meth:`sample_uniform`); e.g. a reverse curriculum
        for Sibling Rivalry's training pairs (``SiblingRivalry(start_sampler=...)``)."""
        if not 0.0 <= oracle_fraction <= 1.0:
            raise ValueError(f"oracle_fraction must be in [0, 1], got {oracle_fraction}")

        def sample(n: int, generator: torch.Generator) -> torch.Tensor:
            start_cell = self.sample_start(n, generator=generator)
            oracle = self.sample_uniform(n, generator=generator)
            use_oracle = torch.rand(n, 1, generator=generator, device=start_cell.device) < oracle_fraction
            return torch.where(use_oracle, oracle, start_cell)
        return sample

    def cell_index(self, pos: torch.Tensor) -> torch.Tensor:
        """Index into ``cells`` of the cell containing each position [..., 2] -> [...] long
        (-1 outside the free cells). Points on a cell boundary round half to even, like ``move``."""
        if pos.shape[-1:] != (2,):
            raise ValueError(f"cell_index expects positions [..., 2], got {tuple(pos.shape)}")
        dtype = pos.dtype if pos.dtype in (torch.float32, torch.float64) else torch.float32
        cell = torch.round(pos.to(self.device, dtype))  # float64 stays float64: 9.4999997 is cell 9
        gx, gy = cell[..., 0] - self._grid_x0, cell[..., 1] - self._grid_y0
        inside = (gx >= 0) & (gx < self._grid_w) & (gy >= 0) & (gy < self._grid_h)
        flat = (gx.clamp(0, self._grid_w - 1) * self._grid_h + gy.clamp(0, self._grid_h - 1)).long()
        return torch.where(inside, self._cell_lookup[flat], -1)

    def in_start_room(self, states: torch.Tensor) -> torch.Tensor:
        """Whether states [..., 2] lie inside ``start_room`` -> [...] bool (raises if the maze has none)."""
        if self.start_room is None:
            raise ValueError(f"maze {self.name!r} has no start room (Maze(start_room=...))")
        xmin, xmax, ymin, ymax = self.start_room
        x, y = states[..., 0], states[..., 1]
        return (x > xmin) & (x < xmax) & (y > ymin) & (y < ymax)

    def wall_between(self, cell_a: torch.Tensor, side: torch.Tensor) -> torch.Tensor:
        """Whether cells [..., 2] (integer-valued) have a wall on ``side`` [...] (0 down, 1 left,
        2 right, 3 up). Vectorised wall lookup, e.g. for tests and analysis."""
        gx = (cell_a[..., 0] - self._grid_x0).clamp(0, self._grid_w - 1)
        gy = (cell_a[..., 1] - self._grid_y0).clamp(0, self._grid_h - 1)
        return self._wall_table[(gx * self._grid_h + gy).long() * 4 + side]

    # ------------------------------------------------------------------ plotting
    def plot(self, ax=None, wall_color: str = "black", cell_color: str | None = "#f2f2f2", linewidth: float = 2.0):
        """Draw the free cells and walls on a matplotlib axis (a new figure if None); returns it."""
        import matplotlib.pyplot as plt
        from matplotlib.collections import LineCollection
        from matplotlib.patches import Rectangle

        if ax is None:
            _, ax = plt.subplots(figsize=(4, 4))
        if cell_color is not None:
            for x, y in self._cell_list:
                ax.add_patch(Rectangle((x - 0.5, y - 0.5), 1, 1, facecolor=cell_color, edgecolor="none", zorder=0))
        ax.add_collection(LineCollection(self.walls.cpu().numpy(), colors=wall_color, linewidths=linewidth, zorder=2))
        xmin, xmax, ymin, ymax = self.bounds
        ax.set_xlim(xmin - 0.1, xmax + 0.1)
        ax.set_ylim(ymin - 0.1, ymax + 0.1)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        return ax


# ---------------------------------------------------------------------- helpers
def _check_room(room, start_cell) -> tuple[float, float, float, float]:
    try:
        xmin, xmax, ymin, ymax = (float(v) for v in room)
    except (TypeError, ValueError):
        raise ValueError(f"start_room must be (xmin, xmax, ymin, ymax), got {room!r}") from None
    if not (xmin < start_cell[0] < xmax and ymin < start_cell[1] < ymax):
        raise ValueError(f"start_room {room!r} must contain the start cell {start_cell}")
    return xmin, xmax, ymin, ymax


def _check_count(n: int) -> int:
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise ValueError(f"the number of samples must be a non-negative int, got {n!r}")
    return n


def _rejection_sample(n, draw, accept, max_rounds, what) -> torch.Tensor:
    chunks, have = [], 0
    for _ in range(max_rounds):
        if have >= n:
            break
        batch = draw(max(2 * (n - have), 16))
        batch = batch[accept(batch)]
        chunks.append(batch)
        have += batch.shape[0]
    else:
        if have < n:
            raise RuntimeError(f"rejection sampling with the {what} accepted only {have} of {n} "
                               f"samples in {max_rounds} rounds")
    return torch.cat(chunks)[:n] if chunks else draw(0)


def _as_cells(cells, what: str) -> list[Cell]:
    if isinstance(cells, torch.Tensor):
        cells = cells.tolist()
    out = []
    for cell in cells:
        if len(cell) != 2:
            raise ValueError(f"{what} must be (x, y) pairs, got {cell!r}")
        x, y = float(cell[0]), float(cell[1])
        if x != round(x) or y != round(y):
            raise ValueError(f"{what} must have integer coordinates (cell centres), got {tuple(cell)!r}")
        out.append((int(round(x)), int(round(y))))
    return out


def _half_integer(value: float, segment) -> int:
    """floor(value) for a coordinate on the half-integer grid (value = k + 0.5 -> k)."""
    doubled = 2.0 * float(value)
    if abs(doubled - round(doubled)) > 1e-9 or int(round(doubled)) % 2 == 0:
        raise ValueError(f"wall {segment!r} is off the half-integer grid: every end-point coordinate "
                         "must be k + 0.5 for an integer k")
    return (int(round(doubled)) - 1) // 2


def _split_walls(walls) -> set[UnitWall]:
    """Axis-aligned segments on the half-integer grid -> set of unit walls."""
    unit = set()
    for segment in walls:
        try:
            (x0, y0), (x1, y1) = segment
        except (TypeError, ValueError):
            raise ValueError(f"a wall is a pair of end points ((x0, y0), (x1, y1)), got {segment!r}") from None
        i0, j0, i1, j1 = (_half_integer(v, segment) for v in (x0, y0, x1, y1))
        if j0 == j1 and i0 != i1:  # horizontal at y = j0 + 0.5, spanning cells i0+1 .. i1
            unit.update(("h", i, j0) for i in range(min(i0, i1) + 1, max(i0, i1) + 1))
        elif i0 == i1 and j0 != j1:  # vertical at x = i0 + 0.5
            unit.update(("v", i0, j) for j in range(min(j0, j1) + 1, max(j0, j1) + 1))
        else:
            raise ValueError(f"wall {segment!r} must be axis-aligned with non-zero length")
    return unit


def _neighbour(cell: Cell, side: int) -> Cell:
    x, y = cell
    return {DOWN: (x, y - 1), LEFT: (x - 1, y), RIGHT: (x + 1, y), UP: (x, y + 1)}[side]


def _side_wall(cell: Cell, side: int) -> UnitWall:
    x, y = cell
    return {DOWN: ("h", x, y - 1), LEFT: ("v", x - 1, y), RIGHT: ("v", x, y), UP: ("h", x, y)}[side]


def _reachable(start: Cell, cells: set[Cell], unit_walls: set[UnitWall]) -> dict[Cell, int]:
    """Breadth-first distances (in cell moves) from ``start`` through wall-free sides."""
    distance, queue = {start: 0}, deque([start])
    while queue:
        cell = queue.popleft()
        for side in range(4):
            nxt = _neighbour(cell, side)
            if nxt in cells and nxt not in distance and _side_wall(cell, side) not in unit_walls:
                distance[nxt] = distance[cell] + 1
                queue.append(nxt)
    return distance


# ---------------------------------------------------------------------- the paper's layouts (§2.5)
_SQUARE = """
+---+   +---+   +---+
| S |###| . |###| G |
+   +   +   +   +   +
| . |###| . |###| G |
+   +---+   +   +   +
| .   .   . |###| . |
+   +---+---+   +   +
| . |### ### ###| . |
+   +---+---+---+   +
| .   .   .   .   . |
+---+---+---+---+---+
"""

_BOTTLENECK = """
+---+---+---+---+---+---+---+---+---+---+
| .   .   .   .   .   .   . | .   .   G |
+   +   +   +   +   +   +   +   +   +   +
| .   .   .   .   .   .   . | .   .   . |
+   +   +   +   +   +   +   +   +   +   +
| .   .   .   .   .   .   . | .   .   . |
+   +   +   +   +   +   +   +   +   +   +
| .   .   .   .   .   .   . | .   .   . |
+   +   +   +   +   +   +   +   +   +   +
| .   .   .   .   .   .   . | .   .   . |
+---+---+---+---+---+   +   +   +   +   +
| .   .   .   .   . | .   . | .   .   . |
+   +   +   +   +   +   +   +   +   +   +
| .   .   .   .   . | .   .   .   .   . |
+   +   +   +   +   +   +   +   +   +   +
| .   .   .   .   . | .   .   .   .   . |
+   +   +   +   +   +---+---+   +---+---+
| .   .   .   .   .   .   .   . | .   . |
+   +   +   +   +   +   +   +---+   +   +
| S   .   .   .   . | .   .   .   .   . |
+---+---+---+---+---+---+---+---+---+---+
"""

_CORRIDOR = """
+---+---+---+---+---+---+---+---+---+---+---+
| .   .   .   .   .   S   .   .   .   .   G |
+---+---+---+---+---+---+---+---+---+---+---+
"""

_CORRIDOR_LEFT = """
+---+---+---+---+---+---+---+---+---+---+---+
| S   .   .   .   .   .   .   .   .   .   G |
+---+---+---+---+---+---+---+---+---+---+---+
"""

_TREE = """
+   +   +   +   +   +   +---+   +   +   +   +   +   +
 ### ### ### ### ### ###| S |### ### ### ### ### ###
+   +   +   +   +   +   +   +   +   +   +   +   +   +
 ### ### ### ### ### ###| . |### ### ### ### ### ###
+   +   +---+---+---+---+   +---+---+---+---+   +   +
 ### ###| .   .   .   .   .   .   .   .   . |### ###
+   +   +   +---+---+---+---+---+---+---+   +   +   +
 ### ###| . |### ### ### ### ### ### ###| . |### ###
+---+---+   +---+---+   +   +   +---+---+   +---+---+
| .   .   .   .   . |### ### ###| .   .   .   .   . |
+   +---+---+---+   +   +   +   +   +---+---+---+   +
| . |### ### ###| . |### ### ###| . |### ### ###| . |
+   +   +   +   +   +   +   +   +   +   +   +   +   +
| G |### ### ###| . |### ### ###| . |### ### ###| G |
+---+   +   +   +---+   +   +   +---+   +   +   +---+
"""

#: name -> (ASCII map, coordinates of its start cell, reference name), exactly §2.5.
LAYOUTS: dict[str, tuple[str, tuple[int, int], str]] = {
    "bottleneck": (_BOTTLENECK, (0, 0), "square_bottleneck"),
    "square": (_SQUARE, (0, 0), "square_a"),
    "corridor": (_CORRIDOR, (0, 0), "square_corridor"),
    "corridor_left": (_CORRIDOR_LEFT, (-5, 0), "square_corridor2"),
    "tree": (_TREE, (0, 0), "square_tree"),
}
_ALIASES = {reference: short for short, (_, _, reference) in LAYOUTS.items()}
#: (xmin, xmax, ymin, ymax) of the room around the start cell, for mazes that have one: the
#: bottleneck's 5 x 5 block, left only through the door at x = 4.5, 0.5 < y < 1.5.
START_ROOMS: dict[str, tuple[float, float, float, float]] = {"bottleneck": (-0.5, 4.5, -0.5, 4.5)}


def maze_names() -> list[str]:
    """All accepted maze names: the short names and the reference (``maze_type``) names."""
    return list(LAYOUTS) + list(_ALIASES)


def get_maze(name: str, device: torch.device | str = "cpu", corner_rule: str = "exact") -> Maze:
    """One of the paper's mazes by short name (``bottleneck``, ``square``, ``corridor``,
    ``corridor_left``, ``tree``) or reference name (``square_bottleneck``, ``square_a``, ...);
    ``corner_rule`` as in :class:`Maze`."""
    if isinstance(name, Maze):
        return name.to(device)
    short = _ALIASES.get(name, name)
    if short not in LAYOUTS:
        raise ValueError(f"unknown maze {name!r}; known mazes: {', '.join(maze_names())}")
    text, start_xy, _ = LAYOUTS[short]
    return Maze.from_ascii(text, start_xy=start_xy, name=short, device=device, corner_rule=corner_rule,
                           start_room=START_ROOMS.get(short))
