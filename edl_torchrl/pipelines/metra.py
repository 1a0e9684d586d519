"""The METRA recipe: train METRA's skills on a maze, evaluate them as EDL's are, write the figures.
``run_metra(settings)`` is the body of ``recipes/metra.py``."""
from __future__ import annotations

import sys

import torch
from matplotlib.figure import Figure

from edl_torchrl.envs import get_maze
from edl_torchrl.eval import plot_curves, plot_skills, save_figure
from edl_torchrl.pipelines.inputs import check_device
from edl_torchrl.options import MetraSettings, run_settings
from edl_torchrl.stages import StageRunner
from edl_torchrl.stages.metra import MetraResult, train_metra
from edl_torchrl.utils import make_logger

__all__ = ["METRA_CURVES", "metra_evaluation", "plot_phi", "run_metra"]

METRA_CURVES = ("cell_coverage", "skills_outside_by_mean", "eval_return", "phi_objective", "dual_lambda",
                "constraint_violation", "alpha", "entropy", "loss_qvalue")


def metra_evaluation(result: MetraResult, maze) -> dict:
    """The last epoch's evaluation (its rollouts, from the start cell's centre) as the run's final numbers, in
    the keys of EDL's ``metrics.json["evaluation"]``; plus env steps and wall time."""
    rollouts = result.evaluator.last_rollouts
    inside = maze.in_start_room if maze.start_room is not None else None
    final = rollouts.to_dict(maze, inside=inside)
    final.pop("skills_outside_mask", None)
    last = result.history[-1]
    final.update(epoch=last["epoch"], env_steps=last["env_steps"], wall_time=last["wall_time"],
                 constraint_violation=last.get("constraint_violation"))
    return final


def plot_phi(result: MetraResult, maze, resolution: int = 120) -> Figure:
    """phi over the maze: each of phi's first two coordinates as a colour map (walls drawn on top), so one
    can see that phi grows along paths (around walls) rather than straight through them."""
    from edl_torchrl.eval.plots import plot_maze

    xmin, xmax, ymin, ymax = (float(b) for b in maze.bounds)
    xs, ys = torch.linspace(xmin, xmax, resolution), torch.linspace(ymin, ymax, resolution)
    grid = torch.stack(torch.meshgrid(xs, ys, indexing="xy"), -1).reshape(-1, 2)
    phi = result.learner.phi
    with torch.no_grad():
        values = phi(grid.to(next(phi.parameters()).device)).cpu().reshape(resolution, resolution, -1)
    panels = min(values.shape[-1], 2)
    fig = Figure(figsize=(4.2 * panels, 4), layout="constrained")
    for i, ax in enumerate(fig.subplots(1, panels, squeeze=False)[0]):
        image = ax.imshow(values[..., i].numpy(), origin="lower", extent=(xmin, xmax, ymin, ymax), cmap="viridis")
        fig.colorbar(image, ax=ax, shrink=0.8)
        plot_maze(maze, ax, fill_cells=False)
        ax.set_title(f"phi_{i}")
    return fig


def run_metra(settings: MetraSettings) -> dict:
    """The METRA recipe with ``settings`` (``metra_parser().parse_settings``): train, evaluate, ``skills.png``, ``phi.png``,
    ``curves.png``, ``metra_modules.pt`` (actor, critics, phi, lambda)."""
    torch.set_num_threads(1)
    run, options, config = settings.run, settings.options, settings.metra
    check_device(run.device)
    maze = get_maze(options.maze, device=run.device)
    name = f"metra_{config.skill_kind}"
    with StageRunner(run.out or f"runs/{name}_{maze.name}_s{run.seed}", run_settings("metra", run, options, config),
                     force_new=run.force_new) as runner:
        if runner.finished:
            return runner.finished_evaluation()
        result = train_metra(maze, config, run_dir=runner.run, device=run.device, seed=run.seed,
                             logger=make_logger(runner.run, run.logger), progress=run.progress)
        torch.save(result.learner.state_dict(), runner.run / "metra_modules.pt")
        runner.run.mark_stage_done("learn", epochs=config.epochs)
        final = metra_evaluation(result, maze)
        runner.run.update_metrics({"evaluation": final})
        rollouts = result.evaluator.last_rollouts
        title = f"METRA, {config.skill_kind} ({maze.name}, epoch {final['epoch']})"
        save_figure(plot_skills(maze, rollouts.positions, title=title, legend=True).figure, runner.run / "skills.png")
        save_figure(plot_phi(result, maze), runner.run / "phi.png")
        curves = result.per_epoch()
        save_figure(plot_curves(curves, keys=[k for k in METRA_CURVES if k in curves], x_key="epoch"),
                    runner.run / "curves.png")
        runner.run.mark_stage_done("evaluate", cell_coverage=final["cell_coverage"])
    outside = f", {final['skills_outside_by_mean']} of {final['num_skills']} skills outside the start room" \
        if "skills_outside_by_mean" in final else ""
    print(f"{name} {maze.name}: coverage {final['cell_coverage']:.3f}{outside}, {final['wall_time']:.0f} s -> "
          f"{runner.run.path}", file=sys.stderr)
    return final
