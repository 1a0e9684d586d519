"""Seconds per learn-stage epoch of the MI baselines, with a breakdown (collection vs model vs PPO vs eval).

Runs the reference configuration (50 updates of 2500-transition PPO batches, 4 x 10 minibatches, the
two-batch discriminator schedule, 20 x K evaluation rollouts) for ``--epochs`` epochs and prints wall and
CPU seconds per section. ``--updates`` scales an epoch down (the per-epoch total is extrapolated to 50
updates from the measured per-update cost, evaluation counted once).

    python benchmarks/ppo_epoch.py --method reverse_mi --maze square
    python benchmarks/ppo_epoch.py --method forward_mi --updates 10
"""
from __future__ import annotations

import argparse
import time

import torch
from torchrl.envs import TransformedEnv

from edl_torchrl.envs import PointMazeEnv
from edl_torchrl.modules import GaussianSkillModel, SkillDiscriminator, make_beta_actor, make_value_critic
from edl_torchrl.rewards import ForwardMIReward, ReverseMIReward
from edl_torchrl.stages import LearnConfig, learn
from edl_torchrl.transforms import SkillPrior


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--method", choices=["reverse_mi", "forward_mi"], default="reverse_mi")
    parser.add_argument("--maze", default="square")
    parser.add_argument("--epochs", type=int, default=1)
    parser.add_argument("--updates", type=int, default=50, help="PPO batches per epoch (reference: 50)")
    parser.add_argument("--skills", type=int, default=10)
    parser.add_argument("--sampler", choices=["index", "replay_buffer"], default="index")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)

    config = LearnConfig(epochs=args.epochs, updates_per_epoch=args.updates, minibatch_sampler=args.sampler,
                         progress=False, seed=args.seed, checkpoint_every=0)
    k = args.skills
    env = TransformedEnv(PointMazeEnv(args.maze, num_envs=config.env_rows(True), max_steps=config.max_steps,
                                      device=args.device, seed=args.seed), SkillPrior(k, seed=args.seed, device=args.device))
    actor = make_beta_actor(2, k, device=args.device)
    critic = make_value_critic(2 + k, device=args.device)
    if args.method == "reverse_mi":
        reward = ReverseMIReward(SkillDiscriminator(k, device=args.device), k).to(args.device)
    else:
        reward = ForwardMIReward(GaussianSkillModel(k, device=args.device), k).to(args.device)

    cpu0, wall0 = time.process_time(), time.perf_counter()
    result = learn(env, actor, critic, config, reward=reward, device=args.device)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0

    sections = ("collect", "model", "reward", "gae", "ppo", "eval")
    rows = []
    for name in sections:
        per_epoch = [row.get(f"time_{name}", 0.0) for row in result.history]
        rows.append((name, sum(per_epoch) / len(per_epoch)))
    scale = 50 / args.updates
    print(f"method={args.method} maze={args.maze} K={k} updates/epoch={args.updates} epochs={args.epochs} "
          f"sampler={args.sampler} device={args.device} threads={torch.get_num_threads()}")
    print(f"{'section':10s} {'s/epoch':>9s} {'x50 updates':>12s}")
    total50 = 0.0
    for name, seconds in rows:
        scaled = seconds if name == "eval" else seconds * scale
        total50 += scaled
        print(f"{name:10s} {seconds:9.2f} {scaled:12.2f}")
    epoch_wall = sum(row["epoch_time"] for row in result.history) / len(result.history)
    print(f"{'epoch':10s} {epoch_wall:9.2f} {total50:12.2f}   (wall; sections sum {sum(s for _, s in rows):.2f})")
    print(f"process: wall {wall:.2f} s, cpu {cpu:.2f} s (cpu/wall {cpu / wall:.2f}; < 1 means the CPU was shared)")
    last = result.history[-1]
    print("last epoch:", {key: round(last[key], 3) for key in ("train_return", "eval_return", "cell_coverage",
                                                                  "disc_accuracy", "model_loss") if key in last})


if __name__ == "__main__":
    main()
