"""Maze geometry and the §2.3 collision rule (docs/reference.md §2.3-§2.5, §12)."""
import math
import random

import numpy as np
import pytest
import torch

from edl_torchrl.envs import Maze, crosses_wall, get_maze, maze_names, soak_move
from edl_torchrl.envs.maze import DOWN, LEFT, RIGHT, UP

MAZES = ["square", "bottleneck", "corridor", "corridor_left", "tree"]


# ---------------------------------------------------------------------- layouts (§2.5, typed from the spec)
def _h(y, x0, x1):
    return [("h", x, y) for x in np.arange(x0 + 0.5, x1, 1.0)]


def _v(x, y0, y1):
    return [("v", x, y) for y in np.arange(y0 + 0.5, y1, 1.0)]


SPEC_WALLS = {
    "square": (
        [(-4.5, -0.5, 4.5), (-3.5, 0.5, 3.5), (-2.5, 0.5, 2.5), (-1.5, 0.5, 1.5), (0.5, -0.5, 0.5), (0.5, 1.5, 2.5),
         (0.5, 3.5, 4.5)],
        [(-0.5, -4.5, 0.5), (0.5, -3.5, -2.5), (0.5, -1.5, 0.5), (1.5, -1.5, 0.5), (2.5, -2.5, 0.5), (3.5, -3.5, 0.5),
         (4.5, -4.5, 0.5)],
    ),
    "bottleneck": (
        [(-0.5, -0.5, 9.5), (0.5, 6.5, 7.5), (1.5, 4.5, 6.5), (1.5, 7.5, 9.5), (4.5, -0.5, 4.5), (9.5, -0.5, 9.5)],
        [(-0.5, -0.5, 9.5), (4.5, -0.5, 0.5), (4.5, 1.5, 4.5), (6.5, 3.5, 9.5), (7.5, 0.5, 1.5), (9.5, -0.5, 9.5)],
    ),
    "corridor": ([(-0.5, -5.5, 5.5), (0.5, -5.5, 5.5)], [(-5.5, -0.5, 0.5), (5.5, -0.5, 0.5)]),
    "tree": (
        [(-6.5, -6.5, -5.5), (-6.5, -2.5, -1.5), (-6.5, 1.5, 2.5), (-6.5, 5.5, 6.5), (-4.5, -5.5, -2.5),
         (-4.5, 2.5, 5.5), (-3.5, -6.5, -4.5), (-3.5, -3.5, -1.5), (-3.5, 1.5, 3.5), (-3.5, 4.5, 6.5),
         (-2.5, -3.5, 3.5), (-1.5, -4.5, -0.5), (-1.5, 0.5, 4.5), (0.5, -0.5, 0.5)],
        [(-6.5, -6.5, -3.5), (-5.5, -6.5, -4.5), (-4.5, -3.5, -1.5), (-3.5, -3.5, -2.5), (-2.5, -6.5, -4.5),
         (-1.5, -6.5, -3.5), (-0.5, -1.5, 0.5), (0.5, -1.5, 0.5), (1.5, -6.5, -3.5), (2.5, -6.5, -4.5),
         (3.5, -3.5, -2.5), (4.5, -3.5, -1.5), (5.5, -6.5, -4.5), (6.5, -6.5, -3.5)],
    ),
}
SPEC_WALLS["corridor_left"] = SPEC_WALLS["corridor"]

_TREE_HALF = [(4, -2), (3, -2), (2, -2), (1, -2), (4, -3), (4, -4), (5, -4), (6, -4), (3, -4), (2, -4), (6, -5),
              (6, -6), (2, -5), (2, -6)]
SPEC_CELLS = {
    "square": [(0, 0), (0, -1), (0, -2), (0, -3), (0, -4), (1, -4), (2, -4), (3, -4), (4, -4), (4, -3), (4, -2),
               (4, -1), (4, 0), (1, -2), (2, -2), (2, -1), (2, 0)],
    "bottleneck": [(x, y) for x in range(10) for y in range(10)],
    "corridor": [(x, 0) for x in range(-5, 6)],
    "corridor_left": [(x, 0) for x in range(-5, 6)],
    "tree": [(0, 0), (0, -1), (0, -2)] + _TREE_HALF + [(-x, y) for x, y in _TREE_HALF],
}
SPEC_START = {"square": (0, 0), "bottleneck": (0, 0), "corridor": (0, 0), "corridor_left": (-5, 0), "tree": (0, 0)}
SPEC_GOALS = {"square": {(4, -1), (4, 0)}, "bottleneck": {(9, 9)}, "corridor": {(5, 0)}, "corridor_left": {(5, 0)},
              "tree": {(-6, -6), (6, -6)}}


def _unit_wall_keys(maze: Maze) -> set:
    """The maze's unit walls as ("h", x_centre, y) / ("v", x, y_centre) tuples."""
    keys = set()
    for (x0, y0), (x1, y1) in maze.walls.tolist():
        keys.add(("h", (x0 + x1) / 2, y0) if y0 == y1 else ("v", x0, (y0 + y1) / 2))
    return keys


@pytest.mark.parametrize("name", MAZES)
def test_layout_matches_spec(name):
    maze = get_maze(name)
    horizontal, vertical = SPEC_WALLS[name]
    expected = {w for spec in horizontal for w in _h(*spec)} | {w for spec in vertical for w in _v(*spec)}
    assert _unit_wall_keys(maze) == expected
    assert {tuple(c) for c in maze.cells.int().tolist()} == set(SPEC_CELLS[name])
    assert maze.cells.shape == (len(SPEC_CELLS[name]), 2) and maze.cells.dtype == torch.float32
    assert [tuple(c) for c in maze.start_cells.int().tolist()] == [SPEC_START[name]]
    assert {tuple(c) for c in maze.goal_cells.int().tolist()} == SPEC_GOALS[name]
    assert maze.is_closed


@pytest.mark.parametrize("name,count", [("square", 36), ("bottleneck", 61), ("corridor", 24), ("tree", 64)])
def test_unit_wall_counts(name, count):  # §12
    assert get_maze(name).num_unit_walls == count


def test_names_bounds_and_aliases():
    for short, reference in [("bottleneck", "square_bottleneck"), ("square", "square_a"),
                             ("corridor", "square_corridor"), ("corridor_left", "square_corridor2"),
                             ("tree", "square_tree")]:
        assert get_maze(reference).name == short
        assert torch.equal(get_maze(reference).cells, get_maze(short).cells)
        assert short in maze_names() and reference in maze_names()
    assert get_maze("bottleneck").bounds == (-0.5, 9.5, -0.5, 9.5)
    assert get_maze("square").bounds == (-0.5, 4.5, -4.5, 0.5)
    assert get_maze("corridor").bounds == (-5.5, 5.5, -0.5, 0.5)
    assert get_maze("tree").bounds == (-6.5, 6.5, -6.5, 0.5)
    with pytest.raises(ValueError, match="known mazes: bottleneck, square, corridor"):
        get_maze("labyrinth")


# ---------------------------------------------------------------------- §2.3 test vectors (ρ = 0.005)
VECTORS = {
    "square": [((0, 0), (0.95, 0.3), (0.495, 0.3)), ((0, 0), (0.3, 0.95), (0.3, 0.495)),
               ((0, 0), (-0.95, -0.95), (-0.495, -0.95)), ((0, -0.2), (0.2, -0.95), (0.2, -1.15)),
               ((0.2, -1.8), (0.95, -0.4), (1.15, -2.2)), ((0.3, 0.2), (0.9, 0.9), (0.495, 0.495)),
               ((1.0, -2.3), (0.5, -0.9), (1.5, -2.495)), ((1.9, -2.1), (0.9, 0.9), (2.495, -1.2)),
               ((3.9, -3.9), (0.9, -0.9), (4.495, -4.495)), ((3.0, -4.0), (0.9, 0.95), (3.9, -3.505)),
               ((2.4, -0.2), (0.95, 0), (2.495, -0.2))],
    "bottleneck": [((4.2, 1.0), (0.9, 0), (5.1, 1.0)), ((4.2, 2.0), (0.9, 0), (4.495, 2.0)),
                   ((4.2, 3.2), (0.9, 0.9), (4.495, 4.1)), ((6.2, 6.0), (0.9, 0.1), (6.495, 6.1))],
    "tree": [((0, 0), (0.9, -0.9), (0.495, -0.9)), ((0, -1.6), (0.3, -0.9), (0.3, -2.5)),
             ((-3.8, -2.0), (-0.9, -0.9), (-4.495, -2.9))],
}


def test_corner_cutting_edge_case():
    """§2.3's exact grid-corner tie: the reference cuts into a wall block, the default rule does not."""
    start, delta = torch.tensor([[0.0, -2.0]]), torch.tensor([[0.95, 0.95]])
    reference = get_maze("square", corner_rule="reference").move(start, delta, repulsion=0.005)
    torch.testing.assert_close(reference, torch.tensor([[0.95, -1.05]]), atol=1e-5, rtol=0)
    exact = get_maze("square").move(start, delta, repulsion=0.005)  # y crosses first, then the x wall
    torch.testing.assert_close(exact, torch.tensor([[0.495, -1.05]]), atol=1e-5, rtol=0)


@pytest.mark.parametrize("corner_rule", ["exact", "reference"])
@pytest.mark.parametrize("name", list(VECTORS))
def test_move_vectors(name, corner_rule):
    start, delta, expected = (torch.tensor([v[i] for v in VECTORS[name]], dtype=torch.float32) for i in range(3))
    result = get_maze(name, corner_rule=corner_rule).move(start, delta, repulsion=0.005)
    torch.testing.assert_close(result, expected, atol=1e-5, rtol=0)
    # random repulsion U[0, 0.01): within 0.011 per axis of the fixed-ρ result
    random_result = get_maze(name).move(start, delta, generator=torch.Generator().manual_seed(0))
    assert (random_result - expected).abs().max() < 0.011


def test_move_repulsion_is_seeded_and_keeps_shape():
    maze = get_maze("square")
    pos = torch.zeros(3, 4, 2)
    delta = torch.full((3, 4, 2), 0.9)
    a = maze.move(pos, delta, generator=torch.Generator().manual_seed(5))
    b = maze.move(pos, delta, generator=torch.Generator().manual_seed(5))
    c = maze.move(pos, delta, generator=torch.Generator().manual_seed(6))
    assert a.shape == (3, 4, 2) and torch.equal(a, b) and not torch.equal(a, c)
    assert ((a > 0.49) & (a <= 0.5)).all()


# ---------------------------------------------------------------------- a slow scalar reference of §2.3
def reference_move(walls: set, start, delta, rho, depth=0, corner_rule="reference"):
    """§2.3 written out literally (float64, Python's round is half to even like np.round).

    ``corner_rule="exact"`` replaces the 0.999 rule for the cell before a crossing by the
    crossing order (see ``Maze``)."""
    cx, cy = start
    dx, dy = delta
    x0, y0 = round(cx), round(cy)
    sx, sy = math.copysign(1, dx) if dx else 0, math.copysign(1, dy) if dy else 0
    collisions = []
    nx, ny = abs(round(cx + dx) - x0), abs(round(cy + dy) - y0)
    rx_first = (x0 + sx * 0.5 - cx) / dx if nx else math.inf
    ry_first = (y0 + sy * 0.5 - cy) / dy if ny else math.inf
    for i in range(nx):
        bx = x0 + sx * (i + 0.5)
        r = (bx - cx) / dx
        cell = (round(cx + 0.999 * r * dx), round(cy + 0.999 * r * dy))
        if corner_rule == "exact":
            cell = (x0 + sx * i, y0 + sy * (ry_first <= r))
        wall = ("v", cell[0] + 0.5, cell[1]) if dx > 0 else ("v", cell[0] - 0.5, cell[1])
        if wall in walls:
            collisions.append((r, "right" if dx > 0 else "left"))
    for i in range(abs(round(cy + dy) - y0)):
        by = y0 + sy * (i + 0.5)
        r = (by - cy) / dy
        cell = (round(cx + 0.999 * r * dx), round(cy + 0.999 * r * dy))
        if corner_rule == "exact":
            cell = (x0 + sx * (rx_first < r), y0 + sy * i)
        wall = ("h", cell[0], cell[1] + 0.5) if dy > 0 else ("h", cell[0], cell[1] - 0.5)
        if wall in walls:
            collisions.append((r, "up" if dy > 0 else "down"))
    if not collisions:
        return cx + dx, cy + dy
    r, side = min(collisions)  # smallest r, ties alphabetically: down < left < right < up
    if depth >= 3:
        return cx + r * dx, cy + r * dy
    if side in ("left", "right"):
        new_start, remaining = (cx + r * dx - sx * rho(), cy + r * dy), (0.0, (1 - r) * dy)
    else:
        new_start, remaining = (cx + r * dx, cy + r * dy - sy * rho()), ((1 - r) * dx, 0.0)
    return reference_move(walls, new_start, remaining, rho, depth + 1, corner_rule)


def _transitions(maze: Maze, n: int, seed: int):
    """Random transitions from states visited by a random walk (many of them next to walls)."""
    g = torch.Generator().manual_seed(seed)
    pos = maze.sample_uniform(n // 4, generator=g)
    starts, deltas = [], []
    for _ in range(4):
        delta = (torch.rand(pos.shape, generator=g) * 2 - 1) * 0.95
        delta[: n // 16, 0] = 0.0  # some axis-aligned moves
        starts.append(pos)
        deltas.append(delta)
        pos = maze.move(pos, delta, generator=g)
    return torch.cat(starts), torch.cat(deltas)


@pytest.mark.parametrize("corner_rule", ["reference", "exact"])
@pytest.mark.parametrize("name", MAZES)
def test_move_matches_scalar_reference(name, corner_rule):
    maze = get_maze(name, corner_rule=corner_rule)
    walls = _unit_wall_keys(maze)
    start, delta = _transitions(maze, 3000, seed=1)
    fixed = maze.move(start, delta, repulsion=0.005)
    randomised = maze.move(start, delta, generator=torch.Generator().manual_seed(2))
    rng = random.Random(0)
    for i, (s, d) in enumerate(zip(start.double().tolist(), delta.double().tolist())):
        expected_fixed = reference_move(walls, s, d, lambda: 0.005, corner_rule=corner_rule)
        expected_random = reference_move(walls, s, d, lambda: rng.uniform(0, 0.01), corner_rule=corner_rule)
        assert max(abs(a - b) for a, b in zip(fixed[i].tolist(), expected_fixed)) < 1e-4, (s, d)
        assert max(abs(a - b) for a, b in zip(randomised[i].tolist(), expected_random)) < 0.011, (s, d)


def test_depth_cap_and_collision_count():
    """A diagonal step into a corner collides on both axes: two bounces, leftover zero."""
    maze = get_maze("square")
    out = maze.move(torch.tensor([[0.2, 0.2]]), torch.tensor([[-0.9, 0.9]]), repulsion=0.0)
    assert out[0, 0] > -0.5 and out[0, 1] < 0.5  # stays (one ulp) inside the walls
    torch.testing.assert_close(out, torch.tensor([[-0.5, 0.5]]), atol=1e-5, rtol=0)


# ---------------------------------------------------------------------- escapes through wall corners
#: Float32 steps that left the maze before the contact point was kept inside its cell (issue 11):
#: both axes reach their boundaries at almost the same fraction of the step, next to a corner.
CORNER_ESCAPES = [
    ("bottleneck", (6.506560802459717, 9.493908882141113), (-0.8049537539482117, 0.7473146915435791)),
    ("bottleneck", (9.490710258483887, 1.4947993755340576), (0.7013127207756042, 0.39262154698371887)),
    ("corridor", (-5.49228572845459, -0.05041646957397461), (-0.01290515623986721, -0.7521215677261353)),
    ("corridor", (-5.498015880584717, 0.4959491491317749), (-0.15877564251422882, 0.32419559359550476)),
]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("corner_rule", ["reference", "exact"])
@pytest.mark.parametrize("name, start, delta", CORNER_ESCAPES)
def test_corner_escapes_stay_inside(name, start, delta, corner_rule, dtype):
    maze = get_maze(name, corner_rule=corner_rule)
    walls = _unit_wall_keys(maze)
    expected = reference_move(walls, start, delta, lambda: 0.005)  # the original's rule, float64
    assert maze.cell_index(torch.tensor([expected])).item() >= 0
    pos, step = torch.tensor([start], dtype=dtype), torch.tensor([delta], dtype=dtype)
    for seed in range(20):
        out = maze.move(pos, step, generator=torch.Generator().manual_seed(seed))
        assert out.dtype == dtype
        assert maze.cell_index(out).item() >= 0, (seed, out.tolist())
        assert not crosses_wall(maze, pos, out).any()
        assert out[0].tolist() == pytest.approx(expected, abs=0.011)  # ρ ~ U[0, 0.01) vs the fixed 0.005


def test_original_escapes_in_float64_only_when_aimed_at_a_corner_to_the_ulp():
    """The original's structure (reference_move, float64) escapes by the same mechanism when the
    two crossings coincide to within float64 rounding; ``Maze.move`` does not, in either dtype."""
    maze = get_maze("bottleneck", corner_rule="reference")
    walls, rng, escapes = _unit_wall_keys(maze), random.Random(0), []
    for _ in range(400):  # aim (x, y) at the corner (6.5, 9.5) to within 3 ulps
        dx, dy, r = -rng.uniform(0.3, 0.95), rng.uniform(0.3, 0.95), rng.uniform(0.001, 0.5)
        x, y = 6.5 - r * dx, 9.5 - r * dy
        x, y = x + rng.randint(-3, 3) * math.ulp(x), y + rng.randint(-3, 3) * math.ulp(y)
        out = reference_move(walls, (x, y), (dx, dy), lambda: 0.005)
        if maze.cell_index(torch.tensor([out], dtype=torch.float64)).item() < 0:
            escapes.append(((x, y), (dx, dy)))
    assert len(escapes) > 50  # about half of such steps leave the maze in the original
    pos = torch.tensor([e[0] for e in escapes], dtype=torch.float64)
    delta = torch.tensor([e[1] for e in escapes], dtype=torch.float64)
    for dtype in (torch.float64, torch.float32):
        out = maze.move(pos.to(dtype), delta.to(dtype), generator=torch.Generator().manual_seed(0))
        assert (maze.cell_index(out) >= 0).all()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("name", MAZES)
def test_soak_exact_corner_rule_never_leaves_free_space(name, dtype):
    report = soak_move(get_maze(name, corner_rule="exact"), 2_000_000, num_envs=8192, seed=3, dtype=dtype)
    assert report.steps >= 2_000_000
    assert report.escapes == 0 and report.wall_crossings == 0, report.examples


def test_soak_counts_escapes_and_crossings():
    """The soak's counters see a maze whose walls do not enclose its cells (no outer wall on the
    right): agents walk out, are counted and put back at start states."""
    open_maze = Maze(cells=[(0, 0), (1, 0)], walls=[((-0.5, -0.5), (-0.5, 0.5)), ((-0.5, 0.5), (1.5, 0.5)),
                                                   ((-0.5, -0.5), (1.5, -0.5))])
    report = soak_move(open_maze, 20_000, num_envs=100, seed=0)
    assert report.escapes > 100 and len(report.examples) == 8
    start, delta, end = report.examples[0]
    assert open_maze.cell_index(torch.tensor([start])).item() >= 0 > open_maze.cell_index(torch.tensor([end])).item()
    assert report.wall_crossings == 0  # walking out through the open side crosses no wall
    with pytest.raises(ValueError, match="steps"):
        soak_move(open_maze, 0)


def test_crosses_wall_counts_walls_not_grazed_end_points():
    maze = get_maze("bottleneck")
    # through the middle of the wall x = 6.5 (3.5 < y < 9.5), and along a chord grazing its lower end
    # point (6.5, 3.5) exactly; then through the door of the start room (no wall)
    start = torch.tensor([[6.9, 5.0], [6.884550094604492, 3.884550094604492], [4.2, 1.0]])
    end = torch.tensor([[6.1, 5.0], [5.934550285339355, 2.934550046920776], [5.1, 1.0]])
    assert crosses_wall(maze, start, end).tolist() == [True, False, False]


def test_cell_index_keeps_float64():
    maze = get_maze("bottleneck")
    inside = torch.tensor([[9.499999722346004, 7.6]], dtype=torch.float64)  # rounds to 9.5 in float32
    assert maze.cell_index(inside).item() == maze.cell_index(torch.tensor([[9.0, 8.0]])).item()


@pytest.mark.parametrize("name", MAZES)
def test_soak_reference_corner_rule_leaks_only_as_the_original_does(name):
    """The original's 0.999 rule lets ~1e-5 of random steps pass a wall corner (Maze doc); every
    such step of the float32 reference rule must be one the float64 original makes too (a few
    decisions lie within float32 precision of a rounding boundary, hence a small allowance)."""
    maze = get_maze(name, corner_rule="reference")
    walls, crossings, mismatches = _unit_wall_keys(maze), 0, 0
    g = torch.Generator().manual_seed(3)
    pos = maze.sample_start(16384, generator=g)
    for step in range(62):
        delta = (torch.rand(16384, 2, generator=g) * 2 - 1) * 0.95
        if step % 8 == 0:  # full-range diagonal pushes too
            delta = torch.sign(delta) * 0.95
        new = maze.move(pos, delta, generator=g)
        crossed = crosses_wall(maze, pos, new) & (maze.cell_index(pos) >= 0)
        crossings += int(crossed.sum())
        for i in crossed.nonzero().squeeze(1).tolist():  # compare with a fixed ρ
            p, d = pos[i].double().tolist(), delta[i].double().tolist()
            ours = maze.move(pos[i : i + 1], delta[i : i + 1], repulsion=0.005)[0].tolist()
            mismatches += ours != pytest.approx(reference_move(walls, p, d, lambda: 0.005), abs=1e-4)
        pos = new
    assert crossings < 1e-4 * 16384 * 62
    if not name.startswith("corridor"):  # a straight corridor has no inner corner to cut
        assert crossings > 0
    assert mismatches <= max(1, crossings // 5)


# ---------------------------------------------------------------------- sampling
ORACLE_MOMENTS = {  # §2.5
    "square": ((1.9412, -2.1765), (1.6153, 1.4929)),
    "bottleneck": ((4.5, 4.5), (2.8868, 2.8868)),
    "corridor": ((0.0, 0.0), (3.1754, 0.2887)),
    "tree": ((0.0, -3.5161), (3.7442, 1.5895)),
}


@pytest.mark.parametrize("name", list(ORACLE_MOMENTS))
def test_oracle_moments(name):
    n = 200_000
    samples = get_maze(name).sample_uniform(n, generator=torch.Generator().manual_seed(4))
    mean, std = ORACLE_MOMENTS[name]
    mean, std = torch.tensor(mean), torch.tensor(std)
    assert samples.shape == (n, 2)
    assert ((samples.mean(0) - mean).abs() < 5 * std / math.sqrt(n) + 1e-4).all()
    assert ((samples.std(0) - std).abs() < 5 * std / math.sqrt(2 * n) + 1e-4).all()
    assert (get_maze(name).cell_index(samples) >= 0).all()


START_REGIONS = {  # §2.4: measured start regions (x range, y range), relative to the start cell
    "square": ((-0.45, 0.45), (-0.5, 0.45)),
    "bottleneck": ((-0.45, 0.5), (-0.45, 0.5)),
    "corridor": ((-0.5, 0.5), (-0.45, 0.45)),
    "tree": ((-0.45, 0.45), (-0.5, 0.45)),
}


@pytest.mark.parametrize("name", list(START_REGIONS))
def test_sample_start_regions(name):
    maze = get_maze(name)
    samples = maze.sample_start(20_000, generator=torch.Generator().manual_seed(5)) - maze.start_cells[0]
    for axis, (low, high) in enumerate(START_REGIONS[name]):
        assert samples[:, axis].min() >= low - 1e-6 and samples[:, axis].min() < low + 0.01
        assert samples[:, axis].max() <= high + 1e-6 and samples[:, axis].max() > high - 0.01


def test_sampling_seeded_and_predicate():
    maze = get_maze("square")
    a = maze.sample_uniform(100, generator=torch.Generator().manual_seed(1))
    b = maze.sample_uniform(100, generator=torch.Generator().manual_seed(1))
    assert torch.equal(a, b)
    right_arm = maze.sample_uniform(5000, generator=torch.Generator().manual_seed(2), predicate=lambda s: s[:, 0] > 3.5)
    assert right_arm.shape == (5000, 2) and (right_arm[:, 0] > 3.5).all()
    assert abs(right_arm[:, 1].mean().item() - (-2.0)) < 0.1  # uniform over the right arm x ∈ [3.5, 4.5]
    with pytest.raises(RuntimeError, match="accepted only 0"):
        maze.sample_uniform(10, predicate=lambda s: s[:, 0] > 100, max_rounds=5)
    with pytest.raises(TypeError, match="bool tensor"):
        maze.sample_uniform(10, predicate=lambda s: s[:, 0])
    with pytest.raises(ValueError, match="non-negative int"):
        maze.sample_uniform(-1)
    assert maze.sample_start(0).shape == (0, 2)


def test_cell_index():
    maze = get_maze("square")
    pos = torch.tensor([[0.0, 0.0], [0.2, -3.9], [1.0, 0.0], [10.0, 10.0], [4.4, -0.2]])
    index = maze.cell_index(pos)
    assert index[[2, 3]].tolist() == [-1, -1]  # (1, 0) is a wall block, (10, 10) is outside
    assert maze.cells[index[[0, 1, 4]]].tolist() == [[0.0, 0.0], [0.0, -4.0], [4.0, 0.0]]
    assert maze.cell_index(torch.zeros(3, 4, 2)).shape == (3, 4)
    assert torch.equal(maze.cell_index(maze.cells), torch.arange(maze.num_cells))


# ---------------------------------------------------------------------- user mazes
def test_user_maze_from_cells_walls_and_ascii_agree():
    ascii_maze = Maze.from_ascii(
        """
        +---+---+
        | S   G |
        +   +---+
        | . |
        +---+
        """, start_xy=(2, 3), name="tiny")
    walls = [((1.5, 3.5), (3.5, 3.5)), ((1.5, 1.5), (1.5, 3.5)), ((3.5, 2.5), (3.5, 3.5)),
             ((2.5, 2.5), (3.5, 2.5)), ((2.5, 1.5), (2.5, 2.5)), ((1.5, 1.5), (2.5, 1.5))]
    listed = Maze(cells=[(2, 3), (3, 3), (2, 2)], walls=walls, start_cells=[(2, 3)], goal_cells=[(3, 3)])
    assert _unit_wall_keys(ascii_maze) == _unit_wall_keys(listed)
    assert ascii_maze.num_unit_walls == 8
    assert {tuple(c) for c in ascii_maze.cells.int().tolist()} == {(2, 3), (3, 3), (2, 2)}
    assert ascii_maze.goal_cells.tolist() == [[3.0, 3.0]] and ascii_maze.is_closed
    out = ascii_maze.move(torch.tensor([[2.0, 3.0]]), torch.tensor([[0.0, -0.9]]), repulsion=0.005)
    torch.testing.assert_close(out, torch.tensor([[2.0, 2.1]]))
    # default goal: the cell farthest from the start
    assert Maze(cells=[(0, 0), (1, 0), (2, 0)], walls=[]).goal_cells.tolist() == [[2.0, 0.0]]
    assert not Maze(cells=[(0, 0), (1, 0)], walls=[]).is_closed


def test_user_maze_validation_errors():
    with pytest.raises(ValueError, match="half-integer grid"):
        Maze(cells=[(0, 0)], walls=[((0.0, 0.5), (1.0, 0.5))])
    with pytest.raises(ValueError, match="axis-aligned"):
        Maze(cells=[(0, 0)], walls=[((-0.5, -0.5), (0.5, 0.5))])
    with pytest.raises(ValueError, match="start cell .* is not one of the maze's cells"):
        Maze(cells=[(0, 0)], walls=[], start_cells=[(1, 0)])
    with pytest.raises(ValueError, match="disconnected"):
        Maze(cells=[(0, 0), (1, 0)], walls=[((0.5, -0.5), (0.5, 0.5))])
    with pytest.raises(ValueError, match="disconnected"):
        Maze(cells=[(0, 0), (2, 0)], walls=[])
    with pytest.raises(ValueError, match="integer coordinates"):
        Maze(cells=[(0.5, 0)], walls=[])
    with pytest.raises(ValueError, match="duplicates"):
        Maze(cells=[(0, 0), (0, 0)], walls=[])
    with pytest.raises(ValueError, match="goal cell"):
        Maze(cells=[(0, 0)], walls=[], goal_cells=[(3, 3)])
    with pytest.raises(ValueError, match="no start cell"):
        Maze.from_ascii("+---+\n| . |\n+---+")
    with pytest.raises(ValueError, match="unexpected characters"):
        Maze.from_ascii("+---+\n| X |\n+---+")
    maze = get_maze("square")
    with pytest.raises(ValueError, match="same shape"):
        maze.move(torch.zeros(3, 2), torch.zeros(3, 3))
    with pytest.raises(ValueError, match=r"\|delta\| < 1"):
        maze.move(torch.zeros(1, 2), torch.ones(1, 2))
    with pytest.raises(ValueError, match="non-finite"):
        maze.move(torch.zeros(1, 2), torch.tensor([[float("nan"), 0.0]]))


def test_plot_and_to():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    maze = get_maze("tree")
    fig, ax = plt.subplots()
    assert maze.plot(ax) is ax
    assert len(ax.collections) == 1 and len(ax.collections[0].get_segments()) == 64
    plt.close(fig)
    assert maze.to("cpu") is maze
