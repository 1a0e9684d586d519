"""Timing of the paper-budget EDL+SR bottleneck run, with a breakdown and each section's compute floor.

    python benchmarks/edl_bottleneck_timing.py                   # 1 full Learn epoch + 5k VQ-VAE steps
    python benchmarks/edl_bottleneck_timing.py --updates 10 --vqvae-iterations 2000   # quicker estimate

It measures (one thread):

* VQ-VAE: ``discover`` for ``--vqvae-iterations`` steps, scaled to the reference's 50k;
* one Learn epoch of EDL + Sibling Rivalry (``--updates`` PPO updates of 50 sibling pairs, scaled to the
  reference's 50 per epoch): collection, reward, GAE, PPO steps, evaluation (the stage's section timers),
  eager and with the PPO loss compiled (`--compile-ppo`), each the third epoch of its run so that the compiled
  loss is warm; the compile cost, paid once per run, is shown apart and added to the compiled total;

and the floors: the bare forward + backward (+ Adam) of the networks involved, in a plain torch loop on
tensors of the same sizes, without TorchRL or TensorDict (the PPO floor is the two 3 x 128 MLPs on one
minibatch; the collection floor is the policy forward + Beta sampling + maze physics of 100 envs x 50 steps;
the VQ-VAE floor its forward + backward + Adam on 256 states). It prints a table and the paper-budget total.
"""
from __future__ import annotations

import argparse
import time

import torch
from torch import nn



def _mlp(sizes):
    layers = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return nn.Sequential(*layers[:-1])


def _best_of(fn, repeats: int = 3, number: int = 50) -> float:
    """Best mean seconds per call over ``repeats`` rounds of ``number`` calls (robust to a busy machine)."""
    fn()
    best = float("inf")
    for _ in range(repeats):
        tic = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - tic) / number)
    return best


def ppo_floor(minibatch: int) -> float:
    """Seconds per PPO minibatch step: actor 18->3x128->4 and critic 20->3x128->1, fwd + bwd + Adam."""
    actor, critic = _mlp([18, 128, 128, 128, 4]), _mlp([20, 128, 128, 128, 1])
    params = [*actor.parameters(), *critic.parameters()]
    opt = torch.optim.Adam(params, lr=3e-4, eps=1e-3)
    x_a, x_c = torch.randn(minibatch, 18), torch.randn(minibatch, 20)

    def step():
        loss = actor(x_a).pow(2).mean() + critic(x_c).pow(2).mean()
        loss.backward()
        opt.step()
        opt.zero_grad(set_to_none=True)

    return _best_of(step)


def collection_floor(maze, num_envs: int = 100, steps: int = 50) -> float:
    """Seconds per batch: policy forward + Beta sampling + maze physics, a plain loop of ``steps`` steps."""
    actor = _mlp([18, 128, 128, 128, 4])
    skills = torch.randn(num_envs, 16)

    def batch():
        pos = maze.sample_start(num_envs, generator=torch.Generator().manual_seed(0))
        with torch.no_grad():
            for _ in range(steps):
                out = nn.functional.softplus(actor(torch.cat([pos, skills], -1))) + 1.05
                u = torch.distributions.Beta(out[:, :2], out[:, 2:]).sample()
                pos = maze.move(pos, (2 * u - 1) * 0.95)

    return _best_of(batch, number=5)


def vqvae_floor() -> float:
    """Seconds per VQ-VAE step: fwd + bwd + Adam of 2->128->128->16 / 16->128->128->2 on 256 states."""
    enc, dec = _mlp([2, 128, 128, 16]), _mlp([16, 128, 128, 2])
    opt = torch.optim.Adam([*enc.parameters(), *dec.parameters()], lr=2e-4)
    x = torch.randn(256, 2)

    def step():
        (x - dec(enc(x))).pow(2).sum(-1).mean().backward()
        opt.step()
        opt.zero_grad(set_to_none=True)

    return _best_of(step)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--updates", type=int, default=50, help="PPO updates to time (reference epoch: 50)")
    parser.add_argument("--vqvae-iterations", type=int, default=5000, help="VQ-VAE steps to time (reference: 50k)")
    parser.add_argument("--epochs", type=int, default=50, help="paper budget used for the total")
    parser.add_argument("--compile-vqvae", action="store_true", help="also time DiscoverConfig(compile=True)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)

    from edl_torchrl.envs import get_maze
    from edl_torchrl.stages import DiscoverConfig, LearnConfig, discover, explore_oracle

    maze = get_maze("bottleneck")
    states = explore_oracle(maze, 4096, generator=torch.Generator().manual_seed(0))
    rows = []

    tic = time.perf_counter()
    artifact = discover(states, DiscoverConfig(num_iterations=args.vqvae_iterations), seed=0, progress=False)
    vq_step = (time.perf_counter() - tic) / args.vqvae_iterations
    rows.append(("VQ-VAE fit (50k steps)", vq_step * 50_000, vqvae_floor() * 50_000, "per run"))
    if args.compile_vqvae:  # a cold and a warm short run (compile cost), then a long warm run (step time)
        elapsed = []
        for n in (100, 100, args.vqvae_iterations):
            tic = time.perf_counter()
            discover(states, DiscoverConfig(num_iterations=n, compile=True), seed=0, progress=False)
            elapsed.append(time.perf_counter() - tic)
        step = (elapsed[2] - elapsed[1]) / (args.vqvae_iterations - 100)
        compile_cost = max(elapsed[0] - 100 * step, 0.0)
        rows.append((f"VQ-VAE fit, compiled (incl. {compile_cost:.0f} s compile)", compile_cost + step * 50_000,
                     rows[-1][2], "per run"))

    sections, sizes = {}, []
    for compiled in (False, True):
        sections[compiled], compile_cost = learn_sections(maze, artifact, args.updates, compiled, sizes)
    defaults = LearnConfig()
    minibatch = int(sum(sizes) / len(sizes)) // defaults.num_minibatches
    steps_per_epoch = 50 * defaults.ppo_epochs * defaults.num_minibatches
    floors = {"collect": collection_floor(maze) * 50, "ppo": ppo_floor(minibatch) * steps_per_epoch}
    names = {"collect": "collection (50 x 100 episodes)", "reward": "reward (SR terminal)", "gae": "GAE",
             "ppo": f"PPO ({steps_per_epoch} steps, minibatch {minibatch})",
             "eval": "evaluation (coverage + 20 SR pairs)"}
    for key, name in names.items():
        rows.append((name, sections[False][key], floors.get(key, 0.0), "per epoch"))
        if key == "ppo":
            rows.append((f"PPO, --compile-ppo ({compile_cost:.0f} s compile once)", sections[True][key],
                         floors[key], "per epoch, compiled"))
    per_epoch = {compiled: sum(sections[compiled].values()) for compiled in (False, True)}
    floor_epoch = sum(floors.values())
    total = {compiled: per_epoch[compiled] * args.epochs + rows[0][1] + (compile_cost if compiled else 0.0)
             for compiled in (False, True)}

    print(f"\nEDL+SR bottleneck timing (1 thread; {args.updates} updates timed, scaled to 50 per epoch)")
    print(f"{'section':48s} {'measured s':>11s} {'floor s':>9s} {'x floor':>8s}")
    for name, measured, floor, unit in rows:
        ratio = f"{measured / floor:8.1f}" if floor > 0 else "       -"
        print(f"{name:48s} {measured:11.2f} {floor:9.2f} {ratio}   {unit}")
    for compiled, label in ((False, "eager"), (True, "--compile-ppo")):
        print(f"{'Learn epoch, ' + label:48s} {per_epoch[compiled]:11.2f} {floor_epoch:9.2f} "
              f"{per_epoch[compiled] / floor_epoch:8.1f}")
    print(f"paper budget ({args.epochs} epochs + VQ-VAE): --compile-ppo {total[True] / 60:.1f} min, "
          f"eager {total[False] / 60:.1f} min (floor {(floor_epoch * args.epochs + rows[0][2]) / 60:.1f} min; "
          "the original: ~3.9 h)")


#: Learn epochs run before the timed one (a compiled loss compiles, then recompiles once, in them).
WARM_EPOCHS = 2


def learn_sections(maze, artifact, updates: int, compiled: bool, sizes: list[int]) -> tuple[dict[str, float], float]:
    """Seconds per section of one Learn epoch (the last of ``WARM_EPOCHS + 1``, so a compiled loss is warm:
    Sibling Rivalry's batches vary in size, and the loss recompiles once for a dynamic batch dimension),
    scaled to 50 updates, and the one-off compile cost (the earlier epochs' PPO time beyond the last's)."""
    from edl_torchrl.pipelines import EDLOptions, RunOptions
    from edl_torchrl.pipelines.edl import build_edl_learner
    from edl_torchrl.stages import LearnConfig, learn

    config = LearnConfig(epochs=WARM_EPOCHS + 1, updates_per_epoch=updates, progress=False, compile=compiled)
    learner = build_edl_learner(EDLOptions(maze="bottleneck"), config, maze, artifact, RunOptions())
    source, original_collect = learner.source, learner.source.collect

    def collect(policy):
        batch = original_collect(policy)
        sizes.append(batch.shape[0] * batch.shape[1])
        return batch

    source.collect = collect
    history = learn(learner.env, learner.actor, learner.critic, learner.config, **learner.learn_kwargs()).history
    scale = 50 / updates  # to a reference epoch of 50 updates
    sections = {key: history[-1].get(f"time_{key}", 0.0) * (1.0 if key == "eval" else scale)
                for key in ("collect", "reward", "gae", "ppo", "eval")}
    last = history[-1]["time_ppo"]
    return sections, max(sum(epoch["time_ppo"] - last for epoch in history[:-1]), 0.0)


if __name__ == "__main__":
    main()
