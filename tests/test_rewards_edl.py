"""EDL reward formulas against hand-computed values (docs/reference.md §4.4-§4.6)."""
import math

import pytest
import torch
from tensordict import TensorDict

from edl_torchrl.modules.vqvae import VQVAE
from edl_torchrl.rewards.edl import (
    EDLDenseReward,
    EDLLogLikelihoodReward,
    EDLPosteriorReward,
    EDLSiblingRivalryReward,
)
from edl_torchrl.rewards.specs import EDL_REWARDS, make_edl_reward, reward_help

CENTROIDS = torch.tensor([[0.0, 0.0], [3.0, 4.0]])


def _transitions(next_obs, skill_id, **extra):
    next_obs = torch.as_tensor(next_obs, dtype=torch.float32)
    n = next_obs.shape[0]
    nxt = {"observation": next_obs}
    nxt.update({k: v for k, v in extra.pop("next", {}).items()})
    return TensorDict(skill_id=torch.as_tensor(skill_id), next=TensorDict(nxt, batch_size=[n]), batch_size=[n], **extra)


def test_dense_reward_success_bonus_minus_l2_distance():
    td = _transitions([[0.1, 0.0], [0.0, 0.2], [3.0, 0.0], [3.0, 4.0]], [0, 0, 1, 1])
    reward = EDLDenseReward(CENTROIDS)(td)
    assert reward.shape == (4, 1)
    # d = 0.1 (success), 0.2 (no), 4.0 (no), 0 (success)
    torch.testing.assert_close(reward.squeeze(-1), torch.tensor([1 - 0.1, -0.2, -4.0, 1.0]))
    # the radius is inclusive (d <= 0.15): 0.125 = 1/8 is exact in float32
    td = _transitions([[0.125, 0.0]], [0])
    assert EDLDenseReward(CENTROIDS, success_radius=0.125)(td).item() == pytest.approx(1 - 0.125)


def test_loglikelihood_reward_is_negative_squared_distance():
    td = _transitions([[1.0, 2.0], [3.0, 1.0]], [0, 1])
    torch.testing.assert_close(EDLLogLikelihoodReward(CENTROIDS)(td).squeeze(-1), torch.tensor([-5.0, -9.0]))


def test_rewards_work_on_batched_time_dims_and_read_vqvae_centroids():
    vq = VQVAE(codebook_size=3, generator=torch.Generator().manual_seed(0))
    vq.fit_normalizer(torch.randn(32, 2, generator=torch.Generator().manual_seed(1)))
    next_obs = torch.randn(4, 5, 2)
    skill = torch.randint(0, 3, (4, 5))
    td = TensorDict(skill_id=skill, next=TensorDict(observation=next_obs, batch_size=[4, 5]), batch_size=[4, 5])
    reward = EDLLogLikelihoodReward(vq)(td)
    assert reward.shape == (4, 5, 1)
    torch.testing.assert_close(reward.squeeze(-1), vq.log_q_s_given_z(next_obs, skill))
    with pytest.raises(TypeError, match="integer"):
        EDLDenseReward(CENTROIDS)(_transitions([[0.0, 0.0]], torch.tensor([0.0])))


def test_sibling_rivalry_terminal_reward_with_rectified_antigoal():
    next_obs = [[0.1, 0.0], [1.0, 0.0], [1.0, 0.0], [3.0, 4.1]]
    antigoal = torch.tensor([[5.0, 5.0], [1.0, 1.0], [4.0, 0.0], [3.0, 4.0]])
    last = torch.tensor([[False], [True], [True], [True]])
    td = _transitions(next_obs, [0, 0, 0, 1], antigoal=antigoal, next={"done": last})
    reward = EDLSiblingRivalryReward(CENTROIDS)(td).squeeze(-1)
    # row 0: success, not last -> 1
    # row 1: last, d_goal = 1, d_ag = 1 -> min(0, 0) = 0; no success -> 0
    # row 2: last, d_goal = 1, d_ag = 3 -> min(0, 2) = 0 -> 0
    # row 3: last, success (d_goal = 0.1), d_ag = 0.1 -> 1 + min(0, 0.1 - 0.1) = 1
    torch.testing.assert_close(reward, torch.tensor([1.0, 0.0, 0.0, 1.0]))
    # the sibling is closer to s_T than the goal: penalty on the last step only
    td = _transitions([[2.0, 0.0], [2.0, 0.0]], [0, 0], antigoal=torch.tensor([[2.0, 0.5], [2.0, 0.5]]),
                      next={"done": torch.tensor([[False], [True]])})
    reward = EDLSiblingRivalryReward(CENTROIDS)(td).squeeze(-1)
    torch.testing.assert_close(reward, torch.tensor([0.0, 0.5 - 2.0]))
    # rectify=False keeps positive shaping
    td = _transitions([[1.0, 0.0]], [0], antigoal=torch.tensor([[4.0, 0.0]]), next={"done": torch.tensor([[True]])})
    assert EDLSiblingRivalryReward(CENTROIDS, rectify=False)(td).item() == pytest.approx(3.0 - 1.0)


def test_posterior_reward_uses_nearest_code():
    vq = VQVAE(codebook_size=4, generator=torch.Generator().manual_seed(0))
    vq.fit_normalizer(torch.randn(32, 2, generator=torch.Generator().manual_seed(1)))
    next_obs = torch.randn(20, 2, generator=torch.Generator().manual_seed(2))
    codes = vq.assign(next_obs)
    other = (codes + 1) % 4
    td_same, td_other = _transitions(next_obs, codes), _transitions(next_obs, other)
    reward = EDLPosteriorReward(vq)
    assert torch.all(reward(td_same) == 1) and torch.all(reward(td_other) == 0)
    log_reward = EDLPosteriorReward(vq, form="log", log_floor=-10.0)
    torch.testing.assert_close(log_reward(td_same), torch.full((20, 1), math.log(4)))
    torch.testing.assert_close(log_reward(td_other), torch.full((20, 1), -10.0 + math.log(4)))
    with pytest.raises(ValueError, match="form"):
        EDLPosteriorReward(vq, form="soft")


def test_make_edl_reward_names():
    vq = VQVAE(codebook_size=2)
    assert isinstance(make_edl_reward("dense", vq), EDLDenseReward)
    assert isinstance(make_edl_reward("loglik", vq), EDLLogLikelihoodReward)
    assert isinstance(make_edl_reward("sr", vq), EDLSiblingRivalryReward)
    assert isinstance(make_edl_reward("posterior", vq), EDLPosteriorReward)
    assert make_edl_reward("discriminator", vq).make_loss() is not None  # a model that trains during Learn
    with pytest.raises(ValueError, match="dense"):
        make_edl_reward("nope", vq)
    assert all(name in reward_help() for name in EDL_REWARDS)


def test_each_reward_spec_draws_its_own_landscape():
    """reward_landscapes.png draws what each reward pays, not the log-likelihood for every --reward."""
    states, goals = torch.tensor([[0.0, 0.0], [3.0, 4.0], [0.1, 0.0]]), CENTROIDS
    drawn = {name: spec.landscape(make_edl_reward(name, goals), states, 0)
             for name, spec in EDL_REWARDS.items() if not spec.needs_vqvae}
    assert torch.allclose(drawn["dense"], torch.tensor([1.0, -5.0, 0.9]))
    assert torch.allclose(drawn["loglik"], torch.tensor([0.0, -25.0, -0.01]))
    assert torch.allclose(drawn["sr"], torch.tensor([0.0, -5.0, -0.1]))
    assert drawn["discriminator"].shape == (3,) and bool((drawn["discriminator"] <= 0).all())  # log q(z|s)
    assert [name for name, spec in EDL_REWARDS.items() if spec.sibling_rivalry] == ["sr"]
