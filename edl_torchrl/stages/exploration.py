"""Explore stage: gather states for the Discover stage.

Two explorers feed the VQ-VAE (docs/reference.md §1, §2.4, §4.3):

* ``explore_oracle``: states drawn uniformly over the maze's free space (the reference's
  ``Maze.sample()``), optionally restricted by a user prior through rejection sampling
  (``train_vqvae.sample_dataset(condition_fn=...)``).
* ``explore_smm`` (:mod:`edl_torchrl.stages.smm`): State Marginal Matching with a mixture of
  skill-conditioned SAC policies; its replay buffer's next states are the data set.
* ``explore_random``: a uniformly random policy's states, the baseline SMM is compared with.

Both return / store a ``TensorDict`` of batch ``[N]`` holding ``"observation"`` ``[N, 2]``, saved on disk as
a TensorDict memmap (``save_states`` / ``load_states``), which the discover stage reads.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import torch
from tensordict import TensorDict

__all__ = ["box_prior", "check_memmap", "explore_oracle", "explore_random", "load_states", "save_states"]


def box_prior(xmin: float, xmax: float, ymin: float, ymax: float) -> Callable[[torch.Tensor], torch.Tensor]:
    """A user prior over behaviours as a region of the state space: ``states [M, 2] -> [M] bool``, True inside
    ``[xmin, xmax] x [ymin, ymax]``; pass it to :func:`explore_oracle` (rejection sampling) or filter other
    explored states with it, so that the Discover stage only places skills there."""
    if not (xmin < xmax and ymin < ymax):
        raise ValueError(f"a prior box needs xmin < xmax and ymin < ymax, got {(xmin, xmax, ymin, ymax)}")

    def inside(states: torch.Tensor) -> torch.Tensor:
        x, y = states[..., 0], states[..., 1]
        return (x >= xmin) & (x <= xmax) & (y >= ymin) & (y <= ymax)
    inside.box = (float(xmin), float(xmax), float(ymin), float(ymax))
    return inside


def explore_oracle(
    maze,
    num_samples: int = 4096,
    predicate: Callable[[torch.Tensor], torch.Tensor] | None = None,
    generator: torch.Generator | None = None,
    device: torch.device | str = "cpu",
) -> TensorDict:
    """Draw ``num_samples`` states uniformly over the free space of ``maze`` (the oracle prior p(s)).

    ``predicate(states [M, 2]) -> bool [M]`` restricts p(s) to a user-defined region by rejection
    sampling, as ``train_vqvae.sample_dataset(condition_fn=...)`` in the reference (default: accept all).
    The reference's VQ-VAE configs use 4096 samples (Table 5). Returns ``TensorDict(observation=[N, 2])``.
    """
    if not isinstance(num_samples, int) or num_samples <= 0:
        raise ValueError(f"num_samples must be a positive int, got {num_samples!r}")
    if isinstance(maze, str):
        from edl_torchrl.envs import get_maze

        maze = get_maze(maze)
    states = maze.sample_uniform(num_samples, generator=generator, predicate=predicate)
    states = torch.as_tensor(states, dtype=torch.float32).to(device)
    return TensorDict(observation=states, batch_size=[num_samples], device=device)


def save_states(states: TensorDict, path: str | Path) -> Path:
    """Write a states artifact (a TensorDict with ``"observation"``) to ``path`` as a TensorDict memmap.

    An existing artifact at ``path`` is replaced. Returns the path.
    """
    if not isinstance(states, TensorDict):
        raise TypeError(f"states must be a TensorDict, got {type(states).__name__}")
    if "observation" not in states.keys():
        raise ValueError(f"states must hold an 'observation' entry, got keys {list(states.keys())}")
    import shutil

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp, old = path.with_name(f".{path.name}.tmp"), path.with_name(f".{path.name}.old")
    for leftover in (tmp, old):
        if leftover.exists():
            shutil.rmtree(leftover)
    states.detach().to("cpu").memmap(prefix=tmp)  # write aside, then swap: a crash keeps the old artifact
    if path.exists():
        path.rename(old)
    tmp.rename(path)
    if old.exists():
        shutil.rmtree(old)
    return path


def load_states(path: str | Path, device: torch.device | str = "cpu", recover: str | None = None) -> TensorDict:
    """Load a states artifact written by ``save_states`` (or any TensorDict memmap) into memory, after
    checking every memmap file against the shape its ``meta.json`` records (a truncated file would
    otherwise read as zeros); ``recover``: what an error advises (see :func:`check_memmap`)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no states artifact at {path}")
    check_memmap(path, recover)
    return TensorDict.load_memmap(path).to(device).clone()


def check_memmap(path: Path, recover: str | None = None) -> None:
    """Raise ``CorruptFileError`` naming the file when a TensorDict memmap's files do not match ``meta.json``;
    ``recover`` says what to do (default, for a run's own artifact: delete it, and its stage runs again)."""
    import json

    from edl_torchrl.utils.run import CorruptFileError

    meta_file = path / "meta.json"
    recover = recover or f"delete {path} to recompute it (the stage that wrote it runs again), or use another --out"
    try:
        meta = json.loads(meta_file.read_text())
    except FileNotFoundError:
        raise CorruptFileError(f"{path} is not a TensorDict memmap (no meta.json); {recover}") from None
    except json.JSONDecodeError as err:
        raise CorruptFileError(f"{meta_file} is not valid JSON ({err}); {recover}") from None
    for key, entry in meta.items():
        if isinstance(entry, dict) and "shape" in entry and "dtype" in entry:
            file = path / f"{key}.memmap"
            itemsize = torch.empty((), dtype=getattr(torch, entry["dtype"].replace("torch.", ""))).element_size()
            expected = itemsize * int(torch.Size(entry["shape"]).numel())
            size = file.stat().st_size if file.exists() else -1
            if size != expected:
                raise CorruptFileError(f"{file} holds {max(size, 0)} bytes, but {meta_file} records {entry['shape']} "
                                       f"{entry['dtype']} ({expected} bytes): the file is truncated or foreign; {recover}")
        elif isinstance(entry, dict) and (path / key / "meta.json").exists():
            check_memmap(path / key)


def explore_random(maze, num_steps: int, num_envs: int | None = None, max_episode_steps: int = 50,
                   device: torch.device | str = "cpu", seed: int = 0) -> TensorDict:
    """States visited by a uniformly random policy (actions U[-0.95, 0.95]^2) in ``num_steps`` env steps.

    The baseline SMM is compared with (same step budget), and Appendix D's "random policy" states.
    Whole episodes from the start cell: ``num_steps`` must be a multiple of ``num_envs * max_episode_steps``
    (``num_envs`` defaults to all episodes at once). Returns ``TensorDict(observation=[num_steps, 2])`` of
    next states s′, as the SMM snapshots.
    """
    from edl_torchrl.envs import PointMazeEnv

    if num_envs is None:
        num_envs = max(num_steps // max_episode_steps, 1)
    episodes, rest = divmod(num_steps, num_envs * max_episode_steps)
    if rest or episodes < 1:
        raise ValueError(f"num_steps ({num_steps}) must be a positive multiple of num_envs * max_episode_steps "
                         f"({num_envs * max_episode_steps})")
    env = PointMazeEnv(maze, num_envs=num_envs, max_steps=max_episode_steps, device=device, seed=seed)
    generator = torch.Generator(device=env.device).manual_seed(seed)
    low, high = env.action_spec.space.low, env.action_spec.space.high  # [num_envs, 2]

    def random_policy(td):
        u = torch.rand(low.shape, generator=generator, device=env.device)
        return td.set("action", low + (high - low) * u)

    states = []
    for _ in range(episodes):
        rollout = env.rollout(max_episode_steps, random_policy, break_when_any_done=False)
        states.append(rollout.get(("next", "observation")).reshape(-1, 2))
    observation = torch.cat(states)
    return TensorDict(observation=observation, batch_size=[observation.shape[0]], device=env.device)
