"""Discover stage: fit EDL's VQ-VAE on states from any explore source (docs/reference.md §4.4, §7, §8.3).

``discover(states, config)`` fits a :class:`~edl_torchrl.modules.VQVAE` with :class:`~edl_torchrl.objectives.VQVAELoss`
and returns a :class:`DiscoverArtifact`: the trained model, its loss curve, code usage and dead codes.
The artifact gives the Learn stage what it needs: the skill centroids (goals), the codebook (what the
policy sees) and the prior over skills (the codes in use).

``states`` may come from any explorer:

* a ``Tensor [N, state_dim]``;
* a ``TensorDict`` holding ``("next", "observation")`` (a collected batch or an SMM replay-buffer dump;
  the reference trains on the buffer's *next* states) or ``"observation"`` (the oracle explorer);
* a TorchRL ``ReplayBuffer`` (its stored transitions, read as above);
* a path to a TensorDict memmap (``edl_torchrl.stages.exploration.save_states``) or a ``.pt`` tensor file.

With ``run_dir`` the stage is resumable: a checkpoint is written every ``checkpoint_every`` iterations and
the finished artifact is ``run_dir/vqvae.pt``; calling ``discover`` again with the same ``run_dir``
returns the finished artifact, or continues from the last checkpoint with an identical result.
"""
from __future__ import annotations

import dataclasses
import json
import os
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import Tensor

from edl_torchrl.modules.vqvae import VQVAE
from edl_torchrl.objectives.vqvae import VQVAELoss
from edl_torchrl.optim import make_adam
from edl_torchrl.stages.layouts import DiscoveryMethod
from edl_torchrl.utils.checkpoint import CHECKPOINT_FILE, read_torch_file
from edl_torchrl.utils.run import write_json_atomic

__all__ = ["DiscoverConfig", "DiscoverArtifact", "FixedCentroids", "MovedGoals", "GoalTableLayout", "VQVAE_METHOD", "as_states", "discover",
           "layout_skill_prior", "usage_skill_probs"]

ARTIFACT_NAME = "vqvae.pt"
LOSS_CURVE_NAME = "loss.json"


@dataclass
class DiscoverConfig:
    """VQ-VAE fit settings; defaults are the reference's ``vqvae_oracle.json`` (paper Table 5)."""

    codebook_size: int = 10
    """K, number of codes = EDL skills (config ``vae_args.codebook_size``)."""
    code_size: int = 16
    """D, codebook vector size (``vae_args.code_size``; Table 5)."""
    hidden_sizes: tuple[int, ...] = (128, 128)
    """Encoder / decoder hidden widths (``hidden_size`` 128, ``num_layers`` 3 = 2 hidden layers)."""
    normalize_inputs: bool = True
    """Standardise states with a dataset normaliser fitted once (``vae_args.normalize_inputs``)."""
    beta: float = 1.5
    """Commitment weight (reference config 1.5; the paper's grid is 0.25-1.25, docs/reference.md §11.11)."""
    num_iterations: int = 50_000
    """Adam steps (``train_vqvae.py --dur 50000``)."""
    batch_size: int = 256
    """States per step, drawn uniformly *with replacement* (as ``train_vqvae.py``)."""
    lr: float = 2e-4
    """Adam learning rate (Table 5)."""
    adam_eps: float = 1e-8
    """Adam eps: torch's default, as the VQ-VAE script (the RL code uses 1e-3)."""
    restart_dead_codes: bool = False
    """Move unused codes onto random encodings every ``restart_every`` steps. Off: the reference never does."""
    restart_every: int = 1000
    """Steps between dead-code checks when ``restart_dead_codes``."""
    checkpoint_every: int = 10_000
    """Steps between resume checkpoints (only with a ``run_dir``)."""
    compile: bool = False
    """``torch.compile`` the loss (forward + backward). Faster per step, with a compile cost up front."""


@dataclass
class DiscoverArtifact:
    """A fitted VQ-VAE and what the fit recorded.

    Attributes:
        vqvae: the model (eval mode; freeze it before using it as a reward model).
        loss_curve: total loss per iteration.
        code_usage: number of training states assigned to each code [K].
        config: the :class:`DiscoverConfig` used.
        wall_time_s: seconds spent fitting (summed over resumed sessions).
        seed: the seed of the fit.
    """

    vqvae: VQVAE
    loss_curve: list[float]
    code_usage: list[int]
    config: DiscoverConfig
    wall_time_s: float = 0.0
    seed: int | None = None
    extras: dict[str, Any] = field(default_factory=dict)

    # -------------------------------------------------------------- derived views
    @property
    def num_codes(self) -> int:
        return self.vqvae.codebook_size

    @property
    def dead_codes(self) -> list[int]:
        """Codes no training state is assigned to."""
        return [k for k, n in enumerate(self.code_usage) if n == 0]

    @property
    def used_codes(self) -> list[int]:
        return [k for k, n in enumerate(self.code_usage) if n > 0]

    @property
    def final_loss(self) -> float:
        """Mean loss over the last 1% of iterations (at least 1)."""
        tail = self.loss_curve[-max(1, len(self.loss_curve) // 100):]
        return float(sum(tail) / len(tail)) if tail else float("nan")

    def centroids(self) -> Tensor:
        """Skill goals c_k = decode(e_k) [K, state_dim]."""
        return self.vqvae.centroids()

    def codebook(self) -> Tensor:
        """Codebook vectors e_k [K, D] (detached copy): the skill vectors the policy is conditioned on."""
        return self.vqvae.codebook.detach().clone()

    @torch.no_grad()
    def encode_goals(self, goals: Tensor) -> Tensor:
        """The encoder's z_e at goal states ``[K, state_dim]``: ``[K, D]`` skill vectors with this VQ-VAE's
        geometry for goals it did not fit (another implementation's centroids, with :class:`FixedCentroids`):
        a trained code sits where the encoder maps its cell's states, so nearby goals get nearby vectors."""
        device = self.vqvae.codebook.device
        return self.vqvae.eval().encode(torch.as_tensor(goals, dtype=torch.float32, device=device)).cpu()

    @property
    def code_size(self) -> int:
        return self.vqvae.code_size

    @property
    def reward_model(self) -> VQVAE:
        """What the EDL rewards read: the VQ-VAE (its centroids; its encoder for the posterior reward)."""
        return self.vqvae

    def skill_probs(self, only_used: bool = True) -> Tensor:
        return usage_skill_probs(self.code_usage, only_used).to(self.vqvae.codebook.device)

    def skill_prior(self, seed: int | None = None, only_used: bool = True, device: torch.device | str | None = None):
        """``SkillPrior(K, embedding=codebook, probs=codes in use)``: EDL's skill transform for Learn."""
        return layout_skill_prior(self, seed, only_used, device if device is not None else self.vqvae.codebook.device)

    def summary(self) -> dict[str, Any]:
        """JSON-friendly summary (final loss, usage, dead codes, centroids, time)."""
        return {
            "final_loss": self.final_loss,
            "num_iterations": len(self.loss_curve),
            "code_usage": list(self.code_usage),
            "dead_codes": self.dead_codes,
            "centroids": self.centroids().cpu().tolist(),
            "wall_time_s": self.wall_time_s,
            "seed": self.seed,
        }

    # -------------------------------------------------------------- persistence
    def save(self, path: str | os.PathLike) -> Path:
        """One ``torch.save`` file (atomic): model config + state_dict, curve, usage, fit config."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        payload = {
            "format": "edl_torchrl.discover/1",
            "model_config": self.vqvae.config(),
            "state_dict": {k: v.detach().cpu() for k, v in self.vqvae.state_dict().items()},
            "loss_curve": torch.tensor(self.loss_curve, dtype=torch.float32),
            "code_usage": list(self.code_usage),
            "config": dataclasses.asdict(self.config),
            "wall_time_s": float(self.wall_time_s),
            "seed": self.seed,
            "extras": dict(self.extras),
        }
        tmp = path.with_name(f".{path.name}.tmp")
        torch.save(payload, tmp)
        os.replace(tmp, path)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, device: torch.device | str = "cpu") -> "DiscoverArtifact":
        path = Path(path)
        if path.is_dir():
            path = path / ARTIFACT_NAME
        payload = read_torch_file(path, what="a discover artifact (vqvae.pt)", map_location="cpu",
                                  recover=f"delete {path.parent} to refit the VQ-VAE")
        if not isinstance(payload, dict) or payload.get("format") != "edl_torchrl.discover/1":
            raise ValueError(f"{path} is not a discover artifact (written by DiscoverArtifact.save); delete it to refit")
        vqvae = VQVAE(**payload["model_config"], device=device)
        vqvae.load_state_dict(payload["state_dict"])
        vqvae.eval().requires_grad_(False)
        config = payload["config"]
        config["hidden_sizes"] = tuple(config["hidden_sizes"])
        return cls(
            vqvae=vqvae,
            loss_curve=payload["loss_curve"].tolist(),
            code_usage=list(payload["code_usage"]),
            config=DiscoverConfig(**config),
            wall_time_s=payload["wall_time_s"],
            seed=payload["seed"],
            extras=payload.get("extras", {}),
        )


def usage_skill_probs(code_usage: list[int], only_used: bool) -> Tensor:
    """Prior p(z) over codes: uniform over the codes in use (``only_used``) or over all K codes."""
    mask = torch.ones(len(code_usage))
    if only_used and any(code_usage):
        mask = torch.tensor([float(n > 0) for n in code_usage])
    return mask / mask.sum()


def layout_skill_prior(layout, seed: int | None, only_used: bool, device):
    """``SkillPrior(K, embedding=skill vectors, probs=skill_probs)`` of any skill layout."""
    from edl_torchrl.transforms import SkillPrior

    return SkillPrior(layout.num_codes, probs=layout.skill_probs(only_used).cpu(), embedding=layout.codebook().cpu(),
                      seed=seed, device=device if device is not None else "cpu")


#: Per-entry standard deviation of the random skill vectors of :class:`FixedCentroids`: about the spread
#: of the codebooks the Discover stage learns on the paper's mazes (entries of std ~0.7).
RANDOM_CODE_STD = 0.7


class GoalTableLayout:
    """The :class:`~edl_torchrl.stages.layouts.SkillLayout` views of a layout that is a goal table ``goals [K, 2]``
    and skill vectors ``skill_vectors [K, D]`` with no model behind them; subclasses give ``code_usage``."""

    goals: Tensor
    skill_vectors: Tensor
    code_usage: list[int]

    @property
    def num_codes(self) -> int:
        return self.goals.shape[0]

    @property
    def code_size(self) -> int:
        return self.skill_vectors.shape[1]

    @property
    def used_codes(self) -> list[int]:
        return [k for k, n in enumerate(self.code_usage) if n > 0]

    @property
    def dead_codes(self) -> list[int]:
        return [k for k, n in enumerate(self.code_usage) if n == 0]

    @property
    def reward_model(self) -> Tensor:
        """What the EDL goal rewards read: the goal table."""
        return self.goals

    def centroids(self) -> Tensor:
        return self.goals.clone()

    def codebook(self) -> Tensor:
        return self.skill_vectors.clone()

    def skill_probs(self, only_used: bool = True) -> Tensor:
        return usage_skill_probs(self.code_usage, only_used)

    def skill_prior(self, seed: int | None = None, only_used: bool = True, device: torch.device | str | None = None):
        """``SkillPrior(K, embedding=skill vectors)`` over the skills (in use)."""
        return layout_skill_prior(self, seed, only_used, device)


@dataclass
class FixedCentroids(GoalTableLayout):
    """A skill layout given instead of fitted: goals c_k (and optionally the skill vectors e_k).

    Stands in for a :class:`DiscoverArtifact` in the Learn stage (same ``centroids()``, ``codebook()``,
    ``skill_prior()``, ``used_codes``, ``summary()``), so a study can hold the layout fixed across seeds,
    e.g. on the centroids of another implementation's VQ-VAE. Without a codebook each skill's vector is
    a fixed random code (``codebook_seed``, entries N(0, RANDOM_CODE_STD^2)); no VQ-VAE exists, so the
    posterior reward is not available. Build it with :meth:`from_json`.
    """

    goals: Tensor
    skill_vectors: Tensor
    source: str = "user"
    codebook_seed: int | None = None

    RUN_FILE = "centroids.json"  # a run's own copy of its fixed layout (not a field: no annotation)

    def __post_init__(self) -> None:
        if self.goals.ndim != 2 or self.goals.shape[0] < 2:
            raise ValueError(f"centroids must be [K >= 2, state_dim], got {tuple(self.goals.shape)}")
        if self.skill_vectors.ndim != 2 or self.skill_vectors.shape[0] != self.goals.shape[0]:
            raise ValueError(f"the codebook must have one row per centroid ({self.goals.shape[0]}), got "
                             f"{tuple(self.skill_vectors.shape)}")

    @classmethod
    def from_json(cls, path: str | os.PathLike, *, code_size: int = 16, codebook_seed: int = 0,
                  maze=None) -> "FixedCentroids":
        """Read ``{"centroids": [[x, y], ...], "codebook": [[...], ...]}`` (codebook optional) and check
        it: at least 2 finite goals, each inside the maze's free cells when ``maze`` is given."""
        import json

        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise FileNotFoundError(f"no centroids file at {path}") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise ValueError(f"{path} is not valid JSON ({err}); expected {{\"centroids\": [[x, y], ...]}}") from None
        if not isinstance(data, dict) or "centroids" not in data:
            raise ValueError(f"{path} must hold a JSON object with a \"centroids\" list of [x, y] pairs")
        goals = _as_table(data["centroids"], path, "centroids", width=2)
        if maze is not None:
            outside = (maze.cell_index(goals) < 0).nonzero().flatten().tolist()
            if outside:
                raise ValueError(f"{path}: centroids {outside} lie outside the free cells of maze {maze.name!r}")
        if data.get("codebook") is not None:  # a run's own copy (save_json) also keeps the seed of its random codes
            vectors, seed = _as_table(data["codebook"], path, "codebook", min_rows=1), data.get("codebook_seed")
            if vectors.shape[0] != goals.shape[0]:
                raise ValueError(f"{path}: the codebook must have one row per centroid ({goals.shape[0]}), "
                                 f"got {vectors.shape[0]}")
        else:
            generator = torch.Generator().manual_seed(int(codebook_seed))
            vectors = torch.randn(goals.shape[0], int(code_size), generator=generator) * RANDOM_CODE_STD
            seed = int(codebook_seed)
        return cls(goals=goals, skill_vectors=vectors, source=str(data.get("source", path)), codebook_seed=seed)

    def save_json(self, path: str | os.PathLike) -> Path:
        """Write the layout, codebook included, in :meth:`from_json`'s format: a run keeps its own copy, so its
        skills load the same vectors wherever it is read from and whatever happens to the original file."""
        return write_json_atomic(path, {"centroids": self.goals.tolist(), "codebook": self.skill_vectors.tolist(),
                                        "source": self.source, "codebook_seed": self.codebook_seed})

    @property
    def code_usage(self) -> list[int]:
        return [1] * self.num_codes  # every given goal is a skill in use

    def summary(self) -> dict[str, Any]:
        return {"source": self.source, "centroids": self.goals.tolist(), "code_size": self.code_size,
                "codebook": "from the file" if self.codebook_seed is None else
                f"random N(0, {RANDOM_CODE_STD}^2) entries, seed {self.codebook_seed}",
                "codebook_seed": self.codebook_seed, "dead_codes": []}


@dataclass
class MovedGoals:
    """A skill layout with some goals moved (onto explored states); every other view is the wrapped layout's.

    The whole-maze variant uses it when a VQ-VAE decodes a centroid inside a wall: no state reaches such a goal,
    so its skill is trained and evaluated towards the nearest explored state instead
    (:meth:`~edl_torchrl.distances.ExploredGraphDistance.goals_on_explored`), and ``summary()`` records each move.
    """

    layout: Any
    goals: Tensor
    moves: list[dict]

    def __post_init__(self) -> None:
        if tuple(self.goals.shape) != tuple(self.layout.centroids().shape):
            raise ValueError(f"moved goals {tuple(self.goals.shape)} do not match the layout's "
                             f"{tuple(self.layout.centroids().shape)}")

    def __getattr__(self, name: str) -> Any:
        if name in ("layout", "goals", "moves"):  # not set yet (copy, unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.layout, name)

    def centroids(self) -> Tensor:
        return self.goals.clone()

    @property
    def reward_model(self) -> Tensor:
        """What the EDL goal rewards read: the moved goal table."""
        return self.goals

    def summary(self) -> dict[str, Any]:
        return {**self.layout.summary(), "centroids": self.goals.cpu().tolist(), "moved_goals": self.moves}


def _as_table(rows: Any, path: Path, what: str, width: int | None = None, min_rows: int = 2) -> Tensor:
    try:
        table = torch.tensor(rows, dtype=torch.float32)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: \"{what}\" must be a list of equal-length number lists") from None
    if table.ndim != 2 or (width is not None and table.shape[1] != width) or table.shape[0] < min_rows:
        shape = f"[K >= {min_rows}, {width if width else 'D'}]"
        raise ValueError(f"{path}: \"{what}\" must have shape {shape}, got {tuple(table.shape)}")
    if not torch.isfinite(table).all():
        raise ValueError(f"{path}: \"{what}\" holds NaN or inf")
    return table


def as_states(source: Any, state_dim: int | None = None) -> Tensor:
    """Turn any explore output into a float Tensor [N, state_dim] (see the module docstring)."""
    from torchrl.data import ReplayBuffer

    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        if not path.exists():
            raise FileNotFoundError(f"no states at {path}")
        if path.is_dir():
            from tensordict import TensorDict

            source = TensorDict.load_memmap(path)
        else:
            source = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(source, ReplayBuffer):
        if len(source) == 0:
            raise ValueError("the replay buffer is empty")
        source = source.storage[: len(source)]
    if isinstance(source, TensorDictBase):
        keys = source.keys(include_nested=True)
        if ("next", "observation") in keys:
            source = source.get(("next", "observation"))
        elif "observation" in keys:
            source = source.get("observation")
        else:
            raise ValueError(
                "a TensorDict of states must hold ('next', 'observation') or 'observation'; "
                f"got keys {sorted(map(str, keys))}"
            )
    if not isinstance(source, Tensor):
        raise TypeError(
            "states must be a Tensor [N, D], a TensorDict with 'observation' / ('next', 'observation'), a "
            f"torchrl ReplayBuffer, or a path to a saved TensorDict memmap; got {type(source).__name__}"
        )
    states = source.detach().reshape(-1, source.shape[-1]).float()
    if state_dim is not None and states.shape[-1] != state_dim:
        raise ValueError(f"expected states with {state_dim} dims, got {states.shape[-1]}")
    if states.shape[0] < 2:
        raise ValueError(f"need at least 2 states to fit a VQ-VAE, got {states.shape[0]}")
    if not torch.isfinite(states).all():
        raise ValueError("states contain NaN or inf")
    return states


def _save_figures(artifact: DiscoverArtifact, states: Tensor, maze, run_dir: Path, seed: int) -> None:
    from edl_torchrl.eval.plots import plot_centroids, plot_partition, save_figure

    vqvae = artifact.vqvae
    centroids = artifact.centroids().cpu()
    save_figure(plot_centroids(maze, centroids, dead_codes=artifact.dead_codes), run_dir / "centroids.png")
    generator = torch.Generator().manual_seed(seed)
    save_figure(
        plot_partition(
            maze,
            lambda s: vqvae.assign(s.to(vqvae.codebook.device)).cpu(),
            vqvae.codebook_size,
            generator=generator,
            centroids=centroids,
        ),
        run_dir / "partition.png",
    )


def discover(
    states: Any,
    config: DiscoverConfig | None = None,
    run_dir: str | os.PathLike | None = None,
    device: torch.device | str = "cpu",
    seed: int = 0,
    maze=None,
    progress: bool = True,
) -> DiscoverArtifact:
    """Fit a VQ-VAE on ``states`` (any explore output, see :func:`as_states`).

    Args:
        states: the training states.
        config: fit settings (default: the reference's).
        run_dir: folder for ``vqvae.pt``, ``loss.json``, ``summary.json``, figures and the resume checkpoint.
            A finished artifact there is returned as is when it was fitted with the same config and seed;
            one of another config or seed is refused (a ``ValueError`` naming the differences).
        device: where to train.
        seed: seeds the initialisation and the minibatch sampler (a private ``torch.Generator``).
        maze: when given with ``run_dir``, figures of the centroids and of the code partition are saved.
        progress: show a progress bar.
    """
    config = config or DiscoverConfig()
    if config.num_iterations < 1 or config.batch_size < 1:
        raise ValueError("num_iterations and batch_size must be >= 1")
    run_path = Path(run_dir) if run_dir is not None else None
    if run_path is not None and (run_path / ARTIFACT_NAME).exists():
        return _finished_artifact(run_path / ARTIFACT_NAME, config, seed, device)
    data = as_states(states).to(device)
    checkpoint = run_path / CHECKPOINT_FILE if run_path is not None else None
    vqvae, losses, wall_time = _fit(data, config, int(seed), checkpoint, progress)
    usage = vqvae.code_usage(data).cpu().tolist()
    artifact = DiscoverArtifact(vqvae=vqvae, loss_curve=losses.cpu().tolist(), code_usage=usage, config=config,
                                wall_time_s=wall_time, seed=int(seed), extras={"num_states": data.shape[0]})
    if artifact.dead_codes:
        warnings.warn(f"VQ-VAE finished with dead codes {artifact.dead_codes} (usage {usage}); their skills get no "
                      "probability under DiscoverArtifact.skill_probs(). Pass --restart-dead-codes to the recipe "
                      "(DiscoverConfig.restart_dead_codes=True) to restart them.", stacklevel=2)
    if run_path is not None:
        _write_outputs(artifact, data, maze, run_path, int(seed))
        if checkpoint.exists():
            checkpoint.unlink()
    return artifact


def _finished_artifact(path: Path, config: DiscoverConfig, seed: int, device) -> DiscoverArtifact:
    """The artifact at ``path`` if it was fitted with ``config`` and ``seed``; else a ValueError."""
    artifact = DiscoverArtifact.load(path, device=device)
    differences = {name: (getattr(artifact.config, name), getattr(config, name))
                   for name in (f.name for f in dataclasses.fields(DiscoverConfig))
                   if getattr(artifact.config, name) != getattr(config, name)}
    if artifact.seed != int(seed):
        differences["seed"] = (artifact.seed, int(seed))
    if differences:
        listed = ", ".join(f"{name} {old!r} -> {new!r}" for name, (old, new) in differences.items())
        raise ValueError(f"{path} holds a VQ-VAE fitted with other settings ({listed}); delete {path.parent} to "
                         "refit it, or use a new output directory")
    return artifact


def _fit(data: Tensor, config: DiscoverConfig, seed: int, checkpoint: Path | None, progress: bool):
    """The Adam loop (resuming from ``checkpoint``): returns (vqvae in eval mode, losses, wall seconds)."""
    from tqdm.auto import tqdm

    from edl_torchrl.utils.checkpoint import load_checkpoint, save_checkpoint

    generator = torch.Generator(device=data.device).manual_seed(seed)
    vqvae = VQVAE(state_dim=data.shape[-1], codebook_size=config.codebook_size, code_size=config.code_size,
                  hidden_sizes=config.hidden_sizes, normalize_inputs=config.normalize_inputs, device=data.device,
                  generator=generator).fit_normalizer(data)
    loss_module = VQVAELoss(vqvae, beta=config.beta)
    # plain torch Adam, as the original's VQ-VAE script (its RL learners use the eps-hat form)
    optimizer = make_adam(vqvae.parameters(), lr=config.lr, eps=config.adam_eps, form="torch")
    losses, start, wall_time = torch.empty(config.num_iterations, device=data.device), 0, 0.0
    if checkpoint is not None and checkpoint.exists():
        stored = load_checkpoint(checkpoint, model=vqvae, optimizer=optimizer, generator=generator)
        start, wall_time = int(stored["iteration"]), float(stored["wall_time_s"])
        losses[:start] = stored["losses"].to(data.device)

    def total_loss(batch: Tensor) -> Tensor:
        reconstruction, codebook, commitment, _ = loss_module.loss_terms(batch)
        return reconstruction + codebook + commitment

    step_loss = torch.compile(total_loss) if config.compile else total_loss
    bar = tqdm(total=config.num_iterations, initial=start, unit="it", desc="discover", disable=not progress,
               dynamic_ncols=True)
    tic = time.perf_counter()
    vqvae.train()
    for it in range(start, config.num_iterations):
        index = torch.randint(0, data.shape[0], (config.batch_size,), generator=generator, device=data.device)
        loss = step_loss(data[index])
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        losses[it] = loss.detach()
        done = it + 1
        if config.restart_dead_codes and done % config.restart_every == 0:
            vqvae.restart_dead_codes(data, generator=generator)
        if done % 100 == 0:
            bar.update(100)
            if progress:
                bar.set_postfix(loss=f"{losses[it].item():.3f}")
        if checkpoint is not None and done % config.checkpoint_every == 0 and done < config.num_iterations:
            save_checkpoint(checkpoint, global_rng=False, model=vqvae, optimizer=optimizer, generator=generator,
                            iteration=done, wall_time_s=wall_time + time.perf_counter() - tic, losses=losses[:done].cpu())
    bar.close()
    vqvae.eval()
    vqvae.requires_grad_(False)
    return vqvae, losses, wall_time + time.perf_counter() - tic


def _write_outputs(artifact: DiscoverArtifact, data: Tensor, maze, run_path: Path, seed: int) -> None:
    from edl_torchrl.utils.run import write_json_atomic

    run_path.mkdir(parents=True, exist_ok=True)
    write_json_atomic(run_path / LOSS_CURVE_NAME, {"loss": [round(v, 5) for v in artifact.loss_curve]})
    write_json_atomic(run_path / "summary.json", artifact.summary())
    if maze is not None:
        _save_figures(artifact, data, maze, run_path, seed)
    artifact.save(run_path / ARTIFACT_NAME)


#: The VQ-VAE as a discovery method (``--discover vqvae``, the default).
VQVAE_METHOD = DiscoveryMethod(fit=discover, load=DiscoverArtifact.load, help="a VQ-VAE, one code per skill (EDL)")
