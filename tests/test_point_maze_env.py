"""PointMazeEnv: specs, truncation, partial resets, start-state resets, seeding, errors."""
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from edl_torchrl.envs import Maze, PointMazeEnv, get_maze


def _actions(num_envs, steps, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(steps, num_envs, 2, generator=g) * 2 - 1) * 0.95


def _run(env, actions):
    """Step env with a fixed action sequence [T, N, 2]; returns positions [T + 1, N, 2]."""
    td = env.reset()
    positions = [td["observation"]]
    for action in actions:
        td = env.step(td.set("action", action))["next"]
        positions.append(td["observation"])
    return torch.stack(positions)


@pytest.mark.parametrize("maze", ["bottleneck", "square", "corridor_left", "tree"])
def test_check_env_specs_plain_and_transformed(maze):
    check_env_specs(PointMazeEnv(maze, num_envs=3, seed=0))
    check_env_specs(TransformedEnv(PointMazeEnv(maze, num_envs=3, seed=0), StepCounter()))
    check_env_specs(TransformedEnv(PointMazeEnv(maze, num_envs=2, seed=0), RewardSum()))


def test_specs_and_outputs():
    env = PointMazeEnv("square", num_envs=5, seed=0)
    assert env.batch_size == (5,) and env.maze.name == "square"
    assert env.action_spec.shape == (5, 2)
    assert torch.all(env.action_spec.space.low == -0.95) and torch.all(env.action_spec.space.high == 0.95)
    assert env.observation_spec["observation"].shape == (5, 2)
    assert env.full_reward_spec["reward"].shape == (5, 1)
    assert set(env.full_done_spec.keys()) == {"done", "terminated", "truncated"}
    assert "start_state" in env.state_spec.keys()
    rollout = env.rollout(120, break_when_any_done=False)
    assert rollout.shape == (5, 120)
    assert rollout["next", "reward"].shape == (5, 120, 1) and (rollout["next", "reward"] == 0).all()
    truncated = rollout["next", "truncated"].squeeze(-1)
    assert truncated[:, [49, 99]].all() and truncated.sum() == 10  # 50-step episodes
    assert torch.equal(rollout["next", "done"], rollout["next", "truncated"])
    assert not rollout["next", "terminated"].any()
    # each new episode starts inside the start cell (§2.4)
    assert (rollout["observation"][:, [0, 50, 100]].abs() <= 0.5).all()
    assert torch.equal(rollout["start_state"][:, 50], rollout["observation"][:, 50])
    assert not torch.equal(rollout["start_state"][:, 50], rollout["start_state"][:, 100])
    assert (env.maze.cell_index(rollout["next", "observation"].reshape(-1, 2)) >= 0).all()


def test_actions_are_clamped_and_non_finite_actions_raise():
    env = PointMazeEnv("corridor", num_envs=2, seed=0)
    env.reset(TensorDict(start_state=torch.tensor([[-2.0, 0.0], [2.0, 0.0]]), batch_size=[2]))
    td = env.step(TensorDict(action=torch.tensor([[5.0, 0.0], [-9.0, 0.0]]), batch_size=[2]))
    torch.testing.assert_close(td["next", "observation"], torch.tensor([[-1.05, 0.0], [1.05, 0.0]]))
    with pytest.raises(ValueError, match="non-finite action"):
        env.step(TensorDict(action=torch.tensor([[float("nan"), 0.0], [0.0, 0.0]]), batch_size=[2]))


def test_partial_reset_resets_only_masked_envs():
    env = PointMazeEnv("bottleneck", num_envs=6, seed=1)
    _run(env, torch.full((6, 6, 2), 0.5))  # 6 steps up-right, out of the start cell
    before = env.positions.clone()
    assert (before > 2.0).all()
    mask = torch.tensor([True, False, True, False, False, True]).unsqueeze(1)
    td = TensorDict(observation=before, _reset=mask, batch_size=[6])
    out = env.reset(td)
    after = env.positions
    assert torch.equal(after[~mask.squeeze(1)], before[~mask.squeeze(1)])
    assert torch.equal(out["observation"], after)
    assert (after[mask.squeeze(1)].abs() <= 0.5).all() and not torch.equal(after[mask.squeeze(1)], before[mask.squeeze(1)])
    # the reset rows restart their 50-step clock, the others keep theirs (44 steps left)
    td = out
    for t in range(50):
        td = env.step(td.set("action", torch.zeros(6, 2)))
        truncated = td["next", "truncated"].squeeze(1)
        reset_rows = mask.squeeze(1)
        assert torch.equal(truncated[reset_rows], torch.full((3,), t == 49))
        assert torch.equal(truncated[~reset_rows], torch.full((3,), t >= 43))
        td = td["next"]


@pytest.mark.parametrize("transformed", [False, True])
def test_reset_to_given_start_states(transformed):
    env = PointMazeEnv("square", num_envs=3, seed=0)
    if transformed:
        env = TransformedEnv(env, StepCounter())
    starts = torch.tensor([[4.0, -4.0], [2.0, 0.2], [0.0, -2.5]])
    out = env.reset(TensorDict(start_state=starts, batch_size=[3]))
    assert torch.equal(out["observation"], starts)
    rollout = env.rollout(3, auto_reset=False, tensordict=out, break_when_any_done=False)
    assert torch.equal(rollout["observation"][:, 0], starts)
    # with a mask, only the masked rows move to the given start states
    now = rollout["next", "observation"][:, -1]
    mask = torch.tensor([[False], [True], [False]])
    td = TensorDict(observation=now, start_state=torch.tensor([[9.0, 9.0], [4.0, -2.0], [9.0, 9.0]]), _reset=mask,
                    batch_size=[3])
    out = env.reset(td)
    assert torch.equal(out["observation"][1], torch.tensor([4.0, -2.0]))
    assert torch.equal(out["observation"][[0, 2]], now[[0, 2]])


def test_bad_start_states_and_arguments_raise():
    env = PointMazeEnv("square", num_envs=2, seed=0)
    with pytest.raises(ValueError, match="outside the free cells"):
        env.reset(TensorDict(start_state=torch.tensor([[0.0, 0.0], [1.0, 0.0]]), batch_size=[2]))
    with pytest.raises(ValueError, match="non-finite"):
        env.reset(TensorDict(start_state=torch.tensor([[0.0, 0.0], [float("inf"), 0.0]]), batch_size=[2]))
    with pytest.raises(ValueError, match="known mazes"):
        PointMazeEnv("nowhere")
    with pytest.raises(ValueError, match="num_envs"):
        PointMazeEnv("square", num_envs=0)
    with pytest.raises(ValueError, match="max_steps"):
        PointMazeEnv("square", max_steps=0)
    with pytest.raises(TypeError, match="maze name or a Maze"):
        PointMazeEnv(3)


def test_same_seed_same_rollout():
    actions = _actions(64, 120)
    a = _run(PointMazeEnv("square", num_envs=64, seed=7), actions)
    b = _run(PointMazeEnv("square", num_envs=64, seed=7), actions)
    c = _run(PointMazeEnv("square", num_envs=64, seed=8), actions)
    assert torch.equal(a, b) and not torch.equal(a, c)
    env = PointMazeEnv("square", num_envs=64, seed=0)
    env.set_seed(7)
    assert torch.equal(_run(env, actions), a)


def test_user_maze_and_max_steps():
    maze = Maze.from_ascii("+---+---+\n| S   . |\n+---+---+", name="pair")
    env = PointMazeEnv(maze, num_envs=4, max_steps=5, seed=0)
    assert env.maze.name == "pair"
    rollout = env.rollout(10, break_when_any_done=False)
    assert rollout["next", "truncated"].squeeze(-1)[:, [4, 9]].all()
    assert (rollout["next", "observation"][..., 0] > -0.5).all() and (rollout["next", "observation"][..., 0] < 1.5).all()
    check_env_specs(PointMazeEnv(get_maze("tree", corner_rule="exact"), num_envs=2, seed=0))


def test_collector_auto_resets():
    from torchrl.collectors import Collector

    env = TransformedEnv(PointMazeEnv("bottleneck", num_envs=8, seed=2), StepCounter())
    collector = Collector(env, None, frames_per_batch=8 * 75, total_frames=8 * 150,
                          auto_register_policy_transforms=False)
    batches = list(collector)
    collector.shutdown()
    for batch in batches:
        assert batch.shape == (8, 75)
        done = batch["next", "done"].squeeze(-1)
        assert done.sum() >= 8
        for i, t in done.nonzero().tolist():
            if t + 1 < batch.shape[1]:
                assert batch["step_count"][i, t + 1] == 0
                assert (batch["observation"][i, t + 1].abs() <= 0.5).all()  # fresh start in cell (0, 0)
                # auto-resets drop the state key: the start is sampled anew, not reused
                assert not torch.equal(batch["start_state"][i, t + 1], batch["start_state"][i, t])
        assert (env.base_env.maze.cell_index(batch["next", "observation"].reshape(-1, 2)) >= 0).all()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda():
    env = PointMazeEnv("square", num_envs=32, device="cuda", seed=0)
    check_env_specs(env)
    rollout = env.rollout(60, break_when_any_done=False)
    assert rollout["next", "observation"].device.type == "cuda"
    cpu = _run(PointMazeEnv("square", num_envs=32, seed=0), _actions(32, 3))
    assert cpu.shape == (4, 32, 2)
