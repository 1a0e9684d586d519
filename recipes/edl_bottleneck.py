"""EDL + Sibling Rivalry on the bottleneck maze: the right panel of the paper's Figure 1.

    python recipes/edl_bottleneck.py                      # paper budget: 50 epochs, writes runs/edl_bottleneck_s0
    python recipes/edl_bottleneck.py --epochs 10 --seed 1 --out runs/edl_bn_s1

The pipeline (``recipes/edl.py`` holds the shared steps; each stage is one visible call there):

1. Explore: 4096 states from the oracle, uniform over the 10 x 10 maze;
2. Discover: a VQ-VAE with 10 codes fit on them (50k Adam steps) -> 10 skill centroids tiling the maze;
3. Learn: 50 epochs x 50 PPO updates of EDL + Sibling Rivalry (sibling pairs, anti-goals, gamma = 1,
   3 x 128 policy / value nets as the reference runs them), the policy conditioned on the codebook vector;
4. Evaluate: 20 stochastic rollouts x 10 skills from the start cell's centre -> ``cell_coverage``,
   skills ending outside the start room, ``skills.png``, ``reward_landscapes.png`` (Appendix Fig. 10),
   ``discover/centroids.png`` and ``discover/partition.png``, ``curves.png``.

The run directory holds the VQ-VAE (``discover/vqvae.pt``), the policy (``policy/learn.pt``, and
``checkpoints/last.pt`` every epoch), ``config.json`` and ``metrics.json`` (final values and per-epoch curves).
Re-running with the same ``--out`` resumes from the last finished stage or epoch checkpoint.
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from edl import build_parser, run  # noqa: E402


def main(argv=None) -> dict:
    parser = build_parser(__doc__, maze="bottleneck", reward="sr", explore="oracle")
    args = parser.parse_args(argv)
    if args.out is None:
        args.out = f"runs/edl_bottleneck_s{args.seed}"
    return run(args)


if __name__ == "__main__":
    main()
