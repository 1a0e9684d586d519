"""Reverse-MI (DIAYN-like) baseline: PPO skills rewarded by log q(z|s') - log p(z) (docs/reference.md §4.1).

    python recipes/reverse_mi.py --maze bottleneck --epochs 50 --seed 0

The discriminator q(z|s') (2 -> 128 -> 128 -> K on s') trains on a batch of its own before each PPO batch.
The steps are in ``recipes/mi_baseline.py``; outputs go to ``runs/reverse_mi_<maze>_s<seed>`` by default.
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import mi_baseline  # noqa: E402


def main(argv=None) -> dict:
    return mi_baseline.main(argv, method="reverse_mi", description=__doc__.splitlines()[0])


if __name__ == "__main__":
    main()
