"""State Marginal Matching (docs/reference.md §4.3, §6, §8.2): the Explore stage without an oracle.

A mixture of K skill-conditioned SAC policies is trained to cover the maze: the reward of skill z at s'
is ``nu_D [log q_D(z|s') + log K] + nu_rho novelty(s', z)`` (a discriminator and a VAE density model trained
alongside). Its replay buffer's next states, saved every few epochs, are the Discover stage's data.

:func:`explore_smm` runs it; the parts: :class:`SMMConfig` (the original's settings), the update side
``SMMLearner`` (models, losses, optimisers, one aux and one SAC update), the replay buffers
(:func:`make_smm_replay_buffer`), and ``SMMRun`` (collection loop, epoch bookkeeping, resume).
"""
from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict

from edl_torchrl.objectives.smm import ACTOR_Q
from edl_torchrl.optim import ADAM_FORMS, make_adam
from edl_torchrl.stages.exploration import load_states, save_states
from edl_torchrl.stages.learn_components import EpochRecorder

__all__ = ["SMMArtifact", "SMMConfig", "SMMLearner", "SMMSpeed", "SMM_STORED_KEYS", "compile_joint_loss", "explore_smm",
           "make_smm_replay_buffer"]


_REWARD_MODES = ("recompute", "frozen")
_SAC_LOSSES = ("fused", "torchrl")
_MAZE_DEFAULTS = {  # the reference's examples/{square,tree}_maze/smm.json
    "square": {"alpha": 1.0, "nu_density": 0.05, "states_epoch": 50},
    "tree": {"alpha": 0.1, "nu_density": 1.0, "states_epoch": 5},
}
_MAZE_ALIASES = {"square_a": "square", "square_tree": "tree"}


@dataclass
class SMMSpeed:
    """How SMM's update runs, not what it computes: each switch gives the same updates as its alternative (tested
    equal, up to float rounding), only faster on some machines. ``SMMConfig.speed``; flags ``--smm-<field>``."""

    policy_routing: str = "gather"           # separate policies: each row through its own head ("dense": all
    #                                          K heads on every row, K x the actor's arithmetic)
    joint_update: bool = True                # the cycle's aux and SAC steps as one backward + one Adam step
    #                                          (equal to two steps in a row, see SMMLearner.update)
    flush_denormals: bool = True             # CPU: denormal floats as zero while training (dead units' Adam
    #                                          moments decay into denormals, which the CPU computes far slower)
    compile_update: bool = False             # the joint loss (forward + backward) through torch.compile: one
    #                                          graph (needs joint_update, sac_loss="fused" and a C++ compiler;
    #                                          compiles once at the first update)


#: The speed switches' names, for configs saved before ``SMMConfig.speed`` held them (:meth:`SMMConfig.from_dict`).
_SPEED_FIELDS = ("policy_routing", "joint_update", "flush_denormals", "compile_update")


@dataclass
class SMMConfig:
    """SMM explore-stage settings; defaults are the reference's square-maze ``smm.json`` (§8.2).

    Sources: ``smm.json`` / ``OffPolicyManager`` (budget, batch, learning rates, warm-up, polyak, alpha,
    reward weights), ``VAEDensity`` (code size, beta), ``create_nn`` with ``num_layers`` unset (3 hidden
    layers; paper Table 4 says 2: ``hidden=(128, 128)``), ``SharedAdam`` (eps 1e-3, §3.7).
    Use :meth:`for_maze` for the tree maze's values (alpha 0.1, nu_density 1, states from epoch 5).
    """

    num_skills: int = 4                      # mixture size (Table 4)
    epochs: int = 50                         # --dur 50
    steps_per_epoch: int = 1000              # cycles_per_epoch x env_steps_per_cycle
    warmup_steps: int = 1000                 # min_buffer_size: no update before the buffer holds this many
    batch_size: int = 128
    updates_per_step: int = 1                # gradient_steps_per_cycle: 1 aux + 1 SAC update per env step
    num_envs: int = 10                       # envs stepped together; each batch of N steps is followed by
    #                                          N * updates_per_step updates (1 = the reference's schedule;
    #                                          10 cuts the Collector overhead 10x, one update per step on average)
    max_episode_steps: int = 50
    alpha: float = 1.0                       # fixed SAC temperature (square 1, tree 0.1)
    gamma: float = 0.99
    tau: float = 0.005                       # polyak 0.995
    lr: float = 1e-3                         # policy and critics (one Adam, as the reference)
    discriminator_lr: float = 1e-3           # aux optimizer default
    density_lr: float = 1e-2                 # density_params.learning_rate
    adam_eps: float = 1e-3                   # the original code's eps; 1e-8 for PyTorch's default
    adam: str = "original"                   # SAC and aux optimisers: eps before bias correction, as the
    #                                          original code ("torch": torch.optim.Adam's form)
    hidden: tuple[int, ...] = (128, 128, 128)
    separate_policies: bool = True           # K stacked policies (SMM's mixture); False: one conditioned net
    nu_discriminator: float = 1.0            # im_params.nu
    nu_density: float = 0.05                 # density_params.nu (square 0.05, tree 1)
    vae_beta: float = 0.5
    vae_code_size: int = 64
    discriminator_coeff: float = 1.0         # im_params.lambda
    density_coeff: float = 1.0               # density_params.lambda
    reward_mode: str = "recompute"           # "recompute": at sample time with the current models;
    #                                          "frozen": once at collection (the reference, §11.9)
    qvalue_loss: str = "l2"                  # the reference's squared error
    sac_loss: str = "fused"                  # "fused": FusedSACLoss (SACLoss's maths in fused tensor ops,
    #                                          less overhead per update); "torchrl": torchrl.objectives.SACLoss
    actor_q: str = "min"                     # actor loss on min(Q1, Q2) (SAC v2) or "first": Q1 only (the
    #                                          reference, §6; needs sac_loss="fused")
    value_network: bool = False              # True: SAC v1 as the reference (§6): a V(s, z) network and its
    #                                          polyak target give the Q target; needs sac_loss="torchrl"
    save_states_every: int = 5               # save_buffer_freq
    states_epoch: int | None = None          # which saved buffer the Discover stage reads (None: last)
    speed: SMMSpeed = field(default_factory=SMMSpeed)  # how the update runs, not what it computes

    def __post_init__(self) -> None:
        if self.reward_mode not in _REWARD_MODES:
            raise ValueError(f"reward_mode must be one of {_REWARD_MODES}, got {self.reward_mode!r}")
        if self.adam not in ADAM_FORMS:
            raise ValueError(f"adam must be one of {ADAM_FORMS}, got {self.adam!r}")
        if self.sac_loss not in _SAC_LOSSES:
            raise ValueError(f"sac_loss must be one of {_SAC_LOSSES}, got {self.sac_loss!r}")
        if self.actor_q not in ACTOR_Q:
            raise ValueError(f"actor_q must be one of {ACTOR_Q}, got {self.actor_q!r}")
        if self.actor_q == "first" and self.sac_loss != "fused":
            raise ValueError("actor_q='first' (the reference's Q1-only actor loss) needs sac_loss='fused'")
        if self.value_network and self.sac_loss != "torchrl":
            raise ValueError("value_network=True (SAC v1, the reference's V network) needs sac_loss='torchrl'")
        if isinstance(self.speed, dict):  # read back from a saved config
            self.speed = SMMSpeed(**self.speed)
        if self.speed.compile_update and not (self.speed.joint_update and self.sac_loss == "fused"):
            raise ValueError("compile_update=True compiles the joint loss: it needs joint_update=True and "
                             "sac_loss='fused'")
        for name in ("num_skills", "epochs", "steps_per_epoch", "batch_size", "num_envs", "max_episode_steps"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.num_skills < 2:
            raise ValueError(f"num_skills must be >= 2, got {self.num_skills}")
        if self.steps_per_epoch % self.num_envs:
            raise ValueError(f"steps_per_epoch ({self.steps_per_epoch}) must be a multiple of num_envs ({self.num_envs})")
        if self.save_states_every < 1:
            raise ValueError(f"save_states_every must be >= 1, got {self.save_states_every}")
        self.hidden = tuple(int(h) for h in self.hidden)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> "SMMConfig":
        """A config from ``dataclasses.asdict`` output, also of configs saved with the speed switches at the top."""
        values = dict(values)
        speed = dict(values.pop("speed", {}) or {})
        speed.update({name: values.pop(name) for name in _SPEED_FIELDS if name in values})
        return cls(**values, speed=SMMSpeed(**speed))

    def with_speed(self, **switches: Any) -> "SMMConfig":
        """The same config with some speed switches changed (``config.with_speed(compile_update=True)``)."""
        return replace(self, speed=replace(self.speed, **switches))

    @classmethod
    def for_maze(cls, maze: str, **overrides: Any) -> "SMMConfig":
        """The reference's settings for ``maze`` ("square" or "tree"; other mazes get the square values)."""
        key = _MAZE_ALIASES.get(maze, maze)
        values = dict(_MAZE_DEFAULTS.get(key, _MAZE_DEFAULTS["square"]))
        if key != "tree":
            values["states_epoch"] = None
        values.update(overrides)
        return cls(**values)

    @property
    def total_steps(self) -> int:
        return self.epochs * self.steps_per_epoch


@dataclass
class SMMArtifact:
    """The explore stage's output: state-buffer snapshots by epoch, per-epoch metrics and the trained modules.

    ``states(epoch)`` returns the snapshot (``TensorDict`` with ``"observation"`` = the buffer's next states
    s′ and ``"skill_id"``) saved at ``epoch`` (a multiple of ``save_states_every``, or the last epoch);
    ``epoch=None`` uses ``config.states_epoch`` and else the last one. ``states_path(epoch)`` is the memmap
    folder (run directory given), which the Discover stage also accepts.
    """

    config: SMMConfig
    metrics: list[dict] = field(default_factory=list)
    snapshots: dict[int, Any] = field(default_factory=dict)   # epoch -> Path (on disk) or TensorDict
    actor: Any = None            # the mixture policy (ProbabilisticActor); critics live in the checkpoint
    discriminator: Any = None
    density: Any = None
    run_dir: Path | None = None

    def states_epoch(self, epoch: int | None = None) -> int:
        """The saved buffer ``states(epoch)`` reads: ``epoch``, else ``config.states_epoch``, else the last."""
        if not self.snapshots:
            raise ValueError("this SMM run saved no state buffer yet")
        if epoch is None:
            epoch = self.config.states_epoch if self.config.states_epoch in self.snapshots else max(self.snapshots)
        if epoch not in self.snapshots:
            raise ValueError(f"no state buffer saved at epoch {epoch}; saved epochs: {sorted(self.snapshots)}")
        return epoch

    def states(self, epoch: int | None = None, device: torch.device | str = "cpu") -> TensorDict:
        snapshot = self.snapshots[self.states_epoch(epoch)]
        return load_states(snapshot, device) if isinstance(snapshot, (str, Path)) else snapshot.to(device)

    def states_path(self, epoch: int | None = None) -> Path:
        snapshot = self.snapshots[self.states_epoch(epoch)]
        if not isinstance(snapshot, (str, Path)):
            raise ValueError("states were kept in memory (no run_dir); call save(path) first")
        return Path(snapshot)

    def save(self, path: str | Path) -> Path:
        """Write config, metrics, snapshots and module weights under ``path`` (a folder)."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        index = {}
        for epoch in sorted(self.snapshots):
            target = path / "states" / f"epoch_{epoch:04d}"
            snapshot = self.snapshots[epoch]
            if not (isinstance(snapshot, (str, Path)) and Path(snapshot).resolve() == target.resolve()):
                save_states(self.states(epoch), target)
            index[str(epoch)] = str(target.relative_to(path))
        modules = {name: getattr(self, name).state_dict() for name in ("actor", "discriminator", "density")
                   if getattr(self, name) is not None}
        torch.save(modules, path / "smm_modules.pt")
        with open(path / "smm_artifact.json", "w") as f:
            json.dump({"config": dataclasses.asdict(self.config), "metrics": self.metrics, "states": index}, f, indent=1)
        return path

    @classmethod
    def load(cls, path: str | Path, device: torch.device | str = "cpu", load_modules: bool = True) -> "SMMArtifact":
        """Read an artifact written by :meth:`save` (or a run directory of :func:`explore_smm`)."""
        path = Path(path)
        with open(path / "smm_artifact.json") as f:
            data = json.load(f)
        config = SMMConfig.from_dict(data["config"])
        artifact = cls(config=config, metrics=data["metrics"],
                       snapshots={int(e): path / p for e, p in data["states"].items()}, run_dir=path)
        if load_modules and (path / "smm_modules.pt").exists():
            modules = _build_smm_modules(config, device)
            stored = torch.load(path / "smm_modules.pt", map_location=device, weights_only=True)
            for name, state in stored.items():
                modules[name].load_state_dict(state)
                setattr(artifact, name, modules[name])
        return artifact


def _build_smm_modules(config: SMMConfig, device) -> dict[str, torch.nn.Module]:
    from edl_torchrl.modules.discriminators import SkillDiscriminator
    from edl_torchrl.modules.sac import make_mixture_actor, make_q_critic, make_state_value
    from edl_torchrl.modules.vae import VAEDensity

    K = config.num_skills
    modules = {
        "actor": make_mixture_actor(K, hidden=config.hidden, separate_policies=config.separate_policies,
                                    routing=config.speed.policy_routing, device=device),
        "qvalue": make_q_critic(K, hidden=config.hidden, device=device),
        "discriminator": SkillDiscriminator(K, hidden=config.hidden, device=device),
        "density": VAEDensity(2 + K, code_size=config.vae_code_size, hidden=config.hidden, device=device),
    }
    if config.value_network:
        modules["value"] = make_state_value(K, hidden=config.hidden, device=device)
    return modules


#: The transition entries the SMM replay buffer stores.
SMM_STORED_KEYS = ("observation", "skill", "skill_id", "action",
                ("next", "observation"), ("next", "skill"), ("next", "skill_id"),
                ("next", "reward"), ("next", "done"), ("next", "terminated"), ("next", "truncated"))


class SMMLearner(torch.nn.Module):
    """The update side of SMM: models, losses, optimizers and one cycle's updates (aux + SAC)."""

    def __init__(self, config: SMMConfig, device) -> None:
        super().__init__()
        from torchrl.objectives import SACLoss

        from edl_torchrl.objectives.mi import DiscriminatorLoss
        from edl_torchrl.objectives.smm import FusedSACLoss, VAELoss
        from edl_torchrl.objectives.soft_update import LeafSoftUpdate
        from edl_torchrl.rewards.smm import SMMReward
        from edl_torchrl.transforms import IntrinsicReward

        self.config = config
        modules = _build_smm_modules(config, device)
        self.actor = modules["actor"]
        # SACLoss keeps its own (expanded, twin) copies of the critic's parameters: the trained critics are
        # ``sac_loss.qvalue_network_params``, not this template module's weights
        qvalue_template = modules["qvalue"]
        self.discriminator, self.density = modules["discriminator"], modules["density"]
        self.reward = SMMReward(self.discriminator, self.density, config.num_skills,
                                nu_discriminator=config.nu_discriminator, nu_density=config.nu_density)
        # writes the SMM reward into ("next", "reward"): on each SAC batch ("recompute") or at collection ("frozen")
        self.reward_transform = IntrinsicReward(self.reward, extrinsic_key=None)
        # TorchRL's SAC v2 (twin Q, no V network), fixed temperature. See explore_smm's docstring for how it
        # differs from the reference's V-network SAC.
        loss_class, extra = (FusedSACLoss, {"actor_q": config.actor_q}) if config.sac_loss == "fused" else (SACLoss, {})
        if config.value_network:  # SAC v1: Q target from V_targ(s', z), V regressed on min Q - alpha log pi
            extra["value_network"] = modules["value"]
        self.sac_loss = loss_class(self.actor, qvalue_template, num_qvalue_nets=2, alpha_init=config.alpha,
                                fixed_alpha=True, loss_function=config.qvalue_loss, delay_qvalue=True, **extra)
        self.sac_loss.make_value_estimator(gamma=config.gamma)
        _ = self.sac_loss.target_entropy  # registers its lazily created buffer, so state_dicts always match
        targets = ("value_network", "qvalue_network") if config.value_network else ("qvalue_network",)
        self.target_updater = LeafSoftUpdate(self.sac_loss, targets, tau=config.tau)
        self.discriminator_loss = DiscriminatorLoss(self.discriminator, coeff=config.discriminator_coeff)
        self.vae_loss = VAELoss(self.density, beta=config.vae_beta, coeff=config.density_coeff)
        sac_params = [p for p in self.sac_loss.parameters() if p.requires_grad]
        groups = [{"params": sac_params, "lr": config.lr},
                  {"params": list(self.discriminator.parameters()), "lr": config.discriminator_lr},
                  {"params": list(self.density.parameters()), "lr": config.density_lr}]
        if config.speed.joint_update:  # one Adam over disjoint parameter groups: the same per-parameter updates
            self.optimizers = {"optim": make_adam(groups, lr=config.lr, eps=config.adam_eps, form=config.adam)}
        else:
            self.optimizers = {"sac_optim": make_adam(groups[:1], lr=config.lr, eps=config.adam_eps, form=config.adam),
                               "aux_optim": make_adam(groups[1:], lr=config.discriminator_lr, eps=config.adam_eps,
                                                      form=config.adam)}
        from edl_torchrl.utils import UpdateStats

        self._stats = UpdateStats()
        if config.speed.compile_update:
            self.joint_loss = compile_joint_loss(self.joint_loss)

    def update_from(self, replay) -> None:
        """One cycle's updates on minibatches of ``config.batch_size`` drawn from ``replay`` (a TorchRL buffer).

        ``joint_update``: one draw of two minibatches' worth, split into the aux and the SAC minibatch, then
        :meth:`joint_update`. Otherwise the reference's order: an aux minibatch and :meth:`aux_update`, then a
        SAC minibatch and :meth:`sac_update` (whose recomputed rewards see the updated models).
        """
        size = self.config.batch_size
        if self.config.speed.joint_update:
            aux_batch, sac_batch = replay.sample(2 * size).split(size)
            self.joint_update(aux_batch, sac_batch)
        else:
            self.aux_update(replay.sample(size))
            self.sac_update(replay.sample(size))

    def aux_update(self, batch: TensorDict) -> None:
        """One aux step: discriminator cross-entropy + beta-VAE loss (``joint_update=False``)."""
        loss, stats = self._aux_loss(batch)
        self._step(loss, self.optimizers["aux_optim"])
        self._stats.add(stats, updates=0)  # counted with the cycle's SAC update

    def sac_update(self, batch: TensorDict) -> None:
        """One SAC step (actor + twin critics [+ V]) and the soft target update (``joint_update=False``);
        with ``reward_mode="recompute"`` the batch's rewards are those of the reward models as they are now."""
        loss, stats = self._sac_loss(batch)
        self._step(loss, self.optimizers["sac_optim"])
        self.target_updater.step()
        self._stats.add(stats)

    def joint_update(self, aux_batch: TensorDict, sac_batch: TensorDict) -> None:
        """The aux step and the SAC step as one backward pass and one Adam step, then the soft target update.

        Their parameters are disjoint and Adam acts per parameter, so this equals ``aux_update`` then
        ``sac_update`` whenever the SAC batch's rewards do not depend on the aux step: frozen rewards, or
        recomputed ones (computed inside :meth:`joint_loss`, before the step: the rewards of the models as
        they were at the start of the cycle).
        """
        loss, stats = self.joint_loss(aux_batch, sac_batch)
        self._step(loss, self.optimizers["optim"])
        self.target_updater.step()
        self._stats.add(stats)

    def joint_loss(self, aux_batch: TensorDict, sac_batch: TensorDict) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """``(loss, stats)``: the scalar ``joint_update`` differentiates (aux loss, discriminator + VAE, plus
        the SAC loss on ``sac_batch`` with its SMM reward) and the detached statistics of both.

        A pure function of its inputs and the learner's modules (nothing is written to the learner or the
        batches), so it can be replaced by a compiled version (``compile_update``, :func:`compile_joint_loss`).
        """
        aux_loss, aux_stats = self._aux_loss(aux_batch)
        sac_loss, sac_stats = self._sac_loss(sac_batch)
        return aux_loss + sac_loss, {**aux_stats, **sac_stats}

    @staticmethod
    def _step(loss: torch.Tensor, optimizer) -> None:
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    def _aux_loss(self, batch: TensorDict) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        disc, vae = self.discriminator_loss(batch), self.vae_loss(batch)
        stats = dict(loss_discriminator=disc["loss_discriminator"], discriminator_accuracy=disc["accuracy"],
                     loss_vae=vae["loss_vae"], vae_reconstruction=vae["reconstruction"], vae_kl=vae["kl"])
        return disc["loss_discriminator"] + vae["loss_vae"], _detached(stats)

    def _sac_loss(self, batch: TensorDict) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        if self.config.reward_mode == "recompute":  # on a shallow copy: the caller's batch is left as it was
            batch = self.reward_transform(batch.copy())
        out = self.sac_loss(batch)
        loss = out["loss_actor"] + out["loss_qvalue"]
        stats = dict(loss_actor=out["loss_actor"], loss_qvalue=out["loss_qvalue"], entropy=out["entropy"],
                     reward=batch.get(("next", "reward")).mean())
        if "loss_value" in out.keys():  # SAC v1 (value_network=True): the reference sums all three
            loss = loss + out["loss_value"]
            stats["loss_value"] = out["loss_value"]
        return loss, _detached(stats)

    def pop_stats(self) -> dict[str, float]:
        """Means over the updates since the last call (one sync per epoch)."""
        return self._stats.pop()


def _detached(values: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {name: value.detach() for name, value in values.items()}


#: Dynamo guard kinds ``compile_joint_loss`` does not check at each call: that no attribute of the learner's
#: modules is shadowed in an instance dict, that they have no hooks, that a name resolves, and which function,
#: class or module a global name is bound to. They can only fail if the modules or the library are changed
#: after the first update (a hook registered, a method or a global monkeypatched), which the learner never
#: does; tensor, constant, type and global-state guards are all kept, so learners of other settings,
#: other dtypes, devices or shapes still get their own graphs.
_UNCHECKED_GUARDS = frozenset({"NOT_PRESENT_IN_GENERIC_DICT", "EMPTY_NN_MODULE_HOOKS_DICT", "HASATTR",
                               "MODULE_MATCH", "BUILTIN_MATCH", "CLOSURE_MATCH", "CLASS_MATCH"})


def _checked_guards(guard_entries) -> list[bool]:
    return [entry.guard_type not in _UNCHECKED_GUARDS for entry in guard_entries]


def compile_joint_loss(joint_loss):
    """``joint_loss`` through ``torch.compile`` as one graph (forward and backward), for ``compile_update``.

    * ``fallback_random``: the VAE's and the policy's noise come from aten's generators, so the compiled
      loss draws the same numbers as eager (Inductor's own CPU ``randn`` was most of the graph's time);
    * ``cpp_wrapper``: the graph's host code (allocations, the matmul calls) is generated C++, not Python;
    * ``guard_filter_fn``: of the ~3000 guards dynamo checks before each call (most on the module tree's
      structure), the kinds in ``_UNCHECKED_GUARDS`` are skipped;
    * dynamo's ``capture_scalar_outputs``: the per-skill routing of the separate policies reads its block
      width from the batch (``int(counts.max())``); captured as a data-dependent size, the whole loss stays
      one graph (otherwise it splits into several and runs slower than eager). The option is torch's
      private dynamo config (``edl_torchrl.utils.compat``), set only while the loss runs; without it (a torch
      that lacks it) the loss still compiles, in several graphs.
    """
    from edl_torchrl.utils.compat import capture_scalar_outputs, inductor_options

    options = {**inductor_options(fallback_random=True, cpp_wrapper=True), "guard_filter_fn": _checked_guards}
    compiled = torch.compile(joint_loss, options=options)

    def run(*args, **kwargs):
        with capture_scalar_outputs():
            return compiled(*args, **kwargs)
    return run


def make_smm_replay_buffer(capacity: int, device: torch.device | str = "cpu"):
    """The SMM replay buffer: a TorchRL ``TensorDictReplayBuffer`` over a ``LazyTensorStorage`` of ``capacity``
    transitions, sampled uniformly with replacement (the reference draws each minibatch without replacement;
    indistinguishable at these buffer sizes). It stores rewards as collected and computes none: the learner
    writes the SMM reward into each SAC batch (``reward_mode="recompute"``, see :meth:`SMMLearner.update_from`).
    """
    from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer

    return TensorDictReplayBuffer(storage=LazyTensorStorage(capacity, device=device), sampler=RandomSampler())


def _make_smm_env(maze, config: SMMConfig, device, seed: int):
    from torchrl.envs import TransformedEnv

    from edl_torchrl.envs import PointMazeEnv
    from edl_torchrl.transforms import SkillPrior

    base = PointMazeEnv(maze, num_envs=config.num_envs, max_steps=config.max_episode_steps, device=device, seed=seed)
    return TransformedEnv(base, SkillPrior(config.num_skills, seed=seed + 1, device=device))


def _buffer_states(storage_td: TensorDict) -> TensorDict:
    """The states artifact of a buffer: next states s' (the reference's VQ-VAE data) and their skills."""
    return TensorDict(observation=storage_td.get(("next", "observation")).clone(),
                      skill_id=storage_td.get("skill_id").clone(), batch_size=storage_td.batch_size[:1])


def explore_smm(
    maze,
    config: SMMConfig | None = None,
    run_dir=None,
    device: torch.device | str = "cpu",
    seed: int = 0,
    *,
    resume: bool = True,
    logger=None,
    progress: bool = True,
) -> SMMArtifact:
    """State Marginal Matching with a mixture of skill-conditioned SAC policies (docs/reference.md §4.3, §6).

    Each cycle steps ``num_envs`` envs once (skills drawn per episode by ``SkillPrior``), appends the
    transitions to a TorchRL replay buffer, and — once it holds ``warmup_steps`` transitions — runs
    ``num_envs * updates_per_step`` times: one aux update (discriminator CE + VAE loss) on a fresh minibatch
    and one ``SACLoss`` update on another, then a soft target update (:meth:`SMMLearner.update_from`). The SMM
    reward ``nu_D [log q_D(z|s') + log K] + nu_rho novelty(s', z)`` is written into every SAC minibatch with
    the current models by the learner's ``IntrinsicReward`` transform (``reward_mode="recompute"``), or once
    at collection (``"frozen"``, the reference's behaviour, §11.9).

    Differences from the reference's SAC (§6), by choice of TorchRL's ``SACLoss`` (v2):
      * no V network: the Q target is ``r + gamma * (min_i Q_targ_i(s', a') - alpha log pi(a'|s'))``
        with target copies of both Q networks (initialised as copies), where the reference bootstraps from
        a separately trained, separately initialised V_targ (``value_network=True`` with ``sac_loss="torchrl"``
        gives ``SACLoss``'s v1: a V(s, z) network regressed on ``min Q - alpha log pi``, the Q target from its
        polyak copy, initialised as a copy);
      * the actor loss uses ``min(Q1, Q2)`` and one action sample (reference: Q1 only, a second sample);
      * ``log pi`` includes the constant Jacobian of the ×0.95 action scaling (shifts values by a constant);
      * the task-goal "complete" flag (a leak, §11.6) is not used: episodes end by truncation only, which
        ``SACLoss`` bootstraps through, as the reference does with its time limit.
    With ``num_envs > 1`` the policy acting in the env lags up to ``num_envs`` updates behind (still one
    update per env step on average); ``num_envs=1`` is the reference's schedule.

    Speed (one CPU thread): the updates dominate, hence ``num_envs=10`` (one Collector call per 10 env
    steps). ``sac_loss="fused"`` (:class:`~edl_torchrl.objectives.FusedSACLoss`, tested equal to ``SACLoss``)
    removes the vmap / TensorDict overhead of ``SACLoss``; Adam uses PyTorch's fused kernel; both minibatches
    of a joint update come from one replay draw, and only the SAC one gets a reward; with separate policies
    each row runs through its own head only; denormal floats are flushed to zero while it trains (``flush_denormals``: otherwise the Adam moments of dead units decay into denormals and slow every
    later update); the target critics move by :class:`~edl_torchrl.objectives.LeafSoftUpdate`.
    ``compile_update=True`` (off by default: it needs a C++ compiler and compiles at the first update, up to
    about 40 s with Inductor's cache cold) puts the joint loss, the SAC batch's reward included, forward and
    backward, through ``torch.compile`` as one graph (:func:`compile_joint_loss`); same maths and the same
    random draws, about 40 % less time per epoch.
    ``benchmarks/smm_epoch.py`` prints the cost per cycle next to the code before these changes and a
    plain-torch floor of the same networks.

    Args:
        maze: a maze name or ``Maze``.
        config: :class:`SMMConfig` (default: ``SMMConfig.for_maze(maze.name)``, the reference's values).
        run_dir: output folder (``RunDir`` or path). When given: states snapshots under
            ``states/epoch_XXXX`` every ``save_states_every`` epochs, ``checkpoint.pt`` every epoch (resume),
            ``metrics.json`` with per-epoch lists, ``smm_artifact.json`` / ``smm_modules.pt``.
        device: where envs, models and the replay buffer live.
        seed: seeds network init, SAC and replay sampling (torch's global RNG inside ``torch.random.fork_rng``:
            the caller's RNG is untouched), the env and the prior.
        resume: continue from ``run_dir/checkpoint.pt`` when present (episodes in flight restart).
        logger: optional TorchRL logger; scalars ``train/...`` with env steps as the step.
        progress: print a progress line.
    """
    from edl_torchrl.utils import denormals_flushed, seeded

    if isinstance(maze, str):
        from edl_torchrl.envs import get_maze

        maze = get_maze(maze)
    config = config if config is not None else SMMConfig.for_maze(getattr(maze, "name", "square"))
    if not isinstance(config, SMMConfig):
        raise TypeError(f"config must be an SMMConfig, got {type(config).__name__}")
    # seeded: network initialisation, SAC sampling, replay sampling; denormals_flushed: see its docstring
    with seeded(seed, device), denormals_flushed(config.speed.flush_denormals):
        smm = SMMRun(maze, config, run_dir, torch.device(device), seed, resume)
        smm.train(logger, progress)
    return smm.finish()


class SMMRun:
    """One SMM run: the learner, the replay buffers, the artifact being built, and the resume state."""

    def __init__(self, maze, config: SMMConfig, run_dir, device: torch.device, seed: int, resume: bool) -> None:
        from edl_torchrl.utils import RunDir

        self.maze, self.config, self.device, self.seed = maze, config, device, seed
        self.run = RunDir(run_dir) if run_dir is not None else None
        self.learner = SMMLearner(config, device)
        self.replay = make_smm_replay_buffer(config.total_steps, device)
        self.artifact = SMMArtifact(config=config, run_dir=self.run.path if self.run is not None else None)
        self.artifact.actor = self.learner.actor
        self.artifact.discriminator, self.artifact.density = self.learner.discriminator, self.learner.density
        self.start_epoch, self.env_seed = 0, seed
        # the shared per-epoch bookkeeping: history, logging, metrics.json, checkpoint (with the buffer's size
        # and the snapshots' paths; the buffer itself is saved beside it)
        self.recorder = EpochRecorder(self.run, {"learner": self.learner, **self.learner.optimizers}, resume=resume)
        self.state = self.recorder.resume()
        if self.state.epoch:
            self.start_epoch = self.state.epoch
            stored = self.recorder.stored
            self.replay.extend(load_states(self.run / "replay_buffer", device)[: int(stored["buffer_size"])])
            self.artifact.snapshots = {int(e): self.run / p for e, p in stored["snapshots"].items()}
            self.env_seed = seed + 1000 * self.start_epoch  # fresh episodes after a resume, still deterministic
        self.artifact.metrics = self.recorder.history
        if self.run is not None and self.start_epoch == 0:
            self.run.save_config({**self.run.read_config(), "smm": dataclasses.asdict(config)})

    def train(self, logger, progress: bool) -> None:
        """Collect ``num_envs`` steps at a time; after the warm-up, ``num_envs * updates_per_step`` aux + SAC
        updates per collection; epoch bookkeeping every ``steps_per_epoch`` env steps."""
        from torchrl.collectors import Collector
        from torchrl.envs.utils import ExplorationType
        from tqdm.auto import tqdm

        from edl_torchrl.utils import SectionTimer

        config = self.config
        env_steps = self.start_epoch * config.steps_per_epoch
        remaining = config.total_steps - env_steps
        bar = tqdm(total=config.total_steps, initial=env_steps, unit="step", desc="smm", disable=not progress,
                   dynamic_ncols=True)
        if remaining <= 0:
            bar.close()
            return
        self.recorder.logger = logger
        timer, epoch, epoch_start = SectionTimer(), self.start_epoch, time.perf_counter()
        collector = Collector(_make_smm_env(self.maze, config, self.device, self.env_seed), self.learner.actor,
                              frames_per_batch=config.num_envs, total_frames=remaining, device=self.device,
                              exploration_type=ExplorationType.RANDOM, auto_register_policy_transforms=False)
        self.epoch = epoch
        try:
            self._steps(collector, env_steps, epoch, epoch_start, timer, bar, logger)
        except KeyboardInterrupt as err:  # Ctrl-C: say where (the last checkpoint is where a rerun resumes)
            from edl_torchrl.utils import Interrupted

            raise Interrupted(f"at epoch {self.epoch + 1}/{config.epochs}") from err
        finally:
            collector.shutdown()
            bar.close()

    def _steps(self, collector, env_steps: int, epoch: int, epoch_start: float, timer, bar, logger) -> None:
        """The collection and update loop of :meth:`train` (``self.epoch``: the epochs done)."""
        config = self.config
        iterator = iter(collector)
        while env_steps < config.total_steps:
            with timer("collect"):
                batch = next(iterator).reshape(-1).select(*SMM_STORED_KEYS, strict=False)
                if config.reward_mode == "frozen":
                    with torch.no_grad():
                        self.learner.reward_transform(batch)
                self.replay.extend(batch)
            env_steps += batch.numel()
            if len(self.replay) >= config.warmup_steps:
                for _ in range(config.num_envs * config.updates_per_step):
                    with timer("update"):
                        self.learner.update_from(self.replay)
            bar.update(batch.numel())
            if env_steps % config.steps_per_epoch == 0:
                epoch += 1
                with timer("epoch_end"):
                    metrics = self.end_epoch(epoch, env_steps, time.perf_counter() - epoch_start, timer, logger)
                bar.set_postfix(epoch=epoch, coverage=f"{metrics['cell_coverage']:.2f}")
                epoch_start = time.perf_counter()
                self.epoch = epoch

    def end_epoch(self, epoch: int, env_steps: int, seconds: float, timer, logger) -> dict[str, float]:
        """Metrics of the buffer, state snapshots every ``save_states_every`` epochs, then the recorder's
        logging, metrics.json and checkpoint (the replay buffer saved just before it)."""
        from edl_torchrl.eval.metrics import cell_coverage, max_state_entropy, state_entropy

        config, storage, size = self.config, self.replay.storage, len(self.replay)
        metrics = _epoch_metrics(self.learner, storage, size, self.maze, cell_coverage, state_entropy, max_state_entropy)
        timings = timer.reset()
        metrics.update(epoch=epoch, env_steps=env_steps, epoch_time=seconds)
        metrics.update({f"time_{k}": v for k, v in timings.items()})
        if epoch % config.save_states_every == 0 or epoch == config.epochs:
            states = _buffer_states(storage[:size])
            self.artifact.snapshots[epoch] = (save_states(states, self.run / "states" / f"epoch_{epoch:04d}")
                                              if self.run is not None else states)
        if self.run is not None:
            save_states(storage[:size], self.run / "replay_buffer")
        self.state.epoch, self.state.env_steps, self.state.simulated_steps = epoch, env_steps, env_steps
        snapshots = ({str(e): str(Path(p).relative_to(self.run.path)) for e, p in self.artifact.snapshots.items()}
                     if self.run is not None else {})
        self.recorder.record(metrics, {}, timings, self.state, epoch == config.epochs,
                             wall_time=sum(m["epoch_time"] for m in self.recorder.history) + seconds, extra={"buffer_size": size, "snapshots": snapshots})
        return metrics

    def finish(self) -> SMMArtifact:
        if self.run is not None:
            final = self.artifact.metrics[-1] if self.artifact.metrics else {}
            states_epoch = self.artifact.states_epoch() if self.artifact.snapshots else None
            self.run.update_metrics({"smm": {"final": final, "states_epoch": states_epoch}})
            self.artifact.save(self.run.path)
            self.run.mark_stage_done("explore_smm", epochs=self.config.epochs, states=str(self.artifact.states_path()))
        return self.artifact


def _epoch_metrics(learner: SMMLearner, storage, size: int, maze, cell_coverage, state_entropy,
                   max_state_entropy) -> dict[str, float]:
    states = storage[:size].get(("next", "observation"))
    metrics = learner.pop_stats()
    metrics.update(buffer_size=size, cell_coverage=cell_coverage(states, maze),
                   state_entropy=state_entropy(states, maze), max_state_entropy=max_state_entropy(maze),
                   cell_entropy=state_entropy(states, maze, bins_per_cell=1),
                   max_cell_entropy=max_state_entropy(maze, bins_per_cell=1))
    return metrics
