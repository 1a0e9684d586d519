"""Per-skill Sibling Rivalry diagnostics of a finished EDL+SR run: which skills succeed, which are trapped.

    python recipes/sr_skill_stats.py runs/edl_bottleneck_s0            # 100 sibling pairs per skill
    python recipes/sr_skill_stats.py runs/edl_bottleneck_s0 --pairs 20 --json stats.json

It rebuilds the run's env, reward and networks from its ``config.json`` (as ``recipes/edl.py`` does),
loads the VQ-VAE and the final policy, plays ``--pairs`` sibling pairs *per skill* with the training
rules (random start in the start cell, stochastic actions) and prints per skill: the centroid, how many
episodes succeed (end within 0.15 of it), are kept by the inclusion rule, end outside the start room
(mazes with one, e.g. the bottleneck), the mean return (± std), the mean return of the episodes ending
outside vs inside the room, and the critic's V(s0). A skill whose outside episodes score better than its
inside ones but which rarely leaves is stuck in a local optimum of the SR reward.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from edl import build_learner, build_parser  # noqa: E402

from edl_torchrl.envs import get_maze  # noqa: E402
from edl_torchrl.stages.discovery import DiscoverConfig, discover  # noqa: E402
from edl_torchrl.stages.exploration import load_states  # noqa: E402
from edl_torchrl.stages.learning import LearnResult  # noqa: E402


def skill_stats(run_dir: Path, pairs: int = 100, seed: int = 0) -> list[dict]:
    """Statistics of ``pairs`` sibling pairs for every skill in use of the EDL+SR run in ``run_dir``."""
    config = json.loads((run_dir / "config.json").read_text())["recipe"]
    if config.get("reward") != "sr":
        raise ValueError(f"{run_dir} is not an EDL+SR run (reward={config.get('reward')!r})")
    if not (run_dir / "policy" / "learn.pt").exists():
        raise FileNotFoundError(f"{run_dir}/policy/learn.pt is missing: the Learn stage has not finished")
    args = build_parser(maze=config["maze"]).parse_args(["--no-progress"])
    for key, value in config.items():
        setattr(args, key, value)
    args.num_pairs, args.no_progress = pairs, True
    maze = get_maze(args.maze, device=args.device)
    artifact = discover(load_states(run_dir / "explore"), DiscoverConfig(num_iterations=args.vqvae_iterations),
                        run_dir=run_dir / "discover", device=args.device, seed=args.seed, maze=maze, progress=False)
    _, _, actor, critic, source = build_learner(args, maze, artifact)
    LearnResult.load(run_dir / "policy", actor, critic, map_location=args.device)
    inside = maze.in_start_room if maze.start_room is not None else None
    centroids = artifact.centroids()
    rows = []
    torch.manual_seed(seed)
    for k in artifact.used_codes:
        batch, outcome = source.rollout_pairs(actor, skill_ids=torch.full((pairs,), k, dtype=torch.long))
        returns = batch.get(("next", "reward")).sum((-2, -1))
        with torch.no_grad():
            v0 = critic(batch[:, 0].clone()).get("state_value").squeeze(-1)
        row = {"skill": k, "centroid": [round(float(c), 2) for c in centroids[k]],
               "success": float(outcome.success.float().mean()), "included": float(outcome.include.float().mean()),
               "return": float(returns.mean()), "return_std": float(returns.std()), "v0": float(v0.mean())}
        if inside is not None:
            out = ~inside(batch.get(("next", "observation"))[:, -1])
            row["outside"] = float(out.float().mean())
            row["return_outside"] = float(returns[out].mean()) if out.any() else None
            row["return_inside"] = float(returns[~out].mean()) if (~out).any() else None
        rows.append(row)
    return rows


def _fmt(value) -> str:
    return f"{'—':>6}" if value is None else f"{value:6.2f}"


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="an EDL+SR run directory (recipes/edl.py --reward sr)")
    parser.add_argument("--pairs", type=int, default=100, help="sibling pairs per skill")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None, help="also write the rows here")
    args = parser.parse_args(argv)
    if args.pairs < 1:
        parser.error("--pairs must be >= 1")
    torch.set_num_threads(1)
    rows = skill_stats(args.run, args.pairs, args.seed)
    room = "outside" in rows[0]
    print("skill  centroid        success  kept" + ("  outside  ret_out  ret_in" if room else "")
          + "   return (std)     V(s0)")
    for r in rows:
        line = f"{r['skill']:5d}  ({r['centroid'][0]:5.2f}, {r['centroid'][1]:5.2f})  {r['success']:6.2f} {r['included']:5.2f}"
        if room:
            line += f"  {r['outside']:6.2f}  {_fmt(r['return_outside'])}  {_fmt(r['return_inside'])}"
        line += f"   {r['return']:6.2f} ({r['return_std']:5.2f})  {r['v0']:6.2f}"
        print(line)
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))
    return rows


if __name__ == "__main__":
    main()
