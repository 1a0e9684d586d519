"""Sweep throughput: trials per hour of ``recipes/sweep.py`` (Ray Tune) next to one process running the same
trials one after another, and Ray's wall overhead per trial.

The same ``--trials`` recipe runs (default: reverse MI on the square maze, 2 epochs, seeds 0..n-1) three ways:

* **direct**: one after another, each ``python recipes/<recipe>.py ...`` as a user runs it (the baseline);
* **sweep, one at a time** (``--cpus-per-trial`` = all cores): the same work through Ray; its extra wall
  time over *direct*, per trial, is the sweep's overhead (Ray start-up, scheduling, the trial wrapper);
* **sweep, one per core** (the default sweep).

    python benchmarks/sweep_throughput.py [--trials 6] [-- RECIPE FLAGS]

Run it on an otherwise idle machine: the three rows share its cores one after another.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from edl_torchrl.studies import SweepSpec, run_sweep

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_FLAGS = ["--maze", "square", "--epochs", "2"]


def run_direct(recipe: str, seeds: list[int], flags: list[str], out: Path) -> tuple[float, list[float]]:
    """Total wall time and per-trial wall times of the trials run one after another."""
    times = []
    start = time.perf_counter()
    for seed in seeds:
        tic = time.perf_counter()
        argv = [sys.executable, str(ROOT / "recipes" / f"{recipe}.py"), *flags, "--seed", str(seed),
                "--out", str(out / f"seed_{seed}"), "--no-progress"]
        done = subprocess.run(argv, capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"direct trial failed: {done.stderr[-2000:]}")
        times.append(time.perf_counter() - tic)
    return time.perf_counter() - start, times


def run_swept(recipe: str, seeds: list[int], flags: list[str], out: Path, cpus_per_trial: float) -> float:
    start = time.perf_counter()
    run_sweep(SweepSpec(recipe=recipe, seeds=tuple(seeds), extra=tuple(flags)), out, cpus_per_trial=cpus_per_trial)
    return time.perf_counter() - start


def main(argv=None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    flags = argv[argv.index("--") + 1:] if "--" in argv else DEFAULT_FLAGS
    argv = argv[:argv.index("--")] if "--" in argv else argv
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--recipe", default="reverse_mi")
    parser.add_argument("--trials", type=int, default=6)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    cores = os.cpu_count() or 1
    seeds = list(range(args.trials))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        direct, trial_times = run_direct(args.recipe, seeds, flags, tmp / "direct")
        one_at_a_time = run_swept(args.recipe, seeds, flags, tmp / "sweep_serial", cpus_per_trial=cores)
        parallel = run_swept(args.recipe, seeds, flags, tmp / "sweep_parallel", cpus_per_trial=1)
    per_trial = sum(trial_times) / len(trial_times)
    overhead = (one_at_a_time - direct) / args.trials
    rows = [("direct, one after another (baseline)", direct), (f"sweep, one at a time (cpus-per-trial {cores})",
                                                               one_at_a_time),
            (f"sweep, {cores} at a time (cpus-per-trial 1)", parallel)]
    print(f"{args.trials} trials of {args.recipe} {' '.join(flags)} on {cores} cores; one trial alone: {per_trial:.1f} s")
    print(f"{'how':48s} {'wall s':>8s} {'trials/h':>9s} {'vs direct':>9s}")
    for name, wall in rows:
        print(f"{name:48s} {wall:8.1f} {3600 * args.trials / wall:9.1f} {direct / wall:8.2f}x")
    print(f"sweep overhead per trial (one at a time minus direct): {overhead:.2f} s = {100 * overhead / per_trial:.1f} % "
          f"of a trial")


if __name__ == "__main__":
    main()
