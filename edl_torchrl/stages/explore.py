"""Explore stage: gather states for the Discover stage.

Two explorers feed the VQ-VAE (edl_reference.md §1, §2.4, §4.3):

* ``explore_oracle``: states drawn uniformly over the maze's free space (the reference's
  ``Maze.sample()``), optionally restricted by a user prior through rejection sampling
  (``train_vqvae.sample_dataset(condition_fn=...)``).
* ``explore_smm``: State Marginal Matching with a mixture of skill-conditioned SAC policies; its replay
  buffer's next states are the data set.

Both return / store a ``TensorDict`` of batch ``[N]`` holding ``"observation"`` ``[N, 2]``, saved on disk as
a TensorDict memmap (``save_states`` / ``load_states``), which the discover stage reads.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import torch
from tensordict import TensorDict

__all__ = ["explore_oracle", "save_states", "load_states"]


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
    path = Path(path)
    if path.exists():
        import shutil

        shutil.rmtree(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    states.detach().to("cpu").memmap(prefix=path)
    return path


def load_states(path: str | Path, device: torch.device | str = "cpu") -> TensorDict:
    """Load a states artifact written by ``save_states`` (or any TensorDict memmap) into memory."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no states artifact at {path}")
    return TensorDict.load_memmap(path).to(device).clone()
