"""Tests of edl_torchrl.eval: metrics on hand-made data, plots, and skill rollouts."""
import math

import matplotlib
import numpy as np
import pytest
import torch

from edl_torchrl.envs.maze import get_maze
from edl_torchrl.eval.metrics import (
    cell_coverage,
    final_state_spread,
    goal_success,
    max_state_entropy,
    mutual_information_estimate,
    skills_outside,
    state_entropy,
    visited_cells,
)
from edl_torchrl.eval.plots import (
    plot_centroids,
    plot_curves,
    plot_partition,
    plot_reward_landscapes,
    plot_skill_panels,
    plot_skills,
    plot_states,
    save_figure,
    skill_colors,
)


@pytest.fixture(scope="module")
def square():
    return get_maze("square")


# ---------------------------------------------------------------------------------------------- metrics
def test_cell_coverage_exact_fractions(square):
    cells = square.cells  # 17 cells
    assert cell_coverage(cells, square) == 1.0
    # 3 distinct cells entered (one twice, with an off-centre point), plus points outside the free space
    positions = torch.stack([cells[0], cells[0] + 0.3, cells[5], cells[16] - 0.4]).view(2, 1, 2, 2)
    outside = torch.tensor([[[[1.0, 0.0], [50.0, 50.0]]]])  # (1, 0) is a wall block of the square maze
    assert square.cell_index(outside.view(-1, 2)).tolist() == [-1, -1]
    assert cell_coverage(torch.cat([positions, outside.expand(1, 1, 2, 2)], dim=0), square) == pytest.approx(3 / 17)
    counts = visited_cells(positions, square)
    assert counts.shape == (17,) and counts[0] == 2 and counts.sum() == 4
    assert cell_coverage(outside, square) == 0.0
    with pytest.raises(ValueError, match=r"\[\.\.\., 2\]"):
        cell_coverage(torch.zeros(4, 3), square)


def test_final_state_spread_and_skills_outside():
    positions = torch.zeros(2, 4, 3, 2)
    # skill 0: all four rollouts end at (1, 1) -> spread 0; skill 1: ends at (+-1, 0), (0, +-1) -> spread 1
    positions[0, :, -1] = 1.0
    positions[1, :, -1] = torch.tensor([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    assert torch.allclose(final_state_spread(positions), torch.tensor([0.0, 1.0]))
    inside_unit_square = lambda s: (s.abs() < 0.5).all(dim=-1)
    assert skills_outside(positions, inside_unit_square).tolist() == [True, True]
    positions[1, :3, -1] = 0.0  # three of four rollouts of skill 1 end inside
    assert skills_outside(positions, inside_unit_square).tolist() == [True, False]
    with pytest.raises(ValueError, match="K, R, T"):
        final_state_spread(torch.zeros(4, 3, 2))


def test_mutual_information_estimate_separated_and_identical():
    num_skills, per_skill = 8, 500
    gen = torch.Generator().manual_seed(0)
    skill_ids = torch.arange(num_skills).repeat_interleave(per_skill)
    separated = torch.stack([skill_ids * 2.0, -skill_ids * 1.0], dim=-1) + 0.3 * torch.rand(len(skill_ids), 2, generator=gen)
    result = mutual_information_estimate(separated, skill_ids, num_skills, seed=0)
    assert result["log_k"] == pytest.approx(math.log(num_skills))
    assert result["mi"] > 0.95 * math.log(num_skills) and result["accuracy"] > 0.99
    identical = torch.rand(len(skill_ids), 2, generator=gen) * 4
    result = mutual_information_estimate(identical, skill_ids, num_skills, seed=0)
    assert result["mi"] < 0.05 * math.log(num_skills) and result["accuracy"] < 0.25
    again = mutual_information_estimate(identical, skill_ids, num_skills, seed=0)
    assert again == result  # deterministic given the seed
    with pytest.raises(ValueError, match="skill_ids"):
        mutual_information_estimate(identical, skill_ids[:-1], num_skills)
    with pytest.raises(ValueError, match="range"):
        mutual_information_estimate(identical, skill_ids, num_skills - 1)


def test_state_entropy_uniform_is_near_max(square):
    gen = torch.Generator().manual_seed(0)
    uniform = square.sample_uniform(100_000, generator=gen)
    top = max_state_entropy(square, bins_per_cell=4)
    assert top == pytest.approx(math.log(17 * 16))
    assert state_entropy(uniform, square, bins_per_cell=4) == pytest.approx(top, abs=0.01)
    # all states in one cell's one bin -> 0; spread over 2 cells' full area -> log(2 * 16)
    assert state_entropy(square.cells[:1].expand(100, 2), square) == pytest.approx(0.0)
    two_cells = torch.cat([uniform[square.cell_index(uniform) == 0], uniform[square.cell_index(uniform) == 3]])
    assert state_entropy(two_cells, square) == pytest.approx(math.log(32), abs=0.02)


# ------------------------------------------------------------------------------------------------ plots
def test_skill_colors_follow_the_paper():
    """tab10 up to 10 skills (skill 0 blue, 1 orange, as the paper's figures), tab20 up to 20, then viridis."""
    ten = skill_colors(10)
    assert np.allclose(ten[0, :3], [0x1F / 255, 0x77 / 255, 0xB4 / 255]) and np.allclose(ten[1, :3], [1.0, 0x7F / 255, 0x0E / 255])
    assert np.allclose(skill_colors(4), ten[:4])  # fewer skills: the same first colours
    twelve = skill_colors(12)
    assert np.allclose(twelve[0, :3], ten[0, :3]) and np.allclose(twelve[1, :3], [0xAE / 255, 0xC7 / 255, 0xE8 / 255])
    assert len({tuple(c) for c in skill_colors(20).round(4).tolist()}) == 20  # all distinct
    thirty = skill_colors(30)
    assert thirty.shape == (30, 4) and np.allclose(thirty[[0, -1]], matplotlib.colormaps["viridis"]([0.0, 1.0]))
    with pytest.raises(ValueError, match="num_skills"):
        skill_colors(0)


def test_plots_write_files(tmp_path, square):
    gen = torch.Generator().manual_seed(0)
    positions = square.cells[torch.randint(17, (3, 4, 6), generator=gen)]
    positions[:, :, 0] = torch.tensor([0.0, -0.5])
    ax = plot_skills(square, positions)
    assert ax.get_xlim() == (-0.5, 4.5) and ax.get_ylim() == (-4.5, 0.5)
    assert len(ax.collections[-1].get_segments()) == 12  # one line per rollout
    assert ax.lines[-1].get_markersize() == 8  # the shared start as a black dot
    files = [save_figure(ax.figure, tmp_path / "skills.png")]
    files.append(save_figure(plot_skill_panels(square, {"a": positions, "b": positions}), tmp_path / "panels.png"))
    files.append(save_figure(plot_states(square, positions), tmp_path / "states.png"))
    centroids = square.cells[:5]
    reward = lambda s, k: -((s - centroids[k]) ** 2).sum(-1)
    fig = plot_reward_landscapes(square, reward, 5, positions=positions.repeat(2, 1, 1, 1), mark_max=True)
    files.append(save_figure(fig, tmp_path / "landscape.png"))
    files.append(save_figure(plot_curves({"ret": [1.0, None, 3.0], "env_steps": [10, 20, 30]}, x_key="env_steps"),
                             tmp_path / "curves.png"))
    files.append(save_figure(plot_centroids(square, centroids), tmp_path / "centroids.png"))
    assign = lambda s: torch.cdist(s, centroids).argmin(-1)
    files.append(save_figure(plot_partition(square, assign, 5, num_states=2000, generator=gen, centroids=centroids),
                             tmp_path / "partition.png"))
    for path in files:
        assert path.stat().st_size > 1000
    with pytest.raises(KeyError, match="available"):
        plot_curves({"ret": [1.0]}, keys=["loss"])
    with pytest.raises(ValueError, match="one row per skill"):
        plot_skills(square, positions, colors=skill_colors(2))


# --------------------------------------------------------------------------------------------- rollouts
from tensordict.nn import TensorDictModule  # noqa: E402
from torch import nn  # noqa: E402
from torchrl.envs import Compose, RewardSum, StepCounter, TransformedEnv  # noqa: E402

from edl_torchrl.envs import PointMazeEnv  # noqa: E402
from edl_torchrl.eval.rollouts import SkillRollouts, rollout_skills  # noqa: E402
from edl_torchrl.transforms import SkillPrior  # noqa: E402

# skill k moves by DIRECTIONS[k] every step (one-hot skill @ DIRECTIONS)
DIRECTIONS = torch.tensor([[0.05, 0.0], [-0.05, 0.0], [0.0, 0.05], [0.0, -0.05]])


class _FixedActions(nn.Module):
    def forward(self, skill):
        return skill @ DIRECTIONS


def _template(num_envs=3, embedding=None):
    return TransformedEnv(
        PointMazeEnv("bottleneck", num_envs=num_envs, seed=0),
        Compose(SkillPrior(4, embedding=embedding, seed=0), StepCounter(), RewardSum()),
    )


def test_rollouts_force_skills_and_fixed_start():
    policy = TensorDictModule(_FixedActions(), in_keys=["skill"], out_keys=["action"])
    template = _template()
    result = rollout_skills(policy, template, rollouts_per_skill=5, start_state=[2.0, 2.0], max_steps=10, seed=0)
    assert isinstance(result, SkillRollouts)
    assert result.positions.shape == (4, 5, 11, 2) and result.skill_ids.tolist() == [0, 1, 2, 3]
    assert (result.data["skill_id"] == torch.arange(4).view(4, 1, 1)).all()
    assert torch.allclose(result.positions[:, :, 0], torch.tensor([2.0, 2.0]).expand(4, 5, 2))
    expected_final = torch.tensor([2.0, 2.0]) + 10 * DIRECTIONS
    assert torch.allclose(result.final_states, expected_final.unsqueeze(1).expand(4, 5, 2), atol=1e-5)
    assert torch.allclose(result.final_spread(), torch.zeros(4), atol=1e-5)
    assert result.returns is None
    # only 1 cell visited: (2, 2) +- 0.5 stays in the cell
    assert result.coverage(template.base_env.maze) == pytest.approx(1 / 100)
    # the template env was only read: its batch size and prior are unchanged
    assert template.batch_size == (3,)
    summary = result.to_dict(template.base_env.maze, inside=lambda s: (s < 4.5).all(-1))
    assert summary["cell_coverage"] == pytest.approx(0.01) and summary["skills_outside"] == 0

    subset = rollout_skills(policy, template, rollouts_per_skill=2, skill_ids=[3, 1], start_state="center", max_steps=4)
    assert subset.skill_ids.tolist() == [3, 1]
    assert torch.allclose(subset.final_states[:, 0], 4 * DIRECTIONS[[3, 1]], atol=1e-6)  # from the centre (0, 0)
    # a factory env works the same; episodes shorter than max_steps are reported
    factory = lambda n: TransformedEnv(PointMazeEnv("bottleneck", num_envs=n, max_steps=3), SkillPrior(4))
    with pytest.warns(RuntimeWarning, match="ended before max_steps"):
        short = rollout_skills(policy, factory, skill_ids=[0], rollouts_per_skill=2, start_state=[2.0, 2.0], max_steps=5)
    assert short.positions.shape == (1, 2, 6, 2)
    with pytest.raises(ValueError, match="factory"):
        rollout_skills(policy, factory)
    with pytest.raises(ValueError, match=r"\[0, 4\)"):
        rollout_skills(policy, template, skill_ids=[4])
    with pytest.raises(ValueError, match="exploration"):
        rollout_skills(policy, template, exploration="greedy")


def test_rollouts_blended_skill_vectors_and_returns():
    policy = TensorDictModule(_FixedActions(), in_keys=["skill"], out_keys=["action"])
    template = _template()
    blend = 0.5 * (torch.eye(4)[0] + torch.eye(4)[2])  # half right, half up
    result = rollout_skills(policy, template, rollouts_per_skill=3, skill_vectors=blend[None], start_state=[2.0, 2.0],
                            max_steps=8, reward=lambda td: td["next", "observation"][..., :1])
    assert torch.allclose(result.final_states[0], torch.tensor([2.2, 2.2]).expand(3, 2), atol=1e-5)
    # return = sum over steps of the next x position: sum_{t=1..8} (2 + 0.025 t)
    assert torch.allclose(result.returns, torch.full((1, 3), 16 + 0.025 * 36), atol=1e-4)
    assert torch.allclose(result.skill_vectors, blend[None])


def test_rollouts_random_policy_sampled_starts_and_mi(tmp_path):
    from edl_torchrl.modules.actors import make_beta_actor

    torch.manual_seed(0)
    actor = make_beta_actor(2, 4)
    template = _template()
    a = rollout_skills(actor, template, rollouts_per_skill=6, max_steps=12, seed=3)
    b = rollout_skills(actor, template, rollouts_per_skill=6, max_steps=12, seed=3)
    assert torch.equal(a.positions, b.positions)  # same seed, same rollouts
    starts = a.positions[:, :, 0].reshape(-1, 2)
    assert (starts.abs() <= 0.5).all() and starts.unique(dim=0).shape[0] == 24  # sampled in the start cell
    assert a.final_spread().min() > 0  # stochastic actions
    # an untrained policy's skills are indistinguishable: MI near 0
    assert a.mutual_information()["mi"] < 0.2 * math.log(4)
    path = a.save(tmp_path / "rollouts.pt")
    assert torch.equal(SkillRollouts.load(path).positions, a.positions)


def test_rollouts_with_codebook_embedding_and_deterministic_actions():
    from edl_torchrl.modules.actors import make_beta_actor

    codebook = torch.tensor([[1.0, 0.0, 0.5], [0.0, 1.0, -0.5], [0.3, 0.3, 0.3], [-1.0, 0.0, 0.0]])
    template = _template(embedding=codebook)
    torch.manual_seed(0)
    actor = make_beta_actor(2, 3)
    result = rollout_skills(actor, template, rollouts_per_skill=4, start_state=[2.0, 2.0], max_steps=6,
                            exploration="mode", seed=0)
    assert torch.equal(result.data["skill"][:, :, 0], codebook[:, None].expand(4, 4, 3))
    assert torch.allclose(result.skill_vectors, codebook)
    # the Beta mode is deterministic: the R rollouts of a skill coincide (no wall is hit from (2, 2))
    assert torch.allclose(result.final_spread(), torch.zeros(4), atol=1e-5)
    assert (result.final_states[:, 0] - result.final_states[0, 0]).abs().sum() > 0  # skills differ
    with pytest.raises(ValueError, match="D=3"):
        rollout_skills(actor, template, skill_vectors=torch.zeros(2, 4))


def test_goal_success_counts_final_states_within_the_radius():
    positions = torch.zeros(2, 4, 3, 2)
    goals = torch.tensor([[1.0, 1.0], [-2.0, 0.0]])
    positions[0, :, -1] = torch.tensor([[1.0, 1.1], [1.1, 1.0], [1.2, 1.0], [0.0, 0.0]])  # 0.1, 0.1, 0.2, far
    positions[1, :, -1] = goals[1]
    positions[1, 0, -2] = 5.0  # only the final state counts
    assert goal_success(positions, goals, 0.15).tolist() == [0.5, 1.0]
    assert goal_success(positions, goals, 0.25).tolist() == [0.75, 1.0]
    with pytest.raises(ValueError, match="goals must have shape"):
        goal_success(positions, goals[:1], 0.15)
