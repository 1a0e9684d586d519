"""SkillPrior and IntrinsicReward: specs, partial-reset resampling under a Collector, forced skills, relabelling."""
import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import Bounded, Categorical, Composite, LazyTensorStorage, ReplayBuffer, Unbounded
from torchrl.envs import Compose, EnvBase, RewardSum, TransformedEnv, check_env_specs

from edl_torchrl.transforms import IntrinsicReward, SkillPrior


class RandomEndEnv(EnvBase):
    """Tiny batched env: position += action; episodes end at max_steps or at random (partial resets)."""

    batch_locked = True

    def __init__(self, num_envs=6, max_steps=8, end_prob=0.0, seed=0):
        super().__init__(device="cpu", batch_size=[num_envs])
        n = num_envs
        self.observation_spec = Composite(observation=Bounded(-100.0, 100.0, shape=(n, 2)), shape=(n,))
        self.action_spec = Bounded(-0.95, 0.95, shape=(n, 2))
        self.reward_spec = Unbounded(shape=(n, 1))
        flag = lambda: Categorical(2, shape=(n, 1), dtype=torch.bool)  # noqa: E731
        self.done_spec = Composite(done=flag(), terminated=flag(), truncated=flag(), shape=(n,))
        self.max_steps, self.end_prob = max_steps, end_prob
        self.rng = torch.Generator().manual_seed(seed)
        self._pos = torch.zeros(n, 2)
        self._t = torch.zeros(n, 1, dtype=torch.long)

    def _set_seed(self, seed):
        self.rng.manual_seed(int(seed or 0))

    def _reset(self, td, **kwargs):
        mask = None if td is None else td.get("_reset", None)
        mask = torch.ones(self.batch_size, dtype=torch.bool) if mask is None else mask.reshape(self.batch_size)
        self._pos[mask] = 0.0
        self._t[mask] = 0
        f = torch.zeros(*self.batch_size, 1, dtype=torch.bool)
        return TensorDict(observation=self._pos.clone(), done=f, terminated=f.clone(), truncated=f.clone(),
                          batch_size=self.batch_size, device=self.device)

    def _step(self, td):
        self._pos = self._pos + td["action"]
        self._t += 1
        end = self._t >= self.max_steps
        if self.end_prob:
            end = end | (torch.rand(end.shape, generator=self.rng) < self.end_prob)
        term = torch.zeros_like(end)
        return TensorDict(observation=self._pos.clone(), reward=torch.ones(*self.batch_size, 1), done=end,
                          terminated=term, truncated=end, batch_size=self.batch_size, device=self.device)


class PositionSkillReward(nn.Module):
    """A transition reward whose value is easy to recompute: x(s') + z."""

    def forward(self, td):
        return td["next", "observation"][..., :1] + td["skill_id"].unsqueeze(-1).float()


def test_specs_one_hot_and_embedding():
    check_env_specs(TransformedEnv(RandomEndEnv(), SkillPrior(4, seed=0)))
    table = torch.randn(4, 3)
    env = TransformedEnv(RandomEndEnv(), SkillPrior(4, embedding=table, seed=0))
    check_env_specs(env)
    td = env.reset()
    assert td["skill"].shape == (6, 3)
    assert torch.equal(td["skill"], table[td["skill_id"]])
    env = TransformedEnv(RandomEndEnv(), Compose(SkillPrior(4, seed=0), IntrinsicReward(PositionSkillReward()), RewardSum()))
    check_env_specs(env)


def test_one_hot_matches_id_and_probs_exclude_skills():
    prior = SkillPrior(5, probs=[0.0, 1.0, 0.0, 3.0, 0.0], seed=1)
    env = TransformedEnv(RandomEndEnv(num_envs=200), prior)
    td = env.reset()
    assert set(td["skill_id"].unique().tolist()) == {1, 3}
    assert torch.equal(td["skill"].argmax(-1), td["skill_id"])
    assert torch.equal(td["skill"].sum(-1), torch.ones(200))
    frac3 = (td["skill_id"] == 3).float().mean().item()
    assert 0.6 < frac3 < 0.9  # p(3) = 0.75
    with pytest.raises(ValueError, match="num_skills"):
        SkillPrior(3, probs=[0.5, 0.5])
    with pytest.raises(ValueError, match="embedding"):
        SkillPrior(3, embedding=torch.zeros(4, 2))


def test_seeded_generator_is_deterministic_and_independent_of_global_rng():
    ids = []
    for global_seed in (0, 123):
        torch.manual_seed(global_seed)
        env = TransformedEnv(RandomEndEnv(num_envs=32), SkillPrior(10, seed=7))
        ids.append(env.reset()["skill_id"])
    assert torch.equal(ids[0], ids[1])
    prior = SkillPrior(10, seed=7)
    first = prior.sample(16)
    state = prior.state_dict()
    second = prior.sample(16)
    restored = SkillPrior(10, seed=999)
    restored.load_state_dict(state)
    assert torch.equal(restored.sample(16), second)
    assert not torch.equal(first, second)
    # nested in a TransformedEnv's Compose, the generator state is part of the env's state_dict too
    env = TransformedEnv(RandomEndEnv(), Compose(SkillPrior(10, seed=7), RewardSum()))
    env_state = env.state_dict()
    expected = env.transform[0].sample(16)
    env2 = TransformedEnv(RandomEndEnv(), Compose(SkillPrior(10, seed=1), RewardSum()))
    env2.load_state_dict(env_state)
    assert torch.equal(env2.transform[0].sample(16), expected)


def test_skill_constant_within_episode_and_resampled_on_partial_reset_under_collector():
    torch.manual_seed(0)
    env = TransformedEnv(RandomEndEnv(num_envs=6, max_steps=50, end_prob=0.2), SkillPrior(10, seed=3))
    collector = Collector(env, policy=None, frames_per_batch=6 * 40, total_frames=6 * 40 * 2,
                          auto_register_policy_transforms=False)
    changes_after_done = 0
    for batch in collector:
        z, z_next = batch["skill_id"], batch["next", "skill_id"]
        assert torch.equal(z, z_next)  # carried through every step
        assert torch.equal(batch["skill"].argmax(-1), z)
        done = batch["next", "done"].squeeze(-1)
        same_episode = ~done[:, :-1]
        # within an episode z never changes; after a done it is resampled (changes for most of the resets)
        assert torch.equal(z[:, 1:][same_episode], z[:, :-1][same_episode])
        # reset rows start at the origin again
        assert torch.all(batch["observation"][:, 1:][done[:, :-1]] == 0)
        changes_after_done += (z[:, 1:][done[:, :-1]] != z[:, :-1][done[:, :-1]]).sum().item()
        assert done[:, :-1].sum() > 10
    collector.shutdown()
    assert changes_after_done > 10


def test_forced_skills_on_explicit_reset():
    env = TransformedEnv(RandomEndEnv(num_envs=4), SkillPrior(5, seed=0))
    env.reset()
    forced = torch.tensor([4, 0, -1, 2])
    td = env.reset(TensorDict(start_skill_id=forced, batch_size=[4]))
    assert td["skill_id"][[0, 1, 3]].tolist() == [4, 0, 2]
    assert torch.equal(td["skill"].argmax(-1), td["skill_id"])
    rollout = env.rollout(5, tensordict=td, auto_reset=False, break_when_any_done=False)
    assert torch.equal(rollout["skill_id"], td["skill_id"].unsqueeze(-1).expand(4, 5))
    # partial reset forcing only the masked rows
    td2 = env.reset(TensorDict(start_skill_id=torch.tensor([1, 1, 1, 1]), _reset=torch.tensor([[True], [False], [True], [False]]), batch_size=[4]))
    assert td2["skill_id"][[0, 2]].tolist() == [1, 1]
    with pytest.raises(ValueError, match="start_skill_id"):
        env.reset(TensorDict(start_skill_id=torch.tensor([5, 0, 0, 0]), batch_size=[4]))


def test_intrinsic_reward_in_env_equals_batch_relabel_and_keeps_extrinsic_once():
    env = TransformedEnv(RandomEndEnv(num_envs=4, max_steps=3),
                         Compose(SkillPrior(3, seed=0), IntrinsicReward(PositionSkillReward()), RewardSum()))
    torch.manual_seed(0)
    rollout = env.rollout(7, break_when_any_done=False)
    expected = rollout["next", "observation"][..., :1] + rollout["skill_id"].unsqueeze(-1).float()
    assert torch.allclose(rollout["next", "reward"], expected)
    assert torch.equal(rollout["next", "extrinsic_reward"], torch.ones(4, 7, 1))
    # the same transform on a plain batch; applying it twice keeps the env reward, not the first relabel
    plain = rollout.exclude(("next", "extrinsic_reward"), ("next", "episode_reward"), ("next", "episode_extrinsic_reward"))
    plain["next", "reward"] = torch.ones(4, 7, 1)
    relabel = IntrinsicReward(PositionSkillReward())
    relabel(plain)
    relabel(plain)
    assert torch.allclose(plain["next", "reward"], expected)
    assert torch.equal(plain["next", "extrinsic_reward"], torch.ones(4, 7, 1))
    with pytest.raises(KeyError, match="next"):
        relabel(plain.exclude("next"))


def test_intrinsic_reward_on_replay_buffer_samples_tracks_model_and_leaves_storage():
    class Scaled(nn.Module):
        def __init__(self):
            super().__init__()
            self.w = nn.Parameter(torch.ones(()))

        def forward(self, td):
            return self.w * td["next", "observation"][..., :1]

    model = Scaled()
    env = TransformedEnv(RandomEndEnv(num_envs=4), SkillPrior(3, seed=0))
    data = env.rollout(5, break_when_any_done=False).reshape(-1)
    rb = ReplayBuffer(storage=LazyTensorStorage(20), transform=IntrinsicReward(model), batch_size=20)
    rb.extend(data)
    sample = rb.sample()
    assert torch.allclose(sample["next", "reward"], sample["next", "observation"][..., :1])
    assert not sample["next", "reward"].requires_grad
    with torch.no_grad():
        model.w.fill_(2.0)
    sample = rb.sample()
    assert torch.allclose(sample["next", "reward"], 2 * sample["next", "observation"][..., :1])
    assert torch.equal(sample["next", "extrinsic_reward"], torch.ones(20, 1))
    assert torch.equal(rb.storage[:]["next", "reward"], torch.ones(20, 1))


def test_intrinsic_reward_bad_shape_raises():
    class Bad(nn.Module):
        def forward(self, td):
            return torch.zeros(*td.batch_size, 3)

    td = TensorDict({"next": TensorDict(reward=torch.zeros(4, 1), batch_size=[4])}, batch_size=[4])
    with pytest.raises(ValueError, match="shape"):
        IntrinsicReward(Bad())(td)
    with pytest.raises(TypeError):
        IntrinsicReward(3)
