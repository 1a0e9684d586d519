"""The SMM explore stage as a recipe: train the SAC skill mixture, compare its buffer with a random
policy's, write the figures. ``run_smm(settings)`` is the body of ``recipes/smm.py``."""
from __future__ import annotations

import sys
from pathlib import Path

import torch
from matplotlib.figure import Figure

from edl_torchrl.envs import get_maze
from edl_torchrl.eval import cell_coverage, plot_curves, plot_states, save_figure, skill_colors, state_entropy
from edl_torchrl.pipelines.inputs import check_device
from edl_torchrl.options import SMMSettings, run_settings
from edl_torchrl.stages import SMMConfig, StageRunner, explore_random, explore_smm
from edl_torchrl.utils import make_logger

__all__ = ["random_walk_curves", "run_smm", "smm_evaluation", "save_smm_figures"]

SMM_CURVES = ("cell_coverage", "state_entropy", "discriminator_accuracy", "loss_qvalue", "loss_actor", "loss_vae",
              "reward")


def smm_evaluation(artifact, maze, device, seed: int) -> tuple[dict, torch.Tensor]:
    """The buffer the Discover stage reads next to a uniformly random policy given the same env steps:
    cell coverage and state / cell entropy of both. Returns (metrics, the random policy's states)."""
    smm = artifact.states()
    random_states = explore_random(maze, smm.shape[0], device=device, seed=seed)["observation"]
    final = {
        "states_epoch": artifact.states_epoch(), "num_states": int(smm.shape[0]),
        "cell_coverage": cell_coverage(smm["observation"], maze),
        "state_entropy": state_entropy(smm["observation"], maze),
        "random_cell_coverage": cell_coverage(random_states, maze),
        "random_state_entropy": state_entropy(random_states, maze),
        "cell_entropy": state_entropy(smm["observation"], maze, bins_per_cell=1),
        "random_cell_entropy": state_entropy(random_states, maze, bins_per_cell=1),
        "wall_time": sum(m["epoch_time"] for m in artifact.metrics),
    }
    return final, random_states


def random_walk_curves(maze, env_steps: list[int], device, seed: int) -> dict[str, list[float]]:
    """The random-walk baseline per epoch: cell coverage and cell entropy of a uniformly random policy given
    each epoch's env steps (``random_cell_coverage`` / ``random_cell_entropy`` next to the buffer's)."""
    curves: dict[str, list[float]] = {"random_cell_coverage": [], "random_cell_entropy": []}
    for steps in env_steps:
        states = explore_random(maze, int(steps), device=device, seed=seed)["observation"]
        curves["random_cell_coverage"].append(cell_coverage(states, maze))
        curves["random_cell_entropy"].append(state_entropy(states, maze, bins_per_cell=1))
    return curves


def save_smm_figures(run_dir: Path, artifact, maze, final: dict, random_states: torch.Tensor) -> None:
    """``states.png`` (the buffer by skill, next to the random policy's states) and ``curves.png``."""
    smm = artifact.states()
    fig = Figure(figsize=(9, 4.5), layout="constrained")
    left, right = fig.subplots(1, 2)
    colors = skill_colors(artifact.config.num_skills)
    alpha = 0.6 if smm.shape[0] <= 5000 else 0.15
    for k in range(artifact.config.num_skills):
        mine = smm["skill_id"] == k
        plot_states(maze, smm["observation"][mine], ax=left, color=colors[k], alpha=alpha, s=4)
        left.plot([], [], "o", color=colors[k], label=f"skill {k}")
    left.legend(loc="lower right", fontsize=7, frameon=False)
    left.set_title(f"SMM buffer, epoch {final['states_epoch']} (coverage {final['cell_coverage']:.2f})")
    plot_states(maze, random_states, ax=right, color="gray", alpha=alpha, s=4,
                title=f"random policy (coverage {final['random_cell_coverage']:.2f})")
    save_figure(fig, run_dir / "states.png")
    # epochs that end before the first update (the buffer under warmup_steps) have no losses: NaN, not a crash
    curves = {key: [m.get(key, float("nan")) for m in artifact.metrics] for key in ("epoch", *SMM_CURVES)}
    save_figure(plot_curves(curves, keys=list(SMM_CURVES), x_key="epoch"), run_dir / "curves.png")


def run_smm(settings: SMMSettings) -> dict:
    """The SMM recipe with ``settings`` (``smm_parser().parse_settings``: stage flags left unset take
    ``SMMConfig.for_maze``'s values)."""
    torch.set_num_threads(1)
    run, options, config = settings.run, settings.options, settings.smm
    check_device(run.device)
    maze = get_maze(options.maze, device=run.device)
    with StageRunner(run.out or f"runs/smm_{maze.name}_s{run.seed}", run_settings("smm", run, options, config),
                     force_new=run.force_new, extendable=False) as runner:
        if runner.finished:
            return runner.finished_evaluation()
        artifact = explore_smm(maze, config, run_dir=runner.run, device=run.device, seed=run.seed,
                               logger=make_logger(runner.run, run.logger), progress=run.progress)
        final, random_states = smm_evaluation(artifact, maze, run.device, run.seed)
        random_walk = random_walk_curves(maze, [m["env_steps"] for m in artifact.metrics], run.device, run.seed)
        runner.run.update_metrics({"evaluation": final, "per_epoch": random_walk})
        save_smm_figures(runner.run.path, artifact, maze, final, random_states)
        runner.run.mark_stage_done("evaluate", cell_coverage=final["cell_coverage"])
    print(f"smm {maze.name}: buffer of {final['num_states']} states, coverage {final['cell_coverage']:.3f} "
          f"(random {final['random_cell_coverage']:.3f}), entropy {final['state_entropy']:.2f} "
          f"(random {final['random_state_entropy']:.2f}), {final['wall_time']:.0f} s -> {runner.run.path}",
          file=sys.stderr)
    return final
