"""The paper's figures, one command each, trained from scratch (resumable with the same --out).

    python recipes/paper.py fig3                     # default budget (docs/results/paper.md: measured time per figure)
    python recipes/paper.py fig3 --epochs 50         # the paper's budget (3 seeds)
    python recipes/paper.py fig6                     # Appendix A, exact: no training

Figures: fig1 (bottleneck: forward MI, reverse MI, EDL, and EDL's whole-maze variant), fig2 (square maze: reverse MI, forward MI, EDL with
oracle and with SMM states), fig3 (corridor: how much each method's skills depend on the start state), fig4
(tree maze, and EDL with a prior over the left half), fig6 (Appendix A: rewards of known vs novel states),
fig7 (forward MI's goal states vs EDL's centroids), fig8 / fig9 / fig10 (forward-MI reward landscapes /
reverse-MI posteriors / EDL rewards, with rollouts), fig11 (EDL skill interpolation). Runs go to
``<out>/runs/<maze>/<run>/default/seed_<s>`` (Ray Tune sweeps of the recipes, shared between figures: fig1
and fig7-11 reuse the same bottleneck runs); ``<out>/<figure>.png`` and ``<out>/<figure>.json`` hold the
figure and its numbers (mean and 95 % CI over seeds where several ran). Resume with the same ``--out``
given the same way (the SMM-reading runs store its path as typed).
"""
import argparse
import json

import torch

from edl_torchrl.cli import run_main
from edl_torchrl.paper import DEFAULTS, FIGURES, run_figure
from edl_torchrl.studies import ClusterOptions


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("figure", choices=FIGURES,
                        help="; ".join(f"{f}: {what} (default {s} seed(s), {e} epochs)" for f, (s, e, what) in DEFAULTS.items()))
    parser.add_argument("--seeds", type=int, nargs="+", default=None,
                        help="the seeds to run, as in recipes/sweep.py (default: 0..N-1 for the figure's N)")
    parser.add_argument("--epochs", type=int, default=None, help="Learn epochs of every run (default: the figure's)")
    parser.add_argument("--out", default="runs/paper")
    ClusterOptions.add_arguments(parser)
    args = parser.parse_args(argv)
    if args.seeds is not None and (len(set(args.seeds)) != len(args.seeds) or min(args.seeds) < 0):
        parser.error(f"--seeds must be distinct non-negative seeds, got {args.seeds}")
    if args.epochs is not None and args.epochs < 1:
        parser.error("--epochs must be >= 1")
    torch.set_num_threads(1)
    numbers = run_figure(args.figure, seeds=args.seeds, epochs=args.epochs, out=args.out,
                         cluster=ClusterOptions.from_args(args))
    print(json.dumps({k: v for k, v in numbers.items() if k not in ("reverse", "forward")}, indent=1)[:3000])
    return numbers


if __name__ == "__main__":
    run_main(main)
