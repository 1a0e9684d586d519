"""One PPO update (4 passes x 10 minibatches of a 2500-transition batch), eager against ``--compile-ppo``,
side by side in one run (one thread).

    python benchmarks/ppo_update_compile.py                  # 3 interleaved rounds of 3 updates per arm
    python benchmarks/ppo_update_compile.py --rounds 5
    python benchmarks/ppo_update_compile.py --varying     # batches of 41-50 episodes, as Sibling Rivalry's vary

Both arms update copies of the same actor and critic (EDL's Beta policy and value net, 10 skills) on the same
batch of bottleneck episodes with TorchRL's ``ClipPPOLoss`` at the reference settings; the compiled arm's first
update, which compiles, is timed on its own (with ``--varying``, the warm-up pass over every batch size, in
which the loss recompiles once for a dynamic batch dimension). Rounds alternate arms so that a busy machine slows both alike, and
the best round of each is kept.
"""
from __future__ import annotations

import argparse
import copy
import time

import torch
from torchrl.envs import TransformedEnv

from edl_torchrl.envs import PointMazeEnv
from edl_torchrl.modules import make_beta_actor, make_value_critic
from edl_torchrl.stages import LearnConfig, PPOUpdater
from edl_torchrl.stages.learn_components import make_ppo_loss
from edl_torchrl.transforms import SkillPrior


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds per arm (the best is kept)")
    parser.add_argument("--updates", type=int, default=3, help="PPO updates per round")
    parser.add_argument("--varying", action="store_true", help="batch sizes that vary from update to update")
    return parser.parse_args(argv)


#: Episodes per batch with ``--varying``: Sibling Rivalry keeps a varying number of the 50 collected per update.
VARYING_EPISODES = (50, 46, 43, 48, 41, 45, 49, 44)


def ppo_batch(skills: int = 10):
    """Actor, critic and one batch of 50 episodes of 50 steps with random advantages and value targets."""
    env = TransformedEnv(PointMazeEnv("bottleneck", num_envs=50, max_steps=50, seed=0), SkillPrior(skills, seed=0))
    torch.manual_seed(0)
    actor, critic = make_beta_actor(2, skills), make_value_critic(2 + skills)
    with torch.no_grad():
        batch = env.rollout(50, actor, break_when_any_done=False)
        critic(batch)
    generator = torch.Generator().manual_seed(0)
    batch.set("advantage", torch.randn(batch.shape + (1,), generator=generator))
    batch.set("value_target", torch.randn(batch.shape + (1,), generator=generator))
    return actor, critic, batch


def make_updater(actor, critic, compile_ppo: bool) -> PPOUpdater:
    config = LearnConfig()
    return PPOUpdater(make_ppo_loss(actor, critic, config), actor, critic, lr=config.lr, eps=config.adam_eps,
                      adam=config.adam, epochs=config.ppo_epochs, minibatches=config.num_minibatches,
                      generator=torch.Generator().manual_seed(0), compile=compile_ppo)


def main(argv=None) -> None:
    args = parse_args(argv)
    torch.set_num_threads(1)
    actor, critic, batch = ppo_batch()
    batches = [batch[:n] for n in VARYING_EPISODES] if args.varying else [batch]
    updaters = {}
    for name, compile_ppo in (("eager", False), ("compiled", True)):
        updaters[name] = make_updater(copy.deepcopy(actor), copy.deepcopy(critic), compile_ppo)
        tic = time.perf_counter()
        for each in batches:
            updaters[name].update(each.clone())
        print(f"{name}: first {len(batches)} update(s) {time.perf_counter() - tic:.2f} s")
    best = {name: float("inf") for name in updaters}
    for _ in range(args.rounds):
        for name, updater in updaters.items():
            tic = time.perf_counter()
            for i in range(args.updates):
                updater.update(batches[i % len(batches)].clone())
            best[name] = min(best[name], (time.perf_counter() - tic) / args.updates)
    print(f"{'arm':10s} {'s per update (40 steps)':>24s} {'x eager':>8s} {'50 updates (one epoch)':>24s}")
    for name, seconds in best.items():
        print(f"{name:10s} {seconds:24.3f} {best['eager'] / seconds:8.2f} {50 * seconds:21.1f} s")


if __name__ == "__main__":
    main()
