"""Downstream tasks: skills as actions (specs, physics, task success), the meta-controller learning above a
random choice of skills, flat PPO's env, the recipe end to end, and its refusals of bad skills runs."""
import json
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from edl_torchrl.cli import RecipeArgumentError, downstream_parser
from edl_torchrl.downstream import (TASKS, SkillsAsActionsEnv, Task, TaskSuccess, episode_paths, first_episode_success,
                                    get_task)
from edl_torchrl.envs import PointMazeEnv, get_maze
from edl_torchrl.modules import make_beta_actor
from edl_torchrl.pipelines.downstream import build_downstream, downstream_config, run_downstream
from edl_torchrl.options import DownstreamOptions, RunOptions
from edl_torchrl.pipelines.trained import TrainedSkills
from edl_torchrl.stages import LearnConfig, learn
from edl_torchrl.transforms import SkillPrior

ROOT = Path(__file__).resolve().parents[1]
ANCHOR = ROOT / "docs" / "anchors" / "original_bottleneck_run1_centroids.json"
#: Four hand-made skills: a constant displacement of 0.45 right, up, left, down.
DIRECTIONS = torch.tensor([[0.45, 0.0], [0.0, 0.45], [-0.45, 0.0], [0.0, -0.45]])


def compass_skills() -> TensorDictModule:
    return TensorDictModule(lambda skill: skill @ DIRECTIONS, in_keys=["skill"], out_keys=["action"])


def compass_env(task: Task, num_envs: int = 3, skill_steps: int = 10, max_calls: int = 2, seed: int = 0):
    base = SkillsAsActionsEnv(compass_skills(), torch.eye(4), task.maze, num_envs=num_envs, skill_steps=skill_steps,
                              max_calls=max_calls, seed=seed)
    return TransformedEnv(base, TaskSuccess(task))


def test_skills_as_actions_env_passes_torchrl_spec_checks():
    check_env_specs(compass_env(get_task("bottleneck_far_corner")))
    actor = make_beta_actor(2, 5)
    check_env_specs(TransformedEnv(SkillsAsActionsEnv(actor, torch.eye(5), "square", num_envs=2, skill_steps=3),
                                   TaskSuccess(get_task("square_far_arm"))))


def test_a_skill_call_is_skill_steps_maze_steps_of_that_skill():
    env = SkillsAsActionsEnv(compass_skills(), torch.eye(4), "bottleneck", num_envs=2, skill_steps=5, seed=3)
    maze_env = PointMazeEnv("bottleneck", num_envs=2, seed=3)
    start = env.reset()
    assert torch.equal(start["observation"], maze_env.reset()["observation"])
    out = env.step(start.set("action", torch.tensor([0, 1])))["next"]
    expected = [maze_env.step(TensorDict(action=DIRECTIONS[[0, 1]], batch_size=[2]))["next", "observation"]
                for _ in range(5)]  # the same maze, seed and actions, stepped by hand
    assert torch.equal(out["path"], torch.stack(expected, 1))
    assert torch.equal(out["observation"], out["path"][:, -1])
    assert out["path"].shape == (2, 5, 2) and not out["done"].any()


def test_episodes_end_after_max_calls_and_bad_actions_are_refused():
    env = SkillsAsActionsEnv(compass_skills(), torch.eye(4), "bottleneck", num_envs=2, skill_steps=2, max_calls=3)
    data = env.rollout(5, break_when_any_done=False)
    assert data["next", "truncated"].squeeze(-1)[:, 2].all() and not data["next", "terminated"].any()
    with pytest.raises(ValueError, match=r"skill indices must lie in \[0, 4\)"):
        env.step(env.reset().set("action", torch.tensor([0, 4])))
    with pytest.raises(ValueError, match="actions of shape"):
        env.step(env.reset().set("action", torch.zeros(2, 3, dtype=torch.long)))
    with pytest.raises(ValueError, match="reads"):
        SkillsAsActionsEnv(TensorDictModule(lambda s: s, in_keys=["goal"], out_keys=["action"]), torch.eye(2),
                           "bottleneck")


def test_task_success_counts_a_goal_passed_during_a_skill_call():
    task = Task("t", "bottleneck", goal=(2.0, 0.0), radius=0.5)
    transform = TaskSuccess(task)
    path = torch.tensor([[[1.0, 0.0], [2.1, 0.0], [3.0, 0.0]],     # passes the goal, ends outside
                         [[0.0, 1.0], [0.0, 2.0], [0.0, 3.0]]])    # never near it
    false = torch.zeros(2, 1, dtype=torch.bool)
    nxt = TensorDict(observation=path[:, -1], path=path, reward=torch.zeros(2, 1), done=false, terminated=false.clone(),
                     truncated=false.clone(), batch_size=[2])
    out = transform._step(TensorDict(batch_size=[2]), nxt)
    assert out["reward"].squeeze(-1).tolist() == [1.0, 0.0]
    assert out["terminated"].squeeze(-1).tolist() == [True, False] and out["done"].squeeze(-1).tolist() == [True, False]
    flat = TensorDict(observation=torch.tensor([[2.2, 0.3], [5.0, 5.0]]), reward=torch.zeros(2, 1), done=false.clone(),
                      terminated=false.clone(), truncated=false.clone(), batch_size=[2])
    assert transform._step(TensorDict(batch_size=[2]), flat)["reward"].squeeze(-1).tolist() == [1.0, 0.0]
    # the budget ends the task: a truncated episode is terminal (no bootstrap past it)
    truncated = torch.tensor([[False], [True]])
    budget = TensorDict(observation=torch.tensor([[5.0, 5.0], [5.0, 5.0]]), reward=torch.zeros(2, 1), done=truncated,
                        terminated=false.clone(), truncated=truncated.clone(), batch_size=[2])
    out = transform._step(TensorDict(batch_size=[2]), budget)
    assert out["terminated"].squeeze(-1).tolist() == [False, True] and out["reward"].sum() == 0


def test_first_episode_success_ignores_later_episodes():
    reward = torch.tensor([[0, 0, 1, 0], [0, 0, 0, 1], [1, 0, 0, 0.0]]).unsqueeze(-1)
    done = torch.tensor([[0, 0, 1, 0], [0, 1, 0, 1], [1, 0, 0, 0]], dtype=torch.bool).unsqueeze(-1)
    data = TensorDict({("next", "reward"): reward, ("next", "done"): done,
                       ("next", "observation"): torch.arange(24.0).reshape(3, 4, 2),
                       "observation": torch.zeros(3, 4, 2)}, batch_size=[3, 4])
    assert first_episode_success(data).tolist() == [True, False, True]
    paths, reached = episode_paths(data)
    assert paths.shape == (3, 5, 2) and reached.tolist() == [True, False, True]
    assert torch.isnan(paths[1, 3:]).all() and not torch.isnan(paths[1, :3]).any()


def test_tasks_are_in_their_mazes():
    for task in TASKS.values():
        maze = get_maze(task.maze)
        assert int(maze.cell_index(torch.tensor([task.goal]))[0]) >= 0, task.name
        assert not task.reached(maze.sample_start(64, generator=torch.Generator().manual_seed(0))).any(), task.name
    with pytest.raises(ValueError, match="unknown task"):
        get_task("nowhere")


def test_meta_controller_learns_above_a_random_choice_of_skills():
    """Goal (4, 4) of the bottleneck's start room: right then up (or up then right) in 2 calls of 10 steps;
    a random pair of the 4 skills gets there 2 times in 16."""
    task = Task("room_corner", "bottleneck", goal=(4.0, 4.0), radius=0.6, max_calls=2)
    maze = get_maze("bottleneck")
    template = TransformedEnv(PointMazeEnv(maze), SkillPrior(4, seed=0))
    skills = TrainedSkills(compass_skills(), template, [0, 1, 2, 3], maze, "test", {})
    options = DownstreamOptions(task=task.name, skills="compass", skill_steps=10, eval_episodes=200)
    config = downstream_config(LearnConfig(epochs=6, updates_per_epoch=5, num_envs=20, seed=0, adam="torch",
                                           progress=False, checkpoint_every=0), options, task)
    setup = build_downstream(options, config, task, skills, RunOptions(seed=0))
    result = learn(setup.env, setup.actor, setup.critic, config, **setup.learn_kwargs())
    success = result.per_epoch()["task_success"]
    random_success = setup.evaluator.random_success()
    assert 0.03 < random_success < 0.25
    assert success[-1] > random_success + 0.4 and success[-1] > success[0] + 0.3, (success, random_success)
    assert result.per_epoch()["maze_steps"] == [k * 5 * 20 * 2 * 10 for k in range(1, 7)]


def test_best_fixed_sequence_of_skills_is_found_and_reevaluated_on_fresh_episodes():
    """Goal (4, 4) of the start room with the compass skills: only right-then-up and up-then-right reach it."""
    from edl_torchrl.downstream import TaskEvaluator, all_action_sequences

    sequences = all_action_sequences(4, 2)
    assert sequences.shape == (16, 2) and sequences[:3].tolist() == [[0, 0], [0, 1], [0, 2]]
    assert len({tuple(row) for row in sequences.tolist()}) == 16
    task = Task("room_corner", "bottleneck", goal=(4.0, 4.0), radius=0.6, max_calls=2)
    evaluator = TaskEvaluator(lambda n, seed: compass_env(task, num_envs=n, seed=seed), episode_frames=2,
                              maze_steps_per_epoch=1, episodes=50)
    success = evaluator.sequence_success(sequences, 10, seed=0)
    failing = torch.ones(16, dtype=torch.bool)
    failing[[1, 4]] = False  # (right, up) and (up, right)
    assert success.shape == (16,) and success[~failing].min() > 0.5 and success[failing].max() == 0

    calls = []
    screen_then_held_out = evaluator.sequence_success

    def recorded(sequences, episodes, seed):
        calls.append((sequences.tolist(), episodes, seed))
        return screen_then_held_out(sequences, episodes, seed)

    evaluator.sequence_success = recorded
    best = evaluator.best_sequence(4, screen_episodes=10)
    assert best["best_sequence"] in ([0, 1], [1, 0]) and best["best_sequence_success"] > 0.5
    (screened, screen_episodes, screen_seed), (held_out, episodes, held_out_seed) = calls
    assert len(screened) == 16 and screen_episodes == 10
    assert held_out == [best["best_sequence"]] and episodes == 50 and held_out_seed != screen_seed
    assert evaluator.best_sequence(4, max_sequences=15)["best_sequence_success"] is None
    nowhere = TaskEvaluator(lambda n, seed: compass_env(get_task("bottleneck_far_corner"), num_envs=n, seed=seed),
                            episode_frames=2, maze_steps_per_epoch=1, episodes=10)
    assert nowhere.best_sequence(4) == {"best_sequence": None, "best_sequence_success": 0.0,
                                        "best_sequence_screen": 0.0}


def test_the_best_sequence_is_reported_as_the_runs_skill_ids():
    from types import SimpleNamespace

    from edl_torchrl.pipelines.downstream import downstream_evaluation

    best = {"best_sequence": [1, 0], "best_sequence_success": 0.5, "best_sequence_screen": 0.6}
    setup = SimpleNamespace(evaluator=SimpleNamespace(random_success=lambda: 0.0, best_sequence=lambda k: dict(best)))
    skills = SimpleNamespace(settings={"recipe": "edl"}, num_skills=4, skill_ids=[3, 7, 8, 9])
    final = downstream_evaluation(setup, {"task_success": [0.5], "maze_steps": [1]}, skills)
    assert final["best_sequence"] == [7, 3] and final["best_sequence_success"] == 0.5


def test_flat_ppo_env_and_budget_match_the_meta_controller():
    task = get_task("bottleneck_far_corner")
    options = DownstreamOptions(task=task.name, flat=True)
    config = downstream_config(LearnConfig(num_envs=3), options, task)
    assert config.max_steps == task.max_calls * options.skill_steps and config.final_bootstrap == "always"
    setup = build_downstream(options, config, task, None, RunOptions(seed=0))
    check_env_specs(setup.env)
    meta = downstream_config(LearnConfig(num_envs=3), DownstreamOptions(task=task.name, skills="x"), task)
    assert setup.evaluator.maze_steps_per_epoch == meta.frames_per_batch * options.skill_steps * meta.updates_per_epoch


TINY = ["--epochs", "2", "--updates-per-epoch", "1", "--batch-episodes", "4", "--eval-episodes", "8"]


@pytest.fixture(scope="module")
def skills_run(tmp_path_factory):
    """A finished (tiny) EDL run on the bottleneck maze: skills to drive."""
    from edl_torchrl.cli import edl_parser
    from edl_torchrl.pipelines.edl import run_edl

    out = tmp_path_factory.mktemp("skills") / "edl"
    run_edl(edl_parser(maze="bottleneck").parse_settings(
        ["--epochs", "1", "--updates-per-epoch", "1", "--batch-episodes", "4", "--eval-rollouts", "2", "--no-progress",
         "--centroids", str(ANCHOR), "--out", str(out)]), "edl_bottleneck")
    return out


def test_downstream_recipe_end_to_end_and_bad_skills_runs(tmp_path, skills_run):
    import shutil

    tiny = [*TINY, "--no-progress"]
    out = tmp_path / "meta"
    final = run_downstream(downstream_parser().parse_settings(
        [*tiny, "--task", "bottleneck_above_room", "--skills", str(skills_run), "--out", str(out)]))
    for name in ("metrics.json", "episodes.png", "curves.png", "controller/learn.pt", "stages.json"):
        assert (out / name).exists(), name
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["per_epoch"]["maze_steps"] == [4 * 4 * 50, 2 * 4 * 4 * 50]
    assert final["controller"] == "skills" and final["num_skills"] == 10 and 0 <= final["random_success"] <= 1
    assert final["best_sequence_success"] is None  # 10 ** 4 sequences of 4 calls: more than are tried

    def refused(argv, match):
        with pytest.raises((ValueError, FileNotFoundError), match=match):
            run_downstream(downstream_parser().parse_settings([*tiny, "--out", str(tmp_path / "x"), *argv]))
        assert not (tmp_path / "x").exists()  # refused before anything was written

    refused(["--task", "bottleneck_far_corner", "--skills", str(tmp_path / "missing")], "no such run directory")
    refused(["--task", "square_far_arm", "--skills", str(skills_run)], "bottleneck maze, but task square_far_arm")
    unfinished = shutil.copytree(skills_run, tmp_path / "unfinished")
    (unfinished / "stages.json").write_text(json.dumps({"learn": {"done": True}}))
    refused(["--task", "bottleneck_far_corner", "--skills", str(unfinished)], "has not finished")
    for argv in ([], ["--flat", "--skills", str(skills_run)]):
        with pytest.raises(RecipeArgumentError, match="--skills RUN_DIR"):
            downstream_parser().check(argv)


def test_study_refuses_bad_skills_before_any_trial(tmp_path, skills_run):
    from edl_torchrl.pipelines.downstream_study import check_study_skills

    with pytest.raises(ValueError, match="skills edl \\(seed 1\\): --skills .*no such run directory"):
        check_study_skills(["bottleneck_far_corner"], {"edl": str(tmp_path / "edl_{seed}")}, [1])
    with pytest.raises(ValueError, match="has no \\{seed\\}"):
        check_study_skills(["bottleneck_far_corner"], {"edl": str(skills_run)}, [0, 1])
    with pytest.raises(ValueError, match="square maze"):
        check_study_skills(["square_far_arm"], {"edl": str(skills_run)}, [0])
    with pytest.raises(ValueError, match="flat PPO baseline"):
        check_study_skills(["bottleneck_far_corner"], {"flat": str(skills_run)}, [0])


def test_study_runs_flat_and_meta_controllers_on_ray_and_plots(tmp_path, skills_run):
    from edl_torchrl.pipelines.downstream_study import run_downstream_study

    numbers = run_downstream_study(tmp_path / "study", ["bottleneck_above_room"], {"edl": str(skills_run)}, [0],
                                   extra=[*TINY, "--max-calls", "2"])
    rows = numbers["bottleneck_above_room"]
    assert set(rows) == {"flat", "edl"}
    for row in rows.values():
        assert row["seeds"] == [0] and len(row["curve"]) == 2 and row["final"]["n"] == 1
        assert [p["maze_steps"] for p in row["curve"]] == [4 * 2 * 50, 2 * 4 * 2 * 50]
    # 10 skills, 2 calls: the 100 fixed sequences are tried for the meta-controller, not for flat PPO
    assert rows["edl"]["best_sequence_success"]["n"] == 1 and rows["flat"]["best_sequence_success"]["n"] == 0
    for name in ("downstream.md", "downstream.json", "downstream.png"):
        assert (tmp_path / "study" / name).exists()
    assert "| bottleneck_above_room | edl |" in (tmp_path / "study" / "downstream.md").read_text()


def test_fixed_centroid_skills_load_from_the_runs_own_copy(tmp_path, skills_run):
    """A --centroids run keeps its layout (codebook included): its skills load the same vectors after the file it
    was trained from is gone, from any working directory."""
    import shutil

    from edl_torchrl.cli import edl_parser
    from edl_torchrl.pipelines.edl import run_edl
    from edl_torchrl.pipelines.trained import load_skills
    from edl_torchrl.stages import FixedCentroids
    from edl_torchrl.transforms import find_skill_prior

    expected = FixedCentroids.from_json(ANCHOR).skill_vectors
    assert torch.equal(FixedCentroids.from_json(skills_run / FixedCentroids.RUN_FILE).skill_vectors, expected)
    moved = tmp_path / "layout.json"
    shutil.copy(ANCHOR, moved)
    out = tmp_path / "run"
    run_edl(edl_parser(maze="bottleneck").parse_settings(
        ["--epochs", "1", "--updates-per-epoch", "1", "--batch-episodes", "4", "--eval-rollouts", "2", "--no-progress",
         "--centroids", str(moved), "--out", str(out)]), "edl_bottleneck")
    moved.unlink()
    skills = load_skills(out)
    assert skills.num_skills == expected.shape[0]
    assert torch.equal(find_skill_prior(skills.env).embedding.cpu(), expected)


def test_best_success_skips_epochs_without_an_evaluation():
    """With evaluations every other epoch the per-epoch list holds NaN; the best epoch is a number."""
    import math
    from types import SimpleNamespace

    from edl_torchrl.pipelines.downstream import downstream_evaluation

    setup = SimpleNamespace(evaluator=SimpleNamespace(random_success=lambda: 0.0))
    final = downstream_evaluation(setup, {"task_success": [math.nan, 0.5, math.nan, 0.25], "maze_steps": [1, 2, 3, 4]},
                                  None)
    assert final["best_task_success"] == 0.5 and final["task_success"] == 0.25


def test_a_skills_run_changed_since_the_controller_started_is_refused(tmp_path, skills_run):
    """The skills a downstream run drives are pinned by content: a skills run whose layout (or policy) changed
    is refused on resume, before anything is rewritten."""
    import shutil

    from edl_torchrl.stages import RunMismatchError

    skills = shutil.copytree(skills_run, tmp_path / "skills")
    out = tmp_path / "meta"
    argv = [*TINY, "--epochs", "1", "--no-progress", "--logger", "none", "--task", "bottleneck_above_room",
            "--skills", str(skills), "--out", str(out)]
    run_downstream(downstream_parser().parse_settings(argv))
    record = json.loads((out / "config.json").read_text())["inputs"]["skills"]
    assert record["kind"] == "skills" and record["recipe"] == "edl_bottleneck" and record["maze"] == "bottleneck"
    layout = json.loads((skills / "centroids.json").read_text())
    layout["centroids"][0][1] -= 0.25
    (skills / "centroids.json").write_text(json.dumps(layout))
    metrics = (out / "metrics.json").read_bytes()
    with pytest.raises(RunMismatchError, match=r"skills is not the skills the run in .* started from \(sha256"):
        run_downstream(downstream_parser().parse_settings(argv))
    assert (out / "metrics.json").read_bytes() == metrics
