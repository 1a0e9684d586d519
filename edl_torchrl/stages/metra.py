"""METRA (Park et al., ICLR 2024) as a Learn stage on the point mazes: SAC skills rewarded by a
temporal-distance representation phi trained alongside.

Each batch steps ``num_envs`` envs through whole episodes (skills from a :class:`~edl_torchrl.transforms.SkillPrior`,
one-hot, or a :class:`~edl_torchrl.transforms.UnitSkillPrior`, unit vectors), appends the transitions to a
TorchRL replay buffer and then runs ``updates_per_batch`` updates, each on one replay minibatch, in METRA's order:

1. phi and the dual variable lambda (:class:`~edl_torchrl.objectives.MetraLoss`): phi maximises
   ``(phi(s') - phi(s))^T z`` under ``||phi(s) - phi(s')|| <= 1``;
2. the minibatch's reward ``(phi(s') - phi(s))^T z`` recomputed with the updated phi
   (:class:`~edl_torchrl.rewards.MetraReward` through :class:`~edl_torchrl.transforms.IntrinsicReward`);
3. one SAC step (TorchRL's ``SACLoss``: twin Q, learnt temperature) and the soft target update.

Every epoch ends with EDL's evaluation (:class:`~edl_torchrl.eval.SkillEvaluator`: 20 stochastic rollouts per
skill from the start cell's centre; continuous skills along ``num_skills`` fixed directions), so the per-epoch
``cell_coverage``, ``skills_outside_by_mean`` and per-skill shares read as EDL's do. :func:`train_metra` runs it.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict

from edl_torchrl.optim import make_adam
from edl_torchrl.utils import UpdateStats

__all__ = ["MetraConfig", "MetraLearner", "MetraResult", "make_metra_env", "train_metra"]

SKILL_KINDS = ("discrete", "continuous")
_SAC_LOSSES = ("fused", "torchrl")


@dataclass
class MetraConfig:
    """METRA's settings. Optimisation follows the METRA paper's state-based runs (Adam lr 1e-4 for every
    network and lambda, minibatch 256, lambda from 30, slack 1e-3, discount 0.99, learnt SAC temperature);
    the budget follows EDL's: an epoch is EDL's Learn epoch of env steps (50 batches of 50 episodes of 50
    steps), then the same evaluation. Networks are 2 x 256 (the paper's 2 x 1024 cost 16 x the arithmetic
    on a CPU core for a 2-D state)."""

    num_skills: int = 10                    # discrete: K one-hot skills; continuous: evaluation directions
    skill_kind: str = "discrete"            # "discrete" (one-hot, phi in R^K) or "continuous" (unit vectors)
    skill_dim: int = 2                      # continuous skills' width (= phi's width)
    epochs: int = 50
    steps_per_epoch: int = 125_000          # EDL's Learn epoch: 50 batches x 50 episodes x 50 steps
    num_envs: int = 50                      # episodes collected together (one batch = num_envs whole episodes)
    max_episode_steps: int = 50
    updates_per_batch: int = 50             # updates after each batch (1 per 50 env steps; METRA: 1 per 32)
    warmup_steps: int = 2500                # transitions in the buffer before the first update
    batch_size: int = 256
    replay_capacity: int = 1_000_000
    lr: float = 1e-4                        # actor, critics and temperature
    phi_lr: float = 1e-4
    dual_lr: float = 1e-4
    dual_init: float = 30.0
    slack: float = 1e-3
    alpha_init: float = 1.0                 # SAC temperature at the start (learnt, target entropy -dim(A))
    gamma: float = 0.99
    tau: float = 0.005
    hidden: tuple[int, ...] = (256, 256)    # actor and critics
    phi_hidden: tuple[int, ...] = (256, 256)
    input_scale: float = 1.0                # phi reads input_scale x (x, y)
    sac_loss: str = "fused"                 # "fused": FusedSACLoss (SACLoss's maths, fewer ops per update);
    #                                         "torchrl": torchrl.objectives.SACLoss
    eval_rollouts_per_skill: int = 20
    adam: str = "torch"

    def __post_init__(self) -> None:
        if self.skill_kind not in SKILL_KINDS:
            raise ValueError(f"skill_kind must be one of {SKILL_KINDS}, got {self.skill_kind!r}")
        if self.sac_loss not in _SAC_LOSSES:
            raise ValueError(f"sac_loss must be one of {_SAC_LOSSES}, got {self.sac_loss!r}")
        for name in ("num_skills", "skill_dim", "epochs", "steps_per_epoch", "num_envs", "max_episode_steps",
                     "updates_per_batch", "batch_size", "replay_capacity", "eval_rollouts_per_skill"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.skill_kind == "discrete" and self.num_skills < 2:
            raise ValueError(f"discrete METRA needs num_skills >= 2, got {self.num_skills}")
        if self.steps_per_epoch % self.frames_per_batch:
            raise ValueError(f"steps_per_epoch ({self.steps_per_epoch}) must be a multiple of num_envs x "
                             f"max_episode_steps ({self.frames_per_batch}): batches hold whole episodes")
        for name in ("lr", "phi_lr", "dual_lr", "dual_init", "alpha_init"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        self.hidden, self.phi_hidden = tuple(int(h) for h in self.hidden), tuple(int(h) for h in self.phi_hidden)

    @property
    def discrete(self) -> bool:
        return self.skill_kind == "discrete"

    @property
    def skill_width(self) -> int:
        """Width of the skill vector and of phi: K for one-hot skills, ``skill_dim`` for unit vectors."""
        return self.num_skills if self.discrete else self.skill_dim

    @property
    def frames_per_batch(self) -> int:
        return self.num_envs * self.max_episode_steps

    @property
    def total_steps(self) -> int:
        return self.epochs * self.steps_per_epoch


def make_skill_prior(config: MetraConfig, seed: int, device):
    """One-hot skills (``SkillPrior(K)``) or unit vectors with K evaluation directions (``UnitSkillPrior``)."""
    from edl_torchrl.transforms import SkillPrior, UnitSkillPrior

    if config.discrete:
        return SkillPrior(config.num_skills, seed=seed, device=device)
    return UnitSkillPrior(config.skill_dim, config.num_skills, seed=seed, device=device)


def make_metra_env(maze, config: MetraConfig, num_envs: int, device, seed: int):
    """``TransformedEnv(PointMazeEnv(maze, num_envs), skill prior)``: the training env and evaluation template."""
    from torchrl.envs import TransformedEnv

    from edl_torchrl.envs import PointMazeEnv

    base = PointMazeEnv(maze, num_envs=num_envs, max_steps=config.max_episode_steps, device=device, seed=seed)
    return TransformedEnv(base, make_skill_prior(config, seed + 1, device))


class MetraLearner(torch.nn.Module):
    """The update side of METRA: phi, lambda, the SAC actor and critics, their optimisers, one update."""

    def __init__(self, config: MetraConfig, obs_dim: int = 2, action_dim: int = 2, device="cpu") -> None:
        super().__init__()
        from torchrl.objectives import SACLoss

        from edl_torchrl.modules import StateRepresentation, make_mixture_actor, make_q_critic
        from edl_torchrl.objectives import FusedSACLoss, LeafSoftUpdate, MetraLoss
        from edl_torchrl.rewards import MetraReward
        from edl_torchrl.transforms import IntrinsicReward

        self.config, width = config, config.skill_width
        self.phi = StateRepresentation(obs_dim, width, config.phi_hidden, input_scale=config.input_scale, device=device)
        self.reward = MetraReward(self.phi, discrete=config.discrete)
        self.metra_loss = MetraLoss(self.reward, dual_init=config.dual_init, slack=config.slack).to(device)
        self.reward_transform = IntrinsicReward(self.reward, extrinsic_key=None)
        # one network on [s, z] (METRA's policy); a tanh-Gaussian on the maze's [-0.95, 0.95] actions
        self.actor = make_mixture_actor(width, obs_dim, action_dim, hidden=config.hidden, separate_policies=False,
                                        device=device)
        loss_class = FusedSACLoss if config.sac_loss == "fused" else SACLoss
        self.sac_loss = loss_class(self.actor, make_q_critic(width, obs_dim, action_dim, hidden=config.hidden,
                                                             device=device),
                                   num_qvalue_nets=2, alpha_init=config.alpha_init, fixed_alpha=False,
                                   loss_function="l2", delay_qvalue=True)
        self.sac_loss.make_value_estimator(gamma=config.gamma)
        _ = self.sac_loss.target_entropy  # registers its lazily created buffer, so state_dicts always match
        self.target_updater = LeafSoftUpdate(self.sac_loss, ("qvalue_network",), tau=config.tau)
        phi_groups = [{"params": list(self.phi.parameters()), "lr": config.phi_lr},
                      {"params": [self.metra_loss.log_dual], "lr": config.dual_lr}]
        self.optimizers = {
            "phi_optim": make_adam(phi_groups, lr=config.phi_lr, eps=1e-8, form=config.adam),
            "sac_optim": make_adam([p for p in self.sac_loss.parameters() if p.requires_grad], lr=config.lr,
                                   eps=1e-8, form=config.adam),
        }
        self._stats = UpdateStats()

    def update(self, batch: TensorDict) -> None:
        """One METRA update on a replay minibatch: phi and lambda, the reward with the new phi, SAC, targets."""
        out = self.metra_loss(batch)
        self._step(out["loss_phi"] + out["loss_dual"], self.optimizers["phi_optim"])
        batch = self.reward_transform(batch.copy())  # rewards of the phi just updated (no gradient)
        sac = self.sac_loss(batch)
        self._step(sac["loss_actor"] + sac["loss_qvalue"] + sac["loss_alpha"], self.optimizers["sac_optim"])
        self.target_updater.step()
        stats = {key: out[key] for key in ("loss_phi", "dual_lambda", "phi_objective", "constraint_violation")}
        stats.update(loss_actor=sac["loss_actor"], loss_qvalue=sac["loss_qvalue"], alpha=sac["alpha"],
                     entropy=sac["entropy"], reward=batch.get(("next", "reward")).mean())
        self._stats.add(stats)

    @staticmethod
    def _step(loss: torch.Tensor, optimizer) -> None:
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    def pop_stats(self) -> dict[str, float]:
        """Means over the updates since the last call (one host sync per epoch)."""
        return self._stats.pop()


@dataclass
class MetraResult:
    """What :func:`train_metra` returns: the learner (actor, phi), the env template, the per-epoch history."""

    learner: MetraLearner
    env: Any
    history: list[dict]
    evaluator: Any

    @property
    def actor(self):
        return self.learner.actor

    def per_epoch(self) -> dict[str, list]:
        keys = sorted({key for row in self.history for key in row})
        return {key: [row.get(key) for row in self.history] for key in keys}


def train_metra(maze, config: MetraConfig | None = None, run_dir=None, device: torch.device | str = "cpu",
                seed: int = 0, *, logger=None, progress: bool = True) -> MetraResult:
    """Train METRA's skills on ``maze`` (see the module docstring) for ``config.epochs`` epochs.

    With ``run_dir``: ``metrics.json`` (per-epoch lists), ``checkpoint.pt`` and ``replay_buffer/`` every epoch;
    a rerun resumes from the last epoch (fresh episodes, the same buffer). Seeds: network initialisation and
    SAC / replay sampling through torch's global RNG inside ``torch.random.fork_rng`` (the caller's state is
    untouched), the envs and the skill prior from ``seed``.
    """
    from edl_torchrl.eval import SkillEvaluator
    from edl_torchrl.stages.learn_components import EpochRecorder
    from edl_torchrl.utils import RunDir, seeded

    config = config if config is not None else MetraConfig()
    if not isinstance(config, MetraConfig):
        raise TypeError(f"config must be a MetraConfig, got {type(config).__name__}")
    device = torch.device(device)
    run = RunDir(run_dir) if run_dir is not None and not isinstance(run_dir, RunDir) else run_dir
    with seeded(seed, device):
        learner = MetraLearner(config, device=device)
    replay = _make_replay(config, device)
    template = make_metra_env(maze, config, 1, device, seed)
    evaluator = SkillEvaluator(template, learner.reward, rollouts_per_skill=config.eval_rollouts_per_skill,
                               start_state="center", max_steps=config.max_episode_steps, seed=seed)
    recorder = EpochRecorder(run, {"learner": learner, **learner.optimizers}, logger=logger)
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        torch.manual_seed(seed)
        state = recorder.resume()
        if run is not None and state.epoch == 0:
            run.save_config({**run.read_config(), "metra": dataclasses.asdict(config)})
        if state.epoch:
            from edl_torchrl.stages.exploration import load_states

            replay.extend(load_states(run / "replay_buffer", device))
        _train_epochs(maze, config, learner, replay, evaluator, recorder, state, run, device, seed, progress)
    return MetraResult(learner, template, recorder.history, evaluator)


def _make_replay(config: MetraConfig, device):
    from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer

    return TensorDictReplayBuffer(storage=LazyTensorStorage(config.replay_capacity, device=device),
                                  sampler=RandomSampler(), batch_size=config.batch_size)


def _train_epochs(maze, config: MetraConfig, learner: MetraLearner, replay, evaluator, recorder, state, run, device,
                  seed: int, progress: bool) -> None:
    """Collect whole-episode batches, update after each, evaluate and record at each epoch's end."""
    from torchrl.collectors import Collector
    from torchrl.envs.utils import ExplorationType
    from tqdm.auto import tqdm

    from edl_torchrl.stages.smm import SMM_STORED_KEYS  # the transition entries SACLoss and the reward read

    from edl_torchrl.utils import Interrupted, SectionTimer

    remaining = config.total_steps - state.env_steps
    if remaining <= 0:
        return
    env = make_metra_env(maze, config, config.num_envs, device, seed + 1000 * state.epoch)
    collector = Collector(env, learner.actor, frames_per_batch=config.frames_per_batch, total_frames=remaining,
                          device=device, exploration_type=ExplorationType.RANDOM, auto_register_policy_transforms=False)
    bar = tqdm(total=config.total_steps, initial=state.env_steps, unit="step", unit_scale=True, desc="metra",
               disable=not progress, dynamic_ncols=True)
    timer, start, epoch_start = SectionTimer(), time.perf_counter() - state.wall_offset, time.perf_counter()
    try:
        for batch in collector:
            with timer("collect"):
                replay.extend(batch.reshape(-1).select(*SMM_STORED_KEYS, strict=False))
            state.env_steps += batch.numel()
            if len(replay) >= config.warmup_steps:
                with timer("update"):
                    for _ in range(config.updates_per_batch):
                        learner.update(replay.sample())
            bar.update(batch.numel())
            if state.env_steps % config.steps_per_epoch == 0:
                _end_epoch(config, learner, replay, evaluator, recorder, state, run, timer, start, epoch_start)
                bar.set_postfix(epoch=f"{state.epoch}/{config.epochs}",
                                coverage=f"{recorder.history[-1]['cell_coverage']:.2f}")
                epoch_start = time.perf_counter()
    except KeyboardInterrupt as err:
        raise Interrupted(f"at epoch {state.epoch + 1}/{config.epochs}") from err
    finally:
        collector.shutdown()
        bar.close()


def _end_epoch(config: MetraConfig, learner: MetraLearner, replay, evaluator, recorder, state, run, timer,
               start: float, epoch_start: float) -> None:
    from edl_torchrl.stages.exploration import save_states

    state.epoch += 1
    metrics: dict[str, Any] = learner.pop_stats()
    metrics["train_time"] = time.perf_counter() - epoch_start
    with timer("eval"), torch.no_grad():
        eval_metrics = evaluator(learner.actor, state.epoch - 1)
    metrics.update(eval_metrics)
    metrics.update(epoch=state.epoch, env_steps=state.env_steps, wall_time=time.perf_counter() - start,
                   epoch_time=time.perf_counter() - epoch_start, buffer_size=len(replay))
    timings = timer.reset()
    metrics.update({f"time_{k}": v for k, v in timings.items()})
    if run is not None:
        save_states(replay.storage[: len(replay)], run / "replay_buffer")
    recorder.record(metrics, eval_metrics, timings, state, state.epoch == config.epochs,
                    wall_time=time.perf_counter() - start)
