"""The Learn stage: skill-conditioned PPO assembled from TorchRL parts (docs/reference.md §5).

One *cycle* (the reference's "update") is::

    [batch A = source.collect(actor); train the reward model on A; discard A]   # MI baselines, two-batch
    batch = source.collect(actor)                      # TensorDict [B, T] of complete episodes
    IntrinsicReward(reward)(batch)                     # current model, unless the source brings rewards
    final-step bootstrap switch                        # sets ("next", "terminated") at t = T-1
    GAE(gamma, lambda)(batch); normalise the advantage once over the whole batch
    ppo_epochs x num_minibatches updates of loss_module (ClipPPOLoss by default)

One *epoch* is ``updates_per_epoch`` cycles (50) followed by evaluation (``rollout_skills``: 20 stochastic
rollouts per skill), logging (TorchRL logger, CSV by default), ``metrics.json`` and a checkpoint; a run
resumes from its last checkpoint.

Pluggable pieces
----------------
* ``loss_module``: any PPO-family ``LossModule`` built on ``actor``/``critic`` (``ClipPPOLoss`` default;
  ``A2CLoss``, ``KLPENPPOLoss`` for ablations), or a factory ``(actor, critic, config) -> LossModule``.
  It receives the batch-normalised ``"advantage"`` and ``"value_target"``; the stage sums its ``loss_*``
  outputs.
* ``reward``: a reward module ``td -> [*B, 1]`` (``ReverseMIReward``, ``ForwardMIReward``, EDL rewards),
  applied with :class:`~edl_torchrl.transforms.IntrinsicReward` to each PPO batch before GAE.
* ``model_loss``: the ``LossModule`` training the reward's model (``"auto"``: ``reward.make_loss()`` when
  the reward exposes one, i.e. the MI baselines; ``None``: frozen reward, e.g. EDL's VQ-VAE). Trained with
  its own Adam (lr 1e-3, eps 1e-3) for ``model_epochs x model_minibatches`` on batch A (two-batch
  schedule, the reference's default) or on the PPO batch before relabelling (``two_batch=False``). When a
  collection returns ``2 * num_envs`` episodes (an env built with ``config.env_rows(True)`` rows), its first
  half is batch A and its second half batch B: same policy, B relabelled after the model update, so the
  same schedule as the reference's two sequential collections at half the collection cost.
* ``source``: where batches come from, the :class:`BatchSource` protocol below. Default:
  :class:`CollectorSource`, a TorchRL ``Collector`` on the training env with
  ``frames_per_batch = num_envs * max_steps`` (every batch = one synchronous episode per env).

BatchSource protocol
--------------------
An object with

* ``collect(policy) -> TensorDict[B, T]``: B complete episodes of T steps of the current policy, with its
  ``"action_log_prob"`` (the stage calls it under ``no_grad`` and ``set_exploration_type(RANDOM)`` and counts
  ``B * T`` env steps), holding the transition keys the losses read (``"observation"``, ``"skill"``,
  ``"skill_id"``, ``"action"``, ``("next", ...)``, plus any extra key its critic reads, e.g.
  ``"antigoal"``);
* ``rewards_included``: ``True`` when ``("next", "reward")`` already holds the learner's reward (Sibling
  Rivalry computes its own); then ``reward`` is not applied;
* optionally ``state_dict()`` / ``load_state_dict()`` (saved in checkpoints) and ``shutdown()``.

A source that wants gamma = 1 without a final bootstrap sets ``LearnConfig(gamma=1.0,
final_bootstrap="never")`` (or marks ``("next", "terminated")`` itself and uses ``"always"``).

Faithfulness switches (docs/reference.md §11), defaults follow the reference code
----------------------------------------------------------------------------
* ``adam_eps = 1e-3`` and ``adam = "original"``: eps added before bias correction, as the original code's
  optimiser (``"torch"``: ``torch.optim.Adam``'s form; PyTorch's default eps is 1e-8).
* ``final_bootstrap = "task_goal"``: the MI baselines bootstrap the last step with (1 - complete) V(s_T),
  where complete = within 0.15 of a *task goal* drawn in ``maze.goal_cells`` (§4.1, §11.6, a leak that
  almost never triggers). ``"always"`` is plain truncation bootstrapping, ``"never"`` drops the final
  bootstrap (Sibling Rivalry's terminal reward); a ``completion_fn(batch) -> [B] bool`` passed to
  :func:`learn` replaces the task goal (EDL: within 0.15 of the skill's centroid).
* advantage normalisation once per batch with the population std + 1e-8 (§5), not per minibatch: the stage
  normalises and the default loss gets ``normalize_advantage=False``.
* ``entropy_coeff = 0.025`` weighs the entropy *averaged* over action dims, as the reference; TorchRL's
  losses use the summed entropy of :class:`~edl_torchrl.modules.ScaledBeta`, so the stage passes
  ``entropy_coeff / action_dim`` to the default loss.
* input normalisation (one-hot dims included, §3.2) is a module option (``make_beta_actor(...,
  normalize_inputs=True)``); the stage keeps modules in eval mode while collecting (train mode for the very
  first batch) and in train mode during updates, which is when the reference's normaliser accumulates
  (GAE's value pass always runs in eval mode: TorchRL vmaps it, and the reference's extra first-batch update
  there is not reproduced).

Per-epoch metrics (``LearnResult.history``, ``metrics.json["per_epoch"]``, logger tags ``train/``, ``eval/``,
``time/``): ``train_return`` (mean intrinsic episode return of the PPO batches), the loss module's and the
model loss's scalars (last minibatch of each update, averaged over the epoch; the model's ``accuracy`` /
``mse`` are renamed ``disc_accuracy`` / ``model_loss``), the evaluator's ``eval_return``, ``cell_coverage``,
``final_spread``, ``env_steps`` (PPO-batch transitions, what the reference reports), ``simulated_env_steps``
(batch A included), ``wall_time``, ``epoch_time`` and ``time_<section>`` seconds.

Performance (one thread; ``python benchmarks/ppo_epoch.py`` prints the breakdown)
--------------------------------------------------------------------------------
A reference epoch is 50 collections of 2 x 50 episodes (5000 batched env steps), 2000 reward-model and
2000 PPO minibatch steps. Measured 13.2 s per epoch on the idle 2-core dev box (the original: 285-309 s):
PPO 5.9 s, collection 4.0 s (the Collector with the Beta actor), reward model 2.6 s, GAE + relabelling
0.5 s, evaluation 0.1 s. Per PPO step (loss + backward + Adam, ``python benchmarks/ppo_step.py``) the
default ``FusedClipPPOLoss`` takes 2.8 ms vs ``ClipPPOLoss``'s 3.2 ms for the MI setting (minibatch 250,
2x128) and 4.3 vs 4.8 ms for EDL+SR (~470, 3x128), 1.16x and 1.03x the same computation on plain
``nn.Sequential`` MLPs. What the stage does to get there: batches A and B from one 2N-env collection;
minibatches indexed from one permutation of a contiguous batch holding only the keys the loss reads;
``FusedClipPPOLoss``; fused Adam; ``zero_grad(set_to_none=True)``; a written-out Beta log-density and
entropy in ``ScaledBeta``; actor/critic modules that skip ``TensorDict.from_any`` on their outputs.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any, Callable, Protocol, Sequence, runtime_checkable

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import ClipPPOLoss, LossModule
from torchrl.objectives.value import GAE

from edl_torchrl.envs.point_maze import SUCCESS_RADIUS
from edl_torchrl.optim import ADAM_FORMS, make_adam
from edl_torchrl.transforms import IntrinsicReward

__all__ = [
    "LearnConfig",
    "LearnResult",
    "BatchSource",
    "CollectorSource",
    "learn",
    "make_ppo_loss",
    "sample_task_goals",
    "SkillEvaluator",
]

FINAL_BOOTSTRAP = ("task_goal", "always", "never")
MINIBATCH_SAMPLERS = ("index", "replay_buffer")
PPO_LOSSES = ("fused", "torchrl")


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
        ppo_loss: the default loss's implementation: "fused" (:class:`~edl_torchrl.objectives.FusedClipPPOLoss`,
            ``ClipPPOLoss``'s values and gradients in plain tensor ops, faster) or "torchrl" (``ClipPPOLoss``).
        eval_every: evaluate every this many epochs (and at the last one); 0 disables evaluation.
        eval_rollouts_per_skill: stochastic rollouts per skill (20, Appendix D).
        eval_start_state: None = the env's start rule (reference eval), "center", or a position [2].
        checkpoint_every: checkpoint every this many epochs (1); 0 disables.
        resume: continue from ``run_dir/checkpoints/last.pt`` when it exists.
        seed: seeds torch's global RNG (policy sampling), the env (``env.set_seed``) and the stage's minibatch
            generator; a :class:`~edl_torchrl.transforms.SkillPrior` keeps the seed it was built with.
        logger: TorchRL logger backend ("csv", "tensorboard", "wandb", "mlflow", "none").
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
    ppo_loss: str = "fused"
    eval_every: int = 1
    eval_rollouts_per_skill: int = 20
    eval_start_state: Any = None
    checkpoint_every: int = 1
    resume: bool = True
    seed: int = 0
    logger: str = "csv"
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
        if self.ppo_loss not in PPO_LOSSES:
            raise ValueError(f"ppo_loss must be one of {PPO_LOSSES}, got {self.ppo_loss!r}")
        if not 0.0 <= self.gamma <= 1.0 or not 0.0 <= self.gae_lambda <= 1.0:
            raise ValueError(f"gamma and gae_lambda must lie in [0, 1], got {self.gamma}, {self.gae_lambda}")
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


# ---------------------------------------------------------------------------------------------- sources
@runtime_checkable
class BatchSource(Protocol):
    """Where PPO batches come from (see the module docstring)."""

    rewards_included: bool

    def collect(self, policy: nn.Module) -> TensorDictBase:  # pragma: no cover - protocol
        ...


class CollectorSource:
    """Batches of ``frames_per_batch`` frames from a TorchRL ``Collector`` over ``env`` (default source).

    With ``env.batch_size == [num_envs]`` and episodes of ``max_steps`` steps, ``frames_per_batch =
    num_envs * max_steps`` makes every batch exactly one episode per env, starting at a (partial) reset.
    The collector is built lazily on the first ``collect`` with the policy it is given.
    """

    rewards_included = False

    def __init__(self, env: EnvBase, frames_per_batch: int, *, device: torch.device | str | None = None) -> None:
        self.env = env
        self.frames_per_batch = int(frames_per_batch)
        self.device = device
        self._collector = None
        self._iterator = None
        self._policy = None

    def collect(self, policy: nn.Module) -> TensorDictBase:
        if self._collector is None or policy is not self._policy:
            self.shutdown()
            self._policy = policy
            self._collector = Collector(
                self.env, policy, frames_per_batch=self.frames_per_batch, total_frames=-1,
                auto_register_policy_transforms=False, device=self.device,
            )
            self._iterator = iter(self._collector)
        return next(self._iterator)

    def shutdown(self) -> None:
        if self._collector is not None:
            self._collector.shutdown()
        self._collector = self._iterator = None


# ---------------------------------------------------------------------------------------------- pieces
def make_ppo_loss(actor: nn.Module, critic: nn.Module, config: LearnConfig, *, action_dim: int = 2) -> LossModule:
    """``ClipPPOLoss`` with the reference's settings (§5): clip 0.2, l2 critic x 0.5, entropy per action dim.

    ``normalize_advantage=False`` because the stage normalises once per batch, as the reference;
    ``functional=False`` and ``log_explained_variance=False`` cut per-minibatch overhead (the stage's PPO
    minibatch step is its hot loop: 2000 per epoch). ``config.ppo_loss`` picks the implementation:
    ``"fused"`` (:class:`~edl_torchrl.objectives.FusedClipPPOLoss`, same outputs and state_dict, needs a
    ScaledBeta actor such as ``make_beta_actor``'s) or ``"torchrl"`` (``ClipPPOLoss`` itself).
    """
    from edl_torchrl.objectives.ppo import FusedClipPPOLoss

    loss_class = FusedClipPPOLoss if config.ppo_loss == "fused" else ClipPPOLoss
    try:
        return loss_class(
            actor, critic,
            clip_epsilon=config.clip_epsilon,
            entropy_coeff=config.entropy_coeff / action_dim,
            critic_coeff=config.critic_coeff,
            loss_critic_type="l2",
            normalize_advantage=False,
            functional=False,
            log_explained_variance=False,
        )
    except TypeError as err:
        if loss_class is ClipPPOLoss:
            raise
        raise TypeError(f"{err}. For this actor/critic pass LearnConfig(ppo_loss=\"torchrl\").") from err


def sample_task_goals(maze, n: int, *, margin: float = 0.175, generator: torch.Generator | None = None) -> torch.Tensor:
    """Task goals of the reference env (§2.4): a uniform goal cell plus an offset keeping ``margin`` inside.

    The reference rejects offsets that come within ``margin`` of a wall on the side they point to; this draws
    the offset uniformly in ``[-0.5 + margin, 0.5 - margin]^2``, the same region minus the open sides (the
    difference only matters for the rare task-goal bootstrap leak).
    """
    goal_cells = maze.goal_cells
    device = goal_cells.device
    index = torch.randint(goal_cells.shape[0], (n,), generator=generator, device=device)
    offset = (torch.rand(n, 2, generator=generator, device=device) - 0.5) * (1 - 2 * margin)
    return goal_cells[index] + offset


def _base_env(env: EnvBase) -> EnvBase:
    return env.base_env if isinstance(env, TransformedEnv) else env


class SkillEvaluator:
    """Default per-epoch evaluation: ``rollout_skills`` (R stochastic rollouts per skill) and its metrics.

    Returns ``eval_return`` (mean intrinsic episode return, with the reward model as it is now),
    ``cell_coverage`` (fraction of maze cells entered), ``final_spread`` (mean per-skill final-state spread),
    per skill ``skill_final_spread`` and ``skill_mean_final``, and where the maze has a start room
    ``skills_outside`` / ``skills_outside_by_mean`` with the per-skill ``skill_outside_share`` and
    ``skill_mean_final_outside`` (see :meth:`~edl_torchrl.eval.SkillRollouts.to_dict`).
    """

    def __init__(self, env: EnvBase, reward: nn.Module | None, *, rollouts_per_skill: int = 20,
                 start_state=None, max_steps: int = 50, seed: int = 0) -> None:
        self.env, self.reward = env, reward
        self.rollouts_per_skill, self.start_state, self.max_steps, self.seed = rollouts_per_skill, start_state, max_steps, seed
        self.last_rollouts = None

    def __call__(self, actor: nn.Module, epoch: int) -> dict[str, float]:
        from edl_torchrl.eval.rollouts import rollout_skills

        rollouts = rollout_skills(
            actor, self.env, rollouts_per_skill=self.rollouts_per_skill, start_state=self.start_state,
            max_steps=self.max_steps, exploration="random", reward=self.reward, seed=self.seed + 1000 * epoch,
            keep_data=False,
        )
        self.last_rollouts = rollouts
        maze = getattr(_base_env(self.env), "maze", None)
        inside = maze.in_start_room if getattr(maze, "start_room", None) is not None else None
        summary = rollouts.to_dict(maze, inside=inside)
        metrics = {"final_spread": summary["mean_final_spread"], "skill_final_spread": summary["final_spread"],
                   "skill_mean_final": summary["mean_final_state"]}
        if maze is not None:
            metrics["cell_coverage"] = summary["cell_coverage"]
        if inside is not None:
            metrics.update(skills_outside=summary["skills_outside"], skills_outside_by_mean=summary["skills_outside_by_mean"],
                           skill_outside_share=summary["outside_share"], skill_mean_final_outside=summary["mean_final_outside"])
        if rollouts.returns is not None:
            metrics["eval_return"] = float(rollouts.returns.mean())
        return metrics


@dataclasses.dataclass
class LearnResult:
    """What the learn stage produces: the trained modules and per-epoch metrics.

    ``save(path)`` writes ``path/learn.pt`` (state_dicts + history) and ``path/learn_history.json``;
    ``LearnResult.load(path, actor, critic, model=None)`` restores into freshly built modules.
    """

    actor: nn.Module
    critic: nn.Module
    history: list[dict[str, float]]
    config: LearnConfig
    model: nn.Module | None = None
    timings: dict[str, float] = dataclasses.field(default_factory=dict)

    @property
    def final(self) -> dict[str, float]:
        return self.history[-1] if self.history else {}

    def per_epoch(self) -> dict[str, list[float]]:
        keys = sorted({k for row in self.history for k in row})
        return {k: [row.get(k, math.nan) for row in self.history] for k in keys}

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        state = {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(), "history": self.history,
                 "config": dataclasses.asdict(self.config), "timings": self.timings}
        if self.model is not None:
            state["model"] = self.model.state_dict()
        tmp = path / ".learn.pt.tmp"
        torch.save(state, tmp)
        tmp.replace(path / "learn.pt")
        (path / "learn_history.json").write_text(json.dumps(self.history, indent=1))
        return path / "learn.pt"

    @classmethod
    def load(cls, path: str | Path, actor: nn.Module, critic: nn.Module, model: nn.Module | None = None,
             map_location: str | torch.device = "cpu") -> "LearnResult":
        path = Path(path)
        file = path / "learn.pt" if path.is_dir() else path
        state = torch.load(file, map_location=map_location, weights_only=False)
        actor.load_state_dict(state["actor"])
        critic.load_state_dict(state["critic"])
        if model is not None and "model" in state:
            model.load_state_dict(state["model"])
        return cls(actor=actor, critic=critic, history=state["history"], config=LearnConfig(**state["config"]),
                   model=model, timings=state.get("timings", {}))


# ---------------------------------------------------------------------------------------------- helpers
def _minibatches(flat: TensorDictBase, num: int, generator: torch.Generator) -> list[TensorDictBase]:
    """``num`` disjoint minibatches of ``len(flat) // num`` rows from one random permutation."""
    size = flat.shape[0] // num
    perm = torch.randperm(flat.shape[0], generator=generator, device=generator.device)
    if perm.device != flat.device:
        perm = perm.to(flat.device)
    return [flat[perm[i * size:(i + 1) * size]] for i in range(num)]


def _normalize_advantage(batch: TensorDictBase, per_skill: bool) -> torch.Tensor:
    """(A - mean) / (population std + 1e-8) over the whole batch (the reference), or within each skill's
    transitions (``per_skill``: skills whose returns vary little keep gradients of the same scale)."""
    adv = batch.get("advantage")
    if not per_skill:
        return (adv - adv.mean()) / (adv.std(correction=0) + 1e-8)
    if "skill_id" not in batch.keys():
        raise KeyError("normalize_advantage_per_skill needs the batch's 'skill_id' (a SkillPrior in the env)")
    ids = batch.get("skill_id").reshape(-1)
    flat = adv.reshape(-1)
    num = int(ids.max()) + 1
    count = torch.bincount(ids, minlength=num).clamp(min=1).to(flat.dtype)
    mean = torch.zeros(num, dtype=flat.dtype, device=flat.device).index_add_(0, ids, flat) / count
    centred = flat - mean[ids]
    var = torch.zeros_like(mean).index_add_(0, ids, centred.square()) / count
    return (centred / (var[ids].sqrt() + 1e-8)).reshape(adv.shape)


def _sum_losses(out: TensorDictBase) -> torch.Tensor:
    return sum(value for key, value in out.items() if key.startswith("loss_"))


def _scalar_metrics(out: TensorDictBase) -> dict[str, torch.Tensor]:
    return {key: value.detach() for key, value in out.items() if isinstance(value, torch.Tensor) and value.numel() == 1}


def _action_dim(actor: nn.Module) -> int:
    """Width of the actor's ``"action"`` (from its spec; 2 when it has none)."""
    spec = getattr(actor, "spec", None)
    if spec is not None and "action" in getattr(spec, "keys", lambda: [])():
        spec = spec["action"]
    shape = getattr(spec, "shape", None)
    return int(shape[-1]) if shape is not None and len(shape) else 2


def _set_mode(modules: Sequence[nn.Module | None], train: bool) -> None:
    for module in modules:
        if module is not None:
            module.train(train)


def _loss_keys(loss_module: LossModule, batch: TensorDictBase) -> list:
    """Entries the loss reads, so minibatches index only those. The advantage and value target are
    precomputed by the stage, so the ``("next", ...)`` entries a loss would need to estimate them are dropped."""
    try:
        keys = set(loss_module.in_keys)
    except Exception:  # a custom loss without in_keys: keep everything
        return list(batch.keys(True, True))
    keys = {k for k in keys if not (isinstance(k, tuple) and k[0] == "next")}
    keys.update(["advantage", "value_target", "state_value", "action_log_prob", "action"])
    present = set(batch.keys(True, True))
    return [k for k in keys if k in present]


# ---------------------------------------------------------------------------------------------- the stage
def learn(
    env: EnvBase,
    actor: nn.Module,
    critic: nn.Module,
    config: LearnConfig | None = None,
    *,
    reward: nn.Module | None = None,
    model_loss: LossModule | str | None = "auto",
    loss_module: LossModule | Callable[..., LossModule] | None = None,
    source: BatchSource | None = None,
    evaluator: Callable[[nn.Module, int], dict] | None = None,
    completion_fn: Callable[[TensorDictBase], torch.Tensor] | None = None,
    run_dir=None,
    device: torch.device | str | None = None,
    on_epoch_end: Callable[[int, dict], None] | None = None,
) -> LearnResult:
    """Train ``actor``/``critic`` with PPO on intrinsic rewards (see the module docstring).

    Args:
        env: the training env (``TransformedEnv(PointMazeEnv(maze, num_envs, max_steps), SkillPrior(K))``);
            used by the default source, the task-goal bootstrap and the default evaluator.
        actor: a ``ProbabilisticActor`` writing ``"action"`` and ``"action_log_prob"``.
        critic: a ``ValueOperator`` writing ``"state_value"``.
        config: :class:`LearnConfig` (defaults = the reference).
        reward: reward module applied to every PPO batch (skipped when the source brings rewards).
        model_loss: ``"auto"`` (``reward.make_loss()`` if available), a ``LossModule`` training the reward's
            model, or ``None`` (frozen reward).
        loss_module: a PPO-family ``LossModule`` or a factory ``(actor, critic, config) -> LossModule``;
            default :func:`make_ppo_loss`.
        source: a :class:`BatchSource`; default :class:`CollectorSource` on ``env``.
        evaluator: ``(actor, epoch) -> dict`` of metrics; default :class:`SkillEvaluator`.
        completion_fn: ``batch -> [B] bool``: episodes that count as complete at their last step (no final
            bootstrap there); overrides the task-goal test of ``final_bootstrap="task_goal"``.
        run_dir: a ``RunDir`` or path: logs, ``metrics.json``, ``checkpoints/last.pt``; ``None`` writes nothing.
        device: where the networks and batches live (default: the env's device).
        on_epoch_end: optional callback ``(epoch, metrics)``.
    """
    from edl_torchrl.utils import Progress, RunDir, SectionTimer, load_checkpoint, log_scalars, make_logger, save_checkpoint

    config = config if config is not None else LearnConfig()
    if not isinstance(config, LearnConfig):
        raise TypeError(f"config must be a LearnConfig, got {type(config).__name__}")
    device = torch.device(device) if device is not None else env.device
    torch.manual_seed(config.seed)
    generator = torch.Generator(device=device).manual_seed(config.seed)

    # ---------------------------------------------------------------- components
    if source is None:
        if tuple(env.batch_size) not in ((config.num_envs,), (2 * config.num_envs,)):
            raise ValueError(f"env.batch_size {tuple(env.batch_size)} must be [num_envs={config.num_envs}] or, for the "
                             f"two-batch schedule in one collection, [2 * num_envs] (see LearnConfig.env_rows)")
        base = _base_env(env)
        if getattr(base, "max_steps", config.max_steps) != config.max_steps:
            raise ValueError(f"env episodes last {base.max_steps} steps but config.max_steps={config.max_steps}")
        env.set_seed(config.seed)
        source = CollectorSource(env, env.batch_size.numel() * config.max_steps, device=device)
    elif not isinstance(source, BatchSource):
        raise TypeError("source must provide collect(policy) and rewards_included (the BatchSource protocol)")
    if model_loss == "auto":
        model_loss = reward.make_loss() if reward is not None and hasattr(reward, "make_loss") else None
    elif isinstance(model_loss, str):
        raise ValueError(f"model_loss must be 'auto', a LossModule or None, got {model_loss!r}")
    if loss_module is None:
        loss_module = make_ppo_loss(actor, critic, config, action_dim=_action_dim(actor))
    elif not isinstance(loss_module, LossModule) and callable(loss_module):
        loss_module = loss_module(actor, critic, config)
    if not isinstance(loss_module, LossModule):
        raise TypeError(f"loss_module must be a torchrl LossModule or a factory of one, got {type(loss_module).__name__}")
    relabel = IntrinsicReward(reward) if reward is not None and not source.rewards_included else None
    if reward is None and not source.rewards_included:
        raise ValueError("pass a reward module, or a source whose batches include rewards (rewards_included=True)")
    gae = GAE(gamma=config.gamma, lmbda=config.gae_lambda, value_network=critic, average_gae=False, device=device)
    optimizer = make_adam(loss_module.parameters(), lr=config.lr, eps=config.adam_eps, form=config.adam)
    model = getattr(model_loss, "model", None)
    model_optimizer = (make_adam(model_loss.parameters(), lr=config.model_lr, eps=config.model_adam_eps,
                                 form=config.adam)
                       if model_loss is not None else None)
    maze = getattr(_base_env(env), "maze", None)
    if config.final_bootstrap == "task_goal" and completion_fn is None and maze is None:
        raise ValueError("final_bootstrap='task_goal' needs an env with a .maze (goal_cells) or a completion_fn")
    if evaluator is None and config.eval_every:
        evaluator = SkillEvaluator(env, reward, rollouts_per_skill=config.eval_rollouts_per_skill,
                                   start_state=config.eval_start_state, max_steps=config.max_steps, seed=config.seed)
    replay_buffers: dict[tuple[int, int], ReplayBuffer] = {}  # minibatch_sampler="replay_buffer"

    def replay_buffer(flat: TensorDictBase, size: int) -> ReplayBuffer:
        """A ReplayBuffer holding exactly this batch (rebuilt when the batch or minibatch size changes)."""
        key = (flat.shape[0], size)
        if key not in replay_buffers:
            replay_buffers.clear()
            replay_buffers[key] = ReplayBuffer(storage=LazyTensorStorage(flat.shape[0], device=device),
                                               sampler=SamplerWithoutReplacement(drop_last=True), batch_size=size)
        rb = replay_buffers[key]
        rb.empty()
        rb.extend(flat)
        return rb

    # ---------------------------------------------------------------- run directory, resume
    run = RunDir(run_dir) if run_dir is not None and not isinstance(run_dir, RunDir) else run_dir
    logger = make_logger(run, backend=config.logger) if run is not None else None
    ckpt_path = run.subdir("checkpoints") / "last.pt" if run is not None else None
    history: list[dict[str, float]] = []
    start_epoch, env_steps, simulated_steps, wall_offset = 0, 0, 0, 0.0
    first_collection = True
    if run is not None and config.resume and ckpt_path.exists():
        targets = dict(actor=actor, critic=critic, loss_module=loss_module, optimizer=optimizer, generator=generator)
        if model_loss is not None:
            targets.update(model_loss=model_loss, model_optimizer=model_optimizer)
        if hasattr(source, "load_state_dict") and hasattr(source, "state_dict"):
            targets["source"] = source
        if isinstance(env, TransformedEnv):
            targets["env_transform"] = env.transform
        state = load_checkpoint(ckpt_path, restore_global_rng=True, **targets)
        start_epoch, env_steps, simulated_steps = state["epoch"], state["env_steps"], state["simulated_steps"]
        history, wall_offset, first_collection = list(state["history"]), state["wall_time"], False
    if run is not None:
        run.save_config({**run.read_config(), "learn": dataclasses.asdict(config)})

    timer = SectionTimer(device=device)
    # the progress line counts simulated env steps (batch A and excluded sibling episodes included)
    per_update = int(getattr(source, "frames_per_batch", config.frames_per_batch))
    if model_loss is not None and config.two_batch and per_update == config.frames_per_batch:
        per_update *= 2  # batch A comes from a second collection
    total_frames = config.epochs * config.updates_per_epoch * per_update
    progress = Progress(total_frames, unit="steps", desc="learn", initial=simulated_steps, disable=not config.progress)
    modules = (actor, critic, model)
    batch_keys = None
    start_time = time.perf_counter() - wall_offset
    progress_steps = simulated_steps

    def collect() -> TensorDictBase:
        nonlocal first_collection, simulated_steps
        _set_mode(modules, first_collection)  # reference: fresh modules collect the first batch in train mode
        first_collection = False
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            batch = source.collect(actor)
        simulated_steps += int(getattr(source, "frames_per_batch", batch.numel()))  # SR: excluded siblings too
        return batch

    def train_model(batch: TensorDictBase, sums: dict) -> None:
        flat = batch.select(*[k for k in model_loss.in_keys if k in batch.keys(True, True)]).reshape(-1)
        _set_mode((model,), True)
        for _ in range(config.model_epochs):
            for mb in _minibatches(flat, config.model_minibatches, generator):
                out = model_loss(mb)
                _sum_losses(out).backward()
                model_optimizer.step()
                model_optimizer.zero_grad(set_to_none=True)
        for key, value in _scalar_metrics(out).items():  # metrics of the last minibatch
            sums[key] = sums.get(key, 0.0) + value
        _set_mode((model,), False)

    try:
        for epoch in range(start_epoch, config.epochs):
            sums: dict[str, Any] = {}
            epoch_start = time.perf_counter()
            timer.reset()
            for _ in range(config.updates_per_epoch):
                with timer("collect"):
                    batch = collect()
                if model_loss is not None and config.two_batch:
                    if batch.shape[0] == 2 * config.num_envs:
                        # One collection of 2N episodes = batches A and B of the same policy: the reference
                        # collects B after training the model on A, but the policy is the same and B's rewards
                        # are computed below with the updated model, so this is the same schedule.
                        model_batch, batch = batch[: config.num_envs], batch[config.num_envs:]
                    else:
                        model_batch = batch
                        with timer("collect"):
                            batch = collect()
                    with timer("model"):
                        train_model(model_batch, sums)
                elif model_loss is not None:
                    with timer("model"):
                        train_model(batch, sums)
                with timer("reward"), torch.no_grad():
                    if relabel is not None:
                        relabel(batch)
                    sums["train_return"] = sums.get("train_return", 0.0) + batch.get(("next", "reward")).sum(-2).mean()
                with timer("gae"), torch.no_grad():
                    _apply_final_bootstrap(batch, config, completion_fn, maze, generator)
                    _set_mode((critic,), False)  # GAE vmaps the critic: no running-normaliser update there
                    gae(batch)
                    if config.normalize_advantage:
                        batch.set("advantage", _normalize_advantage(batch, config.normalize_advantage_per_skill))
                with timer("ppo"):
                    if batch_keys is None:
                        batch_keys = _loss_keys(loss_module, batch)
                    flat = batch.select(*batch_keys).reshape(-1)
                    _set_mode((actor, critic), True)
                    size = flat.shape[0] // config.num_minibatches
                    rb = replay_buffer(flat, size) if config.minibatch_sampler == "replay_buffer" else None
                    for _ in range(config.ppo_epochs):
                        if rb is not None:
                            minibatches = (rb.sample() for _ in range(config.num_minibatches))
                        else:
                            minibatches = _minibatches(flat, config.num_minibatches, generator)
                        for mb in minibatches:
                            out = loss_module(mb)
                            _sum_losses(out).backward()
                            optimizer.step()
                            optimizer.zero_grad(set_to_none=True)
                    for key, value in _scalar_metrics(out).items():
                        sums[key] = sums.get(key, 0.0) + value
                env_steps += batch.numel()
                progress.update(simulated_steps - progress_steps, epoch=f"{epoch + 1}/{config.epochs}")
                progress_steps = simulated_steps

            n = config.updates_per_epoch
            metrics = {key: float(value) / n for key, value in sums.items()}
            if "accuracy" in metrics:
                metrics["disc_accuracy"] = metrics.pop("accuracy")
            if "mse" in metrics:
                metrics["model_loss"] = metrics.pop("mse")
            train_time = time.perf_counter() - epoch_start
            eval_metrics = {}
            if evaluator is not None and config.eval_every and ((epoch + 1) % config.eval_every == 0 or epoch + 1 == config.epochs):
                with timer("eval"), torch.no_grad():
                    _set_mode(modules, False)
                    eval_metrics = dict(evaluator(actor, epoch))
                metrics.update(eval_metrics)
            metrics.update(epoch=epoch + 1, env_steps=env_steps, simulated_env_steps=simulated_steps,
                           wall_time=time.perf_counter() - start_time, epoch_time=time.perf_counter() - epoch_start,
                           train_time=train_time)
            metrics.update({f"time_{k}": v for k, v in timer.todict().items()})
            history.append(metrics)
            progress.set_extras(ret=f"{metrics.get('eval_return', metrics.get('train_return', math.nan)):.1f}")
            if run is not None:
                train_metrics = {k: v for k, v in metrics.items() if k not in eval_metrics and not k.startswith("time_")}
                log_scalars(logger, train_metrics, step=env_steps, prefix="train/")
                log_scalars(logger, eval_metrics, step=env_steps, prefix="eval/")
                log_scalars(logger, timer.todict(), step=env_steps, prefix="time/")
                per_epoch = {k: [row.get(k) for row in history] for k in sorted({k for r in history for k in r})}
                run.update_metrics({"per_epoch": per_epoch, "final": metrics})
                if config.checkpoint_every and ((epoch + 1) % config.checkpoint_every == 0 or epoch + 1 == config.epochs):
                    with timer("checkpoint"):
                        extra = dict(model_loss=model_loss, model_optimizer=model_optimizer) if model_loss is not None else {}
                        if hasattr(source, "state_dict") and hasattr(source, "load_state_dict"):
                            extra["source"] = source
                        if isinstance(env, TransformedEnv):
                            extra["env_transform"] = env.transform
                        save_checkpoint(ckpt_path, actor=actor, critic=critic, loss_module=loss_module,
                                        optimizer=optimizer, generator=generator, epoch=epoch + 1, env_steps=env_steps,
                                        simulated_steps=simulated_steps, history=history,
                                        wall_time=time.perf_counter() - start_time, **extra)
            if on_epoch_end is not None:
                on_epoch_end(epoch, metrics)
    finally:
        progress.close()
        if hasattr(source, "shutdown"):
            source.shutdown()
    _set_mode(modules, False)
    return LearnResult(actor=actor, critic=critic, history=history, config=config, model=model,
                       timings=timer.todict())


def _apply_final_bootstrap(batch: TensorDictBase, config: LearnConfig, completion_fn, maze, generator) -> None:
    """Mark ``("next", "terminated")`` at the last step where the final bootstrap is switched off."""
    if config.final_bootstrap == "always" and completion_fn is None:
        return
    terminated = batch.get(("next", "terminated")).clone()
    if config.final_bootstrap == "never":
        complete = torch.ones(batch.shape[0], dtype=torch.bool, device=terminated.device)
    elif completion_fn is not None:
        complete = completion_fn(batch).reshape(batch.shape[0]).to(torch.bool)
    else:
        goals = sample_task_goals(maze, batch.shape[0], margin=config.goal_margin, generator=generator)
        final = batch.get(("next", "observation"))[:, -1]
        complete = (final - goals.to(final.device)).norm(dim=-1) <= config.goal_threshold
    terminated[:, -1, 0] |= complete
    batch.set(("next", "terminated"), terminated)
    batch.set(("next", "done"), batch.get(("next", "done")) | terminated)
