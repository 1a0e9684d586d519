"""EDL + Sibling Rivalry on the bottleneck maze: the right panel of the paper's Figure 1 (the main job).

    python recipes/edl_bottleneck.py                      # paper budget: 50 epochs, writes runs/edl_bottleneck_s0
    python recipes/edl_bottleneck.py --epochs 10 --seed 1 --out runs/edl_bn_s1

The pipeline (``edl_torchrl.pipelines.edl.run_edl``, the same as ``recipes/edl.py`` with maze, reward and
explorer fixed):

1. Explore: 4096 states from the oracle, uniform over the 10 x 10 maze;
2. Discover: a VQ-VAE with 10 codes fit on them (50k Adam steps) -> 10 skill centroids tiling the maze;
3. Learn: 50 epochs x 50 PPO updates of EDL + Sibling Rivalry (sibling pairs, anti-goals, gamma = 1,
   3 x 128 policy / value nets as the original runs them, its Adam), the policy conditioned on the codebook
   vector;
4. Evaluate: 20 stochastic rollouts x 10 skills from the start cell's centre -> cell coverage, skills
   ending outside the start room, skills reaching their centroid, ``skills.png``, ``skills_by_epoch.png``,
   ``reward_landscapes.png``, ``discover/centroids.png``, ``discover/partition.png``, ``curves.png``.

The run directory holds the VQ-VAE (``discover/vqvae.pt``), the policy (``policy/learn.pt``, and
``checkpoint.pt`` every epoch), ``config.json`` and ``metrics.json`` (final values and per-epoch curves).
Re-running with the same ``--out`` resumes from the last finished stage or epoch checkpoint.
"""
from edl_torchrl.cli import edl_parser, run_main
from edl_torchrl.pipelines.edl import run_edl


def main(argv=None) -> dict:
    settings = edl_parser(__doc__, maze="bottleneck", reward="sr", explore="oracle").parse_settings(argv)
    return run_edl(settings, recipe="edl_bottleneck", default_out=f"runs/edl_bottleneck_s{settings.run.seed}")


if __name__ == "__main__":
    run_main(main)
