"""SMM exploration (EDL's Explore stage): a mixture of 4 SAC skill policies maximising state entropy (§4.3).

    python recipes/smm.py --maze square --epochs 50 --seed 0
    python recipes/smm.py --maze tree                       # alpha 0.1, nu_rho 1; EDL reads the epoch-5 buffer

Writes into ``--out`` (default ``runs/smm_<maze>_s<seed>``): ``config.json``, ``metrics.json`` (per-epoch buffer
cell coverage, state entropy, discriminator accuracy, SAC / VAE losses, timings; the final buffer next to a
random policy's), the state-buffer snapshots ``states/epoch_XXXX`` every 5 epochs (the Discover stage's
input: ``recipes/edl.py --explore smm --smm-buffer <out>``), ``smm_artifact.json`` + ``smm_modules.pt``,
``states.png``, ``curves.png``, TorchRL logs and ``checkpoint.pt``; a re-run resumes from the last epoch.
Stage flags left unset take the original's values for the maze (``SMMConfig.for_maze``).
"""
from edl_torchrl.cli import run_main, smm_parser
from edl_torchrl.pipelines.smm import run_smm


def main(argv=None) -> dict:
    return run_smm(smm_parser(__doc__).parse_settings(argv))


if __name__ == "__main__":
    run_main(main)
