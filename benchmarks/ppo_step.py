"""Milliseconds per PPO minibatch step (loss + backward + fused Adam step): ClipPPOLoss vs FusedClipPPOLoss.

The Learn stage's hot loop (2000 steps per epoch). Both losses start from identical weights, each with its
own fused Adam (lr 3e-4, eps 1e-3, the stage's), on the same pre-indexed minibatches in train mode; they
alternate in blocks of ``--steps`` steps (order swapped every round) and the table reports the median over
``--rounds`` rounds, so a busy shared machine slows both alike. Two settings:

* ``mi``: minibatch 250, 2x128 nets, critic on (observation, one-hot skill 10) (MI baselines);
* ``edl_sr``: minibatch 470, 3x128 nets, skill 16, critic also on the 2-d ``antigoal`` (EDL + SR).

Also timed: ``floor``, the same computation with plain ``nn.Sequential`` MLPs and the PPO/Beta formulas
written on tensors (no TensorDict, no distribution object), logged scalars included: the pure-nn floor of
one step. ``--profile`` adds each step split into forward / backward / Adam (``floor_nm``: the floor
without the logged scalars).

    python benchmarks/ppo_step.py
    python benchmarks/ppo_step.py --settings mi --rounds 40 --profile
"""
from __future__ import annotations

import argparse
import copy
import statistics
import time

import torch
import torch.nn.functional as F
from tensordict import TensorDict
from torchrl.objectives import ClipPPOLoss

from edl_torchrl.modules import make_beta_actor, make_value_critic
from edl_torchrl.objectives import FusedClipPPOLoss

SETTINGS = {
    # name: (minibatch, hidden layers, skill dim, antigoal in the critic)
    "mi": (250, 2, 10, False),
    "edl_sr": (470, 3, 16, True),
}
LOSS_KWARGS = dict(clip_epsilon=0.2, entropy_coeff=0.025 / 2, critic_coeff=0.5, loss_critic_type="l2",
                   normalize_advantage=False, functional=False, log_explained_variance=False)


def make_batches(minibatch: int, skill_dim: int, antigoal: bool, num: int, seed: int = 0) -> list[TensorDict]:
    """``num`` minibatches with the keys the stage's minibatches hold (advantage, value target, old log-prob)."""
    g = torch.Generator().manual_seed(seed)
    n = minibatch * num
    data = {
        "observation": torch.rand(n, 2, generator=g) * 4,
        "skill": F.one_hot(torch.randint(0, skill_dim, (n,), generator=g), skill_dim).float(),
        "action": torch.rand(n, 2, generator=g) * 1.8 - 0.9,
        "action_log_prob": torch.randn(n, generator=g) * 0.1,
        "advantage": torch.randn(n, 1, generator=g),
        "value_target": torch.randn(n, 1, generator=g),
        "state_value": torch.randn(n, 1, generator=g),
    }
    if antigoal:
        data["antigoal"] = torch.rand(n, 2, generator=g) * 4
    flat = TensorDict(data, batch_size=[n])
    return [flat[i * minibatch:(i + 1) * minibatch] for i in range(num)]


def make_losses(hidden_layers: int, skill_dim: int, antigoal: bool, normalize: bool, seed: int = 0):
    torch.manual_seed(seed)
    hidden = (128,) * hidden_layers
    critic_keys = ("observation", "skill", "antigoal") if antigoal else ("observation", "skill")
    actor = make_beta_actor(2, skill_dim, hidden, normalize_inputs=normalize)
    critic = make_value_critic(2 + skill_dim + (2 if antigoal else 0), hidden, in_keys=critic_keys,
                               normalize_inputs=normalize)
    torchrl_loss = ClipPPOLoss(copy.deepcopy(actor), copy.deepcopy(critic), **LOSS_KWARGS)
    fused_loss = FusedClipPPOLoss(copy.deepcopy(actor), copy.deepcopy(critic), **LOSS_KWARGS)
    return torchrl_loss, fused_loss


def adam(module: torch.nn.Module) -> torch.optim.Adam:
    return torch.optim.Adam([p for p in module.parameters() if p.requires_grad], lr=3e-4, eps=1e-3, fused=True)


class PlainPPO(torch.nn.Module):
    """The floor: the same MLPs as ``nn.Sequential`` and ClipPPOLoss's arithmetic on tensors.

    With ``metrics=True`` it also computes the logged scalars ClipPPOLoss returns (clip fraction, approximate
    KL, entropy, ESS, max / mean ratio), so that it does the same work as the losses it is compared with.
    """

    LOG_SCALE = 0.6418538861723947  # log(1.9), the [-0.95, 0.95] affine map's log-Jacobian per action dim

    def __init__(self, loss: FusedClipPPOLoss, critic_keys: list[str], metrics: bool = True) -> None:
        super().__init__()
        actor_body, critic_body = loss.actor_network.module[0].module.body, loss.critic_network.module
        self.actor_mlp = _plain_mlp(actor_body.normalizer, actor_body.mlp)
        self.critic_mlp = _plain_mlp(critic_body.normalizer, critic_body.mlp)
        self.critic_keys = critic_keys
        self.metrics = metrics

    def forward(self, tensors: dict[str, torch.Tensor]) -> torch.Tensor:
        x = torch.cat([tensors["observation"], tensors["skill"]], -1)
        a, b = (F.softplus(self.actor_mlp(x)) + 1.05).chunk(2, -1)
        u = ((tensors["action"] + 0.95) / 1.9).clamp(1e-6, 1 - 1e-6)
        log_beta = torch.lgamma(a) + torch.lgamma(b) - torch.lgamma(a + b)
        log_prob = ((a - 1) * u.log() + (b - 1) * torch.log1p(-u) - log_beta).sum(-1) - 2 * self.LOG_SCALE
        entropy = (log_beta - (a - 1) * torch.digamma(a) - (b - 1) * torch.digamma(b)
                   + (a + b - 2) * torch.digamma(a + b)).sum(-1) + 2 * self.LOG_SCALE
        log_weight = (log_prob - tensors["action_log_prob"]).unsqueeze(-1)
        advantage = tensors["advantage"]
        clipped = log_weight.clamp(-0.2231435513142097, 0.1823215567939546)  # log(0.8), log(1.2)
        gain = torch.minimum(log_weight.exp() * advantage, clipped.exp() * advantage)
        value = self.critic_mlp(torch.cat([tensors[k] for k in self.critic_keys], -1))
        loss = -gain.mean() - 0.0125 * entropy.mean() + 0.5 * (value - tensors["value_target"]).pow(2).mean()
        if self.metrics:
            with torch.no_grad():
                lw = log_weight.squeeze(-1)
                ratio = lw.exp()
                self.last_metrics = dict(
                    clip_fraction=(clipped != log_weight).float().mean(), kl_approx=(-lw).mean(),
                    entropy=entropy.mean(), ESS=(2 * lw.logsumexp(0) - (2 * lw).logsumexp(0)).exp() / lw.shape[0],
                    max_ratio=ratio.max(), mean_ratio=ratio.mean())
        return loss


def _plain_mlp(normalizer: torch.nn.Module | None, mlp: torch.nn.Module) -> torch.nn.Sequential:
    layers = ([normalizer] if normalizer is not None else []) + list(mlp.children())
    return copy.deepcopy(torch.nn.Sequential(*layers))


def timed_steps(step, batches, steps: int) -> float:
    """Milliseconds per step over ``steps`` consecutive steps."""
    start = time.perf_counter()
    for i in range(steps):
        step(batches[i % len(batches)])
    return (time.perf_counter() - start) * 1e3 / steps


def loss_step(loss, optimizer):
    forward = summed_loss(loss)

    def step(mb):
        forward(mb).backward()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
    return step


def plain_step(model, optimizer):
    def step(tensors):
        model(tensors).backward()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
    return step


def phase_split(forward, optimizer, batches, steps: int) -> tuple[float, float, float]:
    """Median ms of (forward, backward, Adam step + zero_grad) over ``steps`` steps."""
    times = ([], [], [])
    for i in range(steps):
        t0 = time.perf_counter()
        loss = forward(batches[i % len(batches)])
        t1 = time.perf_counter()
        loss.backward()
        t2 = time.perf_counter()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        t3 = time.perf_counter()
        for bucket, dt in zip(times, (t1 - t0, t2 - t1, t3 - t2)):
            bucket.append(dt * 1e3)
    return tuple(statistics.median(t) for t in times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--settings", nargs="+", choices=list(SETTINGS), default=list(SETTINGS))
    parser.add_argument("--rounds", type=int, default=30, help="interleaved rounds (the median is reported)")
    parser.add_argument("--steps", type=int, default=50, help="steps per implementation per round")
    parser.add_argument("--normalize", action="store_true", help="RunningNormalizer on (train-mode updates)")
    parser.add_argument("--profile", action="store_true", help="also split the step into forward/backward/Adam")
    args = parser.parse_args()
    torch.set_num_threads(1)

    print(f"threads={torch.get_num_threads()} rounds={args.rounds} steps/round={args.steps} "
          f"normalize={args.normalize} (median ms per step: loss + backward + fused Adam)")
    print(f"{'setting':8s} {'torchrl':>8s} {'fused':>8s} {'floor':>8s} {'speedup':>8s} {'fused/floor':>11s}")
    for name in args.settings:
        minibatch, layers, skill_dim, antigoal = SETTINGS[name]
        batches = make_batches(minibatch, skill_dim, antigoal, num=10)
        torchrl_loss, fused_loss = make_losses(layers, skill_dim, antigoal, args.normalize)
        critic_keys = list(fused_loss.critic_network.in_keys)
        plain = PlainPPO(fused_loss, critic_keys)
        plain_no_metrics = PlainPPO(fused_loss, critic_keys, metrics=False)
        plain_batches = [{key: mb.get(key) for key in mb.keys()} for mb in batches]
        for module in (torchrl_loss, fused_loss, plain, plain_no_metrics):
            module.train()
        with torch.no_grad():  # the three compute the same loss (before any update)
            reference = sum(v for k, v in copy.deepcopy(torchrl_loss)(batches[0]).items() if k.startswith("loss_"))
            torch.testing.assert_close(copy.deepcopy(plain)(plain_batches[0]), reference, rtol=1e-5, atol=1e-5)
        optimizers = {module: adam(module) for module in (torchrl_loss, fused_loss, plain, plain_no_metrics)}
        steps = {
            "torchrl": (loss_step(torchrl_loss, optimizers[torchrl_loss]), batches),
            "fused": (loss_step(fused_loss, optimizers[fused_loss]), batches),
            "floor": (plain_step(plain, optimizers[plain]), plain_batches),
        }
        for step, data in steps.values():  # warm-up
            timed_steps(step, data, 20)
        results = {key: [] for key in steps}
        order = list(steps)
        for round_index in range(args.rounds):
            for key in (order if round_index % 2 == 0 else order[::-1]):
                step, data = steps[key]
                results[key].append(timed_steps(step, data, args.steps))
        med = {key: statistics.median(values) for key, values in results.items()}
        print(f"{name:8s} {med['torchrl']:8.3f} {med['fused']:8.3f} {med['floor']:8.3f} "
              f"{med['torchrl'] / med['fused']:7.2f}x {med['fused'] / med['floor']:10.2f}x")
        if args.profile:
            phases = {
                "torchrl": (summed_loss(torchrl_loss), torchrl_loss, batches),
                "fused": (summed_loss(fused_loss), fused_loss, batches),
                "floor": (plain, plain, plain_batches),
                "floor_nm": (plain_no_metrics, plain_no_metrics, plain_batches),
            }
            splits = {key: [] for key in phases}
            for _ in range(max(3, args.rounds // 3)):
                for key, (forward, module, data) in phases.items():
                    splits[key].append(phase_split(forward, optimizers[module], data, args.steps))
            for key, rows in splits.items():
                fwd, bwd, opt = (statistics.median(column) for column in zip(*rows))
                print(f"  {key:8s} forward {fwd:6.3f}  backward {bwd:6.3f}  adam {opt:6.3f}  (ms, median)")


def summed_loss(loss):
    """``batch -> sum of the loss_* outputs`` (what the Learn stage backpropagates)."""
    def forward(mb):
        return sum(value for key, value in loss(mb).items() if key.startswith("loss_"))
    return forward


if __name__ == "__main__":
    main()
