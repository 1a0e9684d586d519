"""Give a centroids file a codebook with a VQ-VAE's geometry: each goal's vector is the encoder's output at
that goal, from the VQ-VAE of a finished EDL run. Without a codebook, ``--centroids`` conditions each skill
on a random code; with one, skills whose goals are near each other get similar inputs, as with a fitted
VQ-VAE's codebook. The file records the VQ-VAE by content (``vqvae_sha256``), and a run given it as
``--centroids`` pins the file by content in turn.

    python recipes/encoder_codebook.py --vqvae-run runs/edl_bottleneck_s0 \\
        --centroids docs/anchors/original_bottleneck_run1_centroids.json --out run1_with_codebook.json
    python recipes/edl_bottleneck.py --centroids run1_with_codebook.json
"""
import argparse
import json
from pathlib import Path

import torch

from edl_torchrl.cli import run_main
from edl_torchrl.envs import get_maze
from edl_torchrl.pipelines.inputs import content_hash
from edl_torchrl.stages import DiscoverArtifact, FixedCentroids
from edl_torchrl.utils import RunDir


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--vqvae-run", required=True, help="a finished EDL run directory with a discover/ stage")
    parser.add_argument("--centroids", required=True, help="JSON {\"centroids\": [[x, y], ...]}")
    parser.add_argument("--out", required=True, help="the JSON to write (centroids + codebook)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    discover = Path(args.vqvae_run) / "discover"
    if not discover.is_dir():
        parser.error(f"--vqvae-run {args.vqvae_run} has no discover/ stage (a run with --centroids fits no VQ-VAE)")
    try:
        FixedCentroids.from_json(args.centroids)  # a missing or malformed file: one line
    except (FileNotFoundError, ValueError) as err:
        parser.error(f"--centroids: {err}")
    source = json.loads(Path(args.centroids).read_text())
    run_maze = RunDir(args.vqvae_run).read_config().get("run", {}).get("EDLOptions", {}).get("maze")
    if source.get("maze") and run_maze and get_maze(source["maze"]).name != get_maze(run_maze).name:
        parser.error(f"--centroids {args.centroids} is for maze {source['maze']!r}, the VQ-VAE of {args.vqvae_run} "
                     f"for {run_maze!r}")
    maze = source.get("maze") or run_maze
    goals = FixedCentroids.from_json(args.centroids, maze=get_maze(maze) if maze else None).goals
    codebook = DiscoverArtifact.load(discover).encode_goals(goals)
    out = {**source, "codebook": [[round(float(v), 6) for v in row] for row in codebook],
           "codebook_source": f"encoder of the VQ-VAE in {discover} at each centroid",
           "vqvae_sha256": content_hash([discover / "vqvae.pt"], discover)}  # which VQ-VAE, by content
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(f"{args.out}: {goals.shape[0]} centroids with a {codebook.shape[1]}-d encoder codebook")
    return out


if __name__ == "__main__":
    run_main(main)
