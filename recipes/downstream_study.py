"""The downstream study: on each task, flat PPO and a meta-controller over each set of trained skills, on
several seeds (Ray Tune sweeps of recipes/downstream.py), then success vs maze steps with 95 % CIs.

    python recipes/downstream_study.py --tasks bottleneck_far_corner bottleneck_above_room --seeds 0 1 2 3 4 \\
        --skills edl=runs/edl/seed_{seed} reverse_mi=runs/rmi/seed_{seed} forward_mi=runs/fmi/seed_{seed}

``--skills LABEL=PATTERN``: ``{seed}`` in the pattern stands for the seed, so seed s drives the skills of run s
(e.g. the seed_<s> directories of a sweep of recipes/edl_bottleneck.py). Every run is checked before any
trial starts. Trailing flags after ``--`` go to every trial (e.g. ``-- --epochs 5``). Writes
``<out>/<task>/<controller>/seed_<s>`` (the runs), ``<out>/downstream.md`` (table), ``downstream.json`` and
``downstream.png`` (curves); re-running resumes.
"""
import argparse
import sys

import torch

from edl_torchrl.cli import run_main
from edl_torchrl.downstream import TASKS
from edl_torchrl.pipelines.downstream_study import run_downstream_study
from edl_torchrl.studies import ClusterOptions


def parse_skills(items) -> dict:
    skills = {}
    for item in items:
        label, sep, pattern = item.partition("=")
        if not sep or not label or not pattern:
            raise ValueError(f"--skills takes LABEL=PATTERN, got {item!r}")
        skills[label] = pattern
    return skills


def main(argv=None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", choices=sorted(TASKS), required=True)
    parser.add_argument("--skills", nargs="+", default=[], metavar="LABEL=PATTERN")
    parser.add_argument("--seeds", type=int, nargs="+", required=True)
    parser.add_argument("--out", default="runs/downstream_study")
    ClusterOptions.add_arguments(parser)
    parser.add_argument("--cpus-per-trial", type=float, default=1.0,
                        help="CPUs reserved per trial (trials run one per CPU by default)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    try:
        skills = parse_skills(args.skills)
        numbers = run_downstream_study(args.out, args.tasks, skills, args.seeds, extra=extra,
                                       cluster=ClusterOptions.from_args(args),
                                       cpus_per_trial=args.cpus_per_trial)
    except ValueError as err:
        parser.error(str(err))
    print(open(f"{args.out}/downstream.md").read())
    return numbers


if __name__ == "__main__":
    run_main(main)
