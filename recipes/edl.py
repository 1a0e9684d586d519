"""EDL on any maze: Explore -> Discover -> Learn -> Evaluate (Campos et al., 2020).

    python recipes/edl.py --maze square --reward sr --explore oracle --epochs 50 --seed 0
    python recipes/edl.py --maze square --reward dense              # EDL without Sibling Rivalry (ablation)
    python recipes/edl.py --maze tree --explore smm --smm-buffer runs/smm_tree_s0 --smm-epoch 5
    python recipes/edl.py --maze bottleneck --centroids docs/anchors/original_bottleneck_run1_centroids.json
    python recipes/edl.py --maze bottleneck --discover kmeans          # goals from k-means, not a VQ-VAE
    python recipes/edl.py --maze bottleneck --reward discriminator     # reverse MI on EDL's skills

Stages (``edl_torchrl.pipelines.edl.run_edl``; each an artifact in ``--out``, so a re-run resumes from the last
finished stage or epoch checkpoint, and a run directory of other settings is refused):

1. Explore: 4096 states from the oracle (uniform p(s)), or an SMM run's states (``--explore smm``).
2. Discover: a VQ-VAE fit on them (``discover/``: model, loss curve, centroids, code partition), or another
   registered model (``--discover kmeans``); or skip both with ``--centroids FILE.json`` (fixed goals).
3. Learn: PPO on the EDL reward of the frozen VQ-VAE, the policy conditioned on the codebook vector e_z.
   ``--reward sr`` (default, the original's EDL+SR): sibling pairs, gamma = 1, no final bootstrap, 3 hidden
   layers (as the original runs it); ``dense``: 1[d <= 0.15] - d (EDL without SR); ``loglik``:
   -||s' - c_z||^2 (the paper's); ``posterior``: q(z|s'); ``discriminator``: log q(z|s') - log p(z) with a
   discriminator trained alongside (the registry ``edl_torchrl.rewards.specs.EDL_REWARDS``).
4. Evaluate: 20 stochastic rollouts per skill from the start cell's centre: cell coverage, skills leaving
   the start room, skills reaching their centroid, I(S;Z); ``skills.png``, ``skills_by_epoch.png``,
   ``reward_landscapes.png`` (what the reward pays; Appendix Fig. 10 with ``loglik``), ``curves.png``; everything in ``metrics.json``.
"""
from edl_torchrl.cli import edl_parser, run_main
from edl_torchrl.pipelines.edl import run_edl


def main(argv=None) -> dict:
    return run_edl(edl_parser(__doc__).parse_settings(argv), recipe="edl")


if __name__ == "__main__":
    run_main(main)
