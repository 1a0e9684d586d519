"""Forward-MI (DADS-like) baseline: PPO skills rewarded by log q(s'|z) - log (1/K sum_i q(s'|z_i)) (§4.2).

    python recipes/forward_mi.py --maze bottleneck --epochs 50 --seed 0

The skill model is the reference's state-only unit-variance Gaussian q(s'|z) = N(mu(z), 1/2); the reward
uses logsumexp (the reference exponentiates and underflows far from the skill means). The steps are in
``recipes/mi_baseline.py``; outputs go to ``runs/forward_mi_<maze>_s<seed>`` by default.
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import mi_baseline  # noqa: E402


def main(argv=None) -> dict:
    return mi_baseline.main(argv, method="forward_mi", description=__doc__.splitlines()[0])


if __name__ == "__main__":
    main()
