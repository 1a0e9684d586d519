"""Throughput of the point-maze physics and env on one CPU thread (issue 2).

Measures steps/s (one step = one env advanced by one action) of
  * ``Maze.move`` (the §2.3 collision rule, random-walk positions and random actions),
  * ``PointMazeEnv.step`` (TorchRL ``EnvBase.step`` around the same physics), and
  * ``PointMazeEnv.rollout(50)`` with a fixed action tensor (reset + 50 steps, TorchRL's loop),
at several batch sizes; each figure is the median of ``--repeats`` timed repeats.
The original steps one env at a time in Python (its measured rate is in benchmarks/README.md, beside these).

    python benchmarks/env_throughput.py [--maze bottleneck] [--repeats 5] [--device cpu]
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

import torch

from edl_torchrl.envs import PointMazeEnv, get_maze


def _rate(run, steps_per_call: int, repeats: int, min_time: float) -> tuple[float, float]:
    """Medians over repeats of steps per wall-clock second and per CPU second of this process;
    each repeat calls ``run`` until ``min_time`` wall seconds have passed. On a shared machine
    the CPU-time rate is the better estimate of what an idle core would do."""
    run()  # warm-up
    wall_rates, cpu_rates = [], []
    for _ in range(repeats):
        calls, start, cpu_start = 0, time.perf_counter(), time.process_time()
        while True:
            run()
            calls += 1
            elapsed = time.perf_counter() - start
            if elapsed >= min_time:
                break
        cpu = max(time.process_time() - cpu_start, 1e-9)
        wall_rates.append(calls * steps_per_call / elapsed)
        cpu_rates.append(calls * steps_per_call / cpu)
    return statistics.median(wall_rates), statistics.median(cpu_rates)


def benchmark(maze_name: str, sizes: list[int], repeats: int, min_time: float, device: str) -> list[dict]:
    maze = get_maze(maze_name, device=device)
    rows = []
    for n in sizes:
        g = torch.Generator(device=device).manual_seed(0)
        actions = (torch.rand(50, n, 2, generator=g, device=device) * 2 - 1) * 0.95
        state = {"pos": maze.sample_start(n, generator=g), "t": 0}

        def move_step():
            state["pos"] = maze.move(state["pos"], actions[state["t"] % 50], generator=g)
            state["t"] += 1

        env = PointMazeEnv(maze, num_envs=n, device=device, seed=0)
        td = {"td": env.reset()}

        def env_step():  # keep the episode running: reset every 50 steps like an auto-reset would
            if state["t"] % 50 == 0:
                td["td"] = env.reset()
            td["td"] = env.step(td["td"].set("action", actions[state["t"] % 50]))["next"]
            state["t"] += 1

        rollout_env = PointMazeEnv(maze, num_envs=n, device=device, seed=0)
        fixed = actions[0]

        def env_rollout():
            rollout_env.rollout(50, policy=lambda observation: fixed, break_when_any_done=False)

        rows.append({
            "num_envs": n,
            "move": _rate(move_step, n, repeats, min_time),
            "env.step": _rate(env_step, n, repeats, min_time),
            "env.rollout": _rate(env_rollout, 50 * n, repeats, min_time),
        })
    return rows


def _fmt(rate: float) -> str:
    return f"{rate / 1e6:.2f} M" if rate >= 1e6 else f"{rate / 1e3:.1f} k"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maze", default="bottleneck")
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1, 64, 1024, 16384])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--min-time", type=float, default=0.3, help="seconds per timed repeat")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rows = benchmark(args.maze, args.num_envs, args.repeats, args.min_time, args.device)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"maze={args.maze} device={args.device} threads={torch.get_num_threads()} "
          f"load average={load:.2f} on {os.cpu_count()} cores; steps/s, median of {args.repeats} "
          "(wall clock / per CPU second of this process)\n")
    print("| num_envs | `Maze.move` | `PointMazeEnv.step` | `env.rollout(50)` |")
    print("|---:|---:|---:|---:|")
    for row in rows:
        cells = [f"{_fmt(row[key][0])} / {_fmt(row[key][1])}" for key in ("move", "env.step", "env.rollout")]
        print(f"| {row['num_envs']} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
