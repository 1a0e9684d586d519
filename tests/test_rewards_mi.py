"""MI rewards against hand-computed values, the Appendix A claims with perfect densities, and the model losses."""
import math

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from edl_torchrl.modules import GaussianSkillModel, SkillDiscriminator
from edl_torchrl.objectives import DiscriminatorLoss, SkillModelLoss
from edl_torchrl.rewards import ForwardMIReward, ReverseMIReward
from edl_torchrl.transforms import IntrinsicReward, SkillPrior


class FixedLogits(nn.Module):
    def __init__(self, logits):
        super().__init__()
        self.logits = logits

    def forward(self, state):
        return self.logits.expand(*state.shape[:-1], -1)


class FixedMeans(nn.Module):
    """A skill model with given means: log q(s'|z_k) = -||s' - mu_k||^2."""

    def __init__(self, means):
        super().__init__()
        self.mu = means

    def log_prob_all(self, next_state):
        return -(next_state.unsqueeze(-2) - self.mu).pow(2).sum(-1)


def _transitions(next_obs, skill_id):
    n = len(skill_id)
    return TensorDict({"skill_id": torch.as_tensor(skill_id),
                       "next": TensorDict(observation=torch.as_tensor(next_obs, dtype=torch.float32), batch_size=[n])},
                      batch_size=[n])


def test_reverse_mi_hand_computed():
    reward = ReverseMIReward(FixedLogits(torch.tensor([0.0, math.log(3.0)])), num_skills=2)
    td = _transitions([[0.0, 0.0], [1.0, 2.0]], [1, 0])
    r = reward(td)
    assert r.shape == (2, 1)
    assert torch.allclose(r.squeeze(-1), torch.tensor([math.log(0.75) + math.log(2), math.log(0.25) + math.log(2)]))
    # a non-uniform prior: -log p(z) replaces log K
    prior = SkillPrior(2, probs=[0.2, 0.8])
    reward = ReverseMIReward(FixedLogits(torch.tensor([0.0, math.log(3.0)])), num_skills=2, prior=prior)
    assert torch.allclose(reward(td).squeeze(-1), torch.tensor([math.log(0.75) - math.log(0.8), math.log(0.25) - math.log(0.2)]))
    with pytest.raises(ValueError, match="num_skills"):
        ReverseMIReward(FixedLogits(torch.zeros(2)), num_skills=3, prior=[0.5, 0.5])


def test_forward_mi_hand_computed_and_no_underflow_far_away():
    reward = ForwardMIReward(FixedMeans(torch.tensor([[0.0, 0.0], [1.0, 0.0]])), num_skills=2)
    td = _transitions([[0.0, 0.0], [0.0, 0.0], [30.0, 0.0], [30.0, 0.0]], [0, 1, 1, 0])
    r = reward(td).squeeze(-1)
    log2 = math.log(2)
    expected = torch.tensor([
        0.0 - math.log(1 + math.exp(-1)) + log2,
        -1.0 - math.log(1 + math.exp(-1)) + log2,
        log2 - math.log1p(math.exp(-59.0)),  # the reference's exp(): exp(-841) = 0 in float32 -> log(0) = -inf
        -59.0 + log2,
    ])
    assert torch.isfinite(r).all()
    assert torch.allclose(r, expected, atol=1e-4)
    # prior weighting of the mixture
    reward = ForwardMIReward(FixedMeans(torch.tensor([[0.0, 0.0], [1.0, 0.0]])), num_skills=2, prior=[0.25, 0.75])
    r0 = reward(_transitions([[0.0, 0.0]], [0])).item()
    assert abs(r0 - (0.0 - math.log(0.25 + 0.75 * math.exp(-1)))) < 1e-5
    with pytest.raises(TypeError, match="log_prob_all"):
        ForwardMIReward(nn.Linear(2, 2), num_skills=2)


def test_appendix_a_perfect_densities_both_forms():
    """Two skills on a 7x7 grid walking left / right from the centre tile (docs/reference.md §10)."""
    n_tiles, centre = 49, 24
    rho = torch.zeros(2, n_tiles)  # rho(s | z), 5 visits per skill
    rho[0, [24, 23, 22, 21, 25]] = 1.0  # west along the middle row, one step east too
    rho[1, [24, 25, 26, 27]] = 1.0  # east along the middle row
    rho[1, 25] = 2.0  # tile 25 is shared unequally (1 vs 2 visits); the centre equally
    rho = rho / rho.sum(-1, keepdim=True)
    states = torch.arange(n_tiles)
    visited = rho.sum(0) > 0
    # perfect posterior rho(z|s); unvisited tiles get the uniform posterior 1/2
    posterior = torch.where(visited, rho / rho.sum(0).clamp_min(1e-30), torch.full_like(rho, 0.5))
    reverse = ReverseMIReward(FixedLogits(torch.zeros(2)), num_skills=2)
    eps = 1e-8
    forward = ForwardMIReward(FixedMeans(torch.zeros(2, 2)), num_skills=2)
    for z in (0, 1):
        skill = torch.full((n_tiles,), z)
        with torch.no_grad():
            r_rev = reverse.reward_from(posterior.T.log(), skill).squeeze(-1)
            r_fwd = forward.reward_from((rho.T + eps).log(), skill).squeeze(-1)
        only_z = (rho[z] > 0) & (rho[1 - z] == 0)
        unseen = ~visited
        assert torch.allclose(r_rev[only_z], torch.full_like(r_rev[only_z], math.log(2)))
        assert torch.allclose(r_fwd[only_z], torch.full_like(r_fwd[only_z], math.log(2)), atol=1e-6)
        assert torch.equal(r_rev[unseen], torch.zeros_like(r_rev[unseen]))
        assert torch.allclose(r_fwd[unseen], torch.zeros_like(r_fwd[unseen]), atol=1e-6)
        assert abs(r_rev[centre].item()) < 1e-6 and abs(r_fwd[centre].item()) < 1e-6  # equally shared
        shared = math.log(2 * rho[z, 25] / rho[:, 25].sum())
        assert abs(r_rev[25].item() - shared) < 1e-5 and -math.inf < shared < math.log(2)
        # visited tiles: with a uniform p(z) the two forms agree (Bayes)
        assert torch.allclose(r_rev[visited & (rho[z] > 0)], r_fwd[visited & (rho[z] > 0)], atol=1e-5)
        # tiles only the other skill visits: the reverse form is -inf, the forward form very negative
        other_only = (rho[1 - z] > 0) & (rho[z] == 0)
        assert torch.isneginf(r_rev[other_only]).all() and (r_fwd[other_only] < -10).all()
        assert r_rev[torch.isfinite(r_rev)].max() <= math.log(2) + 1e-6


def test_models_through_intrinsic_reward_shapes():
    torch.manual_seed(0)
    disc, model = SkillDiscriminator(10), GaussianSkillModel(10)
    td = _transitions(torch.randn(6, 2), torch.arange(6))
    for reward in (ReverseMIReward(disc, 10), ForwardMIReward(model, 10)):
        out = IntrinsicReward(reward)(td.clone().set(("next", "reward"), torch.zeros(6, 1)))
        assert out["next", "reward"].shape == (6, 1)
        assert not out["next", "reward"].requires_grad
        assert (out["next", "reward"] <= math.log(10) + 1e-5).all()
    assert model.means().shape == (10, 2)
    assert torch.allclose(model.log_prob(td["next", "observation"], td["skill_id"]),
                          model.log_prob_all(td["next", "observation"]).gather(-1, td["skill_id"][:, None]).squeeze(-1))


def _clustered(k=4, n=256, seed=0):
    g = torch.Generator().manual_seed(seed)
    centres = torch.tensor([[0.0, 0.0], [4.0, 0.0], [0.0, -4.0], [4.0, -4.0]])[:k]
    z = torch.randint(0, k, (n,), generator=g)
    s = centres[z] + 0.3 * torch.randn(n, 2, generator=g)
    return _transitions(s, z), centres


@pytest.mark.parametrize("normalize", [False, True])
def test_discriminator_loss_learns_to_separate_skills(normalize):
    torch.manual_seed(0)
    td, _ = _clustered()
    disc = SkillDiscriminator(4, normalize_inputs=normalize)
    loss = DiscriminatorLoss(disc)
    opt = torch.optim.Adam(disc.parameters(), lr=1e-3, eps=1e-3)
    first = loss(td)
    for _ in range(150):
        out = loss(td)
        out["loss_discriminator"].backward()
        opt.step()
        opt.zero_grad()
    assert first["accuracy"] < 0.6
    assert out["accuracy"] > 0.95 and out["loss_discriminator"] < 0.3 * first["loss_discriminator"]
    reward = ReverseMIReward(disc, 4)(td)
    assert reward.mean() > 0.8 * math.log(4)


@pytest.mark.parametrize("normalize", [False, True])
def test_skill_model_loss_fits_skill_means(normalize):
    torch.manual_seed(0)
    td, centres = _clustered()
    model = GaussianSkillModel(4, normalize_inputs=normalize)
    loss = SkillModelLoss(model)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3, eps=1e-3)
    for _ in range(400):
        out = loss(td)
        out["loss_skill_model"].backward()
        opt.step()
        opt.zero_grad()
    assert torch.allclose(model.means(), centres, atol=0.25), model.means()
    if not normalize:
        assert out["mse"] < 0.3
    assert ForwardMIReward(model, 4)(td).mean() > 0.8 * math.log(4)
