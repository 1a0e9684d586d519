"""ScaledBeta policy: init statistics (§12), summed log-prob, entropy, bounds, and use inside PPO losses."""
import math

import pytest
import torch
from tensordict import TensorDict
from torch import distributions as D
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import ClipPPOLoss, KLPENPPOLoss

from edl_torchrl.modules import BetaConcentrations, ScaledBeta, make_beta_actor, make_value_critic


def _batch(n=512, k=10, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.rand(n, 2, generator=g) * 5 - torch.tensor([0.5, 4.5])
    skill = torch.nn.functional.one_hot(torch.randint(0, k, (n,), generator=g), k).float()
    return TensorDict(observation=obs, skill=skill, batch_size=[n])


def test_init_concentrations_and_action_std_match_reference():
    torch.manual_seed(0)
    actor = make_beta_actor(2, 10)
    td = _batch()
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        out = actor(td)
    alpha, beta = out["concentration1"], out["concentration0"]
    assert abs(alpha.mean().item() - 1.743) < 0.1 and abs(beta.mean().item() - 1.743) < 0.1
    assert (alpha > 1.05).all() and (beta > 1.05).all()
    std = out["action"].std(0)
    assert torch.all((std - 0.45).abs() < 0.04), std
    assert out["action"].abs().max() <= 0.95
    assert out["action_log_prob"].shape == (512,)
    assert abs(BetaConcentrations()(torch.zeros(1, 4))[0].mean().item() - (math.log(2) + 1.05)) < 1e-6


def test_log_prob_is_summed_change_of_variables_and_entropy_is_analytic():
    alpha = torch.tensor([[1.5, 3.0], [2.0, 1.2]])
    beta = torch.tensor([[2.5, 1.1], [1.7, 4.0]])
    dist = ScaledBeta(alpha, beta)
    action = torch.tensor([[0.3, -0.7], [-0.1, 0.9]])
    unit = (action + 0.95) / 1.9
    expected = D.Beta(alpha, beta).log_prob(unit).sum(-1) - 2 * math.log(1.9)
    assert dist.log_prob(action).shape == (2,)
    assert torch.allclose(dist.log_prob(action), expected, atol=1e-5)
    samples = dist.sample((40000,))
    assert samples.shape == (40000, 2, 2) and samples.abs().max() <= 0.95
    mc_entropy = -dist.log_prob(samples).mean(0)
    assert torch.allclose(dist.entropy(), mc_entropy, atol=0.03)
    assert torch.allclose(samples.mean(0), dist.mean, atol=0.02)
    assert torch.allclose(dist.mode, -0.95 + 1.9 * (alpha - 1) / (alpha + beta - 2))
    assert dist.rsample().requires_grad is False  # no grad inputs here
    with pytest.raises(ValueError, match="high > low"):
        ScaledBeta(alpha, beta, low=1.0, high=-1.0)


def test_deterministic_action_is_the_mean_inside_bounds():
    actor = make_beta_actor(2, 10)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        out = actor(_batch(64))
    dist = actor.get_dist(out)
    assert torch.allclose(out["action"], dist.mean)
    assert out["action"].abs().max() < 0.95


@pytest.mark.parametrize("loss_cls", [ClipPPOLoss, KLPENPPOLoss])
def test_ppo_losses_see_one_ratio_per_sample_and_improve_objective(loss_cls):
    torch.manual_seed(0)
    actor = make_beta_actor(2, 10)
    critic = make_value_critic(12)
    td = _batch(256)
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        actor(td)
    # advantage: favour actions with positive first coordinate
    td["advantage"] = td["action"][:, :1].sign()
    td["value_target"] = torch.zeros(256, 1)
    loss = loss_cls(actor, critic, entropy_coeff=0.0, normalize_advantage=False)
    assert actor.get_dist(td.clone()).log_prob(td["action"]).shape == (256,)
    loss_none = loss_cls(actor, critic, entropy_coeff=0.0, normalize_advantage=False, reduction="none")
    assert loss_none(td.clone())["loss_objective"].numel() == 256  # one clipped ratio per sample (a plain Beta: 512)
    opt = torch.optim.Adam(loss.parameters(), lr=3e-3)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        before = actor(td.clone())["action"][:, 0].mean()
    for _ in range(30):
        out = loss(td.clone())
        (out["loss_objective"] + out["loss_critic"]).backward()
        opt.step()
        opt.zero_grad()
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        after = actor(td.clone())["action"][:, 0].mean()
    assert after > before + 0.02


def test_written_out_density_and_entropy_match_torch_beta():
    g = torch.Generator().manual_seed(0)
    alpha = 1.05 + 3 * torch.rand(64, 2, generator=g)
    beta = 1.05 + 3 * torch.rand(64, 2, generator=g)
    dist = ScaledBeta(alpha, beta, low=-2.0, high=0.5)
    reference = D.Independent(D.Beta(alpha, beta), 1)
    action = dist.sample()
    unit = (action + 2.0) / 2.5
    assert torch.allclose(dist.log_prob(action), reference.log_prob(unit) - 2 * math.log(2.5), atol=1e-4)
    assert torch.allclose(dist.entropy(), reference.entropy() + 2 * math.log(2.5), atol=1e-4)
    tensor_bounds = ScaledBeta(alpha, beta, low=torch.tensor([-2.0, -2.0]), high=torch.tensor([0.5, 0.5]))
    assert torch.allclose(tensor_bounds.log_prob(action), dist.log_prob(action), atol=1e-5)
