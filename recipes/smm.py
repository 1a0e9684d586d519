"""SMM exploration (EDL's Explore stage): a mixture of 4 SAC skill policies maximising state entropy (§4.3).

    python recipes/smm.py --maze square --epochs 50 --seed 0
    python recipes/smm.py --maze tree                       # alpha 0.1, nu_rho 1; EDL reads the epoch-5 buffer

Writes into ``--out`` (default ``runs/smm_<maze>_s<seed>``): ``config.json``, ``metrics.json`` (per-epoch buffer
cell coverage, state entropy, discriminator accuracy, SAC / VAE losses, timings), the state-buffer snapshots
``states/epoch_XXXX`` every 5 epochs (TensorDict memmaps, the Discover stage's input:
``recipes/edl.py --explore smm --smm-buffer <out>``), ``smm_artifact.json`` + ``smm_modules.pt``,
``states.png`` (the buffer's states over the maze, coloured by skill, next to a random policy's with the same
number of steps), ``curves.png``, TorchRL CSV logs and ``checkpoint.pt``. Re-running with the same ``--out``
resumes from the last finished epoch.
"""
from __future__ import annotations

import argparse
import dataclasses

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

from edl_torchrl.cli import smm_parser  # noqa: E402
from edl_torchrl.envs import get_maze  # noqa: E402
from edl_torchrl.eval import cell_coverage, plot_curves, plot_states, save_figure, skill_colors, state_entropy  # noqa: E402
from edl_torchrl.stages.exploration import SMMConfig, explore_random, explore_smm  # noqa: E402
from edl_torchrl.utils import RunDir, make_logger, seed_everything  # noqa: E402


def parse_args(argv=None) -> argparse.Namespace:
    return smm_parser(__doc__.splitlines()[0]).parse_args(argv)


def make_config(args: argparse.Namespace) -> SMMConfig:
    overrides = {"epochs": args.epochs}
    for flag, field in (("num_envs", "num_envs"), ("steps_per_epoch", "steps_per_epoch"),
                        ("warmup_steps", "warmup_steps"),
                        ("reward_mode", "reward_mode"), ("sac_loss", "sac_loss"),
                        ("actor_q", "actor_q"), ("adam", "adam")):
        if getattr(args, flag) is not None:
            overrides[field] = getattr(args, flag)
    if args.shared_policy:
        overrides["separate_policies"] = False
    if args.paper_networks:
        overrides["hidden"] = (128, 128)
    if args.value_network:
        overrides["value_network"] = True
    return SMMConfig.for_maze(args.maze, **overrides)


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.set_num_threads(1)
    run = RunDir(args.out or f"runs/smm_{args.maze}_s{args.seed}")
    seed_everything(args.seed)
    maze, config = get_maze(args.maze), make_config(args)
    logger = make_logger(run, backend=args.logger)

    # explore: SAC mixture + discriminator + VAE, snapshots every 5 epochs, checkpoint every epoch
    artifact = explore_smm(maze, config, run_dir=run, device=args.device, seed=args.seed, logger=logger,
                           progress=not args.no_progress)

    # compare with a uniformly random policy given the same number of env steps
    smm = artifact.states()
    random_states = explore_random(maze, smm.shape[0], device=args.device, seed=args.seed)["observation"]
    final = {
        "states_epoch": artifact._epoch(None), "num_states": int(smm.shape[0]),
        "cell_coverage": cell_coverage(smm["observation"], maze),
        "state_entropy": state_entropy(smm["observation"], maze),
        "random_cell_coverage": cell_coverage(random_states, maze),
        "random_state_entropy": state_entropy(random_states, maze),
        "cell_entropy": state_entropy(smm["observation"], maze, bins_per_cell=1),
        "random_cell_entropy": state_entropy(random_states, maze, bins_per_cell=1),
        "wall_time": sum(m["epoch_time"] for m in artifact.metrics),
        "config": dataclasses.asdict(config),
    }
    run.update_metrics({"evaluation": final})

    # figures: explored states by skill vs a random policy's; per-epoch curves
    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 4.5))
    colors = skill_colors(config.num_skills)
    alpha = 0.6 if smm.shape[0] <= 5000 else 0.15
    for k in range(config.num_skills):
        mine = smm["skill_id"] == k
        plot_states(maze, smm["observation"][mine], ax=left, color=colors[k], alpha=alpha, s=4)
    left.set_title(f"SMM buffer, epoch {final['states_epoch']} (coverage {final['cell_coverage']:.2f})")
    plot_states(maze, random_states, ax=right, color="gray", alpha=alpha, s=4,
                title=f"random policy (coverage {final['random_cell_coverage']:.2f})")
    save_figure(fig, run / "states.png")
    curves = {key: [m[key] for m in artifact.metrics] for key in
              ("epoch", "cell_coverage", "state_entropy", "discriminator_accuracy", "loss_qvalue", "loss_actor",
               "loss_vae", "reward")}
    save_figure(plot_curves(curves, keys=[k for k in curves if k != "epoch"], x_key="epoch"), run / "curves.png")
    print(f"smm {args.maze}: buffer of {final['num_states']} states, coverage {final['cell_coverage']:.3f} "
          f"(random {final['random_cell_coverage']:.3f}), entropy {final['state_entropy']:.2f} "
          f"(random {final['random_state_entropy']:.2f}), {final['wall_time']:.0f} s -> {run.path}")
    return final


if __name__ == "__main__":
    main()
