"""The paper's main result, guarded: on the bottleneck maze EDL's skills cover more of the maze than
reverse-MI skills trained with a comparable budget (seeded, tiny budgets; both evaluated with the same
protocol: stochastic rollouts per skill from the start cell's centre)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))
import edl_bottleneck  # noqa: E402
import reverse_mi  # noqa: E402


def test_edl_covers_more_of_the_bottleneck_maze_than_reverse_mi(tmp_path):
    common = ["--epochs", "4", "--updates-per-epoch", "10", "--eval-rollouts", "5", "--no-progress", "--seed", "0"]
    edl = edl_bottleneck.main([*common, "--num-pairs", "20", "--vqvae-iterations", "3000", "--out", str(tmp_path / "edl")])
    mi = reverse_mi.main([*common, "--num-envs", "20", "--out", str(tmp_path / "rmi")])
    # measured at this budget: EDL 0.49 / 0.56, reverse MI 0.16 / 0.05 (seeds 0 / 1)
    assert edl["cell_coverage"] >= mi["cell_coverage"] + 0.15, (edl["cell_coverage"], mi["cell_coverage"])
    assert edl["skills_outside_by_mean"] > mi["skills_outside_by_mean"]
