"""The paper's main result, guarded: on the bottleneck maze EDL's skills cover more of the maze than
reverse-MI skills trained with a comparable budget (seeded, tiny budgets; both evaluated with the same
protocol: stochastic rollouts per skill from the start cell's centre)."""
from edl_torchrl.cli import edl_parser, mi_parser
from edl_torchrl.pipelines.edl import run_edl
from edl_torchrl.pipelines.mi import run_mi


def test_edl_covers_more_of_the_bottleneck_maze_than_reverse_mi(tmp_path):
    common = ["--epochs", "4", "--updates-per-epoch", "10", "--eval-rollouts", "5", "--no-progress", "--seed", "0"]
    common += ["--batch-episodes", "20"]
    edl = run_edl(edl_parser(maze="bottleneck").parse_settings([*common, "--vqvae-iterations", "3000", "--out",
                                                             str(tmp_path / "edl")]), "edl_bottleneck")
    mi = run_mi(mi_parser().parse_settings([*common, "--maze", "bottleneck", "--out", str(tmp_path / "rmi")]), "reverse_mi")
    # measured at this budget: EDL 0.49 / 0.56, reverse MI 0.16 / 0.05 (seeds 0 / 1)
    assert edl["cell_coverage"] >= mi["cell_coverage"] + 0.15, (edl["cell_coverage"], mi["cell_coverage"])
    assert edl["skills_outside_by_mean"] > mi["skills_outside_by_mean"]
