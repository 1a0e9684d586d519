"""Forward-MI (DADS-like) baseline: PPO skills rewarded by log q(s'|z) - log 1/K sum_i q(s'|z_i) (§4.2).

    python recipes/forward_mi.py --maze bottleneck --epochs 50 --seed 0

The Gaussian skill model q(s'|z) (one-hot z -> 128 -> 128 -> mu(z)) trains on a batch of its own before each
PPO batch (``edl_torchrl.pipelines.mi.run_mi``); ``metrics.json`` also holds the skills' "goal states" mu(z_i)
(Appendix Fig. 7). Outputs as ``recipes/reverse_mi.py``, default ``runs/forward_mi_<maze>_s<seed>``.
"""
from edl_torchrl.cli import mi_parser, run_main
from edl_torchrl.pipelines.mi import run_mi


def main(argv=None) -> dict:
    return run_mi(mi_parser(__doc__).parse_settings(argv), method="forward_mi")


if __name__ == "__main__":
    run_main(main)
