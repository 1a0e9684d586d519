"""Maze physics: escapes per million random steps and ``Maze.move`` throughput, next to a baseline.

For each maze and corner rule, a long soak (``edl_torchrl.envs.soak_move``: uniform actions in
[-0.95, 0.95]^2, every 7th step a full diagonal push) counts steps that leave the free cells
(escapes) and steps whose chord passes through a wall. The same soak runs on the baseline
implementation of ``Maze`` (``edl_torchrl/envs/maze.py`` at git revision ``--baseline``, loaded
from this checkout's history), so the fix and what it fixed print side by side. Then the
throughput of ``move`` at ``--num-envs`` envs, baseline and current, interleaved, median of
``--repeats``.

With the ``"reference"`` rule wall crossings are expected: the original's 0.999 rule cuts wall
corners (in float64 too: compare the float64 rows, ``--float64``).

    python benchmarks/maze_physics.py [--steps 1e8] [--baseline eddc998] [--float64]
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import subprocess
import sys
import tempfile
import time

import torch

from edl_torchrl.envs import get_maze, soak_move

MAZES = ("bottleneck", "square", "corridor", "tree")


def load_baseline(revision: str):
    """The ``maze`` module as it was at ``revision`` (None if git or the revision is missing)."""
    try:
        source = subprocess.run(["git", "show", f"{revision}:edl_torchrl/envs/maze.py"], capture_output=True,
                                text=True, check=True, cwd=os.path.dirname(os.path.abspath(__file__))).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    path = os.path.join(tempfile.mkdtemp(), "baseline_maze.py")
    with open(path, "w") as f:
        f.write(source)
    spec = importlib.util.spec_from_file_location("baseline_maze", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["baseline_maze"] = module
    spec.loader.exec_module(module)
    return module


def soak_table(makers: dict, steps: int, num_envs: int, dtypes) -> None:
    print("| maze | rule | implementation | dtype | steps | escapes per M | wall crossings per M | seconds |")
    print("|---|---|---|---|---:|---:|---:|---:|")
    for rule in ("exact", "reference"):
        for name in MAZES:
            for label, make in makers.items():
                for dtype in (dtypes if label == "current" else (torch.float32,)):
                    start = time.perf_counter()
                    report = soak_move(make(name, rule), steps, num_envs=num_envs, seed=0, dtype=dtype)
                    print(f"| {name} | {rule} | {label} | {report.dtype} | {report.steps:.2e} | "
                          f"{report.per_million(report.escapes):.3f} ({report.escapes}) | "
                          f"{report.per_million(report.wall_crossings):.3f} ({report.wall_crossings}) | "
                          f"{time.perf_counter() - start:.0f} |", flush=True)


def throughput_table(makers: dict, num_envs: int, repeats: int, min_time: float) -> None:
    rates = {label: [] for label in makers}
    mazes = {label: make("bottleneck", "exact") for label, make in makers.items()}
    g = torch.Generator().manual_seed(0)
    actions = (torch.rand(50, num_envs, 2, generator=g) * 2 - 1) * 0.95
    start = mazes[next(iter(mazes))].sample_start(num_envs, generator=g)
    for _ in range(repeats + 1):  # the first round warms up
        for label, maze in mazes.items():
            pos, calls, t0 = start, 0, time.perf_counter()
            while time.perf_counter() - t0 < min_time:
                pos = maze.move(pos, actions[calls % 50], generator=g)
                calls += 1
            rates[label].append(calls * num_envs / (time.perf_counter() - t0))
    print(f"\n`Maze.move` throughput, bottleneck, {num_envs} envs, exact rule, "
          f"median of {repeats} interleaved rounds:\n")
    print("| implementation | steps/s |")
    print("|---|---:|")
    for label, values in rates.items():
        print(f"| {label} | {statistics.median(values[1:]) / 1e6:.2f} M |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=float, default=1e8, help="soak steps per maze, rule and implementation")
    parser.add_argument("--num-envs", type=int, default=16384)
    parser.add_argument("--baseline", default="eddc998", help="git revision of the baseline maze.py")
    parser.add_argument("--float64", action="store_true", help="also soak the current code in float64")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--min-time", type=float, default=1.0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    makers = {"current": lambda name, rule: get_maze(name, corner_rule=rule)}
    baseline = load_baseline(args.baseline)
    if baseline is None:
        print(f"(no baseline: git revision {args.baseline} is not available here)")
    else:
        makers[f"baseline {args.baseline}"] = lambda name, rule: baseline.get_maze(name, corner_rule=rule)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"threads=1, load average {load:.2f} on {os.cpu_count()} cores\n")
    throughput_table(makers, args.num_envs, args.repeats, args.min_time)
    print()
    dtypes = (torch.float32, torch.float64) if args.float64 else (torch.float32,)
    soak_table(makers, int(args.steps), args.num_envs, dtypes)


if __name__ == "__main__":
    main()
