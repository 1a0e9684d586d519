"""Gymnasium versions of the mazes: registration, check_env, rendering, seeding, TorchRL GymEnv."""
import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from edl_torchrl.envs import GYM_IDS, PointMazeEnv, PointMazeGymEnv, register_gym_envs

register_gym_envs()
register_gym_envs()  # idempotent

REQUIRED_IDS = ["edl_torchrl/BottleneckMaze-v0", "edl_torchrl/SquareMaze-v0", "edl_torchrl/CorridorMaze-v0",
                "edl_torchrl/TreeMaze-v0"]


@pytest.mark.parametrize("env_id", list(GYM_IDS))
def test_check_env_and_render(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    obs, info = env.reset(seed=0)
    assert obs.shape == (2,) and obs.dtype == np.float32 and env.observation_space.contains(obs)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.min() < 60 and frame.max() > 200  # dark walls on a light background
    red = (frame[..., 0] > 150) & (frame[..., 1] < 120) & (frame[..., 2] < 120)
    assert red.any()  # the agent
    assert env.unwrapped.maze.name == GYM_IDS[env_id]
    env.close()


def test_required_ids_registered():
    for env_id in REQUIRED_IDS:
        assert env_id in gym.registry


def test_episode_seed_and_start_state():
    env = gym.make("edl_torchrl/SquareMaze-v0")

    def episode(seed):
        obs, _ = env.reset(seed=seed)
        observations, truncated, steps = [obs], False, 0
        actions = np.random.default_rng(0).uniform(-0.95, 0.95, size=(50, 2)).astype(np.float32)
        while not truncated:
            obs, reward, terminated, truncated, _ = env.step(actions[steps])
            assert reward == 0.0 and not terminated
            observations.append(obs)
            steps += 1
        return np.stack(observations), steps

    a, steps = episode(3)
    b, _ = episode(3)
    c, _ = episode(4)
    assert steps == 50 and np.array_equal(a, b) and not np.array_equal(a, c)
    maze = env.unwrapped.maze
    assert (maze.cell_index(torch.from_numpy(a)) >= 0).all()
    obs, _ = env.reset(options={"start_state": (4.0, -4.0)})
    assert np.array_equal(obs, np.array([4.0, -4.0], np.float32))
    with pytest.raises(ValueError, match="free cells"):
        env.reset(options={"start_state": (1.0, 0.0)})
    with pytest.raises(ValueError, match="non-finite action"):
        env.step(np.array([np.nan, 0.0], np.float32))
    with pytest.raises(ValueError, match="render_mode"):
        PointMazeGymEnv("square", render_mode="video")


def test_same_physics_as_batched_env():
    """One gym env and the batched env move identically for identical starts and actions
    (the repulsion differs only where a wall is hit, so compare with collision-free actions)."""
    env = gym.make("edl_torchrl/CorridorMaze-v0").unwrapped
    obs, _ = env.reset(seed=0, options={"start_state": (0.0, 0.0)})
    for action in [(0.5, 0.2), (0.9, -0.3), (-0.4, 0.0)]:
        obs, *_ = env.step(np.array(action, np.float32))
    expected = env.maze.move(torch.tensor([[0.0, 0.0]]), torch.tensor([[0.5, 0.2]]), repulsion=0.005)
    expected = env.maze.move(expected, torch.tensor([[0.9, -0.3]]), repulsion=0.005)
    expected = env.maze.move(expected, torch.tensor([[-0.4, 0.0]]), repulsion=0.005)
    assert np.allclose(obs, expected[0].numpy(), atol=0.011)
    assert PointMazeEnv("corridor").maze.num_unit_walls == env.maze.num_unit_walls


def test_torchrl_gym_env():
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import check_env_specs

    env = GymEnv("edl_torchrl/TreeMaze-v0")
    check_env_specs(env)
    rollout = env.rollout(60)
    assert rollout.shape == (50,) and rollout["next", "truncated"][-1].all()
