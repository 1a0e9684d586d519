"""METRA (Park et al., ICLR 2024) on EDL's mazes, evaluated as EDL is: a peer in the same harness.

    python recipes/metra.py                               # bottleneck, 10 one-hot skills, 50 epochs
    python recipes/metra.py --skill-kind continuous       # unit-vector skills, evaluated along 10 directions
    python recipes/metra.py --maze tree --epochs 10 --seed 1

SAC skills pi(a | s, z) rewarded by (phi(s') - phi(s))^T z, where phi is trained alongside to maximise the
same quantity under ||phi(s) - phi(s')|| <= 1 on every replayed transition (dual gradient descent on lambda):
skills are paid for travelling far in temporal distance, which goes around walls. An epoch is EDL's Learn
epoch of env steps (125,000), then EDL's evaluation: 20 stochastic rollouts per skill from the start cell's
centre. Writes into ``--out`` (default ``runs/metra_<kind>_<maze>_s<seed>``): ``metrics.json`` (per-epoch
``cell_coverage``, ``skills_outside_by_mean``, per-skill shares, phi's and SAC's losses, lambda, the share of
transitions violating the constraint; ``evaluation``: the last epoch's), ``skills.png``, ``phi.png``,
``curves.png``, ``metra_modules.pt``, ``checkpoint.pt`` and ``replay_buffer/`` (a rerun resumes).
``docs/results/metra.md`` compares it with EDL+SR and the whole-maze variant.
"""
from edl_torchrl.cli import metra_parser, run_main
from edl_torchrl.pipelines.metra import run_metra


def main(argv=None) -> dict:
    return run_metra(metra_parser(__doc__).parse_settings(argv))


if __name__ == "__main__":
    run_main(main)
