"""EDL + Sibling Rivalry with wall-aware distances: the whole-maze variant (bottleneck maze by default).

    python recipes/edl_whole_maze.py                      # paper budget: 50 epochs, writes runs/edl_whole_maze_s0
    python recipes/edl_whole_maze.py --maze tree --epochs 20 --seed 1
    python recipes/edl_whole_maze.py --centroids docs/anchors/original_bottleneck_run1_centroids.json
    python recipes/edl_whole_maze.py --shaping 0          # the graph distance in Sibling Rivalry only
    python recipes/edl_whole_maze.py --num-skills 40 --restart-dead-codes   # enough skills to cover the maze
    python recipes/edl_whole_maze.py --num-skills 40 --grow-skills 10   # 10 at a time, nearest first
    python recipes/edl_whole_maze.py --max-importance-ratio 0   # PPO's ratio uncapped, as the original

The pipeline is EDL's (``edl_torchrl.pipelines.edl.run_edl``, the flags of ``recipes/edl.py``) with one step
added between Discover and Learn:

1. Explore: 4096 oracle states (or ``--explore smm --smm-buffer RUN``: an SMM run's states);
2. Discover: a VQ-VAE with ``--num-skills`` codes fit on them (or ``--centroids FILE``);
3. Distance (``--distance graph``): a graph over ``--graph-nodes`` of the explored states whose edges are
   single unobstructed env steps, with all shortest paths (``distance/``, ``distance_landscapes.png``).
   Nothing reads the maze's walls: edges are tested with the simulator's step. A skill whose centroid the
   graph does not connect to the start is named, with its position, before training. ``--distance temporal``
   learns one instead, ``||phi(s) - phi(s')||`` with phi trained on explored transitions under METRA's step
   constraint: no graph, but blind to walls of zero thickness such as the bottleneck's (see the results);
4. Learn: PPO on EDL + Sibling Rivalry whose terminal term ``min(0, d(s_T, ag) - d(s_T, g))`` and inclusion
   rule use the graph distance, plus potential-based shaping ``--shaping w``: ``w (d(s, c_z) - d(s', c_z))``;
   PPO weighs each sample by at most ``--max-importance-ratio`` (3) times its advantage, so that one update
   late in training cannot undo skills that have converged;
5. Evaluate: as EDL (20 rollouts per skill from the start cell's centre): cell coverage, skills outside the
   start room, skills reaching their centroid, the same ``metrics.json`` keys and figures.

``docs/results/whole_maze.md`` measures each part against plain EDL+SR on the same seeds.
"""
from edl_torchrl.cli import WHOLE_MAZE_DEFAULTS, edl_parser, run_main
from edl_torchrl.pipelines.edl import run_edl


def main(argv=None) -> dict:
    settings = edl_parser(__doc__, **WHOLE_MAZE_DEFAULTS).parse_settings(argv)
    return run_edl(settings, recipe="edl_whole_maze", default_out=f"runs/edl_whole_maze_s{settings.run.seed}")


if __name__ == "__main__":
    run_main(main)
