"""Discover stage: state sources, artifact save/load, figures, resume after an interruption."""
import dataclasses

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer

import edl_torchrl.utils.checkpoint as checkpoint_module
from edl_torchrl.stages.discovery import DiscoverArtifact, DiscoverConfig, as_states, discover

TINY = DiscoverConfig(num_iterations=60, batch_size=32, hidden_sizes=(16, 16), code_size=4, codebook_size=3)


def _states(n=200, seed=0):
    return torch.rand(n, 2, generator=torch.Generator().manual_seed(seed)) * 4


def test_as_states_accepts_every_explore_source(tmp_path):
    states = _states()
    assert torch.equal(as_states(states), states)
    assert torch.equal(as_states(TensorDict(observation=states, batch_size=[200])), states)
    # next states win over states (the reference trains on the SMM buffer's next_state)
    td = TensorDict(observation=states, next=TensorDict(observation=states + 1, batch_size=[200]), batch_size=[200])
    assert torch.equal(as_states(td), states + 1)
    rb = ReplayBuffer(storage=LazyTensorStorage(500))
    rb.extend(td)
    assert torch.equal(as_states(rb), states + 1)
    TensorDict(observation=states, batch_size=[200]).memmap(prefix=tmp_path / "states")
    assert torch.equal(as_states(tmp_path / "states"), states)
    torch.save(states, tmp_path / "states.pt")
    assert torch.equal(as_states(str(tmp_path / "states.pt")), states)
    # time-batched [B, T, 2] collections are flattened
    assert as_states(states.reshape(20, 10, 2)).shape == (200, 2)
    with pytest.raises(TypeError, match="ReplayBuffer"):
        as_states([[0.0, 1.0]])
    with pytest.raises(ValueError, match="observation"):
        as_states(TensorDict(pos=states, batch_size=[200]))
    with pytest.raises(FileNotFoundError):
        as_states(tmp_path / "missing")
    with pytest.raises(ValueError, match="NaN"):
        as_states(torch.full((4, 2), float("nan")))


def test_discover_saves_and_reloads_artifact(tmp_path):
    from edl_torchrl.envs import get_maze

    maze = get_maze("square")
    states = maze.sample_uniform(300, generator=torch.Generator().manual_seed(0))
    artifact = discover(states, TINY, run_dir=tmp_path, seed=1, maze=maze, progress=False)
    for name in ("vqvae.pt", "loss.json", "summary.json", "centroids.png", "partition.png"):
        assert (tmp_path / name).exists(), name
    assert not (tmp_path / "checkpoint.pt").exists()
    assert len(artifact.loss_curve) == TINY.num_iterations
    assert sum(artifact.code_usage) == 300
    loaded = DiscoverArtifact.load(tmp_path)
    torch.testing.assert_close(loaded.centroids(), artifact.centroids())
    assert loaded.loss_curve == pytest.approx(artifact.loss_curve)
    assert loaded.config == TINY
    assert not any(p.requires_grad for p in loaded.vqvae.parameters())
    # a finished run_dir is returned as is, without training again; one of other settings is refused
    again = discover(states, TINY, run_dir=tmp_path, seed=1, progress=False)
    torch.testing.assert_close(again.centroids(), artifact.centroids())
    with pytest.raises(ValueError, match=r"other settings \(seed 1 -> 99\)"):
        discover(states, TINY, run_dir=tmp_path, seed=99, progress=False)
    with pytest.raises(ValueError, match="num_iterations"):
        discover(states, dataclasses.replace(TINY, num_iterations=TINY.num_iterations + 1), run_dir=tmp_path, seed=1,
                 progress=False)
    # skill prior over the codes in use, conditioned on the codebook
    prior = artifact.skill_prior(seed=0)
    assert torch.allclose(prior.embedding, artifact.codebook())
    assert torch.allclose(prior.probs.sum(), torch.tensor(1.0))


def test_same_seed_same_fit_and_dead_code_probs():
    states = _states()
    a = discover(states, TINY, seed=3, progress=False)
    b = discover(states, TINY, seed=3, progress=False)
    assert a.loss_curve == b.loss_curve
    a.code_usage = [5, 0, 7]
    assert a.dead_codes == [1] and a.used_codes == [0, 2]
    torch.testing.assert_close(a.skill_probs(), torch.tensor([0.5, 0.0, 0.5]))
    torch.testing.assert_close(a.skill_probs(only_used=False), torch.full((3,), 1 / 3))


def test_resume_after_interruption_loses_nothing(tmp_path, monkeypatch):
    states = _states()
    config = DiscoverConfig(**{**TINY.__dict__, "num_iterations": 90, "checkpoint_every": 30})
    reference = discover(states, config, seed=5, progress=False)

    original = checkpoint_module.save_checkpoint
    calls = []

    def save_then_crash(*args, **kwargs):
        original(*args, **kwargs)
        calls.append(kwargs["iteration"])
        if len(calls) == 2:
            raise KeyboardInterrupt  # killed right after the checkpoint at iteration 60

    monkeypatch.setattr(checkpoint_module, "save_checkpoint", save_then_crash)
    with pytest.raises(KeyboardInterrupt):
        discover(states, config, run_dir=tmp_path, seed=5, progress=False)
    assert calls == [30, 60] and (tmp_path / "checkpoint.pt").exists()
    assert not (tmp_path / "vqvae.pt").exists()
    monkeypatch.setattr(checkpoint_module, "save_checkpoint", original)
    resumed = discover(states, config, run_dir=tmp_path, seed=5, progress=False)
    assert resumed.loss_curve == reference.loss_curve
    for p, q in zip(resumed.vqvae.parameters(), reference.vqvae.parameters()):
        assert torch.equal(p, q)


def test_bad_config():
    with pytest.raises(ValueError):
        discover(_states(), DiscoverConfig(num_iterations=0), progress=False)


def test_kmeans_finds_separated_clusters_with_goals_on_explored_states():
    from edl_torchrl.stages import discover_kmeans

    generator = torch.Generator().manual_seed(0)
    means = torch.tensor([[0.0, 0.0], [6.0, 0.0], [0.0, 6.0]])
    states = (means.repeat_interleave(200, 0) + 0.3 * torch.randn(600, 2, generator=generator))
    layout = discover_kmeans(states, TINY, seed=4, progress=False)
    order = torch.cdist(means, layout.goals).argmin(-1)
    assert sorted(order.tolist()) == [0, 1, 2]  # one goal per cluster
    assert (layout.goals[order] - means).norm(dim=-1).max() < 0.3
    assert sorted(layout.code_usage) == [200, 200, 200] and layout.dead_codes == []
    assert all(bool((states == goal).all(-1).any()) for goal in layout.goals)  # every goal is an explored state
    assert layout.codebook().shape == (3, TINY.code_size)
    again = discover_kmeans(states, TINY, seed=4, progress=False)
    assert torch.equal(again.goals, layout.goals) and torch.equal(again.codebook(), layout.codebook())


def test_every_layout_declares_the_skill_layout_contract(tmp_path):
    from edl_torchrl.cli import check_args
    from edl_torchrl.envs import get_maze
    from edl_torchrl.stages import (DISCOVERY_METHODS, FixedCentroids, MovedGoals, SkillLayout, discover_kmeans,
                                    discovery_method, explore_oracle)

    maze = get_maze("square")
    states = explore_oracle(maze, 256, generator=torch.Generator().manual_seed(0))
    fixed = FixedCentroids(goals=torch.zeros(3, 2), skill_vectors=torch.zeros(3, 4))
    layouts = [discover(states, TINY, seed=0, progress=False), fixed, MovedGoals(fixed, torch.ones(3, 2), []),
               discover_kmeans(states, TINY, run_dir=tmp_path / "km", seed=0, progress=False)]
    assert all(isinstance(layout, SkillLayout) for layout in layouts)
    assert not isinstance(object(), SkillLayout)
    loaded = discovery_method("kmeans").load(tmp_path / "km", "cpu")
    assert torch.equal(loaded.goals, layouts[-1].goals) and loaded.code_usage == layouts[-1].code_usage
    # the recipes' --discover takes every registered name
    assert list(DISCOVERY_METHODS) == ["vqvae", "kmeans"]
    assert [check_args("edl", ["--discover", name]).discover for name in DISCOVERY_METHODS] == ["vqvae", "kmeans"]
    with pytest.raises(ValueError, match="unknown discovery method 'spectral'; known: vqvae, kmeans"):
        discovery_method("spectral")
