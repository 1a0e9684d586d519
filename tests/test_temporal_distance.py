"""The learned temporal distance (``--distance temporal``): its constraint, what it learns, its checks."""
import json

import pytest
import torch

from edl_torchrl.cli import edl_parser
from edl_torchrl.distances import (DisconnectedGoalError, ExploredGraphDistance, StateDistance, TemporalDistance,
                                   TemporalDistanceConfig)
from edl_torchrl.distances.temporal import explored_transitions
from edl_torchrl.envs import get_maze
from edl_torchrl.objectives import TemporalDistanceLoss
from edl_torchrl.pipelines.edl import run_edl
from edl_torchrl.stages import explore_oracle

TREE_GOALS = torch.tensor([[0.0, 0.0], [-4.0, -3.0], [6.0, -6.0]])  # free cells: the start, two branches
#: phi's steps may exceed their own length by 5 % on at most this share of held-out transitions.
MAX_BROKEN_SHARE = 0.02


def rank_correlation(x: torch.Tensor, y: torch.Tensor) -> float:
    rx, ry = x.argsort().argsort().float(), y.argsort().argsort().float()
    rx, ry = rx - rx.mean(), ry - ry.mean()
    return float((rx * ry).sum() / (rx.norm() * ry.norm()))


@pytest.fixture(scope="module")
def tree():
    maze = get_maze("tree")
    states = explore_oracle(maze, 2048, generator=torch.Generator().manual_seed(0))["observation"]
    distance = TemporalDistance.fit(states, maze, TREE_GOALS, TemporalDistanceConfig(updates=1500), num_nodes=256,
                                    seed=0)
    return maze, states, distance


def test_the_loss_spreads_pairs_and_penalises_steps_longer_than_they_are():
    phi = torch.nn.Linear(2, 2, bias=False)
    with torch.no_grad():
        phi.weight.copy_(2 * torch.eye(2))  # every phi step is twice its length
    loss = TemporalDistanceLoss(phi, dual_init=1.0, slack=1e-3)
    s, s_next = torch.zeros(4, 2), torch.tensor([[0.5, 0.0]]).repeat(4, 1)
    a, b = torch.zeros(4, 2), torch.tensor([[3.0, 4.0]]).repeat(4, 1)
    out = loss(s, s_next, a, b)
    assert out["spread"].item() == pytest.approx(10.0)  # ||phi(a) - phi(b)|| = 2 * 5
    # penalty min(eps, 1 - ||dphi / ds||^2) = 1 - 4 = -3 on each transition, weighted by lambda = 1
    assert out["loss_phi"].item() == pytest.approx(-10.0 + 3.0)
    assert out["constraint_violation"].item() == 1.0
    with pytest.raises(ValueError, match="every transition must move"):
        loss(s, s, a, b)


def test_constraint_holds_on_held_out_transitions_and_the_way_round_is_learned(tree):
    maze, states, distance = tree
    assert isinstance(distance, StateDistance)
    s, s_next = explored_transitions(maze, states[:1024], 1, torch.Generator().manual_seed(7))
    broken = (distance.pairwise(s, s_next) > 1.05 * (s_next - s).norm(dim=-1)).float().mean().item()
    assert broken <= MAX_BROKEN_SHARE
    # against the explored graph (the way round through explored states), phi ranks pairs better than the
    # straight line does: it learned something of the walls
    graph = ExploredGraphDistance.build(states, maze, None, num_landmarks=512, seed=0)
    a, b = states[torch.randint(states.shape[0], (2, 2000), generator=torch.Generator().manual_seed(1))]
    around = graph.pairwise(a, b)
    assert rank_correlation(distance.pairwise(a, b), around) > rank_correlation((a - b).norm(dim=-1), around) + 0.02
    assert distance.to_all_goals(states[:5]).shape == (5, 3)
    assert torch.allclose(distance.to_goal(states[:6], torch.arange(6) % 3),
                          distance.to_all_goals(states[:6])[torch.arange(6), torch.arange(6) % 3], atol=1e-5)


def test_fit_is_seeded_and_leaves_the_global_rng_alone():
    maze = get_maze("tree")
    states = explore_oracle(maze, 256, generator=torch.Generator().manual_seed(0))["observation"]
    torch.manual_seed(123)
    before = torch.random.get_rng_state()
    fits = [TemporalDistance.fit(states, maze, TREE_GOALS, TemporalDistanceConfig(updates=20), num_nodes=64, seed=3)
            for _ in range(2)]
    assert torch.equal(torch.random.get_rng_state(), before)
    assert torch.equal(fits[0].to_all_goals(states), fits[1].to_all_goals(states))


def test_saved_distance_is_refused_for_another_maze_states_or_goals(tree, tmp_path):
    maze, states, distance = tree
    distance.save(tmp_path / "d")
    meta = json.loads((tmp_path / "d" / "temporal_distance.json").read_text())
    assert meta["maze"] == "tree" and set(meta["fit"]) >= {"spread", "dual_lambda", "constraint_violation"}
    loaded = TemporalDistance.load(tmp_path / "d", maze, states, TREE_GOALS)
    assert torch.equal(loaded.to_all_goals(states[:9]), distance.to_all_goals(states[:9]))
    with pytest.raises(ValueError, match="built for maze 'tree'"):
        TemporalDistance.load(tmp_path / "d", get_maze("bottleneck"))
    with pytest.raises(ValueError, match="another set of explored states"):
        TemporalDistance.load(tmp_path / "d", maze, states[1:])
    with pytest.raises(ValueError, match="other goals"):
        TemporalDistance.load(tmp_path / "d", maze, states, TREE_GOALS + 1)


def test_a_goal_no_explored_state_reaches_is_named(tree):
    maze, states, distance = tree
    far = distance.with_goals(torch.tensor([[0.0, 0.0], [30.0, 30.0]]))
    with pytest.raises(DisconnectedGoalError, match=r"skill 1 at \(30\.00, 30\.00\)"):
        far.check_reachable(maze.sample_start(8, generator=torch.Generator().manual_seed(0)))
    distance.check_reachable(maze.sample_start(8, generator=torch.Generator().manual_seed(0)))  # all seen: fine


def test_whole_maze_recipe_trains_with_a_temporal_distance(tmp_path):
    goals = tmp_path / "goals.json"
    goals.write_text(json.dumps({"centroids": TREE_GOALS.tolist()}))
    tiny = ["--maze", "tree", "--centroids", str(goals), "--epochs", "1", "--updates-per-epoch", "2",
            "--batch-episodes", "4", "--num-samples", "512", "--graph-nodes", "512", "--eval-rollouts", "2",
            "--temporal-updates", "50", "--no-progress"]
    parser = edl_parser(maze="bottleneck", distance="temporal", shaping=1.0)
    out = tmp_path / "wm"
    final = run_edl(parser.parse_settings([*tiny, "--out", str(out)]), "edl_whole_maze")
    assert {"cell_coverage", "skills_reaching_goal"} <= set(final)
    assert (out / "distance" / "temporal_distance.pt").exists() and (out / "distance_landscapes.png").exists()
    built = (out / "distance" / "temporal_distance.pt").stat().st_mtime_ns
    run_edl(parser.parse_settings([*tiny, "--out", str(out)]), "edl_whole_maze")  # rerun: the saved phi is loaded
    assert (out / "distance" / "temporal_distance.pt").stat().st_mtime_ns == built
    with pytest.raises(SystemExit):
        edl_parser(maze="bottleneck").parse_args(["--temporal-updates", "10"])  # without --distance temporal
    with pytest.raises(SystemExit):
        edl_parser(maze="bottleneck").parse_args(["--distance", "temporal", "--start-curriculum", "0.5"])
