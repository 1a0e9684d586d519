"""Sibling Rivalry: pairing, anti-goals and the inclusion rule on hand-made batches; the batch source."""
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs import TransformedEnv

from edl_torchrl.envs import PointMazeEnv
from edl_torchrl.stages.sibling_rivalry import SiblingRivalry, sibling_outcome
from edl_torchrl.rewards.edl import EDLSiblingRivalryReward
from edl_torchrl.transforms import SkillPrior

GOAL = torch.tensor([0.0, 0.0])


def _pairs(*finals):
    """finals: (a0, a1) final states per pair; the goal is the origin for every pair."""
    final = torch.tensor(finals, dtype=torch.float32)
    return final, GOAL.expand(final.shape[0], 2)


def test_achieved_is_goal_on_success_and_antigoal_is_sibling_achieved():
    final, goals = _pairs([[0.1, 0.0], [3.0, 0.0]], [[1.0, 1.0], [2.0, 2.0]])
    out = sibling_outcome(final, goals, success_radius=0.15, epsilon=5.0)
    assert out.success.tolist() == [[True, False], [False, False]]
    torch.testing.assert_close(out.achieved[0], torch.tensor([[0.0, 0.0], [3.0, 0.0]]))
    torch.testing.assert_close(out.achieved[1], final[1])
    torch.testing.assert_close(out.antigoal, out.achieved.flip(1))
    torch.testing.assert_close(out.antigoal[0, 1], GOAL)  # a1's anti-goal is a0's success = the goal


def test_inclusion_rule():
    eps = 1.0
    final, goals = _pairs(
        [[0.5, 0.0], [0.9, 0.0]],  # within eps, a0 closer -> both
        [[0.5, 0.0], [5.0, 0.0]],  # apart, a0 closer, no success -> only a1 (the farther)
        [[5.0, 0.0], [0.5, 0.0]],  # apart, a1 closer, no success -> only a0
        [[0.05, 0.0], [5.0, 0.0]],  # apart, a0 closer and succeeded -> both
        [[0.5, 0.0], [0.0, 0.5]],  # tie: a1 counts as closer; within eps -> both
        [[3.0, 0.0], [0.0, -3.0]],  # tie, apart (d = 4.24 > eps): a1 is "closer" -> only a0
    )
    out = sibling_outcome(final, goals, success_radius=0.15, epsilon=eps)
    assert out.closer.tolist() == [0, 0, 1, 0, 1, 1]
    assert out.include.tolist() == [
        [True, True], [False, True], [True, False], [True, True], [True, True], [True, False],
    ]
    # the farther sibling is always included
    farther = 1 - out.closer
    assert out.include.gather(1, farther.unsqueeze(1)).all()
    # with the reference epsilon (5.0) on this small scale almost everything is kept
    assert sibling_outcome(final, goals, epsilon=5.0).include.float().mean() == 1.0
    with pytest.raises(ValueError):
        sibling_outcome(final.reshape(-1, 2), goals)


class _ConstantPolicy(nn.Module):
    """Moves every row by a fixed step (deterministic) and reports a log-prob of 0."""

    def forward(self, observation):
        action = torch.full_like(observation, 0.3)
        action[..., 1] = -0.3
        return action, torch.zeros(observation.shape[:-1])


def _sr(num_pairs=4, seed=0, **kwargs):
    env = TransformedEnv(PointMazeEnv("square", num_envs=2 * num_pairs, max_steps=6, seed=seed),
                         SkillPrior(3, embedding=torch.eye(3), seed=seed))
    centroids = torch.tensor([[0.0, -1.0], [2.0, -2.0], [4.0, 0.0]])
    reward = EDLSiblingRivalryReward(centroids)
    policy = TensorDictModule(_ConstantPolicy(), in_keys=["observation"], out_keys=["action", "action_log_prob"])
    return SiblingRivalry(env, reward, seed=seed, **kwargs), policy, centroids


def test_collect_pairs_share_start_and_skill_and_get_sibling_antigoals():
    sr, policy, centroids = _sr(num_pairs=4, epsilon=100.0)
    batch, outcome = sr.rollout_pairs(policy)
    assert batch.shape == (8, 6)
    start = batch.get("observation")[:, 0].reshape(4, 2, 2)
    skill = batch.get("skill_id")[:, 0].reshape(4, 2)
    assert torch.equal(start[:, 0], start[:, 1]) and torch.equal(skill[:, 0], skill[:, 1])
    assert not torch.equal(start[0, 0], start[1, 0])  # different pairs, different starts
    assert torch.all(batch.get("skill_id") == batch.get("skill_id")[:, :1])  # constant in an episode
    # anti-goal = sibling's achieved state, constant over time, also under "next" for the critic's bootstrap
    final = batch.get(("next", "observation"))[:, -1]
    expected = sibling_outcome(final.reshape(4, 2, 2), centroids[skill]).antigoal.reshape(8, 2)
    for key in ("antigoal", ("next", "antigoal")):
        torch.testing.assert_close(batch.get(key), expected.unsqueeze(1).expand(8, 6, 2))
    # rewards are SR's terminal reward
    torch.testing.assert_close(batch.get(("next", "reward")), sr.reward(batch))
    assert sr.rewards_included and sr.frames_per_batch == 48
    assert sr.learn_overrides == {"gamma": 1.0, "final_bootstrap": "never"}


def test_rollout_pairs_with_given_skills():
    sr, policy, _ = _sr(num_pairs=4)
    batch, _ = sr.rollout_pairs(policy, skill_ids=torch.tensor([2, 0, 2, 1]))
    assert batch.get("skill_id")[:, 0].tolist() == [2, 2, 0, 0, 2, 2, 1, 1]
    with pytest.raises(ValueError, match="one per pair"):
        sr.rollout_pairs(policy, skill_ids=torch.tensor([0, 1]))


def test_collect_drops_excluded_siblings_and_reports_stats():
    sr, policy, _ = _sr(num_pairs=4, epsilon=1e-6)  # nothing is "within epsilon"
    batch, outcome = sr.rollout_pairs(policy)
    sr2, _, _ = _sr(num_pairs=4, epsilon=1e-6)  # same seeds: the same pairs
    kept = sr2.collect(policy)
    assert kept.shape[0] == int(outcome.include.sum()) < 8
    stats = sr2.last_stats
    assert set(stats) >= {"sr_a0_return", "sr_success", "sr_dist_to_goal", "sr_dist_to_antigoal", "sr_included"}
    assert stats["sr_included"] == pytest.approx(kept.shape[0] / 8)


def test_state_dict_round_trip_reproduces_pairs():
    sr, policy, _ = _sr(num_pairs=3)
    state = sr.state_dict()
    prior_state = sr.prior.generator.get_state()
    first, _ = sr.rollout_pairs(policy)
    sr.load_state_dict(state)
    sr.prior.generator.set_state(prior_state)
    second, _ = sr.rollout_pairs(policy)
    torch.testing.assert_close(first.get("observation"), second.get("observation"))


def test_bad_env():
    env = TransformedEnv(PointMazeEnv("square", num_envs=3), SkillPrior(2))
    with pytest.raises(ValueError, match="even"):
        SiblingRivalry(env, EDLSiblingRivalryReward(torch.zeros(2, 2)))
    with pytest.raises(ValueError, match="SkillPrior"):
        SiblingRivalry(PointMazeEnv("square", num_envs=2), EDLSiblingRivalryReward(torch.zeros(2, 2)))


def test_ppo_with_sibling_rivalry_learns_to_reach_goals():
    """A short PPO run through the learn stage with SR as its batch source brings skills closer to their goals."""
    from edl_torchrl.modules import make_beta_actor, make_value_critic
    from edl_torchrl.stages.learning import LearnConfig, learn

    torch.manual_seed(0)
    centroids = torch.tensor([[0.0, -1.5], [0.0, -3.0]])  # two goals down the square maze's left column

    def source(num_pairs, seed):
        env = TransformedEnv(PointMazeEnv("square", num_envs=2 * num_pairs, max_steps=20, seed=seed),
                             SkillPrior(2, seed=seed))
        return SiblingRivalry(env, EDLSiblingRivalryReward(centroids), seed=seed)

    train, evaluation = source(8, 0), source(64, 1)
    actor = make_beta_actor(2, 2, (64, 64))
    critic = make_value_critic(6, (64, 64), in_keys=("observation", "skill", "antigoal"))
    before = evaluation.evaluate(actor)
    config = LearnConfig(epochs=1, updates_per_epoch=30, num_envs=16, max_steps=20, num_minibatches=4, eval_every=0,
                         progress=False, **train.learn_overrides)
    learn(train.env, actor, critic, config, source=train)
    after = evaluation.evaluate(actor)
    assert after["sr_dist_to_goal"] < 0.8 * before["sr_dist_to_goal"]
    assert after["sr_a0_return"] > before["sr_a0_return"] + 0.4
