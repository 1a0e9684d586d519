"""EDL recipes end to end at a tiny budget, and resume after an interruption."""
import json
import sys
from pathlib import Path

import pytest
import torch

RECIPES = Path(__file__).resolve().parents[1] / "recipes"
sys.path.insert(0, str(RECIPES))
import edl as edl_recipe  # noqa: E402
import edl_bottleneck  # noqa: E402
import sr_skill_stats  # noqa: E402

TINY = ["--epochs", "2", "--updates-per-epoch", "2", "--num-pairs", "4", "--vqvae-iterations", "300",
        "--num-samples", "512", "--eval-rollouts", "2", "--no-progress"]


def _metrics(out):
    return json.loads((Path(out) / "metrics.json").read_text())


def test_edl_bottleneck_end_to_end(tmp_path):
    out = tmp_path / "bn"
    final = edl_bottleneck.main([*TINY, "--vqvae-iterations", "1500", "--out", str(out), "--seed", "1"])
    for name in ("config.json", "metrics.json", "stages.json", "skills.png", "reward_landscapes.png", "curves.png",
                 "discover/vqvae.pt", "discover/centroids.png", "discover/partition.png", "discover/loss.json",
                 "policy/learn.pt", "checkpoints/last.pt"):
        assert (out / name).exists(), name
    metrics = _metrics(out)
    per_epoch = metrics["per_epoch"]
    assert per_epoch["epoch"] == [1, 2] and len(per_epoch["cell_coverage"]) == 2
    assert len(per_epoch["eval_return"]) == 2 and len(per_epoch["sr_success"]) == 2
    assert all(0 <= n <= 10 for n in per_epoch["skills_reaching_goal"])
    assert 0 < final["cell_coverage"] <= 1 and metrics["evaluation"]["cell_coverage"] == final["cell_coverage"]
    assert 0 <= final["skills_outside"] <= 10 and 0 <= final["mi"] <= final["mi_log_k"]
    assert len(final["goal_success"]) == final["num_skills"] and all(0 <= x <= 1 for x in final["goal_success"])
    assert final["skills_reaching_goal"] == sum(x > 0.5 for x in final["goal_success"])
    # the VQ-VAE learned: past the early spike (as the reference's curve) its loss falls below the start
    loss = json.loads((out / "discover" / "loss.json").read_text())["loss"]
    assert len(loss) == 1500 and sum(loss[-30:]) / 30 < 0.75 * sum(loss[:30]) / 30
    assert all(torch.isfinite(torch.tensor(per_epoch["loss_critic"])))
    config = json.loads((out / "config.json").read_text())
    assert config["recipe"]["maze"] == "bottleneck" and config["learn"]["gamma"] == 1.0
    # per-skill SR diagnostics of the finished run
    rows = sr_skill_stats.main([str(out), "--pairs", "3", "--json", str(tmp_path / "stats.json")])
    dead = metrics["discover"]["dead_codes"]
    assert [r["skill"] for r in rows] == [k for k in range(10) if k not in dead]
    for r in rows:
        assert 0 <= r["success"] <= 1 and 0 <= r["included"] <= 1 and 0 <= r["outside"] <= 1
        assert r["return"] <= 50 and (r["return_inside"] is None) == (r["outside"] == 1.0)
    assert json.loads((tmp_path / "stats.json").read_text()) == rows


def test_edl_dense_recipe_other_maze(tmp_path):
    out = tmp_path / "dense"
    final = edl_recipe.main([*TINY, "--maze", "corridor", "--reward", "dense", "--out", str(out)])
    config = json.loads((out / "config.json").read_text())
    assert config["learn"]["gamma"] == 0.99 and config["learn"]["final_bootstrap"] == "task_goal"
    assert 0 < final["cell_coverage"] <= 1
    with pytest.raises(SystemExit):
        edl_recipe.main(["--reward", "nope"])
    with pytest.raises(ValueError, match="not an EDL\\+SR run"):
        sr_skill_stats.skill_stats(out)


def test_resume_after_interruption_loses_nothing(tmp_path, monkeypatch):
    straight = tmp_path / "straight"
    edl_recipe.main([*TINY, "--out", str(straight)])

    interrupted = tmp_path / "interrupted"
    original = edl_recipe.EDLEvaluator.__call__

    def crash_in_second_epoch(self, actor, epoch):
        if epoch == 1:
            raise KeyboardInterrupt
        return original(self, actor, epoch)

    monkeypatch.setattr(edl_recipe.EDLEvaluator, "__call__", crash_in_second_epoch)
    with pytest.raises(KeyboardInterrupt):
        edl_recipe.main([*TINY, "--out", str(interrupted)])
    stages = json.loads((interrupted / "stages.json").read_text())
    assert "discover" in stages and "learn" not in stages
    monkeypatch.setattr(edl_recipe.EDLEvaluator, "__call__", original)
    edl_recipe.main([*TINY, "--out", str(interrupted)])

    a, b = _metrics(straight)["per_epoch"], _metrics(interrupted)["per_epoch"]
    for key in ("epoch", "env_steps", "train_return", "loss_critic", "eval_return", "cell_coverage"):
        assert a[key] == pytest.approx(b[key]), key
    assert _metrics(straight)["evaluation"]["cell_coverage"] == _metrics(interrupted)["evaluation"]["cell_coverage"]


def test_figure1_trains_missing_runs_then_reuses_them(tmp_path):
    import figure1

    dirs = {m: tmp_path / m for m in ("fmi", "rmi", "edl")}
    argv = ["--epochs", "1", "--updates-per-epoch", "1", "--batch-episodes", "4", "--vqvae-iterations", "100",
            "--rollouts", "2", "--no-progress", "--forward-mi", str(dirs["fmi"]), "--reverse-mi", str(dirs["rmi"]),
            "--edl", str(dirs["edl"]), "--out", str(tmp_path / "fig")]
    numbers = figure1.main(argv)
    assert set(numbers) == {"forward_mi", "reverse_mi", "edl"}
    assert (tmp_path / "fig" / "figure1.png").exists()
    stored = json.loads((tmp_path / "fig" / "figure1.json").read_text())["methods"]
    assert all(0 < stored[m]["cell_coverage"] <= 1 for m in stored)
    policy = dirs["edl"] / "policy" / "learn.pt"
    stamp = policy.stat().st_mtime_ns
    again = figure1.main(argv)  # finished runs are reused, not retrained; same seeds, same numbers
    assert policy.stat().st_mtime_ns == stamp
    assert again["edl"]["cell_coverage"] == numbers["edl"]["cell_coverage"]


def test_edl_recipe_reads_smm_states(tmp_path):
    from edl_torchrl.envs import get_maze
    from edl_torchrl.stages.exploration import save_states
    from tensordict import TensorDict

    states = get_maze("square").sample_uniform(300, generator=torch.Generator().manual_seed(0))
    save_states(TensorDict(observation=states, batch_size=[300]), tmp_path / "smm_states")
    out = tmp_path / "edl_smm"
    edl_recipe.main([*TINY, "--epochs", "1", "--explore", "smm", "--smm-buffer", str(tmp_path / "smm_states"),
                     "--out", str(out)])
    stages = json.loads((out / "stages.json").read_text())
    assert stages["explore"]["source"] == "smm" and stages["explore"]["num_states"] == 300


def test_sr_flags_select_the_anti_goal_form_and_the_training_starts():
    from edl_torchrl.envs import get_maze
    from edl_torchrl.stages.discovery import DiscoverConfig, discover
    from edl_torchrl.stages.exploration import explore_oracle

    maze = get_maze("square")
    artifact = discover(explore_oracle(maze, 256, generator=torch.Generator().manual_seed(0)),
                        DiscoverConfig(num_iterations=20), seed=0, progress=False)
    for flag, rectify in (([], True), (["--anti-goal", "signed"], False)):
        args = edl_recipe.build_parser().parse_args(["--num-pairs", "2", *flag])
        reward = edl_recipe.build_learner(args, maze, artifact)[1]
        assert reward.rectify is rectify
    with pytest.raises(SystemExit):
        edl_recipe.build_parser().parse_args(["--anti-goal", "clipped"])
    # --oracle-starts: that share of sibling pairs starts at oracle states, the rest in the start cell
    args = edl_recipe.build_parser().parse_args(["--num-pairs", "2", "--oracle-starts", "0.5"])
    starts = edl_recipe.build_learner(args, maze, artifact)[4].start_sampler(4000, torch.Generator().manual_seed(0))
    in_start_cell = (starts.abs() <= 0.5).all(dim=-1).float().mean().item()
    assert 0.5 < in_start_cell < 0.6  # 50 % by choice + the oracle's 1/17 chance of the start cell
    with pytest.raises(SystemExit):
        edl_recipe.build_parser().parse_args(["--reward", "dense", "--oracle-starts", "0.5"])
    with pytest.raises(ValueError, match=r"in \[0, 1\]"):
        edl_recipe.mixed_start_sampler(maze, 1.5)


def test_fixed_centroids_skip_discover_and_track_skills_per_epoch(tmp_path):
    anchor = Path(__file__).resolve().parents[1] / "docs" / "anchors" / "original_bottleneck_run1_centroids.json"
    out = tmp_path / "fixed"
    final = edl_bottleneck.main([*TINY, "--centroids", str(anchor), "--adam", "torch", "--out", str(out)])
    assert not (out / "discover").exists() and not (out / "explore").exists()
    config = json.loads((out / "config.json").read_text())
    assert config["fixed_centroids"]["codebook_seed"] == 0 and config["learn"]["adam"] == "torch"
    per_epoch = _metrics(out)["per_epoch"]
    for key in ("skill_outside_share", "skill_goal_success", "skill_final_spread", "skill_mean_final_outside"):
        assert len(per_epoch[key]) == 2 and all(len(row) == 10 for row in per_epoch[key]), key
    assert all(0 <= x <= 1 for row in per_epoch["skill_outside_share"] for x in row)
    assert per_epoch["skills_outside_by_mean"][-1] == sum(per_epoch["skill_mean_final_outside"][-1])
    assert (out / "skills_by_epoch.png").exists()
    assert final["num_skills"] == 10 and len(final["mean_final_outside"]) == 10
    with pytest.raises(SystemExit):
        edl_recipe.main([*TINY, "--reward", "posterior", "--centroids", str(anchor), "--out", str(tmp_path / "p")])
