"""recipes/paper.py's figures at tiny budgets: the runs train once and are shared, every figure is written
with its numbers, and the Figure 3 / Figure 4 targets are computed (not asserted at this budget)."""
import json

import pytest
import torch

from edl_torchrl.envs import get_maze
from edl_torchrl.paper import run_figure

TINY_PPO = ["--updates-per-epoch", "1", "--batch-episodes", "4", "--eval-rollouts", "2"]
TINY = {"edl": [*TINY_PPO, "--vqvae-iterations", "50", "--num-samples", "256"],
        "edl_whole_maze": [*TINY_PPO, "--vqvae-iterations", "50", "--num-samples", "1024", "--graph-nodes", "512"],
        "reverse_mi": TINY_PPO, "forward_mi": TINY_PPO,
        "smm": ["--epochs", "1", "--steps-per-epoch", "200", "--warmup-steps", "100"]}


def _numbers(out, figure):
    return json.loads((out / f"{figure}.json").read_text())


def test_bottleneck_figures_share_their_runs(tmp_path):
    fig7 = run_figure("fig7", epochs=1, out=tmp_path, recipe_flags=TINY)
    assert len(fig7["forward_mi_goals"]) == 10 and len(fig7["edl_centroids"]) == 10
    stamp = (tmp_path / "runs" / "bottleneck" / "forward_mi" / "default" / "seed_0" / "learn" / "learn.pt").stat().st_mtime_ns
    fig8 = run_figure("fig8", epochs=1, out=tmp_path, recipe_flags=TINY)  # reuses fig7's forward-MI run
    assert (tmp_path / "runs" / "bottleneck" / "forward_mi" / "default" / "seed_0" / "learn" / "learn.pt").stat().st_mtime_ns == stamp
    assert len(fig8["argmax_per_skill"]) == 10
    fig11 = run_figure("fig11", epochs=1, out=tmp_path, recipe_flags=TINY)
    assert len(fig11["skills"]) == 4 and len(fig11["mean_final_state"]) == 4
    fig10 = run_figure("fig10", epochs=1, out=tmp_path, recipe_flags=TINY)  # EDL's reward peaks at its centroids
    centroids = torch.tensor(fig7["edl_centroids"])
    peaks, goals = torch.tensor(fig10["argmax_per_skill"]), centroids[fig10["skill_ids"]]
    free = get_maze("bottleneck").sample_uniform(5000, generator=torch.Generator().manual_seed(1))
    nearest = torch.cdist(goals, free).min(-1).values  # the free state closest to each centroid
    assert (torch.linalg.vector_norm(peaks - goals, dim=-1) <= nearest + 0.1).all()
    fig1 = run_figure("fig1", epochs=1, out=tmp_path, recipe_flags=TINY)
    assert set(fig1["methods"]) == {"forward_mi", "reverse_mi", "edl_oracle", "edl_whole_maze"}
    assert all(0 <= m["skills_outside"]["mean"] <= 10 for m in fig1["methods"].values())
    for figure in ("fig1", "fig7", "fig8", "fig10", "fig11"):
        assert (tmp_path / f"{figure}.png").stat().st_size > 0 and _numbers(tmp_path, figure)["figure"] == figure


def test_corridor_start_dependence_and_tree_prior(tmp_path):
    fig3 = run_figure("fig3", seeds=[0], epochs=1, out=tmp_path, recipe_flags=TINY)
    for method in ("reverse_mi", "forward_mi", "edl_oracle"):
        assert fig3["methods"][method]["start_dependence"]["n"] == 1
    assert 0 <= fig3["edl_smaller_than_both_mi_on_seeds"] <= 1
    fig4 = run_figure("fig4", epochs=1, out=tmp_path, recipe_flags=TINY)
    share = fig4["prior"]["share_of_rollout_states_inside"]["mean"]
    assert 0 <= share <= 1 and set(fig4["methods"]) == {"reverse_mi", "forward_mi", "edl_oracle", "edl_smm",
                                                         "edl_prior_left"}
    with pytest.raises(ValueError, match="unknown figure"):
        run_figure("fig5", out=tmp_path)
