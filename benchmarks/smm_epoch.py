"""Time one SMM epoch (1000 env steps, 1000 aux + 1000 SAC updates) and where the time goes.

Prints a markdown table: per-update cost of each part of a cycle (replay sampling with/without the reward
transform, aux update, SACLoss forward / backward / optimizer / target update) and the s/epoch of the full
explore_smm loop for the chosen settings, with the projected paper-budget time (50 epochs, 49k updates).

    python benchmarks/smm_epoch.py                   # defaults: reference networks, num_envs 1 and 10
    python benchmarks/smm_epoch.py --shared-policy   # one conditioned policy network (the reference code)
"""
from __future__ import annotations

import argparse
import time

import torch

torch.set_num_threads(1)

from edl_torchrl.stages.smm import SMM_STORED_KEYS, SMMConfig, SMMLearner, explore_smm  # noqa: E402


def _time(fn, repeats: int, chunks: int = 5) -> float:
    """ms per call: the best of ``chunks`` means over ``repeats // chunks`` calls (robust to a busy machine)."""
    for _ in range(10):
        fn()
    best = float("inf")
    per_chunk = max(repeats // chunks, 1)
    for _ in range(chunks):
        start = time.perf_counter()
        for _ in range(per_chunk):
            fn()
        best = min(best, (time.perf_counter() - start) / per_chunk * 1e3)
    return best


def part_timings(config: SMMConfig, repeats: int) -> dict[str, float]:
    """ms per call of each piece of one cycle, on a replay buffer filled with 5k random transitions."""
    from tensordict import TensorDict
    from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer

    from edl_torchrl.transforms import IntrinsicReward

    torch.manual_seed(0)
    learner = SMMLearner(config, "cpu")
    reference = SMMLearner(SMMConfig(**{**config.__dict__, "sac_loss": "torchrl"}), "cpu")
    n, K = 5000, config.num_skills
    z = torch.randint(0, K, (n,))
    onehot = torch.nn.functional.one_hot(z, K).float()
    flags = torch.zeros(n, 1, dtype=torch.bool)
    data = TensorDict({"observation": torch.rand(n, 2) * 4, "skill": onehot, "skill_id": z,
                       "action": torch.rand(n, 2) * 1.9 - 0.95,
                       "next": {"observation": torch.rand(n, 2) * 4, "skill": onehot, "skill_id": z,
                                "reward": torch.zeros(n, 1), "done": flags, "terminated": flags,
                                "truncated": flags}}, batch_size=[n])
    plain = TensorDictReplayBuffer(storage=LazyTensorStorage(n), sampler=RandomSampler(),
                                   batch_size=config.batch_size)
    relabel = TensorDictReplayBuffer(storage=LazyTensorStorage(n), sampler=RandomSampler(),
                                     batch_size=config.batch_size,
                                     transform=IntrinsicReward(learner.reward, extrinsic_key=None))
    plain.extend(data)
    relabel.extend(data)
    batch = relabel.sample()

    def forward(loss):
        return lambda: loss(batch)

    def forward_backward(owner):
        def run():
            out = owner.sac_loss(batch)
            owner.sac_optim.zero_grad(set_to_none=True)
            (out["loss_actor"] + out["loss_qvalue"]).backward()
        return run

    timings = {
        "replay sample (no transform)": _time(plain.sample, repeats),
        "replay sample + SMM reward (IntrinsicReward transform)": _time(relabel.sample, repeats),
        "aux update (disc CE + VAE loss, backward, Adam)": _time(lambda: learner.aux_update(batch), repeats),
    }
    for name, owner in (("SACLoss", reference), ("FusedSACLoss", learner)):
        timings[f"{name} forward"] = _time(forward(owner.sac_loss), repeats)
        timings[f"{name} forward + backward"] = _time(forward_backward(owner), repeats)
        timings[f"{name} full update (+ Adam + SoftUpdate)"] = _time(lambda: owner.sac_update(batch), repeats)
    timings["Adam step (actor + twin critics)"] = _time(learner.sac_optim.step, repeats)
    timings["SoftUpdate step"] = _time(learner.target_updater.step, repeats)
    return timings


def epoch_timing(config: SMMConfig) -> dict[str, float]:
    """Run explore_smm for 2 epochs (warm-up = first epoch) and report the second epoch's time split."""
    cfg = SMMConfig(**{**config.__dict__, "epochs": 2})
    artifact = explore_smm("square", cfg, run_dir=None, seed=0, progress=False)
    last = artifact.metrics[-1]
    return {k: v for k, v in last.items() if k.startswith("time_") or k in ("epoch_time", "updates")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shared-policy", action="store_true", help="one conditioned policy network")
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1, 10])
    parser.add_argument("--sac-loss", choices=["fused", "torchrl"], default="fused", help="for the epoch timing")
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--skip-epoch", action="store_true", help="only the per-part table")
    args = parser.parse_args()
    config = SMMConfig(separate_policies=not args.shared_policy)
    print(f"policy: {'shared' if args.shared_policy else 'separate (K stacked MLPs)'}, hidden {config.hidden}, "
          f"batch {config.batch_size}, torch threads {torch.get_num_threads()}\n")
    print("| part of a cycle | ms per call |\n|---|---|")
    for name, ms in part_timings(config, args.repeats).items():
        print(f"| {name} | {ms:.2f} |")
    if args.skip_epoch:
        return
    print("\n| num_envs | s/epoch | collect | aux (incl. sample) | SAC (incl. sample) | paper budget (50 epochs) |")
    print("|---|---|---|---|---|---|")
    for num_envs in args.num_envs:
        cfg = SMMConfig(separate_policies=not args.shared_policy, num_envs=num_envs, sac_loss=args.sac_loss)
        t = epoch_timing(cfg)
        per_epoch = t["epoch_time"]
        print(f"| {num_envs} | {per_epoch:.2f} | {t.get('time_collect', 0):.2f} | {t.get('time_aux_update', 0):.2f} "
              f"| {t.get('time_sac_update', 0):.2f} | {per_epoch * 49 / 60:.1f} min (+ warm-up epoch) |")


if __name__ == "__main__":
    main()
