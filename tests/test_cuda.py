"""CUDA smoke tests, one per stage (skipped without a GPU): everything runs with device="cuda", the
generators and buffers live there, and the results come back finite."""
import pytest
import torch
from torchrl.envs import TransformedEnv

from edl_torchrl.envs import PointMazeEnv, get_maze, soak_move
from edl_torchrl.eval import rollout_skills
from edl_torchrl.modules import SkillDiscriminator, make_beta_actor, make_value_critic
from edl_torchrl.rewards import ReverseMIReward
from edl_torchrl.stages import DiscoverConfig, LearnConfig, SMMConfig, SMMSpeed, discover, explore_oracle, explore_smm, learn
from edl_torchrl.transforms import SkillPrior

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
CUDA = "cuda"


def test_physics_and_env_on_cuda():
    report = soak_move(get_maze("bottleneck", device=CUDA), 1_000_000, num_envs=16384, seed=0)
    assert report.escapes == 0 and report.wall_crossings == 0
    env = PointMazeEnv("square", num_envs=8, seed=0).to(CUDA)
    assert env.maze.device.type == "cuda" and env.positions.device.type == "cuda"
    rollout = env.rollout(5, break_when_any_done=False)
    assert rollout["next", "observation"].device.type == "cuda"


def test_skill_prior_follows_to():
    prior = SkillPrior(4, embedding=torch.randn(4, 3), seed=0).to(CUDA)
    skills = prior.sample(16)
    assert skills.device.type == "cuda" and prior.embedding.device.type == "cuda"
    env = TransformedEnv(PointMazeEnv("square", num_envs=16, device=CUDA, seed=0), prior)
    assert env.reset()["skill"].device.type == "cuda"


def test_explore_and_discover_on_cuda():
    maze = get_maze("square", device=CUDA)
    states = explore_oracle(maze, 256, generator=torch.Generator(device=CUDA).manual_seed(0))
    artifact = discover(states, DiscoverConfig(num_iterations=50, batch_size=32), device=CUDA, progress=False)
    assert artifact.centroids().device.type == "cuda" and torch.isfinite(artifact.centroids()).all()


def test_learn_on_cuda():
    config = LearnConfig(epochs=1, updates_per_epoch=2, num_envs=8, num_minibatches=2, model_minibatches=2,
                         eval_rollouts_per_skill=2, progress=False)
    env = TransformedEnv(PointMazeEnv("square", num_envs=config.env_rows(True), device=CUDA, seed=0),
                         SkillPrior(4, seed=0, device=CUDA))
    actor, critic = make_beta_actor(2, 4, device=CUDA), make_value_critic(6, device=CUDA)
    reward = ReverseMIReward(SkillDiscriminator(4, device=CUDA), 4).to(CUDA)
    result = learn(env, actor, critic, config, reward=reward, device=CUDA)
    assert torch.isfinite(torch.tensor(result.final["train_return"]))
    rollouts = rollout_skills(actor, env, rollouts_per_skill=2, start_state="center", seed=0)
    assert rollouts.positions.device.type == "cuda"


def test_edl_sibling_rivalry_and_smm_on_cuda(tmp_path):
    from edl_torchrl.cli import edl_parser
    from edl_torchrl.pipelines.edl import run_edl

    final = run_edl(edl_parser(maze="bottleneck").parse_settings([
        "--epochs", "1", "--updates-per-epoch", "2", "--batch-episodes", "4", "--vqvae-iterations", "100",
        "--num-samples", "256", "--eval-rollouts", "2", "--no-progress", "--device", CUDA, "--out", str(tmp_path / "edl")]))
    assert 0 < final["cell_coverage"] <= 1
    artifact = explore_smm("square", SMMConfig(epochs=1, steps_per_epoch=100, warmup_steps=50, hidden=(32, 32)),
                           device=CUDA, progress=False)
    assert artifact.states()["observation"].shape[0] == 100


def test_skills_as_actions_env_and_task_on_cuda():
    from torchrl.envs.utils import check_env_specs

    from edl_torchrl.downstream import SkillsAsActionsEnv, TaskSuccess, get_task

    actor = make_beta_actor(2, 5, device=CUDA)
    env = TransformedEnv(SkillsAsActionsEnv(actor, torch.eye(5, device=CUDA), "square", num_envs=4, skill_steps=3,
                                            device=CUDA, seed=0), TaskSuccess(get_task("square_far_arm")))
    check_env_specs(env)
    rollout = env.rollout(3, break_when_any_done=False)
    assert rollout["next", "path"].device.type == "cuda" and torch.isfinite(rollout["next", "path"]).all()
    with pytest.raises(ValueError, match="skill indices"):
        env.step(env.reset().set("action", torch.full((4,), 7, device=CUDA)))


def test_smm_compiled_update_on_cuda():
    """compile_update on the GPU: the compiled joint update equals eager's (same noise) after two steps."""
    from tensordict import TensorDict

    from edl_torchrl.stages import SMMLearner

    def transitions(n: int, seed: int) -> TensorDict:
        g = torch.Generator().manual_seed(seed)
        z = torch.randint(0, 4, (n,), generator=g)
        onehot, flags = torch.nn.functional.one_hot(z, 4).float(), torch.zeros(n, 1, dtype=torch.bool)
        return TensorDict({"observation": torch.rand(n, 2, generator=g) * 4, "skill": onehot, "skill_id": z,
                           "action": torch.rand(n, 2, generator=g) * 1.9 - 0.95,
                           "next": {"observation": torch.rand(n, 2, generator=g) * 4, "skill": onehot, "skill_id": z,
                                    "reward": torch.randn(n, 1, generator=g), "done": flags, "terminated": flags}},
                          batch_size=[n]).to(CUDA)

    config = SMMConfig(hidden=(32, 32))
    torch.manual_seed(0)
    eager = SMMLearner(config, CUDA)
    torch.manual_seed(0)
    compiled = SMMLearner(SMMConfig(hidden=(32, 32), speed=SMMSpeed(compile_update=True)), CUDA)
    for step in range(2):
        aux_batch, sac_batch = transitions(64, 2 * step + 1), transitions(64, 2 * step + 2)
        for learner in (eager, compiled):
            torch.manual_seed(5 + step)
            learner.joint_update(aux_batch.clone(), sac_batch.clone())
    for (name, a), b in zip(compiled.state_dict().items(), eager.state_dict().values()):
        torch.testing.assert_close(a, b, msg=name, rtol=1e-3, atol=1e-4)


def test_graph_distance_and_whole_maze_rewards_on_cuda():
    from edl_torchrl.distances import ExploredGraphDistance
    from edl_torchrl.rewards import EDLSiblingRivalryReward, PotentialShaping

    maze = get_maze("bottleneck")
    states = explore_oracle(maze, 1024, generator=torch.Generator().manual_seed(0))["observation"]
    goals = torch.tensor([[0.0, 0.0], [0.0, 5.0]])
    on_cpu = ExploredGraphDistance.build(states, maze, goals, num_landmarks=256)
    on_gpu = ExploredGraphDistance.build(states.to(CUDA), maze.to(CUDA), goals.to(CUDA), num_landmarks=256)
    moved = on_cpu.to(CUDA)
    probe = torch.tensor([[0.0, 4.0], [9.0, 9.0]], device=CUDA)
    ids = torch.tensor([1, 0], device=CUDA)
    assert torch.allclose(moved.to_goal(probe, ids), on_cpu.to_goal(probe.cpu(), ids.cpu()).to(CUDA), atol=1e-4)
    assert torch.allclose(on_gpu.to_goal(probe, ids), moved.to_goal(probe, ids), atol=1e-3)
    reward = PotentialShaping(EDLSiblingRivalryReward(goals, state_distance=moved), moved).to(CUDA)
    from tensordict import TensorDict
    td = TensorDict({"observation": probe, "skill_id": ids, "antigoal": probe.flip(0),
                     "next": {"observation": probe + 0.1, "done": torch.ones(2, 1, dtype=torch.bool, device=CUDA)}},
                    [2], device=CUDA)
    out = reward(td)
    assert out.device.type == "cuda" and torch.isfinite(out).all()


def test_temporal_distance_fits_and_moves_to_cuda(tmp_path):
    from edl_torchrl.distances import TemporalDistance, TemporalDistanceConfig

    maze = get_maze("tree")
    states = explore_oracle(maze, 512, generator=torch.Generator().manual_seed(0))["observation"]
    goals = torch.tensor([[0.0, 0.0], [-4.0, -3.0]])
    config = TemporalDistanceConfig(updates=30)
    on_gpu = TemporalDistance.fit(states.to(CUDA), maze.to(CUDA), goals.to(CUDA), config, num_nodes=128)
    probe = torch.tensor([[0.0, -1.0], [6.0, -6.0]], device=CUDA)
    assert on_gpu.to_all_goals(probe).device.type == "cuda" and torch.isfinite(on_gpu.to_all_goals(probe)).all()
    on_gpu.check_reachable(torch.tensor([[0.0, 0.0]], device=CUDA))  # the start cell sees explored states
    on_cpu = TemporalDistance.fit(states, maze, goals, config, num_nodes=128).to(CUDA)
    assert torch.allclose(on_cpu.to_goal(probe, torch.tensor([1, 0], device=CUDA)).cpu(),
                          on_cpu.cpu().to_goal(probe.cpu(), torch.tensor([1, 0])), atol=1e-4)
    on_gpu.save(tmp_path / "d")
    assert TemporalDistance.load(tmp_path / "d", maze.to(CUDA)).nodes.device.type == "cuda"


def test_compiled_ppo_update_on_cuda():
    """The compiled PPO loss (padded minibatches) on the GPU moves the parameters as eager does."""
    import copy

    from edl_torchrl.stages import PPOUpdater
    from edl_torchrl.stages.learn_components import CompiledLoss, make_ppo_loss

    env = TransformedEnv(PointMazeEnv("square", num_envs=8, device=CUDA, seed=0), SkillPrior(4, seed=0, device=CUDA))
    torch.manual_seed(0)
    actor, critic = make_beta_actor(2, 4, device=CUDA), make_value_critic(2 + 4, device=CUDA)
    with torch.no_grad():
        batch = env.rollout(10, actor, break_when_any_done=False)
        critic(batch)
    generator = torch.Generator(device=CUDA).manual_seed(0)
    batch.set("advantage", torch.randn(batch.shape + (1,), generator=generator, device=CUDA))
    batch.set("value_target", torch.randn(batch.shape + (1,), generator=generator, device=CUDA))
    params = []
    for compiled in (False, True):
        a, c = copy.deepcopy(actor), copy.deepcopy(critic)
        updater = PPOUpdater(make_ppo_loss(a, c, LearnConfig()), a, c, lr=1e-3, eps=1e-8, adam="torch", epochs=2,
                             minibatches=4, generator=torch.Generator(device=CUDA).manual_seed(0), device=CUDA,
                             compile=compiled)
        updater.update(batch.clone())
        if compiled:
            assert isinstance(updater._forward, CompiledLoss) and not updater._forward.eager
        params.append([*a.parameters(), *c.parameters()])
    for p, q in zip(*params):
        torch.testing.assert_close(q, p, rtol=1e-3, atol=1e-4)
