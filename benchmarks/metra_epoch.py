"""Wall time of one METRA epoch against one EDL+SR Learn epoch, side by side in one run (one thread).

    python benchmarks/metra_epoch.py                   # 3 interleaved rounds of 10 batches each
    python benchmarks/metra_epoch.py --batches 25 --rounds 2

Both epochs are the same env steps (EDL+SR: 50 PPO batches of 50 sibling pairs of 50 steps; METRA: 50 batches
of 50 episodes of 50 steps, 50 phi + SAC updates after each). Each round times ``--batches`` of them per
method (after an untimed first epoch that holds the first-call costs), alternating methods so that a busy
machine slows both alike; the best round of each is scaled to 50 batches. This is the exchange rate of the
METRA study's "equal wall time" column: METRA's epoch e costs as much time as EDL+SR's epoch e x the ratio.
EDL+SR is built by the recipes' ``build_edl_learner`` on the original's run-1 centroids; evaluation is left out
of both (it is the same 20 rollouts per skill).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import torch

from edl_torchrl.envs import get_maze
from edl_torchrl.pipelines.edl import build_edl_learner
from edl_torchrl.options import EDLOptions, RunOptions
from edl_torchrl.stages import FixedCentroids, LearnConfig, MetraConfig, learn, train_metra

ANCHOR = Path(__file__).resolve().parents[1] / "docs" / "anchors" / "original_bottleneck_run1_centroids.json"


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batches", type=int, default=10, help="batches per timed epoch (an epoch has 50)")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds per method (the best is kept)")
    return parser.parse_args(argv)


def edl_seconds(maze, batches: int) -> float:
    """The second of two EDL+SR Learn epochs of ``batches`` PPO batches (seed 0, no evaluation)."""
    layout = FixedCentroids.from_json(ANCHOR, maze=maze)
    config = LearnConfig(epochs=2, updates_per_epoch=batches, eval_every=0, progress=False, checkpoint_every=0)
    learner = build_edl_learner(EDLOptions(maze=maze.name), config, maze, layout, RunOptions(seed=0))
    result = learn(learner.env, learner.actor, learner.critic, learner.config, **learner.learn_kwargs())
    return float(result.history[-1]["train_time"])


def metra_seconds(maze, batches: int, kind: str) -> float:
    """The second of two METRA epochs of ``batches`` batches (its defaults otherwise; evaluation not counted)."""
    config = MetraConfig(skill_kind=kind, epochs=2, steps_per_epoch=batches * 2500)
    result = train_metra(maze, config, seed=0, progress=False)
    return float(result.history[-1]["train_time"])


def main(argv=None) -> None:
    args = parse_args(argv)
    torch.set_num_threads(1)
    maze = get_maze("bottleneck")
    methods = {"EDL+SR": lambda: edl_seconds(maze, args.batches),
               "METRA, discrete": lambda: metra_seconds(maze, args.batches, "discrete"),
               "METRA, continuous": lambda: metra_seconds(maze, args.batches, "continuous")}
    best = {name: float("inf") for name in methods}
    for _ in range(args.rounds):
        for name, run in methods.items():
            best[name] = min(best[name], run())
    scale = 50 / args.batches
    base = best["EDL+SR"] * scale
    print(f"{'method':20s} {'s per epoch (125k env steps)':>30s} {'x EDL+SR':>9s}")
    for name in methods:
        print(f"{name:20s} {best[name] * scale:30.1f} {best[name] * scale / base:9.2f}")


if __name__ == "__main__":
    main()
