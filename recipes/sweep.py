"""Run a recipe over a grid of flag values x seeds as Ray Tune trials, then summarise with CIs.

    python recipes/sweep.py run edl_bottleneck --seeds 0 1 2 3 4 --grid adam=original,torch -- --epochs 10
    python recipes/sweep.py run reverse_mi --seeds 0 1 --address head:6379 --storage s3://bucket/sweeps   # a cluster
    python recipes/sweep.py summarize runs/sweeps/edl_bottleneck-1a2b3c4d --epochs 10 50
    python recipes/sweep.py summarize runs/a runs/b --labels fixed per_seed --out runs/a_vs_b   # side by side
    python recipes/sweep.py status runs/a runs/b          # which trials are done, where the others are, time left
    python recipes/sweep.py status runs --brief           # one line for every sweep under runs/
    python recipes/sweep.py archive runs/a --out docs/results/data/a   # what summarize reads, small enough to keep

``run``: one single-threaded trial per CPU (``ray.init()`` on this machine, or ``--address`` of a running
Ray cluster); each trial writes the recipe's usual run directory ``<out>/<setting>/seed_<s>``. Flags after
``--`` go to every trial. Re-running the same command skips finished trials and resumes the others from
their checkpoints. On a cluster (``--address``) the checkout goes to every node with Ray's ``runtime_env``;
with ``--storage`` (a path every node sees, or an ``s3://`` / ``gs://`` URI) the trials run on the nodes' own
disks, are mirrored there as they run and fetched into ``--out``, and a rerun resumes them from there.
Bad recipes, flags, values, directories or storage are refused before anything runs. At the end
the sweep is summarised as by ``summarize``; Ctrl-C stops the trials, says how many are unfinished and exits 130
(no summary).

``summarize``: ``summary.md`` (every final metric, the trials' wall time ``run_minutes`` among them, and
per-epoch metrics at ``--epochs``, as mean [95 % bootstrap CI] (n) per setting, differences from the first
setting, per-skill means, and per seed when the recipe evaluates goals: live skills, the first epoch all
reach, the last epoch's count, its run time), ``summary.csv``,
``curves.png`` (per-epoch curves with CI bands) and ``skills.png`` (per-skill heat maps, mean over seeds) in
the sweep directory; several directories are summarised side by side into ``--out``.

``status``: per trial, finished (its time and main metrics), running (its stage or epoch, seconds per epoch
and time left), stopped (rerun the sweep's command to resume it) or not started, and about how long the
sweep has left; read from the files alone, so it works while the sweep runs and after it stopped.

``archive``: each finished trial's ``metrics.json``, ``config.json`` and ``trial_done.json`` (floats rounded
to ``--digits`` significant digits) copied into ``--out``, laid out as the sweep, so that ``summarize`` and
``status`` read it after the run directories are gone; archiving another sweep directory of the same recipe,
grid and flags into the same ``--out`` adds its seeds (trials already there are kept).
"""
from __future__ import annotations

import argparse
import sys

from edl_torchrl.cli import RECIPES
from edl_torchrl.studies import (ClusterOptions, SweepError, SweepSpec, archive_sweep, parse_grid, render_status,
                                 run_sweep, summarize_sweep, summarize_sweeps)


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser("run", help="run (or resume) a sweep")
    run.add_argument("recipe", choices=sorted(RECIPES))
    run.add_argument("--seeds", type=int, nargs="+", required=True)
    run.add_argument("--grid", nargs="*", default=[], metavar="FLAG=V1,V2",
                     help="flag values to sweep; FLAG is a recipe flag, or a config field's name when one flag "
                     "sets it (lr: --learn-lr)")
    run.add_argument("--out", default=None, help="sweep directory (default runs/sweeps/<recipe>-<hash of the grid>)")
    ClusterOptions.add_arguments(run)
    run.add_argument("--cpus-per-trial", type=float, default=1.0)
    run.add_argument("--gpus-per-trial", type=float, default=0.0)
    run.add_argument("--epochs-in-summary", type=int, nargs="*", default=[], help="as summarize --epochs")
    summarize = commands.add_parser("summarize", help="summary.md, summary.csv, curves.png, skills.png of sweeps")
    summarize.add_argument("directories", nargs="+", metavar="directory")
    summarize.add_argument("--out", default=None, help="where a summary of several sweeps goes (required for several)")
    summarize.add_argument("--labels", nargs="*", default=None,
                           help="one label per directory (default: their names); directories with the same label "
                                "are pooled (their seeds must differ)")
    summarize.add_argument("--epochs", type=int, nargs="*", default=[], help="also tabulate per-epoch metrics here")
    summarize.add_argument("--curves", nargs="*", default=None, help="per-epoch metrics to draw (default: the main ones)")
    summarize.add_argument("--window", type=int, nargs=2, default=None, metavar=("FIRST", "LAST"),
                           help="also tabulate each per-epoch metric's minimum and mean over these epochs (whether a "
                                "result held)")
    status = commands.add_parser("status", help="which trials of sweeps are done, running or stopped, and time left")
    status.add_argument("directories", nargs="+", metavar="directory",
                        help="sweep directories, or directories holding sweeps (every sweep below is shown)")
    status.add_argument("--brief", action="store_true", help="one line per sweep")
    archive = commands.add_parser("archive", help="copy a sweep's results (not its checkpoints) where summarize reads "
                                                  "them after the runs are gone")
    archive.add_argument("directory", help="a sweep directory")
    archive.add_argument("--out", required=True, help="the archive (new, or an archive of the same sweep: seeds add)")
    archive.add_argument("--digits", type=int, default=5, help="significant digits kept of every float")
    extra = []
    if "--" in argv:
        extra = argv[argv.index("--") + 1:]
        argv = argv[:argv.index("--")]
    args = parser.parse_args(argv)
    args.extra = extra
    return args


def main(argv: list[str] | None = None) -> None:
    args = parse_args(sys.argv[1:] if argv is None else list(argv))
    try:
        if args.command == "run":
            spec = SweepSpec(recipe=args.recipe, seeds=tuple(args.seeds), grid=parse_grid(args.grid),
                             extra=tuple(args.extra))
            out = run_sweep(spec, args.out, cpus_per_trial=args.cpus_per_trial, gpus_per_trial=args.gpus_per_trial,
                            cluster=ClusterOptions.from_args(args))
            print(f"sweep: summary in {summarize_sweep(out, epochs=args.epochs_in_summary)}")
        elif args.command == "status":
            print(render_status(args.directories, brief=args.brief))
        elif args.command == "archive":
            print(f"sweep: {archive_sweep(args.directory, args.out, digits=args.digits).summary()}")
        elif len(args.directories) == 1 and args.out is None:
            print(summarize_sweep(args.directories[0], epochs=args.epochs, curves=args.curves,
                                  window=args.window).read_text())
        else:
            if args.out is None:
                raise SweepError("summarizing several sweeps needs --out DIR")
            print(summarize_sweeps(args.directories, args.out, epochs=args.epochs, curves=args.curves,
                                   labels=args.labels, window=args.window).read_text())
    except SweepError as err:
        sys.exit(f"sweep: {err}")
    except KeyboardInterrupt as err:  # SweepInterrupted says how many trials are left; a bare Ctrl-C says nothing
        print(f"sweep: {str(err) or 'interrupted; rerun the same command to resume'}", file=sys.stderr)
        sys.exit(130)


if __name__ == "__main__":
    main()
