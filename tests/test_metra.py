"""METRA: the reward and objective against hand-computed values, phi's constraint after training, the
continuous skill prior, and seeded runs of the stage and the recipe (determinism, learning, resume)."""
import math

import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict

from edl_torchrl.envs import PointMazeEnv, get_maze
from edl_torchrl.eval import rollout_skills
from edl_torchrl.modules import StateRepresentation
from edl_torchrl.objectives import MetraLoss
from edl_torchrl.rewards import MetraReward, skill_directions
from edl_torchrl.stages.metra import MetraConfig, MetraLearner, make_metra_env, train_metra
from edl_torchrl.transforms import UnitSkillPrior, evaluation_directions


def _linear_phi(weight: torch.Tensor) -> StateRepresentation:
    """phi(s) = weight @ s: no hidden layer, no bias."""
    phi = StateRepresentation(weight.shape[1], weight.shape[0], hidden=())
    layer = phi.net[0]
    with torch.no_grad():
        layer.weight.copy_(weight)
        layer.bias.zero_()
    return phi


def _transition(obs, next_obs, skill) -> TensorDict:
    obs, next_obs, skill = (torch.as_tensor(v, dtype=torch.float32) for v in (obs, next_obs, skill))
    return TensorDict({"observation": obs, "skill": skill, "next": {"observation": next_obs}},
                      batch_size=obs.shape[:1])


# ------------------------------------------------------------------------------------------ reward, loss
def test_discrete_directions_are_centred_one_hots_that_sum_to_zero():
    onehot = torch.eye(4)
    directions = skill_directions(onehot, discrete=True)
    assert torch.allclose(directions[0], torch.tensor([1.0, -1 / 3, -1 / 3, -1 / 3]))
    assert torch.allclose(directions.sum(0), torch.zeros(4), atol=1e-6)
    with pytest.raises(ValueError, match="K >= 2"):
        skill_directions(torch.ones(3, 1), discrete=True)


def test_reward_matches_hand_computed_values():
    # continuous, phi = 2 s: s = (0, 0) -> (1, 0.5), z = (0.6, 0.8): (2, 1) . (0.6, 0.8) = 2.0
    phi = _linear_phi(2 * torch.eye(2))
    reward = MetraReward(phi, discrete=False)
    td = _transition([[0.0, 0.0], [1.0, 1.0]], [[1.0, 0.5], [1.0, 0.0]], [[0.6, 0.8], [0.0, -1.0]])
    assert torch.allclose(reward(td), torch.tensor([[2.0], [2.0]]))  # second: (0, -2) . (0, -1) = 2
    # discrete, K = 3, phi = rows (x, y, x + y): step (1, 0) -> delta phi (1, 0, 1); skill 0's direction
    # (1, -1/2, -1/2): 1 - 0 - 1/2 = 0.5; skill 1's (-1/2, 1, -1/2): -1/2 + 0 - 1/2 = -1
    phi = _linear_phi(torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]))
    reward = MetraReward(phi, discrete=True)
    td = _transition([[0.0, 0.0]] * 2, [[1.0, 0.0]] * 2, F.one_hot(torch.tensor([0, 1]), 3))
    assert torch.allclose(reward(td), torch.tensor([[0.5], [-1.0]]))


def test_reward_refuses_a_skill_of_another_width():
    reward = MetraReward(StateRepresentation(2, 3), discrete=True)
    with pytest.raises(ValueError, match="width 4 but phi has 3"):
        reward(_transition([[0.0, 0.0]], [[1.0, 0.0]], F.one_hot(torch.tensor([1]), 4)))


def test_metra_loss_values_and_the_dual_grows_only_while_the_constraint_is_violated():
    phi = _linear_phi(3 * torch.eye(2))  # a step of 1 moves phi by 3: violated
    loss = MetraLoss(MetraReward(phi, discrete=False), dual_init=2.0, slack=1e-3)
    td = _transition([[0.0, 0.0]], [[1.0, 0.0]], [[1.0, 0.0]])
    out = loss(td)
    # objective 3; penalty min(eps, 1 - 9) = -8; loss_phi = -(3 + 2 * (-8)) = 13; loss_dual = log 2 * (-8)
    assert out["phi_objective"].item() == pytest.approx(3.0)
    assert out["loss_phi"].item() == pytest.approx(13.0)
    assert out["loss_dual"].item() == pytest.approx(math.log(2.0) * -8.0)
    assert out["constraint_violation"].item() == 1.0
    out["loss_dual"].backward()
    assert loss.log_dual.grad.item() == pytest.approx(-8.0)  # descent raises lambda
    # within the constraint with room to spare the penalty is capped at eps: lambda shrinks
    loss = MetraLoss(MetraReward(_linear_phi(0.5 * torch.eye(2)), discrete=False), dual_init=2.0, slack=1e-3)
    out = loss(td)
    assert out["loss_dual"].item() == pytest.approx(math.log(2.0) * 1e-3)
    assert out["constraint_violation"].item() == 0.0
    with pytest.raises(ValueError, match="dual_init"):
        MetraLoss(MetraReward(phi, discrete=False), dual_init=0.0)


def _random_transitions(maze, episodes: int, seed: int) -> TensorDict:
    env = PointMazeEnv(maze, num_envs=episodes, seed=seed)
    g = torch.Generator().manual_seed(seed)
    td, rows = env.reset(), []
    for _ in range(50):
        td.set("action", torch.rand(episodes, 2, generator=g) * 1.9 - 0.95)
        td = env.step(td)
        rows.append(td.select("observation", "action", ("next", "observation")).clone())
        td = td.get("next").select("observation", "step_count", "done", "terminated", "truncated", strict=False)
    return torch.cat(rows)


def test_phi_keeps_the_constraint_on_held_out_transitions_while_it_is_active():
    """phi trained by MetraLoss alone, each transition's skill the direction it moved: the objective wants
    phi's steps long, the constraint caps them at one. On held-out transitions few exceed 1 + 0.05 while
    the longest steps sit close to the cap (the constraint is active, not met by a phi that barely moves)."""
    maze = get_maze("bottleneck")
    train, held_out = _random_transitions(maze, 200, seed=0), _random_transitions(maze, 100, seed=1)
    for td in (train, held_out):
        move = td.get(("next", "observation")) - td.get("observation")
        td.set("skill", move / move.norm(dim=-1, keepdim=True).clamp_min(1e-6))
    torch.manual_seed(0)
    phi = StateRepresentation(2, 2, hidden=(64, 64), input_scale=0.1)
    loss = MetraLoss(MetraReward(phi, discrete=False), dual_init=30.0, slack=1e-3)
    optimizer = torch.optim.Adam([{"params": phi.parameters()}, {"params": [loss.log_dual]}], lr=1e-3)
    g = torch.Generator().manual_seed(0)
    for _ in range(1500):
        batch = train[torch.randint(0, train.shape[0], (256,), generator=g)]
        out = loss(batch)
        optimizer.zero_grad()
        (out["loss_phi"] + out["loss_dual"]).backward()
        optimizer.step()
    with torch.no_grad():
        lengths = phi.step_lengths(held_out.get("observation"), held_out.get(("next", "observation")))
    assert (lengths > 1.05).float().mean() < 0.05
    assert lengths.quantile(0.95) > 0.9  # the longest steps sit at the cap


# ------------------------------------------------------------------------------------------ skills
def test_unit_skill_prior_draws_unit_vectors_and_forces_evaluation_directions():
    directions = evaluation_directions(4, 2)
    assert torch.allclose(directions, torch.tensor([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]), atol=1e-6)
    assert torch.allclose(evaluation_directions(5, 3).norm(dim=-1), torch.ones(5))
    prior = UnitSkillPrior(3, num_directions=5, seed=0)
    env = make_metra_env(get_maze("square"), MetraConfig(skill_kind="continuous", skill_dim=3, num_skills=5), 64, "cpu", 0)
    td = env.reset()
    assert torch.allclose(td["skill"].norm(dim=-1), torch.ones(64))
    assert (td["skill_id"] == -1).all() and td["skill"].std(0).min() > 0.3
    assert torch.allclose(prior.forward(TensorDict(skill_id=torch.tensor([2]), batch_size=[1]))["skill"],
                          evaluation_directions(5, 3)[2:3])
    prior.set_seed(3)
    first = prior.sample_unit(4)
    prior.set_seed(3)
    assert torch.equal(first, prior.sample_unit(4))


def test_rollouts_of_continuous_skills_follow_the_evaluation_directions():
    config = MetraConfig(skill_kind="continuous", num_skills=6)
    env = make_metra_env(get_maze("square"), config, 1, "cpu", 0)
    seen = []

    def policy(td):
        seen.append(td["skill"].clone())
        return td.set("action", 0.5 * td["skill"])

    rollouts = rollout_skills(policy, env, rollouts_per_skill=2, start_state="center", seed=0)
    assert rollouts.positions.shape == (6, 2, 51, 2)
    assert torch.allclose(seen[0], evaluation_directions(6, 2).repeat_interleave(2, 0))


# ------------------------------------------------------------------------------------------ stage, recipe
def test_config_refuses_bad_settings():
    with pytest.raises(ValueError, match="skill_kind"):
        MetraConfig(skill_kind="fuzzy")
    with pytest.raises(ValueError, match="multiple of num_envs"):
        MetraConfig(steps_per_epoch=1000)
    with pytest.raises(ValueError, match="num_skills >= 2"):
        MetraConfig(num_skills=1)
    from edl_torchrl.cli import RecipeArgumentError, check_args

    with pytest.raises(RecipeArgumentError, match="multiple of num_envs"):  # refused by the parser, before any work
        check_args("metra", ["--steps-per-epoch", "1000"])
    with pytest.raises(RecipeArgumentError, match="invalid choice"):
        check_args("metra", ["--skill-kind", "fuzzy"])
    assert MetraConfig(skill_kind="continuous", skill_dim=3).skill_width == 3
    assert MetraConfig(num_skills=7).skill_width == 7


def _tiny(**overrides) -> MetraConfig:
    values = dict(num_skills=4, epochs=2, steps_per_epoch=2000, num_envs=20, updates_per_batch=10,
                  warmup_steps=1000, batch_size=64, hidden=(64, 64), phi_hidden=(64, 64), eval_rollouts_per_skill=5)
    values.update(overrides)
    return MetraConfig(**values)


@pytest.mark.parametrize("kind", ["discrete", "continuous"])
def test_a_seeded_run_repeats_exactly(kind):
    maze = get_maze("square")
    runs = [train_metra(maze, _tiny(skill_kind=kind), seed=3, progress=False).history for _ in range(2)]
    for first, second in zip(*runs):
        for key in ("cell_coverage", "loss_phi", "loss_qvalue", "dual_lambda", "skill_mean_final"):
            assert first[key] == second[key], key
    assert runs[0][-1]["updates"] == 20 and runs[0][-1]["env_steps"] == 4000


def _skill_separation(metrics: dict) -> float:
    """Mean distance between the skills' mean final states."""
    means = torch.tensor(metrics["skill_mean_final"])
    return float(torch.cdist(means, means).mean())


def test_a_tiny_discrete_run_learns_directed_skills():
    """Seeded, 4 skills, 30,000 env steps, 600 updates (lr 1e-3 for the tiny budget). Under the trained phi,
    the trained skills travel far along their directions where an untrained policy does not, and their
    final states lie far apart. (Cell coverage is not the measure at this budget: an untrained stochastic
    policy already covers the square maze's centre, while skills this young are directed but narrow.)"""
    maze = get_maze("square")
    config = _tiny(epochs=3, steps_per_epoch=10_000, num_envs=50, updates_per_batch=50, lr=1e-3, phi_lr=1e-3,
                   dual_lr=1e-3, alpha_init=0.1, batch_size=128)
    result = train_metra(maze, config, seed=0, progress=False)
    with torch.no_grad():
        before = result.evaluator(MetraLearner(config).actor, 0)  # an untrained actor, the trained phi
    after = result.history[-1]
    assert after["phi_objective"] > 0.01
    assert after["eval_return"] > before["eval_return"] + 1.0
    assert _skill_separation(after) > _skill_separation(before) + 1.0


def test_recipe_writes_edl_keys_resumes_and_extends(tmp_path):
    from edl_torchrl.cli import check_args, metra_parser
    from edl_torchrl.pipelines.metra import run_metra

    def main(argv):
        return run_metra(metra_parser().parse_settings(argv))

    flags = ["--maze", "bottleneck", "--epochs", "1", "--steps-per-epoch", "2500", "--updates-per-batch", "5",
             "--eval-rollouts", "4", "--num-skills", "3", "--out", str(tmp_path / "run"), "--no-progress"]
    check_args("metra", flags)
    final = main(flags)
    for key in ("cell_coverage", "skills_outside_by_mean", "outside_share", "mean_final_outside", "env_steps"):
        assert key in final, key
    for name in ("skills.png", "phi.png", "curves.png", "metra_modules.pt", "metrics.json"):
        assert (tmp_path / "run" / name).exists(), name
    assert main(flags) == final  # finished: read back, nothing trained
    from edl_torchrl.pipelines.trained import load_skills

    skills = load_skills(tmp_path / "run")  # what recipes/downstream.py calls
    assert skills.recipe == "metra" and skills.skill_ids == [0, 1, 2]
    again = rollout_skills(skills.actor, skills.env, rollouts_per_skill=4, start_state="center", seed=0)
    assert again.positions.shape == (3, 4, 51, 2)
    extended = main([*flags[:3], "2", *flags[4:]])
    assert extended["epoch"] == 2 and extended["env_steps"] == 5000
