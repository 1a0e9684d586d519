"""How well the learned temporal distance (``--distance temporal``) sees the walls, beside the straight line.

    python benchmarks/temporal_distance_quality.py                    # bottleneck and tree, the recipe's phi
    python benchmarks/temporal_distance_quality.py --maze tree --updates 4000

The whole-maze issue names two wall-aware distances built from explored data: the graph over explored states
(``--distance graph``, the recipe's default) and ``||phi(a) - phi(b)||`` with phi trained on explored transitions
under METRA's step constraint (``--distance temporal``, :class:`~edl_torchrl.distances.TemporalDistance`). This
script fits the second as the recipe does (4096 oracle states, ``TemporalDistanceConfig``'s defaults) and scores
it and the straight line against the graph, on the same states:

* the rank correlation of the distance with the graph's, over 4000 random pairs of explored states;
* its ratio to the graph's on the pairs a wall separates: explored states less than 1 apart in the plane whose
  way round through the graph is at least 3 times as long (1 = sees the wall as the graph does; the straight
  line is at most 1/3 there);
* the share of held-out transitions whose phi step is more than 5 % longer than the step itself (the constraint).

The straight line is the baseline; the fit's seconds are printed beside it.
"""
from __future__ import annotations

import argparse
import time

import torch

from edl_torchrl.distances import ExploredGraphDistance, TemporalDistance, TemporalDistanceConfig
from edl_torchrl.distances.temporal import explored_transitions
from edl_torchrl.envs import get_maze, maze_names
from edl_torchrl.stages import explore_oracle

#: Pairs closer than NEAR in the plane whose graph distance is at least DETOUR times as long lie "across a wall".
NEAR, DETOUR = 1.0, 3.0


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--maze", nargs="+", default=["bottleneck", "tree"], choices=maze_names())
    parser.add_argument("--updates", type=int, default=TemporalDistanceConfig.updates, help="phi's Adam steps")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.updates < 1:
        parser.error("--updates must be >= 1")
    return args


def rank_correlation(x: torch.Tensor, y: torch.Tensor) -> float:
    rx, ry = x.argsort().argsort().float(), y.argsort().argsort().float()
    rx, ry = rx - rx.mean(), ry - ry.mean()
    return float((rx * ry).sum() / (rx.norm() * ry.norm()))


def score(distance, graph, states, held_out, seed: int) -> dict[str, float]:
    """The three figures of the module docstring for ``distance(a, b) -> [B]``."""
    a, b = states[torch.randint(states.shape[0], (2, 4000), generator=torch.Generator().manual_seed(seed))]
    plane = torch.cdist(states, states)
    i, j = (plane < NEAR).triu(1).nonzero(as_tuple=True)
    across = graph.pairwise(states[i], states[j]) >= DETOUR * plane[i, j]
    i, j = i[across], j[across]
    s, s_next = held_out
    with torch.no_grad():
        ratio = distance(states[i], states[j]) / graph.pairwise(states[i], states[j])
        return {"rank_corr": rank_correlation(distance(a, b), graph.pairwise(a, b)),
                "across_wall": float(ratio.median()) if ratio.numel() else float("nan"),
                "broken": float((distance(s, s_next) > 1.05 * (s_next - s).norm(dim=-1)).float().mean()),
                "pairs": int(i.numel())}


def main(argv=None) -> None:
    args = parse_args(argv)
    torch.set_num_threads(1)
    print(f"{'maze':10s} {'distance':22s} {'rank corr. with graph':>22s} {'across-wall / graph':>20s} "
          f"{'held-out broken':>16s} {'fit s':>7s}")
    for name in args.maze:
        maze = get_maze(name)
        states = explore_oracle(maze, 4096, generator=torch.Generator().manual_seed(args.seed))["observation"]
        graph = ExploredGraphDistance.build(states, maze, None, seed=args.seed)
        held_out = explored_transitions(maze, states[:1024], 1, torch.Generator().manual_seed(args.seed + 1))
        tic = time.perf_counter()
        phi = TemporalDistance.fit(states, maze, None, TemporalDistanceConfig(updates=args.updates), seed=args.seed)
        fit_s = time.perf_counter() - tic
        rows = [("straight line (baseline)", lambda a, b: (a - b).norm(dim=-1), 0.0), ("temporal (phi)", phi.pairwise, fit_s)]
        for label, distance, seconds in rows:
            r = score(distance, graph, states, held_out, args.seed + 2)
            print(f"{name:10s} {label:22s} {r['rank_corr']:22.3f} {r['across_wall']:20.3f} {r['broken']:16.3f} "
                  f"{seconds:7.1f}")
        print(f"{'':10s} ({r['pairs']} explored pairs < {NEAR:g} apart whose way round is >= {DETOUR:g}x as long; "
              f"phi's last step: {', '.join(f'{k} {v:.3g}' for k, v in phi.fit_summary.items())})")


if __name__ == "__main__":
    main()
