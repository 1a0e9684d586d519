"""VQ-VAE module and loss (docs/reference.md §4.4)."""
import math

import pytest
import torch
from tensordict import TensorDict

from edl_torchrl.modules.vqvae import VQVAE, DatasetNormalizer
from edl_torchrl.objectives.vqvae import VQVAELoss


def _gen(seed=0):
    return torch.Generator().manual_seed(seed)


def test_dataset_normalizer_unbiased_std_and_clamp():
    data = torch.tensor([[0.0, 1.0], [2.0, 3.0], [4.0, 8.0]])
    norm = DatasetNormalizer(2).fit(data)
    torch.testing.assert_close(norm.mean, torch.tensor([2.0, 4.0]))
    torch.testing.assert_close(norm.std, data.std(0))  # unbiased
    assert norm.std[0].item() == pytest.approx(2.0)
    far = torch.tensor([[100.0, -100.0]])
    assert norm(far).tolist() == [[5.0, -5.0]]
    x = torch.randn(7, 2)
    torch.testing.assert_close(norm.denormalize(norm(x)), x)
    with pytest.raises(ValueError, match="zero variance"):
        DatasetNormalizer(2).fit(torch.ones(4, 2))
    with pytest.raises(ValueError):
        DatasetNormalizer(2).fit(torch.ones(4, 3))


def test_architecture_and_initialisation():
    vq = VQVAE(generator=_gen())
    assert [m.out_features for m in vq.encoder if isinstance(m, torch.nn.Linear)] == [128, 128, 16]
    assert [m.out_features for m in vq.decoder if isinstance(m, torch.nn.Linear)] == [128, 128, 2]
    assert vq.codebook.shape == (10, 16)
    assert vq.codebook.abs().max() <= 0.1
    for m in (*vq.encoder, *vq.decoder):
        if isinstance(m, torch.nn.Linear):
            assert torch.all(m.bias == 0)
            bound = math.sqrt(6.0 / (m.in_features + m.out_features))
            assert m.weight.abs().max() <= bound
    # same generator seed -> same weights, without touching the global RNG
    state = torch.get_rng_state()
    other = VQVAE(generator=_gen())
    assert torch.equal(torch.get_rng_state(), state)
    for a, b in zip(vq.parameters(), other.parameters()):
        assert torch.equal(a, b)


def test_straight_through_estimator_gradients():
    vq = VQVAE(generator=_gen()).fit_normalizer(torch.randn(64, 2, generator=_gen(1)))
    states = torch.randn(32, 2, generator=_gen(2))
    out = vq(states)
    # forward: the decoder reads exactly the selected code
    torch.testing.assert_close(out.reconstruction, vq.decode(vq.codebook[out.code]))
    # backward of the reconstruction alone: encoder and decoder get gradients, the codebook none
    (states - out.reconstruction).pow(2).sum(-1).mean().backward()
    assert vq.codebook.grad is None or torch.all(vq.codebook.grad == 0)
    assert vq.encoder[0].weight.grad.abs().sum() > 0
    assert vq.decoder[0].weight.grad.abs().sum() > 0


def test_loss_terms_match_hand_computation():
    vq = VQVAE(generator=_gen()).fit_normalizer(torch.randn(64, 2, generator=_gen(1)))
    loss = VQVAELoss(vq, beta=1.5)
    states = torch.randn(16, 2, generator=_gen(3))
    out = loss(TensorDict(observation=states, batch_size=[16]))
    z_e = vq.encode(states)
    dist = torch.cdist(z_e, vq.codebook).pow(2)
    code = dist.argmin(-1)
    e = vq.codebook[code]
    recon = vq.normalizer.denormalize(vq.decoder(e))
    torch.testing.assert_close(out["loss_reconstruction"], (states - recon).pow(2).sum(-1).mean())
    torch.testing.assert_close(out["loss_codebook"], (e - z_e).pow(2).sum(-1).mean())
    torch.testing.assert_close(out["loss_commitment"], 1.5 * (e - z_e).pow(2).sum(-1).mean())
    assert 1 <= out["num_codes_used"].item() <= 10
    # only the codebook term reaches the codebook
    vq.zero_grad()
    out["loss_codebook"].backward()
    assert vq.codebook.grad.abs().sum() > 0 and vq.encoder[0].weight.grad is None
    loss.set_keys(observation="state")
    assert loss.in_keys == ["state"]
    with pytest.raises(ValueError):
        VQVAELoss(vq, beta=-1.0)


def test_skill_utilities():
    vq = VQVAE(codebook_size=4, generator=_gen()).fit_normalizer(torch.randn(64, 2, generator=_gen(1)))
    states = torch.randn(50, 2, generator=_gen(4))
    centroids = vq.centroids()
    assert centroids.shape == (4, 2)
    torch.testing.assert_close(centroids, vq.normalizer.denormalize(vq.decoder(vq.codebook)))
    codes = vq.assign(states)
    post = vq.posterior(states)
    assert post.shape == (50, 4) and torch.equal(post.argmax(-1), codes) and torch.all(post.sum(-1) == 1)
    logq = vq.log_q_s_given_z(states, 2)
    torch.testing.assert_close(logq, -(states - centroids[2]).pow(2).sum(-1))
    usage = vq.code_usage(states)
    assert usage.sum() == 50 and torch.equal(usage, torch.bincount(codes, minlength=4))
    assert torch.equal(vq.dead_codes(states), (usage == 0).nonzero().flatten())


def test_dead_code_restart():
    vq = VQVAE(codebook_size=3, generator=_gen()).fit_normalizer(torch.randn(64, 2, generator=_gen(1)))
    states = torch.randn(40, 2, generator=_gen(5))
    with torch.no_grad():
        vq.codebook[1:] = 1e3  # codes 1 and 2 can never be nearest
    assert vq.dead_codes(states).tolist() == [1, 2]
    restarted = vq.restart_dead_codes(states, generator=_gen(6))
    assert restarted.tolist() == [1, 2]
    assert vq.codebook.abs().max() < 1e3  # moved onto encodings of training states


def test_training_on_square_oracle_reaches_low_loss_with_all_codes():
    """A short fit on square-maze oracle states: loss falls well below its start, every code is used."""
    from edl_torchrl.envs import get_maze
    from edl_torchrl.stages.discovery import DiscoverConfig, discover

    maze = get_maze("square")
    states = maze.sample_uniform(4096, generator=_gen(0))
    # 4k steps at a 5x larger lr stands in for the reference's 50k steps at 2e-4
    config = DiscoverConfig(num_iterations=4000, lr=1e-3)
    artifact = discover(states, config, seed=0, progress=False)
    first = sum(artifact.loss_curve[:50]) / 50
    assert artifact.final_loss < 1.6 < first
    assert artifact.dead_codes == []
    # centroids lie inside the maze's free space and are spread out
    centroids = artifact.centroids()
    assert torch.all(maze.cell_index(centroids) >= 0)
    assert torch.pdist(centroids).min() > 0.3
