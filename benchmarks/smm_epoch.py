"""SMM speed: the per-cycle update cost before and after issue 15's changes, next to a plain-torch floor,
and whole epochs of ``explore_smm`` with the paper-budget projection, all in one run.

A cycle is what SMM does per env step once the buffer is warm: sample an aux and a SAC minibatch (the SAC
one with the SMM reward recomputed), one aux step (discriminator + VAE) and one SAC step (actor, twin
critics, soft target update). Settings compared (everything else at the defaults):

* before: every policy head on every row (``policy_routing="dense"``), the aux and SAC steps in turn
  (``joint_update=False``) and denormal floats computed as such (``flush_denormals=False``): the library's
  settings before issue 15 (the code around them, e.g. the target update, is today's);
* now: each row through its own head (``"gather"``), both steps as one backward + one Adam step, denormals
  flushed to zero while training;
* floor: the same networks (policy, twin critics, discriminator, VAE encoder and decoder) as plain
  ``nn.Sequential`` MLPs, forward + backward + one fused Adam step, no sampling and no TorchRL
  (``--compiled-floor``: also with the forward and backward through ``torch.compile``);
* ``--compiled-update``: "now" with ``SMMConfig.speed.compile_update``: the joint loss, forward and backward,
  through ``torch.compile`` as one graph (cycle and epoch rows).

The cycle rows start from fresh networks; the epoch rows train, so they also show what denormals cost once
dead units' Adam moments have decayed into them (``now, denormals not flushed``).

    python benchmarks/smm_epoch.py [--repeats 300] [--epochs 4] [--shared-policy] [--compiled-floor] [--compiled-update]
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import time

import torch
from torch import nn

from edl_torchrl.stages import SMMConfig, SMMLearner, explore_smm, make_smm_replay_buffer


def _ms(fn, repeats: int, chunks: int = 5) -> float:
    """ms per call: the best of ``chunks`` means over ``repeats // chunks`` calls (robust to a busy machine)."""
    for _ in range(20):
        fn()
    best, per_chunk = float("inf"), max(repeats // chunks, 1)
    for _ in range(chunks):
        start = time.perf_counter()
        for _ in range(per_chunk):
            fn()
        best = min(best, (time.perf_counter() - start) / per_chunk * 1e3)
    return best


def _transitions(n: int, num_skills: int):
    from tensordict import TensorDict

    z = torch.randint(0, num_skills, (n,))
    onehot = torch.nn.functional.one_hot(z, num_skills).float()
    flags = torch.zeros(n, 1, dtype=torch.bool)
    return TensorDict({"observation": torch.rand(n, 2) * 4, "skill": onehot, "skill_id": z,
                       "action": torch.rand(n, 2) * 1.9 - 0.95,
                       "next": {"observation": torch.rand(n, 2) * 4, "skill": onehot, "skill_id": z,
                                "reward": torch.zeros(n, 1), "done": flags, "terminated": flags,
                                "truncated": flags}}, batch_size=[n])


def cycle_ms(config: SMMConfig, repeats: int) -> float:
    """ms per cycle (``SMMLearner.update_from``: the replay sampling, the SMM reward, the aux and SAC steps)
    on a 5k-transition buffer
    (with ``compile_update``, compile time excluded: the warm-up calls compile)."""
    torch.manual_seed(0)
    learner = SMMLearner(config, "cpu")
    replay = make_smm_replay_buffer(5000)
    replay.extend(_transitions(5000, config.num_skills))
    return _ms(lambda: learner.update_from(replay), repeats)


def floor_ms(config: SMMConfig, repeats: int, compiled: bool = False) -> float:
    """The same networks' arithmetic in plain torch: forward + backward + one fused Adam step per cycle
    (``compiled``: the forward and backward through ``torch.compile``, the best case for kernel overhead)."""
    def mlp(sizes):
        layers = [m for a, b in zip(sizes[:-1], sizes[1:]) for m in (nn.Linear(a, b), nn.ReLU())]
        return nn.Sequential(*layers[:-1])

    h, k, b = list(config.hidden), config.num_skills, config.batch_size
    actor, q1, q2 = mlp([2 + k, *h, 4]), mlp([4 + k, *h, 1]), mlp([4 + k, *h, 1])
    disc, encoder, decoder = mlp([2, *h, k]), mlp([2 + k, *h, 2 * config.vae_code_size]), mlp([config.vae_code_size, *h, 2 + k])
    params = [p for m in (actor, q1, q2, disc, encoder, decoder) for p in m.parameters()]
    optimizer = torch.optim.Adam(params, lr=1e-3, fused=True)
    s, sa, s2 = torch.randn(b, 2 + k), torch.randn(b, 4 + k), torch.randn(b, 2)

    def loss():
        with torch.no_grad():  # the SAC target (actor and twin critics at s') and the recomputed SMM reward
            actor(s)
            target = torch.min(q1(sa), q2(sa))
            disc(s2), decoder(encoder(s)[:, :config.vae_code_size])
        q_loss = (q1(sa) - target).pow(2).mean() + (q2(sa) - target).pow(2).mean()
        new = torch.cat([s[:, :2], actor(s)[:, :2], s[:, 2:]], -1)
        actor_loss = -torch.min(q1(new), q2(new)).mean()
        aux_loss = disc(s2).logsumexp(-1).mean() + decoder(encoder(s)[:, :config.vae_code_size]).pow(2).mean()
        return q_loss + actor_loss + aux_loss

    forward = torch.compile(loss) if compiled else loss

    def step():
        optimizer.zero_grad(set_to_none=True)
        forward().backward()
        optimizer.step()
    return _ms(step, repeats)


def epoch_seconds(config: SMMConfig, epochs: int) -> tuple[float, float]:
    """``(s per epoch, epoch 1)`` of explore_smm on the square maze: the mean over epochs 2.., and epoch 1,
    which fills the buffer and runs only its last few updates (with ``compile_update`` these compile the
    loss). The paper budget is ``epoch 1 + 49 * per_epoch``."""
    artifact = explore_smm("square", dataclasses.replace(config, epochs=epochs), seed=0, progress=False)
    times = [m["epoch_time"] for m in artifact.metrics]
    return sum(times[1:]) / len(times[1:]), times[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=300)
    parser.add_argument("--epochs", type=int, default=4,
                        help="epochs of explore_smm per setting (>= 2): epochs 2.. are timed")
    parser.add_argument("--shared-policy", action="store_true", help="one conditioned policy network")
    parser.add_argument("--skip-epochs", action="store_true")
    parser.add_argument("--compiled-floor", action="store_true",
                        help="also the floor with torch.compile (needs a C++ compiler; compiles first)")
    parser.add_argument("--compiled-update", action="store_true",
                        help="also SMMConfig.speed.compile_update: cycle and epoch rows (compiles first)")
    args = parser.parse_args()
    if args.epochs < 2:
        parser.error(f"--epochs must be >= 2 (epochs 2.. are timed), got {args.epochs}")
    torch.set_num_threads(1)
    now = SMMConfig(separate_policies=not args.shared_policy)
    before = now.with_speed(policy_routing="dense", joint_update=False, flush_denormals=False)
    compiled = now.with_speed(compile_update=True)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"SMM, policy {'shared' if args.shared_policy else 'separate (K heads)'}, hidden {now.hidden}, batch "
          f"{now.batch_size}, 1 thread, load average {load:.2f} on {os.cpu_count()} cores\n")
    cycles = {"before": cycle_ms(before, args.repeats), "now": cycle_ms(now, args.repeats),
              "floor (plain torch)": floor_ms(now, args.repeats)}
    if args.compiled_update:
        cycles["now, compile_update=True"] = cycle_ms(compiled, args.repeats)
    if args.compiled_floor:
        cycles["floor (plain torch, torch.compile)"] = floor_ms(now, args.repeats, compiled=True)
    print("| per cycle (1 env step of updates) | ms |\n|---|---:|")
    for name, ms in cycles.items():
        print(f"| {name} | {ms:.2f} |")
    if args.skip_epochs:
        return
    print("\n| setting | s / epoch (1000 env steps) | epoch 1 (fills the buffer; compiles) | paper budget (50 epochs) |"
          "\n|---|---:|---:|---:|")
    settings = (("before", before), ("now", now),
                ("now, denormals not flushed", now.with_speed(flush_denormals=False)))
    if args.compiled_update:
        settings += (("now, compile_update=True", compiled),)
    for name, config in settings:
        seconds, first = epoch_seconds(config, args.epochs)
        print(f"| {name} | {seconds:.2f} | {first:.1f} s | {(first + 49 * seconds) / 60:.1f} min |")


if __name__ == "__main__":
    main()
