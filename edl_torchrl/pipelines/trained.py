"""Trained skills from a finished run directory of the EDL, MI or METRA recipes, rebuilt from what the run recorded.

``load_skills(run_dir)`` returns the policy, a template env whose ``SkillPrior`` gives it the skill inputs
it was trained on, the skills to roll out, the maze and (EDL) the skill layout, so figures, diagnostics and
downstream tasks can use any trained run. Errors name the run directory and what is missing.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from torch import nn
from torchrl.envs import TransformedEnv

from edl_torchrl.envs import PointMazeEnv, get_maze
from edl_torchrl.stages import LearnResult
from edl_torchrl.transforms import SkillPrior
from edl_torchrl.utils import RunDir

__all__ = ["TrainedSkills", "load_skills"]

EDL_RECIPES = ("edl", "edl_bottleneck", "edl_whole_maze")
MI_RECIPES = ("reverse_mi", "forward_mi")
METRA_RECIPES = ("metra",)


@dataclasses.dataclass
class TrainedSkills:
    """A trained skill policy: ``actor``, ``env`` (a template with the run's skill prior), ``skill_ids``,
    ``maze``, ``recipe``, the run's recorded ``settings``, and for EDL its ``layout`` (goals, codebook)."""

    actor: nn.Module
    env: TransformedEnv
    skill_ids: list[int]
    maze: Any
    recipe: str
    settings: dict
    layout: Any = None
    result: LearnResult | None = None

    @property
    def num_skills(self) -> int:
        return len(self.skill_ids)


def load_skills(run_dir: str | Path, device="cpu") -> TrainedSkills:
    """The trained skills of a finished EDL or MI run directory (see the module docstring)."""
    from edl_torchrl.pipelines.inputs import InputError

    run_dir = Path(run_dir)
    if not run_dir.exists():
        raise InputError(f"{run_dir}: no such run directory (train skills first, e.g. python recipes/edl_bottleneck.py "
                         f"--out {run_dir})")
    if not (run_dir / RunDir.CONFIG).exists():
        raise InputError(f"{run_dir} is not a run directory of the EDL or MI recipes (no {RunDir.CONFIG})")
    run = RunDir(run_dir)
    settings = run.read_config().get("run")
    if not settings or settings.get("recipe") not in EDL_RECIPES + MI_RECIPES + METRA_RECIPES:
        recipe = (settings or {}).get("recipe")
        raise InputError(f"{run_dir} is a run of recipe {recipe!r}, not of an EDL, MI or METRA recipe (skills)")
    if not run.stage_done("evaluate"):
        raise InputError(f"{run_dir} has not finished (no 'evaluate' stage in stages.json): run its recipe again "
                         "with the same flags to finish it")
    recipe = settings["recipe"]
    if recipe in EDL_RECIPES:
        return _edl_skills(run_dir, settings, device)
    if recipe in METRA_RECIPES:
        return _metra_skills(run_dir, settings, device)
    options = settings["MIOptions"]
    maze = get_maze(options["maze"], device=device)
    result = LearnResult.load(run_dir / "learn", map_location=device)
    num_skills = int(options["skills"])
    env = TransformedEnv(PointMazeEnv(maze, num_envs=1, device=device), SkillPrior(num_skills, seed=0, device=device))
    return TrainedSkills(result.actor.eval(), env, list(range(num_skills)), maze, recipe, settings, result=result)


def _edl_skills(run_dir: Path, settings: dict, device) -> TrainedSkills:
    from edl_torchrl.stages import FixedCentroids
    from edl_torchrl.stages.layouts import discovery_method

    options = settings["EDLOptions"]
    maze = get_maze(options["maze"], device=device)
    if options.get("centroids"):
        own_copy = run_dir / FixedCentroids.RUN_FILE  # runs from before the copy existed read the file they were given
        source = own_copy if own_copy.exists() else options["centroids"]
        layout = FixedCentroids.from_json(source, codebook_seed=options["codebook_seed"], maze=maze)
    else:
        layout = discovery_method(options.get("discover", "vqvae")).load(run_dir / "discover", device)
    only_used = options.get("skill_prior", "used") == "used"
    result = LearnResult.load(run_dir / "policy", map_location=device)
    env = TransformedEnv(PointMazeEnv(maze, num_envs=1, device=device),
                         layout.skill_prior(seed=0, only_used=only_used, device=device))
    skill_ids = layout.used_codes if only_used else list(range(layout.num_codes))
    return TrainedSkills(result.actor.eval(), env, skill_ids, maze, settings["recipe"], settings, layout, result)


def _metra_skills(run_dir: Path, settings: dict, device) -> TrainedSkills:
    """METRA's actor from ``metra_modules.pt``; continuous skills are called along their evaluation directions."""
    import torch

    from edl_torchrl.stages.metra import MetraConfig, MetraLearner, make_metra_env

    config = MetraConfig(**settings["MetraConfig"])
    maze = get_maze(settings["MetraOptions"]["maze"], device=device)
    learner = MetraLearner(config, device=device)
    learner.load_state_dict(torch.load(run_dir / "metra_modules.pt", map_location=device, weights_only=True))
    env = make_metra_env(maze, config, 1, device, 0)
    return TrainedSkills(learner.actor.eval(), env, list(range(config.num_skills)), maze, "metra", settings)
