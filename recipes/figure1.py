"""The paper's Figure 1: forward MI, reverse MI and EDL skills on the bottleneck maze, with coverage numbers.

    python recipes/figure1.py                       # trains what is missing (paper budget), then plots
    python recipes/figure1.py --epochs 10 --seed 1
    python recipes/figure1.py --forward-mi-run runs/fmi --reverse-mi-run runs/rmi --edl-run runs/edl

Each panel comes from a run directory: a finished run there is reused (an unfinished one resumes), a missing
one is trained by its recipe's pipeline with this script's flags (the recipes' own vocabulary). All three
policies are then evaluated with one protocol: ``--eval-rollouts`` stochastic rollouts x 10 skills from the
start cell's centre. Writes ``figure1.png`` (forward MI, reverse MI, EDL, the paper's order) and
``figure1.json`` (cell coverage, skills ending outside the start room, I(S;Z) estimate per method) into
``--out`` (default ``runs/figure1_s<seed>``).
"""
import argparse
import sys
from pathlib import Path

import torch
from matplotlib.figure import Figure

from edl_torchrl.cli import edl_parser, make_parser, mi_parser
from edl_torchrl.eval import plot_skills, rollout_skills, save_figure
from edl_torchrl.pipelines.edl import run_edl
from edl_torchrl.pipelines.mi import run_mi
from edl_torchrl.pipelines.trained import load_skills
from edl_torchrl.utils import RunDir, write_json_atomic

PANELS = (("forward_mi", "Forward MI"), ("reverse_mi", "Reverse MI"), ("edl", "EDL"))


def parse_args(argv=None) -> argparse.Namespace:
    p = make_parser(__doc__, ["RunOptions", "LearnConfig", "DiscoverConfig"])
    for method, _ in PANELS:
        p.add_argument(f"--{method.replace('_', '-')}-run", dest=f"{method}_run", default=None,
                       help=f"{method}'s run directory (default runs/{method}_bottleneck_s<seed>; "
                            "edl: runs/edl_bottleneck_s<seed>)")
    return p.parse_args(argv)


def training_args(parser, args, **fixed) -> argparse.Namespace:
    """The method's recipe flags: its defaults, this script's values for the flags they share, and ``fixed``."""
    recipe_args = parser.parse_args([])
    for key, value in {**vars(args), **fixed}.items():
        if hasattr(recipe_args, key):
            setattr(recipe_args, key, value)
    return recipe_args


def main(argv=None) -> dict:
    args = parse_args(argv)
    seed = args.seed
    dirs = {m: Path(getattr(args, f"{m}_run") or (f"runs/edl_bottleneck_s{seed}" if m == "edl"
                                                   else f"runs/{m}_bottleneck_s{seed}")) for m, _ in PANELS}
    for method, _ in PANELS:  # train what is missing (an unfinished run resumes)
        if (dirs[method] / "stages.json").exists() and RunDir(dirs[method]).stage_done("evaluate"):
            continue
        if method == "edl":
            run_edl(training_args(edl_parser(maze="bottleneck"), args, out=str(dirs[method])), "edl_bottleneck")
        else:
            run_mi(training_args(mi_parser(), args, maze="bottleneck", out=str(dirs[method])), method)
    torch.set_num_threads(1)
    out = Path(args.out or f"runs/figure1_s{seed}")
    fig = Figure(figsize=(12, 4.3), layout="constrained")
    numbers = {}
    for ax, (method, title) in zip(fig.subplots(1, 3), PANELS):
        skills = load_skills(dirs[method])
        rollouts_per_skill = args.eval_rollouts
        rollouts = rollout_skills(skills.actor, skills.env, rollouts_per_skill=rollouts_per_skill,
                                  skill_ids=skills.skill_ids, start_state="center", seed=seed, keep_data=False)
        summary = rollouts.to_dict(skills.maze, inside=skills.maze.in_start_room, mutual_information=True)
        numbers[method] = {"run_dir": str(dirs[method]), "rollouts_per_skill": rollouts_per_skill,
                           **{k: summary[k] for k in ("cell_coverage", "skills_outside_by_mean", "skills_outside",
                                                      "num_skills", "mi", "mi_log_k")}}
        plot_skills(skills.maze, rollouts.positions, ax=ax, skill_ids=skills.skill_ids,
                    num_colors=10, title=f"{title}: coverage {summary['cell_coverage']:.2f}")
    save_figure(fig, out / "figure1.png")
    write_json_atomic(out / "figure1.json", {"maze": "bottleneck", "seed": seed, "start": "start cell centre",
                                             "methods": numbers})
    print(" | ".join(f"{m}: coverage {v['cell_coverage']:.2f}, {v['skills_outside_by_mean']}/{v['num_skills']} "
                     "skills outside the start room" for m, v in numbers.items()) + f" -> {out}", file=sys.stderr)
    return numbers


if __name__ == "__main__":
    main()
