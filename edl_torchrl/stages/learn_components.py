"""The replaceable parts of the Learn stage: where batches come from, the reward-model trainer, the
advantage estimator, the PPO updater and the epoch recorder (see :mod:`edl_torchrl.stages.learning`).

Each part is a small object with one job; :class:`LearnComponents` bundles them, builds the reference's
defaults (:meth:`LearnComponents.build`) and lets an ablation swap one (``dataclasses.replace(parts,
updater=MyUpdater(...))`` or ``learn(..., updater=...)``).
"""
from __future__ import annotations

import copy
import dataclasses
import sys
import time
from collections.abc import Callable, Mapping
from typing import Any, Protocol, runtime_checkable

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import ClipPPOLoss, LossModule
from torchrl.objectives.value import GAE

from edl_torchrl.optim import make_adam
from edl_torchrl.transforms import IntrinsicReward

__all__ = ["BatchSource", "CollectorSource", "CompiledLoss", "RewardModelTrainer", "AdvantageEstimator", "PPOUpdater",
           "EpochRecorder", "LearnComponents", "make_ppo_loss", "sample_task_goals"]

#: Loss outputs renamed in the per-epoch metrics (the reward model's metrics next to PPO's).
MODEL_METRIC_NAMES = {"accuracy": "disc_accuracy", "mse": "model_loss"}


# ---------------------------------------------------------------------------------------------- sources
@runtime_checkable
class BatchSource(Protocol):
    """Where PPO batches come from: ``collect(policy) -> TensorDict[B, T]`` of complete episodes of the
    current policy (with its ``"action_log_prob"``) and ``rewards_included`` (True when the batches already
    hold the learner's reward). Optional: ``frames_per_batch``, ``state_dict()`` / ``load_state_dict()``,
    ``shutdown()``."""

    rewards_included: bool

    def collect(self, policy: nn.Module) -> TensorDictBase:  # pragma: no cover - protocol
        ...


class CollectorSource:
    """Batches of ``frames_per_batch`` frames from a TorchRL ``Collector`` over ``env`` (the default source).

    With ``env.batch_size == [N]`` and episodes of ``max_steps`` steps, ``frames_per_batch = N * max_steps``
    makes every batch exactly one episode per env, starting at a (partial) reset. The collector is built
    lazily on the first ``collect`` with the policy it is given. ``rewards_included=True`` when the env
    itself pays the learner's reward (a task env), so no intrinsic reward relabels the batches.
    """

    def __init__(self, env: EnvBase, frames_per_batch: int, *, device: torch.device | str | None = None,
                 rewards_included: bool = False) -> None:
        self.env, self.frames_per_batch, self.device = env, int(frames_per_batch), device
        self.rewards_included = bool(rewards_included)
        self._collector = self._iterator = self._policy = None

    def collect(self, policy: nn.Module) -> TensorDictBase:
        if self._collector is None or policy is not self._policy:
            self.shutdown()
            self._policy = policy
            self._collector = Collector(self.env, policy, frames_per_batch=self.frames_per_batch, total_frames=-1,
                                        auto_register_policy_transforms=False, device=self.device)
            self._iterator = iter(self._collector)
        return next(self._iterator)

    def shutdown(self) -> None:
        if self._collector is not None:
            self._collector.shutdown()
        self._collector = self._iterator = None


def _minibatches(flat: TensorDictBase, num: int, generator: torch.Generator) -> list[TensorDictBase]:
    """``num`` disjoint minibatches of ``len(flat) // num`` rows from one random permutation."""
    size = flat.shape[0] // num
    perm = torch.randperm(flat.shape[0], generator=generator, device=generator.device)
    if perm.device != flat.device:
        perm = perm.to(flat.device)
    return [flat[perm[i * size:(i + 1) * size]] for i in range(num)]


def _sum_losses(out: TensorDictBase) -> torch.Tensor:
    return sum(value for key, value in out.items() if key.startswith("loss_"))


def _scalar_metrics(out: TensorDictBase) -> dict[str, torch.Tensor]:
    return {key: value.detach() for key, value in out.items() if isinstance(value, torch.Tensor) and value.numel() == 1}


def set_train_mode(modules, train: bool) -> None:
    for module in modules:
        if module is not None:
            module.train(train)


# ---------------------------------------------------------------------------------------------- reward model
class RewardModelTrainer:
    """Trains the model of a learned reward (the MI baselines' q(z|s') or q(s'|z)) on a batch: ``epochs`` x
    ``minibatches`` steps of ``loss`` with its own Adam (the reference's auxiliary optimiser).
    ``train(batch)`` returns the last minibatch's scalars (``accuracy`` / ``mse`` renamed ``disc_accuracy``
    / ``model_loss``)."""

    def __init__(self, loss: LossModule, *, lr: float, eps: float, adam: str, epochs: int, minibatches: int,
                 generator: torch.Generator) -> None:
        self.loss, self.epochs, self.minibatches, self.generator = loss, epochs, minibatches, generator
        self.optimizer = make_adam(loss.parameters(), lr=lr, eps=eps, form=adam)
        self.model = getattr(loss, "model", None)

    def train(self, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        flat = batch.select(*[k for k in self.loss.in_keys if k in batch.keys(True, True)]).reshape(-1)
        set_train_mode((self.model,), True)
        for _ in range(self.epochs):
            for mb in _minibatches(flat, self.minibatches, self.generator):
                out = self.loss(mb)
                _sum_losses(out).backward()
                self.optimizer.step()
                self.optimizer.zero_grad(set_to_none=True)
        set_train_mode((self.model,), False)
        return {MODEL_METRIC_NAMES.get(k, k): v for k, v in _scalar_metrics(out).items()}

    def state_targets(self) -> dict[str, Any]:
        return {"model_loss": self.loss, "model_optimizer": self.optimizer}


# ---------------------------------------------------------------------------------------------- advantages
def sample_task_goals(maze, n: int, *, margin: float = 0.175, generator: torch.Generator | None = None) -> torch.Tensor:
    """Task goals of the reference env (docs/reference.md §2.4): a uniform goal cell plus an offset keeping
    ``margin`` inside it (uniform in ``[-0.5 + margin, 0.5 - margin]^2``; the difference from the
    reference's rejection rule only matters for the rare task-goal bootstrap leak)."""
    goal_cells = maze.goal_cells
    device = goal_cells.device
    index = torch.randint(goal_cells.shape[0], (n,), generator=generator, device=device)
    offset = (torch.rand(n, 2, generator=generator, device=device) - 0.5) * (1 - 2 * margin)
    return goal_cells[index] + offset


class AdvantageEstimator:
    """Final-step bootstrap switch, GAE and advantage normalisation of one batch (docs/reference.md §5).

    ``final_bootstrap``: "task_goal" (no bootstrap where the episode ends within ``goal_threshold`` of a
    task goal, the MI baselines' leak), "always", "never" (Sibling Rivalry); ``completion_fn(batch) -> [B]
    bool`` replaces the task-goal test (EDL: within the success radius of the centroid). Normalisation is
    once over the batch (population std + 1e-8), or within each skill's transitions (``per_skill``).
    """

    def __init__(self, critic: nn.Module, *, gamma: float, gae_lambda: float, final_bootstrap: str,
                 normalize: bool = True, per_skill: bool = False, completion_fn=None, maze=None,
                 goal_threshold: float = 0.15, goal_margin: float = 0.175, generator: torch.Generator | None = None,
                 device=None) -> None:
        if final_bootstrap == "task_goal" and completion_fn is None and maze is None:
            raise ValueError("final_bootstrap='task_goal' needs an env with a .maze (goal_cells) or a completion_fn")
        self.critic, self.final_bootstrap, self.normalize, self.per_skill = critic, final_bootstrap, normalize, per_skill
        self.completion_fn, self.maze, self.generator = completion_fn, maze, generator
        self.goal_threshold, self.goal_margin = goal_threshold, goal_margin
        self.gae = GAE(gamma=gamma, lmbda=gae_lambda, value_network=critic, average_gae=False, device=device)

    @torch.no_grad()
    def __call__(self, batch: TensorDictBase) -> None:
        self._mark_final_step(batch)
        set_train_mode((self.critic,), False)  # GAE vmaps the critic: no running-normaliser update there
        self.gae(batch)
        if self.normalize:
            batch.set("advantage", normalize_advantage(batch, self.per_skill))

    def _mark_final_step(self, batch: TensorDictBase) -> None:
        """Mark ``("next", "terminated")`` at the last step where the final bootstrap is switched off."""
        if self.final_bootstrap == "always" and self.completion_fn is None:
            return
        terminated = batch.get(("next", "terminated")).clone()
        if self.final_bootstrap == "never":
            complete = torch.ones(batch.shape[0], dtype=torch.bool, device=terminated.device)
        elif self.completion_fn is not None:
            complete = self.completion_fn(batch).reshape(batch.shape[0]).to(torch.bool)
        else:
            goals = sample_task_goals(self.maze, batch.shape[0], margin=self.goal_margin, generator=self.generator)
            final = batch.get(("next", "observation"))[:, -1]
            complete = (final - goals.to(final.device)).norm(dim=-1) <= self.goal_threshold
        terminated[:, -1, 0] |= complete
        batch.set(("next", "terminated"), terminated)
        batch.set(("next", "done"), batch.get(("next", "done")) | terminated)


def normalize_advantage(batch: TensorDictBase, per_skill: bool) -> torch.Tensor:
    """(A - mean) / (population std + 1e-8) over the whole batch (the reference), or within each skill's
    transitions (``per_skill``: skills whose returns vary little keep gradients of the same scale)."""
    adv = batch.get("advantage")
    if not per_skill:
        return (adv - adv.mean()) / (adv.std(correction=0) + 1e-8)
    if "skill_id" not in batch.keys():
        raise KeyError("per-skill advantage normalisation needs the batch's 'skill_id' (a SkillPrior in the env)")
    ids = batch.get("skill_id").reshape(-1)
    flat = adv.reshape(-1)
    num = int(ids.max()) + 1
    count = torch.bincount(ids, minlength=num).clamp(min=1).to(flat.dtype)
    mean = torch.zeros(num, dtype=flat.dtype, device=flat.device).index_add_(0, ids, flat) / count
    centred = flat - mean[ids]
    var = torch.zeros_like(mean).index_add_(0, ids, centred.square()) / count
    return (centred / (var[ids].sqrt() + 1e-8)).reshape(adv.shape)


# ---------------------------------------------------------------------------------------------- PPO
def make_ppo_loss(actor: nn.Module, critic: nn.Module, config, *, action_dim: int = 2) -> LossModule:
    """``ClipPPOLoss`` with the reference's settings (docs/reference.md §5): clip 0.2, l2 critic x 0.5, the
    entropy bonus per action dim; ``normalize_advantage=False`` (the stage normalises once per batch).
    ``config.max_importance_ratio`` (None in the reference) caps each sample's ratio pi / pi_old in the surrogate
    at that value, TorchRL's own option: a sample whose probability has grown far under a negative advantage
    then pushes with a bounded weight instead of its ratio."""
    return ClipPPOLoss(actor, critic, clip_epsilon=config.clip_epsilon, entropy_coeff=config.entropy_coeff / action_dim,
                       critic_coeff=config.critic_coeff, loss_critic_type="l2", normalize_advantage=False,
                       functional=False, log_explained_variance=False,
                       max_importance_ratio=config.max_importance_ratio)


def _loss_keys(loss_module: LossModule, batch: TensorDictBase) -> list:
    """Entries the loss reads, so minibatches index only those (advantage and value target are precomputed,
    so the ``("next", ...)`` entries a loss would need to estimate them are dropped)."""
    try:
        keys = set(loss_module.in_keys)
    except Exception:  # a custom loss without in_keys: keep everything
        return list(batch.keys(True, True))
    keys = {k for k in keys if not (isinstance(k, tuple) and k[0] == "next")}
    keys.update(["advantage", "value_target", "state_value", "action_log_prob", "action"])
    present = set(batch.keys(True, True))
    return [k for k in keys if k in present]


class PPOUpdater:
    """``epochs`` passes of ``minibatches`` minibatches of a PPO-family ``loss_module`` over a batch that
    holds its ``"advantage"`` and ``"value_target"``, one Adam step per minibatch (policy and value share
    the optimiser, as the reference). ``sampler="index"`` draws one permutation per pass over a contiguous
    batch holding only the loss's keys; ``"replay_buffer"`` uses TorchRL's ``ReplayBuffer`` with
    ``SamplerWithoutReplacement(drop_last=True)``. ``update(batch)`` returns the last minibatch's scalars,
    plus ``grad_norm`` (the largest gradient norm of the update's steps, before any clipping) and
    ``ppo_steps`` (how many Adam steps it took).

    Two guards against a single destructive update, both off by default (the reference has neither):
    ``max_grad_norm`` rescales each step's gradient to at most that norm; ``target_kl`` ends the update
    early, before the step, once a minibatch's approximate KL to the collecting policy exceeds
    ``1.5 * target_kl`` (the loss must report ``"kl_approx"``, as ``ClipPPOLoss`` does).

    ``compile=True`` runs the loss's forward (and, through AOTAutograd, its backward) through
    ``torch.compile`` (:class:`CompiledLoss`); the optimiser step and the guards stay eager.
    """

    def __init__(self, loss_module: LossModule, actor: nn.Module, critic: nn.Module, *, lr: float, eps: float,
                 adam: str, epochs: int, minibatches: int, generator: torch.Generator, sampler: str = "index",
                 device=None, max_grad_norm: float | None = None, target_kl: float | None = None,
                 compile: bool = False) -> None:
        for name, value in (("max_grad_norm", max_grad_norm), ("target_kl", target_kl)):
            if value is not None and not value > 0:
                raise ValueError(f"{name} must be None or > 0, got {value}")
        self.loss_module, self.actor, self.critic = loss_module, actor, critic
        self.epochs, self.minibatches, self.generator, self.sampler, self.device = epochs, minibatches, generator, sampler, device
        self.max_grad_norm, self.target_kl = max_grad_norm, target_kl
        self._params = [p for p in loss_module.parameters() if p.requires_grad]
        self._forward = CompiledLoss(loss_module) if compile else loss_module
        self.optimizer = make_adam(loss_module.parameters(), lr=lr, eps=eps, form=adam)
        self._keys = None
        self._replay: dict[tuple[int, int], ReplayBuffer] = {}

    def update(self, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        if self._keys is None:
            self._keys = _loss_keys(self.loss_module, batch)
        flat = batch.select(*self._keys).reshape(-1)
        set_train_mode((self.actor, self.critic), True)
        size = flat.shape[0] // self.minibatches
        replay = self._replay_buffer(flat, size) if self.sampler == "replay_buffer" else None
        largest, steps, out = torch.zeros((), device=flat.device), 0, None
        for _ in range(self.epochs):
            if replay is not None:
                minibatches = (replay.sample() for _ in range(self.minibatches))
            else:
                minibatches = _minibatches(flat, self.minibatches, self.generator)
            for mb in minibatches:
                out = self._forward(mb)
                if self._past_target_kl(out):
                    self.optimizer.zero_grad(set_to_none=True)
                    return self._metrics(out, largest, steps)
                _sum_losses(out).backward()
                largest = torch.maximum(largest, self._clip_gradients())
                self.optimizer.step()
                self.optimizer.zero_grad(set_to_none=True)
                steps += 1
        return self._metrics(out, largest, steps)

    def _past_target_kl(self, out: TensorDictBase) -> bool:
        if self.target_kl is None:
            return False
        if "kl_approx" not in out.keys():
            raise KeyError("target_kl needs a loss that reports 'kl_approx' (ClipPPOLoss does)")
        return bool(out.get("kl_approx") > 1.5 * self.target_kl)

    def _clip_gradients(self) -> torch.Tensor:
        """The step's total gradient norm; rescales the gradients to ``max_grad_norm`` when that is set."""
        limit = self.max_grad_norm if self.max_grad_norm is not None else float("inf")
        return torch.nn.utils.clip_grad_norm_(self._params, limit).detach()

    @staticmethod
    def _metrics(out: TensorDictBase, largest: torch.Tensor, steps: int) -> dict[str, torch.Tensor]:
        metrics = _scalar_metrics(out)
        metrics.update(grad_norm=largest, ppo_steps=torch.tensor(float(steps)))
        return metrics

    def _replay_buffer(self, flat: TensorDictBase, size: int) -> ReplayBuffer:
        """A ReplayBuffer holding exactly this batch (rebuilt when the batch or minibatch size changes)."""
        key = (flat.shape[0], size)
        if key not in self._replay:
            self._replay.clear()
            self._replay[key] = ReplayBuffer(storage=LazyTensorStorage(flat.shape[0], device=self.device),
                                             sampler=SamplerWithoutReplacement(drop_last=True), batch_size=size)
        replay = self._replay[key]
        replay.empty()
        replay.extend(flat)
        return replay

    def state_targets(self) -> dict[str, Any]:
        return {"loss_module": self.loss_module, "optimizer": self.optimizer}


#: A compiled loss sees its minibatches padded up to a multiple of this many rows. Sibling Rivalry's batches
#: vary in size from update to update; padded, they compile a handful of static graphs (each once) instead of
#: one dynamic-shape graph, which on CPU runs slower than eager.
PAD_ROWS = 64


class CompiledLoss:
    """``loss_module`` through ``torch.compile``, called as the module is.

    A loss that averages its samples (TorchRL's ``reduction="mean"``, as ``ClipPPOLoss``) is compiled in its
    per-sample form (a shallow copy with ``reduction="none"``, the same parameters) on minibatches padded to a
    multiple of :data:`PAD_ROWS` rows by repeating rows; its ``loss_*`` terms are then the mean over the real
    rows only, the same values as eager. Its diagnostics (``kl_approx``, ``clip_fraction``, ...) count the
    repeated rows twice. Other losses are compiled as they are.

    Each new minibatch size compiles once (its time is printed, one line on stderr; Inductor caches the
    result on disk, so a second run starts faster). Where the first compile fails (no C++ compiler, an op
    Inductor cannot lower), one line says so and every call runs eager; a later failure is raised.
    """

    def __init__(self, loss_module: LossModule, pad_rows: int | None = PAD_ROWS) -> None:
        self.loss_module = loss_module
        self.pad_rows = pad_rows if pad_rows and getattr(loss_module, "reduction", None) == "mean" else None
        target = loss_module
        if self.pad_rows:
            target = copy.copy(loss_module)  # shares the submodules and parameters
            target.reduction = "none"
        self._compiled = torch.compile(target, dynamic=False)
        self._sizes: set[int] = set()
        self.eager = False

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        if self.eager:
            return self.loss_module(batch)
        if self.pad_rows is None:
            return self._run(batch)
        rows = batch.shape[0]
        padded = -(-rows // self.pad_rows) * self.pad_rows
        positions = torch.arange(padded, device=batch.device)
        out = self._run(batch[positions % rows] if padded != rows else batch)
        if self.eager:  # the first compile failed: the eager loss of the real rows, not of the padded ones
            return self.loss_module(batch)
        weight = (positions < rows).to(torch.get_default_dtype()) / rows
        for key, value in list(out.items()):
            if key.startswith("loss_"):
                out.set(key, (value * weight.reshape(-1, *([1] * (value.ndim - 1))).to(value.dtype)).sum())
        return out

    def _run(self, batch: TensorDictBase) -> TensorDictBase:
        size = batch.shape[0]
        if size in self._sizes:
            return self._compiled(batch)
        first = not self._sizes
        self._sizes.add(size)
        start = time.perf_counter()
        try:
            out = self._compiled(batch)
        except Exception as err:  # noqa: BLE001 - a failure to compile at all falls back to eager, said once
            if not first:
                raise
            self.eager = True
            print(f"learn: torch.compile failed ({type(err).__name__}: {str(err).splitlines()[0][:120]}); PPO "
                  "runs eager", file=sys.stderr)
            return self.loss_module(batch)
        print(f"learn: PPO loss compiled for {size}-row minibatches in {time.perf_counter() - start:.1f} s",
              file=sys.stderr)
        return out


# ---------------------------------------------------------------------------------------------- recording
@dataclasses.dataclass
class RunState:
    """Counters a run carries across epochs and resumes."""

    epoch: int = 0
    env_steps: int = 0
    simulated_steps: int = 0
    wall_offset: float = 0.0
    first_collection: bool = True


class EpochRecorder:
    """Per-epoch bookkeeping of a run: the history, scalar logging (``train/``, ``eval/``, ``time/`` with
    env steps as the step), ``metrics.json`` (``per_epoch`` lists and ``final``) and the checkpoint
    ``run_dir/checkpoint.pt`` holding every entry of ``targets`` (one list: modules, optimizers,
    generators, sources, env transforms) plus the counters, restored by :meth:`resume`."""

    def __init__(self, run, targets: Mapping[str, Any], *, logger=None, checkpoint_every: int = 1,
                 resume: bool = True) -> None:
        from edl_torchrl.utils import CHECKPOINT_FILE

        self.run, self.targets, self.logger = run, dict(targets), logger
        self.checkpoint_every, self.resume_enabled = checkpoint_every, resume
        self.path = run / CHECKPOINT_FILE if run is not None else None
        self.history: list[dict[str, Any]] = []
        self.timings: dict[str, float] = {}
        self.stored: dict[str, Any] = {}

    def resume(self) -> RunState:
        """Restore the last checkpoint (targets and torch's global RNG) when there is one; what else it holds
        (the ``extra`` of :meth:`record`) is in :attr:`stored`."""
        from edl_torchrl.utils import load_checkpoint

        if self.path is None or not self.resume_enabled or not self.path.exists():
            return RunState()
        state = load_checkpoint(self.path, restore_global_rng=True, **self.targets)
        missing = [key for key in ("epoch", "env_steps", "simulated_steps", "history", "wall_time") if key not in state]
        if missing:
            from edl_torchrl.utils import CorruptFileError

            raise CorruptFileError(f"{self.path} has no {', '.join(missing)} (an older edl_torchrl wrote it): finish the "
                                   "run with that version, or start it again with --force-new")
        self.stored = dict(state)
        self.history = list(state["history"])
        return RunState(epoch=state["epoch"], env_steps=state["env_steps"], simulated_steps=state["simulated_steps"],
                        wall_offset=state["wall_time"], first_collection=False)

    def record(self, metrics: dict[str, Any], eval_metrics: Mapping[str, Any], timings: Mapping[str, float],
               state: RunState, last_epoch: bool, wall_time: float, extra: Mapping[str, Any] | None = None) -> None:
        """Append the epoch's metrics; log them, rewrite ``metrics.json`` and checkpoint (if a run dir), with
        ``extra`` (plain values a stage needs to resume, e.g. a replay buffer's size) in the checkpoint."""
        from edl_torchrl.utils import log_scalars, save_checkpoint

        self.history.append(metrics)
        if self.run is None:
            return
        train = {k: v for k, v in metrics.items() if k not in eval_metrics and not k.startswith("time_")}
        log_scalars(self.logger, train, step=state.env_steps, prefix="train/")
        log_scalars(self.logger, eval_metrics, step=state.env_steps, prefix="eval/")
        log_scalars(self.logger, timings, step=state.env_steps, prefix="time/")
        per_epoch = {k: [row.get(k) for row in self.history] for k in sorted({k for r in self.history for k in r})}
        self.run.update_metrics({"per_epoch": per_epoch, "final": metrics})
        if self.checkpoint_every and (state.epoch % self.checkpoint_every == 0 or last_epoch):
            save_checkpoint(self.path, epoch=state.epoch, env_steps=state.env_steps,
                            simulated_steps=state.simulated_steps, history=self.history, wall_time=wall_time,
                            **dict(extra or {}), **self.targets)


def epoch_means(sums: Mapping[str, Any], updates: int) -> dict[str, float]:
    return {key: float(value) / updates for key, value in sums.items()}


def accumulate(sums: dict[str, Any], values: Mapping[str, Any]) -> None:
    for key, value in values.items():
        sums[key] = sums.get(key, 0.0) + value


# ---------------------------------------------------------------------------------------------- bundle
def _base_env(env: EnvBase) -> EnvBase:
    return env.base_env if isinstance(env, TransformedEnv) else env


def _action_dim(actor: nn.Module) -> int:
    """Width of the actor's ``"action"`` (from its spec; 2 when it has none)."""
    spec = getattr(actor, "spec", None)
    if spec is not None and "action" in getattr(spec, "keys", lambda: [])():
        spec = spec["action"]
    shape = getattr(spec, "shape", None)
    return int(shape[-1]) if shape is not None and len(shape) else 2


@dataclasses.dataclass
class LearnComponents:
    """The parts one Learn-stage cycle runs, in order: ``source`` (a batch, and batch A for the reward
    model under the two-batch schedule), ``model_trainer`` (None: frozen reward), ``relabel`` (the
    intrinsic reward with the current model; None when the source brings rewards), ``advantage``,
    ``updater``; then ``evaluator(actor, epoch) -> metrics`` after each epoch (None: no evaluation)."""

    source: BatchSource
    advantage: AdvantageEstimator
    updater: PPOUpdater
    relabel: IntrinsicReward | None = None
    model_trainer: RewardModelTrainer | None = None
    evaluator: Callable[[nn.Module, int], dict] | None = None
    generator: torch.Generator | None = None

    @classmethod
    def build(cls, env: EnvBase, actor: nn.Module, critic: nn.Module, config, *, reward: nn.Module | None = None,
              model_loss: LossModule | str | None = "auto", loss_module=None, source: BatchSource | None = None,
              evaluator=None, completion_fn=None, device=None) -> "LearnComponents":
        """The reference's parts for ``config`` (a :class:`~edl_torchrl.stages.LearnConfig`); see :func:`learn`
        for the arguments."""
        from edl_torchrl.eval.evaluators import SkillEvaluator

        device = torch.device(device) if device is not None else env.device
        generator = torch.Generator(device=device).manual_seed(config.seed)
        source = source if source is not None else _collector_source(env, config, device)
        if not isinstance(source, BatchSource):
            raise TypeError("source must provide collect(policy) and rewards_included (the BatchSource protocol)")
        if reward is None and not source.rewards_included:
            raise ValueError("pass a reward module, or a source whose batches include rewards (rewards_included=True)")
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
        trainer = None if model_loss is None else RewardModelTrainer(
            model_loss, lr=config.model_lr, eps=config.model_adam_eps, adam=config.adam, epochs=config.model_epochs,
            minibatches=config.model_minibatches, generator=generator)
        updater = PPOUpdater(loss_module, actor, critic, lr=config.lr, eps=config.adam_eps, adam=config.adam,
                             epochs=config.ppo_epochs, minibatches=config.num_minibatches, generator=generator,
                             sampler=config.minibatch_sampler, device=device, max_grad_norm=config.max_grad_norm,
                             target_kl=config.target_kl, compile=config.compile)
        advantage = AdvantageEstimator(
            critic, gamma=config.gamma, gae_lambda=config.gae_lambda, final_bootstrap=config.final_bootstrap,
            normalize=config.normalize_advantage, per_skill=config.normalize_advantage_per_skill,
            completion_fn=completion_fn, maze=getattr(_base_env(env), "maze", None),
            goal_threshold=config.goal_threshold, goal_margin=config.goal_margin, generator=generator, device=device)
        if evaluator is None and config.eval_every:
            evaluator = SkillEvaluator(env, reward, rollouts_per_skill=config.eval_rollouts_per_skill,
                                       start_state=config.eval_start_state, max_steps=config.max_steps, seed=config.seed)
        relabel = IntrinsicReward(reward) if reward is not None and not source.rewards_included else None
        return cls(source=source, advantage=advantage, updater=updater, relabel=relabel, model_trainer=trainer,
                   evaluator=evaluator, generator=generator)

    def checkpoint_targets(self, actor: nn.Module, critic: nn.Module, env: EnvBase | None) -> dict[str, Any]:
        """Everything a resumed run must restore, by name (the recorder's one list)."""
        targets: dict[str, Any] = dict(actor=actor, critic=critic, **self.updater.state_targets())
        if self.generator is not None:
            targets["generator"] = self.generator
        if self.model_trainer is not None:
            targets.update(self.model_trainer.state_targets())
        if hasattr(self.source, "state_dict") and hasattr(self.source, "load_state_dict"):
            targets["source"] = self.source
        if isinstance(env, TransformedEnv):
            targets["env_transform"] = env.transform
        return targets


def _collector_source(env: EnvBase, config, device) -> CollectorSource:
    if tuple(env.batch_size) not in ((config.num_envs,), (2 * config.num_envs,)):
        raise ValueError(f"env.batch_size {tuple(env.batch_size)} must be [num_envs={config.num_envs}] or, for the "
                         f"two-batch schedule in one collection, [2 * num_envs] (see LearnConfig.env_rows)")
    base = _base_env(env)
    if getattr(base, "max_steps", config.max_steps) != config.max_steps:
        raise ValueError(f"env episodes last {base.max_steps} steps but config.max_steps={config.max_steps}")
    env.set_seed(config.seed)
    return CollectorSource(env, env.batch_size.numel() * config.max_steps, device=device)


def collect(parts: LearnComponents, actor: nn.Module, modules, config, state: RunState):
    """One cycle's batches: ``(batch A or None, PPO batch)``. The reference collects batch A, trains the
    reward model on it and collects B; one collection of 2N episodes gives both (same policy, and B is
    relabelled after the model update below), so that is the same schedule at half the collection cost."""
    def one() -> TensorDictBase:
        set_train_mode(modules, state.first_collection)  # reference: fresh modules collect in train mode
        state.first_collection = False
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            batch = parts.source.collect(actor)
        state.simulated_steps += int(getattr(parts.source, "frames_per_batch", batch.numel()))
        return batch

    batch = one()
    if parts.model_trainer is None:
        return None, batch
    if not config.two_batch:
        return batch, batch
    if batch.shape[0] == 2 * config.num_envs:
        return batch[: config.num_envs], batch[config.num_envs:]
    return batch, one()


def steps_per_update(parts: LearnComponents, config) -> int:
    """Simulated env steps of one cycle (batch A and Sibling Rivalry's excluded siblings included)."""
    per_update = int(getattr(parts.source, "frames_per_batch", config.frames_per_batch))
    if parts.model_trainer is not None and config.two_batch and per_update == config.frames_per_batch:
        per_update *= 2  # batch A comes from a second collection
    return per_update
