"""The Learn stage: skill-conditioned PPO assembled from TorchRL parts (docs/reference.md §5).

One *cycle* (the reference's "update") is, with each line one replaceable part of
:class:`~edl_torchrl.stages.learn_components.LearnComponents`::

    batch_a, batch = collect()                 # source: episodes of the current policy (A: reward-model batch)
    model_trainer.train(batch_a)               # MI baselines: q(z|s') or q(s'|z) on batch A
    relabel(batch)                             # the intrinsic reward, with the model as it is now
    advantage(batch)                           # final-step bootstrap switch, GAE, normalisation
    updater.update(batch)                      # PPO epochs x minibatches (TorchRL's ClipPPOLoss)

One *epoch* is ``updates_per_epoch`` cycles (50), then ``evaluator(actor, epoch)`` and the recorder
(history, logger, ``metrics.json``, checkpoint); a run resumes from its last checkpoint.

Replacing a part: pass it to :func:`learn` (``learn(env, actor, critic, config, updater=my_updater)``,
``source=SiblingRivalry(...)``, ``evaluator=...``), or build the defaults with
``LearnComponents.build(...)`` and ``dataclasses.replace`` one. ``loss_module`` (a PPO-family
``LossModule`` or a factory ``(actor, critic, config) -> LossModule``, e.g. ``KLPENPPOLoss``) and
``reward`` (any reward module ``td -> [*B, 1]``) are the usual ablation points.

Faithfulness switches (docs/reference.md §11), defaults follow the reference code
---------------------------------------------------------------------------
* ``adam_eps = 1e-3`` and ``adam = "original"``: eps added before bias correction, as the original code's
  optimiser (``"torch"``: ``torch.optim.Adam``'s form; PyTorch's default eps is 1e-8).
* ``final_bootstrap = "task_goal"``: the MI baselines bootstrap the last step with (1 - complete) V(s_T),
  complete = within 0.15 of a *task goal* drawn in ``maze.goal_cells`` (§4.1, §11.6, a leak that almost
  never triggers); ``"always"`` is plain truncation bootstrapping, ``"never"`` drops it (Sibling
  Rivalry's terminal reward); a ``completion_fn(batch) -> [B] bool`` replaces the task goal.
* advantages normalised once per batch with the population std + 1e-8 (§5), not per minibatch.
* ``entropy_coeff = 0.025`` weighs the entropy *averaged* over action dims, as the reference; TorchRL's
  loss uses the summed entropy of :class:`~edl_torchrl.modules.ScaledBeta`, so the loss gets
  ``entropy_coeff / action_dim``.
* input normalisation (one-hot dims included, §3.2) is a module option; modules are in eval mode while
  collecting (train mode for the very first batch) and in train mode during updates, which is when the
  reference's normaliser accumulates.

Per-epoch metrics (``LearnResult.history``, ``metrics.json["per_epoch"]``): ``train_return`` (mean
intrinsic episode return of the PPO batches), the loss's and the reward model's scalars (last minibatch
of each cycle, averaged over the epoch), the evaluator's metrics, ``env_steps`` (PPO-batch transitions, as
the reference reports), ``simulated_env_steps`` (batch A and excluded siblings included), ``wall_time``,
``epoch_time``, ``train_time`` and ``time_<part>`` seconds.

Randomness: a private ``torch.Generator`` (minibatches, task goals) and torch's global RNG for policy
sampling, seeded with ``config.seed`` inside ``torch.random.fork_rng``, so the caller's RNG is untouched.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any, Callable

import torch
from torch import nn
from torchrl.envs import EnvBase

from edl_torchrl.envs.point_maze import SUCCESS_RADIUS
from edl_torchrl.optim import ADAM_FORMS
from edl_torchrl.stages.learn_components import (BatchSource, CollectorSource, EpochRecorder, LearnComponents,
                                                 RunState, accumulate, collect, epoch_means, make_ppo_loss,
                                                 sample_task_goals, set_train_mode, steps_per_update)

__all__ = ["LearnConfig", "LearnResult", "BatchSource", "CollectorSource", "LearnComponents", "learn",
           "make_ppo_loss", "sample_task_goals"]

FINAL_BOOTSTRAP = ("task_goal", "always", "never")
MINIBATCH_SAMPLERS = ("index", "replay_buffer")


@dataclasses.dataclass
class LearnConfig:
    """PPO learn-stage settings; defaults are the reference's (docs/reference.md §5, §8.1, Table 3).

    Attributes:
        epochs: training epochs (paper budget: 50).
        updates_per_epoch: PPO batches per epoch (the reference's ``cycles_per_epoch`` = 50).
        num_envs: episodes per batch (``rollouts`` = 50); the env must have this batch size.
        max_steps: episode length T (50); each batch is [num_envs, max_steps].
        ppo_epochs: passes over each batch (``update_epochs_per_rollout`` = 4).
        num_minibatches: minibatches per pass (``n_mini_batches`` = 10: 250 transitions each).
        lr: Adam learning rate of policy + value (3e-4).
        adam_eps: Adam eps (the original code's 1e-3; PyTorch's default is 1e-8).
        adam: where Adam adds eps (policy + value and reward-model optimisers): "original" (before bias
            correction, the original code's form; see :mod:`edl_torchrl.optim`) or "torch".
        gamma: discount (0.99).
        gae_lambda: GAE lambda (0.98).
        entropy_coeff: weight of the entropy bonus, per action dim (0.025, see module doc).
        clip_epsilon: PPO clip (0.2, the reference default).
        critic_coeff: value-loss weight (0.5 x mean squared error).
        max_grad_norm: rescale each PPO step's gradient to at most this norm (None or 0: the reference's
            unclipped steps).
        max_importance_ratio: cap of each sample's ratio pi / pi_old in the surrogate (TorchRL's
            ``ClipPPOLoss(max_importance_ratio=)``; None or 0: uncapped, the reference).
        compile: run the PPO loss (forward and backward) through ``torch.compile``; the first update compiles
            it, and where that fails the stage says so in one line and runs eager.
        target_kl: end a batch's PPO passes early once a minibatch's approximate KL exceeds 1.5 x this
            (None or 0: the reference's fixed number of passes).
        normalize_advantage: normalise advantages once per batch (population std + 1e-8).
        normalize_advantage_per_skill: normalise within each skill's transitions instead (not in the
            reference; an ablation: with one scale for the batch, skills with large returns dominate it).
        final_bootstrap: "task_goal" (reference MI leak), "always", or "never" (see module doc).
        goal_threshold: success radius for the task-goal / completion test (0.15).
        goal_margin: margin of task-goal points inside their goal cell (0.175, §2.4 for "square*" mazes).
        model_lr, model_adam_eps: the reward model's Adam (reference aux optimiser: lr 1e-3, eps 1e-3).
        model_epochs, model_minibatches: reward-model passes / minibatches per batch (4 x 10).
        two_batch: train the model on a separate batch that is then discarded (reference, §5; doubles the
            simulated env steps); False trains on the PPO batch before relabelling it.
        minibatch_sampler: "index" (a permutation per pass over one contiguous batch TensorDict, fastest)
            or "replay_buffer" (TorchRL ``ReplayBuffer`` + ``SamplerWithoutReplacement(drop_last=True)``);
            both draw each transition once per pass and drop the remainder.
        eval_every: evaluate every this many epochs (and at the last one); 0 disables evaluation.
        eval_rollouts_per_skill: stochastic rollouts per skill (20, Appendix D).
        eval_start_state: None = the env's start rule (reference eval), "center", or a position [2].
        checkpoint_every: checkpoint every this many epochs (1); 0 disables.
        resume: continue from ``run_dir/checkpoint.pt`` when it exists.
        seed: seeds torch's global RNG (policy sampling), the env (``env.set_seed``) and the stage's minibatch
            generator; a :class:`~edl_torchrl.transforms.SkillPrior` keeps the seed it was built with.
        progress: show a progress line on stderr.
    """

    epochs: int = 50
    updates_per_epoch: int = 50
    num_envs: int = 50
    max_steps: int = 50
    ppo_epochs: int = 4
    num_minibatches: int = 10
    lr: float = 3e-4
    adam_eps: float = 1e-3
    adam: str = "original"
    gamma: float = 0.99
    gae_lambda: float = 0.98
    entropy_coeff: float = 0.025
    clip_epsilon: float = 0.2
    critic_coeff: float = 0.5
    max_grad_norm: float | None = None
    max_importance_ratio: float | None = None
    target_kl: float | None = None
    compile: bool = False
    normalize_advantage: bool = True
    normalize_advantage_per_skill: bool = False
    final_bootstrap: str = "task_goal"
    goal_threshold: float = SUCCESS_RADIUS
    goal_margin: float = 0.175
    model_lr: float = 1e-3
    model_adam_eps: float = 1e-3
    model_epochs: int = 4
    model_minibatches: int = 10
    two_batch: bool = True
    minibatch_sampler: str = "index"
    eval_every: int = 1
    eval_rollouts_per_skill: int = 20
    eval_start_state: Any = None
    checkpoint_every: int = 1
    resume: bool = True
    seed: int = 0
    progress: bool = True

    def __post_init__(self) -> None:
        positive = ("epochs", "updates_per_epoch", "num_envs", "max_steps", "ppo_epochs", "num_minibatches",
                    "model_epochs", "model_minibatches", "eval_rollouts_per_skill")
        for name in positive:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"LearnConfig.{name} must be a positive int, got {value!r}")
        for name in ("eval_every", "checkpoint_every"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"LearnConfig.{name} must be a non-negative int, got {value!r}")
        if self.final_bootstrap not in FINAL_BOOTSTRAP:
            raise ValueError(f"final_bootstrap must be one of {FINAL_BOOTSTRAP}, got {self.final_bootstrap!r}")
        if self.minibatch_sampler not in MINIBATCH_SAMPLERS:
            raise ValueError(f"minibatch_sampler must be one of {MINIBATCH_SAMPLERS}, got {self.minibatch_sampler!r}")
        if self.adam not in ADAM_FORMS:
            raise ValueError(f"adam must be one of {ADAM_FORMS}, got {self.adam!r}")
        if not 0.0 <= self.gamma <= 1.0 or not 0.0 <= self.gae_lambda <= 1.0:
            raise ValueError(f"gamma and gae_lambda must lie in [0, 1], got {self.gamma}, {self.gae_lambda}")
        for name in ("max_grad_norm", "max_importance_ratio", "target_kl"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not value >= 0):
                raise ValueError(f"LearnConfig.{name} must be None, 0 (both: off) or > 0, got {value!r}")
            if value == 0:
                setattr(self, name, None)  # 0 is off, so a sweep grid can hold the unguarded arm
        if self.lr <= 0 or self.model_lr <= 0 or self.adam_eps <= 0 or self.model_adam_eps <= 0:
            raise ValueError("learning rates and Adam eps must be positive")

    @property
    def frames_per_batch(self) -> int:
        """Env steps of one PPO batch (what the reference reports as env steps)."""
        return self.num_envs * self.max_steps

    def env_rows(self, trains_model: bool) -> int:
        """Rows to give the training env: 2 * num_envs when a reward model is trained with the two-batch
        schedule (batches A and B come from one collection, halving collection time), else num_envs."""
        return 2 * self.num_envs if trains_model and self.two_batch else self.num_envs


@dataclasses.dataclass
class LearnResult:
    """What the Learn stage produces: the trained modules, per-epoch metrics, and how to rebuild them.

    ``save(path)`` writes ``path/learn.pt`` (state_dicts, history, config and the modules' build specs) and
    ``path/learn_history.json``; ``LearnResult.load(path)`` rebuilds the actor, critic and reward model from
    their stored build specs (or restores into modules you pass).
    """

    actor: nn.Module
    critic: nn.Module
    history: list[dict[str, Any]]
    config: LearnConfig
    model: nn.Module | None = None
    timings: dict[str, float] = dataclasses.field(default_factory=dict)

    @property
    def final(self) -> dict[str, Any]:
        return self.history[-1] if self.history else {}

    def per_epoch(self) -> dict[str, list]:
        keys = sorted({k for row in self.history for k in row})
        return {k: [row.get(k, math.nan) for row in self.history] for k in keys}

    def model_config(self) -> dict[str, Any]:
        """The build specs of the actor, critic and reward model (None where a module has none)."""
        from edl_torchrl.modules import build_spec

        return {"actor": build_spec(self.actor), "critic": build_spec(self.critic),
                "model": build_spec(self.model) if self.model is not None else None}

    def save(self, path: str | Path) -> Path:
        from edl_torchrl.utils import replace_atomically

        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        state = {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(), "history": self.history,
                 "config": dataclasses.asdict(self.config), "timings": self.timings, "model_config": self.model_config()}
        if self.model is not None:
            state["model"] = self.model.state_dict()
        replace_atomically(path / "learn.pt", lambda tmp: torch.save(state, tmp))
        (path / "learn_history.json").write_text(json.dumps(self.history, indent=1))
        return path / "learn.pt"

    @classmethod
    def load(cls, path: str | Path, actor: nn.Module | None = None, critic: nn.Module | None = None,
             model: nn.Module | None = None, map_location: str | torch.device = "cpu") -> "LearnResult":
        """Load ``path/learn.pt``; modules not given are rebuilt from the stored build specs."""
        from edl_torchrl.modules import build_from_spec
        from edl_torchrl.utils import read_torch_file

        file = Path(path) / "learn.pt" if Path(path).is_dir() else Path(path)
        state = read_torch_file(file, map_location=map_location, what="a Learn-stage result (learn.pt)",
                                weights_only=False)
        specs = state.get("model_config") or {}
        actor = actor if actor is not None else build_from_spec(specs.get("actor"), "actor", file)
        critic = critic if critic is not None else build_from_spec(specs.get("critic"), "critic", file)
        if model is None and state.get("model") is not None and specs.get("model") is not None:
            model = build_from_spec(specs["model"], "model", file)
        actor.load_state_dict(state["actor"])
        critic.load_state_dict(state["critic"])
        if model is not None and "model" in state:
            model.load_state_dict(state["model"])
        return cls(actor=actor, critic=critic, history=state["history"], config=LearnConfig(**state["config"]),
                   model=model, timings=state.get("timings", {}))


def learn(
    env: EnvBase,
    actor: nn.Module,
    critic: nn.Module,
    config: LearnConfig | None = None,
    *,
    run_dir=None,
    logger=None,
    device: torch.device | str | None = None,
    on_epoch_end: Callable[[int, dict], None] | None = None,
    components: LearnComponents | None = None,
    **parts: Any,
) -> LearnResult:
    """Train ``actor`` / ``critic`` with PPO on intrinsic rewards (see the module docstring).

    Args:
        env: the training env (``TransformedEnv(PointMazeEnv(maze, N, T), SkillPrior(K))``), used by the
            default source, the task-goal bootstrap and the default evaluator.
        actor, critic: a ``ProbabilisticActor`` writing ``"action"`` / ``"action_log_prob"``, a
            ``ValueOperator`` writing ``"state_value"``.
        config: :class:`LearnConfig` (defaults = the reference).
        run_dir: a ``RunDir`` or path for ``metrics.json`` and ``checkpoint.pt``; ``None`` writes nothing.
        logger: a TorchRL logger (e.g. ``edl_torchrl.utils.make_logger(run, "csv")``) or None.
        device: where networks and batches live (default: the env's device).
        on_epoch_end: optional callback ``(epoch, metrics)``.
        components: all parts, prebuilt (:class:`LearnComponents`); otherwise they are built by
            ``LearnComponents.build`` from ``parts``: ``reward``, ``model_loss`` ("auto", a LossModule or
            None), ``loss_module``, ``source``, ``evaluator``, ``completion_fn``, and any of the built
            parts replaced by name (``advantage=``, ``updater=``, ``model_trainer=``, ``relabel=``).
    """
    config = config if config is not None else LearnConfig()
    if not isinstance(config, LearnConfig):
        raise TypeError(f"config must be a LearnConfig, got {type(config).__name__}")
    device = torch.device(device) if device is not None else env.device
    parts_ = components if components is not None else _build(env, actor, critic, config, device, parts)
    run = _run_dir(run_dir, config)
    recorder = EpochRecorder(run, parts_.checkpoint_targets(actor, critic, env), logger=logger,
                             checkpoint_every=config.checkpoint_every, resume=config.resume)
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        torch.manual_seed(config.seed)  # policy sampling; the caller's global RNG is restored afterwards
        state = recorder.resume()
        _run_epochs(parts_, actor, critic, config, state, recorder, device, on_epoch_end)
    set_train_mode((actor, critic, getattr(parts_.model_trainer, "model", None)), False)
    return LearnResult(actor=actor, critic=critic, history=recorder.history, config=config,
                       model=getattr(parts_.model_trainer, "model", None), timings=recorder.timings)


def _build(env, actor, critic, config, device, parts: dict) -> LearnComponents:
    built_names = {"advantage", "updater", "model_trainer", "relabel"}
    unknown = set(parts) - built_names - {"reward", "model_loss", "loss_module", "source", "evaluator", "completion_fn"}
    if unknown:
        raise TypeError(f"learn() got unexpected arguments {sorted(unknown)}")
    replaced = {k: parts.pop(k) for k in list(parts) if k in built_names}
    built = LearnComponents.build(env, actor, critic, config, device=device, **parts)
    return dataclasses.replace(built, **replaced) if replaced else built


def _run_dir(run_dir, config: LearnConfig):
    from edl_torchrl.utils import RunDir

    if run_dir is None:
        return None
    run = run_dir if isinstance(run_dir, RunDir) else RunDir(run_dir)
    run.save_config({**run.read_config(), "learn": dataclasses.asdict(config)})
    return run


def _run_epochs(parts: LearnComponents, actor, critic, config: LearnConfig, state: RunState,
                recorder: EpochRecorder, device, on_epoch_end) -> None:
    """The epochs loop: ``updates_per_epoch`` cycles, then evaluation and recording."""
    from tqdm.auto import tqdm

    from edl_torchrl.utils import SectionTimer

    modules = (actor, critic, getattr(parts.model_trainer, "model", None))
    timer, per_update = SectionTimer(), steps_per_update(parts, config)
    bar = tqdm(total=config.epochs * config.updates_per_epoch * per_update, initial=state.simulated_steps,
               unit="step", unit_scale=True, desc="learn", disable=not config.progress, dynamic_ncols=True)
    start = time.perf_counter() - state.wall_offset
    from edl_torchrl.utils import Interrupted

    try:
        for epoch in range(state.epoch, config.epochs):
            sums, epoch_start, done_before = {}, time.perf_counter(), state.simulated_steps
            timer.reset()
            for _ in range(config.updates_per_epoch):
                _cycle(parts, actor, modules, config, state, sums, timer)
                bar.update(state.simulated_steps - done_before)
                done_before = state.simulated_steps
            metrics, eval_metrics = _end_epoch(parts, actor, modules, config, epoch, sums, timer, epoch_start)
            state.epoch = epoch + 1
            metrics.update(epoch=state.epoch, env_steps=state.env_steps, simulated_env_steps=state.simulated_steps,
                           wall_time=time.perf_counter() - start, epoch_time=time.perf_counter() - epoch_start)
            metrics.update({f"time_{k}": v for k, v in timer.todict().items()})
            bar.set_postfix(epoch=f"{state.epoch}/{config.epochs}",
                            ret=f"{metrics.get('eval_return', metrics.get('train_return', math.nan)):.1f}")
            recorder.record(metrics, eval_metrics, timer.todict(), state, state.epoch == config.epochs,
                            wall_time=time.perf_counter() - start)
            if on_epoch_end is not None:
                on_epoch_end(epoch, metrics)
    except KeyboardInterrupt as err:  # Ctrl-C: say where (the last checkpoint is where a rerun resumes)
        if isinstance(err, Interrupted):
            raise
        raise Interrupted(f"at epoch {state.epoch + 1}/{config.epochs}") from err
    finally:
        bar.close()
        recorder.timings = timer.todict()
        if hasattr(parts.source, "shutdown"):
            parts.source.shutdown()


def _cycle(parts: LearnComponents, actor, modules, config: LearnConfig, state: RunState, sums: dict, timer) -> None:
    """One update: collect, train the reward model, relabel, advantages, PPO (module docstring)."""
    with timer("collect"):
        model_batch, batch = collect(parts, actor, modules, config, state)
    if model_batch is not None:
        with timer("model"):
            accumulate(sums, parts.model_trainer.train(model_batch))
    with timer("reward"), torch.no_grad():
        if parts.relabel is not None:
            parts.relabel(batch)
        accumulate(sums, {"train_return": batch.get(("next", "reward")).sum(-2).mean()})
    with timer("gae"):
        parts.advantage(batch)
    with timer("ppo"):
        accumulate(sums, parts.updater.update(batch))
    state.env_steps += batch.numel()


def _end_epoch(parts: LearnComponents, actor, modules, config: LearnConfig, epoch: int, sums: dict, timer,
               epoch_start: float) -> tuple[dict, dict]:
    metrics = epoch_means(sums, config.updates_per_epoch)
    metrics["train_time"] = time.perf_counter() - epoch_start
    eval_metrics: dict[str, Any] = {}
    last = epoch + 1 == config.epochs
    if parts.evaluator is not None and config.eval_every and ((epoch + 1) % config.eval_every == 0 or last):
        with timer("eval"), torch.no_grad():
            set_train_mode(modules, False)
            eval_metrics = dict(parts.evaluator(actor, epoch))
        metrics.update(eval_metrics)
    return metrics, eval_metrics
