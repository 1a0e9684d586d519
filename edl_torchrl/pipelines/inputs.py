"""What a recipe reads from elsewhere, checked before any work and pinned by content: a ``--centroids`` file, an
``--smm-buffer``, a ``--skills`` run, and the ``--device``.

Each ``*_input`` function loads and checks one input and returns it with its record (``kind``, ``path``,
``sha256`` of the bytes it reads, and what it is: ``maze``, ``recipe``, ``epoch``), which
:class:`~edl_torchrl.stages.StageRunner` keeps in ``config.json["inputs"]``, so that a run resumed from an input
whose content changed is refused. Every refusal is an :class:`InputError`: one line naming the file and what is
wrong, before anything is written.
"""
from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import torch

from edl_torchrl.utils.run import RefusedError, RunDir

__all__ = ["InputError", "centroids_input", "check_device", "content_hash", "skills_input", "smm_buffer_input"]

#: Share of an SMM buffer's states that may lie outside the maze's free cells (none should; float slack).
OUTSIDE_TOLERANCE = 0.01


class InputError(RefusedError):
    """An input that is missing, malformed, of another maze or of the wrong kind (the message names the file)."""


def content_hash(files: Iterable[Path], root: Path) -> str:
    """SHA-256 of ``files`` (names relative to ``root``, then bytes), in name order: equal iff the content is."""
    digest = hashlib.sha256()
    for file in sorted(files):
        digest.update(f"{file.relative_to(root).as_posix()}\0".encode())
        with open(file, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                digest.update(chunk)
    return digest.hexdigest()


def _files(directory: Path) -> list[Path]:
    return [p for p in directory.rglob("*") if p.is_file()]


def _maze_name(name: Any) -> str | None:
    from edl_torchrl.envs import get_maze

    try:
        return get_maze(name).name
    except (ValueError, TypeError):
        return None


def check_device(name: str) -> torch.device:
    """``--device`` as a ``torch.device``; refuses a malformed name, CUDA on a CPU build of torch (saying how to
    install a CUDA build) and a GPU that is not there."""
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError) as err:
        raise InputError(f"--device {name!r} is not a device ({err}); e.g. cpu, cuda, cuda:1") from None
    if device.type != "cuda":
        return device
    if torch.version.cuda is None:
        raise InputError(f"--device {name}: this torch {torch.__version__} is a CPU build; install a CUDA build first "
                         "(pip install torch==<the same version> --index-url https://download.pytorch.org/whl/cu<CUDA "
                         "version, e.g. 128>; see the README), or use --device cpu")
    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if count == 0 or (device.index or 0) >= count:
        raise InputError(f"--device {name}: torch {torch.__version__} (CUDA {torch.version.cuda}) sees {count} GPU(s) "
                         "here; use --device cpu, or another index")
    return device


def centroids_input(path: str | Path, maze, codebook_seed: int = 0) -> tuple[Any, dict]:
    """The fixed layout of ``--centroids`` (checked against ``maze``: its goals in free cells, and the maze the file
    names, if any) and its record."""
    from edl_torchrl.stages import FixedCentroids

    path = Path(path)
    try:
        layout = FixedCentroids.from_json(path, codebook_seed=codebook_seed, maze=maze)
    except (FileNotFoundError, ValueError) as err:
        raise InputError(f"--centroids: {err}") from None
    declared = json.loads(path.read_text()).get("maze")
    if declared is not None and _maze_name(declared) != maze.name:
        raise InputError(f"--centroids {path} holds goals of the {declared!r} maze, but this run is on the "
                         f"{maze.name} maze")
    record = {"kind": "centroids", "path": str(path), "sha256": content_hash([path], path.parent),
              "maze": _maze_name(declared) if declared is not None else None}
    return layout, record


def smm_buffer_input(path: str | Path, maze, epoch: int | None = None):
    """The states of ``--smm-buffer`` (a finished SMM run directory, its buffer at ``epoch``; or a states memmap)
    and its record; refuses a run of another recipe or maze, an unfinished SMM run and states outside the maze."""
    from edl_torchrl.stages import SMMArtifact, load_states

    path = Path(path)
    what = "an SMM run directory (recipes/smm.py) or a states memmap"
    if not path.is_dir():
        raise InputError(f"--smm-buffer {path}: no such directory ({what})")
    recipe = maze_name = None
    if (path / RunDir.CONFIG).exists():
        run = RunDir(path).read_config().get("run") or {}
        recipe = run.get("recipe")
        if recipe != "smm":
            raise InputError(f"--smm-buffer {path} is a run of recipe {recipe!r}, not of recipes/smm.py ({what})")
        maze_name = _maze_name((run.get("SMMOptions") or {}).get("maze"))
        if maze_name != maze.name:
            raise InputError(f"--smm-buffer {path} explored the {maze_name} maze, but this run is on the {maze.name} maze")
        if not (path / "smm_artifact.json").exists():
            raise InputError(f"--smm-buffer {path} has not finished (no smm_artifact.json): run recipes/smm.py again "
                             "with its flags to finish it")
    recover = "it is an input of this run: rerun the recipe that wrote it, or give another --smm-buffer"
    try:
        if recipe == "smm":
            artifact = SMMArtifact.load(path, load_modules=False)
            epoch = artifact.states_epoch(epoch)
            source = Path(artifact.states_path(epoch))
        else:
            if not (path / "meta.json").exists():
                raise InputError(f"--smm-buffer {path} is neither {what}: it has no {RunDir.CONFIG} and no meta.json")
            source, epoch = path, None
        states = load_states(source, recover=recover)
    except (FileNotFoundError, ValueError) as err:
        if isinstance(err, InputError):
            raise
        raise InputError(f"--smm-buffer {path}: {err}") from None
    _check_inside(states["observation"], maze, path)
    record = {"kind": "smm_buffer", "path": str(path), "sha256": content_hash(_files(source), source),
              "maze": maze_name, "recipe": recipe, "epoch": epoch}
    return states, record


def _check_inside(positions: torch.Tensor, maze, path: Path) -> None:
    if positions.ndim != 2 or positions.shape[-1] != 2 or positions.shape[0] == 0:
        raise InputError(f"--smm-buffer {path}: expected [N, 2] positions, got {list(positions.shape)}")
    outside = (maze.cell_index(positions.to(maze.device)) < 0).float().mean().item()
    if outside > OUTSIDE_TOLERANCE:
        raise InputError(f"--smm-buffer {path}: {outside:.0%} of its states lie outside the free cells of the "
                         f"{maze.name} maze (states of another maze?)")


def skills_input(path: str | Path, device="cpu"):
    """The trained skills of ``--skills`` (:func:`~edl_torchrl.pipelines.trained.load_skills`: a finished EDL or
    MI run) and its record, whose hash covers the policy and the skill layout the skills are read from."""
    from edl_torchrl.pipelines.trained import load_skills

    path = Path(path)
    skills = load_skills(path, device=device)
    read = [path / "policy" / "learn.pt", path / "learn" / "learn.pt", path / "centroids.json",
            path / "discover" / "vqvae.pt"]
    record = {"kind": "skills", "path": str(path), "sha256": content_hash([f for f in read if f.exists()], path),
              "maze": skills.maze.name, "recipe": skills.recipe}
    return skills, record
