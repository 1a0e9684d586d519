"""Using the skills: a meta-controller picks one of K trained skills every H maze steps to solve a
sparse-reward task (reward 1 on reaching the goal region), trained with TorchRL's PPO; or, with ``--flat``,
PPO from scratch on maze actions with the same budget of maze steps.

    python recipes/edl_bottleneck.py --out runs/edl_bottleneck_s0                  # skills first
    python recipes/downstream.py --task bottleneck_far_corner --skills runs/edl_bottleneck_s0
    python recipes/downstream.py --task bottleneck_far_corner --flat

Any finished EDL or MI run directory gives the skills (``--skills``). Writes into ``--out`` (default
``runs/downstream_<task>_<skills run or flat>_s<seed>``): ``metrics.json`` (per-epoch ``task_success`` and
``maze_steps``; the final evaluation with ``random_success``, a random choice of skills or actions, and for
skills ``best_sequence`` / ``best_sequence_success``, the best fixed sequence of skill calls when there are at
most 1000), ``episodes.png`` (the last evaluation's episodes), ``curves.png``, the controller, logs and
checkpoints.
"""
from edl_torchrl.cli import downstream_parser, run_main
from edl_torchrl.pipelines.downstream import run_downstream


def main(argv=None) -> dict:
    return run_downstream(downstream_parser(__doc__).parse_settings(argv))


if __name__ == "__main__":
    run_main(main)
