"""Reverse-MI (DIAYN-like) baseline: PPO skills rewarded by log q(z|s') - log p(z) (docs/reference.md §4.1).

    python recipes/reverse_mi.py --maze bottleneck --epochs 50 --seed 0

The discriminator q(z|s') (2 -> 128 -> 128 -> K on s') trains on a batch of its own before each PPO batch
(``edl_torchrl.pipelines.mi.run_mi``). Writes into ``--out`` (default ``runs/reverse_mi_<maze>_s<seed>``):
``config.json``, ``metrics.json`` (per-epoch curves and final values: cell coverage, skills leaving the start
room, eval return, discriminator accuracy, I(S;Z) estimate), ``skills.png``, ``random_states.png`` (an
untrained policy's states), ``curves.png``, TorchRL logs and checkpoints; a re-run resumes.
"""
from edl_torchrl.cli import mi_parser, run_main
from edl_torchrl.pipelines.mi import run_mi


def main(argv=None) -> dict:
    return run_mi(mi_parser(__doc__).parse_settings(argv), method="reverse_mi")


if __name__ == "__main__":
    run_main(main)
