"""Per-skill Sibling Rivalry diagnostics of a finished EDL+SR run.

    python recipes/sr_skill_stats.py runs/edl_bottleneck_s0 [--pairs 100] [--json stats.json]

For every skill in use, plays ``--pairs`` sibling pairs from the training start rule and reports how often
episodes succeed (end within 0.15 of the centroid), are kept by the inclusion rule, end outside the start room
(where the maze has one) and with which returns, and the critic's V(s0) (``edl_torchrl.objectives.sr_skill_stats``).
"""
import argparse
import json
from pathlib import Path

import torch

from edl_torchrl.cli import run_main
from edl_torchrl.pipelines.sr_stats import sr_skill_stats
from edl_torchrl.pipelines.trained import load_skills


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
    rows = sr_skill_stats(load_skills(args.run), args.pairs, args.seed)
    room = "outside" in rows[0]
    print("skill  centroid        success  kept" + ("  outside  ret_out  ret_in" if room else "")
          + "   return (std)     V(s0)")
    for r in rows:
        line = f"{r['skill']:5d}  ({r['centroid'][0]:5.2f}, {r['centroid'][1]:5.2f})  {r['success']:6.2f} {r['included']:5.2f}"
        if room:
            line += f"  {r['outside']:6.2f}  {_fmt(r['return_outside'])}  {_fmt(r['return_inside'])}"
        print(line + f"   {r['return']:6.2f} ({r['return_std']:5.2f})  {r['v0']:6.2f}")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))
    return rows


if __name__ == "__main__":
    run_main(main)
