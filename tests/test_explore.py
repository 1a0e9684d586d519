"""Explore stage: oracle sampler and the states artifact (SMM end-to-end tests live in test_smm.py)."""
import pytest
import torch
from tensordict import TensorDict

from edl_torchrl.stages.exploration import explore_oracle, load_states, save_states


def _square_maze():
    envs = pytest.importorskip("edl_torchrl.envs")
    return envs.get_maze("square")


def test_oracle_states_lie_in_free_cells_and_are_seeded():
    maze = _square_maze()
    states = explore_oracle(maze, num_samples=2048, generator=torch.Generator().manual_seed(0))
    assert states.batch_size == torch.Size([2048])
    assert states["observation"].shape == (2048, 2)
    assert (maze.cell_index(states["observation"]) >= 0).all()
    again = explore_oracle(maze, num_samples=2048, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(states["observation"], again["observation"])
    # uniform over 17 unit cells: every cell is hit when drawing 2048 states
    hit = torch.unique(maze.cell_index(states["observation"]))
    assert hit.numel() == maze.cells.shape[0]


def test_oracle_predicate_restricts_the_prior():
    maze = _square_maze()
    states = explore_oracle(maze, 512, predicate=lambda s: s[:, 0] > 2.0,
                            generator=torch.Generator().manual_seed(1))
    assert states.batch_size == torch.Size([512])
    assert (states["observation"][:, 0] > 2.0).all()


def test_oracle_rejects_bad_sizes():
    with pytest.raises(ValueError, match="num_samples"):
        explore_oracle(object(), num_samples=0)


def test_states_artifact_round_trip(tmp_path):
    states = TensorDict(observation=torch.randn(64, 2), skill_id=torch.arange(64) % 4, batch_size=[64])
    path = save_states(states, tmp_path / "states")
    save_states(states, path)  # overwriting an artifact is allowed
    loaded = load_states(path)
    torch.testing.assert_close(loaded["observation"], states["observation"])
    torch.testing.assert_close(loaded["skill_id"], states["skill_id"])
    with pytest.raises(ValueError, match="observation"):
        save_states(TensorDict(x=torch.zeros(3), batch_size=[3]), tmp_path / "bad")
    with pytest.raises(FileNotFoundError):
        load_states(tmp_path / "missing")
