"""Wall time of the whole-maze variant against plain EDL+SR, side by side in one run (one thread).

    python benchmarks/whole_maze_overhead.py                 # 3 interleaved rounds of 10 PPO updates each
    python benchmarks/whole_maze_overhead.py --updates 50 --rounds 2
    python benchmarks/whole_maze_overhead.py --compile-ppo    # each arm also with --compile-ppo

Both learners are built by the recipes' own ``build_edl_learner`` on the original's run-1 centroids (the same
goals, seeds and budget); they differ only in ``--distance graph --shaping 1`` (and ``--start-curriculum``
with ``--curriculum``). Each round runs one Learn epoch of ``--updates`` PPO updates of 50 sibling pairs per
arm (after an untimed epoch of the same learner, so first-call costs such as ``torch.compile``'s stay out),
alternating arms so that a busy machine slows both alike; the best round of each is scaled to the paper's 50
updates per epoch. The graph's one-off build (farthest-point sampling, edges tested with the
simulator's step, all shortest paths) is timed on its own. The target: at most 1.5x EDL+SR's time per run.
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import torch

from edl_torchrl.distances import ExploredGraphDistance
from edl_torchrl.envs import get_maze
from edl_torchrl.pipelines.edl import build_edl_learner
from edl_torchrl.options import EDLOptions, RunOptions
from edl_torchrl.stages import FixedCentroids, LearnConfig, explore_oracle, learn

ANCHOR = Path(__file__).resolve().parents[1] / "docs" / "anchors" / "original_bottleneck_run1_centroids.json"


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--updates", type=int, default=10, help="PPO updates per timed epoch")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds per arm (the best is kept)")
    parser.add_argument("--curriculum", action="store_true", help="also time --start-curriculum 0.5")
    parser.add_argument("--compile-ppo", action="store_true", help="also time each arm with the PPO loss compiled")
    return parser.parse_args(argv)


def epoch_seconds(options: EDLOptions, maze, layout, distance, updates: int, compile_ppo: bool = False) -> float:
    """Seconds of the second of two Learn epochs of ``updates`` updates (fresh learner, seed 0, no evaluation):
    the first epoch holds the first-call costs."""
    config = LearnConfig(epochs=2, updates_per_epoch=updates, eval_every=0, progress=False, checkpoint_every=0,
                         compile=compile_ppo)
    learner = build_edl_learner(options, config, maze, layout, RunOptions(seed=0), distance)
    result = learn(learner.env, learner.actor, learner.critic, learner.config, **learner.learn_kwargs())
    return float(result.history[-1]["train_time"])


def main(argv=None) -> None:
    args = parse_args(argv)
    torch.set_num_threads(1)
    maze = get_maze("bottleneck")
    layout = FixedCentroids.from_json(ANCHOR, maze=maze)
    states = explore_oracle(maze, 4096, generator=torch.Generator().manual_seed(0))["observation"]
    tic = time.perf_counter()
    distance = ExploredGraphDistance.build(states, maze, layout.centroids())
    build_s = time.perf_counter() - tic
    plain = EDLOptions(maze="bottleneck")
    arms = {"EDL+SR (plain)": plain, "whole maze (graph + shaping)": dataclasses.replace(
        plain, distance="graph", shaping=1.0)}
    if args.curriculum:
        arms["whole maze + curriculum 0.5"] = dataclasses.replace(arms["whole maze (graph + shaping)"],
                                                                  start_curriculum=0.5)
    runs = {name: (options, False) for name, options in arms.items()}
    if args.compile_ppo:
        runs.update({f"{name}, compiled PPO": (options, True) for name, options in arms.items()})
    best = {name: float("inf") for name in runs}
    for _ in range(args.rounds):
        for name, (options, compile_ppo) in runs.items():
            best[name] = min(best[name], epoch_seconds(options, maze, layout, distance, args.updates, compile_ppo))
    scale = 50 / args.updates
    base = best["EDL+SR (plain)"] * scale
    print(f"graph build (one-off): {build_s:.2f} s ({distance.nodes.shape[0]} nodes)")
    print(f"{'arm':46s} {'s per epoch (50 updates)':>26s} {'x plain':>8s} {'paper budget, Learn':>20s}")
    for name in runs:
        seconds = best[name] * scale
        print(f"{name:46s} {seconds:26.2f} {seconds / base:8.2f} {50 * seconds / 60:17.1f} min")


if __name__ == "__main__":
    main()
